"""The last gaps of tiled work: ``--report-png`` drawn from an overview the tiles gather
(never the raster at full resolution) and ``--region`` over the welded mesh (the bound
inside at every sample, exact ``inside``/``outside``, crack-free)."""
from __future__ import annotations

import hashlib
import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from affine import Affine
from hypothesis import given, settings, strategies as st

from heightmesh import picture, tiling
from heightmesh.distributed import Engine
from heightmesh.evaluation import _edge_interp, sample_errors
from heightmesh.pipeline import MeshOptions, _offset, _part_stats, _shifted
from heightmesh.readers import read
from heightmesh.regions import read_region
from heightmesh.tiled import gather_overview, prepare, tile_jobs, tile_task
from helpers import assert_mesh_ok, run_cli, write_tif
from test_tiles import holes_tif, terrain  # noqa: F401  (holes_tif is a fixture)

pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")

PNG_SIZE = (1600, 900)  # 16 × 9 inches at 100 dpi: no level strip in a tiled picture
T_UTM = Affine(10.0, 0.0, 500000.0, 0.0, -10.0, 5000000.0)


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _decoded(data: bytes) -> np.ndarray:
    from matplotlib.image import imread

    return imread(io.BytesIO(data), format="png")


def _sha(p) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def _run(path, size, bound, region=None, picture_=False):
    prep = prepare(str(path), size, MeshOptions(max_error=bound), {}, None, Engine(), True,
                   region=region)
    jobs = tile_jobs(prep, run_check=True, picture=picture_)
    return prep, jobs, [tile_task(j) for j in jobs]


def _edges_rc(gm) -> np.ndarray:
    """Every edge of a mesh once, as (row0, col0, row1, col1), sorted."""
    ix = picture.mesh_edges(gm.faces)
    a, b = gm.vertices[ix[:, 0]].astype(np.int64), gm.vertices[ix[:, 1]].astype(np.int64)
    swap = (a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1]))
    a[swap], b[swap] = b[swap].copy(), a[swap].copy()
    return np.unique(np.column_stack([a, b]), axis=0)


def _cracks(gm, plan, field):
    """Boundary edges of the weld on a tile border with valid cells on both sides."""
    cells = field.valid_cells()

    def beside(kind, i):
        return (cells[i - 1, :], cells[i, :]) if kind == "row" else (cells[:, i - 1], cells[:, i])
    return tiling.weld_faults(gm, plan, beside)


# --------------------------------------------------------------------------- the overview

@pytest.fixture(scope="module")
def overview_run(holes_tif):  # noqa: F811
    """holes.tif (600 × 700) in tiles of 128 with the overview asked for, the reader spied
    on; the overview's step forced to 3 (a limit of 256 samples a side)."""
    import heightmesh.readers as rd

    mp = pytest.MonkeyPatch()
    windows = []
    real = rd.read

    def spy(path, **kw):
        windows.append(kw.get("window"))
        return real(path, **kw)

    mp.setattr(picture, "OVERVIEW_LIMIT", 256)
    mp.setattr(rd, "read", spy)
    try:
        prep, jobs, results = _run(holes_tif, 128, 2.0, picture_=True)
        ov = gather_overview(prep, results)
    finally:
        mp.undo()
    return prep, jobs, results, ov, windows


