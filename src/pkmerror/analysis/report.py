"""Figures, tables, netCDF and a self-contained HTML report of a :class:`~pkmerror.analysis.study.Study`.

Everything is written into a temporary folder next to the target and moved into place at
the end, so an interrupted or failed run leaves nothing half-written.
"""
from __future__ import annotations

import base64
import html
import time
from pathlib import Path

import numpy as np

from pkmerror.version import __version__

__all__ = ["write_report", "figure_ssi", "figure_variance", "figure_maps",
           "figure_comparison", "figure_mechanism"]

_COL = {"vital": "#c0392b", "trivial": "#2e86c1", "": "#9a9a9a"}
MAP_TITLES = {"dp_x": "dp_x (mm)", "dp_y": "dp_y (mm)", "dp_z": "dp_z (mm)",
              "dp_norm": "|dp| (mm)", "dth_x": "dθ_x (rad)", "dth_y": "dθ_y (rad)",
              "dth_z": "dθ_z (rad)", "dth_norm": "|dθ| (rad)"}


MC_TITLES = {"dp_norm_max": "max over W of |dp| (mm)", "dp_norm_mean": "mean over W of |dp| (mm)",
             "dth_norm_max": "max over W of |dθ| (rad)",
             "dth_norm_mean": "mean over W of |dθ| (rad)"}
SCENARIO_LABELS = {"baseline": "baseline", "trivial": "trivial cut to a tenth",
                   "vital": "vital cut to a tenth"}
MAP_UNITS = {mp: ("mm" if mp.startswith("dp") else "rad") for mp in MAP_TITLES}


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


# --------------------------------------------------------------------------- figures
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
        ax.set_ylabel("SSI = |GSI| + VSI (dimensionless)")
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
    ax.set_xlabel("share of the mean squared pose error: mean + std over W (dimensionless)")
    ax.set_title("Variance shares (red labels vital, blue trivial)")
    ax.legend()
    ax.grid(axis="x", alpha=0.3)
    _save(fig, path, dpi=110)


def map_limits(ds) -> dict:
    """One colour scale per map, shared by every scenario of ``ds``: {map: (vmin, vmax)}, so
    that a scenario that cuts the error looks smaller than the baseline."""
    lim = {}
    for mp in MAP_TITLES:
        a = float(np.nanmax(np.abs(np.asarray(ds[mp].values, dtype=float))))
        a = a if a > 0 else 1e-30
        # norms from 0; signed components symmetric about 0 (diverging colours)
        lim[mp] = (0.0, a) if mp.endswith("norm") else (-a, a)
    return lim


def figure_maps(ds, info, scenario, path, title, limits=None):
    """Seed Figures 5-7: the eight pose-error maps over an x-y slice of W; the colour scale
    of each map is ``limits[map]`` (default :func:`map_limits` over all scenarios)."""
    plt = _plt()
    limits = limits or map_limits(ds)
    ny, nx = info["shape"]
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    conv = [np.degrees if k == "angle" else (lambda v: v) for k in info["kinds"]]
    ext = [*conv[0](info["x"][[0, -1]]), *conv[1](info["y"][[0, -1]])]
    labels = [f"{n} ({'deg' if k == 'angle' else 'mm'})" for n, k in zip(info["names"], info["kinds"])]
    for ax, mp in zip(axes.ravel(), MAP_TITLES):
        Z = ds[mp].sel(scenario=scenario).values.reshape(ny, nx)
        vmin, vmax = limits[mp]
        im = ax.imshow(Z, origin="lower", extent=ext, aspect="auto",
                       cmap="viridis" if mp.endswith("norm") else "RdBu_r",
                       vmin=vmin, vmax=vmax)
        cb = fig.colorbar(im, ax=ax, shrink=0.85)
        cb.set_label(MAP_TITLES[mp], fontsize=8)
        ax.set_title(f"{MAP_TITLES[mp]}: max |·| {np.nanmax(np.abs(Z)):.4g}", fontsize=9)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
    _save(fig, path, title, dpi=100)


