"""Compiled kernels: a model generated into its own numba code (nothing here is special to
a machine). Units mm, rad.

``compile_model(m)`` lays a :class:`~pkmerror.core.model.Model` out once as flat tables
(elements, closures with their signed joint and error terms, limbs, the pose spec); the
generators read them at generation time only. :mod:`.general` writes every model's
general kernel (``general_kernel``): frames unrolled per limb (the structure folded into
the source, the numbers read at run time, so a model of the same structure compiles
nothing), closure residuals, twist Jacobians, each limb's closed-form IK where its joints
have one (:mod:`.closed`), Gauss-Newton from the warm grid (``build_grid``) elsewhere, the
EMJM by the null-space projection, exact FK with errors.
:mod:`.codegen` writes a closed form where the joint structure has one (six
point-constraint legs, ``generated``). Both are cached on disk by the sha256 of their
text, which holds the generators' VERSION (docs/kernels.md); a new general kernel's first
call compiles its halves on two processes (:mod:`.parallel`).
"""
from __future__ import annotations

import itertools
import os
import threading
from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import lru_cache

import numba
import numpy as np

from pkmerror.core import limits
from pkmerror.core.model import EE, Model
from pkmerror.core.numba_cache import call      # a damaged numba cache is repaired, not fatal
from pkmerror.core.kernels import codegen, general, parallel

__all__ = ["compile_model", "closure_terms", "build_grid", "ik", "emjm", "fk", "threads",
           "Grid", "generated", "general_kernel", "ik_closed", "fk_closed"]

_INT = ("e_par", "e_pi", "e_rid", "e_kind", "e_joint", "e_k", "s_ptr", "s_mo", "s_err", "c_a",
        "c_b", "c_ee", "c_jptr", "c_jel", "c_sptr", "c_sel", "c_sk", "l_cptr", "l_eptr",
        "l_jptr", "l_np", "u_all", "u_limb", "u_pas", "u_pas_all", "act", "p_mo", "p_src",
        "p_idx")
_FLOAT = ("e_ax", "e_ksg", "e_R", "e_t", "s_sg", "c_jsg", "c_ssg", "p_val")
CModel = namedtuple("CModel", ("L", "nj", "nf", "nerr", "hook") + _INT + _FLOAT)
Grid = namedtuple("Grid", ["lo", "step", "n", "X", "U", "D", "H", "ok"])
_SERIAL = 64        # batches below this size run on one thread (waking threads costs more)


@lru_cache(maxsize=64)
def _structure(m: Model):
    """Ancestors (self first) and root (BASE or EE) of every element."""
    anc, root = [], []
    for i, el in enumerate(m.elements):
        anc.append((i,) + (anc[el.parent] if el.parent >= 0 else ()))
        root.append(el.parent if el.parent < 0 else root[el.parent])
    return anc, root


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
            if i not in other:
                joints += [(i, s)] if m.elements[i].kind != "fixed" else []
                slots += [(i, k, s) for k in range(len(m.elements[i].slots))]
    return ee, joints, slots


