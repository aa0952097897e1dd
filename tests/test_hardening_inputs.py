"""Issue 16, part B: hostile inputs end in one plain line naming the key, value or path
(exit 2 on the command line, no traceback) or in a correct result; plausible-but-odd
inputs warn (PkmWarning, one ``warning: ...`` line on the command line)."""
from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.core import kinematics as kin
from pkmerror import sweep
from pkmerror.cli.base import app
from pkmerror.errors import InputError, ModelError, PkmWarning
from pkmerror.core.model import MACHINES
from pkmerror.analysis.sensitivity import resolve_tolerances

from fakes import INCLINED_PRS

MODELS = Path(__file__).with_name("models")
FIVEBAR = (MODELS / "fivebar.toml").read_text()
HEXAPOD = (MACHINES / "hexapod.toml").read_text()


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], prog_name="pkmerror")


def one_error_line(r, *fragments):
    """Exit 2, exactly one line 'error: ...' holding every fragment, no traceback."""
    assert r.exit_code == 2, (r.output, r.exception)
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = r.output.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


def edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# --------------------------------------------------------------------------- model files
BIG = "1" + "0" * 399
FILE_CASES = {
    "400-digit integer": (edit(FIVEBAR, "d = 200.0", f"d = {BIG}"),
                          ["parameters.d: the integer of 400 digits is too large"]),
    "5000-digit integer (past Python's int limit)": (
        edit(FIVEBAR, "d = 200.0", "d = 1" + "0" * 4999), ["invalid TOML: a number too large"]),
    "integer inside an expression": (edit(FIVEBAR, "d = 200.0", f'd = "{BIG} * 2"'),
                                     ["parameters.d: the integer of 400 digits"]),
    "1e300 mm": (edit(FIVEBAR, "d = 200.0", "d = 1e300"),
                 ["parameters.d: 1e+300 is too large to be a dimension (at most 1e+12"]),
    "1e300 mm by an expression": (edit(FIVEBAR, "l1 = 300.0", 'l1 = "1e6 * 1e7"'),
                                  ["parameters.l1: '1e6 * 1e7' is too large to be a "
                                   "dimension"]),
    "20,000 terms": (edit(FIVEBAR, "l1 = 300.0", 'l1 = "' + "1+" * 20000 + '300"'),
                     ["parameters.l1: an expression of 40003 characters is too long"]),
    "deep nesting": (edit(FIVEBAR, "l1 = 300.0", 'l1 = "' + "-" * 300 + '300"'),
                     ["parameters.l1: the expression is nested too deeply"]),
    "deep calls": (edit(FIVEBAR, "l1 = 300.0", 'l1 = "' + "abs(" * 60 + "300" + ")" * 60 + '"'),
                   ["parameters.l1: the expression is nested too deeply"]),
    "axis nan": (edit(FIVEBAR, 'init = "120*deg"', 'init = "120*deg"\n  axis = [0, 0, nan]'),
                 ["limb[0] (LA).joint[0] (R1).axis[2]: nan is not a finite number"]),
    "origin nan": (edit(FIVEBAR, 'origin = ["-d", 0, 0]', "origin = [nan, 0, 0]"),
                   ["limb[0] (LA).joint[0] (R1).origin[0]: nan is not a finite number"]),
    "init nan": (edit(FIVEBAR, 'init = "120*deg"', "init = nan"),
                 ["limb[0] (LA).joint[0] (R1).init: nan is not a finite number"]),
    "init inf": (edit(FIVEBAR, 'init = "120*deg"', "init = -inf"),
                 ["(R1).init: -inf is not a finite number"]),
    "home nan": (edit(FIVEBAR, "home = [0, 450]", "home = [0, nan]"),
                 ["workspace.home[1]: nan is not a finite number"]),
    "workspace inf": (edit(FIVEBAR, "x = [-100, 100]", "x = [-inf, 100]"),
                      ["workspace.x: -inf is not a finite number"]),
    "length_scale nan": (edit(FIVEBAR, 'name = "fivebar"', 'name = "fivebar"\nlength_scale = nan'),
                         ["machine.length_scale: nan is not a finite number"]),
    "length_scale negative": (edit(FIVEBAR, 'name = "fivebar"',
                                   'name = "fivebar"\nlength_scale = -5'),
                              ["machine.length_scale: must be > 0 (mm), got -5"]),
    "length_scale string": (edit(FIVEBAR, 'name = "fivebar"',
                                 'name = "fivebar"\nlength_scale = "big"'),
                            ["machine.length_scale: expected a number (mm)"]),
    "tolerance 1e300": (FIVEBAR + '\n[tolerances]\n"LA.A.x" = 1e300\n',
                        ["tolerances.LA.A.x: 1e+300 mm is not a plausible tolerance of the "
                         "length error 'LA.A.x' (at most 100 mm)"]),
    "angle tolerance 45 deg": (FIVEBAR + '\n[tolerances]\n"L?.R1.zero" = 45\n',
                               ["tolerances.'L?.R1.zero': 45 deg is not a plausible tolerance "
                                "of the angle error 'LA.R1.zero' (at most 10 deg)"]),
    "tolerance nan": (FIVEBAR + '\n[tolerances]\n"LA.A.x" = nan\n',
                      ["tolerances.LA.A.x: a tolerance must be finite and >= 0, got nan"]),
    "400-digit sign": (edit(FIVEBAR, '{ name = "A.x", motion = "tx", kind = "length" }',
                            f'{{ name = "A.x", motion = "tx", kind = "length", sign = {BIG} }}'),
                       ["(R1).errors[0] (A.x).sign: must be +1 or -1"]),
    "hook of the wrong signature": (edit(FIVEBAR, "[workspace]", '[ik]\nhook = "os:getcwd"\n\n'
                                                                 "[workspace]"),
                                    ["ik.hook 'os:getcwd' failed: TypeError:",
                                     "takes no arguments (2 given)"]),
    "hook that is no function": (edit(FIVEBAR, "[workspace]", '[ik]\nhook = "os:sep"\n\n'
                                                              "[workspace]"),
                                 ["ik.hook: 'os:sep' is a str, not a function"]),
}


