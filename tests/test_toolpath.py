"""pkmerror toolpath: the G-code subset, the per-point predictions against pe.emjm and the
exact model, the worst line, and the refusals (named by line, exit 2, nothing written)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.cli.base import app
from pkmerror.errors import InputError
from pkmerror.interop.toolpath import read_blocks

ROOT = Path(__file__).resolve().parents[1]
POCKET = ROOT / "docs" / "examples" / "pkmt5_pocket.nc"
TOOL = np.array([0.0, 0.0, -250.0])
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args], prog_name="pkmerror")


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_modal_words_incremental_inches_and_comments(tmp_path):
    m = pe.load_model("fivebar")
    p = write(tmp_path, "a.nc", "%\n(start) G21 G90\nN1 G0 X10 Y450 ; first\nN2 G1 Y460 F100\n"
                                "G91 X5 (relative)\nG20 Y1\nM30\n%\n")
    blocks = list(read_blocks(p, m))
    assert [b.line for b in blocks] == [3, 4, 5, 6]
    X = np.array([b.X for b in blocks])
    assert np.allclose(X, [[10, 450], [10, 460], [15, 460], [15, 460 + 25.4]])
    # the origin shifts X Y Z of absolute moves only
    X0 = np.array([b.X for b in read_blocks(p, m, origin=(1.0, -2.0, 0.0))])
    assert np.allclose(X0 - X, [[1, -2]] * 4)


@pytest.mark.parametrize("text, message", [
    ("G1 X1 Y450\nG1 X2 Q5\n", "line 2: unknown word Q5"),
    ("G2 X1 Y450\n", "line 1: unsupported word G2"),
    ("G1 X1\n", "line 1: missing axis Y"),
    ("G1 X1 Y450 A5\n", "line 1: axis A (alpha) is not a task coordinate of 'fivebar'"),
    ("G1 X1 Y450 (open\n", "line 1: unclosed comment"),
])
def test_bad_programs_are_named_by_line(tmp_path, text, message):
    p = write(tmp_path, "bad.nc", text)
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        list(read_blocks(p, pe.load_model("fivebar")))


def test_unreachable_block_exit_2_named_by_line_nothing_written(tmp_path):
    p = write(tmp_path, "far.nc", "G1 X0 Y450\nG1 X0 Y460\nG1 X500 Y450\n")
    out = tmp_path / "out"
    r = run("toolpath", "fivebar", p, "--out", out)
    assert r.exit_code == 2
    assert "line 3: unreachable block (x=500, y=450)" in r.output
    assert "Traceback" not in r.output and not out.exists()


@pytest.fixture(scope="module")
def pocket(tmp_path_factory):
    out = tmp_path_factory.mktemp("tp") / "pocket"
    r = run("toolpath", "pkmt5", POCKET, "--out", out, "--origin", "0,0,-800",
            "--tool", "0,0,-250")
    assert r.exit_code == 0, r.output
    return out, r.output


def test_pocket_csv_matches_the_emjm_at_the_same_poses(pocket):
    out, _ = pocket
    m = pe.load_model("pkmt5")
    rows = read_csv(out / "points.csv")
    assert len(rows) > 1000
    cols = [f"{n}_{'deg' if k == 'angle' else 'mm'}" for n, k in zip(m.task_names, m.task_kinds)]
    X = np.array([[float(r[c]) for c in cols] for r in rows])
    X[:, 3:] = np.radians(X[:, 3:])
    # the tilted passes are there: B = 20 and 25 deg, A = 10 deg
    assert {0.0, 20.0, 25.0} <= set(np.round(np.degrees(X[:, 4]), 6))
    assert {0.0, 10.0} == set(np.round(np.degrees(X[:, 3]), 6))
    sub = np.arange(0, len(X), 97)
    J = pe.emjm(m, X[sub])
    R = pe.task_pose(m, X[sub])[:, :3, :3]
    r = R @ TOOL                                               # tool point, base axes
    Jp = J[:, :3] - np.cross(r[:, :, None], J[:, 3:], axis=1)  # dp + dtheta x r, per column
    rms = np.sqrt(np.sum((Jp * m.tolerances) ** 2, axis=(1, 2)) / 3.0)
    got = np.array([float(rows[i]["dp_rms_mm"]) for i in sub])
    assert np.allclose(got, rms, rtol=1e-5)
    bound = np.array([float(rows[i]["dp_bound_mm"]) for i in sub])
    assert np.allclose(bound / got, 2.9677, rtol=1e-3)        # z_{1-0.0015}


def test_the_rms_law_agrees_with_monte_carlo_of_the_linear_model(pocket):
    out, _ = pocket
    m = pe.load_model("pkmt5").with_tool(TOOL)
    row = read_csv(out / "points.csv")[500]
    x = np.array([float(row[f"{n}_{'deg' if k == 'angle' else 'mm'}"])
                  for n, k in zip(m.task_names, m.task_kinds)])
    x[3:] = np.radians(x[3:])
    from pkmerror.core import toolpoint
    J = toolpoint.emjm_at(m, x[None])[0]
    g = np.random.default_rng(0).uniform(-1, 1, (20000, m.n_errors)) * m.tolerances
    dp = g @ J[:3].T
    assert np.sqrt(np.mean(np.sum(dp ** 2, 1))) == pytest.approx(float(row["dp_rms_mm"]),
                                                                  rel=0.02)


def test_worst_line_is_named_and_is_the_csv_maximum(pocket):
    out, output = pocket
    rows = read_csv(out / "points.csv")
    s = json.loads((out / "summary.json").read_text())
    b = np.array([float(r["dp_bound_mm"]) for r in rows])
    lines = np.array([int(r["line"]) for r in rows])
    along = np.array([float(r["along"]) for r in rows])
    # the CSV holds 6 digits: the named point (line, fraction along its block) is a
    # maximum of it (ties within rounding)
    at = (lines == s["worst_line"]) & np.isclose(along, s["worst_along"], rtol=1e-5)
    assert at.sum() == 1 and b[at][0] >= b.max() * (1 - 1e-5)
    assert s["max"] == pytest.approx(b.max(), rel=1e-5)
    assert s["rms"] == pytest.approx(np.sqrt(np.mean(b ** 2)), rel=1e-5)
    assert f"at line {s['worst_line']}" in output
    assert s["tool_point"] == {"name": "tool", "ee_axes_mm": [0.0, 0.0, -250.0]}
    line = POCKET.read_text().splitlines()[s["worst_line"] - 1]
    assert line.startswith(s["worst_block"] + " ") and "G1" in line
    assert (out / "path.png").stat().st_size > 10000


def test_given_errors_give_the_exact_tool_point_deviation(tmp_path):
    m = pe.load_model("fivebar")
    p = write(tmp_path, "p.csv", "# a CSV of poses\nx,y\n-50,420\n0,450\n60,480\n")
    errs = write(tmp_path, "e.toml", "[errors]\n" + "".join(
        f'"{n}" = {0.05 * (-1) ** i}\n' for i, n in enumerate(m.error_names)))
    out = tmp_path / "out"
    r = run("toolpath", "fivebar", p, "--out", out, "--errors", errs, "--tool", "30,0,0")
    assert r.exit_code == 0, r.output
    rows = read_csv(out / "points.csv")
    assert [int(x["line"]) for x in rows] == [3, 4, 5]
    X = np.array([[-50, 420], [0, 450], [60, 480]], float)
    g = np.array([0.05 * (-1) ** i for i in range(m.n_errors)])
    g = np.where(np.array(m.error_kinds) == "angle", np.radians(g), g)
    ik = pe.solve_ik(m, X)
    Ta = pe.solve_fk(m, ik.actuators, g, start=ik).T_ee
    tip = np.array([30.0, 0, 0])
    exact = (Ta[:, :3, :3] @ tip + Ta[:, :3, 3]) - (ik.T_ee[:, :3, :3] @ tip + ik.T_ee[:, :3, 3])
    got = np.array([[float(x[f"dp_{c}_mm"]) for c in "xyz"] for x in rows])
    # the CSV's deviation is the exact pose error moved by dtheta x r: second-order close
    assert np.abs(got - exact).max() < 1e-3 * np.abs(exact).max()
    assert np.abs(exact).max() > 1e-3


def test_a_calibration_gives_the_deviation_of_the_identified_machine(tmp_path):
    from pkmerror.analysis import workspace
    m = pe.load_model("fivebar")
    q = pe.inverse_kinematics(m, workspace.sample(m, 30, "sobol", 1))
    g = np.random.default_rng(0).uniform(-1, 1, m.n_errors) * m.tolerances
    cal = pe.calibrate(m, q, pe.simulate_measurements(m, q, g, sigma=(1e-6, 1e-8), seed=0))
    (tmp_path / "cal").mkdir()
    cal.save(tmp_path / "cal" / "calibration.nc")
    p = write(tmp_path, "p.csv", "X,Y\n-40,430\n30,470\n")
    out = tmp_path / "out"
    r = run("toolpath", "fivebar", p, "--out", out, "--calibration", tmp_path / "cal")
    assert r.exit_code == 0, r.output
    got = np.array([float(x["dp_mm"]) for x in read_csv(out / "points.csv")])
    X = np.array([[-40, 430], [30, 470]], float)
    exact = np.linalg.norm(pe.pose_error(m, X, m.error_vector(cal.errors))[:, :3], axis=1)
    assert np.allclose(got, exact, rtol=1e-5) and exact.min() > 1e-3
    s = json.loads((out / "summary.json").read_text())
    assert s["source"].startswith("calibration ") and s["quantity"] == "exact |dp|"


def test_the_tool_tip_traces_the_same_pocket_at_every_tilt(pocket):
    # the program writes O' = tip - R r + (0, 0, 250): the CSV's poses put the tip (from the
    # exact EE poses) on the pocket grid of scripts/make_pocket.py, 5 mm steps (the block
    # ends: the points along the plunges lie between the levels)
    out, _ = pocket
    m = pe.load_model("pkmt5")
    rows = [r for r in read_csv(out / "points.csv") if float(r["along"]) == 1.0]
    cols = [f"{n}_{'deg' if k == 'angle' else 'mm'}" for n, k in zip(m.task_names, m.task_kinds)]
    X = np.array([[float(r[c]) for c in cols] for r in rows])
    X[:, 3:] = np.radians(X[:, 3:])
    T = pe.task_pose(m, X)
    tip = T[:, :3, :3] @ TOOL + T[:, :3, 3] - [0, 0, -800 - 250]
    tip = tip[tip[:, 2] < 0]                        # the cutting moves, below the part top
    assert np.allclose(tip[:, :2] / 5, np.round(tip[:, :2] / 5), atol=2e-4)
    assert set(np.round(tip[:, 2], 2)) == {-5.0, -10.0, -15.0, -20.0}
    assert tip[:, 0].min() == pytest.approx(-80, abs=1e-3)
    assert tip[:, 1].max() == pytest.approx(60, abs=1e-3)


# --------------------------------------------------------------------------- along a G1 move
def _bound_at(m, X):
    """The 99.7 % bound at O' written from pe.emjm: z sqrt(sum_ij (J_ij t_j)^2 / 3)."""
    J = pe.emjm(m, np.atleast_2d(X))
    return 2.9677 * np.sqrt(np.sum((J[:, :3] * m.tolerances) ** 2, axis=(1, 2)) / 3.0)


