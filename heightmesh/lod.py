"""Level-of-detail tiles: the pyramid's layout, coarse meshes on decimated samples,
and their error measured against every full-resolution sample, window by window.

Level 0 holds the leaves, tiles of ``tile_size`` cells sharing their border samples.
A tile of level k covers 2^k × 2^k leaves and is meshed on the raster's samples taken
every 2^k-th row and column of its region, so its vertices are real samples with
their own heights. Where a region's extent (in cells) along an axis is not a multiple
of 2^k (the last tiles of a raster whose size is not a power-of-two multiple of the
tile size), that axis takes the largest step ≤ 2^k that divides it: the samples still
reach the region's edge, the step is the same for every tile of that tile row or
column (so same-level neighbours still sample their shared border alike), and the
decimated grid stays an affine image of the region (no triangle can flip).

The bound of level k defaults to E × 2^k (:func:`level_bound`): a level-k tile is
seen from 2^k times as far as a leaf of the same screen size, so a bound growing as
fast keeps the screen-space error of every level alike.

Nothing here holds a region at full resolution: samples are read through a
``read(row0, col0, rows, cols)`` callable (heights as float64, NaN where invalid) in
blocks of at most ``block`` × ``block`` samples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .evaluation import rasterise_window
from .gridmesh import GridMesh
from .heightfield import HeightField

__all__ = [
    "TileSpec",
    "pyramid",
    "default_levels",
    "level_bound",
    "ArrayReader",
    "read_decimated",
    "read_lattice",
    "decimated_field",
    "mesh_tile",
    "measure_errors",
    "border_edges",
]

Reader = Callable[[int, int, int, int], np.ndarray]
DEFAULT_BLOCK = 1024


@dataclass(frozen=True)
class TileSpec:
    """One tile of the pyramid. ``window`` = (row0, col0, rows, cols) in full-resolution
    samples, shared border included; ``step`` = (row step, column step)."""

    level: int
    ty: int
    tx: int
    window: tuple[int, int, int, int]
    step: tuple[int, int]

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.level, self.ty, self.tx)

    @property
    def uri(self) -> str:
        """The content file, relative to the folder that holds tileset.json."""
        return f"tileset/{self.level}/{self.ty}/{self.tx}.glb"

    def children(self) -> list[tuple[int, int, int]]:
        """Keys of the four tiles of the level below that this one covers (some may
        not exist at the raster's edge)."""
        if self.level == 0:
            return []
        k, y, x = self.level - 1, 2 * self.ty, 2 * self.tx
        return [(k, y, x), (k, y, x + 1), (k, y + 1, x), (k, y + 1, x + 1)]


def level_bound(max_error: float, level: int) -> float:
    """The meshing bound of level ``level``: E × 2^k."""
    return float(max_error) * float(2 ** int(level))


def _tiles_along(n_samples: int, tile_size: int) -> int:
    return max(1, math.ceil((n_samples - 1) / tile_size))


def default_levels(shape, tile_size: int) -> int:
    """As many levels as reach one root tile."""
    n = max(_tiles_along(shape[0], tile_size), _tiles_along(shape[1], tile_size))
    return 1 + (math.ceil(math.log2(n)) if n > 1 else 0)


def _step(cells: int, k: int) -> int:
    s = min(2 ** k, max(cells, 1))
    while cells % s:
        s -= 1
    return s


def pyramid(shape, tile_size: int, levels: int | None = None) -> list[list[TileSpec]]:
    """The tiles of every level, leaves first: ``result[k]`` lists level k row by row."""
    rows, cols = int(shape[0]), int(shape[1])
    n = int(tile_size)
    if rows < 2 or cols < 2:
        raise ValueError(f"a raster of {rows} x {cols} samples has no cell to mesh")
    if n < 1:
        raise ValueError(f"tile size must be at least 1, got {tile_size}")
    top = default_levels(shape, n) if levels is None else int(levels)
    if top < 1:
        raise ValueError(f"--lod-levels must be at least 1, got {levels}")
    out = []
    for k in range(top):
        span = n * 2 ** k
        ny, nx = _tiles_along(rows, span), _tiles_along(cols, span)
        level = []
        for ty in range(ny):
            r0 = ty * span
            r1 = min(r0 + span, rows - 1)
            for tx in range(nx):
                c0 = tx * span
                c1 = min(c0 + span, cols - 1)
                level.append(TileSpec(k, ty, tx, (r0, c0, r1 - r0 + 1, c1 - c0 + 1),
                                      (_step(r1 - r0, k), _step(c1 - c0, k))))
        out.append(level)
    return out


# --------------------------------------------------------------------------- reading

class ArrayReader:
    """``read(row0, col0, rows, cols)`` over an in-memory height array (NaN = invalid),
    counting the samples each call returns (tests use it to check the block bound)."""

    def __init__(self, z):
        self.z = np.asarray(z, dtype=np.float64)
        self.largest = 0
        self.calls = 0

    def __call__(self, r0, c0, rows, cols):
        self.calls += 1
        self.largest = max(self.largest, int(rows) * int(cols))
        return self.z[r0:r0 + rows, c0:c0 + cols].copy()


def _blocks(start: int, count: int, size: int):
    for b in range(start, start + count, size):
        yield b, min(size, start + count - b)


def _chunks(idx: np.ndarray, block: int):
    """Runs of consecutive entries of the sorted ``idx`` spanning at most ``block``."""
    i, n = 0, len(idx)
    while i < n:
        j = int(np.searchsorted(idx, idx[i] + block, side="left"))
        j = max(j, i + 1)
        yield i, j
        i = j


def read_lattice(read: Reader, rows, cols, block: int = DEFAULT_BLOCK) -> np.ndarray:
    """The samples at every (row, col) of the sorted ``rows`` × ``cols``, read in
    windows of at most ``block`` × ``block`` full-resolution samples."""
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    out = np.empty((len(rows), len(cols)), dtype=np.float64)
    for i0, i1 in _chunks(rows, block):
        a, na = int(rows[i0]), int(rows[i1 - 1] - rows[i0] + 1)
        for j0, j1 in _chunks(cols, block):
            b, nb = int(cols[j0]), int(cols[j1 - 1] - cols[j0] + 1)
            z = np.asarray(read(a, b, na, nb), dtype=np.float64)
            if z.shape != (na, nb):
                raise ValueError(f"reader returned {z.shape} for a {na} x {nb} window")
            out[i0:i1, j0:j1] = z[np.ix_(rows[i0:i1] - a, cols[j0:j1] - b)]
    return out


def read_decimated(read: Reader, window, step, block: int = DEFAULT_BLOCK) -> np.ndarray:
    """The region's samples every ``step`` rows and columns, read block by block."""
    r0, c0, rows, cols = (int(v) for v in window)
    sr, sc = (int(v) for v in step)
    return read_lattice(read, np.arange(r0, r0 + rows, sr), np.arange(c0, c0 + cols, sc), block)


def decimated_field(z, window, step, *, transform=None, crs=None, cell_size=1.0) -> HeightField:
    """The decimated samples as a :class:`HeightField` whose pixel spacing is the
    decimated one (the mesher measures angles and normals in metres)."""
    from affine import Affine

    r0, c0 = int(window[0]), int(window[1])
    sr, sc = int(step[0]), int(step[1])
    if transform is not None:
        t = (transform @ Affine.translation(c0 + 0.5 - 0.5 * sc, r0 + 0.5 - 0.5 * sr)
             @ Affine.scale(sc, sr))
        return HeightField.from_array(z, transform=t, crs=crs)
    d = float(cell_size)
    return HeightField.from_array(z, transform=Affine(sc * d, 0.0, 0.0, 0.0, -sr * d, 0.0),
                                  cell_size=d)


def default_mesher(field: HeightField, bound: float) -> GridMesh:
    """heightmesh's own method at ``--max-error bound``."""
    from .pipeline import mesh

    return mesh(field, max_error=float(bound)).mesh


def mesh_tile(read: Reader, spec: TileSpec, bound: float, *, transform=None, crs=None,
              cell_size=1.0, mesher=None, block: int = DEFAULT_BLOCK):
    """Mesh one tile on its decimated samples within ``bound``.

    Returns (GridMesh in full-resolution (row, col) of the raster, vertex heights).
    An empty GridMesh when the region has no valid cell at this step."""
    z = read_decimated(read, spec.window, spec.step, block)
    field = decimated_field(z, spec.window, spec.step, transform=transform, crs=crs,
                            cell_size=cell_size)
    if not np.any(field.valid_cells()):
        return GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)), np.zeros(0)
    gm = (mesher or default_mesher)(field, bound)
    heights = field.z[gm.vertices[:, 0], gm.vertices[:, 1]]
    r0, c0 = spec.window[0], spec.window[1]
    verts = np.column_stack([r0 + gm.vertices[:, 0] * spec.step[0],
                             c0 + gm.vertices[:, 1] * spec.step[1]]).astype(np.int64)
    return GridMesh(verts, np.asarray(gm.faces, dtype=np.int64)), heights.astype(np.float64)


