"""The audit commands, ``heightmesh eval`` and ``heightmesh regress``: click over
:mod:`heightmesh.audit`.

cli.py imports this module at the end of its own body (``_register_audit``), so the
shared option decorators are already defined when the import below runs.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from .cli import (EXIT_HELP, build_options, input_options, mesh_options, output_options, read_input,
                  run_options)
from .errors import CheckFailed, HeightmeshError, InputError


def _fmt(v) -> str:
    return "n/a" if v is None else f"{float(v):.6g}"


def _worst_text(worst, pixel: bool) -> str:
    if not worst:
        return "no sample meshed"
    where = f"sample (row {worst['row']}, col {worst['col']})"
    if not pixel:
        where += f" at x={worst['x']:.10g}, y={worst['y']:.10g}"
    return where


# ---------------------------------------------------------------------------
# eval


@click.command("eval", epilog=EXIT_HELP)
@click.argument("dem", type=click.Path(dir_okay=False))
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("--pixel-coords", is_flag=True,
              help="The mesh is in pixel units: x = col, y = rows − 1 − row (pydelatin's "
                   "convention), z = height.")
@click.option("--max-error", type=float, default=None,
              help="A gate: exit 1 when the measured max error exceeds E.")
@click.option("--json", "as_json", is_flag=True, help="Print the measurement as JSON.")
@click.option("--report-png", default=None, type=click.Path(dir_okay=False),
              help="Write the picture (hillshade + wireframe, error map).")
@input_options
@run_options
def eval_cmd(dem, mesh, pixel_coords, max_error, as_json, report_png, band, encoding, z_scale,
             cell_size, crs, quiet, debug):
    """Measure any OBJ/PLY/GLB mesh against DEM at every meshable sample.

    Vertices are mapped back to the DEM's grid through the inverse of the output frame
    (the one `heightmesh mesh` would use; --crs as there), or read as pixel units with
    --pixel-coords. A mesh whose vertices are all samples with their heights is measured
    with the exact evaluator of `heightmesh mesh`; any other mesh is interpolated
    linearly at every sample (the output says "interpolated").

    \b
    Examples:
      heightmesh eval dem.tif dem.glb --max-error 1
      heightmesh eval crater.pgm delatin.obj --pixel-coords --json
    """
    from .audit import eval_summary, load_mesh, measure

    if max_error is not None and not (math.isfinite(max_error) and max_error >= 0):
        raise click.BadParameter(f"must be a finite number >= 0, got {max_error}",
                                 param_hint="--max-error")
    if report_png == "-":
        raise click.UsageError("--report-png needs a file name (a PNG does not go to stdout)")
    field = read_input(dem, band, encoding, z_scale, cell_size)
    loaded = load_mesh(mesh)
    m = measure(field, loaded, crs=crs, pixel_coords=pixel_coords,
                error_map=report_png is not None)
    out = eval_summary(m, field, loaded, dem=dem, max_error=max_error)
    out["warnings"] = list(field.warnings)
    partial = out["coverage"] is not None and out["coverage"] < 1.0
    if partial:
        out["warnings"].append(f"{mesh} covers {out['coverage'] * 100:.4g}% of the meshable "
                               f"samples of {dem}; the errors are over the covered ones")

    if report_png:
        from .picture import render_report_png

        w = m.summary.get("worst")
        render_report_png(report_png, field, m.plot_mesh, m.error, worst=w, levels=None,
                          title=f"{Path(mesh).name} vs {Path(dem).name}", bound=max_error)

    if as_json:
        click.echo(json.dumps(out, sort_keys=True, allow_nan=False, indent=2))
    elif not quiet:
        how = ("vertices on samples: exact evaluation" if out["vertices_on_samples"]
               else "vertices off the samples: mesh interpolated at every sample")
        click.echo(f"{mesh} against {dem}: {out['triangles']:,} triangles, "
                   f"{out['vertices']:,} vertices ({how})")
        click.echo(f"  max error {_fmt(out['max_error'])} at "
                   f"{_worst_text(out['worst'], pixel_coords)}")
        click.echo(f"  rms error {_fmt(out['rms_error'])}, mean error {_fmt(out['mean_error'])}"
                   f" over {out['meshed_samples']:,} samples")
        click.echo(f"  coverage {out['coverage'] * 100:.4g}% of the meshable samples; "
                   f"{out['unmeshed_samples']:,} valid samples unmeshed; "
                   f"{out['nodata_covered']:,} nodata samples covered")
        click.echo(f"  degenerate triangles {out['degenerate_triangles']}, downward triangles "
                   f"{out['downward_triangles']}, non-manifold edges {out['nonmanifold_edges']}, "
                   f"duplicate vertices {out['duplicate_vertices']}, unreferenced vertices "
                   f"{out['unreferenced_vertices']}")
        if report_png:
            click.echo(f"  picture: {report_png}")
    if not quiet:
        for wmsg in out["warnings"]:
            click.echo(f"heightmesh: warning: {wmsg}", err=True)

    if max_error is not None and partial:
        # a sample with no mesh above it has no error to hold to the bound: the gate fails
        raise CheckFailed(f"{mesh}: covers {out['coverage'] * 100:.4g}% of the meshable samples "
                          f"of {dem}, so --max-error {max_error:g} cannot hold at every sample")
    if max_error is not None and not out["bound_held"]:
        raise CheckFailed(f"{mesh}: max error {out['max_error']:.10g} at "
                          f"{_worst_text(out['worst'], pixel_coords)} exceeds --max-error "
                          f"{max_error:g}")


# ---------------------------------------------------------------------------
# regress


@click.command("regress", epilog=EXIT_HELP)
@click.argument("dems", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--baseline", required=True, type=click.Path(dir_okay=False),
              help="Baseline JSON file (written by --update).")
@click.option("--update", is_flag=True,
              help="Write the current figures to the baseline (other entries are kept).")
@click.option("--tolerance", type=click.FloatRange(min=0), default=0.02, show_default=True,
              help="Allowed relative growth of triangles, vertices, max and rms error.")
@input_options
@mesh_options
@output_options
@run_options
@click.pass_context
def regress_cmd(ctx, dems, baseline, update, tolerance, band, encoding, z_scale, cell_size, crs,
                emit_levels, normals, ascii_ply, report, report_png, run_check, quiet, debug,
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
    from .audit import (case_key, case_parameters, compare, format_table, load_baseline,
                        run_case, write_baseline)
    from .batch import Job, _no_collisions, job_parameters, plan_outputs

    opts = build_options(mesh_kw)
    try:
        opts.validate()
    except ValueError as err:
        raise click.UsageError(str(err))
    if report == "-" and not quiet:
        raise click.UsageError("regress prints its table on stdout: give --report a file, "
                               "or add --quiet to have the report there instead")
    region = mesh_kw.get("region")
    read_kw = dict(band=band, encoding=encoding, z_scale=z_scale, cell_size=cell_size)
    # what each case writes besides its figures (the same options as `heightmesh mesh`)
    sub = plan_outputs(dems, report, report_png, emit_levels)
    job_kw = None
    if report or report_png or emit_levels or run_check:
        argv = dict(ctx.params)
        job_kw = dict(normals=normals, ascii_ply=ascii_ply, run_check=run_check, crs=crs,
                      params=job_parameters(opts, quiet=quiet, debug=debug, normals=normals,
                                            ascii_ply=ascii_ply, run_check=run_check,
                                            read_kw=read_kw, crs=crs, region=region,
                                            argv=argv))
    if job_kw is not None:
        for dem in dems:  # before any meshing
            _no_collisions(Job(dem, [], *sub(dem)))
    base = load_baseline(baseline, missing_ok=update)  # malformed → exit 3 before meshing
    params = case_parameters(opts, read_kw, region)

    results = []
    faulty: list[str] = []
    fresh: dict[str, dict] = {}
    error_code = 0
    seen = set()
    for dem in dems:
        key = case_key(dem, params)
        if key in seen:
            continue
        seen.add(key)
        job = Job(dem, [], *sub(dem)) if job_kw is not None else None
        try:
            run = run_case(dem, opts, read_kw, region, job=job, job_kw=job_kw, crs=crs)
        except HeightmeshError as err:
            msg = str(err).splitlines()[0] if str(err) else type(err).__name__
            results.append(compare(key, dem, None, base.get(key), tolerance, error=msg))
            click.echo(f"heightmesh: error: {msg}", err=True)
            error_code = max(error_code, err.exit_code)
            continue
        except ValueError as err:  # e.g. the region does not fit the raster
            msg = f"{dem}: {' '.join(str(err).split())}"
            results.append(compare(key, dem, None, base.get(key), tolerance, error=msg))
            click.echo(f"heightmesh: error: {msg}", err=True)
            error_code = max(error_code, 3)
            continue
        fresh[key] = run["entry"]
        results.append(compare(key, dem, run["entry"], base.get(key), tolerance,
                               bound_broken=run["bound_broken"], update=update))
        if run["faults"]:
            faulty.append(f"{dem}: --check found {len(run['faults'])} fault(s): {run['faults'][0]}")
            click.echo(f"heightmesh: error: {faulty[-1]}", err=True)

    if not quiet:
        click.echo(format_table(results, tolerance))
    if update:
        merged = dict(base)
        merged.update(fresh)
        write_baseline(baseline, merged)
        if not quiet:
            click.echo(f"baseline {baseline}: {len(fresh)} case(s) written, "
                       f"{len(merged) - len(fresh)} other case(s) kept")
    elif any(r.status == "improved" for r in results) and not quiet:
        click.echo(f"some cases improved: run with --update to record them in {baseline}")

    # with --update only an absolute check (the --max-error bound) can fail
    failed = [r for r in results if r.failed and (not update or r.status == "bound")]
    if error_code:
        sys.exit(error_code)
    if faulty:
        raise CheckFailed(f"regress: {faulty[0]}"
                          + (f" (and {len(faulty) - 1} more)" if len(faulty) > 1 else ""))
    if failed:
        def why(r):
            if r.status == "missing":
                return "not in the baseline"
            if r.status == "bound":
                return "broke its --max-error bound"
            worse = [f"{row['metric']} {row['change'] * 100:+.2f}%" for row in r.rows
                     if row["status"] == "worse" and row["change"] is not None
                     and math.isfinite(row["change"])]
            worse += [f"{row['metric']} grew from 0" for row in r.rows
                      if row["status"] == "worse" and row["change"] is not None
                      and not math.isfinite(row["change"])]
            return ", ".join(worse)
        first = failed[0]
        more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
        raise CheckFailed(f"regress: {len(failed)} of {len(results)} case(s) failed: "
                          f"{first.dem}: {why(first)}{more}")


def _ensure_registered() -> None:
    """Imported before cli.py, this module's commands were not defined yet when cli.py's
    _register_audit() ran; add them now (a no-op in the usual order)."""
    from .cli import main

    if "eval" not in main.commands:
        main.add_command(eval_cmd, "eval")
    if "regress" not in main.commands:
        main.add_command(regress_cmd, "regress")


_ensure_registered()
