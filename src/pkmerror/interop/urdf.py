"""URDF import and export in the extended-URDF convention of closed-loop machines.

The convention is that of Gepetto's example-parallel-robots (arXiv 2504.04767), read by
Pinocchio and toolbox-parallel-robots: a URDF of a spanning tree of the mechanism, cut at
pairs of joints or frames named ``closedloopN_A`` / ``closedloopN_B``, and a YAML sidecar
(``robot.yaml``) with ``closed_loop`` (the pairs), ``type`` (``6d`` or ``3d`` per loop),
``name_mot`` (the actuated joints) and optional ``joint_name`` / ``joint_type``
substitutions (``SPHERICAL``, ``UJOINT_XY``..., ``FIXED``). At q = 0 the loops are open.

- :func:`urdf_to_toml` / :func:`import_urdf`: the URDF + YAML as a pkmerror model file
  (TOML, mm and rad, comments naming the URDF joints) and the loaded model.
- :func:`export_urdf`: a model (nominal, or with identified errors folded into the
  placements) as URDF + YAML, which :func:`import_urdf` reads back to the same machine.

Units: the URDF is in metres and radians; the model in mm and rad (docs/import.md).
"""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pkmerror.core import screw
from pkmerror.errors import InputError, ModelError

__all__ = ["import_urdf", "urdf_to_toml", "export_urdf", "read_urdf", "read_loops",
           "parse_workspace"]

MM = 1000.0                    # mm per URDF metre
_MOVING = {"revolute": "R", "continuous": "R", "prismatic": "P", "fixed": "fixed"}
_AX = {"X": "x", "Y": "y", "Z": "z"}
_EYE = np.eye(3)


# --------------------------------------------------------------------------- URDF reading
@dataclass
class UJoint:
    """One URDF joint, in mm and rad: ``T_child = T_parent · origin · M(q)``."""
    name: str
    kind: str                      # "R", "P" or "fixed"
    urdf_type: str
    parent: str
    child: str
    xyz: np.ndarray                # (3,) mm
    rpy: np.ndarray                # (3,) rad, R = Rz(yaw) Ry(pitch) Rx(roll)
    axis: np.ndarray               # (3,) unit (zero for fixed)
    limit: tuple | None = None     # (lower, upper) mm or rad, when the URDF gives a stroke

    @property
    def origin(self) -> np.ndarray:
        return screw.make_transform(rpy_matrix(self.rpy), self.xyz)


@dataclass
class Urdf:
    name: str
    root: str
    joints: dict                   # name -> UJoint, in file order
    links: dict                    # name -> True when the link is massless
    notes: list = field(default_factory=list)

    def parent_joint(self, link: str):
        return next((j for j in self.joints.values() if j.child == link), None)

    def children(self, link: str) -> list:
        return [j for j in self.joints.values() if j.parent == link]


def rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll, pitch, yaw: R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    return screw.rotz(y) @ screw.roty(p) @ screw.rotx(r)


def matrix_rpy(R: np.ndarray) -> np.ndarray:
    """The URDF rpy of a rotation matrix (inverse of :func:`rpy_matrix`)."""
    p = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:          # pitch +-90 deg: put it all in yaw
        return np.array([0.0, p, math.atan2(-R[0, 1], R[1, 1])])
    return np.array([math.atan2(R[2, 1], R[2, 2]), p, math.atan2(R[1, 0], R[0, 0])])


def _floats(text: str | None, n: int, where: str, default) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        v = np.array([float(t) for t in text.split()], dtype=float)
    except ValueError:
        raise InputError(f"{where}: expected {n} numbers, got {text!r}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: expected {n} finite numbers, got {text!r}")
    return v


def _xml_root(path: Path):
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"URDF {str(path)!r}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"URDF {str(path)!r} is not a text (XML) file") from None
    # xml.etree expands internal entities: refuse DTDs outright (no defusedxml here)
    if re.search(r"<!\s*(DOCTYPE|ENTITY)", text, re.IGNORECASE):
        raise InputError(f"URDF {str(path)!r}: DOCTYPE/ENTITY declarations are refused")
    try:
        try:                       # defusedxml when installed; the DTD refusal above else
            from defusedxml.ElementTree import fromstring
        except ImportError:
            fromstring = ET.fromstring
        root = fromstring(text)
    except ET.ParseError as exc:
        raise InputError(f"URDF {str(path)!r}: not well-formed XML ({exc})") from None
    if root.tag != "robot":
        raise InputError(f"URDF {str(path)!r}: the root element is <{root.tag}>, not <robot>")
    return root


def _read_joint(j) -> UJoint:
    name = j.get("name")
    where = f"joint {name!r}"
    if not name:
        raise InputError("URDF: a <joint> has no name")
    jt = j.get("type", "")
    if jt == "floating":
        raise InputError(f"{where}: a floating base (type 'floating') is not a machine "
                         f"fixed to the ground; give the URDF with its base fixed")
    if jt not in _MOVING:
        raise InputError(f"{where}: joint type {jt!r} is not supported (revolute, "
                         f"continuous, prismatic, fixed)")
    if j.find("mimic") is not None:
        raise InputError(f"{where}: mimic joints are not supported (a mimic couples two "
                         f"joints; write the coupling as a loop)")
    par, chi = j.find("parent"), j.find("child")
    if par is None or chi is None or not par.get("link") or not chi.get("link"):
        raise InputError(f"{where}: needs <parent link=...> and <child link=...>")
    org = j.find("origin")
    xyz = _floats(None if org is None else org.get("xyz"), 3, f"{where}.origin.xyz", [0, 0, 0])
    rpy = _floats(None if org is None else org.get("rpy"), 3, f"{where}.origin.rpy", [0, 0, 0])
    kind = _MOVING[jt]
    ax = j.find("axis")
    axis = _floats(None if ax is None else ax.get("xyz"), 3, f"{where}.axis", [1, 0, 0])
    if kind == "fixed":
        axis = np.zeros(3)                        # "0 0 0" or anything: not read
    elif np.linalg.norm(axis) < 1e-12:
        raise InputError(f"{where}.axis: a {jt} joint needs a non-zero axis")
    else:
        axis = axis / np.linalg.norm(axis)
    scale = MM if kind == "P" else 1.0
    lim, limit = j.find("limit"), None
    # a <limit> with only effort and velocity is not a stroke
    if lim is not None and lim.get("lower") is not None and lim.get("upper") is not None \
            and jt != "continuous":
        lo, hi = (float(lim.get(k)) * scale for k in ("lower", "upper"))
        limit = (lo, hi) if hi > lo else None
    return UJoint(name, kind, jt, par.get("link"), chi.get("link"), xyz * MM, rpy, axis, limit)


