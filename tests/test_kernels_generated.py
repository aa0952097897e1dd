"""The closed-form kernels generated per model (``pkmerror.core.kernels.codegen``) against the
general kernel (``pkmerror.core.kernels.general``), the screw route and central differences
of the exact model.

- every built-in: either a generated kernel or a one-line reason naming the model or limb;
  where generated, J == the general kernel and the screw route to 1e-10 of max |J| at 1,000
  poses, == central differences at 20, the same condition numbers (exact and bound);
- the structure is read from the joints, never the name: a renamed 6-UPS with turned U
  placements and other axis orders, and a 6-SPS, are covered and exact; the complete
  error set (translations inside the U) is not, and runs the general kernel alone;
- the cache: keyed by the source (fingerprint + generator version), a changed geometry
  gets a new kernel, a damaged cache file is rewritten, the folder follows
  NUMBA_CACHE_DIR and falls back to the temp dir;
- ``pkmerror kernel MODEL`` prints the source, or a one-line error.

Units mm, rad.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin
from pkmerror.analysis import validation
from pkmerror.core.kernels import codegen
from pkmerror.core.model import MACHINES
from fakes import rel, uniform

BUILTIN = sorted(p.stem for p in MACHINES.glob("*.toml"))
COVERED = [n for n in BUILTIN if codegen.coverage(pe.load_model(n)).startswith("generated")]


def _general(m, cfg, **kw):
    """J and cond by the model's general kernel (not its closed form)."""
    J = np.empty((len(cfg.q), 6, m.n_errors))
    cond = kernels.emjm(m, J, T_ee=cfg.T_ee, q=cfg.q, general=True, **kw)[0]
    return J, cond


def _variant(spherical_base=False) -> str:
    """The hexapod's file renamed, U placements turned, other U and S axis orders."""
    t = (MACHINES / "hexapod.toml").read_text().replace('name = "hexapod"',
                                                         'name = "gough-variant"')
    t = t.replace('  type = "U"\n  parent = "base"\n', '  type = "U"\n  parent = "base"\n'
                  '  rot = [["z", "th"]]\n  axes_of_motion = ["y", "x"]\n')
    t = t.replace('  type = "S"\n', '  type = "S"\n  axes_of_motion = ["y", "z", "x"]\n')
    if spherical_base:
        t = t.replace('  type = "U"\n', '  type = "S"\n').replace(
            'axes_of_motion = ["y", "x"]', 'axes_of_motion = ["y", "x", "z"]')
    return t


@pytest.mark.parametrize("name", BUILTIN)
def test_every_builtin_is_generated_or_says_why(name):
    m = pe.load_model(name)
    line = codegen.coverage(m)
    assert line.startswith(("generated kernel: ", "general kernel: "))
    assert (kernels.generated(m) is not None) == line.startswith("generated")
    if kernels.generated(m) is None:
        with pytest.raises(codegen.NotCovered, match=rf"{m.name}|limb '"):
            codegen.plan(m)
    assert "hexapod" in COVERED


@pytest.mark.parametrize("name", COVERED)
def test_generated_equals_the_general_kernel_and_the_screw_route(name):
    m = pe.load_model(name)
    X = uniform(m, 1000, seed=31)
    cfg = kin.solve(m, X)
    J, cond = em.emjm(m, X, return_cond=True)
    Ji, ci = _general(m, cfg, sing=em.SINGULAR_COND)
    assert rel(J, Ji) <= 1e-10
    assert rel(J[:200], em.emjm_full(m, X[:200], ik=cfg.take(slice(0, 200))).J) <= 1e-10
    np.testing.assert_allclose(cond, ci, rtol=1e-8)
    # the bound sqrt(tr H tr H^-1) where it clears the threshold, as the general kernel's
    Jb = np.empty_like(J)
    cb = kernels.emjm(m, Jb, T_ee=cfg.T_ee, q=cfg.q, exact=False, sing=1e8)[0]
    np.testing.assert_allclose(cb, _general(m, cfg, exact=False, sing=1e8)[1], rtol=1e-8)
    assert np.all(cb >= cond * (1 - 1e-12)) and np.all(cb <= 6 * cond)
    assert rel(Jb, J) <= 1e-13                # (the pose from T, not X: rounding)


