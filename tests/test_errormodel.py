"""The error model of the reference machine ``pkmt5`` against physics (docs/method.md s. 1).

Every check compares the screw-theory EMJM with something it was not computed from:

- central differences of the exact nonlinear model (finite_difference_emjm), at 50 random
  poses and on randomly perturbed mechanisms (hypothesis);
- the six zero-effect errors and the printed reference pose of docs/pkmt5.md;
- the second-order (s^2) agreement of the linear and nonlinear pose errors;
- the geometry of the wrenches (limb 1's constraint force through A1 parallel to y', the
  planar pairs' forces through C_k in the pair's plane), reciprocity to the joint twists
  taken from the joint frames, and the actuator map against exact FK;
- the consistency conditions of the complete error set (out-of-plane errors of the pairs);
- batching / chunking, and singular poses (a small inclined 3-PRS model, built here, whose
  workspace crosses a direct singularity where all legs lie in the platform plane).

Units: mm and rad throughout; "relative" means relative to the largest magnitude of the
same EMJM column over the poses tested, unless a test says otherwise.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.analysis import validation
from pkmerror.core import kinematics as kin
from pkmerror.core.model import MOTIONS
from fakes import INCLINED_PRS

PKMT5_TOML = Path(pe.__file__).with_name("machines") / "pkmt5.toml"
DEG = np.pi / 180
X_REF = np.array([50.0, -40.0, -780.0, 8 * DEG, 35 * DEG])   # pkmt5.md "one reference pose"
ZERO_EFFECT = ("L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out")


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def m():
    return pe.load_model("pkmt5")


def random_poses(model, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = model.workspace_lower, model.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


@pytest.fixture(scope="module")
def sample(m):
    """50 random poses of W, their IK, the EMJM (projector) and its finite differences."""
    X = random_poses(m, 50, seed=2024)
    ik = kin.solve_ik(m, X)
    J = em.emjm(m, X, ik=ik)
    Jfd = validation.finite_difference_emjm(m, X, ik=ik)
    return X, ik, J, Jfd


def column_scale(J):
    return np.max(np.abs(J), axis=tuple(range(J.ndim - 1)))


def worst_column_rel(J, Jref, scale=None):
    """Worst |J - Jref| per column over poses and rows, relative to the column's scale,
    over the non-zero columns (> 1e-9 of the largest column)."""
    scale = column_scale(Jref) if scale is None else scale
    nz = scale > 1e-9 * scale.max()
    d = np.max(np.abs(J - Jref), axis=tuple(range(J.ndim - 1)))
    return float(np.max(d[nz] / scale[nz]))


# --------------------------------------------------------------------------- EMJM vs exact FK
def test_emjm_matches_central_differences_column_by_column(m, sample):
    X, ik, J, Jfd = sample
    assert J.shape == Jfd.shape == (50, 6, 51)
    assert np.all(np.isfinite(J))
    scale = column_scale(J)
    nz = scale > 1e-9 * scale.max()
    assert nz.sum() == 45
    rel = np.max(np.abs(J - Jfd), axis=(0, 1))[nz] / scale[nz]
    bad = [(n, r) for n, r in zip(np.array(m.error_names)[nz], rel) if r > 1e-6]
    assert not bad, f"columns off by more than 1e-6 relative: {bad}"
    # the zero columns are zero in the exact model too (to the FD's rounding, mm or rad)
    assert np.max(np.abs(Jfd[..., ~nz])) < 1e-6


def test_zero_effect_errors_and_only_those(m, sample):
    _, _, J, _ = sample
    scale = column_scale(J)
    zero = {n for n, s in zip(m.error_names, scale) if s < 1e-9 * scale.max()}
    assert zero == set(ZERO_EFFECT)
    others = [s for n, s in zip(m.error_names, scale) if n not in ZERO_EFFECT]
    # the smallest genuine column (L1.B1.z, ~1e-5 of the largest) is far from rounding
    assert min(others) > 1e-6 * scale.max()


REFERENCE_COLUMNS = {   # pkmt5.md, "Selected EMJM columns" (dp_x dp_y dp_z dth_x dth_y dth_z)
    "L1.A1.y": [0.0000, 0.3353, -0.0265, -0.0006, -0.0001, -0.0000],
    "L1.P4.zero": [0.0000, 0.0000, 0.0000, 0.0006, 0.0045, 0.0004],
    "L1.R5.rz": [-0.0, 483.5752, -38.2261, -0.8778, 0.1148, 0.0091],
    "L2.rail.ry": [-380.2262, 446.2022, -100.9844, -0.8565, 1.1234, 1.6277],
    "L2.slider_a.zero": [0.2043, -0.8200, -0.3170, -0.0003, -0.0017, -0.0010],
    "L2.link3.len": [-0.4092, -0.2145, -0.5532, -0.0018, -0.0001, 0.0016],
    "L3.Cee.x": [-0.4063, -0.9195, 0.3649, 0.0009, 0.0023, -0.0015],
    "L3.rail.rz": [156.4551, 189.1671, -21.1027, -0.4416, -0.5545, 0.5893],
    "L3.rail.y": [-0.0000, -0.2924, 0.2117, -0.0002, 0.0006, 0.0000],
}


def test_reference_pose_actuators_rotation_and_columns(m):
    q = kin.inverse_kinematics(m, X_REF)
    np.testing.assert_allclose(q, [1429.665, -895.808, 616.984, -958.747, 550.132], atol=5e-4)
    R = kin.task_pose(m, X_REF)[:3, :3]
    np.testing.assert_allclose(R, [[0.812620, 0.130506, 0.567994],
                                   [-0.061452, 0.988360, -0.139173],
                                   [-0.579546, 0.078191, 0.811180]], atol=5e-7)
    J = pe.emjm(m, X_REF)
    assert J.shape == (6, 51)
    for name, col in REFERENCE_COLUMNS.items():
        np.testing.assert_allclose(J[:, m.error_index(name)], col, atol=5e-5 + 1e-9,
                                   err_msg=name)


def test_routes_agree(m):
    X = random_poses(m, 30, seed=11)
    ik = kin.solve_ik(m, X)
    Js = em.emjm(m, X, ik=ik, route="screw")
    scale = column_scale(Js)
    for route in ("projector", "implicit"):
        J = em.emjm(m, X, ik=ik, route=route)
        assert worst_column_rel(J, Js, scale) < 1e-9, route
    # emjm_full (the screw route with its wrenches) against the exact model itself
    Jfull = em.emjm_full(m, X[:6], ik=kin.IKSolution(ik.X[:6], ik.T_ee[:6], ik.q[:6],
                                                     ik.residual[:6])).J
    Jfd = validation.finite_difference_emjm(m, X[:6])
    assert worst_column_rel(Jfull, Jfd) < 1e-6


def test_fast_route_matches_central_differences(m):
    """The route the study takes on big samples (the default route of emjm: the compiled
    kernels, IK fused in) against central differences of the exact nonlinear model at 24
    poses."""
    N = 256
    X = random_poses(m, N, seed=77)
    J = em.emjm(m, X)                                   # default route, fast path
    pick = np.linspace(0, N - 1, 24).astype(int)
    Jfd = validation.finite_difference_emjm(m, X[pick])
    assert worst_column_rel(J[pick], Jfd) < 1e-6
    # zero columns stay zero on the fast path too
    idx = [m.error_index(n) for n in ZERO_EFFECT]
    assert np.abs(J[:, :, idx]).max() < 1e-9 * np.abs(J).max()


# --------------------------------------------------------------------------- s^2 law
def unit_errors(m, signs=None):
    """All-ones error vector in the seed's units: 1 mm (lengths) and 1 deg (angles)."""
    u = np.array([DEG if k == "angle" else 1.0 for k in m.error_kinds])
    return u if signs is None else u * signs


