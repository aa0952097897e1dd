"""URDF import and export (pkmerror.interop.urdf): machines written here as extended URDF +
YAML in Gepetto's convention, checked against closed forms written in the tests, against
Pinocchio's frame placements, and exported and imported back."""
from __future__ import annotations

import math

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.core import kinematics as kin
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
    from pkmerror.analysis import validation
    res = validation.validate(fivebar[3], n_poses=3, seed=1)
    assert res["worst_rel"] < 1e-6
    assert abs(res["slope_position"] - 2) < 0.2


# --------------------------------------------------------------------------- 6-SPS Stewart
RA, RB, H, GAP = 0.4, 0.25, 0.5, 0.004            # m; GAP: how far open the legs are at q=0
TH = [math.radians(a) for a in (-12, 12, 108, 132, 228, 252)]
PH = [math.radians(a) for a in (-48, 48, 72, 168, 192, 288)]


def _ab(i):
    a = np.array([RA * math.cos(TH[i]), RA * math.sin(TH[i]), 0.0])
    b = np.array([RB * math.cos(PH[i]), RB * math.sin(PH[i]), 0.0])
    return a, b


def _leg_rotation(i):
    """rpy (0, theta, psi): the leg's z from a_i towards b_i at the platform height H."""
    a, b = _ab(i)
    v = b + [0, 0, H] - a
    return (0.0, math.acos(v[2] / np.linalg.norm(v)), math.atan2(v[1], v[0])), np.linalg.norm(v)


def stewart_files(tmp_path):
    """Leg 1 carries the platform (the EE path); legs 2-6 are cut at the platform: legs 2,
    3 at fixed joints named closedloopN_A/B, legs 4-6 at links closedloopN_A/B_frame. The
    top joints of legs 4-6 are one revolute each, made SPHERICAL by the YAML."""
    links, joints, pairs, subst = ["base", "platform"], [], [], []
    for i in range(6):
        n, (a, b) = i + 1, _ab(i)
        rpy, length = _leg_rotation(i)
        ml, js = spherical(f"sa{n}", "base", f"cyl{n}", a, rpy)
        links += ml + [f"cyl{n}", f"rod{n}", f"top{n}"]
        joints += js + [joint(f"mot{n}", "prismatic", f"cyl{n}", f"rod{n}",
                              [0, 0, length - GAP], None, "0 0 1")]
        if n <= 3:
            ml, js = spherical(f"sb{n}", f"rod{n}", f"top{n}")
            links += ml
            joints += js
        else:
            joints.append(joint(f"sph{n}", "revolute", f"rod{n}", f"top{n}", None, None,
                                "1 0 0"))
            subst.append(f"sph{n}")
        if n == 1:      # the platform hangs on leg 1: its axes = base axes at q = 0
            R = U.rpy_matrix(rpy)
            joints.append(joint("plat", "fixed", "top1", "platform", -R.T @ b,
                                U.matrix_rpy(R.T), "0 0 0"))
        elif n <= 3:
            links += [f"cl{n}a", f"cl{n}b"]
            joints += [joint(f"closedloop{n}_A", "fixed", f"top{n}", f"cl{n}a"),
                       joint(f"closedloop{n}_B", "fixed", "platform", f"cl{n}b", b)]
            pairs.append([f"closedloop{n}_A", f"closedloop{n}_B"][:: 1 if n == 2 else -1])
        else:
            links += [f"closedloop{n}_A_frame", f"closedloop{n}_B_frame"]
            joints += [joint(f"fa{n}", "fixed", f"top{n}", f"closedloop{n}_A_frame"),
                       joint(f"fb{n}", "fixed", "platform", f"closedloop{n}_B_frame", b,
                             [0, 0, 0])]
            pairs.append([f"closedloop{n}_B_frame", f"closedloop{n}_A_frame"])
    u, y = tmp_path / "stewart.urdf", tmp_path / "stewart.yaml"
    u.write_text(robot(links, joints, "stewart"))
    y.write_text(f"closed_loop: {pairs!r}\ntype: {['6d'] * 5!r}\n"
                 "name_mot: ['mot3', 'mot1', 'mot6', 'mot2', 'mot5', 'mot4']\n"
                 f"joint_name: {subst!r}\njoint_type: {['SPHERICAL'] * 3!r}\n")
    return u, y


