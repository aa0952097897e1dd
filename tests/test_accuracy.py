"""Accuracy-design scenarios and their Monte Carlo, on a fake linear machine."""
from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from pkmerror.analysis import workspace
from pkmerror.analysis.accuracy import MAPS, accuracy_design, baseline_values, improvement
from pkmerror.errors import InputError
from pkmerror.analysis.sensitivity import sensitivity

from fakes import KINDS, NAMES, FakeModel

DEG = math.pi / 180


_rng = np.random.default_rng(7)
_C0 = _rng.normal(size=(6, 9))
_C0[:3, :4] *= 300.0  # mm/rad
_C0[3:, 4:] *= 1e-3  # rad/mm
_C1 = 0.5 * _rng.normal(size=(6, 9)) * np.abs(_C0)
_W = _rng.normal(size=(3, 9))
_MASK = np.ones((6, 9))
_MASK[:, [3, 8]] = 0.0  # a0, l0: no effect


def fake_emjm(m, X):
    X = np.asarray(X, dtype=float)
    u = 2 * (X - m.workspace_lower) / (m.workspace_upper - m.workspace_lower) - 1
    return _MASK * (_C0 + _C1 * np.sin(np.pi * np.einsum("...t,ti->...i", u, _W))[..., None, :])


M = FakeModel()
X = workspace.sample(M, 256)
J = fake_emjm(M, X)
LABELS = {"a2": "vital", "l1": "vital", "l2": "vital", "a0": "trivial", "l0": "trivial", "l3": "trivial"}


def comp(ds, scenario):
    """(pose, 6) components of a scenario's maps."""
    return np.stack([ds[v].sel(scenario=scenario).values for v in ("dp_x", "dp_y", "dp_z", "dth_x", "dth_y", "dth_z")], -1)


def test_baseline_is_J_times_seed_errors():
    ds = accuracy_design(M, LABELS, X=X, jacobian=fake_emjm)
    dg0 = np.where(np.array(KINDS) == "angle", 0.1 * DEG, 0.1)
    np.testing.assert_allclose(ds.baseline_value, dg0)
    dX = J @ dg0
    np.testing.assert_allclose(comp(ds, "baseline"), dX, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ds.dp_norm.sel(scenario="baseline"), np.linalg.norm(dX[:, :3], axis=1))
    np.testing.assert_allclose(ds.dth_norm.sel(scenario="baseline"), np.linalg.norm(dX[:, 3:], axis=1))
    # pose coordinates along 'pose'
    np.testing.assert_array_equal(ds.alpha.values, X[:, 2])
    assert ds.dp_x.dims == ("scenario", "pose") and ds.dp_x.attrs["units"] == "mm"


def test_scenarios_are_exactly_linear_in_factor():
    d = {f: accuracy_design(M, LABELS, J=J, factor=f) for f in (0.0, 0.1, 1.0, 2.5)}
    for s in ("trivial", "vital"):
        a, b = comp(d[0.0], s), comp(d[1.0], s)
        for f in (0.1, 2.5):
            np.testing.assert_allclose(comp(d[f], s), a + f * (b - a), rtol=1e-12, atol=1e-15)
    # factor 1 leaves every scenario at the baseline
    for s in ("trivial", "vital"):
        np.testing.assert_array_equal(comp(d[1.0], s), comp(d[1.0], "baseline"))
    # the vital scenario removes (1 - f) of exactly the vital errors' contribution
    dg0 = d[0.1].baseline_value.values
    vit = np.isin(NAMES, ["a2", "l1", "l2"])
    expect = J @ dg0 - 0.9 * (J[:, :, vit] @ dg0[vit])
    np.testing.assert_allclose(comp(d[0.1], "vital"), expect, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d[0.1].dg.sel(scenario="vital").values, np.where(vit, 0.1, 1) * dg0)