def test_second_order_law(m):
    X = np.concatenate([X_REF[None], random_poses(m, 4, seed=5)])
    ik = kin.solve_ik(m, X)
    J = em.emjm(m, X, ik=ik)
    sizes = np.geomspace(1e-3, 1e-1, 5)
    rng = np.random.default_rng(3)
    for u in (unit_errors(m), unit_errors(m, rng.choice([-1.0, 1.0], m.n_errors))):
        gaps, slopes = validation.second_order_gaps(m, X, u, sizes, J=J, ik=ik)
        for k in range(2):
            assert 1.9 <= slopes[k] <= 2.1, (k, slopes[k], gaps[:, k])
        # second order is small against first order at 0.1 mm / 0.1 deg
        lin = np.linalg.norm((J @ (0.1 * u))[:, :3], axis=1)
        assert np.all(gaps[-1, 0] < 0.05 * lin.max())


def test_all_plus_point_one_at_reference_pose(m):
    g = 0.1 * unit_errors(m)
    lin = pe.emjm(m, X_REF) @ g
    np.testing.assert_allclose(lin[:3], [-0.7816, 0.8691, -0.3042], atol=5e-5)
    exact = kin.pose_error(m, X_REF, g)
    np.testing.assert_allclose(exact[:3], [-0.7822, 0.8706, -0.3031], atol=5e-5)
    np.testing.assert_allclose(exact[3:], [-0.0014, 0.0028, -0.0001], atol=5e-5)
    np.testing.assert_allclose(lin[3:], exact[3:], atol=5e-5)   # "the same rotation to 4 dp"


