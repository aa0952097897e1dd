"""Reach: the shape of W, the joint limits, and which task poses a machine reaches.

- :func:`check_shape`: a cylinder or sphere inscribed in the box of W (``[workspace]
  shape``; ``kinematics.check_workspace`` checks the box, then calls it);
- :func:`check_limits`: every joint within its range (``[limits]``, ``m.limits`` mm / rad).

- :func:`for_emjm`: what ``pe.emjm(..., limits=)`` does with a pose whose joints leave their
  ranges: ``"raise"`` (default), ``"nan"`` (its J is NaN) or ``"ignore"``.

``kinematics.solve_ik`` (``check=True``) calls both, so every analysis built on it refuses
a pose outside W or a joint outside its limits with the joint and value named; the shared
reach test of the commands is :func:`pkmerror.analysis.reach.reach`. ``pe.emjm`` checks the
joint values it evaluates J at (:func:`for_emjm`): a J is never given for a pose the
machine cannot reach as if it could. Imports nothing of the engine above the model
(the kinematics call it). Units: mm, rad.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from pkmerror.errors import InputError, UnreachablePoseError

__all__ = ["inside", "check_shape", "check_limits", "checked", "outside_limits", "for_emjm",
           "limited_joints", "LIMIT_MODES"]

# what pe.emjm does at a pose outside a joint range: refuse it, give NaN, or not look
LIMIT_MODES = ("raise", "nan", "ignore")


def inside(m, X, tol: float = 1e-9) -> np.ndarray:
    """(N,) True where the poses X (N, n_task) lie in the round section of W (a cylinder or
    sphere inscribed in the box, ``[workspace] shape``); all True for a box. The box bounds
    themselves are checked by :func:`pkmerror.core.kinematics.check_workspace`."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    idx = list(getattr(m, "workspace_round", ()))
    if not idx:
        return np.ones(len(X), bool)
    lo, hi = np.asarray(m.workspace_lower)[idx], np.asarray(m.workspace_upper)[idx]
    c, r = (lo + hi) / 2, (hi - lo) / 2
    return np.sum(((X[:, idx] - c) / r) ** 2, axis=1) <= 1.0 + tol


def check_shape(m, X: np.ndarray) -> None:
    """Raise :class:`UnreachablePoseError` naming the first pose (N, n_task) outside the
    cylinder or sphere of W (nothing for a box)."""
    if m.workspace_shape == "box":
        return
    Xf = np.asarray(X, dtype=float).reshape(-1, len(m.task_names))
    out = ~inside(m, Xf)
    if np.any(out):
        i = int(np.flatnonzero(out)[0])
        names = ", ".join(m.task_names[j] for j in m.workspace_round)
        raise UnreachablePoseError(
            f"pose {i} is outside the workspace of {m.name!r}: ({names}) = "
            f"{np.array2string(Xf[i, list(m.workspace_round)], precision=6)} mm is "
            f"outside its {m.workspace_shape} ({int(out.sum())} pose(s) outside)",
            indices=np.flatnonzero(out))


def check_limits(m, X: np.ndarray, q: np.ndarray) -> None:
    """Raise :class:`UnreachablePoseError` naming the first pose, joint and value outside the
    model's joint ranges (``m.limits``); ``indices``: every such pose, ``joint``: the
    joint's name. q (N, n_joints) at the task poses X (N, n_task; None: configurations
    given by their joints, named by index only)."""
    if not m.has_limits:
        return
    if len(q) == 1:         # one pose: Python floats cost less than four array operations
        row = q[0].tolist()
        if all(a <= row[k] <= b for k, a, b in _range_list(m)):
            return
    else:
        j, lo_m, hi_m = _ranges(m)
        if not ((q[:, j] < lo_m) | (q[:, j] > hi_m)).any():   # (the common case, one pass)
            return
    lo, hi = m.limits[:, 0], m.limits[:, 1]
    bad = _outside(m, q)
    i, j = np.argwhere(bad)[0]
    f, unit = (np.degrees, "deg") if m.joint_kinds[j] == "R" else ((lambda v: v), "mm")
    name = m.joint_names[j]
    exc = UnreachablePoseError(
        f"pose {i}{'' if X is None else ' X = ' + np.array2string(X[i], precision=4)} "
        f"is not reachable by {m.name!r}: "
        f"joint {name!r} = {f(q[i, j]):.6g} {unit} is outside its limits [{f(lo[j]):.6g}, "
        f"{f(hi[j]):.6g}] {unit} ({int(bad.any(1).sum())} pose(s) outside a joint limit)",
        limb=name.split(".", 1)[0], indices=np.flatnonzero(bad.any(1)))
    exc.joint = name
    raise exc


def limited_joints(m) -> np.ndarray:
    """The indices of the joints with a ``[limits]`` range."""
    return np.flatnonzero(np.isfinite(np.asarray(m.limits, dtype=float)).any(axis=1))


@lru_cache(maxsize=64)
def _ranges(m):
    """(the joints with limits, their lower and upper ends with a relative 1e-9 margin: a
    stroke end reached exactly is inside), per model."""
    lim = np.asarray(m.limits, dtype=float)
    j = limited_joints(m)
    lo, hi = lim[j, 0], lim[j, 1]
    return j, lo - 1e-9 * (1 + np.abs(lo)), hi + 1e-9 * (1 + np.abs(hi))


@lru_cache(maxsize=64)
def _range_list(m):
    """:func:`_ranges` as (joint, lower, upper) Python tuples (the one-pose check)."""
    j, lo, hi = _ranges(m)
    return tuple(zip(j.tolist(), lo.tolist(), hi.tolist()))


def _outside(m, q: np.ndarray) -> np.ndarray:
    """(N, n_joints) bool: joint values q outside their ranges (:func:`_ranges`)."""
    j, lo, hi = _ranges(m)
    bad, qj = np.zeros(q.shape, bool), q[:, j]
    bad[:, j] = (qj < lo) | (qj > hi)
    return bad


def outside_limits(m, q) -> np.ndarray:
    """(N,) bool: the configurations q (N, n_joints) with some joint outside its range."""
    q = np.asarray(q, dtype=float).reshape(-1, m.n_joints)
    if not m.has_limits:
        return np.zeros(q.shape[0], bool)
    return _outside(m, q).any(1)


def for_emjm(m, X: np.ndarray, q, mode: str = "raise"):
    """The strokes' verdict for ``pe.emjm`` at task poses X (N, n_task) and their joint
    values q (N, n_joints; None when nothing is to be checked): ``"raise"`` raises
    :class:`UnreachablePoseError` naming the first pose, joint and value (as
    :func:`check_limits`); ``"nan"`` returns the (N,) bool of poses whose J is to be NaN;
    ``"ignore"`` returns None, as does a model without ``[limits]``."""
    if mode not in LIMIT_MODES:
        raise InputError(f"limits: unknown mode {mode!r} ({', '.join(LIMIT_MODES)})")
    if mode == "ignore" or not m.has_limits or q is None:
        return None
    if mode == "raise":
        check_limits(m, X, q)
        return None
    bad = outside_limits(m, q)
    return bad if bad.any() else None


def needs_joints(m, mode: str) -> bool:
    """True if ``pe.emjm`` must know the joint values to apply ``mode``."""
    if mode not in LIMIT_MODES:
        raise InputError(f"limits: unknown mode {mode!r} ({', '.join(LIMIT_MODES)})")
    return mode != "ignore" and m.has_limits


def checked(m, sol, check: bool = True):
    """The IK solution ``sol`` after :func:`check_limits` (when ``check``)."""
    if check:
        check_limits(m, sol.X, sol.q)
    return sol
