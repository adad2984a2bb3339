"""One or many inputs through ``heightmesh mesh``: plan the jobs, run them, print.

A batch keeps going when one input fails (its error is printed, the others are
written) and exits 1 at the end; a single input keeps its own exit code (3 for
a bad input, 4 for an unwritable output) so scripts can tell them apart.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import click

from ..errors import CheckFailed, HeightmeshError, OutputError, interrupted, shown
from ..job import Job, run_job_checked


def _needs_stem(value, name, several):
    if value and several and value != "-" and "{stem}" not in value:
        raise click.UsageError(f"{name} needs a {{stem}} placeholder with several inputs")
    if value == "-" and several and name == "--report":
        raise click.UsageError("--report - (stdout) takes one input")


def plan_outputs(inputs, report, report_png, emit_levels):
    """Check the side outputs' patterns; returns input -> (report, report_png, emit_levels)."""
    from ..writers import format_for_path
    from .options import check_report_png

    several = len(inputs) > 1
    check_report_png(report_png)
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
        _unique_stems(inputs, " (their {stem} files would collide)", same_ok=True)

    def sub(inp):
        stem = Path(inp).stem
        return tuple(v.replace("{stem}", stem) if v else v for v in (report, report_png, emit_levels))
    return sub


def _unique_stems(inputs, why="", same_ok=False) -> None:
    stems: dict[str, str] = {}
    for inp in inputs:
        stem = Path(inp).stem
        if stem in stems and not (same_ok and stems[stem] == inp):
            raise click.UsageError(f"two inputs with the same stem {shown(stem)!r}: "
                                   f"{shown(stems[stem])} and {shown(inp)}{why}")
        stems[stem] = inp


def plan_jobs(inputs, outputs, out_dir, formats, report, report_png, emit_levels,
              region=None):
    several = len(inputs) > 1
    if outputs and out_dir:
        raise click.UsageError("use either -o or --out-dir, not both")
    if not outputs and not out_dir:
        raise click.UsageError("no output: give -o OUT (one input) or --out-dir DIR")
    if outputs and several:
        raise click.UsageError("-o takes one input; several inputs need --out-dir")
    if formats and not out_dir:
        raise click.UsageError("--format goes with --out-dir (with -o the suffix decides)")
    from ..writers import format_for_path

    for o in outputs:
        try:
            format_for_path(o)
        except ValueError as err:
            raise click.BadParameter(str(err), param_hint="-o")
    sub = plan_outputs(inputs, report, report_png, emit_levels)
    _unique_stems(inputs)
    jobs = []
    for inp in inputs:
        if out_dir:
            outs = [str(Path(out_dir) / f"{Path(inp).stem}.{f}") for f in (formats or ["glb"])]
        else:
            outs = list(outputs)
        job = Job(inp, outs, *sub(inp))
        no_collisions(job)
        jobs.append(job)
    # an output naming any input of the command (or the region) is refused before any work
    every_input = [("input", i) for i in inputs] + [("--region file", region)]
    for job in jobs:
        refuse_job_inputs(job, every_input)
    if out_dir:
        try:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{shown(out_dir)}: cannot create the output folder "
                              f"({err.strerror})")
    return jobs


def refuse_job_inputs(job: Job, inputs) -> None:
    """Usage error (exit 2) when an output of ``job`` names one of ``inputs``."""
    from ..errors import OptionError
    from ..outputs import refuse_inputs

    try:
        refuse_inputs([("-o", o) for o in job.outputs] + [("--report", job.report),
                                                           ("--report-png", job.report_png)],
                      inputs, [("--emit-levels", job.emit_levels)])
    except OptionError as err:
        raise click.UsageError(str(err)) from None


def no_collisions(job: Job) -> None:
    """Two outputs of one run on the same file would overwrite each other silently.

    Paths are compared as absolute paths, case-folded too (a case-insensitive file
    system would merge them); a level-mesh pattern collides with any output it could
    produce for some level number.
    """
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
            raise click.UsageError(f"{seen[k]} and {opt} name the same file {shown(path)}")
        seen[k] = opt
    if job.emit_levels:
        head, _, tail = key(job.emit_levels).partition("{level}")
        level_file = re.compile(re.escape(head) + r"\d+" + re.escape(tail.replace("{level}", "")))
        for k, opt in seen.items():
            if level_file.fullmatch(k):
                raise click.UsageError(f"--emit-levels {shown(job.emit_levels)} can write the "
                                       f"file {opt} names")


def job_parameters(opts, *, quiet, debug, normals, ascii_ply, run_check, read_kw, crs, region,
                   argv) -> dict:
    """The report's ``parameters``: every option of the command, defaults included."""
    from ..report import parameters

    return parameters(opts, {
        "band": read_kw.get("band"), "encoding": read_kw.get("encoding"),
        "z_scale": read_kw.get("z_scale"),
        "cell_size": 1.0 if read_kw.get("cell_size") is None else read_kw["cell_size"],
        "tile": "/".join(map(str, read_kw["tile"])) if read_kw.get("tile") else None,
        "crs": crs, "region": region, "normals": bool(normals), "ascii": bool(ascii_ply),
        "check": bool(run_check), "emit_levels": argv.get("emit_levels"),
        # the output options as given (patterns unexpanded)
        "output": list(argv["outputs"]) if argv.get("outputs") else None,
        "out_dir": argv.get("out_dir"),
        "format": list(argv["formats"]) if argv.get("formats") else None,
        "report": argv.get("report"), "report_png": argv.get("report_png"),
        "quiet": bool(quiet), "debug": bool(debug),
        # where the work ran (mesh only; the mesh does not depend on them)
        "tile_size": argv.get("tile_size"), "workers": argv.get("workers"),
        "scheduler": argv.get("scheduler"), "memory_limit": argv.get("memory_limit"),
    })


