"""Tolerance allocation (pkmerror.tolerancing.allocation): the closed-form optimum, exact-model
feasibility, monotonicity, invariance under renaming / reordering, the deterministic form of
the chance constraint, the verification loop, errors, and the tolerances file."""
from __future__ import annotations

import math
import os
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

import pkmerror as pe
from pkmerror.tolerancing import allocation as tl
from pkmerror.analysis import workspace
from pkmerror.errors import ConvergenceError, InputError

FAST = dict(n_samples=32, k_worst=3, n_verify=200)
ZERO_EFFECT = ("L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out")


@pytest.fixture(scope="module")
def fivebar(fivebar_path):
    return pe.load_model(fivebar_path)


def _tref(m):
    return np.array([0.1 if k == "length" else math.radians(0.1) for k in m.error_kinds])


# --------------------------------------------------------------------------- closed form
def test_closed_form_single_pose_rms_problem():
    """min sum w_i r_i / t_i  s.t.  sum a_i t_i^2 <= b has t_i = lam (w_i r_i / a_i)^(1/3)
    (stationarity of the Lagrangian), lam fixed by the active constraint."""
    rng = np.random.default_rng(3)
    n = 12
    tref = rng.uniform(0.05, 0.2, n)
    w = rng.uniform(0.5, 3.0, n)
    a = rng.uniform(0.1, 5.0, n)            # coefficient of t_i^2
    b = 1e-4
    # the row in multiples r = t / t_ref: sum a_i tref_i^2 r_i^2 <= b
    for solver in ("scipy", "cvxpy"):
        r, _ = tl.solve_allocation((a * tref ** 2)[None], [b], tref, w, "reciprocal",
                                   (1e-3, 1e3), solver)
        t = r * tref
        shape = (w * tref / a) ** (1 / 3)
        lam = math.sqrt(b / np.sum(a * shape ** 2))
        np.testing.assert_allclose(t, lam * shape, rtol=2e-3, err_msg=solver)


def test_closed_form_through_the_api(fivebar):
    """The whole pipeline at one pose, position target only, wide bounds: the constraint is
    kappa^2 sum_i |J_p,i|^2 / 3 t_i^2 <= T^2 with kappa = z_{1 - (1-c)/2}."""
    X = fivebar.home[None]
    J = pe.emjm(fivebar, X)
    c, T = 0.99, 0.05
    a = np.sum(J[0, :3] ** 2, axis=0) / 3 * norm.ppf(1 - (1 - c) / 2) ** 2
    w = {nm: 1.0 + 0.25 * i for i, nm in enumerate(fivebar.error_names)}
    ds = pe.allocate_tolerances(fivebar, T, None, confidence=c, weights=w, bounds=(1e-4, 1e4),
                                X=X, k_worst=1, n_verify=200)
    wv = np.array(list(w.values()))
    tref = _tref(fivebar)
    moving = a > 1e-12 * a.max()
    shape = (wv * tref / np.where(moving, a, 1)) ** (1 / 3)
    lam = math.sqrt(T ** 2 / np.sum(a[moving] * shape[moving] ** 2))
    np.testing.assert_allclose(ds["tolerance"].values[moving], lam * shape[moving], rtol=2e-3)
    assert np.all(ds["at_bound"].values[~moving] == "upper")
    assert float(ds["verified_fraction"].sel(scheme="optimal")[0]) >= c


