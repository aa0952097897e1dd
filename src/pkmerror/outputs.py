"""Safe output folders and files: write everything aside, then move it into place.

Every command that writes a folder (``analyze``, ``calibrate``, ``allocate``, ``sweep``...)
goes through :func:`output_dir`, and every command that writes one file through
:func:`output_file`. The rules:

- The work is written into a temporary sibling folder; nothing appears in the target until
  the work is complete, and an interrupted or failed run (exception, SIGINT, SIGTERM,
  SIGHUP, MemoryError) leaves no temporary folder behind, nor any parent folder it created.
- A folder we wrote holds a manifest (:data:`MANIFEST`) listing its files. An earlier
  pkmerror folder (recognised by its manifest) is replaced as a whole.
- A non-empty folder holding anything that is not in its manifest is refused
  (:class:`~pkmerror.errors.InputError`). With ``force`` the new files are moved in beside
  the foreign ones; only files listed in the old manifest are ever deleted or replaced, and
  a new file whose name is taken by a foreign file is refused rather than overwritten.
- The folder is checked again just before the commit, so files a user puts into it while
  a long run is going are never deleted either.
- The working directory and its parents are refused as targets.
- Folders are created with mode 0755, files 0644.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import tempfile
from pathlib import Path

from .errors import InputError

__all__ = ["MANIFEST", "output_dir", "output_file", "check_output_dir", "read_manifest",
           "stop_if_signalled"]

MANIFEST = ".pkmerror-manifest.json"


def read_manifest(folder: Path) -> list[str] | None:
    """The relative file names a pkmerror manifest in ``folder`` lists, or None."""
    p = Path(folder) / MANIFEST
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    # a manifest naming paths outside its folder is not one of ours
    if any(Path(f).is_absolute() or ".." in Path(f).parts for f in files):
        return None
    return files


def _foreign(folder: Path, listed: list[str] | None) -> list[str]:
    """Files and folders in ``folder`` that its manifest does not account for."""
    listed = set(listed or [])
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
            if r not in dirs:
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


def check_output_dir(out: Path, force: bool = False, option: str = "--out") -> list[str]:
    """Refuse an output folder we must not write; return the foreign entries ``force``
    keeps (empty when the folder is new, empty, or an earlier pkmerror folder)."""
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
    if out.exists() and not out.is_dir():
        raise InputError(f"{option} {str(out)!r} exists and is not a folder")
    if not out.exists():
        return []
    foreign = _foreign(out, read_manifest(out))
    if foreign and not force:
        _refuse_foreign(out, foreign, option)
    return foreign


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
    n_pending = len(_pending)
    try:
        yield
    finally:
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
def output_dir(out, force: bool = False, option: str = "--out"):
    """Context manager: yields a temporary folder to write into; on success its files are
    moved into ``out`` with a manifest (see the module notes), on any failure or signal it
    is removed, with any parent folder it had to create.

    ``option`` names the target in messages (``--out`` for the CLI).

    >>> with output_dir("out/report") as tmp:      # doctest: +SKIP
    ...     (tmp / "summary.md").write_text("...")
    """
    out = Path(out)
    check_output_dir(out, force, option)
    parent = out.parent if str(out.parent) else Path(".")
    created: list[Path] = []
    # the handlers go in first: a signal just after the temporary appears still cleans up
    with _signals_raise():
        try:
            created = _mkdir_0755(parent)
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
            os.chmod(tmp, 0o755)
        except OSError as exc:
            _rmdirs(created)
            raise _not_writable(option, out, exc) from None
        ok = False
        try:
            yield tmp
            stop_if_signalled()
            _commit(tmp, out, force, option)
            ok = True
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            if not ok:
                _rmdirs(created)


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.is_file() and p.name != MANIFEST)


def _write_manifest(folder: Path, files: list[str]) -> None:
    from . import __version__
    (folder / MANIFEST).write_text(json.dumps({"written_by": f"pkmerror {__version__}",
                                               "files": files}, indent=1) + "\n")


def _collisions(out: Path, files: list[str], old_listed: list[str]) -> list[str]:
    """New files that would overwrite something pkmerror did not write in ``out``."""
    old = set(old_listed)
    bad = []
    for f in files:
        dst = out / f
        if dst.is_dir() or ((dst.exists() or dst.is_symlink()) and f not in old):
            bad.append(f)
        for a in Path(f).parents:
            if str(a) != "." and (out / a).exists() and not (out / a).is_dir():
                bad.append(str(a))
    return sorted(set(bad))


def _commit(tmp: Path, out: Path, force: bool = False, option: str = "--out") -> None:
    files = _listing(tmp)
    _write_manifest(tmp, files)
    for p in tmp.rglob("*"):
        with contextlib.suppress(OSError):
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
    if not out.exists():
        tmp.rename(out)
        return
    if not out.is_dir():
        raise InputError(f"{option} {str(out)!r} exists and is not a folder")
    # look again: the folder may have changed during a long run
    old_listed = read_manifest(out) or []
    foreign = _foreign(out, old_listed)
    if foreign and not force:
        _refuse_foreign(out, foreign, option)
    if not foreign:
        # an earlier pkmerror folder (or an empty one): swap whole folders, then drop the old
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        old.rmdir()
        out.rename(old)
        try:
            tmp.rename(out)
        except BaseException:
            old.rename(out)
            raise
        shutil.rmtree(old, ignore_errors=True)
        return
    # --force beside foreign files: move ours in file by file; never overwrite a foreign
    # file, delete only what the old manifest lists and the new one does not
    bad = _collisions(out, files, old_listed)
    if bad:
        raise InputError(f"{option} {str(out)!r}: the new files would replace "
                         f"{', '.join(bad[:3])}{' and more' if len(bad) > 3 else ''}, which "
                         f"pkmerror did not write; move them away or choose another folder")
    for f in files:
        dst = out / f
        _mkdir_0755(dst.parent)
        os.replace(tmp / f, dst)
    for f in set(old_listed) - set(files):
        with contextlib.suppress(OSError):
            (out / f).unlink()
    _write_manifest(out, files)


@contextlib.contextmanager
def output_file(out, force: bool = False, option: str = "--out", suffix: str | None = None,
                recognise=None):
    """Context manager for one output file: yields a temporary path beside ``out``; on
    success it replaces ``out`` atomically, on failure or signal it is removed (with any
    parent folder it had to create).

    ``out`` must not be a folder. An existing file is replaced only if ``recognise(path)``
    says pkmerror wrote it, or with ``force``. ``suffix`` (e.g. ".nc") is required of the
    name.
    """
    out = Path(out)
    if not out.name:
        raise InputError(f"{option} {str(out)!r}: give a file name")
    if out.is_dir():
        raise InputError(f"{option} {str(out)!r} is a folder; give a file name")
    if suffix and out.suffix != suffix:
        raise InputError(f"{option} {str(out)!r}: use a {suffix} file name")
    if out.exists() and not out.is_file():
        raise InputError(f"{option} {str(out)!r} exists and is not a regular file")
    if out.exists() and not force and not (recognise is not None and _recognised(recognise, out)):
        raise InputError(f"{option} {str(out)!r} exists and is not a file pkmerror wrote; "
                         f"choose another name or add --force to replace it")
    parent = out.parent if str(out.parent) else Path(".")
    created: list[Path] = []
    with _signals_raise():
        try:
            created = _mkdir_0755(parent)
            fd, name = tempfile.mkstemp(prefix=f".{out.name}.tmp-", dir=parent)
            os.close(fd)
        except OSError as exc:
            _rmdirs(created)
            raise _not_writable(option, out, exc) from None
        tmp = Path(name)
        ok = False
        try:
            yield tmp
            stop_if_signalled()
            os.chmod(tmp, 0o644)
            os.replace(tmp, out)
            ok = True
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
            if not ok:
                _rmdirs(created)


def _recognised(recognise, path: Path) -> bool:
    try:
        return bool(recognise(path))
    except Exception:                      # an unreadable file is not one of ours
        return False
