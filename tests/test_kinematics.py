"""Tests of ``pkmerror.core.kinematics``: IK, exact FK with errors, frames, failures.

Physics checks, each of which can fail:

- IK then exact FK (from home, by continuation) returns the pose, over a workspace sample;
- the closed-form hooks of pkmt5 agree with the numerical solves;
- the reference pose of docs/pkmt5.md: actuators, R_nominal, the nonlinear pose
  error with every error at +0.1;
- moving the whole base by a rigid motion, written as named errors, moves the EE by exactly
  that motion (a nonlinear identity of the exact model);
- every element frame agrees with an independent Pinocchio model of the same chain, with
  errors;
- bad input is refused with a typed exception that names the pose, coordinate or limb.
"""
from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import pkmerror
from pkmerror.core import kinematics as kin
from pkmerror.core import screw
from pkmerror.errors import ConvergenceError, InputError, ModelError, UnreachablePoseError
from pkmerror.core.model import BASE, EE

try:        # Pinocchio (pin), the independent check: only its comparisons need it
    import pinocchio as pin
except ImportError:
    pin = None
needs_pin = pytest.mark.skipif(pin is None, reason="the comparison with Pinocchio needs pin")

DEG = np.pi / 180
M5 = pkmerror.load_model("pkmt5")             # for hypothesis strategies (bounds)
LO, HI = M5.workspace_lower, M5.workspace_upper

X_REF = np.array([50.0, -40.0, -780.0, 8 * DEG, 35 * DEG])
Q_REF = np.array([1429.665, -895.808, 616.984, -958.747, 550.132])
R_REF = np.array([[0.812620, 0.130506, 0.567994],
                  [-0.061452, 0.988360, -0.139173],
                  [-0.579546, 0.078191, 0.811180]])
DP_REF = np.array([-0.7822, 0.8706, -0.3031])
DTH_REF = np.array([-0.0014, 0.0028, -0.0001])

HYP = settings(max_examples=8, deadline=None, derandomize=True)


# --------------------------------------------------------------------------- helpers
def rot_err(Ra, Rb):
    """Angle (rad) of Ra Rb^T, batched."""
    return np.linalg.norm(screw.log_so3(Ra @ np.swapaxes(Rb, -1, -2)), axis=-1)


def pose_gap(Ta, Tb):
    """(max position gap mm, max rotation gap rad) between two pose batches."""
    return (np.max(np.linalg.norm(Ta[..., :3, 3] - Tb[..., :3, 3], axis=-1)),
            np.max(rot_err(Ta[..., :3, :3], Tb[..., :3, :3])))


def task_coords(T):
    """pkmt5's (x, y, z, alpha, beta) back from EE poses: z' = (ca sb, -sa, ca cb)."""
    k = T[..., :3, 2]
    return np.concatenate([T[..., :3, 3], np.stack(
        [-np.arcsin(k[..., 1]), np.arctan2(k[..., 0], k[..., 2])], axis=-1)], axis=-1)


