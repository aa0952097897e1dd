"""Command line: ``pkmerror ik|fk|check|validate|analyze MODEL ...`` (Typer + Rich).

The only layer (with :mod:`pkmerror.report`) that prints or touches files.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from . import errormodel, execution, kinematics
from .errors import PkmError
from .model import load_model

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Geometric error models and sensitivity analysis of parallel kinematic "
                       "machines. MODEL is a built-in name (pkmt5, ...) or a model file path.")
console = Console()
err_console = Console(stderr=True)


def _fail(exc: Exception) -> None:
    """A user error: one plain-text line on stderr (never Rich markup, never wrapped), exit 2."""
    msg = " ".join(str(exc).split())
    sys.stderr.write(f"error: {msg}\n")
    sys.stderr.flush()
    raise typer.Exit(code=2)


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                    TimeElapsedColumn(), console=err_console, transient=False,
                    disable=not err_console.is_terminal and False)


def _pose_to_si(m, pose: List[float]) -> np.ndarray:
    if len(pose) != len(m.task_names):
        raise PkmError(f"--pose needs {len(m.task_names)} values ({', '.join(m.task_names)}), "
                       f"got {len(pose)}")
    return np.array([np.radians(v) if k == "angle" else v for v, k in zip(pose, m.task_kinds)])


_VALUES = {"allow_extra_args": True, "ignore_unknown_options": True}


def _values(ctx: typer.Context, flag: bool, name: str) -> List[float]:
    # negative numbers look like options to click: read them from the extra arguments
    if not flag:
        raise PkmError(f"{name} is required")
    try:
        return [float(a) for a in ctx.args]
    except ValueError:
        raise PkmError(f"{name}: expected numbers, got {' '.join(ctx.args)!r}") from None


@app.command(context_settings=_VALUES)
def ik(ctx: typer.Context, model: str,
       pose: bool = typer.Option(False, "--pose", help="followed by the task coordinates; "
                                 "lengths in mm, angles in deg (pkmt5: x y z alpha beta)"),
       method: str = typer.Option("auto", help="auto | closed-form | numerical"),
       calibration: Optional[Path] = typer.Option(None, "--calibration", help="a calibration "
                                                  "(calibration.nc or the calibrate --out "
                                                  "folder): the commands with which the "
                                                  "calibrated machine reaches the pose")):
    """Actuator values at one pose: pkmerror ik MODEL --pose x y z alpha beta."""
    try:
        m = load_model(model)
        X = _pose_to_si(m, _values(ctx, pose, "--pose"))
        errors = None
        if calibration is not None:
            from .calibration import load_calibration
            cal_path = calibration / "calibration.nc" if calibration.is_dir() else calibration
            errors = load_calibration(cal_path, model=m).errors
        q = kinematics.inverse_kinematics(m, X, method=method, errors=errors)
        T = kinematics.task_pose(m, X)
    except PkmError as exc:
        _fail(exc)
    t = Table(title=f"{m.name}: inverse kinematics")
    t.add_column("actuator")
    t.add_column("value", justify="right")
    t.add_column("unit")
    # the units fk --q reads: mm for P actuators, deg for R actuators
    for n, kind, v in zip(m.actuator_names, m.actuator_kinds, q):
        deg = kind == "R"
        t.add_row(n, f"{np.degrees(v) if deg else v:.6f}", "deg" if deg else "mm")
    console.print(t)
    if errors is not None:
        console.print(f"compensated: the machine of calibration {str(calibration)!r}")
    console.print("EE pose (R | O'):")
    console.print(np.array2string(T[:3], precision=6, suppress_small=True))


@app.command(context_settings=_VALUES)
def fk(ctx: typer.Context, model: str,
       q: bool = typer.Option(False, "--q", help="followed by the actuator values (mm / deg)")):
    """Exact forward kinematics of the nominal machine: pkmerror fk MODEL --q q1 q2 ..."""
    try:
        m = load_model(model)
        q = _values(ctx, q, "--q")
        if len(q) != m.n_actuators:
            raise PkmError(f"--q needs {m.n_actuators} values ({', '.join(m.actuator_names)}), "
                           f"got {len(q)}")
        qa = np.array([v if k == "P" else np.radians(v) for v, k in zip(q, m.actuator_kinds)])
        sol = kinematics.solve_fk(m, qa[None])
    except PkmError as exc:
        _fail(exc)
    T = sol.T_ee[0]
    console.print(f"{m.name}: EE pose from exact FK (closure residual {sol.residual[0]:.2e} mm)")
    console.print(np.array2string(T[:3], precision=6, suppress_small=True))


@app.command()
def check(model: str, samples: int = typer.Option(2000, help="workspace samples"),
          seed: int = typer.Option(0, help="random seed")):
    """Validate a model, sample its workspace, report reach and condition numbers."""
    try:
        m = load_model(model)
    except PkmError as exc:
        _fail(exc)
    console.print(f"[bold]{m.name}[/]: {m.title}")
    console.print(f"  limbs {[l.name for l in m.limbs]}, {m.n_joints} joints, actuators "
                  f"{list(m.actuator_names)}, {m.n_errors} named errors "
                  f"({m.error_kinds.count('angle')} angle, {m.error_kinds.count('length')} length)")
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    X = lo + rng.random((samples, lo.size)) * (hi - lo)
    chunk = max(1, samples // 20)
    reached = np.zeros(samples, bool)
    cond = np.full(samples, np.nan)
    fails: dict[str, int] = {}
    with _progress() as prog:
        task = prog.add_task("IK + J_x over the workspace", total=samples)
        for s0 in range(0, samples, chunk):
            Xc = X[s0:s0 + chunk]
            try:
                ik = kinematics.solve_ik(m, Xc)
                _, c = errormodel.emjm(m, Xc, ik=ik, on_singular="flag", return_cond=True)
                reached[s0:s0 + chunk] = True
                cond[s0:s0 + chunk] = c
            except PkmError:
                # fall back pose by pose so that one bad pose does not hide the others
                for i, x in enumerate(Xc):
                    try:
                        ik = kinematics.solve_ik(m, x[None])
                        _, c = errormodel.emjm(m, x[None], ik=ik, on_singular="flag",
                                               return_cond=True)
                        reached[s0 + i] = True
                        cond[s0 + i] = c[0]
                    except PkmError as exc:
                        key = type(exc).__name__ + (f" ({exc.limb})" if getattr(exc, "limb", None) else "")
                        fails[key] = fails.get(key, 0) + 1
            prog.advance(task, len(Xc))
    t = Table(title=f"{m.name}: workspace check ({samples} uniform random poses, seed {seed})")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("reachable poses", f"{reached.sum()} / {samples}")
    ok = reached & np.isfinite(cond)
    if ok.any():
        t.add_row("condition number of J_x: min", f"{np.min(cond[ok]):.3f}")
        t.add_row("condition number of J_x: median", f"{np.median(cond[ok]):.3f}")
        t.add_row("condition number of J_x: max", f"{np.max(cond[ok]):.3f}")
    for k, v in fails.items():
        t.add_row(f"failed: {k}", str(v))
    console.print(t)
    if not reached.all():
        raise typer.Exit(code=1)


@app.command()
def validate(model: str, poses: int = typer.Option(50, "--poses", help="random poses of W"),
             seed: int = typer.Option(0, help="random seed")):
    """Compare the EMJM with central differences of the exact model, and the s^2 law."""
    try:
        m = load_model(model)
        with _progress() as prog:
            task = prog.add_task("validating", total=7)
            res = errormodel.validate(m, n_poses=poses, seed=seed,
                                      progress=lambda msg: prog.update(task, advance=1,
                                                                       description=msg))
    except PkmError as exc:
        _fail(exc)
    t = Table(title=f"{m.name}: EMJM vs central differences of exact FK at {poses} poses")
    t.add_column("error")
    t.add_column("max |J col|", justify="right")
    t.add_column("worst rel. diff", justify="right")
    for n, sc, r, z in zip(res["names"], res["scale"], res["rel_err"], res["zero"]):
        t.add_row(n, f"{sc:.4g}", f"zero (abs {r:.1e})" if z else f"{r:.2e}")
    console.print(t)
    console.print(f"worst relative difference over non-zero columns: [bold]{res['worst_rel']:.2e}[/]")
    s = Table(title="second-order check: max |nonlinear - linear| over the poses")
    s.add_column("s (mm | deg)")
    s.add_column("position (mm)", justify="right")
    s.add_column("orientation (rad)", justify="right")
    for a, b, c in zip(res["sizes"], res["gap_position"], res["gap_orientation"]):
        s.add_row(f"{a:.3g}", f"{b:.3e}", f"{c:.3e}")
    console.print(s)
    console.print(f"log-log slope: position {res['slope_position']:.3f}, orientation "
                  f"{res['slope_orientation']:.3f} (2 expected)")
    if res["worst_rel"] > 1e-6 or abs(res["slope_position"] - 2) > 0.2:
        raise typer.Exit(code=1)


@app.command()
def analyze(model: str,
            out: Path = typer.Option(..., "--out", help="output folder (written atomically)"),
            samples: int = typer.Option(1024, "--samples", help="Sobol workspace samples"),
            seed: int = typer.Option(0, "--seed", help="random seed"),
            kappa: Optional[float] = typer.Option(None, "--kappa", help="baseline factor; "
                                                  "default: top-N / bottom-N"),
            top: int = typer.Option(10, "--top", help="N of top-N / bottom-N"),
            monte_carlo: int = typer.Option(200, "--monte-carlo", help="random error draws"),
            validate_poses: int = typer.Option(10, "--validate-poses",
                                               help="poses of the finite-difference check"),
            tolerance: List[str] = typer.Option([], "--tolerance", help="NAME=VALUE: the "
                                                "tolerance of one error, mm or deg "
                                                "(repeatable; default 0.1 mm / 0.1 deg)"),
            tolerances_file: Optional[Path] = typer.Option(None, "--tolerances", help="a "
                                                           "tolerances.toml (pkmerror "
                                                           "allocate); --tolerance items "
                                                           "override it"),
            scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask "
                                                    "scheduler ADDRESS, or 'local' for a "
                                                    "LocalCluster: the sample's EMJM runs there")):
    """The whole study: sensitivity, accuracy design, virtual assembly, report.html."""
    from . import report, study
    command = "pkmerror analyze " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["analyze"] \
        else f"pkmerror analyze {model} --out {out}"
    try:
        m = load_model(model)
        if kappa is not None and kappa <= 0:
            raise PkmError(f"--kappa must be > 0, got {kappa}")
        tolerances = _tolerances(m, tolerance)
        if tolerances_file is not None:
            from .tolerancing import read_tolerances
            tolerances = {**read_tolerances(m, tolerances_file), **(tolerances or {})}
        from .outputs import output_dir
        with output_dir(out) as tmp, execution.get_client(scheduler) as client, \
                _progress() as prog:
            task = prog.add_task("starting", total=100)

            def say(msg, frac):
                prog.update(task, completed=int(100 * frac), description=msg)

            st = study.run_study(m, n_samples=samples, seed=seed, kappa=kappa, top=top,
                                 monte_carlo=monte_carlo, validate_poses=validate_poses,
                                 tolerances=tolerances, progress=say, client=client)
            prog.update(task, description="writing the report")
            report.write_report(st, out, command=command, tmp=tmp)
    except PkmError as exc:
        _fail(exc)
    _summary(st)
    console.print(f"report: [bold]{out / 'report.html'}[/]")


@app.command("emjm")
def emjm_cmd(model: str,
             out: Path = typer.Option(..., "--out", help="netCDF file to write (atomically)"),
             samples: int = typer.Option(100000, "--samples", help="poses; for --sampler "
                                         "grid, points per task coordinate"),
             sampler: str = typer.Option("sobol", "--sampler", help="sobol | random | grid"),
             seed: int = typer.Option(0, "--seed", help="random seed"),
             float32: bool = typer.Option(False, "--float32", help="store J as float32"),
             workers: int = typer.Option(1, "--workers", help="processes"),
             chunk: int = typer.Option(50000, "--chunk", help="poses per block"),
             scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask "
                                                     "scheduler ADDRESS, or 'local' for a "
                                                     "LocalCluster of --workers processes: "
                                                     "the blocks run there")):
    """The EMJM over a dense workspace sample, streamed into a netCDF file in blocks.

    Memory stays bounded by --chunk whatever --samples is; the file holds J (pose,
    component, error), X (pose, task) and cond (pose), with names and units.
    """
    import os

    import h5netcdf
    import h5py

    from . import workspace
    try:
        m = load_model(model)
        X = workspace.sample(m, samples, sampler, seed)
        out = Path(out)
        if out.suffix != ".nc":
            raise PkmError(f"--out {str(out)!r}: use a .nc file name")
        tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
        try:
            tmp.parent.mkdir(parents=True, exist_ok=True)
            fh = h5netcdf.File(tmp, "w")
        except OSError as exc:
            raise PkmError(f"--out {str(out)!r} is not writable: {exc}") from None
        N, n = X.shape[0], m.n_errors
        singular = 0
        try:
            with fh as f, _progress() as prog, \
                    execution.get_client(scheduler, workers if workers > 1 else None) as client:
                f.dimensions = {"pose": N, "component": 6, "error": n, "task": X.shape[1]}
                strs = h5py.string_dtype()
                for name, dim, vals in (
                        ("component", "component", ["dp_x", "dp_y", "dp_z", "dth_x", "dth_y",
                                                    "dth_z"]),
                        ("error", "error", list(m.error_names)),
                        ("kind", "error", list(m.error_kinds)),
                        ("task", "task", list(m.task_names))):
                    v = f.create_variable(name, (dim,), dtype=strs)
                    v[:] = np.array(vals, dtype=object)
                f.attrs.update({"model": m.name, "sampler": sampler, "seed": seed,
                                "units": "J: mm/mm, mm/rad, rad/mm, rad/rad; X: mm, rad",
                                "description": "error mapping Jacobian dX = J dg, actuators "
                                               "locked; NaN rows at singular poses"})
                blk = max(1, min(chunk, N))
                J = f.create_variable("J", ("pose", "component", "error"),
                                      dtype="f4" if float32 else "f8", chunks=(blk, 6, n))
                xv = f.create_variable("X", ("pose", "task"), dtype="f8")
                xv[:] = X
                cv = f.create_variable("cond", ("pose",), dtype="f8")
                task = prog.add_task(f"EMJM of {m.name}", total=N)
                for s0, Jc, c in execution.emjm_chunks(m, X, chunk=blk, client=client,
                                                       workers=workers, on_singular="flag",
                                                       dtype="f4" if float32 else None):
                    Xc = X[s0:s0 + blk]
                    J[s0:s0 + len(Xc)] = Jc
                    cv[s0:s0 + len(Xc)] = c
                    singular += int(np.sum(c > errormodel.SINGULAR_COND))
                    prog.advance(task, len(Xc))
            tmp.replace(out)
        finally:
            if tmp.exists():
                tmp.unlink()
    except PkmError as exc:
        _fail(exc)
    console.print(f"{out}: J ({N} poses x 6 x {n}, {'float32' if float32 else 'float64'}), "
                  f"{singular} singular pose(s) flagged")


def _tolerances(m, items: List[str]):
    """--tolerance NAME=VALUE items -> {name: sigma in mm / rad}, or None for the defaults."""
    from .sensitivity import resolve_tolerances
    if not items:
        return None
    tol = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise PkmError(f"--tolerance {item!r}: expected NAME=VALUE, e.g. L2.rail.ry=0.05")
        i = m.error_index(name.strip())
        try:
            v = float(value)
        except ValueError:
            raise PkmError(f"--tolerance {item!r}: {value!r} is not a number") from None
        tol[name.strip()] = np.radians(v) if m.error_kinds[i] == "angle" else v
    resolve_tolerances(m.error_names, m.error_kinds, tol)   # negative or non-finite: refused
    return tol


def _summary(st) -> None:
    from .report import accuracy_rows
    for cls in ("variance", "seed"):
        ds = {"variance": st.variance, "seed": st.seed}[cls]
        vital = [str(e) for e, l in zip(ds["error"].values, ds["label"].values) if l == "vital"]
        console.print(f"[bold]{cls} ranking[/] vital: {', '.join(vital)}")
        t = Table(title=f"accuracy design, {cls} classification (improvement vs baseline, %)")
        for c in ("scenario", "map", "max", "mean", "impr. max %", "impr. mean %"):
            t.add_column(c, justify="right")
        for r in accuracy_rows(st.accuracy[cls]):
            if r["map"] in ("dp_norm", "dth_norm"):
                t.add_row(r["scenario"], r["map"], f"{r['max']:.4g}", f"{r['mean']:.4g}",
                          f"{r['improvement_max_%']:.2f}", f"{r['improvement_mean_%']:.2f}")
        console.print(t)
    t = Table(title="virtual assembly at home: exact FK (linear prediction)")
    for c in ("ranking", "errors", "|dp| mm", "|dθ| rad"):
        t.add_column(c, justify="right")
    for (cls, which), a in st.assembly.items():
        t.add_row(cls, f"{which} only", f"{a.position_error:.4g} ({a.position_error_linear:.4g})",
                  f"{a.orientation_error:.3e} ({a.orientation_error_linear:.3e})")
    console.print(t)


def _register_command_modules() -> None:
    """Commands live one group a module: every ``pkmerror/cli_*.py`` registers its own on
    ``app`` when imported (``from .cli import app``), so adding a command touches no other
    file."""
    import importlib
    import pkgutil
    pkg = Path(__file__).parent
    for info in sorted(pkgutil.iter_modules([str(pkg)]), key=lambda i: i.name):
        if info.name.startswith("cli_"):
            importlib.import_module(f"{__package__}.{info.name}")


_register_command_modules()


def main():  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
