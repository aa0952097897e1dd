"""The helpers every command module shares (``pkmerror/cli.py`` and ``cli_*.py``): the
plain consoles, the one-line user error, the progress bar, width-independent tables, and
``--tolerance NAME=VALUE`` parsing. Output rules: see :mod:`pkmerror.cli.base`.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import List

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from pkmerror.errors import InputError, PkmError

__all__ = ["console", "err_console", "fail", "isatty", "progress", "print_table",
           "parse_tolerances", "load_model_arg", "say", "starts_with", "with_tool"]

# no markup, no emoji codes, no highlighting: user text (paths, names) prints as it is
console = Console(soft_wrap=True, markup=False, emoji=False, highlight=False)
err_console = Console(stderr=True, markup=False, emoji=False, highlight=False)


def say(text: str) -> None:
    """One plain line on stdout: no markup, never wrapped at the terminal width."""
    console.print(text, markup=False, highlight=False, soft_wrap=True)


def starts_with(path: Path, header: str) -> bool:
    """Whether the text file ``path`` begins with ``header`` (how a command recognises a
    file it wrote before replacing it); False for an unreadable or binary file."""
    try:
        with open(path) as fh:
            return fh.readline().startswith(header)
    except (OSError, UnicodeDecodeError):
        return False


def fail(exc: Exception) -> None:
    """A user error: one plain-text line on stderr (never Rich markup, never wrapped), exit 2."""
    msg = " ".join(str(exc).split())
    sys.stderr.write(f"error: {msg}\n")
    sys.stderr.flush()
    from pkmerror.outputs import hdf5_broken
    if hdf5_broken():                      # HDF5 failed on a full disk: it would crash at
        sys.stdout.flush()                 # exit (segmentation fault), so end here
        os._exit(2)
    raise typer.Exit(code=2)


def isatty(stream) -> bool:
    """Whether ``stream`` really is a terminal. Rich's ``is_terminal`` also says yes under
    FORCE_COLOR; the layout (progress bar, table width) follows the real file instead."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def progress() -> Progress:
    """A progress bar on stderr; silent (disabled) when stderr is not a terminal, so that
    logs and captured output hold no bar fragments."""
    return Progress(TextColumn("{task.description}"), BarColumn(),
                    TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                    console=err_console, transient=False,
                    disable=not isatty(sys.stderr))


def print_table(t: Table) -> None:
    """Print a table; when stdout is not a terminal, at its natural width (never wrapped
    nor cropped whatever COLUMNS says), so that piped output can be read by a program."""
    if isatty(console.file):
        console.print(t)
        return
    from rich.cells import cell_len
    from rich.measure import Measurement
    title = cell_len(str(t.title)) if t.title else 0
    t.min_width = max(t.min_width or 0, title)
    wide = console.options.update_width(1 << 16)
    width = max(Measurement.get(console, wide, t).maximum, title)
    saved = console.width
    console.width = width
    try:
        console.print(t)
    finally:
        console.width = saved


def parse_tolerances(m, items: List[str]):
    """--tolerance NAME=VALUE items -> {name: sigma in mm / rad}, or None for the defaults."""
    from pkmerror.analysis.sensitivity import resolve_tolerances
    if not items:
        return None
    tol = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise PkmError(f"--tolerance {item!r}: expected NAME=VALUE, e.g. L2.rail.ry=0.05")
        i = m.error_index(name.strip())
        try:
            v = float(value)
        except ValueError:
            raise PkmError(f"--tolerance {item!r}: {value!r} is not a number") from None
        tol[name.strip()] = np.radians(v) if m.error_kinds[i] == "angle" else v
    resolve_tolerances(m.error_names, m.error_kinds, tol)   # negative or non-finite: refused
    return tol


def load_model_arg(model: str):
    """load_model with the CLI's messages: a folder or unreadable file named, no traceback."""
    from pkmerror.core.model import MACHINES
    p = Path(model)
    if p.is_dir():
        builtin = MACHINES / f"{model}.toml"
        if p.suffix or not builtin.is_file():
            raise InputError(f"MODEL {model!r} is a folder; give a model file (.toml) or a "
                             f"built-in name")
        # a folder named like a built-in (e.g. the report of 'analyze pkmt5 --out pkmt5')
        # does not hide the built-in model
        model = str(builtin)
    from pkmerror.core.model import load_model
    try:
        return load_model(model)
    except OSError as exc:
        raise InputError(f"MODEL {model!r}: cannot read the model file: "
                         f"{exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"MODEL {model!r} is not a text (TOML) model file") from None


def with_tool(m, tool):
    """The model with ``--tool x,y,z`` (EE axes, mm) as its tool point; unchanged when the
    option is not given."""
    from pkmerror.core.toolpoint import parse_tool
    r = parse_tool(tool)
    return m if r is None else m.with_tool(r)
