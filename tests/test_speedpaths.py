"""The fast paths give the numbers of the slow reference paths (correctness only, no timing).

Big batches (``kinematics._FAST_MIN`` poses and more) take the struct-of-arrays kernels:
warm-start IK from a grid of continuation solutions, the spherical-joint reduction, the
wrench-basis EMJM, chunks, worker processes. Each test compares one of them with the route
it replaces:

- warm-start IK == continuation IK (every element frame, the joint values up to whole turns
  of the spherical joints' angles) == the closed-form actuators of pkmt5, at 500 poses;
- the same on prs3 (parasitic motions solved numerically) and the planar five-bar;
- fast EMJM == screw route (SVD wrenches) == projector route, named and complete error sets;
- chunked == unchunked, workers=2 == workers=1, given IK == solved IK, out= float32;
- the condition numbers and singular-pose semantics (raise with the batch index, or NaN);
- unreachable poses raise the continuation's error, naming the limb.

Units: mm and rad. "Relative" is relative to the largest entry of the same EMJM column.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror import errormodel as em
from pkmerror import kinematics as kin

MODELS = Path(__file__).with_name("models")
DEG = np.pi / 180
N_FAST = max(kin._FAST_MIN, 300)


def uniform(m, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


def wrapped(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def column_rel(J, Jref):
    """Worst |J - Jref| per column relative to the column's scale (non-zero columns)."""
    scale = np.max(np.abs(Jref), axis=tuple(range(Jref.ndim - 1)))
    nz = scale > 1e-9 * scale.max()
    d = np.max(np.abs(J - Jref), axis=tuple(range(J.ndim - 1)))
    return float(np.max(d[nz] / scale[nz]))


def reference_emjm(m, X, ik, route):
    """The EMJM by the original (small-batch) code path, chunk by chunk below _FAST_MIN."""
    step = kin._FAST_MIN - 1
    out = []
    for s in range(0, X.shape[0], step):
        sl = slice(s, s + step)
        sub = kin.IKSolution(ik.X[sl], ik.T_ee[sl], ik.q[sl], ik.residual[sl], ik.actuated)
        out.append(em.emjm(m, X[sl], ik=sub, route=route, return_cond=True))
    return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])


@pytest.fixture(scope="module")
def m5():
    return pe.load_model("pkmt5")


@pytest.fixture(scope="module")
def prs3():
    return pe.load_model("prs3")


@pytest.fixture(scope="module")
def sample5(m5):
    """500 poses of pkmt5's W (the 32 corners and home among them), fast IK, continuation."""
    lo, hi = m5.workspace_lower, m5.workspace_upper
    bits = (np.arange(32)[:, None] >> np.arange(5)) & 1
    X = np.vstack([uniform(m5, 467, seed=7), np.where(bits == 1, hi, lo), m5.home])
    ik = kin.solve_ik(m5, X)
    q, F, res, ok, fail = kin._continuation(m5, X)
    return X, ik, q, ok


# --------------------------------------------------------------------------- IK
def assert_same_configuration(m, ik, q_ref, T_ref=None):
    """Every element frame equal; joint values equal up to whole turns."""
    T = ik.T_ee if T_ref is None else T_ref
    fa = kin.element_frames(m, ik.T_ee, ik.q)
    fb = kin.element_frames(m, T, q_ref)
    gap = max(np.max(np.abs(a - b)) for a, b in zip(fa, fb))
    assert gap < 1e-8, gap
    assert np.max(np.abs(wrapped(ik.q - q_ref))) < 1e-8


def test_warm_start_ik_equals_continuation_and_closed_form(m5, sample5):
    X, ik, q, ok = sample5
    assert X.shape[0] >= kin._FAST_MIN                      # the fast path ran
    assert ok.all() and np.all(ik.residual < 1e-10)
    assert_same_configuration(m5, ik, q)
    np.testing.assert_allclose(ik.actuators, q[:, list(m5.actuated)], rtol=0, atol=1e-8)
    cf = kin.inverse_kinematics(m5, X, method="closed-form")
    np.testing.assert_allclose(ik.actuators, cf, rtol=0, atol=1e-8)
    # and the EE pose is the task hook's
    np.testing.assert_allclose(ik.T_ee, kin.task_pose(m5, X), rtol=0, atol=1e-12)


