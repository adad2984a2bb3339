"""``heightmesh tiles --tileset``: the 3D Tiles pyramid as a Dask task graph beside the
tiles (docs/tileset.md, "How `tiles --tileset` runs").

The leaves are the tiles themselves: each leaf task meshes its tile once, writes
``DIR/{ty}/{tx}.{ext}`` and then the leaf's content ``DIR/tileset/0/{ty}/{tx}.glb`` from
the same mesh. A tile of level k ≥ 1 is meshed by the tiled meshing's border-constrained
mesher (:func:`heightmesh.tiling.mesh_window`) on the level's *lattice*: the raster's
samples every 2^k-th row and column (the step of each tile row and column as
:func:`heightmesh.lod.pyramid` chose it), so the level is crack-free in itself — both
neighbours of a border read the same lattice samples on it and on either side of it.
Its error is then measured at every valid full-resolution sample of its region, window
by window, on the worker.

The graph, per tile (``A``, ``E`` feed; ``L``, ``G`` write and report):

- ``A`` (k ≥ 1): mesh and measure the coarse tile; its mesh stays on the worker.
- ``E``: that tile's measured error (a float: what the others need of it).
- ``L`` (leaves): the tile, then its content, skirts as deep as its own error plus its
  parent's (``E`` of the parent).
- ``G`` (k ≥ 1): the coarse content, skirts as deep as its own error plus its parent's,
  and never less than what its subtree can declare: the measured errors of its coarse
  descendants (their ``E``) and the leaves' bound (every leaf holds ``--max-error``).
  So no tile ever needs rebuilding for its children, and coarse content never waits
  for a leaf.

Everything is a pure function of the raster, the options and the window, so the
files are byte-identical for any worker count and order; ``tileset.json`` is assembled
in the client from the records after every content file is written.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import lod, outputs, tiling
from .distributed import Failed, Ref, Task

TILESET = "tileset.json"


@dataclass(frozen=True)
class TilesetOptions:
    """What ``--tileset``, ``--lod-levels`` and ``--no-skirts`` asked for."""

    levels: int | None = None  # None: as many as reach one root tile
    skirts: bool = True


# --------------------------------------------------------------------------- shared context

def window_reader(path, read_kw):
    """``read(row0, col0, rows, cols)`` over the raster (float64, NaN where invalid)."""
    from .readers import read

    def reader(r0, c0, nr, nc):
        f = read(path, window=(int(r0), int(c0), int(nr), int(nc)), **read_kw)
        return np.where(f.valid, f.z, np.nan)

    return reader


@dataclass
class Context:
    """What every pyramid task shares (small: it is sent with each task)."""

    out_dir: str
    path: str
    read_kw: dict
    header: Any
    crs: str | None
    placement: Any  # heightmesh.earth.Placement (picklable)
    max_error: float
    levels: int
    skirts: bool
    recipe: dict  # the tiles' recipe (tiled.recipe): the tile files' hash inputs
    resume: bool = False
    block: int = lod.DEFAULT_BLOCK

    def frame(self):
        from .coords import output_frame

        return output_frame(self.header, crs=self.crs)

    def reader(self):
        return window_reader(self.path, self.read_kw)

    def content_hash(self, spec: lod.TileSpec) -> str:
        """The content file's hash: the tiles' recipe, the pyramid's options, the level
        and the window (the parent's error, hence the skirt, follows from them)."""
        r = dict(self.recipe, tileset={"level": int(spec.level), "lod_levels": int(self.levels),
                                       "skirts": bool(self.skirts)})
        return tiling.tile_hash(r, spec.window)

    def leaf_cap(self) -> float:
        """The most a leaf can declare: its bound in metres, rounded up as declared
        errors are, plus one step (the leaf is measured on the raster's own heights,
        the mesher on re-centred ones: they may round apart in the last bits)."""
        from .tileset import ERROR_STEP, _ceil_step

        return _ceil_step(float(self.max_error) * float(self.placement.height_factor)) + ERROR_STEP

    def kept(self, spec: lod.TileSpec) -> dict | None:
        """The record of a content file that carries this run's hash, else None."""
        from .tiled import read_tile_info
        from .tileset import record_from_glb

        p = Path(self.out_dir) / spec.uri
        info = read_tile_info(p)
        if info is None or info.get("hash") != self.content_hash(spec):
            return None
        try:
            rec = record_from_glb(p.read_bytes())
        except (OSError, ValueError):
            return None
        return dict(rec, kept=True)

    def build(self, spec: lod.TileSpec, mesh, errors, parent_error, min_depth=0.0) -> dict:
        """Encode and write one tile's content; its record (``uri`` None: no content)."""
        from .tileset import build_tile
        from .writers import atomic_write_bytes

        h = self.content_hash(spec)
        res = build_tile(None, spec, max_error=self.max_error, frame=self.frame(),
                         placement=self.placement, parent_error=parent_error,
                         min_skirt_depth=min_depth, skirts=self.skirts, mesh=mesh,
                         errors=errors, block=self.block,
                         extras={"heightmesh_tile": {"hash": h, "tile": list(spec.key),
                                                     "window": list(spec.window)}})
        if res.glb is not None:
            p = Path(self.out_dir) / spec.uri
            p.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(p, res.glb)
        return dict(res.record, kept=False)


# --------------------------------------------------------------------------- leaves

@dataclass
class LeafContent:
    """The leaf's content, written by the tile's own task right after its files
    (:class:`heightmesh.tiled.TileWrite` calls it), from the same mesh."""

    ctx: Context
    specs: dict  # (ty, tx) -> TileSpec of level 0

    def kept(self, job) -> dict | None:
        return self.ctx.kept(self.specs[tuple(job.index)])

    def write(self, job, verts, faces, heights) -> dict:
        from .gridmesh import GridMesh

        spec = self.specs[tuple(job.index)]
        gm = GridMesh(np.asarray(verts, dtype=np.int64), np.asarray(faces, dtype=np.int64))
        errs = lod.measure_errors(gm, heights, self.ctx.reader(), spec.window, self.ctx.block)
        return self.ctx.build(spec, (gm, np.asarray(heights, dtype=np.float64)), errs,
                              job.parent_error)


def _leaf_task(item):
    from .tiled import tile_task

    job, parent = item
    return tile_task(replace(job, parent_error=parent))


# --------------------------------------------------------------------------- coarse tiles

@dataclass
class CoarseJob:
    """One tile of level k ≥ 1: its spec, the lattice rows and columns of its window
    grown by the wavelet halo, where the tile sits in them, and its options."""

    ctx: Context
    spec: lod.TileSpec
    rows: np.ndarray  # full-resolution rows of the halo's lattice
    cols: np.ndarray
    hw: tuple  # the halo window in lattice indices (row0, col0, rows, cols)
    window: tuple  # the tile's window in lattice indices
    shared: dict
    options: Any  # MeshOptions of this level (bound, δd, levels resolved)
    offset: float
    suggested: dict


def _coarse_mesh_task(cj: CoarseJob) -> dict:
    """Mesh one coarse tile on its lattice (border-constrained) and measure it against
    every valid full-resolution sample of its region."""
    from .gridmesh import GridMesh
    from .tileset import _ceil_step

    t0 = time.perf_counter()
    ctx, spec = cj.ctx, cj.spec
    if ctx.resume:
        rec = ctx.kept(spec)
        if rec is not None:
            return {"key": list(spec.key), "error": rec["error"] if rec["uri"] else 0.0,
                    "kept": rec}
    read = ctx.reader()
    z = lod.read_lattice(read, cj.rows, cj.cols, ctx.block)
    h = ctx.header
    a0, b0 = cj.hw[0], cj.hw[1]
    i0, j0, ni, nj = cj.window
    # the pixel grid of the tile's own step, through its first sample (the halo may
    # cross into a tile row or column of another step; only its samples matter there)
    sr, sc = spec.step
    origin = (spec.window[0] - (i0 - a0) * sr, spec.window[1] - (j0 - b0) * sc)
    big = lod.decimated_field(z, origin, spec.step, transform=h.transform, crs=h.crs,
                              cell_size=h.cell_size)
    big.meta = dict(h.meta)
    v = big.valid[i0 - a0:i0 - a0 + ni, j0 - b0:j0 - b0 + nj]
    empty = GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    if not (ni > 1 and nj > 1 and (v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]).any()):
        errs = lod.measure_errors(empty, np.zeros(0), read, spec.window, ctx.block)
        return {"key": list(spec.key), "error": 0.0, "mesh": (empty, np.zeros(0)),
                "errors": errs, "seconds": time.perf_counter() - t0}
    result, _, _, tile = tiling.mesh_window(big, cj.hw, cj.window, cj.shared, cj.options,
                                            cj.offset, cj.suggested)
    del big
    gm = result.mesh
    li, lj = i0 - a0, j0 - b0
    verts = np.column_stack([cj.rows[li + gm.vertices[:, 0]],
                             cj.cols[lj + gm.vertices[:, 1]]]).astype(np.int64)
    heights = tile.z[gm.vertices[:, 0], gm.vertices[:, 1]].astype(np.float64)
    full = GridMesh(verts, np.asarray(gm.faces, dtype=np.int64))
    errs = lod.measure_errors(full, heights, read, spec.window, ctx.block)
    return {"key": list(spec.key),
            "error": _ceil_step(errs.max_error * float(ctx.placement.height_factor)),
            "mesh": (full, heights), "errors": errs, "seconds": time.perf_counter() - t0}


