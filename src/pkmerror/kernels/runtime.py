"""Helpers the generated kernels call (``codegen``): a 6 x 6 inverse and the condition
number of the dimensionless J_x. Plain scalar loops over fixed sizes. Units mm, rad.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_OPT = dict(cache=True, error_model="numpy", fastmath={"contract"})


@njit(**_OPT)
def inverse6(A, S, Ai):
    """Ai = A^-1 (6 x 6) by Gauss-Jordan with partial pivoting, A kept (S: scratch copy);
    False (Ai undefined) if a pivot vanishes."""
    for i in range(6):
        for j in range(6):
            S[i, j] = A[i, j]
            Ai[i, j] = 1.0 if i == j else 0.0
    for c in range(6):
        piv, best = c, abs(S[c, c])
        for r in range(c + 1, 6):
            if abs(S[r, c]) > best:
                piv, best = r, abs(S[r, c])
        if not best > 0.0:
            return False
        if piv != c:
            for j in range(6):
                S[c, j], S[piv, j] = S[piv, j], S[c, j]
                Ai[c, j], Ai[piv, j] = Ai[piv, j], Ai[c, j]
        inv = 1.0 / S[c, c]
        for j in range(6):
            S[c, j] *= inv
            Ai[c, j] *= inv
        for r in range(6):
            f = S[r, c]
            if r != c and f != 0.0:
                for j in range(6):
                    S[r, j] -= f * S[c, j]
                    Ai[r, j] -= f * Ai[c, j]
    return True


@njit(**_OPT)
def condition(Jx, Ji, L, exact, sing, H, wn):
    """Condition number of the dimensionless J_x (rows (f, m / L) normalized: H = W^T W,
    sqrt(max / min eigenvalue) of H), as the interpreter kernel gives it: exact if
    ``exact`` or where the bound sqrt(tr H tr H^-1) (in [cond, 6 cond]) exceeds ``sing``,
    else that bound. Ji = J_x^-1; H (6, 6), wn (6,): scratch."""
    for i in range(6):
        s = 0.0
        for j in range(6):
            v = Jx[i, j] / (L if j >= 3 else 1.0)
            s += v * v
        wn[i] = np.sqrt(s)
    tri = 0.0                   # tr H^-1 = |W^-1|_F^2, W^-1 = D^-1 J_x^-1 diag(wn)
    for r in range(6):
        for i in range(6):
            v = Ji[r, i] * wn[i] * (L if r >= 3 else 1.0)
            tri += v * v
    bound = np.sqrt(6.0 * tri)
    if not exact and bound <= sing:
        return bound
    for a in range(6):
        for b in range(6):
            s = 0.0
            for i in range(6):
                s += (Jx[i, a] / (L if a >= 3 else 1.0)) * (Jx[i, b] / (L if b >= 3 else 1.0)) \
                    / (wn[i] * wn[i])
            H[a, b] = s
    ev = np.linalg.eigvalsh(H)
    return np.sqrt(ev[5] / ev[0]) if ev[0] > 0 else np.inf
