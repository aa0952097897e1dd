"""Calibration a shop floor can trust (issue 17): robust fits, the consistency test and its
diagnoses, the machine datum, the geometry fingerprint, validation and the report.

Truth never comes from the code under test: the measurements are simulated from a known
error vector, the mistakes are made by hand (rows shifted, units swapped, another frame,
another geometry), and the validation figures are checked against closed forms written
here.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.calibration import identification as C
from pkmerror.core import kinematics as kin
from pkmerror.core import screw
from pkmerror.analysis import workspace
from pkmerror.cli.base import app

SIGMA = (0.01, 2e-5)
TOOL = "0,0,-250"
REG = screw.make_transform(screw.exp_so3(np.radians([0, 0, 30])),
                           np.array([2000.0, 100.0, -300.0]))


def run(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env=env)


def _errors(m, seed, size=0.5):
    rng = np.random.default_rng(seed)
    kinds = np.array(m.error_kinds)
    return rng.uniform(-1, 1, m.n_errors) * np.where(kinds == "angle", np.radians(size), size)


def _commands(m, n, seed, method="random"):
    return pe.inverse_kinematics(m, workspace.sample(m, n, method, seed))


def _fails(tmp_path, *args):
    """The CLI exits 2 with one plain error line and writes nothing; the line."""
    out = tmp_path / "never"
    r = run(*args, "--out", out)
    assert r.exit_code == 2, r.output
    assert not out.exists() and "Traceback" not in r.output
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1, r.output
    return err[0]


@pytest.fixture(scope="module")
def machine(pkmt5):
    g = _errors(pkmt5, 0)
    Xh = workspace.sample(pkmt5, 200, "random", 99)
    qh = pe.inverse_kinematics(pkmt5, Xh)
    return g, Xh, qh, kin.solve_fk(pkmt5, qh, g).T_ee


# --------------------------------------------------------------------------- outliers
def test_three_shifted_rows_are_named_and_do_not_spoil_the_fit(pkmt5, machine):
    """The acceptance case: 64 full poses, 3 rows shifted by 2 mm."""
    g, _, qh, Th = machine
    q = _commands(pkmt5, 64, 1)
    meas = C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=3)
    rows = [5, 20, 41]
    rng = np.random.default_rng(11)
    for r in rows:
        d = rng.normal(size=3)
        meas[r, :3, 3] += 2.0 * d / np.linalg.norm(d)
    cal = pe.calibrate(pkmt5, q, meas)                       # robust default, checked
    e = np.linalg.norm(cal.predict(qh)[:, :3, 3] - Th[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(e ** 2)) <= 0.010 and e.max() <= 0.020
    named = [o["index"] for o in cal.outliers]
    assert set(rows) <= set(named) and len(named) <= 4
    assert named == sorted(named)
    for o in cal.outliers:
        if o["index"] in rows:                               # the shift, seen in mm
            assert abs(o["residual_mm"] - 2.0) < 0.1 and o["z"] > 4
    assert cal.fit["passed"] and cal.fit["chi2_dof"] < 2
    # least squares on the same data: far worse, and its test names the outliers
    lin = pe.calibrate(pkmt5, q, meas, loss="linear", check=False)
    e_lin = np.linalg.norm(lin.predict(qh)[:, :3, 3] - Th[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(e_lin ** 2)) > 5 * np.sqrt(np.mean(e ** 2))
    assert not lin.fit["passed"] and "huber" in lin.fit["diagnosis"]
    assert all(str(r) in lin.fit["diagnosis"] for r in rows)


def test_clean_data_give_no_outliers_and_the_least_squares_answer(pkmt5, machine):
    g, _, qh, _ = machine
    q = _commands(pkmt5, 32, 2, "sobol")
    meas = C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=7)
    hub = pe.calibrate(pkmt5, q, meas)
    lin = pe.calibrate(pkmt5, q, meas, loss="linear")
    assert hub.outliers == [] and hub.fit["passed"]
    assert 0.5 < hub.fit["chi2_dof"] < 2 and 0.001 < hub.fit["p_value"] <= 1
    # nothing beyond the Huber constant: the robust fit is the least-squares fit
    np.testing.assert_allclose(hub.predict(qh[:20]), lin.predict(qh[:20]), atol=2e-4)
    assert hub.fit["rms_before"] > 100 * hub.fit["rms_after"]
    assert np.isfinite(hub.fit["condition_number"]) and hub.fit["condition_number"] > 1


def test_normalized_residual_is_the_one_variate_tail(pkmt5):
    """4 sigma means the same tail probability for 6-component and 3-component rows."""
    from scipy import stats
    from pkmerror.calibration.checks import normalized_residuals
    for k in (1, 3, 6):
        d = np.sqrt(stats.chi2.isf(stats.norm.sf(4.0) * 2, k))     # row norm at the 4-sigma tail
        r = np.zeros((1, k))
        r[0, 0] = d
        assert normalized_residuals(r, k)[0] == pytest.approx(4.0, rel=1e-9)
    assert C.huber_threshold(1) == pytest.approx(C.HUBER_C)


# --------------------------------------------------------------------------- critical cases
@pytest.fixture(scope="module")
def tracker_file(pkmt5, tmp_path_factory):
    d = tmp_path_factory.mktemp("tracker")
    g = _errors(pkmt5, 0)
    q = _commands(pkmt5, 24, 3, "sobol")
    tool = np.array([[0.0, 0.0, -250.0]])
    meas = C.simulate_measurements(pkmt5, q, g, points=tool, registration=REG, sigma=SIGMA,
                                   seed=5)
    f = d / "tracker.csv"
    f.write_text(C.format_measurements(pkmt5, q, meas, comment="tracker"))
    return f


def test_wrong_frame_exits_2_naming_the_frame(tmp_path, tracker_file):
    msg = _fails(tmp_path, "calibrate", "pkmt5", tracker_file, "--points", TOOL)
    assert "frame='unknown'" in msg and "--frame unknown" in msg
    r = run("calibrate", "pkmt5", tracker_file, "--points", TOOL, "--frame", "unknown",
            "--out", tmp_path / "cal")
    assert r.exit_code == 0, r.output
    assert "gauge: frame unknown and no datum" in r.output     # compensation's caveat


@pytest.fixture(scope="module")
def pose_data(pkmt5):
    g = _errors(pkmt5, 4, 0.3)
    q = _commands(pkmt5, 24, 5, "sobol")
    return g, q, C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=6)


def test_rotations_in_radians_exit_2_and_the_declared_unit_fixes_it(pkmt5, tmp_path,
                                                                     pose_data):
    _, q, meas = pose_data
    text = C.format_measurements(pkmt5, q, meas)
    lines = text.splitlines()
    head = lines[0].split(",")
    rot = [head.index(c) for c in ("rx", "ry", "rz")]
    out = [lines[0]]
    for ln in lines[1:]:                                     # write radians, say nothing
        f = ln.split(",")
        for j in rot:
            f[j] = f"{np.radians(float(f[j])):.12g}"
        out.append(",".join(f))
    bad = tmp_path / "rad.csv"
    bad.write_text("\n".join(out) + "\n")
    msg = _fails(tmp_path, "calibrate", "pkmt5", bad)
    assert "radians" in msg
    # the same file with its unit declared in the header, or by --units
    good = tmp_path / "rad_declared.csv"
    good.write_text("\n".join([",".join(c + " [rad]" if c in ("rx", "ry", "rz") else c
                                        for c in head)] + out[1:]) + "\n")
    r = run("calibrate", "pkmt5", good, "--out", tmp_path / "ok")
    assert r.exit_code == 0, r.output
    r = run("calibrate", "pkmt5", bad, "--units", "mm,rad", "--out", tmp_path / "ok2")
    assert r.exit_code == 0, r.output


def test_positions_in_metres_are_named(pkmt5, pose_data):
    _, q, meas = pose_data
    m_ = meas.copy()
    m_[:, :3, 3] /= 1000.0
    with pytest.raises(pe.CalibrationError, match="look like m, not mm"):
        pe.calibrate(pkmt5, q, m_)


def test_big_outliers_cli_fit_correctly_and_print_the_rows(pkmt5, tmp_path, pose_data):
    """The issue's two rows off by 100 mm."""
    g, q, meas = pose_data
    bad = meas.copy()
    bad[[3, 17], 0, 3] += 100.0
    f = tmp_path / "M.csv"
    f.write_text(C.format_measurements(pkmt5, q, bad, comment="two rows off"))
    rows = C.parse_measurements(pkmt5, f.read_text())["rows"]
    r = run("calibrate", "pkmt5", f, "--out", tmp_path / "cal")
    assert r.exit_code == 0, r.output
    line = [ln for ln in r.output.splitlines() if ln.startswith("outliers")][0]
    assert re.findall(r"row (\d+) \(", line) == [str(rows[3]), str(rows[17])]
    cal = pe.load_calibration(tmp_path / "cal" / "calibration.nc")
    qh = _commands(pkmt5, 30, 8)
    e = np.linalg.norm(cal.predict(qh)[:, :3, 3] - kin.solve_fk(pkmt5, qh, g).T_ee[:, :3, 3],
                       axis=1)
    assert e.max() < 0.05
    assert "yes" in (tmp_path / "cal" / "residuals.csv").read_text()