def uniform(m, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


def corners(m):
    lo, hi = m.workspace_lower, m.workspace_upper
    bits = (np.arange(2 ** lo.size)[:, None] >> np.arange(lo.size)) & 1
    return np.where(bits == 1, hi, lo)


def sub_ik(ik, sl):
    return kin.IKSolution(ik.X[sl], ik.T_ee[sl], ik.q[sl], ik.residual[sl], ik.actuated)


def closure_gaps(m, T, q, g):
    """Independent check of assembly: max position (mm) and rotation (rad) closure gaps."""
    F = kin.element_frames(m, T, q, g)
    gp, gr = 0.0, 0.0
    for limb in m.limbs:
        for a, b in limb.closures:
            gp = max(gp, np.max(np.linalg.norm(F[a][:, :3, 3] - F[b][:, :3, 3], axis=-1)))
            gr = max(gr, np.max(rot_err(F[a][:, :3, :3], F[b][:, :3, :3])))
    return gp, gr


def ref_errors(m):
    """Every angle error +0.1 deg, every length error +0.1 mm."""
    return np.where(np.array(m.error_kinds) == "angle", 0.1 * DEG, 0.1)


# --------------------------------------------------------------------------- sample fixtures
@pytest.fixture(scope="module")
def sample(pkmt5):
    """1000 uniform poses of W, its 32 corners and home: all reachable."""
    return np.vstack([uniform(pkmt5, 1000, seed=1), corners(pkmt5), pkmt5.home])


@pytest.fixture(scope="module")
def ik_sample(pkmt5, sample):
    return kin.solve_ik(pkmt5, sample)


@pytest.fixture(scope="module")
def fk_sample(pkmt5, ik_sample):
    """Exact FK of the nominal machine from home, by continuation in actuator space."""
    return kin.solve_fk(pkmt5, ik_sample.actuators)


# --------------------------------------------------------------------------- round trips
def test_ik_closes_every_limb(pkmt5, sample, ik_sample):
    assert ik_sample.q.shape == (len(sample), pkmt5.n_joints)
    assert np.all(ik_sample.residual < 1e-9)
    gp, gr = closure_gaps(pkmt5, ik_sample.T_ee, ik_sample.q, None)
    assert gp < 1e-9 and gr < 1e-9
    # the EE pose is the task pose, and satisfies limb 1's constraint y'.(B1 - A1) = 0
    np.testing.assert_allclose(task_coords(ik_sample.T_ee), sample, atol=1e-12)
    B1 = ik_sample.T_ee[:, :3, 3] + ik_sample.T_ee[:, :3, :3] @ pkmt5.parameters["B1"]
    y = ik_sample.T_ee[:, :3, 1]
    assert np.max(np.abs(np.einsum("ni,ni->n", y, B1 - pkmt5.parameters["A1"]))) < 1e-9


def test_ik_then_exact_fk_round_trip(pkmt5, sample, ik_sample, fk_sample):
    assert fk_sample.converged.all()
    gp, gr = pose_gap(fk_sample.T_ee, ik_sample.T_ee)
    assert gp < 1e-9, f"position round trip {gp:.3g} mm"
    assert gr < 1e-9, f"rotation round trip {gr:.3g} rad"
    np.testing.assert_allclose(task_coords(fk_sample.T_ee), sample, atol=1e-9)
    np.testing.assert_allclose(fk_sample.q[:, list(pkmt5.actuated)], ik_sample.actuators,
                               atol=1e-12)
    # same assembly branch: every passive joint as in the IK (angles modulo 2 pi)
    dq = fk_sample.q - ik_sample.q
    dq = np.where(np.abs(dq) > 1, np.mod(dq + np.pi, 2 * np.pi) - np.pi, dq)
    assert np.max(np.abs(dq)) < 1e-6


def test_spherical_joints_stay_clear_of_gimbal_lock(pkmt5, ik_sample):
    """The three R of each S joint lock when the first axis is parallel to the last: over W
    they must stay well apart, or the solvers lose their quadratic convergence."""
    F = kin.element_frames(pkmt5, ik_sample.T_ee, ik_sample.q)
    names = [e.name for e in pkmt5.elements]
    for limb in ("L2", "L3"):
        a = [F[names.index(f"{limb}.S.{k}")][:, :3, :3] @ pkmt5.elements[
            names.index(f"{limb}.S.{k}")].axis for k in (1, 3)]
        angle = np.degrees(np.arccos(np.abs(np.einsum("ni,ni->n", *a))))
        assert angle.min() > 30, (limb, angle.min())
    # a pose of the beta = 90 deg face where exact FK once failed (residual 1.45e-5 mm)
    X = np.array([-154.98, 91.16, -849.98, 0.0, 90 * DEG])
    fk = kin.solve_fk(pkmt5, kin.inverse_kinematics(pkmt5, X)[None])
    assert fk.residual[0] < 1e-10
    assert pose_gap(fk.T_ee, kin.task_pose(pkmt5, X[None]))[0] < 1e-9


def test_forward_kinematics_wrapper_keeps_leading_shape(pkmt5, ik_sample):
    qa = ik_sample.actuators[:6].reshape(2, 3, 5)
    T = kin.forward_kinematics(pkmt5, qa)
    assert T.shape == (2, 3, 4, 4)
    assert pose_gap(T.reshape(6, 4, 4), ik_sample.T_ee[:6])[0] < 1e-9


def test_closed_form_and_numerical_ik_agree(pkmt5, sample, ik_sample):
    q_cf = kin.inverse_kinematics(pkmt5, sample, method="closed-form")
    gap = np.max(np.abs(q_cf - ik_sample.actuators))
    assert gap < 1e-8, f"closed-form vs numerical IK: {gap:.3g} mm"
    # the public numerical route, and "auto" (= the hook for pkmt5), on a subset
    np.testing.assert_allclose(kin.inverse_kinematics(pkmt5, sample[:50], method="numerical"),
                               q_cf[:50], atol=1e-8, rtol=0)
    np.testing.assert_array_equal(kin.inverse_kinematics(pkmt5, sample[:50]), q_cf[:50])
    # leading shape kept
    assert kin.inverse_kinematics(pkmt5, sample[:6].reshape(3, 2, 5)).shape == (3, 2, 5)


def test_numerical_task_pose_equals_hook(pkmt5, sample):
    X = sample[::10]
    T_num = kin.task_pose(pkmt5, X, method="numerical")
    T_hook = kin.task_pose(pkmt5, X, method="hook")
    gp, gr = pose_gap(T_num, T_hook)
    assert gp < 1e-9 and gr < 1e-9


# --------------------------------------------------------------------------- reference pose
@pytest.mark.parametrize("method", ["closed-form", "numerical"])
def test_reference_pose_actuators(pkmt5, method):
    q = kin.inverse_kinematics(pkmt5, X_REF, method=method)
    assert q.shape == (5,)
    assert np.max(np.abs(q - Q_REF)) <= 5e-4 + 1e-9, q      # the printed 3 decimals


@pytest.mark.parametrize("method", ["hook", "numerical"])
def test_reference_pose_rotation(pkmt5, method):
    T = kin.task_pose(pkmt5, X_REF, method=method)
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, 3], X_REF[:3], atol=1e-9)
    assert np.max(np.abs(T[:3, :3] - R_REF)) <= 5e-7 + 1e-12     # the printed 6 decimals
    # spindle axis z' = (cos a sin b, -sin a, cos a cos b)
    a, b = X_REF[3:]
    np.testing.assert_allclose(T[:3, 2], [np.cos(a) * np.sin(b), -np.sin(a),
                                          np.cos(a) * np.cos(b)], atol=1e-9)