def read_urdf(path) -> Urdf:
    """The URDF's tree: joints in mm and rad, links, the root link, notes of what is not
    read (meshes, inertias). Refuses floating bases, mimic joints, unsupported types."""
    root = _xml_root(Path(path))
    links, n_geom, n_inertial = {}, 0, 0
    for link in root.findall("link"):
        inertial = link.find("inertial")
        mass = None if inertial is None else inertial.find("mass")
        mval = float(mass.get("value", 0)) if mass is not None else 0.0
        links[link.get("name")] = mval == 0.0
        n_geom += len(link.findall("visual")) + len(link.findall("collision"))
        n_inertial += inertial is not None
    joints = {}
    for j in root.findall("joint"):
        uj = _read_joint(j)
        if uj.name in joints:
            raise InputError(f"joint {uj.name!r}: defined twice")
        for side in (uj.parent, uj.child):
            if side not in links:
                raise InputError(f"joint {uj.name!r}: link {side!r} is not defined")
        joints[uj.name] = uj
    children = [j.child for j in joints.values()]
    for c in set(children):
        if children.count(c) > 1:
            raise InputError(f"link {c!r} is the child of two joints: a URDF is a tree "
                             f"(cut the loop and name the cut in the YAML)")
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise InputError(f"URDF: expected one root link, found {len(roots)} "
                         f"({', '.join(roots[:5])})")
    u = Urdf(root.get("name") or Path(path).stem, roots[0], joints, links)
    if n_geom or n_inertial:
        u.notes.append(f"{n_geom} visual/collision geometries and {n_inertial} inertias "
                       f"are ignored: the error model is geometric")
    return u


def read_loops(path) -> dict:
    """The YAML sidecar: closed_loop pairs, their types, name_mot, substitutions, and the
    optional ``pkmerror`` section that :func:`export_urdf` writes."""
    import yaml
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise InputError(f"loops {str(path)!r}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"loops {str(path)!r}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"loops {str(path)!r}: expected a mapping with closed_loop, "
                         f"type, name_mot")
    pairs = data.get("closed_loop") or []
    if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2
                                              and all(isinstance(s, str) for s in p)
                                              for p in pairs):
        raise InputError("loops: closed_loop must be a list of [frame_A, frame_B] pairs")
    types = data.get("type") or ["6d"] * len(pairs)
    if len(types) != len(pairs) or any(t not in ("6d", "3d", "6D", "3D") for t in types):
        raise InputError(f"loops: type must give '6d' or '3d' for each of the "
                         f"{len(pairs)} loops, got {types!r}")
    mot = data.get("name_mot")
    if not isinstance(mot, list) or not mot or not all(isinstance(s, str) for s in mot):
        raise InputError("loops: name_mot must list the actuated joints")
    jn, jt = data.get("joint_name") or [], data.get("joint_type") or []
    if len(jn) != len(jt):
        raise InputError(f"loops: joint_name ({len(jn)}) and joint_type ({len(jt)}) "
                         f"must have the same length")
    extra = data.get("pkmerror") or {}
    if not isinstance(extra, dict):
        raise InputError("loops: the pkmerror section must be a mapping")
    return {"pairs": [tuple(p) for p in pairs], "types": [t.lower() for t in types],
            "name_mot": list(mot), "subst": dict(zip(jn, jt)), "pkmerror": extra}


# --------------------------------------------------------------------------- the tree
@dataclass
class Item:
    """One model joint made of one URDF joint (or three, for a merged spherical joint)."""
    name: str
    urdf: list                     # the URDF joint names
    kind: str                      # "fixed", "R", "P", "S" or "U"
    parent: str                    # URDF links
    child: str
    xyz: np.ndarray                # placement, mm
    rpy: np.ndarray                # placement, rad (URDF rpy)
    axes: list                     # one (3,) unit vector per joint variable
    sub_links: list = field(default_factory=list)    # links after each sub-element but the last
    actuated: bool = False
    limit: tuple | None = None
    note: str = ""
    col: int = 0                   # first column in the joint vector

    @property
    def P(self) -> np.ndarray:
        return screw.make_transform(rpy_matrix(self.rpy), self.xyz)

    @property
    def nq(self) -> int:
        return 0 if self.kind == "fixed" else len(self.axes)


def _safe(name: str) -> str:
    """A model joint name: dots separate limbs and sub-elements, so they are replaced."""
    return re.sub(r"[.\s]", "_", name)


def _merge_spherical(u: Urdf, j1: UJoint, keep: set):
    """(j2, j3) when j1 starts three revolutes about X, Y, Z through one point with
    massless links in between (a spherical joint written out), else None."""
    chain = [j1]
    for _ in range(2):
        kids = u.children(chain[-1].child)
        if len(kids) != 1 or not u.links.get(chain[-1].child, False):
            return None
        j = kids[0]
        if j.kind != "R" or j.name in keep or np.any(np.abs(j.xyz) > 1e-9) \
                or np.any(np.abs(j.rpy) > 1e-12):
            return None
        chain.append(j)
    letters = []
    for j in chain:
        k = np.flatnonzero(np.abs(np.abs(j.axis) - 1) < 1e-12)
        if k.size != 1 or j.axis[k[0]] < 0:
            return None
        letters.append("xyz"[k[0]])
    return (chain[1], chain[2], letters) if len(set(letters)) == 3 else None


def build_items(u: Urdf, loops: dict) -> list:
    """The model joints in tree order (parents first), with the YAML's substitutions,
    written-out spherical joints merged and the actuators marked."""
    subst, mot = loops["subst"], loops["name_mot"]
    for name in list(subst) + mot:
        if name not in u.joints:
            raise InputError(f"loops: joint {name!r} (in "
                             f"{'name_mot' if name in mot else 'joint_name'}) is not a "
                             f"joint of the URDF")
    keep = set(mot) | {n for p in loops["pairs"] for n in p}
    items, done, todo = [], set(), [u.root]
    while todo:
        link = todo.pop(0)
        for j in u.children(link):
            if j.name in done:
                continue
            it = _item(u, j, subst, keep)
            items.append(it)
            done.update(it.urdf)
            todo.extend(it.sub_links + [it.child])
    for it in items:
        if it.urdf[0] in mot:
            if it.kind not in ("R", "P"):
                raise InputError(f"joint {it.urdf[0]!r}: an actuator (name_mot) must be a "
                                 f"revolute or prismatic joint, it is {it.kind}")
            it.actuated = True
    col = 0
    for it in items:
        it.col, col = col, col + it.nq
    return items


def _item(u: Urdf, j: UJoint, subst: dict, keep: set) -> Item:
    t = str(subst.get(j.name, "")).upper()
    it = Item(_safe(j.name), [j.name], j.kind, j.parent, j.child, j.xyz, j.rpy, [j.axis],
              limit=j.limit)
    if t == "SPHERICAL":
        it.kind, it.axes = "S", [_EYE[0], _EYE[1], _EYE[2]]
        it.note = "SPHERICAL in the YAML: three R about x, y, z"
    elif t.startswith("UJOINT_") and len(t) == 9 and set(t[7:]) <= set("XYZ"):
        it.kind, it.axes = "U", [_EYE["XYZ".index(c)] for c in t[7:]]
        it.note = f"{t} in the YAML: R about {_AX[t[7]]}, then about {_AX[t[8]]}"
    elif t == "FIXED":
        it.kind, it.axes, it.note = "fixed", [], "FIXED in the YAML: frozen at q = 0"
    elif t:
        raise InputError(f"loops: joint_type {t!r} of joint {j.name!r} is not supported "
                         f"(SPHERICAL, UJOINT_XY..., FIXED)")
    elif j.kind == "R" and j.name not in keep:
        merged = _merge_spherical(u, j, keep)
        if merged is not None:
            j2, j3, letters = merged
            it.kind, it.urdf = "S", [j.name, j2.name, j3.name]
            it.axes = [_EYE["xyz".index(c)] for c in letters]
            it.sub_links, it.child = [j.child, j2.child], j3.child
            it.note = (f"URDF joints {j.name}, {j2.name}, {j3.name}: three revolutes about "
                       f"{', '.join(letters)} through one point with massless links, a "
                       f"spherical joint")
    if it.kind == "fixed":
        it.axes = []
    return it


