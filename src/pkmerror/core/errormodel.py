"""The error mapping Jacobian (EMJM) by screw theory, and its two cross-checks.

For every limb the linearized closures read ``A dX + P dq_p + Q dq_a + E dg = 0``, one
6-row block per closure (twists at O' in base axes): ``A`` holds +-I where a closure frame
sits on the EE, ``P`` / ``Q`` the unit twists of the passive / actuated joints, ``E`` the
unit error twists ``Ad(frame) e_k``. Substructure loops are more closures of the limb.

- **Screw route** (``route="screw"``): the left null space of ``P`` (SVD) holds the
  wrenches reciprocal to every passive twist; those with a non-zero EE part ``W = A^T y``
  are the active and constraint wrenches (the seed's "correlated" ones), those with
  ``W = 0`` consistency conditions (errors that cannot be assembled without deformation).
  Stacking the limbs gives ``J_x dX = J_q dq_a + J_g dg``.
- **Projector route** (default): the same elimination with the projector N onto that null
  space, ``sum A^T N A dX = -sum A^T N E dg``, in the compiled :mod:`pkmerror.core.kernels` (the
  IK fused in per pose): the screw route's least squares in the same metric, the same J.
- **Loop linearization** (:func:`emjm_implicit`): the implicit function theorem on the
  residuals exact FK solves, all limbs at once: a third, independent derivation.

Units: J rows (dp_x, dp_y, dp_z, dth_x, dth_y, dth_z); mm/mm, mm/rad, rad/mm, rad/rad.
"""
from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass, field

import numba
import numpy as np

from pkmerror.core import execution, kernels
from pkmerror.core import kinematics as kin
from pkmerror.core import limits as strokes
from pkmerror.errors import InputError, SingularPoseError, UnreachablePoseError
from pkmerror.core.model import Model

