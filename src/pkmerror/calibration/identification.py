"""Kinematic calibration of closed-loop PKMs: identification on the exact model,
base parameters (identifiability), measurement planning.

The forward model is the exact FK with errors (:func:`pkmerror.core.kinematics.solve_fk`); the
identification Jacobian is the pose-error Jacobian of that FK, with columns for the
registration of the instrument frame and for the offsets of the targets added.

Parameters ``theta = (g_s, xi, d)``:

- ``g_s``: the identified geometric errors (model units, mm / rad), prior N(0, tol^2);
- ``xi = (rho, phi)``: a left increment of the registration T_reg (instrument <- base),
  ``y -> exp(phi) y + rho`` in instrument axes (mm, rad); flat prior; only with
  ``frame="unknown"``;
- ``d``: offsets (mm, EE axes) of the k targets, prior N(0, point_sigma^2); only with
  ``identify_points=True``.

Measurement of pose i (commands q_i, exact EE pose T_i = FK(q_i, g)):

- full pose: T_meas ~ T_reg T_i; residual (p_meas - p_pred, log(R_meas R_pred^T));
- targets: P_ij ~ T_reg T_i (c_j + d_j); residual P_meas - P_pred.

Rows are whitened by the noise sigma, columns scaled by the prior std, and each step is a
MAP (Tikhonov) Gauss-Newton step with Levenberg-Marquardt damping when the cost rises.
The Jacobian is recomputed at every iterate by central differences of the exact FK with
errors, batched (2 n FK solves a pose, warm-started from the current configuration); with
``jacobian="nominal"`` the EMJM at the nominal machine is used throughout instead (the
residual stays exact, so the iteration converges to the same answer, only more slowly for
large errors; ``benchmarks/bench_calibration.py`` measures both).

The base-parameter analysis (:attr:`Calibration.identifiability`) is done on the
first-order model: the EMJM of the nominal machine at the measured poses (exact zeros for
the errors without first-order effect), scaled and whitened as above, with the
registration / target columns at the solution. QR with column pivoting gives the rank and a
basis of independent columns; a zero column is ``unidentifiable``; an error whose unit
vector lies in the row space of the Jacobian is ``identifiable``; any other is ``combined``
and the combinations it enters are named.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pkmerror.core import errormodel, kinematics as kin, screw
# the constants and helpers below stay importable from this module, their public home
from pkmerror.calibration.base import (DEFAULT_SIGMA, HUBER_C, OUTLIER_Z, RANGE_MARGIN, RANK_RTOL,
                               actuator_range, check_inputs, kabsch, prior_stds)
from pkmerror.calibration.validation import position_stats, validate
from pkmerror.errors import ConvergenceError, InputError

__all__ = ["calibrate", "Calibration", "load_calibration", "plan_measurements",
           "simulate_measurements", "information_criterion", "task_coordinates",
           "base_parameters", "parse_measurements", "format_measurements", "actuator_range",
           "identifiable_count", "cross_validate", "DEFAULT_SIGMA"]

_FD_STEP = {"length": 1e-3, "angle": 1e-5}       # mm, rad (central differences)


def _start(m, fk) -> "kin.Configuration":
    """The configurations of an exact FK solution, to warm-start solve_fk from (the FK's
    own closure residual: it converged)."""
    return kin.Configuration(None, fk.T_ee, fk.q, fk.residual, m.actuated)


def task_coordinates(m, T, iters: int = 30) -> np.ndarray:
    """Task coordinates X (N, n_task) of EE poses T (N, 4, 4) of the nominal machine, by
    Gauss-Newton on ``task_pose(m, X)`` against T (finite-difference Jacobian in X). Not
    on the identification's path (the EMJM reads the FK's configurations); the report
    plots residuals against X with it."""
    T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
    N, d = T.shape[0], len(m.task_names)
    X = np.repeat(np.asarray(m.home, float)[None], N, 0)
    L = m.length_scale
    w = np.array([1, 1, 1, L, L, L])
    h = np.where(np.array(m.task_kinds) == "angle", 1e-6, 1e-4)
    for _ in range(iters):
        T0 = kin.task_pose(m, X)
        r = screw.pose_difference(T, T0) * w
        J = np.empty((N, 6, d))
        for a in range(d):
            Xp = X.copy()
            Xp[:, a] += h[a]
            J[:, :, a] = screw.pose_difference(kin.task_pose(m, Xp), T0) * w / h[a]
        # least squares per pose (6 equations, n_task unknowns)
        Jt = np.swapaxes(J, 1, 2)
        dX = np.linalg.solve(Jt @ J, Jt @ r[..., None])[..., 0]
        X = X + dX
        if np.max(np.abs(dX)) < 1e-11:
            break
    return X


def _skew_rows(v):
    """[v]x (..., 3, 3) so that [v]x w = v x w."""
    return screw.hat(v)


# --------------------------------------------------------------------------- problem
@dataclass
class _Problem:
    m: object
    q: np.ndarray             # (N, n_act)
    measured: np.ndarray      # (N, 4, 4) or (N, k, 3)
    points: np.ndarray | None  # (k, 3) nominal target coordinates, EE axes
    frame: str
    sigma: tuple
    names: tuple              # identified errors
    sel: np.ndarray           # their indices
    g_fixed: np.ndarray       # (n,) values of the errors not identified
    prior: np.ndarray         # (n_s,) prior std of the identified errors
    identify_points: bool
    point_sigma: float
    jacobian: str
    loss: str = "linear"
    huber_c: float = None
    datum: tuple | None = None     # (base (j, 3), measured (j, 3)), mm
    datum_sigma: float = 0.01

    @property
    def n_reg(self):
        return 6 if self.frame == "unknown" else 0

    @property
    def n_pts(self):
        return 3 * len(self.points) if (self.identify_points and self.points is not None) else 0

    @property
    def n_par(self):
        return len(self.sel) + self.n_reg + self.n_pts

    @property
    def rows(self):
        return 6 if self.points is None else 3 * len(self.points)

    def scale(self):
        """Column scales (prior std; registration: 1 mm, 1/length_scale rad)."""
        L = self.m.length_scale
        return np.concatenate([self.prior, [1.0, 1.0, 1.0, 1 / L, 1 / L, 1 / L][:self.n_reg],
                               np.full(self.n_pts, self.point_sigma)])

    def priored(self):
        return np.concatenate([np.ones(len(self.sel)), np.zeros(self.n_reg),
                               np.ones(self.n_pts)]).astype(bool)

    def whiten(self):
        sp, sr = self.sigma
        if self.points is None:
            return np.array([1 / sp] * 3 + [1 / sr] * 3)
        return np.full(self.rows, 1 / sp)

    def g_full(self, g_s):
        g = self.g_fixed.copy()
        g[self.sel] = g_s
        return g

    # what the consistency test (calibration_checks) asks of a problem; it cannot import
    # this module, which calls it

    def nominal_fk(self):
        """The nominal machine's FK at the commands (shared cache)."""
        return nominal_fk(self.m, self.q)

    def datum_rows(self, Treg):
        """:func:`datum_rows` of this problem at registration ``Treg``."""
        return datum_rows(self, Treg)

    def candidate_blocks(self, X, ik=None):
        """:func:`candidate_blocks` of measurements like these (targets, frame, noise) at
        nominal poses X (their Configuration ``ik``), with the model's tolerances as prior."""
        return candidate_blocks(self.m, X, self.points, self.frame, self.sigma, None, ik)


def _predict(pb, T, Treg, d):
    """Predicted measurement of poses T (N, 4, 4): (N, 4, 4) or (N, k, 3), instrument."""
    if pb.points is None:
        return Treg @ T
    c = pb.points + d
    P = np.einsum("nij,kj->nki", T[:, :3, :3], c) + T[:, None, :3, 3]
    return P @ Treg[:3, :3].T + Treg[:3, 3]


def _residual(pb, meas, pred):
    """Residual rows (N, rows), unwhitened: measured - predicted."""
    if pb.points is None:
        return screw.pose_difference(meas, pred)
    return (meas - pred).reshape(len(meas), -1)


