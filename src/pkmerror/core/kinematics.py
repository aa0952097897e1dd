"""Kinematics of a :class:`~pkmerror.core.model.Model`: frames, loop closures, IK, exact FK.

- ``solve``: the nominal :class:`Configuration` at task poses (the model's *data*, as in
  Pinocchio: every joint value once, element frames on demand); the error model reads it.
- ``task_pose``, ``solve_ik`` / ``inverse_kinematics`` (all joints / the actuators),
  ``solve_fk`` / ``forward_kinematics`` (exact FK with any geometric errors), ``pose_error``.

IK and FK run in the compiled kernels (``route="kernel"``, :mod:`pkmerror.core.kernels`: warm
starts from a per-model grid of continuation solutions, then Levenberg-Marquardt per pose)
or in the readable numpy reference (``route="reference"``: continuation from home, batched
Levenberg-Marquardt on the loop-closure residuals), which tests compare against.

Units: mm, rad. Twists are (v, w) at a reference point, in base axes.
"""
from __future__ import annotations

import functools
import hashlib
import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from pkmerror.core import kernels, limits, screw
from pkmerror.errors import ConvergenceError, InputError, UnreachablePoseError
from pkmerror.core.kernels import closure_terms
from pkmerror.core.model import BASE, EE, Model
from pkmerror.core.numeric import as_batch, check_actuators, real_array

__all__ = ["task_pose", "solve", "solve_ik", "inverse_kinematics", "solve_fk",
           "forward_kinematics", "pose_error", "element_frames", "Configuration", "IKSolution",
           "configuration", "configuration_error",
           "FKSolution", "check_workspace", "solve_ik_with_errors", "closure_residuals",
           "closure_terms", "closure_list", "joint_twist", "error_twist", "as_batch",
           "warm_start", "home_configuration", "ModelCache", "layout_key"]


