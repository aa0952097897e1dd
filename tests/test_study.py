"""The whole study (study.run_study) on pkmt5 with a small sample: the docs/method.md 2b / 3 / 4
claims end to end, and the input checks of the pipeline."""
from __future__ import annotations

import numpy as np
import pytest

import pkmerror
from pkmerror.analysis import workspace
from pkmerror.analysis.accuracy import baseline_values
from pkmerror.core.model import MACHINES
from pkmerror.analysis.study import _mirror_flips, convention_study, run_study

ZERO_EFFECT = ("L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out")
MAPS = ("dp_norm", "dth_norm")
STATS = ("max", "mean")
SMALL = dict(n_samples=64, monte_carlo=20, validate_poses=2, grid=(9, 7))


@pytest.fixture(scope="module")
def calls():
    return []


@pytest.fixture(scope="module")
def st(pkmt5, calls):
    return run_study(pkmt5, seed=0, progress=lambda msg, frac: calls.append((msg, frac)), **SMALL)


def labelled(ds, label):
    return {str(e) for e, l in zip(ds["error"].values, ds["label"].values) if l == label}


def impr(acc, scenario):
    return {(mp, s): float(acc["improvement"].sel(scenario=scenario, map=mp, stat=s))
            for mp in MAPS for s in STATS}


# --------------------------------------------------------------------------- layout
def test_study_layout(pkmt5, st, calls):
    n = pkmt5.n_errors
    assert st.X.shape == (64, 5) and st.J.shape == (64, 6, n) and st.cond.shape == (64,)
    assert np.all(st.X >= pkmt5.workspace_lower) and np.all(st.X <= pkmt5.workspace_upper)
    assert np.all(np.isfinite(st.J))
    # W holds no singular pose: the dimensionless J_x is well conditioned everywhere
    # (12 to 19 here; pkmt5.md's 3 to 7.5 is for another normalization of the Jacobian)
    assert 1.0 <= st.cond.min() and st.cond.max() < 100.0
    assert st.options["n_samples"] == 64 and st.options["monte_carlo"] == 20
    assert st.options["kappa"] is None and st.options["top"] == 10
    # the slice grid for the maps: 9 x 7, the other coordinates at the middle of W
    assert st.slice_info["shape"] == (7, 9)
    np.testing.assert_allclose(st.slice_info["fixed"][2:],
                               (0.5 * (pkmt5.workspace_lower + pkmt5.workspace_upper))[2:])
    for cls in ("seed", "variance"):
        assert st.maps[cls].sizes["pose"] == 63
        assert st.accuracy[cls].sizes["pose"] == 64 and st.accuracy[cls].sizes["draw"] == 20
        assert list(st.accuracy[cls]["error"].values) == list(pkmt5.error_names)
    assert set(st.assembly) == {(c, w) for c in ("seed", "variance") for w in ("trivial", "vital")}
    # progress: increasing fractions, from the start to 1.0
    fr = [f for _, f in calls]
    assert fr == sorted(fr) and fr[-1] == 1.0 and len(fr) >= 5
    assert st.timings["total"] >= st.timings["emjm"] > 0


def test_sample_emjm_is_the_model_emjm(pkmt5, st):
    J = pkmerror.emjm(pkmt5, st.X[:4])
    np.testing.assert_allclose(st.J[:4], J, rtol=1e-10, atol=1e-12)
    # and the baseline map over the sample is J dg with every error at +0.1
    g0 = baseline_values(pkmt5.error_names, pkmt5.error_kinds)
    dX = st.J @ g0
    acc = st.accuracy["variance"]
    np.testing.assert_allclose(acc["dp_x"].sel(scenario="baseline").values, dX[:, 0], atol=1e-12)
    np.testing.assert_allclose(acc["dth_norm"].sel(scenario="baseline").values,
                               np.linalg.norm(dX[:, 3:], axis=1), atol=1e-12)


def test_validation_of_the_emjm(st):
    v = st.validation
    assert len(v["X"]) == 2
    assert v["worst_rel"] < 1e-6
    assert v["slope_position"] == pytest.approx(2.0, abs=0.2)
    assert v["slope_orientation"] == pytest.approx(2.0, abs=0.2)
    # the zero columns the validator finds are exactly the six zero-effect errors
    assert {n for n, z in zip(v["names"], v["zero"]) if z} == set(ZERO_EFFECT)


