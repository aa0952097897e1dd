"""The public API of the README and the issues stays callable and truthful."""
import re
from pathlib import Path

import numpy as np

import pkmerror as pe

README = Path(__file__).resolve().parents[1] / "README.md"


def test_analysis_names_are_functions_even_after_submodule_imports():
    import pkmerror.analysis.accuracy  # noqa: F401  (imports pkmerror.analysis.sensitivity as a module)
    import pkmerror.analysis.sensitivity  # noqa: F401
    for name in ("sensitivity", "accuracy_design", "virtual_assembly", "sample_workspace",
                 "emjm", "pose_error", "inverse_kinematics", "forward_kinematics"):
        assert callable(getattr(pe, name)), name


def test_readme_python_example_runs():
    block = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)
    assert ns["J"].shape == (6, 51)
    # the exact pose error of a 0.1 deg rail tilt agrees with the EMJM to second order
    lin = ns["J"][:, ns["m"].error_index("L2.rail.ry")] * np.radians(0.1)
    # (second order at 0.1 deg with lever arms near 1 m: about 0.2 % of the first order)
    np.testing.assert_allclose(ns["dX"], lin, atol=5e-3 * np.abs(lin).max())


def test_issue_api_shapes():
    m = pe.load_model("pkmt5")
    X = np.stack([m.home, m.home + [10, -5, 20, 0.05, 0.3]])
    q = pe.inverse_kinematics(m, X)
    assert q.shape == (2, 5)
    T = pe.forward_kinematics(m, q)
    assert T.shape == (2, 4, 4)
    np.testing.assert_allclose(T, pe.task_pose(m, X), atol=1e-8)
    assert pe.pose_error(m, X, {"L1.A1.x": 0.1}).shape == (2, 6)
    assert pe.emjm(m, X).shape == (2, 6, m.n_errors)
    assert isinstance(m.error_names, tuple) and set(m.error_kinds) == {"angle", "length"}