def test_warm_start_ik_closes_every_closure(m5, sample5):
    X, ik, _, _ = sample5
    F = kin.element_frames(m5, ik.T_ee, ik.q)
    for limb in m5.limbs:
        for a, b in limb.closures:
            assert np.max(np.abs(F[a] - F[b])) < 1e-9


def test_small_batches_keep_the_continuation(m5, sample5):
    X, ik, q, _ = sample5
    small = kin.solve_ik(m5, X[:10])
    np.testing.assert_array_equal(small.q, q[:10])       # bit for bit the old path
    assert_same_configuration(m5, kin.IKSolution(X[:10], ik.T_ee[:10], ik.q[:10],
                                                 ik.residual[:10]), small.q)


def test_spherical_joints_are_reduced(m5, prs3):
    for m, n in ((m5, 2), (prs3, 3)):
        plan = kin._plan(m)
        assert len(plan.sph) == n
        for s in plan.sph:
            assert all(m.elements[e].kind == "R" for e in s.e)


@pytest.mark.parametrize("name", ["prs3", "fivebar"])
def test_warm_start_ik_numerical_task_pose(name):
    """No task hook: the free coordinates are unknowns of one group with all limbs."""
    m = pe.load_model(MODELS / "fivebar.toml" if name == "fivebar" else name)
    X = uniform(m, N_FAST, seed=3)
    ik = kin.solve_ik(m, X)
    q, F, res, ok, _ = kin._continuation(m, X)
    assert ok.all() and np.all(ik.residual < 1e-10)
    T = kin._pose_from_coords(m, X, F)
    np.testing.assert_allclose(ik.T_ee, T, rtol=0, atol=1e-8)
    assert_same_configuration(m, ik, q, T)


def test_unreachable_poses_raise_like_the_continuation(m5):
    X = uniform(m5, N_FAST, seed=5)
    X[[3, 200]] = [0, 0, -3000, 0, 0]                      # out of reach of limbs 2 and 3
    with pytest.raises(pe.UnreachablePoseError, match=r"^pose 3 X = .* is not reachable by "
                                                      r"limb 'L2' of 'pkmt5'") as info:
        kin.solve_ik(m5, X, check=False)
    assert info.value.limb == "L2"
    np.testing.assert_array_equal(info.value.indices, [3, 200])
    with pytest.raises(pe.UnreachablePoseError, match="outside the workspace"):
        em.emjm(m5, X)


# --------------------------------------------------------------------------- EMJM
@pytest.fixture(scope="module")
def emjm5(m5, sample5):
    X, ik, _, _ = sample5
    J, cond = em.emjm(m5, X, ik=ik, return_cond=True)
    Js, _ = reference_emjm(m5, X, ik, "screw")
    Jp, cp = reference_emjm(m5, X, ik, "projector")
    return J, cond, Js, Jp, cp


def test_fast_emjm_equals_screw_and_projector_routes(m5, emjm5):
    J, cond, Js, Jp, cp = emjm5
    assert em._fast_setup(m5)["ok"]
    assert column_rel(J, Js) < 1e-9
    assert column_rel(J, Jp) < 1e-9
    np.testing.assert_allclose(cond, cp, rtol=1e-9)       # the projector's condition number


def test_fast_emjm_with_its_own_ik(m5, sample5, emjm5):
    X = sample5[0]
    J = em.emjm(m5, X)
    assert column_rel(J, emjm5[0]) < 1e-9


def test_chunks_and_workers_change_nothing(m5, sample5, emjm5):
    X, ik, _, _ = sample5
    J = emjm5[0]
    for kw in ({"chunk": 97}, {"chunk": 300}, {"workers": 2, "chunk": 128},
               {"workers": 3, "chunk": 100}):
        Jk, ck = em.emjm(m5, X, ik=ik, return_cond=True, **kw)
        np.testing.assert_allclose(Jk, J, rtol=0, atol=1e-12, err_msg=str(kw))
        np.testing.assert_allclose(ck, emjm5[1], rtol=1e-12)
    # without the IK given, chunking changes the Newton iterations only below tolerance
    a = em.emjm(m5, X, workers=2, chunk=128)
    b = em.emjm(m5, X, chunk=128)
    np.testing.assert_array_equal(a, b)
    assert column_rel(em.emjm(m5, X, chunk=64), b) < 1e-9


