"""Model sanity checks that need the kinematics and the error model, run on every load.

:func:`pkmerror.model.load_model` checks the actuator count against the task degrees of
freedom itself; the rank of J_x at home needs the home assembly and the wrench rows of the
error model, which sit in layers above the model. The package's __init__ hands that check
to the loader by a plain call (``model.set_load_checks(check_home_rank)``); importing this
module registers nothing, and the import graph stays one-way.
"""
from __future__ import annotations

import numpy as np

from . import errormodel, kinematics, model
from .errors import ConvergenceError, ModelError, SingularPoseError, UnreachablePoseError

__all__ = ["check_home_rank"]


def check_home_rank(m: model.Model) -> None:
    """Refuse (ModelError, with the counts) a model whose J_x is rank-deficient at home.

    A home pose that does not assemble is left to the first kinematic call, which names
    the limb and its residual (the frames of such a model are still usable).
    """
    n_task = len(m.task_names)
    try:
        ik = kinematics.solve_ik(m, m.home[None], check=False)
    except (ConvergenceError, UnreachablePoseError):
        return
    try:
        res = errormodel.emjm_full(m, m.home[None], ik=ik, on_singular="flag")
    except SingularPoseError as exc:      # fewer than 6 wrench rows act on the EE
        raise ModelError(f"model {m.name!r}: J_x at home is rank-deficient: {exc} "
                         f"({m.n_actuators} actuators for {n_task} task degrees of freedom)"
                         ) from None
    if res.singular[0]:
        S = res.Jx[0] * np.array([1, 1, 1, 1 / m.length_scale, 1 / m.length_scale,
                                  1 / m.length_scale])
        S = S / np.linalg.norm(S, axis=-1, keepdims=True)
        rank = int(np.linalg.matrix_rank(S, tol=1e-8 * np.linalg.norm(S, 2)))
        raise ModelError(f"model {m.name!r}: J_x at home has rank {rank}, needs 6 (condition "
                         f"number {res.cond[0]:.3g}; {m.n_actuators} actuators for {n_task} "
                         f"task degrees of freedom): the home pose is singular or the "
                         f"constraints leave the EE free")
