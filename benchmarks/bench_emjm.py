"""Benchmark: the full EMJM of a model (default pkmt5: 6 x 51), inverse kinematics included,
over Sobol samples of its workspace W; every baseline measured in the same run.

    .venv/bin/python benchmarks/bench_emjm.py            # or: make bench
    .venv/bin/python benchmarks/bench_emjm.py --quick    # without the 10^6-pose memory runs

Prints the machine, then (medians of repeats; the machine may be shared, so the ratios are
the robust numbers):

- throughput of ``emjm(m, X)`` (fast path: warm-start IK + wrench-basis EMJM) at 10^4 and
  10^5 poses, one process and ``workers=2`` (a forked helper);
- per pose against the finite-difference route (``finite_difference_emjm``, IK included)
  and against the same screw-theory EMJM run pose by pose in a Python loop
  (``emjm(m, x, route=...)`` one pose at a time: IK by continuation, numpy linear algebra);
- peak resident memory of 10^6 poses, each run in a fresh subprocess (VmHWM): the J
  array itself (float64: 2.45 GB for pkmt5), written into a float32 array, and streamed
  chunk by chunk into one reused buffer (no J kept); GB = 10^9 bytes;
- a table of the targets with PASS / MISS.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "src"))

import pkmerror as pe                                     # noqa: E402
from pkmerror import errormodel as em                     # noqa: E402
from pkmerror import kinematics as kin                    # noqa: E402

TARGETS = {"throughput": 200_000.0, "vs_fd": 1000.0, "vs_loop": 50.0, "memory_gb": 2.0}


# --------------------------------------------------------------------------- helpers
def machine() -> dict:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    blas = "?"
    try:
        import threadpoolctl
        info = threadpoolctl.threadpool_info()
        blas = ", ".join(f"{i.get('internal_api')} {i.get('version')} "
                         f"({i.get('num_threads')} threads)" for i in info) or "none found"
    except ImportError:
        try:
            cfg = np.show_config(mode="dicts")
            b = cfg["Build Dependencies"]["blas"]
            blas = f"{b.get('name')} {b.get('version')} (threadpoolctl not installed)"
        except Exception:                                          # noqa: BLE001
            blas = "unknown (threadpoolctl not installed)"
    import scipy
    return {"cpu": cpu, "cores": cores, "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__, "blas": blas,
            "load": os.getloadavg()}


def sobol(m, n, seed=0):
    """n Sobol points of the task box W (scrambled, first n of a base-2 sequence)."""
    from scipy.stats import qmc
    d = len(m.task_names)
    k = int(np.ceil(np.log2(max(n, 2))))
    u = qmc.Sobol(d, scramble=True, seed=seed).random_base2(k)[:n]
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + u * (hi - lo)


def timed(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), ts


def fmt_rate(x):
    return f"{x:,.0f}"


# --------------------------------------------------------------------------- memory runs
MEM_CHILD = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {src!r})
import pkmerror as pe
from pkmerror import errormodel as em
m = pe.load_model({model!r})
from scipy.stats import qmc
n = {n}
lo, hi = m.workspace_lower, m.workspace_upper
X = lo + qmc.Sobol(len(lo), scramble=True, seed=1).random_base2(int(np.ceil(np.log2(n))))[:n] * (hi - lo)
def hwm():
    # peak resident set of this process image in kB (VmHWM: unlike ru_maxrss it does not
    # carry over the parent's peak through fork + exec)
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
em.emjm(m, X[:1000])                                   # grid, setup (cached per model)
base = hwm()
t = time.perf_counter()
mode = {mode!r}
if mode == "float64":
    J = em.emjm(m, X, workers={workers})
    chk = float(np.abs(J[:, :, 0]).max())
elif mode == "float32":
    J = np.empty((n, 6, m.n_errors), dtype=np.float32)
    em.emjm(m, X, out=J, workers={workers})
    chk = float(np.abs(J[:, :, 0]).max())
else:                                                  # streamed: per-error max |J| only
    mx = np.zeros((6, m.n_errors))
    buf = np.empty((50_000, 6, m.n_errors))
    for s in range(0, n, 50_000):
        Jc = em.emjm(m, X[s:s + 50_000], workers={workers}, out=buf[:min(50_000, n - s)])
        np.maximum(mx, np.abs(Jc, out=Jc).max(0), out=mx)
    chk = float(mx[:, 0].max())
dt = time.perf_counter() - t
peak = hwm()
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({{"peak_kb": peak, "before_kb": base, "children_kb": kids, "seconds": dt,
                  "check": chk}}))
"""


