"""Kinematic calibration of closed-loop PKMs: identification on the exact model,
base parameters (identifiability), measurement planning.

The forward model is the exact FK with errors (:func:`pkmerror.kinematics.solve_fk`); the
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
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import errormodel, kinematics as kin, screw
from .errors import ConvergenceError, InputError

__all__ = ["calibrate", "Calibration", "load_calibration", "plan_measurements",
           "simulate_measurements", "information_criterion", "task_coordinates",
           "base_parameters", "parse_measurements", "format_measurements", "actuator_range",
           "identifiable_count", "DEFAULT_SIGMA"]

#: measurement noise std (mm per axis, rad per axis)
DEFAULT_SIGMA = (0.01, 2e-5)
#: rank threshold of the base-parameter analysis, relative to the largest |R_ii| of the QR
RANK_RTOL = 1e-10
_FD_STEP = {"length": 1e-3, "angle": 1e-5}       # mm, rad (central differences)


# --------------------------------------------------------------------------- helpers
def _prior_std(m, prior, names, check: bool = True) -> np.ndarray:
    """Prior std of each error in ``names`` (model units)."""
    idx = [m.error_names.index(n) for n in names]
    kinds = np.array(m.error_kinds)
    base = getattr(m, "tolerances", None)
    if base is None:
        full = np.where(kinds == "angle", np.radians(0.1), 0.1)
    else:
        full = np.asarray(base, dtype=float).reshape(-1)
        if full.size != m.n_errors:
            raise InputError(f"model tolerances have {full.size} values, expected {m.n_errors}")
    full = full.copy()
    if prior is not None:
        if isinstance(prior, dict):
            for k, v in prior.items():
                if k not in m.error_names:
                    raise InputError(f"prior: unknown error name {k!r} in model {m.name!r}")
                try:
                    full[m.error_names.index(k)] = float(v)
                except (TypeError, ValueError):
                    raise InputError(f"prior: the std of error {k!r} is not a number: "
                                     f"{v!r}") from None
        else:
            p = np.asarray(prior, dtype=float).reshape(-1)
            if p.size == m.n_errors:
                full = p.copy()
            elif p.size == len(names):
                full[idx] = p
            else:
                raise InputError(f"prior: expected {m.n_errors} or {len(names)} values, "
                                 f"got {p.size}")
    s = full[idx]
    bad = ~(np.isfinite(s) & (s > 0))
    if not check:
        bad = ~(np.isfinite(s) & (s >= 0))
    if np.any(bad):
        raise InputError(f"prior: the std of error {names[int(np.flatnonzero(bad)[0])]!r} "
                         f"must be a positive number, got {s[bad][0]}")
    return s


def _start(T, q, nt):
    """An IKSolution to warm-start solve_fk from configurations (T, q)."""
    N = T.shape[0]
    return kin.IKSolution(np.zeros((N, nt)), T, q, np.zeros(N))


def _rep(sol, k):
    return kin.IKSolution(np.repeat(sol.X, k, 0), np.repeat(sol.T_ee, k, 0),
                          np.repeat(sol.q, k, 0), np.repeat(sol.residual, k, 0))


def _pose_diff(Ta, Tb):
    """(dp, dth) (..., 6) of Ta relative to Tb: p_a - p_b, log(R_a R_b^T)."""
    dp = Ta[..., :3, 3] - Tb[..., :3, 3]
    dth = screw.log_so3(Ta[..., :3, :3] @ np.swapaxes(Tb[..., :3, :3], -1, -2))
    return np.concatenate([dp, dth], -1)


def task_coordinates(m, T, iters: int = 30) -> np.ndarray:
    """Task coordinates X (N, n_task) of EE poses T (N, 4, 4) of the nominal machine, by
    Gauss-Newton on ``task_pose(m, X)`` against T (finite-difference Jacobian in X)."""
    T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
    N, d = T.shape[0], len(m.task_names)
    X = np.repeat(np.asarray(m.home, float)[None], N, 0)
    L = m.length_scale
    w = np.array([1, 1, 1, L, L, L])
    h = np.where(np.array(m.task_kinds) == "angle", 1e-6, 1e-4)
    for _ in range(iters):
        T0 = kin.task_pose(m, X)
        r = _pose_diff(T, T0) * w
        J = np.empty((N, 6, d))
        for a in range(d):
            Xp = X.copy()
            Xp[:, a] += h[a]
            J[:, :, a] = _pose_diff(kin.task_pose(m, Xp), T0) * w / h[a]
        # least squares per pose (6 equations, n_task unknowns)
        Jt = np.swapaxes(J, 1, 2)
        dX = np.linalg.solve(Jt @ J, Jt @ r[..., None])[..., 0]
        X = X + dX
        if np.max(np.abs(dX)) < 1e-11:
            break
    return X


def _kabsch(A, B):
    """Rigid T (4x4) minimising sum |T a - b|^2 over point sets A, B (n, 3)."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return screw.make_transform(R, cb - R @ ca)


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
        return _pose_diff(meas, pred)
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
    st = _rep(_start(fk.T_ee, fk.q, len(m.task_names)), 2 * ns)
    sol = kin.solve_fk(m, qb, Gb, start=st)
    T = sol.T_ee.reshape(N, 2, ns, 4, 4)
    D = _pose_diff(T[:, 0], T[:, 1]) / (2 * h[:, None])         # (N, ns, 6)
    return np.swapaxes(D, 1, 2)


