"""The command line through click's CliRunner: options, outputs, report, exit codes."""
import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from rasterio.transform import from_origin

from heightmesh.cli import main
from heightmesh.gridmesh import GridMesh
from heightmesh.readers import read
import helpers
from helpers import assert_mesh_ok, run_cli, write_pgm

# the command line's tests write float32 GeoTIFFs, as DEMs usually are
write_tif = functools.partial(helpers.write_tif, dtype="float32")

REPORT_KEYS = {
    "version", "input", "output_crs", "parameters", "vertices", "triangles", "max_error",
    "rms_error", "mean_error", "worst", "meshed_samples", "unmeshed_samples", "levels",
    "seconds", "warnings",
}


def hill(rows=40, cols=56, seed=0):
    y, x = np.mgrid[0:rows, 0:cols]
    rng = np.random.default_rng(seed)
    z = 80 * np.exp(-((x - cols * 0.4) ** 2 + (y - rows * 0.6) ** 2) / (0.08 * rows * cols))
    z += 12 * np.sin(x / 5.0) * np.cos(y / 7.0) + rng.normal(0, 0.2, z.shape)
    return np.round(z + 20, 1)


@pytest.fixture
def pgm(tmp_path):
    return write_pgm(tmp_path / "hill.pgm", hill())


def test_version_and_help():
    r = run_cli(*["--version"])
    assert r.exit_code == 0 and "heightmesh" in r.output
    r = run_cli(*["--help"])
    assert r.exit_code == 0
    for code in ("0 ", "1 ", "2 ", "3 ", "4 ", "5 ", "130"):
        assert code in r.output
    r = run_cli(*["mesh", "--help"])
    assert r.exit_code == 0
    for opt in ("--max-error", "--target-error", "--delta-d", "--delta-lambda", "--alpha",
                "--tau", "--levels", "--wavelet", "--denoise", "--region", "--emit-levels",
                "--report", "--report-png", "--check", "--out-dir", "--format"):
        assert opt in r.output


def test_mesh_writes_every_format_and_a_true_report(tmp_path, pgm):
    outs = [tmp_path / "m.glb", tmp_path / "m.obj", tmp_path / "m.ply"]
    rep = tmp_path / "m.json"
    args = ["mesh", pgm, "--max-error", "0.5", "--report", rep, "--check"]
    for o in outs:
        args += ["-o", o]
    r = run_cli(*args)
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    assert REPORT_KEYS <= set(report)
    assert report["max_error"] <= 0.5
    assert report["input"]["shape"] == [40, 56]
    assert report["parameters"]["max_error"] == 0.5
    assert report["parameters"]["target_error"] is None
    # every option of the command, defaults included (null where unset)
    params = report["parameters"]
    for k in ("output", "out_dir", "format", "report", "report_png", "emit_levels", "normals",
              "ascii", "check", "quiet", "debug", "band", "encoding", "z_scale", "cell_size",
              "crs", "region", "max_triangles", "delta_d", "delta_lambda", "alpha", "tau",
              "levels", "wavelet", "denoise"):
        assert k in params, k
    assert params["output"] == [str(o) for o in outs] and params["out_dir"] is None
    assert params["report"] == str(rep) and params["check"] is True
    assert {"read", "analyse", "mesh", "write", "total"} <= set(report["seconds"])
    stages = [lv["stage"] for lv in report["levels"]]
    assert stages[0] == "template" and stages[-1] == "complete" and "refine" in stages
    # every output reads back with the reported counts, vertices on the samples
    field = read(str(pgm))
    for o in outs:
        loaded = trimesh.load(o, process=False, force="mesh")
        assert len(loaded.faces) == report["triangles"]
    ply = trimesh.load(outs[2], process=False)
    v = np.asarray(ply.vertices)
    col = np.round(v[:, 0]).astype(int)
    row = (39 - np.round(v[:, 1])).astype(int)
    assert np.allclose(v[:, 0], col) and np.allclose(v[:, 2], field.z[row, col])
    gm = GridMesh(np.stack([row, col], 1), np.asarray(ply.faces))
    assert_mesh_ok(gm, field, max_error=0.5)


