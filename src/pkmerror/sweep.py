"""Design sweeps: how reach, conditioning, error ranking and accuracy change with the
machine's parameters.

:func:`sweep` ``(m, params, ...)`` overrides model parameters per design (the Cartesian
product of the given values, the first parameter varying slowest), rebuilds each design
from the model file (:meth:`pkmerror.core.model.Model.with_parameters`, so derived parameters
and hooks follow) and evaluates it on a Sobol sample of its workspace W:

- **reach**: the fraction of the sample where IK converges and J_x is not singular;
- **condition number** of the dimensionless J_x: median and max over the reached poses;
- **variance shares** (tolerance-weighted, docs/method.md section 2b) of every error, and its ranking;
- **Monte Carlo pose error** under the tolerances (the model file's ``[tolerances]``, as
  ``analyze`` takes them, with the ``tolerances`` argument on top): K error vectors drawn
  uniformly in
  +-sigma_i (the same draws for every design, so designs differ by design, not by
  sampling noise), pushed through the linear model dX = J dg; per draw the max and mean of
  |dp| (mm) and max of |dtheta| (rad) over the reached poses; their mean and 95th
  percentile over the draws. ``dp_max_mean`` (mean over draws of the max over W of |dp|)
  is the figure designs are compared by.

A design whose model cannot be built or whose home pose does not assemble gets status
``"does not assemble"``; one that reaches only part of W gets ``"does not reach W"`` (its
figures are over the reached poses only, and it is never the best design); the reason is
kept beside. No design is dropped.

The best design (least ``dp_max_mean`` among the fully evaluated ones) is then checked by
exact Monte Carlo: at its ``verify_poses`` worst poses (largest mean |dp| over the draws)
the first ``verify_draws`` error vectors are solved by exact forward kinematics of the
machine with errors, beside the linear prediction of the same poses and draws.

Designs run one per task on a Dask client when one is given
(:func:`pkmerror.core.execution.map_items`; the base model is sent once), else here.
"""
from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable, Mapping

import numpy as np

from pkmerror.core import errormodel, execution, kinematics, toolpoint
from pkmerror.analysis import workspace
from pkmerror.errors import (ConvergenceError, InputError, ModelError, PkmError,
                     UnreachablePoseError)
from pkmerror.core.model import Model
from pkmerror.core.numeric import real_array
from pkmerror.analysis.reach import reach
from pkmerror.analysis.sensitivity import model_tolerances, resolve_tolerances, sensitivity

__all__ = ["sweep", "parse_param", "design_grid", "design_model", "evaluate_design",
           "parameter_unit", "STATUS"]

STATUS = ("ok", "does not reach W", "does not assemble", "failed")

_NAME = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
# Stream of the Monte Carlo draws: its own, so the draws do not replay the pose sampler.
_MC_STREAM = 0x5357


# --------------------------------------------------------------------------- parameters
def _number(text: str, spec: str) -> float:
    t = text.strip()
    try:
        v = math.radians(float(t[:-3])) if t.endswith("deg") else float(t)
    except ValueError:
        raise InputError(f"--param {spec!r}: {text.strip()!r} is not a number "
                         f"(mm, rad, or NUMBERdeg)") from None
    if not math.isfinite(v):
        raise InputError(f"--param {spec!r}: {text.strip()!r} is not finite")
    return v


#: The most designs one sweep evaluates (each is a model build and a workspace sample)
MAX_DESIGNS = 100_000


def parse_param(spec: str, m: Model | None = None) -> tuple[str, np.ndarray]:
    """``"l2=1200:1400:5"`` -> ("l2", 5 values from 1200 to 1400 inclusive);
    ``"b=500,550,700"`` -> those values; ``"b=600"`` -> one value. ``NAME[i]`` names
    component i of a vector parameter (``A1[2]=250:350:3``). Values are in the model's
    units (mm, rad); ``10deg`` is read as degrees. A range of COUNT 1 needs START = STOP.
    With the model ``m``, ``deg`` is refused on a parameter that is not an angle
    (:func:`parameter_unit`), and an angle beyond one turn warns (degrees written as rad)."""
    name, values = _parse(spec)
    if m is not None:
        _check_units(m, spec, name, values)
    return name, values


