"""The files of ``pkmerror calibrate --out DIR``: tables, figures and the self-contained
``report.html`` (images embedded, as ``analyze``'s report is).

The report shows the fit and its consistency test, the residuals per measurement before
and after with the outliers marked, their normal QQ plot, the identifiability table and the
correlation of the identified combinations, the validation (or cross-validation) and the
datum or gauge statement. Every axis states its unit.
"""
from __future__ import annotations

import csv
import html
import json
from pathlib import Path

import numpy as np

from pkmerror.calibration.checks import CHI2_LIMIT, OUTLIER_FRACTION, position_norms
from pkmerror.outputs import write_csv, write_netcdf

__all__ = ["write_report", "combination_correlation"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    _plt().close(fig)


def combination_correlation(cal):
    """Correlation matrix (c, c) of the identified combinations (posterior), and labels."""
    cov = cal.covariance
    params = list(cov["param"].values)
    A = np.zeros((len(cal.combinations), len(params)))
    for i, combo in enumerate(cal.combinations):
        for nm, c in combo.items():
            A[i, params.index(nm)] = c
    C = A @ cov.values @ A.T
    sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
    labels = [next(iter(c)) + (" + ..." if len(c) > 1 else "") for c in cal.combinations]
    return C / np.outer(sd, sd), labels


def _fig_residuals(cal, rows, nb, na, tmp):
    plt = _plt()
    what = "|dp|" if cal.points is None else "max target |dp|"
    out = np.array([o["index"] for o in cal.outliers], dtype=int)
    fig, ax = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    ax[0].plot(rows, nb, "o-", color="tab:red", ms=3)
    ax[0].set_ylabel(f"{what} before (mm)")
    ax[1].plot(rows, na * 1000, "o-", color="tab:blue", ms=3, label="after")
    if out.size:
        ax[1].plot(rows[out], na[out] * 1000, "x", color="k", ms=9, mew=2,
                   label="outlier (> 4 sigma)")
        for i in out:
            ax[1].annotate(f"row {rows[i]}", (rows[i], na[i] * 1000), fontsize=8,
                           xytext=(4, 4), textcoords="offset points")
        ax[1].set_yscale("log")
        ax[1].legend(fontsize=8)
    ax[1].set_ylabel(f"{what} after (µm)")
    ax[1].set_xlabel("file row (1)")
    _save(fig, tmp / "residual_per_measurement.png")
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    ax[0].hist(nb, bins=20, color="tab:red")
    ax[0].set_xlabel(f"{what} before (mm)")
    ax[0].set_ylabel("measurements (1)")
    ax[1].hist(na * 1000, bins=20, color="tab:blue")
    ax[1].set_xlabel(f"{what} after (µm)")
    ax[1].set_ylabel("measurements (1)")
    _save(fig, tmp / "residual_histogram.png")


def _fig_qq(cal, tmp):
    """Normal QQ plot of the whitened residual components (sigma), before and after."""
    from scipy import stats
    plt = _plt()
    sp, sr = cal.info["sigma_mm"], cal.info["sigma_rad"]
    comps = list(cal.residuals["component"].values)
    w = np.array([1 / sr if c.startswith("dth") else 1 / sp for c in comps])
    out = np.zeros(cal.residuals["after"].shape[0], bool)
    out[[o["index"] for o in cal.outliers]] = True
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.8))
    for a, key, col in ((ax[0], "before", "tab:red"), (ax[1], "after", "tab:blue")):
        r = cal.residuals[key].values * w
        for sel, c, lab in ((~out, col, "inliers"), (out, "k", "outliers")):
            v = np.sort(r[sel].reshape(-1))
            if v.size == 0:
                continue
            qn = stats.norm.ppf((np.arange(1, v.size + 1) - 0.5) / v.size)
            a.plot(qn, v, ".", ms=3, color=c, label=lab)
        lim = 4
        a.plot([-lim, lim], [-lim, lim], "--", color="gray", lw=1, label="N(0, 1)")
        a.set_xlabel("normal quantile (sigma)")
        a.set_ylabel(f"whitened residual {key} (sigma)")
        a.legend(fontsize=8)
        if key == "after":
            a.set_ylim(-8, 8)
    _save(fig, tmp / "residual_qq.png")


