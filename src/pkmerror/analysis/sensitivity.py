"""Sensitivity of the pose error to the geometric errors (docs/method.md sections 2 and 2b).

Two analyses share one call shape, :func:`sensitivity`:

- ``method="seed"``: the seed paper's indices. Per panel (output o in {position,
  orientation}) x (error group G in {angle, length}), with every error of G at one unit,
  the total error is ``e(x) = sum_{i in G} J_o,i(x)`` and the local index is
  ``LSI_i(x) = J_o,i(x) . e(x) / |e(x)|^2`` (dimensionless, signed; the LSIs of a panel sum
  to 1 at every pose). GSI / VSI are its workspace mean / standard deviation, ``SSI =
  |GSI| + VSI`` and ``ASI`` the panel mean of SSI (the baseline).
- ``method="variance"``: tolerance-weighted variance shares ``S_o,i(x) = sigma_i^2
  |J_o,i(x)|^2 / sum_j sigma_j^2 |J_o,j(x)|^2``, invariant to every error's sign convention;
  it is the first-order Sobol index of the linearized model for the vector output.

The array cores :func:`seed_indices` and :func:`variance_shares` take an EMJM sample
``J`` of shape (N, 6, n_errors) (rows dp_x, dp_y, dp_z [mm per unit error], dth_x, dth_y,
dth_z [rad per unit error]); :func:`sensitivity` wraps them into an ``xarray.Dataset``.
:func:`salib_sobol_check` cross-checks the shares against SALib on the exact model.
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping

import numpy as np

from pkmerror.errors import InputError, PkmError
from pkmerror.core.model import DEFAULT_TOLERANCES, by_error_name, default_tolerances
from pkmerror.core.numeric import MAX_TOLERANCE, real_array, real_scalar
from pkmerror.core.products import EMJMProducts, column_energies
from pkmerror.results import Result, SeedIndices, VarianceShares

ANGLE, LENGTH = "angle", "length"
GROUPS = (ANGLE, LENGTH)
OUTPUTS = ("position", "orientation")
_ROWS = {"position": slice(0, 3), "orientation": slice(3, 6)}
PANELS = tuple(f"{o}/{g}" for o in OUTPUTS for g in GROUPS)
COMPONENTS = ("dp_x", "dp_y", "dp_z", "dth_x", "dth_y", "dth_z")
LABELS = ("vital", "trivial", "")

#: Default tolerances: 0.1 mm for length errors, 0.1 deg (in rad) for angle errors.
DEFAULT_TOLERANCE = DEFAULT_TOLERANCES      # the model's (0.1 mm, 0.1 deg), one source

#: |e(x)| below this fraction of sum_i |J_o,i(x)| makes a seed panel degenerate at x: the
#: unit errors cancel, so LSI = J.e/|e|^2 would be noise divided by noise.
DEGENERATE_RTOL = 1e-9


class DegeneratePanelError(PkmError, ArithmeticError):
    """An index is undefined at some poses (seed: |e(x)| ~ 0; variance: zero total variance).

    Attributes: ``panel`` (e.g. ``"position/angle"``), ``indices`` (pose indices).
    Pass ``on_degenerate="drop"`` to exclude those poses and have them counted instead.
    """

    def __init__(self, message: str, panel: str | None = None, indices=None):
        super().__init__(message)
        self.panel = panel
        self.indices = indices


# --------------------------------------------------------------------------- validation


def _energies(J) -> np.ndarray:
    """(N, 2, n) column energies |J_p,i|^2, |J_o,i|^2 of an EMJM sample (N, 6, n), or those
    of an EMJMProducts, checked finite."""
    if not isinstance(J, EMJMProducts):
        return column_energies(_check_J(J))
    E = np.asarray(J.energy, dtype=float)
    if E.ndim != 3 or E.shape[1] != 2 or E.shape[0] == 0:
        raise InputError(f"energy must have shape (N >= 1, 2, n_errors), got {E.shape}")
    bad = ~np.isfinite(E)
    if bad.any():
        pose, out, col = np.argwhere(bad)[0]
        raise InputError(f"energy is not finite at {int(bad.any(axis=(1, 2)).sum())} poses "
                         f"(first: pose {pose}, {OUTPUTS[out]}, error column {col})")
    return E


def _check_J(J, n_errors: int | None = None) -> np.ndarray:
    """J as a float array (N, 6, n); NaN/inf and bad shapes raise InputError."""
    J = np.asarray(J, dtype=float)
    if J.ndim == 2:
        J = J[None]
    if J.ndim != 3 or J.shape[1] != 6:
        raise InputError(f"J must have shape (N, 6, n_errors), got {J.shape}")
    if J.shape[0] == 0:
        raise InputError("J holds no poses (N = 0); the workspace sample is empty")
    if n_errors is not None and J.shape[2] != n_errors:
        raise InputError(f"J has {J.shape[2]} error columns but the model has {n_errors} errors")
    bad = ~np.isfinite(J)
    if bad.any():
        pose, row, col = np.argwhere(bad)[0]
        raise InputError(
            f"J is not finite at {int(bad.any(axis=(1, 2)).sum())} poses "
            f"(first: pose {pose}, row {COMPONENTS[row]}, error column {col})"
        )
    return J


def check_kinds(kinds, n: int) -> np.ndarray:
    kinds = np.asarray(tuple(kinds), dtype=object)
    if kinds.shape != (n,):
        raise InputError(f"expected {n} error kinds, got {kinds.shape[0]}")
    for i, k in enumerate(kinds):
        if k not in GROUPS:
            raise InputError(f"error {i} has kind {k!r}; expected 'angle' or 'length'")
    return kinds


def check_kappa(kappa) -> float:
    """kappa as a finite float > 0 (InputError otherwise). Strings such as ``"2.5"`` from a
    command line are accepted."""
    if isinstance(kappa, bool):
        raise InputError(f"kappa must be a number > 0, got {kappa!r}")
    try:
        k = float(kappa)
    except (TypeError, ValueError):
        raise InputError(f"kappa must be a number > 0, got {kappa!r}") from None
    if not math.isfinite(k) or k <= 0:
        raise InputError(f"kappa must be finite and > 0, got {kappa!r}")
    return k


def _check_count(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise InputError(f"{what} must be an integer >= 0, got {value!r}")
    return int(value)


def resolve_tolerances(error_names, error_kinds, tolerances=None) -> np.ndarray:
    """Per-error tolerances sigma_i (mm for length errors, rad for angle errors).

    ``tolerances`` is None (defaults: 0.1 mm, 0.1 deg), a mapping ``name -> value`` that
    overrides the defaults for the errors it names, or a sequence of ``n_errors`` values.
    An unknown name, a negative or non-finite value raises InputError naming the error.
    A zero tolerance is allowed: that error is held exactly (its share is 0).
    """
    names = tuple(error_names)
    kinds = check_kinds(error_kinds, len(names))
    sigma = default_tolerances(kinds)
    if tolerances is None:
        return sigma
    if isinstance(tolerances, Mapping):
        for i, nm, value in by_error_name(names, tolerances, "tolerances"):
            sigma[i] = _check_tolerance(nm, value, kinds[i])
        return sigma
    values = real_array(tolerances, "tolerances").reshape(-1)
    if values.size != len(names):
        raise InputError(f"tolerances: expected {len(names)} values, got {values.size}")
    return np.array([_check_tolerance(nm, v, k) for nm, v, k in zip(names, values, kinds)])


def model_tolerances(m, tolerances=None) -> np.ndarray:
    """The tolerances sigma_i of model ``m`` (mm / rad): the model's own (``m.tolerances``,
    from its ``[tolerances]`` table) where it has them, else 0.1 mm / 0.1 deg; then
    ``tolerances`` on top (a mapping name -> value overrides those errors, a full sequence
    replaces them all)."""
    base = getattr(m, "tolerances", None)
    sigma = resolve_tolerances(m.error_names, m.error_kinds,
                               None if base is None else np.asarray(base, dtype=float))
    if tolerances is None:
        return sigma
    if isinstance(tolerances, Mapping):
        index = {nm: i for i, nm in enumerate(m.error_names)}
        for nm, value in tolerances.items():
            if nm not in index:
                raise InputError(f"tolerances: unknown error name {nm!r}")
            sigma[index[nm]] = _check_tolerance(nm, value, m.error_kinds[index[nm]])
        return sigma
    return resolve_tolerances(m.error_names, m.error_kinds, tolerances)


def _check_tolerance(name, value, kind: str) -> float:
    """One tolerance (mm / rad): a real number, finite, >= 0 and at most MAX_TOLERANCE."""
    v = real_scalar(value, f"tolerance of error {name!r}")
    if not math.isfinite(v):
        raise InputError(f"tolerance of error {name!r} is not finite: {v}")
    if v < 0:
        raise InputError(f"tolerance of error {name!r} is negative: {v}")
    if v > MAX_TOLERANCE[kind]:
        shown = (f"{math.degrees(v):g} deg", f"{math.degrees(MAX_TOLERANCE[kind]):g} deg") \
            if kind == "angle" else (f"{v:g} mm", f"{MAX_TOLERANCE[kind]:g} mm")
        raise InputError(f"tolerance of error {name!r} is {shown[0]}: not a plausible "
                         f"tolerance of a {kind} error (at most {shown[1]})")
    return v


# --------------------------------------------------------------------------- classification


def classify_by_factor(ratio: np.ndarray, member: np.ndarray, kappa) -> np.ndarray:
    """Labels from the baseline factor.

    ``ratio`` (P, n) is each error's index over its panel's baseline (SSI/ASI), ``member``
    (P, n) says which valid panels the error belongs to. Vital: ratio >= kappa in any of
    them; trivial: ratio <= kappa/10 in every one (the seed: vital errors are at least 10
    times trivial ones). Vital wins a tie, so no error gets both labels whatever kappa is.
    An error in no valid panel gets "".
    """
    kappa = check_kappa(kappa)
    with np.errstate(invalid="ignore"):
        hi = np.where(member, ratio >= kappa, False).any(axis=0)
        lo = np.where(member, ratio <= kappa / 10.0, True).all(axis=0)
    has_panel = member.any(axis=0)
    labels = np.full(ratio.shape[1], "", dtype="<U7")
    labels[has_panel & lo] = "trivial"
    labels[has_panel & hi] = "vital"
    return labels


def classify_top(rank_score: np.ndarray, top: int = 10, bottom: int | None = None) -> np.ndarray:
    """Labels by rank: the ``top`` highest ``rank_score`` are vital, the ``bottom`` lowest of
    the rest trivial (``bottom`` defaults to ``top``). Counts larger than the number of
    ranked errors are clipped. NaN scores (error in no valid panel) are not ranked and get
    "". Ties keep the error order, so the result is deterministic.
    """
    top = _check_count(top, "top")
    bottom = top if bottom is None else _check_count(bottom, "bottom")
    rank_score = np.asarray(rank_score, dtype=float)
    labels = np.full(rank_score.shape, "", dtype="<U7")
    ranked = np.flatnonzero(np.isfinite(rank_score))
    order = ranked[np.argsort(-rank_score[ranked], kind="stable")]
    vital = order[: min(top, order.size)]
    rest = order[vital.size:]
    trivial = rest[rest.size - min(bottom, rest.size):]
    labels[vital] = "vital"
    labels[trivial] = "trivial"
    return labels


#: Relative distance to a classification cut within which an error is a *tie*: its label
#: could flip under a small change of the sample, so reports flag it.
TIE_RTOL = 0.01


def ties_top(rank_score: np.ndarray, top: int = 10, bottom: int | None = None,
             rtol: float = TIE_RTOL):
    """Ties of the top-N / bottom-N classification.

    The vital cut is the midpoint between the ``top``-th and the next highest score, the
    trivial cut the midpoint between the lowest unlabelled and the highest trivial score.
    An error whose score lies within ``rtol`` of a cut, relative to the cut (with a floor
    of 1e-12 of the largest score, so that scores equal to rounding tie), is a tie.

    Returns ``(tie (n,) bool, cuts {"vital": c or None, "trivial": c or None})``.
    """
    top = _check_count(top, "top")
    bottom = top if bottom is None else _check_count(bottom, "bottom")
    s = np.asarray(rank_score, dtype=float)
    tie = np.zeros(s.shape, dtype=bool)
    ranked = np.flatnonzero(np.isfinite(s))
    srt = np.sort(s[ranked])[::-1]                     # descending
    cuts = {"vital": None, "trivial": None}
    if srt.size == 0:
        return tie, cuts
    nv = min(top, srt.size)
    nt = min(bottom, srt.size - nv)
    if 0 < nv < srt.size:
        cuts["vital"] = 0.5 * (srt[nv - 1] + srt[nv])
    k = srt.size - nt                                   # first trivial, descending order
    if nt > 0 and k >= 1:
        cuts["trivial"] = 0.5 * (srt[k - 1] + srt[k])
    floor = 1e-12 * float(np.max(np.abs(srt)))
    for c in cuts.values():
        if c is not None:
            with np.errstate(invalid="ignore"):
                tie |= np.abs(s - c) <= rtol * max(abs(c), floor)
    return tie, cuts


def ties_factor(decision: np.ndarray, kappa, rtol: float = TIE_RTOL):
    """Ties of the baseline-factor classification: ``decision`` (n,) is each error's largest
    ratio to its baseline (vital at >= kappa, trivial at <= kappa/10); within ``rtol`` of
    either cut (relative) is a tie. Returns ``(tie, {"vital": kappa, "trivial": kappa/10})``."""
    kappa = check_kappa(kappa)
    d = np.asarray(decision, dtype=float)
    with np.errstate(invalid="ignore"):
        tie = ((np.abs(d - kappa) <= rtol * kappa)
               | (np.abs(d - kappa / 10) <= rtol * kappa / 10))
    return tie & np.isfinite(d), {"vital": kappa, "trivial": kappa / 10}


def _degenerate(bad: np.ndarray, panel: str, on_degenerate: str, why: str) -> None:
    if bad.any() and on_degenerate == "raise":
        idx = np.flatnonzero(bad)
        raise DegeneratePanelError(
            f"panel {panel!r}: {why} at {idx.size} of {bad.size} poses (first pose indices "
            f"{idx[:5].tolist()}); pass on_degenerate='drop' to exclude them",
            panel=panel,
            indices=idx,
        )


def _check_on_degenerate(on_degenerate: str) -> None:
    if on_degenerate not in ("raise", "drop"):
        raise InputError(f"on_degenerate must be 'raise' or 'drop', got {on_degenerate!r}")



def _blank_panels(kind: type, P: int, **nan_shapes) -> Result:
    """A result of class ``kind`` for P panels (or outputs): NaN arrays of the given shapes,
    filled as the panels are computed, and per panel ``n_degenerate``, ``n_used`` (0) and
    ``valid`` (False)."""
    out = kind({name: np.full(shape, np.nan) for name, shape in nan_shapes.items()})
    out.update(n_degenerate=np.zeros(P, dtype=int), n_used=np.zeros(P, dtype=int),
               valid=np.zeros(P, dtype=bool))
    return out

def _pose_stats(values: np.ndarray, keep: np.ndarray):
    """Mean, std (ddof=0) and standard error over the kept poses (axis 0)."""
    n_used = int(keep.sum())
    if n_used == 0:
        nan = np.full(values.shape[1:], np.nan)
        return nan, nan.copy(), nan.copy(), 0
    v = values[keep]
    mean = v.mean(axis=0)
    std = v.std(axis=0)
    # i.i.d. standard error; for Sobol samples it overstates the true error (conservative).
    return mean, std, std / math.sqrt(n_used), n_used


# --------------------------------------------------------------------------- array cores


def seed_indices(J, kinds, kappa=None, top: int = 10, bottom: int | None = None,
                 on_degenerate: str = "raise", rtol: float = DEGENERATE_RTOL) -> SeedIndices:
    """The seed paper's LSI / GSI / VSI / SSI / ASI for an EMJM sample (docs/method.md s. 2).

    Parameters
    ----------
    J : array (N, 6, n)
        EMJM at N poses (mm or rad per unit error).
    kinds : sequence of n str
        "angle" or "length" for each error (its group).
    kappa : float or None
        Baseline factor; None selects the top-N / bottom-N classification.
    top, bottom : int
        Counts for the rank mode (bottom defaults to top).
    on_degenerate : {"raise", "drop"}
        What to do at poses where |e(x)| <= rtol * sum_i |J_o,i(x)|: raise
        :class:`DegeneratePanelError`, or exclude them from that panel's statistics and
        count them in ``n_degenerate``. A panel whose every pose is dropped, or whose group
        is empty, is not valid: its entries are NaN and it takes no part in classification.

    Returns
    -------
    dict of arrays, P = 4 panels in the order of :data:`PANELS`:
        ``LSI`` (N, P, n), NaN for errors outside the panel's group and at dropped poses;
        ``GSI``, ``GSI_se``, ``VSI``, ``SSI``, ``ratio`` = SSI/ASI (P, n), NaN outside the
        group; ``ASI``, ``n_degenerate``, ``n_used`` (P,); ``valid``, (P,) bool; ``member``
        (P, n) bool; ``rank_score`` (n,) = max over the error's valid panels of SSI/ASI;
        ``label`` (n,) "vital"/"trivial"/""; ``lsi_sum_error`` = max |sum_i LSI_i - 1|.
    """
    _check_on_degenerate(on_degenerate)
    J = _check_J(J)
    N, _, n = J.shape
    kinds = check_kinds(kinds, n)
    P = len(PANELS)
    out = _blank_panels(SeedIndices, P, LSI=(N, P, n), GSI=(P, n), GSI_se=(P, n), VSI=(P, n),
                        SSI=(P, n), ASI=(P,))
    out["member"] = np.zeros((P, n), dtype=bool)
    lsi_sum_error = 0.0
    for p, panel in enumerate(PANELS):
        cols = np.flatnonzero(kinds == panel.split("/")[1])
        if cols.size:  # else e.g. a model without angle errors: the panel does not exist
            lsi_sum_error = max(lsi_sum_error, _seed_panel(out, p, J, cols, on_degenerate,
                                                           rtol))
    out["ratio"] = out["SSI"] / np.where(out["valid"], out["ASI"], np.nan)[:, None]
    with np.errstate(invalid="ignore"):
        has = out["member"].any(axis=0)
        rs = np.where(out["member"], out["ratio"], -np.inf).max(axis=0)
    out["rank_score"] = np.where(has, rs, np.nan)
    if kappa is None:
        out["label"] = classify_top(out["rank_score"], top, bottom)
        out["tie"], out["cuts"] = ties_top(out["rank_score"], top, bottom)
    else:
        out["label"] = classify_by_factor(out["ratio"], out["member"], kappa)
        # vital: SSI/ASI >= kappa in any panel, trivial: <= kappa/10 in all, so the
        # decision variable is the largest ratio, rank_score
        out["tie"], out["cuts"] = ties_factor(out["rank_score"], kappa)
    out["lsi_sum_error"] = lsi_sum_error
    return out


def _seed_panel(out: dict, p: int, J, cols, on_degenerate: str, rtol: float) -> float:
    """Panel p's LSI (into out["LSI"]) and its statistics GSI, VSI, GSI_se, SSI, ASI over
    the usable poses (the error columns ``cols`` of its group); max |sum_i LSI_i - 1|."""
    panel = PANELS[p]
    Jo = J[:, _ROWS[panel.split("/")[0]]][:, :, cols]  # (N, 3, nG)
    e = Jo.sum(axis=-1)  # (N, 3): every error of the group at one unit
    e2 = np.einsum("nc,nc->n", e, e)
    scale = np.linalg.norm(Jo, axis=1).sum(axis=-1)
    bad = np.sqrt(e2) <= rtol * scale  # also catches an all-zero panel (0 <= 0)
    _degenerate(bad, panel, on_degenerate, "the unit errors cancel (|e| ~ 0)")
    keep = ~bad
    lsi = np.full((J.shape[0], cols.size), np.nan)
    lsi[keep] = np.einsum("nci,nc->ni", Jo[keep], e[keep]) / e2[keep, None]
    out["LSI"][:, p, cols] = lsi
    out["n_degenerate"][p] = int(bad.sum())
    mean, std, se, n_used = _pose_stats(lsi, keep)
    out["n_used"][p] = n_used
    if n_used == 0:
        return 0.0
    ssi = np.abs(mean) + std
    out["GSI"][p, cols] = mean
    out["VSI"][p, cols] = std
    out["GSI_se"][p, cols] = se
    out["SSI"][p, cols] = ssi
    # sum_i GSI_i = 1, so ASI >= 1/nG > 0: the ratio SSI / ASI never divides by zero.
    out["ASI"][p] = ssi.mean()
    out["valid"][p] = True
    out["member"][p, cols] = True
    return float(np.abs(lsi[keep].sum(axis=1) - 1).max())


def variance_shares(J, tolerances, kappa=None, top: int = 10, bottom: int | None = None,
                    on_degenerate: str = "raise") -> VarianceShares:
    """Tolerance-weighted variance shares (docs/method.md s. 2b).

    ``S_o,i(x) = sigma_i^2 |J_o,i(x)|^2 / sum_j sigma_j^2 |J_o,j(x)|^2`` for o in
    (position, orientation): error i's share of the mean squared pose error for
    independent zero-mean errors of standard deviations proportional to sigma. It is
    dimensionless, sums to 1 over the errors at every pose and does not depend on the
    sign convention of any error.

    Parameters
    ----------
    J : array (N, 6, n), or :class:`pkmerror.core.products.EMJMProducts`
        EMJM sample, or its column energies (``emjm_products``: the shares read J only
        through them).
    tolerances : array (n,)
        sigma_i in the error's unit (mm or rad), >= 0.
    kappa : float or None
        None: top-N / bottom-N by ``rank_score``. A number: *choice* mirroring the seed's
        rule, with the baseline ``score_mean`` (the mean score over all errors for each
        output): vital if score >= kappa * baseline for either output, trivial if
        score <= kappa/10 * baseline for both.
    on_degenerate : {"raise", "drop"}
        A pose where the total variance of an output is 0 (no error moves it) raises
        :class:`DegeneratePanelError`, or is dropped from that output's statistics.

    Returns
    -------
    dict: ``share`` (N, 2, n); ``share_mean``, ``share_std``, ``share_se``, ``score`` =
    mean + std (2, n); ``score_mean``, ``n_degenerate``, ``n_used`` (2,); ``valid`` (2,);
    ``rank_score`` (n,) = max over valid outputs of ``score``; ``label`` (n,).
    """
    _check_on_degenerate(on_degenerate)
    energy = _energies(J)
    N, _, n = energy.shape
    sigma = np.asarray(tolerances, dtype=float).reshape(-1)
    if sigma.shape != (n,):
        raise InputError(f"expected {n} tolerances, got {sigma.size}")
    if not np.all(np.isfinite(sigma)) or (sigma < 0).any():
        i = int(np.flatnonzero(~(np.isfinite(sigma) & (sigma >= 0)))[0])
        raise InputError(f"tolerance of error {i} must be finite and >= 0, got {sigma[i]}")
    w = sigma**2
    O = len(OUTPUTS)
    out = _blank_panels(VarianceShares, O, share=(N, O, n), share_mean=(O, n),
                        share_std=(O, n), share_se=(O, n), score_mean=(O,))
    for k, output in enumerate(OUTPUTS):
        q = w * energy[:, k]                                            # (N, n)
        total = q.sum(axis=1)
        # A sum of non-negative terms: it is 0 only when no error moves this output.
        bad = total <= np.finfo(float).tiny
        _degenerate(bad, output, on_degenerate, "no error moves this output (zero variance)")
        keep = ~bad
        s = np.full((N, n), np.nan)
        s[keep] = q[keep] / total[keep, None]
        out["share"][:, k] = s
        out["n_degenerate"][k] = int(bad.sum())
        mean, std, se, n_used = _pose_stats(s, keep)
        out["share_mean"][k], out["share_std"][k], out["share_se"][k] = mean, std, se
        out["n_used"][k] = n_used
        out["valid"][k] = n_used > 0
    out["score"] = out["share_mean"] + out["share_std"]
    valid = out["valid"]
    for k in np.flatnonzero(valid):
        out["score_mean"][k] = out["score"][k].mean()
    with np.errstate(invalid="ignore"):
        rs = np.where(valid[:, None], out["score"], -np.inf).max(axis=0)
    out["rank_score"] = np.where(valid.any(), rs, np.nan)
    _classify_shares(out, kappa, top, bottom)
    return out


def _classify_shares(out: dict, kappa, top: int, bottom: int | None) -> None:
    """``label``, ``tie`` and ``cuts`` of the variance shares: top-N / bottom-N by
    rank_score, or by the factor kappa on score / score_mean (either output vital, both
    trivial)."""
    valid = out["valid"]
    if kappa is None:
        out["label"] = classify_top(out["rank_score"], top, bottom)
        out["tie"], out["cuts"] = ties_top(out["rank_score"], top, bottom)
        return
    ratio = out["score"] / out["score_mean"][:, None]
    member = np.broadcast_to(valid[:, None], ratio.shape)
    out["label"] = classify_by_factor(ratio, member, kappa)
    with np.errstate(invalid="ignore"):
        decision = np.where(member, ratio, -np.inf).max(axis=0)
    out["tie"], out["cuts"] = ties_factor(np.where(valid.any(), decision, np.nan), kappa)


# --------------------------------------------------------------------------- public API


def evaluate_sample(m, X=None, J=None, n_samples=512, seed=0, sampler="sobol", jacobian=None):
    """The pose sample and its EMJM: (X or None, J (N, 6, n_errors), source string).

    J given: used as is (X, if given too, only labels the poses). X given: J = jacobian(m, X).
    Neither: X = workspace.sample(m, n_samples, sampler, seed), then J = jacobian(m, X).
    """
    n_task = len(tuple(m.task_names))
    if X is not None:
        X = real_array(X, "X")
        if X.ndim == 1:
            X = X[None]
        if X.ndim != 2 or X.shape[1] != n_task or X.shape[0] == 0:
            raise InputError(f"X must have shape (N >= 1, {n_task}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise InputError("X holds non-finite task coordinates")
        source = "given X"
    elif J is None:
        from pkmerror.analysis import workspace

        X = workspace.sample(m, n_samples, method=sampler, seed=seed)
        source = f"workspace.sample(method={sampler!r}, seed={seed})"
    else:
        source = "given J"
    if J is None:
        if jacobian is None:
            from pkmerror.core import toolpoint  # lazy: the error-model layer is optional at import

            jacobian = toolpoint.emjm_at      # the EMJM with dp at the model's tool point
        J = jacobian(m, X)
    else:
        source = "given J" + (" at given X" if X is not None else "")
    J = _check_J(J, m.n_errors)
    if X is not None and X.shape[0] != J.shape[0]:
        raise InputError(f"X has {X.shape[0]} poses but J has {J.shape[0]}")
    return X, J, source


def _error_coords(m) -> dict:
    names = tuple(m.error_names)
    kinds = check_kinds(m.error_kinds, len(names))
    if len(names) != m.n_errors or len(set(names)) != len(names):
        raise InputError("model error names must be unique and n_errors long")
    return {"error": list(names), "kind": ("error", [str(k) for k in kinds])}


def _pose_vars(m, X) -> dict:
    if X is None:
        return {}
    return {"X": (("pose", "task"), X, {"long_name": "pose sample", "units": "mm / rad"})}


def sensitivity(m, method: str = "seed", n_samples: int = 512, seed: int = 0, kappa=None,
                top: int = 10, tolerances=None, sampler: str = "sobol", X=None, J=None, *,
                bottom: int | None = None, jacobian: Callable | None = None,
                on_degenerate: str = "raise"):
    """Sensitivity indices of model ``m`` over its workspace, as an ``xarray.Dataset``.

    Parameters
    ----------
    m : model
        ``error_names``, ``error_kinds``, ``n_errors``, ``task_names``, workspace bounds.
    method : {"seed", "variance"}
        The seed paper's indices (s. 2) or tolerance-weighted variance shares (s. 2b).
    n_samples, seed, sampler :
        The workspace sample (:func:`pkmerror.analysis.workspace.sample`) when neither X nor J is given.
    kappa : float or None
        Baseline factor of the classification (> 0); None: top-N / bottom-N mode.
    top, bottom : int
        Vital / trivial counts of the rank mode (bottom defaults to top).
    tolerances : None, mapping name -> sigma, or sequence
        Only for "variance" (mm / rad; default the model's ``tolerances`` if it has them,
        else 0.1 mm, 0.1 deg; see :func:`model_tolerances`). Ignored by "seed", whose
        errors are all at one unit by definition.
    X : array (N, n_task), optional
        Poses (mm, rad) instead of a fresh sample.
    J : array (N, 6, n_errors), optional
        A precomputed EMJM sample; skips ``jacobian``.
    jacobian : callable (m, X) -> (N, 6, n_errors), optional
        Defaults to :func:`pkmerror.core.errormodel.emjm`.
    on_degenerate : {"raise", "drop"}
        Poses where an index is undefined: raise, or drop and count them.

    Returns
    -------
    xarray.Dataset with dimension ``error`` (coordinates ``error`` = names, ``kind``),
    ``label`` (error) in {"vital", "trivial", ""} and ``rank_score`` (error), and

    - "seed": dimension ``panel`` (``"position/angle"``, ``"position/length"``,
      ``"orientation/angle"``, ``"orientation/length"``; coordinates ``output``,
      ``group``); ``LSI_mean`` (= ``GSI``, the workspace mean of LSI), ``GSI``, ``GSI_se``,
      ``VSI``, ``SSI``, ``ratio`` = SSI/ASI (panel, error), all NaN where the error is not
      in the panel's group (each error belongs to two panels: both outputs, its own
      kind); ``ASI``, ``n_degenerate``, ``panel_valid`` (panel).
    - "variance": dimension ``output`` (position, orientation); ``share_mean``,
      ``share_std``, ``share_se``, ``score`` (error, output); ``score_mean``,
      ``n_degenerate`` (output); ``tolerance`` (error).

    Plus ``X`` (pose, task) when the poses are known. ``attrs`` record the method, the
    sample size and every option (``kappa`` is "none" in the rank mode).
    """
    import xarray as xr

    if method not in ("seed", "variance"):
        raise InputError(f"unknown sensitivity method {method!r}; expected 'seed' or 'variance'")
    # Validate the cheap options before any Jacobian is evaluated.
    kappa_v = None if kappa is None else check_kappa(kappa)
    top = _check_count(top, "top")
    bottom = top if bottom is None else _check_count(bottom, "bottom")
    _check_on_degenerate(on_degenerate)
    coords = _error_coords(m)
    sigma = model_tolerances(m, tolerances) if method == "variance" else None

    X, J, source = evaluate_sample(m, X, J, n_samples, seed, sampler, jacobian)
    if X is not None:
        coords["task"] = list(m.task_names)

    attrs = {"model": str(getattr(m, "name", "")), "method": method,
             "n_samples": int(J.shape[0]), "sample_source": source,
             "sampler": sampler if source.startswith("workspace") else "none",
             "seed": int(seed), **_classification_options(kappa_v, top, bottom),
             "on_degenerate": on_degenerate}
    if method == "seed":
        r = seed_indices(J, m.error_kinds, kappa_v, top, bottom, on_degenerate)
        data = _seed_vars(r, coords, attrs)
    else:
        r = variance_shares(J, sigma, kappa_v, top, bottom, on_degenerate)
        data = _variance_vars(r, sigma, coords, attrs)
    data.update(_pose_vars(m, X))
    attrs.update(_classification_counts(r))
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _classification_options(kappa_v, top: int, bottom: int) -> dict:
    return {"classification": "baseline factor kappa" if kappa_v is not None
            else "top-N / bottom-N", "kappa": kappa_v if kappa_v is not None else "none",
            "top": top, "bottom": bottom}


def _classification_counts(r: dict) -> dict:
    """The cuts, ties and label counts of a classification, as Dataset attributes."""
    out = {f"cut_{k}": "none" if c is None else float(c) for k, c in r["cuts"].items()}
    out.update({"tie_rtol": TIE_RTOL, "n_ties": int(np.sum(r["tie"])),
                "n_vital": int((r["label"] == "vital").sum()),
                "n_trivial": int((r["label"] == "trivial").sum())})
    return out


_LABEL_ATTRS = {"long_name": "classification", "values": "vital, trivial or '' (neither)"}
_TIE_ATTRS = {"long_name": f"score within {TIE_RTOL:.0%} of a classification cut: the "
                           "label could flip with another sample"}


def _seed_vars(r: dict, coords: dict, attrs: dict) -> dict:
    """The seed indices as Dataset variables over (panel, error); adds the panel
    coordinates to ``coords`` and the LSI check and note to ``attrs``."""
    coords["panel"] = list(PANELS)
    coords["output"] = ("panel", [p.split("/")[0] for p in PANELS])
    coords["group"] = ("panel", [p.split("/")[1] for p in PANELS])
    pe = ("panel", "error")
    nan_note = "NaN where the error is not in the panel's group or the panel is not valid"
    attrs["lsi_sum_max_error"] = float(r["lsi_sum_error"])
    attrs["note"] = (
        "LSI_i = J_o,i . e / |e|^2 with e = sum of the panel's columns (all errors at one "
        "unit); each error belongs to the position and orientation panels of its kind"
    )
    return {
        "LSI_mean": (pe, r["GSI"], {"long_name": "workspace mean of LSI (= GSI)", "units": "1", "note": nan_note}),
        "GSI": (pe, r["GSI"], {"long_name": "global sensitivity index (mean LSI)", "units": "1", "note": nan_note}),
        "GSI_se": (pe, r["GSI_se"], {"long_name": "standard error of GSI, VSI/sqrt(N)", "units": "1"}),
        "VSI": (pe, r["VSI"], {"long_name": "std of LSI over the workspace (ddof=0)", "units": "1"}),
        "SSI": (pe, r["SSI"], {"long_name": "|GSI| + VSI", "units": "1"}),
        "ratio": (pe, r["ratio"], {"long_name": "SSI / ASI", "units": "1"}),
        "ASI": ("panel", r["ASI"], {"long_name": "panel mean of SSI (baseline)", "units": "1"}),
        "n_degenerate": ("panel", r["n_degenerate"], {"long_name": "poses dropped, |e| ~ 0"}),
        "panel_valid": ("panel", r["valid"], {"long_name": "panel has errors and usable poses"}),
        "rank_score": ("error", r["rank_score"], {"long_name": "max over the error's panels of SSI/ASI"}),
        "label": ("error", r["label"], _LABEL_ATTRS),
        "tie": ("error", r["tie"], _TIE_ATTRS),
    }


def _variance_vars(r: dict, sigma, coords: dict, attrs: dict) -> dict:
    """The variance shares as Dataset variables over (error, output); adds the output
    coordinate to ``coords`` and the note to ``attrs``."""
    coords["output"] = list(OUTPUTS)
    eo = ("error", "output")
    attrs["note"] = (
        "share S_o,i = sigma_i^2 |J_o,i|^2 / sum_j sigma_j^2 |J_o,j|^2; invariant to error signs"
    )
    return {
        "share_mean": (eo, r["share_mean"].T, {"long_name": "workspace mean of the variance share", "units": "1"}),
        "share_std": (eo, r["share_std"].T, {"long_name": "std of the share over the workspace (ddof=0)", "units": "1"}),
        "share_se": (eo, r["share_se"].T, {"long_name": "standard error of share_mean", "units": "1"}),
        "score": (eo, r["score"].T, {"long_name": "share_mean + share_std", "units": "1"}),
        "score_mean": ("output", r["score_mean"], {"long_name": "mean score over errors (kappa baseline)"}),
        "n_degenerate": ("output", r["n_degenerate"], {"long_name": "poses dropped, zero variance"}),
        "rank_score": ("error", r["rank_score"], {"long_name": "max(position score, orientation score)"}),
        "tolerance": ("error", sigma, {"long_name": "tolerance sigma", "units": "mm (length) / rad (angle)"}),
        "label": ("error", r["label"], _LABEL_ATTRS),
        "tie": ("error", r["tie"], _TIE_ATTRS),
    }


# --------------------------------------------------------------------------- SALib cross-check


def salib_sobol_check(m, X_pose, tolerances=None, n_base: int = 1024, seed: int = 0,
                      model_fn: Callable | None = None, *, J=None,
                      jacobian: Callable | None = None, num_resamples: int = 100,
                      conf_level: float = 0.95):
    """Cross-check the variance shares at one pose against SALib's Sobol indices.

    The errors are independent and uniform in [-sigma_i, +sigma_i]; the model is the exact
    one (``kinematics.pose_error``) unless ``model_fn`` is given. SALib's Saltelli/Sobol
    design (``SALib.sample.sobol.sample``, first order only, ``n_base * (D + 2)`` model
    runs for D errors with sigma > 0) is analysed per pose-error component.

    Why per component: for a linear model y = J g, ``|dp|^2`` is quadratic in g, and its
    first-order index is not the share. The share is the *generalized* first-order index
    of the vector output: ``S_o,i = sum_c Var_c S1_c,i / sum_c Var_c`` over the three
    components c of output o. SALib's ``S1_c,i * Var_c`` is exactly its first-order
    numerator, so we weight each component's S1 by the same ``Var_c`` SALib normalises
    with. The confidence interval is SALib's bootstrap (same resample indices for every
    component, as the seed is shared) combined with those fixed weights.

    Parameters
    ----------
    X_pose : array (n_task,)
        The pose (mm, rad).
    tolerances : as in :func:`resolve_tolerances`.
    model_fn : callable G (M, n_errors) -> (M, 6), optional
        Pose error (mm, rad) for M error vectors at ``X_pose``. Default: the exact model,
        ``kinematics.pose_error`` batched over the rows (chunks of 4096); on pkmt5 about
        2 ms per row, so the 53 248 runs of the default design take ~2 minutes. Set the
        tolerances of uninteresting errors to 0 to shrink the design.
    J : array (6, n_errors) or (1, 6, n_errors), optional
        EMJM at the pose for the shares; default ``jacobian(m, X_pose[None])``.

    Returns
    -------
    xarray.Dataset over (error, output): ``share`` (linear, from J), ``S1``, ``S1_conf``
    (half-width at ``conf_level``), ``within_ci`` = |S1 - share| <= S1_conf; and over
    (error, component): ``S1_component``, ``S1_component_conf``; ``var_component``
    (component, in mm^2 / rad^2). Errors with sigma = 0 are left out of the design; their
    indices are exactly 0.
    """
    from SALib.sample import sobol as sobol_sample

    n_base = _check_count(n_base, "n_base")
    if n_base < 2:
        raise InputError("n_base must be >= 2")
    names = tuple(m.error_names)
    n = len(names)
    sigma = model_tolerances(m, tolerances)
    X_pose = real_array(X_pose, "X_pose").reshape(-1)
    if X_pose.size != len(tuple(m.task_names)) or not np.all(np.isfinite(X_pose)):
        raise InputError(f"X_pose must be {len(tuple(m.task_names))} finite task coordinates")
    share = variance_shares(_pose_emjm(m, X_pose, J, jacobian), sigma)["share"][0]  # (2, n)
    model_source = "given model_fn" if model_fn is not None else "kinematics.pose_error"
    model_fn = _exact_pose_error(m, X_pose) if model_fn is None else model_fn

    active = np.flatnonzero(sigma > 0)
    if active.size == 0:
        raise InputError("every tolerance is 0; nothing varies")
    problem = {
        "num_vars": active.size,
        "names": [names[i] for i in active],
        "bounds": [[-sigma[i], sigma[i]] for i in active],
    }
    G_active = sobol_sample.sample(problem, n_base, calc_second_order=False, seed=seed)
    G = np.zeros((G_active.shape[0], n))
    G[:, active] = G_active
    Y = np.asarray(model_fn(G), dtype=float)
    if Y.shape != (G.shape[0], 6) or not np.all(np.isfinite(Y)):
        raise InputError(f"model_fn must return finite values of shape ({G.shape[0]}, 6), got {Y.shape}")
    S1c, S1c_conf, var_c, boots = _sobol_components(problem, Y, active, n, seed,
                                                    num_resamples, conf_level)
    S1, S1_conf = _generalized_first_order(S1c, var_c, boots, conf_level)

    attrs = {"model": str(getattr(m, "name", "")), "X_pose": X_pose, "n_base": n_base,
             "n_evaluations": int(G.shape[0]), "seed": int(seed),
             "distribution": "independent uniform in [-sigma, +sigma]",
             "model_fn": model_source, "conf_level": conf_level}
    return _sobol_dataset(m, share, S1, S1_conf, S1c, S1c_conf, var_c, sigma, attrs)


def _sobol_dataset(m, share, S1, S1_conf, S1c, S1c_conf, var_c, sigma, attrs):
    """The cross-check as a Dataset over (error, output) and (error, component)."""
    import xarray as xr
    conf_level = attrs["conf_level"]
    coords = {"error": list(m.error_names), "output": list(OUTPUTS),
              "component": list(COMPONENTS), "kind": ("error", [str(k) for k in m.error_kinds])}
    eo = ("error", "output")
    return xr.Dataset(
        {
            "share": (eo, share.T, {"long_name": "variance share of the linear model"}),
            "S1": (eo, S1.T, {"long_name": "generalized first-order Sobol index (SALib)"}),
            "S1_conf": (eo, S1_conf.T, {"long_name": f"half-width of the {conf_level:.0%} bootstrap interval"}),
            "within_ci": (eo, (np.abs(S1 - share) <= S1_conf).T),
            "S1_component": (("error", "component"), S1c.T),
            "S1_component_conf": (("error", "component"), S1c_conf.T),
            "var_component": ("component", var_c, {"units": "mm^2 (dp) / rad^2 (dth)"}),
            "tolerance": ("error", sigma, {"units": "mm (length) / rad (angle)"}),
        },
        coords=coords, attrs=attrs)


def _pose_emjm(m, X_pose, J, jacobian) -> np.ndarray:
    """The EMJM (1, 6, n) at one pose: J as given, else ``jacobian`` (default emjm)."""
    if J is None:
        if jacobian is None:
            from pkmerror.core import errormodel

            jacobian = errormodel.emjm
        J = jacobian(m, X_pose[None])
    n = m.n_errors
    return _check_J(np.asarray(J, dtype=float).reshape(-1, 6, n)[:1], n)


def _exact_pose_error(m, X_pose) -> Callable:
    """G (M, n) -> (M, 6): the exact pose error at X_pose, in chunks of 4096 rows."""
    from pkmerror.core import kinematics

    def model_fn(G, chunk=4096):
        # pose_error is batched over (pose, error vector) pairs: repeat the pose.
        out = []
        for a in range(0, G.shape[0], chunk):
            g = G[a:a + chunk]
            out.append(kinematics.pose_error(m, np.broadcast_to(X_pose, (g.shape[0], X_pose.size)), g))
        return np.concatenate(out)
    return model_fn


def _sobol_components(problem, Y, active, n, seed, num_resamples, conf_level):
    """SALib's first-order indices per pose-error component: S1 (6, n), their half-widths,
    the component variances SALib divides by (6,) and its bootstrap resamples (6, R, n);
    zero for the errors outside ``active`` and the components no error moves."""
    from SALib.analyze import sobol as sobol_analyze

    # SALib's analyze() falls back to the global RNG when seed is falsy (0); derive a
    # non-zero seed so the bootstrap is reproducible and shared by all components.
    boot_seed = int(np.random.default_rng(seed).integers(1, 2**31 - 1))
    step = active.size + 2
    S1c = np.zeros((6, n))
    S1c_conf = np.zeros((6, n))
    var_c = np.zeros(6)
    boots = np.zeros((6, num_resamples, n))
    for c in range(6):
        y = Y[:, c]
        A, B = y[0::step], y[step - 1::step]
        var_c[c] = np.var(np.r_[A, B])  # what SALib's first_order divides by
        if var_c[c] <= np.finfo(float).tiny:
            continue  # a component no error moves: weight 0, its S1 are undefined
        res = sobol_analyze.analyze(
            problem, y, calc_second_order=False, num_resamples=num_resamples,
            conf_level=conf_level, keep_resamples=True, seed=boot_seed,
        )
        S1c[c, active] = res["S1"]
        S1c_conf[c, active] = res["S1_conf"]
        boots[c][:, active] = res["S1_conf_all"]
    return S1c, S1c_conf, var_c, boots


def _generalized_first_order(S1c, var_c, boots, conf_level):
    """Per output, sum_c Var_c S1_c,i / sum_c Var_c over its three components, and the
    half-width of its bootstrap interval (the same weights on every resample)."""
    from scipy.stats import norm

    z = norm.ppf(0.5 + conf_level / 2)
    n = S1c.shape[1]
    S1 = np.zeros((2, n))
    S1_conf = np.zeros((2, n))
    for k, output in enumerate(OUTPUTS):
        rows = range(_ROWS[output].start, _ROWS[output].stop)
        w = var_c[rows]
        if w.sum() <= 0:
            S1[k] = np.nan
            S1_conf[k] = np.nan
            continue
        w = w / w.sum()
        S1[k] = np.einsum("c,ci->i", w, S1c[rows])
        S1_conf[k] = z * np.einsum("c,cri->ri", w, boots[rows]).std(axis=0, ddof=1)
    return S1, S1_conf
