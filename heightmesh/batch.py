"""One or many inputs through ``heightmesh mesh``: plan, run, write, report.

A batch keeps going when one input fails (its error is printed, the others are
written) and exits 1 at the end; a single input keeps its own exit code (3 for
a bad input, 4 for an unwritable output) so scripts can tell them apart.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path

import click

from . import __version__
from .errors import CheckFailed, HeightmeshError, InputError, OptionError, OutputError


@dataclass
class Job:
    input: str
    outputs: list[str]
    report: str | None = None
    report_png: str | None = None
    emit_levels: str | None = None
    result: object = None
    error: str | None = None
    code: int = 0
    seconds: dict = dc_field(default_factory=dict)


def _needs_stem(value, name, several):
    if value and several and value != "-" and "{stem}" not in value:
        raise click.UsageError(f"{name} needs a {{stem}} placeholder with several inputs")
    if value == "-" and several and name == "--report":
        raise click.UsageError("--report - (stdout) takes one input")


def plan_outputs(inputs, report, report_png, emit_levels):
    """Check the side outputs' patterns; returns input -> (report, report_png, emit_levels)."""
    from .writers import format_for_path

    several = len(inputs) > 1
    if report_png == "-":
        raise click.UsageError("--report-png needs a file name (a PNG does not go to stdout)")
    if emit_levels is not None and "{level}" not in emit_levels:
        raise click.UsageError("--emit-levels needs a {level} placeholder")
    if emit_levels is not None:
        try:
            format_for_path(emit_levels)
        except ValueError as err:
            raise click.BadParameter(str(err), param_hint="--emit-levels")
    _needs_stem(report, "--report", several)
    _needs_stem(report_png, "--report-png", several)
    _needs_stem(emit_levels, "--emit-levels", several)

    if several and any(v and v != "-" for v in (report, report_png, emit_levels)):
        # the files come from the stems: two inputs with one stem would share them
        stems: dict[str, str] = {}
        for inp in inputs:
            stem = Path(inp).stem
            if stem in stems and stems[stem] != inp:
                raise click.UsageError(f"two inputs with the same stem {stem!r}: {stems[stem]} "
                                       f"and {inp} (their {{stem}} files would collide)")
            stems[stem] = inp

    def sub(inp):
        stem = Path(inp).stem
        return tuple(v.replace("{stem}", stem) if v else v for v in (report, report_png, emit_levels))
    return sub


def plan_jobs(ctx, inputs, outputs, out_dir, formats, report, report_png, emit_levels):
    several = len(inputs) > 1
    if outputs and out_dir:
        raise click.UsageError("use either -o or --out-dir, not both")
    if not outputs and not out_dir:
        raise click.UsageError("no output: give -o OUT (one input) or --out-dir DIR")
    if outputs and several:
        raise click.UsageError("-o takes one input; several inputs need --out-dir")
    if formats and not out_dir:
        raise click.UsageError("--format goes with --out-dir (with -o the suffix decides)")
    from .writers import format_for_path

    for o in outputs:
        try:
            format_for_path(o)
        except ValueError as err:
            raise click.BadParameter(str(err), param_hint="-o")
    sub = plan_outputs(inputs, report, report_png, emit_levels)
    if out_dir:
        try:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{out_dir}: cannot create the output folder ({err.strerror})")
    stems: dict[str, str] = {}
    jobs = []
    for inp in inputs:
        stem = Path(inp).stem
        if stem in stems:
            raise click.UsageError(f"two inputs with the same stem {stem!r}: {stems[stem]} and {inp}")
        stems[stem] = inp
        if out_dir:
            outs = [str(Path(out_dir) / f"{stem}.{f}") for f in (formats or ["glb"])]
        else:
            outs = list(outputs)
        job = Job(inp, outs, *sub(inp))
        _no_collisions(job)
        jobs.append(job)
    return jobs