def _fig_pose(cal, data, na, tmp):
    from pkmerror.calibration import identification as C
    from pkmerror.core import kinematics as kin
    plt = _plt()
    m = cal.model
    what = "|dp|" if cal.points is None else "max target |dp|"
    X = C.task_coordinates(m, kin.solve_fk(m, data["q"]).T_ee)
    fig, ax = plt.subplots(1, len(m.task_names), figsize=(2.6 * len(m.task_names), 3),
                           sharey=True, squeeze=False)
    for j, a in enumerate(ax[0]):
        ang = m.task_kinds[j] == "angle"
        a.plot(np.degrees(X[:, j]) if ang else X[:, j], na * 1000, "o", ms=3,
               color="tab:blue")
        a.set_xlabel(f"{m.task_names[j]} ({'deg' if ang else 'mm'})")
    ax[0][0].set_ylabel(f"{what} after (µm)")
    _save(fig, tmp / "residual_vs_pose.png")


def _fig_correlation(cal, tmp):
    plt = _plt()
    R, labels = combination_correlation(cal)
    if len(labels) == 0:
        return False
    fig, ax = plt.subplots(figsize=(7, 6))
    im = ax.imshow(R, vmin=-1, vmax=1, cmap="RdBu_r")
    if len(labels) <= 60:
        ax.set_yticks(range(len(labels)))
        ax.set_yticklabels(labels, fontsize=5)
    ax.set_xlabel("identified combination (index, 1)")
    fig.colorbar(im, ax=ax, label="posterior correlation (1)")
    _save(fig, tmp / "combination_correlation.png")
    return True


def _fig_validation(val, tmp):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.5))
    eb = np.asarray(val["errors_before"]).max(1)
    ea = np.asarray(val["errors_after"]).max(1)
    ax.semilogy(np.arange(len(eb)), eb, "o", ms=3, color="tab:red", label="before")
    ax.semilogy(np.arange(len(ea)), ea, "o", ms=3, color="tab:blue", label="after")
    ax.set_xlabel("validation measurement (index, 1)")
    ax.set_ylabel("position error (mm)")
    ax.legend(fontsize=8)
    _save(fig, tmp / "validation.png")


# --------------------------------------------------------------------------- tables
def _f(kind):
    return (np.degrees, "deg") if kind == "angle" else ((lambda x: x), "mm")


def _write_tables(cal, data, tmp, nb, na):
    idn = cal.identifiability
    lines = ["error,kind,value,unit,posterior_std,prior_std,status"]
    for i, n in enumerate(idn["error"].values):
        k = str(idn["kind"].values[i])
        f, u = _f(k)
        lines.append(f"{n},{k},{f(idn['value'].values[i]):.9g},{u},"
                     f"{f(idn['posterior_std'].values[i]):.6g},"
                     f"{f(idn['prior_std'].values[i]):.6g},{idn['status'].values[i]}")
    _write_lines(tmp / "errors.csv", lines)
    lines = ["error,status,posterior_over_prior_std,combination"]
    for i, n in enumerate(idn["error"].values):
        combo = str(idn["combination"].values[i]).replace('"', "'")
        lines.append(f"{n},{idn['status'].values[i]},{idn['std_ratio'].values[i]:.4g},"
                     f"\"{combo}\"")
    _write_lines(tmp / "identifiability.csv", lines)
    b, a = cal.residuals["before"].values, cal.residuals["after"].values
    z, wt = cal.residuals["z"].values, cal.residuals["weight"].values
    out = {o["index"] for o in cal.outliers}
    comps = list(cal.residuals["component"].values)
    lines = ["row," + ",".join(f"before.{c}" for c in comps) + "," +
             ",".join(f"after.{c}" for c in comps) +
             ",before_norm_mm,after_norm_mm,normalized_sigma,weight,outlier"]
    for r in range(len(a)):
        lines.append(",".join([str(int(data["rows"][r]))] + [f"{v:.6g}" for v in b[r]] +
                              [f"{v:.6g}" for v in a[r]] +
                              [f"{nb[r]:.6g}", f"{na[r]:.6g}", f"{z[r]:.4g}", f"{wt[r]:.4g}",
                               "yes" if r in out else "no"]))
    _write_lines(tmp / "residuals.csv", lines)
    (tmp / "fit.json").write_text(json.dumps(dict(
        fit=cal.fit, outliers=[dict(o, row=int(data["rows"][o["index"]]))
                               for o in cal.outliers],
        warnings=cal.warnings, frame=cal.frame_statement), indent=1, default=float) + "\n")