def test_summary_and_improvement_formula():
    ds = accuracy_design(M, LABELS, J=J)
    for s in ds.scenario.values:
        for k, mp in enumerate(MAPS):
            a = np.abs(ds[mp].sel(scenario=s).values)  # absolute values of components
            np.testing.assert_allclose(ds.summary.sel(scenario=s, map=mp).values, [a.max(), a.mean()])
    new, old = ds.summary.sel(scenario="vital"), ds.summary.sel(scenario="baseline")
    np.testing.assert_allclose(ds.improvement.sel(scenario="vital"), 100 * (1 - new / old))
    assert np.all(ds.improvement.sel(scenario="baseline") == 0)
    assert ds.improvement_defined.all()
    assert "absolute" in ds.attrs["summary_note"]
    np.testing.assert_allclose(improvement(0.5, 2.0), 75.0)


def test_dead_trivial_errors_change_nothing():
    labels = {"a0": "trivial", "l0": "trivial"}
    ds = accuracy_design(M, labels, J=J, monte_carlo=50)
    np.testing.assert_array_equal(comp(ds, "trivial"), comp(ds, "baseline"))
    np.testing.assert_array_equal(ds.improvement.sel(scenario="trivial"), 0.0)
    # common random numbers: the Monte Carlo draws are identical too
    np.testing.assert_array_equal(ds.mc.sel(scenario="trivial"), ds.mc.sel(scenario="baseline"))
    np.testing.assert_array_equal(ds.mc_improvement.sel(scenario="trivial"), 0.0)


def test_improvement_undefined_is_flagged_not_silent():
    Jz = J.copy()
    Jz[:, 5, :] = 0.0  # nothing turns the EE about z
    ds = accuracy_design(M, LABELS, J=Jz)
    bad = ~ds.improvement_defined.sel(map="dth_z")
    assert bad.all() and np.isnan(ds.improvement.sel(map="dth_z")).all()
    assert ds.improvement_defined.drop_sel(map="dth_z").all()


def test_labels_from_sensitivity_and_variance_ranking_pays_off():
    sens = sensitivity(M, method="variance", J=J, top=3, bottom=3)
    ds = accuracy_design(M, sens["label"], J=J, monte_carlo=400, seed=2)
    assert list(ds.label.values) == list(sens.label.values)
    mi = ds.mc_improvement
    # cutting the top-3 by share helps far more than cutting the bottom-3
    assert (mi.sel(scenario="vital", quantity=["dp_norm_mean", "dth_norm_mean"]) > 20).all()
    assert (np.abs(mi.sel(scenario="trivial")) < 5).all()
    assert (mi.sel(scenario="vital") > mi.sel(scenario="trivial")).all()


def test_monte_carlo_one_error_matches_uniform_law():
    # only l1 varies (sigma 0.2 mm), at one pose: |dp| = |u| sigma |J_p,l1| with u ~ U(-1, 1)
    tol = {n: 0.0 for n in NAMES}
    tol["l1"] = 0.2
    K = 4000
    ds = accuracy_design(M, {}, X=X[:1], jacobian=fake_emjm, monte_carlo=K, tolerances=tol, seed=5)
    a = 0.2 * np.linalg.norm(J[0, :3, 4])
    s = ds.mc_summary.sel(scenario="baseline", quantity="dp_norm_mean")
    # E|u| = 1/2, sd |u| = 1/sqrt(12); median |u| = 1/2; 5 / 95 % quantiles 0.05 / 0.95
    assert abs(s.sel(mc_stat="mean") - a / 2) <= 4 * a / math.sqrt(12 * K)
    np.testing.assert_allclose(s.sel(mc_stat=["p5", "p50", "p95"]), a * np.array([0.05, 0.5, 0.95]), atol=0.03 * a)
    # one pose: the workspace max equals the mean
    np.testing.assert_array_equal(ds.mc.sel(quantity="dp_norm_max"), ds.mc.sel(quantity="dp_norm_mean"))


