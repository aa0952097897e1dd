"""The EMJM's products over a workspace, without holding the EMJM of every pose.

The variance shares and the tolerance allocation read the EMJM J (6 x n a pose) only
through its column energies, and a pose-error prediction only through the covariance:

    energy_p,i(x) = |J_p,i(x)|^2,  energy_o,i(x) = |J_o,i(x)|^2
    Cov(x) = J(x) diag(sigma^2) J(x)^T      (sigma: the errors' standard deviations)

(J_p the 3 position rows at the tool point, J_o the 3 orientation rows; docs/method.md,
section 2b). :func:`emjm_products` computes them block by block into one reused (chunk, 6,
n) buffer and keeps (N, 2, n) energies and (N, 6, 6) covariances, a third of J and 6/n of
it, in place of the (N, 6, n) EMJM. Units: energy mm^2 (rad^2) per error unit squared; Cov
mm^2, mm rad, rad^2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmerror.core import errormodel, toolpoint
from pkmerror.core import kinematics as kin
from pkmerror.core.model import Model
from pkmerror.core.numeric import real_array
from pkmerror.errors import InputError

__all__ = ["EMJMProducts", "emjm_products", "column_energies"]


@dataclass(frozen=True)
class EMJMProducts:
    """The EMJM's products at N poses: ``energy`` (N, 2, n) the squared column norms of its
    position rows (mm^2 per error unit^2) and orientation rows (rad^2 per error unit^2);
    ``cov`` (N, 6, 6) J diag(sigma^2) J^T (mm^2, mm rad, rad^2) when tolerances were given,
    else None; ``tool`` (3,) the point dp is taken at (EE axes, mm)."""
    energy: np.ndarray
    cov: np.ndarray | None
    tool: np.ndarray


def column_energies(J: np.ndarray) -> np.ndarray:
    """(N, 2, n): |J_p,i|^2 and |J_o,i|^2 of an EMJM J (N, 6, n)."""
    J = np.asarray(J, dtype=float)
    return np.stack([np.einsum("nci,nci->ni", J[:, :3], J[:, :3]),
                     np.einsum("nci,nci->ni", J[:, 3:], J[:, 3:])], axis=1)


def emjm_products(m: Model, X, tolerances=None, *, tool=None, ik=None, chunk: int = 8192,
                  workers: int | None = None, on_singular: str = "raise",
                  limits: str = "raise") -> EMJMProducts:
    """The column energies (and, with ``tolerances``, the covariance J diag(sigma^2) J^T)
    of the EMJM at task poses X (N, n_task) or a Configuration, dp at ``tool`` (EE axes, mm;
    default the model's tool point), ``chunk`` poses at a time into one buffer; ``ik``,
    ``workers``, ``on_singular``, ``limits`` as :func:`pkmerror.core.errormodel.emjm`. ``tolerances`` (n,): the errors'
    standard deviations, mm or rad, finite and >= 0."""
    n, cfg = m.n_errors, None
    if isinstance(X, kin.Configuration):
        cfg = X
    elif ik is not None:
        cfg = kin.configuration(m, X, ik)
    Xf = None if cfg is not None else kin.as_batch(X, len(m.task_names), "X")[0]
    N = cfg.n if cfg is not None else Xf.shape[0]
    s2 = None if tolerances is None else _variances(tolerances, n)
    step = int(chunk)
    if step < 1:
        raise InputError(f"chunk must be >= 1 pose, got {chunk}")
    r = toolpoint.tool_point(m, tool)
    energy = np.empty((N, 2, n))
    cov = None if s2 is None else np.empty((N, 6, 6))
    buf = np.empty((min(step, max(N, 1)), 6, n))
    for s0 in range(0, N, step):
        sl = slice(s0, min(N, s0 + step))
        J = buf[:sl.stop - sl.start]
        # the IK fused into the kernel at O'; solved first where the tool point needs T_ee
        c = cfg.take(sl) if cfg is not None else (kin.solve_ik(m, Xf[sl]) if np.any(r)
                                                   else None)
        errormodel.emjm(m, Xf[sl] if c is None else c, out=J, workers=workers,
                        on_singular=on_singular, limits=limits)
        if np.any(r):
            J[:] = toolpoint.shift(J, c.T_ee, r, axis=-2)
        energy[sl] = column_energies(J)
        if cov is not None:
            cov[sl] = np.einsum("nik,k,njk->nij", J, s2, J, optimize=True)
    return EMJMProducts(energy, cov, r)


def _variances(tolerances, n: int) -> np.ndarray:
    """sigma^2 (n,) of the tolerances (standard deviations), checked."""
    sigma = real_array(tolerances, "tolerances").reshape(-1)
    if sigma.shape != (n,):
        raise InputError(f"expected {n} tolerances, got {sigma.size}")
    bad = ~(np.isfinite(sigma) & (sigma >= 0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"tolerance of error {i} must be finite and >= 0, got {sigma[i]}")
    return sigma ** 2
