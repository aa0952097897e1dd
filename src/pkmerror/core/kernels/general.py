"""A kernel generated for every model structure: docs/method.md as straight-line code.

``generate(m, cm)`` writes a numba module specialized to one model's structure (``cm`` its
flat tables, :func:`pkmerror.core.kernels.compile_model`, read here at generation time
only): per limb the chain of frames unrolled into straight-line code (joint kinds,
coordinate axes, identity rotations, zeros and units of the placements and the zero error
slots folded into the source; every other number of the model a run-time constant G<i>,
so a design sweep or a calibrated model reuses the compiled kernel),
the closure residuals (v, L w) at O' with Ta = exp(xi) Tb, their analytic Jacobian from the
joint twists (screw theory), a limb's closed-form IK where its joints have one
(:mod:`.closed`), else damped Gauss-Newton from the warm start (the step that raises
the cost undone, damped harder: Newton where it converges, Levenberg-Marquardt where not),
and the EMJM by the projector onto each limb's left null space of its passive twists
(docs/kernels.md). The module's ``run`` (and ``run_fk``) has one signature for its
modes (0 IK, 1 EMJM with the IK fused in or at given configurations, 2 exact FK with
errors) over a block of poses, the GIL released for the caller's threads; its scratch is a
named tuple. Linear algebra of runtime sizes (normal equations,
Cholesky, the projection) is in :mod:`.runtime`. Units mm, rad.
"""
from __future__ import annotations

import hashlib
from collections import namedtuple

import numpy as np

from pkmerror.core.model import Model
from pkmerror.core.kernels import closed
from pkmerror.core.kernels.emit import (Code, entry, mul, neg, num, runtime_digest, scale,
                                       term, total)
from pkmerror.core.kernels.frames import (IDENT, Consts, Sym, ancestors, atom, emit_cos_sin,
                                         error_elements, frames, int64, joint_axis, read_ee,
                                         turn, with_consts)


def pose_spec(code: Code, K: Consts, cm, m: Model):
    """The EE pose from x (and free coordinates F) by the pose spec, unrolled: (frame, per
    free-driven motion (index, is a rotation, base axis entries, origin entries))."""
    F, free = Sym(IDENT, [0.0] * 3), []
    for s in range(cm.p_mo.shape[0]):
        mo, src, idx = int(cm.p_mo[s]), int(cm.p_src[s]), int(cm.p_idx[s])
        v = f"x[{idx}]" if src == 0 else (f"F[{idx}]" if src == 1 else float(cm.p_val[s]))
        if src == 2 and mo < 3:
            v = K.c(("pv", s), v)
        if src == 1:
            free.append((idx, mo >= 3, [F.R[r][mo % 3] for r in range(3)], list(F.p)))
        if mo < 3:          # (x[i], F[i] bind tighter than a product: no parentheses)
            F = Sym(F.R, [atom(code, f"pp{s}_{r}", [term(F.p[r]), mul(F.R[r][mo], v)])
                          for r in range(3)])
        else:
            c, sn = (K.c(("pc", s), np.cos(v)), K.c(("ps", s), np.sin(v))) \
                if isinstance(v, float) else emit_cos_sin(code, v, f"p{s}")
            F = turn(code, F, mo - 3, 1.0, c, sn, f"p{s}")
    return F, free


def twist(code, cache: dict, key, rot: bool, a, pf, E: Sym, sign: float, L):
    """The weighted unit twist sign (v, L w) at O' of a rotation about (translation along)
    axis a through pf (L: the length scale, a float or a name): six term lists."""
    if rot:
        if key not in cache:
            dk = ("d",) + tuple(pf)         # O' - pf, shared by the axes through pf
            if dk not in cache:
                cache[dk] = [atom(code, f"d{key}_{r}", [term(E.p[r]), neg(term(pf[r]))])
                             for r in range(3)]
            d = cache[dk]
            cache[key] = [atom(code, f"v{key}_{r}", [mul(a[(r + 1) % 3], d[(r + 2) % 3]),
                                                      neg(mul(a[(r + 2) % 3], d[(r + 1) % 3]))])
                          for r in range(3)]
        v = cache[key]
        return [[scale(term(v[r]), sign)] for r in range(3)] + \
            [[scale(mul(a[r], L), sign)] for r in range(3)]
    return [[scale(term(a[r]), sign)] for r in range(3)] + [[], [], []]


# --------------------------------------------------------------------------- the groups
def spherical_ends(cm) -> dict:
    """{closure: (e1, e2, e3)} where the closure's element a ends three passive revolute
    joints about different successive coordinate axes through one point (an S joint, or
    three concurrent R) that no other closure moves and no error slot sits on: the closure
    is then a point constraint (its equations the 3 coordinates of the centre) and the
    three angles are not unknowns of the limb's IK (docs/kernels.md)."""
    act, out = set(int(a) for a in cm.act), {}
    moved = {}                          # joint element -> the closures it moves
    for c in range(len(cm.c_a)):
        for k in range(int(cm.c_jptr[c]), int(cm.c_jptr[c + 1])):
            moved.setdefault(int(cm.c_jel[k]), set()).add(c)
    for c in range(len(cm.c_a)):
        e3 = int(cm.c_a[c])
        e2 = int(cm.e_par[e3]) if e3 >= 0 else -1
        e1 = int(cm.e_par[e2]) if e2 >= 0 else -1
        es = (e1, e2, e3)
        if min(es) < 0 or any(cm.e_kind[e] != 1 or cm.e_k[e] < 0 or int(cm.e_joint[e]) in act
                              or cm.s_ptr[e + 1] > cm.s_ptr[e] or moved.get(e) != {c}
                              for e in es):
            continue
        if any(np.any(cm.e_t[e] != 0) or not np.array_equal(cm.e_R[e], np.eye(3))
               for e in (e2, e3)) or cm.e_k[e1] == cm.e_k[e2] or cm.e_k[e2] == cm.e_k[e3]:
            continue
        out[c] = es
    return out


