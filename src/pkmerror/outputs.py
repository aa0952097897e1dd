"""Safe output folders and files: write everything aside, then move it into place.

Every command that writes a folder (``analyze``, ``calibrate``, ``allocate``, ``sweep``...)
goes through :func:`output_dir`, and every command that writes one file through
:func:`output_file`; every CSV table goes through :func:`write_csv`. The rules:

- The work is written into a temporary sibling folder; nothing appears in the target until
  the work is complete, and an interrupted or failed run (exception, SIGINT, SIGTERM,
  SIGHUP, MemoryError) leaves no temporary folder behind, nor any parent folder it created.
- A folder we wrote holds a manifest (:data:`MANIFEST`) listing its files and the command
  that wrote them. An earlier folder of the same command is replaced as a whole; another
  command's folder is refused unless ``force`` (a manifest without a command, from older
  versions, is replaceable by any command).
- A non-empty folder holding anything that is not in its manifest is refused
  (:class:`~pkmerror.errors.InputError`). With ``force`` the new files are moved in beside
  the foreign ones; only files listed in the old manifest are ever deleted or replaced, and
  a new file whose name is taken by a foreign file is refused rather than overwritten.
- Symbolic links are never followed out of the folder: a linked sub-folder counts as
  foreign, and a file is deleted or replaced only when every folder above it inside the
  target is a real folder (a link itself may be removed, never its target).
- The run's inputs (``inputs=``) are never deleted or replaced, even with ``force``; one
  line on stderr says which were kept.
- A target that is a symbolic link stays a link: the files go into the folder (or file) it
  points to.
- The folder is checked again just before the commit, so files a user puts into it while
  a long run is going are never deleted either.
- Temporaries are named after their writer (pid, start time, host); those whose writer is
  gone (``kill -9``) are removed at the next run into the same parent folder, those of a
  running writer never.
- A full disk or a file size limit (ENOSPC, EDQUOT, EFBIG) ends the run with one
  :class:`~pkmerror.errors.InputError` naming the path and the bytes needed, and nothing
  left behind; :func:`check_space` refuses an estimated size that does not fit first.
- CSV cells that a spreadsheet would run as a formula (starting with ``= + - @``, TAB or
  CR, other than a plain number) are written with a leading ``'`` (OWASP CSV injection).
- The working directory and its parents are refused as targets.
- Folders are created with mode 0755, files 0644.
"""
from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import stat
import sys
import tempfile
from pathlib import Path

from pkmerror.errors import InputError

__all__ = ["MANIFEST", "output_dir", "output_file", "check_output_dir", "read_manifest",
           "manifest_command", "stop_if_signalled", "write_csv", "csv_cell", "check_space",
           "clean_stale", "reserve", "write_netcdf", "hdf5_guard", "hdf5_broken"]

MANIFEST = ".pkmerror-manifest.json"


def _read_manifest_data(folder: Path) -> dict | None:
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_manifest(folder: Path) -> list[str] | None:
    """The relative file names a pkmerror manifest in ``folder`` lists, or None."""
    data = _read_manifest_data(folder)
    files = data.get("files") if data is not None else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    # a manifest naming paths outside its folder is not one of ours
    if any(Path(f).is_absolute() or ".." in Path(f).parts for f in files):
        return None
    return files


def manifest_command(folder: Path) -> str | None:
    """The command (``"analyze"``...) that wrote ``folder``, or None (no manifest, or one
    from a version that did not record it)."""
    if read_manifest(folder) is None:
        return None
    cmd = _read_manifest_data(folder).get("command")
    return cmd if isinstance(cmd, str) and cmd else None


