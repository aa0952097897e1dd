"""pkmerror: geometric error models and sensitivity analysis of parallel kinematic machines.

>>> import pkmerror as pe
>>> m = pe.load_model("pkmt5")
>>> q = pe.inverse_kinematics(m, m.home)          # actuator values, mm
>>> J = pe.emjm(m, m.home)                        # (6, 51) error mapping Jacobian
"""
from pkmerror.errors import (CalibrationError, ConvergenceError, InputError, ModelError, PkmError,
                     PkmWarning,
                     SingularPoseError, UnreachablePoseError)
from pkmerror.core.model import Model, load_model, loads_model
from pkmerror.core.kinematics import (Configuration, forward_kinematics, inverse_kinematics,
                                     pose_error, solve, solve_fk, solve_ik, task_pose)
from pkmerror.core.errormodel import emjm, emjm_full, emjm_implicit
from pkmerror.core.products import EMJMProducts, emjm_products
from pkmerror.core import kinematics, model, sanity
model.set_load_checks(sanity.check_home_rank)    # the J_x rank at home, on every load
kinematics.HOME_FAILURE[:] = [sanity.home_failure]   # why a home does not close
# bound eagerly: a lazy name would be shadowed by the submodule of the same name once any
# import of pkmerror.analysis.sensitivity (e.g. by the accuracy module) sets the package attribute
from pkmerror.analysis.sensitivity import sensitivity

from pkmerror.version import __version__  # noqa: E402

__all__ = ["Model", "load_model", "loads_model", "solve", "Configuration",
           "inverse_kinematics", "forward_kinematics",
           "pose_error", "solve_ik", "solve_fk", "task_pose", "emjm", "emjm_full",
           "emjm_implicit", "emjm_products", "EMJMProducts", "sensitivity", "accuracy_design", "virtual_assembly",
           "sample_workspace", "allocate_tolerances", "calibrate", "Calibration",
           "load_calibration", "plan_measurements", "simulate_measurements", "PkmError",
           "ModelError", "InputError", "UnreachablePoseError",
           "ConvergenceError", "SingularPoseError", "PkmWarning", "CalibrationError"]


def __getattr__(name):
    # these analyses load lazily (SALib, trimesh), which the kinematics do not need
    if name == "accuracy_design":
        from pkmerror.analysis.accuracy import accuracy_design
        return accuracy_design
    if name == "virtual_assembly":
        from pkmerror.analysis.assembly import virtual_assembly
        return virtual_assembly
    if name == "allocate_tolerances":
        from pkmerror.tolerancing.allocation import allocate_tolerances
        return allocate_tolerances
    if name in ("calibrate", "Calibration", "load_calibration", "plan_measurements",
                "simulate_measurements"):
        from pkmerror.calibration import identification as calibration
        return getattr(calibration, name)
    if name in ("import_urdf", "export_urdf"):
        from pkmerror.interop import urdf
        return getattr(urdf, name)
    if name == "sample_workspace":
        from pkmerror.analysis.workspace import sample
        return sample
    raise AttributeError(f"module 'pkmerror' has no attribute {name!r}")
