"""The error mapping Jacobian (EMJM) by screw theory, and its two cross-checks.

For every limb (docs/method.md section 1) the linearized closures read

    A dX + P dq_p + Q dq_a + E dg = 0,

one 6-row block per closure (twists at O' in base axes): ``A`` holds +-I where a closure
frame sits on the EE, ``P`` / ``Q`` the unit twists of the passive / actuated joints and
``E`` the unit error twists ``Ad(frame) e_k``. Substructure loops (pkmt5's planar pairs)
are simply more closures of the same limb.

- **Screw route** (``route="screw"``): the left null space of ``P`` (SVD) holds the
  wrenches reciprocal to every passive twist. Those whose EE part ``W = A^T y`` is non-zero
  are the active and constraint wrenches (the seed's "correlated" wrenches in a
  substructure); those with ``W = 0`` are consistency conditions: errors that cannot be
  assembled without deformation. Stacking the limbs gives ``J_x dX = J_q dq_a + J_g dg``.
- **Projector route** (``route="projector"``, the fast default): the same elimination with
  the orthogonal projector onto that null space, solved by normal equations. It gives the
  same J whenever the errors are assemblable; it has no SVD in it.
- **Loop linearization** (:func:`emjm_implicit`): the implicit function theorem on the very
  residuals that exact FK solves, all limbs at once. A third, independent derivation.
- **Fast path** of the projector route for big batches (notes at the end of the module):
  the same J from each limb's active wrenches ``J H^-1 e_a`` and the EE-acting part of
  ``null(J^T)``, on struct-of-arrays kernels; ``benchmarks/README.md``.

Units: J rows (dp_x, dp_y, dp_z, dth_x, dth_y, dth_z); mm/mm, mm/rad, rad/mm, rad/rad.
"""
from __future__ import annotations

import mmap
import traceback
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import kinematics as kin
from .errors import InputError, PkmError, SingularPoseError
from .model import Model

__all__ = ["emjm", "emjm_full", "emjm_implicit", "EMJMResult", "limb_equations",
           "SINGULAR_COND"]

SINGULAR_COND = 1e8   # condition number of the dimensionless J_x beyond which a pose is singular


@dataclass
class EMJMResult:
    """Everything the error model gives at N poses (flat batch)."""
    J: np.ndarray                 # (N, 6, n) EMJM
    Jx: np.ndarray                # (N, r, 6) one row per active/constraint wrench
    Jg: np.ndarray                # (N, r, n)
    Jq: np.ndarray                # (N, r, n_act)
    actuator_map: np.ndarray      # (N, 6, n_act) = J_x^-1 J_q: pose error per actuator error
    cond: np.ndarray              # (N,) condition number of the dimensionless J_x
    singular: np.ndarray          # (N,) bool
    wrenches: list = field(default_factory=list)      # per limb (N, 6, k): W = (f, m) at O'
    wrench_kind: list = field(default_factory=list)   # per limb: "active"/"constraint" each
    consistency: np.ndarray | None = None   # (N, c, n): rows that must vanish for assembly
    ik: object = None


@lru_cache(maxsize=64)
def _limb_layout(m: Model):
    """Per limb: closure terms, passive/active joint columns and its error columns."""
    out = []
    act = list(m.actuated)
    for li, limb in enumerate(m.limbs):
        closures = [kin.closure_terms(m, a, b) for a, b in limb.closures]
        joints = sorted({m.elements[e].joint for _, js, _ in closures for e, _ in js})
        passive = [j for j in joints if j not in act]
        active = [j for j in joints if j in act]
        errs = sorted({m.elements[e].slots[k].error for _, _, sl in closures for e, k, _ in sl})
        out.append((closures, passive, active, errs))
    return tuple(out)


def limb_equations(m: Model, frames, pre, ref, li: int):
    """Blocks (A, P, Q, E) of limb ``li``'s linearized closures at reference point ``ref``.

    Shapes (N, 6c, 6), (N, 6c, n_passive), (N, 6c, n_active), (N, 6c, n_limb_errors); the
    column lists are those of ``_limb_layout``.
    """
    closures, passive, active, errs = _limb_layout(m)[li]
    N = ref.shape[0]
    rows = 6 * len(closures)
    pcol = {j: i for i, j in enumerate(passive)}
    acol = {j: i for i, j in enumerate(active)}
    ecol = {e: i for i, e in enumerate(errs)}
    A = np.zeros((N, rows, 6))
    P = np.zeros((N, rows, len(passive)))
    Q = np.zeros((N, rows, len(active)))
    E = np.zeros((N, rows, len(errs)))
    for c, (ee, joints, slots) in enumerate(closures):
        sl = slice(6 * c, 6 * c + 6)
        if ee:
            A[:, sl, :] = ee * np.eye(6)
        for e, s in joints:
            el = m.elements[e]
            t = s * kin._twist(el.kind, frames[e], el.axis, ref)
            if el.joint in pcol:
                P[:, sl, pcol[el.joint]] += t
            else:
                Q[:, sl, acol[el.joint]] += t
        for e, k, s in slots:
            slot = m.elements[e].slots[k]
            E[:, sl, ecol[slot.error]] += kin._slot_twist(slot.motion, pre[e][k], s * slot.sign,
                                                          ref)
    return A, P, Q, E


