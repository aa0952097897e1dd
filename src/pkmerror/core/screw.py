"""SE(3) / se(3) algebra, batched over leading axes.

Conventions (docs/method.md, section 1):

- A twist is ``t = (v, w)``: ``v`` the velocity (or small displacement) of the body point
  that coincides with the reference point, ``w`` the angular velocity (small rotation).
- A wrench is ``W = (f, m)``: force and moment about the same reference point.
- Both are 6-vectors in base axes. The reciprocal product ``W o t = f . v + m . w`` is then the
  plain dot product of the two 6-vectors (it is the virtual power).
- Homogeneous transforms are ``(..., 4, 4)`` arrays. Lengths in mm, angles in rad.

Every function accepts any leading shape ``(...)`` and loops over nothing but fixed small
dimensions, so whole workspaces go through in one call.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "hat", "vee", "rotx", "roty", "rotz", "rot_axis", "exp_so3", "log_so3",
    "twist_hat", "twist_vee", "exp_se3", "log_se3", "make_transform", "inv_transform",
    "adjoint", "coadjoint", "move_twist", "reciprocal", "reciprocal_complement",
    "unit_twist", "compose", "pose_difference",
]

_EPS = 1e-12


def hat(w: np.ndarray) -> np.ndarray:
    """Skew matrix of ``w`` (..., 3) -> (..., 3, 3), so that ``hat(w) @ x == cross(w, x)``.

    >>> hat([0, 0, 1]) @ [1, 0, 0]
    array([0., 1., 0.])
    """
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: (..., 3, 3) -> (..., 3), using the skew part of ``W``."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def _elementary(axis: int, angle) -> np.ndarray:
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rotx(a) -> np.ndarray:
    """Rotation about x by ``a`` rad, (...) -> (..., 3, 3)."""
    return _elementary(0, a)


def roty(a) -> np.ndarray:
    """Rotation about y by ``a`` rad, (...) -> (..., 3, 3)."""
    return _elementary(1, a)


def rotz(a) -> np.ndarray:
    """Rotation about z by ``a`` rad, (...) -> (..., 3, 3)."""
    return _elementary(2, a)


def rot_axis(axis: np.ndarray, angle) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` (...) about unit ``axis`` (3,) or (..., 3)."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    K = hat(axis)
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Exponential map of a rotation vector (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w, axis=-1)
    small = th < 1e-8
    th_safe = np.where(small, 1.0, th)
    A = np.where(small, 1.0 - th**2 / 6.0, np.sin(th) / th_safe)
    B = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(th)) / th_safe**2)
    K = hat(w)
    return np.eye(3) + A[..., None, None] * K + B[..., None, None] * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Logarithm of a rotation (..., 3, 3) -> rotation vector (..., 3), angle in [0, pi].

    Accurate near 0 and near pi (uses the symmetric part there).
    """
    R = np.asarray(R, dtype=float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos_th = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    th = np.arccos(cos_th)
    v = vee(R)  # = sin(th) * axis
    sin_th = np.linalg.norm(v, axis=-1)
    th_ = np.arctan2(sin_th, cos_th)
    small = th_ < 1e-6
    scale = np.where(small, 1.0 + th_**2 / 6.0, th_ / np.where(small, 1.0, np.sin(th_)))
    w = scale[..., None] * v
    near_pi = th > np.pi - 1e-3
    if np.any(near_pi):
        # axis from the symmetric part: R + R^T = 2 cos I + 2 (1 - cos) a a^T
        S = 0.5 * (R + np.swapaxes(R, -1, -2)) - cos_th[..., None, None] * np.eye(3)
        S = S / np.maximum(1.0 - cos_th, _EPS)[..., None, None]
        d = np.stack([S[..., 0, 0], S[..., 1, 1], S[..., 2, 2]], -1)
        k = np.argmax(d, axis=-1)
        col = np.take_along_axis(S, k[..., None, None].repeat(3, -1), axis=-2)[..., 0, :]
        a = col / np.maximum(np.linalg.norm(col, axis=-1, keepdims=True), _EPS)
        # fix the sign with the antisymmetric part when it is informative
        sgn = np.sign(np.sum(a * v, axis=-1))
        sgn = np.where(sgn == 0, 1.0, sgn)
        w = np.where(near_pi[..., None], (sgn * th_)[..., None] * a, w)
    return w


def pose_difference(Ta: np.ndarray, Tb: np.ndarray) -> np.ndarray:
    """The pose error (..., 6) of Ta relative to Tb (..., 4, 4): (dp, dtheta) = (p_a - p_b,
    log(R_a R_b^T)), mm and rad in the base axes (the library's one definition)."""
    Ta, Tb = np.asarray(Ta, dtype=float), np.asarray(Tb, dtype=float)
    dp = Ta[..., :3, 3] - Tb[..., :3, 3]
    dth = log_so3(Ta[..., :3, :3] @ np.swapaxes(Tb[..., :3, :3], -1, -2))
    return np.concatenate([dp, dth], axis=-1)


def make_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Stack rotation (..., 3, 3) and translation (..., 3) into (..., 4, 4)."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def inv_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (..., 4, 4)."""
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, p))


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Product of transforms, broadcasting over leading axes."""
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def twist_hat(t: np.ndarray) -> np.ndarray:
    """se(3) matrix of a twist (v, w) (..., 6) -> (..., 4, 4)."""
    t = np.asarray(t, dtype=float)
    out = np.zeros(t.shape[:-1] + (4, 4))
    out[..., :3, :3] = hat(t[..., 3:])
    out[..., :3, 3] = t[..., :3]
    return out


def twist_vee(X: np.ndarray) -> np.ndarray:
    """Inverse of :func:`twist_hat`: (..., 4, 4) -> (..., 6)."""
    return np.concatenate([X[..., :3, 3], vee(X[..., :3, :3])], axis=-1)


def _left_jacobian_terms(th):
    small = th < 1e-6
    ts = np.where(small, 1.0, th)
    A = np.where(small, 1.0 - th**2 / 6.0, np.sin(th) / ts)
    # 1 - cos(th) = 2 sin^2(th / 2): no cancellation for small th (B multiplies K in V)
    B = np.where(small, 0.5 - th**2 / 24.0, 2.0 * np.sin(0.5 * ts) ** 2 / ts**2)
    C = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (th - np.sin(th)) / ts**3)
    return A, B, C


def exp_se3(t: np.ndarray) -> np.ndarray:
    """Exponential of a twist (v, w) (..., 6) -> (..., 4, 4) (spatial/body agnostic)."""
    t = np.asarray(t, dtype=float)
    v, w = t[..., :3], t[..., 3:]
    th = np.linalg.norm(w, axis=-1)
    A, B, C = _left_jacobian_terms(th)
    K = hat(w)
    K2 = K @ K
    R = np.eye(3) + A[..., None, None] * K + B[..., None, None] * K2
    V = np.eye(3) + B[..., None, None] * K + C[..., None, None] * K2
    return make_transform(R, np.einsum("...ij,...j->...i", V, v))


def log_se3(T: np.ndarray) -> np.ndarray:
    """Logarithm of a rigid transform (..., 4, 4) -> twist (v, w) (..., 6)."""
    T = np.asarray(T, dtype=float)
    w = log_so3(T[..., :3, :3])
    th = np.linalg.norm(w, axis=-1)
    K = hat(w)
    small = th < 1e-6
    ts = np.where(small, 1.0, th)
    # V^-1 = I - K/2 + (1/th^2)(1 - (th/2) cot(th/2)) K^2
    half = 0.5 * ts
    D = np.where(small, 1.0 / 12.0 + th**2 / 720.0, (1.0 - half / np.tan(half)) / ts**2)
    Vinv = np.eye(3) - 0.5 * K + D[..., None, None] * (K @ K)
    v = np.einsum("...ij,...j->...i", Vinv, T[..., :3, 3])
    return np.concatenate([v, w], axis=-1)


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint (..., 6, 6) of a transform, for twists ordered (v, w).

    If ``t`` is a twist expressed in frame B, ``adjoint(T_AB) @ t`` is the same twist in
    frame A: ``[[R, hat(p) R], [0, R]]``.
    """
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., :3, 3:] = hat(p) @ R
    out[..., 3:, 3:] = R
    return out