def _no_collisions(job: Job) -> None:
    """Two outputs of one run on the same file would overwrite each other silently.

    Paths are compared as absolute paths, case-folded too (a case-insensitive file
    system would merge them); a level-mesh pattern collides with any output it could
    produce for some level number.
    """
    import os
    import re

    def key(path):
        return os.path.abspath(path).casefold()

    seen: dict[str, str] = {}
    named = [("-o", o) for o in job.outputs] + [("--report", job.report),
                                                ("--report-png", job.report_png)]
    for opt, path in named:
        if not path or path == "-":
            continue
        k = key(path)
        if k in seen:
            raise click.UsageError(f"{seen[k]} and {opt} name the same file {path}")
        seen[k] = opt
    if job.emit_levels:
        head, _, tail = key(job.emit_levels).partition("{level}")
        level_file = re.compile(re.escape(head) + r"\d+" + re.escape(tail.replace("{level}", "")))
        for k, opt in seen.items():
            if level_file.fullmatch(k):
                raise click.UsageError(f"--emit-levels {job.emit_levels} can write the file "
                                       f"{opt} names")


def parameters(opts, kw) -> dict:
    """Every option, defaults included; None where unset."""
    p = asdict(opts)
    p.pop("rounds", None)
    p.update(kw)
    return {k: p[k] for k in sorted(p)}


def build_report(job: Job, result, frame, read_kw, params, seconds) -> dict:
    from .readers import raster_summary

    field = result.original if result.original is not None else result.field
    rs = raster_summary(field)
    s = result.summary
    worst = dict(s["worst"]) if s.get("worst") else None
    if worst is not None:
        x, y = frame.xy([worst["row"]], [worst["col"]])
        worst = {"x": float(x[0]), "y": float(y[0]), "col": int(worst["col"]),
                 "row": int(worst["row"]), "error": float(worst["error"])}
    rep = {
        "version": __version__,
        "input": {
            "path": job.input,
            "shape": rs["shape"], "dtype": rs["dtype"], "crs": rs["crs"],
            "transform": rs["transform"], "nodata": rs["nodata"],
            "valid_samples": rs["valid_samples"],
        },
        "output_crs": frame.output_crs,
        "parameters": params,
        "vertices": result.mesh.n_vertices,
        "triangles": result.mesh.n_triangles,
        "max_error": s["max_error"],
        "rms_error": s["rms_error"],
        "mean_error": s["mean_error"],
        "worst": worst,
        "meshed_samples": s["meshed_samples"],
        "unmeshed_samples": s["unmeshed_samples"],
        "levels": result.levels,
        "seconds": {k: round(float(v), 6) for k, v in seconds.items()},
        "warnings": list(result.warnings),
    }
    for extra in ("original_max_error", "original_rms_error", "inside", "outside"):
        if extra in s:
            rep[extra] = s[extra]
    return rep


def dumps_report(rep: dict) -> str:
    return json.dumps(rep, sort_keys=True, allow_nan=False, indent=2) + "\n"


def _write_text(path, text):
    from .writers import atomic_write_bytes

    if path == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    atomic_write_bytes(path, text.encode("utf-8"))


def options_fit(label, field, opts, crs) -> None:
    """Option values this raster cannot take are usage errors, found before the meshing."""
    from .analysis import max_levels
    from .coords import output_frame

    if opts.levels is not None and opts.levels > max_levels(field.shape):
        top = max_levels(field.shape)
        raise OptionError(f"{label}: --levels {opts.levels} is too many for a "
                          f"{field.shape[0]}x{field.shape[1]} raster (at most {top})")
    if crs is not None:
        try:
            output_frame(field, crs=crs)
        except ValueError as err:
            raise OptionError(f"{label}: {err}") from err


