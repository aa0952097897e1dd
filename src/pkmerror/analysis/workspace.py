"""Workspace samplers: poses X (n, n_task) inside the task-space box of a model.

The box is ``m.workspace_lower <= X <= m.workspace_upper`` in the model's task units
(mm for lengths, rad for angles). Every sampler is deterministic for a given ``seed``.

Example::

    >>> X = sample(m, 512)                       # scrambled Sobol, seed 0
    >>> X = sample(m, 3, method="grid")          # 3 points per axis: 3**n_task poses
"""
from __future__ import annotations

import numbers
import warnings

import numpy as np

from pkmerror.errors import InputError
from pkmerror.core.limits import inside  # noqa: F401  (the round section of W; public here too)

METHODS = ("sobol", "random", "grid")

# A grid grows as n**n_task; refuse sizes that would exhaust memory instead of thrashing.
MAX_GRID_POSES = 10_000_000


def box(m) -> tuple[np.ndarray, np.ndarray]:
    """Validated workspace bounds ``(lower, upper)`` of model ``m`` (mm / rad), shape (n_task,).

    Raises InputError naming the task coordinate whose interval is empty, reversed or
    not finite.
    """
    names = tuple(m.task_names)
    lower = np.asarray(m.workspace_lower, dtype=float).reshape(-1)
    upper = np.asarray(m.workspace_upper, dtype=float).reshape(-1)
    if lower.shape != upper.shape or lower.size != len(names):
        raise InputError(
            f"workspace bounds of model {getattr(m, 'name', '?')!r} have shapes "
            f"{lower.shape} and {upper.shape}; expected ({len(names)},) for task "
            f"coordinates {names}"
        )
    if lower.size == 0:
        raise InputError("the model has no task coordinates; the workspace is empty")
    for name, lo, hi in zip(names, lower, upper):
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise InputError(f"workspace bound of coordinate {name!r} is not finite: [{lo}, {hi}]")
        if not lo < hi:
            raise InputError(
                f"empty workspace: coordinate {name!r} has lower bound {lo} >= upper bound {hi}"
            )
    return lower, upper


def _unit_points(m, n, method, seed, d):
    """n points of [0, 1)^d by ``method`` (sobol / random)."""
    if method == "random":
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc
    sobol = qmc.Sobol(d=d, scramble=True, seed=seed)
    if n & (n - 1) == 0:
        return sobol.random_base2(int(n).bit_length() - 1)
    # A non power of two loses Sobol's balance property; scipy warns about it on every
    # call. The caller chose n, so say it once in the docs, not per call.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*balance properties.*")
        return sobol.random(n)


def _check_count(n, what: str) -> int:
    # bool is an Integral; reject it so sample(m, True) is not silently one pose.
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        raise InputError(f"{what} must be an integer >= 1, got {n!r}")
    if n < 1:
        raise InputError(f"{what} must be >= 1, got {n}")
    return int(n)


