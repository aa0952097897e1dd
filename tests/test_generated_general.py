"""The general kernel generated for every model (``pkmerror.core.kernels.general``): the
model's kinematics unrolled into straight-line code.

- every built-in: its EMJM (at given configurations and with the IK fused in) equals the
  screw route (J to 1e-10 of max |J| at 1,000 poses; the condition number's bound in
  [cond, 6 cond]), its IK from the warm grid the reference continuation,
  its exact FK with errors the reference route, and J equals central differences of the
  exact model at 20 poses;
- the source is specialized to the structure: no element table is read, every revolute
  joint on a closure path is one cosine/sine pair, the model's numbers are run-time
  constants (no literal of the geometry in the text);
- a changed geometry reuses the module with its own constants (and is right); a changed
  structure gets a new module.

Units mm, rad.
"""
from __future__ import annotations

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.analysis import validation
from pkmerror.core import errormodel as em
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin
from pkmerror.core.kernels import codegen, general
from pkmerror.core.model import MACHINES
from fakes import rel, uniform

# every built-in that runs the general kernel (the hexapod runs its closed form, checked
# against its general kernel in test_kernels_generated)
BUILTIN = sorted(p.stem for p in MACHINES.glob("*.toml")
                 if not codegen.coverage(pe.load_model(p.stem)).startswith("generated"))


@pytest.fixture(scope="module", params=BUILTIN)
def model(request):
    return pe.load_model(request.param)


def _emjm(m, cfg, **kw):
    J = np.empty((len(cfg.q), 6, m.n_errors))
    cond = kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, general=True, **kw)[0]
    return J, cond


def test_general_emjm_equals_the_screw_route_at_1000_poses(model):
    X = uniform(model, 1000, seed=41)
    cfg = kin.solve(model, X)
    J, cond = _emjm(model, cfg)
    full = em.emjm_full(model, X, ik=cfg)
    assert np.all(np.isfinite(J)) and rel(J, full.J) <= 1e-10
    assert np.all(cond >= 1.0) and np.all(np.isfinite(cond))
    _, cb = _emjm(model, cfg, exact=False, sing=1e8)
    assert np.all(cb >= cond * (1 - 1e-12)) and np.all(cb <= 6 * cond * (1 + 1e-12))
    # the fused IK from the warm grid: the same J
    Jf = np.full_like(J, np.nan)
    _, _, fail = kernels.emjm(model, Jf, X, kin.warm_start(model), general=True)
    assert np.all(fail == -1) and rel(Jf, full.J) <= 1e-10


def test_general_ik_equals_the_continuation(model):
    X = uniform(model, 100, seed=42)
    U, res, fail = kernels.ik(model, X, grid=kin.warm_start(model))
    ref = kin.solve_ik(model, X, route="reference")
    assert np.all(fail == -1) and np.all(res < 1e-10)
    np.testing.assert_allclose(U[:, list(model.actuated)], ref.actuators, rtol=0, atol=1e-8)


def test_general_fk_with_errors_equals_the_reference(model):
    X = uniform(model, 30, seed=43)
    cfg = kin.solve(model, X)
    g = np.random.default_rng(44).uniform(-0.05, 0.05, model.n_errors)
    g = np.where(np.array(model.error_kinds) == "angle", g * np.pi / 180, g)
    qa = np.ascontiguousarray(cfg.actuators)
    T, q = np.ascontiguousarray(cfg.T_ee.copy()), np.ascontiguousarray(cfg.q.copy())
    res = kernels.fk(model, qa, g[None], T, q)
    ref = kin.solve_fk(model, qa, g, start=cfg, route="reference")
    assert np.all(res < 1e-10) and ref.converged.all()
    np.testing.assert_allclose(T, ref.T_ee, rtol=0, atol=1e-8)
    # the errors moved the EE: the FK did solve something
    assert np.max(np.abs(T[:, :3, 3] - cfg.T_ee[:, :3, 3])) > 1e-3


def test_general_emjm_matches_central_differences(model):
    X = uniform(model, 20, seed=45)
    cfg = kin.solve(model, X)
    J = _emjm(model, cfg)[0]
    Jfd = validation.finite_difference_emjm(model, X, ik=cfg)
    scale = np.max(np.abs(Jfd), axis=(0, 1))
    nz = scale > 1e-9 * scale.max()
    assert np.max(np.max(np.abs(J - Jfd), axis=(0, 1))[nz] / scale[nz]) < 1e-6


def test_the_source_is_specialized_straight_line_code():
    m = pe.load_model("pkmt5")
    text = general.source(m, kernels.compile_model(m), codegen.VERSION)
    compile(text, "pkmt5", "exec")
    for table in ("e_par", "e_kind", "c_jel", "s_ptr", "cm."):
        assert table not in text
    # each revolute joint on a closure path: one cosine and one sine of its value per
    # function that builds frames (the limbs' IK, the FK, the EMJM)
    cm = kernels.compile_model(m)
    on_path = general.ancestors(cm, list(cm.c_a) + list(cm.c_b))
    revolute = {int(cm.e_joint[e]) for e in on_path if cm.e_kind[e] == 1}
    for j in revolute:
        assert text.count(f"np.cos(q[{j}])") == 3, j
    # the limb-1 U centre A1 = (-900, 0, 300) is a run-time constant, not a literal
    gen = general.generate(m, cm, codegen.VERSION)
    assert "900.0" not in text and {-900.0, 300.0} <= set(gen.G.tolist())
    assert f'FINGERPRINT = "{gen.structure}"' in text and f"VERSION = {codegen.VERSION}" in text


def test_a_changed_geometry_reuses_the_kernel_with_its_own_constants():
    m = pe.load_model("fivebar")
    m2 = m.with_parameters(**{k: v * 1.01 for k, v in m.parameters.items()
                              if isinstance(v, float) and v > 10})
    a, b = kernels.general_kernel(m), kernels.general_kernel(m2)
    assert a.module is b.module and not np.array_equal(a.G, b.G)
    X = uniform(m2, 50, seed=46)
    cfg = kin.solve(m2, X)
    J2 = _emjm(m2, cfg)[0]
    assert rel(J2, em.emjm_full(m2, X, ik=cfg).J) <= 1e-10
    # and the first model's J is its own, not the second's
    cfg1 = kin.solve(m, X)
    assert rel(_emjm(m, cfg1)[0], em.emjm_full(m, X, ik=cfg1).J) <= 1e-10
    assert rel(_emjm(m, cfg1)[0], J2) > 1e-3


def test_a_changed_structure_gets_a_new_kernel():
    # a design that changes a placement's zero pattern has another source
    m = pe.load_model("pkmt5")
    m2 = m.with_parameters(A1=[-900.0, 0.0, 0.0])         # a zero where 300 mm was
    a, b = (general.generate(x, kernels.compile_model(x), codegen.VERSION) for x in (m, m2))
    assert a.structure != b.structure and a.text != b.text
    assert kernels.general_kernel(m).module.FINGERPRINT == a.structure