def _motion(kind: str, axis: np.ndarray, q: float) -> np.ndarray:
    T = np.eye(4)
    if kind == "P":
        T[:3, 3] = q * axis
    else:
        T[:3, :3] = screw.rot_axis(axis, q)
    return T


def tree_frames(u: Urdf, items: list, q: np.ndarray) -> dict:
    """Every link's frame (4, 4), base axes, mm, at joint values q (items' columns)."""
    T = {u.root: np.eye(4)}
    for it in items:
        F = T[it.parent] @ it.P
        kinds = ["P"] if it.kind == "P" else ["R"] * it.nq
        for k, (kind, ax) in enumerate(zip(kinds, it.axes if it.nq else [])):
            F = F @ _motion(kind, ax, q[it.col + k])
            if k < len(it.sub_links):
                T[it.sub_links[k]] = F
        T[it.child] = F
    return T


# --------------------------------------------------------------------------- assembly
def loop_links(u: Urdf, items: list, loops: dict) -> list:
    """The (link A, link B) of each loop: a loop name is a joint (its child frame) or a
    link (a fixed frame), in either order."""
    sub = {link: it for it in items for link in it.sub_links}
    out = []
    for n, (a, b) in enumerate(loops["pairs"], 1):
        pair = []
        for name in (a, b):
            link = u.joints[name].child if name in u.joints else name if name in u.links else None
            if link is None:
                raise InputError(f"loop {n} ({a}, {b}): frame {name!r} is not found (no joint "
                                 f"or link of the URDF has that name)")
            if link in sub:
                raise InputError(f"loop {n}: frame {name!r} lies inside the spherical joint "
                                 f"{sub[link].name!r}; name its last joint instead")
            pair.append(link)
        if pair[0] == pair[1]:
            raise InputError(f"loop {n} ({a}, {b}): both frames are on link {pair[0]!r}")
        out.append(tuple(pair))
    return out


def _loop_residual(u, items, q, pairs, types, scale):
    T = tree_frames(u, items, q)
    r = []
    for (la, lb), t in zip(pairs, types):
        r.append(T[la][:3, 3] - T[lb][:3, 3])
        if t == "6d":
            r.append(scale * screw.log_so3(T[la][:3, :3].T @ T[lb][:3, :3]))
    return np.concatenate(r) if r else np.zeros(0)


def assemble(u: Urdf, items: list, pairs: list, types: list, q0: np.ndarray,
             scale: float, tol: float = 1e-11) -> np.ndarray:
    """Joint values that close every loop, by minimum-norm Gauss-Newton steps from q0
    (the URDF's zero): the assembly branch nearest it. mm and rad."""
    q, h = np.array(q0, dtype=float), 1e-6
    r = _loop_residual(u, items, q, pairs, types, scale)
    for _ in range(200):
        if r.size == 0 or np.max(np.abs(r)) < tol:
            return q
        J = np.empty((r.size, q.size))
        for k in range(q.size):
            e = np.zeros(q.size)
            e[k] = h
            J[:, k] = (_loop_residual(u, items, q + e, pairs, types, scale)
                       - _loop_residual(u, items, q - e, pairs, types, scale)) / (2 * h)
        dq = np.linalg.lstsq(J, -r, rcond=1e-12)[0]
        for _ in range(30):                    # halve a step that does not reduce |r|
            r_new = _loop_residual(u, items, q + dq, pairs, types, scale)
            if np.linalg.norm(r_new) < np.linalg.norm(r):
                break
            dq = dq / 2
        else:
            break
        q, r = q + dq, r_new
    raise ModelError(f"URDF {u.name!r}: the loops do not close near q = 0 (residual "
                     f"{np.max(np.abs(r)):.3g} mm); the loop frames may not be meant to meet")


def freeze_coaxial(u: Urdf, items: list, loops: dict, q: np.ndarray) -> None:
    """Two coaxial revolutes at a 6d cut are one hinge: the B side is a redundant passive
    joint, frozen (made fixed) at its assembled value."""
    by_urdf = {it.urdf[-1]: it for it in items}
    T = tree_frames(u, items, q)
    for n, ((a, b), t) in enumerate(zip(loops["pairs"], loops["types"]), 1):
        ia, ib = by_urdf.get(a), by_urdf.get(b)
        if t != "6d" or ia is None or ib is None or ia.kind != "R" or ib.kind != "R" \
                or ib.actuated or ia.actuated:
            continue
        Fa, Fb = T[ia.child], T[ib.child]
        da, db = Fa[:3, :3] @ ia.axes[0], Fb[:3, :3] @ ib.axes[0]
        off = np.cross(Fb[:3, 3] - Fa[:3, 3], da)
        if np.linalg.norm(np.cross(da, db)) < 1e-9 and np.linalg.norm(off) < 1e-6:
            qb = q[ib.col]
            P = ib.P @ _motion("R", ib.axes[0], qb)
            ib.kind, ib.axes, ib.rpy = "fixed", [], matrix_rpy(P[:3, :3])
            ib.note = (f"coaxial with {ia.urdf[0]!r} at the cut of loop {n}: one hinge, this "
                       f"revolute is redundant and frozen at its assembled value "
                       f"{math.degrees(qb):.6g} deg")
    col = 0
    for it in items:
        it.col, col = col, col + it.nq


# --------------------------------------------------------------------------- limbs
@dataclass
class LimbPlan:
    items: list
    loops: list                    # loop indices (0-based)
    path: bool = False


