"""Kinematics of a :class:`~pkmerror.model.Model`: frames, loop closures, IK, exact FK.

Every function is batched over leading pose axes and loops only over the model's elements.

- ``task_pose``: task coordinates X -> EE pose (hook, or free coordinates solved numerically).
- ``solve_ik``: all joint values (active and passive) that close every limb on an EE pose.
- ``inverse_kinematics``: the actuator values (closed-form hook or numerical, same numbers).
- ``solve_fk`` / ``forward_kinematics``: exact FK of the machine with any geometric errors,
  by Levenberg-Marquardt on the loop-closure residuals.
- ``pose_error``: the exact (dp, dtheta) of docs/pkmt5.md's convention.
- Big batches (``_FAST_MIN`` poses and more) take the fast paths at the end of the module:
  struct-of-arrays kernels, warm starts from a per-model grid of continuation solutions.

Units: mm, rad. Twists are (v, w) at a reference point, in base axes.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import screw
from .errors import ConvergenceError, InputError, UnreachablePoseError
from .model import BASE, EE, Model

__all__ = ["task_pose", "solve_ik", "inverse_kinematics", "solve_fk", "forward_kinematics",
           "pose_error", "element_frames", "IKSolution", "FKSolution", "check_workspace",
           "solve_ik_with_errors",
           "condition_number", "closure_residuals"]

_UNIT = np.eye(6)


# --------------------------------------------------------------------------- helpers
def _motion(mi: int, value: np.ndarray) -> np.ndarray:
    """Elementary motion exp(value * e_mi) (..., 4, 4) for motion index 0..5 (tx..rz)."""
    value = np.asarray(value, dtype=float)
    T = np.zeros(value.shape + (4, 4))
    if mi < 3:
        T[..., 0, 0] = T[..., 1, 1] = T[..., 2, 2] = 1.0
        T[..., mi, 3] = value
    else:
        T[..., :3, :3] = screw._elementary(mi - 3, value)
    T[..., 3, 3] = 1.0
    return T


def _joint_motion(kind: str, axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    T = np.zeros(q.shape + (4, 4))
    if kind == "P":
        T[..., 0, 0] = T[..., 1, 1] = T[..., 2, 2] = 1.0
        T[..., :3, 3] = q[..., None] * axis
    else:
        T[..., :3, :3] = screw.rot_axis(axis, q)
    T[..., 3, 3] = 1.0
    return T


@lru_cache(maxsize=64)
def _structure(m: Model):
    """Ancestor sets and roots of every element (cached per model)."""
    anc, root = [], []
    for i, el in enumerate(m.elements):
        a = [i] + (anc[el.parent] if el.parent >= 0 else [])
        anc.append(a)
        root.append(el.parent if el.parent < 0 else root[el.parent])
    return tuple(tuple(a) for a in anc), tuple(root)


def closure_terms(m: Model, a: int, b: int):
    """Signed terms of the linearized closure twist(a) - twist(b) = 0.

    Returns (ee_sign, [(element, sign)] for joint elements, [(element, slot, sign)] for
    error slots): the elements on exactly one of the two paths from their roots.
    """
    anc, root = _structure(m)
    pa, pb = set(anc[a]), set(anc[b])
    ee = (1 if root[a] == EE else 0) - (1 if root[b] == EE else 0)
    joints, slots = [], []
    for path, other, s in ((anc[a], pb, 1.0), (anc[b], pa, -1.0)):
        for i in path:
            if i in other:
                continue
            el = m.elements[i]
            if el.kind != "fixed":
                joints.append((i, s))
            for k in range(len(el.slots)):
                slots.append((i, k, s))
    return ee, joints, slots


def element_frames(m: Model, T_ee: np.ndarray, q: np.ndarray, g=None, pre: bool = False):
    """Frames of every element, a list of (N, 4, 4) arrays (base axes).

    ``T_ee`` (N, 4, 4), ``q`` (N, n_joints), ``g`` None, (n_errors,) or (N, n_errors).
    With ``pre`` also returns, per element, the frames before each error motion (the frames
    in which each error slot acts), as lists.
    """
    N = q.shape[0]
    frames: list[np.ndarray] = []
    pre_frames: list[list[np.ndarray]] = []
    base = np.broadcast_to(np.eye(4), (N, 4, 4))
    if g is not None:
        g = np.asarray(g, dtype=float)
    for el in m.elements:
        parent = base if el.parent == BASE else T_ee if el.parent == EE else frames[el.parent]
        T = parent @ el.placement
        slot_frames = []
        if el.slots and (g is not None or pre):
            for s in el.slots:
                slot_frames.append(T)
                if g is not None:
                    val = s.sign * g[..., s.error]
                    if np.any(val != 0):
                        T = T @ _motion(s.motion, np.broadcast_to(val, (N,)))
        if el.kind != "fixed":
            T = T @ _joint_motion(el.kind, el.axis, q[:, el.joint])
        frames.append(T)
        pre_frames.append(slot_frames)
    return (frames, pre_frames) if pre else frames


def _twist(kind: str, T: np.ndarray, axis_local: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Unit twist (N, 6) at ``ref`` (N, 3) of a joint whose frame (after motion) is T."""
    a = T[:, :3, :3] @ axis_local
    if kind == "P":
        return np.concatenate([a, np.zeros_like(a)], axis=-1)
    return np.concatenate([np.cross(a, ref - T[:, :3, 3]), a], axis=-1)


def _slot_twist(motion: int, F: np.ndarray, sign: float, ref: np.ndarray) -> np.ndarray:
    """Unit error twist (N, 6) at ``ref`` of error motion ``motion`` acting in frame F."""
    a = F[:, :3, motion % 3]
    if motion < 3:
        t = np.concatenate([a, np.zeros_like(a)], axis=-1)
    else:
        t = np.concatenate([np.cross(a, ref - F[:, :3, 3]), a], axis=-1)
    return sign * t