class Group:
    """One system the IK or FK solves: limbs, mode (0 EE fixed, 1 EE from x and free
    coordinates, 2 EE twist unknown), the joint columns and their block starts; ``red``:
    the point-constraint closures solved on their centre's 3 coordinates, their spherical
    angles not unknowns (modes 0 and 2, :func:`spherical_ends`)."""

    def __init__(self, name, cm, m, limbs, mode, red=None):
        assert mode != 1 or not red, "the free coordinates' system is not reduced"
        self.name, self.limbs, self.mode = name, list(limbs), mode
        ucol = (cm.u_limb if mode == 0 else cm.u_all if mode == 1 else cm.u_pas_all)
        self.closures = [c for li in limbs for c in range(cm.l_cptr[li], cm.l_cptr[li + 1])]
        self.red = {c: es for c, es in (red or {}).items() if c in self.closures}
        self.centres = {es[0] for es in self.red.values()}     # (before their motion)
        out = {int(cm.e_joint[e]) for es in self.red.values() for e in es}
        self.joints = [j for li in limbs for j in m.limbs[li].joints]
        self.col = {j: int(ucol[j]) for j in self.joints if ucol[j] >= 0}
        self.nuj = (len(self.joints) if mode == 0 else
                    cm.nj if mode == 1 else cm.nj - len(cm.act))
        if self.red:                    # the remaining unknowns, numbered afresh in order
            keep = sorted((j for j in self.col if j not in out), key=self.col.get)
            self.col = {j: k for k, j in enumerate(keep)}
            self.nuj = len(keep)
        self.nu = self.nuj + (cm.nf if mode == 1 else 6 if mode == 2 else 0)
        self.rows, r0 = {}, 0           # closure -> (first row, rows)
        for c in self.closures:
            self.rows[c] = (r0, 3 if c in self.red else 6)
            r0 += self.rows[c][1]
        self.nrow = r0
        self.pattern = set()            # the Jacobian's nonzeros (_jacobian)


def _residuals(code, cm, group, after, before, E: Sym, L: float):
    """r (mm) of the group's closures; cost and rmax (names)."""
    code.line("cost, rmax = 0.0, 0.0")
    for c in group.closures:
        Fb, (r0, _) = after[int(cm.c_b[c])], group.rows[c]
        if c in group.red:              # a point constraint: the centre meets its point
            ctr = before[group.red[c][0]].p
            code.line(f"# closure {c}: elements {int(cm.c_a[c])} and {int(cm.c_b[c])}, "
                      f"the centre of joints {group.red[c]} on its point")
            for i in range(3):
                code.line(f"r[{r0 + i}] = {entry(total([term(ctr[i]), neg(term(Fb.p[i]))]))}")
            code.line(f"for i in range({r0}, {r0 + 3}):")
            code.line("    cost += r[i] * r[i]")
            code.line("    rmax = max(rmax, abs(r[i]))")
            continue
        Fa = after[int(cm.c_a[c])]
        code.line(f"# closure {c}: elements {int(cm.c_a[c])} and {int(cm.c_b[c])}")
        for i in range(3):
            j1, j2 = (i + 1) % 3, (i + 2) % 3
            w = total([t for j in range(3) for t in (mul(Fb.R[j1][j], Fa.R[j2][j]),
                                                     neg(mul(Fb.R[j2][j], Fa.R[j1][j])))])
            code.line(f"w{i} = {entry(w)}")
        cs = total([(-0.5, None)] + [scale(mul(Fa.R[i][j], Fb.R[i][j]), 0.5)
                                     for i in range(3) for j in range(3)])
        code.line(f"cs = {entry(cs)}")
        # the log: w = theta / (2 sin theta) (the w above, 2 sin theta long); below sin
        # theta = 1e-3 its series (the next term 5 s^6 / 224, under double precision)
        code.line("s2 = 0.25 * (w0 * w0 + w1 * w1 + w2 * w2)")
        code.line("if cs > 0.0 and s2 < 1e-6:")
        code.line("    sc = 0.5 + s2 * (1.0 / 12.0 + 0.0375 * s2)")
        code.line("else:")
        code.line("    sn = np.sqrt(s2)")
        code.line("    sc = 0.5 * (np.arctan2(sn, cs) / sn if sn > 1e-12 else 1.0)")
        code.line("w0, w1, w2 = sc * w0, sc * w1, sc * w2")
        for i in range(3):
            code.line(f"d{i} = {entry(total([term(E.p[i]), neg(term(Fb.p[i]))]))}")
        for i in range(3):
            j1, j2 = (i + 1) % 3, (i + 2) % 3
            dp = entry(total([term(Fa.p[i]), neg(term(Fb.p[i]))]))
            code.line(f"r[{r0 + i}] = {dp} + w{j1} * d{j2} - w{j2} * d{j1}")
        for i in range(3):
            code.line(f"r[{r0 + 3 + i}] = {entry(L)} * w{i}")
        code.line(f"for i in range({r0}, {r0 + 6}):")
        code.line("    cost += r[i] * r[i]")
        code.line("    rmax = max(rmax, abs(r[i]))")


def point_velocity(code, cache: dict, key, rot: bool, a, pf, pt, sign: float):
    """sign times the velocity of the point pt for a unit rotation about (translation
    along) axis a through pf: three term lists."""
    if not rot:
        return [[scale(term(a[r]), sign)] for r in range(3)]
    if ("pv",) + key not in cache:
        d = [atom(code, f"q{key[0]}{'a' if key[1] else 'b'}_{r}",
                   [term(pt[r]), neg(term(pf[r]))]) for r in range(3)]
        cache[("pv",) + key] = [atom(code, f"u{key[0]}{'a' if key[1] else 'b'}_{r}",
                                      [mul(a[(r + 1) % 3], d[(r + 2) % 3]),
                                       neg(mul(a[(r + 2) % 3], d[(r + 1) % 3]))])
                                for r in range(3)]
    return [[scale(term(v), sign)] for v in cache[("pv",) + key]]


def _jacobian(code, K: Consts, cm, group, after, before, E: Sym, free, L):
    """Jm (rows of the group's closures, its columns) from the joint twists."""
    cells, cache = {}, {}
    for c in group.closures:
        (r0, _), ee = group.rows[c], int(cm.c_ee[c])
        for k in range(int(cm.c_jptr[c]), int(cm.c_jptr[c + 1])):
            e = int(cm.c_jel[k])
            col = group.col.get(int(cm.e_joint[e]), -1)
            if col < 0:
                continue
            if e not in cache:
                cache[e] = joint_axis(code, K, after[e], cm, e, f"j{e}")
            if c in group.red:          # the velocity of its side's point
                sg = float(cm.c_jsg[k])
                pt = (before[group.red[c][0]] if sg > 0 else after[int(cm.c_b[c])]).p
                for i, t in enumerate(point_velocity(code, cache, (e, sg > 0),
                                                     cm.e_kind[e] == 1, cache[e],
                                                     after[e].p, pt, sg)):
                    cells.setdefault((r0 + i, col), []).extend(t)
                continue
            t = twist(code, cache, f"t{e}", cm.e_kind[e] == 1, cache[e], after[e].p, E,
                      float(cm.c_jsg[k]), L)
            for i in range(6):
                cells.setdefault((r0 + i, col), []).extend(t[i])
        if ee != 0 and group.mode == 2 and c in group.red:
            # the EE twist (v, w) at O' moves its side's point by v + w x (point - O')
            pt = (before[group.red[c][0]] if ee > 0 else after[int(cm.c_b[c])]).p
            d = [atom(code, f"o{c}_{r}", [term(pt[r]), neg(term(E.p[r]))]) for r in range(3)]
            for i in range(3):
                i1, i2 = (i + 1) % 3, (i + 2) % 3
                cells.setdefault((r0 + i, group.nuj + i), []).append((float(ee), None))
                cells.setdefault((r0 + i, group.nuj + 3 + i1), []).append(
                    scale(term(d[i2]), ee))
                cells.setdefault((r0 + i, group.nuj + 3 + i2), []).append(
                    scale(term(d[i1]), -ee))
        elif ee != 0 and group.mode == 2:
            for i in range(6):
                cells.setdefault((r0 + i, group.nuj + i), []).append(
                    scale(term(L), ee) if i >= 3 else (float(ee), None))
        for idx, rot, fa, fp in (free if ee != 0 and group.mode == 1 else []):
            t = twist(code, cache, f"f{idx}_{len(cache)}", rot, fa, fp, E, float(ee), L)
            for i in range(6):
                cells.setdefault((r0 + i, group.nuj + idx), []).extend(t[i])
    code.line(f"for i in range({group.nrow}):")
    code.line(f"    for k in range({group.nu}):")
    code.line("        Jm[i, k] = 0.0")
    group.pattern = set()
    for (row, col), terms in sorted(cells.items()):
        v = total(terms)
        if v != 0.0:
            code.line(f"Jm[{row}, {col}] = {entry(v)}")
            group.pattern.add((row, col))