def plan_limbs(u: Urdf, items: list, ee: str, pairs: list) -> tuple:
    """Split the tree into limbs: the path from the root to the EE link (closed on the EE),
    and one limb per group of branches that loops tie together. Returns (limbs, notes)."""
    item_of = {it.child: it for it in items}
    path, link = [], ee
    while link != u.root:
        path.append(item_of[link])
        link = item_of[link].parent
    if not path:
        raise InputError(f"--ee {ee!r} is the root link: the EE must move")
    on_path, comp, kinds = {id(it) for it in path}, {}, ["base"]
    for it in items:                          # parents first: a branch inherits its root
        if id(it) in on_path:
            comp[id(it)] = 0
        elif it.parent in (u.root, ee):
            comp[id(it)] = len(kinds)
            kinds.append("base" if it.parent == u.root else "ee")
        else:
            comp[id(it)] = comp[id(item_of[it.parent])]
    loc = lambda link: link if link in (u.root, ee) else comp[id(item_of[link])]
    group = list(range(len(kinds)))
    find = lambda c: c if group[c] == c else find(group[c])
    for la, lb in pairs:
        ca, cb = loc(la), loc(lb)
        if isinstance(ca, int) and isinstance(cb, int):
            group[find(ca)] = find(cb)
        elif not isinstance(ca, int) and not isinstance(cb, int):
            raise InputError(f"a loop joins links {la!r} and {lb!r}, both on the base or the EE")
    loops_of = {}
    for n, (la, lb) in enumerate(pairs):
        c = next(c for c in (loc(la), loc(lb)) if isinstance(c, int))
        loops_of.setdefault(find(c), []).append(n)
    plans, notes = {find(0): LimbPlan([], [], True)}, []
    for g in sorted(set(find(c) for c in range(len(kinds))), key=lambda g: (g != find(0), g)):
        members = [c for c in range(len(kinds)) if find(c) == g]
        its = [it for it in items if comp[id(it)] in members]
        if g != find(0) and g not in loops_of:
            moving = [it for it in its if it.kind != "fixed"]
            if moving:
                raise InputError(f"joint {moving[0].urdf[0]!r}: its branch is closed by no "
                                 f"loop, so its value is undetermined")
            notes.append(f"fixed frames closed by no loop are left out: "
                         f"{', '.join(it.urdf[0] for it in its)}")
            continue
        ends = {kinds[c] for c in members} | {"ee" if ee in pairs[n] else "base"
                                               for n in loops_of.get(g, []) if
                                               u.root in pairs[n] or ee in pairs[n]}
        target = g if g == find(0) or ends == {"base", "ee"} else find(0)
        plan = plans.setdefault(target, LimbPlan([], []))
        plan.items += its
        plan.loops += loops_of.get(g, [])
    order = {id(it): k for k, it in enumerate(items)}
    for p in plans.values():
        p.items.sort(key=lambda it: order[id(it)])
        p.loops.sort()
    return list(plans.values()), notes


# --------------------------------------------------------------------------- TOML writing
_MOTIONS = ("tx", "ty", "tz", "rx", "ry", "rz")
_MOTION_TEXT = {"tx": "translation along its x", "ty": "translation along its y",
                "tz": "translation along its z", "rx": "rotation about its x",
                "ry": "rotation about its y", "rz": "rotation about its z"}


def _num(x: float, snap: float = 1e-12) -> str:
    x = float(x)
    return "0.0" if abs(x) < snap else repr(x)


def _vec(v, snap: float = 1e-12) -> str:
    return "[" + ", ".join(_num(x, snap) for x in v) + "]"


def _str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _rot_items(rpy) -> str | None:
    """URDF rpy (R = Rz Ry Rx) as the format's ``rot``, composed left to right."""
    items = [f'["{a}", {_num(v)}]' for a, v in zip("zyx", rpy[::-1]) if abs(v) >= 1e-12]
    return "[" + ", ".join(items) + "]" if items else None


def _axis_text(a) -> str:
    for k, name in enumerate("xyz"):
        if abs(a[k] - 1) < 1e-15 and np.allclose(np.delete(a, k), 0, atol=0):
            return f'"{name}"'
    return _vec(a, 0)


def _error_lines(limb: str, it: Item, flags: dict) -> tuple:
    """The six placement errors of a model joint (errors table lines) and the names left
    out because they cannot be assembled."""
    src = ", ".join(it.urdf)
    lines, dropped = [], []
    for mo in _MOTIONS:
        name = f"{it.name}.{mo}"
        flag = flags.get(f"{limb}.{name}", "")
        if flag == "cannot assemble":
            dropped.append(name)
            continue
        kind = "length" if mo[0] == "t" else "angle"
        doc = f"URDF joint '{src}': placement error, {_MOTION_TEXT[mo]}"
        if flag:
            doc += f" ({flag})"
        lines.append(f'    {{ name = {_str(name)}, motion = "{mo}", kind = "{kind}", '
                     f'doc = {_str(doc)} }},')
    return lines, dropped


def _joint_lines(limb: str, it: Item, parent: str, q: np.ndarray, flags: dict, u: Urdf):
    src = ", ".join(it.urdf)
    uj = u.joints[it.urdf[0]]
    out = ["", "  [[limb.joint]]",
           f"  name = {_str(it.name)}   # URDF joint {src!r} ({uj.urdf_type}): "
           f"{it.parent} -> {it.child}",
           f'  type = "{it.kind}"', f"  parent = {_str(parent)}"]
    if np.any(np.abs(it.xyz) >= 1e-12):
        out.append(f"  origin = {_vec(it.xyz)}   # mm")
    rot = _rot_items(it.rpy)
    if rot:
        out.append(f"  rot = {rot}   # " + ("the URDF origin turned by the frozen value"
                                           if "frozen" in it.note else f"URDF rpy {_vec(it.rpy)}"))
    if it.kind in ("R", "P"):
        out.append(f"  axis = {_axis_text(it.axes[0])}")
    elif it.kind in ("S", "U"):
        letters = ["xyz"[int(np.argmax(np.abs(a)))] for a in it.axes]
        out.append("  axes_of_motion = [" + ", ".join(f'"{c}"' for c in letters) + "]")
    if it.actuated:
        out.append("  actuated = true")
    if it.nq:
        vals = q[it.col:it.col + it.nq]
        out.append(f"  init = {_num(vals[0], 1e-14) if it.nq == 1 else _vec(vals, 1e-14)}"
                   f"   # the assembly nearest the URDF's zero")
    doc = f"URDF joint '{src}'"
    if it.note:
        doc += f"; {it.note}"
    if it.limit is not None:
        lo, hi = it.limit if it.kind == "P" else np.degrees(it.limit)
        doc += (f"; URDF limit [{lo:.6g}, {hi:.6g}] {'mm' if it.kind == 'P' else 'deg'} "
                f"(a stroke)")
    out.append(f"  doc = {_str(doc)}")
    lines, dropped = _error_lines(limb, it, flags)
    if dropped:
        out.append(f"  # left out, they cannot be assembled (the loops cannot absorb them): "
                   f"{', '.join(dropped)}")
    out += ["  errors = ["] + lines + ["  ]"] if lines else []
    return out


_PRESET_NAMES = ("x", "y", "z", "alpha", "beta", "gamma")


def parse_workspace(spec) -> dict:
    """``"x=-50:50,y=380:520,alpha=-10:10"`` or a dict {name: (lo, hi)} as {name: (lo, hi,
    unit)}: lengths in mm; angles written as text are in deg (``10``, ``10deg``) unless
    they end in ``rad``; numbers in a dict are mm and rad (the model's units)."""
    if isinstance(spec, str):
        items = {}
        for part in [p for p in spec.split(",") if p.strip()]:
            if "=" not in part or ":" not in part:
                raise InputError(f"--workspace: {part.strip()!r}: write NAME=MIN:MAX")
            name, rng = (s.strip() for s in part.split("=", 1))
            items[name] = tuple(s.strip() for s in rng.split(":", 1))
        spec = items
    if not isinstance(spec, dict) or not spec:
        raise InputError("workspace: give the bounds of the task coordinates, e.g. "
                         "x=-50:50,y=380:520")
    out = {}
    for name, rng in spec.items():
        if name not in _PRESET_NAMES:
            raise InputError(f"workspace: {name!r} is not a task coordinate "
                             f"({', '.join(_PRESET_NAMES)})")
        angle = name in ("alpha", "beta", "gamma")
        try:
            lo, hi = (_bound(v, angle) for v in rng)
        except (TypeError, ValueError):
            raise InputError(f"workspace.{name}: bounds {rng!r} are not two numbers") from None
        if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
            raise InputError(f"workspace.{name}: need finite MIN <= MAX, got {rng!r}")
        out[name] = (lo, hi)
    return out


