"""``pkmerror allocate``: cost-optimal tolerances for an accuracy target (docs/tolerancing.md).

Writes into ``--out``: ``tolerances.csv`` (the table, mm and deg, hardest first),
``tolerances.toml`` (read back by ``pkmerror analyze --tolerances``), ``allocation.nc``
(the whole dataset), ``cost.png`` (optimal, uniform and seed-recipe costs),
``verification.png`` (exact Monte Carlo histograms at the worst pose, targets drawn),
``summary.md`` and ``report.html``.
"""
from __future__ import annotations

import html
import math
import re
import sys
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import typer

from pkmerror.cli.base import app, force_option, poses_option, tool_option
from pkmerror.cli.common import console, fail, print_table, progress, with_tool
from pkmerror.analysis.workspace import read_poses
from pkmerror.errors import InputError, PkmError

_NUM = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"


def parse_quantity(text: str, option: str, units: dict, default: str) -> float:
    """'0.05', '0.05mm', '0.01deg', '2e-4 rad' -> value in internal units (mm / rad).

    ``units`` maps a unit name to its factor to the internal unit; ``default`` is the unit of a
    bare number."""
    m = re.fullmatch(_NUM + r"\s*([a-zA-Z°]*)", text.strip())
    if not m:
        raise InputError(f"{option} {text!r}: expected a number with an optional unit "
                         f"({', '.join(units)})")
    unit = m.group(2) or default
    unit = "deg" if unit == "°" else unit
    if unit not in units:
        raise InputError(f"{option} {text!r}: unknown unit {unit!r}; use {', '.join(units)}")
    return float(m.group(1)) * units[unit]


_LENGTH = {"mm": 1.0, "um": 1e-3}
_ANGLE = {"deg": math.pi / 180.0, "rad": 1.0, "urad": 1e-6, "arcsec": math.pi / 648000.0}


