"""OGC 3D Tiles 1.1: a level-of-detail pyramid whose geometric errors are measured.

Work splits in two so that it can run on Dask workers:

- :func:`build_tile` is pure and per tile: a tile's window, level and bound (and its
  parent's measured error) → the GLB bytes of its content and a small JSON-ready
  record (measured error, frame, bounding-box corners, counts).
- :func:`assemble` turns the records into ``tileset.json`` in the client: a tile
  declares the larger of its own measured error and its children's, so errors
  never rise toward the leaves, and its box encloses its children's boxes.

Layout (the contract): ``DIR/tileset.json``, content at ``DIR/tileset/{k}/{ty}/{tx}.glb``
(k = 0 for the leaves), URIs relative. Each tile's content is in its own
east-north-up frame (the tile's ``transform``, column-major; a child's is relative to
its parent's); the GLB holds the surface in a mesh named ``surface`` and the skirts
along the tile's outer edges in a mesh named ``skirt``.

Skirts hang from the tile's border edges along the ellipsoid normal. A crack between
two tiles is at most the sum of their errors; the higher one's skirt must reach down
across it, so a tile's skirt is as deep as its own error plus its parent's (the next
coarser level's measured error, the neighbour it most often meets), and never less
than the tile's declared geometric error: :func:`assemble` lists the tiles where the
declared error (which counts the children) came out deeper, and :func:`build_pyramid`
rebuilds those.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .earth import Placement, column_major, from_column_major, to_local
from .gridmesh import GridMesh
from .lod import (DEFAULT_BLOCK, TileSpec, border_edges, level_bound, measure_errors,
                  mesh_tile, pyramid)

__all__ = [
    "TileResult",
    "build_tile",
    "record_from_glb",
    "assemble",
    "skirt_shortfalls",
    "write_tileset",
    "build_pyramid",
    "box_corners",
    "MATERIAL",
]

#: one matte material for surface and skirts (glTF's default is fully metallic,
#: which renders black without an environment map)
MATERIAL = {"name": "terrain", "doubleSided": True,
            "pbrMetallicRoughness": {"baseColorFactor": [0.72, 0.70, 0.62, 1.0],
                                     "metallicFactor": 0.0, "roughnessFactor": 1.0}}

#: declared errors are rounded up to this step (metres), so they stay ≥ the measurement
ERROR_STEP = 1e-4


def _ceil_step(x: float, step: float = ERROR_STEP) -> float:
    v = math.ceil(float(x) / step) * step
    v = float(f"{v:.10g}")
    while v < x:
        v += step
    return v


@dataclass
class TileResult:
    glb: bytes | None  # None when the tile has no valid cell at its step
    record: dict[str, Any]


def box_corners(box, world) -> np.ndarray:
    """(8, 3) ECEF corners of a 3D Tiles ``box`` given in the frame ``world`` maps."""
    b = np.asarray(box, dtype=np.float64)
    c, axes = b[:3], b[3:].reshape(3, 3)
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    local = c + signs @ axes
    w = np.asarray(world, dtype=np.float64)
    return local @ w[:3, :3].T + w[:3, 3]


def _aabb_box(points, pad: float) -> list[float]:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = p.min(axis=0) - pad, p.max(axis=0) + pad
    c, h = (lo + hi) / 2.0, (hi - lo) / 2.0
    return [float(v) + 0.0 for v in (c[0], c[1], c[2], h[0], 0, 0, 0, h[1], 0, 0, 0, h[2])]


def _pad(points) -> float:
    """Room for float32 rounding of the content and float64 rounding of the frames."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    extent = float(np.max(np.abs(p))) if p.size else 0.0
    return 1e-3 + 4e-7 * extent


def _skirt(gm: GridMesh, faces, window, e, n, h, depth_units, pl: Placement, world, normals):
    """Skirt vertices (tile frame), outward faces and normals for the surface's border
    edges. The normals are the surface's at the border, so a skirt seen through a
    crack shades like the terrain beside it."""
    edges = border_edges(GridMesh(gm.vertices, faces), window)
    if not len(edges):
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3))
    used, inv = np.unique(edges.reshape(-1), return_inverse=True)
    inv = inv.reshape(-1, 2)
    top = to_local(world, pl.to_ecef(e[used], n[used], h[used]))
    low = to_local(world, pl.to_ecef(e[used], n[used], h[used] - depth_units))
    m = len(used)
    pos = np.concatenate([top, low])
    a, b = inv[:, 0], inv[:, 1]
    # interior lies left of a -> b (seen from above): (a, b', b), (a, a', b') face outward
    f = np.concatenate([np.stack([a, b + m, b], 1), np.stack([a, a + m, b + m], 1)])
    return pos, f.astype(np.int64), np.concatenate([normals[used], normals[used]])


