"""The numba kernels: one pose at a time, on the flat arrays of ``compile_model``.

Same equations as the reference routes of ``kinematics`` / ``errormodel``: frames
T = T_parent P E(g) M(q); closure residuals (v, L w) at O' with Ta = exp(xi) Tb (w to first
order, 1/2 sum_j Rb_j x Ra_j); Gauss-Newton with Levenberg damping on column-normalized
normal equations; the EMJM by eliminating each limb's passive twists with the projector
onto their left null space (the projector route: the screw route's least squares in the
same weighted metric). Dependent columns (an idle spin, a gimbal lock) are skipped by the
Cholesky factorization, which then spans the same space. Units mm, rad.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

_PIV = 1e-13        # relative pivot below which a normalized column counts as dependent


@njit(cache=True)
def _cp(dst, src):
    """dst[...] = src for 1-D or 2-D arrays of one shape (plain loops compile fast)."""
    if src.ndim == 1:
        for i in range(src.shape[0]):
            dst[i] = src[i]
    else:
        for i in range(src.shape[0]):
            for j in range(src.shape[1]):
                dst[i, j] = src[i, j]


@njit(cache=True)
def _rotate(R, k, sg, ax, q, out):
    """out = R @ Rot(axis, q) (out may be R): about local axis k (sign sg), or about the
    general unit axis ax when k < 0."""
    c, s = np.cos(q), np.sin(q)
    if k >= 0:
        i, j = (k + 1) % 3, (k + 2) % 3
        s = s * sg
        for r in range(3):
            a, b = R[r, i], R[r, j]
            out[r, k] = R[r, k]
            out[r, i] = c * a + s * b
            out[r, j] = c * b - s * a
        return
    x, y, z = ax[0], ax[1], ax[2]
    C = 1.0 - c
    m00, m01, m02 = c + x * x * C, x * y * C - z * s, x * z * C + y * s
    m10, m11, m12 = y * x * C + z * s, c + y * y * C, y * z * C - x * s
    m20, m21, m22 = z * x * C - y * s, z * y * C + x * s, c + z * z * C
    for r in range(3):
        a0, a1, a2 = R[r, 0], R[r, 1], R[r, 2]
        out[r, 0] = a0 * m00 + a1 * m10 + a2 * m20
        out[r, 1] = a0 * m01 + a1 * m11 + a2 * m21
        out[r, 2] = a0 * m02 + a1 * m12 + a2 * m22


@njit(cache=True)
def _frames(cm, e0, e1, Ree, pee, q, g, use_g, Rf, pf, Rp, pp):
    """Frames of elements e0..e1-1: after motion (Rf, pf) and before errors and motion
    (Rp, pp: the frame every error slot of a nominal element acts in). Slots ne and ne + 1
    of Rf, pf hold the base and the EE frames (parents -1 and -2)."""
    ne = cm.e_par.shape[0]
    for i in range(3):
        pf[ne, i], pf[ne + 1, i] = 0.0, pee[i]
        for j in range(3):
            Rf[ne, i, j], Rf[ne + 1, i, j] = 1.0 if i == j else 0.0, Ree[i, j]
    for e in range(e0, e1):
        par = cm.e_pi[e]
        for i in range(3):
            r0, r1, r2 = Rf[par, i, 0], Rf[par, i, 1], Rf[par, i, 2]
            for j in range(3):
                Rp[e, i, j] = r0 * cm.e_R[e, 0, j] + r1 * cm.e_R[e, 1, j] + r2 * cm.e_R[e, 2, j]
            pp[e, i] = pf[par, i] + r0 * cm.e_t[e, 0] + r1 * cm.e_t[e, 1] + r2 * cm.e_t[e, 2]
        for i in range(3):
            pf[e, i] = pp[e, i]
            for j in range(3):
                Rf[e, i, j] = Rp[e, i, j]
        if use_g:
            for s in range(cm.s_ptr[e], cm.s_ptr[e + 1]):
                v = cm.s_sg[s] * g[cm.s_err[s]]
                mo = cm.s_mo[s]
                if v == 0.0:
                    continue
                if mo < 3:
                    for i in range(3):
                        pf[e, i] += Rf[e, i, mo] * v
                else:
                    _rotate(Rf[e], mo - 3, 1.0, cm.e_ax[e], v, Rf[e])
        kind = cm.e_kind[e]
        if kind == 1:
            _rotate(Rf[e], cm.e_k[e], cm.e_ksg[e], cm.e_ax[e], q[cm.e_joint[e]], Rf[e])
        elif kind == 2:
            qv = q[cm.e_joint[e]]
            for i in range(3):
                pf[e, i] += qv * (Rf[e, i, 0] * cm.e_ax[e, 0] + Rf[e, i, 1] * cm.e_ax[e, 1]
                                  + Rf[e, i, 2] * cm.e_ax[e, 2])


@njit(cache=True)
def _tw(rot, a0, a1, a2, p, x, sign, w, out):
    """Weighted unit twist sign * (v, L w) at point x: a rotation about the base axis a
    through p (``rot``) or a translation along a."""
    if not rot:
        out[0], out[1], out[2] = sign * a0, sign * a1, sign * a2
        out[3] = out[4] = out[5] = 0.0
        return
    d0, d1, d2 = x[0] - p[0], x[1] - p[1], x[2] - p[2]
    out[0] = sign * (a1 * d2 - a2 * d1)
    out[1] = sign * (a2 * d0 - a0 * d2)
    out[2] = sign * (a0 * d1 - a1 * d0)
    out[3], out[4], out[5] = sign * w * a0, sign * w * a1, sign * w * a2


@njit(cache=True)
def _jtw(cm, e, Rf, pf, x, sign, out):
    """Weighted unit twist of element e's joint at x."""
    R, ax = Rf[e], cm.e_ax[e]
    a0 = R[0, 0] * ax[0] + R[0, 1] * ax[1] + R[0, 2] * ax[2]
    a1 = R[1, 0] * ax[0] + R[1, 1] * ax[1] + R[1, 2] * ax[2]
    a2 = R[2, 0] * ax[0] + R[2, 1] * ax[1] + R[2, 2] * ax[2]
    _tw(cm.e_kind[e] == 1, a0, a1, a2, pf[e], x, sign, cm.L, out)


