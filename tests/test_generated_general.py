"""The general kernel generated for every model (``pkmerror.core.kernels.general``): the
interpreter's work partially evaluated into straight-line code per model.

- every built-in: its EMJM (at given configurations and with the IK fused in), its IK from
  the warm grid and its exact FK with errors equal the interpreter kernel's (J to 1e-10 of
  max |J| at 1,000 poses, the same condition numbers and failing limbs), and J equals
  central differences of the exact model at 20 poses;
- the source is specialized: no element table is read, the placements are literal
  constants, every revolute joint on a closure path is one cosine/sine pair;
- a changed geometry gets a new module (fingerprint and generator version in it).

Units mm, rad.
"""
from __future__ import annotations

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.analysis import validation
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin
from pkmerror.core.kernels import codegen, general
from pkmerror.core.model import MACHINES
from fakes import rel, uniform

BUILTIN = sorted(p.stem for p in MACHINES.glob("*.toml"))


@pytest.fixture(scope="module", params=BUILTIN)
def model(request):
    return pe.load_model(request.param)


def _emjm(m, cfg, **kw):
    J = np.empty((len(cfg.q), 6, m.n_errors))
    cond = kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, **kw)[0]
    return J, cond


def test_general_emjm_equals_the_interpreter_at_1000_poses(model):
    X = uniform(model, 1000, seed=41)
    cfg = kin.solve(model, X)
    J, cond = _emjm(model, cfg, general=True)
    Ji, condi = _emjm(model, cfg, interpreter=True)
    assert np.all(np.isfinite(J)) and rel(J, Ji) <= 1e-10
    np.testing.assert_allclose(cond, condi, rtol=1e-8)
    # the bound sqrt(tr H tr H^-1) of the condition number, as the interpreter's
    Jb, cb = _emjm(model, cfg, general=True, exact=False, sing=1e8)
    np.testing.assert_allclose(cb, _emjm(model, cfg, interpreter=True, exact=False,
                                         sing=1e8)[1], rtol=1e-8)
    assert np.all(cb >= cond * (1 - 1e-12)) and np.all(cb <= 6 * cond)


def test_general_ik_and_fused_emjm_equal_the_interpreter(model):
    X = uniform(model, 1000, seed=42)
    grid = kin.warm_start(model)
    U, res, fail = kernels.ik(model, X, grid=grid)
    Ui, resi, faili = kernels.ik(model, X, grid=grid, interpreter=True)
    np.testing.assert_array_equal(fail, faili)
    ok = fail == -1
    assert ok.mean() > 0.99 and np.all(res[ok] < 1e-10)
    np.testing.assert_allclose(U[ok], Ui[ok], rtol=0, atol=1e-8)
    J, Ji = (np.full((len(X), 6, model.n_errors), np.nan) for _ in range(2))
    c, _, f = kernels.emjm(model, J, X, grid, general=True)
    ci, _, fi = kernels.emjm(model, Ji, X, grid, interpreter=True)
    np.testing.assert_array_equal(f, fi)
    assert rel(J[f == -1], Ji[f == -1]) <= 1e-10


def test_general_fk_with_errors_equals_the_interpreter(model):
    X = uniform(model, 200, seed=43)
    cfg = kin.solve(model, X)
    g = np.random.default_rng(44).uniform(-0.05, 0.05, (1, model.n_errors))
    g = np.where(np.array(model.error_kinds) == "angle", g * np.pi / 180, g)
    qa = np.ascontiguousarray(cfg.actuators)
    out = []
    for interp in (False, True):
        T, q = np.ascontiguousarray(cfg.T_ee.copy()), np.ascontiguousarray(cfg.q.copy())
        out.append((kernels.fk(model, qa, g, T, q, interpreter=interp), T, q))
    (res, T, q), (resi, Ti, qi) = out
    assert np.all(res < 1e-10) and np.all(resi < 1e-10)
    np.testing.assert_allclose(T, Ti, rtol=0, atol=1e-9)
    np.testing.assert_allclose(q, qi, rtol=0, atol=1e-9)
    # the errors moved the EE: the FK did solve something
    assert np.max(np.abs(T[:, :3, 3] - cfg.T_ee[:, :3, 3])) > 1e-3


def test_general_emjm_matches_central_differences(model):
    X = uniform(model, 20, seed=45)
    cfg = kin.solve(model, X)
    J = _emjm(model, cfg, general=True)[0]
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
    # the limb-1 U centre A1 = (-900, 0, 300) is a literal constant (no table lookup)
    assert "- 900.0" in text and "+ 300.0" in text
    assert f'FINGERPRINT = "{m.fingerprint}"' in text and f"VERSION = {codegen.VERSION}" in text


def test_a_changed_geometry_gets_a_new_general_kernel():
    m = pe.load_model("fivebar")
    m2 = m.with_parameters(**{k: v * 1.01 for k, v in m.parameters.items()
                              if isinstance(v, float) and v > 10})
    a, b = kernels.general_kernel(m), kernels.general_kernel(m2)
    assert a is not b and a.FINGERPRINT == m.fingerprint and b.FINGERPRINT == m2.fingerprint
    X = uniform(m2, 50, seed=46)
    cfg = kin.solve(m2, X)
    assert rel(_emjm(m2, cfg, general=True)[0], _emjm(m2, cfg, interpreter=True)[0]) <= 1e-10
