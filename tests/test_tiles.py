"""Tiled meshing (``mesh --tile-size``, ``tiles``, ``eval DEM DIR/manifest.json``): the
border rule, crack-free welds, exact global figures, determinism, the Dask engine."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from heightmesh import tiling
from heightmesh.distributed import Engine
from heightmesh.evaluation import _edge_interp, sample_errors
from heightmesh.pipeline import MeshOptions, _offset, _shifted
from heightmesh.readers import read
from heightmesh.tiled import tile_jobs, prepare, tile_task
from helpers import assert_mesh_ok, run_cli, write_tif


def terrain(rows, cols, seed=0, amp=40.0):
    """A rough smooth-plus-noise field (meshes of a few thousand triangles)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:rows, 0:cols] / 97.0
    z = amp * (np.sin(1.3 * x + 0.4) * np.cos(0.9 * y) + 0.5 * np.sin(3.1 * x * y + 1.0))
    z += np.cumsum(rng.normal(0, 0.3, size=(rows, cols)), axis=1) * 0.2
    return z + 500.0


@pytest.fixture(scope="module")
def holes_tif(tmp_path_factory):
    """600 × 700, nodata holes across tile borders (tile 128): one spanning two borders,
    one ending just past a border, one a single cell wide on a border line."""
    z = terrain(600, 700, seed=1)
    z[200:260, 100:300] = -9999.0  # across the row-256 border and the col-128/256 borders
    z[380:400, 250:262] = -9999.0  # ends two samples past the col-256 border
    z[128, 500:520] = -9999.0      # a run of nodata on the border row 128 itself
    z[0:5, 0:5] = -9999.0          # a corner of the raster
    p = tmp_path_factory.mktemp("tiles") / "holes.tif"
    return write_tif(p, z.astype(np.float32), nodata=-9999.0)


def _mesh_tiles(path, size, bound, **kw):
    eng = Engine()
    opts = MeshOptions(max_error=bound, **kw)
    prep = prepare(str(path), size, opts, {}, None, eng, True)
    results = [tile_task(j) for j in tile_jobs(prep, run_check=True)]
    return prep, results


# --------------------------------------------------------------------------- the border rule

@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 60), seed=st.integers(0, 10_000), bound=st.floats(0.0, 3.0),
       holes=st.integers(0, 3))
def test_border_choice_keeps_every_border_sample_within_the_bound(n, seed, bound, holes):
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(0, 1, n))
    a = np.ones(n - 1, bool)
    b = np.ones(n - 1, bool)
    for _ in range(holes):
        i = int(rng.integers(0, n - 1))
        (a if rng.random() < 0.5 else b)[i:i + int(rng.integers(1, 4))] = False
    k = tiling.border_choice(z, a, b, bound)
    assert np.all(np.diff(k) > 0)
    # the sides swapped give the same vertices (both neighbours choose alike)
    assert np.array_equal(k, tiling.border_choice(z, b, a, bound))
    status = a.astype(int) + 2 * b.astype(int)
    for i in range(n - 1):
        # where either side's coverage of the line starts or stops there is a vertex
        if status[i] and (i == 0 or status[i - 1] != status[i]):
            assert i in k
        if status[i] and (i == n - 2 or status[i + 1] != status[i]):
            assert i + 1 in k
    # between two consecutive vertices on covered segments, every sample holds the
    # bound with the evaluator's own edge interpolation
    for p, q in zip(k[:-1], k[1:]):
        if status[p:q].all():
            for s in range(p + 1, q):
                assert abs(_edge_interp(z[p], z[q], 0, p, 0, q, 0, s) - z[s]) <= bound


def test_border_choice_of_a_straight_border_is_its_ends():
    z = 3.0 * np.arange(33)  # exactly linear in floats
    k = tiling.border_choice(z, np.ones(32, bool), np.ones(32, bool), 1e-9)
    assert k.tolist() == [0, 32]


def test_plan_windows_share_borders_and_owned_windows_cover_once():
    plan = tiling.TilePlan((600, 700), 128)
    assert plan.grid == (5, 6)
    assert plan.window(0, 0) == (0, 0, 129, 129)
    assert plan.window(4, 5) == (512, 640, 88, 60)  # sizes not a multiple of the tile
    count = np.zeros((600, 700), int)
    for t in plan.tiles():
        r0, c0, nr, nc = plan.owned(*t)
        count[r0:r0 + nr, c0:c0 + nc] += 1
    assert (count == 1).all()