def run_one(job: Job, opts, *, normals, ascii_ply, run_check, read_kw, crs, region, params):
    """Mesh, write and report one input; raises CheckFailed (exit 1) after writing
    everything when --check found a fault or --max-triangles left the bound broken."""
    rep, result, faults = mesh_job(job, opts, normals=normals, ascii_ply=ascii_ply,
                                   run_check=run_check, read_kw=read_kw, crs=crs, region=region,
                                   params=params)
    if faults:
        raise CheckFailed(f"{job.input}: --check found {len(faults)} fault(s): {faults[0]}")
    if result.capped:
        raise CheckFailed(f"{job.input}: " + cap_message(result))
    return rep


def cap_message(result) -> str:
    said = [w for w in result.warnings if w.startswith("--max-triangles") and "above" in w]
    return said[0] if said else "--max-triangles left the error above --max-error"


def mesh_job(job: Job, opts, *, normals, ascii_ply, run_check, read_kw, crs, region, params):
    """Everything ``run_one`` does, without raising for a failed check:
    returns (report, MeshResult, mesh-checker faults)."""
    from .pipeline import mesh, world_positions
    from .readers import read, read_region
    from .writers import vertex_normals, write_mesh

    t0 = time.perf_counter()
    field = read(job.input, **read_kw)
    options_fit(job.input, field, opts, crs)
    mask = read_region(region, field) if region else None
    t_read = time.perf_counter() - t0
    result = mesh(field, opts, region=mask, keep_levels=bool(job.emit_levels or job.report_png))
    t1 = time.perf_counter()
    try:
        pos, faces, frame = world_positions(result, crs=crs)
    except ValueError as err:
        raise InputError(f"{job.input}: {err}") from err
    nrm = vertex_normals(pos, faces) if normals else None
    gen = f"heightmesh {__version__}"
    extras = {"triangles": int(len(faces)), "max_error": result.summary["max_error"]}
    faults = []
    if run_check:
        from .check import check_arrays, check_mesh

        # topology and coverage on the whole raster; the bound where it holds (the region)
        faults = check_mesh(result.mesh, result.field,
                            max_error=opts.max_error if not result.capped else None,
                            bound_mask=result.region)
        faults += check_arrays(pos, faces)
    for out in job.outputs:
        write_mesh(out, pos, faces, normals=nrm, ascii_ply=ascii_ply, crs=frame.output_crs,
                   generator=gen, extras=extras)
    if job.emit_levels:
        from .pipeline import MeshResult

        for level, stage, gm in result.level_meshes:
            if stage != "refine":
                continue  # the contract's Γ̂_m; the final mesh is the -o output
            lp = job.emit_levels.replace("{level}", str(level))
            sub = MeshResult(field=result.field, mesh=gm, options=result.options, levels=[],
                             level_meshes=[], errors=None, summary={}, seconds={})
            lpos, lfaces, _ = world_positions(sub, crs=crs)
            write_mesh(lp, lpos, lfaces, normals=vertex_normals(lpos, lfaces) if normals else None,
                       ascii_ply=ascii_ply, crs=frame.output_crs, generator=gen)
    t_write = time.perf_counter() - t1
    seconds = {"read": t_read, "analyse": result.seconds["analyse"],
               "mesh": result.seconds["mesh"], "write": t_write,
               "total": time.perf_counter() - t0}
    job.seconds = seconds
    # the values the run used: defaults that depend on the raster filled in
    used = parameters(result.options, {k: v for k, v in params.items()
                                       if k not in asdict(result.options)})
    rep = build_report(job, result, frame, read_kw, used, seconds)
    if job.report_png:
        from .picture import render_report_png

        render_report_png(
            job.report_png, result.field, result.mesh, result.errors.error,
            worst=result.summary.get("worst"), levels=result.levels,
            level_meshes=[(f"{st} L{lv}", gm) for lv, st, gm in result.level_meshes] or None,
            title=Path(job.input).name, bound=opts.max_error)
    if job.report:
        _write_text(job.report, dumps_report(rep))
    job.result = rep
    return rep, result, faults


def _summary_line(job: Job) -> str:
    r = job.result
    outs = ", ".join(job.outputs)
    return (f"{job.input}: {r['triangles']:,} triangles, {r['vertices']:,} vertices, "
            f"max error {r['max_error']:.4g} (rms {r['rms_error']:.4g}) "
            f"in {r['seconds']['total']:.2f} s -> {outs}")


