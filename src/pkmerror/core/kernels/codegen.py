"""A kernel generated per model (issue 19): the model's EMJM as straight-line numba source.

``plan(m)`` reads the limbs' joint structure (never the machine's name) and either returns
one :class:`Leg` per limb or raises :class:`NotCovered` with the reason. Covered today:
machines of six limbs that are each a **point-constraint leg** (``R^2 P R^3`` or ``R^3 P
R^3`` from the base: a U or S whose axes meet at a point A, an actuated prismatic joint
along A-B, three concurrent revolute axes at B (a spherical pair) closing on an EE frame;
U-P-S and S-P-S legs), no free task coordinate. Such a leg constrains the EE only through
its S centre B = p + R b: its one wrench is the unit force u = (B - A) / |B - A| along the
leg, W = (u, (B - O') x u), reciprocal to all five passive twists, so neither the IK nor
the passive joints are needed for J (docs/method.md, section 1, step 4):

    J_x row i = W_i,   J_g[i, k] = -ee s_k (W_i o E_k),   J = J_x^-1 J_g

with E_k the unit twist of error slot k, s_k its path and slot sign, ee the closure's EE
sign. W o E is folded at generation for every slot whose twist is known without the
passive joints: slots on the base-side frames before the first revolute motion (W o E =
u . c, c constant), on the EE-side frames (ru . c, ru = R^T u), rotations about axes
through A or B (0) and translations along the leg (+-1). Others (e.g. translations inside
the S, the complete error set) are not covered: those models run their general kernel
(:mod:`.general`) alone.

``source(m)`` is the generated module (printed by ``pkmerror kernel MODEL``); ``load(m)``
writes it once to a per-user cache folder keyed by ``Model.fingerprint`` and
:data:`VERSION` and imports it, so numba's ``cache=True`` keeps its machine code beside
it. Units mm, rad.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from pkmerror.core.model import BASE, EE, MOTIONS, Model
from pkmerror.core.kernels.emit import (Code as _Code, entry as _entry, mul as _mul, neg as _neg,
                                       num as _num, runtime_digest, term as _term,
                                       total as _sum)

VERSION = 4             # of the generators (this, general): part of the cache key
_AXIS_TOL = 1e-12       # perpendicular / concurrent / along the leg, to this


_HOME = None            # m -> home joint values; kinematics registers it (no import back up)


def register_home(fn) -> None:
    """Set the function giving a model's home joint values (the leg lengths' sign)."""
    global _HOME
    _HOME = fn


class NotCovered(Exception):
    """The model's joint structure is outside what the generator reduces (the reason)."""


@dataclass
class Leg:
    """One point-constraint leg: base centre A (base axes, mm), S centre b (EE axes, mm),
    its closure's EE sign, and per error column the terms of -ee s (W o E):
    (column, factor, kind, vector): kind "u" (u . vector), "ru" (R^T u . vector), "one"."""
    limb: str
    shape: str
    A: np.ndarray
    b: np.ndarray
    ee: int
    terms: list = field(default_factory=list)
    ik: dict | None = None          # the closed-form IK's constants (U-P-S), else None
    along: list = field(default_factory=list)   # (error column, +-1): leg length offsets
    fk_ok: bool = True              # no slot turns the U or S (exact FK generated)


def _perp(a, b) -> bool:
    return abs(float(np.dot(a, b))) <= _AXIS_TOL


def _chain(m: Model, end: int) -> list[int]:
    """Elements from the root (base or EE) to ``end``."""
    path = [end]
    while m.elements[path[-1]].parent >= 0:
        path.append(m.elements[path[-1]].parent)
    return path[::-1]


def _root(m: Model, e: int) -> int:
    return m.elements[_chain(m, e)[0]].parent