# The nominal FK and EMJM at the measured commands depend on (model, q) only; repeated
# calibrations from the same commands (noise studies, several subsets) reuse the last ones.
_NOMINAL_CACHE: dict = {}


def _cache_key(m, q, what):
    return (what, id(m), q.shape, q.tobytes())


def _cached(key, make, m):
    if key not in _NOMINAL_CACHE:
        if len(_NOMINAL_CACHE) >= 4:
            _NOMINAL_CACHE.pop(next(iter(_NOMINAL_CACHE)))
        _NOMINAL_CACHE[key] = (make(), m)      # holding m keeps its id from being reused
    return _NOMINAL_CACHE[key][0]


def _nominal_fk(m, q):
    return _cached(_cache_key(m, q, "fk"), lambda: kin.solve_fk(m, q), m)


def _nominal_pose_jacobian(pb, fk0):
    def make():
        X = task_coordinates(pb.m, fk0.T_ee)
        ik = kin.IKSolution(X, fk0.T_ee, fk0.q, np.zeros(len(X)), pb.m.actuated)
        return errormodel.emjm(pb.m, X, ik=ik, on_singular="raise")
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
        Treg = _kabsch(T0[:, :3, 3], pb.measured[:, :3, 3])
        # average rotation offset refines the orientation (positions may be near-collinear)
        dR = screw.log_so3(pb.measured[:, :3, :3] @ np.swapaxes(Treg[:3, :3] @ T0[:, :3, :3],
                                                                  -1, -2)).mean(0)
        Treg[:3, :3] = screw.exp_so3(dR) @ Treg[:3, :3]
        return Treg
    P0 = _predict(pb, T0, np.eye(4), np.zeros_like(pb.points))
    return _kabsch(P0.reshape(-1, 3), pb.measured.reshape(-1, 3))


def _apply(theta_reg, Treg):
    rho, phi = theta_reg[:3], theta_reg[3:]
    E = screw.exp_so3(phi)
    out = np.eye(4)
    out[:3, :3] = E @ Treg[:3, :3]
    out[:3, 3] = E @ Treg[:3, 3] + rho
    return out


