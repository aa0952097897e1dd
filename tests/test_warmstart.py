"""The warm-start grid's claim (kernels.build_grid): its second-order prediction of the IK
solution misses by about a tenth of what a first-order prediction misses.

The exact IK solution, the zeroth- and first-order predictions are computed here from the
exact model (kernels.ik to 1e-10 mm); the first-order derivative dU/dX by central differences
of that exact IK written in this test, not read from the grid. The grid's own prediction is
kernels.ik with no Newton step (maxit=0). Units mm, rad (joint vectors mix both: both misses are
norms of the same joint vector, so the ratio compares like with like).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin

MODELS = Path(__file__).with_name("models")


def _poses_near_nodes(m, W, n, seed):
    """Poses within half a cell of usable grid nodes, inside the task box, and the nodes."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, len(W.X), n)
    k = k[W.ok[k] == 1]
    half = rng.uniform(-0.5, 0.5, (len(k), W.X.shape[1])) * W.step * (W.n > 1)
    X = np.clip(W.X[k] + half, m.workspace_lower, m.workspace_upper)
    return X, k


def _exact_derivative(m, W, k):
    """dU/dX (N, nU, d) at grid nodes k by central differences of the exact IK."""
    d = W.X.shape[1]
    h = 1e-5 * np.maximum(m.workspace_upper - m.workspace_lower, 1e-3)
    D = np.zeros(W.U[k].shape + (d,))
    for j in range(d):
        if W.n[j] == 1:
            continue
        step = h[j] * np.eye(d)[j]
        Up, _, fp = kernels.ik(m, W.X[k] + step, grid=W)
        Um, _, fm = kernels.ik(m, W.X[k] - step, grid=W)
        assert np.all(fp == -1) and np.all(fm == -1)
        D[:, :, j] = (Up - Um) / (2 * h[j])
    return D


@pytest.mark.parametrize("name", [str(MODELS / "fivebar.toml"), "pkmt5"],
                         ids=["fivebar", "pkmt5"])
def test_second_order_prediction_is_a_tenth_of_the_first_order_miss(name):
    m = pe.load_model(name)
    W = kin.warm_start(m)
    X, k = _poses_near_nodes(m, W, 300, seed=0)
    assert len(k) > 100
    U_pred, _, fail_pred = kernels.ik(m, X, grid=W, maxit=0)      # the grid's prediction
    U_exact, res, fail = kernels.ik(m, X, grid=W)                  # Newton to 1e-10 mm
    assert np.all(fail == -1) and np.all(res < 1e-9)
    dx = X - W.X[k]
    U_first = W.U[k] + np.einsum("nad,nd->na", _exact_derivative(m, W, k), dx)
    miss0 = np.linalg.norm(U_exact - W.U[k], axis=1)
    miss1 = np.linalg.norm(U_exact - U_first, axis=1)
    miss2 = np.linalg.norm(U_exact - U_pred, axis=1)
    assert np.median(miss1) < 0.2 * np.median(miss0)       # first order is itself a gain
    ratio = np.median(miss2) / np.median(miss1)          # the typical miss, each order
    assert ratio < 0.1, f"second- over first-order median miss {ratio:.3g}"


def test_grid_derivative_is_the_central_difference_of_the_exact_ik():
    """The stored dU/dX (float32) equals the exact IK's central difference at the nodes."""
    m = pe.load_model("pkmt5")
    W = kin.warm_start(m)
    k = np.flatnonzero(W.ok == 1)[::7]
    D = _exact_derivative(m, W, k)
    scale = np.abs(D).max(axis=(1, 2), keepdims=True)
    assert np.max(np.abs(W.D[k] - D) / scale) < 1e-4
