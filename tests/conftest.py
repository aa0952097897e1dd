"""Shared fixtures: the built-in reference machine and the small test models."""
from __future__ import annotations

from pathlib import Path

import pytest

import pkmerror

MODELS = Path(__file__).with_name("models")


@pytest.fixture(scope="session")
def pkmt5():
    """The built-in reference machine of docs/pkmt5.md (named error set)."""
    return pkmerror.load_model("pkmt5")


@pytest.fixture(scope="session")
def fivebar_path() -> Path:
    """Path of the planar five-bar, the smallest complete model (docs/model-format.md)."""
    return MODELS / "fivebar.toml"
