"""The general kernels (``pkmerror.core.kernels.general``): throughput against copying J, in
one process, back to back (all numba threads unless ``--threads``).

    .venv/bin/python benchmarks/bench_general.py [--models pkmt5 hexapod] [--poses 100000]

Per model, poses/s (medians of ``--repeats``): the EMJM with the IK fused in from the warm
grid (``kernels.emjm(m, J, X, grid)``, the route ``pe.emjm`` takes where the model has no
closed-form kernel), the EMJM at given configurations, the IK alone from the grid, exact
FK with errors (U(-0.05, 0.05), from the nominal configurations, 1/5 of the poses), and
copying the (N, 6, n) J (the memory limit). ``--threads 1``: steadier ratios on a busy
machine. Each generated figure is checked against the screw route before it is timed (J
to 1e-10 of max |J|). Prints the load average.
"""
from __future__ import annotations

import argparse
import os
import sys

import numba
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import pkmerror as pe                                   # noqa: E402
from pkmerror.core import errormodel as em, kernels, kinematics as kin    # noqa: E402
from bench_emjm import first_calls, sample              # noqa: E402
from timing import median_time                          # noqa: E402


def bench(name: str, n: int, repeats: int) -> None:
    m = pe.load_model(name)
    X = sample(m, n)
    grid, cfg = kin.warm_start(m), kin.solve(m, X)
    J = np.empty((n, 6, m.n_errors))
    kw = dict(exact=False, general=True)
    kernels.emjm(m, J, X, grid, **kw)                   # compile, then check
    ref = em.emjm_full(m, X[:200], ik=cfg.take(slice(0, 200))).J
    worst = float(np.max(abs(J[:200] - ref)) / np.max(abs(ref)))
    if not worst <= 1e-10:
        raise SystemExit(f"{name}: the general kernel's J differs from the screw route's by "
                         f"{worst:.2e}")
    nf = max(1, n // 5)
    g = np.random.default_rng(1).uniform(-0.05, 0.05, (1, m.n_errors))
    qa, T0, q0 = cfg.actuators[:nf], cfg.T_ee[:nf], cfg.q[:nf]

    def fk():
        T, q = np.ascontiguousarray(T0.copy()), np.ascontiguousarray(q0.copy())
        kernels.fk(m, qa, g, T, q)

    fk()
    rate = lambda f, k=n: k / median_time(f, repeats)[0]
    rows = [("EMJM+IK (fused) /s", rate(lambda: kernels.emjm(m, J, X, grid, **kw))),
            ("EMJM given /s", rate(lambda: kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, **kw))),
            ("IK /s", rate(lambda: kernels.ik(m, X, grid=grid))),
            ("FK with errors /s", rate(fk, nf))]
    dst = np.empty_like(J)
    copy = rate(lambda: np.copyto(dst, J))
    print(f"\n{name} (6 x {m.n_errors}), {n} poses, medians of {repeats}, "
          f"{numba.get_num_threads()} threads, load average {os.getloadavg()[0]:.2f}")
    for label, r in rows:
        print(f"  general kernel, {label}: {r:,.0f}")
    print(f"  copy J /s: {copy:,.0f}; EMJM+IK {100 * rows[0][1] / copy:.2f} % of it")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["pkmt5", "hexapod"])
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="numba threads (all: default)")
    ap.add_argument("--compile", action="store_true",
                    help="also the first calls in fresh processes (empty cache, then loads)")
    a = ap.parse_args()
    for name in a.models if a.compile else []:
        fc = first_calls(name)
        print(f"{name}: empty numba cache: import {fc[0]['import']:.1f} s + first pe.emjm and "
              f"kinematics.solve {fc[0]['first_call']:.1f} s (compile); on that cache: import "
              f"{fc[1]['import']:.2f} s + first calls {fc[1]['first_call']:.2f} s (loads); "
              f"load average {os.getloadavg()[0]:.2f}")
    with kernels.threads(a.threads):
        for name in a.models:
            bench(name, a.poses, a.repeats)


if __name__ == "__main__":
    main()
