"""scripts/check_urdf_import.py on the five-bar of docs/examples: pkmerror's IK against
Pinocchio's placements and against the script's independent IK of the same loops."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pinocchio", reason="the script needs Pinocchio (pin)")
ROOT = Path(__file__).resolve().parents[1]


def test_script_checks_the_fivebar_against_an_independent_ik():
    ex = ROOT / "docs" / "examples"
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_urdf_import.py"),
                        str(ex / "fivebar.urdf"), "--loops", str(ex / "fivebar.yaml"),
                        "--ee", "effector", "--task", "xyz", "--workspace",
                        "x=-60:60,y=420:480", "--poses", "5"],
                       capture_output=True, text=True, timeout=600,
                       env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    nums = lambda pat: [float(v) for v in re.search(pat, r.stdout).groups()]
    gap_p, gap_r, gap_x = nums(r"apart by at most (\S+) mm and (\S+) rad; EE link off the "
                               r"pose by at most (\S+) mm")
    assert max(gap_p, gap_x) < 1e-6 and gap_r < 1e-9
    res, act = nums(r"residual at most (\S+); actuated joints \(.*\) differ from pkmerror's "
                    r"by at most (\S+) ")
    assert res < 1e-8 and act < 1e-8
    assert "is pkmerror's home assembly" in r.stdout
