"""Every bad input of the command line: exit 2, one plain line on stderr naming the option,
field or value, no traceback, nothing written or deleted; whatever the terminal width."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import pkmerror
from pkmerror.cli import base as cli
from pkmerror.cli.base import app

SRC = str(Path(pkmerror.__file__).resolve().parents[1])
GB = 1e9


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
            for p in sorted(Path(folder).rglob("*"))}


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A working directory holding a user's file; every case runs in it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "user.txt").write_text("the user's own file")
    (tmp_path / "adir").mkdir()
    (tmp_path / "adir" / "keep.dat").write_text("k")
    return tmp_path


@pytest.fixture
def small_machine(monkeypatch):
    """8 GB of free memory and 100 GB of free disk, whatever this machine has."""
    monkeypatch.setattr(cli, "_available_memory", lambda: 8 * GB)
    monkeypatch.setattr(cli, "_available_disk", lambda path: 100 * GB)


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], prog_name="pkmerror")


def assert_user_error(r, *fragments):
    """Exit 2, exactly one line 'error: ...' holding every fragment, no traceback."""
    assert r.exit_code == 2, (r.output, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), \
        repr(r.exception)
    lines = r.output.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert "Traceback" not in r.output
    for f in fragments:
        assert f in lines[0], (f, lines[0])


# (arguments, fragments the message must hold); "Found" in issue 7, one case each
CASES = {
    "check --samples -5": (["check", "pkmt5", "--samples", -5], ["--samples must be >= 1, got -5"]),
    "check --samples 0": (["check", "pkmt5", "--samples", 0], ["--samples must be >= 1, got 0"]),
    "check --seed -1": (["check", "pkmt5", "--seed", -1], ["--seed must be >= 0, got -1"]),
    "validate --poses 0": (["validate", "pkmt5", "--poses", 0], ["--poses must be >= 1, got 0"]),
    "validate --poses -1": (["validate", "pkmt5", "--poses", -1], ["--poses must be >= 1, got -1"]),
    "folder as model (check)": (["check", "adir"], ["MODEL 'adir' is a folder"]),
    "folder as model (ik)": (["ik", "adir", "--pose", 0, 0], ["MODEL 'adir' is a folder"]),
    "folder as model (analyze)": (["analyze", "adir", "--out", "o"], ["MODEL 'adir' is a folder"]),
    "unknown model": (["check", "pkmt9"], ["no built-in model 'pkmt9'", "pkmt5", "prs3"]),
    "emjm --out a folder": (["emjm", "pkmt5", "--out", "adir", "--samples", 4],
                            ["--out 'adir' is a folder"]),
    "emjm --out a folder named .nc": (["emjm", "pkmt5", "--out", "adir.nc", "--samples", 4],
                                      ["--out 'adir.nc' is a folder"]),
    "emjm --out a foreign file": (["emjm", "pkmt5", "--out", "user.nc", "--samples", 4],
                                  ["--out 'user.nc' exists and is not a file pkmerror wrote",
                                   "--force"]),
    "analyze --out .": (["analyze", "pkmt5", "--out", ".", "--samples", 8],
                        ["--out '.' is the working directory"]),
    "analyze --out ..": (["analyze", "pkmt5", "--out", "..", "--samples", 8],
                         ["--out '..' is the working directory or one of its parents"]),
    "analyze --out a foreign folder": (["analyze", "pkmt5", "--out", "adir", "--samples", 8],
                                       ["--out 'adir' is not empty", "keep.dat", "--force"]),
    "analyze --out a file": (["analyze", "pkmt5", "--out", "user.txt", "--samples", 8],
                             ["--out 'user.txt' exists and is not a folder"]),
    "emjm --workers 0": (["emjm", "pkmt5", "--out", "J.nc", "--workers", 0],
                         ["--workers must be >= 1, got 0"]),
    "emjm --workers -2": (["emjm", "pkmt5", "--out", "J.nc", "--workers", -2],
                          ["--workers must be >= 1, got -2"]),
    "emjm --chunk 0": (["emjm", "pkmt5", "--out", "J.nc", "--chunk", 0],
                       ["--chunk must be >= 1, got 0"]),
    "emjm --samples 0": (["emjm", "pkmt5", "--out", "J.nc", "--samples", 0],
                         ["--samples must be >= 1, got 0"]),
    "emjm --sampler halton": (["emjm", "pkmt5", "--out", "J.nc", "--sampler", "halton"],
                              ["--sampler 'halton'", "sobol"]),
    "emjm grid too big": (["emjm", "pkmt5", "--out", "J.nc", "--sampler", "grid",
                           "--samples", 100], ["--samples 100 with --sampler grid", "10000000000"]),
    "analyze --top 0": (["analyze", "pkmt5", "--out", "o", "--top", 0],
                        ["--top must be between 1 and the number of errors of pkmt5 (51), got 0"]),
    "analyze --top 52": (["analyze", "pkmt5", "--out", "o", "--top", 52],
                         ["--top must be between 1", "got 52"]),
    "analyze --samples 1": (["analyze", "pkmt5", "--out", "o", "--samples", 1],
                            ["--samples must be >= 2, got 1"]),
    "analyze --monte-carlo -1": (["analyze", "pkmt5", "--out", "o", "--monte-carlo", -1],
                                 ["--monte-carlo must be >= 0, got -1"]),
    "analyze --validate-poses -1": (["analyze", "pkmt5", "--out", "o", "--validate-poses", -1],
                                    ["--validate-poses must be >= 0, got -1"]),
    "analyze --kappa 0": (["analyze", "pkmt5", "--out", "o", "--kappa", 0],
                          ["--kappa must be > 0, got 0"]),
    "analyze --kappa nan": (["analyze", "pkmt5", "--out", "o", "--kappa", "nan"],
                            ["--kappa must be > 0, got nan"]),
    "ik --pose nan": (["ik", "pkmt5", "--pose", "nan", 0, -800, 0, 0],
                      ["--pose: values must be finite numbers, got nan"]),
    "ik --method bogus": (["ik", "pkmt5", "--method", "bogus", "--pose", 0, 0, -800, 0, 0],
                          ["--method 'bogus'", "closed-form"]),
    "fk --q inf": (["fk", "pkmt5", "--q", 1, 2, "inf", 4, 5], ["--q: values must be finite"]),
    "not an integer": (["check", "pkmt5", "--samples", "many"],
                       ["'--samples'", "integer", "pkmerror check --help"]),
    "unknown option": (["check", "pkmt5", "--sample", 5], ["--sample", "pkmerror check --help"]),
    "emjm --samples 10**9": (["emjm", "pkmt5", "--out", "J.nc", "--samples", 10 ** 9],
                             ["--samples 1000000000", "GB of memory (8.0 GB available)",
                              "GB of disk for 'J.nc' (100.0 GB free)"]),
    "analyze --samples 10**8": (["analyze", "pkmt5", "--out", "o", "--samples", 10 ** 8],
                                ["--samples 100000000", "GB of memory (8.0 GB available)"]),
    "validate --poses 10**5": (["validate", "pkmt5", "--poses", 10 ** 5],
                               ["--poses 100000", "GB of memory (8.0 GB available)"]),
    "analyze --validate-poses 10**5": (["analyze", "pkmt5", "--out", "o", "--validate-poses",
                                        10 ** 5], ["--validate-poses 100000", "GB of memory"]),
    "check --samples 10**12": (["check", "pkmt5", "--samples", 10 ** 12],
                               ["--samples 1000000000000", "GB of memory"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_plain_line_and_touches_nothing(work, small_machine, case):
    args, fragments = CASES[case]
    (work / "adir.nc").mkdir(exist_ok=True)
    (work / "user.nc").write_text("not netCDF: the user's notes")
    before = snapshot(work)
    r = invoke(*args)
    assert_user_error(r, *fragments)
    assert snapshot(work) == before


def test_size_estimates_give_the_sizes(work, small_machine):
    # pkmt5: 51 errors, 5 task coordinates. The file holds J (6 x 51 float32 or float64),
    # X (5 float64) and cond per pose: 1272 bytes, so 10**9 poses in float32 are 1272 GB.
    r = invoke("emjm", "pkmt5", "--out", "J.nc", "--samples", 10 ** 9, "--float32",
               "--chunk", 1000)
    assert_user_error(r, "about 1272.0 GB of disk for 'J.nc' (100.0 GB free)")
    # the poses themselves (5 float64, twice while sampling) are 80 GB
    assert "about 80.0 GB of memory" in r.output
    # within both bounds the estimate does not refuse: 10**5 poses, 0.25 GB on disk
    cli._check_size("--samples", 10 ** 5, memory=2 * 10 ** 5 * 5 * 8,
                    disk=10 ** 5 * (6 * 51 * 8 + 48), where=work / "J.nc")


def test_real_memory_and_disk_are_measured(tmp_path):
    mem = cli._available_memory()
    assert mem is not None and 1e7 < mem < 1e15
    free = cli._available_disk(tmp_path / "not" / "yet" / "J.nc")
    assert free is not None and 0 < free < 1e18


@pytest.mark.parametrize("columns", ["40", "200"])
def test_messages_never_wrap_and_never_read_markup(tmp_path, monkeypatch, columns):
    monkeypatch.setenv("COLUMNS", columns)
    monkeypatch.setattr(cli.console, "width", int(columns))
    # a long path holding Rich markup: printed as it is, on one line
    deep = tmp_path / ("a-long-folder-name-" * 6) / "[bold]x[/bold] [/" / "machine.toml"
    r = invoke("check", deep)
    assert_user_error(r, f"model file '{deep}' not found")
    # a model file whose error message holds brackets: "expected [min, max]"
    bad = tmp_path / "bad.toml"
    text = (Path(__file__).with_name("models") / "fivebar.toml").read_text()
    bad.write_text(text.replace("x = [-100, 100]", "x = 5"))
    r = invoke("check", bad)
    assert_user_error(r, "workspace.x: expected [min, max]")


@pytest.mark.parametrize("columns", [40, 200])
def test_output_paths_and_tables_are_never_split(tmp_path, monkeypatch, columns):
    monkeypatch.setattr(cli.console, "width", columns)
    out = tmp_path / ("long-name-" * 8) / "[red]J[/red].nc"
    r = invoke("emjm", "prs3", "--out", out, "--samples", 4)
    assert r.exit_code == 0, r.output
    assert f"{out}: J (4 poses x 6 x" in r.output.splitlines()[-1]
    r = invoke("check", "pkmt5", "--samples", 8)
    assert r.exit_code == 0, r.output
    rows = [l for l in r.output.splitlines() if "condition number of J_x: median" in l]
    assert len(rows) == 1 and rows[0].rstrip().endswith("│")
    assert any("pkmt5: workspace check (8 uniform random poses, seed 0)" in l
               for l in r.output.splitlines())
    # no terminal: no progress bar, not even its last frame
    assert "IK + J_x over the workspace" not in r.output and "0:00" not in r.output


def test_out_of_memory_is_a_plain_error_and_leaves_nothing(work, monkeypatch):
    from pkmerror.analysis import study

    def exhausted(*args, **kwargs):
        raise MemoryError
    monkeypatch.setattr(study, "run_study", exhausted)
    before = snapshot(work)
    r = invoke("analyze", "pkmt5", "--out", "new/report", "--samples", 8)
    assert_user_error(r, "out of memory", "--samples")
    assert snapshot(work) == before


def test_version_and_help():
    r = invoke("--version")
    assert r.exit_code == 0 and r.output == f"pkmerror {pkmerror.__version__}\n"
    assert pkmerror.__version__ == "0.1.0"
    for cmd in ([], ["check"], ["analyze"], ["emjm"], ["ik"], ["validate"]):
        r = invoke(*cmd, "--help")
        assert r.exit_code == 0, r.output
        assert "<bool>" not in r.output and "Usage: pkmerror" in r.output
        assert "╭" not in r.output                  # plain text, no width-bound boxes
    assert "--force" in invoke("analyze", "--help").output
    assert "MODEL" in invoke("check", "--help").output


def test_no_arguments_prints_the_help():
    r = invoke()
    assert r.exit_code == 2 and "Commands:" in r.output and "analyze" in r.output


def test_python_dash_m_without_a_terminal(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
               COLUMNS="40")
    p = subprocess.run([sys.executable, "-m", "pkmerror", "--version"], env=env,
                       capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    assert p.returncode == 0 and p.stdout == f"pkmerror {pkmerror.__version__}\n", p.stderr
    p = subprocess.run([sys.executable, "-m", "pkmerror", "check", "pkmt5", "--samples", "-5"],
                       env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                       timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr == "error: --samples must be >= 1, got -5\n"


def test_a_folder_named_like_a_built_in_does_not_hide_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "prs3").mkdir()                  # e.g. from analyze prs3 --out prs3
    r = invoke("check", "prs3", "--samples", 4)
    assert r.exit_code == 0, r.output
    assert r.output.startswith("prs3: ")