__all__ = ["emjm", "emjm_chunks", "emjm_full", "emjm_implicit", "EMJMResult", "limb_equations",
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


_limb_layout = kin.ModelCache(_limb_layout, kin.layout_key, maxsize=64)   # per machine


def limb_equations(m: Model, frames, pre, ref, li: int):
    """Blocks (A, P, Q, E) of limb ``li``'s linearized closures at reference point ``ref``:
    (N, 6c, 6), (N, 6c, n_passive), (N, 6c, n_active), (N, 6c, n_limb_errors)."""
    closures, passive, active, errs = _limb_layout(m)[li]
    N, rows = ref.shape[0], 6 * len(closures)
    pcol, acol = {j: i for i, j in enumerate(passive)}, {j: i for i, j in enumerate(active)}
    ecol = {e: i for i, e in enumerate(errs)}
    A, P, Q, E = (np.zeros((N, rows, k)) for k in (6, len(passive), len(active), len(errs)))
    for c, (ee, joints, slots) in enumerate(closures):
        sl = slice(6 * c, 6 * c + 6)
        if ee:
            A[:, sl, :] = ee * np.eye(6)
        for e, s in joints:
            el = m.elements[e]
            t = s * kin.joint_twist(el.kind, frames[e], el.axis, ref)
            if el.joint in pcol:
                P[:, sl, pcol[el.joint]] += t
            else:
                Q[:, sl, acol[el.joint]] += t
        for e, k, s in slots:
            slot = m.elements[e].slots[k]
            E[:, sl, ecol[slot.error]] += kin.error_twist(slot.motion, pre[e][k], s * slot.sign,
                                                          ref)
    return A, P, Q, E


def _weights(m: Model, rows: int) -> np.ndarray:
    # rotation rows are scaled by a length so that mm and rad rows weigh alike
    return np.tile([1.0, 1.0, 1.0] + [m.length_scale] * 3, rows // 6)


def _nominal(m: Model, X, ik):
    """(flat X or None, leading shape, the Configuration, frames, pre, reference points) of
    the public boundary's X (a Configuration, or task poses with ``ik`` or solved once)."""
    cfg = kin.configuration(m, X, ik)
    shape = (cfg.n,) if isinstance(X, kin.Configuration) else kin.as_batch(
        X, len(m.task_names), "X")[1]
    return (cfg.X, shape, cfg) + tuple(cfg.frames(m)) + (cfg.T_ee[:, :3, 3],)


def _cond(Jx: np.ndarray, L: float) -> np.ndarray:
    """Condition number of J_x with unit rows and rotation columns scaled by L."""
    S = Jx * np.array([1, 1, 1, 1 / L, 1 / L, 1 / L])
    S = S / np.linalg.norm(S, axis=-1, keepdims=True)
    s = np.linalg.svd(S, compute_uv=False)
    return s[..., 0] / np.maximum(s[..., -1], 1e-300)


def _check_singular(m, Xf, cond, on_singular):
    """Poses (N,) bool where cond > SINGULAR_COND; SingularPoseError for the first with
    ``on_singular="raise"`` (its X where the poses have task coordinates)."""
    sing = cond > SINGULAR_COND
    if on_singular == "raise" and sing.any():
        i = int(np.flatnonzero(sing)[0])
        at = "" if Xf is None else f" X = {np.array2string(Xf[i], precision=4)}"
        raise SingularPoseError(
            f"{m.name}: J_x is singular at {int(sing.sum())} pose(s); first: pose {i}"
            f"{at}, condition number {cond[i]:.3g}",
            cond=cond[sing], indices=np.flatnonzero(sing))
    return sing


def emjm_full(m: Model, X, route: str = "screw", ik=None, on_singular: str = "raise",
              tol: float = 1e-9) -> EMJMResult:
    """EMJM with J_x, J_g, J_q, the wrenches, the actuator map and consistency conditions
    by the screw route (SVD null spaces). ``on_singular``: "raise" (SingularPoseError with
    the condition numbers) or "flag" (J NaN at those poses, ``singular`` marks them)."""
    if route != "screw":
        raise InputError("emjm_full computes the screw route; use emjm(route=...) for others")
    Xf, shape, ik, frames, pre, ref = _nominal(m, X, ik)
    N, n = ik.n, m.n_errors
    act_pos = {j: i for i, j in enumerate(m.actuated)}
    Jx_rows, Jg_rows, Jq_rows, cons_rows, wrenches, kinds = [], [], [], [], [], []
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
        # split active from constraint wrenches: constraint ones are reciprocal to Q too
        rq = 0
        if Q.shape[-1]:
            Uq, sq, _ = np.linalg.svd(ZwT @ Q, full_matrices=True)
            rq = int(np.median(np.sum(sq > tol * np.maximum(sq[..., :1], 1e-300), axis=-1)))
            ZwT = np.swapaxes(Zw @ Uq, -1, -2)
        kinds.append(["active"] * rq + ["constraint"] * (r - rq))
        jx = ZwT @ A
        jg = np.zeros((N, r, n))
        jg[..., errs] = -(ZwT @ E)
        jq = np.zeros((N, r, m.n_actuators))
        if active:
            jq[..., [act_pos[j] for j in active]] = -(ZwT @ Q)
        Jx_rows.append(jx), Jg_rows.append(jg), Jq_rows.append(jq)
        wrenches.append(np.swapaxes(jx, -1, -2))          # W = (f, m) at O'
        if Zc.shape[-1]:
            c = np.zeros((N, Zc.shape[-1], n))
            c[..., errs] = np.swapaxes(Zc, -1, -2) @ E
            cons_rows.append(c)
    Jx, Jg, Jq = (np.concatenate(rows, axis=1) for rows in (Jx_rows, Jg_rows, Jq_rows))
    if Jx.shape[1] < 6:
        raise SingularPoseError(f"{m.name}: only {Jx.shape[1]} wrenches act on the EE; the EE "
                                f"is not fully determined by the locked actuators")
    cond = _cond(Jx, m.length_scale)
    sing = _check_singular(m, Xf, cond, on_singular)
    # least squares covers redundantly constrained machines (more than 6 wrench rows)
    pinv = np.linalg.pinv(Jx[~sing]) if Jx.shape[1] > 6 else np.linalg.inv(Jx[~sing])
    J, Amap = np.full((N, 6, n), np.nan), np.full((N, 6, m.n_actuators), np.nan)
    J[~sing] = pinv @ Jg[~sing]
    Amap[~sing] = pinv @ Jq[~sing]
    cons = np.concatenate(cons_rows, axis=1) if cons_rows else np.zeros((N, 0, n))
    return EMJMResult(J, Jx, Jg, Jq, Amap, cond, sing, wrenches, kinds, cons, ik)


def emjm(m: Model, X, route: str = "projector", ik=None, chunk: int = 65536,
         on_singular: str = "raise", return_cond: bool = False, *, workers: int | None = None,
         out: np.ndarray | None = None, client=None, limits: str = "raise"):
    """The EMJM J (..., 6, n) at task poses X (..., n_task): dX = J dg with locked actuators.

    ``X`` may be a :class:`~pkmerror.core.kinematics.Configuration` (``pkmerror.solve`` or
    ``Configuration.from_joints``; J is then (N, 6, n)); task poses are validated here
    once and their IK solved once: fused into the kernel per pose (projector route), or
    by ``kinematics.solve`` (the other routes), unless ``ik`` (their Configuration) is
    given. ``route``: "projector" (the kernels), "screw" (:func:`emjm_full`) or
    "implicit": all agree to rounding. Singular poses raise :class:`SingularPoseError`
    (``on_singular="raise"``) or come out NaN ("flag"; ``return_cond=True`` also returns
    the condition numbers of the dimensionless J_x, rotation columns scaled by
    ``m.length_scale``: unit-wrench rows on the screw route, an orthonormal basis of each
    limb's weighted null space on the others, a few percent apart). ``chunk``: poses a
    block; ``workers``: kernel threads (None: all cores); ``out``: a C-contiguous (..., 6,
    n) array to write J into (float32, a memory map), returned; ``client``: a Dask client
    to compute the blocks on (``pkmerror.core.execution``).
    ``limits``: a pose whose joints leave their ``[limits]`` ranges raises
    :class:`UnreachablePoseError` naming the joint ("raise"), gets a NaN J ("nan") or is
    not checked ("ignore": the fused IK's speed on a model with limits, whose joint values
    are otherwise solved first; :func:`pkmerror.core.limits.for_emjm`).
    """
    if client is not None:
        if isinstance(X, kin.Configuration):        # the chunks carry (X, ik) pairs
            if X.X is None:
                raise InputError("client=: a Configuration from joints has no task "
                                 "coordinates to send; compute it without a client")
            X, ik = X.X, kin.configuration(m, X, ik)
        return execution.pose_on_client(emjm, m, X, client=client, item_shape=(6, m.n_errors),
                                        route=route, ik=ik, chunk=chunk, out=out,
                                        on_singular=on_singular, return_cond=return_cond,
                                        workers=workers, limits=limits)
    if route not in ("projector", "screw", "implicit"):
        raise InputError(f"unknown EMJM route {route!r} (projector, screw, implicit)")
    Xf, shape, cfg = _boundary(m, X, ik, route)
    N, n = _size(shape), m.n_errors
    # the strokes are checked on the joint values: the configuration's, or the fused IK's
    q = np.empty((N, m.n_joints)) if cfg is None and strokes.needs_joints(m, limits) else None
    J, cond, step = _output(out, N, n), np.empty(N), max(1, int(chunk))
    for s0 in range(0, N, step):
        sl = slice(s0, min(N, s0 + step))
        cond[sl] = _block(m, route, Xf, cfg, sl, J, return_cond, workers,
                          None if q is None else q[sl])
    unreached = strokes.for_emjm(m, Xf if cfg is None else cfg.X, q if cfg is None else
                                 cfg.q, limits)
    if N and not cond.max() <= SINGULAR_COND:       # any singular (or NaN) pose at all?
        sing = _check_singular(m, Xf, cond, on_singular)
        if route != "projector" and sing.any():
            J[sing] = np.nan
    if unreached is not None:                # limits="nan": outside a stroke
        J[unreached] = np.nan
    J = out if out is not None else J.reshape(shape + (6, n))
    return (J, cond.reshape(shape)) if return_cond else J


def _size(shape: tuple) -> int:
    """The number of poses of a leading shape."""
    N = 1
    for k in shape:
        N *= k
    return N


def _boundary(m: Model, X, ik, route: str):
    """(flat task poses or None, leading shape, Configuration or None) of emjm's X, each
    validated once: a Configuration as it is; task poses with their ``ik``, else checked
    against W for the kernel's fused IK (projector) or solved once (other routes)."""
    if isinstance(X, kin.Configuration) or ik is not None:
        cfg = kin.configuration(m, X, ik)
        shape = (cfg.n,) if isinstance(X, kin.Configuration) else kin.as_batch(
            X, len(m.task_names), "X")[1]
        return cfg.X, shape, cfg
    Xf, shape = kin.as_batch(X, len(m.task_names), "X")
    if route == "projector":
        kin.check_workspace(m, Xf)
        return Xf, shape, None
    return Xf, shape, kin.solve(m, Xf)


def _output(out, N: int, n: int) -> np.ndarray:
    """J's (N, 6, n) array: a view of ``out`` (checked), else a fresh one whose pages are
    faulted in here (the kernels' threads do that slower)."""
    if out is None:
        J = np.empty((N, 6, n))
        if J.size > 512:        # (one page and less: nothing to gain)
            J.reshape(-1)[::512] = 0.0
        return J
    if out.size != N * 6 * n or not out.flags.c_contiguous:
        raise InputError(f"out must have shape (..., 6, {n}) with the poses of X ({N}), "
                         f"contiguous; got {out.shape}")
    return out.reshape(N, 6, n)


def _block(m: Model, route: str, Xf, cfg, sl: slice, J, exact: bool, workers, q_out=None):
    """The EMJM of poses ``sl`` into J[sl] on ``route``; their condition numbers. ``q_out``
    (projector route, fused IK): their joint values written there."""
    cfgc = None if cfg is None else cfg.take(sl)
    if route == "screw":
        res = emjm_full(m, cfgc, on_singular="flag")
        J[sl] = res.J
        return res.cond
    if route == "implicit":
        # singularity is judged on J_x, as on the other routes (the implicit system's
        # own conditioning includes the passive joints and is not comparable)
        J[sl] = emjm_implicit(m, cfgc)
        return kernels.emjm(m, np.empty(J[sl].shape), T_ee=cfgc.T_ee, q=cfgc.q)[0]
    # a generated kernel writes float32 itself (computing in float64)
    direct = J.dtype == np.float64 or (J.dtype == np.float32 and
                                       kernels.generated(m) is not None)
    Jc = J[sl] if direct else np.empty((sl.stop - sl.start, 6, J.shape[2]))
    try:
        with _threads(workers, sl.stop - sl.start):
            cond = _projector(m, None if cfgc is not None else Xf[sl], cfgc, Jc, exact,
                              q_out)
    except UnreachablePoseError as exc:
        raise _renumber(exc, np.arange(sl.start, sl.stop), Xf) from None
    if not direct:              # a float64 temporary (float32 out), not a view of J
        J[sl] = Jc
    return cond


def emjm_chunks(m: Model, X, *, chunk: int, client=None, workers: int = 1, ik=None,
                dtype=None, **kw):
    """Yield ``(start, J, cond)`` over the chunks of a flat pose batch X (N, n_task), in
    order: ``emjm(m, X[start:start+chunk], ik=<those poses>, return_cond=True, **kw)``, J
    cast to ``dtype``; on the workers of ``client`` if given (``execution.pose_chunks``)."""
    return execution.pose_chunks(emjm, m, X, chunk=chunk, client=client, workers=workers,
                                 ik=ik, dtype=dtype, **kw)


def _threads(workers, N: int):
    """``kernels.threads(workers)`` for N poses, or no context where it would change
    nothing: one pose runs on one thread whatever the count; None with all of numba's
    threads already set."""
    if N == 1 or (workers is None and
                  numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS):
        return contextlib.nullcontext()
    return kernels.threads(workers)


def _projector(m: Model, Xc, ikc, Jc, exact: bool, q_out=None):
    """The kernels' projector route on one chunk into Jc, the IK fused in without ``ikc``
    (poses the warm start misses: ``kinematics.solve`` by continuation from home, which
    raises for unreachable ones), its joint values into ``q_out`` if given. Returns the
    condition numbers (not ``exact``: upper bounds wherever those clear SINGULAR_COND,
    enough for the singularity test)."""
    if ikc is not None:
        return kernels.emjm(m, Jc, T_ee=ikc.T_ee, q=ikc.q, sing=SINGULAR_COND, exact=exact)[0]
    closed = kernels.generated(m) is not None
    if closed and q_out is not None and not kernels.stroke_joints_in_kernel(m):
        q_out[:] = kin.solve(m, Xc, check=False).q      # limits on joints it has no value of
        q_out = None
    # a generated kernel needs no IK, hence no warm-start grid
    grid = None if closed else kin.warm_start(m)
    cond, _, fail = kernels.emjm(m, Jc, Xc, grid, sing=SINGULAR_COND, exact=exact,
                                 q_out=q_out)
    if (fail != -1).any():
        bad = np.flatnonzero(fail != -1)
        try:
            c = kin.solve(m, Xc[bad], check=False, warm=False)     # the grid missed them
        except UnreachablePoseError as exc:     # its indices count the missed poses only
            raise _renumber(exc, bad, Xc) from None
        Jb = np.empty((bad.size,) + Jc.shape[1:])
        cond[bad] = kernels.emjm(m, Jb, T_ee=c.T_ee, q=c.q, sing=SINGULAR_COND, exact=exact)[0]
        Jc[bad] = Jb
        if q_out is not None:
            q_out[bad] = c.q
    return cond


def _renumber(exc, where, Xf):
    """The unreachable-pose error of a sub-batch, its indices mapped through ``where``."""
    i = where[np.asarray(exc.indices, dtype=int)]
    return UnreachablePoseError(re.sub(r"^pose \d+ X = \[[^\]]*\]", f"pose {i[0]} X = "
                                       f"{np.array2string(Xf[i[0]], precision=4)}", str(exc)),
                                limb=exc.limb, indices=i)


def emjm_implicit(m: Model, X, ik=None, return_cond: bool = False):
    """EMJM by the implicit function theorem on the exact-FK closure residuals: all
    closures at once, unknowns (dX, every passive joint error), the Jacobians of exact FK;
    least squares over redundant rows (exact for assemblable errors)."""
    Xf, shape, ik, frames, pre, ref = _nominal(m, X, ik)
    N, n = ik.n, m.n_errors
    passive = [j for j in range(m.n_joints) if j not in m.actuated]
    pcol = {j: i for i, j in enumerate(passive)}
    closures = kin.closure_list(m)
    rows = 6 * len(closures)
    Ju, Jg = np.zeros((N, rows, 6 + len(passive))), np.zeros((N, rows, n))
    for c, (_, a, b, ee, joints, slots) in enumerate(closures):
        sl = slice(6 * c, 6 * c + 6)
        if ee:
            Ju[:, sl, :6] += ee * np.eye(6)
        for e, s in [(e, s) for e, s in joints if m.elements[e].joint in pcol]:
            el = m.elements[e]
            Ju[:, sl, 6 + pcol[el.joint]] += s * kin.joint_twist(el.kind, frames[e], el.axis, ref)
        for e, k, s in slots:
            slot = m.elements[e].slots[k]
            Jg[:, sl, slot.error] += kin.error_twist(slot.motion, pre[e][k], s * slot.sign, ref)
    w = _weights(m, rows)[:, None]
    Ju, Jg = Ju * w, Jg * w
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