def _check_units(m: Model, spec: str, name: str, values: np.ndarray) -> None:
    """``deg`` only on angle parameters; an angle beyond 2 pi rad is probably degrees."""
    _check_name(m, name)
    unit = parameter_unit(m, name)
    if unit == "mm" and "deg" in spec.partition("=")[2]:
        raise InputError(f"--param {spec!r}: {name} is a length of model {m.name!r} (mm: the "
                         f"model file writes it without deg, pi or rad), so 'deg' does not "
                         f"apply; give it in mm")
    if unit == "rad" and np.any(np.abs(values) > 2 * math.pi):
        import warnings
        from pkmerror.errors import PkmWarning
        warnings.warn(f"--param {spec!r}: {name} is an angle (rad); {np.abs(values).max():g} "
                      f"rad is more than one turn: for degrees write e.g. "
                      f"{name}={values.flat[0]:g}deg", PkmWarning, stacklevel=3)


def _parse(spec: str) -> tuple[str, np.ndarray]:
    name, sep, rhs = spec.partition("=")
    name = name.strip()
    if not sep or not _NAME.match(name) or not rhs.strip():
        raise InputError(f"--param {spec!r}: expected NAME=START:STOP:COUNT, NAME=V1,V2,... "
                         f"or NAME=VALUE, e.g. l2=1200:1400:5")
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) != 3:
            raise InputError(f"--param {spec!r}: a range is START:STOP:COUNT")
        try:
            count = int(parts[2])
        except ValueError:
            try:                                  # 1e3: an integer written as a float
                c = float(parts[2])
            except ValueError:
                c = math.nan
            if not (math.isfinite(c) and c.is_integer()):
                raise InputError(f"--param {spec!r}: COUNT {parts[2]!r} is not an "
                                 f"integer") from None
            count = int(c)
        if count < 1:
            raise InputError(f"--param {spec!r}: COUNT must be >= 1, got {count}")
        if count > MAX_DESIGNS:
            raise InputError(f"--param {spec!r}: COUNT {count} is more than the {MAX_DESIGNS} "
                             f"designs a sweep evaluates; use fewer designs (a smaller COUNT)")
        a, b = _number(parts[0], spec), _number(parts[1], spec)
        if count == 1 and a != b:
            raise InputError(f"--param {spec!r}: a range of COUNT 1 from {parts[0].strip()} "
                             f"to {parts[1].strip()} has no one value; give COUNT >= 2, or "
                             f"one value as {name}=VALUE")
        values = np.linspace(a, b, count) if count > 1 else np.array([a])
    else:
        items = rhs.split(",")
        if len(items) > MAX_DESIGNS:
            raise InputError(f"--param {spec!r}: {len(items)} values is more than the "
                             f"{MAX_DESIGNS} designs a sweep evaluates; use fewer designs")
        values = np.array([_number(v, spec) for v in items])
    return name, values


def _check_name(m: Model, name: str) -> tuple[str, int | None]:
    g = _NAME.match(name)
    if g is None:
        raise InputError(f"parameter {name!r}: expected NAME or NAME[i]")
    base, idx = g.group(1), g.group(2)
    known = list(m.raw.get("parameters", {}))
    if base not in known:
        raise InputError(f"unknown parameter {base!r} of model {m.name!r} (known: "
                         f"{', '.join(known) or 'none'})")
    value = np.asarray(m.parameters[base])
    if idx is None:
        if value.ndim:
            raise InputError(f"parameter {base!r} of model {m.name!r} is a vector of "
                             f"{value.size}; sweep one component, e.g. {base}[0]")
        return base, None
    if value.ndim != 1 or int(idx) >= value.size:
        raise InputError(f"parameter {name!r}: {base!r} is "
                         f"{'a scalar' if not value.ndim else f'a vector of {value.size}'}")
    return base, int(idx)


def parameter_unit(m: Model, name: str) -> str:
    """"rad" when the model file writes the parameter with the word ``deg``, ``pi``,
    ``rad`` or ``radians`` (an angle; ``radius`` is no such word), else "mm": the file
    declares no units, lengths are mm and angles rad."""
    base = _NAME.match(name).group(1)
    raw = m.raw.get("parameters", {}).get(base)
    text = str(raw)
    return "rad" if re.search(r"\b(deg|pi|rad|radians)\b", text) else "mm"


