"""Helpers every test module may share: files to read, meshes to check, the CLI to run.

    from helpers import assert_mesh_ok, run_cli, write_pgm, write_tif
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from heightmesh.gridmesh import GridMesh
from heightmesh.heightfield import HeightField
from heightmesh.meshcheck import check_mesh

#: ../shared/data beside the repository (absent on a user's clone: tests skip)
DATA_DIR = Path(__file__).resolve().parents[2] / "shared" / "data"

WS = [b" ", b"\t", b"\n", b"\x0b", b"\x0c", b"\r"]


def shared_data(name: str) -> Path:
    """A file of ../shared/data, or skip the test when it is not there."""
    p = DATA_DIR / name
    if not p.exists():
        pytest.skip(f"{p} not present (../shared/data is not part of the repository)")
    return p


# --------------------------------------------------------------------------- files

def pgm_bytes(arr, maxval, fmt="P5", seps=None, raster_sep=b"\n"):
    """Encode ``arr`` (rows, cols) as a PGM. ``seps``: three header separators (after magic,
    width, height); ``raster_sep``: the single delimiter after maxval (P5) / any (P2)."""
    arr = np.asarray(arr)
    rows, cols = arr.shape
    seps = seps or [b" ", b" ", b" "]
    head = (fmt.encode() + seps[0] + str(cols).encode() + seps[1] + str(rows).encode()
            + seps[2] + str(maxval).encode() + raster_sep)
    if fmt == "P5":
        body = arr.astype(np.uint8 if maxval < 256 else ">u2").tobytes()
    else:
        body = b"\n".join(b" ".join(str(int(v)).encode() for v in row) for row in arr) + b"\n"
    return head + body


def write_pgm(path, z, maxval=None, fmt="P2"):
    """Heights rounded to integers as a PGM (maxval: the largest height unless given)."""
    zi = np.asarray(np.round(z), dtype=np.int64)
    Path(path).write_bytes(pgm_bytes(zi, maxval or int(zi.max()), fmt=fmt))
    return path


def write_tif(path, arr, *, crs=None, transform=None, nodata=None, dtype=None, tiled=False,
              count=None, **kw):
    """A GeoTIFF of ``arr`` ((rows, cols) or (bands, rows, cols)), cast to ``dtype`` if given."""
    import rasterio

    arr = np.asarray(arr)
    if dtype is not None:
        arr = arr.astype(dtype)
    if arr.ndim == 2:
        arr = arr[None]
    profile = dict(driver="GTiff", height=arr.shape[1], width=arr.shape[2],
                   count=count or arr.shape[0], dtype=arr.dtype.name)
    if crs is not None:
        profile["crs"] = crs
    if transform is not None:
        profile["transform"] = transform
    if nodata is not None:
        profile["nodata"] = nodata
    if tiled:
        profile.update(tiled=True, blockxsize=16, blockysize=16)
    profile.update(kw)
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(arr)
    return path


def run_cli(*args, code=None, **kw):
    """Run ``heightmesh ARGS`` under click's CliRunner; with ``code``, assert the exit code."""
    from heightmesh.cli import main

    res = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, **kw)
    if code is not None:
        assert res.exit_code == code, (res.exit_code, res.output)
    return res


# --------------------------------------------------------------------------- meshes

def assert_mesh_ok(mesh: GridMesh, field: HeightField, max_error=None, bound_mask=None) -> None:
    """Run the full mesh checker and fail with every fault listed (the bound only where
    ``bound_mask`` is set, when given: ``--region``)."""
    faults = check_mesh(mesh, field, max_error=max_error, bound_mask=bound_mask)
    if faults:
        rows, cols = field.shape
        head = (f"mesh check failed: {len(faults)} fault(s) for a mesh of "
                f"{len(mesh.vertices)} vertices / {len(mesh.faces)} triangles on a "
                f"{rows}x{cols} field ({field.valid_samples} valid samples, "
                f"{int(np.count_nonzero(field.valid_cells()))} valid cells)"
                + (f", max_error={max_error}" if max_error is not None else ""))
        raise AssertionError(head + "\n  - " + "\n  - ".join(faults))


def two_triangles(rows: int, cols: int) -> GridMesh:
    """Two triangles over the whole rectangle (CCW in (col, -row)): where the
    completion starts from when there is no level mesh."""
    v = np.array([[0, 0], [rows - 1, 0], [rows - 1, cols - 1], [0, cols - 1]], dtype=np.int64)
    return GridMesh(v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64))


