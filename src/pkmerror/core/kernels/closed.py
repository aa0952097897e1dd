"""Closed-form IK of a limb where its joints allow one (issue 19), found from the joints,
never from a machine's name.

A limb's IK (mode 0: the EE pose known, the model nominal) closes one closure at a time:
a closure whose one side is known (the EE, or joints an earlier closure fixed) and whose
other side is a chain of unknown joints from a known frame K. Of that chain's joints, the
revolutes that leave the closure's point where it is (their axes through it: tested on
the chain at random joint values) set its orientation only; the other three place the
point, in closed form when they are one of

- **ball and line** (R R P: two perpendicular revolute axes through one centre A, a
  prismatic joint along a line through A carrying the point): the length |t - A| and the
  direction, Paden-Kahan subproblem 2 (a U-P-S or S-P-R leg);
- **slide, swing and hinge** (P R R: a prismatic joint along a, a revolute about that line,
  a revolute about b perpendicular to it with its centre on the line, the point in the
  plane normal to b): the point's height along a and distance from the line give the
  hinge angle, the slide and the swing (a P-U-S leg, a planar two-link pair's slider);

then one or two orientation revolutes about coordinate axes from the closure's rotation
(subproblem 1 on the last axis, then the last angle). A point constraint's spherical
angles are not unknowns (``general.spherical_ends``). Each closed form is checked at
generation on random configurations of its chain (its point rebuilt to 1e-9 of the
chain's size) and, at run time, by the limb's evaluation: a pose it does not close runs
Gauss-Newton from the warm start as before (``general.solve_source``). Branches: the one
nearest the warm start (the grid's prediction). Units mm, rad.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pkmerror.core.model import BASE, EE
from pkmerror.core.screw import rot_axis
from pkmerror.core.kernels import frames as g
from pkmerror.core.kernels.emit import Code, entry, mul, num, term, total

_TOL = 1e-9             # perpendicular / parallel / on the line, relative to the chain's size

# Scalar leaves of the closed forms, written into a generated module that uses them and
# run by the generator itself (plain Python) to check each chain's closed form.
HELPERS = '''

@njit(**_LEAF)
def _wrap(d):
    """d + 2 pi k in [-pi, pi) (rad; a floor, not the slower fmod)."""
    return d - 2.0 * np.pi * np.floor((d + np.pi) * (0.5 / np.pi))


# fdlibm's atan (s_atan.c): the breakpoints' atan in two parts and the odd polynomial
_ATAN_HI = (4.63647609000806093515e-01, 7.85398163397448278999e-01,
            9.82793723247329054082e-01, 1.57079632679489655800e+00)
_ATAN_LO = (2.26987774529616870924e-17, 3.06161699786838301793e-17,
            1.39033110312309984516e-17, 6.12323399573676603587e-17)
_PI_LO = 1.2246467991473531772e-16


@njit(**_LEAF)
def _atan2(y, x):
    """atan2(y, x) (rad) within an ulp, as fdlibm's (e_atan2.c): atan |y / x| reduced to
    |t| < 0.4375 about the breakpoint atan(1/2), atan(1), atan(3/2) or pi/2 and the
    quadrant, from |y| and |x| with one division (fdlibm divides twice); about half
    libm's time (benchmarks/bench_closed_forms.py), where the closed forms spend much of
    theirs. Zeros, infinities, NaN and ratios beyond 2^+-60 go to libm."""
    ay, ax = abs(y), abs(x)
    if not (ay < 1.152921504606847e18 * ax) or (x < 0.0 and ay < 8.673617379884035e-19 * ax):
        return np.arctan2(y, x)             # (NaN, inf, 0 / 0 and the far ratios too)
    if ay < 0.4375 * ax:                    # t = the reduced ratio, one division
        k, t = -1, ay / ax
    elif ay < 0.6875 * ax:
        k, t = 0, (2.0 * ay - ax) / (2.0 * ax + ay)
    elif ay < 1.1875 * ax:
        k, t = 1, (ay - ax) / (ay + ax)
    elif ay < 2.4375 * ax:
        k, t = 2, (ay - 1.5 * ax) / (ax + 1.5 * ay)
    else:
        k, t = 3, -ax / ay
    z = t * t
    w = z * z
    s1 = z * (3.33333333333329318027e-01 + w * (1.42857142725034663711e-01 + w * (
        9.09088713343650656196e-02 + w * (6.66107313738753120669e-02 + w * (
            4.97687799461593236017e-02 + w * 1.62858201153657823623e-02)))))
    s2 = w * (-1.99999999998764832476e-01 + w * (-1.11111104054623557880e-01 + w * (
        -7.69187620504482999495e-02 + w * (-5.83357013379057348645e-02 + w * (
            -3.65315727442169155270e-02)))))
    a = t - t * (s1 + s2) if k < 0 else _ATAN_HI[k] - ((t * (s1 + s2) - _ATAN_LO[k]) - t)
    if x > 0.0:
        return a if y >= 0.0 else -a
    return np.pi - (a - _PI_LO) if y >= 0.0 else (a - _PI_LO) - np.pi


@njit(**_LEAF)
def _ang(a0, a1, a2, p0, p1, p2, q0, q1, q2):
    """The angle (rad) turning p about the unit axis a onto the direction of q in the plane
    normal to a (Paden-Kahan subproblem 1)."""
    ap = a0 * p0 + a1 * p1 + a2 * p2
    aq = a0 * q0 + a1 * q1 + a2 * q2
    c = a0 * (p1 * q2 - p2 * q1) + a1 * (p2 * q0 - p0 * q2) + a2 * (p0 * q1 - p1 * q0)
    return _atan2(c, p0 * q0 + p1 * q1 + p2 * q2 - ap * aq)


@njit(**_LEAF)
def slide_swing_hinge(d0, d1, d2, a0, a1, a2, b0, b1, b2, n0, n1, n2, k1, k2, k3, k4, rr,
                      qw, t1w, t2w):
    """P along a, R about a, R about b (perpendicular to a, centre on the line) placing the
    point d from the hinge centre at zero slide (K axes, mm): (slide, swing about a, hinge
    about b, the swing's cosine and sine, the hinge's, closed: the frames that follow
    read the cosines from the geometry, not from the angles). r is the point from the hinge centre at zero hinge angle, |r|^2 = rr,
    k1 = b . (r x a), k2 = b . (r x n), k3 = r . a, k4 = r . n, n = b x a. Of the four
    branches, the warm start's (qw, t1w, t2w): the point's height along a beyond the hinge
    centre on the side of the start's, the swing within a quarter turn of its start."""
    h = a0 * d0 + a1 * d1 + a2 * d2
    e0, e1, e2 = d0 - h * a0, d1 - h * a1, d2 - h * a2
    rho2 = e0 * e0 + e1 * e1 + e2 * e2
    if not rho2 <= rr * (1.0 + 1e-12):
        return qw, t1w, t2w, 1.0, 0.0, 1.0, 0.0, False      # out of the pair's reach
    alpha, beta = np.sqrt(max(rr - rho2, 0.0)), np.sqrt(rho2)
    if h - qw < 0.0:
        alpha = -alpha
    eb, en = b0 * e0 + b1 * e1 + b2 * e2, n0 * e0 + n1 * e1 + n2 * e2
    d = _wrap(_atan2(eb, en) - t1w)
    if abs(d) > 0.5 * np.pi:                # the other side of the line: beta < 0
        beta, d = -beta, _wrap(d + np.pi)
    x, y = alpha * k3 + beta * k4, alpha * k1 + beta * k2
    f = 1.0 / beta if beta != 0.0 else 0.0  # (e = beta (cos th1 n + sin th1 b))
    c1, s1 = (en * f, eb * f) if beta != 0.0 else cos_sin(t1w + d)
    return (h - alpha, t1w + d, t2w + _wrap(_atan2(y, x) - t2w), c1, s1, x / rr, y / rr,
            True)