def _leg(m: Model, li: int, q_home) -> Leg:
    """The leg of limb ``li``, or NotCovered."""
    limb = m.limbs[li]
    where = f"limb {limb.name!r}"
    if len(limb.closures) != 1:
        raise NotCovered(f"{where} has {len(limb.closures)} closures (one is reduced)")
    a, b = limb.closures[0]
    if {_root(m, a), _root(m, b)} != {BASE, EE}:
        raise NotCovered(f"{where} does not close from the base onto the EE")
    # the closure twist(a) - twist(b) = 0 (kernels.closure_terms): EE sign -1 when a is
    # on the base side; a's path counts +, b's -, each slot times its own sign
    base_end, ee_end = (a, b) if _root(m, a) == BASE else (b, a)
    ee = -1 if base_end == a else 1
    sign = {(e, k): (1.0 if end == a else -1.0) * s.sign
            for end in (a, b) for e in _chain(m, end)
            for k, s in enumerate(m.elements[e].slots)}
    leg = Leg(limb.name, "", np.zeros(3), np.zeros(3), ee)
    kinds, axes = _base_side(m, _chain(m, base_end), sign, leg, where, q_home)
    leg.shape = "".join(kinds)
    _check_shape(kinds, axes, where)
    _ee_side(m, _chain(m, ee_end), sign, leg, where)
    leg.ik = _ik_consts(m, leg, base_end, ee_end, q_home)
    return leg


def _check_shape(kinds, axes, where):
    """R^2 P R^3 (U-P-S) or R^3 P R^3 (S-P-S), U / S axes reaching every direction."""
    if kinds not in (list("RRPRRR"), list("RRRPRRR")):
        raise NotCovered(f"{where}: joints {''.join(kinds)} from the base are not a U-P-S "
                         f"or S-P-S leg")
    k = kinds.index("P")
    prox, d, dist = axes[:k], axes[k], axes[k + 1:]
    ok = all(_perp(x, y) for x, y in zip(prox, prox[1:])) and (k == 3 or _perp(prox[1], d))
    ok = ok and all(_perp(x, y) for x, y in zip(dist, dist[1:]))
    if not ok:
        raise NotCovered(f"{where}: the U / S axes are not perpendicular in turn (not every "
                         f"leg direction or platform orientation is reachable)")


def _base_side(m, path, sign, leg, where, q_home):
    """Walk the base chain: A, the joint kinds and axes (in one frame at zero joint
    values: angles between consecutive axes do not depend on them), and the slot terms.
    Stages: "const" (frames fixed in the base, up to the first revolute motion), "A"
    (frames at A, up to the prismatic motion), "B0" (at B, axes fixed to the leg: Rl from
    the prismatic joint's frame, up to the first motion of the S), "B" (inside the S)."""
    T, Rz, Rl, d = np.eye(4), np.eye(3), np.eye(3), None
    kinds, axes, stage = [], [], "const"
    for e in path:
        el = m.elements[e]
        P = el.placement
        if stage == "const":
            T = T @ P
        elif np.linalg.norm(P[:3, 3]) > _AXIS_TOL:
            raise NotCovered(f"{where}: element {el.name!r} is offset from the joint "
                             f"centre (its axes do not meet at one point)")
        else:
            Rz, Rl = Rz @ P[:3, :3], Rl @ P[:3, :3]
        if el.kind == "P":
            d, Rl = el.axis, np.eye(3)       # the leg's direction, in this frame
        for k, s in enumerate(el.slots):
            _slot_term(el, s, stage, T, Rl, d, sign.get((e, k)), leg, where)
        if el.kind == "fixed":
            continue
        if el.kind == "P":
            if not el.actuated or stage != "A" or q_home[el.joint] <= 0:
                raise NotCovered(f"{where}: prismatic joint {el.name!r} is not an actuated "
                                 f"leg between the two centres at a positive length")
            stage = "B0"
        elif el.actuated:
            raise NotCovered(f"{where}: revolute joint {el.name!r} is actuated")
        kinds.append(el.kind)
        axes.append(Rz @ el.axis)
        if stage == "const":
            leg.A, stage = T[:3, 3].copy(), "A"
        elif stage == "B0" and el.kind == "R":
            stage = "B"
    return kinds, axes


