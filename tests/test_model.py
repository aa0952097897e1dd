"""Tests of the model layer (``pkmerror.core.model``): the TOML format, pkmt5, mirrors, validation.

- The built-in machine carries exactly the named errors of docs/pkmt5.md, in its
  order, with the units and the geometric effect that the text states.
- A mirror limb is the mirror image of its source, frames and errors alike.
- A malformed model file gives a ModelError whose message names the field at fault.
"""
from __future__ import annotations

import re

import numpy as np
import pytest

import pkmerror
from pkmerror.core import kinematics as kin
from pkmerror.errors import ModelError
from pkmerror.core.model import MOTIONS
from fakes import rx, ry, rz

DEG = np.pi / 180

# pkmt5.md, "Named geometric errors": the limb-1 table row by row, then the limb-2 lists
# (angle, then length), repeated for limb 3.
L1_NAMES = ["A1.x", "A1.y", "A1.z", "R1.rx", "R1.rz", "U.offset", "U.perp", "R3.off_x",
            "R3.off_y", "P4.off_x", "P4.off_y", "P4.zero", "B1.x", "B1.y", "B1.z", "R5.rx",
            "R5.rz"]
L1_ANGLES = {"R1.rx", "R1.rz", "U.perp", "R5.rx", "R5.rz"}
LK_NAMES = ["rail.ry", "rail.rz", "rail.y", "rail.z", "slider_a.zero", "slider_b.zero",
            "pivot_a.off", "pivot_b.off", "link2.len", "C.perp", "C.out", "D.along", "D.perp",
            "link3.len", "Cee.x", "Cee.y", "Cee.z"]
LK_ANGLES = {"rail.ry", "rail.rz"}
PKMT5_ERRORS = ([f"L1.{n}" for n in L1_NAMES] + [f"L2.{n}" for n in LK_NAMES]
                + [f"L3.{n}" for n in LK_NAMES])
PKMT5_ANGLES = ({f"L1.{n}" for n in L1_ANGLES} | {f"L2.{n}" for n in LK_ANGLES}
                | {f"L3.{n}" for n in LK_ANGLES})

S_XZ = np.diag([1.0, -1.0, 1.0, 1.0])     # the mirror y -> -y as a 4x4 transform


# --------------------------------------------------------------------------- helpers
def idx(m, name):
    return [e.name for e in m.elements].index(name)


def frames(m, g=None, q=None, T=None):
    """Element frames of one configuration (default: all joints 0, EE at the base origin)."""
    q = np.zeros((1, m.n_joints)) if q is None else np.atleast_2d(q)
    T = np.eye(4)[None] if T is None else T.reshape(1, 4, 4)
    return [F[0] for F in kin.element_frames(m, T, q, None if g is None else m.error_vector(g))]


def random_pose(rng):
    w = rng.normal(size=3)
    R = rz(w[0]) @ ry(w[1]) @ rx(w[2])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.normal(scale=300.0, size=3)
    return T


def random_config(m, rng, n):
    """Random joint values: R joints in (-pi, pi) rad, P joints in (-800, 800) mm."""
    q = rng.uniform(-np.pi, np.pi, size=(n, m.n_joints))
    for el in m.elements:
        if el.kind == "P":
            q[:, el.joint] = rng.uniform(-800, 800, size=n)
    return q


def mutate(text: str, old: str, new: str, count: int = 1) -> str:
    """Replace ``old`` (which must occur exactly ``count`` times) by ``new``."""
    assert text.count(old) == count, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


@pytest.fixture(scope="module")
def assembled(pkmt5):
    """The nominal configuration at pkmt5.md's reference pose (all limbs closed)."""
    return kin.solve_ik(pkmt5, [50, -40, -780, 8 * DEG, 35 * DEG])


@pytest.fixture(scope="module")
def fivebar_text(fivebar_path):
    return fivebar_path.read_text()


# --------------------------------------------------------------------------- pkmt5
def test_pkmt5_named_errors_follow_pkmt5_md(pkmt5):
    assert pkmt5.error_set == "named"
    assert pkmt5.n_errors == 51
    assert list(pkmt5.error_names) == PKMT5_ERRORS
    kinds = dict(zip(pkmt5.error_names, pkmt5.error_kinds))
    assert {n for n, k in kinds.items() if k == "angle"} == PKMT5_ANGLES
    assert pkmt5.error_kinds.count("angle") == 9
    assert pkmt5.error_kinds.count("length") == 42
    # the unit kind is the motion's: angle errors rotate, length errors translate
    for e in pkmt5.errors:
        assert (e.kind == "angle") == (e.motion >= 3), e.name


def test_pkmt5_actuators_and_structure(pkmt5):
    # (q1, q2a, q2b, q3a, q3b) of pkmt5.md: limb-1 strut, then sliders a, b of limbs 2, 3
    assert pkmt5.actuator_names == ("L1.P4", "L2.Pa", "L2.Pb", "L3.Pa", "L3.Pb")
    for j in pkmt5.actuated:
        el = next(e for e in pkmt5.elements if e.joint == j)
        assert el.kind == "P" and el.actuated
    assert [l.name for l in pkmt5.limbs] == ["L1", "L2", "L3"]
    assert pkmt5.limbs[2].mirror_of == "L2"
    # L1: U (2 R) + spin R + P + hinge R; L2 and L3: P-R-R (a), S (3 R), P-R-R (b), R at D
    assert [len(l.joints) for l in pkmt5.limbs] == [5, 10, 10]
    assert pkmt5.n_joints == 25
    assert pkmt5.task_names == ("x", "y", "z", "alpha", "beta")
    assert pkmt5.task_kinds == ("length",) * 3 + ("angle",) * 2
    np.testing.assert_allclose(pkmt5.workspace_lower, [-200, -150, -900, -15 * DEG, 0])
    np.testing.assert_allclose(pkmt5.workspace_upper, [200, 150, -700, 15 * DEG, 90 * DEG])
    np.testing.assert_array_equal(pkmt5.home, [0, 0, -800, 0, 0])
    np.testing.assert_array_equal(pkmt5.points["tool_tip"], [0, 0, -250])
    assert pkmt5.parameters["l2"] == 1300.0
    np.testing.assert_array_equal(pkmt5.parameters["A1"], [-900, 0, 300])