def test_reference_pose_numerical_equals_hook(pkmt5):
    T_num = kin.task_pose(pkmt5, X_REF[None], method="numerical")
    T_hook = kin.task_pose(pkmt5, X_REF[None], method="hook")
    gp, gr = pose_gap(T_num, T_hook)
    assert gp < 1e-10 and gr < 1e-12
    ik_full = kin.solve_ik(pkmt5, X_REF, task="numerical")
    ik_limbs = kin.solve_ik(pkmt5, X_REF)
    np.testing.assert_allclose(ik_full.actuators, ik_limbs.actuators, atol=1e-8)


def test_reference_pose_nonlinear_error(pkmt5):
    """pkmt5.md: every angle error +0.1 deg and every length error +0.1 mm at X_REF."""
    e = kin.pose_error(pkmt5, X_REF, ref_errors(pkmt5))
    assert e.shape == (6,)
    assert np.max(np.abs(e[:3] - DP_REF)) <= 5e-5, e[:3]
    assert np.max(np.abs(e[3:] - DTH_REF)) <= 5e-5, e[3:]
    # the same through the FK started from home (continuation), not from the nominal IK
    fk = kin.solve_fk(pkmt5, kin.inverse_kinematics(pkmt5, X_REF)[None], ref_errors(pkmt5))
    Tn = kin.task_pose(pkmt5, X_REF)
    np.testing.assert_allclose(fk.T_ee[0, :3, 3] - Tn[:3, 3], e[:3], atol=1e-9)