def _slot_term(el, s, stage, T, Rl, d, sg, leg, where):
    """The term of one error slot acting in its element's frame before the element's own
    motion: T (stage "const"), or a frame at A / B (Rl d: the leg in it, if known)."""
    if sg is None:
        return                      # not on the closure path: no effect on the EE
    f = -leg.ee * sg
    if stage == "const":            # u . R_f e_k; a rotation: u . (a_f x (A - p_f))
        leg.terms.append((s.error, f, "u", T[:3, s.motion].copy()) if s.motion < 3 else
                         (s.error, f, "u_rot", (T[:3, s.motion - 3].copy(), T[:3, 3].copy())))
        return
    if s.motion >= 3:               # a rotation about an axis through A or B
        leg.fk_ok = False           # (it turns the U or S: exact FK not generated)
        return
    along = float(np.dot(Rl[:, s.motion], d)) if d is not None and stage != "B" else 0.0
    if abs(abs(along) - 1.0) <= _AXIS_TOL:          # along the leg: W o E = +-1
        leg.terms.append((s.error, f * np.sign(along), "one", None))
        leg.along.append((s.error, float(np.sign(along) * s.sign)))
        return
    raise NotCovered(f"{where}: error slot {MOTIONS[s.motion]} of {el.name!r} moves a joint "
                     f"centre across the leg (its twist needs the passive joints)")


def _ee_side(m, path, sign, leg, where):
    """The EE chain (fixed frames only): b and the slot terms in EE axes."""
    T = np.eye(4)
    for e in path:
        el = m.elements[e]
        if el.kind != "fixed":
            raise NotCovered(f"{where}: joint {el.name!r} sits on the EE side of the closure")
        T = T @ el.placement
        for k, s in enumerate(el.slots):
            sg = sign.get((e, k))
            if sg is not None:
                leg.terms.append((s.error, -leg.ee * sg, "ru_pre", (s.motion, T.copy())))
    leg.b = T[:3, 3].copy()
    # with b known: rotations about EE axes through p_c: W o E = ru . (a_c x (b - p_c))
    done = []
    for col, f, kind, v in leg.terms:
        if kind == "ru_pre":
            mo, Tc = v
            v = Tc[:3, mo].copy() if mo < 3 else np.cross(Tc[:3, mo - 3], leg.b - Tc[:3, 3])
            kind = "ru"
        elif kind == "u_rot":       # base side: u . (a_f x (A - p_f))
            v, kind = np.cross(v[0], leg.A - v[1]), "u"
        done.append((col, f, kind, v))
    leg.terms = done


def _rots(els) -> np.ndarray:
    """The product of the placement rotations of ``els``."""
    Rm = np.eye(3)
    for el in els:
        Rm = Rm @ el.placement[:3, :3]
    return Rm


def _ik_consts(m: Model, leg: Leg, base_end: int, ee_end: int, q_home) -> dict | None:
    """The constants of a U-P-S leg's closed-form IK (runtime.leg_ik), None for an S-P-S
    (its idle spin about the leg has no unique value). Branches: those of home."""
    from pkmerror.core.screw import rot_axis
    els = [m.elements[e] for e in _chain(m, base_end)]
    js = [i for i, el in enumerate(els) if el.kind != "fixed"]
    if len(js) != 6:
        return None
    RF = _rots(els[:js[0] + 1])
    a1, a2, d = (els[j].axis for j in js[:3])
    Q12, Q2P = _rots(els[js[0] + 1:js[1] + 1]), _rots(els[js[1] + 1:js[2] + 1])
    QPS = Q2P @ _rots(els[js[2] + 1:js[3] + 1])
    Q1, Q2, Q3 = (_rots(els[i + 1:k]) for i, k in ((js[3], js[4] + 1), (js[4], js[5] + 1),
                                                 (js[5], len(els))))
    b2, w = Q12 @ a2, Q12 @ Q2P @ d
    e1, e2, e3 = els[js[3]].axis, Q1 @ els[js[4]].axis, Q1 @ Q2 @ els[js[5]].axis
    CA = np.vstack([_rots([m.elements[e] for e in _chain(m, ee_end)]) @ (Q1 @ Q2 @ Q3).T,
                    leg.b[None]])
    home = np.array([q_home[els[j].joint] for j in js])
    delta = float(np.arctan2(e1 @ np.cross(e2, e3), e1 @ e3))
    z = rot_axis(b2, home[1]) @ w
    wrap = (home[4] - delta + np.pi) % (2 * np.pi) - np.pi
    chain = lambda es: [(el.placement, [(sl.motion, sl.sign, sl.error) for sl in el.slots])
                        for el in es]
    return dict(const=chain(els[:js[0] + 1]), ee_chain=chain(m.elements[e] for e in
                                                              _chain(m, ee_end)),
                QT=(Q1 @ Q2 @ Q3).T, act=list(m.actuated).index(els[js[2]].joint),
                A=leg.A, RF=RF, a1=a1, b2=b2, w=w, Q12=Q12, a2=a2, QPS=QPS, CA=CA, e1=e1,
                e2=e2, e3=e3, delta=delta, bu=1.0 if z @ np.cross(a1, b2) >= 0 else -1.0,
                bs=1.0 if wrap >= 0 else -1.0, home=home,
                idx=np.array([els[j].joint for j in js], dtype=np.int64))