def test_a_long_block_is_checked_along_it_and_its_midpoint_is_the_worst(tmp_path):
    """The five-bar's bound along y = 450 mm is largest at x = 0 (checked here from
    pe.emjm): one G1 block from x = -100 to 100 mm is worst at its midpoint, which only
    the points along it see."""
    m = pe.load_model("fivebar")
    ends = np.array([[-100.0, 450.0], [100.0, 450.0]])
    mid = _bound_at(m, [0.0, 450.0])[0]
    assert mid > 1.02 * _bound_at(m, ends).max()           # a real interior maximum
    p = write(tmp_path, "long.nc", "N10 G0 X-100 Y450\nN20 G1 X100 Y450 F500\n")
    r = run("toolpath", "fivebar", p, "--out", tmp_path / "out", "--step", "5")
    assert r.exit_code == 0, r.output
    rows = read_csv(tmp_path / "out" / "points.csv")
    assert len(rows) == 1 + 40                     # the G0 end, then 200 mm in 5 mm pieces
    assert [int(x["line"]) for x in rows] == [1] + [2] * 40
    along = np.array([float(x["along"]) for x in rows[1:]])
    assert np.allclose(along, np.arange(1, 41) / 40)
    xs = np.array([float(x["x_mm"]) for x in rows[1:]])
    assert np.allclose(xs, -100 + 200 * along) and all(x["y_mm"] == "450" for x in rows)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["worst_line"] == 2 and s["worst_block"] == "N20"
    assert s["worst_along"] == pytest.approx(0.5) and s["blocks"] == 2 and s["points"] == 41
    assert s["max"] == pytest.approx(mid, rel=1e-4)
    assert "line 2 (N20), 50% along it" in r.output
    # the block ends alone miss it
    r0 = run("toolpath", "fivebar", p, "--out", tmp_path / "ends", "--step", "0")
    s0 = json.loads((tmp_path / "ends" / "summary.json").read_text())
    assert r0.exit_code == 0 and s0["points"] == 2 and s0["max"] < mid / 1.02


