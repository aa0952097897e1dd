"""``pkmerror calibrate | plan | simulate-measurements`` and ``ik --calibration``, and every
defect of the measurement file (docs/calibration.md): a clear one-line error naming the row
and the column, exit 2, and nothing written."""
from __future__ import annotations

import re

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.calibration import identification as C
from pkmerror.cli.base import app

TOOL = "0,0,-250"


def run(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env=env)


@pytest.fixture(scope="module")
def measured(pkmt5):
    """Text of a full-pose measurement file of pkmt5 with some errors, 12 poses."""
    g = {"L2.rail.y": 0.3, "L1.A1.x": -0.2, "L3.link2.len": 0.4, "L2.rail.rz": np.radians(0.05)}
    q = pe.inverse_kinematics(pkmt5, pe.sample_workspace(pkmt5, 12, "random", 3))
    T = C.simulate_measurements(pkmt5, q, g, seed=1)
    return C.format_measurements(pkmt5, q, T, comment="test file"), q, g


def _lines(text):
    return text.splitlines()


def test_measurement_file_round_trip(pkmt5, measured):
    text, q, _ = measured
    d = C.parse_measurements(pkmt5, text)
    np.testing.assert_allclose(d["q"], q, rtol=1e-9)
    assert d["kind"] == "pose" and d["measured"].shape == (12, 4, 4)
    assert list(d["rows"][:2]) == [3, 4]          # comment and header before


def test_plan_simulate_calibrate_ik(pkmt5, tmp_path):
    poses = tmp_path / "poses.csv"
    r = run("plan", "pkmt5", "--n", 16, "--candidates", 64, "--out", poses)
    assert r.exit_code == 0, r.output
    assert "criterion D" in r.output and poses.exists()
    (tmp_path / "E.toml").write_text('[errors]\n"L2.rail.y" = 0.3\n"L2.rail.rz" = 0.05\n'
                                     '"L1.A1.x" = -0.2\n"L3.link2.len" = 0.4\n')
    M = tmp_path / "M.csv"
    r = run("simulate-measurements", "pkmt5", "--errors", tmp_path / "E.toml", "--poses",
            poses, "--points", TOOL, "--registration", "2000,100,-300,0,0,30", "--out", M)
    assert r.exit_code == 0, r.output
    out = tmp_path / "cal"
    r = run("calibrate", "pkmt5", M, "--out", out, "--points", TOOL, "--frame", "unknown",
            "--tolerance", "L2.rail.rz=0.5")
    assert r.exit_code == 0, r.output
    assert "L2.rail.rz,angle," in (out / "errors.csv").read_text()
    row = [ln for ln in (out / "errors.csv").read_text().splitlines()
           if ln.startswith("L2.rail.rz,")][0].split(",")
    assert float(row[5]) == pytest.approx(0.5)                  # prior std, deg
    for f in ("calibration.nc", "calibration.toml", "errors.csv", "identifiability.csv",
              "residuals.csv", "report.html", "residual_histogram.png",
              "residual_per_measurement.png", "residual_vs_pose.png"):
        assert (out / f).exists(), f
    m = re.search(r"after ([\d.e-]+) mm", r.output)
    assert m and float(m.group(1)) < 0.03
    head = (out / "errors.csv").read_text().splitlines()
    assert head[0].startswith("error,kind,value,unit") and len(head) == pkmt5.n_errors + 1
    assert ",deg," in (out / "errors.csv").read_text()
    # ik with the calibration: the compensated commands of the library
    cal = pe.load_calibration(out / "calibration.nc")
    X = np.array([50, -40, -780, np.radians(8), np.radians(35)])
    want = pe.inverse_kinematics(pkmt5, X, errors=cal.errors)
    r = run("ik", "pkmt5", "--calibration", out, "--pose", 50, -40, -780, 8, 35)
    assert r.exit_code == 0, r.output
    got = [float(v) for v in re.findall(r"│\s*(-?\d+\.\d+)\s*│\s*mm", r.output)]
    np.testing.assert_allclose(got, want, atol=2e-6)
    nominal = pe.inverse_kinematics(pkmt5, X)
    assert np.max(np.abs(want - nominal)) > 0.05


def _bad(tmp_path, text, *extra, env=None):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    out = tmp_path / "never"
    r = run("calibrate", "pkmt5", f, "--out", out, *extra, env=env)
    assert r.exit_code == 2, r.output
    assert not out.exists()
    assert not any(p.name.startswith(".never") for p in tmp_path.iterdir())
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "Traceback" not in r.output
    return err[0]


def _edit(text, row, col, value):
    """Replace the field of file row ``row`` (1-based line) in column name ``col``."""
    lines = _lines(text)
    header = [ln for ln in lines if not ln.startswith("#")][0].split(",")
    j = header.index(col)
    f = lines[row - 1].split(",")
    f[j] = value
    lines[row - 1] = ",".join(f)
    return "\n".join(lines) + "\n"