def plan(m: Model, q_home=None) -> list[Leg]:
    """The legs of a covered model, or NotCovered naming the first reason."""
    if m.free_names:
        raise NotCovered(f"model {m.name!r} has free task coordinates "
                         f"({', '.join(m.free_names)}): not reduced yet")
    if len(m.limbs) != 6 or m.n_actuators != 6 or len(m.task_names) != 6:
        raise NotCovered(f"model {m.name!r}: {len(m.limbs)} limbs, {m.n_actuators} actuators, "
                         f"{len(m.task_names)} task coordinates (six of each are reduced)")
    if q_home is None:
        if _HOME is None:
            raise NotCovered("the home configuration is unknown (pkmerror.core.kinematics "
                             "registers it)")
        q_home = _HOME(m)
    return [_leg(m, li, q_home) for li in range(len(m.limbs))]


# --------------------------------------------------------------------------- the source
def _pose_code(m: Model, code: _Code):
    """R (3 x 3) and p (3) of the task pose x, the pose spec unrolled; entries are floats
    or names."""
    R = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    p = [0.0, 0.0, 0.0]
    for step, (mi, arg) in enumerate(m.pose_spec):
        val = f"x[{m.task_names.index(arg)}]" if isinstance(arg, str) else float(arg)
        if mi < 3:
            p = [code.let(f"p{r}_{step}", _sum([_term(p[r]), _mul(R[r][mi], val)]))
                 for r in range(3)]
            continue
        k = mi - 3
        i, j = (k + 1) % 3, (k + 2) % 3
        if isinstance(val, float):
            c, s = float(np.cos(val)), float(np.sin(val))
        else:
            code.line(f"c{step}, s{step} = cos_sin({val})")
            c, s = f"c{step}", f"s{step}"
        for r in range(3):
            a, b = R[r][i], R[r][j]
            R[r][i] = code.let(f"R{r}{i}_{step}", _sum([_mul(c, a), _mul(s, b)]))
            R[r][j] = code.let(f"R{r}{j}_{step}", _sum([_mul(c, b), _neg(_mul(s, a))]))
    return R, p


def _leg_code(code: _Code, i: int, leg: Leg, R, p) -> dict:
    """Leg i's wrench into J_x row i, and {error column: its J_g coefficient (entry)}."""
    n = i + 1
    code.line(f"# leg {leg.limb} ({leg.shape}): A = {np.array2string(leg.A, precision=6)} "
              f"(base axes),")
    code.line(f"# b = {np.array2string(leg.b, precision=6)} (EE axes); u = (p + R b - A) / "
              f"|.|, W = (u, R b x u)")
    rb = [code.let(f"rb{n}{'xyz'[r]}", _sum([_mul(R[r][c], float(leg.b[c])) for c in range(3)]))
          for r in range(3)]
    d = [code.let(f"d{n}{'xyz'[r]}", _sum([_term(p[r]), _term(rb[r]), (-float(leg.A[r]), None)]))
         for r in range(3)]
    code.line(f"il{n} = 1.0 / np.sqrt({' + '.join(f'{x} * {x}' for x in map(str, d))})")
    code.line(f"Ln[{i}] = 1.0 / il{n}          # the leg's length |p + R b - A| (mm)")
    u = [code.let(f"u{n}{'xyz'[r]}", _sum([_mul(d[r], f"il{n}")])) for r in range(3)]
    for r in range(3):
        code.line(f"Jx[{i}, {r}] = {u[r]}")
    for r in range(3):
        a, b = (r + 1) % 3, (r + 2) % 3
        m = _sum([_mul(rb[a], u[b]), _neg(_mul(rb[b], u[a]))])
        code.line(f"Jx[{i}, {3 + r}] = {m}")
    ru = None
    if any(kind == "ru" for _, _, kind, _ in leg.terms):
        code.line("# u in EE axes (the EE-side error frames)")
        ru = [code.let(f"ru{n}{'xyz'[c]}", _sum([_mul(R[r][c], u[r]) for r in range(3)]))
              for c in range(3)]
    coef: dict = {}
    for col, f, kind, v in leg.terms:
        if kind == "one":
            t = [(float(f), None)]
        else:
            vec = u if kind == "u" else ru
            t = [_mul(float(f * v[r]), vec[r]) for r in range(3)]
        coef.setdefault(col, []).extend(t)
    out = {}
    for col, t in coef.items():
        out[col] = code.let(f"g{n}_{col}", _sum(t))
    return out