@njit(cache=True)
def _chol(H, n):
    """In-place Cholesky (lower) of SPD H with unit-scale diagonal; a pivot below _PIV
    marks a dependent column, whose row and column of L are set to zero."""
    for j in range(n):
        d = H[j, j]
        for k in range(j):
            d -= H[j, k] * H[j, k]
        if d <= _PIV:
            for i in range(j, n):
                H[i, j] = 0.0
            continue
        d = np.sqrt(d)
        H[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= H[i, k] * H[j, k]
            H[i, j] = s / d


@njit(cache=True)
def _fwd(Lm, n, b):
    """b[:n] <- L^-1 b (dependent rows give 0)."""
    for j in range(n):
        d = Lm[j, j]
        if d == 0.0:
            b[j] = 0.0
            continue
        s = b[j]
        for k in range(j):
            s -= Lm[j, k] * b[k]
        b[j] = s / d


@njit(cache=True)
def _bwd(Lm, n, b):
    """b[:n] <- L^-T b."""
    for j in range(n - 1, -1, -1):
        d = Lm[j, j]
        if d == 0.0:
            b[j] = 0.0
            continue
        s = b[j]
        for k in range(j + 1, n):
            s -= Lm[k, j] * b[k]
        b[j] = s / d


@njit(cache=True)
def _ee_pose(cm, x, F, Ree, pee, fa, fp, fk):
    """EE pose from task coordinates x and free ones F by the pose spec; for each motion
    driven by a free coordinate, its base axis fa, the origin fp before it, rotation fk."""
    for i in range(3):
        pee[i] = 0.0
        for j in range(3):
            Ree[i, j] = 1.0 if i == j else 0.0
    for s in range(cm.p_mo.shape[0]):
        src, mo = cm.p_src[s], cm.p_mo[s]
        v = x[cm.p_idx[s]] if src == 0 else (F[cm.p_idx[s]] if src == 1 else cm.p_val[s])
        if src == 1:
            for i in range(3):
                fa[s, i] = Ree[i, mo % 3]
                fp[s, i] = pee[i]
            fk[s] = mo >= 3
        if mo < 3:
            for i in range(3):
                pee[i] += Ree[i, mo] * v
        else:
            _rotate(Ree, mo - 3, 1.0, fa[0], v, Ree)


@njit(cache=True)
def _eval(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, use_g, W):
    """Residuals and Jacobian of the closures of limbs l0..l1-1. ``mode``: 0 EE pose
    fixed, 1 EE from x and the free coordinates F (columns nuj..), 2 EE twist (columns
    nuj..nuj+5). Returns (cost, max |r|) of the weighted residual r (mm)."""
    Rf, pf, Rp, pp, r, Jm, fa, fp, fk, t = W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7], \
        W[8], W[12]
    L = cm.L
    if mode == 1:
        _ee_pose(cm, x, F, Ree, pee, fa, fp, fk)
    _frames(cm, cm.l_eptr[l0], cm.l_eptr[l1], Ree, pee, q, g, use_g, Rf, pf, Rp, pp)
    c0, c1 = cm.l_cptr[l0], cm.l_cptr[l1]
    nu = nuj + (cm.nf if mode == 1 else (6 if mode == 2 else 0))
    Jm[:6 * (c1 - c0), :nu] = 0.0
    cost, rmax = 0.0, 0.0
    for c in range(c0, c1):
        a, b, ee = cm.c_a[c], cm.c_b[c], cm.c_ee[c]
        r0 = 6 * (c - c0)
        w0 = w1 = w2 = 0.0
        for j in range(3):
            w0 += Rf[b, 1, j] * Rf[a, 2, j] - Rf[b, 2, j] * Rf[a, 1, j]
            w1 += Rf[b, 2, j] * Rf[a, 0, j] - Rf[b, 0, j] * Rf[a, 2, j]
            w2 += Rf[b, 0, j] * Rf[a, 1, j] - Rf[b, 1, j] * Rf[a, 0, j]
        # sin(th) axis -> th axis (the log), so that a half turn is not a zero
        sn = 0.5 * np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        cs = -0.5
        for i in range(3):
            for j in range(3):
                cs += 0.5 * Rf[a, i, j] * Rf[b, i, j]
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
        for k in range(cm.c_jptr[c], cm.c_jptr[c + 1]):
            e = cm.c_jel[k]
            col = ucol[cm.e_joint[e]]
            if col >= 0:
                _jtw(cm, e, Rf, pf, pee, cm.c_jsg[k], t)
                for i in range(6):
                    Jm[r0 + i, col] += t[i]
        if ee != 0 and mode == 2:
            for i in range(6):
                Jm[r0 + i, nuj + i] += ee * (L if i >= 3 else 1.0)
        elif ee != 0 and mode == 1:
            for s in range(cm.p_mo.shape[0]):
                if cm.p_src[s] == 1:
                    _tw(fk[s] != 0, fa[s, 0], fa[s, 1], fa[s, 2], fp[s], pee, ee, L, t)
                    for i in range(6):
                        Jm[r0 + i, nuj + cm.p_idx[s]] += t[i]
    return cost, rmax


