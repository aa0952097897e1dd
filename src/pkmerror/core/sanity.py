"""Model sanity checks that need the kinematics and the error model, run on every load,
and the diagnosis of a home pose that does not close (:func:`home_failure`).

:func:`pkmerror.core.model.load_model` checks the actuator count against the task degrees of
freedom itself; the rank of J_x at home needs the home assembly and the wrench rows of the
error model, which sit in layers above the model. The package's __init__ hands that check
to the loader by a plain call (``model.set_load_checks(check_home_rank)``); importing this
module registers nothing, and the import graph stays one-way.
"""
from __future__ import annotations

import warnings

import numpy as np

from pkmerror.core import errormodel, kinematics, model
from pkmerror.errors import (ConvergenceError, ModelError, PkmWarning, SingularPoseError,
                     UnreachablePoseError)

__all__ = ["check_home_rank", "home_failure"]


def check_home_rank(m: model.Model) -> None:
    """Refuse (ModelError, with the counts) a model whose J_x is rank-deficient at home;
    warn (PkmWarning) on a prismatic actuator that is negative at home.

    A home pose that does not assemble is left to the first kinematic call, which names
    the limb and its residual (the frames of such a model are still usable).
    """
    n_task = len(m.task_names)
    _call_hook(m, m.task_hook, m.home[None])
    try:
        ik = kinematics.solve_ik(m, m.home[None], check=False)
    except (ConvergenceError, UnreachablePoseError):
        return
    _call_hook(m, m.ik_hook, ik.T_ee)
    _warn_negative_prismatic(m, ik.q[0])
    try:
        res = errormodel.emjm_full(m, m.home[None], ik=ik, on_singular="flag")
    except SingularPoseError as exc:      # fewer than 6 wrench rows act on the EE
        raise ModelError(f"model {m.name!r}: J_x at home is rank-deficient: {exc} "
                         f"({m.n_actuators} actuators for {n_task} task degrees of freedom)"
                         ) from None
    if res.singular[0]:
        raise ModelError(f"model {m.name!r}: J_x at home is singular, {_rank_text(m, res)} "
                         f"(condition number {res.cond[0]:.3g})")


def _call_hook(m: model.Model, hook, arg) -> None:
    """Call a hook of the model once at home, so that a wrong signature or return is named
    on load (ModelError from :class:`pkmerror.core.model.Hook`), not at the first analysis. A
    home the hook finds unreachable is left to the kinematics, as for the solvers."""
    if hook is None:
        return
    try:
        hook(m, arg)
    except (ConvergenceError, UnreachablePoseError):
        pass


def _rank(S: np.ndarray) -> int:
    """Numerical rank of wrench rows (already scaled to unit rows)."""
    if S.shape[0] == 0:
        return 0
    return int(np.linalg.matrix_rank(S, tol=1e-8 * max(np.linalg.norm(S, 2), 1e-300)))


def _rank_text(m: model.Model, res) -> str:
    """Which rows of J_x at home lack rank, against the machine's task DoF: the actuators
    must control its n_task coordinates, the constraints fix the other 6 - n_task
    directions of the EE."""
    n_task = len(m.task_names)
    S = res.Jx[0] * np.array([1, 1, 1, 1 / m.length_scale, 1 / m.length_scale,
                              1 / m.length_scale])
    S = S / np.maximum(np.linalg.norm(S, axis=-1, keepdims=True), 1e-300)
    kinds = np.array([k for limb in res.wrench_kind for k in limb])
    total, rc = _rank(S), _rank(S[kinds == "constraint"])
    parts = [f"rank {total} of 6"]
    if rc < 6 - n_task:
        parts.append(f"the constraints fix {rc} of the {6 - n_task} EE directions a "
                     f"{n_task}-DoF machine must hold")
    ra = total - rc
    if ra < n_task:
        parts.append(f"the {m.n_actuators} actuators control {ra} of its {n_task} task "
                     f"degrees of freedom ({', '.join(m.task_names)})")
    if len(parts) == 1:                 # rank is full but the conditioning is not
        parts.append(f"its {m.n_actuators} actuators for {n_task} task degrees of freedom "
                     f"are nearly dependent")
    return parts[0] + ": " + "; ".join(parts[1:]) + \
        ": the home pose is singular or the constraints leave the EE free"