# --------------------------------------------------------------------------- helpers
def _joint_motion(kind: str, axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Motion (..., 4, 4) of an R (about) or P (along) joint of unit axis, value q."""
    if kind == "P":
        return screw.make_transform(np.eye(3), q[..., None] * axis)
    return screw.make_transform(screw.rot_axis(axis, q), np.zeros(q.shape + (3,)))


def _motion(mi: int, value: np.ndarray) -> np.ndarray:
    """Elementary motion exp(value * e_mi) (..., 4, 4), motion index 0..5 = tx..rz."""
    return _joint_motion("P" if mi < 3 else "R", np.eye(3)[mi % 3], np.asarray(value, float))


def element_frames(m: Model, T_ee: np.ndarray, q: np.ndarray, g=None, pre: bool = False):
    """Frames of every element, a list of (N, 4, 4) arrays (base axes), at ``T_ee`` (N, 4,
    4), ``q`` (N, n_joints), errors ``g`` None, (n,) or (N, n). With ``pre`` also, per
    element, the list of frames before each error motion (where each error slot acts)."""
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


def joint_twist(kind: str, T: np.ndarray, axis_local: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Unit twist (N, 6) at ``ref`` (N, 3) of a joint whose frame (after motion) is T."""
    a = T[:, :3, :3] @ axis_local
    if kind == "P":
        return np.concatenate([a, np.zeros_like(a)], axis=-1)
    return np.concatenate([np.cross(a, ref - T[:, :3, 3]), a], axis=-1)


def error_twist(motion: int, F: np.ndarray, sign: float, ref: np.ndarray) -> np.ndarray:
    """Unit error twist (N, 6) at ``ref`` of error motion ``motion`` acting in frame F."""
    return sign * joint_twist("P" if motion < 3 else "R", F, np.eye(3)[motion % 3], ref)


def _spatial_log(Ta: np.ndarray, Tb: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Twist xi (N, 6) at ``ref`` with Ta = exp(xi) Tb (xi in base axes)."""
    return screw.move_twist(screw.log_se3(Ta @ screw.inv_transform(Tb)), np.zeros(3), ref)


def _pose_from_coords(m: Model, X: np.ndarray, F: np.ndarray, with_twists: bool = False):
    """EE pose from task coordinates X (N, n_task) and free coordinates F (N, n_free)."""
    T = np.broadcast_to(np.eye(4), (X.shape[0], 4, 4)).copy()
    twists = []
    for mi, arg in m.pose_spec:
        val = X[:, m.task_names.index(arg)] if arg in m.task_names else (
            F[:, m.free_names.index(arg)] if isinstance(arg, str) else np.full(len(X), arg))
        if with_twists and arg in m.free_names:
            twists.append((m.free_names.index(arg), T.copy(), mi))
        T = T @ _motion(mi, val)
    return (T, twists) if with_twists else T


def _poses(m: Model, X, check: bool):
    """(flat task poses (N, n_task), leading shape), refused outside W if ``check``."""
    Xf, shape = as_batch(X, len(m.task_names), "X")
    if check:
        check_workspace(m, Xf)
    return Xf, shape


def check_workspace(m: Model, X: np.ndarray, tol: float = 1e-9) -> None:
    """Raise :class:`UnreachablePoseError` naming the first pose and coordinate outside W."""
    d = len(m.task_names)
    flat = isinstance(X, np.ndarray) and X.dtype == np.float64 and X.ndim == 2 and \
        X.shape[1] == d and X.size        # a batch the boundary has already converted
    Xf = X if flat else as_batch(X, d, "X")[0]
    lo, hi = _box(m) if tol == 1e-9 else _widened(m, tol)
    if len(Xf) == 1:        # one pose: Python floats cost less than four array operations
        ok = all(a <= v <= b for a, v, b in zip(lo.tolist(), Xf[0].tolist(), hi.tolist()))
    else:
        ok = bool(((Xf >= lo) & (Xf <= hi)).all())    # NaN is outside
    if not ok:
        bad = ~((Xf >= lo) & (Xf <= hi))
        i, j = np.argwhere(bad)[0]
        unit = "deg" if m.task_kinds[j] == "angle" else "mm"
        f = np.degrees if unit == "deg" else (lambda v: v)
        raise UnreachablePoseError(
            f"pose {i} is outside the workspace of {m.name!r}: {m.task_names[j]} = "
            f"{f(Xf[i, j]):.6g} {unit}, allowed [{f(m.workspace_lower[j]):.6g}, "
            f"{f(m.workspace_upper[j]):.6g}] {unit} ({int(bad.any(1).sum())} pose(s) outside)",
            indices=np.flatnonzero(bad.any(1)))
    if m.workspace_shape != "box":
        limits.check_shape(m, Xf)              # a cylinder or sphere inscribed in the box


def _widened(m: Model, tol: float):
    """W's box widened by ``tol`` relative (rounding at the bounds is inside)."""
    return (m.workspace_lower - tol * (1 + np.abs(m.workspace_lower)),
            m.workspace_upper + tol * (1 + np.abs(m.workspace_upper)))


def _box_key(m: Model) -> tuple:
    return (np.asarray(m.workspace_lower, float).tobytes(),
            np.asarray(m.workspace_upper, float).tobytes())


# --------------------------------------------------------------------------- the solver
def closure_list(m: Model, limbs=None):
    """[(limb, a, b, ee_sign, joint terms, slot terms)] of every closure (of ``limbs``)."""
    return [(li, a, b, *closure_terms(m, a, b)) for li, limb in enumerate(m.limbs)
            if limbs is None or li in limbs for a, b in limb.closures]


def closure_residuals(m: Model, T_ee, q, g=None):
    """Closure residual twists (N, n_closures, 6) at the EE origin: zero when assembled."""
    frames = element_frames(m, T_ee, q, g)
    ref = T_ee[:, :3, 3]
    return np.stack([_spatial_log(frames[a], frames[b], ref)
                     for _, a, b, *_ in closure_list(m)], axis=1)


def _closure_rows(m: Model, Ti, qi, gi, closures, col_of, sizes, ee_mode, ftw):
    """Closure residuals r (n, 6 c) (spatial log at the EE origin, mm and rad) and their
    Jacobian J (n, 6 c, nu) in the unknowns: the joints of ``col_of``, then the EE twist
    (``ee_mode`` 'twist') or the free coordinates ('free', their twists ``ftw``)."""
    nj, nu = sizes
    frames = element_frames(m, Ti, qi, gi)
    ref = Ti[:, :3, 3]
    J = np.zeros((len(Ti), 6 * len(closures), nu))
    r = np.zeros((len(Ti), 6 * len(closures)))
    for c, (_, a, b, ee, joints, _) in enumerate(closures):
        sl = slice(6 * c, 6 * c + 6)
        r[:, sl] = _spatial_log(frames[a], frames[b], ref)
        for e, s in joints:
            j = m.elements[e].joint
            if j in col_of:
                J[:, sl, col_of[j]] += s * joint_twist(m.elements[e].kind, frames[e],
                                                  m.elements[e].axis, ref)
        if ee and ee_mode == "twist":
            J[:, sl, nj:] += ee * np.eye(6)
        elif ee and ee_mode == "free":
            for fi, Tpre, mi in ftw:
                J[:, sl, nj + fi] += ee * error_twist(mi, Tpre, 1.0, ref)
    return r, J


def _lm(m: Model, T_ee, q, g, closures, unknown_joints, ee_mode, X=None, F=None,
        max_iter=60, tol=1e-10):
    """Levenberg-Marquardt on the closures, ``ee_mode`` 'fixed', 'twist' or 'free'; rotation
    rows weighted by the length scale (mm and rad balance). Returns (T_ee, q, F, residual
    (N,), converged (N,))."""
    N, L, nj = q.shape[0], m.length_scale, len(unknown_joints)
    col_of = {j: c for c, j in enumerate(unknown_joints)}
    nu = nj + (6 if ee_mode == "twist" else (len(m.free_names) if ee_mode == "free" else 0))
    w = np.array([1, 1, 1, L, L, L], dtype=float)
    lam, best_cost, res_norm = np.full(N, 1e-6), np.full(N, np.inf), np.full(N, np.inf)
    q, F = q.copy(), np.zeros((N, 0)) if F is None else F.copy()
    state = (T_ee.copy(), q.copy(), F.copy())
    active = np.ones(N, bool)
    for it in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ti, ftw = T_ee[idx], None
        if ee_mode == "free":
            Ti, ftw = _pose_from_coords(m, X[idx], F[idx], with_twists=True)
        gi = None if g is None else (g if np.ndim(g) == 1 else g[idx])
        r, J = _closure_rows(m, Ti, q[idx], gi, closures, col_of, (nj, nu), ee_mode, ftw)
        wr = np.tile(w, len(closures))
        r *= wr
        J *= wr[:, None]
        cost = np.einsum("ni,ni->n", r, r)
        rmax = np.max(np.abs(r), axis=1)
        # LM acceptance: a step that raised the cost is undone and damped harder
        worse = cost > best_cost[idx] * (1 + 1e-12) + 1e-300
        if np.any(worse):
            bad = idx[worse]
            T_ee[bad], q[bad], F[bad] = state[0][bad], state[1][bad], state[2][bad]
            lam[bad] *= 10.0
        good = ~worse
        gidx = idx[good]
        best_cost[gidx] = cost[good]
        res_norm[gidx] = rmax[good]
        lam[gidx] = np.maximum(lam[gidx] * 0.3, 1e-12)
        state[0][gidx], state[1][gidx], state[2][gidx] = T_ee[gidx], q[gidx], F[gidx]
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
    T_ee, q, F = state
    if ee_mode == "free":
        T_ee = _pose_from_coords(m, X, F)
    return T_ee, q, F, res_norm, ~active


# --------------------------------------------------------------------------- task pose / IK
@dataclass
class Configuration:
    """The data of a model at N poses (flat batch): every joint value, solved once; the
    element frames on demand (:meth:`frames`, kept). The engine's currency: ``emjm``,
    ``pose_error``, the verifications and calibration read it. It comes from
    :func:`solve` (task poses X) or :meth:`from_joints` (joints and EE poses, e.g. of an
    exact FK; then ``X`` is None). ``IKSolution`` is this class."""
    X: np.ndarray | None   # (N, n_task), None where built from joints
    T_ee: np.ndarray       # (N, 4, 4)
    q: np.ndarray          # (N, n_joints) all joints
    residual: np.ndarray   # (N,) max weighted closure residual (mm)
    actuated: tuple | None = None   # the model's actuator joint indices (Model.actuated)
    _frames: tuple | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_joints(cls, m: Model, q, T_ee, tol: float = 1e-6) -> "Configuration":
        """The configurations of joint values q (N, n_joints) (mm, rad) with EE poses T_ee
        (N, 4, 4), without task coordinates. Checked once: InputError naming the first
        configuration whose loops do not close to ``tol`` mm (rotations times
        ``m.length_scale``), since every result read from it would be wrong."""
        q = as_batch(q, m.n_joints, "q (every joint)", at_least_2d=True)[0]
        T = real_array(T_ee, "T_ee").reshape(-1, 4, 4) if np.size(T_ee) % 16 == 0 else None
        if T is None or len(T) != len(q):
            raise InputError(f"T_ee must hold one (4, 4) EE pose per configuration "
                             f"({len(q)}), got shape {np.shape(T_ee)}")
        r = np.abs(closure_residuals(m, T, q))
        r[..., 3:] *= m.length_scale
        res = r.max(axis=(1, 2), initial=0.0)
        bad = np.flatnonzero(~(res <= tol))
        if bad.size:
            raise InputError(f"configuration {bad[0]} of {m.name!r}: its loops do not close "
                             f"(residual {res[bad[0]]:.3g} mm > {tol:g} mm; "
                             f"{bad.size} configuration(s)); q and T_ee do not belong together")
        return cls(None, np.ascontiguousarray(T), np.ascontiguousarray(q), res, m.actuated)

    @property
    def n(self) -> int:
        """The number of configurations."""
        return self.q.shape[0]

    @property
    def actuators(self) -> np.ndarray:
        """Actuator values (N, n_act), mm for P and rad for R joints."""
        if self.actuated is None:
            raise InputError("this IKSolution was built without actuator indices; "
                             "use sol.q[:, list(m.actuated)]")
        return self.q[:, list(self.actuated)]

    def frames(self, m: Model):
        """(frames, pre) of every element, as ``element_frames(..., pre=True)``; kept."""
        if self._frames is None:
            self._frames = element_frames(m, self.T_ee, self.q, None, pre=True)
        return self._frames

    def take(self, sl) -> "Configuration":
        """The configurations ``sl`` (a slice or index array) of the batch (itself for the
        whole batch: its frames, if computed, are kept)."""
        if isinstance(sl, slice) and sl.indices(self.n) == (0, self.n, 1):
            return self
        return Configuration(None if self.X is None else self.X[sl], self.T_ee[sl],
                             self.q[sl], self.residual[sl], self.actuated)

    def repeat(self, k: int) -> "Configuration":
        """Each configuration ``k`` times in a row (a start for k exact FK solves a pose)."""
        rep = lambda a: None if a is None else np.repeat(a, k, axis=0)
        return Configuration(rep(self.X), rep(self.T_ee), rep(self.q), rep(self.residual),
                             self.actuated)


def configuration(m: Model, X, ik: Configuration | None = None, check: bool = True,
                  joint_limits: bool = False) -> Configuration:
    """The public boundary's poses as a :class:`Configuration`: ``X`` itself when it is one
    (then ``ik`` must be None), else ``ik`` (checked to hold as many poses as X) or
    :func:`solve` of X, once. ``check``: refuse poses outside W (and, with
    ``joint_limits``, joints outside their limits, as :func:`solve_ik`)."""
    if isinstance(X, Configuration):
        if ik is not None and ik is not X:
            raise InputError("give the configuration once: as X or as ik, not both")
        return X
    Xf, _ = as_batch(X, len(m.task_names), "X")
    if ik is None:
        return limits.checked(m, solve(m, Xf, check=check), check and joint_limits)
    if not isinstance(ik, Configuration):
        raise InputError(f"ik must be a Configuration (pkmerror.solve), got "
                         f"{type(ik).__name__}")
    if ik.n != len(Xf):
        raise InputError(f"ik has {ik.n} poses, X has {len(Xf)}")
    return ik


IKSolution = Configuration
HOME_FAILURE: list = []     # called (m, q0, solve) where the home does not close


# --------------------------------------------------------------------------- caches
def layout_key(m: Model) -> tuple:
    """What per-model work reads beyond ``m.fingerprint`` (geometry by name, in no order):
    the order of elements and their joint indices, of errors, limbs and actuators."""
    return (tuple((el.name, el.limb, el.joint) for el in m.elements), m.error_names,
            tuple(lb.name for lb in m.limbs), tuple(m.actuated))


def _home_key(m: Model) -> tuple:
    """The layout, and the inputs of the home assembly the geometry leaves out."""
    return layout_key(m) + (np.asarray(m.home, float).tobytes(),
                            tuple(float(el.init) for el in m.elements),
                            tuple(m.free_init), float(m.length_scale))


def _grid_key(m: Model) -> tuple:
    """The home's inputs and the task box the warm grid spans."""
    return _home_key(m) + (np.asarray(m.workspace_lower, float).tobytes(),
                           np.asarray(m.workspace_upper, float).tobytes())


class ModelCache:
    """Per-model results of ``fn(m)``, keyed by ``m.fingerprint`` and ``extra(m)``: what the
    result is computed from, never ``id(m)`` (an id is reused once a model is freed), so
    two loads of one machine share it. Least recently used out beyond ``maxsize``. Each
    model object's key is computed once (held weakly: it goes with the model)."""

    def __init__(self, fn, extra, maxsize: int):
        self.fn, self.extra, self.maxsize = fn, extra, int(maxsize)
        self._store: OrderedDict = OrderedDict()
        self._keys: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()
        functools.update_wrapper(self, fn)

    def key(self, m: Model) -> tuple[str, str]:
        """(fingerprint, sha256 of repr(extra(m))): two strings, cheap to hash per call
        (repr is exact for floats and bytes)."""
        k = self._keys.get(m)
        if k is None:
            extra = hashlib.sha256(repr(tuple(self.extra(m))).encode()).hexdigest()
            k = self._keys[m] = (m.fingerprint, extra)
        return k

    def __call__(self, m: Model):
        k = self.key(m)
        with self._lock:
            if k in self._store:
                self._store.move_to_end(k)
                return self._store[k]
        value = self.fn(m)              # outside the lock: it may call other caches
        with self._lock:
            self._store[k] = value
            while len(self._store) > self.maxsize:
                self._store.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._store.clear()


def _cached(extra, maxsize: int):
    return lambda fn: ModelCache(fn, extra, maxsize)


@_cached(_box_key, maxsize=64)
def _box(m: Model):
    """The bounds :func:`check_workspace` compares with (its default tolerance), per box."""
    return _widened(m, 1e-9)


@_cached(_home_key, maxsize=64)
def _home(m: Model):
    """Solve the home pose from the model's initial joint values (cached)."""
    X, q0 = m.home[None, :], np.zeros((1, m.n_joints))
    joints = [el for el in m.elements if el.kind != "fixed"]
    q0[0, [el.joint for el in joints]] = [el.init for el in joints]
    F0 = np.array([m.free_init]).reshape(1, -1)

    def solve(q):               # the home pose from joint values q (K, n_joints)
        Xk, Fk = np.repeat(X, len(q), 0), np.repeat(F0, len(q), 0)
        return _lm(m, _pose_from_coords(m, Xk, Fk), q, None, closure_list(m),
                   np.arange(m.n_joints), "free", X=Xk, F=Fk, max_iter=200)
    T, q, F, res, ok = solve(q0)
    if not ok[0]:               # name the limb that stays furthest from closing (mm)
        for diagnose in HOME_FAILURE:   # pkmerror.core.sanity: init values or the geometry?
            diagnose(m, q0, solve)
        r = np.abs(closure_residuals(m, T, q)[0])
        r[:, 3:] *= m.length_scale
        limb = [c[0] for c in closure_list(m)]
        per = [r[np.array(limb) == li].max() for li in range(len(m.limbs))]
        li = int(np.argmax(per))
        raise ConvergenceError(f"{m.name}: limb {m.limbs[li].name!r} does not close at the home "
                               f"pose (residual {per[li]:.3g} mm); adjust its 'init' values",
                               residual=res)
    return T, q, F


def home_solution(m: Model):
    """The home assembly (cached): T_ee (1, 4, 4), joint values q (1, n_joints) (mm, rad)
    and free task coordinates (1, n_free)."""
    return _home(m)


def home_configuration(m: Model) -> np.ndarray:
    """The home pose's joint values and free coordinates (n_joints + n_free,)."""
    return np.concatenate([_home(m)[1][0], _home(m)[2][0]])


kernels.codegen.register_home(home_configuration)   # the generator reads the legs' sign


def _steps(m: Model) -> int:
    return 3 if m.task_hook is not None else 4      # the reference's continuation steps


@_cached(_grid_key, maxsize=16)
def warm_start(m: Model) -> kernels.Grid:
    """The model's warm-start grid for the kernels (built once per machine: its geometry,
    home and task box)."""
    return kernels.build_grid(m, home_configuration(m), _steps(m))


@_cached(_grid_key, maxsize=16)
def _actuator_inverse(m: Model) -> np.ndarray:
    """Per warm-grid node, the pseudo-inverse (d, n_act) of d(actuators)/dX."""
    return np.linalg.pinv(warm_start(m).D[:, list(m.actuated), :].astype(float))


def _raise_failures(m: Model, Xf, fail, res):
    """UnreachablePoseError for the first limb (in order) that does not close, with every
    pose it fails at (the machine, without a task hook)."""
    first = int(fail[fail != -1].min(initial=len(m.limbs) + 1))
    if first <= len(m.limbs):
        _raise_unconverged(m, Xf, fail != first, res,
                           m.limbs[first].name if first < len(m.limbs) else None)


def solve(m: Model, X, check: bool = True, workers: int | None = None,
          warm: bool = True) -> Configuration:
    """The nominal :class:`Configuration` at task poses X (..., n_task), flat (N,): the
    kernels' IK from the warm grid's prediction (poses it misses by continuation from
    home, the reference's branch) to 1e-10 mm. Raises UnreachablePoseError naming the limb.
    ``warm=False``: by continuation from home only (for poses a warm start has missed
    already: the grid would miss them again).
    """
    Xf, _ = _poses(m, X, check)
    closed = _solve_closed(m, Xf, workers)
    if closed is not None:
        return closed
    with kernels.threads(workers):
        if warm:
            U, res, fail = kernels.ik(m, Xf, grid=warm_start(m))
        else:
            U = np.empty((len(Xf), m.n_joints + len(m.free_names)))
            res, fail = np.full(len(Xf), np.inf), np.full(len(Xf), -2, np.int64)
        bad = np.flatnonzero(fail != -1)
        if bad.size:
            U[bad], res[bad], fail[bad] = kernels.ik(
                m, Xf[bad], np.repeat(home_configuration(m)[None], bad.size, 0), None,
                _steps(m), m.home)
    _raise_failures(m, Xf, fail, res)
    T = m.task_hook(m, Xf) if m.task_hook else _pose_from_coords(m, Xf, U[:, m.n_joints:])
    return Configuration(Xf, T, np.ascontiguousarray(U[:, :m.n_joints]), res, m.actuated)


def ee_poses(m: Model, Xf: np.ndarray) -> np.ndarray:
    """EE poses (N, 4, 4) at flat task poses Xf (N, n_task) of a model without free task
    coordinates (its task hook, else its pose spec); mm, rad."""
    return m.task_hook(m, Xf) if m.task_hook else _pose_from_coords(m, Xf, Xf[:, :0])


def _solve_closed(m: Model, Xf, workers):
    """:func:`solve` by the generated closed form (no free coordinates), the poses it does
    not close to 1e-10 mm by the general kernel; None without a closed form."""
    if m.free_names or kernels.generated(m) is None:
        return None
    T = ee_poses(m, Xf)
    with kernels.threads(workers):
        out = kernels.ik_closed(m, T)
    if out is None:
        return None
    q, res = out
    bad = np.flatnonzero(~(res < 1e-10))
    if bad.size:
        with kernels.threads(workers):
            U, r, fail = kernels.ik(m, Xf[bad], np.repeat(home_configuration(m)[None],
                                                          bad.size, 0), None, _steps(m), m.home)
        every = np.full(len(Xf), -1, np.int64)
        every[bad], res[bad] = fail, r
        _raise_failures(m, Xf, every, res)            # pose numbers of the whole batch
        q[bad] = U[:, :m.n_joints]
    return Configuration(Xf, np.ascontiguousarray(T), q, res, m.actuated)


def task_pose(m: Model, X, method: str = "auto") -> np.ndarray:
    """EE pose (..., 4, 4) of task coordinates X (..., n_task). Units mm, rad.

    ``method``: "hook" (the model's closed form), "numerical" (free coordinates solved so
    that every limb closes) or "auto" (hook if the model names one).
    """
    Xf, shape = as_batch(X, len(m.task_names), "X")
    method = ("hook" if m.task_hook else "numerical") if method == "auto" else method
    if method == "hook":
        if m.task_hook is None:
            raise InputError(f"model {m.name!r} names no task hook")
        T = m.task_hook(m, Xf)
    elif method == "numerical":
        T = solve_ik(m, Xf, check=False, task="numerical").T_ee
    else:
        raise InputError(f"unknown task_pose method {method!r}")
    return T.reshape(shape + (4, 4))


def _continuation(m: Model, Xf: np.ndarray, steps: int, free: bool) -> IKSolution:
    """The reference IK: continuation from home in ``steps`` straight steps, each limb on
    its own on the hook's EE poses, or (``free``) every limb with the free coordinates."""
    _, q, F = _home(m)
    q, F = np.repeat(q, len(Xf), 0), np.repeat(F, len(Xf), 0)
    res = np.zeros(len(Xf))
    for s in range(1, steps + 1):
        Xs = m.home + (Xf - m.home) * (s / steps)
        if free:
            T, q, F, res, ok = _lm(m, _pose_from_coords(m, Xs, F), q, None, closure_list(m),
                                   np.arange(m.n_joints), "free", X=Xs, F=F)
            continue
        T = m.task_hook(m, Xs)
        for li, limb in enumerate(m.limbs):
            T, q, _, r, ok = _lm(m, T, q, None, closure_list(m, {li}), np.array(limb.joints),
                                 "fixed")
            if s == steps:
                _raise_unconverged(m, Xf, ok, r, limb.name)
                res = np.maximum(res, r)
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
             chunk: int = 20000, route: str = "kernel") -> Configuration:
    """All joint values at task poses X (..., n_task), flat (N,). ``route="kernel"``:
    :func:`solve`. ``"reference"`` (or ``task="numerical"``: the free coordinates solved
    even with a task hook): batched Levenberg-Marquardt by continuation from home, so that
    every pose stays on home's assembly branch, each limb on its own in ``steps`` steps
    (all limbs at once in 4 without a hook). ``check``: refuse poses outside W or limits."""
    if route not in ("kernel", "reference"):
        raise InputError(f"unknown IK route {route!r} (kernel, reference)")
    Xf, _ = _poses(m, X, check)
    if route == "kernel" and task == "auto":
        return limits.checked(m, solve(m, Xf, check=False), check)
    if task == "numerical" or m.task_hook is None:
        return limits.checked(m, _continuation(m, Xf, 4, True), check)
    parts = [_continuation(m, Xf[s0:s0 + chunk], steps, False)
             for s0 in range(0, len(Xf), chunk)]
    return limits.checked(m, IKSolution(Xf, *(np.concatenate([getattr(p, k) for p in parts])
                          for k in ("T_ee", "q", "residual")), m.actuated), check)


def solve_ik_with_errors(m: Model, X, errors, nominal: IKSolution | None = None,
                         check: bool = True, max_iter: int = 100,
                         tol: float = 1e-10) -> IKSolution:
    """All joint values with which the machine *with* ``errors`` (dict, (n,) or (N, n))
    reaches task poses X exactly (compensation): every closure of the erroneous machine
    holds with the EE at T(X, F), the free task coordinates F solved too; Levenberg-
    Marquardt from ``nominal`` (default ``solve_ik(m, X)``). Raises UnreachablePoseError."""
    Xf, _ = _poses(m, X, check)
    g = m.error_vector(errors)
    nominal = solve_ik(m, Xf, check=False) if nominal is None else nominal
    # the free coordinates of the nominal pose first (a hook gives T, not F): the closures
    # with the nominal joints held
    F0 = np.tile(np.asarray(m.free_init, dtype=float), (len(Xf), 1))
    F0 = _lm(m, _pose_from_coords(m, Xf, F0), nominal.q, None, closure_list(m), np.arange(0),
             "free", X=Xf, F=F0)[2]
    T, q, F, res, ok = _lm(m, _pose_from_coords(m, Xf, F0), nominal.q, g, closure_list(m),
                           np.arange(m.n_joints), "free", X=Xf, F=F0, max_iter=max_iter,
                           tol=tol)
    _raise_unconverged(m, Xf, ok, res, None)
    return IKSolution(Xf, T, q, res, m.actuated)


def inverse_kinematics(m: Model, X, method: str = "auto", check: bool = True,
                       errors=None) -> np.ndarray:
    """Actuator values (..., n_act) at task poses X (..., n_task): mm for P, rad for R.

    ``method``: "closed-form" (the model's IK hook), "numerical" (:func:`solve_ik`) or
    "auto" (the hook if the model names one). ``errors`` (dict, (n,) or (N, n), mm / rad):
    the commands with which the machine with those errors reaches X exactly (compensation,
    e.g. with the errors a calibration identified; :func:`solve_ik_with_errors`).
    """
    Xf, shape = _poses(m, X, check)
    g = m.error_vector(errors)
    if np.any(g != 0):
        sol = solve_ik_with_errors(m, Xf, g, check=False)
        return sol.q[:, list(m.actuated)].reshape(shape + (m.n_actuators,))
    method = ("closed-form" if m.ik_hook else "numerical") if method == "auto" else method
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
             max_iter: int = 60, tol: float = 1e-10, raise_on_fail: bool = True,
             route: str = "kernel", workers: int | None = None) -> FKSolution:
    """Exact forward kinematics with geometric errors: EE pose and passive joints.

    ``qa`` (N, n_act) actuator values; ``errors`` None, dict, (n,) or (N, n). Levenberg-
    Marquardt on every closure (passive joints and EE pose) from ``start`` (a nominal
    configuration near the answer, e.g. the IK of the nominal pose), else by continuation
    from home in ``steps`` straight steps of actuators and errors ("reference") or first
    from the nominal configuration the warm grid predicts ("kernel").
    """
    qa = as_batch(qa, m.n_actuators, "actuator values", at_least_2d=True)[0]
    check_actuators(m, qa)
    if route not in ("kernel", "reference"):
        raise InputError(f"unknown FK route {route!r} (kernel, reference)")
    g, N, act = m.error_vector(errors), qa.shape[0], list(m.actuated)
    passive = np.array([j for j in range(m.n_joints) if j not in m.actuated], dtype=int)
    Th, qh, _ = _home(m)
    T = np.array(start.T_ee if start is not None else np.repeat(Th, N, 0), dtype=float)
    q = np.array(start.q if start is not None else np.repeat(qh, N, 0), dtype=float)
    n = 1 if start is not None else steps           # the reference's continuation steps
    g2 = np.atleast_2d(g)
    closed = _fk_closed(m, qa, g2, T, q, tol, max_iter, workers) if route == "kernel" else None
    if closed is not None:
        T, q, res = closed
        ok = res < tol
    elif route == "kernel":
        with kernels.threads(workers):
            if start is None:   # from the nominal configuration the grid predicts, else home
                (Th, qh), (T, q) = (T, q), _fk_start(m, qa)
            res = kernels.fk(m, qa, g2, T, q, 1, tol, max_iter)
            bad = np.flatnonzero(~(res < tol)) if start is None else []
            if len(bad):        # by continuation from home, as the reference
                Tb, qb = Th[bad], qh[bad]
                res[bad] = kernels.fk(m, qa[bad], g2[bad] if len(g2) > 1 else g2, Tb, qb,
                                           steps, tol, max_iter)
                T[bad], q[bad] = Tb, qb
        ok = (res < tol) & np.all(np.isfinite(T), axis=(1, 2))
    else:
        q0 = q[:, act].copy()
        for s in range(1, n + 1):
            q[:, act] = q0 + (qa - q0) * (s / n)
            T, q, _, res, ok = _lm(m, T, q, g * (s / n), closure_list(m), passive, "twist",
                                   max_iter=max_iter, tol=tol)
    if raise_on_fail and not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise ConvergenceError(
            f"forward kinematics of {m.name!r} did not converge at {int((~ok).sum())} of {N} "
            f"configuration(s); first: index {i}, closure residual {res[i]:.3g} mm "
            f"(inconsistent errors or a singular configuration)", residual=res,
            indices=np.flatnonzero(~ok))
    return FKSolution(T, q, res, ok)


