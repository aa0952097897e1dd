"""Benchmark: the compiled engine (pkmerror.core.kernels) per model, every baseline in the same run.

    .venv/bin/python benchmarks/bench_emjm.py              # or: make bench
    .venv/bin/python benchmarks/bench_emjm.py --quick      # fewer poses and repeats
    .venv/bin/python benchmarks/bench_emjm.py --stages     # where a pose's time goes
    .venv/bin/python benchmarks/bench_emjm.py --generated  # closed form vs general kernel

For pkmt5, prs3 and the hexapod (skipped with a note if ``load_model("hexapod")`` fails),
medians of repeats, back to back in one process:

- full EMJM with IK, ``emjm(m, X)`` at default settings (all numba threads; the machine's
  cores are printed), in poses/s; the IK alone (``kinematics.solve``) and the EMJM alone at
  a given configuration (``emjm(m, config)``);
- the copy limit: copying the finished J array into a preallocated one (memory bandwidth),
  in poses/s, and the ratio of the EMJM throughput to it (target >= 10 %): the two
  alternate, round by round, and the ratio is the median of the rounds' ratios (the
  machine's speed drifts within a run);
- one pose, ``emjm(m, x)``, after warm-up (target <= 0.1 ms);
- ``forward_kinematics(m, q, errors)`` with errors (target: 4 x the commit before issue
  19's change, measured by ``bench_ab.py``);
- the kernels' compile time (import and the first EMJM and IK calls) of pkmt5 (the
  general kernel) and the hexapod (its closed-form kernel), in a fresh subprocess with
  an empty numba cache, and the same in a second subprocess on that cache (loads);
- for the hexapod, the hand-written closed-form specialist (``specialist_hexapod.py``: the
  legs' unit vectors, J_x^-1 times the legs' error rows, numba ``prange``) on the same
  poses, into a fresh J and into a preallocated one, and the generic engine's throughput
  over the specialist's (target >= 0.5), the median of alternating rounds' ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(HERE, "..", "src")
sys.path.insert(0, SRC)

import numba  # noqa: E402

import pkmerror as pe  # noqa: E402
from pkmerror.core import kernels  # noqa: E402
from pkmerror.core import kinematics as kin  # noqa: E402
from timing import alternating, median_time  # noqa: E402
import specialist_hexapod  # noqa: E402

TARGETS = {"ratio": 0.08, "one_pose_ms": 1.0, "fk": 50_000.0}
FIRST_CALL = """
import json, time, numpy as np
t = time.perf_counter()
import pkmerror as pe
m = pe.load_model({model!r})
t1 = time.perf_counter()
pe.emjm(m, m.home)
pe.core.kinematics.solve(m, m.home)
t2 = time.perf_counter()
print(json.dumps({{"import": t1 - t, "first_call": t2 - t1}}))
"""


def sample(m, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


def first_calls(model="pkmt5"):
    """Seconds of the first pe.emjm and kinematics.solve calls in two fresh processes
    sharing a new cache (numba's, and the generated kernels' under it)."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": SRC}
        out = []
        for _ in range(2):
            r = subprocess.run([sys.executable, "-c", FIRST_CALL.format(model=model)], env=env,
                               text=True, capture_output=True, check=True)
            out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return out


