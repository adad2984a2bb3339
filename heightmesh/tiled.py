"""Tiled runs on an engine (:mod:`heightmesh.distributed`): ``mesh --tile-size`` (one
welded mesh, through ``job.run_job`` like any mesh) and ``tiles`` (one mesh file per tile
and a manifest), plus the per-window audit ``eval DEM DIR/manifest.json`` uses.

The client holds the header, the plan, one small record per tile and, for
``mesh --tile-size`` only, the welded mesh; every raster window is read on a worker.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path
from typing import Any

import numpy as np

from . import outputs, tiling
from .distributed import Engine, Failed, run_all
from .errors import HeightmeshError, InputError, OptionError

MANIFEST = "manifest.json"


class TileFailed(HeightmeshError):
    """A tile (or a window of the statistics pass) failed; carries the task's exit code."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.exit_code = int(code)


def _label(path, index, window, what="tile") -> str:
    """How a task is named in a failure: the tile and its window of samples."""
    ty, tx = index
    r0, c0, nr, nc = window
    where = f"tile {ty}/{tx} (rows {r0}-{r0 + nr - 1}, cols {c0}-{c0 + nc - 1})"
    return f"{path}: {where if what == 'tile' else 'statistics of ' + where}"


def failure_text(f: Failed) -> str:
    """The task's label and its reason, the input's name said once."""
    path = f.label.split(": ", 1)[0]
    reason = f.error[len(path) + 2:] if f.error.startswith(path + ": ") else f.error
    return f"{f.label}: {reason}"


def _raise_failed(f: Failed):
    raise TileFailed(failure_text(f), f.code)


# --------------------------------------------------------------------------- preparation

@dataclass
class Prepared:
    """A raster ready to be meshed in tiles: what every tile shares."""

    path: str
    header: Any
    plan: tiling.TilePlan
    stats: dict
    options: Any          # MeshOptions with levels, tau, delta_d and wavelet resolved
    frame: Any
    crs: str | None
    read_kw: dict
    seconds: float
    warnings: list = dc_field(default_factory=list)

    @property
    def suggested(self) -> dict:
        return {"levels": int(self.options.levels), "tau": self.stats["tau"],
                "delta_d": self.stats["delta_d"]}

    def raster_summary(self) -> dict:
        """The report's and the manifest's ``input`` block (the contract's keys)."""
        h = self.header
        t = h.transform
        return {"path": self.path, "shape": [int(h.shape[0]), int(h.shape[1])],
                "dtype": str(h.dtype), "encoding": h.meta.get("encoding"),
                "tile": h.meta.get("tile"), "crs": h.crs,
                "transform": None if t is None else [float(v) for v in tuple(t)[:6]],
                "nodata": _json_num(h.nodata), "valid_samples": int(self.stats["valid_samples"])}


def _json_num(x):
    import math

    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _window_stats_task(args):
    path, window, read_kw, shape = args
    return tiling.window_stats(path, window, read_kw, shape)


def check_tiled_options(opts, size: int) -> None:
    """The options that cannot mean in tiles what they mean untiled (exit 2)."""
    if opts.max_error is None:
        raise OptionError("--tile-size needs --max-error (each tile's border is simplified "
                          "within it, so the tiles weld without cracks)")
    for name, bad in (("--max-triangles", opts.max_triangles is not None),
                      ("--denoise", bool(opts.denoise))):
        if bad:
            why = {"--max-triangles": "a cap on the whole mesh has no per-tile meaning",
                   "--denoise": "it would move the shared border heights"}[name]
            raise OptionError(f"{name} cannot be used with tiles: {why}")
    if size < 2:
        raise OptionError(f"--tile-size must be at least 2 cells, got {size}")


