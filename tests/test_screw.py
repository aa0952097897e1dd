"""Tests of the screw layer (``pkmerror.core.screw``).

Three kinds of checks, all on random batched inputs (fixed seeds):

- algebraic identities of SE(3) / se(3) (inverse pairs, homomorphisms, dualities);
- physical identities (point velocities, forces through a point, reciprocity);
- agreement with independent implementations: ``scipy.linalg.expm`` and Pinocchio.

Conventions under test: twists ``(v, w)``, wrenches ``(f, m)``, both at the same reference
point, and the reciprocal product is the plain dot product of the two 6-vectors.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pkmerror.core import screw as sc

try:        # Pinocchio (pin), the independent check: only its comparisons need it
    import pinocchio as pin
except ImportError:
    pin = None
needs_pin = pytest.mark.skipif(pin is None, reason="the comparison with Pinocchio needs pin")

SHAPES = [(), (7,), (3, 4)]
SHAPE_IDS = ["scalar", "7", "3x4"]
ATOL = 1e-12

HYP = settings(max_examples=60, deadline=None, derandomize=True)


# --------------------------------------------------------------------------- helpers
def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def rand_axis(rng, shape=()):
    return unit(rng.normal(size=shape + (3,)))


def rand_rotvec(rng, shape=(), max_angle=np.pi - 1e-2):
    return rand_axis(rng, shape) * rng.uniform(0.0, max_angle, size=shape)[..., None]


def rand_twist(rng, shape=(), scale=100.0, max_angle=np.pi - 1e-2):
    """Twist with a translation in mm-like magnitudes and an angle below ``max_angle``."""
    v = rng.normal(scale=scale, size=shape + (3,))
    return np.concatenate([v, rand_rotvec(rng, shape, max_angle)], axis=-1)


def rand_transform(rng, shape=(), scale=100.0):
    R = sc.exp_so3(rand_rotvec(rng, shape, max_angle=np.pi))
    return sc.make_transform(R, rng.normal(scale=scale, size=shape + (3,)))


def mv(M, x):
    """Batched matrix-vector product."""
    return np.einsum("...ij,...j->...i", M, x)


def assert_rotation(R, atol=1e-12):
    I = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), I, atol=atol)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=atol)


def assert_transform(T, atol=1e-12):
    assert T.shape[-2:] == (4, 4)
    assert_rotation(T[..., :3, :3], atol)
    np.testing.assert_array_equal(T[..., 3, :3], 0.0)
    np.testing.assert_array_equal(T[..., 3, 3], 1.0)


def same_rotvec(w1, w2, atol):
    """Rotation vectors equal, allowing w -> -w when the angle is pi (both are valid logs)."""
    d = np.abs(w1 - w2).max(axis=-1)
    d_flip = np.abs(w1 + w2).max(axis=-1)
    at_pi = np.abs(np.linalg.norm(w2, axis=-1) - np.pi) < 1e-9
    return np.all(np.where(at_pi, np.minimum(d, d_flip), d) <= atol)


def se3_series_V(w, n=12):
    """Left Jacobian V = sum K^k / (k+1)! by its series (accurate for small |w|)."""
    K = sc.hat(w)
    V = np.zeros(K.shape) + np.eye(3)
    P = np.zeros(K.shape) + np.eye(3)
    fact = 1.0
    for k in range(1, n):
        P = P @ K
        fact *= k + 1
        V = V + P / fact
    return V


def to_pin(T):
    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def projector(B):
    """Orthogonal projector onto the column span of B (..., 6, k)."""
    Q, _ = np.linalg.qr(B)
    return Q @ np.swapaxes(Q, -1, -2)


vec3 = arrays(np.float64, 3, elements=st.floats(-4.0, 4.0, allow_nan=False, allow_subnormal=False))
vec6 = arrays(
    np.float64, 6, elements=st.floats(-200.0, 200.0, allow_nan=False, allow_subnormal=False)
)


# --------------------------------------------------------------------------- hat / vee
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_hat_vee_inverse_and_cross(shape):
    rng = np.random.default_rng(1)
    w = rng.normal(size=shape + (3,))
    x = rng.normal(size=shape + (3,))
    K = sc.hat(w)
    assert K.shape == shape + (3, 3)
    np.testing.assert_allclose(K, -np.swapaxes(K, -1, -2), atol=0)
    np.testing.assert_allclose(sc.vee(K), w, atol=0)
    np.testing.assert_allclose(mv(K, x), np.cross(w, x), atol=ATOL)
    # vee uses only the skew part
    S = rng.normal(size=shape + (3, 3))
    np.testing.assert_allclose(sc.vee(K + S + np.swapaxes(S, -1, -2)), w, atol=ATOL)
    # hat(R w) == R hat(w) R^T
    R = sc.exp_so3(rand_rotvec(rng, shape))
    np.testing.assert_allclose(sc.hat(mv(R, w)), R @ K @ np.swapaxes(R, -1, -2), atol=ATOL)


def test_pose_difference_recovers_a_known_offset():
    """Ta = (exp(hat w) R_b, p_b + d): pose_difference(Ta, Tb) = (d, w), |w| < pi, with the
    exponential by scipy's expm of the written-out skew matrix; broadcast over a batch."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        w, d = rand_rotvec(rng), rng.normal(scale=50, size=3)
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        Rb = scipy.linalg.expm(np.array([[0, -1, 2], [1, 0, -3], [-2, 3, 0]]) * rng.normal())
        pb = rng.normal(scale=300, size=3)
        Tb, Ta = np.eye(4), np.eye(4)
        Tb[:3, :3], Tb[:3, 3] = Rb, pb
        Ta[:3, :3], Ta[:3, 3] = scipy.linalg.expm(K) @ Rb, pb + d
        np.testing.assert_allclose(sc.pose_difference(Ta, Tb), np.r_[d, w], atol=1e-9)
    batch = sc.pose_difference(np.stack([Ta, Tb]), np.stack([Tb, Tb]))
    np.testing.assert_allclose(batch, [np.r_[d, w], np.zeros(6)], atol=1e-9)


