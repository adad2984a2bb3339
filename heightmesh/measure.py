"""Measure any mesh file against its DEM (``heightmesh eval``).

:func:`load_mesh` reads an OBJ / PLY / GLB / glTF file with trimesh (``process=False``, so
vertices and faces stay as written; for glTF the node transforms are applied in float64 and
glTF's axis change is undone). :func:`grid_coordinates` maps each vertex back to fractional
grid (col, row), through the inverse of the output frame or as pixel units. :func:`measure`
then evaluates: a mesh whose vertices are all samples with their heights *is* a grid mesh
and goes through the exact evaluator (:mod:`heightmesh.evaluation`) that ``heightmesh mesh``
reports with; any other mesh is interpolated at every sample. Tolerances and the rules are
in ``docs/method.md`` ("Measuring other meshes").
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field as dc_field
from typing import Any

import numpy as np

from .errors import InputError, shown
from .meshcheck import bound_slack
from .writers import FORMATS

__all__ = ["LoadedMesh", "Measurement", "load_mesh", "grid_coordinates", "snap_to_samples",
           "measure", "eval_summary"]

MESH_SUFFIXES = {f".{fmt}": fmt for fmt in FORMATS}  # what eval reads is what mesh writes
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
    crs : the CRS the file says it is in (PLY/OBJ ``crs:`` comment, old ``crs`` form
        too; glTF ``asset.extras.crs``), or None.
    """

    path: str
    format: str
    positions: np.ndarray
    faces: np.ndarray
    float32: bool = False
    local_extent: float = 0.0
    local_z_extent: float = 0.0
    crs: str | None = None


def declared_crs(path, fmt: str) -> str | None:
    """The CRS a mesh file names: ``comment crs: <WKT>`` in a PLY header (what QGIS and
    MDAL read; the older ``comment crs <WKT>`` is accepted too), ``# crs: ...`` in an
    OBJ's leading comments, ``asset.extras.crs`` in glTF. None when it names none."""
    import json
    import struct

    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 20)
    except OSError:
        return None
    value = None
    if fmt in ("ply", "obj"):
        mark = b"comment " if fmt == "ply" else b"#"
        for raw in head.split(b"\n"):
            line = raw.strip()
            if fmt == "ply" and line == b"end_header":
                break
            if fmt == "obj" and line and not line.startswith(b"#"):
                break
            if not line.startswith(mark):
                continue
            text = line[len(mark):].strip()
            if text.startswith(b"crs:") or text.startswith(b"crs "):
                value = text[4:].strip().decode("utf-8", "replace")
                break
    else:
        try:
            if head[:4] == b"glTF":
                (n,) = struct.unpack_from("<I", head, 12)
                doc = json.loads(head[20:20 + n])
            else:
                doc = json.loads(head.decode("utf-8"))
            value = doc.get("asset", {}).get("extras", {}).get("crs")
        except (ValueError, struct.error, AttributeError):
            value = None
    if not value or value == "none":
        return None
    return str(value)


def _mesh_error(path, problem) -> InputError:
    text = " ".join(str(problem).split()) or "unknown problem"
    return InputError(f"{shown(path)}: cannot read the mesh: {text}")