@njit(cache=True)
def _apply(cm, l0, l1, mode, ucol, nuj, dz, q, F, Ree, pee):
    """Step the unknowns (joints of limbs l0..l1-1, then the EE's) by dz (the EE twist:
    rotation about O', then translation)."""
    for j in range(cm.l_jptr[l0], cm.l_jptr[l1]):
        if ucol[j] >= 0:
            q[j] += dz[ucol[j]]
    if mode == 1:
        for k in range(cm.nf):
            F[k] += dz[nuj + k]
    elif mode == 2:
        wn = np.sqrt(dz[nuj + 3] ** 2 + dz[nuj + 4] ** 2 + dz[nuj + 5] ** 2)
        if wn > 0:      # Rot(w) Ree = Ree Rot(Ree^T w)
            ax = np.empty(3)
            for i in range(3):
                ax[i] = (Ree[0, i] * dz[nuj + 3] + Ree[1, i] * dz[nuj + 4]
                         + Ree[2, i] * dz[nuj + 5]) / wn
            _rotate(Ree, -1, 1.0, ax, wn, Ree)
        for i in range(3):
            pee[i] += dz[nuj + i]


@njit(cache=True)
def _solve(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, use_g, tol, maxit, W):
    """Levenberg-Marquardt on the closures of limbs l0..l1-1 from (q, F, Ree, pee), in
    place. Returns the max weighted residual (mm); converged if below tol."""
    r, Jm, H, b, cn = W[4], W[5], W[9], W[10], W[11]
    nu = nuj + (cm.nf if mode == 1 else (6 if mode == 2 else 0))
    nrow = 6 * (cm.l_cptr[l1] - cm.l_cptr[l0])
    qs, Fs, Rs, ps = q.copy(), F.copy(), Ree.copy(), pee.copy()
    lam, cost, rmax, undone = 1e-12, np.inf, np.inf, False
    for it in range(maxit + 1):
        c2, r2 = _eval(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, use_g, W)
        if c2 > cost * (1.0 + 1e-12) + 1e-300:      # worse: undo, damp harder
            _cp(q, qs)
            _cp(F, Fs)
            _cp(Ree, Rs)
            _cp(pee, ps)
            lam, undone = max(lam * 10.0, 1e-6), True
            continue
        cost, rmax = c2, r2
        lam = lam if undone else max(lam * 0.3, 1e-12)
        undone = False
        if rmax < tol or it == maxit:
            break
        for k in range(nu):
            s = 0.0
            for i in range(nrow):
                s += Jm[i, k] * Jm[i, k]
            cn[k] = np.sqrt(s) if s > 0 else 1.0
        for k in range(nu):
            s = 0.0
            for i in range(nrow):
                s += Jm[i, k] * r[i]
            b[k] = -s / cn[k]
            for l in range(k, nu):
                s = 0.0
                for i in range(nrow):
                    s += Jm[i, k] * Jm[i, l]
                H[l, k] = s / (cn[k] * cn[l])
            H[k, k] += lam
        _chol(H, nu)
        _fwd(H, nu, b)
        _bwd(H, nu, b)
        for k in range(nu):
            b[k] /= cn[k]
        _cp(qs, q)
        _cp(Fs, F)
        _cp(Rs, Ree)
        _cp(ps, pee)
        _apply(cm, l0, l1, mode, ucol, nuj, b, q, F, Ree, pee)
    return rmax