def design_grid(m: Model, params: Mapping[str, object]) -> tuple[list[str], np.ndarray]:
    """Parameter names and the (n_designs, n_params) Cartesian product of their values
    (the first parameter varies slowest). Names are checked against the model."""
    if not params:
        raise InputError("no parameter to sweep: give at least one, e.g. --param l2=1200:1400:5")
    names = list(params)
    seen = set()
    for n in names:
        _check_name(m, n)
        if n in seen:                                    # pragma: no cover - dict keys
            raise InputError(f"parameter {n!r} is given twice")
        seen.add(n)
    axes = [np.atleast_1d(real_array(params[n], f"parameter {n!r}")) for n in names]
    for n, a in zip(names, axes):
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise InputError(f"parameter {n!r}: expected a non-empty list of finite values")
    count = math.prod(a.size for a in axes)
    if count > MAX_DESIGNS:
        raise InputError(f"the sweep would have {count} designs ("
                         + " x ".join(str(a.size) for a in axes) + f"), more than "
                         f"{MAX_DESIGNS}; use fewer designs (smaller COUNTs or fewer values)")
    grid = np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(names))
    return names, grid


def design_model(m: Model, overrides: Mapping[str, float]) -> Model:
    """Model ``m`` with ``{name or name[i]: value}`` overrides (model units)."""
    values: dict[str, object] = {}
    for name, v in overrides.items():
        base, idx = _check_name(m, name)
        if idx is None:
            values[base] = float(v)
        else:
            vec = np.array(values.get(base, m.parameters[base]), dtype=float)
            vec[idx] = float(v)
            values[base] = vec
    return m.with_parameters(**values)


# --------------------------------------------------------------------------- one design
def _why(exc: PkmError, count: int) -> str:
    limb = getattr(exc, "limb", None)
    if limb:
        return f"{count} not closed by limb {limb}"
    if isinstance(exc, UnreachablePoseError) and "outside the workspace" in str(exc):
        return f"{count} outside the box of W"
    return f"{count}: {type(exc).__name__}"


def _reason(why: str, count: int) -> str:
    """A reason of ``reach.reach`` in the words of :func:`_why`."""
    if why.startswith("limb ") and why.endswith(" does not close"):
        return f"{count} not closed by {why[:-len(' does not close')]}"
    if why == "outside the workspace":
        return f"{count} outside the box of W"
    return f"{count} {why}"


def _reached_emjm(m: Model, X: np.ndarray):
    """EMJM and condition number over X, NaN where IK fails or J_x is singular, and the
    reasons. Failing poses are found from the errors' indices; a failure without indices
    falls back to one pose at a time."""
    N = X.shape[0]
    J = np.full((N, 6, m.n_errors), np.nan)
    cond = np.full(N, np.nan)
    ok = np.ones(N, bool)
    reasons: list[str] = []
    todo = np.arange(N)
    if m.has_limits or np.any(m.tool):   # strokes and a tool point need the joint values
        from collections import Counter
        cfg, okr, why = reach(m, X)
        ok &= okr
        reasons += [_reason(w, c) for w, c in Counter(why[~okr]).most_common()]
        if okr.any():
            Jr, cond[okr] = errormodel.emjm(m, cfg, on_singular="flag", return_cond=True)
            J[okr] = toolpoint.shift(Jr, cfg.T_ee, m.tool, axis=-2)     # dp at [tool]
        todo = np.empty(0, int)
    for _ in range(8):
        if todo.size == 0:
            break
        try:
            Jt, ct = errormodel.emjm(m, X[todo], on_singular="flag", return_cond=True)
        except (UnreachablePoseError, ConvergenceError) as exc:
            idx = getattr(exc, "indices", None)
            if idx is None or len(idx) == 0 or len(todo) == 1:
                break
            idx = np.asarray(idx)
            ok[todo[idx]] = False
            reasons.append(_why(exc, len(idx)))
            todo = np.delete(todo, idx)
            continue
        J[todo], cond[todo] = Jt, ct
        todo = np.empty(0, int)
    for i in todo:                                   # the fallback, pose by pose
        try:
            Jt, ct = errormodel.emjm(m, X[i:i + 1], on_singular="flag", return_cond=True)
            J[i], cond[i] = Jt[0], ct[0]
        except (UnreachablePoseError, ConvergenceError) as exc:
            ok[i] = False
            reasons.append(_why(exc, 1))
    sing = ok & ~(cond <= errormodel.SINGULAR_COND)
    if sing.any():
        reasons.append(f"{int(sing.sum())} singular (J_x)")
    ok &= ~sing
    J[~ok] = np.nan
    cond[~ok] = np.nan
    return J, cond, ok, reasons


