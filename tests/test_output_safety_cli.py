"""Output safety through the commands (issue 16), in real processes: another command's
folder refused and the run's own input kept with --force, a file size limit (ulimit -f)
a clean exit 2 naming the path and the bytes with nothing left behind (no HDF5 traceback
nor segmentation fault), a formula in a doc string prefixed in the CSV tables."""
from __future__ import annotations

import csv
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.calibration import identification as C
from pkmerror.outputs import MANIFEST

SRC = str(Path(pe.__file__).resolve().parents[1])
MODELS = Path(__file__).with_name("models")
ATTACK = "=2+5+cmd|' /C calc'!A0"
SMALL_ANALYZE = ["--samples", "16", "--monte-carlo", "4", "--validate-poses", "1"]
SMALL_ALLOCATE = ["--position", "0.05", "--samples", "16", "--verify", "50", "--worst", "1"]


def pkmerror(cwd: Path, *args, limit: int | None = None):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
               COLUMNS="40")
    pre = None if limit is None else (
        lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    return subprocess.run([sys.executable, "-m", "pkmerror", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=600,
                          preexec_fn=pre, stdin=subprocess.DEVNULL)


def one_error_line(r, *fragments):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1, r.stderr
    for f in fragments:
        assert f in errors[0], (f, errors[0])
    return errors[0]


def tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


@pytest.fixture
def model(tmp_path) -> Path:
    """The five-bar with a spreadsheet formula as the doc string of an error."""
    text = (MODELS / "fivebar.toml").read_text()
    old = '{ name = "A.x", motion = "tx", kind = "length" }'
    assert old in text
    doc = ATTACK.replace("'", "\\u0027")
    text = text.replace(old, old[:-2] + f', doc = "{doc}" }}')
    p = tmp_path / "fivebar.toml"
    p.write_text(text)
    assert pe.load_model(str(p)).error_docs[0] == ATTACK
    return p


def test_another_commands_folder_is_refused_and_force_keeps_the_runs_input(tmp_path, model):
    r = pkmerror(tmp_path, "allocate", model, "--out", "al", *SMALL_ALLOCATE)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "al" / MANIFEST).read_text())["command"] == "allocate"
    rows = list(csv.DictReader((tmp_path / "al" / "tolerances.csv").open(newline="")))
    assert all(not row["error"].startswith(("=", "+", "-", "@")) for row in rows)
    before = tree(tmp_path / "al")
    # the case: analyze on allocate's folder
    r = pkmerror(tmp_path, "analyze", model, "--out", "al", *SMALL_ANALYZE)
    one_error_line(r, "'pkmerror allocate'", "'pkmerror analyze'", "--force")
    assert tree(tmp_path / "al") == before
    # with --force, reading the folder's own tolerances.toml: replaced, but the input kept
    r = pkmerror(tmp_path, "analyze", model, "--tolerances", "al/tolerances.toml", "--out",
                 "al", "--force", *SMALL_ANALYZE)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "al" / "tolerances.toml").read_bytes() == before["tolerances.toml"]
    assert "kept" in r.stderr and "tolerances.toml" in r.stderr
    assert not (tmp_path / "al" / "allocation.nc").exists()
    assert (tmp_path / "al" / "report.html").exists()
    man = json.loads((tmp_path / "al" / MANIFEST).read_text())
    assert man["command"] == "analyze" and "tolerances.toml" not in man["files"]
    # the doc string's formula reached errors.csv prefixed, numbers unchanged
    rows = list(csv.DictReader((tmp_path / "al" / "tables" / "errors.csv").open(newline="")))
    assert [row["doc"] for row in rows if row["error"] == "LA.A.x"] == ["'" + ATTACK]
    for row in rows:
        for cell in row.values():
            if cell.startswith(("=", "+", "-", "@", "\t", "\r")):
                float(cell)                    # only plain numbers may start so


def measurements(tmp_path: Path, model: Path) -> Path:
    m = pe.load_model(str(model))
    q = pe.inverse_kinematics(m, pe.sample_workspace(m, 20, "random", 3))
    T = C.simulate_measurements(m, q, {"LA.link1.len": 0.2}, seed=1)
    p = tmp_path / "M.csv"
    p.write_text(C.format_measurements(m, q, T, comment="test"))
    return p


@pytest.mark.parametrize("command", ["calibrate", "emjm", "analyze", "allocate"])
def test_a_file_size_limit_is_a_clean_exit_leaving_nothing(tmp_path, model, command):
    work = tmp_path / "work"
    work.mkdir()
    args = {"calibrate": ["calibrate", model, measurements(tmp_path, model), "--out", "res"],
            "emjm": ["emjm", model, "--out", "res.nc", "--samples", "2000"],
            "analyze": ["analyze", model, "--out", "res", *SMALL_ANALYZE],
            "allocate": ["allocate", model, "--out", "res", *SMALL_ALLOCATE]}[command]
    r = pkmerror(work, *args, limit=40 * 1024)
    assert r.returncode != -11 and r.returncode != 139, "segmentation fault"
    line = one_error_line(r, "res", "bytes")
    assert "ulimit -f" in line
    assert list(work.iterdir()) == []         # no report, no temporary


RAW_HDF5 = """
import sys
from pkmerror import outputs
# the size checks switched off: HDF5 itself meets the file size limit mid-run
outputs.check_space = lambda *a, **k: None
outputs.reserve = lambda *a, **k: None
from pkmerror.cli import base as cli
cli._check_size = lambda *a, **k: None
sys.argv = ["pkmerror"] + sys.argv[1:]
cli.app()
"""


def test_hdf5_meeting_the_limit_mid_run_is_a_clean_exit_not_a_crash(tmp_path, model):
    """Without the estimates (a disk filled by another program after them): HDF5's own
    failing writes end in one line and exit 2, never a traceback or rc 139."""
    work = tmp_path / "work"
    work.mkdir()
    script = tmp_path / "raw.py"
    script.write_text(RAW_HDF5)
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, str(script), "emjm", str(model), "--out", "res.nc",
                        "--samples", "3000", "--chunk", "500"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL,
                       preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE,
                                                             (40 * 1024, 40 * 1024)))
    assert r.returncode not in (-11, 139), r.stderr[-2000:]
    line = one_error_line(r, "res.nc", "ulimit -f")
    assert "writing 'res.nc'" in line                  # HDF5's failure, not an estimate
    assert "h5py" not in r.stderr and list(work.iterdir()) == []