@njit(cache=True)
def _work(cm):
    """Scratch of one thread: frames (with the base and EE slots), residual, Jacobian, the
    free coordinates' twists, normal equations; then the EMJM's blocks."""
    ne, nr, nu = cm.e_par.shape[0] + 2, 6 * cm.c_a.shape[0], cm.nj + cm.nf + 6
    ns, nm = max(cm.p_mo.shape[0], 1), max(cm.nj, 6)
    return (np.empty((ne, 3, 3)), np.empty((ne, 3)), np.empty((ne, 3, 3)), np.empty((ne, 3)),
            np.empty(nr), np.empty((nr, nu)), np.empty((ns, 3)), np.empty((ns, 3)),
            np.zeros(ns, np.int64), np.empty((nu, nu)), np.empty(nu), np.empty(nu),
            np.empty(6), np.empty((nr, cm.nj)), np.empty((6 + cm.nerr, cm.nj)),
            np.empty((6, cm.nerr)), np.empty((nm, nm)), np.empty((6, cm.nerr)),
            np.empty((6, 6)), np.empty(nm))


@njit(cache=True)
def _ik_pose(cm, fk, x, Ree, pee, u, g, tol, maxit, W):
    """IK (``fk`` False) of one pose from start u = (q, F), or exact FK with errors g
    (``fk``: the passive joints and the EE pose), in place. Returns (residual, failing
    limb: -1 none, nl for the whole machine)."""
    nj, nl = cm.nj, cm.l_cptr.shape[0] - 1
    q, F = u[:nj], u[nj:]
    worst, fail = 0.0, -1
    groups = nl if (cm.hook and not fk) else 1
    for li in range(groups):
        if fk:
            l0, l1, mode, ucol, nuj = 0, nl, 2, cm.u_pas_all, nj - cm.act.shape[0]
        elif cm.hook:
            l0, l1, mode, ucol, nuj = li, li + 1, 0, cm.u_limb, cm.l_jptr[li + 1] - cm.l_jptr[li]
        else:
            l0, l1, mode, ucol, nuj = 0, nl, 1, cm.u_all, nj
        res = _solve(cm, l0, l1, mode, ucol, nuj, x, q, F, Ree, pee, g, fk, tol, maxit, W)
        worst = max(worst, res)
        if res >= tol and fail < 0:
            fail = li if groups > 1 else nl
    return worst, fail


