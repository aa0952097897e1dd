"""The tool point: dp_tool = dp + dtheta x r, against the exact nonlinear model, and the
point stated by the analyses that rank dp."""
from __future__ import annotations

import numpy as np
import pytest

import pkmerror
from pkmerror.core import kinematics, toolpoint
from pkmerror.analysis import workspace
from pkmerror.errors import InputError
from pkmerror.core.errormodel import emjm

R_TOOL = np.array([12.0, -30.0, -250.0])        # mm, EE axes: a long tool, off-axis


def exact_tool_error(m, X, g, r_local):
    """Exact displacement of the EE point r_local (mm) when the machine with errors g is
    driven by the nominal actuators: from the exact FK poses, nothing linearised."""
    ik = kinematics.solve_ik(m, X)
    fk = kinematics.solve_fk(m, ik.actuators, g, start=ik)
    Tn, Ta = ik.T_ee, fk.T_ee
    return (Ta[:, :3, :3] @ r_local + Ta[:, :3, 3]) - (Tn[:, :3, :3] @ r_local + Tn[:, :3, 3])


@pytest.fixture(scope="module")
def poses(pkmt5):
    return workspace.sample(pkmt5, 6, "random", seed=3)


def test_shift_of_the_exact_pose_error_is_the_exact_tool_error_to_second_order(pkmt5, poses):
    rng = np.random.default_rng(1)
    direction = rng.uniform(-1, 1, pkmt5.n_errors) * pkmt5.tolerances
    ik = kinematics.solve_ik(pkmt5, poses)
    gaps = []
    for s in (1.0, 0.5, 0.25):
        g = s * direction
        exact = exact_tool_error(pkmt5, poses, g, R_TOOL)
        dX = kinematics.pose_error(pkmt5, poses, g, ik=ik)            # at O'
        moved = toolpoint.shift(dX, ik.T_ee, R_TOOL)[:, :3]
        # the identity holds for the first-order parts: the gap is second order
        gaps.append(np.abs(moved - exact).max())
        assert np.abs(exact).max() > 1e-3                              # not a trivial case
    slope = np.log2(gaps[0] / gaps[1]), np.log2(gaps[1] / gaps[2])
    assert min(slope) > 1.8, (gaps, slope)


def test_emjm_at_the_tool_point_matches_finite_differences_of_the_exact_model(pkmt5, poses):
    J = toolpoint.emjm_at(pkmt5, poses, tool=R_TOOL)
    h = 1e-5
    for j in (0, 7, 20, pkmt5.n_errors - 1):
        e = np.zeros(pkmt5.n_errors)
        e[j] = h
        fd = (exact_tool_error(pkmt5, poses, e, R_TOOL)
              - exact_tool_error(pkmt5, poses, -e, R_TOOL)) / (2 * h)
        scale = max(np.abs(fd).max(), 1e-6)
        assert np.abs(J[:, :3, j] - fd).max() < 1e-5 * scale + 1e-9, pkmt5.error_names[j]
        # the orientation rows do not depend on the point
        assert np.allclose(J[:, 3:, j], emjm(pkmt5, poses)[:, 3:, j])


def test_rotation_about_the_tool_axis_moves_an_off_axis_point_by_r_times_angle():
    # dtheta = a about base z with the EE at identity: a point at (L, 0, 0) moves by a L along y
    E = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1e-4]])
    out = toolpoint.shift(E, np.eye(4)[None], [100.0, 0.0, 0.0])
    assert np.allclose(out[0, :3], [0.0, 1e-2, 0.0]) and np.allclose(out[0, 3:], E[0, 3:])


def test_o_prime_is_the_identity_and_bad_points_are_refused(pkmt5, poses):
    J = emjm(pkmt5, poses)
    assert np.array_equal(toolpoint.emjm_at(pkmt5, poses), J)
    with pytest.raises(InputError, match="--tool"):
        toolpoint.parse_tool("1,2")
    with pytest.raises(InputError, match="tool point"):
        pkmt5.with_tool([0, 0, np.nan])