def _warn_negative_prismatic(m: model.Model, q: np.ndarray) -> None:
    """A prismatic actuator negative at home has its axis reversed against its travel: its
    ``zero`` error then means the opposite (a longer leg reads shorter). Solved without
    ``init``, a leg can land there; the model format has no strokes to refuse it. A
    negative ``init`` says the file means it (a carriage on a rail: pkmt5's sliders)."""
    init = {el.joint: el.init for el in m.elements if el.joint >= 0}
    neg = [(m.joint_names[j], q[j]) for j, k in zip(m.actuated, m.actuator_kinds)
           if k == "P" and q[j] < 0 and init[j] >= 0]
    if neg:
        name, v = neg[0]
        warnings.warn(f"model {m.name!r}: the prismatic actuator {name!r} is {v:.6g} mm at "
                      f"home (negative): the leg extends against its axis, so the sign of "
                      f"its errors reverses; give it a positive 'init' (or a negative one if "
                      f"this is meant)"
                      + (f" ({len(neg)} actuators are negative)" if len(neg) > 1 else ""),
                      PkmWarning, stacklevel=5)


def _limb_misses(m: model.Model, T, q) -> np.ndarray:
    """(N, n_limbs) the largest distance (mm) between the origins of two frames a closure
    of the limb ties together."""
    frames = kinematics.element_frames(m, T, q)
    out = np.zeros((q.shape[0], len(m.limbs)))
    for li, a, b, *_ in kinematics.closure_list(m):
        d = np.linalg.norm(frames[a][:, :3, 3] - frames[b][:, :3, 3], axis=-1)
        out[:, li] = np.maximum(out[:, li], d)
    return out


# Starts tried when the home pose does not close from the file's init values
_HOME_STARTS = 16


def home_failure(m: model.Model, q0: np.ndarray, solve) -> None:
    """Say why the home pose does not close from the joint values ``q0`` (1, n_joints), the
    file's init values: ``solve(q)`` is the home solve from K starts at once, tried from
    other starting joint values (random angles, prismatic values within twice the length
    scale). Either some start closes it (the init values are at fault) or none does, and
    the geometry cannot close: the limb that misses by the most, by how much at best."""
    rng = np.random.default_rng(0)
    K = _HOME_STARTS
    q = np.repeat(q0, K, 0)
    for el in m.elements:
        if el.kind == "R":
            q[1:, el.joint] = rng.uniform(-np.pi, np.pi, K - 1)
        elif el.kind == "P":
            q[1:, el.joint] = rng.uniform(-1.0, 1.0, K - 1) * 2 * m.length_scale
    T, q, F, res, ok = solve(q)
    miss = _limb_misses(m, T, q)                  # (K, n_limbs)
    if np.any(ok[1:]):
        k = 1 + int(np.flatnonzero(ok[1:])[0])
        r = np.abs(kinematics.closure_residuals(m, T[:1], q[:1])[0])
        r[:, 3:] *= m.length_scale                # the residual of the file's start
        limb = np.array([c[0] for c in kinematics.closure_list(m)])
        per = [r[limb == i].max() for i in range(len(m.limbs))]
        li = int(np.argmax(per))
        raise ConvergenceError(
            f"{m.name}: limb {m.limbs[li].name!r} does not close at the home pose from its "
            f"'init' values (residual {per[li]:.3g} mm), but it does from other joint "
            f"values: adjust its 'init' values (e.g. "
            + ", ".join(f"{m.joint_names[j]} = {q[k, j]:.4g}" for j in m.limbs[li].joints)
            + ")", residual=res[:1])
    best = miss.min(axis=0)                       # per limb, its best over the starts
    li = int(np.argmax(best))
    raise ConvergenceError(
        f"{m.name}: limb {m.limbs[li].name!r} does not close at the home pose: the geometry "
        f"cannot close, limb {m.limbs[li].name!r} misses by {best[li]:.4g} mm at best (over "
        f"{K} starting joint values); check its dimensions (parameters, origins) against "
        f"the home pose", residual=res[:1])

