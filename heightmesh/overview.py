"""The picture of a tiled run (``--report-png`` with ``mesh --tile-size`` and ``tiles``),
gathered from the tiles so that no process holds the raster at full resolution.

Every tile already holds its window, its mesh and the exact error at each of its samples;
it sends back its share of an overview of step k (:func:`picture.overview_step`):

- the samples (i·k, j·k) inside its owned window (the windows that cover every sample
  once), so each overview sample comes from exactly one tile;
- the largest |error| over each k × k block its window touches (a sample on a shared
  border has the same error in both tiles, the edge interpolation being canonical), so
  the client's element-wise maximum is the block maximum of the whole error map;
- the number of its vertices in each block, counted in its owned window (each welded
  vertex once);
- its edges in raster (row, col), only when it has few (its share of
  :func:`picture.wire_budget`, twice over): the client draws a wireframe when every tile
  sent its edges and the welded mesh has at most the budget, else a vertex-density tint.

The client holds the overview only: at most :data:`picture.OVERVIEW_LIMIT` samples a side.
"""
from __future__ import annotations

import math

import numpy as np


def _ceil_div(a: int, k: int) -> int:
    return -(-int(a) // int(k))


def edge_quota(window, shape, budget: int) -> int:
    """The most edges a tile sends: its share of the raster's samples of ``budget``,
    twice over (meshes are uneven), and a few for the smallest tiles."""
    _, _, nr, nc = window
    share = (nr * nc) / max(1, int(shape[0]) * int(shape[1]))
    return int(math.ceil(2.0 * budget * share)) + 64


def work_heights(z, offset: float) -> np.ndarray:
    """The heights as the tile's mesh carries them (``pipeline._shifted`` there and back)."""
    return (np.asarray(z, dtype=np.float64) + -float(offset)) + float(offset)


def tile_part(z, valid, error, window, owned, step: int, verts, faces, quota: int) -> dict:
    """One tile's share of the overview. ``z``, ``valid``, ``error`` cover the tile's
    ``window`` (error NaN where not meshed); ``verts`` (tile-local (row, col)) and
    ``faces`` its mesh; ``owned`` the part of the window the tile alone answers for."""
    k = int(step)
    r0, c0, nr, nc = (int(v) for v in window)
    onr, onc = int(owned[2]), int(owned[3])
    z = np.asarray(z, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    # the overview samples in the owned window
    i0, i1 = _ceil_div(r0, k), _ceil_div(r0 + onr, k)
    j0, j1 = _ceil_div(c0, k), _ceil_div(c0 + onc, k)
    rs = np.arange(i0, i1) * k - r0
    cs = np.arange(j0, j1) * k - c0
    zs = np.ascontiguousarray(z[np.ix_(rs, cs)])
    vs = np.ascontiguousarray(valid[np.ix_(rs, cs)])
    # the block maximum of the error over every sample of the window
    I0, J0 = r0 // k, c0 // k
    I1, J1 = (r0 + nr - 1) // k + 1, (c0 + nc - 1) // k + 1
    pad = np.full(((I1 - I0) * k, (J1 - J0) * k), -np.inf)
    e = np.asarray(error, dtype=np.float64)
    pad[r0 - I0 * k:r0 - I0 * k + nr, c0 - J0 * k:c0 - J0 * k + nc] = \
        np.where(np.isfinite(e), e, -np.inf)
    bm = pad.reshape(I1 - I0, k, J1 - J0, k).max(axis=(1, 3))
    bm[~np.isfinite(bm)] = np.nan
    del pad
    # vertices per block, in the owned window
    v = np.asarray(verts, dtype=np.int64).reshape(-1, 2)
    own = (v[:, 0] < onr) & (v[:, 1] < onc)
    counts = np.zeros((I1 - I0, J1 - J0), np.int64)
    np.add.at(counts, ((v[own, 0] + r0) // k - I0, (v[own, 1] + c0) // k - J0), 1)
    # the edges, when few
    edges = None
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if 3 * len(f) <= 2 * quota:  # at least 1.5 edges a face: else too many for sure
        from .picture import mesh_edges

        ix = mesh_edges(f)
        if len(ix) <= quota:
            a = v[ix[:, 0]] + (r0, c0)
            b = v[ix[:, 1]] + (r0, c0)
            swap = (a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1]))
            a[swap], b[swap] = b[swap].copy(), a[swap].copy()
            edges = np.column_stack([a, b]).astype(np.int64)
    return {"at": (i0, j0), "z": zs, "valid": vs, "block": (I0, J0), "error": bm,
            "vertices": counts, "edges": edges}


def combine(parts, shape, step: int, *, cell_size=1.0, plan=None, budget: int | None = None):
    """The run's :class:`~heightmesh.picture.Overview` from every tile's part (any order:
    placing, maximum and sums do not depend on it; the edges are sorted)."""
    from .picture import Overview, wire_budget

    k = int(step)
    R, C = int(shape[0]), int(shape[1])
    nI, nJ = _ceil_div(R, k), _ceil_div(C, k)
    z = np.full((nI, nJ), np.nan)
    valid = np.zeros((nI, nJ), bool)
    err = np.full((nI, nJ), np.nan)
    cnt = np.zeros((nI, nJ), np.int64)
    edges, drawn = [], True
    for p in parts:
        i0, j0 = p["at"]
        a, b = p["z"].shape
        z[i0:i0 + a, j0:j0 + b] = p["z"]
        valid[i0:i0 + a, j0:j0 + b] = p["valid"]
        I0, J0 = p["block"]
        a, b = p["error"].shape
        sl = (slice(I0, I0 + a), slice(J0, J0 + b))
        err[sl] = np.fmax(err[sl], p["error"])
        cnt[sl] += p["vertices"]
        if p["edges"] is None:
            drawn = False
        elif drawn:
            edges.append(p["edges"])
    out = None
    if drawn:
        out = np.unique(np.concatenate(edges), axis=0) if edges else np.zeros((0, 4), np.int64)
        if len(out) > (wire_budget() if budget is None else budget):
            out = None
    rows_l = cols_l = ()
    grid, size = (1, 1), 0
    if plan is not None:
        grid, size = tuple(plan.grid), int(plan.size)
        rows_l = tuple(int(r) for r in plan.line_rows()[1:-1])
        cols_l = tuple(int(c) for c in plan.line_cols()[1:-1])
    return Overview(shape=(R, C), step=k, z=z, valid=valid, error=err, vertices=cnt,
                    edges=out, cell_size=float(cell_size or 1.0), tile_size=size,
                    tile_grid=grid, border_rows=rows_l, border_cols=cols_l)
