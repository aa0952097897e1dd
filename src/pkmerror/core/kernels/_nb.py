"""The numba kernels, one pose at a time on the flat arrays of ``compile_model``, with the
reference routes' equations: frames T = T_parent P E(g) M(q); closure residuals (v, L w) at
O' with Ta = exp(xi) Tb; Levenberg-Marquardt on column-normalized normal equations; the
EMJM by the projector onto each limb's left null space of its passive twists. A dependent
column (idle spin, gimbal lock) gets a zero pivot, the factor spanning the same space. Hot
helpers take arrays, not the model tuple: numba passes a tuple by value, every array's
fields pushed (the per-evaluation helpers, which must take it, are inlined in numba's IR).
They count no references (``_nrt=False``); divisions are guarded, so numpy's error model
(no zero-division checks, which stop vectorization); multiply-adds fused (fastmath
"contract" alone, no reassociation). Units mm, rad.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

# the helpers the generated kernels share (one copy of each)
from pkmerror.core.kernels.runtime import copy as _cp, cond6 as _cond, predict as _predict, tri as _tri

_PIV = 1e-13        # pivot below which a normalized column counts as dependent
_BLOCKS = 512       # pose blocks of a batch (numba's threads take them dynamically)
_OPT = dict(cache=True, error_model="numpy", fastmath={"contract"})    # every kernel


@njit(**_OPT, _nrt=False)
def _rotate(R, e, k, sg, ax, ia, q):
    """R[e] <- R[e] @ Rot(axis, q): local axis k (sign sg), or ax[ia] if k < 0 (indices,
    not views: a view costs reference counting)."""
    c, s = np.cos(q), np.sin(q)
    if k >= 0:
        i, j, s = (k + 1) % 3, (k + 2) % 3, s * sg
        for r in range(3):
            a, b = R[e, r, i], R[e, r, j]
            R[e, r, i], R[e, r, j] = c * a + s * b, c * b - s * a
        return
    x, y, z, C = ax[ia, 0], ax[ia, 1], ax[ia, 2], 1.0 - c
    m00, m01, m02 = c + x * x * C, x * y * C - z * s, x * z * C + y * s
    m10, m11, m12 = y * x * C + z * s, c + y * y * C, y * z * C - x * s
    m20, m21, m22 = z * x * C - y * s, z * y * C + x * s, c + z * z * C
    for r in range(3):
        a0, a1, a2 = R[e, r, 0], R[e, r, 1], R[e, r, 2]
        R[e, r, 0] = a0 * m00 + a1 * m10 + a2 * m20
        R[e, r, 1] = a0 * m01 + a1 * m11 + a2 * m21
        R[e, r, 2] = a0 * m02 + a1 * m12 + a2 * m22


@njit(**_OPT, _nrt=False, inline="always")
def _frames(cm, e0, e1, Ree, pee, q, g, use_g, Rf, pf, Rp, pp):
    """Frames of elements e0..e1-1 after motion (Rf, pf) and before errors and motion (Rp,
    pp: where nominal error slots act); Rf, pf slots ne, ne + 1: the base and the EE."""
    ne = cm.e_par.shape[0]
    for i in range(3):
        pf[ne, i], pf[ne + 1, i] = 0.0, pee[i]
        for j in range(3):
            Rf[ne, i, j], Rf[ne + 1, i, j] = 1.0 if i == j else 0.0, Ree[i, j]
    for e in range(e0, e1):
        par, rid = cm.e_pi[e], cm.e_rid[e]      # most placements turn nothing: a copy
        for i in range(3):
            r0, r1, r2 = Rf[par, i, 0], Rf[par, i, 1], Rf[par, i, 2]
            for j in range(3):
                Rp[e, i, j] = Rf[par, i, j] if rid else (
                    r0 * cm.e_R[e, 0, j] + r1 * cm.e_R[e, 1, j] + r2 * cm.e_R[e, 2, j])
                Rf[e, i, j] = Rp[e, i, j]
            pp[e, i] = pf[par, i] + r0 * cm.e_t[e, 0] + r1 * cm.e_t[e, 1] + r2 * cm.e_t[e, 2]
            pf[e, i] = pp[e, i]
        for s in range(cm.s_ptr[e], cm.s_ptr[e + 1] if use_g else cm.s_ptr[e]):
            v, mo = cm.s_sg[s] * g[cm.s_err[s]], cm.s_mo[s]
            if mo < 3:
                for i in range(3):
                    pf[e, i] += Rf[e, i, mo] * v
            elif v != 0.0:
                _rotate(Rf, e, mo - 3, 1.0, cm.e_ax, e, v)
        if cm.e_kind[e] == 1:
            _rotate(Rf, e, cm.e_k[e], cm.e_ksg[e], cm.e_ax, e, q[cm.e_joint[e]])
        elif cm.e_kind[e] == 2:
            qv, ax = q[cm.e_joint[e]], cm.e_ax[e]
            for i in range(3):
                pf[e, i] += qv * (Rf[e, i, 0] * ax[0] + Rf[e, i, 1] * ax[1] + Rf[e, i, 2] * ax[2])


@njit(**_OPT, _nrt=False)
def _tw(rot, R, p, e, ax, ia, x, sign, L, out):
    """Weighted unit twist sign (v, L w) at x: rotation about (translation along) axis
    ax[ia] of frame (R[e], p[e])."""
    a0, a1, a2 = (R[e, 0, 0] * ax[ia, 0] + R[e, 0, 1] * ax[ia, 1] + R[e, 0, 2] * ax[ia, 2],
                  R[e, 1, 0] * ax[ia, 0] + R[e, 1, 1] * ax[ia, 1] + R[e, 1, 2] * ax[ia, 2],
                  R[e, 2, 0] * ax[ia, 0] + R[e, 2, 1] * ax[ia, 1] + R[e, 2, 2] * ax[ia, 2])
    d0, d1, d2 = x[0] - p[e, 0], x[1] - p[e, 1], x[2] - p[e, 2]
    out[0], out[1], out[2] = (sign * a0, sign * a1, sign * a2) if not rot else (
        sign * (a1 * d2 - a2 * d1), sign * (a2 * d0 - a0 * d2), sign * (a0 * d1 - a1 * d0))
    out[3], out[4], out[5] = (0.0, 0.0, 0.0) if not rot else (sign * L * a0, sign * L * a1,
                                                              sign * L * a2)


@njit(**_OPT, _nrt=False)
def _chol(H, n, f):
    """In-place lower Cholesky factor of SPD H (unit diagonal scale), the diagonal holding
    the reciprocals of the factor's (multiplications, not divisions, in _tri); a dependent
    column (pivot below _PIV) gets a zero column. Row i of H is zero left of column f[i] (a
    limb block; its factor is too)."""
    for j in range(n):
        d = H[j, j]
        for k in range(f[j], j):
            d -= H[j, k] * H[j, k]
        H[j, j] = d = 1.0 / np.sqrt(d) if d > _PIV else 0.0
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(max(f[i], f[j]), j):
                s -= H[i, k] * H[j, k]
            H[i, j] = s * d if d > 0 else 0.0


@njit(**_OPT, _nrt=False, inline="always")
def _ee_pose(cm, x, F, Ree, pee, fa, fp, fk):
    """EE pose from task coordinates x and free ones F by the pose spec; per motion a free
    coordinate drives: its base axis fa, origin fp before it, whether it turns fk."""
    Ree[:, :], pee[:] = 0.0, 0.0
    Ree[0, 0] = Ree[1, 1] = Ree[2, 2] = 1.0
    for s in range(cm.p_mo.shape[0]):
        src, mo = cm.p_src[s], cm.p_mo[s]
        v = x[cm.p_idx[s]] if src == 0 else (F[cm.p_idx[s]] if src == 1 else cm.p_val[s])
        if src == 1:
            fk[s] = mo >= 3
            for i in range(3):
                fa[s, i], fp[s, i] = Ree[i, mo % 3], pee[i]
        if mo < 3:
            for i in range(3):
                pee[i] += Ree[i, mo] * v
        else:
            _rotate(Ree.reshape((1, 3, 3)), 0, mo - 3, 1.0, fa, 0, v)


@njit(**_OPT, _nrt=False, inline="always")
def _eval(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, use_g, tol, W):
    """Weighted residuals r (mm) of the closures of limbs l0..l1-1, and unless all are below
    tol their Jacobian; ``mode`` 0: EE fixed, 1: EE from x and free coordinates F (columns
    nuj..), 2: EE twist (columns nuj..nuj+5). Returns (cost, max |r|)."""
    Rf, pf, Rp, pp, r, Jm, fa, fp, fk, t, I3, L = W[0], W[1], W[2], W[3], W[4], W[5], \
        W[6], W[7], W[8], W[12], W[18], cm.L
    if mode == 1:
        _ee_pose(cm, x, F, Ree, pee, fa, fp, fk)
    _frames(cm, cm.l_eptr[l0], cm.l_eptr[l1], Ree, pee, q, g, use_g, Rf, pf, Rp, pp)
    c0, c1 = cm.l_cptr[l0], cm.l_cptr[l1]
    cost, rmax = 0.0, 0.0
    for c in range(c0, c1):
        a, b, r0 = cm.c_a[c], cm.c_b[c], 6 * (c - c0)
        w0, w1, w2, cs = 0.0, 0.0, 0.0, -0.5
        for j in range(3):
            w0 += Rf[b, 1, j] * Rf[a, 2, j] - Rf[b, 2, j] * Rf[a, 1, j]
            w1 += Rf[b, 2, j] * Rf[a, 0, j] - Rf[b, 0, j] * Rf[a, 2, j]
            w2 += Rf[b, 0, j] * Rf[a, 1, j] - Rf[b, 1, j] * Rf[a, 0, j]
            for i in range(3):
                cs += 0.5 * Rf[a, i, j] * Rf[b, i, j]
        # w = 2 sin(th) axis; scaled to th axis (the log), so that a half turn is no zero
        sn = 0.5 * np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        sc = 0.5 * (np.arctan2(sn, cs) / sn if sn > 1e-12 else 1.0)
        w0, w1, w2 = sc * w0, sc * w1, sc * w2
        d0, d1, d2 = pee[0] - pf[b, 0], pee[1] - pf[b, 1], pee[2] - pf[b, 2]
        r[r0] = pf[a, 0] - pf[b, 0] + w1 * d2 - w2 * d1
        r[r0 + 1] = pf[a, 1] - pf[b, 1] + w2 * d0 - w0 * d2
        r[r0 + 2] = pf[a, 2] - pf[b, 2] + w0 * d1 - w1 * d0
        r[r0 + 3], r[r0 + 4], r[r0 + 5] = L * w0, L * w1, L * w2
        for i in range(6):
            cost += r[r0 + i] ** 2
            rmax = max(rmax, abs(r[r0 + i]))
    if rmax < tol:
        return cost, rmax
    nu = nuj + (cm.nf if mode == 1 else (6 if mode == 2 else 0))
    Jm[:6 * (c1 - c0), :nu] = 0.0
    for c in range(c0, c1):
        r0, ee = 6 * (c - c0), cm.c_ee[c]
        for k in range(cm.c_jptr[c], cm.c_jptr[c + 1]):
            e = cm.c_jel[k]
            col = ucol[cm.e_joint[e]]
            if col >= 0:
                _tw(cm.e_kind[e] == 1, Rf, pf, e, cm.e_ax, e, pee, cm.c_jsg[k], L, t)
                for i in range(6):
                    Jm[r0 + i, col] += t[i]
        if ee != 0 and mode == 2:
            for i in range(6):
                Jm[r0 + i, nuj + i] += ee * (L if i >= 3 else 1.0)
        for s in range(cm.p_mo.shape[0] if ee != 0 and mode == 1 else 0):
            if cm.p_src[s] == 1:
                _tw(fk[s] != 0, I3, fp, s, fa, s, pee, ee, L, t)
                for i in range(6):
                    Jm[r0 + i, nuj + cm.p_idx[s]] += t[i]
    return cost, rmax


@njit(**_OPT, _nrt=False)
def _solve(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, use_g, tol, maxit, W):
    """Levenberg-Marquardt on the closures of limbs l0..l1-1 from (q, F, Ree, pee) in
    place (a step that raises the cost is undone, damped harder): the max residual, mm."""
    r, Jm, H, b, cn, lo, f = W[4], W[5], W[9], W[10], W[11], W[19], W[20]
    nu = nuj + (cm.nf if mode == 1 else (6 if mode == 2 else 0))
    nrow = 6 * (cm.l_cptr[l1] - cm.l_cptr[l0])
    # a joint's column is non-zero in its limb's rows only: a block-sparse Cholesky (f: the
    # first column of its limb's block; EE columns come last)
    lo[:nu], f[:nu] = -1, 0
    for li in range(l0, l1):
        for j in range(cm.l_jptr[li], cm.l_jptr[li + 1]):
            if ucol[j] >= 0:
                lo[ucol[j]] = li
    for k in range(1, nuj):
        f[k] = f[k - 1] if lo[k] == lo[k - 1] else k
    qs, Fs, Rs, ps = W[22], W[23], W[24], W[25]                 # the last accepted state
    lam, cost, rmax, undone = 1e-12, np.inf, np.inf, False
    for it in range(maxit + 1):
        c2, r2 = _eval(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, use_g, tol, W)
        if c2 > cost * (1.0 + 1e-12) + 1e-300:          # worse: undo, damp harder
            _cp(q, qs), _cp(F, Fs), _cp(Ree, Rs), _cp(pee, ps)
            lam, undone = max(lam * 10.0, 1e-6), True
            continue
        cost, rmax = c2, r2
        lam, undone = (lam if undone else max(lam * 0.3, 1e-12)), False
        if rmax < tol or it == maxit:
            break
        # J^T J (the whole square) and -J^T r row by row, scaled to unit columns (cn: the
        # reciprocal scales, zero columns 1); inner loops from 0 (no wrapping: they vectorize)
        H[:nu, :nu], b[:nu] = 0.0, 0.0
        for i in range(nrow):
            ri, Ji = r[i], Jm[i]
            for k in range(nu):
                a, Hk = Ji[k], H[k]
                if a != 0.0:
                    b[k] -= a * ri
                    for l in range(nu):
                        Hk[l] += a * Ji[l]
        for k in range(nu):
            cn[k] = 1.0 / np.sqrt(H[k, k]) if H[k, k] > 0 else 1.0
        for k in range(nu):
            b[k] *= cn[k]
            Hk, ck = H[k], cn[k]
            for l in range(nu):
                Hk[l] *= ck * cn[l]
            Hk[k] += lam
        _chol(H, nu, f)
        _tri(H, nu, b, False)
        _tri(H, nu, b, True)
        _cp(qs, q), _cp(Fs, F), _cp(Rs, Ree), _cp(ps, pee)
        for j in range(cm.l_jptr[l0], cm.l_jptr[l1]):
            if ucol[j] >= 0:
                q[j] += b[ucol[j]] * cn[ucol[j]]
        for k in range(nuj, nu):
            b[k] *= cn[k]
        if mode == 1:
            for k in range(cm.nf):
                F[k] += b[nuj + k]
        elif mode == 2:         # the EE twist (v, w) at O': Rot(w) Ree = Ree Rot(Ree^T w)
            wn = np.sqrt(b[nuj + 3] ** 2 + b[nuj + 4] ** 2 + b[nuj + 5] ** 2)
            ax = W[27]
            ax[0, :] = 0.0
            for i in range(3):
                pee[i] += b[nuj + i]
                for k in range(3):
                    ax[0, i] += Ree[k, i] * b[nuj + 3 + k] / max(wn, 1e-300)
            _rotate(Ree.reshape((1, 3, 3)), 0, -1, 1.0, ax, 0, wn)
    return rmax


@njit(**_OPT)
def _work(cm):
    """One thread's scratch (frames, residual, Jacobian, normal equations, EMJM blocks)."""
    ne, nr, nu = cm.e_par.shape[0] + 2, 6 * cm.c_a.shape[0], cm.nj + cm.nf + 6
    ns, nm = max(cm.p_mo.shape[0], 1), max(cm.nj, 6)
    return (np.empty((ne, 3, 3)), np.empty((ne, 3)), np.empty((ne, 3, 3)), np.empty((ne, 3)),
            np.empty(nr), np.empty((nr, nu)), np.empty((ns, 3)), np.empty((ns, 3)),
            np.zeros(ns, np.int64), np.empty((nu, nu)), np.empty(nu), np.empty(nu),
            np.empty(6), np.empty((nr, cm.nj)), np.empty((cm.nj, 6)), np.empty((nm, nm)),
            np.empty((6, 6)), np.empty(nm), np.zeros((ns, 3, 3)) + np.eye(3),
            np.zeros(nu, np.int64), np.zeros(nu, np.int64), np.zeros(max(nu, nm), np.int64),
            np.empty(cm.nj), np.empty(cm.nf), np.empty((3, 3)), np.empty(3), np.empty((6, 6)),
            np.zeros((1, 3)))


