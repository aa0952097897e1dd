"""The built-in machines: each against an independent closed form written here (textbook
kinematics in plain numpy, nothing from pkmerror's kinematics), each validated against its
exact model, and a smoke run of the whole study on every one (small samples).
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import fsolve
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.analysis import validation
from pkmerror.core.model import MACHINES
from fakes import rx, ry, rz

BUILTINS = sorted(p.stem for p in MACHINES.glob("*.toml"))
NEW = ["hexapod", "tricept", "exechon", "delta", "rps3", "planar3rrr", "fivebar"]
DEG = np.pi / 180


def random_poses(m, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return np.vstack([m.home, lo + rng.random((n, lo.size)) * (hi - lo)])


@pytest.fixture(scope="module")
def models():
    return {n: pe.load_model(n) for n in BUILTINS}


# --------------------------------------------------------------------------- the library
def test_at_least_seven_builtins_listed_by_models_command():
    from pkmerror.cli.base import app
    r = CliRunner().invoke(app, ["models"])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    names = [ln.split()[0] for ln in lines[1:]]
    assert set(NEW + ["pkmt5", "prs3"]) <= set(names) and len(names) == len(BUILTINS) >= 9
    hexa = next(ln for ln in lines if ln.split()[0] == "hexapod").split()
    assert hexa[1:3] == ["6", "42"] and "Gough-Stewart" in " ".join(hexa[3:])


@pytest.mark.parametrize("name", NEW)
def test_builtin_has_reference_tolerances_and_error_docs(models, name):
    m = models[name]
    assert m.reference and m.title != m.name
    assert "tolerances" in m.raw and m.tolerances.shape == (m.n_errors,)
    default = np.where(np.array(m.error_kinds) == "angle", 0.1 * DEG, 0.1)
    assert np.any(m.tolerances != default)            # the file's table took effect
    assert all(m.error_docs), [n for n, d in zip(m.error_names, m.error_docs) if not d]
    assert m.n_actuators == len(m.task_names)


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_validates_against_its_exact_model(models, name):
    """EMJM = central differences of exact FK, and |nonlinear - linear| ~ s^2."""
    res = validation.validate(models[name], n_poses=6, seed=1)
    assert res["worst_rel"] <= 1e-6
    assert abs(res["slope_position"] - 2) <= 0.01
    assert abs(res["slope_orientation"] - 2) <= 0.01


@pytest.mark.parametrize("name", BUILTINS)
def test_study_smoke(models, name):
    from pkmerror.analysis import study
    st = study.run_study(models[name], n_samples=64, monte_carlo=8, validate_poses=2,
                         grid=(5, 4), top=min(5, models[name].n_errors // 3))
    assert np.all(np.isfinite(st.J))
    share = st.variance["share"].values if "share" in st.variance else None
    if share is not None:
        assert np.isfinite(share).all()


# --------------------------------------------------------------------------- hexapod
def hexapod_geometry(m):
    p = m.parameters
    th = [-p["ta"], p["ta"], 120 * DEG - p["ta"], 120 * DEG + p["ta"], 240 * DEG - p["ta"],
          240 * DEG + p["ta"]]
    ph = [p["tb"] - 60 * DEG, 60 * DEG - p["tb"], 60 * DEG + p["tb"], 180 * DEG - p["tb"],
          180 * DEG + p["tb"], 300 * DEG - p["tb"]]
    a = np.array([[p["ra"] * np.cos(t), p["ra"] * np.sin(t), 0] for t in th])
    b = np.array([[p["rb"] * np.cos(t), p["rb"] * np.sin(t), 0] for t in ph])
    return a, b


def rpy(X):
    """xyz-rpy: R = Rx(alpha) Ry(beta) Rz(gamma), moving axes."""
    return rx(X[3]) @ ry(X[4]) @ rz(X[5])


def test_hexapod_ik_is_the_leg_length_formula(models):
    m = models["hexapod"]
    a, b = hexapod_geometry(m)
    X = random_poses(m, 30, seed=3)
    q = pe.inverse_kinematics(m, X)
    for x, qi in zip(X, q):
        l_ref = np.linalg.norm(x[:3] + b @ rpy(x).T - a, axis=1)     # |p + R b_i - a_i|
        np.testing.assert_allclose(qi, l_ref, rtol=0, atol=1e-9)


@functools.lru_cache(maxsize=None)
def builtin(name):
    return pe.load_model(name)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6))
def test_hexapod_ik_formula_over_random_poses(u):
    m = builtin("hexapod")
    a, b = hexapod_geometry(m)
    x = m.workspace_lower + np.array(u) * (m.workspace_upper - m.workspace_lower)
    q = pe.inverse_kinematics(m, x)
    np.testing.assert_allclose(q, np.linalg.norm(x[:3] + b @ rpy(x).T - a, axis=1), atol=1e-9)


def _hexapod_exact_fk(a, b, lengths, p0, R0):
    """Newton on the six leg lengths |p + R b_i - a_i| = l_i; R = exp(w) R0. Plain numpy."""
    def f(u):
        R = Rotation.from_rotvec(u[3:]).as_matrix() @ R0
        return np.linalg.norm(u[:3] + b @ R.T - a, axis=1) - lengths
    u = np.concatenate([p0, np.zeros(3)])
    for _ in range(30):
        r = f(u)
        if np.max(np.abs(r)) < 1e-12:
            break
        Jn = np.column_stack([(f(u + h) - f(u - h)) / 2e-6 for h in 1e-6 * np.eye(6)])
        u = u - np.linalg.solve(Jn, r)
    return u[:3], Rotation.from_rotvec(u[3:]).as_matrix() @ R0


def test_hexapod_emjm_matches_an_independent_exact_model(models):
    """Perturbed a_i (base axes), b_i (platform axes) and leg offsets; commanded lengths
    held: central differences of the textbook exact FK against pkmerror's EMJM."""
    m = models["hexapod"]
    a, b = hexapod_geometry(m)
    X = np.array([20.0, -35.0, 530.0, 6 * DEG, -4 * DEG, 8 * DEG])
    p0, R0 = X[:3], rpy(X)
    q = np.linalg.norm(p0 + b @ R0.T - a, axis=1)
    J = pe.emjm(m, X)
    h = 1e-3
    Jfd = np.zeros((6, 42))
    for k in range(42):
        cols = []
        for s in (h, -h):
            da, db, dl = np.zeros((6, 3)), np.zeros((6, 3)), np.zeros(6)
            leg, j = divmod(k, 7)              # per leg: A.x A.y A.z leg.zero B.x B.y B.z
            if j < 3:
                da[leg, j] = s
            elif j == 3:
                dl[leg] = s
            else:
                db[leg, j - 4] = s
            p, R = _hexapod_exact_fk(a + da, b + db, q + dl, p0, R0)
            cols.append(np.concatenate([p - p0, Rotation.from_matrix(R @ R0.T).as_rotvec()]))
        Jfd[:, k] = (cols[0] - cols[1]) / (2 * h)
    assert m.error_names[:7] == ("L1.A.x", "L1.A.y", "L1.A.z", "L1.leg.zero", "L1.B.x",
                                 "L1.B.y", "L1.B.z")
    np.testing.assert_allclose(J, Jfd, rtol=0, atol=1e-8 * np.abs(J).max())


