"""Figures, tables, netCDF and a self-contained HTML report of a :class:`~pkmerror.study.Study`.

Everything is written into a temporary folder next to the target and moved into place at
the end, so an interrupted or failed run leaves nothing half-written.
"""
from __future__ import annotations

import base64
import csv
import html
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["write_report", "figure_ssi", "figure_variance", "figure_maps",
           "figure_comparison", "figure_mechanism"]

_COL = {"vital": "#c0392b", "trivial": "#2e86c1", "": "#9a9a9a"}
MAP_TITLES = {"dp_x": "dp_x (mm)", "dp_y": "dp_y (mm)", "dp_z": "dp_z (mm)",
              "dp_norm": "|dp| (mm)", "dth_x": "dθ_x (rad)", "dth_y": "dθ_y (rad)",
              "dth_z": "dθ_z (rad)", "dth_norm": "|dθ| (rad)"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, title=None, dpi=100):
    plt = _plt()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def figure_ssi(ds, path):
    """Seed Figure 4: SSI per error in the four panels, with the baseline lines."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(15, 8.5))
    kappa = ds.attrs.get("kappa")
    for ax, panel in zip(axes.ravel(), ds["panel"].values):
        ssi = ds["SSI"].sel(panel=panel)
        keep = np.isfinite(ssi.values)
        names = ds["error"].values[keep]
        vals = ssi.values[keep]
        labs = ds["label"].values[keep]
        ax.bar(range(len(vals)), vals, color=[_COL[str(l)] for l in labs])
        asi = float(ds["ASI"].sel(panel=panel))
        ax.axhline(asi, color="k", lw=1, ls="--", label=f"ASI = {asi:.3g}")
        if isinstance(kappa, (int, float)):
            ax.axhline(kappa * asi, color=_COL["vital"], lw=1, label=f"κ·ASI (κ = {kappa:g})")
            ax.axhline(kappa / 10 * asi, color=_COL["trivial"], lw=1, label="κ/10·ASI")
        ax.set_xticks(range(len(vals)))
        ax.set_xticklabels(names, rotation=90, fontsize=6.5)
        ax.set_title(f"SSI, {panel.replace('/', ' error / ')} errors")
        ax.legend(fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    _save(fig, path, "Seed sensitivity indices (red: vital, blue: trivial)", dpi=110)


def figure_variance(ds, path):
    """Tolerance-weighted variance shares: score (mean + std over W) per error."""
    plt = _plt()
    order = np.argsort(ds["rank_score"].values)
    names = ds["error"].values[order]
    fig, ax = plt.subplots(figsize=(8, 11))
    y = np.arange(len(names))
    for out, off, col in (("position", -0.2, "#c0392b"), ("orientation", 0.2, "#5d6d7e")):
        sc = ds["score"].sel(output=out).values[order]
        ax.barh(y + off, sc, height=0.4, label=out, color=col)
    labs = ds["label"].values[order]
    ax.set_yticks(y)
    ax.set_yticklabels([f"{n} [{l}]" if l else n for n, l in zip(names, labs)], fontsize=6.5)
    for t, l in zip(ax.get_yticklabels(), labs):
        t.set_color(_COL[str(l)])
    ax.set_xlabel("share of the mean squared pose error: mean + std over W")
    ax.set_title("Variance shares (red labels vital, blue trivial)")
    ax.legend()
    ax.grid(axis="x", alpha=0.3)
    _save(fig, path, dpi=110)


def figure_maps(ds, info, scenario, path, title):
    """Seed Figures 5-7: the eight pose-error maps over an x-y slice of W."""
    plt = _plt()
    ny, nx = info["shape"]
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    conv = [np.degrees if k == "angle" else (lambda v: v) for k in info["kinds"]]
    ext = [*conv[0](info["x"][[0, -1]]), *conv[1](info["y"][[0, -1]])]
    labels = [f"{n} ({'deg' if k == 'angle' else 'mm'})" for n, k in zip(info["names"], info["kinds"])]
    for ax, mp in zip(axes.ravel(), MAP_TITLES):
        Z = ds[mp].sel(scenario=scenario).values.reshape(ny, nx)
        im = ax.imshow(Z, origin="lower", extent=ext, aspect="auto", cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.85)
        ax.set_title(f"{MAP_TITLES[mp]}: max |·| {np.max(np.abs(Z)):.4g}", fontsize=9)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
    _save(fig, path, title, dpi=100)


def figure_histograms(ds, path, title):
    """Distributions of |dp| and |dθ| over the whole sample, one curve per scenario."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, mp in zip(axes, ("dp_norm", "dth_norm")):
        for sc, col in zip(ds["scenario"].values, ("k", _COL["trivial"], _COL["vital"])):
            v = ds[mp].sel(scenario=sc).values
            ax.hist(v, bins=40, histtype="step", color=col, lw=1.5, label=str(sc))
        ax.set_xlabel(MAP_TITLES[mp])
        ax.set_ylabel("poses")
        ax.legend()
    _save(fig, path, title, dpi=100)