def test_out_array(m5, sample5, emjm5):
    X, ik, _, _ = sample5
    out = np.empty((X.shape[0], 6, m5.n_errors), dtype=np.float32)
    r = em.emjm(m5, X, ik=ik, out=out)
    assert r is out
    np.testing.assert_allclose(out, emjm5[0], rtol=2e-6, atol=2e-6 * np.abs(emjm5[0]).max())
    with pytest.raises(pe.InputError, match="out must have shape"):
        em.emjm(m5, X, ik=ik, out=out[:10])


def test_leading_shape(m5, sample5, emjm5):
    X = sample5[0][:400]
    J = em.emjm(m5, X.reshape(20, 20, 5))
    assert J.shape == (20, 20, 6, 51)
    assert column_rel(J.reshape(400, 6, 51), emjm5[0][:400]) < 1e-9


def test_fast_emjm_complete_error_set(m5):
    """Non-assemblable (out-of-plane) errors too: the same J as the projector."""
    mc = m5.with_error_set("complete")
    X = uniform(mc, N_FAST, seed=11)
    ik = kin.solve_ik(mc, X)
    J = em.emjm(mc, X, ik=ik)
    Jp, _ = reference_emjm(mc, X, ik, "projector")
    assert em._fast_setup(mc)["ok"]
    assert column_rel(J, Jp) < 1e-9


def test_fast_emjm_prs3(prs3):
    X = uniform(prs3, N_FAST, seed=2)
    ik = kin.solve_ik(prs3, X)
    J, cond = em.emjm(prs3, X, ik=ik, return_cond=True)
    Js, _ = reference_emjm(prs3, X, ik, "screw")
    Jp, cp = reference_emjm(prs3, X, ik, "projector")
    assert column_rel(J, Js) < 1e-9 and column_rel(J, Jp) < 1e-9
    np.testing.assert_allclose(cond, cp, rtol=1e-9)


# --------------------------------------------------------------------------- singular poses
INCLINED = Path(__file__).with_name("test_errormodel.py")


@pytest.fixture(scope="module")
def inclined():
    """The inclined 3-PRS of test_errormodel.py: singular where the legs lie flat."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("_t_errormodel", INCLINED)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return pe.loads_model(mod.INCLINED_PRS)


def test_singular_pose_in_a_big_batch(inclined):
    X = uniform(inclined, N_FAST, seed=4)
    X[:, 0] = np.clip(X[:, 0], 150, 230)                  # stay clear of the singular height
    X[137] = [250.0, 0, 0]                                # the singular pose
    ik = kin.solve_ik(inclined, X)
    with pytest.raises(pe.SingularPoseError, match="condition number") as exc:
        em.emjm(inclined, X, ik=ik)
    assert list(exc.value.indices) == [137]
    assert exc.value.cond[0] > em.SINGULAR_COND
    J, cond = em.emjm(inclined, X, ik=ik, on_singular="flag", return_cond=True)
    assert np.all(np.isnan(J[137]))
    assert np.all(np.isfinite(np.delete(J, 137, axis=0)))
    _, cp = reference_emjm(inclined, np.delete(X, 137, 0), kin.IKSolution(
        np.delete(X, 137, 0), np.delete(ik.T_ee, 137, 0), np.delete(ik.q, 137, 0),
        np.delete(ik.residual, 137, 0)), "projector")
    np.testing.assert_allclose(np.delete(cond, 137), cp, rtol=1e-9)
    assert cond[137] > em.SINGULAR_COND


def test_fast_emjm_complete_error_set_own_ik(m5):
    """Error slots on the spherical joints' inner frames need their angles: solved too."""
    mc = m5.with_error_set("complete")
    X = uniform(mc, N_FAST, seed=12)
    J = em.emjm(mc, X)
    Jp, _ = reference_emjm(mc, X, kin.solve_ik(mc, X), "projector")
    assert column_rel(J, Jp) < 1e-9
