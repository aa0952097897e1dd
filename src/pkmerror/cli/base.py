"""Command line: ``pkmerror ik|fk|check|validate|analyze|emjm MODEL ...`` (Typer + Rich).

The only layer (with :mod:`pkmerror.analysis.report`) that prints or touches files.

Output rules, for every command (including those of the ``cli_*.py`` modules):

- a user error is one plain line ``error: ...`` on stderr and exit code 2
  (:func:`pkmerror.cli.common.fail`);
  click's own usage errors (a non-integer ``--samples``...) follow the same form;
- nothing printed depends on the terminal width: help is plain click text, Rich markup
  and emoji codes are never interpreted (``console`` has them off), and when stdout is not
  a terminal tables are printed at their natural width (``cli_common.print_table``);
- the progress bar goes to stderr and only when stderr is a terminal.
"""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.table import Table
from typer.core import TyperGroup

try:                               # typer >= 0.22 carries its own copy of click
    from typer._click import exceptions as _cx
    from typer.exceptions import Abort as _Abort
except ImportError:                # pragma: no cover - older typer uses click itself
    from click import exceptions as _cx
    from click.exceptions import Abort as _Abort

from pkmerror import __version__
from pkmerror.core import errormodel, execution, kinematics, toolpoint
from pkmerror.analysis import validation, workspace
# the helpers every command module shares, public in cli_common (local names kept here)
from pkmerror.cli.common import (console, fail as _fail, load_model_arg as _load,
                         parse_tolerances as _tolerances, print_table as _print_table,
                         progress as _progress, with_tool as _with_tool)
from pkmerror.errors import InputError, PkmError, PkmWarning
from pkmerror.analysis.reach import reach
from pkmerror.core.model import load_model


def _plain_error(message: str, code: int = 2):
    sys.stderr.write(f"error: {' '.join(str(message).split())}\n")
    sys.stderr.flush()
    sys.exit(code)


def _plain_warnings():
    """A context in which every PkmWarning prints as one plain ``warning: ...`` line on
    stderr, each text once a run (a sweep rebuilds the model per design); other warnings
    keep Python's own form."""
    import warnings
    seen: set[str] = set()
    ctx = warnings.catch_warnings()
    show = warnings.showwarning

    def _show(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, PkmWarning):
            return show(message, category, filename, lineno, file, line)
        text = " ".join(str(message).split())
        if text not in seen:
            seen.add(text)
            sys.stderr.write(f"warning: {text}\n")
            sys.stderr.flush()

    class _Ctx:
        def __enter__(self):
            ctx.__enter__()
            warnings.simplefilter("always", PkmWarning)
            warnings.showwarning = _show

        def __exit__(self, *exc):
            return ctx.__exit__(*exc)
    return _Ctx()


class _Group(TyperGroup):
    """The command group, with every error turned into one plain line: click's usage
    errors, PkmError a command forgot to catch, MemoryError (exit 2); and every
    PkmWarning into one ``warning: ...`` line (:func:`_plain_warnings`)."""

    def format_commands(self, ctx, formatter) -> None:
        """The command list with each command's whole one-line description: click cuts
        them to the terminal width with "..."; here nothing depends on the width."""
        rows = []
        for name in self.list_commands(ctx):
            cmd = self.get_command(ctx, name)
            if cmd is not None and not cmd.hidden:
                rows.append((name, cmd.get_short_help_str(limit=1 << 16)))
        if not rows:
            return
        width = max(len(n) for n, _ in rows)
        formatter.write_paragraph()
        formatter.write_heading("Commands")
        for name, text in rows:
            formatter.write(f"  {name.ljust(width)}  {' '.join(text.split())}\n")

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        with _plain_warnings():
            return self._main(args, prog_name, complete_var, standalone_mode, **extra)

    def _main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
              **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _cx.NoArgsIsHelpError as exc:
            sys.stderr.write(exc.format_message() + "\n")
            sys.exit(2)
        except _cx.UsageError as exc:
            # the usage line names the command; the message names the option and value
            cmd = exc.ctx.command_path if exc.ctx is not None else "pkmerror"
            _plain_error(f"{exc.format_message()} (see '{cmd} --help')", exc.exit_code)
        except _cx.ClickException as exc:
            _plain_error(exc.format_message(), exc.exit_code)
        except _Abort:
            _plain_error("aborted", 1)
        except PkmError as exc:
            _plain_error(exc)
        except MemoryError:
            _plain_error("out of memory; make the run smaller (fewer --samples or designs, "
                         "or a smaller --chunk)")
        sys.exit(rv if isinstance(rv, int) else 0)


