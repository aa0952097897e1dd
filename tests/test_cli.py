"""Tests of the command line (``pkmerror.cli.base``) through Typer's CliRunner."""
from __future__ import annotations

import re

import numpy as np
import pytest
from typer.testing import CliRunner

from pkmerror.cli.base import app

runner = CliRunner()

Q_REF = [1429.665, -895.808, 616.984, -958.747, 550.132]     # pkmt5.md, reference pose
R_REF = [[0.812620, 0.130506, 0.567994], [-0.061452, 0.988360, -0.139173],
         [-0.579546, 0.078191, 0.811180]]


def run(*args):
    return runner.invoke(app, [str(a) for a in args], prog_name="pkmerror")


def text(result):
    """stdout and stderr together (click >= 8.2 captures both into ``output``)."""
    return result.output


def actuator_table(out):
    """{name: value} from the rows of the ik table."""
    return {m.group(1): float(m.group(2))
            for m in re.finditer(r"(L\w\.\w+)\s*│\s*(-?\d+\.\d+)\s*│\s*(mm|deg)", out)}


def pose_matrix(out):
    """The 3 x 4 (R | O') matrix printed by ik and fk."""
    block = out[out.index("[["):]
    rows = re.findall(r"\[\s*([^\[\]]+)\]", block)[:3]
    return np.array([[float(v) for v in r.split()] for r in rows])


def test_ik_reference_pose():
    r = run("ik", "pkmt5", "--pose", 50, -40, -780, 8, 35)
    assert r.exit_code == 0, text(r)
    assert "1429.66" in r.output
    q = actuator_table(r.output)
    assert list(q) == ["L1.P4", "L2.Pa", "L2.Pb", "L3.Pa", "L3.Pb"]
    assert r.output.count("│ mm") == 5
    np.testing.assert_allclose(list(q.values()), Q_REF, atol=5e-4)
    T = pose_matrix(r.output)
    np.testing.assert_allclose(T[:, :3], R_REF, atol=5e-7)
    np.testing.assert_allclose(T[:, 3], [50, -40, -780], atol=1e-6)


def test_ik_numerical_method_agrees():
    a = actuator_table(run("ik", "pkmt5", "--pose", 50, -40, -780, 8, 35).output)
    r = run("ik", "pkmt5", "--method", "numerical", "--pose", 50, -40, -780, 8, 35)
    assert r.exit_code == 0, text(r)
    b = actuator_table(r.output)
    np.testing.assert_allclose(list(b.values()), list(a.values()), atol=2e-6)


def test_fk_round_trip():
    q = actuator_table(run("ik", "pkmt5", "--pose", -120, 90, -850, -10, 60).output)
    assert len(q) == 5
    r = run("fk", "pkmt5", "--q", *[f"{v:.6f}" for v in q.values()])
    assert r.exit_code == 0, text(r)
    assert "closure residual" in r.output
    T = pose_matrix(r.output)
    # the printed actuators carry 6 decimals: the pose comes back to ~1e-5 mm
    np.testing.assert_allclose(T[:, 3], [-120, 90, -850], atol=1e-4)
    k = T[:, 2]
    a, b = np.radians(-10), np.radians(60)
    np.testing.assert_allclose(k, [np.cos(a) * np.sin(b), -np.sin(a), np.cos(a) * np.cos(b)],
                               atol=1e-6)


def test_check_samples():
    r = run("check", "pkmt5", "--samples", 50)
    assert r.exit_code == 0, text(r)
    assert re.search(r"reachable poses\s*│\s*50 / 50", r.output), r.output
    assert "51 named errors (9 angle, 42 length)" in r.output
    assert "condition number of J_x: median" in r.output
    assert re.search(r"singular poses \(cond ≥ 1e8\)\s*│\s*0 / 50", r.output), r.output
    assert "singular (" not in r.output