def test_sigma_too_small_is_named_with_its_factor(pkmt5, pose_data):
    g, q, _ = pose_data
    meas = C.simulate_measurements(pkmt5, q, g, sigma=(0.05, 1e-4), seed=6)
    with pytest.raises(pe.CalibrationError, match="sigma is too small") as exc:
        pe.calibrate(pkmt5, q, meas)
    k = float(re.search(r"factor of about ([\d.]+)", str(exc.value)).group(1))
    assert 3.5 < k < 6.5                                     # the true factor is 5
    assert exc.value.calibration is None or isinstance(exc.value.calibration, C.Calibration)


def test_tolerances_tighter_than_the_errors_warn(pkmt5):
    """The prior silently winning: true errors ~0.1 mm, tolerances 0.015 mm."""
    kinds = np.array(pkmt5.error_kinds)
    rng = np.random.default_rng(1)
    g = np.where(kinds == "angle", 0, rng.uniform(-0.1, 0.1, pkmt5.n_errors))
    q = _commands(pkmt5, 32, 1, "sobol")
    meas = C.simulate_measurements(pkmt5, q, g, sigma=SIGMA, seed=5)
    with pytest.warns(UserWarning, match="tighter than this machine's errors"):
        cal = pe.calibrate(pkmt5, q, meas,
                           prior=np.where(kinds == "angle", np.radians(0.01), 0.015))
    assert any("tolerances are tighter" in w for w in cal.warnings)


