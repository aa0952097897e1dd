"""The model-format features: limb patterns, task presets, the [tolerances] table, the checks
on load (actuators against task DoF, J_x rank at home) and non-finite error values."""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.core.model import MACHINES

MODELS = Path(__file__).with_name("models")
HEXAPOD = (MACHINES / "hexapod.toml").read_text()
WRITTEN = MODELS / "hexapod_written.toml"
DEG = math.pi / 180


def same_mechanism(a, b):
    """Element by element: names, parents, kinds, axes, placements, error slots."""
    assert len(a.elements) == len(b.elements)
    for ea, eb in zip(a.elements, b.elements):
        assert (ea.name, ea.parent, ea.kind, ea.joint, ea.actuated) == \
               (eb.name, eb.parent, eb.kind, eb.joint, eb.actuated)
        np.testing.assert_allclose(ea.axis, eb.axis, atol=1e-15)
        np.testing.assert_allclose(ea.placement, eb.placement, atol=1e-12)
        assert ea.slots == eb.slots
    assert [(e.name, e.kind, e.element, e.motion, e.sign) for e in a.errors] == \
           [(e.name, e.kind, e.element, e.motion, e.sign) for e in b.errors]
    assert [l.closures for l in a.limbs] == [l.closures for l in b.limbs]


# --------------------------------------------------------------------------- patterns
def test_pattern_hexapod_is_the_written_out_one():
    """The 80-line pattern file and the 274-line written-out file (today's format, kept as
    the regression case) are the same machine, frame by frame and in their EMJM."""
    assert len(HEXAPOD.splitlines()) <= 80
    m, w = pe.load_model("hexapod"), pe.load_model(WRITTEN)
    same_mechanism(m, w)
    assert m.n_errors == 42 and m.n_actuators == 6 and m.error_names[-1] == "L6.B.z"
    assert m.limbs[3].doc == "leg 4: U at a_4 on the base, actuated leg, S at b_4 on the platform"
    assert m.error_docs[0] == "base joint a_1: x position"
    X = np.array([[10.0, -20.0, 520.0, 3 * DEG, -5 * DEG, 7 * DEG]])
    np.testing.assert_allclose(pe.emjm(m, X), pe.emjm(w, X), atol=1e-12)


def test_rotation_pattern_is_the_limb_turned_about_the_axis():
    m = pe.load_model("rps3")
    # leg i: the base frame A and the platform frame Bp turned by 120 (i - 1) deg about z
    for i, limb in enumerate(m.limbs):
        R = np.array([[np.cos(i * 2 * np.pi / 3), -np.sin(i * 2 * np.pi / 3), 0],
                      [np.sin(i * 2 * np.pi / 3), np.cos(i * 2 * np.pi / 3), 0], [0, 0, 1]])
        A = m.elements[limb.elements[0]]
        Bp = m.elements[limb.elements[-1]]
        np.testing.assert_allclose(A.placement[:3, :3], R, atol=1e-15)
        np.testing.assert_allclose(A.placement[:3, 3], R @ [300.0, 0, 0], atol=1e-12)
        np.testing.assert_allclose(Bp.placement[:3, 3], R @ [150.0, 0, 0], atol=1e-12)
        # a child frame keeps its own placement (relative to its parent)
        Rj = m.elements[limb.elements[1]]
        np.testing.assert_allclose(Rj.placement, m.elements[m.limbs[0].elements[1]].placement)
    assert [l.name for l in m.limbs] == ["L1", "L2", "L3"]


TOY = '''
[parameters]
r = 100.0
[task]
preset = "xyz"
[workspace]
x = [-1, 1]
y = [-1, 1]
z = [-1, 1]
home = [0, 0, 0]
[[limb]]
name = "L{i}"
PATTERN
  [[limb.joint]]
  name = "P"
  type = "P"
  parent = "base"
  origin = ORIGIN
  actuated = true
  errors = [{ name = "P{i}.zero", motion = "tz", kind = "length", doc = "slider {i}" }]
  [[limb.joint]]
  name = "E"
  parent = "ee"
  [[limb.closure]]
  a = "P"
  b = "E"
'''


def toy(pattern, origin='["r", 0, 0]'):
    return TOY.replace("PATTERN", pattern).replace("ORIGIN", origin)