def _spatial_log(Ta: np.ndarray, Tb: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Twist xi (N, 6) at ``ref`` with Ta = exp(xi) Tb (xi in base axes)."""
    xi = screw.log_se3(Ta @ screw.inv_transform(Tb))
    return screw.move_twist(xi, np.zeros(3), ref)


def _pose_from_coords(m: Model, X: np.ndarray, F: np.ndarray, with_twists: bool = False):
    """EE pose from task coordinates X (N, n_task) and free coordinates F (N, n_free)."""
    N = X.shape[0]
    T = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    twists = []
    for mi, arg in m.pose_spec:
        if isinstance(arg, str):
            if arg in m.task_names:
                val = X[:, m.task_names.index(arg)]
            else:
                val = F[:, m.free_names.index(arg)]
        else:
            val = np.full(N, arg)
        if with_twists and isinstance(arg, str) and arg in m.free_names:
            twists.append((m.free_names.index(arg), T.copy(), mi))
        T = T @ _motion(mi, val)
    return (T, twists) if with_twists else T


def _as_batch(X: np.ndarray, width: int, what: str):
    X = np.asarray(X, dtype=float)
    if X.ndim == 0 or X.shape[-1] != width:
        raise InputError(f"{what} must have shape (..., {width}), got {X.shape}")
    return X.reshape(-1, width), X.shape[:-1]


def check_workspace(m: Model, X: np.ndarray, tol: float = 1e-9) -> None:
    """Raise :class:`UnreachablePoseError` naming the first pose and coordinate outside W."""
    Xf, _ = _as_batch(X, len(m.task_names), "X")
    lo = m.workspace_lower - tol * (1 + np.abs(m.workspace_lower))
    hi = m.workspace_upper + tol * (1 + np.abs(m.workspace_upper))
    bad = (Xf < lo) | (Xf > hi) | ~np.isfinite(Xf)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        unit = "deg" if m.task_kinds[j] == "angle" else "mm"
        f = np.degrees if unit == "deg" else (lambda v: v)
        raise UnreachablePoseError(
            f"pose {i} is outside the workspace of {m.name!r}: {m.task_names[j]} = "
            f"{f(Xf[i, j]):.6g} {unit}, allowed [{f(m.workspace_lower[j]):.6g}, "
            f"{f(m.workspace_upper[j]):.6g}] {unit} ({int(bad.any(1).sum())} pose(s) outside)",
            indices=np.flatnonzero(bad.any(1)))


# --------------------------------------------------------------------------- the solver
@dataclass
class _System:
    closures: list            # [(a, b, ee_sign, joints, slots)]
    unknown_joints: np.ndarray


def _closure_list(m: Model, limbs=None):
    out = []
    for li, limb in enumerate(m.limbs):
        if limbs is not None and li not in limbs:
            continue
        for a, b in limb.closures:
            ee, joints, slots = closure_terms(m, a, b)
            out.append((li, a, b, ee, joints, slots))
    return out


def closure_residuals(m: Model, T_ee, q, g=None):
    """Closure residual twists (N, n_closures, 6) at the EE origin: zero when assembled."""
    frames = element_frames(m, T_ee, q, g)
    ref = T_ee[:, :3, 3]
    return np.stack([_spatial_log(frames[a], frames[b], ref)
                     for _, a, b, *_ in _closure_list(m)], axis=1)


def _lm(m: Model, T_ee, q, g, closures, unknown_joints, ee_mode, X=None, F=None,
        max_iter=60, tol=1e-10):
    """Levenberg-Marquardt on the closures. ``ee_mode``: 'fixed', 'twist' or 'free'.

    Rotation rows are weighted by the model's length scale so that mm and rad balance.
    Returns (T_ee, q, F, residual (N,), converged (N,)).
    """
    N = q.shape[0]
    L = m.length_scale
    nj = len(unknown_joints)
    col_of = {j: c for c, j in enumerate(unknown_joints)}
    n_ee = 6 if ee_mode == "twist" else (len(m.free_names) if ee_mode == "free" else 0)
    nu = nj + n_ee
    w = np.array([1, 1, 1, L, L, L], dtype=float)
    lam = np.full(N, 1e-6)
    q = q.copy()
    if F is not None:
        F = F.copy()
    best_cost = np.full(N, np.inf)
    state = (T_ee.copy(), q.copy(), None if F is None else F.copy())
    active = np.ones(N, bool)
    res_norm = np.full(N, np.inf)
    for it in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ti = T_ee[idx]
        Fi = None if F is None else F[idx]
        if ee_mode == "free":
            Ti, ftw = _pose_from_coords(m, X[idx], Fi, with_twists=True)
        qi = q[idx]
        gi = None if g is None else (g if np.ndim(g) == 1 else g[idx])
        frames = element_frames(m, Ti, qi, gi)
        ref = Ti[:, :3, 3]
        n = idx.size
        rows = 6 * len(closures)
        J = np.zeros((n, rows, nu))
        r = np.zeros((n, rows))
        for c, (_, a, b, ee, joints, _) in enumerate(closures):
            sl = slice(6 * c, 6 * c + 6)
            r[:, sl] = _spatial_log(frames[a], frames[b], ref)
            for e, s in joints:
                j = m.elements[e].joint
                if j in col_of:
                    J[:, sl, col_of[j]] += s * _twist(m.elements[e].kind, frames[e],
                                                      m.elements[e].axis, ref)
            if ee and ee_mode == "twist":
                J[:, sl, nj:] += ee * _UNIT
            elif ee and ee_mode == "free":
                for fi, Tpre, mi in ftw:
                    J[:, sl, nj + fi] += ee * _slot_twist(mi, Tpre, 1.0, ref)
        wr = np.tile(w, len(closures))
        r *= wr
        J *= wr[:, None]
        cost = np.einsum("ni,ni->n", r, r)
        rmax = np.max(np.abs(r), axis=1)
        # LM acceptance: a step that raised the cost is undone and damped harder
        worse = cost > best_cost[idx] * (1 + 1e-12) + 1e-300
        if np.any(worse):
            bad = idx[worse]
            T_ee[bad], q[bad] = state[0][bad], state[1][bad]
            if F is not None:
                F[bad] = state[2][bad]
            lam[bad] *= 10.0
        good = ~worse
        gidx = idx[good]
        best_cost[gidx] = cost[good]
        res_norm[gidx] = rmax[good]
        lam[gidx] = np.maximum(lam[gidx] * 0.3, 1e-12)
        state[0][gidx], state[1][gidx] = T_ee[gidx], q[gidx]
        if F is not None:
            state[2][gidx] = F[gidx]
        done = good & (rmax < tol)
        active[idx[done]] = False
        step_rows = good & ~done
        if not np.any(step_rows):
            # damped-out poses get another try from the restored state next iteration
            continue
        sidx = idx[step_rows]
        Js, rs = J[step_rows], r[step_rows]
        # column scaling keeps the normal equations well conditioned (mm vs rad columns)
        cn = np.sqrt(np.einsum("nij,nij->nj", Js, Js)) + 1e-12
        Jn = Js / cn[:, None, :]
        H = np.einsum("nij,nik->njk", Jn, Jn)
        H[:, np.arange(nu), np.arange(nu)] += lam[sidx, None]
        grad = np.einsum("nij,ni->nj", Jn, rs)
        dz = -np.linalg.solve(H, grad[..., None])[..., 0] / cn
        if nj:
            q[np.ix_(sidx, unknown_joints)] += dz[:, :nj]
        if ee_mode == "twist":
            d = dz[:, nj:]
            # d is a twist at the EE origin: turn it into a spatial twist at the base origin
            d_sp = screw.move_twist(d, T_ee[sidx, :3, 3], np.zeros(3))
            T_ee[sidx] = screw.exp_se3(d_sp) @ T_ee[sidx]
        elif ee_mode == "free":
            F[sidx] += dz[:, nj:]
            T_ee[sidx] = _pose_from_coords(m, X[sidx], F[sidx])
    # restore the best state for poses whose last step was not evaluated
    T_ee, q = state[0], state[1]
    if F is not None:
        F = state[2]
    if ee_mode == "free":
        T_ee = _pose_from_coords(m, X, F)
    return T_ee, q, F, res_norm, ~active


# --------------------------------------------------------------------------- task pose / IK
@dataclass
class IKSolution:
    """Nominal configurations at task poses (flat batch N)."""
    X: np.ndarray          # (N, n_task)
    T_ee: np.ndarray       # (N, 4, 4)
    q: np.ndarray          # (N, n_joints) all joints
    residual: np.ndarray   # (N,) max weighted closure residual (mm)
    actuated: tuple | None = None   # the model's actuator joint indices (Model.actuated)

    @property
    def actuators(self) -> np.ndarray:
        """Actuator values (N, n_act), mm for P and rad for R joints."""
        if self.actuated is None:
            raise InputError("this IKSolution was built without actuator indices; "
                             "use sol.q[:, list(m.actuated)]")
        return self.q[:, list(self.actuated)]


@lru_cache(maxsize=64)
def _home(m: Model):
    """Solve the home pose from the model's initial joint values (cached)."""
    X = m.home[None, :]
    q0 = np.zeros((1, m.n_joints))
    for el in m.elements:
        if el.kind != "fixed":
            q0[0, el.joint] = el.init
    F0 = np.array([m.free_init]) if m.free_names else np.zeros((1, 0))
    T, q, F, res, ok = _lm(m, _pose_from_coords(m, X, F0), q0, None, _closure_list(m),
                           np.arange(m.n_joints), "free", X=X, F=F0, max_iter=200)
    if not ok[0]:
        raise ConvergenceError(f"{m.name}: the home pose does not assemble from the model's "
                               f"initial joint values (residual {res[0]:.3g}); adjust 'init'",
                               residual=res)
    return T, q, F


def task_pose(m: Model, X, method: str = "auto") -> np.ndarray:
    """EE pose (..., 4, 4) of task coordinates X (..., n_task). Units mm, rad.

    ``method``: "hook" (the model's closed form), "numerical" (free coordinates solved so
    that every limb closes) or "auto" (hook if the model names one).
    """
    Xf, shape = _as_batch(X, len(m.task_names), "X")
    if method == "auto":
        method = "hook" if m.task_hook is not None else "numerical"
    if method == "hook":
        if m.task_hook is None:
            raise InputError(f"model {m.name!r} names no task hook")
        T = m.task_hook(m, Xf)
    elif method == "numerical":
        T = _solve_full(m, Xf).T_ee
    else:
        raise InputError(f"unknown task_pose method {method!r}")
    return T.reshape(shape + (4, 4))


def _solve_full(m: Model, Xf: np.ndarray, steps: int = 4) -> IKSolution:
    """Free task coordinates and all joints together, by continuation from home."""
    Th, qh, Fh = _home(m)
    N = Xf.shape[0]
    q = np.repeat(qh, N, 0)
    F = np.repeat(Fh, N, 0)
    res = np.zeros(N)
    for s in range(1, steps + 1):
        Xs = m.home + (Xf - m.home) * (s / steps)
        T, q, F, res, ok = _lm(m, _pose_from_coords(m, Xs, F), q, None, _closure_list(m),
                               np.arange(m.n_joints), "free", X=Xs, F=F)
    _raise_unconverged(m, Xf, ok, res, None)
    return IKSolution(Xf, T, q, res, m.actuated)


def _raise_unconverged(m, Xf, ok, res, limb):
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        where = f"limb {limb!r}" if limb else "the machine"
        raise UnreachablePoseError(
            f"pose {i} X = {np.array2string(Xf[i], precision=4)} is not reachable by {where} "
            f"of {m.name!r}: closure residual {res[i]:.3g} mm after the solve "
            f"({int((~ok).sum())} pose(s) fail)", limb=limb, indices=np.flatnonzero(~ok))


def solve_ik(m: Model, X, check: bool = True, steps: int = 3, task: str = "auto",
             chunk: int = 20000) -> IKSolution:
    """All joint values at task poses X (..., n_task), batched, flat result (N,).

    Each limb is solved on its own (Levenberg-Marquardt on its closures), by continuation
    from the home configuration in ``steps`` straight steps, so that every pose stays on the
    assembly branch of home. ``check`` refuses poses outside the workspace box.

    Batches of ``_FAST_MIN`` poses or more (``task="auto"``) start instead from a grid of
    such continuation solutions over the task box (built once per model) and converge by
    Newton to the same solutions; poses that do not converge that way get the continuation.
    The angles of a spherical joint (three R) are then its Davenport angles on the grid's
    branch, which may differ from the continuation's by whole turns (same frames).
    """
    Xf, _ = _as_batch(X, len(m.task_names), "X")
    if check:
        check_workspace(m, Xf)
    if task == "auto" and Xf.shape[0] >= _FAST_MIN:
        # big batches: warm starts from a grid of continuation solutions, then Newton
        return _solve_ik_fast(m, Xf, chunk)
    if task == "numerical" or (task == "auto" and m.task_hook is None):
        return _solve_full(m, Xf)
    out_T, out_q, out_r = [], [], []
    for s0 in range(0, Xf.shape[0], chunk):
        Xc = Xf[s0:s0 + chunk]
        T, q, r = _solve_limbs(m, Xc, steps)
        out_T.append(T)
        out_q.append(q)
        out_r.append(r)
    return IKSolution(Xf, np.concatenate(out_T), np.concatenate(out_q), np.concatenate(out_r),
                      m.actuated)


def _solve_limbs(m: Model, Xc: np.ndarray, steps: int):
    Th, qh, Fh = _home(m)
    n = Xc.shape[0]
    q = np.repeat(qh, n, 0)
    res = np.zeros(n)
    for s in range(1, steps + 1):
        Xs = m.home + (Xc - m.home) * (s / steps)
        T = m.task_hook(m, Xs)
        for li, limb in enumerate(m.limbs):
            T, q, _, r, ok = _lm(m, T, q, None, _closure_list(m, {li}),
                                 np.array(limb.joints), "fixed")
            if s == steps:
                _raise_unconverged(m, Xc, ok, r, limb.name)
                res = np.maximum(res, r)
    return T, q, res


def _fit_free(m: Model, Xf: np.ndarray, T: np.ndarray, iters: int = 20) -> np.ndarray:
    """Free task coordinates F (N, n_free) whose pose T(X, F) matches T (N, 4, 4), by
    Gauss-Newton on the spatial twist between them (the hook gives T, not F)."""
    N = Xf.shape[0]
    F = np.tile(np.asarray(m.free_init, dtype=float), (N, 1))
    if not m.free_names:
        return F
    w = np.array([1, 1, 1, m.length_scale, m.length_scale, m.length_scale])
    for _ in range(iters):
        Tf, tw = _pose_from_coords(m, Xf, F, with_twists=True)
        ref = T[:, :3, 3]
        r = _spatial_log(Tf, T, ref) * w
        J = np.zeros((N, 6, len(m.free_names)))
        for fi, Tpre, mi in tw:
            J[:, :, fi] += _slot_twist(mi, Tpre, 1.0, ref) * w
        H = np.swapaxes(J, -1, -2) @ J
        dF = -np.linalg.solve(H, (np.swapaxes(J, -1, -2) @ r[..., None]))[..., 0]
        F += dF
        if np.max(np.abs(dF), initial=0.0) < 1e-13:
            break
    return F


def solve_ik_with_errors(m: Model, X, errors, nominal: IKSolution | None = None,
                         check: bool = True, max_iter: int = 100,
                         tol: float = 1e-10) -> IKSolution:
    """All joint values with which the machine *with* geometric ``errors`` reaches task
    poses X exactly (compensation): every closure of the erroneous machine holds with the
    EE at T(X, F), the free task coordinates F (if any) solved too.

    ``errors``: dict, (n,) or (N, n), model units. Solved by Levenberg-Marquardt from the
    nominal configuration ``nominal`` (default: ``solve_ik(m, X)``). Raises
    :class:`UnreachablePoseError` naming the first pose that does not close.
    """
    Xf, _ = _as_batch(X, len(m.task_names), "X")
    if check:
        check_workspace(m, Xf)
    g = m.error_vector(errors)
    if nominal is None:
        nominal = solve_ik(m, Xf, check=False)
    F0 = _fit_free(m, Xf, nominal.T_ee)
    T, q, F, res, ok = _lm(m, _pose_from_coords(m, Xf, F0), nominal.q, g, _closure_list(m),
                           np.arange(m.n_joints), "free", X=Xf, F=F0, max_iter=max_iter,
                           tol=tol)
    _raise_unconverged(m, Xf, ok, res, None)
    return IKSolution(Xf, T, q, res, m.actuated)


def inverse_kinematics(m: Model, X, method: str = "auto", check: bool = True,
                       errors=None) -> np.ndarray:
    """Actuator values (..., n_act) at task poses X (..., n_task): mm for P, rad for R.

    ``method``: "closed-form" (the model's IK hook), "numerical" (every limb solved by
    Levenberg-Marquardt) or "auto" (the hook if the model names one).

    ``errors`` (dict, (n,) or (N, n), mm / rad): the commands with which the machine with
    those geometric errors reaches X exactly (compensation, e.g. with the errors a
    calibration identified); see :func:`solve_ik_with_errors`.
    """
    Xf, shape = _as_batch(X, len(m.task_names), "X")
    if check:
        check_workspace(m, Xf)
    if errors is not None:
        g = m.error_vector(errors)
        if np.any(g != 0):
            sol = solve_ik_with_errors(m, Xf, g, check=False)
            return sol.q[:, list(m.actuated)].reshape(shape + (m.n_actuators,))
    if method == "auto":
        method = "closed-form" if m.ik_hook is not None else "numerical"
    if method == "closed-form":
        if m.ik_hook is None:
            raise InputError(f"model {m.name!r} names no closed-form IK hook")
        qa = m.ik_hook(m, task_pose(m, Xf))
    elif method == "numerical":
        qa = solve_ik(m, Xf, check=False).q[:, list(m.actuated)]
    else:
        raise InputError(f"unknown IK method {method!r}")
    return qa.reshape(shape + (m.n_actuators,))


# --------------------------------------------------------------------------- exact FK
@dataclass
class FKSolution:
    T_ee: np.ndarray       # (N, 4, 4)
    q: np.ndarray          # (N, n_joints)
    residual: np.ndarray   # (N,) mm
    converged: np.ndarray  # (N,) bool


def solve_fk(m: Model, qa, errors=None, start: IKSolution | None = None, steps: int = 4,
             max_iter: int = 60, tol: float = 1e-10, raise_on_fail: bool = True) -> FKSolution:
    """Exact forward kinematics with geometric errors: EE pose and passive joints.

    ``qa`` (N, n_act) actuator values; ``errors`` None, dict, (n,) or (N, n). The solve
    starts from ``start`` (a nominal configuration near the answer, e.g. the IK of the
    nominal pose) or else from home by continuation in actuator space.
    """
    qa = np.atleast_2d(np.asarray(qa, dtype=float))
    if qa.shape[-1] != m.n_actuators:
        raise InputError(f"actuator values must have shape (..., {m.n_actuators}), got {qa.shape}")
    g = m.error_vector(errors)
    passive = np.array([j for j in range(m.n_joints) if j not in m.actuated], dtype=int)
    act = list(m.actuated)
    N = qa.shape[0]
    if start is not None:
        T, q = start.T_ee.copy(), start.q.copy()
        q[:, act] = qa
        T, q, _, res, ok = _lm(m, T, q, g, _closure_list(m), passive, "twist",
                               max_iter=max_iter, tol=tol)
    else:
        Th, qh, _ = _home(m)
        T = np.repeat(Th, N, 0)
        q = np.repeat(qh, N, 0)
        q0 = qh[0, act]
        for s in range(1, steps + 1):
            q[:, act] = q0 + (qa - q0) * (s / steps)
            gs = g * (s / steps)
            T, q, _, res, ok = _lm(m, T, q, gs, _closure_list(m), passive, "twist",
                                   max_iter=max_iter, tol=tol)
    if raise_on_fail and not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise ConvergenceError(
            f"forward kinematics of {m.name!r} did not converge at {int((~ok).sum())} of {N} "
            f"configuration(s); first: index {i}, closure residual {res[i]:.3g} mm "
            f"(inconsistent errors or a singular configuration)", residual=res,
            indices=np.flatnonzero(~ok))
    return FKSolution(T, q, res, ok)


def forward_kinematics(m: Model, q, errors=None) -> np.ndarray:
    """EE pose (..., 4, 4) from actuator values q (..., n_act), with optional errors."""
    qa = np.asarray(q, dtype=float)
    qf, shape = _as_batch(qa, m.n_actuators, "q")
    return solve_fk(m, qf, errors).T_ee.reshape(shape + (4, 4))


def pose_error(m: Model, X, errors, ik: IKSolution | None = None) -> np.ndarray:
    """Exact pose error (..., 6) = (dp, dtheta) at task poses X for geometric ``errors``.

    The machine with errors is driven by the nominal actuator values IK(X); dp = O'_actual -
    O'_nominal (mm, base axes), dtheta = log(R_actual R_nominal^T) (rad, base axes).
    """
    Xf, shape = _as_batch(X, len(m.task_names), "X")
    if ik is None:
        ik = solve_ik(m, Xf)
    g = m.error_vector(errors)
    fk = solve_fk(m, ik.q[:, list(m.actuated)], g, start=ik)
    Tn, Ta = ik.T_ee, fk.T_ee
    dp = Ta[:, :3, 3] - Tn[:, :3, 3]
    dth = screw.log_so3(Ta[:, :3, :3] @ np.swapaxes(Tn[:, :3, :3], -1, -2))
    return np.concatenate([dp, dth], axis=-1).reshape(shape + (6,))


def condition_number(m: Model, X) -> np.ndarray:
    """Condition number of the (dimensionless) kinematic Jacobian J_x at task poses X."""
    from .errormodel import emjm_full
    return emjm_full(m, X).cond


# =========================================================================== fast paths
# Struct-of-arrays kernels for big batches (``_FAST_MIN`` poses and more). Same equations as
# above, cheaper arithmetic:
#
# - the pose axis is LAST and contiguous: a rotation is (3, 3, n), a point (3, n); a frame
#   that does not depend on the pose is (3, 3, 1) / (3, 1) and broadcasts. Constant
#   placements multiply by BLAS (3 x 3 by 3 x n), joint rotations about a frame axis touch
#   two columns only, small SPD systems are factored by hand over the pose axis (numpy's
#   batched LAPACK spends microseconds a matrix);
# - a spherical joint (three R elements with concurrent, consecutively orthogonal axes that
#   end on a closure frame and carry nothing else) reduces its closure to the position of its
#   centre: 3 equations and 3 unknowns fewer, no gimbal lock in the solve; its angles follow
#   in closed form (Davenport angles) afterwards;
# - IK starts from a warm-start grid over the task box (per model, cached): the nearest
#   node's configuration plus the first-order step D dX, then Gauss-Newton on each limb
#   (the factorization is reused once the quadratic phase is reached). Poses that do not
#   converge fall back to the continuation from home above, which also decides the branch:
#   the grid nodes come from it.
_FAST_MIN = 256          # batches from this size take the fast paths
_FAST_CHUNK = 8192       # poses a chunk (working set in cache)
_I31 = np.eye(3)[..., None]
_Z31 = np.zeros((3, 1))


class _El:
    """An element compiled for the SoA kernels."""
    __slots__ = ("index", "parent", "Rc", "tc", "kind", "k", "sgn", "axis", "joint",
                 "children")


class _Sph:
    """A spherical joint: elements e = (e1, e2, e3), closing on ``partner``."""
    __slots__ = ("e", "partner", "n", "C23", "phi", "n2xn3", "n2xn1")


class _Closure:
    """A closure in a group: ``kind`` "full" (6 rows (v, L w) at O') or "point" (3 rows: the
    centre of a spherical joint); ``pa``/``pb`` name the points of a point closure."""
    __slots__ = ("kind", "a", "b", "ee", "terms", "rows", "row0", "pa", "pb", "sph")


class _Group:
    """Closures solved together: one limb (EE pose given) or, without a task hook, every
    limb with the free task coordinates. Unknowns: ``joints`` (actuated last), then free."""
    __slots__ = ("limbs", "closures", "joints", "col", "scale", "elems", "ee_elems",
                 "rows", "nu", "free", "nf", "n_act", "sph", "pre")


class _Plan:
    __slots__ = ("els", "groups", "limb_groups", "free", "sph", "emjm")


def _axis_code(axis):
    nz = np.flatnonzero(axis != 0)
    if len(nz) == 1 and abs(axis[nz[0]]) == 1.0:
        return int(nz[0]), float(axis[nz[0]])
    return -1, 0.0


@lru_cache(maxsize=64)
def _plan(m: Model) -> _Plan:
    """The SoA plan of a model (cached): compiled elements, groups, spherical joints."""
    els = []
    for i, el in enumerate(m.elements):
        e = _El()
        e.index, e.parent, e.kind, e.joint = i, el.parent, el.kind, el.joint
        R, t = el.placement[:3, :3], el.placement[:3, 3]
        e.Rc = None if np.array_equal(R, np.eye(3)) else np.ascontiguousarray(R.T)
        e.tc = None if not np.any(t) else np.array(t, dtype=float)
        e.axis = np.asarray(el.axis, dtype=float)
        e.k, e.sgn = _axis_code(e.axis) if el.kind != "fixed" else (-1, 0.0)
        e.children = []
        els.append(e)
    for e in els:
        if e.parent >= 0:
            els[e.parent].children.append(e.index)
    anc, root = _structure(m)
    uses = {}
    for limb in m.limbs:
        for a, b in limb.closures:
            for i in set(anc[a]) ^ set(anc[b]):
                uses[i] = uses.get(i, 0) + 1
    joint_el = {el.joint: i for i, el in enumerate(m.elements) if el.kind != "fixed"}

    def spherical(a, b):
        e3 = els[a]
        if e3.kind != "R" or e3.parent < 0 or els[e3.parent].kind != "R":
            return None
        e2 = els[e3.parent]
        if e2.parent < 0 or els[e2.parent].kind != "R":
            return None
        e1 = els[e2.parent]
        if e2.tc is not None or e3.tc is not None:
            return None
        if e1.children != [e2.index] or e2.children != [e3.index] or e3.children:
            return None
        if any(uses.get(x.index, 0) != 1 for x in (e1, e2, e3)):
            return None
        C2 = np.eye(3) if e2.Rc is None else e2.Rc.T
        C3 = np.eye(3) if e3.Rc is None else e3.Rc.T
        n1, n2, n3 = e1.axis, C2 @ e2.axis, C2 @ C3 @ e3.axis
        if abs(n1 @ n2) > 1e-12 or abs(n2 @ n3) > 1e-12:
            return None
        s = _Sph()
        s.e, s.partner, s.n, s.C23 = (e1.index, e2.index, e3.index), b, (n1, n2, n3), C2 @ C3
        s.phi = float(np.arctan2(n1 @ np.cross(n2, n3), n1 @ n3))
        s.n2xn3, s.n2xn1 = np.cross(n2, n3), np.cross(n2, n1)
        return s

    def group(limbs, free):
        g = _Group()
        g.limbs, g.free, g.closures, g.sph = tuple(limbs), free, [], []
        joints, elems, ee_elems, g.pre = set(), set(), set(), set()
        row = 0
        for li in limbs:
            for a, b in m.limbs[li].closures:
                ee, jt, _ = closure_terms(m, a, b)
                c = _Closure()
                c.a, c.b, c.ee = a, b, ee
                sph, side = spherical(a, b), "a"
                if sph is None:
                    sph, side = spherical(b, a), "b"
                c.sph = sph
                used = set(anc[a]) | set(anc[b])
                if sph is not None:
                    drop = set(sph.e)
                    jt = [(e, s) for e, s in jt if e not in drop]
                    c.kind, c.rows = "point", 3
                    e1 = sph.e[0]
                    c.pa = ("pre", e1) if side == "a" else ("frame", a)
                    c.pb = ("pre", e1) if side == "b" else ("frame", b)
                    g.pre.add(e1)
                    g.sph.append(sph)
                    used = (used - drop) | {e1}     # e1: its frame before the motion only
                else:
                    c.kind, c.rows = "full", 6
                c.row0, c.terms = row, jt
                row += c.rows
                joints.update(m.elements[e].joint for e, _ in jt)
                for i in used:
                    (ee_elems if root[i] == EE else elems).add(i)
                g.closures.append(c)
        act = [j for j in sorted(joints) if j in m.actuated]
        g.joints = np.array([j for j in sorted(joints) if j not in m.actuated] + act, dtype=int)
        g.n_act = len(act)
        g.col = {int(j): c for c, j in enumerate(g.joints)}
        g.nf = len(m.free_names) if free else 0
        g.nu = len(g.joints) + g.nf
        rot = [m.elements[joint_el[j]].kind == "R" for j in g.joints]
        if free:
            rot += [mi >= 3 for mi, arg in m.pose_spec if arg in m.free_names]
        # rotation unknowns are solved as L * angle: columns of like size
        g.scale = np.where(rot, 1.0 / m.length_scale, 1.0)[:, None]
        g.elems, g.ee_elems, g.rows = sorted(elems), sorted(ee_elems), row
        return g

    p = _Plan()
    p.els, p.free = els, m.task_hook is None
    p.groups = ([group(range(len(m.limbs)), True)] if p.free
                else [group([li], False) for li in range(len(m.limbs))])
    p.limb_groups = [group([li], False) for li in range(len(m.limbs))]
    p.sph = [s for g in p.groups for s in g.sph]
    p.emjm = None
    return p


def _rot_k(R, k, c, s):
    """R @ Rot(e_k, angle) from c = cos, s = sin (n,); R (3, 3, n) or (3, 3, 1)."""
    i, j = (k + 1) % 3, (k + 2) % 3
    out = np.empty((3, 3, c.shape[-1]))
    Ri, Rj = R[:, i], R[:, j]
    np.multiply(Ri, c, out=out[:, i])
    out[:, i] += Rj * s
    np.multiply(Rj, c, out=out[:, j])
    out[:, j] -= Ri * s
    out[:, k] = R[:, k]
    return out


def _cos_sin(q):
    """cos q, sin q from one tangent of the half angle: numpy's float64 tan is vectorized,
    its sin and cos are not (4x slower here); accurate to 2.2e-16 absolute."""
    t = np.tan(0.5 * q)
    t2 = t * t
    d = 1.0 / (1.0 + t2)
    t *= 2.0 * d
    np.subtract(1.0, t2, out=t2)
    t2 *= d
    return t2, t


def _rotate(R, e, q):
    """R after the motion q (n,) of R-joint element e."""
    c, s = _cos_sin(q)
    if e.k >= 0:
        return _rot_k(R, e.k, c, s if e.sgn > 0 else -s)
    K = screw.hat(e.axis)
    return R + s * np.matmul(K.T, R) + (1.0 - c) * np.matmul((K @ K).T, R)


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _frames_soa(els, elems, Ree, pee, Q, stop=(), keep_pre=(), out=None):
    """Frames (R, p) after motion of ``elems`` (ascending indices). Elements in ``stop`` get
    only their frame before the joint motion; that frame of elements in ``stop`` or
    ``keep_pre`` is in the second dict. ``Q[j]`` is joint j's values (n,)."""
    out = {} if out is None else out
    pout = {}
    for i in elems:
        e = els[i]
        if e.parent == BASE:
            R, p = _I31, _Z31
        elif e.parent == EE:
            R, p = Ree, pee
        else:
            R, p = out[e.parent]
        if e.tc is not None:
            p = p + np.matmul(e.tc, R)
        if e.Rc is not None:
            R = np.matmul(e.Rc, R)
        if i in stop:
            pout[i] = (R, p)
            continue
        if i in keep_pre:
            pout[i] = (R, p)
        if e.kind == "R":
            R = _rotate(R, e, Q[e.joint])
        elif e.kind == "P":
            a = R[:, e.k] * e.sgn if e.k >= 0 else np.matmul(e.axis, R)
            p = p + a * Q[e.joint]
        out[i] = (R, p)
    return out, pout


def _take(x, idx):
    """Poses ``idx`` of an SoA array (constant ones broadcast and stay)."""
    return x[..., idx] if x.shape[-1] > 1 else x


def _take_frames(fr, idx):
    return {i: (_take(R, idx), _take(p, idx)) for i, (R, p) in fr.items()}


def _point(spec, fr, pf):
    kind, i = spec
    return (pf if kind == "pre" else fr)[i][1]


def _residual_soa(m, g, fr, pf, pee, out):
    """Weighted closure residuals of group g into ``out`` (rows, n): (v, L w) at O' with
    Ta = exp(xi) Tb (w to first order: 1/2 sum_j Rb_j x Ra_j) for full closures, the centre
    gap for point closures."""
    L = m.length_scale
    for c in g.closures:
        r = out[c.row0:c.row0 + c.rows]
        if c.kind == "point":
            np.subtract(_point(c.pa, fr, pf), _point(c.pb, fr, pf), out=r)
            continue
        Ra, pa = fr[c.a]
        Rb, pb = fr[c.b]
        w = 0.5 * np.stack([(Rb[1] * Ra[2] - Rb[2] * Ra[1]).sum(0),
                            (Rb[2] * Ra[0] - Rb[0] * Ra[2]).sum(0),
                            (Rb[0] * Ra[1] - Rb[1] * Ra[0]).sum(0)])
        r[:3] = pa - pb
        r[:3] += _cross(w, pee - pb)
        np.multiply(w, L, out=r[3:])
    return out


def _jacobian_soa(m, g, els, fr, pf, pee, ftw, J):
    """Jacobian of group g's residuals into J (rows, nu, n) (zeroed): the signed unit
    twists at O' ((v / L, w) for R joints: the unknown is L q) or, for point closures, the
    velocity of the closure point."""
    iL = 1.0 / m.length_scale
    nj = len(g.joints)
    for c in g.closures:
        r0 = c.row0
        if c.kind == "point":
            xa, xb = _point(c.pa, fr, pf), _point(c.pb, fr, pf)
        for e, s in c.terms:
            el = els[e]
            col = g.col[el.joint]
            R, p = fr[e]
            a = R[:, el.k] if el.k >= 0 else np.matmul(el.axis, R)
            sa = s * (el.sgn if el.k >= 0 else 1.0)
            if el.kind == "P":
                np.multiply(a, sa, out=J[r0:r0 + 3, col])
                continue
            x = pee if c.kind == "full" else (xa if s > 0 else xb)
            np.multiply(_cross(a, x - p), sa * iL, out=J[r0:r0 + 3, col])
            if c.kind == "full":
                np.multiply(a, sa, out=J[r0 + 3:r0 + 6, col])
        if g.free and c.ee:
            x = pee if c.kind == "full" else (xa if c.ee > 0 else xb)
            for fi, Rs, ps, mi in ftw:
                a = Rs[:, mi % 3]
                if mi < 3:
                    np.multiply(a, c.ee, out=J[r0:r0 + 3, nj + fi])
                else:
                    np.multiply(_cross(a, x - ps), c.ee * iL, out=J[r0:r0 + 3, nj + fi])
                    if c.kind == "full":
                        np.multiply(a, c.ee, out=J[r0 + 3:r0 + 6, nj + fi])
    return J


def _gram_chol(J):
    """Cholesky factors of J^T J for J (rows, k, n), column by column without forming J^T J
    (its lower triangle is built as needed): (L, 1 / diag(L), ok (n,)). Only the lower
    triangle of L is set."""
    k, n = J.shape[1], J.shape[2]
    Lm = np.empty((k, k, n))
    dinv = np.empty((k, n))
    ok = np.ones(n, bool)
    for j in range(k):
        h = np.einsum("rkn,rn->kn", J[:, j:], J[:, j])             # (J^T J)[j:, j]
        if j:
            h -= np.einsum("ikn,kn->in", Lm[j:, :j], Lm[j, :j])
        ok &= h[0] > 0
        np.sqrt(np.where(h[0] > 0, h[0], 1.0), out=Lm[j, j])
        np.divide(1.0, Lm[j, j], out=dinv[j])
        if j + 1 < k:
            np.multiply(h[1:], dinv[j], out=Lm[j + 1:, j])
    return Lm, dinv, ok


def _fwd_soa(Lm, dinv, b):
    """L^-1 b for b (k, n) or (k, c, n)."""
    k = Lm.shape[0]
    sub = "kn,kn->n" if b.ndim == 2 else "kn,kcn->cn"
    y = np.empty_like(b)
    y[0] = b[0] * dinv[0]
    for j in range(1, k):
        y[j] = (b[j] - np.einsum(sub, Lm[j, :j], y[:j])) * dinv[j]
    return y


def _bwd_soa(Lm, dinv, y):
    """L^-T y for y (k, n) or (k, c, n)."""
    k = Lm.shape[0]
    sub = "kn,kn->n" if y.ndim == 2 else "kn,kcn->cn"
    x = np.empty_like(y)
    x[k - 1] = y[k - 1] * dinv[k - 1]
    for j in range(k - 2, -1, -1):
        x[j] = (y[j] - np.einsum(sub, Lm[j + 1:, j], x[j + 1:])) * dinv[j]
    return x


def _pose_soa(m, X, F, twists=False):
    """EE pose (R, p) from task X (d, n) and free coordinates F (nf, n) by the pose spec;
    with ``twists`` also [(free index, R, p before its motion, motion index)]."""
    R, p = _I31, _Z31
    tw = []
    n = X.shape[1]
    for mi, arg in m.pose_spec:
        if isinstance(arg, str):
            if arg in m.task_names:
                val = X[m.task_names.index(arg)]
            else:
                val = F[m.free_names.index(arg)]
                if twists:
                    tw.append((m.free_names.index(arg), R, p, mi))
        else:
            val = np.full(n, arg)
        if mi < 3:
            p = p + R[:, mi] * val
        else:
            R = _rot_k(R, mi - 3, *_cos_sin(val))
    return np.broadcast_to(R, (3, 3, n)), np.broadcast_to(p, (3, n)), tw


def _to_soa(T):
    """(R (3, 3, n), p (3, n)) of transforms T (n, 4, 4)."""
    return (np.ascontiguousarray(T[:, :3, :3].transpose(1, 2, 0)),
            np.ascontiguousarray(T[:, :3, 3].T))


def _to_aos(R, p):
    T = np.zeros((R.shape[-1], 4, 4))
    T[:, :3, :3] = R.transpose(2, 0, 1)
    T[:, :3, 3] = p.T
    T[:, 3, 3] = 1.0
    return T


def _newton(m, g, U, Ree=None, pee=None, X=None, tol=1e-10, max_iter=12, n_full=2,
            chord=0.1):
    """Gauss-Newton on group g's closures from U (nu, n): the values of g.joints, then the
    free coordinates (free groups, with X (d, n); else the EE pose Ree, pee). The first
    ``n_full`` steps refactor the normal equations; later ones reuse the factorization while
    the residual falls by ``chord`` a step. Returns (U, residual (n,), converged (n,))."""
    els = _plan(m).els
    n = U.shape[1]
    nj = len(g.joints)
    act = np.arange(n)            # poses iterated; converged ones ride along until most are
    res = np.full(n, np.inf)
    ok = np.zeros(n, bool)
    Uout = np.empty_like(U)
    U = U.copy()
    fee = fac = rprev = None
    for it in range(max_iter):
        ftw = ()
        if g.free:
            Ree, pee, ftw = _pose_soa(m, X[:, act], U[nj:], twists=True)
            fee = None
        if fee is None:
            fee, _ = _frames_soa(els, g.ee_elems, Ree, pee, None)
        Q = {int(j): U[c] for c, j in enumerate(g.joints)}
        fr, pf = _frames_soa(els, g.elems, Ree, pee, Q, stop=g.pre, out=dict(fee))
        sel = None
        r = _residual_soa(m, g, fr, pf, pee, np.empty((g.rows, act.size)))
        rmax = np.abs(r).max(0)
        done = rmax < tol
        live = ~done & np.isfinite(rmax)
        if it == max_iter - 1 or not live.any():
            break
        if 2 * live.sum() < act.size:
            fin = ~live
            Uout[:, act[fin]] = U[:, fin]
            res[act[fin]] = rmax[fin]
            ok[act[fin]] = done[fin]
            act = act[live]
            U, r, rmax = U[:, live], r[:, live], rmax[live]
            pee = pee[..., live]
            if g.free:
                ftw = [(fi, _take(Rs, live), _take(ps, live), mi) for fi, Rs, ps, mi in ftw]
            else:
                Ree = Ree[..., live]
                fee = _take_frames(fee, live)
            sel = np.flatnonzero(live)       # fr, pf are sliced only if refactoring
            if fac is not None:
                fac = tuple(x[..., live] for x in fac)
            rprev = None if rprev is None else rprev[live]
        if fac is None or it < n_full:
            need = None
        else:
            need = rmax > chord * rprev
            need = False if not need.any() else (None if 3 * need.sum() > need.size
                                                 else np.flatnonzero(need))
        if need is not False:
            idx = need if sel is None else (sel if need is None else sel[need])
            if idx is None:
                frs, pfs, ps_, ftws = fr, pf, pee, ftw
            else:
                frs, pfs = _take_frames(fr, idx), _take_frames(pf, idx)
                sub = slice(None) if need is None else need
                ps_ = pee[:, sub]
                ftws = [(fi, _take(Rs, sub), _take(ps, sub), mi) for fi, Rs, ps, mi in ftw]
            J = _jacobian_soa(m, g, els, frs, pfs, ps_, ftws,
                              np.zeros((g.rows, g.nu, ps_.shape[1])))
            Lm, dinv, _ = _gram_chol(J)
            if need is None:
                fac = (Lm, dinv, J)
            else:
                fac[0][..., need], fac[1][..., need], fac[2][..., need] = Lm, dinv, J
        Lm, dinv, J = fac
        dz = _bwd_soa(Lm, dinv, _fwd_soa(Lm, dinv, np.einsum("rin,rn->in", J, r)))
        dz *= g.scale
        U -= dz
        rprev = rmax
    Uout[:, act] = U
    res[act] = rmax
    ok[act] = rmax < tol
    return Uout, res, ok


def _wrap_near(x, ref):
    """x shifted by whole turns to within pi of ref."""
    return x - 2 * np.pi * np.round((x - ref) / (2 * np.pi))


def _sph_angles(s, Rpre1, Rb, pred):
    """Angles (3, n) of spherical joint s that turn the frame Rpre1 (before its first
    motion) into its closure frame Rb: Davenport angles about concurrent axes n1, n2, n3
    (n1 _|_ n2 _|_ n3). Of the two branches of the middle angle, and of the whole turns of
    all three, those nearest ``pred`` (3, n)."""
    n1, n2, n3 = s.n
    Rp = np.einsum("jin,jkn,lk->iln", Rpre1, Rb, s.C23)     # Rot(n1) Rot(n2) Rot(n3)
    w = np.einsum("ijn,j->in", Rp, n3)                      # R' n3
    t = np.einsum("jin,j->in", Rp, n1)                      # R'^T n1
    ac = np.arccos(np.clip(n1 @ w, -1.0, 1.0))
    c1 = _wrap_near(s.phi + ac, pred[1])
    c2 = _wrap_near(s.phi - ac, pred[1])
    q2 = np.where(np.abs(c1 - pred[1]) <= np.abs(c2 - pred[1]), c1, c2)
    cq, sq = _cos_sin(q2)
    v = n3[:, None] * cq + s.n2xn3[:, None] * sq             # Rot(n2, q2) n3
    u = n1[:, None] * cq - s.n2xn1[:, None] * sq             # Rot(n2, -q2) n1
    q1 = np.arctan2(n1 @ _cross(v, w), (v * w).sum(0) - (n1 @ v) * (n1 @ w))
    q3 = -np.arctan2(n3 @ _cross(u, t), (u * t).sum(0) - (n3 @ u) * (n3 @ t))
    return np.stack([_wrap_near(q1, pred[0]), q2, _wrap_near(q3, pred[2])])


def _solve_soa(m, X, U0, tol=1e-10, max_iter=12, angles=True):
    """Fast IK of poses X (d, n) from starts U0 (n_joints + n_free, n). Returns (q (nj, n),
    F (nf, n), Ree, pee, residual (n,), converged (n,), limb index of the first failure or
    -1 (n,)). Without ``angles`` the spherical joints' angles are left at their starts (the
    fast EMJM does not read them; see _sph_fill)."""
    p = _plan(m)
    nj = m.n_joints
    n = X.shape[1]
    q = U0[:nj].copy()
    F = U0[nj:].copy()
    res = np.zeros(n)
    ok = np.ones(n, bool)
    fail = np.full(n, -1)
    if p.free:
        g = p.groups[0]
        U, res, ok = _newton(m, g, np.vstack([q[g.joints], F]), X=X, tol=tol,
                             max_iter=max_iter)
        q[g.joints], F = U[:len(g.joints)], U[len(g.joints):]
        Ree, pee, _ = _pose_soa(m, X, F)
    else:
        Ree, pee = _to_soa(m.task_hook(m, np.ascontiguousarray(X.T)))
        for g in p.groups:
            U, r, o = _newton(m, g, q[g.joints], Ree, pee, tol=tol, max_iter=max_iter)
            q[g.joints] = U
            np.maximum(res, r, out=res)
            fail[~o & ok] = g.limbs[0]
            ok &= o
    if angles:
        _sph_fill(m, q, Ree, pee, U0)
    return q, F, Ree, pee, res, ok, fail


def _sph_fill(m, q, Ree, pee, pred, idx=None):
    """Set the spherical joints' angles in q (nj, n) (poses ``idx``, default all) from the
    closure frames, branch and turns nearest ``pred`` (nU, n)."""
    p = _plan(m)
    if not p.sph:
        return
    if idx is not None:
        sub = q[:, idx]
        _sph_fill(m, sub, _take(Ree, idx), _take(pee, idx), pred[:, idx])
        q[:, idx] = sub
        return
    skip = {e for s in p.sph for e in s.e[1:]}
    elems = [i for i in range(len(p.els)) if i not in skip]
    fr, pf = _frames_soa(p.els, elems, Ree, pee, q, stop={s.e[0] for s in p.sph})
    for s in p.sph:
        js = [m.elements[e].joint for e in s.e]
        q[js] = _sph_angles(s, pf[s.e[0]][0], fr[s.partner][0], pred[js])


def _continuation(m, Xf):
    """The continuation solves from home without raising: (q (N, nj), F (N, nf), residual,
    converged, limb index of the first failing limb or -1)."""
    N = Xf.shape[0]
    Th, qh, Fh = _home(m)
    q = np.repeat(qh, N, 0)
    if m.task_hook is None:
        F = np.repeat(Fh, N, 0)
        for s in range(1, 5):
            Xs = m.home + (Xf - m.home) * (s / 4)
            T, q, F, res, ok = _lm(m, _pose_from_coords(m, Xs, F), q, None, _closure_list(m),
                                   np.arange(m.n_joints), "free", X=Xs, F=F)
        return q, F, res, ok, np.where(ok, -1, 0)
    res = np.zeros(N)
    okall = np.ones(N, bool)
    fail = np.full(N, -1)
    for s in range(1, 4):
        Xs = m.home + (Xf - m.home) * (s / 3)
        T = m.task_hook(m, Xs)
        for li, limb in enumerate(m.limbs):
            T, q, _, r, ok = _lm(m, T, q, None, _closure_list(m, {li}),
                                 np.array(limb.joints), "fixed")
            if s == 3:
                res = np.maximum(res, r)
                fail[~ok & okall] = li
                okall &= ok
    return q, np.zeros((N, 0)), res, okall, fail


class _Grid:
    """Warm-start grid: nodes over the task box with their joint values and free
    coordinates U (nodes, nU) and derivatives D = dU/dX (nodes, nU, d)."""
    __slots__ = ("lo", "G", "step", "nodes", "U", "D", "ok")


def _grid(m, G):
    W = _Grid()
    lo, hi = m.workspace_lower, m.workspace_upper
    W.lo = lo
    W.G = np.where(hi > lo, G, 1)
    W.step = np.where(hi > lo, (hi - lo) / np.maximum(W.G - 1, 1), 1.0)
    W.nodes = np.array(list(itertools.product(
        *[np.linspace(lo[i], hi[i], W.G[i]) for i in range(lo.size)])))
    return W


def _grid_derivatives(m, W):
    """dU/dX at the nodes by central differences of the fast solve (from the node)."""
    d = W.nodes.shape[1]
    W.D = np.zeros((len(W.nodes), W.U.shape[1], d))
    h = 1e-4 * np.maximum(m.workspace_upper - m.workspace_lower, 1e-3)
    for j in range(d):
        if W.G[j] == 1:
            continue
        out = []
        for sg in (1.0, -1.0):
            Xp = W.nodes.copy()
            Xp[:, j] += sg * h[j]
            q, F, _, _, _, ok, _ = _solve_soa(m, np.ascontiguousarray(Xp.T),
                                              np.ascontiguousarray(W.U.T), tol=1e-12,
                                              max_iter=8)
            out.append(np.vstack([q, F]).T)
            W.ok &= ok
        W.D[:, :, j] = (out[0] - out[1]) / (2 * h[j])


def _predict(W, X):
    """Start values (nU, n) for poses X (n, d): nearest node plus D dX; and whether the
    node is usable."""
    idx = np.rint((X - W.lo) / W.step).astype(np.intp)
    np.clip(idx, 0, W.G - 1, out=idx)
    flat = np.ravel_multi_index(tuple(idx.T), tuple(W.G))
    U0 = W.U[flat] + np.einsum("nud,nd->nu", W.D[flat], X - W.nodes[flat])
    return np.ascontiguousarray(U0.T), W.ok[flat]


@lru_cache(maxsize=16)
def _warm_grid(m: Model) -> _Grid:
    """The warm-start grid of a model (cached like ``_home``): a 3-node grid solved by
    continuation from home, then a finer one (5 nodes a coordinate for 5 task coordinates)
    solved by Newton from it, both with their derivatives."""
    d = len(m.task_names)
    fine = {1: 33, 2: 17, 3: 9, 4: 6, 5: 5}.get(d, 3)
    W = _grid(m, 3)
    q, F, _, W.ok, _ = _continuation(m, W.nodes)
    W.U = np.hstack([q, F])
    _grid_derivatives(m, W)
    if fine > 3:
        Wf = _grid(m, fine)
        U0, usable = _predict(W, Wf.nodes)
        q, F, _, _, _, ok, _ = _solve_soa(m, np.ascontiguousarray(Wf.nodes.T), U0)
        Wf.U = np.vstack([q, F]).T
        Wf.ok = ok & usable
        bad = np.flatnonzero(~Wf.ok)
        if bad.size:
            qb, Fb, _, okb, _ = _continuation(m, Wf.nodes[bad])
            Wf.U[bad] = np.hstack([qb, Fb])
            Wf.ok[bad] = okb
        _grid_derivatives(m, Wf)
        W = Wf
    return W


class _FastIK:
    """A chunk solved by the fast path, SoA: q (nj, n), F (nf, n), Ree, pee, residual; the
    start values U0 (spherical joints' angles are filled only if ``angles``)."""
    __slots__ = ("X", "q", "F", "Ree", "pee", "res", "ok", "fail", "U0", "angles")

    def fill_angles(self, m, idx=None):
        if not self.angles:
            _sph_fill(m, self.q, self.Ree, self.pee, self.U0, idx)
            self.angles = idx is None

    def solution(self, m):
        self.fill_angles(m)
        return IKSolution(self.X, _to_aos(self.Ree, self.pee), np.ascontiguousarray(self.q.T),
                          self.res, m.actuated)


def _fast_ik(m, Xc, angles=True) -> _FastIK:
    """IK of a chunk Xc (n, d) by the fast path; poses it does not converge at (or whose
    nearest node is unusable) are solved by continuation from home. ``ok`` is False where
    that fails too (``fail``: the first limb that does not close, -1 for the machine).
    ``angles=False`` leaves the spherical joints' angles to ``fill_angles``."""
    W = _warm_grid(m)
    U0, usable = _predict(W, Xc)
    Xt = np.ascontiguousarray(Xc.T)
    s = _FastIK()
    s.X, s.U0, s.angles = Xc, U0, angles
    s.q, s.F, s.Ree, s.pee, s.res, s.ok, s.fail = _solve_soa(m, Xt, U0, angles=angles)
    bad = np.flatnonzero(~(s.ok & usable))
    if bad.size:
        q, F, res, ok, fail = _continuation(m, Xc[bad])
        s.q[:, bad], s.F[:, bad], s.res[bad], s.ok[bad], s.fail[bad] = q.T, F.T, res, ok, fail
        if m.task_hook is None:
            R, p = _to_soa(_pose_from_coords(m, Xc[bad], F))
        else:
            R, p = _to_soa(m.task_hook(m, Xc[bad]))
        s.Ree, s.pee = np.array(s.Ree), np.array(s.pee)
        s.Ree[..., bad], s.pee[..., bad] = R, p
    return s


def _raise_fast_failures(m, Xf, ok, res, fail):
    """The continuation's error for poses nothing converged at: the first limb (in order)
    that does not close, with every pose it fails at (the machine, without a task hook)."""
    if ok.all():
        return
    if m.task_hook is None:
        _raise_unconverged(m, Xf, ok, res, None)
    first = int(fail[~ok].min())
    _raise_unconverged(m, Xf, fail != first, res, m.limbs[first].name)


def _solve_ik_fast(m, Xf, chunk):
    """solve_ik's fast path: chunks of the fast IK, the same failures as the continuation."""
    N = Xf.shape[0]
    T = np.empty((N, 4, 4))
    q = np.empty((N, m.n_joints))
    res = np.empty(N)
    ok = np.ones(N, bool)
    fail = np.full(N, -1)
    step = max(1, min(chunk, _FAST_CHUNK))
    for s0 in range(0, N, step):
        s = _fast_ik(m, Xf[s0:s0 + step])
        sl = slice(s0, s0 + s.X.shape[0])
        T[sl] = _to_aos(s.Ree, s.pee)
        q[sl] = s.q.T
        res[sl], ok[sl], fail[sl] = s.res, s.ok, s.fail
    _raise_fast_failures(m, Xf, ok, res, fail)
    return IKSolution(Xf, T, q, res, m.actuated)