def prepare(path, size: int, opts, read_kw: dict, crs, eng: Engine, quiet: bool) -> Prepared:
    """Header, plan, the windowed statistics pass and the resolved options."""
    from .coords import output_frame
    from .pipeline import DELTA_D_PER_BOUND, MeshOptions
    from .readers import read_header
    from .wavelets import DEFAULT_WAVELET, max_levels

    t0 = time.perf_counter()
    check_tiled_options(opts, size)
    header = read_header(path, **read_kw)
    rows, cols = header.shape
    if rows < 2 or cols < 2:
        raise InputError(f"{path}: too small to mesh: {rows}×{cols}; need at least 2×2")
    if opts.levels is not None and opts.levels > min(max_levels((size + 1, size + 1)),
                                                     max_levels(header.shape)):
        raise OptionError(f"{path}: --levels {opts.levels} is too many for tiles of "
                          f"{size} cells (at most "
                          f"{min(max_levels((size + 1, size + 1)), max_levels(header.shape))})")
    try:
        frame = output_frame(header, crs=crs)
    except ValueError as err:
        raise (OptionError if crs is not None else InputError)(f"{path}: {err}") from err
    plan = tiling.TilePlan((rows, cols), int(size))
    tiles = plan.tiles()
    windows = [plan.owned(*t) for t in tiles]
    parts = run_all(eng, _window_stats_task, [(path, w, read_kw, (rows, cols)) for w in windows],
                    [_label(path, t, w, "window") for t, w in zip(tiles, windows)],
                    what="statistics", quiet=True)
    for p in parts:
        if isinstance(p, Failed):
            _raise_failed(p)
    stats = tiling.global_stats(parts)
    if stats["valid_samples"] == 0:
        raise InputError(f"{path}: no valid cell: no valid sample in {rows * cols} samples")
    M = tiling.tile_levels(size, header.shape, opts.levels)
    used = MeshOptions(**asdict(opts))
    used.levels = M
    used.tau = float(opts.tau) if opts.tau is not None else float(stats["tau"])
    used.delta_d = (float(opts.delta_d) if opts.delta_d is not None
                    else DELTA_D_PER_BOUND * float(opts.max_error))
    used.wavelet = opts.wavelet or DEFAULT_WAVELET
    warnings = sorted({w for p in parts for w in p["warnings"]}) + list(header.warnings)
    return Prepared(path=path, header=header, plan=plan, stats=stats, options=used,
                    frame=frame, crs=crs, read_kw=dict(read_kw),
                    seconds=time.perf_counter() - t0, warnings=warnings)


def tile_jobs(prep: Prepared, *, run_check=False, write=None, keep_mesh=True):
    return [tiling.TileJob(path=prep.path, index=t, window=prep.plan.window(*t),
                           plan=prep.plan, read_kw=prep.read_kw, options=prep.options,
                           offset=prep.stats["offset"], suggested=prep.suggested,
                           run_check=run_check, write=write, keep_mesh=keep_mesh)
            for t in prep.plan.tiles()]


def tile_task(job: tiling.TileJob) -> dict:
    """One tile on a worker: kept as it is (``--resume``, hashes match) or meshed."""
    if job.write is not None and job.write.resume:
        kept = job.write.kept(job)
        if kept is not None:
            return kept
    return tiling.mesh_tile(job)


def tile_entry(res: dict, frame=None) -> dict:
    """One tile as the report's ``tiles`` and the manifest list it."""
    ty, tx = res["index"]
    e = {"tile": [ty, tx], "window": list(res["window"]), "triangles": int(res["triangles"]),
         "max_error": float(res["max_error"]),
         "seconds": round(float(res["seconds"]["total"]), 6)}
    if "files" in res:
        e["file"] = res["files"][0] if res["files"] else None
        e["files"] = list(res["files"])
        e["bounds"] = res["bounds"]
        e["hash"] = res.get("hash")
    return e


# --------------------------------------------------------------------------- mesh --tile-size

@dataclass
class TiledResult:
    """What ``job.run_job`` needs of a meshing result, for a welded tiled mesh."""

    mesh: Any
    summary: dict
    levels: list
    options: Any
    warnings: list
    raster: dict
    seconds: dict
    heights: Any = None
    capped: bool = False
    region: Any = None
    level_meshes: list = dc_field(default_factory=list)
    field: Any = None
    original: Any = None


