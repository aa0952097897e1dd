"""Chunked execution of pose functions: in this process, on threads, or on a Dask cluster.

Every batched function of the library takes poses along its first axis and treats them
independently, so a big sample can be cut into chunks and the chunks computed anywhere:

- :func:`map_chunks` ``(fn, X, chunk)`` yields ``(start, fn(X[start:start+chunk]))`` in
  order: one after the other by default, on ``workers`` threads of this process, or on the
  workers of a ``distributed.Client``. On a cluster the shared arguments (the model) are
  sent once to every worker (``client.scatter``), a bounded window of chunks is in flight
  and results come back in order as they finish, so a caller can stream them into a file
  with memory bounded by the window, not by the sample.
- :func:`map_items` is the same over any list of work items (one design of a sweep each).
- :func:`pose_chunks` / :func:`pose_on_client`: a pose function (one that takes
  ``ik=`` and ``return_cond=``) over chunks; ``errormodel.emjm`` passes itself, for
  ``pkmerror emjm --scheduler`` and ``pe.emjm(m, X, client=...)``. This module imports
  no layer above it.
- :func:`get_client` turns ``--scheduler ADDRESS|local`` into a client (context manager;
  a LocalCluster it starts is closed on exit).

The chunk a pose lands in is the only thing that depends on the execution: the same chunk
gives the same numbers wherever it runs. Typed errors (:mod:`pkmerror.errors`) raised in a
chunk reach the caller with the same type and attributes, pose indices shifted to the
whole sample. The workers of a remote cluster need pkmerror installed (and the modules of
any model hooks importable).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import numbers
import os
import weakref
from collections import deque
from collections.abc import Callable, Iterator, Sequence

import numpy as np

from pkmerror.errors import InputError, PkmError
from pkmerror.core.numeric import real_array

__all__ = ["map_items", "map_chunks", "pose_chunks", "pose_on_client", "get_client",
           "n_workers", "check_chunk"]


# --------------------------------------------------------------------------- errors
@dataclasses.dataclass
class _Failure:
    """A typed error raised on a worker, as plain picklable data (exception classes with
    extra constructor arguments do not survive pickling with their attributes)."""
    cls: type
    message: str
    attrs: dict

    def rebuild(self) -> PkmError:
        exc = self.cls.__new__(self.cls)
        exc.args = (self.message,)
        exc.__dict__.update(self.attrs)
        return exc


def _guarded(fn: Callable, item, kw: dict, *shared):
    """Run ``fn(*shared, item, **kw)`` on a worker; a PkmError comes back as a value."""
    try:
        return fn(*shared, item, **kw)
    except PkmError as exc:
        return _Failure(type(exc), str(exc), dict(vars(exc)))


def _shift(exc: PkmError, a: int, b: int) -> PkmError:
    """The error of chunk a..b-1 in terms of the whole sample: indices + a, and the chunk
    named in the message (which counts poses within the chunk)."""
    idx = getattr(exc, "indices", None)
    if idx is not None:
        exc.indices = np.asarray(idx) + a
    exc.args = (f"poses {a}..{b - 1}: {exc.args[0] if exc.args else ''}",)
    return exc


def check_chunk(chunk, option: str = "chunk") -> int:
    if isinstance(chunk, bool) or not isinstance(chunk, numbers.Integral) or chunk < 1:
        raise InputError(f"{option} must be an integer >= 1, got {chunk!r}")
    return int(chunk)


def n_workers(client) -> int:
    """Worker threads of a Dask client (1 when there is no client)."""
    if client is None:
        return 1
    return max(1, sum(client.nthreads().values()))


# --------------------------------------------------------------------------- mapping
def map_items(fn: Callable, items: Sequence, *, client=None, workers: int = 1,
              shared: tuple = (), kwargs: dict | None = None,
              window: int | None = None) -> Iterator:
    """Yield ``fn(*shared, item, **kwargs)`` for every item, in the order of ``items``.

    ``client``: a ``distributed.Client``: each item is one task on its workers, ``shared``
    is scattered to every worker once, at most ``window`` tasks (default twice the worker
    threads) are in flight, and each result is yielded as soon as it and all before it
    are done. Without a client: ``workers`` threads of this process (1: a plain loop).
    A PkmError raised by ``fn`` is raised here, with its type and attributes. Closing the
    generator early cancels what is still queued.
    """
    kwargs = dict(kwargs or {})
    items = list(items)
    if client is None:
        workers = check_chunk(workers, "workers")
        if workers == 1:
            for item in items:
                yield fn(*shared, item, **kwargs)
            return
        from concurrent.futures import ThreadPoolExecutor
        win = window or 2 * workers
        with ThreadPoolExecutor(workers) as pool:
            pending: deque = deque()
            it = iter(items)
            try:
                for item in it:
                    pending.append(pool.submit(fn, *shared, item, **kwargs))
                    if len(pending) >= win:
                        yield pending.popleft().result()
                while pending:
                    yield pending.popleft().result()
            finally:
                for f in pending:
                    f.cancel()
        return
    win = window or 2 * n_workers(client)
    remote = [_scatter(client, s) for s in shared]
    pending = deque()
    try:
        for i, item in enumerate(items):
            if _nbytes(item) > _BIG:
                # straight to a worker, not through the scheduler inside the task
                item = client.scatter([item], hash=False)[0]
            # earlier items first, so that results come back in the order they are yielded
            pending.append(client.submit(_guarded, fn, item, kwargs, *remote, pure=False,
                                         priority=-i))
            if len(pending) >= win:
                yield _result(pending.popleft())
        while pending:
            yield _result(pending.popleft())
    finally:
        if pending:
            client.cancel(list(pending))


_BIG = 1 << 20          # bytes of an item beyond which it is scattered, not embedded


def _nbytes(obj) -> int:
    """Bytes of the arrays in an item (arrays, tuples / lists / dicts, dataclasses)."""
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, (tuple, list)):
        return sum(_nbytes(o) for o in obj)
    if isinstance(obj, dict):
        return sum(_nbytes(o) for o in obj.values())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return sum(_nbytes(getattr(obj, f.name)) for f in dataclasses.fields(obj))
    return 0


# model -> {client id: future of its copy on the cluster}. Reusing the future keeps one
# deserialized model per worker across calls, so the worker's per-model caches (compiled
# data, warm starts) are built once, not per call; it is released when the model dies.
_SCATTERED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _scatter(client, obj):
    try:
        per = _SCATTERED.setdefault(obj, {})
    except TypeError:                 # not weakly referenceable (an array...): send it anew
        per = {}
    f = per.get(client.id)
    if f is None or f.status != "finished":
        # hash=False: no tokenizing of the model; broadcast: every worker holds a copy; in
        # a list, so that a dict or list is sent whole (scatter splits collections)
        f = per[client.id] = client.scatter([obj], broadcast=True, hash=False)[0]
    return f


def _result(future):
    r = future.result()
    future.release()
    if isinstance(r, _Failure):
        raise r.rebuild()
    return r


def map_chunks(fn: Callable, X, chunk: int, client=None, workers: int = 1, *,
               shared: tuple = (), kwargs: dict | None = None,
               window: int | None = None) -> Iterator[tuple[int, object]]:
    """Yield ``(start, fn(*shared, X[start:start + chunk], **kwargs))`` over the chunks of
    ``X`` (anything sliceable along its first axis), in order; see :func:`map_items`."""
    chunk = check_chunk(chunk)
    N = len(X)
    starts = list(range(0, N, chunk))
    gen = map_items(fn, [X[a:a + chunk] for a in starts], client=client, workers=workers,
                    shared=shared, kwargs=kwargs, window=window)
    try:
        for a in starts:
            try:
                r = next(gen)
            except PkmError as exc:
                if len(starts) > 1:
                    _shift(exc, a, min(N, a + chunk))
                raise
            yield a, r
    finally:
        gen.close()


# --------------------------------------------------------------------------- EMJM
def _slice(obj, a: int, b: int, N: int):
    """Poses a..b-1 of an array or of a dataclass of per-pose arrays (an IK solution)."""
    if obj is None:
        return None
    if isinstance(obj, np.ndarray):
        return obj[a:b] if obj.ndim and obj.shape[0] == N else obj
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.replace(obj, **{f.name: _slice(getattr(obj, f.name), a, b, N)
                                           for f in dataclasses.fields(obj) if f.init})
    return obj


def _ik_pieces(ik, N: int, chunk: int) -> list:
    """The IK solution cut into chunks; None for each chunk if it cannot be cut (it is
    not a dataclass of per-pose arrays): the workers then solve the IK of their poses."""
    if ik is None or not (dataclasses.is_dataclass(ik) and not isinstance(ik, type)):
        return [None] * len(range(0, N, chunk))
    return [_slice(ik, a, min(N, a + chunk), N) for a in range(0, N, chunk)]


def _pose_piece(fn, m, piece, dtype=None, **kw):
    Xc, ikc = piece
    V, cond = fn(m, Xc, ik=ikc, return_cond=True, **kw)
    return (V if dtype is None else V.astype(dtype)), cond


def pose_chunks(fn: Callable, m, X, *, chunk: int, client=None, workers: int = 1, ik=None,
                dtype=None, **kw) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Yield ``(start, V, cond)`` for the chunks of a flat pose batch ``X`` (N, n_task), in
    order, for a pose function ``fn(m, X, ik=..., return_cond=True, **kw) -> (V, cond)``
    (e.g. ``errormodel.emjm``, which passes itself): ``fn(m, X[start:start+chunk],
    ik=<those poses of ik>, return_cond=True, **kw)``, V cast to ``dtype`` where computed
    (float32 halves what a cluster sends back). ``fn`` must be importable by name (a
    module-level function) to run on a cluster.

    Without a client each chunk runs here with fn's own ``workers`` threads; with one, the
    chunks run on the cluster (the model sent once) and stream back in order.
    """
    chunk = check_chunk(chunk)
    kw["dtype"] = dtype
    X = np.asarray(X, dtype=float)
    N = X.shape[0]
    pieces = list(zip([X[a:a + chunk] for a in range(0, N, chunk)], _ik_pieces(ik, N, chunk)))
    if client is None:
        kw["workers"] = workers
    else:
        kw.pop("workers", None)      # one task per chunk; the cluster is the parallelism
    for a, (V, cond) in map_chunks(functools.partial(_pose_piece, fn),
                                   _Chunks(pieces, chunk, N), chunk, client=client,
                                   shared=(m,), kwargs=kw):
        yield a, V, cond