STEWART_WS = "x=-20:20,y=-20:20,z=480:520,alpha=-4:4,beta=-4deg:4deg,gamma=-0.07rad:0.07rad"


@pytest.fixture(scope="module")
def stewart(tmp_path_factory):
    u, y = stewart_files(tmp_path_factory.mktemp("stewart"))
    text = U.urdf_to_toml(u, y, ee="platform", task="xyz-rpy", workspace=STEWART_WS)
    return u, y, text, pe.loads_model(text)


def stewart_closed_form(m, X):
    """Leg lengths minus their zero-position lengths (mm): |p + R R0 b_i - a_i| - L0_i,
    R = Rx Ry Rz (the xyz-rpy preset), R0 the platform's axes in EE axes."""
    R0 = next(el for el in m.elements if el.name == "L1.ee_frame").placement[:3, :3]
    out = []
    for i in range(6):
        a, b = (v * 1000 for v in _ab(i))
        L0 = (_leg_rotation(i)[1] - GAP) * 1000
        q = []
        for x in X:
            R = (U.screw.rotx(x[3]) @ U.screw.roty(x[4]) @ U.screw.rotz(x[5]))
            q.append(np.linalg.norm(x[:3] + R @ R0 @ b - a) - L0)
        out.append(q)
    return np.array(out).T


def test_stewart_structure(stewart):
    m = stewart[3]
    assert len(m.limbs) == 6 and m.n_actuators == 6
    kinds = {el.name.split(".")[1] for el in m.elements if el.name.count(".") == 2}
    # every spherical joint is an S: three written-out revolutes and three SPHERICALs
    assert {f"sa{n}_x" for n in range(1, 7)} | {"sb1_x", "sb2_x", "sb3_x", "sph4", "sph5",
                                                "sph6"} == kinds
    assert all(d.startswith("URDF joint '") for d in m.error_docs)
    # the complete set: six per joint placement (nothing here is out of reach)
    per = {}
    for e in m.errors:
        per[e.element] = per.get(e.element, 0) + 1
    assert set(per.values()) == {6} and "left out" not in stewart[2]
    # the legs' spins about their own axes move nothing but the leg: flagged, not dropped
    assert any("no first-order effect" in d for d in m.error_docs)


def test_stewart_ik_fk_closed_form(stewart):
    m = stewart[3]
    X = _grid(m, 6)
    q = pe.inverse_kinematics(m, X)
    cols = [_act(m, f"mot{n}") for n in range(1, 7)]
    assert np.max(np.abs(q[:, cols] - stewart_closed_form(m, X))) < 1e-6
    T = pe.forward_kinematics(m, q)
    assert np.max(np.abs(T[:, :3, 3] - X[:, :3])) < 1e-6


@needs_pin
def test_stewart_pinocchio(stewart):
    u, _, _, m = stewart
    X = _grid(m, 3)
    sol = kin.solve_ik(m, X)
    frames = sol.frames(m)[0]
    e_plat = next(i for i, el in enumerate(m.elements) if el.name.endswith(".plat"))
    e_top2 = next(i for i, el in enumerate(m.elements) if el.name.endswith(".sb2_x.3"))
    for k in range(len(X)):
        vals = _urdf_values(m, sol, k)
        # the written-out S joints: their three URDF revolutes are the S's three values
        for n in (1, 2, 3):
            for leg in ("sa", "sb"):
                v = [vals.pop(f"{leg}{n}_x.{j}") for j in (1, 2, 3)]
                vals.update(dict(zip([f"{leg}{n}_x", f"{leg}{n}_y", f"{leg}{n}_z"], v)))
        ref = _pin_frames(u.read_text(), vals, ["platform", "top2"])
        assert np.max(np.abs(frames[e_plat][k] - ref["platform"])) < 1e-6
        assert np.max(np.abs(frames[e_top2][k] - ref["top2"])) < 1e-6