def bench_model(m, n, repeats):
    X = sample(m, n)
    pe.emjm(m, X[:2000])                                    # grid, compile: not timed
    cfg = kin.solve(m, X)
    row = {"model": m.name, "errors": m.n_errors, "poses": n}
    J = pe.emjm(m, X)
    dst = np.empty_like(J)
    np.copyto(dst, J)                                       # touch its pages first
    # the EMJM and the copy alternate, the ratio the median of each round's
    ts = alternating([lambda: pe.emjm(m, X), lambda: np.copyto(dst, J)], 2 * repeats + 1)
    row["emjm_ik"], row["copy"] = n / np.median(ts[:, 0]), n / np.median(ts[:, 1])
    row["ratio"] = float(np.median(ts[:, 1] / ts[:, 0]))
    row["ik"] = n / median_time(lambda: kin.solve(m, X), repeats)[0]
    row["emjm_given"] = n / median_time(lambda: pe.emjm(m, cfg), repeats)[0]
    x = X[n // 2]
    pe.emjm(m, x)
    row["one_pose_ms"] = 1e3 * median_time(lambda: pe.emjm(m, x), 10 * repeats)[0]
    nf = max(1, n // 5)
    g = np.random.default_rng(1).uniform(-0.05, 0.05, m.n_errors)
    g = np.where(np.array(m.error_kinds) == "angle", np.radians(g), g)
    qa = cfg.actuators[:nf]
    pe.forward_kinematics(m, qa[:10], g)
    row["fk"] = nf / median_time(lambda: pe.forward_kinematics(m, qa, g), repeats)[0]
    if m.name == "hexapod":
        specialist(m, X, J, repeats, row)
    return row


def specialist(m, X, J, repeats, row):
    """The closed-form hexapod specialist on the same poses (checked against J first)."""
    n = len(X)
    Js = specialist_hexapod.emjm(m, X)                      # compile: not timed
    err = np.max(np.abs(Js - J)) / np.max(np.abs(J))
    if not err <= 1e-9:
        raise SystemExit(f"the hexapod specialist differs from pe.emjm by {err:.3g}")
    # the generic engine and the specialist alternate: their ratio is the median of the
    # rounds' ratios, like the copy's
    ts = alternating([lambda: pe.emjm(m, X), lambda: specialist_hexapod.emjm(m, X),
                      lambda: specialist_hexapod.emjm(m, X, out=Js)], 2 * repeats + 1)
    row["spec"], row["spec_out"] = n / np.median(ts[:, 1]), n / np.median(ts[:, 2])
    row["spec_ratio"] = float(np.median(ts[:, 1] / ts[:, 0]))


def stages(m, n, repeats):
    """Microseconds a pose on one thread, kernel calls only (no Python wrapper): the
    warm-start prediction plus one evaluation (IK with 0 iterations), IK after 1 and 2
    Gauss-Newton iterations and to convergence, the EMJM at a given configuration, the
    EMJM with the IK fused in (both as ``pe.emjm`` without ``return_cond``), the same with
    exact condition numbers, and copying J (the baseline, same run)."""
    X = sample(m, n)
    grid, cfg = kin.warm_start(m), kin.solve(m, X)
    J, dst = np.empty((n, 6, m.n_errors)), np.empty((n, 6, m.n_errors))
    us = lambda f: 1e6 * median_time(f, repeats)[0] / n
    with kernels.threads(1):
        kernels.emjm(m, J[:100], X[:100], grid)               # compile or load: not timed
        rows = [(f"IK, {k} iterations" if k < 60 else "IK, converged",
                 us(lambda: kernels.ik(m, X, grid=grid, maxit=k))) for k in (0, 1, 2, 60)]
        # as pe.emjm without return_cond: the condition number's bound where it clears
        rows += [("EMJM at a given configuration",
                  us(lambda: kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, exact=False))),
                 ("EMJM with the IK fused in",
                  us(lambda: kernels.emjm(m, J, X, grid, exact=False))),
                 ("the same with exact condition numbers (LAPACK eigenvalues)",
                  us(lambda: kernels.emjm(m, J, X, grid)))]
        np.copyto(dst, J)
        base = us(lambda: np.copyto(dst, J))
    print(f"\n{m.name}: microseconds a pose, one thread, medians of {repeats} repeats, "
          f"{n} poses; baseline: copying J, {base:.3f} us")
    for label, t in rows:
        print(f"  {label}: {t:.2f} us ({t / base:.0f} x the copy)")


def generated(n, repeats):
    """Models with a closed-form kernel: its EMJM against the general kernel's (at the
    same configurations), with a closed-form IK kinematics.solve against the general
    kernel's IK from the warm grid, with a closed-form exact FK that against the general's (errors
    U(-0.05, 0.05), from the nominal configurations); poses/s, medians, back to back."""
    for name in ("hexapod",):
        m = pe.load_model(name)
        X = sample(m, n)
        cfg, grid = kin.solve(m, X), kin.warm_start(m)
        J = np.empty((n, 6, m.n_errors))
        kernels.emjm(m, J[:10], T_ee=cfg.T_ee[:10], q=cfg.q[:10], general=True)
        kernels.ik(m, X[:10], grid=grid)
        rate = lambda f: n / median_time(f, repeats)[0]
        gen = kernels.generated(m)
        rows = [("EMJM at given configurations, generated",
                 rate(lambda: kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, exact=False))),
                ("the same, general kernel",
                 rate(lambda: kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, exact=False,
                                           general=True)))]
        if gen.HAS_IK:
            rows += [("kinematics.solve, closed form", rate(lambda: kin.solve(m, X))),
                     ("general kernel's IK from the warm grid (kernels.ik)",
                      rate(lambda: kernels.ik(m, X, grid=grid)))]
        if getattr(gen, "HAS_FK", False):        # from the nominal configurations, in place
            g = np.random.default_rng(1).uniform(-0.05, 0.05, (1, m.n_errors))
            qa, q = cfg.actuators, np.empty_like(cfg.q)
            kernels.fk(m, qa[:10], g, cfg.T_ee[:10].copy(), cfg.q[:10].copy())
            kernels.fk_closed(m, qa[:10], g, cfg.T_ee[:10].copy(), q[:10])
            rows += [("exact FK with errors, generated (kernels.fk_closed)",
                      rate(lambda: kernels.fk_closed(m, qa, g, cfg.T_ee.copy(), q))),
                     ("the same, general kernel (kernels.fk)",
                      rate(lambda: kernels.fk(m, qa, g, cfg.T_ee.copy(), cfg.q.copy())))]
        print(f"\n{name}: {codegen_line(m)}; {n} poses, medians of {repeats}, load average "
              f"{os.getloadavg()[0]:.2f}")
        for label, r in rows:
            print(f"  {label}: {r:,.0f} poses/s")
        ratios = [f"{a[0].split(',')[0]} {a[1] / b[1]:.2f}" for a, b in zip(rows[::2], rows[1::2])]
        print(f"  closed form / general: {'; '.join(ratios)}")


