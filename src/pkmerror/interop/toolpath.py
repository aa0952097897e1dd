"""Accuracy along a toolpath: a G-code subset or a CSV of poses, point by point.

Reading (:func:`read_blocks`, a generator: the program is never held whole)
    G0/G1 (G00/G01) moves with X Y Z A B C words, G90 (absolute) / G91 (incremental),
    G20 (inch) / G21 (mm), comments ``( ... )`` and ``; ...``, line numbers ``N..``,
    ``%`` lines. F, S, T and M words are accepted and ignored (they do not move the
    tool). Any other word (G2 arcs, G54 offsets, Q...) is refused, naming the line.
    The axis words map by the model's task names: X Y Z -> x y z (mm, plus ``origin``),
    A -> alpha, B -> beta, C -> gamma (deg). A word whose coordinate the model lacks is
    refused; so is a move before every task coordinate has a value. Coordinates are
    modal: a word left out keeps its last value.
    A CSV of poses (``.csv``) has a header of task names (``x,y,z,alpha,beta``; angles in
    deg) or axis letters (``X,Y,Z,A,B``), one pose a row.
    Along a G1 move (``step`` > 0, mm): points every ``step`` mm of the programmed X Y Z
    and every ANGLE_STEP_DEG of A B C, all coordinates interpolated linearly between the
    block's start and end as the NC control does for G1; each point keeps its block's
    line and its fraction ``along`` it (1 at the block's end). G0 moves (rapids, not
    cutting) and CSV rows give their end pose only.
Computing (:func:`evaluate_chunk`, per block of poses)
    reach (W, loops, joint limits: ``reach.reach``; an unreachable block is refused
    with its line), the condition number of J_x, the tightest joint-limit margin, and at
    the tool point (:mod:`pkmerror.core.toolpoint`) either
    - under tolerances t (uniform in +-t_j): the linear rms ``rms_i = sqrt(sum_j
      (J_ij t_j)^2 / 3)`` of each dp component, ``dp_rms = sqrt(sum_i rms_i^2)``, and the
      99.7 % bound ``z_{1-0.003/2} dp_rms`` (the law of ``pkmerror allocate``); the
      dominant errors by their share of E|dp|^2; or
    - given errors g (an error file, a calibration): the exact deviation of the tool
      point from exact FK with g, driven by the nominal actuators; the dominant errors by
      |J_j g_j|.
Units: mm, rad inside; the CSV shows angles in deg.
"""
from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from pkmerror.core import errormodel, kinematics, toolpoint
from pkmerror.errors import InputError, PkmError
from pkmerror.analysis.reach import reach
from pkmerror.analysis.workspace import AXIS_LETTERS, pose_rows

__all__ = ["read_blocks", "axis_map", "evaluate_chunk", "Block", "BOUND_CONFIDENCE",
           "TOP", "STEP_MM", "ANGLE_STEP_DEG"]

#: default spacing of the points along a G1 move (``pkmerror toolpath --step``), mm
STEP_MM = 5.0
#: along a G1 move, the angles change by at most this between two points, deg
ANGLE_STEP_DEG = 1.0
#: points along one move at most (a tiny --step on a long move is refused, not run for days)
MAX_POINTS_PER_BLOCK = 10_000_000

#: the tool-point bound under tolerances holds with this probability (per point)
BOUND_CONFIDENCE = 0.997
#: dominant errors listed per point
TOP = 3
_LETTER = AXIS_LETTERS           # G-code axis words -> task coordinates
_IGNORED = set("FSTM")
_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")


@dataclass
class Block:
    """One point of a move: its line number (1-based, in the file), the pose X (n_task,),
    mm / rad, its block number (the N word, -1 without one), and where it lies along the
    move: ``along`` in (0, 1], 1 at the block's end pose ``end`` (None at the end itself)."""
    line: int
    X: np.ndarray
    n: int = -1
    along: float = 1.0
    end: np.ndarray | None = None


def axis_map(m) -> dict[str, int]:
    """Axis letter -> task-coordinate index, from the model's task names."""
    return {L: m.task_names.index(n) for L, n in _LETTER.items() if n in m.task_names}