def figure_histograms(ds, path, title):
    """Distributions of |dp| and |dθ| over the whole sample, one curve per scenario."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, mp in zip(axes, ("dp_norm", "dth_norm")):
        bins = np.histogram_bin_edges(ds[mp].values, 40)       # one set for all scenarios
        for sc, col in zip(ds["scenario"].values, ("k", _COL["trivial"], _COL["vital"])):
            v = ds[mp].sel(scenario=sc).values
            ax.hist(v, bins=bins, histtype="step", color=col, lw=1.5,
                    label=SCENARIO_LABELS.get(str(sc), str(sc)))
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
            ax.set_ylabel(f"{stat} over W of |·| ({'mm' if row == 0 else 'rad'})")
            ax.legend(fontsize=8)
    _save(fig, path, title, dpi=100)


def figure_monte_carlo(ds, path, title):
    """Distributions over random error draws of the max and mean pose error over W."""
    plt = _plt()
    qs = list(ds["quantity"].values)
    fig, axes = plt.subplots(1, len(qs), figsize=(4 * len(qs), 3.6))
    for ax, q in zip(axes, qs):
        bins = np.histogram_bin_edges(ds["mc"].sel(quantity=q).values, 40)   # shared
        for sc, col in zip(ds["scenario"].values, ("k", _COL["trivial"], _COL["vital"])):
            ax.hist(ds["mc"].sel(scenario=sc, quantity=q).values, bins=bins, histtype="step",
                    color=col, lw=1.4, label=SCENARIO_LABELS.get(str(sc), str(sc)))
        ax.set_title(MC_TITLES.get(str(q), str(q)), fontsize=9)
        ax.set_xlabel(MC_TITLES.get(str(q), str(q)))
        ax.set_ylabel("draws")
        ax.legend(fontsize=7)
    _save(fig, path, title, dpi=100)


def figure_mechanism(m, asm, path, exaggerate: float = 200.0):
    """The nominal machine at home and the assembly with errors (pose error magnified)."""
    from pkmerror.core.kinematics import element_frames
    from pkmerror.core.model import BASE, EE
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
    from pkmerror.outputs import write_csv
    write_csv(path, rows)     # formula-like text cells prefixed (CSV injection)


def _zero(x: float, scale: float = 1.0) -> float:
    """0.0 for values at rounding level (below 1e-12 of ``scale``): a share of 1.8e-29 is
    an exact zero computed in floating point, and is printed as 0."""
    return 0.0 if abs(x) < 1e-12 * scale else x


def _tie(ds, i) -> str:
    return "tie" if "tie" in ds and bool(ds["tie"].values[i]) else ""


def seed_rows(ds, docs=None):
    """One row per error: label, tie flag, GSI / VSI / SSI (dimensionless) per panel."""
    rows = []
    for i, e in enumerate(ds["error"].values):
        r = {"error": str(e), "kind": str(ds["kind"].values[i]), "label": str(ds["label"].values[i]),
             "tie": _tie(ds, i)}
        if docs is not None:
            r["doc"] = docs[i]
        for p in ds["panel"].values:
            for v in ("GSI", "GSI_se", "VSI", "SSI"):
                x = float(ds[v].sel(panel=p, error=e))
                if np.isfinite(x):
                    r[f"{v} {p}"] = x
        rows.append(r)
    # uniform columns
    head = ["error", "kind", "label", "tie"] + (["doc"] if docs is not None else [])
    cols = sorted({k for r in rows for k in r} - set(head))
    return [{**{h: r[h] for h in head}, **{c: r.get(c, "") for c in cols}} for r in rows]


def tolerance_display(kind: str, value: float):
    """A tolerance in the units people read: (value in mm or deg, "mm" / "deg")."""
    return (float(np.degrees(value)), "deg") if kind == "angle" else (float(value), "mm")


def variance_rows(ds, docs=None):
    """One row per error, highest score first: tolerance (mm or deg, with its unit), label,
    tie flag, the shares (dimensionless; rounding-level values as 0)."""
    rows = []
    for i, e in enumerate(ds["error"].values):
        kind = str(ds["kind"].values[i])
        tol, unit = tolerance_display(kind, float(ds["tolerance"].values[i]))
        r = {"error": str(e), "kind": kind, "tolerance": tol, "tolerance unit": unit,
             "label": str(ds["label"].values[i]), "tie": _tie(ds, i),
             "rank_score": _zero(float(ds["rank_score"].values[i]))}
        if docs is not None:
            r["doc"] = docs[i]
        for o in ds["output"].values:
            for v in ("share_mean", "share_std", "score"):
                r[f"{v} {o}"] = _zero(float(ds[v].sel(output=o, error=e)))
        rows.append(r)
    return sorted(rows, key=lambda r: -r["rank_score"])


def accuracy_rows(ds):
    rows = []
    for sc in ds["scenario"].values:
        for mp in ds["map"].values:
            r = {"scenario": str(sc), "map": str(mp), "unit": MAP_UNITS[str(mp)]}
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
            r = {"scenario": str(sc), "quantity": str(q),
                 "unit": "mm" if str(q).startswith("dp") else "rad"}
            for s in ds["mc_stat"].values:
                r[str(s)] = float(ds["mc_summary"].sel(scenario=sc, quantity=q, mc_stat=s))
            if "mc_rms" in ds:
                r["rms"] = float(ds["mc_rms"].sel(scenario=sc, quantity=q))
            r["improvement_of_mean_%"] = float(ds["mc_improvement"].sel(scenario=sc, quantity=q))
            if "mc_improvement_ci95" in ds:
                for b in ("lo", "hi"):
                    r[f"ci95_{b}_%"] = float(ds["mc_improvement_ci95"].sel(scenario=sc,
                                                                           quantity=q, bound=b))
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
            r = {"convention": "model file" if c == "model" else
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


def img_tag(path):
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{Path(path).stem}">'


# --------------------------------------------------------------------------- words
#: Short definitions, embedded in the report and summary; docs/glossary.md has the long form.
GLOSSARY = {
    "W": "the workspace: the box of task coordinates the model file gives; every statistic "
         "'over W' is over a scrambled Sobol sample of it.",
    "EMJM": "error mapping Jacobian J(x), 6 x n: the pose error (dp in mm, dθ in rad) per "
            "unit geometric error at pose x, actuators locked (first order: dX = J dg).",
    "LSI": "local sensitivity index of error i at pose x (the seed paper's): its share "
           "J_i·e/|e|² of the total error e with every error of its group at one unit; "
           "signed, dimensionless, sums to 1 over the group.",
    "GSI": "global sensitivity index: the mean of LSI over W.",
    "VSI": "variation sensitivity index: the standard deviation of LSI over W.",
    "SSI": "synthetic sensitivity index: |GSI| + VSI.",
    "ASI": "average sensitivity index: the mean SSI of a panel's errors, the baseline of "
           "the seed's classification.",
    "variance share": "error i's share σ_i²|J_i|² / Σ_j σ_j²|J_j|² of the mean squared pose "
                      "error when every error is independent and zero-mean with spread σ "
                      "(its tolerance); invariant to sign conventions (a first-order Sobol "
                      "index). Score = mean + std over W.",
    "vital / trivial": "the errors that matter most / least: top-N / bottom-N by score, or "
                       "(with κ) vital at ≥ κ·baseline, trivial at ≤ κ/10·baseline.",
    "tie": "an error whose score lies within 1 % of a classification cut: its label could "
           "flip with another sample, so it is not a firm conclusion.",
    "scenarios": "baseline (every error at its tolerance), vital errors cut to a tenth, "
                 "trivial errors cut to a tenth.",
    "Monte Carlo": "each error drawn uniformly in ±its tolerance (random signs), the same "
                   "draws in every scenario; the headline is the mean over draws of the "
                   "max / mean over W, with a 95 % interval from a paired bootstrap over "
                   "the draws.",
    "the seed's convention": "the seed paper's deterministic scenarios: every error at "
                             "+tolerance. On symmetric machines that vector can cancel; "
                             "then it gets a warning.",
}


def _ci(v, lo, hi) -> str:
    # round first, then add 0.0: no "-0.0"
    f = lambda x: "n/a" if x is None or not np.isfinite(x) else f"{round(x, 1) + 0.0:+.1f}"
    return f"{f(v)} % [{f(lo)}, {f(hi)}]"


def _num(x, unit="") -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.4g} {unit}".strip()


def tolerance_text(m, sigma) -> str:
    """The tolerances actually used, in mm and deg, grouped by value."""
    from collections import defaultdict
    parts = []
    for kind, word in (("length", "length"), ("angle", "angle")):
        groups = defaultdict(list)
        for n, k, v in zip(m.error_names, m.error_kinds, sigma):
            if k == kind:
                groups[round(tolerance_display(k, v)[0], 9)].append(n)
        if not groups:
            continue
        unit = "mm" if kind == "length" else "deg"
        # the exceptions first, by name, then the bulk as "the N other ..."
        items = sorted(groups.items(), key=lambda kv: len(kv[1]))
        for val, names in items:
            who = (f"all {len(names)} {word} errors" if len(items) == 1 else
                   ", ".join(names) if len(names) <= 3 else
                   f"{len(names)} other {word} errors")
            parts.append(f"{val:g} {unit} ({who})")
    return "; ".join(parts)


def headline_rows(c) -> list[dict]:
    """The headline table: Monte Carlo per ranking, improvements with their 95 % interval."""
    rows = []
    keys = (("dp_max", "dp_max_mm", "mm"), ("dp_mean", "dp_mean_mm", "mm"),
            ("dth_max", "dth_max_rad", "rad"), ("dth_mean", "dth_mean_rad", "rad"))
    heads = ("max |dp| over W", "mean |dp| over W", "max |dθ| over W", "mean |dθ| over W")
    for rk in ("variance", "seed"):
        r = c[rk]
        mc = r["monte_carlo"] or r["deterministic"]
        row = {"ranking": rk, "scenario": ("baseline (errors uniform in ±tolerance)"
                                           if r["monte_carlo"] else
                                           "baseline (every error at +tolerance)")}
        for h, (_, q, u) in zip(heads, keys):
            row[h] = _num(mc["baseline"][q], u)
        rows.append(row)
        for sc, label in (("vital_tenth", "vital errors cut to a tenth"),
                          ("trivial_tenth", "trivial errors cut to a tenth")):
            row = {"ranking": rk, "scenario": label}
            for h, (k, _, _) in zip(heads, keys):
                imp = r["improvement_pct"][sc][k]
                lo, hi = imp["ci95"] or (None, None)
                row[h] = _ci(imp["value"], lo, hi) if imp["ci95"] else _ci(imp["value"], None, None)
            rows.append(row)
    return rows


def deterministic_rows(c, rk) -> list[dict]:
    d = c[rk]["deterministic"]
    rows = [{"scenario": "baseline (every error at +tolerance)",
             "max |dp|": _num(d["baseline"]["dp_max_mm"], "mm"),
             "mean |dp|": _num(d["baseline"]["dp_mean_mm"], "mm"),
             "max |dθ|": _num(d["baseline"]["dth_max_rad"], "rad"),
             "mean |dθ|": _num(d["baseline"]["dth_mean_rad"], "rad")}]
    for sc, label in (("vital_tenth", "vital errors cut to a tenth"),
                      ("trivial_tenth", "trivial errors cut to a tenth")):
        imp = d["improvement_pct"][sc]
        f = lambda x: "n/a" if x is None else f"{round(x, 2) + 0.0:+.2f} %"
        rows.append({"scenario": label, "max |dp|": f(imp["dp_max"]),
                     "mean |dp|": f(imp["dp_mean"]), "max |dθ|": f(imp["dth_max"]),
                     "mean |dθ|": f(imp["dth_mean"])})
    return rows


def cancel_warnings(c) -> list[str]:
    """One sentence per output whose all-+tolerance baseline cancels (see study.CANCEL_FRACTION)."""
    from pkmerror.analysis.study import CANCEL_FRACTION
    out = []
    r = c["variance"]
    canc = r["deterministic"].get("baseline_cancels") or {}
    for key, q, u, word in (("dp", "dp_max_mm", "mm", "|dp|"), ("dth", "dth_max_rad", "rad", "|dθ|")):
        if canc.get(key):
            d = r["deterministic"]["baseline"][q]
            rms = r["monte_carlo"]["baseline_rms"][q]
            out.append(f"Warning: the seed's all-+tolerance baseline cancels on this machine for "
                       f"{word}: its max over W, {d:.3g} {u}, is below {CANCEL_FRACTION:g} x the "
                       f"Monte Carlo RMS of that max, {rms:.3g} {u}. Percentages relative to it "
                       f"describe one special error vector, not the machine; read the Monte "
                       f"Carlo headline instead.")
    return out


def headline_lines(study) -> list[str]:
    """The headline as plain text lines, for a terminal (no table drawing, any width): per
    ranking the vital errors, the Monte Carlo improvements with their interval, the ties,
    and the cancellation warnings."""
    from pkmerror.analysis.study import conclusions
    c = conclusions(study)
    out = []
    for rk in ("variance", "seed"):
        r = c[rk]
        out.append(f"{rk} ranking vital: {', '.join(r['vital'])}")
        out.append(f"{rk} ranking ties: {tie_text(c, rk)}")
        mode = "Monte Carlo" if r["monte_carlo"] else "deterministic (the seed's convention)"
        for sc, label in (("vital_tenth", "vital cut to a tenth"),
                          ("trivial_tenth", "trivial cut to a tenth")):
            imp = r["improvement_pct"][sc]
            cells = []
            for q, word in (("dp_max", "max |dp|"), ("dp_mean", "mean |dp|"),
                            ("dth_max", "max |dθ|"), ("dth_mean", "mean |dθ|")):
                lo, hi = imp[q]["ci95"] or (None, None)
                cells.append(f"{word} {_ci(imp[q]['value'], lo, hi)}")
            out.append(f"{rk} {label} ({mode}): " + "; ".join(cells))
    return out + cancel_warnings(c)


def tie_text(c, rk) -> str:
    t = c[rk]["ties"]
    if not t:
        return "none"
    return ", ".join(f"{x['error']} ({x['label']})" for x in t)


def error_rows(study) -> list[dict]:
    """The error dictionary: name, kind, tolerance (mm or deg), doc, labels and ties."""
    m = study.model
    sigma = study.options["sigma"]
    docs = getattr(m, "error_docs", ("",) * m.n_errors)
    rows = []
    for i, n in enumerate(m.error_names):
        tol, unit = tolerance_display(m.error_kinds[i], sigma[i])
        lab = lambda ds: (f"{str(ds['label'].values[i]) or 'neither'} (tie)" if _tie(ds, i)
                          else str(ds["label"].values[i]))
        rows.append({"error": n, "kind": m.error_kinds[i], "tolerance": f"{tol:g} {unit}",
                     "variance": lab(study.variance), "seed": lab(study.seed),
                     "doc": docs[i]})
    return rows


# --------------------------------------------------------------------------- the report
def write_report(study, out, command: str = "", progress=None, tmp: Path | None = None) -> Path:
    """Write figures (PNG), tables (CSV), datasets (netCDF), ``summary.md``,
    ``summary.json`` and ``report.html`` for ``out``.

    With ``tmp`` (a temporary folder from :func:`pkmerror.outputs.output_dir`) everything is
    written into ``tmp`` and the caller's context manager moves it into place. Without it,
    the report is written through ``output_dir(out)`` here.
    """
    out = Path(out)
    if tmp is not None:
        _write_files(study, Path(tmp), command, progress or (lambda msg: None))
        return out
    from pkmerror.outputs import output_dir
    with output_dir(out, command="analyze") as t:
        _write_files(study, t, command, progress or (lambda msg: None))
    return out


def _write_files(study, tmp: Path, command: str, say) -> None:
    import json

    import xarray as xr

    from pkmerror.analysis.study import conclusions
    fig, tab, dat = tmp / "figures", tmp / "tables", tmp / "data"
    for d in (fig, tab, dat):
        d.mkdir(mode=0o755)
    m = study.model
    docs = getattr(m, "error_docs", None)
    say("figures")
    figure_ssi(study.seed, fig / "fig4_ssi_panels.png")
    figure_variance(study.variance, fig / "variance_shares.png")
    figs = {}
    fixed = study.slice_info["fixed"]
    fx = ", ".join(f"{n} = {np.degrees(v):.1f} deg" if kd == "angle" else f"{n} = {v:.0f} mm"
                   for n, v, kd in list(zip(m.task_names, fixed, m.task_kinds))[2:])
    fx = f"{' - '.join(m.task_names[:2])} slice" + (f" at {fx}" if fx else "")
    for cls in ("variance", "seed"):
        limits = map_limits(study.maps[cls])      # one colour scale for Figures 5-7
        for k, sc in enumerate(("baseline", "trivial", "vital")):
            p = fig / f"fig{5 + k}_maps_{sc}_{cls}.png"
            figure_maps(study.maps[cls], study.slice_info, sc, p,
                        f"{m.name}: pose error, scenario '{sc}' ({cls} classification, the "
                        f"seed's all-+tolerance errors), {fx}; colour scales shared by the "
                        f"three scenarios", limits)
            figs[(cls, sc)] = p
        figure_histograms(study.accuracy[cls], fig / f"histograms_{cls}.png",
                          f"{m.name}: pose error over the whole sample ({cls} classification, "
                          f"all errors at +tolerance)")
        figure_comparison(study.accuracy[cls], fig / f"fig8_comparison_{cls}.png",
                          f"{m.name}: max and mean pose error, {cls} classification "
                          f"(the seed's convention)")
        if "mc" in study.accuracy[cls]:
            figure_monte_carlo(study.accuracy[cls], fig / f"monte_carlo_{cls}.png",
                               f"Monte Carlo ({cls} classification): errors uniform in "
                               f"±tolerance, {study.accuracy[cls].sizes['draw']} draws")
    figure_mechanism(m, study.assembly[("variance", "vital")], fig / "mechanism.png")
    say("tables and datasets")
    _write_csv(tab / "errors.csv", error_rows(study))
    _write_csv(tab / "seed_indices.csv", seed_rows(study.seed, docs))
    _write_csv(tab / "variance_shares.csv", variance_rows(study.variance, docs))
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
    from pkmerror.outputs import write_netcdf
    write_netcdf(J, dat / "emjm.nc")
    write_netcdf(study.seed, dat / "sensitivity_seed.nc")
    write_netcdf(study.variance, dat / "sensitivity_variance.nc")
    for cls in ("seed", "variance"):
        write_netcdf(study.accuracy[cls], dat / f"accuracy_{cls}.nc")
    study.assembly[("variance", "vital")].export(dat / "assembly_vital.glb")
    study.assembly[("variance", "trivial")].export(dat / "assembly_trivial.glb")
    say("report.html")
    c = conclusions(study)
    c["command"] = command
    _html(study, tmp, command, figs, c)
    (tmp / "summary.md").write_text(summary_markdown(study, command, c))
    (tmp / "summary.json").write_text(json.dumps(c, indent=1, allow_nan=False) + "\n")


def _glossary_html() -> str:
    return "<dl>" + "".join(f"<dt><b>{html.escape(k)}</b></dt><dd>{html.escape(v)}</dd>"
                            for k, v in GLOSSARY.items()) + "</dl>"


def _header_facts(study, c) -> dict:
    o = study.options
    m = study.model
    cls = (f"by baseline factor κ = {float(o['kappa']):g} (seed indices; variance shares top-"
           f"{o['top']} / bottom-{o['top']})" if o["kappa"] is not None
           else f"top-{o['top']} / bottom-{o['top']}")
    tp = c.get("tool_point") or {"name": "O'", "ee_axes_mm": [0.0, 0.0, 0.0]}
    ex = c.get("unreachable_poses") or {"count": 0, "of": o["n_samples"], "reasons": []}
    point = (f"dp at {tp['name']} (" + ", ".join(f"{v:g}" for v in tp["ee_axes_mm"])
             + ") mm, EE axes")
    reach = (f"{ex['of'] - ex['count']} of {ex['of']} sampled poses reachable"
             + (f", {ex['count']} excluded ({'; '.join(ex['reasons'])})" if ex["count"] else ""))
    return {"cls": cls, "tol": tolerance_text(m, o["sigma"]), "K": o["monte_carlo"],
            "point": point, "reach": reach}


def _html(study, tmp: Path, command: str, figs, c=None):
    """Write ``tmp/report.html``: sections 1-10, linking the figures in ``tmp/figures``."""
    from pkmerror.analysis.study import conclusions
    c = c or conclusions(study)
    fig = tmp / "figures"
    warn = [f'<p class="warn">{html.escape(w)}</p>' for w in cancel_warnings(c)]
    parts = (_html_head(study, c, command) + warn + _html_model(study, fig)
             + _html_accuracy(study, c, fig, figs, warn) + _html_tail(study, fig))
    (tmp / "report.html").write_text("\n".join(parts))


def _vital_text(ds, label: str) -> str:
    """The errors of a sensitivity dataset that carry ``label`` (vital, trivial), listed."""
    return ", ".join(str(e) for e, x in zip(ds["error"].values, ds["label"].values)
                     if x == label)


def _html_head(study, c, command: str) -> list:
    """The page head, the study's facts and section 1 (the headline)."""
    m = study.model
    o = study.options
    var, sd = study.variance, study.seed
    vit = _vital_text
    facts = _header_facts(study, c)
    mc_note = (f"Monte Carlo {o['monte_carlo']} draws: every error uniform in ±its tolerance "
               f"(random signs), the same draws in every scenario. Cells: the mean over the "
               f"draws of the max or mean over W; improvements 100 (1 − scenario/baseline) "
               f"with their 95 % interval [lo, hi] from a paired percentile bootstrap over the "
               f"draws." if o["monte_carlo"] else
               "No Monte Carlo draws were asked for (--monte-carlo 0): the headline falls "
               "back to the seed's deterministic scenarios, without an interval.")
    return [f"""<!doctype html><html><head><meta charset="utf-8">
<title>pkmerror report: {html.escape(m.name)}</title>
<style>body{{font-family:system-ui,sans-serif;max-width:1250px;margin:auto;padding:1em;color:#222}}
table{{border-collapse:collapse;font-size:12px;margin:0.5em 0}}td,th{{border:1px solid #ccc;padding:2px 6px}}
th{{background:#eee}}td.vital{{color:#c0392b;font-weight:bold}}td.trivial{{color:#2e86c1}}
img{{max-width:100%;border:1px solid #ddd;margin:4px 0}}code{{background:#f4f4f4;padding:1px 4px}}
.warn{{background:#fff3cd;border:1px solid #e0c060;padding:0.5em}}dd{{margin-bottom:0.3em}}
</style></head><body>
<h1>Accuracy study of <code>{html.escape(m.name)}</code></h1>
<p>{html.escape(m.title)}</p>
<p>Made by <code>{html.escape(command)}</code> on {time.strftime('%Y-%m-%d %H:%M:%S')},
pkmerror {__version__}. Workspace sample: {o['n_samples']} scrambled
Sobol poses of W (seed {o['seed']}); classification {html.escape(facts['cls'])};
tolerances used: {html.escape(facts['tol'])}; Monte Carlo {o['monte_carlo']} draws;
{html.escape(facts['point'])}; {html.escape(facts['reach'])}.
{m.n_errors} named errors ({m.error_kinds.count('angle')} angle, {m.error_kinds.count('length')}
length). Time: EMJM over the sample {study.timings.get('emjm', 0):.1f} s, whole study
{study.timings.get('total', 0):.1f} s. Terms are defined in section 9 (Definitions).</p>
<h2>1. Headline: what cutting the vital or trivial errors to a tenth buys</h2>
<p>{html.escape(mc_note)}</p>
{_html_table(headline_rows(c))}
<p>Vital (variance shares): {html.escape(vit(var, 'vital'))}.<br>Vital (seed indices):
{html.escape(vit(sd, 'vital'))}.<br>Ties, within 1 % of a cut (variance):
{html.escape(tie_text(c, 'variance'))}; (seed): {html.escape(tie_text(c, 'seed'))}.</p>"""]