def _error_of(res) -> float:
    return float(res["error"])


def _coarse_content_task(item) -> dict:
    res, parent_error, below = item
    if "kept" in res:
        return res["kept"]
    ctx: Context = res["ctx"]
    spec: lod.TileSpec = res["spec"]
    depth = max([float(e) for e in below] + [ctx.leaf_cap()])
    rec = ctx.build(spec, res["mesh"], res["errors"], parent_error, depth)
    rec["seconds"] = round(float(res["seconds"]) + float(rec.get("seconds", 0.0)), 6)
    return rec


def _coarse_task(cj: CoarseJob) -> dict:
    res = _coarse_mesh_task(cj)
    res["ctx"], res["spec"] = cj.ctx, cj.spec
    return res


# --------------------------------------------------------------------------- the plan

@dataclass
class Pyramid:
    """The pyramid of one ``tiles --tileset`` run: every tile's spec, the coarse jobs,
    the leaves' content writer."""

    ctx: Context
    specs: dict  # key (k, ty, tx) -> TileSpec
    coarse: list  # CoarseJob, top level first
    leaf: LeafContent
    warnings: list = dc_field(default_factory=list)

    @property
    def levels(self) -> int:
        return self.ctx.levels


def _lattice(level_specs, axis: int) -> np.ndarray:
    """The level's rows (axis 0) or columns (1): each tile row's (column's) samples at
    its own step, shared borders once."""
    seen = {}
    for s in level_specs:
        i = s.ty if axis == 0 else s.tx
        if i not in seen:
            a, n, st = s.window[axis], s.window[axis + 2], s.step[axis]
            seen[i] = np.arange(a, a + n, st)
    return np.unique(np.concatenate([seen[i] for i in sorted(seen)]))


