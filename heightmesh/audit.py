"""The audit side of heightmesh: measure any mesh against a DEM, and regression baselines.

No click here; the commands in :mod:`heightmesh.cli_audit` are thin layers over this.

Measuring (``heightmesh eval``)
-------------------------------
:func:`load_mesh` reads an OBJ / PLY / GLB / glTF file with trimesh (``process=False``, so
vertices and faces stay as written). For glTF the scene graph's node transforms are applied
(in float64) and glTF's axis change is undone: (E, U, −N) → (E, N, U).

:func:`grid_coordinates` maps each vertex (x, y) back to fractional grid (col, row):

- world coordinates (default), through the inverse of :func:`heightmesh.coords.output_frame`:
  affine rasters (col + 0.5, row + 0.5) = T⁻¹·(x, y); rasters without georeferencing
  col = x / D, row = rows − 1 − y / D; rasters projected from degrees are inverse-projected
  to the raster's CRS with pyproj first;
- pixel coordinates (``pixel_coords=True``): x = col, y = rows − 1 − row (pydelatin's own
  convention: its vertices are (x = col, y = rows − 1 − row, z)).

:func:`measure` then decides how to evaluate. When every vertex lands on an integer sample
(within 1e-6 grid units, plus the storage's rounding for float32 glTF positions) of a valid
sample, and its height equals that sample's height (within 1e-6 of the largest |height|, at
least 1e-6, plus float32 rounding), the mesh *is* a grid mesh: its faces are put CCW in
(col, −row) (reversed back when the output frame is mirrored, as the writers reversed them)
and measured with the exact evaluator :func:`heightmesh.evaluation.evaluate`, the same one
``heightmesh mesh`` reports with. Otherwise the mesh, with its own heights, is interpolated
at every sample (:func:`heightmesh.evaluation.evaluate_foreign`) and ``vertices_on_samples``
is False.

Regression (``heightmesh regress``)
-----------------------------------
:func:`run_case` meshes one DEM and returns its baseline entry; :func:`compare` judges an
entry against the baseline's; :func:`load_baseline` / :func:`write_baseline` read and write
the baseline file (JSON, sorted keys, one entry per "<dem as given>|<canonical options>").
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field as dc_field
from typing import Any, Sequence

import numpy as np

from .errors import InputError

__all__ = [
    "LoadedMesh",
    "Measurement",
    "load_mesh",
    "grid_coordinates",
    "snap_to_samples",
    "measure",
    "eval_summary",
    "bound_slack",
    "canonical_options",
    "case_key",
    "case_parameters",
    "run_case",
    "compare",
    "CaseResult",
    "load_baseline",
    "write_baseline",
    "format_table",
    "METRICS",
]

MESH_SUFFIXES = {".obj": "obj", ".ply": "ply", ".glb": "glb", ".gltf": "gltf"}
SNAP_TOL = 1e-6  # grid units
HEIGHT_REL_TOL = 1e-6
_F32_ULP = 2.0 ** -23  # relative spacing of float32 numbers (an upper bound on its rounding ×2)


# =========================================================================== reading

@dataclass
class LoadedMesh:
    """A mesh file read back.

    positions : (n, 3) float64, (E, N, U) — or (x, y, z) in pixel units for pixel meshes.
    faces : (m, 3) int64, as written (counter-clockwise seen from above for heightmesh's).
    float32 : the positions were stored as float32 (glTF), so they carry its rounding.
    local_extent : largest |local coordinate| (before the node translation) of the
        horizontal components, for the float32 rounding allowance; 0 for float64 files.
    local_z_extent : the same for the vertical component.
    """

    path: str
    format: str
    positions: np.ndarray
    faces: np.ndarray
    float32: bool = False
    local_extent: float = 0.0
    local_z_extent: float = 0.0


def _mesh_error(path, problem) -> InputError:
    text = " ".join(str(problem).split()) or "unknown problem"
    return InputError(f"{path}: cannot read the mesh: {text}")


def load_mesh(path) -> LoadedMesh:
    """Read an OBJ, PLY, GLB or glTF mesh; raises :class:`InputError` naming the file."""
    shown = os.fspath(path)
    ext = os.path.splitext(shown)[1].lower()
    if ext not in MESH_SUFFIXES:
        raise InputError(f"{shown}: cannot read the mesh: unknown mesh format "
                         f"{ext or '(no suffix)'!r}; expected .obj, .ply, .glb or .gltf")
    if not os.path.exists(shown):
        raise InputError(f"{shown}: cannot read the mesh: no such file")
    if os.path.isdir(shown):
        raise InputError(f"{shown}: cannot read the mesh: is a directory")
    fmt = MESH_SUFFIXES[ext]
    try:
        import trimesh

        kw: dict[str, Any] = {"process": False}
        if fmt == "obj":
            kw["maintain_order"] = True  # keep every vertex, unreferenced ones too
        import warnings

        with warnings.catch_warnings():
            # trimesh warns about texture coordinates and the like, which eval does not use
            warnings.simplefilter("ignore", RuntimeWarning)
            loaded = trimesh.load(shown, file_type=ext.lstrip("."), **kw)
    except InputError:
        raise
    except MemoryError as err:
        raise _mesh_error(shown, f"out of memory ({err})")
    except Exception as err:  # trimesh raises anything from ValueError to struct.error
        raise _mesh_error(shown, f"{type(err).__name__}: {err}")

    try:
        parts = _parts(loaded)
    except InputError:
        raise
    except Exception as err:
        raise _mesh_error(shown, f"{type(err).__name__}: {err}")
    gltf = fmt in ("glb", "gltf")
    pos_list, face_list, offset = [], [], 0
    ext_xy = 0.0
    ext_z = 0.0
    for verts, faces, matrix in parts:
        v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(faces).reshape(-1, 3)
        if len(f) and not np.issubdtype(f.dtype, np.integer):
            raise _mesh_error(shown, "face indices are not integers")
        f = f.astype(np.int64)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise _mesh_error(shown, "face indices out of range")
        if gltf and len(v):
            # local glTF (X, Y, Z) = (E, U, -N): rounding allowance per axis
            ext_xy = max(ext_xy, float(np.max(np.abs(v[:, [0, 2]]))))
            ext_z = max(ext_z, float(np.max(np.abs(v[:, 1]))))
        if matrix is not None:
            m = np.asarray(matrix, dtype=np.float64)
            v = v @ m[:3, :3].T + m[:3, 3]
        pos_list.append(v)
        face_list.append(f + offset)
        offset += len(v)
    pos = np.concatenate(pos_list) if pos_list else np.zeros((0, 3))
    faces = np.concatenate(face_list) if face_list else np.zeros((0, 3), np.int64)
    if gltf:
        enu = np.empty_like(pos)
        enu[:, 0] = pos[:, 0]
        enu[:, 1] = -pos[:, 2]
        enu[:, 2] = pos[:, 1]
        pos = enu + 0.0
    if len(faces) == 0:
        raise _mesh_error(shown, "no triangles in the file")
    if not np.all(np.isfinite(pos)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(pos), axis=1)))
        raise _mesh_error(shown, f"{bad} vertices have NaN/Inf coordinates")
    return LoadedMesh(path=shown, format=fmt, positions=np.ascontiguousarray(pos),
                      faces=np.ascontiguousarray(faces), float32=gltf,
                      local_extent=ext_xy, local_z_extent=ext_z)


def _parts(loaded) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """(vertices, faces, 4×4 transform or None) for every triangle geometry."""
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [(loaded.vertices, loaded.faces, None)]
    if isinstance(loaded, trimesh.Scene):
        out = []
        for node in loaded.graph.nodes_geometry:
            matrix, name = loaded.graph[node]
            geom = loaded.geometry.get(name)
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                out.append((geom.vertices, geom.faces, matrix))
        return out
    faces = getattr(loaded, "faces", None)
    if faces is None:
        raise InputError(f"not a triangle mesh ({type(loaded).__name__})")
    return [(loaded.vertices, faces, None)]


# =========================================================================== grid coordinates

def grid_coordinates(xy, field, frame=None, *, pixel_coords: bool = False) -> np.ndarray:
    """(n, 2) float64 fractional (col, row) of output-frame (or pixel) positions ``xy``."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    rows = field.shape[0]
    x, y = xy[:, 0], xy[:, 1]
    if pixel_coords:
        return np.column_stack([x, (rows - 1) - y])
    if frame is None:
        raise ValueError("grid_coordinates needs the output frame for world coordinates")
    col, row = frame.grid(x, y)
    return np.column_stack([col, row])


def _sample_spacing(field, frame, pixel_coords) -> float:
    """The smaller distance between neighbouring samples in the mesh's units, at the centre."""
    if pixel_coords or frame is None:
        return 1.0
    r0 = (field.shape[0] - 1) / 2.0
    c0 = (field.shape[1] - 1) / 2.0
    x, y = frame.xy(np.array([r0, r0, r0 + 1.0]), np.array([c0, c0 + 1.0, c0]))
    d1 = math.hypot(x[1] - x[0], y[1] - y[0])
    d2 = math.hypot(x[2] - x[0], y[2] - y[0])
    d = min(d1, d2)
    return d if d > 0 and math.isfinite(d) else 1.0


def snap_to_samples(cr, heights, field, *, pos_tol: float = SNAP_TOL,
                    height_tol: float | None = None):
    """(rows, cols) int64 arrays when every vertex is a valid sample with its height,
    else None. ``cr`` is (n, 2) float (col, row)."""
    cr = np.asarray(cr, dtype=np.float64).reshape(-1, 2)
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    if not len(cr) or not (np.all(np.isfinite(cr)) and np.all(np.isfinite(h))):
        return None
    ci = np.rint(cr[:, 0])
    ri = np.rint(cr[:, 1])
    if (np.max(np.abs(ci - cr[:, 0])) > pos_tol or np.max(np.abs(ri - cr[:, 1])) > pos_tol):
        return None
    rows, cols = field.shape
    if ri.min() < 0 or ci.min() < 0 or ri.max() > rows - 1 or ci.max() > cols - 1:
        return None
    ri = ri.astype(np.int64)
    ci = ci.astype(np.int64)
    valid = np.asarray(field.valid, dtype=bool)
    if not np.all(valid[ri, ci]):
        return None
    z = np.asarray(field.z, dtype=np.float64)
    if height_tol is None:
        zv = z[valid]
        height_tol = HEIGHT_REL_TOL * max(1.0, float(np.max(np.abs(zv))) if zv.size else 1.0)
    if float(np.max(np.abs(z[ri, ci] - h))) > height_tol:
        return None
    return ri, ci


# =========================================================================== measuring

@dataclass
class Measurement:
    """What :func:`measure` found.

    summary : the evaluator's dict (max_error, rms_error, ..., worst {row, col, error}).
    exact : True when measured as a grid mesh with the exact evaluator.
    plot_mesh : an object with vertices (n, 2) (row, col) and faces, for the picture.
    error : (rows, cols) per-sample vertical error (NaN where not meshed), when asked.
    """

    summary: dict[str, Any]
    exact: bool
    plot_mesh: Any
    error: np.ndarray | None = None
    frame: Any = None
    pixel_coords: bool = False
    tolerances: dict[str, float] = dc_field(default_factory=dict)


def measure(field, mesh: LoadedMesh, *, crs=None, pixel_coords: bool = False,
            error_map: bool = False) -> Measurement:
    """Measure ``mesh`` against ``field`` at every sample (see the module docstring)."""
    from .coords import output_frame
    from .evaluation import evaluate, evaluate_foreign, interpolate_mesh_at_samples, sample_errors
    from .gridmesh import GridMesh

    frame = None
    mirrored = False
    if not pixel_coords:
        try:
            frame = output_frame(field, crs=crs)
        except ValueError as err:
            raise InputError(f"{field.path or 'input'}: {err}") from err
        mirrored = bool(frame.mirrored)
    try:
        cr = grid_coordinates(mesh.positions[:, :2], field, frame, pixel_coords=pixel_coords)
    except ValueError as err:
        raise InputError(f"{mesh.path}: {err}") from err
    h = mesh.positions[:, 2]

    pos_tol = SNAP_TOL
    zv = field.z[field.valid]
    zmax = float(np.max(np.abs(zv))) if zv.size else 1.0
    height_tol = HEIGHT_REL_TOL * max(1.0, zmax)
    if mesh.float32:
        spacing = _sample_spacing(field, frame, pixel_coords)
        pos_tol += 2.0 * _F32_ULP * mesh.local_extent / spacing
        height_tol += 2.0 * _F32_ULP * mesh.local_z_extent
    snapped = snap_to_samples(cr, h, field, pos_tol=pos_tol, height_tol=height_tol)

    faces = mesh.faces
    if snapped is not None:
        ri, ci = snapped
        # faces CCW in (col, -row): the writers reversed them for a mirrored frame
        f = faces[:, [0, 2, 1]] if mirrored else faces
        gm = GridMesh(np.column_stack([ri, ci]).astype(np.int64),
                      np.ascontiguousarray(f, dtype=np.int64))
        # measure on the same integer-re-centred heights `mesh` measures on, so
        # eval of heightmesh's own output repeats its report to the last bit
        from .pipeline import _offset, _shifted

        centred = _shifted(field, -_offset(field))
        summary = evaluate(gm, centred)
        summary["vertices_on_samples"] = True
        err = sample_errors(gm, centred).error if error_map else None
        plot = gm
    else:
        summary = evaluate_foreign(cr, h, faces, field, mirrored=mirrored)
        summary["vertices_on_samples"] = False
        err = None
        if error_map:
            interp = interpolate_mesh_at_samples(cr, h, faces, field.shape)
            err = np.abs(interp - field.z)
            err[~(np.asarray(field.valid) & np.isfinite(interp))] = np.nan
        # the picture only draws it: GridMesh carries float (row, col) as well
        plot = GridMesh(cr[:, ::-1].copy(), faces)
    return Measurement(summary=summary, exact=snapped is not None, plot_mesh=plot, error=err,
                       frame=frame, pixel_coords=pixel_coords,
                       tolerances={"position": pos_tol, "height": height_tol})


def _json_float(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def eval_summary(m: Measurement, field, mesh: LoadedMesh, *, dem: str,
                 max_error: float | None = None) -> dict[str, Any]:
    """The ``eval --json`` dict: the contract's keys plus context (all JSON-safe)."""
    s = m.summary
    worst = s.get("worst")
    if worst is not None:
        r, c = int(worst["row"]), int(worst["col"])
        if m.pixel_coords or m.frame is None:
            x, y = float(c), float(field.shape[0] - 1 - r)
        else:
            xs, ys = m.frame.xy([r], [c])
            x, y = float(xs[0]), float(ys[0])
        worst = {"x": x, "y": y, "col": c, "row": r, "error": float(worst["error"])}
    out: dict[str, Any] = {
        "max_error": _json_float(s["max_error"]),
        "rms_error": _json_float(s["rms_error"]),
        "mean_error": _json_float(s["mean_error"]),
        "worst": worst,
        "vertices": int(s["vertices"]),
        "triangles": int(s["triangles"]),
        "coverage": _json_float(s["coverage"]),
        "nodata_covered": int(s["nodata_covered"]),
        "vertices_on_samples": bool(s["vertices_on_samples"]),
        "degenerate_triangles": int(s["degenerate_triangles"]),
        "downward_triangles": int(s["downward_triangles"]),
        "nonmanifold_edges": int(s["nonmanifold_edges"]),
        "duplicate_vertices": int(s["duplicate_vertices"]),
        "unreferenced_vertices": int(s["unreferenced_vertices"]),
        # context
        "meshed_samples": int(s["meshed_samples"]),
        "unmeshed_samples": int(s["unmeshed_samples"]),
        "nan_interpolated": int(s.get("nan_interpolated", 0)),
        "evaluation": "exact" if m.exact else "interpolated",
        "coordinates": "pixel" if m.pixel_coords else "world",
        "output_crs": None if (m.pixel_coords or m.frame is None) else m.frame.output_crs,
        "dem": dem,
        "mesh": mesh.path,
        "mesh_format": mesh.format,
        "shape": [int(field.shape[0]), int(field.shape[1])],
    }
    if max_error is not None:
        out["max_error_bound"] = float(max_error)
        # a meshable sample with no mesh above it has no error to keep within the bound
        covered = out.get("coverage") is None or out["coverage"] >= 1.0
        out["bound_held"] = bool(covered and out["max_error"] is not None and out["max_error"]
                                 <= float(max_error) + bound_slack(field, max_error))
    return out


def bound_slack(field, bound: float) -> float:
    """Float rounding allowed above a --max-error bound, the same as ``--check`` allows
    (heightmesh.check.check_mesh): 1e-9 relative to the bound or the height range, plus a
    few ulps of the heights."""
    zv = np.asarray(field.z)[np.asarray(field.valid, dtype=bool)]
    zr = float(zv.max() - zv.min()) if zv.size else 0.0
    zmax = float(np.max(np.abs(zv))) if zv.size else 0.0
    return 1e-9 * max(abs(float(bound)), zr) + 64 * np.finfo(float).eps * zmax


# =========================================================================== regression

METRICS = ("triangles", "vertices", "max_error", "rms_error")
_READ_DEFAULTS = {"band": None, "encoding": None, "z_scale": 1.0, "cell_size": 1.0,
                  "region": None}


_FLOAT_KEYS = ("max_error", "target_error", "delta_d", "delta_lambda", "alpha", "tau",
               "z_scale", "cell_size")


def case_parameters(opts, read_kw: dict, region: str | None) -> dict[str, Any]:
    """Every option that shapes the mesh, defaults included (None where unset)."""
    p = asdict(opts)
    p.pop("rounds", None)
    for k in ("band", "encoding", "z_scale", "cell_size"):
        p[k] = read_kw.get(k, _READ_DEFAULTS[k])
    p["region"] = region
    for k in _FLOAT_KEYS:  # 1 and 1.0 are the same option value
        if p.get(k) is not None and not isinstance(p[k], bool):
            p[k] = float(p[k])
    return {k: p[k] for k in sorted(p)}


def canonical_options(params: dict[str, Any]) -> str:
    """"name=value,..." of the options that differ from their defaults, sorted; values as
    JSON (floats in repr form), so equal option sets give equal strings. "defaults" when
    every option is at its default."""
    from .pipeline import MeshOptions

    defaults = asdict(MeshOptions())
    defaults.pop("rounds", None)
    defaults.update(_READ_DEFAULTS)
    parts = []
    for k in sorted(params):
        v = params[k]
        if v is None or v is False:
            continue
        d = defaults.get(k)
        if d is not None and not isinstance(v, bool) and v == d:
            continue
        if v is True:
            parts.append(k)
        elif isinstance(v, float):
            parts.append(f"{k}={v!r}")
        else:
            parts.append(f"{k}={json.dumps(v, sort_keys=True)}")
    return ",".join(parts) if parts else "defaults"


def case_key(dem: str, params: dict[str, Any]) -> str:
    return f"{dem}|{canonical_options(params)}"


def run_case(dem: str, opts, read_kw: dict, region: str | None = None, *, job=None,
             job_kw: dict | None = None, crs: str | None = None) -> dict[str, Any]:
    """Mesh one DEM and return its baseline entry (plus ``bound_broken``, ``capped``,
    ``faults``).

    With ``job`` (a :class:`heightmesh.batch.Job`) the run also writes what the job
    asks for (report, picture, level meshes) and runs the checker if ``job_kw`` says
    so, exactly as ``heightmesh mesh`` does.
    """
    from . import pipeline
    from .readers import read, read_region

    faults: list[str] = []
    if job is not None:
        from .batch import mesh_job

        _rep, result, faults = mesh_job(job, opts, read_kw=read_kw, region=region, **job_kw)
        field = result.original if result.original is not None else result.field
    else:
        from .batch import options_fit

        field = read(dem, **read_kw)
        options_fit(dem, field, opts, crs)
        mask = read_region(region, field) if region else None
        result = pipeline.mesh(field, opts, region=mask)
    s = result.summary
    entry: dict[str, Any] = {
        "triangles": int(result.mesh.n_triangles),
        "vertices": int(result.mesh.n_vertices),
        "max_error": float(s["max_error"]),
        "rms_error": float(s["rms_error"]),
        "parameters": case_parameters(opts, read_kw, region),
    }
    bound = opts.max_error
    broken = bool(getattr(result, "capped", False))
    # with --region the bound holds inside it (the contract), so that is what is judged
    held_over = s["inside"]["max_error"] if "inside" in s else entry["max_error"]
    if bound is not None and held_over > float(bound) + bound_slack(field, bound):
        broken = True  # judged as --check judges it
    return {"entry": entry, "bound_broken": broken,
            "capped": bool(getattr(result, "capped", False)), "faults": faults}


@dataclass
class CaseResult:
    key: str
    dem: str
    options: str
    now: dict[str, Any] | None
    base: dict[str, Any] | None
    status: str  # ok, changed, improved, regressed, bound, missing, new, error
    rows: list[dict[str, Any]] = dc_field(default_factory=list)
    error: str | None = None

    @property
    def failed(self) -> bool:
        return self.status in ("regressed", "bound", "missing")


def compare(key: str, dem: str, now: dict | None, base: dict | None, tolerance: float, *,
            bound_broken: bool = False, update: bool = False, error: str | None = None
            ) -> CaseResult:
    """Judge one case. A metric is worse when now > base + tolerance·|base|; better when
    now < base (any decrease). ``update``: a missing case is "new", not a failure."""
    opts = key.split("|", 1)[1] if "|" in key else ""
    if error is not None:
        return CaseResult(key, dem, opts, None, base, "error", error=error)
    rows = []
    worse = better = changed = False
    for mname in METRICS:
        n = now[mname]
        b = None if base is None else base.get(mname)
        row = {"metric": mname, "base": b, "now": n, "change": None, "status": "new"}
        if b is not None:
            diff = float(n) - float(b)
            row["change"] = (diff / abs(float(b)) if b != 0 else
                             (0.0 if diff == 0 else math.copysign(math.inf, diff)))
            slack = 1e-12 * max(1.0, abs(float(b)))  # JSON round trip of floats
            if float(n) > float(b) + tolerance * abs(float(b)) + slack:
                row["status"] = "worse"
                worse = True
            elif float(n) > float(b) + slack:
                row["status"] = "worse, within tolerance"
                changed = True
            elif float(n) < float(b) - slack:
                row["status"] = "better"
                better = True
            else:
                row["status"] = "same"
        rows.append(row)
    if bound_broken and (base is not None or update):
        status = "bound"  # an absolute check: it fails with --update too
    elif base is None:
        status = "new" if update else "missing"
    elif worse:
        status = "regressed"
    elif better:
        status = "improved"
    elif changed:
        status = "changed"
    else:
        status = "ok"
    return CaseResult(key, dem, opts, now, base, status, rows)


def _check_entry(path, key, entry) -> None:
    if not isinstance(entry, dict):
        raise InputError(f"{path}: malformed baseline: entry {key!r} is not an object")
    for m in METRICS:
        v = entry.get(m)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v < 0:
            raise InputError(f"{path}: malformed baseline: entry {key!r} has no valid "
                             f"{m!r} (a number >= 0), found {v!r}")


def load_baseline(path, *, missing_ok: bool = False) -> dict[str, dict]:
    """The baseline's entries; InputError (exit 3) for a missing (unless ``missing_ok``),
    unreadable or malformed file."""
    shown = os.fspath(path)
    if not os.path.exists(shown):
        if missing_ok:
            return {}
        raise InputError(f"{shown}: baseline not found (run with --update to create it)")
    try:
        with open(shown, "rb") as fh:
            data = fh.read()
    except OSError as err:
        raise InputError(f"{shown}: cannot read the baseline: {err.strerror or err}") from err
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        msg = " ".join(str(err).split())
        raise InputError(f"{shown}: malformed baseline: not JSON ({msg})") from None
    if not isinstance(obj, dict):
        raise InputError(f"{shown}: malformed baseline: expected a JSON object of cases, "
                         f"found {type(obj).__name__}")
    for k, v in obj.items():
        _check_entry(shown, k, v)
    return obj


def write_baseline(path, entries: dict[str, dict]) -> None:
    """Write the baseline atomically: JSON, sorted keys, no NaN."""
    from .writers import atomic_write_bytes

    text = json.dumps(entries, sort_keys=True, indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def _num(v, metric) -> str:
    if v is None:
        return "-"
    if metric in ("triangles", "vertices"):
        return f"{int(v):,}"
    return f"{float(v):.6g}"


def _pct(change) -> str:
    if change is None:
        return "-"
    if math.isinf(change):
        return "+inf" if change > 0 else "-inf"
    return f"{change * 100:+.2f}%"


STATUS_TEXT = {
    "ok": "ok",
    "changed": "ok (changed within tolerance)",
    "improved": "improved",
    "regressed": "REGRESSED",
    "bound": "FAILED: broke its --max-error bound",
    "missing": "FAILED: not in the baseline",
    "new": "new (written)",
    "error": "ERROR",
}


def format_table(results: Sequence[CaseResult], tolerance: float) -> str:
    """One block per case: a row per metric (baseline → now, relative change, status)."""
    lines = []
    w = max([len(r.dem) for r in results] + [3])
    header = (f"{'dem':{w}s}  {'metric':10s} {'baseline':>12s}    {'now':>12s} "
              f"{'change':>9s}  status")
    lines.append(header)
    lines.append("-" * len(header))
    for r in results:
        if r.status == "error":
            lines.append(f"{r.dem:{w}s}  {'':10s} {'':>12s}    {'':>12s} {'':>9s}  ERROR: "
                         f"{r.error}")
            continue
        for row in r.rows:
            lines.append(f"{r.dem:{w}s}  {row['metric']:10s} {_num(row['base'], row['metric']):>12s}"
                         f" -> {_num(row['now'], row['metric']):>12s} {_pct(row['change']):>9s}"
                         f"  {row['status']}")
        lines.append(f"{r.dem:{w}s}  [{r.options}]  => {STATUS_TEXT[r.status]}")
    n_fail = sum(1 for r in results if r.failed)
    n_err = sum(1 for r in results if r.status == "error")
    n_imp = sum(1 for r in results if r.status == "improved")
    lines.append(f"{len(results)} case(s), tolerance {tolerance:g}: {n_fail} failed, "
                 f"{n_imp} improved, {n_err} error(s)")
    return "\n".join(lines)
