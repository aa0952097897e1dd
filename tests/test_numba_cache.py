"""pkmerror.core.numba_cache: a damaged numba cache is repaired (only the damaged function's
files removed, recompiled, one line on stderr), never left breaking every call. A small
cached module in a temporary folder stands for the kernels (compiles in about a second)."""
from __future__ import annotations

import os
import pickle
import resource
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import pkmerror

SRC = str(Path(pkmerror.__file__).resolve().parents[1])

MODULE = textwrap.dedent("""
    import numba

    @numba.njit(cache=True)
    def _square(x):
        return x * x

    @numba.njit(cache=True)
    def entry(x):
        return _square(x) + 1.0
""")

RUN = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[1])
    import tinykernel
    from pkmerror.core.numba_cache import call
    arg = float(sys.argv[2]) if sys.argv[2] != "text" else "text"
    print(call(tinykernel.entry, arg))
""")


def run(folder: Path, arg="3", limit=None):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("NUMBA_DISABLE_JIT", None)
    pre = None if limit is None else (
        lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    return subprocess.run([sys.executable, str(folder / "run.py"), str(folder), arg],
                          env=env, capture_output=True, text=True, timeout=300,
                          preexec_fn=pre)


@pytest.fixture
def cached(tmp_path):
    (tmp_path / "tinykernel.py").write_text(MODULE)
    (tmp_path / "run.py").write_text(RUN)
    r = run(tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == "10.0", r.stderr
    files = sorted(p.name for p in (tmp_path / "__pycache__").iterdir()
                   if p.suffix in (".nbi", ".nbc"))
    assert any(f.startswith("tinykernel.entry") for f in files)
    assert any(f.startswith("tinykernel._square") for f in files)
    return tmp_path


def cache_file(folder: Path, func: str, suffix: str) -> Path:
    return next(p for p in (folder / "__pycache__").iterdir()
                if p.name.startswith(f"tinykernel.{func}-") and p.name.endswith(suffix))


def snapshot(folder: Path, func: str) -> dict:
    return {p.name: p.read_bytes() for p in (folder / "__pycache__").iterdir()
            if p.name.startswith(f"tinykernel.{func}-")}


@pytest.mark.parametrize("damage", ["random nbc", "empty nbi", "truncated nbi",
                                    "wrong pickle nbc"])
def test_a_damaged_cache_is_repaired_and_the_call_answers(cached, damage):
    if damage == "random nbc":
        cache_file(cached, "entry", ".1.nbc").write_bytes(os.urandom(300))
    elif damage == "wrong pickle nbc":              # unpickles, but is no compiled code
        cache_file(cached, "entry", ".1.nbc").write_bytes(pickle.dumps((1, "x")))
    else:
        nbi = cache_file(cached, "entry", ".nbi")
        nbi.write_bytes(b"" if damage == "empty nbi" else nbi.read_bytes()[:7])
    square = snapshot(cached, "_square")
    r = run(cached, "4")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "17.0"                    # 4 * 4 + 1, recompiled
    notes = r.stderr.strip().splitlines()
    assert len(notes) == 1 and "damaged" in notes[0] and "recompiling" in notes[0], r.stderr
    assert snapshot(cached, "_square") == square         # the sound function's files stay
    # written anew: the next process loads them silently
    r = run(cached, "5")
    assert r.returncode == 0 and r.stdout.strip() == "26.0" and r.stderr == "", r.stderr


def test_a_damaged_callee_cache_is_repaired(cached):
    """Only the callee's index is damaged; the caller recompiles (its source changed) and
    so loads the callee's cache: the callee's two files go, the caller's stay."""
    cache_file(cached, "_square", ".nbi").write_bytes(b"")
    with open(cached / "tinykernel.py", "a") as fh:
        fh.write("# changed: the caller's cache is stale\n")
    r = run(cached, "2")
    assert r.returncode == 0 and r.stdout.strip() == "5.0", r.stderr
    assert "damaged" in r.stderr and "removed 2 file(s)" in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1


def test_a_cache_that_cannot_be_written_falls_back_to_no_cache(tmp_path):
    (tmp_path / "tinykernel.py").write_text(MODULE)
    (tmp_path / "run.py").write_text(RUN)
    r = run(tmp_path, "3", limit=1024)                   # ulimit -f: the .nbc cannot be saved
    assert r.returncode == 0 and r.stdout.strip() == "10.0", r.stderr
    assert "without the cache" in r.stderr and r.stderr.count("\n") == 1


def test_other_errors_of_the_call_are_raised_unchanged(cached):
    r = run(cached, "text")                              # a typing error, not the cache
    assert r.returncode != 0 and "TypingError" in r.stderr and "note:" not in r.stderr