@pytest.mark.parametrize("case", FILE_CASES)
def test_a_hostile_model_file_is_one_line_naming_the_key(case, tmp_path):
    text, fragments = FILE_CASES[case]
    path = tmp_path / "m.toml"
    path.write_text(text)
    one_error_line(invoke("errors", path), *fragments)


def pattern_text(count: int) -> str:
    return edit(HEXAPOD, "  [limb.pattern.values]", f"  [limb.pattern]\n  count = {count}\n"
                                                    "  [limb.pattern.values]")


@pytest.mark.parametrize("count, message", [
    (3_000_000, r"limb\[0\] \(L\{i\}\)\.pattern: 3000000 instances is too many \(at most "
                r"1000 a pattern\)"),
    (800, r"^limb: the model would have more than 5000 elements .*limb\[0\] reaches 5600"),
])
def test_patterns_are_counted_before_they_are_expanded(count, message):
    """7 elements a hexapod leg (U 2, P 1, S 3, the platform frame 1): 800 legs are 5600."""
    with pytest.raises(ModelError, match=message):
        pe.loads_model(pattern_text(count), check=False)


def test_limits_leave_real_models_alone():
    """Every built-in machine loads with no warning; the limits are far from them."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", PkmWarning)
        for p in sorted(MACHINES.glob("*.toml")):
            m = pe.load_model(p, check=False)
            assert len(m.elements) < pe.core.model.MAX_ELEMENTS / 10


def test_a_large_but_plausible_tolerance_is_kept():
    m = pe.loads_model(FIVEBAR + '\n[tolerances]\n"LA.A.x" = 99.5\n"L?.R1.zero" = 9.5\n',
                       check=False)
    i, j = m.error_index("LA.A.x"), m.error_index("LA.R1.zero")
    assert m.tolerances[i] == 99.5 and m.tolerances[j] == pytest.approx(math.radians(9.5))


# --------------------------------------------------------------------------- API types
@pytest.fixture(scope="module")
def fivebar():
    return pe.loads_model(FIVEBAR)


@pytest.mark.parametrize("X, what", [
    (np.array([0, 450 + 1e-3j]), "complex numbers"),
    (["0", "450"], "a string ('0')"),
    (np.array(["0", "450"]), "strings"),
    ([True, 450.0], "a boolean (True)"),
    (np.array([0, 1], dtype=bool), "booleans"),
])
def test_poses_must_be_real_numbers(fivebar, X, what):
    with pytest.raises(InputError, match=r"^X: expected real numbers, got " + re.escape(what)):
        pe.inverse_kinematics(fivebar, X)


def test_every_public_entry_point_refuses_complex_poses(fivebar):
    X = np.array([[0, 450 + 1e-3j]])
    calls = {"emjm": lambda: pe.emjm(fivebar, X),
             "sensitivity": lambda: pe.sensitivity(fivebar, "variance", X=X),
             "virtual_assembly": lambda: pe.virtual_assembly(fivebar, None, pose=X[0]),
             "allocate_tolerances": lambda: pe.allocate_tolerances(fivebar, 0.05, X=X),
             "forward_kinematics": lambda: pe.forward_kinematics(fivebar, X)}
    for name, call in calls.items():
        with pytest.raises(InputError, match=r"expected real numbers, got complex"):
            call()


def test_error_values_and_targets_must_be_real_numbers(fivebar):
    with pytest.raises(InputError, match=r"^error 'LA.A.x': expected a real number, got a "
                                         r"boolean"):
        pe.pose_error(fivebar, fivebar.home, {"LA.A.x": True})
    with pytest.raises(InputError, match=r"^error 'LA.A.x': expected a real number, got a "
                                         r"string"):
        pe.pose_error(fivebar, fivebar.home, {"LA.A.x": "0.01"})
    with pytest.raises(InputError, match=r"^error vector: expected real numbers, got complex"):
        pe.pose_error(fivebar, fivebar.home, np.full(fivebar.n_errors, 0.01 + 0j))
    with pytest.raises(InputError, match=r"^target_position \(mm\): expected a real number, "
                                         r"got a boolean"):
        pe.allocate_tolerances(fivebar, target_position=True)
    with pytest.raises(InputError, match=r"^target_position \(mm\): expected a real number, "
                                         r"got a string"):
        pe.allocate_tolerances(fivebar, target_position="0.05")
    with pytest.raises(InputError, match=r"^confidence: expected a real number, got a string"):
        pe.allocate_tolerances(fivebar, target_position=0.05, confidence="0.9")
    names, kinds = fivebar.error_names, fivebar.error_kinds
    with pytest.raises(InputError, match=r"tolerance of error 'LA.A.x': expected a real "
                                         r"number, got a boolean"):
        resolve_tolerances(names, kinds, {"LA.A.x": True})
    with pytest.raises(InputError, match=r"^tolerances: expected real numbers, got a string"):
        resolve_tolerances(names, kinds, ["0.1"] * len(names))
    with pytest.raises(InputError, match=r"tolerance of error 'LA.A.x' is 1e\+300 mm: not a "
                                         r"plausible tolerance of a length error"):
        resolve_tolerances(names, kinds, {"LA.A.x": 1e300})


def test_an_absurd_tolerance_on_the_command_line_is_one_line(tmp_path):
    one_error_line(invoke("sweep", "fivebar", "--param", "d=200", "--tolerance",
                          "LA.A.x=1e300", "--out", tmp_path / "o"),
                   "tolerance of error 'LA.A.x' is 1e+300 mm: not a plausible tolerance")
    assert not (tmp_path / "o").exists()


def test_real_numbers_still_pass_in_every_form(fivebar):
    """ints, numpy scalars and float32 arrays are numbers: the same pose error as floats."""
    g = {"LA.A.x": 0.01}
    ref = pe.pose_error(fivebar, fivebar.home, g)
    for X in ([0, 450], np.array([0, 450], dtype=np.int64), np.array([0, 450], np.float32)):
        np.testing.assert_allclose(pe.pose_error(fivebar, X, {"LA.A.x": np.float64(0.01)}),
                                   ref, atol=1e-12)


# --------------------------------------------------------------------------- FK plausibility
def test_fk_refuses_an_actuator_value_no_machine_takes(fivebar):
    one_error_line(invoke("fk", "fivebar", "--q", "1e308", "60"),
                   "actuator 'LA.R1' = 1e+308 deg", "not a plausible value", "10 turns")
    with pytest.raises(InputError, match=r"actuator 'LB.R1' = nan deg"):
        pe.forward_kinematics(fivebar, [2.0, np.nan])
    # a value of one turn and more is a real angle: the same pose as the value mod 360 deg
    q = np.radians([120.0, 60.0])
    T = pe.forward_kinematics(fivebar, q)
    T2 = pe.forward_kinematics(fivebar, q + [2 * np.pi, -2 * np.pi])
    np.testing.assert_allclose(T2, T, atol=1e-8)


# --------------------------------------------------------------------------- plausibility
def test_a_workspace_angle_beyond_one_turn_warns_with_the_degrees_spelling():
    text = edit(HEXAPOD, 'alpha = ["-10*deg", "10*deg"]', "alpha = [-10, 10]")
    with pytest.warns(PkmWarning, match=r'workspace.alpha: \[-10, 10\] rad is \[-573, 573\] '
                                        r'deg, .*write \["-10\*deg", "10\*deg"\]'):
        m = pe.loads_model(text, check=False)
    assert m.workspace_upper[3] == 10.0               # accepted as written


def test_a_home_outside_the_workspace_warns_on_one_cli_line(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(edit(FIVEBAR, "home = [0, 450]", "home = [0, 600]"))
    with pytest.warns(PkmWarning, match=r"workspace.home: y = 600 mm is outside the workspace "
                                        r"\[400, 500\] mm"):
        pe.load_model(path)
    r = invoke("errors", path)
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("warning: ")]
    assert lines == ["warning: workspace.home: y = 600 mm is outside the workspace "
                     "[400, 500] mm"], r.output


def test_a_singular_home_states_the_rank_against_the_task_dof():
    """The inclined 3-PRS at z = 250 mm: the legs lie flat, nothing holds z (fakes.py)."""
    text = edit(INCLINED_PRS, "home = [190, 0, 0]", "home = [250, 0, 0]")
    with pytest.raises(ModelError) as info:
        pe.loads_model(text)
    msg = str(info.value)
    assert "3 actuators control 0 of its 3 task degrees of freedom (z, alpha, beta)" in msg
    assert "needs 6" not in msg


def test_a_limb_that_cannot_reach_says_the_geometry_is_the_cause(tmp_path):
    """LB's base pivot 2000 mm further out: from (2200, 0) the EE point (0, 450) is
    sqrt(2200^2 + 450^2) away, and links of 300 + 400 mm miss it by the rest."""
    path = tmp_path / "m.toml"
    path.write_text(edit(FIVEBAR, 'origin = ["d", 0, 0]', 'origin = ["d + 2000", 0, 0]'))
    line = one_error_line(invoke("ik", path, "--pose", 0, 450),
                          "limb 'LB' does not close at the home pose: the geometry cannot "
                          "close, limb 'LB' misses by")
    assert "init" not in line
    miss = float(re.search(r"misses by ([0-9.e+]+) mm", line).group(1))
    assert miss == pytest.approx(math.hypot(2200, 450) - 700, abs=1.0)


def test_a_negative_prismatic_actuator_at_home_warns_naming_the_joint():
    """The hexapod's platform 500 mm below its base: from joint values 0 each leg solves to
    minus its length, |b_i - a_i| (the platform joints are 250 mm from the axis, 12 deg
    from the pair's bisector; the base joints 400 mm, 12 deg)."""
    text = edit(HEXAPOD, "h = 500.0", "h = -500.0")
    with pytest.warns(PkmWarning, match=r"the prismatic actuator 'L1.leg' is -?[0-9.]+ mm at "
                                        r"home \(negative\)") as rec:
        m = pe.loads_model(text)
    q = pe.inverse_kinematics(m, m.home)
    a = 400.0 * np.array([math.cos(-12 * math.pi / 180), math.sin(-12 * math.pi / 180), 0])
    b = np.array([250.0 * math.cos(-48 * math.pi / 180), 250.0 * math.sin(-48 * math.pi / 180),
                  -500.0])
    assert q[0] == pytest.approx(-np.linalg.norm(b - a), abs=1e-6)
    shown = float(re.search(r"'L1.leg' is (-?[0-9.]+) mm", str(rec[0].message)).group(1))
    assert shown == pytest.approx(q[0], abs=1e-3)


def test_a_negative_init_that_the_file_means_does_not_warn(pkmt5):
    """pkmt5's sliders are rail positions with a negative init: no warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", PkmWarning)
        pe.load_model("pkmt5")


# --------------------------------------------------------------------------- hooks
def test_a_hook_returning_the_wrong_shape_is_one_line(tmp_path, monkeypatch):
    (tmp_path / "badhook_inp.py").write_text("import numpy as np\n"
                                             "def act(m, T):\n    return np.zeros(3)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    text = edit(FIVEBAR, "[workspace]", '[ik]\nhook = "badhook_inp:act"\n\n[workspace]')
    with pytest.raises(ModelError, match=r"^ik.hook 'badhook_inp:act' returned shape \(3,\); "
                                         r"expected an array of shape \(1, 2\)"):
        pe.loads_model(text)


# --------------------------------------------------------------------------- sweep
def test_sweep_units_counts_and_design_bounds(fivebar):
    with pytest.raises(InputError, match=r"d is a length of model 'fivebar' .*'deg' does not "
                                         r"apply"):
        sweep.parse_param("d=200deg", fivebar)
    with pytest.raises(InputError, match=r"a range of COUNT 1 from 100 to 300 has no one value"):
        sweep.parse_param("d=100:300:1")
    assert list(sweep.parse_param("d=250:250:1")[1]) == [250.0]
    with pytest.raises(InputError, match=r"COUNT 1000000000 is more than the 100000 designs .*"
                                         r"use fewer designs"):
        sweep.parse_param("d=100:300:1e9")
    with pytest.raises(InputError, match=r"1000000 designs \(1000 x 1000\), more than 100000; "
                                         r"use fewer designs"):
        sweep.design_grid(fivebar, {"d": np.arange(1000.0), "l1": np.arange(1000.0)})
    # an angle parameter takes deg; one beyond a turn in rad warns
    tb = pe.loads_model(edit(FIVEBAR, "l2 = 400.0", 'l2 = 400.0\ntw = "5*deg"'), check=False)
    assert sweep.parse_param("tw=5deg", tb)[1][0] == pytest.approx(math.radians(5))
    with pytest.warns(PkmWarning, match=r"tw is an angle \(rad\); 30 rad is more than one turn"):
        sweep.parse_param("tw=30", tb)


def test_sweep_cli_refuses_deg_on_a_length(tmp_path):
    one_error_line(invoke("sweep", "fivebar", "--param", "d=200deg", "--out", tmp_path / "o"),
                   "--param 'd=200deg': d is a length")
    assert not (tmp_path / "o").exists()


SWEEP = {"n_samples": 16, "monte_carlo": 20, "verify_poses": 0, "verify_draws": 0}


def test_the_sweep_uses_the_model_files_tolerances():
    """The linear model: every tolerance doubled doubles the Monte Carlo |dp| of the same
    draws. The file's table at twice the defaults (0.2 mm, 0.2 deg) gives twice the figure
    of the same machine without a table (the defaults 0.1 mm, 0.1 deg)."""
    plain = pe.loads_model(FIVEBAR)
    doubled = pe.loads_model(FIVEBAR + '\n[tolerances]\n"*" = 0.2\n"L?.R1.zero" = 0.2\n')
    a = sweep.sweep(plain, {"d": [200.0]}, **SWEEP)
    b = sweep.sweep(doubled, {"d": [200.0]}, **SWEEP)
    assert a.dp_max_mean.values[0] > 0
    np.testing.assert_allclose(b.dp_max_mean.values, 2 * a.dp_max_mean.values, rtol=1e-9)
    np.testing.assert_allclose(b.tolerance.values, 2 * a.tolerance.values, rtol=1e-12)


def test_sweep_cli_takes_a_tolerances_file_and_states_what_it_used(tmp_path):
    tol = tmp_path / "tol.toml"
    tol.write_text('[tolerances]\n"LA.A.x" = 0.03\n')
    r = invoke("sweep", "fivebar", "--param", "d=200,210", "--samples", 16, "--monte-carlo",
               20, "--verify-poses", 0, "--tolerances", tol, "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output
    line = [ln for ln in r.output.splitlines() if ln.startswith("tolerances: ")]
    assert line == [f"tolerances: the model file's [tolerances], then 1 from --tolerances "
                    f"{str(tol)!r}; length 0.01 to 0.03 mm, angle 0.005 deg"], r.output
    summary = (tmp_path / "o" / "summary.md").read_text()
    assert "| LA.A.x | length | 0.03 mm |" in summary
    assert "| LB.A.x" not in summary and "| LB.B.x | length | 0.01 mm |" in summary
    # no terminal: the progress is plain lines on stderr, with an estimate after design 1
    assert "designs of fivebar: 2 to evaluate" in r.output
    assert re.search(r"designs of fivebar: 1/2 done in \d+ s, about \d+ s left", r.output)
    assert re.search(r"designs of fivebar: 2/2 done in \d+ s", r.output)


# --------------------------------------------------------------------------- text
def test_help_shows_every_commands_whole_description_at_any_width():
    import typer.main
    group = typer.main.get_command(app)
    for width in ("40", "200"):
        r = CliRunner().invoke(app, ["--help"], prog_name="pkmerror", env={"COLUMNS": width})
        assert r.exit_code == 0, r.output
        lines = r.output.splitlines()
        for name in group.list_commands(None):
            whole = " ".join(group.get_command(None, name).get_short_help_str(1 << 16).split())
            assert any(ln.split()[:1] == [name] and ln.endswith(whole) for ln in lines), \
                (name, whole, r.output)
        assert "…" not in r.output


def test_the_ci_run_of_the_cli_tests_prints_its_count_line():
    """pyproject's addopts hold -q; a second -q in .ci/run hides pytest's count line."""
    import tomllib
    root = Path(__file__).resolve().parents[1]
    addopts = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["pytest"][
        "ini_options"]["addopts"].split()
    line = [ln for ln in (root / ".ci" / "run").read_text().splitlines()
            if "pytest" in ln and "COLUMNS=40" in ln]
    assert len(line) == 1
    assert addopts.count("-q") + line[0].split().count("-q") <= 1


def test_named_errors_are_counted_before_the_patterns_are_expanded():
    """The hexapod leg names 7 errors; 16 more on its platform frame make 23 a leg: 700
    legs (4900 elements, within the bound) name 16,100 errors, more than 5000."""
    extra = ", ".join(f'{{ name = "e{k}", motion = "tx", kind = "length" }}' for k in range(16))
    z = ('{ name = "B.z", motion = "tz", kind = "length", '
         'doc = "platform joint b_{i}: z\' position" },')
    text = edit(pattern_text(700), z, z + " " + extra + ",")
    with pytest.raises(ModelError, match=r"^limb: the model would have more than 5000 named "
                                         r"errors .*limb\[0\] reaches 16100"):
        pe.loads_model(text, check=False)


def test_init_values_at_fault_are_told_apart_from_the_geometry():
    """The planar 3-RRR with every init at 0 (the elbows straight): the home pose does not
    close from there, but it does from other joint values. The message says so and
    suggests values from a start that closed; written back as the limbs' init values
    (every leg is the same by the pattern's symmetry at home) they assemble the home."""
    base = (MACHINES / "planar3rrr.toml").read_text()
    text = edit(edit(base, 'init = "th0"', "init = 0"), 'init = "2*(pi - th0)"', "init = 0")
    m = pe.loads_model(text, check=False)
    with pytest.raises(pe.ConvergenceError) as info:
        kin.home_configuration(m)
    msg = str(info.value)
    assert "limb 'L1' does not close at the home pose from its 'init' values" in msg
    assert "but it does from other joint values: adjust its 'init' values" in msg
    assert "geometry" not in msg
    r1 = float(re.search(r"L1\.R1 = (-?[0-9.e+]+)", msg).group(1))
    r2 = float(re.search(r"L1\.R2 = (-?[0-9.e+]+)", msg).group(1))
    fixed = pe.loads_model(edit(edit(text, "init = 0", f"init = {r1}"), "init = 0",
                                f"init = {r2}"), check=False)
    q = kin.home_configuration(fixed)
    assert np.all(np.isfinite(q))


@pytest.mark.parametrize("old, new, what", [
    ('name = "LA"', 'name = "=2+5+cmd|calc"', "limb"),
    ('name = "LA"', 'name = "+1"', "limb"),
    ('name = "A.x"', 'name = "A,x"', "error"),
])
def test_formula_like_names_are_refused_on_load(old, new, what):
    """A name starting with = + - @ would be a formula in a spreadsheet reading our CSVs
    (OWASP CSV injection); a comma or quote would split the cell: refused, named. (Joint,
    element and error names start with their limb's name.)"""
    text = (MACHINES / "fivebar.toml").read_text()
    text = text[:text.index("[limits]")] if "[limits]" in text else text
    assert old in text
    with pytest.raises(ModelError, match=f"the {what} name .* is not allowed"):
        pe.loads_model(text.replace(old, new, 1))