def source(m: Model, legs: list[Leg] | None = None) -> str:
    """The generated module of a covered model (NotCovered otherwise)."""
    legs = plan(m) if legs is None else legs
    body = _Code("    ")
    R = [[f"R{r}{c}" for c in range(3)] for r in range(3)]
    p = [f"p{r}" for r in range(3)]
    coefs = [_leg_code(body, i, leg, R, p) for i, leg in enumerate(legs)]
    body.line("if not inverse6(Jx, S, Ji):")
    body.line("    _nan(Jn)")
    body.line("    return np.inf")
    body.line("cond = condition(Jx, Ji, L, exact, sing, H, wn)")
    body.line("if not cond <= sing:")
    body.line("    _nan(Jn)")
    body.line("    return cond")
    body.line("for r in range(6):           # J = J_x^-1 J_g, column by column")
    body.line("    " + ", ".join(f"k{i + 1}" for i in range(6)) + " = "
              + ", ".join(f"Ji[r, {i}]" for i in range(6)))
    for col in range(m.n_errors):
        e = _sum([_mul(f"k{i + 1}", c[col]) for i, c in enumerate(coefs) if col in c])
        body.line(f"    Jn[r, {col}] = {e if isinstance(e, str) else _num(e)}"
                  f"{'':<4}# {m.error_names[col]}")
    body.line("return cond")
    pose = _Code("            ")
    if m.task_hook is None:
        Rx, px = _pose_code(m, pose)
        for r in range(3):
            for c in range(3):
                pose.line(f"R{r}{c} = {_entry(Rx[r][c])}")
        for r in range(3):
            pose.line(f"p{r} = {_entry(px[r])}")
    ik = _ik_source(m, legs)
    return _TEMPLATE.format(consts=ik[0],
        version=VERSION, name=m.name, fp=m.fingerprint, runtime=runtime_digest(), n=m.n_errors,
        L=_num(m.length_scale),
        legs=",\n".join(", ".join(f"{lg.limb} {lg.shape}" for lg in legs[i:i + 6])
                         for i in range(0, len(legs), 6)), body="\n".join(body.lines),
        args=", ".join(R[0] + R[1] + R[2]) + ",\n        " + ", ".join(p),
        has_pose=m.task_hook is None, batches=_batches(
            ", ".join(R[0] + R[1] + R[2]) + ",\n        " + ", ".join(p),
            "\n".join(pose.lines) if m.task_hook is None else
            "            raise ValueError('the model has a task hook: call emjm_t')")) + ik[1]


def _batches(args: str, pose: str) -> str:
    """emjm_t and emjm_x: the one batch loop at EE poses and at task poses."""
    at_t = _BATCH.format(fn="emjm_t", arg="T", what="EE poses T (N, 4, 4)", read=_READ_T,
                         args=args)
    at_x = _BATCH.format(fn="emjm_x", arg="X", what="task poses X (N, d) (the pose spec "
                         "unrolled)", read="            x = X[n]\n" + pose, args=args)
    return (at_t + "\n\n" + at_x).replace("{", "{{").replace("}", "}}")


