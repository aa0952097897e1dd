"""Output safety (issue 16): links never followed out of --out, the writing command recorded
and checked, the run's inputs kept, stale temporaries of dead writers cleaned, a full disk
a clean error, CSV cells a spreadsheet would run prefixed."""
from __future__ import annotations

import csv
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import pkmerror
from pkmerror import outputs
from pkmerror.errors import InputError
from pkmerror.outputs import MANIFEST, output_dir, output_file

SRC = str(Path(pkmerror.__file__).resolve().parents[1])
ENV = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))


def folder(out: Path, files: dict, command: str | None = "analyze") -> None:
    with output_dir(out, command=command) as tmp:
        for name, text in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(text)


# --------------------------------------------------------------------------- links
def test_force_never_deletes_a_file_behind_a_linked_sub_folder(tmp_path):
    """The issue's case: the manifest lists sub/data.txt, sub is a link to a folder outside
    --out; a forced run of another report must not unlink the link's target."""
    out, outside = tmp_path / "rep", tmp_path / "outside"
    folder(out, {"a.txt": "1", "sub/data.txt": "ours"})
    outside.mkdir()
    (outside / "data.txt").write_text("precious")
    (out / "sub" / "data.txt").unlink()
    (out / "sub").rmdir()
    (out / "sub").symlink_to(outside, target_is_directory=True)
    (out / "notes.txt").write_text("foreign")
    with pytest.raises(InputError, match="sub/"):      # a linked folder is foreign
        with output_dir(out, command="analyze") as tmp:
            (tmp / "a.txt").write_text("2")
    with output_dir(out, force=True, command="analyze") as tmp:
        (tmp / "a.txt").write_text("2")
    assert (outside / "data.txt").read_text() == "precious"
    assert (out / "sub").is_symlink() and (out / "a.txt").read_text() == "2"


def test_force_never_writes_through_a_linked_sub_folder(tmp_path):
    out, outside = tmp_path / "rep", tmp_path / "outside"
    folder(out, {"sub/data.txt": "ours"})
    outside.mkdir()
    (outside / "data.txt").write_text("precious")
    (out / "sub" / "data.txt").unlink()
    (out / "sub").rmdir()
    (out / "sub").symlink_to(outside, target_is_directory=True)
    with pytest.raises(InputError, match="would replace sub"):
        with output_dir(out, force=True, command="analyze") as tmp:
            (tmp / "sub").mkdir()
            (tmp / "sub" / "data.txt").write_text("new")
    assert (outside / "data.txt").read_text() == "precious"


def test_a_listed_file_replaced_by_a_link_loses_the_link_not_its_target(tmp_path):
    out, target = tmp_path / "rep", tmp_path / "target.txt"
    folder(out, {"a.txt": "1", "b.txt": "ours"})
    target.write_text("precious")
    (out / "b.txt").unlink()
    (out / "b.txt").symlink_to(target)
    (out / "notes.txt").write_text("foreign")          # forces the file-by-file path
    with output_dir(out, force=True, command="analyze") as tmp:
        (tmp / "a.txt").write_text("2")
    assert target.read_text() == "precious"
    assert not (out / "b.txt").is_symlink() and not (out / "b.txt").exists()


