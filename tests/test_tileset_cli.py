"""``heightmesh tiles --tileset``: the real command on a local Dask cluster. Structure,
an independent evaluation of every tile against its declared geometricError, the leaves
being the tiles' own meshes, every level crack-free on its lattice, the glTF-Validator,
determinism across worker counts and reruns, --resume, a failed run, options.

No maintained 3D Tiles validator or JSON schema could be had (test_tileset.py says
which packages were looked at), so the structure is checked rule by rule here and a
real viewer loads the command's output in test_tileset_viewer.py.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

import tileset_site as S
from helpers import assert_mesh_ok, gltf_validator_missing, run_cli, run_gltf_validator, write_tif
from heightmesh import lod
from heightmesh.evaluation import sample_errors
from heightmesh.gridmesh import GridMesh
from heightmesh.heightfield import HeightField
from heightmesh.tileset import box_corners

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    f = S.write_site(d / "site.tif")
    ts, man, res = S.build_cli(d / "out", d / "site.tif", "--report", d / "rep.json")
    return {"dir": d, "out": d / "out", "ts": ts, "man": man, "res": res, "f": f,
            "tif": d / "site.tif"}


def _key(tile):
    x = tile["extras"]
    return (x["level"], x["ty"], x["tx"])


def _surfaces(out, ts, f):
    """Every tile's surface taken back to the raster's grid with pyproj (no heightmesh
    placement code): {key: (GridMesh in raster (row, col), tile)}."""
    got = {}
    for tile, world, _ in S.tiles(ts):
        if "content" not in tile:
            continue
        ri, ci, faces, _ = S.surface_on_grid(out, tile, world, f)
        got[_key(tile)] = (GridMesh(np.column_stack([ri, ci]), faces), tile)
    return got


def _weld(meshes):
    """One mesh from several, vertices merged by sample."""
    verts = np.concatenate([m.vertices for m in meshes])
    faces, base = [], 0
    for m in meshes:
        faces.append(m.faces + base)
        base += len(m.vertices)
    uniq, inv = np.unique(verts, axis=0, return_inverse=True)
    return GridMesh(uniq, inv.reshape(-1)[np.concatenate(faces)])


def _lattice(specs, axis):
    """The level's rows (0) or columns (1) from its tiles' windows and steps."""
    vals = set()
    for s in specs:
        a, n, st = s.window[axis], s.window[axis + 2], s.step[axis]
        vals.update(range(a, a + n, st))
    return np.array(sorted(vals))


def _check_levels_crack_free(surf, f, tile_size, max_error):
    """Each level welded and checked by the full mesh checker on its own lattice (the
    level's samples, NaN where the raster has nodata): manifold, no degenerate or
    flipped triangle, exactly the lattice's valid cells covered — so no crack between
    same-level tiles — and the level's bound held at every lattice sample."""
    levels = lod.pyramid(f.shape, tile_size)
    for k, specs in enumerate(levels):
        meshes = [m for key, (m, _) in surf.items() if key[0] == k]
        gm = _weld(meshes)
        rows, cols = _lattice(specs, 0), _lattice(specs, 1)
        ri = np.searchsorted(rows, gm.vertices[:, 0])
        ci = np.searchsorted(cols, gm.vertices[:, 1])
        assert np.array_equal(rows[ri], gm.vertices[:, 0])  # every vertex on the lattice
        assert np.array_equal(cols[ci], gm.vertices[:, 1])
        lat = HeightField.from_array(f.z[np.ix_(rows, cols)])
        assert_mesh_ok(GridMesh(np.column_stack([ri, ci]), gm.faces), lat,
                       max_error=lod.level_bound(max_error, k))


# --------------------------------------------------------------------------- structure

def test_the_command_writes_the_pyramid_beside_the_tiles(site):
    out, ts, man = site["out"], site["ts"], site["man"]
    assert ts["asset"]["version"] == "1.1"
    tiles = S.tiles(ts)
    assert len(tiles) == 16 + 4 + 1 and man["tileset"]["lod_levels"] == 3
    for tile, _, _ in tiles:
        x = tile["extras"]
        uri = tile["content"]["uri"]
        assert uri == f"tileset/{x['level']}/{x['ty']}/{x['tx']}.glb"  # relative, the contract's
        assert (out / uri).is_file() and tile["refine"] == "REPLACE"
    for e in man["tiles"]:  # the tiles themselves are there as without --tileset
        assert (out / e["file"]).is_file()
    # tileset.json after every content file, the manifest last
    t_ts = (out / "tileset.json").stat().st_mtime_ns
    assert max((out / t["content"]["uri"]).stat().st_mtime_ns for t, _, _ in tiles) <= t_ts
    assert t_ts <= (out / "manifest.json").stat().st_mtime_ns
    levels = man["tileset"]["levels"]
    assert [e["level"] for e in levels] == [0, 1, 2] and [e["tiles"] for e in levels] == [16, 4, 1]
    assert levels[0]["triangles"] == man["triangles"]  # the leaves are the tiles
    assert sum(e["bytes"] for e in levels) == sum(
        (out / t["content"]["uri"]).stat().st_size for t, _, _ in tiles)
    rep = json.loads((site["dir"] / "rep.json").read_text())
    assert rep["tileset"] == man["tileset"] and rep["parameters"]["tileset"] is True
    err = site["res"].output
    assert "tileset of 3 levels" in err and "no vertical datum" in err
    assert any("no vertical datum" in w for w in rep["warnings"])


def test_boxes_nest_and_errors_never_rise_toward_the_leaves(site):
    ts = site["ts"]
    worlds = {id(t): w for t, w, _ in S.tiles(ts)}
    for tile, world, parent in S.tiles(ts):
        assert tile["geometricError"] >= tile["extras"]["measured_error"]
        if parent is None:
            continue
        assert tile["geometricError"] <= parent["geometricError"]
        pw = worlds[id(parent)]
        local = (box_corners(tile["boundingVolume"]["box"], world) - pw[:3, 3]) @ pw[:3, :3]
        assert np.all(S.inside(local, parent["boundingVolume"]["box"], 1e-6))
    assert ts["geometricError"] >= ts["root"]["geometricError"]


def test_every_tile_within_its_declared_error_by_an_independent_evaluation(site):
    surf = _surfaces(site["out"], site["ts"], site["f"])
    f = site["f"]
    for key, (gm, tile) in surf.items():
        err = sample_errors(gm, f).summary()
        assert err["max_error"] <= tile["geometricError"], key
        assert err["max_error"] == pytest.approx(tile["extras"]["measured_error"], abs=1e-4)
        assert err["nodata_covered"] == 0
        assert gm.n_triangles == tile["extras"]["triangles"]  # the surface alone
    leaves = [tile["extras"]["measured_error"] for key, (_, tile) in surf.items() if key[0] == 0]
    assert max(leaves) <= 1.0 + 1e-4


def test_leaves_are_the_tiles_own_meshes(site):
    """Meshed once: each leaf's content has exactly the vertices and triangles of the
    tile file DIR/{ty}/{tx}.glb (read back in the output frame)."""
    from heightmesh.measure import load_mesh

    out, f = site["out"], site["f"]
    surf = _surfaces(out, site["ts"], f)
    for (k, ty, tx), (gm, _) in surf.items():
        if k:
            continue
        m = load_mesh(out / f"{ty}/{tx}.glb")
        col, row = ~f.transform @ (m.positions[:, 0], m.positions[:, 1])
        tv = np.column_stack([np.rint(row - 0.5), np.rint(col - 0.5)]).astype(np.int64)
        assert len(m.faces) == gm.n_triangles
        assert {tuple(v) for v in tv.tolist()} == {tuple(v) for v in gm.vertices.tolist()}
        assert {tuple(sorted(t)) for t in tv[m.faces].reshape(-1, 6).tolist()} == \
            {tuple(sorted(t)) for t in gm.vertices[gm.faces].reshape(-1, 6).tolist()}


def test_each_level_is_crack_free_on_its_lattice(site):
    surf = _surfaces(site["out"], site["ts"], site["f"])
    _check_levels_crack_free(surf, site["f"], 128, 1.0)


def test_every_content_glb_is_clean_under_the_gltf_validator(site):
    reason = gltf_validator_missing()
    if reason:
        pytest.skip(reason)
    for tile, _, _ in S.tiles(site["ts"]):
        path = site["out"] / tile["content"]["uri"]
        code, report = run_gltf_validator(path)
        assert code == 0, (path, report["issues"])
        gltf, _ = S.read_glb(path)
        assert [m["name"] for m in gltf["meshes"]] == ["surface", "skirt"]
        assert gltf["asset"]["extras"]["skirt_depth"] >= tile["geometricError"]


def test_eval_audits_the_tiles_of_a_tileset_run(site):
    r = run_cli("eval", site["tif"], site["out"] / "manifest.json", "--max-error", "1",
                "--json", code=0)
    assert json.loads(r.stdout)["triangles"] == site["man"]["triangles"]


# --------------------------------------------------------------------------- runs

def _digest(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file() and p.name != "manifest.json"}


def _strip(man):
    m = json.loads(json.dumps(man))
    m.pop("seconds")
    for e in m["tiles"]:
        e.pop("seconds")
    return m


def test_same_bytes_for_1_and_2_workers_and_resume_keeps_or_remakes(site, tmp_path):
    one = tmp_path / "one"
    _, man1, _ = S.build_cli(one, site["tif"], workers=1)
    assert _digest(one) == _digest(site["out"])  # every tile file, content file, tileset.json
    assert _strip(man1) == _strip(site["man"])
    before = _digest(one)
    # a rerun with --resume keeps everything
    _, _, res = S.build_cli(one, site["tif"], "--resume", workers=2)
    assert "16 tiles (16 kept)" in res.output and "21 tiles kept" in res.output
    assert _digest(one) == before
    # spoiled content is made again, to the same bytes; a leaf's content goes with its tile
    (one / "tileset/1/0/1.glb").write_bytes(b"not a glb")
    (one / "tileset/0/2/3.glb").unlink()
    (one / "tileset.json").write_text("{}")
    _, man3, res = S.build_cli(one, site["tif"], "--resume", workers=2)
    assert "16 tiles (15 kept)" in res.output and "19 tiles kept" in res.output
    assert _digest(one) == before and _strip(man3) == _strip(site["man"])


def test_a_failed_run_leaves_no_manifest_and_no_tileset(tmp_path, monkeypatch):
    """A coarse tile that fails: the run says which, keeps what it wrote, removes the
    old tileset.json and manifest before replacing anything; --resume finishes it."""
    from heightmesh import pyramid
    from heightmesh.distributed import Engine
    from heightmesh.pipeline import MeshOptions
    from heightmesh.tiled import run_tiles

    tif = tmp_path / "s.tif"
    S.write_site(tif, size=257)
    out = tmp_path / "out"
    S.build_cli(out, tif, tile_size=64, workers=1)
    good = _digest(out)
    real = pyramid._coarse_mesh_task

    def broken(cj):
        if cj.spec.key == (1, 0, 1):
            raise RuntimeError("injected")
        return real(cj)

    monkeypatch.setattr(pyramid, "_coarse_mesh_task", broken)
    (out / "tileset/1/0/1.glb").unlink()
    kw = dict(read_kw=dict(band=None, encoding=None, z_scale=1.0, cell_size=None, tile=None),
              crs=None, eng=Engine(), normals=False, ascii_ply=False,
              run_check=False, quiet=True, tileset=pyramid.TilesetOptions())
    got = run_tiles(str(tif), out, 64, ["glb"], MeshOptions(max_error=1.0), resume=True, **kw)
    assert got["manifest"] is None and len(got["failed"]) == 1
    assert "tileset tile 1/0/1" in got["failed"][0].label and "injected" in got["failed"][0].error
    assert not (out / "manifest.json").exists() and not (out / "tileset.json").exists()
    monkeypatch.setattr(pyramid, "_coarse_mesh_task", real)
    got = run_tiles(str(tif), out, 64, ["glb"], MeshOptions(max_error=1.0), resume=True, **kw)
    # only the failed tile is made again (its leaves and the root were left as they were)
    assert got["manifest"] is not None and got["tileset"]["kept"] == 16 + 4 + 1 - 1
    assert _digest(out) == good


def test_tileset_options_and_their_usage_errors(tmp_path):
    tif = tmp_path / "s.tif"
    f = S.write_site(tif, size=257)
    for extra in (["--lod-levels", "2"], ["--no-skirts"]):
        r = run_cli("tiles", tif, "--max-error", "1", "--out-dir", tmp_path / "x", *extra)
        assert r.exit_code == 2 and "--tileset" in r.output
    r = run_cli("tiles", tif, "--max-error", "1", "--tile-size", "64", "--tileset",
                "--lod-levels", "4", "--out-dir", tmp_path / "x")
    assert r.exit_code == 2 and "3 level(s)" in r.output
    out = tmp_path / "two"
    ts, man, _ = S.build_cli(out, tif, "--lod-levels", "2", "--no-skirts", tile_size=64)
    root = ts["root"]  # two levels do not reach one tile: a root without content holds them
    assert "content" not in root and len(root["children"]) == 4
    assert [e["level"] for e in man["tileset"]["levels"]] == [0, 1]
    for tile, _, _ in S.tiles(ts):
        if "content" in tile:
            gltf, _ = S.read_glb(out / tile["content"]["uri"])
            assert [m["name"] for m in gltf["meshes"]] == ["surface"]
    assert man["tileset"]["skirts"] is False
    assert sum(e["skirt_triangles"] for e in man["tileset"]["levels"]) == 0
    surf = _surfaces(out, ts, f)
    for key, (gm, tile) in surf.items():
        assert sample_errors(gm, f).summary()["max_error"] <= tile["geometricError"]


def test_uneven_steps_and_nodata_across_coarse_borders(tmp_path):
    """300 × 390 in tiles of 64: the last tile row and column of the coarse levels take
    smaller steps (their extents are odd), nodata crosses level-1 and level-2 borders;
    every level is still crack-free on its lattice and within its declared errors."""
    from affine import Affine

    from heightmesh.readers import read

    z = S.terrain(390, lake=False)[:300, :390].astype(np.float32)
    z[110:150, 240:275] = np.nan   # across the row-128 and col-256 borders (levels 0-1)
    z[250:262, 60:200] = np.nan    # across the row-256 border (levels 0-2)
    z[0:3, 380:390] = np.nan       # the raster's corner
    tif = write_tif(tmp_path / "u.tif", z, crs=S.UTM33N, nodata=float("nan"),
                    transform=Affine(S.PIXEL, 0.0, 492000.0, 0.0, -S.PIXEL, 5210000.0))
    f = read(str(tif))
    out = tmp_path / "out"
    ts, man, _ = S.build_cli(out, tif, tile_size=64)
    assert man["tileset"]["lod_levels"] == 4
    steps = {s.step for lv in lod.pyramid(f.shape, 64) for s in lv}
    assert (2, 2) in steps and (1, 2) in steps and (2, 1) in steps  # uneven lattices
    surf = _surfaces(out, ts, f)
    _check_levels_crack_free(surf, f, 64, 1.0)
    for key, (gm, tile) in surf.items():
        err = sample_errors(gm, f).summary()
        assert err["max_error"] <= tile["geometricError"] and err["nodata_covered"] == 0


def test_an_ungeoreferenced_raster_gets_a_local_frame_with_a_warning(tmp_path):
    z = S.terrain(129, lake=False)
    tif = write_tif(tmp_path / "local.tif", z.astype(np.float32))
    out = tmp_path / "out"
    ts, man, res = S.build_cli(out, tif, "--cell-size", "16", tile_size=64)
    assert "cannot be placed on the globe" in res.output
    pl = ts["asset"]["extras"]["heightmesh"]["placement"]
    assert pl["georeferenced"] is False and pl["frame"] == "local"
    for tile, world, _ in S.tiles(ts):
        np.testing.assert_array_equal(world[:3, :3], np.eye(3))  # translations only
        if "content" in tile:
            gltf, binary = S.read_glb(out / tile["content"]["uri"])
            pos, _ = S.glb_mesh(gltf, binary, "surface")
            e = pos + world[:3, 3]  # x = col·D, y = (rows − 1 − row)·D, z = height
            ri = np.rint(128 - e[:, 1] / 16.0).astype(int)
            ci = np.rint(e[:, 0] / 16.0).astype(int)
            np.testing.assert_allclose(e[:, 2], z.astype(np.float32)[ri, ci], atol=1e-3)
