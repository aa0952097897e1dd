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


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _inverse6(A, Ai):
    """Ai = A^-1 (6 x 6) by Gauss-Jordan with partial pivoting (A overwritten); False if
    a pivot vanishes."""
    for i in range(6):
        for j in range(6):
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


@njit(cache=True, error_model="numpy", fastmath={"contract"}, parallel=True)
def emjm_into(X, a, b, cols, J):
    """The hexapod EMJM at poses X (N, 6) into J (N, 6, n), zeroed first (NaN where J_x
    is singular)."""
    for i in prange(X.shape[0]):
        Jx, Ji, u, ru = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 3)), np.empty((6, 3))
        ca, sa = np.cos(X[i, 3]), np.sin(X[i, 3])
        cb, sb = np.cos(X[i, 4]), np.sin(X[i, 4])
        cg, sg = np.cos(X[i, 5]), np.sin(X[i, 5])
        R = np.array([[cb * cg, -cb * sg, sb],
                      [ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb],
                      [sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb]])
        for k in range(6):
            rb = R @ b[k]
            d = X[i, :3] + rb - a[k]
            d /= np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            u[k] = d
            ru[k] = R.T @ d                     # u in EE axes (the b_i errors)
            Jx[k, :3] = d
            Jx[k, 3] = rb[1] * d[2] - rb[2] * d[1]
            Jx[k, 4] = rb[2] * d[0] - rb[0] * d[2]
            Jx[k, 5] = rb[0] * d[1] - rb[1] * d[0]
        J[i] = 0.0
        if not _inverse6(Jx, Ji):
            J[i] = np.nan
            continue
        for k in range(6):
            for r in range(6):
                c = Ji[r, k]
                J[i, r, cols[k, 3]] = c
                for j in range(3):
                    J[i, r, cols[k, j]] = c * u[k, j]
                    J[i, r, cols[k, 4 + j]] = -c * ru[k, j]


def emjm(m, X, out=None):
    """The hexapod EMJM (N, 6, n) at poses X (N, 6), into ``out`` if given."""
    a, b, cols = hexapod_geometry(m)
    X = np.ascontiguousarray(X, dtype=float).reshape(-1, 6)
    J = np.empty((len(X), 6, m.n_errors)) if out is None else out
    emjm_into(X, a, b, cols, J)
    return J