# --------------------------------------------------------------------------- welded meshes

def test_tiles_weld_crack_free_with_nodata_across_borders(holes_tif):
    field = read(str(holes_tif))
    prep, results = _mesh_tiles(holes_tif, 128, 2.0)
    assert all(not r["faults"] for r in results), [r["faults"][:2] for r in results]
    gm, heights = tiling.weld(results, field.shape)
    # bound at every sample, manifold, domain covered exactly (the full checker)
    assert_mesh_ok(gm, field, max_error=2.0)
    # boundary edges only on the raster's edge or beside nodata
    f = gm.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * len(gm.vertices) + np.maximum(e[:, 0], e[:, 1])
    u, cnt = np.unique(key, return_counts=True)
    cells = field.valid_cells()
    R, C = field.shape
    for k in u[cnt == 1]:
        (r1, c1), (r2, c2) = gm.vertices[k // len(gm.vertices)], gm.vertices[k % len(gm.vertices)]
        on_edge = (r1 == r2 and r1 in (0, R - 1)) or (c1 == c2 and c1 in (0, C - 1))
        if on_edge:
            continue
        # an inner boundary edge has an invalid cell on one side
        if r1 == r2:
            lo = min(c1, c2)
            beside = [cells[r1 - 1, lo], cells[r1, lo]]
        elif c1 == c2:
            lo = min(r1, r2)
            beside = [cells[lo, c1 - 1], cells[lo, c1]]
        else:
            beside = [False]  # a diagonal boundary edge borders a nodata sample
            rr, cc = sorted((r1, r2)), sorted((c1, c2))
            assert not field.valid[rr[0]:rr[1] + 1, cc[0]:cc[1] + 1].all()
            continue
        assert not all(beside), ((r1, c1), (r2, c2))
    assert not tiling.weld_faults(gm, prep.plan, lambda kind, i: (np.zeros(0, bool),) * 2)
    # the heights written are the samples'
    assert np.array_equal(heights, field.z[gm.vertices[:, 0], gm.vertices[:, 1]])


def test_border_vertices_are_the_same_on_both_sides(holes_tif):
    """On every shared border, the two tiles have the same vertices wherever both have
    cells beside the sample; a vertex one tile has alone is a sample the other's cells do
    not touch."""
    field = read(str(holes_tif))
    prep, results = _mesh_tiles(holes_tif, 128, 2.0)
    by = {tuple(r["index"]): r for r in results}
    plan = prep.plan
    cells = field.valid_cells()

    def touched(ty, tx):
        r0, c0, nr, nc = plan.window(ty, tx)
        c = cells[r0:r0 + nr - 1, c0:c0 + nc - 1]
        t = np.zeros(field.shape, bool)
        t[r0:r0 + nr - 1, c0:c0 + nc - 1] |= c
        t[r0 + 1:r0 + nr, c0:c0 + nc - 1] |= c
        t[r0:r0 + nr - 1, c0 + 1:c0 + nc] |= c
        t[r0 + 1:r0 + nr, c0 + 1:c0 + nc] |= c
        return t

    checked = shared = 0
    for (ty, tx), r in by.items():
        r0, c0, nr, nc = plan.window(ty, tx)
        for other, axis, line in (((ty + 1, tx), 0, r0 + nr - 1), ((ty, tx + 1), 1, c0 + nc - 1)):
            if other not in by:
                continue
            mine = {tuple(p) for p in r["mesh"][0].tolist() if p[axis] == line}
            theirs = {tuple(p) for p in by[other]["mesh"][0].tolist() if p[axis] == line}
            ta, tb = touched(ty, tx), touched(*other)
            assert all(not tb[p] for p in mine - theirs)
            assert all(not ta[p] for p in theirs - mine)
            shared += len(mine & theirs)
            checked += 1
    assert shared > 100
    assert checked == (plan.grid[0] - 1) * plan.grid[1] + plan.grid[0] * (plan.grid[1] - 1)


def test_global_figures_are_the_welded_mesh_evaluated(holes_tif):
    field = read(str(holes_tif))
    prep, results = _mesh_tiles(holes_tif, 128, 2.0)
    gm, _ = tiling.weld(results, field.shape)
    s = tiling.combine_stats([r["stats"] for r in results], prep.plan)
    ev = sample_errors(gm, _shifted(field, -_offset(field))).summary()
    for k in ("max_error", "worst", "meshed_samples", "unmeshed_samples", "nodata_covered",
              "coverage"):
        assert s[k] == ev[k], k
    assert s["rms_error"] == pytest.approx(ev["rms_error"], rel=1e-12)
    assert s["mean_error"] == pytest.approx(ev["mean_error"], rel=1e-12)
    assert prep.stats["valid_samples"] == field.valid_samples
    assert prep.stats["offset"] == _offset(field)


def test_one_tile_raster_and_a_sliver_tile(tmp_path):
    from affine import Affine

    # 130 x 131 with tile 128: a last tile of 2 rows and one of 3 columns
    z = terrain(130, 131, seed=4)
    p = write_tif(tmp_path / "s.tif", z, crs="EPSG:32633", transform=Affine(30, 0, 5e5, 0, -30, 5e6))
    field = read(str(p))
    prep, results = _mesh_tiles(p, 128, 0.5)
    assert prep.plan.grid == (2, 2)
    gm, _ = tiling.weld(results, field.shape)
    assert_mesh_ok(gm, field, max_error=0.5)


# --------------------------------------------------------------------------- the CLI

def _sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def test_mesh_tile_size_same_bytes_for_1_and_2_workers_geographic(tmp_path):
    """A geographic raster (one UTM frame for the whole raster), a size not a multiple of
    the tile, a hole across a corner: 1 and 2 workers write the same bytes."""
    from affine import Affine

    z = terrain(260, 300, seed=2)
    z[120:140, 120:140] = np.nan
    p = write_tif(tmp_path / "geo.tif", z.astype(np.float32), crs="EPSG:4326",
                  transform=Affine(0.0002, 0, 13.40, 0, -0.0002, 52.52), nodata=np.nan)
    outs = []
    for k in (1, 2):
        o = tmp_path / f"w{k}.glb"
        rep = tmp_path / f"w{k}.json"
        run_cli("mesh", p, "--max-error", "1", "--tile-size", "128", "--workers", k, "-o", o,
                "-o", tmp_path / f"w{k}.ply", "--report", rep, "--check", "-q", code=0)
        outs.append((o, tmp_path / f"w{k}.ply", json.loads(rep.read_text())))
    assert _sha(outs[0][0]) == _sha(outs[1][0]) and _sha(outs[0][1]) == _sha(outs[1][1])
    r = outs[1][2]
    assert "UTM zone 33N" in r["output_crs"]
    assert r["max_error"] <= 1.0 and len(r["tiles"]) == 9 and r["tile_grid"] == [3, 3]
    for k in ("version", "input", "parameters", "vertices", "triangles", "rms_error",
              "mean_error", "worst", "meshed_samples", "unmeshed_samples", "levels",
              "seconds", "warnings"):
        assert k in r, k
    assert {e["stage"] for e in r["levels"]} == {"template", "refine", "complete"}
    assert set(r["tiles"][0]) >= {"window", "triangles", "max_error", "seconds"}
    # eval of the welded file agrees with the report, to the bit
    e = run_cli("eval", p, outs[1][1], "--max-error", "1", "--json", code=0)
    ev = json.loads(e.stdout)
    assert ev["max_error"] == r["max_error"] and ev["triangles"] == r["triangles"]
    assert ev["coverage"] == 1.0 and ev["nonmanifold_edges"] == 0


def test_tiles_manifest_resume_and_eval(holes_tif, tmp_path):
    out = tmp_path / "t"
    r = run_cli("tiles", holes_tif, "--max-error", "2", "--tile-size", "128", "--out-dir", out,
                "--format", "glb,ply", "--workers", "2", "-q", code=0)
    man = json.loads((out / "manifest.json").read_text())
    assert len(man["tiles"]) == 30 and man["tile_size"] == 128
    for e in man["tiles"]:
        assert set(e) >= {"file", "window", "bounds", "triangles", "max_error", "seconds"}
        ty, tx = e["tile"]
        assert e["file"] == f"{ty}/{tx}.glb" and (out / f"{ty}/{tx}.ply").exists()
        assert e["max_error"] <= 2.0
    assert "workers" not in man["parameters"] and man["parameters"]["max_error"] == 2.0
    files = {p: _sha(p) for p in sorted(out.rglob("*.*")) if p.name != "manifest.json"}
    # a rerun with --resume keeps every tile (same bytes) and writes the same manifest
    run_cli("tiles", holes_tif, "--max-error", "2", "--tile-size", "128", "--out-dir", out,
            "--format", "glb,ply", "--workers", "1", "--resume", "-q", code=0)
    again = json.loads((out / "manifest.json").read_text())
    assert _strip(again) == _strip(man)
    assert files == {p: _sha(p) for p in sorted(out.rglob("*.*")) if p.name != "manifest.json"}
    # a spoiled tile file is made again, to the same bytes; the others are kept
    (out / "0" / "0.ply").write_bytes(b"garbage")
    run_cli("tiles", holes_tif, "--max-error", "2", "--tile-size", "128", "--out-dir", out,
            "--format", "glb,ply", "--workers", "2", "--resume", "-q", code=0)
    assert files == {p: _sha(p) for p in sorted(out.rglob("*.*")) if p.name != "manifest.json"}
    assert _strip(json.loads((out / "manifest.json").read_text())) == _strip(man)
    # eval audits window by window
    ev = run_cli("eval", holes_tif, out / "manifest.json", "--max-error", "2", "--json", code=0)
    d = json.loads(ev.stdout)
    assert d["triangles"] == man["triangles"] and d["max_error"] == man["max_error"]
    assert d["coverage"] == 1.0 and d["vertices_on_samples"] and len(d["tiles"]) == 30
    run_cli("eval", holes_tif, out / "manifest.json", "--max-error", "1", code=1)


def _strip(man):
    m = dict(man)
    m.pop("seconds")
    m["tiles"] = [{k: v for k, v in e.items() if k != "seconds"} for e in m["tiles"]]
    return m


def test_tiled_usage_errors(holes_tif, tmp_path):
    o = tmp_path / "o.glb"
    for extra in (["--target-error", "1"], ["--max-error", "1", "--max-triangles", "100"],
                  ["--max-error", "1", "--denoise"],
                  ["--max-error", "1", "--emit-levels", str(tmp_path / "l{level}.glb")],
                  ["--max-error", "1", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
                  ["--max-error", "1", "--scheduler", "tcp://127.0.0.1:1", "--memory-limit",
                   "1GB"],
                  ["--max-error", "1", "--memory-limit", "lots"]):
        r = run_cli("mesh", holes_tif, "--tile-size", "128", "-o", o, *extra)
        assert r.exit_code == 2, (extra, r.output)
    r = run_cli("tiles", holes_tif, "--target-error", "1", "--out-dir", tmp_path / "t")
    assert r.exit_code == 2 and "--max-error" in r.output
    assert not o.exists()


def test_mesh_tile_size_stops_when_the_weld_will_not_fit(holes_tif, tmp_path, monkeypatch):
    import heightmesh.readers

    monkeypatch.setattr(heightmesh.readers, "available_memory", lambda: 10_000)
    o = tmp_path / "o.glb"
    r = run_cli("mesh", holes_tif, "--max-error", "2", "--tile-size", "128", "--workers", "1",
                "--memory-limit", "1GB", "-o", o, "-q")
    assert r.exit_code == 3, r.output
    assert "heightmesh tiles" in r.output and not o.exists()


@pytest.mark.parametrize("workers", [None, "1"])
def test_a_batch_runs_one_input_per_task(tmp_path, monkeypatch, workers):
    # by default on a local cluster of one worker per usable core (at most one per
    # input); --workers 1 in the command's process; the same meshes either way
    from heightmesh import distributed

    started = []
    real = distributed.engine

    def engine(n, *a, **k):
        started.append(n)
        return real(n, *a, **k)

    monkeypatch.setattr(distributed, "engine", engine)
    a = write_tif(tmp_path / "a.tif", terrain(60, 70, seed=5))
    b = write_tif(tmp_path / "b.tif", terrain(50, 40, seed=6))
    out = tmp_path / "out"
    r = run_cli("mesh", a, b, "--out-dir", out, "--max-error", "0.5",
                *(["--workers", workers] if workers else []),
                "--report", out / "{stem}.json", code=0)
    cores = distributed.usable_cores()
    assert started == ([] if workers == "1" or cores == 1 else [min(2, cores)])
    assert "2 of 2 inputs meshed" in r.output
    for name, p in (("a", a), ("b", b)):
        rep = json.loads((out / f"{name}.json").read_text())
        assert rep["max_error"] <= 0.5
        solo = tmp_path / f"{name}_solo.glb"
        run_cli("mesh", p, "--max-error", "0.5", "-o", solo, "-q", code=0)
        assert _sha(solo) == _sha(out / f"{name}.glb")  # the same mesh as in process


def test_info_from_windows_matches_the_whole_read(holes_tif, monkeypatch):
    import heightmesh.readers as readers

    whole = json.loads(run_cli("info", holes_tif, "--json", code=0).stdout)
    monkeypatch.setattr(readers, "INFO_WHOLE_SAMPLES", 1000)
    monkeypatch.setattr(tiling, "windowed_stats",
                        lambda p, rk, shape, size=2048, f=tiling.windowed_stats: f(p, rk, shape, 100))
    win = json.loads(run_cli("info", holes_tif, "--json", code=0).stdout)
    for k in ("shape", "dtype", "crs", "transform", "nodata", "min", "max", "valid_samples"):
        assert win[k] == whole[k], k
    assert win["suggested"]["levels"] == whole["suggested"]["levels"]
    for k in ("tau", "delta_d"):  # percentiles from merged histograms: within a bin
        assert win["suggested"][k] == pytest.approx(whole["suggested"][k], rel=2e-3)


@pytest.mark.parametrize("kind", ["tif", "p5", "p2"])
def test_windowed_reads_equal_the_whole_read(tmp_path, kind):
    from helpers import pgm_bytes

    z = (np.arange(37 * 53).reshape(37, 53) * 7 % 1000).astype(np.uint16)
    if kind == "tif":
        zf = z.astype(np.float32)
        zf[5:9, 10:20] = -1
        p = write_tif(tmp_path / "w.tif", zf, nodata=-1, tiled=True)
    else:
        p = tmp_path / "w.pgm"
        p.write_bytes(pgm_bytes(z, 1000, fmt=kind.upper()))
    whole = read(str(p))
    for win in ((0, 0, 37, 53), (3, 4, 20, 30), (36, 50, 1, 3)):
        r0, c0, nr, nc = win
        w = read(str(p), window=win)
        assert w.shape == (nr, nc)
        assert np.array_equal(w.z, whole.z[r0:r0 + nr, c0:c0 + nc], equal_nan=True)
        assert np.array_equal(w.valid, whole.valid[r0:r0 + nr, c0:c0 + nc])


def test_a_failing_window_is_named(tmp_path):
    """A block of the GeoTIFF is corrupt: the run stops with exit 3 and names the window."""
    import rasterio

    z = terrain(300, 300, seed=8).astype(np.float32)
    p = write_tif(tmp_path / "bad.tif", z, tiled=True, compress="deflate")
    with rasterio.open(p) as ds:
        ds.block_shapes  # 16 x 16 blocks
        off = int(ds.get_tag_item("BLOCK_OFFSET_10_12", "TIFF", bidx=1))  # rows 192-207
        size = int(ds.get_tag_item("BLOCK_SIZE_10_12", "TIFF", bidx=1))
    with open(p, "r+b") as fh:
        fh.seek(off)
        fh.write(b"\xff" * size)
    r = run_cli("mesh", p, "--max-error", "1", "--tile-size", "128", "--workers", "1",
                "-o", tmp_path / "o.glb")
    assert r.exit_code == 3, r.output
    # block (col 10, row 12) of 16 samples: rows 192-207, cols 160-175, in tile 1/1
    assert "tile 1/1 (rows 128-255, cols 128-255)" in r.output, r.output
    assert not (tmp_path / "o.glb").exists()


def test_a_split_chosen_before_a_neighbour_changed_never_cuts_a_border(tmp_path):
    """fBm 513², seed 0, tile 128, bound 1: in tile 2/0 a 1 -> 3 split lands on an edge and
    replaces the triangle across it, whose split had been chosen already; the split pass
    must check the fixed border again when it makes the split (it once cut the border
    at (row 381, col 128) here, which check_borders caught)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "bench_fbm", Path(__file__).resolve().parents[1] / "bench" / "fbm.py")
    fbm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fbm)
    p = write_tif(tmp_path / "f.tif", fbm.fbm(513, 0).astype(np.float32))
    prep = prepare(str(p), 128, MeshOptions(max_error=1.0), {}, None, Engine(), True)
    job = [j for j in tile_jobs(prep) if tuple(j.index) == (2, 0)][0]
    res = tile_task(job)  # raises RuntimeError if the border was cut
    assert res["max_error"] <= 1.0 and res["triangles"] > 0