def test_monte_carlo_draws_are_signed_uniform():
    """Two errors with parallel columns at one pose (l1, l2 both moving x by 1 mm/mm), sigma
    0.2 mm: |dp| = 0.2 |u1 + u2|. For u ~ U(-1, 1), u1 + u2 is triangular on [-2, 2], so
    E|u1 + u2| = 2/3 and Var = 2/3 - 4/9; draws in U(0, 1) would give E = 1."""
    Jh = np.zeros((1, 6, len(NAMES)))
    Jh[0, 0, [NAMES.index("l1"), NAMES.index("l2")]] = 1.0
    tol = {n: 0.0 for n in NAMES}
    tol["l1"] = tol["l2"] = 0.2
    Jh[0, 3, NAMES.index("a1")], tol["a1"] = 1.0, 1e-3       # the orientation maps not all 0
    K = 4000
    ds = accuracy_design(M, {}, J=Jh, monte_carlo=K, tolerances=tol, seed=3)
    s = ds.mc_summary.sel(scenario="baseline", quantity="dp_norm_mean", mc_stat="mean")
    assert abs(float(s) - 0.2 * 2 / 3) <= 4 * 0.2 * math.sqrt((2 / 3 - 4 / 9) / K)
    assert "[-sigma_i, +sigma_i]" in ds.attrs["mc_distribution"]


def test_one_default_tolerance_everywhere(fivebar_path):
    """0.1 mm and 0.1 deg = pi / 1800 rad: the model without a [tolerances] table, the
    sensitivity and accuracy defaults (also for a model object without tolerances) and the
    allocation's reference tolerances are the same numbers."""
    import pkmerror as pe
    from pkmerror.tolerancing import allocation as tolerancing
    from pkmerror.analysis.sensitivity import model_tolerances, resolve_tolerances
    expect = np.where(np.array(KINDS) == "angle", math.pi / 1800, 0.1)
    np.testing.assert_allclose(resolve_tolerances(NAMES, KINDS), expect, rtol=1e-15)
    np.testing.assert_allclose(model_tolerances(M), expect, rtol=1e-15)
    np.testing.assert_allclose(baseline_values(NAMES, KINDS), expect, rtol=1e-15)
    m = pe.load_model(fivebar_path)
    assert "tolerances" not in m.raw
    mk = np.where(np.array(m.error_kinds) == "angle", math.pi / 1800, 0.1)
    for t in (m.tolerances, tolerancing.reference_tolerances(m), model_tolerances(m)):
        np.testing.assert_allclose(t, mk, rtol=1e-15)


def test_monte_carlo_layout_and_reproducibility():
    a = accuracy_design(M, LABELS, J=J, monte_carlo=64, seed=1)
    b = accuracy_design(M, LABELS, J=J, monte_carlo=64, seed=1)
    c = accuracy_design(M, LABELS, J=J, monte_carlo=64, seed=2)
    np.testing.assert_array_equal(a.mc, b.mc)
    assert not np.array_equal(a.mc, c.mc)
    assert a.mc.dims == ("scenario", "draw", "quantity") and a.sizes["draw"] == 64
    s = a.mc_summary
    assert (s.sel(mc_stat="p5") <= s.sel(mc_stat="p50")).all() and (s.sel(mc_stat="p50") <= s.sel(mc_stat="p95")).all()
    assert (a.mc.sel(quantity="dp_norm_max") >= a.mc.sel(quantity="dp_norm_mean")).all()
    np.testing.assert_allclose(
        a.mc_improvement, 100 * (1 - s.sel(mc_stat="mean") / s.sel(mc_stat="mean", scenario="baseline"))
    )
    assert "mc" not in accuracy_design(M, LABELS, J=J)


def test_values_override_and_netcdf(tmp_path):
    ds = accuracy_design(M, LABELS, X=X, J=J, values={"l1": -0.3, "a1": 0.0})
    dg0 = baseline_values(NAMES, KINDS, {"l1": -0.3, "a1": 0.0})
    assert dg0[4] == -0.3 and dg0[0] == 0.0 and dg0[5] == 0.1
    np.testing.assert_allclose(comp(ds, "baseline"), J @ dg0)
    try:
        import h5py  # noqa: F401

        engine = "h5netcdf"
    except ImportError:
        engine = "scipy"
    ds.to_netcdf(tmp_path / "acc.nc", engine=engine)
    back = xr.load_dataset(tmp_path / "acc.nc", engine=engine)
    np.testing.assert_allclose(back.summary, ds.summary)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(labels={"zz": "vital"}), "zz"),
        (dict(labels={"l1": "important"}), "important"),
        (dict(values={"qq": 0.1}), "qq"),
        (dict(values={"l1": float("nan")}), "l1"),
        (dict(tolerances={"ww": 0.1}), "ww"),
        (dict(tolerances={"l2": -0.1}), "l2"),
        (dict(factor=-0.1), "factor"),
        (dict(monte_carlo=-2), "monte_carlo"),
        (dict(monte_carlo=1.5), "monte_carlo"),
    ],
)
def test_bad_inputs(kwargs, match):
    kw = dict(labels=LABELS, J=J)
    kw.update(kwargs)
    with pytest.raises(InputError, match=match):
        accuracy_design(M, **kw)