def figure_comparison(ds, path, title):
    """Seed Figure 8: max and mean of each map per scenario, with improvement ratios."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(15, 7.5))
    groups = (("dp_x", "dp_y", "dp_z", "dp_norm"), ("dth_x", "dth_y", "dth_z", "dth_norm"))
    scen = list(ds["scenario"].values)
    for row, maps in enumerate(groups):
        for col, stat in enumerate(("max", "mean")):
            ax = axes[row, col]
            w = 0.27
            for k, sc in enumerate(scen):
                vals = [float(ds["summary"].sel(scenario=sc, map=m, stat=stat)) for m in maps]
                bars = ax.bar(np.arange(len(maps)) + (k - 1) * w, vals, width=w, label=str(sc),
                              color=("#555555", _COL["trivial"], _COL["vital"])[k])
                if k:
                    for b, m in zip(bars, maps):
                        imp = float(ds["improvement"].sel(scenario=sc, map=m, stat=stat))
                        ax.annotate(f"{imp:+.1f}%", (b.get_x() + b.get_width() / 2,
                                                     b.get_height()),
                                    ha="center", va="bottom", fontsize=7)
            ax.set_xticks(range(len(maps)))
            ax.set_xticklabels([MAP_TITLES[m] for m in maps], fontsize=8)
            ax.set_title(f"{stat} over W")
            ax.legend(fontsize=8)
    _save(fig, path, title, dpi=100)


def figure_monte_carlo(ds, path, title):
    """Distributions over random error draws of the max and mean pose error over W."""
    plt = _plt()
    qs = list(ds["quantity"].values)
    fig, axes = plt.subplots(1, len(qs), figsize=(4 * len(qs), 3.6))
    for ax, q in zip(axes, qs):
        for sc, col in zip(ds["scenario"].values, ("k", _COL["trivial"], _COL["vital"])):
            ax.hist(ds["mc"].sel(scenario=sc, quantity=q).values, bins=30, histtype="step",
                    color=col, lw=1.4, label=str(sc))
        ax.set_title(q, fontsize=9)
        ax.legend(fontsize=7)
    _save(fig, path, title, dpi=100)


def figure_mechanism(m, asm, path, exaggerate: float = 200.0):
    """The nominal machine at home and the assembly with errors (pose error magnified)."""
    from .kinematics import element_frames
    from .model import BASE, EE
    plt = _plt()
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")

    def draw(T, q, g, color, lw, label):
        frames = element_frames(m, T[None], q[None], g)
        O = np.array([F[0, :3, 3] for F in frames])
        first = True
        for i, el in enumerate(m.elements):
            if el.parent == BASE:
                continue
            p0 = T[:3, 3] if el.parent == EE else O[el.parent]
            seg = np.array([p0, O[i]])
            ax.plot(*seg.T, color=color, lw=lw, label=label if first else None)
            first = False
        return O

    draw(asm.T_nominal, asm.q_nominal, None, "#555555", 2.0, "nominal")
    # magnify the EE displacement so that it can be seen
    Tm = asm.T_nominal.copy()
    Tm[:3, 3] += exaggerate * (asm.T_actual[:3, 3] - asm.T_nominal[:3, 3])
    ax.scatter(*asm.T_nominal[:3, 3], color="k", s=20)
    ax.scatter(*Tm[:3, 3], color=_COL["vital"], s=30,
               label=f"O' with errors (displacement x{exaggerate:g})")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(f"{m.name} at home")
    ax.legend(fontsize=8)
    _save(fig, path, dpi=100)


# --------------------------------------------------------------------------- tables
def _write_csv(path, rows):
    if not rows:
        return
    keys = list(rows[0])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def seed_rows(ds):
    rows = []
    for i, e in enumerate(ds["error"].values):
        r = {"error": str(e), "kind": str(ds["kind"].values[i]), "label": str(ds["label"].values[i])}
        for p in ds["panel"].values:
            for v in ("GSI", "GSI_se", "VSI", "SSI"):
                x = float(ds[v].sel(panel=p, error=e))
                if np.isfinite(x):
                    r[f"{v} {p}"] = x
        rows.append(r)
    # uniform columns
    cols = sorted({k for r in rows for k in r} - {"error", "kind", "label"})
    return [{"error": r["error"], "kind": r["kind"], "label": r["label"],
             **{c: r.get(c, "") for c in cols}} for r in rows]


def variance_rows(ds):
    rows = []
    for i, e in enumerate(ds["error"].values):
        r = {"error": str(e), "kind": str(ds["kind"].values[i]),
             "tolerance": float(ds["tolerance"].values[i]), "label": str(ds["label"].values[i]),
             "rank_score": float(ds["rank_score"].values[i])}
        for o in ds["output"].values:
            for v in ("share_mean", "share_std", "score"):
                r[f"{v} {o}"] = float(ds[v].sel(output=o, error=e))
        rows.append(r)
    return sorted(rows, key=lambda r: -r["rank_score"])


def accuracy_rows(ds):
    rows = []
    for sc in ds["scenario"].values:
        for mp in ds["map"].values:
            r = {"scenario": str(sc), "map": str(mp)}
            for st in ds["stat"].values:
                r[st] = float(ds["summary"].sel(scenario=sc, map=mp, stat=st))
                r[f"improvement_{st}_%"] = float(ds["improvement"].sel(scenario=sc, map=mp,
                                                                       stat=st))
            rows.append(r)
    return rows


def mc_rows(ds):
    if "mc_summary" not in ds:
        return []
    rows = []
    for sc in ds["scenario"].values:
        for q in ds["quantity"].values:
            r = {"scenario": str(sc), "quantity": str(q)}
            for s in ds["mc_stat"].values:
                r[str(s)] = float(ds["mc_summary"].sel(scenario=sc, quantity=q, mc_stat=s))
            r["improvement_of_mean_%"] = float(ds["mc_improvement"].sel(scenario=sc, quantity=q))
            rows.append(r)
    return rows


def assembly_rows(study):
    rows = []
    for (cls, which), a in study.assembly.items():
        for t in a.table():
            rows.append({"classification": cls, "errors": f"{which} only", **t})
        rows.append({"classification": cls, "errors": f"{which} only", "point": "pose error",
                     "position_mm": a.position_error, "orientation_rad": a.orientation_error,
                     "position_linear_mm": a.position_error_linear,
                     "orientation_linear_rad": a.orientation_error_linear})
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    return [{k: r.get(k, "") for k in keys} for r in rows]


def assembly_summary(study):
    return [{"classification": cls, "errors": f"{which} only",
             "|dp| exact (mm)": a.position_error, "|dp| linear (mm)": a.position_error_linear,
             "|dθ| exact (rad)": a.orientation_error,
             "|dθ| linear (rad)": a.orientation_error_linear,
             "FK residual (mm)": a.residual}
            for (cls, which), a in study.assembly.items()]


def validation_rows(val):
    if not val:
        return []
    return [{"error": n, "max_abs_column": float(s), "worst_rel_diff": float(r),
             "zero_column": bool(z)}
            for n, s, r, z in zip(val["names"], val["scale"], val["rel_err"], val["zero"])]


def convention_rows(conv):
    rows = []
    for c in ("model", "flipped"):
        if c not in conv:
            continue
        for method in ("seed", "variance"):
            r = {"convention": "pkmt5.md / model file" if c == "model" else
                 f"flipped: {', '.join(conv['flips'])}", "ranking": method,
                 "vital": " ".join(conv[c][method]["vital"])}
            r.update({f"improvement {k} (%)": v for k, v in conv[c][method]["improvement"].items()})
            rows.append(r)
    return rows


def _html_table(rows, floatfmt="{:.4g}", max_rows=None):
    if not rows:
        return "<p><i>none</i></p>"
    keys = list(rows[0])
    out = ["<table><thead><tr>" + "".join(f"<th>{html.escape(str(k))}</th>" for k in keys)
           + "</tr></thead><tbody>"]
    for r in rows[:max_rows]:
        cells = []
        for k in keys:
            v = r[k]
            s = floatfmt.format(v) if isinstance(v, float) else str(v)
            cls = f' class="{v}"' if v in ("vital", "trivial") else ""
            cells.append(f"<td{cls}>{html.escape(s)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _img(path):
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{Path(path).stem}">'


# --------------------------------------------------------------------------- the report
def write_report(study, out, command: str = "", progress=None, tmp: Path | None = None) -> Path:
    """Write figures (PNG), tables (CSV), datasets (netCDF) and ``report.html`` into ``out``.

    With ``tmp`` (the folder :func:`pkmerror.outputs.output_dir` yields, as the CLI does)
    everything is written into ``tmp`` and the caller commits it to ``out``; without it
    the report goes through ``output_dir(out)`` here (atomic, never over foreign files).
    """
    import contextlib

    import xarray as xr

    from .outputs import output_dir
    say = progress or (lambda msg: None)
    out = Path(out)
    with (contextlib.nullcontext(Path(tmp)) if tmp is not None
          else output_dir(out, option="output folder")) as tmp:
        fig, tab, dat = tmp / "figures", tmp / "tables", tmp / "data"
        for d in (fig, tab, dat):
            d.mkdir()
        m = study.model
        say("figures")
        figure_ssi(study.seed, fig / "fig4_ssi_panels.png")
        figure_variance(study.variance, fig / "variance_shares.png")
        figs = {}
        for cls in ("variance", "seed"):
            for k, sc in enumerate(("baseline", "trivial", "vital")):
                p = fig / f"fig{5 + k}_maps_{sc}_{cls}.png"
                fixed = study.slice_info["fixed"]
                fx = ", ".join(f"{n} = {np.degrees(v):.1f} deg" if kd == "angle" else
                               f"{n} = {v:.0f} mm" for n, v, kd in
                               list(zip(m.task_names, fixed, m.task_kinds))[2:])
                fx = f"{' - '.join(m.task_names[:2])} slice at {fx}"
                figure_maps(study.maps[cls], study.slice_info, sc, p,
                            f"{m.name}: pose error, scenario '{sc}' ({cls} classification), "
                            f"{fx}")
                figs[(cls, sc)] = p
            figure_histograms(study.accuracy[cls], fig / f"histograms_{cls}.png",
                              f"{m.name}: pose error over the whole sample ({cls} classification)")
            figure_comparison(study.accuracy[cls], fig / f"fig8_comparison_{cls}.png",
                              f"{m.name}: max and mean pose error, {cls} classification")
            if "mc" in study.accuracy[cls]:
                figure_monte_carlo(study.accuracy[cls], fig / f"monte_carlo_{cls}.png",
                                   f"Monte Carlo ({cls} classification): errors uniform in "
                                   f"±tolerance")
        figure_mechanism(m, study.assembly[("variance", "vital")], fig / "mechanism.png")
        say("tables and datasets")
        _write_csv(tab / "seed_indices.csv", seed_rows(study.seed))
        _write_csv(tab / "variance_shares.csv", variance_rows(study.variance))
        for cls in ("seed", "variance"):
            _write_csv(tab / f"accuracy_{cls}.csv", accuracy_rows(study.accuracy[cls]))
            _write_csv(tab / f"monte_carlo_{cls}.csv", mc_rows(study.accuracy[cls]))
        _write_csv(tab / "assembly.csv", assembly_rows(study))
        _write_csv(tab / "validation.csv", validation_rows(study.validation))
        _write_csv(tab / "sign_conventions.csv", convention_rows(study.convention))
        J = xr.Dataset(
            {"J": (("pose", "component", "error"), study.J),
             "X": (("pose", "task"), study.X), "cond": (("pose",), study.cond)},
            coords={"component": ["dp_x", "dp_y", "dp_z", "dth_x", "dth_y", "dth_z"],
                    "error": list(m.error_names), "kind": ("error", list(m.error_kinds)),
                    "task": list(m.task_names)},
            attrs={"model": m.name, "description": "error mapping Jacobian over the sample; "
                   "units mm/mm, mm/rad, rad/mm, rad/rad", "command": command})
        J.to_netcdf(dat / "emjm.nc", engine="h5netcdf")
        study.seed.to_netcdf(dat / "sensitivity_seed.nc", engine="h5netcdf")
        study.variance.to_netcdf(dat / "sensitivity_variance.nc", engine="h5netcdf")
        for cls in ("seed", "variance"):
            study.accuracy[cls].to_netcdf(dat / f"accuracy_{cls}.nc", engine="h5netcdf")
        study.assembly[("variance", "vital")].export(dat / "assembly_vital.glb")
        study.assembly[("variance", "trivial")].export(dat / "assembly_trivial.glb")
        say("report.html")
        _html(study, tmp, command, figs)
        (tmp / "summary.md").write_text(summary_markdown(study, command))
    return out


def _html(study, tmp: Path, command: str, figs):
    m = study.model
    fig = tmp / "figures"
    o = study.options
    var, sd = study.variance, study.seed
    vit = lambda ds, l: ", ".join(str(e) for e, x in zip(ds["error"].values, ds["label"].values)
                                  if x == l)
    acc_v = accuracy_rows(study.accuracy["variance"])
    acc_s = accuracy_rows(study.accuracy["seed"])
    keep = lambda rows: [r for r in rows if r["map"] in ("dp_norm", "dth_norm")]
    val = study.validation
    parts = [f"""<!doctype html><html><head><meta charset="utf-8">