def test_check_reports_a_singular_workspace(monkeypatch):
    # J_x made singular at every other pose (condition number 1e40): printed as such, not
    # as a 40-digit number, and check exits 1
    from pkmerror.core import errormodel
    real = errormodel.emjm

    seen = []

    def singular(m, X, **kw):
        J, c = real(m, X, **kw)
        c = np.array(c, dtype=float)
        c[X[:, 0] > 0] = 1e40              # singular wherever x > 0 mm
        seen.extend(X[:, 0] > 0)
        return J, c

    monkeypatch.setattr(errormodel, "emjm", singular)
    r = run("check", "pkmt5", "--samples", 20)
    k = int(np.sum(seen))
    assert len(seen) == 20 and 0 < k < 20
    assert r.exit_code == 1, text(r)
    assert re.search(r"condition number of J_x: max\s*│\s*singular \(≥1e8\)", r.output)
    assert re.search(r"condition number of J_x: min\s*│\s*\d+\.\d{3}\s*│", r.output)
    assert re.search(rf"singular poses \(cond ≥ 1e8\)\s*│\s*{k} / 20", r.output), r.output
    assert f"J_x is singular at {k} of 20 reachable poses" in r.output
    assert not re.search(r"\d{12,}", r.output)
    from pkmerror.cli.base import _cond_text
    assert _cond_text(99999999.0) == "99999999.000"
    assert _cond_text(1e8) == _cond_text(np.inf) == _cond_text(np.nan) == "singular (≥1e8)"


def test_model_file_path_and_R_actuators_in_degrees(fivebar_path):
    r = run("ik", fivebar_path, "--pose", 0, 450)
    assert r.exit_code == 0, text(r)
    assert "fivebar: inverse kinematics" in r.output
    q = actuator_table(r.output)
    # elbow-out five-bar at (0, 450): 120.3176 and 59.6824 deg, printed in deg as fk reads them
    np.testing.assert_allclose(list(q.values()), [120.317553, 59.682447], atol=2e-6)
    assert re.search(r"LA\.R1\s*│\s*120\.3\d+\s*│\s*deg", r.output), r.output
    f = run("fk", fivebar_path, "--q", *[f"{v:.6f}" for v in q.values()])
    assert f.exit_code == 0, text(f)
    np.testing.assert_allclose(pose_matrix(f.output)[:, 3], [0, 450, 0], atol=1e-3)


@pytest.mark.parametrize("cmd", [["ik", "--pose", 0, 0, -800, 0, 0], ["fk", "--q", 1, 2, 3, 4, 5],
                                 ["check", "--samples", 5], ["validate", "--poses", 2]])
def test_bad_model_path(tmp_path, cmd):
    missing = tmp_path / "nowhere" / "machine.toml"
    r = run(cmd[0], missing, *cmd[1:])
    assert r.exit_code == 2, text(r)
    # one plain line, never wrapped whatever the path length or the terminal width
    assert text(r) == f"error: model file '{missing}' not found\n"


def test_bad_builtin_name():
    r = run("ik", "pkmt9", "--pose", 0, 0, -800, 0, 0)
    assert r.exit_code == 2
    assert text(r).startswith("error: no built-in model 'pkmt9' (built-in: ")


def test_invalid_model_file(tmp_path, fivebar_path):
    p = tmp_path / "bad.toml"
    p.write_text(fivebar_path.read_text().replace('type = "R"', 'type = "Q"', 1))
    r = run("check", p, "--samples", 5)
    assert r.exit_code == 2
    out = text(r)
    assert out.count("\n") == 1 and out.startswith("error: ")
    assert "unknown joint type 'Q'" in out and "joint[0] (R1).type" in out


def test_bad_pose_arguments():
    r = run("ik", "pkmt5", "--pose", 0, 0, -800)
    assert r.exit_code == 2
    assert text(r) == "error: --pose needs 5 values (x, y, z, alpha, beta), got 3\n"
    r = run("ik", "pkmt5", "--pose", 0, 0, -1000, 0, 0)
    assert r.exit_code == 2
    assert "outside the workspace" in text(r) and text(r).count("\n") == 1
    r = run("fk", "pkmt5", "--q", 1, 2)
    assert r.exit_code == 2
    assert text(r).startswith("error: --q needs 5 values")
