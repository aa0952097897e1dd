"""Command line: ``pkmerror calibrate``, ``pkmerror plan``, ``pkmerror simulate-measurements``.

The measurement file format is in docs/calibration.md and
:func:`pkmerror.calibration.identification.parse_measurements`. Every input is read and checked before
anything is written.
"""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from pkmerror.cli.base import app, force_option
from pkmerror.cli.common import fail, parse_tolerances, say as _say, starts_with
from pkmerror.errors import InputError, PkmError
from pkmerror.core.model import load_model

_WRITTEN = "# pkmerror"


def _ours(path: Path) -> bool:
    return starts_with(path, _WRITTEN)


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
              loss: str = typer.Option("huber", "--loss", help="huber (robust) | linear"),
              accept_poor_fit: bool = typer.Option(False, "--accept-poor-fit", help="write a "
                                                   "fit that fails the consistency test"),
              datum: Optional[Path] = typer.Option(None, "--datum", help="fiducials CSV: "
                                                   "name,base.x,base.y,base.z,x,y,z (mm)"),
              datum_sigma: Optional[float] = typer.Option(None, "--datum-sigma",
                                                          help="fiducial noise std, mm "
                                                          "(default the position sigma)"),
              validate: Optional[Path] = typer.Option(None, "--validate", help="measurements "
                                                      "at poses not used in the fit (CSV)"),
              cv: Optional[int] = typer.Option(None, "--cv", help="K: k-fold cross-"
                                               "validation (without --validate)"),
              units: Optional[str] = typer.Option(None, "--units", help="LENGTH,ANGLE of "
                                                  "columns without [unit] (default mm,deg)"),
              force: bool = force_option()):
    """Identify the machine's errors from measurements: pkmerror calibrate MODEL M.csv --out DIR."""
    from pkmerror.outputs import output_dir
    try:
        m = load_model(model)
        args, data = _calibrate_inputs(m, measurements, points, frame, sigma,
                                       identify_points, max_iter, tolerance, loss, datum,
                                       datum_sigma, units)
        val_data = _validation_inputs(m, validate, cv, units, args, data)
        with _status("calibrating"):
            cal = _fit(m, data, args, accept_poor_fit)
            val = _validation(m, cal, data, args, val_data, cv)
        command = "pkmerror calibrate " + " ".join(sys.argv[2:]) \
            if sys.argv[1:2] == ["calibrate"] else f"pkmerror calibrate {model} {measurements}"
        with output_dir(out, force=force, command="calibrate",
                        inputs=[model, measurements, datum, validate]) as tmp:
            _write_calibration(cal, data, tmp, command, val)
    except PkmError as exc:
        fail(exc)
    _summary(m, cal, data, val, validate, out)


def _calibrate_inputs(m, measurements, points, frame, sigma, identify_points, max_iter,
                      tolerance, loss, datum, datum_sigma, units):
    """Every input of calibrate read and checked: (calibrate kwargs, parsed file)."""
    from pkmerror.calibration import identification as C
    from pkmerror.calibration.io import parse_datum
    sig = parse_sigma(sigma)
    frame = _check_frame(frame)
    if max_iter < 1:
        raise InputError(f"--max-iter must be >= 1, got {max_iter}")
    if loss not in C.LOSSES:
        raise InputError(f"--loss must be one of {', '.join(C.LOSSES)}, got {loss!r}")
    C.parse_units(units)
    pts = parse_points(points)
    prior = parse_tolerances(m, tolerance)
    src = str(measurements)
    data = C.parse_measurements(m, _read_text(measurements, "MEASUREMENTS"), src, units=units)
    _check_kind(data, pts, src, identify_points)
    N, per = len(data["q"]), data["measured"][0].size if pts is not None else 6
    need = C.identifiable_count(m, pts, frame)
    if N * per < need + (3 * len(pts) if identify_points else 0):
        raise InputError(f"{src}: {N} measurement rows give {N * per} values, fewer than "
                         f"the {need} parameters such measurements can identify; "
                         f"measure at more poses")
    dat = None
    if datum is not None:
        if frame != "unknown":
            raise InputError("--datum fixes an unknown instrument frame: use it with "
                             "--frame unknown")
        base, meas, _ = parse_datum(_read_text(datum, "--datum"), str(datum), units)
        dat = (base, meas)
    if datum_sigma is not None and not (np.isfinite(datum_sigma) and datum_sigma > 0):
        raise InputError(f"--datum-sigma must be a positive number (mm), got {datum_sigma}")
    args = dict(points=pts, frame=frame, sigma=sig, prior=prior,
                identify_points=identify_points, max_iter=max_iter, loss=loss, datum=dat,
                datum_sigma=datum_sigma)
    return args, data