# --------------------------------------------------------------------------- Delta
DRB, DRP, DL1, DL2, DW = 0.2, 0.05, 0.3, 0.8, 0.1     # Clavel's Delta, m (as the built-in)
TH0, TH_URDF = math.radians(30), math.radians(33)     # arm angle at home; the URDF's zero


def _T(R=None, p=None):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def _rpy_z_along(d):
    """rpy (0, theta, psi) of a frame whose z is the unit vector d."""
    return (0.0, math.acos(np.clip(d[2], -1, 1)), math.atan2(d[1], d[0]))


def delta_home_z():
    return -DL1 * math.sin(TH0) - math.sqrt(DL2 ** 2 - (DRB + DL1 * math.cos(TH0) - DRP) ** 2)


def delta_files(tmp_path):
    """Three arms on the base (actuated R about the tangent), each a parallelogram of two
    U-rod rods to the platform. The platform hangs on arm 1's rod a through a written-out
    spherical joint; the five other rods are cut at the platform pins by 3d loops. The U
    joints are single revolutes made UJOINT_XY by the YAML."""
    links, joints, pairs, subst = ["base", "platform"], [], [], []
    p_home = np.array([0, 0, delta_home_z()])
    for i in range(3):
        phi, n = 2 * math.pi * i / 3, i + 1
        Rz = U.screw.rotz(phi)
        rpy_arm = (0.0, TH_URDF, phi)
        T_arm = _T(U.rpy_matrix(rpy_arm), Rz @ [DRB, 0, 0])
        joints.append(joint(f"mot{n}", "revolute", "base", f"arm{n}", Rz @ [DRB, 0, 0],
                            rpy_arm, "0 1 0"))
        links.append(f"arm{n}")
        for s, side in (("a", 1), ("b", -1)):
            e_arm = np.array([DL1, side * DW / 2, 0])
            # the rod's z turned to point from the pin up along the home rod, at q = 0
            E = (_T(U.rpy_matrix((0, TH0, phi)), Rz @ [DRB, 0, 0]) @ np.r_[e_arm, 1])[:3]
            C = p_home + Rz @ [DRP, side * DW / 2, 0]
            d = T_arm[:3, :3].T @ (E - C) / DL2
            rpy_u = _rpy_z_along(d)
            joints.append(joint(f"u{n}{s}", "revolute", f"arm{n}", f"rod{n}{s}", e_arm, rpy_u,
                                "1 0 0"))
            subst.append(f"u{n}{s}")
            links += [f"rod{n}{s}"]
            end = [0, 0, -DL2]
            if n == 1 and s == "a":
                ml, js = spherical("ps", f"rod{n}{s}", "m_psz_out", end)
                links += ml + ["m_psz_out"]
                joints += js
                T_end = T_arm @ _T(U.rpy_matrix(rpy_u), e_arm) @ _T(p=end)
                want = _T(p=T_end[:3, 3] - [DRP, DW / 2, 0])
                X = np.linalg.inv(T_end) @ want
                joints.append(joint("plat", "fixed", "m_psz_out", "platform", X[:3, 3],
                                    U.matrix_rpy(X[:3, :3]), "0 0 0"))
                continue
            k = len(pairs) + 1
            links += [f"end{n}{s}", f"pin{n}{s}"]
            joints += [joint(f"closedloop{k}_A", "fixed", f"rod{n}{s}", f"end{n}{s}", end),
                       joint(f"closedloop{k}_B", "fixed", "platform", f"pin{n}{s}",
                             Rz @ [DRP, side * DW / 2, 0])]
            pairs.append([f"closedloop{k}_A", f"closedloop{k}_B"])
    u, y = tmp_path / "delta.urdf", tmp_path / "delta.yaml"
    u.write_text(robot(links, joints, "delta"))
    y.write_text(f"closed_loop: {pairs!r}\ntype: {['3d'] * 5!r}\nname_mot: ['mot1', 'mot2', "
                 f"'mot3']\njoint_name: {subst!r}\njoint_type: {['UJOINT_XY'] * 6!r}\n")
    return u, y


