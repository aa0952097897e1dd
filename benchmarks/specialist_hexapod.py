"""A closed-form hexapod EMJM written by hand: the baseline ``make bench`` prints beside the
generic engine (issue 19).

For a 6-UPS platform with base joint centres a_i (base axes), platform joint centres b_i
(EE axes), pose X = (x, y, z, alpha, beta, gamma), R = Rx(alpha) Ry(beta) Rz(gamma), leg i
has the unit vector u_i = (p + R b_i - a_i) / l_i. With the actuators locked, leg i's
length stays q_i + dl_i, so to first order

    u_i . dp + (R b_i x u_i) . dtheta = dl_i + u_i . da_i - (R^T u_i) . db_i

(da_i in base axes, db_i in EE axes, dtheta in base axes). J_x has the rows (u_i, R b_i x
u_i); the EMJM is J_x^-1 times the legs' error rows, each error column one column of
J_x^-1 scaled: 0.8 us a pose of plain scalar code. Nothing here is read from the engine
but the geometry (a_i, b_i) and the error columns' order. Units mm, rad.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


def hexapod_geometry(m):
    """(a (6, 3) mm, b (6, 3) mm, columns (6, 7): error index of A.x, A.y, A.z, leg.zero,
    B.x, B.y, B.z per leg) of the built-in hexapod model ``m``."""
    els = {el.name: el for el in m.elements}
    a = np.array([els[f"L{i}.U.1"].placement[:3, 3] for i in range(1, 7)])
    b = np.array([els[f"L{i}.Bp"].placement[:3, 3] for i in range(1, 7)])
    cols = np.array([[m.error_index(f"L{i}.{k}") for k in
                      ("A.x", "A.y", "A.z", "leg.zero", "B.x", "B.y", "B.z")]
                     for i in range(1, 7)], dtype=np.int64)
    return a, b, cols


@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def _inverse6(A0, A, Ai):
    """Ai = A0^-1 (6 x 6) by Gauss-Jordan with partial pivoting (A: scratch); False if a
    pivot vanishes."""
    for i in range(6):
        for j in range(6):
            A[i, j] = A0[i, j]
            Ai[i, j] = 1.0 if i == j else 0.0
    for c in range(6):
        piv, best = c, abs(A[c, c])
        for r in range(c + 1, 6):
            if abs(A[r, c]) > best:
                piv, best = r, abs(A[r, c])
        if best == 0.0:
            return False
        for j in range(6):
            A[c, j], A[piv, j] = A[piv, j], A[c, j]
            Ai[c, j], Ai[piv, j] = Ai[piv, j], Ai[c, j]
        inv = 1.0 / A[c, c]
        for j in range(6):
            A[c, j] *= inv
            Ai[c, j] *= inv
        for r in range(6):
            if r != c and A[r, c] != 0.0:
                f = A[r, c]
                for j in range(6):
                    A[r, j] -= f * A[c, j]
                    Ai[r, j] -= f * Ai[c, j]
    return True


@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def _pose(x, a, b, cols, Jn, Jx, Ji, S, u, ru):
    """One pose's J into Jn (6, n): every column written (NaN if J_x is singular)."""
    ca, sa, cb, sb = np.cos(x[3]), np.sin(x[3]), np.cos(x[4]), np.sin(x[4])
    cg, sg = np.cos(x[5]), np.sin(x[5])
    r00, r01, r02 = cb * cg, -cb * sg, sb
    r10, r11, r12 = ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb
    r20, r21, r22 = sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb
    for k in range(6):
        bx, by, bz = b[k, 0], b[k, 1], b[k, 2]
        rbx = r00 * bx + r01 * by + r02 * bz
        rby = r10 * bx + r11 * by + r12 * bz
        rbz = r20 * bx + r21 * by + r22 * bz
        dx, dy, dz = x[0] + rbx - a[k, 0], x[1] + rby - a[k, 1], x[2] + rbz - a[k, 2]
        il = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        ux, uy, uz = dx * il, dy * il, dz * il
        u[k, 0], u[k, 1], u[k, 2] = ux, uy, uz
        ru[k, 0] = r00 * ux + r10 * uy + r20 * uz           # u in EE axes (the b_i errors)
        ru[k, 1] = r01 * ux + r11 * uy + r21 * uz
        ru[k, 2] = r02 * ux + r12 * uy + r22 * uz
        Jx[k, 0], Jx[k, 1], Jx[k, 2] = ux, uy, uz
        Jx[k, 3] = rby * uz - rbz * uy
        Jx[k, 4] = rbz * ux - rbx * uz
        Jx[k, 5] = rbx * uy - rby * ux
    if not _inverse6(Jx, S, Ji):
        for r in range(6):
            for c in range(Jn.shape[1]):
                Jn[r, c] = np.nan
        return
    for r in range(6):
        for k in range(6):
            c = Ji[r, k]
            Jn[r, cols[k, 0]] = c * u[k, 0]
            Jn[r, cols[k, 1]] = c * u[k, 1]
            Jn[r, cols[k, 2]] = c * u[k, 2]
            Jn[r, cols[k, 3]] = c
            Jn[r, cols[k, 4]] = -c * ru[k, 0]
            Jn[r, cols[k, 5]] = -c * ru[k, 1]
            Jn[r, cols[k, 6]] = -c * ru[k, 2]


@njit(cache=True, error_model="numpy", fastmath={"contract"}, parallel=True)
def emjm_into(X, a, b, cols, J):
    """The hexapod EMJM at poses X (N, 6) into J (N, 6, 42): one pose per iteration of a
    prange over blocks, each block with its own scratch."""
    N = X.shape[0]
    nb = min(N, 512)
    for blk in prange(nb):
        Jx, Ji, S = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6))
        u, ru = np.empty((6, 3)), np.empty((6, 3))
        for i in range(blk * N // nb, (blk + 1) * N // nb):
            _pose(X[i], a, b, cols, J[i], Jx, Ji, S, u, ru)


def emjm(m, X, out=None):
    """The hexapod EMJM (N, 6, 42) at poses X (N, 6), into ``out`` if given."""
    a, b, cols = hexapod_geometry(m)
    if sorted(cols.ravel()) != list(range(m.n_errors)):
        raise ValueError(f"{m.name}: the specialist needs the 42 named hexapod errors")
    X = np.ascontiguousarray(X, dtype=float).reshape(-1, 6)
    J = np.empty((len(X), 6, m.n_errors)) if out is None else out
    emjm_into(X, a, b, cols, J)
    return J
