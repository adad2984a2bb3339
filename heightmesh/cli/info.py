"""``heightmesh info``: describe a height field and suggest meshing parameters."""
from __future__ import annotations

import json

import click

from ..errors import InputError, shown
from .options import EXIT_HELP, echo_out, input_options, read_kw, run_options


@click.command("info", epilog=EXIT_HELP)
@click.argument("input", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@input_options
@run_options
def info(input, as_json, band, encoding, z_scale, cell_size, tile, crs, quiet, debug):
    """Describe a height field and suggest meshing parameters."""
    from ..readers import describe

    # info describes what is there, meshable or not (mesh refuses the latter)
    out, unmeshable = describe(input, **read_kw(band, encoding, z_scale, cell_size, tile))
    if as_json:
        echo_out(json.dumps(out, sort_keys=True, allow_nan=False, indent=2))
    else:
        rows, cols = out["shape"]
        kind = out["dtype"]
        if out.get("encoding"):
            kind += f" heights decoded from {out['encoding']} RGB bytes"
        lines = [f"{shown(input)}: {rows} rows × {cols} columns, {kind}"]
        if out.get("tile"):
            lines.append(f"  tile: {out['tile']} (Web Mercator XYZ)")
        lines += [f"  crs: {_short_crs(out['crs'])}",
                  f"  transform: {out['transform']}",
                  f"  nodata: {out['nodata']}  valid samples: {out['valid_samples']}",
                  f"  heights: {out['min']} … {out['max']}"]
        s = out["suggested"]
        if s is not None:
            lines.append(f"  suggested: --levels {s['levels']} --delta-d {s['delta_d']:.4g} "
                         f"--tau {s['tau']:.4g}")
        echo_out("\n".join(lines))
        for w in out["warnings"]:
            if not w.startswith("cannot be meshed"):
                click.echo(f"  warning: {shown(w)}", err=True)
    if unmeshable:
        # described above, but not a valid height field for meshing: exit 3 as the contract says
        raise InputError(f"{shown(input)}: {unmeshable}")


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
