"""``heightmesh tiles``: one mesh file per tile and a manifest, for rasters of any size."""
from __future__ import annotations

import sys

import inspect

import click

from ..errors import CheckFailed, interrupted
from .options import (EXIT_HELP, TILED_HELP, build_options, check_cluster, check_report_png,
                      check_tiled, cluster_options, format_list, input_options, mesh_options,
                      read_kw, run_options)


@click.command("tiles", epilog=EXIT_HELP)
@click.argument("input", type=click.Path(dir_okay=False))
@click.option("--out-dir", required=True, type=click.Path(file_okay=False),
              help="Folder for DIR/{ty}/{tx}.{ext} and DIR/manifest.json.")
@click.option("--tile-size", type=click.IntRange(min=2), default=None,
              help="Tiles of N × N cells sharing their border samples [default 1024].")
@click.option("--format", "formats", default="glb", callback=format_list, show_default=True,
              help="Comma-separated formats of every tile.")
@click.option("--resume", is_flag=True,
              help="Keep the tile files whose hash matches this run; make the rest.")
@click.option("--tileset", is_flag=True,
              help="Also write DIR/tileset.json (OGC 3D Tiles 1.1): a level-of-detail pyramid "
                   "whose leaves are the tiles, content in DIR/tileset/{k}/{ty}/{tx}.glb, "
                   "each tile's geometricError its measured error (metres), placed on the "
                   "Earth (ECEF).")
@click.option("--lod-levels", type=click.IntRange(min=1), default=None,
              help="With --tileset: levels of the pyramid, the leaves included [default: as "
                   "many as reach one root tile]; level k is meshed at --max-error × 2^k on "
                   "every 2^k-th sample.")
@click.option("--no-skirts", is_flag=True,
              help="With --tileset: no skirts (vertical strips along tile edges that hide "
                   "cracks between levels).")
@cluster_options
@input_options
@mesh_options
@click.option("--normals", is_flag=True, help="Write vertex normals (from each tile's "
              "own triangles).")
@click.option("--ascii", "ascii_ply", is_flag=True, help="ASCII PLY instead of binary.")
@click.option("--report", default=None, help="JSON report of the whole run; - for stdout.")
@click.option("--report-png", default=None, type=click.Path(dir_okay=False),
              help="The picture of the whole run, from an overview the tiles gather: "
                   "hillshade with the tile borders and the wireframe (or, when denser than "
                   "the display, the vertex density), the error map by block maximum, the "
                   "per-level chart.")
@click.option("--check", "run_check", is_flag=True,
              help="Run the full mesh checker on every tile; exit 1 on any fault.")