def test_near_duplicate_poses_warn_with_the_rank(pkmt5):
    rng = np.random.default_rng(2)
    q = np.repeat(_commands(pkmt5, 1, 3), 16, 0) + rng.normal(0, 1e-4, (16, 5))
    with pytest.warns(UserWarning, match="pkmerror plan"):
        cal = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, None, sigma=SIGMA),
                           check=False)
    w = [w for w in cal.warnings if "plan" in w][0]
    assert "16 of 16 poses nearly repeat another" in w
    assert re.search(r"determine \d+ of the 42 parameters", w)


# --------------------------------------------------------------------------- the machine
def test_another_geometry_is_refused(tmp_path, fivebar_path):
    m = pe.load_model(fivebar_path)
    q = _commands(m, 16, 1)
    pts = np.array([[0.0, 0.0, 0.0]])
    cal = pe.calibrate(m, q, C.simulate_measurements(m, q, _errors(m, 3, 0.2), points=pts,
                                                     sigma=SIGMA), points=pts)
    cal.save(tmp_path / "cal.nc")
    other = tmp_path / "fivebar_long.toml"
    other.write_text(fivebar_path.read_text().replace("l2 = 400.0", "l2 = 400.5"))
    m2 = pe.load_model(other)
    assert m2.error_names == m.error_names and m2.fingerprint != m.fingerprint
    with pytest.raises(pe.InputError, match="another geometry") as exc:
        pe.load_calibration(tmp_path / "cal.nc", m2)
    assert "400.5" in str(exc.value) and "400" in str(exc.value)
    r = run("ik", other, "--calibration", tmp_path / "cal.nc", "--pose", 0, 450)
    assert r.exit_code == 2 and "another geometry" in r.output and "Traceback" not in r.output
    back = pe.load_calibration(tmp_path / "cal.nc", pe.load_model(fivebar_path))
    assert back.errors == cal.errors and back.fit["passed"] == cal.fit["passed"]


