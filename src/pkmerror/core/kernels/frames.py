"""The chain of frames written as straight-line code, shared by the generators of the
general kernel (:mod:`.general`) and of the limbs' closed forms (:mod:`.closed`): a frame's
entries are folded constants or local names (:class:`Sym`), the model's other numbers
run-time constants G<i> (:class:`Consts`), each element's frame T = T_parent P E(g) M(q)
(:func:`frames`). Units mm, rad.
"""
from __future__ import annotations

import re

import numpy as np

from pkmerror.core.model import BASE, EE
from pkmerror.core.kernels.emit import TINY, Code, mul, num, scale, term, total

IDENT = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


class Sym:
    """A frame's entries (R 3 x 3, p 3): floats (folded constants) or local names."""

    def __init__(self, R, p):
        self.R, self.p = [list(r) for r in R], list(p)


class Consts:
    """The model's numbers that the kernel reads at run time from its argument ``G``
    (placements, axes, the length scale), so every model of one structure shares one
    compiled kernel: a design sweep, a calibrated model or a perturbed mechanism compiles
    nothing new. Zeros and units are folded into the source (they are its structure: a
    model whose pattern differs gets another source, hence another kernel); every other
    number is ``G<i>``, loaded once at the top of the function that reads it."""

    def __init__(self):
        self.values, self.names = [], {}

    def c(self, key, v):
        """A float (0 or +-1, folded) or the name of the run-time constant ``key``."""
        v = float(v)
        if abs(v) < TINY:
            return 0.0
        if v in (1.0, -1.0):
            return v
        if key not in self.names:
            self.names[key] = f"G{len(self.values)}"
            self.values.append(v)
        return self.names[key]

    def array(self) -> np.ndarray:
        return np.array(self.values + [0.0])

    def legend(self) -> str:
        """One comment line per constant: its name, value and what it is."""
        what = {"R": "element {}: placement rotation [{}, {}]", "t": "element {}: placement "
                "translation [{}]", "ax": "element {}: joint axis [{}]", "aa": "element {}: "
                "axis outer product [{}, {}]", "ai": "element {}: I - a a^T [{}, {}]",
                "as": "element {}: axis cross matrix [{}, {}]", "pv": "pose spec step {}: "
                "its constant", "pc": "pose spec step {}: cosine", "ps": "pose spec step {}: "
                "sine", "L": "the length scale (mm)", "cf": "closed form of {}: {}"}
        return "".join(f"# {name} = {self.values[int(name[1:])]!r}   "
                       f"({what[key[0]].format(*key[1:])})\n"
                       for key, name in self.names.items())


_G = re.compile(r"\bG(\d+)\b")


def with_consts(body: str, first: str = "", indent: str = "    ") -> str:
    """``body`` with the run-time constants it reads loaded into locals first (after the
    line ``first``)."""
    used = sorted({int(k) for k in _G.findall(body)})
    lines = [indent + ", ".join(f"G{k}" for k in used[i:i + 8]) + " = "
             + ", ".join(f"G[{k}]" for k in used[i:i + 8]) for i in range(0, len(used), 8)]
    return "\n".join(([indent + first] if first else []) + lines + [body])


def int64(n: int) -> str:
    """An integer argument as int64 (a literal would compile the callee once per value)."""
    return f"np.int64({int(n)})"


def atom(code: Code, name: str, terms):
    return code.let(name, total(terms))


def _place(code, K: Consts, F: Sym, Rc: np.ndarray, t: np.ndarray, tag: str) -> Sym:
    """F @ (Rc, t) (a placement read from G): a copy of F's rotation where Rc turns
    nothing."""
    R = F.R if np.array_equal(Rc, np.eye(3)) else [
        [atom(code, f"R{tag}_{r}{c}", [mul(F.R[r][k], K.c(("R", tag, k, c), Rc[k, c]))
                                        for k in range(3)])
         for c in range(3)] for r in range(3)]
    p = [atom(code, f"p{tag}_{r}", [term(F.p[r])] + [mul(F.R[r][k], K.c(("t", tag, k), t[k]))
                                                       for k in range(3)]) for r in range(3)]
    return Sym(R, p)


def turn(code, F: Sym, k: int, sg: float, c, s, tag: str) -> Sym:
    """F @ Rot(sg e_k, angle) with c, s the angle's cosine and sine (names or floats)."""
    i, j = (k + 1) % 3, (k + 2) % 3
    R = [row[:] for row in F.R]
    for r in range(3):
        a, b = F.R[r][i], F.R[r][j]
        R[r][i] = atom(code, f"R{tag}_{r}{i}", [mul(c, a), scale(mul(s, b), sg)])
        R[r][j] = atom(code, f"R{tag}_{r}{j}", [mul(c, b), scale(mul(s, a), -sg)])
    return Sym(R, F.p)


def _turn_axis(code, K: Consts, F: Sym, ax, c, s, tag: str) -> Sym:
    """F @ Rot(ax, angle), ax a unit vector read from G (Rodrigues)."""
    sk = [[0.0, -ax[2], ax[1]], [ax[2], 0.0, -ax[0]], [-ax[1], ax[0], 0.0]]
    Mr = [[atom(code, f"M{tag}_{a}{b}", [term(K.c(("aa", tag, a, b), ax[a] * ax[b])),
                                          mul(K.c(("ai", tag, a, b),
                                                  (a == b) - ax[a] * ax[b]), c),
                                          mul(K.c(("as", tag, a, b), sk[a][b]), s)])
           for b in range(3)] for a in range(3)]
    R = [[atom(code, f"R{tag}_{r}{cc}", [mul(F.R[r][k], Mr[k][cc]) for k in range(3)])
          for cc in range(3)] for r in range(3)]
    return Sym(R, F.p)