def test_overview_is_the_full_maps_reduced_without_a_full_read(overview_run, holes_tif):  # noqa: F811
    prep, jobs, results, ov, windows = overview_run
    field = read(str(holes_tif))
    R, C = field.shape
    # every read was a window: a tile and its halo, or a statistics window
    assert windows and all(w is not None for w in windows)
    assert max(w[2] * w[3] for w in windows) <= (128 + 1 + 2 * tiling.tile_halo(
        prep.options.levels)) ** 2 < R * C
    k = ov.step
    assert k == 3 and ov.z.shape == (200, 234) == ov.error.shape == ov.vertices.shape
    gm, _ = tiling.weld(results, field.shape)
    off = _offset(field)
    work = (field.z + -off) + off
    assert np.array_equal(ov.valid, field.valid[::k, ::k])
    assert np.array_equal(ov.z[ov.valid], work[::k, ::k][ov.valid])
    # the error map: the block maximum of the welded mesh's error at every sample
    err = sample_errors(gm, _shifted(field, -off)).error
    bm = picture._block_max(err, k)
    assert np.array_equal(np.isnan(bm), np.isnan(ov.error))
    assert np.array_equal(bm[~np.isnan(bm)], ov.error[~np.isnan(ov.error)])
    # each welded vertex counted once, in its block
    want = np.zeros(ov.vertices.shape, np.int64)
    np.add.at(want, (gm.vertices[:, 0] // k, gm.vertices[:, 1] // k), 1)
    assert np.array_equal(ov.vertices, want) and ov.vertices.sum() == gm.n_vertices
    # few enough edges to draw: the welded mesh's, each once
    assert ov.edges is not None and np.array_equal(ov.edges, _edges_rc(gm))
    assert ov.border_rows == (128, 256, 384, 512) and ov.border_cols == (128, 256, 384, 512, 640)
    s = tiling.combine_stats([r["stats"] for r in results], prep.plan)
    png = picture.render_overview_png(ov, max_error=s["max_error"], rms_error=s["rms_error"],
                                      worst=s["worst"], triangles=gm.n_triangles,
                                      levels=tiling.summed_levels(results), title="holes.tif",
                                      bound=2.0)
    assert _png_size(png) == PNG_SIZE
    img = _decoded(png)
    assert img.shape[:2] == (PNG_SIZE[1], PNG_SIZE[0])
    # the tile borders are drawn in their own colour on the terrain panel
    rgb = np.round(img[..., :3] * 255).astype(int)
    magenta = np.array([int(picture.TILE_BORDER_COLOUR[i:i + 2], 16) for i in (1, 3, 5)])
    assert (np.abs(rgb - magenta).sum(axis=-1) < 40).sum() > 500


def test_a_dense_mesh_is_a_vertex_density_tint_and_sends_no_edges(tmp_path, monkeypatch):
    p = write_tif(tmp_path / "d.tif", terrain(150, 170, seed=7).astype(np.float32))
    monkeypatch.setattr(picture, "wire_budget", lambda: 300)
    prep, jobs, results = _run(p, 64, 0.3, picture_=True)
    for j, r in zip(jobs, results):  # no tile sends more edges than its quota
        e = r["overview"]["edges"]
        assert e is None or len(e) <= j.edge_quota
    assert any(r["overview"]["edges"] is None for r in results)
    ov = gather_overview(prep, results)
    gm, _ = tiling.weld(results, (150, 170))
    assert ov.edges is None and ov.step == 1 and ov.vertices.sum() == gm.n_vertices
    tint = picture._density_tint(ov)
    assert tint.shape == (150, 170, 4) and np.all((tint[..., 3] > 0) == (ov.vertices > 0))
    s = tiling.combine_stats([r["stats"] for r in results], prep.plan)
    png = picture.render_overview_png(ov, max_error=s["max_error"], rms_error=s["rms_error"],
                                      worst=s["worst"], triangles=gm.n_triangles, levels=[],
                                      title="d.tif", bound=0.3)
    assert _png_size(png) == PNG_SIZE and _decoded(png).shape[0] == PNG_SIZE[1]


def test_report_png_same_bytes_for_1_and_2_workers_tiles_and_resume(holes_tif, tmp_path):  # noqa: F811
    small = write_tif(tmp_path / "small.tif", terrain(90, 100, seed=8).astype(np.float32))
    out = tmp_path / "batch"
    # one worker, a batch of two inputs: {stem} names each picture
    run_cli("mesh", holes_tif, small, "--max-error", "2", "--tile-size", "128", "--workers", "1",
            "--out-dir", out, "--report-png", out / "{stem}.png", "-q", code=0)
    two = tmp_path / "two.png"
    run_cli("mesh", holes_tif, "--max-error", "2", "--tile-size", "128", "--workers", "2",
            "-o", tmp_path / "two.glb", "--report-png", two, "--check", "-q", code=0)
    tiles = tmp_path / "t"
    run_cli("tiles", holes_tif, "--max-error", "2", "--tile-size", "128", "--workers", "2",
            "--out-dir", tiles, "--report-png", tmp_path / "t.png", "--report",
            tmp_path / "t.json", "-q", code=0)
    run_cli("tiles", holes_tif, "--max-error", "2", "--tile-size", "128", "--workers", "1",
            "--out-dir", tiles, "--resume", "--report-png", tmp_path / "t2.png", "-q", code=0)
    pngs = [out / "holes.png", two, tmp_path / "t.png", tmp_path / "t2.png"]
    assert len({_sha(p) for p in pngs}) == 1
    assert _png_size((out / "small.png").read_bytes()) == PNG_SIZE
    assert _sha(out / "small.png") != _sha(two)
    data = two.read_bytes()
    assert _png_size(data) == PNG_SIZE and _decoded(data).shape[:2] == PNG_SIZE[::-1]
    assert b"tIME" not in data and b"Software" not in data  # nothing that changes run to run
    assert (out / "holes.glb").exists() and (out / "small.glb").exists()
    assert json.loads((tmp_path / "t.json").read_text())["triangles"] > 0


def test_report_png_usage_and_outputs_checked_before_any_work(holes_tif, tmp_path):  # noqa: F811
    args = ["--max-error", "2", "--tile-size", "128", "-q"]
    r = run_cli("tiles", holes_tif, *args, "--out-dir", tmp_path / "t", "--report-png", "-")
    assert r.exit_code == 2 and "file name" in r.output
    r = run_cli("tiles", holes_tif, *args, "--out-dir", tmp_path / "t", "--report-png", holes_tif)
    assert r.exit_code == 2
    r = run_cli("tiles", holes_tif, *args, "--out-dir", tmp_path / "t", "--report-png",
                tmp_path / "t" / "manifest.json")
    assert r.exit_code == 2
    r = run_cli("tiles", holes_tif, *args, "--out-dir", tmp_path / "t", "--report-png",
                tmp_path / "missing" / "p.png")
    assert r.exit_code == 4 and not (tmp_path / "t").exists()
    r = run_cli("mesh", holes_tif, *args, "-o", tmp_path / "o.glb", "--report-png",
                tmp_path / "missing" / "p.png")
    assert r.exit_code == 4 and not (tmp_path / "o.glb").exists()


# --------------------------------------------------------------------------- --region

@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 60), seed=st.integers(0, 10_000), bound=st.floats(0.0, 3.0),
       share=st.floats(0.0, 1.0))