@njit(**_OPT, _nrt=False)
def _ik_pose(cm, fk, x, Ree, pee, u, g, tol, maxit, W):
    """IK of one pose from u = (q, F), or (``fk``) exact FK with errors g (passive joints
    and EE pose), in place: (max residual, failing limb: -1 none, nl the machine)."""
    nj, nl = cm.nj, cm.l_cptr.shape[0] - 1
    worst, fail = 0.0, -1
    # the EE pose known (a task hook's, or no free task coordinate): limb by limb
    split = (cm.hook or cm.nf == 0) and not fk
    groups = nl if split else 1
    if split and not cm.hook:
        _ee_pose(cm, x, u[nj:], Ree, pee, W[6], W[7], W[8])
    for li in range(groups):
        if fk:
            l0, l1, mode, ucol, nuj = 0, nl, 2, cm.u_pas_all, nj - cm.act.shape[0]
        elif split:         # limb by limb on the known EE pose
            l0, l1, mode, ucol, nuj = li, li + 1, 0, cm.u_limb, cm.l_jptr[li + 1] - cm.l_jptr[li]
        else:               # every limb with the free task coordinates
            l0, l1, mode, ucol, nuj = 0, nl, 1, cm.u_all, nj
        res = _solve(cm, l0, l1, mode, ucol, nuj, x, u[:nj], u[nj:], Ree, pee, g, fk, tol,
                     maxit, W)
        worst = max(worst, res)
        if res >= tol and fail < 0:
            fail = li if groups > 1 else nl
    return worst, fail


