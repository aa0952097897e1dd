"""Misspelt keys in a model file are refused with the field named, never ignored."""
from pathlib import Path

import pytest

import pkmerror as pe

TEXT = (Path(pe.__file__).with_name("machines") / "pkmt5.toml").read_text()


@pytest.mark.parametrize("old, new, message", [
    ('origin = "A1"', 'orgin = "A1"', "limb[0] (L1).joint[0] (R1).orgin: unknown key; did you mean 'origin'?"),
    ("actuated = true", "acutated = true", "limb[0] (L1).joint[3] (P4).acutated: unknown key; did you mean 'actuated'?"),
    ('kind = "length" }', 'kind = "length", sgn = 1 }', ".errors[0].sgn: unknown key; did you mean 'sign'?"),
    ("[workspace]\n", "[workspace]\nzz = [0, 1]\n", "workspace.zz: unknown key; did you mean 'z'?"),
    ("[task]\n", "[task]\nfre = []\n", "task.fre: unknown key; did you mean 'free'?"),
    ('mirror_of = "L2"', 'mirror = "L2"', "limb[2] (L3).mirror: unknown key; did you mean 'mirror_of'?"),
    ("[machine]\n", "[machine]\nlenght_scale = 1\n", "machine.lenght_scale: unknown key"),
    ("[[limb.closure]]\n  a = \"R5\"", "[[limb.closure]]\n  aa = \"R5\"", "closure[0].aa: unknown key"),
])
def test_misspelt_key_is_named(old, new, message):
    assert old in TEXT
    with pytest.raises(pe.ModelError) as exc:
        pe.loads_model(TEXT.replace(old, new, 1))
    assert message in str(exc.value)


def test_unknown_top_level_section():
    with pytest.raises(pe.ModelError, match=r"^workspaces: unknown key; did you mean 'workspace'\?"):
        pe.loads_model(TEXT + "\n[workspaces]\nx = [0, 1]\n")
