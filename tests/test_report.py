"""The report (report.write_report): a self-contained report.html, figures, CSV tables,
netCDF datasets and 3-D scenes of one small pkmt5 study; written atomically."""
from __future__ import annotations

import base64
import csv
import html
import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

import pkmerror
from pkmerror.analysis import report
from pkmerror.analysis.assembly import AssemblyResult
from pkmerror.outputs import output_dir
from pkmerror.analysis.study import run_study

xr = pytest.importorskip("xarray")
trimesh = pytest.importorskip("trimesh")

COMMAND = "pkmerror analyze pkmt5 --out out --samples 32 --monte-carlo 10 --validate-poses 2"
CLASSES = ("seed", "variance")
FIGURES = (["fig4_ssi_panels.png", "variance_shares.png", "mechanism.png"]
           + [f"fig{5 + k}_maps_{sc}_{c}.png" for c in CLASSES
              for k, sc in enumerate(("baseline", "trivial", "vital"))]
           + [f"{f}_{c}.png" for c in CLASSES
              for f in ("fig8_comparison", "histograms", "monte_carlo")])
TABLES = ["errors.csv", "seed_indices.csv", "variance_shares.csv", "accuracy_seed.csv",
          "accuracy_variance.csv", "monte_carlo_seed.csv", "monte_carlo_variance.csv",
          "assembly.csv", "validation.csv", "sign_conventions.csv"]
DATA = ["emjm.nc", "sensitivity_seed.nc", "sensitivity_variance.nc", "accuracy_seed.nc",
        "accuracy_variance.nc"]
SCENES = ["assembly_vital.glb", "assembly_trivial.glb"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# a valid 1 x 1 PNG, for the stubbed figures of the failure tests
TINY_PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk"
                            "YPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==")


@pytest.fixture(scope="module")
def st(pkmt5):
    return run_study(pkmt5, n_samples=32, monte_carlo=10, validate_poses=2, grid=(9, 7))


FIGURE_FUNCTIONS = ("figure_ssi", "figure_variance", "figure_maps", "figure_histograms",
                    "figure_comparison", "figure_monte_carlo", "figure_mechanism")


def _stubbed_png(path):
    """Figures of the seed classification repeat those of the variance one with other data:
    they are rendered as a 1 x 1 PNG, to halve the matplotlib time of the test."""
    return path.name.endswith("_seed.png")


@pytest.fixture(scope="module")
def written(st, tmp_path_factory):
    """One report, every figure function rendered for real at least once (all figures of
    the variance classification, and fig4); every content test reads it."""
    mp = pytest.MonkeyPatch()
    real_save = report._save
    labels, map_calls = {}, []

    def save(fig, path, *a, **kw):
        # every axis of every real figure, with its labels (colour bars are axes too)
        labels[Path(path).name] = [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]
        return real_save(fig, path, *a, **kw)
    mp.setattr(report, "_save", save)
    real_maps = report.figure_maps

    def maps(ds, info, scenario, path, title, limits=None):
        map_calls.append((path.name, scenario, limits))
        return real_maps(ds, info, scenario, path, title, limits)
    mp.setattr(report, "figure_maps", maps)
    for name in FIGURE_FUNCTIONS:
        real = getattr(report, name)

        def fig(*args, _real=real, **kwargs):
            path = next(a for a in args if isinstance(a, Path) and a.suffix == ".png")
            if _stubbed_png(path):
                path.write_bytes(TINY_PNG)
            else:
                _real(*args, **kwargs)
        mp.setattr(report, name, fig)
    try:
        parent = tmp_path_factory.mktemp("report")
        said = []
        out = report.write_report(st, parent / "out", command=COMMAND, progress=said.append)
    finally:
        mp.undo()
    return parent, out, said, labels, map_calls


