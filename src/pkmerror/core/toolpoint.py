"""The tool point: where the position error dp is evaluated and ranked.

The EMJM and the exact pose error give (dp, dtheta) at O', the EE origin, in base axes.
At a point fixed to the EE at ``r_local`` (EE axes, mm) the same small motion moves the
point by::

    dp_tool = dp + dtheta x r,     r = R_ee @ r_local (base axes)

and turns it by the same dtheta. :func:`shift` applies this to a pose error (..., 6) or
to an EMJM (..., 6, n) (its columns are pose errors); every analysis that ranks dp calls
it with the model's tool point (``[tool]``, or ``--tool x,y,z``; default O', where it is
the identity). Units: mm, rad.
"""
from __future__ import annotations

import numpy as np

from pkmerror.errors import InputError

__all__ = ["shift", "tool_point", "describe", "text", "parse_tool", "emjm_at"]


def tool_point(m, tool=None) -> np.ndarray:
    """The tool point (3,) in EE axes (mm): ``tool`` if given, else the model's (O')."""
    r = np.asarray(m.tool if tool is None else tool, dtype=float).reshape(-1)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise InputError(f"tool point: expected three finite numbers (mm, EE axes), got {tool!r}")
    return r


def shift(E, T_ee, r_local, axis: int = -1) -> np.ndarray:
    """Pose errors (or EMJM columns) at O' moved to the EE point ``r_local`` (3,), EE axes, mm.

    ``E``: (N, 6) pose errors (``axis=-1``) or (N, 6, n) EMJMs (``axis=-2``), rows
    (dp mm, dtheta rad) in base axes; ``T_ee`` (N, 4, 4) the nominal EE poses. Returns a new
    array of E's shape with dp_tool = dp + dtheta x (R_ee r_local); dtheta unchanged.
    """
    E = np.asarray(E, dtype=float)
    r_local = np.asarray(r_local, dtype=float).reshape(3)
    if not np.any(r_local):
        return E.copy()
    T = np.asarray(T_ee, dtype=float).reshape(-1, 4, 4)
    r = np.einsum("nij,j->ni", T[:, :3, :3], r_local)            # (N, 3) base axes
    A = np.moveaxis(E, axis, -1).reshape(T.shape[0], -1, 6)       # (N, k, 6)
    out = A.copy()
    out[..., :3] += np.cross(A[..., 3:], r[:, None, :])
    shape = np.moveaxis(E, axis, -1).shape
    return np.moveaxis(out.reshape(shape), -1, axis)


def describe(m, tool=None) -> dict:
    """The point as reports state it: {"name", "ee_axes_mm": [x, y, z]}."""
    r = tool_point(m, tool)
    name = m.tool_name if tool is None else ("O'" if not np.any(r) else "tool")
    return {"name": name, "ee_axes_mm": [float(v) for v in r]}


def text(m, tool=None) -> str:
    """One line: ``dp at O' (0, 0, 0) mm, EE axes`` or ``dp at tool (0, 0, -250) mm, EE axes``."""
    d = describe(m, tool)
    xyz = ", ".join(f"{v:g}" for v in d["ee_axes_mm"])
    return f"dp at {d['name']} ({xyz}) mm, EE axes"


def parse_tool(text_: str | None, option: str = "--tool"):
    """``--tool x,y,z`` (mm, EE axes) -> (3,) array, or None when not given."""
    if text_ is None:
        return None
    parts = [p.strip() for p in str(text_).split(",")]
    try:
        r = np.array([float(p) for p in parts])
    except ValueError:
        raise InputError(f"{option}: expected x,y,z in mm (EE axes), got {text_!r}") from None
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise InputError(f"{option}: expected three finite numbers x,y,z in mm (EE axes), "
                         f"got {text_!r}")
    return r


def emjm_at(m, X, ik=None, tool=None, **kw):
    """The EMJM (N, 6, n) at task poses X moved to the tool point (``tool``, default the
    model's): :func:`pkmerror.core.errormodel.emjm` then :func:`shift`. ``kw`` go to emjm
    (``return_cond=True`` also returns the condition numbers, which the point does not
    change). The nominal IK is solved here when ``ik`` is not given and the point is not O'."""
    from pkmerror.core import errormodel, kinematics
    r = tool_point(m, tool)
    if ik is None and np.any(r):
        ik = kinematics.solve_ik(m, X)
    res = errormodel.emjm(m, X, ik=ik, **kw)
    J, cond = res if kw.get("return_cond") else (res, None)
    if np.any(r):
        J = shift(J.reshape(-1, 6, m.n_errors), ik.T_ee, r, axis=-2).reshape(J.shape)
    return (J, cond) if kw.get("return_cond") else J
