"""Frame invariance of the error model, and its independence of the solver's row weights.

Moving the base frame. The same physical machine is described in a base frame N moved by a
rigid transform G (the old base frame's pose in N). The model file is edited as a user
would: a fixed frame ``G`` becomes the first frame of every limb (every base-rooted joint
is re-parented on it), and G's elementary motions are prepended to the task pose, so that a
task coordinate X names the same physical pose in both descriptions. The errors are given
in their elements' own axes and so are physically the same errors.

The pose error (dp, dtheta) is a twist at O' in base axes, so in N it is the old one turned
by R_G: J_N = diag(R_G, R_G) J; as spatial twists at the base origin it is the adjoint
Ad(G). The norms |J_p,i| and |J_o,i| that the sensitivity indices are made of, and the
actuator values, do not change.

- ``pkmt5``: its limb 3 is written as the mirror of limb 2 in the base plane y = 0, and a
  mirror copies G too (as S G S). G is therefore a rotation about y and a translation in
  x-z, the transforms that keep that plane. The closed-form hooks of pkmt5 are written in
  the old base frame, so both descriptions here solve the task pose numerically.
- ``prs3``: every limb is written out, so G is a general rigid transform.

Length scale. ``machine.length_scale`` weights the rotation rows of the closure equations
against the translation rows. It changes the numerics, never the answer.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.core import kinematics as kin
from pkmerror.core import screw

MACHINES = Path(pe.__file__).with_name("machines")
HOOKS = re.compile(r'^hook = "[^"]*"\n', re.M)


def strip_hooks(text: str) -> str:
    text = HOOKS.sub("", text)
    return text.replace("[ik]\n", "")


def set_length_scale(text: str, L: float) -> str:
    text = re.sub(r"^length_scale = .*\n", "", text, flags=re.M)
    assert "length_scale" not in text
    return text.replace("[machine]\n", f"[machine]\nlength_scale = {L!r}\n", 1)


def moved_text(text: str, motions) -> str:
    """The model text in a base frame moved by G = product of elementary ``motions``
    [(tx|ty|tz|rx|ry|rz, value)], applied in order about the current axes."""
    t = np.zeros(3)
    rot = []
    for i, (mo, v) in enumerate(motions):
        # translations first, then rotations: then G = Trans(t) Rot, a frame's origin + rot
        assert (mo[0] == "t") == (i < 3), "give tx, ty, tz first"
        if mo[0] == "t":
            t["xyz".index(mo[1])] += v
        else:
            rot.append(f'["{mo[1]}", {v!r}]')
    block = ("  [[limb.joint]]\n  name = \"G\"\n  parent = \"base\"\n"
             f"  origin = [{float(t[0])!r}, {float(t[1])!r}, {float(t[2])!r}]\n  rot = [{', '.join(rot)}]\n\n")
    parts = text.split("\n[[limb]]\n")
    out = [parts[0]]
    for p in parts[1:]:
        p = p.replace('parent = "base"', 'parent = "G"')
        k = p.find("  [[limb.joint]]")
        if k >= 0:                               # a mirror limb has no joints of its own
            p = p[:k] + block + p[k:]
        out.append(p)
    text = "\n[[limb]]\n".join(out)
    prefix = ", ".join(f'"{mo} {v!r}"' for mo, v in motions)
    text, n = re.subn(r"^pose = \[", f"pose = [{prefix}, ", text, count=1, flags=re.M)
    assert n == 1
    return text


def transform_of(motions) -> np.ndarray:
    T = np.eye(4)
    for mo, v in motions:
        E = np.eye(4)
        if mo[0] == "t":
            E[:3, 3] = np.eye(3)["xyz".index(mo[1])] * v
        else:
            E[:3, :3] = screw.rot_axis(np.eye(3)["xyz".index(mo[1])], v)
        T = T @ E
    return T


def random_poses(model, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = model.workspace_lower, model.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


def col_rel(J, Jref):
    """Worst |J - Jref| per column relative to the column's largest |Jref| (non-zero cols)."""
    s = np.max(np.abs(Jref), axis=(0, 1))
    nz = s > 1e-9 * s.max()
    return float(np.max(np.max(np.abs(J - Jref), axis=(0, 1))[nz] / s[nz]))


