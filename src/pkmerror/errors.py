"""Typed exceptions. Every message names the field, the pose or the limb at fault."""
from __future__ import annotations


class PkmError(Exception):
    """Base class of every error pkmerror raises on purpose."""


class ModelError(PkmError, ValueError):
    """A model file is malformed; the message names the field (e.g. ``limb[1].joint[3].type``)."""


class InputError(PkmError, ValueError):
    """A bad argument to an analysis (negative tolerance, unknown error name, kappa <= 0...)."""


class UnreachablePoseError(PkmError):
    """A pose outside the workspace or not reachable by a limb.

    Attributes: ``limb`` (name or None), ``indices`` (flat indices of the offending poses).
    """

    def __init__(self, message: str, limb: str | None = None, indices=None):
        super().__init__(message)
        self.limb = limb
        self.indices = indices


class ConvergenceError(PkmError):
    """A Newton / Levenberg-Marquardt solve did not converge; ``residual`` is its final size."""

    def __init__(self, message: str, residual=None, indices=None):
        super().__init__(message)
        self.residual = residual
        self.indices = indices


class SingularPoseError(PkmError):
    """J_x is singular (or nearly) at some poses; ``cond`` holds their condition numbers."""

    def __init__(self, message: str, cond=None, indices=None):
        super().__init__(message)
        self.cond = cond
        self.indices = indices


class PkmWarning(UserWarning):
    """A model or input that is accepted but probably not what was meant (an angle bound
    in degrees, a home outside W, ...); the CLI prints it as one ``warning: ...`` line."""


class CalibrationError(PkmError):
    """A calibration failed its consistency test; the message names the likely cause.

    ``calibration`` holds the failed fit (None when refused before fitting, e.g. for
    rotations in the wrong units).
    """

    def __init__(self, message: str, calibration=None):
        super().__init__(message)
        self.calibration = calibration
