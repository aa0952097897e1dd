"""Check an extended-URDF import against an independent solution of the same loops.

    python scripts/check_urdf_import.py ROBOT.urdf --loops ROBOT.yaml --ee LINK \
        --task xyz --workspace "y=0:5,z=-58:-52" [--poses 20]

1. ``pe.import_urdf`` reads the files (what ``pkmerror import-urdf`` does), and pkmerror's
   IK is solved at random poses of W.
2. Pinocchio reads the same URDF. (a) Placement check: the URDF joints are set to
   pkmerror's values; how far Pinocchio's loop frames are apart and its EE link from the
   pose asked. (b) Independent IK: from pkmerror's home assembly (the branch the import
   chose, set in Pinocchio's model), Pinocchio's kinematics and a Gauss-Newton solver
   written here follow a straight task path to each pose (continuation, minimum-norm
   steps, 20 steps), with the task coordinates as constraints (position; the orientation
   too when every angle is a task coordinate: R = Rx(alpha) Ry(beta) Rz(gamma) times the
   link's home orientation) and every loop of the YAML closed; the actuated joints
   (name_mot) are compared with pkmerror's IK at the same poses. (c) Branch check: the
   same solver closes the loops from q = 0 by itself and continues to pkmerror's home
   pose: is that pkmerror's home assembly (every URDF joint)?

Needs Pinocchio (``pip install pin``). Units: mm and rad. docs/import.md quotes its output.
"""
from __future__ import annotations

import argparse
import re

import numpy as np
import pinocchio as pin

import pkmerror as pe
from pkmerror.core import kinematics as kin
from pkmerror.interop import urdf as U

MM = 1000.0


def urdf_values(m, u, q):
    """{URDF joint: value (rad, m)} of joint vector q; a joint frozen by the import (a
    redundant revolute) at the value its frozen placement holds."""
    vals = {}
    for el in m.elements:
        names = re.match(r"URDF joint '([^']*)'", el.doc or "")
        if names is None:
            continue
        names = names.group(1).split(", ")
        if el.kind == "fixed":
            if "frozen" in el.doc:                  # P' = P Rot(axis, q): read q back
                j = u.joints[names[0]]
                R = j.origin[:3, :3].T @ el.placement[:3, :3]
                vals[j.name] = float(np.dot(pin.log3(R), j.axis))
            continue
        sub = el.name.rsplit(".", 1)[-1]
        k = int(sub) - 1 if sub.isdigit() and len(names) > 1 else 0
        vals[names[k]] = q[el.joint] / (MM if el.kind == "P" else 1.0)
    return vals


class PinLoops:
    """The loops of the YAML and the EE link in Pinocchio's model of the URDF."""

    def __init__(self, urdf, lp, ee_link):
        self.model = pin.buildModelFromUrdf(urdf)
        self.data = self.model.createData()
        self.pairs = [tuple(self.model.getFrameId(f) for f in p) for p in lp["pairs"]]
        self.types = lp["types"]
        self.ee = self.model.getFrameId(ee_link)
        self.scale = 100.0           # mm per rad in the residual: orientation rows count

    def frames(self, q):
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf

    def loops(self, q, points_only=False):
        oMf, r = self.frames(q), []
        for (a, b), t in zip(self.pairs, self.types):
            r.append(MM * (oMf[a].translation - oMf[b].translation))
            if t == "6d" and not points_only:
                r.append(self.scale * pin.log3(oMf[a].rotation.T @ oMf[b].rotation))
        return np.concatenate(r)

    def solve(self, q, residual, tol=1e-10, iters=100):
        """Minimum-norm Gauss-Newton on the tangent space from q (halving steps)."""
        nv, h = self.model.nv, 1e-7
        r = residual(q)
        for _ in range(iters):
            if np.max(np.abs(r)) < tol:
                return q, r
            J = np.empty((r.size, nv))
            for k in range(nv):
                e = np.zeros(nv)
                e[k] = h
                J[:, k] = (residual(pin.integrate(self.model, q, e))
                           - residual(pin.integrate(self.model, q, -e))) / (2 * h)
            dq = np.linalg.lstsq(J, -r, rcond=1e-12)[0]
            for _ in range(30):
                qn = pin.integrate(self.model, q, dq)
                rn = residual(qn)
                if np.linalg.norm(rn) < np.linalg.norm(r):
                    break
                dq = dq / 2
            else:
                return q, r
            q, r = qn, rn
        return q, r


