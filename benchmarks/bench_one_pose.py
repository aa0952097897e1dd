"""One pose after warm-up: ``pe.emjm(m, x)`` for a single pose, this checkout against a commit.

    .venv/bin/python benchmarks/bench_one_pose.py REV [--models pkmt5 hexapod] [--rounds 5]

The fixed cost of a call (input checks, the task hook, the kernel's dispatch, the result)
is what one pose measures: the kernel itself takes ~30 µs of it on pkmt5. REV's src/ is
extracted by ``git archive`` into a temporary folder; each round runs one fresh
process per tree, alternating, each timing 2,000 calls at the middle pose of
``bench_emjm.sample`` after 20 warm-up calls (numba's default threads, as ``make bench``).
It prints each tree's median over rounds of its median call, in ms, and the median over
rounds of new / base.

    .venv/bin/python benchmarks/bench_one_pose.py --parts [--models pkmt5 hexapod]

times, in this checkout, where one call's time goes (interleaved, medians of 3,000): the
task hook, ``kernels.emjm`` (the hook, the argument set-up, numba's dispatch and the
kernel), the kernel alone on prepared arguments (the general kernel's ``run`` as
``_run`` calls it, one thread) and with no pose (the dispatch), and the whole ``pe.emjm``.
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
import sys
sys.path.insert(0, {bench!r})
import pkmerror as pe
from timing import median_time
from bench_emjm import sample
for name in {models!r}:
    m = pe.load_model(name)
    x = sample(m, 1001)[500]
    for _ in range(20):
        pe.emjm(m, x)
    print(name, 1e3 * median_time(lambda: pe.emjm(m, x), 2000)[0])
"""


def run_tree(src: str, models) -> dict:
    """{model: median ms of one call} from one fresh process importing pkmerror from src."""
    env = {**os.environ, "PYTHONPATH": src}
    code = CHILD.format(bench=HERE, models=list(models))
    out = subprocess.run([sys.executable, "-c", code], env=env, text=True,
                         capture_output=True, check=True).stdout
    return {w[0]: float(w[1]) for w in map(str.split, out.splitlines()) if w}


PARTS = r"""
import sys, time
import numpy as np, numba
sys.path.insert(0, {bench!r})
import pkmerror as pe
from pkmerror.core import kernels, kinematics as kin
from bench_emjm import sample
for name in {models!r}:
    m = pe.load_model(name)
    x = sample(m, 1001)[500]
    X, J = x[None], np.empty((1, 6, m.n_errors))
    grid = None if kernels.generated(m) is not None else kin.warm_start(m)
    Tee = kernels.hook_poses(m, X[None])
    c, r, f = np.full(1, np.nan), np.zeros(1), np.full(1, -1, np.int64)
    d, n = len(m.task_names), m.n_errors
    gen = kernels.general_kernel(m)
    args = lambda N: (0, N, gen.G, grid or kernels.no_grid(m), 1, X, np.zeros(d),
                      Tee, np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, n)), 1, True,
                      1e-10, 60, 1e8, False, J, c[:N], r[:N], f[:N])
    # (a kernel with point constraints takes ``full``: the spherical angles, unread here)
    if "full" in gen.module.run.py_func.__code__.co_varnames:
        args = (lambda a: lambda N: a(N) + (False,))(args)
    a1, a0 = args(1), args(0)
    parts = {{"pe.emjm": lambda: pe.emjm(m, x),
             "kernels.emjm": lambda: kernels.emjm(m, J, X, grid, sing=1e8, exact=False),
             "task hook": (lambda: m.task_hook(m, X)) if m.task_hook else None,
             "kernel, prepared arguments": None if grid is None else lambda: gen.module.run(*a1),
             "dispatch (no pose)": None if grid is None else lambda: gen.module.run(*a0)}}
    parts = {{k: v for k, v in parts.items() if v is not None}}
    ts = {{k: [] for k in parts}}
    with kernels.threads(1):
        for k in parts:
            parts[k]()
    for _ in range(3000):
        for k, fn in parts.items():
            one = k.startswith(("kernel,", "dispatch"))
            if one:
                numba.set_num_threads(1)
            t = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t)
            if one:
                numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for k, v in ts.items():
        print(f"{{name}}: {{k}} {{1e6 * np.median(v):.1f}} us")
"""


def parts(models):
    """Where one call's time goes, in this checkout (see the module notes)."""
    code = PARTS.format(bench=HERE, models=list(models))
    env = {**os.environ, "PYTHONPATH": os.path.join(ROOT, "src")}
    print(f"one pose, this checkout: medians of 3,000 interleaved calls; load average "
          f"{os.getloadavg()[0]:.2f}")
    sys.stdout.flush()
    subprocess.run([sys.executable, "-c", code], env=env, check=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rev", nargs="?", help="the base commit (any git revision)")
    ap.add_argument("--parts", action="store_true", help="where one call's time goes")
    ap.add_argument("--models", nargs="+", default=["pkmt5", "hexapod"])
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    if a.parts or a.rev is None:
        return parts(a.models)
    with tempfile.TemporaryDirectory() as tmp:
        # REV's src/ only, by git archive: no worktree is registered in the repository
        archive = subprocess.run(["git", "-C", ROOT, "archive", a.rev, "src"], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        res = {"base": [], "new": []}
        for r in range(a.rounds):
            for tree, src in (("base", os.path.join(tmp, "src")),
                              ("new", os.path.join(ROOT, "src"))):
                res[tree].append(run_tree(src, a.models))
            print(f"round {r + 1} of {a.rounds} done", file=sys.stderr, flush=True)
    print(f"one pose pe.emjm(m, x), ms, median of 2,000 calls a process; base {a.rev}, "
          f"new: this checkout; {a.rounds} rounds; load average {os.getloadavg()[0]:.2f}")
    for name in a.models:
        base, new = [x[name] for x in res["base"]], [x[name] for x in res["new"]]
        ratio = statistics.median(n / b for b, n in zip(base, new))
        print(f"{name}: {statistics.median(base):.4f} -> {statistics.median(new):.4f} ms "
              f"(new/base {ratio:.3f})")


if __name__ == "__main__":
    main()
