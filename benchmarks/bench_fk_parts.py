"""The parts of one exact-FK iteration, and the generated step against the loop it replaced.

    .venv/bin/python benchmarks/bench_fk_parts.py [--model pkmt5]

One thread, one nominal configuration (home) with errors U(-0.05, 0.05) (angles in rad, as
``bench_ab.py``), each part called 20,000 times in a compiled loop, median of 7 repeats, in
µs a call: the exact FK's evaluation (residuals and Jacobian, ``eval_fk``), its generated
Gauss-Newton step (``step_fk``: straight-line normal equations and Cholesky on the
Jacobian's structural nonzeros), its chord step (``chord_step_fk``: that factor on
a new residual), the residuals alone (the chord's evaluation) and, as the baselines in the same
run, the loops the steps replaced, kept here: the former ``runtime.normal_step`` (the
normal equations row by row over the dense rows, each row of H from its first structural
nonzero, the former ``runtime.chol`` on limb blocks and ``runtime.tri``) and the former
``runtime.chord_step`` (dense loops over Jm and the factor); the steps are checked equal
first. Last, ``solve_fk`` from its own solution (one evaluation, then it stops) inlined
into a caller that counts no references, as ``run_fk`` now is, against one that counts
them, as ``run_fk`` was.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from numba import njit

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pkmerror as pe                                   # noqa: E402
from pkmerror.core import kernels, kinematics as kin    # noqa: E402
from pkmerror.core.kernels.runtime import PIV   # noqa: E402


@njit(cache=False, error_model="numpy", fastmath={"contract"})
def block_chol(H, n, f):
    """The former runtime.chol, kept for the baseline: in-place lower Cholesky factor of
    SPD H, the diagonal holding the factor's reciprocals; a dependent column (pivot below
    PIV) gets a zero column. Row i of H is zero left of column f[i] (a limb block; its
    factor is too), and is read only from there."""
    for j in range(n):
        d = H[j, j]
        for k in range(f[j], j):
            d -= H[j, k] * H[j, k]
        H[j, j] = d = 1.0 / np.sqrt(d) if d > PIV else 0.0
        for i in range(j + 1, n):
            s = H[i, j] if j >= f[i] else 0.0       # (left of row i's block: unset, 0)
            for k in range(max(f[i], f[j]), j):
                s -= H[i, k] * H[j, k]
            H[i, j] = s * d if d > 0 else 0.0


@njit(cache=False, error_model="numpy", fastmath={"contract"})
def tri(Lm, n, b, back):
    """The former runtime.tri: b[:n] <- L^-1 b, or L^-T b (``back``), L from
    ``block_chol``; 0 on dependent rows."""
    for jj in range(n):
        j = n - 1 - jj if back else jj
        lo, hi = (j + 1, n) if back else (0, j)
        s = b[j]
        for k in range(lo, hi):
            s -= (Lm[k, j] if back else Lm[j, k]) * b[k]
        b[j] = s * Lm[j, j] if Lm[j, j] > 0 else 0.0


@njit(cache=False, error_model="numpy", fastmath={"contract"})
def loop_step(r, Jm, nrow, nu, lam, H, b, cn, f):
    """The former runtime.normal_step (the baseline): the damped step on column-normalized
    normal equations, H's lower triangle from f[k] (its first structural nonzero)."""
    for k in range(nu):
        b[k] = 0.0
        for l in range(f[k], k + 1):
            H[k, l] = 0.0
    for i in range(nrow):
        ri, Ji = r[i], Jm[i]
        for k in range(nu):
            a, Hk = Ji[k], H[k]
            if a != 0.0:
                b[k] -= a * ri
                for l in range(f[k], k + 1):
                    Hk[l] += a * Ji[l]
    for k in range(nu):
        cn[k] = 1.0 / np.sqrt(H[k, k]) if H[k, k] > 0 else 1.0
    for k in range(nu):
        b[k] *= cn[k]
        Hk, ck = H[k], cn[k]
        for l in range(f[k], k + 1):
            Hk[l] *= ck * cn[l]
        Hk[k] += lam
    block_chol(H, nu, f)
    tri(H, nu, b, False)
    tri(H, nu, b, True)


