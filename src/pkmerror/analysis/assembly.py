"""Virtual assembly (docs/method.md section 4): the exact machine built with chosen errors.

The seed paper assembled its machine in SolidWorks with only trivial, then only vital
errors, drove it to the home pose and measured the EE. Here the assembly is the exact
nonlinear model: the machine with errors, driven by the nominal actuator values of the
pose, solved by exact forward kinematics. The linear prediction ``J dg`` stands beside it.

The assembled mechanism can be exported as a glTF (``.glb``/``.gltf``) or STL scene.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pkmerror.core import kinematics as kin
from pkmerror.core import screw
from pkmerror.core.errormodel import emjm
from pkmerror.errors import InputError
from pkmerror.core.numeric import real_array
from pkmerror.core.model import BASE, EE, Model

__all__ = ["virtual_assembly", "AssemblyResult", "mechanism_scene"]


def _norm_of(field_name: str, part: slice, doc: str) -> property:
    """A read-only property: the norm of ``part`` of the array field ``field_name``."""
    return property(lambda self: float(np.linalg.norm(getattr(self, field_name)[part])),
                    doc=doc)


@dataclass
class AssemblyResult:
    """Exact and linear pose errors of one assembly. Lengths mm, angles rad, base axes."""
    model: Model
    pose: np.ndarray                 # task coordinates (n_task,)
    errors: np.ndarray               # error vector (n,)
    T_nominal: np.ndarray            # (4, 4)
    T_actual: np.ndarray             # (4, 4)
    q_nominal: np.ndarray            # all joints (n_joints,)
    q_actual: np.ndarray
    residual: float                  # closure residual of the exact solve, mm
    dX: np.ndarray                   # exact (dp, dtheta) (6,)
    dX_linear: np.ndarray            # J dg (6,)
    points: dict = field(default_factory=dict)   # name -> (nominal, actual, linear) (3,) each

    position_error = _norm_of("dX", slice(0, 3), "|dp| of O', mm (exact).")
    orientation_error = _norm_of("dX", slice(3, 6), "|dtheta|, rad (exact).")
    position_error_linear = _norm_of("dX_linear", slice(0, 3), "|dp| of O', mm (J dg).")
    orientation_error_linear = _norm_of("dX_linear", slice(3, 6), "|dtheta|, rad (J dg).")

    def table(self) -> list[dict]:
        """Rows of the seed's Table 3: point coordinates nominal / exact / linear (mm)."""
        rows = []
        for name, (pn, pa, pl) in self.points.items():
            rows.append({"point": name, **{f"nominal_{c}": v for c, v in zip("xyz", pn)},
                         **{f"actual_{c}": v for c, v in zip("xyz", pa)},
                         **{f"linear_{c}": v for c, v in zip("xyz", pl)},
                         "error_mm": float(np.linalg.norm(pa - pn)),
                         "error_linear_mm": float(np.linalg.norm(pl - pn))})
        return rows

    def export(self, path, nominal: bool = True) -> None:
        """Write the assembled mechanism (and the nominal one, grey) as .glb/.gltf/.stl."""
        scene = mechanism_scene(self.model, self.T_actual, self.q_actual, self.errors,
                                color=(200, 40, 40, 255))
        if nominal:
            scene = mechanism_scene(self.model, self.T_nominal, self.q_nominal, None,
                                    color=(150, 150, 150, 120), scene=scene, prefix="nominal_")
        suffix = str(path).rsplit(".", 1)[-1].lower()
        if suffix == "stl":
            scene.to_geometry().export(str(path), file_type="stl")
        elif suffix == "glb":
            scene.export(str(path), file_type="glb")
        elif suffix == "gltf":
            # one self-contained file: trimesh would otherwise write gltf_buffer_<k>.bin
            # files beside it, which the next .gltf export in that folder overwrites
            scene.export(str(path), file_type="gltf", embed_buffers=True)
        else:
            raise InputError(f"export path {str(path)!r}: use a .glb, .gltf or .stl file name")