def test_load_model_by_name_and_by_path(pkmt5):
    from pkmerror.core.model import MACHINES
    by_path = pkmerror.load_model(MACHINES / "pkmt5.toml")
    assert by_path.error_names == pkmt5.error_names
    assert by_path.name == "pkmt5"
    for a, b in zip(by_path.elements, pkmt5.elements):
        np.testing.assert_array_equal(a.placement, b.placement)


# ---- error semantics of pkmt5.md, "Limb 1 frames" (finite values: exact compositions)
def test_limb1_reference_frames(pkmt5):
    F = frames(pkmt5)
    A1 = np.array([-900.0, 0, 300])
    ex, ey, ez = np.eye(3)
    np.testing.assert_allclose(F[idx(pkmt5, "L1.R1")][:3, :3], np.column_stack([ex, -ez, ey]))
    np.testing.assert_allclose(F[idx(pkmt5, "L1.R2")][:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(F[idx(pkmt5, "L1.R3")][:3, :3], np.column_stack([ey, ez, ex]),
                               atol=1e-15)
    J5 = F[idx(pkmt5, "L1.R5")]
    np.testing.assert_allclose(J5[:3, :3], np.column_stack([ey, ez, ex]) @ np.array(
        [[0, 0, 1], [0, -1, 0], [1, 0, 0]]).T, atol=1e-15)
    for n in ("L1.R1", "L1.R2", "L1.R3", "L1.R5"):
        np.testing.assert_allclose(F[idx(pkmt5, n)][:3, 3], A1, atol=1e-12)
    # the strut points along +x: P4 by q1 moves the hinge centre to A1 + q1 e_x
    q = np.zeros(pkmt5.n_joints)
    q[pkmt5.actuated[0]] = 1234.0
    np.testing.assert_allclose(frames(pkmt5, q=q)[idx(pkmt5, "L1.R5")][:3, 3],
                               A1 + 1234.0 * ex, atol=1e-12)


@pytest.mark.parametrize("name, axis", [("L1.A1.x", 0), ("L1.A1.y", 1), ("L1.A1.z", 2)])
def test_limb1_base_point_errors_move_A1_along_base_axes(pkmt5, name, axis):
    F0, F = frames(pkmt5), frames(pkmt5, {name: 0.7})
    i = idx(pkmt5, "L1.R1")
    np.testing.assert_allclose(F[i][:3, 3] - F0[i][:3, 3], 0.7 * np.eye(3)[axis], atol=1e-12)
    np.testing.assert_allclose(F[i][:3, :3], F0[i][:3, :3], atol=1e-15)


def test_limb1_R1_tilts_compose_about_base_x_then_base_z(pkmt5):
    i = idx(pkmt5, "L1.R1")
    R0 = frames(pkmt5)[i][:3, :3]
    F = frames(pkmt5, {"L1.R1.rx": 0.3, "L1.R1.rz": 0.2})[i]
    np.testing.assert_allclose(F[:3, :3], rx(0.3) @ rz(0.2) @ R0, atol=1e-14)
    np.testing.assert_allclose(F[:3, 3], [-900, 0, 300], atol=1e-12)   # through A1


def test_limb1_U_errors_between_R1_and_R2(pkmt5):
    i = idx(pkmt5, "L1.R2")
    q = np.zeros(pkmt5.n_joints)
    q[0] = 0.4   # R1 turned: J2's x axis turns with it (about base y)
    x2 = frames(pkmt5, q=q)[i][:3, 0]
    F = frames(pkmt5, {"L1.U.offset": 0.5}, q=q)[i]
    np.testing.assert_allclose(F[:3, 3] - [-900, 0, 300], 0.5 * x2, atol=1e-12)
    R0 = frames(pkmt5, q=q)[i][:3, :3]
    Fp = frames(pkmt5, {"L1.U.perp": 0.25}, q=q)[i]
    # a rotation about J2's own x axis, placed before R2's motion (R2 at 0 here)
    np.testing.assert_allclose(Fp[:3, :3], R0 @ rx(0.25), atol=1e-14)


def test_limb1_R3_offsets_before_spin_P4_offsets_after(pkmt5):
    spin = 0.6
    q = np.zeros(pkmt5.n_joints)
    q[2] = spin                 # R3, the spin about the strut (+x at reference)
    ey, ez = np.eye(3)[1], np.eye(3)[2]
    i3, i4 = idx(pkmt5, "L1.R3"), idx(pkmt5, "L1.P4")
    base3 = frames(pkmt5, q=q)[i3][:3, 3]
    # before the spin: along J3's x = e_y and y = e_z whatever the spin
    np.testing.assert_allclose(frames(pkmt5, {"L1.R3.off_x": 0.5}, q=q)[i3][:3, 3] - base3,
                               0.5 * ey, atol=1e-12)
    np.testing.assert_allclose(frames(pkmt5, {"L1.R3.off_y": 0.5}, q=q)[i3][:3, 3] - base3,
                               0.5 * ez, atol=1e-12)
    # after the spin: along J4's x and y, which turned by the spin about the strut
    base4 = frames(pkmt5, q=q)[i4][:3, 3]
    x4 = np.cos(spin) * ey + np.sin(spin) * ez
    y4 = -np.sin(spin) * ey + np.cos(spin) * ez
    np.testing.assert_allclose(frames(pkmt5, {"L1.P4.off_x": 0.5}, q=q)[i4][:3, 3] - base4,
                               0.5 * x4, atol=1e-12)
    np.testing.assert_allclose(frames(pkmt5, {"L1.P4.off_y": 0.5}, q=q)[i4][:3, 3] - base4,
                               0.5 * y4, atol=1e-12)


def test_limb1_P4_zero_adds_to_q1(pkmt5):
    rng = np.random.default_rng(3)
    q = random_config(pkmt5, rng, 1)[0]
    q2 = q.copy()
    q2[pkmt5.actuated[0]] += 0.8
    T = random_pose(rng)
    for a, b in zip(frames(pkmt5, {"L1.P4.zero": 0.8}, q=q, T=T), frames(pkmt5, q=q2, T=T)):
        np.testing.assert_allclose(a, b, atol=1e-10)


def test_limb1_hinge_errors_in_ee_axes(pkmt5):
    T = random_pose(np.random.default_rng(4))
    R = T[:3, :3]
    i = idx(pkmt5, "L1.H")
    H0 = frames(pkmt5, T=T)[i]
    np.testing.assert_allclose(H0[:3, 3], T[:3, 3] + R @ [25, 0, 220], atol=1e-12)
    for name, k in (("L1.B1.x", 0), ("L1.B1.y", 1), ("L1.B1.z", 2)):
        H = frames(pkmt5, {name: 0.3}, T=T)[i]
        np.testing.assert_allclose(H[:3, 3] - H0[:3, 3], 0.3 * R[:, k], atol=1e-12)
    H = frames(pkmt5, {"L1.R5.rx": 0.2, "L1.R5.rz": -0.1}, T=T)[i]
    RH = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])     # (x', -z', y')
    np.testing.assert_allclose(H[:3, :3], R @ rx(0.2) @ rz(-0.1) @ RH, atol=1e-14)


