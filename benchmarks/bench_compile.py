"""The cost of a new model: compile and cache-load times of the generated kernels.

    .venv/bin/python benchmarks/bench_compile.py

Each figure is one fresh process timing its own calls (seconds), all processes sharing one
new, empty ``NUMBA_CACHE_DIR`` (numba's cache and the generated sources under it), in this
order:

1. pkmt5, empty cache: ``load_model`` (its load check solves an IK) and the first
   ``pe.emjm``: the shared runtime and pkmt5's kernel compiled;
2. the same again: everything loaded from the cache;
3. a new pkmt5 structure (the U centre A1 moved off y = 0: a zero of a placement becomes
   a number, another source), the runtime cached: its kernel compiled;
4. a new design of a known structure (``with_parameters(c=...)``): nothing compiled, the
   generation and the warm grid;
5. the five-bar (a small model), the runtime cached;
6. the hexapod's complete error set (the general kernel; its closed form covers the named
   set only): the first ``pe.emjm``, then the first exact FK with errors.

Prints the load average before and after. A new kernel's halves compile on two processes
(``pkmerror.core.kernels.parallel``) unless ``PKMERROR_COMPILE_JOBS=1`` is set, which every
child inherits (``PKMERROR_COMPILE_JOBS=1 ... --ab REV`` times the rest of a change alone).

    .venv/bin/python benchmarks/bench_compile.py --ab REV [--rounds 3] [--case pkmt5]

times one case on an empty cache (the runtime and the model's kernel compiled; case 1,
pkmt5, unless ``--case hexapod-complete`` or ``fivebar``: its first EMJM and, for the
hexapod, its first exact FK, summed), for the commit REV (a temporary git worktree) and
this checkout alternately, each process on its own empty cache, and prints both medians
and their ratio: the change's compile cost, measured in the same conditions.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")
CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np
import pkmerror as pe
from pkmerror.core import kinematics as kin
t1 = time.perf_counter()
case = sys.argv[1]
out = {"import": t1 - t0}
if case in ("pkmt5", "pkmt5-structure", "pkmt5-design"):
    m = pe.load_model("pkmt5")
    if case == "pkmt5-structure":
        m = m.with_parameters(A1=[-900.0, 1.5, 300.0])
    if case == "pkmt5-design":              # its kernel loaded here, then a new design
        pe.emjm(m, np.asarray(m.home, float)[None])
        t1 = time.perf_counter()
        m = m.with_parameters(c=251.37)
elif case == "fivebar":
    m = pe.load_model("fivebar")
else:
    m = pe.load_model("hexapod").with_error_set("complete")
X = np.asarray(m.home, float)[None]
pe.emjm(m, X)
t2 = time.perf_counter()
out["load_model + first emjm"] = t2 - t1
if case == "hexapod-complete":
    cfg = kin.solve(m, X)
    g = np.full(m.n_errors, 1e-3)
    kin.solve_fk(m, cfg.actuators, g, start=cfg)
    out["first exact FK"] = time.perf_counter() - t2
print(json.dumps(out))
"""
CASES = [("pkmt5", "pkmt5, empty cache"), ("pkmt5", "pkmt5, from the cache"),
         ("pkmt5-structure", "a new pkmt5 structure, runtime cached"),
         ("pkmt5-design", "a new pkmt5 design (same structure)"),
         ("fivebar", "five-bar, runtime cached"),
         ("hexapod-complete", "hexapod, complete error set (252 errors)")]


def child(src: str, case: str, cache: str, label: str) -> dict:
    """{timed part: seconds} of one fresh process importing pkmerror from src, on the numba
    cache folder ``cache``."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": src}
    r = subprocess.run([sys.executable, "-c", CHILD, case], env=env, text=True,
                       capture_output=True)
    if r.returncode:
        raise SystemExit(f"{label}: failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def first_compile(src: str, case: str = "pkmt5") -> float:
    """Seconds of load_model + first emjm of ``case`` from src (and its first exact FK, if
    timed), on a new empty cache."""
    with tempfile.TemporaryDirectory() as cache:
        res = child(src, case, cache, src)
        return res["load_model + first emjm"] + res.get("first exact FK", 0.0)


def ab(rev: str, rounds: int, case: str = "pkmt5") -> None:
    """One case for the commit rev and this checkout, alternately (``--ab``)."""
    root = os.path.dirname(HERE)
    print(f"load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        wt = os.path.join(tmp, "base")
        subprocess.run(["git", "-C", root, "worktree", "add", "-q", "--detach", wt, rev],
                       check=True)
        try:
            t = {"base": [], "new": []}
            for r in range(rounds):
                for tree, src in (("base", os.path.join(wt, "src")), ("new", SRC)):
                    t[tree].append(first_compile(src, case))
                print(f"round {r + 1} of {rounds}: base {t['base'][-1]:.2f} s, new "
                      f"{t['new'][-1]:.2f} s", flush=True)
        finally:
            subprocess.run(["git", "-C", root, "worktree", "remove", "--force", wt],
                           check=True)
    b, n = statistics.median(t["base"]), statistics.median(t["new"])
    what = "load_model + first emjm" + (" + first exact FK" if case == "hexapod-complete"
                                        else "")
    print(f"{case}, empty cache, {what}, median of {rounds}: base {rev} "
          f"{b:.2f} s, new (this checkout) {n:.2f} s, new/base {n / b:.3f}")
    print(f"load average {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ab", metavar="REV", help="compare case 1 with this commit")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--case", default="pkmt5", choices=["pkmt5", "fivebar", "hexapod-complete"],
                    help="the case --ab times")
    a = ap.parse_args()
    if a.ab:
        return ab(a.ab, a.rounds, a.case)
    print(f"load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as cache:
        for case, label in CASES:
            res = child(SRC, case, cache, label)
            print(f"{label}: " + ", ".join(f"{k} {v:.2f} s" for k, v in res.items()),
                  flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