def test_placements_and_values_patterns():
    text = toy('pattern = { placements = [{ origin = [0, 0, 5] }, { rot = [["z", "90*deg"]] }, '
               '{ origin = [1, 2, 3], rot = [["x", "v"]] }], values = { v = [0, 0, "30*deg"] } }',
               origin='["r*i", 0, 0]')
    m = pe.loads_model(text, check=False)
    P = [m.elements[l.elements[0]].placement for l in m.limbs]
    np.testing.assert_allclose(P[0][:3, 3], [100, 0, 5])          # i = 1, shifted by 5 in z
    np.testing.assert_allclose(P[1][:3, 3], [0, 200, 0], atol=1e-12)   # turned by 90 deg
    c, s = np.cos(30 * DEG), np.sin(30 * DEG)
    np.testing.assert_allclose(P[2][:3, :3], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(P[2][:3, 3], [301, 2, 3], atol=1e-12)
    assert m.error_names == ("L1.P1.zero", "L2.P2.zero", "L3.P3.zero")
    assert m.error_docs == ("slider 1", "slider 2", "slider 3")
    # the EE-rooted frames are placed too (in EE axes)
    np.testing.assert_allclose(m.elements[m.limbs[1].elements[1]].placement[:3, :3],
                               P[1][:3, :3], atol=1e-15)


@pytest.mark.parametrize("pattern, message", [
    ("pattern = { count = 0 }", r"pattern.count: expected an integer >= 1, got 0"),
    ("pattern = { }", r"pattern: give 'count', 'placements' or 'values'"),
    ("pattern = { count = 3, values = { v = [1, 2] } }",
     r"pattern: the instance counts disagree \(count 3, values.v 2\)"),
    ('pattern = { count = 2, axis = "z", placements = [{}, {}] }',
     r"pattern: give either 'axis' \(a rotation pattern\) or 'placements', not both"),
    ('pattern = { count = 2, angle = "1" }', r"pattern.angle: a rotation pattern needs 'axis'"),
    ("pattern = { values = { r = [1, 2] } }",
     r"instance parameter 'r' would hide the parameter of the same name"),
    ('pattern = { count = 2, axes = "z" }', r"pattern.axes: unknown key; did you mean 'axis'\?"),
    ('pattern = { values = { v = [1, "w"] } }', r"\(instance 2\).values.v: unknown name 'w'"),
])
def test_pattern_errors(pattern, message):
    with pytest.raises(pe.ModelError, match=message):
        pe.loads_model(toy(pattern), check=False)


def test_pattern_needs_i_in_the_limb_name():
    with pytest.raises(pe.ModelError, match=r"limb name must contain '\{i\}'"):
        pe.loads_model(toy("pattern = { count = 2 }").replace('name = "L{i}"', 'name = "L"'),
                       check=False)


def test_todays_hand_written_files_load_unchanged():
    """Files without the new keys give the models they gave before (pkmt5's error order,
    the five-bar and prs3 written limb by limb)."""
    for src in (MACHINES / "pkmt5.toml", MACHINES / "prs3.toml", MODELS / "fivebar.toml",
                WRITTEN):
        m = pe.load_model(src)
        assert m.n_actuators == len(m.task_names)
    five_builtin, five_test = pe.load_model("fivebar"), pe.load_model(MODELS / "fivebar.toml")
    same_mechanism(five_builtin, five_test)


# --------------------------------------------------------------------------- presets
def test_presets_equal_their_explicit_forms():
    explicit = pe.load_model(WRITTEN)
    preset = pe.load_model("hexapod")
    assert preset.task_names == ("x", "y", "z", "alpha", "beta", "gamma")
    assert preset.task_kinds == ("length",) * 3 + ("angle",) * 3
    assert preset.pose_spec == explicit.pose_spec == ((0, "x"), (1, "y"), (2, "z"),
                                                      (3, "alpha"), (4, "beta"), (5, "gamma"))
    # xyz-ab is pkmt5's form: T(x,y,z) Ry(beta) Rx(alpha) Rz(gamma), gamma free
    pk = (MACHINES / "pkmt5.toml").read_text()
    text = re.sub(r'coordinates = .*\nkinds = .*\npose = .*\nfree = .*\n',
                  'preset = "xyz-ab"\n', pk, count=1)
    assert text != pk
    a, b = pe.load_model("pkmt5"), pe.loads_model(text)
    assert (a.task_names, a.task_kinds, a.pose_spec, a.free_names) == \
           (b.task_names, b.task_kinds, b.pose_spec, b.free_names)
    # a subset of a preset's coordinates, the others free or dropped
    r = pe.load_model("rps3")
    assert r.task_names == ("z", "alpha", "beta") and r.free_names == ("x", "y", "gamma")
    assert r.task_kinds == ("length", "angle", "angle")
    d = pe.load_model("delta")
    assert d.pose_spec == ((0, "x"), (1, "y"), (2, "z")) and d.free_names == ()
    t = pe.load_model("tricept")
    assert [a for _, a in t.pose_spec] == ["x", "y", "z", "beta", "alpha", "gamma"]


@pytest.mark.parametrize("task, message", [
    ('preset = "xyz-abc"', r"task.preset: unknown preset 'xyz-abc' \(known: xyz-rpy, xyz-ab, xyz\)"),
    ('preset = "xyz"\npose = ["tx x"]', r"task.pose: give either 'preset' or 'pose', not both"),
    ('preset = "xyz"\ncoordinates = ["x", "phi"]', r"task.coordinates: 'phi' is not a coordinate of preset 'xyz'"),
    ('preset = "xyz"\nfree = ["psi"]', r"task.free: 'psi' is not a coordinate of preset 'xyz'"),
])
def test_preset_errors(task, message):
    with pytest.raises(pe.ModelError, match=message):
        pe.loads_model(toy("pattern = { count = 3 }").replace('preset = "xyz"', task),
                       check=False)


# --------------------------------------------------------------------------- tolerances
def test_tolerances_table():
    m = pe.load_model("hexapod")
    tol = dict(zip(m.error_names, m.tolerances))
    assert tol["L3.A.y"] == 0.02 and tol["L6.B.z"] == 0.02 and tol["L1.leg.zero"] == 0.01
    d = pe.load_model("delta")
    tol = dict(zip(d.error_names, d.tolerances))
    assert tol["L2.R1.zero"] == pytest.approx(0.005 * DEG)      # deg in the file, rad here
    assert tol["L1.rod_b.len"] == 0.005
    # default 0.1 mm / 0.1 deg where the table gives nothing; a later entry overrides
    text = HEXAPOD.replace('"L*.leg.zero" = 0.01  # leg length calibration, mm',
                           '"L2.leg.zero" = 0.3\n"L*.B.x" = 0.5\n"L1.B.x" = 0.05')
    m2 = pe.loads_model(text, check=False)
    tol = dict(zip(m2.error_names, m2.tolerances))
    assert tol["L1.leg.zero"] == 0.1 and tol["L2.leg.zero"] == 0.3
    assert tol["L1.B.x"] == 0.05 and tol["L3.B.x"] == 0.5 and tol["L3.B.y"] == 0.02
    # every model has them: a file without a table gets the defaults
    from pkmerror.analysis.sensitivity import resolve_tolerances
    p = pe.load_model("pkmt5")
    expect = np.where(np.array(p.error_kinds) == "angle", 0.1 * DEG, 0.1)
    np.testing.assert_allclose(p.tolerances, expect)
    np.testing.assert_allclose(p.tolerances, resolve_tolerances(p.error_names, p.error_kinds))
    # the complete set keeps the entries that match its names, and no others are refused
    mc = pe.load_model("hexapod").with_error_set("complete")
    assert mc.tolerances.shape == (mc.n_errors,)


@pytest.mark.parametrize("entry, message", [
    ('"L*.C.x" = 0.1', r"tolerances.'L\*.C.x': matches no error of the model"),
    ('"L1.A.q" = 0.1', r"tolerances.L1.A.q: matches no error of the model; did you mean 'L1.A.[xyz]'\?"),
    ('"L1.A.x" = -1', r"tolerances.L1.A.x: a tolerance must be finite and >= 0, got -1.0"),
    ('"L1.A.x" = "a"', r"tolerances.L1.A.x: expected a number \(mm or deg\), got 'a'"),
    ('"L1.A.x" = nan', r"tolerances.L1.A.x: a tolerance must be finite"),
])
def test_tolerance_errors(entry, message):
    text = HEXAPOD.replace("[tolerances]\n", f"[tolerances]\n{entry}\n")
    with pytest.raises(pe.ModelError, match=message):
        pe.loads_model(text, check=False)


# --------------------------------------------------------------------------- checks on load
def test_under_actuated_hexapod_is_refused_on_load_with_the_counts():
    with pytest.raises(pe.ModelError, match=r"^model 'hexapod5': 5 actuators for 6 task "
                                            r"degrees of freedom \(x, y, z, alpha, beta, gamma\)"):
        pe.load_model(MODELS / "hexapod5.toml")


def test_singular_home_is_refused_on_load_with_the_rank():
    """Six vertical legs (platform joints right above the base joints) cannot hold the
    platform against a horizontal force: J_x has rank 3 at home."""
    text = (HEXAPOD.replace("rb = 250.0", "rb = 400.0")
            .replace('ph = ["tb - 60*deg", "60*deg - tb", "60*deg + tb", "180*deg - tb", '
                     '"180*deg + tb", "300*deg - tb"]',
                     'ph = ["-ta", "ta", "120*deg - ta", "120*deg + ta", "240*deg - ta", '
                     '"240*deg + ta"]'))
    assert text != HEXAPOD
    with pytest.raises(pe.ModelError, match=r"J_x at home is singular, rank 3 of 6: the 6 "
                                            r"actuators control 3 of its 6 task degrees of "
                                            r"freedom \(x, y, z, alpha, beta, gamma\)"):
        pe.loads_model(text)
    assert pe.loads_model(text, check=False).n_actuators == 6


def test_init_is_optional_where_home_assembles_from_zero():
    """The hexapod gives no init: its home assembles from all joints at 0 (legs of zero
    length), on the branch of positive leg lengths."""
    m = pe.load_model("hexapod")
    assert all(el.init == 0.0 for el in m.elements)
    q = pe.inverse_kinematics(m, m.home)
    np.testing.assert_allclose(q, np.sqrt(np.sum((np.array([250.0 * np.cos(48 * DEG),
                                                            250.0 * np.sin(-48 * DEG), 500.0])
                                                  - [400.0 * np.cos(12 * DEG),
                                                     -400.0 * np.sin(12 * DEG), 0]) ** 2)))


def test_non_finite_error_values_are_refused_by_name():
    m = pe.load_model("fivebar")
    with pytest.raises(pe.InputError, match=r"error 'LA.link1.len' of model 'fivebar' has the "
                                            r"non-finite value nan"):
        m.error_vector({"LA.link1.len": float("nan")})
    g = np.zeros((3, m.n_errors))
    g[2, 7] = np.inf
    with pytest.raises(pe.InputError, match=r"error 'LB.R1.zero' .* non-finite value inf"):
        m.error_vector(g)
    with pytest.raises(pe.InputError, match=r"LA.A.x"):
        pe.pose_error(m, m.home, {"LA.A.x": float("-inf")})


def test_docs_print_the_hexapod_in_full():
    doc = (Path(__file__).parents[1] / "docs" / "model-format.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", doc, flags=re.S)
    assert [b for b in blocks if b.startswith("# A 6-UPS")] == [HEXAPOD]
    import tomllib
    for b in blocks:                      # every snippet is valid TOML
        tomllib.loads(b)


def test_instance_number_in_expressions_and_mirror_of_an_instance():
    text = toy("pattern = { count = 2 }", origin='["r{i}", 0, 0]').replace(
        "r = 100.0", "r1 = 10.0\nr2 = 20.0")
    text += '\n[[limb]]\nname = "M"\nmirror_of = "L2"\nplane = "yz"\n'
    m = pe.loads_model(text, check=False)
    P = [m.elements[l.elements[0]].placement[:3, 3] for l in m.limbs]
    np.testing.assert_allclose(P, [[10, 0, 0], [20, 0, 0], [-20, 0, 0]])
    assert m.error_names == ("L1.P1.zero", "L2.P2.zero", "M.P2.zero")


def test_check_command_refuses_the_five_leg_hexapod():
    from typer.testing import CliRunner

    from pkmerror.cli.base import app
    r = CliRunner().invoke(app, ["check", str(MODELS / "hexapod5.toml")])
    assert r.exit_code == 2
    assert "5 actuators for 6 task degrees of freedom" in " ".join(r.output.split())
