"""Tiled meshing of rasters larger than one process: the plan, the shared borders, one
tile's mesh, the weld and the exact global figures (``docs/tiles.md``).

A raster of R × C samples is cut into tiles of N × N cells: tile (ty, tx) holds the
samples rows ty·N … min((ty+1)·N, R−1) and columns tx·N … min((tx+1)·N, C−1), so
neighbours share their border row or column of samples. Every tile is meshed on its own
(any worker, any order) and the meshes weld without cracks because

- the vertices on a shared border are decided from that border alone
  (:func:`border_choice`): the border's heights and the validity of the cells on both of
  its sides, which each neighbour reads through a halo of at least one sample. Every
  sample where either side's domain starts or stops along the line is a vertex (so a
  nodata edge that leaves the border at a sample only one side has cells beside makes no
  T-junction), and between those the longest edges whose samples all stay within the
  bound (greedy from the lower end, the evaluator's own edge interpolation, so the
  border samples hold ``--max-error`` to the last bit in both tiles);
- each tile's initial mesh is seeded with exactly those vertices on its shared sides
  (:func:`seed_borders`, through ``pipeline.mesh(..., seed=)``): boundary edges split at
  the chosen samples, template vertices that were not chosen removed, the border vertices
  marked ``fixed``. No pass removes a fixed vertex or splits an edge between two fixed
  vertices, boundary edges are never swapped, and the completion never needs a border
  sample (they are all within the bound), so the border survives to the final mesh —
  which is checked (:func:`check_borders`), so a broken promise fails loudly instead of
  leaving a crack.

Global values every tile shares come from the header and one windowed pass
(:func:`window_stats`, :func:`global_stats`): the integer re-centring offset (exact
minimum and maximum, so tiled errors are the untiled evaluator's to the bit), the τ
default (percentiles from merged per-window histograms), the number of levels (from the
tile size), the output frame (the whole raster's).
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from .jit import kernel

from .evaluation import _edge_interp

#: default --tile-size: a 1025² tile meshes in well under a GiB and tens of seconds
DEFAULT_TILE_SIZE = 1024
#: bins of each window's height histogram (the τ default's percentiles)
HIST_BINS = 1024
#: bytes the client needs per welded triangle: measured 220 (fBm 4097² at 5 m, 541,549
#: triangles: the tiles' meshes, the weld, the placed positions and the encoded GLB at
#: once; docs/tiles.md), with a margin
WELD_BYTES_PER_TRIANGLE = 256


# --------------------------------------------------------------------------- the plan

@dataclass(frozen=True)
class TilePlan:
    """Tiles of ``size`` × ``size`` cells over a raster of ``shape`` samples."""

    shape: tuple
    size: int

    @property
    def grid(self) -> tuple[int, int]:
        """(tile rows, tile columns)."""
        return (max(1, -(-(self.shape[0] - 1) // self.size)),
                max(1, -(-(self.shape[1] - 1) // self.size)))

    def tiles(self):
        """Every (ty, tx), row by row."""
        ny, nx = self.grid
        return [(ty, tx) for ty in range(ny) for tx in range(nx)]

    def window(self, ty: int, tx: int) -> tuple[int, int, int, int]:
        """(row0, col0, rows, cols) of tile (ty, tx), its shared borders included."""
        r0, c0 = ty * self.size, tx * self.size
        r1 = min(r0 + self.size, self.shape[0] - 1)
        c1 = min(c0 + self.size, self.shape[1] - 1)
        return (r0, c0, r1 - r0 + 1, c1 - c0 + 1)

    def owned(self, ty: int, tx: int) -> tuple[int, int, int, int]:
        """The tile's window less its bottom row and right column where a neighbour has
        them: these windows cover every sample once (the statistics pass)."""
        ny, nx = self.grid
        r0, c0, nr, nc = self.window(ty, tx)
        return (r0, c0, nr - (ty < ny - 1), nc - (tx < nx - 1))

    def shared(self, ty: int, tx: int) -> dict[str, bool]:
        """Which sides of the tile are a border with a neighbour (T, B, L, R)."""
        ny, nx = self.grid
        return {"T": ty > 0, "B": ty < ny - 1, "L": tx > 0, "R": tx < nx - 1}

    def line_rows(self) -> np.ndarray:
        """Rows of samples on a tile's top or bottom side (shared or the raster's edge)."""
        ny, _ = self.grid
        return np.array(sorted({min(k * self.size, self.shape[0] - 1) for k in range(ny + 1)}))

    def line_cols(self) -> np.ndarray:
        _, nx = self.grid
        return np.array(sorted({min(k * self.size, self.shape[1] - 1) for k in range(nx + 1)}))


def tile_levels(size: int, shape, levels: int | None = None) -> int:
    """M for every tile: from the tile size (the default rule on an (N+1)² tile), never
    more than the raster allows."""
    from .wavelets import default_levels, max_levels

    M = default_levels((size + 1, size + 1)) if levels is None else int(levels)
    return max(1, min(M, max_levels(shape)))


def halo_window(plan: TilePlan, ty: int, tx: int, halo: int) -> tuple[int, int, int, int]:
    """The tile's window grown by ``halo`` samples on every side, clipped to the raster."""
    r0, c0, nr, nc = plan.window(ty, tx)
    R, C = plan.shape
    a0, b0 = max(0, r0 - halo), max(0, c0 - halo)
    a1, b1 = min(R - 1, r0 + nr - 1 + halo), min(C - 1, c0 + nc - 1 + halo)
    return (a0, b0, a1 - a0 + 1, b1 - b0 + 1)


