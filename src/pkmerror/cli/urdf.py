"""``pkmerror import-urdf`` and ``pkmerror export-urdf``: extended URDF + YAML loop files
(Gepetto's example-parallel-robots convention) to and from model files (docs/import.md)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from pkmerror.cli.base import MODEL_ARG, app, calibration_option, errors_option, force_option
from pkmerror.cli.common import fail, load_model_arg, say as _say, starts_with
from pkmerror.errors import InputError, PkmError


def _is_imported(path: Path) -> bool:
    from pkmerror.interop.urdf import HEADER
    return starts_with(path, HEADER)


@app.command("import-urdf")
def import_urdf_cmd(
        urdf: Path = typer.Argument(..., metavar="ROBOT.urdf", help="the URDF of the "
                                    "spanning tree", show_default=False),
        loops: Path = typer.Option(..., "--loops", help="the YAML loop file (closed_loop, "
                                   "type, name_mot)"),
        out: Path = typer.Option(..., "--out", help="the model file to write (.toml)"),
        ee: Optional[str] = typer.Option(None, "--ee", help="the end-effector link"),
        task: Optional[str] = typer.Option(None, "--task", help="task preset: xyz-rpy "
                                           "(default), xyz-ab, xyz"),
        workspace: Optional[str] = typer.Option(None, "--workspace", help="bounds, e.g. "
                                                "x=-50:50,y=380:520,alpha=-10:10 (mm, deg)"),
        force: bool = force_option("replace an existing file")):
    """Read an extended URDF + YAML into a model file (mm, rad), checked on load."""
    from pkmerror.interop.urdf import urdf_to_toml
    from pkmerror.core.model import loads_model
    try:
        text = urdf_to_toml(urdf, loops, ee=ee, task=task, workspace=workspace)
        m = loads_model(text)           # refuses a model that does not load or check
        from pkmerror.outputs import output_file
        with output_file(out, force=force, suffix=".toml", recognise=_is_imported,
                         command="import-urdf", inputs=[urdf, loops]) as tmp:
            tmp.write_text(text)
    except PkmError as exc:
        fail(exc)
    flagged = text.count("(no first-order effect")
    dropped = sum(len(line.split(":", 1)[1].split(",")) for line in text.splitlines()
                  if line.strip().startswith("# left out"))
    _say(f"wrote {out}: {len(m.limbs)} limbs, {m.n_joints} joint variables, actuators "
         f"{', '.join(m.actuator_names)}")
    _say(f"errors: {m.n_errors} ({flagged} with no first-order effect, flagged; {dropped} "
         f"that cannot be assembled, left out)")
    _say(f"task {', '.join(m.task_names)}; free {', '.join(m.free_names) or 'none'}; home "
         f"{', '.join(f'{v:.6g}' for v in m.home)}")


@app.command("export-urdf")
def export_urdf_cmd(
        model: str = MODEL_ARG,
        out: Path = typer.Option(..., "--out", help="output folder (robot.urdf, robot.yaml)"),
        calibration: Optional[Path] = calibration_option("its errors folded in"),
        errors: Optional[Path] = errors_option("folded into the placements"),
        force: bool = force_option()):
    """Write a model as URDF + YAML loop file, nominal or with identified errors."""
    from pkmerror.interop.urdf import export_urdf
    try:
        m = load_model_arg(model)
        if calibration is not None and errors is not None:
            raise InputError("give --calibration or --errors, not both")
        g = None
        if calibration is not None:
            from pkmerror.calibration.identification import load_calibration
            g = load_calibration(calibration, model=m).errors
        elif errors is not None:
            from pkmerror.cli.calibrate import read_errors_toml
            g = read_errors_toml(m, errors)
        paths = export_urdf(m, out, errors=g, force=force)
    except PkmError as exc:
        fail(exc)
    _say(f"wrote {paths[0]} and {paths[1]} ({'nominal' if g is None else 'errors folded in'})")
