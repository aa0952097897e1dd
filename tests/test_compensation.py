"""Compensation: inverse kinematics of the machine *with* geometric errors.

The commands from ``inverse_kinematics(m, X, errors=g)`` must drive the exact machine with
those errors (exact FK, started from home, not from the IK's own configuration) to the task
coordinates X: the same O' and the same spindle axis. The EE spin fixed by limb 1's
constraint is the machine's own and may differ from the nominal one.
"""
from __future__ import annotations

import numpy as np

import pkmerror as pe
from pkmerror.core import kinematics as kin


def _errors(m, rng, size_mm=0.5, size_deg=0.5):
    kinds = np.array(m.error_kinds)
    return rng.uniform(-1, 1, m.n_errors) * np.where(kinds == "angle", np.radians(size_deg),
                                                     size_mm)


def test_compensated_commands_reach_the_task_pose(pkmt5):
    rng = np.random.default_rng(7)
    X = pe.sample_workspace(pkmt5, 40, "random", 11)
    g = _errors(pkmt5, rng)
    q = pe.inverse_kinematics(pkmt5, X, errors=g)
    q_nom = pe.inverse_kinematics(pkmt5, X)
    assert np.max(np.abs(q - q_nom)) > 0.1          # the errors do need compensating
    T = pe.forward_kinematics(pkmt5, q, g)          # exact FK from home, independent start
    Tn = kin.task_pose(pkmt5, X)
    np.testing.assert_allclose(T[:, :3, 3], Tn[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(T[:, :3, 2], Tn[:, :3, 2], atol=1e-10)    # spindle axis z'
    # uncompensated commands miss by the size the errors imply
    T0 = pe.forward_kinematics(pkmt5, q_nom, g)
    assert np.max(np.linalg.norm(T0[:, :3, 3] - Tn[:, :3, 3], axis=1)) > 0.5


def test_zero_errors_give_nominal_commands(pkmt5):
    X = pe.sample_workspace(pkmt5, 5, "random", 2)
    np.testing.assert_allclose(pe.inverse_kinematics(pkmt5, X, errors=np.zeros(pkmt5.n_errors)),
                               pe.inverse_kinematics(pkmt5, X), atol=1e-9)
