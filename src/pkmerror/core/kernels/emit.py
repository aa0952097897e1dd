"""Writing straight-line numba source: entries that are folded constants (floats) or local
names, sums of (coefficient, name) terms, named lines. Shared by the generators
(:mod:`.codegen`, :mod:`.general`). Nothing here knows a model.
"""
from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

TINY = 1e-15            # a folded constant below this is a zero (cos(pi/2) placements)


@lru_cache(maxsize=1)
def runtime_digest() -> str:
    """The sha256 (32 hex) of runtime.py, written into every generated module: numba links
    the runtime helpers' machine code into each module's cached code but keys that cache on
    the module's own file only, so a changed runtime must make a new file (a stale helper
    would otherwise run from the cache)."""
    return hashlib.sha256((Path(__file__).parent / "runtime.py").read_bytes()).hexdigest()[:32]


def num(v: float) -> str:
    """A float as exact source text."""
    return repr(float(v))


def entry(e) -> str:
    """An entry (float or name) as source text."""
    return num(e) if isinstance(e, float) else e


def term(e):
    """An entry (float or name) as a (coefficient, name) term."""
    return (e, None) if isinstance(e, float) else (1.0, e)


def neg(t):
    """The term -t."""
    return (-t[0], t[1])


def scale(t, f: float):
    """The term f t."""
    return (t[0] * f, t[1])


def mul(a, b):
    """(coefficient, name) of a * b for entries that are floats or names (never compound
    expressions: name those first with ``Code.let``)."""
    if isinstance(a, float) and isinstance(b, float):
        return (a * b, None)
    if isinstance(a, float):
        return (a, b)
    if isinstance(b, float):
        return (b, a)
    return (1.0, f"{a} * {b}")


def total(terms) -> str | float:
    """Sum of (coefficient, name or None) terms, constants folded, |c| < TINY dropped: a
    float, a name, or an expression."""
    const, parts = 0.0, []
    for c, name in terms:
        if name is None:
            const += c
        elif abs(c) >= TINY:
            parts.append((c, name))
    if abs(const) >= TINY:
        parts.append((const, None))
    if not parts:
        return 0.0
    if len(parts) == 1 and parts[0][1] is None:
        return parts[0][0]
    out = ""
    for c, name in parts:
        mag = abs(c)
        txt = num(mag) if name is None else (name if mag == 1.0 else f"{num(mag)} * {name}")
        out += (" - " if c < 0 else " + ") + txt if out else ("-" if c < 0 else "") + txt
    return out


class Code:
    """Lines of a function body; ``let`` names an expression (constants and names stay
    inline)."""

    def __init__(self, indent: str):
        self.lines, self.indent = [], indent

    def line(self, text: str = ""):
        self.lines.append(self.indent + text if text else "")

    def let(self, name: str, expr) -> str | float:
        """A float or a name for ``expr`` (a line ``name = expr`` if it is compound)."""
        if isinstance(expr, float) or expr == name or expr.isidentifier():
            return expr
        self.line(f"{name} = {expr}")
        return name

    def text(self) -> str:
        return "\n".join(self.lines)