def _solve(pb, max_iter, tol=1e-6):
    m = pb.m
    ns = len(pb.sel)
    S = pb.scale()
    P = pb.priored().astype(float)
    w = pb.whiten()
    nominal = _nominal_fk(m, pb.q)
    fk0 = kin.solve_fk(m, pb.q, pb.g_fixed, start=_start(nominal.T_ee, nominal.q,
                                                          len(m.task_names))) \
        if np.any(pb.g_fixed) else nominal
    Treg = _initial_registration(pb, fk0.T_ee)
    d = np.zeros((0 if pb.points is None else len(pb.points), 3))
    g_s = pb.g_fixed[pb.sel].copy()          # start: the fixed values (zeros by default)
    u = g_s / pb.prior                        # scaled state of the priored parameters
    fk = fk0
    Jnom = _nominal_pose_jacobian(pb, nominal) if pb.jacobian == "nominal" else None

    def cost_of(fk_, Treg_, d_, u_s, u_p):
        pred_ = _predict(pb, fk_.T_ee, Treg_, d_)
        r_ = _residual(pb, pb.measured, pred_) * w
        return float(np.sum(r_ ** 2) + np.sum(u_s ** 2) + np.sum(u_p ** 2)), r_, pred_

    up = d.reshape(-1) / pb.point_sigma
    cost, r, pred = cost_of(fk, Treg, d, u, up if pb.n_pts else np.zeros(0))
    r_before = r / w
    lam = 0.0
    history = [cost]
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        Jp = Jnom if Jnom is not None else _fd_pose_jacobian(pb, pb.g_full(g_s), fk)
        J = _jac_rows(pb, Jp, fk.T_ee, Treg, d, pred)               # (N, rows, p)
        A = (J * w[None, :, None]).reshape(-1, pb.n_par) * S        # whitened, scaled
        b = r.reshape(-1)
        state = np.concatenate([u, np.zeros(pb.n_reg), up if pb.n_pts else []])
        H = A.T @ A + np.diag(P)
        grad = A.T @ b - P * state
        accepted = False
        for _ in range(8):                       # LM: raise the damping until the cost falls
            du = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), grad)
            u_new = u + du[:ns]
            Treg_new = _apply(du[ns:ns + pb.n_reg] * S[ns:ns + pb.n_reg], Treg) \
                if pb.n_reg else Treg
            up_new = (up + du[ns + pb.n_reg:]) if pb.n_pts else up
            d_new = up_new.reshape(-1, 3) * pb.point_sigma if pb.n_pts else d
            g_new = u_new * pb.prior
            try:
                fk_new = _fk(pb, pb.g_full(g_new), _start(fk.T_ee, fk.q, len(m.task_names)))
                c_new, r_new, pred_new = cost_of(fk_new, Treg_new, d_new, u_new,
                                                 up_new if pb.n_pts else np.zeros(0))
            except ConvergenceError:
                c_new = np.inf
            # a rise at the level of rounding is no rise (the FK solves to ~1e-10 mm)
            if c_new <= cost * (1 + 1e-10):
                accepted = True
                break
            lam = max(1e-3, lam * 10)
        if not accepted:
            if it == 1 and not np.isfinite(c_new):
                raise ConvergenceError(f"calibration: the exact FK of {m.name!r} fails at "
                                       f"every step from the start; check the measurements")
            converged = True                     # no descent left: at the minimum
            break
        lam = lam / 10 if lam >= 1e-2 else 0.0
        step = float(np.max(np.abs(du)))
        drop = cost - c_new
        u, Treg, up, d, fk, cost, r, pred = u_new, Treg_new, up_new, d_new, fk_new, c_new, \
            r_new, pred_new
        g_s = g_new
        history.append(cost)
        if step < tol or drop <= 1e-7 * cost:       # a chi^2 change far below 1
            converged = True
            break
    # posterior at the solution (Jacobian of the exact model there)
    Jp = Jnom if Jnom is not None else _fd_pose_jacobian(pb, pb.g_full(g_s), fk)
    J = _jac_rows(pb, Jp, fk.T_ee, Treg, d, pred)
    A = (J * w[None, :, None]).reshape(-1, pb.n_par) * S
    H = A.T @ A + np.diag(P)
    Cu = np.linalg.inv(H)
    cov = Cu * S[:, None] * S[None, :]
    # base-parameter analysis on the first-order (nominal EMJM) Jacobian
    Jn = Jnom if Jnom is not None else _nominal_pose_jacobian(pb, nominal)
    An = (_jac_rows(pb, Jn, fk.T_ee, Treg, d, pred) * w[None, :, None]).reshape(-1, pb.n_par) * S
    return dict(g_s=g_s, Treg=Treg, d=d, fk=fk, r_before=r_before, r_after=r / w, cov=cov,
                A=A, A_nom=An, scale=S, iterations=it, converged=converged, history=history,
                cost=cost)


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
            ds[f"res_{v}"] = (("measurement", "component"), self.residuals[v].values)
        ds = ds.assign_coords(component=list(self.residuals["component"].values))
        for k, v in self.info.items():
            if isinstance(v, (int, float, str, np.integer, np.floating)):
                ds.attrs[k] = v
        ds.attrs["rank"] = int(self.identifiability.attrs["rank"])
        ds.attrs["combinations"] = json.dumps(self.combinations)
        ds.attrs["model_name"] = m.name
        ds.attrs["model_source"] = str(m.source)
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
    """A :class:`Calibration` saved by :meth:`Calibration.save`; ``model`` defaults to
    the model the file names (built-in name or path)."""
    import xarray as xr
    from .model import load_model
    path = Path(path)
    try:
        ds = xr.load_dataset(path, engine="h5netcdf")
    except (OSError, ValueError) as exc:
        raise InputError(f"calibration {str(path)!r} cannot be read: {exc}") from None
    if "value" not in ds or "registration" not in ds:
        raise InputError(f"calibration {str(path)!r} is not a pkmerror calibration file")
    if model is None:
        src = ds.attrs.get("model_source", ds.attrs.get("model_name"))
        try:
            model = load_model(src)
        except Exception:
            model = load_model(ds.attrs.get("model_name"))
    names = [str(e) for e in ds["error"].values]
    if tuple(names) != tuple(model.error_names):
        raise InputError(f"calibration {str(path)!r} was made for other errors than those of "
                         f"model {model.name!r}")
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
            res[v[4:]] = (("measurement", "component"), ds[v].values)
    pts = ds["points"].values if "points" in ds else None
    info = {k: (v.item() if hasattr(v, "item") and np.ndim(v) == 0 else v)
            for k, v in ds.attrs.items()}
    combos = json.loads(info.pop("combinations", "[]"))
    return Calibration(model, errors, ds["registration"].values, pts, cov, idn, res, info,
                       combos)


