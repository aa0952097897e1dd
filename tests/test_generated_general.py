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
  structure, or a changed runtime, gets a new module;
- the chord step (the exact FK's last iterations) reuses the full step's factor.

Units mm, rad.
"""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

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
    # every joint, the spherical angles of point constraints included (recovered after the
    # reduced system), on the reference's branch
    np.testing.assert_allclose(U[:, :model.n_joints], ref.q, rtol=0, atol=1e-7)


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
    # every joint, the spherical angles of point constraints included (in closed form
    # after the reduced system)
    np.testing.assert_allclose(q, ref.q, rtol=0, atol=1e-7)
    # the errors moved the EE: the FK did solve something
    assert np.max(np.abs(T[:, :3, 3] - cfg.T_ee[:, :3, 3])) > 1e-3


def test_the_chord_step_reuses_the_factor_of_the_full_step(model):
    # every step of the kernel (each IK limb's, the exact FK's): the full step keeps its
    # Cholesky factor and column scales; the chord step on the same residual and Jacobian
    # is the same step, and on a new residual it solves the normal equations of the kept
    # Jacobian (damped as the full step was), written out here with numpy
    gen = kernels.general_kernel(model)
    mod, rng = gen.module, np.random.default_rng(47)
    text = Path(mod.__file__).read_text()
    steps = sorted(set(re.findall(r"def (step_\w+)\(r, Jm, lam, b, cn, Lf\)", text)))
    assert "step_fk" in steps and len(steps) >= 2
    for step in steps:                      # (mirrored limbs share one step)
        src = text[text.index(f"def {step}("):]
        src = src[:src.index("\n\n\n")]
        nu = int(re.search(r"(\d+) unknowns", src).group(1))
        w = mod.work(gen.G)
        w.Jm[:], w.H[:] = 0.0, 0.0
        for i, k in re.findall(r"Jm\[(\d+), (\d+)\]", src):
            w.Jm[int(i), int(k)] = rng.normal()
        w.r[:] = rng.normal(size=w.r.shape)
        lam = 1e-3
        getattr(mod, step)(w.r, w.Jm, lam, w.b, w.cn, w.H)
        full = w.b[:nu] * w.cn[:nu]
        w.b[:] = np.nan
        getattr(mod, "chord_" + step)(w.r, w.Jm, w.b, w.cn, w.H)
        assert np.max(np.abs(w.b[:nu] * w.cn[:nu] - full)) <= 1e-12 * np.max(np.abs(full)), step
        A = w.Jm[:, :nu] / np.sqrt(np.sum(w.Jm[:, :nu] ** 2, axis=0))
        r2 = rng.normal(size=w.r.shape)
        w.r[:] = r2
        getattr(mod, "chord_" + step)(w.r, w.Jm, w.b, w.cn, w.H)
        ref = np.linalg.solve(A.T @ A + lam * np.eye(nu), -A.T @ r2) / np.sqrt(
            np.sum(w.Jm[:, :nu] ** 2, axis=0))
        assert np.max(np.abs(w.b[:nu] * w.cn[:nu] - ref)) <= 1e-10 * np.max(np.abs(ref)), step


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
    # each revolute joint on a closure path: one cosine/sine pair of its value in the exact
    # FK, and at most one in any function that builds frames (the limbs' IK, the FK, the
    # EMJM); none for the spherical angles of point constraints (closed form after the
    # systems)
    cm = kernels.compile_model(m)
    on_path = general.ancestors(cm, list(cm.c_a) + list(cm.c_b))
    spherical = {int(cm.e_joint[e]) for es in general.spherical_ends(cm).values() for e in es}
    revolute = {int(cm.e_joint[e]) for e in on_path if cm.e_kind[e] == 1}
    assert len(spherical) == 6 and spherical < revolute
    functions = text.split("\ndef ")
    fk = next(f for f in functions if f.startswith("eval_fk("))
    for j in revolute:
        assert fk.count(f"cos_sin(q[{j}])") == (j not in spherical), j
        assert max(f.count(f"cos_sin(q[{j}])") for f in functions) == (j not in spherical), j
    assert "np.cos(" not in text and "np.sin(" not in text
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


def test_a_changed_runtime_gets_a_new_kernel_file(monkeypatch):
    # numba keys a module's cache on that module's file alone, yet links the runtime
    # helpers' machine code into it: the runtime's digest is in the text (so in its file name)
    from pkmerror.core.kernels import emit, runtime
    digest = hashlib.sha256(Path(runtime.__file__).read_bytes()).hexdigest()[:32]
    m, hexa = pe.load_model("pkmt5"), pe.load_model("hexapod")
    a = general.generate(m, kernels.compile_model(m), codegen.VERSION)
    assert f'RUNTIME = "{digest}"' in a.text
    assert f'RUNTIME = "{digest}"' in codegen.source(hexa)
    monkeypatch.setattr(general, "runtime_digest", lambda: "0" * 32)
    monkeypatch.setattr(codegen, "runtime_digest", lambda: "0" * 32)
    b = general.generate(m, kernels.compile_model(m), codegen.VERSION)
    assert b.structure != a.structure and b.text.replace(b.structure, "") != a.text.replace(
        a.structure, "")
    assert f'RUNTIME = "{"0" * 32}"' in codegen.source(hexa)
    assert emit.runtime_digest() == digest


def test_point_constraints_are_found_from_the_joints():
    """A closure that ends three passive revolute joints about successive coordinate axes
    through one point, free of error slots, is a point constraint, whatever the machine:
    pkmt5's two S joints, the delta's six, none on the five-bar; an error slot on the S
    keeps the closure whole."""
    names = lambda m: sorted(m.joint_names[int(kernels.compile_model(m).e_joint[e])]
                             for es in general.spherical_ends(kernels.compile_model(m)).values()
                             for e in es)
    pk = pe.load_model("pkmt5")
    assert names(pk) == sorted(f"{l}.S.{i}" for l in ("L2", "L3") for i in (1, 2, 3))
    assert len(names(pe.load_model("delta"))) == 18
    assert names(pe.load_model("fivebar")) == []
    text = (MACHINES / "pkmt5.toml").read_text().replace(
        '  axes_of_motion = ["x", "y", "z"]\n  init = ["48*deg", "-24*deg", "-90*deg"]',
        '  axes_of_motion = ["x", "y", "z"]\n  init = ["48*deg", "-24*deg", "-90*deg"]\n'
        '  errors = [{ name = "S.tilt", motion = "rx", doc = "S frame tilt", kind = "angle" }]'
        ).replace('"Cee.x", "Cee.y", "Cee.z"]', '"Cee.x", "Cee.y", "Cee.z", "S.tilt"]')
    ms = pe.loads_model(text, check=False)          # (the structure only: no kernel built)
    assert "L2.S.tilt" in ms.error_names
    assert not any(n.startswith(("L2.S", "L3.S")) for n in names(ms))
    # the generated IK reduces pkmt5's S limbs (their angles in closed form in the converged
    # evaluation), not limb 1; and the exact FK reduces both
    gen = general.generate(pk, kernels.compile_model(pk), codegen.VERSION)
    evals = {n: b for n, b in re.findall(r"def eval_(\w+)\((.*?)\n\n\n", gen.text, flags=re.S)}
    assert sorted(evals) == ["L0", "L1", "L2", "fk"]
    # the converged evaluation stores each point constraint's rotation, and the angles
    # follow from those in spherical_<system>
    assert [n for n, b in evals.items() if "M[0, 0] = " in b] == ["L1", "L2", "fk"]
    sph = dict(re.findall(r"def spherical_(\w+)\((.*?)\n\n\n", gen.text, flags=re.S))
    assert sorted(sph) == ["L1", "L2", "fk"]
    assert sph["fk"].count("euler_angles(") == 2 and sph["L1"].count("euler_angles(") == 1


@pytest.mark.parametrize("axes", [(i, j, k) for i in range(3) for j in range(3)
                                  for k in range(3) if i != j and j != k])
def test_spherical_angles_in_closed_form(axes):
    """runtime.euler_angles inverts the product of three turns about signed coordinate
    axes (all 12 Tait-Bryan and proper Euler orders), against scipy's rotations: the
    angles it returns rebuild M, and near the warm start they are the angles that made it;
    at the lock (first and last axes aligned) M is still rebuilt."""
    from scipy.spatial.transform import Rotation
    from pkmerror.core.kernels.runtime import euler_angles

    def turn(k, t):
        return Rotation.from_rotvec(t * np.eye(3)[k]).as_matrix()

    rng, (i, j, k) = np.random.default_rng(sum(axes)), axes
    for trial in range(60):
        s, th = rng.choice([-1.0, 1.0], 3), rng.uniform(-3.0, 3.0, 3)
        lock = trial % 20 == 0
        if lock:
            th[1] = (np.pi / 2 if k != i else 0.0) * s[1]
        M = turn(i, s[0] * th[0]) @ turn(j, s[1] * th[1]) @ turn(k, s[2] * th[2])
        q = np.zeros(5)
        q[[0, 2, 4]] = th + rng.normal(0.0, 0.2, 3)
        euler_angles(M, i, j, k, s[0], s[1], s[2], q, 0, 2, 4)
        M2 = turn(i, s[0] * q[0]) @ turn(j, s[1] * q[2]) @ turn(k, s[2] * q[4])
        np.testing.assert_allclose(M2, M, rtol=0, atol=1e-12)
        if not lock:
            np.testing.assert_allclose(q[[0, 2, 4]], th, rtol=0, atol=1e-9)


def test_the_condition_number_without_allocation():
    """runtime.cond6 (cyclic Jacobi on a scratch copy: the kernels allocate nothing) against
    LAPACK's eigenvalues: sqrt(max / min) of random SPD 6 x 6 matrices with eigenvalue
    ratios up to 1e10, inf for a singular or indefinite one; H itself untouched."""
    from pkmerror.core.kernels.runtime import cond6
    rng = np.random.default_rng(61)
    A = np.empty((6, 6))
    for trial in range(200):
        Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
        ev = 10.0 ** rng.uniform(0.0, 10.0 * (trial % 5) / 4, 6)
        H = (Q * ev) @ Q.T
        H = 0.5 * (H + H.T)
        H0 = H.copy()
        ref = np.linalg.eigvalsh(H)
        got = cond6(H, A)
        assert np.array_equal(H, H0)
        np.testing.assert_allclose(got, np.sqrt(ref[-1] / ref[0]), rtol=1e-6)
    H = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 0.0])
    assert cond6(H, A) == np.inf
    H[5, 5] = -1.0
    assert cond6(H, A) == np.inf
    assert cond6(np.eye(6), A) == 1.0


def test_the_cosine_and_sine_of_the_kernels():
    """runtime.cos_sin (reduced by pi / 2 in three parts, fdlibm's polynomials) against
    libm to 2 ulp of 1 over angles from 1e-300 to 1e5 rad and at multiples of pi / 4 (the
    quadrant swaps), the tiny sines at multiples of pi to 4 ulp of themselves (the
    reduction's three parts), and libm's own answer beyond 1e5 rad, at inf and at NaN."""
    from pkmerror.core.kernels.runtime import cos_sin
    rng = np.random.default_rng(62)
    x = np.concatenate([rng.uniform(-7.0, 7.0, 4000), 10.0 ** rng.uniform(-300, 5, 2000),
                        -(10.0 ** rng.uniform(-12, 5, 2000)), np.arange(-400, 401) * np.pi / 4,
                        [0.0, -0.0, 99999.9, 1e5, -1e5, 3e7, 1e300]])
    for v in x:
        c, s = cos_sin(v)
        assert abs(c - np.cos(v)) <= 4.5e-16 and abs(s - np.sin(v)) <= 4.5e-16, v
    for v in (1e5, 3e7, 1e300):
        assert cos_sin(v) == (np.cos(v), np.sin(v))
    # near a multiple of pi the sine is tiny (1.2e-16 k) and keeps its digits only if the
    # reduction errs by less than about 1e-31: within 4 ulp of libm's value
    for k in range(1, 2001):
        x = k * np.pi
        c, s = cos_sin(x)
        assert abs(s - np.sin(x)) <= 4 * np.spacing(abs(np.sin(x))), k
        assert abs(c) == 1.0
    for v in (np.inf, -np.inf, np.nan):
        assert all(np.isnan(cos_sin(v)))


def test_every_kernel_takes_one_scratch_type():
    """The scratch a caller passes (one Work a thread and model) is one class for every
    generated module, so numba's dispatcher, which keys a namedtuple argument on its
    fields, finds each model's own compiled signature (a class per module sent the second
    model of a process down the slow path on every call); and each model gets its own,
    holding its run-time constants."""
    from numba import typeof
    from pkmerror.core.kernels import runtime
    a, b = (kernels.general_kernel(pe.load_model(n)) for n in ("pkmt5", "prs3"))
    wa, wb = kernels._work(a), kernels._work(b)
    assert type(wa) is runtime.Work and type(wb) is runtime.Work
    assert typeof(wa) == typeof(wb)
    assert wa.G is a.G and wb.G is b.G and kernels._work(a) is wa


def test_the_fused_ik_solves_spherical_angles_only_where_a_limit_reads_them():
    """pe.emjm checks the strokes on the fused IK's joints: pkmt5's limits are on its
    sliders and strut, so the spherical angles of its two S joints (six joints, the EMJM
    reads none) stay unsolved, NaN in q_out, every other joint the reference IK's; a limit
    on one of them makes the kernel solve them all, and pe.emjm(limits="nan") then flags
    exactly the poses whose angle the reference IK puts outside that range."""
    import dataclasses
    m = pe.load_model("pkmt5")
    X = uniform(m, 300, seed=71)
    ref = kin.solve(m, X).q
    sph = list(kernels.point_angles(m))
    assert len(sph) == 6 and not set(sph) & set(m.actuated)
    rest = [j for j in range(m.n_joints) if j not in sph]
    J, qo = np.empty((len(X), 6, m.n_errors)), np.empty((len(X), m.n_joints))
    kernels.emjm(m, J, X, kin.warm_start(m), q_out=qo)
    assert np.isnan(qo[:, sph]).all()
    np.testing.assert_allclose(qo[:, rest], ref[:, rest], rtol=0, atol=1e-8)
    j = sph[1]
    lim = np.array(m.limits, float)
    lo, hi = np.quantile(ref[:, j], [0.2, 0.8])
    lim[j] = [lo, hi]
    m2 = dataclasses.replace(m, limits=lim)
    kernels.emjm(m2, J, X, kin.warm_start(m2), q_out=qo)
    np.testing.assert_allclose(qo, ref, rtol=0, atol=1e-8)
    Jn = pe.emjm(m2, X, limits="nan")
    outside = (ref[:, j] < lo) | (ref[:, j] > hi)
    assert 0 < outside.sum() < len(X)
    np.testing.assert_array_equal(np.isnan(Jn).all(axis=(1, 2)), outside)
