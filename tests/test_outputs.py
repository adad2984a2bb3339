"""All-or-nothing outputs (heightmesh.outputs) and no output naming an input.

A run's files (meshes, level meshes, picture, report) appear together or none
changes: on a full disk, on a failed rename, on SIGINT/SIGTERM at any stage.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from heightmesh import outputs
from heightmesh.errors import OptionError, OutputError
from helpers import assert_written_mesh_ok, run_cli, write_pgm, write_tif

OLD = b"old contents\n"


def hill(rows=40, cols=56):
    y, x = np.mgrid[0:rows, 0:cols]
    z = 80 * np.exp(-((x - cols * 0.4) ** 2 + (y - rows * 0.6) ** 2) / (0.08 * rows * cols))
    return np.round(z + 12 * np.sin(x / 5.0) * np.cos(y / 7.0) + 20, 1)


@pytest.fixture
def pgm(tmp_path):
    return write_pgm(tmp_path / "hill.pgm", hill())


def leftovers(folder) -> list[str]:
    """Temporaries, probes and kept old files the mechanism may have left."""
    return sorted(p.name for p in Path(folder).iterdir()
                  if p.name.startswith(".") and p.name.endswith((".tmp", ".old")))


def olds(folder, names):
    for n in names:
        (Path(folder) / n).write_bytes(OLD)
    return [Path(folder) / n for n in names]


# ------------------------------------------------------------------ the mechanism

def test_a_unit_lands_whole(tmp_path):
    a, b = olds(tmp_path, ["a.bin", "b.bin"])
    with outputs.Outputs() as outs:
        outs.declare(a, "-o")
        outs.declare(b, "--report")
        outs.declare(tmp_path / "c.bin", "--report-png")
        outs.check()
        outs.stage(a, b"A")
        outs.stage(b, b"B")
        outs.stage(tmp_path / "c.bin", b"C")
        assert a.read_bytes() == OLD and not (tmp_path / "c.bin").exists()  # nothing yet
        outs.commit()
    assert (a.read_bytes(), b.read_bytes(), (tmp_path / "c.bin").read_bytes()) == \
        (b"A", b"B", b"C")
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("exc", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_a_failure_while_staging_changes_nothing(tmp_path, monkeypatch, exc):
    a, b, c = olds(tmp_path, ["a.bin", "b.bin", "c.bin"])
    calls = []

    def third_fails(fd, view):
        calls.append(1)
        if len(calls) == 3:
            os.write(fd, b"partial")
            raise exc
        return os.write(fd, view)

    monkeypatch.setattr(outputs, "_write_chunk", third_fails)
    with pytest.raises(OutputError if isinstance(exc, OSError) else KeyboardInterrupt) as info:
        with outputs.Outputs() as outs:
            for p in (a, b, c):
                outs.stage(p, b"new")
            outs.commit()
    assert [p.read_bytes() for p in (a, b, c)] == [OLD, OLD, OLD]
    assert leftovers(tmp_path) == []
    if isinstance(exc, OSError):
        assert str(info.value).startswith(f"{c}: ") and "No space left" in str(info.value)


def test_a_failed_rename_puts_the_old_files_back(tmp_path, monkeypatch, capsysbinary):
    a, b = olds(tmp_path, ["a.bin", "b.bin"])
    fresh = tmp_path / "fresh.bin"  # did not exist before: must not exist after
    real_replace = os.replace

    def replace(src, dst):
        if os.fspath(dst).endswith("c.bin"):
            raise OSError(5, "Input/output error")
        return real_replace(src, dst)

    monkeypatch.setattr(outputs.os, "replace", replace)
    with pytest.raises(OutputError, match="c.bin: cannot rename"):
        with outputs.Outputs() as outs:
            for p in (a, fresh, b, tmp_path / "c.bin"):
                outs.stage(p, b"new")
            outs.stage_stdout(b"the report\n")
            outs.commit()
    monkeypatch.undo()
    assert a.read_bytes() == OLD and b.read_bytes() == OLD and not fresh.exists()
    assert not (tmp_path / "c.bin").exists()
    assert leftovers(tmp_path) == []
    assert capsysbinary.readouterr().out == b""  # stdout only after every file is in place


def test_stdout_waits_for_the_files(tmp_path, capsysbinary):
    with outputs.Outputs() as outs:
        outs.stage(tmp_path / "m.bin", b"M")
        outs.stage_stdout("report\n")
        assert capsysbinary.readouterr().out == b""
        outs.commit()
    assert capsysbinary.readouterr().out == b"report\n"


def test_signals_wait_for_the_end_of_the_held_block():
    seen = []
    with pytest.raises(KeyboardInterrupt):
        with outputs.held_signals():
            os.kill(os.getpid(), signal.SIGINT)
            seen.append("still inside")  # the signal is pending, not delivered
    assert seen == ["still inside"]


def test_folders_are_checked_before_the_work(tmp_path):
    outs = outputs.Outputs()
    outs.declare(tmp_path / "no" / "such" / "m.glb", "-o")
    with pytest.raises(OutputError, match=r"-o .*m\.glb: folder .*no/such does not exist"):
        outs.check()
    (tmp_path / "d.glb").mkdir()
    outs = outputs.Outputs()
    outs.declare(tmp_path / "d.glb", "-o")
    with pytest.raises(OutputError, match="is a directory"):
        outs.check()
    outs = outputs.Outputs()
    outs.declare_pattern(tmp_path / "gone" / "L{level}.glb", "--emit-levels")
    with pytest.raises(OutputError, match="gone does not exist"):
        outs.check()
    assert leftovers(tmp_path) == []


def test_unwritable_folder_is_found_by_the_check(tmp_path, monkeypatch):
    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", denied)
    outs = outputs.Outputs()
    outs.declare(tmp_path / "m.glb", "-o")
    with pytest.raises(OutputError, match="Permission denied"):
        outs.check()


# ------------------------------------------------------------------ outputs vs inputs

def test_refuse_inputs_by_path_link_and_pattern(tmp_path):
    dem = tmp_path / "v.tif"
    dem.write_bytes(OLD)
    (tmp_path / "hard.ply").hardlink_to(dem)
    (tmp_path / "soft.ply").symlink_to(dem)
    (tmp_path / "dir").symlink_to(tmp_path, target_is_directory=True)
    inputs = [("input", str(dem))]
    for out in (dem, tmp_path / "x" / ".." / "v.tif", tmp_path / "hard.ply",
                tmp_path / "soft.ply", tmp_path / "dir" / "v.tif"):
        with pytest.raises(OptionError, match="may not overwrite an input"):
            outputs.refuse_inputs([("--report-png", out)], inputs)
    level_input = tmp_path / "m_L3.glb"
    level_input.write_bytes(OLD)
    with pytest.raises(OptionError, match="--emit-levels"):
        outputs.refuse_inputs([], [("input", level_input)],
                              [("--emit-levels", tmp_path / "m_L{level}.glb")])
    with pytest.raises(OptionError, match="--emit-levels"):
        outputs.refuse_inputs([], [("input", level_input)],
                              [("--emit-levels", tmp_path / "dir" / "m_L{level}.glb")])
    # other files, stdout and unset options pass
    outputs.refuse_inputs([("-o", tmp_path / "v.ply"), ("--report", "-"), ("--report", None)],
                          inputs, [("--emit-levels", tmp_path / "v_L{level}.ply")])


def _georef(tmp_path, name="v.tif"):
    from affine import Affine

    return write_tif(tmp_path / name, hill().astype("float32"), crs="EPSG:32633",
                     transform=Affine(30.0, 0.0, 500000.0, 0.0, -30.0, 5000000.0))


@pytest.mark.parametrize("case", ["report-png", "o", "hardlink", "symlink", "report-region",
                                  "levels", "batch-other-input"])
def test_no_output_may_name_an_input(tmp_path, monkeypatch, case):
    import heightmesh.readers as readers

    dem = _georef(tmp_path)
    before = dem.read_bytes()
    region = tmp_path / "region.pgm"
    write_pgm(region, np.ones((40, 56)), maxval=1)
    args = ["mesh", dem, "--max-error", "1", "-o", tmp_path / "v.ply"]
    if case == "report-png":  # the example: v.tif became a PNG
        args += ["--report-png", dem]
    elif case == "o":
        args = ["mesh", dem, "--max-error", "1", "-o", tmp_path / "v.glb", "-o",
                tmp_path / "." / "v.tif.glb"]
        os.link(dem, tmp_path / "v.tif.glb")
    elif case == "hardlink":
        os.link(dem, tmp_path / "same.json")
        args += ["--report", tmp_path / "same.json"]
    elif case == "symlink":
        (tmp_path / "link.glb").symlink_to(dem)
        args = ["mesh", dem, "--max-error", "1", "-o", tmp_path / "link.glb"]
    elif case == "report-region":
        args += ["--region", region, "--report", region]
    elif case == "levels":
        os.link(dem, tmp_path / "v_L2.ply")
        args += ["--emit-levels", tmp_path / "v_L{level}.ply"]
    elif case == "batch-other-input":
        other = write_pgm(tmp_path / "w.glb", hill())  # a PGM named like an output
        args = ["mesh", dem, other, "--out-dir", tmp_path, "--max-error", "1"]

    def no_reading(*a, **k):
        raise AssertionError("the input was read before the usage check")

    monkeypatch.setattr(readers, "read", no_reading)
    r = run_cli(*args)
    assert r.exit_code == 2, r.output
    assert "may not overwrite an input" in r.output
    assert dem.read_bytes() == before
    assert not (tmp_path / "v.ply").exists()


def test_eval_and_regress_refuse_outputs_naming_inputs(tmp_path):
    dem = _georef(tmp_path)
    mesh = tmp_path / "v.ply"
    run_cli("mesh", dem, "--max-error", "1", "-o", mesh, code=0)
    kept = mesh.read_bytes()
    r = run_cli("eval", dem, mesh, "--report-png", mesh)
    assert r.exit_code == 2 and "may not overwrite an input" in r.output
    assert mesh.read_bytes() == kept
    base = tmp_path / "base.json"
    run_cli("regress", dem, "--baseline", base, "--max-error", "1", "--update", code=0)
    r = run_cli("regress", dem, "--baseline", base, "--max-error", "1", "--report", base,
                "--quiet")
    assert r.exit_code == 2 and "baseline" in r.output
    r = run_cli("regress", dem, "--baseline", dem, "--max-error", "1", "--update")
    assert r.exit_code == 2 and "--baseline" in r.output
    # reading and rewriting its own baseline is what --update is for
    run_cli("regress", dem, "--baseline", base, "--max-error", "1", "--update", code=0)
    assert json.loads(base.read_text())


# ------------------------------------------------------------------ the CLI's runs

def test_a_missing_output_folder_is_found_before_reading(tmp_path, monkeypatch, pgm):
    import heightmesh.readers as readers

    def no_reading(*a, **k):
        raise AssertionError("read before the output folders were checked")

    monkeypatch.setattr(readers, "read", no_reading)
    for opt in ("-o", "--report", "--report-png"):
        args = ["mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.glb"]
        if opt == "-o":
            args[-1] = tmp_path / "missing" / "m.glb"
        else:
            args += [opt, tmp_path / "missing" / "x"]
        r = run_cli(*args)
        assert r.exit_code == 4, (opt, r.output)
        assert "missing does not exist" in r.output
    r = run_cli("mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.glb",
                "--emit-levels", tmp_path / "missing" / "L{level}.glb")
    assert r.exit_code == 4 and "missing does not exist" in r.output


def test_a_late_failure_leaves_every_old_output(tmp_path, monkeypatch, pgm):
    names = ["old.glb", "old.json", "old.png", "old_L3.ply"]
    olds(tmp_path, names)
    real = outputs._write_chunk

    def picture_fails(fd, view):
        if bytes(view[:4]) == b"\x89PNG":
            raise OSError(28, "No space left on device")
        return real(fd, view)

    monkeypatch.setattr(outputs, "_write_chunk", picture_fails)
    r = run_cli("mesh", pgm, "--max-error", "20", "-o", tmp_path / "old.glb",
                "--report", tmp_path / "old.json", "--report-png", tmp_path / "old.png",
                "--emit-levels", tmp_path / "old_L{level}.ply")
    assert r.exit_code == 4, r.output
    assert "old.png" in r.output and "No space left" in r.output
    for n in names:
        assert (tmp_path / n).read_bytes() == OLD, n
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names + ["hill.pgm"])


def test_a_batch_lands_input_by_input(tmp_path, monkeypatch):
    a = write_pgm(tmp_path / "a.pgm", hill())
    b = write_pgm(tmp_path / "b.pgm", hill()[::-1])
    out = tmp_path / "out"
    out.mkdir()
    olds(out, ["b.glb", "b.json"])
    real = outputs.Outputs.stage

    def b_report_fails(self, path, data):
        if os.fspath(path).endswith("b.json"):
            raise OutputError(f"{path}: No space left on device")
        return real(self, path, data)

    monkeypatch.setattr(outputs.Outputs, "stage", b_report_fails)
    # --workers 1: the batch runs in this process, where the patch is
    r = run_cli("mesh", a, b, "--out-dir", out, "--max-error", "2", "--workers", "1",
                "--report", out / "{stem}.json")
    assert r.exit_code == 1, r.output
    assert (out / "b.glb").read_bytes() == OLD and (out / "b.json").read_bytes() == OLD
    assert json.loads((out / "a.json").read_text())["max_error"] <= 2
    assert_written_mesh_ok(a, out / "a.glb", max_error=2)
    assert leftovers(out) == []


def test_report_to_stdout_comes_after_the_files(tmp_path, pgm):
    r = run_cli("mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.ply", "--report", "-",
                "--quiet")
    assert r.exit_code == 0
    assert json.loads(r.stdout)["triangles"] > 0
    assert_written_mesh_ok(pgm, tmp_path / "m.ply", max_error=1)


# ------------------------------------------------------------------ a real full disk

@pytest.fixture
def small_tmpfs(tmp_path):
    """A 2 MiB tmpfs, or a skip where this process may not mount one."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as err:
        pytest.skip(f"cannot run mount: {err}")
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30)


