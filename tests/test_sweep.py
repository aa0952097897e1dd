"""Design sweeps: parameter overrides, every design reported, the exact check of the best."""
import csv

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror import sweep
from pkmerror.cli.base import app
from pkmerror.errors import InputError, ModelError

FAST = {"n_samples": 64, "monte_carlo": 30, "verify_draws": 5}


def test_parse_param_ranges_lists_and_errors():
    n, v = sweep.parse_param("l2=1200:1400:5")
    assert n == "l2" and np.allclose(v, [1200, 1250, 1300, 1350, 1400])
    assert np.allclose(sweep.parse_param("b = 500,650")[1], [500, 650])
    assert np.allclose(sweep.parse_param("t=10deg")[1], [np.radians(10)])
    assert sweep.parse_param("A1[2]=250:350:3")[0] == "A1[2]"
    for bad, why in (("l2", "expected NAME="), ("l2=1:2", "START:STOP:COUNT"),
                     ("l2=1:2:0", "COUNT"), ("l2=a,b", "not a number"), ("=3", "NAME"),
                     ("l2=1:2:x", "integer"), ("l2=inf", "finite")):
        with pytest.raises(InputError, match=why):
            sweep.parse_param(bad)


def test_with_parameters_rebuilds_the_model_and_its_hooks_follow(pkmt5, fivebar_path):
    m2 = pkmt5.with_parameters(l2=1250.0, b=650)
    assert m2.parameters["b"] == 650.0 and pkmt5.parameters["b"] == 600.0
    X = pe.sample_workspace(pkmt5, 6, seed=5)
    # the closed-form hook reads the new parameters: it agrees with the numerical IK of the
    # new geometry, and both differ from the old machine's actuator values
    q_hook = pe.inverse_kinematics(m2, X, method="closed-form")
    q_num = pe.inverse_kinematics(m2, X, method="numerical")
    assert np.abs(q_hook - q_num).max() < 1e-7
    assert np.abs(q_hook - pe.inverse_kinematics(pkmt5, X)).max() > 1.0
    # a parameter the file defines from another one follows it
    text = fivebar_path.read_text().replace("l2 = 400.0", 'l2 = "l1 + 100"')
    fb = pe.loads_model(text).with_parameters(l1=350.0)
    assert fb.parameters["l2"] == 450.0
    with pytest.raises(ModelError, match=r"unknown parameter 'zz'.*known: b, l2"):
        pkmt5.with_parameters(zz=1.0)
    # a vector component, through the sweep's names
    assert sweep.design_model(pkmt5, {"A1[2]": 320.0}).parameters["A1"][2] == 320.0
    with pytest.raises(InputError, match="vector"):
        sweep.design_grid(pkmt5, {"A1": [1.0]})


@pytest.fixture(scope="module")
def three(pkmt5):
    """l2 = 700 mm: the home pose does not close; 1000 mm: part of W out of reach;
    1300 mm (the model's own): all of W."""
    return sweep.sweep(pkmt5, {"l2": [700.0, 1000.0, 1300.0]}, **FAST)


def test_every_design_is_evaluated_or_reported(pkmt5, three):
    ds = three
    assert list(ds.status.values) == ["does not assemble", "does not reach W", "ok"]
    # the engine names the limb that does not close, with its residual in mm
    assert "does not close at the home pose" in str(ds.reason.values[0])
    assert "mm" in str(ds.reason.values[0])
    assert np.isnan(ds.dp_max_mean.values[0]) and ds.n_reached.values[0] == 0
    assert "not closed by limb" in str(ds.reason.values[1])
    assert 0 < ds.reach.values[1] < 1 and ds.reach.values[2] == 1.0
    assert ds.attrs["best"] == 2                   # partial reach never counts as best
    # the poses the sweep counts as unreached are those IK really fails at, pose by pose
    md = sweep.design_model(pkmt5, {"l2": 1000.0})
    X = pe.sample_workspace(md, 64)
    J, cond, ok, _ = sweep._reached_emjm(md, X)
    assert ok.sum() == ds.n_reached.values[1]
    for x in X[~ok][:3]:
        with pytest.raises(pe.PkmError):
            pe.solve_ik(md, x[None])
    for x in X[ok][:3]:
        pe.solve_ik(md, x[None])
    # shares of an evaluated design sum to one; conditioning is finite and >= 1
    for d in (1, 2):
        np.testing.assert_allclose(ds.share_mean.values[d].sum(axis=0), 1.0, rtol=1e-12)
        assert 1 <= ds.cond_median.values[d] <= ds.cond_max.values[d] < 1e3