# --------------------------------------------------------------------------- writers
def _proc_start(pid: int) -> int | None:
    """Start time of process ``pid`` (clock ticks after boot, /proc), 0 where /proc is
    missing, None if no such (living) process."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        # no /proc, or a process /proc hides (hidepid): alive if the kernel says so
        return 0 if _pid_exists(pid) else None
    if fields[0] in (b"Z", b"X"):          # killed, not yet reaped: gone
        return None
    return int(fields[19])


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:                        # EPERM: someone else's, but alive
        return True
    return True


def _host() -> str:
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _writer() -> str:
    """This process as written into temporary names: pid.start.host (start time in clock
    ticks, so that a reused pid is not taken for the writer)."""
    pid = os.getpid()
    return f"{pid}.{_proc_start(pid) or 0}.{_host()}"


# .NAME.tmp-PID.START.HOST-RANDOM (mkdtemp/mkstemp add RANDOM), .NAME.old-... likewise
_TEMP = re.compile(r"^\..+\.(?:tmp|old)-(\d+)\.(\d+)\.([0-9a-f]{8})-[A-Za-z0-9_]+$")


def _writer_gone(pid: int, start: int, host: str) -> bool:
    if host != _host():                    # another machine's (a shared disk): never ours
        return False
    now = _proc_start(pid)
    if now is None:
        return True
    return start != 0 and now != 0 and now != start      # the pid now names another process


def clean_stale(parent) -> list[str]:
    """Remove the temporaries in ``parent`` (see the module notes) whose writer is gone;
    return their names. A temporary of a running writer, or of another host, is kept."""
    removed = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return removed
    for e in entries:
        m = _TEMP.match(e.name)
        if not m or not _writer_gone(int(m[1]), int(m[2]), m[3]):
            continue
        try:
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path)      # never follows links inside it
            else:
                os.unlink(e.path)
            removed.append(e.name)
        except OSError:
            pass
    return removed


# --------------------------------------------------------------------------- space
_FULL = (errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC))


def size_text(n: float) -> str:
    for unit, f in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= f:
            return f"{n / f:.1f} {unit} ({int(n)} bytes)"
    return f"{int(n)} bytes"


def file_limit() -> float:
    """The largest file this process may write (RLIMIT_FSIZE, ``ulimit -f``), bytes."""
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):
        return float("inf")
    return float("inf") if soft == resource.RLIM_INFINITY or soft < 0 else float(soft)


def check_space(where, total: float, largest: float | None = None, option: str = "--out"):
    """Refuse (InputError naming ``where`` and the bytes) a write of about ``total`` bytes,
    its largest file ``largest`` bytes, that the free disk space or the file size limit of
    the process would not hold. Estimates: a run may still fail later, and is then caught."""
    p = Path(where).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        free = shutil.disk_usage(p).free
    except OSError:
        free = None
    if free is not None and total > free:
        raise InputError(f"{option} {str(where)!r}: the run needs about {size_text(total)} of "
                         f"disk, {size_text(free)} free")
    limit = file_limit()
    big = total if largest is None else largest
    if big > limit:
        raise InputError(f"{option} {str(where)!r}: a file of about {size_text(big)} exceeds "
                         f"the file size limit of this process ({size_text(limit)}, ulimit -f)")


def _disk_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and _full_code(exc) is not None


def _written(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file())


def _full_error(option: str, out: Path, tmp: Path, exc: OSError) -> InputError:
    name = out                             # the path the user gave, not our temporary
    with contextlib.suppress(TypeError, ValueError):
        rel = Path(os.path.abspath(exc.filename)).relative_to(os.path.abspath(tmp))
        name = out / rel if tmp.is_dir() else out
    try:
        done = _written(tmp)
        free = shutil.disk_usage(tmp.parent).free
    except OSError:
        done, free = 0, 0
    efbig = exc.errno == errno.EFBIG or f"errno = {errno.EFBIG}," in str(exc)
    need = getattr(exc, "needed", None)
    if efbig and name == out and tmp.is_dir():
        # the write did not say which file: the one that reached the limit
        with contextlib.suppress(OSError, StopIteration):
            name = out / next(p.relative_to(tmp) for p in sorted(tmp.rglob("*"))
                              if p.is_file() and p.stat().st_size >= file_limit())
    if efbig:
        why = (f"a file {'of about ' + size_text(need) + ' ' if need else ''}exceeds the file "
               f"size limit of this process ({size_text(file_limit())}, ulimit -f)")
    else:
        why = (f"the disk is full ({size_text(free)} free); the run needs "
               f"{'about ' + size_text(done + need) if need else 'more than ' + size_text(done)}")
    return InputError(f"{option} {str(out)!r}: writing {str(name)!r}: {why}; nothing "
                      f"was written")


class _NoRoom(OSError):
    """A write refused before it starts: ``needed`` bytes do not fit."""

    def __init__(self, code: int, path, needed: int):
        super().__init__(code, os.strerror(code), str(path))
        self.needed = needed


def reserve(path, nbytes: float, option: str = "--out", shown=None) -> None:
    """Allocate ``nbytes`` on disk for the file ``path`` (posix_fallocate) before a writer
    that cannot survive a failing write (HDF5) fills it; InputError naming ``shown`` and
    the bytes if the disk or the file size limit cannot hold them. A no-op where the
    system has no fallocate."""
    if not hasattr(os, "posix_fallocate") or nbytes <= 0:
        return
    fd = os.open(path, os.O_WRONLY)
    try:
        os.posix_fallocate(fd, 0, int(nbytes))
    except OSError as exc:
        if exc.errno not in _FULL:
            if exc.errno in (errno.EOPNOTSUPP, errno.EINVAL, getattr(errno, "ENOTSUP", 95)):
                return                     # the file system cannot reserve: go on
            raise
        shown = path if shown is None else shown
        raise InputError(f"{option} {str(shown)!r}: the file needs about {size_text(nbytes)}, "
                         f"more than the disk or the file size limit of this process "
                         f"(ulimit -f) allows; nothing was written") from None
    finally:
        os.close(fd)


_HDF5_BROKEN: list[str] = []              # files whose HDF5 writer failed on a full disk


def _full_code(exc) -> int | None:
    """The errno (ENOSPC, EFBIG, EDQUOT) of a failed write, from an OSError or from the
    text of an HDF5 (h5py) error, else None."""
    if isinstance(exc, OSError) and exc.errno in _FULL:
        return exc.errno
    m = re.search(r"errno = (\d+),", str(exc))
    return int(m[1]) if m and int(m[1]) in _FULL else None


@contextlib.contextmanager
def hdf5_guard(path):
    """Around an HDF5 (h5py, h5netcdf) writer of ``path``: a write that fails on a full disk
    or the file size limit, raised by HDF5 as any exception or only reported while it
    deallocates, becomes one OSError (ENOSPC / EFBIG, filename ``path``) for
    :func:`output_dir` / :func:`output_file`. HDF5 is then left in a state that crashes the
    interpreter at exit: :func:`hdf5_broken` tells the CLI to end the process at once."""
    seen = []
    old, old_except = sys.unraisablehook, sys.excepthook

    def hook(u):
        if _full_code(u.exc_value) is not None:
            seen.append(u.exc_value)       # HDF5's "Exception ignored": ours to report
        else:
            old(u)

    def except_hook(kind, value, tb):      # h5py's deallocators print through it too
        if _full_code(value) is not None:
            seen.append(value)
        else:
            old_except(kind, value, tb)
    sys.unraisablehook, sys.excepthook = hook, except_hook
    try:
        yield
    except Exception as exc:               # noqa: BLE001 - re-raised unless a full disk
        code = _full_code(exc) or (_full_code(seen[0]) if seen else None)
        if code is None:
            raise
        _HDF5_BROKEN.append(str(path))
        raise OSError(code, os.strerror(code), str(path)) from None
    finally:
        sys.unraisablehook, sys.excepthook = old, old_except
    if seen:
        _HDF5_BROKEN.append(str(path))
        code = _full_code(seen[0])
        raise OSError(code, os.strerror(code), str(path))


def hdf5_broken() -> bool:
    """True once an HDF5 writer failed on a full disk in this process (see
    :func:`hdf5_guard`)."""
    return bool(_HDF5_BROKEN)


def write_netcdf(ds, path) -> None:
    """Write the xarray Dataset ``ds`` as netCDF-4 (h5netcdf) at ``path``: built in memory,
    then written with plain file writes, so that a full disk or a file size limit is an
    ordinary OSError (caught by :func:`output_dir`) and never reaches HDF5, which does not
    survive a failing write (tracebacks, then a segmentation fault). Bytes that do not fit
    raise OSError (ENOSPC / EFBIG) before anything is written."""
    import io
    buf = io.BytesIO()
    ds.to_netcdf(buf, engine="h5netcdf")
    data = buf.getbuffer()
    if len(data) > file_limit():
        raise _NoRoom(errno.EFBIG, path, len(data))
    try:
        free = shutil.disk_usage(Path(path).parent).free
    except OSError:
        free = float("inf")
    if len(data) > free:
        raise _NoRoom(errno.ENOSPC, path, len(data))
    with open(path, "wb") as fh:
        fh.write(data)


# --------------------------------------------------------------------------- CSV
_FORMULA = ("=", "+", "-", "@", "\t", "\r")


_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def _is_number(text: str) -> bool:
    """A plain decimal number (``-0.5``, ``+3``, ``-1e-3``); not ``-inf`` nor ``-1+2``."""
    return _NUMBER.fullmatch(text) is not None


def csv_cell(value):
    """``value`` as a CSV cell a spreadsheet will not run: a text starting with
    ``= + - @``, TAB or CR gets a leading ``'`` (OWASP); numbers, and texts that are plain
    decimal numbers (``-0.5``, ``+3``, ``-1e-3``), stay as they are."""
    if not isinstance(value, str):
        return value
    if value.startswith(_FORMULA) and not _is_number(value):
        return "'" + value
    return value


def write_csv(path, rows, header=None) -> None:
    """Write ``rows`` (dicts, or sequences with ``header``) as CSV, every cell through
    :func:`csv_cell`. Nothing is written for no rows and no header."""
    rows = list(rows)
    if header is None:
        if not rows:
            return
        header = list(rows[0])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([csv_cell(h) for h in header])
        for r in rows:
            vals = [r.get(k, "") for k in header] if isinstance(r, dict) else list(r)
            w.writerow([csv_cell(v) for v in vals])


# --------------------------------------------------------------------------- folders
def _real_dir(p: Path) -> bool:
    try:
        return stat.S_ISDIR(os.lstat(p).st_mode)
    except OSError:
        return False


def _inside(out: Path, rel: str) -> bool:
    """True if every folder above ``out/rel`` up to ``out`` is a real folder (no link), so
    that ``out/rel`` physically lives inside ``out``."""
    parts = Path(rel).parts[:-1]
    return all(_real_dir(out.joinpath(*parts[:i + 1])) for i in range(len(parts)))


def _resolve_link(out: Path, option: str) -> Path:
    """The target of ``out`` if it is a symbolic link (the link is kept), else ``out``."""
    if not out.is_symlink():
        return out
    try:
        real = out.resolve(strict=True)
    except (OSError, RuntimeError):
        raise InputError(f"{option} {str(out)!r} is a symbolic link to a missing or looping "
                         f"path; fix the link or give another name") from None
    return real


def _kept_inputs(real: Path, inputs) -> set[str]:
    """The run's input files that live inside ``real``, relative to it."""
    kept = set()
    for p in inputs or ():
        if p is None:
            continue
        try:
            rp = Path(p).resolve()
            kept.add(str(rp.relative_to(real.resolve())))
        except (OSError, RuntimeError, ValueError):
            continue
    return kept