# --------------------------------------------------------------------------- variance ranking
def test_variance_classification_top_and_bottom_ten(st):
    assert len(labelled(st.variance, "vital")) == 10
    assert len(labelled(st.variance, "trivial")) == 10
    score = st.variance["rank_score"].values
    lab = st.variance["label"].values
    assert score[lab == "vital"].min() > score[lab == ""].max() >= score[lab == ""].min() \
        > score[lab == "trivial"].max()


def test_variance_vital_tenth_improves_by_60_percent(st):
    acc = st.accuracy["variance"]
    for key, v in impr(acc, "vital").items():
        assert v >= 60.0, (key, v)
    mc = acc["mc_improvement"].sel(scenario="vital").values
    assert np.all(mc >= 60.0), mc


def test_variance_trivial_tenth_changes_almost_nothing(st):
    acc = st.accuracy["variance"]
    for key, v in impr(acc, "trivial").items():
        assert abs(v) <= 3.0, (key, v)
    mc = acc["mc_improvement"].sel(scenario="trivial").values
    assert np.all(np.abs(mc) <= 0.5), mc
    # the scenario really cut the trivial errors (the test is not vacuous)
    dg = acc["dg"].sel(scenario="trivial").values
    base = acc["dg"].sel(scenario="baseline").values
    lab = acc["label"].values
    np.testing.assert_allclose(dg[lab == "trivial"], 0.1 * base[lab == "trivial"])
    np.testing.assert_array_equal(dg[lab != "trivial"], base[lab != "trivial"])


def test_variance_ranking_beats_the_seed_ranking(st):
    # docs/method.md 2b: under the model file's (mirror) conventions the seed's vital ten pay off
    # far less than the variance ranking's
    v, s = impr(st.accuracy["variance"], "vital"), impr(st.accuracy["seed"], "vital")
    for key in v:
        assert v[key] > s[key] + 20.0, (key, v[key], s[key])


def test_zero_effect_errors_are_trivial_by_both_methods(pkmt5, st):
    idx = [pkmt5.error_index(n) for n in ZERO_EFFECT]
    scale = np.abs(st.J).max()
    assert np.abs(st.J[:, :, idx]).max() < 1e-9 * scale
    for ds in (st.seed, st.variance):
        assert set(ZERO_EFFECT) <= labelled(ds, "trivial")
    np.testing.assert_allclose(st.variance["rank_score"].values[idx], 0.0, atol=1e-12)


# --------------------------------------------------------------------------- sign conventions
def test_mirror_flips_of_pkmt5(pkmt5):
    assert sorted(_mirror_flips(pkmt5)) == sorted(["L3.rail.y", "L3.rail.rz", "L3.Cee.y"])


def test_convention_study_in_the_study(st):
    c = st.convention
    assert sorted(c["flips"]) == sorted(["L3.rail.y", "L3.rail.rz", "L3.Cee.y"])
    assert c["variance_invariant"] is True
    np.testing.assert_allclose(c["model"]["variance_score"], c["flipped"]["variance_score"],
                               atol=1e-14)
    # the variance ranking picks the same errors and pays off alike under both conventions
    assert c["model"]["variance"]["vital"] == c["flipped"]["variance"]["vital"]
    for k, v in c["model"]["variance"]["improvement"].items():
        assert v >= 60.0 and c["flipped"]["variance"]["improvement"][k] >= 60.0
        assert abs(v - c["flipped"]["variance"]["improvement"][k]) < 10.0
    # the seed ranking's payoff moves by tens of percent under a mere change of signs
    ms, fs = c["model"]["seed"]["improvement"], c["flipped"]["seed"]["improvement"]
    for k in ms:
        assert abs(ms[k] - fs[k]) > 20.0, (k, ms[k], fs[k])
    # the model-convention entry is the study's own seed result
    own = impr(st.accuracy["seed"], "vital")
    for (mp, s), v in own.items():
        assert ms[f"{mp}_{s}"] == pytest.approx(v, abs=1e-9)


def test_convention_study_with_a_dead_flip_changes_nothing(pkmt5, st):
    # flipping an error whose column is zero cannot change any ranking or payoff
    c = convention_study(pkmt5, st.J, ["L2.C.out"])
    assert c["variance_invariant"] is True
    for method in ("seed", "variance"):
        assert c["model"][method]["vital"] == c["flipped"][method]["vital"]
        for k, v in c["model"][method]["improvement"].items():
            assert c["flipped"][method]["improvement"][k] == pytest.approx(v, abs=1e-9)


