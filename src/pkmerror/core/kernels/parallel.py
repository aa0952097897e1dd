"""A new general kernel compiled on two processes.

numba compiles on one thread, and a new model's general kernel is tens of seconds of it
(``benchmarks/bench_compile.py``). Each entry of the kernel calls two halves that share
nothing but the runtime's helpers: ``run`` the limbs' IK (``ik_pose``'s leaves) and the
EMJM (``emjm_pose`` and its leaves), ``run_fk`` the exact FK's evaluation and its step
(the module's ``PARTS``). The first call of an entry of a kernel this process has just
written compiles them at the same time: a helper process (``python -m
pkmerror.core.kernels.parallel``) compiles the entry from the same argument types, which
types the first half first and saves each function to numba's disk cache, and exits
where the entry reaches the second half's callee; meanwhile this process compiles that
callee on its own (with the signature the entry gives it: ``PARTS``). Then it waits for
the helper and compiles the entry, loading the first half from the cache.

Nothing can be half-shared: while the helper runs, this process saves nothing to the
cache (it keeps its saves until the helper has exited), so two processes never save
different signatures of one function at once, and a cache index never names another
process's data. A helper that fails or is not there leaves this process to compile
everything itself, as without it. ``PKMERROR_COMPILE_JOBS=1`` turns the helper off.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import numba
import numpy as np

from pkmerror.core.kernels import codegen

_LOCK = threading.Lock()
_TRIED: set[tuple[str, str]] = set()     # (module, entry) compiled here or tried
_WAIT = 600.0            # s: the longest wait for a helper before it is stopped


def jobs() -> int:
    """Processes compiling a new kernel: ``PKMERROR_COMPILE_JOBS`` (1 or 2), else 2 where
    this process may run on two cores or more and can start a Python (not a frozen
    program)."""
    env = os.environ.get("PKMERROR_COMPILE_JOBS", "").strip()
    if env:
        return 1 if env == "1" else 2
    if getattr(sys, "frozen", False) or not sys.executable:    # no Python to start
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)
    return 2 if cores > 1 else 1


def miniature(a):
    """An argument of the same numba type as ``a`` and almost no size (a C-contiguous array
    by a 1-element one of its dtype and dimensions; tuples element by element): the helper
    compiles from the types only and runs no pose."""
    if isinstance(a, np.ndarray) and a.flags.c_contiguous and a.flags.writeable:
        return np.zeros((1,) * a.ndim, a.dtype)
    if isinstance(a, tuple):
        parts = [miniature(x) for x in a]
        return type(a)(*parts) if hasattr(a, "_fields") else tuple(parts)
    return a


def compile_run(module, entry: str, args: tuple, J: np.ndarray, scratch) -> bool:
    """Compile ``module``'s ``entry`` (``run`` or ``run_fk``) for ``entry(lo, hi, *args,
    scratch())`` (J: the J among args) on two processes where ``module`` was written by
    this process (nothing of it can be in numba's cache before) and ``entry`` is not
    compiled yet; else nothing. True if a helper ran (a failure here is left to the
    entry's own compile, which reports it)."""
    with _LOCK:
        key, disp = (module.__name__, entry), getattr(module, entry)
        if module.__name__ not in codegen.WRITTEN or key in _TRIED or \
                getattr(disp, "overloads", True):       # (True: numba's JIT is off)
            return False
        _TRIED.add(key)
        if jobs() < 2 or entry not in getattr(module, "PARTS", {}):
            return False
        callee, part = module.PARTS[entry]
        w = scratch()                   # work() compiled first: the helper loads it
        fd, argfile = tempfile.mkstemp(prefix="pkmerror-compile-", suffix=".pickle")
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump(miniature(args), f)
            with _saves_deferred():
                helper = _start(module, entry, argfile)
                try:
                    getattr(module, callee).compile(
                        tuple(numba.typeof(a) for a in part(w, J)))
                except Exception:       # the entry compiles it again and says why it fails
                    pass
                finally:
                    _finish(helper)
            return helper is not None
        except (OSError, pickle.PicklingError):     # no helper: the entry compiles it all
            return False
        finally:
            os.unlink(argfile)          # our own temporary file


def _start(module, entry: str, argfile: str):
    """The helper process compiling ``module``'s ``entry`` from the arguments in
    ``argfile``, or None if it cannot start."""
    src = str(Path(__file__).resolve().parents[3])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [src] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "pkmerror.core.kernels.parallel", module.__file__,
             module.__name__, entry, argfile], env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None


def _finish(helper) -> None:
    """Wait for the helper (stopped after ``_WAIT`` s: this process then compiles what it
    left)."""
    if helper is None:
        return
    try:
        helper.wait(timeout=_WAIT)
    except BaseException as exc:        # past the wait, or an interrupt: it stops too
        helper.kill()
        helper.wait()
        if not isinstance(exc, subprocess.TimeoutExpired):
            raise


class _Deferred:
    """A dispatcher's disk cache that loads as before and keeps its saves (this process's
    cache while the helper runs)."""

    def __init__(self, cache):
        self.cache, self.saves = cache, []

    def load_overload(self, sig, target_context):
        return self.cache.load_overload(sig, target_context)

    def save_overload(self, sig, cres):
        self.saves.append((sig, cres))

    def __getattr__(self, name):
        return getattr(self.cache, name)


@contextmanager
def _saves_deferred():
    """Every pkmerror dispatcher (the runtime's and the generated modules') keeps its
    disk-cache saves until the block ends, then saves them."""
    from numba.core.dispatcher import Dispatcher
    held = {}
    for name, mod in list(sys.modules.items()):
        if name.startswith("pkmerror") and mod is not None:
            for v in list(vars(mod).values()):
                if isinstance(v, Dispatcher) and id(v) not in held and \
                        not isinstance(v._cache, _Deferred):
                    held[id(v)] = v
                    v._cache = _Deferred(v._cache)
    try:
        yield
    finally:
        for v in held.values():
            deferred, v._cache = v._cache, v._cache.cache
            for sig, cres in deferred.saves:
                v._cache.save_overload(sig, cres)


def _helper(path: str, name: str, entry: str, argfile: str) -> None:
    """The helper process: import the generated module, compile its ``entry`` from the
    arguments' types (each function saved to the cache as it is compiled), and exit where
    the entry reaches the callee the other process compiles (``PARTS``)."""
    import importlib.util

    from numba.core import event

    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    other = getattr(mod, mod.PARTS[entry][0])

    class Stop(event.Listener):
        def on_start(self, ev):
            if ev.data["dispatcher"] is other:
                os._exit(0)             # every function compiled so far is saved

        def on_end(self, ev):
            pass

    event.register("numba:compile", Stop())
    with open(argfile, "rb") as f:
        args = pickle.load(f)
    getattr(mod, entry)(0, 0, *args, mod.work(args[0]))


if __name__ == "__main__":
    _helper(*sys.argv[1:5])