def _foreign(folder: Path, listed: list[str] | None, keep=()) -> list[str]:
    """Files and folders in ``folder`` that its manifest does not account for (a link to a
    folder always: we never write one), and the kept inputs ``keep``."""
    listed = set(listed or []) - set(keep)
    dirs = {"."}
    for f in listed:                       # every ancestor folder of a listed file is ours
        for p in Path(f).parents:
            dirs.add(str(p))
    out = []

    def unreadable(exc: OSError):
        # a folder we cannot list may hold anything: never treat it as empty
        raise InputError(f"cannot read {exc.filename!r} to check that pkmerror wrote it: "
                         f"{exc.strerror or exc}")

    for root, dnames, fnames in os.walk(folder, onerror=unreadable):
        rel = Path(root).relative_to(folder)
        for d in dnames:
            r = str(rel / d)
            if r not in dirs or os.path.islink(os.path.join(root, d)):
                out.append(r + "/")
        for f in fnames:
            r = str(rel / f)
            if r != MANIFEST and r not in listed:
                out.append(r)
        dnames[:] = [d for d in dnames if str(rel / d) in dirs]
    return sorted(out)


def _refuse_foreign(out: Path, foreign: list[str], option: str) -> None:
    shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3
                                      else "")
    raise InputError(f"{option} {str(out)!r} is not empty and was not written by pkmerror "
                     f"(it holds {shown}); choose another folder, or add --force to "
                     f"write beside those files (they are never deleted)")