@lru_cache(maxsize=64)
def compile_model(m: Model) -> CModel:
    """The flat arrays the kernels read (cached per model object)."""
    els, ne, act = m.elements, len(m.elements), set(m.actuated)
    unit = [(np.flatnonzero(el.axis != 0), el.axis) for el in els]     # coordinate axes
    unit = [int(z[0]) if len(z) == 1 and abs(ax[z[0]]) == 1.0 else -1 for z, ax in unit]
    d = {k: [] for k in _INT + _FLOAT} | dict(
        s_ptr=list(np.cumsum([0] + [len(el.slots) for el in els])), e_k=unit,
        e_ksg=[el.axis[k] if k >= 0 else 1.0 for el, k in zip(els, unit)],
        e_par=[el.parent for el in els], e_joint=[el.joint for el in els],
        e_rid=[int(np.array_equal(el.placement[:3, :3], np.eye(3))) for el in els],
        e_pi=[el.parent if el.parent >= 0 else ne + (el.parent == EE) for el in els],
        e_kind=[{"fixed": 0, "R": 1, "P": 2}[el.kind] for el in els],
        e_ax=[el.axis for el in els], e_R=[el.placement[:3, :3] for el in els],
        e_t=[el.placement[:3, 3] for el in els], s_mo=[s.motion for el in els for s in el.slots],
        s_err=[s.error for el in els for s in el.slots],
        s_sg=[s.sign for el in els for s in el.slots])
    for k in ("c_jptr", "c_sptr", "l_cptr", "l_eptr", "l_jptr"):
        d[k] = [0]
    d["u_limb"], d["u_pas"] = np.full(m.n_joints, -1), np.full(m.n_joints, -1)
    for limb in m.limbs:
        terms = [closure_terms(m, a, b) for a, b in limb.closures]
        passive = sorted({els[e].joint for _, js, _ in terms for e, _ in js} - act)
        d["u_pas"][passive] = np.arange(len(passive))
        d["u_limb"][list(limb.joints)] = np.arange(len(limb.joints))
        for (a, b), (ee, js, sl) in zip(limb.closures, terms):
            d["c_a"].append(a), d["c_b"].append(b), d["c_ee"].append(ee)
            d["c_jel"] += [e for e, _ in js]
            d["c_jsg"] += [s for _, s in js]
            d["c_sel"] += [e for e, _, _ in sl]
            d["c_sk"] += [d["s_ptr"][e] + k for e, k, _ in sl]
            d["c_ssg"] += [s * els[e].slots[k].sign for e, k, s in sl]
            d["c_jptr"].append(len(d["c_jel"]))
            d["c_sptr"].append(len(d["c_sel"]))
        d["l_cptr"].append(d["l_cptr"][-1] + len(limb.closures))
        d["l_eptr"].append(max(limb.elements) + 1)
        d["l_jptr"].append(d["l_jptr"][-1] + len(limb.joints))
        d["l_np"].append(len(passive))
    is_pas = np.array([j not in act for j in range(m.n_joints)], dtype=bool)
    d["u_pas_all"] = np.where(is_pas, np.cumsum(is_pas) - 1, -1)
    d["u_all"], d["act"] = range(m.n_joints), m.actuated
    for mi, a in m.pose_spec:           # (motion, source: 0 task 1 free 2 constant, index)
        src = 0 if a in m.task_names else (1 if isinstance(a, str) else 2)
        d["p_mo"].append(mi), d["p_src"].append(src), d["p_val"].append(0.0 if src < 2 else a)
        d["p_idx"].append((m.task_names + m.free_names).index(a) - src * len(m.task_names)
                          if src < 2 else 0)
    shapes = {"e_ax": (ne, 3), "e_R": (ne, 3, 3), "e_t": (ne, 3)}
    arr = {k: np.array(d[k], dtype=np.int64 if k in _INT else float).reshape(
        shapes.get(k, (-1,))) for k in _INT + _FLOAT}
    return CModel(float(m.length_scale), m.n_joints, len(m.free_names), m.n_errors,
                  int(m.task_hook is not None), **arr)


@lru_cache(maxsize=64)
def _zeros(shape: tuple) -> np.ndarray:
    """A zero array of ``shape``, shared: a placeholder argument the kernels never write
    (writable all the same: numba compiles a read-only array as another type)."""
    return np.zeros(shape)


@lru_cache(maxsize=64)
def no_grid(m: Model) -> Grid:           # a placeholder: the kernel takes one argument type
    d, nu, f4 = len(m.task_names), m.n_joints + len(m.free_names), np.float32
    return Grid(np.zeros(d), np.ones(d), np.ones(d, np.int64), np.zeros((1, d)),
                np.zeros((1, nu)), np.zeros((1, nu, d), f4), np.zeros((1, nu, d, d), f4),
                np.zeros(1, np.int64))


def hook_poses(m: Model, Xs: np.ndarray) -> np.ndarray:
    """The task hook's EE poses (S, N, 4, 4) of poses Xs (S, N, d), or a placeholder."""
    return np.zeros((len(Xs), 1, 4, 4)) if m.task_hook is None else np.ascontiguousarray(
        m.task_hook(m, Xs.reshape(-1, Xs.shape[-1]))).reshape(Xs.shape[:-1] + (4, 4))


GeneralKernel = namedtuple("GeneralKernel", ["module", "G"])


@lru_cache(maxsize=64)
def general_kernel(m: Model) -> GeneralKernel:
    """The model's generated general kernel (:mod:`.general`: IK, EMJM, exact FK): the
    module compiled for its structure, shared by every model of that structure (a sweep's
    designs, a calibrated model), and the model's run-time constants G."""
    gen = general.generate(m, compile_model(m), codegen.VERSION)
    return GeneralKernel(codegen.load(m, gen.text, fingerprint=gen.structure), gen.G)