def test_tool_table_of_the_model_format():
    from pkmerror.core.model import MACHINES
    from pkmerror.errors import ModelError
    text = (MACHINES / "prs3.toml").read_text()
    m = pkmerror.loads_model(text + '\n[tool]\npoint = [0, 0, "-2*50"]\nname = "probe"\n')
    assert np.allclose(m.tool, [0, 0, -100]) and m.tool_name == "probe"
    assert toolpoint.describe(m) == {"name": "probe", "ee_axes_mm": [0.0, 0.0, -100.0]}
    # the kinematics do not change: same fingerprint as without the table
    assert m.fingerprint == pkmerror.loads_model(text).fingerprint
    with pytest.raises(ModelError, match="tool: missing required field 'point'"):
        pkmerror.loads_model(text + '\n[tool]\nname = "probe"\n')
    with pytest.raises(ModelError, match="tool.pont: unknown key; did you mean 'point'"):
        pkmerror.loads_model(text + '\n[tool]\npont = [0, 0, 1]\n')


def test_the_study_ranks_at_the_tool_point_and_states_it():
    from pkmerror.analysis.study import conclusions, run_study
    m = pkmerror.load_model("prs3").with_tool([0.0, 0.0, -150.0])
    st = run_study(m, n_samples=16, monte_carlo=0, validate_poses=0, grid=(5, 4))
    ik = kinematics.solve_ik(m, st.X)
    J0 = emjm(m, st.X, ik=ik)
    assert np.allclose(st.J, toolpoint.shift(J0, ik.T_ee, m.tool, axis=-2))
    assert not np.allclose(st.J[:, :3], J0[:, :3])
    c = conclusions(st)
    assert c["tool_point"] == {"name": "tool", "ee_axes_mm": [0.0, 0.0, -150.0]}
    assert c["unreachable_poses"]["count"] == 0


def test_validate_checks_the_emjm_at_the_tool_point_against_the_exact_model():
    from pkmerror.analysis import validation
    m = pkmerror.load_model("prs3").with_tool([20.0, 0.0, -200.0])
    res = validation.validate(m, n_poses=4, seed=1)
    assert res["worst_rel"] < 1e-6
    assert abs(res["slope_position"] - 2) < 0.1
    # the finite differences are of the tool point's exact motion: they differ from O''s
    J0 = validation.finite_difference_emjm(pkmerror.load_model("prs3"), res["X"])
    Jt = validation.finite_difference_emjm(m, res["X"])
    assert np.abs(Jt[:, :3] - J0[:, :3]).max() > 1e-2


def test_analyze_states_the_point_in_every_report(tmp_path):
    import json
    from typer.testing import CliRunner
    from pkmerror.cli.base import app
    out = tmp_path / "rep"
    r = CliRunner().invoke(app, ["analyze", "prs3", "--out", str(out), "--samples", "8",
                                 "--monte-carlo", "0", "--validate-poses", "0", "--top", "2",
                                 "--tool", "0,0,-150"], env={"COLUMNS": "40"})
    assert r.exit_code == 0, r.output
    line = "dp at tool (0, 0, -150) mm, EE axes"
    assert line in r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["tool_point"] == {"name": "tool", "ee_axes_mm": [0.0, 0.0, -150.0]}
    assert line in (out / "summary.md").read_text()
    assert line in (out / "report.html").read_text()


def test_sweep_verifies_designs_at_the_tool_point():
    from pkmerror import sweep
    m0 = pkmerror.load_model("prs3")
    m = m0.with_tool([0.0, 0.0, -150.0])
    X = workspace.sample(m, 3, "random", seed=0)
    v = sweep.verify_design(m, X, overrides={}, draws=4)
    v0 = sweep.verify_design(m0, X, overrides={}, draws=4)
    # the linear model at the tool point against the exact motion of that point
    assert np.allclose(v["dp_exact"], v["dp_linear"], rtol=2e-2)
    assert np.abs(v["dp_exact"] - v0["dp_exact"]).max() > 1e-2


def test_allocation_verifies_the_tool_point_with_the_exact_model():
    from pkmerror.tolerancing import allocation as tl
    m = pkmerror.load_model("fivebar").with_tool([25.0, 10.0, 0.0])
    X = workspace.sample(m, 3, "random", seed=4)
    xi = np.random.default_rng(0).uniform(-1, 1, (3, 50, m.n_errors))
    v = tl.verify_exact(m, X, m.tolerances, 1.0, None, xi)
    G = (xi * m.tolerances).reshape(-1, m.n_errors)
    exact = exact_tool_error(m, np.repeat(X, 50, axis=0), G, m.tool)
    assert np.allclose(v["dp"].reshape(-1), np.linalg.norm(exact, axis=1), rtol=1e-6)
    ds = pkmerror.allocate_tolerances(m, 0.2, X=X, k_worst=2, n_verify=100)
    assert ds.attrs["tool_point"] == "dp at tool (25, 10, 0) mm, EE axes"