def sample(m, n: int, method: str = "sobol", seed: int = 0) -> np.ndarray:
    """Sample poses in the workspace box of model ``m``.

    Parameters
    ----------
    m : model
        Anything with ``task_names``, ``workspace_lower`` and ``workspace_upper``.
    n : int
        For ``"sobol"`` and ``"random"``: the number of poses. For ``"grid"``: the number
        of points **per task axis** (endpoints included), giving ``n**n_task`` poses;
        ``n == 1`` gives the centre of the box.
    method : {"sobol", "random", "grid"}
        ``"sobol"``: scrambled Sobol points (``scipy.stats.qmc.Sobol``), the default because
        its workspace means converge faster than i.i.d. sampling; ``"random"``: i.i.d.
        uniform (``numpy.random.default_rng``); ``"grid"``: a full tensor grid, the first
        task coordinate varying slowest.
    seed : int
        Seed of the scrambling / generator. Ignored by ``"grid"``.

    Returns
    -------
    ndarray (N, n_task)
        Poses in task units (mm, rad), every row inside ``[lower, upper]``.
    """
    n = _check_count(n, "n")
    if method not in METHODS:
        raise InputError(f"unknown sampling method {method!r}; expected one of {METHODS}")
    lower, upper = box(m)
    d = lower.size

    if method == "grid" and getattr(m, "workspace_shape", "box") != "box":
        raise InputError(f"method='grid' samples a box; the workspace of "
                         f"{getattr(m, 'name', '?')!r} is a {m.workspace_shape}: use 'sobol'")
    if method == "grid":
        if n ** d > MAX_GRID_POSES:
            raise InputError(
                f"a grid of {n} points per axis over {d} task coordinates has {n ** d} poses "
                f"(> {MAX_GRID_POSES}); use method='sobol' or fewer points per axis"
            )
        if n == 1:
            return ((lower + upper) / 2.0)[None, :]
        axes = [np.linspace(lo, hi, n) for lo, hi in zip(lower, upper)]
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([g.reshape(-1) for g in mesh], axis=-1)

    if getattr(m, "workspace_shape", "box") == "box":
        # qmc points lie in [0, 1); the affine map keeps them strictly inside the upper bound.
        return lower + _unit_points(m, n, method, seed, d) * (upper - lower)
    # a cylinder or sphere: the first n points of a larger sequence that fall inside it
    k = n
    while True:
        k *= 2
        X = lower + _unit_points(m, k, method, seed, d) * (upper - lower)
        X = X[inside(m, X)]
        if len(X) >= n:
            return X[:n]


#: CSV header letters of the task coordinates (as G-code axis words)
AXIS_LETTERS = {"X": "x", "Y": "y", "Z": "z", "A": "alpha", "B": "beta", "C": "gamma"}


def pose_rows(m, rows, where: str, line: str = "row"):
    """Task poses X (n_task,) (mm / rad) from CSV ``rows`` (lists of cells), lazily, as
    (line number, X): the first row is a header of task names or axis letters, the cells
    are mm and deg; blank and ``#`` rows are skipped. InputError names ``where``, the
    ``line`` number and the column of a missing column or a bad number."""
    header, cols = None, None
    for ln, row in enumerate(rows, 1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [h.strip() for h in row]
            names = [AXIS_LETTERS.get(h, h) for h in header]
            missing = [n for n in m.task_names if n not in names]
            if missing:
                raise InputError(f"{where}: {line} {ln}: missing column(s) "
                                 f"{', '.join(missing)} (header {', '.join(header)}; task "
                                 f"coordinates {', '.join(m.task_names)})")
            cols = [names.index(n) for n in m.task_names]
            continue
        X = np.empty(len(m.task_names))
        for j, (c, k) in enumerate(zip(cols, m.task_kinds)):
            try:
                v = float(row[c])
            except (ValueError, IndexError):
                raise InputError(f"{where}: {line} {ln}, column {header[c]!r}: not a number: "
                                 f"{row[c] if c < len(row) else ''!r}") from None
            if not np.isfinite(v):
                raise InputError(f"{where}: {line} {ln}, column {header[c]!r}: not finite")
            X[j] = np.radians(v) if k == "angle" else v
        yield ln, X


def read_poses(m, path, option: str = "--poses") -> np.ndarray:
    """A workspace given as a list of poses: a CSV file with a header of task names
    (``x,y,z,alpha,beta``) or axis letters (``X,Y,Z,A,B``: A alpha, B beta, C gamma), one
    pose a row, mm and deg; ``#`` lines are comments. Returns X (N, n_task), mm / rad.
    InputError names the file and row of a missing column or a bad number."""
    import csv
    from pathlib import Path
    where = f"{option} {str(path)!r}"
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{where}: cannot read: {getattr(exc, 'strerror', None) or exc}") \
            from None
    rows = [X for _, X in pose_rows(m, csv.reader(text.splitlines()), where)]
    if not rows:
        raise InputError(f"{where}: no poses in the file")
    return np.array(rows)