def delta_closed_form(X):
    """Arm angles (rad, below the horizontal) of the Delta at platform positions X (mm):
    |C_i - E_i(theta)| = l2 solved as a cos + b sin = k, the elbow-out root; minus the
    URDF's zero offset. Independent of pkmerror."""
    out = []
    for i in range(3):
        phi = 2 * math.pi * i / 3
        c = (U.screw.rotz(-phi) @ (X / 1000).T).T + [DRP, 0, 0]
        dx, cy, cz = c[:, 0] - DRB, c[:, 1], c[:, 2]
        a, b = -2 * dx * DL1, 2 * cz * DL1
        k = DL2 ** 2 - dx ** 2 - DL1 ** 2 - cy ** 2 - cz ** 2
        # a cos t + b sin t = k: t = atan2(b, a) +- acos(k / r); the arm's zero is horizontal
        # radial, positive down, so the elbow-out root is the one with E outside C
        t = np.arctan2(b, a) + np.arccos(k / np.hypot(a, b)) * np.array([[1], [-1]])
        Ex = DRB + DL1 * np.cos(t)
        pick = np.argmax(Ex, axis=0)
        out.append(t[pick, np.arange(len(X))] - TH_URDF)
    return np.stack(out, -1)


@pytest.fixture(scope="module")
def delta(tmp_path_factory):
    u, y = delta_files(tmp_path_factory.mktemp("delta"))
    z0 = delta_home_z() * 1000
    return pe.import_urdf(u, y, ee="platform", task="xyz",
                          workspace={"x": (-80, 80), "y": (-80, 80), "z": (z0 - 60, z0 + 60)})


def test_delta_validates(delta):
    from pkmerror.analysis import validation
    res = validation.validate(delta, n_poses=2, seed=4)
    assert res["worst_rel"] < 1e-6
    assert abs(res["slope_position"] - 2) < 0.2


def test_delta_ik_fk_closed_form(delta):
    m = delta
    assert [el.kind for el in m.elements if el.name.startswith("L1.u1a")] == ["R", "R"]
    assert sum("3d cut" in el.doc for el in m.elements) == 5 * 3        # S = three R
    X = _grid(m, 6)
    q = pe.inverse_kinematics(m, X)
    assert np.max(np.abs(_wrap(q - delta_closed_form(X)[:, [_act(m, f"mot{n}") for n in
                                                            (1, 2, 3)]]))) < 1e-9
    T = pe.forward_kinematics(m, q)
    assert np.max(np.abs(T[:, :3, 3] - X)) < 1e-6
    # the parallelograms keep the platform's orientation: the free angles stay at home's
    R = T[:, :3, :3] @ T[0, :3, :3].T
    assert np.max(np.abs(R - np.eye(3))) < 1e-9


# --------------------------------------------------------------------------- export, round trip
def _same_machine(m, m2, X, errors=None):
    """Max differences of IK actuators and of FK poses between m (with errors) and m2
    (nominal), actuators matched by name (m2's are the exported URDF joint names)."""
    names2 = [a.split(".", 1)[1] for a in m2.actuator_names]
    idx = [names2.index(a.replace(".", "_")) for a in m.actuator_names]
    q2 = pe.inverse_kinematics(m2, X)[:, idx]
    T2 = pe.forward_kinematics(m2, pe.inverse_kinematics(m2, X))
    T1 = pe.forward_kinematics(m, q2, errors)
    dq = 0.0 if errors is not None else np.max(np.abs(pe.inverse_kinematics(m, X) - q2))
    return dq, np.max(np.abs(T1 - T2))


@pytest.mark.parametrize("name", ["hexapod", "delta", "prs3", "pkmt5"])
def test_export_import_roundtrip(name, tmp_path):
    m = pe.load_model(name)
    u, y = pe.export_urdf(m, tmp_path / "out")
    m2 = pe.import_urdf(u, y)            # the YAML's pkmerror section gives ee, task, W
    assert m2.task_names == m.task_names and m2.free_names == m.free_names
    dq, dT = _same_machine(m, m2, _grid(m, 5))
    assert dq < 1e-9 and dT < 1e-9