def check_output_dir(out: Path, force: bool = False, option: str = "--out",
                     command: str | None = None, inputs=()) -> list[str]:
    """Refuse an output folder we must not write; return the foreign entries ``force``
    keeps (empty when the folder is new, empty, or an earlier pkmerror folder).

    ``command`` (``"analyze"``...) is recorded in the manifest; a folder another command
    wrote is refused unless ``force``. ``inputs`` are the run's input paths, never deleted."""
    out = Path(out)
    if not str(out).strip():
        raise InputError(f"{option}: empty folder name")
    try:
        target = out.resolve()
        cwd = Path.cwd().resolve()
    except (OSError, RuntimeError) as exc:
        raise InputError(f"{option} {str(out)!r}: cannot resolve the path: {exc}") from None
    if target == cwd or target in cwd.parents:
        raise InputError(f"{option} {str(out)!r} is the working directory or one of its "
                         f"parents; give a new or pkmerror-written folder")
    real = _resolve_link(out, option)
    if real.exists() and not real.is_dir():
        raise InputError(f"{option} {str(out)!r} exists and is not a folder")
    if not real.exists():
        return []
    _refuse_other_command(out, real, force, option, command)
    listed = read_manifest(real) or []
    keep = _kept_inputs(real, inputs) & set(listed)
    foreign = [f for f in _foreign(real, listed, keep) if f not in keep]
    if foreign and not force:
        _refuse_foreign(out, foreign, option)
    return foreign