class TiledMesher:
    """``mesh --tile-size``: mesh one input's tiles on ``eng`` and weld them (a mesher
    for :func:`heightmesh.job.run_job`). Stops with exit 3, suggesting ``tiles``, as soon
    as the first tiles show that the welded mesh will not fit in this process."""

    def __init__(self, eng: Engine, size: int, quiet: bool = False):
        self.eng, self.size, self.quiet = eng, int(size), quiet

    def __call__(self, job, opts, *, read_kw, crs, run_check, region=None):
        from .readers import available_memory
        from .writers import PlacedMesh

        if region:
            raise OptionError("--region cannot be used with tiles yet")
        prep = prepare(job.input, self.size, opts, read_kw, crs, self.eng, self.quiet)
        jobs = tile_jobs(prep, run_check=run_check)
        labels = [_label(job.input, j.index, j.window) for j in jobs]
        t0 = time.perf_counter()
        seen = {"tri": 0, "valid": 0, "n": 0}
        first = max(2, self.eng.workers)

        def on_result(i, res):
            if isinstance(res, Failed):
                _raise_failed(res)
            seen["n"] += 1
            seen["tri"] += res["triangles"]
            seen["valid"] += int(res["stats"]["inner"]["n"]) + 1
            if seen["n"] >= min(first, len(jobs)):
                share = seen["valid"] / max(1, prep.stats["valid_samples"])
                est = int(seen["tri"] / max(share, 1e-12))
                need = est * tiling.WELD_BYTES_PER_TRIANGLE
                avail = available_memory()
                if avail is not None and need > avail:
                    raise InputError(
                        f"{job.input}: the welded mesh will not fit in memory: the first "
                        f"{seen['n']} tiles extrapolate to about {est:,} triangles, which "
                        f"need about {need / 2**30:.3g} GiB here ({avail / 2**30:.3g} GiB "
                        "available); `heightmesh tiles` writes one mesh per tile instead")

        results = run_all(self.eng, tile_task, jobs, labels, what="tiles", quiet=self.quiet,
                          on_result=on_result)
        t_mesh = time.perf_counter() - t0
        gm, heights = tiling.weld(results, prep.header.shape)
        if gm.n_triangles == 0:
            raise InputError(f"{job.input}: no valid cell: no 2×2 block of valid samples")
        summary = tiling.combine_stats([r["stats"] for r in results], prep.plan)
        faults = [f for r in results for f in r.get("faults", [])]
        x, y = prep.frame.xy(gm.vertices[:, 0], gm.vertices[:, 1])
        from .coords import orient_faces

        placed = PlacedMesh(np.column_stack([x, y, heights]).astype(np.float64),
                            orient_faces(gm.faces, prep.frame), crs=prep.frame.output_crs,
                            extras={"triangles": gm.n_triangles,
                                    "max_error": summary["max_error"]})
        if run_check:
            from .meshcheck import check_arrays

            faults += tiling.weld_faults(gm, prep.plan, _border_cells(results, prep.plan))
            faults += check_arrays(placed.positions, placed.faces)
        warnings = list(prep.warnings) + sorted({w for r in results for w in r["warnings"]})
        result = TiledResult(
            mesh=gm, summary=summary, levels=tiling.summed_levels(results),
            options=prep.options, warnings=warnings, raster=prep.raster_summary(),
            seconds={"read": prep.seconds, "analyse": 0.0, "mesh": t_mesh}, heights=heights)
        extra = {"tiles": [tile_entry(r) for r in results],
                 "tile_size": self.size, "tile_grid": list(prep.plan.grid)}
        from .job import Made

        return Made(result=result, frame=prep.frame, placed=placed, faults=faults,
                    extra_report=extra, t_read=prep.seconds)


def _border_cells(results, plan):
    """Cell validity beside every shared border line, from the tiles' own border reads."""
    R, C = plan.shape
    out = {}
    for r in results:
        for (kind, line), (a, b, lo) in r.get("border_cells", {}).items():
            n = (C if kind == "row" else R) - 1
            A, B = out.setdefault((kind, line), (np.zeros(n, bool), np.zeros(n, bool)))
            A[lo:lo + len(a)] |= a
            B[lo:lo + len(b)] |= b
    return lambda kind, line: out.get((kind, line), (np.zeros(0, bool), np.zeros(0, bool)))


