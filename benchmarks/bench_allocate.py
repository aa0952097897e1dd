"""Benchmark: tolerance allocation on pkmt5, the acceptance case of docs/tolerancing.md.

    .venv/bin/python benchmarks/bench_allocate.py             # the acceptance case, timed
    .venv/bin/python benchmarks/bench_allocate.py --repeats 5 # more solver repeats

Prints the machine and its load, then

- the solver comparison on the acceptance problem (1024 Sobol poses, 2048 constraint rows,
  51 errors): scipy SLSQP (log tolerances, active set) against cvxpy / Clarabel (all rows),
  median of repeats, the ratio, and how far apart their optima are;
- the exact Monte Carlo throughput (FK solves per second) measured inside the run;
- the acceptance case end to end, ``allocate_tolerances(m, 0.05, 2e-4, confidence=0.9973)``
  (uniform errors, reciprocal cost, 4,000 draws at each of the 5 worst poses, uniform and
  seed-recipe designs verified the same way), its wall time against the 30 s target, and a
  PASS / MISS table of the acceptance criteria. Exit status 1 on any MISS.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "src"))

import pkmerror as pe                                      # noqa: E402
from pkmerror.tolerancing import allocation as tl  # noqa: E402
from pkmerror.analysis import workspace  # noqa: E402
from timing import median_time                             # noqa: E402

ZERO_EFFECT = ("L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="solver repeats (median)")
    args = ap.parse_args(argv)
    import scipy
    print(f"machine: {platform.processor() or platform.machine()}, "
          f"{len(os.sched_getaffinity(0))} usable cores, numpy {np.__version__}, "
          f"scipy {scipy.__version__}, load average {os.getloadavg()[0]:.2f}")
    m = pe.load_model("pkmt5")
    Tp, To, c = 0.05, 2e-4, 0.9973

    # ---- the linear stage alone: scipy vs cvxpy on the same rows
    X = workspace.sample(m, 1024, "sobol", 0)
    J = pe.emjm(m, X)
    a_p, a_o = tl.variance_coefficients(J, "uniform")
    tref = tl.reference_tolerances(m)
    k = tl.quantile_factor((1 - c) / 2)
    B = np.concatenate([a_p * tref ** 2 * (k / Tp) ** 2, a_o * tref ** 2 * (k / To) ** 2])
    rhs = np.ones(B.shape[0])
    t_sp, (r_sp, st_sp) = median_time(
        lambda: tl.solve_allocation(B, rhs, tref, None, "reciprocal", (0.01, 10.0), "scipy"),
        args.repeats)
    t_cv, (r_cv, _) = median_time(
        lambda: tl.solve_allocation(B, rhs, tref, None, "reciprocal", (0.01, 10.0), "cvxpy"),
        args.repeats)
    c_sp, c_cv = float(np.sum(1 / r_sp)), float(np.sum(1 / r_cv))
    print(f"\nlinear stage, {B.shape[0]} rows x {B.shape[1]} errors (median of {args.repeats}):")
    print(f"  scipy SLSQP (active set, {st_sp['active_rows']} rows kept): {t_sp:.3f} s, "
          f"cost {c_sp:.6g}")
    print(f"  cvxpy Clarabel (all rows):                 {t_cv:.3f} s, cost {c_cv:.6g}")
    print(f"  cvxpy / scipy time ratio: {t_cv / t_sp:.1f}x; optima differ by "
          f"{np.max(np.abs(r_sp / r_cv - 1)):.1e} (multiples), {abs(c_sp / c_cv - 1):.1e} (cost)")

    # ---- other deterministic forms of the chance constraint (risk (1-c)/2 per output)
    from scipy.optimize import brentq
    d = (1 - c) / 2
    forms = [("rank-one normal bound z_(1-d/2) (used)", k),
             ("sub-Gaussian Chernoff bound, provable for uniform errors",
              brentq(lambda x: np.log(x) - (x * x - 1) / 2 - np.log(d), 1.0, 50.0)),
             ("Markov on |v|^2 (Chebyshev): 1/sqrt(d)", 1 / np.sqrt(d))]
    print(f"\ndeterministic forms, kappa RMS <= target at every pose (bounds 0.01-10 x t_ref):")
    Ba = np.concatenate([a_p * tref ** 2 / Tp ** 2, a_o * tref ** 2 / To ** 2])
    for name, kap in forms:
        worst = np.sqrt(np.max(Ba @ np.full(B.shape[1], 0.01 ** 2))) * kap
        line = (f"  {name}: kappa {kap:.3f}; at the lower bounds kappa RMS / target = "
                f"{worst:.3f}")
        if worst <= 1:
            r, _ = tl.solve_allocation(Ba * kap ** 2, rhs, tref, None, "reciprocal",
                                       (0.01, 10.0), "scipy")
            line += f", optimal cost {np.sum(1 / r):.5g}"
        else:
            line += ": the acceptance target is infeasible within the bounds"
        print(line)

    # ---- the exact Monte Carlo alone: 5 poses x 1,000 draws
    xi = np.random.default_rng(0).uniform(-1, 1, (5, 1000, m.n_errors))
    t_mc, _ = median_time(lambda: tl.verify_exact(m, X[:5], r_sp * tref, Tp, To, xi), 1)
    print(f"\nexact Monte Carlo: {5000 / t_mc:,.0f} FK solves/s (5 poses x 1,000 draws in "
          f"{t_mc:.2f} s)")

    # ---- the acceptance case end to end
    t0, c0 = time.perf_counter(), time.process_time()
    ds = pe.allocate_tolerances(m, Tp, To, confidence=c, distribution="uniform",
                                cost="reciprocal")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    fr = ds["verified_fraction"]
    print(f"\nacceptance case: allocate_tolerances(pkmt5, 0.05, 2e-4, confidence=0.9973): "
          f"{wall:.1f} s wall, {cpu:.1f} s CPU (solver {ds.attrs['solver_seconds']:.2f} s, {ds.attrs['rounds']} "
          f"round(s)); load average now {os.getloadavg()[0]:.2f}")
    for s in ds["scheme"].values:
        cost = {"optimal": "total_cost", "uniform": "uniform_cost",
                "seed_recipe": "seed_recipe_cost"}[str(s)]
        print(f"  {str(s):12s} cost {float(ds[cost]):9.2f}   verified fractions "
              f"{' '.join(f'{v:.4f}' for v in fr.sel(scheme=s).values)}   at poses "
              f"{' '.join(str(int(i)) for i in ds['worst_index'].sel(scheme=s).values)}")
    ratio = float(ds["total_cost"]) / float(ds["uniform_cost"])
    upper = all(ds["at_bound"].sel(error=e).item() == "upper" for e in ZERO_EFFECT)
    checks = [
        ("draws per pose >= 4000, 5 worst poses",
         f"{ds.sizes['draw']} x {ds.sizes['rank']}",
         ds.sizes["draw"] >= 4000 and ds.sizes["rank"] == 5),
        ("optimal: verified fraction >= 0.995 at each", f"{float(fr.sel(scheme='optimal').min()):.4f}",
         bool(fr.sel(scheme="optimal").min() >= 0.995)),
        ("uniform: verified the same way (>= 0.995)", f"{float(fr.sel(scheme='uniform').min()):.4f}",
         bool(fr.sel(scheme="uniform").min() >= 0.995)),
        ("total_cost <= 0.6 x uniform_cost", f"{ratio:.3f}", ratio <= 0.6),
        ("six zero-effect errors at the upper bound", str(upper), upper),
        ("wall time < 30 s", f"{wall:.1f} s (CPU {cpu:.1f} s)", wall < 30.0),
    ]
    print("\n| criterion | measured | |\n|---|---|---|")
    for name, val, ok in checks:
        print(f"| {name} | {val} | {'PASS' if ok else 'MISS'} |")
    return 0 if all(ok for _, _, ok in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
