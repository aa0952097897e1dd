"""The calibration's lowest layer: its constants, the prior of the identified errors,
the check of the measurement arrays, the rigid fit of two point sets and the actuator ranges
over W. The identification (:mod:`pkmerror.calibration.identification`), its consistency test
(:mod:`pkmerror.calibration.checks`) and the validation (:mod:`pkmerror.calibration.validation`)
all stand on it; it imports none of them. Units mm and rad."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pkmerror.core import kinematics as kin, screw
from pkmerror.errors import InputError

#: measurement noise std (mm per axis, rad per axis)
DEFAULT_SIGMA = (0.01, 2e-5)
#: Huber constant of the robust loss, in sigma (of one normal variate; see huber_threshold)
HUBER_C = 3.0
#: a row whose normalized residual exceeds this (in sigma) after the fit is an outlier
OUTLIER_Z = 4.0
#: rank threshold of the base-parameter analysis, relative to the largest |R_ii| of the QR
RANK_RTOL = 1e-10


def prior_stds(m, prior, names, check: bool = True) -> np.ndarray:
    """Prior std of each error in ``names`` (model units)."""
    idx = [m.error_names.index(n) for n in names]
    # every Model has its tolerances (the file's, else model.DEFAULT_TOLERANCES)
    full = np.array(m.tolerances, dtype=float).reshape(-1)
    if full.size != m.n_errors:
        raise InputError(f"model tolerances have {full.size} values, expected {m.n_errors}")
    if prior is not None:
        if isinstance(prior, dict):
            for k, v in prior.items():
                if k not in m.error_names:
                    raise InputError(f"prior: unknown error name {k!r} in model {m.name!r}")
                try:
                    full[m.error_names.index(k)] = float(v)
                except (TypeError, ValueError):
                    raise InputError(f"prior: the std of error {k!r} is not a number: "
                                     f"{v!r}") from None
        else:
            p = np.asarray(prior, dtype=float).reshape(-1)
            if p.size == m.n_errors:
                full = p.copy()
            elif p.size == len(names):
                full[idx] = p
            else:
                raise InputError(f"prior: expected {m.n_errors} or {len(names)} values, "
                                 f"got {p.size}")
    s = full[idx]
    bad = ~(np.isfinite(s) & (s > 0))
    if not check:
        bad = ~(np.isfinite(s) & (s >= 0))
    if np.any(bad):
        raise InputError(f"prior: the std of error {names[int(np.flatnonzero(bad)[0])]!r} "
                         f"must be a positive number, got {s[bad][0]}")
    return s


def kabsch(A, B):
    """Rigid T (4x4) minimising sum |T a - b|^2 over point sets A, B (n, 3)."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return screw.make_transform(R, cb - R @ ca)


def check_inputs(m, q, measured, points):
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != m.n_actuators:
        raise InputError(f"q must have shape (N, {m.n_actuators}) ({', '.join(m.actuator_names)})"
                         f", got {q.shape}")
    meas = np.asarray(measured, dtype=float)
    N = q.shape[0]
    if points is None:
        if meas.shape != (N, 4, 4):
            raise InputError(f"measured must have shape ({N}, 4, 4) for full poses, got "
                             f"{meas.shape}")
    else:
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if meas.shape != (N, len(points), 3):
            raise InputError(f"measured must have shape ({N}, {len(points)}, 3) for "
                             f"{len(points)} target(s), got {meas.shape}")
    for what, a in (("q", q), ("measured", meas)):
        bad = ~np.isfinite(a.reshape(N, -1)).all(1)
        if np.any(bad):
            raise InputError(f"{what}: measurement {int(np.flatnonzero(bad)[0])} is not finite")
    return q, meas, points


#: actuator ranges: the range over the workspace widened by this fraction of its span
RANGE_MARGIN = 0.05


def actuator_range(m, n: int = 1024):
    """(lower, upper) (n_act,) of the actuator values over W (IK at a Sobol sample and the
    corners of the task box), widened by RANGE_MARGIN of the span on each side; mm / rad.
    An actuator with a stroke in the model's ``[limits]`` has that stroke instead."""
    lo, hi = _actuator_range(m, n)
    lim = m.limits[list(m.actuated)]
    return (np.where(np.isfinite(lim[:, 0]), lim[:, 0], lo),
            np.where(np.isfinite(lim[:, 1]), lim[:, 1], hi))


@lru_cache(maxsize=8)
def _actuator_range(m, n):
    from itertools import product
    from pkmerror.analysis import workspace
    lo, hi = m.workspace_lower, m.workspace_upper
    corners = np.array(list(product(*zip(lo, hi))), dtype=float)
    X = np.concatenate([workspace.sample(m, n, "sobol", 0), corners])
    q = kin.solve_ik(m, X, check=False).actuators
    a, b = q.min(0), q.max(0)
    span = np.maximum(b - a, 1e-9)
    return a - RANGE_MARGIN * span, b + RANGE_MARGIN * span
