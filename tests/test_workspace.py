"""Workspace samplers: inside the box, deterministic, uniform, validated."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import pytest

from pkmerror.analysis import workspace
from pkmerror.errors import InputError


@dataclass
class Box:
    """Just the task-space part of a model (mm, rad)."""

    name: str = "box"
    task_names: tuple = ("x", "y", "alpha")
    task_kinds: tuple = ("length", "length", "angle")
    workspace_lower: np.ndarray = field(default_factory=lambda: np.array([-200.0, -150.0, -0.26]))
    workspace_upper: np.ndarray = field(default_factory=lambda: np.array([200.0, 150.0, 0.26]))


def inside(m, X):
    return np.all((X >= m.workspace_lower) & (X <= m.workspace_upper))


@pytest.mark.parametrize("method", ["sobol", "random"])
@pytest.mark.parametrize("n", [1, 100, 256])
def test_points_inside_box_and_deterministic(method, n):
    m = Box()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the non-power-of-two Sobol path must stay quiet
        X = workspace.sample(m, n, method=method, seed=3)
    assert X.shape == (n, 3)
    assert inside(m, X)
    np.testing.assert_array_equal(X, workspace.sample(m, n, method=method, seed=3))
    if n > 1:
        assert not np.array_equal(X, workspace.sample(m, n, method=method, seed=4))


def test_sobol_power_of_two_is_prefix_of_larger_sample():
    # random_base2 with the same scramble: 512 points are the first half of 1024.
    m = Box()
    np.testing.assert_array_equal(workspace.sample(m, 512), workspace.sample(m, 1024)[:512])


def test_sobol_is_uniform_over_the_box():
    m = Box()
    X = workspace.sample(m, 1024)
    u = (X - m.workspace_lower) / (m.workspace_upper - m.workspace_lower)
    # Balanced Sobol points: mean 1/2 and variance 1/12 per axis, far tighter than i.i.d.
    np.testing.assert_allclose(u.mean(axis=0), 0.5, atol=2e-3)
    np.testing.assert_allclose(u.var(axis=0), 1 / 12, atol=2e-3)
    # Every axis-aligned half of the box gets half the points.
    for j in range(3):
        assert abs((u[:, j] < 0.5).sum() - 512) <= 2


def test_grid_has_n_points_per_axis():
    m = Box()
    X = workspace.sample(m, 4, method="grid")
    assert X.shape == (4**3, 3)
    assert len({tuple(r) for r in X}) == 64
    for j in range(3):
        np.testing.assert_allclose(np.unique(X[:, j]), np.linspace(m.workspace_lower[j], m.workspace_upper[j], 4))
    # corners included, first coordinate slowest
    np.testing.assert_array_equal(X[0], m.workspace_lower)
    np.testing.assert_array_equal(X[-1], m.workspace_upper)
    assert X[1, 0] == X[0, 0] and X[1, 2] > X[0, 2]


def test_grid_of_one_is_centre():
    m = Box()
    np.testing.assert_allclose(workspace.sample(m, 1, method="grid"), [[0.0, 0.0, 0.0]])


@pytest.mark.parametrize("n", [0, -3, 2.5, True, "8"])
def test_bad_count(n):
    with pytest.raises(InputError):
        workspace.sample(Box(), n)


def test_unknown_method():
    with pytest.raises(InputError, match="halton"):
        workspace.sample(Box(), 8, method="halton")


@pytest.mark.parametrize("lo, hi", [(10.0, 10.0), (20.0, -20.0), (np.nan, 1.0)])
def test_empty_box_names_coordinate(lo, hi):
    m = Box()
    m.workspace_lower = m.workspace_lower.copy()
    m.workspace_upper = m.workspace_upper.copy()
    m.workspace_lower[1], m.workspace_upper[1] = lo, hi
    with pytest.raises(InputError, match="'y'"):
        workspace.sample(m, 8)


def test_huge_grid_refused():
    with pytest.raises(InputError, match="grid"):
        workspace.sample(Box(), 1000, method="grid")