def test_missing_column(tmp_path, measured):
    text = measured[0].replace("L2.Pb,", "Pb_typo,", 1)
    msg = _bad(tmp_path, text)
    assert "header (row 2)" in msg and "missing column 'L2.Pb'" in msg


def test_missing_measurement_column(tmp_path, measured):
    lines = _lines(measured[0])
    cut = [",".join(ln.split(",")[:-1]) if not ln.startswith("#") else ln for ln in lines]
    msg = _bad(tmp_path, "\n".join(cut) + "\n")
    assert "missing column 'rz'" in msg


def test_unknown_column(tmp_path, measured):
    lines = _lines(measured[0])
    lines = [ln if ln.startswith("#") else ln + (",temp" if "L1.P4" in ln else ",21.5")
             for ln in lines]
    msg = _bad(tmp_path, "\n".join(lines) + "\n")
    assert "column 12" in msg and "unknown column 'temp'" in msg


def test_nan(tmp_path, measured):
    msg = _bad(tmp_path, _edit(measured[0], 5, "y", "nan"))
    assert "row 5" in msg and "column 'y'" in msg and "finite" in msg


def test_not_a_number(tmp_path, measured):
    msg = _bad(tmp_path, _edit(measured[0], 7, "L3.Pa", "12,5".replace(",", ";")))
    assert "row 7" in msg and "column 'L3.Pa'" in msg and "'12;5' is not a number" in msg


def test_actuator_outside_its_range(tmp_path, measured):
    msg = _bad(tmp_path, _edit(measured[0], 4, "L1.P4", "3000"))
    assert "row 4" in msg and "column 'L1.P4'" in msg and "outside the actuator range" in msg


def test_duplicate_rows(tmp_path, measured):
    lines = _lines(measured[0])
    lines.append(lines[4])
    msg = _bad(tmp_path, "\n".join(lines) + "\n")
    assert f"row {len(lines)} repeats" in msg and "row 5" in msg


def test_fewer_measurements_than_identifiable_parameters(tmp_path, measured):
    lines = _lines(measured[0])[:2 + 5]           # comment, header, 5 poses = 30 values
    msg = _bad(tmp_path, "\n".join(lines) + "\n")
    assert "5 measurement rows give 30 values" in msg and "42 parameters" in msg


def test_ragged_row_and_points_mismatch(tmp_path, measured):
    lines = _lines(measured[0])
    lines[3] = lines[3] + ",1"
    msg = _bad(tmp_path, "\n".join(lines) + "\n")
    assert "row 4 has 12 fields" in msg
    msg = _bad(tmp_path, measured[0], "--points", TOOL)
    assert "full poses" in msg


def test_errors_do_not_wrap(tmp_path, measured):
    msg = _bad(tmp_path, _edit(measured[0], 5, "y", "nan"), env={"COLUMNS": "40"})
    assert "row 5" in msg and "column 'y'" in msg


def test_option_errors(tmp_path, measured):
    f = tmp_path / "m.csv"
    f.write_text(measured[0])
    r = run("calibrate", "pkmt5", f, "--out", tmp_path / "o", "--sigma", "0.01")
    assert r.exit_code == 2 and "--sigma" in r.output
    r = run("calibrate", "pkmt5", f, "--out", tmp_path / "o", "--frame", "tracker")
    assert r.exit_code == 2 and "--frame" in r.output
    r = run("calibrate", "pkmt5", f, "--out", tmp_path / "o", "--tolerance", "L2.rail.y=-1")
    assert r.exit_code == 2 and "L2.rail.y" in r.output
    r = run("plan", "pkmt5", "--n", 0, "--out", tmp_path / "p.csv")
    assert r.exit_code == 2 and "--n must be >= 1" in r.output
    (tmp_path / "E.toml").write_text('"L9.nothing" = 1\n')
    r = run("simulate-measurements", "pkmt5", "--errors", tmp_path / "E.toml", "--poses", f,
            "--out", tmp_path / "s.csv")
    assert r.exit_code == 2 and "L9.nothing" in r.output
    assert not (tmp_path / "s.csv").exists() and not (tmp_path / "o").exists()


def test_ik_with_a_missing_or_foreign_calibration(tmp_path, pkmt5):
    r = run("ik", "pkmt5", "--calibration", tmp_path / "nothing.nc", "--pose", 0, 0, -800, 0, 0)
    assert r.exit_code == 2 and "nothing.nc" in r.output and "Traceback" not in r.output
    m = pe.load_model("prs3")
    q = pe.inverse_kinematics(m, pe.sample_workspace(m, 10, "random", 1))
    C.calibrate(m, q, C.simulate_measurements(m, q, None)).save(tmp_path / "prs3.nc")
    r = run("ik", "pkmt5", "--calibration", tmp_path / "prs3.nc", "--pose", 0, 0, -800, 0, 0)
    assert r.exit_code == 2 and "other errors" in r.output
