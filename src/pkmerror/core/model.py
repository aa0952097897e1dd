"""Mechanism description: frames, joints, limbs, loops, task coordinates, named errors.

A model is read from a TOML file (format: ``docs/model-format.md``) into a frozen
:class:`Model`. Nothing here computes kinematics; see :mod:`pkmerror.core.kinematics`.

Structure
---------
- Every *element* is a frame attached to a parent (``base``, ``ee`` or another element of
  the same limb). Its pose is ``T = T_parent @ P @ E(g) @ M(q)``: ``P`` the nominal
  placement, ``E`` the product of its error motions (applied in listed order, each in the
  element's own axes), ``M`` its joint motion (``R`` about / ``P`` along a local axis, or
  none for a ``fixed`` frame). U, S and C joints are written as chains of R and P.
- A *closure* says two elements of a limb coincide (6 equations). A limb ends on a frame of
  the end-effector (parent ``ee``); a substructure loop closes on a frame of its own limb.
- A named geometric error is one component (``tx ty tz rx ry rz``) of one element's error
  motion, with a sign. Units: mm and rad.
- A limb ``pattern`` is expanded into its instances before anything else (``{i}`` in every
  string, per-instance parameters, the instance placement on the root frames); a task
  ``preset`` stands for the coordinates, kinds and pose; ``[tolerances]`` gives
  ``Model.tolerances``. On load, the actuators are counted against the task DoF and J_x's
  rank is checked at home (the only place this layer calls the kinematics, lazily).
"""
from __future__ import annotations

import ast
import difflib
import fnmatch
import importlib
import math
import operator
import tomllib
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pkmerror.core import screw
from pkmerror.errors import InputError, ModelError, PkmWarning
from pkmerror.core.numeric import MAX_TOLERANCE as _MAX_TOL, real_array, real_scalar

MOTIONS = ("tx", "ty", "tz", "rx", "ry", "rz")
JOINT_TYPES = {"fixed": [], "R": ["R"], "P": ["P"], "U": ["R", "R"], "S": ["R", "R", "R"],
               "C": ["R", "P"]}
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0),
         "-x": (-1.0, 0.0, 0.0), "-y": (0.0, -1.0, 0.0), "-z": (0.0, 0.0, -1.0)}
BASE, EE = -1, -2
MACHINES = Path(__file__).parent.parent / "machines"


# --------------------------------------------------------------------------- expressions
_BIN = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow}
_FUN = {"sqrt": np.sqrt, "sin": np.sin, "cos": np.cos, "tan": np.tan, "atan2": np.arctan2,
        "asin": np.arcsin, "acos": np.arccos, "radians": np.radians, "abs": np.abs}


# Input limits of a model file, checked before anything is built (docs/model-format.md,
# "Input limits"): no real machine comes near them, and past them the loader would run out
# of time, memory or stack instead of naming the field.
MAX_INTEGER = 10 ** 15          # |integer| in the file: beyond float's exact integers
MAX_MAGNITUDE = 1e12            # |any value| (mm, rad): 1000 km; larger is no dimension
MAX_EXPRESSION_LENGTH = 1000    # characters of one expression string
MAX_EXPRESSION_DEPTH = 50       # nesting of operators, calls and lists in one expression
MAX_LIST_LENGTH = 1000          # values of one list (a vector, a pattern's values)
MAX_PATTERN_COUNT = 1000        # instances of one limb pattern
MAX_ELEMENTS = 5000             # elements (frames) of the expanded model
MAX_ERRORS = 5000               # named errors of the expanded model


def _number(value: int | float, where: str) -> float:
    """A plain TOML number as a float: refused (naming ``where``) if it is an integer too
    large to hold exactly, NaN or infinite."""
    if isinstance(value, int) and abs(value) > MAX_INTEGER:
        raise ModelError(f"{where}: the integer {_short(value)} is too large (at most "
                         f"{MAX_INTEGER:.0e} in size)")
    v = float(value)
    if not math.isfinite(v):
        raise ModelError(f"{where}: {v} is not a finite number")
    if abs(v) > MAX_MAGNITUDE:
        raise ModelError(f"{where}: {v:g} is too large to be a dimension (at most "
                         f"{MAX_MAGNITUDE:g} in size, mm or rad)")
    return v


def _short(value) -> str:
    """A number for an error message: a 400-digit integer is not printed whole."""
    text = str(value) if not isinstance(value, int) or value.bit_length() < 200 else \
        f"of {len(str(abs(value)))} digits"
    return text if len(text) <= 40 else text[:20] + "..." + text[-8:]


def _depth(tree: ast.AST) -> int:
    """Nesting depth of an expression tree, iteratively (no recursion to overflow)."""
    deepest, todo = 0, [(tree, 1)]
    while todo:
        node, d = todo.pop()
        deepest = max(deepest, d)
        if d > MAX_EXPRESSION_DEPTH:
            break
        todo.extend((c, d + 1) for c in ast.iter_child_nodes(node))
    return deepest


