"""`pkmerror emjm`: the EMJM over a dense sample, streamed into netCDF in blocks."""
import signal

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.cli.base import app
from fakes import interrupted_run


def invoke(*args):
    return CliRunner().invoke(app, ["emjm", *[str(a) for a in args]], prog_name="pkmerror")


def test_emjm_command_streams_the_same_numbers(tmp_path):
    out = tmp_path / "J.nc"
    r = invoke("pkmt5", "--out", out, "--samples", 300, "--chunk", 128, "--seed", 2)
    assert r.exit_code == 0, r.output
    assert not list(tmp_path.glob(".*tmp*"))
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        m = pe.load_model("pkmt5")
        assert list(ds.error.values) == list(m.error_names)
        assert ds.J.shape == (300, 6, m.n_errors) and ds.J.dtype == np.float64
        assert ds.attrs["written_by"] == f"pkmerror {pe.__version__}"
        # blocks of 128 poses give exactly what one call gives
        np.testing.assert_allclose(ds.J.values, pe.emjm(m, ds.X.values), rtol=0, atol=1e-9)
        assert np.all((ds.cond.values > 1) & (ds.cond.values < 100))


def test_emjm_command_float32_and_bad_outputs(tmp_path):
    out = tmp_path / "J32.nc"
    r = invoke("prs3", "--out", out, "--samples", 3, "--sampler", "grid", "--float32")
    assert r.exit_code == 0, r.output
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.J.dtype == np.float32 and ds.J.shape[0] == 27        # 3 points per axis
    blocker = tmp_path / "afile"
    blocker.write_text("")
    for args, msg in ((["--out", blocker / "J.nc"], f"--out '{blocker / 'J.nc'}' is not writable"),
                      (["--out", tmp_path / "J.txt"], "use a .nc file name"),
                      (["--out", tmp_path / "J.nc", "--sampler", "halton"], "'halton'")):
        r = invoke("pkmt5", "--samples", 8, *args)
        assert r.exit_code == 2 and r.output.count("\n") == 1 and msg in r.output, r.output
    assert not (tmp_path / "J.nc").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["J32.nc", "afile"]


def test_emjm_replaces_its_own_file_and_keeps_a_foreign_one(tmp_path):
    out = tmp_path / "J.nc"
    assert invoke("prs3", "--out", out, "--samples", 4).exit_code == 0
    # an earlier pkmerror file is replaced without --force
    r = invoke("prs3", "--out", out, "--samples", 8)
    assert r.exit_code == 0, r.output
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.J.shape[0] == 8
    # a netCDF file someone else wrote is not replaced without --force
    theirs = tmp_path / "theirs.nc"
    xr.Dataset({"T": ("t", np.arange(3.0))}).to_netcdf(theirs, engine="h5netcdf")
    before = theirs.read_bytes()
    r = invoke("prs3", "--out", theirs, "--samples", 4)
    assert r.exit_code == 2 and "not a file pkmerror wrote" in r.output and "--force" in r.output
    assert theirs.read_bytes() == before
    r = invoke("prs3", "--out", theirs, "--samples", 4, "--force")
    assert r.exit_code == 0, r.output
    with xr.open_dataset(theirs, engine="h5netcdf") as ds:
        assert "J" in ds and ds.attrs["written_by"].startswith("pkmerror")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["J.nc", "theirs.nc"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_emjm_interrupted_leaves_no_temporary(tmp_path, sig):
    # a real run in a subprocess, interrupted while its temporary file is being written
    out = tmp_path / "J.nc"
    rc, stdout, stderr = interrupted_run(
        ["emjm", "pkmt5", "--out", str(out), "--samples", "100000", "--chunk", "200"],
        lambda: bool(list(tmp_path.glob(".J.nc.tmp-*"))), sig,
        settle=0.3)                        # inside the block loop
    assert rc != 0, stdout
    assert "Traceback" not in stderr, stderr
    assert list(tmp_path.iterdir()) == []
