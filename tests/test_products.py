"""The EMJM's products (pkmerror.core.products): column energies and J diag(sigma^2) J^T,
block by block, against J itself and against the exact model's pose-error scatter."""
from __future__ import annotations

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.analysis.sensitivity import variance_shares
from pkmerror.core import kinematics as kin
from pkmerror.core import toolpoint
from pkmerror.core.model import default_tolerances


def _uniform(m, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + (hi - lo) * rng.random((n, lo.size))


@pytest.mark.parametrize("name", ["pkmt5", "hexapod"])
def test_products_equal_those_of_the_emjm_across_blocks(name):
    m = pe.load_model(name)
    X = _uniform(m, 101, seed=3)
    sigma = np.random.default_rng(4).uniform(0.0, 0.02, m.n_errors)
    J = toolpoint.emjm_at(m, X)                     # the whole J at the tool point
    # 101 poses in blocks of 37: the last block is short
    p = pe.emjm_products(m, X, sigma, chunk=37)
    for k, rows in enumerate((slice(0, 3), slice(3, 6))):
        ref = np.sum(J[:, rows] ** 2, axis=1)
        np.testing.assert_allclose(p.energy[:, k], ref, rtol=1e-12, atol=0)
    cov = np.array([Jp @ np.diag(sigma ** 2) @ Jp.T for Jp in J])
    np.testing.assert_allclose(p.cov, cov, rtol=1e-12, atol=1e-30)
    np.testing.assert_allclose(p.tool, toolpoint.tool_point(m))
    # the variance shares read J only through its energies
    a, b = variance_shares(J, sigma), variance_shares(p, sigma)
    np.testing.assert_allclose(b["share"], a["share"], rtol=1e-12, atol=1e-15)
    assert list(b["label"]) == list(a["label"])


def test_the_covariance_predicts_the_exact_models_scatter():
    """Errors drawn N(0, sigma^2), small: the exact FK's pose errors at O' scatter with
    the covariance J diag(sigma^2) J^T (to the Monte Carlo's sampling error, and the
    second-order terms, sigma^2 small here)."""
    m = pe.load_model("pkmt5")
    X = _uniform(m, 2, seed=5)
    sigma = 1e-3 * default_tolerances(m.error_kinds)
    p = pe.emjm_products(m, X, sigma, tool=[0.0, 0.0, 0.0])
    K = 4000
    cfg = kin.solve(m, X).repeat(K)
    g = np.random.default_rng(6).normal(size=(2 * K, m.n_errors)) * sigma
    E = kin.configuration_error(m, cfg, g).reshape(2, K, 6)
    for i in range(2):
        S = np.cov(E[i].T)
        # a sample variance's relative standard error is sqrt(2 / K), 2.2 %: 5 of them
        d = np.sqrt(np.diag(p.cov[i]))
        np.testing.assert_allclose(np.diag(S), np.diag(p.cov[i]), rtol=0.12)
        # the correlations too (standard error about 1 / sqrt(K))
        np.testing.assert_allclose(S / np.outer(d, d), p.cov[i] / np.outer(d, d), rtol=0,
                                   atol=0.08)


def test_products_refuse_bad_input_in_one_line():
    m = pe.load_model("pkmt5")
    X = m.home[None]
    with pytest.raises(pe.InputError, match="expected 51 tolerances, got 3"):
        pe.emjm_products(m, X, [0.1, 0.1, 0.1])
    bad = np.full(m.n_errors, 0.01)
    bad[7] = -1.0
    with pytest.raises(pe.InputError, match="tolerance of error 7 must be finite and >= 0"):
        pe.emjm_products(m, X, bad)
    with pytest.raises(pe.InputError, match="chunk must be >= 1 pose, got 0"):
        pe.emjm_products(m, X, chunk=0)
    # without tolerances: the energies only
    p = pe.emjm_products(m, X)
    assert p.cov is None and p.energy.shape == (1, 2, m.n_errors)


def test_the_allocations_coefficients_read_the_energies():
    from pkmerror.tolerancing.allocation import variance_coefficients
    m = pe.load_model("prs3")
    X = _uniform(m, 30, seed=8)
    J = toolpoint.emjm_at(m, X)
    p = pe.emjm_products(m, X, chunk=7)
    for dist in ("uniform", "normal"):
        a, b = variance_coefficients(J, dist), variance_coefficients(p, dist)
        # E|dp|^2 of errors uniform in +-t is sum |J_p,i|^2 t_i^2 / 3 (normal: / 9)
        k = 3.0 if dist == "uniform" else 9.0
        np.testing.assert_allclose(a[0], np.sum(J[:, :3] ** 2, axis=1) / k, rtol=1e-12)
        np.testing.assert_allclose(b[0], a[0], rtol=1e-12)
        np.testing.assert_allclose(b[1], a[1], rtol=1e-12)