def evaluate(expr: Any, params: dict[str, Any], where: str) -> Any:
    """Evaluate a number, a list, or an arithmetic expression string over ``params``.

    Names available: the model's parameters, ``pi`` and ``deg`` (= pi/180), and the
    functions sqrt, sin, cos, tan, asin, acos, atan2, radians, abs. ``where`` names the
    field for error messages. Every result is a finite real number (or array of them);
    integers, lists and expressions are bounded (``MAX_INTEGER``, ``MAX_LIST_LENGTH``,
    ``MAX_EXPRESSION_LENGTH``, ``MAX_EXPRESSION_DEPTH``).
    """
    if isinstance(expr, bool):
        raise ModelError(f"{where}: expected a number, got a boolean")
    if isinstance(expr, (int, float)):
        return _number(expr, where)
    if isinstance(expr, list):
        if len(expr) > MAX_LIST_LENGTH:
            raise ModelError(f"{where}: a list of {len(expr)} values is too long (at most "
                             f"{MAX_LIST_LENGTH})")
        return np.array([evaluate(e, params, f"{where}[{i}]") for i, e in enumerate(expr)])
    if not isinstance(expr, str):
        raise ModelError(f"{where}: expected a number or expression, got {type(expr).__name__}")
    if len(expr) > MAX_EXPRESSION_LENGTH:
        raise ModelError(f"{where}: an expression of {len(expr)} characters is too long (at "
                         f"most {MAX_EXPRESSION_LENGTH})")
    names = {"pi": math.pi, "deg": math.pi / 180.0, **params}
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError as exc:
        raise ModelError(f"{where}: cannot parse expression {expr!r}: {exc.msg}") from None
    except (RecursionError, MemoryError):
        raise ModelError(f"{where}: the expression is nested too deeply (at most "
                         f"{MAX_EXPRESSION_DEPTH} levels)") from None
    if _depth(tree) > MAX_EXPRESSION_DEPTH:
        raise ModelError(f"{where}: the expression is nested too deeply (at most "
                         f"{MAX_EXPRESSION_DEPTH} levels)")

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
                and not isinstance(node.value, bool):
            return _number(node.value, where)
        if isinstance(node, ast.Name):
            if node.id not in names:
                raise ModelError(f"{where}: unknown name {node.id!r} in {expr!r} "
                                 f"(known parameters: {', '.join(sorted(params)) or 'none'})")
            return names[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _BIN:
            return _BIN[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUN:
            return _FUN[node.func.id](*[ev(a) for a in node.args])
        if isinstance(node, ast.List):
            return np.array([ev(e) for e in node.elts])
        raise ModelError(f"{where}: unsupported syntax in expression {expr!r}")

    try:
        with np.errstate(divide="raise", invalid="raise", over="raise", under="ignore"):
            value = ev(tree)
    except (ArithmeticError, TypeError, ValueError) as exc:
        # ModelError is a ValueError: let it through with its own message
        if isinstance(exc, ModelError):
            raise
        raise ModelError(f"{where}: cannot evaluate {expr!r}: {exc}") from None
    if np.iscomplexobj(value) or not np.all(np.isfinite(value)):
        raise ModelError(f"{where}: {expr!r} is not a finite real number")
    if np.any(np.abs(value) > MAX_MAGNITUDE):
        raise ModelError(f"{where}: {expr!r} is too large to be a dimension (at most "
                         f"{MAX_MAGNITUDE:g} in size, mm or rad)")
    return value


def _vec3(value, params, where) -> np.ndarray:
    v = np.asarray(evaluate(value, params, where), dtype=float)
    if v.shape != (3,):
        raise ModelError(f"{where}: expected 3 components, got shape {v.shape}")
    return v


def _axis(value, params, where) -> np.ndarray:
    if isinstance(value, str) and value in _AXES:
        return np.array(_AXES[value])
    v = _vec3(value, params, where)
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise ModelError(f"{where}: axis has zero length")
    return v / n


def _rotation(spec: dict, params, where) -> np.ndarray:
    """Rotation from ``axes`` (three column vectors: the frame's x, y, z in parent axes) or
    ``rot`` (a list of [axis, angle] applied in sequence, each about the current axes)."""
    if "axes" in spec and "rot" in spec:
        raise ModelError(f"{where}: give either 'axes' or 'rot', not both")
    if "axes" in spec:
        cols = spec["axes"]
        if not isinstance(cols, list) or len(cols) != 3:
            raise ModelError(f"{where}.axes: expected three axis vectors [x, y, z]")
        R = np.column_stack([_vec3(c, params, f"{where}.axes[{i}]") for i, c in enumerate(cols)])
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ModelError(f"{where}.axes: the axes are not a right-handed orthonormal frame")
        return R
    R = np.eye(3)
    for i, item in enumerate(spec.get("rot", [])):
        if not (isinstance(item, list) and len(item) == 2):
            raise ModelError(f"{where}.rot[{i}]: expected [axis, angle]")
        R = R @ screw.rot_axis(_axis(item[0], params, f"{where}.rot[{i}]"),
                               float(evaluate(item[1], params, f"{where}.rot[{i}]")))
    return R


class Hook:
    """A model file's hook (``module:function``), called guarded: an exception that is not
    a PkmError, or a result of the wrong shape, becomes one ModelError line naming the
    hook. ``kind`` is "task" (``f(m, X (N, n_task)) -> T (N, 4, 4)``) or "ik"
    (``f(m, T (N, 4, 4)) -> q (N, n_act)``). Picklable (the function by reference)."""

    def __init__(self, fn: Callable, path: str, kind: str):
        self.fn, self.path, self.kind = fn, path, kind
        # what Model.geometry() names the hook by, as for the bare function
        self.__module__ = getattr(fn, "__module__", None) or path.split(":", 1)[0]
        self.__qualname__ = getattr(fn, "__qualname__", None) or path.split(":", 1)[1]
        self.__name__ = getattr(fn, "__name__", self.__qualname__)

    def __call__(self, m, arg):
        from pkmerror.errors import PkmError
        try:
            out = self.fn(m, arg)
        except PkmError:
            raise
        except Exception as exc:          # a hook's own bug or wrong signature: one line
            raise ModelError(f"{self._where()} failed: {type(exc).__name__}: "
                             f"{' '.join(str(exc).split())}") from None
        N = np.shape(arg)[0]
        want = (N, 4, 4) if self.kind == "task" else (N, m.n_actuators)
        if type(out) is np.ndarray and out.dtype == np.float64 and out.shape == want:
            return out                  # (the common case, checked in three comparisons)
        try:
            a = np.asarray(out)
        except Exception:
            a = np.asarray(None, dtype=object)
        where = self._where()
        if a.dtype.kind not in "iuf" or a.shape != want:
            got = f"shape {a.shape}" if a.dtype.kind in "iufcb" else type(out).__name__
            raise ModelError(f"{where} returned {got}; expected an array of shape {want} "
                             f"({'EE poses' if self.kind == 'task' else 'actuator values'})")
        return a.astype(float, copy=False)

    def _where(self) -> str:
        return f"{'task' if self.kind == 'task' else 'ik'}.hook {self.path!r}"

    def __repr__(self) -> str:
        return f"Hook({self.path!r})"


def _load_hook(path: str | None, where: str) -> Callable | None:
    """Import a hook ``module:function``: the module is imported (and so run) on load, as a
    Python script would be; a model file that names a hook is code."""
    if path is None:
        return None
    if not isinstance(path, str) or ":" not in path:
        raise ModelError(f"{where}: expected 'module:function', got {path!r}")
    mod, fn = path.split(":", 1)
    try:
        f = getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as exc:
        raise ModelError(f"{where}: cannot import {path!r}: {exc}") from None
    except Exception as exc:              # the module itself fails on import
        raise ModelError(f"{where}: importing {mod!r} failed: {type(exc).__name__}: "
                         f"{' '.join(str(exc).split())}") from None
    if not callable(f):
        raise ModelError(f"{where}: {path!r} is a {type(f).__name__}, not a function")
    return Hook(f, path, "task" if where.startswith("task") else "ik")


# --------------------------------------------------------------------------- data types
@dataclass(frozen=True)
class ErrorSlot:
    """One error component on an element: ``value * sign`` along/about local ``motion``."""
    error: int        # index into the active error set
    motion: int       # 0..5 = tx ty tz rx ry rz
    sign: float


@dataclass(frozen=True)
class Element:
    """A frame with an optional one-DoF joint. ``parent`` is an element index, BASE or EE."""
    name: str
    limb: int
    parent: int
    kind: str                  # "fixed", "R" or "P"
    axis: np.ndarray           # (3,) unit, local axes
    placement: np.ndarray      # (4, 4) nominal, in the parent's moving frame
    slots: tuple[ErrorSlot, ...]
    joint: int                 # index in the full joint vector, -1 if fixed
    actuated: bool
    init: float                # initial guess of the joint value (mm or rad)
    doc: str = ""              # the joint's description (model file ``doc``)


@dataclass(frozen=True)
class Limb:
    name: str
    elements: tuple[int, ...]
    closures: tuple[tuple[int, int], ...]
    joints: tuple[int, ...]
    mirror_of: str | None = None
    doc: str = ""              # the limb's description (model file ``doc``)


@dataclass(frozen=True)
class ErrorDef:
    name: str
    kind: str                  # "angle" or "length"
    element: int
    motion: int
    sign: float
    doc: str = ""              # what the error is, physically (model file ``doc``)


@dataclass(frozen=True, eq=False)
class Model:
    """A frozen mechanism. All lengths in mm, angles in rad."""
    name: str
    title: str
    parameters: dict
    elements: tuple[Element, ...]
    limbs: tuple[Limb, ...]
    n_joints: int
    actuated: tuple[int, ...]            # joint indices of the actuators, in actuator order
    joint_names: tuple[str, ...]
    errors: tuple[ErrorDef, ...]
    error_set: str
    task_names: tuple[str, ...]
    task_kinds: tuple[str, ...]
    pose_spec: tuple[tuple[int, str | float], ...]   # (motion, coordinate name or constant)
    free_names: tuple[str, ...]
    free_init: tuple[float, ...]
    workspace_lower: np.ndarray
    workspace_upper: np.ndarray
    home: np.ndarray
    task_hook: Callable | None
    ik_hook: Callable | None
    points: dict                          # named EE points (EE axes, mm) for reports
    length_scale: float                   # mm, balances rotation and translation residuals
    source: str
    raw: dict = field(repr=False, default_factory=dict)
    tolerances: np.ndarray | None = field(repr=False, default=None)
    reference: str = ""                   # where the geometry comes from (``[machine]``)
    # the point where dp is evaluated and ranked ([tool], EE axes, mm); zeros: O'
    tool: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tool_name: str = "O'"
    # (n_joints, 2) joint ranges ([limits], mm for P, rad for R), -inf/+inf where none
    limits: np.ndarray | None = field(repr=False, default=None)
    # W inside its box: "box", "cylinder" or "sphere" (inscribed in the box), with the
    # indices of the task coordinates of its round section
    workspace_shape: str = "box"
    workspace_round: tuple[int, ...] = ()

    def __post_init__(self):
        # every model has its tolerances (mm / rad), the defaults where the file gives none
        if self.tolerances is None:
            object.__setattr__(self, "tolerances", default_tolerances(self.error_kinds))
        if self.limits is None:
            object.__setattr__(self, "limits", np.tile([-np.inf, np.inf], (self.n_joints, 1)))

    @property
    def joint_kinds(self) -> tuple[str, ...]:
        """"P" or "R" per joint, in joint order (mm or rad)."""
        kind = {e.joint: e.kind for e in self.elements if e.joint >= 0}
        return tuple(kind[j] for j in range(self.n_joints))

    @cached_property
    def has_limits(self) -> bool:
        """True if some joint has a finite range (``[limits]``)."""
        return bool(np.isfinite(self.limits).any())

    def with_tool(self, point, name: str = "tool") -> "Model":
        """The same machine with its tool point at ``point`` (3,) (EE axes, mm).

        Every analysis evaluates and ranks dp there (:mod:`pkmerror.core.toolpoint`); the
        kinematics and the fingerprint do not change. A zero point is called O'.
        """
        import dataclasses
        r = np.asarray(point, dtype=float).reshape(-1)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise InputError(f"tool point: expected three finite numbers x, y, z (mm, EE "
                             f"axes), got {point!r}")
        nm = "O'" if not np.any(r) else str(name)
        return dataclasses.replace(self, tool=r, tool_name=nm)

    @property
    def error_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.errors)

    @property
    def error_kinds(self) -> tuple[str, ...]:
        return tuple(e.kind for e in self.errors)

    @property
    def error_docs(self) -> tuple[str, ...]:
        """The model file's ``doc`` string of each error ("" where none is given)."""
        return tuple(e.doc for e in self.errors)

    @property
    def n_errors(self) -> int:
        return len(self.errors)

    @property
    def n_actuators(self) -> int:
        return len(self.actuated)

    @property
    def actuator_names(self) -> tuple[str, ...]:
        return tuple(self.joint_names[j] for j in self.actuated)

    @property
    def actuator_kinds(self) -> tuple[str, ...]:
        """"P" or "R" per actuator, in actuator order (mm or rad)."""
        kind = {e.joint: e.kind for e in self.elements if e.joint >= 0}
        return tuple(kind[j] for j in self.actuated)

    def error_index(self, name: str) -> int:
        try:
            return self.error_names.index(name)
        except ValueError:
            raise ModelError(f"unknown error name {name!r} in model {self.name!r}") from None

    def error_vector(self, errors) -> np.ndarray:
        """An error vector (n,) from None, a dict name -> value, or an array (..., n).

        A NaN or infinite value is refused with the error's name (InputError).
        """
        if errors is None:
            return np.zeros(self.n_errors)
        if isinstance(errors, dict):
            g = np.zeros(self.n_errors)
            for k, v in errors.items():
                g[self.error_index(k)] = real_scalar(v, f"error {k!r}")
        else:
            g = real_array(errors, "error vector")
            if g.shape[-1:] != (self.n_errors,):
                raise ModelError(f"error vector has shape {g.shape}, expected (..., "
                                 f"{self.n_errors}) for model {self.name!r}")
        bad = ~np.isfinite(g)
        if np.any(bad):
            cols = np.flatnonzero(bad.reshape(-1, self.n_errors).any(axis=0))
            first = np.asarray(g).reshape(-1, self.n_errors)[:, cols[0]]
            v = first[~np.isfinite(first)][0]
            raise InputError(f"error {self.error_names[cols[0]]!r} of model {self.name!r} has "
                             f"the non-finite value {v}" + (f" ({len(cols)} errors are "
                             f"non-finite)" if len(cols) > 1 else ""))
        return g

    def geometry(self) -> dict:
        """The machine's geometry as flat ``{key: value}`` (mm, rad): what makes it this machine.

        Element placements, joint kinds and axes, parents, closures, the order of elements,
        joints and errors, actuators, the task
        pose spec, the error definitions (name, element, motion, sign) and the hooks' names.
        Not the tolerances, docs, titles or workspace. Floats are rounded to 12 significant
        digits so that the same file read twice, or on another platform, gives the same keys
        and values; two machines differ where a key or a value differs.
        """
        g: dict = {}

        def num(x) -> float:
            return float(f"{float(x):.12g}")

        for el in self.elements:
            k = f"element {el.name}"
            g[f"{k}.parent"] = el.parent if el.parent < 0 else self.elements[el.parent].name
            g[f"{k}.kind"] = el.kind
            g[f"{k}.actuated"] = bool(el.actuated)
            for i, v in enumerate(np.asarray(el.axis, float)):
                g[f"{k}.axis[{i}]"] = num(v)
            P = np.asarray(el.placement, float)
            for r in range(3):
                for c in range(4):
                    g[f"{k}.placement[{r},{c}]"] = num(P[r, c])
        for lb in self.limbs:
            g[f"limb {lb.name}.closures"] = [[self.elements[a].name, self.elements[b].name]
                                            for a, b in lb.closures]
        # the order of elements, joints and errors is part of the machine's layout (J's columns)
        g["elements"] = [el.name for el in self.elements]
        g["joints"] = list(self.joint_names)
        g["errors"] = list(self.error_names)
        g["actuators"] = list(self.actuator_names)
        g["task"] = list(self.task_names)
        g["pose_spec"] = [[int(mo), v if isinstance(v, str) else num(v)]
                          for mo, v in self.pose_spec]
        for e in self.errors:
            g[f"error {e.name}"] = [self.elements[e.element].name, MOTIONS[e.motion],
                                    num(e.sign)]
        for what, h in (("task_hook", self.task_hook), ("ik_hook", self.ik_hook)):
            g[what] = "" if h is None else f"{h.__module__}:{h.__qualname__}"
        return g

    @property
    def fingerprint(self) -> str:
        """A sha256 hex digest of :meth:`geometry`: equal for the same machine, whatever the
        Python object; different as soon as one placement, axis, joint or error differs.

        Caches of per-model work (compiled kernels, nominal solutions) and saved
        calibrations are keyed by it, never by ``id()``.
        """
        fp = self.__dict__.get("_fingerprint")
        if fp is None:
            import hashlib
            import json
            text = json.dumps(self.geometry(), sort_keys=True, separators=(",", ":"))
            fp = hashlib.sha256(text.encode()).hexdigest()
            object.__setattr__(self, "_fingerprint", fp)
        return fp

    def with_error_set(self, error_set: str) -> "Model":
        """The same mechanism with another error set: "named" or "complete"."""
        return self._same_tool(_build(self.raw, self.source, error_set))

    def _same_tool(self, other: "Model") -> "Model":
        # a tool point set by with_tool (the command line's --tool) survives a rebuild
        if np.array_equal(other.tool, self.tool) and other.tool_name == self.tool_name:
            return other
        import dataclasses
        return dataclasses.replace(other, tool=self.tool, tool_name=self.tool_name)

    def __repr__(self) -> str:
        return (f"Model({self.name!r}, limbs={[l.name for l in self.limbs]}, "
                f"joints={self.n_joints}, actuators={self.n_actuators}, "
                f"errors={self.n_errors} [{self.error_set}])")

    def with_parameters(self, **values) -> "Model":
        """The same model file with some ``[parameters]`` replaced, rebuilt from scratch.

        Values are numbers (the model's units: mm, rad), lists of numbers for vector
        parameters, or expression strings as in the file (``"10*deg"``). Parameters the
        file defines from the replaced ones follow, and so do hooks, which read
        ``m.parameters``. An unknown name raises ModelError listing the known ones.

        >>> pe.load_model("pkmt5").with_parameters(l2=1250.0, b=550.0)   # doctest: +SKIP
        """
        import copy
        raw = copy.deepcopy(self.raw)
        params = raw.setdefault("parameters", {})
        for k, v in values.items():
            if k not in params:
                raise ModelError(f"unknown parameter {k!r} of model {self.name!r} (known: "
                                 f"{', '.join(params) or 'none'})")
            if isinstance(v, str):
                params[k] = v
            else:
                a = np.asarray(v, dtype=float)
                params[k] = a.tolist() if a.ndim else float(a)
        return self._same_tool(_build(raw, self.source, self.error_set))


# --------------------------------------------------------------------------- loading
def load_model(source: str | Path, error_set: str = "named", check: bool = True) -> Model:
    """Load a model: a built-in name (e.g. ``"pkmt5"``) or a path to a TOML model file.

    ``error_set`` is ``"named"`` (the model's own list) or ``"complete"`` (six components on
    every placement). ``check``: refuse (ModelError) a model whose actuator count differs
    from its task degrees of freedom or whose J_x is rank-deficient at home (when the home
    pose assembles; if it does not, the first kinematic call says so).
    """
    path = Path(source)
    if not path.suffix and not path.exists():
        path = MACHINES / f"{source}.toml"
        if not path.exists():
            known = sorted(p.stem for p in MACHINES.glob("*.toml"))
            raise ModelError(f"no built-in model {source!r} (built-in: {', '.join(known)})")
    try:
        raw = _parse_toml(path.read_text(), str(path))
    except FileNotFoundError:
        raise ModelError(f"model file {str(path)!r} not found") from None
    except IsADirectoryError:
        raise ModelError(f"model file {str(path)!r} is a directory") from None
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path}: not a text file: {exc}") from None
    m = _build(raw, str(path), error_set)
    if check:
        _check_dof(m)
    return m