def euler_xyz(a, b, g):
    """Rx(alpha) Ry(beta) Rz(gamma), rotations about the moving axes (the xyz-rpy preset)."""
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    Rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    Ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    Rz = np.array([[cg, -sg, 0], [sg, cg, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def own_assembly(pl):
    """Pinocchio's model with every loop of the YAML closed from q = 0 (points first, then
    orientations; minimum-norm steps): the assembly nearest the URDF's zero."""
    q0 = pin.neutral(pl.model)
    q0, _ = pl.solve(q0, lambda q: pl.loops(q, points_only=True))
    q0, r0 = pl.solve(q0, pl.loops)
    if np.max(np.abs(r0)) > 1e-8:
        raise SystemExit(f"Pinocchio side: the loops do not close near q = 0 ({r0.max():.3g})")
    return q0


def independent_ik(pl, m, X, q_home, steps=20):
    """Pinocchio configurations at task poses X (N, n_task), by continuation from the
    assembled home q_home (Pinocchio q) along straight task paths: home -> each pose. The
    task coordinates are the constraints: position, and R = Rx Ry Rz R_home when every
    angle is a task coordinate. Returns (list of q, worst residual)."""
    names = list(m.task_names)
    pos = [(names.index(c), "xyz".index(c)) for c in "xyz" if c in names]
    angles = [c for c in ("alpha", "beta", "gamma") if c in names]
    if angles and len(angles) != 3:
        raise SystemExit("a task with only some angles is not checked by this script")
    home = pl.frames(q_home)[pl.ee]
    p_home, R_home = MM * home.translation.copy(), home.rotation.copy()
    x_home = np.array([p_home["xyz".index(c)] if c in "xyz" else 0.0 for c in names])

    def residual(q, x):
        p = p_home.copy()
        for i, k in pos:
            p[k] = x[i]
        M = pl.frames(q)[pl.ee]
        r = [pl.loops(q), (MM * M.translation - p)[[k for _, k in pos]]]
        if angles:
            R = euler_xyz(*(x[names.index(c)] for c in angles)) @ R_home
            r.append(pl.scale * pin.log3(R.T @ M.rotation))
        return np.concatenate(r)

    out, worst = [], 0.0
    for x in X:
        q = q_home.copy()
        for s in np.linspace(0, 1, steps + 1)[1:]:
            xs = (1 - s) * x_home + s * x
            q, r = pl.solve(q, lambda qq: residual(qq, xs))
        out.append(q)
        worst = max(worst, float(np.max(np.abs(r))))
    return out, worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("urdf")
    ap.add_argument("--loops", required=True)
    ap.add_argument("--ee", required=True)
    ap.add_argument("--task", default="xyz-rpy")
    ap.add_argument("--workspace", required=True)
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    m = pe.import_urdf(a.urdf, a.loops, ee=a.ee, task=a.task, workspace=a.workspace)
    u, lp = U.read_urdf(a.urdf), U.read_loops(a.loops)
    rng = np.random.default_rng(a.seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    X = lo + rng.random((a.poses, lo.size)) * (hi - lo)
    sol = kin.solve_ik(m, X)
    ee_link = a.ee if a.ee in u.links else u.joints[a.ee].child
    pl = PinLoops(a.urdf, lp, ee_link)
    model = pl.model
    idx_q = lambda name: model.joints[model.getJointId(name)].idx_q
    gap_p, gap_r, gap_x = 0.0, 0.0, 0.0
    xyz = [(i, "xyz".index(c)) for i, c in enumerate(m.task_names) if c in "xyz"]
    for k in range(len(X)):                       # (a) pkmerror's values in Pinocchio
        qp = pin.neutral(model)
        for name, v in urdf_values(m, u, sol.q[k]).items():
            qp[idx_q(name)] = v
        oMf = pl.frames(qp)
        for (fa, fb), t in zip(pl.pairs, pl.types):
            gap_p = max(gap_p, MM * np.linalg.norm(oMf[fa].translation - oMf[fb].translation))
            if t == "6d":
                gap_r = max(gap_r, np.linalg.norm(pin.log3(oMf[fa].rotation.T @ oMf[fb].rotation)))
        p = MM * oMf[pl.ee].translation
        gap_x = max(gap_x, max(abs(p[j] - X[k][i]) for i, j in xyz))
    print(f"{m.name}: {len(m.limbs)} limbs, {m.n_joints} joint variables, {m.n_errors} "
          f"errors; {len(X)} poses of W solved by pkmerror")
    print(f"Pinocchio at those joint values: loop frames apart by at most {gap_p:.2e} mm "
          f"and {gap_r:.2e} rad; EE link off the pose by at most {gap_x:.2e} mm")
    # (b) an independent IK from the home assembly (pkmerror's, the branch the import
    # chose) by Pinocchio's kinematics; and whether Pinocchio's own assembly from q = 0 is
    # that one
    sol_h = kin.solve_ik(m, m.home[None], check=False)
    q_home = pin.neutral(model)
    for name, v in urdf_values(m, u, sol_h.q[0]).items():
        q_home[idx_q(name)] = v
    qs, res = independent_ik(pl, m, X, q_home)
    q_own = own_assembly(pl)                      # (c) and on to pkmerror's home pose
    p_own = MM * pl.frames(q_own)[pl.ee].translation
    (q_own_home,), _ = independent_ik(pl, m, m.home[None], q_own)
    mot = [(el.joint, re.match(r"URDF joint '([^',]*)", el.doc).group(1), el.kind)
           for el in m.elements if el.kind != "fixed" and el.joint in m.actuated]
    gap_a = 0.0
    for k, q in enumerate(qs):
        for j, name, kind in mot:
            d = q[idx_q(name)] * (MM if kind == "P" else 1.0) - sol.q[k, j]
            if kind == "R":
                d = (d + np.pi) % (2 * np.pi) - np.pi
            gap_a = max(gap_a, abs(d))
    print(f"independent IK (Pinocchio's kinematics, continuation from the home assembly): "
          f"residual at most {res:.2e}; actuated joints ({', '.join(n for _, n, _ in mot)}) "
          f"differ from pkmerror's by at most {gap_a:.2e} (rad or mm)")
    # the assemblies compared by where they put every frame (a redundant coaxial pair may
    # share its turn differently: its joints are not compared one by one); to 1e-3 mm, the
    # continuation's tolerance carried over 20 steps (another branch is mm away)
    F_own = [MM * f.translation.copy() for f in pl.frames(q_own_home)]
    F_pk = [MM * f.translation.copy() for f in pl.frames(q_home)]
    d_f = max(float(np.linalg.norm(a - b)) for a, b in zip(F_own, F_pk))
    print(f"branch: Pinocchio's own assembly from q = 0 (EE link at "
          f"{np.array2string(p_own, precision=3)} mm), continued to pkmerror's home, "
          + ("is pkmerror's home assembly" if d_f < 1e-3 else "is NOT pkmerror's home "
             "assembly") + f" (frames apart by at most {d_f:.3g} mm)")


if __name__ == "__main__":
    main()
