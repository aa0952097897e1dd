"""Where the exact FK with errors spends its time: the cost of each Gauss-Newton iteration.

    .venv/bin/python benchmarks/bench_fk_iterations.py [--model pkmt5]

One thread, 6,000 uniform poses from their nominal configurations, errors U(-0.05, 0.05)
(angles in rad, as ``bench_ab.py``): ``kernels.fk`` capped at ``maxit`` iterations
(0: the first evaluation and Jacobian only), best of 3, in µs a pose, with the share of
poses converged to 1e-10 mm and the median residual.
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="pkmt5")
    m = pe.load_model(ap.parse_args().model)
    X = sample(m, 6000)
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
