"""pkmerror.outputs: output folders and files that never destroy what pkmerror did not write,
appear atomically, and leave nothing behind when a run fails or is interrupted."""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import pkmerror
from pkmerror import outputs
from pkmerror.errors import InputError
from pkmerror.outputs import MANIFEST, output_dir, output_file

SRC = str(Path(pkmerror.__file__).resolve().parents[1])


def default_sigint():
    """In the child: SIGINT back to its default, which the shell of a background job
    ignores (Python would then install no KeyboardInterrupt handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def snapshot(folder: Path) -> dict:
    """Every entry under ``folder``: file bytes, or None for a folder."""
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
            for p in sorted(Path(folder).rglob("*"))}


def write_report(tmp: Path, files: dict) -> None:
    for name, text in files.items():
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_text(text)


def pkmerror_folder(out: Path, files: dict) -> None:
    with output_dir(out) as tmp:
        write_report(tmp, files)


# --------------------------------------------------------------------------- folders
def test_new_folder_gets_the_files_and_a_manifest(tmp_path):
    out = tmp_path / "a" / "b" / "report"
    pkmerror_folder(out, {"report.html": "r", "figures/f.png": "png"})
    assert snapshot(out).keys() == {"report.html", "figures", "figures/f.png", MANIFEST}
    man = json.loads((out / MANIFEST).read_text())
    assert man["files"] == ["figures/f.png", "report.html"]
    assert man["written_by"] == f"pkmerror {pkmerror.__version__}"
    assert outputs.read_manifest(out) == ["figures/f.png", "report.html"]
    # readable by others: folders 0755, files 0644
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    assert stat.S_IMODE((out / "figures").stat().st_mode) == 0o755
    assert stat.S_IMODE((out / "report.html").stat().st_mode) == 0o644
    assert sorted(p.name for p in out.parent.iterdir()) == ["report"]   # no temporary left


def test_an_earlier_pkmerror_folder_is_replaced_whole(tmp_path):
    out = tmp_path / "report"
    pkmerror_folder(out, {"report.html": "first", "old.csv": "x", "sub/old.png": "y"})
    pkmerror_folder(out, {"report.html": "second"})
    assert snapshot(out) == {"report.html": b"second",
                             MANIFEST: (out / MANIFEST).read_bytes()}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_an_empty_folder_is_used(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    pkmerror_folder(out, {"report.html": "r"})
    assert (out / "report.html").read_text() == "r"


def test_a_foreign_folder_is_refused_and_left_alone(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    (out / "data").mkdir()
    before = snapshot(tmp_path)
    with pytest.raises(InputError, match=r"--out .*mine.* not empty.*thesis\.tex.*--force"):
        with output_dir(out):
            raise AssertionError("the block must not run")
    assert snapshot(tmp_path) == before


def test_a_folder_with_files_beside_its_manifest_is_foreign(tmp_path):
    out = tmp_path / "report"
    pkmerror_folder(out, {"report.html": "r"})
    (out / "notes.txt").write_text("mine")
    (out / "figures").mkdir()
    with pytest.raises(InputError, match="notes.txt"):
        with output_dir(out):
            pass
    assert (out / "notes.txt").read_text() == "mine"


def test_force_writes_beside_foreign_files_and_never_deletes_them(tmp_path):
    out = tmp_path / "shared"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "keep").mkdir()
    (out / "keep" / "a.dat").write_text("a")
    with output_dir(out, force=True) as tmp:
        write_report(tmp, {"report.html": "one", "old.csv": "x"})
    with output_dir(out, force=True) as tmp:
        write_report(tmp, {"report.html": "two"})
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "keep" / "a.dat").read_text() == "a"
    assert (out / "report.html").read_text() == "two"
    assert not (out / "old.csv").exists()           # ours, listed in the old manifest
    assert outputs.read_manifest(out) == ["report.html"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shared"]


def test_force_never_overwrites_a_foreign_file_of_the_same_name(tmp_path):
    out = tmp_path / "shared"
    out.mkdir()
    (out / "report.html").write_text("the user's own page")
    before = snapshot(tmp_path)
    with pytest.raises(InputError, match=r"would replace report\.html"):
        with output_dir(out, force=True) as tmp:
            write_report(tmp, {"report.html": "ours"})
    assert snapshot(tmp_path) == before


def test_a_file_added_during_the_run_is_kept(tmp_path):
    out = tmp_path / "report"
    pkmerror_folder(out, {"report.html": "first"})
    with pytest.raises(InputError, match="late.txt"):
        with output_dir(out) as tmp:
            (out / "late.txt").write_text("put there while the run went on")
            write_report(tmp, {"report.html": "second"})
    assert (out / "late.txt").read_text() == "put there while the run went on"
    assert (out / "report.html").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


@pytest.mark.parametrize("target", [".", "..", "sub/..", "../.."])
def test_the_working_directory_and_its_parents_are_refused(tmp_path, monkeypatch, target):
    cwd = tmp_path / "a" / "b" / "c"
    cwd.mkdir(parents=True)
    (cwd / "precious.txt").write_text("x")
    (cwd / "sub").mkdir()
    monkeypatch.chdir(cwd)
    before = snapshot(tmp_path)
    for force in (False, True):
        with pytest.raises(InputError, match="working directory or one of its parents"):
            with output_dir(target, force=force):
                raise AssertionError("the block must not run")
    assert snapshot(tmp_path) == before


def test_a_file_given_as_folder_is_refused(tmp_path):
    f = tmp_path / "report"
    f.write_text("a file")
    with pytest.raises(InputError, match="exists and is not a folder"):
        with output_dir(f, force=True):
            pass
    assert f.read_text() == "a file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_an_unwritable_parent_is_refused_before_the_block(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match=r"'.*afile/sub/out' is not writable"):
        with output_dir(tmp_path / "afile" / "sub" / "out"):
            raise AssertionError("the block must not run")
    assert snapshot(tmp_path) == {"afile": b"x"}


class Boom(RuntimeError):
    pass


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt, MemoryError, SystemExit])
@pytest.mark.parametrize("existing", [False, True])
def test_a_failure_in_the_block_leaves_nothing(tmp_path, exc, existing):
    out = tmp_path / "new" / "deeper" / "report"
    if existing:
        pkmerror_folder(out, {"report.html": "older"})
    before = snapshot(tmp_path)
    with pytest.raises(exc):
        with output_dir(out) as tmp:
            write_report(tmp, {"report.html": "half", "figures/a.png": "p"})
            raise exc()
    # no temporary folder, and no parent folder created for the run
    assert snapshot(tmp_path) == before


def test_a_failure_while_moving_into_place_keeps_the_older_report(tmp_path, monkeypatch):
    out = tmp_path / "out"
    pkmerror_folder(out, {"report.html": "older", "figures/keep.png": "p"})
    before = snapshot(out)
    rename = Path.rename

    def failing_rename(self, target):
        if self.name.startswith(".out.tmp-"):
            raise OSError(18, "Invalid cross-device link")
        return rename(self, target)

    monkeypatch.setattr(Path, "rename", failing_rename)
    with pytest.raises(OSError):
        with output_dir(out) as tmp:
            write_report(tmp, {"report.html": "new"})
    monkeypatch.undo()
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_forged_manifest_cannot_reach_outside_its_folder(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (tmp_path / "victim.txt").write_text("x")
    (out / MANIFEST).write_text(json.dumps({"files": ["../victim.txt"]}))
    assert outputs.read_manifest(out) is None
    with output_dir(out, force=True) as tmp:
        write_report(tmp, {"report.html": "r"})
    assert (tmp_path / "victim.txt").read_text() == "x"


def test_a_folder_that_cannot_be_listed_is_never_taken_for_empty(tmp_path, monkeypatch):
    out = tmp_path / "report"
    (out / "sub").mkdir(parents=True)
    real = os.scandir

    def denied(path="."):
        if isinstance(path, (str, os.PathLike)) and Path(path) == out:
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    # (as root, chmod 000 does not stop reading; the refusal is simulated)
    monkeypatch.setattr(os, "scandir", denied)
    for force in (False, True):
        with pytest.raises(InputError, match=r"cannot read '.*report'.*Permission denied"):
            with output_dir(out, force=force):
                raise AssertionError("the block must not run")
    monkeypatch.undo()
    assert snapshot(tmp_path) == {"report": None, "report/sub": None}


# --------------------------------------------------------------------------- single files
def is_ours(path):
    return path.read_text().startswith("pkmerror")


def test_output_file_writes_and_replaces_its_own_file(tmp_path):
    out = tmp_path / "d" / "J.nc"
    for text in ("pkmerror one", "pkmerror two"):
        with output_file(out, suffix=".nc", recognise=is_ours) as tmp:
            assert tmp.parent == out.parent and tmp.name.startswith(".J.nc.tmp-")
            tmp.write_text(text)
        assert out.read_text() == text
    assert stat.S_IMODE(out.stat().st_mode) == 0o644
    assert sorted(p.name for p in out.parent.iterdir()) == ["J.nc"]


def test_output_file_refuses_a_folder_a_foreign_file_and_a_wrong_suffix(tmp_path):
    (tmp_path / "dir.nc").mkdir()
    (tmp_path / "theirs.nc").write_text("someone else's data")
    before = snapshot(tmp_path)
    for out, force, msg in ((tmp_path / "dir.nc", True, "is a folder"),
                            (tmp_path, True, "is a folder"),
                            (tmp_path / "theirs.nc", False, "not a file pkmerror wrote.*--force"),
                            (tmp_path / "J.txt", False, r"use a \.nc file name")):
        with pytest.raises(InputError, match=msg):
            with output_file(out, force=force, suffix=".nc", recognise=is_ours):
                raise AssertionError("the block must not run")
    assert snapshot(tmp_path) == before
    with output_file(tmp_path / "theirs.nc", force=True, suffix=".nc", recognise=is_ours) as t:
        t.write_text("pkmerror")
    assert (tmp_path / "theirs.nc").read_text() == "pkmerror"


def test_output_file_recogniser_that_fails_means_foreign(tmp_path):
    out = tmp_path / "J.nc"
    out.write_bytes(b"\x00\x01")

    def broken(path):
        raise OSError("unreadable")

    with pytest.raises(InputError, match="not a file pkmerror wrote"):
        with output_file(out, suffix=".nc", recognise=broken):
            pass
    assert out.read_bytes() == b"\x00\x01"


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt, MemoryError])
def test_output_file_failure_leaves_the_old_file_and_no_temporary(tmp_path, exc):
    out = tmp_path / "new" / "J.nc"
    with pytest.raises(exc):
        with output_file(out, suffix=".nc") as tmp:
            tmp.write_text("half")
            raise exc()
    assert list(tmp_path.iterdir()) == []
    out.parent.mkdir()
    out.write_text("pkmerror old")
    with pytest.raises(exc):
        with output_file(out, suffix=".nc", recognise=is_ours) as tmp:
            tmp.write_text("half")
            raise exc()
    assert snapshot(tmp_path) == {"new": None, "new/J.nc": b"pkmerror old"}


# --------------------------------------------------------------------------- signals
SCRIPT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from pkmerror.outputs import output_dir, output_file
    kind, out = sys.argv[1], Path(sys.argv[2])
    ctx = output_dir(out / "report") if kind == "dir" else output_file(out / "J.nc")
    with ctx as tmp:
        if kind == "dir":
            (tmp / "report.html").write_text("half")
        else:
            tmp.write_text("half")
        print("ready", flush=True)
        time.sleep(60)
    print("not interrupted", flush=True)
""")