def _array(v) -> str:
    v = np.asarray(v)
    dt = ", dtype=np.int64" if v.dtype.kind == "i" else ""
    text = np.array2string(v, separator=", ", precision=17, floatmode="unique",
                           max_line_width=88)
    return f"np.array({text}{dt})".replace("\n", "\n" + " " * 4)


def _ik_source(m: Model, legs) -> tuple[str, str]:
    """(the IK constants, the IK kernel) when every leg has a closed form and the legs
    hold every joint, else ("", "HAS_IK = False")."""
    joints = sorted(int(j) for lg in legs if lg.ik is not None for j in lg.ik["idx"])
    if any(lg.ik is None for lg in legs) or joints != list(range(m.n_joints)):
        return "", "\nHAS_IK = False\n"
    head, calls = [], []
    for n, lg in enumerate(legs, 1):
        c = lg.ik
        head.append(f"# leg {lg.limb}: U centre A, frame RF before the U, axes a1 b2 (w the "
                    f"leg at zero), S axes e1 e2 e3")
        for k in ("A", "RF", "a1", "b2", "w", "Q12", "a2", "QPS", "CA", "e1", "e2", "e3",
                  "home", "idx"):
            head.append(f"L{n}_{k} = {_array(c[k])}")
        names = ", ".join(f"L{n}_{k}" for k in ("A", "RF", "a1", "b2", "w", "Q12", "a2", "QPS",
                                                "CA", "e1", "e2", "e3"))
        half = names.split(", ")
        calls.append(f"            r = max(r, leg_ik(\n                R, p, "
                     f"{', '.join(half[:6])},\n                {', '.join(half[6:])},"
                     f"\n                "
                     f"{_num(c['delta'])}, {_num(c['bu'])}, {_num(c['bs'])}, L{n}_home, "
                     f"L{n}_idx, Q[n], W))")
    return "\n".join(head) + "\n\n", _IK_TEMPLATE.format(calls="\n".join(calls)) + \
        _fk_source(m, legs, calls)


def _chain_code(lines, n, tag, chain):
    """Straight-line frames of a chain of fixed placements with their error motions."""
    lines.append("            eye4(F)")
    for j, (P, slots) in enumerate(chain):
        lines.append(f"            place(F, L{n}_{tag}{j}, S4)")
        for mo, sg, col in slots:
            lines.append(f"            move(F, {mo}, {_num(sg)} * gi[{col}], S4)")


def _fk_source(m: Model, legs, ik_calls) -> str:
    """Exact FK with errors (runtime.fk_newton, then each leg's joints by leg_ik on its
    frames with errors), where no error slot turns a U or S; else HAS_FK = False."""
    if not all(lg.fk_ok for lg in legs):
        return "\nHAS_FK = False\n"
    consts, body = [], []
    for n, lg in enumerate(legs, 1):
        c = lg.ik
        for tag, chain in (("P", c["const"]), ("E", c["ee_chain"])):
            for j, (P, _) in enumerate(chain):
                consts.append(f"L{n}_{tag}{j} = {_array(P)}")
        consts.append(f"L{n}_QT = {_array(c['QT'])}")
        body.append(f"            # leg {lg.limb}: its base frame (A, RF) and EE frame (CA) "
                    f"with the errors gi")
        _chain_code(body, n, "P", c["const"])
        body.append(f"            frame_a(F, Ab[{n - 1}], RFb[{n - 1}])")
        _chain_code(body, n, "E", c["ee_chain"])
        body.append(f"            frame_ca(F, L{n}_QT, CAb[{n - 1}])")
        off = "".join(f" + {_num(sg)} * gi[{col}]" for col, sg in lg.along)
        body.append(f"            Lb[{n - 1}] = qa[n, {c['act']}]{off}")
    calls = []
    for n, (lg, call) in enumerate(zip(legs, ik_calls), 1):
        call = call.replace(f"L{n}_A, L{n}_RF,", f"Ab[{n - 1}], RFb[{n - 1}],").replace(
            f"L{n}_CA,", f"CAb[{n - 1}],")
        calls.append(call)
        calls.append(f"            Q[n, L{n}_idx[2]] = qa[n, {lg.ik['act']}]")
    return _FK_TEMPLATE.format(consts="\n".join(consts), body="\n".join(body),
                               calls="\n".join(calls))