def test_export_calibrated_folds_errors(tmp_path):
    m = pe.load_model("hexapod")
    g = np.random.default_rng(5).normal(0, 0.05, m.n_errors)     # mm: the named errors
    u, y = pe.export_urdf(m, tmp_path / "cal", errors=dict(zip(m.error_names, g)))
    m2 = pe.import_urdf(u, y)
    # the calibrated machine: the exported nominal is the original with its errors
    _, dT = _same_machine(m, m2, _grid(m, 4), errors=g)
    assert dT < 1e-9
    assert "identified errors folded in" in y.read_text()


def test_imported_fivebar_roundtrip(fivebar, tmp_path):
    m = fivebar[3]
    u, y = pe.export_urdf(m, tmp_path / "again")
    m2 = pe.import_urdf(u, y)
    X = _grid(m, 5)
    names2 = [a.split(".", 1)[1] for a in m2.actuator_names]
    idx = [names2.index(a.replace(".", "_")) for a in m.actuator_names]
    assert np.max(np.abs(pe.inverse_kinematics(m, X) - pe.inverse_kinematics(m2, X)[:, idx])) \
        < 1e-9


# --------------------------------------------------------------------------- refusals
def _refusal(tmp_path, edit_urdf=lambda s: s, edit_yaml=lambda s: s, **kw):
    u, y = fivebar_files(tmp_path)
    u.write_text(edit_urdf(u.read_text()))
    y.write_text(edit_yaml(y.read_text()))
    args = dict(ee="effector", task="xyz", workspace=FIVEBAR_WS) | kw
    with pytest.raises((InputError, ModelError)) as exc:
        U.urdf_to_toml(u, y, **args)
    return str(exc.value)


def test_refusals_name_the_element(tmp_path):
    floating = lambda s: s.replace('<joint name="mot1" type="revolute">',
                                   '<joint name="mot1" type="floating">')
    assert "joint 'mot1': a floating base" in _refusal(tmp_path, floating)
    mimic = lambda s: s.replace('<parent link="A1"/>', '<parent link="A1"/><mimic joint="mot1"/>')
    assert "joint 'free1': mimic joints are not supported" in _refusal(tmp_path, mimic)
    lost = lambda s: s.replace("'closedloop1_A'", "'closedloop9_A'")
    assert "frame 'closedloop9_A' is not found" in _refusal(tmp_path, edit_yaml=lost)
    msg = _refusal(tmp_path, workspace="x=-60:60,y=420:480,z=-1:1")
    assert "name_mot lists 2 actuated joints (mot2, mot1) for 3 task coordinates" in msg
    doctype = lambda s: '<!DOCTYPE r [<!ENTITY a "b">]>\n' + s
    assert "DOCTYPE/ENTITY declarations are refused" in _refusal(tmp_path, doctype)
    assert "--ee 'hand'" in _refusal(tmp_path, ee="hand")
    assert "workspace.y: need finite MIN <= MAX" in _refusal(tmp_path, workspace="x=1:2,y=5:3")


def test_workspace_units():
    ws = U.parse_workspace("x=-5:5,alpha=-10:10deg,beta=-0.1rad:0.1rad")
    assert ws["x"] == (-5.0, 5.0)
    assert ws["alpha"][1] == pytest.approx(math.radians(10))       # bare text angles: deg
    assert ws["beta"] == pytest.approx((-0.1, 0.1))
    assert U.parse_workspace({"gamma": (-0.2, 0.2)})["gamma"] == (-0.2, 0.2)   # numbers: rad


def test_rpy_is_rz_ry_rx():
    r, p, y = 0.3, -0.4, 1.1
    c, s = math.cos, math.sin
    Rz = np.array([[c(y), -s(y), 0], [s(y), c(y), 0], [0, 0, 1]])
    Ry = np.array([[c(p), 0, s(p)], [0, 1, 0], [-s(p), 0, c(p)]])
    Rx = np.array([[1, 0, 0], [0, c(r), -s(r)], [0, s(r), c(r)]])
    assert np.allclose(U.rpy_matrix([r, p, y]), Rz @ Ry @ Rx, atol=1e-15)
    assert np.allclose(U.matrix_rpy(Rz @ Ry @ Rx), [r, p, y], atol=1e-14)