def test_hat_accepts_lists():
    np.testing.assert_allclose(sc.hat([0, 0, 1]) @ [1, 0, 0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(sc.hat([1.0, 2.0, 3.0]), [[0, -3, 2], [3, 0, -1], [-2, 1, 0]])


@HYP
@given(vec3, vec3)
def test_hat_vee_property(w, x):
    np.testing.assert_allclose(sc.vee(sc.hat(w)), w, atol=0)
    np.testing.assert_allclose(sc.hat(w) @ x, np.cross(w, x), atol=1e-12)


# --------------------------------------------------------------------------- SO(3)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_exp_log_so3_round_trip(shape):
    rng = np.random.default_rng(2)
    w = rand_rotvec(rng, shape, max_angle=np.pi - 1e-6)
    R = sc.exp_so3(w)
    assert R.shape == shape + (3, 3)
    assert_rotation(R)
    np.testing.assert_allclose(sc.log_so3(R), w, atol=1e-12)
    # exp o log on arbitrary rotations (angles up to pi, incl. the rotation at pi)
    R2 = sc.exp_so3(rand_rotvec(rng, shape, max_angle=np.pi))
    np.testing.assert_allclose(sc.exp_so3(sc.log_so3(R2)), R2, atol=1e-12)


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-14, 1e-10, 1e-8, 1e-7, 1e-6, 1.1e-6, 1e-5, 1e-3, 0.5, 2.0,
     np.pi - 1e-2, np.pi - 1e-3 - 1e-9, np.pi - 1e-3 + 1e-9, np.pi - 1e-4,
     np.pi - 1e-5, np.pi - 1e-7, np.pi - 1e-9, np.pi - 1e-12],
)
def test_log_so3_accuracy_at_special_angles(angle):
    rng = np.random.default_rng(3)
    axes = rand_axis(rng, (50,))
    w = axes * angle
    R = sc.exp_so3(w)
    assert_rotation(R)
    out = sc.log_so3(R)
    np.testing.assert_allclose(out, w, atol=1e-12, rtol=0)
    # angle in [0, pi]
    assert np.all(np.linalg.norm(out, axis=-1) <= np.pi + 1e-12)


def test_log_so3_at_pi_and_beyond():
    rng = np.random.default_rng(4)
    axes = rand_axis(rng, (40,))
    # exactly pi: either sign is a valid logarithm, both must reproduce R
    R = sc.exp_so3(np.pi * axes)
    out = sc.log_so3(R)
    assert same_rotvec(out, np.pi * axes, atol=1e-12)
    np.testing.assert_allclose(sc.exp_so3(out), R, atol=1e-12)
    # canonical axes at pi (where the antisymmetric part is exactly 0)
    for i in range(3):
        e = np.eye(3)[i]
        out = sc.log_so3(sc.exp_so3(np.pi * e))
        assert same_rotvec(out, np.pi * e, atol=1e-14)
    # angle beyond pi wraps to 2 pi - angle about the opposite axis
    th = rng.uniform(np.pi + 1e-3, 2 * np.pi - 1e-3, size=40)
    out = sc.log_so3(sc.exp_so3(th[:, None] * axes))
    np.testing.assert_allclose(out, (th - 2 * np.pi)[:, None] * axes, atol=1e-12)


def test_log_so3_identity():
    np.testing.assert_array_equal(sc.log_so3(np.eye(3)), np.zeros(3))
    np.testing.assert_array_equal(sc.log_so3(np.broadcast_to(np.eye(3), (3, 4, 3, 3))),
                                  np.zeros((3, 4, 3)))


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_exp_so3_matches_expm(shape):
    rng = np.random.default_rng(5)
    w = rng.normal(scale=2.0, size=shape + (3,))
    R = sc.exp_so3(w)
    for idx in np.ndindex(*shape):
        np.testing.assert_allclose(R[idx], scipy.linalg.expm(sc.hat(w[idx])), atol=1e-12)