def _fixed(m, items: List[str]) -> dict:
    """--fixed NAME=VALUE items (mm / deg) -> {name: model units}."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise InputError(f"--fixed {item!r}: expected NAME=VALUE, e.g. L2.rail.ry=0.05")
        name = name.strip()
        if name not in m.error_names:
            raise InputError(f"--fixed {item!r}: unknown error name {name!r} in model "
                             f"{m.name!r}")
        angle = m.error_kinds[m.error_names.index(name)] == "angle"
        out[name] = parse_quantity(value, f"--fixed {name}", _ANGLE if angle else _LENGTH,
                                   "deg" if angle else "mm")
    return out


def table_rows(ds) -> list[dict]:
    """The tolerance table, hardest to hold first: the smallest multiple of the reference
    tolerance first, then the highest cost."""
    rows = []
    for i, name in enumerate(ds["error"].values):
        rows.append({
            "error": str(name), "kind": str(ds["kind"].values[i]), "unit": str(ds["unit"].values[i]),
            "tolerance": float(ds["tolerance_display"].values[i]),
            "reference": float(ds["tolerance_ref"].values[i]) * (
                180 / math.pi if ds["unit"].values[i] == "deg" else 1.0),
            "multiple": float(ds["multiple"].values[i]),
            "weight": float(ds["weight"].values[i]),
            "cost": float(ds["cost"].values[i]),
            "bound": str(ds["at_bound"].values[i]),
            "share_position_%": 100 * float(ds["variance_share"].values[i, 0]),
            "share_orientation_%": 100 * float(ds["variance_share"].values[i, 1]),
            "seed_vital": bool(ds["seed_vital"].values[i]),
        })
    rows.sort(key=lambda r: (r["multiple"], -r["cost"], r["error"]))
    return rows


def _write_csv(path: Path, rows: list[dict]) -> None:
    from pkmerror.outputs import write_csv
    write_csv(path, [{k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()}
                     for r in rows])


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure_costs(ds, path: Path) -> None:
    """Total costs of the three designs, and the tolerance multiples of the optimal and
    uniform designs error by error."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1, 2.4]})
    labels = ["optimal", "uniform", "seed recipe"]
    vals = [float(ds["total_cost"]), float(ds["uniform_cost"]), float(ds["seed_recipe_cost"])]
    bars = a1.bar(labels, [v if np.isfinite(v) else 0 for v in vals],
                  color=["#2e86c1", "#9a9a9a", "#c0392b"])
    for b, v in zip(bars, vals):
        a1.annotate("infeasible" if not np.isfinite(v) else f"{v:.4g}",
                    (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom")
    a1.set_ylabel(f"total cost ({ds.attrs['cost']} model, sum over errors)")
    a1.set_title("cost of meeting the target")
    order = np.argsort(ds["multiple"].values, kind="stable")
    x = np.arange(order.size)
    a2.semilogy(x, ds["multiple"].values[order], "o", ms=4, label="optimal")
    if np.isfinite(float(ds["uniform_cost"])):
        a2.semilogy(x, (ds["uniform_tolerance"] / ds["tolerance_ref"]).values[order], "-",
                    color="#9a9a9a", label="uniform")
    if np.isfinite(float(ds["seed_recipe_cost"])):
        a2.semilogy(x, (ds["seed_recipe_tolerance"] / ds["tolerance_ref"]).values[order], ".",
                    color="#c0392b", ms=3, label="seed recipe")
    lo, hi = ds.attrs["bounds"]
    a2.axhline(lo, ls=":", color="k", lw=0.8)
    a2.axhline(hi, ls=":", color="k", lw=0.8)
    a2.set_xticks(x)
    a2.set_xticklabels(ds["error"].values[order], rotation=90, fontsize=6)
    a2.set_ylabel("tolerance / reference tolerance (1)")
    a2.set_title("tolerances, hardest to hold on the left (dotted: bounds)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure_verification(ds, path: Path) -> None:
    """Exact Monte Carlo |dp| (mm) and |dθ| (deg) at the worst pose of the optimal design."""
    plt = _plt()
    dp = ds["mc_dp"].sel(scheme="optimal").values
    dth = np.degrees(ds["mc_dth"].sel(scheme="optimal").values)
    frac = float(ds["verified_fraction"].sel(scheme="optimal").values[0])
    i = int(ds["worst_index"].sel(scheme="optimal").values[0])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    tp, to = ds.attrs["target_position_mm"], ds.attrs["target_orientation_rad"]
    for ax, v, target, xl, u in ((axes[0], dp, tp, "|dp| (mm)", "mm"),
                                 (axes[1], dth, None if to == "none" else math.degrees(to),
                                  "|dθ| (deg)", "deg")):
        v = v[np.isfinite(v)]
        ax.hist(v, bins=50, color="#2e86c1")
        if target is not None and target != "none":
            ax.axvline(target, color="#c0392b", lw=2, label=f"target {target:.4g} {u}")
            ax.legend(fontsize=8)
        ax.set_xlabel(xl)
        ax.set_ylabel("draws (1)")
    fig.suptitle(f"exact model, {dp.size} draws at the worst pose (sample index {i}): "
                 f"{100 * frac:.2f} % within target")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _scheme_rows(ds) -> list[dict]:
    rows = []
    for s in ds["scheme"].values:
        d = ds.sel(scheme=s)
        cost = {"optimal": "total_cost", "uniform": "uniform_cost",
                "seed_recipe": "seed_recipe_cost"}[str(s)]
        fr = d["verified_fraction"].values
        rows.append({"design": str(s), "cost": float(ds[cost]),
                     "min verified fraction": float(np.nanmin(fr)) if np.isfinite(fr).any()
                     else float("nan"),
                     "worst poses (sample index)": " ".join(str(int(i)) for i in
                                                           d["worst_index"].values if i >= 0)})
    return rows


def summary_markdown(ds, command: str) -> str:
    tp, to = ds.attrs["target_position_mm"], ds.attrs["target_orientation_rad"]
    tgt = []
    if tp != "none":
        tgt.append(f"|dp| <= {tp:g} mm")
    if to != "none":
        tgt.append(f"|dθ| <= {to:g} rad ({math.degrees(to):.4g} deg)")
    lines = [f"Produced by `{command}`.", "",
             f"Target: {' and '.join(tgt)} with probability {ds.attrs['confidence']:g} at every "
             f"pose of {ds.attrs['n_samples']} {ds.attrs.get('poses', 'Sobol poses of W')}; errors {ds.attrs['distribution']}, "
             f"cost {ds.attrs['cost']}, bounds {ds.attrs['bounds'][0]:g}-{ds.attrs['bounds'][1]:g}"
             f" x reference. Verified by exact-model Monte Carlo, {ds.attrs['n_verify']} draws "
             f"at each of the {ds.sizes['rank']} worst poses. Point: "
             f"{ds.attrs.get('tool_point', 'O')}; unreachable sampled poses left out: "
             f"{ds.attrs.get('unreachable_poses', 0)}.", "",
             "| design | cost | min verified fraction | worst poses (sample index) |",
             "|---|---|---|---|"]
    for r in _scheme_rows(ds):
        lines.append(f"| {r['design']} | {r['cost']:.5g} | {r['min verified fraction']:.4f} | "
                     f"{r['worst poses (sample index)']} |")
    lines.append("")
    lines.append(f"total_cost / uniform_cost = "
                 f"{float(ds['total_cost']) / float(ds['uniform_cost']):.3f}")
    return "\n".join(lines) + "\n"


def _html(ds, rows, command: str) -> str:
    def table(rs):
        head = "".join(f"<th>{html.escape(k)}</th>" for k in rs[0])
        body = "".join("<tr>" + "".join(
            f"<td>{html.escape(f'{v:.5g}' if isinstance(v, float) else str(v))}</td>"
            for v in r.values()) + "</tr>" for r in rs)
        return f"<table><tr>{head}</tr>{body}</table>"
    md = summary_markdown(ds, command).split("\n\n")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>pkmerror allocate: "
            f"{html.escape(ds.attrs['model'])}</title><style>body{{font-family:sans-serif;"
            "max-width:1100px;margin:auto}table{border-collapse:collapse;font-size:12px}"
            "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}</style></head><body>"
            f"<h1>Tolerance allocation: {html.escape(ds.attrs['model'])}</h1>"
            f"<p>{html.escape(md[0])}</p><p>{html.escape(md[1])}</p>"
            f"<h2>Designs</h2>{table(_scheme_rows(ds))}"
            "<h2>Cost comparison</h2><img src='cost.png' alt='cost comparison'>"
            "<h2>Verification on the exact model</h2>"
            "<img src='verification.png' alt='verification histograms'>"
            "<h2>Tolerances (hardest to hold first; mm for lengths, deg for angles)</h2>"
            f"{table(rows)}"
            "<p>Files: tolerances.csv, tolerances.toml (read by <code>pkmerror analyze "
            "--tolerances</code>), allocation.nc.</p></body></html>")


def _targets(position, orientation, confidence: float):
    """The accuracy targets (|dp| mm, |dθ| rad; None when not given) of ``allocate``."""
    if not 0 < confidence < 1:
        raise InputError(f"--confidence must lie strictly between 0 and 1, got {confidence:g}")
    if position is None and orientation is None:
        raise InputError("give --position (mm) or --orientation (deg), or both")
    tp = None if position is None else parse_quantity(position, "--position", _LENGTH, "mm")
    to = None if orientation is None else parse_quantity(orientation, "--orientation",
                                                         _ANGLE, "deg")
    for v, what in ((tp, "--position"), (to, "--orientation")):
        if v is not None and not v > 0:
            raise InputError(f"{what} must be > 0, got {position if what == '--position' else orientation}")
    return tp, to


@app.command("allocate")
def allocate(model: str,
             out: Path = typer.Option(..., "--out", help="output folder (written atomically)"),
             position: Optional[str] = typer.Option(None, "--position", help="target |dp|, "
                                                    "mm (e.g. 0.05 or 0.05mm)"),
             orientation: Optional[str] = typer.Option(None, "--orientation", help="target "
                                                       "|dθ|: deg for a bare number, or "
                                                       "0.01deg, 2e-4rad"),
             confidence: float = typer.Option(0.9973, "--confidence", help="probability "
                                              "within both targets at every pose, in (0, 1)"),
             distribution: str = typer.Option("uniform", "--distribution",
                                              help="uniform (+-t) | normal (sigma = t/3)"),
             cost: str = typer.Option("reciprocal", "--cost", help="reciprocal | exponential"),
             weights: Optional[Path] = typer.Option(None, "--weights", help="CSV of "
                                                    "NAME,WEIGHT lines (default weight 1)"),
             fixed: List[str] = typer.Option([], "--fixed", help="NAME=VALUE (mm or deg): "
                                             "hold that tolerance (repeatable)"),
             bounds: Tuple[float, float] = typer.Option((0.01, 10.0), "--bounds",
                                                        help="LO HI, multiples of the "
                                                             "reference tolerances"),
             samples: int = typer.Option(1024, "--samples", help="Sobol workspace samples"),
             seed: int = typer.Option(0, "--seed", help="random seed"),
             verify: int = typer.Option(4000, "--verify", help="exact Monte Carlo draws a pose"),
             worst: int = typer.Option(5, "--worst", help="worst poses verified"),
             solver: str = typer.Option("auto", "--solver", help="auto | scipy | cvxpy"),
             force: bool = force_option(),
             tool: Optional[str] = tool_option(), poses: Optional[Path] = poses_option()):
    """Cheapest tolerances meeting an accuracy target over W, verified on the exact model."""
    from pkmerror import outputs
    from pkmerror.core.model import load_model
    from pkmerror.tolerancing.allocation import allocate_tolerances, format_tolerances
    command = "pkmerror " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["allocate"] \
        else f"pkmerror allocate {model} --out {out}"
    try:
        for v, what, lo in ((samples, "--samples", 1), (verify, "--verify", 1),
                            (worst, "--worst", 1)):
            if v < lo:
                raise InputError(f"{what} must be >= {lo}, got {v}")
        tp, to = _targets(position, orientation, confidence)
        m = with_tool(load_model(model), tool)
        fx = _fixed(m, fixed)
        given = None if poses is None else read_poses(m, poses)
        if weights is not None and not weights.is_file():
            raise InputError(f"--weights {str(weights)!r}: no such file")
        outputs.check_output_dir(out, force, command="allocate", inputs=[model, weights])
        with progress() as prog:
            task = prog.add_task("starting", total=100)
            ds = allocate_tolerances(
                m, tp, to, confidence=confidence, distribution=distribution, cost=cost,
                weights=None if weights is None else str(weights), bounds=bounds,
                fixed=fx or None, n_samples=samples, seed=seed, k_worst=worst,
                n_verify=verify, solver=solver, X=given,
                progress=lambda msg, f: prog.update(task, completed=int(100 * f),
                                                    description=msg))
            prog.update(task, completed=100, description="writing")
        rows = table_rows(ds)
        with outputs.output_dir(out, force=force, command="allocate",
                                inputs=[model, weights]) as tmp:
            _write_csv(tmp / "tolerances.csv", rows)
            (tmp / "tolerances.toml").write_text(format_tolerances(
                m, ds["tolerance"].values, header=f"written by {command}"))
            ds.attrs["command"] = command
            # booleans as int8: netCDF has no bool type
            outputs.write_netcdf(ds.assign(fixed=ds["fixed"].astype("int8"),
                                           seed_vital=ds["seed_vital"].astype("int8")),
                                 tmp / "allocation.nc")
            figure_costs(ds, tmp / "cost.png")
            figure_verification(ds, tmp / "verification.png")
            (tmp / "summary.md").write_text(summary_markdown(ds, command))
            (tmp / "report.html").write_text(_html(ds, rows, command))
    except PkmError as exc:
        fail(exc)
    _print(ds, rows, out)


def _print(ds, rows, out: Path) -> None:
    from rich.table import Table
    t = Table(title=f"{ds.attrs['model']}: allocated tolerances, hardest to hold first")
    for c in ("error", "tolerance", "unit", "x t_ref", "cost", "bound"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r["error"], f"{r['tolerance']:.4g}", r["unit"], f"{r['multiple']:.3g}",
                  f"{r['cost']:.4g}", r["bound"])
    print_table(t)
    p = lambda s: console.print(s, soft_wrap=True, markup=False, highlight=False)
    for r in _scheme_rows(ds):
        p(f"{r['design']}: cost {r['cost']:.5g}, min verified fraction "
          f"{r['min verified fraction']:.4f} at poses {r['worst poses (sample index)']}")
    p(f"total_cost / uniform_cost = {float(ds['total_cost']) / float(ds['uniform_cost']):.3f}")
    p(ds.attrs.get("tool_point", ""))
    p(f"report: {out / 'report.html'}")