# --------------------------------------------------------------------------- CLI
def test_cli_import_and_export(tmp_path, monkeypatch):
    from typer.testing import CliRunner
    from pkmerror.cli.base import app
    monkeypatch.setenv("COLUMNS", "40")
    u, y = fivebar_files(tmp_path)
    run = lambda *a: CliRunner().invoke(app, [str(v) for v in a], prog_name="pkmerror")
    out = tmp_path / "five.toml"
    r = run("import-urdf", u, "--loops", y, "--ee", "effector", "--task", "xyz",
            "--workspace", FIVEBAR_WS, "--out", out)
    assert r.exit_code == 0, r.output
    import re
    got = re.search(r"errors: (\d+) \((\d+) with no first-order effect, flagged; (\d+) that "
                    r"cannot be assembled, left out\)", r.output)
    assert got, r.output
    kept, _, dropped = (int(v) for v in got.groups())
    assert kept + dropped == 6 * 7 and dropped > 0        # 7 URDF joints, a planar machine
    assert out.read_text().startswith(U.HEADER)
    r = run("import-urdf", u, "--loops", y, "--ee", "nowhere", "--out", tmp_path / "x.toml",
            "--workspace", FIVEBAR_WS)
    assert r.exit_code == 2 and r.output.startswith("error: --ee 'nowhere'")
    assert "Traceback" not in r.output and not (tmp_path / "x.toml").exists()
    r = run("export-urdf", out, "--out", tmp_path / "exp")
    assert r.exit_code == 0, r.output
    assert all((tmp_path / "exp" / f).is_file() for f in ("robot.urdf", "robot.yaml"))


def test_stewart_validates(stewart):
    from pkmerror.analysis import validation
    res = validation.validate(stewart[3], n_poses=2, seed=2)
    assert res["worst_rel"] < 1e-6
    assert abs(res["slope_position"] - 2) < 0.2


def test_docs_example_files_are_the_tested_fivebar(tmp_path):
    """docs/import.md imports docs/examples/{fivebar,stewart,delta}.{urdf,yaml}: the files
    tested here."""
    from pathlib import Path
    docs = Path(__file__).resolve().parents[1] / "docs" / "examples"
    for files in (fivebar_files, stewart_files, delta_files):
        for f in files(tmp_path):
            assert (docs / f.name).read_text() == f.read_text(), f.name


def test_a_wrong_translation_is_refused(tmp_path, monkeypatch):
    """The frame check compares the written model with the URDF's own tree: a writer that
    turned every hinge the wrong way is caught before anything is written."""
    u, y = fivebar_files(tmp_path)
    monkeypatch.setattr(U, "_axis_text", lambda a: U._vec(-np.asarray(a), 0))
    with pytest.raises(ModelError, match="does not reproduce the URDF's frames"):
        U.urdf_to_toml(u, y, ee="effector", task="xyz", workspace=FIVEBAR_WS)


# --------------------------------------------------------------------------- a shared branch
def turret_files(tmp_path):
    """A four-bar on a turntable: the loop's two sides both hang on the turntable link T,
    so the loop branch (the rocker) shares the turntable joint with the EE path."""
    joints = [
        joint("mot0", "revolute", "base", "T", [0, 0, 0], None, "0 0 1"),
        joint("mot1", "revolute", "T", "crank", [0, 0, 0.1], [0, 0.3, 0], "0 1 0"),
        joint("free1", "revolute", "crank", "coupler", [0.1, 0, 0], [0, -0.3, 0], "0 1 0"),
        joint("tip", "fixed", "coupler", "tool", [0.3, 0, 0]),
        joint("closedloop1_B", "fixed", "coupler", "cut_b", [0.2, 0, 0]),
        joint("r0", "revolute", "T", "rocker", [0.3, 0, -0.05], [0, -math.pi / 2, 0], "0 1 0"),
        joint("closedloop1_A", "revolute", "rocker", "cut_a", [0.152, 0, 0],
              [0, math.pi / 2, 0], "0 1 0"),
    ]
    links = ["base", "T", "crank", "coupler", "tool", "cut_b", "rocker", "cut_a"]
    u, y = tmp_path / "turret.urdf", tmp_path / "turret.yaml"
    u.write_text(robot(links, joints, "turret"))
    y.write_text("closed_loop: [['closedloop1_A', 'closedloop1_B']]\ntype: ['6d']\n"
                 "name_mot: ['mot1', 'mot0']\n")
    return u, y