def _bound(v, angle: bool) -> float:
    """One bound in mm or rad."""
    if not isinstance(v, str):
        return float(v)
    t = v.strip().replace("*", "")
    if angle and t.endswith("rad"):
        return float(t[:-3])
    if angle:
        return math.radians(float(t[:-3] if t.endswith("deg") else t))
    return float(t[:-2] if t.endswith("mm") else t)


# --------------------------------------------------------------------------- import
@dataclass
class _Import:
    """Everything the writer needs: the tree, its assembly, the limbs and the task."""
    u: Urdf
    loops: dict
    items: list
    pairs: list
    q: np.ndarray
    frames: dict
    ee: str
    plans: list
    preset: str
    coords: list
    free: list
    workspace: dict
    home: list
    free_init: list
    R0: np.ndarray
    notes: list
    sources: tuple
    loop_init: dict = field(default_factory=dict)    # "L2.loop1_S" -> (3,) rad


def _resolve_ee(u: Urdf, ee: str | None) -> str:
    if not ee:
        raise InputError("--ee: name the end-effector link of the URDF")
    if ee in u.links:
        return ee
    if ee in u.joints:
        return u.joints[ee].child
    raise InputError(f"--ee {ee!r}: no link or joint of the URDF has that name")


def _initial(items: list, init: dict) -> np.ndarray:
    """The assembly's start: the URDF zero, or the values the pkmerror section records."""
    q = np.zeros(sum(it.nq for it in items))
    for it in items:
        for k, name in enumerate(it.urdf[:it.nq] if it.nq > 1 and len(it.urdf) > 1
                                 else it.urdf[:1] * it.nq):
            v = init.get(name)
            if isinstance(v, list):
                v = v[k]
            if v is not None:
                q[it.col + k] = float(v) * (MM if it.kind == "P" else 1.0)
    return q


def _prepare(urdf_path, loops, ee, task, workspace) -> _Import:
    u, lp = read_urdf(urdf_path), read_loops(loops)
    pk = lp["pkmerror"]
    ee = _resolve_ee(u, ee or pk.get("ee"))
    task = task or pk.get("task") or "xyz-rpy"
    from pkmerror.core.model import PRESETS
    if task not in PRESETS:
        raise InputError(f"--task: unknown preset {task!r} ({', '.join(PRESETS)})")
    ws = parse_workspace(workspace if workspace is not None else pk.get("workspace"))
    chain_names = [c.split()[1] for c in PRESETS[task][0]]
    coords = list(ws)                      # in the order the workspace names them
    free = [c for c in chain_names if c not in ws]
    if "free" in pk:
        free = [c for c in chain_names if c in pk["free"]]
    if len(lp["name_mot"]) != len(coords):
        raise InputError(f"actuator count: name_mot lists {len(lp['name_mot'])} actuated "
                         f"joints ({', '.join(lp['name_mot'])}) for {len(coords)} task "
                         f"coordinates ({', '.join(coords)}): they must be equal")
    items = build_items(u, lp)
    pairs = loop_links(u, items, lp)
    scale = max([np.linalg.norm(it.xyz) for it in items] + [1.0])
    q = _initial(items, pk.get("init") or {})
    # the points first, then the orientations: a large twist at a cut is then taken up by
    # the joints near it instead of moving the whole loop
    q = assemble(u, items, pairs, ["3d"] * len(pairs), q, scale)
    q = assemble(u, items, pairs, lp["types"], q, scale)
    by_item = {id(it): q[it.col:it.col + it.nq] for it in items}
    freeze_coaxial(u, items, lp, q)
    q = np.concatenate([by_item[id(it)] for it in items if it.nq] or [np.zeros(0)])
    q = assemble(u, items, pairs, lp["types"], q, scale)
    T = tree_frames(u, items, q)
    plans, notes = plan_limbs(u, items, ee, pairs)
    p_ee = T[ee][:3, 3]
    link_axes = pk.get("ee_axes") == "link"
    R0 = np.eye(3) if link_axes else T[ee][:3, :3]
    home_all = dict(zip(chain_names, list(p_ee) + [0.0, 0.0, 0.0]))
    home = list(pk["home"]) if link_axes else [home_all[c] for c in coords]
    free_init = list(pk["free_init"]) if link_axes else [home_all[c] for c in free]
    return _Import(u, lp, items, pairs, q, T, ee, plans, task, coords, free, ws, home,
                   free_init, R0, u.notes + notes, (Path(urdf_path).name, Path(loops).name))


HEADER = "# pkmerror import-urdf"


def _limb_lines(imp: _Import, k: int, plan: LimbPlan, flags: dict) -> list:
    """One [[limb]]: anchors, the URDF joints, 3d-loop spherical joints, closures."""
    u, ee, T = imp.u, imp.ee, imp.frames
    limb = f"L{k}"
    item_of = {it.child: it for it in plan.items}
    sub = {link: f"{it.name}.{i + 1}" for it in plan.items for i, link in enumerate(it.sub_links)}
    frame = lambda link: ("base_frame" if link == u.root else "ee_frame" if link == ee
                          else sub.get(link) or item_of[link].name)
    what = "the path from the base to the EE link" if plan.path else "a branch closed by loops"
    loops_txt = ", ".join(str(n + 1) for n in plan.loops) or "none"
    out = ["", "[[limb]]", f'name = "{limb}"',
           f"doc = {_str(f'{what} (URDF loops: {loops_txt})')}"]
    uses = {imp.pairs[n][s] for n in plan.loops for s in (0, 1)}
    if u.root in uses:
        out += ["", "  [[limb.joint]]", '  name = "base_frame"   # the URDF root link '
                f'{u.root!r}', '  parent = "base"']
    if plan.path or ee in uses or any(it.parent == ee for it in plan.items):
        rot = _rot_items(matrix_rpy(imp.R0))
        out += ["", "  [[limb.joint]]", f'  name = "ee_frame"   # the EE link {ee!r}, '
                f'in EE axes', '  parent = "ee"']
        if rot:
            out.append(f"  rot = {rot}   # the link's axes at home (EE axes = base axes there)")
    for it in plan.items:
        parent = ("base" if it.parent == u.root else "ee_frame" if it.parent == ee
                  else frame(it.parent))
        out += _joint_lines(limb, it, parent, imp.q, flags, u)
    closures = [(item_of[ee].name, "ee_frame")] if plan.path else []
    for n in plan.loops:
        la, lb = imp.pairs[n]
        a, b = imp.loops["pairs"][n]
        if imp.loops["types"][n] == "3d":
            R = T[lb][:3, :3].T @ T[la][:3, :3]
            out += ["", "  [[limb.joint]]", f'  name = "loop{n + 1}_S"   # loop {n + 1} is '
                    f'3d: the frames meet at a point, a spherical joint', '  type = "S"',
                    f"  parent = {_str(frame(lb))}"]
            rot = _rot_items(matrix_rpy(R))
            if rot:
                out.append(f"  rot = {rot}   # so that its angles are 0 at home")
            init = imp.loop_init.get(f"{limb}.loop{n + 1}_S")
            if init is not None:
                out.append(f"  init = {_vec(init, 1e-14)}")
            out.append(f"  doc = {_str(f'loop {n + 1} ({a}, {b}): 3d cut, a spherical joint')}")
            closures.append((frame(la), f"loop{n + 1}_S"))
        else:
            closures.append((frame(la), frame(lb)))
    for n, (a, b) in enumerate(closures):
        what = "the EE link on the EE frame" if plan.path and n == 0 else "a loop of the URDF"
        out += ["", "  [[limb.closure]]   # " + what, f"  a = {_str(a)}", f"  b = {_str(b)}"]
    return out


