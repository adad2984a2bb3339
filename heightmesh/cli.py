"""The ``heightmesh`` command: a thin click layer over the library.

Exit codes (the contract): 0 success; 1 a requested check failed; 2 usage
error; 3 an input cannot be read or is not a valid height field; 4 an output
cannot be written; 5 internal error; 130 interrupted.
Heavy modules are imported inside the commands so ``--help`` stays fast.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import click

from . import __version__
from .errors import CheckFailed, HeightmeshError, InputError, OutputError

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


def _on_sigterm(signum, frame):  # pragma: no cover - exercised through a subprocess
    raise KeyboardInterrupt


def _fail(err: BaseException, debug: bool, code: int) -> None:
    if debug:
        import traceback

        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    msg = str(err).splitlines()[0] if str(err) else type(err).__name__
    click.echo(f"heightmesh: error: {msg}", err=True)
    sys.exit(code)


class HeightmeshGroup(click.Group):
    """Maps the library's exceptions to the contract's exit codes."""

    def invoke(self, ctx):
        debug = "--debug" in sys.argv
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except KeyboardInterrupt:
            click.echo("heightmesh: interrupted", err=True)
            sys.exit(130)
        except BrokenPipeError:
            # the reader went away (`heightmesh info x --json | head`): not an error
            try:
                sys.stdout = open(os.devnull, "w")
            except OSError:
                pass
            sys.exit(0)
        except CheckFailed as err:
            _fail(err, debug, 1)
        except InputError as err:
            _fail(err, debug, 3)
        except OutputError as err:
            _fail(err, debug, 4)
        except HeightmeshError as err:
            _fail(err, debug, err.exit_code)
        except MemoryError as err:
            _fail(InputError(f"out of memory: {err}"), debug, 3)
        except Exception as err:  # a bug: one line, the traceback with --debug
            _fail(RuntimeError(f"internal error: {type(err).__name__}: {err}"), debug, 5)

    def main(self, *args, **kwargs):
        try:
            signal.signal(signal.SIGTERM, _on_sigterm)
        except ValueError:  # not the main thread (e.g. inside a test runner thread)
            pass
        try:
            return super().main(*args, **kwargs)
        except KeyboardInterrupt:
            click.echo("heightmesh: interrupted", err=True)
            sys.exit(130)


@click.group(cls=HeightmeshGroup, epilog=EXIT_HELP,
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="heightmesh")
def main():
    """Turn terrain height fields (GeoTIFF, PGM, PNG) into compact triangle
    meshes (GLB, OBJ, PLY) with an honest error report.

    \b
    Examples:
      heightmesh info dem.tif --json
      heightmesh mesh dem.tif --max-error 1 -o dem.glb --report dem.json
      heightmesh mesh a.tif b.tif --out-dir out --format glb,obj --max-error 2
      heightmesh eval dem.tif dem.glb --max-error 1
    """


# ---------------------------------------------------------------------------
# shared options


def _nonneg(ctx, param, value):
    if value is not None and not (value >= 0) :
        raise click.BadParameter(f"must be >= 0, got {value}")
    if value is not None and value != value:
        raise click.BadParameter("must be a number")
    return value


def _finite(ctx, param, value):
    import math

    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"must be a finite number, got {value}")
    return value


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
        raise click.BadParameter(f"not a CRS (EPSG code or WKT): {value!r} ({err})")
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


def input_options(f):
    opts = [
        click.option("--band", type=click.IntRange(min=1), default=None,
                     help="Raster band (default 1; a multi-band GeoTIFF without it warns)."),
        click.option("--encoding", type=click.Choice(["terrain-rgb", "terrarium"]), default=None,
                     help="Decode an RGB(A) PNG: Terrain-RGB or Terrarium heights."),
        click.option("--z-scale", type=float, default=1.0, show_default=True, callback=_finite,
                     help="Multiply heights by S (errors and bounds are then in scaled units)."),
        click.option("--cell-size", type=click.FloatRange(min=0, min_open=True), default=1.0,
                     show_default=True,
                     help="Horizontal spacing for rasters without georeferencing (PGM, PNG)."),
        click.option("--crs", "crs", default=None, callback=_crs_opt,
                     help="Output frame (EPSG code or WKT); default: the raster's CRS, or the "
                          "UTM zone of its centre for a geographic CRS."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def mesh_options(f):
    opts = [
        click.option("--max-error", type=float, default=None, callback=_nonneg,
                     help="Guaranteed maximum vertical error at every meshed sample "
                          "(refinement goes on past the finest level until it holds)."),
        click.option("--target-error", type=float, default=None, callback=_nonneg,
                     help="The paper's criterion: stop at the first level that meets E "
                          "(no guarantee)."),
        click.option("--max-triangles", type=click.IntRange(min=2), default=None,
                     help="A cap on the written mesh: vertices are taken out, the least "
                          "harmful first, until it fits; exit 1 if that leaves the error above "
                          "--max-error."),
        click.option("--delta-d", type=float, default=None, callback=_nonneg,
                     help="δd: detail threshold in height units, compared with √e "
                          "(default 16 × E with --max-error E, 0.5 % of the height range with "
                          "--target-error, else 2 % of the robust height range, as `heightmesh info` shows)."),
        click.option("--delta-lambda", type=float, default=None, callback=_nonneg,
                     help="δλ: vertex-removal threshold on the two smaller eigenvalues of the "
                          "normal autocorrelation matrix [default 2e-4]."),
        click.option("--alpha", type=click.FloatRange(0, 1), default=None,
                     help="α in ξ = αRθ + (1−α)Rε, 0 = data-dependent, 1 = Delaunay-like "
                          "[default 0.7]."),
        click.option("--tau", type=float, default=None, callback=_nonneg,
                     help="Dominance threshold τ for choosing templates (height units; "
                          "default 0.5 % of the robust height range, see `heightmesh info`)."),
        click.option("--levels", type=click.IntRange(min=1), default=None,
                     help="Highest decomposition level M (default from the raster size)."),
        click.option("--wavelet", default=None, callback=_wavelet_opt,
                     help="PyWavelets wavelet name (default a biorthogonal spline wavelet)."),
        click.option("--denoise", is_flag=True, help="Wavelet de-noising before meshing."),
        click.option("--region", type=click.Path(dir_okay=False), default=None,
                     help="Selective triangulation: GeoJSON polygons (lon/lat) or a mask raster."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def output_options(f):
    """What a run writes besides the mesh, and the checker (mesh and regress)."""
    opts = [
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
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def run_options(f):
    opts = [
        click.option("--quiet", "-q", is_flag=True, help="No summary on stderr."),
        click.option("--debug", is_flag=True, help="Tracebacks on errors."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def read_input(path, band, encoding, z_scale, cell_size):
    from .readers import read

    return read(path, band=band, encoding=encoding, z_scale=z_scale, cell_size=cell_size)


def build_options(kw) -> "MeshOptions":  # noqa: F821
    from .pipeline import DEFAULT_ALPHA, DEFAULT_DELTA_LAMBDA, MeshOptions

    return MeshOptions(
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
    )


# ---------------------------------------------------------------------------
# info


@main.command(epilog=EXIT_HELP)
@click.argument("input", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@input_options
@run_options
def info(input, as_json, band, encoding, z_scale, cell_size, crs, quiet, debug):
    """Describe a height field and suggest meshing parameters."""
    from . import analysis
    from .readers import raster_summary

    from .readers import read

    # info describes what is there, meshable or not (mesh refuses the latter)
    field = read(input, band=band, encoding=encoding, z_scale=z_scale, cell_size=cell_size,
                 meshable=False)
    out = raster_summary(field)
    out["suggested"] = None if "unmeshable" in field.meta else analysis.suggest(field)
    out["warnings"] = list(field.warnings)
    if as_json:
        click.echo(json.dumps(out, sort_keys=True, allow_nan=False, indent=2))
    else:
        rows, cols = out["shape"]
        click.echo(f"{input}: {rows} rows × {cols} columns, {out['dtype']}")
        click.echo(f"  crs: {_short_crs(out['crs'])}")
        click.echo(f"  transform: {out['transform']}")
        click.echo(f"  nodata: {out['nodata']}  valid samples: {out['valid_samples']}")
        click.echo(f"  heights: {out['min']} … {out['max']}")
        s = out["suggested"]
        if s is not None:
            click.echo(f"  suggested: --levels {s['levels']} --delta-d {s['delta_d']:.4g} "
                       f"--tau {s['tau']:.4g}")
        for w in out["warnings"]:
            if not w.startswith("cannot be meshed"):
                click.echo(f"  warning: {w}", err=True)
    if "unmeshable" in field.meta:
        # described above, but not a valid height field for meshing: exit 3 as the contract says
        raise InputError(f"{input}: {field.meta['unmeshable']}")


def _short_crs(wkt):
    if not wkt:
        return "none"
    try:
        from pyproj import CRS

        c = CRS.from_wkt(wkt)
        auth = c.to_authority()
        return f"{c.name}" + (f" ({auth[0]}:{auth[1]})" if auth else "")
    except Exception:
        return wkt[:60]


# ---------------------------------------------------------------------------
# mesh

FORMATS = ("glb", "gltf", "obj", "ply")  # heightmesh.writers.FORMATS (not imported: --help stays light)


def _format_list(ctx, param, value):
    if value is None:
        return None
    fmts = [v.strip().lower() for v in value.split(",") if v.strip()]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise click.BadParameter(f"unknown format {', '.join(bad) or value!r}; "
                                 f"choose from {', '.join(FORMATS)}")
    return fmts


@main.command("mesh", epilog=EXIT_HELP)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "outputs", multiple=True, type=click.Path(dir_okay=False),
              help="Output mesh (.glb, .gltf, .obj, .ply); repeat for several formats.")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None,
              help="Folder for outputs named from the input stems (several inputs).")
@click.option("--format", "formats", default=None, callback=_format_list,
              help="With --out-dir: comma-separated formats [default glb].")
@input_options
@mesh_options
@output_options
@run_options
@click.pass_context
def mesh_cmd(ctx, inputs, outputs, out_dir, formats, emit_levels, normals, ascii_ply, report,
             report_png, run_check, quiet, debug, band, encoding, z_scale, cell_size, crs,
             **mesh_kw):
    """Mesh height fields with the wavelet-guided hierarchical method.

    \b
    Examples:
      heightmesh mesh crater.pgm --max-error 2 -o crater.glb --report crater.json
      heightmesh mesh dem.tif --target-error 2 --delta-d 4 -o dem.ply
      heightmesh mesh *.tif --out-dir meshes --format glb,obj --max-error 1
    """
    from .batch import plan_jobs, run_jobs

    jobs = plan_jobs(ctx, inputs, outputs, out_dir, formats, report, report_png, emit_levels)
    opts = build_options(mesh_kw)
    try:
        opts.validate()
    except ValueError as err:
        raise click.UsageError(str(err))
    code = run_jobs(
        jobs, opts, quiet=quiet, debug=debug, normals=normals, ascii_ply=ascii_ply,
        run_check=run_check, read_kw=dict(band=band, encoding=encoding, z_scale=z_scale,
                                          cell_size=cell_size), crs=crs,
        region=mesh_kw.get("region"), argv=dict(ctx.params),
    )
    sys.exit(code)


def _register_audit():
    # the audit commands live in their own module; it imports only click at load
    from .cli_audit import eval_cmd, regress_cmd

    main.add_command(eval_cmd, "eval")
    main.add_command(regress_cmd, "regress")


_register_audit()

