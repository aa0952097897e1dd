# Two entry points do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench bench-calibration bench-allocate bench-cluster clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: venv
	$(BIN)/pkmerror check pkmt5 --samples 500
	$(BIN)/pkmerror analyze pkmt5 --out out/pkmt5

test: venv
	$(BIN)/python -m pytest

bench: venv
	$(BIN)/python benchmarks/bench_emjm.py

bench-calibration: venv
	$(BIN)/python benchmarks/bench_calibration.py

bench-allocate: venv
	$(BIN)/python benchmarks/bench_allocate.py

bench-cluster: venv
	$(BIN)/python benchmarks/bench_cluster.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