@run_options
@click.pass_context
def tiles_cmd(ctx, input, out_dir, tile_size, formats, resume, tileset, lod_levels, no_skirts,
              workers, scheduler, memory_limit, band, encoding, z_scale, cell_size, tile, crs,
              normals, ascii_ply, report, report_png, run_check, quiet, debug, **mesh_kw):
    """Mesh a raster of any size into one mesh file per tile, crack-free.

    Writes DIR/{ty}/{tx}.{ext} (tile row and column; every format of --format) and, last
    and atomically, DIR/manifest.json. Each tile file carries a hash of what made it;
    the old manifest is removed before the first tile is replaced, so a folder without
    one holds an unfinished run, and --resume makes only the tiles whose hash differs.
    Tiles run on a local Dask cluster (--workers) or a running one (--scheduler).

    With --tileset the same run also writes a 3D Tiles pyramid (docs/tileset.md): the
    tiles are its leaves (meshed once), each level above covers 2 × 2 tiles of the one
    below, meshed on every 2^k-th sample at --max-error × 2^k, crack-free within the
    level; DIR/tileset.json is written after every content file and before the manifest.

    \b
    Examples:
      heightmesh tiles dem.tif --max-error 1 --out-dir dem_tiles
      heightmesh tiles dem.tif --max-error 1 --out-dir t --format glb,ply --resume
      heightmesh tiles dem.tif --max-error 1 --out-dir site --tileset
      heightmesh eval dem.tif dem_tiles/manifest.json --max-error 1
    """
    from pathlib import Path

    from ..distributed import engine
    from ..report import dumps_report
    from ..tiled import failure_text, run_tiles, sweep_temporaries
    from ..tiling import DEFAULT_TILE_SIZE

    check_cluster(workers, scheduler, memory_limit)
    check_tiled(mesh_kw, what="tiles")
    check_report_png(report_png)
    for name, given in (("--report", report), ("--report-png", report_png)):
        if given is not None and given != "-" and Path(given).resolve().parent == \
                Path(out_dir).resolve() and Path(given).name == "manifest.json":
            raise click.UsageError(f"{name} cannot be the manifest")
    from ..errors import OptionError
    from ..outputs import Outputs

    # the report and the picture: one all-or-nothing unit, checked before any work
    side = Outputs()
    side.declare(report if report != "-" else None, "--report")
    side.declare(report_png, "--report-png")
    try:
        side.check(inputs=[("input", input), ("--region file", mesh_kw.get("region"))])
    except OptionError as err:
        raise click.UsageError(str(err)) from None
    for name, given in (("--lod-levels", lod_levels is not None), ("--no-skirts", no_skirts)):
        if given and not tileset:
            raise click.UsageError(f"{name} is an option of --tileset")
    if tileset and mesh_kw.get("region"):
        raise click.UsageError("--region cannot be used with --tileset: the coarse levels are "
                               "meshed and measured at every sample")
    opts = build_options(mesh_kw)
    size = tile_size or DEFAULT_TILE_SIZE
    rk = read_kw(band, encoding, z_scale, cell_size, tile)
    ts_opts = None
    if tileset:
        from ..pyramid import TilesetOptions, check_levels
        from ..readers import read_header

        if lod_levels is not None:  # before any work: the header says how many there are
            try:
                check_levels(read_header(input, **rk).shape, size, lod_levels)
            except OptionError as err:
                raise click.UsageError(str(err)) from None
        ts_opts = TilesetOptions(levels=lod_levels, skirts=not no_skirts)
    try:
        with engine(workers, scheduler, memory_limit, quiet) as eng:
            out = run_tiles(input, out_dir, size, formats, opts, read_kw=rk, crs=crs, eng=eng,
                            resume=resume, normals=normals, ascii_ply=ascii_ply,
                            run_check=run_check, quiet=quiet, tileset=ts_opts,
                            picture=report_png is not None, region=mesh_kw.get("region"))
    except BaseException as err:
        # interrupted (also inside another exception: errors.interrupted, which the
        # group's handler maps to 130 too): the cluster is closed, and what a killed
        # writer left goes as well
        if interrupted(err):
            sweep_temporaries(out_dir)
        raise
    for f in out["failed"]:
        click.echo(f"heightmesh: error: {failure_text(f)}", err=True)
        if debug and f.trace:
            click.echo(f.trace, err=True)
    results = out["results"]
    kept = sum(1 for r in results if r.get("kept"))
    if out["failed"]:
        click.echo(f"heightmesh: error: {input}: {len(out['failed'])} of "
                   f"{len(out['failed']) + len(results)} tiles failed; the others are written, "
                   f"no manifest (--resume makes only the rest)", err=True)
        sys.exit(1)
    m = out["manifest"]
    if report is not None or report_png is not None:
        from .batch import job_parameters

        rep = _report(input, out, m, ctx.params, job_parameters, quiet, debug, rk, crs)
        with side:
            if report_png is not None:
                from ..errors import shown
                from ..picture import render_overview_png

                s = out["summary"]
                side.stage(report_png, render_overview_png(
                    out["overview"], max_error=s["max_error"], rms_error=s["rms_error"],
                    worst=s.get("worst"), triangles=m["triangles"], levels=rep["levels"],
                    title=shown(Path(input).name), bound=opts.max_error,
                    inside_max=s.get("inside", {}).get("max_error")))
            if report == "-":
                side.stage_stdout(dumps_report(rep))
            elif report is not None:
                side.stage(report, dumps_report(rep).encode("utf-8"))
            side.commit()
    if not quiet:
        click.echo(f"{input}: {len(m['tiles'])} tiles ({kept} kept), {m['triangles']:,} "
                   f"triangles, max error {m['max_error']:.4g} (rms {m['rms_error']:.4g}) in "
                   f"{m['seconds']['total']:.2f} s -> {Path(out_dir) / 'manifest.json'}",
                   err=True)
        t = out.get("tileset")
        if t is not None:
            levels = ", ".join(f"level {e['level']}: {e['tiles']} ({e['triangles']:,} "
                               f"triangles, error ≤ {e['max_error']:.4g} m)"
                               for e in t["levels"])
            click.echo(f"{input}: tileset of {t['lod_levels']} levels ({t['kept']} tiles kept; "
                       f"{levels}), root geometric error {t['root_geometric_error']:.4g} m "
                       f"-> {Path(out_dir) / 'tileset.json'}", err=True)
        for w in out["prep"].warnings:
            click.echo(f"heightmesh: warning: {w}", err=True)
    if out["faults"]:
        raise CheckFailed(f"{input}: --check found {len(out['faults'])} fault(s): "
                          f"{out['faults'][0]}")