def _version(flag: bool):
    if flag:
        sys.stdout.write(f"pkmerror {__version__}\n")
        raise typer.Exit()


app = typer.Typer(cls=_Group, add_completion=False, no_args_is_help=True,
                  rich_markup_mode=None, pretty_exceptions_enable=False,
                  help="Geometric error models and sensitivity analysis of parallel kinematic "
                       "machines. MODEL is a built-in name (pkmt5, ...) or a model file path.")


@app.callback()
def _main_options(version: bool = typer.Option(False, "--version", callback=_version,
                                               is_eager=True, help="Print the version and exit.")):
    # the options of ``pkmerror`` itself; the help text is the app's
    pass


MODEL_HELP = "built-in model name (pkmt5, prs3, ...) or path of a model file (.toml)"


def _at_least(option: str, value, low) -> None:
    """Range check of an option as it is parsed: ``--samples must be >= 1, got -5``."""
    if value < low:
        raise InputError(f"{option} must be >= {low}, got {value}")


GB = 1e9


def _available_memory() -> float | None:
    """Bytes of memory available to a new allocation (psutil, else /proc/meminfo)."""
    try:
        import psutil
        return float(psutil.virtual_memory().available)
    except Exception:
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _available_disk(path: Path) -> float | None:
    """Free bytes on the file system that will hold ``path`` (its first existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return float(shutil.disk_usage(p).free)
    except OSError:
        return None


def _check_size(option: str, value, memory: float = 0.0, disk: float = 0.0,
                where: Path | None = None, largest: float | None = None) -> None:
    """Refuse a run whose estimated memory or output size (bytes) exceeds what is free, or
    whose largest file (``largest``, default ``disk``) exceeds the file size limit of the
    process (ulimit -f), before anything is allocated or written."""
    from pkmerror.outputs import file_limit, size_text
    short = []
    mem = _available_memory() if memory else None
    if mem is not None and memory > mem:
        short.append(f"about {memory / GB:.1f} GB of memory ({mem / GB:.1f} GB available)")
    free = _available_disk(where) if disk and where is not None else None
    if free is not None and disk > free:
        gb = lambda b: f"{b / GB:.1f} GB" if b >= 0.1 * GB else size_text(b)
        short.append(f"about {gb(disk)} of disk for {str(where)!r} ({gb(free)} free)")
    big = disk if largest is None else largest
    if disk and where is not None and big > file_limit():
        short.append(f"a file of about {size_text(big)} for {str(where)!r} (the file size limit "
                     f"of this process is {size_text(file_limit())}, ulimit -f)")
    if short:
        raise InputError(f"{option} {value}: the run needs {' and '.join(short)}; "
                         f"use fewer {option}")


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
        vals = [float(a) for a in ctx.args]
    except ValueError:
        raise PkmError(f"{name}: expected numbers, got {' '.join(ctx.args)!r}") from None
    bad = [a for a, v in zip(ctx.args, vals) if not np.isfinite(v)]
    if bad:
        raise PkmError(f"{name}: values must be finite numbers, got {' '.join(bad)}")
    return vals


MODEL_ARG = typer.Argument(..., metavar="MODEL", help=MODEL_HELP, show_default=False)
SEED_HELP = "random seed (>= 0)"


def tolerance_option():
    """``--tolerance NAME=VALUE`` (repeatable), as analyze and sweep take it."""
    return typer.Option([], "--tolerance", metavar="NAME=VALUE", help="NAME=VALUE: the "
                        "tolerance of one error, mm or deg (repeatable; default 0.1 mm / "
                        "0.1 deg)")


def tool_option():
    """``--tool x,y,z``: the point where dp is evaluated and ranked (EE axes, mm)."""
    return typer.Option(None, "--tool", metavar="X,Y,Z", help="the tool point, EE axes, mm, "
                        "where dp is evaluated and ranked (default: the model's [tool], "
                        "else O')")


def force_option(what: str = "write beside foreign files"):
    """``--force``: what the command may then overwrite (``what``, shown in --help)."""
    return typer.Option(False, "--force", help=what)


def errors_option(use: str = ""):
    """``--errors FILE``: a TOML of error values (mm, deg); ``use`` says what is done with it."""
    return typer.Option(None, "--errors", help="TOML of errors (mm, deg)" + (use and " " + use))


def calibration_option(use: str = "its identified errors"):
    """``--calibration DIR``: a saved calibration (the calibrate --out folder or its .nc)."""
    return typer.Option(None, "--calibration", help=f"a calibration folder or .nc: {use}")


def poses_option():
    """``--poses FILE``: a workspace given as a CSV list of poses."""
    return typer.Option(None, "--poses", metavar="FILE", help="a CSV of poses (header: task "
                        "names or X,Y,Z,A,B; mm, deg) to use as the workspace instead of "
                        "sampling it")


def scheduler_option(where: str = "", runs: str = "the blocks run there"):
    """``--scheduler ADDRESS|local``: where a command's Dask work runs."""
    return typer.Option(None, "--scheduler", help=f"Dask scheduler ADDRESS, or 'local' for a "
                        f"LocalCluster{where}: {runs}")