@njit(**_OPT, _nrt=False)
def _emjm_pose(cm, Rf, pf, pee, W):
    """M of one pose's EMJM from its nominal frames, and per limb B = N A (rows of W[5]): rows
    (v, L w), P the limb's passive twists (normalized, L L^T = P^T P), A its EE columns, N
    the projector onto null(P^T): Z = L^-1 P^T A, M += A^T A - Z^T Z (= A^T N A), B = A -
    P L^-T Z. Also H = D M D (the dimensionless J_x^T J_x) in W[15]."""
    t, P, Z, B, H, M, cn, L = W[12], W[13], W[14], W[5], W[15], W[16], W[17], cm.L
    M[:, :] = 0.0
    for li in range(cm.l_cptr.shape[0] - 1):
        c0, c1, npas = cm.l_cptr[li], cm.l_cptr[li + 1], cm.l_np[li]
        nrow = 6 * (c1 - c0)
        P[:nrow, :npas], Z[:npas, :] = 0.0, 0.0
        for c in range(c0, c1):
            for k in range(cm.c_jptr[c], cm.c_jptr[c + 1]):
                e = cm.c_jel[k]
                col = cm.u_pas[cm.e_joint[e]]
                if col >= 0:
                    _tw(cm.e_kind[e] == 1, Rf, pf, e, cm.e_ax, e, pee, cm.c_jsg[k], L, t)
                    for i in range(6):
                        P[6 * (c - c0) + i, col] += t[i]
        for k in range(npas):
            s = 0.0
            for i in range(nrow):
                s += P[i, k] ** 2
            cn[k] = 1.0 / np.sqrt(s) if s > 0 else 0.0
            for i in range(nrow):
                P[i, k] *= cn[k]
            for l in range(k + 1):
                s = 0.0
                for i in range(nrow):
                    s += P[i, k] * P[i, l]
                H[k, l] = s
        _chol(H, npas, W[21])
        for c in range(c0, c1):
            r0, ee = 6 * (c - c0), cm.c_ee[c]
            for i in range(6 if ee != 0 else 0):
                wi = L if i >= 3 else 1.0
                M[i, i] += wi * wi
                for k in range(npas):
                    Z[k, i] += P[r0 + i, k] * ee * wi
        for jj in range(2 * npas):      # Z <- L^-1 Z (M -= Z^T Z), then Z <- L^-T Z
            j = jj if jj < npas else 2 * npas - 1 - jj
            Zj, d = Z[j], H[j, j]
            for k in range(j) if jj < npas else range(j + 1, npas):
                a, Zk = H[j, k] if jj < npas else H[k, j], Z[k]
                for c in range(6):
                    Zj[c] -= a * Zk[c]
            for c in range(6):
                Zj[c] = Zj[c] * d if d > 0 else 0.0
            for i in range(6 if jj < npas else 0):
                a, Mi = Zj[i], M[i]
                for c in range(6):
                    Mi[c] -= a * Zj[c]
        for r in range(nrow):           # B = A - P Z
            Br, Pr, ee = B[6 * c0 + r], P[r], cm.c_ee[c0 + r // 6]
            for c in range(6):
                Br[c] = ee * (L if c >= 3 else 1.0) if c == r % 6 else 0.0
            for k in range(npas):
                a, Zk = Pr[k], Z[k]
                for c in range(6):
                    Br[c] -= a * Zk[c]
    for i in range(6):          # D M D, D = diag(1, 1, 1, 1/L, 1/L, 1/L): dimensionless
        for j in range(6):
            H[i, j] = M[i, j] / ((L if i >= 3 else 1.0) * (L if j >= 3 else 1.0))


@njit(**_OPT, _nrt=False)
def _emjm_solve(cm, J, Rp, pp, pee, W):
    """J = -M^-1 R, R = sum A^T N E = B^T E over limbs (E the error twists, at the frames
    before errors and motion): K = -M^-1 B^T per closure row block (over W[5]'s B), then J
    += K E one error twist at a time. Returns sqrt(tr(H) tr(H^-1)) for H = D M D, an upper
    bound of its condition number (tr H >= the largest eigenvalue, tr H^-1 >= 1 / the
    smallest), inf on a dependent column; H is kept in W[26]."""
    t, B, H, Mi, Hc, L, I3 = W[12], W[5], W[15], W[16], W[26], cm.L, W[18][0]
    tr, tri = 0.0, 0.0
    for i in range(6):
        tr += H[i, i]
        for j in range(6):
            Hc[i, j] = H[i, j]
    _chol(H, 6, W[21])
    for j in range(6):
        tri = tri if H[j, j] > 0 else np.inf
        for i in range(6):
            t[i] = 1.0 if i == j else 0.0
        _tri(H, 6, t, False)
        _tri(H, 6, t, True)
        tri += t[j]
        for i in range(6):      # D (D M D)^-1 D, D = diag(1, 1, 1, 1/L, 1/L, 1/L)
            Mi[i, j] = -t[i] / ((L if i >= 3 else 1.0) * (L if j >= 3 else 1.0))
    for r in range(6 * cm.c_a.shape[0]):        # B's rows <- K's columns
        Br = B[r]
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += Mi[i, j] * Br[j]
            t[i] = s
        _cp(Br, t)
    J[:, :] = 0.0
    for c in range(cm.c_a.shape[0]):
        for k in range(cm.c_sptr[c], cm.c_sptr[c + 1]):
            mo = cm.s_mo[cm.c_sk[k]]
            _tw(mo >= 3, Rp, pp, cm.c_sel[k], I3, mo % 3, pee, cm.c_ssg[k], L, t)
            col = cm.s_err[cm.c_sk[k]]
            for j in range(6):
                a, Kj = t[j], B[6 * c + j]
                for i in range(6):
                    J[i, col] += Kj[i] * a
    return np.sqrt(tr * tri)


@njit(**_OPT, parallel=True)
def run(cm, gr, mode, X, X0, Tee, U, qa, g, steps, predict, tol, maxit, sing, exact, J,
        cond, res, fail):
    """Every batch job in one kernel (one compiled signature), a prange over poses. Mode 0,
    IK of X (N, d) into U (N, nj + nf) from the grid's prediction (``predict``) or from U,
    in ``steps`` straight steps from X0 (a task hook's EE poses of step s: Tee[s]); res (N,)
    max residual (mm), fail (N,) failing limb (-1 none, nl the machine, -2 unusable node).
    Mode 1, the EMJM into J (N, 6, n), cond (N,) at configurations U (N, nj) on EE poses
    Tee[0], or (``predict``) at mode 0's IK (J unwritten where it fails); J NaN where cond >
    sing; cond the condition number, or (not ``exact``) an upper bound of it wherever that
    bound is <= sing (the singularity test alone needs no more). Mode 2, exact FK
    with errors g (N or 1, n) from Tee[0], U (N, nj) in place, in ``steps`` steps."""
    N, d, na = res.shape[0], X.shape[1], cm.act.shape[0]
    nb = min(N, _BLOCKS)
    for blk in prange(nb):
        W = _work(cm)
        Ree, pee, xs, gs = np.empty((3, 3)), np.empty(3), np.empty(d), np.zeros(g.shape[1])
        u, q0 = np.zeros(cm.nj + cm.nf), np.empty(na)
        for i in range(blk * N // nb, (blk + 1) * N // nb):
            if mode == 2 or not predict:
                _cp(u[:U.shape[1]], U[i])
            elif not _predict(gr, X[i], u, xs):
                res[i], fail[i] = np.inf, -2
                continue
            if mode == 2 or (mode == 1 and not predict):
                _cp(Ree, Tee[0, i, :3, :3]), _cp(pee, Tee[0, i, :3, 3])
                for k in range(na):
                    q0[k] = u[cm.act[k]]
            for s in range(steps if mode != 1 or predict else 0):
                f = (s + 1.0) / steps
                if mode == 2:
                    for k in range(na):
                        u[cm.act[k]] = q0[k] + (qa[i, k] - q0[k]) * f
                    for k in range(gs.shape[0]):
                        gs[k] = g[i if g.shape[0] > 1 else 0, k] * f
                else:
                    for k in range(d):
                        xs[k] = X[i, k] if s == steps - 1 else X0[k] + (X[i, k] - X0[k]) * f
                    if cm.hook:
                        _cp(Ree, Tee[s, i, :3, :3]), _cp(pee, Tee[s, i, :3, 3])
                res[i], fail[i] = _ik_pose(cm, mode == 2, xs, Ree, pee, u, gs, tol, maxit, W)
            if mode == 2:
                _cp(U[i], u[:cm.nj]), _cp(Tee[0, i, :3, :3], Ree), _cp(Tee[0, i, :3, 3], pee)
            elif mode == 0:
                _cp(U[i], u)
            elif fail[i] == -1:         # (the converged IK's last evaluation left the frames)
                if predict and U.shape[1] == cm.nj and U.shape[0] == N:
                    _cp(U[i], u[:cm.nj])    # the fused IK's joints, asked for (the strokes)
                _frames(cm, 0, cm.e_par.shape[0] if not predict else 0, Ree, pee, u[:cm.nj], gs,
                        False, W[0], W[1], W[2], W[3])
                _emjm_pose(cm, W[0], W[1], pee, W)
                bound = _emjm_solve(cm, J[i], W[2], W[3], pee, W)
                # the eigenvalues (2 us) when asked for, or when the bound cannot clear
                cond[i] = _cond(W[26]) if exact or not bound <= sing else bound
                if not cond[i] <= sing:
                    J[i, :, :] = np.nan