def _html_model(study, fig: Path) -> list:
    """Sections 2-5 (error model check, errors, both rankings) and the heading of 6."""
    m = study.model
    var, sd = study.variance, study.seed
    vit = _vital_text
    val = study.validation
    parts = []
    parts.append("<h2>2. Error model check</h2>")
    if val:
        parts.append(f"""<p>EMJM against central differences of the exact nonlinear model at
{len(val['X'])} random poses: worst relative difference over the non-zero columns
<b>{val['worst_rel']:.2e}</b>; columns zero to rounding: {', '.join(n for n, z in
zip(val['names'], val['zero']) if z) or 'none'}. Second order: |nonlinear − linear| falls with
log-log slope {val['slope_position']:.3f} (position) and {val['slope_orientation']:.3f}
(orientation); 2 is expected. Condition number of J_x over the sample (dimensionless):
{np.nanmin(study.cond):.2f} to {np.nanmax(study.cond):.2f}.</p>""")
    else:
        parts.append("<p>Not run (--validate-poses 0).</p>")
    parts.append(f"""<h2>3. The errors</h2>
<p>Every named error of the model, its tolerance as used here, what it is physically (the
model file's <code>doc</code>), and its label under both rankings ("(tie)": within 1 % of a
classification cut).</p>
{_html_table(error_rows(study))}
<h2>4. Sensitivity: tolerance-weighted variance shares</h2>
<p>Each error's share of the mean squared pose error, with the tolerances above; invariant to
sign conventions (dimensionless; rounding-level shares print as 0). Vital:
{html.escape(vit(var, 'vital'))}.<br>Trivial: {html.escape(vit(var, 'trivial'))}.</p>
{img_tag(fig / 'variance_shares.png')}
{_html_table(variance_rows(var, getattr(m, 'error_docs', None))[:15])}
<h2>5. Sensitivity: the seed's indices</h2>
<p>LSI, GSI, VSI, SSI and ASI per panel (position / orientation error × angle / length
errors), all dimensionless. Vital: {html.escape(vit(sd, 'vital'))}.<br>Trivial:
{html.escape(vit(sd, 'trivial'))}.</p>
{img_tag(fig / 'fig4_ssi_panels.png')}
<h2>6. Accuracy design</h2>
<h3>Monte Carlo (the headline's data)</h3>""")
    return parts