_FK_TEMPLATE = '''
{consts}
HAS_FK = True


@njit(**_OPT, parallel=True)
def fk_t(qa, g, T, Q, res, tol, maxit):
    """Exact FK with errors g (N or 1, n) at actuator values qa (N, n_act) from the EE
    poses T (N, 4, 4), in place, and every joint into Q (N, nj); res (N,) mm."""
    N = T.shape[0]
    nb = min(N, _BLOCKS)
    for blk in prange(nb):
        W, R, p = np.empty((10, 3, 3)), np.empty((3, 3)), np.empty(3)
        F, S4, Jx, Ji, S6, f = (np.empty((4, 4)), np.empty((4, 4)), np.empty((6, 6)),
                                np.empty((6, 6)), np.empty((6, 6)), np.empty(6))
        Ab, RFb, CAb, Lb = (np.empty((6, 3)), np.empty((6, 3, 3)), np.empty((6, 4, 3)),
                            np.empty(6))
        for n in range(blk * N // nb, (blk + 1) * N // nb):
            gi = g[n if g.shape[0] > 1 else 0]
{body}
            for i in range(3):
                p[i] = T[n, i, 3]
                for j in range(3):
                    R[i, j] = T[n, i, j]
            r = fk_newton(R, p, Ab, CAb, Lb, tol, maxit, W, Jx, Ji, S6, f)
{calls}
            for i in range(3):
                T[n, i, 3] = p[i]
                for j in range(3):
                    T[n, i, j] = R[i, j]
            res[n] = r
'''



_IK_TEMPLATE = '''
HAS_IK = True


@njit(**_OPT, parallel=True)
def ik_t(T, Q, res):
    """Every joint value at EE poses T (N, 4, 4) into Q (N, nj), leg by leg in closed form
    (runtime.leg_ik); res (N,) the closure residual, mm."""
    N = T.shape[0]
    nb = min(N, _BLOCKS)
    for blk in prange(nb):
        W, R, p = np.empty((10, 3, 3)), np.empty((3, 3)), np.empty(3)
        for n in range(blk * N // nb, (blk + 1) * N // nb):
            for i in range(3):
                p[i] = T[n, i, 3]
                for j in range(3):
                    R[i, j] = T[n, i, j]
            r = 0.0
{calls}
            res[n] = r
'''


_TEMPLATE = '''"""Generated by pkmerror.core.kernels.codegen (version {version}) for model {name!r}.

Fingerprint {fp}
(regenerated whenever the model's geometry changes; do not edit). Legs:
{legs}.
The EMJM at a pose (R, p) by the legs' wrenches (docs/method.md, section 1): J_x's rows
W_i = (u_i, R b_i x u_i), J_g's row i the folded W_i o E_k of every error slot,
J = J_x^-1 J_g. Units mm, rad.
"""
import numpy as np
from numba import njit, prange

from pkmerror.core.kernels.runtime import (condition, cos_sin, eye4, fk_newton, frame_a,
                                      frame_ca, inverse6, leg_ik, move, place)

VERSION = {version}
FINGERPRINT = "{fp}"
RUNTIME = "{runtime}"     # runtime.py's digest: a changed runtime is a new file, never stale code
N_ERRORS = {n}
HAS_POSE = {has_pose}
L = {L}                  # the model's length scale (mm): the dimensionless J_x
_BLOCKS = 512           # pose blocks of a batch (numba's threads take them dynamically)
_OPT = dict(cache=True, error_model="numpy", fastmath={{"contract"}})

{consts}
@njit(**_OPT)
def _nan(Jn):
    for r in range(Jn.shape[0]):
        for c in range(Jn.shape[1]):
            Jn[r, c] = np.nan


@njit(**_OPT, inline="always")
def _pose_emjm({args}, Jx, Ji, S, H, wn, Jn, Ln, exact, sing):
    """J (6, n) of one pose into Jn, the legs' lengths into Ln; returns the condition
    number (NaN J beyond sing)."""
{body}


{batches}'''