# ---- limbs 2 and 3
@pytest.mark.parametrize("limb, sy", [("L2", 1.0), ("L3", -1.0)])
def test_rail_errors(pkmt5, limb, sy):
    g = {f"{limb}.rail.y": 0.4, f"{limb}.rail.z": -0.3, f"{limb}.rail.ry": 0.02,
         f"{limb}.rail.rz": 0.03}
    F = frames(pkmt5, g)[idx(pkmt5, f"{limb}.rail")]
    # rail point R_k + (0, rail.y, rail.z); limb 3 mirrored: a positive rail.y moves it out
    np.testing.assert_allclose(F[:3, 3], [0, sy * (600 + 0.4), -0.3], atol=1e-12)
    # d = Rz(rail.rz) Ry(rail.ry) e_x, with rail.rz flipped for limb 3
    np.testing.assert_allclose(F[:3, 0], rz(sy * 0.03) @ ry(0.02) @ [1, 0, 0], atol=1e-14)
    # the sliders run along d, from (q + slider.zero)
    q = np.zeros(pkmt5.n_joints)
    pa = idx(pkmt5, f"{limb}.Pa")
    q[pkmt5.elements[pa].joint] = -900.0
    g[f"{limb}.slider_a.zero"] = 0.5
    Fa = frames(pkmt5, g, q=q)[pa]
    np.testing.assert_allclose(Fa[:3, 3] - F[:3, 3], (-900 + 0.5) * F[:3, 0], atol=1e-10)


@pytest.mark.parametrize("limb, sy", [("L2", 1.0), ("L3", -1.0)])
def test_planar_pair_errors(pkmt5, assembled, limb, sy):
    """C_k, D, the pivots and link 3 as written in pkmt5.md, at an assembled configuration."""
    q = assembled.q[0]
    g = {f"{limb}.{n}": v for n, v in [("pivot_a.off", 0.3), ("pivot_b.off", -0.2),
                                       ("link2.len", 0.4), ("C.perp", -0.6), ("C.out", 0.7),
                                       ("D.along", 0.25), ("D.perp", -0.35),
                                       ("link3.len", 0.45)]}
    F, F0 = frames(pkmt5, g, q=q, T=assembled.T_ee[0]), frames(pkmt5, q=q, T=assembled.T_ee[0])
    f = lambda n: F[idx(pkmt5, f"{limb}.{n}")]
    Ua, Ub = f("Ua"), f("Ub")
    d = f("rail")[:3, 0]
    # m: in the pair's plane, normal to d, towards C_k (the swing frame's y, mirrored for
    # limb 3, whose frames are S F S of limb 2's: their y axes are -S y)
    m_a, m_b = sy * f("swing_a")[:3, 1], sy * f("swing_b")[:3, 1]
    assert abs(m_a @ d) < 1e-12
    np.testing.assert_allclose(m_a, m_b, atol=1e-9)      # one plane, through the rail
    Ck_nom = F0[idx(pkmt5, f"{limb}.S.3")][:3, 3]
    assert (Ck_nom - f("rail")[:3, 3]) @ m_a > 0          # on C_k's side
    # link 2's direction u and v = u turned +90 deg from d towards m
    u, v = Ua[:3, 0], sy * Ua[:3, 1]
    assert abs(u @ np.cross(d, m_a)) < 1e-12               # u lies in the plane
    np.testing.assert_allclose(v, -(u @ m_a) * d + (u @ d) * m_a, atol=1e-12)
    # C.out acts along the mirror image of limb 2's n = d x m, i.e. along sy * (d x m)
    n = sy * np.cross(d, m_a)
    np.testing.assert_allclose(n, Ua[:3, 2], atol=1e-12)
    # pivots: at pivot.off along m
    np.testing.assert_allclose(Ua[:3, 3] - f("swing_a")[:3, 3], 0.3 * m_a, atol=1e-12)
    np.testing.assert_allclose(Ub[:3, 3] - f("swing_b")[:3, 3], -0.2 * m_b, atol=1e-12)
    # C_k = pivot_a + (l2 + link2.len) u + C.perp v + C.out n
    Ck = Ua[:3, 3] + (1300 + 0.4) * u - 0.6 * v + 0.7 * n
    np.testing.assert_allclose(f("S.3")[:3, 3], Ck, atol=1e-10)
    # D = pivot_a + (l2 - e + D.along) u + D.perp v
    D = Ua[:3, 3] + (1300 - 250 + 0.25) * u - 0.35 * v
    np.testing.assert_allclose(f("D")[:3, 3], D, atol=1e-10)
    # link 3: |RD - pivot_b| = l3 + link3.len
    assert abs(np.linalg.norm(f("RD")[:3, 3] - Ub[:3, 3]) - 1000.45) < 1e-10
    # errors of one element leave its parent untouched
    np.testing.assert_allclose(f("swing_a"), F0[idx(pkmt5, f"{limb}.swing_a")], atol=1e-12)