<title>pkmerror report: {html.escape(m.name)}</title>
<style>body{{font-family:system-ui,sans-serif;max-width:1250px;margin:auto;padding:1em;color:#222}}
table{{border-collapse:collapse;font-size:12px;margin:0.5em 0}}td,th{{border:1px solid #ccc;padding:2px 6px}}
th{{background:#eee}}td.vital{{color:#c0392b;font-weight:bold}}td.trivial{{color:#2e86c1}}
img{{max-width:100%;border:1px solid #ddd;margin:4px 0}}code{{background:#f4f4f4;padding:1px 4px}}
</style></head><body>
<h1>Accuracy study of <code>{html.escape(m.name)}</code></h1>
<p>{html.escape(m.title)}</p>
<p>Made by <code>{html.escape(command)}</code> on {time.strftime('%Y-%m-%d %H:%M:%S')},
pkmerror {__import__('pkmerror').__version__}. Workspace sample: {o['n_samples']} scrambled
Sobol poses (seed {o['seed']}); classification {'by baseline factor κ = ' + str(o['kappa'])
if o['kappa'] is not None else f"top-{o['top']} / bottom-{o['top']}"}; errors at 0.1 mm /
0.1 deg; Monte Carlo {o['monte_carlo']} draws. {m.n_errors} named errors
({m.error_kinds.count('angle')} angle, {m.error_kinds.count('length')} length).
Time: EMJM over the sample {study.timings.get('emjm', 0):.1f} s, whole study
{study.timings.get('total', 0):.1f} s.</p>
<h2>1. Error model check</h2>"""]
    if val:
        parts.append(f"""<p>EMJM against central differences of the exact nonlinear model at
{len(val['X'])} random poses: worst relative difference over the non-zero columns
<b>{val['worst_rel']:.2e}</b>; columns zero to rounding: {', '.join(n for n, z in
zip(val['names'], val['zero']) if z) or 'none'}. Second order: |nonlinear − linear| falls with
log-log slope {val['slope_position']:.3f} (position) and {val['slope_orientation']:.3f}
(orientation); 2 is expected. Condition number of J_x over the sample:
{np.nanmin(study.cond):.2f} to {np.nanmax(study.cond):.2f}.</p>""")
    parts.append(f"""<h2>2. Sensitivity: the seed's indices</h2>
<p>Vital: {html.escape(vit(sd, 'vital'))}.<br>Trivial: {html.escape(vit(sd, 'trivial'))}.</p>
{_img(fig / 'fig4_ssi_panels.png')}
<h2>3. Sensitivity: tolerance-weighted variance shares</h2>
<p>Share of the mean squared pose error per error (tolerances 0.1 mm / 0.1 deg unless set),
invariant to sign conventions. Vital: {html.escape(vit(var, 'vital'))}.<br>Trivial:
{html.escape(vit(var, 'trivial'))}.</p>
{_img(fig / 'variance_shares.png')}
{_html_table(variance_rows(var)[:15])}
<h2>4. Accuracy design</h2>
<h3>Variance classification</h3>{_html_table(keep(acc_v))}
{_img(fig / 'fig8_comparison_variance.png')}
{_img(figs[('variance', 'baseline')])}{_img(figs[('variance', 'trivial')])}
{_img(figs[('variance', 'vital')])}{_img(fig / 'histograms_variance.png')}""")
    if (fig / "monte_carlo_variance.png").exists():
        parts.append(f"<h3>Monte Carlo (variance classification)</h3>"
                     f"{_html_table(mc_rows(study.accuracy['variance']))}"
                     f"{_img(fig / 'monte_carlo_variance.png')}")
    parts.append(f"""<h3>Seed classification</h3>{_html_table(keep(acc_s))}
{_img(fig / 'fig8_comparison_seed.png')}{_img(figs[('seed', 'vital')])}""")
    if study.convention:
        parts.append(f"""<h2>5. The seed index and sign conventions</h2>
<p>The same machine, two sign conventions: the model file's (mirror semantics of pkmt5.md)
and one where {', '.join(study.convention['flips'])} point along the base axes. Each ranking's
vital errors are cut to a tenth; the baseline is every error at +0.1 in that convention.
Variance shares unchanged under the flip: {study.convention['variance_invariant']}.</p>
{_html_table(convention_rows(study.convention))}""")
    parts.append(f"""<h2>6. Virtual assembly at home</h2>
<p>The exact machine with only the trivial or only the vital errors (0.1 mm / 0.1 deg),
driven by the nominal actuator values of the home pose, solved by exact FK; the linear
prediction J·dg beside it. 3-D scenes: <code>data/assembly_vital.glb</code>,
<code>data/assembly_trivial.glb</code>.</p>
{_html_table(assembly_summary(study), "{:.5g}")}
{_html_table([r for r in assembly_rows(study) if r.get('point') != 'pose error'], "{:.4f}")}
{_img(fig / 'mechanism.png')}
<h2>7. Files</h2><p>Tables in <code>tables/</code> (CSV), labelled datasets in
<code>data/</code> (netCDF: emjm.nc, sensitivity_*.nc, accuracy_*.nc), figures in
<code>figures/</code>.</p></body></html>""")
    (tmp / "report.html").write_text("\n".join(parts))


def _md_table(rows, fmt="{:.4g}"):
    if not rows:
        return "_none_\n"
    keys = list(rows[0])
    esc = lambda v: str(v).replace("|", "\\|")
    out = ["| " + " | ".join(esc(k) for k in keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        out.append("| " + " | ".join(esc(fmt.format(r[k]) if isinstance(r[k], float) else r[k])
                                     for k in keys) + " |")
    return "\n".join(out) + "\n"


def summary_markdown(study, command: str = "") -> str:
    """The headline numbers of a study as Markdown (the README's "Results" section)."""
    o = study.options
    lines = [f"Produced by `{command}` ({o['n_samples']} Sobol poses of W, seed {o['seed']}, "
             f"top-{o['top']} / bottom-{o['top']}, errors at 0.1 mm / 0.1 deg, Monte Carlo "
             f"{o['monte_carlo']} draws uniform in ±0.1 mm / ±0.1 deg; its columns are the "
             f"mean over the draws of the max over W).", ""]
    val = study.validation
    if val:
        lines += [f"**EMJM check.** Against central differences of the exact model at "
                  f"{len(val['X'])} random poses: worst relative difference "
                  f"{val['worst_rel']:.1e}; second-order slopes {val['slope_position']:.3f} "
                  f"(position), {val['slope_orientation']:.3f} (orientation). Zero columns: "
                  f"{', '.join(n for n, z in zip(val['names'], val['zero']) if z) or 'none'}.", ""]
    for cls, ds in (("variance", study.variance), ("seed", study.seed)):
        vital = [str(e) for e, l in zip(ds["error"].values, ds["label"].values) if l == "vital"]
        triv = [str(e) for e, l in zip(ds["error"].values, ds["label"].values) if l == "trivial"]
        title = ("Tolerance-weighted variance shares (method.md 2b)" if cls == "variance"
                 else "The seed's indices (SSI, method.md 2)")
        lines += [f"**{title}.** Vital: {', '.join(vital)}. Trivial: {', '.join(triv)}.", ""]
        rows = []
        acc = study.accuracy[cls]
        for sc in ("trivial", "vital"):
            r = {"scenario": f"{sc} errors cut to a tenth"}
            for mp, lab in (("dp_norm", "|dp|"), ("dth_norm", "|dθ|")):
                for st in ("max", "mean"):
                    r[f"{lab} {st}"] = f"{float(acc['improvement'].sel(scenario=sc, map=mp, stat=st)):+.2f} %"
            if "mc_improvement" in acc:
                for q, lab in (("dp_norm_max", "MC max |dp|"), ("dth_norm_max", "MC max |dθ|")):
                    r[lab] = f"{float(acc['mc_improvement'].sel(scenario=sc, quantity=q)):+.2f} %"
            rows.append(r)
        base = {"scenario": "baseline (all +0.1)"}
        for mp, lab, u in (("dp_norm", "|dp|", "mm"), ("dth_norm", "|dθ|", "rad")):
            for st in ("max", "mean"):
                base[f"{lab} {st}"] = f"{float(acc['summary'].sel(scenario='baseline', map=mp, stat=st)):.4g} {u}"
        if "mc_improvement" in acc:
            base["MC max |dp|"] = f"{float(acc['mc_summary'].sel(scenario='baseline', quantity='dp_norm_max', mc_stat='mean')):.4g} mm"
            base["MC max |dθ|"] = f"{float(acc['mc_summary'].sel(scenario='baseline', quantity='dth_norm_max', mc_stat='mean')):.4g} rad"
        lines += [_md_table([base] + rows), ""]
    lines += ["**Virtual assembly at home** (exact FK of the machine with only those errors at "
              "0.1 mm / 0.1 deg, nominal actuator values; linear prediction beside):", "",
              _md_table(assembly_summary(study), "{:.4g}"), ""]
    conv = study.convention
    if conv:
        rows = []
        for c in ("model", "flipped"):
            for method in ("seed", "variance"):
                imp = conv[c][method]["improvement"]
                rows.append({"sign convention": "model file (mirror, pkmt5.md)" if c == "model"
                             else "flipped: " + ", ".join(conv["flips"]),
                             "ranking": method,
                             "vital-tenth: |dp| max / mean": f"{imp['dp_norm_max']:.1f} / {imp['dp_norm_mean']:.1f} %",
                             "|dθ| max / mean": f"{imp['dth_norm_max']:.1f} / {imp['dth_norm_mean']:.1f} %"})
        lines += ["**Sign conventions.** The same machine with the positive direction of "
                  f"{', '.join(conv['flips'])} reversed (base axes instead of mirror "
                  f"semantics); each ranking's vital errors cut to a tenth, against that "
                  f"convention's own all-+0.1 baseline. Variance shares unchanged: "
                  f"{conv['variance_invariant']}.", "", _md_table(rows), ""]
    return "\n".join(lines)
