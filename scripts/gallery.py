"""The gallery of built-in machines: docs/machines.md and its drawings under docs/img/.

    PYTHONPATH=src python scripts/gallery.py [--samples 512] [--docs docs]

For every built-in model: a 3-D line drawing of the machine at home (every element frame
joined to its parent, the platform and base outlines, axes in mm), and the top 10 of its
tolerance-weighted variance shares (``sensitivity(m, "variance")`` over a Sobol sample of
the workspace, with the model file's ``[tolerances]``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import pkmerror as pe  # noqa: E402
from pkmerror.core import kinematics  # noqa: E402
from pkmerror.core.model import BASE, EE, MACHINES  # noqa: E402

COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def draw(m, path: Path) -> None:
    """The machine at home: limbs as polylines through their element origins (mm). Planar
    machines are drawn in their plane."""
    ik = kinematics.solve_ik(m, m.home[None])
    F = kinematics.element_frames(m, ik.T_ee, ik.q)
    org = np.array([f[0, :3, 3] for f in F])
    pee = ik.T_ee[0, :3, 3]
    allp = np.vstack([org, pee[None]])
    planar = np.ptp(allp[:, 2]) < 1e-6 * max(np.ptp(allp[:, :2]), 1.0)
    dim = 2 if planar else 3
    fig = plt.figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot() if planar else fig.add_subplot(projection="3d")
    base_pts, ee_pts = [], []
    for li, limb in enumerate(m.limbs):
        c = COLOURS[li % len(COLOURS)]
        for e in limb.elements:
            el = m.elements[e]
            if el.parent == BASE:
                base_pts.append(org[e])
                continue
            start = pee if el.parent == EE else org[el.parent]
            if el.parent == EE:
                ee_pts.append(org[e])
            seg = np.array([start, org[e]])[:, :dim]
            # an actuated slider is drawn thick; an actuated R joint as a square
            ax.plot(*seg.T, color="0.35" if el.parent == EE else c,
                    lw=3.2 if el.actuated and el.kind == "P" else 1.4)
        act = [e for e in limb.elements if m.elements[e].actuated and m.elements[e].kind == "R"]
        if act:
            ax.scatter(*org[act][:, :dim].T, color=c, s=22, marker="s")
    for pts, col in ((base_pts, "k"), (ee_pts, "0.35")):
        if len(pts) >= 3:
            P = np.array(pts)
            ctr = P.mean(axis=0)
            ring = P[np.argsort(np.arctan2(*(P - ctr)[:, [1, 0]].T))]
            ax.plot(*np.vstack([ring, ring[:1]])[:, :dim].T, color=col, lw=0.8, ls="--")
    ax.scatter(*pee[:dim, None], color="k", s=30, marker="*")
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    half = 1.05 * max(np.max(hi - lo) / 2, 1.0)
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if planar:
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    else:
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_zlabel("z (mm)")
        ax.view_init(elev=22, azim=-50)
    home = ", ".join(f"{n} = {np.degrees(v) if k == 'angle' else v:.4g}"
                     f"{' deg' if k == 'angle' else ' mm'}"
                     for n, k, v in zip(m.task_names, m.task_kinds, m.home))
    ax.set_title(f"{m.name} at home\n{home}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def top_shares(m, n_samples: int, top: int = 10):
    ds = pe.sensitivity(m, "variance", n_samples=n_samples, tolerances=m.tolerances,
                        top=min(top, m.n_errors))
    score = np.asarray(ds["rank_score"].values)
    share = np.asarray(ds["share_mean"].values)            # (error, output)
    order = np.argsort(-score, kind="stable")[:top]
    outs = [str(o) for o in ds["output"].values]
    return [(m.error_names[i], m.error_docs[i], m.error_kinds[i], m.tolerances[i],
             dict(zip(outs, share[i]))) for i in order]


def stroke_text(m) -> str:
    """The actuators' strokes of the model's ``[limits]`` as one sentence (mm, deg)."""
    parts = []
    for j, name, kind in zip(m.actuated, m.actuator_names, m.actuator_kinds):
        lo, hi = m.limits[j]
        if not (np.isfinite(lo) and np.isfinite(hi)):
            continue
        lo, hi, u = (np.degrees(lo), np.degrees(hi), "deg") if kind == "R" else (lo, hi, "mm")
        parts.append(f"`{name}` {lo:g} to {hi:g} {u}")
    if not parts:
        return "No actuator strokes (`[limits]`)."
    return ("Actuator strokes (`[limits]`; `python scripts/strokes.py`: the range over W plus "
            "10 % of it on each side, rounded outward; a pose that needs more is "
            "unreachable): " + ", ".join(parts) + ".")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=512, help="Sobol workspace samples")
    ap.add_argument("--docs", type=Path, default=Path(__file__).parents[1] / "docs")
    args = ap.parse_args()
    img = args.docs / "img"
    img.mkdir(parents=True, exist_ok=True)
    out = ["# The built-in machines", "",
           "Every machine `pkmerror models` lists, drawn at its home pose (limbs in colour "
           "through their joint centres, actuated sliders thick, actuated revolute joints as "
           "squares, the platform in grey, "
           "O' as a star), with the ten errors of largest tolerance-weighted variance share "
           "(`pkmerror.analysis.sensitivity.sensitivity(m, \"variance\")`, with the tolerances of the "
           "model file, over a Sobol sample of the workspace; ranked by the larger, over "
           "position and orientation, of the share's mean plus its standard deviation over "
           "the poses; the table shows the mean shares). The model files are in "
           "`src/pkmerror/machines/`; the format is in [model-format.md](model-format.md).",
           "",
           f"Produced by `PYTHONPATH=src python scripts/gallery.py --samples {args.samples}` "
           "(this file and `docs/img/*.png`).", ""]
    for path in sorted(MACHINES.glob("*.toml")):
        m = pe.load_model(path.stem)
        print(f"{m.name} ...", flush=True)
        draw(m, img / f"{m.name}.png")
        rows = top_shares(m, args.samples)
        dof = ", ".join(m.task_names)
        out += [f"## {m.name}", "", f"{m.title}.", ""]
        if m.reference:
            out += [f"Geometry: {m.reference}.", ""]
        out += [f"Task ({len(m.task_names)} DoF): {dof}"
                + (f"; free (solved): {', '.join(m.free_names)}" if m.free_names else "")
                + f". {m.n_actuators} actuators, {m.n_errors} named errors. "
                f"`pkmerror validate {m.name} --poses 50` checks its EMJM.", "",
                stroke_text(m), "",
                f"![{m.name} at home](img/{m.name}.png)", "",
                f"Variance-share top {len(rows)} ({args.samples} poses):", "",
                "| rank | error | what it is | tolerance | position share | "
                "orientation share |", "|---|---|---|---|---|---|"]
        for r, (name, doc, kind, tol, sh) in enumerate(rows, 1):
            t = f"{np.degrees(tol):.3g} deg" if kind == "angle" else f"{tol:.3g} mm"
            cells = [f"{sh.get(o, float('nan')):.3f}" for o in ("position", "orientation")]
            out.append(f"| {r} | `{name}` | {doc or '-'} | {t} | {cells[0]} | {cells[1]} |")
        out.append("")
    (args.docs / "machines.md").write_text("\n".join(out))
    print(f"wrote {args.docs / 'machines.md'} and {len(list(img.glob('*.png')))} drawings")


if __name__ == "__main__":
    main()
