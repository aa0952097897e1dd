"""Compiled kernels: a model as flat arrays (``compile_model``), per-pose numba code.

``compile_model(m)`` lays a :class:`~pkmerror.model.Model` out once (cached per model
object): elements (parent, joint kind and axis, placement, error slots), closures (their
signed joint and error terms), limbs (closure, element, joint and error ranges), the pose
spec. ``_nb`` holds the kernels, each a ``prange`` loop over poses (numba threads) calling
per-pose code: IK by Levenberg-Marquardt per limb (or, without a task hook, all limbs with
the free task coordinates), element frames, the EMJM by per-limb wrench elimination, exact
FK with errors. ``build_grid`` makes the warm-start grid the IK starts from. Nothing here is
special to a machine. Units mm, rad.
"""
from __future__ import annotations

import itertools
from collections import namedtuple
from contextlib import contextmanager
from functools import lru_cache

import numba
import numpy as np

from ..model import BASE, EE, Model
from . import _nb

__all__ = ["compile_model", "closure_terms", "build_grid", "solve_from", "solve_warm",
           "emjm_at", "emjm_warm", "fk_from", "threads", "Grid"]

CModel = namedtuple("CModel", [
    "L", "nj", "nf", "nerr", "hook",
    "e_par", "e_pi", "e_kind", "e_joint", "e_ax", "e_k", "e_ksg", "e_R", "e_t",
    "s_ptr", "s_mo", "s_err", "s_sg",
    "c_a", "c_b", "c_ee", "c_jptr", "c_jel", "c_jsg", "c_sptr", "c_sel", "c_sk", "c_ssg",
    "c_scol", "l_cptr", "l_eptr", "l_jptr", "l_np", "l_errptr", "l_err",
    "u_all", "u_limb", "u_pas", "u_pas_all", "act", "p_mo", "p_src", "p_idx", "p_val"])
Grid = namedtuple("Grid", ["lo", "step", "n", "X", "U", "D", "ok"])


@lru_cache(maxsize=64)
def _structure(m: Model):
    """Ancestors (self first) and root (BASE or EE) of every element."""
    anc, root = [], []
    for i, el in enumerate(m.elements):
        anc.append([i] + (anc[el.parent] if el.parent >= 0 else []))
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
            slots.extend((i, k, s) for k in range(len(el.slots)))
    return ee, joints, slots


def _i(x):
    return np.array(x, dtype=np.int64)


def _f(x, shape=None):
    a = np.array(x, dtype=float)
    return a.reshape(shape) if shape is not None else a