def _jac_rows(pb, Jpose, T, Treg, d, pred):
    """Jacobian (N, rows, n_par) of the predicted measurement from the pose Jacobian
    Jpose (N, 6, n_s) (dp at O', dth; base axes)."""
    N = T.shape[0]
    ns = Jpose.shape[-1]
    R = Treg[:3, :3]
    J = np.zeros((N, pb.rows, pb.n_par))
    if pb.points is None:
        J[:, :3, :ns] = R @ Jpose[:, :3]
        J[:, 3:, :ns] = R @ Jpose[:, 3:]
        if pb.n_reg:
            J[:, :3, ns:ns + 3] = np.eye(3)
            J[:, :3, ns + 3:ns + 6] = -_skew_rows(pred[:, :3, 3])
            J[:, 3:, ns + 3:ns + 6] = np.eye(3)
        return J
    k = len(pb.points)
    c = pb.points + d
    rc = np.einsum("nij,kj->nki", T[:, :3, :3], c)                    # R_i c_j, base
    for j in range(k):
        rows = slice(3 * j, 3 * j + 3)
        # dy = R_reg (dp - [R_i c_j]x dth)
        J[:, rows, :ns] = R @ (Jpose[:, :3] - _skew_rows(rc[:, j]) @ Jpose[:, 3:])
        if pb.n_reg:
            J[:, rows, ns:ns + 3] = np.eye(3)
            J[:, rows, ns + 3:ns + 6] = -_skew_rows(pred[:, j])
        if pb.n_pts:
            c0 = ns + pb.n_reg + 3 * j
            J[:, rows, c0:c0 + 3] = R @ T[:, :3, :3]
    return J


def _fd_pose_jacobian(pb, g, fk):
    """Pose Jacobian (N, 6, n_s) of the exact FK at errors g by central differences,
    all poses and errors in one batched solve warm-started from ``fk``."""
    m, N, ns = pb.m, pb.q.shape[0], len(pb.sel)
    kinds = np.array(m.error_kinds)[pb.sel]
    h = np.where(kinds == "angle", _FD_STEP["angle"], _FD_STEP["length"])
    G = np.repeat(g[None], 2 * ns, 0)
    G[np.arange(ns), pb.sel] += h
    G[ns + np.arange(ns), pb.sel] -= h
    Gb = np.tile(G, (N, 1))                                    # pose-major
    qb = np.repeat(pb.q, 2 * ns, 0)
    st = _start(m, fk).repeat(2 * ns)
    sol = kin.solve_fk(m, qb, Gb, start=st)
    T = sol.T_ee.reshape(N, 2, ns, 4, 4)
    D = screw.pose_difference(T[:, 0], T[:, 1]) / (2 * h[:, None])         # (N, ns, 6)
    return np.swapaxes(D, 1, 2)


# The nominal FK and EMJM at the measured commands depend on (geometry, q) only; repeated
# calibrations from the same commands (noise studies, several subsets, cross-validation)
# reuse the last ones. Keyed by the model's geometry fingerprint, never by id(): two
# objects of the same machine share entries, and a changed geometry never hits.
_NOMINAL_CACHE: dict = {}


def _cache_key(m, q, what):
    return (what, m.fingerprint, q.shape, q.tobytes())


def _cached(key, make, m):
    if key not in _NOMINAL_CACHE:
        if len(_NOMINAL_CACHE) >= 8:
            _NOMINAL_CACHE.pop(next(iter(_NOMINAL_CACHE)))
        _NOMINAL_CACHE[key] = make()
    return _NOMINAL_CACHE[key]


def nominal_fk(m, q):
    return _cached(_cache_key(m, q, "fk"), lambda: kin.solve_fk(m, q), m)


def _nominal_pose_jacobian(pb, fk0):
    def make():     # at the nominal FK's configurations: no task coordinates, no IK
        cfg = kin.Configuration.from_joints(pb.m, fk0.q, fk0.T_ee)
        return errormodel.emjm(pb.m, cfg, on_singular="raise")
    return _cached(_cache_key(pb.m, pb.q, "emjm"), make, pb.m)[..., pb.sel]


def _fk(pb, g, start):
    try:
        return kin.solve_fk(pb.m, pb.q, g, start=start)
    except ConvergenceError:
        return kin.solve_fk(pb.m, pb.q, g)


def _initial_registration(pb, T0):
    if pb.frame == "base":
        return np.eye(4)
    if pb.points is None:
        Treg = kabsch(T0[:, :3, 3], pb.measured[:, :3, 3])
        # average rotation offset refines the orientation (positions may be near-collinear)
        dR = screw.log_so3(pb.measured[:, :3, :3] @ np.swapaxes(Treg[:3, :3] @ T0[:, :3, :3],
                                                                  -1, -2)).mean(0)
        Treg[:3, :3] = screw.exp_so3(dR) @ Treg[:3, :3]
        return Treg
    P0 = _predict(pb, T0, np.eye(4), np.zeros_like(pb.points))
    return kabsch(P0.reshape(-1, 3), pb.measured.reshape(-1, 3))


def _apply(theta_reg, Treg):
    rho, phi = theta_reg[:3], theta_reg[3:]
    E = screw.exp_so3(phi)
    out = np.eye(4)
    out[:3, :3] = E @ Treg[:3, :3]
    out[:3, 3] = E @ Treg[:3, 3] + rho
    return out


def datum_rows(pb, Treg):
    """Whitened datum residual (3j,) and Jacobian (3j, n_par), unscaled columns: the
    fiducials measured_j ~ T_reg base_j (only the registration enters)."""
    if pb.datum is None:
        return np.zeros(0), np.zeros((0, pb.n_par))
    base, meas = pb.datum
    pred = base @ Treg[:3, :3].T + Treg[:3, 3]
    ns = len(pb.sel)
    J = np.zeros((len(base), 3, pb.n_par))
    J[:, :, ns:ns + 3] = np.eye(3)
    J[:, :, ns + 3:ns + 6] = -_skew_rows(pred)
    return (meas - pred).reshape(-1) / pb.datum_sigma, J.reshape(-1, pb.n_par) / pb.datum_sigma


def huber_threshold(k: int, c: float = None) -> float:
    """Huber constant on the whitened norm of a k-component row: the norm whose chi-square
    tail probability (k components) equals that of |z| = c for one normal variate, so
    that ``c`` (default :data:`HUBER_C`, in sigma) means the same for poses and targets."""
    from scipy import stats
    c = HUBER_C if c is None else c
    return float(np.sqrt(stats.chi2.isf(stats.chi2.sf(c * c, 1), k)))


def _row_weights(d, c):
    """IRLS weights of the Huber loss on the rows' whitened norms d (c = inf: linear)."""
    return np.where(d <= c, 1.0, c / np.maximum(d, 1e-300))


def _robust_cost(d, c):
    if not np.isfinite(c):
        return float(np.sum(d * d))
    return float(np.sum(np.where(d <= c, d * d, 2 * c * d - c * c)))


def _state0(pb):
    """The starting point: nominal FK (cached), initial registration, zero offsets."""
    m = pb.m
    nominal = nominal_fk(m, pb.q)
    fk0 = kin.solve_fk(m, pb.q, pb.g_fixed, start=_start(m, nominal)) \
        if np.any(pb.g_fixed) else nominal
    d = np.zeros((0 if pb.points is None else len(pb.points), 3))
    g_s = pb.g_fixed[pb.sel].copy()          # start: the fixed values (zeros by default)
    return dict(u=g_s / pb.prior, g_s=g_s, Treg=_initial_registration(pb, fk0.T_ee), d=d,
                up=np.zeros(3 * len(d)) if pb.n_pts else np.zeros(0), fk=fk0,
                nominal=nominal)


def _evaluate(pb, st, c):
    """Cost (robust data term + prior), whitened residual rows and prediction at st."""
    w = pb.whiten()
    pred = _predict(pb, st["fk"].T_ee, st["Treg"], st["d"])
    r = _residual(pb, pb.measured, pred) * w
    rd, _ = datum_rows(pb, st["Treg"])
    data = _robust_cost(np.linalg.norm(r, axis=1), c)
    cost = data + float(np.sum(rd ** 2) + np.sum(st["u"] ** 2) + np.sum(st["up"] ** 2))
    return cost, r, pred