def check_levels(shape, tile_size: int, levels: int | None) -> int:
    """The number of levels (exit 2 past the one that reaches a single root tile)."""
    from .errors import OptionError

    top = lod.default_levels(shape, tile_size)
    if levels is None:
        return top
    if levels > top:
        raise OptionError(f"--lod-levels {levels} is more than this raster has: {top} "
                          f"level(s) of tiles of {tile_size} reach one root tile")
    return int(levels)


def plan(prep, user_opts, ts: TilesetOptions, out_dir, recipe: dict, resume: bool) -> Pyramid:
    """Every tile of the pyramid and what its task needs, from the header and the
    tiles' prepared values (offset, τ, the resolved options)."""
    from .earth import placement as make_placement
    from .pipeline import DELTA_D_PER_BOUND

    shape = prep.header.shape
    n = prep.plan.size
    levels = check_levels(shape, n, ts.levels)
    pl = make_placement(prep.frame, prep.header.crs)
    ctx = Context(out_dir=str(out_dir), path=prep.path, read_kw=dict(prep.read_kw),
                  header=prep.header, crs=prep.crs, placement=pl,
                  max_error=float(prep.options.max_error), levels=levels, skirts=ts.skirts,
                  recipe=recipe, resume=resume)
    pyr = lod.pyramid(shape, n, levels)
    specs = {s.key: s for lv in pyr for s in lv}
    for s in pyr[0]:
        if tuple(s.window) != tuple(prep.plan.window(s.ty, s.tx)):
            raise RuntimeError(f"the pyramid's leaf {s.ty}/{s.tx} is not the tile's window")
    coarse = []
    for k in range(levels - 1, 0, -1):
        rows, cols = _lattice(pyr[k], 0), _lattice(pyr[k], 1)
        M = tiling.tile_levels(n, (len(rows), len(cols)), user_opts.levels)
        halo = tiling.tile_halo(M)
        bound = lod.level_bound(ctx.max_error, k)
        o = replace(prep.options, max_error=bound, levels=M,
                    delta_d=(float(user_opts.delta_d) if user_opts.delta_d is not None
                             else DELTA_D_PER_BOUND * bound),
                    target_error=(None if user_opts.target_error is None
                                  else lod.level_bound(user_opts.target_error, k)))
        ny = max(s.ty for s in pyr[k]) + 1
        nx = max(s.tx for s in pyr[k]) + 1
        for s in pyr[k]:
            r0, c0, nr, nc = s.window
            i0 = int(np.searchsorted(rows, r0))
            i1 = int(np.searchsorted(rows, r0 + nr - 1))
            j0 = int(np.searchsorted(cols, c0))
            j1 = int(np.searchsorted(cols, c0 + nc - 1))
            a0, a1 = max(0, i0 - halo), min(len(rows) - 1, i1 + halo)
            b0, b1 = max(0, j0 - halo), min(len(cols) - 1, j1 + halo)
            coarse.append(CoarseJob(
                ctx=ctx, spec=s, rows=rows[a0:a1 + 1].copy(), cols=cols[b0:b1 + 1].copy(),
                hw=(a0, b0, a1 - a0 + 1, b1 - b0 + 1),
                window=(i0, j0, i1 - i0 + 1, j1 - j0 + 1),
                shared={"T": s.ty > 0, "B": s.ty < ny - 1, "L": s.tx > 0, "R": s.tx < nx - 1},
                options=o, offset=float(prep.stats["offset"]),
                suggested=dict(prep.suggested, levels=M)))
    leaf = LeafContent(ctx=ctx, specs={(s.ty, s.tx): s for s in pyr[0]})
    return Pyramid(ctx=ctx, specs=specs, coarse=coarse, leaf=leaf, warnings=list(pl.warnings))