def _strip(text: str) -> str:
    """The line without its comments, read left to right: ``( ... )`` (a ``;`` inside is
    part of it) and ``;`` to the end of the line. An unclosed ``(`` is kept, to be refused."""
    out, depth = [], False
    for i, ch in enumerate(text):
        if depth:
            depth = ch != ")"
            continue
        if ch == ";":
            break
        if ch == "(" and ")" in text[i:]:
            depth = True
            out.append(" ")
            continue
        out.append(ch)
    return "".join(out)


def _words(line: str, ln: int, where: str) -> list[tuple[str, float]]:
    body = _strip(line).strip()
    if "(" in body or ")" in body:
        raise InputError(f"{where}: line {ln}: unclosed comment")
    words, pos = [], 0
    for mt in _WORD.finditer(body):
        if body[pos:mt.start()].strip():
            raise InputError(f"{where}: line {ln}: cannot read {body[pos:mt.start()].strip()!r}")
        words.append((mt.group(1).upper(), float(mt.group(2))))
        pos = mt.end()
    if body[pos:].strip():
        raise InputError(f"{where}: line {ln}: cannot read {body[pos:].strip()!r}")
    return words


class _State:
    """The modal state of a program: motion mode, absolute or incremental, units, pose."""

    def __init__(self, m, origin):
        self.m, self.amap = m, axis_map(m)
        self.pose = np.full(len(m.task_names), np.nan)
        self.origin = np.zeros(len(m.task_names))
        for L, v in zip("XYZ", origin):
            if L in self.amap:
                self.origin[self.amap[L]] = v
        self.absolute, self.scale, self.motion = True, 1.0, None

    def g_word(self, v: float, ln: int, where: str) -> None:
        code = {0: "move", 1: "move", 90: "abs", 91: "inc", 20: "inch", 21: "mm"}.get(v)
        if code is None or v != int(v):
            raise InputError(f"{where}: line {ln}: unsupported word G{v:g} (G0, G1, G90, G91, "
                             f"G20, G21)")
        if code == "move":
            self.motion = int(v)
        elif code in ("abs", "inc"):
            self.absolute = code == "abs"
        else:
            self.scale = 25.4 if code == "inch" else 1.0

    def axis(self, L: str, v: float, ln: int, where: str) -> None:
        if L not in self.amap:
            raise InputError(f"{where}: line {ln}: axis {L} ({_LETTER[L]}) is not a task "
                             f"coordinate of {self.m.name!r} ({', '.join(self.m.task_names)})")
        j = self.amap[L]
        val = np.radians(v) if L in "ABC" else v * self.scale
        if self.absolute:
            self.pose[j] = val + (self.origin[j] if L in "XYZ" else 0.0)
        elif np.isnan(self.pose[j]):
            raise InputError(f"{where}: line {ln}: incremental {L} before any absolute value")
        else:
            self.pose[j] += val


def _segments(m, a: np.ndarray, b: np.ndarray, step: float) -> int:
    """Number of pieces of the G1 move a -> b: its X Y Z length over ``step`` mm and its
    largest angle change over ANGLE_STEP_DEG, rounded up (at least 1)."""
    ang = np.array(m.task_kinds) == "angle"
    d_len = float(np.linalg.norm((b - a)[~ang]))
    d_ang = float(np.max(np.abs(b - a)[ang], initial=0.0))
    k = max(math.ceil(d_len / step - 1e-9), math.ceil(np.degrees(d_ang) / ANGLE_STEP_DEG - 1e-9))
    return max(k, 1)