def _fill(folder, leave: int) -> Path:
    """Fill the file system of ``folder`` but for about ``leave`` bytes."""
    filler = folder / "filler"
    with open(filler, "wb") as fh:
        block = b"\0" * 65536
        try:
            while True:
                fh.write(block)
                fh.flush()
        except OSError:
            pass
    size = filler.stat().st_size
    os.truncate(filler, max(size - leave, 0))
    return filler


def test_a_full_disk_changes_nothing_then_a_rerun_lands_all(small_tmpfs, tmp_path, pgm):
    # the sizes of this run's outputs, written elsewhere first
    ref = tmp_path / "ref"
    ref.mkdir()
    args = ["mesh", pgm, "--max-error", "20"]
    run_cli(*args, "-o", ref / "old.glb", "--report", ref / "old.json", "--report-png",
            ref / "old.png", code=0)
    sizes = {n: (ref / n).stat().st_size for n in ("old.glb", "old.json", "old.png")}
    assert sizes["old.png"] > 4 * 4096  # the picture cannot fit in the room left below
    names = list(sizes)
    olds(small_tmpfs, names)
    page = 4096
    room = sum(-(-sizes[n] // page) * page for n in ("old.glb", "old.json")) + page
    filler = _fill(small_tmpfs, room)
    outs = ["-o", small_tmpfs / "old.glb", "--report", small_tmpfs / "old.json",
            "--report-png", small_tmpfs / "old.png"]
    r = run_cli(*args, *outs)
    assert r.exit_code == 4, r.output
    assert "No space left on device" in r.output
    for n in names:
        assert (small_tmpfs / n).read_bytes() == OLD, n
    assert sorted(p.name for p in small_tmpfs.iterdir()) == sorted(names + ["filler"])
    filler.unlink()
    r = run_cli(*args, *outs)
    assert r.exit_code == 0, r.output
    for n in names:
        assert (small_tmpfs / n).read_bytes() != OLD
    assert json.loads((small_tmpfs / "old.json").read_text())["max_error"] <= 20
    assert_written_mesh_ok(pgm, small_tmpfs / "old.glb", max_error=20)
    assert leftovers(small_tmpfs) == []


# ------------------------------------------------------------------ signals at each stage

_SIGNAL_RUN = textwrap.dedent("""
    import os, signal, sys
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even if inherited as ignored
    import heightmesh.readers, heightmesh.refine, heightmesh.outputs
    sig, stage, argv = getattr(signal, sys.argv[1]), sys.argv[2], sys.argv[3:]

    def hit():
        os.kill(os.getpid(), sig)

    def after(module, name):
        real = getattr(module, name)
        def wrapped(*a, **k):
            out = real(*a, **k)
            hit()
            return out
        setattr(module, name, wrapped)

    if stage == "read":
        after(heightmesh.readers, "read")
    elif stage == "mesh":
        after(heightmesh.refine, "refine_levels")
    elif stage == "write":
        after(heightmesh.outputs.Outputs, "stage")
    elif stage == "rename":
        real_replace = os.replace
        def replace(*a, **k):
            hit()  # held: delivered after the last rename
            return real_replace(*a, **k)
        os.replace = replace
    from heightmesh.cli import main
    sys.argv = ["heightmesh", *argv]
    main()
""")


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("stage", ["read", "mesh", "write", "rename"])
def test_a_signal_at_any_stage_leaves_all_old_or_all_new(tmp_path, pgm, sig, stage):
    names = ["m.glb", "m.ply", "m.json", "m.png"]
    olds(tmp_path, names)
    argv = ["mesh", str(pgm), "--max-error", "2", "-o", str(tmp_path / "m.glb"),
            "-o", str(tmp_path / "m.ply"), "--report", str(tmp_path / "m.json"),
            "--report-png", str(tmp_path / "m.png")]
    p = subprocess.run([sys.executable, "-c", _SIGNAL_RUN, sig, stage, *argv],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 130, p.stderr
    assert "interrupted" in p.stderr
    contents = [(tmp_path / n).read_bytes() for n in names]
    if stage == "rename":  # the signal waited for the renames: every new file is there
        assert all(c != OLD for c in contents)
        assert json.loads(contents[2])["max_error"] <= 2
        assert_written_mesh_ok(pgm, tmp_path / "m.ply", max_error=2)
    else:
        assert all(c == OLD for c in contents), stage
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names + ["hill.pgm"])


# ------------------------------------------------------------------ stdout that cannot be written

@pytest.mark.parametrize("argv", [
    ["mesh", "{pgm}", "--max-error", "2", "-o", "{tmp}/m.glb", "--report", "-", "--quiet"],
    ["info", "{pgm}", "--json"],
    ["info", "{pgm}"],
    ["eval", "{pgm}", "{tmp}/m.glb"],
    ["regress", "{pgm}", "--baseline", "{tmp}/b.json", "--max-error", "2", "--update"],
])
def test_stdout_on_a_full_device_is_exit_4(tmp_path, pgm, argv):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    run_cli("mesh", pgm, "--max-error", "2", "-o", tmp_path / "m.glb", code=0)
    args = [a.replace("{pgm}", str(pgm)).replace("{tmp}", str(tmp_path)) for a in argv]
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "heightmesh", *args], stdout=full,
                           stderr=subprocess.PIPE, text=True, timeout=300)
    assert p.returncode == 4, p.stderr
    assert "stdout" in p.stderr and "No space left on device" in p.stderr
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr
    assert_written_mesh_ok(pgm, tmp_path / "m.glb", max_error=2)


def test_an_output_that_is_a_device_or_a_pipe_is_refused(tmp_path, pgm):
    fifo = tmp_path / "pipe.glb"
    os.mkfifo(fifo)
    for target in (fifo, Path("/dev/full")):
        if not target.exists():
            continue
        r = run_cli("mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.glb", "--report-png",
                    target)
        assert r.exit_code == 4, r.output
        assert "not a regular file" in r.output
    assert fifo.exists() and not (tmp_path / "m.glb").exists()
    assert leftovers(tmp_path) == [] and leftovers("/dev") == []


def test_a_stale_marker_goes_or_the_run_stops(tmp_path):
    # the manifest (or tileset.json) that marks a finished run is removed before its
    # files are replaced; one that cannot be removed stops the run with exit 4's error
    marker = tmp_path / "manifest.json"
    marker.write_text("{}")
    outputs.remove_stale(marker, "manifest")
    assert not marker.exists()
    outputs.remove_stale(marker, "manifest")  # already gone: nothing to do
    marker.mkdir()  # a folder in its place cannot be unlinked
    with pytest.raises(OutputError, match="cannot remove the old manifest"):
        outputs.remove_stale(marker, "manifest")