def _draws(n_errors: int, K: int, seed: int) -> np.ndarray:
    """K uniform draws in [-1, 1]^n, the same for every design (common random numbers)."""
    return np.random.default_rng([int(seed), _MC_STREAM]).uniform(-1.0, 1.0, (K, n_errors))


def evaluate_design(m0: Model, overrides: Mapping[str, float], *, n_samples: int = 256,
                    seed: int = 0, monte_carlo: int = 100, tolerances=None,
                    verify_poses: int = 3) -> dict:
    """One design: a dict of plain numbers and arrays (see :func:`sweep` for the fields).
    Never raises a PkmError for the design itself: its status says what went wrong."""
    n, K = m0.n_errors, int(monte_carlo)
    res = {"status": "ok", "reason": "", "reach": np.nan, "n_reached": 0,
           "cond_median": np.nan, "cond_max": np.nan, "dp_max_mean": np.nan,
           "dp_max_p95": np.nan, "dp_mean_mean": np.nan, "dth_max_mean": np.nan,
           "dth_max_p95": np.nan, "share_mean": np.full((n, 2), np.nan),
           "rank_score": np.full(n, np.nan), "worst_X": None}
    try:
        m = design_model(m0, overrides)
        kinematics.solve_ik(m, m.home[None], check=False)  # does the home pose close?
    except (ModelError, ConvergenceError, UnreachablePoseError) as exc:
        res.update(status="does not assemble", reason=" ".join(str(exc).split()))
        return res
    try:
        X = workspace.sample(m, n_samples, "sobol", seed)
        J, cond, ok, reasons = _reached_emjm(m, X)
        N, Nr = X.shape[0], int(ok.sum())
        res.update(reach=Nr / N, n_reached=Nr)
        if Nr < N:
            res.update(status="does not reach W",
                       reason=f"{N - Nr} of {N} poses not reached ({', '.join(reasons)})")
        if Nr == 0:
            return res
        Jr, Xr = J[ok], X[ok]
        res.update(cond_median=float(np.median(cond[ok])), cond_max=float(np.max(cond[ok])))
        sigma = model_tolerances(m, tolerances)
        v = sensitivity(m, "variance", X=Xr, J=Jr, tolerances=sigma, seed=seed,
                        on_degenerate="drop")
        res["share_mean"] = v["share_mean"].values.copy()
        res["rank_score"] = v["rank_score"].values.copy()
        if K > 0:
            g = _draws(n, K, seed) * sigma
            dp_max, dp_mean, dth_max = np.empty(K), np.empty(K), np.empty(K)
            dp_pose = np.zeros(Nr)                         # sum over draws of |dp| per pose
            step = max(1, 2_000_000 // (6 * Nr))
            for a in range(0, K, step):
                d = np.einsum("nri,ki->knr", Jr, g[a:a + step])
                dp = np.linalg.norm(d[..., :3], axis=-1)
                dth = np.linalg.norm(d[..., 3:], axis=-1)
                dp_max[a:a + step], dp_mean[a:a + step] = dp.max(1), dp.mean(1)
                dth_max[a:a + step] = dth.max(1)
                dp_pose += dp.sum(0)
            res.update(dp_max_mean=float(dp_max.mean()),
                       dp_max_p95=float(np.percentile(dp_max, 95)),
                       dp_mean_mean=float(dp_mean.mean()),
                       dth_max_mean=float(dth_max.mean()),
                       dth_max_p95=float(np.percentile(dth_max, 95)))
            worst = np.argsort(dp_pose)[::-1][:max(0, int(verify_poses))]
            res["worst_X"] = Xr[worst]
    except PkmError as exc:
        res.update(status="failed", reason=" ".join(str(exc).split()))
    return res


def verify_design(m0: Model, X: np.ndarray, *, overrides: Mapping[str, float],
                  draws: int = 20, seed: int = 0, tolerances=None) -> dict:
    """Exact Monte Carlo of one design at poses X (V, n_task): the first ``draws`` error
    vectors of the sweep's stream, solved by exact FK of the machine with errors (driven
    by the nominal actuator values) and by the linear model. |dp| in mm, (draw, pose)."""
    m = design_model(m0, overrides)
    X = np.asarray(X, dtype=float)
    V, D = X.shape[0], int(draws)
    sigma = model_tolerances(m, tolerances)
    g = _draws(m.n_errors, D, seed) * sigma                      # (D, n)
    ik0 = kinematics.solve_ik(m, X)                              # each pose's IK, once
    J = toolpoint.emjm_at(m, X, ik=ik0)                          # (V, 6, n), at [tool]
    lin = np.linalg.norm(np.einsum("vri,di->dvr", J, g)[..., :3], axis=-1)
    # every (draw, pose) pair in one batch: pose v with error vector d (row d V + v)
    gb = np.broadcast_to(g[:, None, :], (D, V, m.n_errors)).reshape(-1, m.n_errors)
    ik = ik0.take(np.tile(np.arange(V), D))
    Ta = kinematics.solve_fk(m, ik.actuators, gb, start=ik).T_ee
    r = m.tool                         # the exact motion of the tool point (O' by default)
    ex = (Ta[:, :3, :3] - ik.T_ee[:, :3, :3]) @ r + Ta[:, :3, 3] - ik.T_ee[:, :3, 3]
    return {"dp_linear": lin, "dp_exact": np.linalg.norm(ex.reshape(D, V, 3), axis=-1)}


# --------------------------------------------------------------------------- the sweep
_SCALARS = ("reach", "n_reached", "cond_median", "cond_max", "dp_max_mean", "dp_max_p95",
            "dp_mean_mean", "dth_max_mean", "dth_max_p95")
_ATTRS = {
    "reach": ("fraction of the workspace sample reached (IK converges, J_x regular)", "1"),
    "n_reached": ("poses of the sample reached", "1"),
    "cond_median": ("median over reached poses of cond(J_x), dimensionless J_x", "1"),
    "cond_max": ("max over reached poses of cond(J_x), dimensionless J_x", "1"),
    "dp_max_mean": ("Monte Carlo: mean over draws of max over W of |dp|", "mm"),
    "dp_max_p95": ("Monte Carlo: 95th percentile over draws of max over W of |dp|", "mm"),
    "dp_mean_mean": ("Monte Carlo: mean over draws of mean over W of |dp|", "mm"),
    "dth_max_mean": ("Monte Carlo: mean over draws of max over W of |dtheta|", "rad"),
    "dth_max_p95": ("Monte Carlo: 95th percentile over draws of max over W of |dtheta|", "rad"),
}


def _check_counts(**items) -> None:
    """``name=(value, low)``: each value an integer >= low (InputError naming it)."""
    for what, (value, low) in items.items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"{what} must be an integer >= {low}, got {value!r}")