def memory_run(model, n, mode, workers=1):
    code = MEM_CHILD.format(src=os.path.join(HERE, "..", "src"), model=model, n=n, mode=mode,
                            workers=workers)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"memory run {mode} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="pkmt5")
    ap.add_argument("--quick", action="store_true", help="skip the 10^6-pose memory runs")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--memory-only", action="store_true", help="only the 10^6-pose runs")
    args = ap.parse_args(argv)
    if args.memory_only:
        n = 1_000_000
        for mode in ("float64", "float32", "stream"):
            r = memory_run(args.model, n, mode)
            print(f"{mode:8s} peak {r['peak_kb'] * 1024 / 1e9:5.2f} GB (before the call "
                  f"{r['before_kb'] * 1024 / 1e9:4.2f} GB, {r['seconds']:.1f} s)")
        return

    mach = machine()
    print("machine")
    print(f"  CPU      {mach['cpu']}")
    print(f"  cores    {mach['cores']} (usable by this process)")
    print(f"  python   {mach['python']}, numpy {mach['numpy']}, scipy {mach['scipy']}")
    print(f"  BLAS     {mach['blas']}")
    print(f"  load     {mach['load'][0]:.2f} {mach['load'][1]:.2f} {mach['load'][2]:.2f} "
          f"(1/5/15 min: other work on the machine makes timings noisy)")

    m = pe.load_model(args.model)
    print(f"\nmodel     {m!r}")
    t = time.perf_counter()
    em.emjm(m, sobol(m, 1000, seed=9))            # grid of continuation solutions, setup
    setup = time.perf_counter() - t
    fast = em._fast_setup(m)
    print(f"  one-off setup per model (warm-start grid of {len(kin._warm_grid(m).nodes)} "
          f"nodes, fast-route self-check): {setup:.2f} s; fast route: "
          f"{'on' if fast['ok'] else 'off (' + fast['why'] + ')'}")

    # ---- throughput
    rows = []
    print("\nthroughput of emjm(m, X), IK included (median of repeats)")
    best = {}
    for n in (10_000, 100_000):
        X = sobol(m, n, seed=n)
        for w in (1, args.workers):
            reps = args.repeats if n <= 10_000 else max(3, args.repeats // 2)
            med, ts = timed(lambda: em.emjm(m, X, workers=w), reps)
            rate = n / med
            best[(n, w)] = rate
            print(f"  N = {n:>7,}  workers = {w}:  {fmt_rate(rate):>9} poses/s  "
                  f"({1e6 * med / n:6.2f} us/pose; runs {', '.join(f'{x:.2f}' for x in ts)} s)")
    top = max(best.values())
    top_key = max(best, key=best.get)

    # ---- baselines, per pose
    Xs = sobol(m, 12, seed=5)
    print("\nbaselines, per pose (IK included in both)")
    per_fast = 1.0 / best[(100_000, 1)]
    med_fd, _ = timed(lambda: em.finite_difference_emjm(m, Xs), 1)
    per_fd = med_fd / len(Xs)
    print(f"  finite differences of the exact model ({len(Xs)} poses in one batch): "
          f"{1e3 * per_fd:8.2f} ms/pose")
    loop = {}
    for route in ("screw", "projector"):
        med, _ = timed(lambda: [em.emjm(m, x, route=route) for x in Xs], 1)
        loop[route] = med / len(Xs)
        print(f"  Python loop, emjm(m, x, route={route!r}) one pose at a time: "
              f"{1e3 * loop[route]:8.2f} ms/pose")
    ik1 = [kin.solve_ik(m, x) for x in Xs]
    med, _ = timed(lambda: [em.emjm_full(m, x, ik=i) for x, i in zip(Xs, ik1)], 1)
    loop_emjm_only = med / len(Xs)
    print(f"  Python loop, emjm_full(m, x, ik=...) (IK excluded from the loop): "
          f"{1e3 * loop_emjm_only:8.2f} ms/pose")
    print(f"  fast path, one process, N = 100,000: {1e3 * per_fast:8.4f} ms/pose")

    # ---- the fast path agrees with the reference (a spot check; tests do it in full)
    Xc = sobol(m, 300, seed=3)
    ik = kin.solve_ik(m, Xc)
    Jf = em.emjm(m, Xc, ik=ik)
    Jr = np.concatenate([em.emjm(m, Xc[s:s + 100], route="screw", ik=kin.IKSolution(
        ik.X[s:s + 100], ik.T_ee[s:s + 100], ik.q[s:s + 100], ik.residual[s:s + 100]))
        for s in range(0, 300, 100)])
    scale = np.abs(Jr).max(axis=(0, 1))
    nz = scale > 1e-9 * scale.max()
    agree = float((np.abs(Jf - Jr).max(axis=(0, 1))[nz] / scale[nz]).max())
    print(f"\nfast route vs screw route (SVD) at 300 poses: worst column-relative "
          f"difference {agree:.1e}")

    # ---- memory
    mem = {}
    if not args.quick:
        n = 1_000_000
        print(f"\npeak memory, {n:,} poses, fresh subprocess each (peak RSS, VmHWM; "
              f"workers=1)")
        for mode, label in (("float64", "J returned as float64 (the array alone: "
                             f"{n * 6 * m.n_errors * 8 / 1e9:.2f} GB)"),
                            ("float32", "J written into a float32 array (out=)"),
                            ("stream", "streamed, 5 x 10^4 poses a call into one buffer")):
            r = memory_run(args.model, n, mode)
            mem[mode] = r["peak_kb"] * 1024 / 1e9
            print(f"  {label:58s} peak {mem[mode]:5.2f} GB  "
                  f"(before the call {r['before_kb'] * 1024 / 1e9:4.2f} GB, {r['seconds']:.1f} s)")

    # ---- table
    ratio_fd = per_fd / per_fast
    ratio_loop = loop["screw"] / per_fast
    print("\nsummary (targets of the issue)")
    print(f"  {'metric':58s} {'measured':>14s} {'target':>12s}  verdict")

    def line(name, value, target, ok, unit=""):
        print(f"  {name:58s} {value:>14s} {target:>12s}  {'PASS' if ok else 'MISS'}")

    line(f"throughput, best of the runs (N = {top_key[0]:,}, workers = {top_key[1]})",
         f"{fmt_rate(top)}/s", f">= {fmt_rate(TARGETS['throughput'])}/s",
         top >= TARGETS["throughput"])
    line("vs finite differences, pose for pose (one process)", f"{ratio_fd:,.0f}x",
         f">= {TARGETS['vs_fd']:,.0f}x", ratio_fd >= TARGETS["vs_fd"])
    line("vs screw route pose by pose in a Python loop (one process)", f"{ratio_loop:,.0f}x",
         f">= {TARGETS['vs_loop']:,.0f}x", ratio_loop >= TARGETS["vs_loop"])
    line("  (loop of emjm_full with IK given: EMJM alone)", f"{loop_emjm_only / per_fast:,.0f}x",
         f">= {TARGETS['vs_loop']:,.0f}x", loop_emjm_only / per_fast >= TARGETS["vs_loop"])
    for mode, label in (("float64", "peak memory, 10^6 poses, J float64"),
                        ("float32", "peak memory, 10^6 poses, J float32 (out=)"),
                        ("stream", "peak memory, 10^6 poses, streamed")):
        if mode in mem:
            line(label, f"{mem[mode]:.2f} GB", f"< {TARGETS['memory_gb']:.0f} GB",
                 mem[mode] < TARGETS["memory_gb"])
    if not mem:
        print("  (memory runs skipped: --quick)")
    print(f"  fast == screw route to {agree:.0e} (column-relative)")


if __name__ == "__main__":
    main()
