"""Helpers the generated kernels call (``codegen``): a 6 x 6 inverse and the condition
number of the dimensionless J_x. Plain scalar loops over fixed sizes. Units mm, rad.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

_OPT = dict(cache=True, error_model="numpy", fastmath={"contract"})


# pi / 2 = PIO2_1 + PIO2_2 + PIO2_2T to about 1e-37 (fdlibm's pio2_1, pio2_2 and pio2_2t):
# the first two have 33 significant bits, so k * PIO2_1 and k * PIO2_2 are exact below 2^20
_PIO2_1, _PIO2_2, _PIO2_2T = 1.57079632673412561417e+00, 6.07710050630396597660e-11, \
    2.02226624879595063154e-21


@njit(**_OPT)
def cos_sin(x):
    """(cos x, sin x) to 1 ulp in one inlined call, where libm takes two: the kernels take
    a cosine and a sine of every joint angle at every evaluation. Reduced by the
    nearest multiple k of pi / 2 (Cody-Waite, exact for |x| < 1e5: libm beyond), fdlibm's
    minimax polynomials on |r| <= pi / 4, the quadrant by two swaps (no table, no branch
    a joint's steady angle mispredicts)."""
    if not abs(x) < 1e5:
        return np.cos(x), np.sin(x)
    k = np.rint(x * 0.63661977236758134308)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_2T
    z = r * r
    s = r + r * z * (-1.66666666666666324348e-01 + z * (8.33333333332248946124e-03 + z * (
        -1.98412698298579493134e-04 + z * (2.75573137070700676789e-06 + z * (
            -2.50507602534068634195e-08 + z * 1.58969099521155010221e-10)))))
    c = 1.0 - 0.5 * z + z * z * (4.16666666666666019037e-02 + z * (
        -1.38888888888741095749e-03 + z * (2.48015872894767294178e-05 + z * (
            -2.75573143513906633035e-07 + z * (2.08757232129817482790e-09
                                               + z * -1.13596475577881948265e-11)))))
    n = int(k)
    if n & 1:
        c, s = -s, c
    if n & 2:
        c, s = -c, -s
    return c, s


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
    sqrt(max / min eigenvalue) of H), as the general kernel gives it: exact if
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


@njit(**_OPT, inline="always")
def rot(a, th, out):
    """out = Rot(a, th) (3 x 3), a a unit vector (Rodrigues)."""
    c, s = cos_sin(th)
    C = 1.0 - c
    x, y, z = a[0], a[1], a[2]
    out[0, 0], out[0, 1], out[0, 2] = c + x * x * C, x * y * C - z * s, x * z * C + y * s
    out[1, 0], out[1, 1], out[1, 2] = y * x * C + z * s, c + y * y * C, y * z * C - x * s
    out[2, 0], out[2, 1], out[2, 2] = z * x * C - y * s, z * y * C + x * s, c + z * z * C


