"""``heightmesh mesh``: one or many rasters to meshes, reports and pictures."""
from __future__ import annotations

import sys

import inspect

import click

from .options import (EXIT_HELP, TILED_HELP, build_options, check_cluster, check_tiled, cluster_options,
                      format_list, input_options, mesh_options, output_options, read_kw,
                      run_options)


@click.command("mesh", epilog=EXIT_HELP)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "outputs", multiple=True, type=click.Path(dir_okay=False),
              help="Output mesh (.glb, .gltf, .obj, .ply); repeat for several formats.")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None,
              help="Folder for outputs named from the input stems (several inputs).")
@click.option("--format", "formats", default=None, callback=format_list,
              help="With --out-dir: comma-separated formats [default glb].")
@click.option("--tile-size", type=click.IntRange(min=2), default=None,
              help="Mesh in tiles of N × N cells on Dask and weld them (crack-free; needs "
                   "--max-error; see 'Options in tiled work' in the README).")
@cluster_options
@input_options
@mesh_options
@output_options
@run_options
@click.pass_context
def mesh_cmd(ctx, inputs, outputs, out_dir, formats, tile_size, workers, scheduler, memory_limit,
             emit_levels, normals, ascii_ply, report, report_png, run_check, quiet, debug, band,
             encoding, z_scale, cell_size, tile, crs, **mesh_kw):
    """Mesh height fields with the wavelet-guided hierarchical method.

    \b
    Examples:
      heightmesh mesh crater.pgm --max-error 2 -o crater.glb --report crater.json
      heightmesh mesh dem.tif --target-error 2 --delta-d 4 -o dem.ply
      heightmesh mesh *.tif --out-dir meshes --format glb,obj --max-error 1
      heightmesh mesh 12_3641_1613.png --encoding terrain-rgb --tile 12/3641/1613 -o t.glb
      heightmesh mesh big.tif --max-error 1 --tile-size 1024 --workers 2 -o big.glb

    Outputs are all-or-nothing: every file of an input is written to a temporary
    file first and renamed into place at the end, or none is changed.

    Several inputs run one per task on a local Dask cluster (one worker per usable core,
    at most one per input; --workers 1 runs them one after another in this process) or on
    a running one (--scheduler); --tile-size meshes each input in tiles on the cluster.
    """
    from contextlib import nullcontext

    from ..distributed import engine, usable_cores
    from .batch import plan_jobs, run_jobs

    check_cluster(workers, scheduler, memory_limit)
    if tile_size is not None:
        check_tiled(dict(mesh_kw, emit_levels=emit_levels, report_png=report_png))
    jobs = plan_jobs(inputs, outputs, out_dir, formats, report, report_png, emit_levels,
                     region=mesh_kw.get("region"))
    opts = build_options(mesh_kw)
    # tiles always run on a cluster; a batch too when it can run inputs side by side (a
    # running cluster, or more than one worker: by default one per usable core, at most
    # one per input); a batch on one worker runs here, one input after another
    cluster = tile_size is not None
    if len(jobs) > 1 and tile_size is None:
        if workers is None and scheduler is None:
            workers = min(len(jobs), usable_cores())
        cluster = scheduler is not None or workers > 1
    with (engine(workers, scheduler, memory_limit, quiet) if cluster else nullcontext()) as eng:
        mesher = None
        if tile_size is not None:
            from ..tiled import TiledMesher

            mesher = TiledMesher(eng, tile_size, quiet)
        code = run_jobs(
            jobs, opts, quiet=quiet, debug=debug, normals=normals, ascii_ply=ascii_ply,
            run_check=run_check, read_kw=read_kw(band, encoding, z_scale, cell_size, tile),
            crs=crs, region=mesh_kw.get("region"), argv=dict(ctx.params), engine=eng,
            mesher=mesher,
        )
    sys.exit(code)


mesh_cmd.help = inspect.cleandoc(mesh_cmd.help) + "\n\n" + TILED_HELP