def _weights(m: Model, rows: int) -> np.ndarray:
    # rotation rows are scaled by a length so that mm and rad rows weigh alike
    return np.tile([1.0, 1.0, 1.0, m.length_scale, m.length_scale, m.length_scale], rows // 6)


def _nominal(m: Model, X, ik):
    Xf, shape = kin._as_batch(X, len(m.task_names), "X")
    if ik is None:
        ik = kin.solve_ik(m, Xf)
    frames, pre = kin.element_frames(m, ik.T_ee, ik.q, None, pre=True)
    return Xf, shape, ik, frames, pre, ik.T_ee[:, :3, 3]


def _cond(Jx: np.ndarray, L: float) -> np.ndarray:
    """Condition number of J_x with unit rows and rotation columns scaled by L."""
    S = Jx * np.array([1, 1, 1, 1 / L, 1 / L, 1 / L])
    S = S / np.linalg.norm(S, axis=-1, keepdims=True)
    s = np.linalg.svd(S, compute_uv=False)
    return s[..., 0] / np.maximum(s[..., -1], 1e-300)


def _check_singular(m, Xf, cond, on_singular):
    sing = cond > SINGULAR_COND
    if np.any(sing) and on_singular == "raise":
        i = int(np.flatnonzero(sing)[0])
        raise SingularPoseError(
            f"{m.name}: J_x is singular at {int(sing.sum())} pose(s); first: pose {i} "
            f"X = {np.array2string(Xf[i], precision=4)}, condition number {cond[i]:.3g}",
            cond=cond[sing], indices=np.flatnonzero(sing))
    return sing


def emjm_full(m: Model, X, route: str = "screw", ik=None, on_singular: str = "raise",
              tol: float = 1e-9) -> EMJMResult:
    """EMJM with J_x, J_g, J_q, the wrenches, the actuator map and consistency conditions.

    Screw route with SVD null spaces (see the module docstring). ``on_singular``: "raise"
    (:class:`SingularPoseError` with the condition numbers) or "flag" (J is NaN at those
    poses and ``singular`` marks them).
    """
    if route != "screw":
        raise InputError("emjm_full computes the screw route; use emjm(route=...) for others")
    Xf, shape, ik, frames, pre, ref = _nominal(m, X, ik)
    N, n = Xf.shape[0], m.n_errors
    act_pos = {j: i for i, j in enumerate(m.actuated)}
    Jx_rows, Jg_rows, Jq_rows, cons_rows = [], [], [], []
    wrenches, kinds = [], []
    for li, (closures, passive, active, errs) in enumerate(_limb_layout(m)):
        A, P, Q, E = limb_equations(m, frames, pre, ref, li)
        w = _weights(m, A.shape[1])
        A, P, Q, E = (w[:, None] * M for M in (A, P, Q, E))
        U, s, _ = np.linalg.svd(P, full_matrices=True)
        rank = int(np.median(np.sum(s > tol * s[..., :1], axis=-1))) if P.shape[-1] else 0
        Y = U[..., rank:]                               # (N, rows, k): y^T P = 0
        B = np.swapaxes(Y, -1, -2) @ A                  # (N, k, 6) EE parts
        Ub, sb, _ = np.linalg.svd(B, full_matrices=True)
        r = int(np.median(np.sum(sb > tol * np.maximum(sb[..., :1], 1e-300), axis=-1)))
        Z = Y @ Ub                                      # rotate the basis: wrenches first
        Zw, Zc = Z[..., :r], Z[..., r:]
        ZwT = np.swapaxes(Zw, -1, -2)
        jx = ZwT @ A
        # split active from constraint wrenches: constraint ones are reciprocal to Q too
        if Q.shape[-1]:
            Uq, sq, _ = np.linalg.svd(ZwT @ Q, full_matrices=True)
            rq = int(np.median(np.sum(sq > tol * np.maximum(sq[..., :1], 1e-300), axis=-1)))
            Zw = Zw @ Uq
            ZwT = np.swapaxes(Zw, -1, -2)
            jx = ZwT @ A
            kinds.append(["active"] * rq + ["constraint"] * (r - rq))
        else:
            kinds.append(["constraint"] * r)
        jg = np.zeros((N, r, n))
        jg[..., errs] = -(ZwT @ E)
        jq = np.zeros((N, r, m.n_actuators))
        if active:
            jq[..., [act_pos[j] for j in active]] = -(ZwT @ Q)
        Jx_rows.append(jx)
        Jg_rows.append(jg)
        Jq_rows.append(jq)
        # W = (f, m) at O' in physical units: undo the row weights on the EE part
        wrenches.append(np.swapaxes(jx, -1, -2))
        if Zc.shape[-1]:
            c = np.zeros((N, Zc.shape[-1], n))
            c[..., errs] = np.swapaxes(Zc, -1, -2) @ E
            cons_rows.append(c)
    Jx = np.concatenate(Jx_rows, axis=1)
    Jg = np.concatenate(Jg_rows, axis=1)
    Jq = np.concatenate(Jq_rows, axis=1)
    if Jx.shape[1] < 6:
        raise SingularPoseError(f"{m.name}: only {Jx.shape[1]} wrenches act on the EE; the EE "
                                f"is not fully determined by the locked actuators")
    cond = _cond(Jx, m.length_scale)
    sing = _check_singular(m, Xf, cond, on_singular)
    # least squares covers redundantly constrained machines (more than 6 wrench rows)
    pinv = np.linalg.pinv(Jx[~sing]) if Jx.shape[1] > 6 else np.linalg.inv(Jx[~sing])
    J = np.full((N, 6, n), np.nan)
    Amap = np.full((N, 6, m.n_actuators), np.nan)
    J[~sing] = pinv @ Jg[~sing]
    Amap[~sing] = pinv @ Jq[~sing]
    cons = np.concatenate(cons_rows, axis=1) if cons_rows else np.zeros((N, 0, n))
    return EMJMResult(J, Jx, Jg, Jq, Amap, cond, sing, wrenches, kinds, cons, ik)


def _emjm_projector(m: Model, frames, pre, ref):
    N, n = ref.shape[0], m.n_errors
    M = np.zeros((N, 6, 6))
    R = np.zeros((N, 6, n))
    for li, (closures, passive, active, errs) in enumerate(_limb_layout(m)):
        A, P, _, E = limb_equations(m, frames, pre, ref, li)
        w = _weights(m, A.shape[1])
        A, P, E = (w[:, None] * B for B in (A, P, E))
        At = np.swapaxes(A, -1, -2)
        if P.shape[-1]:
            Pt = np.swapaxes(P, -1, -2)
            G = Pt @ P
            rhs = np.concatenate([Pt @ A, Pt @ E], axis=-1)
            sol = np.linalg.solve(G, rhs)
            a = rhs[..., :6]
            # A^T N A and A^T N E with N = I - P G^-1 P^T, never forming N
            M += At @ A - np.swapaxes(a, -1, -2) @ sol[..., :6]
            R[..., errs] += At @ E - np.swapaxes(a, -1, -2) @ sol[..., 6:]
        else:
            M += At @ A
            R[..., errs] += At @ E
    return M, R


def _projector_chunk(m: Model, frames, pre, ref, want_J: bool = True):
    """The projector route's (J, cond) at nominal frames (AoS, as from element_frames)."""
    M, R = _emjm_projector(m, frames, pre, ref)
    L = m.length_scale
    # M is the normal matrix of the weighted system: its condition number is that
    # of the stacked reduced Jacobian squared; scale rotation columns by 1/L first
    D = np.array([1, 1, 1, 1 / L, 1 / L, 1 / L])
    ev = np.linalg.eigvalsh(M * D[:, None] * D[None, :])
    cond = np.sqrt(ev[..., -1] / np.maximum(ev[..., 0], 1e-300))
    return (-np.linalg.solve(M, R) if want_J else None), cond


def emjm(m: Model, X, route: str = "projector", ik=None, chunk: int = 20000,
         on_singular: str = "raise", return_cond: bool = False, *, workers: int = 1,
         out: np.ndarray | None = None, client=None):
    """The EMJM J (..., 6, n) at task poses X (..., n_task): dX = J dg with locked actuators.

    ``route``: "projector" (fast), "screw" (SVD wrenches, :func:`emjm_full`) or "implicit"
    (loop-closure linearization). All agree to rounding for assemblable errors. Poses are
    processed in chunks of ``chunk`` so memory stays bounded. Singular poses raise
    :class:`SingularPoseError` (``on_singular="raise"``) or come out NaN ("flag", with
    ``return_cond=True`` to get the condition numbers). The condition number is that of the
    dimensionless J_x (rotation columns scaled by ``m.length_scale``); its wrench rows are
    unit wrenches on the screw route and an orthonormal basis of each limb's weighted
    null space on the projector and implicit routes, so the two differ by a few percent.

    Projector route, ``kin._FAST_MIN`` poses or more: the fast path (module notes at the end;
    IK included when ``ik`` is None). ``workers`` > 1 splits its chunks over that many
    processes (fork; results in shared memory; threads where fork is unavailable). ``out``: a contiguous array (..., 6, n) to
    write J into (e.g. float32 or a memory map, to keep a million poses small); it is
    returned. ``client``: a ``distributed.Client``; the chunks of ``chunk`` poses are
    computed on its workers (:func:`pkmerror.execution.emjm_on_client`).
    """
    if client is not None:
        from .execution import emjm_on_client
        return emjm_on_client(m, X, client=client, route=route, ik=ik, chunk=chunk,
                              on_singular=on_singular, return_cond=return_cond, out=out)
    Xf, shape = kin._as_batch(X, len(m.task_names), "X")
    if route not in ("projector", "screw", "implicit"):
        raise InputError(f"unknown EMJM route {route!r} (projector, screw, implicit)")
    if route == "projector" and Xf.shape[0] >= kin._FAST_MIN and _fast_setup(m)["ok"]:
        J, cond = _emjm_fast(m, Xf, ik, chunk, on_singular, return_cond, workers, out)
        J = out if out is not None else J.reshape(shape + (6, m.n_errors))
        return (J, cond.reshape(shape)) if return_cond else J
    if out is not None:
        raise InputError("emjm(out=...) needs the fast path: route='projector' and at least "
                         f"{kin._FAST_MIN} poses")
    outs, conds = [], []
    for s0 in range(0, Xf.shape[0], chunk):
        Xc = Xf[s0:s0 + chunk]
        ikc = None
        if ik is not None:
            ikc = kin.IKSolution(ik.X[s0:s0 + chunk], ik.T_ee[s0:s0 + chunk],
                                 ik.q[s0:s0 + chunk], ik.residual[s0:s0 + chunk])
        if route == "screw":
            res = emjm_full(m, Xc, ik=ikc, on_singular=on_singular)
            outs.append(res.J)
            conds.append(res.cond)
            continue
        _, _, ikc, frames, pre, ref = _nominal(m, Xc, ikc)
        if route == "implicit":
            # singularity is judged on J_x, as on the other routes (the implicit system's
            # own conditioning includes the passive joints and is not comparable)
            J = emjm_implicit(m, Xc, ik=ikc)
            _, cond = _projector_chunk(m, frames, pre, ref, want_J=False)
        else:
            J, cond = _projector_chunk(m, frames, pre, ref)
        sing = _check_singular(m, Xc, cond, on_singular)
        if np.any(sing):
            J[sing] = np.nan
        outs.append(J)
        conds.append(cond)
    J = np.concatenate(outs).reshape(shape + (6, m.n_errors))
    if return_cond:
        return J, np.concatenate(conds).reshape(shape)
    return J


def emjm_implicit(m: Model, X, ik=None, return_cond: bool = False):
    """EMJM by the implicit function theorem on the exact-FK closure residuals.

    All closures of all limbs at once: unknowns (dX, every passive joint error); the
    Jacobians are those that exact FK's Levenberg-Marquardt uses. Least squares over the
    redundant rows (exact for assemblable errors).
    """
    Xf, shape, ik, frames, pre, ref = _nominal(m, X, ik)
    N, n = Xf.shape[0], m.n_errors
    passive = [j for j in range(m.n_joints) if j not in m.actuated]
    pcol = {j: i for i, j in enumerate(passive)}
    closures = kin._closure_list(m)
    rows = 6 * len(closures)
    Ju = np.zeros((N, rows, 6 + len(passive)))
    Jg = np.zeros((N, rows, n))
    for c, (_, a, b, ee, joints, slots) in enumerate(closures):
        sl = slice(6 * c, 6 * c + 6)
        if ee:
            Ju[:, sl, :6] += ee * np.eye(6)
        for e, s in joints:
            el = m.elements[e]
            if el.joint in pcol:
                Ju[:, sl, 6 + pcol[el.joint]] += s * kin._twist(el.kind, frames[e], el.axis, ref)
        for e, k, s in slots:
            slot = m.elements[e].slots[k]
            Jg[:, sl, slot.error] += kin._slot_twist(slot.motion, pre[e][k], s * slot.sign, ref)
    w = _weights(m, rows)
    Ju *= w[:, None]
    Jg *= w[:, None]
    # minimum-norm least squares via normal equations on scaled columns
    cn = np.linalg.norm(Ju, axis=1) + 1e-300
    Jn = Ju / cn[:, None, :]
    H = np.swapaxes(Jn, -1, -2) @ Jn
    sol = -np.linalg.solve(H, np.swapaxes(Jn, -1, -2) @ Jg) / cn[..., None]
    J = sol[:, :6, :].reshape(shape + (6, n))
    if return_cond:
        ev = np.linalg.eigvalsh(H)
        return J, np.sqrt(ev[..., -1] / np.maximum(ev[..., 0], 1e-300)).reshape(shape)
    return J


# --------------------------------------------------------------------------- validation
def finite_difference_emjm(m: Model, X, h_length: float = 1e-2, h_angle: float = 1e-4,
                           ik=None) -> np.ndarray:
    """EMJM (..., 6, n) by central differences of the exact nonlinear model.

    Every column at every pose in one batched exact-FK solve (2 n configurations a pose),
    each started from the nominal configuration. Steps in mm and rad.
    """
    Xf, shape = kin._as_batch(X, len(m.task_names), "X")
    if ik is None:
        ik = kin.solve_ik(m, Xf)
    N, n = Xf.shape[0], m.n_errors
    h = np.array([h_angle if k == "angle" else h_length for k in m.error_kinds])
    G = np.concatenate([np.diag(h), -np.diag(h)])           # (2n, n)
    rep = lambda a: np.repeat(a, 2 * n, axis=0)
    start = kin.IKSolution(rep(Xf), rep(ik.T_ee), rep(ik.q), rep(ik.residual))
    g = np.tile(G, (N, 1))
    fk = kin.solve_fk(m, start.q[:, list(m.actuated)], g, start=start, tol=1e-12,
                      max_iter=30, raise_on_fail=False)
    if not np.all(fk.converged):
        # the 1e-12 target can sit below rounding at a few configurations: accept 1e-10
        bad = ~fk.converged & (fk.residual > 1e-10)
        if np.any(bad):
            raise kin.ConvergenceError(f"{m.name}: exact FK failed in the finite-difference "
                                       f"validator (residual {fk.residual.max():.3g} mm)")
    Tn = start.T_ee
    dp = fk.T_ee[:, :3, 3] - Tn[:, :3, 3]
    dth = kin.screw.log_so3(fk.T_ee[:, :3, :3] @ np.swapaxes(Tn[:, :3, :3], -1, -2))
    d = np.concatenate([dp, dth], axis=-1).reshape(N, 2, n, 6)
    J = (d[:, 0] - d[:, 1]) / (2 * h[None, :, None])
    return np.swapaxes(J, -1, -2).reshape(shape + (6, n))


def validate(m: Model, n_poses: int = 50, seed: int = 0, sizes=None, progress=None) -> dict:
    """Compare the EMJM with the exact model at ``n_poses`` random poses of W.

    Returns a dict with, per error column, the worst relative difference between central
    differences and the EMJM (``rel_err``, relative to the column's largest entry over the
    poses; columns that are zero to rounding report their absolute difference instead and
    are flagged ``zero``), and the second-order check: for error vectors of size s (mm for
    lengths, deg for angles, random signs) the worst |nonlinear - linear| pose error, and
    the log-log slope of that against s (2 for a correct first-order model).
    """
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    X = lo + rng.random((n_poses, lo.size)) * (hi - lo)
    ik = kin.solve_ik(m, X)
    J = emjm(m, X, ik=ik)
    if progress:
        progress("EMJM done; finite differences of the exact model")
    Jfd = finite_difference_emjm(m, X, ik=ik)
    scale = np.max(np.abs(J), axis=(0, 1))
    diff = np.max(np.abs(Jfd - J), axis=(0, 1))
    zero = scale < 1e-9 * max(np.max(scale), 1.0)
    rel = np.where(zero, diff, diff / np.where(zero, 1.0, scale))
    sizes = np.geomspace(1e-3, 1e-1, 5) if sizes is None else np.asarray(sizes)
    signs = rng.choice([-1.0, 1.0], size=m.n_errors)
    unit = np.array([np.pi / 180 if k == "angle" else 1.0 for k in m.error_kinds]) * signs
    gaps, slope = second_order_gaps(m, X, unit, sizes, J=J, ik=ik, progress=progress)
    return {"X": X, "names": m.error_names, "rel_err": rel, "abs_err": diff, "scale": scale,
            "zero": zero, "sizes": sizes, "gap_position": gaps[:, 0],
            "gap_orientation": gaps[:, 1], "slope_position": slope[0],
            "slope_orientation": slope[1], "worst_rel": float(np.max(rel[~zero], initial=0.0))}


# =========================================================================== fast path
# The screw route again, on the struct-of-arrays kernels of ``kinematics`` (pose axis last),
# for batches of ``kin._FAST_MIN`` poses and more. Per limb, at the nominal configuration:
#
# - the limb's Jacobian J = [P Q] (its closures' rows; a spherical joint's closure reduced to
#   the velocity of its centre, which removes its three twists exactly) and H = J^T J;
# - active wrenches w_a = J H^-1 e_a for each actuator a: reciprocal to every other joint
#   twist of the limb, not to its own;
# - constraint wrenches: the part of null(J^T) that acts on the EE, picked as columns of
#   N_J A (N_J = I - J H^-1 J^T) by pivoting on A^T N_J A; the rest of null(J^T) holds the
#   consistency conditions, which act on no pose coordinate.
#
# Each wrench is turned into (f, m) at O'; its J_x row is its EE part and its J_g row its
# reciprocal products with the error twists, read off as components in the error's frame.
# With six wrench rows J = J_x^-1 J_g; that is the projector route's J exactly (both solve
# the per-limb wrench equations of a square system). Poses whose J_x looks ill-conditioned
# (estimate above _FAST_COND) and any pose a factorization fails at are recomputed by the
# reference projector, so the singular-pose semantics are unchanged.
_FAST_COND = 1e4
_PIECE = 512           # poses a piece of the final product (cache-sized)


def _fast_setup(m: Model):
    """Per model (cached in the SoA plan): constraint wrench counts per limb, and whether
    the fast route applies (six wrench rows, agreement with the projector at some nodes)."""
    plan = kin._plan(m)
    if plan.emjm is not None:
        return plan.emjm
    info = {"ok": False, "kc": None, "why": ""}
    plan.emjm = info
    try:
        W = kin._warm_grid(m)
        nodes = np.flatnonzero(W.ok)
        if nodes.size == 0:
            info["why"] = "no usable grid node"
            return info
        pick = nodes[np.linspace(0, nodes.size - 1, min(16, nodes.size)).astype(int)]
        s = kin._fast_ik(m, W.nodes[pick])
        if not s.ok.all():
            info["why"] = "IK failed at grid nodes"
            return info
        kc = []
        fr, pf = _fast_frames(m, s.q, s.Ree, s.pee)
        for lg in plan.limb_groups:
            J = kin._jacobian_soa(m, lg, plan.els, fr, pf, s.pee, (),
                                  np.zeros((lg.rows, lg.nu, s.pee.shape[1])))
            A = _ee_columns(m, lg, fr, pf, s.pee)
            H = np.einsum("rin,rjn->nij", J, J)
            Jp = np.moveaxis(J, -1, 0)
            Ap = np.moveaxis(A, -1, 0)
            Y = np.linalg.solve(H, np.swapaxes(Jp, -1, -2) @ Ap)
            NA = Ap - Jp @ Y
            MJ = np.swapaxes(Ap, -1, -2) @ NA
            D = np.array([1, 1, 1, 1 / m.length_scale, 1 / m.length_scale, 1 / m.length_scale])
            ev = np.linalg.eigvalsh(MJ * D[:, None] * D[None, :])
            # scale: the dimensionless A^T A (unit-size entries), so that a limb without
            # constraint wrenches reads rank 0, not rank-of-rounding
            big = np.linalg.eigvalsh(np.swapaxes(Ap, -1, -2) @ Ap * D[:, None] * D[None, :])
            ranks = np.sum(ev > 1e-9 * np.maximum(big[:, -1:], 1e-300), axis=-1)
            if np.unique(ranks).size != 1:
                info["why"] = "constraint wrench count varies"
                return info
            kc.append(int(ranks[0]))
        if sum(kc) + sum(lg.n_act for lg in plan.limb_groups) != 6:
            info["why"] = "not six wrench rows"
            return info
        info["kc"] = kc
        Jf, cond, ok = _emjm_soa(m, s.q, s.Ree, s.pee, kc)
        ik = s.solution(m)
        frames, pre = kin.element_frames(m, ik.T_ee, ik.q, None, pre=True)
        M, R = _emjm_projector(m, frames, pre, ik.T_ee[:, :3, 3])
        Jr = -np.linalg.solve(M, R)
        scale = np.maximum(np.max(np.abs(Jr), axis=(0, 1)), 1e-300)
        nz = scale > 1e-9 * scale.max()
        rel = np.max(np.abs(Jf - Jr), axis=(0, 1))[nz] / scale[nz]
        if not ok.all() or not np.all(rel < 1e-8):
            info["why"] = f"disagrees with the projector route ({np.max(rel):.2g})"
            return info
        info["ok"] = True
    except (np.linalg.LinAlgError, PkmError) as exc:     # pragma: no cover - odd models
        info["why"] = f"setup failed: {exc}"
    return info


def _fast_frames(m, q, Ree, pee):
    """Frames for the EMJM: every element but the inner ones of spherical joints, the
    frames before the motion of those that carry error slots."""
    plan = kin._plan(m)
    slot_els = {e for e, el in enumerate(m.elements) if el.slots}
    skip = {e for s in plan.sph for e in s.e[1:]} - slot_els
    stop = {s.e[0] for s in plan.sph} - slot_els
    elems = [i for i in range(len(plan.els)) if i not in skip]
    fr, pf = kin._frames_soa(plan.els, elems, Ree, pee, q, stop=stop,
                             keep_pre={e for e in slot_els if plan.els[e].kind != "fixed"})
    for e in slot_els:
        if plan.els[e].kind == "fixed":
            pf[e] = fr[e]
    return fr, pf


def _ee_columns(m, g, fr, pf, pee):
    """A (rows, 6, n): the EE twist (dp, dth) at O' in the rows of group g's closures."""
    L = m.length_scale
    A = np.zeros((g.rows, 6, pee.shape[1]))
    for c in g.closures:
        if not c.ee:
            continue
        r0 = c.row0
        for k in range(3):
            A[r0 + k, k] = c.ee
        if c.kind == "full":
            for k in range(3):
                A[r0 + 3 + k, 3 + k] = c.ee * L
        else:                                   # velocity of point x: v + w x (x - O')
            d = kin._point(c.pa if c.ee > 0 else c.pb, fr, pf) - pee
            A[r0, 4], A[r0, 5] = c.ee * d[2], -c.ee * d[1]
            A[r0 + 1, 3], A[r0 + 1, 5] = -c.ee * d[2], c.ee * d[0]
            A[r0 + 2, 3], A[r0 + 2, 4] = c.ee * d[1], -c.ee * d[0]
    return A


@lru_cache(maxsize=64)
def _limb_slots_cached(m, li):
    g = kin._plan(m).limb_groups[li]
    out = []
    for c in g.closures:
        byel = {}
        for e, k, s in kin.closure_terms(m, c.a, c.b)[2]:
            slot = m.elements[e].slots[k]
            byel.setdefault(e, []).append((slot.motion, slot.error, s * slot.sign))
        out.append(byel)
    errs = sorted({err for byel in out for sl in byel.values() for _, err, _ in sl})
    return out, errs


def _limb_slots(m, g):
    """Error slots of limb group g per closure, [{element: [(motion, error, sign)]}], and
    the sorted errors they carry."""
    return _limb_slots_cached(m, kin._plan(m).limb_groups.index(g))


def _emjm_soa(m, q, Ree, pee, kc, out=None, exact_cond=False):
    """EMJM (n, 6, n_err) at nominal configurations q (nj, n) on EE poses (Ree, pee), SoA,
    written into ``out`` if given. Returns (J, condition estimate of the unit-row
    dimensionless J_x (n,), ok (n,)); with ``exact_cond`` also the projector route's
    condition number and where it was obtained, (cond (n,), ok (n,))."""
    plan = kin._plan(m)
    els = plan.els
    n = pee.shape[1]
    L = m.length_scale
    fr, pf = _fast_frames(m, q, Ree, pee)
    exact = _projector_cond_soa(m, fr, pf, pee) if exact_cond else None
    Jx = np.zeros((6, 6, n))
    ok = np.ones(n, bool)
    blocks = []
    row = 0
    for li, g in enumerate(plan.limb_groups):
        J = kin._jacobian_soa(m, g, els, fr, pf, pee, (), np.zeros((g.rows, g.nu, n)))
        Lm, dinv, okc = kin._gram_chol(J)
        ok &= okc
        na = g.n_act
        E = np.zeros((g.nu, na, n))
        for t in range(na):
            E[g.nu - na + t, t] = 1.0
        Wr = [np.einsum("rin,ikn->rkn", J, kin._bwd_soa(Lm, dinv, kin._fwd_soa(Lm, dinv, E)))]
        if kc[li]:
            # columns of N_J A, pivoted on diag(A^T N_J A) = diag(A^T A) - |L^-1 J^T A e_k|^2
            A = _ee_columns(m, g, fr, pf, pee)
            JA, AA = _jt_ee(m, g, J, fr, pf, pee)
            Y = kin._fwd_soa(Lm, dinv, JA)
            dg = AA - np.einsum("ikn,ikn->kn", Y, Y)
            cols = []
            for t in range(kc[li]):
                k = np.argmax(dg, axis=0)[None, :]
                Yk = np.take_along_axis(Y, k[None], axis=1)[:, 0]
                Ak = np.take_along_axis(A, k[None], axis=1)[:, 0]
                cols.append(Ak - np.einsum("rin,in->rn", J, kin._bwd_soa(Lm, dinv, Yk)))
                if t + 1 < kc[li]:            # Schur update of the diagonal
                    Mk = np.einsum("rin,rn->in", A, Ak) - np.einsum("jin,jn->in", Y, Yk)
                    dg = dg - Mk ** 2 / np.take_along_axis(dg, k, axis=0)
            Wr.append(np.stack(cols, axis=1))
        Wr = np.concatenate(Wr, axis=1)                 # (rows, kw, n)
        kw = Wr.shape[1]
        slots_g, errs = _limb_slots(m, g)
        loc = {e: i for i, e in enumerate(errs)}
        Jg = np.zeros((kw, len(errs), n))               # this limb's wrench rows, errors
        for c, byel in zip(g.closures, slots_g):
            f = Wr[c.row0:c.row0 + 3]
            if c.kind == "full":
                mm = Wr[c.row0 + 3:c.row0 + 6] * L
            else:                                       # a force through the centre
                mm = kin._cross((kin._point(c.pa, fr, pf) - pee)[:, None, :], f)
            if c.ee:
                Jx[row:row + kw, :3] += c.ee * np.moveaxis(f, 0, 1)
                Jx[row:row + kw, 3:] += c.ee * np.moveaxis(mm, 0, 1)
            for e, slots in byel.items():
                R, p = pf[e]
                R = np.broadcast_to(R, (3, 3, n))
                if any(mi < 3 for mi, _, _ in slots):
                    fl = np.einsum("jkn,jwn->kwn", R, f)          # f in the error's frame
                if any(mi >= 3 for mi, _, _ in slots):          # moment about its origin
                    ml = np.einsum("jkn,jwn->kwn", R,
                                   mm + kin._cross((pee - p)[:, None, :], f))
                for mi, err, s in slots:
                    Jg[:, loc[err]] -= s * (fl if mi < 3 else ml)[mi % 3]
        blocks.append((row, kw, errs, Jg))
        row += kw
    # J = J_x^-1 J_g: unit rows of the dimensionless J_x, normal equations
    D = np.array([1, 1, 1, 1 / L, 1 / L, 1 / L])
    S = Jx * D[None, :, None]
    nr = 1.0 / np.sqrt(np.einsum("ikn,ikn->in", S, S))
    S *= nr[:, None, :]
    Lb, db, okb = kin._gram_chol(S)
    ok &= okb
    K = kin._bwd_soa(Lb, db, kin._fwd_soa(Lb, db, np.ascontiguousarray(S.transpose(1, 0, 2))))
    cond = np.sqrt(6.0 * np.einsum("ijn,ijn->n", K, K))   # >= cond(S): tr(B) tr(B^-1)
    K *= nr[None, :, :]
    K *= D[:, None, None]
    if out is None:
        out = np.empty((n, 6, m.n_errors))
    flat = out.reshape(n, 6 * m.n_errors)
    # J = K Jg limb block by limb block, in pieces of poses that stay in cache, each written
    # pose-major (the output layout) at once
    buf = np.zeros((6, m.n_errors, min(n, _PIECE)))
    for a in range(0, n, _PIECE):
        b = min(n, a + _PIECE)
        piece = buf[..., :b - a]
        for r0, kw, errs, Jg in blocks:
            if not errs:
                continue
            if errs[-1] - errs[0] + 1 == len(errs):                # a run of columns
                np.einsum("iwn,wen->ien", K[:, r0:r0 + kw, a:b], Jg[..., a:b],
                          out=piece[:, errs[0]:errs[-1] + 1])
            else:
                piece[:, errs] = np.einsum("iwn,wen->ien", K[:, r0:r0 + kw, a:b], Jg[..., a:b])
        _pose_major(piece.reshape(6 * m.n_errors, b - a), flat[a:b])
    ok &= np.isfinite(cond)
    return (out, cond, ok) if exact is None else (out, cond, ok, exact)


def _pose_major(a, out=None):
    """a (k, n) -> (n, k) contiguous, by bands of rows (a plain transposed copy is several
    times slower: every written row is then a cache miss)."""
    k, n = a.shape
    out = np.empty((n, k)) if out is None else out
    for s in range(0, k, 18):
        np.copyto(out[:, s:s + 18], a[s:s + 18].T)
    return out


def _jt_ee(m, g, J, fr, pf, pee):
    """J^T A (nu, 6, n) and diag(A^T A) (6, n) of group g from the structure of A (the EE
    columns, see _ee_columns): +-diag(1, 1, 1, L, L, L) on full closures, +-[I, -hat(d)]
    (d = centre - O') on point closures."""
    L = m.length_scale
    n = pee.shape[1]
    JA = np.zeros((g.nu, 6, n))
    AA = np.zeros((6, n))
    w = np.array([1.0, 1.0, 1.0, L, L, L])
    for c in g.closures:
        if not c.ee:
            continue
        Jc = J[c.row0:c.row0 + c.rows]
        if c.kind == "full":
            JA += (c.ee * w)[None, :, None] * Jc.transpose(1, 0, 2)
            AA += (w ** 2)[:, None]
        else:
            d = kin._point(c.pa if c.ee > 0 else c.pb, fr, pf) - pee
            JA[:, :3] += c.ee * Jc.transpose(1, 0, 2)
            JA[:, 3:] += c.ee * kin._cross(d[:, None, :], Jc).transpose(1, 0, 2)
            AA[:3] += 1.0
            AA[3:] += (d * d).sum(0) - d * d
    return JA, AA


def _fast_range(m, Xf, ik, a, b, step, J, cond, check, return_cond):
    """The fast EMJM of poses a..b-1 of Xf in chunks of ``step``, written into J (N, 6, n),
    cond (N,) (the projector's condition number where computed, else the estimate) and
    check (N,) (the condition number the singularity test reads: the projector's where the
    estimate is large, 0 elsewhere). Returns IK failures as (ok, residual, failing limb)
    over a..b-1, or None."""
    kc = _fast_setup(m)["kc"]
    # the spherical joints' angles matter only to error slots inside them
    needs_angles = any(m.elements[e].slots for sp in kin._plan(m).sph for e in sp.e[1:])
    fails = None
    for s0 in range(a, b, step):
        s1 = min(b, s0 + step)
        if ik is None:
            s = kin._fast_ik(m, Xf[s0:s1], angles=needs_angles)
            if not s.ok.all():
                if fails is None:
                    fails = (np.ones(b - a, bool), np.zeros(b - a), np.full(b - a, -1))
                fails[0][s0 - a:s1 - a], fails[1][s0 - a:s1 - a] = s.ok, s.res
                fails[2][s0 - a:s1 - a] = s.fail
                continue
            q, Ree, pee = s.q, s.Ree, s.pee
        else:
            q = np.ascontiguousarray(ik.q[s0:s1].T)
            Ree, pee = kin._to_soa(ik.T_ee[s0:s1])
        res = _emjm_soa(m, q, Ree, pee, kc, out=J[s0:s1], exact_cond=return_cond)
        Jc, ce, ok = res[:3]
        sus = ~ok | (ce > _FAST_COND)
        if return_cond:
            ce, okx = res[3]
            sus |= ~okx
        chk = np.zeros(s1 - s0)
        if sus.any():
            # the reference projector, J and condition number, where the fast route is unsure
            idx = np.flatnonzero(sus)
            if ik is None:
                s.fill_angles(m, idx)            # the reference needs every joint
            T = kin._to_aos(np.broadcast_to(Ree, (3, 3, s1 - s0))[..., idx], pee[:, idx])
            frames, pre = kin.element_frames(m, T, np.ascontiguousarray(q[:, idx].T), None,
                                             pre=True)
            Jr, cr = _projector_chunk(m, frames, pre, T[:, :3, 3])
            Jc[idx] = Jr
            ce[idx] = cr
            chk[idx] = cr
        cond[s0:s1] = ce
        check[s0:s1] = chk
    return fails


def _emjm_fast(m, Xf, ik, chunk, on_singular, return_cond, workers, out):
    """emjm's fast path over a flat batch: (J (N, 6, n), cond (N,))."""
    N = Xf.shape[0]
    if ik is None:
        kin.check_workspace(m, Xf)
    elif ik.q.shape[0] != N:
        raise InputError(f"ik has {ik.q.shape[0]} poses, X has {N}")
    if out is not None:
        J = out.reshape(N, 6, m.n_errors) if out.size == N * 6 * m.n_errors else None
        if J is None or not np.shares_memory(J, out):
            raise InputError(f"out must have shape (..., 6, {m.n_errors}) with the poses of X "
                             f"({N}), contiguous; got {out.shape}")
    elif workers > 1 and N >= 2 * kin._FAST_MIN:
        J = _shared((N, 6, m.n_errors))       # the workers write their poses in place
    else:
        J = np.empty((N, 6, m.n_errors))
    cond = np.empty(N)
    check = np.empty(N)
    # chunks of equal size, an even number of them (two workers share them evenly); the
    # split does not depend on ``workers``, so neither do the results
    step = max(1, min(chunk, kin._FAST_CHUNK))
    nch = -(-N // step)
    nch += nch % 2 if N >= 2 * kin._FAST_MIN else 0
    step = -(-N // nch)
    workers = max(1, min(int(workers), nch))
    if workers > 1:
        fails = _fast_parallel(m, Xf, ik, step, J, cond, check, return_cond, workers)
    else:
        fails = _fast_range(m, Xf, ik, 0, N, step, J, cond, check, return_cond)
    if fails is not None:
        kin._raise_fast_failures(m, Xf, *fails)
    sing = _check_singular(m, Xf, check, on_singular)
    if np.any(sing):
        J[sing] = np.nan
    if isinstance(J, _SharedArray):
        J = J.view(np.ndarray)                # a plain array (its memory stays shared)
    return J, cond


class _SharedArray(np.ndarray):
    """An ndarray in anonymous shared memory (forked workers write into it in place)."""
    _pkm_shared = True


def _shared(shape, dtype=float):
    """A zeroed array in anonymous shared memory: forked workers write, the parent reads."""
    count = int(np.prod(shape))
    buf = mmap.mmap(-1, max(count * np.dtype(dtype).itemsize, 1))
    return np.frombuffer(buf, dtype=dtype, count=count).reshape(shape).view(_SharedArray)


def _fast_worker(conn, m, Xf, ik, a, b, step, J, cond, check, return_cond):
    try:
        conn.send(("ok", _fast_range(m, Xf, ik, a, b, step, J, cond, check, return_cond)))
    except BaseException:                         # report, never hang the parent
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def _fast_parallel(m, Xf, ik, step, J, cond, check, return_cond, workers):
    """_fast_range over ``workers`` processes (the parent and forked children, which write
    into shared memory), contiguous runs of chunks each; J, cond and check are filled in
    place. Forked processes scale better than threads here (1.7x against 1.3x on two
    cores: the kernels' Python between numpy calls holds the GIL); where fork is not
    available, threads."""
    import multiprocessing as mp
    try:
        ctx = mp.get_context("fork")
    except ValueError:                                # pragma: no cover - no fork (Windows)
        return _fast_threads(m, Xf, ik, step, J, cond, check, return_cond, workers)
    N = Xf.shape[0]
    nchunks = -(-N // step)
    cuts = [min(N, step * round(nchunks * k / workers)) for k in range(workers + 1)]
    shared = getattr(J, "_pkm_shared", False) or (isinstance(J, np.memmap)
                                                   and J.mode in ("r+", "w+"))
    Js = J if shared else _shared(J.shape, J.dtype)
    cs, ks = _shared((N,)), _shared((N,))
    procs = []
    for k in range(1, workers):
        rd, wr = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_fast_worker, args=(wr, m, Xf, ik, cuts[k], cuts[k + 1], step,
                                                   Js, cs, ks, return_cond), daemon=True)
        p.start()
        wr.close()
        procs.append((p, rd, cuts[k], cuts[k + 1]))
    results = [(0, cuts[1], _fast_range(m, Xf, ik, 0, cuts[1], step, Js, cs, ks, return_cond))]
    errors = []
    for p, rd, a, b in procs:
        try:
            status, val = rd.recv()
        except EOFError:
            status, val = "error", f"worker for poses {a}..{b - 1} died (exit code {p.exitcode})"
        p.join()
        if status == "error":
            errors.append(val)
        else:
            results.append((a, b, val))
    if errors:
        raise RuntimeError("emjm worker failed:\n" + errors[0])
    if Js is not J:
        J[...] = Js
    cond[...] = cs
    check[...] = ks
    return _merge_fails(N, results)


def _fast_threads(m, Xf, ik, step, J, cond, check, return_cond, workers):
    """_fast_range over ``workers`` threads, one chunk a task (numpy releases the GIL in
    its array operations)."""
    from concurrent.futures import ThreadPoolExecutor
    N = Xf.shape[0]
    with ThreadPoolExecutor(max_workers=workers) as ex:
        parts = [(a, min(N, a + step), ex.submit(_fast_range, m, Xf, ik, a, min(N, a + step),
                                                 step, J, cond, check, return_cond))
                 for a in range(0, N, step)]
        results = [(a, b, f.result()) for a, b, f in parts]
    return _merge_fails(N, results)


def _merge_fails(N, results):
    fails = None
    for a, b, f in results:
        if f is not None:
            if fails is None:
                fails = (np.ones(N, bool), np.zeros(N), np.full(N, -1))
            fails[0][a:b], fails[1][a:b], fails[2][a:b] = f
    return fails


def _projector_cond_soa(m, fr, pf, pee):
    """The projector route's condition number (sqrt of that of D M D, M = sum_i A^T N_i A in
    the weighted 6-row metric at O') from SoA frames. A spherical joint's three twists are
    replaced by a basis of the same span: rotations about its centre (its angles are not
    needed). Returns (cond (n,), ok (n,))."""
    plan = kin._plan(m)
    L = m.length_scale
    n = pee.shape[1]
    w = np.array([1.0, 1.0, 1.0, L, L, L])
    M = np.zeros((6, 6, n))
    ok = np.ones(n, bool)
    act = set(m.actuated)
    for g in plan.limb_groups:
        passive = [int(j) for j in g.joints if int(j) not in act]
        col = {j: i for i, j in enumerate(passive)}
        nsph = sum(c.kind == "point" for c in g.closures)
        P = np.zeros((6 * len(g.closures), len(passive) + 3 * nsph, n))
        PA = np.zeros((P.shape[1], 6, n))
        AA = np.zeros(6)
        extra = len(passive)
        for ci, c in enumerate(g.closures):
            r0 = 6 * ci
            for e, s in c.terms:
                el = plan.els[e]
                if el.joint not in col:
                    continue
                R, p = fr[e]
                a = R[:, el.k] * el.sgn if el.k >= 0 else np.matmul(el.axis, R)
                k = col[el.joint]
                if el.kind == "P":
                    P[r0:r0 + 3, k] = a * s
                else:
                    P[r0:r0 + 3, k] = kin._cross(a, pee - p) * (s / L)
                    P[r0 + 3:r0 + 6, k] = a * s
            if c.kind == "point":                  # rotations about the centre
                d = (pee - kin._point(c.pa, fr, pf)) / L
                for k in range(3):
                    ek = np.zeros((3, 1))
                    ek[k] = 1.0
                    P[r0:r0 + 3, extra + k] = kin._cross(ek, d)
                    P[r0 + 3 + k, extra + k] = 1.0
                extra += 3
            if c.ee:
                PA += (c.ee * w)[None, :, None] * P[r0:r0 + 6].transpose(1, 0, 2)
                AA += w ** 2
        Lm, dinv, okc = kin._gram_chol(P)
        ok &= okc
        Y = kin._fwd_soa(Lm, dinv, PA)
        M -= np.einsum("jin,jkn->ikn", Y, Y)
        M[np.arange(6), np.arange(6)] += AA[:, None]
    D = np.array([1, 1, 1, 1 / L, 1 / L, 1 / L])
    M *= (D[:, None] * D[None, :])[..., None]
    lo, hi, okc = _sym_extremes(M)
    ok &= okc & (lo > 0)
    return np.sqrt(hi / np.where(lo > 0, lo, 1e-300)), ok


# an iterate that lands on an eigenvalue makes H overflow to inf: the step is then 0, which
# is the right answer, so the warning is noise
@np.errstate(over="ignore", invalid="ignore")
def _sym_extremes(A, iters=10):
    """Smallest and largest eigenvalues of symmetric positive definite matrices A (k, k, n):
    Householder tridiagonalization, then Laguerre's method on det(T - x I) from 0 and from
    Gershgorin's upper bound (it converges monotonically, cubically, to the extreme roots of
    a real-rooted polynomial). Returns (lo, hi, ok); ok is False where it had not settled
    (callers take those elsewhere)."""
    k, _, n = A.shape
    A = A.copy()
    for j in range(k - 2):
        x = A[j + 1:, j]                                     # (k - j - 1, n)
        nx = np.sqrt(np.einsum("in,in->n", x, x))
        alpha = -np.where(x[0] >= 0, 1.0, -1.0) * nx
        v = x.copy()
        v[0] -= alpha
        nv = np.sqrt(np.einsum("in,in->n", v, v))
        v /= np.where(nv > 0, nv, 1.0)
        S = A[j + 1:, j + 1:]
        p = np.einsum("ikn,kn->in", S, v)
        q = 2.0 * (p - np.einsum("in,in->n", v, p) * v)
        S -= v[:, None] * q[None, :] + q[:, None] * v[None, :]
        A[j + 1, j] = alpha
        A[j + 2:, j] = 0.0
    a = np.stack([A[i, i] for i in range(k)])               # (k, n)
    b2 = np.stack([A[i + 1, i] ** 2 for i in range(k - 1)])
    rad = np.zeros((k, n))
    bb = np.sqrt(b2)
    rad[:-1] += bb
    rad[1:] += bb
    x = np.stack([np.zeros(n), (a + rad).max(0)])           # below / above all roots
    floor = 1e-150 * np.maximum(x[1], 1e-300)                # |d| kept off zero
    done = np.zeros((2, n), bool)
    for _ in range(iters):
        # G = sum 1/(x - l_i) = (log det)', H = sum 1/(x - l_i)^2 = -G', by the LDL^T
        # recurrence d_i = a_i - x - b_i-1^2 / d_i-1 and its first two derivatives
        d = a[0] - x
        d = np.where(np.abs(d) < floor, floor, d)
        g1 = -1.0 / d                                        # d_i' / d_i
        g2 = np.zeros_like(x)                                # d_i'' / d_i
        G = g1.copy()
        H = g1 * g1
        for i in range(1, k):
            r = b2[i - 1] / d                                # b^2 / d_i-1
            g2n = r * (g2 - 2.0 * g1 * g1)                   # times 1 / d_i below
            g1n = -1.0 + r * g1
            d = a[i] - x - r
            d = np.where(np.abs(d) < floor, floor, d)
            g1, g2 = g1n / d, g2n / d
            G += g1
            H += g1 * g1 - g2
        # Laguerre's step: cubic convergence to the nearest root from outside the spectrum
        sq = np.sqrt(np.maximum((k - 1) * (k * H - G * G), 0.0))
        den = np.where(G >= 0, G + sq, G - sq)
        step = np.where(done, 0.0, k / np.where(den == 0, 1.0, den))
        x = x - step
        done |= np.abs(step) <= 1e-13 * np.abs(x)
    ok = done.all(axis=0) & np.isfinite(x).all(axis=0)
    return x[0], x[1], ok


def second_order_gaps(m: Model, X, direction, sizes, J=None, ik=None, progress=None):
    """Worst |nonlinear - linear| pose error over poses X for errors ``s * direction``.

    Returns (gaps (len(sizes), 2): position mm, orientation rad; log-log slopes (2,) of
    the gaps against s). A correct first-order model has slopes 2.
    """
    Xf, _ = kin._as_batch(X, len(m.task_names), "X")
    if ik is None:
        ik = kin.solve_ik(m, Xf)
    if J is None:
        J = emjm(m, Xf, ik=ik)
    sizes = np.asarray(sizes, dtype=float)
    gaps = []
    for s in sizes:
        g = s * np.asarray(direction, dtype=float)
        d = kin.pose_error(m, Xf, g, ik=ik) - J @ g
        gaps.append([np.max(np.linalg.norm(d[:, :3], axis=1)),
                     np.max(np.linalg.norm(d[:, 3:], axis=1))])
        if progress:
            progress(f"second-order check at s = {s:.3g}")
    gaps = np.array(gaps)
    slopes = np.array([np.polyfit(np.log(sizes), np.log(gaps[:, k]), 1)[0] for k in range(2)])
    return gaps, slopes