def emit_cos_sin(code, value: str, tag: str):
    code.line(f"c{tag}, s{tag} = cos_sin({value})")
    return f"c{tag}", f"s{tag}"


def joint_axis(code, K: Consts, F: Sym, cm, e: int, tag: str):
    """The joint axis of element e in base axes (entries), from its frame F."""
    k = int(cm.e_k[e])
    if k >= 0:
        sg = float(cm.e_ksg[e])
        return [atom(code, f"a{tag}_{r}", [scale(term(F.R[r][k]), sg)]) for r in range(3)]
    ax = cm.e_ax[e]
    return [atom(code, f"a{tag}_{r}", [mul(F.R[r][c], K.c(("ax", e, c), ax[c]))
                                        for c in range(3)]) for r in range(3)]


def frames(code: Code, K: Consts, cm, needed, E: Sym, errors: bool, centres=(), done=None,
           trig=()):
    """Straight-line frames of the ``needed`` elements (ancestors first): {e: frame after
    motion}, {e: frame before errors and motion}; ``errors``: the error slots g act;
    ``centres``: elements wanted before their motion only (point constraints' centres);
    ``done``: frames after motion written earlier, not written again; ``trig``: joints
    whose cosine and sine ``cq<j>``, ``sq<j>`` are written already."""
    after, before = dict(done or {}), {}
    for e in sorted(set(needed) - set(after)):
        par = int(cm.e_par[e])
        F0 = Sym(IDENT, [0.0] * 3) if par == BASE else (E if par == EE else after[par])
        code.line(f"# element {e}")
        F = before[e] = _place(code, K, F0, cm.e_R[e], cm.e_t[e], f"{e}")
        if e in centres:
            continue
        slots = range(int(cm.s_ptr[e]), int(cm.s_ptr[e + 1]) if errors else 0)
        # a few slots are cheaper inline (3 lines a translation, 8 a rotation) than the
        # product with the element's error transform (14 lines, runtime.error_frames)
        if sum(3 if cm.s_mo[s] < 3 else 8 for s in slots) > 14:
            F, slots = _with_errors(code, F, error_elements(cm).index(e), f"{e}"), ()
        for s in slots:
            v = code.let(f"g{e}_{s}", f"{num(cm.s_sg[s])} * gv[{int(cm.s_err[s])}]")
            mo = int(cm.s_mo[s])
            if mo < 3:
                F = Sym(F.R, [atom(code, f"p{e}g{s}_{r}", [term(F.p[r]), mul(F.R[r][mo], v)])
                              for r in range(3)])
            else:
                c, sn = emit_cos_sin(code, v, f"{e}g{s}")
                F = turn(code, F, mo - 3, 1.0, c, sn, f"{e}g{s}")
        kind, j = int(cm.e_kind[e]), int(cm.e_joint[e])
        if kind == 1:
            c, sn = (f"cq{j}", f"sq{j}") if j in trig else emit_cos_sin(code, f"q[{j}]",
                                                                         f"q{j}")
            F = turn(code, F, int(cm.e_k[e]), float(cm.e_ksg[e]), c, sn, f"{e}q") \
                if cm.e_k[e] >= 0 else _turn_axis(code, K, F, cm.e_ax[e], c, sn, f"{e}q")
        elif kind == 2:
            a = joint_axis(code, K, F, cm, e, f"{e}")
            F = Sym(F.R, [atom(code, f"p{e}q_{r}", [term(F.p[r]), mul(f"q[{j}]", a[r])])
                          for r in range(3)])
        after[e] = F
    return after, before


def error_elements(cm) -> list:
    """The elements that carry error slots, in element order (the rows of the exact FK's
    error transforms, runtime.error_frames)."""
    n = len(cm.e_par)
    return [e for e in range(n) if cm.s_ptr[e + 1] > cm.s_ptr[e]]


def _with_errors(code, F: Sym, k: int, tag: str) -> Sym:
    """F @ E_k, E_k the element's error transform read from Eg[k] (R row-major, p): the
    exact FK computes it once a solve (runtime.error_frames), so a model's error slots add
    twelve loads and one frame product here, not code per slot."""
    ge = [f"ge{tag}_{i}" for i in range(12)]
    for h in (0, 6):
        code.line(", ".join(ge[h:h + 6]) + " = " + ", ".join(f"Eg[{k}, {i}]"
                                                            for i in range(h, h + 6)))
    R = [[atom(code, f"R{tag}g_{r}{c}", [mul(F.R[r][m], ge[3 * m + c]) for m in range(3)])
          for c in range(3)] for r in range(3)]
    p = [atom(code, f"p{tag}g_{r}", [term(F.p[r])] + [mul(F.R[r][m], ge[9 + m])
                                                        for m in range(3)]) for r in range(3)]
    return Sym(R, p)


def ancestors(cm, ends) -> set:
    """Every element on the paths from the roots to ``ends``."""
    out = set()
    for e in ends:
        while e >= 0 and e not in out:
            out.add(int(e))
            e = int(cm.e_par[e])
    return out


def read_ee(code: Code) -> Sym:
    """The EE pose's entries read from Ree, pee."""
    for r in range(3):
        code.line(", ".join(f"E{r}{c}" for c in range(3)) + f", e{r} = "
                  + ", ".join(f"Ree[{r}, {c}]" for c in range(3)) + f", pee[{r}]")
    return Sym([[f"E{r}{c}" for c in range(3)] for r in range(3)], [f"e{r}" for r in range(3)])