def test_convention_study_unknown_flip(pkmt5, st):
    with pytest.raises(pkmerror.ModelError, match="'L3.nope'"):
        convention_study(pkmt5, st.J, ["L3.nope"])


# --------------------------------------------------------------------------- assembly at home
@pytest.mark.parametrize("cls", ["variance", "seed"])
def test_assembly_vital_only_against_trivial_only(pkmt5, st, cls):
    ds = {"variance": st.variance, "seed": st.seed}[cls]
    vit, tri = st.assembly[(cls, "vital")], st.assembly[(cls, "trivial")]
    g0 = baseline_values(pkmt5.error_names, pkmt5.error_kinds)
    lab = ds["label"].values
    np.testing.assert_array_equal(vit.errors, np.where(lab == "vital", g0, 0.0))
    np.testing.assert_array_equal(tri.errors, np.where(lab == "trivial", g0, 0.0))
    np.testing.assert_allclose(vit.pose, pkmt5.home)
    # the seed paper's Table 3 in kind: vital errors move the EE far more than trivial ones
    assert vit.position_error > 10 * tri.position_error
    assert vit.orientation_error > 10 * tri.orientation_error
    assert vit.position_error > 0.5          # mm; ~1.4 mm here, the seed's 2.03 mm
    assert tri.position_error < 0.1
    # each agrees with its linear prediction to second order
    for a in (vit, tri):
        assert a.residual < 1e-8
        gp = np.linalg.norm(a.dX[:3] - a.dX_linear[:3]) / np.linalg.norm(a.dX[:3])
        go = np.linalg.norm(a.dX[3:] - a.dX_linear[3:]) / np.linalg.norm(a.dX[3:])
        assert gp < 0.01 and go < 0.01, (gp, go)


# --------------------------------------------------------------------------- bad inputs
TINY = dict(n_samples=8, monte_carlo=0, validate_poses=0, grid=(3, 3))


@pytest.mark.parametrize("kappa", [0, 0.0, -1.5, float("nan"), float("inf")])
def test_bad_kappa(pkmt5, kappa):
    with pytest.raises(pkmerror.InputError, match="kappa"):
        run_study(pkmt5, kappa=kappa, **TINY)


@pytest.mark.parametrize("n", [1, 0, -4])
def test_too_few_samples(pkmt5, n):
    with pytest.raises(pkmerror.InputError, match="n_samples must be at least 2"):
        run_study(pkmt5, **{**TINY, "n_samples": n})


def test_unknown_error_name_in_tolerances(pkmt5):
    with pytest.raises(pkmerror.InputError, match="unknown error name 'L2.rail.qq'"):
        run_study(pkmt5, tolerances={"L2.rail.ry": 1e-3, "L2.rail.qq": 0.1}, **TINY)


def test_negative_tolerance(pkmt5):
    with pytest.raises(pkmerror.InputError, match="'L1.A1.x' is negative"):
        run_study(pkmt5, tolerances={"L1.A1.x": -0.1}, **TINY)


def test_tolerances_change_the_ranking(pkmt5):
    # a zero tolerance holds an error exactly: it can no longer be vital
    base = run_study(pkmt5, **TINY)
    top = max(labelled(base.variance, "vital"),
              key=lambda e: float(base.variance["rank_score"].sel(error=e)))
    held = run_study(pkmt5, tolerances={top: 0.0}, **TINY)
    assert top not in labelled(held.variance, "vital")
    assert float(held.variance["rank_score"].sel(error=top)) == 0.0
    assert held.options["tolerances"] == {top: 0.0}


@pytest.fixture(scope="module")
def flat_model():
    text = (MACHINES / "pkmt5.toml").read_text()
    flat = text.replace("x = [-200, 200]", "x = [0, 0]", 1)
    assert flat != text
    return pkmerror.loads_model(flat)


def test_empty_workspace_is_refused_by_name(flat_model):
    for method in ("sobol", "random", "grid"):
        with pytest.raises(pkmerror.InputError, match="empty workspace: coordinate 'x'"):
            workspace.sample(flat_model, 8, method)
    with pytest.raises(pkmerror.InputError, match="coordinate 'x'"):
        run_study(flat_model, **TINY)