@lru_cache(maxsize=64)
def compile_model(m: Model) -> CModel:
    """The flat arrays the kernels read (cached per model object)."""
    els, ne = m.elements, len(m.elements)
    act = set(m.actuated)
    ptr = np.cumsum([0] + [len(el.slots) for el in els])
    slots = [s for el in els for s in el.slots]
    ek = []
    for el in els:
        nz = np.flatnonzero(el.axis != 0)
        ek.append((int(nz[0]), float(el.axis[nz[0]])) if len(nz) == 1 and
                  abs(el.axis[nz[0]]) == 1.0 else (-1, 1.0))
    c = {k: [] for k in ("a", "b", "ee", "jel", "jsg", "sel", "sk", "ssg", "scol")}
    c_jptr, c_sptr, l_cptr, l_eptr, l_jptr, l_np, l_err, l_errptr = [0], [0], [0], [0], [0], \
        [], [], [0]
    u_limb, u_pas = np.full(m.n_joints, -1), np.full(m.n_joints, -1)
    for li, limb in enumerate(m.limbs):
        terms = [closure_terms(m, a, b) for a, b in limb.closures]
        errs = sorted({els[e].slots[k].error for _, _, sl in terms for e, k, _ in sl})
        passive = sorted({els[e].joint for _, js, _ in terms for e, _ in js} - act)
        u_pas[passive] = np.arange(len(passive))
        u_limb[list(limb.joints)] = np.arange(len(limb.joints))
        for (a, b), (ee, js, sl) in zip(limb.closures, terms):
            c["a"].append(a), c["b"].append(b), c["ee"].append(ee)
            c["jel"] += [e for e, _ in js]
            c["jsg"] += [s for _, s in js]
            c["sel"] += [e for e, _, _ in sl]
            c["sk"] += [ptr[e] + k for e, k, _ in sl]
            c["ssg"] += [s * els[e].slots[k].sign for e, k, s in sl]
            c["scol"] += [errs.index(els[e].slots[k].error) for e, k, _ in sl]
            c_jptr.append(len(c["jel"]))
            c_sptr.append(len(c["sel"]))
        l_cptr.append(l_cptr[-1] + len(limb.closures))
        l_eptr.append(max(limb.elements) + 1)
        l_jptr.append(l_jptr[-1] + len(limb.joints))
        l_np.append(len(passive))
        l_err += errs
        l_errptr.append(len(l_err))
    passive_all = [j for j in range(m.n_joints) if j not in act]
    u_pas_all = np.full(m.n_joints, -1)
    u_pas_all[passive_all] = np.arange(len(passive_all))
    spec = [(mi, 0, m.task_names.index(a), 0.0) if a in m.task_names else
            (mi, 1, m.free_names.index(a), 0.0) if isinstance(a, str) else (mi, 2, 0, a)
            for mi, a in m.pose_spec]
    return CModel(
        float(m.length_scale), m.n_joints, len(m.free_names), m.n_errors,
        int(m.task_hook is not None),
        _i([el.parent for el in els]),
        _i([el.parent if el.parent >= 0 else (ne if el.parent == BASE else ne + 1)
            for el in els]),
        _i([{"fixed": 0, "R": 1, "P": 2}[el.kind] for el in els]), _i([el.joint for el in els]),
        _f([el.axis for el in els], (ne, 3)), _i([k for k, _ in ek]), _f([s for _, s in ek]),
        _f([el.placement[:3, :3] for el in els], (ne, 3, 3)),
        _f([el.placement[:3, 3] for el in els], (ne, 3)),
        _i(ptr), _i([s.motion for s in slots]), _i([s.error for s in slots]),
        _f([s.sign for s in slots]),
        _i(c["a"]), _i(c["b"]), _i(c["ee"]), _i(c_jptr), _i(c["jel"]), _f(c["jsg"]),
        _i(c_sptr), _i(c["sel"]), _i(c["sk"]), _f(c["ssg"]), _i(c["scol"]),
        _i(l_cptr), _i(l_eptr), _i(l_jptr), _i(l_np), _i(l_errptr), _i(l_err),
        _i(np.arange(m.n_joints)), _i(u_limb), _i(u_pas), _i(u_pas_all), _i(m.actuated),
        _i([s[0] for s in spec]), _i([s[1] for s in spec]), _i([s[2] for s in spec]),
        _f([s[3] for s in spec]))


def no_grid(m: Model) -> Grid:
    """A placeholder grid (the kernels take one argument type)."""
    d, nu = len(m.task_names), m.n_joints + len(m.free_names)
    return Grid(np.zeros(d), np.ones(d), np.ones(d, np.int64), np.zeros((1, d)),
                np.zeros((1, nu)), np.zeros((1, nu, d)), np.zeros(1, np.int64))


def hook_poses(m: Model, Xs: np.ndarray) -> np.ndarray:
    """The task hook's EE poses (..., 4, 4) of poses Xs (..., d), or a placeholder."""
    if m.task_hook is None:
        return np.zeros(Xs.shape[:-2] + (1, 4, 4))
    return np.ascontiguousarray(m.task_hook(m, Xs.reshape(-1, Xs.shape[-1])).reshape(
        Xs.shape[:-1] + (4, 4)))


def _run(m, mode, X, Tee, U, *, grid=None, X0=None, qa=None, g=None, steps=1,
         predict=False, tol=1e-10, maxit=60, sing=np.inf, J=None, N=None):
    """Call the kernel with every argument in its one compiled type."""
    N = X.shape[0] if N is None else N
    d, nerr = len(m.task_names), m.n_errors
    c = lambda a, shape, dt=float: np.zeros(shape, dt) if a is None else \
        np.ascontiguousarray(a, dtype=dt)
    cond, res, fail = np.full(N, np.nan), np.zeros(N), np.full(N, -1, np.int64)
    _nb.run(compile_model(m), no_grid(m) if grid is None else grid, int(mode),
            c(X, (1, d)), c(X0, d), c(Tee, (1, 1, 4, 4)), U, c(qa, (1, 1)), c(g, (1, nerr)),
            int(steps), bool(predict), float(tol), int(maxit), float(sing),
            np.zeros((1, 6, nerr)) if J is None else J, cond, res, fail)
    return cond, res, fail