def _label(path, spec) -> str:
    r0, c0, nr, nc = spec.window
    return (f"{path}: tileset tile {spec.level}/{spec.ty}/{spec.tx} (rows {r0}-{r0 + nr - 1}, "
            f"cols {c0}-{c0 + nc - 1})")


def _descendants(key, specs):
    k, y, x = key
    out = []
    for j in range(1, k):
        f = 2 ** j
        for dy in range(f):
            for dx in range(f):
                d = (k - j, y * f + dy, x * f + dx)
                if d in specs:
                    out.append(d)
    return out


def tasks(pyr: Pyramid, leaf_jobs, leaf_labels) -> list[Task]:
    """The task graph: the coarse tiles first (higher priority: the leaves wait for
    their parent's error, and the coarse meshes leave the workers as soon as their
    content is written), then the leaves."""
    out: list[Task] = []
    path = pyr.ctx.path
    ckeys = [cj.spec.key for cj in pyr.coarse]
    for i, cj in enumerate(pyr.coarse):
        out.append(Task(f"A{cj.spec.key}", _coarse_task, cj, _label(path, cj.spec),
                        report=False, priority=3_000_000 - i))
        out.append(Task(f"E{cj.spec.key}", _error_of, Ref(f"A{cj.spec.key}"),
                        _label(path, cj.spec), report=False, priority=3_000_000 - i))
    top = pyr.levels - 1
    for i, key in enumerate(ckeys):
        k, y, x = key
        parent = Ref(f"E{(k + 1, y // 2, x // 2)}") if k < top else None
        below = [Ref(f"E{d}") for d in _descendants(key, pyr.specs)]
        out.append(Task(f"G{key}", _coarse_content_task, (Ref(f"A{key}"), parent, below),
                        _label(path, pyr.specs[key]), priority=2_000_000 - i))
    for i, (job, lab) in enumerate(zip(leaf_jobs, leaf_labels)):
        ty, tx = job.index
        parent = Ref(f"E{(1, ty // 2, tx // 2)}") if pyr.levels > 1 else None
        out.append(Task(f"L{(ty, tx)}", _leaf_task, (job, parent), lab, priority=-i))
    return out