def png_size(data: bytes):
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- the real report
def test_all_files_are_written_and_nothing_else_is_left(written):
    parent, out, said, *_ = written
    assert out == parent / "out" and out.is_dir()
    # the temporary folder was moved into place: no hidden .out.tmp-* / .out.old-* left
    assert sorted(p.name for p in parent.iterdir()) == ["out"]
    for name in ("report.html", "summary.md", "summary.json"):
        assert (out / name).is_file(), name
    # folders readable by everyone (the issue: they were 0700)
    for d in (out, out / "figures", out / "tables", out / "data"):
        assert d.stat().st_mode & 0o777 == 0o755, (d, oct(d.stat().st_mode))
    for sub, names in (("figures", FIGURES), ("tables", TABLES), ("data", DATA + SCENES)):
        present = {p.name for p in (out / sub).iterdir()}
        assert set(names) <= present, set(names) - present
        for n in names:
            assert (out / sub / n).stat().st_size > 0, n
    assert said and said[-1] == "report.html"


def test_figures_are_real_pngs(written):
    out = written[1]
    real = [n for n in FIGURES if not _stubbed_png(Path(n))]
    assert len(real) == 9
    for name in FIGURES:
        w, h = png_size((out / "figures" / name).read_bytes())
        if name in real:
            assert w >= 600 and h >= 300, (name, w, h)
    # seed Figure 4: four panels side by side and stacked, wider than tall
    w, h = png_size((out / "figures" / "fig4_ssi_panels.png").read_bytes())
    assert w > h


def test_html_is_self_contained(written, st):
    out = written[1]
    text = (out / "report.html").read_text()
    assert text.lstrip().lower().startswith("<!doctype html>")
    assert text.rstrip().endswith("</html>")
    assert COMMAND in text
    # nothing to fetch: no URL, no external script, style sheet or frame
    assert not re.search(r"https?://", text)
    assert not re.search(r"<(script|link|iframe)\b", text, re.I)
    srcs = re.findall(r'<img src="([^"]*)"', text)
    assert len(srcs) >= 10
    figs = {(out / "figures" / n).read_bytes(): n for n in FIGURES}
    embedded = set()
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        data = base64.b64decode(s.split(",", 1)[1], validate=True)
        # each embedded image is byte for byte one of the written figures
        assert data in figs
        embedded.add(figs[data])
    assert {"fig4_ssi_panels.png", "variance_shares.png", "fig8_comparison_variance.png",
            "fig5_maps_baseline_variance.png", "fig6_maps_trivial_variance.png",
            "fig7_maps_vital_variance.png", "histograms_variance.png",
            "monte_carlo_variance.png", "mechanism.png"} <= embedded
    # ... and the seed classification's Figure 8, vital map and Monte Carlo (stubbed here)
    assert sum(s.endswith(base64.b64encode(TINY_PNG).decode()) for s in srcs) == 3


def test_html_states_the_results(written, st, pkmt5):
    out = written[1]
    text = (out / "report.html").read_text()
    for ds in (st.seed, st.variance):
        for e, l in zip(ds["error"].values, ds["label"].values):
            if l == "vital":
                assert str(e) in text
    assert f"{pkmt5.n_errors} named errors" in text
    assert f"{st.validation['worst_rel']:.2e}" in text
    assert "Variance shares unchanged under the flip: True" in text
    a = st.assembly[("variance", "vital")]
    assert f"{a.position_error:.5g}" in text


