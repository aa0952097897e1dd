"""URDF import and export (pkmerror.interop.urdf): machines written here as extended URDF +
YAML in Gepetto's convention, checked against closed forms written in the tests, against
Pinocchio's frame placements, and exported and imported back."""
from __future__ import annotations

import math

import numpy as np
import pytest

import pkmerror as pe
from pkmerror import kinematics as kin
from pkmerror.errors import InputError, ModelError
from pkmerror.interop import urdf as U

try:
    import pinocchio as pin
except ImportError:                 # only the Pinocchio comparisons need it
    pin = None
needs_pin = pytest.mark.skipif(pin is None, reason="Pinocchio (pin) is not installed")


# --------------------------------------------------------------------------- URDF writing
def joint(name, jtype, parent, child, xyz=None, rpy=None, axis=None, limit=None):
    """A URDF <joint>; xyz in metres. None leaves the element or attribute out."""
    s = f'  <joint name="{name}" type="{jtype}">\n'
    if xyz is not None or rpy is not None:
        attrs = "" if xyz is None else f' xyz="{" ".join(repr(float(v)) for v in xyz)}"'
        attrs += "" if rpy is None else f' rpy="{" ".join(repr(float(v)) for v in rpy)}"'
        s += f"    <origin{attrs}/>\n"
    s += f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    if axis is not None:
        s += f'    <axis xyz="{axis}"/>\n'
    if limit is None and jtype in ("revolute", "prismatic"):
        limit = 'effort="1" velocity="1"'             # urdfdom wants one: not a stroke
    if limit is not None:
        s += f"    <limit {limit}/>\n"
    return s + "  </joint>\n"


def robot(links, joints, name="test"):
    inertial = ('<inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" '
                'iyz="0" izz="1"/></inertial>')
    body = "".join(f'  <link name="{n}">{inertial}</link>\n'
                   if not n.startswith("m_") else f'  <link name="{n}"/>\n' for n in links)
    return f'<robot name="{name}">\n{body}{"".join(joints)}</robot>\n'


def spherical(prefix, parent, child, xyz=None, rpy=None):
    """Three revolutes about X, Y, Z through one point, massless links between."""
    a, b = f"m_{prefix}x", f"m_{prefix}y"
    return [a, b], [joint(f"{prefix}_x", "revolute", parent, a, xyz, rpy, "1 0 0",
                          'effort="1" velocity="1"'),
                    joint(f"{prefix}_y", "revolute", a, b, None, None, "0 1 0"),
                    joint(f"{prefix}_z", "revolute", b, child, [0, 0, 0], [0, 0, 0], "0 0 1")]


# five-bar: base pivots at (-d, 0) and (d, 0), links l1, l2 (m); the EE rigid with link A2
D5, L1, L2 = 0.2, 0.3, 0.4
YAW = {"mot1": math.radians(120), "free1": math.radians(-92), "mot2": math.radians(60),
       "free2": math.radians(92)}


def fivebar_files(tmp_path):
    joints = [
        joint("mot1", "revolute", "base", "A1", [-D5, 0, 0], [0, 0, YAW["mot1"]], "0 0 1",
              'effort="3" velocity="2"'),                   # effort/velocity: no stroke
        joint("free1", "revolute", "A1", "A2", [L1, 0, 0], [0, 0, YAW["free1"]], "0 0 1"),
        joint("eff", "fixed", "A2", "effector", [L2, 0, 0], None, "0 0 0"),   # no rpy
        joint("closedloop1_A", "revolute", "effector", "sphere_a", None, None, "0 0 1"),
        joint("mot2", "revolute", "base", "B1", [D5, 0, 0], [0, 0, YAW["mot2"]], "0 0 1",
              'lower="-3" upper="3" effort="1" velocity="1"'),
        joint("free2", "revolute", "B1", "B2", [L1, 0, 0], [0, 0, YAW["free2"]], "0 0 1"),
        # its frame nearly on the A side's at q = 0 (link A2 at 28 deg, B2 at 152 deg)
        joint("closedloop1_B", "revolute", "B2", "sphere_b", [L2, 0, 0],
              [0, 0, math.radians(-124)], "0 0 1"),
    ]
    links = ["base", "A1", "A2", "effector", "sphere_a", "B1", "B2", "sphere_b"]
    u, y = tmp_path / "fivebar.urdf", tmp_path / "fivebar.yaml"
    u.write_text(robot(links, joints, "fivebar"))
    # pair order B, A; name_mot in another order than the URDF's
    y.write_text("closed_loop: [['closedloop1_B', 'closedloop1_A']]\ntype: ['6d']\n"
                 "name_mot: ['mot2', 'mot1']\n")
    return u, y


FIVEBAR_WS = "x=-60:60,y=420:480"


@pytest.fixture(scope="module")
def fivebar(tmp_path_factory):
    u, y = fivebar_files(tmp_path_factory.mktemp("fivebar"))
    text = U.urdf_to_toml(u, y, ee="effector", task="xyz", workspace=FIVEBAR_WS)
    return u, y, text, pe.loads_model(text)


