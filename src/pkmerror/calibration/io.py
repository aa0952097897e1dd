"""Reading the files a calibration takes besides the measurements: the machine datum
(fiducials) and a tracker's point export (docs/calibration.md, *Measurement files*).

Datum file (CSV, ``#`` comments, a UTF-8 BOM ignored): one row per fiducial,
``name,base.x,base.y,base.z,x,y,z``: the fiducial's known coordinates in the machine's base
frame, then the instrument's measurement of it (mm unless a header cell says ``[m]`` etc.,
or ``units`` gives the default length unit). ``name`` is optional.
"""
from __future__ import annotations

import csv

import numpy as np

from pkmerror.errors import InputError

__all__ = ["parse_datum", "DATUM_COLUMNS"]

DATUM_COLUMNS = ("base.x", "base.y", "base.z", "x", "y", "z")


def parse_datum(text: str, source: str = "datum", units=None):
    """(base (j, 3), measured (j, 3)) mm, and the names of the fiducials, from a datum
    file's text; InputError naming the row and the column of any defect."""
    from pkmerror.calibration.identification import LENGTH_UNITS, split_units, parse_cell, parse_units
    length = parse_units(units, "--units")[0]
    text = text.lstrip("\ufeff")
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise InputError(f"{source}: expected a header and one row per fiducial")
    rows = list(csv.reader([ln for _, ln in lines]))
    where = f"{source}: header (row {lines[0][0]})"
    header, cell_units = split_units([c.strip() for c in rows[0]], where)
    for c in DATUM_COLUMNS:
        if c not in header:
            raise InputError(f"{where}: missing column {c!r} (a datum file's columns are "
                             f"name,{','.join(DATUM_COLUMNS)})")
    for j, c in enumerate(header):
        if c not in DATUM_COLUMNS and c != "name":
            raise InputError(f"{where}, column {j + 1}: unknown column {c!r} (a datum "
                             f"file's columns are name,{','.join(DATUM_COLUMNS)})")
    scale = []
    for c in DATUM_COLUMNS:
        u = cell_units[header.index(c)] or length
        if u not in LENGTH_UNITS:
            raise InputError(f"{where}: column {c!r}: unknown unit {u!r} (a length: "
                             f"{', '.join(LENGTH_UNITS)})")
        scale.append(LENGTH_UNITS[u])
    vals, names = [], []
    for (ln, _), row in zip(lines[1:], rows[1:]):
        if len(row) != len(header):
            raise InputError(f"{source}: row {ln} has {len(row)} fields, the header "
                             f"{len(header)}")
        vals.append([parse_cell(row[header.index(c)], f"{source}: row {ln}, column {c!r}")
                     for c in DATUM_COLUMNS])
        names.append(row[header.index("name")].strip() if "name" in header else f"row {ln}")
    v = np.array(vals) * np.array(scale)
    return v[:, :3], v[:, 3:], names