# --------------------------------------------------------------------------- tiles

@dataclass
class TileWrite:
    """How a worker writes a tile's files (``heightmesh tiles``) and what they carry."""

    out_dir: str
    formats: list
    header: Any
    crs: str | None
    normals: bool
    ascii_ply: bool
    recipe: dict
    resume: bool = False
    content: Any = None  # pyramid.LeafContent with --tileset: the leaf's 3D Tiles content

    def paths(self, index) -> list[str]:
        ty, tx = index
        return [f"{ty}/{tx}.{fmt}" for fmt in self.formats]

    def _frame(self):
        from .coords import output_frame

        return output_frame(self.header, crs=self.crs)

    def write(self, job, verts, faces, heights, base) -> dict:
        from . import __version__
        from .coords import orient_faces
        from .outputs import Outputs
        from .writers import encode_mesh, vertex_normals

        frame = self._frame()
        x, y = frame.xy(verts[:, 0], verts[:, 1])
        pos = np.column_stack([x, y, heights]).astype(np.float64)
        f = orient_faces(faces, frame)
        h = tiling.tile_hash(self.recipe, job.window)
        bounds = [float(x.min()), float(y.min()), float(x.max()), float(y.max())]
        info = {"hash": h, "tile": list(job.index), "window": list(job.window),
                "triangles": int(len(faces)), "max_error": float(base["max_error"]),
                "bounds": bounds}
        extras = {"heightmesh_tile": info}
        nrm = vertex_normals(pos, f) if self.normals else None
        folder = Path(self.out_dir) / str(job.index[0])
        folder.mkdir(parents=True, exist_ok=True)
        # one tile's files are one all-or-nothing unit (heightmesh.outputs)
        with Outputs() as outs:
            for rel, fmt in zip(self.paths(job.index), self.formats):
                outs.stage(Path(self.out_dir) / rel, encode_mesh(
                    fmt, pos, f, normals=nrm, ascii_ply=self.ascii_ply, crs=frame.output_crs,
                    generator=f"heightmesh {__version__}", extras=extras))
            outs.commit()
        out = {"files": self.paths(job.index), "bounds": bounds, "hash": h}
        if self.content is not None:  # the tileset's leaf, from the same mesh, after it
            out["content"] = self.content.write(job, verts, faces, heights)
        return out

    def kept(self, job):
        """The tile as its files are, when every one of them carries this run's hash:
        re-measured against its window (for the report), not meshed again."""
        h = tiling.tile_hash(self.recipe, job.window)
        infos = []
        for rel in self.paths(job.index):
            info = read_tile_info(Path(self.out_dir) / rel)
            if info is None or info.get("hash") != h:
                return None
            infos.append(info)
        content = None
        if self.content is not None:
            content = self.content.kept(job)
            if content is None:  # its leaf content is missing or stale: mesh it again
                return None
        t0 = time.perf_counter()
        m = measure_tile(Path(self.out_dir) / self.paths(job.index)[0], job.window,
                         self.header, job.read_kw, self._frame(), job.offset, job.plan)
        if m is None:
            return None
        info = infos[0]
        return {"index": list(job.index), "window": list(job.window),
                "triangles": int(info["triangles"]), "vertices": m["vertices"],
                "max_error": float(info["max_error"]), "levels": [], "stats": m["stats"],
                "faults": [], "warnings": [], "files": self.paths(job.index),
                "bounds": info["bounds"], "hash": h, "kept": True, "content": content,
                "seconds": {"total": time.perf_counter() - t0}}


def read_tile_info(path) -> dict | None:
    """The ``heightmesh_tile`` extras a tile file carries (GLB/glTF asset extras, the
    ``extras`` comment of a PLY or OBJ), without reading its geometry; None when the
    file is missing or carries none."""
    import struct

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
            if path.suffix == ".glb":
                if len(head) < 20 or head[:4] != b"glTF":
                    return None
                n = struct.unpack_from("<I", head, 12)[0]
                if len(head) < 20 + n:
                    fh.seek(0)
                    head = fh.read(20 + n)
                doc = json.loads(head[20:20 + n])
                return doc.get("asset", {}).get("extras", {}).get("heightmesh_tile")
            if path.suffix == ".gltf":
                fh.seek(0)
                doc = json.loads(fh.read())
                return doc.get("asset", {}).get("extras", {}).get("heightmesh_tile")
    except (OSError, ValueError):
        return None
    text = head.decode("ascii", "replace")
    for line in text.splitlines():
        for lead in ("comment extras ", "# extras "):
            if line.startswith(lead):
                try:
                    return json.loads(line[len(lead):]).get("heightmesh_tile")
                except ValueError:
                    return None
        if line.startswith("end_header") or line.startswith("v "):
            break
    return None