def job_parameters(opts, *, quiet, debug, normals, ascii_ply, run_check, read_kw, crs, region,
                   argv) -> dict:
    """The report's ``parameters``: every option of the command, defaults included."""
    return parameters(opts, {
        "band": read_kw.get("band"), "encoding": read_kw.get("encoding"),
        "z_scale": read_kw.get("z_scale"), "cell_size": read_kw.get("cell_size"),
        "crs": crs, "region": region, "normals": bool(normals), "ascii": bool(ascii_ply),
        "check": bool(run_check), "emit_levels": argv.get("emit_levels"),
        # the output options as given (patterns unexpanded)
        "output": list(argv["outputs"]) if argv.get("outputs") else None,
        "out_dir": argv.get("out_dir"),
        "format": list(argv["formats"]) if argv.get("formats") else None,
        "report": argv.get("report"), "report_png": argv.get("report_png"),
        "quiet": bool(quiet), "debug": bool(debug),
    })


def run_jobs(jobs, opts, *, quiet, debug, normals, ascii_ply, run_check, read_kw, crs, region,
             argv):
    params = job_parameters(opts, quiet=quiet, debug=debug, normals=normals, ascii_ply=ascii_ply,
                            run_check=run_check, read_kw=read_kw, crs=crs, region=region,
                            argv=argv)
    several = len(jobs) > 1
    show_bar = several and not quiet and sys.stderr.isatty()
    bar = click.progressbar(length=len(jobs), file=sys.stderr, label="meshing") if show_bar else None
    failed = 0
    last_code = 0
    try:
        for job in jobs:
            try:
                run_one(job, opts, normals=normals, ascii_ply=ascii_ply, run_check=run_check,
                        read_kw=read_kw, crs=crs, region=region, params=params)
                if not quiet and not several:
                    click.echo(_summary_line(job), err=True)
            except CheckFailed as err:
                job.error, job.code = str(err), 1
            except HeightmeshError as err:
                job.error, job.code = str(err), err.exit_code
            except MemoryError as err:
                job.error, job.code = f"{job.input}: out of memory ({err})", 3
            except (KeyboardInterrupt, click.exceptions.Exit):
                raise
            except Exception as err:
                if debug:
                    import traceback

                    traceback.print_exc()
                job.error = f"{job.input}: internal error: {type(err).__name__}: {err}"
                job.code = 5
            if not quiet and not several and isinstance(job.result, dict):
                # also when a check failed: what the run found besides (e.g. the domain's
                # fewest triangles); the failure itself is the error line below
                for w in job.result["warnings"]:
                    if not job.error or w not in job.error:
                        click.echo(f"heightmesh: warning: {w}", err=True)
            if job.error:
                failed += 1
                last_code = job.code
                click.echo(f"heightmesh: error: {job.error.splitlines()[0]}", err=True)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.render_finish()
    if several and not quiet:
        click.echo(_table(jobs), err=True)
    if failed == 0:
        return 0
    if not several:
        return last_code
    return 1


def _table(jobs) -> str:
    w = max([5] + [len(str(j.input)) for j in jobs])  # whole names: cut ones can collide
    lines = [f"{'input':{w}s} {'triangles':>10s} {'max error':>10s} {'seconds':>8s}  status"]
    for j in jobs:
        if j.error:
            lines.append(f"{j.input:{w}s} {'-':>10s} {'-':>10s} {'-':>8s}  failed (exit {j.code})")
        else:
            r = j.result
            lines.append(f"{j.input:{w}s} {r['triangles']:>10,d} {r['max_error']:>10.4g} "
                         f"{r['seconds']['total']:>8.2f}  ok")
    ok = sum(1 for j in jobs if not j.error)
    lines.append(f"{ok} of {len(jobs)} inputs meshed")
    return "\n".join(lines)
