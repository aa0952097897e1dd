"""Command line: ``pkmerror calibrate``, ``pkmerror plan``, ``pkmerror simulate-measurements``.

The measurement file format is in docs/calibration.md and
:func:`pkmerror.calibration.parse_measurements`. Every input is read and checked before
anything is written.
"""
from __future__ import annotations

import html
import sys
import tomllib
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from .cli import _fail, _tolerances, app, console
from .errors import InputError, PkmError
from .model import load_model

_WRITTEN = "# pkmerror"


def _say(text: str) -> None:
    """One plain line on stdout: no markup, never wrapped at the terminal width."""
    console.print(text, markup=False, highlight=False, soft_wrap=True)


def _ours(path: Path) -> bool:
    try:
        with open(path) as fh:
            return fh.readline().startswith(_WRITTEN)
    except OSError:
        return False


def _read_text(path: Path, option: str) -> str:
    try:
        return Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{option} {str(path)!r} cannot be read: "
                         f"{getattr(exc, 'strerror', None) or exc}") from None


def parse_points(text: Optional[str]):
    """--points "x,y,z;x,y,z" (mm, EE axes) -> (k, 3) or None."""
    if text is None:
        return None
    pts = []
    for i, item in enumerate(text.split(";")):
        try:
            v = [float(t) for t in item.split(",")]
        except ValueError:
            raise InputError(f"--points: target {i + 1} {item.strip()!r} is not three "
                             f"numbers x,y,z (mm)") from None
        if len(v) != 3 or not np.all(np.isfinite(v)):
            raise InputError(f"--points: target {i + 1} {item.strip()!r} is not three "
                             f"finite numbers x,y,z (mm)")
        pts.append(v)
    return np.array(pts)


def parse_sigma(text: str):
    try:
        sp, sr = (float(t) for t in text.split(","))
    except ValueError:
        raise InputError(f"--sigma {text!r}: expected two numbers MM,RAD, e.g. 0.01,2e-5") \
            from None
    if not (sp > 0 and sr > 0 and np.isfinite(sp) and np.isfinite(sr)):
        raise InputError(f"--sigma {text!r}: both values must be > 0")
    return sp, sr


def _check_frame(frame: str) -> str:
    if frame not in ("base", "unknown"):
        raise InputError(f"--frame must be base or unknown, got {frame!r}")
    return frame