# --------------------------------------------------------------------------- tricept
def test_tricept_against_siciliano_closed_form(models):
    """The central UP leg fixes the orientation: u = p/|p| = Rx(pi) Rx(q1) Ry(q2) e_z,
    R = Rx(q1) Ry(-q2); then l_i = |p + R b_i - a_i|."""
    m = models["tricept"]
    P = m.parameters
    X = random_poses(m, 20, seed=4)
    ik = pe.solve_ik(m, X)
    for x, T, q in zip(X, ik.T_ee, ik.actuators):
        u = x / np.linalg.norm(x)
        q2 = np.arcsin(u[0])
        q1 = np.arctan2(u[1], -u[2])
        R = rx(q1) @ ry(-q2)
        ang = [0, 120 * DEG, 240 * DEG]
        a = np.array([[P["ra"] * np.cos(t), P["ra"] * np.sin(t), 0] for t in ang])
        b = np.array([[P["rp"] * np.cos(t), P["rp"] * np.sin(t), 0] for t in ang])
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], x, atol=1e-9)
        np.testing.assert_allclose(q, np.linalg.norm(x + b @ R.T - a, axis=1), atol=1e-9)


# --------------------------------------------------------------------------- delta
def test_delta_against_the_clavel_ik(models):
    """Arm i in its own plane: (rb + l1 cos t - ex)^2 + ey^2 + (-l1 sin t - ez)^2 = l2^2 with
    e = Rz(-phi_i) p + (rp, 0, 0): A cos t + B sin t = C, elbow-out root."""
    m = models["delta"]
    P = m.parameters
    X = random_poses(m, 30, seed=5)
    q = pe.inverse_kinematics(m, X)
    for x, qi in zip(X, q):
        ref = []
        for phi in (0, 120 * DEG, 240 * DEG):
            e = rz(-phi) @ x + [P["rp"], 0, 0]
            A = 2 * P["l1"] * (P["rb"] - e[0])
            B = 2 * P["l1"] * e[2]
            C = P["l2"] ** 2 - P["l1"] ** 2 - (P["rb"] - e[0]) ** 2 - e[1] ** 2 - e[2] ** 2
            ref.append(np.arctan2(B, A) + np.arccos(C / np.hypot(A, B)))
        np.testing.assert_allclose(qi, ref, atol=1e-9)
    # the parallelograms hold the orientation
    np.testing.assert_allclose(pe.solve_ik(m, X).T_ee[:, :3, :3], np.tile(np.eye(3), (31, 1, 1)),
                               atol=1e-12)


# --------------------------------------------------------------------------- rps3, exechon
def _xyab(x, y, z, alpha, beta, gamma):
    return np.array([x, y, z]), ry(beta) @ rx(alpha) @ rz(gamma)