class _Chunks:
    """The pieces (X chunk, ik chunk) seen as a sequence of N poses cut every ``chunk``:
    map_chunks slices it at chunk boundaries and gets one piece per slice."""

    def __init__(self, pieces, chunk, N):
        self.pieces, self.chunk, self.N = pieces, chunk, N

    def __len__(self):
        return self.N

    def __getitem__(self, s: slice):
        return self.pieces[s.start // self.chunk]


def pose_on_client(fn: Callable, m, X, *, client, item_shape: tuple, chunk: int = 20000,
                   ik=None, out=None, return_cond: bool = False, **kw):
    """``fn(m, X, ...)`` of X (..., n_task) computed in chunks of ``chunk`` poses on the
    workers of ``client`` (:func:`pose_chunks`): V (..., *item_shape) and, with
    ``return_cond``, cond (...); ``out``: a C-contiguous array of V's shape, filled here as
    the chunks arrive. Each chunk equals serial ``fn`` of that chunk."""
    k = len(m.task_names)
    X = real_array(X, "X")
    if X.ndim == 0 or X.shape[-1] != k:
        raise InputError(f"X: the last axis must hold the {k} task coordinates "
                         f"({', '.join(m.task_names)}), got shape {X.shape}")
    shape = X.shape[:-1]
    Xf = X.reshape(-1, k)
    N, size = Xf.shape[0], int(np.prod(item_shape))
    if out is not None:
        V = out.reshape((N,) + tuple(item_shape)) if out.size == N * size else None
        if V is None or not np.shares_memory(V, out):
            dims = ", ".join(str(d) for d in item_shape)
            raise InputError(f"out must have shape (..., {dims}) with the poses of X ({N}), "
                             f"contiguous; got {out.shape}")
    else:
        V = np.empty((N,) + tuple(item_shape))
    cond = np.empty(N)
    for a, Vc, cc in pose_chunks(fn, m, Xf, chunk=chunk, client=client, ik=ik, **kw):
        V[a:a + len(cc)] = Vc
        cond[a:a + len(cc)] = cc
    V = out if out is not None else V.reshape(shape + tuple(item_shape))
    return (V, cond.reshape(shape)) if return_cond else V


# --------------------------------------------------------------------------- clients
def _probe(address: str, timeout: str) -> str | None:
    """Why a TCP scheduler address cannot be reached, or None. Checked with a plain
    socket first: a Client that fails to connect lingers and delays the exit by seconds."""
    import socket

    from dask.utils import parse_timedelta
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend
    try:
        scheme, loc = parse_address(address)
        get_backend(scheme)                      # an unknown scheme: ValueError
        if scheme != "tcp":
            return None
        host, port = parse_host_port(loc)
        socket.create_connection((host, port), timeout=parse_timedelta(timeout)).close()
    except (OSError, ValueError, TypeError, ImportError) as exc:
        return " ".join(str(exc).split()) or type(exc).__name__
    return None


@contextlib.contextmanager
def get_client(scheduler: str | None, n_workers: int | None = None,
               option: str = "--scheduler", timeout: str = "20s"):
    """A ``distributed.Client`` for ``--scheduler``: None -> None (work stays in this
    process); ``"local"`` -> a LocalCluster of ``n_workers`` single-threaded processes
    (default: one per core), closed on exit; anything else -> the address of a running
    scheduler (``tcp://host:8786``), whose client is closed on exit (not the cluster).
    """
    if scheduler is None or not str(scheduler).strip():
        yield None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:   # pragma: no cover - a dependency of pkmerror
        raise InputError(f"{option} needs the 'distributed' package") from None
    scheduler = str(scheduler).strip()
    if scheduler == "local":
        nw = n_workers or os.cpu_count() or 1
        if isinstance(nw, bool) or not isinstance(nw, numbers.Integral) or nw < 1:
            raise InputError(f"workers of {option} local must be an integer >= 1, got {nw!r}")
        # the dashboard on a free local port (None does not turn it off, and its default
        # port clashes with any other cluster); quiet logs; workers are spawned processes
        cluster = LocalCluster(n_workers=int(nw), threads_per_worker=1, processes=True,
                               dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    why = _probe(scheduler, timeout)
    try:
        if why is None:
            client = Client(scheduler, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        why = " ".join(str(exc).split()) or type(exc).__name__
    if why is not None:
        # raised outside the except block: the half-made client is freed now, not at exit
        raise InputError(f"{option} {scheduler!r}: cannot connect to a Dask scheduler "
                         f"({why})")
    try:
        yield client
    finally:
        client.close()