def test_load_without_a_model_never_imports_a_hook(tmp_path, pkmt5):
    src = Path(pkmt5.source).read_text()
    assert "hook" in src
    f = tmp_path / "mine.toml"
    f.write_text(src)
    m = pe.load_model(f)
    q = _commands(m, 12, 2, "sobol")
    cal = pe.calibrate(m, q, C.simulate_measurements(m, q, None, sigma=SIGMA), check=False)
    cal.save(tmp_path / "cal.nc")
    with pytest.raises(pe.InputError, match="names hooks"):
        pe.load_calibration(tmp_path / "cal.nc")
    assert pe.load_calibration(tmp_path / "cal.nc", m).errors == cal.errors
    # a built-in model (its hooks are pkmerror's own) loads by its name
    cal0 = pe.calibrate(pkmt5, q, C.simulate_measurements(pkmt5, q, None, sigma=SIGMA),
                        check=False)
    cal0.save(tmp_path / "b.nc")
    assert pe.load_calibration(tmp_path / "b.nc").model.fingerprint == pkmt5.fingerprint


def test_nominal_cache_is_keyed_by_the_geometry(pkmt5, tmp_path, fivebar_path):
    q = _commands(pkmt5, 4, 1)
    C._NOMINAL_CACHE.clear()
    C.nominal_fk(pkmt5, q)
    C.nominal_fk(pe.load_model("pkmt5"), q)                 # another object, same machine
    assert len(C._NOMINAL_CACHE) == 1
    assert next(iter(C._NOMINAL_CACHE))[1] == pkmt5.fingerprint


# --------------------------------------------------------------------------- datum
def test_a_datum_makes_compensation_right_in_the_machine_frame(pkmt5, machine):
    """Tool tip by a tracker in an unknown frame, 4 fiducials at the rail-bed corners
    (0.01 mm noise): compensated commands put the true tool tip within 0.04 mm of the
    targets in the machine frame. Without them the result states its gauge."""
    g, Xh, _, _ = machine
    q = _commands(pkmt5, 64, 1)
    tool = np.array([[0.0, 0.0, -pkmt5.parameters["tool"]]])
    Treg = screw.make_transform(screw.exp_so3(np.array([0.3, -0.2, 1.0])),
                                np.array([1500.0, -300.0, 200.0]))
    meas = C.simulate_measurements(pkmt5, q, g, points=tool, registration=Treg, sigma=SIGMA,
                                   seed=4)
    base = np.array([[-200.0, -700, 0], [-200, 700, 0], [1800, -700, 0], [1800, 700, 0]])
    fid = base @ Treg[:3, :3].T + Treg[:3, 3] + \
        np.random.default_rng(8).normal(0, 0.01, base.shape)
    X = Xh[:100]
    Tx = kin.task_pose(pkmt5, X)
    target = Tx[:, :3, :3] @ tool[0] + Tx[:, :3, 3]

    def miss(cal):
        Tc = kin.solve_fk(pkmt5, pe.inverse_kinematics(pkmt5, X, errors=cal.errors), g).T_ee
        return np.linalg.norm(Tc[:, :3, :3] @ tool[0] + Tc[:, :3, 3] - target, axis=1).max()

    with_datum = pe.calibrate(pkmt5, q, meas, points=tool, frame="unknown", datum=(base, fid))
    assert miss(with_datum) <= 0.04
    assert with_datum.frame_statement.startswith("datum: 4 fiducials")
    D = np.linalg.inv(with_datum.registration) @ Treg
    assert np.linalg.norm(D[:3, 3]) < 0.05                   # the registration is fixed
    free = pe.calibrate(pkmt5, q, meas, points=tool, frame="unknown")
    assert "only up to the identified rigid motion" in free.frame_statement
    assert miss(free) > miss(with_datum)
    with pytest.raises(pe.InputError, match="non-collinear"):
        pe.calibrate(pkmt5, q, meas, points=tool, frame="unknown", datum=(base[:2], fid[:2]))
    with pytest.raises(pe.InputError, match="frame='unknown'"):
        pe.calibrate(pkmt5, q, meas, points=tool, datum=(base, fid))