# --------------------------------------------------------------------------- emjm_full
@pytest.fixture(scope="module")
def full(m):
    X = np.concatenate([X_REF[None], random_poses(m, 8, seed=8)])
    ik = kin.solve_ik(m, X)
    return X, ik, em.emjm_full(m, X, ik=ik)


def _pure_force_through(W, point, ref):
    """|m - (point - ref) x f| / (|f| * scale): zero iff W = (f, m) is a force through point."""
    f, mo = W[..., :3], W[..., 3:]
    return np.linalg.norm(mo - np.cross(point - ref, f), axis=-1) / (
        np.linalg.norm(f, axis=-1) * 1000.0)


def test_wrench_counts_and_kinds(m, full):
    X, _, r = full
    assert r.Jx.shape == (len(X), 6, 6)
    assert r.Jg.shape == (len(X), 6, 51) and r.Jq.shape == (len(X), 6, 5)
    assert r.wrench_kind == [["active", "constraint"], ["active", "active"],
                             ["active", "active"]]
    kinds = sum(r.wrench_kind, [])
    assert kinds.count("active") == 5 and kinds.count("constraint") == 1
    assert not r.singular.any() and np.all(r.cond < 100)


def test_stacked_equation_against_exact_fk(m, full):
    """J_x dX = J_q dq + J_g dg to second order: actuators and errors moved together, the
    pose error dX from exact FK; halving the step quarters the residual (halves it
    relative to |J_q dq + J_g dg|)."""
    X, ik, r = full
    k = 4
    sub = kin.IKSolution(ik.X[:k], ik.T_ee[:k], ik.q[:k], ik.residual[:k])
    rng = np.random.default_rng(5)
    unit = np.array([DEG if e == "angle" else 1.0 for e in m.error_kinds])
    dg0 = rng.choice([-1.0, 1.0], size=m.n_errors) * unit
    dq0 = rng.choice([-1.0, 1.0], size=m.n_actuators)
    qa = ik.q[:k, list(m.actuated)]
    res = []
    for s in (1e-2, 5e-3):
        dg, dq = s * dg0, s * dq0
        fk = kin.solve_fk(m, qa + dq, np.broadcast_to(dg, (k, m.n_errors)), start=sub,
                          tol=1e-12, raise_on_fail=False)
        assert np.all(fk.residual < 1e-9)
        dp = fk.T_ee[:, :3, 3] - sub.T_ee[:, :3, 3]
        dth = pe.core.screw.log_so3(fk.T_ee[:, :3, :3] @ np.swapaxes(sub.T_ee[:, :3, :3], -1, -2))
        dX = np.concatenate([dp, dth], axis=-1)
        lhs = np.einsum("nij,nj->ni", r.Jx[:k], dX)
        rhs = np.einsum("nij,j->ni", r.Jq[:k], dq) + np.einsum("nij,j->ni", r.Jg[:k], dg)
        res.append(np.linalg.norm(lhs - rhs, axis=1) / np.linalg.norm(rhs, axis=1))
    assert np.all(res[0] < 1e-2)                       # first order holds ...
    ratio = res[0] / res[1]
    assert np.all((ratio > 1.6) & (ratio < 2.4)), ratio  # ... and the gap is second order


def _limb_passive_twists(m, li, T_ee, q):
    """Unit twists (N, k, 6) at O' of the passive joints of limb li, from the joint frames."""
    frames = kin.element_frames(m, T_ee, q)
    ref = T_ee[:, :3, 3]
    out = []
    for e in m.limbs[li].elements:
        el = m.elements[e]
        if el.kind == "fixed" or el.actuated:
            continue
        out.append(pe.core.screw.unit_twist(el.kind, frames[e][:, :3, :3] @ el.axis,
                                       frames[e][:, :3, 3], ref))
    return np.stack(out, axis=1)