def virtual_assembly(m: Model, errors, pose=None) -> AssemblyResult:
    """Assemble the machine with ``errors`` (dict name -> value or vector (n,)) at ``pose``.

    ``pose`` defaults to the model's home. The actuators hold the nominal IK values of the
    pose; exact FK of the machine with errors gives the actual EE pose.
    """
    X = real_array(m.home if pose is None else pose, "pose")
    if X.shape != (len(m.task_names),):
        raise InputError(f"pose must have {len(m.task_names)} coordinates "
                         f"({', '.join(m.task_names)}), got shape {X.shape}")
    g = m.error_vector(errors)
    ik = kin.solve_ik(m, X[None])
    fk = kin.solve_fk(m, ik.q[:, list(m.actuated)], g, start=ik)
    Tn, Ta = ik.T_ee[0], fk.T_ee[0]
    dX = screw.pose_difference(Ta, Tn)
    lin = emjm(m, X[None], ik=ik)[0] @ g
    points = {}
    pts = m.points or {"O'": np.zeros(3)}
    for name, p in pts.items():
        pn = Tn[:3, :3] @ p + Tn[:3, 3]
        pa = Ta[:3, :3] @ p + Ta[:3, 3]
        # a small twist (v, w) at O' moves the point p by v + w x (p - O')
        pl = pn + lin[:3] + np.cross(lin[3:], pn - Tn[:3, 3])
        points[name] = (pn, pa, pl)
    return AssemblyResult(m, X, g, Tn, Ta, ik.q[0], fk.q[0], float(fk.residual[0]),
                          dX, lin, points)


def mechanism_scene(m: Model, T_ee, q, errors=None, color=(200, 40, 40, 255), scene=None,
                    prefix: str = "", radius: float | None = None):
    """A trimesh scene of the mechanism: links as cylinders between frames, joints as balls.

    ``T_ee`` (4, 4) and ``q`` (n_joints,) describe one configuration.
    """
    import trimesh

    frames = kin.element_frames(m, np.asarray(T_ee)[None], np.asarray(q)[None],
                                None if errors is None else np.asarray(errors))
    origins = np.array([F[0, :3, 3] for F in frames])
    size = np.ptp(origins, axis=0).max()
    r = radius if radius is not None else 0.008 * size
    scene = scene if scene is not None else trimesh.Scene()
    ee_pts = [T_ee[:3, 3]]

    def add(mesh, name):
        mesh.visual.face_colors = color
        scene.add_geometry(mesh, geom_name=prefix + name, node_name=prefix + name)

    base_pts = []
    for i, el in enumerate(m.elements):
        p1 = origins[i]
        if el.parent == BASE:
            base_pts.append(p1)
            continue
        p0 = T_ee[:3, 3] if el.parent == EE else origins[el.parent]
        if el.parent == EE:
            ee_pts.append(p1)
        if np.linalg.norm(p1 - p0) > 1e-6:
            add(trimesh.creation.cylinder(radius=r, segment=np.array([p0, p1]), sections=12),
                f"link_{el.name}")
        if el.kind != "fixed":
            ball = trimesh.creation.icosphere(subdivisions=1, radius=1.8 * r)
            ball.apply_translation(p1)
            add(ball, f"joint_{el.name}")
    # the end-effector as a hull of its frames, or a ball if they are too few
    pts = np.array(ee_pts)
    if len(pts) >= 4 and np.linalg.matrix_rank(pts - pts.mean(0), tol=1e-6) == 3:
        add(trimesh.convex.convex_hull(pts), "end_effector")
    else:
        for k, p in enumerate(pts):
            ball = trimesh.creation.icosphere(subdivisions=1, radius=3 * r)
            ball.apply_translation(p)
            add(ball, f"end_effector_{k}")
        for k in range(1, len(pts)):
            add(trimesh.creation.cylinder(radius=2 * r, segment=np.array([pts[0], pts[k]]),
                                          sections=12), f"end_effector_bar_{k}")
    return scene
