"""Benchmark: the EMJM and a design sweep on a Dask LocalCluster against this process;
every baseline measured in the same run.

    .venv/bin/python benchmarks/bench_cluster.py             # 10^5 poses, 2 workers
    .venv/bin/python benchmarks/bench_cluster.py --poses 400000 --workers 4

Prints (medians of ``--repeats`` runs after one warm-up each; the machine may be shared):

- ``emjm(m, X, chunk=C)`` in this process and ``emjm(m, X, client=..., chunk=C)`` on a
  LocalCluster of ``--workers`` single-threaded processes: poses/s and their ratio;
- one chunk of C poses computed in this process and inside one worker (a worker runs
  numpy with OMP_NUM_THREADS=1): seconds and ratio;
- whether the cluster's J equals the serial J of the same chunks bit for bit, and the
  largest difference between chunked and unchunked emjm relative to max |J|;
- a sweep of ``--designs`` pkmt5 designs (b from 550 to 650 mm), serial and on the
  cluster: seconds and ratio.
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

import pkmerror as pe                                     # noqa: E402
from pkmerror.core import execution  # noqa: E402
from pkmerror import sweep
from pkmerror.analysis import workspace
from timing import median_time                            # noqa: E402


def _median_time(fn, repeats: int) -> float:
    return median_time(fn, repeats, warmup=True)[0]     # warm-up: caches, workers


def _chunk_time(m, Xc):
    t = time.perf_counter()
    pe.emjm(m, Xc)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="pkmt5")
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--chunk", type=int, default=25_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--designs", type=int, default=4)
    a = ap.parse_args()

    m = pe.load_model(a.model)
    X = workspace.sample(m, a.poses, "sobol", 0)
    print(f"machine: {platform.machine()}, {len(os.sched_getaffinity(0))} cores, load "
          f"average {os.getloadavg()[0]:.2f}; python {platform.python_version()}")
    print(f"model {m.name}: J {a.poses} x 6 x {m.n_errors}, chunks of {a.chunk}, "
          f"LocalCluster of {a.workers} single-threaded processes, medians of {a.repeats}")

    t_serial = _median_time(lambda: pe.emjm(m, X, chunk=a.chunk), a.repeats)
    parts = [pe.emjm(m, X[s:s + a.chunk]) for s in range(0, a.poses, a.chunk)]
    J_chunks = np.concatenate(parts)
    J_whole = pe.emjm(m, X)
    scale = np.abs(J_whole).max()
    params = {"b": np.linspace(550.0, 650.0, a.designs)}
    t_sweep_serial = _median_time(lambda: sweep.sweep(m, params), 1)

    with execution.get_client("local", n_workers=a.workers) as client:
        client.wait_for_workers(a.workers)
        t_cluster = _median_time(lambda: pe.emjm(m, X, client=client, chunk=a.chunk),
                                 a.repeats)
        J_cluster = pe.emjm(m, X, client=client, chunk=a.chunk)
        Xc = X[:a.chunk]
        t_local_chunk = _median_time(lambda: _chunk_time(m, Xc), a.repeats)
        mf = client.scatter(m)
        client.submit(_chunk_time, mf, Xc, pure=False).result()          # warm-up
        t_worker_chunk = float(np.median([client.submit(_chunk_time, mf, Xc,
                                                        pure=False).result()
                                          for _ in range(a.repeats)]))
        t_sweep_cluster = _median_time(lambda: sweep.sweep(m, params, client=client), 1)

    rows = [
        ("emjm, this process", f"{a.poses / t_serial:,.0f} poses/s", "1 (baseline)"),
        (f"emjm, LocalCluster x{a.workers}", f"{a.poses / t_cluster:,.0f} poses/s",
         f"{t_serial / t_cluster:.2f}x"),
        (f"one chunk ({a.chunk}), this process", f"{t_local_chunk:.3f} s", "1 (baseline)"),
        (f"one chunk ({a.chunk}), in a worker", f"{t_worker_chunk:.3f} s",
         f"{t_worker_chunk / t_local_chunk:.2f}x the time"),
        (f"sweep of {a.designs} designs, this process", f"{t_sweep_serial:.2f} s",
         "1 (baseline)"),
        (f"sweep of {a.designs} designs, LocalCluster x{a.workers}", f"{t_sweep_cluster:.2f} s",
         f"{t_sweep_serial / t_sweep_cluster:.2f}x"),
    ]
    w = max(len(r[0]) for r in rows)
    for name, value, ratio in rows:
        print(f"  {name:<{w}}  {value:>18}  speed-up {ratio}")
    print(f"cluster J == serial J of the same chunks, bit for bit: "
          f"{bool(np.array_equal(J_cluster, J_chunks))}")
    print(f"chunked vs unchunked emjm: max |diff| / max |J| = "
          f"{np.abs(J_chunks - J_whole).max() / scale:.2e}")


if __name__ == "__main__":
    main()
