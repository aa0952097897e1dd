"""Seed indices, variance shares and the SALib cross-check, on a fake linear machine.

The fake EMJM is a smooth function of the pose with known structure: error "a0" and
"l0" have exactly zero columns, "l4" moves the position only. That lets every claim of
docs/method.md sections 2 / 2b be checked without the real mechanics.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pkmerror.analysis import workspace
from pkmerror.errors import InputError
from pkmerror.analysis.sensitivity import (
    PANELS,
    DegeneratePanelError,
    resolve_tolerances,
    salib_sobol_check,
    seed_indices,
    sensitivity,
    variance_shares,
)

from fakes import KINDS, NAMES, FakeModel


_rng = np.random.default_rng(42)
_C0 = 1.0 + 0.5 * _rng.random((6, 9))  # positive bias: no panel's unit errors cancel
_C0[:3, :4] *= 300.0  # mm/rad: angle errors act through lever arms
_C0[3:, 4:] *= 1e-3  # rad/mm
_C1 = _rng.normal(size=(6, 9)) * _C0
_W = _rng.normal(size=(3, 9))
_PHI = _rng.uniform(0, 2 * np.pi, size=(6, 9))
_MASK = np.ones((6, 9))
_MASK[:, 3] = 0.0  # a0: no effect at all
_MASK[:, 8] = 0.0  # l0: no effect at all
_MASK[3:, 7] = 0.0  # l4: position only


def fake_emjm(m, X):
    """(..., 3) poses -> (..., 6, 9): smooth, pose dependent, sign-changing entries."""
    X = np.asarray(X, dtype=float)
    u = 2 * (X - m.workspace_lower) / (m.workspace_upper - m.workspace_lower) - 1
    phase = np.pi * np.einsum("...t,ti->...i", u, _W)[..., None, :] + _PHI  # (..., 6, 9)
    return _MASK * (_C0 + _C1 * np.sin(phase))


M = FakeModel()


def nc_engine():
    """h5netcdf (the project's format) when its HDF5 backend is installed, else netCDF3."""
    try:
        import h5py  # noqa: F401

        return "h5netcdf"
    except ImportError:
        return "scipy"


def fake_J(n=512, seed=0):
    return fake_emjm(M, workspace.sample(M, n, seed=seed))


# ------------------------------------------------------------------- seed indices


def test_lsi_hand_example():
    # position/length panel with two errors: columns (1,0,0) and (1,1,0).
    J = np.zeros((1, 6, 2))
    J[0, 0, 0] = 1.0
    J[0, :2, 1] = 1.0
    J[0, 3, :] = 1.0  # orientation panel: equal columns, half each
    r = seed_indices(J, ("length", "length"))
    p = PANELS.index("position/length")
    # e = (2, 1, 0), |e|^2 = 5: LSI = (2/5, 3/5)
    np.testing.assert_allclose(r["LSI"][0, p], [0.4, 0.6])
    np.testing.assert_allclose(r["LSI"][0, PANELS.index("orientation/length")], [0.5, 0.5])
    assert not r["valid"][PANELS.index("position/angle")]  # no angle errors: no panel
    # shares with equal tolerances: |c|^2 = 1, 2
    s = variance_shares(J, [0.1, 0.1])["share"][0]
    np.testing.assert_allclose(s[0], [1 / 3, 2 / 3])
    np.testing.assert_allclose(s[1], [0.5, 0.5])


def _signed_hand_J():
    """Two poses, two length errors along x whose contributions oppose: at pose 1 columns
    2 and -1 (e = 1), at pose 2 columns 3 and -1 (e = 2); orientation rows equal (1, 1)."""
    J = np.zeros((2, 6, 2))
    J[:, 0] = [[2.0, -1.0], [3.0, -1.0]]
    J[:, 3] = 1.0
    return J


def test_every_seed_index_on_a_hand_worked_signed_example():
    """LSI_i = c_i . e / |e|^2; GSI mean, VSI std (ddof 0), SSI = |GSI| + VSI, ASI mean SSI,
    ratio SSI / ASI, worked by hand: LSI (2, -1) and (1.5, -0.5)."""
    r = seed_indices(_signed_hand_J(), ("length", "length"), kappa=1.2)
    p = PANELS.index("position/length")
    np.testing.assert_allclose(r["LSI"][:, p], [[2.0, -1.0], [1.5, -0.5]], rtol=1e-14)
    np.testing.assert_allclose(r["GSI"][p], [1.75, -0.75], rtol=1e-14)
    np.testing.assert_allclose(r["VSI"][p], [0.25, 0.25], rtol=1e-14)
    np.testing.assert_allclose(r["GSI_se"][p], [0.25 / np.sqrt(2)] * 2, rtol=1e-14)
    np.testing.assert_allclose(r["SSI"][p], [2.0, 1.0], rtol=1e-14)     # |-0.75| + 0.25
    assert r["ASI"][p] == pytest.approx(1.5, rel=1e-14)
    np.testing.assert_allclose(r["ratio"][p], [4 / 3, 2 / 3], rtol=1e-14)
    # orientation/length: equal columns, LSI 1/2 each, no spread: SSI = ASI = 1/2
    o = PANELS.index("orientation/length")
    np.testing.assert_allclose(r["SSI"][o], [0.5, 0.5], rtol=1e-14)
    np.testing.assert_allclose(r["rank_score"], [4 / 3, 1.0], rtol=1e-14)
    # kappa 1.2: error 0 is vital (4/3 >= 1.2); error 1 neither (1 > 0.12)
    assert list(r["label"]) == ["vital", ""]


def test_every_variance_share_on_a_hand_worked_example():
    """S_i = sigma_i^2 |c_i|^2 / sum_j sigma_j^2 |c_j|^2 with sigma (0.1, 0.2): position
    shares (0.04, 0.04) / 0.08 and (0.09, 0.04) / 0.13; score = mean + std (ddof 0)."""
    v = variance_shares(_signed_hand_J(), [0.1, 0.2])
    pos = np.array([[0.5, 0.5], [9 / 13, 4 / 13]])
    np.testing.assert_allclose(v["share"][:, 0], pos, rtol=1e-12)
    mean, std = pos.mean(axis=0), np.abs(pos[0] - pos[1]) / 2
    np.testing.assert_allclose(v["share_mean"][0], mean, rtol=1e-12)
    np.testing.assert_allclose(v["share_std"][0], std, rtol=1e-12)
    np.testing.assert_allclose(v["score"][0], mean + std, rtol=1e-12)
    assert v["score_mean"][0] == pytest.approx(np.mean(mean + std), rel=1e-12)
    # orientation: |c|^2 = (1, 1): shares (0.01, 0.04) / 0.05 at both poses, no spread
    np.testing.assert_allclose(v["share"][:, 1], [[0.2, 0.8]] * 2, rtol=1e-12)
    np.testing.assert_allclose(v["rank_score"], np.maximum(mean + std, [0.2, 0.8]), rtol=1e-12)


def test_lsi_of_each_panel_sums_to_one_at_every_pose():
    r = seed_indices(fake_J(), KINDS)
    assert r["valid"].all()
    for p in range(4):
        lsi = r["LSI"][:, p][:, r["member"][p]]
        assert np.isfinite(lsi).all()
        np.testing.assert_allclose(lsi.sum(axis=1), 1.0, atol=1e-12)
        # hence the GSIs of a panel sum to 1 as well
        np.testing.assert_allclose(np.nansum(r["GSI"][p]), 1.0, atol=1e-12)
    assert r["lsi_sum_error"] < 1e-12


def test_panel_statistics_match_definitions():
    J = fake_J(256)
    r = seed_indices(J, KINDS)
    p = PANELS.index("orientation/angle")
    cols = [0, 1, 2, 3]
    lsi = r["LSI"][:, p, cols]
    np.testing.assert_allclose(r["GSI"][p, cols], lsi.mean(0))
    np.testing.assert_allclose(r["VSI"][p, cols], lsi.std(0, ddof=0))
    np.testing.assert_allclose(r["GSI_se"][p, cols], lsi.std(0) / 16.0)
    np.testing.assert_allclose(r["SSI"][p, cols], np.abs(lsi.mean(0)) + lsi.std(0))
    np.testing.assert_allclose(r["ASI"][p], r["SSI"][p, cols].mean())
    # errors of the other group are NaN in this panel
    assert np.isnan(r["SSI"][p, 4:]).all()


def test_zero_columns_have_zero_lsi_and_are_trivial():
    J = fake_J()
    r = seed_indices(J, KINDS, kappa=1.0)
    for i in (3, 8):
        member = r["member"][:, i]
        assert member.sum() == 2
        assert np.all(r["LSI"][:, member, i] == 0.0)
        assert np.all(r["SSI"][member, i] == 0.0)
        assert r["label"][i] == "trivial"
    # l4 is zero only in orientation rows: LSI 0 there, but not in the position panel
    po = PANELS.index("orientation/length")
    assert np.all(r["LSI"][:, po, 7] == 0.0)
    assert r["SSI"][PANELS.index("position/length"), 7] > 0
    # rank mode: the two dead errors are the two lowest
    r2 = seed_indices(J, KINDS, top=2, bottom=2)
    assert set(np.flatnonzero(r2["label"] == "trivial")) == {3, 8}
    v = variance_shares(J, resolve_tolerances(NAMES, KINDS), top=2, bottom=2)
    assert np.all(v["share"][:, :, [3, 8]] == 0.0)
    assert np.all(v["share"][:, 1, 7] == 0.0)
    assert set(np.flatnonzero(v["label"] == "trivial")) == {3, 8}


def test_sign_flip_changes_seed_indices_not_shares():
    """docs/method.md 2b: 'all errors equal' is another machine once one sign is flipped."""
    J = fake_J()
    Jf = J.copy()
    Jf[:, :, 4] *= -1  # l1 with the opposite positive direction
    a, b = seed_indices(J, KINDS), seed_indices(Jf, KINDS)
    p = PANELS.index("position/length")
    # every error of the panel sees a different e(x), so all its GSIs move
    assert np.nanmax(np.abs(a["GSI"][p] - b["GSI"][p])) > 0.05
    assert not np.allclose(a["SSI"][p, [5, 6, 7]], b["SSI"][p, [5, 6, 7]], rtol=1e-3)
    # the angle panels do not involve l1 and stay put
    np.testing.assert_allclose(a["GSI"][0], b["GSI"][0])
    sig = resolve_tolerances(NAMES, KINDS)
    va, vb = variance_shares(J, sig), variance_shares(Jf, sig)
    np.testing.assert_allclose(va["share"], vb["share"], atol=1e-15)
    np.testing.assert_array_equal(va["label"], vb["label"])


def test_shares_sum_to_one_per_pose_and_output():
    v = variance_shares(fake_J(), resolve_tolerances(NAMES, KINDS))
    np.testing.assert_allclose(v["share"].sum(axis=2), 1.0, atol=1e-12)
    assert np.all(v["share"] >= 0)
    np.testing.assert_allclose(v["share_mean"].sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(v["score"], v["share_mean"] + v["share_std"])
    np.testing.assert_allclose(v["rank_score"], v["score"].max(axis=0))


def test_tolerances_weight_the_shares():
    J = fake_J(64)
    sig = resolve_tolerances(NAMES, KINDS)
    base = variance_shares(J, sig)["share_mean"]
    sig2 = sig.copy()
    sig2[5] *= 10  # l2 ten times looser
    up = variance_shares(J, sig2)["share_mean"]
    assert np.all(up[:, 5] > base[:, 5])
    others = [i for i in range(9) if i != 5 and base[0, i] > 0]
    assert np.all(up[0, others] < base[0, others])
    # scaling every tolerance by the same factor changes nothing
    np.testing.assert_allclose(variance_shares(J, 7 * sig)["share"], variance_shares(J, sig)["share"])


def test_indices_stable_when_sample_doubles():
    r1, r2 = seed_indices(fake_J(512), KINDS), seed_indices(fake_J(1024), KINDS)
    m = r1["member"]
    diff = np.abs(r1["GSI"] - r2["GSI"])[m]
    se = np.maximum(r1["GSI_se"], r2["GSI_se"])[m]
    assert np.all(diff <= 3 * se + 1e-12)
    np.testing.assert_allclose(r1["VSI"][m], r2["VSI"][m], rtol=0.05, atol=1e-12)
    sig = resolve_tolerances(NAMES, KINDS)
    v1, v2 = variance_shares(fake_J(512), sig), variance_shares(fake_J(1024), sig)
    assert np.all(np.abs(v1["share_mean"] - v2["share_mean"]) <= 3 * v1["share_se"] + 1e-12)
    # and an independent sample (another scramble) agrees within a few standard errors too
    r3 = seed_indices(fake_J(1024, seed=7), KINDS)
    assert np.all(np.abs(r2["GSI"] - r3["GSI"])[m] <= 4 * r2["GSI_se"][m] + 1e-12)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    arrays(np.float64, (5, 6, 6), elements=st.floats(-10, 10, allow_subnormal=False)),
    st.integers(0, 5),
)
def test_properties_on_random_jacobians(J, flip):
    kinds = ("angle", "angle", "angle", "length", "length", "length")
    J = J + np.sign(J + 0.5) * 0.1 + 1.0  # keep away from exact cancellation
    try:
        r = seed_indices(J, kinds)
    except DegeneratePanelError:
        return
    for p in range(4):
        np.testing.assert_allclose(np.nansum(r["LSI"][:, p], axis=1), 1.0, atol=1e-8)
    sig = np.full(6, 0.1)
    Jf = J.copy()
    Jf[:, :, flip] *= -1
    np.testing.assert_allclose(variance_shares(J, sig)["share"], variance_shares(Jf, sig)["share"], atol=1e-12)


# ------------------------------------------------------------------- classification


def _by_hand(r, kappa):
    ratio, member = r["SSI"] / r["ASI"][:, None], r["member"]
    labels = []
    for i in range(ratio.shape[1]):
        rs = ratio[member[:, i], i]
        labels.append("vital" if np.any(rs >= kappa) else "trivial" if np.all(rs <= kappa / 10) else "")
    return labels


@pytest.mark.parametrize("kappa", [0.05, 0.5, 1.0, 1.5, 3.0, 1e6, "2"])
def test_factor_classification_matches_rule(kappa):
    r = seed_indices(fake_J(256), KINDS, kappa=kappa)
    assert list(r["label"]) == _by_hand(r, float(kappa))


def test_huge_and_tiny_kappa():
    J = fake_J(256)
    assert set(seed_indices(J, KINDS, kappa=1e9)["label"]) <= {"", "trivial"}
    assert not (seed_indices(J, KINDS, kappa=1e9)["label"] == "vital").any()
    tiny = seed_indices(J, KINDS, kappa=1e-9)["label"]
    # every error with any effect is vital; the dead ones (SSI 0) are trivial
    assert list(np.flatnonzero(tiny != "vital")) == [3, 8]


@pytest.mark.parametrize("kappa", [0, -1, float("nan"), float("inf"), "abc", True])
def test_bad_kappa(kappa):
    with pytest.raises(InputError, match="kappa"):
        seed_indices(fake_J(8), KINDS, kappa=kappa)
    with pytest.raises(InputError, match="kappa"):
        sensitivity(M, kappa=kappa, J=fake_J(8))


def test_top_bottom_counts_and_clipping():
    J = fake_J(128)
    r = seed_indices(J, KINDS, top=3, bottom=2)
    assert (r["label"] == "vital").sum() == 3 and (r["label"] == "trivial").sum() == 2
    order = np.argsort(-r["rank_score"], kind="stable")
    assert set(order[:3]) == set(np.flatnonzero(r["label"] == "vital"))
    r = seed_indices(J, KINDS, top=20)  # more than 9 errors: all vital, none trivial
    assert (r["label"] == "vital").all()
    r = seed_indices(J, KINDS, top=6, bottom=6)  # overlap: vital first, trivial from the rest
    assert (r["label"] == "vital").sum() == 6 and (r["label"] == "trivial").sum() == 3
    with pytest.raises(InputError, match="top"):
        seed_indices(J, KINDS, top=-1)


# ------------------------------------------------------------------- degenerate poses


def test_degenerate_pose_raises_or_is_dropped():
    J = fake_J(32)
    # at pose 5 the two position/angle columns cancel their sum: e = 0 there
    J[5, :3, :4] = 0.0
    J[5, :3, 0] = [1.0, 2.0, 3.0]
    J[5, :3, 1] = [-1.0, -2.0, -3.0]
    with pytest.raises(DegeneratePanelError, match="position/angle") as exc:
        seed_indices(J, KINDS)
    assert list(exc.value.indices) == [5]
    r = seed_indices(J, KINDS, on_degenerate="drop")
    p = PANELS.index("position/angle")
    assert r["n_degenerate"][p] == 1 and r["n_used"][p] == 31
    assert np.isnan(r["LSI"][5, p]).all()
    assert np.isfinite(r["GSI"][r["member"]]).all()
    np.testing.assert_allclose(r["GSI"][p, :4], np.delete(r["LSI"][:, p, :4], 5, axis=0).mean(0))


def test_output_no_error_moves():
    J = fake_J(16)
    J[:, 3:] = 0.0  # no orientation error at all
    with pytest.raises(DegeneratePanelError):
        variance_shares(J, np.full(9, 0.1))
    v = variance_shares(J, np.full(9, 0.1), on_degenerate="drop")
    assert not v["valid"][1] and v["n_degenerate"][1] == 16
    np.testing.assert_allclose(v["rank_score"], v["score"][0])  # ranked on position alone
    r = seed_indices(J, KINDS, on_degenerate="drop")
    assert list(r["valid"]) == [True, True, False, False]
    assert set(r["label"]) <= set(("vital", "trivial", ""))


def test_nonfinite_J_refused():
    J = fake_J(4)
    J[2, 1, 3] = np.nan
    with pytest.raises(InputError, match="pose 2"):
        seed_indices(J, KINDS)


# ------------------------------------------------------------------- tolerances


def test_default_and_custom_tolerances():
    sig = resolve_tolerances(NAMES, KINDS)
    np.testing.assert_allclose(sig[:4], math.radians(0.1))
    np.testing.assert_allclose(sig[4:], 0.1)
    sig = resolve_tolerances(NAMES, KINDS, {"l2": 0.02, "a1": 0.0})
    assert sig[5] == 0.02 and sig[0] == 0.0 and sig[6] == 0.1


@pytest.mark.parametrize("bad, match", [({"nope": 0.1}, "nope"), ({"l3": -0.01}, "l3"), ({"a2": float("nan")}, "a2")])
def test_bad_tolerances(bad, match):
    with pytest.raises(InputError, match=match):
        resolve_tolerances(NAMES, KINDS, bad)
    with pytest.raises(InputError, match=match):
        sensitivity(M, method="variance", tolerances=bad, J=fake_J(4))


# ------------------------------------------------------------------- public API


def test_seed_dataset_layout(tmp_path):
    ds = sensitivity(M, method="seed", n_samples=256, jacobian=fake_emjm)
    assert ds.sizes == {"error": 9, "panel": 4, "pose": 256, "task": 3}
    assert list(ds.panel.values) == list(PANELS)
    assert list(ds.kind.values) == list(KINDS)
    for v in ("LSI_mean", "GSI", "GSI_se", "VSI", "SSI", "ratio"):
        assert ds[v].dims == ("panel", "error")
    # GSI is the workspace mean of LSI = J_o,i . e / |e|^2, written out here from the EMJM
    J = fake_emjm(M, ds.X.values)
    for p, panel in enumerate(PANELS):
        out, group = panel.split("/")
        rows = slice(0, 3) if out == "position" else slice(3, 6)
        cols = [i for i, k in enumerate(KINDS) if k == group]
        Jo = J[:, rows][:, :, cols]
        e = Jo.sum(axis=2)
        lsi = np.einsum("nci,nc->ni", Jo, e) / np.einsum("nc,nc->n", e, e)[:, None]
        np.testing.assert_allclose(ds.GSI.values[p, cols], lsi.mean(axis=0), rtol=1e-10)
        np.testing.assert_allclose(ds.VSI.values[p, cols], lsi.std(axis=0), rtol=1e-8,
                                   atol=1e-14)
        np.testing.assert_allclose(ds.LSI_mean.values[p, cols], lsi.mean(axis=0), rtol=1e-10)
    assert ds.ASI.dims == ("panel",) and ds.label.dims == ("error",)
    # NaN exactly where the error is not in the panel's group
    member = np.array([[k == p.split("/")[1] for k in KINDS] for p in PANELS])
    np.testing.assert_array_equal(np.isfinite(ds.SSI.values), member)
    assert ds.attrs["n_samples"] == 256 and ds.attrs["method"] == "seed"
    assert ds.attrs["kappa"] == "none" and ds.attrs["top"] == 10
    assert (ds.label == "vital").sum() == 9  # top 10 of 9 errors
    np.testing.assert_array_equal(ds.X.values, workspace.sample(M, 256))
    path = tmp_path / "seed.nc"
    ds.to_netcdf(path, engine=nc_engine())
    back = xr.load_dataset(path, engine=nc_engine())
    np.testing.assert_array_equal(back.label.values, ds.label.values)
    np.testing.assert_allclose(back.SSI.values, ds.SSI.values)


def test_variance_dataset_layout(tmp_path):
    ds = sensitivity(M, method="variance", n_samples=128, jacobian=fake_emjm, kappa=1.0, top=3)
    assert list(ds.output.values) == ["position", "orientation"]
    for v in ("share_mean", "share_std", "score"):
        assert ds[v].dims == ("error", "output")
    np.testing.assert_allclose(ds.share_mean.sum("error"), 1.0)
    assert ds.attrs["kappa"] == 1.0 and ds.attrs["classification"] == "baseline factor kappa"
    assert set(ds.label.sel(error=["a0", "l0"]).values) == {"trivial"}
    ds.to_netcdf(tmp_path / "var.nc", engine=nc_engine())
    back = xr.load_dataset(tmp_path / "var.nc", engine=nc_engine())
    np.testing.assert_allclose(back.score.values, ds.score.values)


def test_given_J_and_X_paths():
    X = workspace.sample(M, 64, method="random", seed=1)
    J = fake_emjm(M, X)
    a = sensitivity(M, X=X, jacobian=fake_emjm)
    b = sensitivity(M, J=J)
    c = sensitivity(M, X=X, J=J)
    np.testing.assert_array_equal(a.SSI, b.SSI)
    np.testing.assert_array_equal(a.SSI, c.SSI)
    assert "X" not in b and "X" in c
    with pytest.raises(InputError, match="poses"):
        sensitivity(M, X=X[:10], J=J)
    with pytest.raises(InputError, match="error columns"):
        sensitivity(M, J=J[:, :, :5])
    with pytest.raises(InputError, match="method"):
        sensitivity(M, method="morris", J=J)


# ------------------------------------------------------------------- SALib cross-check


def test_salib_first_order_matches_shares_on_linear_model():
    X0 = np.array([30.0, -20.0, 0.1])
    J0 = fake_emjm(M, X0)  # (6, 9)
    tol = {"a2": math.radians(0.3), "l1": 0.05}
    ds = salib_sobol_check(M, X0, tolerances=tol, n_base=2048, seed=1,
                           model_fn=lambda G: G @ J0.T, jacobian=fake_emjm)
    share, S1, conf = ds.share.values, ds.S1.values, ds.S1_conf.values
    np.testing.assert_allclose(share, variance_shares(J0[None], resolve_tolerances(NAMES, KINDS, tol))["share"][0].T)
    moves = np.abs(share) > 0
    assert np.all(conf[moves] > 0) and np.all(conf < 0.05)
    # every share inside SALib's 95 % interval, except at most one by chance, and none far off
    assert (~ds.within_ci.values).sum() <= 1
    assert np.all(np.abs(S1 - share) <= 2 * conf)
    # dead errors: share exactly 0, SALib finds ~0
    assert np.all(ds.share.sel(error=["a0", "l0"]) == 0)
    assert np.all(np.abs(ds.S1.sel(error=["a0", "l0"])) < 0.02)
    assert ds.attrs["n_evaluations"] == 2048 * (9 + 2)
    # Why per component: the first-order index of the scalar |dp|^2 is not the share.
    # For y = J g it is ~ sigma_i^4 |J_i|^4 / Var|y|^2, quartic instead of quadratic.
    from SALib.analyze import sobol as sa
    from SALib.sample import sobol as ss

    sig = resolve_tolerances(NAMES, KINDS, tol)
    problem = {"num_vars": 9, "names": list(NAMES), "bounds": [[-s, s] for s in sig]}
    G = ss.sample(problem, 2048, calc_second_order=False, seed=1)
    naive = sa.analyze(problem, ((G @ J0[:3].T) ** 2).sum(1), calc_second_order=False, seed=3)
    i = int(np.argmax(share[:, 0]))
    assert abs(naive["S1"][i] - share[i, 0]) > 3 * naive["S1_conf"][i]  # 0.42 vs 0.70


# ------------------------------------------------------------------- the real machine


@pytest.fixture(scope="module")
def pkmt5():
    import pkmerror as pe
    m = pe.load_model("pkmt5")          # a broken loader fails here, it is never skipped
    X = workspace.sample(m, 32, seed=0)
    return m, X, pe.emjm(m, X)


PKMT5_DEAD = ["L1.R1.rx", "L1.R1.rz", "L1.U.perp", "L1.P4.off_y", "L2.C.out", "L3.C.out"]


def test_pkmt5_dead_errors_are_trivial_in_both_methods(pkmt5):
    """docs/pkmt5.md: six errors have no first-order effect; both analyses must find them."""
    m, X, J = pkmt5
    v = sensitivity(m, method="variance", X=X, J=J)
    assert float(v.share_mean.sel(error=PKMT5_DEAD).max()) < 1e-12
    assert set(v.label.sel(error=PKMT5_DEAD).values) == {"trivial"}
    np.testing.assert_allclose(v.share_mean.sum("error"), 1.0)
    s = sensitivity(m, method="seed", X=X, J=J)
    assert s.attrs["lsi_sum_max_error"] < 1e-9
    assert float(np.abs(s.SSI.sel(error=PKMT5_DEAD)).max()) < 1e-9
    assert set(s.label.sel(error=PKMT5_DEAD).values) == {"trivial"}
    # mirror-twin rails dominate the shares
    top = set(v.rank_score.to_series().nlargest(2).index)
    assert top == {"L2.rail.ry", "L3.rail.ry"}


def test_pkmt5_salib_on_exact_model_matches_shares(pkmt5):
    m = pkmt5[0]
    X0 = np.array([50.0, -40.0, -780.0, math.radians(8), math.radians(35)])  # pkmt5.md pose
    tol = {n: 0.0 for n in m.error_names}  # a 5-error design keeps the exact runs few
    tol.update({"L2.rail.ry": math.radians(0.1), "L3.rail.rz": math.radians(0.1),
                "L2.slider_a.zero": 0.1, "L2.link3.len": 0.1, "L3.Cee.x": 0.1})
    ds = salib_sobol_check(m, X0, tolerances=tol, n_base=128, seed=0)
    assert ds.attrs["model_fn"] == "kinematics.pose_error"
    active = [n for n, s in tol.items() if s > 0]
    sub = ds.sel(error=active)
    assert bool(sub.within_ci.all())
    # the exact model is linear to second order at 0.1 mm / 0.1 deg: tight agreement
    assert float(np.abs(sub.S1 - sub.share).max()) < 0.02


def test_index_results_are_named_dicts():
    """seed_indices / variance_shares return named results: still dicts, keys as attributes."""
    from pkmerror.analysis.sensitivity import seed_indices, variance_shares
    from pkmerror.results import SeedIndices, VarianceShares
    rng = np.random.default_rng(3)
    J = rng.normal(size=(8, 6, 4))
    kinds = ["length", "length", "angle", "angle"]
    r = seed_indices(J, kinds)
    assert isinstance(r, SeedIndices) and isinstance(r, dict)
    assert r.GSI is r["GSI"] and r.GSI.shape == (4, 4)
    v = variance_shares(J, [0.1, 0.2, 1e-3, 2e-3])
    assert isinstance(v, VarianceShares) and v.share.shape == (8, 2, 4)
    with pytest.raises(AttributeError, match="no field 'nope'"):
        v.nope
