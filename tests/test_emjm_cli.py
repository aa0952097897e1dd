"""`pkmerror emjm`: the EMJM over a dense sample, streamed into netCDF in blocks."""
import numpy as np
import xarray as xr
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.cli import app


def test_emjm_command_streams_the_same_numbers(tmp_path):
    out = tmp_path / "J.nc"
    r = CliRunner().invoke(app, ["emjm", "pkmt5", "--out", str(out), "--samples", "300",
                                 "--chunk", "128", "--seed", "2"])
    assert r.exit_code == 0, r.output
    assert not list(tmp_path.glob(".*tmp*"))
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        m = pe.load_model("pkmt5")
        assert list(ds.error.values) == list(m.error_names)
        assert ds.J.shape == (300, 6, m.n_errors) and ds.J.dtype == np.float64
        # blocks of 128 poses give exactly what one call gives
        np.testing.assert_allclose(ds.J.values, pe.emjm(m, ds.X.values), rtol=0, atol=1e-9)
        assert np.all((ds.cond.values > 1) & (ds.cond.values < 100))


def test_emjm_command_float32_and_bad_outputs(tmp_path):
    out = tmp_path / "J32.nc"
    r = CliRunner().invoke(app, ["emjm", "prs3", "--out", str(out), "--samples", "3",
                                 "--sampler", "grid", "--float32"])
    assert r.exit_code == 0, r.output
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.J.dtype == np.float32 and ds.J.shape[0] == 27        # 3 points per axis
    blocker = tmp_path / "afile"
    blocker.write_text("")
    for args, msg in ((["--out", str(blocker / "J.nc")], "not writable"),
                      (["--out", str(tmp_path / "J.txt")], ".nc"),
                      (["--out", str(tmp_path / "J.nc"), "--sampler", "halton"], "halton")):
        r = CliRunner().invoke(app, ["emjm", "pkmt5", "--samples", "8", *args])
        assert r.exit_code == 2 and msg in r.output, r.output
    assert not (tmp_path / "J.nc").exists()