def _report(input, out, m, argv, job_parameters, quiet, debug, rk, crs) -> dict:
    """The contract's report for a whole ``tiles`` run, plus ``tiles`` (the manifest's)."""
    from .. import __version__
    from ..report import parameters
    from ..tiling import summed_levels

    prep, s = out["prep"], out["summary"]
    params = job_parameters(prep.options, quiet=quiet, debug=debug,
                            normals=argv.get("normals"), ascii_ply=argv.get("ascii_ply"),
                            run_check=argv.get("run_check"), read_kw=rk, crs=crs,
                            region=argv.get("region"), argv=argv)
    params.update(out_dir=argv.get("out_dir"), format=list(argv.get("formats") or []),
                  resume=bool(argv.get("resume")), tileset=bool(argv.get("tileset")),
                  lod_levels=argv.get("lod_levels"), no_skirts=bool(argv.get("no_skirts")))
    params = parameters(prep.options, {k: v for k, v in params.items()
                                       if k not in ("max_error",)})
    worst = s.get("worst")
    if worst is not None:
        x, y = prep.frame.xy([worst["row"]], [worst["col"]])
        worst = {"x": float(x[0]), "y": float(y[0]), "col": worst["col"], "row": worst["row"],
                 "error": worst["error"]}
    return {
        "version": __version__, "input": prep.raster_summary(),
        "output_crs": prep.frame.output_crs, "parameters": params,
        "vertices": int(sum(r.get("vertices", 0) for r in out["results"])),
        "triangles": m["triangles"], "max_error": s["max_error"], "rms_error": s["rms_error"],
        "mean_error": s["mean_error"], "worst": worst, "meshed_samples": s["meshed_samples"],
        "unmeshed_samples": s["unmeshed_samples"], "levels": summed_levels(out["results"]),
        "seconds": {"read": round(prep.seconds, 6), "analyse": 0.0,
                    "mesh": m["seconds"]["tiles"], "write": 0.0,
                    "total": m["seconds"]["total"]},
        **{k: s[k] for k in ("inside", "outside") if k in s},
        "warnings": list(prep.warnings), "tiles": m["tiles"],
        "tile_size": m["tile_size"], "tile_grid": m["tile_grid"],
        **({"tileset": m["tileset"]} if "tileset" in m else {}),
    }


tiles_cmd.help = inspect.cleandoc(tiles_cmd.help) + "\n\n" + TILED_HELP
