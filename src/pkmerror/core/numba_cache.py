"""Recovery from a damaged numba cache: a kernel call never stays broken.

numba (``cache=True``) keeps each compiled function in an index file
``<module>.<function>-<line>.pyXY.nbi`` and data files ``...<k>.nbc``, in ``__pycache__``
beside the source file (or under ``NUMBA_CACHE_DIR``; ``dispatcher._cache._cache_path``
says where). A kill or a full disk while they are written, or any other damage (random
bytes in a ``.nbc``, an empty or truncated ``.nbi``), makes the loading raise
(UnpicklingError, EOFError...) at the first call of the function, in every process, until
someone deletes the files.

:func:`call` runs any cached njit function (a numba dispatcher) ``fn(*args)``. When the call
fails inside numba's cache code (the traceback passes through ``numba/core/caching.py``),
it checks the cache files of every cached function of ``fn``'s module (the functions it
calls have their own files), removes the index and data files of those that do not load
and of the function whose cache raised (a data file may unpickle but not rebuild), only
those, says so in one line on stderr, and calls again: numba recompiles and
writes them anew. If the cache still fails (a read-only folder, a full disk while
saving), caching is switched off for those functions in this process (they compile in
memory, one line on stderr says so) and the call is made once more. Any other exception
of the call is raised unchanged. Nothing here knows the kernels: a rewritten engine wraps
its entry points in ``call`` the same way.
"""
from __future__ import annotations

import glob
import os
import sys

__all__ = ["call", "damaged_files", "repair"]

_CACHING = os.path.join("numba", "core", "caching.py")


def _from_cache(exc: BaseException) -> bool:
    """True if ``exc`` was raised inside numba's cache code (loading or saving)."""
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.endswith(_CACHING):
            return True
        tb = tb.tb_next
    return False


def _dispatchers(fn) -> list:
    """``fn`` and every numba dispatcher in its module (the functions it calls)."""
    from numba.core.dispatcher import Dispatcher
    mod = sys.modules.get(getattr(getattr(fn, "py_func", fn), "__module__", ""), None)
    found = [fn] + [v for v in vars(mod).values() if isinstance(v, Dispatcher)] if mod else [fn]
    out, seen = [], set()
    for d in found:
        if id(d) not in seen and getattr(d, "_cache", None) is not None:
            seen.add(id(d))
            out.append(d)
    return out


def _files(cf) -> tuple[str, list[str]]:
    """The index path of an IndexDataCacheFile and all its data files on disk."""
    base = cf._index_path[:-len(".nbi")]
    return cf._index_path, sorted(glob.glob(glob.escape(base) + ".*.nbc"))


def damaged_files(fn) -> list[str]:
    """Cache files (index and data) of ``fn``'s module's cached functions that do not
    load: for each function whose index or one of whose data files fails, its index and
    all its data files."""
    bad = []
    for d in _dispatchers(fn):
        cf = getattr(d._cache, "_cache_file", None)
        if cf is None or not os.path.exists(cf._index_path):
            continue
        try:
            for name in set(cf._load_index().values()):
                if os.path.exists(cf._data_path(name)):
                    cf._load_data(name)
        except Exception:                  # noqa: BLE001 - any failure means damaged
            index, data = _files(cf)
            bad += [index] + data
    return bad


def _failing_files(exc: BaseException) -> list[str]:
    """The cache files of the function whose cache code raised ``exc`` (from the
    traceback: a data file that unpickles but does not rebuild is found only so)."""
    out = []
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.endswith(_CACHING):
            obj = tb.tb_frame.f_locals.get("self")
            cf = obj if hasattr(obj, "_index_path") else getattr(obj, "_cache_file", None)
            if hasattr(cf, "_index_path"):
                index, data = _files(cf)
                out += [index] + data
        tb = tb.tb_next
    return out


def repair(fn, exc: BaseException | None = None) -> list[str]:
    """Remove the damaged cache files of ``fn``'s module (see :func:`damaged_files`), and
    those of the function whose cache raised ``exc``; return those removed."""
    removed = []
    paths = damaged_files(fn) + (_failing_files(exc) if exc is not None else [])
    for path in dict.fromkeys(paths):
        try:
            os.unlink(path)
            removed.append(path)
        except OSError:                    # gone already (another process), or read-only
            pass
    return removed


def _disable(fn) -> None:
    from numba.core.caching import NullCache
    for d in _dispatchers(fn):
        d._cache = NullCache()


def _say(text: str) -> None:
    sys.stderr.write(f"note: {text}\n")
    sys.stderr.flush()


def call(fn, *args):
    """``fn(*args)`` for a cached numba dispatcher ``fn``, recovering from a damaged cache
    (see the module notes)."""
    try:
        return fn(*args)
    except Exception as exc:               # noqa: BLE001 - only cache failures are handled
        if not _from_cache(exc):
            raise
        first = exc
    name = getattr(fn, "__name__", "kernel")
    removed = repair(fn, first)
    if removed:
        _say(f"the numba cache of {name} was damaged ({type(first).__name__}); removed "
             f"{len(removed)} file(s) in {os.path.dirname(removed[0])}; recompiling")
        try:
            return fn(*args)
        except Exception as exc:           # noqa: BLE001
            if not _from_cache(exc):
                raise
            first = exc
    _disable(fn)
    _say(f"the numba cache of {name} fails ({type(first).__name__}: {first}); compiling "
         f"without the cache for this run")
    return fn(*args)
