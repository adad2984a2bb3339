"""heightmesh.tileset: a 3D Tiles 1.1 pyramid of real heightmesh meshes with measured
geometric errors — structure, content checked independently, glTF-Validator, skirts,
placement, local frames, determinism.

No maintained 3D Tiles validator could be had here (CesiumGS's ``3d-tiles-validator`` is
not on this machine's npm registry, and no registry package ships the official 3D Tiles
JSON schemas), so the tileset's structure is checked below, rule by rule, and a real
viewer loads it in test_tileset_viewer.py.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from pyproj import CRS

import tileset_site as S
from helpers import assert_mesh_ok, gltf_validator_missing, run_gltf_validator, two_triangles
from heightmesh.evaluation import sample_errors
from heightmesh.gridmesh import GridMesh
from heightmesh.tileset import assemble, box_corners, record_from_glb, skirt_shortfalls

@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    ts, recs, pl, f = S.build(out)
    return out, ts, recs, pl, f


# --------------------------------------------------------------------------- structure

def test_layout_and_asset(site):
    out, ts, recs, pl, f = site
    doc = json.loads((out / "tileset.json").read_text())
    assert doc == json.loads(json.dumps(ts))
    assert doc["asset"]["version"] == "1.1"
    info = doc["asset"]["extras"]["heightmesh"]
    assert info["placement"]["georeferenced"] is True
    assert any("no vertical datum" in w for w in info["placement"]["warnings"])
    assert info["levels"] == 3
    tiles = S.tiles(doc)
    assert len(tiles) == 16 + 4 + 1
    for tile, _, _ in tiles:
        x = tile["extras"]
        uri = tile["content"]["uri"]
        assert uri == f"tileset/{x['level']}/{x['ty']}/{x['tx']}.glb"  # relative, the contract's tree
        assert (out / uri).is_file()
        assert tile["refine"] == "REPLACE"
        assert len(tile["transform"]) == 16 and len(tile["boundingVolume"]["box"]) == 12
        assert ("children" in tile) == (x["level"] > 0)
    assert doc["geometricError"] >= doc["root"]["geometricError"]


def test_geometric_errors_never_rise_toward_the_leaves(site):
    _, ts, recs, _, _ = site
    for tile, _, parent in S.tiles(ts):
        assert tile["geometricError"] >= tile["extras"]["measured_error"]
        if parent is not None:
            assert tile["geometricError"] <= parent["geometricError"]
    by_level = {}
    for r in recs:
        by_level.setdefault(r["key"][0], []).append(r["error"])
    # measured, not guessed: the leaves meet the bound, coarser levels measure more
    assert max(by_level[0]) <= 1.0 + 1e-4 and min(by_level[0]) > 0.99
    assert min(by_level[1]) > max(by_level[0]) and min(by_level[2]) > 0


def test_children_boxes_lie_inside_their_parents(site):
    _, ts, _, _, _ = site
    for tile, world, parent in S.tiles(ts):
        if parent is None:
            continue
        pworld = next(w for t, w, _ in S.tiles(ts) if t is parent)
        corners = box_corners(tile["boundingVolume"]["box"], world)
        local = (corners - pworld[:3, 3]) @ pworld[:3, :3]
        assert np.all(S.inside(local, parent["boundingVolume"]["box"], 1e-6))


# --------------------------------------------------------------------------- content

def test_every_tile_is_where_the_raster_says_and_within_its_declared_error(site):
    """An independent evaluation of each GLB's surface: its vertices taken back to the
    raster's grid through pyproj (no heightmesh placement code), checked as samples
    with their own heights, and the mesh evaluated at every sample of the raster."""
    out, ts, recs, _, f = site
    for tile, world, _ in S.tiles(ts):
        ri, ci, faces, gltf = S.surface_on_grid(out, tile, world, f)
        gm = GridMesh(np.column_stack([ri, ci]), faces)
        err = sample_errors(gm, f).summary()
        assert err["max_error"] <= tile["geometricError"]
        assert err["max_error"] == pytest.approx(tile["extras"]["measured_error"], abs=1e-4)
        assert err["nodata_covered"] == 0
        assert gm.n_triangles == tile["extras"]["triangles"]  # the surface alone, no skirt
        assert gltf["asset"]["extras"]["triangles"] == gm.n_triangles


def test_leaf_surfaces_are_clean_meshes_within_the_bound(site):
    out, ts, _, _, f = site
    for tile, world, _ in S.tiles(ts):
        if tile["extras"]["level"]:
            continue
        gltf, binary = S.read_glb(out / tile["content"]["uri"])
        pos, faces = S.glb_mesh(gltf, binary, "surface")
        row, col, _ = S.to_grid(world, pos, f)
        r0, c0, rows, cols = tile["extras"]["window"]
        gm = GridMesh(np.column_stack([np.rint(row) - r0, np.rint(col) - c0]).astype(np.int64), faces)
        sub = S.HeightField.from_array(f.z[r0:r0 + rows, c0:c0 + cols])
        assert_mesh_ok(gm, sub, max_error=1.0)


def test_content_and_skirts_lie_inside_their_boxes(site):
    out, ts, _, _, _ = site
    for tile, _, _ in S.tiles(ts):
        gltf, binary = S.read_glb(out / tile["content"]["uri"])
        assert [m["name"] for m in gltf["meshes"]] == ["surface", "skirt"]
        for name in ("surface", "skirt"):
            pos, _ = S.glb_mesh(gltf, binary, name)
            assert np.all(S.inside(pos, tile["boundingVolume"]["box"], 0.0))


def test_skirts_hang_from_the_tile_edges_deeper_than_the_declared_error(site):
    out, ts, _, _, _ = site
    for tile, _, _ in S.tiles(ts):
        gltf, binary = S.read_glb(out / tile["content"]["uri"])
        surf, _ = S.glb_mesh(gltf, binary, "surface")
        skirt, sfaces = S.glb_mesh(gltf, binary, "skirt")
        depth = gltf["asset"]["extras"]["skirt_depth"]
        assert depth >= tile["geometricError"]
        m = len(skirt) // 2
        top, low = skirt[:m], skirt[m:]
        # the top of the skirt is the surface's border, the bottom hangs `depth` below it
        d = np.linalg.norm(top[:, None, :] - surf[None, :, :], axis=2).min(axis=1)
        assert d.max() < 1e-3
        np.testing.assert_allclose(np.linalg.norm(top - low, axis=1), depth, atol=2e-3)
        assert np.all(low[:, 2] < top[:, 2])
        assert gltf["asset"]["extras"]["skirt_triangles"] == len(sfaces)


def test_every_glb_is_clean_under_the_gltf_validator(site):
    reason = gltf_validator_missing()
    if reason:
        pytest.skip(reason)
    out, ts, _, _, _ = site
    for tile, _, _ in S.tiles(ts):
        path = out / tile["content"]["uri"]
        code, report = run_gltf_validator(path)
        assert code == 0, (path, report["issues"])
        assert report["info"]["drawCallCount"] == 2


# --------------------------------------------------------------------------- variants

def test_the_same_pyramid_is_written_byte_for_byte(site, tmp_path):
    out, _, _, _, f = site
    S.build(tmp_path, f)
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    for rel in files:
        assert (out / rel).read_bytes() == (tmp_path / rel).read_bytes(), rel


def test_an_ungeoreferenced_raster_gets_a_local_frame(tmp_path):
    f = S.field(129, georeferenced=False)
    ts, recs, pl, _ = S.build(tmp_path, f, tile_size=64)
    info = ts["asset"]["extras"]["heightmesh"]["placement"]
    assert info["georeferenced"] is False and info["frame"] == "local"
    assert "cannot be placed on the globe" in info["warnings"][0]
    for tile, world, _ in S.tiles(ts):
        np.testing.assert_array_equal(world[:3, :3], np.eye(3))  # translations only
        gltf, binary = S.read_glb(tmp_path / tile["content"]["uri"])
        pos, _ = S.glb_mesh(gltf, binary, "surface")
        e = pos + world[:3, 3]
        # local frame: x = col·D, y = (rows − 1 − row)·D, z = height
        col, row = e[:, 0] / S.PIXEL, 128 - e[:, 1] / S.PIXEL
        ri, ci = np.rint(row).astype(int), np.rint(col).astype(int)
        np.testing.assert_allclose(e[:, 2], f.z[ri, ci], atol=1e-3)


def test_heights_in_feet_give_errors_in_metres(tmp_path):
    wkt = CRS("EPSG:32633+6360").to_wkt()  # NAVD88 height (ftUS): no grid here
    f = S.field(129, crs=wkt, lake=False)
    ts, recs, pl, _ = S.build(tmp_path, f, tile_size=64)
    assert pl.height_factor == pytest.approx(0.3048006096)
    assert "converted to metres" in ts["asset"]["extras"]["heightmesh"]["placement"]["warnings"][0]
    for r in recs:
        assert r["error"] == pytest.approx(r["measured"]["max_error"] * pl.height_factor, abs=1e-4)
        assert r["error"] >= r["measured"]["max_error"] * pl.height_factor


def test_a_tile_without_valid_cells_is_left_out(tmp_path):
    f = S.field(129, lake=False)
    f.z[:, :65] = np.nan  # the western half is nodata
    f.valid[:, :65] = False
    ts, recs, _, _ = S.build(tmp_path, f, tile_size=32)
    keys = {tuple(t["extras"][k] for k in ("level", "ty", "tx")) for t, _, _ in S.tiles(ts)}
    assert (0, 0, 0) not in keys and (0, 0, 3) in keys
    assert not (tmp_path / "tileset/0/0/0.glb").exists()
    assert all(t["extras"]["measured_error"] is not None for t, _, _ in S.tiles(ts))


def test_skirts_deeper_than_the_children_need_are_rebuilt(tmp_path):
    """A leaf far worse than its parent (a deliberately poor leaf mesher) raises the
    parent's declared error above its skirt: the pyramid rebuilds that skirt deeper."""
    from heightmesh.lod import default_mesher

    def poor_leaves(field, bound):
        if bound > 1.0:
            return default_mesher(field, bound)
        return two_triangles(*field.shape)

    f = S.field(129, lake=False)
    ts, recs, pl, _ = S.build(tmp_path, f, tile_size=64, mesher=poor_leaves)
    assert skirt_shortfalls(recs) == []
    root = ts["root"]
    assert root["geometricError"] > root["extras"]["measured_error"]  # raised by the leaves
    gltf, _ = S.read_glb(tmp_path / root["content"]["uri"])
    assert gltf["asset"]["extras"]["skirt_depth"] >= root["geometricError"]