# --------------------------------------------------------------------------- validation
def test_validation_figures_against_closed_forms(pkmt5, pose_data):
    """Measurements made by hand around the calibrated prediction: AP is the offset of
    the barycentre, RP = mean(l) + 3 std(l) of the distances to it."""
    g, q, meas = pose_data
    cal = pe.calibrate(pkmt5, q, meas)
    qv = _commands(pkmt5, 3, 21)
    T = cal.predict(qv)
    off = np.array([[0.03, 0, 0], [0, -0.02, 0], [0, 0, 0.01]])     # barycentre offsets, mm
    spread = [np.array([[0.004, 0, 0], [-0.004, 0, 0], [0, 0.001, 0]]), None, None]
    Q, M = [], []
    for i in range(3):
        for s in (spread[i] if spread[i] is not None else np.zeros((1, 3))):
            Ti = T[i].copy()
            Ti[:3, 3] += off[i] + s - (spread[i].mean(0) if spread[i] is not None else 0)
            Q.append(qv[i])
            M.append(Ti)
    v = cal.validate(np.array(Q), np.array(M))
    ap = [p["ap_after"] for p in v["poses"]]
    np.testing.assert_allclose(ap, np.linalg.norm(off, axis=1), atol=1e-9)
    c = spread[0] - spread[0].mean(0)
    ll = np.linalg.norm(c, axis=1)
    assert v["poses"][0]["repeats"] == 3
    assert v["poses"][0]["rp"] == pytest.approx(ll.mean() + 3 * ll.std(ddof=1), abs=1e-9)
    assert np.isnan(v["poses"][1]["rp"]) and v["repeatability"] == v["poses"][0]["rp"]
    e = np.linalg.norm(np.array(M)[:, :3, 3] - cal.predict(np.array(Q))[:, :3, 3], axis=1)
    assert v["after"]["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-9)
    assert v["after"]["max"] == pytest.approx(e.max(), rel=1e-9)
    assert v["before"]["rms"] > 1.0                          # the nominal machine misses


def test_cross_validation_and_the_validate_option(pkmt5, tmp_path, pose_data):
    g, q, meas = pose_data
    from pkmerror.calibration.identification import cross_validate
    cv = cross_validate(pkmt5, q, meas, 4)
    assert len(cv["folds"]) == 4 and cv["after"]["rms"] < 0.05 < 1.0 < cv["before"]["rms"]
    f, v = tmp_path / "M.csv", tmp_path / "V.csv"
    f.write_text(C.format_measurements(pkmt5, q, meas))
    qv = _commands(pkmt5, 6, 30)
    qv = np.concatenate([qv, qv[:2]])                        # two poses repeated
    v.write_text(C.format_measurements(pkmt5, qv, C.simulate_measurements(
        pkmt5, qv, g, sigma=SIGMA, seed=31)))
    r = run("calibrate", "pkmt5", f, "--validate", v, "--out", tmp_path / "cal",
            env={"COLUMNS": "40"})
    assert r.exit_code == 0, r.output
    assert "validation (" in r.output and "repeatability RP" in r.output
    rows = (tmp_path / "cal" / "validation.csv").read_text().splitlines()
    assert rows[0].startswith("row,repeats") and len(rows) == 1 + 6
    page = (tmp_path / "cal" / "report.html").read_text()
    assert "ISO 9283" in page and 'alt="residual_qq"' in page and 'alt="validation"' in page
    assert 'alt="combination_correlation"' in page
    assert not re.search(r'<img src="(?!data:image/png;base64,)', page)   # self-contained
    r = run("calibrate", "pkmt5", f, "--cv", 3, "--out", tmp_path / "cal3")
    assert r.exit_code == 0 and "3-fold cross-validation" in r.output
    msg = _fails(tmp_path, "calibrate", "pkmt5", f, "--cv", 1)
    assert "--cv" in msg


def test_accept_poor_fit_writes_and_carries_the_diagnosis(pkmt5, tmp_path, pose_data):
    g, q, _ = pose_data
    meas = C.simulate_measurements(pkmt5, q, g, sigma=(0.05, 1e-4), seed=6)
    f = tmp_path / "M.csv"
    f.write_text(C.format_measurements(pkmt5, q, meas))
    msg = _fails(tmp_path, "calibrate", "pkmt5", f)
    assert "sigma is too small" in msg
    r = run("calibrate", "pkmt5", f, "--accept-poor-fit", "--out", tmp_path / "cal")
    assert r.exit_code == 0, r.output
    assert "fails the consistency test" in r.output
    back = pe.load_calibration(tmp_path / "cal" / "calibration.nc")
    assert back.fit["passed"] is False and "sigma is too small" in back.fit["diagnosis"]
    assert "FAILS the consistency test" in (tmp_path / "cal" / "report.html").read_text()
    # commands computed from it say so, in one line (a good calibration says nothing)
    pose = (50, -40, -780, 8, 35)
    r = run("ik", "pkmt5", "--calibration", tmp_path / "cal", "--pose", *pose)
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.output.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and "sigma is too small" in warn[0], r.output
    good = run("calibrate", "pkmt5", f, "--sigma", "0.05,1e-4", "--out", tmp_path / "good")
    assert good.exit_code == 0, good.output
    r = run("ik", "pkmt5", "--calibration", tmp_path / "good", "--pose", *pose)
    assert r.exit_code == 0 and "warning:" not in r.output, r.output


def test_bom_and_units_in_the_header(pkmt5, pose_data):
    _, q, meas = pose_data
    text = C.format_measurements(pkmt5, q, meas)
    ref = C.parse_measurements(pkmt5, text)
    bom = C.parse_measurements(pkmt5, "\ufeff" + text)
    np.testing.assert_array_equal(bom["q"], ref["q"])
    lines = text.splitlines()
    head = ",".join(c + " [m]" if c in ("x", "y", "z") else c for c in lines[0].split(","))
    body = []
    for ln in lines[1:]:
        f = ln.split(",")
        for j in (5, 6, 7):
            f[j] = repr(float(f[j]) / 1000)
        body.append(",".join(f))
    met = C.parse_measurements(pkmt5, "\n".join([head] + body))
    np.testing.assert_allclose(met["measured"], ref["measured"], atol=1e-9)
    # actuators in metres: out of range, and the message says what they look like
    met_q = "\n".join([lines[0]] + [",".join([repr(float(v) / 1000) for v in ln.split(",")[:5]]
                                              + ln.split(",")[5:]) for ln in lines[1:]])
    with pytest.raises(pe.InputError, match="outside the actuator range.*looks like m:"):
        C.parse_measurements(pkmt5, met_q)
    with pytest.raises(pe.InputError, match="unknown unit 'furlong'"):
        C.parse_measurements(pkmt5, text.replace(",x,", ",x [furlong],", 1))
