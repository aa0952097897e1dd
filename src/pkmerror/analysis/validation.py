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
    try:
        Jfd = finite_difference_emjm(m, X, ik=ik)
    except ConvergenceError as exc:
        raise ConvergenceError(_fk_failure(m, X, ik, J, exc)) from None
    scale = np.max(np.abs(J), axis=(0, 1))
    diff = np.max(np.abs(Jfd - J), axis=(0, 1))
    zero = scale < 1e-9 * max(np.max(scale), 1.0)
    rel = np.where(zero, diff, diff / np.where(zero, 1.0, scale))
    sizes = np.geomspace(1e-3, 1e-1, 5) if sizes is None else np.asarray(sizes)
    unit = np.array([np.pi / 180 if k == "angle" else 1.0 for k in m.error_kinds]) * \
        rng.choice([-1.0, 1.0], size=m.n_errors)
    gaps, slope = second_order_gaps(m, X, unit, sizes, J=J, ik=ik, progress=progress)
    res = {"X": X, "names": m.error_names, "rel_err": rel, "abs_err": diff, "scale": scale,
           "zero": zero, "sizes": sizes, "gap_position": gaps[:, 0],
           "gap_orientation": gaps[:, 1], "slope_position": slope[0],
           "slope_orientation": slope[1], "worst_rel": float(np.max(rel[~zero], initial=0.0))}
    res["diagnosis"] = (diagnose(m, X, ik, J, Jfd, scale, zero, sizes[0], unit, gaps[0, 0])
                        if res["worst_rel"] > REL_TOL else None)
    return res


def _fk_failure(m: Model, X, ik, J, exc) -> str:
    """The one line when the exact FK of the differences does not close at the default
    steps: whether it does at a tenth of them, and how well those differences agree."""
    try:
        fine = finite_difference_emjm(m, X, h_length=1e-3, h_angle=1e-5, ik=ik)
    except ConvergenceError:
        bad = []
        for i in range(len(X)):                  # which poses: one at a time
            try:
                finite_difference_emjm(m, X[i:i + 1], h_length=1e-3, h_angle=1e-5,
                                       ik=ik.take(slice(i, i + 1)))
            except ConvergenceError:
                bad.append(i)
        worst = np.max(np.abs(J[bad]), axis=(0, 1, 2)) if bad else np.nan
        return (f"{exc}, and at a tenth of the steps too, at {len(bad)} of the {len(X)} "
                f"poses (first X = {np.array2string(X[bad[0]], precision=4) if bad else '-'}"
                f", where the EMJM amplifies errors up to {worst:.3g} times, mm per mm or "
                f"rad): a pose near a singular configuration, where the exact model is "
                f"strongly curved")
    scale = np.max(np.abs(J), axis=(0, 1))
    nz = scale >= 1e-9 * max(np.max(scale), 1.0)
    rel = float(np.max(np.abs(fine - J)[..., nz] / scale[nz]))
    return (f"{exc} at steps of 0.01 mm / 1e-4 rad; at a tenth of them it does, and the "
            f"differences agree with the EMJM to {rel:.2e} (relative): the exact model is "
            f"strongly curved at these poses, its errors amplified up to {np.max(scale):.3g} "
            f"times (mm per mm, or mm per rad), e.g. near a singular configuration")


#: the EMJM passes when central differences of the exact model agree to this (relative)
REL_TOL = 1e-6


def diagnose(m: Model, X, ik, J, Jfd, scale, zero, s_small, unit, gap_small) -> str:
    """One line on a failed comparison: differences that fall as h^2 when the steps are
    divided by 10 mean the EMJM is right and the exact model strongly curved (a pose near
    a singular configuration: of J_x, or of the passive joints' closure); differences that
    do not fall mean the EMJM and the exact model disagree; differences that grow (more
    than 3 times) are the rounding of the exact FK in columns near zero."""
    nz = ~zero
    per_pose = np.max(np.abs(Jfd - J)[..., nz] / scale[nz], axis=(1, 2))
    k = int(np.argmax(per_pose))
    fine = finite_difference_emjm(m, X, h_length=1e-3, h_angle=1e-5, ik=ik)
    rel_fine = float(np.max(np.abs(fine - J)[..., nz] / scale[nz]))
    worst = float(per_pose[k])
    where = f"pose X = {np.array2string(X[k], precision=4)}"
    if rel_fine > 3 * worst:            # rounding: it grows (as 1/h) when the steps shrink
        col = np.max(np.abs(Jfd - J), axis=(0, 1)) / np.where(zero, 1.0, scale)
        c = int(np.argmax(np.where(zero, 0.0, col)))
        return (f"the differences are limited by rounding, not by the EMJM: they grow as the "
                f"steps shrink (worst relative difference {worst:.2e} at steps 0.01 mm / 1e-4 "
                f"rad, {rel_fine:.2e} at a tenth of them), in columns as small as "
                f"{scale[c] / np.max(scale):.1e} of the largest (worst {m.error_names[c]}, "
                f"absolute difference {col[c] * scale[c]:.1e})")
    if rel_fine > worst / 30:
        return (f"the EMJM disagrees with the exact model: the central differences do not "
                f"converge to it as the steps shrink (worst relative difference {worst:.2e} at "
                f"steps 0.01 mm / 1e-4 rad, {rel_fine:.2e} at a tenth of them; {where})")
    lin = float(np.max(np.linalg.norm(J[:, :3] @ (s_small * unit), axis=1)))
    share = gap_small / max(lin, 1e-300)
    return (f"near-singular poses: the central differences converge to the EMJM as h^2 "
            f"(worst relative difference {worst:.2e} at steps 0.01 mm / 1e-4 rad, "
            f"{rel_fine:.2e} at a tenth of them), so the EMJM is right and the exact model "
            f"is strongly curved there: at errors of size {s_small:.3g} (mm | deg) the "
            f"second-order term is {share:.0%} of the first-order one (worst at {where}; "
            f"a configuration near a singular one, of J_x or of the passive joints)")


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