@pytest.mark.parametrize("limb, sy", [("L2", 1.0), ("L3", -1.0)])
def test_ee_sphere_centre_errors(pkmt5, limb, sy):
    T = random_pose(np.random.default_rng(6))
    g = {f"{limb}.Cee.x": 0.1, f"{limb}.Cee.y": 0.2, f"{limb}.Cee.z": 0.3}
    C = frames(pkmt5, g, T=T)[idx(pkmt5, f"{limb}.C")]
    expect = T[:3, 3] + T[:3, :3] @ (np.array([0, sy * 250, 0]) + [0.1, sy * 0.2, 0.3])
    np.testing.assert_allclose(C[:3, 3], expect, atol=1e-12)


# ---- mirrors
def test_mirror_error_signs_follow_the_reflection(pkmt5):
    """L3 = L2 reflected in y = 0: sign factors (+, -, +, -, +, -) on (tx, ty, tz, rx, ry, rz)."""
    pattern = np.array([1, -1, 1, -1, 1, -1])
    by_name = {e.name: e for e in pkmt5.errors}
    for n in LK_NAMES:
        e2, e3 = by_name[f"L2.{n}"], by_name[f"L3.{n}"]
        assert e3.motion == e2.motion and e3.kind == e2.kind
        assert e3.sign == e2.sign * pattern[e2.motion], n
    # joint axes: P axes -> S a, R axes -> -S a
    S = S_XZ[:3, :3]
    for i2, i3 in zip(pkmt5.limbs[1].elements, pkmt5.limbs[2].elements):
        a2, a3 = pkmt5.elements[i2], pkmt5.elements[i3]
        assert a3.kind == a2.kind and a3.actuated == a2.actuated
        if a2.kind == "P":
            np.testing.assert_array_equal(a3.axis, S @ a2.axis)
        elif a2.kind == "R":
            np.testing.assert_array_equal(a3.axis, -(S @ a2.axis))
        np.testing.assert_allclose(a3.placement, S_XZ @ a2.placement @ S_XZ, atol=1e-15)


def _mirror_frames_check(m, src, dst, S4, rng, with_errors=True):
    """Frames of limb ``dst`` at the mirrored configuration are S F S of limb ``src``'s."""
    n = 5
    ls, ld = m.limbs[src], m.limbs[dst]
    q = random_config(m, rng, n)
    q_m = q.copy()
    q_m[:, list(ld.joints)] = q[:, list(ls.joints)]     # the same joint values
    T = np.stack([random_pose(rng) for _ in range(n)])
    T_m = S4 @ T @ S4                                    # the mirrored EE pose
    g = np.zeros((n, m.n_errors))
    if with_errors:
        g = rng.uniform(-0.3, 0.3, size=(n, m.n_errors))
        names = m.error_names
        for i, e in enumerate(names):
            if e.startswith(ld.name + "."):
                g[:, i] = g[:, names.index(ls.name + e[len(ld.name):])]   # twin's value
    F = kin.element_frames(m, T, q, g)
    F_m = kin.element_frames(m, T_m, q_m, g)
    assert len(ls.elements) == len(ld.elements)
    for a, b in zip(ls.elements, ld.elements):
        np.testing.assert_allclose(F_m[b], S4 @ F[a] @ S4, atol=1e-9,
                                   err_msg=f"{m.elements[b].name} vs {m.elements[a].name}")


@pytest.mark.parametrize("with_errors", [False, True], ids=["nominal", "named-errors"])
def test_pkmt5_L3_is_the_mirror_image_of_L2(pkmt5, with_errors):
    _mirror_frames_check(pkmt5, 1, 2, S_XZ, np.random.default_rng(7), with_errors)


@pytest.mark.parametrize("plane, diag", [("yz", [-1, 1, 1]), ("xz", [1, -1, 1]),
                                         ("zx", [1, -1, 1]), ("xy", [1, 1, -1])])
def test_mirror_planes(fivebar_text, plane, diag):
    # limb LB replaced by the mirror image of LA (a kinematically redundant toy, but the
    # frames are what is under test)
    head = fivebar_text.split("[[limb]]\nname = \"LB\"")[0]
    m = pkmerror.loads_model(head + f'[[limb]]\nname = "LB"\nmirror_of = "LA"\nplane = "{plane}"\n',
                             check=False)
    S4 = np.diag(diag + [1.0])
    assert m.limbs[1].mirror_of == "LA"
    assert [m.elements[i].name for i in m.limbs[1].elements] == ["LB.R1", "LB.R2", "LB.tip",
                                                                  "LB.E"]
    assert m.error_names[5:] == tuple(n.replace("LA.", "LB.") for n in m.error_names[:5])
    _mirror_frames_check(m, 0, 1, S4, np.random.default_rng(8))