def _check_kind(data, pts, src, identify_points):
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


def _validation_inputs(m, validate, cv, units, args, data):
    from pkmerror.calibration import identification as C
    if validate is not None and cv is not None:
        raise InputError("--validate and --cv: give one (--cv is for when there is no "
                         "validation file)")
    if cv is not None and not 2 <= cv <= len(data["q"]):
        raise InputError(f"--cv must be from 2 to the number of measurements "
                         f"({len(data['q'])}), got {cv}")
    if validate is None:
        return None
    src = str(validate)
    val = C.parse_measurements(m, _read_text(validate, "--validate"), src, units=units,
                               allow_repeats=True)
    if val["kind"] != data["kind"] or val["k"] != data["k"]:
        raise InputError(f"--validate {src!r} holds {val['kind']} measurements "
                         f"({val['k']}), the calibration file {data['kind']} ({data['k']})")
    return val


def _fit(m, data, args, accept):
    """The calibration; a failed consistency test raises, unless ``accept``: then the
    fit is returned and carries its diagnosis (cal.fit)."""
    import warnings
    from pkmerror.calibration import identification as C
    from pkmerror.errors import CalibrationError
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")             # cal.warnings: printed by _summary
        try:
            return C.calibrate(m, data["q"], data["measured"], **args)
        except CalibrationError:
            if not accept:
                raise
        cal = C.calibrate(m, data["q"], data["measured"], check=False, **args)
    cal.fit["accepted"] = True
    return cal


def _validation(m, cal, data, args, val_data, cv):
    from pkmerror.calibration.identification import cross_validate
    if val_data is not None:
        v = cal.validate(val_data["q"], val_data["measured"])
        for p in v["poses"]:
            p["file_row"] = int(val_data["rows"][p["row"]])
        v["source_rows"] = val_data["rows"]
        return v
    if cv is not None:
        return cross_validate(m, data["q"], data["measured"], cv, **args)
    return None