def test_border_choice_holds_the_bound_at_the_inside_samples(n, seed, bound, share):
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(0, 1, n))
    a = rng.random(n - 1) < 0.9
    b = rng.random(n - 1) < 0.9
    inside = rng.random(n) < share
    k = tiling.border_choice(z, a, b, bound, inside)
    assert np.array_equal(k, tiling.border_choice(z, b, a, bound, inside))
    assert np.array_equal(tiling.border_choice(z, a, b, bound, np.ones(n, bool)),
                          tiling.border_choice(z, a, b, bound))
    # never more vertices than without a region, and the bound at every inside sample
    assert len(k) <= len(tiling.border_choice(z, a, b, bound))
    status = a.astype(int) + 2 * b.astype(int)
    for p, q in zip(k[:-1], k[1:]):
        if status[p:q].all():
            for s in range(p + 1, q):
                if inside[s]:
                    assert abs(_edge_interp(z[p], z[q], 0, p, 0, q, 0, s) - z[s]) <= bound


def _star_geojson(path, T, shape, centre, radius):
    """A five-armed star (lon/lat) over the raster, its edges nowhere near a pixel centre
    by construction of a generic outline."""
    import pyproj

    tr = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True)
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False) + 0.0123
    rad = radius * (1 + 0.4 * np.sin(5 * t))
    cy, cx = centre
    pts = [list(tr.transform(T.c + (cx + r * np.cos(a)) * T.a, T.f + (cy + r * np.sin(a)) * T.e))
           for r, a in zip(rad, t)]
    pts.append(pts[0])
    path.write_text(json.dumps({"type": "Feature", "properties": {},
                                "geometry": {"type": "Polygon", "coordinates": [pts]}}))
    return path


@pytest.fixture(scope="module")
def utm_holes(tmp_path_factory):
    """300 × 350 UTM raster with a nodata hole across tile borders, and a star region
    across many borders (tiles of 64)."""
    d = tmp_path_factory.mktemp("region")
    z = terrain(300, 350, seed=1)
    z[100:130, 50:150] = -9999.0
    z[190:195, 120:200] = -9999.0  # inside the star, across the col-128 and col-192 borders
    p = write_tif(d / "r.tif", z.astype(np.float32), crs="EPSG:32633", transform=T_UTM,
                  nodata=-9999.0)
    g = _star_geojson(d / "r.geojson", T_UTM, z.shape, (150.3, 170.2), 100.0)
    return p, g