def solve_from(m: Model, X, U, steps=1, X0=None, tol=1e-10, maxit=60):
    """IK of poses X (N, d) from start values U (N, nU) in place, in ``steps`` straight
    steps from X0 (default: X itself). Returns (residual (N,), failing limb (N,): -1 none,
    a limb index, or the number of limbs for the machine without a task hook)."""
    X = np.ascontiguousarray(X, dtype=float)
    X0 = X[0] if X0 is None else np.asarray(X0, dtype=float)
    f = (np.arange(1, steps) / steps)[:, None, None]
    Tee = hook_poses(m, np.concatenate([X0 + (X - X0) * f, X[None]]))
    return _run(m, 0, X, Tee, U, X0=X0, steps=steps, tol=tol, maxit=maxit)[1:]


def solve_warm(m: Model, X, grid, tol=1e-10, maxit=60):
    """IK of poses X (N, d) from the grid's predictions: (U, residual, failing limb; -2
    where the nearest node is unusable)."""
    U = np.empty((X.shape[0], m.n_joints + len(m.free_names)))
    res, fail = _run(m, 0, X, hook_poses(m, X[None]), U, grid=grid, predict=True, tol=tol,
                     maxit=maxit)[1:]
    return U, res, fail


def emjm_at(m: Model, T_ee, q, sing=np.inf):
    """EMJM (N, 6, n) and condition numbers (N,) at configurations (T_ee (N, 4, 4), q)."""
    J = np.empty((q.shape[0], 6, m.n_errors))
    cond = _run(m, 1, None, np.asarray(T_ee)[None], np.ascontiguousarray(q, dtype=float),
                sing=sing, J=J, N=q.shape[0])[0]
    return J, cond


def emjm_warm(m: Model, X, grid, J, sing=np.inf, tol=1e-10, maxit=60):
    """IK from the grid fused with the EMJM, into J (N, 6, n): (cond, residual, fail)."""
    return _run(m, 1, X, hook_poses(m, X[None]), np.zeros((1, 1)), grid=grid, predict=True,
                tol=tol, maxit=maxit, sing=sing, J=J)


def fk_from(m: Model, qa, g, T, Q, steps=1, tol=1e-10, maxit=60):
    """Exact FK with errors g (N or 1, n) from (T (N, 4, 4), Q (N, nj)), both in place, in
    ``steps`` straight steps of actuators and errors. Returns the residual (N,), mm."""
    return _run(m, 2, None, T[None], Q, qa=qa, g=g, steps=steps, tol=tol, maxit=maxit,
                N=qa.shape[0])[1]


def build_grid(m: Model, U_home: np.ndarray, steps: int) -> Grid:
    """The warm-start grid: nodes over the task box (33, 17, 9, 6, 5 or 3 a coordinate for
    1 to 6+ coordinates), each solved by continuation from home in ``steps`` steps (the
    reference's branch), with first-order derivatives dU/dX by central differences."""
    lo, hi = m.workspace_lower, m.workspace_upper
    d = lo.size
    G = np.where(hi > lo, {1: 33, 2: 17, 3: 9, 4: 6, 5: 5}.get(d, 3), 1)
    step = np.where(G > 1, (hi - lo) / np.maximum(G - 1, 1), 1.0)
    X = np.array(list(itertools.product(*[np.linspace(lo[i], hi[i], G[i]) for i in range(d)])))
    U = np.repeat(U_home[None], len(X), 0)
    res, fail = solve_from(m, X, U, steps, X0=m.home)
    ok = fail == -1
    D = np.zeros(U.shape + (d,))
    h = 1e-4 * np.maximum(hi - lo, 1e-3)
    for j in np.flatnonzero(G > 1):
        Up, Um = U.copy(), U.copy()
        for Us, sg in ((Up, 1.0), (Um, -1.0)):
            Xs = X.copy()
            Xs[:, j] += sg * h[j]
            ok &= solve_from(m, Xs, Us, tol=1e-11)[1] == -1
        D[:, :, j] = (Up - Um) / (2 * h[j])
    return Grid(lo.astype(float), step.astype(float), G.astype(np.int64), X, U, D,
                ok.astype(np.int64))


@contextmanager
def threads(workers: int | None):
    """Run the kernels on ``workers`` numba threads (None: all)."""
    old = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(workers or numba.config.NUMBA_NUM_THREADS),
                                      numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(old)