# --------------------------------------------------------------------------- exact identities
def _base_motions(m):
    """Rigid motions G of the whole base, each written as named errors of pkmt5."""
    A1, b = m.parameters["A1"], m.parameters["b"]
    d = 0.7      # mm
    th = 0.02    # rad
    out = {}
    zeros = ("L2.slider_a.zero", "L2.slider_b.zero", "L3.slider_a.zero", "L3.slider_b.zero")
    out["tx"] = (np.array([d, 0, 0]), np.eye(3), {"L1.A1.x": d, **{z: d for z in zeros}})
    # L3 is mirrored: a positive L3.rail.y moves rail 3 towards -y
    out["ty"] = (np.array([0, d, 0]), np.eye(3), {"L1.A1.y": d, "L2.rail.y": d,
                                                  "L3.rail.y": -d})
    out["tz"] = (np.array([0, 0, d]), np.eye(3), {"L1.A1.z": d, "L2.rail.z": d,
                                                  "L3.rail.z": d})
    Rx, Ry, Rz = screw.rotx(th), screw.roty(th), screw.rotz(th)
    dA = Rx @ A1 - A1
    c, s = np.cos(th), np.sin(th)
    out["rx"] = (np.zeros(3), Rx, {"L1.A1.y": dA[1], "L1.A1.z": dA[2], "L1.R1.rx": th,
                                   "L2.rail.y": b * (c - 1), "L2.rail.z": b * s,
                                   "L3.rail.y": b * (c - 1), "L3.rail.z": -b * s})
    # about base y = J1's joint axis: R1's own angle absorbs the turn of the U
    dA = Ry @ A1 - A1
    out["ry"] = (np.zeros(3), Ry, {"L1.A1.x": dA[0], "L1.A1.z": dA[2], "L2.rail.ry": th,
                                   "L3.rail.ry": th})
    # about base z: each rail line turns about z; its point on x = 0 moves out to b / cos,
    # and the sliders' zero shifts along the rail by -+ b tan
    dA = Rz @ A1 - A1
    out["rz"] = (np.zeros(3), Rz, {"L1.A1.x": dA[0], "L1.A1.y": dA[1], "L1.R1.rz": th,
                                   "L2.rail.rz": th, "L3.rail.rz": -th,
                                   "L2.rail.y": b * (1 / c - 1), "L3.rail.y": b * (1 / c - 1),
                                   "L2.slider_a.zero": -b * s / c, "L2.slider_b.zero": -b * s / c,
                                   "L3.slider_a.zero": b * s / c, "L3.slider_b.zero": b * s / c})
    return out


@pytest.mark.parametrize("motion", ["tx", "ty", "tz", "rx", "ry", "rz"])
def test_moving_the_base_moves_the_ee_rigidly(pkmt5, ik_sample, motion):
    """Exact model: base errors equal to a rigid motion G of the base give T_actual = G T."""
    t, R, errs = _base_motions(pkmt5)[motion]
    ik = sub_ik(ik_sample, slice(0, 1000, 50))
    fk = kin.solve_fk(pkmt5, ik.actuators, errs, start=ik)
    assert fk.converged.all()
    G = screw.make_transform(R, t)
    gp, gr = pose_gap(fk.T_ee, G @ ik.T_ee)
    assert gp < 1e-8 and gr < 1e-11, (gp, gr)


def test_errors_without_first_order_effect(pkmt5, ik_sample):
    """pkmt5.md's six zero columns, exactly: the pose error is even in each of them, and
    the three that keep limb 1's U + spin a spherical joint at A1 have no effect at all."""
    ik = sub_ik(ik_sample, slice(0, 1000, 100))
    names = ["L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out"]
    for n in names:
        s = 0.5 if pkmt5.errors[pkmt5.error_index(n)].kind == "length" else 0.5 * DEG
        ep = kin.pose_error(pkmt5, ik.X, {n: s}, ik=ik)
        em = kin.pose_error(pkmt5, ik.X, {n: -s}, ik=ik)
        assert np.max(np.abs(ep - em)) < 1e-9, n
        if n in names[:3]:
            assert np.max(np.abs(ep)) < 1e-9, n
        # while a first-order error of the same size is not even
    ep = kin.pose_error(pkmt5, ik.X, {"L2.C.perp": 0.5}, ik=ik)
    em = kin.pose_error(pkmt5, ik.X, {"L2.C.perp": -0.5}, ik=ik)
    assert np.max(np.abs(ep - em)) > 0.1


def test_fk_with_errors_from_home_and_from_the_nominal_agree(pkmt5, ik_sample):
    ik = sub_ik(ik_sample, slice(0, 1000, 25))
    g = np.random.default_rng(11).uniform(-0.2, 0.2, pkmt5.n_errors)
    g = np.where(np.array(pkmt5.error_kinds) == "angle", g * DEG, g)
    a = kin.solve_fk(pkmt5, ik.actuators, g, start=ik)
    b = kin.solve_fk(pkmt5, ik.actuators, g)
    gp, gr = pose_gap(a.T_ee, b.T_ee)
    assert gp < 1e-9 and gr < 1e-9