@pytest.mark.parametrize("name", COVERED)
def test_generated_matches_central_differences(name):
    m = pe.load_model(name)
    X = uniform(m, 20, seed=32)
    Jfd = validation.finite_difference_emjm(m, X, ik=kin.solve(m, X))
    assert rel(em.emjm(m, X), Jfd) < 1e-6


@pytest.mark.parametrize("spherical_base", [False, True])
def test_structure_not_name(spherical_base):
    m = pe.loads_model(_variant(spherical_base))
    assert kernels.generated(m) is not None
    assert ("RRRPRRR" if spherical_base else "RRPRRR") in codegen.coverage(m)
    X = uniform(m, 200, seed=33)
    cfg = kin.solve(m, X)
    J = em.emjm(m, X)
    assert rel(J, em.emjm_full(m, X, ik=cfg).J) <= 1e-10
    # (S-P-S: the general kernel's zero pivot on each leg's idle spin costs it 4e-10)
    assert rel(J, _general(m, cfg)[0]) <= (1e-8 if spherical_base else 1e-10)


def test_complete_error_set_falls_back_to_the_general():
    mc = pe.load_model("hexapod").with_error_set("complete")
    with pytest.raises(codegen.NotCovered, match="limb 'L1'.*error slot"):
        codegen.plan(mc)
    assert kernels.generated(mc) is None
    X = uniform(mc, 100, seed=34)
    assert rel(em.emjm(mc, X), em.emjm_full(mc, X).J) <= 1e-10


def test_a_changed_geometry_never_reuses_a_kernel():
    m = pe.load_model("hexapod")
    m2 = m.with_parameters(ra=410.0)
    assert m2.fingerprint != m.fingerprint
    g, g2 = kernels.generated(m), kernels.generated(m2)
    assert g is not g2 and g.FINGERPRINT == m.fingerprint and g2.FINGERPRINT == m2.fingerprint
    X = uniform(m2, 100, seed=35)
    cfg = kin.solve(m2, X)
    J2 = em.emjm(m2, X)
    assert rel(J2, _general(m2, cfg)[0]) <= 1e-10
    assert rel(em.emjm(m, X), J2) > 1e-3              # the other machine's J differs


def test_cache_folder_and_a_damaged_file(tmp_path, monkeypatch):
    m = pe.load_model("hexapod")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "nb"))
    assert codegen.cache_dir() == tmp_path / "nb" / "pkmerror-kernels"
    text = codegen.source(m) + "\n# a test copy\n"        # its own cache key
    key = hashlib.sha256(text.encode()).hexdigest()[:32]
    path = codegen.cache_dir() / f"pkmerror_kernel_{key}.py"
    path.write_text("garbage = (")                          # a half-written file
    mod = codegen.load(m, text)
    assert path.read_text() == text and mod.FINGERPRINT == m.fingerprint
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker / "nb"))  # cannot be a folder
    assert codegen.cache_dir().parent == Path(__import__("tempfile").gettempdir())


def test_cli_prints_the_source_or_one_line():
    env = {**os.environ, "COLUMNS": "40", "PYTHONPATH": str(Path(pe.__file__).parents[1])}
    run = lambda *a: subprocess.run([sys.executable, "-m", "pkmerror", "kernel", *a],
                                    capture_output=True, text=True, env=env)
    r = run("hexapod")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('"""Generated by pkmerror.core.kernels.codegen')
    assert "def emjm_x(" in r.stdout and pe.load_model("hexapod").fingerprint in r.stdout
    compile(r.stdout, "generated", "exec")
    for args in (("pkmt5",), ("hexapod", "--general")):      # the general kernel
        r = run(*args)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith('"""Generated by pkmerror.core.kernels.general')
        assert "def run(" in r.stdout and "def run_fk(" in r.stdout
        compile(r.stdout, "generated", "exec")
        # the model's numbers are listed after the structure's source
        assert f"# The run-time constants G of model {args[0]!r}" in r.stdout
    assert "# G1 = -900.0   (element 0: placement translation [0])" in run("pkmt5").stdout
    r = run("no-such-model")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1
    assert "no-such-model" in r.stderr and "Traceback" not in r.stderr