def test_exp_so3_small_angles_match_series():
    rng = np.random.default_rng(6)
    for th in [0.0, 1e-12, 1e-9, 1e-8, 1.01e-8, 1e-7, 1e-5, 1e-3]:
        w = rand_axis(rng, (20,)) * th
        K = sc.hat(w)
        series = np.eye(3) + K + K @ K / 2 + K @ K @ K / 6
        np.testing.assert_allclose(sc.exp_so3(w), series, atol=1e-15)


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_elementary_rotations_match_exp_so3(shape):
    rng = np.random.default_rng(7)
    a = rng.uniform(-2 * np.pi, 2 * np.pi, size=shape)
    for fn, i in [(sc.rotx, 0), (sc.roty, 1), (sc.rotz, 2)]:
        R = fn(a)
        assert R.shape == shape + (3, 3)
        np.testing.assert_allclose(R, sc.exp_so3(a[..., None] * np.eye(3)[i]), atol=1e-12)
    # right-handedness: rotz(pi/2) takes x to y, rotx(pi/2) takes y to z, roty(pi/2) z to x
    np.testing.assert_allclose(sc.rotz(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(sc.rotx(np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(sc.roty(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_rot_axis_matches_exp_so3(shape):
    rng = np.random.default_rng(8)
    angle = rng.uniform(-2 * np.pi, 2 * np.pi, size=shape)
    # batched axes
    axis = rand_axis(rng, shape)
    R = sc.rot_axis(axis, angle)
    assert R.shape == shape + (3, 3)
    np.testing.assert_allclose(R, sc.exp_so3(axis * angle[..., None]), atol=1e-12)
    # one axis, batched angles
    axis1 = rand_axis(rng)
    R1 = sc.rot_axis(axis1, angle)
    assert R1.shape == shape + (3, 3)
    np.testing.assert_allclose(R1, sc.exp_so3(axis1 * angle[..., None]), atol=1e-12)
    # agrees with elementary rotations
    np.testing.assert_allclose(sc.rot_axis([0, 0, 1], angle), sc.rotz(angle), atol=1e-15)


@HYP
@given(vec3)
def test_exp_log_so3_property(w):
    R = sc.exp_so3(w)
    assert_rotation(R)
    out = sc.log_so3(R)
    np.testing.assert_allclose(sc.exp_so3(out), R, atol=1e-12)
    th = np.linalg.norm(w)
    if th < np.pi - 1e-6:
        np.testing.assert_allclose(out, w, atol=1e-12)


# --------------------------------------------------------------------------- SE(3)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_twist_hat_vee_inverse(shape):
    rng = np.random.default_rng(9)
    t = rng.normal(size=shape + (6,))
    X = sc.twist_hat(t)
    assert X.shape == shape + (4, 4)
    np.testing.assert_array_equal(X[..., 3, :], 0.0)
    np.testing.assert_array_equal(sc.twist_vee(X), t)
    # the se(3) matrix acting on a homogeneous point gives the point velocity v + w x p
    p = rng.normal(size=shape + (3,))
    ph = np.concatenate([p, np.ones(shape + (1,))], axis=-1)
    np.testing.assert_allclose(mv(X, ph)[..., :3], t[..., :3] + np.cross(t[..., 3:], p),
                               atol=ATOL)


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_exp_log_se3_round_trip(shape):
    rng = np.random.default_rng(10)
    t = rand_twist(rng, shape, max_angle=np.pi - 1e-6)
    T = sc.exp_se3(t)
    assert T.shape == shape + (4, 4)
    assert_transform(T)
    np.testing.assert_allclose(sc.log_se3(T), t, atol=1e-9, rtol=1e-12)
    # exp o log on arbitrary transforms
    T2 = rand_transform(rng, shape)
    np.testing.assert_allclose(sc.exp_se3(sc.log_se3(T2)), T2, atol=1e-10)
    # inverse and one-parameter subgroup
    np.testing.assert_allclose(sc.exp_se3(-t), sc.inv_transform(T), atol=1e-10)
    a, b = 0.3, 0.45
    np.testing.assert_allclose(sc.exp_se3(a * t) @ sc.exp_se3(b * t), sc.exp_se3((a + b) * t),
                               atol=1e-10)


def test_exp_se3_matches_expm():
    rng = np.random.default_rng(11)
    ts = np.concatenate([
        rand_twist(rng, (8,), max_angle=3.0),
        rand_twist(rng, (4,), max_angle=1e-4),
        np.array([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]),  # pure translation
        np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 2.5]]),  # pure rotation
    ])
    T = sc.exp_se3(ts)
    for t, Ti in zip(ts, T):
        np.testing.assert_allclose(Ti, scipy.linalg.expm(sc.twist_hat(t)), atol=1e-10,
                                   rtol=1e-12)
    np.testing.assert_array_equal(sc.exp_se3(np.zeros(6)), np.eye(4))


@pytest.mark.parametrize("th", [0.0, 1e-12, 1e-9, 1e-7, 9.9e-7, 1e-6, 1.1e-6, 3e-6, 1e-5,
                                1e-4, 1e-3, 1e-2])
def test_exp_log_se3_small_angles(th):
    """Translation part near the small-angle branch switch: relative accuracy ~1e-13."""
    rng = np.random.default_rng(12)
    w = rand_axis(rng, (30,)) * th
    v = rng.normal(scale=100.0, size=(30, 3))
    t = np.concatenate([v, w], axis=-1)
    T = sc.exp_se3(t)
    vnorm = np.linalg.norm(v, axis=-1, keepdims=True)
    err = np.abs(T[:, :3, 3] - mv(se3_series_V(w), v)) / vnorm
    assert err.max() < 1e-13
    np.testing.assert_allclose(T[:, :3, :3], sc.exp_so3(w), atol=1e-15)
    err_log = np.abs(sc.log_se3(T) - t)
    assert (err_log[:, :3] / vnorm).max() < 1e-13
    assert err_log[:, 3:].max() < 1e-15


@pytest.mark.parametrize("d", [1e-2, 1e-3, 1e-5, 1e-7, 1e-9])
def test_exp_log_se3_near_pi(d):
    rng = np.random.default_rng(13)
    w = rand_axis(rng, (30,)) * (np.pi - d)
    v = rng.normal(scale=100.0, size=(30, 3))
    t = np.concatenate([v, w], axis=-1)
    np.testing.assert_allclose(sc.log_se3(sc.exp_se3(t)), t, atol=1e-9)


@HYP
@given(vec6, vec3)
def test_exp_log_se3_property(v6, w):
    t = np.concatenate([v6[:3], w])
    T = sc.exp_se3(t)
    assert_transform(T)
    np.testing.assert_allclose(sc.exp_se3(sc.log_se3(T)), T, atol=1e-9)
    if np.linalg.norm(w) < np.pi - 1e-6:
        np.testing.assert_allclose(sc.log_se3(T), t, atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_make_inv_transform_compose(shape):
    rng = np.random.default_rng(14)
    A, B, C = (rand_transform(rng, shape) for _ in range(3))
    I = np.broadcast_to(np.eye(4), shape + (4, 4))
    np.testing.assert_allclose(A @ sc.inv_transform(A), I, atol=1e-12)
    np.testing.assert_allclose(sc.inv_transform(A) @ A, I, atol=1e-12)
    np.testing.assert_allclose(sc.inv_transform(A), np.linalg.inv(A), atol=1e-10)
    np.testing.assert_allclose(sc.inv_transform(sc.inv_transform(A)), A, atol=1e-12)
    np.testing.assert_allclose(sc.inv_transform(A @ B),
                               sc.inv_transform(B) @ sc.inv_transform(A), atol=1e-10)
    # compose is the matrix product, associative, single argument passes through
    np.testing.assert_allclose(sc.compose(A, B, C), A @ B @ C, atol=1e-10)
    np.testing.assert_allclose(sc.compose(sc.compose(A, B), C), sc.compose(A, sc.compose(B, C)),
                               atol=1e-9)
    np.testing.assert_array_equal(sc.compose(A), A)
    # compose acts on points: p -> R p + t
    p = rng.normal(size=shape + (3,))
    ph = np.concatenate([p, np.ones(shape + (1,))], axis=-1)
    np.testing.assert_allclose(mv(sc.compose(A, B), ph)[..., :3],
                               mv(A[..., :3, :3], mv(B[..., :3, :3], p) + B[..., :3, 3])
                               + A[..., :3, 3], atol=1e-10)
    # make_transform round trip
    np.testing.assert_array_equal(sc.make_transform(A[..., :3, :3], A[..., :3, 3]), A)


def test_make_transform_and_compose_broadcast():
    rng = np.random.default_rng(15)
    R = sc.exp_so3(rand_rotvec(rng))
    p = rng.normal(size=(3, 4, 3))
    T = sc.make_transform(R, p)
    assert T.shape == (3, 4, 4, 4)
    np.testing.assert_array_equal(T[..., :3, :3], np.broadcast_to(R, (3, 4, 3, 3)))
    A = rand_transform(rng)
    B = rand_transform(rng, (7,))
    C = rand_transform(rng, (3, 1))
    out = sc.compose(A, B, C)
    assert out.shape == (3, 7, 4, 4)
    np.testing.assert_allclose(out[2, 5], A @ B[5] @ C[2, 0], atol=1e-10)


# --------------------------------------------------------------------------- adjoints
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_adjoint_identities(shape):
    rng = np.random.default_rng(16)
    A = rand_transform(rng, shape)
    B = rand_transform(rng, shape)
    t = rng.normal(size=shape + (6,))
    AdA = sc.adjoint(A)
    assert AdA.shape == shape + (6, 6)
    # homomorphism and inverse
    np.testing.assert_allclose(sc.adjoint(A @ B), AdA @ sc.adjoint(B), atol=1e-9)
    np.testing.assert_allclose(sc.adjoint(sc.inv_transform(A)), np.linalg.inv(AdA), atol=1e-9)
    np.testing.assert_array_equal(sc.adjoint(np.eye(4)), np.eye(6))
    # Ad_T t = vee(T hat(t) T^-1)
    np.testing.assert_allclose(sc.twist_hat(mv(AdA, t)),
                               A @ sc.twist_hat(t) @ sc.inv_transform(A), atol=1e-9)
    # conjugation of the exponential: T exp(t) T^-1 = exp(Ad_T t)
    t_small = rand_twist(rng, shape, scale=1.0, max_angle=2.0)
    np.testing.assert_allclose(sc.exp_se3(mv(AdA, t_small)),
                               A @ sc.exp_se3(t_small) @ sc.inv_transform(A), atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_coadjoint_duality(shape):
    rng = np.random.default_rng(17)
    A = rand_transform(rng, shape)
    B = rand_transform(rng, shape)
    t = rng.normal(size=shape + (6,))
    W = rng.normal(size=shape + (6,))
    CoA = sc.coadjoint(A)
    AdA = sc.adjoint(A)
    # virtual power is frame invariant
    np.testing.assert_allclose(sc.reciprocal(mv(CoA, W), mv(AdA, t)), sc.reciprocal(W, t),
                               rtol=1e-10, atol=1e-8)
    # coadjoint = Ad^-T, and it is a homomorphism too
    np.testing.assert_allclose(CoA, np.swapaxes(np.linalg.inv(AdA), -1, -2), atol=1e-9)
    np.testing.assert_allclose(np.swapaxes(CoA, -1, -2) @ AdA,
                               np.broadcast_to(np.eye(6), shape + (6, 6)), atol=1e-10)
    np.testing.assert_allclose(sc.coadjoint(A @ B), CoA @ sc.coadjoint(B), atol=1e-9)


def test_adjoint_and_coadjoint_physical_meaning():
    rng = np.random.default_rng(18)
    T = rand_transform(rng, (20,))
    R, p = T[:, :3, :3], T[:, :3, 3]
    # twist at the origin of B, in B axes -> twist at the origin of A, in A axes
    t_B = rng.normal(size=(20, 6))
    v_A = mv(R, t_B[:, :3])  # velocity of the body point at B's origin, in A axes
    w_A = mv(R, t_B[:, 3:])
    expected = sc.move_twist(np.concatenate([v_A, w_A], -1), frm=p, to=np.zeros(3))
    np.testing.assert_allclose(mv(sc.adjoint(T), t_B), expected, atol=1e-10)
    # a force f through point q (B coords): W_B = (f, q x f); in A it is R f through R q + p
    f = rng.normal(size=(20, 3))
    q = rng.normal(scale=100.0, size=(20, 3))
    W_B = np.concatenate([f, np.cross(q, f)], -1)
    fA, qA = mv(R, f), mv(R, q) + p
    np.testing.assert_allclose(mv(sc.coadjoint(T), W_B),
                               np.concatenate([fA, np.cross(qA, fA)], -1), atol=1e-9)


@HYP
@given(vec6, vec3, vec6, vec3, vec6, vec6)
def test_adjoint_property(pa, wa, pb, wb, t, W):
    A = sc.make_transform(sc.exp_so3(wa), pa[:3])
    B = sc.make_transform(sc.exp_so3(wb), pb[:3])
    np.testing.assert_allclose(sc.adjoint(A @ B), sc.adjoint(A) @ sc.adjoint(B), atol=1e-9)
    np.testing.assert_allclose(sc.coadjoint(A @ B), sc.coadjoint(A) @ sc.coadjoint(B),
                               atol=1e-9)
    lhs = sc.reciprocal(sc.coadjoint(A) @ W, sc.adjoint(A) @ t)
    np.testing.assert_allclose(lhs, W @ t, rtol=1e-9, atol=1e-6)


# --------------------------------------------------------------------------- move / unit twist
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_move_twist_point_velocity(shape):
    rng = np.random.default_rng(19)
    t = rand_twist(rng, shape, scale=1.0, max_angle=1.0)
    a, b, x = (rng.normal(scale=10.0, size=shape + (3,)) for _ in range(3))
    # velocity of body point x from the twist at a: v_a + w x (x - a)
    t_x = sc.move_twist(t, a, x)
    np.testing.assert_allclose(t_x[..., :3], t[..., :3] + np.cross(t[..., 3:], x - a),
                               atol=1e-12)
    np.testing.assert_array_equal(t_x[..., 3:], t[..., 3:])
    # transitivity and round trip
    np.testing.assert_allclose(sc.move_twist(sc.move_twist(t, a, b), b, x), t_x, atol=1e-12)
    np.testing.assert_allclose(sc.move_twist(sc.move_twist(t, a, b), b, a), t, atol=1e-12)
    # same as the adjoint of a pure translation by (a - b): reference moves from a to b
    Tab = sc.make_transform(np.eye(3), a - b)
    np.testing.assert_allclose(sc.move_twist(t, a, b), mv(sc.adjoint(Tab), t), atol=1e-12)
    # power of a wrench is invariant when both move to the same point
    f = rng.normal(size=shape + (3,))
    m_a = rng.normal(size=shape + (3,))
    m_b = m_a + np.cross(a - b, f)  # moment of the same wrench about b
    W_a = np.concatenate([f, m_a], -1)
    W_b = np.concatenate([f, m_b], -1)
    np.testing.assert_allclose(sc.reciprocal(W_b, sc.move_twist(t, a, b)),
                               sc.reciprocal(W_a, t), atol=1e-10)


def test_move_twist_matches_finite_difference_of_exp():
    """d/ds [exp(s t) x] at s = 0 is the velocity of point x; t is referenced at the origin."""
    rng = np.random.default_rng(20)
    t = rand_twist(rng, (25,), scale=1.0, max_angle=1.0)
    x = rng.normal(size=(25, 3))
    xh = np.concatenate([x, np.ones((25, 1))], -1)
    h = 1e-5
    vel = (mv(sc.exp_se3(h * t), xh) - mv(sc.exp_se3(-h * t), xh))[:, :3] / (2 * h)
    np.testing.assert_allclose(sc.move_twist(t, np.zeros(3), x)[:, :3], vel, atol=1e-8)


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_unit_twist_revolute(shape):
    rng = np.random.default_rng(21)
    axis = rand_axis(rng, shape)
    point = rng.normal(scale=50.0, size=shape + (3,))
    ref = rng.normal(scale=50.0, size=shape + (3,))
    t = sc.unit_twist("R", axis, point, ref)
    assert t.shape == shape + (6,)
    np.testing.assert_allclose(t[..., 3:], axis, atol=0)
    np.testing.assert_allclose(t[..., :3], np.cross(axis, ref - point), atol=1e-12)
    # zero pitch; points on the axis do not move; choice of the point on the axis is free
    np.testing.assert_allclose(np.sum(t[..., :3] * t[..., 3:], -1), 0.0, atol=1e-10)
    s = rng.normal(size=shape)[..., None]
    np.testing.assert_allclose(sc.move_twist(t, ref, point + 3.0 * s * axis)[..., :3], 0.0,
                               atol=1e-10)
    np.testing.assert_allclose(sc.unit_twist("R", axis, point + s * axis, ref), t, atol=1e-10)
    # finite motion: exp(theta * t0) with t0 at the origin = rotation about the line
    theta = rng.uniform(-3, 3, size=shape)
    t0 = sc.unit_twist("R", axis, point, np.zeros(3))
    expected = compose_rot_about_line(axis, point, theta)
    np.testing.assert_allclose(sc.exp_se3(theta[..., None] * t0), expected, atol=1e-10)


def compose_rot_about_line(axis, point, theta):
    R = sc.rot_axis(axis, theta)
    return sc.compose(sc.make_transform(np.eye(3), point), sc.make_transform(R, np.zeros(3)),
                      sc.make_transform(np.eye(3), -point))


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_unit_twist_prismatic(shape):
    rng = np.random.default_rng(22)
    axis = rand_axis(rng, shape)
    point = rng.normal(size=shape + (3,))
    ref = rng.normal(size=shape + (3,))
    t = sc.unit_twist("P", axis, point, ref)
    assert t.shape == shape + (6,)
    np.testing.assert_array_equal(t[..., :3], axis)
    np.testing.assert_array_equal(t[..., 3:], 0.0)
    # independent of the reference point
    np.testing.assert_allclose(sc.move_twist(t, ref, point), t, atol=0)
    d = rng.normal(scale=10.0, size=shape)
    T = sc.exp_se3(d[..., None] * t)
    np.testing.assert_allclose(T, sc.make_transform(np.eye(3), d[..., None] * axis),
                               atol=1e-12)


def test_unit_twist_broadcasts_the_same_for_R_and_P():
    """One axis shared by a batch of points / reference points gives a batch of twists."""
    rng = np.random.default_rng(23)
    axis = rand_axis(rng)
    points = rng.normal(size=(7, 3))
    refs = rng.normal(size=(3, 1, 3))
    tR = sc.unit_twist("R", axis, points, refs)
    tP = sc.unit_twist("P", axis, points, refs)
    assert tR.shape == tP.shape == (3, 7, 6)
    np.testing.assert_array_equal(tP[..., :3], np.broadcast_to(axis, (3, 7, 3)))
    np.testing.assert_array_equal(tP[..., 3:], 0.0)


# --------------------------------------------------------------------------- reciprocity
def check_complement(twists, W, rank):
    k = twists.shape[-1]
    assert W.shape == twists.shape[:-2] + (6, 6 - rank)
    eye = np.broadcast_to(np.eye(6 - rank), W.shape[:-2] + (6 - rank, 6 - rank))
    np.testing.assert_allclose(np.swapaxes(W, -1, -2) @ W, eye, atol=1e-12)
    if k and 6 - rank:
        scale = np.abs(twists).max()
        np.testing.assert_allclose(np.swapaxes(W, -1, -2) @ twists, 0.0, atol=1e-12 * scale)
    # twists and wrenches together span R^6: the two projectors add up to the identity
    if rank and 6 - rank:
        assert np.all(np.linalg.matrix_rank(twists) == rank)
        Qr = np.linalg.svd(twists)[0][..., :, :rank]
        P = Qr @ np.swapaxes(Qr, -1, -2) + W @ np.swapaxes(W, -1, -2)
        np.testing.assert_allclose(P, np.broadcast_to(np.eye(6), P.shape), atol=1e-10)


def test_reciprocal_is_dot_product():
    rng = np.random.default_rng(24)
    W = rng.normal(size=(3, 4, 6))
    t = rng.normal(size=(3, 4, 6))
    r = sc.reciprocal(W, t)
    assert r.shape == (3, 4)
    np.testing.assert_allclose(r, np.einsum("...i,...i->...", W, t), atol=1e-14)
    # f . v + m . w
    np.testing.assert_allclose(
        r, np.sum(W[..., :3] * t[..., :3], -1) + np.sum(W[..., 3:] * t[..., 3:], -1), atol=1e-14)
    assert sc.reciprocal([1, 0, 0, 0, 0, 2], [3, 0, 0, 0, 0, 5]) == 13


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6, 8])
def test_reciprocal_complement_generic(shape, k):
    rng = np.random.default_rng(25 + k)
    twists = rng.normal(size=shape + (6, k))
    W = sc.reciprocal_complement(twists)
    check_complement(twists, W, min(k, 6))


@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
@pytest.mark.parametrize("rank,k", [(1, 3), (2, 4), (3, 5), (4, 6), (5, 7)])
def test_reciprocal_complement_rank_deficient(shape, rank, k):
    rng = np.random.default_rng(40 + k)
    basis = rng.normal(scale=100.0, size=shape + (6, rank))
    mix = rng.normal(size=shape + (rank, k))
    twists = basis @ mix
    W = sc.reciprocal_complement(twists)
    check_complement(twists, W, rank)


def test_reciprocal_complement_spherical_joint():
    """Three concurrent R axes: the complement is three pure forces through the centre."""
    rng = np.random.default_rng(50)
    n = 12
    centre = rng.normal(scale=100.0, size=(n, 3))
    ref = rng.normal(scale=100.0, size=(n, 3))
    axes = unit(rng.normal(size=(n, 3, 3)))  # three axes per sample, rows
    twists = np.stack([sc.unit_twist("R", axes[:, j], centre, ref) for j in range(3)], -1)
    W = sc.reciprocal_complement(twists)
    check_complement(twists, W, 3)
    f, m_ref = W[:, :3, :], W[:, 3:, :]
    # moment about the centre: m_c = m_ref + (ref - centre) x f  -> must vanish
    m_c = m_ref + np.cross((ref - centre)[:, :, None], f, axisa=1, axisb=1, axisc=1)
    np.testing.assert_allclose(m_c, 0.0, atol=1e-10)
    # the three forces span all directions
    assert np.all(np.linalg.matrix_rank(f) == 3)


def test_reciprocal_complement_special_sets():
    rng = np.random.default_rng(51)
    ref = rng.normal(size=3)
    # three prismatic joints: complement = three pure moments
    axes = unit(rng.normal(size=(3, 3)))
    twists = np.stack([sc.unit_twist("P", a, np.zeros(3), ref) for a in axes], -1)
    W = sc.reciprocal_complement(twists)
    check_complement(twists, W, 3)
    np.testing.assert_allclose(W[:3], 0.0, atol=1e-12)
    # universal joint (two intersecting R axes): four wrenches; forces through the centre
    # plus the moment along the common normal of the two axes
    c = rng.normal(size=3)
    a1, a2 = axes[0], axes[1]
    twists = np.stack([sc.unit_twist("R", a, c, ref) for a in (a1, a2)], -1)
    W = sc.reciprocal_complement(twists)
    check_complement(twists, W, 2)
    n = unit(np.cross(a1, a2))
    pure_moment = np.concatenate([np.zeros(3), n])
    np.testing.assert_allclose(projector(W) @ pure_moment, pure_moment, atol=1e-12)
    # a pure force through the centre, in any direction, is in the complement
    for f in np.eye(3):
        Wf = np.concatenate([f, np.cross(c - ref, f)])
        np.testing.assert_allclose(projector(W) @ Wf, Wf, atol=1e-12)


def test_reciprocal_complement_degenerate_sets():
    # no twist, zero twists: every wrench is reciprocal
    for twists in (np.zeros((6, 0)), np.zeros((6, 3)), np.zeros((3, 4, 6, 2))):
        W = sc.reciprocal_complement(twists)
        assert W.shape == twists.shape[:-2] + (6, 6)
        check_complement(twists, W, 0)
    # full rank: nothing is reciprocal
    rng = np.random.default_rng(52)
    W = sc.reciprocal_complement(rng.normal(size=(7, 6, 6)))
    assert W.shape == (7, 6, 0)


def test_reciprocal_complement_frame_covariance():
    """Transforming twists by Ad_T transforms their complement by coAd_T (same span)."""
    rng = np.random.default_rng(53)
    T = rand_transform(rng, (10,))
    twists = rng.normal(size=(10, 6, 4))
    W = sc.reciprocal_complement(twists)
    W_moved = sc.reciprocal_complement(sc.adjoint(T) @ twists)
    np.testing.assert_allclose(projector(sc.coadjoint(T) @ W), projector(W_moved), atol=1e-9)


def test_reciprocal_complement_mixed_rank_raises():
    rng = np.random.default_rng(54)
    twists = rng.normal(size=(5, 6, 3))
    twists[2, :, 2] = twists[2, :, 0] + 2.0 * twists[2, :, 1]  # rank 2 in one sample
    with pytest.raises(ValueError, match="different ranks"):
        sc.reciprocal_complement(twists)
    # the tolerance decides: a nearly dependent set is rank-deficient at a loose tol
    twists[2, :, 2] += 1e-7 * rng.normal(size=6)
    with pytest.raises(ValueError):
        sc.reciprocal_complement(twists, tol=1e-5)
    assert sc.reciprocal_complement(twists).shape == (5, 6, 3)


# --------------------------------------------------------------------------- Pinocchio
N_PIN = 25


@needs_pin
def test_exp6_matches_pinocchio():
    rng = np.random.default_rng(60)
    ts = np.concatenate([rand_twist(rng, (N_PIN,), max_angle=np.pi),
                         rand_twist(rng, (5,), max_angle=1e-5)])
    T = sc.exp_se3(ts)
    for t, Ti in zip(ts, T):
        M = pin.exp6(pin.Motion(t[:3].copy(), t[3:].copy()))
        np.testing.assert_allclose(Ti, M.homogeneous, atol=1e-10, rtol=1e-12)
        np.testing.assert_allclose(Ti, pin.exp6(t.copy()).homogeneous, atol=1e-10, rtol=1e-12)


@needs_pin
def test_log6_matches_pinocchio():
    rng = np.random.default_rng(61)
    T = np.concatenate([rand_transform(rng, (N_PIN,)),
                        sc.exp_se3(rand_twist(rng, (5,), max_angle=1e-5)),
                        sc.exp_se3(rand_twist(rng, (5,), max_angle=np.pi - 1e-5))])
    out = sc.log_se3(T)
    for Ti, ti in zip(T, out):
        m = pin.log6(to_pin(Ti))
        ref = np.concatenate([m.linear, m.angular])
        np.testing.assert_allclose(ti, m.vector, atol=1e-9)
        np.testing.assert_allclose(ti, ref, atol=1e-9)


@needs_pin
def test_so3_matches_pinocchio():
    rng = np.random.default_rng(62)
    w = rand_rotvec(rng, (N_PIN,), max_angle=np.pi - 1e-4)
    R = sc.exp_so3(w)
    for wi, Ri in zip(w, R):
        np.testing.assert_allclose(Ri, pin.exp3(wi.copy()), atol=1e-12)
        np.testing.assert_allclose(sc.log_so3(Ri), pin.log3(Ri.copy()), atol=1e-10)


@needs_pin
def test_adjoint_matches_pinocchio_action():
    rng = np.random.default_rng(63)
    T = rand_transform(rng, (N_PIN,))
    Ad = sc.adjoint(T)
    t = rng.normal(size=(N_PIN, 6))
    for Ti, Adi, ti in zip(T, Ad, t):
        M = to_pin(Ti)
        np.testing.assert_allclose(Ti, M.homogeneous, atol=0)
        np.testing.assert_allclose(Adi, M.action, atol=1e-12)
        np.testing.assert_allclose(Adi, M.toActionMatrix(), atol=1e-12)
        np.testing.assert_allclose(sc.adjoint(sc.inv_transform(Ti)), M.actionInverse, atol=1e-10)
        np.testing.assert_allclose(Adi @ ti, M.act(pin.Motion(ti.copy())).vector, atol=1e-10)
        np.testing.assert_allclose(sc.inv_transform(Ti), M.inverse().homogeneous, atol=1e-12)


@needs_pin
def test_coadjoint_matches_pinocchio_dual_action():
    rng = np.random.default_rng(64)
    T = rand_transform(rng, (N_PIN,))
    Co = sc.coadjoint(T)
    W = rng.normal(size=(N_PIN, 6))
    t = rng.normal(size=(N_PIN, 6))
    for Ti, Coi, Wi, ti in zip(T, Co, W, t):
        M = to_pin(Ti)
        F = pin.Force(Wi[:3].copy(), Wi[3:].copy())
        np.testing.assert_allclose(Coi @ Wi, M.act(F).vector, atol=1e-10)
        np.testing.assert_allclose(Coi, M.dualAction, atol=1e-12)
        np.testing.assert_allclose(Coi, M.toDualActionMatrix(), atol=1e-12)
        # Pinocchio's reciprocal product Force.dot(Motion) is our dot product, frame invariant
        mo = pin.Motion(ti.copy())
        np.testing.assert_allclose(sc.reciprocal(Wi, ti), F.dot(mo), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(M.act(F).dot(M.act(mo)), sc.reciprocal(Wi, ti),
                                   rtol=1e-10, atol=1e-10)


@needs_pin
def test_compose_and_se3_product_match_pinocchio():
    rng = np.random.default_rng(65)
    A = rand_transform(rng, (N_PIN,))
    B = rand_transform(rng, (N_PIN,))
    AB = sc.compose(A, B)
    for Ai, Bi, ABi in zip(A, B, AB):
        np.testing.assert_allclose(ABi, (to_pin(Ai) * to_pin(Bi)).homogeneous, atol=1e-10)