def _html_accuracy(study, c, fig: Path, figs, warn: list) -> list:
    """Section 6 (after its heading): the Monte Carlo tables and the seed's scenarios."""
    acc_v = accuracy_rows(study.accuracy["variance"])
    acc_s = accuracy_rows(study.accuracy["seed"])
    keep = lambda rows: [r for r in rows if r["map"] in ("dp_norm", "dth_norm")]
    parts = []
    for cls in ("variance", "seed"):
        if (fig / f"monte_carlo_{cls}.png").exists():
            parts.append(f"<h4>{cls} classification</h4>"
                         f"{_html_table(mc_rows(study.accuracy[cls]))}"
                         f"{img_tag(fig / f'monte_carlo_{cls}.png')}")
    parts.append(f"""<h3>The seed's convention: every error at +tolerance</h3>
<p>The seed paper's deterministic scenarios: one error vector with every error at +its
tolerance. Kept for comparison with the paper; a warning appears when this vector cancels
(its max |dp| or |dθ| over W below half the Monte Carlo RMS of that max).</p>""")
    parts += warn
    parts.append(f"""<h4>Variance classification</h4>{_html_table(deterministic_rows(c, 'variance'))}
{_html_table(keep(acc_v))}
{img_tag(fig / 'fig8_comparison_variance.png')}
{img_tag(figs[('variance', 'baseline')])}{img_tag(figs[('variance', 'trivial')])}
{img_tag(figs[('variance', 'vital')])}{img_tag(fig / 'histograms_variance.png')}
<h4>Seed classification</h4>{_html_table(deterministic_rows(c, 'seed'))}{_html_table(keep(acc_s))}
{img_tag(fig / 'fig8_comparison_seed.png')}{img_tag(figs[('seed', 'vital')])}""")
    return parts


