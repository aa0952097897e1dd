"""Accuracy-design simulation (docs/method.md section 3) and its Monte Carlo version (3a).

Scenarios over a workspace sample, all with the linear model ``dX(x) = J(x) dg``:

- ``baseline``: every error at +its tolerance (the seed's convention: +0.1 deg for angle
  errors, +0.1 mm for length errors by default), or ``values``;
- ``trivial``: as baseline with the trivial errors multiplied by ``factor`` (0.1);
- ``vital``: as baseline with the vital errors multiplied by ``factor``.

Each scenario gives the maps dp_x, dp_y, dp_z, |dp| (mm) and dth_x, dth_y, dth_z, |dth|
(rad) over the sample, a max / mean table, and improvement ratios against the baseline.
With ``monte_carlo=K`` the errors are also drawn K times uniformly in +-sigma_i (the
trivial / vital scenarios shrink those errors' sigma by ``factor``), giving the
distribution of the workspace max and mean of |dp| and |dth|.
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping

import numpy as np

from pkmerror.errors import InputError
from pkmerror.core.model import DEFAULT_TOLERANCES, by_error_name, default_tolerances
from pkmerror.analysis.sensitivity import (
    LABELS,
    check_kinds,
    evaluate_sample,
    model_tolerances,
)

SCENARIOS = ("baseline", "trivial", "vital")
MAPS = ("dp_x", "dp_y", "dp_z", "dp_norm", "dth_x", "dth_y", "dth_z", "dth_norm")
STATS = ("max", "mean")
MC_QUANTITIES = ("dp_norm_max", "dp_norm_mean", "dth_norm_max", "dth_norm_mean")
MC_STATS = ("mean", "p5", "p50", "p95")

#: The seed's baseline: +0.1 deg for angle errors (rad), +0.1 mm for length errors.
BASELINE_ANGLE = DEFAULT_TOLERANCES["angle"]        # the default tolerances, one source
BASELINE_LENGTH = DEFAULT_TOLERANCES["length"]

# Bound the (draws, poses, 6) Monte Carlo block so memory stays flat for big sweeps.
_MC_CHUNK_ELEMENTS = 4_000_000


def resolve_labels(error_names, labels) -> np.ndarray:
    """Labels as an array (n,) of "vital" / "trivial" / "".

    ``labels`` is a mapping name -> label (missing names get "", None counts as "") or an
    ``xarray.DataArray`` over dimension ``error`` such as ``sensitivity(...)["label"]``.
    An unknown error name or label raises InputError naming it.
    """
    names = tuple(error_names)
    index = {nm: i for i, nm in enumerate(names)}
    if hasattr(labels, "dims") and hasattr(labels, "coords"):  # xarray.DataArray
        if labels.dims != ("error",):
            raise InputError(f"labels DataArray must have the single dimension 'error', got {labels.dims}")
        labels = dict(zip((str(e) for e in labels["error"].values), (str(v) for v in labels.values)))
    if not isinstance(labels, Mapping):
        raise InputError("labels must be a mapping error name -> label or a DataArray over 'error'")
    out = np.full(len(names), "", dtype="<U7")
    for nm, lab in labels.items():
        if nm not in index:
            raise InputError(f"labels: unknown error name {nm!r}")
        lab = "" if lab is None else str(lab)
        if lab not in LABELS:
            raise InputError(f"labels: error {nm!r} has label {lab!r}; expected 'vital', 'trivial' or ''")
        out[index[nm]] = lab
    return out


def baseline_values(error_names, error_kinds, values=None) -> np.ndarray:
    """The baseline error vector dg0 (mm for length errors, rad for angle errors).

    Default +0.1 deg / +0.1 mm. ``values`` overrides it: a mapping name -> value (signed,
    finite) or a sequence of n_errors values. Unknown names raise InputError naming them.
    """
    names = tuple(error_names)
    kinds = check_kinds(error_kinds, len(names))
    dg = default_tolerances(kinds)
    if values is None:
        return dg
    if not isinstance(values, Mapping):
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.size != len(names):
            raise InputError(f"values: expected {len(names)} values, got {v.size}")
        values = dict(zip(names, v))
    for i, nm, val in by_error_name(names, values, "values"):
        try:
            x = float(val)
        except (TypeError, ValueError):
            raise InputError(f"values: error {nm!r} has a non-numeric value {val!r}") from None
        if not math.isfinite(x):
            raise InputError(f"values: error {nm!r} has a non-finite value {x}")
        dg[i] = x
    return dg


def _check_factor(factor) -> float:
    try:
        f = float(factor)
    except (TypeError, ValueError):
        raise InputError(f"factor must be a number >= 0, got {factor!r}") from None
    if isinstance(factor, bool) or not math.isfinite(f) or f < 0:
        raise InputError(f"factor must be finite and >= 0, got {factor!r}")
    return f


def _maps(dX: np.ndarray) -> np.ndarray:
    """(..., 6) pose errors -> (..., 8) maps in the order of MAPS."""
    dp, dth = dX[..., :3], dX[..., 3:]
    return np.concatenate(
        [dp, np.linalg.norm(dp, axis=-1, keepdims=True), dth, np.linalg.norm(dth, axis=-1, keepdims=True)],
        axis=-1,
    )


def improvement(new, old):
    """Improvement ratio in percent, ``100 (1 - new/old)``; NaN where old == 0 (undefined)."""
    new = np.asarray(new, dtype=float)
    old = np.asarray(old, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(old > 0, 100.0 * (1.0 - new / np.where(old > 0, old, 1.0)), np.nan)


#: Resamples of the bootstrap interval of the Monte Carlo improvements.
BOOTSTRAP = 2000


def improvement_ci(mc: np.ndarray, level: float = 0.95, seed: int = 0,
                   resamples: int = BOOTSTRAP) -> np.ndarray:
    """Interval of the Monte Carlo improvement ``100 (1 - mean_s / mean_baseline)``.

    ``mc`` is (scenario, draw, quantity), scenario 0 the baseline, the same draws in every
    scenario. Paired percentile bootstrap: the draws are resampled with replacement, the
    same resample for every scenario (the draws are common random numbers, so the
    difference is far more precise than either mean), and the ratio of means recomputed;
    the interval is the central ``level`` of those values. Returns (scenario, quantity, 2)
    in percent (the baseline's own row is [0, 0]). Seeded: the same input gives the same
    interval.
    """
    mc = np.asarray(mc, dtype=float)
    S, K, Q = mc.shape
    if K < 2:
        return np.full((S, Q, 2), np.nan)
    rng = np.random.default_rng([int(seed), 0x6369])
    idx = rng.integers(0, K, size=(resamples, K))
    # resampled means as (B, K) counts times the draws: no (S, B, K, Q) temporary
    counts = np.zeros((resamples, K))
    np.add.at(counts, (np.arange(resamples)[:, None], idx), 1.0)
    means = np.einsum("bk,skq->sbq", counts, mc) / K    # (S, B, Q)
    ratios = improvement(means, means[0:1])             # (S, B, Q)
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.nanpercentile(ratios, [a, 100.0 - a], axis=1)
    return np.stack([lo, hi], axis=-1)


def accuracy_design(m, labels, X=None, n_samples: int = 512, seed: int = 0, values=None,
                    factor: float = 0.1, monte_carlo: int = 0, tolerances=None, J=None, *,
                    sampler: str = "sobol", jacobian: Callable | None = None):
    """Accuracy-design scenarios of model ``m`` over a workspace sample.

    Parameters
    ----------
    labels : mapping or DataArray
        error -> "vital" / "trivial" / "" (e.g. ``sensitivity(m)["label"]``).
    X, n_samples, seed, sampler, J, jacobian :
        The pose sample and EMJM, as in :func:`pkmerror.analysis.sensitivity.sensitivity`.
    values : mapping or sequence, optional
        Baseline error values (mm / rad); default every error at +its tolerance (the
        seed's convention; +0.1 mm and +0.1 deg with the default tolerances).
    factor : float
        Multiplier applied to the trivial / vital errors in their scenario (>= 0).
    monte_carlo : int
        K >= 0 random error vectors, uniform in [-sigma_i, sigma_i] (seeded by ``seed``);
        the same K draws are reused in every scenario (common random numbers), so the
        scenario differences are not blurred by sampling noise.
    tolerances : as in :func:`pkmerror.analysis.sensitivity.model_tolerances` (default: the model's
        own, else 0.1 mm / 0.1 deg): the Monte Carlo spreads.

    Returns
    -------
    xarray.Dataset with

    - maps ``dp_x``, ``dp_y``, ``dp_z``, ``dp_norm`` (mm) and ``dth_x``, ``dth_y``,
      ``dth_z``, ``dth_norm`` (rad) over (scenario, pose); when the poses are known, one
      coordinate per task coordinate along ``pose`` (named after it, or ``X_<name>`` if
      the name collides);
    - ``summary`` (scenario, map, stat): max and mean over the poses of the map's
      **absolute value**; ``improvement`` (scenario, map, stat) = 100 (1 - new/baseline) in
      percent, with ``improvement_defined`` False (and NaN) where the baseline is 0;
    - ``dg`` (scenario, error), the error vector of each scenario; ``label``,
      ``baseline_value``, ``tolerance`` (error);
    - with Monte Carlo: ``mc`` (scenario, draw, quantity) for quantity in dp_norm_max,
      dp_norm_mean, dth_norm_max, dth_norm_mean; ``mc_summary`` (scenario, quantity,
      mc_stat = mean, p5, p50, p95); ``mc_improvement`` (scenario, quantity), percent,
      on the means over draws; ``mc_improvement_ci95`` (scenario, quantity, bound = lo,
      hi), its 95 % interval (:func:`improvement_ci`); ``mc_rms`` (scenario, quantity), the
      root mean square over draws.
    """
    import xarray as xr

    names = tuple(m.error_names)
    kinds = check_kinds(m.error_kinds, len(names))
    lab = resolve_labels(names, labels)
    sigma = model_tolerances(m, tolerances)
    # the seed's convention: every error at +its tolerance, unless values are given
    dg0 = sigma.copy() if values is None else baseline_values(names, kinds, values)
    f = _check_factor(factor)
    if isinstance(monte_carlo, bool) or not isinstance(monte_carlo, numbers.Integral) or monte_carlo < 0:
        raise InputError(f"monte_carlo must be an integer >= 0, got {monte_carlo!r}")
    K = int(monte_carlo)

    X, J, source = evaluate_sample(m, X, J, n_samples, seed, sampler, jacobian)
    scale = np.ones((len(SCENARIOS), len(names)))      # per scenario, the errors' factors
    scale[1, lab == "trivial"] = f
    scale[2, lab == "vital"] = f
    coords = _coords(m, X, names, kinds)
    data = _scenario_vars(J, scale * dg0, lab, dg0, sigma)
    attrs = _attrs(m, J.shape[0], source, seed, f, lab, K)
    if K > 0:
        coords.update({"quantity": list(MC_QUANTITIES), "mc_stat": list(MC_STATS),
                       "bound": ["lo", "hi"]})
        data.update(_monte_carlo_vars(_monte_carlo(J, sigma * scale, K, seed), seed))
        attrs["mc_distribution"] = "independent uniform in [-sigma_i, +sigma_i], same draws in every scenario"
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _attrs(m, N: int, source: str, seed: int, f: float, lab, K: int) -> dict:
    """The Dataset's attributes: the sample, the factor, the counts and the model."""
    return {
        "model": str(getattr(m, "name", "")),
        "n_samples": int(N),
        "sample_source": source,
        "seed": int(seed),
        "factor": f,
        "n_vital": int((lab == "vital").sum()),
        "n_trivial": int((lab == "trivial").sum()),
        "pose_error_model": "linear, dX = J dg",
        "summary_note": "max and mean over the pose sample of the absolute value of each map "
                        "(components and norms); improvement = 100 (1 - new/baseline) percent",
        "monte_carlo": K,
    }


def _coords(m, X, names, kinds) -> dict:
    """Scenario, map, stat and error coordinates; per task coordinate one along ``pose``
    when the poses are known (``X_<name>`` if the name collides)."""
    coords = {
        "scenario": list(SCENARIOS),
        "map": list(MAPS),
        "stat": list(STATS),
        "error": list(names),
        "kind": ("error", [str(k) for k in kinds]),
    }
    if X is not None:
        reserved = set(MAPS) | set(coords) | {"pose", "summary", "improvement", "dg", "label", "mc"}
        for j, t in enumerate(m.task_names):
            cname = t if t not in reserved else f"X_{t}"
            coords[cname] = ("pose", X[:, j], {"long_name": f"task coordinate {t}"})
    return coords


def _scenario_vars(J, dg, lab, dg0, sigma) -> dict:
    """The scenarios' linear pose-error maps dX = J dg (scenario, pose), their summaries
    over the poses (absolute values) and improvements over the baseline."""
    maps = _maps(np.einsum("nri,si->snr", J, dg))  # (scenario, pose, 8)
    absmaps = np.abs(maps)
    summary = np.stack([absmaps.max(axis=1), absmaps.mean(axis=1)], axis=-1)  # (S, 8, 2)
    impr = improvement(summary, summary[0:1])
    defined = np.broadcast_to(summary[0:1] > 0, impr.shape)
    sp = ("scenario", "pose")
    units = {"dp": "mm", "dth": "rad"}
    data = {
        name: (sp, maps[..., k], {"units": units[name.split("_")[0]], "long_name": f"pose error {name}"})
        for k, name in enumerate(MAPS)
    }
    data.update(
        {
            "summary": (("scenario", "map", "stat"), summary,
                        {"long_name": "max / mean over poses of |map| (absolute values)"}),
            "improvement": (("scenario", "map", "stat"), impr,
                            {"long_name": "improvement ratio 100 (1 - new/baseline)", "units": "percent"}),
            "improvement_defined": (("scenario", "map", "stat"), defined,
                                    {"long_name": "False where the baseline statistic is 0 (ratio undefined)"}),
            "dg": (("scenario", "error"), dg, {"units": "mm (length) / rad (angle)"}),
            "label": ("error", lab),
            "baseline_value": ("error", dg0, {"units": "mm (length) / rad (angle)"}),
            "tolerance": ("error", sigma, {"units": "mm (length) / rad (angle)"}),
        }
    )
    return data


def _monte_carlo(J, spread, K: int, seed: int) -> np.ndarray:
    """(scenario, draw, quantity): K error vectors u * spread[s], u uniform in [-1, 1]^n, the
    same u in every scenario (common random numbers); per draw the workspace max and mean
    of |dp| and |dth| of the linear model."""
    # A stream of its own: default_rng(seed) alone would replay the "random" sampler's
    # numbers, correlating the draws with the poses.
    rng = np.random.default_rng([int(seed), 0x6D63])
    U = rng.uniform(-1.0, 1.0, size=(K, J.shape[-1]))
    N = J.shape[0]
    mc = np.empty((len(SCENARIOS), K, len(MC_QUANTITIES)))
    chunk = max(1, _MC_CHUNK_ELEMENTS // (6 * N))
    for s in range(len(SCENARIOS)):
        g = U * spread[s]  # (K, n)
        for a in range(0, K, chunk):
            d = np.einsum("nri,ki->knr", J, g[a:a + chunk])
            dp = np.linalg.norm(d[..., :3], axis=-1)
            dth = np.linalg.norm(d[..., 3:], axis=-1)
            mc[s, a:a + chunk] = np.stack([dp.max(1), dp.mean(1), dth.max(1), dth.mean(1)], axis=-1)
    return mc


def _monte_carlo_vars(mc: np.ndarray, seed: int) -> dict:
    """The Monte Carlo's draws, their summary, improvement (with its 95 % interval) and RMS."""
    mcs = np.stack([mc.mean(axis=1), *np.percentile(mc, [5, 50, 95], axis=1)], axis=-1)
    return {
        "mc": (("scenario", "draw", "quantity"), mc,
               {"long_name": "workspace max / mean of |dp| (mm) and |dth| (rad) per draw"}),
        "mc_summary": (("scenario", "quantity", "mc_stat"), mcs,
                       {"long_name": "mean and 5/50/95 percentiles over draws"}),
        "mc_improvement": (("scenario", "quantity"), improvement(mcs[..., 0], mcs[0:1, :, 0]),
                           {"long_name": "100 (1 - mean/baseline mean)", "units": "percent"}),
        "mc_rms": (("scenario", "quantity"), np.sqrt(np.mean(mc**2, axis=1)),
                   {"long_name": "root mean square over draws", "units": "mm (dp) / rad (dth)"}),
        "mc_improvement_ci95": (
            ("scenario", "quantity", "bound"), improvement_ci(mc, seed=seed),
            {"long_name": "95 % interval of mc_improvement: paired percentile bootstrap over "
                          f"draws ({BOOTSTRAP} resamples)", "units": "percent"}),
    }