def _check_region_run(path, region, size, bound):
    prep, jobs, results = _run(path, size, bound, region=region)
    assert all(not r["faults"] for r in results), [r["faults"][:2] for r in results]
    field = read(str(path))
    mask = read_region(str(region), field)
    # the tiles' masks are the untiled one, window by window
    for j in jobs:
        r0, c0, nr, nc = j.window
        assert np.array_equal(prep.region.mask(j.window), mask[r0:r0 + nr, c0:c0 + nc])
    gm, heights = tiling.weld(results, field.shape)
    # crack-free, manifold, the domain covered, the bound at every inside sample
    assert_mesh_ok(gm, field, max_error=bound, bound_mask=mask)
    assert not _cracks(gm, prep.plan, field)
    assert np.array_equal(heights, field.z[gm.vertices[:, 0], gm.vertices[:, 1]])
    emap = sample_errors(gm, _shifted(field, -_offset(field)))
    assert np.nanmax(np.where(mask, emap.error, np.nan)) <= bound
    # inside / outside: the welded mesh evaluated independently, every valid sample once
    s = tiling.combine_stats([r["stats"] for r in results], prep.plan)
    for k, part in (("inside", mask), ("outside", ~mask)):
        ev = _part_stats(gm, emap, part)
        assert s[k]["max_error"] == ev["max_error"], k
        assert s[k]["triangles"] == ev["triangles"], k
        assert s[k]["rms_error"] == pytest.approx(ev["rms_error"], rel=1e-12), k
    assert s["inside"]["triangles"] + s["outside"]["triangles"] == gm.n_triangles
    assert s["outside"]["max_error"] > bound  # the region mattered
    return prep, gm, s


def test_region_geojson_over_the_welded_mesh(utm_holes):
    path, region = utm_holes
    prep, gm, s = _check_region_run(path, region, 64, 0.5)
    # the same raster without a region: more triangles outside the star
    _, _, plain = _run(path, 64, 0.5)
    assert gm.n_triangles < sum(r["triangles"] for r in plain)


def test_region_mask_raster_over_the_welded_mesh(holes_tif, tmp_path):  # noqa: F811
    m = np.zeros((600, 700), np.uint8)
    m[150:420, 90:470] = 1          # across the row-256 and col-128/256/384 borders
    m[500:600, 600:700] = 7         # the raster's corner tile
    m[380:400, 250:262] = 0         # a hole of the region over a nodata hole's edge
    p = write_tif(tmp_path / "mask.tif", m)
    _check_region_run(holes_tif, p, 128, 2.0)


def test_region_from_the_command_line(utm_holes, tmp_path):
    path, region = utm_holes
    rep = tmp_path / "m.json"
    run_cli("mesh", path, "--max-error", "0.5", "--tile-size", "64", "--workers", "2",
            "--region", region, "-o", tmp_path / "m.ply", "--report", rep, "--report-png",
            tmp_path / "m.png", "--check", "-q", code=0)
    r = json.loads(rep.read_text())
    assert r["inside"]["max_error"] <= 0.5 < r["outside"]["max_error"]
    assert r["inside"]["triangles"] + r["outside"]["triangles"] == r["triangles"]
    assert _png_size((tmp_path / "m.png").read_bytes()) == PNG_SIZE
    out = tmp_path / "t"
    run_cli("tiles", path, "--max-error", "0.5", "--tile-size", "64", "--workers", "1",
            "--region", region, "--out-dir", out, "--report", tmp_path / "t.json", "-q", code=0)
    t = json.loads((tmp_path / "t.json").read_text())
    assert t["inside"] == r["inside"] and t["outside"] == r["outside"]
    man = json.loads((out / "manifest.json").read_text())
    assert man["parameters"]["region"]["name"] == "r.geojson"
    assert man["triangles"] == r["triangles"]
    # kept tiles are measured with the region again: the same figures
    run_cli("tiles", path, "--max-error", "0.5", "--tile-size", "64", "--workers", "1",
            "--region", region, "--out-dir", out, "--resume", "--report", tmp_path / "k.json",
            "-q", code=0)
    k = json.loads((tmp_path / "k.json").read_text())
    assert k["inside"] == r["inside"] and k["outside"] == r["outside"]
    assert k["levels"] == [dict(e, seconds=0.0) for e in t["levels"]]
    # the pyramid's coarse levels have no region: a usage error, before any work
    res = run_cli("tiles", path, "--max-error", "0.5", "--region", region, "--tileset",
                  "--out-dir", tmp_path / "ts")
    assert res.exit_code == 2 and "--tileset" in res.output and not (tmp_path / "ts").exists()
    # a region that covers no sample is the input's fault (exit 3), as untiled
    far = _star_geojson(tmp_path / "far.geojson", T_UTM, (300, 350), (5000.0, 5000.0), 50.0)
    res = run_cli("tiles", path, "--max-error", "0.5", "--tile-size", "64", "--workers", "1",
                  "--region", far, "--out-dir", tmp_path / "far", "-q")
    assert res.exit_code == 3 and "covers no sample" in res.output
