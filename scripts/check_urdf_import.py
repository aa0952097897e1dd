"""Check an extended-URDF import against Pinocchio: ``pkmerror import-urdf`` the files,
solve pkmerror's IK at random poses of W, set the URDF's joints to those values in
Pinocchio's model of the same URDF, and report how far Pinocchio's loop frames are from
meeting and its EE link from the pose asked (docs/import.md).

    python scripts/check_urdf_import.py ROBOT.urdf --loops ROBOT.yaml --ee LINK \
        --task xyz --workspace "y=0:5,z=-58:-52" [--poses 20]

Needs Pinocchio (``pip install pin``). Units: mm and rad.
"""
from __future__ import annotations

import argparse
import re

import numpy as np
import pinocchio as pin

import pkmerror as pe
from pkmerror.core import kinematics as kin
from pkmerror.interop import urdf as U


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
        vals[names[k]] = q[el.joint] / (1000.0 if el.kind == "P" else 1.0)
    return vals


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
    model = pin.buildModelFromUrdf(a.urdf)
    data = model.createData()
    ee_link = a.ee if model.existFrame(a.ee) else u.joints[a.ee].child
    gap_p, gap_r, gap_x = 0.0, 0.0, 0.0
    for k in range(len(X)):
        qp = pin.neutral(model)
        for name, v in urdf_values(m, u, sol.q[k]).items():
            qp[model.joints[model.getJointId(name)].idx_q] = v
        pin.forwardKinematics(model, data, qp)
        pin.updateFramePlacements(model, data)
        for (fa, fb), t in zip(lp["pairs"], lp["types"]):
            Ma, Mb = (data.oMf[model.getFrameId(f)] for f in (fa, fb))
            gap_p = max(gap_p, 1000 * np.linalg.norm(Ma.translation - Mb.translation))
            if t == "6d":
                gap_r = max(gap_r, np.linalg.norm(pin.log3(Ma.rotation.T @ Mb.rotation)))
        p = 1000 * data.oMf[model.getFrameId(ee_link)].translation
        idx = [("x", "y", "z").index(c) for c in m.task_names if c in ("x", "y", "z")]
        xk = [X[k][i] for i, c in enumerate(m.task_names) if c in ("x", "y", "z")]
        gap_x = max(gap_x, float(np.max(np.abs(p[idx] - xk))))
    print(f"{m.name}: {len(m.limbs)} limbs, {m.n_joints} joint variables, {m.n_errors} "
          f"errors; {len(X)} poses of W solved by pkmerror")
    print(f"Pinocchio at those joint values: loop frames apart by at most {gap_p:.2e} mm "
          f"and {gap_r:.2e} rad; EE link off the pose by at most {gap_x:.2e} mm")


if __name__ == "__main__":
    main()
