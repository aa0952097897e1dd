"""Calibration: identification on the exact model, base parameters, planning, compensation.

The truth never comes from the code under test alone:
- ``tests/models/pkmt5_true.toml`` is a separate model file whose geometry is changed (a
  rail moved and turned, links longer / shorter, joint centres moved); the error vector of
  the nominal model it amounts to is written here by hand and checked against that file's FK;
- the acceptance cases use a random error vector of +-0.5 mm / +-0.5 deg and compare the
  calibrated model's predictions with the exact FK of the machine with those errors at
  held-out commands.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pkmerror as pe
from pkmerror.calibration import identification as C
from pkmerror.core import kinematics as kin
from pkmerror.core import screw
from pkmerror.analysis import workspace

TRUE_MODEL = Path(__file__).with_name("models") / "pkmt5_true.toml"
ZERO_EFFECT = ("L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out")
SIGMA = (0.01, 2e-5)

# pkmt5_true.toml against pkmt5.toml, in the nominal model's error semantics (mm, rad)
TRUE_ERRORS = {"L1.A1.x": 0.4, "L1.A1.z": 0.25, "L1.B1.x": 0.3,
               "L2.rail.y": 0.3, "L2.rail.z": 0.2, "L3.rail.y": 0.3, "L3.rail.z": 0.2,
               "L2.rail.rz": np.radians(0.02), "L3.rail.rz": np.radians(0.02),
               "L2.link2.len": 0.35, "L3.link2.len": 0.35,
               "L2.Cee.x": 0.1, "L2.Cee.z": -0.15, "L3.Cee.x": 0.1, "L3.Cee.z": -0.15,
               "L2.link3.len": -0.2, "L3.link3.len": -0.2}


def _random_errors(m, seed, size=0.5):
    rng = np.random.default_rng(seed)
    kinds = np.array(m.error_kinds)
    return rng.uniform(-1, 1, m.n_errors) * np.where(kinds == "angle", np.radians(size), size)


def _commands(m, n, seed, method="random"):
    return pe.inverse_kinematics(m, workspace.sample(m, n, method, seed))


def _scaled_stack(m, q):
    """Whitened, tolerance-scaled stacked EMJM (6N, n) at the nominal poses of commands q."""
    fk = kin.solve_fk(m, q)
    J = pe.emjm(m, kin.Configuration.from_joints(m, fk.q, fk.T_ee))
    tol = np.where(np.array(m.error_kinds) == "angle", np.radians(0.1), 0.1)
    w = np.array([1 / SIGMA[0]] * 3 + [1 / SIGMA[1]] * 3)
    return (J * w[None, :, None]).reshape(-1, m.n_errors) * tol


@pytest.fixture(scope="module")
def true_model():
    return pe.load_model(TRUE_MODEL)


@pytest.fixture(scope="module")
def heldout(pkmt5):
    X = workspace.sample(pkmt5, 200, "random", 99)
    return X, pe.inverse_kinematics(pkmt5, X)


def test_task_coordinates_invert_the_task_pose(pkmt5):
    X = workspace.sample(pkmt5, 30, "random", 4)
    np.testing.assert_allclose(C.task_coordinates(pkmt5, kin.task_pose(pkmt5, X)), X,
                               atol=1e-10)


# --------------------------------------------------------------------------- the truth
def test_true_model_file_is_the_stated_error_vector(pkmt5, true_model):
    q = _commands(pkmt5, 6, 5)
    Tt = kin.solve_fk(true_model, q).T_ee
    np.testing.assert_allclose(kin.solve_fk(pkmt5, q, TRUE_ERRORS).T_ee, Tt, atol=1e-9)
    assert np.max(np.abs(kin.solve_fk(pkmt5, q).T_ee - Tt)) > 0.3


def test_recovers_the_true_machine_in_the_identifiable_subspace(pkmt5, true_model, heldout):
    q = _commands(pkmt5, 32, 1, "sobol")
    meas = C.simulate_measurements(pkmt5, q, model_true=true_model, sigma=SIGMA, seed=2)
    cal = pe.calibrate(pkmt5, q, meas)
    g_true = pkmt5.error_vector(TRUE_ERRORS)
    # every combination the data determine well, against its true value, in posterior std
    cov = cal.covariance.values
    params = list(cal.covariance["param"].values)
    checked = 0
    for combo in cal.combinations:
        a = np.zeros(len(params))
        for nm, c in combo.items():
            a[params.index(nm)] = c
        sd = np.sqrt(a @ cov @ a)
        prior_sd = np.sqrt(np.sum((a * cal.identifiability["prior_std"].values) ** 2))
        if sd < 0.1 * prior_sd:
            est = a @ cal.error_vector
            tru = a @ g_true
            assert abs(est - tru) < 4.5 * sd, (combo, est, tru, sd)
            checked += 1
    assert checked >= 10
    # held-out: predictions against the true model file's FK at new commands
    Tp = cal.predict(heldout[1][:60])
    Tt = kin.solve_fk(true_model, heldout[1][:60]).T_ee
    e = np.linalg.norm(Tp[:, :3, 3] - Tt[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(e ** 2)) < 0.01
    assert cal.residuals["before"].size == cal.residuals["after"].size == 32 * 6


# --------------------------------------------------------------------------- acceptance
@pytest.fixture(scope="module")
def acceptance(pkmt5, heldout):
    g = _random_errors(pkmt5, 0)
    q = _commands(pkmt5, 64, 1)
    Th = kin.solve_fk(pkmt5, heldout[1], g).T_ee
    return g, q, Th


def test_full_poses_64_base_frame(pkmt5, heldout, acceptance):
    g, q, Th = acceptance
    Tn = kin.solve_fk(pkmt5, heldout[1]).T_ee
    before = np.linalg.norm(Tn[:, :3, 3] - Th[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(before ** 2)) > 2.0            # the errors matter (mm)
    cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=3))
    Tp = cal.predict(heldout[1])
    dp = np.linalg.norm(Tp[:, :3, 3] - Th[:, :3, 3], axis=1)
    dth = np.linalg.norm(screw.log_so3(Tp[:, :3, :3] @ np.swapaxes(Th[:, :3, :3], 1, 2)), axis=1)
    assert np.sqrt(np.mean(dp ** 2)) <= 0.008
    assert dp.max() <= 0.02
    assert np.sqrt(np.mean(dth ** 2)) <= 2e-5
    # compensation: commands for the identified machine drive the true machine to X
    X = heldout[0][:100]
    qc = pe.inverse_kinematics(pkmt5, X, errors=cal.errors)
    Tc = kin.solve_fk(pkmt5, qc, g).T_ee
    Tx = kin.task_pose(pkmt5, X)
    assert np.max(np.linalg.norm(Tc[:, :3, 3] - Tx[:, :3, 3], axis=1)) <= 0.02
    q0 = pe.inverse_kinematics(pkmt5, X)
    T0 = kin.solve_fk(pkmt5, q0, g).T_ee
    assert np.max(np.linalg.norm(T0[:, :3, 3] - Tx[:, :3, 3], axis=1)) > 1.0


def test_tool_tip_in_unknown_tracker_frame_64(pkmt5, heldout, acceptance):
    g, q, Th = acceptance
    tool = np.array([[0.0, 0.0, -pkmt5.parameters["tool"]]])
    Treg = screw.make_transform(screw.exp_so3(np.array([0.3, -0.2, 1.0])),
                                np.array([1500.0, -300.0, 200.0]))
    meas = C.simulate_measurements(pkmt5, q, g, points=tool, registration=Treg, sigma=SIGMA,
                                   seed=4)
    cal = pe.calibrate(pkmt5, q, meas, points=tool, frame="unknown")
    P = cal.predict(heldout[1])[:, 0]
    Pt = (Th[:, :3, :3] @ tool[0] + Th[:, :3, 3]) @ Treg[:3, :3].T + Treg[:3, 3]
    e = np.linalg.norm(P - Pt, axis=1)
    assert np.sqrt(np.mean(e ** 2)) <= 0.015
    assert e.max() <= 0.04
    assert cal.predict(heldout[1][:3]).shape == (3, 1, 3)


# --------------------------------------------------------------------------- base params
def test_base_parameters_against_the_stacked_emjm(pkmt5):
    q = _commands(pkmt5, 24, 7, "sobol")
    g = _random_errors(pkmt5, 1, 0.1)
    cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=1))
    idn = cal.identifiability
    A = _scaled_stack(pkmt5, q)
    U, s, Vt = np.linalg.svd(A)
    rank = int(np.sum(s > 1e-10 * s[0]))
    assert idn.attrs["rank"] == rank == np.linalg.matrix_rank(A, tol=1e-10 * s[0])
    assert rank < pkmt5.n_errors - len(ZERO_EFFECT)         # some errors only combine
    null = Vt[rank:].T                                         # (n, n - rank)
    status = dict(zip(idn["error"].values, idn["status"].values))
    colnorm = np.linalg.norm(A, axis=0)
    for j, name in enumerate(pkmt5.error_names):
        if colnorm[j] <= 1e-10 * s[0]:
            want = "unidentifiable"
        elif np.linalg.norm(null[j]) < 1e-6:
            want = "identifiable"
        else:
            want = "combined"
        assert status[name] == want, name
    for name in ZERO_EFFECT:
        assert status[name] == "unidentifiable"
        # the prior keeps what the data cannot see at 0, with its prior std
        assert abs(cal.errors[name]) < 1e-6
        assert idn["std_ratio"].sel(error=name) > 0.999
    combined = [n for n, st in status.items() if st == "combined"]
    for name in combined:
        text = str(idn["combination"].sel(error=name).values)
        assert name in text and any(o in text for o in combined if o != name)


def test_repeated_noise_spread_matches_the_covariance(pkmt5):
    """20 noise draws at the same poses: the spread of the well-determined combinations
    (eigenvectors of the posterior) against the std the calibration reports."""
    q = _commands(pkmt5, 16, 3, "sobol")
    g = _random_errors(pkmt5, 2, 0.05)
    cals = [pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=s))
            for s in range(20)]
    tol = cals[0].identifiability["prior_std"].values
    cov = cals[0].covariance.values / np.outer(tol, tol)          # scaled units
    ev, V = np.linalg.eigh(cov)
    good = ev < 0.2 ** 2                                           # data dominate the prior
    assert good.sum() >= 20
    Z = np.array([(c.error_vector / tol) @ V[:, good] for c in cals])
    ratio = Z.std(0, ddof=1) / np.sqrt(ev[good])
    # all together within 15 %; each within 35 % (a std from 20 draws is itself uncertain
    # by about 16 %; these draws give 0.71 ... 1.24 over 23 combinations, rms 0.98)
    assert abs(np.sqrt(np.mean(ratio ** 2)) - 1) <= 0.15, ratio
    assert np.all((ratio > 0.65) & (ratio < 1.35)), ratio


# --------------------------------------------------------------------------- variants
def test_exact_and_nominal_jacobians_agree(pkmt5):
    names = [n for n in pkmt5.error_names if n.startswith(("L1.", "L2."))]
    keep = np.isin(pkmt5.error_names, names)
    g = _random_errors(pkmt5, 5, 0.3) * keep
    q = _commands(pkmt5, 10, 8, "sobol")
    meas = C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=9)
    a = pe.calibrate(pkmt5, q, meas, jacobian="exact", errors=names)
    b = pe.calibrate(pkmt5, q, meas, jacobian="nominal", errors=names)
    qh = _commands(pkmt5, 20, 10)
    assert np.max(np.abs(a.predict(qh)[:, :3, 3] - b.predict(qh)[:, :3, 3])) < 2e-3
    # the exact Jacobian's posterior std is within a few percent of the first-order one
    ra = a.identifiability["posterior_std"].values / b.identifiability["posterior_std"].values
    assert np.all(np.abs(ra - 1) < 0.05)


def test_three_targets_with_offsets_in_an_unknown_frame(pkmt5):
    g = _random_errors(pkmt5, 6, 0.2)
    q = _commands(pkmt5, 24, 11, "sobol")
    nominal = np.array([[0, 0, -250.0], [80, 0, -100.0], [0, 80, -100.0]])
    true_pts = nominal + np.array([[0.2, -0.1, 0.3], [-0.2, 0.1, 0.0], [0.1, 0.2, -0.2]])
    Treg = screw.make_transform(screw.rotz(0.7) @ screw.rotx(0.1), np.array([2000., 500, -100]))
    meas = C.simulate_measurements(pkmt5, q, g, points=true_pts, registration=Treg,
                                   sigma=SIGMA, seed=12)
    cal = pe.calibrate(pkmt5, q, meas, points=nominal, frame="unknown", identify_points=True)
    qh = _commands(pkmt5, 40, 13)
    Th = kin.solve_fk(pkmt5, qh, g).T_ee
    Pt = (np.einsum("nij,kj->nki", Th[:, :3, :3], true_pts) + Th[:, None, :3, 3]) \
        @ Treg[:3, :3].T + Treg[:3, 3]
    e = np.linalg.norm(cal.predict(qh) - Pt, axis=-1)
    assert np.sqrt(np.mean(e ** 2)) < 0.015
    # without the offsets identified the same data fit worse
    cal0 = pe.calibrate(pkmt5, q, meas, points=nominal, frame="unknown", check=False)
    assert cal0.info["cost"] > 1.5 * cal.info["cost"]
    # ... so much worse that the consistency test fails, and names the offsets
    assert cal.fit["passed"] and not cal0.fit["passed"]
    assert "--identify-points" in cal0.fit["diagnosis"]
    with pytest.raises(pe.CalibrationError, match="identify-points"):
        pe.calibrate(pkmt5, q, meas, points=nominal, frame="unknown")
    assert "reg.x" in list(cal.covariance["param"].values)


def test_the_instrument_frame_does_not_matter(pkmt5):
    """The same measurements seen from two tracker placements: with frame="unknown" the
    identified errors agree and the registrations differ by exactly the change of frame."""
    g = _random_errors(pkmt5, 8, 0.2)
    q = _commands(pkmt5, 16, 16, "sobol")
    tool = np.array([[0, 0, -250.0], [60, 0, -200.0]])
    A = screw.make_transform(screw.exp_so3(np.array([0.2, 0.1, -0.4])), np.array([900., 50, 10]))
    B = screw.make_transform(screw.exp_so3(np.array([-1.0, 0.3, 2.0])), np.array([-40., 3000, 700]))
    PA = C.simulate_measurements(pkmt5, q, g, points=tool, registration=A, sigma=SIGMA, seed=3)
    PB = PA @ (B @ np.linalg.inv(A))[:3, :3].T + (B @ np.linalg.inv(A))[:3, 3]
    ca = pe.calibrate(pkmt5, q, PA, points=tool, frame="unknown")
    cb = pe.calibrate(pkmt5, q, PB, points=tool, frame="unknown")
    np.testing.assert_allclose(ca.error_vector, cb.error_vector, atol=1e-6)
    np.testing.assert_allclose(cb.registration, B @ np.linalg.inv(A) @ ca.registration,
                               atol=1e-6)
    np.testing.assert_allclose(ca.residuals["after"].values, np.einsum(
        "ij,nkj->nki", (A @ np.linalg.inv(B))[:3, :3],
        cb.residuals["after"].values.reshape(16, 2, 3)).reshape(16, 6), atol=1e-7)


def test_full_poses_in_an_unknown_frame(pkmt5):
    g = _random_errors(pkmt5, 9, 0.3)
    q = _commands(pkmt5, 20, 17, "sobol")
    A = screw.make_transform(screw.exp_so3(np.array([0.5, -0.3, 2.5])), np.array([1e3, -2e3, 5.]))
    cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, registration=A,
                                                         sigma=SIGMA, seed=4), frame="unknown")
    qh = _commands(pkmt5, 30, 18)
    Tt = A @ kin.solve_fk(pkmt5, qh, g).T_ee
    Tp = cal.predict(qh)
    rms = np.sqrt(np.mean(np.sum((Tp[:, :3, 3] - Tt[:, :3, 3]) ** 2, 1)))
    dth = screw.log_so3(Tp[:, :3, :3] @ np.swapaxes(Tt[:, :3, :3], 1, 2))
    assert np.sqrt(np.mean(np.sum(dth ** 2, 1))) < 3e-5
    # the same data in the base frame: about as good (20 poses: ~10 um); a rigid motion of
    # the base is the registration's, so fewer errors are identifiable in an unknown frame
    base = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=4))
    Tb = base.predict(qh)
    Pb = Tb[:, :3, 3] @ A[:3, :3].T + A[:3, 3]                  # into the instrument frame
    rms_b = np.sqrt(np.mean(np.sum((Pb - Tt[:, :3, 3]) ** 2, 1)))
    assert rms < 0.02 and rms < 1.5 * rms_b, (rms, rms_b)
    assert cal.identifiability.attrs["rank"] - 6 < base.identifiability.attrs["rank"]


def test_save_and_load(pkmt5, tmp_path):
    l2 = [n for n in pkmt5.error_names if n.startswith("L2.")]
    g = _random_errors(pkmt5, 7, 0.2) * np.isin(pkmt5.error_names, l2)
    q = _commands(pkmt5, 10, 14, "sobol")
    cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=1),
                       errors=l2)
    cal.save(tmp_path / "cal.nc")
    back = pe.load_calibration(tmp_path / "cal.nc")
    qh = _commands(pkmt5, 5, 15)
    np.testing.assert_allclose(back.predict(qh), cal.predict(qh), atol=1e-12)
    assert back.combinations == cal.combinations
    assert list(back.identifiability["status"].values) == list(cal.identifiability["status"].values)
    doc = tomllib.loads((tmp_path / "cal.toml").read_text())["errors"]
    for n, k in zip(pkmt5.error_names, pkmt5.error_kinds):
        want = np.degrees(cal.errors[n]) if k == "angle" else cal.errors[n]
        assert doc[n] == pytest.approx(want, rel=1e-8, abs=1e-15)
    # only the L2 errors moved
    assert all(v == 0 for n, v in cal.errors.items() if not n.startswith("L2."))


# --------------------------------------------------------------------------- planning
def test_planned_poses_beat_random_poses(pkmt5):
    plan = pe.plan_measurements(pkmt5, 20, candidates=256)
    assert plan["X"].shape == (20, 5) and plan["q"].shape == (20, 5)
    assert plan.attrs["value"] > max(plan.attrs["random_values"])
    lo, hi = pkmt5.workspace_lower, pkmt5.workspace_upper
    assert np.all((plan["X"].values >= lo) & (plan["X"].values <= hi))
    g = _random_errors(pkmt5, 0)
    qh = _commands(pkmt5, 50, 99)
    Th = kin.solve_fk(pkmt5, qh, g).T_ee
    qp = plan["q"].values

    def held(q, seed):
        cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=seed))
        return np.sqrt(np.mean(np.sum((cal.predict(qh)[:, :3, 3] - Th[:, :3, 3]) ** 2, 1)))

    # 5 noise draws here (10 in benchmarks/bench_calibration.py, which asks for >= 8)
    wins = sum(held(qp, k) < held(_commands(pkmt5, 20, 100 + k), k) for k in range(5))
    assert wins >= 4


@pytest.mark.parametrize("criterion", ["E", "O1"])
def test_other_criteria_beat_random(pkmt5, criterion):
    # 20 poses: with 8 the smallest eigenvalue is the unit prior's for every
    # design, E equals 1 to 1e-10 and the comparison was one of rounding
    plan = pe.plan_measurements(pkmt5, 20, candidates=128, criterion=criterion)
    assert plan.attrs["value"] > max(plan.attrs["random_values"])


# --------------------------------------------------------------------------- bad input
def test_bad_arguments_are_refused(pkmt5):
    q = _commands(pkmt5, 4, 1)
    meas = C.simulate_measurements(pkmt5, q, None, sigma=SIGMA)
    with pytest.raises(pe.InputError, match="shape"):
        pe.calibrate(pkmt5, q[:, :3], meas)
    with pytest.raises(pe.InputError, match=r"\(4, 4, 4\)"):
        pe.calibrate(pkmt5, q, meas[:3])
    bad = meas.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(pe.InputError, match="measurement 2"):
        pe.calibrate(pkmt5, q, bad)
    with pytest.raises(pe.InputError, match="frame"):
        pe.calibrate(pkmt5, q, meas, frame="tracker")
    with pytest.raises(pe.InputError, match="sigma"):
        pe.calibrate(pkmt5, q, meas, sigma=(0.01, -1))
    with pytest.raises(pe.InputError, match="L9.x"):
        pe.calibrate(pkmt5, q, meas, errors=["L9.x"])
    with pytest.raises(pe.InputError, match="L2.rail.y"):
        pe.calibrate(pkmt5, q, meas, prior={"L2.rail.y": -0.1})
    with pytest.raises(pe.InputError, match="L2.rail.y"):
        pe.calibrate(pkmt5, q, meas, prior={"L2.rail.y": 0.0}, errors=["L2.rail.y"])
    with pytest.raises(pe.InputError, match="L9.x"):
        pe.calibrate(pkmt5, q, meas, prior={"L9.x": 0.1})
    # a zero prior std holds that error at 0, as a zero tolerance does elsewhere
    g = np.zeros(pkmt5.n_errors)
    g[pkmt5.error_index("L2.rail.y")] = 0.3
    cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA),
                       prior={"L2.rail.y": 0.0})
    assert cal.errors["L2.rail.y"] == 0.0
    assert "L2.rail.y" not in list(cal.identifiability["error"].values)
    with pytest.raises(pe.InputError, match="criterion"):
        pe.plan_measurements(pkmt5, 4, candidates=16, criterion="A")


def test_any_model_the_format_describes(fivebar_path):
    """Nothing is pkmt5-specific: the planar five-bar, calibrated from its tool point."""
    m = pe.load_model(fivebar_path)
    g = _random_errors(m, 3, 0.2)
    q = _commands(m, 24, 1)
    pts = np.array([[0.0, 0.0, 0.0]])
    cal = pe.calibrate(m, q, C.simulate_measurements(m, q, g, points=pts, sigma=SIGMA, seed=2),
                       points=pts)
    qh = _commands(m, 30, 2)
    Th = kin.solve_fk(m, qh, g).T_ee
    e = np.linalg.norm(cal.predict(qh)[:, 0] - Th[:, :3, 3], axis=1)
    e0 = np.linalg.norm(kin.solve_fk(m, qh).T_ee[:, :3, 3] - Th[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(e ** 2)) < 0.02 < 0.5 * np.sqrt(np.mean(e0 ** 2))


@settings(derandomize=True, max_examples=2, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), size=st.floats(0.05, 0.5))
def test_noise_free_data_give_the_machine_back(pkmt5, seed, size):
    """Exact measurements (no noise, tiny sigma): the nonlinear identification reproduces the
    machine at new commands far below any measurement noise, for errors up to 0.5 mm / deg."""
    g = _random_errors(pkmt5, seed, size)
    q = _commands(pkmt5, 24, 5, "sobol")
    cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, g, sigma=(0, 0)),
                       sigma=(1e-5, 1e-8))
    qh = _commands(pkmt5, 20, 6)
    Th = kin.solve_fk(pkmt5, qh, g).T_ee
    assert np.max(np.abs(cal.predict(qh)[:, :3, 3] - Th[:, :3, 3])) < 1e-3