def load_mesh(path) -> LoadedMesh:
    """Read an OBJ, PLY, GLB or glTF mesh; raises :class:`InputError` naming the file."""
    name = os.fspath(path)
    ext = os.path.splitext(name)[1].lower()
    if ext not in MESH_SUFFIXES:
        raise InputError(f"{shown(name)}: cannot read the mesh: unknown mesh format "
                         f"{ext or '(no suffix)'!r}; expected .obj, .ply, .glb or .gltf")
    if not os.path.exists(name):
        raise InputError(f"{shown(name)}: cannot read the mesh: no such file")
    if os.path.isdir(name):
        raise InputError(f"{shown(name)}: cannot read the mesh: is a directory")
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
            loaded = trimesh.load(name, file_type=ext.lstrip("."), **kw)
    except InputError:
        raise
    except MemoryError as err:
        raise _mesh_error(name, "out of memory" + (f" ({err})" if str(err) else ""))
    except Exception as err:  # trimesh raises anything from ValueError to struct.error
        raise _mesh_error(name, f"{type(err).__name__}: {err}")

    try:
        parts = _parts(loaded)
    except Exception as err:
        raise _mesh_error(name, f"{type(err).__name__}: {err}")
    gltf = fmt in ("glb", "gltf")
    pos_list, face_list, offset = [], [], 0
    ext_xy = 0.0
    ext_z = 0.0
    for verts, faces, matrix in parts:
        v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(faces).reshape(-1, 3)
        if len(f) and not np.issubdtype(f.dtype, np.integer):
            raise _mesh_error(name, "face indices are not integers")
        f = f.astype(np.int64)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise _mesh_error(name, "face indices out of range")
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
        raise _mesh_error(name, "no triangles in the file")
    if not np.all(np.isfinite(pos)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(pos), axis=1)))
        raise _mesh_error(name, f"{bad} vertices have NaN/Inf coordinates")
    return LoadedMesh(path=name, format=fmt, positions=np.ascontiguousarray(pos),
                      faces=np.ascontiguousarray(faces), float32=gltf,
                      local_extent=ext_xy, local_z_extent=ext_z,
                      crs=declared_crs(name, fmt))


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
        what = {"PointCloud": "vertices only"}.get(type(loaded).__name__, type(loaded).__name__)
        raise ValueError(f"not a triangle mesh ({what}, no faces)")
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
            error_map: bool = False, frame=None, offset: float | None = None) -> Measurement:
    """Measure ``mesh`` against ``field`` at every sample (see the module docstring).

    ``frame`` and ``offset`` replace the field's own output frame and re-centring: a tile
    of a ``tiles`` output is measured against its window in the whole raster's frame,
    re-centred as the whole raster was (``heightmesh.tiled.measure_tile``)."""
    from .coords import frame_for
    from .evaluation import evaluate, evaluate_foreign, interpolate_mesh_at_samples, sample_errors
    from .gridmesh import GridMesh

    mirrored = False
    if not pixel_coords:
        if frame is None:
            # the raster's own frame failing is exit 3, --crs or --cell-size failing exit 2
            frame = frame_for(field.path or "input", field, crs)
        mirrored = bool(frame.mirrored)
    else:
        frame = None
    try:
        cr = grid_coordinates(mesh.positions[:, :2], field, frame, pixel_coords=pixel_coords)
    except ValueError as err:
        raise InputError(f"{shown(mesh.path)}: {err}") from err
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

        centred = _shifted(field, -(_offset(field) if offset is None else offset))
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


def crs_mismatch(m: Measurement, mesh: LoadedMesh) -> str | None:
    """A warning when the mesh file names a CRS other than the frame it is measured in."""
    if mesh.crs is None or m.frame is None or m.frame.output_crs is None:
        return None
    from .coords import parse_crs

    try:
        same = parse_crs(mesh.crs).equals(parse_crs(m.frame.output_crs), ignore_axis_order=True)
    except ValueError:
        return None
    if same:
        return None
    name = parse_crs(m.frame.output_crs).name
    return (f"{shown(mesh.path)} says its CRS is {mesh.crs[:60]!r}, but it is measured in "
            f"{name} (the DEM's output frame; --crs to choose another)")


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
        "mesh_crs": mesh.crs,
        "shape": [int(field.shape[0]), int(field.shape[1])],
    }
    if max_error is not None:
        out["max_error_bound"] = float(max_error)
        # a meshable sample with no mesh above it has no error to keep within the bound
        covered = out.get("coverage") is None or out["coverage"] >= 1.0
        out["bound_held"] = bool(covered and out["max_error"] is not None and out["max_error"]
                                 <= float(max_error) + bound_slack(field, max_error))
    return out