@njit(cache=False, error_model="numpy", fastmath={"contract"})
def loop_chord_step(r, Jm, nrow, nu, b, cn, Lf):
    """The former runtime.chord_step, kept for the baseline (on the L D L^T factor the step
    now keeps), as dense loops: the last Gauss-Newton step's factor Lf (unit lower below
    its diagonal, the pivots' reciprocals on it, zero off its fill) and column scales cn on
    the residual r at the new point, with the Jacobian Jm (nrow, nu) of the last step's
    point (unchanged since): b[:nu] = -(L D L^T)^-1 C Jm^T r, the step in normalized
    columns (the generated step's)."""
    for k in range(nu):
        b[k] = 0.0
    for i in range(nrow):
        ri, Ji = r[i], Jm[i]
        for k in range(nu):
            b[k] -= Ji[k] * ri
    for j in range(nu):             # L y = C g
        Lj, s = Lf[j], b[j] * cn[j]
        for k in range(j):
            s -= Lj[k] * b[k]
        b[j] = s
    for j in range(nu - 1, -1, -1):     # L^T x = D^-1 y
        s = b[j] * Lf[j, j]
        for k in range(j + 1, nu):
            s -= Lf[k, j] * b[k]
        b[j] = s


_LOOPS = '''
def loop_eval(n, x, q, F, Ree, pee, gv, w):
    s = 0.0
    for it in range(n):
        c, r = eval_fk(x, q, F, Ree, pee, gv, w.Eg, w.G, 1e-300, w.r, w.Jm, w.Ms, -1.0)
        s += c
    return s
def loop_generated(n, w):
    for it in range(n):
        step_fk(w.r, w.Jm, 1e-12, w.b, w.cn, w.H)
    return w.b[0]
def loop_chord(n, w):
    for it in range(n):
        chord_step_fk(w.r, w.Jm, w.b, w.cn, w.H)
    return w.b[0]
def loop_chord_baseline(n, w, nrow, nu):
    for it in range(n):
        loop_chord_step(w.r, w.Jm, nrow, nu, w.b, w.cn, w.H)
    return w.b[0]
def loop_residual(n, x, q, F, Ree, pee, gv, w):
    s = 0.0
    for it in range(n):
        c, r = eval_fk(x, q, F, Ree, pee, gv, w.Eg, w.G, np.inf, w.r, w.Jm, w.Ms, -1.0)
        s += c
    return s
def loop_baseline(n, w, nrow, nu, H, f):
    for it in range(n):
        loop_step(w.r, w.Jm, nrow, nu, 1e-12, H, w.b, w.cn, f)
    return w.b[0]
'''


_SOLVE = '''
def loop_solve(n, x, q, F, Ree, pee, gv, w):
    s = 0.0
    for it in range(n):
        s += solve_fk(x, q, F, Ree, pee, gv, 1e-10, 60, w, False)
    return s
'''


def converged_solves(mod, x, q, F, Ree, pee, g, w) -> tuple[float, float]:
    """µs of ``solve_fk`` from its own solution (one evaluation, then it stops), inlined
    into a caller that counts no references (as ``run_fk`` is) and, the baseline, into one
    that counts them (as ``run_fk`` was before its scratch became an argument)."""
    ns = dict(vars(mod))
    exec(_SOLVE, ns)
    q, Ree, pee = q.copy(), Ree.copy(), pee.copy()
    assert mod.solve_fk(x, q, F, Ree, pee, g, 1e-10, 60, w, True) < 1e-10
    opt = dict(error_model="numpy", fastmath={"contract"})
    return (_time(njit(_nrt=False, **opt)(ns["loop_solve"]), x, q, F, Ree, pee, g, w),
            _time(njit(**opt)(ns["loop_solve"]), x, q, F, Ree, pee, g, w))


