"""The command line: ``pkmerror analyze`` end to end, its input errors, and ``validate``.

The figures of the report are rendered for real in tests/test_report.py; here the figure
renderers are replaced by writers of a 1 x 1 PNG so that the command runs in seconds.
"""
from __future__ import annotations

import base64
import re
import signal
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pkmerror.analysis import report
from pkmerror.cli.base import app
from fakes import interrupted_run


TINY_PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk"
                            "YPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==")
FAST = ["--samples", "64", "--monte-carlo", "10", "--validate-poses", "2"]


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def fast_figures(monkeypatch):
    def fake(*args, **kwargs):
        path = next(a for a in args if isinstance(a, Path) and a.suffix == ".png")
        path.write_bytes(TINY_PNG)
    for name in ("figure_ssi", "figure_variance", "figure_maps", "figure_histograms",
                 "figure_comparison", "figure_monte_carlo", "figure_mechanism"):
        monkeypatch.setattr(report, name, fake)


def flat(text: str) -> str:
    """HTML breaks lines where it likes; compare with the whitespace collapsed."""
    return re.sub(r"\s+", " ", text)


def test_analyze_writes_the_report(runner, fast_figures, tmp_path):
    out = tmp_path / "study"
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), *FAST])
    assert res.exit_code == 0, res.output + repr(res.exception)
    html = (out / "report.html").read_text()
    assert "pkmerror analyze pkmt5" in html
    assert "64 scrambled" in flat(html) and "Monte Carlo 10 draws" in flat(html)
    for sub, name in (("figures", "fig4_ssi_panels.png"), ("tables", "variance_shares.csv"),
                      ("data", "emjm.nc"), ("data", "assembly_vital.glb")):
        assert (out / sub / name).is_file()
    # nothing but the report folder is left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]
    text = flat(res.output)
    assert "variance ranking vital:" in text and "seed ranking vital:" in text
    assert "virtual assembly at home" in text
    assert "report.html" in text
    # the zero-effect errors are never vital
    vital = text.split("variance ranking vital:")[1].split("accuracy design")[0]
    for e in ("L1.R1.rx", "L1.U.perp", "L2.C.out", "L3.C.out"):
        assert e not in vital


@pytest.mark.parametrize("kappa", ["0", "-2"])
def test_analyze_refuses_a_bad_kappa(runner, tmp_path, kappa):
    out = tmp_path / "study"
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), "--kappa", kappa, *FAST])
    assert res.exit_code == 2, res.output
    assert res.output == f"error: --kappa must be > 0, got {float(kappa)}\n"
    assert list(tmp_path.iterdir()) == []


def test_analyze_refuses_an_unknown_model(runner, tmp_path):
    res = runner.invoke(app, ["analyze", "no_such_machine", "--out", str(tmp_path / "s"), *FAST])
    assert res.exit_code == 2, res.output
    text = flat(res.output)
    assert "no built-in model 'no_such_machine'" in text and "pkmt5" in text
    assert list(tmp_path.iterdir()) == []


def test_analyze_failure_in_the_study_leaves_nothing(runner, tmp_path, monkeypatch):
    # an input error found deep in the study: exit 2, no folder and no temporary left
    from pkmerror.analysis import study
    from pkmerror.errors import InputError

    def failing(m, **kw):
        kw["progress"]("halfway", 0.5)
        raise InputError("injected: tolerance of L1.A1.x is not finite")

    monkeypatch.setattr(study, "run_study", failing)
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(tmp_path / "a" / "s"), *FAST])
    assert res.exit_code == 2, res.output
    assert res.output == "error: injected: tolerance of L1.A1.x is not finite\n"
    assert list(tmp_path.iterdir()) == []


def test_analyze_unwritable_output(runner, tmp_path):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "study"
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), *FAST])
    assert res.exit_code == 2, res.output
    assert res.output == f"error: --out '{out}' is not writable: Not a directory\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_validate_prints_the_slope(runner):
    res = runner.invoke(app, ["validate", "pkmt5", "--poses", "3"])
    assert res.exit_code == 0, res.output + repr(res.exception)
    text = flat(res.output)
    m = re.search(r"log-log slope: position ([-\d.]+), orientation ([-\d.]+)", text)
    assert m, text[-500:]
    assert float(m.group(1)) == pytest.approx(2.0, abs=0.2)
    assert float(m.group(2)) == pytest.approx(2.0, abs=0.2)
    worst = float(re.search(r"worst relative difference over non-zero columns: (\S+)",
                            text).group(1))
    assert worst < 1e-6


