"""The public boundary's number conversions: every pose, error vector, tolerance and target
a user passes goes through :func:`real_array` or :func:`real_scalar` once.

numpy would read ``True`` as 1 (mm or rad), a numeric string as its number, and a complex
value as its real part with only a warning; each is refused here with InputError naming
the argument. No other check (shape, finiteness, sign) is made: the callers know those.
"""
from __future__ import annotations

import numbers

import numpy as np

from pkmerror.errors import InputError

__all__ = ["real_array", "real_scalar", "as_batch", "check_actuators", "model_size",
           "MAX_TOLERANCE", "MAX_ACTUATOR_TURNS", "MAX_ACTUATOR_SIZES"]


def _bad_item(value) -> str | None:
    """What is wrong with one Python item of a nested list (None: a real number)."""
    if isinstance(value, (bool, np.bool_)):
        return f"a boolean ({value!r})"
    if isinstance(value, (str, bytes)):
        return f"a string ({value!r})"
    if isinstance(value, (complex, np.complexfloating)):
        return f"a complex number ({value!r})"
    return None


def _scan(value, depth: int = 0) -> str | None:
    """The first non-real item of a nested list / tuple (Python level only: an ndarray's
    dtype says it all)."""
    if isinstance(value, (list, tuple)) and depth < 32:
        for v in value:
            bad = _scan(v, depth + 1)
            if bad:
                return bad
        return None
    return None if isinstance(value, np.ndarray) else _bad_item(value)


def real_array(value, what: str) -> np.ndarray:
    """``value`` as a float ndarray; InputError naming ``what`` for booleans, strings,
    complex numbers or other objects, at any depth of a nested list."""
    bad = _scan(value)
    if bad is None:
        try:
            a = np.asarray(value)
        except (TypeError, ValueError) as exc:      # ragged lists
            raise InputError(f"{what}: expected an array of real numbers "
                             f"({' '.join(str(exc).split())})") from None
        kind = a.dtype.kind
        if kind in "biuf":
            if kind != "b":
                return a.astype(float, copy=False)
            bad = "booleans"
        elif kind == "c":
            bad = "complex numbers"
        elif kind in "SU":
            bad = "strings"
        else:
            bad = f"values of type {a.dtype}" if kind != "O" else \
                f"objects ({type(a.flat[0]).__name__ if a.size else 'none'})"
    raise InputError(f"{what}: expected real numbers, got {bad} (write numbers: mm, rad)")


def real_scalar(value, what: str) -> float:
    """``value`` as a float; InputError naming ``what`` for a boolean, a string, a complex
    number or anything that is not one real number."""
    bad = _bad_item(value)
    if bad is None and isinstance(value, np.ndarray):
        if value.ndim == 0 and value.dtype.kind in "iuf":
            return float(value)
        bad = f"an array of shape {value.shape} and type {value.dtype}"
    if bad is None and isinstance(value, numbers.Real):
        return float(value)
    if bad is None:
        bad = f"a {type(value).__name__}"
    raise InputError(f"{what}: expected a real number, got {bad}")


#: The largest tolerance accepted anywhere (model file, --tolerance, API), mm for length
#: errors and rad for angle errors (100 mm, 10 deg): far beyond any machined part, and far
#: beyond where the first-order error model holds; a larger one is a unit slip.
MAX_TOLERANCE = {"length": 100.0, "angle": float(np.radians(10.0))}


def as_batch(X, width: int, what: str, at_least_2d: bool = False):
    """(flat (N, width) float batch, leading shape); InputError on a bad or empty batch
    (not real numbers, the wrong last axis, no poses). ``at_least_2d``: one row is (1,
    width) in the message too. ``pkmerror.core.kinematics.as_batch``."""
    X = real_array(X, what)
    X = np.atleast_2d(X) if at_least_2d else X
    if X.ndim == 0 or X.shape[-1] != width:
        raise InputError(f"{what} must have shape (..., {width}), got {X.shape}")
    if X.size == 0:
        raise InputError(f"{what} holds no poses (shape {X.shape}); give at least one")
    return X.reshape(-1, width), X.shape[:-1]


#: The largest actuator value exact FK accepts: R actuators, turns; P actuators, times the
#: machine's size (its largest placement origin, workspace length bound or length scale).
MAX_ACTUATOR_TURNS = 10
MAX_ACTUATOR_SIZES = 1000


def model_size(m) -> float:
    """A length typical of the whole machine (mm): its largest placement origin, length
    workspace bound or length scale."""
    lengths = [np.linalg.norm(el.placement[:3, 3]) for el in m.elements] + [m.length_scale]
    lengths += [abs(v) for k, lo, hi in zip(m.task_kinds, m.workspace_lower,
                                            m.workspace_upper) if k == "length"
                for v in (lo, hi)]
    return float(max(lengths + [1.0]))


def check_actuators(m, qa: np.ndarray) -> None:
    """Refuse (InputError naming the actuator, the first configuration at fault) actuator
    values (N, n_act) that no machine could take: non-finite, an R actuator beyond
    ``MAX_ACTUATOR_TURNS`` turns, a P actuator beyond ``MAX_ACTUATOR_SIZES`` times the
    machine's size. A value of 1e308 is no position: FK would return a pose of rounding."""
    P = np.array([k == "P" for k in m.actuator_kinds])
    bound = np.where(P, MAX_ACTUATOR_SIZES * model_size(m), MAX_ACTUATOR_TURNS * 2 * np.pi)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(qa) <= bound)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        v, name = qa[i, j], m.actuator_names[j]
        shown, lim = ((f"{v:.6g} mm", f"{bound[j]:.6g} mm, {MAX_ACTUATOR_SIZES} times the "
                       f"machine's size") if P[j] else
                      (f"{np.degrees(v):.6g} deg", f"{MAX_ACTUATOR_TURNS * 360} deg, "
                       f"{MAX_ACTUATOR_TURNS} turns"))
        at = f" (configuration {i})" if qa.shape[0] > 1 else ""
        raise InputError(f"actuator {name!r} = {shown}{at} is not a plausible value of "
                         f"{m.name!r}: at most +-{lim}")