def build_tile(read, spec: TileSpec, *, max_error: float, frame, placement: Placement,
               transform=None, crs=None, cell_size: float = 1.0, bound: float | None = None,
               parent_error: float | None = None, min_skirt_depth: float = 0.0,
               skirts: bool = True, mesher=None, mesh=None, errors=None,
               extras: dict | None = None, block: int = DEFAULT_BLOCK,
               generator: str | None = None) -> TileResult:
    """One tile of the pyramid: mesh (unless ``mesh`` = (GridMesh in raster (row, col),
    vertex heights) is given, e.g. a leaf of ``heightmesh tiles``), measure its error
    at every valid full-resolution sample of its window (unless ``errors``, the
    :class:`~heightmesh.lod.TileErrors` of that mesh, is given), place it, encode its GLB.

    ``frame``: the raster's output frame (:func:`heightmesh.coords.output_frame`);
    ``placement``: :func:`heightmesh.earth.placement` of it; ``transform``, ``crs``,
    ``cell_size``: the raster's (for the decimated field's pixel size).
    Errors in the record are in metres (heights × ``placement.height_factor``).
    """
    from . import __version__
    from .coords import orient_faces
    from .writers import encode_glb_meshes, vertex_normals

    t0 = time.perf_counter()
    k = spec.level
    bound = level_bound(max_error, k) if bound is None else float(bound)
    if mesh is None:
        gm, heights = mesh_tile(read, spec, bound, transform=transform, crs=crs,
                                cell_size=cell_size, mesher=mesher, block=block)
    else:
        gm, heights = mesh
    errs = errors if errors is not None else measure_errors(gm, heights, read, spec.window, block)
    factor = float(placement.height_factor)
    own = _ceil_step(errs.max_error * factor)
    record: dict[str, Any] = {
        "key": [k, spec.ty, spec.tx], "window": list(spec.window), "step": list(spec.step),
        "bound": bound, "error": own, "measured": errs.as_dict(), "uri": None,
        "triangles": int(gm.n_triangles), "vertices": int(gm.n_vertices),
        "skirt_triangles": 0, "skirt_depth": 0.0, "bytes": 0,
        "world": None, "corners": None, "heights": None}
    if gm.n_triangles == 0:
        record["seconds"] = round(time.perf_counter() - t0, 6)
        return TileResult(None, record)

    v = np.asarray(gm.vertices, dtype=np.int64)
    e, n = frame.xy(v[:, 0], v[:, 1])
    h = np.asarray(heights, dtype=np.float64)
    ecef = placement.to_ecef(e, n, h)
    world = placement.frame_at(placement.to_ecef(
        [(e.min() + e.max()) / 2.0], [(n.min() + n.max()) / 2.0], [(h.min() + h.max()) / 2.0])[0])
    local = to_local(world, ecef)
    faces = orient_faces(gm.faces, frame)
    normals = vertex_normals(local, faces)
    meshes = [("surface", local, faces, normals)]
    depth = 0.0
    if skirts:
        depth = _ceil_step(max(own + (parent_error if parent_error is not None else own),
                               float(min_skirt_depth), 1e-3))
        spos, sfaces, snormals = _skirt(gm, faces, spec.window, e, n, h, depth / factor,
                                        placement, world, normals)
        if len(sfaces):
            meshes.append(("skirt", spos, sfaces, snormals))
            record["skirt_triangles"] = int(len(sfaces))
    allp = np.concatenate([m[1] for m in meshes])
    box = _aabb_box(allp, _pad(allp))
    record.update(uri=spec.uri, skirt_depth=depth, world=column_major(world), box=box,
                  corners=box_corners(box, world).tolist(),
                  heights=[float(h.min()) * factor, float(h.max()) * factor])
    tile_extras = {"tile": [k, spec.ty, spec.tx], "window": list(spec.window),
                   "step": list(spec.step), "bound": bound, "max_error": own,
                   "triangles": int(gm.n_triangles),
                   "skirt_triangles": record["skirt_triangles"], "skirt_depth": depth,
                   # all the tileset needs of this tile, so a resumed run can read it back
                   "record": {x: record[x] for x in sorted(record) if x not in ("bytes", "seconds")}}
    if extras:
        tile_extras.update(extras)
    glb = encode_glb_meshes(meshes, generator=generator or f"heightmesh {__version__}",
                            extras=tile_extras, material=MATERIAL)
    record.update(bytes=len(glb), seconds=round(time.perf_counter() - t0, 6))
    return TileResult(glb, record)