class WindowFrame:
    """The whole raster's output frame seen from a window: sample (r, c) of the window is
    sample (r0 + r, c0 + c) of the raster."""

    def __init__(self, frame, r0: int, c0: int):
        self.frame, self.r0, self.c0 = frame, int(r0), int(c0)
        self.mirrored = frame.mirrored
        self.output_crs = frame.output_crs

    def xy(self, rows, cols):
        return self.frame.xy(np.asarray(rows) + self.r0, np.asarray(cols) + self.c0)

    def grid(self, x, y):
        c, r = self.frame.grid(x, y)
        return np.asarray(c) - self.c0, np.asarray(r) - self.r0

    def describe(self):
        return self.frame.describe()


def measure_tile(path, window, header, read_kw, frame, offset, plan):
    """One tile file against its window of the raster, exactly as ``mesh`` measured it
    (the same frame and re-centring): {"summary", "stats", "vertices", "eval"} or None
    when its vertices are not the window's samples."""
    from .evaluation import sample_errors
    from .measure import eval_summary, load_mesh, measure
    from .pipeline import _shifted
    from .readers import read

    field = read(header.path, window=window, **read_kw)
    loaded = load_mesh(path)
    m = measure(field, loaded, frame=WindowFrame(frame, window[0], window[1]), offset=offset)
    if not m.exact:
        return None
    emap = sample_errors(m.plot_mesh, _shifted(field, -offset))
    return {"stats": tiling._frame_stats(emap, window, plan), "vertices": len(m.plot_mesh.vertices),
            "eval": eval_summary(m, field, loaded, dem=header.path)}


def remove_manifest(out_dir) -> None:
    """The old manifest goes before any tile is replaced: a folder without one is a run
    that has not finished."""
    outputs.remove_stale(Path(out_dir) / MANIFEST, "manifest")


def sweep_temporaries(out_dir) -> None:
    """Temporary files a killed writer left in the tile folders (atomic writes name them
    ``.NAME.*.tmp``)."""
    root = Path(out_dir)
    if not root.is_dir():
        return
    for p in (list(root.glob(".*.tmp")) + list(root.glob("*/.*.tmp"))
              + list(root.glob("tileset/*/*/.*.tmp"))):
        try:
            p.unlink()
        except OSError:
            pass


def recipe(prep: Prepared, formats, normals, ascii_ply) -> dict:
    """What makes a tile file, for its hash and the manifest's ``parameters``: the options
    that change the mesh or the file, the version, the input's identity, the tile size.
    Not --workers, --scheduler, --memory-limit, --quiet, --resume or --report."""
    from . import __version__

    o = prep.options
    params = {"max_error": o.max_error, "target_error": o.target_error, "delta_d": o.delta_d,
              "delta_lambda": o.delta_lambda, "alpha": o.alpha, "tau": o.tau,
              "levels": o.levels, "wavelet": o.wavelet, "tile_size": prep.plan.size,
              "band": prep.read_kw.get("band"), "encoding": prep.read_kw.get("encoding"),
              "z_scale": prep.read_kw.get("z_scale"), "cell_size": prep.read_kw.get("cell_size"),
              "tile": prep.read_kw.get("tile"),
              "crs": prep.crs, "format": list(formats), "normals": bool(normals),
              "ascii": bool(ascii_ply)}
    for k in ("effort",):
        if hasattr(o, k):
            params[k] = getattr(o, k)
    return {"version": __version__, "input": tiling.input_identity(prep.path),
            "parameters": dict(sorted(params.items()))}