@needs_pin
def test_loop_branch_sharing_the_ee_path(tmp_path):
    u, y = turret_files(tmp_path)
    m = pe.import_urdf(u, y, ee="tool", task="xyz", workspace="x=370:390,y=-10:10")
    assert len(m.limbs) == 1                       # the loop stays inside the path's limb
    X = _grid(m, 4)
    sol = kin.solve_ik(m, X)
    for k in range(len(X)):
        ref = _pin_frames(u.read_text(), _urdf_values(m, sol, k), ["tool", "cut_a", "cut_b"])
        assert np.max(np.abs(ref["tool"][:2, 3] - X[k])) < 1e-6
        assert np.max(np.abs(ref["cut_a"] - ref["cut_b"])) < 1e-6      # Pinocchio: closed


def test_cli_export_with_errors_file(tmp_path):
    from typer.testing import CliRunner
    from pkmerror.cli.base import app
    m = pe.load_model("hexapod")
    names = m.error_names[:4]
    (tmp_path / "e.toml").write_text("[errors]\n" + "".join(f'"{n}" = 0.05\n' for n in names))
    r = CliRunner().invoke(app, ["export-urdf", "hexapod", "--out", str(tmp_path / "cal"),
                                 "--errors", str(tmp_path / "e.toml")], prog_name="pkmerror")
    assert r.exit_code == 0 and "errors folded in" in r.output, r.output
    m2 = pe.import_urdf(tmp_path / "cal" / "robot.urdf", tmp_path / "cal" / "robot.yaml")
    g = dict.fromkeys(names, 0.05)                       # all four are lengths: mm
    _, dT = _same_machine(m, m2, _grid(m, 3), errors=m.error_vector(g))
    assert dT < 1e-9


@needs_pin
@pytest.mark.parametrize("name", ["hexapod", "pkmt5"])
def test_exported_urdf_read_by_pinocchio(name, tmp_path):
    """Pinocchio reads the exported URDF and, at the model's joint values, puts every
    element's link and the EE link where pkmerror puts the frames and the EE."""
    m = pe.load_model(name)
    u, _ = pe.export_urdf(m, tmp_path / "out")
    X = _grid(m, 2)
    sol = kin.solve_ik(m, X)
    frames = sol.frames(m)[0]
    links = [f"link_{U._safe(el.name)}" for el in m.elements]
    for k in range(len(X)):
        vals = {U._safe(el.name): sol.q[k, el.joint] / (1000.0 if el.kind == "P" else 1.0)
                for el in m.elements if el.kind != "fixed"}
        ref = _pin_frames(u.read_text(), vals, links + ["ee"])
        assert max(np.max(np.abs(frames[e][k] - ref[f])) for e, f in enumerate(links)) < 1e-6
        assert np.max(np.abs(sol.T_ee[k] - ref["ee"])) < 1e-6


# --------------------------------------------------------------------------- strokes
def _with_limit(text, name, limit):
    """The URDF text with joint ``name``'s <limit .../> replaced by ``<limit {limit}/>``."""
    head = f'<joint name="{name}"'
    i = text.index(head)
    j = text.index("<limit ", i)
    k = text.index("/>", j)
    assert j < text.index("</joint>", i)
    return text[:j] + f"<limit {limit}" + text[k:]


def _row(m, name):
    return m.limits[[n.split(".", 1)[1] for n in m.joint_names].index(name)]