# --------------------------------------------------------------------------- Pinocchio
def _se3(T):
    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def _error_motion(el, g):
    """Product of an element's error motions, written with Pinocchio's own exponential."""
    M = pin.SE3.Identity()
    for s in el.slots:
        v = s.sign * g[s.error]
        e = np.eye(3)[s.motion % 3]
        if s.motion < 3:
            M = M * pin.SE3(np.eye(3), v * e)
        else:
            M = M * pin.SE3(pin.exp3(v * e), np.zeros(3))
    return M


def _joint_model(el):
    named = {("R", 0): pin.JointModelRX, ("R", 1): pin.JointModelRY, ("R", 2): pin.JointModelRZ,
             ("P", 0): pin.JointModelPX, ("P", 1): pin.JointModelPY, ("P", 2): pin.JointModelPZ}
    k = int(np.argmax(np.abs(el.axis)))
    if el.axis[k] == 1.0 and (el.kind, k) in named:
        return named[(el.kind, k)]()
    unaligned = pin.JointModelRevoluteUnaligned if el.kind == "R" else pin.JointModelPrismaticUnaligned
    return unaligned(np.ascontiguousarray(el.axis))


def _pin_limb(m, limb, g):
    """A Pinocchio model of one limb: a free-flyer EE, and one joint per R/P element whose
    placement is the element's placement times its error motions."""
    model = pin.Model()
    ff = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "ee")
    where, qidx = {}, {}
    for i in limb.elements:
        el = m.elements[i]
        jid, rel = ((0, pin.SE3.Identity()) if el.parent == BASE else
                    (ff, pin.SE3.Identity()) if el.parent == EE else where[el.parent])
        M = rel * _se3(el.placement) * _error_motion(el, g)
        if el.kind == "fixed":
            where[i] = (jid, M)
        else:
            new = model.addJoint(jid, _joint_model(el), M, el.name)
            where[i] = (new, pin.SE3.Identity())
            qidx[el.joint] = model.joints[new].idx_q
    return model, where, qidx


@needs_pin
@pytest.mark.parametrize("error_set", ["named", "complete"])
@pytest.mark.parametrize("limb", ["L1", "L2", "L3"])
def test_frames_agree_with_pinocchio(pkmt5, limb, error_set):
    m = pkmt5.with_error_set(error_set)
    lb = next(l for l in m.limbs if l.name == limb)
    rng = np.random.default_rng(12)
    for trial in range(6):
        g = rng.uniform(-0.5, 0.5, m.n_errors)   # mm and rad: large, to see every term
        q = rng.uniform(-np.pi, np.pi, m.n_joints)
        for el in m.elements:
            if el.kind == "P":
                q[el.joint] = rng.uniform(-1500, 1500)
        T = screw.make_transform(screw.exp_so3(rng.normal(size=3)), rng.normal(scale=500, size=3))
        model, where, qidx = _pin_limb(m, lb, g)
        data = model.createData()
        qp = np.zeros(model.nq)
        qp[:7] = pin.SE3ToXYZQUAT(_se3(T))
        for j, k in qidx.items():
            qp[k] = q[j]
        pin.forwardKinematics(model, data, qp)
        F = kin.element_frames(m, T[None], q[None], g)
        for i in lb.elements:
            jid, rel = where[i]
            oMi = (data.oMi[jid] * rel).homogeneous
            np.testing.assert_allclose(F[i][0], oMi, atol=1e-9, rtol=0,
                                       err_msg=f"{m.elements[i].name}, trial {trial}")


@needs_pin
def test_pinocchio_joint_models_are_the_aligned_ones_where_possible(pkmt5):
    # limb 1 is all R about z / P along z: JointModelRZ and JointModelPZ
    model, _, _ = _pin_limb(pkmt5, pkmt5.limbs[0], np.zeros(pkmt5.n_errors))
    assert [j.shortname() for j in model.joints][2:] == ["JointModelRZ"] * 3 + [
        "JointModelPZ", "JointModelRZ"]


