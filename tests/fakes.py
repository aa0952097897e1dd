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
