"""Configuration is the engine's currency (issue 18): following task poses X through
``pe.emjm``, ``pe.allocate_tolerances`` and ``pe.calibrate`` solves each pose's IK once (or
not at all where the configurations come from exact FK), and the results read at a
Configuration equal those read at its poses.

Every entry that solves an IK is counted, pose by pose: the kernels' IK (``kernels.ik``,
without the ``maxit=0`` prediction exact FK starts from), the IK fused into the kernels'
EMJM (``kernels.emjm`` given poses X), the generated closed form (``kernels.ik_closed``)
and the numpy reference (continuation from home). The per-model caches (the warm-start
grid, the home assembly) are built before counting.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.analysis import workspace
from pkmerror.calibration import checks as K
from pkmerror.calibration import identification as C
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin
from pkmerror.errors import InputError


class IKCount:
    """How many times each pose's IK was solved, keyed by the pose (X row, or EE pose)."""

    def __init__(self, monkeypatch):
        self.solved: Counter = Counter()
        self.from_grid: Counter = Counter()      # of those, the solves from the warm grid
        real_ik, real_emjm = kernels.ik, kernels.emjm
        real_closed, real_cont = kernels.ik_closed, kin._continuation

        def ik(m, X, *args, **kw):
            maxit = kw.get("maxit", args[5] if len(args) > 5 else 60)
            if maxit > 0:                   # maxit=0: the grid's prediction, no solve
                self.add(X, kw.get("grid", args[1] if len(args) > 1 else None) is not None)
            return real_ik(m, X, *args, **kw)

        def emjm(m, J, X=None, *args, **kw):
            gen = None if kw.get("general") else kernels.generated(m)
            if X is not None and gen is None:       # the general kernel's fused IK
                self.add(X, True)
            return real_emjm(m, J, X, *args, **kw)

        def ik_closed(m, T_ee):
            self.add(np.asarray(T_ee).reshape(len(T_ee), -1))
            return real_closed(m, T_ee)

        def continuation(m, Xf, *args, **kw):
            self.add(Xf)
            return real_cont(m, Xf, *args, **kw)

        monkeypatch.setattr(kernels, "ik", ik)
        monkeypatch.setattr(kernels, "emjm", emjm)
        monkeypatch.setattr(kernels, "ik_closed", ik_closed)
        monkeypatch.setattr(kin, "_continuation", continuation)

    def add(self, rows, grid: bool = False):
        for r in np.asarray(rows, dtype=float):
            self.solved[np.round(r, 9).tobytes()] += 1
            self.from_grid[np.round(r, 9).tobytes()] += grid

    @property
    def total(self) -> int:
        return sum(self.solved.values())

    def once_each(self, n: int) -> bool:
        """n poses solved, each exactly once."""
        return len(self.solved) == n and set(self.solved.values()) == {1}


def _warm(m):
    kin.warm_start(m), kin.home_configuration(m)       # per-model caches, not poses


@pytest.fixture(scope="module")
def fivebar(fivebar_path):
    return pe.load_model(fivebar_path)


@pytest.fixture(scope="module")
def hexapod():
    return pe.load_model("hexapod")


# --------------------------------------------------------------------------- emjm
@pytest.mark.parametrize("route", ["projector", "screw", "implicit"])
def test_emjm_of_task_poses_solves_each_ik_once(pkmt5, monkeypatch, route):
    X = workspace.sample(pkmt5, 40, "random", 1)
    _warm(pkmt5)
    count = IKCount(monkeypatch)
    J = pe.emjm(pkmt5, X, route=route)
    assert count.once_each(len(X)), count.solved.values()
    assert np.all(np.isfinite(J))