def test_out_float32_and_float64_written_in_place():
    m = pe.load_model("hexapod")
    X = uniform(m, 300, seed=36)
    J = em.emjm(m, X)
    for dt in (np.float64, np.float32):
        out = np.full((3, 100, 6, m.n_errors), 9.0, dtype=dt)
        assert em.emjm(m, X.reshape(3, 100, 6), out=out) is out
        tol = 1e-15 if dt == np.float64 else 1e-7
        assert rel(out.reshape(J.shape).astype(float), J) <= tol


@pytest.mark.parametrize("which", ["hexapod", "variant", "sps"])
def test_closed_form_ik_equals_the_general(which):
    """U-P-S legs: every joint in closed form (the U by Paden-Kahan subproblem 2, the S by
    Davenport angles) on the branch of home, == the general kernel's Gauss-Newton;
    S-P-S legs (an idle spin) keep the general kernel."""
    m = pe.load_model("hexapod") if which == "hexapod" else pe.loads_model(
        _variant(spherical_base=which == "sps"))
    assert kernels.generated(m).HAS_IK == (which != "sps")
    X = uniform(m, 300, seed=37)
    cfg = kin.solve(m, X)
    U, res, fail = kernels.ik(m, X, grid=kin.warm_start(m))
    assert np.all(fail == -1) and np.all(cfg.residual < 1e-10)
    np.testing.assert_allclose(cfg.q, U[:, :m.n_joints], rtol=0, atol=1e-8)
    # the closure of the exact model holds at the closed form's joints
    r = np.abs(kin.closure_residuals(m, cfg.T_ee, cfg.q))
    assert r.max() < 1e-9


@pytest.mark.parametrize("file", ["hexapod6.toml", "hexapod_written.toml"])
def test_six_leg_models_written_leg_by_leg(file):
    """Other files of six U-P-S legs (tests/models, each leg written out) are covered by
    their joints alone, EMJM and IK, and exact."""
    m = pe.load_model(Path(__file__).with_name("models") / file)
    assert kernels.generated(m) is not None and kernels.generated(m).HAS_IK
    X = uniform(m, 200, seed=38)
    cfg = kin.solve(m, X)
    U = kernels.ik(m, X, grid=kin.warm_start(m))[0]
    np.testing.assert_allclose(cfg.q, U[:, :m.n_joints], rtol=0, atol=1e-8)
    J = em.emjm(m, X)
    assert rel(J, em.emjm_full(m, X, ik=cfg).J) <= 1e-10
    assert rel(J, _general(m, cfg)[0]) <= 1e-10


@pytest.mark.parametrize("which", ["hexapod", "variant", "complete"])
def test_exact_fk_with_errors_equals_the_reference(which):
    """Generated exact FK (Newton on the legs' lengths with the errors, each leg's joints
    in closed form) == the reference Levenberg-Marquardt FK: the EE pose and every joint;
    the complete error set (rotations inside the U) keeps the general kernel."""
    m = {"hexapod": lambda: pe.load_model("hexapod"),
         "variant": lambda: pe.loads_model(_variant()),
         "complete": lambda: pe.load_model("hexapod").with_error_set("complete")}[which]()
    gen = kernels.generated(m)
    assert (gen is not None and gen.HAS_FK) == (which != "complete")
    X = uniform(m, 40, seed=39)
    cfg = kin.solve(m, X)
    g = np.random.default_rng(40).uniform(-0.2, 0.2, (len(X), m.n_errors))
    g = np.where(np.array(m.error_kinds) == "angle", np.radians(g), g)
    for start in (cfg, None):
        a = kin.solve_fk(m, cfg.actuators, g, start=start)
        b = kin.solve_fk(m, cfg.actuators, g, start=start, route="reference")
        assert a.converged.all() and np.all(a.residual < 1e-10)
        np.testing.assert_allclose(a.T_ee, b.T_ee, rtol=0, atol=1e-8)
        np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-7)
        # the erroneous machine's closures hold at a's joints
        assert np.abs(kin.closure_residuals(m, a.T_ee, a.q, g)).max() < 1e-9
