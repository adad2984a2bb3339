"""The tool: read → analyse → initial mesh → refine per level → evaluate → write.

``mesh(field, **options)`` runs the whole method on a :class:`HeightField`
and returns a :class:`MeshResult` with the final mesh, the mesh of every level
(when asked), the exact error at every sample and the JSON-ready report.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field as dc_field, replace
from typing import Any

import numpy as np

from .heightfield import HeightField
from .gridmesh import GridMesh

# Defaults, chosen by measurement (docs/method.md says how).
DEFAULT_ALPHA = 0.7
DEFAULT_DELTA_LAMBDA = 2e-4
DEFAULT_ROUNDS = 3
# --effort: how much work goes into a small mesh once the bound holds (docs/method.md,
# "Effort"; the curve of triangles against time is in bench/results.md)
EFFORTS = (0, 1, 2)
DEFAULT_EFFORT = 2
DELTA_D_PER_BOUND = 16.0
FAST_DELTA_D_PER_BOUND = 128.0  # --effort 0
BALANCED_DELTA_D_PER_BOUND = 64.0  # --effort 1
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
    effort: int = DEFAULT_EFFORT
    rounds: int = DEFAULT_ROUNDS

    def validate(self) -> None:
        """Raise :class:`~heightmesh.errors.OptionError` for a value the method cannot use."""
        from . import validate as v

        for name in ("max_error", "target_error", "delta_d", "tau", "delta_lambda"):
            v.nonneg(name.replace("_", "-"), getattr(self, name))
        if self.delta_d is None and self.max_error is not None:
            v.derived("max-error", DELTA_D_PER_BOUND * float(self.max_error),
                      f"the default --delta-d ({DELTA_D_PER_BOUND:g} × E)")
        v.one_of("effort", self.effort, EFFORTS)
        v.unit_interval("alpha", self.alpha)
        v.at_least("max-triangles", self.max_triangles, 2)
        v.at_least("levels", self.levels, 1)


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
    region: np.ndarray | None = None
    original: HeightField | None = None  # the input when `field` is its de-noised copy


@dataclass
class Analysed:
    """What every bound on one field shares: the heights as the method sees them
    and their wavelet analysis (:func:`analyse`; pass it to :func:`mesh` as
    ``analysis=`` to mesh one field at several bounds without analysing again).

    ``centred`` holds the heights less ``offset`` (an integer near the middle of
    their range: every decision is made on those, so adding such a constant
    changes no triangle), de-noised with ``denoise``; ``work`` the heights the
    mesh carries; ``original`` the input when it was de-noised.
    """

    shape: tuple[int, int]
    offset: float
    centred: HeightField
    work: HeightField
    original: HeightField | None
    wavelets: Any  # heightmesh.wavelets.Analysis
    suggested: dict[str, Any]
    denoise: bool
    in_place: bool = False  # ``centred`` shares the input's array, shifted in place

    def fits(self, field: HeightField, opts: MeshOptions) -> None:
        """Raise ValueError unless this analysis is the one ``mesh(field, opts)`` would make."""
        want = {"shape": tuple(field.shape), "denoise": bool(opts.denoise),
                "levels": opts.levels if opts.levels is not None else self.wavelets.levels,
                "wavelet": opts.wavelet if opts.wavelet is not None else self.wavelets.wavelet}
        have = {"shape": tuple(self.shape), "denoise": self.denoise,
                "levels": self.wavelets.levels, "wavelet": self.wavelets.wavelet}
        if want != have:
            diff = ", ".join(f"{k} {have[k]!r} (options: {want[k]!r})" for k in want
                             if want[k] != have[k])
            raise ValueError(f"the analysis passed does not fit this field and options: {diff}")


def analyse(field: HeightField, *, levels: int | None = None, wavelet: str | None = None,
            denoise: bool = False, in_place: bool = False) -> Analysed:
    """Re-centre (and de-noise) ``field`` and run the wavelet analysis, once.

    ``in_place``: the heights are re-centred in the input's own array when adding the
    offset back gives every height exactly (one array instead of two); the caller
    must put them back with :func:`restore` (``mesh(release_input=True)`` does).
    """
    from . import wavelets

    offset = _offset(field)
    z = field.z
    shifted_in_place = bool(in_place and not denoise and isinstance(z, np.ndarray)
                            and z.dtype == np.float64 and z.flags.writeable
                            and _round_trips(z, offset))
    if shifted_in_place:
        field.z -= offset  # the same numbers as field.z + (-offset)
        centred = replace(field, warnings=list(field.warnings), meta=dict(field.meta))
    else:
        centred = _shifted(field, -offset)
    original = None
    if denoise:
        original = field
        centred = wavelets.denoise(centred, wavelet=wavelet)
    return Analysed(
        shape=tuple(field.shape), offset=offset, centred=centred,
        # the mesh carries the input's own heights (no copy), the de-noised ones with denoise
        work=_shifted(centred, offset) if denoise else field, original=original,
        wavelets=wavelets.analyse(centred, levels=levels, wavelet=wavelet),
        suggested=wavelets.suggest(centred), denoise=bool(denoise),
        in_place=shifted_in_place)


def restore(prep: Analysed) -> None:
    """Undo :func:`analyse`'s in-place re-centring: the input's heights, exactly."""
    if prep.in_place:
        prep.work.z += prep.offset
        prep.in_place = False


def _round_trips(z: np.ndarray, offset: float, rows: int = 256) -> bool:
    """Whether (z - offset) + offset gives back every height (NaN included), checked
    a block of rows at a time (no array of the raster's size)."""
    if offset == 0.0:
        return True
    for r in range(0, z.shape[0], rows):
        block = z[r:r + rows]
        if not np.array_equal((block - offset) + offset, block, equal_nan=True):
            return False
    return True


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


def _resolve(opts: MeshOptions, prep: Analysed) -> MeshOptions:
    """The options as the run uses them: raster-dependent defaults filled in."""
    from . import wavelets

    used = MeshOptions(**asdict(opts))
    if used.delta_d is None:
        if opts.max_error is not None:
            # detail below 16 x the bound is left to the completion, which places
            # vertices more economically than edge splits (docs/method.md, Defaults);
            # the lowest effort leaves it more (the levels then cost a fifth)
            per = (FAST_DELTA_D_PER_BOUND if opts.effort <= 0 else
                   BALANCED_DELTA_D_PER_BOUND if opts.effort == 1 else DELTA_D_PER_BOUND)
            used.delta_d = per * float(opts.max_error)
        elif opts.target_error is not None:
            # the criterion already keeps triangles within it from splitting, so
            # a low threshold only refines where the error is still too large
            used.delta_d = TARGET_DELTA_D_FRACTION * wavelets.height_range(prep.centred)
        else:
            used.delta_d = float(prep.suggested["delta_d"])
    used.delta_d = float(used.delta_d)
    used.tau = float(opts.tau if opts.tau is not None else prep.suggested["tau"])
    used.levels = int(prep.wavelets.levels)
    used.wavelet = prep.wavelets.wavelet
    return used


ASIDE_TRIANGLES = (8192, 1 << 19)  # meshes whose level figures are worked out aside
ASIDE_SAMPLES = 1 << 16  # or a coarser one's, on a grid this large (they read every sample)


class _LevelLog:
    """The report's ``levels``: one entry per stage, and the level meshes when kept.

    A stage's error figures need a pass over the triangles made since the last
    stage. With two or more threads, on a mesh of ASIDE_TRIANGLES[0] to
    ASIDE_TRIANGLES[1] triangle slots, or of fewer on a grid of ASIDE_SAMPLES or
    more, they are worked out on a thread of their own (the kernel runs without
    the GIL) from a copy of the mesh's arrays, while the next level is meshed on
    the calling thread, which has the only core the levels use; :meth:`settle`
    waits for them. The figures are the same either way. A coarse mesh's figures
    read every sample of the grid however few its triangles; on a small grid they
    cost less than handing them over. A larger mesh's copy would add to the run's
    peak memory (fBm 4097²: 1.34 → 1.64 GiB, its copies waiting into the completion).
    """

    def __init__(self, hm, field: HeightField, keep_meshes: bool):
        import numba

        self.hm = hm
        self.field = field
        self.keep_meshes = keep_meshes
        self.entries: list[dict[str, Any]] = []
        self.meshes: list[tuple[int, str, GridMesh]] = []
        self.memo: dict = {}  # per-triangle sums of squares, between levels
        self.aside = numba.get_num_threads() >= 2
        self.pending: list[tuple[dict[str, Any], Any]] = []

    def __call__(self, level: int, stage: str, t_start: float, final: bool = False) -> None:
        # one pass over the half-edge arrays, no export (a level report was a full
        # export and evaluation; ``field`` is the heights ``hm`` was built on); the
        # last stage's figures come from the final evaluation (see settle)
        entry = {"level": int(level), "stage": stage, "vertices": self.hm.vertices,
                 "triangles": self.hm.triangles, "max_error": None, "rms_error": None}
        if not final:
            if self.aside and self.hm.slots <= ASIDE_TRIANGLES[1] and (
                    self.hm.slots >= ASIDE_TRIANGLES[0] or self.hm.z.size >= ASIDE_SAMPLES):
                from .threads import thread_pool

                snap = self.hm.figures_snapshot()
                self.pending.append(
                    (entry, thread_pool(1, "figures").submit(snap.figures, self.memo)))
            else:
                self._wait()  # the sums run level to level: those aside come first
                ev = self.hm.error_stats(self.memo)
                entry["max_error"] = ev["max_error"]
                entry["rms_error"] = ev["rms_error"]
        else:
            self.memo = {}  # the per-triangle sums are not needed any more
        entry["seconds"] = round(float(time.perf_counter() - t_start), 6)
        self.entries.append(entry)
        if self.keep_meshes:
            self.meshes.append((int(level), stage, self.hm.export()))

    def _wait(self) -> None:
        for e, job in self.pending:
            ev = job.result()
            e["max_error"] = ev["max_error"]
            e["rms_error"] = ev["rms_error"]
        self.pending = []

    def settle(self, summary: dict) -> None:
        """The figures worked out aside are waited for; the last stage is the final
        mesh: its figures are the final evaluation's."""
        self._wait()
        for e in self.entries:
            if e["max_error"] is None:
                e["max_error"] = summary["max_error"]
                e["rms_error"] = summary["rms_error"]


def _counted_samples(field: HeightField, region: np.ndarray | None):
    """(heights whose error counts, NaN elsewhere, or None for all of them; region as
    a flat uint8 mask)."""
    if region is None:
        return None, np.ones(field.z.size, np.uint8)
    if region.shape != field.z.shape:
        raise ValueError(f"region mask has shape {region.shape}, raster has {field.z.shape}")
    zs = field.z.copy()
    zs[~region] = np.nan
    return zs, region.ravel().astype(np.uint8)


def _initial_mesh(prep: Analysed, opts: MeshOptions, zs: np.ndarray, pixel: tuple[float, float]):
    """Γ_{M−1} from the 47 templates, loaded into a mesh ready for editing."""
    from . import templates
    from .halfedge import HalfEdgeMesh

    tmesh, _info = templates.template_mesh(prep.centred, prep.wavelets, tau=opts.tau)
    # the triangle errors are kept exact against the run's error criterion
    bound = opts.max_error if opts.max_error is not None else opts.target_error
    hm = HalfEdgeMesh(prep.centred.z, zs, sx=pixel[0], sy=pixel[1], bound=bound,
                      cap_v=2 * len(tmesh.vertices) + 64, cap_t=2 * len(tmesh.faces) + 64)
    hm.load(tmesh)
    return hm


def _complete(hm, opts: MeshOptions, log: _LevelLog) -> None:
    """``--max-error``: the completion, then the bound-keeping clean-up."""
    from .cleanup import clean_up
    from .completion import complete

    t_start = time.perf_counter()
    complete(hm, float(opts.max_error))
    clean_up(hm, float(opts.max_error), opts.alpha, effort=opts.effort)
    log(0, "complete", t_start, final=opts.max_triangles is None)


def _cap(hm, opts: MeshOptions, log: _LevelLog, in_region: str, warnings: list[str]) -> bool:
    """``--max-triangles``: take vertices out, the least harmful first, until it fits.
    Returns True when that leaves the error above ``--max-error``."""
    from .cleanup import reduce_to

    t_start = time.perf_counter()
    before = hm.triangles
    left = reduce_to(hm, opts.max_triangles)
    log(0, "cap", t_start, final=True)
    reached = hm.max_error()  # where the bound applies (inside the region, if any)
    what = (f"--max-triangles {opts.max_triangles}: reduced the mesh from {before:,} to "
            f"{left:,} triangles, max error {reached:.6g}{in_region}")
    capped = opts.max_error is not None and reached > float(opts.max_error)
    warnings.append(f"{what}, above --max-error {opts.max_error:g}" if capped else what)
    if left > opts.max_triangles:
        warnings.append(f"--max-triangles {opts.max_triangles}: {left:,} triangles is the "
                        "fewest this domain allows (its corners and bends must stay)")
    return capped


def _summary(final: GridMesh, prep: Analysed, region: np.ndarray | None):
    """The exact error at every sample, and the report's figures."""
    from .evaluation import sample_errors

    emap = sample_errors(final, prep.centred)
    summary = emap.summary()
    if region is not None:
        summary["inside"] = _part_stats(final, emap, region)
        summary["outside"] = _part_stats(final, emap, ~region)
    if prep.original is not None:
        # the mesh carries de-noised heights; measure it against the input too
        both = emap.covered & prep.original.valid
        d = np.abs(emap.interp[both] + prep.offset - prep.original.z[both])
        summary["original_max_error"] = float(d.max()) if d.size else 0.0
        summary["original_rms_error"] = float(np.sqrt(np.mean(d * d))) if d.size else 0.0
    return emap, summary


def _without_gc(fn):
    """Python's cycle collector stays off while a mesh is made: the run creates no
    cycles, and each kernel call's small objects made it scan the whole heap
    (5 % of the level loop's time under perf)."""
    import functools
    import gc

    @functools.wraps(fn)
    def run(*args, **kw):
        was = gc.isenabled()
        gc.disable()
        try:
            return fn(*args, **kw)
        finally:
            if was:
                gc.enable()

    return run


@_without_gc
def mesh(
    field: HeightField,
    options: MeshOptions | None = None,
    *,
    region: np.ndarray | None = None,
    keep_levels: bool = False,
    analysis: Analysed | None = None,
    seed=None,
    release_input: bool = False,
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
    analysis : Analysed, optional
        The result of :func:`analyse` on this field with these options' levels,
        wavelet and de-noising, shared between runs at several bounds.
    seed : callable, optional
        ``seed(hm)`` edits the initial mesh (a :class:`~heightmesh.halfedge.HalfEdgeMesh`)
        right after the template mesh is loaded, before the level loop; the tiled meshing
        puts its shared border vertices there and marks them ``fixed``
        (:func:`heightmesh.tiling.seed_borders`).
    release_input : bool
        The caller hands ``field`` over for the run (``heightmesh mesh`` does): its
        heights are re-centred in place while the mesh is made (one array of heights
        instead of two, where that is exact) and put back exactly before returning;
        the result then carries no per-sample error map (``errors`` is None).
    """
    opts = MeshOptions(**asdict(options)) if options is not None else MeshOptions()
    for k, v in kw.items():
        if not hasattr(opts, k):
            raise TypeError(f"unknown option {k!r}")
        setattr(opts, k, v)
    opts.validate()
    t_start = time.perf_counter()
    own_analysis = analysis is None
    if own_analysis:
        analysis = analyse(field, levels=opts.levels, wavelet=opts.wavelet, denoise=opts.denoise,
                           in_place=release_input)
    else:
        analysis.fits(field, opts)
    undo = (analysis.work, analysis.offset) if analysis.in_place else None
    held = [analysis]  # handed over, so the run can free the wavelet analysis
    del analysis
    try:
        return _mesh(field, opts, held, own_analysis, t_start, region, keep_levels, seed,
                     release_input)
    finally:
        if undo is not None:
            undo[0].z += undo[1]  # restore(): the input's heights, exactly


def _mesh(field, opts, held, own_analysis, t_start, region, keep_levels, seed,
          release_input) -> MeshResult:
    from .refine import refine_levels

    analysis = held.pop()
    t_analyse = time.perf_counter() - t_start
    used = _resolve(opts, analysis)
    warnings: list[str] = list(field.warnings)
    if region is not None:
        region = np.asarray(region, dtype=bool)
    zs, region_flat = _counted_samples(analysis.centred, region)
    in_region = " inside the region" if region is not None else ""

    t_mesh = time.perf_counter()
    hm = _initial_mesh(analysis, used, zs, _pixel_size(field))
    if seed is not None:
        seed(hm)
    log = _LevelLog(hm, analysis.centred, keep_levels)
    log(used.levels - 1, "template", t_mesh)
    refine_levels(hm, analysis.wavelets, used, delta_d=used.delta_d, tau=used.tau,
                  region_flat=region_flat, record=log)
    log.memo = {}  # kept only between levels: the completion remakes most triangles
    region_flat = None  # (a byte per sample) only the level split reads it
    if own_analysis:  # the levels were its last use: free it for the completion
        analysis = replace(analysis, wavelets=None)
    if used.max_error is not None:
        _complete(hm, used, log)
    elif used.target_error is not None and (reached := hm.max_error()) > used.target_error:
        warnings.append(
            f"--target-error {used.target_error:g} not met: the finest level's mesh has max "
            f"error {reached:.6g}{in_region} (the paper's criterion gives no guarantee; "
            "--max-error does)")
    capped = False
    if used.max_triangles is not None and hm.triangles > used.max_triangles:
        capped = _cap(hm, used, log, in_region, warnings)
    hm.drop_errors()  # the export needs the topology only
    final = hm.export()  # canonical already
    log.hm = hm = None  # the mesh under edit is freed before the final evaluation
    t_mesh = time.perf_counter() - t_mesh

    emap, summary = _summary(final, analysis, region)
    if release_input:
        emap = None  # its heights are the centred ones, about to be shifted back
    log.settle(summary)
    seconds = {"analyse": t_analyse, "mesh": t_mesh, "total": time.perf_counter() - t_start}
    return MeshResult(
        field=analysis.work, mesh=final, options=used, levels=log.entries,
        level_meshes=log.meshes, errors=emap, summary=summary, seconds=seconds,
        warnings=warnings, capped=capped, region=region, original=analysis.original)


def _shifted(field: HeightField, dz: float) -> HeightField:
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


def write(result: MeshResult, path, *, fmt: str | None = None, crs: str | None = None,
          normals: bool = False, ascii_ply: bool = False) -> str:
    """Write ``result``'s mesh to ``path`` (.glb, .gltf, .ply or .obj) atomically, as the CLI does.

    Positions follow the contract's coordinate rules (the same frame as
    ``heightmesh mesh``); returns the format written.
    """
    from .coords import output_frame
    from .writers import PlacedMesh

    extras = {"triangles": result.mesh.n_triangles, "max_error": result.summary["max_error"]}
    placed = PlacedMesh.of(result.field.z, result.mesh, output_frame(result.field, crs=crs), extras)
    return placed.write(path, fmt=fmt, normals=normals, ascii_ply=ascii_ply)