def record_from_glb(data: bytes) -> dict:
    """The record :func:`build_tile` stored in a tile's GLB (``asset.extras.record``),
    with its byte count: what ``--resume`` needs to keep a tile without rebuilding it."""
    import json
    import struct

    magic, _, total = struct.unpack_from("<III", data, 0)
    if magic != 0x46546C67 or total != len(data):
        raise ValueError("not a complete GLB file")
    (jlen,) = struct.unpack_from("<I", data, 12)
    extras = json.loads(data[20:20 + jlen])["asset"].get("extras", {})
    if "record" not in extras:
        raise ValueError("this GLB is not a heightmesh tileset tile (no asset.extras.record)")
    return {**extras["record"], "bytes": len(data), "seconds": 0.0}


# --------------------------------------------------------------------------- tileset.json

def _children_keys(key):
    k, y, x = key
    if k == 0:
        return []
    return [(k - 1, 2 * y + i, 2 * x + j) for i in (0, 1) for j in (0, 1)]


def _declared(records: dict) -> dict:
    """Each tile's geometricError: max(own measured, children's declared)."""
    out: dict = {}
    for key in sorted(records, key=lambda t: t[0]):
        kids = [out[c] for c in _children_keys(key) if c in out]
        mine = records[key]["error"] if records[key]["uri"] else 0.0
        out[key] = max([mine] + kids)
    return out


def _live(records: dict) -> dict:
    """Tiles that carry content or have a descendant that does."""
    live: dict = {}
    for key in sorted(records, key=lambda t: t[0]):
        if records[key]["uri"] or any(c in live for c in _children_keys(key)):
            live[key] = records[key]
    return live


def skirt_shortfalls(records) -> list[tuple[tuple[int, int, int], float]]:
    """Tiles whose skirt is shallower than their declared geometric error, with the
    depth they need (rebuild them with ``min_skirt_depth``)."""
    recs = {tuple(r["key"]): r for r in records}
    g = _declared(recs)
    return [(key, g[key]) for key in sorted(recs)
            if recs[key]["uri"] and recs[key]["skirt_depth"] and recs[key]["skirt_depth"] < g[key]]


