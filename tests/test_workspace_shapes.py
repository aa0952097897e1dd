"""Workspaces besides the box: a cylinder or sphere inscribed in it, and a list of poses."""
from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.core import kinematics
from pkmerror.analysis import workspace
from pkmerror.cli.base import app
from pkmerror.errors import InputError, ModelError, UnreachablePoseError
from pkmerror.core.model import MACHINES

PKMT5 = (MACHINES / "pkmt5.toml").read_text()
runner = CliRunner()


def pkmt5_shaped(shape_lines: str, y="[-150, 150]"):
    text = PKMT5.replace("y = [-150, 150]", f"y = {y}")
    return pe.loads_model(text.replace("[workspace]", "[workspace]\n" + shape_lines, 1))


def test_cylinder_samples_fill_the_inscribed_disc():
    m = pkmt5_shaped('shape = "cylinder"\naxis = "z"\n', y="[-200, 200]")
    assert m.workspace_shape == "cylinder"
    X = workspace.sample(m, 512, "sobol", seed=1)
    rho = np.hypot(X[:, 0], X[:, 1])
    assert len(X) == 512 and rho.max() <= 200 * (1 + 1e-9)
    # uniform in the disc: the fraction within half the radius is a quarter
    assert np.mean(rho < 100) == pytest.approx(0.25, abs=0.04)
    assert rho.max() > 190 and np.all(X[:, 2] >= -900) and np.all(X[:, 2] <= -700)
    with pytest.raises(UnreachablePoseError, match=r"\(x, y\) = \[190\. 190\.\] mm is outside "
                                                   r"its cylinder"):
        kinematics.solve_ik(m, [[190.0, 190.0, -800.0, 0.0, 0.2]])
    with pytest.raises(InputError, match="samples a box"):
        workspace.sample(m, 3, "grid")


def test_sphere_samples_fill_the_inscribed_ball():
    text = PKMT5.replace("y = [-150, 150]", "y = [-100, 100]").replace(
        "x = [-200, 200]", "x = [-100, 100]").replace("[workspace]", '[workspace]\nshape = "sphere"\n', 1)
    m = pe.loads_model(text)
    X = workspace.sample(m, 1024, "random", seed=2)
    r = np.linalg.norm(X[:, :3] - [0, 0, -800], axis=1)
    assert r.max() <= 100 * (1 + 1e-9)
    assert np.mean(r < 50) == pytest.approx(1 / 8, abs=0.03)   # uniform in the ball


@pytest.mark.parametrize("lines, message", [
    ('shape = "cylinder"\n', "x, y need equal ranges"),
    ('shape = "cone"\n', "workspace.shape: expected 'box', 'cylinder' or 'sphere'"),
    ('shape = "sphere"\naxis = "z"\n', "workspace.axis: only a cylinder has an axis"),
])
def test_bad_shapes_are_refused(lines, message):
    with pytest.raises(ModelError, match=message):
        pkmt5_shaped(lines)


def test_read_poses_letters_degrees_and_errors(tmp_path):
    m = pe.load_model("pkmt5")
    p = tmp_path / "p.csv"
    p.write_text("# poses\nX,Y,Z,A,B\n0,0,-800,5,30\n10,-20,-750,0,45\n")
    X = workspace.read_poses(m, p)
    assert np.allclose(X, [[0, 0, -800, np.radians(5), np.radians(30)],
                           [10, -20, -750, 0, np.radians(45)]])
    p.write_text("x,y,z,alpha\n0,0,-800,0\n")
    with pytest.raises(InputError, match="row 1: missing column\\(s\\) beta"):
        workspace.read_poses(m, p)
    p.write_text("x,y,z,alpha,beta\n0,0,-800,0,abc\n")
    with pytest.raises(InputError, match="row 2, column 'beta': not a number"):
        workspace.read_poses(m, p)


def test_check_on_a_list_of_poses(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("x,y\n0,450\n50,480\n-50,420\n500,450\n")
    r = runner.invoke(app, ["check", "fivebar", "--poses", str(p)], env={"COLUMNS": "200"})
    assert r.exit_code == 1                      # the last pose is outside W
    assert "3 / 4" in r.output and "0.7500" in r.output
    assert "outside the workspace" in r.output


def test_the_study_on_a_list_of_poses():
    from pkmerror.analysis.study import run_study
    m = pe.load_model("fivebar")
    X = np.array([[0, 450], [50, 480], [-50, 420], [20, 410]], float)
    st = run_study(m, X=X, monte_carlo=0, validate_poses=0, grid=(4, 3))
    assert np.array_equal(st.X, X) and st.options["n_samples"] == 4


def test_check_samples_the_cylinder(tmp_path):
    text = PKMT5.replace("y = [-150, 150]", "y = [-200, 200]").replace(
        "[workspace]", '[workspace]\nshape = "cylinder"\n', 1)
    path = tmp_path / "cyl.toml"
    path.write_text(text)
    r = runner.invoke(app, ["check", str(path), "--samples", "40"], env={"COLUMNS": "200"})
    assert r.exit_code in (0, 1), r.output
    assert "workspace check (40 uniform random poses of the cylinder, seed 0)" in r.output
    # none of the poses is refused as outside W: they were drawn inside the disc
    assert "outside the workspace" not in r.output
