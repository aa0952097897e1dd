"""Closed-form hooks named by ``pkmt5.toml`` (formulas of docs/pkmt5.md).

They use the model's parameters, never numbers of their own, so a user who edits the
parameters of the model file gets the right closed form. Nominal geometry only: the exact
model with errors is solved numerically by the engine.
"""
from __future__ import annotations

import numpy as np

from pkmerror.core import screw
from pkmerror.errors import UnreachablePoseError


def task_pose(m, X: np.ndarray) -> np.ndarray:
    """EE pose (N, 4, 4) of X = (x, y, z, alpha, beta) (mm, rad).

    Spindle axis k = z' = Ry(beta) Rx(alpha) e_z; limb 1's constraint fixes the rest:
    y' = unit(k x (O' - A1)), x' = y' x z'.
    """
    X = np.asarray(X, dtype=float)
    x, y, z, a, b = np.moveaxis(X, -1, 0)
    k = np.stack([np.cos(a) * np.sin(b), -np.sin(a), np.cos(a) * np.cos(b)], axis=-1)
    O = np.stack([x, y, z], axis=-1)
    yv = np.cross(k, O - m.parameters["A1"])
    yv /= np.linalg.norm(yv, axis=-1, keepdims=True)
    xv = np.cross(yv, k)
    return screw.make_transform(np.stack([xv, yv, k], axis=-1), O)


def actuators(m, T: np.ndarray) -> np.ndarray:
    """Actuator values (N, 5) = (q1, q2a, q2b, q3a, q3b) in mm at EE poses T (N, 4, 4)."""
    p = m.parameters
    R, O = T[..., :3, :3], T[..., :3, 3]
    B1 = O + np.einsum("...ij,j->...i", R, p["B1"])
    q1 = np.linalg.norm(B1 - p["A1"], axis=-1)
    out = [q1]
    for limb, sy in (("L2", 1.0), ("L3", -1.0)):
        C = O + np.einsum("...ij,j->...i", R, np.array([0.0, sy * p["c"], 0.0]))
        rel = C - np.array([0.0, sy * p["b"], 0.0])
        t = rel[..., 0]
        r = np.hypot(rel[..., 1], rel[..., 2])
        ha = p["l2"] ** 2 - r**2
        D_along = t + p["e"] * (-np.sqrt(np.maximum(ha, 0.0))) / p["l2"]
        D_rad = r * (1.0 - p["e"] / p["l2"])
        hb = p["l3"] ** 2 - D_rad**2
        bad = (ha < 0) | (hb < 0)
        if np.any(bad):
            i = int(np.flatnonzero(bad.reshape(-1))[0])
            if ha.reshape(-1)[i] < 0:
                why = (f"its S centre is {r.reshape(-1)[i]:.1f} mm from the rail, beyond "
                       f"link 2 (l2 = {p['l2']:g} mm)")
            else:
                why = (f"point D is {D_rad.reshape(-1)[i]:.1f} mm from the rail, beyond "
                       f"link 3 (l3 = {p['l3']:g} mm)")
            raise UnreachablePoseError(
                f"limb {limb}: pose {i} is out of reach: {why} "
                f"({int(bad.sum())} pose(s) out of reach)",
                limb=limb, indices=np.flatnonzero(bad.reshape(-1)))
        qa = t - np.sqrt(ha)
        qb = D_along + np.sqrt(hb)
        out += [qa, qb]
    return np.stack(out, axis=-1)
