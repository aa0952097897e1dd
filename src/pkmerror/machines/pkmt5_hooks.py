"""Closed-form hooks named by ``pkmt5.toml`` (formulas of docs/pkmt5.md).

They use the model's parameters, never numbers of their own, so a user who edits the
parameters of the model file gets the right closed form. Nominal geometry only: the exact
model with errors is solved numerically by the engine.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from pkmerror.errors import UnreachablePoseError


def task_pose(m, X: np.ndarray) -> np.ndarray:
    """EE pose (N, 4, 4) of X = (x, y, z, alpha, beta) (mm, rad).

    Spindle axis k = z' = Ry(beta) Rx(alpha) e_z; limb 1's constraint fixes the rest:
    y' = unit(k x (O' - A1)), x' = y' x z'. Compiled (numba, cached on disk): the hook runs
    on every ``pe.emjm(m, X)``, and numpy's per-call cost on one pose was 30 us.
    """
    X = np.asarray(X, dtype=float)
    T = np.empty(X.shape[:-1] + (4, 4))
    _task_pose(np.ascontiguousarray(X.reshape(-1, X.shape[-1])),
               np.asarray(m.parameters["A1"], dtype=float), T.reshape(-1, 4, 4))
    return T


@njit(cache=True, nogil=True)
def _task_pose(X, A1, T):
    for i in range(X.shape[0]):
        ca, sa, cb, sb = np.cos(X[i, 3]), np.sin(X[i, 3]), np.cos(X[i, 4]), np.sin(X[i, 4])
        k0, k1, k2 = ca * sb, -sa, ca * cb                      # z', the spindle axis
        d0, d1, d2 = X[i, 0] - A1[0], X[i, 1] - A1[1], X[i, 2] - A1[2]
        y0, y1, y2 = k1 * d2 - k2 * d1, k2 * d0 - k0 * d2, k0 * d1 - k1 * d0
        n = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        y0, y1, y2 = y0 / n, y1 / n, y2 / n
        x0, x1, x2 = y1 * k2 - y2 * k1, y2 * k0 - y0 * k2, y0 * k1 - y1 * k0
        T[i, 0, 0], T[i, 0, 1], T[i, 0, 2], T[i, 0, 3] = x0, y0, k0, X[i, 0]
        T[i, 1, 0], T[i, 1, 1], T[i, 1, 2], T[i, 1, 3] = x1, y1, k1, X[i, 1]
        T[i, 2, 0], T[i, 2, 1], T[i, 2, 2], T[i, 2, 3] = x2, y2, k2, X[i, 2]
        T[i, 3, 0], T[i, 3, 1], T[i, 3, 2], T[i, 3, 3] = 0.0, 0.0, 0.0, 1.0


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