def test_assemble_keeps_a_root_over_several_top_tiles(site):
    _, _, recs, pl, _ = site
    leaves = [r for r in recs if r["key"][0] == 0]
    ts = assemble(leaves, pl, max_error=1.0, tile_size=128)
    root = ts["root"]
    assert "content" not in root and len(root["children"]) == 16
    assert root["geometricError"] == max(r["error"] for r in leaves)
    for tile, world, parent in S.tiles(ts):
        if parent is root:
            corners = box_corners(tile["boundingVolume"]["box"], world)
            rw = S.walk(root).__next__()[1]
            local = (corners - rw[:3, 3]) @ rw[:3, :3]
            assert np.all(S.inside(local, root["boundingVolume"]["box"], 1e-6))


def test_each_glb_carries_its_record_so_a_resumed_run_can_reassemble(site):
    out, ts, recs, pl, _ = site
    back = [record_from_glb((out / r["uri"]).read_bytes()) for r in recs]
    for a, b in zip(recs, back):
        assert {k: v for k, v in a.items() if k != "seconds"} == \
            {k: v for k, v in json.loads(json.dumps(b)).items() if k != "seconds"}
    assert assemble(back, pl, max_error=1.0, tile_size=128) == json.loads(json.dumps(ts))
    with pytest.raises(ValueError, match="not a heightmesh tileset tile"):
        from heightmesh.writers import encode_glb

        record_from_glb(encode_glb(np.eye(3), [[0, 1, 2]]))