# --------------------------------------------------------------------------- error sets
def test_complete_error_set(pkmt5):
    mc = pkmt5.with_error_set("complete")
    assert mc.error_set == "complete"
    assert mc.n_errors == 6 * len(mc.elements) == 204
    expect = [f"{el.name}.{mo}" for el in pkmt5.elements for mo in MOTIONS]
    assert list(mc.error_names) == expect
    assert mc.error_kinds == ("length",) * 3 + ("angle",) * 3 + mc.error_kinds[6:]
    assert mc.error_kinds.count("angle") == 102
    for i, el in enumerate(mc.elements):
        assert [(s.motion, s.sign) for s in el.slots] == [(k, 1.0) for k in range(6)]
        assert [s.error for s in el.slots] == list(range(6 * i, 6 * i + 6))
    # the same mechanism, and back again
    assert mc.n_joints == pkmt5.n_joints and mc.actuated == pkmt5.actuated
    assert mc.with_error_set("named").error_names == pkmt5.error_names
    assert pkmerror.load_model("pkmt5", error_set="complete").n_errors == 204


def test_each_named_error_is_a_component_of_the_complete_set(pkmt5):
    """A named error alone moves the frames exactly as its complete-set slot, times its sign."""
    mc = pkmt5.with_error_set("complete")
    rng = np.random.default_rng(9)
    q = random_config(pkmt5, rng, 1)
    T = random_pose(rng)[None]
    for e in pkmt5.errors:
        twin = f"{pkmt5.elements[e.element].name}.{MOTIONS[e.motion]}"
        Fa = kin.element_frames(pkmt5, T, q, pkmt5.error_vector({e.name: 0.37}))
        Fb = kin.element_frames(mc, T, q, mc.error_vector({twin: 0.37 * e.sign}))
        for a, b in zip(Fa, Fb):
            np.testing.assert_allclose(a, b, atol=1e-12, err_msg=e.name)


def test_error_vector_forms(pkmt5):
    g = pkmt5.error_vector({"L2.rail.y": 0.1, "L1.R5.rz": 0.002})
    assert g.shape == (51,) and g[19] == 0.1 and g[16] == 0.002 and np.count_nonzero(g) == 2
    np.testing.assert_array_equal(pkmt5.error_vector(None), np.zeros(51))
    assert pkmt5.error_vector(np.ones((4, 51))).shape == (4, 51)
    with pytest.raises(ModelError, match=r"unknown error name 'L2\.nope'"):
        pkmt5.error_vector({"L2.nope": 1.0})
    with pytest.raises(ModelError, match=r"shape \(50,\), expected \(\.\.\., 51\)"):
        pkmt5.error_vector(np.zeros(50))
    with pytest.raises(ModelError, match="error_set must be 'named' or 'complete'"):
        pkmt5.with_error_set("full")


# --------------------------------------------------------------------------- the small model
def test_docs_minimal_example_is_the_test_model(fivebar_text):
    """docs/model-format.md prints tests/models/fivebar.toml in full: the two must not drift."""
    from pathlib import Path
    doc = (Path(__file__).parents[1] / "docs" / "model-format.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", doc, flags=re.S)
    full = [b for b in blocks if b.startswith("# A planar five-bar")]
    assert full == [fivebar_text]
    # every [machine]/[task]/... snippet of the doc is valid TOML
    import tomllib
    for b in blocks:
        tomllib.loads(b)


def test_fivebar_is_valid(fivebar_path):
    m = pkmerror.load_model(fivebar_path)
    assert m.name == "fivebar" and m.source == str(fivebar_path)
    assert m.actuator_names == ("LA.R1", "LB.R1")
    assert m.n_joints == 5 and m.free_names == ("phi",)
    assert m.error_names == ("LA.A.x", "LA.A.y", "LA.R1.zero", "LA.link1.len", "LA.link2.len",
                             "LB.B.x", "LB.B.y", "LB.R1.zero", "LB.link1.len", "LB.link2.len")
    assert m.task_hook is None and m.ik_hook is None
    # no length_scale given: the largest placement offset
    assert m.length_scale == 400.0
    assert repr(m) == ("Model('fivebar', limbs=['LA', 'LB'], joints=5, actuators=2, "
                       "errors=10 [named])")


