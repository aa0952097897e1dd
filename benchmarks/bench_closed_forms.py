"""Benchmark: what the limbs' closed forms cost, and the warm start they need, one thread.

    .venv/bin/python benchmarks/bench_closed_forms.py [--model pkmt5] [--poses 30000]

Microseconds a pose, medians of 9 rounds that alternate every row (numba loops calling
the generated module's leaves directly, no Python between poses):

- the grid's prediction of every joint at order 0 (its nearest node: what the closed
  forms start from), 1 and 2 (the Hessians: Gauss-Newton's start);
- the limbs' closed forms (``closed_L<k>``, from the nearest node's joints);
- the fdlibm arctangent of the generated helpers against libm's ``np.arctan2``, ns a call
  over arguments within one octant each (as a call site of the closed forms sees them).
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from numba import njit

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "src"))

import pkmerror as pe  # noqa: E402
from pkmerror.core import kernels  # noqa: E402
from pkmerror.core import kinematics as kin  # noqa: E402
from pkmerror.core.kernels.runtime import predict  # noqa: E402
from bench_emjm import sample  # noqa: E402
from timing import alternating  # noqa: E402


def _predictions(gr, X, U, dx):
    def at(order):
        @njit(_nrt=False)
        def loop(gr, X, U, dx):
            for i in range(X.shape[0]):
                predict(gr, X[i], U[i], dx, order)
        loop(gr, X[:10], U[:10], dx)
        return lambda: loop(gr, X, U, dx)
    return [(f"prediction, order {k}", at(k)) for k in (0, 1, 2)]


def _closed(m, X, U):
    gen = kernels.general_kernel(m)
    fs = [getattr(gen.module, f"closed_L{k}", None) for k in range(len(m.limbs))]
    if not all(fs):
        raise SystemExit(f"{m.name}: not every limb has a closed form")
    T = np.ascontiguousarray(kernels.hook_poses(m, X[None])[0]) if m.task_hook else \
        np.ascontiguousarray(kin.solve(m, X).T_ee)
    f0, f1, f2 = (fs + [fs[-1]] * 3)[:3]        # (three calls a pose: pkmt5's three limbs)
    nl = len(fs)

    @njit(_nrt=False)
    def loop(U0, U, T, G):
        for i in range(U.shape[0]):
            for k in range(U.shape[1]):
                U[i, k] = U0[i, k]
            f0(U[i], T[i, :3, :3], T[i, :3, 3], G)
            if nl > 1:
                f1(U[i], T[i, :3, :3], T[i, :3, 3], G)
            if nl > 2:
                f2(U[i], T[i, :3, :3], T[i, :3, 3], G)
    U0, W = U.copy(), np.empty_like(U)
    loop(U0[:10], W[:10], T[:10], gen.G)
    return [(f"closed forms of limbs 1-{min(nl, 3)}, from the nearest node",
             lambda: loop(U0, W, T, gen.G))]


def _arctangents(n=1_000_000):
    from pkmerror.core.kernels import closed
    ns = {}
    exec("import numpy as np\nfrom numba import njit\n"
         "from pkmerror.core.kernels.runtime import cos_sin\n"
         "_LEAF = dict(_nrt=False, error_model='numpy', fastmath={'contract'})\n"
         + closed.HELPERS, ns)
    at = ns["_atan2"]
    rng = np.random.default_rng(0)
    y, x = 1.0 + 0.1 * rng.normal(size=n), 2.0 + 0.1 * rng.normal(size=n)

    def loop_of(f):
        @njit(_nrt=False)
        def loop(y, x):
            s = 0.0
            for i in range(y.shape[0]):
                s += f(y[i], x[i])
            return s
        loop(y[:10], x[:10])
        return lambda: loop(y, x)

    @njit(_nrt=False)
    def libm(a, b):
        return np.arctan2(a, b)
    return [("arctangent, fdlibm (ns a call)", loop_of(at)),
            ("arctangent, libm (ns a call)", loop_of(libm))], n


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="pkmt5")
    ap.add_argument("--poses", type=int, default=30_000)
    a = ap.parse_args()
    m = pe.load_model(a.model)
    X = sample(m, a.poses)
    gr = kin.warm_start(m)
    U, dx = np.empty((len(X), gr.U.shape[1])), np.empty(X.shape[1])
    rows = _predictions(gr, X, U, dx)
    rows[0][1]()                                  # U: the nearest nodes' joints
    rows += _closed(m, X, U)
    at_rows, n_at = _arctangents()
    rows += at_rows
    ts = alternating([f for _, f in rows], 9)
    per = [len(X)] * (len(rows) - 2) + [n_at / 1e3] * 2     # us a pose; ns a call
    print(f"{m.name}, {len(X)} poses, one thread, medians of 9 alternating rounds, load "
          f"average {os.getloadavg()[0]:.2f}")
    for (label, _), t, k in zip(rows, np.median(ts, axis=0), per):
        print(f"  {label}: {1e6 * t / k:.3f}")
    med = np.median(ts, axis=0)
    print(f"  order 2 / closed forms: {med[2] / med[3]:.2f}; fdlibm / libm arctangent: "
          f"{np.median(ts[:, 4] / ts[:, 5]):.3f}")


if __name__ == "__main__":
    main()
