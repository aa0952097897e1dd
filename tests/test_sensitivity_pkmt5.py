"""Issue-level checks of the sensitivity analysis on the real pkmt5 model."""
import math

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.analysis.sensitivity import salib_sobol_check, sensitivity


@pytest.fixture(scope="module")
def m():
    return pe.load_model("pkmt5")


@pytest.mark.parametrize("X0", [
    [0.0, 0.0, -800.0, 0.0, 0.0],                                  # home
    [-150.0, 120.0, -880.0, math.radians(-12), math.radians(80)],  # near a corner of W
])
def test_salib_on_exact_model_matches_shares_at_more_poses(m, X0):
    # six errors of both kinds and all three limbs, the rest held at zero tolerance
    tol = {n: 0.0 for n in m.error_names}
    tol.update({"L1.R5.rz": math.radians(0.1), "L2.rail.ry": math.radians(0.1),
                "L3.rail.rz": math.radians(0.1), "L1.P4.zero": 0.1, "L2.link2.len": 0.1,
                "L3.Cee.x": 0.1})
    ds = salib_sobol_check(m, np.array(X0), tolerances=tol, n_base=128, seed=3)
    sub = ds.sel(error=[n for n, s in tol.items() if s > 0])
    assert bool(sub.within_ci.all()), sub[["share", "S1", "S1_conf"]].to_dataframe()
    assert float(np.abs(sub.S1 - sub.share).max()) < 0.03


def test_gsi_and_shares_stable_when_sample_doubles(m):
    X = pe.sample_workspace(m, 1024, "sobol", seed=5)
    J = pe.emjm(m, X)
    s1 = sensitivity(m, "seed", X=X[:512], J=J[:512])
    s2 = sensitivity(m, "seed", X=X, J=J)
    d = np.abs(s1.GSI - s2.GSI)
    se = np.maximum(s1.GSI_se, s2.GSI_se)
    ok = (d <= 3 * se + 1e-12) | np.isnan(d)
    assert bool(ok.all())
    v1 = sensitivity(m, "variance", X=X[:512], J=J[:512])
    v2 = sensitivity(m, "variance", X=X, J=J)
    d = np.abs(v1.share_mean - v2.share_mean)
    assert bool((d <= 3 * np.maximum(v1.share_se, v2.share_se) + 1e-12).all())
    # and the classification does not change
    assert list(v1.label.values) == list(v2.label.values)
