"""Conclusions that hold on any machine (issue 7): the Monte Carlo headline and its interval,
the seed's convention flagged where it cancels, ties at a classification cut, the error
dictionary; on pkmt5 and on a symmetric 6-UPS hexapod written out leg by leg."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror
from pkmerror.analysis import validation
from pkmerror.analysis.accuracy import improvement_ci
from pkmerror.cli.base import app
from pkmerror.analysis.sensitivity import classify_top, ties_factor, ties_top
from pkmerror.analysis.study import CANCEL_FRACTION, conclusions, run_study, study_tolerances

HEXAPOD = Path(__file__).with_name("models") / "hexapod6.toml"
QUANTITIES = ("dp_max", "dp_mean", "dth_max", "dth_mean")


@pytest.fixture(scope="module")
def hexapod():
    return pkmerror.load_model(HEXAPOD)


@pytest.fixture(scope="module")
def hex_study(hexapod):
    return run_study(hexapod, n_samples=128, monte_carlo=100, validate_poses=0, grid=(3, 3))


# --------------------------------------------------------------------------- the test model
def test_hexapod_model_is_a_symmetric_6ups(hexapod):
    m = hexapod
    assert m.n_errors == 42 and m.n_actuators == 6 and len(m.limbs) == 6
    assert m.error_kinds.count("length") == 42
    assert m.ik_hook is None and m.task_hook is None and m.free_names == ()
    # every leg has the same length at home (3-fold and mirror symmetry)
    q = pkmerror.inverse_kinematics(m, m.home)
    np.testing.assert_allclose(q, q[0], rtol=1e-9)
    # base joints on r = 500 at z = 0, platform joints on r = 300 at the home height 600:
    # the leg length at home follows from the geometry (base 15 deg, platform 45 deg)
    p = m.parameters
    assert (p["rb"], p["rp"], p["h"], m.home[2]) == (500.0, 300.0, 600.0, 600.0)
    B = 500 * np.array([np.cos(np.radians(15)), np.sin(np.radians(15)), 0])
    P = np.array([300 * np.cos(np.radians(45)), 300 * np.sin(np.radians(45)), 600])
    assert q[0] == pytest.approx(np.linalg.norm(P - B), rel=1e-9)
    # 3-fold symmetry: turning the platform pose by 120 deg about z permutes the legs
    X = np.array([20.0, -10.0, 610.0, np.radians(2), np.radians(-1), np.radians(3)])
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    Xr = X.copy()
    Xr[:2] = [c * X[0] - s * X[1], s * X[0] + c * X[1]]
    # (the rotation angles of the turned pose, Rz(120) R Rz(-120), in the file's x-y-z order)
    from scipy.spatial.transform import Rotation
    R = Rotation.from_euler("XYZ", X[3:]).as_matrix()
    Rz = Rotation.from_euler("z", 120, degrees=True).as_matrix()
    Xr[3:] = Rotation.from_matrix(Rz @ R @ Rz.T).as_euler("XYZ")
    q1, q2 = pkmerror.inverse_kinematics(m, X), pkmerror.inverse_kinematics(m, Xr)
    np.testing.assert_allclose(np.sort(q1), np.sort(q2), rtol=1e-9)
    np.testing.assert_allclose(q2, np.roll(q1, 2), rtol=1e-9)


def test_hexapod_emjm_matches_the_exact_model(hexapod):
    v = validation.validate(hexapod, n_poses=4, seed=3)
    assert v["worst_rel"] < 1e-6
    assert not v["zero"].any()                     # every one of the 42 errors moves the pose
    assert v["slope_position"] == pytest.approx(2.0, abs=0.1)
    assert v["slope_orientation"] == pytest.approx(2.0, abs=0.1)


# --------------------------------------------------------------------------- acceptance
def test_hexapod_headline_is_positive_with_its_interval(hex_study):
    c = conclusions(hex_study)
    for rk in ("variance", "seed"):
        assert c[rk]["headline"] == "monte_carlo"
        imp = c[rk]["improvement_pct"]
        for q in QUANTITIES:
            v = imp["vital_tenth"][q]
            lo, hi = v["ci95"]
            assert 0 < lo <= v["value"] <= hi < 100, (rk, q, v)
            # cutting errors to a tenth can only shrink each draw's pose error under a
            # linear model: no headline percentage is anywhere near -100 %
            for sc in ("vital_tenth", "trivial_tenth"):
                w = imp[sc][q]
                assert w["value"] > -100 and w["ci95"][0] > -100, (rk, sc, q, w)


def test_hexapod_all_plus_baseline_cancels_and_is_flagged(hex_study):
    c = conclusions(hex_study)
    det = c["variance"]["deterministic"]
    mc = c["variance"]["monte_carlo"]
    # the seed's all-+tolerance vector nearly cancels in orientation on this machine ...
    assert det["baseline"]["dth_max_rad"] < CANCEL_FRACTION * mc["baseline_rms"]["dth_max_rad"]
    assert det["baseline_cancels"]["dth"] is True
    # ... which is why the deterministic percentages go far below -100 %
    assert min(det["improvement_pct"]["vital_tenth"].values()) < -100
    from pkmerror.analysis.report import cancel_warnings
    w = cancel_warnings(c)
    assert len(w) >= 1 and "|dθ|" in w[-1] and "Monte Carlo" in w[-1]


def test_pkmt5_all_plus_baseline_does_not_cancel(pkmt5):
    st = run_study(pkmt5, n_samples=32, monte_carlo=40, validate_poses=0, grid=(3, 3))
    c = conclusions(st)
    assert c["variance"]["deterministic"]["baseline_cancels"] == {"dp": False, "dth": False}
    v = c["variance"]["improvement_pct"]["vital_tenth"]["dp_max"]
    assert v["ci95"][0] > 60


def test_cancellation_on_a_constructed_jacobian():
    # two errors whose columns are opposite: all-+ cancels exactly, random signs do not
    from pkmerror.analysis.accuracy import accuracy_design
    m = SimpleNamespace(name="pair", error_names=("a", "b"), error_kinds=("length", "length"), n_errors=2,
                        task_names=("x",))
    J = np.zeros((5, 6, 2))
    J[:, 0, 0], J[:, 0, 1] = 1.0, -1.0
    J[:, 3, 0], J[:, 3, 1] = 1e-3, -1e-3
    acc = accuracy_design(m, {"a": "vital", "b": "trivial"}, J=J, monte_carlo=200)
    assert float(acc["summary"].sel(scenario="baseline", map="dp_norm", stat="max")) == 0.0
    # E|U_a - U_b| max for U uniform in +-0.1: rms = 0.1 * sqrt(2/3)
    rms = float(acc["mc_rms"].sel(scenario="baseline", quantity="dp_norm_max"))
    assert rms == pytest.approx(0.1 * np.sqrt(2 / 3), rel=0.1)


# --------------------------------------------------------------------------- the interval
def test_improvement_interval_of_an_exact_ratio_is_that_ratio():
    rng = np.random.default_rng(1)
    base = rng.uniform(1, 2, size=(50, 4))
    mc = np.stack([base, 0.5 * base, 0.9 * base])
    ci = improvement_ci(mc)
    np.testing.assert_allclose(ci[1], 50.0, atol=1e-9)
    np.testing.assert_allclose(ci[2], 10.0, atol=1e-9)
    np.testing.assert_array_equal(ci, improvement_ci(mc))        # seeded: reproducible


def test_improvement_interval_covers_the_true_ratio():
    # paired draws y = 0.3 x + noise: the true improvement of the means is 100 (1 - 0.3 - 0)
    hits = 0
    for k in range(40):
        rng = np.random.default_rng(100 + k)
        x = rng.uniform(1, 3, size=(200, 1))
        y = 0.3 * x + rng.normal(0, 0.2, size=x.shape)
        ci = improvement_ci(np.stack([x, y]), resamples=500, seed=k)[1, 0]
        hits += ci[0] <= 70.0 <= ci[1]
    assert hits >= 33                                   # ~95 % of 40; binomial 1 % tail at 34


# --------------------------------------------------------------------------- ties
def test_near_tie_at_the_top_n_cut_is_marked():
    # the case: 0.046937067 is vital and 0.046937046 is not
    s = np.array([0.2, 0.15, 0.046937067, 0.046937046, 0.01, 0.005, 0.001])
    lab = classify_top(s, top=3, bottom=2)
    assert list(lab) == ["vital", "vital", "vital", "", "", "trivial", "trivial"]
    tie, cuts = ties_top(s, top=3, bottom=2)
    assert list(np.flatnonzero(tie)) == [2, 3]
    assert cuts["vital"] == pytest.approx(0.0469370565)
    assert cuts["trivial"] == pytest.approx(0.0075)
    # 2 % apart is no tie
    tie, _ = ties_top(np.array([1.0, 0.9, 0.5, 0.49, 0.1]), top=2, bottom=1)
    assert not tie[2:4].any() and not tie.any()
    tie, _ = ties_top(np.array([1.0, 0.9, 0.5, 0.498, 0.1]), top=3, bottom=1)
    assert tie[2] and tie[3] and not tie[[0, 1, 4]].any()


def test_ties_at_rounding_level_zero_scores():
    s = np.array([1.0, 0.5, 0.2, 1.1e-29, 1.8e-29, 0.0])
    tie, _ = ties_top(s, top=1, bottom=2)       # the cut falls among the exact zeros
    assert list(np.flatnonzero(tie)) == [3, 4, 5]


def test_ties_in_the_baseline_factor_mode():
    d = np.array([2.0, 2.015, 1.97, 0.2, 0.2019, 0.5, np.nan])
    tie, cuts = ties_factor(d, kappa=2.0)
    assert cuts == {"vital": 2.0, "trivial": 0.2}
    assert list(np.flatnonzero(tie)) == [0, 1, 3, 4]


def test_study_datasets_carry_ties(hex_study, hexapod):
    # the hexapod's six legs are alike: errors of the same kind on different legs score
    # within sampling noise of each other, so the cut splits near-equals and says so
    c = conclusions(hex_study)
    for rk, ds in (("variance", hex_study.variance), ("seed", hex_study.seed)):
        tie = ds["tie"].values
        assert tie.dtype == bool and tie.shape == (hexapod.n_errors,)
        assert {t["error"] for t in c[rk]["ties"]} == {
            str(e) for e, t in zip(ds["error"].values, tie) if t}
        score = ds["rank_score"].values
        cut = ds.attrs["cut_vital"]
        ct = ds.attrs["cut_trivial"]
        np.testing.assert_array_equal(tie, (np.abs(score - cut) <= 0.01 * cut)
                                      | (np.abs(score - ct) <= 0.01 * ct))
    assert c["variance"]["ties"], "the symmetric machine has ties at the variance cut"


# --------------------------------------------------------------------------- tolerances
def test_study_tolerances_default_to_the_models_own():
    m = SimpleNamespace(error_names=("a", "b", "c"), error_kinds=("length", "angle", "length"))
    np.testing.assert_allclose(study_tolerances(m), [0.1, np.radians(0.1), 0.1])
    m.tolerances = np.array([0.02, 1e-4, 0.3])
    np.testing.assert_allclose(study_tolerances(m), [0.02, 1e-4, 0.3])
    np.testing.assert_allclose(study_tolerances(m, {"c": 0.05}), [0.02, 1e-4, 0.05])
    with pytest.raises(pkmerror.InputError, match="'d'"):
        study_tolerances(m, {"d": 0.1})


# --------------------------------------------------------------------------- error dictionary
def test_every_pkmt5_error_has_a_doc(pkmt5):
    docs = pkmt5.error_docs
    assert len(docs) == 51 and all(len(d) > 20 for d in docs)
    assert len(set(d for n, d in zip(pkmt5.error_names, docs) if n.startswith("L1."))) == 17
    # the six zero-effect errors say so
    for n in ("L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out"):
        assert "no first-order effect" in docs[pkmt5.error_index(n)], n


@pytest.mark.parametrize("columns", ["40", "200"])
def test_errors_command_lists_one_plain_line_per_error(pkmt5, columns):
    res = CliRunner().invoke(app, ["errors", "pkmt5"], env={"COLUMNS": columns})
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].split() == ["error", "kind", "unit", "tolerance", "doc"]
    body = lines[1:1 + pkmt5.n_errors]
    assert lines[-1] == "51 errors (9 angle, 42 length) in pkmt5"
    for line, n, k, d in zip(body, pkmt5.error_names, pkmt5.error_kinds, pkmt5.error_docs):
        f = line.split(None, 4)
        assert f[:4] == [n, k, "deg" if k == "angle" else "mm", "0.1"], line
        assert f[4] == d
    assert "│" not in res.output and "\t" not in res.output


def test_errors_command_on_the_hexapod_and_a_bad_model(tmp_path):
    res = CliRunner().invoke(app, ["errors", str(HEXAPOD)])
    assert res.exit_code == 0 and "leg 3 length offset" in res.output
    res = CliRunner().invoke(app, ["errors", str(tmp_path / "nope.toml")])
    assert res.exit_code == 2 and "not found" in res.output and "Traceback" not in res.output
