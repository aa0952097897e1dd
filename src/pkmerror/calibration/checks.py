"""The consistency test of a calibration, its outliers, warnings and the diagnosis of a
failed fit (docs/calibration.md, *Can the result be trusted?*).

Every fit gets :attr:`Calibration.fit`: the inliers' reduced chi-square against ``sigma``,
its p-value, the position residual rms before and after (mm), the condition number of the
scaled identification Jacobian over its rank, and the outliers. A fit fails the test when

- the inliers' chi2/dof exceeds :data:`CHI2_LIMIT` (a factor, not a p-value: real noise is
  rarely exactly ``sigma``);
- more than :data:`OUTLIER_FRACTION` of the rows are outliers (a robust loss must not hide
  the mistakes it should diagnose);
- the position rms is larger after than before.

The likely cause is then found by testing each alternative in turn: rotations or positions
in other units (judged before the fit, from the measurements against the nominal machine),
``frame="unknown"``, a prior (tolerances) tighter than the machine's errors, a ``sigma``
too small by a factor k. The first alternative that explains the data is named.
"""
from __future__ import annotations

import warnings

import numpy as np

from pkmerror.core import kinematics as kin, screw
from pkmerror.calibration.base import OUTLIER_Z, RANK_RTOL, actuator_range, kabsch, prior_stds
from pkmerror.errors import CalibrationError

__all__ = ["CalibrationError", "CHI2_LIMIT", "OUTLIER_FRACTION", "PRIOR_Z",
           "normalized_residuals", "position_norms", "unit_verdict", "assess"]

#: a fit fails when the inliers' chi2/dof exceeds this factor
CHI2_LIMIT = 4.0
#: ... or when more than this fraction of the rows are outliers
OUTLIER_FRACTION = 0.25
#: an estimate beyond this many prior std (with wider tolerances) means the prior conflicts
PRIOR_Z = 3.0
#: near-duplicate poses: commands within this fraction of the actuator range on every axis
DUPLICATE_RTOL = 1e-3
_LENGTH_UNITS = {"m": 1e-3, "cm": 0.1, "in": 1 / 25.4, "um": 1e3}


class CalibrateCall(dict):
    """The keyword arguments of one :func:`pkmerror.calibrate` call, and ``calibrate``
    itself: the diagnosis refits alternatives through it. calibrate passes it down, so
    this module never imports the one that calls it."""

    def __init__(self, calibrate, **kwargs):
        super().__init__(kwargs)
        self.calibrate = calibrate


def normalized_residuals(r_white, k: int) -> np.ndarray:
    """Normalized residual (sigma) of each row from its whitened residual (N, k): the |z| of
    one normal variate with the same tail probability as the row's chi-square (k
    components), so that 4 sigma means the same for poses (k = 6) and targets."""
    from scipy import stats
    d2 = np.sum(np.asarray(r_white, float) ** 2, axis=1)
    sf = stats.chi2.sf(d2, k)
    with np.errstate(divide="ignore"):
        z = np.sqrt(stats.chi2.isf(np.maximum(sf, 1e-300), 1))
    return np.where(sf > 1e-300, z, np.sqrt(d2))          # beyond 37 sigma: the norm itself


def position_norms(r, points) -> np.ndarray:
    """Position residual norm of each row (mm): |dp| of a pose, the largest over targets."""
    r = np.asarray(r, float)
    if points is None:
        return np.linalg.norm(r[:, :3], axis=1)
    return np.linalg.norm(r.reshape(len(r), -1, 3), axis=-1).max(1)


def _rms_pos(r, points) -> float:
    r = np.asarray(r, float)
    if points is None:
        return float(np.sqrt(np.mean(np.sum(r[:, :3] ** 2, 1))))
    return float(np.sqrt(np.mean(np.sum(r.reshape(len(r), -1, 3) ** 2, -1))))


