"""Write docs/examples/pkmt5_pocket.nc: a 5-axis pocket for pkmt5 with tilted passes.

A 160 x 120 mm rectangular pocket, 4 depth levels of 5 mm, zig-zag passes 10 mm apart
written as short G1 moves (5 mm) so the error is predicted densely along the path; levels
1-2 with the spindle vertical, level 3 tilted B = 20 deg, level 4 tilted A = 10 deg,
B = 25 deg. The tool tip (250 mm below O' on the spindle axis, pkmt5's ``tool_tip``)
follows the pocket at every level: the program's X Y Z are pkmt5's task coordinates, the
position of O', so each move is written as O' = tip - R(A, B) r + (0, 0, 250) with
R = Ry(B) Rx(A) and r = (0, 0, -250) mm (what a post-processor for this machine does; the
constant keeps Z = tip depth when the spindle is vertical). ``--origin 0,0,-800`` puts the
program zero at the middle of pkmt5's workspace. Run: ``python scripts/make_pocket.py``
(deterministic).
"""
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "docs" / "examples" / "pkmt5_pocket.nc"
LEVELS = [(-5.0, 0.0, 0.0), (-10.0, 0.0, 0.0), (-15.0, 0.0, 20.0), (-20.0, 10.0, 25.0)]
TOOL = 250.0


def o_prime(x, y, z, a_deg, b_deg):
    """Program X Y Z (O') that put the tool tip at (x, y, z) with the spindle at A, B."""
    a, b = np.radians(a_deg), np.radians(b_deg)
    tip = TOOL * np.array([-np.sin(b) * np.cos(a), np.sin(a), -np.cos(a) * np.cos(b)])
    return np.array([x, y, z]) - tip + np.array([0.0, 0.0, -TOOL])


def fmt(v):
    return f"{v:.3f}".rstrip("0").rstrip(".")


def main() -> None:
    n = 10
    lines = ["%", "(pkmt5 pocket 160 x 120 mm, 4 levels, tilted passes: scripts/make_pocket.py)",
             "G21 G90 ; mm, absolute"]

    def emit(text):
        nonlocal n
        lines.append(f"N{n} {text}")
        n += 10
    emit("G0 X-80 Y-60 Z50 A0 B0 (safe height)")
    for level, (z, a, b) in enumerate(LEVELS, 1):
        lines.append(f"(level {level}: tool tip at depth {z:g}, A{a:g} B{b:g})")
        P = o_prime(-80.0, -60.0, 5.0, a, b)
        emit(f"G0 X{fmt(P[0])} Y{fmt(P[1])} Z{fmt(P[2])} A{a:g} B{b:g}")
        P = o_prime(-80.0, -60.0, z, a, b)
        emit(f"G1 Z{fmt(P[2])} F300")
        for k, y in enumerate(np.arange(-60.0, 60.0 + 1e-9, 10.0)):
            xs = np.arange(-80.0, 80.0 + 1e-9, 5.0)
            for x in (xs if k % 2 == 0 else xs[::-1]):
                P = o_prime(x, y, z, a, b)
                emit(f"G1 X{fmt(P[0])} Y{fmt(P[1])} F1200")
        emit("G0 Z50")
    emit("G0 X0 Y0 Z50 A0 B0")
    lines.append("M30")
    lines.append("%")
    OUT.write_text("\n".join(lines) + "\n")
    print(f"{OUT}: {len(lines)} lines")


if __name__ == "__main__":
    main()