def test_multi_dof_joints_expand_to_R_and_P(fivebar_text):
    """U, S and C are chains of R/P elements named <joint>.1, .2, ...; the closure names the last."""
    text = mutate(fivebar_text, '''  name = "R3"                 # the passive joint at the EE point
  type = "R"
  origin = ["l2", 0, 0]
  init = "-123*deg"''', '''  name = "R3"
  type = "S"
  axes_of_motion = ["z", "x", "y"]
  origin = ["l2", 0, 0]
  init = ["-123*deg", 0, 0]''')
    m = pkmerror.loads_model(text)
    names = [m.elements[i].name for i in m.limbs[1].elements]
    assert names == ["LB.R1", "LB.R2", "LB.R3.1", "LB.R3.2", "LB.R3.3", "LB.E"]
    s1, s2, s3 = (m.elements[idx(m, f"LB.R3.{k}")] for k in (1, 2, 3))
    np.testing.assert_array_equal([s1.axis, s2.axis, s3.axis], [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    assert s1.slots and not s2.slots and not s3.slots    # errors sit on the first element
    np.testing.assert_array_equal(s2.placement, np.eye(4))
    assert m.limbs[1].closures == ((idx(m, "LB.R3.3"), idx(m, "LB.E")),)
    assert s1.init == pytest.approx(-123 * DEG)
    # defaults: U about x then y, C = R about z then P along z
    for jt, kinds, axes in (("U", ["R", "R"], [[1, 0, 0], [0, 1, 0]]),
                            ("C", ["R", "P"], [[0, 0, 1], [0, 0, 1]])):
        t = mutate(fivebar_text, '''  name = "R3"                 # the passive joint at the EE point
  type = "R"''', f'  name = "R3"\n  type = "{jt}"')
        t = mutate(t, 'init = "-123*deg"', "init = 0.0")
        mm = pkmerror.loads_model(t)
        els = [mm.elements[idx(mm, f"LB.R3.{k + 1}")] for k in range(2)]
        assert [e.kind for e in els] == kinds
        np.testing.assert_array_equal([e.axis for e in els], axes)


def test_expressions(fivebar_text):
    from pkmerror.core.model import evaluate
    p = {"a": 2.0, "v": np.array([1.0, 2.0, 3.0])}
    assert evaluate("sqrt(a**2 + 5) * 2", p, "w") == pytest.approx(6.0)
    assert evaluate("90*deg", p, "w") == pytest.approx(np.pi / 2)
    assert evaluate("atan2(1, 1) + acos(0) - radians(45) + abs(-1)", p, "w") == pytest.approx(
        np.pi / 2 + 1)
    assert evaluate("sin(pi/6) + cos(0) + tan(0) + asin(1)", p, "w") == pytest.approx(
        1.5 + np.pi / 2)
    np.testing.assert_allclose(evaluate("v + [1, 0, 0]", p, "w"), [2, 2, 3])
    np.testing.assert_allclose(evaluate(["a", "-a/4", 3], p, "w"), [2, -0.5, 3])
    assert evaluate(7, p, "w") == 7.0
    # parameters may use earlier parameters, and feed origins, inits and rot angles
    t = mutate(fivebar_text, "l2 = 400.0           # distal links, mm",
               "l2 = \"sqrt(l1**2 + 70000)\"")
    assert pkmerror.loads_model(t).parameters["l2"] == pytest.approx(400.0)


# --------------------------------------------------------------------------- validation
LB_R2 = '''  name = "R2"
  type = "R"
  origin = ["l1", 0, 0]
  init = "92*deg"'''
BAD = {
    "unknown joint type": (
        LB_R2, LB_R2.replace('"R"', '"Q"'),
        r"^limb\[1\] \(LB\)\.joint\[1\] \(R2\)\.type: unknown joint type 'Q' "
        r"\(known: fixed, R, P, U, S, C\)"),
    "missing parent": (
        LB_R2, LB_R2 + '\n  parent = "R7"',
        r"^limb\[1\] \(LB\)\.joint\[1\] \(R2\)\.parent: missing parent 'R7' \(it must be "
        r"'base', 'ee' or an earlier joint of limb 'LB'\)"),
    "parent defined later": (
        LB_R2, LB_R2 + '\n  parent = "R3"', r"joint\[1\] \(R2\)\.parent: missing parent 'R3'"),
    "closure names an unknown frame": (
        'a = "R3"\n  b = "E"', 'a = "R3"\n  b = "EE"',
        r"^limb\[1\] \(LB\)\.closure\[0\]\.b: dangling loop: no joint or frame 'EE' in limb "
        r"'LB'"),
    "limb not tied to the ee": (
        'name = "E"\n  parent = "ee"\n\n  [[limb.closure]]\n  a = "R3"',
        'name = "E"\n  parent = "base"\n\n  [[limb.closure]]\n  a = "R3"',
        r"^limb 'LB': dangling loop: its closures do not connect the base to the ee"),
    "limb without closure": (
        '[[limb.closure]]\n  a = "R3"\n  b = "E"\n', "",
        r"^limb\[1\] \(LB\): dangling limb: no \[\[limb\.closure\]\] ties it to the ee"),
    "closure on itself": (
        'a = "R3"\n  b = "E"', 'a = "R3"\n  b = "R3"', r"^limb\[1\] \(LB\)\.closure\[0\]: "
        r"closes a frame on itself"),
    "duplicate error name": (
        '{ name = "B.y", motion', '{ name = "B.x", motion',
        r"^duplicate error name 'LB\.B\.x'"),
    "unit kind missing": (
        '{ name = "B.y", motion = "ty", kind = "length" }', '{ name = "B.y", motion = "ty" }',
        r"^limb\[1\] \(LB\)\.joint\[0\] \(R1\)\.errors\[1\] \(B\.y\): unit kind missing: add "
        r"kind = 'length'"),
    "wrong kind for the motion": (
        '{ name = "B.y", motion = "ty", kind = "length" }',
        '{ name = "B.y", motion = "ty", kind = "angle" }',
        r"^limb\[1\] \(LB\)\.joint\[0\] \(R1\)\.errors\[1\] \(B\.y\)\.kind: motion 'ty' is a "
        r"length error, not 'angle'"),
    "wrong kind for a rotation": (
        '{ name = "R1.zero", motion = "rz", kind = "angle" }',
        '{ name = "R1.zero", motion = "rz", kind = "length" }',
        r"^limb\[0\] \(LA\)\.joint\[0\] \(R1\)\.errors\[2\] \(R1\.zero\)\.kind: motion 'rz' is "
        r"an angle error", 2),
    "unknown error motion": (
        '{ name = "B.y", motion = "ty"', '{ name = "B.y", motion = "ty2"',
        r"\.errors\[1\]\.motion: must be one of tx, ty, tz, rx, ry, rz, got 'ty2'"),
    "bad error sign": (
        '{ name = "B.y", motion = "ty", kind = "length" }',
        '{ name = "B.y", motion = "ty", kind = "length", sign = 2 }',
        r"\.errors\[1\] \(B\.y\)\.sign: must be \+1 or -1"),
    "error without name": (
        '{ name = "B.y", motion', '{ motion', r"\.errors\[1\]: missing required field 'name'"),
    "bad expression": (
        LB_R2, LB_R2.replace('["l1", 0, 0]', '["l1 +", 0, 0]'),
        r"^limb\[1\] \(LB\)\.joint\[1\] \(R2\)\.origin\[0\]: cannot parse expression 'l1 \+'"),
    "unknown parameter name": (
        LB_R2, LB_R2.replace('["l1", 0, 0]', '["l7", 0, 0]'),
        r"^limb\[1\] \(LB\)\.joint\[1\] \(R2\)\.origin\[0\]: unknown name 'l7' in 'l7' "
        r"\(known parameters: d, l1, l2\)"),
    "arithmetic failure": (
        LB_R2, LB_R2.replace('["l1", 0, 0]', '["sqrt(-l1)", 0, 0]'),
        r"joint\[1\] \(R2\)\.origin\[0\]: cannot evaluate 'sqrt\(-l1\)'"),
    "unsupported syntax": (
        LB_R2, LB_R2.replace('["l1", 0, 0]', '["l1 if d else 0", 0, 0]'),
        r"origin\[0\]: unsupported syntax in expression"),
    "origin of two components": (
        LB_R2, LB_R2.replace('["l1", 0, 0]', '["l1", 0]'),
        r"joint\[1\] \(R2\)\.origin: expected 3 components, got shape \(2,\)"),
    "axes not orthonormal": (
        LB_R2, LB_R2 + "\n  axes = [[1, 0, 0], [0, 1, 0], [1, 0, 1]]",
        r"^limb\[1\] \(LB\)\.joint\[1\] \(R2\)\.axes: the axes are not a right-handed "
        r"orthonormal frame"),
    "axes left-handed": (
        LB_R2, LB_R2 + "\n  axes = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]",
        r"joint\[1\] \(R2\)\.axes: the axes are not a right-handed orthonormal frame"),
    "axes and rot": (
        LB_R2, LB_R2 + '\n  axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n  rot = [["z", 0]]',
        r"joint\[1\] \(R2\)\: give either 'axes' or 'rot', not both"),
    "two axes": (
        LB_R2, LB_R2 + "\n  axes = [[1, 0, 0], [0, 1, 0]]",
        r"joint\[1\] \(R2\)\.axes: expected three axis vectors \[x, y, z\]"),
    "bad rot item": (
        LB_R2, LB_R2 + '\n  rot = [["z"]]', r"joint\[1\] \(R2\)\.rot\[0\]: expected \[axis, angle\]"),
    "zero axis": (
        LB_R2, LB_R2 + "\n  axis = [0, 0, 0]", r"joint\[1\] \(R2\)\.axis: axis has zero length"),
    "axes_of_motion count": (
        LB_R2, LB_R2.replace('"R"', '"U"').replace('"92*deg"', "0.0")
        + '\n  axes_of_motion = ["x"]',
        r"joint\[1\] \(R2\)\.axes_of_motion: U needs 2 axes"),
    "init count": (
        LB_R2, LB_R2.replace('"R"', '"U"').replace('"92*deg"', "[0, 0, 0]"),
        r"joint\[1\] \(R2\)\.init: expected 2 initial values"),
    "actuated multi-DoF joint": (
        LB_R2, LB_R2.replace('"R"', '"U"').replace('"92*deg"', "0.0") + "\n  actuated = true",
        r"joint\[1\] \(R2\)\.actuated: only one-DoF R or P joints can be actuated"),
    "duplicate joint name": (
        '  name = "R3"                 # the passive', '  name = "R2"                 # the passive',
        r"^limb\[1\] \(LB\)\.joint\[2\] \(R2\)\.name: duplicate name 'R2' in limb 'LB'"),
    "joint without name": (
        '  name = "R3"                 # the passive joint at the EE point\n', "",
        r"^limb\[1\] \(LB\)\.joint\[2\]: missing required field 'name'"),
    "duplicate limb name": (
        '[[limb]]\nname = "LB"', '[[limb]]\nname = "LA"',
        r"^limb\[1\]\.name: duplicate limb name 'LA'"),
    "no actuator": (
        "actuated = true", "actuated = false", r"^model: no joint is actuated", 2),
    "order incomplete": (
        '[[limb]]\nname = "LB"', '[[limb]]\nname = "LB"\norder = ["B.x", "B.y", "R1.zero", '
        '"link2.len", "nope"]',
        r"^limb\[1\] \(LB\)\.order: must list each error of the limb once \(missing: "
        r"\['link1\.len'\], unknown: \['nope'\]\)"),
    "unknown mirror source": (
        '[[limb]]\nname = "LB"', '[[limb]]\nname = "LB"\nmirror_of = "LC"',
        r"^limb\[1\] \(LB\)\.mirror_of: unknown limb 'LC'"),
    "bad mirror plane": (
        '[[limb]]\nname = "LB"', '[[limb]]\nname = "LB"\nmirror_of = "LA"\nplane = "xx"',
        r"^limb\[1\] \(LB\)\.plane: mirror plane must be one of 'yz', 'xz', 'xy', got 'xx'"),
    "task kind": (
        'kinds = ["length", "length"]', 'kinds = ["length", "mm"]',
        r"^task\.kinds\[1\]: must be 'angle' or 'length', got 'mm'"),
    "task kinds count": (
        'kinds = ["length", "length"]', 'kinds = ["length"]',
        r"^task\.kinds: must have one kind per coordinate"),
    "pose motion": (
        '"rz phi"', '"rw phi"', r"^task\.pose\[2\]: expected '<tx\|ty\|tz\|rx\|ry\|rz> "
        r"<coordinate>', got 'rw phi'"),
    "coordinate unused": (
        '"ty y", ', "", r"^task\.pose: coordinate 'y' is not used by any motion"),
    "free_init count": (
        'free_init = ["28.5*deg"]', "free_init = []",
        r"^task\.free_init: expected 1 value\(s\), one per free coordinate, got 0"),
    "free name is a coordinate": (
        'free = ["phi"]', 'free = ["x"]', r"^task\.free: 'x' is already a task coordinate"),
    # a renamed section is named as a misspelling before the missing one is reported
    "task missing": ("[task]", "[tusk]", r"^tusk: unknown key; did you mean 'task'\?"),
    "workspace range missing": (
        "y = [400, 500]\n", "", r"^workspace: missing required field 'y'"),
    "workspace range shape": (
        "y = [400, 500]", "y = [400, 500, 600]", r"^workspace\.y: expected \[min, max\]"),
    "workspace range order": (
        "y = [400, 500]", "y = [500, 400]", r"^workspace\.y: min 500\.0 is above max 400\.0"),
    "home size": ("home = [0, 450]", "home = [0, 450, 0]",
                  r"^workspace\.home: expected 2 values"),
    "hook format": (
        '[workspace]', '[ik]\nhook = "just_a_name"\n\n[workspace]',
        r"^ik\.hook: expected 'module:function', got 'just_a_name'"),
    "hook import": (
        '[workspace]', '[ik]\nhook = "pkmerror.machines.pkmt5_hooks:nothing"\n\n[workspace]',
        r"^ik\.hook: cannot import 'pkmerror\.machines\.pkmt5_hooks:nothing'"),
    "task hook import": (
        'free_init = ["28.5*deg"]', 'free_init = ["28.5*deg"]\nhook = "no_such_module_x:f"',
        r"^task\.hook: cannot import 'no_such_module_x:f'"),
    "boolean number": (
        "d = 200.0 ", "d = true ", r"^parameters\.d: expected a number, got a boolean"),
    "non-number": (
        "d = 200.0 ", "d = {a = 1} ", r"^parameters\.d: expected a number or expression, got dict"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_model_names_the_field(fivebar_text, case):
    old, new, pattern, *count = BAD[case]
    text = mutate(fivebar_text, old, new, *count)
    with pytest.raises(ModelError) as info:
        pkmerror.loads_model(text)
    assert re.search(pattern, str(info.value)), str(info.value)


def test_mirror_of_a_mirror(fivebar_text):
    head = fivebar_text.split("[[limb]]\nname = \"LB\"")[0]
    text = head + ('[[limb]]\nname = "LB"\nmirror_of = "LA"\n\n'
                   '[[limb]]\nname = "LC"\nmirror_of = "LB"\n')
    with pytest.raises(ModelError, match=r"^limb\[2\] \(LC\)\.mirror_of: 'LB' is itself a mirror"):
        pkmerror.loads_model(text)
    with pytest.raises(ModelError, match=r"^limb\[1\] \(LB\)\.mirror_of: unknown limb 'LB'"):
        pkmerror.loads_model(head + '[[limb]]\nname = "LB"\nmirror_of = "LB"\n')


def test_no_limbs(fivebar_text):
    head = fivebar_text.split("[[limb]]")[0]
    with pytest.raises(ModelError, match=r"^model: missing required field 'limb'"):
        pkmerror.loads_model(head)
    with pytest.raises(ModelError, match=r"^limb: at least one \[\[limb\]\] is required"):
        pkmerror.loads_model("limb = []\n" + head)


def test_unknown_builtin_model():
    with pytest.raises(ModelError, match=r"^no built-in model 'pkmt9' \(built-in: .*pkmt5"):
        pkmerror.load_model("pkmt9")


def test_missing_file(tmp_path):
    p = tmp_path / "absent.toml"
    with pytest.raises(ModelError, match=r"^model file '.*absent\.toml' not found"):
        pkmerror.load_model(p)
    with pytest.raises(ModelError, match=r"absent\.toml' not found"):
        pkmerror.load_model(str(p))


def test_invalid_toml(tmp_path, fivebar_text):
    bad = fivebar_text.replace("[parameters]", "[parameters", 1)
    with pytest.raises(ModelError, match=r"^invalid TOML: "):
        pkmerror.loads_model(bad)
    p = tmp_path / "broken.toml"
    p.write_text(bad)
    with pytest.raises(ModelError, match=r"broken\.toml: invalid TOML: .*line 9"):
        pkmerror.load_model(p)


def test_bad_error_set(fivebar_text):
    with pytest.raises(ModelError, match="error_set must be 'named' or 'complete', got 'all'"):
        pkmerror.loads_model(fivebar_text, error_set="all")


def test_fingerprint_names_the_machine_not_the_object():
    a, b = pkmerror.load_model("fivebar"), pkmerror.load_model("fivebar")
    assert a is not b and a.fingerprint == b.fingerprint
    p = next(k for k, v in a.parameters.items() if isinstance(v, float) and v > 0)
    c = a.with_parameters(**{p: a.parameters[p] * 1.01})
    assert c.fingerprint != a.fingerprint
    diff = [k for k in a.geometry() if a.geometry()[k] != c.geometry().get(k)]
    assert diff and all(k.startswith("element ") for k in diff)
    # tolerances are not geometry
    assert a.with_error_set("complete").fingerprint != a.fingerprint