def test_csv_tables_match_the_study(written, st, pkmt5):
    out = written[1]
    tab = out / "tables"
    seed = read_csv(tab / "seed_indices.csv")
    assert [r["error"] for r in seed] == list(pkmt5.error_names)
    assert [r["label"] for r in seed] == [str(x) for x in st.seed["label"].values]
    ssi = st.seed["SSI"].sel(panel="position/length", error="L2.link2.len")
    row = next(r for r in seed if r["error"] == "L2.link2.len")
    assert float(row["SSI position/length"]) == pytest.approx(float(ssi), rel=1e-12)

    var = read_csv(tab / "variance_shares.csv")
    scores = [float(r["rank_score"]) for r in var]
    assert sorted(r["error"] for r in var) == sorted(pkmt5.error_names)
    assert scores == sorted(scores, reverse=True)
    assert {r["error"] for r in var[:10]} == {r["error"] for r in var if r["label"] == "vital"}

    for cls in CLASSES:
        acc = read_csv(tab / f"accuracy_{cls}.csv")
        assert len(acc) == 3 * 8
        for r in acc:
            want = float(st.accuracy[cls]["improvement"].sel(scenario=r["scenario"],
                                                             map=r["map"], stat="mean"))
            got = float(r["improvement_mean_%"])
            assert (np.isnan(want) and np.isnan(got)) or got == pytest.approx(want, rel=1e-12)
        mc = read_csv(tab / f"monte_carlo_{cls}.csv")
        assert len(mc) == 3 * 4

    asm = read_csv(tab / "assembly.csv")
    points = {(r["classification"], r["errors"], r["point"]) for r in asm}
    for cls in CLASSES:
        for which in ("trivial", "vital"):
            for p in ("O'", "tool_tip", "C2'", "pose error"):
                assert (cls, f"{which} only", p) in points
    r = next(r for r in asm if r["classification"] == "variance" and r["errors"] == "vital only"
             and r["point"] == "pose error")
    assert float(r["position_mm"]) == pytest.approx(st.assembly[("variance", "vital")].position_error)

    assert len(read_csv(tab / "validation.csv")) == pkmt5.n_errors
    conv = read_csv(tab / "sign_conventions.csv")
    assert len(conv) == 4 and {r["ranking"] for r in conv} == {"seed", "variance"}


def test_netcdf_datasets_read_back(written, st, pkmt5):
    out = written[1]
    for name in DATA:
        with xr.open_dataset(out / "data" / name, engine="h5netcdf") as ds:
            assert list(ds["error"].values) == list(pkmt5.error_names), name
            ds.load()
        if name == "emjm.nc":
            np.testing.assert_array_equal(ds["J"].values, st.J)
            np.testing.assert_array_equal(ds["X"].values, st.X)
            assert ds.attrs["command"] == COMMAND
            assert list(ds["component"].values) == ["dp_x", "dp_y", "dp_z",
                                                    "dth_x", "dth_y", "dth_z"]
        if name == "accuracy_variance.nc":
            np.testing.assert_allclose(ds["improvement"].values,
                                       st.accuracy["variance"]["improvement"].values)
            assert list(ds["label"].values) == list(st.variance["label"].values)


def test_scenes_load_with_trimesh(written, st):
    out = written[1]
    for name, key in (("assembly_vital.glb", "vital"), ("assembly_trivial.glb", "trivial")):
        scene = trimesh.load(str(out / "data" / name))
        names = set(scene.geometry)
        assert any(n.startswith("nominal_") for n in names)
        assert any(not n.startswith("nominal_") for n in names)
        a = st.assembly[("variance", key)]
        lo, hi = scene.bounds
        assert np.all(a.T_actual[:3, 3] >= lo) and np.all(a.T_actual[:3, 3] <= hi)




# --------------------------------------------------------------------------- stands alone
def test_summary_json_keys_and_values(written, st, pkmt5):
    out = written[1]
    c = json.loads((out / "summary.json").read_text())
    assert c["model"] == "pkmt5" and c["command"] == COMMAND
    assert set(c["tolerances"]) == set(pkmt5.error_names)
    for n, k in zip(pkmt5.error_names, pkmt5.error_kinds):
        assert c["tolerances"][n] == pytest.approx(0.1 if k == "length" else np.radians(0.1))
    for rk, ds in (("variance", st.variance), ("seed", st.seed)):
        r = c[rk]
        lab = dict(zip(map(str, ds["error"].values), map(str, ds["label"].values)))
        assert r["vital"] == [e for e in pkmt5.error_names if lab[e] == "vital"]
        assert r["trivial"] == [e for e in pkmt5.error_names if lab[e] == "trivial"]
        tie = {str(e) for e, t in zip(ds["error"].values, ds["tie"].values) if t}
        assert {t["error"] for t in r["ties"]} == tie
        for mode in ("monte_carlo", "deterministic"):
            for sc in ("baseline", "vital_tenth", "trivial_tenth"):
                assert set(r[mode][sc]) >= {"dp_max_mm", "dp_mean_mm", "dth_max_rad",
                                            "dth_mean_rad"}
        acc = st.accuracy[rk]
        assert r["deterministic"]["baseline"]["dp_max_mm"] == pytest.approx(
            float(acc["summary"].sel(scenario="baseline", map="dp_norm", stat="max")))
        # the Monte Carlo numbers are the mean over the draws of the workspace max / mean
        mc = acc["mc"].sel(scenario="vital", quantity="dth_norm_mean").values
        assert r["monte_carlo"]["vital_tenth"]["dth_mean_rad"] == pytest.approx(mc.mean())
        for sc in ("vital_tenth", "trivial_tenth"):
            for q in ("dp_max", "dp_mean", "dth_max", "dth_mean"):
                imp = r["improvement_pct"][sc][q]
                lo, hi = imp["ci95"]
                assert lo <= imp["value"] <= hi
                base = r["monte_carlo"]["baseline"][f"{q}_{'mm' if q[1] == 'p' else 'rad'}"]
                new = r["monte_carlo"][sc][f"{q}_{'mm' if q[1] == 'p' else 'rad'}"]
                assert imp["value"] == pytest.approx(100 * (1 - new / base))
    v = c["emjm_check"]
    assert v["worst_rel"] == pytest.approx(st.validation["worst_rel"])
    assert set(v) >= {"worst_rel", "slope_position", "slope_orientation"}