def eval_source(cm, m: Model, group: Group, K: Consts) -> str:
    """The group's residuals and (unless every one is below tol) Jacobian: returns (cost,
    max |r|)."""
    code, L = Code("    "), K.c(("L",), cm.L)
    free = []
    if group.mode == 1:
        E, free = pose_spec(code, K, cm, m)
    else:
        E = read_ee(code)
    # a point constraint needs its centre, not the spherical joints' frames
    ends = [group.red[c][0] if c in group.red else int(cm.c_a[c]) for c in group.closures] \
        + [int(cm.c_b[c]) for c in group.closures]
    after, before = frames(code, K, cm, ancestors(cm, ends), E, group.mode == 2,
                           group.centres)
    _residuals(code, cm, group, after, before, E, L)
    if group.mode == 1:
        for r in range(3):
            code.line(", ".join(f"Ree[{r}, {c}]" for c in range(3)) + f", pee[{r}] = "
                      + ", ".join(entry(E.R[r][c]) for c in range(3)) + f", {entry(E.p[r])}")
    code.line("if rmax < tol:")
    if group.red:
        code.line("    if rmax < stol:")
        _spherical(Code(code.indent + "        "), code, cm, group, after, before)
    code.line("    return cost, rmax")
    _jacobian(code, K, cm, group, after, before, E, free, L)
    code.line("return cost, rmax")
    return (f"\n\n@njit(**_INNER)\ndef eval_{group.name}(x, q, F, Ree, pee, gv, Eg, G, tol, r, Jm, M, "
            f"stol):\n"
            f'    """Residuals and Jacobian of {group.name} (limbs {group.limbs}, mode '
            f'{group.mode}); below stol (mm), its point constraints\' rotations into M '
            f'(their angles: spherical_{group.name})."""\n' + with_consts(code.text()) + "\n")


def _spherical(code: Code, into: Code, cm, group: Group, after, before) -> None:
    """At the frames of a converged evaluation, the rotation M = C^T B of each point
    constraint k of the group, from the centre's frame C (before the first of the three
    joints) to the closure's other element B, into M[3k:3k + 3] (the angles follow in
    :func:`spherical_source`, outside the large evaluation)."""
    for k, (c, es) in enumerate(group.red.items()):
        C, B = before[es[0]], after[int(cm.c_b[c])]
        code.line(f"# closure {c}: joints {[int(cm.e_joint[e]) for e in es]}")
        for r in range(3):
            for j in range(3):
                v = total([mul(C.R[i][r], B.R[i][j]) for i in range(3)])
                code.line(f"M[{3 * k + r}, {j}] = {entry(v)}")
    into.lines += code.lines


def spherical_source(cm, group: Group) -> str:
    """The spherical angles of the group's point constraints from their rotations M (the
    converged evaluation's, :func:`_spherical`): each M the three turns about their
    coordinate axes (runtime.euler_angles, the branch nearest the warm start). A leaf of
    its own, so that its branches stay out of the large evaluation."""
    code = Code("    ")
    for k, (c, es) in enumerate(group.red.items()):
        ax = ", ".join(int64(cm.e_k[e]) for e in es)
        sg = ", ".join(num(cm.e_ksg[e]) for e in es)
        js = ", ".join(int64(cm.e_joint[e]) for e in es)
        code.line(f"euler_angles(M[{3 * k}:{3 * k + 3}], {ax}, {sg}, q, {js})")
    return (f"\n\n@njit(**_INNER)\ndef spherical_{group.name}(M, q):\n"
            f'    """The spherical angles (rad) of {group.name}\'s point constraints into q."""\n'
            + code.text() + "\n")


def _fill(nu: int, H) -> list:
    """The Cholesky factor's structural nonzeros below the diagonal, the fill included, in
    the order they are computed: (i, j) where H has (i, j) or rows i and j share a column
    k < j of the factor."""
    Lnz, order = set(), []
    for j in range(nu):
        for i in range(j + 1, nu):
            if (i, j) in H or any((i, k) in Lnz and (j, k) in Lnz for k in range(j)):
                Lnz.add((i, j))
                order.append((i, j))
    return order


def _rows(pattern) -> dict:
    """{row: its structural nonzero columns} of a matrix's (row, column) nonzeros."""
    rows = {}
    for i, k in sorted(pattern):
        rows.setdefault(i, []).append(k)
    return rows


def _gram(rows: dict, v: str) -> dict:
    """The structure of A^T A, A's entries named {v}{i}_{k}: (k, l), l <= k, with the
    products of the rows where both columns are nonzero."""
    H = {}
    for i, ks in rows.items():
        for a, k in enumerate(ks):
            for l in ks[:a + 1]:
                H.setdefault((k, l), []).append(f"{v}{i}_{k} * {v}{i}_{l}")
    return H


def _triangular(code: Code, nu: int, Lnz) -> None:
    """y = L^-T D^-1 L^-1 y for the unit lower factor L (l{i}_{j}) and the pivots'
    reciprocals p{j} of :func:`_factor` (``ldl``)."""
    for j in range(nu):
        terms = "".join(f" - l{j}_{k} * y{k}" for k in range(j) if (j, k) in Lnz)
        if terms:
            code.line(f"y{j} = y{j}{terms}")
    for j in reversed(range(nu)):
        terms = "".join(f" - l{k}_{j} * y{k}" for k in range(j + 1, nu) if (k, j) in Lnz)
        code.line(f"y{j} = y{j} * p{j}{terms}")