def test_urdf_strokes_become_limits(tmp_path):
    """<limit lower upper> on actuated and passive joints, revolute (deg in the file, rad
    in m.limits) and prismatic (m -> mm), and on one revolute of a written-out spherical
    joint, goes into [limits]; effort/velocity alone does not; export writes them back."""
    u, y = fivebar_files(tmp_path)
    u.write_text(_with_limit(u.read_text(), "free1", 'lower="-2.5" upper="0.25" effort="1" '
                             'velocity="1"'))
    text = U.urdf_to_toml(u, y, ee="effector", task="xyz", workspace=FIVEBAR_WS)
    m = pe.loads_model(text)
    assert "[limits]" in text
    assert np.allclose(_row(m, "mot2"), [-3.0, 3.0], rtol=0, atol=1e-12)
    assert np.allclose(_row(m, "free1"), [-2.5, 0.25], rtol=0, atol=1e-12)
    assert np.all(np.isinf(_row(m, "mot1")))             # effort and velocity only
    # prismatic strokes in metres become mm; a limit inside a written-out spherical joint
    # bounds that axis of the S joint
    su, sy = stewart_files(tmp_path)
    st = _with_limit(su.read_text(), "mot2", 'lower="-0.04" upper="0.06" effort="1" velocity="1"')
    st = _with_limit(st, "sa3_y", 'lower="-0.5" upper="0.7" effort="1" velocity="1"')
    su.write_text(st)
    ms = pe.loads_model(U.urdf_to_toml(su, sy, ee="platform", task="xyz-rpy",
                                       workspace=STEWART_WS))
    assert np.allclose(_row(ms, "mot2"), [-40.0, 60.0], rtol=0, atol=1e-9)
    assert np.allclose(_row(ms, "sa3_x.2"), [-0.5, 0.7], rtol=0, atol=1e-12)
    assert np.all(np.isinf(_row(ms, "sa3_x.1"))) and np.all(np.isinf(_row(ms, "mot1")))
    # export writes the ranges back as <limit lower upper>; the import reads them again
    eu, ey = pe.export_urdf(ms, tmp_path / "out")
    m2 = pe.import_urdf(eu, ey)
    # (a written-out S comes back as one S named after its first revolute: compare the
    # bounded rows as sets)
    rows = lambda mm: sorted(map(tuple, mm.limits[np.isfinite(mm.limits).all(1)]))
    assert len(rows(ms)) == 2 and np.allclose(rows(m2), rows(ms), rtol=1e-12, atol=0)


def test_builtin_strokes_exported(tmp_path):
    """A built-in's [limits] (hexapod leg strokes) survive export -> import."""
    m = pe.load_model("hexapod")
    assert m.has_limits
    u, y = pe.export_urdf(m, tmp_path / "hex")
    assert 'lower="' in u.read_text()
    m2 = pe.import_urdf(u, y)
    # joints matched by name; a S or U comes back named after its first revolute
    names2 = [n.split(".", 1)[1] for n in m2.joint_names]
    for name, row in zip(m.joint_names, m.limits):
        if np.isfinite(row).all():
            row2 = m2.limits[names2.index(name.replace(".", "_"))]
            assert np.allclose(row2, row, rtol=1e-12, atol=0), name
    assert np.isfinite(m2.limits).all(1).sum() == np.isfinite(m.limits).all(1).sum() > 0


def test_an_under_actuated_mechanism_is_refused_with_its_free_motion(tmp_path):
    """A five-bar whose arm 1 has an extra passive revolute halfway (a six-bar with two
    motors): with the motors locked the EE can still move; the refusal says so (not
    'singular at home')."""
    u, y = fivebar_files(tmp_path)
    text = u.read_text()
    text = text.replace(f'<origin xyz="{L1!r} 0.0 0.0" rpy="0.0 0.0 {YAW["free1"]!r}"/>\n'
                        '    <parent link="A1"/>',
                        f'<origin xyz="{L1 / 2!r} 0.0 0.0" rpy="0.0 0.0 {YAW["free1"]!r}"/>\n'
                        '    <parent link="A1b"/>')
    extra = joint("mid1", "revolute", "A1", "A1b", [L1 / 2, 0, 0], [0, 0, 0], "0 0 1")
    text = text.replace("  <joint name=\"free1\"", extra + "  <joint name=\"free1\"")
    text = text.replace('  <link name="A2">', '  <link name="A1b"/>\n  <link name="A2">')
    assert "A1b" in text and 'name="mid1"' in text
    u.write_text(text)
    with pytest.raises(ModelError) as exc:
        U.urdf_to_toml(u, y, ee="effector", task="xyz", workspace=FIVEBAR_WS)
    msg = str(exc.value)
    assert "with the 2 actuators of name_mot locked, the EE link 'effector' can still move" \
        in msg and "1 of them moving the EE link" in msg