def loads_model(text: str, error_set: str = "named", check: bool = True) -> Model:
    """Load a model from TOML text (for tests and generated models); ``check`` as in
    :func:`load_model`."""
    raw = _parse_toml(text, "")
    m = _build(raw, "<string>", error_set)
    if check:
        _check_dof(m)
    return m


def _parse_toml(text: str, where: str) -> dict:
    """The TOML document, or one ModelError line: a syntax error, an integer of thousands
    of digits (Python refuses to read it) or arrays nested past the parser's stack."""
    pre = f"{where}: " if where else ""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{pre}invalid TOML: {exc}") from None
    except ValueError as exc:           # int("...") past sys.get_int_max_str_digits()
        raise ModelError(f"{pre}invalid TOML: a number too large to read "
                         f"({' '.join(str(exc).split())[:80]})") from None
    except (RecursionError, MemoryError):
        raise ModelError(f"{pre}invalid TOML: arrays or tables nested too deeply") from None


def _req(d: dict, key: str, where: str):
    if key not in d:
        raise ModelError(f"{where}: missing required field '{key}'")
    return d[key]


def _mirror_matrix(plane: str, where: str) -> np.ndarray:
    normals = {"yz": 0, "xz": 1, "zx": 1, "xy": 2}
    if plane not in normals:
        raise ModelError(f"{where}: mirror plane must be one of 'yz', 'xz', 'xy', got {plane!r}")
    S = np.eye(3)
    S[normals[plane], normals[plane]] = -1.0
    return S