def run_tiles(path, out_dir, size, formats, opts, *, read_kw, crs, eng: Engine, resume,
              normals, ascii_ply, run_check, quiet, report=None, tileset=None) -> dict:
    """``heightmesh tiles``: every tile file, then the manifest (last, atomically).
    Returns {"manifest", "failed": [Failed...], "report"}; no manifest when a tile failed.

    ``tileset`` (:class:`heightmesh.pyramid.TilesetOptions`): also the 3D Tiles pyramid,
    its content beside the tiles and ``tileset.json`` after every content file, before
    the manifest (:mod:`heightmesh.pyramid`)."""
    from . import __version__
    from .outputs import write_file

    t0 = time.perf_counter()
    prep = prepare(path, size, opts, read_kw, crs, eng, quiet)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        from .errors import OutputError

        raise OutputError(f"{out_dir}: cannot create the output folder ({err.strerror})")
    rec = recipe(prep, formats, normals, ascii_ply)
    pyr = None
    if tileset is not None:
        from . import pyramid

        pyr = pyramid.plan(prep, opts, tileset, out, rec, resume)
        prep.warnings.extend(w for w in pyr.warnings if w not in prep.warnings)
    remove_manifest(out)
    if pyr is not None:
        pyramid.remove_tileset(out)
    writer = TileWrite(out_dir=str(out), formats=list(formats), header=prep.header, crs=crs,
                       normals=normals, ascii_ply=ascii_ply, recipe=rec, resume=resume,
                       content=pyr.leaf if pyr is not None else None)
    jobs = tile_jobs(prep, run_check=run_check, write=writer, keep_mesh=False)
    labels = [_label(path, j.index, j.window) for j in jobs]
    t1 = time.perf_counter()
    coarse: list = []
    if pyr is None:
        results = run_all(eng, tile_task, jobs, labels, what="tiles", quiet=quiet)
    else:
        from .distributed import run_graph

        got = run_graph(eng, pyramid.tasks(pyr, jobs, labels), what="tiles", quiet=quiet)
        results = [got[f"L{tuple(j.index)}"] for j in jobs]
        coarse = [v for k, v in sorted(got.items()) if k.startswith("G")]
    t_tiles = time.perf_counter() - t1
    failed, seen = [], set()
    for r in results + coarse:  # each failure once (a tile waiting for it repeats it)
        if isinstance(r, Failed) and (r.label, r.error) not in seen:
            seen.add((r.label, r.error))
            failed.append(r)
    done = [r for r in results if not isinstance(r, Failed)]
    faults = [f for r in done for f in r.get("faults", [])]
    if failed:
        return {"manifest": None, "failed": failed, "faults": faults, "prep": prep,
                "results": done}
    sweep_temporaries(out)  # every writer is done: what a dead worker left goes
    summary = tiling.combine_stats([r["stats"] for r in results], prep.plan)
    entries = [tile_entry(r) for r in results]
    manifest = {
        "version": __version__,
        "input": prep.raster_summary(),
        "output_crs": prep.frame.output_crs,
        "parameters": rec["parameters"],
        "tile_size": prep.plan.size,
        "tile_grid": list(prep.plan.grid),
        "triangles": int(sum(e["triangles"] for e in entries)),
        "max_error": summary["max_error"], "rms_error": summary["rms_error"],
        "mean_error": summary["mean_error"],
        "meshed_samples": summary["meshed_samples"],
        "unmeshed_samples": summary["unmeshed_samples"],
        "tiles": entries,
        "seconds": {"statistics": round(prep.seconds, 6), "tiles": round(t_tiles, 6),
                    "total": round(time.perf_counter() - t0, 6)},
    }
    ts = None
    if pyr is not None:  # every content file is written: tileset.json, then the manifest
        recs = pyramid.records({**{f"L{tuple(j.index)}": r for j, r in zip(jobs, results)},
                                **{f"G{i}": r for i, r in enumerate(coarse)}})
        ts = pyramid.finish(pyr, recs)
        ts["kept"] = sum(1 for r in recs if r.get("kept"))
        manifest["tileset"] = {k: v for k, v in ts.items() if k != "kept"}
    text = json.dumps(manifest, sort_keys=True, allow_nan=False, indent=2) + "\n"
    write_file(out / MANIFEST, text.encode("utf-8"))
    return {"manifest": manifest, "failed": [], "faults": faults, "prep": prep,
            "results": results, "summary": summary, "tileset": ts}


