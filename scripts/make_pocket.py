"""Write docs/examples/pkmt5_pocket.nc: a 5-axis pocket for pkmt5 with tilted passes.

A 160 x 120 mm rectangular pocket, 4 depth levels of 5 mm, zig-zag passes 10 mm apart
written as short G1 moves (5 mm) so the error is predicted densely along the path; levels
1-2 with the spindle vertical, level 3 tilted B = 30 deg, level 4 tilted A = 10 deg,
B = 45 deg. Coordinates: the EE origin O' (mm) relative to a program zero that
``--origin 0,0,-800`` puts at the centre of pkmt5's workspace. Run:
``python scripts/make_pocket.py`` (deterministic).
"""
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "docs" / "examples" / "pkmt5_pocket.nc"
LEVELS = [(-5.0, 0.0, 0.0), (-10.0, 0.0, 0.0), (-15.0, 0.0, 30.0), (-20.0, 10.0, 45.0)]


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
        lines.append(f"(level {level}: Z{z:g} A{a:g} B{b:g})")
        emit(f"G0 X-80 Y-60 Z5 A{a:g} B{b:g}")
        emit(f"G1 Z{z:g} F300")
        for k, y in enumerate(np.arange(-60.0, 60.0 + 1e-9, 10.0)):
            xs = np.arange(-80.0, 80.0 + 1e-9, 5.0)
            for x in (xs if k % 2 == 0 else xs[::-1]):
                emit(f"G1 X{x:g} Y{y:g} F1200")
        emit("G0 Z50")
    emit("G0 X0 Y0 Z50 A0 B0")
    lines.append("M30")
    lines.append("%")
    OUT.write_text("\n".join(lines) + "\n")
    print(f"{OUT}: {len(lines)} lines")


if __name__ == "__main__":
    main()
