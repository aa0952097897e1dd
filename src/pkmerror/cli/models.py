"""``pkmerror models``: the built-in machines, one plain line each."""
from __future__ import annotations

from pkmerror.cli.base import app
from pkmerror.cli.common import console, fail
from pkmerror.errors import PkmError
from pkmerror.core.model import MACHINES, load_model


@app.command("models")
def models() -> None:
    """List the built-in machines: name, DoF (task coordinates), named errors, title."""
    rows = []
    try:
        for path in sorted(MACHINES.glob("*.toml")):
            m = load_model(path.stem)
            rows.append((m.name, str(len(m.task_names)), str(m.n_errors), m.title))
    except PkmError as exc:
        fail(exc)
    w = max(len(r[0]) for r in rows)
    # plain lines (no table): nothing depends on the terminal width
    console.print(f"{'name':<{w}}  DoF  errors  title", soft_wrap=True, markup=False,
                  highlight=False)
    for name, dof, n, title in rows:
        console.print(f"{name:<{w}}  {dof:>3}  {n:>6}  {title}", soft_wrap=True, markup=False,
                      highlight=False)
