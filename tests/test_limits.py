"""[limits]: joint ranges in the model format, the shared reach test, and what check,
analyze and allocate do with poses outside a range."""
from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.core import kinematics
from pkmerror.analysis import workspace
from pkmerror.analysis.reach import reach
from pkmerror.cli.base import app
from pkmerror.errors import ModelError, UnreachablePoseError
from pkmerror.core.model import MACHINES

runner = CliRunner()
PRS3 = (MACHINES / "prs3.toml").read_text()


def without_limits(text: str) -> str:
    return text[:text.index("[limits]")] if "[limits]" in text else text


def prs3_with(limits: str):
    return pe.loads_model(without_limits(PRS3) + "\n[limits]\n" + limits)


def actuator_values(m, X):
    """The actuator values the IK needs, limits not applied (an independent look)."""
    return kinematics.solve_ik(m, X, check=False).actuators


def test_units_globs_and_overrides():
    m = prs3_with('"L*.P" = [200, 600]\n"L2.P" = [250, 500]\n"L1.R" = [-30, 45]\n')
    i = {n: k for k, n in enumerate(m.joint_names)}
    assert np.allclose(m.limits[i["L1.P"]], [200, 600])
    assert np.allclose(m.limits[i["L2.P"]], [250, 500])          # a later entry overrides
    assert np.allclose(m.limits[i["L1.R"]], np.radians([-30, 45]))   # deg for R joints
    assert np.isinf(m.limits[i["L3.R"]]).all()


@pytest.mark.parametrize("entry, message", [
    ('"L1.PP" = [0, 1]\n', "limits.L1.PP: matches no joint of the model; did you mean 'L1.P'"),
    ('"L1.P" = [5, 1]\n', "limits.L1.P: min 5.0 must be below max 1.0"),
    ('"L1.P" = 3\n', r"limits.L1.P: expected \[min, max\]"),
])
def test_bad_limits_are_refused_by_name(entry, message):
    with pytest.raises(ModelError, match=message):
        prs3_with(entry)


def test_solve_refuses_a_pose_outside_a_stroke_naming_joint_and_value():
    free = pe.loads_model(without_limits(PRS3))
    X = workspace.sample(free, 64, "random", seed=2)
    q = actuator_values(free, X)
    cut = float(np.median(q[:, 0]))
    m = prs3_with(f'"L1.P" = [0, {cut}]\n')
    outside = q[:, 0] > cut
    with pytest.raises(UnreachablePoseError, match=r"joint 'L1.P' = [\d.]+ mm is outside its "
                                                   r"limits \[0, [\d.]+\] mm") as e:
        kinematics.solve_ik(m, X)
    # the reference route (numpy continuation) refuses the same poses
    with pytest.raises(UnreachablePoseError, match="joint 'L1.P'") as e2:
        kinematics.solve_ik(m, X, route="reference")
    assert set(e2.value.indices) == set(np.flatnonzero(outside))
    assert set(e.value.indices) == set(np.flatnonzero(outside))
    cfg, ok, why = reach(m, X)
    assert np.array_equal(ok, ~outside)
    assert set(why[~ok]) == {"joint L1.P outside its limits"}
    assert np.allclose(cfg.actuators, q[~outside])


def test_builtin_strokes_cover_their_workspace_with_a_margin():
    for name in ("pkmt5", "hexapod", "delta", "prs3"):
        m = pe.load_model(name)
        from itertools import product
        # the extreme strokes are met at the corners of the box
        corners = np.array(list(product(*zip(m.workspace_lower, m.workspace_upper))))
        X = np.concatenate([workspace.sample(m, 256, "sobol", seed=5), corners])
        q = actuator_values(m, X)
        lim = m.limits[list(m.actuated)]
        assert np.all(lim[:, 0] < q.min(0)) and np.all(lim[:, 1] > q.max(0)), name
        # actuators with the same stroke (the hexapod's six legs) share the range of them all
        same = np.all(lim[:, None, :] == lim[None, :, :], axis=-1)          # (a, a)
        qlo = np.array([q[:, row].min() for row in same])
        qhi = np.array([q[:, row].max() for row in same])
        span = qhi - qlo
        # a margin, not a wide-open range: at most 10 % of the span plus the rounding
        step = np.where(np.array(m.actuator_kinds) == "R", np.radians(1.0), 5.0)
        assert np.all(qlo - lim[:, 0] <= 0.1 * span * 1.3 + step), name
        assert np.all(lim[:, 1] - qhi <= 0.1 * span * 1.3 + step), name


def test_check_reports_the_reachable_fraction(tmp_path):
    r = runner.invoke(app, ["check", "prs3", "--samples", "200"], env={"COLUMNS": "40"})
    assert r.exit_code == 0, r.output
    assert "reachable fraction of W" in r.output and "1.0000" in r.output
    free = pe.loads_model(without_limits(PRS3))
    rng = np.random.default_rng(0)
    lo, hi = free.workspace_lower, free.workspace_upper
    X = lo + rng.random((200, lo.size)) * (hi - lo)          # check's own sample, seed 0
    q = actuator_values(free, X)
    cut = float(np.quantile(q[:, 1], 0.7))
    path = tmp_path / "tight.toml"
    path.write_text(without_limits(PRS3) + f'\n[limits]\n"L2.P" = [0, {cut}]\n')
    r = runner.invoke(app, ["check", str(path), "--samples", "200"], env={"COLUMNS": "200"})
    assert r.exit_code == 1
    n_out = int((q[:, 1] > cut).sum())
    assert f"{200 - n_out} / 200" in r.output
    assert f"{(200 - n_out) / 200:.4f}" in r.output
    assert "joint L2.P outside its limits" in r.output


def test_the_study_excludes_and_counts_unreachable_poses():
    from pkmerror.analysis.study import conclusions, run_study
    free = pe.loads_model(without_limits(PRS3))
    X = workspace.sample(free, 32, "sobol", 0)
    q = actuator_values(free, X)
    cut = float(np.quantile(q[:, 2], 0.8))
    m = prs3_with(f'"L3.P" = [0, {cut}]\n')
    st = run_study(m, n_samples=32, monte_carlo=0, validate_poses=0, grid=(5, 4))
    n_out = int((q[:, 2] > cut).sum())
    assert n_out > 0 and len(st.X) == 32 - n_out
    c = conclusions(st)["unreachable_poses"]
    assert c["count"] == n_out and c["of"] == 32
    assert c["reasons"] == [f"{n_out}: joint L3.P outside its limits"]
