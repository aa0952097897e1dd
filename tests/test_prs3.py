"""The built-in 3-PRS spindle head ``prs3`` (Sprint Z3 type): a second machine, no hooks.

- It loads as written: three rotated (not mirrored) limbs of 12 named errors.
- Every pose of W assembles on one branch, and the numerical IK and parasitic motions agree
  with an independent closed form: each S centre lies in its limb's radial plane (the R
  axis is normal to that plane), which fixes x, y and gamma from (z, alpha, beta); then
  q_i = z_Si + sqrt(l^2 - (rb - rho_i)^2).
- The EMJM matches central differences of exact FK, obeys the s^2 law, and reproduces
  exact rigid-motion identities of the design (all sliders' zero errors lift the platform,
  etc.).

Units: mm and rad.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import fsolve

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.analysis import validation
from pkmerror.core import kinematics as kin
from pkmerror.core import screw

DEG = np.pi / 180
THETA = np.array([0.0, 120.0, 240.0]) * DEG
PER_LIMB = ["rail.x", "rail.y", "rail.rx", "rail.ry", "slider.zero", "R.rx", "R.rz",
            "R.offset", "leg.len", "S.x", "S.y", "S.z"]


@pytest.fixture(scope="module")
def m():
    return pe.load_model("prs3")


def box_poses(m, n_random, seed):
    """The corners and face centres of W, its centre, and uniform random poses."""
    lo, hi = m.workspace_lower, m.workspace_upper
    mid = (lo + hi) / 2
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    faces = []
    for k in range(lo.size):
        for v in (lo[k], hi[k]):
            f = mid.copy()
            f[k] = v
            faces.append(f)
    rng = np.random.default_rng(seed)
    return np.concatenate([corners, faces, [mid], lo + rng.random((n_random, lo.size)) * (hi - lo)])


@pytest.fixture(scope="module")
def sample(m):
    X = box_poses(m, 200, seed=1)
    return X, kin.solve_ik(m, X)


def euler(alpha, beta, gamma):
    """R = Ry(beta) Rx(alpha) Rz(gamma), the model's task pose convention."""
    return screw.roty(beta) @ screw.rotx(alpha) @ screw.rotz(gamma)


def closed_form(m, x):
    """Independent solution of a pose (z, alpha, beta): the free coordinates (x, y, gamma)
    from 'S_i . t_i = 0' (each S centre in its radial plane), and the slider heights."""
    p = m.parameters
    z, a, b = x
    s_local = p["rp"] * np.stack([np.cos(THETA), np.sin(THETA), np.zeros(3)], axis=1)
    t = np.stack([-np.sin(THETA), np.cos(THETA), np.zeros(3)], axis=1)
    r = np.stack([np.cos(THETA), np.sin(THETA), np.zeros(3)], axis=1)

    def S(f):
        return np.array([f[0], f[1], z]) + s_local @ euler(a, b, f[2]).T

    f = fsolve(lambda f: np.einsum("ij,ij->i", S(f), t), np.zeros(3), xtol=1e-12)
    Sw = S(f)
    assert np.max(np.abs(np.einsum("ij,ij->i", Sw, t))) < 1e-11
    rho = np.einsum("ij,ij->i", Sw, r)
    q = Sw[:, 2] + np.sqrt(p["l"] ** 2 - (p["rb"] - rho) ** 2)
    return f, q


# --------------------------------------------------------------------------- the model
def test_loads_as_written(m):
    assert [l.name for l in m.limbs] == ["L1", "L2", "L3"]
    assert all(l.mirror_of is None for l in m.limbs)
    assert m.n_joints == 15 and m.n_actuators == 3
    assert m.actuator_names == ("L1.P", "L2.P", "L3.P")
    assert m.error_names == tuple(f"L{i}.{n}" for i in (1, 2, 3) for n in PER_LIMB)
    assert m.error_kinds.count("angle") == 12 and m.error_kinds.count("length") == 24
    assert m.task_names == ("z", "alpha", "beta") and m.free_names == ("x", "y", "gamma")
    assert m.task_hook is None and m.ik_hook is None
    p = m.parameters
    assert (p["rb"], p["rp"], p["l"]) == (300.0, 150.0, 400.0)
    # limbs 2 and 3 are limb 1 turned by 120 and 240 deg about z
    ik = kin.solve_ik(m, m.home)
    frames = kin.element_frames(m, ik.T_ee, ik.q)
    first = [frames[l.elements[0]][0] for l in m.limbs]
    for k in (1, 2):
        Rz = np.eye(4)
        Rz[:3, :3] = screw.rotz(THETA[k])
        np.testing.assert_allclose(first[k], Rz @ first[0], atol=1e-12)