def sweep(m: Model, params: Mapping[str, object], *, n_samples: int = 256, seed: int = 0,
          monte_carlo: int = 100, tolerances=None, verify_poses: int = 3,
          verify_draws: int = 20, client=None, workers: int = 1,
          progress: Callable[[int, int], None] | None = None):
    """Evaluate every design of the grid ``params`` ({name or name[i]: values}, model
    units) and verify the best one by exact Monte Carlo; an ``xarray.Dataset``.

    Dimensions ``design``, ``param`` (coordinate: the names), ``error``, ``output``
    (position, orientation), ``verify_draw``, ``verify_pose``, ``task``. Variables:
    ``value`` (design, param); ``status`` and ``reason`` (design); the figures of the
    module notes (design; units in attrs); ``share_mean`` (design, error, output) and
    ``rank_score`` (design, error) of the variance shares; ``tolerance`` (error, mm / rad);
    and for the best design
    ``verify_X`` (verify_pose, task), ``verify_dp_linear`` / ``verify_dp_exact``
    (verify_draw, verify_pose, mm). ``attrs["best"]`` is the best design's index (-1:
    none fully evaluated); ``attrs["grid_shape"]`` the number of values per parameter.

    ``tolerances``: over the model's own (``m.tolerances``), as in
    :func:`pkmerror.analysis.sensitivity.model_tolerances`.

    ``client``: a ``distributed.Client`` the designs run on (one task each); without one,
    ``workers`` threads of this process. ``progress(done, total)`` is told per design.
    """
    import xarray as xr

    _check_counts(n_samples=(n_samples, 1), monte_carlo=(monte_carlo, 1),
                  verify_poses=(verify_poses, 0), verify_draws=(verify_draws, 0))
    # the model's own tolerances under ``tolerances``, resolved once for every design
    tolerances = sigma = model_tolerances(m, tolerances)       # bad names: now
    names, grid = design_grid(m, params)
    D = grid.shape[0]
    items = [dict(zip(names, row)) for row in grid]
    kw = {"n_samples": int(n_samples), "seed": int(seed), "monte_carlo": int(monte_carlo),
          "tolerances": tolerances, "verify_poses": int(verify_poses)}
    results = []
    for i, r in enumerate(execution.map_items(evaluate_design, items, client=client,
                                              workers=workers, shared=(m,), kwargs=kw)):
        results.append(r)
        if progress:
            progress(i + 1, D)

    status = np.array([r["status"] for r in results], dtype=object)
    fig = np.array([r["dp_max_mean"] for r in results], dtype=float)
    cand = np.flatnonzero((status == "ok") & np.isfinite(fig))
    best = int(cand[np.argmin(fig[cand])]) if cand.size else -1
    data = _design_variables(m, grid, results, sigma)
    attrs = {"model": m.name, "source": m.source, "parameters": ", ".join(names),
             "tool_point": toolpoint.text(m),
             "units": ", ".join(f"{n}: {parameter_unit(m, n)}" for n in names),
             "grid_shape": [int(np.atleast_1d(np.asarray(params[n], dtype=float)).size)
                            for n in names],
             "n_samples": int(n_samples), "sampler": "sobol", "seed": int(seed),
             "monte_carlo": int(monte_carlo),
             "mc_distribution": "independent uniform in [-sigma_i, +sigma_i], the same draws "
                                "for every design",
             "pose_error_model": "linear, dX = J dg; the best design verified by exact FK",
             "best": best}
    if best >= 0 and verify_poses > 0 and verify_draws > 0 and \
            results[best]["worst_X"] is not None:
        vkw = {"overrides": items[best], "draws": int(verify_draws), "seed": int(seed),
               "tolerances": tolerances}
        _verify_best(m, results[best]["worst_X"], vkw, client, data, attrs)
    coords = {"design": np.arange(D), "param": names, "error": list(m.error_names),
              "output": ["position", "orientation"], "task": list(m.task_names)}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _design_variables(m: Model, grid, results: list, sigma) -> dict:
    """The per-design variables of the sweep Dataset (and the tolerances they used)."""
    status = np.array([r["status"] for r in results], dtype=object)
    data = {
        "value": (("design", "param"), grid, {"long_name": "parameter value",
                                              "units": "model units (mm, rad)"}),
        "status": ("design", status.astype(str), {"values": ", ".join(STATUS)}),
        "reason": ("design", np.array([r["reason"] for r in results], dtype=str)),
    }
    for k in _SCALARS:
        ln, u = _ATTRS[k]
        data[k] = ("design", np.array([r[k] for r in results],
                                      dtype=int if k == "n_reached" else float),
                   {"long_name": ln, "units": u})
    data["share_mean"] = (("design", "error", "output"),
                          np.stack([r["share_mean"] for r in results]),
                          {"long_name": "workspace mean of the tolerance-weighted variance "
                                        "share", "units": "1"})
    data["rank_score"] = (("design", "error"), np.stack([r["rank_score"] for r in results]),
                          {"long_name": "max(position, orientation) share score"})
    data["tolerance"] = ("error", sigma, {"long_name": "tolerance sigma of every design",
                                          "units": "mm (length) / rad (angle)"})
    data["error_kind"] = ("error", np.array(m.error_kinds, dtype=str),
                          {"long_name": "length (mm) or angle (rad)"})
    return data


