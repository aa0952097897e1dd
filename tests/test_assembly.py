"""Virtual assembly (docs/method.md section 4): the exact machine with errors against J dg.

Reference numbers: docs/pkmt5.md, "One reference pose, to check conventions
against". Every error there is at +0.1 mm / +0.1 deg.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import pkmerror
from pkmerror.analysis.accuracy import baseline_values
from pkmerror.analysis.assembly import AssemblyResult, virtual_assembly

trimesh = pytest.importorskip("trimesh")

X_REF = np.array([50.0, -40.0, -780.0, math.radians(8.0), math.radians(35.0)])
# pkmt5.md, printed to 4 decimals
DX_EXACT = np.array([-0.7822, 0.8706, -0.3031, -0.0014, 0.0028, -0.0001])
DP_LINEAR = np.array([-0.7816, 0.8691, -0.3042])
Q_REF = np.array([1429.665, -895.808, 616.984, -958.747, 550.132])
R_REF = np.array([[0.812620, 0.130506, 0.567994],
                  [-0.061452, 0.988360, -0.139173],
                  [-0.579546, 0.078191, 0.811180]])
HALF_ULP4 = 5e-5 + 1e-9          # rounding to 4 decimals


@pytest.fixture(scope="module")
def g0(pkmt5):
    return baseline_values(pkmt5.error_names, pkmt5.error_kinds)


@pytest.fixture(scope="module")
def ref(pkmt5, g0) -> AssemblyResult:
    return virtual_assembly(pkmt5, g0, X_REF)


# --------------------------------------------------------------------------- the reference pose
def test_reference_pose_exact_and_linear_pose_error(pkmt5, ref):
    # nominal side first: the pose the assembly is driven to is pkmt5.md's
    np.testing.assert_allclose(ref.q_nominal[list(pkmt5.actuated)], Q_REF, atol=5e-4 + 1e-9)
    np.testing.assert_allclose(ref.T_nominal[:3, :3], R_REF, atol=5e-7 + 1e-9)
    np.testing.assert_allclose(ref.T_nominal[:3, 3], X_REF[:3], atol=1e-9)
    # the exact model with every error at +0.1
    np.testing.assert_allclose(ref.dX, DX_EXACT, rtol=0, atol=HALF_ULP4)
    # the linear model: its own position numbers, "the same rotation to 4 decimals"
    np.testing.assert_allclose(ref.dX_linear[:3], DP_LINEAR, rtol=0, atol=HALF_ULP4)
    np.testing.assert_allclose(ref.dX_linear[3:], DX_EXACT[3:], rtol=0, atol=HALF_ULP4)
    # exact and linear really differ (the exact side is not the linear one relabelled)
    assert np.linalg.norm(ref.dX[:3] - ref.dX_linear[:3]) > 1e-3
    # the exact solve closed its loops
    assert ref.residual < 1e-8
    # the scalar summaries are the norms of the two parts
    assert ref.position_error == pytest.approx(np.linalg.norm(DX_EXACT[:3]), abs=2e-4)
    assert ref.orientation_error == pytest.approx(np.linalg.norm(ref.dX[3:]))
    assert ref.position_error_linear == pytest.approx(np.linalg.norm(ref.dX_linear[:3]))
    assert ref.orientation_error_linear == pytest.approx(np.linalg.norm(ref.dX_linear[3:]))


def test_actual_pose_is_the_nominal_one_moved_by_dX(ref):
    # dp = O'_actual - O'_nominal; dtheta = log(R_actual R_nominal^T), base axes
    np.testing.assert_allclose(ref.T_actual[:3, 3] - ref.T_nominal[:3, 3], ref.dX[:3], atol=1e-12)
    from scipy.spatial.transform import Rotation
    R = Rotation.from_rotvec(ref.dX[3:]).as_matrix() @ ref.T_nominal[:3, :3]
    np.testing.assert_allclose(R, ref.T_actual[:3, :3], atol=1e-12)
    # the actual joint values differ from the nominal ones (passive joints moved) but the
    # actuators hold their nominal values
    assert not np.allclose(ref.q_actual, ref.q_nominal)


def test_no_errors_no_pose_error(pkmt5):
    a = virtual_assembly(pkmt5, None, X_REF)
    np.testing.assert_allclose(a.dX, 0.0, atol=1e-9)
    np.testing.assert_allclose(a.dX_linear, 0.0, atol=0)
    for pn, pa, pl in a.points.values():
        np.testing.assert_allclose(pa, pn, atol=1e-9)


def test_default_pose_is_home(pkmt5):
    a = virtual_assembly(pkmt5, {"L2.rail.ry": 1e-3})
    np.testing.assert_allclose(a.pose, pkmt5.home)
    np.testing.assert_allclose(a.T_nominal[:3, 3], pkmt5.home[:3], atol=1e-9)
    # a dict of errors sets exactly those entries
    g = np.zeros(pkmt5.n_errors)
    g[pkmt5.error_index("L2.rail.ry")] = 1e-3
    np.testing.assert_array_equal(a.errors, g)


# --------------------------------------------------------------------------- second order
def test_exact_minus_linear_is_second_order(pkmt5, g0, ref):
    sizes = (0.01, 0.03, 0.1, 0.3)
    ratio_p, ratio_o = [], []
    for s in sizes:
        a = virtual_assembly(pkmt5, s * g0, X_REF)
        gp = np.linalg.norm(a.dX[:3] - a.dX_linear[:3])
        go = np.linalg.norm(a.dX[3:] - a.dX_linear[3:])
        # the linear model captures almost all of it: gap << |exact|
        assert gp < 1e-2 * np.linalg.norm(a.dX[:3])
        assert go < 1e-2 * np.linalg.norm(a.dX[3:])
        # and the exact pose error itself is first order in s: |dX| / s -> |J dg| of pkmt5.md
        assert np.linalg.norm(a.dX[:3]) / s == pytest.approx(np.linalg.norm(DP_LINEAR), rel=2e-3)
        ratio_p.append(gp / s**2)
        ratio_o.append(go / s**2)
    for r in (ratio_p, ratio_o):
        assert min(r) > 0
        assert max(r) / min(r) < 2.0, r
    # the law holds up to s = 1, the pkmt5.md scenario: a gap of about 2e-3 mm there
    gap1 = np.linalg.norm(ref.dX[:3] - ref.dX_linear[:3])
    assert gap1 == pytest.approx(ratio_p[-1], rel=0.05)
    assert 1e-3 < gap1 < 3e-3


def test_sign_of_the_errors_flips_the_first_order_term(pkmt5, g0):
    # dX(+g) + dX(-g) is the pure second-order part: tiny compared with dX(+g) - dX(-g)
    ap = virtual_assembly(pkmt5, g0, X_REF)
    am = virtual_assembly(pkmt5, -g0, X_REF)
    even = ap.dX[:3] + am.dX[:3]
    odd = ap.dX[:3] - am.dX[:3]
    np.testing.assert_allclose(odd / 2, ap.dX_linear[:3], atol=1e-5)
    assert np.linalg.norm(even) < 1e-2 * np.linalg.norm(odd)
    np.testing.assert_allclose(am.dX_linear, -ap.dX_linear, atol=1e-15)


# --------------------------------------------------------------------------- EE points
def test_points_move_as_a_rigid_body(pkmt5, ref):
    assert set(ref.points) == {"O'", "tool_tip", "C2'"}
    On, Oa = ref.T_nominal[:3, 3], ref.T_actual[:3, 3]
    dp, dth = ref.dX[:3], ref.dX[3:]
    a, b = X_REF[3:]
    k = np.array([math.cos(a) * math.sin(b), -math.sin(a), math.cos(a) * math.cos(b)])
    pn, pa, pl = ref.points["tool_tip"]
    # the tool tip sits 250 mm down the spindle axis (pkmt5.md)
    np.testing.assert_allclose(pn, On - 250.0 * k, atol=1e-9)
    r = pn - On
    first_order = dp + np.cross(dth, r)
    # the rotation really matters at the tool tip: |dtheta x r| is comparable to |dp|
    assert np.linalg.norm(np.cross(dth, r)) > 0.5 * np.linalg.norm(dp)
    # exact motion = dp + exp(dth) r - r; its gap to first order is <= |dth|^2 |r| / 2
    gap = np.linalg.norm((pa - pn) - first_order)
    assert gap <= 0.5 * np.linalg.norm(dth) ** 2 * np.linalg.norm(r) * 1.01 + 1e-12
    assert gap > 0   # ... and not zero: the exact point is not computed linearly
    # the linear prediction uses the same formula with the linear twist
    lin = ref.dX_linear
    np.testing.assert_allclose(pl, pn + lin[:3] + np.cross(lin[3:], r), atol=1e-12)
    assert np.linalg.norm(pl - pa) < 1e-2 * np.linalg.norm(pa - pn)
    # O' itself: actual = nominal + dp
    pn0, pa0, pl0 = ref.points["O'"]
    np.testing.assert_allclose(pa0 - pn0, dp, atol=1e-12)
    np.testing.assert_allclose(pl0 - pn0, lin[:3], atol=1e-12)
    # C2' = (0, c, 0) in EE axes, c = 250
    pn2, pa2, _ = ref.points["C2'"]
    np.testing.assert_allclose(pn2, On + 250.0 * ref.T_nominal[:3, 1], atol=1e-9)
    np.testing.assert_allclose(pa2, Oa + 250.0 * ref.T_actual[:3, 1], atol=1e-9)


def test_table_rows(ref):
    rows = ref.table()
    assert [r["point"] for r in rows] == list(ref.points)
    for r in rows:
        pn, pa, pl = ref.points[r["point"]]
        assert r["error_mm"] == pytest.approx(np.linalg.norm(pa - pn))
        assert r["error_linear_mm"] == pytest.approx(np.linalg.norm(pl - pn))
        assert [r[f"actual_{c}"] for c in "xyz"] == pytest.approx(list(pa))
    # the tool tip, 250 mm from O', moves more than O' (the rotation adds to it here)
    err = {r["point"]: r["error_mm"] for r in rows}
    assert err["tool_tip"] > err["O'"]


# --------------------------------------------------------------------------- export
@pytest.mark.parametrize("suffix", ["glb", "gltf", "stl"])
def test_export_round_trip(pkmt5, g0, tmp_path, suffix):
    a = virtual_assembly(pkmt5, 20 * g0)        # big enough to see: |dp| ~ 20 mm at home
    path = tmp_path / f"mechanism.{suffix}"
    a.export(path)
    assert path.is_file() and path.stat().st_size > 1000
    # one self-contained file, no side files
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    loaded = trimesh.load(str(path))
    lo, hi = loaded.bounds
    # the scene holds the machine: both EE positions and the limb-1 U centre A1
    for p in (a.T_nominal[:3, 3], a.T_actual[:3, 3], np.array([-900.0, 0.0, 300.0])):
        assert np.all(p >= lo - 1.0) and np.all(p <= hi + 1.0)
    if suffix != "stl":
        names = set(loaded.geometry)
        actual = {n for n in names if not n.startswith("nominal_")}
        nominal = {n for n in names if n.startswith("nominal_")}
        assert len(actual) == len(nominal) > 10
        # the end effector of the assembly sits at the actual O', the nominal one at O'
        for name, T in (("end_effector_0", a.T_actual), ("nominal_end_effector_0", a.T_nominal)):
            if name in loaded.geometry:
                c = loaded.geometry[name].vertices.mean(axis=0)
                np.testing.assert_allclose(c, T[:3, 3], atol=1e-2)
        assert np.linalg.norm(a.T_actual[:3, 3] - a.T_nominal[:3, 3]) > 5.0


def test_export_without_nominal(pkmt5, g0, tmp_path):
    a = virtual_assembly(pkmt5, g0)
    a.export(tmp_path / "a.glb", nominal=False)
    names = set(trimesh.load(str(tmp_path / "a.glb")).geometry)
    assert names and not any(n.startswith("nominal_") for n in names)


def test_two_gltf_exports_in_one_folder_keep_their_own_geometry(pkmt5, tmp_path):
    # regression: trimesh wrote gltf_buffer_<k>.bin beside each .gltf, so the second
    # export overwrote the first one's meshes
    a = virtual_assembly(pkmt5, None)
    b = virtual_assembly(pkmt5, None, [150.0, 100.0, -720.0, 0.2, 1.2])
    a.export(tmp_path / "a.gltf", nominal=False)
    a.export(tmp_path / "a.glb", nominal=False)
    b.export(tmp_path / "b.gltf", nominal=False)
    ba = trimesh.load(str(tmp_path / "a.gltf")).bounds
    np.testing.assert_allclose(ba, trimesh.load(str(tmp_path / "a.glb")).bounds, atol=1e-3)
    assert not np.allclose(ba, trimesh.load(str(tmp_path / "b.gltf")).bounds, atol=1.0)


@pytest.mark.parametrize("name", ["mechanism.obj", "mechanism", "mechanism.glb.txt"])
def test_export_bad_suffix(pkmt5, tmp_path, name):
    a = virtual_assembly(pkmt5, None)
    with pytest.raises(pkmerror.InputError, match=r"\.glb, \.gltf or \.stl"):
        a.export(tmp_path / name)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("pose", [[0.0, 0.0, -800.0, 0.0], [0.0] * 6, [[0.0, 0.0, -800.0, 0.0, 0.0]]])
def test_pose_of_wrong_shape(pkmt5, pose):
    with pytest.raises(pkmerror.InputError, match="pose must have 5 coordinates"):
        virtual_assembly(pkmt5, None, pose)


def test_unknown_error_name(pkmt5):
    with pytest.raises(pkmerror.ModelError, match="'L9.rail.ry'"):
        virtual_assembly(pkmt5, {"L2.rail.ry": 1e-3, "L9.rail.ry": 1e-3})


def test_error_vector_of_wrong_length(pkmt5):
    with pytest.raises(pkmerror.ModelError, match=r"\(50,\).*51"):
        virtual_assembly(pkmt5, np.zeros(50))