def _gcode_blocks(lines, m, origin, where: str, step: float = 0.0) -> Iterator[Block]:
    st, start = _State(m, origin), None
    for ln, line in enumerate(lines, 1):
        if line.strip().startswith("%"):
            continue
        words = _words(line, ln, where)
        moved, nword = False, -1
        for L, v in words:
            if L == "N":
                nword = int(v)
                continue
            if L in _IGNORED:
                continue
            if L == "G":
                st.g_word(v, ln, where)
            elif L in _LETTER:
                st.axis(L, v, ln, where)
                moved = True
            else:
                raise InputError(f"{where}: line {ln}: unknown word {L}{v:g}")
        if not moved:
            continue
        if st.motion is None:
            raise InputError(f"{where}: line {ln}: an axis word without G0 or G1")
        missing = [m.task_names[j] for j in np.flatnonzero(np.isnan(st.pose))]
        if missing:
            letters = [k for k, n in _LETTER.items() if n in missing]
            raise InputError(f"{where}: line {ln}: missing axis {', '.join(letters)} "
                             f"({', '.join(missing)}): no value given yet")
        end = st.pose.copy()
        if step > 0 and st.motion == 1 and start is not None:
            k = _segments(m, start, end, step)
            if k > MAX_POINTS_PER_BLOCK:
                raise InputError(f"{where}: line {ln}: the move needs {k:.3g} points at "
                                 f"--step {step:g} mm (at most {MAX_POINTS_PER_BLOCK:,} a "
                                 f"block); give a larger --step")
            for i in range(1, k):                 # the points inside the move, in order
                yield Block(ln, start + (i / k) * (end - start), nword, i / k, end)
        yield Block(ln, end, nword)
        start = end


def _csv_blocks(lines, m, origin, where: str) -> Iterator[Block]:
    off = np.zeros(len(m.task_names))          # the origin on the coordinates x, y, z
    for L, v in zip("XYZ", origin):
        if _LETTER[L] in m.task_names:
            off[m.task_names.index(_LETTER[L])] = v
    for ln, X in pose_rows(m, csv.reader(lines), where, line="line"):
        yield Block(ln, X + off)


def read_blocks(path, m, origin=(0.0, 0.0, 0.0), step: float | None = None) -> Iterator[Block]:
    """The moves of a program (G-code, or ``.csv`` of poses) as :class:`Block`s, lazily.

    ``origin`` (3,), mm: the program zero in the machine's task frame, added to X Y Z.
    ``step`` (mm; None or 0: the block ends only): points along each G1 move every
    ``step`` mm and ANGLE_STEP_DEG (see the module's docstring), before its end.
    Raises InputError naming the line of an unknown word or a missing axis."""
    path = Path(path)
    where = f"PROGRAM {str(path)!r}"
    try:
        f = open(path, newline="" if path.suffix.lower() == ".csv" else None)
    except OSError as exc:
        raise InputError(f"{where}: cannot read: {exc.strerror or exc}") from None
    step = 0.0 if step is None else float(step)
    if not (math.isfinite(step) and step >= 0):
        raise InputError(f"--step: expected a spacing >= 0 mm, got {step:g}")
    with f:
        csv_file = path.suffix.lower() == ".csv"
        try:
            if csv_file:
                yield from _csv_blocks(f, m, np.asarray(origin, float), where)
            else:
                yield from _gcode_blocks(f, m, np.asarray(origin, float), where, step)
        except UnicodeDecodeError:
            raise InputError(f"{where}: not a text file") from None


def _pose_text(m, x) -> str:
    return ", ".join(f"{n}={np.degrees(v) if k == 'angle' else v:.6g}"
                     for n, k, v in zip(m.task_names, m.task_kinds, x))


def _unreachable(m, lines, X, why, ok, along=None, ends=None) -> InputError:
    """The refusal of the first unreachable point: its block (by the end pose) and, for a
    point inside a G1 move, how far along it."""
    i = int(np.flatnonzero(~ok)[0])
    inside = along is not None and along[i] < 1.0
    at = (f" at {along[i]:.0%} along it ({_pose_text(m, X[i])})" if inside else "")
    return InputError(f"line {lines[i]}: unreachable block "
                      f"({_pose_text(m, ends[i] if inside else X[i])}): {why[i]}{at} "
                      f"({int((~ok).sum())} such point(s) in this chunk)")