# one batch loop, written out twice: at EE poses T (emjm_t) and at task poses X (emjm_x)
_BATCH = '''@njit(**_OPT, parallel=True)
def {fn}({arg}, J, cond, lengths, exact, sing):
    """The EMJM at {what} into J (N, 6, n), cond (N,); the legs' lengths into lengths
    (N, 6) when it has that shape (a (1, 1) placeholder otherwise)."""
    N = {arg}.shape[0]
    nb = min(N, _BLOCKS)
    keep = lengths.shape[0] == N and lengths.shape[1] == 6
    for blk in prange(nb):
        Jx, Ji, S, H, wn, Lp = (np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6)),
                                np.empty((6, 6)), np.empty(6), np.empty(6))
        for n in range(blk * N // nb, (blk + 1) * N // nb):
{read}
            Ln = lengths[n] if keep else Lp
            cond[n] = _pose_emjm({args}, Jx, Ji, S, H, wn, J[n], Ln, exact, sing)
'''
_READ_T = "\n".join(f"            R{r}0, R{r}1, R{r}2, p{r} = T[n, {r}, 0], T[n, {r}, 1], "
                     f"T[n, {r}, 2], T[n, {r}, 3]" for r in range(3))


# --------------------------------------------------------------------------- the cache
def cache_dir() -> Path:
    """The per-user folder of generated kernels: $NUMBA_CACHE_DIR/pkmerror-kernels, else
    $XDG_CACHE_HOME/pkmerror/kernels, else ~/.cache/pkmerror/kernels; a folder in the temp
    dir when none of those is writable."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        options = [Path(os.environ["NUMBA_CACHE_DIR"]) / "pkmerror-kernels"]
    else:
        xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        options = [Path(xdg) / "pkmerror" / "kernels"]
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    options.append(Path(tempfile.gettempdir()) / f"pkmerror-kernels-{uid}")
    for d in options:
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK | os.X_OK):
                return d
        except OSError:
            continue
    raise OSError("no writable folder for generated kernels (NUMBA_CACHE_DIR, "
                  "XDG_CACHE_HOME, the temp dir)")


# the generated modules this process wrote (none of their functions is in numba's cache
# yet: kernels.parallel compiles a new general kernel on two processes)
WRITTEN: set[str] = set()


def load(m: Model, text: str | None = None, fingerprint: str | None = None):
    """The generated module of a covered model, imported from the cache folder (written
    there first if absent or different). Its file name is the sha256 of its text, which
    holds the model's fingerprint and VERSION: a changed model or generator gets a new
    file, never a stale kernel."""
    from pkmerror.outputs import output_file
    text = source(m) if text is None else text
    key = hashlib.sha256(text.encode()).hexdigest()[:32]
    name = f"pkmerror_kernel_{key}"
    if name in sys.modules:
        return sys.modules[name]
    path = cache_dir() / f"{name}.py"
    if not (path.is_file() and path.read_text(errors="replace") == text):
        with output_file(path, force=True, command="kernel") as tmp:     # our own file name

            tmp.write_text(text)
        WRITTEN.add(name)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    expect = m.fingerprint if fingerprint is None else fingerprint
    if mod.FINGERPRINT != expect or mod.VERSION != VERSION:     # never a stale one
        del sys.modules[name]
        raise RuntimeError(f"generated kernel {path} does not belong to model {m.name!r}")
    return mod


@lru_cache(maxsize=64)
def kernel(m: Model):
    """The generated module of ``m``, or None where the generator does not cover it."""
    try:
        legs = plan(m)
    except NotCovered:
        return None
    try:
        return load(m, source(m, legs))
    except OSError:             # no folder to write it to: the general kernel runs it
        return None


def coverage(m: Model) -> str:
    """One line: what the generated kernel of ``m`` covers, or why there is none."""
    try:
        legs = plan(m)
    except NotCovered as exc:
        return f"general kernel: {exc}"
    ik = all(lg.ik is not None for lg in legs)
    fk = ik and all(lg.fk_ok for lg in legs)
    return (f"generated kernel: the EMJM by {len(legs)} point-constraint legs "
            f"({', '.join(sorted({lg.shape for lg in legs}))}); IK: "
            f"{'closed form' if ik else 'general kernel'}; exact FK with errors: "
            f"{'generated' if fk else 'general kernel'}")