IK_METHODS = ("auto", "closed-form", "numerical")


@app.command(context_settings=_VALUES)
def ik(ctx: typer.Context, model: str = MODEL_ARG,
       pose: bool = typer.Option(False, "--pose", help="followed by the task coordinates; "
                                 "lengths in mm, angles in deg (pkmt5: x y z alpha beta)"),
       method: str = typer.Option("auto", help="auto | closed-form | numerical"),
       calibration: Optional[Path] = typer.Option(None, "--calibration", help="a calibration "
                                                  "(calibration.nc or the calibrate --out "
                                                  "folder): the commands with which the "
                                                  "calibrated machine reaches the pose")):
    """Actuator values at one pose: pkmerror ik MODEL --pose x y z alpha beta."""
    try:
        if method not in IK_METHODS:
            raise InputError(f"--method {method!r}: expected one of {', '.join(IK_METHODS)}")
        m = _load(model)
        X = _pose_to_si(m, _values(ctx, pose, "--pose"))
        errors = None
        if calibration is not None:
            from pkmerror.calibration.identification import load_calibration
            cal_path = calibration / "calibration.nc" if calibration.is_dir() else calibration
            cal = load_calibration(cal_path, model=m)
            errors = cal.errors
            if cal.fit and not cal.fit.get("passed", True):     # --accept-poor-fit
                sys.stderr.write(f"warning: calibration {str(cal_path)!r} fails the "
                                 f"consistency test (written on --accept-poor-fit): " +
                                 " ".join(str(cal.fit.get("diagnosis", "")).split()) + "\n")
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
    _print_table(t)
    if errors is not None:
        console.print(f"compensated: the machine of calibration {str(calibration)!r}")
    console.print("EE pose (R | O'):")
    console.print(np.array2string(T[:3], precision=6, suppress_small=True, max_line_width=200))


@app.command(context_settings=_VALUES)
def fk(ctx: typer.Context, model: str = MODEL_ARG,
       q: bool = typer.Option(False, "--q", help="followed by the actuator values (mm / deg)")):
    """Exact forward kinematics of the nominal machine: pkmerror fk MODEL --q q1 q2 ..."""
    try:
        m = _load(model)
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
    console.print(np.array2string(T[:3], precision=6, suppress_small=True, max_line_width=200))


def _cond_text(c: float) -> str:
    """A condition number of J_x as printed: singular ones are not worth 40 digits."""
    if not np.isfinite(c) or c >= errormodel.SINGULAR_COND:
        return f"singular (≥{errormodel.SINGULAR_COND:.0e})".replace("e+0", "e")
    return f"{c:.3f}"