def _fk_closed(m: Model, qa, g2, T, q, tol, max_iter, workers):
    """(T, q, residual) by the generated exact FK from T (the start or home), or None
    without one or where any pose does not close (the general kernel then runs them all)."""
    T1, q1 = np.ascontiguousarray(T.copy()), np.empty_like(q)
    with kernels.threads(workers):
        res = kernels.fk_closed(m, qa, g2, T1, q1, tol, max_iter)
    return None if res is None or not np.all(res < tol) else (T1, q1, res)


def _fk_start(m: Model, qa: np.ndarray):
    """Configurations (T_ee, q) near actuator values qa: task poses X from the warm grid's
    first-order model of the actuators, inverted at the nearest node (fixed-point steps
    from home), clipped to W; the EE pose at X and the grid's joint values there."""
    W, act = warm_start(m), list(m.actuated)
    Dinv = _actuator_inverse(m)
    X = np.repeat(m.home[None], len(qa), 0)
    for _ in range(4):
        i = np.clip(np.rint((X - W.lo) / W.step).astype(int), 0, W.n - 1)
        k = np.ravel_multi_index(tuple(i.T), tuple(W.n))
        X = np.clip(W.X[k] + np.einsum("nda,na->nd", Dinv[k], qa - W.U[k][:, act]),
                    m.workspace_lower, m.workspace_upper)
    U, _, fail = kernels.ik(m, X, grid=W, maxit=0)         # the prediction alone
    T = m.task_hook(m, X) if m.task_hook is not None else _pose_from_coords(
        m, X, U[:, m.n_joints:])
    T[fail == -2], U[fail == -2] = _home(m)[0][0], home_configuration(m)
    return np.ascontiguousarray(T), np.ascontiguousarray(U[:, :m.n_joints])