def _system(pb, st, r, pred, Jnom, c):
    """Whitened, scaled Jacobian A (rows, p) and residual b with the IRLS row weights of
    the loss at the current residual (datum rows at weight 1)."""
    S = pb.scale()
    w = pb.whiten()
    Jp = Jnom if Jnom is not None else _fd_pose_jacobian(pb, pb.g_full(st["g_s"]), st["fk"])
    J = _jac_rows(pb, Jp, st["fk"].T_ee, st["Treg"], st["d"], pred) * w[None, :, None]
    sw = np.sqrt(_row_weights(np.linalg.norm(r, axis=1), c))
    A = (J * sw[:, None, None]).reshape(-1, pb.n_par)
    b = (r * sw[:, None]).reshape(-1)
    rd, Jd = datum_rows(pb, st["Treg"])
    return np.concatenate([A, Jd]) * S, np.concatenate([b, rd])


def _step(pb, st, du):
    """The state after a scaled step du (None when the exact FK fails there)."""
    ns, S = len(pb.sel), pb.scale()
    new = dict(st)
    new["u"] = st["u"] + du[:ns]
    new["g_s"] = new["u"] * pb.prior
    if pb.n_reg:
        new["Treg"] = _apply(du[ns:ns + pb.n_reg] * S[ns:ns + pb.n_reg], st["Treg"])
    if pb.n_pts:
        new["up"] = st["up"] + du[ns + pb.n_reg:]
        new["d"] = new["up"].reshape(-1, 3) * pb.point_sigma
    try:
        new["fk"] = _fk(pb, pb.g_full(new["g_s"]), _start(pb.m, st["fk"]))
    except ConvergenceError:
        return None
    return new


def _iterate(pb, st, max_iter, c, tol=1e-6):
    """Levenberg-Marquardt on the MAP cost with the loss of constant c (inf: linear) from
    state st; each step solves the IRLS-weighted normal equations."""
    P = pb.priored().astype(float)
    Jnom = _nominal_pose_jacobian(pb, st["nominal"]) if pb.jacobian == "nominal" else None
    cost, r, pred = _evaluate(pb, st, c)
    lam, history, converged, it = 0.0, [cost], False, 0
    for it in range(1, max_iter + 1):
        A, b = _system(pb, st, r, pred, Jnom, c)
        state = np.concatenate([st["u"], np.zeros(pb.n_reg), st["up"]])
        H = A.T @ A + np.diag(P)
        grad = A.T @ b - P * state
        new = None
        for _ in range(8):                       # LM: raise the damping until the cost falls
            du = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), grad)
            new = _step(pb, st, du)
            c_new = np.inf if new is None else _evaluate(pb, new, c)[0]
            # a rise at the level of rounding is no rise (the FK solves to ~1e-10 mm)
            if c_new <= cost * (1 + 1e-10):
                break
            lam = max(1e-3, lam * 10)
        else:
            if it == 1 and not np.isfinite(c_new):
                raise ConvergenceError(f"calibration: the exact FK of {pb.m.name!r} fails at "
                                       f"every step from the start; check the measurements")
            converged = True                     # no descent left: at the minimum
            break
        lam = lam / 10 if lam >= 1e-2 else 0.0
        drop = cost - c_new
        st = new
        cost, r, pred = _evaluate(pb, st, c)
        history.append(cost)
        if float(np.max(np.abs(du))) < tol or drop <= 1e-7 * cost:   # a chi^2 change << 1
            converged = True
            break
    return st, dict(cost=cost, r=r, pred=pred, iterations=it, converged=converged,
                    history=history, Jnom=Jnom)


def _solve(pb, max_iter, tol=1e-6):
    """Least squares from the start, then (loss "huber") the robust fit from there: a
    least-squares start keeps the IRLS weights of the first steps meaningful."""
    st = _state0(pb)
    r_before = _evaluate(pb, st, np.inf)[1] / pb.whiten()
    st, it = _iterate(pb, st, max_iter, np.inf, tol)
    c = np.inf if pb.loss == "linear" else huber_threshold(pb.rows, pb.huber_c)
    iterations = it["iterations"]
    if np.isfinite(c):
        st, it2 = _iterate(pb, st, max_iter, c, tol)
        it2["iterations"] += iterations
        it2["history"] = it["history"] + it2["history"]
        it = it2
    return _posterior(pb, st, it, r_before, c)


def _posterior(pb, st, it, r_before, c):
    """Posterior at the solution (Jacobian of the exact model there, the rows at their
    final IRLS weights) and the first-order Jacobian of the base-parameter analysis."""
    S, w, P = pb.scale(), pb.whiten(), pb.priored().astype(float)
    A, _ = _system(pb, st, it["r"], it["pred"], it["Jnom"], c)
    Cu = np.linalg.inv(A.T @ A + np.diag(P))
    cov = Cu * S[:, None] * S[None, :]
    Jn = it["Jnom"] if it["Jnom"] is not None else _nominal_pose_jacobian(pb, st["nominal"])
    J1 = _jac_rows(pb, Jn, st["fk"].T_ee, st["Treg"], st["d"], it["pred"]) * w[None, :, None]
    _, Jd = datum_rows(pb, st["Treg"])
    An = np.concatenate([J1.reshape(-1, pb.n_par), Jd]) * S
    return dict(g_s=st["g_s"], Treg=st["Treg"], d=st["d"], fk=st["fk"], r_before=r_before,
                r_after=it["r"] / w, cov=cov, A=A, A_nom=An, scale=S,
                iterations=it["iterations"], converged=it["converged"],
                history=it["history"], cost=it["cost"], huber_threshold=c,
                weights=_row_weights(np.linalg.norm(it["r"], axis=1), c))


# --------------------------------------------------------------------------- base params
def base_parameters(A, names, scale=None, rtol: float = RANK_RTOL):
    """Base-parameter analysis of a scaled Jacobian A (rows, p) by QR with column pivoting.

    ``scale`` (p,): the column scales (prior std), so that combinations are stated in
    physical units. Returns ``(rank, status, strings, combos)``: ``status`` (p,) is
    "identifiable", "unidentifiable" (zero column) or "combined"; ``combos`` lists, for
    each independent (pivot) column, the combination {name: coefficient} (pivot first,
    coefficient 1) that the data determine; ``strings`` (p,) names the combinations each
    "combined" parameter enters.
    """
    import scipy.linalg as sl
    p = A.shape[1]
    scale = np.ones(p) if scale is None else np.asarray(scale, float)
    norms = np.linalg.norm(A, axis=0)
    zero = norms <= rtol * max(norms.max(), 1e-300)
    Q, R, piv = sl.qr(A, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > rtol * diag[0])) if diag.size else 0
    base, dep = piv[:rank], piv[rank:]
    # dependent columns: A_dep = A_base beta; the data fix u_base + beta u_dep
    beta = sl.solve_triangular(R[:rank, :rank], R[:rank, rank:]) if dep.size else \
        np.zeros((rank, 0))
    beta[np.abs(beta) < 1e-6] = 0.0
    status = np.array(["identifiable"] * p, dtype=object)
    members = {i: [] for i in range(p)}
    combos = []
    for a, i in enumerate(base):
        terms = {names[i]: 1.0}
        for b, j in enumerate(dep):
            if beta[a, b] != 0 and not zero[j]:
                terms[names[j]] = float(beta[a, b] * scale[i] / scale[j])
        combos.append(terms)
        if len(terms) > 1:
            for nm in terms:
                members[names.index(nm)].append(len(combos) - 1)
    for j in dep:
        status[j] = "unidentifiable" if zero[j] else "combined"
    for i in range(p):
        if members[i] and status[i] != "unidentifiable":
            status[i] = "combined"
    strings = ["; ".join(_combo_str(combos[c]) for c in members[i])
               if status[i] == "combined" else "" for i in range(p)]
    return rank, status, strings, combos


def _combo_str(terms):
    out = []
    for k, (nm, c) in enumerate(terms.items()):
        if k == 0:
            out.append(nm)
        else:
            out.append(f"{'-' if c < 0 else '+'} {abs(c):.3g}*{nm}")
    return " ".join(out)