def test_report_to_stdout_is_json(pgm, tmp_path):
    r = CliRunner().invoke(main, ["mesh", str(pgm), "--max-error", "1", "-o",
                                  str(tmp_path / "a.ply"), "--report", "-", "--quiet"])
    assert r.exit_code == 0
    rep = json.loads(r.stdout)
    assert rep["max_error"] <= 1.0


def test_reports_are_deterministic_but_for_seconds(pgm, tmp_path):
    # the same command twice (same output paths: they are options, and the report lists them)
    d = tmp_path
    runs = []
    for _ in range(2):
        assert run_cli(*["mesh", pgm, "--max-error", "0.7", "-o", d / "m.glb", "-o", d / "m.ply",
                    "--report", d / "r.json", "-q"]).exit_code == 0
        runs.append({n: (d / n).read_bytes() for n in ("m.glb", "m.ply", "r.json")})
    assert runs[0]["m.glb"] == runs[1]["m.glb"]
    assert runs[0]["m.ply"] == runs[1]["m.ply"]
    ra, rb = json.loads(runs[0]["r.json"]), json.loads(runs[1]["r.json"])

    def strip(rep):
        rep = dict(rep)
        rep.pop("seconds")
        rep["levels"] = [{k: v for k, v in lv.items() if k != "seconds"} for lv in rep["levels"]]
        return rep

    assert strip(ra) == strip(rb)


@pytest.mark.slow
def test_reruns_in_other_processes_are_byte_identical(tmp_path, pgm):
    """Different folders and PYTHONHASHSEED: the same bytes."""
    outs = []
    for seed in ("1", "12345"):
        d = tmp_path / f"run{seed}"
        d.mkdir()
        env = dict(os.environ, PYTHONHASHSEED=seed)
        subprocess.run([sys.executable, "-m", "heightmesh", "mesh", str(pgm), "--max-error",
                        "0.5", "-o", "m.glb", "-q"], cwd=d, env=env, check=True)
        outs.append((d / "m.glb").read_bytes())
    assert outs[0] == outs[1]


def test_no_error_option_reports_the_measured_error(pgm, tmp_path):
    rep = tmp_path / "r.json"
    assert run_cli(*["mesh", pgm, "-o", tmp_path / "m.ply", "--report", rep, "-q"]).exit_code == 0
    report = json.loads(rep.read_text())
    assert report["levels"][-1]["stage"] == "refine" and report["levels"][-1]["level"] == 0
    field = read(str(pgm))
    ply = trimesh.load(tmp_path / "m.ply", process=False)
    v = np.asarray(ply.vertices)
    gm = GridMesh(np.stack([(39 - np.round(v[:, 1])).astype(int), np.round(v[:, 0]).astype(int)], 1),
                  np.asarray(ply.faces))
    from heightmesh.evaluation import evaluate

    assert evaluate(gm, field)["max_error"] == pytest.approx(report["max_error"], abs=1e-9)
    assert_mesh_ok(gm, field)


def test_target_error_stops_at_first_level_meeting_it(pgm, tmp_path):
    rep = tmp_path / "r.json"
    assert run_cli(*["mesh", pgm, "--target-error", "60", "-o", tmp_path / "m.ply", "--report", rep,
                "-q"]).exit_code == 0
    levels = json.loads(rep.read_text())["levels"]
    refined = [lv for lv in levels if lv["stage"] == "refine"]
    assert refined[-1]["max_error"] <= 60
    assert all(lv["max_error"] > 60 for lv in refined[:-1])


def test_georeferenced_with_nodata(tmp_path):
    z = hill(30, 40).astype("float32")
    z[5:12, 8:15] = -9999
    tif = write_tif(tmp_path / "geo.tif", z, transform=from_origin(500000, 5000300, 10, 10),
                    crs="EPSG:32633", nodata=-9999)
    rep = tmp_path / "r.json"
    r = run_cli(*["mesh", tif, "--max-error", "0.5", "-o", tmp_path / "m.ply", "--report", rep,
             "--check", "-q"])
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    assert "32633" in report["output_crs"] or "UTM zone 33N" in report["output_crs"]
    assert report["max_error"] <= 0.5
    ply = trimesh.load(tmp_path / "m.ply", process=False)
    v = np.asarray(ply.vertices)
    # pixel centres: x = 500000 + 10*(col + 0.5)
    col = (v[:, 0] - 500000) / 10 - 0.5
    row = (5000300 - v[:, 1]) / 10 - 0.5
    assert np.allclose(col, np.round(col)) and np.allclose(row, np.round(row))
    field = read(str(tif))
    gm = GridMesh(np.stack([np.round(row).astype(int), np.round(col).astype(int)], 1),
                  np.asarray(ply.faces))
    assert_mesh_ok(gm, field, max_error=0.5)


