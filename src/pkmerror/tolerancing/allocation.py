"""Tolerance allocation: the cheapest tolerances that hold an accuracy target over the
workspace, optimised on the EMJM and verified on the exact model (docs/tolerancing.md).

The problem. Errors g_i are independent, uniform in +-t_i (or normal, sigma = t_i / 3). At
every pose x of a workspace sample the machine must satisfy

    P(|dp(x)| <= T_p  and  |dtheta(x)| <= T_o) >= c.

The linear model dp = J_p(x) g, dtheta = J_o(x) g gives E|dp|^2 = sum_i a_p,i(x) u_i with
u_i = t_i^2 and a_p,i = |J_p,i|^2 / 3 (uniform; / 9 for normal); same for dtheta. The chance
constraint becomes deterministic by the *rank-one normal bound*: with the risk split
delta = 1 - c into delta/2 per output (Bonferroni; all of it when there is one target),

    kappa^2 sum_i a_o,i(x) u_i <= T_o^2,      kappa = z_{1 - delta_o / 2},

i.e. kappa times the RMS error within the target. For normal errors, dp is Gaussian and
P(|dp|^2 > kappa^2 tr Cov) is largest, for a given trace, when the covariance has rank one
(Szekely & Bakirov 2003, for kappa^2 >= 1.54), where it is exactly delta_o: the form is
provably conservative on the linear model. For uniform errors it is the central-limit value,
which sums of uniforms reach from below; either way every result is checked by Monte Carlo
on the exact nonlinear model at the K worst poses, and the budget of a pose that fails is
tightened and the problem solved again.

The optimisation: minimise sum_i c_i(t_i) over u subject to those linear constraints in u
at every pose and t_ref * bounds. Reciprocal cost w t_ref / t = w t_ref u^(-1/2) and
exponential cost w exp(-sqrt(u) / t_ref) are convex in u: a convex program. scipy's SLSQP
solves it in x = log(t / t_ref) (same optimum, a diffeomorphism; u spans eight decades) on an
active set of poses grown until no pose is violated; cvxpy (Clarabel) solves it in u over all
poses at once. Both give the same optimum; SLSQP is the default because it is faster
(benchmarks/bench_allocate.py prints both).
"""
from __future__ import annotations

import contextlib
import csv
import functools
import math
import numbers
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from pkmerror.errors import ConvergenceError, InputError
from pkmerror.core.model import by_error_name, default_tolerances
from pkmerror.core.numeric import real_array, real_scalar
from pkmerror.core.products import EMJMProducts, column_energies

__all__ = ["allocate_tolerances", "solve_allocation", "reference_tolerances", "quantile_factor",
           "variance_coefficients", "verify_exact", "read_tolerances", "write_tolerances",
           "format_tolerances", "InfeasibleTargetError", "DISTRIBUTIONS", "COSTS"]

DISTRIBUTIONS = ("uniform", "normal")
COSTS = ("reciprocal", "exponential")
OUTPUTS = ("position", "orientation")
SCHEMES = ("optimal", "uniform", "seed_recipe")
#: variance of an error per t^2: uniform in +-t, normal with sigma = t / 3
_VAR_PER_U = {"uniform": 1.0 / 3.0, "normal": 1.0 / 9.0}
#: the exact FK of the Monte Carlo stops at this closure residual (mm): far below any target
_FK_TOL = 1e-9
#: each verification failure multiplies that pose's target budget by this factor
_TIGHTEN = 0.9


class InfeasibleTargetError(InputError):
    """The target cannot be met within the bounds; ``best_position`` (mm) and
    ``best_orientation`` (rad) are the smallest targets the bound form allows with every
    free tolerance at its lower bound (None for an output without a target)."""

    def __init__(self, message, best_position=None, best_orientation=None):
        super().__init__(message)
        self.best_position = best_position
        self.best_orientation = best_orientation


# --------------------------------------------------------------------------- BLAS threads
_BLAS_SYMBOLS = (("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
                 ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
                 ("openblas_set_num_threads", "openblas_get_num_threads"))


@contextlib.contextmanager
def _single_thread_blas():
    """OpenBLAS with one thread inside the block (best effort, Linux). The problems here
    are small (51 unknowns): on a loaded machine OpenBLAS's spinning threads made SLSQP 10
    to 40 times slower (benchmarks/bench_allocate.py)."""
    import ctypes
    restore = []
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()
                            and ln.split()[-1].startswith("/")})
        for p in paths:
            lib = ctypes.CDLL(p)
            for set_name, get_name in _BLAS_SYMBOLS:
                if hasattr(lib, set_name) and hasattr(lib, get_name):
                    old = int(getattr(lib, get_name)())
                    getattr(lib, set_name)(1)
                    restore.append((getattr(lib, set_name), old))
                    break
    except OSError:
        pass
    try:
        yield
    finally:
        for fn, old in restore:
            fn(old)


def _blas1(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kw):
        with _single_thread_blas():
            return fn(*args, **kw)
    return wrapper


# --------------------------------------------------------------------------- inputs
def reference_tolerances(m) -> np.ndarray:
    """t_ref (n,): the model's reference tolerances (``m.tolerances``, model units: its
    file's, else ``model.DEFAULT_TOLERANCES``; those too for an object without any)."""
    ref = getattr(m, "tolerances", None)
    ref = np.asarray(default_tolerances(m.error_kinds) if ref is None else ref,
                     dtype=float).reshape(-1)
    if ref.shape != (m.n_errors,):
        raise InputError(f"model {m.name!r}: expected {m.n_errors} reference tolerances, "
                         f"got {ref.size}")
    bad = np.flatnonzero(~(np.isfinite(ref) & (ref > 0)))
    if bad.size:
        raise InputError(f"model {m.name!r}: the reference tolerance of "
                         f"{m.error_names[bad[0]]!r} is {ref[bad[0]]}; allocation needs every "
                         f"reference > 0 (costs are relative to it)")
    return ref


def quantile_factor(delta: float) -> float:
    """kappa = z_{1 - delta/2}: P(|Z| > kappa) = delta for a standard normal Z (the rank-one
    worst case of P(|v| > kappa RMS(v)) for a Gaussian vector v)."""
    from scipy.special import ndtri      # scipy.stats would cost a second of import
    return float(-ndtri(delta / 2.0))


def variance_coefficients(J, distribution: str = "uniform"):
    """(a_p, a_o), each (N, n): E|dp|^2 = a_p @ u and E|dtheta|^2 = a_o @ u with u = t^2
    (mm^2 or rad^2), for independent errors uniform in +-t or normal with sigma = t/3; J
    the EMJM (N, 6, n) or its column energies (an EMJMProducts, ``pe.emjm_products``)."""
    E = J.energy if isinstance(J, EMJMProducts) else column_energies(J)
    k = _VAR_PER_U[distribution]
    return E[:, 0] * k, E[:, 1] * k