# --------------------------------------------------------------------------- result
@dataclass
class Calibration:
    """The identified machine. Units mm and rad; the instrument frame is the measuring
    instrument's (= base with ``frame="base"``)."""
    model: object
    errors: dict                   # every model error, name -> value (mm / rad)
    registration: np.ndarray       # (4, 4) instrument <- base
    points: np.ndarray | None      # (k, 3) target coordinates in EE axes (identified)
    covariance: object             # xarray DataArray (param, param2), posterior
    identifiability: object        # xarray Dataset over error
    residuals: object              # xarray Dataset (measurement, component), before / after
    info: dict = field(default_factory=dict)
    #: the combinations the data determine, one per independent column:
    #: {name: coefficient} (mm and rad), value = sum(coefficient * parameter)
    combinations: list = field(default_factory=list)
    #: measurements whose normalized residual exceeds OUTLIER_Z after the fit, by index:
    #: dicts {index, z (sigma), residual_mm (position norm; max over targets)}
    outliers: list = field(default_factory=list)
    #: the consistency test: chi2_dof, dof, p_value, rms_before, rms_after (mm),
    #: condition_number, outlier_fraction, passed, failures, diagnosis
    fit: dict = field(default_factory=dict)
    #: warnings about the data (rank deficiency, near-duplicate poses, prior)
    warnings: list = field(default_factory=list)
    #: what the registration means for compensation: the datum, or the gauge statement
    frame_statement: str = ""

    @property
    def error_vector(self) -> np.ndarray:
        return np.array([self.errors[n] for n in self.model.error_names])

    def predict(self, q) -> np.ndarray:
        """Predicted measurement at commands q (..., n_act): (..., 4, 4) poses or (..., k, 3)
        target positions, instrument frame, mm."""
        m = self.model
        qa = np.asarray(q, dtype=float)
        qf = qa.reshape(-1, m.n_actuators)
        T = kin.solve_fk(m, qf, self.error_vector).T_ee
        if self.points is None:
            out = self.registration @ T
            return out.reshape(qa.shape[:-1] + (4, 4))
        P = np.einsum("nij,kj->nki", T[:, :3, :3], self.points) + T[:, None, :3, 3]
        P = P @ self.registration[:3, :3].T + self.registration[:3, 3]
        return P.reshape(qa.shape[:-1] + self.points.shape)

    def validate(self, q, measured) -> dict:
        """Errors at validation commands q (N, n_act) against their measurements, before
        and after, ISO 9283-style pose accuracy and repeatability: see
        :func:`pkmerror.calibration.validation.validate`."""
        return validate(self, q, measured)

    def to_dataset(self):
        import xarray as xr
        m = self.model
        names = list(m.error_names)
        kinds = list(m.error_kinds)
        ds = xr.Dataset(coords={"error": names})
        ds["value"] = ("error", self.error_vector)
        ds["kind"] = ("error", np.array(kinds, dtype=object))
        ds["unit"] = ("error", np.array(["rad" if k == "angle" else "mm" for k in kinds],
                                        dtype=object))
        ds["registration"] = (("row", "col"), self.registration)
        if self.points is not None:
            ds["points"] = (("target", "xyz"), self.points)
        cov = self.covariance
        ds["covariance"] = (("param", "param2"), cov.values)
        ds = ds.assign_coords(param=list(cov["param"].values),
                              param2=list(cov["param2"].values))
        for v in self.identifiability.data_vars:
            ds[f"id_{v}"] = ("error_id", self.identifiability[v].values.astype(
                object if self.identifiability[v].dtype.kind in "OU" else float))
        ds = ds.assign_coords(error_id=list(self.identifiability["error"].values))
        for v in self.residuals.data_vars:
            ds[f"res_{v}"] = (self.residuals[v].dims, self.residuals[v].values)
        ds = ds.assign_coords(component=list(self.residuals["component"].values))
        for k, v in self.info.items():
            if isinstance(v, (int, float, str, np.integer, np.floating)):
                ds.attrs[k] = v
        ds.attrs["rank"] = int(self.identifiability.attrs["rank"])
        ds.attrs["combinations"] = json.dumps(self.combinations)
        ds.attrs["model_name"] = m.name
        ds.attrs["model_source"] = str(m.source)
        ds.attrs["model_fingerprint"] = m.fingerprint
        ds.attrs["model_geometry"] = json.dumps(m.geometry(), sort_keys=True)
        ds.attrs["fit"] = json.dumps(self.fit, default=float)
        ds.attrs["outliers"] = json.dumps(self.outliers)
        ds.attrs["warnings"] = json.dumps(self.warnings)
        ds.attrs["frame_statement"] = self.frame_statement
        return ds

    def errors_toml(self) -> str:
        """The identified errors as TOML, mm and deg."""
        m = self.model
        lines = [f"# errors of {m.name} identified by pkmerror calibrate; mm and deg",
                 "[errors]"]
        for n, k in zip(m.error_names, m.error_kinds):
            v = self.errors[n]
            lines.append(f'"{n}" = {np.degrees(v) if k == "angle" else v:.9g}')
        return "\n".join(lines) + "\n"

    def save(self, path) -> None:
        """netCDF at ``path`` (.nc) and the TOML of the errors beside it (same stem)."""
        path = Path(path)
        ds = self.to_dataset()
        ds.to_netcdf(path, engine="h5netcdf")
        path.with_suffix(".toml").write_text(self.errors_toml())


def load_calibration(path, model=None) -> Calibration:
    """A :class:`Calibration` saved by :meth:`Calibration.save`.

    ``model``: the machine it is applied to; refused (InputError naming the first key and
    value that differ) when its geometry is not the one calibrated. Without ``model``, the
    model the file names is loaded only when that cannot import code the file names: a
    built-in model, or a model file without hooks; its geometry must match too.
    """
    import xarray as xr
    path = Path(path)
    try:
        ds = xr.load_dataset(path, engine="h5netcdf")
    except (OSError, ValueError) as exc:
        raise InputError(f"calibration {str(path)!r} cannot be read: {exc}") from None
    if "value" not in ds or "registration" not in ds:
        raise InputError(f"calibration {str(path)!r} is not a pkmerror calibration file")
    model = model if model is not None else _model_of(ds, path)
    names = [str(e) for e in ds["error"].values]
    if tuple(names) != tuple(model.error_names):
        raise InputError(f"calibration {str(path)!r} was made for other errors than those of "
                         f"model {model.name!r}")
    _check_geometry(ds, model, path)
    return _from_dataset(ds, model)


def _model_of(ds, path):
    """The model a saved calibration names, never importing a hook (code) it names."""
    import tomllib
    from pkmerror.core.model import MACHINES, load_model
    name = str(ds.attrs.get("model_name", ""))
    src = str(ds.attrs.get("model_source", ""))
    builtin = MACHINES / f"{name}.toml"
    if src and Path(src).resolve() == builtin.resolve() or (not src and builtin.exists()):
        return load_model(name)
    try:
        raw = tomllib.loads(Path(src).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"calibration {str(path)!r}: its model file {src!r} cannot be read "
                         f"({exc}); pass the model: load_calibration(path, model)") from None
    if any(isinstance(raw.get(t), dict) and "hook" in raw[t] for t in ("task", "ik")):
        raise InputError(f"calibration {str(path)!r}: its model file {src!r} names hooks "
                         f"(Python code); load that model yourself and pass it: "
                         f"load_calibration(path, model)")
    return load_model(src)


def _check_geometry(ds, model, path):
    """Refuse a model whose geometry differs from the calibrated one, naming the first
    key (sorted) whose value differs."""
    fp = ds.attrs.get("model_fingerprint")
    if fp is None:
        raise InputError(f"calibration {str(path)!r} records no geometry fingerprint (an "
                         f"older file): calibrate again to use it on {model.name!r}")
    if fp == model.fingerprint:
        return
    saved = json.loads(ds.attrs.get("model_geometry", "{}"))
    here = json.loads(json.dumps(model.geometry()))
    for k in sorted(set(saved) | set(here)):
        if saved.get(k, "(absent)") != here.get(k, "(absent)"):
            raise InputError(f"calibration {str(path)!r} was made for another geometry than "
                             f"model {model.name!r}: {k} is {saved.get(k, '(absent)')} there, "
                             f"{here.get(k, '(absent)')} here")
    raise InputError(f"calibration {str(path)!r} was made for another geometry than model "
                     f"{model.name!r} (fingerprints differ)")