def _run(m, mode, X, Tee, U, *, grid=None, X0=None, qa=None, g=None, steps=1,
         predict=False, tol=1e-10, maxit=60, sing=np.inf, exact=True, J=None, N=None,
         full=False):
    """Call the model's generated general kernel with every argument in its one compiled
    type: mode 0 IK, 1 EMJM, 2 exact FK with errors (``run_fk``); ``full``: the fused IK
    also solves the spherical angles of point constraints (the EMJM reads none)."""
    N = X.shape[0] if N is None else N
    d, nerr = len(m.task_names), m.n_errors
    # an argument a job does not read is a shared zero placeholder (the kernel writes only
    # U, J, cond, res, fail and, in the exact FK, Tee)
    c = lambda a, shape: _zeros(shape) if a is None else np.ascontiguousarray(a, float)
    cond, res, fail = np.full(N, np.nan), np.zeros(N), np.full(N, -1, np.int64)
    J = np.zeros((1, 6, nerr)) if J is None else J
    gen = general_kernel(m)
    args = (gen.G, no_grid(m) if grid is None else grid, int(mode), c(X, (1, d)),
            c(X0, (d,)), np.zeros((1, 1, 4, 4)) if Tee is None else
            np.ascontiguousarray(Tee, float), U, c(qa, (1, 1)), c(g, (1, nerr)),
            int(steps), bool(predict), float(tol), int(maxit), float(sing), bool(exact),
            J, cond, res, fail, bool(full))
    entry = "run_fk" if mode == 2 else "run"
    # a new kernel's entry: its halves compiled on two processes
    parallel.compile_run(gen.module, entry, args, J, lambda: _work(gen))
    blocks(getattr(gen.module, entry), N, args, lambda: _work(gen))
    return cond, res, fail


_LOCAL = threading.local()


def _work(gen: GeneralKernel):
    """This thread's scratch for the kernel of ``gen`` (``work(G)``, allocated once a thread
    and model: the kernels allocate nothing, so they count no references). Kept with the G
    it holds, and made anew for another model of the same structure."""
    cache = _LOCAL.__dict__.setdefault("work", {})
    G, w = cache.get(id(gen.module), (None, None))
    if G is not gen.G:                  # (the cache holds G: its identity cannot be reused)
        w = gen.module.work(gen.G)
        cache[id(gen.module)] = (gen.G, w)
    return w