def test_angles_interpolate_linearly_and_g0_is_not_sampled(tmp_path):
    m = pe.load_model("pkmt5")
    p = write(tmp_path, "t.nc", "G0 X0 Y0 Z-800 A0 B0\nG0 X50\nG1 X60 B20\nG1 Y3\n")
    b = list(read_blocks(p, m, step=5.0))
    lines = [x.line for x in b]
    # G0 moves: their end only; the G1 of 10 mm and 20 deg: 20 pieces (1 deg each); 3 mm: 1
    assert lines == [1, 2] + [3] * 20 + [4]
    X = np.array([x.X for x in b[2:22]])
    f = np.arange(1, 21) / 20
    assert np.allclose(X[:, 0], 50 + 10 * f) and np.allclose(np.degrees(X[:, 4]), 20 * f)
    assert [x.along for x in b[2:22]] == pytest.approx(list(f))
    assert all(np.array_equal(x.end, b[21].X) for x in b[2:21]) and b[21].end is None
    # without a step: the block ends, as before
    assert [x.line for x in read_blocks(p, m)] == [1, 2, 3, 4]
    with pytest.raises(InputError, match="--step: expected a spacing >= 0 mm"):
        list(read_blocks(p, m, step=-1))


def test_an_unreachable_point_inside_a_block_is_named_with_its_block(tmp_path):
    p = write(tmp_path, "far.nc", "G1 X0 Y450\nG1 X300 Y450\n")
    r = run("toolpath", "fivebar", p, "--out", tmp_path / "o")
    assert r.exit_code == 2 and not (tmp_path / "o").exists()
    assert "line 2: unreachable block (x=300, y=450): outside the workspace at 35% along it " \
           "(x=105, y=450)" in r.output


def test_a_semicolon_inside_parentheses_is_part_of_the_comment(tmp_path):
    m = pe.load_model("fivebar")
    p = write(tmp_path, "c.nc", "(a; b) G1 X1 Y450 ; rest (x\nG1 X2 (c) Y451\n")
    assert [b.X.tolist() for b in read_blocks(p, m)] == [[1.0, 450.0], [2.0, 451.0]]


def test_a_step_too_small_for_a_long_move_is_refused_by_line(tmp_path):
    p = write(tmp_path, "s.nc", "G1 X-100 Y450\nG1 X100 Y450\n")
    with pytest.raises(InputError, match=r"line 2: the move needs 2e\+11 points at --step "
                                         r"1e-09 mm \(at most 10,000,000 a block\)"):
        list(read_blocks(p, pe.load_model("fivebar"), step=1e-9))
