"""The report (report.write_report): a self-contained report.html, figures, CSV tables,
netCDF datasets and 3-D scenes of one small pkmt5 study; written atomically."""
from __future__ import annotations

import base64
import csv
import re
import struct
from pathlib import Path

import numpy as np
import pytest

import pkmerror
from pkmerror import report
from pkmerror.assembly import AssemblyResult
from pkmerror.study import run_study

xr = pytest.importorskip("xarray")
trimesh = pytest.importorskip("trimesh")

COMMAND = "pkmerror analyze pkmt5 --out out --samples 32 --monte-carlo 10 --validate-poses 2"
CLASSES = ("seed", "variance")
FIGURES = (["fig4_ssi_panels.png", "variance_shares.png", "mechanism.png"]
           + [f"fig{5 + k}_maps_{sc}_{c}.png" for c in CLASSES
              for k, sc in enumerate(("baseline", "trivial", "vital"))]
           + [f"{f}_{c}.png" for c in CLASSES
              for f in ("fig8_comparison", "histograms", "monte_carlo")])
TABLES = ["seed_indices.csv", "variance_shares.csv", "accuracy_seed.csv",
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
    return parent, out, said


def png_size(data: bytes):
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- the real report
def test_all_files_are_written_and_nothing_else_is_left(written):
    parent, out, said = written
    assert out == parent / "out" and out.is_dir()
    # the temporary folder was moved into place: no hidden .out.tmp-* / .out.old-* left
    assert sorted(p.name for p in parent.iterdir()) == ["out"]
    assert (out / "report.html").is_file()
    for sub, names in (("figures", FIGURES), ("tables", TABLES), ("data", DATA + SCENES)):
        present = {p.name for p in (out / sub).iterdir()}
        assert set(names) <= present, set(names) - present
        for n in names:
            assert (out / sub / n).stat().st_size > 0, n
    assert said and said[-1] == "report.html"


def test_figures_are_real_pngs(written):
    _, out, _ = written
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
    _, out, _ = written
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
    # ... and the seed classification's Figure 8 and vital map (stubbed PNGs here)
    assert sum(s.endswith(base64.b64encode(TINY_PNG).decode()) for s in srcs) == 2


def test_html_states_the_results(written, st, pkmt5):
    _, out, _ = written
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
    _, out, _ = written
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
    _, out, _ = written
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
    _, out, _ = written
    for name, key in (("assembly_vital.glb", "vital"), ("assembly_trivial.glb", "trivial")):
        scene = trimesh.load(str(out / "data" / name))
        names = set(scene.geometry)
        assert any(n.startswith("nominal_") for n in names)
        assert any(not n.startswith("nominal_") for n in names)
        a = st.assembly[("variance", key)]
        lo, hi = scene.bounds
        assert np.all(a.T_actual[:3, 3] >= lo) and np.all(a.T_actual[:3, 3] <= hi)


# --------------------------------------------------------------------------- atomic writing
def stub_figures(monkeypatch):
    """Replace the (slow) figure renderers by writers of a 1 x 1 PNG."""
    def fake(*args, **kwargs):
        path = next(a for a in args if isinstance(a, Path) and a.suffix == ".png")
        path.write_bytes(TINY_PNG)
    for name in FIGURE_FUNCTIONS:
        monkeypatch.setattr(report, name, fake)


def old_report(out: Path) -> dict:
    """An earlier report pkmerror wrote (its manifest lists its files)."""
    from pkmerror.outputs import MANIFEST
    out.mkdir()
    (out / "report.html").write_text("<html>older report</html>")
    (out / "figures").mkdir()
    (out / "figures" / "keep.png").write_bytes(TINY_PNG)
    (out / MANIFEST).write_text('{"files": ["figures/keep.png", "report.html"]}')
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


def _unwritable(tmp_path, kind):
    if kind == "parent is a file":
        (tmp_path / "afile").write_text("not a folder")
        return tmp_path / "afile" / "out"
    if kind == "grandparent is a file":
        (tmp_path / "afile").write_text("not a folder")
        return tmp_path / "afile" / "sub" / "out"
    return Path("/proc/pkmerror-report-test/out")       # not writable even for root


@pytest.mark.parametrize("kind", ["parent is a file", "grandparent is a file", "under /proc"])
def test_unwritable_output_is_refused_before_any_work(st, tmp_path, monkeypatch, kind):
    out = _unwritable(tmp_path, kind)
    before = snapshot(tmp_path)
    monkeypatch.setattr(report, "figure_ssi", _raise_boom)   # must never be reached
    for call in (lambda: report.write_report(st, out, command=COMMAND),):
        with pytest.raises(pkmerror.InputError, match=re.escape(repr(str(out)))) as ei:
            call()
        assert "not writable" in str(ei.value)
    assert snapshot(tmp_path) == before
    assert not out.exists()


def test_output_that_is_a_file_is_refused(st, tmp_path):
    out = tmp_path / "out"
    out.write_text("a file")
    with pytest.raises(pkmerror.InputError, match="exists and is not a folder"):
        report.write_report(st, out)
    assert out.read_text() == "a file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
