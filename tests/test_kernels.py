"""The compiled kernels against the readable reference routes, and the engine's shape.

- every built-in model (each ``machines/*.toml``): kernel EMJM == screw route (SVD
  wrenches) to 1e-10 of max |J| at 1,000 poses; kernel IK == the continuation IK; kernel
  EMJM == central differences of the exact model at 20 poses; kernel FK with errors ==
  the reference Levenberg-Marquardt FK;
- singular poses raise or are flagged; unreachable poses name the limb; an empty batch and a
  home pose that does not assemble give one-line messages;
- the whole package imports no cycle (execution included), the engine never imports back
  up, no module uses another's private names, and the load checks are a plain call.

Units mm, rad.
"""
from __future__ import annotations

import ast
import os
import re
from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.core import kernels
from pkmerror.analysis import validation
from pkmerror.core import kinematics as kin
from fakes import INCLINED_PRS, rel, uniform

SRC = Path(pe.__file__).parent
BUILTIN = sorted(p.stem for p in (SRC / "machines").glob("*.toml"))
MODELS = Path(__file__).with_name("models")


@pytest.fixture(scope="module", params=BUILTIN)
def model(request):
    return pe.load_model(request.param)


def test_kernel_emjm_equals_the_screw_route_at_1000_poses(model):
    X = uniform(model, 1000, seed=1)
    cfg = kin.solve(model, X)
    J = em.emjm(model, cfg)
    Js = em.emjm_full(model, X, ik=cfg).J
    assert rel(J, Js) <= 1e-10
    # the IK fused into the kernel gives the same J as the IK solved apart
    assert rel(em.emjm(model, X), Js) <= 1e-10


def test_kernel_ik_equals_the_continuation(model):
    X = uniform(model, 100, seed=2)
    cfg = kin.solve(model, X)
    ref = kin.solve_ik(model, X, route="reference")
    assert np.all(cfg.residual < 1e-10)
    fa, fb = kin.element_frames(model, cfg.T_ee, cfg.q), kin.element_frames(model, ref.T_ee,
                                                                             ref.q)
    assert max(np.max(np.abs(a - b)) for a, b in zip(fa, fb)) < 1e-8
    np.testing.assert_allclose(cfg.actuators, ref.actuators, rtol=0, atol=1e-8)


def test_kernel_emjm_matches_central_differences(model):
    X = uniform(model, 20, seed=3)
    cfg = kin.solve(model, X)
    J = em.emjm(model, cfg)
    Jfd = validation.finite_difference_emjm(model, X, ik=cfg)
    scale = np.max(np.abs(Jfd), axis=(0, 1))
    nz = scale > 1e-9 * scale.max()
    worst = np.max(np.abs(J - Jfd), axis=(0, 1))[nz] / scale[nz]
    assert np.max(worst) < 1e-6


def test_kernel_fk_with_errors_equals_the_reference(model):
    X = uniform(model, 30, seed=4)
    cfg = kin.solve(model, X)
    g = np.random.default_rng(5).uniform(-0.1, 0.1, model.n_errors)
    g = np.where(np.array(model.error_kinds) == "angle", g * np.pi / 180, g)
    for start in (cfg, None):
        a = kin.solve_fk(model, cfg.actuators, g, start=start)
        b = kin.solve_fk(model, cfg.actuators, g, start=start, route="reference")
        assert a.converged.all() and np.all(a.residual < 1e-10)
        np.testing.assert_allclose(a.T_ee, b.T_ee, rtol=0, atol=1e-8)


def test_chunks_workers_out_and_leading_shape_change_nothing(pkmt5):
    X = uniform(pkmt5, 300, seed=6)
    J = em.emjm(pkmt5, X)
    for kw in ({"chunk": 97}, {"workers": 1}, {"workers": 2, "chunk": 128}):
        np.testing.assert_array_equal(em.emjm(pkmt5, X, **kw), J, err_msg=str(kw))
    out = np.empty((300, 6, pkmt5.n_errors), dtype=np.float32)
    assert em.emjm(pkmt5, X, out=out) is out
    np.testing.assert_allclose(out, J, rtol=1e-6, atol=1e-6 * np.abs(J).max())
    with pytest.raises(pe.InputError, match="out must have shape"):
        em.emjm(pkmt5, X, out=out[:10])
    assert rel(em.emjm(pkmt5, X.reshape(3, 100, 5)).reshape(J.shape), J) < 1e-12
    np.testing.assert_array_equal(pe.emjm(pkmt5, X[7]), J[7])


