"""``pkmerror sweep MODEL --param l2=1200:1400:5 --param b=500:700:5 --out DIR``.

Writes into DIR (atomically, with a manifest): ``designs.csv`` (one row per design, every
design, its status and reason), ``sweep.nc`` (the whole :func:`pkmerror.sweep.sweep`
Dataset), ``worst_dp.png`` (the design against the Monte Carlo worst |dp|: a heat map for
two parameters, a line for one, a strip over the design index for more) and
``summary.md``.
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from pkmerror.cli.base import app, scheduler_option, tolerance_option, tool_option
from pkmerror.cli.common import fail, parse_tolerances, progress, with_tool
from pkmerror.errors import InputError, PkmError
from pkmerror.core.model import load_model

_TOP = 3          # top errors per design in the table


def _figure(ds, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    names = [str(p) for p in ds.param.values]
    units = dict(u.split(": ") for u in ds.attrs["units"].split(", "))
    fig_v = ds.dp_max_mean.values
    status = ds.status.values.astype(str)
    best = int(ds.attrs["best"])
    shape = [int(k) for k in np.atleast_1d(ds.attrs["grid_shape"])]   # a scalar after netCDF
    label = "mean over draws of max over W of |dp| (mm)"
    fig, ax = plt.subplots(figsize=(7.2, 5.4), constrained_layout=True)
    if len(names) == 2:
        a = np.unique(ds.value.values[:, 0])
        b = np.unique(ds.value.values[:, 1])
        S = status.reshape(shape)
        V = fig_v.reshape(shape)
        # colour only fully evaluated designs: a partial-reach figure covers less of W
        Z = np.ma.masked_where((S != "ok") | ~np.isfinite(V), V)
        ea, eb = _edges(a), _edges(b)
        im = ax.pcolormesh(eb, ea, Z, cmap="viridis", shading="flat")
        fig.colorbar(im, ax=ax, label=label)
        for i in range(shape[0]):
            for j in range(shape[1]):
                k = i * shape[1] + j
                cx, cy = 0.5 * (eb[j] + eb[j + 1]), 0.5 * (ea[i] + ea[i + 1])
                if S[i, j] != "ok":
                    ax.add_patch(Rectangle((eb[j], ea[i]), eb[j + 1] - eb[j],
                                           ea[i + 1] - ea[i], facecolor="0.92", hatch="xx",
                                           edgecolor="0.6", linewidth=0))
                    txt = _short(S[i, j])
                    if np.isfinite(V[i, j]):
                        txt += f"\n({V[i, j]:.3g} mm over\nthe reached poses)"
                    ax.text(cx, cy, txt, ha="center", va="center", fontsize=7, color="0.1",
                            bbox={"facecolor": "w", "edgecolor": "none", "alpha": 0.8})
                elif np.isfinite(Z[i, j]):
                    # dark text on the bright half of the colour map
                    ax.text(cx, cy, f"{Z[i, j]:.3g}", ha="center", va="center", fontsize=7,
                            color="k" if im.norm(Z[i, j]) > 0.5 else "w")
                if k == best:
                    ax.plot(cx, cy, marker="*", ms=16, mfc="none", mec="r", mew=1.5)
        ax.set_xlabel(f"{names[1]} ({units[names[1]]})")
        ax.set_ylabel(f"{names[0]} ({units[names[0]]})")
    else:
        x = ds.value.values[:, 0] if len(names) == 1 else np.arange(len(fig_v))
        ok = status == "ok"
        ax.plot(x, fig_v, "-", color="0.7")
        ax.plot(x[ok], fig_v[ok], "o", color="C0", label="evaluated")
        part = status == "does not reach W"
        if part.any():
            ax.plot(x[part], fig_v[part], "s", mfc="none", color="C1",
                    label="does not reach W (reached poses only)")
        bad = ~ok & ~part
        if bad.any():
            # at the foot of the axes, not at 0 mm: they have no figure at all
            from matplotlib.transforms import blended_transform_factory
            tr = blended_transform_factory(ax.transData, ax.transAxes)
            ax.plot(x[bad], np.full(bad.sum(), 0.04), "x", ms=9, color="C3", transform=tr,
                    label="does not assemble / failed (no figure)")
        if best >= 0:
            ax.plot(x[best], fig_v[best], "*", ms=16, mfc="none", mec="r", label="best")
        ax.set_ylabel(label)
        ax.set_xlabel(f"{names[0]} ({units[names[0]]})" if len(names) == 1 else
                      "design index (see designs.csv)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    ax.set_title(f"{ds.attrs['model']}: Monte Carlo worst |dp| per design "
                 f"({ds.attrs['monte_carlo']} draws, {ds.attrs['n_samples']} poses)",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _edges(v: np.ndarray) -> np.ndarray:
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else v[0] * np.array([0.99, 1.01])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _short(status: str) -> str:
    return {"does not reach W": "partial\nreach", "does not assemble": "does not\nassemble"
            }.get(status, status)


def _rows(ds) -> list[dict]:
    names = [str(p) for p in ds.param.values]
    errs = [str(e) for e in ds.error.values]
    rows = []
    for d in range(ds.sizes["design"]):
        r = {"design": d}
        r.update({n: f"{v:.6g}" for n, v in zip(names, ds.value.values[d])})
        r["status"] = str(ds.status.values[d])
        r["reason"] = str(ds.reason.values[d])
        r["reach"] = _g(ds.reach.values[d])
        r["cond_median"] = _g(ds.cond_median.values[d])
        r["cond_max"] = _g(ds.cond_max.values[d])
        r["mc_dp_max_mean_mm"] = _g(ds.dp_max_mean.values[d])
        r["mc_dp_max_p95_mm"] = _g(ds.dp_max_p95.values[d])
        r["mc_dp_mean_mean_mm"] = _g(ds.dp_mean_mean.values[d])
        r["mc_dth_max_mean_deg"] = _g(np.degrees(ds.dth_max_mean.values[d]))
        score = ds.rank_score.values[d]
        share = ds.share_mean.sel(output="position").values[d]
        order = np.argsort(-np.nan_to_num(score, nan=-1.0))[:_TOP] if np.isfinite(score).any() \
            else []
        for k in range(_TOP):
            r[f"top{k + 1}"] = errs[order[k]] if k < len(order) else ""
            r[f"top{k + 1}_position_share"] = _g(share[order[k]]) if k < len(order) else ""
        r["best"] = "yes" if d == int(ds.attrs["best"]) else ""
        rows.append(r)
    return rows


def _g(v) -> str:
    return "" if not np.isfinite(v) else f"{float(v):.6g}"


def _summary(ds, rows, command: str) -> str:
    names = [str(p) for p in ds.param.values]
    counts = {s: int(np.sum(ds.status.values.astype(str) == s))
              for s in ("ok", "does not reach W", "does not assemble", "failed")}
    lines = [f"# Design sweep of {ds.attrs['model']}", "",
             f"Produced by `{command}`: {len(rows)} designs over {', '.join(names)} "
             f"({ds.attrs['units']}); {ds.attrs['n_samples']} Sobol poses of W per design, "
             f"{ds.attrs['monte_carlo']} Monte Carlo draws uniform in ±tolerance (the same "
             f"draws for every design). Point: {ds.attrs.get('tool_point', 'O')}.", "",
             "Designs: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v) + ".", "",
             f"The same tolerances for every design, {tolerance_line(ds)[len('tolerances: '):]}"
             f" (each error's in the table at the end).", ""]
    best = int(ds.attrs["best"])
    if best >= 0:
        r = rows[best]
        lines += [f"**Best design** (least Monte Carlo worst |dp|) {best}: " + ", ".join(f"{n} = {r[n]}" for n in names) +
                  f"; Monte Carlo worst |dp| {r['mc_dp_max_mean_mm']} mm (mean over draws "
                  f"of the max over W), cond(J_x) max {r['cond_max']}, top errors "
                  f"{', '.join(r[f'top{k + 1}'] for k in range(_TOP))}.", ""]
        if "verify_dp_max_exact" in ds.attrs:
            lines += [f"**Exact check** at its {ds.sizes['verify_pose']} worst poses, "
                      f"{ds.sizes['verify_draw']} draws, exact FK of the machine with errors: "
                      f"mean over draws of the max |dp| {ds.attrs['verify_dp_max_exact']:.6g} mm "
                      f"exact, {ds.attrs['verify_dp_max_linear']:.6g} mm linear (relative "
                      f"difference {ds.attrs['verify_rel_diff']:.2e}).", ""]
    else:
        lines += ["No design was fully evaluated; see the status and reason columns.", ""]
    head = ["design", *names, "status", "reach", "cond max", "MC max \\|dp\\| (mm)",
            "MC max \\|dθ\\| (deg)", "top error"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([str(r["design"]), *(r[n] for n in names), r["status"],
                                        r["reach"], r["cond_max"], r["mc_dp_max_mean_mm"],
                                        r["mc_dth_max_mean_deg"], r["top1"]]) + " |")
    from pkmerror.analysis.report import tolerance_display
    lines += ["", "| error | kind | tolerance |", "|---|---|---|"]
    for e, k, sg in zip(ds.error.values, _kinds(ds), ds.tolerance.values):
        v, unit = tolerance_display(k, sg)
        lines.append(f"| {e} | {k} | {v:g} {unit} |")
    return "\n".join(lines) + "\n"


@app.command("sweep")
def sweep_cmd(model: str,
              param: List[str] = typer.Option([], "--param", help="NAME=START:STOP:COUNT, "
                                              "NAME=V1,V2,... or NAME=VALUE; NAME\\[i] for a "
                                              "component of a vector parameter; model units "
                                              "(mm, rad; 10deg for degrees); repeatable, "
                                              "designs are the product"),
              out: Path = typer.Option(..., "--out", help="output folder (written atomically)"),
              samples: int = typer.Option(256, "--samples", help="Sobol poses of W per design"),
              monte_carlo: int = typer.Option(100, "--monte-carlo", help="error draws per design"),
              seed: int = typer.Option(0, "--seed", help="random seed"),
              tolerance: List[str] = tolerance_option(),
              tolerances_file: Optional[Path] = typer.Option(None, "--tolerances", help="a "
                                                             "tolerances.toml (pkmerror "
                                                             "allocate); --tolerance items "
                                                             "override it"),
              verify_poses: int = typer.Option(3, "--verify-poses", help="worst poses of the "
                                               "best design checked by exact FK (0: none)"),
              verify_draws: int = typer.Option(20, "--verify-draws", help="error draws of "
                                               "that exact check"),
              scheduler: Optional[str] = scheduler_option(runs="the designs run there"),
              force: bool = typer.Option(False, "--force", help="write into a folder that "
                                         "holds files pkmerror did not write"),
              tool: Optional[str] = tool_option()):
    """Sweep model parameters: reach, cond(J_x), variance shares and Monte Carlo |dp| per
    design, a table, a heat map and netCDF; the best design checked by exact FK."""
    import sys

    from pkmerror.core import execution
    from pkmerror import outputs, sweep
    command = "pkmerror sweep " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["sweep"] \
        else f"pkmerror sweep {model} " + " ".join(f"--param {p}" for p in param)
    try:
        m = with_tool(load_model(model), tool)
        if not param:
            raise InputError("--param is required, e.g. --param l2=1200:1400:5")
        for value, name, low in ((samples, "--samples", 1), (monte_carlo, "--monte-carlo", 1),
                                 (verify_poses, "--verify-poses", 0),
                                 (verify_draws, "--verify-draws", 0)):
            if value < low:
                raise InputError(f"{name} must be >= {low}, got {value}")
        params = _params(m, param)
        tolerances, source = _sweep_tolerances(m, tolerance, tolerances_file)
        outputs.check_output_dir(out, force, command="sweep", inputs=[model, tolerances_file])
        n_designs = int(np.prod([len(v) for v in params.values()]))
        say = _Estimate(f"designs of {m.name}", n_designs)
        say.start()
        with execution.get_client(scheduler) as client, progress() as prog:
            task = prog.add_task(f"designs of {m.name}", total=n_designs)

            def on_design(i, n):
                prog.update(task, completed=i)
                if prog.disable:                 # no bar (not a terminal): plain lines
                    say(i)
            ds = sweep.sweep(m, params, n_samples=samples, seed=seed,
                             monte_carlo=monte_carlo, tolerances=tolerances,
                             verify_poses=verify_poses, verify_draws=verify_draws,
                             client=client, progress=on_design)
        ds.attrs["tolerances_source"] = source
        rows = _rows(ds)
        with outputs.output_dir(out, force=force, command="sweep", inputs=[model]) as tmp:
            outputs.write_csv(tmp / "designs.csv", rows)
            ds.attrs["command"] = command
            outputs.write_netcdf(ds, tmp / "sweep.nc")
            _figure(ds, tmp / "worst_dp.png")
            (tmp / "summary.md").write_text(_summary(ds, rows, command))
    except PkmError as exc:
        fail(exc)
    _print_designs(ds, rows, params, out)


def _print_designs(ds, rows, params: dict, out: Path) -> None:
    """One plain line per design, the best one's exact check, the tolerances, the files."""
    best = int(ds.attrs["best"])
    for r in rows:
        vals = ", ".join(f"{n}={r[n]}" for n in params)
        fig = f"MC max |dp| {r['mc_dp_max_mean_mm']} mm" if r["mc_dp_max_mean_mm"] else ""
        typer.echo(f"design {r['design']} ({vals}): {r['status']}"
                   + (f", reach {float(r['reach']):.3f}" if r["reach"] else "")
                   + (f", {fig}" if fig else "") + (f"; {r['reason']}" if r["reason"] else "")
                   + (" [best]" if r["design"] == best else ""))
    if best < 0:
        typer.echo("no design was fully evaluated: see the status and reason of each")
    if "verify_dp_max_exact" in ds.attrs:
        typer.echo(f"best design {best}: exact FK at its worst poses "
                   f"{ds.attrs['verify_dp_max_exact']:.4g} mm, linear "
                   f"{ds.attrs['verify_dp_max_linear']:.4g} mm (relative difference "
                   f"{ds.attrs['verify_rel_diff']:.1e})")
    typer.echo(tolerance_line(ds))
    typer.echo(f"written: {out}/designs.csv, sweep.nc, worst_dp.png, summary.md")


