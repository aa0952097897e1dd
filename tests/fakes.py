"""A stand-in model for testing the analyses without the mechanics."""
from dataclasses import dataclass, field

import numpy as np

NAMES = ("a1", "a2", "a3", "a0", "l1", "l2", "l3", "l4", "l0")
KINDS = ("angle",) * 4 + ("length",) * 5


@dataclass
class FakeModel:
    name: str = "fake"
    error_names: tuple = NAMES
    error_kinds: tuple = KINDS
    task_names: tuple = ("x", "y", "alpha")
    task_kinds: tuple = ("length", "length", "angle")
    workspace_lower: np.ndarray = field(default_factory=lambda: np.array([-100.0, -50.0, -0.3]))
    workspace_upper: np.ndarray = field(default_factory=lambda: np.array([100.0, 50.0, 0.3]))
    home: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def n_errors(self):
        return len(self.error_names)


# ---- shared helpers of the physics tests (independent of pkmerror's kinematics)
def rx(a):
    """Rotation about x by a (rad), written out."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    """Rotation about y by a (rad), written out."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    """Rotation about z by a (rad), written out."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def uniform(m, n, seed):
    """n poses uniform in the model's workspace box."""
    rng = np.random.default_rng(seed)
    lo, hi = m.workspace_lower, m.workspace_upper
    return lo + rng.random((n, lo.size)) * (hi - lo)


def rel(J, Jref):
    """Largest difference relative to the largest entry of the reference."""
    return float(np.max(np.abs(J - Jref)) / np.max(np.abs(Jref)))
