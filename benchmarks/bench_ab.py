"""A/B benchmark: this checkout's kernels against another commit's, one thread, same run.

    .venv/bin/python benchmarks/bench_ab.py REV [--models pkmt5 hexapod] [--rounds 5]

REV's tree is checked out into a temporary git worktree (removed afterwards). Each round
runs one fresh process per tree, alternating, and times on one numba thread, in µs a
pose (medians of 5 repeats, 30,000 uniform poses): the EMJM with the IK fused in, the
EMJM at a given configuration (both as ``pe.emjm`` without ``return_cond``) and exact FK
with errors U(-0.05, 0.05) from the nominal configurations (``kernels.fk``, 6,000 poses). It prints each
tree's medians over the rounds and the median over rounds of new / base: on a noisy
machine the ratio of neighbouring runs is steadier than either time.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CHILD = r"""
import sys, numpy as np
sys.path.insert(0, {bench!r})
import pkmerror as pe
from pkmerror.core import kernels, kinematics as kin
from timing import median_time
from bench_emjm import sample
for name in {models!r}:
    m = pe.load_model(name)
    X = sample(m, 30000)
    grid, cfg = kin.warm_start(m), kin.solve(m, X)
    J = np.empty((len(X), 6, m.n_errors))
    with kernels.threads(1):
        kernels.emjm(m, J[:100], X[:100], grid, exact=False)
        a = median_time(lambda: kernels.emjm(m, J, X, grid, exact=False), 5)[0]
        b = median_time(lambda: kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, exact=False), 5)[0]
        nf = 6000                   # exact FK with errors from the nominal configurations
        g = np.random.default_rng(1).uniform(-0.05, 0.05, (1, m.n_errors))
        qa = np.ascontiguousarray(cfg.actuators[:nf])
        fk = lambda: kernels.fk(m, qa, g, np.ascontiguousarray(cfg.T_ee[:nf].copy()),
                                np.ascontiguousarray(cfg.q[:nf].copy()))
        fk()
        c = median_time(fk, 5)[0]
    print(name, 1e6 * a / len(X), 1e6 * b / len(X), 1e6 * c / nf)
"""


def run_tree(src: str, models) -> dict:
    """{model: (fused us, given us, FK us)} from one fresh process importing pkmerror from
    src."""
    env = {**os.environ, "PYTHONPATH": src}
    code = CHILD.format(bench=HERE, models=list(models))
    out = subprocess.run([sys.executable, "-c", code], env=env, text=True,
                         capture_output=True, check=True).stdout
    return {w[0]: tuple(map(float, w[1:4])) for w in map(str.split, out.splitlines()) if w}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rev", help="the base commit (any git revision)")
    ap.add_argument("--models", nargs="+", default=["pkmt5", "hexapod", "prs3"])
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        wt = os.path.join(tmp, "base")
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "-q", "--detach", wt, a.rev],
                       check=True)
        try:
            res = {"base": [], "new": []}
            for r in range(a.rounds):
                for tree, src in (("base", os.path.join(wt, "src")),
                                  ("new", os.path.join(ROOT, "src"))):
                    res[tree].append(run_tree(src, a.models))
                print(f"round {r + 1} of {a.rounds} done", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", wt], check=True)
    print(f"us a pose, one thread; base {a.rev}, new: this checkout; {a.rounds} rounds")
    for name in a.models:
        base, new = [x[name] for x in res["base"]], [x[name] for x in res["new"]]
        med = lambda v, k: statistics.median(x[k] for x in v)
        ratio = lambda k: statistics.median(n[k] / b[k] for b, n in zip(base, new))
        print(f"{name}: fused {med(base, 0):.2f} -> {med(new, 0):.2f} (new/base {ratio(0):.3f}); "
              f"given configuration {med(base, 1):.2f} -> {med(new, 1):.2f} "
              f"(new/base {ratio(1):.3f}); exact FK with errors {med(base, 2):.2f} -> "
              f"{med(new, 2):.2f} (new/base {ratio(2):.3f}, base/new {1 / ratio(2):.2f}x)")


if __name__ == "__main__":
    main()
