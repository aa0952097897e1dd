"""pkmerror validate's one-line diagnosis when the EMJM and central differences of the
exact model differ: a wrong EMJM (the differences do not converge to it) or a strongly
curved exact model (they converge as h^2: near-singular poses)."""
from __future__ import annotations

import numpy as np

import pkmerror as pe
from pkmerror.analysis import validation
from pkmerror.core import kinematics


def _setup():
    m = pe.load_model("fivebar")
    X = m.workspace_lower + np.random.default_rng(1).random((6, 2)) * \
        (m.workspace_upper - m.workspace_lower)
    ik = kinematics.solve_ik(m, X)
    J = pe.emjm(m, X, ik=ik)
    scale = np.max(np.abs(J), axis=(0, 1))
    zero = scale < 1e-9 * scale.max()
    unit = np.where(np.array(m.error_kinds) == "angle", np.pi / 180, 1.0)
    return m, X, ik, J, scale, zero, unit


def test_a_wrong_emjm_is_named_as_such():
    m, X, ik, J, scale, zero, unit = _setup()
    Jfd = validation.finite_difference_emjm(m, X, ik=ik)
    bad = J * (1 + 1e-3)                  # 0.1 % off: no step of the differences meets it
    msg = validation.diagnose(m, X, ik, bad, Jfd, scale, zero, 1e-3, unit, 1e-9)
    assert msg.startswith("the EMJM disagrees with the exact model")


def test_differences_converging_as_h2_mean_a_curved_model_not_a_wrong_emjm():
    """Differences over steps of 20 mm / 0.2 rad carry a large h^2 truncation error (the
    exact model's curvature over that span); at 1e-3 mm / 1e-5 rad they meet the EMJM: the
    diagnosis says near-singular (strongly curved), naming the worst pose."""
    m, X, ik, J, scale, zero, unit = _setup()
    coarse = validation.finite_difference_emjm(m, X, h_length=20.0, h_angle=0.2, ik=ik)
    worst = np.max(np.abs(coarse - J)[..., ~zero] / scale[~zero])
    assert worst > 1e-4                    # the coarse differences do fail the check
    gap = 1e-3 * float(np.max(np.linalg.norm(J[:, :3] @ (1e-3 * unit), axis=1)))
    msg = validation.diagnose(m, X, ik, J, coarse, scale, zero, 1e-3, unit, gap)
    assert msg.startswith("near-singular poses: the central differences converge to the "
                          "EMJM as h^2")
    assert "the second-order term is 0% of the first-order one" in msg
    k = int(np.argmax(np.max(np.abs(coarse - J)[..., ~zero] / scale[~zero], axis=(1, 2))))
    assert np.array2string(X[k], precision=4) in msg


def test_validate_passes_without_diagnosis():
    res = validation.validate(pe.load_model("fivebar"), n_poses=5)
    assert res["worst_rel"] < validation.REL_TOL and res["diagnosis"] is None


def test_differences_that_grow_as_the_steps_shrink_are_named_rounding():
    """Differences at the default steps closer to the EMJM than those at a tenth of them
    (here: the EMJM itself to 1e-13, as if the default steps were ideal) mean rounding."""
    m, X, ik, J, scale, zero, unit = _setup()
    near = J * (1 + 1e-13)
    msg = validation.diagnose(m, X, ik, J, near, scale, zero, 1e-3, unit, 1e-9)
    assert msg.startswith("the differences are limited by rounding, not by the EMJM")
    assert any(name in msg for name in m.error_names)


def test_an_exact_fk_that_does_not_close_names_the_poses(monkeypatch):
    """When the differences' exact FK fails at the default steps and at a tenth of them
    for one pose, validate's error names that pose and the EMJM's amplification there."""
    from pkmerror.errors import ConvergenceError
    m, X, ik, J, scale, zero, unit = _setup()
    real = validation.finite_difference_emjm
    target = X[2]

    def fails_at_target(mm, XX, *a, **kw):
        if np.any(np.all(np.isclose(np.atleast_2d(XX), target), axis=1)):
            raise ConvergenceError("fivebar: exact FK failed (test)")
        return real(mm, XX, *a, **kw)
    monkeypatch.setattr(validation, "finite_difference_emjm", fails_at_target)
    msg = validation._fk_failure(m, X, ik, J, ConvergenceError("fivebar: exact FK failed"))
    assert "at a tenth of the steps too, at 1 of the 6 poses" in msg
    assert np.array2string(X[2], precision=4) in msg
    assert f"{np.max(np.abs(J[[2]])):.3g} times" in msg