def _summary(m, cal, data, val, validate, out):
    idn = cal.identifiability
    f = cal.fit
    _say(f"{m.name}: {len(data['q'])} measurements, {cal.info['iterations']} iterations, "
         f"rank {idn.attrs['rank']} of {idn.attrs['n_parameters']} parameters")
    _say(f"position residual rms: before {f['rms_before']:.4g} mm, after "
         f"{f['rms_after']:.4g} mm (inliers {f['rms_after_inliers']:.4g} mm)")
    _say(f"fit: {f['loss']} loss, chi2/dof {f['chi2_dof']:.3g} (p {f['p_value']:.3g}), "
         f"condition number {f['condition_number']:.3g}")
    if cal.outliers:
        _say(f"outliers (beyond 4 sigma): " + ", ".join(
            f"row {int(data['rows'][o['index']])} ({o['z']:.3g} sigma, "
            f"{o['residual_mm']:.3g} mm)" for o in cal.outliers))
    else:
        _say("outliers: none")
    counts = {s: int(np.sum(idn['status'].values == s))
              for s in ("identifiable", "combined", "unidentifiable")}
    _say("errors: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    _say(cal.frame_statement)
    for w in cal.warnings:
        _say(f"warning: {w}")
    if not f["passed"]:
        _say(f"warning: the fit fails the consistency test, written on --accept-poor-fit: "
             f"{f['diagnosis']}")
    if val is not None:
        what = f"{val['k']}-fold cross-validation" if "k" in val else \
            f"validation ({validate}, {val['n']} measurements)"
        _say(f"{what}: position error rms before {val['before']['rms']:.4g} mm, after "
             f"{val['after']['rms']:.4g} mm; max {val['after']['max']:.4g} mm, p95 "
             f"{val['after']['p95']:.4g} mm")
        if "poses" in val:
            rp = val["repeatability"]
            _say(f"pose accuracy AP (ISO 9283) largest: before {val['ap_before_max']:.4g} mm, "
                 f"after {val['ap_after_max']:.4g} mm; repeatability RP "
                 + ("n/a (no pose repeated)" if np.isnan(rp) else f"{rp:.4g} mm"))
    _say(f"written: {out}")


class _status:
    def __init__(self, what):
        self.what = what

    def __enter__(self):
        sys.stderr.write(f"{self.what}...\n")
        return self

    def __exit__(self, *a):
        return False


def _write_calibration(cal, data, tmp: Path, command: str, validation=None) -> None:
    from pkmerror.calibration.report import write_report
    write_report(cal, data, tmp, command, validation)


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
         force: bool = force_option("replace a foreign file")):
    """Poses that maximise the identification information: pkmerror plan MODEL --n 30 --out poses.csv."""
    from pkmerror.calibration import identification as C
    from pkmerror.outputs import output_file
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
        fail(exc)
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
    from pkmerror.calibration import identification as C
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
                          poses: Optional[Path] = typer.Option(None, "--poses", help="CSV "
                                                               "with the actuator columns "
                                                               "(e.g. from plan)"),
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
                          fiducials: Optional[str] = typer.Option(
                              None, "--fiducials", help="\"x,y,z;...\" base-frame points "
                              "(mm): write their measurement, a --datum file, instead"),
                          force: bool = force_option("replace a foreign file")):
    """Measurements of a machine with given errors, for trying calibrate without a machine."""
    from pkmerror.calibration import identification as C
    from pkmerror.core import screw
    from pkmerror.outputs import output_file
    try:
        m = load_model(model)
        sig = parse_sigma(sigma)
        g = read_errors_toml(m, errors)
        if (poses is None) == (fiducials is None):
            raise InputError("give --poses (measurements at poses) or --fiducials (a "
                             "datum file), one of them")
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
        comment = (f"pkmerror simulate-measurements of {m.name}: errors {errors}, noise "
                   f"{sig[0]} mm / {sig[1]} rad, seed {seed}")
        if fiducials is not None:
            text, n = _datum_text(parse_points(fiducials), Treg, sig, seed, comment)
        else:
            q = _read_poses(m, poses)
            n = len(q)
            meas = C.simulate_measurements(m, q, g, points=pts, registration=Treg, sigma=sig,
                                           seed=seed)
            text = C.format_measurements(m, q, meas, comment=comment)
        with output_file(out, force=force, suffix=".csv", recognise=_ours,
                         command="simulate-measurements",
                         inputs=[model, errors, poses]) as tmp:
            Path(tmp).write_text(text)
    except PkmError as exc:
        fail(exc)
    what = "fiducial measurements (a --datum file)" if fiducials else "measurements"
    _say(f"{m.name}: {n} simulated {what} written: {out}")


def _datum_text(base, Treg, sig, seed, comment):
    """A datum file: fiducials at base-frame points, measured in the frame Treg."""
    T = np.eye(4) if Treg is None else Treg
    meas = base @ T[:3, :3].T + T[:3, 3] + np.random.default_rng(seed).normal(0, sig[0],
                                                                               base.shape)
    lines = [f"# {comment}", "name,base.x,base.y,base.z,x,y,z"]
    for i, (b, mm) in enumerate(zip(base, meas)):
        lines.append(f"F{i + 1}," + ",".join(f"{v:.10g}" for v in np.concatenate([b, mm])))
    return "\n".join(lines) + "\n", len(base)