def coadjoint(T: np.ndarray) -> np.ndarray:
    """Transform (..., 6, 6) for wrenches ordered (f, m), dual of :func:`adjoint`.

    ``coadjoint(T_AB) @ W_B`` is the wrench in frame A, so that the reciprocal product is
    frame invariant: ``(coadjoint(T) W) . (adjoint(T) t) == W . t``.
    """
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, :3] = hat(p) @ R
    out[..., 3:, 3:] = R
    return out


def move_twist(t: np.ndarray, frm: np.ndarray, to: np.ndarray) -> np.ndarray:
    """Change the reference point of twists (..., 6) from point ``frm`` to ``to`` (base axes).

    ``v_to = v_frm + w x (to - frm)``; ``w`` is unchanged.
    """
    t = np.asarray(t, dtype=float)
    w = t[..., 3:]
    v = t[..., :3] + np.cross(w, np.asarray(to) - np.asarray(frm))
    return np.concatenate([v, w], axis=-1)


def unit_twist(kind: str, axis: np.ndarray, point: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Unit joint twist at reference point ``ref``: ``kind`` 'R' (axis through ``point``) or 'P'.

    Broadcasts over leading axes of ``axis``, ``point`` and ``ref``.
    """
    axis = np.asarray(axis, dtype=float)
    if kind == "P":
        shape = np.broadcast_shapes(axis.shape, np.shape(point), np.shape(ref))
        axis = np.broadcast_to(axis, shape)
        return np.concatenate([axis, np.zeros_like(axis)], axis=-1)
    v = np.cross(axis, np.asarray(ref) - np.asarray(point))
    return np.concatenate([v, np.broadcast_to(axis, v.shape)], axis=-1)


def reciprocal(W: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Reciprocal product ``W o t = f . v + m . w`` (..., 6), (..., 6) -> (...)."""
    return np.sum(np.asarray(W) * np.asarray(t), axis=-1)


def reciprocal_complement(twists: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Wrenches reciprocal to a twist set, by SVD.

    ``twists`` is (..., 6, k), one twist a column, all at one reference point. Returns an
    orthonormal basis (..., 6, 6 - r) of the wrenches W with ``W o t = 0`` for every column,
    where ``r`` is the rank of the set (relative tolerance ``tol``). The rank must be the
    same across the batch; a batch whose rank varies raises ``ValueError``.
    """
    twists = np.asarray(twists, dtype=float)
    U, s, _ = np.linalg.svd(twists, full_matrices=True)
    smax = np.max(s, axis=-1, keepdims=True) if s.shape[-1] else np.zeros(s.shape[:-1] + (1,))
    rank = np.sum(s > tol * np.maximum(smax, _EPS), axis=-1)
    r = np.unique(rank)
    if r.size > 1:
        raise ValueError(f"twist sets in the batch have different ranks {r.tolist()}")
    r0 = int(r[0]) if r.size else 0
    return U[..., :, r0:]