# --------------------------------------------------------------------------- failures
def test_out_of_workspace_names_pose_and_coordinate(pkmt5):
    X = np.array([pkmt5.home, pkmt5.home, [0, 0, -1000, 0, 0], [0, 0, -800, 20 * DEG, 0]])
    with pytest.raises(UnreachablePoseError,
                       match=r"pose 2 is outside the workspace of 'pkmt5': z = -1000 mm, "
                             r"allowed \[-900, -700\] mm \(2 pose\(s\) outside\)") as info:
        kin.solve_ik(pkmt5, X)
    np.testing.assert_array_equal(info.value.indices, [2, 3])
    with pytest.raises(UnreachablePoseError, match=r"pose 0 .*alpha = 20 deg, allowed "
                                                   r"\[-15, 15\] deg"):
        kin.inverse_kinematics(pkmt5, X[3])
    with pytest.raises(UnreachablePoseError, match=r"pose 1 .*beta = -1 deg"):
        kin.check_workspace(pkmt5, [pkmt5.home, [0, 0, -800, 0, -1 * DEG]])
    # a NaN is refused, never propagated
    with pytest.raises(UnreachablePoseError, match=r"pose 0 .*x = nan"):
        kin.inverse_kinematics(pkmt5, [np.nan, 0, -800, 0, 0])
    kin.check_workspace(pkmt5, corners(pkmt5))   # the box itself is inside


@pytest.mark.parametrize("n", [1, 3])
def test_workspace_bounds_of_one_pose_and_of_a_batch(pkmt5, n):
    """One pose (compared on Python floats) and a batch (array compares) share the bound:
    the box widened by 1e-9 relative is inside, 1e-8 beyond is not, NaN and inf are not;
    the coordinate named is the offending one, in pose 0 of each batch."""
    lo, hi = pkmt5.workspace_lower, pkmt5.workspace_upper
    for j in range(len(lo)):
        for bound, sign in ((lo, -1.0), (hi, 1.0)):
            X = np.repeat(pkmt5.home[None], n, 0)
            X[0, j] = bound[j] + sign * 0.5e-9 * (1 + abs(bound[j]))
            kin.check_workspace(pkmt5, X)
            for bad in (bound[j] + sign * 1e-8 * (1 + abs(bound[j])), np.nan, sign * np.inf):
                X[0, j] = bad
                with pytest.raises(UnreachablePoseError,
                                   match=rf"pose 0 .*: {pkmt5.task_names[j]} = "):
                    kin.check_workspace(pkmt5, X)


def test_unreachable_pose_names_the_limb(pkmt5):
    far = np.array([[0, 0, -800, 0, 0], [0, 0, -3000, 0, 0]])
    with pytest.raises(UnreachablePoseError, match=r"^limb L2: pose 1 ") as info:
        pkmt5.ik_hook(pkmt5, kin.task_pose(pkmt5, far))
    assert info.value.limb == "L2"
    with pytest.raises(UnreachablePoseError, match=r"^pose 1 X = .* is not reachable by limb "
                                                   r"'L2' of 'pkmt5': closure residual") as info:
        kin.solve_ik(pkmt5, far, check=False)
    assert info.value.limb == "L2"
    np.testing.assert_array_equal(info.value.indices, [1])
    with pytest.raises(UnreachablePoseError, match=r"limb L2"):
        kin.inverse_kinematics(pkmt5, far, method="closed-form", check=False)


def test_bad_shapes_raise_input_error(pkmt5):
    with pytest.raises(InputError, match=r"X must have shape \(\.\.\., 5\), got \(4,\)"):
        kin.inverse_kinematics(pkmt5, np.zeros(4))
    with pytest.raises(InputError, match=r"X must have shape \(\.\.\., 5\), got \(\)"):
        kin.task_pose(pkmt5, 3.0)
    with pytest.raises(InputError, match=r"X must have shape \(\.\.\., 5\), got \(2, 6\)"):
        kin.solve_ik(pkmt5, np.zeros((2, 6)))
    with pytest.raises(InputError, match=r"actuator values must have shape \(\.\.\., 5\), "
                                         r"got \(1, 4\)"):
        kin.solve_fk(pkmt5, np.zeros(4))
    with pytest.raises(InputError, match=r"q must have shape \(\.\.\., 5\), got \(2, 3\)"):
        kin.forward_kinematics(pkmt5, np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"X must have shape"):
        kin.pose_error(pkmt5, np.zeros(3), None)
    with pytest.raises(InputError, match="unknown IK method 'magic'"):
        kin.inverse_kinematics(pkmt5, pkmt5.home, method="magic")
    with pytest.raises(InputError, match="unknown task_pose method 'magic'"):
        kin.task_pose(pkmt5, pkmt5.home, method="magic")
    with pytest.raises(ModelError, match=r"error vector has shape \(50,\)"):
        kin.solve_fk(pkmt5, Q_REF, np.zeros(50))
    with pytest.raises(ModelError, match=r"unknown error name 'L9\.x'"):
        kin.pose_error(pkmt5, X_REF, {"L9.x": 0.1})