def test_the_thread_pool_gives_the_one_thread_result_and_survives_a_fork(pkmt5):
    """The kernel's pose blocks on a pool of threads equal the one-thread run bit for bit;
    a forked child (a process pool, a Dask worker started by fork) makes its own pool."""
    X = uniform(pkmt5, 500, seed=8)
    with kernels.threads(2):
        J = em.emjm(pkmt5, X)
    with kernels.threads(1):
        np.testing.assert_array_equal(em.emjm(pkmt5, X), J)
    pid = os.fork()
    if pid == 0:                                        # the child: exit 0 if equal
        ok = False
        try:
            with kernels.threads(2):
                ok = np.array_equal(em.emjm(pkmt5, X), J)
        finally:
            os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_singular_poses_raise_or_are_flagged():
    m = pe.loads_model(INCLINED_PRS)
    X = uniform(m, 300, seed=4)
    X[:, 0] = np.clip(X[:, 0], 150, 230)
    X[137] = [250.0, 0, 0]                       # legs flat: J_x singular
    with pytest.raises(pe.SingularPoseError, match="condition number") as exc:
        em.emjm(m, X)
    assert list(exc.value.indices) == [137]
    J, cond = em.emjm(m, X, on_singular="flag", return_cond=True)
    assert np.all(np.isnan(J[137])) and cond[137] > em.SINGULAR_COND
    assert np.all(np.isfinite(np.delete(J, 137, axis=0)))
    # the same condition numbers as the screw route's unit-wrench J_x, to a few percent
    cs = em.emjm(m, X[:20], route="screw", return_cond=True)[1]
    np.testing.assert_allclose(cond[:20], cs, rtol=0.1)


def test_condition_bound_keeps_j_and_the_singular_test():
    """Without exact condition numbers the kernel returns sqrt(tr H tr H^-1) where that
    clears the threshold: the same J, a bound between cond and 6 cond (tr H <= 6 l_max,
    tr H^-1 <= 6 / l_min), and the same singular poses, their cond exact."""
    for m in (pe.loads_model(INCLINED_PRS), pe.load_model("pkmt5")):
        X = uniform(m, 200, seed=6)
        if m.name != "pkmt5":
            X[:, 0] = np.clip(X[:, 0], 150, 230)
            X[[11, 77]] = [250.0, 0, 0]          # legs flat: J_x singular
        c = kin.solve(m, X, check=False)
        Jb, Je = (np.full((len(X), 6, m.n_errors), 7.0) for _ in range(2))
        cb = kernels.emjm(m, Jb, T_ee=c.T_ee, q=c.q, sing=em.SINGULAR_COND, exact=False)[0]
        ce = kernels.emjm(m, Je, T_ee=c.T_ee, q=c.q, sing=em.SINGULAR_COND)[0]
        np.testing.assert_array_equal(Jb, Je)
        np.testing.assert_array_equal(cb > em.SINGULAR_COND, ce > em.SINGULAR_COND)
        ok = ce <= em.SINGULAR_COND
        assert np.all(cb[ok] >= ce[ok] * (1 - 1e-9)) and np.all(cb[ok] <= 6 * ce[ok])
        np.testing.assert_array_equal(cb[~ok], ce[~ok])
        assert (~ok).sum() == (0 if m.name == "pkmt5" else 2)


def test_unreachable_poses_name_the_limb(pkmt5):
    X = uniform(pkmt5, 300, seed=5)
    X[[3, 200]] = [0, 0, -3000, 0, 0]                      # out of reach of limbs 2 and 3
    with pytest.raises(pe.UnreachablePoseError, match=r"^pose 3 X = .* is not reachable by "
                                                      r"limb 'L2' of 'pkmt5'") as info:
        kin.solve(pkmt5, X, check=False)
    assert info.value.limb == "L2"
    np.testing.assert_array_equal(info.value.indices, [3, 200])
    with pytest.raises(pe.UnreachablePoseError, match="outside the workspace"):
        em.emjm(pkmt5, X)


def test_empty_batches_and_a_home_pose_that_does_not_assemble(pkmt5, fivebar_path):
    empty = np.zeros((0, 5))
    for call in (lambda: pe.emjm(pkmt5, empty), lambda: kin.solve(pkmt5, empty),
                 lambda: pe.forward_kinematics(pkmt5, empty)):
        with pytest.raises(pe.InputError, match="no poses"):
            call()
    text = fivebar_path.read_text().replace('origin = ["d", 0, 0]', 'origin = ["d + 2000", 0, 0]')
    m = pe.loads_model(text)                           # limb LB's base is out of its reach
    with pytest.raises(pe.ConvergenceError, match=r"limb 'LB' does not close at the home pose: "
                                                  r"the geometry cannot close, limb 'LB' misses "
                                                  r"by [0-9.e+]+ mm"):
        kin.solve(m, m.home)