def blocks(fn, N: int, args: tuple, scratch=None) -> None:
    """``fn(lo, hi, *args)`` (``fn(lo, hi, *args, scratch())`` with each thread's own
    scratch) over pose blocks covering 0..N-1: in this thread below ``_SERIAL`` poses or on
    one thread, else on ``numba.get_num_threads()`` threads taking blocks in turn (a
    generated kernel releases the GIL; a thread pool costs no compile, where a numba
    parallel loop compiled the whole kernel once more)."""
    more = (lambda: ()) if scratch is None else (lambda: (scratch(),))
    k = numba.get_num_threads()
    if N < _SERIAL or k == 1:
        call(fn, 0, N, *args, *more())
        return
    call(fn, 0, 0, *args, *more())      # compiled (or loaded) once, in this thread
    nb = min(8 * k, max(1, N // 16))
    bounds = [(i * N // nb, (i + 1) * N // nb) for i in range(nb)]
    list(_pool(k).map(lambda b: fn(b[0], b[1], *args, *more()), bounds))


@lru_cache(maxsize=8)
def _pool(k: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=k, thread_name_prefix="pkmerror-kernel")


# a forked child has none of its parent's threads: it makes its own pool
os.register_at_fork(after_in_child=_pool.cache_clear)


def ik(m: Model, X, U=None, grid=None, steps=1, X0=None, tol=1e-10, maxit=60):
    """IK of poses X (N, d): from the grid's predictions, or from U (N, nU) in place in
    ``steps`` straight steps from X0. Returns (U, residual (N,) mm, failing limb (N,): -1
    none, a limb, the number of limbs for the machine, -2 an unusable grid node), by the
    model's general kernel."""
    X = np.ascontiguousarray(X, dtype=float)
    X0 = X[0] if X0 is None else np.asarray(X0, dtype=float)
    f = (np.arange(1, steps) / steps)[:, None, None]
    U = np.empty((len(X), m.n_joints + len(m.free_names))) if U is None else U
    return (U,) + _run(m, 0, X, hook_poses(m, np.concatenate([X0 + (X - X0) * f, X[None]])),
                       U, grid=grid, X0=X0, steps=steps, predict=grid is not None, tol=tol,
                       maxit=maxit)[1:]


def generated(m: Model):
    """The model's generated kernel module (:mod:`.codegen`), or None where it has none."""
    return codegen.kernel(m)


@lru_cache(maxsize=64)
def point_angles(m: Model) -> tuple[int, ...]:
    """The joints the general kernel's fused IK leaves at their start unless asked for
    every joint: the spherical angles of point constraints (:func:`general.spherical_ends`:
    the EMJM reads none of them)."""
    cm = compile_model(m)
    return tuple(sorted(int(cm.e_joint[e]) for es in general.spherical_ends(cm).values()
                        for e in es))


def _limited(m: Model) -> set:
    """The joints with a ``[limits]`` range, as a set."""
    return set(limits.limited_joints(m).tolist())


def emjm(m: Model, J, X=None, grid=None, T_ee=None, q=None, sing=np.inf, tol=1e-10, exact=True,
         general: bool = False, q_out=None):
    """EMJM into J (N, 6, n) at configurations (T_ee (N, 4, 4), q), or at poses X with the
    IK fused in; NaN where cond > sing. Returns (cond (N,): not ``exact``, a bound of it in
    [cond, 6 cond] where that is <= sing; IK residual; failing limb as ``ik``). The model's
    closed-form kernel runs where it has one (:mod:`.codegen`: no IK needed, residual 0,
    no failing limb; the grid is then not read), else (or ``general``) its general
    kernel (:mod:`.general`). ``q_out`` (N, nj), with X on the general kernel: the joint
    values of the fused IK written there (where it converged; :func:`point_angles` NaN
    unless one of them has a ``[limits]`` range: the EMJM reads none of them, and solving
    them on every pose slowed pkmt5's checked ``pe.emjm``, benchmarks/bench_limits.py)."""
    gen = None if general else generated(m)
    if gen is not None:
        return _run_generated(m, gen, J, X, T_ee, sing, exact, q_out)
    if X is not None:
        U = np.zeros((1, 1)) if q_out is None else q_out
        unsolved = list(point_angles(m)) if q_out is not None else []
        full = bool(set(unsolved) & _limited(m))
        out = _run(m, 1, X, hook_poses(m, X[None]), U, grid=grid, predict=True, tol=tol,
                   sing=sing, exact=exact, J=J, full=full)
        if unsolved and not full:
            q_out[:, unsolved] = np.nan
        return out
    return _run(m, 1, None, np.asarray(T_ee)[None], np.ascontiguousarray(q, dtype=float),
                sing=sing, exact=exact, J=J, N=q.shape[0])


def _run_generated(m, gen, J, X, T_ee, sing, exact, q_out=None):
    """The generated EMJM at poses X (its pose spec) or EE poses T_ee; ``q_out`` (N, nj):
    the strokes' joints (:func:`stroke_joints_in_kernel`) written there, the others NaN."""
    if X is not None and gen.HAS_POSE:
        X = np.ascontiguousarray(X, dtype=float)
        N, call, arg = X.shape[0], gen.emjm_x, X
    else:
        T = hook_poses(m, X[None])[0] if X is not None else T_ee
        T = np.ascontiguousarray(T, dtype=float)
        N, call, arg = T.shape[0], gen.emjm_t, T
    cond = np.empty(N)
    legs = _leg_strokes(m) if q_out is not None else None
    lengths = np.empty((N, 6)) if legs is not None else np.empty((1, 1))
    with threads(1 if N < _SERIAL else numba.get_num_threads()):
        call(arg, J, cond, lengths, bool(exact), float(sing))
    if legs is not None:
        q_out[:] = np.nan
        q_out[:, legs] = lengths
    return cond, np.zeros(N), np.full(N, -1, np.int64)


@lru_cache(maxsize=64)
def _leg_strokes(m: Model):
    """The prismatic joint of each leg, in leg order, where the model's only joint limits are
    on the prismatic joints of closed-form U-P-S legs (their value is the leg length, which
    the closed-form EMJM computes); else None."""
    if generated(m) is None or not m.has_limits:
        return None
    legs = codegen.plan(m)
    if any(leg.ik is None for leg in legs):
        return None
    joints = [int(leg.ik["idx"][2]) for leg in legs]
    return joints if _limited(m) <= set(joints) else None


def stroke_joints_in_kernel(m: Model) -> bool:
    """True if the model's closed-form EMJM gives the joints its strokes are checked on
    (the legs' lengths: ``emjm(..., q_out=)``), so no IK is needed for the check."""
    return _leg_strokes(m) is not None


def ik_closed(m: Model, T_ee):
    """Every joint value (N, nj) at EE poses T_ee (N, 4, 4) by the generated closed form,
    and the closure residual (N,) mm; None where the model's generated kernel has none."""
    gen = generated(m)
    if gen is None or not gen.HAS_IK:
        return None
    T = np.ascontiguousarray(T_ee, dtype=float)
    q, res = np.empty((T.shape[0], m.n_joints)), np.empty(T.shape[0])
    with threads(1 if len(T) < _SERIAL else numba.get_num_threads()):
        gen.ik_t(T, q, res)
    return q, res


def fk_closed(m: Model, qa, g, T, Q, tol=1e-10, maxit=60):
    """Exact FK with errors by the generated kernel (Newton on the legs' lengths, then each
    leg's joints in closed form): T (N, 4, 4) from its start, Q (N, nj), in place; the
    residual (N,) mm. None where the model's generated kernel has none."""
    gen = generated(m)
    if gen is None or not getattr(gen, "HAS_FK", False):
        return None
    res = np.empty(T.shape[0])
    with threads(1 if len(T) < _SERIAL else numba.get_num_threads()):
        gen.fk_t(np.ascontiguousarray(qa, dtype=float), np.ascontiguousarray(g, dtype=float),
                 T, Q, res, float(tol), int(maxit))
    return res


def fk(m: Model, qa, g, T, Q, steps=1, tol=1e-10, maxit=60):
    """Exact FK with errors g (N or 1, n) from (T (N, 4, 4), Q (N, nj)), C-contiguous, in
    place, in ``steps`` straight steps, by the model's general kernel: the residual (N,),
    mm."""
    return _run(m, 2, None, T[None], Q, qa=qa, g=g, steps=steps, tol=tol, maxit=maxit,
                N=qa.shape[0])[1]


def build_grid(m: Model, U_home: np.ndarray, steps: int) -> Grid:
    """The warm-start grid: nodes over the task box (33, 17, 9, 6, 5, 3 a coordinate for 1
    to 6+ coordinates) solved by continuation from home in ``steps`` steps (the
    reference's branch), dU/dX by central differences, d2U/dX2 by differences of dU/dX
    along the grid (a second-order prediction: a tenth of the first-order residual); the
    derivatives in float32 (a warm start: half the memory a pose reads)."""
    lo, hi = m.workspace_lower, m.workspace_upper
    G = np.where(hi > lo, {1: 33, 2: 17, 3: 9, 4: 6, 5: 5}.get(lo.size, 3), 1)
    X = np.array(list(itertools.product(*[np.linspace(a, b, k) for a, b, k in zip(lo, hi, G)])))
    U = np.repeat(U_home[None], len(X), 0)
    ok = ik(m, X, U, steps=steps, X0=m.home)[2] == -1
    D, d = np.zeros(U.shape + (lo.size,)), lo.size
    h = 1e-4 * np.maximum(hi - lo, 1e-3)
    step = np.where(G > 1, (hi - lo) / np.maximum(G - 1, 1), 1.0)
    for j in np.flatnonzero(G > 1):
        Up, Um = U.copy(), U.copy()
        for Us, sg in ((Up, 1.0), (Um, -1.0)):
            ok &= ik(m, X + sg * h[j] * np.eye(d)[j], Us, tol=1e-11)[2] == -1
        D[:, :, j] = (Up - Um) / (2 * h[j])
    Dg, H = np.where(ok[:, None, None], D, np.nan).reshape(tuple(G) + D.shape[1:]), \
        np.zeros(D.shape + (d,))        # (next to an unusable node: NaN, then 0)
    for j in np.flatnonzero(G > 1):
        H[..., j] = np.nan_to_num(np.gradient(Dg, step[j], axis=j).reshape(D.shape))
    return Grid(lo.astype(float), step, G.astype(np.int64), X, U, D.astype(np.float32),
                (0.5 * (H + np.swapaxes(H, -1, -2))).astype(np.float32), ok.astype(np.int64))


@contextmanager
def threads(workers: int | None):
    """Run the kernels on ``workers`` numba threads (None: all)."""
    old, top = numba.get_num_threads(), numba.config.NUMBA_NUM_THREADS
    new = max(1, min(int(workers or top), top))
    if new == old:          # setting it twice costs more than one pose's EMJM
        yield
        return
    numba.set_num_threads(new)
    try:
        yield
    finally:
        numba.set_num_threads(old)
