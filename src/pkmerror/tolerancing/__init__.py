"""Tolerance allocation at least cost, verified by Monte Carlo on the exact machine
(``allocation``)."""
from pkmerror.tolerancing.allocation import (allocate_tolerances, read_tolerances,
                                             write_tolerances)

__all__ = ["allocate_tolerances", "read_tolerances", "write_tolerances"]