def _html_tail(study, fig: Path) -> list:
    """Sections 7-10: sign conventions, virtual assembly, definitions, files."""
    parts = []
    if study.convention:
        parts.append(f"""<h2>7. The seed index and sign conventions</h2>
<p>The same machine, two sign conventions: the model file's (mirror limbs' errors as mirror
images of their twins) and one where {', '.join(study.convention['flips'])} point along the
base axes. Each ranking's vital errors are cut to a tenth; the baseline is every error at
+tolerance in that convention.
Variance shares unchanged under the flip: {study.convention['variance_invariant']}.</p>
{_html_table(convention_rows(study.convention))}""")
    parts.append(f"""<h2>8. Virtual assembly at home</h2>
<p>The exact machine with only the trivial or only the vital errors (each at +its tolerance),
driven by the nominal actuator values of the home pose, solved by exact FK; the linear
prediction J·dg beside it. 3-D scenes: <code>data/assembly_vital.glb</code>,
<code>data/assembly_trivial.glb</code>.</p>
{_html_table(assembly_summary(study), "{:.5g}")}
{_html_table([r for r in assembly_rows(study) if r.get('point') != 'pose error'], "{:.4f}")}
{img_tag(fig / 'mechanism.png')}
<h2>9. Definitions</h2>
{_glossary_html()}
<p>The pkmerror documentation (docs/method.md, docs/glossary.md, docs/report.md) has the
equations and the meaning of every file and key.</p>
<h2>10. Files</h2><p><code>summary.md</code> and <code>summary.json</code> (the headline
numbers), tables in <code>tables/</code> (CSV; <code>errors.csv</code> is the error
dictionary), labelled datasets in <code>data/</code> (netCDF: emjm.nc, sensitivity_*.nc,
accuracy_*.nc), figures in <code>figures/</code>.</p></body></html>""")
    return parts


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