@njit(**_LEAF)
def ball_line(v0, v1, v2, k, a0, a1, a2, b0, b1, b2, w0, w1, w2, t1w, t2w, qw):
    """R about a, R about b (perpendicular, both through the centre A), P along the line
    through A, direction w at zero angles, the point k along it at zero slide: the point v
    from A (K axes, mm) gives (angle about a, angle about b, slide, closed). Of the four
    branches, the warm start's: the slide's sign that of qw + k, the angle about b on
    the side of t2w."""
    ln = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if not ln > 0.0:
        return t1w, t2w, qw, False
    sg = 1.0 if qw + k >= 0.0 else -1.0
    f = sg / ln
    u0, u1, u2 = f * v0, f * v1, f * v2
    al = a0 * u0 + a1 * u1 + a2 * u2
    be = b0 * w0 + b1 * w1 + b2 * w2
    g = np.sqrt(max(1.0 - al * al - be * be, 0.0))
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    y0, y1, y2 = al * a0 + be * b0, al * a1 + be * b1, al * a2 + be * b2
    # the two z = Rot(b, th2) w differ in their component along c = a x b: the start's
    # z's (b perpendicular to c) picks one
    cw, sw = cos_sin(t2w)
    zc = cw * (w0 * c0 + w1 * c1 + w2 * c2) + sw * (c0 * (b1 * w2 - b2 * w1) + c1 * (
        b2 * w0 - b0 * w2) + c2 * (b0 * w1 - b1 * w0))
    if zc < 0.0:
        g = -g
    z0, z1, z2 = y0 + g * c0, y1 + g * c1, y2 + g * c2
    th2 = _ang(b0, b1, b2, w0, w1, w2, z0, z1, z2)
    th1 = _ang(a0, a1, a2, z0, z1, z2, u0, u1, u2)
    return t1w + _wrap(th1 - t1w), t2w + _wrap(th2 - t2w), sg * ln - k, True