def test_limb1_wrenches_reciprocal_and_constraint_line(m, full):
    X, ik, r = full
    W = r.wrenches[0]                                        # (N, 6, 2): active, constraint
    T = ik.T_ee
    O, R = T[:, :3, 3], T[:, :3, :3]
    A1 = m.parameters["A1"]
    B1 = O + R @ m.parameters["B1"]
    y_ee = R[:, :, 1]
    # reciprocity (plain dot product at O') to every passive twist, taken from the frames ...
    tw = _limb_passive_twists(m, 0, T, ik.q)
    assert tw.shape[1] == 4                                  # U (2), spin, hinge
    # ... and built from the geometry of pkmt5.md: spherical at A1, hinge about y' at B1
    geo = [pe.core.screw.unit_twist("R", np.broadcast_to(a, O.shape), A1, O) for a in np.eye(3)]
    geo.append(pe.core.screw.unit_twist("R", y_ee, B1, O))
    for twists in (tw, np.stack(geo, axis=1)):
        rec = np.einsum("nkj,nji->nki", twists, W)
        norm = np.linalg.norm(twists, axis=-1)[..., None] * np.linalg.norm(W, axis=1)[:, None]
        assert np.max(np.abs(rec) / norm) < 1e-9
    # the active wrench does work on the strut's P twist; the constraint wrench does not
    u = (B1 - A1) / np.linalg.norm(B1 - A1, axis=-1, keepdims=True)
    S_a = np.concatenate([u, np.zeros_like(u)], axis=-1)
    act, con = W[..., 0], W[..., 1]
    assert np.all(np.abs(np.einsum("ni,ni->n", act, S_a)) > 1e-3 * np.linalg.norm(act[:, :3], axis=1))
    assert np.max(np.abs(np.einsum("ni,ni->n", con, S_a))) < 1e-9 * np.max(np.linalg.norm(con, axis=1))
    # constraint: a pure force parallel to y' whose line passes through A1
    f = con[:, :3] / np.linalg.norm(con[:, :3], axis=1, keepdims=True)
    assert np.max(np.linalg.norm(np.cross(f, y_ee), axis=1)) < 1e-9
    assert np.max(_pure_force_through(con, A1, O)) < 1e-9
    # the active one is also a force through A1 (every line of limb 1's wrenches meets A1)
    assert np.max(_pure_force_through(act, A1, O)) < 1e-9


def test_planar_pair_wrenches_are_forces_through_C_in_the_pair_plane(m, full):
    _, ik, r = full
    T = ik.T_ee
    O, R = T[:, :3, 3], T[:, :3, :3]
    p = m.parameters
    for li, sy in ((1, 1.0), (2, -1.0)):
        W = r.wrenches[li]
        C = O + R @ np.array([0.0, sy * p["c"], 0.0])
        rail = np.array([0.0, sy * p["b"], 0.0])
        n = np.cross([1.0, 0.0, 0.0], C - rail)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        for k in range(W.shape[-1]):
            assert np.max(_pure_force_through(W[..., k], C, O)) < 1e-9
            f = W[:, :3, k] / np.linalg.norm(W[:, :3, k], axis=1, keepdims=True)
            assert np.max(np.abs(np.einsum("ni,ni->n", f, n))) < 1e-9


def test_actuator_map_matches_exact_fk(m, full):
    X, ik, r = full
    X, ik = X[:4], kin.IKSolution(ik.X[:4], ik.T_ee[:4], ik.q[:4], ik.residual[:4])
    qa = ik.q[:, list(m.actuated)]
    h = 1e-2
    fd = np.zeros((len(X), 6, m.n_actuators))
    for i in range(m.n_actuators):
        d = []
        for s in (1.0, -1.0):
            fk = kin.solve_fk(m, qa + s * h * np.eye(m.n_actuators)[i], start=ik, tol=1e-12,
                              raise_on_fail=False)
            assert np.all(fk.residual < 1e-10)
            dp = fk.T_ee[:, :3, 3] - ik.T_ee[:, :3, 3]
            dth = pe.core.screw.log_so3(fk.T_ee[:, :3, :3] @ np.swapaxes(ik.T_ee[:, :3, :3], -1, -2))
            d.append(np.concatenate([dp, dth], axis=-1))
        fd[:, :, i] = (d[0] - d[1]) / (2 * h)
    Amap = r.actuator_map[:4]
    assert worst_column_rel(Amap, fd) < 1e-6
    # every motion the actuators make keeps limb 1's constraint: the constraint force (through
    # A1, along y', from docs/pkmt5.md) does no work on it, v_A1 . y' = 0 with
    # v_A1 = v + w x (A1 - O')
    T = ik.T_ee
    O, yv = T[:, :3, 3], T[:, :3, 1]
    A1 = m.parameters["A1"]
    v, w = Amap[:, :3], Amap[:, 3:]                      # (N, 3, n_act)
    vA = v + np.cross(w, (A1 - O)[:, :, None], axis=1)
    power = np.einsum("nc,nca->na", yv, vA)
    assert np.max(np.abs(power)) < 1e-9 * np.max(np.linalg.norm(v, axis=1))
    # the same holds for the finite-difference columns, to their accuracy
    vA = fd[:, :3] + np.cross(fd[:, 3:], (A1 - O)[:, :, None], axis=1)
    assert np.max(np.abs(np.einsum("nc,nca->na", yv, vA))) < 1e-4