# --------------------------------------------------------------------------- global stats

def window_stats(path, window, read_kw, shape=None) -> dict:
    """One window's share of the global statistics: valid count, exact min and max, a
    histogram of its heights over its own range, and whether a valid cell starts in it
    (read one sample further down and right, where the raster goes on)."""
    from .readers import read

    r0, c0, nr, nc = window
    er = int(shape is not None and r0 + nr < shape[0])
    ec = int(shape is not None and c0 + nc < shape[1])
    f = read(path, window=(r0, c0, nr + er, nc + ec), **read_kw)
    v = f.valid
    cells = bool((v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]).any()) \
        if v.shape[0] > 1 and v.shape[1] > 1 else False
    own = v[:nr, :nc]
    z = f.z[:nr, :nc][own]
    out = {"window": list(window), "valid": int(z.size), "min": None, "max": None,
           "hist": None, "cells": cells, "warnings": list(f.warnings)}
    if z.size:
        lo, hi = float(z.min()), float(z.max())
        out["min"], out["max"] = lo, hi
        if hi > lo:
            h, _ = np.histogram(z, bins=HIST_BINS, range=(lo, hi))
            out["hist"] = h.astype(np.int64)
    return out


def windowed_stats(path, read_kw, shape, size: int = 2048) -> dict:
    """The global statistics of a raster from one pass over windows of ``size``², in
    this process (``heightmesh info`` on a raster too big to read whole)."""
    plan = TilePlan(tuple(shape), size)
    parts = [window_stats(path, plan.owned(*t), read_kw, shape) for t in plan.tiles()]
    g = global_stats(parts)
    g["cells"] = any(p["cells"] for p in parts)
    g["warnings"] = sorted({w for p in parts for w in p["warnings"]})
    return g


def _quantile(parts, q: float, lo: float, hi: float) -> float:
    """The height below which a share ``q`` of the samples lie, from per-window
    histograms (linear within each bin): within one bin width of the exact value."""
    n = sum(p["valid"] for p in parts)
    target = q * n
    edges, cums, consts = [], [], []
    for p in parts:
        if p["hist"] is None:
            consts.append((p["min"], p["valid"]))
        else:
            edges.append((p["min"], p["max"]))
            cums.append(np.concatenate([[0], np.cumsum(p["hist"])]))
    E = np.array(edges, dtype=np.float64).reshape(-1, 2)
    Cm = np.array(cums, dtype=np.float64).reshape(len(cums), -1) if cums else np.zeros((0, 1))

    def below(x):
        total = 0.0
        if len(E):
            t = np.clip((x - E[:, 0]) / (E[:, 1] - E[:, 0]), 0.0, 1.0) * HIST_BINS
            k = np.minimum(np.floor(t).astype(np.int64), HIST_BINS - 1)
            rows = np.arange(len(E))
            part = Cm[rows, k] + (t - k) * (Cm[rows, k + 1] - Cm[rows, k])
            total += float(part.sum())
        for v, c in consts:
            if x >= v:
                total += c
        return total

    a, b = lo, hi
    for _ in range(200):
        mid = 0.5 * (a + b)
        if mid <= a or mid >= b:
            break
        if below(mid) < target:
            a = mid
        else:
            b = mid
    return 0.5 * (a + b)