# --------------------------------------------------------------------------- calibrate
@app.command()
def calibrate(model: str, measurements: Path,
              out: Path = typer.Option(..., "--out", help="output folder (written atomically)"),
              points: Optional[str] = typer.Option(None, "--points", help="target coordinates "
                                                   "in EE axes, mm: \"x,y,z;x,y,z;...\" "
                                                   "(for x,y,z or p1.x,... files)"),
              frame: str = typer.Option("base", "--frame", help="base | unknown (the "
                                        "instrument's registration is identified too)"),
              sigma: str = typer.Option("0.01,2e-5", "--sigma", help="noise std MM,RAD"),
              identify_points: bool = typer.Option(False, "--identify-points",
                                                   help="identify the targets' offsets too"),
              max_iter: int = typer.Option(50, "--max-iter", help="Gauss-Newton iterations"),
              tolerance: List[str] = typer.Option([], "--tolerance", help="NAME=VALUE: the "
                                                  "prior std of one error, mm or deg "
                                                  "(repeatable; 0 holds it at 0; default "
                                                  "the model's tolerances or 0.1 mm / "
                                                  "0.1 deg)"),
              force: bool = typer.Option(False, "--force", help="write beside foreign files")):
    """Identify the machine's errors from measurements: pkmerror calibrate MODEL M.csv --out DIR."""
    from . import calibration as C
    from .outputs import output_dir
    try:
        m = load_model(model)
        sig = parse_sigma(sigma)
        frame = _check_frame(frame)
        if max_iter < 1:
            raise InputError(f"--max-iter must be >= 1, got {max_iter}")
        pts = parse_points(points)
        prior = _tolerances(m, tolerance)
        src = str(measurements)
        data = C.parse_measurements(m, _read_text(measurements, "MEASUREMENTS"), src)
        if data["kind"] == "pose":
            if pts is not None:
                raise InputError(f"{src}: the file holds full poses (x,y,z,rx,ry,rz); "
                                 f"--points is for target measurements")
        else:
            if pts is None:
                raise InputError(f"{src}: the file holds {data['k']} target(s); give their "
                                 f"EE coordinates with --points \"x,y,z;...\"")
            if len(pts) != data["k"]:
                raise InputError(f"--points gives {len(pts)} target(s), the file {src!r} "
                                 f"has {data['k']}")
        if identify_points and pts is None:
            raise InputError("--identify-points needs target measurements and --points")
        N, per = len(data["q"]), data["measured"][0].size if pts is not None else 6
        need = C.identifiable_count(m, pts, frame)
        if N * per < need + (3 * len(pts) if identify_points else 0):
            raise InputError(f"{src}: {N} measurement rows give {N * per} values, fewer than "
                             f"the {need} parameters such measurements can identify; "
                             f"measure at more poses")
        with _status("calibrating"):
            cal = C.calibrate(m, data["q"], data["measured"], points=pts, frame=frame,
                              sigma=sig, prior=prior, identify_points=identify_points,
                              max_iter=max_iter)
        command = "pkmerror calibrate " + " ".join(sys.argv[2:]) \
            if sys.argv[1:2] == ["calibrate"] else f"pkmerror calibrate {model} {src}"
        with output_dir(out, force=force, command="calibrate",
                        inputs=[model, measurements]) as tmp:
            _write_calibration(cal, data, tmp, command)
    except PkmError as exc:
        _fail(exc)
    idn = cal.identifiability
    a = cal.residuals["after"].values
    b = cal.residuals["before"].values
    _say(f"{m.name}: {len(a)} measurements, {cal.info['iterations']} iterations, "
                  f"rank {idn.attrs['rank']} of {idn.attrs['n_parameters']} parameters")
    _say(f"position residual rms: before {_rms_pos(b, cal):.4g} mm, after "
                  f"{_rms_pos(a, cal):.4g} mm")
    counts = {s: int(np.sum(idn['status'].values == s))
              for s in ("identifiable", "combined", "unidentifiable")}
    _say("errors: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    _say(f"written: {out}")


class _status:
    def __init__(self, what):
        self.what = what

    def __enter__(self):
        sys.stderr.write(f"{self.what}...\n")
        return self

    def __exit__(self, *a):
        return False


def _rms_pos(r, cal):
    """rms of the position residual norms (mm): per target, or the pose's dp."""
    if cal.points is None:
        return float(np.sqrt(np.mean(np.sum(r[:, :3] ** 2, 1))))
    return float(np.sqrt(np.mean(np.sum(r.reshape(len(r), -1, 3) ** 2, -1))))


def _norms(r, cal):
    if cal.points is None:
        return np.linalg.norm(r[:, :3], axis=1)
    return np.linalg.norm(r.reshape(len(r), -1, 3), axis=-1).max(1)


def _write_calibration(cal, data, tmp: Path, command: str) -> None:
    from .outputs import write_netcdf
    # cal.save's two files, the netCDF built in memory (a full disk never reaches HDF5)
    write_netcdf(cal.to_dataset(), tmp / "calibration.nc")
    (tmp / "calibration.toml").write_text(cal.errors_toml())
    idn = cal.identifiability
    lines = ["error,kind,value,unit,posterior_std,prior_std,status"]
    for i, n in enumerate(idn["error"].values):
        k = str(idn["kind"].values[i])
        f = np.degrees if k == "angle" else (lambda x: x)
        lines.append(f"{n},{k},{f(idn['value'].values[i]):.9g},{'deg' if k == 'angle' else 'mm'},"
                     f"{f(idn['posterior_std'].values[i]):.6g},{f(idn['prior_std'].values[i]):.6g},"
                     f"{idn['status'].values[i]}")
    _write_lines(tmp / "errors.csv", lines)
    lines = ["error,status,posterior_over_prior_std,combination"]
    for i, n in enumerate(idn["error"].values):
        combo = str(idn["combination"].values[i]).replace('"', "'")
        lines.append(f"{n},{idn['status'].values[i]},{idn['std_ratio'].values[i]:.4g},\"{combo}\"")
    _write_lines(tmp / "identifiability.csv", lines)
    b, a = cal.residuals["before"].values, cal.residuals["after"].values
    comps = list(cal.residuals["component"].values)
    lines = ["row," + ",".join(f"before.{c}" for c in comps) + "," +
             ",".join(f"after.{c}" for c in comps) + ",before_norm_mm,after_norm_mm"]
    nb, na = _norms(b, cal), _norms(a, cal)
    for r in range(len(a)):
        lines.append(",".join([str(int(data["rows"][r]))] + [f"{v:.6g}" for v in b[r]] +
                              [f"{v:.6g}" for v in a[r]] + [f"{nb[r]:.6g}", f"{na[r]:.6g}"]))
    _write_lines(tmp / "residuals.csv", lines)
    _figures(cal, data, nb, na, tmp)
    _report(cal, tmp, command, nb, na)


def _write_lines(path: Path, lines: list[str]) -> None:
    """CSV text lines written through outputs.write_csv (formula-like cells prefixed)."""
    import csv

    from .outputs import write_csv
    rows = list(csv.reader(lines))
    write_csv(path, rows[1:], header=rows[0])


def _figures(cal, data, nb, na, tmp):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    what = "|dp|" if cal.points is None else "max target |dp|"
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    ax[0].hist(nb, bins=20, color="tab:red")
    ax[0].set_xlabel(f"{what} before (mm)")
    ax[0].set_ylabel("measurements")
    ax[1].hist(na * 1000, bins=20, color="tab:blue")
    ax[1].set_xlabel(f"{what} after (µm)")
    ax[1].set_ylabel("measurements")
    fig.tight_layout()
    fig.savefig(tmp / "residual_histogram.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    ax[0].plot(data["rows"], nb, "o-", color="tab:red", ms=3)
    ax[0].set_ylabel(f"{what} before (mm)")
    ax[1].plot(data["rows"], na * 1000, "o-", color="tab:blue", ms=3)
    ax[1].set_ylabel(f"{what} after (µm)")
    ax[1].set_xlabel("file row")
    fig.tight_layout()
    fig.savefig(tmp / "residual_per_measurement.png", dpi=110)
    plt.close(fig)
    from . import calibration as C
    from . import kinematics as kin
    m = cal.model
    # against the pose: the nominal task coordinates of each measurement's commands
    X = C.task_coordinates(m, kin.solve_fk(m, data["q"]).T_ee)
    fig, ax = plt.subplots(1, len(m.task_names), figsize=(2.6 * len(m.task_names), 3),
                           sharey=True, squeeze=False)
    for j, a in enumerate(ax[0]):
        ang = m.task_kinds[j] == "angle"
        a.plot(np.degrees(X[:, j]) if ang else X[:, j], na * 1000, "o", ms=3,
               color="tab:blue")
        a.set_xlabel(f"{m.task_names[j]} ({'deg' if ang else 'mm'})")
    ax[0][0].set_ylabel(f"{what} after (µm)")
    fig.tight_layout()
    fig.savefig(tmp / "residual_vs_pose.png", dpi=110)
    plt.close(fig)


def _report(cal, tmp, command, nb, na):
    idn = cal.identifiability
    m = cal.model
    rows = []
    for i, n in enumerate(idn["error"].values):
        k = str(idn["kind"].values[i])
        f, u = (np.degrees, "deg") if k == "angle" else ((lambda x: x), "mm")
        rows.append(f"<tr><td>{html.escape(str(n))}</td><td>{f(idn['value'].values[i]):.5g} {u}"
                    f"</td><td>{f(idn['posterior_std'].values[i]):.3g}</td>"
                    f"<td>{idn['std_ratio'].values[i]:.3f}</td><td>{idn['status'].values[i]}"
                    f"</td><td>{html.escape(str(idn['combination'].values[i]))}</td></tr>")
    R = cal.registration
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>{html.escape(m.name)}: calibration</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}
td,th{{padding:2px 8px;border-bottom:1px solid #ddd;font-size:90%}}</style></head><body>
<h1>{html.escape(m.name)}: calibration</h1>
<p>Command: <code>{html.escape(command)}</code></p>
<p>{len(na)} measurements ({html.escape(cal.info['measurement'])}, frame
{html.escape(cal.info['frame'])}, noise {cal.info['sigma_mm']} mm / {cal.info['sigma_rad']} rad),
{cal.info['iterations']} Gauss-Newton iterations ({'converged' if cal.info['converged'] else
'NOT converged'}). Identifiable rank {idn.attrs['rank']} of {idn.attrs['n_parameters']}
parameters.</p>
<p>Residual (position) rms: before {np.sqrt(np.mean(nb ** 2)):.4g} mm, after
{np.sqrt(np.mean(na ** 2)) * 1000:.4g} µm; max after {na.max() * 1000:.4g} µm.</p>
<p>Registration (instrument &lt;- base):</p><pre>{html.escape(np.array2string(R, precision=6, suppress_small=True))}</pre>
<img src="residual_histogram.png"><img src="residual_per_measurement.png">
<img src="residual_vs_pose.png">
<h2>Identified errors</h2>
<table><tr><th>error</th><th>value</th><th>posterior std</th><th>posterior / prior std</th>
<th>status</th><th>combinations</th></tr>{''.join(rows)}</table>
<p>Files: calibration.nc (everything, netCDF), calibration.toml (errors, mm and deg; use
with <code>pkmerror ik {html.escape(m.name)} --pose ... --calibration calibration.nc</code>),
errors.csv, identifiability.csv, residuals.csv.</p></body></html>
"""
    (tmp / "report.html").write_text(page)


# --------------------------------------------------------------------------- plan
@app.command()
def plan(model: str,
         n: int = typer.Option(30, "--n", help="poses to plan"),
         out: Path = typer.Option(..., "--out", help="CSV file of poses and commands"),
         criterion: str = typer.Option("D", "--criterion", help="D | E | O1"),
         candidates: int = typer.Option(2000, "--candidates", help="Sobol candidate poses"),
         points: Optional[str] = typer.Option(None, "--points", help="targets \"x,y,z;...\" "
                                              "(mm, EE axes); default full poses"),
         frame: str = typer.Option("base", "--frame", help="base | unknown"),
         seed: int = typer.Option(0, "--seed", help="seed of the candidates"),
         force: bool = typer.Option(False, "--force", help="replace a foreign file")):
    """Poses that maximise the identification information: pkmerror plan MODEL --n 30 --out poses.csv."""
    from . import calibration as C
    from .outputs import output_file
    try:
        m = load_model(model)
        if n < 1:
            raise InputError(f"--n must be >= 1, got {n}")
        if candidates < n:
            raise InputError(f"--candidates must be >= --n ({n}), got {candidates}")
        pts = parse_points(points)
        frame = _check_frame(frame)
        if criterion not in C.CRITERIA:
            raise InputError(f"--criterion must be one of {', '.join(C.CRITERIA)}, got "
                             f"{criterion!r}")
        ds = C.plan_measurements(m, n, candidates=candidates, criterion=criterion, points=pts,
                                 frame=frame, seed=seed)
        text = _plan_text(m, ds)
        with output_file(out, force=force, suffix=".csv", recognise=_ours,
                         command="plan", inputs=[model]) as tmp:
            Path(tmp).write_text(text)
    except PkmError as exc:
        _fail(exc)
    _say(f"{m.name}: {n} poses, criterion {criterion} = {ds.attrs['value']:.6g} "
                  f"(random {n} poses: {ds.attrs['random_value']:.6g}); written: {out}")


def _plan_text(m, ds):
    q = ds["q"].values
    X = ds["X"].values
    deg = np.array([k == "R" for k in m.actuator_kinds])
    qo = q.copy()
    qo[:, deg] = np.degrees(qo[:, deg])
    Xo = X.copy()
    ang = np.array([k == "angle" for k in m.task_kinds])
    Xo[:, ang] = np.degrees(Xo[:, ang])
    head = [f"{_WRITTEN} plan of {m.name}: criterion {ds.attrs['criterion']} = "
            f"{ds.attrs['value']:.6g} (mean of 10 random sets: {ds.attrs['random_value']:.6g})",
            "# actuators in mm (deg for R); task.* are the nominal task coordinates (mm, deg)",
            ",".join(list(m.actuator_names) + [f"task.{t}" for t in m.task_names])]
    body = [",".join(f"{v:.10g}" for v in np.concatenate([a, b])) for a, b in zip(qo, Xo)]
    return "\n".join(head + body) + "\n"


def _read_poses(m, path: Path):
    """Commands (N, n_act) from a poses file (actuator columns, optional task.* columns)."""
    from . import calibration as C
    import csv
    text = _read_text(path, "--poses")
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise InputError(f"--poses {str(path)!r}: no header and rows")
    rows = list(csv.reader([ln for _, ln in lines]))
    header = [c.strip() for c in rows[0]]
    for j, c in enumerate(header):
        if c not in m.actuator_names and not (c.startswith("task.") and
                                             c[5:] in m.task_names):
            raise InputError(f"--poses {str(path)!r}: header (row {lines[0][0]}), column "
                             f"{j + 1}: unknown column {c!r} (expected the actuators "
                             f"{', '.join(m.actuator_names)} and optional task.* columns)")
    for a in m.actuator_names:
        if a not in header:
            raise InputError(f"--poses {str(path)!r}: header (row {lines[0][0]}): missing "
                             f"column {a!r}")
    idx = [header.index(a) for a in m.actuator_names]
    q = np.empty((len(rows) - 1, m.n_actuators))
    for r, row in enumerate(rows[1:]):
        ln = lines[r + 1][0]
        if len(row) != len(header):
            raise InputError(f"--poses {str(path)!r}: row {ln} has {len(row)} fields, the "
                             f"header {len(header)}")
        for a, j in enumerate(idx):
            v = C.parse_cell(row[j], f"--poses {str(path)!r}: row {ln}, column {header[j]!r}")
            q[r, a] = np.radians(v) if m.actuator_kinds[a] == "R" else v
    return q


def read_errors_toml(m, path: Path, option: str = "--errors") -> dict:
    """Errors from a TOML file ([errors] table or top level: name = value, mm / deg)."""
    try:
        doc = tomllib.loads(_read_text(path, option))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{option} {str(path)!r}: not valid TOML: {exc}") from None
    table = doc.get("errors", doc)
    if not isinstance(table, dict):
        raise InputError(f"{option} {str(path)!r}: expected a table of name = value")
    g = {}
    for k, v in table.items():
        if k not in m.error_names:
            raise InputError(f"{option} {str(path)!r}: unknown error {k!r} for model "
                             f"{m.name!r}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise InputError(f"{option} {str(path)!r}: error {k!r}: {v!r} is not a number")
        g[k] = np.radians(v) if m.error_kinds[m.error_index(k)] == "angle" else float(v)
    return g


@app.command("simulate-measurements")
def simulate_measurements(model: str,
                          errors: Path = typer.Option(..., "--errors", help="TOML of errors "
                                                      "(mm, deg), e.g. a calibration.toml"),
                          poses: Path = typer.Option(..., "--poses", help="CSV with the "
                                                     "actuator columns (e.g. from plan)"),
                          out: Path = typer.Option(..., "--out", help="measurement CSV"),
                          sigma: str = typer.Option("0.01,2e-5", "--sigma",
                                                    help="noise std MM,RAD"),
                          points: Optional[str] = typer.Option(None, "--points",
                                                               help="targets \"x,y,z;...\" "
                                                               "(mm, EE axes); default "
                                                               "full poses"),
                          registration: Optional[str] = typer.Option(
                              None, "--registration", help="instrument frame: "
                              "\"x,y,z,rx,ry,rz\" (mm, rotation vector deg); default base"),
                          seed: int = typer.Option(0, "--seed", help="noise seed"),
                          force: bool = typer.Option(False, "--force",
                                                     help="replace a foreign file")):
    """Measurements of a machine with given errors, for trying calibrate without a machine."""
    from . import calibration as C
    from . import screw
    from .outputs import output_file
    try:
        m = load_model(model)
        sig = parse_sigma(sigma)
        g = read_errors_toml(m, errors)
        q = _read_poses(m, poses)
        pts = parse_points(points)
        Treg = None
        if registration is not None:
            try:
                v = [float(t) for t in registration.split(",")]
            except ValueError:
                v = []
            if len(v) != 6 or not np.all(np.isfinite(v)):
                raise InputError(f"--registration {registration!r}: expected six numbers "
                                 f"x,y,z,rx,ry,rz (mm, deg)")
            Treg = screw.make_transform(screw.exp_so3(np.radians(v[3:])), np.array(v[:3]))
        meas = C.simulate_measurements(m, q, g, points=pts, registration=Treg, sigma=sig,
                                       seed=seed)
        text = C.format_measurements(m, q, meas, comment=(
            f"pkmerror simulate-measurements of {m.name}: errors {errors}, noise "
            f"{sig[0]} mm / {sig[1]} rad, seed {seed}"))
        with output_file(out, force=force, suffix=".csv", recognise=_ours,
                         command="simulate-measurements",
                         inputs=[model, errors, poses]) as tmp:
            Path(tmp).write_text(text)
    except PkmError as exc:
        _fail(exc)
    _say(f"{m.name}: {len(q)} simulated measurements written: {out}")
