"""Chunked execution: threads and a 2-worker Dask LocalCluster the tests start themselves.

The cluster's workers are separate processes, so the model really travels by pickle; the
test compares every number with the same chunks computed serially in this process, to
rounding (``_same``): numba's machine code compiled in one process and the same code loaded
from its cache in another can differ in the last bits (numba issue #10617), so a worker
that loads a kernel this process compiled need not give its bits.
"""
import dataclasses

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import pkmerror as pe
from pkmerror.core import execution
from pkmerror.analysis import workspace
from pkmerror.cli.base import app
from pkmerror.errors import InputError, UnreachablePoseError


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster
    cl = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address="127.0.0.1:0", silence_logs=50)
    try:
        yield cl
    finally:
        cl.close()


@pytest.fixture(scope="module")
def client(cluster):
    # through the address, as --scheduler ADDRESS does
    with execution.get_client(cluster.scheduler_address) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


def _same(a, b, rel: float = 1e-12) -> None:
    """a equals b to rounding: the same shape and NaNs, |a - b| <= rel max |b|."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    scale = np.nanmax(np.abs(b)) if np.isfinite(b).any() else 0.0
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=rel * scale)


def _serial(m, X, chunk, **kw):
    parts = [pe.emjm(m, X[a:a + chunk], return_cond=True, **kw)
             for a in range(0, len(X), chunk)]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def test_cluster_emjm_equals_serial_to_rounding(pkmt5, client):
    X = workspace.sample(pkmt5, 700, seed=3)           # 700 = 2 chunks of 300 and a tail
    J, cond = pe.emjm(pkmt5, X, client=client, chunk=300, return_cond=True)
    Js, cs = _serial(pkmt5, X, 300)
    _same(J, Js)
    _same(cond, cs)
    # and it is the EMJM: one unchunked call agrees to the IK's convergence
    scale = np.abs(Js).max()
    assert np.abs(J - pe.emjm(pkmt5, X)).max() < 1e-8 * scale
    # the nominal IK given: sliced per chunk; a float32 out= array filled as chunks arrive
    ik = pe.solve_ik(pkmt5, X)
    out = np.empty((700, 6, pkmt5.n_errors), np.float32)
    r = pe.emjm(pkmt5, X, ik=ik, client=client, chunk=300, out=out)
    assert r is out
    want = np.concatenate([pe.emjm(pkmt5, X[a:a + 300], ik=_ik_slice(ik, a, a + 300))
                           for a in range(0, 700, 300)])
    _same(out, want.astype(np.float32), rel=1e-6)          # (float32: its rounding)
    # a Configuration as X: the same chunks as X with its ik
    _same(pe.emjm(pkmt5, ik, client=client, chunk=300),
          pe.emjm(pkmt5, X, ik=ik, client=client, chunk=300))
    # batch shapes: a single pose and a (2, 3) grid
    _same(pe.emjm(pkmt5, X[5], client=client), pe.emjm(pkmt5, X[5]))
    Xg = X[:6].reshape(2, 3, -1)
    assert pe.emjm(pkmt5, Xg, client=client, chunk=4).shape == (2, 3, 6, pkmt5.n_errors)


def _ik_slice(ik, a, b):
    return dataclasses.replace(ik, X=ik.X[a:b], T_ee=ik.T_ee[a:b], q=ik.q[a:b],
                               residual=ik.residual[a:b])


def test_cluster_errors_keep_their_type_and_whole_sample_indices(pkmt5, client):
    X = workspace.sample(pkmt5, 40, seed=1)
    X[27, 2] = -2000.0                                 # outside W, in the second chunk
    with pytest.raises(UnreachablePoseError) as ei:
        pe.emjm(pkmt5, X, client=client, chunk=16)
    assert list(ei.value.indices) == [27]
    assert str(ei.value).startswith("poses 16..31:") and "z = -2000" in str(ei.value)


def test_map_chunks_threads_and_cluster_agree_in_order(client):
    X = np.arange(103.0)
    f = np.cumsum                                      # depends on the chunk's contents
    want = [(a, np.cumsum(X[a:a + 10])) for a in range(0, 103, 10)]
    for kw in ({}, {"workers": 3}, {"client": client}):
        got = list(execution.map_chunks(f, X, 10, **kw))
        assert [a for a, _ in got] == [a for a, _ in want], kw
        for (_, g), (_, w) in zip(got, want):
            np.testing.assert_array_equal(g, w)
    # shared arguments go to every call; a bounded window still yields everything
    got = list(execution.map_items(np.multiply, range(7), client=client, shared=(3,),
                                   window=2))
    assert got == [3 * i for i in range(7)]
    with pytest.raises(InputError, match="chunk"):
        list(execution.map_chunks(f, X, 0))


def _scaled_rows(m, X, ik=None, return_cond=False, workers=1, dtype=None, scale=1.0):
    """A pose function of the shape execution chunks: values (N, 2) and a cond (N,)."""
    V = np.stack([scale * X[:, 0], X[:, 0] + len(X)], axis=-1)
    return (V, X[:, 1]) if return_cond else V


def test_execution_chunks_any_pose_function(pkmt5):
    """pose_chunks takes the function it runs (execution imports no layer above it): each
    chunk, in order, is that function of that chunk with the keywords passed through."""
    X = np.column_stack([np.arange(10.0), -np.arange(10.0)])
    got = list(execution.pose_chunks(_scaled_rows, pkmt5, X, chunk=4, scale=2.0))
    assert [a for a, _, _ in got] == [0, 4, 8]
    V = np.concatenate([v for _, v, _ in got])
    sizes = np.repeat([4, 4, 2], [4, 4, 2])               # each row sees its chunk's length
    np.testing.assert_array_equal(V, np.column_stack([2 * X[:, 0], X[:, 0] + sizes]))
    np.testing.assert_array_equal(np.concatenate([c for _, _, c in got]), X[:, 1])


def test_bad_scheduler_addresses_are_one_line_user_errors(tmp_path):
    for addr, why in (("tcp://127.0.0.1:1", "cannot connect"), ("nonsense", "port"),
                      ("foo://x:1", "scheme")):
        with pytest.raises(InputError, match=why):
            with execution.get_client(addr):
                pass
    r = CliRunner().invoke(app, ["emjm", "pkmt5", "--samples", "8", "--out",
                                 str(tmp_path / "J.nc"), "--scheduler", "tcp://127.0.0.1:1"])
    assert r.exit_code == 2 and "error: --scheduler" in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "J.nc").exists()
    with execution.get_client(None) as c:
        assert c is None


def test_emjm_command_on_a_local_cluster_writes_the_serial_file(tmp_path):
    args = ["emjm", "pkmt5", "--samples", "700", "--chunk", "256", "--seed", "4"]
    r1 = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "serial.nc")])
    r2 = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "dask.nc"),
                                  "--scheduler", "local", "--workers", "2"])
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    with xr.open_dataset(tmp_path / "serial.nc", engine="h5netcdf") as a, \
            xr.open_dataset(tmp_path / "dask.nc", engine="h5netcdf") as b:
        assert a.J.shape == (700, 6, 51)
        _same(a.J.values, b.J.values)
        _same(a.cond.values, b.cond.values)
        np.testing.assert_array_equal(a.X.values, b.X.values)


def test_study_sends_its_sample_emjm_to_the_cluster(pkmt5, client, tmp_path):
    from pkmerror.analysis import study
    kw = dict(n_samples=64, monte_carlo=5, validate_poses=0, grid=(3, 3))
    a = study.run_study(pkmt5, **kw)
    b = study.run_study(pkmt5, client=client, **kw)
    _same(a.J, b.J)
    _same(a.cond, b.cond)
    # the analyze command parses --scheduler: an unreachable one is a one-line user error
    r = CliRunner().invoke(app, ["analyze", "pkmt5", "--out", str(tmp_path / "rep"),
                                 "--samples", "8", "--scheduler", "tcp://127.0.0.1:1"])
    assert r.exit_code == 2 and "error: --scheduler" in r.output, r.output
    assert not (tmp_path / "rep").exists()


def test_sweep_designs_on_worker_processes_equal_serial(pkmt5, client):
    from pkmerror import sweep
    kw = dict(n_samples=32, monte_carlo=10, verify_draws=3)
    a = sweep.sweep(pkmt5, {"l2": [700.0, 1300.0]}, **kw)
    b = sweep.sweep(pkmt5, {"l2": [700.0, 1300.0]}, client=client, **kw)
    assert set(a.variables) == set(b.variables) and a.attrs.keys() == b.attrs.keys()
    for name, v in a.variables.items():                 # each to rounding of its own scale
        assert v.dims == b[name].dims, name
        if v.dtype.kind == "f":
            _same(v.values, b[name].values, rel=1e-10)
        else:
            np.testing.assert_array_equal(v.values, b[name].values)
    for k, v in a.attrs.items():
        if isinstance(v, float):
            assert np.isclose(v, b.attrs[k], rtol=1e-6, atol=0, equal_nan=True), k
        else:
            assert np.array_equal(v, b.attrs[k]), k
    assert list(b.status.values) == ["does not assemble", "ok"]