def _text(imp: _Import, flags: dict) -> str:
    u = imp.u
    limits = [f"#   {it.urdf[0]}: [{lo:.6g}, {hi:.6g}] {'mm' if it.kind == 'P' else 'deg'}"
              for it in imp.items if it.limit
              for lo, hi in [it.limit if it.kind == "P" else np.degrees(it.limit)]]
    n_loops = len(imp.pairs)
    cuts = ", ".join(f"{a}/{b} {t}" for (a, b), t in zip(imp.loops["pairs"], imp.loops["types"]))
    out = [f"{HEADER} {imp.sources[0]} --loops {imp.sources[1]} --ee {imp.ee} "
           f"--task {imp.preset}",
           f"# URDF robot {u.name!r}: {len(imp.u.joints)} URDF joints, {n_loops} "
           f"loop{'' if n_loops == 1 else 's'} "
           f"({cuts}).",
           "# Units: mm and rad (the URDF's metres times 1000). Each joint's placement is its",
           "# URDF <origin>: rpy = Rz(yaw) Ry(pitch) Rx(roll), written as rot [z, y, x].",
           "# Errors: the complete set, six per joint placement, each naming its URDF joint.",
           f"# Actuators (name_mot): {', '.join(imp.loops['name_mot'])}."]
    out += [f"# Note: {n}." for n in imp.notes]
    if limits:
        out += ["# Strokes (URDF <limit lower upper>), written in [limits]:"] + limits
    out += ["", "[machine]", f"name = {_str(_safe(u.name))}",
            f"title = {_str(f'{u.name} (imported from {imp.sources[0]} + {imp.sources[1]})')}",
            "", "[task]", f'preset = "{imp.preset}"',
            "coordinates = [" + ", ".join(f'"{c}"' for c in imp.coords) + "]",
            "free = [" + ", ".join(f'"{c}"' for c in imp.free) + "]"]
    if imp.free:
        out.append(f"free_init = {_vec(imp.free_init, 1e-12)}")
    out += ["", "[workspace]"]
    for c in imp.coords:
        lo, hi = imp.workspace[c]
        if c in ("alpha", "beta", "gamma"):
            out.append(f'{c} = ["{math.degrees(lo):.12g}*deg", "{math.degrees(hi):.12g}*deg"]')
        else:
            out.append(f"{c} = [{_num(lo)}, {_num(hi)}]")
    out.append(f"home = {_vec(imp.home, 1e-12)}   # the assembly nearest the URDF's zero")
    out += _limit_lines(imp)
    for k, plan in enumerate(imp.plans, 1):
        out += _limb_lines(imp, k, plan, flags)
    return "\n".join(out) + "\n"


def _limit_lines(imp: _Import) -> list:
    """``[limits]`` of the URDF strokes (``<limit lower upper>`` on a revolute or prismatic
    joint): mm for P, deg for R, keyed by the model joint (``L1.mot1``; ``L1.s.2`` for the
    second revolute of a written-out spherical joint). A limit of a URDF joint that the
    YAML turns into a S or U joint, or that the import freezes, has no joint to bound."""
    lines = []
    for k, plan in enumerate(imp.plans, 1):
        for it in plan.items:
            if it.kind == "fixed":
                continue
            for i, name in enumerate(it.urdf if it.nq == len(it.urdf) else []):
                lim = imp.u.joints[name].limit
                if lim is None:
                    continue
                key = f"L{k}.{it.name}" + (f".{i + 1}" if it.nq > 1 else "")
                lo, hi = lim if it.kind == "P" else np.degrees(lim)
                unit = "mm" if it.kind == "P" else "deg"
                lines.append(f"{_str(key)} = [{_num(lo, 0)}, {_num(hi, 0)}]   # URDF <limit> "
                             f"of {name!r}, {unit}")
    return ["", "[limits]   # the URDF strokes: mm (prismatic), deg (revolute)"] + lines \
        if lines else []


def _flags(text: str, n_poses: int = 8, seed: int = 0) -> dict:
    """Per error name: "cannot assemble" (a consistency condition: no joint motion
    absorbs it) or "no first-order effect at the sampled poses", from the EMJM at home and
    at random poses of W."""
    from pkmerror.core.errormodel import emjm_full
    from pkmerror.errors import PkmError
    from pkmerror.core.model import loads_model
    m = loads_model(text, check=False)
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    X = np.vstack([m.home, lo + rng.random((n_poses - 1, lo.size)) * (hi - lo)])
    try:
        res = emjm_full(m, X, on_singular="flag")
    except PkmError:
        res = emjm_full(m, m.home[None], on_singular="flag")
    flags = {}
    if res.consistency is not None and res.consistency.size:
        c = np.nanmax(np.abs(res.consistency), axis=(0, 1))
        bad = c > max(1e-8 * np.nanmax(c), 1e-12)
        flags.update({n: "cannot assemble" for n, b in zip(m.error_names, bad) if b})
    # limbs that close on the EE together: J_x dX = J_g dg must hold exactly, not in least
    # squares (a planar machine welded by 6d closures cannot follow an out-of-plane error)
    gap = np.abs(res.Jg - res.Jx @ np.nan_to_num(res.J))
    gap = np.nanmax(gap, axis=(0, 1))
    top_g = np.nanmax(np.abs(res.Jg))
    flags.update({n: "cannot assemble" for n, v in zip(m.error_names, gap)
                  if v > 1e-8 * max(top_g, 1e-300)})
    col = np.nanmax(np.abs(res.J), axis=(0, 1))
    ok = [k for k, n in enumerate(m.error_names) if n not in flags]
    top = np.max(col[ok], initial=0.0)
    for k in ok:
        if col[k] <= 1e-9 * max(top, 1.0):
            flags[m.error_names[k]] = "no first-order effect at the sampled poses"
    return flags


