"""The hand-written closed-form hexapod EMJM of ``benchmarks/specialist_hexapod.py`` (the
baseline ``make bench`` prints beside the generic engine) is the engine's J: equal to the
kernel and to the screw route to 1e-9 of max |J|, and to central differences of the exact
model. Units mm, rad.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import pkmerror as pe
from pkmerror.core import errormodel as em
from pkmerror.core import kinematics as kin
from pkmerror.analysis import validation
from fakes import rel, uniform

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import specialist_hexapod as sp  # noqa: E402


def test_specialist_equals_the_engine_and_the_screw_route():
    m = pe.load_model("hexapod")
    X = uniform(m, 500, seed=21)
    Js = sp.emjm(m, X)
    assert np.all(np.isfinite(Js))
    assert rel(Js, pe.emjm(m, X)) <= 1e-9
    assert rel(Js[:100], em.emjm_full(m, X[:100]).J) <= 1e-9
    out = np.full_like(Js, 7.0)                     # a preallocated J, overwritten fully
    assert sp.emjm(m, X, out=out) is out
    np.testing.assert_array_equal(out, Js)


def test_specialist_matches_central_differences():
    m = pe.load_model("hexapod")
    X = uniform(m, 10, seed=22)
    cfg = kin.solve(m, X)
    Jfd = validation.finite_difference_emjm(m, X, ik=cfg)
    assert rel(sp.emjm(m, X), Jfd) < 1e-6