def _refuse_other_command(out: Path, real: Path, force: bool, option: str, command):
    old = manifest_command(real)
    if old and command and old != command and not force:
        raise InputError(f"{option} {str(out)!r} holds the results of 'pkmerror {old}'; "
                         f"'pkmerror {command}' would replace them; choose another folder, "
                         f"or add --force to replace them")


# signals that end a run: inside the block each raises SystemExit (SIGINT: KeyboardInterrupt)
# so that cleanup code runs
_SIGNALS = tuple(getattr(signal, s) for s in ("SIGINT", "SIGTERM", "SIGHUP")
                 if hasattr(signal, s))


_pending: list[int] = []                   # signals received inside a block


def stop_if_signalled() -> None:
    """Raise again (SystemExit, or KeyboardInterrupt for SIGINT) if a signal arrived inside
    an output block but its exception was swallowed (Python drops exceptions raised inside
    ``__del__``, say). Called before every commit, and by long loops (progress callbacks)
    so that they stop soon."""
    if _pending:
        if _pending[-1] == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + _pending[-1])


@contextlib.contextmanager
def _signals_raise():
    """Inside the block, SIGTERM and SIGHUP raise SystemExit(128 + signal) and SIGINT
    KeyboardInterrupt, so that ``finally`` clauses run; each is also recorded for
    :func:`stop_if_signalled`. The previous handlers come back on exit. An ignored signal
    (nohup, a background job's SIGINT) stays ignored, and a handler the program installed
    itself is left alone."""
    def handler(signum, frame):
        _pending.append(signum)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)
    old = {}
    try:
        for s in _SIGNALS:
            prev = signal.getsignal(s)
            if prev not in (signal.SIG_DFL, signal.default_int_handler):
                continue
            old[s] = signal.signal(s, handler)
    except ValueError:                     # not the main thread: leave signals alone
        for s, prev in old.items():
            signal.signal(s, prev)
        old = {}
    def quiet(unraisable):
        # a signal's exception raised where Python drops it (a __del__, a weakref callback
        # of the import machinery) is recorded in _pending and raised again by
        # stop_if_signalled: no "Exception ignored" traceback for it
        if not (isinstance(unraisable.exc_value, (SystemExit, KeyboardInterrupt))
                and _pending):
            prev_hook(unraisable)
    n_pending, prev_hook = len(_pending), sys.unraisablehook
    sys.unraisablehook = quiet
    try:
        yield
    finally:
        sys.unraisablehook = prev_hook
        del _pending[n_pending:]
        for s, prev in old.items():
            signal.signal(s, prev if prev is not None else signal.SIG_DFL)


def _mkdir_0755(path: Path) -> list[Path]:
    """Create ``path`` and its missing parents (mode 0755); return the folders created,
    outermost first, so that a failed run can remove them again."""
    path = Path(path)
    missing = []
    p = path
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created = []
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            if not d.is_dir():
                _rmdirs(created)
                raise
            continue
        except OSError:
            _rmdirs(created)
            raise
        created.append(d)
        with contextlib.suppress(OSError):
            os.chmod(d, 0o755)
    if not path.is_dir():
        _rmdirs(created)
        raise NotADirectoryError(20, "Not a directory", str(path))
    return created


