"""Timing shared by the benchmarks: medians of repeats (the machine is small and noisy)."""
from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats: int, warmup: bool = False):
    """(median wall seconds of ``repeats`` calls of ``fn``, the last call's result); one
    untimed call first if ``warmup`` (caches, workers)."""
    if warmup:
        fn()
    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def alternating(fns, repeats: int) -> np.ndarray:
    """Wall seconds (repeats, len(fns)): each round calls every fn once in turn, so that a
    ratio of two columns, round by round, compares them at the machine's speed of that
    moment (this machine's speed drifts by 2 x within a minute)."""
    ts = np.empty((repeats, len(fns)))
    for r in range(repeats):
        for k, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            ts[r, k] = time.perf_counter() - t
    return ts