def _factor(code: Code, n: int, H: dict, diag, off, ldl: bool = False) -> set:
    """The factor of an n x n SPD matrix with H's structure ((i, j), i >= j, the structural
    nonzeros) written out on its fill pattern; ``diag(j)``, ``off(i, j)`` the source text
    of the matrix's entries; a pivot below PIV (a dependent column) gets p{j} = 0. Cholesky
    (L L^T): p{j} the diagonal's reciprocals, l{i}_{j} below it. ``ldl``: L D L^T (L unit
    lower), p{j} the pivots' reciprocals and l{i}_{j} below the diagonal, both stored in
    Lf (u{i}_{j} = l{i}_{j} / p{j}); no square root, so a pivot waits for one division
    where Cholesky's waits for a root and a division. Returns the factor's nonzeros below
    the diagonal."""
    order = _fill(n, H)
    Lnz = set(order)
    v = "u" if ldl else "l"         # each product's second factor: a row of L D, or of L
    for j in range(n):
        sq = "".join(f" - l{j}_{k} * {v}{j}_{k}" for k in range(j) if (j, k) in Lnz)
        code.line(f"h = {diag(j)}{sq}")
        code.line(f"p{j} = Lf[{j}, {j}] = 1.0 / h if h > PIV else 0.0" if ldl else
                  f"p{j} = 1.0 / np.sqrt(h) if h > PIV else 0.0")
        for i in [i for i, jj in order if jj == j]:
            prods = "".join(f" - l{i}_{k} * {v}{j}_{k}" for k in range(j)
                            if (i, k) in Lnz and (j, k) in Lnz)
            entry_ = off(i, j) if (i, j) in H else "0.0"
            if ldl:
                code.line(f"u{i}_{j} = {entry_}{prods}")
                code.line(f"l{i}_{j} = Lf[{i}, {j}] = u{i}_{j} * p{j}")
            else:
                code.line(f"l{i}_{j} = ({entry_}{prods}) * p{j}")
    return Lnz


def step_source(group: Group, name: str) -> str:
    """The damped Gauss-Newton step of the group as straight-line code on the structural
    nonzeros of its Jacobian (``group.pattern``, known when its eval is generated): the
    normal equations H = Jm^T Jm and g = -Jm^T r, column-normalized (cn), H + lam I = L D
    L^T factored on its fill pattern (:func:`_factor`; a pivot below PIV: a dependent column,
    step 0), then the two triangular solves; b[:nu] the step in normalized columns
    (docs/kernels.md). The factor is kept in Lf and cn for ``chord_<name>``, the chord
    step: that factor and those scales read back for a new residual r (Jm unchanged), the
    same triangular solves (a function of its own: with both in one function behind a
    branch, numba compiled the step twice and each compile took longer)."""
    nu, rows = group.nu, _rows(group.pattern)
    H = _gram(rows, "j")
    code, chord = Code("    "), Code("    ")
    for i, ks in rows.items():
        for c in (code, chord):
            c.line(", ".join(f"j{i}_{k}" for k in ks) + " = "
                   + ", ".join(f"Jm[{i}, {k}]" for k in ks))
            c.line(f"r{i} = r[{i}]")
    for k in range(nu):
        code.line(f"d{k} = {' + '.join(H.get((k, k), [])) or '0.0'}")
        code.line(f"c{k} = cn[{k}] = 1.0 / np.sqrt(d{k}) if d{k} > 0.0 else 1.0")
        chord.line(f"c{k}, p{k} = cn[{k}], Lf[{k}, {k}]")
    Lnz = _factor(code, nu, H, lambda j: f"d{j} * c{j} * c{j} + lam",
                  lambda i, j: f"({' + '.join(H[(i, j)])}) * c{i} * c{j}", ldl=True)
    for i, j in sorted(Lnz):
        chord.line(f"l{i}_{j} = Lf[{i}, {j}]")
    for c in (code, chord):
        for k in range(nu):
            g = " + ".join(f"j{i}_{k} * r{i}" for i, ks in rows.items() if k in ks)
            c.line(f"y{k} = -({g}) * c{k}" if g else f"y{k} = 0.0")
        _triangular(c, nu, Lnz)
        for k in range(nu):
            c.line(f"b[{k}] = y{k}")
    size = (f"{len(rows)} residual rows, {nu} unknowns, {len(group.pattern)} Jacobian "
            f"nonzeros, {len(Lnz)} below the factor's diagonal")
    return (f"\n\n@njit(**_LEAF)\ndef {name}(r, Jm, lam, b, cn, Lf):\n"
            f'    """A damped Gauss-Newton step ({size}); its factor kept in Lf, cn."""\n'
            + code.text() + "\n"
            f"\n\n@njit(**_LEAF)\ndef chord_{name}(r, Jm, b, cn, Lf):\n"
            f'    """The chord step on the factor {name} kept ({size})."""\n'
            + chord.text() + "\n")


def solve_source(group: Group, steps: dict, closed_form: bool = False) -> str:
    """Damped Gauss-Newton on the group from (q, F, Ree, pee), in place; its step the
    one of an earlier system of the same structure (``steps``: text -> name, mirrored
    limbs), else its own. ``closed_form``: first the group's closed form
    (``closed_<name>``), kept where one evaluation finds it closes the limb, else the warm
    start is restored for Gauss-Newton."""
    text = step_source(group, "STEP")
    new = text not in steps
    if new:
        steps[text] = f"step_{group.name}"
    step = [f"        q[{j}] += b[{c}] * cn[{c}]" for j, c in sorted(group.col.items())]
    if group.mode == 1:
        step += [f"        F[{k}] += b[{group.nuj + k}] * cn[{group.nuj + k}]"
                 for k in range(group.nu - group.nuj)]
    elif group.mode == 2:
        step += [f"        ee_step(Ree, pee, b, cn, {int64(group.nuj)}, w.ax)"]
    sph = (f"    if sph and rmax < tol:\n        spherical_{group.name}(w.Ms, q)\n"
           if group.red else "")
    sph_now = _CLOSED_SPH.format(name=group.name) if group.red else ""
    first = _CLOSED.format(name=group.name, sph=sph_now) if closed_form else ""
    return ((text.replace("STEP", steps[text]) if new else "")
            + _SOLVE.format(name=group.name, step_fn=steps[text], closed=first,
                            step="\n".join(step) or "        pass", sph=sph))


_CLOSED = '''    copy(w.qs, q)
    r2 = closed_{name}(q, Ree, pee, w.G)          # the closed form and its residual
{sph}    if r2 < tol:
        return r2
    copy(q, w.qs)                               # not closed: Gauss-Newton from the start
'''
_CLOSED_SPH = '''    if r2 < tol and sph:          # the spherical angles: a converged evaluation's M
        c2, r2 = eval_{name}(x, q, F, Ree, pee, gv, w.Eg, w.G, tol, w.r, w.Jm, w.Ms, tol)
        if r2 < tol:
            spherical_{name}(w.Ms, q)
'''