# --------------------------------------------------------------------------- errors

@dataclass
class TileErrors:
    """Vertical error of a tile's surface over the valid full-resolution samples it
    covers. ``uncovered`` counts valid samples of the window no triangle covers."""

    max_error: float
    rms_error: float
    worst: tuple[int, int] | None
    counted: int
    uncovered: int

    def as_dict(self) -> dict:
        return {"max_error": self.max_error, "rms_error": self.rms_error,
                "worst": list(self.worst) if self.worst else None,
                "counted_samples": self.counted, "uncovered_samples": self.uncovered}


def measure_errors(mesh: GridMesh, heights, read: Reader, window,
                   block: int = DEFAULT_BLOCK) -> TileErrors:
    """The exact vertical error of ``mesh`` (vertices in full-resolution (row, col),
    ``heights`` per vertex) at every valid sample of ``window``, block by block."""
    verts = np.ascontiguousarray(np.asarray(mesh.vertices, dtype=np.int64).reshape(-1, 2))
    faces = np.ascontiguousarray(np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3))
    vz = np.ascontiguousarray(np.asarray(heights, dtype=np.float64))
    vr, vc = np.ascontiguousarray(verts[:, 0]), np.ascontiguousarray(verts[:, 1])
    r0, c0, rows, cols = (int(v) for v in window)
    best, worst, n, total2, uncovered = 0.0, None, 0, 0.0, 0
    for a, na in _blocks(r0, rows, block):
        for b, nb in _blocks(c0, cols, block):
            z = np.asarray(read(a, b, na, nb), dtype=np.float64)
            interp = np.full((na, nb), np.nan)
            covered = np.zeros((na, nb), dtype=np.bool_)
            if len(faces):
                rasterise_window(vr, vc, vz, faces, a, b, interp, covered)
            valid = np.isfinite(z)
            uncovered += int(np.count_nonzero(valid & ~covered))
            use = valid & covered
            if not np.any(use):
                continue
            e = np.where(use, np.abs(interp - z), -1.0)
            k = int(np.argmax(e))
            if e.flat[k] > best or worst is None:
                best, worst = float(e.flat[k]), (a + k // nb, b + k % nb)
            ev = e[use]
            n += int(ev.size)
            # numpy's own pairwise sum, not np.dot: BLAS splits a dot product by its
            # thread count, and the bytes must not depend on the worker's threads
            total2 += float(np.sum(ev * ev))
    return TileErrors(best, math.sqrt(total2 / n) if n else 0.0, worst, n, uncovered)


# --------------------------------------------------------------------------- skirts

def border_edges(mesh: GridMesh, window) -> np.ndarray:
    """(k, 2) vertex indices: the mesh's boundary edges that lie on the window's
    outer border, in the faces' own direction (interior on the left)."""
    f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if not len(f):
        return np.zeros((0, 2), np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    nv = max(int(f.max()) + 1, 1)
    key = e[:, 0] * nv + e[:, 1]
    rev = e[:, 1] * nv + e[:, 0]
    e = e[~np.isin(key, rev)]
    v = np.asarray(mesh.vertices, dtype=np.int64)
    r0, c0, rows, cols = (int(x) for x in window)
    ra, ca, rb, cb = v[e[:, 0], 0], v[e[:, 0], 1], v[e[:, 1], 0], v[e[:, 1], 1]
    on = (((ra == r0) & (rb == r0)) | ((ra == r0 + rows - 1) & (rb == r0 + rows - 1))
          | ((ca == c0) & (cb == c0)) | ((ca == c0 + cols - 1) & (cb == c0 + cols - 1)))
    out = e[on]
    return out[np.lexsort((out[:, 1], out[:, 0]))] if len(out) else out