'''


def helpers() -> dict:
    """HELPERS as plain Python functions (the generator's check of each closed form)."""
    from pkmerror.core.kernels.runtime import cos_sin
    ns = {"np": np, "njit": lambda **kw: (lambda f: f), "_LEAF": {}, "cos_sin": cos_sin.py_func}
    exec(HELPERS, ns)
    return ns


@dataclass
class Step:
    """One closure's closed form: the chain from the known frame K (``k_par``: its parent
    element, BASE or EE) to the closure's point, onto the known element ``target``."""
    closure: int
    kind: str                   # "slide_swing_hinge" or "ball_line"
    k_par: int
    target: int
    pos: list                   # the three positional joint elements, chain order
    consts: dict
    turns: list = field(default_factory=list)   # orientation: (element, C, rest) per turn


def _path(cm, e: int) -> list:
    out = []
    while e >= 0:
        out.append(int(e))
        e = int(cm.e_par[e])
    return out[::-1]


def _chain_fk(cm, chain, q: dict, red: bool):
    """The chain's joints (element, kind, origin, axis) in K axes at joint values q
    (default 0) and its end transform; ``red``: the end element's own motion left out."""
    T, info = np.eye(4), []
    for i, e in enumerate(chain):
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = cm.e_R[e], cm.e_t[e]
        T = T @ P
        kind = int(cm.e_kind[e])
        if kind == 0 or (red and i == len(chain) - 1):
            continue
        info.append((e, kind, T[:3, 3].copy(), T[:3, :3] @ cm.e_ax[e]))
        M = np.eye(4)
        if kind == 1:
            M[:3, :3] = rot_axis(cm.e_ax[e], q.get(e, 0.0))
        else:
            M[:3, 3] = cm.e_ax[e] * q.get(e, 0.0)
        T = T @ M
    return info, T


def _samples(cm, jels, size, n=12):
    rng = np.random.default_rng(19)
    return [{e: (rng.uniform(-3.0, 3.0) if cm.e_kind[e] == 1 else rng.uniform(-2.0, 2.0) * size)
             for e in jels} for _ in range(n)]


def _par(u, v, tol=_TOL) -> bool:
    return np.linalg.norm(np.cross(u, v)) <= tol


def _slide_swing_hinge(info, p0, size):
    (eP, kP, oP, a), (e1, k1, o1, a1), (e2, k2, c0, b) = info
    r = p0 - c0
    ok = (kP, k1, k2) == (2, 1, 1) and _par(a, a1) and _par(c0 - o1, a, _TOL * size) \
        and abs(a @ b) <= _TOL and abs(b @ r) <= _TOL * size
    if not ok:
        return None
    n = np.cross(b, a)
    return dict(c0=c0, a=a, b=b, n=n, k1=b @ np.cross(r, a), k2=b @ np.cross(r, n),
                k3=r @ a, k4=r @ n, rr=r @ r, s1=float(np.sign(a1 @ a)))


def _ball_line(info, p0, size):
    (e1, k1, A, a), (e2, k2, o2, b), (eP, kP, oP, w) = info
    ok = (k1, k2, kP) == (1, 1, 2) and np.linalg.norm(o2 - A) <= _TOL * size \
        and _par(oP - A, w, _TOL * size) and _par(p0 - A, w, _TOL * size) and abs(a @ b) <= _TOL
    return dict(A=A, a=a, b=b, w=w, k=float((p0 - A) @ w)) if ok else None


def _solves(cm, step_kind, cst, chain, red, pos, size, H) -> bool:
    """The closed form rebuilds the chain's point at random configurations (to 1e-9)."""
    jels = [e for e, *_ in _chain_fk(cm, chain, {}, red)[0]]
    for s in _samples(cm, jels, size):
        p = _chain_fk(cm, chain, s, red)[1][:3, 3]
        w = {e: s[e] + 0.01 for e in pos}          # a warm start near the truth
        if step_kind == "slide_swing_hinge":
            eP, e1, e2 = pos
            d = p - cst["c0"]
            qP, t1, t2, *_, ok = H["slide_swing_hinge"](
                *d, *cst["a"], *cst["b"], *cst["n"], cst["k1"], cst["k2"], cst["k3"], cst["k4"],
                cst["rr"], w[eP], cst["s1"] * w[e1], w[e2])
            sol = {eP: qP, e1: cst["s1"] * t1, e2: t2}
        else:
            e1, e2, eP = pos
            t1, t2, qP, ok = H["ball_line"](*(p - cst["A"]), cst["k"], *cst["a"], *cst["b"],
                                            *cst["w"], w[e1], w[e2], w[eP])
            sol = {e1: t1, e2: t2, eP: qP}
        q = _chain_fk(cm, chain, {**s, **sol}, red)[1][:3, 3]
        if not ok or np.linalg.norm(q - p) > _TOL * max(size, np.linalg.norm(p)):
            return False
    return True


def _turns(cm, chain, orient):
    """Orientation revolutes (coordinate axes; nothing turning between or after them):
    per turn (element, C: rotation from after the previous turn's motion to this joint's
    frame, rest: rotation from after its motion to the chain's end), or None."""
    out = []
    for o in orient:
        if int(cm.e_k[o]) < 0:
            return None
    for o in orient:
        after = chain[chain.index(o) + 1:]
        if any(int(cm.e_kind[e]) == 1 and e not in orient for e in after):
            return None
        rest = np.eye(3)
        for e in after:
            if e in orient:
                break
            rest = rest @ cm.e_R[e]
        out.append([o, None, rest])
    if len(out) > 2:
        return None
    if len(out) == 2:           # subproblem 1 on the second axis: not parallel to the first
        o1, o2 = orient
        C = np.eye(3)
        for e in chain[chain.index(o1) + 1:chain.index(o2) + 1]:
            C = C @ cm.e_R[e]
        ax1 = np.eye(3)[int(cm.e_k[o1])] * cm.e_ksg[o1]
        u2 = np.eye(3)[int(cm.e_k[o2])] * cm.e_ksg[o2]
        if np.linalg.norm(np.cross(ax1, C @ u2)) < 0.1:
            return None
        out[0][1] = C
        rest2 = np.eye(3)
        for e in chain[chain.index(o2) + 1:]:
            rest2 = rest2 @ cm.e_R[e]
        out[0][2] = rest2       # the first turn reads the rotation after the second
    return out


def _chain_step(cm, c, chain, red, k_par, target, size, H):
    """The closed form of one chain (a Step), or None."""
    jels = [e for e, *_ in _chain_fk(cm, chain, {}, red)[0]]
    samples = _samples(cm, jels, size, 4)

    def point(q):
        return _chain_fk(cm, chain, q, red)[1][:3, 3]
    orient = [e for e in jels if cm.e_kind[e] == 1 and all(
        np.linalg.norm(point(s) - point({**s, e: s[e] + 0.9})) <= _TOL * size for s in samples)]
    pos = [e for e in jels if e not in orient]
    if len(pos) != 3 or (red and orient):
        return None
    info = [i for i in _chain_fk(cm, chain, {}, red)[0] if i[0] in pos]
    p0 = point({})
    for kind, fn in (("slide_swing_hinge", _slide_swing_hinge), ("ball_line", _ball_line)):
        cst = fn(info, p0, size)
        if cst is not None and _solves(cm, kind, cst, chain, red, pos, size, H):
            turns = _turns(cm, chain, orient)
            if turns is None:
                return None
            return Step(c, kind, k_par, target, pos, cst, turns)
    return None


def _closure_step(cm, group, c, known, size, H):
    red = c in group.red
    a, b = int(cm.c_a[c]), int(cm.c_b[c])
    for end, target in ([(group.red[c][0], b)] if red else [(a, b), (b, a)]):
        if any(cm.e_kind[e] != 0 and int(cm.e_joint[e]) not in known
               for e in _path(cm, target)):
            continue
        path = _path(cm, end)
        jels = [e for e in path if cm.e_kind[e] != 0 and not (red and e == end)]
        unk = [e for e in jels if int(cm.e_joint[e]) not in known]
        if not unk or any(int(cm.e_joint[e]) in known for e in jels[jels.index(unk[0]):]):
            continue
        if any(int(cm.e_joint[e]) not in group.col for e in unk):
            continue
        chain = path[path.index(unk[0]):]
        step = _chain_step(cm, c, chain, red, int(cm.e_par[chain[0]]), target, size, H)
        if step is not None:
            return step
    return None


def plan(cm, group, size: float) -> list[Step] | None:
    """The group's closure steps solving every unknown joint in closed form, or None. Only
    the IK of one limb on a known EE (mode 0). ``size``: the model's length scale (mm)."""
    if group.mode != 0 or not group.col:
        return None
    H, known, todo, steps = helpers(), set(), list(group.closures), []
    while todo:
        for c in todo:
            step = _closure_step(cm, group, c, known, size, H)
            if step is not None:
                break
        else:
            return None
        steps.append(step)
        todo.remove(step.closure)
        known |= {int(cm.e_joint[e]) for e in step.pos + [t[0] for t in step.turns]}
    return steps if known == set(group.col) else None


# --------------------------------------------------------------------------- the source
class _Frames:
    """The frames written so far whose joints all have their final values (each written
    once), so that later steps read them instead of writing them again."""

    def __init__(self, code, K, cm, E, g):
        self.code, self.K, self.cm, self.E, self.g, self.final = code, K, cm, E, g, {}
        self.trig = set()           # joints whose cosine and sine a closed form wrote

    def get(self, elements, solved: set, centres=()):
        """(after, before) of the elements and their ancestors (``centres``: before their
        motion only); ``solved``: the joints with their final values now (a frame on any
        other joint is not kept)."""
        cm, g = self.cm, self.g
        after, before = g.frames(self.code, self.K, cm,
                                 g.ancestors(cm, [e for e in elements if e >= 0]), self.E,
                                 False, centres=centres, done=self.final, trig=self.trig)
        for e in after:
            if all(cm.e_kind[x] == 0 or int(cm.e_joint[x]) in solved for x in _path(cm, e)):
                self.final[e] = after[e]
        return after, before

    def sym(self, after, e):
        return self.g.Sym(self.g.IDENT, [0.0] * 3) if e == BASE else (
            self.E if e == EE else after[e])


def _c(K, name, key, v):
    return K.c(("cf", name, key), v)


def _vec(code, tag, terms_list):
    return [code.let(f"{tag}{r}", total(t)) for r, t in enumerate(terms_list)]


def _position(fr: _Frames, group, st, n, solved):
    """The step's three positional joints (closed form) into q; returns if not closed."""
    code, K, cm = fr.code, fr.K, fr.cm
    after, _ = fr.get([st.k_par, st.target], solved)
    F, T = fr.sym(after, st.k_par), after[st.target]
    cs, tag = st.consts, f"{group.name}_{n}"
    ck = {k: [_c(K, tag, (k, i), v) for i, v in enumerate(np.atleast_1d(val))]
          for k, val in cs.items()}
    origin = ck["c0"] if st.kind == "slide_swing_hinge" else ck["A"]
    # the target from the chain's origin in K axes: F.R^T (t - F.p) - origin
    dt = _vec(code, f"dt{n}_", [[term(T.p[r]), mul(-1.0, F.p[r])] for r in range(3)])
    d = _vec(code, f"dk{n}_", [[mul(F.R[i][r], dt[i]) for i in range(3)]
                                + [mul(-1.0, origin[r])] for r in range(3)])
    js = [int(cm.e_joint[e]) for e in st.pos]
    args = ", ".join(entry(v) for v in d)
    if st.kind == "slide_swing_hinge":
        s1 = "" if cs["s1"] > 0 else "-"          # the swing's axis along a or against it
        consts = ", ".join(entry(v) for k in ("a", "b", "n", "k1", "k2", "k3", "k4", "rr")
                           for v in ck[k])
        code.line(f"v0, v1, v2, c1, s1, c2, s2, ok = slide_swing_hinge({args}, {consts}, "
                  f"q[{js[0]}], {s1}q[{js[1]}], q[{js[2]}])")
        values = f"v0, {s1}v1, v2"
        trig = [f"cq{js[1]}, sq{js[1]} = c1, {s1}s1", f"cq{js[2]}, sq{js[2]} = c2, s2"]
    else:
        consts = ", ".join(entry(v) for k in ("k", "a", "b", "w") for v in ck[k])
        code.line(f"v0, v1, v2, ok = ball_line({args}, {consts}, q[{js[0]}], q[{js[1]}], "
                  f"q[{js[2]}])")
        values, trig = "v0, v1, v2", []
    code.line("if not ok:")
    code.line("    return np.inf")
    code.line(f"q[{js[0]}], q[{js[1]}], q[{js[2]}] = {values}")
    for t in trig:
        code.line(t)
    fr.trig |= set(js[1:]) if trig else set()
    solved |= set(js)


def _turn_code(fr: _Frames, group, st, n, i, solved):
    """Orientation turn i of the step into q: the last one from its own rotation, the
    first of two by subproblem 1 on the second's axis."""
    code, K, cm = fr.code, fr.K, fr.cm
    o, C, rest = st.turns[i]
    after, before = fr.get([o, st.target], solved, centres={o})
    Rb, Rt = before[o].R, after[st.target].R
    j, k, sg = int(cm.e_joint[o]), int(cm.e_k[o]), float(cm.e_ksg[o])
    tag = f"{group.name}_{n}_{i}"
    if C is None:               # Rot(sg e_k, q) = Rb^T Rt rest^T: its column k + 1
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        z = _vec(code, f"z{n}{i}_", [[mul(Rt[r][m], _c(K, tag, ("rest", k1, m), rest[k1, m]))
                                      for m in range(3)] for r in range(3)])
        cy = code.let(f"cy{n}{i}", total([mul(Rb[r][k1], z[r]) for r in range(3)]))
        sy = code.let(f"sy{n}{i}", total([mul(Rb[r][k2], z[r]) for r in range(3)]))
        th = f"_atan2({entry(sy)}, {entry(cy)})"
        th = th if sg > 0 else f"-{th}"
    else:                       # Rot1 (C u2) = Rb^T Rt rest2^T u2
        o2 = st.turns[i + 1][0]
        u2 = np.eye(3)[int(cm.e_k[o2])] * cm.e_ksg[o2]
        c = rest.T @ u2
        y = _vec(code, f"y{n}{i}_", [[mul(Rt[r][m], _c(K, tag, ("c", m), c[m]))
                                      for m in range(3)] for r in range(3)])
        v = _vec(code, f"x{n}{i}_", [[mul(Rb[r][s], y[r]) for r in range(3)]
                                     for s in range(3)])
        args = ", ".join(entry(_c(K, tag, (nm, m), val[m]))
                         for nm, val in (("ax", np.eye(3)[k] * sg), ("p", C @ u2))
                         for m in range(3))
        th = f"_ang({args}, {', '.join(entry(e) for e in v)})"
    code.line(f"q[{j}] += _wrap({th} - q[{j}])")
    solved.add(j)


def source(cm, group, steps: list[Step], K) -> str:
    """``closed_<name>(q, Ree, pee, G)``: the group's joints in closed form into q (their
    start: the warm start, which picks each branch); False where a chain cannot reach."""
    code = Code("    ")
    fr, solved = _Frames(code, K, cm, g.read_ee(code), g), set()
    for n, st in enumerate(steps):
        js = [int(cm.e_joint[e]) for e in st.pos]
        code.line(f"# closure {st.closure}: {st.kind.replace('_', ', ')} (joints {js})")
        _position(fr, group, st, n, solved)
        for i in range(len(st.turns)):
            code.line(f"# closure {st.closure}: joint {int(cm.e_joint[st.turns[i][0]])} "
                      f"from its rotation")
            _turn_code(fr, group, st, n, i, solved)
    _residual(fr, group, solved)
    return (f"\n\n@njit(**_LEAF)\ndef closed_{group.name}(q, Ree, pee, G):\n"
            f'    """{group.name} in closed form into q (module closed: each branch the '
            f'one nearest q\'s start): the largest closure residual (mm; rotations as sqrt(3)'
            f' L max |R_a - R_b|, which bounds L |w|), inf where a chain cannot reach."""\n'
            + g.with_consts(code.text()) + "\n")


def _residual(fr: _Frames, group, solved):
    """Return the group's closure residual at the closed form's joints (the frames it
    wrote, the ends' last ones added): no second evaluation of the limb."""
    cm, code = fr.cm, fr.code
    ends = [group.red[c][0] if c in group.red else int(cm.c_a[c]) for c in group.closures]
    after, before = fr.get(ends + [int(cm.c_b[c]) for c in group.closures], solved,
                           centres={es[0] for es in group.red.values()})
    L = fr.K.c(("L",), cm.L)
    code.line("res = 0.0")
    for c in group.closures:
        A = before[group.red[c][0]] if c in group.red else after[int(cm.c_a[c])]
        B = after[int(cm.c_b[c])]
        for r in range(3):
            code.line(f"res = max(res, abs({total([term(A.p[r]), mul(-1.0, B.p[r])])}))")
        if c in group.red:
            continue
        for r in range(3):
            for k in range(3):
                d = total([term(A.R[r][k]), mul(-1.0, B.R[r][k])])
                if isinstance(d, float) and d == 0.0:
                    continue
                code.line(f"res = max(res, {num(np.sqrt(3.0))} * {entry(L)} * abs({entry(d)}))")
    code.line("return res")
