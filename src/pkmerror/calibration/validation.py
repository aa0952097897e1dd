"""Validation of a calibration on measurements it was not fitted to (docs/calibration.md,
*Validate*): position errors before and after, ISO 9283-style pose accuracy and
repeatability. (k-fold cross-validation, which calibrates, is
:func:`pkmerror.calibration.identification.cross_validate`.)

- "before" is the nominal machine (all errors 0) seen through the calibration's
  registration (and targets); "after" is the calibrated machine. Both predict the
  measurement at the validation commands; the error of a row is |measured - predicted|
  (mm) per target (or of O' for full poses).
- Pose accuracy (ISO 9283, AP): for each distinct command, the distance from the
  barycentre of the measured positions (over its repeats) to the predicted one.
- Repeatability (ISO 9283, RP): where a command is repeated n >= 2 times,
  RP = mean(l) + 3 std(l), l_j = |P_j - barycentre|; it does not depend on the model.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from pkmerror.calibration.base import check_inputs

__all__ = ["validate", "position_stats"]


def position_stats(e) -> dict:
    """rms, max and 95th percentile (mm) of position error norms e."""
    e = np.asarray(e, float).reshape(-1)
    return dict(rms=float(np.sqrt(np.mean(e ** 2))), max=float(e.max()),
                p95=float(np.percentile(e, 95)))


def _positions(cal, P):
    """(N, k, 3) positions of predictions or measurements: O' of poses, or the targets."""
    P = np.asarray(P, float)
    return P[:, None, :3, 3] if cal.points is None else P


def _groups(q):
    """Rows grouped by identical commands (rounded to 1e-9), in order of first row."""
    keys = {}
    for i, row in enumerate(np.round(np.asarray(q, float), 9)):
        keys.setdefault(tuple(row), []).append(i)
    return list(keys.values())


def _iso9283(Pm, Pb, Pa, groups):
    """Per distinct command: AP before / after (mm, largest over targets), RP (mm)."""
    out = []
    for rows in groups:
        bary = Pm[rows].mean(0)                                   # (k, 3)
        ap_b = float(np.linalg.norm(bary - Pb[rows[0]], axis=-1).max())
        ap_a = float(np.linalg.norm(bary - Pa[rows[0]], axis=-1).max())
        rp = float("nan")
        if len(rows) >= 2:
            ll = np.linalg.norm(Pm[rows] - bary, axis=-1)           # (n, k)
            rp = float((ll.mean(0) + 3 * ll.std(0, ddof=1)).max())
        out.append(dict(row=int(rows[0]), repeats=len(rows), ap_before=ap_b, ap_after=ap_a,
                        rp=rp))
    return out


def validate(cal, q, measured) -> dict:
    """Position errors of ``cal`` at validation commands q (N, n_act) against their
    measurements (as for :func:`pkmerror.calibrate`, in the calibration's instrument
    frame). Returns dict(n, before, after (rms / max / p95, mm), poses (per distinct
    command: row, repeats, ap_before, ap_after, rp, mm), repeatability (largest RP, mm,
    or nan when nothing is repeated), errors_before / errors_after (N, k) per row and
    target, rotation_rms_before / _after (rad, full poses))."""
    m = cal.model
    q, meas, _ = check_inputs(m, q, measured, cal.points)
    nominal = replace(cal, errors=dict.fromkeys(m.error_names, 0.0))  # same frame and targets
    Tb, Ta = nominal.predict(q), cal.predict(q)
    Pm, Pb, Pa = _positions(cal, meas), _positions(cal, Tb), _positions(cal, Ta)
    eb = np.linalg.norm(Pm - Pb, axis=-1)
    ea = np.linalg.norm(Pm - Pa, axis=-1)
    poses = _iso9283(Pm, Pb, Pa, _groups(q))
    rps = [p["rp"] for p in poses if p["repeats"] >= 2]
    out = dict(n=len(q), before=position_stats(eb), after=position_stats(ea), poses=poses,
               repeatability=float(max(rps)) if rps else float("nan"),
               ap_after_max=float(max(p["ap_after"] for p in poses)),
               ap_before_max=float(max(p["ap_before"] for p in poses)),
               errors_before=eb, errors_after=ea)
    if cal.points is None:
        from pkmerror.core.screw import pose_difference
        rb = np.linalg.norm(pose_difference(meas, Tb)[:, 3:], axis=1)
        ra = np.linalg.norm(pose_difference(meas, Ta)[:, 3:], axis=1)
        out["rotation_rms_before"] = float(np.sqrt(np.mean(rb ** 2)))
        out["rotation_rms_after"] = float(np.sqrt(np.mean(ra ** 2)))
    return out
