"""pkmerror.core.kernels.parallel: a new general kernel compiled on two processes (its EMJM
and its exact FK) gives the same numbers as one process, bit for bit; a helper that fails
leaves this process to compile everything; while the helper runs this process saves
nothing to numba's cache. Each case compiles the five-bar on an empty cache in a child
process."""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from collections import namedtuple
from pathlib import Path

import numba
import numpy as np
import pytest

import pkmerror
from pkmerror.core.kernels import parallel

SRC = str(Path(pkmerror.__file__).resolve().parents[1])

CHILD = textwrap.dedent("""
    import hashlib, json, subprocess, sys
    import numpy as np
    from numba.core import event
    compiled = []

    class Seen(event.Listener):
        def on_start(self, e):
            pass

        def on_end(self, e):
            compiled.append(e.data["dispatcher"].py_func.__name__)

    event.register("numba:compile", Seen())
    from pkmerror.core.kernels import parallel
    helped = []
    compile_run = parallel.compile_run
    parallel.compile_run = lambda module, entry, *a: helped.append(
        (entry, compile_run(module, entry, *a)))
    if sys.argv[1] == "failing":        # a helper that exits at once, having compiled nothing
        parallel._start = lambda module, entry, argfile: subprocess.Popen(
            [sys.executable, "-c", "raise SystemExit(3)"])
    import pkmerror as pe
    m = pe.load_model("fivebar")
    lo, hi = m.workspace_lower, m.workspace_upper
    X = lo + (hi - lo) * np.random.default_rng(3).random((40, lo.size))
    J = np.ascontiguousarray(pe.emjm(m, X))
    g = 0.01 * np.random.default_rng(4).standard_normal(m.n_errors)
    E = np.ascontiguousarray(pe.pose_error(m, X[:10], g))     # the exact FK with errors
    digest = lambda a: hashlib.sha256(a.tobytes()).hexdigest()
    print(json.dumps({"helped": sorted({e for e, h in helped if h}), "compiled": compiled,
                      "J": digest(J), "E": digest(E),
                      "finite": bool(np.isfinite(J).all() and np.isfinite(E).all())}))
""")


def child(tmp_path: Path, case: str, jobs: str) -> dict:
    cache = tmp_path / case
    cache.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PKMERROR_COMPILE_JOBS=jobs,
               PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("NUMBA_DISABLE_JIT", None)
    r = subprocess.run([sys.executable, "-c", CHILD, case], env=env, capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_two_processes_compile_the_kernel_one_process_does(tmp_path):
    one = child(tmp_path, "serial", "1")
    two = child(tmp_path, "helped", "2")
    failing = child(tmp_path, "failing", "2")
    assert one["finite"] and one["helped"] == []
    # the first halves: the IK's leaves (run), the exact FK's evaluation (run_fk)
    ik = {n for n in one["compiled"] if n.startswith(("eval_", "step_", "closed_"))
          and not n.endswith("_fk")}
    fk = {"eval_fk", "chord_step_fk"}
    assert ik and fk <= set(one["compiled"])
    assert {"emjm_pose", "run", "step_fk", "run_fk"} <= set(one["compiled"])
    # the helpers compiled them: this process did not, and loaded them
    assert two["helped"] == failing["helped"] == ["run", "run_fk"]
    assert not (ik | fk) & set(two["compiled"])
    # once each: the signature this process compiled them with is the one the entry uses
    assert two["compiled"].count("emjm_pose") == two["compiled"].count("step_fk") == 1
    # helpers that compiled nothing: this process compiled everything
    assert ik | fk <= set(failing["compiled"])
    assert one["J"] == two["J"] == failing["J"] and one["E"] == two["E"] == failing["E"]


PROBE = textwrap.dedent("""
    import numba

    @numba.njit(cache=True)
    def probe(x):
        return 2.0 * x
""")


def test_this_process_saves_nothing_while_the_helper_runs(tmp_path):
    (tmp_path / "probe.py").write_text(PROBE)
    name = "pkmerror_probe_parallel"        # a pkmerror module: its saves are held
    spec = importlib.util.spec_from_file_location(name, tmp_path / "probe.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
        folder = Path(mod.probe._cache.cache_path)
        index = lambda: [p for p in folder.glob("*.nbi") if "probe" in p.name] \
            if folder.is_dir() else []
        with parallel._saves_deferred():
            assert mod.probe(3.0) == 6.0
            assert index() == []            # compiled, not saved
        assert len(index()) == 1            # saved once the block ends
    finally:
        del sys.modules[name]


def test_a_miniature_has_the_arguments_types():
    Pair = namedtuple("Pair", ["a", "b"])
    big = np.zeros((50, 6, 7))
    args = (np.ones(9), Pair(np.zeros((4, 3), np.float32), np.arange(5)), 3, 1e-10, True,
            big, big[:, ::2], np.zeros((2, 2, 4, 4)))
    small = parallel.miniature(args)
    assert [numba.typeof(a) for a in small] == [numba.typeof(a) for a in args]
    assert small[5].size == 1 and small[6] is args[6]   # not contiguous: as it is


@pytest.mark.parametrize("value, jobs", [("1", 1), ("2", 2), ("4", 2)])
def test_the_jobs_setting(monkeypatch, value, jobs):
    monkeypatch.setenv("PKMERROR_COMPILE_JOBS", value)
    assert parallel.jobs() == jobs