def test_report_stands_alone(written, st, pkmt5):
    out = written[1]
    text = (out / "report.html").read_text()
    md = (out / "summary.md").read_text()
    for t in (text, md):
        # nothing cites a file the user does not have
        assert "shared/" not in t and "method.md 2" not in t and "pkmt5.md" not in t
    # the headline (first table) is the Monte Carlo result with its interval
    first = text.split("<table>", 1)[1].split("</table>", 1)[0]
    assert "vital errors cut to a tenth" in first
    assert re.search(r"[+-]\d+\.\d % \[[+-]\d+\.\d, [+-]\d+\.\d\]", first)
    assert md.index("Headline (Monte Carlo)") < md.index("The seed's convention")
    # every term of the glossary is defined in the report
    for term, definition in report.GLOSSARY.items():
        assert html.escape(term) in text and html.escape(definition) in text
    # the tolerances used are stated, in mm and deg
    assert "0.1 mm (all 42 length errors)" in text and "0.1 deg (all 9 angle errors)" in text
    # the error dictionary: every error's doc string in the report and in errors.csv
    rows = read_csv(out / "tables" / "errors.csv")
    assert [r["error"] for r in rows] == list(pkmt5.error_names)
    assert [r["doc"] for r in rows] == list(pkmt5.error_docs)
    for d in pkmt5.error_docs:
        assert html.escape(d) in text
    assert {r["tolerance"] for r in rows} == {"0.1 mm", "0.1 deg"}


def test_tables_carry_units_and_print_zero_shares_as_zero(written, st, pkmt5):
    out = written[1]
    tab = out / "tables"
    var = read_csv(tab / "variance_shares.csv")
    units = {r["error"]: (r["tolerance"], r["tolerance unit"]) for r in var}
    for n, k in zip(pkmt5.error_names, pkmt5.error_kinds):
        assert units[n] == ("0.1", "mm" if k == "length" else "deg")
    # the six zero-effect errors have shares at rounding level: written as exact zeros
    for e in ("L1.R1.rx", "L1.U.perp", "L2.C.out"):
        r = next(r for r in var if r["error"] == e)
        assert float(r["share_mean position"]) == 0.0 and r["share_mean position"] == "0.0"
    acc = read_csv(tab / "accuracy_variance.csv")
    assert {(r["map"][:2], r["unit"]) for r in acc} == {("dp", "mm"), ("dt", "rad")}
    mc = read_csv(tab / "monte_carlo_variance.csv")
    assert {(r["quantity"][:2], r["unit"]) for r in mc} == {("dp", "mm"), ("dt", "rad")}
    for r in mc:
        assert float(r["ci95_lo_%"]) <= float(r["improvement_of_mean_%"]) <= float(r["ci95_hi_%"])