# --------------------------------------------------------------------------- the bound
@settings(derandomize=True, max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.99, 0.9973, 0.99865]))
def test_rank_one_normal_bound_is_conservative_on_the_linear_model(s, c):
    """P(|J e| > kappa RMS) <= 1 - c for random J (3 x n), e uniform or normal, with
    kappa = z_{1-(1-c)/2}: sampled directly, independent of the allocation code."""
    rng = np.random.default_rng(s)
    n = int(rng.integers(1, 30))
    Jp = rng.standard_normal((3, n)) * rng.lognormal(0, 1.5, n)
    Jp[int(rng.integers(3))] *= rng.uniform(0, 1)      # anisotropic covariances
    kappa = norm.ppf(1 - (1 - c) / 2)
    D = 60_000
    for dist, var in (("uniform", 1 / 3), ("normal", 1 / 9)):
        t = rng.uniform(0.5, 2.0, n)
        e = (rng.uniform(-1, 1, (D, n)) if dist == "uniform"
             else rng.standard_normal((D, n)) / 3) * t
        rms = math.sqrt(np.sum(Jp ** 2 * var * t ** 2))
        frac_out = np.mean(np.linalg.norm(e @ Jp.T, axis=1) > kappa * rms)
        # 4 binomial standard deviations of slack for the sampling noise
        assert frac_out <= (1 - c) + 4 * math.sqrt((1 - c) / D), (dist, n, frac_out)


def test_verification_is_a_binomial_test():
    # 4,000 draws at 0.9973: 10.8 expected outside; 20 or more is significant at 1 %
    assert not tl.rejects(1 - 19 / 4000, 4000, 0.9973)
    assert tl.rejects(1 - 20 / 4000, 4000, 0.9973)
    assert not tl.rejects(1.0, 10, 0.9973)
    assert tl.rejects(0.5, 10, 0.9973)


def test_quantile_factor_and_variance_coefficients():
    assert tl.quantile_factor(0.0027) == pytest.approx(3.0, abs=2e-3)
    J = np.zeros((1, 6, 2))
    J[0, :3, 0] = [3, 0, 4]
    J[0, 3:, 1] = [0, 2, 0]
    ap, ao = tl.variance_coefficients(J, "uniform")
    np.testing.assert_allclose(ap, [[25 / 3, 0]])
    np.testing.assert_allclose(ao, [[0, 4 / 3]])
    ap, _ = tl.variance_coefficients(J, "normal")
    np.testing.assert_allclose(ap, [[25 / 9, 0]])


# --------------------------------------------------------------------------- the draws' law
@pytest.mark.parametrize("distribution, var_per_t2", [("uniform", 1 / 3), ("normal", 1 / 9)])
def test_verification_draws_follow_the_stated_law(fivebar, distribution, var_per_t2):
    """The exact Monte Carlo's mean |dp|^2 at the worst pose equals the linear model's
    sum_i |J_p,i|^2 Var(g_i): Var = t^2 / 3 for uniform in +-t, (t / 3)^2 for normal (the
    tolerances are small, so the exact model is linear to well under the 10 % allowed, and
    4,000 draws give a few % of sampling error). The Dataset states the law."""
    ds = pe.allocate_tolerances(fivebar, 0.05, 2e-4, n_samples=32, k_worst=1, n_verify=4000,
                                distribution=distribution)
    t, X = ds["tolerance"].values, ds["worst_X"].sel(scheme="optimal").values[:1]
    J = np.asarray(pe.emjm(fivebar, X))[0]
    linear = float(np.sum(J[:3] ** 2, axis=0) @ (var_per_t2 * t ** 2))
    exact = float(np.mean(ds["mc_dp"].sel(scheme="optimal").values ** 2))
    assert exact == pytest.approx(linear, rel=0.1)
    law = {"uniform": "uniform in [-t_i, +t_i]", "normal": "sigma t_i / 3"}[distribution]
    assert law in ds.attrs["verification_law"]


# --------------------------------------------------------------------------- feasibility
def test_result_is_feasible_by_independent_exact_monte_carlo(fivebar):
    c = 0.99
    ds = pe.allocate_tolerances(fivebar, 0.05, 2e-4, confidence=c, **FAST)
    t = ds["tolerance"].values
    X = ds["X"].values
    idx = list(ds["worst_index"].sel(scheme="optimal").values) + [0, 7, 19]
    rng = np.random.default_rng(12345)       # draws independent of the allocation's
    D = 400
    for i in idx:
        G = rng.uniform(-1, 1, (D, fivebar.n_errors)) * t
        dX = pe.pose_error(fivebar, np.repeat(X[i:i + 1], D, 0), G)
        ok = (np.linalg.norm(dX[:, :3], axis=1) <= 0.05) & (np.linalg.norm(dX[:, 3:], axis=1)
                                                           <= 2e-4)
        assert ok.mean() >= c, (i, ok.mean())
    # the comparison designs are verified too, and cost more
    assert np.all(ds["verified_fraction"].values >= c)
    assert float(ds["total_cost"]) <= float(ds["seed_recipe_cost"]) * (1 + 1e-9)
    assert float(ds["total_cost"]) <= float(ds["uniform_cost"]) * (1 + 1e-9)