def test_inconsistent_errors_do_not_converge(pkmt5, ik_sample):
    """A tilt of the R joint at D out of the pair's plane cannot be assembled (the seed's
    "planar constraint"): the exact FK says so, with its residual."""
    mc = pkmt5.with_error_set("complete")
    ik = sub_ik(ik_sample, slice(0, 3))
    with pytest.raises(ConvergenceError, match=r"forward kinematics of 'pkmt5' did not converge "
                                               r"at 3 of 3 configuration\(s\); first: index 0, "
                                               r"closure residual") as info:
        kin.solve_fk(mc, ik.actuators, {"L2.RD.rx": 0.1 * DEG}, start=ik)
    assert info.value.residual.shape == (3,)
    assert np.all(info.value.residual > 1e-3)
    np.testing.assert_array_equal(info.value.indices, [0, 1, 2])
    sol = kin.solve_fk(mc, ik.actuators, {"L2.RD.rx": 0.1 * DEG}, start=ik, raise_on_fail=False)
    assert not sol.converged.any()
    # in-plane errors of the same element and size are consistent
    sol = kin.solve_fk(mc, ik.actuators, {"L2.RD.tx": 0.1, "L2.RD.rz": 0.1 * DEG}, start=ik)
    assert sol.converged.all() and np.all(sol.residual < 1e-9)
    # and the named errors (every one of them) assemble
    sol = kin.solve_fk(pkmt5, ik.actuators, ref_errors(pkmt5), start=ik)
    assert sol.converged.all() and np.all(sol.residual < 1e-9)
    assert max(closure_gaps(pkmt5, sol.T_ee, sol.q, ref_errors(pkmt5))) < 1e-9


def test_ik_solution_actuators(pkmt5, ik_sample):
    np.testing.assert_array_equal(ik_sample.actuators, ik_sample.q[:, list(pkmt5.actuated)])
    bare = kin.IKSolution(ik_sample.X, ik_sample.T_ee, ik_sample.q, ik_sample.residual)
    with pytest.raises(InputError, match="without actuator indices"):
        bare.actuators


# --------------------------------------------------------------------------- hypothesis
pose = st.tuples(*[st.floats(float(lo), float(hi), allow_nan=False) for lo, hi in zip(LO, HI)])


@HYP
@given(st.lists(pose, min_size=1, max_size=4))
def test_hypothesis_round_trip(poses):
    X = np.array(poses)
    ik = kin.solve_ik(M5, X)
    fk = kin.solve_fk(M5, ik.actuators)
    gp, gr = pose_gap(fk.T_ee, ik.T_ee)
    assert gp < 1e-9 and gr < 1e-9
    np.testing.assert_allclose(task_coords(fk.T_ee), X, atol=1e-9)
    np.testing.assert_allclose(kin.inverse_kinematics(M5, X), ik.actuators, atol=1e-8)


@pytest.fixture(scope="module")
def ik_few(ik_sample):
    return sub_ik(ik_sample, slice(0, 1000, 125))


@settings(max_examples=15, deadline=None, derandomize=True)
@given(arrays(np.float64, M5.n_errors, elements=st.floats(-0.2, 0.2)))
def test_hypothesis_random_errors_assemble(ik_few, g):
    g = np.where(np.array(M5.error_kinds) == "angle", g * DEG, g)   # mm | deg -> mm | rad
    fk = kin.solve_fk(M5, ik_few.actuators, g, start=ik_few)
    assert fk.converged.all() and np.all(fk.residual < 1e-9)
    gp, gr = closure_gaps(M5, fk.T_ee, fk.q, g)
    assert gp < 1e-9 and gr < 1e-9
    # the actuators were held at their nominal values
    np.testing.assert_array_equal(fk.q[:, list(M5.actuated)], ik_few.actuators)


# --------------------------------------------------------------------------- the five-bar
DOCS = Path(__file__).parents[1] / "docs" / "model-format.md"