_SOLVE = '''

@njit(**_PART)
def solve_{name}(x, q, F, Ree, pee, gv, tol, maxit, w, sph):
    """{name}: Gauss-Newton (a step that raises the cost undone, damped harder) in place:
    the max residual, mm. A full step from a residual below CHORD is followed by one chord
    step (its factor on the new residual; that evaluation skips the Jacobian). ``sph``:
    the converged evaluation also gives the spherical angles of point constraints."""
{closed}    r, Jm, b, cn = w.r, w.Jm, w.b, w.cn
    lam, cost, rmax, undone, chord = 1e-12, np.inf, np.inf, False, False
    for it in range(maxit + 1):
        c2, r2 = eval_{name}(x, q, F, Ree, pee, gv, w.Eg, w.G, np.inf if chord else tol, r,
                             Jm, w.Ms, tol if sph else -1.0)
        if c2 > cost * (1.0 + 1e-12) + 1e-300:          # worse: undo, damp harder
            copy(q, w.qs), copy(F, w.Fs), copy(Ree, w.Rs), copy(pee, w.ps)
            lam, undone, chord = max(lam * 10.0, 1e-6), True, False
            continue
        cost, rmax = c2, r2
        lam, undone = (lam if undone else max(lam * 0.3, 1e-12)), False
        if rmax < tol or it == maxit:
            break
        if chord:
            chord_{step_fn}(r, Jm, b, cn, w.H)
        else:
            {step_fn}(r, Jm, lam, b, cn, w.H)
        chord = not chord and rmax < CHORD
        copy(w.qs, q), copy(w.Fs, F), copy(w.Rs, Ree), copy(w.ps, pee)
{step}
{sph}    return rmax
'''


def groups(cm, m: Model) -> tuple[list[Group], Group]:
    """The IK's systems (limb by limb on a known EE pose: a task hook's, or no free task
    coordinate, with its point constraints reduced; else every limb with the free
    coordinates) and the exact FK's."""
    nl, red = len(m.limbs), spherical_ends(cm)
    if cm.hook or cm.nf == 0:
        ik = [Group(f"L{li}", cm, m, [li], 0, red) for li in range(nl)]
    else:
        ik = [Group("all", cm, m, range(nl), 1)]
    return ik, Group("fk", cm, m, range(nl), 2, red)


def ik_pose_source(cm, m: Model, ik: list[Group]) -> str:
    """One pose's IK: (max residual, failing limb). A limb with point constraints is
    solved on its reduced system; ``full`` then gives its spherical angles in closed form
    (the fused EMJM reads none)."""
    nl = len(m.limbs)
    lines = ["    q, F = u[:NJ], u[NJ:]",
             "    worst, fail = 0.0, -1"]
    if ik[0].mode == 0 and not cm.hook:
        lines.append("    ee_pose(x, w.G, Ree, pee)")
    for n, g in enumerate(ik):
        lines.append(f"    res = solve_{g.name}(x, q, F, Ree, pee, gv, tol, maxit, w, full)")
        lines += ["    worst = max(worst, res)",
                  f"    if res >= tol and fail < 0:",
                  f"        fail = {n if len(ik) > 1 else nl}"]
    lines.append("    return worst, fail")
    return ('\n\n@njit(**_PART)\ndef ik_pose(x, Ree, pee, u, gv, tol, maxit, w, full):\n'
            '    """IK of one pose from u = (q, F) in place: (max residual, failing limb: -1\n'
            '    none, the number of limbs for the machine); ``full``: every joint, else the\n'
            '    spherical angles of point constraints left at their start."""\n'
            + "\n".join(lines) + "\n")


def ee_pose_source(cm, m: Model, K: Consts) -> str:
    """The EE pose at task coordinates x (no free coordinate, no hook)."""
    code = Code("    ")
    E, _ = pose_spec(code, K, cm, m)
    for r in range(3):
        code.line(", ".join(f"Ree[{r}, {c}]" for c in range(3)) + f", pee[{r}] = "
                  + ", ".join(entry(E.R[r][c]) for c in range(3)) + f", {entry(E.p[r])}")
    return ('\n\n@njit(**_LEAF)\ndef ee_pose(x, G, Ree, pee):\n    """The EE pose at task '
            'coordinates x by the pose spec."""\n' + with_consts(code.text()) + "\n")


def _signed(terms: list[tuple[float, str]]) -> str:
    """sum c * name over (c, name) terms as source text (c = +-1 without a product)."""
    out = ""
    for c, name in terms:
        t = name if abs(c) == 1.0 else f"{num(abs(c))} * {name}"
        out += (" - " if c < 0 else " + ") + t if out else ("-" if c < 0 else "") + t
    return out


def _solve_z(code: Code, n: int, Lnz: set, Z: set, back: bool) -> None:
    """z <- L^-1 z, or L^-T z (``back``), for the six columns of Z (n x 6, its structural
    nonzeros (k, i) in Z, grown by the fill), L from ``_factor``."""
    for j in (reversed(range(n)) if back else range(n)):
        ks = range(j + 1, n) if back else range(j)
        for i in range(6):
            terms = "".join(f" - l{max(j, k)}_{min(j, k)} * z{k}_{i}" for k in ks
                            if (max(j, k), min(j, k)) in Lnz and (k, i) in Z)
            if (j, i) in Z or terms:
                code.line(f"z{j}_{i} = ({f'z{j}_{i}' if (j, i) in Z else '0.0'}{terms}) * p{j}")
                Z.add((j, i))