def test_consistency_conditions_flag_out_of_plane_errors(m, full):
    X, _, r = full
    # the named errors are all assemblable
    assert r.consistency.shape[-1] == 51
    assert np.max(np.abs(r.consistency)) < 1e-9 * max(1.0, np.max(np.abs(r.Jg)))
    mc = m.with_error_set("complete")
    rc = em.emjm_full(mc, X[:3])
    C = rc.consistency
    assert C.shape[1] > 0
    flagged = {n for n, v in zip(mc.error_names, np.max(np.abs(C), axis=(0, 1)))
               if v > 1e-9 * np.max(np.abs(C))}
    for name in ("L2.RD.rx", "L2.RD.ry", "L2.D.tz", "L3.RD.rx", "L3.D.tz"):
        assert name in flagged
    # each named error is one component of one element: its complete-set twin is not flagged
    twins = {f"{m.elements[e.element].name}.{MOTIONS[e.motion]}" for e in m.errors}
    assert twins <= set(mc.error_names)
    assert not (twins & flagged), sorted(twins & flagged)
    # and only the planar pairs' loops carry conditions
    assert all(n.startswith(("L2.", "L3.")) for n in flagged)


# --------------------------------------------------------------------------- batching
def test_batched_shapes_and_chunking(m):
    X = random_poses(m, 12, seed=9)
    flat = pe.emjm(m, X)
    X3 = X[:6].reshape(2, 3, 5)
    J3 = pe.emjm(m, X3)
    assert J3.shape == (2, 3, 6, 51)
    np.testing.assert_allclose(J3.reshape(6, 6, 51), flat[:6], rtol=0, atol=1e-12)
    Xc = X.reshape(3, 4, 5)
    for route in ("projector", "screw", "implicit"):
        a = pe.emjm(m, Xc, route=route)
        b = pe.emjm(m, Xc, route=route, chunk=7)
        assert b.shape == (3, 4, 6, 51)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    ik = kin.solve_ik(m, X)
    # the fused IK stops at its reduced system (point constraints), solve_ik solves every
    # joint: the same configuration to the IK's tolerance, J to rounding of its size
    np.testing.assert_allclose(pe.emjm(m, X, ik=ik, chunk=5), flat, rtol=0,
                               atol=1e-12 * np.abs(flat).max())
    J1, c1 = pe.emjm(m, X[0], return_cond=True)
    assert J1.shape == (6, 51) and np.ndim(c1) == 0


# --------------------------------------------------------------------------- singular poses
# A 3-PRS with rails inclined 45 deg outwards: when the platform (level) reaches z = 250 the
# three legs lie horizontal, in the plane of the S centres. All six wrenches (active forces
# along the legs, constraint forces along the R axes) are then horizontal forces in that
# plane: nothing resists a vertical push or a tilt, and J_x has rank 3.


@pytest.fixture(scope="module")
def inclined():
    return pe.loads_model(INCLINED_PRS)


def test_singular_pose_raises_with_condition_number(inclined):
    X = np.array([[190.0, 0, 0], [250.0, 0, 0], [300.0, 3 * DEG, 0]])
    ik = kin.solve_ik(inclined, X)               # the pose itself assembles fine
    assert np.all(ik.residual < 1e-9)
    legs = ik.q[1, [1, 6, 11]] + 45 * DEG        # R angle + rail tilt = 90 deg: horizontal
    np.testing.assert_allclose(legs, 90 * DEG, atol=1e-8)
    for route in ("projector", "screw", "implicit"):
        with pytest.raises(pe.SingularPoseError, match="condition number") as exc:
            pe.emjm(inclined, X, route=route, ik=ik)
        assert list(exc.value.indices) == [1]
        assert exc.value.cond[0] > em.SINGULAR_COND
    with pytest.raises(pe.SingularPoseError):
        em.emjm_full(inclined, X, ik=ik)