def _home_inside(imp: _Import) -> None:
    """When the assembled home lies outside the workspace box, move it to the box's
    centre by pkmerror's continuation from the assembly (the same branch)."""
    from scipy.spatial.transform import Rotation
    from pkmerror.core.model import PRESETS, loads_model
    lo = np.array([imp.workspace[c][0] for c in imp.coords])
    hi = np.array([imp.workspace[c][1] for c in imp.coords])
    home = np.array(imp.home, dtype=float)
    if np.all((home >= lo) & (home <= hi)):
        return
    centre = (lo + hi) / 2
    wide = dict(imp.workspace)
    wide.update({c: (min(lo[k], home[k]), max(hi[k], home[k])) for k, c in enumerate(imp.coords)})
    m = loads_model(_text(_replace_ws(imp, wide), {}), check=False)
    sol = _continue_to(m, centre)
    for el in m.elements:
        if el.kind == "fixed":
            continue
        limb, name = el.name.split(".", 1)
        base, _, sub = name.partition(".")
        it = next((it for it in imp.items if it.name == base), None)
        if it is not None:
            imp.q[it.col + (int(sub) - 1 if sub else 0)] = sol.q[0, el.joint]
        elif base.startswith("loop"):
            imp.loop_init.setdefault(f"{limb}.{base}", np.zeros(3))[int(sub) - 1] = \
                sol.q[0, el.joint]
    T = sol.T_ee[0]
    chain = [c.split()[1] for c in PRESETS[imp.preset][0]]
    order = "".join(c.split()[0][1].upper() for c in PRESETS[imp.preset][0][3:])
    angles = dict(zip(chain[3:], Rotation.from_matrix(T[:3, :3]).as_euler(order)))
    values = dict(zip(chain[:3], T[:3, 3])) | angles
    imp.home = list(centre)
    imp.free_init = [float(values[c]) for c in imp.free]
    imp.notes.append("the assembly nearest the URDF's zero lies outside the workspace; "
                     "home is the box's centre, reached from it by continuation")


def _replace_ws(imp: _Import, ws: dict) -> _Import:
    from dataclasses import replace
    return replace(imp, workspace=ws)


def _continue_to(m, X):
    """All joint values at one pose, by continuation from home (reference route)."""
    from pkmerror.core import kinematics as kin
    return kin.solve_ik(m, np.atleast_2d(X), check=False, route="reference")


def urdf_to_toml(urdf_path, loops, ee: str | None = None, task: str | None = None,
                 workspace=None) -> str:
    """The model file (TOML text) of an extended URDF and its YAML loop file.

    ``ee``: the end-effector link (or a joint, meaning its child link); ``task``: a task
    preset (``xyz-rpy`` default, ``xyz-ab``, ``xyz``); ``workspace``: the bounds of the
    task coordinates (:func:`parse_workspace`); preset coordinates it does not name are
    free coordinates. The YAML's optional ``pkmerror`` section (written by
    :func:`export_urdf`) supplies any of these not given.
    """
    from pkmerror.errors import SingularPoseError
    imp = _prepare(urdf_path, loops, ee, task, workspace)
    free = _locked_mobility(imp)          # at the assembly, before anything is solved on it
    if free:
        raise ModelError(f"URDF {imp.u.name!r}: with the {len(imp.loops['name_mot'])} "
                         f"actuators of name_mot locked, the EE link {imp.ee!r} can still "
                         f"move ({free}): the files describe a mechanism with more degrees "
                         f"of freedom than actuators, which the error model (locked "
                         f"actuators fix the EE) does not cover")
    _home_inside(imp)
    try:
        flags = _flags(_text(imp, {}))
    except SingularPoseError as exc:
        raise ModelError(f"URDF {imp.u.name!r}: the machine assembled nearest the URDF's zero "
                         f"is singular at home ({exc})") from None
    text = _text(imp, flags)
    _check_frames(imp, text)
    return text


def _locked_mobility(imp: _Import, h: float = 1e-6) -> str:
    """"" when the locked actuators fix the EE link at the home assembly (to first order),
    else the count: the passive joint motions the loops leave (null space of the loops'
    Jacobian in the passive joints) and how many independent EE motions they make. An EE
    motion rate below 1e-4 mm (or rad x the machine's size) per rad is none: the central
    differences' rounding is about 1e-7 there."""
    u, items, q = imp.u, imp.items, imp.q
    scale = max([np.linalg.norm(it.xyz) for it in items] + [1.0])
    res = lambda v: _loop_residual(u, items, v, imp.pairs, imp.loops["types"], scale)
    act = {it.col for it in items if it.actuated}
    pas = [c for c in range(q.size) if c not in act]
    cols = []
    for c in pas:
        e = np.zeros(q.size)
        e[c] = h
        cols.append((res(q + e) - res(q - e)) / (2 * h))
    if not cols:
        return ""
    _, sv, vt = np.linalg.svd(np.array(cols).T)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    null = vt[rank:]
    if not len(null):
        return ""
    ee = []
    for v in null:
        dq = np.zeros(q.size)
        dq[pas] = h * v
        Ta, Tb = (tree_frames(u, items, q + s * dq)[imp.ee] for s in (1, -1))
        w = screw.log_so3(Ta[:3, :3] @ Tb[:3, :3].T) * scale
        ee.append(np.concatenate([Ta[:3, 3] - Tb[:3, 3], w]) / (2 * h))
    s_ee = np.linalg.svd(np.array(ee), compute_uv=False)
    moving = int(np.sum(s_ee > 1e-4))
    if moving == 0:
        return ""
    return (f"the loops leave {len(null)} passive joint motion(s), {moving} of them moving "
            f"the EE link, the others idle")


def _check_frames(imp: _Import, text: str, tol: float = 1e-6) -> None:
    """The written model, assembled at its home, must put every URDF link where the URDF's
    own tree puts it at the same joint values (mm): the translation is checked before a
    file is written."""
    from pkmerror.core import kinematics as kin
    from pkmerror.core.model import loads_model
    m = loads_model(text)
    T_ee, q, _ = kin.home_solution(m)
    frames = kin.element_frames(m, T_ee, q)
    qt = np.zeros_like(imp.q)
    where = {}
    for e, el in enumerate(m.elements):
        base, _, sub = el.name.split(".", 1)[1].partition(".")
        where.setdefault(base, []).append(e)
        it = next((it for it in imp.items if it.name == base), None)
        if it is not None and el.kind != "fixed":
            qt[it.col + (int(sub) - 1 if sub else 0)] = q[0, el.joint]
    T = tree_frames(imp.u, imp.items, qt)
    worst, at = 0.0, None
    for it in imp.items:
        for e in where.get(it.name, [])[-1:]:     # the joint's last element: its child link
            d = float(np.max(np.abs(frames[e][0] - T[it.child])))
            if d > worst:
                worst, at = d, it.urdf[0]
    if worst > tol * max(1.0, max(np.linalg.norm(it.xyz) for it in imp.items)):
        raise ModelError(f"URDF {imp.u.name!r}: the model written does not reproduce the URDF's "
                         f"frames (off by {worst:.3g} at joint {at!r}); nothing written")


def import_urdf(urdf_path, loops, ee: str | None = None, task: str | None = None,
                workspace=None):
    """The :class:`~pkmerror.core.model.Model` of an extended URDF + YAML (see
    :func:`urdf_to_toml`; docs/import.md). Lengths mm, angles rad."""
    from pkmerror.core.model import loads_model
    return loads_model(urdf_to_toml(urdf_path, loops, ee, task, workspace))


# --------------------------------------------------------------------------- export
def _error_motion(motion: int, value: float) -> np.ndarray:
    T = np.eye(4)
    if motion < 3:
        T[motion, 3] = value
    else:
        T[:3, :3] = screw.rot_axis(_EYE[motion - 3], value)
    return T


def _placements(m, g: np.ndarray) -> list:
    """Every element's placement with its errors folded in: P · E(g), mm."""
    out = []
    for el in m.elements:
        P = el.placement.copy()
        for s in el.slots:
            P = P @ _error_motion(s.motion, s.sign * g[s.error])
        out.append(P)
    return out


