"""The compiled kernels against the readable reference routes, and the engine's shape.

- every built-in model (each ``machines/*.toml``): kernel EMJM == screw route (SVD
  wrenches) to 1e-10 of max |J| at 1,000 poses; kernel IK == the continuation IK; kernel
  EMJM == central differences of the exact model at 20 poses; kernel FK with errors ==
  the reference Levenberg-Marquardt FK;
- singular poses raise or are flagged; unreachable poses name the limb; an empty batch and a
  home pose that does not assemble give one-line messages;
- kinematics + errormodel + kernels import no cycle and use no private name of one
  another (nor do the analyses).

Units mm, rad.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror import errormodel as em
from pkmerror import kernels
from pkmerror import validation
from pkmerror import kinematics as kin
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
    with pytest.raises(pe.ConvergenceError, match=r"limb 'LB' does not close at the home pose "
                                                  r"\(residual [0-9.e+]+ mm\); adjust its "
                                                  r"'init' values"):
        kin.solve(m, m.home)


# --------------------------------------------------------------------------- structure
def _imports(path: Path) -> set[str]:
    """pkmerror modules a module imports (relative imports resolved, any depth)."""
    pkg = ["pkmerror"] + list(path.relative_to(SRC).parent.parts)
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = pkg[:len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names = [mod + "." + a.name for a in node.names] + [mod]
            out |= {n for n in names if n.startswith("pkmerror")}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("pkmerror")}
    return out


def test_no_import_cycle():
    """Layers: model -> kernels -> kinematics -> errormodel; nothing imports back up
    (errormodel's lazy hook to the Dask execution module is outside the engine)."""
    mods = {".".join(("pkmerror",) + p.relative_to(SRC).with_suffix("").parts).replace(
        ".__init__", ""): p for p in SRC.rglob("*.py")}
    graph = {m: {i for i in _imports(p) if i in mods and i not in (m, "pkmerror",
                                                                    "pkmerror.execution")}
             for m, p in mods.items()}

    def reach(a, seen):
        for b in graph[a]:
            if b not in seen:
                seen.add(b)
                reach(b, seen)
        return seen
    engine = ["pkmerror.kernels", "pkmerror.kernels._nb", "pkmerror.kinematics",
              "pkmerror.errormodel", "pkmerror.model", "pkmerror.screw"]
    for m in engine:
        assert m not in reach(m, set()), m
    assert "pkmerror.errormodel" not in reach("pkmerror.kinematics", set())
    assert not {"pkmerror.kinematics", "pkmerror.errormodel"} & reach("pkmerror.kernels", set())


def test_no_private_names_across_modules():
    alias = re.compile(r"\b(kin|kinematics|em|errormodel|kernels|_nb)\.(_[a-z]\w*)")
    for p in SRC.rglob("*.py"):
        assert not alias.findall(p.read_text()), (p.name, alias.findall(p.read_text()))