def test_singular_pose_flagged(inclined):
    X = np.array([[190.0, 0, 0], [250.0, 0, 0], [300.0, 3 * DEG, 0]])
    ik = kin.solve_ik(inclined, X)
    for route in ("projector", "screw", "implicit"):
        J, cond = pe.emjm(inclined, X, route=route, ik=ik, on_singular="flag",
                          return_cond=True)
        assert np.all(np.isnan(J[1])), route
        assert np.all(np.isfinite(J[[0, 2]])), route
        assert cond[1] > em.SINGULAR_COND and np.all(cond[[0, 2]] < 1e3), (route, cond)
    r = em.emjm_full(inclined, X, ik=ik, on_singular="flag")
    assert list(r.singular) == [False, True, False]
    assert np.all(np.isnan(r.J[1])) and np.all(np.isnan(r.actuator_map[1]))
    assert np.linalg.matrix_rank(r.Jx[1], tol=1e-9 * np.abs(r.Jx[1]).max()) == 3
    # away from the singularity the error model is right: central differences of exact FK
    # converge to it as h^2 (their truncation error is large here, the machine being
    # strongly nonlinear near the singular height: ~1e-4 relative at h = 1e-2 mm)
    ok = [0, 2]
    ik_ok = kin.IKSolution(ik.X[ok], ik.T_ee[ok], ik.q[ok], ik.residual[ok])
    errs = [worst_column_rel(validation.finite_difference_emjm(inclined, X[ok], ik=ik_ok,
                                                       h_length=h), r.J[ok])
            for h in (1e-2, 1e-3)]
    assert errs[1] < 1e-5
    assert 50 < errs[0] / errs[1] < 200, errs


# --------------------------------------------------------------------------- random mechanisms
def perturbed_pkmt5(factors) -> str:
    """pkmt5's TOML text with b, l2, e, l3, c scaled by (1 + f), A1's components moved by
    f |A1| and B1's x, z components scaled by (1 + f). B1.y stays 0: the closed-form task
    hook of pkmt5 assumes the hinge centre lies in the x'z' plane (pkmt5.md)."""
    text = PKMT5_TOML.read_text()
    it = iter(factors)

    def sub(name, fn):
        nonlocal text
        pat = re.compile(rf"^({name}\s*=\s*)(\[[^\]]*\]|[-0-9.eE+]+)", re.M)
        mt = pat.search(text)
        assert mt, name
        val = fn(eval(mt.group(2)))
        new = repr([float(v) for v in val]) if isinstance(val, list) else repr(float(val))
        text = text[:mt.start(2)] + new + text[mt.end(2):]

    for name in ("b", "l2", "e", "l3", "c"):
        sub(name, lambda v: v * (1 + next(it)))
    sub("A1", lambda v: [x + next(it) * float(np.linalg.norm(v)) for x in v])
    sub("B1", lambda v: [v[0] * (1 + next(it)), 0.0, v[2] * (1 + next(it))])
    return text


# no shrinking: a failure is reported at once with its (already small) perturbation
@settings(max_examples=6, deadline=None, derandomize=True,
          phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(factors=st.lists(st.floats(-0.05, 0.05), min_size=10, max_size=10),
       seed=st.integers(0, 2**31 - 1))
def test_random_mechanisms_emjm_vs_finite_differences(factors, seed):
    mp = pe.loads_model(perturbed_pkmt5(factors))
    base = pe.load_model("pkmt5")
    for k in ("b", "l2", "e", "l3", "c"):
        assert abs(mp.parameters[k] / base.parameters[k] - 1) <= 0.05 + 1e-12
    X = random_poses(mp, 2, seed)
    ik = kin.solve_ik(mp, X)
    J = em.emjm(mp, X, ik=ik)
    Jfd = validation.finite_difference_emjm(mp, X, ik=ik)
    assert worst_column_rel(J, Jfd) < 1e-6
    # the same six errors stay without effect on any mechanism of this design
    scale = column_scale(J)
    zero = {n for n, s in zip(mp.error_names, scale) if s < 1e-9 * scale.max()}
    assert zero == set(ZERO_EFFECT)