def run_and_signal(tmp_path, kind, sig):
    out = tmp_path / "work"
    out.mkdir()
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, str(script), kind, str(out)],
                         env=env, preexec_fn=default_sigint,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready", p.stderr.read()
        # the temporary is there while the run goes on
        assert [q.name for q in out.iterdir()][0].startswith((".report.tmp-", ".J.nc.tmp-"))
        p.send_signal(sig)
        rest, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode != 0 and "not interrupted" not in rest, err
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
@pytest.mark.parametrize("kind", ["dir", "file"])
def test_a_signal_during_the_run_leaves_no_temporary(tmp_path, kind, sig):
    out = run_and_signal(tmp_path, kind, sig)
    assert list(out.iterdir()) == []


def test_signal_handlers_are_restored(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    with output_dir(tmp_path / "r") as tmp:
        assert signal.getsignal(signal.SIGTERM) is not before
        (tmp / "a").write_text("a")
    assert signal.getsignal(signal.SIGTERM) is before


def test_sigterm_inside_the_block_raises_system_exit(tmp_path):
    with pytest.raises(SystemExit) as ei:
        with output_dir(tmp_path / "r") as tmp:
            (tmp / "a").write_text("a")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)          # the handler interrupts this
    assert ei.value.code == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_swallowed_signal_still_stops_the_commit(tmp_path):
    # SystemExit raised inside a __del__ is printed and dropped by Python; the signal must
    # still keep the half-finished run out of the target
    class Finalised:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)   # the handler runs inside __del__

    with pytest.raises(SystemExit) as ei:
        with output_dir(tmp_path / "r") as tmp:
            (tmp / "a").write_text("a")
            Finalised()                            # dropped at once: __del__ runs here
            (tmp / "b").write_text("the run went on")
            assert outputs._pending                # a long loop would stop here:
            with pytest.raises(SystemExit):
                outputs.stop_if_signalled()
            (tmp / "c").write_text("and on")
    assert ei.value.code == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []
    # and the next run is not affected
    with output_dir(tmp_path / "r") as tmp:
        (tmp / "a").write_text("a")
    assert (tmp_path / "r" / "a").is_file()


def test_a_signal_python_drops_is_raised_again_without_a_traceback(monkeypatch):
    """A signal that lands inside a __del__ (or a weakref callback of the import machinery)
    raises where Python drops the exception: it is raised again by stop_if_signalled, and
    the unraisable hook (which prints 'Exception ignored' and a traceback) never sees it."""
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)

    class Dropper:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(SystemExit) as exc:
        with outputs._signals_raise():
            d = Dropper()
            del d                   # the handler's SystemExit raised inside __del__, dropped
            outputs.stop_if_signalled()
    assert exc.value.code == 128 + signal.SIGTERM
    assert seen == [] and sys.unraisablehook == seen.append     # the hook is restored