def test_home_is_the_symmetric_configuration(m):
    ik = kin.solve_ik(m, m.home)
    np.testing.assert_allclose(ik.T_ee[0], np.eye(4), atol=1e-9)
    q = kin.inverse_kinematics(m, m.home)
    p = m.parameters
    np.testing.assert_allclose(q, np.sqrt(p["l"] ** 2 - (p["rb"] - p["rp"]) ** 2), atol=1e-9)


# --------------------------------------------------------------------------- assembly
def test_every_pose_assembles_on_one_branch(m, sample):
    X, ik = sample
    assert np.all(ik.residual < 1e-9)
    res = kin.closure_residuals(m, ik.T_ee, ik.q)
    assert np.max(np.abs(res)) < 1e-8
    q = ik.q
    names = m.joint_names
    for li in (1, 2, 3):
        R = q[:, names.index(f"L{li}.R")]
        # the leg hangs below the slider and leans inwards (20-27 deg), far from the
        # stretched (90 deg) and the flipped branches; the S joint far from gimbal lock
        assert np.all((R > 18 * DEG) & (R < 30 * DEG))
        assert np.all(np.abs(q[:, names.index(f"L{li}.S.2")]) < 40 * DEG)
    _, cond = em.emjm(m, X, ik=ik, return_cond=True)
    assert np.all(cond < 10)


def test_ik_and_parasitic_motions_match_the_closed_form(m, sample):
    X, ik = sample
    idx = np.random.default_rng(0).choice(len(X), 30, replace=False)
    idx = np.union1d(idx, np.arange(8))                      # the corners, and 30 others
    qa = kin.inverse_kinematics(m, X[idx])
    T = ik.T_ee[idx]
    for k, i in enumerate(idx):
        f, q = closed_form(m, X[i])
        np.testing.assert_allclose(T[k, :2, 3], f[:2], atol=1e-8)
        np.testing.assert_allclose(T[k, :3, :3], euler(X[i, 1], X[i, 2], f[2]), atol=1e-10)
        np.testing.assert_allclose(T[k, 2, 3], X[i, 0], atol=1e-12)
        np.testing.assert_allclose(qa[k], q, atol=1e-8)


def parasitic(m, T, X):
    R0 = euler(X[:, 1], X[:, 2], np.zeros(len(X)))
    Rg = np.swapaxes(R0, -1, -2) @ T[:, :3, :3]
    return T[:, 0, 3], T[:, 1, 3], np.arctan2(Rg[:, 1, 0], Rg[:, 0, 0])


def test_parasitic_motions(m, sample):
    X, ik = sample
    x, y, g = parasitic(m, ik.T_ee, X)
    # the three constraint forces lie in the platform plane: x, y and gamma are not zero ...
    assert 3.0 < np.max(np.abs(x)) < 6.0          # mm (4.49 at the corners of W)
    assert 7.0 < np.max(np.abs(y)) < 10.0         # mm (8.76)
    assert 3.0 < np.max(np.abs(g)) / DEG < 4.0    # deg (3.56)
    # ... they vanish with the tilts (the symmetric machine), and with vertical rails they
    # depend on the orientation only, not on z
    Xl = np.array([[-50.0, 0, 0], [20.0, 0, 0], [50.0, 0, 0]])
    xl, yl, gl = parasitic(m, kin.task_pose(m, Xl), Xl)
    assert np.max(np.abs(np.concatenate([xl, yl, gl]))) < 1e-9
    Xz = np.array([[z, 0.2, -0.3] for z in (-50.0, -10.0, 35.0, 50.0)])
    xz, yz, gz = parasitic(m, kin.task_pose(m, Xz), Xz)
    for v in (xz, yz, gz):
        assert np.ptp(v) < 1e-9 and abs(v[0]) > 1e-3
    # each S centre lies in its limb's radial plane (the constraint of an R axis normal to it)
    S = ik.T_ee[:, None, :3, 3] + np.einsum(
        "nij,kj->nki", ik.T_ee[:, :3, :3],
        m.parameters["rp"] * np.stack([np.cos(THETA), np.sin(THETA), np.zeros(3)], 1))
    t = np.stack([-np.sin(THETA), np.cos(THETA), np.zeros(3)], axis=1)
    assert np.max(np.abs(np.einsum("nki,ki->nk", S, t))) < 1e-9


