"""One input through the whole tool: read, mesh, write every output, report.

``heightmesh mesh`` runs one :class:`Job` per input; ``heightmesh regress`` runs
the same when a case asks for side outputs. No click here: the commands plan the
jobs (usage errors) and print what comes back. A job's outputs are one unit of
:mod:`heightmesh.outputs`: checked before the input is read, staged as bytes,
and put in place together at the end (or not at all).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path

from .coords import frame_for
from .errors import CheckFailed, InputError, OptionError, shown


@dataclass
class Job:
    input: str
    outputs: list[str]
    report: str | None = None
    report_png: str | None = None
    emit_levels: str | None = None
    result: object = None  # the report dict, once run
    error: str | None = None
    code: int = 0
    seconds: dict = dc_field(default_factory=dict)


def options_fit(label, field, opts, crs) -> None:
    """Option values this raster cannot take are usage errors, found before the meshing;
    a raster whose own georeferencing cannot place it is an input error."""
    from .wavelets import max_levels

    if opts.levels is not None and opts.levels > max_levels(field.shape):
        top = max_levels(field.shape)
        raise OptionError(f"{shown(label)}: --levels {opts.levels} is too many for a "
                          f"{field.shape[0]}x{field.shape[1]} raster (at most {top})")
    frame_for(label, field, crs)


def read_job_input(path, opts, read_kw, crs, region):
    """(field, region mask or None), with the option values checked against the raster."""
    from .readers import read
    from .regions import read_region

    field = read(path, **read_kw)
    options_fit(path, field, opts, crs)
    return field, (read_region(region, field) if region else None)


def job_outputs(job: Job, region=None, more_inputs=()):
    """The :class:`~heightmesh.outputs.Outputs` of ``job``, checked: no output names an
    input (exit 2) and every folder can take a new file (exit 4), before any reading."""
    from .outputs import Outputs

    outs = Outputs()
    for o in job.outputs:
        outs.declare(o, "-o")
    outs.declare(job.report, "--report")
    outs.declare(job.report_png, "--report-png")
    outs.declare_pattern(job.emit_levels, "--emit-levels")
    outs.check(inputs=[("input", job.input), ("--region file", region), *more_inputs])
    return outs


def cap_message(result) -> str:
    said = [w for w in result.warnings if w.startswith("--max-triangles") and "above" in w]
    return said[0] if said else "--max-triangles left the error above --max-error"


@dataclass
class Made:
    """One input meshed and placed, ready for the outputs: what :func:`run_job`'s writing
    and reporting need, from the whole raster (:func:`mesh_whole`) or from tiles
    (``heightmesh.tiled.TiledMesher``)."""

    result: object          # MeshResult, or tiled.TiledResult
    frame: object
    placed: object          # writers.PlacedMesh
    faults: list
    t_read: float = 0.0
    extra_report: dict = dc_field(default_factory=dict)


def mesh_whole(job: Job, opts, *, read_kw, crs, region, run_check) -> Made:
    """Read the whole raster and mesh it in this process."""
    from .pipeline import mesh
    from .writers import PlacedMesh

    t0 = time.perf_counter()
    field, mask = read_job_input(job.input, opts, read_kw, crs, region)
    t_read = time.perf_counter() - t0
    # the field is this job's own: the run may re-centre its heights in place (and puts
    # them back) unless the picture needs the per-sample error map
    result = mesh(field, opts, region=mask, keep_levels=bool(job.emit_levels or job.report_png),
                  release_input=not job.report_png)
    frame = frame_for(job.input, result.field, crs)
    extras = {"triangles": result.mesh.n_triangles, "max_error": result.summary["max_error"]}
    placed = PlacedMesh.of(result.field.z, result.mesh, frame, extras)
    faults = []
    if run_check:
        from .meshcheck import check_arrays, check_mesh

        # topology and coverage on the whole raster; the bound where it holds (the region)
        faults = check_mesh(result.mesh, result.field,
                            max_error=opts.max_error if not result.capped else None,
                            bound_mask=result.region)
        faults += check_arrays(placed.positions, placed.faces)
    return Made(result=result, frame=frame, placed=placed, faults=faults, t_read=t_read)


def run_job(job: Job, opts, *, normals, ascii_ply, run_check, read_kw, crs, region, params,
            mesher=None):
    """Mesh, write and report one input, without raising for a failed check:
    returns (report, MeshResult, mesh-checker faults). ``mesher`` replaces
    :func:`mesh_whole` (``mesh --tile-size``: ``heightmesh.tiled.TiledMesher``); the
    outputs are one all-or-nothing unit either way."""
    outs = job_outputs(job, region)
    with outs:  # leaving it without the commit removes every temporary
        out = _run_staged(job, outs, opts, normals=normals, ascii_ply=ascii_ply,
                          run_check=run_check, read_kw=read_kw, crs=crs, region=region,
                          params=params, mesher=mesher)
        outs.commit()
    return out


def _run_staged(job, outs, opts, *, normals, ascii_ply, run_check, read_kw, crs, region,
                params, mesher=None):
    from .pipeline import MeshResult
    from .report import build_report, dumps_report, parameters
    from .writers import PlacedMesh

    t0 = time.perf_counter()
    made = (mesher or mesh_whole)(job, opts, read_kw=read_kw, crs=crs, region=region,
                                  run_check=run_check)
    result, frame, placed, faults = made.result, made.frame, made.placed, made.faults
    t1 = time.perf_counter()
    for out in job.outputs:
        outs.stage(out, _encoded(job, out, placed, normals, ascii_ply))
    if job.emit_levels:
        for level, stage, gm in result.level_meshes:
            if stage != "refine":
                continue  # the contract's Γ̂_m; the final mesh is the -o output
            path = job.emit_levels.replace("{level}", str(level))
            outs.stage(path, _encoded(job, path, PlacedMesh.of(result.field.z, gm, frame),
                                      normals, ascii_ply))
    t_write = time.perf_counter() - t1
    seconds = {"read": made.t_read, "analyse": result.seconds["analyse"],
               "mesh": result.seconds["mesh"], "write": t_write,
               "total": time.perf_counter() - t0}
    job.seconds = seconds
    # the values the run used: defaults that depend on the raster filled in
    used = parameters(result.options, {k: v for k, v in params.items()
                                       if k not in asdict(result.options)})
    rep = build_report(job.input, result, frame, used, seconds)
    rep.update(made.extra_report)
    if job.report_png and isinstance(result, MeshResult):
        from .picture import render_png

        outs.stage(job.report_png, render_png(
            result.field, result.mesh, result.errors.error,
            worst=result.summary.get("worst"), levels=result.levels,
            level_meshes=[(f"{st} L{lv}", gm) for lv, st, gm in result.level_meshes] or None,
            title=shown(Path(job.input).name), bound=opts.max_error,
            inside_max=result.summary.get("inside", {}).get("max_error")))
    elif job.report_png and getattr(result, "overview", None) is not None:
        from .picture import render_overview_png

        # a tiled run: drawn from the overview the tiles gathered (heightmesh.overview)
        s = result.summary
        outs.stage(job.report_png, render_overview_png(
            result.overview, max_error=s["max_error"], rms_error=s["rms_error"],
            worst=s.get("worst"), triangles=result.mesh.n_triangles, levels=result.levels,
            title=shown(Path(job.input).name), bound=opts.max_error,
            inside_max=s.get("inside", {}).get("max_error")))
    if job.report == "-":
        outs.stage_stdout(dumps_report(rep))
    elif job.report:
        outs.stage(job.report, dumps_report(rep).encode("utf-8"))
    job.result = rep
    return rep, result, faults


def _encoded(job, path, placed, normals, ascii_ply) -> bytes:
    """A mesh file's bytes; a mesh the format cannot hold (float32 glTF positions
    beyond its range) is an input this output cannot take, exit 3."""
    try:
        return placed.encode(path, normals=normals, ascii_ply=ascii_ply)
    except ValueError as err:
        raise InputError(f"{shown(job.input)}: cannot be written as {shown(path)}: {err}") from err


def run_job_checked(job: Job, opts, **kw):
    """:func:`run_job`, then CheckFailed (exit 1) after writing everything when
    ``--check`` found a fault or ``--max-triangles`` left the bound broken."""
    rep, result, faults = run_job(job, opts, **kw)
    if faults:
        raise CheckFailed(f"{shown(job.input)}: --check found {len(faults)} fault(s): "
                          f"{faults[0]}")
    if result.capped:
        raise CheckFailed(f"{shown(job.input)}: " + cap_message(result))
    return rep