def _limit_margin(m, q):
    """(margin (N,): the tightest joint's distance to its nearer limit as a fraction of its
    range, joint index (N,)); NaN / -1 when no joint has a finite range."""
    fin = np.isfinite(m.limits).all(axis=1)
    if not fin.any():
        return np.full(len(q), np.nan), np.full(len(q), -1)
    lo, hi = m.limits[fin, 0], m.limits[fin, 1]
    frac = np.minimum(q[:, fin] - lo, hi - q[:, fin]) / (hi - lo)
    j = np.argmin(frac, axis=1)
    return frac[np.arange(len(q)), j], np.flatnonzero(fin)[j]


def _top(share: np.ndarray, k: int = TOP):
    """Indices (N, k) of the largest entries of each row, largest first."""
    k = min(k, share.shape[1])
    idx = np.argpartition(-share, k - 1, axis=1)[:, :k]
    order = np.argsort(-np.take_along_axis(share, idx, 1), axis=1)
    return np.take_along_axis(idx, order, 1)


def evaluate_chunk(m, X, lines, r_tool, tolerances=None, errors=None, along=None,
                   ends=None) -> dict:
    """Everything the CSV holds for a chunk of poses X (N, n_task) at lines (N,); ``along``
    (N,) and ``ends`` (N, n_task): where each point lies on its move (:class:`Block`), for
    the refusal of an unreachable one.

    Exactly one of ``tolerances`` (n,) (mm / rad, uniform in +-t) or ``errors`` (n,) (mm /
    rad). Returns arrays: cond, margin, margin_joint, point (N, 3) (the tool point, base
    frame, mm), then ``dp_rms``, ``dp_bound``,
    ``dp_rms_xyz`` (N, 3) (tolerances) or ``dp``, ``dp_xyz`` (N, 3), ``dth`` (errors), and
    ``top`` (N, TOP) error indices with ``top_value`` (N, TOP): shares of E|dp|^2, or
    |J_j g_j| in mm. Raises InputError naming the line of an unreachable block."""
    from pkmerror.tolerancing.allocation import quantile_factor
    ik, ok, why = reach(m, X)
    if not ok.all():
        raise _unreachable(m, lines, X, why, ok, along, ends)
    J, cond = errormodel.emjm(m, X, ik=ik, on_singular="flag", return_cond=True)
    if not np.all(cond < errormodel.SINGULAR_COND):
        i = int(np.flatnonzero(~(cond < errormodel.SINGULAR_COND))[0])
        at = "" if along is None or along[i] >= 1.0 else f" ({along[i]:.0%} along the block)"
        raise InputError(f"line {lines[i]}: J_x is singular there{at} (condition number "
                         f"{cond[i]:.3g}); the error model does not hold")
    Jt = toolpoint.shift(J, ik.T_ee, r_tool, axis=-2)
    margin, mj = _limit_margin(m, ik.q)
    out = {"cond": cond, "margin": margin, "margin_joint": mj,
           "point": ik.T_ee[:, :3, :3] @ np.asarray(r_tool, float) + ik.T_ee[:, :3, 3]}
    if errors is None:
        c = (Jt[:, :3] * tolerances) ** 2 / 3.0                 # (N, 3, n) variance terms
        var = c.sum(axis=2)
        out["dp_rms_xyz"] = np.sqrt(var)
        out["dp_rms"] = np.sqrt(var.sum(axis=1))
        out["dp_bound"] = quantile_factor(1 - BOUND_CONFIDENCE) * out["dp_rms"]
        share = c.sum(axis=1) / np.maximum(var.sum(axis=1), 1e-300)[:, None]
    else:
        dX = kinematics.pose_error(m, X, errors, ik=ik)
        d = toolpoint.shift(dX, ik.T_ee, r_tool)
        out["dp_xyz"], out["dth"] = d[:, :3], np.linalg.norm(d[:, 3:], axis=1)
        out["dp"] = np.linalg.norm(d[:, :3], axis=1)
        share = np.linalg.norm(Jt[:, :3] * errors, axis=1)       # (N, n) mm
    out["top"] = _top(share)
    out["top_value"] = np.take_along_axis(share, out["top"], 1)
    return out