def _hooks():
    """The five-bar hooks printed in docs/model-format.md, as a module (keeps the doc true)."""
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(), flags=re.S)
    code = next(b for b in blocks if "def actuators(m, T)" in b)
    mod = types.ModuleType("fivebar_hooks_for_tests")
    exec(compile(code, str(DOCS), "exec"), mod.__dict__)
    return mod


def _fivebar_closed_form(m, X):
    return _hooks()._closed_form(m, np.asarray(X, dtype=float)[..., :2])


def test_fivebar_numerical_ik_fk(fivebar_path):
    m = pkmerror.load_model(fivebar_path)
    X = np.vstack([uniform(m, 200, seed=2), corners(m)])
    ik = kin.solve_ik(m, X)              # no hooks: free coordinate phi solved numerically
    q_cf, phi = _fivebar_closed_form(m, X)
    np.testing.assert_allclose(ik.actuators, q_cf, atol=1e-9)
    np.testing.assert_allclose(ik.T_ee[:, :2, 3], X, atol=1e-9)
    np.testing.assert_allclose(ik.T_ee[:, :3, :3], screw.rotz(phi), atol=1e-9)
    fk = kin.solve_fk(m, ik.actuators)
    gp, gr = pose_gap(fk.T_ee, ik.T_ee)
    assert gp < 1e-9 and gr < 1e-9
    # shifting both base pivots by (dx, dy) shifts the tip by exactly (dx, dy)
    e = kin.pose_error(m, X[:20], {"LA.A.x": 0.3, "LB.B.x": 0.3, "LA.A.y": -0.2,
                                   "LB.B.y": -0.2}, ik=sub_ik(ik, slice(0, 20)))
    np.testing.assert_allclose(e, np.tile([0.3, -0.2, 0, 0, 0, 0], (20, 1)), atol=1e-9)


def test_fivebar_hooks(fivebar_text, monkeypatch):
    monkeypatch.setitem(sys.modules, "fivebar_hooks_for_tests", _hooks())
    text = fivebar_text.replace('free_init = ["28.5*deg"]', 'free_init = ["28.5*deg"]\n'
                                'hook = "fivebar_hooks_for_tests:task_pose"')
    text = text.replace("[workspace]", '[ik]\nhook = "fivebar_hooks_for_tests:actuators"\n\n'
                        "[workspace]")
    m = pkmerror.loads_model(text)
    assert m.task_hook is not None and m.ik_hook is not None
    X = uniform(m, 100, seed=3)
    np.testing.assert_allclose(kin.inverse_kinematics(m, X, method="closed-form"),
                               kin.inverse_kinematics(m, X, method="numerical"), atol=1e-9)
    gp, gr = pose_gap(kin.task_pose(m, X, method="hook"), kin.task_pose(m, X, method="numerical"))
    assert gp < 1e-9 and gr < 1e-9
    with pytest.raises(InputError, match="names no closed-form IK hook"):
        kin.inverse_kinematics(pkmerror.loads_model(fivebar_text), X, method="closed-form")
    with pytest.raises(InputError, match="names no task hook"):
        kin.task_pose(pkmerror.loads_model(fivebar_text), X, method="hook")


@pytest.fixture(scope="module")
def fivebar_text(fivebar_path):
    return fivebar_path.read_text()


# --------------------------------------------------------------------------- caches
def test_per_model_caches_are_keyed_by_what_they_read(pkmt5):
    """Two loads of one machine share the warm grid (the fingerprint, not the object); a
    copy with another task box gets its own grid, spanning that box; the same geometry
    with its errors in another order gets its own error layout."""
    import dataclasses

    again = pkmerror.load_model("pkmt5")
    assert again is not pkmt5 and kin.warm_start(again) is kin.warm_start(pkmt5)
    hi = pkmt5.workspace_upper.copy()
    hi[0] -= 0.5 * (hi[0] - pkmt5.workspace_lower[0])
    narrow = dataclasses.replace(pkmt5, workspace_upper=hi)
    assert narrow.fingerprint == pkmt5.fingerprint
    W = kin.warm_start(narrow)
    assert W is not kin.warm_start(pkmt5)
    np.testing.assert_allclose(W.X.max(axis=0), hi)
    rev = dataclasses.replace(pkmt5, errors=tuple(reversed(pkmt5.errors)))
    assert kin.layout_key(rev) != kin.layout_key(pkmt5)