def _rmdirs(created: list[Path]) -> None:
    """Remove the folders :func:`_mkdir_0755` created, innermost first, if still empty."""
    for d in reversed(created):
        with contextlib.suppress(OSError):
            d.rmdir()


def _not_writable(option: str, out: Path, exc: OSError) -> InputError:
    return InputError(f"{option} {str(out)!r} is not writable: {exc.strerror or exc}")


@contextlib.contextmanager
def output_dir(out, force: bool = False, option: str = "--out", command: str | None = None,
               inputs=()):
    """Context manager: yields a temporary folder to write into; on success its files are
    moved into ``out`` with a manifest (see the module notes), on any failure or signal it
    is removed, with any parent folder it had to create.

    ``option`` names the target in messages (``--out`` for the CLI); ``command`` is the
    command writing it (recorded, and checked against an earlier folder's); ``inputs`` are
    the run's input files, never deleted nor replaced.

    >>> with output_dir("out/report", command="analyze") as tmp:      # doctest: +SKIP
    ...     (tmp / "summary.md").write_text("...")
    """
    out = Path(out)
    check_output_dir(out, force, option, command, inputs)
    real = _resolve_link(out, option)
    def make(parent, prefix):
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
        os.chmod(tmp, 0o755)
        return tmp

    def commit(tmp):
        _commit(tmp, real, force, option, command, _kept_inputs(real, inputs), out)

    with _staged(real, option, out, make, commit,
                 lambda tmp: shutil.rmtree(tmp, ignore_errors=True)) as tmp:
        yield tmp


@contextlib.contextmanager
def _staged(real: Path, option: str, out, make, commit, remove):
    """A temporary beside ``real`` (``make(parent, prefix)``), yielded, then ``commit(tmp)``;
    always ``remove(tmp)`` after, and the parents this created are removed on failure. A
    full disk is one InputError naming ``out``."""
    parent = real.parent if str(real.parent) else Path(".")
    created: list[Path] = []
    # the handlers go in first: a signal just after the temporary appears still cleans up
    with _signals_raise():
        try:
            created = _mkdir_0755(parent)
            clean_stale(parent)
            tmp = make(parent, f".{real.name}.tmp-{_writer()}-")
        except OSError as exc:
            _rmdirs(created)
            raise _not_writable(option, out, exc) from None
        ok = False
        try:
            try:
                yield tmp
                stop_if_signalled()
                commit(tmp)
            except OSError as exc:
                if not _disk_full(exc):
                    raise
                raise _full_error(option, out, tmp, exc) from None
            ok = True
        finally:
            remove(tmp)
            if not ok:
                _rmdirs(created)


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.is_file() and p.name != MANIFEST)


def _write_manifest(folder: Path, files: list[str], command: str | None) -> None:
    from pkmerror.version import __version__
    data = {"written_by": f"pkmerror {__version__}", "files": files}
    if command:
        data["command"] = command
    (folder / MANIFEST).write_text(json.dumps(data, indent=1) + "\n")


def _collisions(out: Path, files: list[str], old_listed: list[str], keep=()) -> list[str]:
    """New files that would overwrite something pkmerror did not write in ``out`` (or an
    input of the run), or that would land behind a link out of ``out``."""
    old = set(old_listed) - set(keep)
    bad = []
    for f in files:
        dst = out / f
        if dst.is_dir() or ((dst.exists() or dst.is_symlink()) and f not in old):
            bad.append(f)
        for a in Path(f).parents:
            if str(a) != "." and ((out / a).is_symlink() or (
                    (out / a).exists() and not (out / a).is_dir())):
                bad.append(str(a))
    return sorted(set(bad))


