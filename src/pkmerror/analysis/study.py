"""The whole study of a machine, as the seed paper runs it and past it (no I/O here).

:func:`run_study` chains the analyses on one workspace sample:

1. the EMJM over a Sobol sample of W (and over an x-y slice grid for the maps);
2. the seed's sensitivity indices and the tolerance-weighted variance shares;
3. accuracy design (baseline / trivial-tenth / vital-tenth, deterministic and Monte Carlo)
   for both classifications;
4. virtual assemblies at home with only trivial and only vital errors;
5. the sign-convention study of docs/method.md section 5;
6. a finite-difference validation of the EMJM at a few poses.

:mod:`pkmerror.analysis.report` turns the result into figures, tables, netCDF and HTML.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pkmerror.core import errormodel, kinematics, toolpoint
from pkmerror.analysis import validation, workspace
from pkmerror.analysis.accuracy import accuracy_design
from pkmerror.analysis.assembly import virtual_assembly
from pkmerror.errors import InputError
from pkmerror.core.model import Model
from pkmerror.analysis.reach import reach
from pkmerror.analysis.sensitivity import TIE_RTOL, check_kappa, model_tolerances, sensitivity

__all__ = ["run_study", "Study", "convention_study", "study_tolerances", "conclusions",
           "CANCEL_FRACTION"]

#: The seed's deterministic baseline "cancels" when its workspace max of |dp| (or |dθ|)
#: is below this fraction of the Monte Carlo RMS of the same quantity: the all-+tolerance
#: vector then sits where the errors compensate each other, and percentages relative to it
#: say little about a real machine.
CANCEL_FRACTION = 0.5


@dataclass
class Study:
    model: Model
    options: dict
    X: np.ndarray
    J: np.ndarray
    cond: np.ndarray
    seed: object                     # xarray.Dataset, seed indices
    variance: object                 # xarray.Dataset, variance shares
    accuracy: dict                   # classification -> xarray.Dataset (over the sample)
    maps: dict                       # classification -> xarray.Dataset (over the slice grid)
    slice_info: dict
    assembly: dict                   # (classification, "trivial"/"vital") -> AssemblyResult
    convention: dict
    validation: dict
    timings: dict = field(default_factory=dict)


def _slice_grid(m: Model, nx: int = 41, ny: int = 31, fixed=None):
    """An x-y grid of the first two task coordinates, the others at ``fixed`` (default: the
    middle of W)."""
    lo, hi = m.workspace_lower, m.workspace_upper
    fixed = 0.5 * (lo + hi) if fixed is None else np.asarray(fixed, dtype=float)
    xs = np.linspace(lo[0], hi[0], nx)
    ys = np.linspace(lo[1], hi[1], ny)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    X = np.tile(fixed, (gx.size, 1))
    X[:, 0], X[:, 1] = gx.ravel(), gy.ravel()
    return X, {"shape": (ny, nx), "x": xs, "y": ys, "fixed": fixed,
               "names": m.task_names[:2], "kinds": m.task_kinds[:2]}


def tally(why) -> list[str]:
    """Reasons of unreachable poses counted, most frequent first: ["3: joint L1.P4 ..."]."""
    from collections import Counter
    return [f"{n}: {w}" for w, n in Counter(str(w) for w in why).most_common()]


def _grid_emjm(m: Model, Xg: np.ndarray, r_tool):
    """The EMJM at the tool point over the reachable poses of the slice grid, and the mask."""
    ik, ok, _ = reach(m, Xg)
    if not ok.any():
        raise InputError(f"no pose of the x-y slice of W of {m.name!r} is reachable")
    J = errormodel.emjm(m, Xg[ok], ik=ik)
    return toolpoint.shift(J, ik.T_ee, r_tool, axis=-2), ok


def _on_grid(ds, ok: np.ndarray):
    """A dataset over the reached grid poses, spread back over the whole grid (NaN where
    the machine does not reach), so the maps keep their shape."""
    if ok.all():
        return ds
    return ds.assign_coords(pose=np.flatnonzero(ok)).reindex(pose=np.arange(ok.size))


def convention_study(m: Model, J: np.ndarray, flips, kappa=None, top: int = 10,
                     factor: float = 0.1, values=None) -> dict:
    """How the seed's ranking depends on the errors' sign conventions (docs/method.md 5).

    ``flips``: error names whose positive direction is reversed in the alternative
    convention (their EMJM columns change sign). Under each convention the seed's indices
    rank the errors; the top ones are cut to ``factor`` and the improvement of max/mean
    |dp| and |dtheta| over the sample is measured, the baseline (every error at +``values``,
    default +0.1 mm / deg) being that convention's own. Variance shares (tolerances
    ``values``) are reported for both conventions to show they do not move.
    """
    idx = [m.error_index(n) for n in flips]
    out = {"flips": list(flips)}
    for conv, sign in (("model", 1.0), ("flipped", -1.0)):
        Jc = J.copy()
        Jc[..., idx] *= sign
        s = sensitivity(m, "seed", J=Jc, kappa=kappa, top=top)
        v = sensitivity(m, "variance", J=Jc, top=top, tolerances=values)
        res = {}
        for name, ds in (("seed", s), ("variance", v)):
            acc = accuracy_design(m, ds["label"], J=Jc, factor=factor, values=values)
            imp = acc["improvement"].sel(scenario="vital")
            res[name] = {
                "vital": [str(e) for e, l in zip(ds["error"].values, ds["label"].values)
                          if l == "vital"],
                "improvement": {f"{mp}_{st}": float(imp.sel(map=mp, stat=st))
                                for mp in ("dp_norm", "dth_norm") for st in ("max", "mean")},
            }
        res["variance_score"] = v["rank_score"].values.copy()
        out[conv] = res
    out["variance_invariant"] = bool(np.allclose(out["model"]["variance_score"],
                                                 out["flipped"]["variance_score"]))
    return out


def _mirror_flips(m: Model) -> list[str]:
    """Errors of mirror limbs whose local sign differs from their twin's: under base-axis
    conventions these point the other way (pkmt5: L3.rail.y, L3.rail.rz, L3.Cee.y...)."""
    flips = []
    for limb in m.limbs:
        if not limb.mirror_of:
            continue
        twin = {e.name.split(".", 1)[1]: e for e in m.errors
                if e.name.startswith(limb.mirror_of + ".")}
        for e in m.errors:
            if e.name.startswith(limb.name + "."):
                t = twin.get(e.name.split(".", 1)[1])
                if t is not None and t.sign != e.sign and m.elements[e.element].parent < 0:
                    # only frames fixed to the base or the EE have base-axis meaning
                    flips.append(e.name)
    return flips


def study_tolerances(m: Model, tolerances=None) -> np.ndarray:
    """The tolerance sigma_i of every error (mm / rad): the model's own (``m.tolerances``,
    from its ``[tolerances]`` table) where it has them, else 0.1 mm / 0.1 deg, then
    ``tolerances`` (a mapping name -> value, or a full sequence) on top
    (:func:`pkmerror.analysis.sensitivity.model_tolerances`)."""
    return model_tolerances(m, tolerances)


def run_study(m: Model, n_samples: int = 1024, seed: int = 0, kappa=None, top: int = 10,
              tolerances=None, monte_carlo: int = 200, factor: float = 0.1,
              validate_poses: int = 10, grid=(41, 31),
              progress: Callable[[str, float], None] | None = None, client=None,
              tool=None, X=None) -> Study:
    """Run every analysis on model ``m``. ``progress(message, fraction)`` is told as it goes.
    ``client``: a ``distributed.Client`` the sample's EMJM is computed on. ``tool``: the
    point (3,) (EE axes, mm) where dp is evaluated and ranked; default the model's
    (``[tool]``, else O'). Poses of the sample that the machine cannot reach (a joint
    limit, a loop that does not close) are excluded and counted (``options["excluded"]``).
    ``X`` (N, n_task): a given list of poses as the workspace (mm / rad) instead of the
    Sobol sample of ``n_samples``."""
    import time

    if kappa is not None:
        check_kappa(kappa)
    if X is None and n_samples < 2:
        raise InputError(f"n_samples must be at least 2, got {n_samples}")
    say = progress or (lambda msg, frac: None)
    sigma = study_tolerances(m, tolerances)
    t = {}
    t0 = time.perf_counter()
    say("sampling the workspace and solving IK", 0.02)
    r_tool = toolpoint.tool_point(m, tool)
    if X is not None:
        X0 = kinematics.as_batch(X, len(m.task_names), "X")[0]
        n_samples = len(X0)
    else:
        X0 = workspace.sample(m, n_samples, "sobol", seed)
    ik, ok, why = reach(m, X0)
    reasons = tally(why[~ok])
    X = X0[ok]
    if len(X) < 2:
        raise InputError(f"only {len(X)} of {len(X0)} sampled poses of {m.name!r} are "
                         f"reachable ({'; '.join(reasons)}); the study needs at least 2")
    say("error mapping Jacobian over the sample", 0.25)
    J, cond = errormodel.emjm(m, X, ik=ik, return_cond=True, client=client)
    J = toolpoint.shift(J, ik.T_ee, r_tool, axis=-2)
    t["emjm"] = time.perf_counter() - t0
    say("sensitivity indices", 0.40)
    # drop: on a symmetric machine a seed panel's all-+1 baseline can cancel at every pose
    # (the delta's orientation from length errors); that panel then ranks nothing
    s_seed = sensitivity(m, "seed", X=X, J=J, kappa=kappa, top=top, seed=seed,
                         on_degenerate="drop")
    # the variance ranking is always top-N / bottom-N (kappa is the seed indices' rule)
    s_var = sensitivity(m, "variance", X=X, J=J, top=top, tolerances=sigma, seed=seed)
    say("accuracy design and Monte Carlo", 0.50)
    Xg, info = _slice_grid(m, *grid)
    Jg, okg = _grid_emjm(m, Xg, r_tool)
    acc, maps = {}, {}
    for name, ds in (("seed", s_seed), ("variance", s_var)):
        # the seed's deterministic scenarios put every error at +tolerance
        acc[name] = accuracy_design(m, ds["label"], X=X, J=J, monte_carlo=monte_carlo,
                                    seed=seed, tolerances=sigma, values=sigma, factor=factor)
        maps[name] = _on_grid(accuracy_design(m, ds["label"], X=Xg[okg], J=Jg, factor=factor,
                                              values=sigma, tolerances=sigma), okg)
    say("virtual assemblies at home", 0.70)
    g0 = sigma
    asm = {}
    for name, ds in (("seed", s_seed), ("variance", s_var)):
        lab = np.asarray(ds["label"].values)
        for which in ("trivial", "vital"):
            asm[(name, which)] = virtual_assembly(m, np.where(lab == which, g0, 0.0))
    say("sign-convention study", 0.80)
    flips = _mirror_flips(m)
    conv = (convention_study(m, J, flips, kappa=kappa, top=top, factor=factor, values=sigma)
            if flips else {})
    say("finite-difference validation of the EMJM", 0.88)
    val = validation.validate(m, n_poses=validate_poses, seed=seed) if validate_poses else {}
    t["total"] = time.perf_counter() - t0
    say("done", 1.0)
    opts = {"n_samples": n_samples, "seed": seed, "kappa": kappa, "top": top,
            "monte_carlo": monte_carlo, "factor": factor, "tolerances": tolerances,
            "sigma": sigma,
            "validate_poses": validate_poses, "grid": list(grid),
            "tool": toolpoint.describe(m, tool),
            "excluded": {"count": int((~ok).sum()), "of": int(len(X0)), "reasons": reasons}}
    return Study(m, opts, X, J, cond, s_seed, s_var, acc, maps, info, asm, conv, val, t)


# --------------------------------------------------------------------------- conclusions
_QUANT = (("dp_max_mm", "dp_norm", "max", "dp_norm_max"),
          ("dp_mean_mm", "dp_norm", "mean", "dp_norm_mean"),
          ("dth_max_rad", "dth_norm", "max", "dth_norm_max"),
          ("dth_mean_rad", "dth_norm", "mean", "dth_norm_mean"))
_SCEN = (("baseline", "baseline"), ("vital_tenth", "vital"), ("trivial_tenth", "trivial"))


def _f(x):
    x = float(x)
    return x if np.isfinite(x) else None


def _ranking_conclusions(ds, acc) -> dict:
    names = [str(e) for e in ds["error"].values]
    lab = [str(v) for v in ds["label"].values]
    tie = np.asarray(ds["tie"].values, dtype=bool) if "tie" in ds else np.zeros(len(names), bool)
    out = {
        "vital": [n for n, l in zip(names, lab) if l == "vital"],
        "trivial": [n for n, l in zip(names, lab) if l == "trivial"],
        "ties": [{"error": n, "label": l or "neither"} for n, l, t in zip(names, lab, tie) if t],
        "cuts": {k: (None if ds.attrs.get(f"cut_{k}", "none") == "none"
                     else float(ds.attrs[f"cut_{k}"])) for k in ("vital", "trivial")},
    }
    det = {key: {q: _f(acc["summary"].sel(scenario=sc, map=mp, stat=st))
                 for q, mp, st, _ in _QUANT} for key, sc in _SCEN}
    det["improvement_pct"] = {key: {q.rsplit("_", 1)[0]: _f(acc["improvement"].sel(
        scenario=sc, map=mp, stat=st)) for q, mp, st, _ in _QUANT}
        for key, sc in _SCEN[1:]}
    out["deterministic"] = det
    if "mc" in acc:
        mc = {key: {q: _f(acc["mc_summary"].sel(scenario=sc, quantity=mq, mc_stat="mean"))
                    for q, _, _, mq in _QUANT} for key, sc in _SCEN}
        mc["baseline_rms"] = {q: _f(acc["mc_rms"].sel(scenario="baseline", quantity=mq))
                              for q, _, _, mq in _QUANT}
        mc["draws"] = int(acc.sizes["draw"])
        out["monte_carlo"] = mc
        out["improvement_pct"] = {key: {q.rsplit("_", 1)[0]: {
            "value": _f(acc["mc_improvement"].sel(scenario=sc, quantity=mq)),
            "ci95": [_f(acc["mc_improvement_ci95"].sel(scenario=sc, quantity=mq, bound=b))
                     for b in ("lo", "hi")]}
            for q, _, _, mq in _QUANT} for key, sc in _SCEN[1:]}
        out["headline"] = "monte_carlo"
        cancel = {}
        for q in ("dp_max_mm", "dth_max_rad"):
            d, r = det["baseline"][q], mc["baseline_rms"][q]
            cancel[q.split("_")[0]] = bool(d is not None and r is not None and r > 0
                                           and d < CANCEL_FRACTION * r)
        det["baseline_cancels"] = cancel
        det["cancel_rule"] = (f"max over W of the all-+tolerance baseline below "
                              f"{CANCEL_FRACTION:g} x the Monte Carlo RMS of that max")
    else:
        out["monte_carlo"] = None
        out["improvement_pct"] = {key: {k: {"value": v, "ci95": None} for k, v in d.items()}
                                  for key, d in det["improvement_pct"].items()}
        out["headline"] = "deterministic"
        det["baseline_cancels"] = None
    return out


def conclusions(st: Study) -> dict:
    """The headline results of a study as plain JSON-ready data (``summary.json``).

    Keys: ``model``, ``tolerances`` (name -> sigma, mm / rad), ``tolerance_units``,
    ``options``; per ranking (``variance``, ``seed``): ``vital``, ``trivial``, ``ties``,
    ``cuts``, ``monte_carlo`` / ``deterministic`` scenario statistics ({``dp_max_mm``,
    ``dp_mean_mm``, ``dth_max_rad``, ``dth_mean_rad``} for ``baseline``, ``vital_tenth``,
    ``trivial_tenth``), ``improvement_pct`` (the headline, Monte Carlo with ``ci95``);
    ``emjm_check``. docs/report.md describes every key.
    """
    m, o = st.model, st.options
    sigma = np.asarray(o["sigma"], dtype=float)
    out = {
        "model": m.name,
        "title": m.title,
        "tolerances": {n: float(v) for n, v in zip(m.error_names, sigma)},
        "tolerance_units": "mm for length errors, rad for angle errors",
        "options": {"n_samples": int(o["n_samples"]), "seed": int(o["seed"]),
                    "kappa": None if o["kappa"] is None else float(o["kappa"]),
                    "top": int(o["top"]),
                    "monte_carlo": int(o["monte_carlo"]), "factor": float(o["factor"]),
                    "tie_rtol": TIE_RTOL, "cancel_fraction": CANCEL_FRACTION},
        "tool_point": o.get("tool", toolpoint.describe(m)),
        "unreachable_poses": o.get("excluded", {"count": 0, "of": int(o["n_samples"]),
                                                "reasons": []}),
    }
    for name, ds in (("variance", st.variance), ("seed", st.seed)):
        out[name] = _ranking_conclusions(ds, st.accuracy[name])
    v = st.validation
    out["emjm_check"] = None if not v else {
        "n_poses": int(len(v["X"])), "worst_rel": _f(v["worst_rel"]),
        "slope_position": _f(v["slope_position"]),
        "slope_orientation": _f(v["slope_orientation"]),
        "zero_columns": [n for n, z in zip(v["names"], v["zero"]) if z]}
    return out
