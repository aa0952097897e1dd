"""Bounded memory of ``pkmerror toolpath``: peak RSS of the command on programs of 10^4,
10^5 and 10^6 lines, each in a fresh process, and the ratio of the largest to the smallest.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_toolpath.py [--lines 10000 100000 1000000]

The program is the pkmt5 pocket pattern (scripts/make_pocket.py's zig-zag, repeated with
the depth cycling) written to a temporary folder; the run uses the model's tolerances and
--tool 0,0,-250. Printed per size: wall time (s), peak RSS of the child (MB, from
getrusage), blocks per second. Memory is bounded when the peak does not grow with the size.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time


def write_program(path: str, n: int) -> None:
    with open(path, "w") as f:
        f.write("G21 G90\nG0 X-80 Y-60 Z0 A0 B0\n")
        k = 2
        while k < n:
            for j in range(24):
                y = -60 + 5 * j
                for i in range(33):
                    x = -80 + 5 * (i if j % 2 == 0 else 32 - i)
                    z = -5 * (1 + (k // 800) % 4)
                    b = 15 * ((k // 3200) % 3)
                    f.write(f"N{k} G1 X{x} Y{y} Z{z} B{b}\n")
                    k += 1
                    if k >= n:
                        return


def run(n: int, tmp: str) -> tuple[float, float]:
    prog = os.path.join(tmp, f"p{n}.nc")
    write_program(prog, n)
    out = os.path.join(tmp, f"out{n}")
    cmd = [sys.executable, "-c", "import resource, sys, runpy; sys.argv = sys.argv[1:]; "
           "sys.argv[0] = 'pkmerror'\ntry:\n    runpy.run_module('pkmerror', run_name="
           "'__main__')\nfinally:\n    print('maxrss_kb', resource.getrusage("
           "resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)",
           "pkmerror", "toolpath", "pkmt5", prog, "--out", out, "--origin", "0,0,-800",
           "--tool", "0,0,-250"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(p.stdout + p.stderr)
    kb = [int(l.split()[1]) for l in p.stderr.splitlines() if l.startswith("maxrss_kb")][0]
    return wall, kb / 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lines", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    a = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, python "
          f"{platform.python_version()}")
    peaks = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.lines:
            wall, mb = run(n, tmp)
            peaks.append(mb)
            print(f"{n:>9} lines: {wall:8.1f} s, peak RSS {mb:7.1f} MB, "
                  f"{n / wall:9.0f} blocks/s", flush=True)
    print(f"peak RSS ratio largest / smallest program: {peaks[-1] / peaks[0]:.3f}")


if __name__ == "__main__":
    main()
