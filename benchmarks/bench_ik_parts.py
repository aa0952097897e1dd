"""What bounds the IK's evaluations: the warm start's accuracy, and latency or throughput.

    .venv/bin/python benchmarks/bench_ik_parts.py [--model pkmt5]

1. The warm start. At 200 uniform poses, the joints' prediction error (max over joints of
   |predicted - solved|, mm and rad alike, median and 90th percentile) from the nearest
   grid node: first order, second order with the grid's Hessian (differences of dU/dX
   along the grid, what the kernels use), and second order with a Hessian by central
   differences of the IK at that node (h = 2e-3 of each task range): how much a better
   Hessian could buy.
2. Each limb's evaluation (``eval_<limb>``: residuals and Jacobian, the system's IK
   evaluation) at 20,000 solved configurations, one thread, in a compiled loop counting no
   references, median of 9, in µs a call: each pose independent of the last, and each
   pose's joints made to depend on the previous evaluation's result (a latency-bound
   chain, as Newton's evaluate-step-evaluate is); then all limbs back to back in one loop.
   Equal times say the evaluations are throughput-bound: interleaving limbs or poses would
   not hide anything.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from numba import njit

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pkmerror as pe                                   # noqa: E402
from pkmerror.core import kernels, kinematics as kin    # noqa: E402
from bench_emjm import sample                           # noqa: E402
from timing import median_time                          # noqa: E402

LOOP = '''
def loop_{tag}(q, F, T, w, dep):
    s = 0.0
    for i in range(q.shape[0]):
        for a in range(3):
            for b in range(3):
                w.Rs[a, b] = T[i, a, b]
            w.ps[a] = T[i, a, 3]
        for a in range(q.shape[1]):
            w.qs[a] = q[i, a] + s * dep
{body}
    return s
'''
CALL = ("        c, r = {fn}(w.xs, w.qs, F[i], w.Rs, w.ps, w.x1, w.Eg, w.G, -1.0, w.r, w.Jm,"
        " w.Ms, -1.0)\n        s += c * 1e-300")


def prediction(m, n: int = 200) -> None:
    """Part 1: the prediction error of the grid's second-order step and of an exact one."""
    gr = kin.warm_start(m)
    X = sample(m, n, seed=3)
    U = kernels.ik(m, X, grid=gr)[0]
    d, nj = X.shape[1], m.n_joints
    idx = np.rint((X - gr.lo) / gr.step).astype(int).clip(0, gr.n - 1)
    nodes = np.ravel_multi_index(tuple(idx.T), tuple(gr.n))
    Xn, dx = gr.X[nodes], X - gr.X[nodes]
    h, E = 2e-3 * (m.workspace_upper - m.workspace_lower), np.eye(d)
    at = lambda Y: kernels.ik(m, Y, grid=gr, tol=1e-12)[0]
    U0 = at(Xn)
    D, H = np.zeros(U0.shape + (d,)), np.zeros(U0.shape + (d, d))
    for j in range(d):
        up, um = at(Xn + h[j] * E[j]), at(Xn - h[j] * E[j])
        D[:, :, j] = (up - um) / (2 * h[j])
        H[:, :, j, j] = (up - 2 * U0 + um) / h[j] ** 2
        for k in range(j + 1, d):
            corner = [at(Xn + a * h[j] * E[j] + b * h[k] * E[k]) for a, b in
                      ((1, 1), (1, -1), (-1, 1), (-1, -1))]
            H[:, :, j, k] = H[:, :, k, j] = (corner[0] - corner[1] - corner[2] + corner[3]) \
                / (4 * h[j] * h[k])
    first = gr.U[nodes] + np.einsum("nak,nk->na", gr.D[nodes].astype(float), dx)
    rows = [("first order (the grid's dU/dX)", first),
            ("second order, the grid's Hessian", first + 0.5 * np.einsum(
                "nakl,nk,nl->na", gr.H[nodes].astype(float), dx, dx)),
            ("second order, the IK's Hessian at the node", U0 + np.einsum(
                "nak,nk->na", D, dx) + 0.5 * np.einsum("nakl,nk,nl->na", H, dx, dx))]
    print(f"{m.name}: the warm start's joint error at {n} poses (max over joints)")
    for name, P in rows:
        e = np.abs(P[:, :nj] - U[:, :nj]).max(1)
        print(f"  {name}: median {np.median(e):.3g}, 90 % {np.quantile(e, 0.9):.3g}")


def evaluations(m, n: int = 20000) -> None:
    """Part 2: each limb's evaluation, independent poses against a dependent chain."""
    gen = kernels.general_kernel(m)
    ns, w = dict(vars(gen.module)), gen.module.work(gen.G)
    X = sample(m, n)
    U = kernels.ik(m, X, grid=kin.warm_start(m))[0]
    q, F = np.ascontiguousarray(U[:, :m.n_joints]), np.ascontiguousarray(U[:, m.n_joints:])
    T = np.ascontiguousarray(kernels.hook_poses(m, X[None])[0])
    names = sorted(k for k in ns if k.startswith("eval_") and k != "eval_fk")
    loops = {k: CALL.format(fn=k) for k in names}
    loops["all"] = "\n".join(loops.values())
    print(f"{m.name}: each evaluation at {n} solved poses, one thread, us a call")
    with kernels.threads(1):
        for tag, body in loops.items():
            exec(LOOP.format(tag=tag, body=body), ns)
            f = njit(_nrt=False, error_model="numpy", fastmath={"contract"})(ns["loop_" + tag])
            t = [median_time(lambda: f(q, F, T, w, dep), 9, warmup=True)[0] / n * 1e6
                 for dep in (0.0, 1.0)]
            print(f"  {tag}: poses independent {t[0]:.3f}, each on the last {t[1]:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="pkmt5")
    m = pe.load_model(ap.parse_args().model)
    print(f"load average {os.getloadavg()[0]:.2f}")
    prediction(m)
    evaluations(m)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