# --------------------------------------------------------------------------- calibrate
def _check_inputs(m, q, measured, points):
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != m.n_actuators:
        raise InputError(f"q must have shape (N, {m.n_actuators}) ({', '.join(m.actuator_names)})"
                         f", got {q.shape}")
    meas = np.asarray(measured, dtype=float)
    N = q.shape[0]
    if points is None:
        if meas.shape != (N, 4, 4):
            raise InputError(f"measured must have shape ({N}, 4, 4) for full poses, got "
                             f"{meas.shape}")
    else:
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if meas.shape != (N, len(points), 3):
            raise InputError(f"measured must have shape ({N}, {len(points)}, 3) for "
                             f"{len(points)} target(s), got {meas.shape}")
    for what, a in (("q", q), ("measured", meas)):
        bad = ~np.isfinite(a.reshape(N, -1)).all(1)
        if np.any(bad):
            raise InputError(f"{what}: measurement {int(np.flatnonzero(bad)[0])} is not finite")
    return q, meas, points


def calibrate(m, q, measured, *, points=None, frame: str = "base", sigma=DEFAULT_SIGMA,
              prior=None, errors=None, identify_points: bool = False, max_iter: int = 50,
              point_sigma: float = 0.5, jacobian: str = "nominal") -> Calibration:
    """Identify the geometric errors of the machine from measurements at N poses.

    ``q`` (N, n_act) commands (mm, rad); ``measured``: (N, 4, 4) EE poses when ``points`` is
    None, else (N, k, 3) positions of the k targets whose nominal EE coordinates are
    ``points`` (k, 3), mm, in the instrument frame. ``frame``: "base" (the instrument frame
    is the base frame) or "unknown" (its registration is identified too). ``sigma``:
    noise std (mm per axis, rad per axis). ``prior``: per-error std (dict, (n,) or
    (n_s,)); default the model's tolerances, else 0.1 mm / 0.1 deg. ``errors``: names of
    the errors to identify (default all; the others stay at 0). ``identify_points``: also
    the target offsets, prior std ``point_sigma`` mm. ``jacobian``: "exact" (central
    differences of the exact FK at every iterate) or "nominal" (the nominal EMJM).
    """
    if frame not in ("base", "unknown"):
        raise InputError(f"frame must be 'base' or 'unknown', got {frame!r}")
    if jacobian not in ("exact", "nominal"):
        raise InputError(f"jacobian must be 'exact' or 'nominal', got {jacobian!r}")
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
    q, meas, points = _check_inputs(m, q, measured, points)
    if errors is None:
        # every named error, except those whose prior std is exactly 0: held at 0 (the
        # convention of the tolerances elsewhere in pkmerror)
        full = _prior_std(m, prior, m.error_names, check=False)
        names = tuple(n for n, sd in zip(m.error_names, full) if sd != 0)
    else:
        names = tuple(errors)
    for n in names:
        if n not in m.error_names:
            raise InputError(f"errors: unknown error name {n!r} in model {m.name!r}")
    if len(set(names)) != len(names):
        raise InputError("errors: an error is named twice")
    sel = np.array([m.error_names.index(n) for n in names], dtype=int)
    pb = _Problem(m, q, meas, points, frame, (sp, sr), names, sel, np.zeros(m.n_errors),
                  _prior_std(m, prior, names), identify_points, float(point_sigma), jacobian)
    sol = _solve(pb, max_iter)
    return _result(pb, sol)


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