def _gamma(R, alpha, beta):
    Rz_ = (ry(beta) @ rx(alpha)).T @ R
    return np.arctan2(Rz_[1, 0], Rz_[0, 0])


def test_rps3_against_lee_shah_constraints(models):
    """Each S centre stays in its leg's radial plane: (p + R b_i) . t_i = 0, t_i tangent; x, y,
    gamma solved here by fsolve; then l_i = |p + R b_i - a_i|."""
    m = models["rps3"]
    P = m.parameters
    ang = [0, 120 * DEG, 240 * DEG]
    a = np.array([[P["ra"] * np.cos(t), P["ra"] * np.sin(t), 0] for t in ang])
    b = np.array([[P["rp"] * np.cos(t), P["rp"] * np.sin(t), 0] for t in ang])
    t = np.array([[-np.sin(v), np.cos(v), 0] for v in ang])
    X = random_poses(m, 15, seed=6)
    ik = pe.solve_ik(m, X)
    for (z, al, be), T, q in zip(X, ik.T_ee, ik.actuators):
        def cons(u):
            p, R = _xyab(u[0], u[1], z, al, be, u[2])
            return np.einsum("ij,ij->i", p + b @ R.T, t)
        u = fsolve(cons, np.zeros(3), xtol=1e-12)
        p, R = _xyab(u[0], u[1], z, al, be, u[2])
        np.testing.assert_allclose(T[:3, 3], p, atol=1e-8)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-10)
        np.testing.assert_allclose(q, np.linalg.norm(p + b @ R.T - a, axis=1), atol=1e-8)


def test_exechon_against_bi_jin_constraints(models):
    """Legs 1, 2 and the platform's y' axis stay in a plane through the base x axis: y'.e_x = 0
    and p.y' = 0; B3 stays in the plane through A3 normal to x': (p + f y' - b e_y).x' = 0."""
    m = models["exechon"]
    P = m.parameters
    X = random_poses(m, 15, seed=7)
    ik = pe.solve_ik(m, X)
    ex, ey = np.eye(3)[0], np.eye(3)[1]
    for (z, al, be), T, q in zip(X, ik.T_ee, ik.actuators):
        def cons(u):
            p, R = _xyab(u[0], u[1], z, al, be, u[2])
            xp, yp = R[:, 0], R[:, 1]
            return [yp @ ex, p @ yp, (p + P["f"] * yp - P["b"] * ey) @ xp]
        u = fsolve(cons, np.zeros(3), xtol=1e-12)
        p, R = _xyab(u[0], u[1], z, al, be, u[2])
        np.testing.assert_allclose(T[:3, 3], p, atol=1e-8)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-10)
        A = np.array([[-P["a"], 0, 0], [P["a"], 0, 0], [0, P["b"], 0]])
        B = np.array([[-P["e"], 0, 0], [P["e"], 0, 0], [0, P["f"], 0]])
        np.testing.assert_allclose(q, np.linalg.norm(p + B @ R.T - A, axis=1), atol=1e-8)


# --------------------------------------------------------------------------- planar
def test_planar3rrr_against_the_triangle_ik(models):
    """theta_i = atan2(C_i - A_i) - acos((l1^2 + d^2 - l2^2) / (2 l1 d)), measured in leg i's
    frame (turned by 120 (i-1) deg); C_i = p + R(phi) c_i."""
    m = models["planar3rrr"]
    P = m.parameters
    X = random_poses(m, 30, seed=8)
    q = pe.inverse_kinematics(m, X)
    for (x, y, phi), qi in zip(X, q):
        ref = []
        for k in range(3):
            psi = 120 * DEG * k
            A = P["ra"] * np.array([np.cos(psi), np.sin(psi)])
            C = np.array([x, y]) + P["rp"] * np.array([np.cos(psi + phi), np.sin(psi + phi)])
            v = C - A
            d = np.linalg.norm(v)
            th = np.arctan2(v[1], v[0]) - np.arccos((P["l1"] ** 2 + d ** 2 - P["l2"] ** 2)
                                                    / (2 * P["l1"] * d))
            ref.append(th - psi)
        # equal angles (the joint values are not wrapped)
        np.testing.assert_allclose(np.angle(np.exp(1j * (qi - np.array(ref)))), 0, atol=1e-9)


def test_fivebar_against_the_triangle_ik(models):
    m = models["fivebar"]
    P = m.parameters
    X = random_poses(m, 30, seed=9)
    q = pe.inverse_kinematics(m, X)
    for x, qi in zip(X, q):
        ref = []
        for sx, elbow in ((-1.0, 1.0), (1.0, -1.0)):      # LA at (-d, 0), LB at (d, 0)
            v = x - [sx * P["d"], 0.0]
            r = np.linalg.norm(v)
            ref.append(np.arctan2(v[1], v[0]) + elbow * np.arccos(
                (P["l1"] ** 2 + r ** 2 - P["l2"] ** 2) / (2 * P["l1"] * r)))
        np.testing.assert_allclose(qi, ref, atol=1e-9)