def _from_dataset(ds, model):
    import xarray as xr
    names = [str(e) for e in ds["error"].values]
    errors = dict(zip(names, (float(v) for v in ds["value"].values)))
    cov = xr.DataArray(ds["covariance"].values, dims=("param", "param2"),
                       coords={"param": ds["param"].values, "param2": ds["param2"].values})
    idn = xr.Dataset(coords={"error": ds["error_id"].values})
    for v in ds.data_vars:
        if v.startswith("id_"):
            idn[v[3:]] = ("error", ds[v].values)
    idn.attrs["rank"] = int(ds.attrs.get("rank", 0))
    res = xr.Dataset(coords={"component": ds["component"].values})
    for v in ds.data_vars:
        if v.startswith("res_"):
            res[v[4:]] = (ds[v].dims, ds[v].values)
    pts = ds["points"].values if "points" in ds else None
    info = {k: (v.item() if hasattr(v, "item") and np.ndim(v) == 0 else v)
            for k, v in ds.attrs.items()}
    combos = json.loads(info.pop("combinations", "[]"))
    extra = dict(fit=json.loads(info.pop("fit", "{}")),
                 outliers=json.loads(info.pop("outliers", "[]")),
                 warnings=json.loads(info.pop("warnings", "[]")),
                 frame_statement=str(info.pop("frame_statement", "")))
    info.pop("model_geometry", None)
    return Calibration(model, errors, ds["registration"].values, pts, cov, idn, res, info,
                       combos, **extra)


# --------------------------------------------------------------------------- calibrate
LOSSES = ("huber", "linear")