# --------------------------------------------------------------------------- eval

def eval_manifest(dem, manifest_path, *, read_kw, crs=None, max_error=None,
                  eng: Engine | None = None) -> dict:
    """``eval DEM DIR/manifest.json``: every tile against its window, with the verdict
    rules of ``eval``; the whole's figures in ``eval --json``'s keys plus ``tiles``."""
    from .coords import output_frame
    from .readers import read_header

    mpath = Path(manifest_path)
    try:
        man = json.loads(mpath.read_text())
        size = int(man["tile_size"])
        listed = {tuple(e["tile"]): e for e in man["tiles"]}
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{manifest_path}: not a heightmesh tiles manifest ({err})") from None
    header = read_header(dem, **read_kw)
    if list(header.shape) != list(man.get("input", {}).get("shape", [])):
        raise InputError(f"{manifest_path}: made from a {man.get('input', {}).get('shape')} "
                         f"raster, {dem} is {list(header.shape)}")
    if crs is None:
        crs = man.get("parameters", {}).get("crs")
    try:
        frame = output_frame(header, crs=crs)
    except ValueError as err:
        raise InputError(f"{dem}: {err}") from err
    plan = tiling.TilePlan(header.shape, size)
    eng = eng or Engine()
    tiles = plan.tiles()
    missing = [t for t in tiles if t not in listed]
    if missing:
        raise InputError(f"{manifest_path}: tiles {missing[:3]} of the {plan.grid[0]}x"
                         f"{plan.grid[1]} grid are not listed")
    for t in tiles:
        if list(listed[t]["window"]) != list(plan.window(*t)):
            raise InputError(f"{manifest_path}: tile {t[0]}/{t[1]} has window "
                             f"{listed[t]['window']}, the grid gives {list(plan.window(*t))}")
    windows = [plan.window(*t) for t in tiles]
    labels = [_label(dem, t, w) for t, w in zip(tiles, windows)]
    parts = eng.map(_window_stats_task, [(dem, plan.owned(*t), read_kw, header.shape)
                                         for t in tiles], labels)
    for p in parts:
        if isinstance(p, Failed):
            _raise_failed(p)
    stats = tiling.global_stats(parts)
    items = [(str(mpath.parent / listed[t]["file"]) if listed[t].get("file") else None, w,
              header, read_kw, frame, stats["offset"], plan) for t, w in zip(tiles, windows)]
    got = eng.map(_eval_task, items, labels)
    per, exact = [], True
    for t, w, g in zip(tiles, windows, got):
        if isinstance(g, Failed):
            _raise_failed(g)
        if g["stats"] is None:
            exact = False
        per.append((t, w, g))
    out = _whole_eval(per, plan, frame, stats, exact, max_error)
    out.update(dem=str(dem), mesh=str(manifest_path), mesh_format="manifest",
               shape=[int(header.shape[0]), int(header.shape[1])],
               output_crs=frame.output_crs, coordinates="world",
               tile_size=size, tile_grid=list(plan.grid))
    out["tiles"] = [_tile_eval_entry(t, w, listed[t].get("file"), g, max_error, stats)
                    for t, w, g in per]
    return out


def _eval_task(args):
    file, window, header, read_kw, frame, offset, plan = args
    if file is None:
        from .readers import read

        f = read(header.path, window=window, **read_kw)
        return {"stats": _empty_window_stats(f, window, plan, offset), "eval": None,
                "vertices": 0}
    from .measure import eval_summary, load_mesh, measure
    from .readers import read

    m = measure_tile(file, window, header, read_kw, frame, offset, plan)
    if m is not None:
        return m
    field = read(header.path, window=window, **read_kw)
    loaded = load_mesh(file)
    mm = measure(field, loaded, frame=WindowFrame(frame, window[0], window[1]), offset=offset)
    return {"stats": None, "eval": eval_summary(mm, field, loaded, dem=header.path),
            "vertices": len(loaded.positions)}


