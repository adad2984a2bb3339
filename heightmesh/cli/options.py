"""What the commands share: the exit-code table, every shared click option, and the
callbacks that check option values (through :mod:`heightmesh.validate`, the one place
values are judged)."""
from __future__ import annotations

import click

from .. import validate
from ..errors import OptionError, shown

EXIT_HELP = """\b
Exit codes:
  0    success
  1    a requested check failed (eval --max-error, regress, --check,
       --max-triangles short of --max-error, some inputs of a batch failed)
  2    usage error (unknown option, bad option value)
  3    an input cannot be read or is not a valid height field
  4    an output cannot be written
  5    internal error (a bug; --debug shows the traceback)
  130  interrupted (Ctrl-C or SIGTERM); nothing partial is left behind
"""


def checked(check, *args):
    """A click callback running ``check(name, value, *args)`` from :mod:`heightmesh.validate`."""

    def callback(ctx, param, value):
        try:
            return check(param.opts[0].lstrip("-"), value, *args)
        except OptionError as err:
            raise click.BadParameter(str(err)) from None

    return callback


def echo_out(text: str = "") -> None:
    """A line to stdout; a failed write (``/dev/full``) is exit 4, not a crash."""
    from ..outputs import write_stdout

    write_stdout(text + "\n")


def _crs_opt(ctx, param, value):
    if value is None:
        return None
    try:
        from pyproj import CRS

        text = value.strip()
        if text.isdigit():
            text = f"EPSG:{text}"
        crs = CRS.from_user_input(text)
    except Exception as err:
        raise click.BadParameter(f"not a CRS (EPSG code or WKT): {shown(value)!r} "
                                 f"({shown(str(err))})")
    horizontal = crs.sub_crs_list[0] if crs.is_compound and crs.sub_crs_list else crs
    if not horizontal.is_projected:
        raise click.BadParameter(f"{value!r} is not a projected CRS; meshes are written in "
                                 "metres (e.g. a UTM zone such as EPSG:32633)")
    return crs.to_wkt()


def _wavelet_opt(ctx, param, value):
    if value is None:
        return None
    import pywt

    if value not in pywt.wavelist(kind="discrete"):
        raise click.BadParameter(
            f"{value!r} is not a discrete PyWavelets wavelet; biorthogonal spline "
            f"wavelets are {', '.join(pywt.wavelist('bior'))}")
    return value


def format_list(ctx, param, value):
    """``--format glb,ply``: names from the writers' format table."""
    if value is None:
        return None
    from ..writers import FORMATS

    fmts = [v.strip().lower() for v in value.split(",") if v.strip()]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise click.BadParameter(f"unknown format {', '.join(bad) or value!r}; "
                                 f"choose from {', '.join(FORMATS)}")
    return fmts


def _apply(f, opts):
    for o in reversed(opts):
        f = o(f)
    return f


def input_options(f):
    """How a raster is read (info, mesh, eval, regress)."""
    return _apply(f, [
        click.option("--band", type=click.IntRange(min=1), default=None,
                     help="Raster band (default 1; a multi-band GeoTIFF without it warns)."),
        click.option("--encoding", type=click.Choice(["terrain-rgb", "terrarium"]), default=None,
                     help="Decode an RGB(A) PNG: Terrain-RGB or Terrarium heights."),
        click.option("--z-scale", type=float, default=1.0, show_default=True,
                     callback=checked(validate.finite),
                     help="Multiply heights by S (errors and bounds are then in scaled units)."),
        click.option("--cell-size", type=float, default=None,
                     callback=checked(validate.positive),
                     help="Horizontal spacing for rasters without georeferencing (PGM, PNG) "
                          "[default: 1]."),
        click.option("--tile", default=None, metavar="Z/X/Y", callback=checked(validate.tile),
                     help="The Web Mercator XYZ tile an ungeoreferenced raster is (a "
                          "Terrain-RGB or Terrarium PNG): EPSG:3857 bounds of the tile; the "
                          "output frame is then the UTM zone of its centre unless --crs."),
        click.option("--crs", "crs", default=None, callback=_crs_opt,
                     help="Output frame (EPSG code or WKT); default: the raster's CRS, or the "
                          "UTM zone of its centre for a geographic CRS."),
    ])


def max_error_option(help_text: str):
    return click.option("--max-error", type=float, default=None,
                        callback=checked(validate.nonneg), help=help_text)


