"""pe.emjm and the strokes: a pose whose joints leave their [limits] ranges never gets a J
as if the machine reached it (limits="raise" default, "nan", "ignore")."""
from __future__ import annotations

import re

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.analysis import workspace
from pkmerror.core import kinematics
from pkmerror.core.model import MACHINES
from pkmerror.errors import InputError, UnreachablePoseError

HEX = (MACHINES / "hexapod.toml").read_text()


def hexapod_with(limits: str):
    """The built-in hexapod with its [limits] table replaced."""
    text = re.sub(r"(?ms)^\[limits\].*?(?=^\[)", "", HEX)
    assert "[limits]" not in text
    return pe.loads_model(text + "\n[limits]\n" + limits)


@pytest.fixture(scope="module")
def cut_model():
    """The hexapod with leg 1's stroke ending at the median leg-1 value over 40 random
    poses of W (the unchecked IK of the model without strokes): half the poses are out."""
    free = hexapod_with("")
    X = workspace.sample(free, 40, "random", seed=4)
    q = kinematics.solve_ik(free, X, check=False).q
    j = free.joint_names.index("L1.leg")
    cut = float(np.median(q[:, j]))
    m = hexapod_with(f'"L1.leg" = [0, {cut}]\n')
    return free, m, X, q[:, j] > cut * (1 + 1e-9)


def test_default_raises_naming_the_joint(cut_model):
    free, m, X, out = cut_model
    assert 0 < out.sum() < len(X)
    first = int(np.flatnonzero(out)[0])
    with pytest.raises(UnreachablePoseError, match=rf"pose {first} .*joint 'L1.leg' = "
                                                   r"[\d.]+ mm is outside its limits"):
        pe.emjm(m, X)
    cfg = kinematics.solve(m, X)                    # a given configuration: checked too
    with pytest.raises(UnreachablePoseError, match="L1.leg"):
        pe.emjm(m, cfg)
    with pytest.raises(UnreachablePoseError, match="L1.leg"):
        pe.emjm(m, X, route="screw")


@pytest.mark.parametrize("route", ["projector", "screw"])
def test_nan_marks_exactly_the_poses_outside(cut_model, route):
    free, m, X, out = cut_model
    J = pe.emjm(m, X, limits="nan", route=route)
    assert np.array_equal(np.isnan(J).all(axis=(1, 2)), out)
    assert not np.isnan(J[~out]).any()
    # reachable poses: the same J as the model without strokes
    assert np.allclose(J[~out], pe.emjm(free, X[~out], route=route), rtol=0, atol=1e-10)


def test_ignore_is_the_unchecked_linear_map(cut_model):
    free, m, X, out = cut_model
    J = pe.emjm(m, X, limits="ignore")
    assert np.allclose(J, pe.emjm(free, X), rtol=0, atol=1e-10)
    with pytest.raises(InputError, match="limits: unknown mode 'skip'"):
        pe.emjm(m, X, limits="skip")


def test_inside_the_strokes_nothing_changes(cut_model):
    """Poses that keep every joint in range: the default gives the unchecked J."""
    free, m, X, out = cut_model
    assert np.allclose(pe.emjm(m, X[~out]), pe.emjm(m, X[~out], limits="ignore"),
                       rtol=0, atol=1e-10)      # the fused IK and the given one: rounding
