"""The whole study of a machine, as the seed paper runs it and past it (no I/O here).

:func:`run_study` chains the analyses on one workspace sample:

1. the EMJM over a Sobol sample of W (and over an x-y slice grid for the maps);
2. the seed's sensitivity indices and the tolerance-weighted variance shares;
3. accuracy design (baseline / trivial-tenth / vital-tenth, deterministic and Monte Carlo)
   for both classifications;
4. virtual assemblies at home with only trivial and only vital errors;
5. the sign-convention study of method.md section 2b;
6. a finite-difference validation of the EMJM at a few poses.

:mod:`pkmerror.report` turns the result into figures, tables, netCDF and HTML.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import errormodel, kinematics, workspace
from .accuracy import accuracy_design, baseline_values
from .assembly import virtual_assembly
from .errors import InputError
from .model import Model
from .sensitivity import check_kappa, sensitivity

__all__ = ["run_study", "Study", "convention_study"]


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


def convention_study(m: Model, J: np.ndarray, flips, kappa=None, top: int = 10,
                     factor: float = 0.1) -> dict:
    """How the seed's ranking depends on the errors' sign conventions (method.md 2b).

    ``flips``: error names whose positive direction is reversed in the alternative
    convention (their EMJM columns change sign). Under each convention the seed's indices
    rank the errors; the top ones are cut to ``factor`` and the improvement of max/mean
    |dp| and |dtheta| over the sample is measured, the baseline (+0.1 mm / deg for every
    error) being that convention's own. Variance shares are reported for both conventions
    to show they do not move.
    """
    idx = [m.error_index(n) for n in flips]
    out = {"flips": list(flips)}
    for conv, sign in (("model", 1.0), ("flipped", -1.0)):
        Jc = J.copy()
        Jc[..., idx] *= sign
        s = sensitivity(m, "seed", J=Jc, kappa=kappa, top=top)
        v = sensitivity(m, "variance", J=Jc, top=top)
        res = {}
        for name, ds in (("seed", s), ("variance", v)):
            acc = accuracy_design(m, ds["label"], J=Jc, factor=factor)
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


def run_study(m: Model, n_samples: int = 1024, seed: int = 0, kappa=None, top: int = 10,
              tolerances=None, monte_carlo: int = 200, factor: float = 0.1,
              validate_poses: int = 10, grid=(41, 31),
              progress: Callable[[str, float], None] | None = None, client=None) -> Study:
    """Run every analysis on model ``m``. ``progress(message, fraction)`` is told as it goes.
    ``client``: a ``distributed.Client`` the sample's EMJM is computed on."""
    import time

    if kappa is not None:
        check_kappa(kappa)
    if n_samples < 2:
        raise InputError(f"n_samples must be at least 2, got {n_samples}")
    say = progress or (lambda msg, frac: None)
    t = {}
    t0 = time.perf_counter()
    say("sampling the workspace and solving IK", 0.02)
    X = workspace.sample(m, n_samples, "sobol", seed)
    ik = kinematics.solve_ik(m, X)
    say("error mapping Jacobian over the sample", 0.25)
    J, cond = errormodel.emjm(m, X, ik=ik, return_cond=True, client=client)
    t["emjm"] = time.perf_counter() - t0
    say("sensitivity indices", 0.40)
    s_seed = sensitivity(m, "seed", X=X, J=J, kappa=kappa, top=top, seed=seed)
    s_var = sensitivity(m, "variance", X=X, J=J, top=top, tolerances=tolerances, seed=seed)
    say("accuracy design and Monte Carlo", 0.50)
    Xg, info = _slice_grid(m, *grid)
    Jg = errormodel.emjm(m, Xg)
    acc, maps = {}, {}
    for name, ds in (("seed", s_seed), ("variance", s_var)):
        acc[name] = accuracy_design(m, ds["label"], X=X, J=J, monte_carlo=monte_carlo,
                                    seed=seed, tolerances=tolerances, factor=factor)
        maps[name] = accuracy_design(m, ds["label"], X=Xg, J=Jg, factor=factor)
    say("virtual assemblies at home", 0.70)
    g0 = baseline_values(m.error_names, m.error_kinds)
    asm = {}
    for name, ds in (("seed", s_seed), ("variance", s_var)):
        lab = np.asarray(ds["label"].values)
        for which in ("trivial", "vital"):
            asm[(name, which)] = virtual_assembly(m, np.where(lab == which, g0, 0.0))
    say("sign-convention study", 0.80)
    flips = _mirror_flips(m)
    conv = convention_study(m, J, flips, kappa=kappa, top=top, factor=factor) if flips else {}
    say("finite-difference validation of the EMJM", 0.88)
    val = errormodel.validate(m, n_poses=validate_poses, seed=seed) if validate_poses else {}
    t["total"] = time.perf_counter() - t0
    say("done", 1.0)
    opts = {"n_samples": n_samples, "seed": seed, "kappa": kappa, "top": top,
            "monte_carlo": monte_carlo, "factor": factor, "tolerances": tolerances,
            "validate_poses": validate_poses, "grid": list(grid)}
    return Study(m, opts, X, J, cond, s_seed, s_var, acc, maps, info, asm, conv, val, t)
