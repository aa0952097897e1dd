"""``pkmerror allocate`` end to end on the five-bar: its files, the table order, the
tolerances file it writes, and its refusals (exit 2, one plain line, nothing written)."""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.cli.base import app
from pkmerror.tolerancing.allocation import read_tolerances

FAST = ["--samples", "16", "--verify", "100", "--worst", "2"]


@pytest.fixture(scope="module")
def written(fivebar_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("alloc") / "out"
    res = CliRunner().invoke(app, ["allocate", str(fivebar_path), "--position", "0.05mm",
                                   "--orientation", "0.0115deg", "--confidence", "0.99",
                                   "--out", str(out), *FAST], env={"COLUMNS": "40"})
    return res, out


def test_allocate_writes_every_output(written, fivebar_path):
    res, out = written
    assert res.exit_code == 0, res.output
    for f in ("tolerances.csv", "tolerances.toml", "allocation.nc", "cost.png",
              "verification.png", "report.html", "summary.md"):
        assert (out / f).is_file(), f
    assert "total_cost / uniform_cost = " in res.output
    m = pe.load_model(fivebar_path)
    ds = xr.open_dataset(out / "allocation.nc", engine="h5netcdf")
    assert ds.attrs["target_orientation_rad"] == pytest.approx(math.radians(0.0115))
    # the tolerances file reads back to the dataset's tolerances (mm / rad)
    back = read_tolerances(m, out / "tolerances.toml")
    np.testing.assert_allclose([back[n] for n in m.error_names], ds["tolerance"].values,
                               rtol=1e-11)
    html = (out / "report.html").read_text()
    assert "cost.png" in html and "verification.png" in html
    assert "{{" not in html and "}}" not in html
    ds.close()


def test_the_table_is_sorted_hardest_first_in_mm_and_deg(written):
    _, out = written
    with open(out / "tolerances.csv") as fh:
        rows = list(csv.DictReader(fh))
    mult = [float(r["multiple"]) for r in rows]
    assert mult == sorted(mult)
    for r in rows:
        assert r["unit"] == ("deg" if r["kind"] == "angle" else "mm")
        ref = 0.1                               # mm and deg: the default references
        assert float(r["tolerance"]) == pytest.approx(float(r["multiple"]) * ref, rel=1e-5)


@pytest.mark.parametrize("args, msg", [
    (["--position", "-0.05"], "--position"),
    (["--position", "0"], "--position"),
    (["--position", "0.05", "--orientation", "0deg"], "--orientation"),
    (["--position", "abc"], "--position"),
    (["--position", "0.05furlong"], "unknown unit"),
    ([], "give --position"),
    (["--position", "0.05", "--confidence", "1"], "--confidence"),
    (["--position", "0.05", "--confidence", "0"], "--confidence"),
    (["--position", "0.05", "--fixed", "LA.nope=0.01"], "LA.nope"),
    (["--position", "0.05", "--fixed", "LA.A.x"], "NAME=VALUE"),
    (["--position", "0.05", "--samples", "0"], "--samples"),
    (["--position", "0.05", "--bounds", "2", "1"], "bounds"),
])
def test_bad_input_exits_2_with_one_plain_line(fivebar_path, tmp_path, args, msg):
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["allocate", str(fivebar_path), "--out", str(out), *FAST,
                                   *args], env={"COLUMNS": "200"})
    assert res.exit_code == 2, res.output
    assert msg in res.output and "error: " in res.output
    assert "Traceback" not in res.output
    assert not out.exists()


def test_unknown_name_in_the_weights_file(fivebar_path, tmp_path):
    w = tmp_path / "w.csv"
    w.write_text("error,weight\nLA.A.x,2\nLB.nothing,1\n")
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["allocate", str(fivebar_path), "--position", "0.05",
                                   "--weights", str(w), "--out", str(out), *FAST])
    assert res.exit_code == 2 and "LB.nothing" in res.output
    assert not out.exists()


def test_infeasible_target_exits_2_with_the_best_achievable(fivebar_path, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["allocate", str(fivebar_path), "--position", "1e-6",
                                   "--out", str(out), *FAST])
    assert res.exit_code == 2
    line = [ln for ln in res.output.splitlines() if ln.startswith("error: ")]
    assert len(line) == 1 and "best achievable is" in line[0] and " mm" in line[0]
    assert not out.exists()