def test_shape_mismatch():
    with pytest.raises(InputError):
        accuracy_design(M, LABELS, J=J[:, :, :4])
    with pytest.raises(InputError):
        accuracy_design(M, LABELS, X=X[:5], J=J)


def test_pkmt5_reference_pose_baseline():
    """docs/pkmt5.md: at the reference pose the linear model moves O' by (-0.7816, 0.8691,
    -0.3042) mm and turns it by (-0.0014, 0.0028, -0.0001) rad with all errors at +0.1."""
    import pkmerror as pe
    m = pe.load_model("pkmt5")          # a broken loader fails here, it is never skipped
    X0 = np.array([[50.0, -40.0, -780.0, math.radians(8), math.radians(35)]])
    ds = accuracy_design(m, {}, X=X0)
    np.testing.assert_allclose(comp(ds, "baseline")[0, :3], [-0.7816, 0.8691, -0.3042], atol=6e-5)
    np.testing.assert_allclose(comp(ds, "baseline")[0, 3:], [-0.0014, 0.0028, -0.0001], atol=6e-5)


def test_deterministic_baseline_follows_the_tolerances():
    # the seed's convention is every error at +its tolerance, whatever the tolerances are
    tol = {"l1": 0.3, "a2": math.radians(0.02)}
    ds = accuracy_design(M, LABELS, J=J, tolerances=tol)
    dg = ds.dg.sel(scenario="baseline")
    assert float(dg.sel(error="l1")) == 0.3
    assert float(dg.sel(error="a2")) == pytest.approx(math.radians(0.02))
    np.testing.assert_allclose(comp(ds, "baseline"), J @ dg.values, atol=1e-12)
    # explicit values still win
    ds = accuracy_design(M, LABELS, J=J, tolerances=tol, values={"l1": -1.0})
    assert float(ds.dg.sel(scenario="baseline", error="l1")) == -1.0


def test_monte_carlo_interval_brackets_the_improvement_and_narrows_with_draws():
    small = accuracy_design(M, LABELS, J=J, monte_carlo=50, seed=3)
    big = accuracy_design(M, LABELS, J=J, monte_carlo=800, seed=3)
    for ds in (small, big):
        ci = ds.mc_improvement_ci95
        assert ci.dims == ("scenario", "quantity", "bound")
        lo, hi = ci.sel(bound="lo"), ci.sel(bound="hi")
        mi = ds.mc_improvement
        assert (lo.sel(scenario=["trivial", "vital"]) <= mi.sel(scenario=["trivial", "vital"])).all()
        assert (mi.sel(scenario=["trivial", "vital"]) <= hi.sel(scenario=["trivial", "vital"])).all()
        # the rms over draws is at least the mean (Jensen)
        assert (ds.mc_rms >= ds.mc_summary.sel(mc_stat="mean") - 1e-15).all()
    w = lambda ds: (ds.mc_improvement_ci95.sel(scenario="vital", bound="hi")
                    - ds.mc_improvement_ci95.sel(scenario="vital", bound="lo"))
    # 16 times the draws: the interval shrinks about 4 times
    assert (w(big) < 0.45 * w(small)).all()
    # the large-sample interval contains the small-sample improvement's expectation region
    assert np.all(np.abs(big.mc_improvement.sel(scenario="vital")
                         - small.mc_improvement.sel(scenario="vital")) < w(small))