def _write_validation(val, tmp):
    lines = ["row,repeats,ap_before_mm,ap_after_mm,rp_mm"]
    for p in val.get("poses", []):
        rp = "" if np.isnan(p["rp"]) else f"{p['rp']:.6g}"
        lines.append(f"{p.get('file_row', p['row'])},{p['repeats']},{p['ap_before']:.6g},"
                     f"{p['ap_after']:.6g},{rp}")
    _write_lines(tmp / "validation.csv", lines)


def _write_lines(path: Path, lines: list[str]) -> None:
    """CSV text lines written through outputs.write_csv (formula-like cells prefixed)."""
    rows = list(csv.reader(lines))
    write_csv(path, rows[1:], header=rows[0])


def write_report(cal, data, tmp: Path, command: str, validation=None) -> None:
    """Every file of the calibrate output folder ``tmp`` (see docs/calibration.md)."""
    # cal.save's two files, the netCDF built in memory (a full disk never reaches HDF5)
    write_netcdf(cal.to_dataset(), tmp / "calibration.nc")
    (tmp / "calibration.toml").write_text(cal.errors_toml())
    nb = position_norms(cal.residuals["before"].values, cal.points)
    na = position_norms(cal.residuals["after"].values, cal.points)
    _write_tables(cal, data, tmp, nb, na)
    _fig_residuals(cal, np.asarray(data["rows"]), nb, na, tmp)
    _fig_qq(cal, tmp)
    _fig_pose(cal, data, na, tmp)
    figs = ["residual_per_measurement.png", "residual_qq.png", "residual_histogram.png",
            "residual_vs_pose.png"]
    corr = _fig_correlation(cal, tmp)
    if validation is not None:
        _fig_validation(validation, tmp)
        if "poses" in validation:
            _write_validation(validation, tmp)
    (tmp / "report.html").write_text(_page(cal, data, tmp, command, validation, nb, na,
                                           figs, corr))


# --------------------------------------------------------------------------- the page
_STYLE = ("body{font-family:sans-serif;max-width:70em;margin:2em auto}"
          "td,th{padding:2px 8px;border-bottom:1px solid #ddd;font-size:90%}"
          ".fail{color:#b00;font-weight:bold}.ok{color:#070}")


def _fit_html(cal):
    f = cal.fit
    verdict = ('<p class="ok">The fit passes the consistency test.</p>' if f.get("passed")
               else f'<p class="fail">The fit FAILS the consistency test: '
                    f'{html.escape(str(f.get("diagnosis", "")))} (written because '
                    f'--accept-poor-fit was given).</p>')
    rows = [("loss", f.get("loss"), f"Huber constant {f.get('huber_threshold', 0):.3g} on the "
             f"whitened row norm" if f.get("loss") == "huber" else "least squares"),
            ("chi2/dof of the inliers", f"{f.get('chi2_dof', np.nan):.3g}",
             f"fails above {CHI2_LIMIT:g}; dof {f.get('dof', np.nan):.4g}"),
            ("p-value", f"{f.get('p_value', np.nan):.3g}", "chi-square of the inliers"),
            ("position rms before / after (mm)", f"{f.get('rms_before', np.nan):.4g} / "
             f"{f.get('rms_after', np.nan):.4g}", "all rows"),
            ("position rms of the inliers before / after (mm)",
             f"{f.get('rms_before_inliers', np.nan):.4g} / "
             f"{f.get('rms_after_inliers', np.nan):.4g}", "fails when after > before"),
            ("outliers", f"{f.get('n_outliers', 0)} ({f.get('outlier_fraction', 0):.1%})",
             f"rows beyond 4 sigma; fails above {OUTLIER_FRACTION:.0%}"),
            ("condition number", f"{f.get('condition_number', np.nan):.3g}",
             "of the scaled identification Jacobian, over its rank")]
    body = "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(str(b))}</td>"
                   f"<td>{html.escape(c)}</td></tr>" for a, b, c in rows)
    return verdict + f"<table><tr><th>quantity</th><th>value</th><th>note</th></tr>{body}</table>"


def _outliers_html(cal, data):
    if not cal.outliers:
        return "<p>No outliers: every row's normalized residual is below 4 sigma.</p>"
    body = "".join(f"<tr><td>{int(data['rows'][o['index']])}</td><td>{o['z']:.3g}</td>"
                   f"<td>{o['residual_mm']:.4g}</td></tr>" for o in cal.outliers)
    return ("<table><tr><th>file row</th><th>normalized residual (sigma)</th>"
            f"<th>position residual (mm)</th></tr>{body}</table>")