@njit(**_OPT, inline="always")
def mul3(A, B, out):
    """out = A @ B (3 x 3; out is neither A nor B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(**_OPT)
def angle_about(a, p, q):
    """The angle th (rad) with Rot(a, th) p parallel to q in the plane normal to a (Paden-
    Kahan subproblem 1): atan2(a . (p x q), p . q - (a . p)(a . q))."""
    ap = a[0] * p[0] + a[1] * p[1] + a[2] * p[2]
    aq = a[0] * q[0] + a[1] * q[1] + a[2] * q[2]
    cx = p[1] * q[2] - p[2] * q[1]
    cy = p[2] * q[0] - p[0] * q[2]
    cz = p[0] * q[1] - p[1] * q[0]
    pq = p[0] * q[0] + p[1] * q[1] + p[2] * q[2]
    return np.arctan2(a[0] * cx + a[1] * cy + a[2] * cz, pq - ap * aq)


@njit(**_OPT)
def near(th, home):
    """th + 2 pi k closest to home (the continuation's branch of an angle)."""
    return home + (th - home + np.pi) % (2.0 * np.pi) - np.pi


@njit(**_OPT)
def u_angles(v, a1, b2, w, branch, z, t):
    """(th1, th2) with Rot(a1, th1) Rot(b2, th2) w = v (unit vectors, a1 perpendicular to
    b2; Paden-Kahan subproblem 2): z = (a1 . v) a1 + (b2 . w) b2 + g (a1 x b2), g of the
    sign ``branch``; z, t: (3,) scratch. Returns (th1, th2, |Rot Rot w - v|)."""
    al = a1[0] * v[0] + a1[1] * v[1] + a1[2] * v[2]
    be = b2[0] * w[0] + b2[1] * w[1] + b2[2] * w[2]
    g = branch * np.sqrt(max(1.0 - al * al - be * be, 0.0))
    t[0] = a1[1] * b2[2] - a1[2] * b2[1]
    t[1] = a1[2] * b2[0] - a1[0] * b2[2]
    t[2] = a1[0] * b2[1] - a1[1] * b2[0]
    for i in range(3):
        z[i] = al * a1[i] + be * b2[i] + g * t[i]
    th2 = angle_about(b2, w, z)
    th1 = angle_about(a1, z, v)
    return th1, th2, abs(1.0 - al * al - be * be - g * g)


@njit(**_OPT)
def s_angles(M, e1, e2, e3, delta, branch, W):
    """(phi1, phi2, phi3, max |Rot Rot Rot - M|) with Rot(e1, phi1) Rot(e2, phi2) Rot(e3,
    phi3) = M, e2 perpendicular to e1 and e3 (Davenport angles): e1 . M e3 = cos(phi2 -
    delta), delta = atan2(e1 . (e2 x e3), e1 . e3), phi2 on the side ``branch`` of delta;
    W: (4, 3, 3) scratch."""
    c = 0.0
    for i in range(3):
        for j in range(3):
            c += e1[i] * M[i, j] * e3[j]
    phi2 = delta + branch * np.arccos(min(max(c, -1.0), 1.0))
    R2, t, q = W[0], W[1, 0], W[1, 1]
    rot(e2, phi2, R2)
    for i in range(3):                  # t = Rot(e2, phi2) e3, q = M e3
        t[i] = R2[i, 0] * e3[0] + R2[i, 1] * e3[1] + R2[i, 2] * e3[2]
        q[i] = M[i, 0] * e3[0] + M[i, 1] * e3[1] + M[i, 2] * e3[2]
    phi1 = angle_about(e1, t, q)
    for i in range(3):                  # t = Rot(e2, -phi2) e1 = R2^T e1, q = M^T e1
        t[i] = R2[0, i] * e1[0] + R2[1, i] * e1[1] + R2[2, i] * e1[2]
        q[i] = M[0, i] * e1[0] + M[1, i] * e1[1] + M[2, i] * e1[2]
    phi3 = angle_about(e3, q, t)
    rot(e1, phi1, W[2])
    mul3(W[2], R2, W[3])
    rot(e3, phi3, W[2])
    mul3(W[3], W[2], R2)
    err = 0.0
    for i in range(3):
        for j in range(3):
            err = max(err, abs(R2[i, j] - M[i, j]))
    return phi1, phi2, phi3, err


@njit(**_OPT)
def leg_ik(R, p, A, RF, a1, b2, w, Q12, a2, QPS, CA, e1, e2, e3, delta, bu, bs, home, idx,
           Qn, W):
    """All joint values of one U-P-S leg at the EE pose (R, p) into Qn at idx (U1, U2, P,
    S1, S2, S3), each angle on the branch of its home value ``home``; the constants are
    the generator's (docs in ``codegen``: A the U centre, RF the frame at A before the
    U, u = RF Rot(a1) Rot(b2) w, the S frame Rs = RF Rot(a1) Q12 Rot(a2) QPS, M = Rs^T R
    CA). Returns the closure residual (mm): |U direction - u| l and |S - M| l."""
    d, v = W[4, 0], W[4, 1]
    for i in range(3):
        d[i] = p[i] + R[i, 0] * CA[3, 0] + R[i, 1] * CA[3, 1] + R[i, 2] * CA[3, 2] - A[i]
    l = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    for i in range(3):
        d[i] /= l
    for i in range(3):
        v[i] = RF[0, i] * d[0] + RF[1, i] * d[1] + RF[2, i] * d[2]
    th1, th2, eu = u_angles(v, a1, b2, w, bu, W[4, 2], W[5, 0])
    Qn[idx[0]], Qn[idx[1]], Qn[idx[2]] = near(th1, home[0]), near(th2, home[1]), l
    rot(a1, th1, W[0])
    mul3(RF, W[0], W[1])
    mul3(W[1], Q12, W[2])
    rot(a2, th2, W[0])
    mul3(W[2], W[0], W[1])
    mul3(W[1], QPS, W[2])               # Rs
    for i in range(3):                  # M = Rs^T (R CA)
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += W[2, k, i] * (R[k, 0] * CA[0, j] + R[k, 1] * CA[1, j] + R[k, 2] * CA[2, j])
            W[3, i, j] = s
    f1, f2, f3, es = s_angles(W[3], e1, e2, e3, delta, bs, W[6:10])
    Qn[idx[3]], Qn[idx[4]], Qn[idx[5]] = near(f1, home[3]), near(f2, home[4]), near(f3, home[5])
    return max(eu, es) * l


@njit(**_OPT, inline="always")
def place(F, P, S):
    """F <- F @ P (4 x 4 rigid transforms; S: (4, 4) scratch)."""
    for i in range(3):
        for j in range(4):
            S[i, j] = F[i, 0] * P[0, j] + F[i, 1] * P[1, j] + F[i, 2] * P[2, j] + (
                F[i, 3] if j == 3 else 0.0)
    for i in range(3):
        for j in range(4):
            F[i, j] = S[i, j]


@njit(**_OPT, inline="always")
def move(F, motion, v, S):
    """F <- F @ exp(v e_motion): a translation along (0..2) or rotation about (3..5) F's
    own axis, v mm or rad."""
    if motion < 3:
        for i in range(3):
            F[i, 3] += F[i, motion] * v
        return
    k = motion - 3
    a, b = (k + 1) % 3, (k + 2) % 3
    c, s = cos_sin(v)
    for i in range(3):
        x, y = F[i, a], F[i, b]
        F[i, a], F[i, b] = c * x + s * y, c * y - s * x


@njit(**_OPT)
def fk_newton(R, p, A, CA, L, tol, maxit, W, Jx, Ji, S, f):
    """Exact FK of six point-constraint legs: Newton on |p + R b_i - A_i| = L_i (b_i =
    CA[i, 3], EE axes) from (R, p) in place, J_x rows (u_i, R b_i x u_i), the rotation
    updated by exp(dth) on the left (base axes). Returns max |residual| (mm)."""
    worst = np.inf
    for it in range(maxit + 1):
        worst = 0.0
        for i in range(6):
            bx, by, bz = CA[i, 3, 0], CA[i, 3, 1], CA[i, 3, 2]
            rx = R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz
            ry = R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz
            rz = R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz
            dx, dy, dz = p[0] + rx - A[i, 0], p[1] + ry - A[i, 1], p[2] + rz - A[i, 2]
            l = np.sqrt(dx * dx + dy * dy + dz * dz)
            f[i] = l - L[i]
            worst = max(worst, abs(f[i]))
            ux, uy, uz = dx / l, dy / l, dz / l
            Jx[i, 0], Jx[i, 1], Jx[i, 2] = ux, uy, uz
            Jx[i, 3], Jx[i, 4], Jx[i, 5] = ry * uz - rz * uy, rz * ux - rx * uz, rx * uy - ry * ux
        if worst < tol or it == maxit or not inverse6(Jx, S, Ji):
            break
        w = W[0, 0]
        for r in range(6):
            s = 0.0
            for i in range(6):
                s -= Ji[r, i] * f[i]
            if r < 3:
                p[r] += s
            else:
                w[r - 3] = s
        th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if th > 0.0:
            for i in range(3):
                w[i] /= th
            rot(w, th, W[1])
            mul3(W[1], R, W[2])
            for i in range(3):
                for j in range(3):
                    R[i, j] = W[2, i, j]
    return worst


@njit(**_OPT, inline="always")
def eye4(F):
    for i in range(4):
        for j in range(4):
            F[i, j] = 1.0 if i == j else 0.0


@njit(**_OPT, inline="always")
def frame_a(F, A, RF):
    """A, RF <- F's origin and rotation (a leg's U frame with errors)."""
    for i in range(3):
        A[i] = F[i, 3]
        for j in range(3):
            RF[i, j] = F[i, j]


@njit(**_OPT, inline="always")
def frame_ca(F, QT, CA):
    """CA <- (F's rotation QT; F's origin): a leg's EE-side frame with errors, as leg_ik
    and fk_newton read it."""
    for i in range(3):
        CA[3, i] = F[i, 3]
        for j in range(3):
            CA[i, j] = F[i, 0] * QT[0, j] + F[i, 1] * QT[1, j] + F[i, 2] * QT[2, j]


# ---------------------------------------------------------------- the general kernels' blocks
PIV = 1e-13         # pivot below which a normalized column counts as dependent
_FLAT = dict(_OPT, _nrt=False)      # no reference counting: nothing here allocates

# One thread's scratch of a generated general kernel (its ``work(G)`` allocates one for a
# model): residuals r, Jacobian Jm, normal equations H b cn, the last accepted state (qs Fs
# Rs ps), the EMJM's passive twists P, M, B (K after emjm_gain), the dimensionless M Hc,
# -M^-1 Mi, the error slots' twists T and frames Fb, the exact FK's error transforms Eg,
# the point constraints' rotations Ms, the model's run-time constants G; a pose's EE pose
# Re pe, its task coordinates xs, error vector gs, joints and free coordinates u, actuator
# start q0, an unread x1. One class for every generated module: numba's dispatcher keys a
# namedtuple argument's type on its fields, so a class per module made the second model a
# process ran find the first's type and take the slow path on every call.
Work = namedtuple("Work", ["r", "Jm", "H", "b", "cn", "qs", "Fs", "Rs", "ps", "ax", "P",
                           "M", "B", "Hc", "Mi", "T", "Fb", "Eg", "Ms", "G", "Re", "pe", "xs",
                           "gs", "u", "q0", "x1"])


@njit(**_FLAT)
def copy(dst, src):
    """dst[...] = src, 1-D or 2-D (plain loops: broadcasting compiles slowly)."""
    for i in range(src.shape[0]):
        if src.ndim == 1:
            dst[i] = src[i]
        else:
            for j in range(src.shape[1]):
                dst[i, j] = src[i, j]


@njit(**_FLAT)
def chol(H, n):
    """In-place lower Cholesky factor of the SPD H[:n, :n] (read on and below the
    diagonal), the diagonal holding the factor's reciprocals (multiplications, not
    divisions, in the solves); a pivot below PIV (a dependent column) gives a zero column.
    Row by row: every inner product runs over two contiguous rows."""
    for j in range(n):
        Hj = H[j]
        d = Hj[j]
        for k in range(j):
            d -= Hj[k] * Hj[k]
        d = 1.0 / np.sqrt(d) if d > PIV else 0.0
        Hj[j] = d
        for i in range(j + 1, n):
            Hi = H[i]
            s = Hi[j]
            for k in range(j):
                s -= Hi[k] * Hj[k]
            Hi[j] = s * d


@njit(**_FLAT)
def predict(gr, x, u, dx, order):
    """u = the nearest grid node's solution plus its step to x of ``order`` 0, 1 or 2 (dx:
    scratch); is the node usable? (The Hessians are most of the time: 26 x 5 x 5 numbers
    a pose for pkmt5, where a closed form only needs the node for its branches.)"""
    node, d = 0, x.shape[0]
    for k in range(d):
        i = int(np.rint((x[k] - gr.lo[k]) / gr.step[k]))
        node = node * gr.n[k] + min(max(i, 0), gr.n[k] - 1)
    Un, Dn, Hn = gr.U[node], gr.D[node], gr.H[node]
    for k in range(d):
        dx[k] = x[k] - gr.X[node, k]
    for a in range(u.shape[0]):
        s, Da, Ha = Un[a], Dn[a], Hn[a]
        for k in range(d if order > 0 else 0):
            t, Hak = 0.0, Ha[k]
            for l in range(d if order > 1 else 0):
                t += Hak[l] * dx[l]
            s += (Da[k] + 0.5 * t) * dx[k]
        u[a] = s
    return gr.ok[node] != 0


@njit(**_FLAT)
def cond6(H, A):
    """sqrt(max/min eigenvalue) of the symmetric 6x6 H[:6, :6] (inf unless positive
    definite), by cyclic Jacobi rotations on its copy in A (6, 6) (no allocation: the
    kernels count no references). Jacobi's eigenvalues carry errors of about eps times the
    largest one; sweeps stop once the off-diagonal part is below 1e-30 of the diagonal's."""
    for i in range(6):
        for j in range(6):
            A[i, j] = H[i, j]
    for sweep in range(50):
        off, dia = 0.0, 0.0
        for p in range(6):
            dia += A[p, p] * A[p, p]
            for q in range(p + 1, 6):
                off += A[p, q] * A[p, q]
        if not off > 1e-30 * dia:
            break
        for p in range(5):
            for q in range(p + 1, 6):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                th = (A[q, q] - A[p, p]) / (2.0 * apq)
                # the smaller rotation that zeroes A[p, q] (1 / (2 th) past th^2 overflow)
                t = (1.0 / (abs(th) + np.sqrt(th * th + 1.0)) if abs(th) < 1e150
                     else 0.5 / abs(th))
                t = -t if th < 0.0 else t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(6):
                    akp, akq = A[k, p], A[k, q]
                    A[k, p], A[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(6):
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k], A[q, k] = c * apk - s * aqk, s * apk + c * aqk
    lo, hi = A[0, 0], A[0, 0]
    for p in range(1, 6):
        lo, hi = min(lo, A[p, p]), max(hi, A[p, p])
    return np.sqrt(hi / lo) if lo > 0.0 else np.inf


@njit(**_FLAT)
def ee_step(Ree, pee, b, cn, k0, ax):
    """The EE pose moved by the twist (v, w) = b[k0:k0 + 6] cn[k0:k0 + 6] at O': p += v,
    Rot(w) Ree = Ree Rot(Ree^T w); ax (3,), scratch."""
    w0, w1, w2 = b[k0 + 3] * cn[k0 + 3], b[k0 + 4] * cn[k0 + 4], b[k0 + 5] * cn[k0 + 5]
    wn = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    for i in range(3):
        pee[i] += b[k0 + i] * cn[k0 + i]
        ax[i] = (Ree[0, i] * w0 + Ree[1, i] * w1 + Ree[2, i] * w2) / max(wn, 1e-300)
    c, s = cos_sin(wn)
    x, y, z, C = ax[0], ax[1], ax[2], 1.0 - c
    m00, m01, m02 = c + x * x * C, x * y * C - z * s, x * z * C + y * s
    m10, m11, m12 = y * x * C + z * s, c + y * y * C, y * z * C - x * s
    m20, m21, m22 = z * x * C - y * s, z * y * C + x * s, c + z * z * C
    for r in range(3):
        a0, a1, a2 = Ree[r, 0], Ree[r, 1], Ree[r, 2]
        Ree[r, 0] = a0 * m00 + a1 * m10 + a2 * m20
        Ree[r, 1] = a0 * m01 + a1 * m11 + a2 * m21
        Ree[r, 2] = a0 * m02 + a1 * m12 + a2 * m22


@njit(**_FLAT)
def emjm_gain(M, B, nrow, L, H, Hc, Mi):
    """K = -M^-1 B^T into B's rows (nrow of them) per closure row block, from M = sum A^T
    N A; Hc = D M D (D = diag(1, 1, 1, 1/L, 1/L, 1/L), dimensionless). Returns sqrt(tr Hc
    tr Hc^-1), an upper bound of its condition number (inf on a dependent column). Hc^-1 =
    W^T W with W = L^-1 of Hc's Cholesky factor, W kept transposed in H's upper triangle."""
    tr, tri_ = 0.0, 0.0
    for i in range(6):
        for j in range(6):
            Hc[i, j] = H[i, j] = M[i, j] / ((L if i >= 3 else 1.0) * (L if j >= 3 else 1.0))
        tr += Hc[i, i]
    chol(H, 6)
    for j in range(6):              # W[:, j] = L^-1 e_j into H[j, j:]
        tri_ = tri_ if H[j, j] > 0 else np.inf
        Hj = H[j]
        for i in range(j + 1, 6):
            Hi, s = H[i], 0.0
            for k in range(j, i):
                s -= Hi[k] * Hj[k]
            Hj[i] = s * Hi[i]
    for a in range(6):              # Mi = -D (W^T W) D
        Ha = H[a]
        for b in range(a + 1):
            Hb, s = H[b], 0.0
            for k in range(a, 6):
                s += Ha[k] * Hb[k]
            tri_ += s if a == b else 0.0
            s = -s / ((L if a >= 3 else 1.0) * (L if b >= 3 else 1.0))
            Mi[a, b] = s
            Mi[b, a] = s
    for r in range(nrow):
        Br = B[r]
        b0, b1, b2, b3, b4, b5 = Br[0], Br[1], Br[2], Br[3], Br[4], Br[5]
        for i in range(6):
            Mr = Mi[i]
            Br[i] = Mr[0] * b0 + Mr[1] * b1 + Mr[2] * b2 + Mr[3] * b3 + Mr[4] * b4 + Mr[5] * b5
    return np.sqrt(tr * tri_)


@njit(**_FLAT)
def apply_errors(J, B, T, col, row):
    """J = sum over error slots k of K_k T[k] into column col[k], K_k the closure rows
    row[k]..row[k] + 5 of K (its columns in B's rows), T[k] the slot's weighted twist (v,
    L w); every slot's six terms in one sum (a translation's zero moment costs less than a
    branch), one store per entry of its column."""
    for i in range(6):
        for j in range(J.shape[1]):
            J[i, j] = 0.0
    for k in range(col.shape[0]):
        r0, c = row[k], col[k]
        t0, t1, t2, t3, t4, t5 = T[k, 0], T[k, 1], T[k, 2], T[k, 3], T[k, 4], T[k, 5]
        B0, B1, B2, B3, B4, B5 = B[r0], B[r0 + 1], B[r0 + 2], B[r0 + 3], B[r0 + 4], B[r0 + 5]
        for i in range(6):
            J[i, c] += (B0[i] * t0 + B1[i] * t1 + B2[i] * t2) + (B3[i] * t3 + B4[i] * t4
                                                                 + B5[i] * t5)


@njit(**_FLAT)
def fill(A, v):
    """Every entry of the 2-D A = v."""
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            A[i, j] = v


@njit(**_FLAT)
def slot_twists(Fb, pee, L, k_of, mo, sg, T):
    """The weighted twists T[s] = sg[s] (v, L w) at O' = pee of the error slots s: a
    rotation about (translation along) axis mo[s] % 3 of frame Fb[k_of[s]] (R row-major
    in [0:9], its origin in [9:12]; the frame before the slot's errors and motion). A loop
    over a table, not unrolled: a model's error slots cost its kernel no compile time."""
    for s in range(k_of.shape[0]):
        F, c = Fb[k_of[s]], mo[s] % 3
        a0, a1, a2 = F[c], F[3 + c], F[6 + c]
        f = sg[s]
        if mo[s] < 3:
            T[s, 0], T[s, 1], T[s, 2] = f * a0, f * a1, f * a2
            T[s, 3], T[s, 4], T[s, 5] = 0.0, 0.0, 0.0
        else:
            d0, d1, d2 = pee[0] - F[9], pee[1] - F[10], pee[2] - F[11]
            T[s, 0] = f * (a1 * d2 - a2 * d1)
            T[s, 1] = f * (a2 * d0 - a0 * d2)
            T[s, 2] = f * (a0 * d1 - a1 * d0)
            T[s, 3], T[s, 4], T[s, 5] = f * L * a0, f * L * a1, f * L * a2


@njit(**_FLAT)
def error_frames(g, ptr, mo, err, sg, E):
    """Each error-carrying element k's error transform E[k] = prod over its slots s of
    (translation along / rotation about axis mo[s] by sg[s] g[err[s]]), in slot order: R
    row-major in [0:9], p in [9:12] (ptr[k]..ptr[k+1]-1 its slots). Constant while the
    exact FK's Newton runs, so computed once a solve, and its frames read it as numbers."""
    for k in range(ptr.shape[0] - 1):
        Ek = E[k]
        for i in range(12):
            Ek[i] = 0.0
        Ek[0], Ek[4], Ek[8] = 1.0, 1.0, 1.0
        for s in range(ptr[k], ptr[k + 1]):
            v, m = sg[s] * g[err[s]], mo[s]
            if m < 3:                       # p += R[:, m] v
                Ek[9] += Ek[m] * v
                Ek[10] += Ek[3 + m] * v
                Ek[11] += Ek[6 + m] * v
            else:                           # R = R Rot(e_m, v): two columns turn
                i, j = (m - 2) % 3, (m - 1) % 3
                c, sn = cos_sin(v)
                for r in range(3):
                    a, b = Ek[3 * r + i], Ek[3 * r + j]
                    Ek[3 * r + i] = c * a + sn * b
                    Ek[3 * r + j] = c * b - sn * a


@njit(**_FLAT, inline="always")
def _turn_back(v0, v1, v2, k, a):
    """Rot(e_k, a)^T v: v turned by -a about the coordinate axis k."""
    x, y, z = (1.0 if k == 0 else 0.0), (1.0 if k == 1 else 0.0), (1.0 if k == 2 else 0.0)
    c, s = cos_sin(a)
    d = (x * v0 + y * v1 + z * v2) * (1.0 - c)
    return (v0 * c - (y * v2 - z * v1) * s + x * d, v1 * c - (z * v0 - x * v2) * s + y * d,
            v2 * c - (x * v1 - y * v0) * s + z * d)


@njit(**_FLAT)
def _third_angle(M, i, j, k, a, b):
    """c of Rot(e_i, a) Rot(e_j, b) Rot(e_k, c) = M (rad), given a and b: N = Rot(e_j,
    b)^T Rot(e_i, a)^T M turns about e_k; its column k + 1 gives the angle."""
    k1, k2 = (k + 1) % 3, (k + 2) % 3
    v0, v1, v2 = _turn_back(M[0, k1], M[1, k1], M[2, k1], i, a)
    v0, v1, v2 = _turn_back(v0, v1, v2, j, b)
    v = (v0, v1, v2)
    return np.arctan2(v[k2], v[k1])


@njit(**_OPT)
def euler_angles(M, i, j, k, s1, s2, s3, q, j1, j2, j3):
    """The angles q[j1], q[j2], q[j3] (rad) of three revolute joints about sign times the
    coordinate axes i, j, k (i != j != k) with Rot(s1 e_i, q1) Rot(s2 e_j, q2) Rot(s3 e_k,
    q3) = M, in closed form, on the branch nearest their values in q (the warm start), each
    angle the 2 pi turn nearest its start. At the lock (the first and last axes aligned)
    the first angle keeps its start."""
    a0, b0, c0 = s1 * q[j1], s2 * q[j2], s3 * q[j3]
    par = 1.0 if (j - i) % 3 == 1 else -1.0     # (i, j, the third) cyclic
    m = 3 - i - j               # the third axis
    if k != i:                  # Tait-Bryan: the middle angle from the corner entry
        cb = np.sqrt(M[i, i] ** 2 + M[i, j] ** 2)
        b = np.arctan2(par * M[i, m], cb)
        a = np.arctan2(-par * M[j, m], M[m, m]) if cb > 1e-9 else a0
        alt_b = np.pi - b
    else:                       # proper Euler: the middle angle from the diagonal
        sb = np.sqrt(M[i, j] ** 2 + M[i, m] ** 2)
        b = np.arctan2(sb, M[i, i])
        a = np.arctan2(M[j, i], -par * M[m, i]) if sb > 1e-9 else a0
        alt_b = -b
    c = _third_angle(M, i, j, k, a, b)
    best = np.inf
    for n in range(2):          # the two branches: (a, b, c) and (a + pi, the other b, c + pi)
        an = near(a + np.pi * n, a0)
        bn = near(b if n == 0 else alt_b, b0)
        cn = near(c + np.pi * n, c0)
        dist = (an - a0) ** 2 + (bn - b0) ** 2 + (cn - c0) ** 2
        if dist < best:
            best = dist
            q[j1], q[j2], q[j3] = s1 * an, s2 * bn, s3 * cn