def test_figures_have_axis_labels_and_shared_colour_scales(written):
    labels, calls = written[3], written[4]
    for name in ("monte_carlo_variance.png", "histograms_variance.png",
                 "fig8_comparison_variance.png", "fig5_maps_baseline_variance.png",
                 "fig4_ssi_panels.png"):
        assert labels[name], name
        for xl, yl in labels[name]:
            assert xl or yl, (name, xl, yl)       # colour bars carry one label, axes two
    for xl, yl in labels["monte_carlo_variance.png"]:
        assert yl == "draws" and ("(mm)" in xl or "(rad)" in xl)
    # Figures 5-7 of one classification: one colour scale per map for the three scenarios
    by_cls = [c for c in calls if c[0].endswith("_variance.png")]
    assert sorted(sc for _, sc, _ in by_cls) == ["baseline", "trivial", "vital"]
    lims = [lim for _, _, lim in by_cls]
    assert lims[0] == lims[1] == lims[2] and set(lims[0]) == set(report.MAP_TITLES)
    base = next(lim for _, sc, lim in by_cls if sc == "baseline")
    assert all(hi > 0 for _, hi in base.values())


@pytest.fixture(scope="module")
def custom(pkmt5, tmp_path_factory):
    """A small study with tolerances of its own, its report written with stub figures."""
    tol = {"L2.rail.ry": np.radians(0.05), "L1.A1.x": 0.2}
    st = run_study(pkmt5, n_samples=16, monte_carlo=8, validate_poses=0, grid=(3, 3),
                   tolerances=tol)
    mp = pytest.MonkeyPatch()
    for name in FIGURE_FUNCTIONS:
        mp.setattr(report, name, lambda *a, **k: next(
            x for x in a if isinstance(x, Path) and x.suffix == ".png").write_bytes(TINY_PNG))
    try:
        out = report.write_report(st, tmp_path_factory.mktemp("custom") / "out", command="c")
    finally:
        mp.undo()
    return st, out


def test_report_with_custom_tolerances(custom, pkmt5):
    st, out = custom
    text = (out / "report.html").read_text()
    md = (out / "summary.md").read_text()
    for t in (text, md):
        assert "0.05 deg (L2.rail.ry)" in t and "0.2 mm (L1.A1.x)" in t
        assert "0.1 mm (41 other length errors)" in t and "0.1 deg (8 other angle errors)" in t
    c = json.loads((out / "summary.json").read_text())
    assert c["tolerances"]["L2.rail.ry"] == pytest.approx(np.radians(0.05))
    assert c["tolerances"]["L1.A1.x"] == pytest.approx(0.2)
    rows = {r["error"]: r for r in read_csv(out / "tables" / "variance_shares.csv")}
    assert (rows["L2.rail.ry"]["tolerance"], rows["L2.rail.ry"]["tolerance unit"]) == ("0.05", "deg")
    assert float(rows["L1.A1.x"]["tolerance"]) == 0.2
    # the deterministic baseline puts every error at +its tolerance (not +0.1)
    dg = st.accuracy["variance"]["dg"].sel(scenario="baseline")
    assert float(dg.sel(error="L1.A1.x")) == pytest.approx(0.2)
    assert float(dg.sel(error="L2.rail.ry")) == pytest.approx(np.radians(0.05))
    # ... and so does the virtual assembly
    a = st.assembly[("variance", "vital")]
    i = pkmt5.error_index("L1.A1.x")
    assert a.errors[i] in (0.0, pytest.approx(0.2))
    # no Monte Carlo draw leaves an error outside its tolerance: the baseline's workspace
    # max of |dp| is at most that of every error at its tolerance with the worst signs
    J = st.J
    sigma = np.asarray(st.options["sigma"])
    bound = (np.abs(J[:, :3]) @ sigma).max()
    assert st.accuracy["variance"]["mc"].sel(scenario="baseline", quantity="dp_norm_max").max() \
        <= np.sqrt(3) * bound


