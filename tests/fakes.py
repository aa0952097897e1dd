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


def interrupted_run(args, started, sig, settle=0.0):
    """Run ``python -m pkmerror *args`` in a subprocess, send it ``sig`` once ``started()``
    is true (plus ``settle`` seconds), and return (returncode, stdout, stderr).

    The child gets SIGINT back at its default (a background shell ignores it, and Python
    would then install no KeyboardInterrupt handler); PYTHONFAULTHANDLER makes a hung child
    print where it hangs when it is sent SIGABRT after 60 s.
    """
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    import pkmerror
    src = str(Path(pkmerror.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=src + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONFAULTHANDLER="1")
    p = subprocess.Popen([sys.executable, "-m", "pkmerror", *args], env=env,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not started():
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 120, "the run never started"
            time.sleep(0.02)
        time.sleep(settle)
        p.send_signal(sig)
        try:
            stdout, stderr = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGABRT)
            raise AssertionError("no exit 60 s after the signal:\n" + p.communicate()[1][-5000:])
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, stdout, stderr


# A 3-PRS with inclined rails whose legs lie flat (J_x singular) at z = 250 mm: the singular-
# pose tests of the error model and the kernels.
_INCLINED_LIMB = '''
[[limb]]
name = "L{n}"
  [[limb.joint]]
  name = "rail"
  parent = "base"
  origin = ["rb*cos({th})", "rb*sin({th})", 0]
  rot = [["z", "{th}"], ["y", "psi"]]
  [[limb.joint]]
  name = "P"
  type = "P"
  actuated = true
  init = 348.0
  errors = [{{ name = "zero", motion = "tz", kind = "length" }}]
  [[limb.joint]]
  name = "R"
  type = "R"
  axis = "y"
  init = "37*deg"
  [[limb.joint]]
  name = "leg"
  origin = [0, 0, "-l"]
  errors = [{{ name = "leg", motion = "tz", sign = -1, kind = "length" }}]
  [[limb.joint]]
  name = "S"
  type = "S"
  rot = [["y", "-82*deg"]]
  [[limb.joint]]
  name = "Sp"
  parent = "ee"
  origin = ["rp*cos({th})", "rp*sin({th})", 0]
  rot = [["z", "{th}"]]
  errors = [{{ name = "S.x", motion = "tx", kind = "length" }}]
  [[limb.closure]]
  a = "S"
  b = "Sp"
'''
INCLINED_PRS = '''
[machine]
name = "prs_inclined"
[parameters]
rb = 300.0
rp = 150.0
l = 400.0
psi = "45*deg"        # rb - rp + l*0 + s*sin(psi) = l at s*cos(psi) = 250: legs horizontal
[task]
coordinates = ["z", "alpha", "beta"]
kinds = ["length", "angle", "angle"]
pose = ["tx x", "ty y", "tz z", "ry beta", "rx alpha", "rz gamma"]
free = ["x", "y", "gamma"]
[workspace]
z = [150, 350]
alpha = ["-10*deg", "10*deg"]
beta = ["-10*deg", "10*deg"]
home = [190, 0, 0]
''' + "".join(_INCLINED_LIMB.format(n=i + 1, th=f"{120 * i}*deg") for i in range(3))
