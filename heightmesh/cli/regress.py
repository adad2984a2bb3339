"""``heightmesh regress``: the CI guard; mesh each DEM and compare with a baseline."""
from __future__ import annotations

import sys

import click

from .. import validate
from ..errors import CheckFailed, shown
from .options import (EXIT_HELP, build_options, checked, echo_out, input_options, mesh_options,
                      output_options, read_kw, run_options)


@click.command("regress", epilog=EXIT_HELP)
@click.argument("dems", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--baseline", required=True, type=click.Path(dir_okay=False),
              help="Baseline JSON file (written by --update).")
@click.option("--update", is_flag=True,
              help="Write the current figures to the baseline (other entries are kept).")
@click.option("--tolerance", type=float, default=0.02, show_default=True,
              callback=checked(validate.nonneg),
              help="Allowed relative growth of triangles, vertices, max and rms error.")
@input_options
@mesh_options
@output_options
@run_options
@click.pass_context
def regress_cmd(ctx, dems, baseline, update, tolerance, band, encoding, z_scale, cell_size, tile,
                crs, emit_levels, normals, ascii_ply, report, report_png, run_check, quiet, debug,
                **mesh_kw):
    """CI regression check: mesh each DEM and compare with a baseline.

    Compares triangles, vertices, max_error and rms_error per DEM and option set with the
    baseline, prints a table of changes, and exits 1 when a case grew by more than
    --tolerance (a fraction of the baseline), broke its --max-error bound, or is missing
    from the baseline. Improvements pass (run --update to record them). --crs does not
    change these figures and is not part of a case's key.

    \b
    Examples:
      heightmesh regress data/*.pgm --max-error 2 --baseline ci/baseline.json --update
      heightmesh regress data/*.pgm --max-error 2 --baseline ci/baseline.json
    """
    from ..job import Job
    from ..regression import format_table, run_regression
    from ..errors import OptionError
    from ..outputs import refuse_inputs
    from .batch import job_parameters, no_collisions, plan_outputs, refuse_job_inputs

    opts = build_options(mesh_kw)
    if report == "-" and not quiet:
        raise click.UsageError("regress prints its table on stdout: give --report a file, "
                               "or add --quiet to have the report there instead")
    region = mesh_kw.get("region")
    rkw = read_kw(band, encoding, z_scale, cell_size, tile)
    inputs = [("input", d) for d in dems] + [("--region file", region)]
    if update:  # --update rewrites the baseline (its own input, by design), no other input
        try:
            refuse_inputs([("--baseline", baseline)], inputs)
        except OptionError as err:
            raise click.UsageError(str(err)) from None
    # what each case writes besides its figures (the same options as `heightmesh mesh`)
    sub = plan_outputs(dems, report, report_png, emit_levels)
    jobs = job_kw = None
    if report or report_png or emit_levels or run_check:
        job_kw = dict(normals=normals, ascii_ply=ascii_ply, run_check=run_check,
                      params=job_parameters(opts, quiet=quiet, debug=debug, normals=normals,
                                            ascii_ply=ascii_ply, run_check=run_check,
                                            read_kw=rkw, crs=crs, region=region,
                                            argv=dict(ctx.params)))
        jobs = {dem: Job(dem, [], *sub(dem)) for dem in dems}
        for job in jobs.values():  # before any meshing
            no_collisions(job)
            refuse_job_inputs(job, inputs + [("baseline", baseline)])

    run = run_regression(dems, baseline, opts, read_kw=rkw, region=region, crs=crs,
                         tolerance=tolerance, update=update, jobs=jobs, job_kw=job_kw,
                         on_error=lambda msg: click.echo(f"heightmesh: error: {shown(msg)}",
                                                         err=True))
    if not quiet:
        lines = [format_table(run.results, tolerance)]
        if update:
            lines.append(f"baseline {shown(baseline)}: {run.written} case(s) written, "
                         f"{run.kept} other case(s) kept")
        elif run.improved:
            lines.append("some cases improved: run with --update to record them in "
                         f"{shown(baseline)}")
        echo_out("\n".join(lines))
    if run.error_code:
        sys.exit(run.error_code)
    failure = run.failure()
    if failure:
        raise CheckFailed(failure)