def mesh_options(f):
    """What shapes the mesh (mesh, regress)."""
    return _apply(f, [
        max_error_option("Guaranteed maximum vertical error at every meshed sample "
                         "(refinement goes on past the finest level until it holds)."),
        click.option("--target-error", type=float, default=None,
                     callback=checked(validate.nonneg),
                     help="The paper's criterion: stop at the first level that meets E "
                          "(no guarantee)."),
        click.option("--max-triangles", type=click.IntRange(min=2), default=None,
                     help="A cap on the written mesh: vertices are taken out, the least "
                          "harmful first, until it fits; exit 1 if that leaves the error above "
                          "--max-error."),
        click.option("--delta-d", type=float, default=None, callback=checked(validate.nonneg),
                     help="δd: detail threshold in height units, compared with √e "
                          "(default 16 × E with --max-error E, 0.5 % of the height range with "
                          "--target-error, else 2 % of the robust height range, as `heightmesh info` shows)."),
        click.option("--delta-lambda", type=float, default=None,
                     callback=checked(validate.nonneg),
                     help="δλ: vertex-removal threshold on the two smaller eigenvalues of the "
                          "normal autocorrelation matrix [default 2e-4]."),
        click.option("--alpha", type=click.FloatRange(0, 1), default=None,
                     help="α in ξ = αRθ + (1−α)Rε, 0 = data-dependent, 1 = Delaunay-like "
                          "[default 0.7]."),
        click.option("--tau", type=float, default=None, callback=checked(validate.nonneg),
                     help="Dominance threshold τ for choosing templates (height units; "
                          "default 0.5 % of the robust height range, see `heightmesh info`)."),
        click.option("--levels", type=click.IntRange(min=1), default=None,
                     help="Highest decomposition level M (default from the raster size)."),
        click.option("--wavelet", default=None, callback=_wavelet_opt,
                     help="PyWavelets wavelet name (default a biorthogonal spline wavelet)."),
        click.option("--denoise", is_flag=True, help="Wavelet de-noising before meshing."),
        click.option("--effort", type=click.IntRange(0, 2), default=None,
                     help="With --max-error: 2 the most compact mesh [default], 1 one "
                          "clean-up pass (about a third less time, under 1 % more "
                          "triangles), 0 the fastest (about 3 % more triangles, still far "
                          "fewer than hmm's)."),
        click.option("--region", type=click.Path(dir_okay=False), default=None,
                     help="Selective triangulation: GeoJSON polygons (lon/lat) or a mask raster."),
    ])


def output_options(f):
    """What a run writes besides the mesh, and the checker (mesh, regress)."""
    return _apply(f, [
        click.option("--emit-levels", default=None,
                     help="Also write each refined level mesh; {level} in the pattern is the "
                          "level."),
        click.option("--normals", is_flag=True, help="Write vertex normals."),
        click.option("--ascii", "ascii_ply", is_flag=True, help="ASCII PLY instead of binary."),
        click.option("--report", default=None, help="JSON report file; - for stdout."),
        click.option("--report-png", default=None, help="The picture: hillshade + wireframe, "
                     "error map, per-level chart."),
        click.option("--check", "run_check", is_flag=True,
                     help="Run the full mesh checker on the result; exit 1 on any fault."),
    ])


def run_options(f):
    return _apply(f, [
        click.option("--quiet", "-q", is_flag=True, help="No summary on stderr."),
        click.option("--debug", is_flag=True, help="Tracebacks on errors."),
    ])


def read_kw(band, encoding, z_scale, cell_size, tile=None) -> dict:
    return dict(band=band, encoding=encoding, z_scale=z_scale, cell_size=cell_size, tile=tile)


def build_options(kw):
    """The :class:`~heightmesh.pipeline.MeshOptions` of the parsed mesh options, checked."""
    from ..pipeline import DEFAULT_ALPHA, DEFAULT_DELTA_LAMBDA, DEFAULT_EFFORT, MeshOptions

    opts = MeshOptions(
        max_error=kw.get("max_error"),
        target_error=kw.get("target_error"),
        max_triangles=kw.get("max_triangles"),
        delta_d=kw.get("delta_d"),
        delta_lambda=(kw.get("delta_lambda") if kw.get("delta_lambda") is not None
                      else DEFAULT_DELTA_LAMBDA),
        alpha=kw.get("alpha") if kw.get("alpha") is not None else DEFAULT_ALPHA,
        tau=kw.get("tau"),
        levels=kw.get("levels"),
        wavelet=kw.get("wavelet"),
        denoise=bool(kw.get("denoise")),
        effort=kw.get("effort") if kw.get("effort") is not None else DEFAULT_EFFORT,
    )
    try:
        opts.validate()
    except OptionError as err:
        raise click.UsageError(str(err))
    return opts


