"""A small georeferenced terrain and its 3D Tiles pyramid, shared by the tileset tests:
built by the real command (:func:`build_cli`: ``heightmesh tiles --tileset`` on a GeoTIFF
of the terrain, on a local Dask cluster) or by the in-process reference
(:func:`build`, :func:`heightmesh.tileset.build_pyramid`)."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from heightmesh.heightfield import HeightField

UTM33N = "EPSG:32633"
PIXEL = 16.0  # 513 samples: 8.19 km, wide enough for the Earth's curvature to show


def terrain(size: int = 513, seed: int = 11, lake: bool = True) -> np.ndarray:
    """Two massifs, a valley and fractal roughness, 0 … ~1200 m; a nodata lake (NaN)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / (size - 1.0)
    z = (900.0 * np.exp(-((x - 0.35) ** 2 + (y - 0.4) ** 2) / 0.03)
         + 650.0 * np.exp(-((x - 0.75) ** 2 + (y - 0.7) ** 2) / 0.02)
         + 200.0 * x + 120.0 * np.sin(6.0 * y))
    n = 512
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    spec = f ** -1.9 * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    spec[0, 0] = 0.0
    noise = np.fft.irfft2(spec, s=(n, n))
    noise = np.pad(noise, ((0, max(0, size - n)),) * 2, mode="wrap")[:size, :size]
    z = z + 60.0 * noise / np.abs(noise).max() + 150.0
    if lake:
        z[(np.hypot(x - 0.62, y - 0.25) < 0.035)] = np.nan
    return z


def field(size: int = 513, *, crs=UTM33N, georeferenced=True, lake=True) -> HeightField:
    from affine import Affine

    z = terrain(size, lake=lake)
    if not georeferenced:
        return HeightField.from_array(z, cell_size=PIXEL)
    t = Affine(PIXEL, 0.0, 492000.0, 0.0, -PIXEL, 5210000.0)
    return HeightField.from_array(z, transform=t, crs=crs)


def build(out_dir, f: HeightField | None = None, *, max_error=1.0, tile_size=128, **kw):
    """The pyramid of ``f`` (default: :func:`field`) in ``out_dir``: (tileset, records,
    placement, field)."""
    from heightmesh.tileset import build_pyramid

    f = f if f is not None else field()
    ts, recs, pl = build_pyramid(f, str(out_dir), max_error=max_error, tile_size=tile_size, **kw)
    return ts, recs, pl, f


def write_site(path, size: int = 513, lake: bool = True):
    """The terrain as a float32 GeoTIFF (NaN nodata) in UTM 33N, 16 m pixels; the field as
    heightmesh reads it back (float32 heights)."""
    import rasterio
    from affine import Affine

    from heightmesh.readers import read

    z = terrain(size, lake=lake).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", width=size, height=size, count=1,
                       dtype="float32", crs=UTM33N, nodata=float("nan"),
                       transform=Affine(PIXEL, 0.0, 492000.0, 0.0, -PIXEL, 5210000.0)) as ds:
        ds.write(z, 1)
    return read(str(path))


