"""Named results (the convention of docs/architecture.md, "Results").

Array-in, array-out helpers that return several arrays at once return a :class:`Result`: a
dict (so ``r["LSI"]`` and ``dict(r)`` keep working) whose keys are also attributes
(``r.LSI``), and whose class names what it holds, as scikit-learn's ``Bunch`` does.
"""
from __future__ import annotations


class Result(dict):
    """A dict of named arrays whose keys are also attributes; subclasses name the result."""

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"{type(self).__name__} has no field {name!r} "
                                 f"(fields: {', '.join(self)})") from None

    def __dir__(self):
        return list(super().__dir__()) + list(self)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(self)})"


class SeedIndices(Result):
    """The seed paper's indices per panel (``analysis.sensitivity.seed_indices``)."""


class VarianceShares(Result):
    """Tolerance-weighted variance shares per output (``analysis.sensitivity.variance_shares``)."""
