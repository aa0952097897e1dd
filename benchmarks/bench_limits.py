"""Benchmark: what checking the strokes costs ``pe.emjm`` (docs/model-format.md#limits).

    .venv/bin/python benchmarks/bench_limits.py [--poses N] [--repeats R]

On the built-ins with ``[limits]`` (pkmt5, hexapod), medians of repeats at random poses of
W, back to back in one process: ``pe.emjm(m, X)`` (default ``limits="raise"``: the IK is
solved first to have the joint values, then J from it), ``pe.emjm(m, X,
limits="ignore")`` (the fused IK, unchecked, the behaviour before the check) and
``pe.emjm(m, cfg)`` at a given configuration (checked: the joint values are at hand), in
poses/s, and the ratio of the checked default to the unchecked call.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "src"))

import pkmerror as pe  # noqa: E402
from pkmerror.core import kinematics as kin  # noqa: E402
from timing import median_time  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=50_000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    print(f"medians of {a.repeats} repeats, {a.poses} poses; load average "
          f"{os.getloadavg()[0]:.2f}")
    print("model | default (checked) /s | limits='ignore' /s | ratio | given config /s")
    for name in ("pkmt5", "hexapod"):
        m = pe.load_model(name)
        assert m.has_limits
        rng = np.random.default_rng(0)
        lo, hi = m.workspace_lower, m.workspace_upper
        X = lo + rng.random((a.poses, lo.size)) * (hi - lo)
        pe.emjm(m, X[:2000])                                # compile, grid: not timed
        pe.emjm(m, X[:2000], limits="ignore")
        t_chk = median_time(lambda: pe.emjm(m, X), a.repeats)[0]
        t_ign = median_time(lambda: pe.emjm(m, X, limits="ignore"), a.repeats)[0]
        cfg = kin.solve(m, X)
        t_cfg = median_time(lambda: pe.emjm(m, cfg), a.repeats)[0]
        n = a.poses
        print(f"{name} | {n / t_chk:,.0f} | {n / t_ign:,.0f} | {t_ign / t_chk:.3f} | "
              f"{n / t_cfg:,.0f}")
    print(f"load average now {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