def test_batch_out_dir_formats_and_one_failure(tmp_path):
    a = write_pgm(tmp_path / "a.pgm", hill(seed=1))
    b = write_pgm(tmp_path / "b.pgm", hill(seed=2))
    bad = tmp_path / "c.pgm"
    bad.write_text("P2\n3 3\n")
    out = tmp_path / "out"
    r = run_cli(*["mesh", a, b, bad, "--out-dir", out, "--format", "glb,obj", "--max-error", "1",
             "--report", out / "{stem}.json"])
    assert r.exit_code == 1
    for stem in ("a", "b"):
        assert (out / f"{stem}.glb").exists() and (out / f"{stem}.obj").exists()
        assert json.loads((out / f"{stem}.json").read_text())["max_error"] <= 1
    assert not (out / "c.glb").exists()
    assert "c.pgm" in r.output and "2 of 3 inputs meshed" in r.output
    # the table names each input in full, however long its path
    rows = {ln.split()[0]: ln for ln in r.output.splitlines() if ln.startswith(str(tmp_path))}
    assert set(rows) == {str(a), str(b), str(bad)}
    assert rows[str(bad)].endswith("failed (exit 3)") and rows[str(a)].endswith("ok")


@pytest.mark.parametrize("args,needle", [
    (["--max-error", "-1"], "--max-error"),
    (["--alpha", "2"], "--alpha"),
    (["--levels", "0"], "--levels"),
    (["--wavelet", "nope"], "--wavelet"),
    (["--bogus"], "--bogus"),
    (["--crs", "EPSG:not-a-code"], "--crs"),
])
def test_bad_option_values_are_usage_errors(pgm, tmp_path, args, needle):
    r = CliRunner().invoke(main, ["mesh", str(pgm), "-o", str(tmp_path / "m.glb")] + args)
    assert r.exit_code == 2
    assert needle in r.output


def test_usage_rules_for_outputs(tmp_path, pgm):
    other = write_pgm(tmp_path / "other.pgm", hill(seed=3))
    sub = tmp_path / "x"
    sub.mkdir()
    same_stem = write_pgm(sub / "hill.pgm", hill(seed=4))
    cases = [
        ["mesh", pgm],  # no output
        ["mesh", pgm, other, "-o", tmp_path / "m.glb"],  # -o with several inputs
        ["mesh", pgm, same_stem, "--out-dir", tmp_path / "o"],  # same stem
        ["mesh", pgm, other, "--out-dir", tmp_path / "o", "--report", tmp_path / "r.json"],
        ["mesh", pgm, "-o", tmp_path / "m.xyz"],  # unknown format
        ["mesh", pgm, "-o", tmp_path / "m.glb", "--emit-levels", tmp_path / "l.glb"],
    ]
    for args in cases:
        r = CliRunner().invoke(main, [str(a) for a in args])
        assert r.exit_code == 2, (args, r.output)


def test_bad_input_exits_3_and_keeps_existing_output(tmp_path):
    out = tmp_path / "m.glb"
    out.write_bytes(b"old contents")
    bad = tmp_path / "bad.pgm"
    bad.write_text("P2\n4 4\n255\n1 2 3\n")
    r = CliRunner().invoke(main, ["mesh", str(bad), "-o", str(out)])
    assert r.exit_code == 3
    assert "bad.pgm" in r.output and "Traceback" not in r.output
    assert out.read_bytes() == b"old contents"
    r = CliRunner().invoke(main, ["mesh", str(tmp_path / "missing.tif"), "-o", str(out)])
    assert r.exit_code == 3 and "missing.tif" in r.output


def test_unwritable_output_exits_4(pgm, tmp_path):
    r = CliRunner().invoke(main, ["mesh", str(pgm), "-o", str(tmp_path / "no" / "such" / "m.glb")])
    assert r.exit_code == 4
    assert "m.glb" in r.output