@pytest.mark.parametrize("earlier", [False, True])
def test_out_given_as_a_link_stays_a_link(tmp_path, earlier):
    real, link = tmp_path / "real", tmp_path / "link"
    if earlier:
        folder(real, {"old.txt": "old"})
    else:
        real.mkdir()
    link.symlink_to(real, target_is_directory=True)
    folder(link, {"new.txt": "new"})
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert sorted(p.name for p in real.iterdir()) == [MANIFEST, "new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_output_file_given_as_a_link_replaces_its_target(tmp_path):
    real, link = tmp_path / "J.nc", tmp_path / "link.nc"
    real.write_text("pkmerror old")
    link.symlink_to(real)
    with output_file(link, suffix=".nc", recognise=lambda p: p.read_text().startswith(
            "pkmerror")) as tmp:
        tmp.write_text("pkmerror new")
    assert link.is_symlink() and real.read_text() == "pkmerror new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["J.nc", "link.nc"]


def test_a_dangling_link_is_refused(tmp_path):
    (tmp_path / "link").symlink_to(tmp_path / "missing")
    with pytest.raises(InputError, match="link"):
        with output_dir(tmp_path / "link", command="analyze"):
            pass
    assert not (tmp_path / "missing").exists()


# --------------------------------------------------------------------------- commands
def test_the_manifest_records_the_command(tmp_path):
    folder(tmp_path / "al", {"tolerances.toml": "x"}, command="allocate")
    data = json.loads((tmp_path / "al" / MANIFEST).read_text())
    assert data["command"] == "allocate" and data["files"] == ["tolerances.toml"]
    assert outputs.manifest_command(tmp_path / "al") == "allocate"


def test_another_commands_folder_is_refused_without_force(tmp_path):
    al = tmp_path / "al"
    folder(al, {"tolerances.toml": "t", "allocation.nc": "n"}, command="allocate")
    before = {p.name: p.read_text() for p in al.iterdir()}
    with pytest.raises(InputError) as e:
        with output_dir(al, command="analyze") as tmp:
            (tmp / "report.html").write_text("r")
    msg = str(e.value)
    assert "allocate" in msg and "analyze" in msg and "--force" in msg and "\n" not in msg
    assert {p.name: p.read_text() for p in al.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["al"]
    folder(al, {"tolerances.toml": "t2"}, command="allocate")      # its own command: fine
    assert (al / "tolerances.toml").read_text() == "t2"


def test_force_replaces_another_commands_folder_but_keeps_the_runs_input(tmp_path, capsys):
    al = tmp_path / "al"
    folder(al, {"tolerances.toml": "t", "allocation.nc": "n"}, command="allocate")
    with output_dir(al, force=True, command="analyze",
                    inputs=[al / "tolerances.toml", None, "pkmt5"]) as tmp:
        (tmp / "report.html").write_text("r")
    assert (al / "tolerances.toml").read_text() == "t"            # the input: kept
    assert not (al / "allocation.nc").exists()                    # allocate's other file
    assert outputs.manifest_command(al) == "analyze"
    assert outputs.read_manifest(al) == ["report.html"]
    err = capsys.readouterr().err
    assert "kept" in err and "tolerances.toml" in err and err.count("\n") == 1


def test_an_input_inside_the_same_commands_folder_is_kept(tmp_path):
    rep = tmp_path / "rep"
    folder(rep, {"a.txt": "1", "m.csv": "measured"}, command="calibrate")
    with output_dir(rep, command="calibrate", inputs=[str(rep / "m.csv")]) as tmp:
        (tmp / "a.txt").write_text("2")
    assert (rep / "m.csv").read_text() == "measured" and (rep / "a.txt").read_text() == "2"


def test_a_new_file_never_replaces_an_input(tmp_path):
    rep = tmp_path / "rep"
    folder(rep, {"m.csv": "measured"}, command="calibrate")
    with pytest.raises(InputError, match="m.csv"):
        with output_dir(rep, force=True, command="calibrate", inputs=[rep / "m.csv"]) as tmp:
            (tmp / "m.csv").write_text("new")
    assert (rep / "m.csv").read_text() == "measured"


def test_output_file_never_replaces_an_input(tmp_path):
    f = tmp_path / "poses.csv"
    f.write_text("pkmerror poses")
    with pytest.raises(InputError, match="input"):
        with output_file(f, force=True, suffix=".csv", command="simulate-measurements",
                         inputs=[tmp_path / "." / "poses.csv"]) as tmp:
            tmp.write_text("x")
    assert f.read_text() == "pkmerror poses"


def test_an_old_manifest_without_a_command_is_replaceable_by_any_command(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "a.txt").write_text("1")
    (out / MANIFEST).write_text(json.dumps({"written_by": "pkmerror 0.1", "files": ["a.txt"]}))
    folder(out, {"b.txt": "2"}, command="sweep")
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "b.txt"]


def call_args(text: str, start: int) -> str:
    """The text of a call's arguments: from ``start`` (after its "(") to the matching ")"."""
    depth = 1
    for i in range(start, len(text)):
        depth += {"(": 1, ")": -1}.get(text[i], 0)
        if depth == 0:
            return text[start:i]
    return text[start:]


def test_every_writer_passes_its_command():
    """Each call of output_dir / output_file / check_output_dir in the package names the
    command (``command=``): otherwise its folder would be replaceable by any command."""
    import re
    src = Path(pkmerror.__file__).parent
    calls, missing = 0, []
    for p in sorted(src.rglob("*.py")):
        if p.name == "outputs.py":
            continue
        text = p.read_text()
        for m in re.finditer(r"(?<![`\w])(output_dir|output_file|check_output_dir)\(", text):
            calls += 1
            if "command=" not in call_args(text, m.end()):
                missing.append(f"{p.name}: {text[m.start():m.start() + 50]!r}")
    assert calls >= 9 and not missing, missing


# --------------------------------------------------------------------------- stale temps
HOLD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from pkmerror.outputs import output_dir, output_file
    kind, out = sys.argv[1], Path(sys.argv[2])
    ctx = output_dir(out) if kind == "dir" else output_file(out)
    with ctx as tmp:
        (tmp / "big").write_text("half") if kind == "dir" else tmp.write_text("half")
        print(tmp.name, flush=True)
        time.sleep(120)
""")


def start_writer(tmp_path, kind, out):
    script = tmp_path / "hold.py"
    script.write_text(HOLD)
    p = subprocess.Popen([sys.executable, str(script), kind, str(out)], env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    name = p.stdout.readline().strip()
    assert name, p.stderr.read()
    return p, name


@pytest.mark.parametrize("kind", ["dir", "file"])
def test_a_temporary_of_a_killed_writer_is_cleaned_and_a_running_ones_kept(tmp_path, kind):
    work = tmp_path / "work"
    work.mkdir()
    out_a = work / ("cal" if kind == "dir" else "J.nc")
    dead, dead_name = start_writer(tmp_path, kind, out_a)
    alive, alive_name = start_writer(tmp_path, kind, work / ("other" if kind == "dir"
                                                              else "K.nc"))
    try:
        dead.send_signal(signal.SIGKILL)
        dead.wait(timeout=30)
        assert (work / dead_name).exists()        # kill -9: no cleanup ran
        # an old-style temporary (no writer recorded) and a look-alike user file
        (work / ".cal.tmp-abc123").mkdir()
        (work / "notes.tmp-1.2.3").write_text("user")
        folder(work / "report", {"x.txt": "1"})   # the next run into the same parent
        names = sorted(p.name for p in work.iterdir())
        assert dead_name not in names
        assert alive_name in names and (work / alive_name).exists()
        assert ".cal.tmp-abc123" in names and "notes.tmp-1.2.3" in names
    finally:
        alive.kill()
        alive.wait(timeout=30)


def test_the_temporary_names_its_writer(tmp_path):
    with output_dir(tmp_path / "rep") as tmp:
        m = outputs._TEMP.match(tmp.name)
        assert m and int(m[1]) == os.getpid()
        assert not outputs._writer_gone(int(m[1]), int(m[2]), m[3])
    # a reused pid (same number, another start time) is not the writer
    assert outputs._writer_gone(int(m[1]), int(m[2]) + 1, m[3]) == (int(m[2]) != 0)
    assert not outputs._writer_gone(int(m[1]), 1, "0" * 8 if m[3] != "0" * 8 else "1" * 8)


# --------------------------------------------------------------------------- disk full
FULL = textwrap.dedent("""
    import sys
    from pathlib import Path
    from pkmerror.outputs import output_dir, output_file
    from pkmerror.errors import PkmError
    kind, out = sys.argv[1], Path(sys.argv[2])
    try:
        if kind == "dir":
            with output_dir(out, command="analyze") as tmp:
                (tmp / "big.bin").write_bytes(b"x" * 200000)
        else:
            with output_file(out, command="emjm") as tmp:
                tmp.write_bytes(b"x" * 200000)
    except PkmError as exc:
        print("error:", exc)
        sys.exit(2)
""")


def limit_files(nbytes):
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))


@pytest.mark.parametrize("kind", ["dir", "file"])
def test_a_file_size_limit_is_a_clean_error_leaving_nothing(tmp_path, kind):
    script = tmp_path / "full.py"
    script.write_text(FULL)
    work = tmp_path / "work"
    work.mkdir()
    r = subprocess.run([sys.executable, str(script), kind, str(work / "out.bin")], env=ENV,
                       capture_output=True, text=True, preexec_fn=limit_files(40 * 1024),
                       timeout=120)
    assert r.returncode == 2, r.stderr
    line = r.stdout.strip()
    assert line.count("\n") == 0 and "out.bin" in line and "bytes" in line, line
    assert "limit" in line and "Traceback" not in r.stderr
    assert list(work.iterdir()) == []


def test_check_space_refuses_what_the_limit_or_the_disk_cannot_hold(tmp_path):
    free = __import__("shutil").disk_usage(tmp_path).free
    with pytest.raises(InputError, match="free"):
        outputs.check_space(tmp_path / "x", total=free * 2 + 1e12)
    outputs.check_space(tmp_path / "x", total=1000)
    code = ("import sys; from pkmerror import outputs; from pkmerror.errors import InputError\n"
            "try:\n outputs.check_space(sys.argv[1], total=1e6, largest=5e5)\n"
            "except InputError as e:\n print(e); sys.exit(2)\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "x")], env=ENV, text=True,
                       capture_output=True, preexec_fn=limit_files(40 * 1024), timeout=60)
    assert r.returncode == 2 and "500000 bytes" in r.stdout and "ulimit -f" in r.stdout


# --------------------------------------------------------------------------- CSV
ATTACK = "=2+5+cmd|' /C calc'!A0"


@pytest.mark.parametrize("cell, expected", [
    (ATTACK, "'" + ATTACK), ("+1+1", "'+1+1"), ("-2+3", "'-2+3"), ("@SUM(A1)", "'@SUM(A1)"),
    ("\tx", "'\tx"), ("\rx", "'\rx"), ("-0.5", "-0.5"), ("+3", "+3"), ("-1e-3", "-1e-3"),
    ("plain", "plain"), ("-inf", "'-inf"), ("-1e", "'-1e"), ("--5", "'--5"), ("a=b", "a=b"), ("", ""), ("- 5", "'- 5"), (-0.5, -0.5), (3, 3)])
def test_csv_cells_that_a_spreadsheet_would_run_are_prefixed(cell, expected):
    assert outputs.csv_cell(cell) == expected


def test_write_csv_prefixes_formulas_and_keeps_numbers(tmp_path):
    p = tmp_path / "t.csv"
    outputs.write_csv(p, [{"name": ATTACK, "value": -0.5, "text": "-0.25"},
                          {"name": "ok", "value": 1.0, "text": "@x"}])
    rows = list(csv.reader(p.open(newline="")))
    assert rows == [["name", "value", "text"], ["'" + ATTACK, "-0.5", "-0.25"],
                    ["ok", "1.0", "'@x"]]
    for cell in (c for r in rows for c in r):
        assert not cell.startswith(("=", "@", "\t", "\r")) and (
            not cell.startswith(("+", "-")) or float(cell) == float(cell))


def test_report_tables_prefix_a_doc_string_formula(tmp_path):
    """errors.csv of analyze, through report's table writer, with a model whose doc string
    is a formula."""
    from pkmerror.analysis import report
    rows = [{"error": "l1.zero", "kind": "length", "doc": ATTACK},
            {"error": "l2.zero", "kind": "length", "doc": "-0.5"}]
    report._write_csv(tmp_path / "errors.csv", rows)
    got = list(csv.DictReader((tmp_path / "errors.csv").open(newline="")))
    assert [r["doc"] for r in got] == ["'" + ATTACK, "-0.5"]


def test_a_full_disk_during_the_run_is_a_clean_error_leaving_nothing(tmp_path):
    """ENOSPC from a write inside the block (a full file system): one line naming the
    path and the bytes, no temporary, no report."""
    import errno
    work = tmp_path / "work"
    work.mkdir()
    with pytest.raises(InputError) as e:
        with output_dir(work / "rep", command="analyze") as tmp:
            (tmp / "tables").mkdir()
            (tmp / "tables" / "a.csv").write_bytes(b"x" * 5000)
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp / "tables/b.csv"))
    msg = str(e.value)
    assert "disk is full" in msg and "rep/tables/b.csv" in msg and "5000 bytes" in msg
    assert "\n" not in msg and list(work.iterdir()) == []


def test_write_netcdf_refuses_what_the_disk_cannot_hold_before_writing(tmp_path,
                                                                        monkeypatch):
    import shutil
    from collections import namedtuple

    import numpy as np
    import xarray as xr
    ds = xr.Dataset({"J": (("pose", "error"), np.ones((200, 50)))})
    real = shutil.disk_usage
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10 ** 6, 10 ** 6 - 1000, 1000))
    work = tmp_path / "work"
    work.mkdir()
    with pytest.raises(InputError) as e:
        with output_dir(work / "rep", command="sweep") as tmp:
            outputs.write_netcdf(ds, tmp / "sweep.nc")
    msg = str(e.value)
    assert "rep/sweep.nc" in msg and "(1000 bytes) free" in msg and "needs about" in msg
    assert list(work.iterdir()) == []
    monkeypatch.setattr(shutil, "disk_usage", real)
    with output_dir(work / "rep", command="sweep") as tmp:
        outputs.write_netcdf(ds, tmp / "sweep.nc")
    back = xr.load_dataset(work / "rep" / "sweep.nc", engine="h5netcdf")
    assert np.array_equal(back["J"].values, ds["J"].values)


def test_reserve_refuses_a_file_over_the_size_limit(tmp_path):
    code = ("import sys; from pkmerror import outputs; from pkmerror.errors import InputError\n"
            "open(sys.argv[1], 'w').close()\n"
            "outputs.reserve(sys.argv[1], 1000)\n"
            "try:\n outputs.reserve(sys.argv[1], 10 ** 6, shown='J.nc')\n"
            "except InputError as e:\n print(e); sys.exit(2)\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "f")], env=ENV, text=True,
                       capture_output=True, preexec_fn=limit_files(40 * 1024), timeout=60)
    assert r.returncode == 2, r.stderr
    assert "'J.nc'" in r.stdout and "1000000 bytes" in r.stdout and "Traceback" not in r.stderr