def _params(m, specs: List[str]) -> dict:
    """The --param items, {name: values}, checked against the model before any work."""
    from pkmerror import sweep
    params = {}
    for spec in specs:
        name, values = sweep.parse_param(spec, m)
        if name in params:
            raise InputError(f"--param {name!r} is given twice")
        params[name] = values
    sweep.design_grid(m, params)                     # unknown names, too many designs
    return params


def _sweep_tolerances(m, items: List[str], path: Optional[Path]):
    """(sigma of every error, mm / rad; where it comes from, in words): the model file's
    ``[tolerances]``, then a --tolerances file, then --tolerance items, as analyze."""
    from pkmerror.analysis.sensitivity import model_tolerances
    tol: dict = {}
    src = ["the model file's [tolerances]" if "tolerances" in m.raw else
           "the defaults 0.1 mm / 0.1 deg (the model file has no [tolerances])"]
    if path is not None:
        from pkmerror.tolerancing.allocation import read_tolerances
        tol.update(read_tolerances(m, path))
        src.append(f"{len(tol)} from --tolerances {str(path)!r}")
    cli = parse_tolerances(m, items) or {}
    tol.update(cli)
    if cli:
        src.append(f"{len(cli)} from --tolerance")
    return model_tolerances(m, tol or None), ", then ".join(src)


