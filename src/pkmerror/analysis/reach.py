"""The shared reach test: which task poses a machine reaches, and why the others are not.

:func:`reach` is what ``check``, ``analyze``, ``sweep``, ``allocate``, ``plan`` and
``toolpath`` use: inside W (box and shape), every loop closed, every joint within its
limits (:mod:`pkmerror.core.limits`). Units: mm, rad.
"""
from __future__ import annotations

import numpy as np

from pkmerror.core import kinematics as kin
from pkmerror.errors import ConvergenceError, UnreachablePoseError
from pkmerror.core.limits import checked

__all__ = ["reach"]


def _why(exc) -> str:
    """A pose's reason of failure, without counts: what :func:`reach` tallies."""
    joint = getattr(exc, "joint", None)
    if joint:
        return f"joint {joint} outside its limits"
    if isinstance(exc, UnreachablePoseError) and "outside the workspace" in str(exc):
        return "outside the workspace"
    limb = getattr(exc, "limb", None)
    return f"limb {limb} does not close" if limb else type(exc).__name__


def reach(m, X, workers: int | None = None):
    """Which task poses X (N, n_task) the machine reaches: inside W, every loop closed, every
    joint within its limits. Returns (the Configuration of the reached poses, ok (N,) bool,
    why (N,) str: "" where reached, else the reason, e.g. "joint L1.P4 outside its
    limits"). Failing poses are found from the errors' indices; an error without indices
    falls back to one pose at a time."""
    Xf, _ = kin.as_batch(X, len(m.task_names), "X")
    N = Xf.shape[0]
    ok, why = np.ones(N, bool), np.full(N, "", dtype=object)
    todo, cfg = np.arange(N), None
    solve = lambda Y: checked(m, kin.solve(m, Y, workers=workers))
    while todo.size:
        try:
            cfg = solve(Xf[todo])
            break
        except (UnreachablePoseError, ConvergenceError) as exc:
            idx = getattr(exc, "indices", None)
            idx = np.asarray([] if idx is None else idx, dtype=int).reshape(-1)
            if todo.size == 1:
                ok[todo], why[todo], todo = False, _why(exc), todo[:0]
            if idx.size == 0 or todo.size <= 1:
                break
            ok[todo[idx]], why[todo[idx]] = False, _why(exc)
            todo = np.delete(todo, idx)
    if todo.size and cfg is None:          # no indices: one pose at a time
        parts = []
        for i in todo:
            try:
                parts.append(solve(Xf[i:i + 1]))
            except (UnreachablePoseError, ConvergenceError) as exc:
                ok[i], why[i] = False, _why(exc)
        cfg = _join(parts, m) if parts else None
    if cfg is None:
        cfg = kin.Configuration(Xf[:0], np.empty((0, 4, 4)), np.empty((0, m.n_joints)),
                                np.empty(0), m.actuated)
    return cfg, ok, why


def _join(parts, m):
    return kin.Configuration(*(np.concatenate([getattr(p, k) for p in parts])
                           for k in ("X", "T_ee", "q", "residual")), m.actuated)
