"""``pkmerror kernel MODEL``: print the numba source generated for a model."""
from __future__ import annotations

import sys

from pkmerror.cli.base import MODEL_ARG, app
from pkmerror.cli.common import fail, load_model_arg
from pkmerror.errors import InputError, PkmError


@app.command("kernel")
def kernel(model: str = MODEL_ARG) -> None:
    """Print the kernel generated for MODEL (numba source, docs/method.md section 1), or
    say in one line why the model runs the interpreter kernel instead."""
    from pkmerror.core.kernels import codegen
    try:
        m = load_model_arg(model)
        try:
            text = codegen.source(m)
        except codegen.NotCovered as exc:
            raise InputError(f"{m.name!r} has no generated kernel (the interpreter kernel "
                             f"runs it): {exc}") from None
    except PkmError as exc:
        fail(exc)
    sys.stdout.write(text)