# --------------------------------------------------------------------------- structure


MODULES = {".".join(("pkmerror",) + p.relative_to(SRC).with_suffix("").parts).replace(
    ".__init__", ""): p for p in SRC.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """pkmerror modules a module imports, at any depth (lazy imports in functions too;
    relative imports resolved): ``from . import x`` imports module x, ``from . import f``
    of a name that is not a module imports the package that defines it."""
    pkg = ["pkmerror"] + list(path.relative_to(SRC).parent.parts)
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = pkg[:len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out |= {mod + "." + a.name if mod + "." + a.name in MODULES else mod
                    for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out & set(MODULES)


def _reach(graph, a, seen):
    for b in graph[a]:
        if b not in seen:
            seen.add(b)
            _reach(graph, b, seen)
    return seen


#: modules still on a known circle (the set only shrinks; it is empty: the calibration's
#: checks and validation stand on calibration_base, and calibrate passes itself down)
PENDING_CYCLES: set = set()


def test_no_import_cycle():
    """No module of the whole package reaches itself through its imports (execution and
    the package itself included); the engine's layers model -> kernels -> kinematics ->
    errormodel never import back up."""
    graph = {m: _imports(p) - {m} for m, p in MODULES.items()}
    assert "pkmerror.core.errormodel" in graph and "pkmerror.core.execution" in graph["pkmerror.core.errormodel"]
    cycles = sorted(m for m in graph if m in _reach(graph, m, set()))
    assert not set(cycles) - PENDING_CYCLES, f"import cycles through {cycles}"
    assert not (set(MODULES) - {"pkmerror.errors", "pkmerror.core.numeric"}) & _reach(
        graph, "pkmerror.core.execution", set())
    assert "pkmerror.core.errormodel" not in _reach(graph, "pkmerror.core.kinematics", set())
    assert not {"pkmerror.core.kinematics", "pkmerror.core.errormodel"} & _reach(
        graph, "pkmerror.core.kernels", set())
    assert not {"pkmerror.core.kernels", "pkmerror.core.kinematics", "pkmerror.core.errormodel"} & _reach(
        graph, "pkmerror.core.model", set())


#: private names a module still takes from another, pending their owner's switch (each
#: entry names its file and replacement; the list only shrinks)
PENDING_PRIVATE: dict = {}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _private_uses(name: str, path: Path, text: str | None = None) -> set[str]:
    """Private names (``_x``, not dunders) of other pkmerror modules that a module imports
    (``from m import _x``, a private module of another package) or reads (``m._x`` on a
    module it imported); a package may import its own private submodules."""
    pkg = ["pkmerror"] + list(path.relative_to(SRC).parent.parts)
    tree = ast.parse(path.read_text() if text is None else text)
    modules, out = {}, set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = pkg[:len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            for a in node.names if mod in MODULES else ():
                full = mod + "." + a.name
                if full in MODULES:
                    modules[a.asname or a.name] = full
                if _private(a.name) and mod != name:
                    out.add(full)
        elif isinstance(node, ast.Import):
            modules.update({a.asname or a.name: a.name for a in node.names if a.name in MODULES})
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and modules.get(node.value.id, name) != name and _private(node.attr)):
            out.add(f"{modules[node.value.id]}.{node.attr}")
    return out


def test_no_private_names_across_modules():
    """Over the whole package: no module uses another's private names."""
    found = {m: _private_uses(m, p) - PENDING_PRIVATE.get(m, set()) for m, p in MODULES.items()}
    assert not {m: u for m, u in found.items() if u}
    # the check sees both forms (a module that did either would be caught)
    probe = SRC / "core" / "kinematics.py"
    assert "pkmerror.analysis.sensitivity._x" in _private_uses(
        "pkmerror.cli.base", probe, "from ..analysis.sensitivity import _x\n")
    assert "pkmerror.core.kinematics._home" in _private_uses(
        "pkmerror.cli.base", probe, "from . import kinematics as kin\nkin._home(m)\n")


def test_load_checks_are_set_by_a_plain_call_not_by_importing():
    """The package hands the J_x-rank check to the loader (model.set_load_checks in
    __init__); importing sanity again registers nothing."""
    import importlib

    from pkmerror.core import model, sanity
    assert model.LOAD_CHECKS == [sanity.check_home_rank]
    before = list(model.LOAD_CHECKS)
    model.LOAD_CHECKS.clear()
    try:
        importlib.reload(sanity)
        assert model.LOAD_CHECKS == []
    finally:
        model.set_load_checks(*before)
    assert model.LOAD_CHECKS == before