def test_pkmt5_reduced_acceptance(pkmt5):
    """The acceptance case on a smaller sample (the full one: the test below and
    benchmarks/bench_allocate.py): verified >= 0.995 at the 5 worst poses, at most 0.6 of
    the uniform cost, zero-effect errors at the upper bound."""
    ds = pe.allocate_tolerances(pkmt5, 0.05, 2e-4, n_samples=128, n_verify=600)
    _acceptance(ds, pkmt5)


def _acceptance(ds, m):
    assert np.all(ds["verified_fraction"].sel(scheme="optimal").values >= 0.995)
    assert np.all(ds["verified_fraction"].sel(scheme="uniform").values >= 0.995)
    assert float(ds["total_cost"]) <= 0.6 * float(ds["uniform_cost"])
    # the zero-effect errors: their EMJM columns vanish, and they sit at the upper bound
    J = pe.emjm(m, ds["X"].values[:16])
    for name in ZERO_EFFECT:
        i = m.error_names.index(name)
        assert np.abs(J[:, :, i]).max() < 1e-9
        assert ds["at_bound"].sel(error=name).item() == "upper"
        assert ds["multiple"].sel(error=name).item() == pytest.approx(10.0)


@pytest.mark.skipif(os.environ.get("PKMERROR_ACCEPTANCE") != "1",
                    reason="ACCEPTANCE CASE (about 15-40 s): run with PKMERROR_ACCEPTANCE=1 "
                           "or benchmarks/bench_allocate.py")
def test_pkmt5_full_acceptance_case(pkmt5):
    ds = pe.allocate_tolerances(pkmt5, 0.05, 2e-4, confidence=0.9973)
    assert ds.sizes["draw"] >= 4000 and ds.sizes["rank"] == 5
    _acceptance(ds, pkmt5)