@njit(cache=True)
def _predict(gr, x, u):
    """Start values u: the nearest grid node's solution plus its first-order step."""
    d = x.shape[0]
    node = 0
    for k in range(d):
        i = int(np.rint((x[k] - gr.lo[k]) / gr.step[k]))
        node = node * gr.n[k] + min(max(i, 0), gr.n[k] - 1)
    for a in range(u.shape[0]):
        s = gr.U[node, a]
        for k in range(d):
            s += gr.D[node, a, k] * (x[k] - gr.X[node, k])
        u[a] = s
    return gr.ok[node] != 0


@njit(cache=True)
def _emjm_pose(cm, Rf, pf, Rp, pp, pee, J, W, sing):
    """EMJM (6, n) of one pose into J from its nominal frames; returns the condition number
    of the dimensionless J_x (that of D M D, square-rooted); J is NaN above ``sing``.

    Per limb, weighted rows (v, L w): P the passive twists (normalized columns, Cholesky
    L L^T of P^T P), A_w the EE columns, E_w the error twists; with Y = L^-1 P^T [A_w E_w],
    M += A_w^T A_w - Y_A^T Y_A and R += A_w^T E_w - Y_A^T Y_E (A^T N A and A^T N E with N
    the projector onto null(P^T)); then J = -M^-1 R."""
    t, P, Y, AE, H, R, M, cn = W[12], W[13], W[14], W[15], W[16], W[17], W[18], W[19]
    L = cm.L
    n = J.shape[1]
    M[:, :] = 0.0
    R[:, :] = 0.0
    for li in range(cm.l_cptr.shape[0] - 1):
        c0, c1 = cm.l_cptr[li], cm.l_cptr[li + 1]
        nrow, npas = 6 * (c1 - c0), cm.l_np[li]
        e0, nel = cm.l_errptr[li], cm.l_errptr[li + 1] - cm.l_errptr[li]
        P[:nrow, :npas] = 0.0
        for c in range(c0, c1):
            for k in range(cm.c_jptr[c], cm.c_jptr[c + 1]):
                e = cm.c_jel[k]
                col = cm.u_pas[cm.e_joint[e]]
                if col >= 0:
                    _jtw(cm, e, Rf, pf, pee, cm.c_jsg[k], t)
                    for i in range(6):
                        P[6 * (c - c0) + i, col] += t[i]
        for k in range(npas):
            s = 0.0
            for i in range(nrow):
                s += P[i, k] ** 2
            cn[k] = 1.0 / np.sqrt(s) if s > 0 else 0.0
            for i in range(nrow):
                P[i, k] *= cn[k]
        for k in range(npas):
            for l in range(k, npas):
                s = 0.0
                for i in range(nrow):
                    s += P[i, k] * P[i, l]
                H[l, k] = s
        _chol(H, npas)
        Y[:6 + nel, :npas] = 0.0
        AE[:, :nel] = 0.0
        for c in range(c0, c1):
            r0, ee = 6 * (c - c0), cm.c_ee[c]
            if ee != 0:
                for i in range(6):
                    wi = L if i >= 3 else 1.0
                    M[i, i] += wi * wi
                    for k in range(npas):
                        Y[i, k] += P[r0 + i, k] * ee * wi
            for k in range(cm.c_sptr[c], cm.c_sptr[c + 1]):
                e, mo, col = cm.c_sel[k], cm.s_mo[cm.c_sk[k]], 6 + cm.c_scol[k]
                _tw(mo >= 3, Rp[e, 0, mo % 3], Rp[e, 1, mo % 3], Rp[e, 2, mo % 3], pp[e], pee,
                    cm.c_ssg[k], L, t)
                for i in range(6):
                    if ee != 0:
                        AE[i, col - 6] += ee * (L if i >= 3 else 1.0) * t[i]
                    for kk in range(npas):
                        Y[col, kk] += P[r0 + i, kk] * t[i]
        for c in range(6 + nel):
            _fwd(H, npas, Y[c])
        for i in range(6):
            for j in range(6):
                s = 0.0
                for k in range(npas):
                    s += Y[i, k] * Y[j, k]
                M[i, j] -= s
            for c in range(nel):
                s = AE[i, c]
                for k in range(npas):
                    s -= Y[i, k] * Y[6 + c, k]
                R[i, cm.l_err[e0 + c]] += s
    # J = -M^-1 R, on the dimensionless D M D (D = diag(1, 1, 1, 1/L, 1/L, 1/L))
    for i in range(6):
        for j in range(6):
            H[i, j] = M[i, j] / ((L if i >= 3 else 1.0) * (L if j >= 3 else 1.0))
    lo, hi = _eig_extremes(H[:6, :6].copy())
    cond = np.sqrt(hi / lo) if lo > 0 else np.inf
    if not cond <= sing:
        J[:, :] = np.nan
        return cond
    _chol(H, 6)
    b = t
    for c in range(n):
        for i in range(6):
            b[i] = R[i, c] / (L if i >= 3 else 1.0)
        _fwd(H, 6, b)
        _bwd(H, 6, b)
        for i in range(6):
            J[i, c] = -b[i] / (L if i >= 3 else 1.0)
    return cond