def forward_kinematics(m: Model, q, errors=None) -> np.ndarray:
    """EE pose (..., 4, 4) from actuator values q (..., n_act), with optional errors."""
    qf, shape = as_batch(q, m.n_actuators, "q")
    return solve_fk(m, qf, errors).T_ee.reshape(shape + (4, 4))


def pose_error(m: Model, X, errors, ik: IKSolution | None = None) -> np.ndarray:
    """Exact pose error (..., 6) = (dp, dtheta) at task poses X (..., n_task) or at a
    :class:`Configuration` (then (N, 6)) for geometric ``errors``.

    The machine with errors is driven by the nominal actuator values of the configuration
    (X's IK, solved once); dp = O'_actual - O'_nominal (mm, base axes), dtheta =
    log(R_actual R_nominal^T) (rad, base axes).
    """
    cfg = configuration(m, X, ik, joint_limits=True)
    shape = (cfg.n,) if isinstance(X, Configuration) else as_batch(X, len(m.task_names),
                                                                    "X")[1]
    return configuration_error(m, cfg, m.error_vector(errors)).reshape(shape + (6,))


def configuration_error(m: Model, cfg: Configuration, g) -> np.ndarray:
    """Exact pose error (N, 6) (mm, rad) of the machine with errors g ((n,) or (N, n), a
    trusted vector) driven by the actuators of ``cfg``: the exact FK from cfg itself."""
    fk = solve_fk(m, cfg.q[:, list(m.actuated)], g, start=cfg)
    return screw.pose_difference(fk.T_ee, cfg.T_ee)