def _chain(m, e: int, P: list):
    """(root, transform from the root to element e's frame at zero joints, all fixed?)."""
    from pkmerror.core.model import BASE, EE
    T, fixed = np.eye(4), True
    while e not in (BASE, EE):
        T = P[e] @ T
        fixed &= m.elements[e].kind == "fixed"
        e = m.elements[e].parent
    return ("base" if e == BASE else "ee"), T, fixed


def _tree_closure(m, P: list):
    """The closure that becomes the URDF tree's link to the EE: a base-rooted frame on a
    fixed frame of the EE. Returns (a, inverse of b's transform from the EE)."""
    for limb in m.limbs:
        for a, b in limb.closures:
            for x, y in ((a, b), (b, a)):
                rx, _, _ = _chain(m, x, P)
                ry, Ty, fy = _chain(m, y, P)
                if rx == "base" and ry == "ee" and fy:
                    return x, screw.inv_transform(Ty), (a, b)
    raise ModelError(f"model {m.name!r}: no closure ties a base chain to a fixed frame of "
                     f"the EE; it cannot be written as a URDF tree")


def _xyz_rpy(T: np.ndarray) -> str:
    xyz = " ".join(repr(float(v) / MM) for v in T[:3, 3])
    rpy = " ".join(repr(float(v)) for v in matrix_rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _error_values(m, errors) -> np.ndarray:
    if errors is None:
        return np.zeros(m.n_errors)
    if hasattr(errors, "errors") and hasattr(errors, "model"):      # a Calibration
        errors = errors.errors
    return m.error_vector(errors)


def _link(m, e: int) -> str:
    from pkmerror.core.model import BASE, EE
    return "base" if e == BASE else "ee" if e == EE else "link_" + _safe(m.elements[e].name)


def urdf_texts(m, errors=None) -> tuple:
    """(URDF text, YAML text) of a model: one URDF joint per element (placement with the
    errors folded in), the EE link hung on one closure, every other closure a 6d loop cut
    at fixed frames closedloopN_A / closedloopN_B."""
    import yaml
    from pkmerror.core import kinematics as kin
    g = _error_values(m, errors)
    P = _placements(m, g)
    tree_a, T_ee_link, used = _tree_closure(m, P)
    lines = [f'<robot name="{_safe(m.name)}">', "  <!-- written by pkmerror export-urdf: "
             "metres and radians; the loops are listed in robot.yaml -->",
             '  <link name="base"/>', '  <link name="ee"/>']
    lines += [f'  <link name="{_link(m, e)}"/>' for e in range(len(m.elements))]
    lines += ['  <joint name="ee_link" type="fixed">', f"    {_xyz_rpy(T_ee_link)}",
              f'    <parent link="{_link(m, tree_a)}"/>', '    <child link="ee"/>',
              "  </joint>"]
    kinds = {"R": "revolute", "P": "prismatic", "fixed": "fixed"}
    for e, el in enumerate(m.elements):
        lines += [f'  <joint name="{_safe(el.name)}" type="{kinds[el.kind]}">',
                  f"    {_xyz_rpy(P[e])}", f'    <parent link="{_link(m, el.parent)}"/>',
                  f'    <child link="{_link(m, e)}"/>']
        if el.kind != "fixed":
            lines += [f'    <axis xyz="{" ".join(repr(float(v)) for v in el.axis)}"/>',
                      f"    {_limit_tag(m, el)}"]
        lines.append("  </joint>")
    pairs, n = [], 0
    for limb in m.limbs:
        for a, b in limb.closures:
            if (a, b) == used:
                used = None                   # the EE link hangs on it: not a loop
                continue
            n += 1
            pair = []
            for side, e in (("A", a), ("B", b)):
                name = f"closedloop{n}_{side}"
                lines += [f'  <link name="{name}_frame"/>',
                          f'  <joint name="{name}" type="fixed">',
                          f'    <parent link="{_link(m, e)}"/>',
                          f'    <child link="{name}_frame"/>', "  </joint>"]
                pair.append(name)
            pairs.append(pair)
    lines.append("</robot>")
    q_home = kin.home_configuration(m)
    init = {_safe(el.name): float(q_home[el.joint]) / (MM if el.kind == "P" else 1.0)
            for el in m.elements if el.kind != "fixed"}
    preset = _preset_of(m)
    section = {"ee": "ee", "workspace": {c: [float(lo), float(hi)] for c, lo, hi in
                                         zip(m.task_names, m.workspace_lower,
                                             m.workspace_upper)}, "init": init}
    if preset:                  # the task, exactly: EE axes = the EE link's, same home
        section.update(task=preset, ee_axes="link", free=list(m.free_names),
                       home=[float(v) for v in m.home],
                       free_init=[float(v) for v in q_home[m.n_joints:]])
    data = {"closed_loop": pairs, "type": ["6d"] * len(pairs),
            "name_mot": [_safe(m.elements[e].name) for e in _actuator_elements(m)],
            "pkmerror": section}
    head = (f"# written by pkmerror export-urdf from model {m.name!r}"
            f"{' with identified errors folded in' if np.any(g) else ' (nominal)'}; the "
            f"pkmerror section (mm, rad) is read by pkmerror import-urdf only\n")
    return "\n".join(lines) + "\n", head + yaml.safe_dump(data, sort_keys=False)


def _limit_tag(m, el) -> str:
    """The URDF ``<limit>`` of an element: its ``[limits]`` range as lower/upper (m or rad)
    when both ends are finite, else effort and velocity only (which is not a stroke)."""
    lo, hi = m.limits[el.joint]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return '<limit effort="1" velocity="1"/>'
    s = MM if el.kind == "P" else 1.0
    return f'<limit lower="{float(lo) / s!r}" upper="{float(hi) / s!r}" effort="1" velocity="1"/>'


def _preset_of(m) -> str | None:
    """The task preset whose pose is the model's (written out or named), else None."""
    from pkmerror.core.model import PRESETS
    used = set(m.task_names) | set(m.free_names)
    for name, (chain, _, _) in PRESETS.items():
        spec = tuple((_MOTIONS.index(c.split()[0]), c.split()[1]) for c in chain
                     if c.split()[1] in used)
        if spec == tuple(m.pose_spec):
            return name
    return None


def _actuator_elements(m) -> list:
    by_joint = {el.joint: e for e, el in enumerate(m.elements) if el.kind != "fixed"}
    return [by_joint[j] for j in m.actuated]


def export_urdf(m, out_dir, errors=None, force: bool = False) -> tuple:
    """Write ``robot.urdf`` and ``robot.yaml`` of model ``m`` into ``out_dir`` (nominal, or
    with ``errors`` — a dict, a vector or a :class:`~pkmerror.calibration.identification.Calibration` —
    folded into the placements). ``import_urdf(out/robot.urdf, out/robot.yaml)`` gives
    the same machine back. Returns the two paths."""
    from pkmerror.outputs import output_dir
    urdf, yml = urdf_texts(m, errors)
    out = Path(out_dir)
    with output_dir(out, force=force, command="export-urdf") as tmp:
        (tmp / "robot.urdf").write_text(urdf)
        (tmp / "robot.yaml").write_text(yml)
    return out / "robot.urdf", out / "robot.yaml"