def _verify_best(m: Model, Xv, vkw: dict, client, data: dict, attrs: dict) -> None:
    """Verify the best design at its worst poses Xv by exact FK with errors (Monte Carlo
    draws ``vkw``); add the verify variables to ``data`` and the figures to ``attrs``."""
    (ver,) = list(execution.map_items(verify_design, [Xv], client=client, shared=(m,),
                                      kwargs=vkw))
    data["verify_X"] = (("verify_pose", "task"), Xv,
                        {"long_name": "the best design's worst poses", "units": "mm / rad"})
    data["verify_dp_linear"] = (("verify_draw", "verify_pose"), ver["dp_linear"],
                                {"long_name": "|dp|, linear model", "units": "mm"})
    data["verify_dp_exact"] = (("verify_draw", "verify_pose"), ver["dp_exact"],
                               {"long_name": "|dp|, exact FK with errors", "units": "mm"})
    lin = float(ver["dp_linear"].max(1).mean())
    exa = float(ver["dp_exact"].max(1).mean())
    attrs.update(verify_dp_max_linear=lin, verify_dp_max_exact=exa,
                 verify_rel_diff=abs(exa - lin) / exa if exa > 0 else float("nan"),
                 verify_note="mean over the verify draws of the max over the worst "
                             "poses of |dp| (mm), linear and exact")