@pytest.mark.parametrize("flip", [False, True])
def test_triangles_face_up_and_skirts_face_out_whatever_the_transform(tmp_path, flip):
    from affine import Affine

    z = S.terrain(129, lake=False)
    t = (Affine(S.PIXEL, 0.0, 492000.0, 0.0, S.PIXEL, 5200000.0) if flip  # south-up
         else Affine(S.PIXEL, 0.0, 492000.0, 0.0, -S.PIXEL, 5210000.0))
    f = S.HeightField.from_array(z, transform=t, crs=S.UTM33N)
    ts, _, _, _ = S.build(tmp_path, f, tile_size=64)
    for tile, _, _ in S.tiles(ts):
        gltf, binary = S.read_glb(tmp_path / tile["content"]["uri"])
        pos, faces = S.glb_mesh(gltf, binary, "surface")
        a, b, c = pos[faces[:, 0]], pos[faces[:, 1]], pos[faces[:, 2]]
        up = np.cross(b - a, c - a)[:, 2]
        assert np.all(up > 0)  # counter-clockwise seen from above in the tile frame
        skirt, sf = S.glb_mesh(gltf, binary, "skirt")
        centre = pos.mean(axis=0)
        n = np.cross(skirt[sf[:, 1]] - skirt[sf[:, 0]], skirt[sf[:, 2]] - skirt[sf[:, 0]])
        mid = skirt[sf].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", n[:, :2], (mid - centre)[:, :2]) > 0)  # outward