def _commit(tmp: Path, out: Path, force: bool = False, option: str = "--out",
            command: str | None = None, keep=frozenset(), shown: Path | None = None) -> None:
    """Move the files of ``tmp`` into ``out`` (a real folder path: links resolved), keeping
    the run's inputs ``keep`` (paths relative to ``out``); ``shown`` names it in messages."""
    shown = out if shown is None else shown
    files = _listing(tmp)
    _write_manifest(tmp, files, command)
    for p in tmp.rglob("*"):
        with contextlib.suppress(OSError):
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
    if not out.exists():
        tmp.rename(out)
        return
    if not out.is_dir():
        raise InputError(f"{option} {str(shown)!r} exists and is not a folder")
    # look again: the folder may have changed during a long run
    _refuse_other_command(shown, out, force, option, command)
    old_listed = read_manifest(out) or []
    keep = set(keep) & set(old_listed)    # an input we wrote earlier: not foreign, kept
    foreign = _foreign(out, old_listed, keep)
    if [f for f in foreign if f not in keep] and not force:
        _refuse_foreign(shown, foreign, option)
    if not foreign:
        _swap(tmp, out)
        return
    # beside foreign files or kept inputs: move ours in file by file; never overwrite a
    # foreign file, delete only what the old manifest lists and the new one does not
    bad = _collisions(out, files, old_listed, keep)
    if bad:
        raise InputError(f"{option} {str(shown)!r}: the new files would replace "
                         f"{', '.join(bad[:3])}{' and more' if len(bad) > 3 else ''}, which "
                         f"pkmerror did not write or this run reads; move them away or "
                         f"choose another folder")
    for f in files:
        dst = out / f
        _mkdir_0755(dst.parent)
        os.replace(tmp / f, dst)
    for f in sorted(set(old_listed) - set(files) - set(keep)):
        if _inside(out, f) and not _real_dir(out / f):
            with contextlib.suppress(OSError):
                (out / f).unlink()         # a link itself goes, never what it points to
    _write_manifest(out, files, command)
    kept = sorted(set(old_listed) & set(keep))
    if kept:
        sys.stderr.write(f"note: kept {', '.join(str(shown / k) for k in kept)}: an input "
                         f"of this run\n")


def _swap(tmp: Path, out: Path) -> None:
    """An earlier pkmerror folder (or an empty one): swap whole folders, drop the old."""
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{_writer()}-", dir=out.parent))
    old.rmdir()
    out.rename(old)
    try:
        tmp.rename(out)
    except BaseException:
        old.rename(out)
        raise
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def output_file(out, force: bool = False, option: str = "--out", suffix: str | None = None,
                recognise=None, command: str | None = None, inputs=()):
    """Context manager for one output file: yields a temporary path beside ``out``; on
    success it replaces ``out`` atomically, on failure or signal it is removed (with any
    parent folder it had to create).

    ``out`` must not be a folder. An existing file is replaced only if ``recognise(path)``
    says pkmerror wrote it, or with ``force``; never one of the run's ``inputs``. A link
    stays a link: its target is replaced. ``suffix`` (e.g. ".nc") is required of the name.
    ``command`` names the writing command (for messages).
    """
    out = Path(out)
    if not out.name:
        raise InputError(f"{option} {str(out)!r}: give a file name")
    real = _resolve_link(out, option) if out.is_symlink() else out
    if real.is_dir():
        raise InputError(f"{option} {str(out)!r} is a folder; give a file name")
    if suffix and out.suffix != suffix:
        raise InputError(f"{option} {str(out)!r}: use a {suffix} file name")
    if real.exists() and not real.is_file():
        raise InputError(f"{option} {str(out)!r} exists and is not a regular file")
    if real.exists() and any(_same_file(real, p) for p in inputs or ()):
        raise InputError(f"{option} {str(out)!r} is an input of this run; "
                         f"{'pkmerror ' + command + ' ' if command else ''}never replaces "
                         f"it: choose another name")
    if real.exists() and not force and not (recognise is not None
                                            and _recognised(recognise, real)):
        raise InputError(f"{option} {str(out)!r} exists and is not a file pkmerror wrote; "
                         f"choose another name or add --force to replace it")
    def make(parent, prefix):
        fd, name = tempfile.mkstemp(prefix=prefix, dir=parent)
        os.close(fd)
        return Path(name)

    def commit(tmp):
        os.chmod(tmp, 0o644)
        os.replace(tmp, real)

    def remove(tmp):
        with contextlib.suppress(OSError):
            tmp.unlink()

    with _staged(real, option, out, make, commit, remove) as tmp:
        yield tmp


def _same_file(a: Path, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, TypeError, ValueError):
        return False


def _recognised(recognise, path: Path) -> bool:
    try:
        return bool(recognise(path))
    except Exception:                      # an unreadable file is not one of ours
        return False
