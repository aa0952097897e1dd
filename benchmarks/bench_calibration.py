"""Benchmark and acceptance run of the calibration (docs/calibration.md).

    .venv/bin/python benchmarks/bench_calibration.py              # pkmt5, everything
    .venv/bin/python benchmarks/bench_calibration.py --quick      # no planning draws

On pkmt5 with a random true error vector of +-0.5 mm / +-0.5 deg over all 51 errors (seed
``--seed``), noise 0.01 mm per axis and 2e-5 rad, held-out poses: 200 random poses of W
(the calibrated model's prediction at their commands against the exact FK of the machine
with the true errors). Prints the machine, then:

- before calibration: rms |dp| of the nominal model at the held-out poses (also the mean
  over 10 error draws);
- full poses at 64 random poses, base frame: rms / max |dp|, rms |dth|;
- the tool tip alone in an unknown tracker frame, 64 poses: rms / max;
- compensation: ``inverse_kinematics(m, X, errors=cal.errors)`` on the true machine: max
  |dp| of O' at the held-out X;
- the laser-tracker example of docs/calibration.md: three targets, unknown frame, 40
  planned poses (``plan_measurements(..., points=..., frame="unknown")``);
- planning: 20 D-optimal poses against 20 random ones, 10 noise draws;
- time of ``calibrate`` on 64 poses, median of ``--repeats``, with the nominal EMJM as the
  Jacobian (default) and with central differences of the exact FK at every iterate (the
  baseline, measured in the same run), and their iterations; the default loss is "huber",
  and the least-squares fit ("linear") is timed and compared in the same run;
- outliers (issue 17): the 64 full poses with 3 rows shifted by 2 mm, held-out rms / max
  with the robust default and with least squares, and the rows each names;
- datum (issue 17): the tool tip in an unknown tracker frame, 64 poses, with 4 fiducials
  at the rail-bed corners (0.01 mm noise): the largest miss of the true tool tip at 100
  compensated held-out poses, in the machine frame, with the datum, without it, and with
  the exact registration given (frame base after mapping the data back);
- a table of the targets with PASS / MISS.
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
from pkmerror.calibration import identification as C  # noqa: E402
from pkmerror.core import kinematics as kin  # noqa: E402
from pkmerror.core import screw  # noqa: E402
from pkmerror.analysis import workspace

SIGMA = (0.01, 2e-5)


def errors(m, seed, size=0.5):
    rng = np.random.default_rng(seed)
    kinds = np.array(m.error_kinds)
    return rng.uniform(-1, 1, m.n_errors) * np.where(kinds == "angle", np.radians(size), size)


def pos_stats(a, b):
    e = np.linalg.norm(a - b, axis=-1).reshape(-1)
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0, help="seed of the true error vector")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="skip the 10 planning draws")
    a = ap.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''}, "
          f"{len(os.sched_getaffinity(0))} usable cores, load {os.getloadavg()[0]:.2f}, "
          f"numpy {np.__version__}, python {platform.python_version()}")
    m = pe.load_model("pkmt5")
    g = errors(m, a.seed)
    Xh = workspace.sample(m, 200, "random", 99)
    qh = pe.inverse_kinematics(m, Xh)
    Th = kin.solve_fk(m, qh, g).T_ee
    Tn = kin.solve_fk(m, qh).T_ee
    res = {}
    res["before_rms"], res["before_max"] = pos_stats(Tn[:, :3, 3], Th[:, :3, 3])
    draws = [pos_stats(kin.solve_fk(m, qh[:50]).T_ee[:, :3, 3],
                       kin.solve_fk(m, qh[:50], errors(m, s)).T_ee[:, :3, 3])[0]
             for s in range(10)]
    print(f"before calibration: rms |dp| {res['before_rms']:.3f} mm, max "
          f"{res['before_max']:.3f} mm (mean rms over 10 error draws, 50 poses: "
          f"{np.mean(draws):.3f} mm)")

    q = pe.inverse_kinematics(m, workspace.sample(m, 64, "random", 1))
    meas = C.simulate_measurements(m, q, g, sigma=SIGMA, seed=3)
    times, times_exact, cpu = [], [], []
    for _ in range(a.repeats):
        C._NOMINAL_CACHE.clear()             # time the whole work, nominal FK and EMJM too
        t, c = time.perf_counter(), time.process_time()
        cal = pe.calibrate(m, q, meas)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    for _ in range(max(1, a.repeats // 2)):
        C._NOMINAL_CACHE.clear()
        t = time.perf_counter()
        cal_x = pe.calibrate(m, q, meas, jacobian="exact")
        times_exact.append(time.perf_counter() - t)
    times_lin = []
    for _ in range(a.repeats):
        C._NOMINAL_CACHE.clear()
        t = time.perf_counter()
        cal_lin = pe.calibrate(m, q, meas, loss="linear")
        times_lin.append(time.perf_counter() - t)
    Tp = cal.predict(qh)
    res["pose_rms"], res["pose_max"] = pos_stats(Tp[:, :3, 3], Th[:, :3, 3])
    dth = np.linalg.norm(screw.log_so3(Tp[:, :3, :3] @ np.swapaxes(Th[:, :3, :3], 1, 2)), axis=1)
    res["pose_dth"] = float(np.sqrt(np.mean(dth ** 2)))
    Tx = cal_x.predict(qh)
    print(f"full poses, 64 poses, base frame: rms |dp| {res['pose_rms'] * 1e3:.2f} um, max "
          f"{res['pose_max'] * 1e3:.2f} um, rms |dth| {res['pose_dth']:.2e} rad; rank "
          f"{cal.identifiability.attrs['rank']} of {m.n_errors}")
    print(f"  Jacobian = nominal EMJM: {np.median(times):.2f} s wall, {np.median(cpu):.2f} s "
          f"CPU (medians of {a.repeats}), "
          f"{cal.info['iterations']} iterations; exact FK differences at every iterate: "
          f"{np.median(times_exact):.2f} s, {cal_x.info['iterations']} iterations; ratio "
          f"{np.median(times_exact) / np.median(times):.1f}x; predictions differ by "
          f"{pos_stats(Tp[:, :3, 3], Tx[:, :3, 3])[1] * 1e3:.3f} um at most")
    res["time"] = float(np.median(times))
    print(f"  loss: huber (default) {np.median(times):.2f} s, linear {np.median(times_lin):.2f}"
          f" s (medians of {a.repeats}), ratio {np.median(times) / np.median(times_lin):.2f}x;"
          f" predictions differ by {pos_stats(Tp[:, :3, 3], cal_lin.predict(qh)[:, :3, 3])[1] * 1e3:.4f}"
          f" um at most; chi2/dof {cal.fit['chi2_dof']:.3f}, outliers {len(cal.outliers)}, "
          f"largest normalized residual {float(cal.residuals['z'].max()):.2f} sigma")
    outliers_case(m, g, q, qh, Th, res)
    idn = cal.identifiability
    r = int(idn.attrs["rank"])
    fk = kin.solve_fk(m, q)                 # the nominal configurations of the commands
    cfg = kin.Configuration.from_joints(m, fk.q, fk.T_ee)
    tol = np.where(np.array(m.error_kinds) == "angle", np.radians(0.1), 0.1)
    wrow = np.array([1 / SIGMA[0]] * 3 + [1 / SIGMA[1]] * 3)
    A = (pe.emjm(m, cfg) * wrow[None, :, None]).reshape(-1, m.n_errors) * tol
    sv = np.linalg.svd(A, compute_uv=False) / np.linalg.svd(A, compute_uv=False)[0]
    print(f"  base parameters: singular values of the scaled stacked EMJM, relative: "
          f"s_{r} = {sv[r - 1]:.2e}, s_{r + 1} = {sv[r]:.2e}; unidentifiable: "
          f"{', '.join(e for e, st in zip(idn['error'].values, idn['status'].values) if st == 'unidentifiable')}")
    combos = sorted({c for c, st in zip(idn["combination"].values, idn["status"].values)
                     if st == "combined"})
    print(f"  combined: {' | '.join(combos)}")

    Xc = Xh[:100]
    qc = pe.inverse_kinematics(m, Xc, errors=cal.errors)
    Tc = kin.solve_fk(m, qc, g).T_ee
    Tt = kin.task_pose(m, Xc)
    _, res["comp_max"] = pos_stats(Tc[:, :3, 3], Tt[:, :3, 3])
    _, unc = pos_stats(kin.solve_fk(m, pe.inverse_kinematics(m, Xc), g).T_ee[:, :3, 3],
                       Tt[:, :3, 3])
    print(f"compensation (100 held-out X): max |dp| {res['comp_max'] * 1e3:.2f} um "
          f"(uncompensated {unc:.3f} mm)")

    tool = np.array([[0.0, 0.0, -m.parameters["tool"]]])
    Treg = screw.make_transform(screw.exp_so3(np.array([0.3, -0.2, 1.0])),
                                np.array([1500.0, -300.0, 200.0]))
    mt = C.simulate_measurements(m, q, g, points=tool, registration=Treg, sigma=SIGMA, seed=4)
    datum_case(m, g, q, Xh[:100], tool, Treg, mt, res)
    t = time.perf_counter()
    cal_t = pe.calibrate(m, q, mt, points=tool, frame="unknown")
    tt = time.perf_counter() - t
    Pt = (Th[:, :3, :3] @ tool[0] + Th[:, :3, 3]) @ Treg[:3, :3].T + Treg[:3, 3]
    res["tool_rms"], res["tool_max"] = pos_stats(cal_t.predict(qh)[:, 0], Pt)
    print(f"tool tip, unknown tracker frame, 64 poses: rms {res['tool_rms'] * 1e3:.2f} um, "
          f"max {res['tool_max'] * 1e3:.2f} um; rank {cal_t.identifiability.attrs['rank']} "
          f"of {cal_t.identifiability.attrs['n_parameters']}; {tt:.2f} s")

    # the worked example of docs/calibration.md: its errors file is the seed-0 vector
    import tomllib
    doc = tomllib.loads(open(os.path.join(HERE, "..", "docs", "examples",
                                          "pkmt5_errors_seed0.toml")).read())["errors"]
    g_doc = np.array([np.radians(doc[n]) if k == "angle" else doc[n]
                      for n, k in zip(m.error_names, m.error_kinds)])
    assert np.allclose(g_doc, errors(m, 0), atol=1e-10)
    if a.seed != 0:
        Th = kin.solve_fk(m, qh, g_doc).T_ee
    g = g_doc
    pts = np.array([[0, 0, -250.0], [100, 0, -150.0], [0, 100, -150.0]])
    t = time.perf_counter()
    plan = pe.plan_measurements(m, 40, points=pts, frame="unknown")
    tp = time.perf_counter() - t
    qp = plan["q"].values
    Treg2 = screw.make_transform(screw.exp_so3(np.radians([0, 0, 30])),
                                 np.array([2000.0, 100.0, -300.0]))
    mp = C.simulate_measurements(m, qp, g, points=pts, registration=Treg2, sigma=SIGMA, seed=5)
    cal_e = pe.calibrate(m, qp, mp, points=pts, frame="unknown")
    Pe = (np.einsum("nij,kj->nki", Th[:, :3, :3], pts) + Th[:, None, :3, 3]) \
        @ Treg2[:3, :3].T + Treg2[:3, 3]
    ex_rms, ex_max = pos_stats(cal_e.predict(qh), Pe)
    Te = cal_e.predict(qh[:1])
    counts = {s: int(np.sum(cal_e.identifiability["status"].values == s))
              for s in ("identifiable", "combined", "unidentifiable")}
    Tex = np.linalg.inv(cal_e.registration) @ Treg2
    print(f"laser tracker, 3 targets, unknown frame, 40 planned poses (plan {tp:.1f} s, D "
          f"{plan.attrs['value']:.1f} vs random {plan.attrs['random_value']:.1f}): held-out "
          f"target rms {ex_rms * 1e3:.2f} um, max {ex_max * 1e3:.2f} um; rank "
          f"{cal_e.identifiability.attrs['rank']} of {cal_e.identifiability.attrs['n_parameters']};"
          f" {counts}; registration error {np.linalg.norm(Tex[:3, 3]) * 1e3:.2f} um, "
          f"{np.linalg.norm(screw.log_so3(Tex[:3, :3])):.2e} rad")
    assert Te.shape == (1, 3, 3)

    if not a.quick:
        t = time.perf_counter()
        plan = pe.plan_measurements(m, 20)
        qp = plan["q"].values
        wins, rows = 0, []
        for k in range(10):
            qr = pe.inverse_kinematics(m, workspace.sample(m, 20, "random", 100 + k))
            ra = pos_stats(pe.calibrate(m, qp, C.simulate_measurements(m, qp, g, seed=k))
                           .predict(qh)[:, :3, 3], Th[:, :3, 3])[0]
            rb = pos_stats(pe.calibrate(m, qr, C.simulate_measurements(m, qr, g, seed=k))
                           .predict(qh)[:, :3, 3], Th[:, :3, 3])[0]
            wins += ra < rb
            rows.append((ra, rb))
        res["wins"] = wins
        r = np.array(rows) * 1e3
        print(f"planning, 20 D-optimal vs 20 random poses, 10 noise draws: planned better in "
              f"{wins} of 10; held-out rms planned {np.median(r[:, 0]):.2f} um, random "
              f"{np.median(r[:, 1]):.2f} um (medians); {time.perf_counter() - t:.1f} s")

    targets = [("before calibration rms |dp| (about 3.6 mm)", res["before_rms"], None, "mm"),
               ("full poses: rms |dp| <= 0.008 mm", res["pose_rms"], 0.008, "mm"),
               ("full poses: max |dp| <= 0.02 mm", res["pose_max"], 0.02, "mm"),
               ("full poses: rms |dth| <= 2e-5 rad", res["pose_dth"], 2e-5, "rad"),
               ("tool tip, unknown frame: rms <= 0.015 mm", res["tool_rms"], 0.015, "mm"),
               ("tool tip, unknown frame: max <= 0.04 mm", res["tool_max"], 0.04, "mm"),
               ("compensation: max <= 0.02 mm", res["comp_max"], 0.02, "mm"),
               ("calibrate 64 poses < 10 s (wall)", res["time"], 10.0, "s"),
               ("3 rows off by 2 mm, huber: rms <= 0.010 mm", res["out_rms"], 0.010, "mm"),
               ("3 rows off by 2 mm, huber: max <= 0.020 mm", res["out_max"], 0.020, "mm"),
               ("datum: compensated tool tip max <= 0.04 mm", res["datum_max"], 0.04, "mm")]
    print("\n| target | measured | |\n|---|---|---|")
    for name, v, lim, u in targets:
        ok = "" if lim is None else ("PASS" if v <= lim else "MISS")
        print(f"| {name} | {v:.4g} {u} | {ok} |")
    if "wins" in res:
        print(f"| planning: planned better in >= 8 of 10 draws | {res['wins']} of 10 | "
              f"{'PASS' if res['wins'] >= 8 else 'MISS'} |")


def outliers_case(m, g, q, qh, Th, res):
    meas = C.simulate_measurements(m, q, g, sigma=SIGMA, seed=3)
    rows = [5, 20, 41]
    rng = np.random.default_rng(11)
    for r in rows:
        d = rng.normal(size=3)
        meas[r, :3, 3] += 2.0 * d / np.linalg.norm(d)
    hub = pe.calibrate(m, q, meas)
    lin = pe.calibrate(m, q, meas, loss="linear", check=False)
    res["out_rms"], res["out_max"] = pos_stats(hub.predict(qh)[:, :3, 3], Th[:, :3, 3])
    lr, lm = pos_stats(lin.predict(qh)[:, :3, 3], Th[:, :3, 3])
    print(f"outliers, rows {rows} of 64 shifted by 2 mm: huber rms {res['out_rms'] * 1e3:.2f} "
          f"um, max {res['out_max'] * 1e3:.2f} um, names rows "
          f"{[o['index'] for o in hub.outliers]}; linear rms {lr * 1e3:.1f} um, max "
          f"{lm * 1e3:.1f} um, its test: {lin.fit['diagnosis']}")


def datum_case(m, g, q, X, tool, Treg, mt, res):
    base = np.array([[-200.0, -700, 0], [-200, 700, 0], [1800, -700, 0], [1800, 700, 0]])
    fid = base @ Treg[:3, :3].T + Treg[:3, 3] + \
        np.random.default_rng(8).normal(0, 0.01, base.shape)
    Tx = kin.task_pose(m, X)
    target = Tx[:, :3, :3] @ tool[0] + Tx[:, :3, 3]

    def miss(cal):
        Tc = kin.solve_fk(m, pe.inverse_kinematics(m, X, errors=cal.errors), g).T_ee
        return float(np.linalg.norm(Tc[:, :3, :3] @ tool[0] + Tc[:, :3, 3] - target,
                                    axis=1).max())
    with_d = pe.calibrate(m, q, mt, points=tool, frame="unknown", datum=(base, fid))
    free = pe.calibrate(m, q, mt, points=tool, frame="unknown")
    Ti = np.linalg.inv(Treg)
    exact = pe.calibrate(m, q, mt @ Ti[:3, :3].T + Ti[:3, 3], points=tool)
    res["datum_max"] = miss(with_d)
    D = np.linalg.inv(free.registration) @ Treg
    print(f"datum, tool tip in an unknown frame, 64 poses, 4 fiducials: compensated max miss "
          f"{res['datum_max'] * 1e3:.1f} um with the datum, {miss(free) * 1e3:.1f} um without "
          f"(registration off by {np.linalg.norm(D[:3, 3]):.3f} mm / "
          f"{np.linalg.norm(screw.log_so3(D[:3, :3])):.1e} rad), {miss(exact) * 1e3:.1f} um "
          f"with the exact registration; without: {free.frame_statement}")


if __name__ == "__main__":
    main()