def test_check_and_triangle_cap_exit_1(pgm, tmp_path):
    out = tmp_path / "m.glb"
    r = CliRunner().invoke(main, ["mesh", str(pgm), "--max-error", "0.01", "--max-triangles", "50",
                                  "-o", str(out)])
    assert r.exit_code == 1
    assert out.exists()  # the capped mesh is still written
    assert "max-triangles" in r.output


def test_internal_error_exits_5(pgm, tmp_path, monkeypatch):
    import heightmesh.pipeline as pipeline

    def boom(*a, **k):
        raise ZeroDivisionError("synthetic bug")

    monkeypatch.setattr(pipeline, "mesh", boom)
    r = CliRunner().invoke(main, ["mesh", str(pgm), "-o", str(tmp_path / "m.glb")])
    assert r.exit_code == 5
    assert "internal error" in r.output and "Traceback" not in r.output


def _interrupt_while_boxing(*a, **k):
    # what a signal handled while numba hands a kernel's array back leaves behind
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as ki:
        raise SystemError("<function _phase_setup> returned a result with an exception set") from ki


@pytest.mark.parametrize("batch", [False, True])
def test_an_interrupt_inside_a_kernel_result_exits_130(pgm, tmp_path, monkeypatch, batch):
    import heightmesh.pipeline as pipeline

    monkeypatch.setattr(pipeline, "mesh", _interrupt_while_boxing)
    if batch:
        other = tmp_path / "other.pgm"
        other.write_bytes(pgm.read_bytes())
        # one after another in this process (workers are other processes)
        args = ["mesh", str(pgm), str(other), "--out-dir", str(tmp_path / "out"), "--format",
                "glb", "--workers", "1"]
    else:
        args = ["mesh", str(pgm), "-o", str(tmp_path / "m.glb")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 130, r.output
    assert "interrupted" in r.output and "internal error" not in r.output
    assert not (tmp_path / "m.glb").exists()
    assert not list(tmp_path.glob("out/*.glb"))


def test_tiles_interrupted_inside_a_kernel_result_exits_130_and_sweeps(pgm, tmp_path,
                                                                      monkeypatch):
    import contextlib

    import heightmesh.distributed as distributed
    import heightmesh.tiled as tiled

    out = tmp_path / "tiles"

    def run_tiles(*a, **k):
        out.mkdir()
        (out / ".0_0.glb.1234.tmp").write_bytes(b"half a tile")  # a killed writer's
        _interrupt_while_boxing()

    monkeypatch.setattr(distributed, "engine", lambda *a, **k: contextlib.nullcontext(None))
    monkeypatch.setattr(tiled, "run_tiles", run_tiles)
    r = CliRunner().invoke(main, ["tiles", str(pgm), "--max-error", "1", "--out-dir", str(out)])
    assert r.exit_code == 130, r.output
    assert "interrupted" in r.output and "internal error" not in r.output
    assert list(out.iterdir()) == []


def test_interrupted_looks_through_the_cause_chain():
    from heightmesh.errors import interrupted

    try:
        _interrupt_while_boxing()
    except SystemError as err:
        assert interrupted(err)
    assert not interrupted(SystemError("a bug"))
    loop = ValueError("x")
    loop.__context__ = RuntimeError("y")
    loop.__context__.__context__ = loop  # a cycle ends the walk
    assert not interrupted(loop)


@pytest.mark.slow
def test_sigterm_exits_130_and_leaves_nothing(tmp_path):
    # large enough that the run is still going when the signal comes (1.5 s in)
    big = write_pgm(tmp_path / "big.pgm", hill(800, 800))
    out = tmp_path / "out.glb"
    code = (
        "import os, signal, threading, sys\n"
        "from heightmesh.cli import main\n"
        "threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGTERM)).start()\n"
        f"sys.argv = ['heightmesh', 'mesh', {str(big)!r}, '--max-error', '0.0', '--delta-d', '0',"
        f" '-o', {str(out)!r}]\n"
        "main()\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 130, p.stderr
    assert not out.exists()
    assert [f.name for f in tmp_path.iterdir()] == ["big.pgm"]


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_a_signal_while_the_kernels_compile_exits_130(tmp_path, signame):
    # an empty kernel cache, and the signal sent from inside the hook LLVM calls back when
    # it has compiled a module: an interrupt raised there used to be printed and dropped
    # ("Exception ignored on calling ctypes callback function"), and the run went on to
    # the end (exit 0) or failed with "no compiled object" (exit 5)
    big = write_pgm(tmp_path / "big.pgm", hill(60, 60))
    out = tmp_path / "out.glb"
    cache = tmp_path / "cache"
    cache.mkdir()
    code = (
        "import os, signal, sys\n"
        "import numba.core.codegen as cg\n"
        "from heightmesh.cli import main\n"
        "hook = cg.CPUCodeLibrary._object_compiled_hook.__func__\n"
        "sent = []\n"
        "def signalling(cls, ll_module, buf):\n"
        "    if not sent:\n"
        f"        sent.append(1); os.kill(os.getpid(), signal.{signame})\n"
        "    return hook(cls, ll_module, buf)\n"
        "cg.CPUCodeLibrary._object_compiled_hook = classmethod(signalling)\n"
        f"sys.argv = ['heightmesh', 'mesh', {str(big)!r}, '--max-error', '0.5',"
        f" '-o', {str(out)!r}]\n"
        "main()\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, NUMBA_CACHE_DIR=str(cache)))
    assert p.returncode == 130, p.stderr
    assert "compiling kernels" in p.stderr and "Exception ignored" not in p.stderr
    assert not out.exists()


def test_a_signal_in_an_llvm_callback_is_sent_again(monkeypatch):
    import signal
    import time
    import types

    cli = sys.modules["heightmesh.cli.main"]

    def frame(name, back=None):
        return types.SimpleNamespace(f_globals={"__name__": name}, f_back=back)

    numba_frame = frame("numba.core.codegen")
    callback = frame("llvmlite.binding.executionengine", back=numba_frame)
    assert cli._in_llvm_callback(callback)
    assert cli._in_llvm_callback(frame("numba.core.caching", back=callback))
    assert not cli._in_llvm_callback(numba_frame)
    assert not cli._in_llvm_callback(None)
    sent = []
    monkeypatch.setattr(cli.os, "kill", lambda pid, sig: sent.append((pid, sig)))
    monkeypatch.setattr(cli, "RESEND_SECONDS", 0.0)
    cli._on_signal(signal.SIGTERM, callback)  # no exception: it would be dropped there
    for _ in range(200):
        if sent:
            break
        time.sleep(0.01)
    assert sent == [(os.getpid(), signal.SIGTERM)]
    with pytest.raises(KeyboardInterrupt):
        cli._on_signal(signal.SIGTERM, numba_frame)
    # one still to be sent when a run ends is cancelled (the restored handler would kill)
    sent.clear()
    monkeypatch.setattr(cli, "RESEND_SECONDS", 0.3)
    cli._on_signal(signal.SIGTERM, callback)
    pending = list(cli._resends)
    assert len(pending) == 1
    assert CliRunner().invoke(main, ["--version"]).exit_code == 0
    assert cli._resends == [] and pending[0].finished.is_set()
    time.sleep(0.5)
    assert sent == []


def test_emit_levels_writes_each_refined_level(pgm, tmp_path):
    rep = tmp_path / "r.json"
    r = run_cli(*["mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.glb", "--emit-levels",
             tmp_path / "lvl_{level}.ply", "--report", rep, "-q"])
    assert r.exit_code == 0
    report = json.loads(rep.read_text())
    for lv in report["levels"]:
        if lv["stage"] == "refine":
            p = tmp_path / f"lvl_{lv['level']}.ply"
            assert p.exists()
            assert len(trimesh.load(p, process=False).faces) == lv["triangles"]


def test_info_json(pgm):
    r = run_cli(*["info", pgm, "--json"])
    assert r.exit_code == 0
    info = json.loads(r.output)
    for k in ("shape", "dtype", "crs", "transform", "nodata", "min", "max", "valid_samples",
              "suggested"):
        assert k in info
    assert set(info["suggested"]) >= {"levels", "delta_d", "tau"}
    assert info["shape"] == [40, 56]


def test_denoise_reports_original_errors(tmp_path):
    rng = np.random.default_rng(0)
    z = hill(48, 48) + rng.normal(0, 2.0, (48, 48))
    tif = write_tif(tmp_path / "noisy.tif", z)
    rep = tmp_path / "r.json"
    assert run_cli(*["mesh", tif, "--denoise", "--max-error", "0.5", "-o", tmp_path / "m.ply",
                "--report", rep, "-q"]).exit_code == 0
    report = json.loads(rep.read_text())
    assert report["max_error"] <= 0.5
    assert report["original_max_error"] > report["max_error"]
    assert report["original_rms_error"] > 0


@pytest.mark.parametrize("args, says", [
    (["--report", "{out}"], "-o and --report name the same file"),
    (["-o", "{out}"], "-o and -o name the same file"),
    (["--report-png", "{out}"], "-o and --report-png name the same file"),
    (["--emit-levels", "L{{level}}.stl"], "--emit-levels"),
    (["--crs", "EPSG:4326"], "not a projected CRS"),
])
def test_option_conflicts_are_usage_errors_before_any_work(pgm, tmp_path, args, says):
    out = tmp_path / "m.glb"
    extra = [a.format(out=out) for a in args]
    r = CliRunner().invoke(main, ["mesh", str(pgm), "-o", str(out)] + extra)
    assert r.exit_code == 2, r.output
    assert says in r.output
    assert not out.exists()


@pytest.mark.parametrize("args, says", [
    (["--levels", "20"], "--levels 20 is too many"),
    (["--crs", "EPSG:32633"], "--crs needs a georeferenced raster"),
    (["--band", "3"], "--band 3 requested"),
])
def test_option_values_this_raster_cannot_take_exit_2(pgm, tmp_path, args, says):
    out = tmp_path / "m.glb"
    r = CliRunner().invoke(main, ["mesh", str(pgm), "-o", str(out)] + args)
    assert r.exit_code == 2, r.output
    assert says in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_target_error_not_met_is_a_warning(tmp_path):
    z = hill(40, 56)
    z[:, 28:] += 300.0  # a cliff the level loop cannot resolve to 0.01
    src = write_pgm(tmp_path / "cliff.pgm", z)
    rep = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["mesh", str(src), "--target-error", "0.01", "-o",
                                  str(tmp_path / "m.ply"), "--report", str(rep)])
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    assert report["max_error"] > 0.01  # the paper's criterion stops at the finest level
    assert any("--target-error 0.01 not met" in w for w in report["warnings"])
    assert "not met" in r.output
    met = CliRunner().invoke(main, ["mesh", str(src), "--target-error", "1e6", "-o",
                                    str(tmp_path / "m.ply"), "--report", str(rep)])
    assert met.exit_code == 0
    assert not any("not met" in w for w in json.loads(rep.read_text())["warnings"])


def test_report_png_to_stdout_is_refused(pgm, tmp_path):
    out = tmp_path / "m.glb"
    r = CliRunner().invoke(main, ["mesh", str(pgm), "-o", str(out), "--report-png", "-"])
    assert r.exit_code == 2 and "PNG does not go to stdout" in r.output
    assert not out.exists() and not (Path.cwd() / "-").exists()


def test_every_command_help_lists_the_exit_codes():
    for cmd in (["mesh"], ["info"], ["eval"], ["regress"]):
        r = CliRunner().invoke(main, cmd + ["--help"])
        assert r.exit_code == 0
        assert "Exit codes" in r.output or "exit codes" in r.output.lower(), cmd


@pytest.mark.parametrize("text, why", [
    ("P2 5 1 255\n1 2 3 4 5\n", "too small to mesh: 1×5"),
    ("P2 1 1 255\n7\n", "too small to mesh: 1×1"),
])
def test_info_describes_a_raster_that_cannot_be_meshed(tmp_path, text, why):
    p = tmp_path / "thin.pgm"
    p.write_text(text)
    r = run_cli(*["info", p, "--json"])
    # described on stdout, and exit 3 (not a valid height field) with the reason on stderr
    assert r.exit_code == 3, r.output
    assert why in r.stderr
    info = json.loads(r.stdout)
    assert info["suggested"] is None
    assert any(why in w for w in info["warnings"])
    # mesh still refuses it, as an input error
    m = CliRunner().invoke(main, ["mesh", str(p), "-o", str(tmp_path / "m.ply")])
    assert m.exit_code == 3 and why in m.output


def test_info_on_a_raster_with_no_valid_cell(tmp_path):
    z = np.full((4, 5), np.nan, np.float32)
    z[0, 0] = 3.0
    p = write_tif(tmp_path / "sparse.tif", z, nodata=None)
    r = run_cli(*["info", p, "--json"])
    assert r.exit_code == 3, r.output
    info = json.loads(r.stdout)
    assert info["valid_samples"] == 1 and info["min"] == 3.0 and info["suggested"] is None
    assert any("no valid cell" in w for w in info["warnings"])


def test_gltf_output_through_the_cli_and_eval(pgm, tmp_path):
    out = tmp_path / "d"
    r = run_cli(*["mesh", pgm, "--out-dir", out, "--format", "gltf,glb", "--max-error", "0.5", "-q"])
    assert r.exit_code == 0, r.output
    gltf_path, glb_path = out / "hill.gltf", out / "hill.glb"
    assert gltf_path.read_bytes().startswith(b"{")
    figures = []
    for p in (gltf_path, glb_path):
        e = run_cli(*["eval", pgm, p, "--max-error", "0.5", "--json"])
        assert e.exit_code == 0, e.output
        figures.append(json.loads(e.stdout))
    for k in ("max_error", "rms_error", "triangles", "vertices", "coverage"):
        assert figures[0][k] == figures[1][k], k
    assert figures[0]["vertices_on_samples"] is True and figures[0]["coverage"] == 1.0


@pytest.mark.parametrize("others, pattern", [
    (["-o", "{d}/g0.glb"], "{d}/g{{level}}.glb"),
    (["--report-png", "{d}/rep1.glb"], "{d}/rep{{level}}.glb"),
    (["--report", "{d}/L3.json"], "{d}/L{{level}}.json"),
])
def test_a_level_pattern_that_can_hit_another_output_is_refused(pgm, tmp_path, others, pattern):
    d = tmp_path
    pattern = pattern.format(d=d)
    if pattern.endswith(".json"):
        pattern = pattern[:-5] + ".ply"  # a mesh suffix, and it still cannot hit L3.json
        expect = 0
    else:
        expect = 2
    args = ["mesh", str(pgm), "--max-error", "1", "-o", str(d / "m.glb"), "--emit-levels", pattern]
    args += [a.format(d=d) for a in others]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == expect, r.output
    if expect == 2:
        assert "can write the file" in r.output and not (d / "m.glb").exists()


def test_capped_run_prints_its_other_warnings(tmp_path):
    z = hill(40, 56)
    z[10:20, 10:20] = np.nan  # a hole: the domain cannot go down to 2 triangles
    src = write_tif(tmp_path / "holes.tif", z.astype("float32"), nodata=None)
    r = CliRunner().invoke(main, ["mesh", str(src), "--max-error", "0.5", "--max-triangles", "2",
                                  "-o", str(tmp_path / "m.ply")])
    assert r.exit_code == 1
    assert "is the fewest this domain allows" in r.output
    assert "above --max-error" in r.output


@pytest.mark.slow
def test_report_png_without_the_picture_extra(tmp_path, pgm):
    """matplotlib is the `picture` extra: without it --report-png is a usage error found
    before any work, naming the extra; everything else runs."""
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from heightmesh.cli import main\n"
            "main(sys.argv[1:], prog_name='heightmesh')\n")

    def heightmesh(*args):
        return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                              text=True, timeout=300)

    p = heightmesh("mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.ply", "--report-png",
                   tmp_path / "m.png")
    assert p.returncode == 2, p.stderr
    assert "heightmesh[picture]" in p.stderr and not (tmp_path / "m.ply").exists()
    p = heightmesh("mesh", pgm, "--max-error", "1", "-o", tmp_path / "m.ply")
    assert p.returncode == 0, p.stderr
    out = json.loads(run_cli("eval", pgm, tmp_path / "m.ply", "--max-error", "1", "--json",
                             code=0).stdout)
    assert out["coverage"] == 1.0 and out["degenerate_triangles"] == out["nonmanifold_edges"] == 0