def _check_options(frame, jacobian, loss, identify_points, points, sigma, max_iter):
    if frame not in ("base", "unknown"):
        raise InputError(f"frame must be 'base' or 'unknown', got {frame!r}")
    if jacobian not in ("exact", "nominal"):
        raise InputError(f"jacobian must be 'exact' or 'nominal', got {jacobian!r}")
    if loss not in LOSSES:
        raise InputError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    if identify_points and points is None:
        raise InputError("identify_points=True needs points (the target coordinates)")
    try:
        sp, sr = (float(s) for s in sigma)
    except (TypeError, ValueError):
        raise InputError(f"sigma must be (mm, rad), got {sigma!r}") from None
    if not (sp > 0 and sr > 0 and np.isfinite(sp) and np.isfinite(sr)):
        raise InputError(f"sigma must be two positive numbers (mm, rad), got {sigma!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise InputError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    return sp, sr


def _check_datum(datum, frame, datum_sigma, sp):
    """(base (j, 3), measured (j, 3)) of the fiducials, and their noise std (mm)."""
    if datum is None:
        return None, sp
    if frame != "unknown":
        raise InputError("datum: fiducials fix an unknown instrument frame; use "
                         "frame='unknown' with a datum")
    try:
        base, meas = (np.asarray(a, dtype=float) for a in datum)
    except (TypeError, ValueError):
        raise InputError("datum must be (base_points, measured_points), two (j, 3) arrays "
                         "of mm") from None
    if base.ndim != 2 or base.shape[1] != 3 or base.shape != meas.shape:
        raise InputError(f"datum: base and measured points must both have shape (j, 3), got "
                         f"{base.shape} and {meas.shape}")
    for what, a in (("base", base), ("measured", meas)):
        bad = ~np.isfinite(a).all(1)
        if np.any(bad):
            raise InputError(f"datum: {what} point {int(np.flatnonzero(bad)[0]) + 1} is not "
                             f"finite")
    c = base - base.mean(0)
    sv = np.linalg.svd(c, compute_uv=False) if len(base) >= 3 else np.zeros(2)
    if len(base) < 3 or sv[1] <= 1e-6 * max(sv[0], 1e-300):
        raise InputError(f"datum: {len(base)} fiducial(s) given; at least 3 non-collinear "
                         f"points are needed to fix a frame")
    ds = sp if datum_sigma is None else float(datum_sigma)
    if not (np.isfinite(ds) and ds > 0):
        raise InputError(f"datum_sigma must be a positive number (mm), got {datum_sigma!r}")
    return (base, meas), ds


def calibrate(m, q, measured, *, points=None, frame: str = "base", sigma=DEFAULT_SIGMA,
              prior=None, errors=None, identify_points: bool = False, max_iter: int = 50,
              point_sigma: float = 0.5, jacobian: str = "nominal", loss: str = "huber",
              check: bool = True, datum=None, datum_sigma=None,
              huber_c: float = HUBER_C, _diagnose: bool = True) -> Calibration:
    """Identify the geometric errors of the machine from measurements at N poses.

    ``q`` (N, n_act) commands (mm, rad); ``measured``: (N, 4, 4) EE poses when ``points`` is
    None, else (N, k, 3) positions of the k targets whose nominal EE coordinates are
    ``points`` (k, 3), mm, in the instrument frame. ``frame``: "base" (the instrument frame
    is the base frame) or "unknown" (its registration is identified too). ``sigma``:
    noise std (mm per axis, rad per axis). ``prior``: per-error std (dict, (n,) or
    (n_s,)); default the model's tolerances. ``errors``: names of
    the errors to identify (default all; the others stay at 0). ``identify_points``: also
    the target offsets, prior std ``point_sigma`` mm. ``jacobian``: "exact" (central
    differences of the exact FK at every iterate) or "nominal" (the nominal EMJM).

    ``loss``: "huber" (robust: rows beyond ``huber_c`` sigma are down-weighted; default) or
    "linear" (least squares). ``datum``: (base_points, measured_points), j >= 3 fiducials
    with known base-frame coordinates as the instrument measured them (mm), noise
    ``datum_sigma`` (default sigma[0]); with ``frame="unknown"`` they fix the
    registration. ``check``: run the consistency test (:attr:`Calibration.fit`) and raise
    :class:`~pkmerror.errors.CalibrationError` naming the likely cause when it fails.
    """
    from pkmerror.calibration import checks as K
    sp, sr = _check_options(frame, jacobian, loss, identify_points, points, sigma, max_iter)
    q, meas, points = check_inputs(m, q, measured, points)
    dat, dsig = _check_datum(datum, frame, datum_sigma, sp)
    names = _identified_names(m, prior, errors)
    sel = np.array([m.error_names.index(n) for n in names], dtype=int)
    pb = _Problem(m, q, meas, points, frame, (sp, sr), names, sel, np.zeros(m.n_errors),
                  prior_stds(m, prior, names), identify_points, float(point_sigma), jacobian,
                  loss, float(huber_c), dat, dsig)
    kwargs = K.CalibrateCall(calibrate, points=points, frame=frame, sigma=(sp, sr),
                             prior=prior, errors=errors, identify_points=identify_points,
                             max_iter=max_iter, point_sigma=point_sigma, jacobian=jacobian,
                             loss=loss, datum=datum, datum_sigma=datum_sigma, huber_c=huber_c)
    # judged before the fit: a fit in wrong units or the wrong frame is wrong everywhere
    units = K.unit_verdict(pb) or (K.frame_verdict(pb, kwargs) if check else "")
    if check and units:
        raise K.CalibrationError(units)
    sol = _solve(pb, max_iter)
    cal = _result(pb, sol)
    K.assess(pb, sol, cal, units, kwargs, _diagnose)
    if check and not cal.fit["passed"]:
        raise K.CalibrationError(cal.fit["diagnosis"], cal)
    return cal


def _identified_names(m, prior, errors):
    if errors is None:
        # every named error, except those whose prior std is exactly 0: held at 0 (the
        # convention of the tolerances elsewhere in pkmerror)
        full = prior_stds(m, prior, m.error_names, check=False)
        names = tuple(n for n, sd in zip(m.error_names, full) if sd != 0)
    else:
        names = tuple(errors)
    for n in names:
        if n not in m.error_names:
            raise InputError(f"errors: unknown error name {n!r} in model {m.name!r}")
    if len(set(names)) != len(names):
        raise InputError("errors: an error is named twice")
    return names


def _param_names(pb):
    names = list(pb.names)
    if pb.n_reg:
        names += ["reg.x", "reg.y", "reg.z", "reg.rx", "reg.ry", "reg.rz"]
    if pb.n_pts:
        names += [f"p{j + 1}.{a}" for j in range(len(pb.points)) for a in "xyz"]
    return names


def _result(pb, sol) -> Calibration:
    import xarray as xr
    m = pb.m
    g = pb.g_full(sol["g_s"])
    pnames = _param_names(pb)
    cov = xr.DataArray(sol["cov"], dims=("param", "param2"),
                       coords={"param": pnames, "param2": pnames},
                       attrs={"units": "mm, rad (products)",
                              "description": "posterior covariance of the parameters"})
    rank, status, combos, basis = base_parameters(sol["A_nom"], pnames, sol["scale"])
    ns = len(pb.sel)
    post = np.sqrt(np.diag(sol["cov"]))
    idn = xr.Dataset(coords={"error": list(pb.names)})
    idn["status"] = ("error", np.array(status[:ns], dtype=object))
    idn["combination"] = ("error", np.array(combos[:ns], dtype=object))
    idn["value"] = ("error", sol["g_s"])
    idn["posterior_std"] = ("error", post[:ns])
    idn["prior_std"] = ("error", pb.prior)
    idn["std_ratio"] = ("error", post[:ns] / pb.prior)
    idn["kind"] = ("error", np.array([m.error_kinds[i] for i in pb.sel], dtype=object))
    idn.attrs.update(rank=rank, n_parameters=pb.n_par, n_measurements=int(sol["A"].shape[0]),
                     rank_rtol=RANK_RTOL,
                     nuisance_status="; ".join(f"{n}: {s}" for n, s in
                                               zip(pnames[ns:], status[ns:])),
                     description="base-parameter analysis (QR with column pivoting of the "
                                 "whitened, prior-scaled first-order identification Jacobian)")
    comps = ["dp_x", "dp_y", "dp_z", "dth_x", "dth_y", "dth_z"] if pb.points is None else \
        [f"p{j + 1}.{a}" for j in range(len(pb.points)) for a in "xyz"]
    res = xr.Dataset(coords={"component": comps})
    res["before"] = (("measurement", "component"), sol["r_before"])
    res["after"] = (("measurement", "component"), sol["r_after"])
    res.attrs["units"] = "mm (positions), rad (rotation vector)"
    pts = None if pb.points is None else pb.points + sol["d"]
    info = dict(iterations=sol["iterations"], converged=int(sol["converged"]),
                cost=sol["cost"], frame=pb.frame, sigma_mm=pb.sigma[0],
                sigma_rad=pb.sigma[1], n_poses=int(pb.q.shape[0]), jacobian=pb.jacobian,
                measurement="pose" if pb.points is None else f"{len(pb.points)} target(s)")
    return Calibration(m, dict(zip(m.error_names, g)), sol["Treg"], pts, cov, idn, res, info,
                       basis)


# --------------------------------------------------------------------------- simulation
def simulate_measurements(m, q, errors=None, *, points=None, registration=None,
                          sigma=DEFAULT_SIGMA, seed=0, model_true=None):
    """Measurements of the machine with ``errors`` (or of the model ``model_true``) at
    commands q (N, n_act): (N, 4, 4) poses or (N, k, 3) target positions in the instrument
    frame ``registration`` (4x4, instrument <- base), with Gaussian noise ``sigma``
    (mm per axis, rad per axis; rotation noise applied on the left)."""
    q = np.asarray(q, dtype=float).reshape(-1, m.n_actuators)
    mt = m if model_true is None else model_true
    g = None if model_true is not None else m.error_vector(errors)
    T = kin.solve_fk(mt, q, g).T_ee
    Treg = np.eye(4) if registration is None else np.asarray(registration, float)
    rng = np.random.default_rng(seed)
    sp, sr = sigma
    if points is None:
        Tm = Treg @ T
        Tm[:, :3, 3] += rng.normal(0, sp, (len(q), 3))
        Tm[:, :3, :3] = screw.exp_so3(rng.normal(0, sr, (len(q), 3))) @ Tm[:, :3, :3]
        return Tm
    pts = np.asarray(points, float).reshape(-1, 3)
    P = np.einsum("nij,kj->nki", T[:, :3, :3], pts) + T[:, None, :3, 3]
    P = P @ Treg[:3, :3].T + Treg[:3, 3]
    return P + rng.normal(0, sp, P.shape)


# --------------------------------------------------------------------------- planning
CRITERIA = ("D", "E", "O1")


def candidate_blocks(m, X, points, frame, sigma, prior, ik=None):
    """Whitened, prior-scaled identification rows (N, rows, p) at nominal poses X (their
    Configuration ``ik``, else solved once with the joint limits checked)."""
    ik = kin.configuration(m, X, ik, joint_limits=True)
    J = errormodel.emjm(m, ik, on_singular="flag")
    ok = np.isfinite(J).all(axis=(1, 2))
    names = tuple(m.error_names)
    pb = _Problem(m, ik.actuators, None, None if points is None else
                  np.asarray(points, float).reshape(-1, 3), frame, sigma, names,
                  np.arange(m.n_errors), np.zeros(m.n_errors), prior_stds(m, prior, names),
                  False, 0.5, "nominal")
    T = ik.T_ee
    pred = _predict(pb, T, np.eye(4), np.zeros((0 if pb.points is None else len(pb.points), 3)))
    Jr = _jac_rows(pb, np.nan_to_num(J), T, np.eye(4), np.zeros_like(pb.points) if
                   pb.points is not None else None, pred)
    A = Jr * pb.whiten()[None, :, None] * pb.scale()[None, None, :]
    return A, ok, pb.priored(), ik


def information_criterion(M, criterion, n_meas, prior: bool = True):
    """Criterion of information matrices M (..., r, r) (scaled units, the unit prior
    included when ``prior``): D = log det M, E = smallest eigenvalue, O1 = geometric mean
    of the singular values of the stacked Jacobian (M minus the prior) over
    sqrt(measurements) (Borm and Menq's observability index)."""
    if criterion not in CRITERIA:
        raise InputError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    ev = np.linalg.eigvalsh(M)
    if criterion == "D":
        return np.sum(np.log(np.maximum(ev, 1e-300)), -1)
    if criterion == "E":
        return ev[..., 0]
    ev = ev - 1.0 if prior else ev
    return np.exp(0.5 * np.mean(np.log(np.maximum(ev, 1e-300)), -1)) / np.sqrt(max(n_meas, 1))


def _reachable(m, Xc, n: int):
    """The candidate poses the machine reaches (W, loops, joint limits), at least n, and
    their Configuration (the reach test's: each candidate's IK solved once)."""
    from pkmerror.analysis.reach import reach
    cfg, ok, _ = reach(m, Xc)
    if ok.sum() < n:
        raise InputError(f"only {int(ok.sum())} of {len(Xc)} candidates are reachable "
                         f"(workspace, loops, joint limits) for n = {n}")
    return Xc[ok], cfg


def _select_poses(A, G, P, n: int, criterion: str, exchange_passes: int):
    """Greedy choice of n candidates, then exchange passes: the criterion of the information
    P + sum G[chosen] (A (C, rows, r): scaled rows; G (C, r, r) their information).
    Returns (chosen indices, criterion value)."""
    rows = A.shape[1]

    def crit(M):
        return information_criterion(M, criterion, 1, prior=True)

    def score(M, taken):
        """Criterion after adding each candidate to M: (C,)."""
        if criterion == "D":
            Minv = np.linalg.inv(M)
            s = np.linalg.slogdet(A @ Minv @ np.swapaxes(A, 1, 2) + np.eye(rows))[1]
        else:
            s = np.asarray(crit(M + G), float)          # batched eigvalsh over candidates
        s[taken] = -np.inf
        return s

    chosen = []
    M = P.copy()
    mask = np.zeros(len(G), bool)
    for _ in range(n):
        c = int(np.argmax(score(M, mask)))
        chosen.append(c)
        mask[c] = True
        M = M + G[c]
    # exchange: replace a chosen pose with the best candidate when that improves the value
    best = float(crit(M))
    for _ in range(exchange_passes):
        improved = False
        for k in range(n):
            Mk = M - G[chosen[k]]
            c = int(np.argmax(score(Mk, mask)))
            val = float(crit(Mk + G[c]))
            if val > best + 1e-9 * abs(best):
                mask[chosen[k]] = False
                mask[c] = True
                chosen[k] = c
                M = Mk + G[c]
                best = val
                improved = True
        if not improved:
            break
    return chosen, best


def plan_measurements(m, n: int, *, candidates: int = 2000, criterion: str = "D",
                      points=None, frame: str = "base", seed: int = 0, sigma=DEFAULT_SIGMA,
                      prior=None, exchange_passes: int = 2):
    """Poses of W that maximise the identification information, by greedy selection and
    exchange over a Sobol sample of ``candidates`` poses.

    The information matrix is that of the MAP problem of :func:`calibrate`: whitened,
    prior-scaled first-order Jacobian (EMJM, with registration columns for
    ``frame="unknown"`` at a unit prior in 1 mm / 1/length_scale rad) plus the prior.
    Returns an xarray Dataset: ``X`` (pose, task), ``q`` (pose, actuator), attrs
    ``criterion``, ``value`` and ``random_value`` (mean over 10 random draws of n poses of
    the same candidates) and ``random_values``.
    """
    import xarray as xr
    from pkmerror.analysis import workspace
    if criterion not in CRITERIA:
        raise InputError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if frame not in ("base", "unknown"):
        raise InputError(f"frame must be 'base' or 'unknown', got {frame!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n must be an integer >= 1, got {n!r}")
    if candidates < n:
        raise InputError(f"candidates ({candidates}) must be >= n ({n})")
    Xc, cfg = _reachable(m, workspace.sample(m, candidates, "sobol", seed), n)
    A, ok, priored, ik = candidate_blocks(m, Xc, points, frame, sigma, prior, ik=cfg)
    A, Xc, qc = A[ok], Xc[ok], ik.actuators[ok]
    if len(Xc) < n:
        raise InputError(f"only {len(Xc)} non-singular candidates for n = {n}")
    rows = A.shape[1]
    # the criteria live in the subspace W can identify at all (the rest keeps its prior
    # whatever the poses): basis of the information of every candidate together
    Gall = np.einsum("cri,crj->ij", A, A)
    ev, V = np.linalg.eigh(Gall)
    V = V[:, ev > RANK_RTOL ** 2 * ev.max() * 1e6]
    A = A @ V                                     # (C, rows, r)
    r = A.shape[-1]
    P = np.eye(r)                                 # unit prior in scaled units
    G = np.swapaxes(A, 1, 2) @ A                  # (C, r, r) per-candidate information
    chosen, best = _select_poses(A, G, P, n, criterion, exchange_passes)
    nm = n * rows
    if criterion == "O1":
        best /= np.sqrt(nm)
    rng = np.random.default_rng(seed + 1)
    rand = [float(information_criterion(P + G[rng.choice(len(Xc), n, replace=False)].sum(0),
                                        criterion, nm, prior=True)) for _ in range(10)]
    ds = xr.Dataset({"X": (("pose", "task"), Xc[chosen]), "q": (("pose", "actuator"), qc[chosen])},
                    coords={"task": list(m.task_names), "actuator": list(m.actuator_names)})
    ds.attrs.update(criterion=criterion, value=best, random_value=float(np.mean(rand)),
                    random_values=np.array(rand), candidates=int(len(Xc)), frame=frame,
                    measurement="pose" if points is None else f"{len(np.asarray(points).reshape(-1, 3))} target(s)",
                    description="poses of W chosen to maximise the identification information "
                                "(criterion of the information matrix, prior included)")
    return ds


# --------------------------------------------------------------------------- file format
# The measurement file (docs/calibration.md): CSV, one row a measurement; lines starting
# with "#" are comments. Columns: the model's actuator names (mm, deg for R actuators),
# then x,y,z (one target) | p1.x,p1.y,p1.z,p2.x,... (k targets) | x,y,z,rx,ry,rz (full pose,
# rotation vector in deg). Parsing is pure (text in, arrays out); the CLI reads the file.
POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
def _columns_kind(m, header, source, row=1):
    """Split a header into actuator columns and the measurement layout."""
    where = f"{source}: header (row {row})"
    seen = {}
    for j, c in enumerate(header):
        if c == "":
            raise InputError(f"{where}, column {j + 1}: empty column name")
        if c in seen:
            raise InputError(f"{where}, column {j + 1}: column {c!r} repeats column "
                             f"{seen[c] + 1}")
        seen[c] = j
    acts = list(m.actuator_names)
    missing = [a for a in acts if a not in seen]
    if missing:
        raise InputError(f"{where}: missing column {missing[0]!r} (the actuators of "
                         f"{m.name!r} are {', '.join(acts)})")
    rest = [c for c in header if c not in acts]
    targets = sorted({c.split(".")[0] for c in rest if c.count(".") == 1 and
                      c.split(".")[0][:1] == "p" and c.split(".")[0][1:].isdigit()})
    if any(c in POSE_COLUMNS for c in rest) and not targets:
        want = list(POSE_COLUMNS) if any(c in ("rx", "ry", "rz") for c in rest) else \
            ["x", "y", "z"]
        kind = "pose" if len(want) == 6 else "point"
        k = 1
        names = want
    elif targets:
        k = max(int(t[1:]) for t in targets)
        names = [f"p{i}.{a}" for i in range(1, k + 1) for a in "xyz"]
        kind = "points"
    else:
        unknown = rest[0] if rest else None
        if unknown is not None:
            raise InputError(f"{where}, column {header.index(unknown) + 1}: unknown column "
                             f"{unknown!r} (expected the actuators, then x,y,z | "
                             f"p1.x,p1.y,p1.z,... | x,y,z,rx,ry,rz)")
        raise InputError(f"{where}: no measurement columns (expected x,y,z | "
                         f"p1.x,p1.y,p1.z,... | x,y,z,rx,ry,rz after the actuators)")
    for c in rest:
        if c not in names:
            raise InputError(f"{where}, column {header.index(c) + 1}: unknown column {c!r} "
                             f"(this file's measurement columns are {','.join(names)})")
    for c in names:
        if c not in seen:
            raise InputError(f"{where}: missing column {c!r} (this file's measurement "
                             f"columns are {','.join(names)})")
    return kind, k, [seen[a] for a in acts], [seen[c] for c in names], names



def parse_cell(cell: str, where: str) -> float:
    """One CSV cell as a finite float; InputError naming ``where`` (row and column)."""
    c = cell.strip()
    try:
        v = float(c)
    except ValueError:
        raise InputError(f"{where}: {c!r} is not a number") from None
    if not np.isfinite(v):
        raise InputError(f"{where}: {c} is not a finite number")
    return v


#: units a header cell may declare, "x [m]": to mm (lengths) or rad (angles)
LENGTH_UNITS = {"mm": 1.0, "m": 1000.0, "cm": 10.0, "um": 1e-3, "µm": 1e-3, "in": 25.4}
ANGLE_UNITS = {"deg": np.pi / 180, "rad": 1.0}


def parse_units(text, source: str = "--units"):
    """Default units "LENGTH,ANGLE" (e.g. "mm,deg", "m,rad") -> (length, angle) names."""
    if text is None:
        return "mm", "deg"
    if isinstance(text, (tuple, list)):
        parts = [str(t).strip() for t in text]
    else:
        parts = [t.strip() for t in str(text).split(",")]
    if len(parts) != 2 or parts[0] not in LENGTH_UNITS or parts[1] not in ANGLE_UNITS:
        raise InputError(f"{source} {text!r}: expected LENGTH,ANGLE with LENGTH one of "
                         f"{', '.join(LENGTH_UNITS)} and ANGLE one of "
                         f"{', '.join(ANGLE_UNITS)}, e.g. mm,deg")
    return parts[0], parts[1]


def split_units(header, where):
    """Header cells "name [unit]" -> (names, units or None per column)."""
    import re
    names, units = [], []
    for j, c in enumerate(header):
        mt = re.fullmatch(r"(.*?)\s*\[\s*([^\]]*?)\s*\]", c)
        names.append(mt.group(1) if mt else c)
        units.append(mt.group(2) if mt else None)
    return names, units


def _column_scale(m, name, unit, default, where):
    """Factor from the file's unit of column ``name`` to mm or rad."""
    angle = name in ("rx", "ry", "rz") or (
        name in m.actuator_names and m.actuator_kinds[m.actuator_names.index(name)] == "R")
    table = ANGLE_UNITS if angle else LENGTH_UNITS
    u = (default[1] if angle else default[0]) if unit is None else unit
    if u not in table:
        raise InputError(f"{where}: column {name!r}: unknown unit {u!r} (an "
                         f"{'angle: ' if angle else 'length: '}{', '.join(table)})")
    return table[u]


def _read_body(body, lineno, header, source):
    vals = np.empty((len(body), len(header)))
    for r, row in enumerate(body):
        ln = lineno[r + 1]
        if len(row) != len(header):
            raise InputError(f"{source}: row {ln} has {len(row)} fields, the header "
                             f"{len(header)}")
        for j, cell in enumerate(row):
            vals[r, j] = parse_cell(cell, f"{source}: row {ln}, column {header[j]!r}")
    return vals


def _check_range(m, q, lineno, source):
    lo, hi = actuator_range(m)
    out = (q < lo) | (q > hi)
    if np.any(out):
        deg = np.array([kd == "R" for kd in m.actuator_kinds])
        r, a = (int(v[0]) for v in np.nonzero(out))
        f = np.degrees if deg[a] else (lambda x: x)
        u = "deg" if deg[a] else "mm"
        raise InputError(f"{source}: row {lineno[r + 1]}, column "
                         f"{m.actuator_names[a]!r}: {f(q[r, a]):.6g} {u} is outside the "
                         f"actuator range [{f(lo[a]):.6g}, {f(hi[a]):.6g}] {u} ("
                         + ("its stroke in the model's [limits]"
                            if np.isfinite(m.limits[m.actuated[a]]).all() else
                            f"the range over the workspace, {RANGE_MARGIN:.0%} margin")
                         + ")" + _unit_hint(q[:, a], lo[a], hi[a], deg[a]))


def _unit_hint(col, lo, hi, angle):
    """"; the column looks like UNIT" when the whole column (as read: mm, rad) fits the
    range once read in that unit instead."""
    table = {"rad": 180 / np.pi} if angle else {u: f for u, f in LENGTH_UNITS.items()
                                                if f != 1.0}
    for unit, f in table.items():
        if np.all((col * f >= lo) & (col * f <= hi)):
            return (f"; the column looks like {unit}: declare it in the header "
                    f"('NAME [{unit}]') or with --units")
    return ""


def _check_repeats(m, q, lineno, source):
    # duplicate rows: the same commands twice (a copy-paste error, or a stuck logger)
    seen = {}
    for r, row in enumerate(q):
        key = tuple(np.round(row, 9))
        if key in seen:
            raise InputError(f"{source}: row {lineno[r + 1]} repeats the actuator values of "
                             f"row {lineno[seen[key] + 1]} (columns "
                             f"{', '.join(m.actuator_names)})")
        seen[key] = r


def parse_measurements(m, text: str, source: str = "measurements", check_range=True,
                       units=None, allow_repeats: bool = False):
    """Parse a measurement file's text. Returns dict(q (N, n_act) mm/rad, measured
    ((N, 4, 4) poses or (N, k, 3) points, mm), kind ("pose" | "point" | "points"), k,
    rows (the file row of each measurement)). Every defect raises InputError naming the
    row and the column. A UTF-8 byte-order mark is ignored. A header cell may declare its
    unit, ``x [m]``, ``rx [rad]`` (:data:`LENGTH_UNITS`, :data:`ANGLE_UNITS`); ``units``
    ("LENGTH,ANGLE") is the default of the others (mm,deg). ``allow_repeats``: the same
    commands may recur (validation files, for repeatability)."""
    import csv
    default = parse_units(units)
    text = text.lstrip("\ufeff")
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{source}: the file is empty (no header row)")
    rows = list(csv.reader([ln for _, ln in lines]))
    lineno = [i for i, _ in lines]
    where = f"{source}: header (row {lineno[0]})"
    header, cell_units = split_units([c.strip() for c in rows[0]], where)
    kind, k, ai, mi, mnames = _columns_kind(m, header, source, lineno[0])
    scale = np.array([_column_scale(m, c, u, default, where)
                      for c, u in zip(header, cell_units)])
    if not rows[1:]:
        raise InputError(f"{source}: no measurement rows after the header")
    vals = _read_body(rows[1:], lineno, header, source) * scale
    N = len(vals)
    q = vals[:, ai].copy()
    if check_range:
        _check_range(m, q, lineno, source)
    if not allow_repeats:
        _check_repeats(m, q, lineno, source)
    M = vals[:, mi]
    if kind == "pose":
        T = np.repeat(np.eye(4)[None], N, 0)
        T[:, :3, 3] = M[:, :3]
        T[:, :3, :3] = screw.exp_so3(M[:, 3:6])
        measured = T
    else:
        measured = M.reshape(N, k, 3)
    return dict(q=q, measured=measured, kind=kind, k=k,
                rows=np.array(lineno[1:]), columns=mnames)


def format_measurements(m, q, measured, comment: str = "") -> str:
    """The measurement file text of commands q (N, n_act) and measurements ((N, 4, 4)
    poses or (N, k, 3) points); the inverse of :func:`parse_measurements`."""
    q = np.asarray(q, float)
    measured = np.asarray(measured, float)
    deg = np.array([kd == "R" for kd in m.actuator_kinds])
    qo = q.copy()
    qo[:, deg] = np.degrees(qo[:, deg])
    if measured.shape[-2:] == (4, 4):
        cols = list(POSE_COLUMNS)
        M = np.concatenate([measured[:, :3, 3],
                            np.degrees(screw.log_so3(measured[:, :3, :3]))], 1)
    else:
        k = measured.shape[1]
        cols = ["x", "y", "z"] if k == 1 else [f"p{i}.{a}" for i in range(1, k + 1)
                                              for a in "xyz"]
        M = measured.reshape(len(q), -1)
    lines = [f"# {ln}" for ln in comment.splitlines()] if comment else []
    lines.append(",".join(list(m.actuator_names) + cols))
    for a, b in zip(qo, M):
        lines.append(",".join(f"{v:.10g}" for v in np.concatenate([a, b])))
    return "\n".join(lines) + "\n"


def identifiable_count(m, points=None, frame: str = "base", n: int = 64) -> int:
    """Rank of the identification Jacobian over a Sobol sample of W (n poses) for full
    poses (``points`` None) or the targets ``points`` (k, 3), in the base or an unknown
    frame: the number of parameters such measurements can determine at all."""
    from pkmerror.analysis import workspace
    from pkmerror.calibration.checks import RANK_SAMPLE, rank_sample
    X, ik = rank_sample(m) if n == RANK_SAMPLE else (workspace.sample(m, n, "sobol", 0), None)
    A, ok, _, _ = candidate_blocks(m, X, points, frame, DEFAULT_SIGMA, None, ik)
    A = A[ok].reshape(-1, A.shape[-1])
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.sum(s > RANK_RTOL * s[0]))