def _positive(value, what: str, unit: str) -> float:
    v = real_scalar(value, f"{what} ({unit})")
    if not math.isfinite(v) or v <= 0:
        raise InputError(f"{what} must be finite and > 0 ({unit}), got {value!r}")
    return v


def _check_confidence(c) -> float:
    v = real_scalar(c, "confidence")
    if not (0.0 < v < 1.0):
        raise InputError(f"confidence must lie strictly between 0 and 1, got {c!r}")
    return v


def _check_int(v, what: str, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < minimum:
        raise InputError(f"{what} must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _read_weights_csv(path: Path) -> dict:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"weights file {str(path)!r} cannot be read: "
                         f"{exc.strerror or exc}") from None
    out = {}
    for lineno, row in enumerate(csv.reader(text.splitlines()), 1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if len(row) < 2:
            raise InputError(f"weights file {str(path)!r} line {lineno}: expected NAME,WEIGHT")
        name, value = row[0].strip(), row[1].strip()
        try:
            out[name] = float(value)
        except ValueError:
            if lineno == 1 or not out:     # a header line such as "error,weight"
                continue
            raise InputError(f"weights file {str(path)!r} line {lineno}: weight {value!r} "
                             f"is not a number") from None
    return out


def _resolve_weights(m, weights) -> np.ndarray:
    names = list(m.error_names)
    w = np.ones(len(names))
    if weights is None:
        return w
    src = "weights"
    if isinstance(weights, (str, Path)):
        src = f"weights file {str(weights)!r}"
        weights = _read_weights_csv(Path(weights))
    if not isinstance(weights, Mapping):
        raise InputError("weights must be a dict name -> weight or the path of a CSV file")
    for i, nm, v in by_error_name(names, weights, f"{src} (model {m.name!r})"):
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise InputError(f"{src}: weight of {nm!r} is not a number: {v!r}") from None
        if not math.isfinite(x) or x < 0:
            raise InputError(f"{src}: weight of {nm!r} must be finite and >= 0, got {v!r}")
        w[i] = x
    return w


def _resolve_fixed(m, fixed) -> dict:
    if fixed is None:
        return {}
    if not isinstance(fixed, Mapping):
        raise InputError("fixed must be a dict error name -> tolerance (mm / rad)")
    index = {nm: i for i, nm in enumerate(m.error_names)}
    out = {}
    for nm, v in fixed.items():
        if nm not in index:
            raise InputError(f"fixed: unknown error name {nm!r} in model {m.name!r}")
        unit = "mm" if m.error_kinds[index[nm]] == "length" else "rad"
        out[index[nm]] = _positive(v, f"fixed tolerance of {nm!r}", unit)
    return out


# --------------------------------------------------------------------------- costs
def _cost_model(cost, w, tref):
    """(per-error cost of multiples r = t / t_ref, its derivative in x = log r)."""
    if callable(cost):
        def values(r):
            c = np.asarray(cost(r * tref, tref, w), dtype=float).reshape(-1)
            if c.shape != r.shape or not np.all(np.isfinite(c)):
                raise InputError("cost callable must return one finite cost per error "
                                 "(cost(t, t_ref, weights) -> array (n,))")
            return c

        def dx(r):
            h = 1e-6          # central differences in log r: the costs are separable
            return (values(r * math.exp(h)) - values(r * math.exp(-h))) / (2 * h)
        return values, dx
    if cost == "reciprocal":
        return (lambda r: w / r), (lambda r: -w / r)
    if cost == "exponential":
        return (lambda r: w * np.exp(-r)), (lambda r: -w * r * np.exp(-r))
    raise InputError(f"unknown cost model {cost!r}; expected one of {COSTS} or a callable "
                     f"cost(t, t_ref, weights)")


# --------------------------------------------------------------------------- solvers
def _solve_scipy(A, rhs, cvals, cdx, free, r_fixed, lo, hi, x0):
    """min sum c(r) over the free multiples r = exp(x), A @ r^2 <= rhs, on a growing active
    set of rows. A (R, n_free) >= 0 (rows: pose constraints scaled to targets of 1)."""
    from scipy.optimize import minimize
    nf = A.shape[1]
    full_r = r_fixed.copy()

    def f(x):
        full_r[free] = np.exp(x)
        return float(cvals(full_r)[free].sum())

    def g(x):
        full_r[free] = np.exp(x)
        return cdx(full_r)[free]

    bounds = [(math.log(lo), math.log(hi))] * nf
    util0 = (A @ np.exp(2 * x0)) / rhs
    active = list(np.argsort(-util0)[:min(20, A.shape[0])])
    x = x0
    nit = 0
    for _ in range(200):
        Aa, ra = A[active], rhs[active]
        res = minimize(f, x, jac=g, method="SLSQP", bounds=bounds,
                       constraints=[{"type": "ineq",
                                     "fun": lambda z: (ra - Aa @ np.exp(2 * z)) / ra,
                                     "jac": lambda z: -(Aa * (2 * np.exp(2 * z))) / ra[:, None]}],
                       options={"maxiter": 1000, "ftol": 1e-13})
        nit += res.nit
        # status 8 (positive directional derivative in the line search) happens at the
        # optimum of these well-posed problems; feasibility is checked below either way
        if res.status not in (0, 8):
            raise ConvergenceError(f"tolerance optimisation (SLSQP) failed: {res.message}")
        x = np.clip(res.x, math.log(lo), math.log(hi))
        util = (A @ np.exp(2 * x)) / rhs
        viol = np.flatnonzero(util > 1 + 1e-9)
        new = [i for i in viol[np.argsort(-util[viol])][:20] if i not in set(active)]
        if not new:
            break
        active += new
    return x, {"iterations": nit, "active_rows": len(active)}


def _solve_cvxpy(A, rhs, cost, w, free, lo, hi, s2):
    import cvxpy as cp
    nf = A.shape[1]
    # v = r^2 = u / t_ref^2 = s2 * y: y is 1 at the best common multiple (conditioning)
    y = cp.Variable(nf)
    wf = w[free]
    if cost == "reciprocal":
        obj = cp.sum(cp.multiply(wf / math.sqrt(s2), cp.power(y, -0.5)))
    elif cost == "exponential":
        obj = cp.sum(cp.multiply(wf, cp.exp(-math.sqrt(s2) * cp.sqrt(y))))
    else:
        raise InputError("solver='cvxpy' takes the built-in cost models only; use "
                         "solver='scipy' for a callable cost")
    # no r_i can exceed sqrt(rhs_k / A_ki) on any row: a box Clarabel handles well
    with np.errstate(divide="ignore"):
        cap = np.min(np.where(A > 0, rhs[:, None] / A, np.inf), axis=0)
    top = np.minimum(hi ** 2, cap) / s2
    prob = cp.Problem(cp.Minimize(obj), [(A * s2 / rhs[:, None]) @ y <= 1,
                                         y >= lo ** 2 / s2, y <= top])
    prob.solve(solver="CLARABEL")
    if y.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        raise ConvergenceError(f"tolerance optimisation (cvxpy/Clarabel) failed: {prob.status}")
    x = 0.5 * np.log(np.clip(y.value * s2, lo ** 2, hi ** 2))
    return x, {"iterations": int(prob.solver_stats.num_iters or 0), "active_rows": A.shape[0]}


def _make_feasible(A, rhs, x, lo):
    """Shrink x so that every row holds (solvers stop within ~1e-9 of the boundary)."""
    for _ in range(5):
        util = float(np.max((A @ np.exp(2 * x)) / rhs))
        if util <= 1.0:
            break
        x = np.maximum(x - 0.5 * math.log(util) - 1e-12, math.log(lo))
    return x


@_blas1
def solve_allocation(B, rhs, t_ref, weights=None, cost="reciprocal", bounds=(0.01, 10.0),
                     solver: str = "scipy", fixed=None):
    """The linear stage alone: the multiples r = t / t_ref (n,) that minimise the total cost
    subject to ``B @ r**2 <= rhs`` (B (R, n) >= 0, rhs (R,) > 0) and ``lo <= r <= hi``.

    ``fixed``: dict index -> multiple held as given. ``cost``: "reciprocal", "exponential"
    or a callable ``cost(t, t_ref, weights)``. ``solver``: "scipy" (SLSQP in log r on an
    active set of rows) or "cvxpy" (Clarabel, in v = r^2, all rows). Returns (r, stats).
    """
    B = np.asarray(B, dtype=float)
    rhs = np.asarray(rhs, dtype=float).reshape(-1)
    tref = np.asarray(t_ref, dtype=float).reshape(-1)
    n = tref.size
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    lo, hi = bounds
    cvals, cdx = _cost_model(cost, w, tref)
    fixed_mask = np.zeros(n, bool)
    r_fixed = np.ones(n)
    for i, v in (fixed or {}).items():
        fixed_mask[i] = True
        r_fixed[i] = v
    # an error that moves no constrained output goes to its upper bound (costs decrease
    # with the tolerance): it leaves the solver, whose box stays well scaled
    # (effect at the upper bound below 1e-12 of every row's budget: zero up to rounding)
    idle = ~fixed_mask & np.all(B * hi ** 2 <= 1e-12 * rhs[:, None], axis=0)
    fixed_mask = fixed_mask | idle
    r_fixed[idle] = hi
    free = np.flatnonzero(~fixed_mask)
    rhs_f = rhs - B[:, fixed_mask] @ (r_fixed[fixed_mask] ** 2)
    Bf = B[:, free]
    if np.any(Bf @ np.full(free.size, lo ** 2) > rhs_f):
        raise InputError("the constraints cannot hold with every free multiple at its lower "
                         "bound")
    if free.size == 0:
        return r_fixed, {"iterations": 0, "active_rows": 0}
    # the best common multiple: feasible, a start for SLSQP and a scale for cvxpy
    tot = Bf.sum(axis=1)
    with np.errstate(divide="ignore"):
        s2 = float(np.min(np.where(tot > 0, rhs_f / tot, np.inf)))
    s2 = min(max(s2, lo ** 2), hi ** 2)
    if solver == "cvxpy":
        x, stats = _solve_cvxpy(Bf, rhs_f, cost, w, free, lo, hi, s2)
    elif solver == "scipy":
        x0 = np.full(free.size, 0.5 * math.log(s2))
        x, stats = _solve_scipy(Bf, rhs_f, cvals, cdx, free, r_fixed, lo, hi, x0)
    else:
        raise InputError(f"unknown solver {solver!r}; expected scipy or cvxpy")
    x = _make_feasible(Bf, rhs_f, x, lo)
    r = r_fixed.copy()
    r[free] = np.exp(x)
    return r, stats


# --------------------------------------------------------------------------- verification
#: significance of the verification test: a pose fails when its count of draws outside the
#: target would happen with probability below this if the pose met the confidence exactly
ALPHA = 0.01


def rejects(fraction, n_draws: int, confidence: float, alpha: float = ALPHA) -> np.ndarray:
    """True where ``n_draws`` Monte Carlo draws with ``fraction`` within target reject
    P(within) >= confidence by the one-sided binomial test at level ``alpha``: k draws
    outside with P(Bin(n_draws, 1 - confidence) >= k) < alpha. (With 4,000 draws at 0.9973
    a pose fails from 20 draws outside, a fraction of 0.995 or less.)"""
    from scipy.special import bdtrc
    k = np.rint((1.0 - np.asarray(fraction, dtype=float)) * n_draws)
    p_tail = np.where(k > 0, bdtrc(np.maximum(k - 1, 0), n_draws, 1.0 - confidence), 1.0)
    return p_tail < alpha


#: the verification Monte Carlo's law of each error g_i, per distribution (Dataset attribute)
DRAW_LAWS = {"uniform": "g_i uniform in [-t_i, +t_i]",
             "normal": "g_i normal, mean 0, sigma t_i / 3"}


def _draws(rng, distribution, k, d, n):
    """Standardised draws xi (k, d, n), g = xi t, in the law of DRAW_LAWS[distribution]."""
    if distribution == "uniform":
        return rng.uniform(-1.0, 1.0, (k, d, n))
    return rng.standard_normal((k, d, n)) / 3.0


def verify_exact(m, X, tolerances, target_position, target_orientation, xi, ik=None,
                 tool=None):
    """Monte Carlo of the exact model at poses X (K, n_task), or at a Configuration of K
    poses, with errors xi * t.

    ``xi`` (K, D, n): standardised draws (uniform in +-1, or normal / 3); ``tolerances`` (n,)
    model units. Every draw is one exact FK of the machine with those errors, driven by the
    nominal actuator values of its pose (from ``ik``, X's Configuration, else X's IK solved
    once). Returns dict: ``fraction`` (K,) within both targets,
    ``fraction_position``, ``fraction_orientation`` (K,), ``dp`` (K, D) |dp| mm, ``dth``
    (K, D) |dtheta| rad, ``unconverged`` (K,) draws whose FK failed (counted as outside).
    dp is the displacement of the tool point (``tool`` (3,), EE axes, mm; default the
    model's, O' without a ``[tool]``), from the exact poses.
    """
    from pkmerror.core import kinematics as kin
    from pkmerror.core import screw
    if not isinstance(X, kin.Configuration):
        X = np.atleast_2d(np.asarray(X, dtype=float))
    K, D, n = xi.shape
    cfg = kin.configuration(m, X, ik, joint_limits=True)
    if cfg.n != K:
        raise InputError(f"xi has draws for {K} poses, the configurations are {cfg.n}")
    start = cfg.repeat(D)
    G = (xi * np.asarray(tolerances, dtype=float)).reshape(K * D, n)
    fk = kin.solve_fk(m, start.q[:, list(m.actuated)], G, start=start, tol=_FK_TOL,
                      raise_on_fail=False)
    from pkmerror.core.toolpoint import tool_point
    dX = screw.pose_difference(fk.T_ee, start.T_ee)
    r = tool_point(m, tool)                 # the tool point's displacement, exact poses
    Tn, Ta = start.T_ee, fk.T_ee
    dX[:, :3] += (Ta[:, :3, :3] - Tn[:, :3, :3]) @ r
    dp = np.linalg.norm(dX[:, :3], axis=-1).reshape(K, D)
    dth = np.linalg.norm(dX[:, 3:], axis=-1).reshape(K, D)
    ok = fk.converged.reshape(K, D)
    dp[~ok] = np.inf
    dth[~ok] = np.inf
    in_p = dp <= target_position if target_position is not None else np.ones_like(ok)
    in_o = dth <= target_orientation if target_orientation is not None else np.ones_like(ok)
    return {"fraction": np.mean(in_p & in_o, axis=1), "fraction_position": np.mean(in_p, axis=1),
            "fraction_orientation": np.mean(in_o, axis=1), "dp": dp, "dth": dth,
            "unconverged": np.sum(~ok, axis=1)}


# --------------------------------------------------------------------------- the analysis
class _PoseSet:
    """The sample's poses X (N, n_task) and their configurations, each pose's IK solved at
    most once: all of them given (the reach test's), else each on the first verification
    that needs it (a J given by the caller came without them)."""

    def __init__(self, m, X, cfg=None):
        self.m, self.X = m, X
        self.T = np.full((len(X), 4, 4), np.nan) if cfg is None else cfg.T_ee
        self.q = np.full((len(X), m.n_joints), np.nan) if cfg is None else cfg.q
        self.res = np.full(len(X), np.nan) if cfg is None else cfg.residual
        self.solved = np.full(len(X), cfg is not None)

    def at(self, idx):
        """The Configuration of poses ``idx`` (an index array)."""
        from pkmerror.core import kinematics as kin
        idx = np.asarray(idx, dtype=int)
        todo = np.unique(idx[~self.solved[idx]])
        if todo.size:
            c = kin.configuration(self.m, self.X[todo], joint_limits=True)
            self.T[todo], self.q[todo], self.res[todo] = c.T_ee, c.q, c.residual
            self.solved[todo] = True
        return kin.Configuration(self.X[idx], self.T[idx], self.q[idx], self.res[idx],
                                 self.m.actuated)


class _Allocation:
    """The allocation on one workspace sample: rows = (pose, output) constraints
    kappa^2 a . u <= (gamma T)^2, scaled to the free multiples r = t / t_ref."""

    def __init__(self, ap, ao, tref, Tp, To, kp, ko, risk=float("nan")):
        self.ap, self.ao, self.kp, self.ko, self.risk = ap, ao, kp, ko, risk
        self.rows, self.out, self.pose = [], [], []
        for o, (a, T, k) in enumerate(((ap, Tp, kp), (ao, To, ko))):
            if T is None:
                continue
            self.rows.append(a * tref ** 2 * (k / T) ** 2)
            self.out.append(np.full(a.shape[0], o))
            self.pose.append(np.arange(a.shape[0]))
        self.B = np.concatenate(self.rows)          # (R, n): B @ r^2 <= gamma^2
        self.out = np.concatenate(self.out)
        self.pose = np.concatenate(self.pose)
        self.N = ap.shape[0]
        self.gamma = np.ones(self.N)                 # per-pose tightening of the targets

    def utilization(self, r):
        """(N,) max over outputs of (kappa RMS / target): <= 1 where the bound holds."""
        q = np.sqrt(np.maximum(self.B @ (r ** 2), 0.0))
        u = np.zeros(self.N)
        np.maximum.at(u, self.pose, q)
        return u

    def per_output(self, r):
        """(N, 2) kappa RMS / target per output (NaN without a target)."""
        q = np.full((self.N, 2), np.nan)
        q[self.pose, self.out] = np.sqrt(np.maximum(self.B @ (r ** 2), 0.0))
        return q


def _worst(util, k):
    # the optimum has many poses exactly active: rounding first breaks those ties by the
    # sample index, not by rounding noise of the solver (the same poses on every machine)
    return np.argsort(-np.round(util, 6), kind="stable")[:k]


def _scale_design(prob, shape, fixed_mask, r_fixed, lo, hi, gamma):
    """Largest s with r = clip(s * shape, lo, hi) (fixed entries kept) meeting every row
    with the per-pose budgets gamma; None if even the smallest s fails."""
    def r_of(s):
        r = np.where(fixed_mask, r_fixed, np.clip(s * shape, lo, hi))
        return r

    def ok(s):
        return np.all(prob.B @ (r_of(s) ** 2) <= gamma[prob.pose] ** 2 * (1 + 1e-12))

    s_lo = lo / shape[~fixed_mask].max() if (~fixed_mask).any() else 1.0
    if not ok(s_lo):
        return None, None
    s_hi = hi / shape[~fixed_mask].min() if (~fixed_mask).any() else 1.0
    if ok(s_hi):
        return s_hi, r_of(s_hi)
    a, b = math.log(s_lo), math.log(s_hi)
    for _ in range(80):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if ok(math.exp(mid)) else (a, mid)
    s = math.exp(a)
    return s, r_of(s)


def _infeasible_message(m, prob, r_lo, Tp, To, confidence, lo):
    q = prob.per_output(r_lo)
    bp = None if Tp is None else float(np.nanmax(q[:, 0]) * Tp)
    bo = None if To is None else float(np.nanmax(q[:, 1]) * To)
    parts = []
    if bp is not None and bp > Tp:
        i = int(np.nanargmax(q[:, 0]))
        parts.append(f"target_position {Tp:g} mm is too tight: the best achievable is "
                     f"{bp:.4g} mm (worst pose {i})")
    if bo is not None and bo > To:
        i = int(np.nanargmax(q[:, 1]))
        parts.append(f"target_orientation {To:g} rad ({math.degrees(To):.4g} deg) is too "
                     f"tight: the best achievable is "
                     f"{bo:.4g} rad = {math.degrees(bo):.4g} deg (worst pose {i})")
    if not parts:   # fixed tolerances plus the tightening together
        parts.append(f"the targets cannot be met (best achievable {bp} mm, {bo} rad)")
    msg = ("; ".join(parts) + f", at confidence {confidence:g} with every free tolerance at "
           f"its lower bound ({lo:g} x reference) and fixed ones at their values in {m.name!r}")
    return InfeasibleTargetError(msg, bp, bo)


@_blas1
def allocate_tolerances(m, target_position=0.05, target_orientation=None, confidence=0.9973,
                        distribution="uniform", cost="reciprocal", weights=None,
                        bounds=(0.01, 10.0), fixed=None, n_samples=1024, seed=0, *,
                        X=None, J=None, k_worst: int = 5, n_verify: int = 4000,
                        solver: str = "auto", max_rounds: int = 6, seed_top: int = 10,
                        progress: Callable | None = None, tool=None):
    """Cost-optimal tolerances meeting an accuracy target over the workspace.

    Parameters
    ----------
    m : Model
    target_position : float or None
        T_p, mm: at every pose P(|dp| <= T_p and |dtheta| <= T_o) >= ``confidence``.
    target_orientation : float or None
        T_o, rad; None: no orientation requirement. At least one target is required.
    confidence : float in (0, 1)
    distribution : "uniform" (+-t_i) or "normal" (sigma_i = t_i / 3)
    cost : "reciprocal" (w t_ref / t), "exponential" (w exp(-t / t_ref)) or a callable
        ``cost(t, t_ref, weights) -> (n,)`` of per-error costs, separable and convex in t^2.
    weights : dict name -> w_i, or the path of a CSV file of NAME,WEIGHT lines (default 1).
    bounds : (lo, hi), multiples of t_ref that bound every free tolerance.
    fixed : dict name -> tolerance (mm / rad) held as given.
    n_samples, seed : the Sobol workspace sample (``workspace.sample``) when X is not given.
    X, J : a given pose sample (N, n_task) and optionally its EMJM (N, 6, n).
    k_worst, n_verify : exact Monte Carlo at the k_worst poses of highest predicted
        utilisation, n_verify draws each; the same for the uniform and seed-recipe designs.
    solver : "auto" (= "scipy", measured faster), "scipy" or "cvxpy".
    max_rounds : verification rounds. A pose fails when its draws reject P(within) >=
        confidence by the one-sided binomial test at 1 % (:func:`rejects`); its targets then
        shrink by 0.9 and the problem is solved again.
    seed_top : number of vital errors (variance-share ranking at t_ref) cut to a tenth in
        the seed recipe; at most a fifth of the errors.
    tool : (3,) the point (EE axes, mm) whose |dp| the target bounds; default the model's
        ``[tool]``, else O'. Sampled poses that are not reachable (loops, ``[limits]``) are
        left out and counted (``unreachable_poses``).

    Returns
    -------
    xarray.Dataset: per error (``error``; coordinates ``kind``, ``unit``) ``tolerance``
    (mm / rad), ``tolerance_display`` (mm / deg), ``tolerance_ref``, ``multiple`` = t/t_ref,
    ``weight``, ``cost``, ``fixed``, ``at_bound``, ``variance_share`` (error, output) at the
    worst pose, ``uniform_tolerance``, ``seed_recipe_tolerance``, ``seed_vital``; scalars
    ``total_cost``, ``uniform_cost``, ``seed_recipe_cost``, ``uniform_scale``,
    ``seed_recipe_scale``; per scheme (optimal, uniform, seed_recipe) and rank of the
    worst poses ``worst_index``, ``worst_X``, ``predicted_utilization``,
    ``verified_fraction`` (+ ``_position`` / ``_orientation``), ``verified_max_dp`` /
    ``verified_max_dth``; the draws at each scheme's worst pose ``mc_dp`` (mm), ``mc_dth``
    (rad) (scheme, draw). Raises :class:`InfeasibleTargetError` (an InputError) when the
    target cannot be met within the bounds, naming the best achievable values.
    """
    t_start = time.perf_counter()
    say = progress or (lambda msg, frac: None)
    spec = _allocation_spec(m, target_position, target_orientation, confidence, distribution,
                            cost, weights, bounds, fixed, solver, k_worst, n_verify,
                            max_rounds, seed_top, seed, tool)
    say("workspace sample and EMJM", 0.02)
    X, J, poses = _sample_and_emjm(m, spec, X, J, n_samples, seed)
    prob = _allocation_problem(m, spec, J)
    xi = _draws(np.random.default_rng(seed), spec.distribution, spec.k_worst, spec.n_verify,
                m.n_errors)
    opt = _optimal_design(m, spec, prob, poses, xi, say)
    n = m.n_errors
    uni = _scaled_design(m, spec, prob, poses, xi, np.ones(n), "uniform", 0.7, say)
    vital = _seed_vital(m, spec, X, J)
    seed_r = _scaled_design(m, spec, prob, poses, xi, np.where(vital, 0.1, 1.0), "seed recipe",
                            0.85, say)
    say("assembling the dataset", 0.97)
    designs = {"optimal": opt, "uniform": uni, "seed_recipe": seed_r}
    return _allocation_dataset(m, spec, prob, X, designs, vital, time.perf_counter() - t_start)


@dataclass
class _Spec:
    """The checked options of one allocation (targets mm / rad; t_ref model units)."""
    Tp: float | None
    To: float | None
    confidence: float
    distribution: str
    cost: object
    w: np.ndarray
    tref: np.ndarray
    lo: float
    hi: float
    fixed_idx: dict
    fixed_mask: np.ndarray
    r_fixed: np.ndarray
    cvals: Callable
    use_cvxpy: bool
    k_worst: int
    n_verify: int
    max_rounds: int
    seed_top: int
    seed: int
    tool: np.ndarray                 # the tool point (EE axes, mm)
    at_tool: dict                    # verify_exact's tool argument ({}: the model's own)
    unreachable: int = 0             # sampled poses left out (not reachable)
    sampled: bool = True             # X was sampled here, not given


def _allocation_spec(m, target_position, target_orientation, confidence, distribution, cost,
                     weights, bounds, fixed, solver, k_worst, n_verify, max_rounds, seed_top,
                     seed, tool=None) -> _Spec:
    """Every option checked before any kinematics (InputError naming the option)."""
    if target_position is None and target_orientation is None:
        raise InputError("give target_position (mm) or target_orientation (rad), or both")
    Tp = None if target_position is None else _positive(target_position, "target_position", "mm")
    To = None if target_orientation is None else _positive(target_orientation,
                                                           "target_orientation", "rad")
    c = _check_confidence(confidence)
    if distribution not in DISTRIBUTIONS:
        raise InputError(f"unknown distribution {distribution!r}; expected one of {DISTRIBUTIONS}")
    if solver not in ("auto", "scipy", "cvxpy"):
        raise InputError(f"unknown solver {solver!r}; expected auto, scipy or cvxpy")
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise InputError(f"bounds must be two numbers (lo, hi), got {bounds!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise InputError(f"bounds must satisfy 0 < lo <= hi (multiples of the reference "
                         f"tolerances), got {bounds!r}")
    k_worst = _check_int(k_worst, "k_worst", 1)
    n_verify = _check_int(n_verify, "n_verify", 1)
    max_rounds = _check_int(max_rounds, "max_rounds", 1)
    tref = reference_tolerances(m)
    w = _resolve_weights(m, weights)
    fixed_idx = _resolve_fixed(m, fixed)
    cvals, _ = _cost_model(cost, w, tref)
    fixed_mask, r_fixed = np.zeros(m.n_errors, bool), np.ones(m.n_errors)
    for i, v in fixed_idx.items():
        fixed_mask[i], r_fixed[i] = True, v / tref[i]
    if solver == "cvxpy" and callable(cost):
        raise InputError("solver='cvxpy' takes the built-in cost models only; use "
                         "solver='scipy' for a callable cost")
    from pkmerror.core.toolpoint import tool_point
    r_tool = tool_point(m, tool)
    return _Spec(Tp, To, c, distribution, cost, w, tref, lo, hi, fixed_idx, fixed_mask,
                 r_fixed, cvals, solver == "cvxpy", k_worst, n_verify, max_rounds, seed_top,
                 seed, r_tool, {} if tool is None else {"tool": r_tool})


def _sample_and_emjm(m, spec: _Spec, X, J, n_samples, seed):
    """The pose sample (N, n_task) and its EMJM at the tool point (N, 6, n): given, or Sobol
    and computed (unreachable poses left out and counted in ``spec.unreachable``)."""
    from pkmerror.core import toolpoint
    from pkmerror.analysis import workspace
    from pkmerror.analysis.reach import reach
    if J is not None and X is None:
        raise InputError("J needs the poses X it was computed at (the exact Monte Carlo "
                         "runs at them)")
    spec.sampled = X is None
    if X is None:
        X = workspace.sample(m, _check_int(n_samples, "n_samples", 1), "sobol", seed)
    X = np.atleast_2d(real_array(X, "X"))
    cfg = None
    if J is None:          # a given J was computed at reachable poses: keep them all
        cfg, ok, _ = reach(m, X)           # each pose's IK, solved once
        X, spec.unreachable = X[ok], int((~ok).sum())
        if len(X) == 0:
            raise InputError(f"no pose of the sample of {m.name!r} is reachable (workspace, "
                             f"loops, joint limits)")
        J = toolpoint.emjm_at(m, X, ik=cfg, tool=spec.tool)
    J = np.asarray(J, dtype=float)
    if J.shape != (X.shape[0], 6, m.n_errors):
        raise InputError(f"J must have shape ({X.shape[0]}, 6, {m.n_errors}), got {J.shape}")
    return X, J, _PoseSet(m, X, cfg)


def _allocation_problem(m, spec: _Spec, J) -> _Allocation:
    """The deterministic rows kappa^2 a . u <= T^2 (risk split over two targets), refused
    with the best achievable targets when the lower bounds cannot meet them."""
    ap, ao = variance_coefficients(J, spec.distribution)
    delta = 1.0 - spec.confidence
    risk = delta / 2 if spec.Tp is not None and spec.To is not None else delta
    kp = quantile_factor(risk) if spec.Tp is not None else float("nan")
    ko = quantile_factor(risk) if spec.To is not None else float("nan")
    prob = _Allocation(ap, ao, spec.tref, spec.Tp, spec.To, kp, ko, risk)
    if np.any(prob.utilization(_r_lo(spec)) > 1.0):
        raise _infeasible_message(m, prob, _r_lo(spec), spec.Tp, spec.To, spec.confidence,
                                  spec.lo)
    return prob


def _r_lo(spec: _Spec) -> np.ndarray:
    """Every free multiple at its lower bound, the fixed ones at their values."""
    return np.where(spec.fixed_mask, spec.r_fixed, spec.lo)


def _optimal_design(m, spec: _Spec, prob: _Allocation, poses: _PoseSet, xi, say) -> dict:
    """The cost optimum, verified by the exact Monte Carlo at its worst poses; poses that
    fail are tightened by _TIGHTEN and the problem solved again (max_rounds)."""
    solve_time, rounds, stats, c = 0.0, 0, {}, spec.confidence
    while True:
        rounds += 1
        say(f"optimising (round {rounds})", 0.1 + 0.1 * rounds)
        g2 = prob.gamma[prob.pose] ** 2
        if np.any(prob.B @ (_r_lo(spec) ** 2) > g2):
            raise _infeasible_message(m, prob, _r_lo(spec), spec.Tp, spec.To, c, spec.lo)
        t0 = time.perf_counter()
        r, stats = solve_allocation.__wrapped__(
            prob.B, g2, spec.tref, spec.w, spec.cost, (spec.lo, spec.hi),
            "cvxpy" if spec.use_cvxpy else "scipy", {i: spec.r_fixed[i] for i in spec.fixed_idx})
        solve_time += time.perf_counter() - t0
        worst = _worst(prob.utilization(r) / prob.gamma, spec.k_worst)
        say(f"exact Monte Carlo at {len(worst)} poses (round {rounds})", 0.3 + 0.1 * rounds)
        ver = verify_exact(m, poses.X[worst], r * spec.tref, spec.Tp, spec.To,
                           xi[:len(worst)], ik=poses.at(worst), **spec.at_tool)
        failed = worst[rejects(ver["fraction"], spec.n_verify, c)]
        if failed.size == 0:
            break
        if rounds >= spec.max_rounds:
            low = ver["fraction"][rejects(ver["fraction"], spec.n_verify, c)]
            raise ConvergenceError(
                f"tolerance allocation: the exact Monte Carlo still fails at pose(s) "
                f"{failed.tolist()} after {rounds} rounds of tightening (fractions "
                f"{np.round(low, 4).tolist()}, significantly below {c:g})")
        prob.gamma[failed] *= _TIGHTEN
    return {"r": r, "ver": ver, "worst": worst, "util": prob.utilization(r), "rounds": rounds,
            "gamma": prob.gamma.copy(), "solve_time": solve_time, "stats": stats,
            "passed": True}


def _scaled_design(m, spec: _Spec, prob: _Allocation, poses: _PoseSet, xi, shape, label,
                   frac0, say):
    """A comparison design: the largest common scaling of ``shape`` t_ref within the
    bounds, verified the same way (its own per-pose tightening); None if infeasible."""
    gamma, rounds = np.ones(prob.N), 0
    while True:
        rounds += 1
        say(f"{label}: scaling and exact Monte Carlo", frac0)
        s, rr = _scale_design(prob, shape, spec.fixed_mask, spec.r_fixed, spec.lo, spec.hi,
                              gamma)
        if s is None:
            return None
        u = prob.utilization(rr)
        wst = _worst(u, spec.k_worst)
        v = verify_exact(m, poses.X[wst], rr * spec.tref, spec.Tp, spec.To, xi[:len(wst)],
                         ik=poses.at(wst), **spec.at_tool)
        bad = wst[rejects(v["fraction"], spec.n_verify, spec.confidence)]
        if bad.size == 0 or rounds >= spec.max_rounds:
            return {"scale": s, "r": rr, "worst": wst, "util": u, "ver": v,
                    "rounds": rounds, "passed": bad.size == 0}
        gamma[bad] *= _TIGHTEN


def _seed_vital(m, spec: _Spec, X, J) -> np.ndarray:
    """(n,) bool: the seed recipe's vital errors, the top of the variance-share ranking at
    t_ref (seed_top of them; at most a fifth of the errors on smaller models)."""
    from pkmerror.analysis.sensitivity import sensitivity
    if spec.seed_top <= 0:
        return np.zeros(m.n_errors, bool)
    top = min(spec.seed_top, max(1, m.n_errors // 5))
    lab = sensitivity(m, "variance", X=X, J=J, top=top, tolerances=spec.tref,
                      on_degenerate="drop")["label"].values
    return lab == "vital"


def _allocation_dataset(m, spec: _Spec, prob: _Allocation, X, designs, vital, seconds):
    """The allocation as a Dataset (variables: allocate_tolerances' docstring)."""
    import xarray as xr
    data = {**_error_vars(m, spec, prob, designs, vital), **_scheme_vars(m, spec, X, designs),
            "X": (("pose", "task"), X, {"long_name": "workspace sample", "units": "mm / rad"}),
            "tightening": ("pose", designs["optimal"]["gamma"], {
                "long_name": "per-pose target factor after the verification rounds",
                "units": "1"})}
    kinds = list(m.error_kinds)
    coords = {"error": list(m.error_names), "kind": ("error", kinds),
              "unit": ("error", ["deg" if k == "angle" else "mm" for k in kinds]),
              "output": list(OUTPUTS), "scheme": list(SCHEMES),
              "rank": np.arange(len(designs["optimal"]["worst"])), "task": list(m.task_names)}
    return xr.Dataset(data, coords=coords,
                      attrs=_allocation_attrs(m, spec, prob, X, designs, seconds))


def _error_vars(m, spec: _Spec, prob: _Allocation, designs, vital) -> dict:
    """The per-error variables and the designs' scalar costs and scales."""
    opt, uni, seed_r = designs["optimal"], designs["uniform"], designs["seed_recipe"]
    r_opt, tref, n, lo, hi = opt["r"], spec.tref, m.n_errors, spec.lo, spec.hi
    share = np.zeros((n, 2))
    for o, a in enumerate((prob.ap, prob.ao)):       # at the optimum's worst pose
        q = a[opt["worst"][0]] * (r_opt * tref) ** 2
        share[:, o] = q / q.sum() if q.sum() > 0 else np.nan
    at_bound = np.array([("fixed" if spec.fixed_mask[i] else
                          "lower" if r_opt[i] <= lo * (1 + 1e-6) else
                          "upper" if r_opt[i] >= hi * (1 - 1e-6) else "") for i in range(n)])
    t = r_opt * tref
    disp = np.where(np.array(m.error_kinds) == "angle", np.degrees(t), t)
    eu = "mm (length) / rad (angle)"
    cost_of = lambda d: float(spec.cvals(d["r"]).sum()) if d else float("nan")
    t_of = lambda d: d["r"] * tref if d else np.full(n, np.nan)
    return {
        "tolerance": ("error", t, {"long_name": "allocated tolerance (+-)", "units": eu}),
        "tolerance_display": ("error", disp, {"long_name": "allocated tolerance (+-)",
                                              "units": "mm (length) / deg (angle)"}),
        "tolerance_ref": ("error", tref, {"long_name": "reference tolerance t_ref",
                                          "units": eu}),
        "multiple": ("error", r_opt, {"long_name": "tolerance / t_ref", "units": "1"}),
        "weight": ("error", spec.w, {"long_name": "cost weight w_i", "units": "1"}),
        "cost": ("error", spec.cvals(r_opt), {"long_name": "cost of the tolerance",
                                              "units": "1"}),
        "fixed": ("error", spec.fixed_mask, {"long_name": "held at a given value"}),
        "at_bound": ("error", at_bound, {"long_name": "lower, upper, fixed or '' (interior)"}),
        "variance_share": (("error", "output"), share,
                           {"long_name": "share of E|dp|^2 / E|dtheta|^2 at the worst pose",
                            "units": "1"}),
        "uniform_tolerance": ("error", t_of(uni), {"long_name": "uniform design", "units": eu}),
        "seed_recipe_tolerance": ("error", t_of(seed_r), {"long_name": "seed recipe design",
                                                          "units": eu}),
        "seed_vital": ("error", vital, {"long_name": "vital in the variance-share ranking "
                                                     "at t_ref (cut to a tenth in the recipe)"}),
        "total_cost": ((), float(spec.cvals(r_opt).sum()),
                       {"long_name": "total cost of the optimal design"}),
        "uniform_cost": ((), cost_of(uni), {"long_name": "cost of the best common scaling of "
                                                         "t_ref (NaN: infeasible within the "
                                                         "bounds)"}),
        "seed_recipe_cost": ((), cost_of(seed_r), {"long_name": "cost of t_ref with the vital "
                                                                "errors at a tenth, best "
                                                                "common scaling"}),
        "uniform_scale": ((), uni["scale"] if uni else np.nan, {"units": "1"}),
        "seed_recipe_scale": ((), seed_r["scale"] if seed_r else np.nan, {"units": "1"}),
    }


def _scheme_vars(m, spec: _Spec, X, designs) -> dict:
    """Per scheme (optimal, uniform, seed_recipe) and rank of its worst poses: where they
    are, the predicted utilisation and the exact Monte Carlo's verdict; its draws at the
    worst pose."""
    K = len(designs["optimal"]["worst"])

    def per_scheme(fn, fill, dtype=float):
        a = np.full((3, K), fill, dtype=dtype)
        for s, key in enumerate(SCHEMES):
            if designs[key] is not None:
                v = np.asarray(fn(designs[key]))
                a[s, :v.size] = v
        return a

    worst_idx = per_scheme(lambda d: d["worst"], -1, int)
    wX = np.full((3, K, X.shape[1]), np.nan)
    mc_dp, mc_dth = np.full((3, spec.n_verify), np.nan), np.full((3, spec.n_verify), np.nan)
    for s, key in enumerate(SCHEMES):
        ok = worst_idx[s] >= 0
        wX[s, ok] = X[worst_idx[s, ok]]
        if designs[key] is not None:
            mc_dp[s], mc_dth[s] = designs[key]["ver"]["dp"][0], designs[key]["ver"]["dth"][0]
    sk, ver = ("scheme", "rank"), lambda q: per_scheme(lambda d: d["ver"][q], np.nan)
    return {
        "worst_index": (sk, worst_idx, {"long_name": "index of the worst poses in the sample "
                                                     "(highest predicted utilisation first)"}),
        "worst_X": (("scheme", "rank", "task"), wX, {"long_name": "worst poses",
                                                     "units": "mm / rad"}),
        "predicted_utilization": (sk, per_scheme(lambda d: d["util"][d["worst"]], np.nan),
                                  {"long_name": "kappa RMS / target (linear model)",
                                   "units": "1"}),
        "verified_fraction": (sk, ver("fraction"),
                              {"long_name": "exact Monte Carlo fraction within both targets",
                               "units": "1"}),
        "verified_fraction_position": (sk, ver("fraction_position"), {"units": "1"}),
        "verified_fraction_orientation": (sk, ver("fraction_orientation"), {"units": "1"}),
        "verified_max_dp": (sk, per_scheme(lambda d: d["ver"]["dp"].max(axis=1), np.nan),
                            {"long_name": "largest exact |dp| over the draws", "units": "mm"}),
        "verified_max_dth": (sk, per_scheme(lambda d: d["ver"]["dth"].max(axis=1), np.nan),
                             {"long_name": "largest exact |dtheta| over the draws",
                              "units": "rad"}),
        "mc_dp": (("scheme", "draw"), mc_dp, {"long_name": "exact |dp| at the worst pose",
                                              "units": "mm"}),
        "mc_dth": (("scheme", "draw"), mc_dth, {"long_name": "exact |dtheta| at the worst pose",
                                                "units": "rad"}),
    }


def _tool_text(m, spec: _Spec) -> str:
    """The point the targets bound, as the reports state it."""
    from pkmerror.core import toolpoint
    return toolpoint.text(m, spec.at_tool.get("tool"))


def _allocation_attrs(m, spec: _Spec, prob: _Allocation, X, designs, seconds) -> dict:
    """The options, the method and the run's statistics, as Dataset attributes."""
    opt, uni, seed_r = designs["optimal"], designs["uniform"], designs["seed_recipe"]
    cost = spec.cost
    return {
        "model": str(m.name),
        "tool_point": _tool_text(m, spec),
        "unreachable_poses": spec.unreachable,
        "poses": "Sobol poses of W" if spec.sampled else "given poses",
        "target_position_mm": spec.Tp if spec.Tp is not None else "none",
        "target_orientation_rad": spec.To if spec.To is not None else "none",
        "confidence": spec.confidence, "distribution": spec.distribution,
        "verification_law": DRAW_LAWS[spec.distribution],
        "cost": cost if isinstance(cost, str) else getattr(cost, "__name__", "callable"),
        "bounds": [spec.lo, spec.hi], "n_samples": int(X.shape[0]), "seed": int(spec.seed),
        "k_worst": spec.k_worst, "n_verify": spec.n_verify,
        "kappa_position": prob.kp, "kappa_orientation": prob.ko, "risk_per_output": prob.risk,
        "solver": ("cvxpy/Clarabel" if spec.use_cvxpy
                   else "scipy/SLSQP (log tolerances, active set)"),
        "solver_seconds": opt["solve_time"],
        "solver_iterations": int(opt["stats"].get("iterations", 0)),
        "active_rows": int(opt["stats"].get("active_rows", 0)),
        "rounds": opt["rounds"],
        "uniform_rounds": uni["rounds"] if uni else 0,
        "seed_recipe_rounds": seed_r["rounds"] if seed_r else 0,
        "uniform_verified": int(bool(uni and uni["passed"])),
        "seed_recipe_verified": int(bool(seed_r and seed_r["passed"])),
        "seconds": seconds,
        "method": "min sum c_i(t_i) s.t. kappa^2 a(x).u <= T^2 at every pose (u = t^2, "
                  "kappa = z_{1-risk/2}, risk = (1-c)/2 per output with two targets), then "
                  "exact Monte Carlo at the worst poses; failing poses tightened by 0.9",
    }


# --------------------------------------------------------------------------- TOML file
def format_tolerances(m, tolerances, header: str = "") -> str:
    """The text of a tolerances file: ``[tolerances]`` with one ``"NAME" = value`` line an
    error, in mm for length errors and deg for angle errors (the unit in a comment).
    ``tolerances``: dict name -> value or an array (n,), model units (mm / rad)."""
    if isinstance(tolerances, Mapping):
        items = [(nm, float(v)) for nm, v in tolerances.items()]
    else:
        vals = np.asarray(tolerances, dtype=float).reshape(-1)
        items = list(zip(m.error_names, vals))
    kind = dict(zip(m.error_names, m.error_kinds))
    lines = [f"# {ln}" for ln in header.splitlines()] if header else []
    lines += ["# Tolerances (+-) of the geometric errors of model "
              f"{m.name!r}: mm for length errors, deg for angle errors.",
              "[tolerances]"]
    for nm, v in items:
        if nm not in kind:
            raise InputError(f"tolerances: unknown error name {nm!r} in model {m.name!r}")
        deg = kind[nm] == "angle"
        # 12 significant digits: exact enough, and 10 x 0.1 deg reads 1, not 0.9999999999
        lines.append(f'"{nm}" = {float(math.degrees(v) if deg else v):.12g}  '
                     f'# {"deg" if deg else "mm"}')
    return "\n".join(lines) + "\n"


def write_tolerances(m, tolerances, path, header: str = "") -> Path:
    """Write :func:`format_tolerances` to ``path`` (the caller chooses where: the CLI goes
    through :mod:`pkmerror.outputs`)."""
    path = Path(path)
    path.write_text(format_tolerances(m, tolerances, header))
    return path


def read_tolerances(m, path) -> dict:
    """A tolerances file -> dict name -> tolerance in model units (mm / rad).

    The file holds a ``[tolerances]`` table of ``"NAME" = value``, mm for length errors and
    deg for angle errors (as :func:`write_tolerances` writes). Unknown names, non-numbers,
    negative or non-finite values raise InputError naming the file and the entry.
    """
    import tomllib
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"tolerances file {str(path)!r} cannot be read: "
                         f"{exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"tolerances file {str(path)!r} is not valid TOML: {exc}") from None
    table = raw.get("tolerances")
    if not isinstance(table, dict):
        raise InputError(f"tolerances file {str(path)!r} has no [tolerances] table")
    kind = dict(zip(m.error_names, m.error_kinds))
    out = {}
    for nm, v in table.items():
        if nm not in kind:
            raise InputError(f"tolerances file {str(path)!r}: unknown error name {nm!r} in "
                             f"model {m.name!r}")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"tolerances file {str(path)!r}: {nm!r} = {v!r} is not a number")
        x = float(v)
        if not math.isfinite(x) or x < 0:
            raise InputError(f"tolerances file {str(path)!r}: {nm!r} must be finite and "
                             f">= 0, got {v!r}")
        out[nm] = math.radians(x) if kind[nm] == "angle" else x
    return out