CASES = {
    # name: (G as elementary motions, poses)
    "pkmt5": ([("tx", 350.0), ("ty", 0.0), ("tz", -120.0), ("ry", 0.6)], 10),
    "prs3": ([("tx", 150.0), ("ty", -420.0), ("tz", 75.0), ("rz", 2.2), ("ry", -0.7),
              ("rx", 0.45)], 12),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def pair(request):
    name = request.param
    motions, n = CASES[name]
    text = strip_hooks((MACHINES / f"{name}.toml").read_text())
    L = pe.load_model(name).length_scale          # same solver weights in both frames
    text = set_length_scale(text, L)
    old = pe.loads_model(text)
    new = pe.loads_model(moved_text(text, motions))
    assert old.task_hook is None and new.task_hook is None
    assert new.error_names == old.error_names
    X = random_poses(old, n, seed=17)
    return name, old, new, transform_of(motions), X


def test_moved_model_is_the_same_machine(pair):
    name, old, new, G, X = pair
    if name == "prs3":                           # a general rotation, not about one axis
        assert np.all(np.abs(G[:3, :3][~np.eye(3, dtype=bool)]) > 1e-2)
    Tn, To = kin.task_pose(new, X), kin.task_pose(old, X)
    np.testing.assert_allclose(Tn, G @ To, atol=1e-9)
    # the actuators see the same machine
    np.testing.assert_allclose(kin.inverse_kinematics(new, X), kin.inverse_kinematics(old, X),
                               rtol=0, atol=1e-8)


def test_emjm_transforms_by_the_rotation_and_the_adjoint(pair):
    name, old, new, G, X = pair
    R = G[:3, :3]
    Jo = em.emjm(old, X)
    Jn = em.emjm(new, X)
    D = np.zeros((6, 6))
    D[:3, :3] = D[3:, 3:] = R
    assert col_rel(Jn, D @ Jo) < 1e-8
    # nothing trivially equal: the base axes really moved
    assert col_rel(Jn, Jo) > 1e-2
    # as spatial twists at the base origin the pose errors transform by Ad(G)
    On = kin.task_pose(new, X)[:, :3, 3]
    Oo = kin.task_pose(old, X)[:, :3, 3]
    sp_o = screw.move_twist(np.swapaxes(Jo, -1, -2), Oo[:, None, :], np.zeros(3))
    sp_n = screw.move_twist(np.swapaxes(Jn, -1, -2), On[:, None, :], np.zeros(3))
    pred = np.einsum("ij,nkj->nki", screw.adjoint(G), sp_o)
    scale = np.max(np.abs(pred), axis=(0, 2))
    nz = scale > 1e-9 * scale.max()
    assert np.max(np.max(np.abs(sp_n - pred), axis=(0, 2))[nz] / scale[nz]) < 1e-8
    # the sensitivity-relevant norms are those of the old frame
    for rows in (slice(0, 3), slice(3, 6)):
        no, nn = (np.linalg.norm(J[:, rows, :], axis=1) for J in (Jo, Jn))
        np.testing.assert_allclose(nn, no, rtol=1e-8, atol=1e-9 * no.max())


def test_every_route_and_the_exact_model_are_frame_invariant(pair):
    name, old, new, G, X = pair
    X = X[:3]
    R = G[:3, :3]
    D = np.zeros((6, 6))
    D[:3, :3] = D[3:, 3:] = R
    for route in ("screw", "implicit"):
        assert col_rel(em.emjm(new, X, route=route), D @ em.emjm(old, X, route=route)) < 1e-8
    # the exact model with errors: the pose error itself rotates
    rng = np.random.default_rng(4)
    g = rng.uniform(-0.1, 0.1, old.n_errors) * np.array(
        [np.pi / 180 if k == "angle" else 1.0 for k in old.error_kinds])
    do, dn = kin.pose_error(old, X, g), kin.pose_error(new, X, g)
    np.testing.assert_allclose(dn, do @ D.T, rtol=0, atol=1e-9)
    # and the condition number of J_x (rows of physical wrenches at O') is a frame invariant
    _, co = em.emjm(old, X, return_cond=True)
    _, cn = em.emjm(new, X, return_cond=True)
    np.testing.assert_allclose(cn, co, rtol=1e-6)


# --------------------------------------------------------------------------- length scale
@pytest.mark.parametrize("name", ["pkmt5", "prs3"])
def test_emjm_does_not_depend_on_length_scale(name):
    text = (MACHINES / f"{name}.toml").read_text()
    ref = pe.load_model(name)
    X = random_poses(ref, 8, seed=23)
    ik = kin.solve_ik(ref, X)
    J = em.emjm(ref, X, ik=ik, route="screw")
    for L in (1.0, 30.0, 1e4):
        mL = pe.loads_model(set_length_scale(text, L))
        assert mL.length_scale == L != ref.length_scale
        # the same nominal configuration: only the row weights differ. The SVD route is
        # exact to rounding; the normal-equation routes lose digits on the small columns
        # when L is far from the machine's size (1.5e-7 on pkmt5's 0.005 columns at L = 1)
        assert col_rel(em.emjm(mL, X, ik=ik, route="screw"), J) < 1e-9, L
        for route in ("projector", "implicit"):
            assert col_rel(em.emjm(mL, X, ik=ik, route=route), J) < 1e-6, (L, route)
        # with its own IK (the solver weights its residuals by L too)
        assert col_rel(em.emjm(mL, X), J) < 1e-6, L
