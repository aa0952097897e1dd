"""Safe output folders and files: write everything aside, then move it into place.

Every command that writes a folder (``analyze``, ``calibrate``, ``allocate``, ``sweep``...)
goes through :func:`output_dir`, and every command that writes one file through
:func:`output_file`. The rules:

- The work is written into a temporary sibling folder; nothing appears in the target until
  the work is complete, and an interrupted or failed run (exception, SIGINT, SIGTERM,
  MemoryError) leaves no temporary folder behind.
- A folder we wrote holds a manifest (``MANIFEST``) listing its files. An earlier pkmerror
  folder (recognised by its manifest) is replaced as a whole.
- A non-empty folder holding anything that is not in its manifest is refused
  (:class:`~pkmerror.errors.InputError`). With ``force`` the new files are moved in beside
  the foreign ones, and only files listed in the old manifest are ever deleted.
- The working directory and its parents are refused as targets.
- Folders are created with mode 0755 (subject to the umask), files 0644.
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

__all__ = ["MANIFEST", "output_dir", "output_file", "check_output_dir", "read_manifest"]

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
    return files


def _foreign(folder: Path, listed: list[str] | None) -> list[str]:
    """Files and folders in ``folder`` that its manifest does not account for."""
    listed = set(listed or [])
    dirs = {str(Path(f).parent) for f in listed} | {"."}
    # every ancestor folder of a listed file is ours too
    for f in list(listed):
        for p in Path(f).parents:
            dirs.add(str(p))
    out = []
    for root, dnames, fnames in os.walk(folder):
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


def check_output_dir(out: Path, force: bool = False, option: str = "--out") -> list[str]:
    """Refuse an output folder we must not write; return the foreign entries ``force``
    keeps (empty when the folder is new, empty, or an earlier pkmerror folder)."""
    out = Path(out)
    try:
        target = out.resolve()
        cwd = Path.cwd().resolve()
    except OSError as exc:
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
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3
                                          else "")
        raise InputError(f"{option} {str(out)!r} is not empty and was not written by pkmerror "
                         f"(it holds {shown}); choose another folder, or add --force to "
                         f"write beside those files (they are never deleted)")
    return foreign


@contextlib.contextmanager
def _signals_raise():
    """SIGTERM raises SystemExit inside the block so that cleanup code runs (SIGINT
    already raises KeyboardInterrupt)."""
    def handler(signum, frame):
        raise SystemExit(128 + signum)
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:                     # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _mkdir_0755(path: Path) -> None:
    path.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):
        os.chmod(path, 0o755)


@contextlib.contextmanager
def output_dir(out, force: bool = False, option: str = "--out"):
    """Context manager: yields a temporary folder to write into; on success its files are
    moved into ``out`` with a manifest (see the module notes), on any failure it is removed.

    >>> with output_dir("out/report") as tmp:      # doctest: +SKIP
    ...     (tmp / "summary.md").write_text("...")
    """
    out = Path(out)
    foreign = check_output_dir(out, force, option)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        _mkdir_0755(parent)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
        os.chmod(tmp, 0o755)
    except OSError as exc:
        raise InputError(f"{option} {str(out)!r} is not writable: "
                         f"{exc.strerror or exc}") from None
    try:
        with _signals_raise():
            yield tmp
            _commit(tmp, out, foreign)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.is_file() and p.name != MANIFEST)


def _write_manifest(folder: Path, files: list[str]) -> None:
    from . import __version__
    (folder / MANIFEST).write_text(json.dumps({"written_by": f"pkmerror {__version__}",
                                               "files": files}, indent=1) + "\n")


def _commit(tmp: Path, out: Path, foreign: list[str]) -> None:
    files = _listing(tmp)
    _write_manifest(tmp, files)
    for p in tmp.rglob("*"):
        with contextlib.suppress(OSError):
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
    if not out.exists():
        tmp.rename(out)
        return
    old_listed = read_manifest(out) or []
    if not foreign:
        # an earlier pkmerror folder (or an empty one): swap whole folders, then drop the old
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        out.rename(old)
        try:
            tmp.rename(out)
        except BaseException:
            old.rename(out)
            raise
        shutil.rmtree(old, ignore_errors=True)
        return
    # --force beside foreign files: move ours in file by file; delete only what the old
    # manifest lists and the new one does not
    for f in files:
        dst = out / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp / f, dst)
    for f in set(old_listed) - set(files):
        with contextlib.suppress(OSError):
            (out / f).unlink()
    _write_manifest(out, files)


@contextlib.contextmanager
def output_file(out, force: bool = False, option: str = "--out", suffix: str | None = None,
                recognise=None):
    """Context manager for one output file: yields a temporary path beside ``out``; on
    success it replaces ``out`` atomically, on failure it is removed.

    ``out`` must not be a folder. An existing file is replaced only if ``recognise(path)``
    says pkmerror wrote it, or with ``force``. ``suffix`` (e.g. ".nc") is required of the
    name.
    """
    out = Path(out)
    if suffix and out.suffix != suffix:
        raise InputError(f"{option} {str(out)!r}: use a {suffix} file name")
    if out.is_dir():
        raise InputError(f"{option} {str(out)!r} is a folder; give a file name")
    if out.exists() and not force and not (recognise is not None and recognise(out)):
        raise InputError(f"{option} {str(out)!r} exists and is not a file pkmerror wrote; "
                         f"choose another name or add --force to replace it")
    parent = out.parent if str(out.parent) else Path(".")
    try:
        _mkdir_0755(parent)
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.tmp-", dir=parent)
        os.close(fd)
    except OSError as exc:
        raise InputError(f"{option} {str(out)!r} is not writable: "
                         f"{exc.strerror or exc}") from None
    tmp = Path(name)
    try:
        with _signals_raise():
            yield tmp
            os.chmod(tmp, 0o644)
            os.replace(tmp, out)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