# --------------------------------------------------------------------------- assembly

def records(results: dict) -> list[dict]:
    """Every tile's content record from the graph's results (leaves carry theirs in
    the tile's result), sorted by key."""
    out = []
    for key, res in results.items():
        if isinstance(res, Failed):
            continue
        rec = res.get("content") if key.startswith("L") else res
        if rec is not None:
            out.append(rec)
    return sorted(out, key=lambda r: tuple(r["key"]))


def finish(pyr: Pyramid, recs: list[dict]) -> dict:
    """tileset.json (atomically, after every content file) and the per-level figures
    for the manifest and the report."""
    from .tileset import assemble, skirt_shortfalls, write_tileset

    short = skirt_shortfalls(recs)
    if short:  # the content tasks' depths bound every declared error: a bug if not
        raise RuntimeError(f"tileset: skirts shallower than the declared error at {short[:3]}")
    ctx = pyr.ctx
    ts = assemble(recs, ctx.placement, max_error=ctx.max_error,
                  tile_size=int(ctx.recipe["parameters"]["tile_size"]),
                  extras={"lod_levels": ctx.levels, "skirts": ctx.skirts,
                          "skirt_depth": "own measured error + the parent's, at least the "
                                         "declared error of the tile's subtree"})
    write_tileset(os.path.join(ctx.out_dir, TILESET), ts)
    return {"file": TILESET, "lod_levels": ctx.levels, "skirts": ctx.skirts,
            "geometric_error": ts["geometricError"],
            "root_geometric_error": ts["root"]["geometricError"],
            "placement": ctx.placement.describe(), "levels": level_figures(recs)}


def level_figures(recs: list[dict]) -> list[dict]:
    """Per level: tiles with content, surface and skirt triangles, bytes, the largest
    measured error (metres), the bound it was meshed at."""
    out = {}
    for r in recs:
        if not r.get("uri"):
            continue
        k = int(r["key"][0])
        e = out.setdefault(k, {"level": k, "tiles": 0, "triangles": 0, "skirt_triangles": 0,
                               "bytes": 0, "max_error": 0.0, "bound": float(r["bound"])})
        e["tiles"] += 1
        e["triangles"] += int(r["triangles"])
        e["skirt_triangles"] += int(r["skirt_triangles"])
        e["bytes"] += int(r["bytes"])
        e["max_error"] = max(e["max_error"], float(r["error"]))
    return [out[k] for k in sorted(out)]


def remove_tileset(out_dir) -> None:
    """The old tileset.json goes before any content is replaced (like the manifest)."""
    outputs.remove_stale(Path(out_dir) / TILESET, "tileset")
