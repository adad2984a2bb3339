"""``heightmesh eval``: measure any OBJ/PLY/GLB/glTF mesh against its DEM."""
from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import CheckFailed, shown
from .options import (EXIT_HELP, check_report_png, echo_out, input_options, max_error_option,
                      read_kw, run_options)


def _fmt(v) -> str:
    return "n/a" if v is None else f"{float(v):.6g}"


def _worst_text(worst, pixel: bool) -> str:
    if not worst:
        return "no sample meshed"
    where = f"sample (row {worst['row']}, col {worst['col']})"
    if not pixel:
        where += f" at x={worst['x']:.10g}, y={worst['y']:.10g}"
    return where


@click.command("eval", epilog=EXIT_HELP)
@click.argument("dem", type=click.Path(dir_okay=False))
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("--pixel-coords", is_flag=True,
              help="The mesh is in pixel units: x = col, y = rows − 1 − row (pydelatin's "
                   "convention), z = height.")
@max_error_option("A gate: exit 1 when the measured max error exceeds E.")
@click.option("--json", "as_json", is_flag=True, help="Print the measurement as JSON.")
@click.option("--report-png", default=None, type=click.Path(dir_okay=False),
              help="Write the picture (hillshade + wireframe, error map).")
@input_options
@run_options
def eval_cmd(dem, mesh, pixel_coords, max_error, as_json, report_png, band, encoding, z_scale,
             cell_size, tile, crs, quiet, debug):
    """Measure any OBJ/PLY/GLB mesh against DEM at every meshable sample.

    MESH may also be the manifest.json of `heightmesh tiles`: every tile is measured
    against its window of DEM (one window at a time), and the verdict is the whole's.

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
    from ..errors import OptionError
    from ..outputs import Outputs

    check_report_png(report_png)
    if mesh.lower().endswith(".json"):
        return _eval_manifest(dem, mesh, pixel_coords, max_error, as_json, report_png,
                              read_kw(band, encoding, z_scale, cell_size, tile), crs, quiet)
    outs = Outputs()
    outs.declare(report_png, "--report-png")
    try:
        outs.check(inputs=[("DEM", dem), ("mesh", mesh)])  # before any reading
    except OptionError as err:
        raise click.UsageError(str(err)) from None
    with outs:
        _eval(outs, dem, mesh, pixel_coords, max_error, as_json, report_png,
              read_kw(band, encoding, z_scale, cell_size, tile), crs, quiet)


def _eval(outs, dem, mesh, pixel_coords, max_error, as_json, report_png, rkw, crs, quiet):
    from ..measure import crs_mismatch, eval_summary, load_mesh, measure
    from ..readers import read

    field = read(dem, **rkw)
    loaded = load_mesh(mesh)
    m = measure(field, loaded, crs=crs, pixel_coords=pixel_coords,
                error_map=report_png is not None)
    out = eval_summary(m, field, loaded, dem=dem, max_error=max_error)
    out["warnings"] = list(field.warnings)
    mismatch = crs_mismatch(m, loaded)
    if mismatch:
        out["warnings"].append(mismatch)
    partial = out["coverage"] is not None and out["coverage"] < 1.0
    if partial:
        out["warnings"].append(f"{shown(mesh)} covers {out['coverage'] * 100:.4g}% of the "
                               f"meshable samples of {shown(dem)}; the errors are over the "
                               "covered ones")

    if report_png:
        from ..picture import render_png

        w = m.summary.get("worst")
        outs.stage(report_png, render_png(
            field, m.plot_mesh, m.error, worst=w, levels=None,
            title=f"{shown(Path(mesh).name)} vs {shown(Path(dem).name)}", bound=max_error))
    outs.commit()

    if as_json:
        echo_out(json.dumps(out, sort_keys=True, allow_nan=False, indent=2))
    elif not quiet:
        how = ("vertices on samples: exact evaluation" if out["vertices_on_samples"]
               else "vertices off the samples: mesh interpolated at every sample")
        lines = [
            f"{shown(mesh)} against {shown(dem)}: {out['triangles']:,} triangles, "
            f"{out['vertices']:,} vertices ({how})",
            f"  max error {_fmt(out['max_error'])} at {_worst_text(out['worst'], pixel_coords)}",
            f"  rms error {_fmt(out['rms_error'])}, mean error {_fmt(out['mean_error'])}"
            f" over {out['meshed_samples']:,} samples",
            f"  coverage {out['coverage'] * 100:.4g}% of the meshable samples; "
            f"{out['unmeshed_samples']:,} valid samples unmeshed; "
            f"{out['nodata_covered']:,} nodata samples covered",
            f"  degenerate triangles {out['degenerate_triangles']}, downward triangles "
            f"{out['downward_triangles']}, non-manifold edges {out['nonmanifold_edges']}, "
            f"duplicate vertices {out['duplicate_vertices']}, unreferenced vertices "
            f"{out['unreferenced_vertices']}"]
        if report_png:
            lines.append(f"  picture: {shown(report_png)}")
        echo_out("\n".join(lines))
    if not quiet:
        for wmsg in out["warnings"]:
            click.echo(f"heightmesh: warning: {shown(wmsg)}", err=True)

    if max_error is not None and partial:
        # a sample with no mesh above it has no error to hold to the bound: the gate fails
        raise CheckFailed(f"{shown(mesh)}: covers {out['coverage'] * 100:.4g}% of the meshable "
                          f"samples of {shown(dem)}, so --max-error {max_error:g} cannot hold at "
                          "every sample")
    if max_error is not None and not out["bound_held"]:
        raise CheckFailed(f"{shown(mesh)}: max error {out['max_error']:.10g} at "
                          f"{_worst_text(out['worst'], pixel_coords)} exceeds --max-error "
                          f"{max_error:g}")


def _eval_manifest(dem, manifest, pixel_coords, max_error, as_json, report_png, rk, crs, quiet):
    """``eval DEM DIR/manifest.json``: the whole ``tiles`` output, window by window."""
    from ..tiled import eval_manifest

    if pixel_coords:
        raise click.UsageError("--pixel-coords does not apply to a tiles manifest")
    if report_png:
        raise click.UsageError("--report-png does not apply to a tiles manifest")
    out = eval_manifest(dem, manifest, read_kw=rk, crs=crs, max_error=max_error)
    partial = out["coverage"] is not None and out["coverage"] < 1.0
    if as_json:
        click.echo(json.dumps(out, sort_keys=True, allow_nan=False, indent=2))
    elif not quiet:
        click.echo(f"{shown(manifest)} against {shown(dem)}: {len(out['tiles'])} tiles, "
                   f"{out['triangles']:,} triangles, {out['vertices']:,} vertices "
                   f"({out['evaluation']} evaluation)")
        click.echo(f"  max error {_fmt(out['max_error'])} at {_worst_text(out['worst'], False)}")
        click.echo(f"  rms error {_fmt(out['rms_error'])}, mean error {_fmt(out['mean_error'])}"
                   f" over {out['meshed_samples']:,} samples")
        click.echo(f"  coverage {out['coverage'] * 100:.4g}% of the meshable samples; "
                   f"{out['unmeshed_samples']:,} valid samples unmeshed; "
                   f"{out['nodata_covered']:,} nodata samples covered")
        worst = max(out["tiles"], key=lambda t: t["max_error"] or 0.0)
        click.echo(f"  worst tile {worst['tile'][0]}/{worst['tile'][1]} ({shown(str(worst['file']))}): "
                   f"max error {_fmt(worst['max_error'])}")
        click.echo(f"  degenerate triangles {out['degenerate_triangles']}, downward triangles "
                   f"{out['downward_triangles']}, non-manifold edges {out['nonmanifold_edges']}, "
                   f"duplicate vertices {out['duplicate_vertices']}, unreferenced vertices "
                   f"{out['unreferenced_vertices']}")
    if max_error is not None and partial:
        raise CheckFailed(f"{shown(manifest)}: covers {out['coverage'] * 100:.4g}% of the meshable "
                          f"samples of {shown(dem)}, so --max-error {max_error:g} cannot hold at every "
                          "sample")
    if max_error is not None and not out["bound_held"]:
        raise CheckFailed(f"{shown(manifest)}: max error {out['max_error']:.10g} at "
                          f"{_worst_text(out['worst'], False)} exceeds --max-error {max_error:g}")
