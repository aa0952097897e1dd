"""``pkmerror kernel MODEL``: print the numba source generated for a model."""
from __future__ import annotations

import sys

import typer

from pkmerror.cli.base import MODEL_ARG, app
from pkmerror.cli.common import fail, load_model_arg
from pkmerror.errors import PkmError


@app.command("kernel")
def kernel(model: str = MODEL_ARG,
           general: bool = typer.Option(False, "--general",
                                        help="the general kernel (IK, EMJM, exact FK) even "
                                             "where a closed-form kernel exists")) -> None:
    """Print the kernel generated for MODEL (numba source, docs/kernels.md): its closed-form
    kernel where its joint structure has one, else (or --general) its general kernel."""
    from pkmerror.core import kernels
    from pkmerror.core.kernels import codegen, general as gen
    try:
        m = load_model_arg(model)
        try:
            text = None if general else codegen.source(m)
        except codegen.NotCovered:
            text = None
        if text is None:
            g = gen.generate(m, kernels.compile_model(m), codegen.VERSION)
            text = (g.text + f"\n\n# The run-time constants G of model {m.name!r} (the source "
                    f"above is its structure's;\n# every model of this structure runs it "
                    f"with its own G):\n" + g.legend)
    except PkmError as exc:
        fail(exc)
    sys.stdout.write(text)
