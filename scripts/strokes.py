"""Actuator strokes of the built-in machines, derived from their geometry.

For each built-in model: the actuator values over W (IK at 4096 Sobol poses and every corner
of the task box), widened by MARGIN of the span on each side and rounded outward (to 5 mm for
prismatic, 1 deg for revolute actuators). Prints the ``[limits]`` table of each model and a
Markdown table. Run: ``python scripts/strokes.py [MODEL ...]``. The model files carry these
numbers (the hexapod, whose six legs are the same actuator, the union of its legs as one
glob, ``"L*.leg"``); docs/machines.md states them (``scripts/gallery.py``).
"""
from __future__ import annotations

import math
import sys
from itertools import product

import numpy as np

import pkmerror as pe
from pkmerror.core import kinematics
from pkmerror.analysis import workspace
from pkmerror.core.model import MACHINES

MARGIN = 0.10


def strokes(m) -> list[tuple[str, str, float, float]]:
    """(actuator, unit, min, max) per actuator: mm for P, deg for R."""
    lo, hi = m.workspace_lower, m.workspace_upper
    corners = np.array(list(product(*zip(lo, hi))), dtype=float)
    X = np.concatenate([workspace.sample(m, 4096, "sobol", 0), corners])
    q = kinematics.solve_ik(m, X, check=False).actuators
    rows = []
    for j, (name, kind) in enumerate(zip(m.actuator_names, m.actuator_kinds)):
        a, b = q[:, j].min(), q[:, j].max()
        if kind == "R":
            a, b = np.degrees([a, b])
        span = max(b - a, 1e-9)
        step = 1.0 if kind == "R" else 5.0
        a = math.floor((a - MARGIN * span) / step) * step
        b = math.ceil((b + MARGIN * span) / step) * step
        rows.append((name, "deg" if kind == "R" else "mm", a, b))
    return rows


def main(names: list[str]) -> None:
    names = names or sorted(p.stem for p in MACHINES.glob("*.toml"))
    table = ["| machine | actuator | stroke |", "|---|---|---|"]
    for name in names:
        m = pe.load_model(name)
        rows = strokes(m)
        print(f"# {name}\n[limits]")
        for a, u, lo, hi in rows:
            print(f'"{a}" = [{lo:g}, {hi:g}]   # {u}')
            table.append(f"| {name} | {a} | {lo:g} to {hi:g} {u} |")
        print()
    print("\n".join(table))


if __name__ == "__main__":
    main(sys.argv[1:])