def _time(fn, *args) -> float:
    fn(10, *args)
    ts = []
    for _ in range(7):
        t = time.perf_counter()
        fn(20000, *args)
        ts.append((time.perf_counter() - t) / 20000 * 1e6)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="pkmt5")
    m = pe.load_model(ap.parse_args().model)
    gen = kernels.general_kernel(m)
    mod = gen.module
    ns = dict(vars(mod), loop_step=loop_step, loop_chord_step=loop_chord_step)
    exec(_LOOPS, ns)
    loops = {k: njit(ns[k]) for k in ("loop_eval", "loop_generated", "loop_baseline",
                                              "loop_chord", "loop_residual",
                                              "loop_chord_baseline")}
    ns.update(loops)
    cfg = kin.solve(m, np.array([m.home], float))
    w = mod.work(gen.G)
    q, F = np.ascontiguousarray(cfg.q[0]), np.zeros(max(mod.NF, 1))
    Ree, pee = np.ascontiguousarray(cfg.T_ee[0, :3, :3]), np.ascontiguousarray(cfg.T_ee[0, :3, 3])
    g = np.random.default_rng(1).uniform(-0.05, 0.05, m.n_errors)
    mod.error_frames(g, mod.EPTR, mod.ES_MO, mod.ES_ERR, mod.ES_SG, w.Eg)
    x = np.zeros(1)
    w.Jm[:], w.r[:] = 0.0, 0.0          # (the rows past the system's stay zero)
    mod.eval_fk(x, q, F, Ree, pee, g, w.Eg, w.G, 1e-300, w.r, w.Jm, w.Ms, -1.0)
    nz = w.Jm != 0.0
    nrow = int(np.flatnonzero(nz.any(axis=1)).max() + 1)
    nu = int(np.flatnonzero(nz.any(axis=0)).max() + 1)
    S = (nz[:nrow, :nu].T.astype(int) @ nz[:nrow, :nu].astype(int)) > 0
    f = np.array([int(np.flatnonzero(S[k, :k + 1])[0]) for k in range(nu)], dtype=np.int64)
    H = np.zeros((nu, nu))
    w.H[:] = 0.0                        # (as the solve leaves it: zero off the factor's fill)
    mod.step_fk(w.r, w.Jm, 1e-12, w.b, w.cn, w.H)
    step_new = w.b[:nu] * w.cn[:nu]
    mod.chord_step_fk(w.r, w.Jm, w.b, w.cn, w.H)     # the same factor
    chord = w.b[:nu] * w.cn[:nu]
    loop_chord_step(w.r, w.Jm, np.int64(nrow), np.int64(nu), w.b, w.cn, w.H)
    chord_old = w.b[:nu] * w.cn[:nu]
    loop_step(w.r, w.Jm, np.int64(nrow), np.int64(nu), 1e-12, H, w.b, w.cn, f)
    step_old = w.b[:nu] * w.cn[:nu]
    gap = max(np.max(np.abs(step_new - step_old)), np.max(np.abs(chord - step_new)),
              np.max(np.abs(chord_old - step_new))) / np.max(
        np.abs(step_old))
    print(f"{m.name}: one exact-FK iteration, one thread, load average {os.getloadavg()[0]:.2f};"
          f" system {nrow} x {nu}, {int(nz.sum())} Jacobian nonzeros; the two steps (and the chord"
          f" step on the same residual) agree "
          f"to {gap:.1e} (relative)")
    assert gap < 1e-9
    with kernels.threads(1):
        ev = _time(loops["loop_eval"], x, q, F, Ree, pee, g, w)
        new = _time(loops["loop_generated"], w)
        old = _time(loops["loop_baseline"], w, np.int64(nrow), np.int64(nu), H, f)
        res = _time(loops["loop_residual"], x, q, F, Ree, pee, g, w)
        ch = _time(loops["loop_chord"], w)
        ch_old = _time(loops["loop_chord_baseline"], w, np.int64(nrow), np.int64(nu))
        leaf, inl = converged_solves(mod, x, q, F, Ree, pee, g, w)
    print(f"evaluation (residuals + Jacobian): {ev:.2f} us; residuals only: {res:.2f} us")
    print(f"generated step: {new:.2f} us; loop step (baseline): {old:.2f} us; "
          f"baseline / generated {old / new:.1f}x")
    print(f"generated chord step (the factor kept): {ch:.2f} us; loop chord step (baseline): "
          f"{ch_old:.2f} us; baseline / generated {ch_old / ch:.1f}x")
    print(f"solve from its solution (one evaluation): in a caller counting no references "
          f"{leaf:.2f} us; in a reference-counting caller (baseline): {inl:.2f} us; "
          f"baseline / new {inl / leaf:.1f}x")


if __name__ == "__main__":
    main()