def global_stats(parts) -> dict:
    """The statistics every tile shares, from the windows' parts (in window order, so
    the result does not depend on which worker finished first)."""
    from .wavelets import TAU_FRACTION, DELTA_D_FRACTION

    have = [p for p in parts if p["valid"]]
    valid = int(sum(p["valid"] for p in parts))
    if not have:
        return {"valid_samples": 0, "min": None, "max": None, "offset": 0.0, "tau": 0.0,
                "delta_d": 0.0, "range": 0.0}
    vmin = min(p["min"] for p in have)
    vmax = max(p["max"] for p in have)
    mid = 0.5 * (float(vmin) + float(vmax))  # pipeline._offset's rule, on exact extremes
    offset = float(np.floor(mid)) if np.isfinite(mid) and abs(mid) < 2.0 ** 52 else 0.0
    if vmax > vmin:
        r = _quantile(have, 0.995, vmin, vmax) - _quantile(have, 0.005, vmin, vmax)
    else:
        r = 0.0
    if r <= 0:
        r = float(vmax - vmin)
    scale = max(abs(vmin - offset), abs(vmax - offset))
    floor = 1e-9 * (1.0 + scale)  # wavelets._floor_threshold, on the centred heights
    return {"valid_samples": valid, "min": float(vmin), "max": float(vmax), "offset": offset,
            "range": float(r), "tau": max(TAU_FRACTION * r, floor),
            "delta_d": max(DELTA_D_FRACTION * r, floor)}


# --------------------------------------------------------------------------- borders

@kernel
def _simplify(z, lo, hi, bound, out, n):
    """Greedy 1-D simplification of samples lo..hi (all valid): from each chosen vertex the
    longest edge whose samples all stay within ``bound``, measured with the evaluator's
    edge interpolation. Appends the chosen indices after lo to ``out``."""
    i = lo
    while i < hi:
        best = i + 1
        j = i + 2
        while j <= hi:
            ok = True
            for k in range(i + 1, j):
                if abs(_edge_interp(z[i], z[j], 0, i, 0, j, 0, k) - z[k]) > bound:
                    ok = False
                    break
            if not ok:
                break
            best = j
            j += 1
        out[n] = best
        n += 1
        i = best
    return n