# --------------------------------------------------------------------------- monotonicity
@settings(derandomize=True, max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_tighter_target_never_costs_less_linear_stage(s):
    rng = np.random.default_rng(s)
    n, R = int(rng.integers(2, 12)), int(rng.integers(1, 40))
    B = rng.uniform(0, 1, (R, n)) * (rng.uniform(0, 1, (R, n)) < 0.7)
    tref = np.ones(n)
    costs = []
    for b in (4.0, 1.0, 0.25, 0.05):
        r, _ = tl.solve_allocation(B, np.full(R, b), tref, None, "reciprocal", (0.01, 10.0))
        assert np.all(B @ r ** 2 <= b * (1 + 1e-9))
        costs.append(np.sum(1 / r))
    assert all(c2 >= c1 * (1 - 1e-6) for c1, c2 in zip(costs, costs[1:])), costs


def test_tighter_target_never_costs_less(fivebar):
    costs = [float(pe.allocate_tolerances(fivebar, T, 2e-4, **FAST)["total_cost"])
             for T in (0.08, 0.05, 0.03)]
    assert costs[0] <= costs[1] <= costs[2], costs
    assert costs[0] < costs[2]


# --------------------------------------------------------------------------- invariance
def _renamed_reordered(path):
    text = path.read_text()
    text = re.sub(r'\{ name = "([^"]+)"', r'{ name = "z_\1"', text)
    # each limb's error vector in reverse order
    orders = {"LA": ["A.x", "A.y", "R1.zero", "link1.len", "link2.len"],
              "LB": ["B.x", "B.y", "R1.zero", "link1.len", "link2.len"]}
    for limb, names in orders.items():
        rev = ", ".join(f'"z_{n}"' for n in reversed(names))
        text = text.replace(f'name = "{limb}"\n', f'name = "{limb}"\norder = [{rev}]\n', 1)
    return text


def test_invariant_under_renaming_and_reordering(fivebar, fivebar_path):
    m2 = pe.loads_model(_renamed_reordered(fivebar_path))
    assert set(m2.error_names) == {f"{n.split('.', 1)[0]}.z_{n.split('.', 1)[1]}"
                                   for n in fivebar.error_names}
    assert [n.replace("z_", "") for n in m2.error_names] != list(fivebar.error_names)
    X = workspace.sample(fivebar, 32, "sobol", 0)
    a = pe.allocate_tolerances(fivebar, 0.05, 2e-4, X=X, k_worst=3, n_verify=200)
    b = pe.allocate_tolerances(m2, 0.05, 2e-4, X=X, k_worst=3, n_verify=200)
    assert a.attrs["rounds"] == b.attrs["rounds"] == 1     # no tightening: the same problem
    for nm in fivebar.error_names:
        limb, rest = nm.split(".", 1)
        assert b["tolerance"].sel(error=f"{limb}.z_{rest}").item() == pytest.approx(
            a["tolerance"].sel(error=nm).item(), rel=1e-3)
    assert float(b["total_cost"]) == pytest.approx(float(a["total_cost"]), rel=1e-5)
    assert float(b["uniform_cost"]) == pytest.approx(float(a["uniform_cost"]), rel=1e-9)


# --------------------------------------------------------------------------- the loop
def test_a_failed_verification_tightens_that_pose_and_repeats(fivebar, monkeypatch):
    real = tl.verify_exact
    calls = []

    def fail_first(m, X, t, Tp, To, xi, ik=None):
        out = real(m, X, t, Tp, To, xi, ik)
        calls.append(X.copy())
        if len(calls) == 1:                  # the optimum's first check fails at its worst
            out["fraction"] = out["fraction"].copy()
            out["fraction"][0] = 0.5
        return out

    X = workspace.sample(fivebar, 32, "sobol", 0)
    base = pe.allocate_tolerances(fivebar, 0.05, 2e-4, X=X, k_worst=3, n_verify=200)
    monkeypatch.setattr(tl, "verify_exact", fail_first)
    ds = pe.allocate_tolerances(fivebar, 0.05, 2e-4, X=X, k_worst=3, n_verify=200)
    first = int(base["worst_index"].sel(scheme="optimal")[0])
    assert ds.attrs["rounds"] == 2
    assert ds["tightening"].values[first] == pytest.approx(0.9)
    assert np.sum(ds["tightening"].values < 1) == 1
    # the tightened pose now holds 0.9 of the target on the linear bound, and it costs more
    J = pe.emjm(fivebar, X[first:first + 1])
    ap, ao = tl.variance_coefficients(J)
    k = norm.ppf(1 - 0.0027 / 4)
    u = ds["tolerance"].values ** 2
    assert k * math.sqrt(ap[0] @ u) <= 0.9 * 0.05 * (1 + 1e-6)
    assert k * math.sqrt(ao[0] @ u) <= 0.9 * 2e-4 * (1 + 1e-6)
    assert float(ds["total_cost"]) > float(base["total_cost"])


def test_verification_that_never_passes_is_an_error(fivebar, monkeypatch):
    real = tl.verify_exact

    def never(*args, **kw):
        out = real(*args, **kw)
        out["fraction"] = np.zeros_like(out["fraction"])
        return out

    monkeypatch.setattr(tl, "verify_exact", never)
    with pytest.raises(ConvergenceError, match="after 2 rounds"):
        pe.allocate_tolerances(fivebar, 0.05, 2e-4, max_rounds=2, **FAST)


# --------------------------------------------------------------------------- options
def test_fixed_weights_and_costs(fivebar, tmp_path):
    X = workspace.sample(fivebar, 32, "sobol", 0)
    kw = dict(X=X, k_worst=2, n_verify=100)
    base = pe.allocate_tolerances(fivebar, 0.05, 2e-4, **kw)
    name = fivebar.error_names[0]
    fx = pe.allocate_tolerances(fivebar, 0.05, 2e-4, fixed={name: 0.004}, **kw)
    assert fx["tolerance"].sel(error=name).item() == 0.004
    assert fx["at_bound"].sel(error=name).item() == "fixed"
    # a heavier weight makes an error looser (its tolerance costs more to tighten)
    target = fivebar.error_names[3]
    csv = tmp_path / "w.csv"
    csv.write_text(f"error,weight\n{target},20\n")
    wd = pe.allocate_tolerances(fivebar, 0.05, 2e-4, weights=str(csv), **kw)
    assert wd["weight"].sel(error=target).item() == 20
    assert wd["multiple"].sel(error=target).item() > base["multiple"].sel(error=target).item()
    ex = pe.allocate_tolerances(fivebar, 0.05, 2e-4, cost="exponential", **kw)
    tref = ex["tolerance_ref"].values
    np.testing.assert_allclose(ex["cost"].values, np.exp(-ex["tolerance"].values / tref))
    # a callable equal to the reciprocal model gives the reciprocal optimum
    cb = pe.allocate_tolerances(fivebar, 0.05, 2e-4, cost=lambda t, r, w: w * r / t, **kw)
    np.testing.assert_allclose(cb["tolerance"].values, base["tolerance"].values, rtol=2e-3)
    # normal errors (sigma = t/3) have a third of the uniform variance: looser tolerances
    nd = pe.allocate_tolerances(fivebar, 0.05, 2e-4, distribution="normal", **kw)
    assert float(nd["total_cost"]) < float(base["total_cost"])


@pytest.mark.parametrize("kw, msg", [
    (dict(target_position=-0.05), "target_position"),
    (dict(target_position=0), "target_position"),
    (dict(target_orientation=0.0), "target_orientation"),
    (dict(target_position=None, target_orientation=None), "give target_position"),
    (dict(confidence=1.0), "confidence"),
    (dict(confidence=0), "confidence"),
    (dict(confidence=1.5), "confidence"),
    (dict(weights={"LA.nope": 2}), "LA.nope"),
    (dict(weights={"LA.A.x": -1}), "LA.A.x"),
    (dict(fixed={"LB.nope": 0.01}), "LB.nope"),
    (dict(fixed={"LA.A.x": 0}), "LA.A.x"),
    (dict(bounds=(1.0, 0.5)), "bounds"),
    (dict(distribution="cauchy"), "distribution"),
    (dict(cost="quadratic"), "cost"),
    (dict(solver="gurobi"), "solver"),
])
def test_bad_options_are_refused(fivebar, kw, msg):
    args = dict(target_position=0.05, **FAST)
    args.update(kw)
    with pytest.raises(InputError, match=msg):
        pe.allocate_tolerances(fivebar, **args)


def test_reference_tolerances_from_the_model(fivebar):
    import dataclasses
    ref = np.linspace(0.01, 0.1, fivebar.n_errors)
    m = dataclasses.replace(fivebar)                  # a copy carrying Model.tolerances
    object.__setattr__(m, "tolerances", ref)
    np.testing.assert_array_equal(tl.reference_tolerances(m), ref)
    object.__setattr__(m, "tolerances", np.where(np.arange(ref.size) == 2, 0.0, ref))
    with pytest.raises(InputError, match=re.escape(fivebar.error_names[2])):
        tl.reference_tolerances(m)
    np.testing.assert_allclose(tl.reference_tolerances(type("M", (), {
        "error_kinds": ("length", "angle"), "n_errors": 2})()), [0.1, math.radians(0.1)])


def test_unknown_name_in_a_weights_file(fivebar, tmp_path):
    f = tmp_path / "w.csv"
    f.write_text("LA.A.x,2\nLA.bogus,3\n")
    with pytest.raises(InputError, match="LA.bogus"):
        pe.allocate_tolerances(fivebar, 0.05, weights=f, **FAST)


def test_infeasible_target_states_the_best_achievable(fivebar):
    X = workspace.sample(fivebar, 16, "sobol", 0)
    with pytest.raises(tl.InfeasibleTargetError, match="best achievable") as ei:
        pe.allocate_tolerances(fivebar, 1e-6, None, X=X, k_worst=2, n_verify=100)
    best = ei.value.best_position
    assert best > 1e-6
    # the stated value is the edge: a little above it is feasible, a little below is not
    ds = pe.allocate_tolerances(fivebar, best * 1.02, None, X=X, k_worst=2, n_verify=100)
    assert np.all(ds["verified_fraction"].sel(scheme="optimal").values >= 0.9973)
    assert "lower" in set(ds["at_bound"].values)
    with pytest.raises(tl.InfeasibleTargetError):
        pe.allocate_tolerances(fivebar, best * 0.98, None, X=X, k_worst=2, n_verify=100)


# --------------------------------------------------------------------------- the file
def test_tolerances_file_round_trip(fivebar, tmp_path):
    t = np.linspace(0.001, 0.01, fivebar.n_errors)
    path = tl.write_tolerances(fivebar, t, tmp_path / "tolerances.toml", header="a test")
    text = path.read_text()
    assert "[tolerances]" in text and "# a test" in text
    angle = fivebar.error_names[fivebar.error_kinds.index("angle")]
    i = fivebar.error_names.index(angle)
    assert re.search(rf'"{re.escape(angle)}" = ([0-9.e-]+)  # deg', text).group(1)
    line = next(ln for ln in text.splitlines() if ln.startswith(f'"{angle}"'))
    assert float(line.split("=")[1].split("#")[0]) == pytest.approx(math.degrees(t[i]))
    back = tl.read_tolerances(fivebar, path)
    np.testing.assert_allclose([back[n] for n in fivebar.error_names], t, rtol=1e-11)


@pytest.mark.parametrize("body, msg", [
    ('[tolerances]\n"LA.nope" = 0.1\n', "LA.nope"),
    ('[tolerances]\n"LA.A.x" = -0.1\n', "LA.A.x"),
    ('[tolerances]\n"LA.A.x" = "big"\n', "not a number"),
    ('[other]\n"LA.A.x" = 0.1\n', "no \\[tolerances\\] table"),
    ('[tolerances\n', "not valid TOML"),
])
def test_tolerances_file_errors(fivebar, tmp_path, body, msg):
    f = tmp_path / "t.toml"
    f.write_text(body)
    with pytest.raises(InputError, match=msg):
        tl.read_tolerances(fivebar, f)


def test_analyze_reads_the_tolerances_file(pkmt5, tmp_path, monkeypatch):
    """analyze --tolerances FILE hands the file's values (mm, deg -> rad) to the study, and
    --tolerance NAME=VALUE items override them."""
    from typer.testing import CliRunner

    import pkmerror.analysis.study as study_mod
    from pkmerror.cli.base import app
    seen = {}

    def spy(m, **kw):
        seen.update(kw)
        raise pe.PkmError("stopped by the test")

    monkeypatch.setattr(study_mod, "run_study", spy)
    f = tl.write_tolerances(pkmt5, {"L2.rail.ry": math.radians(0.05), "L1.A1.x": 0.02,
                                    "L1.B1.x": 0.03}, tmp_path / "tolerances.toml")
    r = CliRunner().invoke(app, ["analyze", "pkmt5", "--out", str(tmp_path / "o"),
                                 "--tolerances", str(f), "--tolerance", "L1.B1.x=0.07"])
    assert r.exit_code == 2 and "stopped by the test" in r.output
    tol = seen["tolerances"]
    assert tol["L2.rail.ry"] == pytest.approx(math.radians(0.05))
    assert tol["L1.A1.x"] == pytest.approx(0.02)
    assert tol["L1.B1.x"] == pytest.approx(0.07)           # the item wins
    bad = tmp_path / "bad.toml"
    bad.write_text('[tolerances]\n"L9.nope" = 1\n')
    r = CliRunner().invoke(app, ["analyze", "pkmt5", "--out", str(tmp_path / "p"),
                                 "--tolerances", str(bad)])
    assert r.exit_code == 2 and "L9.nope" in r.output
    assert not (tmp_path / "p").exists()