def build_cli(out_dir, tif, *args, workers=2, max_error=1.0, tile_size=128):
    """``heightmesh tiles TIF --tileset`` into ``out_dir``: (tileset dict, manifest,
    CliRunner result)."""
    from click.testing import CliRunner

    from heightmesh.cli import main

    argv = ["tiles", str(tif), "--max-error", str(max_error), "--tile-size", str(tile_size),
            "--tileset", "--out-dir", str(out_dir), "--workers", str(workers), *map(str, args)]
    res = CliRunner().invoke(main, argv, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    ts = json.loads((Path(out_dir) / "tileset.json").read_text())
    man = json.loads((Path(out_dir) / "manifest.json").read_text())
    return ts, man, res


def read_glb(path) -> tuple[dict, bytes]:
    data = Path(path).read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and total == len(data)
    jlen, _ = struct.unpack_from("<II", data, 12)
    gltf = json.loads(data[20:20 + jlen])
    blen, _ = struct.unpack_from("<II", data, 20 + jlen)
    return gltf, data[28 + jlen:28 + jlen + blen]


def glb_mesh(gltf: dict, binary: bytes, name: str):
    """(positions (n, 3) float64 in the tile's frame, z up; faces (m, 3)) of the named mesh,
    node translation applied and glTF's y-up turned back to z-up."""
    idx = [i for i, m in enumerate(gltf["meshes"]) if m.get("name") == name]
    if not idx:
        return None
    (mi,) = idx
    node = next(n for n in gltf["nodes"] if n["mesh"] == mi)
    prim = gltf["meshes"][mi]["primitives"][0]

    def accessor(i):
        acc = gltf["accessors"][i]
        view = gltf["bufferViews"][acc["bufferView"]]
        dtype = {5126: "<f4", 5123: "<u2", 5125: "<u4"}[acc["componentType"]]
        width = 3 if acc["type"] == "VEC3" else 1
        start = view["byteOffset"] + acc.get("byteOffset", 0)
        return np.frombuffer(binary, dtype=dtype, count=acc["count"] * width,
                             offset=start).reshape(acc["count"], width) if width > 1 else \
            np.frombuffer(binary, dtype=dtype, count=acc["count"], offset=start)

    gl = accessor(prim["attributes"]["POSITION"]).astype(np.float64) + node["translation"]
    pos = np.column_stack([gl[:, 0], -gl[:, 2], gl[:, 1]])  # (x, y, z) glTF -> (E, N, U)
    faces = accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
    return pos, faces


def walk(tile: dict, parent_world=None, parent=None):
    """Every tile with its world matrix (tile frame -> ECEF) and its parent, root first."""
    from heightmesh.earth import from_column_major

    m = from_column_major(tile.get("transform", np.eye(4).reshape(-1).tolist()))
    world = m if parent_world is None else parent_world @ m
    yield tile, world, parent
    for child in tile.get("children", []):
        yield from walk(child, world, tile)


def tiles(ts: dict) -> list:
    """(tile, world matrix, parent) for every tile of a tileset document."""
    return list(walk(ts["root"]))


def inside(points, box, tol):
    """Which points lie in an axis-aligned 3D Tiles ``box`` (in the box's frame)."""
    b = np.asarray(box, dtype=np.float64)
    c, axes = b[:3], b[3:].reshape(3, 3)
    # axis-aligned boxes here: half-lengths on the diagonal
    assert np.count_nonzero(axes - np.diag(np.diag(axes))) == 0
    half = np.diag(axes)
    return np.all(np.abs(np.asarray(points) - c) <= half + tol, axis=1)


def to_grid(world, local, f):
    """Tile-frame positions -> (row, col, height) on the raster, with pyproj directly
    (no heightmesh placement code)."""
    from pyproj import CRS, Transformer

    ecef = local @ world[:3, :3].T + world[:3, 3]
    back = Transformer.from_crs("EPSG:4978", CRS(UTM33N).to_3d(), always_xy=True)
    e, n, h = back.transform(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    col, row = ~f.transform @ (np.asarray(e), np.asarray(n))
    return np.asarray(row) - 0.5, np.asarray(col) - 0.5, np.asarray(h)


def surface_on_grid(out_dir, tile, world, f):
    """A tile's surface mesh taken back to the raster's grid: (rows, cols, faces, gltf),
    after checking that each vertex lands on a sample and carries its height."""
    gltf, binary = read_glb(Path(out_dir) / tile["content"]["uri"])
    pos, faces = glb_mesh(gltf, binary, "surface")
    row, col, h = to_grid(world, pos, f)
    ri, ci = np.rint(row).astype(np.int64), np.rint(col).astype(np.int64)
    assert np.abs(row - ri).max() < 1e-4 and np.abs(col - ci).max() < 1e-4  # 16 m pixels
    np.testing.assert_allclose(h, f.z[ri, ci], atol=2e-3)  # each vertex a sample, its height
    return ri, ci, faces, gltf
