"""Validation of the EMJM against the exact nonlinear model (docs/method.md section 1).

- :func:`finite_difference_emjm`: central differences of the exact FK with errors, every
  column at every pose in one batched solve;
- :func:`second_order_gaps`: |nonlinear - linear| pose error against the error size s,
  whose log-log slope is 2 for a correct first-order model;
- :func:`validate`: both at random poses of W (``pkmerror validate``).

Position rows are those of the model's tool point (``m.tool``, O' by default): the exact
side moves that point with the exact FK poses, the linear side is :mod:`pkmerror.core.toolpoint`.

Kept apart from :mod:`pkmerror.core.errormodel` (which it checks) so that the specification and
its checks do not share a module. Units: mm and rad.
"""
from __future__ import annotations

import numpy as np

from pkmerror.core import kinematics as kin
from pkmerror.core import screw, toolpoint
from pkmerror.core.errormodel import emjm
from pkmerror.errors import ConvergenceError
from pkmerror.core.model import Model

__all__ = ["finite_difference_emjm", "validate", "second_order_gaps"]


def finite_difference_emjm(m: Model, X, h_length: float = 1e-2, h_angle: float = 1e-4,
                           ik=None) -> np.ndarray:
    """EMJM (..., 6, n) by central differences of the exact nonlinear model at task poses
    X or a Configuration (then (N, 6, n)): every column at every pose in one batched exact
    FK (2 n configurations a pose, each from the nominal one, X's IK solved once unless
    ``ik`` is given). Steps in mm and rad."""
    ik = kin.configuration(m, X, ik, joint_limits=True)
    shape = (ik.n,) if isinstance(X, kin.Configuration) else kin.as_batch(
        X, len(m.task_names), "X")[1]
    N, n = ik.n, m.n_errors
    h = np.array([h_angle if k == "angle" else h_length for k in m.error_kinds])
    G = np.concatenate([np.diag(h), -np.diag(h)])           # (2n, n)
    start = ik.repeat(2 * n)
    g = np.tile(G, (N, 1))
    fk = kin.solve_fk(m, start.q[:, list(m.actuated)], g, start=start, tol=1e-12,
                      max_iter=30, raise_on_fail=False)
    if np.any(fk.residual > 1e-10):     # 1e-12 can sit below rounding: 1e-10 is accepted
        raise ConvergenceError(f"{m.name}: exact FK failed in the finite-difference "
                               f"validator (residual {fk.residual.max():.3g} mm)")
    Tn = start.T_ee
    dp = _point_motion(Tn, fk.T_ee, toolpoint.tool_point(m))
    dth = screw.log_so3(fk.T_ee[:, :3, :3] @ np.swapaxes(Tn[:, :3, :3], -1, -2))
    d = np.concatenate([dp, dth], axis=-1).reshape(N, 2, n, 6)
    J = (d[:, 0] - d[:, 1]) / (2 * h[None, :, None])
    return np.swapaxes(J, -1, -2).reshape(shape + (6, n))


def _point_motion(Tn, Ta, r):
    """Exact displacement (N, 3) mm of the EE point r (EE axes) from pose Tn to pose Ta."""
    return (Ta[:, :3, :3] - Tn[:, :3, :3]) @ r + Ta[:, :3, 3] - Tn[:, :3, 3]


def validate(m: Model, n_poses: int = 50, seed: int = 0, sizes=None, progress=None) -> dict:
    """Compare the EMJM with the exact model at ``n_poses`` random poses of W.

    Returns a dict with, per error column, the worst relative difference between central
    differences and the EMJM (``rel_err``, relative to the column's largest entry over the
    poses; columns that are zero to rounding report their absolute difference instead and
    are flagged ``zero``), and the second-order check: for error vectors of size s (mm for
    lengths, deg for angles, random signs) the worst |nonlinear - linear| pose error, and
    the log-log slope of that against s (2 for a correct first-order model).
    """
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    X = lo + rng.random((n_poses, lo.size)) * (hi - lo)
    ik = kin.solve_ik(m, X)
    J = toolpoint.emjm_at(m, X, ik=ik)
    if progress:
        progress("EMJM done; finite differences of the exact model")
    Jfd = finite_difference_emjm(m, X, ik=ik)
    scale = np.max(np.abs(J), axis=(0, 1))
    diff = np.max(np.abs(Jfd - J), axis=(0, 1))
    zero = scale < 1e-9 * max(np.max(scale), 1.0)
    rel = np.where(zero, diff, diff / np.where(zero, 1.0, scale))
    sizes = np.geomspace(1e-3, 1e-1, 5) if sizes is None else np.asarray(sizes)
    unit = np.array([np.pi / 180 if k == "angle" else 1.0 for k in m.error_kinds]) * \
        rng.choice([-1.0, 1.0], size=m.n_errors)
    gaps, slope = second_order_gaps(m, X, unit, sizes, J=J, ik=ik, progress=progress)
    return {"X": X, "names": m.error_names, "rel_err": rel, "abs_err": diff, "scale": scale,
            "zero": zero, "sizes": sizes, "gap_position": gaps[:, 0],
            "gap_orientation": gaps[:, 1], "slope_position": slope[0],
            "slope_orientation": slope[1], "worst_rel": float(np.max(rel[~zero], initial=0.0))}


def second_order_gaps(m: Model, X, direction, sizes, J=None, ik=None, progress=None):
    """Worst |nonlinear - linear| pose error over poses X for errors ``s * direction``:
    (gaps (len(sizes), 2), mm and rad; their log-log slopes (2,) against s: 2 for a
    correct first-order model)."""
    ik = kin.configuration(m, X, ik, joint_limits=True)      # X's IK, solved once
    J = toolpoint.emjm_at(m, ik.X, ik=ik) if J is None else J
    sizes, gaps = np.asarray(sizes, dtype=float), []
    r = toolpoint.tool_point(m)
    for s in sizes:
        g = s * np.asarray(direction, dtype=float)
        d = kin.pose_error(m, ik, g) - J @ g
        if np.any(r):            # the exact motion of the tool point, from the exact poses
            Ta = kin.solve_fk(m, ik.q[:, list(m.actuated)], g, start=ik).T_ee
            d[:, :3] = _point_motion(ik.T_ee, Ta, r) - (J @ g)[:, :3]
        gaps.append([np.max(np.linalg.norm(d[:, :3], axis=1)),
                     np.max(np.linalg.norm(d[:, 3:], axis=1))])
        if progress:
            progress(f"second-order check at s = {s:.3g}")
    gaps = np.array(gaps)
    slopes = np.array([np.polyfit(np.log(sizes), np.log(gaps[:, k]), 1)[0] for k in range(2)])
    return gaps, slopes