def fivebar_closed_form(P):
    """Actuator values (mot1, mot2) of the five-bar, elbow-out, independent of pkmerror:
    the base link angles minus the URDF yaw of each motor (rad)."""
    out = []
    for sx, elbow, yaw in ((-1.0, 1.0, YAW["mot1"]), (1.0, -1.0, YAW["mot2"])):
        v = P - [sx * D5 * 1000, 0.0]
        r = np.linalg.norm(v, axis=-1)
        a = np.arccos(((L1 * 1000) ** 2 + r ** 2 - (L2 * 1000) ** 2) / (2 * L1 * 1000 * r))
        out.append(np.arctan2(v[..., 1], v[..., 0]) + elbow * a - yaw)
    return np.stack(out, -1)


def fivebar_fk_closed_form(q):
    """EE point from (mot1, mot2): the upper intersection of the two l2 circles (mm)."""
    K = [np.stack([sx * D5 + L1 * np.cos(q[:, k] + YAW[n]), L1 * np.sin(q[:, k] + YAW[n])],
                  -1) * 1000 for k, (sx, n) in enumerate(((-1, "mot1"), (1, "mot2")))]
    mid, dv = (K[0] + K[1]) / 2, K[1] - K[0]
    dist = np.linalg.norm(dv, axis=1)
    h = np.sqrt((L2 * 1000) ** 2 - (dist / 2) ** 2)
    n = np.stack([-dv[:, 1], dv[:, 0]], -1) / dist[:, None]
    return mid + h[:, None] * n * np.sign(n[:, 1:2])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _grid(m, n=7, seed=3):
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


def _act(m, name):
    """The actuator column of URDF joint ``name`` in model m."""
    return [a.split(".", 1)[1] for a in m.actuator_names].index(name)


def test_fivebar_structure(fivebar):
    u, y, text, m = fivebar
    assert m.task_names == ("x", "y") and set(m.free_names) == {"z", "alpha", "beta", "gamma"}
    assert sorted(a.split(".", 1)[1] for a in m.actuator_names) == ["mot1", "mot2"]
    # the coaxial revolutes at the cut are one hinge: one of them is frozen
    frozen = [el for el in m.elements if el.name.endswith("closedloop1_A")]
    assert frozen and frozen[0].kind == "fixed" and "redundant" in frozen[0].doc
    # a stroke is read from lower/upper only; effort/velocity alone is not one
    doc = {el.name.split(".", 1)[1]: el.doc for el in m.elements}
    assert "limit [-171.887, 171.887] deg" in doc["mot2"] and "limit" not in doc["mot1"]
    # every error names its URDF joint; the out-of-plane ones are left out
    assert all("URDF joint '" in d for d in m.error_docs)
    assert not any(n.endswith(".rx") or n.endswith(".tz") for n in m.error_names)
    assert "inertias are ignored" in text


def test_fivebar_ik_fk_closed_form(fivebar):
    m = fivebar[3]
    X = _grid(m)
    q = pe.inverse_kinematics(m, X)
    cf = fivebar_closed_form(X)
    cols = [_act(m, "mot1"), _act(m, "mot2")]
    assert np.max(np.abs(_wrap(q[:, cols] - cf))) < 1e-9
    T = pe.forward_kinematics(m, q)
    P = fivebar_fk_closed_form(q[:, cols])
    assert np.max(np.abs(T[:, :2, 3] - P)) < 1e-6
    assert np.max(np.abs(T[:, 2, 3])) < 1e-6            # the plane z = 0


def _pin_frames(urdf_text, values, frames):
    """Pinocchio's placements (mm) of ``frames`` at URDF joint values {name: value}."""
    model = pin.buildModelFromXML(urdf_text)
    data = model.createData()
    q = pin.neutral(model)
    for name, v in values.items():
        if model.existJointName(name):
            jm = model.joints[model.getJointId(name)]
            assert jm.nq == 1
            q[jm.idx_q] = v
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    out = {}
    for f in frames:
        M = data.oMf[model.getFrameId(f)]
        out[f] = np.vstack([np.column_stack([M.rotation, M.translation * 1000]), [0, 0, 0, 1]])
    return out


def _urdf_values(m, sol, k=0):
    """{URDF joint name: value} (rad, m) of the model's joints at solution k."""
    vals = {}
    for el in m.elements:
        if el.kind == "fixed":
            continue
        v = sol.q[k, el.joint] / (1000.0 if el.kind == "P" else 1.0)
        vals[el.name.split(".", 1)[1]] = v
    return vals


@needs_pin
def test_fivebar_pinocchio(fivebar):
    u, _, _, m = fivebar
    X = _grid(m, 4)
    sol = kin.solve_ik(m, X)
    for k in range(len(X)):
        ref = _pin_frames(u.read_text(), _urdf_values(m, sol, k), ["effector", "B2", "A2"])
        assert np.max(np.abs(ref["effector"][:2, 3] - X[k])) < 1e-6
        frames = sol.frames(m)[0]
        for el_name, f in (("free1", "A2"), ("free2", "B2")):
            e = next(i for i, el in enumerate(m.elements) if el.name.endswith("." + el_name))
            assert np.max(np.abs(frames[e][k] - ref[f])) < 1e-6


def test_fivebar_validates(fivebar):
    from pkmerror import validation
    res = validation.validate(fivebar[3], n_poses=3, seed=1)
    assert res["worst_rel"] < 1e-6
    assert abs(res["slope_position"] - 2) < 0.2