def _summary_line(job: Job) -> str:
    r = job.result
    outs = ", ".join(shown(o) for o in job.outputs)
    return (f"{shown(job.input)}: {r['triangles']:,} triangles, {r['vertices']:,} vertices, "
            f"max error {r['max_error']:.4g} (rms {r['rms_error']:.4g}) "
            f"in {r['seconds']['total']:.2f} s -> {outs}")


def run_one(job: Job, opts, kw: dict, debug: bool, mesher=None) -> Job:
    """One job, its failure recorded on it (``job.error``, ``job.code``) rather than raised."""
    try:
        run_job_checked(job, opts, mesher=mesher, **kw)
    except CheckFailed as err:
        job.error, job.code = str(err), 1
    except HeightmeshError as err:
        job.error, job.code = str(err), err.exit_code
    except MemoryError as err:
        from ..readers import out_of_memory

        job.error, job.code = str(out_of_memory(job.input, err)), 3
    except (KeyboardInterrupt, click.exceptions.Exit):
        raise
    except Exception as err:
        if interrupted(err):
            raise KeyboardInterrupt from err
        if debug:
            import traceback

            traceback.print_exc()
        job.error = f"{shown(job.input)}: internal error: {type(err).__name__}: {err}"
        job.code = 5
    return job


def _batch_task(args) -> Job:
    """One input of a batch on a Dask worker: meshed, written and reported there."""
    job, opts, kw, debug = args
    return run_one(job, opts, kw, debug)


def run_jobs(jobs, opts, *, quiet, debug, normals, ascii_ply, run_check, read_kw, crs, region,
             argv, engine=None, mesher=None) -> int:
    """Run every job; returns the exit code. With an ``engine`` and several inputs, one
    input per task on its workers (``mesher`` None); a ``mesher`` (tiles) runs the inputs
    one after another here, each spread over the engine by the mesher."""
    params = job_parameters(opts, quiet=quiet, debug=debug, normals=normals, ascii_ply=ascii_ply,
                            run_check=run_check, read_kw=read_kw, crs=crs, region=region,
                            argv=argv)
    kw = dict(normals=normals, ascii_ply=ascii_ply, run_check=run_check, read_kw=read_kw,
              crs=crs, region=region, params=params)
    several = len(jobs) > 1
    show_bar = several and not quiet and sys.stderr.isatty()
    bar = click.progressbar(length=len(jobs), file=sys.stderr, label="meshing") if show_bar else None
    failed = 0
    last_code = 0

    def done(job):
        nonlocal failed, last_code
        if not quiet and not several and not job.error:
            click.echo(_summary_line(job), err=True)
        if not quiet and not several and isinstance(job.result, dict):
            # also when a check failed: what the run found besides (e.g. the domain's
            # fewest triangles); the failure itself is the error line below
            for w in job.result["warnings"]:
                if not job.error or w not in job.error:
                    click.echo(f"heightmesh: warning: {shown(w)}", err=True)
        if job.error:
            failed += 1
            last_code = job.code
            click.echo(f"heightmesh: error: {shown(job.error)}", err=True)
        if bar is not None:
            bar.update(1)

    try:
        if engine is not None and several and mesher is None:
            from ..distributed import Failed

            items = [(job, opts, kw, debug) for job in jobs]
            for i, res in engine.stream(_batch_task, items, [j.input for j in jobs]):
                if isinstance(res, Failed):
                    jobs[i].error = f"{shown(jobs[i].input)}: {res.error}"
                    jobs[i].code = res.code
                else:
                    jobs[i] = res
                done(jobs[i])
        else:
            for job in jobs:
                done(run_one(job, opts, kw, debug, mesher))
    finally:
        if bar is not None:
            bar.render_finish()
    if several and not quiet:
        click.echo(_table(jobs), err=True)
    if failed == 0:
        return 0
    return last_code if not several else 1


def _table(jobs) -> str:
    w = max([5] + [len(shown(j.input)) for j in jobs])  # whole names: cut ones can collide
    lines = [f"{'input':{w}s} {'triangles':>10s} {'max error':>10s} {'seconds':>8s}  status"]
    for j in jobs:
        name = shown(j.input)
        if j.error:
            lines.append(f"{name:{w}s} {'-':>10s} {'-':>10s} {'-':>8s}  failed (exit {j.code})")
        else:
            r = j.result
            lines.append(f"{name:{w}s} {r['triangles']:>10,d} {r['max_error']:>10.4g} "
                         f"{r['seconds']['total']:>8.2f}  ok")
    ok = sum(1 for j in jobs if not j.error)
    lines.append(f"{ok} of {len(jobs)} inputs meshed")
    return "\n".join(lines)