def cross_validate(m, q, measured, k: int, **kwargs) -> dict:
    """k-fold cross-validation: row i is in fold i mod k; each fold is predicted by a
    calibration on the others (``kwargs`` as for calibrate, check=False). Returns dict(k,
    before, after (pooled rms / max / p95 over every held-out row, mm), folds (rms after
    per fold, mm), errors_before / errors_after (N, k) of each row and target, mm)."""
    q = np.asarray(q, float)
    N = len(q)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 2 <= k <= N:
        raise InputError(f"cv: k must be an integer from 2 to the number of measurements "
                         f"({N}), got {k!r}")
    kwargs = dict(kwargs, check=False)
    meas = np.asarray(measured, float)
    eb, ea, folds = [None] * N, [None] * N, []
    for f in range(k):
        test = np.flatnonzero(np.arange(N) % k == f)
        keep = np.setdiff1d(np.arange(N), test)
        cal = calibrate(m, q[keep], meas[keep], **kwargs)
        v = validate(cal, q[test], meas[test])
        for j, i in enumerate(test):
            eb[i], ea[i] = v["errors_before"][j], v["errors_after"][j]
        folds.append(v["after"]["rms"])
    eb, ea = np.array(eb), np.array(ea)
    return dict(k=int(k), before=position_stats(eb), after=position_stats(ea), folds=folds,
                errors_before=eb, errors_after=ea)