def _candidate_blocks(m, X, points, frame, sigma, prior):
    """Whitened, prior-scaled identification rows (N, rows, p) at nominal poses X."""
    ik = kin.solve_ik(m, X)
    J = errormodel.emjm(m, X, ik=ik, on_singular="flag")
    ok = np.isfinite(J).all(axis=(1, 2))
    names = tuple(m.error_names)
    pb = _Problem(m, ik.actuators, None, None if points is None else
                  np.asarray(points, float).reshape(-1, 3), frame, sigma, names,
                  np.arange(m.n_errors), np.zeros(m.n_errors), _prior_std(m, prior, names),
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
    """The candidate poses the machine reaches (W, loops, joint limits); at least n."""
    from .reach import reach
    ok = reach(m, Xc)[1]
    if ok.sum() < n:
        raise InputError(f"only {int(ok.sum())} of {len(Xc)} candidates are reachable "
                         f"(workspace, loops, joint limits) for n = {n}")
    return Xc[ok]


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
    from . import workspace
    if criterion not in CRITERIA:
        raise InputError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if frame not in ("base", "unknown"):
        raise InputError(f"frame must be 'base' or 'unknown', got {frame!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n must be an integer >= 1, got {n!r}")
    if candidates < n:
        raise InputError(f"candidates ({candidates}) must be >= n ({n})")
    Xc = _reachable(m, workspace.sample(m, candidates, "sobol", seed), n)
    A, ok, priored, ik = _candidate_blocks(m, Xc, points, frame, sigma, prior)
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
    mask = np.zeros(len(Xc), bool)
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
#: actuator ranges: the range over the workspace widened by this fraction of its span
RANGE_MARGIN = 0.05


def actuator_range(m, n: int = 1024):
    """(lower, upper) (n_act,) of the actuator values over W (IK at a Sobol sample and the
    corners of the task box), widened by RANGE_MARGIN of the span on each side; mm / rad.
    An actuator with a stroke in the model's ``[limits]`` has that stroke instead."""
    lo, hi = _actuator_range(m, n)
    lim = m.limits[list(m.actuated)]
    return (np.where(np.isfinite(lim[:, 0]), lim[:, 0], lo),
            np.where(np.isfinite(lim[:, 1]), lim[:, 1], hi))


@lru_cache(maxsize=8)
def _actuator_range(m, n):
    from itertools import product
    from . import workspace
    lo, hi = m.workspace_lower, m.workspace_upper
    corners = np.array(list(product(*zip(lo, hi))), dtype=float)
    X = np.concatenate([workspace.sample(m, n, "sobol", 0), corners])
    q = kin.solve_ik(m, X, check=False).actuators
    a, b = q.min(0), q.max(0)
    span = np.maximum(b - a, 1e-9)
    return a - RANGE_MARGIN * span, b + RANGE_MARGIN * span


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


def parse_measurements(m, text: str, source: str = "measurements", check_range=True):
    """Parse a measurement file's text. Returns dict(q (N, n_act) mm/rad, measured
    ((N, 4, 4) poses or (N, k, 3) points, mm), kind ("pose" | "point" | "points"), k,
    rows (the file row of each measurement)). Every defect raises InputError naming the
    row and the column."""
    import csv
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{source}: the file is empty (no header row)")
    rows = list(csv.reader([ln for _, ln in lines]))
    lineno = [i for i, _ in lines]
    header = [c.strip() for c in rows[0]]
    kind, k, ai, mi, mnames = _columns_kind(m, header, source, lineno[0])
    body = rows[1:]
    if not body:
        raise InputError(f"{source}: no measurement rows after the header")
    N = len(body)
    vals = np.empty((N, len(header)))
    for r, row in enumerate(body):
        ln = lineno[r + 1]
        if len(row) != len(header):
            raise InputError(f"{source}: row {ln} has {len(row)} fields, the header "
                             f"{len(header)}")
        for j, cell in enumerate(row):
            vals[r, j] = parse_cell(cell, f"{source}: row {ln}, column {header[j]!r}")
    deg = np.array([kd == "R" for kd in m.actuator_kinds])
    q = vals[:, ai].copy()
    q[:, deg] = np.radians(q[:, deg])
    if check_range:
        lo, hi = actuator_range(m)
        out = (q < lo) | (q > hi)
        if np.any(out):
            r, a = (int(v[0]) for v in np.nonzero(out))
            f = np.degrees if deg[a] else (lambda x: x)
            u = "deg" if deg[a] else "mm"
            raise InputError(f"{source}: row {lineno[r + 1]}, column "
                             f"{m.actuator_names[a]!r}: {f(q[r, a]):.6g} {u} is outside the "
                             f"actuator range [{f(lo[a]):.6g}, {f(hi[a]):.6g}] {u} ("
                             + ("its stroke in the model's [limits]"
                                if np.isfinite(m.limits[m.actuated[a]]).all() else
                                f"the range over the workspace, {RANGE_MARGIN:.0%} margin")
                             + ")")
    # duplicate rows: the same commands twice (a copy-paste error, or a stuck logger)
    seen = {}
    for r in range(N):
        key = tuple(np.round(vals[r, ai], 9))
        if key in seen:
            raise InputError(f"{source}: row {lineno[r + 1]} repeats the actuator values of "
                             f"row {lineno[seen[key] + 1]} (columns "
                             f"{', '.join(m.actuator_names)})")
        seen[key] = r
    M = vals[:, mi]
    if kind == "pose":
        T = np.repeat(np.eye(4)[None], N, 0)
        T[:, :3, 3] = M[:, :3]
        T[:, :3, :3] = screw.exp_so3(np.radians(M[:, 3:6]))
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
    from . import workspace
    X = workspace.sample(m, n, "sobol", 0)
    A, ok, _, _ = _candidate_blocks(m, X, points, frame, DEFAULT_SIGMA, None)
    A = A[ok].reshape(-1, A.shape[-1])
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.sum(s > RANK_RTOL * s[0]))