def test_a_pose_the_warm_start_misses_is_solved_once_more_from_home(pkmt5, monkeypatch):
    """The kernel's fused IK from the grid misses pose 3 (forced here): that pose alone is
    solved again, by continuation from home, not from the grid a second time."""
    X = workspace.sample(pkmt5, 10, "random", 7)
    ref = pe.emjm(pkmt5, X)
    real = kernels.emjm

    def missing(m, J, X=None, *args, **kw):
        cond, res, fail = real(m, J, X, *args, **kw)
        if X is not None and len(X) == 10:
            fail = fail.copy()
            fail[3] = 0
        return cond, res, fail

    monkeypatch.setattr(kernels, "emjm", missing)
    _warm(pkmt5)
    count = IKCount(monkeypatch)
    J = pe.emjm(pkmt5, X)
    key = lambda x: np.round(x, 9).tobytes()
    assert count.solved[key(X[3])] == 2               # the fused attempt, then from home
    assert count.from_grid[key(X[3])] == 1
    assert all(count.solved[key(x)] == 1 for i, x in enumerate(X) if i != 3)
    np.testing.assert_allclose(J, ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_emjm_of_the_hexapod_solves_each_ik_once(hexapod, monkeypatch):
    X = workspace.sample(hexapod, 40, "random", 2)
    _warm(hexapod)
    count = IKCount(monkeypatch)
    pe.emjm(hexapod, X)                     # the generated EMJM needs no IK at all
    pe.emjm(hexapod, X[:7], route="screw")  # the screw route: the closed form, once
    assert count.once_each(7), count.solved.values()


def test_emjm_at_a_configuration_solves_nothing_and_agrees(pkmt5, monkeypatch):
    X = workspace.sample(pkmt5, 30, "random", 3)
    cfg = pe.solve(pkmt5, X)
    ref = pe.emjm(pkmt5, X)
    count = IKCount(monkeypatch)
    for route in ("projector", "screw"):
        np.testing.assert_allclose(pe.emjm(pkmt5, cfg, route=route), ref, rtol=0,
                                   atol=1e-9 * np.abs(ref).max())
        np.testing.assert_allclose(pe.emjm(pkmt5, X, ik=cfg, route=route), ref, rtol=0,
                                   atol=1e-9 * np.abs(ref).max())
    e = np.random.default_rng(0).uniform(-0.01, 0.01, pkmt5.n_errors)
    np.testing.assert_allclose(pe.pose_error(pkmt5, cfg, e), pe.pose_error(pkmt5, X, e,
                                                                            ik=cfg))
    assert count.total == 0


# --------------------------------------------------------------------------- from joints
def test_from_joints_reads_as_the_solved_configuration(pkmt5):
    """A Configuration built from an exact FK's joints (no task coordinates) gives the
    EMJM of the poses the FK reached."""
    X = workspace.sample(pkmt5, 20, "random", 4)
    cfg = pe.solve(pkmt5, X)
    fk = kin.solve_fk(pkmt5, cfg.actuators)
    back = kin.Configuration.from_joints(pkmt5, fk.q, fk.T_ee)
    assert back.X is None and back.residual.max() < 1e-8
    ref = pe.emjm(pkmt5, X)
    np.testing.assert_allclose(pe.emjm(pkmt5, back), ref, rtol=0, atol=1e-8 * np.abs(ref).max())


def test_from_joints_refuses_joints_that_do_not_close(pkmt5):
    cfg = pe.solve(pkmt5, workspace.sample(pkmt5, 5, "random", 5))
    q = cfg.q.copy()
    q[3, 0] += 0.5                                  # one joint of configuration 3 moved
    with pytest.raises(InputError, match="configuration 3 .*do not close"):
        kin.Configuration.from_joints(pkmt5, q, cfg.T_ee)
    with pytest.raises(InputError, match="T_ee"):
        kin.Configuration.from_joints(pkmt5, cfg.q, cfg.T_ee[:4])
    with pytest.raises(InputError, match="not both"):
        pe.emjm(pkmt5, cfg, ik=cfg.take(np.arange(5)))      # another object, the same poses


# --------------------------------------------------------------------------- allocation
def test_allocate_tolerances_solves_each_sampled_pose_once(fivebar, monkeypatch):
    """The reach test's configurations feed the EMJM and every exact Monte Carlo round of
    the three designs: no pose is solved again."""
    X = workspace.sample(fivebar, 32, "sobol", 0)
    _warm(fivebar)
    count = IKCount(monkeypatch)
    ds = pe.allocate_tolerances(fivebar, 0.05, 2e-4, X=X, k_worst=3, n_verify=100)
    assert ds.attrs["rounds"] >= 1
    assert count.once_each(len(X)), count.solved.values()


def test_allocate_tolerances_with_a_given_j_solves_only_the_verified_poses(fivebar,
                                                                          monkeypatch):
    X = workspace.sample(fivebar, 32, "sobol", 0)
    J = pe.emjm(fivebar, X)
    _warm(fivebar)
    count = IKCount(monkeypatch)
    ds = pe.allocate_tolerances(fivebar, 0.05, 2e-4, X=X, J=J, k_worst=3, n_verify=100)
    verified = {int(i) for i in np.ravel(ds["worst_index"].values) if i >= 0}
    assert 3 <= count.total <= len(X) and set(count.solved.values()) == {1}
    assert all(np.round(X[i], 9).tobytes() in count.solved for i in verified)


# --------------------------------------------------------------------------- calibration
def test_calibrate_solves_no_ik_of_its_poses(fivebar, monkeypatch):
    """The identification runs on the exact FK of the commands; its EMJM reads the FK's
    configurations, so no measured pose is turned back into task coordinates and solved.
    The only IK is that of the Sobol sample of W the warnings judge the rank on, each of
    its poses once per machine (a second calibration solves nothing)."""
    X = workspace.sample(fivebar, 24, "sobol", 1)
    q = pe.inverse_kinematics(fivebar, X)
    g = np.random.default_rng(1).uniform(-0.02, 0.02, fivebar.n_errors)
    meas = C.simulate_measurements(fivebar, q, g, sigma=(0.001, 2e-6), seed=2)
    _warm(fivebar)
    C.actuator_range(fivebar)               # a per-machine range over W (its own sample)
    K.rank_sample.clear()
    count = IKCount(monkeypatch)
    first = None
    for jac in ("nominal", "exact"):
        cal = pe.calibrate(fivebar, q, meas, sigma=(0.001, 2e-6), jacobian=jac, check=False)
        assert cal.info["iterations"] >= 1
        first = dict(count.solved) if first is None else first
    Xw = workspace.sample(fivebar, K.RANK_SAMPLE, "sobol", 0)
    assert set(first) == {np.round(x, 9).tobytes() for x in Xw}
    assert count.once_each(K.RANK_SAMPLE), count.solved.values()


# --------------------------------------------------------------------------- validation
def test_emjm_converts_task_poses_once(pkmt5, hexapod, monkeypatch):
    """X is converted and checked at the boundary once (it was 3 or 4 times a call); a
    Configuration is not converted again."""
    from pkmerror.core import numeric
    real, calls = numeric.real_array, []
    monkeypatch.setattr(numeric, "real_array", lambda v, what: calls.append(what) or
                        real(v, what))
    for m in (pkmt5, hexapod):
        X = workspace.sample(m, 5, "random", 6)
        cfg = pe.solve(m, X)
        for x in (X, X[0]):
            calls.clear()
            pe.emjm(m, x)
            assert calls == ["X"]
        calls.clear()
        pe.emjm(m, cfg)
        pe.emjm(m, cfg, route="screw")
        assert calls == []