def check_report_png(report_png) -> None:
    """``--report-png``: a file, and the picture extra installed (found before any work)."""
    if report_png is None:
        return
    if report_png == "-":
        raise click.UsageError("--report-png needs a file name (a PNG does not go to stdout)")
    from ..picture import missing_extra

    if missing_extra():
        raise click.UsageError(missing_extra())


def _memory_opt(ctx, param, value):
    if value is None:
        return None
    from dask.utils import parse_bytes

    try:
        n = int(parse_bytes(value))
    except (ValueError, TypeError) as err:
        raise click.BadParameter(f"not an amount of memory: {value!r} (e.g. 2GB, 1.5GiB, "
                                 f"4000000000) ({err})") from None
    if n < (64 << 20):
        raise click.BadParameter(f"{value!r} is below the 64 MiB a worker needs to start")
    return n


def _scheduler_opt(ctx, param, value):
    if value is None:
        return None
    text = value.strip()
    if "://" not in text:
        text = "tcp://" + text
    host = text.split("://", 1)[1]
    if ":" not in host or not host.rsplit(":", 1)[1].isdigit():
        raise click.BadParameter(f"expected tcp://HOST:PORT, got {value!r}")
    return text


def cluster_options(f):
    """Where tiles and batches run (mesh, tiles): a local Dask cluster or a running one."""
    return _apply(f, [
        click.option("--workers", type=click.IntRange(min=1), default=None,
                     help="Start a local Dask cluster of K worker processes, one thread each "
                          "[default: the usable cores; a batch: at most one per input, and "
                          "--workers 1 runs it in this process]."),
        click.option("--scheduler", default=None, callback=_scheduler_opt,
                     help="Use the running Dask cluster at tcp://HOST:PORT instead (its "
                          "workers need the input path and, for tiles, the output folder)."),
        click.option("--memory-limit", default=None, callback=_memory_opt,
                     help="With the local cluster: memory per worker (e.g. 2GB) [default: "
                          "the available memory shared by the workers]."),
    ])


def check_cluster(workers, scheduler, memory_limit) -> None:
    if workers is not None and scheduler is not None:
        raise click.UsageError("--workers and --scheduler exclude each other (--workers "
                               "starts a local cluster, --scheduler uses a running one)")
    if memory_limit is not None and scheduler is not None:
        raise click.UsageError("--memory-limit sets the local cluster's workers; a running "
                               "cluster (--scheduler) has its own limits")


#: options that cannot mean in tiles what they mean untiled (the README's table)
TILED_USAGE_ERRORS = {
    "max_triangles": ("--max-triangles", "a cap on the whole mesh has no per-tile meaning"),
    "denoise": ("--denoise", "it would move the shared border heights"),
    "emit_levels": ("--emit-levels", "the level meshes are per tile"),
    "region": ("--region", "not available with tiles yet"),
    "report_png": ("--report-png", "not available with tiles yet"),
}


def check_tiled(kw: dict, what: str = "--tile-size") -> None:
    """Usage errors of tiled work (exit 2), before any work."""
    if kw.get("max_error") is None:
        more = (" (--target-error alone gives no guarantee, and the borders are simplified "
                "within --max-error)") if kw.get("target_error") is not None else ""
        raise click.UsageError(f"{what} needs --max-error{more}")
    for key, (name, why) in TILED_USAGE_ERRORS.items():
        if kw.get(key):
            raise click.UsageError(f"{name} cannot be used with {what}: {why}")


#: the README's table of options in tiled work, for --help of mesh and tiles
TILED_HELP = """\b
Options in tiled work (mesh --tile-size, tiles; docs/tiles.md):
  per tile     --delta-d --delta-lambda --alpha --wavelet --effort, the output
               formats, --normals --ascii, --check, --target-error (with
               --max-error: the levels of a tile stop early)
  global       --max-error (required), --tau (default from one windowed pass
               over the raster), --levels (default from the tile size), --crs
               and its default UTM zone, --band --encoding --z-scale
               --cell-size, --report (the whole, plus one entry per tile)
  usage error  --max-triangles, --denoise, --emit-levels, --region,
               --report-png, --target-error without --max-error
  run-time     --workers --scheduler --memory-limit --quiet --resume: never
               in a tile's hash or the manifest
  tileset      --tileset --lod-levels --no-skirts (tiles only): global; in
               the hash of the tileset's content files, not of the tile files
"""