def tolerance_line(ds) -> str:
    """One line: where the sweep's tolerances come from and their range per kind."""
    from pkmerror.analysis.report import tolerance_display
    parts = []
    kinds = _kinds(ds)
    for kind in ("length", "angle"):
        vals = [tolerance_display(k, s)[0] for k, s in zip(kinds, ds.tolerance.values)
                if k == kind]
        if vals:
            unit = "deg" if kind == "angle" else "mm"
            parts.append(f"{kind} {min(vals):g} to {max(vals):g} {unit}" if min(vals) !=
                         max(vals) else f"{kind} {vals[0]:g} {unit}")
    return (f"tolerances: {ds.attrs.get('tolerances_source', 'given')}; "
            + ", ".join(parts))


def _kinds(ds) -> list[str]:
    return [str(k) for k in ds.error_kind.values]


class _Estimate:
    """Plain progress lines on stderr when there is no bar (stderr not a terminal): one at
    the start, one after the first design with an estimate of the time left, then at most
    one every ``every`` seconds, and the last."""

    def __init__(self, what: str, total: int, every: float = 10.0):
        import time
        self.what, self.total, self.every, self.clock = what, total, every, time.monotonic
        self.t0 = self.last = self.clock()

    def start(self) -> None:
        import sys
        from pkmerror.cli.common import isatty
        if not isatty(sys.stderr):
            self._write(f"{self.what}: {self.total} to evaluate")

    def __call__(self, done: int) -> None:
        now = self.clock()
        if done not in (1, self.total) and now - self.last < self.every:
            return
        self.last = now
        el = now - self.t0
        left = el / done * (self.total - done) if done else float("nan")
        self._write(f"{self.what}: {done}/{self.total} done in {_dur(el)}"
                    + (f", about {_dur(left)} left" if done < self.total else ""))

    @staticmethod
    def _write(line: str) -> None:
        import sys
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _dur(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s} s" if s < 120 else f"{s // 60} min {s % 60:02d} s" if s < 7200 else \
        f"{s // 3600} h {s % 3600 // 60:02d} min"
