"""The JSON report of one run (``--report``): the contract's keys, sorted, no NaN."""
from __future__ import annotations

import json
from dataclasses import asdict
from typing import Any

from . import __version__


def parameters(opts, more: dict[str, Any]) -> dict[str, Any]:
    """Every option, defaults included; None where unset. ``opts`` is the run's
    :class:`~heightmesh.pipeline.MeshOptions`, ``more`` the options beyond the mesh's."""
    p = asdict(opts)
    p.pop("rounds", None)
    p.update(more)
    return {k: p[k] for k in sorted(p)}


def build_report(input_path: str, result, frame, params: dict[str, Any],
                 seconds: dict[str, float]) -> dict[str, Any]:
    """The report of ``result`` (a :class:`~heightmesh.pipeline.MeshResult`) placed in ``frame``."""
    from .readers import raster_summary

    rs = getattr(result, "raster", None)  # a tiled result carries its header's summary
    if rs is None:
        rs = raster_summary(result.original if result.original is not None else result.field)
    s = result.summary
    worst = dict(s["worst"]) if s.get("worst") else None
    if worst is not None:
        x, y = frame.xy([worst["row"]], [worst["col"]])
        worst = {"x": float(x[0]), "y": float(y[0]), "col": int(worst["col"]),
                 "row": int(worst["row"]), "error": float(worst["error"])}
    rep = {
        "version": __version__,
        "input": {
            "path": input_path,
            "shape": rs["shape"], "dtype": rs["dtype"], "crs": rs["crs"],
            "transform": rs["transform"], "nodata": rs["nodata"],
            "valid_samples": rs["valid_samples"],
            "encoding": rs["encoding"], "tile": rs["tile"],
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