@njit(cache=True)
def _eig_extremes(A):
    """Smallest and largest eigenvalues of a small symmetric matrix (cyclic Jacobi)."""
    n = A.shape[0]
    for sweep in range(30):
        off, tot = 0.0, 0.0
        for i in range(n):
            tot += A[i, i] ** 2
            for j in range(i + 1, n):
                off += A[i, j] ** 2
        if off <= 1e-34 * tot:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                if A[p, r] == 0.0:
                    continue
                th = (A[r, r] - A[p, p]) / (2.0 * A[p, r])
                t = (1.0 if th >= 0 else -1.0) / (abs(th) + np.sqrt(th * th + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp, akr = A[k, p], A[k, r]
                    A[k, p], A[k, r] = c * akp - s * akr, s * akp + c * akr
                for k in range(n):
                    apk, ark = A[p, k], A[r, k]
                    A[p, k], A[r, k] = c * apk - s * ark, s * apk + c * ark
    lo, hi = np.inf, -np.inf
    for i in range(n):
        lo, hi = min(lo, A[i, i]), max(hi, A[i, i])
    return lo, hi


@njit(cache=True)
def _ee_of(T, Ree, pee):
    for i in range(3):
        pee[i] = T[i, 3]
        for j in range(3):
            Ree[i, j] = T[i, j]


_BLOCKS = 512       # pose blocks a batch is split into (threads take them dynamically)


@njit(cache=True, parallel=True)
def run(cm, gr, mode, X, X0, Tee, U, qa, g, steps, predict, tol, maxit, sing, J, cond, res,
        fail):
    """One kernel for every batch job (one compiled signature), a prange over poses:

    - mode 0, IK: poses X (N, d) into U (N, nj + nf), from the grid's prediction
      (``predict``) or from U, in ``steps`` straight steps from X0 (the home pose) to X
      (with a task hook, EE poses per step Tee (steps, N, 4, 4)); res (N,) max residual,
      fail (N,) failing limb (-1 none, nl the machine without a hook, -2 unusable node);
    - mode 1, EMJM: J (N, 6, n) and cond (N,) at configurations U (N, nj) on EE poses
      Tee[0] (N, 4, 4), or (``predict``) solved here first as in mode 0 (J not written where
      the IK fails);
    - mode 2, exact FK with errors g (N or 1, n): from EE poses Tee[0] (N, 4, 4), joints U
      (N, nj), in place, in ``steps`` straight steps of the actuators to qa (N, na) and of
      the errors from 0 (steps > 1) or all at once.
    """
    N, d, na = res.shape[0], X.shape[1], cm.act.shape[0]
    nb = min(N, _BLOCKS)
    for blk in prange(nb):
        W = _work(cm)
        Ree, pee, xs, gs = np.empty((3, 3)), np.empty(3), np.empty(d), np.zeros(g.shape[1])
        u, q0, Jp = np.zeros(cm.nj + cm.nf), np.empty(na), np.empty((6, cm.nerr))
        for i in range(blk * N // nb, (blk + 1) * N // nb):
            if mode == 2:
                _ee_of(Tee[0, i], Ree, pee)
                _cp(u[:cm.nj], U[i])
                for k in range(na):
                    q0[k] = u[cm.act[k]]
                gi = g[i if g.shape[0] > 1 else 0]
            elif predict:
                if not _predict(gr, X[i], u):
                    res[i], fail[i] = np.inf, -2
                    continue
            else:
                _cp(u[:U.shape[1]], U[i])
            if mode == 1 and not predict:
                _ee_of(Tee[0, i], Ree, pee)
            else:
                for s in range(steps):
                    f = (s + 1.0) / steps
                    if mode == 2:
                        for k in range(na):
                            u[cm.act[k]] = q0[k] + (qa[i, k] - q0[k]) * f
                        for k in range(gs.shape[0]):
                            gs[k] = gi[k] * (f if steps > 1 else 1.0)
                    else:
                        for k in range(d):
                            xs[k] = X[i, k] if s == steps - 1 else X0[k] + (X[i, k] - X0[k]) * f
                        if cm.hook:
                            _ee_of(Tee[s if mode == 0 else 0, i], Ree, pee)
                    res[i], fail[i] = _ik_pose(cm, mode == 2, xs, Ree, pee, u, gs, tol, maxit,
                                               W)
                if mode == 2:
                    _cp(U[i], u[:cm.nj])
                    for k in range(3):
                        Tee[0, i, k, 3] = pee[k]
                        for j in range(3):
                            Tee[0, i, k, j] = Ree[k, j]
                if mode != 1 or fail[i] != -1:
                    if mode == 0:
                        _cp(U[i], u)
                    continue
            _frames(cm, 0, cm.e_par.shape[0], Ree, pee, u[:cm.nj], gs, False, W[0], W[1],
                    W[2], W[3])
            cond[i] = _emjm_pose(cm, W[0], W[1], W[2], W[3], pee, Jp, W, sing)
            _cp(J[i], Jp)