def test_analyze_tolerance_option(tmp_path, monkeypatch):
    import pkmerror.analysis.study as study_mod
    from typer.testing import CliRunner
    from pkmerror.cli.base import app

    seen = {}
    real = study_mod.run_study

    def spy(m, **kw):
        seen.update(kw)
        return real(m, **kw)

    monkeypatch.setattr(study_mod, "run_study", spy)
    import pkmerror.analysis.report as report_mod
    monkeypatch.setattr(report_mod, "write_report", lambda st, out, command="", tmp=None: (
        (tmp / "summary.md").write_text("stub")))
    r = CliRunner().invoke(app, ["analyze", "pkmt5", "--out", str(tmp_path / "o"), "--samples",
                                 "32", "--monte-carlo", "2", "--validate-poses", "0",
                                 "--tolerance", "L2.rail.ry=0.05", "--tolerance", "L1.A1.x=0.2"])
    assert r.exit_code == 0, r.output
    assert seen["tolerances"]["L2.rail.ry"] == pytest.approx(np.radians(0.05))   # deg -> rad
    assert seen["tolerances"]["L1.A1.x"] == 0.2                                   # mm
    for bad, msg in ((["--tolerance", "L9.nope=1"], "L9.nope"),
                     (["--tolerance", "L1.A1.x=-1"], "L1.A1.x"),
                     (["--tolerance", "L1.A1.x"], "NAME=VALUE")):
        r = CliRunner().invoke(app, ["analyze", "pkmt5", "--out", str(tmp_path / "p"), *bad])
        assert r.exit_code == 2 and msg in r.output and r.output.count("\n") == 1, r.output
        assert not (tmp_path / "p").exists()


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


def test_a_user_file_in_the_output_folder_survives(runner, fast_figures, tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    (out / "notes.txt").write_text("the user's notes")
    (out / "report.html").write_text("the user's own page")
    before = snapshot(tmp_path)
    # refused without --force: nothing written, nothing deleted
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), *FAST])
    assert res.exit_code == 2, res.output
    assert res.output.startswith(f"error: --out '{out}' is not empty and was not written by "
                                 f"pkmerror") and "--force" in res.output
    assert snapshot(tmp_path) == before
    # with --force, a foreign file of the name of ours is never overwritten
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), "--force", *FAST])
    assert res.exit_code == 2 and "would replace report.html" in res.output, res.output
    assert snapshot(tmp_path) == before
    (out / "report.html").unlink()
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), "--force", *FAST])
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert (out / "notes.txt").read_text() == "the user's notes"
    assert (out / "report.html").is_file() and (out / "figures" / "fig4_ssi_panels.png").is_file()
    # again, with --force: the earlier report is replaced, the notes stay
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), "--force", *FAST])
    assert res.exit_code == 0, res.output
    assert (out / "notes.txt").read_text() == "the user's notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


def test_an_earlier_report_is_replaced_without_force(runner, fast_figures, tmp_path):
    out = tmp_path / "study"
    assert runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), *FAST]).exit_code == 0
    (out / "figures" / "stale.png").write_bytes(TINY_PNG)       # not in the manifest
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), *FAST])
    assert res.exit_code == 2 and "figures/stale.png" in res.output, res.output
    (out / "figures" / "stale.png").unlink()
    first = snapshot(out)
    res = runner.invoke(app, ["analyze", "pkmt5", "--out", str(out), "--seed", "3", *FAST])
    assert res.exit_code == 0, res.output
    second = snapshot(out)
    assert second.keys() == first.keys()
    assert second["tables/variance_shares.csv"] != first["tables/variance_shares.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


def test_analyze_refuses_the_working_directory(runner, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "precious.txt").write_text("x")
    for out in (".", str(tmp_path), str(tmp_path.parent)):
        res = runner.invoke(app, ["analyze", "pkmt5", "--out", out, "--force", *FAST])
        assert res.exit_code == 2, res.output
        assert "is the working directory or one of its parents" in res.output
    assert snapshot(tmp_path) == {"precious.txt": b"x"}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_analyze_interrupted_leaves_nothing(tmp_path, sig):
    # a real run in a subprocess, interrupted once its temporary folder exists
    rc, stdout, stderr = interrupted_run(
        ["analyze", "pkmt5", "--out", str(tmp_path / "new" / "study"), "--samples", "20000"],
        lambda: bool(list(tmp_path.glob("new/.study.tmp-*"))), sig)
    assert rc != 0, stdout
    assert "Traceback" not in stderr, stderr
    assert list(tmp_path.iterdir()) == []          # not even the parent folder it made