def border_choice(z: np.ndarray, side_a: np.ndarray, side_b: np.ndarray,
                  bound: float) -> np.ndarray:
    """The vertices of one shared border: indices into its samples.

    ``z`` (n,) the border's heights (centred, as the mesh sees them); ``side_a``,
    ``side_b`` (n−1,) whether the cell beside each segment is valid on either side.
    A sample is a vertex where either side's coverage of the line starts or stops; in
    between, :func:`_simplify` keeps the fewest the bound needs (greedily). Both
    neighbours call this with the same arrays, so they choose the same vertices.
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    a = np.asarray(side_a, dtype=bool)
    b = np.asarray(side_b, dtype=bool)
    n = len(z)
    if n < 2:
        return np.zeros(0, np.int64)
    status = a.astype(np.int8) + 2 * b.astype(np.int8)
    out = np.empty(n, np.int64)
    m = 0
    k = 0
    while k < n - 1:
        if status[k] == 0:
            k += 1
            continue
        j = k
        while j + 1 < n - 1 and status[j + 1] == status[k]:
            j += 1
        # segments k..j share one status: samples k..j+1
        if m == 0 or out[m - 1] != k:
            out[m] = k
            m += 1
        m = _simplify(z, k, j + 1, float(bound), out, m)
        k = j + 1
    return np.unique(out[:m])


def tile_borders(halo_z, halo_valid, hw, window, shared, bound):
    """Chosen border samples of one tile, per shared side, as tile-local (row, col), and
    the validity of the cells on both sides of each shared line (for the weld's check).

    ``halo_z``/``halo_valid``: the tile's window grown by a halo (``hw`` its window);
    every shared side has at least one sample of halo beyond it.
    """
    a0, b0 = hw[0], hw[1]
    r0, c0, nr, nc = window
    lr, lc = r0 - a0, c0 - b0  # the tile's origin in the halo array
    v = halo_valid
    cells = v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]
    out, beside = {}, {}
    for side, on in shared.items():
        if not on:
            continue
        if side in "TB":
            r = lr if side == "T" else lr + nr - 1
            zs = halo_z[r, lc:lc + nc]
            above = cells[r - 1, lc:lc + nc - 1]
            below = cells[r, lc:lc + nc - 1]
            k = border_choice(zs, above, below, bound)
            out[side] = np.stack([np.full(len(k), r - lr), k], 1)
            beside[("row", r0 + r - lr)] = (above.copy(), below.copy(), c0)
        else:
            c = lc if side == "L" else lc + nc - 1
            zs = halo_z[lr:lr + nr, c]
            left = cells[lr:lr + nr - 1, c - 1]
            right = cells[lr:lr + nr - 1, c]
            k = border_choice(zs, left, right, bound)
            out[side] = np.stack([k, np.full(len(k), c - lc)], 1)
            beside[("col", c0 + c - lc)] = (left.copy(), right.copy(), r0)
    return {s: np.asarray(p, dtype=np.int64).reshape(-1, 2) for s, p in out.items()}, beside


def _on_side(side, r, c, nr, nc):
    return {"T": r == 0, "B": r == nr - 1, "L": c == 0, "R": c == nc - 1}[side]


def seed_borders(hm, chosen: dict[str, np.ndarray], shape) -> None:
    """Make the tile's shared sides carry exactly the chosen vertices, and fix them.

    Runs on the loaded template mesh (``pipeline.mesh(..., seed=)``). First every vertex
    on a shared side that was not chosen is removed: the cells on both sides of it along
    the line are the tile's (else it would have been chosen), so the boundary runs
    straight through it and it always goes, its hole re-filled as the removal pass does.
    Then the chosen samples are inserted, each splitting the boundary edge it lies on and
    legalised (Delaunay flips of the inner edges, so no vertex gathers a fan).
    """
    nr, nc = shape
    want = np.zeros(nr * nc, bool)
    for pts in chosen.values():
        want[pts[:, 0] * nc + pts[:, 1]] = True
    line = np.zeros((nr, nc), bool)
    for side in chosen:
        line[{"T": (0, slice(None)), "B": (nr - 1, slice(None)), "L": (slice(None), 0),
              "R": (slice(None), nc - 1)}[side]] = True
    line = line.ravel()
    # 1. the vertices on shared sides that were not chosen go
    nv = int(hm.cnt[0])
    live = np.flatnonzero(hm.VI[:nv, 2] >= 0)
    flat = hm.VI[live, 0].astype(np.int64) * nc + hm.VI[live, 1]
    drop = live[line[flat] & ~want[flat]]
    gone = hm.remove_vertices(drop)
    if not gone.all():
        v = drop[~gone][0]
        raise RuntimeError(f"tile border: the template vertex at (row {int(hm.VI[v, 0])}, "
                           f"col {int(hm.VI[v, 1])}) could not be removed")
    # 2. the chosen samples split the boundary edges they lie on (samples where the tile
    #    has no cells are outside its mesh and stay out)
    todo = np.flatnonzero(want)
    hm.insert_samples(todo[hm.vid[todo] < 0], legalize=True)
    # 3. every chosen vertex the tile has is fixed
    ids = hm.vid[todo]
    hm.fixed[ids[ids >= 0]] = 1


def check_borders(gm, chosen: dict[str, np.ndarray], valid: np.ndarray) -> None:
    """The final tile mesh has, on each shared side, exactly the chosen vertices its cells
    touch (else its neighbour would not weld to it): raises RuntimeError otherwise."""
    nr, nc = valid.shape
    cells = valid[:-1, :-1] & valid[1:, :-1] & valid[:-1, 1:] & valid[1:, 1:]
    touched = np.zeros((nr, nc), bool)
    touched[:-1, :-1] |= cells
    touched[1:, :-1] |= cells
    touched[:-1, 1:] |= cells
    touched[1:, 1:] |= cells
    v = gm.vertices
    for side, pts in chosen.items():
        on = _on_side(side, v[:, 0], v[:, 1], nr, nc)
        have = {tuple(p) for p in v[on].tolist()}
        want = {tuple(p) for p in pts.tolist() if touched[p[0], p[1]]}
        if have != want:
            odd = sorted(have ^ want)[:3]
            raise RuntimeError(f"tile border {side}: the mesh's border vertices differ from "
                               f"the border's choice at (row, col) {odd}")


# --------------------------------------------------------------------------- one tile

@dataclass
class TileJob:
    """Everything one tile task needs (sent to a worker; small)."""

    path: str
    index: tuple
    window: tuple
    plan: TilePlan
    read_kw: dict
    options: Any            # pipeline.MeshOptions, levels and tau resolved
    offset: float
    suggested: dict
    run_check: bool = False
    write: Any = None       # TileWrite, for `heightmesh tiles`
    keep_mesh: bool = True  # send the mesh back (mesh --tile-size)
    parent_error: float | None = None  # tiles --tileset: the level-1 parent's measured error


def _crop_analysis(an, shape, off_r: int, off_c: int):
    """The analysis of the halo array, cut to the tile's squares (the halo is a multiple
    of 2^M, so the squares line up)."""
    from dataclasses import replace

    from .wavelets import _n_squares

    d = {k: {} for k in ("d1", "d2", "d3", "gx", "gy")}
    for m in range(1, an.levels + 1):
        S = 1 << m
        j, i = off_r // S, off_c // S
        ny, nx = _n_squares(shape[0], m), _n_squares(shape[1], m)
        for k in d:
            d[k][m] = np.ascontiguousarray(getattr(an, k)[m][j:j + ny, i:i + nx])
    return replace(an, shape=tuple(shape), **d)


def _frame_stats(emap, window, plan: TilePlan) -> dict:
    """The tile's exact error figures, split so the client can add them up with every
    sample counted once: its strict interior, and its four sides (grid lines)."""
    from .evaluation import ErrorMap

    r0, c0, nr, nc = window
    err = np.abs(emap.interp - emap.z)
    meshed = emap.meshed
    meshable = emap.meshable
    lines = {}
    for side, (rs, cs) in {"T": (0, slice(None)), "B": (nr - 1, slice(None)),
                           "L": (slice(None), 0), "R": (slice(None), nc - 1)}.items():
        lines[side] = {
            "err": np.where(meshed[rs, cs], err[rs, cs], np.nan),
            "covered": emap.covered[rs, cs].copy(),
            "valid": emap.valid[rs, cs].copy(),
            "meshable": meshable[rs, cs].copy(),
            "finite": np.isfinite(emap.interp[rs, cs]) | ~emap.covered[rs, cs],
        }
    inner = {"n": 0, "sum": 0.0, "sum2": 0.0, "max": -1.0, "worst": None, "unmeshed": 0,
             "nodata": 0, "nan": 0, "meshable": 0, "meshable_cov": 0}
    if nr > 2 and nc > 2:
        sub = ErrorMap(interp=emap.interp[1:-1, 1:-1], covered=emap.covered[1:-1, 1:-1],
                       z=emap.z[1:-1, 1:-1], valid=emap.valid[1:-1, 1:-1])
        m = meshed[1:-1, 1:-1]
        e = err[1:-1, 1:-1][m]
        v = emap.valid[1:-1, 1:-1]
        cov = emap.covered[1:-1, 1:-1]
        mb = meshable[1:-1, 1:-1]
        inner["n"] = int(e.size)
        inner["sum"] = float(e.sum())
        inner["sum2"] = float((e * e).sum())
        inner["unmeshed"] = int(np.count_nonzero(v & ~cov))
        inner["nodata"] = int(np.count_nonzero(~v & cov))
        inner["nan"] = int(np.count_nonzero(cov & v & ~np.isfinite(sub.interp)))
        inner["meshable"] = int(np.count_nonzero(mb))
        inner["meshable_cov"] = int(np.count_nonzero(mb & cov))
        if e.size:
            full = np.where(m, err[1:-1, 1:-1], -1.0)
            k = int(np.argmax(full))  # first of the largest, row-major: the evaluator's rule
            rr, cc = divmod(k, nc - 2)
            inner["max"] = float(full.flat[k])
            inner["worst"] = (r0 + 1 + rr, c0 + 1 + cc)
    return {"window": list(window), "inner": inner, "lines": lines}


def combine_stats(parts: list[dict], plan: TilePlan) -> dict:
    """The global error summary (``ErrorMap.summary``'s keys) from every tile's
    :func:`_frame_stats`, each sample counted once: exact, tile by tile."""
    R, C = plan.shape
    rows_l, cols_l = plan.line_rows(), plan.line_cols()
    ri = {int(r): k for k, r in enumerate(rows_l)}
    ci = {int(c): k for k, c in enumerate(cols_l)}
    HL = {k: np.full((len(rows_l), C), np.nan) for k in ("err",)}
    hcov = np.zeros((len(rows_l), C), bool)
    hval = np.zeros((len(rows_l), C), bool)
    hmb = np.zeros((len(rows_l), C), bool)
    hbad = np.zeros((len(rows_l), C), bool)
    VL = np.full((len(cols_l), R), np.nan)
    vcov = np.zeros((len(cols_l), R), bool)
    vval = np.zeros((len(cols_l), R), bool)
    vmb = np.zeros((len(cols_l), R), bool)
    vbad = np.zeros((len(cols_l), R), bool)
    tot = {"n": 0, "sum": 0.0, "sum2": 0.0, "unmeshed": 0, "nodata": 0, "nan": 0,
           "meshable": 0, "meshable_cov": 0}
    best, worst = -1.0, None
    for p in parts:
        r0, c0, nr, nc = p["window"]
        inner = p["inner"]
        for k in tot:
            tot[k] += inner[k]
        if inner["worst"] is not None and (
                inner["max"] > best or (inner["max"] == best and tuple(inner["worst"]) < worst)):
            best, worst = inner["max"], tuple(inner["worst"])
        L = p["lines"]
        for side, r in (("T", r0), ("B", r0 + nr - 1)):
            k, sl, ln = ri[r], slice(c0, c0 + nc), L[side]
            e = ln["err"]
            HL["err"][k, sl] = np.where(np.isfinite(e), e, HL["err"][k, sl])
            hcov[k, sl] |= ln["covered"]
            hval[k, sl] |= ln["valid"]
            hmb[k, sl] |= ln["meshable"]
            hbad[k, sl] |= ~ln["finite"]
        for side, c in (("L", c0), ("R", c0 + nc - 1)):
            k, sl, ln = ci[c], slice(r0, r0 + nr), L[side]
            e = ln["err"]
            VL[k, sl] = np.where(np.isfinite(e), e, VL[k, sl])
            vcov[k, sl] |= ln["covered"]
            vval[k, sl] |= ln["valid"]
            vmb[k, sl] |= ln["meshable"]
            vbad[k, sl] |= ~ln["finite"]
    # column lines skip the samples on a row line (counted there)
    keep = np.ones(R, bool)
    keep[rows_l] = False
    blocks = [(HL["err"], hcov, hval, hmb, hbad, lambda k, j: (int(rows_l[k]), int(j))),
              (VL[:, keep], vcov[:, keep], vval[:, keep], vmb[:, keep], vbad[:, keep],
               lambda k, j, rk=np.flatnonzero(keep): (int(rk[j]), int(cols_l[k])))]
    for e, cov, val, mb, bad, where in blocks:
        meshed = np.isfinite(e)
        ev = e[meshed]
        tot["n"] += int(ev.size)
        tot["sum"] += float(ev.sum())
        tot["sum2"] += float((ev * ev).sum())
        tot["unmeshed"] += int(np.count_nonzero(val & ~cov))
        tot["nodata"] += int(np.count_nonzero(~val & cov))
        tot["nan"] += int(np.count_nonzero(val & cov & bad))
        tot["meshable"] += int(np.count_nonzero(mb))
        tot["meshable_cov"] += int(np.count_nonzero(mb & cov))
        if ev.size:
            m = float(ev.max())
            ks, js = np.nonzero(e == m)
            cand = min(where(k, j) for k, j in zip(ks.tolist(), js.tolist()))
            if m > best or (m == best and cand < worst):
                best, worst = m, cand
    n = tot["n"]
    out: dict[str, Any] = {}
    if n:
        out["max_error"] = float(best)
        out["rms_error"] = float(np.sqrt(tot["sum2"] / n))
        out["mean_error"] = float(tot["sum"] / n)
        out["worst"] = {"row": int(worst[0]), "col": int(worst[1]), "error": float(best)}
    else:
        out.update(max_error=0.0, rms_error=0.0, mean_error=0.0, worst=None)
    out["meshed_samples"] = int(n)
    out["unmeshed_samples"] = int(tot["unmeshed"])
    out["nodata_covered"] = int(tot["nodata"])
    out["nan_interpolated"] = int(tot["nan"])
    out["coverage"] = (float(tot["meshable_cov"]) / tot["meshable"]) if tot["meshable"] else 1.0
    return out


def tile_halo(levels: int) -> int:
    """Samples of halo around a tile: one level-M square (docs/tiles.md, the halo)."""
    return max(1, 1 << int(levels))


def mesh_window(big, hw, window, shared, opts, offset: float, suggested: dict):
    """The border-constrained mesh of one tile from a field already read: ``big`` holds the
    samples of ``hw`` (the tile's ``window`` grown by :func:`tile_halo`, clipped to the
    raster), ``shared`` which sides are borders with a neighbour, ``opts`` the resolved
    options (levels, tau, max_error), ``offset`` the whole raster's re-centring.

    Returns (MeshResult in tile-local (row, col), the chosen border samples per side, the
    cell validity beside each shared line, the tile's HeightField). The 3D Tiles levels
    call this with decimated fields (docs/tileset.md)."""
    from dataclasses import replace

    from .pipeline import Analysed, _shifted, mesh
    from .wavelets import analyse

    r0, c0, nr, nc = window
    lr, lc = r0 - hw[0], c0 - hw[1]
    tile = replace(big, z=np.ascontiguousarray(big.z[lr:lr + nr, lc:lc + nc]),
                   valid=np.ascontiguousarray(big.valid[lr:lr + nr, lc:lc + nc]),
                   transform=(None if big.transform is None else
                              big.transform @ _translation(lc, lr)),
                   warnings=[], meta=dict(big.meta, window=list(window)))
    centred_big = _shifted(big, -offset)
    chosen, beside = tile_borders(centred_big.z, big.valid, hw, window, shared,
                                  float(opts.max_error))
    full = analyse(centred_big, levels=int(opts.levels), wavelet=opts.wavelet)
    centred = _shifted(tile, -offset)
    prep = Analysed(shape=tile.shape, offset=offset, centred=centred,
                    work=_shifted(centred, offset), original=None,
                    wavelets=_crop_analysis(full, tile.shape, lr, lc),
                    suggested=dict(suggested), denoise=False)
    del full, centred_big
    result = mesh(tile, opts, analysis=prep,
                  seed=lambda hm: seed_borders(hm, chosen, tile.shape))
    check_borders(result.mesh, chosen, tile.valid)
    return result, chosen, beside, tile


def mesh_tile(job: TileJob) -> dict:
    """Mesh one tile: read its window and halo, mesh it (:func:`mesh_window`), measure;
    write its files (``tiles``) or send its mesh back."""
    from .readers import read

    t0 = time.perf_counter()
    plan, window = job.plan, job.window
    ty, tx = job.index
    opts = job.options
    hw = halo_window(plan, ty, tx, tile_halo(opts.levels))
    big = read(job.path, window=hw, **job.read_kw)
    t_read = time.perf_counter() - t0
    r0, c0, nr, nc = window
    lr, lc = r0 - hw[0], c0 - hw[1]
    base = {"index": [ty, tx], "window": list(window), "warnings": list(big.warnings)}
    v = big.valid[lr:lr + nr, lc:lc + nc]
    if not (nr > 1 and nc > 1 and (v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]).any()):
        # all nodata: nothing to mesh, nothing on its borders either
        from dataclasses import replace

        tile = replace(big, z=big.z[lr:lr + nr, lc:lc + nc], valid=v)
        base.update(triangles=0, vertices=0, max_error=0.0, levels=[], empty=True,
                    stats=_empty_stats(tile, window, plan, job.offset),
                    seconds={"read": t_read, "total": time.perf_counter() - t0})
        if job.write is not None:
            base["files"] = []
            base["bounds"] = None
        if job.keep_mesh:
            base["mesh"] = (np.zeros((0, 2), np.int32), np.zeros((0, 3), np.int32),
                            np.zeros(0, np.float64))
        return base
    result, chosen, beside, tile = mesh_window(big, hw, window, plan.shared(ty, tx), opts,
                                               job.offset, job.suggested)
    del big
    faults = []
    if job.run_check:
        from .meshcheck import check_mesh

        faults = [f"tile {ty}/{tx}: {f}" for f in
                  check_mesh(result.mesh, result.field, max_error=opts.max_error)]
    stats = _frame_stats(result.errors, window, plan)
    gm = result.mesh
    verts = (gm.vertices + np.array([r0, c0])).astype(np.int32)
    heights = result.field.z[gm.vertices[:, 0], gm.vertices[:, 1]].astype(np.float64)
    base.update(triangles=gm.n_triangles, vertices=gm.n_vertices,
                max_error=float(result.summary["max_error"]), levels=result.levels,
                stats=stats, faults=faults, empty=False, warnings=base["warnings"] +
                list(result.warnings))
    if job.run_check:
        base["border_cells"] = beside
    if job.write is not None:
        base.update(job.write.write(job, verts, gm.faces, heights, base))
    if job.keep_mesh:
        base["mesh"] = (verts, gm.faces.astype(np.int32), heights)
    base["seconds"] = {"read": t_read, "mesh": result.seconds["mesh"],
                       "total": time.perf_counter() - t0}
    return base


def _translation(dc, dr):
    from affine import Affine

    return Affine.translation(dc, dr)


def _empty_stats(tile, window, plan, offset):
    from .evaluation import ErrorMap

    nr, nc = tile.shape
    emap = ErrorMap(interp=np.full((nr, nc), np.nan), covered=np.zeros((nr, nc), bool),
                    z=tile.z - offset, valid=tile.valid)
    return _frame_stats(emap, window, plan)


# --------------------------------------------------------------------------- the weld

def weld(parts: list[dict], shape):
    """One mesh from the tiles' meshes (sample keys make shared vertices one), canonical,
    so the result does not depend on the order the tiles came in. Returns (GridMesh,
    heights of its vertices)."""
    from .gridmesh import GridMesh

    cols = int(shape[1])
    keys, faces, heights = [], [], []
    base = 0
    for p in parts:
        v, f, h = p["mesh"]
        keys.append(v[:, 0].astype(np.int64) * cols + v[:, 1])
        faces.append(f.astype(np.int64) + base)
        heights.append(h)
        base += len(v)
    if not keys:
        return GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)), np.zeros(0)
    k = np.concatenate(keys)
    uniq, first, inv = np.unique(k, return_index=True, return_inverse=True)
    h = np.concatenate(heights)[first]
    f = inv[np.concatenate(faces)]
    verts = np.stack([uniq // cols, uniq % cols], 1).astype(np.int64)
    gm = GridMesh(verts, f.reshape(-1, 3)).canonical()  # vertices stay sorted by (row, col)
    return gm, h


def weld_faults(gm, plan: TilePlan, valid_line) -> list[str]:
    """Boundary edges of the welded mesh that lie on a shared border with valid cells on
    both sides (a crack). ``valid_line(kind, index)`` gives the validity of the cells on
    both sides of a border line: (above, below) or (left, right) bool arrays."""
    f = gm.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    key = lo * len(gm.vertices) + hi
    u, cnt = np.unique(key, return_counts=True)
    once = u[cnt == 1]
    a, b = once // len(gm.vertices), once % len(gm.vertices)
    va, vb = gm.vertices[a], gm.vertices[b]
    faults = []
    ny, nx = plan.grid
    for ty in range(1, ny):
        r = ty * plan.size
        sel = (va[:, 0] == r) & (vb[:, 0] == r)
        if sel.any():
            above, below = valid_line("row", r)
            c = np.minimum(va[sel, 1], vb[sel, 1])
            d = np.maximum(va[sel, 1], vb[sel, 1])
            for c1, d1 in zip(c.tolist(), d.tolist()):
                if (above[c1:d1] & below[c1:d1]).any():
                    faults.append(f"crack: boundary edge on tile border row {r}, cols {c1}-{d1}")
    for tx in range(1, nx):
        c = tx * plan.size
        sel = (va[:, 1] == c) & (vb[:, 1] == c)
        if sel.any():
            left, right = valid_line("col", c)
            r = np.minimum(va[sel, 0], vb[sel, 0])
            s = np.maximum(va[sel, 0], vb[sel, 0])
            for r1, s1 in zip(r.tolist(), s.tolist()):
                if (left[r1:s1] & right[r1:s1]).any():
                    faults.append(f"crack: boundary edge on tile border col {c}, rows {r1}-{s1}")
    return faults


def summed_levels(parts: list[dict]) -> list[dict]:
    """The report's ``levels``: each stage summed over the tiles (vertices and triangles
    added, a border vertex counting in each tile that has it; the max error the largest;
    rms over the tiles' samples; seconds added up: CPU time)."""
    order = {"template": 0, "refine": 1, "complete": 2}
    acc: dict[tuple, dict] = {}
    for p in parts:
        n = max(1, p["stats"]["inner"]["n"])
        for e in p.get("levels", []):
            key = (order.get(e["stage"], 3), -int(e["level"]), e["stage"])
            a = acc.setdefault(key, {"level": int(e["level"]), "stage": e["stage"],
                                     "vertices": 0, "triangles": 0, "max_error": 0.0,
                                     "_s2": 0.0, "_n": 0, "seconds": 0.0})
            a["vertices"] += int(e["vertices"])
            a["triangles"] += int(e["triangles"])
            a["max_error"] = max(a["max_error"], float(e["max_error"]))
            a["_s2"] += float(e["rms_error"]) ** 2 * n
            a["_n"] += n
            a["seconds"] += float(e["seconds"])
    out = []
    for key in sorted(acc):
        a = acc[key]
        a["rms_error"] = math.sqrt(a.pop("_s2") / a["_n"]) if a["_n"] else 0.0
        a.pop("_n")
        a["seconds"] = round(a["seconds"], 6)
        out.append(a)
    return out


# --------------------------------------------------------------------------- identity

def input_identity(path) -> dict:
    """What names an input's content for the tile hashes: its file name, size and
    modification time (not the path, so a moved folder keeps its tiles)."""
    import os

    st = os.stat(path)
    return {"name": os.path.basename(os.fspath(path)), "size": int(st.st_size),
            "mtime_ns": int(st.st_mtime_ns)}


def tile_hash(recipe: dict, window) -> str:
    """sha256 of what makes a tile file: the recipe (options that change the mesh, the
    version, the input's identity, the format options) and the tile's window."""
    text = json.dumps({"recipe": recipe, "window": [int(v) for v in window]},
                      sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()