# --------------------------------------------------------------------------- error model
@pytest.fixture(scope="module")
def emjm_sample(m, sample):
    X, ik = sample
    sel = np.arange(24)                          # corners, face centres, centre, 9 random
    X = X[sel]
    ik = kin.IKSolution(ik.X[sel], ik.T_ee[sel], ik.q[sel], ik.residual[sel])
    return X, ik, em.emjm(m, X, ik=ik)


def test_emjm_matches_central_differences(m, emjm_sample):
    X, ik, J = emjm_sample
    Jfd = validation.finite_difference_emjm(m, X, ik=ik)
    scale = np.max(np.abs(J), axis=(0, 1))
    assert np.all(scale > 1e-4 * scale.max())    # no zero column on this design
    rel = np.max(np.abs(J - Jfd), axis=(0, 1)) / scale
    assert np.max(rel) < 1e-6, dict(zip(m.error_names, rel))
    for route in ("screw", "implicit"):
        Jr = em.emjm(m, X, ik=ik, route=route)
        assert np.max(np.max(np.abs(Jr - J), axis=(0, 1)) / scale) < 1e-9, route


def test_rigid_motion_identities(m, emjm_sample):
    """Error combinations that are a rigid motion of the base side or of the platform."""
    X, ik, J = emjm_sample
    col = lambda name: J[..., m.error_index(name)]
    every = lambda name: sum(col(f"L{i}.{name}") for i in (1, 2, 3))
    O, R = ik.T_ee[:, :3, 3], ik.T_ee[:, :3, :3]
    zeros = np.zeros_like(O)
    ez = np.broadcast_to([0.0, 0.0, 1.0], O.shape)
    p = m.parameters
    # the three slider zeros lift everything above the rails: dp = e_z
    np.testing.assert_allclose(every("slider.zero"), np.concatenate([ez, zeros], 1),
                               atol=1e-9)
    # the S centres 1 mm higher on the platform (along z'): O' sits 1 mm lower along z'
    np.testing.assert_allclose(every("S.z"), np.concatenate([-R[:, :, 2], zeros], 1),
                               atol=1e-9)
    # the S triangle turned by 1 rad about z' on the platform: the platform turns back
    np.testing.assert_allclose(p["rp"] * every("S.y"), np.concatenate([zeros, -R[:, :, 2]], 1),
                               atol=1e-8)
    # rails shifted tangentially by rb and hinges turned by 1 rad about their vertical:
    # the whole base side turned about the base z axis, and the platform with it
    np.testing.assert_allclose(p["rb"] * every("rail.y") + every("R.rz"),
                               np.concatenate([np.cross(ez, O), ez], 1), atol=1e-8)
    # a hinge offset from its rail is a rail moved radially (a P joint between them)
    for i in (1, 2, 3):
        np.testing.assert_allclose(col(f"L{i}.R.offset"), col(f"L{i}.rail.x"), atol=1e-12)


def test_second_order_law(m, emjm_sample):
    X, ik, J = emjm_sample
    X, J = X[:10], J[:10]
    ik = kin.IKSolution(ik.X[:10], ik.T_ee[:10], ik.q[:10], ik.residual[:10])
    sizes = np.geomspace(1e-3, 1e-1, 5)
    signs = np.random.default_rng(6).choice([-1.0, 1.0], m.n_errors)
    u = signs * np.array([DEG if k == "angle" else 1.0 for k in m.error_kinds])
    gaps, slopes = validation.second_order_gaps(m, X, u, sizes, J=J, ik=ik)
    for k in range(2):
        assert 1.9 <= slopes[k] <= 2.1, (k, slopes[k])
    lin = np.max(np.linalg.norm((J @ (0.1 * u))[:, :3], axis=1))
    assert gaps[-1, 0] < 0.05 * lin


def test_validate_passes(m):
    res = validation.validate(m, n_poses=12, seed=3)
    assert res["worst_rel"] < 1e-6 and not res["zero"].any()
    assert abs(res["slope_position"] - 2) < 0.1 and abs(res["slope_orientation"] - 2) < 0.1