def assemble(records, placement: Placement, *, max_error: float, tile_size: int,
             generator: str | None = None, extras: dict | None = None) -> dict:
    """The tileset.json document (a dict) from the per-tile records."""
    from . import __version__

    recs = _live({tuple(r["key"]): r for r in records})
    if not recs:
        raise ValueError("no tile has any valid cell: nothing to put in a tileset")
    g = _declared(recs)
    worlds: dict = {}
    boxes: dict = {}
    for key in sorted(recs, key=lambda t: t[0]):
        r = recs[key]
        kids = [c for c in _children_keys(key) if c in recs]
        pts = [np.asarray(r["corners"])] if r["uri"] else []
        pts += [box_corners(boxes[c], worlds[c]) for c in kids]
        if r["world"] is not None:
            w = from_column_major(r["world"])
        else:  # no content of its own: a frame at the middle of its children's
            w = placement.frame_at(np.mean([worlds[c][:3, 3] for c in kids], axis=0))
        worlds[key] = w
        allp = np.concatenate(pts)
        loc = to_local(w, allp)
        boxes[key] = _aabb_box(loc, _pad(loc))

    def node(key, parent_world):
        r = recs[key]
        rel = worlds[key] if parent_world is None else np.linalg.inv(parent_world) @ worlds[key]
        t: dict[str, Any] = {
            "boundingVolume": {"box": boxes[key]}, "geometricError": g[key],
            "refine": "REPLACE", "transform": column_major(rel),
            "extras": {"level": key[0], "ty": key[1], "tx": key[2], "window": r["window"],
                       "measured_error": r["error"] if r["uri"] else None,
                       "triangles": r["triangles"], "skirt_triangles": r["skirt_triangles"]}}
        if r["uri"]:
            t["content"] = {"uri": r["uri"]}
        kids = [c for c in _children_keys(key) if c in recs]
        if kids:
            t["children"] = [node(c, worlds[key]) for c in kids]
        return t

    top = max(k[0] for k in recs)
    roots = sorted(k for k in recs if k[0] == top)
    relief = max((recs[k]["heights"][1] - recs[k]["heights"][0]) for k in recs if recs[k]["uri"])
    if len(roots) == 1:
        root = node(roots[0], None)
    else:  # fewer levels than reach one tile: a root without content over the top level
        w = placement.frame_at(np.mean([worlds[k][:3, 3] for k in roots], axis=0))
        pts = np.concatenate([box_corners(boxes[k], worlds[k]) for k in roots])
        loc = to_local(w, pts)
        root = {"boundingVolume": {"box": _aabb_box(loc, _pad(loc))},
                "geometricError": max(g[k] for k in roots), "refine": "REPLACE",
                "transform": column_major(w), "children": [node(k, w) for k in roots]}
    info = {"max_error": float(max_error), "tile_size": int(tile_size),
            "levels": top + 1, "error_unit": "metre",
            "coarse_bound": "max_error x 2^level, meshed on every 2^level-th sample",
            "placement": placement.describe()}
    if extras:
        info.update(extras)
    return {"asset": {"version": "1.1", "generator": generator or f"heightmesh {__version__}",
                      "extras": {"heightmesh": info}},
            # not rendering the tileset at all loses the whole relief
            "geometricError": _ceil_step(max(root["geometricError"], relief)),
            "root": root}


def write_tileset(path, tileset: dict) -> None:
    """tileset.json, atomically (sorted keys, no NaN)."""
    from .writers import _dumps, atomic_write_bytes

    atomic_write_bytes(path, (_dumps(tileset) + "\n").encode("ascii"))


# --------------------------------------------------------------------------- in process

def build_pyramid(field, out_dir, *, max_error: float, tile_size: int,
                  levels: int | None = None, skirts: bool = True, crs=None, mesher=None,
                  read=None, block: int = DEFAULT_BLOCK):
    """The whole pyramid of ``field`` in this process (the reference for the Dask
    runner of ``heightmesh tiles --tileset``): every tile from the root down (a
    tile's skirt depth needs its parent's error), its GLB written atomically, then
    tileset.json. Returns (tileset dict, records, placement)."""
    from .coords import output_frame
    from .earth import placement as make_placement
    from .lod import ArrayReader
    from .writers import atomic_write_bytes

    frame = output_frame(field, crs=crs)
    pl = make_placement(frame, field.crs)
    read = read or ArrayReader(np.where(field.valid, field.z, np.nan))
    specs = {s.key: s for level in pyramid(field.shape, tile_size, levels) for s in level}
    kw = dict(max_error=max_error, frame=frame, placement=pl, transform=field.transform,
              crs=field.crs, cell_size=field.cell_size, skirts=skirts, mesher=mesher,
              block=block)
    records: dict = {}

    def run(key, min_depth=0.0):
        k, y, x = key
        parent = records.get((k + 1, y // 2, x // 2))
        res = build_tile(read, specs[key], parent_error=parent["error"] if parent else None,
                         min_skirt_depth=min_depth, **kw)
        if res.glb is not None:
            path = os.path.join(out_dir, res.record["uri"])
            os.makedirs(os.path.dirname(path), exist_ok=True)
            atomic_write_bytes(path, res.glb)
        records[key] = res.record

    for key in sorted(specs, key=lambda t: (-t[0], t[1], t[2])):
        run(key)
    for key, need in skirt_shortfalls(list(records.values())):
        run(key, need)
    ts = assemble(list(records.values()), pl, max_error=max_error, tile_size=tile_size)
    write_tileset(os.path.join(out_dir, "tileset.json"), ts)
    return ts, [records[k] for k in sorted(records)], pl
