"""``pkmerror toolpath MODEL PROGRAM --out DIR``: predicted accuracy along an NC program.

Reads the program in chunks (:mod:`pkmerror.interop.toolpath`), writes ``points.csv`` (one
row per point: every move's end, and points every ``--step`` mm along G1 moves), ``path.png`` (the path in 3-D coloured by the predicted tool-point error),
``summary.json`` and ``summary.md`` (max, rms, the worst block's line), all through
``outputs.output_dir``: nothing is written when a block is refused. docs/toolpath.md.
"""
from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from pkmerror.cli.base import app, tool_option
from pkmerror.cli.common import console, fail, load_model_arg, with_tool
from pkmerror.errors import InputError, PkmError
from pkmerror.interop.toolpath import STEP_MM

CHUNK = 4096          # poses a chunk: J is 6 x n_errors doubles a pose
PLOT_POINTS = 4000    # the plot keeps 4,000 to 8,000 points (every k-th): its memory is bounded


def _origin(text: Optional[str]):
    if text is None:
        return (0.0, 0.0, 0.0)
    try:
        v = [float(t) for t in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise InputError(f"--origin {text!r}: expected x,y,z in mm")
    return tuple(v)


def _source(m, tolerances, calibration, errors):
    """(mode, tolerances (n,) or None, errors (n,) or None, a line saying which)."""
    given = [o for o, v in (("--tolerances", tolerances), ("--calibration", calibration),
                            ("--errors", errors)) if v is not None]
    if len(given) > 1:
        raise InputError(f"give one of --tolerances, --calibration, --errors (got "
                         f"{', '.join(given)})")
    if errors is not None:
        from pkmerror.cli.calibrate import read_errors_toml
        return "errors", None, m.error_vector(read_errors_toml(m, errors)), f"errors {errors}"
    if calibration is not None:
        from pkmerror.calibration.identification import load_calibration
        p = Path(calibration)
        p = p / "calibration.nc" if p.is_dir() else p
        cal = load_calibration(p, model=m)
        return "errors", None, m.error_vector(cal.errors), f"calibration {p}"
    from pkmerror.analysis.sensitivity import model_tolerances
    if tolerances is not None:
        from pkmerror.tolerancing.allocation import read_tolerances
        t = model_tolerances(m, read_tolerances(m, tolerances))
        return "tolerances", t, None, f"tolerances {tolerances} (uniform in +-t)"
    return "tolerances", model_tolerances(m), None, "the model's tolerances (uniform in +-t)"


def _header(m, mode) -> list[str]:
    axes = [f"{n}_{'deg' if k == 'angle' else 'mm'}" for n, k in zip(m.task_names, m.task_kinds)]
    head = ["line", "along", *axes, "cond", "limit_margin", "limit_joint"]
    if mode == "tolerances":
        head += ["dp_rms_mm", "dp_bound_mm", "dp_rms_x_mm", "dp_rms_y_mm", "dp_rms_z_mm"]
        tops = [f"top{i}_share" for i in range(1, 4)]
    else:
        head += ["dp_mm", "dp_x_mm", "dp_y_mm", "dp_z_mm", "dth_rad"]
        tops = [f"top{i}_mm" for i in range(1, 4)]
    return head + [x for i, t in enumerate(tops, 1) for x in (f"top{i}", t)]


def _rows(m, X, lines, along, r, mode):
    names, g = m.error_names, np.array(m.task_kinds) == "angle"
    Xs = np.where(g, np.degrees(X), X)
    for i in range(len(X)):
        mj = int(r["margin_joint"][i])
        row = [int(lines[i]), f"{along[i]:.6g}", *(f"{v:.9g}" for v in Xs[i]),
               f"{r['cond'][i]:.6g}",
               f"{r['margin'][i]:.4g}", m.joint_names[mj] if mj >= 0 else ""]
        if mode == "tolerances":
            row += [f"{r['dp_rms'][i]:.6g}", f"{r['dp_bound'][i]:.6g}",
                    *(f"{v:.6g}" for v in r["dp_rms_xyz"][i])]
        else:
            row += [f"{r['dp'][i]:.6g}", *(f"{v:.6g}" for v in r["dp_xyz"][i]),
                    f"{r['dth'][i]:.6g}"]
        for j, v in zip(r["top"][i], r["top_value"][i]):
            row += [names[j], f"{v:.4g}"]
        yield row


class _Stats:
    """Running max / rms of the predicted error over the path's points, its worst line
    (and how far along that block), the number of blocks, and a decimated copy of the tool
    point's path (base frame, mm) for the plot (every k-th point; k doubles when full)."""

    def __init__(self):
        self.n, self.sum2, self.max, self.worst, self.worst_n = 0, 0.0, -1.0, None, -1
        self.blocks, self.worst_along = 0, 1.0
        self.keep, self.step, self.seen = [], 1, 0

    def add(self, P, lines, e, nwords, along):
        self.n += len(e)
        self.blocks += int(np.sum(along >= 1.0))
        self.sum2 += float(np.sum(e ** 2))
        i = int(np.argmax(e))
        if e[i] > self.max:
            self.max, self.worst, self.worst_n = float(e[i]), int(lines[i]), int(nwords[i])
            self.worst_along = float(along[i])
        for x, v in zip(P, e):
            if self.seen % self.step == 0:
                self.keep.append((*x, v))
            self.seen += 1
        if len(self.keep) > 2 * PLOT_POINTS:
            self.keep, self.step = self.keep[::2], 2 * self.step


def _plot(m, st: _Stats, path: Path, label: str, point: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    P = np.array(st.keep)
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(P[:, 0], P[:, 1], P[:, 2], color="#bbb", lw=0.5)
    sc = ax.scatter(P[:, 0], P[:, 1], P[:, 2], c=P[:, 3], s=4, cmap="viridis")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    fig.colorbar(sc, ax=ax, shrink=0.7, label=f"{label} (mm)")
    ax.set_title(f"{m.name}: {label} along the path of the point, base frame\n{point}",
                 fontsize=9)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _run(m, program, mode, t, g, origin, step, tmp: Path, say) -> _Stats:
    from pkmerror.interop.toolpath import read_blocks, evaluate_chunk
    st = _Stats()
    key = "dp_bound" if mode == "tolerances" else "dp"
    with open(tmp / "points.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(_header(m, mode))
        buf = []

        def flush():
            X = np.array([b.X for b in buf])
            lines = np.array([b.line for b in buf])
            along = np.array([b.along for b in buf])
            ends = np.array([b.X if b.end is None else b.end for b in buf])
            r = evaluate_chunk(m, X, lines, m.tool, tolerances=t, errors=g, along=along,
                               ends=ends)
            w.writerows(_rows(m, X, lines, along, r, mode))
            st.add(r["point"], lines, r[key], [b.n for b in buf], along)
            buf.clear()
            say(st.n)
        for b in read_blocks(program, m, origin, step=step):
            buf.append(b)
            if len(buf) == CHUNK:
                flush()
        if buf:
            flush()
    if st.n == 0:
        raise InputError(f"PROGRAM {str(program)!r}: no move (G0/G1 with axis words) in it")
    return st


def _summary(m, st: _Stats, mode, what, command, step) -> dict:
    from pkmerror.core import toolpoint
    from pkmerror.interop.toolpath import BOUND_CONFIDENCE
    label = (f"{BOUND_CONFIDENCE:.1%} bound of |dp|" if mode == "tolerances"
             else "exact |dp|")
    law = ("linear (EMJM) law for independent errors uniform in +-t: rms_i = sqrt(sum_j "
           "(J_ij t_j)^2 / 3), |dp| rms = sqrt(sum_i rms_i^2), bound = z_{1-0.003/2} x rms"
           if mode == "tolerances" else
           "exact FK of the machine with the given errors, nominal actuator values")
    return {"model": m.name, "command": command, "source": what, "law": law,
            "tool_point": toolpoint.describe(m), "quantity": label, "units": "mm",
            "blocks": st.blocks, "points": st.n, "step_mm": step,
            "max": st.max, "rms": math.sqrt(st.sum2 / st.n), "rms_over": "points",
            "worst_line": st.worst, "worst_block": None if st.worst_n < 0 else f"N{st.worst_n}",
            "worst_along": st.worst_along}


@app.command("toolpath")
def toolpath(model: str = typer.Argument(..., metavar="MODEL"),
             program: Path = typer.Argument(..., metavar="PROGRAM", help="G-code (.nc, "
                                            ".ngc, ...) or a CSV of poses"),
             out: Path = typer.Option(..., "--out", help="output folder"),
             tolerances: Optional[Path] = typer.Option(None, "--tolerances", help="a "
                                                       "tolerances.toml (default: the "
                                                       "model's tolerances)"),
             calibration: Optional[Path] = typer.Option(None, "--calibration", help="a "
                                                        "calibration folder or .nc: its "
                                                        "identified errors"),
             errors: Optional[Path] = typer.Option(None, "--errors", help="TOML of errors "
                                                   "(mm, deg)"),
             tool: Optional[str] = tool_option(),
             origin: Optional[str] = typer.Option(None, "--origin", metavar="X,Y,Z",
                                                  help="program zero in the task frame, mm"),
             step: float = typer.Option(STEP_MM, "--step", metavar="MM",
                                        help="points every MM along G1 moves (and every "
                                             "1 deg of A B C); 0: block ends only"),
             force: bool = typer.Option(False, "--force", help="write beside foreign files")):
    """Predicted tool-point error at every move of an NC program (docs/toolpath.md)."""
    from pkmerror import outputs
    from pkmerror.core import toolpoint
    import shlex
    command = "pkmerror " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["toolpath"] \
        else f"pkmerror toolpath {model} {program} --out {out}"

    def say(n):
        outputs.stop_if_signalled()
        print(f"toolpath: {n} points", file=sys.stderr, flush=True)
    try:
        m = with_tool(load_model_arg(model), tool)
        o = _origin(origin)
        mode, t, g, what = _source(m, tolerances, calibration, errors)
        with outputs.output_dir(out, force=force, command="toolpath",
                                inputs=[model, program, tolerances, calibration, errors]) as tmp:
            st = _run(m, program, mode, t, g, o, step, tmp, say)
            s = _summary(m, st, mode, what, command, step)
            _plot(m, st, tmp / "path.png", s["quantity"], toolpoint.text(m))
            (tmp / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
            (tmp / "summary.md").write_text(_markdown(s))
    except PkmError as exc:
        fail(exc)
    p = lambda x: console.print(x, soft_wrap=True, markup=False, highlight=False)
    along = "" if s["worst_along"] >= 1.0 else f", {s['worst_along']:.0%} along it"
    p(f"{m.name}: {s['blocks']} blocks, {st.n} points, {s['quantity']} at "
      f"{s['tool_point']['name']}: max {s['max']:.4g} mm at line {s['worst_line']}"
      + (f" ({s['worst_block']})" if s["worst_block"] else "") + along
      + f", rms {s['rms']:.4g} mm")
    p(f"written: {out}")


def _markdown(s) -> str:
    xyz = ", ".join(f"{v:g}" for v in s["tool_point"]["ee_axes_mm"])
    return (f"Produced by `{s['command']}`.\n\n"
            f"Model {s['model']}; {s['blocks']} blocks, {s['points']} points (every "
            f"{s['step_mm']:g} mm along G1 moves; 0: block ends only); errors from "
            f"{s['source']}.\n"
            f"Point: {s['tool_point']['name']} ({xyz}) mm, EE axes. Quantity: "
            f"{s['quantity']}, mm. Law: {s['law']}.\n\n"
            f"| max (mm) | rms over the points (mm) | worst line | worst block | along it |\n"
            f"|---|---|---|---|---|\n| {s['max']:.4g} | {s['rms']:.4g} | {s['worst_line']} | "
            f"{s['worst_block'] or '-'} | {s['worst_along']:.0%} |\n")