def project_source(name: str, pattern, nrow: int, npas: int, ee: list[float]) -> str:
    """One limb's share of the EMJM (the algebra of docs/method.md, section 1) as
    straight-line code on the structural nonzeros of its passive twists P (``pattern``:
    (row, column)): columns normalized (c_k), the Gram factored by Cholesky on its fill
    pattern (a pivot below PIV: a dependent twist, dropped), Z = L^-1 P^T A, M += A^T A -
    Z^T Z, Z <- L^-T Z, B rows row0.. = A - P Z (= N A); A's closure c rows are ee[c]
    diag(1, 1, 1, L, L, L) (ee: the closures' EE signs, known here). Limbs of one
    structure (mirrored legs) share the function: row0 is its argument."""
    code, rows = Code("    "), _rows(pattern)
    for i, ks in rows.items():
        code.line(", ".join(f"p{i}_{k}" for k in ks) + " = "
                  + ", ".join(f"P[{i}, {k}]" for k in ks))
    for k in range(npas):
        sq = " + ".join(f"p{i}_{k} * p{i}_{k}" for i, ks in rows.items() if k in ks)
        code.line(f"d = {sq or '0.0'}")
        code.line(f"c{k} = 1.0 / np.sqrt(d) if d > 0.0 else 0.0")
    for i, ks in rows.items():
        code.line(", ".join(f"p{i}_{k}" for k in ks) + " = "
                  + ", ".join(f"p{i}_{k} * c{k}" for k in ks))
    H = _gram(rows, "p")
    Lnz = _factor(code, npas, H, lambda j: " + ".join(H.get((j, j), [])) or "0.0",
                    lambda i, j: f"({' + '.join(H[(i, j)])})")
    wt = lambda i: " * L" if i >= 3 else ""
    Z = set()                   # Z's structural nonzeros (k, i)
    for k in range(npas):       # Z = P^T A
        for i in range(6):
            terms = [(ee[c], f"p{6 * c + i}_{k}") for c in range(nrow // 6)
                     if ee[c] != 0.0 and k in rows.get(6 * c + i, [])]
            if terms:
                code.line(f"z{k}_{i} = ({_signed(terms)}){wt(i)}")
                Z.add((k, i))
    _solve_z(code, npas, Lnz, Z, back=False)
    ee2 = sum(e * e for e in ee)
    for a in range(6):          # M += A^T A - Z^T Z (both triangles)
        for b in range(a + 1):
            terms = "".join(f" - z{j}_{a} * z{j}_{b}" for j in range(npas)
                            if (j, a) in Z and (j, b) in Z)
            diag = f" + {num(ee2)}{wt(a)}{wt(a)}" if a == b and ee2 else ""
            if terms or diag:
                code.line(f"M[{a}, {b}] = M[{a}, {b}]{diag}{terms}")
                if a != b:
                    code.line(f"M[{b}, {a}] = M[{a}, {b}]")
    _solve_z(code, npas, Lnz, Z, back=True)
    for r in range(nrow):       # B = A - P Z
        for c in range(6):
            a = f"{num(ee[r // 6])}{wt(c)}" if c == r % 6 and ee[r // 6] != 0.0 else "0.0"
            terms = "".join(f" - p{r}_{k} * z{k}_{c}" for k in rows.get(r, []) if (k, c) in Z)
            code.line(f"B[row0 + {r}, {c}] = {a}{terms}")
    return (f"\n\n@njit(**_INNER)\ndef {name}(P, L, M, B, row0):\n"
            f'    """A limb\'s share of the EMJM: its passive twists P ({nrow} x {npas}, '
            f'{len(pattern)} nonzeros) into M and B\'s rows row0..row0 + {nrow - 1}."""\n'
            + code.text() + "\n")


def emjm_source(cm, m: Model, K: Consts) -> str:
    """One pose's EMJM from its nominal frames: per limb P (its passive twists) into the
    projection (``project_<k>``, generated on P's pattern, one per structure of limb), K =
    -M^-1 B^T, then J += K E per error slot."""
    code, L = Code("    "), K.c(("L",), cm.L)
    code.line("P, T, Fb = w.P, w.T, w.Fb")
    E = read_ee(code)
    # a point constraint's spherical joints: the three rotations about its centre, the
    # same span as their axes at any angles (the projection is the same), and read no angle
    ends_s = spherical_ends(cm)
    sph = {e: (i, es[0]) for es in ends_s.values() for i, e in enumerate(es)}
    ends = [ends_s[c][0] if c in ends_s else int(e) for c, e in enumerate(cm.c_a)] \
        + [int(e) for e in cm.c_b]
    after, before = frames(code, K, cm, ancestors(cm, ends), E, False,
                           {es[0] for es in ends_s.values()})
    code.line("fill(w.M, 0.0)")
    cache, projections = {}, {}
    for li in range(len(m.limbs)):
        c0, c1, npas = int(cm.l_cptr[li]), int(cm.l_cptr[li + 1]), int(cm.l_np[li])
        code.line(f"# limb {m.limbs[li].name}: its passive twists")
        cells = {}
        for c in range(c0, c1):
            for k in range(int(cm.c_jptr[c]), int(cm.c_jptr[c + 1])):
                e = int(cm.c_jel[k])
                col = int(cm.u_pas[cm.e_joint[e]])
                if col < 0:
                    continue
                if e in sph:
                    i, e1 = sph[e]
                    t = twist(code, cache, f"c{e}", True, [float(i == r) for r in range(3)],
                              before[e1].p, E, float(cm.c_jsg[k]), L)
                else:
                    a = cache.setdefault(("a", e), joint_axis(code, K, after[e], cm, e, f"j{e}"))
                    t = twist(code, cache, f"t{e}", cm.e_kind[e] == 1, a, after[e].p, E,
                              float(cm.c_jsg[k]), L)
                for i in range(6):
                    cells.setdefault((6 * (c - c0) + i, col), []).extend(t[i])
        pattern = []
        for (row, k), terms in sorted(cells.items()):
            v = total(terms)
            if v != 0.0:
                code.line(f"P[{row}, {k}] = {entry(v)}")
                pattern.append((row, k))
        key = (tuple(pattern), 6 * (c1 - c0), npas,
               tuple(float(cm.c_ee[c]) for c in range(c0, c1)))
        if key not in projections:      # one function per structure of limb
            projections[key] = project_source(f"project_{len(projections)}", *key[:3],
                                              list(key[3]))
        name = list(projections).index(key)
        code.line(f"project_{name}(P, {entry(L)}, w.M, w.B, {int64(6 * c0)})")
    code.line(f"bound = emjm_gain(w.M, w.B, {int64(6 * len(cm.c_a))}, {entry(L)}, w.H, w.Hc, w.Mi)")
    # the error slots' twists: their frames stored, then one loop over a table
    fb, k_of, mo_of, sg_of, col_of, row_of = {}, [], [], [], [], []
    for c in range(len(cm.c_a)):
        for k in range(int(cm.c_sptr[c]), int(cm.c_sptr[c + 1])):
            e, sk = int(cm.c_sel[k]), int(cm.c_sk[k])
            if e not in fb:
                fb[e] = len(fb)
                F = before[e]
                code.line(f"# element {e}: the frame its error slots act in")
                for i in range(12):
                    code.line(f"Fb[{fb[e]}, {i}] = "
                              f"{entry(F.R[i // 3][i % 3] if i < 9 else F.p[i - 9])}")
            k_of.append(fb[e]), mo_of.append(int(cm.s_mo[sk])), sg_of.append(float(cm.c_ssg[k]))
            col_of.append(int(cm.s_err[sk])), row_of.append(6 * c)
    code.line(f"slot_twists(Fb, pee, {entry(L)}, SLOT_K, SLOT_MO, SLOT_SG, T)")
    code.line("apply_errors(Jn, w.B, T, SLOT_COL, SLOT_ROW)")
    code.line("return bound")
    table = lambda name, v, t, why: f"\n{name} = np.array({v}, dtype={t})   # {why}"
    consts = (table("SLOT_COL", col_of, "np.int64", "error column of each slot entry")
              + table("SLOT_ROW", row_of, "np.int64", "its closure's first row")
              + table("SLOT_K", k_of, "np.int64", "its frame in Fb")
              + table("SLOT_MO", mo_of, "np.int64", "its motion (tx ty tz rx ry rz)")
              + table("SLOT_SG", sg_of, "np.float64", "its sign in the closure"))
    consts += "".join(projections.values())
    return (consts + '\n\n\n@njit(**_INNER)\ndef emjm_pose(q, Ree, pee, Jn, w):\n'
            '    """J (6, n) of one pose into Jn at its configuration (q, Ree, pee); returns\n'
            '    the bound sqrt(tr H tr H^-1) of the condition number, H = D M D kept in w.Hc."""\n'
            + with_consts(code.text(), first="G = w.G") + "\n")


Generated = namedtuple("Generated", ["text", "G", "structure", "legend"])


def generate(m: Model, cm, version: int) -> Generated:
    """The generated module of any model (``cm``: its flat tables, compile_model) and its
    run-time constants G. The text depends on the model's structure
    (joints, axes, the zero pattern of its placements, its error slots) only: models that
    differ in their numbers share it, and the kernel compiled from it (``structure``: its
    hash, the module's FINGERPRINT)."""
    K = Consts()
    ik, fk = groups(cm, m)
    nc = len(cm.c_a)
    per_limb = [int(cm.l_cptr[li + 1] - cm.l_cptr[li]) for li in range(len(m.limbs))]
    npas = max([int(v) for v in cm.l_np] + [1])
    nu = max(g.nu for g in ik + [fk])
    parts = []
    if ik[0].mode == 0 and not cm.hook:
        parts.append(ee_pose_source(cm, m, K))
    steps, helpers, closed_all = {}, False, True
    for g in ik + [fk]:
        parts.append(eval_source(cm, m, g, K))
        if g.red:
            parts.append(spherical_source(cm, g))
        plan = closed.plan(cm, g, cm.L)
        if plan:
            parts += ([] if helpers else [closed.HELPERS]) + [closed.source(cm, g, plan, K)]
            helpers = True
        closed_all = closed_all and (bool(plan) or g is fk)
        parts.append(solve_source(g, steps, bool(plan)))
    parts.append(ik_pose_source(cm, m, ik))
    parts.append(emjm_source(cm, m, K))
    parts.append(_RUN)
    parts.append(_PARTS.format(fk_step=steps[step_source(fk, "STEP")]))
    body = "".join(parts)
    errs = error_elements(cm)
    eptr = [int(cm.s_ptr[e]) for e in errs] + [int(cm.s_ptr[-1])]
    head = _HEAD.format(version=version, runtime=runtime_digest(), order=0 if closed_all else 2,
                        nj=cm.nj, nf=cm.nf,
                        na=len(cm.act), act=[int(a) for a in cm.act], hook=bool(cm.hook),
                        nl=len(m.limbs), nr=6 * nc, nu=nu, nh=max(nu, npas, 6),
                        npr=6 * max(per_limb), npas=npas, nslot=max(len(cm.c_sel), 1),
                        ng=len(K.values), nfb=max(len({int(e) for e in cm.c_sel}), 1),
                        neg=max(len(errs), 1), eptr=eptr, es_mo=[int(v) for v in cm.s_mo],
                        es_err=[int(v) for v in cm.s_err],
                        es_sg=[float(v) for v in cm.s_sg], nd=max(len(m.task_names), 1),
                        nms=3 * max([len(g.red) for g in ik + [fk]] + [1]),
                        ngs=max(m.n_errors, 1))
    text = head + body
    fp = hashlib.sha256(text.encode()).hexdigest()[:32]
    return Generated(text.replace("{STRUCTURE}", fp), K.array(), fp, K.legend())


def source(m: Model, cm, version: int) -> str:
    """The generated module's text (:func:`generate`)."""
    return generate(m, cm, version).text


_HEAD = '''"""Generated by pkmerror.core.kernels.general (version {version}) for one model structure.

Its numbers (placements, axes, the length scale) are the argument G (``G<i>``), so every
model of this structure runs this kernel (do not edit). The model's kinematics unrolled:
frames T = T_parent P E(g) M(q) per element, closure residuals (v, L w) at O', their
Jacobian from the joint twists, damped Gauss-Newton, the EMJM by the projector onto each
limb's left null space of its passive twists (docs/method.md, section 1). Units mm, rad.
"""
import numpy as np
from numba import njit

from pkmerror.core.kernels.runtime import (Work, apply_errors, cond6, copy, cos_sin,
                                           ee_step, emjm_gain, error_frames, euler_angles, fill,
                                           slot_twists)
from pkmerror.core.kernels.runtime import PIV
from pkmerror.core.kernels.runtime import predict as grid_predict

VERSION = {version}
FINGERPRINT = "{{STRUCTURE}}"      # of the structure (this text), not of one model
RUNTIME = "{runtime}"     # runtime.py's digest: a changed runtime is a new file, never stale code
GENERAL = True
NG = {ng}                          # run-time constants G
NJ, NF, NA, NL = {nj}, {nf}, {na}, {nl}     # joints, free coordinates, actuators, limbs
ACT = np.array({act}, dtype=np.int64)      # the actuated joints
HOOK = {hook}
CHORD = 1e-2                     # mm: below it the Jacobian is good enough for a chord step
ORDER = {order}                        # the grid's first prediction: its nearest node where every
#                        limb has a closed form (the node only picks their branches), else
#                        second order; a pose the first leaves unsolved runs from the second
# the exact FK's error transforms (runtime.error_frames): each error-carrying element's slots
# EPTR[k]..EPTR[k+1]-1, their motion, error column and sign
EPTR = np.array({eptr}, dtype=np.int64)
ES_MO, ES_ERR = np.array({es_mo}, dtype=np.int64), np.array({es_err}, dtype=np.int64)
ES_SG = np.array({es_sg}, dtype=np.float64)
_OPT = dict(cache=True, error_model="numpy", fastmath={{"contract"}})
# numba optimizes and compiles a callee again in every caller it is linked into, and in
# every caller of that caller: the heavy straight-line parts are leaves that run links
# directly, the glue between them (solve_*, ik_pose) is inlined in numba's IR (a leaf
# between them doubled the hexapod's exact-FK compile). Nothing counts references: run and
# run_fk allocate nothing (their scratch is an argument), where the glue inlined into a
# counting run paid an atomic count on each scratch array it took, more than a converged
# evaluation. run is not a numba parallel loop (its parfor lowering compiled everything
# once more, ~7 s a model) but releases the GIL for the caller's threads
# (pkmerror.core.kernels.blocks)
_LEAF = dict(_OPT, _nrt=False)
_PART = dict(_OPT, inline="always")
# a leaf that only compiled code calls: no Python or C entry point is built for it
_INNER = dict(_LEAF, no_cpython_wrapper=True, no_cfunc_wrapper=True)

# one thread's scratch (runtime.Work, the fields there), allocated once a thread and model
# by the caller (pkmerror.core.kernels), so that run and run_fk count no references


@njit(**_OPT)
def work(G):
    return Work(np.empty({nr}), np.empty(({nr}, {nu})), np.empty(({nh}, {nh})), np.empty({nh}),
                np.empty({nh}), np.empty(NJ), np.empty(NF), np.empty((3, 3)), np.empty(3),
                np.empty(3), np.empty(({npr}, {npas})),
                np.empty((6, 6)), np.empty(({nr}, 6)), np.empty((6, 6)), np.empty((6, 6)),
                np.empty(({nslot}, 6)),
                np.empty(({nfb}, 12)), np.empty(({neg}, 12)), np.empty(({nms}, 3)), G,
                np.empty((3, 3)), np.empty(3), np.empty({nd}), np.zeros({ngs}),
                np.zeros(NJ + NF), np.empty(max(NA, 1)), np.zeros(1))
'''

# each entry's half that the process compiles while a helper compiles the rest
# (pkmerror.core.kernels.parallel): the callee, and its arguments as the entry passes them
_PARTS = '''

def emjm_part(w, J):
    """emjm_pose's arguments as run passes them (w: the scratch, J: run's J)."""
    return w.u, w.Re, w.pe, J[0], w


def fk_part(w, J):
    """{fk_step}'s arguments as run_fk's solve_fk passes them."""
    return w.r, w.Jm, 0.0, w.b, w.cn, w.H


PARTS = {{"run": ("emjm_pose", emjm_part), "run_fk": ("{fk_step}", fk_part)}}
'''

_RUN = '''

@njit(**_LEAF, nogil=True)
def run(lo, hi, G, gr, mode, X, X0, Tee, U, qa, g, steps, predict, tol, maxit, sing, exact,
        J, cond, res, fail, full, w):
    """Poses lo..hi-1 of the IK and EMJM batch jobs (one compiled signature; the GIL
    released: the caller's threads take pose blocks). Mode 0, IK of X (N, d) into U (N, nj +
    nf) from the grid's prediction (``predict``) or from U, in ``steps`` straight steps from
    X0 (a task hook's EE poses of step s: Tee[s]); res (N,) max residual (mm), fail (N,)
    failing limb (-1 none, NL the machine, -2 unusable node). Mode 1, the EMJM into J (N, 6,
    n), cond (N,) at configurations U (N, nj) on EE poses Tee[0], or (``predict``) at mode
    0's IK (J unwritten where it fails); J NaN where cond > sing; cond the condition number,
    or (not ``exact``) its upper bound wherever that is <= sing. G: the model's run-time
    constants (w.G holds the same). ``full``: the fused IK solves every joint (else the
    spherical angles of point constraints, which the EMJM does not read, keep their start).
    w: this thread's scratch (``work(G)``). (qa, g: unread; mode 2 is ``run_fk``.)"""
    d = X.shape[1]
    Ree, pee, xs, gs, u = w.Re, w.pe, w.xs[:d], w.x1, w.u
    for k in range(u.shape[0]):         # (as a fresh array: the free coordinates' start)
        u[k] = 0.0
    for i in range(lo, hi):
        if not predict:
            copy(u[:U.shape[1]], U[i])
        elif not grid_predict(gr, X[i], u, xs, ORDER):
            res[i], fail[i] = np.inf, -2
            continue
        if mode == 1 and not predict:
            copy(Ree, Tee[0, i, :3, :3]), copy(pee, Tee[0, i, :3, 3])
        for attempt in range(2 if predict and ORDER < 2 else 1):
            if attempt == 1:            # unsolved from the node: from the second order
                if fail[i] == -1:
                    break
                grid_predict(gr, X[i], u, xs, 2)
            for s in range(steps if mode != 1 or predict else 0):
                f = (s + 1.0) / steps
                for k in range(d):
                    xs[k] = X[i, k] if s == steps - 1 else X0[k] + (X[i, k] - X0[k]) * f
                if HOOK:
                    copy(Ree, Tee[s, i, :3, :3]), copy(pee, Tee[s, i, :3, 3])
                res[i], fail[i] = ik_pose(xs, Ree, pee, u, gs, tol, maxit, w,
                                          mode == 0 or full)
        if mode == 0:
            copy(U[i], u)
        elif fail[i] == -1:
            if predict and U.shape[1] == NJ and U.shape[0] == X.shape[0]:
                copy(U[i], u[:NJ])      # the fused IK's joints, asked for (the strokes)
            bound = emjm_pose(u, Ree, pee, J[i], w)
            # the eigenvalues (2 us) when asked for, or when the bound cannot clear
            cond[i] = cond6(w.Hc, w.Mi) if exact or not bound <= sing else bound
            if not cond[i] <= sing:
                fill(J[i], np.nan)




@njit(**_LEAF, nogil=True)
def run_fk(lo, hi, G, gr, mode, X, X0, Tee, U, qa, g, steps, predict, tol, maxit, sing,
           exact, J, cond, res, fail, full, w):
    """Poses lo..hi-1 of exact FK with errors g (N or 1, n) at actuator values qa (N, na)
    from Tee[0] (N, 4, 4), U (N, nj) in place, in ``steps`` straight steps of the actuators
    and errors; res (N,) max residual (mm), fail (N,) NL where it fails; w this thread's
    scratch (run's signature; the other arguments unread)."""
    Ree, pee, gs, u, q0, x = w.Re, w.pe, w.gs[:g.shape[1]], w.u, w.q0, w.x1
    for k in range(u.shape[0]):         # (as a fresh array: the free coordinates' start)
        u[k] = 0.0
    for i in range(lo, hi):
        copy(u[:U.shape[1]], U[i])
        copy(Ree, Tee[0, i, :3, :3]), copy(pee, Tee[0, i, :3, 3])
        for k in range(NA):
            q0[k] = u[ACT[k]]
        for s in range(steps):
            f = (s + 1.0) / steps
            for k in range(NA):
                u[ACT[k]] = q0[k] + (qa[i, k] - q0[k]) * f
            for k in range(gs.shape[0]):
                gs[k] = g[i if g.shape[0] > 1 else 0, k] * f
            # the error transforms (w.Eg, read by solve_fk's frames): constant while Newton
            # runs, and for every pose when one error vector is solved in one step
            if g.shape[0] > 1 or steps > 1 or i == lo:
                error_frames(gs, EPTR, ES_MO, ES_ERR, ES_SG, w.Eg)
            res[i] = solve_fk(x, u[:NJ], u[NJ:], Ree, pee, gs, tol, maxit, w, True)
            fail[i] = NL if res[i] >= tol else -1
        copy(U[i], u[:NJ]), copy(Tee[0, i, :3, :3], Ree), copy(Tee[0, i, :3, 3], pee)
'''