def _empty_window_stats(field, window, plan, offset):
    return tiling._empty_stats(field, window, plan, offset)


_TOPOLOGY = ("degenerate_triangles", "downward_triangles", "nonmanifold_edges",
             "duplicate_vertices", "unreferenced_vertices")


def _slack(stats, bound) -> float:
    """``meshcheck.bound_slack`` on the whole raster's heights, from its exact extremes."""
    zr = (stats["max"] - stats["min"]) if stats["max"] is not None else 0.0
    zmax = max(abs(stats["min"]), abs(stats["max"])) if stats["max"] is not None else 0.0
    return 1e-9 * max(abs(float(bound)), zr) + 64 * np.finfo(float).eps * zmax


def _whole_eval(per, plan, frame, stats, exact, max_error) -> dict:
    evals = [g["eval"] for _, _, g in per if g["eval"] is not None]
    if exact:
        s = tiling.combine_stats([g["stats"] for _, _, g in per], plan)
    else:
        n = sum(e["meshed_samples"] for e in evals)
        s = {"max_error": max((e["max_error"] or 0.0) for e in evals) if evals else 0.0,
             "rms_error": (float(np.sqrt(sum((e["rms_error"] or 0.0) ** 2 * e["meshed_samples"]
                                             for e in evals) / n)) if n else 0.0),
             "mean_error": (sum((e["mean_error"] or 0.0) * e["meshed_samples"]
                                for e in evals) / n if n else 0.0),
             "worst": None, "meshed_samples": n,
             "unmeshed_samples": sum(e["unmeshed_samples"] for e in evals),
             "nodata_covered": sum(e["nodata_covered"] for e in evals),
             "coverage": min((e["coverage"] for e in evals if e["coverage"] is not None),
                             default=1.0)}
    worst = s.get("worst")
    if worst is not None:
        x, y = frame.xy([worst["row"]], [worst["col"]])
        worst = {"x": float(x[0]), "y": float(y[0]), "col": int(worst["col"]),
                 "row": int(worst["row"]), "error": float(worst["error"])}
    out = {"max_error": s["max_error"], "rms_error": s["rms_error"],
           "mean_error": s["mean_error"], "worst": worst,
           "vertices": int(sum(g["vertices"] for _, _, g in per)),
           "triangles": int(sum(e["triangles"] for e in evals)),
           "coverage": s["coverage"], "nodata_covered": int(s["nodata_covered"]),
           "vertices_on_samples": bool(exact and all(e["vertices_on_samples"] for e in evals)),
           "meshed_samples": int(s["meshed_samples"]),
           "unmeshed_samples": int(s["unmeshed_samples"]),
           "nan_interpolated": int(s.get("nan_interpolated", 0)),
           "evaluation": "exact" if exact else "interpolated"}
    for k in _TOPOLOGY:
        out[k] = int(sum(e[k] for e in evals))
    if max_error is not None:
        out["max_error_bound"] = float(max_error)
        covered = out["coverage"] is None or out["coverage"] >= 1.0
        out["bound_held"] = bool(covered and out["max_error"] is not None and
                                 out["max_error"] <= float(max_error) + _slack(stats, max_error))
    return out


def _tile_eval_entry(t, w, file, g, max_error, stats) -> dict:
    e = g["eval"]
    entry = {"tile": list(t), "window": list(w), "file": file}
    if e is None:
        entry.update(triangles=0, vertices=0, max_error=0.0, rms_error=0.0, coverage=None)
    else:
        entry.update({k: e[k] for k in ("triangles", "vertices", "max_error", "rms_error",
                                        "mean_error", "coverage", "vertices_on_samples",
                                        *_TOPOLOGY)})
        if e.get("worst") is not None:
            entry["worst"] = dict(e["worst"], row=int(e["worst"]["row"]) + int(w[0]),
                                  col=int(e["worst"]["col"]) + int(w[1]))
    if max_error is not None:
        entry["bound_held"] = bool(entry["max_error"] is not None and entry["max_error"] <=
                                   float(max_error) + _slack(stats, max_error))
    return entry