def _ident_html(cal):
    idn = cal.identifiability
    rows = []
    for i, n in enumerate(idn["error"].values):
        f, u = _f(str(idn["kind"].values[i]))
        rows.append(f"<tr><td>{html.escape(str(n))}</td><td>{f(idn['value'].values[i]):.5g} "
                    f"{u}</td><td>{f(idn['posterior_std'].values[i]):.3g} {u}</td>"
                    f"<td>{idn['std_ratio'].values[i]:.3f}</td><td>{idn['status'].values[i]}"
                    f"</td><td>{html.escape(str(idn['combination'].values[i]))}</td></tr>")
    return ("<table><tr><th>error</th><th>value</th><th>posterior std</th><th>posterior / "
            "prior std</th><th>status</th><th>combinations</th></tr>" + "".join(rows) +
            "</table>")


def _validation_html(val, tmp):
    from pkmerror.analysis.report import img_tag
    if val is None:
        return ("<p>No validation: give --validate FILE.csv (poses not used in the fit) "
                "or --cv K.</p>")
    head = (f"k-fold cross-validation, k = {val['k']}" if "k" in val else
            f"{val['n']} validation measurements")
    rows = "".join(f"<tr><td>{w}</td><td>{val['before'][s]:.4g}</td><td>"
                   f"{val['after'][s]:.4g}</td></tr>"
                   for s, w in (("rms", "rms"), ("max", "max"), ("p95", "95th percentile")))
    out = (f"<p>{head}; position error (mm) of the predicted against the measured:</p>"
           f"<table><tr><th></th><th>before (mm)</th><th>after (mm)</th></tr>{rows}</table>")
    if "poses" in val:
        rp = val["repeatability"]
        out += (f"<p>ISO 9283-style pose accuracy AP (distance from the barycentre of the "
                f"measured positions to the predicted one), largest over the validation "
                f"poses: before {val['ap_before_max']:.4g} mm, after "
                f"{val['ap_after_max']:.4g} mm. Repeatability RP: "
                f"{'no pose is repeated' if np.isnan(rp) else f'{rp:.4g} mm (largest)'}; per "
                f"pose in validation.csv.</p>")
    return out + img_tag(tmp / "validation.png")


def _page(cal, data, tmp, command, val, nb, na, figs, corr):
    from pkmerror.analysis.report import img_tag
    m, idn = cal.model, cal.identifiability
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in cal.warnings)
    return f"""<!doctype html><html><head><meta charset="utf-8">
<title>{html.escape(m.name)}: calibration</title><style>{_STYLE}</style></head><body>
<h1>{html.escape(m.name)}: calibration</h1>
<p>Command: <code>{html.escape(command)}</code></p>
<p>{len(na)} measurements ({html.escape(str(cal.info['measurement']))}, frame
{html.escape(str(cal.info['frame']))}, noise {cal.info['sigma_mm']} mm /
{cal.info['sigma_rad']} rad), {cal.info['iterations']} Gauss-Newton iterations
({'converged' if cal.info['converged'] else 'NOT converged'}). Identifiable rank
{idn.attrs['rank']} of {idn.attrs['n_parameters']} parameters.</p>
<h2>Consistency of the fit</h2>{_fit_html(cal)}
{f'<ul>{warn}</ul>' if warn else ''}
<h2>Frame</h2><p>{html.escape(cal.frame_statement)}</p>
<p>Registration (instrument &lt;- base, mm):</p>
<pre>{html.escape(np.array2string(cal.registration, precision=6, suppress_small=True))}</pre>
<h2>Residuals</h2>{_outliers_html(cal, data)}
{''.join(img_tag(tmp / f) for f in figs)}
<h2>Validation</h2>{_validation_html(val, tmp)}
<h2>Identified errors and identifiability</h2>{_ident_html(cal)}
<h2>Correlation of the identified combinations</h2>
{img_tag(tmp / "combination_correlation.png") if corr else '<p>none</p>'}
<p>Files: calibration.nc (everything, netCDF), calibration.toml (errors, mm and deg; use
with <code>pkmerror ik {html.escape(m.name)} --pose ... --calibration DIR</code>),
errors.csv, identifiability.csv, residuals.csv, fit.json
{', validation.csv' if val is not None and 'poses' in val else ''}.</p></body></html>
"""
