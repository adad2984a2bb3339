"""Tiled runs as a user runs them, in real processes: a `dask scheduler` and `dask worker`s
started separately on 127.0.0.1 and reached with --scheduler, a worker killed during a
run, Ctrl-C during a run, and --resume after it."""
from __future__ import annotations

import hashlib
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from helpers import write_tif
from test_tiles import terrain

HM = [sys.executable, "-m", "heightmesh"]
DASK = str(Path(sys.executable).parent / "dask")
ARGS = ["--max-error", "0.5", "--tile-size", "64", "--format", "glb"]
WAIT = 240  # seconds any one process may take here before the test gives up on it


@pytest.fixture(scope="module")
def raster(tmp_path_factory):
    """700 × 700 in tiles of 64: 121 tiles, a run of several seconds on two workers."""
    p = tmp_path_factory.mktemp("cluster") / "dem.tif"
    return write_tif(p, terrain(700, 700, seed=3).astype(np.float32))


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(cond, what, timeout=WAIT):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.05)


def _tile_files(d: Path):
    return sorted(p for p in d.rglob("*.glb"))


def _digest(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in _tile_files(d)}


def _strip(man):
    m = dict(man)
    m.pop("seconds")
    m["tiles"] = [{k: v for k, v in e.items() if k != "seconds"} for e in m["tiles"]]
    return m


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two workers (no nanny, one thread each) as separate processes."""
    port = _port()
    addr = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=open(logs / "s.log", "w"),
                              stderr=subprocess.STDOUT)]
    try:
        for k in range(2):
            procs.append(subprocess.Popen(
                [DASK, "worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--host", "127.0.0.1", "--name", f"w{k}", "--local-directory",
                 str(tmp_path / f"w{k}")],
                stdout=open(logs / f"w{k}.log", "w"), stderr=subprocess.STDOUT))

        _wait_for(lambda: _workers(addr) == 2, "two workers to join")
        yield addr, procs
    finally:
        _stop(procs)


def _workers(addr) -> int:
    from distributed import Client

    try:
        with Client(addr, timeout="2s") as c:
            return len(c.scheduler_info()["workers"])
    except Exception:
        return 0


def test_external_cluster_survives_a_killed_worker(raster, tmp_path, cluster):
    addr, procs = cluster
    out = tmp_path / "ext"
    run = subprocess.Popen(HM + ["tiles", str(raster), *ARGS, "--out-dir", str(out),
                                 "--scheduler", addr], stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: len(_tile_files(out)) >= 3 or run.poll() is not None,
                  "the first tiles")
        assert run.poll() is None, "the run ended before a worker could be killed"
        procs[1].send_signal(signal.SIGKILL)  # worker w0 dies mid-run
        err = run.communicate(timeout=WAIT)[1]
    finally:
        _stop([run])
    assert run.returncode == 0, err
    man = json.loads((out / "manifest.json").read_text())
    assert len(man["tiles"]) == 121 and man["max_error"] <= 0.5
    assert not list(out.rglob("*.tmp"))
    # the same bytes as a local cluster of one worker makes (any scheduler, any order)
    local = tmp_path / "local"
    r = subprocess.run(HM + ["tiles", str(raster), *ARGS, "--out-dir", str(local),
                             "--workers", "1", "-q"], capture_output=True, text=True,
                       timeout=WAIT)
    assert r.returncode == 0, r.stderr
    assert _digest(out) == _digest(local)
    assert _strip(json.loads((local / "manifest.json").read_text())) == _strip(man)


def test_ctrl_c_cancels_closes_the_cluster_and_resume_finishes(raster, tmp_path):
    out = tmp_path / "t"
    run = subprocess.Popen(HM + ["tiles", str(raster), *ARGS, "--out-dir", str(out),
                                 "--workers", "2"], stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: len(_tile_files(out)) >= 3 or run.poll() is not None,
                  "the first tiles")
        assert run.poll() is None, "the run ended before Ctrl-C"
        children = psutil.Process(run.pid).children(recursive=True)
        assert len(children) >= 2  # the two worker processes (at least)
        run.send_signal(signal.SIGINT)
        err = run.communicate(timeout=WAIT)[1]
    finally:
        _stop([run])
    assert run.returncode == 130, err
    assert "interrupted" in err
    assert not (out / "manifest.json").exists()  # nothing mistakes it for a finished run
    assert not list(out.rglob("*.tmp"))
    for c in children:  # the cluster is closed: no worker left running
        try:
            c.wait(timeout=30)
        except psutil.TimeoutExpired:
            pytest.fail(f"worker process {c.pid} still running after Ctrl-C")
        except psutil.NoSuchProcess:
            pass
    written = _digest(out)
    assert 0 < len(written) < 121
    # --resume keeps what the killed run wrote and makes the rest
    r = subprocess.run(HM + ["tiles", str(raster), *ARGS, "--out-dir", str(out), "--workers",
                             "2", "--resume"], capture_output=True, text=True, timeout=WAIT)
    assert r.returncode == 0, r.stderr
    kept = int(r.stderr.split(" tiles (")[1].split(" kept")[0])
    assert kept == len(written)  # every file there is whole (atomic writes)
    man = json.loads((out / "manifest.json").read_text())
    assert len(man["tiles"]) == 121
    after = _digest(out)
    assert all(after[k] == v for k, v in written.items())
    # and it is what one uninterrupted run makes
    fresh = tmp_path / "fresh"
    r = subprocess.run(HM + ["tiles", str(raster), *ARGS, "--out-dir", str(fresh), "--workers",
                             "2", "-q"], capture_output=True, text=True, timeout=WAIT)
    assert r.returncode == 0, r.stderr
    assert _digest(fresh) == after
    assert _strip(json.loads((fresh / "manifest.json").read_text())) == _strip(man)


def test_ctrl_c_during_a_tileset_run_leaves_no_tileset_and_resume_finishes(raster, tmp_path):
    """--tileset under the same rules: Ctrl-C leaves no tileset.json and no manifest (and no
    temporary file), --resume keeps every file already written and ends with the bytes of
    one uninterrupted run."""
    out = tmp_path / "ts"
    args = [*ARGS, "--tileset"]
    run = subprocess.Popen(HM + ["tiles", str(raster), *args, "--out-dir", str(out),
                                 "--workers", "2"], stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: len(list((out / "tileset").rglob("*.glb"))) >= 3
                  if (out / "tileset").is_dir() else run.poll() is not None,
                  "the first content files")
        assert run.poll() is None, "the run ended before Ctrl-C"
        run.send_signal(signal.SIGINT)
        err = run.communicate(timeout=WAIT)[1]
    finally:
        _stop([run])
    assert run.returncode == 130, err
    assert not (out / "manifest.json").exists() and not (out / "tileset.json").exists()
    assert not list(out.rglob("*.tmp"))
    written = _digest(out)
    assert any(k.startswith("tileset/") for k in written)
    r = subprocess.run(HM + ["tiles", str(raster), *args, "--out-dir", str(out), "--workers",
                             "2", "--resume"], capture_output=True, text=True, timeout=WAIT)
    assert r.returncode == 0, r.stderr
    after = _digest(out)
    assert all(after[k] == v for k, v in written.items())
    fresh = tmp_path / "fresh"
    r = subprocess.run(HM + ["tiles", str(raster), *args, "--out-dir", str(fresh), "--workers",
                             "2", "-q"], capture_output=True, text=True, timeout=WAIT)
    assert r.returncode == 0, r.stderr
    assert _digest(fresh) == after
    assert (fresh / "tileset.json").read_bytes() == (out / "tileset.json").read_bytes()
    assert _strip(json.loads((fresh / "manifest.json").read_text())) == \
        _strip(json.loads((out / "manifest.json").read_text()))


def test_a_tileset_on_an_external_cluster_is_the_local_one(raster, tmp_path, cluster):
    """tiles --tileset reached through --scheduler (the pyramid's task graph passes
    futures between tasks): every content file, tileset.json and the manifest are the
    bytes a local cluster of one worker writes."""
    addr, _ = cluster
    args = [*ARGS, "--tileset"]
    ext, local = tmp_path / "ext", tmp_path / "local"
    r = subprocess.run(HM + ["tiles", str(raster), *args, "--out-dir", str(ext),
                             "--scheduler", addr, "-q"], capture_output=True, text=True,
                       timeout=WAIT)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(HM + ["tiles", str(raster), *args, "--out-dir", str(local),
                             "--workers", "1", "-q"], capture_output=True, text=True,
                       timeout=WAIT)
    assert r.returncode == 0, r.stderr
    got = _digest(ext)
    assert any(k.startswith("tileset/") for k in got) and got == _digest(local)
    ts = json.loads((ext / "tileset.json").read_text())
    assert ts["asset"]["version"] == "1.1"
    assert (ext / "tileset.json").read_bytes() == (local / "tileset.json").read_bytes()
    assert _strip(json.loads((ext / "manifest.json").read_text())) == \
        _strip(json.loads((local / "manifest.json").read_text()))
    assert not list(ext.rglob("*.tmp"))


def test_a_cluster_already_on_the_dashboard_port_draws_no_warning(tmp_path):
    """Another Dask cluster (a notebook's) on :8787: our local cluster serves no dashboard
    and its scheduler's HTTP server takes a free port, so `-q` stays quiet."""
    tif = write_tif(tmp_path / "small.tif", terrain(130, 130, seed=5).astype(np.float32))
    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        pass  # already held by some other cluster: the same situation
    try:
        r = subprocess.run(HM + ["tiles", str(tif), "--max-error", "1", "--tile-size", "64",
                                 "--out-dir", str(tmp_path / "t"), "--workers", "1", "-q"],
                           capture_output=True, text=True, timeout=WAIT)
    finally:
        holder.close()
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert json.loads((tmp_path / "t" / "manifest.json").read_text())["max_error"] <= 1