def test_a_study_without_monte_carlo_reports_the_deterministic_headline(pkmt5, tmp_path,
                                                                       monkeypatch):
    stub_figures(monkeypatch)
    st = run_study(pkmt5, n_samples=8, monte_carlo=0, validate_poses=0, grid=(3, 3))
    out = report.write_report(st, tmp_path / "out")
    c = json.loads((out / "summary.json").read_text())
    assert c["variance"]["monte_carlo"] is None and c["variance"]["headline"] == "deterministic"
    assert c["variance"]["improvement_pct"]["vital_tenth"]["dp_max"]["ci95"] is None
    assert "no Monte Carlo draws" in (out / "summary.md").read_text()


# --------------------------------------------------------------------------- writing safely
def stub_figures(monkeypatch):
    """Replace the (slow) figure renderers by writers of a 1 x 1 PNG."""
    def fake(*args, **kwargs):
        path = next(a for a in args if isinstance(a, Path) and a.suffix == ".png")
        path.write_bytes(TINY_PNG)
    for name in FIGURE_FUNCTIONS:
        monkeypatch.setattr(report, name, fake)


def old_report(out: Path) -> dict:
    """An earlier pkmerror folder (with its manifest)."""
    with output_dir(out) as tmp:
        (tmp / "report.html").write_text("<html>older report</html>")
        (tmp / "figures").mkdir()
        (tmp / "figures" / "keep.png").write_bytes(TINY_PNG)
    return snapshot(out)


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


class Boom(RuntimeError):
    pass


def _raise_boom(*args, **kwargs):
    raise Boom("injected failure")


def _raise_interrupt(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("where, exc, fn, existing", [
    ("figure_variance", Boom, _raise_boom, False),       # early: the second figure
    ("figure_variance", Boom, _raise_boom, True),
    ("figure_variance", KeyboardInterrupt, _raise_interrupt, True),
    ("export", Boom, _raise_boom, False),                # late: after the netCDF files
    ("_html", Boom, _raise_boom, True),                  # last: report.html itself
])
def test_failure_while_writing_leaves_nothing_behind(st, tmp_path, monkeypatch, where, exc, fn,
                                                     existing):
    stub_figures(monkeypatch)
    if where == "export":
        monkeypatch.setattr(AssemblyResult, "export", fn)
    else:
        monkeypatch.setattr(report, where, fn)
    out = tmp_path / "out"
    before = old_report(out) if existing else None
    with pytest.raises(exc):
        report.write_report(st, out, command=COMMAND)
    if existing:
        assert snapshot(out) == before          # the older report is intact
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    else:
        assert list(tmp_path.iterdir()) == []   # no output folder, no temporary folder


def test_a_given_temporary_folder_is_only_written_into(st, tmp_path, monkeypatch):
    # the analyze command hands write_report the folder of outputs.output_dir; the
    # context manager, not write_report, moves it into place
    stub_figures(monkeypatch)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    assert report.write_report(st, tmp_path / "out", command=COMMAND, tmp=tmp) == tmp_path / "out"
    assert not (tmp_path / "out").exists()
    assert {"report.html", "summary.md", "summary.json", "figures", "tables", "data"} <= {
        p.name for p in tmp.iterdir()}


def test_a_foreign_folder_is_refused_and_kept(st, tmp_path, monkeypatch):
    stub_figures(monkeypatch)
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("a user's file")
    with pytest.raises(pkmerror.InputError, match="not empty and was not written by pkmerror"):
        report.write_report(st, out, command=COMMAND)
    assert snapshot(out) == {"mine.txt": b"a user's file"}


def test_output_that_is_a_file_is_refused(st, tmp_path):
    out = tmp_path / "out"
    out.write_text("a file")
    with pytest.raises(pkmerror.InputError, match="exists and is not a folder"):
        report.write_report(st, out)
    assert out.read_text() == "a file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_headline_lines_are_plain_and_carry_the_intervals(st):
    lines = report.headline_lines(st)
    assert any(l.startswith("variance ranking vital: ") for l in lines)
    vit = next(l for l in lines if l.startswith("variance vital cut to a tenth (Monte Carlo)"))
    assert re.search(r"max \|dp\| [+-]\d+\.\d % \[[+-]\d+\.\d, [+-]\d+\.\d\]", vit)
    assert all("\n" not in l and "[/" not in l for l in lines)