_KEYS = {
    "": {"machine", "parameters", "task", "ik", "workspace", "points", "limb", "tolerances",
         "tool", "limits"},
    "tool": {"point", "name"},
    "machine": {"name", "title", "length_scale", "description", "reference"},
    "task": {"coordinates", "kinds", "pose", "free", "free_init", "hook", "preset"},
    "ik": {"hook"},
    "limb": {"name", "joint", "closure", "order", "mirror_of", "plane", "pattern", "doc"},
    "pattern": {"count", "axis", "angle", "values", "placements"},
    "placement": {"origin", "axes", "rot"},
    "joint": {"name", "type", "parent", "origin", "axes", "rot", "axis", "axes_of_motion",
              "actuated", "init", "errors", "doc"},
    "error": {"name", "motion", "kind", "sign", "doc"},
    "closure": {"a", "b"},
    "workspace": {"home", "shape", "axis"},
}


def _check_keys(d, kind: str, where: str, extra=()) -> None:
    """A misspelt key (``orgin``) must not be ignored silently: name it and suggest."""
    if not isinstance(d, dict):
        raise ModelError(f"{where or 'model'}: expected a table, got {type(d).__name__}")
    known = _KEYS[kind] | set(extra)
    for k in d:
        if k not in known:
            close = difflib.get_close_matches(k, sorted(known), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else \
                f" (known: {', '.join(sorted(known))})"
            raise ModelError(f"{where + '.' if where else ''}{k}: unknown key{hint}")


def _check_all_keys(raw: dict) -> None:
    _check_keys(raw, "", "")
    for sec in ("machine", "task", "ik", "tool"):
        if sec in raw:
            _check_keys(raw[sec], sec, sec)
    try:
        coords = _task_spec(raw["task"])[0]
    except (ModelError, KeyError, TypeError):
        coords = None        # _build names the fault in [task] first
    if isinstance(raw.get("workspace"), dict) and coords is not None:
        _check_keys(raw["workspace"], "workspace", "workspace", extra=set(coords))
    for li, ld in enumerate(raw.get("limb", []) or []):
        wl = f"limb[{li}]" + (f" ({ld['name']})" if isinstance(ld, dict) and "name" in ld else "")
        _check_keys(ld, "limb", wl)
        if isinstance(ld, dict) and "pattern" in ld:
            _check_keys(ld["pattern"], "pattern", f"{wl}.pattern")
            for pi, pd in enumerate(ld["pattern"].get("placements", []) or []):
                _check_keys(pd, "placement", f"{wl}.pattern.placements[{pi}]")
        for ji, jd in enumerate(ld.get("joint", []) or []):
            wj = f"{wl}.joint[{ji}]" + (f" ({jd['name']})" if isinstance(jd, dict) and "name" in jd else "")
            _check_keys(jd, "joint", wj)
            for ei, es in enumerate(jd.get("errors", []) or []):
                _check_keys(es, "error", f"{wj}.errors[{ei}]")
        for ci, cd in enumerate(ld.get("closure", []) or []):
            _check_keys(cd, "closure", f"{wl}.closure[{ci}]")


# --------------------------------------------------------------------------- presets
# Task-coordinate presets: the EE pose as a chain over (x, y, z, alpha, beta, gamma), the
# default task coordinates and the default free ones. A chain coordinate that is neither a
# task nor a free coordinate is held at 0 and dropped from the pose.
PRESETS = {
    # 6 DoF: T(x, y, z) Rx(alpha) Ry(beta) Rz(gamma), rotations about the moving axes
    "xyz-rpy": (["tx x", "ty y", "tz z", "rx alpha", "ry beta", "rz gamma"],
                ["x", "y", "z", "alpha", "beta", "gamma"], []),
    # five-axis style (pkmt5): T(x, y, z) Ry(beta) Rx(alpha) Rz(gamma), the spin gamma free
    "xyz-ab": (["tx x", "ty y", "tz z", "ry beta", "rx alpha", "rz gamma"],
               ["x", "y", "z", "alpha", "beta"], ["gamma"]),
    # translations; orientation identity unless some angles are listed as free
    "xyz": (["tx x", "ty y", "tz z", "ry beta", "rx alpha", "rz gamma"],
            ["x", "y", "z"], []),
}
_ANGLES = {"alpha", "beta", "gamma"}


def _task_spec(task: dict):
    """(coordinates, kinds, pose items, free) of ``[task]``, explicit or from a preset."""
    if "preset" not in task:
        coords = list(_req(task, "coordinates", "task"))
        kinds = list(_req(task, "kinds", "task"))
        return coords, kinds, list(_req(task, "pose", "task")), list(task.get("free", []))
    preset = task["preset"]
    if preset not in PRESETS:
        raise ModelError(f"task.preset: unknown preset {preset!r} (known: "
                         f"{', '.join(PRESETS)})")
    for key in ("pose", "kinds"):
        if key in task:
            raise ModelError(f"task.{key}: give either 'preset' or '{key}', not both (the "
                             f"preset {preset!r} sets the pose and the kinds)")
    chain, coords0, free0 = PRESETS[preset]
    names = [c.split()[1] for c in chain]
    coords = list(task.get("coordinates", coords0))
    free = list(task.get("free", [c for c in free0 if c not in coords]))
    for key, lst in (("coordinates", coords), ("free", free)):
        for c in lst:
            if c not in names:
                raise ModelError(f"task.{key}: {c!r} is not a coordinate of preset {preset!r} "
                                 f"({', '.join(names)})")
    kinds = ["angle" if c in _ANGLES else "length" for c in coords]
    pose = [item for item, c in zip(chain, names) if c in coords or c in free]
    return coords, kinds, pose, free


# --------------------------------------------------------------------------- patterns
def _substitute(obj, i: int):
    """Replace ``{i}`` by the instance number in every string of a limb table."""
    if isinstance(obj, str):
        return obj.replace("{i}", str(i))
    if isinstance(obj, list):
        return [_substitute(v, i) for v in obj]
    if isinstance(obj, dict):
        return {k: _substitute(v, i) for k, v in obj.items()}
    return obj


def _instances(ld: dict) -> int:
    """Instances of one limb table before expansion: its pattern's count, placements or
    values (their agreement is checked on expansion), 1 without a pattern."""
    pat = ld.get("pattern")
    if not isinstance(pat, dict):
        return 1
    c = pat.get("count")
    if isinstance(c, int) and not isinstance(c, bool):
        return max(c, 1)
    values = pat.get("values")
    lists = [pat.get("placements"), *(values.values() if isinstance(values, dict) else ())]
    return max([len(v) for v in lists if isinstance(v, list)] + [1])


def _check_element_count(limb_defs: list) -> None:
    """Refuse, before any pattern is expanded, a model of more than ``MAX_ELEMENTS``
    frames or ``MAX_ERRORS`` named errors: estimated from every limb's joints (U, S, C
    count 2, 3, 2) times its pattern's instances, mirrors counted as their source."""
    if not isinstance(limb_defs, list):
        return
    by_name = {ld.get("name"): ld for ld in limb_defs if isinstance(ld, dict)}
    total = n_errors = 0
    for li, ld in enumerate(limb_defs):
        if not isinstance(ld, dict):
            continue
        src = by_name.get(ld.get("mirror_of"), ld) if "mirror_of" in ld else ld
        joints = src.get("joint", []) if isinstance(src, dict) else []
        per = sum(max(len(JOINT_TYPES.get(jd.get("type", "fixed"), [])), 1)
                  if isinstance(jd, dict) else 1 for jd in (joints if isinstance(joints, list)
                                                            else []))
        k = _instances(ld)
        n_errors += k * sum(len(jd.get("errors") or []) if isinstance(jd, dict) else 0
                            for jd in (joints if isinstance(joints, list) else []))
        if k > MAX_PATTERN_COUNT:
            name = f" ({ld['name']})" if "name" in ld else ""
            raise ModelError(f"limb[{li}]{name}.pattern: {_short(k)} instances is too many "
                             f"(at most {MAX_PATTERN_COUNT} a pattern)")
        total += per * k
        if total > MAX_ELEMENTS:
            raise ModelError(f"limb: the model would have more than {MAX_ELEMENTS} elements "
                             f"(frames) once its patterns are expanded (limb[{li}] reaches "
                             f"{total}); split it or use fewer instances")
        if n_errors > MAX_ERRORS:
            raise ModelError(f"limb: the model would have more than {MAX_ERRORS} named errors "
                             f"once its patterns are expanded (limb[{li}] reaches {n_errors})")


def _expand_patterns(limb_defs: list, params: dict) -> list:
    """Limb tables with every ``pattern`` expanded into its instances.

    Each instance is the template with ``{i}`` replaced by 1..k in every string, the
    instance parameters (``i`` and the ``values`` table) bound for its expressions
    (``_params``), and its placement (``_place``, a 4x4 transform in base axes for
    base-rooted frames and in EE axes for EE-rooted frames).
    """
    out = []
    for li, ld in enumerate(limb_defs):
        if not isinstance(ld, dict) or "pattern" not in ld:
            out.append(ld)
            continue
        where = f"limb[{li}]" + (f" ({ld['name']})" if "name" in ld else "") + ".pattern"
        pat = ld["pattern"]
        placements = pat.get("placements")
        values = pat.get("values", {})
        if not isinstance(values, dict):
            raise ModelError(f"{where}.values: expected a table name -> list of values")
        counts = {}
        if "count" in pat:
            c = pat["count"]
            if isinstance(c, bool) or not isinstance(c, int) or c < 1:
                raise ModelError(f"{where}.count: expected an integer >= 1, got {_short(c)}")
            counts["count"] = c
        if placements is not None:
            if not isinstance(placements, list) or not placements:
                raise ModelError(f"{where}.placements: expected a list of placements")
            counts["placements"] = len(placements)
        for k, v in values.items():
            if not isinstance(v, list):
                raise ModelError(f"{where}.values.{k}: expected a list, one value per instance")
            counts[f"values.{k}"] = len(v)
        if not counts:
            raise ModelError(f"{where}: give 'count', 'placements' or 'values'")
        for key, c in counts.items():
            if c > MAX_PATTERN_COUNT:
                raise ModelError(f"{where}.{key}: {_short(c)} instances is too many (at most "
                                 f"{MAX_PATTERN_COUNT} a pattern)")
        if len(set(counts.values())) != 1:
            raise ModelError(f"{where}: the instance counts disagree ("
                             + ", ".join(f"{k} {v}" for k, v in counts.items()) + ")")
        k = next(iter(counts.values()))
        if "axis" in pat and placements is not None:
            raise ModelError(f"{where}: give either 'axis' (a rotation pattern) or "
                             f"'placements', not both")
        if "angle" in pat and "axis" not in pat:
            raise ModelError(f"{where}.angle: a rotation pattern needs 'axis'")
        for name in ["i", *values]:
            if name in params:
                raise ModelError(f"{where}.values: instance parameter {name!r} would hide the "
                                 f"parameter of the same name")
        if "{i}" not in str(ld.get("name", "")):
            raise ModelError(f"{where}: the limb name must contain '{{i}}' (e.g. 'L{{i}}') so "
                             f"that every instance gets its own name")
        template = {key: v for key, v in ld.items() if key != "pattern"}
        for i in range(1, k + 1):
            inst = _substitute(template, i)
            wi = f"{where} (instance {i})"
            ip = {"i": float(i)}
            for name, vals in values.items():
                ip[name] = evaluate(_substitute(vals[i - 1], i), {**params, **ip},
                                    f"{wi}.values.{name}")
            allp = {**params, **ip}
            Tp = np.eye(4)
            if "axis" in pat:
                axis = _axis(pat["axis"], allp, f"{where}.axis")
                step = (float(evaluate(pat["angle"], allp, f"{where}.angle"))
                        if "angle" in pat else 2 * math.pi / k)
                Tp[:3, :3] = screw.rot_axis(axis, (i - 1) * step)
            elif placements is not None:
                pd = _substitute(placements[i - 1], i)
                wp = f"{where}.placements[{i - 1}]"
                Tp = screw.make_transform(_rotation(pd, allp, wp),
                                          _vec3(pd.get("origin", [0, 0, 0]), allp,
                                                f"{wp}.origin"))
            inst["_params"] = ip
            inst["_place"] = Tp
            out.append(inst)
    return out


# --------------------------------------------------------------------------- tolerances
#: mm, rad: the tolerance of an error the model file gives none for (0.1 mm, 0.1 deg);
#: the one source of the defaults of the model, the analyses and the allocation
DEFAULT_TOLERANCES = {"length": 0.1, "angle": math.radians(0.1)}
#: The largest tolerance a ``[tolerances]`` entry may give, in the table's units (mm, deg)
MAX_TOLERANCE = {"length": _MAX_TOL["length"], "angle": math.degrees(_MAX_TOL["angle"])}


def default_tolerances(kinds) -> np.ndarray:
    """The default tolerances (n,) of errors of these kinds ("length" / "angle"), mm / rad."""
    return np.array([DEFAULT_TOLERANCES[k] for k in kinds], dtype=float)


def by_error_name(names, values, what: str):
    """(index, name, value) for each item of the mapping ``values`` (error name -> value),
    in its order; an unknown name raises InputError naming ``what`` and the name."""
    index = {nm: i for i, nm in enumerate(names)}
    for nm, value in values.items():
        if nm not in index:
            raise InputError(f"{what}: unknown error name {nm!r}")
        yield index[nm], nm, value


def _tolerance_table(table, names, kinds, strict: bool) -> np.ndarray:
    """``[tolerances]``: error name or glob -> value (mm for lengths, deg for angles), in
    file order (a later entry overrides an earlier one). Returns mm / rad per error.
    ``strict``: an entry that matches no error is refused (the named set)."""
    tol = default_tolerances(kinds)
    if table is None:
        return tol
    if not isinstance(table, dict):
        raise ModelError("tolerances: expected a table of error name (or glob) = value")
    for key, value in table.items():
        where = f"tolerances.{key}" if "*" not in key and "?" not in key else f"tolerances.{key!r}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ModelError(f"{where}: expected a number (mm or deg), got {value!r}")
        v = _number(value, where) if isinstance(value, int) else float(value)
        if not math.isfinite(v) or v < 0:
            raise ModelError(f"{where}: a tolerance must be finite and >= 0, got {v}")
        hits = [j for j, n in enumerate(names) if fnmatch.fnmatchcase(n, key)]
        for j in hits:
            bound = MAX_TOLERANCE[kinds[j]]
            if v > bound:
                unit = "deg" if kinds[j] == "angle" else "mm"
                raise ModelError(f"{where}: {v:g} {unit} is not a plausible tolerance of the "
                                 f"{kinds[j]} error {names[j]!r} (at most {bound:g} {unit})")
        if not hits and strict:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ModelError(f"{where}: matches no error of the model{hint}")
        for j in hits:
            tol[j] = math.radians(v) if kinds[j] == "angle" else v
    return tol


#: Checks run on every loaded model after the actuator count (``check=True``). The
#: layers above the model cannot be imported here (they import this module): the package
#: sets them by a plain call, ``set_load_checks(sanity.check_home_rank)`` in __init__.
LOAD_CHECKS: list[Callable[["Model"], None]] = []


def set_load_checks(*checks: Callable[["Model"], None]) -> None:
    """The checks every load runs after the actuator count (replacing any before)."""
    LOAD_CHECKS[:] = checks


#: characters a name may not start with: a spreadsheet reads such a CSV cell as a formula
#: (OWASP CSV injection); and characters that would split a CSV cell or line
_FORMULA_START = ("=", "+", "-", "@")
_CSV_BREAKERS = (",", '"', "\t", "\r", "\n")


def _check_names(m: "Model") -> None:
    """Every limb, element, joint, error and task name is safe as a CSV cell and header."""
    groups = (("limb", [lb.name for lb in m.limbs]), ("element", [e.name for e in m.elements]),
              ("joint", m.joint_names), ("error", m.error_names), ("task coordinate",
                                                                     m.task_names))
    for what, names in groups:
        for n in names:
            if not n or n.startswith(_FORMULA_START) or any(c in n for c in _CSV_BREAKERS):
                raise ModelError(f"model {m.name!r}: the {what} name {n!r} is not allowed: "
                                 f"names may not be empty, start with = + - @ (a spreadsheet "
                                 f"reads such a cell as a formula) or hold a comma, quote, "
                                 f"tab or line break")


def _check_dof(m: "Model") -> None:
    """Names, actuators against task DoF, then the registered checks (J_x rank at home)."""
    _check_names(m)
    n_task = len(m.task_names)
    if m.n_actuators != n_task:
        raise ModelError(f"model {m.name!r}: {m.n_actuators} actuators for {n_task} task "
                         f"degrees of freedom ({', '.join(m.task_names)}): they must be equal")
    for check in LOAD_CHECKS:
        check(m)


def _build(raw: dict, source: str, error_set: str) -> Model:
    """Build a Model from a parsed model file, table by table (lengths in mm, angles in rad)."""
    if error_set not in ("named", "complete"):
        raise ModelError(f"error_set must be 'named' or 'complete', got {error_set!r}")
    _check_all_keys(raw)
    machine = raw.get("machine", {})
    params: dict[str, Any] = {}
    for k, v in raw.get("parameters", {}).items():
        params[k] = evaluate(v, params, f"parameters.{k}")
    task = _task_table(_req(raw, "task", "model"), params)
    ws = _req(raw, "workspace", "model")
    lower, upper, home = _workspace_table(ws, task.coords, task.kinds, params)
    acc = _limb_tables(_req(raw, "limb", "model"), params)
    elements, errors = _final_errors(acc)
    if error_set == "complete":
        errors, elements = _complete_errors(elements)
    if not acc.actuated:
        raise ModelError("model: no joint is actuated (set actuated = true on the actuators)")
    return _assemble(raw, source, error_set, params, task, (ws, lower, upper, home),
                     acc, elements, errors)


@dataclass(frozen=True)
class _TaskSpec:
    """The [task] table read: coordinates, their kinds, the pose motions, free coordinates."""
    coords: list
    kinds: list
    pose_spec: list
    free: list
    free_init: list
    hook: Any


def _task_table(task: dict, params: dict) -> _TaskSpec:
    """``[task]``: coordinates and kinds, free coordinates, the pose as motions."""
    coords, kinds, pose_items, free = _task_spec(task)
    if len(kinds) != len(coords):
        raise ModelError("task.kinds: must have one kind per coordinate")
    for i, k in enumerate(kinds):
        if k not in ("angle", "length"):
            raise ModelError(f"task.kinds[{i}]: must be 'angle' or 'length', got {k!r}")
    for c in free:
        if c in coords:
            raise ModelError(f"task.free: {c!r} is already a task coordinate")
    free_init = [float(evaluate(v, params, f"task.free_init[{i}]"))
                 for i, v in enumerate(task.get("free_init", [0.0] * len(free)))]
    if len(free_init) != len(free):
        raise ModelError(f"task.free_init: expected {len(free)} value(s), one per free "
                         f"coordinate, got {len(free_init)}")
    pose_spec = []
    for i, item in enumerate(pose_items):
        parts = str(item).split(None, 1)
        if len(parts) != 2 or parts[0] not in MOTIONS:
            raise ModelError(f"task.pose[{i}]: expected '<tx|ty|tz|rx|ry|rz> <coordinate>', "
                             f"got {item!r}")
        arg = parts[1].strip()
        if arg in coords or arg in free:
            pose_spec.append((MOTIONS.index(parts[0]), arg))
        else:
            pose_spec.append((MOTIONS.index(parts[0]),
                              float(evaluate(arg, params, f"task.pose[{i}]"))))
    used = {a for _, a in pose_spec if isinstance(a, str)}
    for c in coords + free:
        if c not in used:
            raise ModelError(f"task.pose: coordinate {c!r} is not used by any motion")
    hook = _load_hook(task.get("hook"), "task.hook")
    return _TaskSpec(coords, kinds, pose_spec, free, free_init, hook)


def _workspace_table(ws: dict, coords, kinds, params: dict):
    """``[workspace]``: one [min, max] per task coordinate and the home pose.
    Returns (lower, upper, home)."""
    lower, upper = [], []
    for c in coords:
        rng = _req(ws, c, "workspace")
        if not (isinstance(rng, list) and len(rng) == 2):
            raise ModelError(f"workspace.{c}: expected [min, max]")
        lo, hi = (float(evaluate(v, params, f"workspace.{c}")) for v in rng)
        if not lo <= hi:
            raise ModelError(f"workspace.{c}: min {lo} is above max {hi}")
        lower.append(lo)
        upper.append(hi)
    home = evaluate(_req(ws, "home", "workspace"), params, "workspace.home")
    home = np.atleast_1d(np.asarray(home, dtype=float))
    if home.shape != (len(coords),):
        raise ModelError(f"workspace.home: expected {len(coords)} values")
    _warn_workspace(coords, kinds, np.array(lower), np.array(upper), home, ws)
    return lower, upper, home


@dataclass
class _Tables:
    """What the limbs add up to while they are read, in file order."""
    elements: list = field(default_factory=list)
    limbs: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    joint_names: list = field(default_factory=list)
    actuated: list = field(default_factory=list)
    # (element index, k-th slot of it) -> full error name, to renumber the slots at the end
    slot_names: dict = field(default_factory=dict)


@dataclass
class _LimbState:
    """One limb being read: its names, mirror matrix S, parameters, placement and parts."""
    li: int
    lname: str
    where: str
    S: Any
    lp: dict
    place: Any
    local: dict = field(default_factory=dict)
    elems: list = field(default_factory=list)
    joints: list = field(default_factory=list)
    errs: list = field(default_factory=list)


def _limb_tables(limb_defs, params: dict) -> _Tables:
    """``[[limb]]``: expand patterns, resolve mirrors, read every limb's joints and errors."""
    if not isinstance(limb_defs, list) or not limb_defs:
        raise ModelError("limb: at least one [[limb]] is required")
    _check_element_count(limb_defs)
    limb_defs = _expand_patterns(limb_defs, params)
    by_name = {}
    for li, ld in enumerate(limb_defs):
        ln = _req(ld, "name", f"limb[{li}]")
        if ln in by_name:
            raise ModelError(f"limb[{li}].name: duplicate limb name {ln!r}")
        by_name[ln] = ld
    acc = _Tables()
    for li, ld in enumerate(limb_defs):
        _read_limb(li, ld, by_name, params, acc)
    return acc


def _read_limb(li: int, ld: dict, by_name: dict, params: dict, acc: _Tables) -> None:
    """Read one limb (a mirror reads its source through the plane S) into ``acc``."""
    lname = ld["name"]
    where_l = f"limb[{li}] ({lname})"
    S = None
    src = ld
    if "mirror_of" in ld:
        other = ld["mirror_of"]
        if other not in by_name or other == lname:
            raise ModelError(f"{where_l}.mirror_of: unknown limb {other!r}")
        src = by_name[other]
        if "mirror_of" in src:
            raise ModelError(f"{where_l}.mirror_of: {other!r} is itself a mirror")
        S = _mirror_matrix(ld.get("plane", "xz"), f"{where_l}.plane")
    jdefs = _req(src, "joint", where_l)
    # a pattern instance's own parameters (``i``, ``values``) and placement
    st = _LimbState(li, lname, where_l, S, {**params, **src.get("_params", {})},
                    src.get("_place"))
    for ji, jd in enumerate(jdefs):
        _read_joint(ji, jd, st, acc)
    perm = _error_order(src.get("order"), st)
    acc.errors.extend(st.errs[p] for p in perm)
    closures = _closures(src.get("closure", []), st)
    ldoc = ld.get("doc", src.get("doc", ""))
    if not isinstance(ldoc, str):
        raise ModelError(f"{where_l}.doc: expected a string")
    acc.limbs.append(Limb(lname, tuple(st.elems), tuple(closures), tuple(st.joints),
                          ld.get("mirror_of"), ldoc))


def _joint_parent(jd: dict, where: str, st: _LimbState) -> int:
    """The element a joint hangs on: the previous one by default, base, ee or a named one."""
    parent_name = jd.get("parent", None)
    if parent_name is None:
        return st.elems[-1] if st.elems else BASE
    if parent_name == "base":
        return BASE
    if parent_name == "ee":
        return EE
    if parent_name in st.local:
        return st.local[parent_name]
    raise ModelError(f"{where}.parent: missing parent {parent_name!r} (it must be "
                     f"'base', 'ee' or an earlier joint of limb {st.lname!r})")


def _joint_placement(jd: dict, where: str, parent: int, st: _LimbState) -> np.ndarray:
    """The joint's 4x4 placement in its parent (mm), with pattern placement and mirror."""
    origin = _vec3(jd.get("origin", [0, 0, 0]), st.lp, f"{where}.origin")
    Rp = _rotation(jd, st.lp, where)
    if st.place is not None and parent in (BASE, EE):
        # a pattern instance: its root frames are placed by the instance placement
        origin = st.place[:3, :3] @ origin + st.place[:3, 3]
        Rp = st.place[:3, :3] @ Rp
    P = screw.make_transform(Rp, origin)
    if st.S is not None:
        P = screw.make_transform(st.S @ Rp @ st.S, st.S @ origin)
    return P


def _read_joint(ji: int, jd: dict, st: _LimbState, acc: _Tables) -> None:
    """One ``[[limb.joint]]``: one element per elementary motion (a fixed joint has one)."""
    where = f"{st.where}.joint[{ji}]"
    jname = _req(jd, "name", where)
    where = f"{st.where}.joint[{ji}] ({jname})"
    jtype = jd.get("type", "fixed")
    if jtype not in JOINT_TYPES:
        raise ModelError(f"{where}.type: unknown joint type {jtype!r} "
                         f"(known: {', '.join(JOINT_TYPES)})")
    if jname in st.local:
        raise ModelError(f"{where}.name: duplicate name {jname!r} in limb {st.lname!r}")
    parent = _joint_parent(jd, where, st)
    P = _joint_placement(jd, where, parent, st)
    sub = JOINT_TYPES[jtype]
    if jtype in ("U", "S", "C"):
        axes_spec = jd.get("axes_of_motion", {"U": ["x", "y"], "S": ["x", "y", "z"],
                                              "C": ["z", "z"]}[jtype])
    else:
        axes_spec = [jd.get("axis", "z")] if sub else []
    if len(axes_spec) != len(sub):
        raise ModelError(f"{where}.axes_of_motion: {jtype} needs {len(sub)} axes")
    inits = jd.get("init", 0.0)
    inits = inits if isinstance(inits, list) else [inits] * max(len(sub), 1)
    if len(inits) != max(len(sub), 1):
        raise ModelError(f"{where}.init: expected {len(sub)} initial values")
    act = bool(jd.get("actuated", False))
    if act and sub != ["P"] and sub != ["R"]:
        raise ModelError(f"{where}.actuated: only one-DoF R or P joints can be actuated")
    slot_specs = _error_specs(jd.get("errors", []), where, st)

    names = [jname] if len(sub) <= 1 else [f"{jname}.{i + 1}" for i in range(len(sub))]
    for si, (ename_, kind_) in enumerate(zip(names, sub if sub else ["fixed"])):
        full = f"{st.lname}.{ename_}"
        idx = len(acc.elements)
        axis = (np.zeros(3) if kind_ == "fixed"
                else _axis(axes_spec[si], st.lp, f"{where}.axis"))
        if st.S is not None and kind_ != "fixed":
            axis = st.S @ axis if kind_ == "P" else -(st.S @ axis)
        jidx = -1
        if kind_ != "fixed":
            jidx = len(acc.joint_names)
            acc.joint_names.append(full)
            st.joints.append(jidx)
            if act:
                acc.actuated.append(jidx)
        # the joint's error motions sit on its first element
        slots = _attach_errors(slot_specs, idx, st, acc) if si == 0 else ()
        acc.elements.append(Element(
            name=full, limb=st.li, parent=parent, kind=kind_, axis=axis,
            placement=P if si == 0 else np.eye(4), slots=slots, joint=jidx, actuated=act,
            init=float(evaluate(inits[si], st.lp, f"{where}.init")) if kind_ != "fixed"
            else 0.0, doc=str(jd.get("doc", ""))))
        st.local[ename_] = idx
        st.elems.append(idx)
        parent = idx
    st.local[jname] = st.elems[-1]


def _error_specs(specs: list, where: str, st: _LimbState) -> list:
    """A joint's ``errors``, in application order: (full name, kind, motion index, sign,
    doc). A mirror flips signs: v -> S v, w -> -S w (reflections flip rotations)."""
    out = []
    for ei, es in enumerate(specs):
        w = f"{where}.errors[{ei}]"
        ename = _req(es, "name", w)
        motion = _req(es, "motion", w)
        if motion not in MOTIONS:
            raise ModelError(f"{w}.motion: must be one of {', '.join(MOTIONS)}, "
                             f"got {motion!r}")
        if "kind" not in es:
            raise ModelError(f"{w} ({ename}): unit kind missing: add kind = "
                             f"'{'angle' if motion[0] == 'r' else 'length'}'")
        kind = es["kind"]
        expect = "angle" if motion[0] == "r" else "length"
        if kind != expect:
            raise ModelError(f"{w} ({ename}).kind: motion {motion!r} is "
                             f"{'an' if expect == 'angle' else 'a'} {expect} error, "
                             f"not {kind!r}")
        sign = es.get("sign", 1.0)
        if isinstance(sign, bool) or not isinstance(sign, (int, float)) or \
                sign not in (1, -1):
            raise ModelError(f"{w} ({ename}).sign: must be +1 or -1")
        sign = float(sign)
        mi = MOTIONS.index(motion)
        if st.S is not None:
            k = mi % 3
            sign *= st.S[k, k] if mi < 3 else -st.S[k, k]
        doc = es.get("doc", "")
        if not isinstance(doc, str):
            raise ModelError(f"{w} ({ename}).doc: expected a string")
        out.append((f"{st.lname}.{ename}", kind, mi, sign, doc))
    return out


def _attach_errors(slot_specs: list, idx: int, st: _LimbState, acc: _Tables) -> tuple:
    """Record element ``idx``'s errors in the limb; return its slots, numbered in
    application order (``_final_errors`` renumbers them in the final order)."""
    eidx0 = len(acc.errors) + len(st.errs)
    slots = []
    for k, (en, ek, mi, sg, dc) in enumerate(slot_specs):
        st.errs.append(ErrorDef(en, ek, idx, mi, sg, dc))
        slots.append(ErrorSlot(eidx0 + k, mi, sg))
        acc.slot_names[(idx, k)] = en
    return tuple(slots)


def _error_order(order, st: _LimbState) -> list:
    """``limb.order``: the permutation of the limb's errors it asks for (identity if absent)."""
    if order is None:
        return list(range(len(st.errs)))
    if not isinstance(order, list) or not all(isinstance(o, str) for o in order):
        raise ModelError(f"{st.where}.order: expected a list of error names")
    names_here = [e.name.split(".", 1)[1] for e in st.errs]
    if sorted(order) != sorted(names_here) or len(set(order)) != len(order):
        missing = set(names_here) - set(order)
        extra = set(order) - set(names_here)
        raise ModelError(f"{st.where}.order: must list each error of the limb once "
                         f"(missing: {sorted(missing)}, unknown: {sorted(extra)})")
    pos = {n: i for i, n in enumerate(names_here)}
    return [pos[n] for n in order]


def _closures(cdefs: list, st: _LimbState) -> list:
    """``[[limb.closure]]``: pairs of the limb's frames (element indices) made to coincide."""
    if not cdefs:
        raise ModelError(f"{st.where}: dangling limb: no [[limb.closure]] ties it to the ee")
    closures = []
    for ci, cd in enumerate(cdefs):
        wc = f"{st.where}.closure[{ci}]"
        pair = []
        for key in ("a", "b"):
            n = _req(cd, key, wc)
            if n not in st.local:
                raise ModelError(f"{wc}.{key}: dangling loop: no joint or frame {n!r} in "
                                 f"limb {st.lname!r}")
            pair.append(st.local[n])
        if pair[0] == pair[1]:
            raise ModelError(f"{wc}: closes a frame on itself")
        closures.append(tuple(pair))
    return closures


def _final_errors(acc: _Tables):
    """Check error names are unique and renumber the slots, numbered in application
    order, in the final error order. Returns (elements, errors)."""
    errors = acc.errors
    seen = set()
    for e in errors:
        if e.name in seen:
            raise ModelError(f"duplicate error name {e.name!r}")
        seen.add(e.name)
    final = {(e.element, e.motion, e.name): i for i, e in enumerate(errors)}
    elements = [_replace(el, slots=tuple(
        ErrorSlot(final[(i, s.motion, acc.slot_names[(i, k)])], s.motion, s.sign)
        for k, s in enumerate(el.slots))) for i, el in enumerate(acc.elements)]
    _check_connectivity(elements, acc.limbs)
    return elements, errors


def _assemble(raw, source, error_set, params, task: _TaskSpec, workspace, acc: _Tables,
              elements, errors) -> Model:
    """The remaining tables (points, tolerances, tool, shape, limits, scale) and the Model."""
    ws, lower, upper, home = workspace
    machine = raw.get("machine", {})
    name = machine.get("name", Path(source).stem)
    points = {k: _vec3(v, params, f"points.{k}") for k, v in raw.get("points", {}).items()}
    tol = _tolerance_table(raw.get("tolerances"), [e.name for e in errors],
                           [e.kind for e in errors], strict=error_set == "named")
    tool, tool_name = _tool_point(raw.get("tool"), params)
    shape, round_ = _workspace_shape(ws, task.coords, task.kinds, lower, upper)
    limits = _limit_table(raw.get("limits"), acc.joint_names, elements, params)
    scale = _length_scale(machine.get("length_scale"), elements)
    return Model(
        name=name, title=machine.get("title", name), parameters=params,
        elements=tuple(elements), limbs=tuple(acc.limbs), n_joints=len(acc.joint_names),
        actuated=tuple(acc.actuated), joint_names=tuple(acc.joint_names),
        errors=tuple(errors), error_set=error_set, task_names=tuple(task.coords),
        task_kinds=tuple(task.kinds), pose_spec=tuple(task.pose_spec),
        free_names=tuple(task.free), free_init=tuple(task.free_init),
        workspace_lower=np.array(lower), workspace_upper=np.array(upper), home=home,
        task_hook=task.hook, ik_hook=_load_hook(raw.get("ik", {}).get("hook"), "ik.hook"),
        points=points, length_scale=float(scale), source=source, raw=raw, tolerances=tol,
        reference=str(machine.get("reference", "")), tool=tool, tool_name=tool_name,
        limits=limits, workspace_shape=shape, workspace_round=round_)


def _workspace_shape(ws: dict, coords, kinds, lower, upper):
    """``[workspace] shape``: "box" (default), "cylinder" (``axis`` = the length coordinate
    along it, default "z"; the section is the disc inscribed in the box of the other two of
    x, y, z) or "sphere" (the ball inscribed in the box of x, y, z). The round coordinates
    must be lengths with equal ranges. Returns (shape, indices of the round coordinates)."""
    shape = ws.get("shape", "box")
    if shape not in ("box", "cylinder", "sphere"):
        raise ModelError(f"workspace.shape: expected 'box', 'cylinder' or 'sphere', got "
                         f"{shape!r}")
    if "axis" in ws and shape != "cylinder":
        raise ModelError("workspace.axis: only a cylinder has an axis")
    if shape == "box":
        return "box", ()
    if shape == "cylinder":
        axis = ws.get("axis", "z")
        if axis not in ("x", "y", "z"):
            raise ModelError(f"workspace.axis: expected 'x', 'y' or 'z', got {axis!r}")
        names = [c for c in ("x", "y", "z") if c != axis]
    else:
        names = ["x", "y", "z"]
    for c in names:
        if c not in coords or kinds[coords.index(c)] != "length":
            raise ModelError(f"workspace.shape: a {shape} needs the length coordinate {c!r} "
                             f"(task coordinates: {', '.join(coords)})")
    idx = tuple(coords.index(c) for c in names)
    half = [(upper[i] - lower[i]) / 2 for i in idx]
    if not np.allclose(half, half[0], rtol=1e-9):
        raise ModelError(f"workspace.shape: the {shape} is inscribed in the box, so "
                         f"{', '.join(names)} need equal ranges (half-widths "
                         f"{', '.join(f'{h:g}' for h in half)} mm)")
    return shape, idx


def _tool_point(table, params) -> tuple[np.ndarray, str]:
    """``[tool]``: ``point = [x, y, z]`` (EE axes, mm, expressions allowed) and an optional
    ``name``. Without the table the point is O', the EE origin."""
    if table is None:
        return np.zeros(3), "O'"
    if "point" not in table:
        raise ModelError("tool: missing required field 'point' ([x, y, z], mm, EE axes)")
    r = _vec3(table["point"], params, "tool.point")
    name = table.get("name", "tool")
    if not isinstance(name, str) or not name:
        raise ModelError(f"tool.name: expected a non-empty string, got {name!r}")
    return r, ("O'" if not np.any(r) else name)


def _limit_table(table, joint_names, elements, params) -> np.ndarray:
    """``[limits]``: joint name (or glob) -> [min, max], mm for P joints and deg for R joints
    (as ``[tolerances]``), in file order (a later entry overrides an earlier one). Returns
    (n_joints, 2) in mm / rad, -inf / +inf where no entry applies. An entry that matches
    no joint is refused, with the closest name."""
    n = len(joint_names)
    lim = np.tile([-np.inf, np.inf], (n, 1))
    if table is None:
        return lim
    if not isinstance(table, dict):
        raise ModelError("limits: expected a table of joint name (or glob) = [min, max]")
    kind = {e.joint: e.kind for e in elements if e.joint >= 0}
    for key, value in table.items():
        where = f"limits.{key}" if "*" not in key and "?" not in key else f"limits.{key!r}"
        if not (isinstance(value, list) and len(value) == 2):
            raise ModelError(f"{where}: expected [min, max] (mm or deg), got {value!r}")
        # numbers or expressions of the parameters: a stroke may follow the geometry
        lo, hi = (float(evaluate(v, params, where)) for v in value)
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise ModelError(f"{where}: min {lo} must be below max {hi}")
        hits = [j for j, nm in enumerate(joint_names) if fnmatch.fnmatchcase(nm, key)]
        if not hits:
            close = difflib.get_close_matches(key, list(joint_names), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ModelError(f"{where}: matches no joint of the model{hint}")
        for j in hits:
            lim[j] = np.radians([lo, hi]) if kind[j] == "R" else (lo, hi)
    return lim


def _length_scale(scale, elements) -> float:
    """``[machine] length_scale`` (mm, finite, > 0), or the largest placement origin."""
    if scale is None:
        return max([np.linalg.norm(e.placement[:3, 3]) for e in elements] + [1.0])
    if isinstance(scale, bool) or not isinstance(scale, (int, float)):
        raise ModelError(f"machine.length_scale: expected a number (mm), got {scale!r}")
    scale = _number(scale, "machine.length_scale")
    if scale <= 0:
        raise ModelError(f"machine.length_scale: must be > 0 (mm), got {scale:g}")
    return scale


def _warn_workspace(coords, kinds, lower, upper, home, ws: dict) -> None:
    """PkmWarning for a workspace that is accepted but probably not meant: an angle bound
    beyond one turn (degrees written as rad: ``phi = [-10, 10]`` is +-573 deg), a home pose
    outside the box."""
    for c, k, lo, hi in zip(coords, kinds, lower, upper):
        if k == "angle" and max(abs(lo), abs(hi)) > 2 * math.pi:
            given = ws[c]
            hint = ", ".join(f'"{v}*deg"' if isinstance(v, (int, float)) else repr(v)
                             for v in given)
            warnings.warn(f"workspace.{c}: [{lo:g}, {hi:g}] rad is [{math.degrees(lo):.0f}, "
                          f"{math.degrees(hi):.0f}] deg, more than one turn; angles are in "
                          f"rad: for degrees write [{hint}]", PkmWarning, stacklevel=4)
    out = [(c, k, h, lo, hi) for c, k, h, lo, hi in zip(coords, kinds, home, lower, upper)
           if not lo - 1e-9 * (1 + abs(lo)) <= h <= hi + 1e-9 * (1 + abs(hi))]
    if out:
        c, k, h, lo, hi = out[0]
        f, unit = (math.degrees, "deg") if k == "angle" else ((lambda v: v), "mm")
        warnings.warn(f"workspace.home: {c} = {f(h):.6g} {unit} is outside the workspace "
                      f"[{f(lo):.6g}, {f(hi):.6g}] {unit}"
                      + (f" ({len(out)} coordinates are outside)" if len(out) > 1 else ""),
                      PkmWarning, stacklevel=4)


def _replace(el: Element, **kw) -> Element:
    d = {f: getattr(el, f) for f in el.__dataclass_fields__}
    d.update(kw)
    return Element(**d)


def _check_connectivity(elements: list[Element], limbs: list[Limb]) -> None:
    """Every limb must tie the base to the end-effector through its closures."""
    for limb in limbs:
        def root(i):
            while i >= 0:
                i = elements[i].parent
            return i
        roots = {root(a) for a, b in limb.closures} | {root(b) for a, b in limb.closures}
        if EE not in roots or BASE not in roots:
            raise ModelError(f"limb {limb.name!r}: dangling loop: its closures do not connect "
                             f"the base to the ee (close a base-rooted joint on a frame whose "
                             f"parent is 'ee')")


def _complete_errors(elements: list[Element]):
    """Six error components (tx..rz) on every element's placement, named ``<elem>.<motion>``."""
    errors, out = [], []
    for i, el in enumerate(elements):
        slots = []
        for mi, m in enumerate(MOTIONS):
            slots.append(ErrorSlot(len(errors), mi, 1.0))
            errors.append(ErrorDef(f"{el.name}.{m}", "angle" if mi >= 3 else "length",
                                   i, mi, 1.0))
        out.append(_replace(el, slots=tuple(slots)))
    return errors, out