@app.command()
def check(model: str = MODEL_ARG,
          samples: int = typer.Option(2000, help="workspace samples (>= 1)"),
          seed: int = typer.Option(0, help=SEED_HELP),
          tool: Optional[str] = tool_option(),
          poses: Optional[Path] = poses_option()):
    """Validate a model, sample its workspace, report reach and condition numbers.

    Exit code 0: every sampled pose is reachable and regular; 1: some pose is unreachable
    or singular (condition number of J_x >= 1e8); 2: bad input.
    """
    try:
        _at_least("--samples", samples, 1)
        _at_least("--seed", seed, 0)
        m = _with_tool(_load(model), tool)
        given = None if poses is None else workspace.read_poses(m, poses)
        # the poses and their condition numbers are held whole; the blocks are small
        _check_size("--samples", samples, memory=samples * (2 * len(m.task_names) * 8 + 9))
    except PkmError as exc:
        _fail(exc)
    console.print(f"{m.name}: {m.title}")
    console.print(f"  limbs {[l.name for l in m.limbs]}, {m.n_joints} joints, actuators "
                  f"{list(m.actuator_names)}, {m.n_errors} named errors "
                  f"({m.error_kinds.count('angle')} angle, {m.error_kinds.count('length')} length)")
    n_lim = int(np.isfinite(m.limits).any(axis=1).sum())
    console.print(f"  joint limits on {n_lim} of {m.n_joints} joints; {toolpoint.text(m)}")
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    X = lo + rng.random((samples, lo.size)) * (hi - lo)
    if given is not None:
        X, samples = given, len(given)
    elif m.workspace_shape != "box":        # uniform in the cylinder / sphere: the first hits
        k = samples
        while True:
            k *= 2
            Y = lo + np.random.default_rng(seed).random((k, lo.size)) * (hi - lo)
            Y = Y[workspace.inside(m, Y)]
            if len(Y) >= samples:
                X = Y[:samples]
                break
    chunk = max(1, samples // 20)
    reached = np.zeros(samples, bool)
    cond = np.full(samples, np.nan)
    fails: dict[str, int] = {}
    with _progress() as prog:
        task = prog.add_task("IK + J_x over the workspace", total=samples)
        for s0 in range(0, samples, chunk):
            Xc = X[s0:s0 + chunk]
            # the shared reach test: W, every loop closed, every joint within its limits
            ik, ok, why = reach(m, Xc)
            reached[s0:s0 + chunk] = ok
            for w in why[~ok]:
                fails[w] = fails.get(w, 0) + 1
            if ok.any():
                _, c = errormodel.emjm(m, Xc[ok], ik=ik, on_singular="flag", return_cond=True)
                cond[s0 + np.flatnonzero(ok)] = c
            prog.advance(task, len(Xc))
    shape = "" if m.workspace_shape == "box" else f" of the {m.workspace_shape}"
    t = Table(title=f"{m.name}: workspace check ({samples} uniform random poses{shape}, "
                    f"seed {seed})" if given is None else
              f"{m.name}: workspace check ({samples} poses of {str(poses)!r})")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("reachable poses", f"{reached.sum()} / {samples}")
    t.add_row("reachable fraction of W", f"{reached.mean():.4f}")
    # a NaN condition number is a pose J_x could not even be factored at: singular too
    singular = reached & ~(np.nan_to_num(cond, nan=np.inf) < errormodel.SINGULAR_COND)
    ok = reached & ~np.isnan(cond)
    if ok.any():
        t.add_row("condition number of J_x: min", _cond_text(np.min(cond[ok])))
        t.add_row("condition number of J_x: median", _cond_text(np.median(cond[ok])))
        t.add_row("condition number of J_x: max", _cond_text(np.max(cond[ok])))
    t.add_row("singular poses (cond ≥ 1e8)", f"{singular.sum()} / {reached.sum()}")
    for k, v in sorted(fails.items(), key=lambda kv: -kv[1]):
        t.add_row(f"unreachable: {k}", str(v))
    _print_table(t)
    if singular.any():
        console.print(f"{m.name}: J_x is singular at {singular.sum()} of {reached.sum()} "
                      f"reachable poses; the error model does not hold there")
    if not reached.all() or singular.any():
        raise typer.Exit(code=1)


# Memory of the finite-difference check per pose, in units of one pose's J: tracemalloc
# peak of errormodel.validate on pkmt5 grows by about 1800 J per pose (20 -> 80 poses).
VALIDATE_MEMORY_FACTOR = 2000


@app.command()
def validate(model: str = MODEL_ARG,
             poses: int = typer.Option(50, "--poses", help="random poses of W (>= 1)"),
             seed: int = typer.Option(0, help=SEED_HELP),
             tool: Optional[str] = tool_option()):
    """Compare the EMJM with central differences of the exact model, and the s^2 law."""
    try:
        _at_least("--poses", poses, 1)
        _at_least("--seed", seed, 0)
        m = _with_tool(_load(model), tool)
        _check_size("--poses", poses, memory=VALIDATE_MEMORY_FACTOR * 6 * m.n_errors * 8 * poses)
        with _progress() as prog:
            task = prog.add_task("validating", total=7)
            res = validation.validate(m, n_poses=poses, seed=seed,
                                      progress=lambda msg: prog.update(task, advance=1,
                                                                       description=msg))
    except PkmError as exc:
        _fail(exc)
    console.print(toolpoint.text(m))
    t = Table(title=f"{m.name}: EMJM vs central differences of exact FK at {poses} poses")
    t.add_column("error")
    t.add_column("max |J col|", justify="right")
    t.add_column("worst rel. diff", justify="right")
    for n, sc, r, z in zip(res["names"], res["scale"], res["rel_err"], res["zero"]):
        t.add_row(n, f"{sc:.4g}", f"zero (abs {r:.1e})" if z else f"{r:.2e}")
    _print_table(t)
    console.print(f"worst relative difference over non-zero columns: {res['worst_rel']:.2e}")
    s = Table(title="second-order check: max |nonlinear - linear| over the poses")
    s.add_column("s (mm | deg)")
    s.add_column("position (mm)", justify="right")
    s.add_column("orientation (rad)", justify="right")
    for a, b, c in zip(res["sizes"], res["gap_position"], res["gap_orientation"]):
        s.add_row(f"{a:.3g}", f"{b:.3e}", f"{c:.3e}")
    _print_table(s)
    console.print(f"log-log slope: position {res['slope_position']:.3f}, orientation "
                  f"{res['slope_orientation']:.3f} (2 expected)")
    if res["diagnosis"]:                    # why it fails, in one line
        console.print(res["diagnosis"], soft_wrap=True, markup=False, highlight=False)
    if res["worst_rel"] > validation.REL_TOL or abs(res["slope_position"] - 2) > 0.2:
        raise typer.Exit(code=1)


# Memory of one analyze run per pose, in units of one pose's J (6 x n_errors float64):
# tracemalloc peak of run_study on pkmt5 grows by about 7 J per pose (1024 -> 4096 poses,
# 200 Monte Carlo draws); 8 leaves a margin. The files hold about 2 J per pose.
ANALYZE_MEMORY_FACTOR = 8
ANALYZE_DISK_FACTOR = 2
# emjm holds X (twice while sampling) for every pose, and about 2.5 J per pose of a block
EMJM_BLOCK_FACTOR = 4


@app.command()
def analyze(model: str = MODEL_ARG,
            out: Path = typer.Option(..., "--out", help="output folder: new, empty, or an "
                                     "earlier pkmerror report (written atomically)"),
            samples: int = typer.Option(1024, "--samples", help="Sobol workspace samples (>= 2)"),
            seed: int = typer.Option(0, "--seed", help=SEED_HELP),
            kappa: Optional[float] = typer.Option(None, "--kappa", help="baseline factor (> 0); "
                                                  "default: top-N / bottom-N"),
            top: int = typer.Option(10, "--top", help="N of top-N / bottom-N (1 to the number "
                                    "of errors)"),
            monte_carlo: int = typer.Option(200, "--monte-carlo", help="random error draws "
                                            "(>= 0)"),
            validate_poses: int = typer.Option(10, "--validate-poses",
                                               help="poses of the finite-difference check "
                                                    "(>= 0; 0 skips it)"),
            tolerance: List[str] = tolerance_option(),
            tolerances_file: Optional[Path] = typer.Option(None, "--tolerances", help="a "
                                                           "tolerances.toml (pkmerror "
                                                           "allocate); --tolerance items "
                                                           "override it"),
            scheduler: Optional[str] = scheduler_option(runs="the sample's EMJM runs there"),
            force: bool = typer.Option(False, "--force", help="write into a non-empty folder "
                                       "pkmerror did not write (its files are never deleted)"),
            tool: Optional[str] = tool_option(),
            poses: Optional[Path] = poses_option()):
    """The whole study: sensitivity, accuracy design, virtual assembly, report.html."""
    from pkmerror import outputs
    from pkmerror.analysis import report, study
    import shlex
    command = ("pkmerror analyze " + shlex.join(sys.argv[2:]) if sys.argv[1:2] == ["analyze"]
               else f"pkmerror analyze {shlex.quote(model)} --out {shlex.quote(str(out))}")
    try:
        _at_least("--samples", samples, 2)
        _at_least("--seed", seed, 0)
        _at_least("--monte-carlo", monte_carlo, 0)
        _at_least("--validate-poses", validate_poses, 0)
        if kappa is not None and not (np.isfinite(kappa) and kappa > 0):
            raise InputError(f"--kappa must be > 0, got {kappa}")
        m = _with_tool(_load(model), tool)
        given = None if poses is None else workspace.read_poses(m, poses)
        if given is not None:
            samples = len(given)
            _at_least("--poses (rows)", samples, 2)
        if not 1 <= top <= m.n_errors:
            raise InputError(f"--top must be between 1 and the number of errors of {m.name} "
                             f"({m.n_errors}), got {top}")
        tolerances = _tolerances(m, tolerance)
        if tolerances_file is not None:
            from pkmerror.tolerancing.allocation import read_tolerances
            tolerances = {**read_tolerances(m, tolerances_file), **(tolerances or {})}
        per_pose = 6 * m.n_errors * 8
        _check_size("--samples", samples, memory=ANALYZE_MEMORY_FACTOR * per_pose * samples,
                    disk=ANALYZE_DISK_FACTOR * per_pose * samples, where=out,
                    largest=per_pose * samples)
        _check_size("--validate-poses", validate_poses,
                    memory=ANALYZE_MEMORY_FACTOR * per_pose * samples
                    + VALIDATE_MEMORY_FACTOR * per_pose * validate_poses)
        with outputs.output_dir(out, force=force, command="analyze",
                                inputs=[model, tolerances_file]) as tmp, \
                execution.get_client(scheduler) as client, _progress() as prog:
            task = prog.add_task("starting", total=100)

            def say(msg, frac):
                outputs.stop_if_signalled()
                prog.update(task, completed=int(100 * frac), description=msg)

            st = study.run_study(m, n_samples=samples, seed=seed, kappa=kappa, top=top,
                                 monte_carlo=monte_carlo, validate_poses=validate_poses,
                                 tolerances=tolerances, progress=say, client=client,
                                 X=given)
            prog.update(task, description="writing the report")
            report.write_report(st, out, command=command, tmp=tmp)
    except PkmError as exc:
        _fail(exc)
    _summary(st)
    ex = st.options["excluded"]
    console.print(f"{toolpoint.text(m)}; {ex['of'] - ex['count']} of {ex['of']} sampled "
                  f"poses reachable" + (f", {ex['count']} excluded ({'; '.join(ex['reasons'])})"
                                        if ex["count"] else ""))
    console.print(f"report: {out / 'report.html'}")


WRITTEN_BY = f"pkmerror {__version__}"


def _is_pkmerror_nc(path: Path) -> bool:
    """True if ``path`` is a netCDF (HDF5) file whose ``written_by`` attribute says pkmerror."""
    import h5py
    with h5py.File(path, "r") as f:
        v = f.attrs.get("written_by", b"")
    v = v.decode() if isinstance(v, bytes) else str(v)
    return v.startswith("pkmerror")


def _emjm_sizes(m, samples: int, sampler: str, chunk: int, float32: bool, out: Path):
    """Poses N, block size and the bytes of J, X and cond of ``pkmerror emjm``; refuses a
    run whose memory, file or free space does not fit."""
    from pkmerror import outputs
    from pkmerror.analysis import workspace
    k, n = len(m.task_names), m.n_errors
    N = samples ** k if sampler == "grid" else samples
    if sampler == "grid" and N > workspace.MAX_GRID_POSES:
        raise InputError(f"--samples {samples} with --sampler grid gives {samples}^{k} = "
                         f"{N} poses (> {workspace.MAX_GRID_POSES}); use fewer points "
                         f"per axis or --sampler sobol")
    item = 4 if float32 else 8
    blk = max(1, min(chunk, N))
    _check_size("--samples", samples,
                memory=2 * N * k * 8 + EMJM_BLOCK_FACTOR * blk * 6 * n * 8,
                disk=N * (6 * n * item + k * 8 + 8), where=out)
    # the file: J, X, cond (``data``, reserved: the file is at least that large), and
    # a margin for HDF5's metadata and the name strings (checked)
    data = N * (6 * n * item + k * 8 + 8)
    need = data * 1.06 + 64 * (n + k + 6) + 262144
    outputs.check_space(out, need, largest=need)
    return N, blk, data


def _emjm_header(f, m, N: int, sampler: str, seed: int) -> None:
    """The dimensions, name variables and attributes of the EMJM netCDF file ``f``."""
    import h5py
    f.dimensions = {"pose": N, "component": 6, "error": m.n_errors, "task": len(m.task_names)}
    strs = h5py.string_dtype()
    for name, dim, vals in (
            ("component", "component", ["dp_x", "dp_y", "dp_z", "dth_x", "dth_y", "dth_z"]),
            ("error", "error", list(m.error_names)),
            ("kind", "error", list(m.error_kinds)),
            ("task", "task", list(m.task_names))):
        v = f.create_variable(name, (dim,), dtype=strs)
        v[:] = np.array(vals, dtype=object)
    f.attrs.update({"model": m.name, "sampler": sampler, "seed": seed,
                    "written_by": WRITTEN_BY,
                    "units": "J: mm/mm, mm/rad, rad/mm, rad/rad; X: mm, rad",
                    "description": "error mapping Jacobian dX = J dg, actuators "
                                   "locked; NaN rows at singular poses"})


@app.command("emjm")
def emjm_cmd(model: str = MODEL_ARG,
             out: Path = typer.Option(..., "--out", help="netCDF file to write (atomically); "
                                      "an existing file must be one pkmerror wrote"),
             samples: int = typer.Option(100000, "--samples", help="poses (>= 1); for "
                                         "--sampler grid, points per task coordinate"),
             sampler: str = typer.Option("sobol", "--sampler", help="sobol | random | grid"),
             seed: int = typer.Option(0, "--seed", help=SEED_HELP),
             float32: bool = typer.Option(False, "--float32", help="store J as float32"),
             workers: int = typer.Option(1, "--workers", help="processes (>= 1)"),
             chunk: int = typer.Option(50000, "--chunk", help="poses per block (>= 1)"),
             scheduler: Optional[str] = scheduler_option(" of --workers processes"),
             force: bool = typer.Option(False, "--force", help="replace an existing file "
                                        "pkmerror did not write")):
    """The EMJM over a dense workspace sample, streamed into a netCDF file in blocks.

    J is computed and written --chunk poses at a time, so memory holds one block of J
    plus the poses themselves (16 bytes per pose and task coordinate); the file holds J
    (pose, component, error), X (pose, task) and cond (pose), with names and units. The
    memory and file sizes are estimated first: a run that does not fit is refused.
    """
    import h5netcdf

    from pkmerror import outputs
    from pkmerror.analysis import workspace
    try:
        _at_least("--samples", samples, 1)
        _at_least("--seed", seed, 0)
        _at_least("--workers", workers, 1)
        _at_least("--chunk", chunk, 1)
        if sampler not in workspace.METHODS:
            raise InputError(f"--sampler {sampler!r}: expected one of "
                             f"{', '.join(workspace.METHODS)}")
        m = _load(model)
        n = m.n_errors
        N, blk, data = _emjm_sizes(m, samples, sampler, chunk, float32, out)
        singular = 0
        with outputs.output_file(out, force=force, suffix=".nc", recognise=_is_pkmerror_nc,
                                 command="emjm", inputs=[model]) as tmp:
            X = workspace.sample(m, samples, sampler, seed)
            # HDF5 does not survive a failing write (tracebacks, then a segmentation
            # fault): the space is reserved before it writes anything (checked before it
            # opens the file, reserved again once it has truncated it)
            outputs.reserve(tmp, data, shown=out)
            with outputs.hdf5_guard(tmp), h5netcdf.File(tmp, "w") as f, _progress() as prog, \
                    execution.get_client(scheduler, workers if workers > 1 else None) as client:
                outputs.reserve(tmp, data, shown=out)
                _emjm_header(f, m, N, sampler, seed)
                J = f.create_variable("J", ("pose", "component", "error"),
                                      dtype="f4" if float32 else "f8", chunks=(blk, 6, n))
                xv = f.create_variable("X", ("pose", "task"), dtype="f8")
                xv[:] = X
                cv = f.create_variable("cond", ("pose",), dtype="f8")
                task = prog.add_task(f"EMJM of {m.name}", total=N)
                for s0, Jc, c in errormodel.emjm_chunks(m, X, chunk=blk, client=client,
                                                        workers=workers, on_singular="flag",
                                                        dtype="f4" if float32 else None):
                    Xc = X[s0:s0 + blk]
                    J[s0:s0 + len(Xc)] = Jc
                    cv[s0:s0 + len(Xc)] = c
                    singular += int(np.sum(c > errormodel.SINGULAR_COND))
                    prog.advance(task, len(Xc))
                    outputs.stop_if_signalled()
    except PkmError as exc:
        _fail(exc)
    console.print(f"{out}: J ({N} poses x 6 x {n}, {'float32' if float32 else 'float64'}), "
                  f"{singular} singular pose(s) flagged")


def _summary(st) -> None:
    """The headline first (Monte Carlo, with 95 % intervals, ties and warnings), then the
    seed's deterministic all-+tolerance scenarios, labelled as such, and the assembly."""
    from pkmerror.analysis.report import accuracy_rows, headline_lines
    console.print("headline (Monte Carlo: errors uniform in ±tolerance, random signs; "
                  "95 % interval over draws):")
    for line in headline_lines(st):
        console.print("  " + line)
    for cls in ("variance", "seed"):
        console.print(f"the seed's convention (every error at +tolerance), {cls} "
                      f"classification: max / mean over W, improvement vs its baseline:")
        t = Table()
        for c in ("scenario", "map", "max", "mean", "impr. max %", "impr. mean %"):
            t.add_column(c, justify="right")
        for r in accuracy_rows(st.accuracy[cls]):
            if r["map"] in ("dp_norm", "dth_norm"):
                unit = "mm" if r["map"] == "dp_norm" else "rad"
                t.add_row(r["scenario"], f"{r['map']} ({unit})", f"{r['max']:.4g}",
                          f"{r['mean']:.4g}", f"{r['improvement_max_%']:.2f}",
                          f"{r['improvement_mean_%']:.2f}")
        _print_table(t)
    t = Table(title="virtual assembly at home: exact FK (linear prediction)")
    for c in ("ranking", "errors", "|dp| mm", "|dθ| rad"):
        t.add_column(c, justify="right")
    for (cls, which), a in st.assembly.items():
        t.add_row(cls, f"{which} only", f"{a.position_error:.4g} ({a.position_error_linear:.4g})",
                  f"{a.orientation_error:.3e} ({a.orientation_error_linear:.3e})")
    _print_table(t)


def main():  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