# --------------------------------------------------------------------------- units
def _pairs(n):
    """Deterministic pose pairs: neighbours and the half-way partner."""
    i = np.arange(n)
    a = np.concatenate([i, i])
    b = np.concatenate([(i + 1) % n, (i + n // 2) % n])
    keep = a != b
    return a[keep], b[keep]


def unit_verdict(pb) -> str:
    """"" when the measurements match the nominal machine in scale, else one line naming
    the unit mistake. Judged before any fit, from frame-invariant quantities: distances
    between measured positions against the nominal ones (slope 1, 1e-3 for metres...), and
    the angles between measured orientations against the nominal ones (slope pi/180 when
    radians were read as degrees)."""
    if len(pb.q) < 3:
        return ""
    T = pb.nominal_fk().T_ee
    a, b = _pairs(len(pb.q))
    if pb.points is None:
        Pn, Pm = T[:, None, :3, 3], pb.measured[:, None, :3, 3]
    else:
        Pn = np.einsum("nij,kj->nki", T[:, :3, :3], pb.points) + T[:, None, :3, 3]
        Pm = pb.measured
    dn = np.linalg.norm(Pn[a] - Pn[b], axis=-1).reshape(-1)
    dm = np.linalg.norm(Pm[a] - Pm[b], axis=-1).reshape(-1)
    ok = dn > 1.0                                   # mm: pairs far enough apart to scale
    if ok.sum() >= 3:
        s = float(np.median(dm[ok] / dn[ok]))
        if abs(s - 1) > 0.05:
            for unit, f in _LENGTH_UNITS.items():
                if abs(s / f - 1) < 0.05:
                    return (f"the positions look like {unit}, not mm: distances between "
                            f"measured poses are {s:.4g} times the nominal ones (declare "
                            f"the unit, e.g. 'x [{unit}]' in the header, or --units)")
            return (f"the distances between measured positions are {s:.4g} times the "
                    f"nominal ones: check the position units (mm expected) and --points")
    if pb.points is not None:
        return ""
    Rn, Rm = T[:, :3, :3], pb.measured[:, :3, :3]
    an = np.linalg.norm(screw.log_so3(Rn[a] @ np.swapaxes(Rn[b], 1, 2)), axis=1)
    am = np.linalg.norm(screw.log_so3(Rm[a] @ np.swapaxes(Rm[b], 1, 2)), axis=1)
    if np.median(an) < np.radians(2):               # too little rotation to judge a slope
        return ""
    miss = {s: float(np.median(np.abs(am - s * an))) for s in (1.0, np.pi / 180)}
    if miss[np.pi / 180] < 0.1 * miss[1.0]:
        return ("the rotations look like radians read as degrees: the angles between "
                "measured orientations are pi/180 times the nominal ones (declare "
                "'rx [rad]' in the header, or --units ...,rad)")
    if miss[1.0] > np.radians(5):
        return (f"the measured rotations do not match the nominal ones (median difference "
                f"{np.degrees(miss[1.0]):.3g} deg between pose pairs): degrees read as "
                f"radians, or rotation columns mixed up? (rx,ry,rz: a rotation vector, deg)")
    return ""


def _nominal_positions(pb):
    T = pb.nominal_fk().T_ee
    if pb.points is None:
        return T[:, None, :3, 3], pb.measured[:, None, :3, 3]
    return np.einsum("nij,kj->nki", T[:, :3, :3], pb.points) + T[:, None, :3, 3], pb.measured


def frame_verdict(pb, kwargs) -> str:
    """With frame="base", before the fit: "" unless the measurements sit far from the
    nominal machine but close to a rigid motion of it (Kabsch), and a fit with
    frame="unknown" explains them; then the line that says so."""
    if pb.frame != "base" or pb.datum is not None:
        return ""
    Pn, Pm = (a.reshape(-1, 3) for a in _nominal_positions(pb))
    r0 = float(np.sqrt(np.mean(np.sum((Pm - Pn) ** 2, 1))))
    T = kabsch(Pn, Pm)
    r1 = float(np.sqrt(np.mean(np.sum((Pm - Pn @ T[:3, :3].T - T[:3, 3]) ** 2, 1))))
    if not (r0 > 20.0 and r0 > 10 * r1):            # mm: errors move a machine by a few mm
        return ""
    alt = _refit(pb, kwargs, frame="unknown", datum=None)
    if _failures(alt.fit):
        return ""
    return (f"the data fit far better with frame='unknown': the measurements sit {r0:.4g} mm "
            f"from the nominal machine in the base frame, {r1:.3g} mm after a rigid motion, "
            f"and an unknown-frame fit gives chi2/dof {alt.fit['chi2_dof']:.3g}; the "
            f"instrument is not in the machine's base frame: use --frame unknown (and "
            f"--datum to fix the frame)")


# --------------------------------------------------------------------------- the test
def _statistics(pb, sol, cal, z):
    from scipy import stats
    inl = z <= OUTLIER_Z
    rw = sol["r_after"] * pb.whiten()
    rd_n = 0 if pb.datum is None else 3 * len(pb.datum[0])
    chi2 = float(np.sum(rw[inl] ** 2))
    if pb.datum is not None:
        chi2 += float(np.sum(pb.datum_rows(sol["Treg"])[0] ** 2))
    A, P = sol["A"], pb.priored().astype(float)
    AtA = A.T @ A
    used = float(np.trace(np.linalg.solve(AtA + np.diag(P), AtA)))   # parameters the data fix
    dof = max(float(inl.sum() * pb.rows + rd_n) - used, 1.0)
    d2 = np.sum(rw ** 2, axis=1)
    scale = float(np.sqrt(np.median(d2) / stats.chi2.median(pb.rows)))
    s = _singular_values(A, AtA)
    rank = max(int(cal.identifiability.attrs["rank"]), 1)
    return dict(chi2=chi2, dof=dof, chi2_dof=chi2 / dof, p_value=float(stats.chi2.sf(chi2, dof)),
                rms_before=_rms_pos(sol["r_before"], pb.points),
                rms_after=_rms_pos(sol["r_after"], pb.points),
                rms_before_inliers=_rms_pos(sol["r_before"][inl], pb.points) if inl.any()
                else float("nan"),
                rms_after_inliers=_rms_pos(sol["r_after"][inl], pb.points) if inl.any()
                else float("nan"),
                condition_number=float(s[0] / s[min(rank, len(s)) - 1]),
                n_outliers=int((~inl).sum()), outlier_fraction=float((~inl).mean()),
                noise_scale=scale, loss=pb.loss, huber_threshold=float(sol["huber_threshold"]))


def _failures(st) -> list:
    out = []
    if st["chi2_dof"] > CHI2_LIMIT:
        out.append("chi2")
    if st["outlier_fraction"] > OUTLIER_FRACTION:
        out.append("outliers")
    # on the inliers: outliers set aside keep their residual, before and after
    if not st["rms_after_inliers"] <= st["rms_before_inliers"]:
        out.append("worse")
    return out


def assess(pb, sol, cal, units, kwargs, diagnose: bool = True) -> None:
    """Fill ``cal.outliers``, ``cal.fit``, ``cal.warnings`` and ``cal.frame_statement``;
    diagnose a failed test (``kwargs``: the :class:`CalibrateCall`, for the alternatives)."""
    z = normalized_residuals(sol["r_after"] * pb.whiten(), pb.rows)
    norms = position_norms(sol["r_after"], pb.points)
    flagged = np.flatnonzero(z > OUTLIER_Z)
    cal.outliers = [dict(index=int(i), z=float(z[i]), residual_mm=float(norms[i]))
                    for i in flagged]
    cal.residuals["z"] = ("measurement", z)
    cal.residuals["weight"] = ("measurement", sol["weights"])
    st = _statistics(pb, sol, cal, z)
    st["failures"] = _failures(st)
    st["units"] = units
    st["passed"] = not st["failures"] and not units
    st["diagnosis"] = "" if st["passed"] else (units or (_diagnose(pb, cal, st, kwargs)
                                                         if diagnose else "not diagnosed"))
    cal.fit = st
    cal.warnings = _warnings(pb, sol, cal)
    pull = prior_pull(pb, sol)
    st["prior_pull"] = pull
    if st["passed"] and pull:
        cal.warnings.append(pull)
    cal.frame_statement = _frame_statement(pb, cal)
    for w in cal.warnings:
        warnings.warn(w, stacklevel=3)


# --------------------------------------------------------------------------- diagnosis
def _refit(pb, kwargs, **change):
    args = dict(kwargs)
    args.update(change, check=False, _diagnose=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # an alternative's warnings are not ours
        return kwargs.calibrate(pb.m, pb.q, pb.measured, **args)


def _better(alt, st):
    """The alternative explains the data: it passes the test, with a far lower chi2/dof
    or far fewer outliers."""
    f = alt.fit
    return not _failures(f) and (f["chi2_dof"] < 0.25 * st["chi2_dof"] or
                                 f["outlier_fraction"] < 0.5 * st["outlier_fraction"])


def _diagnose(pb, cal, st, kwargs) -> str:
    """One line naming the likely cause of a failed fit, each cause found by a refit."""
    if pb.frame == "base":
        alt = _refit(pb, kwargs, frame="unknown", datum=None)
        if _better(alt, st):
            return (f"the data fit far better with frame='unknown' (chi2/dof "
                    f"{alt.fit['chi2_dof']:.3g} against {st['chi2_dof']:.3g}): the "
                    f"instrument is not in the machine's base frame; use --frame unknown "
                    f"(and --datum to fix the frame)")
    if pb.loss == "linear":
        alt = _refit(pb, kwargs, loss="huber")
        if _better(alt, st) or not _failures(alt.fit):
            rows = ", ".join(str(o["index"]) for o in alt.outliers[:8])
            return (f"{len(alt.outliers)} outlier(s) spoil the least-squares fit "
                    f"(measurements {rows}{', ...' if len(alt.outliers) > 8 else ''}); "
                    f"the robust loss='huber' fits the rest (chi2/dof "
                    f"{alt.fit['chi2_dof']:.3g})")
    msg = _prior_conflict(pb, cal, st, kwargs)
    if msg:
        return msg
    if pb.points is not None and not pb.identify_points:
        alt = _refit(pb, kwargs, identify_points=True)
        if _better(alt, st):
            off = np.linalg.norm(alt.points - pb.points, axis=1)
            return (f"the targets are not where --points puts them: with their offsets "
                    f"identified (--identify-points) the fit is consistent (chi2/dof "
                    f"{alt.fit['chi2_dof']:.3g} against {st['chi2_dof']:.3g}; offsets up to "
                    f"{off.max():.3g} mm)")
    if kwargs.get("errors") is not None:
        alt = _refit(pb, kwargs, errors=None)
        if _better(alt, st):
            return (f"the data need errors that were not identified: with every error of "
                    f"the model the fit is consistent (chi2/dof {alt.fit['chi2_dof']:.3g} "
                    f"against {st['chi2_dof']:.3g}); identify them all or fix the others")
    msg = _sigma_too_small(pb, st, kwargs)
    if msg:
        return msg
    return _generic(pb, st)


def _prior_conflict(pb, cal, st, kwargs, passed: bool = False) -> str:
    """Refit with 10x wider tolerances: the prior conflicts with the data when that fit
    explains them (a failed fit) or moves a data-determined error beyond PRIOR_Z prior std
    and by more than 3 of its std (a passing fit: a warning)."""
    m = pb.m
    wide = prior_stds(m, kwargs["prior"], m.error_names, check=False) * 10
    alt = _refit(pb, kwargs, prior=wide, errors=list(pb.names))
    if _failures(alt.fit) or (not passed and alt.fit["chi2_dof"] > 0.5 * st["chi2_dof"]):
        return ""
    g = np.array([alt.errors[n] for n in pb.names])
    here = np.array([cal.errors[n] for n in pb.names])
    zp = np.abs(g) / pb.prior
    post = alt.identifiability["posterior_std"].values
    zp[post >= 0.5 * pb.prior * 10] = 0             # only what the data determine
    if passed:
        zp[np.abs(g - here) <= 3 * post] = 0
    j = int(np.argmax(zp))
    if zp[j] <= PRIOR_Z:
        return ""
    n = pb.names[j]
    ang = m.error_kinds[m.error_index(n)] == "angle"
    f, u = (np.degrees, "deg") if ang else ((lambda x: x), "mm")
    return (f"the prior conflicts with the data: with 10x wider tolerances {n} = "
            f"{f(g[j]):.3g} {u} (here {f(here[j]):.3g}), {zp[j]:.3g} prior std "
            f"({f(pb.prior[j]):.3g} {u}) from 0, chi2/dof {alt.fit['chi2_dof']:.3g} "
            f"(here {st['chi2_dof']:.3g}): your "
            f"tolerances are tighter than this machine's errors (widen them: --tolerance "
            f"NAME=VALUE or the model's tolerances)")


def _sigma_too_small(pb, st, kwargs) -> str:
    """Refit with sigma times the robust scale k of the residuals (the median row
    chi-square against its expected median)."""
    k = st["noise_scale"]
    if k < 1.5:
        return ""
    sp, sr = pb.sigma
    alt = _refit(pb, kwargs, sigma=(sp * k, sr * k))
    if _failures(alt.fit):
        return ""
    return (f"sigma is too small by a factor of about {k:.2g}: the residuals are {k:.2g} "
            f"times the stated noise (chi2/dof {st['chi2_dof']:.3g}, {st['n_outliers']} "
            f"rows beyond {OUTLIER_Z:g} sigma); with --sigma {sp * k:.2g},{sr * k:.2g} "
            f"the fit is consistent (chi2/dof {alt.fit['chi2_dof']:.3g}), if that is your "
            f"instrument's noise")


def _generic(pb, st) -> str:
    if "worse" in st["failures"]:
        return (f"the fit is worse after than before (position rms of the inliers "
                f"{st['rms_after_inliers']:.4g} mm against {st['rms_before_inliers']:.4g} mm): "
                f"the model does not describe these "
                f"data; check the model, the commands' columns and --points")
    if "outliers" in st["failures"]:
        return (f"{st['n_outliers']} of {round(st['n_outliers'] / st['outlier_fraction'])} "
                f"rows ({st['outlier_fraction']:.0%}) are outliers beyond "
                f"{OUTLIER_Z:g} sigma: more than a robust fit may set aside (mixed-up "
                f"rows, a moved instrument, another machine?)")
    return (f"the inliers' chi2/dof is {st['chi2_dof']:.3g} (limit {CHI2_LIMIT:g}): the "
            f"residuals exceed the noise sigma and no simple cause explains them (errors "
            f"the model does not name, thermal drift, a wrong model?)")


def prior_pull(pb, sol) -> str:
    """First-order test of the prior against the data, "" when they agree. In scaled
    units (errors / prior std) the prior is N(0, I); over the directions v_k the data
    dominate (eigenvalues l_k of A'A above the unit prior), the data alone put the
    combination v_k.u at v_k.u + v_k.(A'A)^+ P u, with std 1/sqrt(l_k). A combination the
    data put beyond PRIOR_Z prior std (even 2 of its std nearer to 0), where the fit stays
    more than 2 of those std short of it, means that the tolerances hold the estimate
    back."""
    ns = len(pb.sel)
    A = sol["A"]
    ev, V = np.linalg.eigh(A.T @ A)
    keep = ev > 1.0
    if not keep.any():
        return ""
    u = np.concatenate([sol["g_s"] / pb.prior, np.zeros(A.shape[1] - ns)])
    Vk = V[:ns, keep] / np.maximum(np.linalg.norm(V[:ns, keep], axis=0), 1e-300)
    here = Vk.T @ u[:ns]
    data = here + (V[:, keep].T @ (pb.priored() * u))[:] / ev[keep]
    sd = 1 / np.sqrt(ev[keep])
    # beyond PRIOR_Z even 2 data std nearer to 0, and the fit held 2 data std short of it
    bad = (np.abs(data) > PRIOR_Z + 2 * sd) & (np.abs(data - here) > 2 * sd)
    if not bad.any():
        return ""
    k = int(np.argmax(np.where(bad, np.abs(data), -1)))
    top = np.argsort(-np.abs(Vk[:, k]))[:3]
    combo = " ".join(f"{'-' if Vk[i, k] < 0 else '+'} {abs(Vk[i, k]):.2f}*{pb.names[i]}"
                     for i in top).lstrip("+ ")
    return (f"the prior holds the data back: the data alone put the combination {combo} "
            f"... at {abs(data[k]):.3g} prior std (the fit: {abs(here[k]):.3g}, data std "
            f"{sd[k]:.2g}): your tolerances are tighter than this machine's errors; widen "
            f"them (--tolerance NAME=VALUE or the model's tolerances)")


# --------------------------------------------------------------------------- warnings
def _singular_values(A, AtA=None):
    """Singular values of a tall A, descending, from its small Gram matrix: accurate to
    ~1e-8 of the largest, enough for a condition number (never for a rank)."""
    G = A.T @ A if AtA is None else AtA
    ev = np.linalg.eigvalsh(G)[::-1]
    return np.sqrt(np.maximum(ev, 0.0))

RANK_SAMPLE = 64    # poses of the Sobol sample of W the identifiable rank is judged on


def _rank_sample(m):
    """(X, Configuration) of the RANK_SAMPLE Sobol poses of W on which the rank W offers
    is judged (``identifiable_count``, the calibration's warnings): each pose's IK solved
    once per machine (:data:`rank_sample` caches it by the model's fingerprint)."""
    from pkmerror.analysis import workspace
    X = workspace.sample(m, RANK_SAMPLE, "sobol", 0)
    return X, kin.configuration(m, X, joint_limits=True)


def _sample_key(m) -> tuple:
    """What the sample's configurations read beyond the fingerprint: the layout, W, the
    joint limits."""
    return kin.layout_key(m) + (np.asarray(m.workspace_lower).tobytes(),
                                np.asarray(m.workspace_upper).tobytes(),
                                np.asarray(m.limits).tobytes(), str(m.workspace_shape))


rank_sample = kin.ModelCache(_rank_sample, _sample_key, maxsize=8)


def _warnings(pb, sol, cal) -> list:
    out = []
    dup = _near_duplicates(pb)
    ns = len(pb.sel) + pb.n_reg
    An = sol["A_nom"][:, :ns]
    s = np.linalg.svd(An, compute_uv=False)
    rank = int(np.sum(s > RANK_RTOL * s[0])) if s.size and s[0] > 0 else 0
    A, ok, _, _ = pb.candidate_blocks(*rank_sample(pb.m))   # the rank W offers, as
    # identifiable_count: the sample's configurations solved once per machine
    cols = list(pb.sel) + list(range(pb.m.n_errors, pb.m.n_errors + pb.n_reg))
    sw = np.linalg.svd(A[ok][..., cols].reshape(-1, len(cols)), compute_uv=False)
    reach = int(np.sum(sw > RANK_RTOL * sw[0]))
    if rank < reach:
        out.append(f"the data determine {rank} of the {reach} parameters such measurements "
                   f"can determine over the workspace" + (f" ({dup} of {len(pb.q)} poses "
                   f"nearly repeat another)" if dup else "") + "; plan the poses with "
                   f"`pkmerror plan`")
    elif dup:
        out.append(f"{dup} of {len(pb.q)} poses nearly repeat another (commands within "
                   f"{DUPLICATE_RTOL:.1%} of the actuator range): they add little "
                   f"information; `pkmerror plan` chooses informative poses")
    return out


def _near_duplicates(pb) -> int:
    lo, hi = actuator_range(pb.m)
    q = (pb.q - lo) / np.maximum(hi - lo, 1e-12)
    q = q[:2000]
    d = np.max(np.abs(q[:, None, :] - q[None, :, :]), axis=-1)
    np.fill_diagonal(d, np.inf)
    return int(np.sum(d.min(1) < DUPLICATE_RTOL))


def _frame_statement(pb, cal) -> str:
    if pb.frame == "base":
        return "frame base: the measurements are in the machine's base frame"
    cov = cal.covariance
    names = list(cov["param"].values)
    i = names.index("reg.x")
    C = cov.values
    sp = float(np.sqrt(np.trace(C[i:i + 3, i:i + 3])))
    sr = float(np.sqrt(np.trace(C[i + 3:i + 6, i + 3:i + 6])))
    if pb.datum is not None:
        return (f"datum: {len(pb.datum[0])} fiducials fix the instrument frame to "
                f"{sp:.3g} mm / {sr:.3g} rad (1 sigma); compensation holds in the machine "
                f"frame they define")
    return (f"gauge: frame unknown and no datum, so compensation holds only up to the "
            f"identified rigid motion of the base, itself uncertain by {sp:.3g} mm / "
            f"{sr:.3g} rad (1 sigma); measure fiducials on the base (--datum) to fix it")