def full_grid_mesh(field: HeightField, diagonal: str = "main") -> GridMesh:
    """The full-resolution triangulation: 2 triangles per valid cell.

    diagonal "main" splits each cell along (r, c)-(r+1, c+1), "anti" along
    (r, c+1)-(r+1, c). Only samples that are a corner of a valid cell become
    vertices, in row-major order. Faces are CCW in (col, -row).
    """
    rows, cols = field.shape
    vc = field.valid_cells()
    idx = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
    i, j = np.nonzero(vc)
    a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
    # a top-left, b bottom-left, c bottom-right, d top-right: a->b->c is CCW in (col, -row)
    if diagonal == "main":
        f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    else:
        f = np.concatenate([np.stack([a, b, d], 1), np.stack([b, c, d], 1)])
    used = np.unique(f)
    remap = np.full(rows * cols, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts = np.stack(np.divmod(used, cols), axis=1).astype(np.int64)
    return GridMesh(verts, remap[f].reshape(-1, 3))


def grid_vertices(rows, cols):
    """Every sample (row, col), row-major."""
    r, c = np.mgrid[0:rows, 0:cols]
    return np.column_stack([r.ravel(), c.ravel()]).astype(np.int64)


def grid_faces(rows, cols):
    """Two triangles per cell over :func:`grid_vertices`, CCW in (col, -row)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a = idx[:-1, :-1].ravel()  # (r, c)
    b = idx[:-1, 1:].ravel()  # (r, c+1)
    d = idx[1:, :-1].ravel()  # (r+1, c)
    e = idx[1:, 1:].ravel()  # (r+1, c+1)
    return np.concatenate([np.column_stack([a, d, b]), np.column_stack([b, d, e])]).astype(np.int64)


def delaunay_mesh(rows, cols, rc) -> GridMesh:
    """Delaunay (matplotlib's qhull) of grid samples rc (k, 2) plus the corners, CCW."""
    import matplotlib.tri as mtri

    pts = {tuple(map(int, p)) for p in rc}
    pts |= {(0, 0), (0, cols - 1), (rows - 1, 0), (rows - 1, cols - 1)}
    v = np.array(sorted(pts), dtype=np.int64)
    f = mtri.Triangulation(v[:, 1].astype(float), -v[:, 0].astype(float)).triangles.astype(np.int64)
    a = GridMesh(v, f).signed_area2()
    f = f[a != 0]
    a = a[a != 0]
    f[a < 0] = f[a < 0][:, ::-1]
    return GridMesh(v, f)


def assert_written_mesh_ok(dem, mesh_path, max_error=None, **read_kw) -> dict:
    """Read a mesh file back and measure it against its DEM with the exact evaluator
    (``heightmesh eval``'s path): every vertex a sample, full coverage, no degenerate,
    downward, non-manifold, duplicate or unreferenced element, the bound held; the
    writer-independent checker agrees. Returns the measurement summary."""
    from heightmesh.measure import load_mesh, measure
    from heightmesh.meshcheck import check_arrays
    from heightmesh.readers import read

    field = read(dem, **read_kw)
    loaded = load_mesh(mesh_path)
    m = measure(field, loaded)
    s = m.summary
    assert m.exact, f"{mesh_path}: vertices are not the DEM's samples"
    assert s["coverage"] == 1.0, (mesh_path, s["coverage"])
    for k in ("degenerate_triangles", "downward_triangles", "nonmanifold_edges",
              "duplicate_vertices", "unreferenced_vertices", "nodata_covered"):
        assert s[k] == 0, (mesh_path, k, s[k])
    if max_error is not None:
        assert s["max_error"] <= max_error * (1 + 1e-9) + 1e-9, (mesh_path, s["max_error"])
    faults = check_arrays(loaded.positions, loaded.faces)
    assert not faults, (mesh_path, faults)
    return s


ROOT = Path(__file__).resolve().parent.parent
GLTF_VALIDATE_JS = ROOT / "tests" / "gltf_validate.js"


def gltf_validator_missing() -> str | None:
    """Why the Khronos glTF-Validator cannot run here (None when it can)."""
    if shutil.which("node") is None:
        return "node is not installed"
    if not (ROOT / "node_modules" / "gltf-validator").is_dir():
        return "node_modules/gltf-validator missing (run npm install)"
    return None


def run_gltf_validator(path, timeout=120) -> tuple[int, dict]:
    """The validator's exit status and JSON report on one glTF/GLB file."""
    proc = subprocess.run(["node", str(GLTF_VALIDATE_JS), str(path)], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout, check=False)
    assert proc.returncode in (0, 1), proc.stderr
    return proc.returncode, json.loads(proc.stdout)
