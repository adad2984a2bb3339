"""The tool: read → analyse → initial mesh → refine per level → evaluate → write.

``mesh(field, **options)`` runs the whole method on a :class:`HeightField`
and returns a :class:`MeshResult` with the final mesh, the mesh of every level
(when asked), the exact error at every sample and the JSON-ready report.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field as dc_field
from typing import Any

import numpy as np

from . import __version__
from .field import HeightField
from .gridmesh import GridMesh

# Defaults, chosen by measurement (docs/method.md says how).
DEFAULT_ALPHA = 0.7
DEFAULT_DELTA_LAMBDA = 2e-4
DEFAULT_ROUNDS = 3
DELTA_D_PER_BOUND = 16.0
TARGET_DELTA_D_FRACTION = 0.005


@dataclass
class MeshOptions:
    """Every option of ``heightmesh mesh`` that shapes the mesh (None = unset)."""

    max_error: float | None = None
    target_error: float | None = None
    max_triangles: int | None = None
    delta_d: float | None = None
    delta_lambda: float = DEFAULT_DELTA_LAMBDA
    alpha: float = DEFAULT_ALPHA
    tau: float | None = None
    levels: int | None = None
    wavelet: str | None = None
    denoise: bool = False
    rounds: int = DEFAULT_ROUNDS

    def validate(self) -> None:
        for name in ("max_error", "target_error", "delta_d", "tau"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name.replace('_', '-')} must be a finite number >= 0, got {v}")
        if self.max_error is not None and self.max_error < 0:
            raise ValueError("max-error must be >= 0")
        if not (0.0 <= self.alpha <= 1.0):
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha}")
        if not (math.isfinite(self.delta_lambda) and self.delta_lambda >= 0):
            raise ValueError(f"delta-lambda must be >= 0, got {self.delta_lambda}")
        if self.max_triangles is not None and self.max_triangles < 2:
            raise ValueError(f"max-triangles must be >= 2, got {self.max_triangles}")
        if self.levels is not None and self.levels < 1:
            raise ValueError(f"levels must be >= 1, got {self.levels}")


@dataclass
class MeshResult:
    field: HeightField
    mesh: GridMesh
    options: MeshOptions
    levels: list[dict[str, Any]]
    level_meshes: list[tuple[int, str, GridMesh]]
    errors: Any  # evaluate.ErrorMap of the final mesh
    summary: dict[str, Any]
    seconds: dict[str, float]
    warnings: list[str] = dc_field(default_factory=list)
    capped: bool = False  # --max-triangles stopped refinement above --max-error
    analysis: Any = None
    region: np.ndarray | None = None
    original: HeightField | None = None  # the input when `field` is its de-noised copy


def _pixel_size(field: HeightField) -> tuple[float, float]:
    """Sample spacing (along columns, along rows) in output units at the raster's centre.

    Angles (the swap's R_theta) and normals (vertex removal) are measured in
    the output frame, so a geographic raster is measured in metres; the spacing
    comes from the same frame the writers use.
    """
    if field.transform is None:
        return float(field.cell_size), float(field.cell_size)
    from .coords import output_frame

    try:
        frame = output_frame(field)
    except ValueError:
        t = field.transform
        return math.hypot(t.a, t.d), math.hypot(t.b, t.e)
    rows, cols = field.shape
    r, c = max(0, rows // 2 - 1), max(0, cols // 2 - 1)
    x, y = frame.xy(np.array([r, r, r + 1]), np.array([c, c + 1, c]))
    return float(math.hypot(x[1] - x[0], y[1] - y[0])), float(math.hypot(x[2] - x[0], y[2] - y[0]))


def _level_entry(level: int, stage: str, gm: GridMesh, field, seconds: float) -> dict:
    from .evaluation import sample_errors

    ev = sample_errors(gm, field).summary()
    return {
        "level": int(level),
        "stage": stage,
        "vertices": gm.n_vertices,
        "triangles": gm.n_triangles,
        "max_error": ev["max_error"],
        "rms_error": ev["rms_error"],
        "seconds": round(float(seconds), 6),
    }


def mesh(
    field: HeightField,
    options: MeshOptions | None = None,
    *,
    region: np.ndarray | None = None,
    keep_levels: bool = False,
    **kw,
) -> MeshResult:
    """Mesh a height field with the wavelet-guided hierarchical method.

    Parameters
    ----------
    field : HeightField
    options : MeshOptions, or the same names as keyword arguments
    region : (rows, cols) bool, optional
        Selective triangulation: outside it no subdivision happens and the
        bound is not enforced.
    keep_levels : bool
        Keep a copy of every level mesh (``--emit-levels``, the level strip).
    """
    from . import analysis as wavelets
    from . import templates
    from .evaluation import sample_errors
    from .refine import Refiner

    opts = options or MeshOptions()
    for k, v in kw.items():
        if not hasattr(opts, k):
            raise TypeError(f"unknown option {k!r}")
        setattr(opts, k, v)
    opts.validate()
    t_start = time.perf_counter()
    warnings: list[str] = list(field.warnings)
    # -- re-centre: every decision is made on z - offset, offset an integer
    # near the middle of the range, so adding a constant (a power of two, or
    # any integer the floats hold exactly) changes no triangle and no error
    offset = _offset(field)
    centred = _shifted(field, -offset)
    original = None
    if opts.denoise:
        original = field
        centred = wavelets.denoise(centred, wavelet=opts.wavelet)
    work = _shifted(centred, offset)  # the heights the mesh carries

    # -- analyse --------------------------------------------------------------
    t0 = time.perf_counter()
    ana = wavelets.analyse(centred, levels=opts.levels, wavelet=opts.wavelet)
    M = int(ana.levels)
    defaults = wavelets.suggest(centred)
    if opts.delta_d is not None:
        delta_d = float(opts.delta_d)
    elif opts.max_error is not None:
        # detail below 16 x the bound is left to the completion, which places
        # vertices more economically than edge splits: measured on crater 2 m,
        # 28,244 triangles in 1.7 s against 28,387 in 4.0 s at the raster default
        delta_d = DELTA_D_PER_BOUND * float(opts.max_error)
    elif opts.target_error is not None:
        # the criterion already keeps triangles within it from splitting, so
        # a low threshold only refines where the error is still too large
        delta_d = TARGET_DELTA_D_FRACTION * wavelets.height_range(centred)
    else:
        delta_d = float(defaults["delta_d"])
    tau = opts.tau if opts.tau is not None else float(defaults["tau"])
    t_analyse = time.perf_counter() - t0

    # -- samples that count: valid, and inside the region if one is given ----
    z = centred.z
    zs = z.copy()
    if region is not None:
        region = np.asarray(region, dtype=bool)
        if region.shape != z.shape:
            raise ValueError(f"region mask has shape {region.shape}, raster has {z.shape}")
        zs[~region] = np.nan
    region_flat = (np.ones(z.size, np.uint8) if region is None
                   else region.ravel().astype(np.uint8))

    # -- initial mesh ---------------------------------------------------------
    t0 = time.perf_counter()
    tmesh, _tinfo = templates.template_mesh(centred, ana, tau=tau)
    sx, sy = _pixel_size(field)
    ref = Refiner(np.where(centred.valid, z, np.nan), zs, sx=sx, sy=sy)
    ref.load(tmesh)
    levels: list[dict] = []
    level_meshes: list[tuple[int, str, GridMesh]] = []

    def record(level, stage, t_level):
        gm = ref.export()
        levels.append(_level_entry(level, stage, gm, centred, time.perf_counter() - t_level))
        if keep_levels:
            level_meshes.append((level, stage, gm))
        return levels[-1]

    record(M - 1, "template", t0)

    # -- refine level by level ------------------------------------------------
    bound = -1.0
    # a triangle already within the error criterion needs no split
    err_gate = (opts.target_error if opts.target_error is not None
                else opts.max_error if opts.max_error is not None else -1.0)
    for m in range(M - 1, -1, -1):
        t_level = time.perf_counter()
        if m < M - 1:
            lvl = m + 1  # Γ̂_{m+1} → Γ_m is driven by d_{m+1}
            energy = np.ascontiguousarray(ana.energy(lvl), dtype=np.float64)
            dominant = np.ascontiguousarray(ana.dominant(lvl, tau), dtype=np.int8)
            scale = float(2 ** lvl)
            for _ in range(opts.rounds):
                n = ref.split_round(energy, dominant, scale, delta_d, region_flat, err_gate)
                ref.swap(opts.alpha, rounds=1)
                if n == 0:
                    break
        else:
            ref.swap(opts.alpha, rounds=opts.rounds)
        ref.remove_flat_vertices(opts.delta_lambda)
        ref.swap(opts.alpha, rounds=1)
        record(m, "refine", t_level)
        # the criterion is judged where it applies: inside the region, if one is given
        # (the refiner's triangle errors count only those samples)
        if opts.target_error is not None and ref.max_error() <= opts.target_error:
            break

    capped = False
    if opts.max_error is not None:
        t_level = time.perf_counter()
        bound = float(opts.max_error)
        # insertions are legalised Delaunay (xi-legalisation was measured and
        # gave more triangles); alpha acts in the levels and the final swaps
        ref.complete(bound)
        ref.clean_up(bound, opts.alpha)
        record(0, "complete", t_level)
    elif opts.target_error is not None and (reached := ref.max_error()) > opts.target_error:
        warnings.append(
            f"--target-error {opts.target_error:g} not met: the finest level's mesh has max error "
            f"{reached:.6g}{' inside the region' if region is not None else ''} (the "
            f"paper's criterion gives no guarantee; --max-error does)")
    if opts.max_triangles is not None and ref.triangles > opts.max_triangles:
        # the cap: take vertices out, the least harmful first, until it fits
        t_level = time.perf_counter()
        before = ref.triangles
        left = ref.reduce_to(opts.max_triangles)
        record(0, "cap", t_level)
        reached = ref.max_error()  # where the bound applies (inside the region, if any)
        what = (f"--max-triangles {opts.max_triangles}: reduced the mesh from {before:,} to "
                f"{left:,} triangles, max error {reached:.6g}"
                + (" inside the region" if region is not None else ""))
        if opts.max_error is not None and reached > bound:
            capped = True
            warnings.append(f"{what}, above --max-error {bound:g}")
        else:
            warnings.append(what)
        if left > opts.max_triangles:
            warnings.append(f"--max-triangles {opts.max_triangles}: {left:,} triangles is the "
                            "fewest this domain allows (its corners and bends must stay)")

    final = ref.export().canonical()
    t_mesh = time.perf_counter() - t0

    emap = sample_errors(final, centred)
    summary = emap.summary()
    if region is not None:
        summary["inside"] = _part_stats(final, emap, region)
        summary["outside"] = _part_stats(final, emap, ~region)
    if original is not None:
        # the mesh carries de-noised heights; measure it against the input too
        both = emap.covered & original.valid
        d = np.abs(emap.interp[both] + offset - original.z[both])
        summary["original_max_error"] = float(d.max()) if d.size else 0.0
        summary["original_rms_error"] = float(np.sqrt(np.mean(d * d))) if d.size else 0.0
    seconds = {"analyse": t_analyse, "mesh": t_mesh, "total": time.perf_counter() - t_start}
    opts_used = MeshOptions(**asdict(opts))
    opts_used.delta_d = delta_d
    opts_used.tau = tau
    opts_used.levels = M
    opts_used.wavelet = ana.wavelet
    return MeshResult(
        field=work, mesh=final, options=opts_used, levels=levels, level_meshes=level_meshes,
        errors=emap, summary=summary, seconds=seconds, warnings=warnings, capped=capped,
        analysis=ana, region=region, original=original if original is not None else None,
    )


def _shifted(field: HeightField, dz: float) -> HeightField:
    from dataclasses import replace

    return replace(field, z=field.z + dz, warnings=list(field.warnings), meta=dict(field.meta))


def _offset(field: HeightField) -> float:
    v = field.z[field.valid]
    if not v.size:
        return 0.0
    mid = 0.5 * (float(v.min()) + float(v.max()))
    return float(np.floor(mid)) if np.isfinite(mid) and abs(mid) < 2.0 ** 52 else 0.0


def _part_stats(gm: GridMesh, emap, part: np.ndarray) -> dict:
    """Max/RMS error over the samples in `part` and the triangles whose centre lies there.

    The errors are the whole mesh's (``emap``, vertex heights from every sample), read
    at the part's samples: a triangle across the part's edge counts at its samples inside.
    """
    e = emap.error[part & emap.meshed]
    s = {"max_error": float(e.max()) if e.size else 0.0,
         "rms_error": float(np.sqrt(np.mean(e * e))) if e.size else 0.0}
    r = gm.vertices[:, 0][gm.faces].mean(axis=1)
    c = gm.vertices[:, 1][gm.faces].mean(axis=1)
    inside = part[np.floor(r + 0.5).astype(int), np.floor(c + 0.5).astype(int)]
    return {"max_error": s["max_error"], "rms_error": s["rms_error"],
            "triangles": int(np.count_nonzero(inside))}


def world_positions(result: MeshResult, crs: str | None = None):
    """(positions (n,3) float64 ENU, faces (m,3) CCW seen from above, frame)."""
    from .coords import output_frame

    frame = output_frame(result.field, crs=crs)
    gm = result.mesh
    x, y = frame.xy(gm.vertices[:, 0], gm.vertices[:, 1])
    heights = result.field.z[gm.vertices[:, 0], gm.vertices[:, 1]]
    pos = np.column_stack([x, y, heights]).astype(np.float64)
    faces = gm.faces[:, ::-1].copy() if frame.mirrored else gm.faces.copy()
    return pos, faces, frame


def write(result: MeshResult, path, *, fmt: str | None = None, crs: str | None = None,
          normals: bool = False, ascii_ply: bool = False) -> str:
    """Write ``result``'s mesh to ``path`` (.glb, .gltf, .ply or .obj) atomically, as the CLI does.

    Positions follow the contract's coordinate rules (the same frame as
    ``heightmesh mesh``); returns the format written.
    """
    from .writers import vertex_normals, write_mesh

    pos, faces, frame = world_positions(result, crs=crs)
    nrm = vertex_normals(pos, faces) if normals else None
    extras = {"triangles": int(len(faces))}
    if result.summary:
        extras["max_error"] = result.summary["max_error"]
    return write_mesh(path, pos, faces, fmt=fmt, normals=nrm, ascii_ply=ascii_ply,
                      crs=frame.output_crs, generator=f"heightmesh {__version__}", extras=extras)
