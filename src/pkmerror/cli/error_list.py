"""``pkmerror errors MODEL``: the error dictionary of a model, one plain line per error.

Name, kind, unit, tolerance (mm or deg: the model's ``[tolerances]`` where it has them,
else 0.1 mm / 0.1 deg) and the model file's ``doc`` string. Plain text in fixed columns,
no table drawing, so nothing depends on the terminal width.
"""
from __future__ import annotations

import typer

from pkmerror.cli.base import app
from pkmerror.cli.common import fail
from pkmerror.errors import PkmError
from pkmerror.core.model import load_model


def error_lines(m) -> list[str]:
    """The dictionary as text lines: a header, then one line per error."""
    from pkmerror.analysis.report import tolerance_display
    from pkmerror.analysis.study import study_tolerances
    sigma = study_tolerances(m)
    docs = getattr(m, "error_docs", ("",) * m.n_errors)
    rows = [("error", "kind", "unit", "tolerance", "doc")]
    for n, k, s, d in zip(m.error_names, m.error_kinds, sigma, docs):
        tol, unit = tolerance_display(k, s)
        rows.append((n, k, unit, f"{tol:g}", " ".join(d.split()) or "-"))
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    return ["  ".join([r[0].ljust(w[0]), r[1].ljust(w[1]), r[2].ljust(w[2]), r[3].rjust(w[3]),
                       r[4]]) for r in rows]


@app.command("errors")
def errors_cmd(model: str):
    """List the model's named errors: name, kind, unit, tolerance (mm or deg) and meaning."""
    try:
        m = load_model(model)
        lines = error_lines(m)
    except PkmError as exc:
        fail(exc)
    typer.echo("\n".join(lines))
    typer.echo(f"{m.n_errors} errors ({m.error_kinds.count('angle')} angle, "
               f"{m.error_kinds.count('length')} length) in {m.name}")