def summary_markdown(study, command: str = "", c=None) -> str:
    """The headline numbers of a study as Markdown (the README's "Results" section)."""
    from pkmerror.analysis.study import conclusions
    c = c or conclusions(study)
    o = study.options
    facts = _header_facts(study, c)
    lines = [f"Produced by `{command}`. Sample: {o['n_samples']} Sobol poses of W (seed "
             f"{o['seed']}). Classification: {facts['cls']}. Tolerances: {facts['tol']}. "
             f"Monte Carlo: {o['monte_carlo']} draws. Point: {facts['point']}. Reach: "
             f"{facts['reach']}.", ""]
    if o["monte_carlo"]:
        lines += ["**Headline (Monte Carlo).** Every error uniform in ±its tolerance, random "
                  "signs, the same draws in every scenario. Baseline cells: the mean over the "
                  "draws of the max or mean over W; improvement cells: 100 (1 − scenario / "
                  "baseline) with its 95 % interval [lo, hi] (paired percentile bootstrap over "
                  "the draws).", ""]
    else:
        lines += ["**Headline (deterministic: no Monte Carlo draws).** The seed's "
                  "all-+tolerance scenarios, without an interval.", ""]
    lines += [_md_table(headline_rows(c)), ""]
    for rk, title in (("variance", "Variance shares (sign-invariant, tolerance-weighted)"),
                      ("seed", "The seed's indices (SSI)")):
        r = c[rk]
        lines += [f"**{title}.** Vital: {', '.join(r['vital'])}. Trivial: "
                  f"{', '.join(r['trivial'])}. Ties (within 1 % of a cut): {tie_text(c, rk)}.",
                  ""]
    warn = cancel_warnings(c)
    lines += ["**The seed's convention** (deterministic: every error at +tolerance, "
              "improvements against that baseline):", ""]
    lines += [f"> {w}" for w in warn] + ([""] if warn else [])
    rows = [{"ranking": rk, **r} for rk in ("variance", "seed") for r in deterministic_rows(c, rk)]
    lines += [_md_table(rows), ""]
    val = study.validation
    if val:
        lines += [f"**EMJM check.** Against central differences of the exact model at "
                  f"{len(val['X'])} random poses: worst relative difference "
                  f"{val['worst_rel']:.1e}; second-order slopes {val['slope_position']:.3f} "
                  f"(position), {val['slope_orientation']:.3f} (orientation). Zero columns: "
                  f"{', '.join(n for n, z in zip(val['names'], val['zero']) if z) or 'none'}.", ""]
    lines += ["**Virtual assembly at home** (exact FK of the machine with only those errors, "
              "each at +its tolerance, nominal actuator values; linear prediction beside):", "",
              _md_table(assembly_summary(study), "{:.4g}"), ""]
    conv = study.convention
    if conv:
        rows = []
        for cv in ("model", "flipped"):
            for method in ("seed", "variance"):
                imp = conv[cv][method]["improvement"]
                rows.append({"sign convention": "model file" if cv == "model"
                             else "flipped: " + ", ".join(conv["flips"]),
                             "ranking": method,
                             "vital-tenth: |dp| max / mean": f"{imp['dp_norm_max']:.1f} / {imp['dp_norm_mean']:.1f} %",
                             "|dθ| max / mean": f"{imp['dth_norm_max']:.1f} / {imp['dth_norm_mean']:.1f} %"})
        lines += ["**Sign conventions** (the seed's convention). The same machine with the "
                  f"positive direction of {', '.join(conv['flips'])} reversed (base axes "
                  f"instead of mirror images); each ranking's vital errors cut to a tenth, "
                  f"against that convention's own all-+tolerance baseline. Variance shares "
                  f"unchanged: {conv['variance_invariant']}.", "", _md_table(rows), ""]
    lines += ["Terms: " + "; ".join(f"**{k}**: {GLOSSARY[k].rstrip('.')}" for k in
                                    ("W", "vital / trivial", "tie", "Monte Carlo",
                                     "the seed's convention")), ""]
    return "\n".join(lines)
