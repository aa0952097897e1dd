"""Closed-form hooks named by ``pkmt5.toml`` (formulas of docs/pkmt5.md).

They use the model's parameters, never numbers of their own, so a user who edits the
parameters of the model file gets the right closed form. Nominal geometry only: the exact
model with errors is solved numerically by the engine.
"""
from __future__ import annotations

import numpy as np

from pkmerror.errors import UnreachablePoseError


def task_pose(m, X: np.ndarray) -> np.ndarray:
    """EE pose (N, 4, 4) of X = (x, y, z, alpha, beta) (mm, rad).

    Spindle axis k = z' = Ry(beta) Rx(alpha) e_z; limb 1's constraint fixes the rest:
    y' = unit(k x (O' - A1)), x' = y' x z'. Written into the columns of T directly, with
    the cross products by index (np.cross costs ~25 us a call on one pose; the hook runs
    on every ``pe.emjm(m, X)``).
    """
    X = np.asarray(X, dtype=float)
    c, s = np.cos(X[..., 3:]), np.sin(X[..., 3:])          # (alpha, beta)
    T = np.zeros(X.shape[:-1] + (4, 4))
    k = T[..., :3, 2]
    k[..., 0], k[..., 1], k[..., 2] = c[..., 0] * s[..., 1], -s[..., 0], c[..., 0] * c[..., 1]
    yv = _cross(k, X[..., :3] - m.parameters["A1"])
    yv /= np.sqrt(np.add.reduce(yv * yv, axis=-1, keepdims=True))
    T[..., :3, 0], T[..., :3, 1] = _cross(yv, k), yv
    T[..., :3, 3], T[..., 3, 3] = X[..., :3], 1.0
    return T


_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """u x v over the last axis (3,), the same products and differences as np.cross."""
    return u[..., _NEXT] * v[..., _PREV] - u[..., _PREV] * v[..., _NEXT]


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
