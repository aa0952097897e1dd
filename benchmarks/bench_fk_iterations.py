"""Where the exact FK with errors, or the IK, spends its time: the cost of each iteration.

    .venv/bin/python benchmarks/bench_fk_iterations.py [--model pkmt5]
    .venv/bin/python benchmarks/bench_fk_iterations.py --ik [--model pkmt5]

One thread, 6,000 uniform poses, best of 3, in µs a pose, with the share of poses
converged to 1e-10 mm and the median residual, capped at ``maxit`` Gauss-Newton
iterations (0: the first evaluation and Jacobian only). Exact FK with errors
U(-0.05, 0.05) (angles in rad, as ``bench_ab.py``) from the nominal configurations
(``kernels.fk``); or (``--ik``) the nominal IK from the warm-start grid's prediction
(``kernels.ik``, the residual its worst limb's), beside the EMJM with that IK fused in
and at the solved configuration (``kernels.emjm``, the condition number's bound): the
IK's share of the fused EMJM.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pkmerror as pe                                   # noqa: E402
from pkmerror.core import kernels, kinematics as kin    # noqa: E402
from bench_emjm import sample                           # noqa: E402


def best(fn, k: int = 3) -> float:
    """The least of k timings (s) of fn()."""
    out = []
    for _ in range(k):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def ik_iterations(m, X) -> None:
    """The IK from the warm grid, capped, and the EMJM fused with it and given it."""
    grid, cfg = kin.warm_start(m), kin.solve(m, X)
    J = np.empty((len(X), 6, m.n_errors))
    us = lambda dt: 1e6 * dt / len(X)
    print(f"{m.name}: IK from the warm-start grid, one thread, {len(X)} poses, load average "
          f"{os.getloadavg()[0]:.2f}")
    with kernels.threads(1):
        kernels.emjm(m, J, X, grid, exact=False)
        for it in (0, 1, 2, 3, 60):
            dt = best(lambda: kernels.ik(m, X, grid=grid, maxit=it))
            res = kernels.ik(m, X, grid=grid, maxit=it)[1]
            print(f"maxit {it:2d}: {us(dt):6.2f} us a pose, converged "
                  f"{np.mean(res < 1e-10):.2f}, median residual {np.median(res):.2e} mm")
        fused = best(lambda: kernels.emjm(m, J, X, grid, exact=False))
        given = best(lambda: kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, exact=False))
    print(f"EMJM with the IK fused in {us(fused):.2f} us a pose, at the solved configuration "
          f"{us(given):.2f}: the IK {1 - given / fused:.0%} of the fused pose")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="pkmt5")
    ap.add_argument("--ik", action="store_true", help="the IK from the warm grid instead")
    args = ap.parse_args()
    m = pe.load_model(args.model)
    X = sample(m, 6000)
    if args.ik:
        ik_iterations(m, X)
        return
    cfg = kin.solve(m, X)
    g = np.random.default_rng(1).uniform(-0.05, 0.05, (1, m.n_errors))
    qa = np.ascontiguousarray(cfg.actuators)

    def run(maxit):
        T, q = np.ascontiguousarray(cfg.T_ee.copy()), np.ascontiguousarray(cfg.q.copy())
        t = time.perf_counter()
        res = kernels.fk(m, qa, g, T, q, maxit=maxit)
        return time.perf_counter() - t, res

    print(f"{m.name}: exact FK with errors, one thread, {len(X)} poses, load average "
          f"{os.getloadavg()[0]:.2f}")
    with kernels.threads(1):
        run(3)
        for it in (0, 1, 2, 3, 60):
            dt = min(run(it)[0] for _ in range(3))
            res = run(it)[1]
            print(f"maxit {it:2d}: {1e6 * dt / len(X):6.2f} us a pose, converged "
                  f"{np.mean(res < 1e-10):.2f}, median residual {np.median(res):.2e} mm")


if __name__ == "__main__":
    main()