def test_best_design_is_confirmed_by_exact_fk(three):
    ds = three
    lin, ex = ds.verify_dp_linear.values, ds.verify_dp_exact.values
    assert lin.shape == ex.shape == (5, 3)
    # linear and exact pose errors differ at second order in the 0.1 mm / deg errors only
    assert np.all(ex > 0.05)
    rel = np.abs(ex - lin) / ex
    assert rel.max() < 5e-3 and rel.max() > 0
    # the verified poses are the worst of the sample: their linear |dp| is at least the
    # design's mean over W
    assert lin.mean() > ds.dp_mean_mean.values[2]


def test_pose_error_figure_is_linear_in_the_tolerances(pkmt5):
    tol = {n: (0.2 if k == "length" else np.radians(0.2))
           for n, k in zip(pkmt5.error_names, pkmt5.error_kinds)}
    a = sweep.evaluate_design(pkmt5, {"b": 600.0}, n_samples=64, monte_carlo=30)
    b = sweep.evaluate_design(pkmt5, {"b": 600.0}, n_samples=64, monte_carlo=30,
                              tolerances=tol)
    for k in ("dp_max_mean", "dp_max_p95", "dp_mean_mean", "dth_max_mean"):
        np.testing.assert_allclose(b[k], 2 * a[k], rtol=1e-12)
    np.testing.assert_allclose(b["share_mean"], a["share_mean"], rtol=1e-10)


def test_designs_on_a_cluster_equal_serial(pkmt5, three):
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address="127.0.0.1:0", silence_logs=50) as cl, \
            Client(cl) as c:
        ds = sweep.sweep(pkmt5, {"l2": [700.0, 1000.0, 1300.0]}, client=c, **FAST)
    xr.testing.assert_identical(ds, three)


def test_sweep_command_writes_table_heat_map_and_netcdf(tmp_path, monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    out = tmp_path / "sw"
    r = CliRunner().invoke(app, ["sweep", "pkmt5", "--param", "l2=1000,1300", "--param",
                                 "b=600:650:2", "--samples", "64", "--monte-carlo", "20",
                                 "--verify-draws", "4", "--out", str(out)])
    assert r.exit_code == 0, r.output
    with open(out / "designs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(row["l2"], row["b"]) for row in rows] == [("1000", "600"), ("1000", "650"),
                                                       ("1300", "600"), ("1300", "650")]
    assert {row["status"] for row in rows} <= {"ok", "does not reach W"}
    assert sum(row["best"] == "yes" for row in rows) == 1
    assert (out / "worst_dp.png").stat().st_size > 5000
    with xr.open_dataset(out / "sweep.nc", engine="h5netcdf") as ds:
        assert ds.sizes["design"] == 4 and list(ds.param.values) == ["l2", "b"]
    assert "Best design" in (out / "summary.md").read_text()
    assert "relative difference" in r.output and "[best]" in r.output


def test_one_parameter_line_plot(three, tmp_path):
    from pkmerror.cli.sweep import _figure
    _figure(three, tmp_path / "line.png")
    assert (tmp_path / "line.png").stat().st_size > 5000


@pytest.mark.parametrize("args, msg", [
    ([], "--param is required"),
    (["--param", "zz=1:2:2"], "unknown parameter 'zz' of model 'pkmt5' (known: b, l2"),
    (["--param", "A1=1"], "sweep one component, e.g. A1[0]"),
    (["--param", "l2=1:2"], "START:STOP:COUNT"),
    (["--param", "l2=1300", "--samples", "0"], "--samples must be >= 1"),
    (["--param", "l2=1300", "--tolerance", "nope=1"], "nope"),
    (["--param", "l2=1300", "--scheduler", "tcp://127.0.0.1:1"], "cannot connect"),
])
def test_sweep_command_user_errors(tmp_path, args, msg):
    r = CliRunner().invoke(app, ["sweep", "pkmt5", "--out", str(tmp_path / "o"), *args])
    assert r.exit_code == 2, r.output
    assert msg in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()