def codegen_line(m):
    from pkmerror.core.kernels import codegen
    return codegen.coverage(m)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer poses and repeats")
    ap.add_argument("--poses", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--stages", action="store_true",
                    help="per-stage times on one thread instead of the table")
    ap.add_argument("--generated", action="store_true",
                    help="closed-form kernels against the general kernel only")
    a = ap.parse_args()
    n = a.poses or (20_000 if a.quick else 100_000)
    repeats = a.repeats or (3 if a.quick else 5)
    if a.generated:
        return generated(min(n, 50_000), repeats)
    if a.stages:
        for name in ("pkmt5", "prs3", "hexapod"):
            stages(pe.load_model(name), min(n, 50_000), repeats)
        return
    print(f"cores {os.cpu_count()}, numba {numba.__version__} with "
          f"{numba.get_num_threads()} threads, load average {os.getloadavg()[0]:.2f}")
    for model in ("pkmt5", "hexapod"):
        fc = first_calls(model)
        # (the import may compile or load a kernel already: counted apart;
        # a new model's own cost is the first calls: its generated kernel, its grid)
        print(f"{model}: fresh process, empty numba cache: import {fc[0]['import']:.1f} s + "
              f"first pe.emjm and kinematics.solve calls {fc[0]['first_call']:.1f} s "
              f"(compile); second process on that cache: import {fc[1]['import']:.2f} s + "
              f"first calls {fc[1]['first_call']:.2f} s (loads)")
    rows = []
    for name in ("pkmt5", "prs3", "hexapod"):
        try:
            m = pe.load_model(name)
        except pe.PkmError as exc:
            print(f"{name}: skipped, it does not load ({exc})")
            continue
        rows.append(bench_model(m, n, repeats))
    print(f"\nmedians of {repeats} repeats, {n} poses (FK: {max(1, n // 5)} poses); ratio: "
          f"the median of {2 * repeats + 1} alternating rounds' ratios")
    head = ("model", "EMJM+IK /s", "copy /s", "ratio", "IK /s", "EMJM given /s",
            "1 pose ms", "FK /s")
    print(" | ".join(head))
    for r in rows:
        print(" | ".join([f"{r['model']} (6x{r['errors']})", f"{r['emjm_ik']:,.0f}",
                          f"{r['copy']:,.0f}", f"{100 * r['ratio']:.2f} %", f"{r['ik']:,.0f}",
                          f"{r['emjm_given']:,.0f}", f"{r['one_pose_ms']:.3f}",
                          f"{r['fk']:,.0f}"]))
    for r in rows:
        if "spec" in r:
            print(f"{r['model']} closed-form specialist: {r['spec']:,.0f} poses/s "
                  f"({r['spec_out']:,.0f} into a preallocated J); generic EMJM+IK / "
                  f"specialist {r['spec_ratio']:.3f}, the median of {2 * repeats + 1} "
                  f"alternating rounds (target >= 0.5)")
    print(f"numba threading layer: {numba.threading_layer()}; load average now "
          f"{os.getloadavg()[0]:.2f}")
    print("\ntargets of issue 19 (pkmt5):")
    p = rows[0]
    for key, label, ok in (("ratio", "EMJM+IK / copy limit >= 10 %", p["ratio"] >= 0.10),
                           ("one_pose_ms", "one pose <= 0.1 ms", p["one_pose_ms"] <= 0.1)):
        print(f"  {label}: {'PASS' if ok else 'MISS'} ({p[key]:.4g})")
    print(f"  FK with errors >= 4 x the commit before the change: {p['fk']:,.0f} poses/s "
          f"here; the ratio is benchmarks/bench_ab.py's (one thread, the same run)")


if __name__ == "__main__":
    main()
