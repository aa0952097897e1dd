"""The speed paths give the numbers of the slow reference paths (correctness only, no timing).

The compiled kernels (:mod:`pkmerror.core.kernels`) start the IK from a warm-start grid of
continuation solutions and fuse it with the EMJM; ``tests/test_kernels.py`` checks them on
every built-in model. Here, the cases the built-ins do not cover:

- the complete error set (six errors on every placement, some not assemblable: the
  consistency conditions), errors on the spherical joints' inner frames included;
- a model without a task hook outside the machines folder (the planar five-bar);
- configurations given (``ik=``) against solved in the kernel; the EMJM of a
  :class:`~pkmerror.core.kinematics.Configuration`;
- the warm start misses a pose: the continuation takes over.

Units: mm and rad. "Relative" is relative to the largest entry of the reference EMJM.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin
from fakes import rel, uniform

MODELS = Path(__file__).with_name("models")


def test_complete_error_set(pkmt5):
    mc = pkmt5.with_error_set("complete")
    X = uniform(mc, 200, seed=11)
    cfg = kin.solve(mc, X)
    J = em.emjm(mc, X)
    assert rel(J, em.emjm_full(mc, X, ik=cfg).J) < 1e-10
    assert rel(J, em.emjm(mc, X, ik=cfg, route="implicit")) < 1e-8


def test_fivebar_free_coordinate(fivebar_path):
    m = pe.load_model(fivebar_path)
    X = uniform(m, 200, seed=3)
    cfg = kin.solve(m, X)
    ref = kin.solve_ik(m, X, route="reference")
    np.testing.assert_allclose(cfg.T_ee, ref.T_ee, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cfg.q, ref.q, rtol=0, atol=1e-8)
    assert rel(em.emjm(m, X), em.emjm_full(m, X, ik=ref).J) < 1e-10


def test_configuration_in_and_ik_given(pkmt5):
    X = uniform(pkmt5, 50, seed=8)
    cfg = kin.solve(pkmt5, X)
    a = em.emjm(pkmt5, cfg)
    np.testing.assert_array_equal(a, em.emjm(pkmt5, X, ik=cfg))
    assert rel(em.emjm(pkmt5, X), a) < 1e-12
    frames, pre = cfg.frames(pkmt5)
    assert cfg.frames(pkmt5)[0] is frames                  # computed once, kept
    assert len(frames) == len(pkmt5.elements)


def test_missed_warm_starts_fall_back_to_the_continuation():
    prs3 = pe.load_model("prs3")
    X = uniform(prs3, 40, seed=2)
    grid = kin.warm_start(prs3)
    bad = grid._replace(ok=np.zeros_like(grid.ok))       # every node unusable
    U, res, fail = kernels.ik(prs3, X, grid=bad)
    assert np.all(fail == -2)
    U = np.repeat(kin.home_configuration(prs3)[None], len(X), 0)
    U, res, fail = kernels.ik(prs3, X, U, steps=4, X0=prs3.home)
    assert np.all(fail == -1)
    np.testing.assert_allclose(U[:, :prs3.n_joints], kin.solve(prs3, X).q, rtol=0, atol=1e-8)
