"""The one exact evaluator: vertical error of a grid mesh at every grid sample.

Every vertex of a :class:`~heightmesh.gridmesh.GridMesh` is an integer grid sample
(row, col), so a triangle can be rasterised over the samples it covers with
exact integer edge functions. Coverage is inclusive of edges and vertices.

Interpolation is linear within each triangle and made *canonical* on shared
features, so a sample gets bit-for-bit the same value from every triangle that
covers it:

* at a vertex: the vertex height itself;
* on an edge: ``za + (zb - za) * (t_num / t_den)`` with ``a`` the edge's
  lexicographically smaller endpoint and ``t`` an exact integer ratio along it;
* strictly inside: ``z0 + (w1 (z1 - z0) + w2 (z2 - z0)) / A`` in float64 with
  integer barycentric weights (exact on a constant triangle), the vertices
  taken in (row, col) order so the value does not depend on how a face is
  rotated or which face is rasterised first.

Errors are vertical, |interp - z|, in the raster's own grid (contract,
"Coordinates"). Invalid samples hold NaN in ``field.z`` and are never counted
as errors; a triangle that covers one is counted in ``nodata_covered``.

Foreign meshes (another tool's output, vertices anywhere in the grid plane)
go through :func:`interpolate_mesh_at_samples` / :func:`evaluate_foreign`,
which use float barycentrics with a small tolerance.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from .jit import helper, kernel

__all__ = [
    "ErrorMap",
    "sample_errors",
    "evaluate",
    "triangle_max_errors",
    "tri_max_error_kernel",
    "interpolate_mesh_at_samples",
    "evaluate_foreign",
    "summarize",
]


# --------------------------------------------------------------------------
# numba kernels (integer vertices)
# --------------------------------------------------------------------------

@helper(inline="always")
def _edge_interp(za, zb, ra, ca, rb, cb, r, c):
    """Height at integer sample (r, c) on segment a-b, canonical in (a, b) order."""
    # order endpoints lexicographically so both triangles sharing the edge agree
    if (rb < ra) or (rb == ra and cb < ca):
        ra, ca, rb, cb = rb, cb, ra, ca
        za, zb = zb, za
    dr = rb - ra
    dc = cb - ca
    num = (r - ra) * dr + (c - ca) * dc
    den = dr * dr + dc * dc
    return za + (zb - za) * (num / den)


@helper(inline="always")
def _interp(z0, z1, z2, r0, c0, r1, c1, r2, c2, w0, w1, w2, area, r, c):
    """Linear interpolation at (r, c) given non-negative integer weights."""
    if w0 == 0:
        if w1 == 0:
            return z2
        if w2 == 0:
            return z1
        return _edge_interp(z1, z2, r1, c1, r2, c2, r, c)
    if w1 == 0:
        if w2 == 0:
            return z0
        return _edge_interp(z2, z0, r2, c2, r0, c0, r, c)
    if w2 == 0:
        return _edge_interp(z0, z1, r0, c0, r1, c1, r, c)
    # relative to the first vertex: a constant or an exact plane stays exact
    return z0 + (w1 * (z1 - z0) + w2 * (z2 - z0)) / area


@helper(inline="always")
def _span(alpha, beta, lo, hi):
    """Narrow [lo, hi] to the integer c with alpha*c + beta >= 0."""
    if alpha > 0:
        # c >= ceil(-beta / alpha)
        m = -((beta) // alpha)
        if m > lo:
            lo = m
    elif alpha < 0:
        # c <= floor(beta / -alpha)
        m = beta // (-alpha)
        if m < hi:
            hi = m
    else:
        if beta < 0:
            hi = lo - 1
    return lo, hi


@helper(inline="always")
def _edges(r, s, r0, c0, r1, c1, r2, c2):
    """A triangle's edge functions w0 = E(v1, v2, p), w1 = E(v2, v0, p),
    w2 = E(v0, v1, p) (times ``s``) on row ``r``, as a*c + b along the row:
    (a0, b0, a1, b1, a2, b2). A row down, each b changes by -s times its edge's
    column extent (c2 - c1, c0 - c2, c1 - c0)."""
    a0 = s * (r2 - r1)
    b0 = s * (-(r2 - r1) * c1 - (c2 - c1) * (r - r1))
    a1 = s * (r0 - r2)
    b1 = s * (-(r0 - r2) * c2 - (c0 - c2) * (r - r2))
    a2 = s * (r1 - r0)
    b2 = s * (-(r1 - r0) * c0 - (c1 - c0) * (r - r0))
    return a0, b0, a1, b1, a2, b2


@helper(inline="always")
def _row(r, s, r0, c0, r1, c1, r2, c2, lo, hi):
    """Row ``r`` of a triangle: its edge functions (:func:`_edges`) and the columns
    [lo, hi] where all three are >= 0 (the samples the triangle covers on that row)."""
    a0, b0, a1, b1, a2, b2 = _edges(r, s, r0, c0, r1, c1, r2, c2)
    lo, hi = _span(a0, b0, lo, hi)
    lo, hi = _span(a1, b1, lo, hi)
    lo, hi = _span(a2, b2, lo, hi)
    return a0, b0, a1, b1, a2, b2, lo, hi


@helper(inline="always")
def _less(ra, ca, rb, cb):
    return ra < rb or (ra == rb and ca < cb)


@helper(inline="always")
def _sort3(r0, c0, z0, r1, c1, z1, r2, c2, z2):
    """The three vertices in (row, col) order, so results do not depend on
    which vertex a face lists first."""
    if _less(r1, c1, r0, c0):
        r0, c0, z0, r1, c1, z1 = r1, c1, z1, r0, c0, z0
    if _less(r2, c2, r1, c1):
        r1, c1, z1, r2, c2, z2 = r2, c2, z2, r1, c1, z1
        if _less(r1, c1, r0, c0):
            r0, c0, z0, r1, c1, z1 = r1, c1, z1, r0, c0, z0
    return r0, c0, z0, r1, c1, z1, r2, c2, z2


@helper
def _setup(r0, c0, r1, c1, r2, c2):
    # E(a, b, p) = (rb - ra) * (pc - ca) - (cb - ca) * (pr - ra)
    area = (r1 - r0) * (c2 - c0) - (c1 - c0) * (r2 - r0)
    s = 1
    if area < 0:
        s = -1
        area = -area
    return area, s


@kernel
def tri_max_error_kernel(z, r0, c0, r1, c1, r2, c2):
    """Max vertical error of one triangle over the grid samples it covers.

    z : (rows, cols) float64, NaN at invalid samples (they are skipped).
    Vertices are integer (row, col) samples. Edges and vertices are included.
    Returns (err, row, col) of the worst sample (ties: lowest row, then col);
    (0.0, -1, -1) when the triangle covers no valid sample or is degenerate.
    Samples outside the grid are ignored; a vertex outside the grid or on an
    invalid sample makes every interpolated value NaN, so they are skipped too.
    """
    r0 = np.int64(r0)
    c0 = np.int64(c0)
    r1 = np.int64(r1)
    c1 = np.int64(c1)
    r2 = np.int64(r2)
    c2 = np.int64(c2)
    rows, cols = z.shape
    best = 0.0
    br = -1
    bc = -1
    area, s = _setup(r0, c0, r1, c1, r2, c2)
    if area == 0:
        return best, br, bc
    z0 = _zat(z, r0, c0)
    z1 = _zat(z, r1, c1)
    z2 = _zat(z, r2, c2)
    r0, c0, z0, r1, c1, z1, r2, c2, z2 = _sort3(r0, c0, z0, r1, c1, z1, r2, c2, z2)
    area, s = _setup(r0, c0, r1, c1, r2, c2)
    rmin = max(min(r0, r1, r2), 0)
    rmax = min(max(r0, r1, r2), rows - 1)
    cmin0 = max(min(c0, c1, c2), 0)
    cmax0 = min(max(c0, c1, c2), cols - 1)
    for r in range(rmin, rmax + 1):
        a0, b0, a1, b1, a2, b2, lo, hi = _row(r, s, r0, c0, r1, c1, r2, c2, cmin0,
                                               cmax0)
        for c in range(lo, hi + 1):
            zc = z[r, c]
            if zc != zc:
                continue
            w0 = a0 * c + b0
            w1 = a1 * c + b1
            w2 = a2 * c + b2
            v = _interp(z0, z1, z2, r0, c0, r1, c1, r2, c2, w0, w1, w2, area, r, c)
            e = abs(v - zc)
            if e > best:
                best = e
                br = r
                bc = c
            elif br < 0 and e == e:
                best = e
                br = r
                bc = c
    return best, br, bc


@helper(inline="always")
def _zat(z, r, c):
    rows, cols = z.shape
    if r < 0 or c < 0 or r >= rows or c >= cols:
        return np.nan
    return z[r, c]


@kernel
def _tri_max_errors(z, verts, faces):
    m = faces.shape[0]
    err = np.zeros(m, dtype=np.float64)
    ar = np.full(m, -1, dtype=np.int64)
    ac = np.full(m, -1, dtype=np.int64)
    for t in range(m):
        i0 = faces[t, 0]
        i1 = faces[t, 1]
        i2 = faces[t, 2]
        e, r, c = tri_max_error_kernel(
            z, verts[i0, 0], verts[i0, 1], verts[i1, 0], verts[i1, 1],
            verts[i2, 0], verts[i2, 1])
        err[t] = e
        ar[t] = r
        ac[t] = c
    return err, ar, ac


@kernel
def _vertex_heights(z, verts):
    """Each vertex's height (NaN off the grid)."""
    vz = np.empty(verts.shape[0], dtype=np.float64)
    for i in range(verts.shape[0]):
        vz[i] = _zat(z, verts[i, 0], verts[i, 1])
    return vz


@kernel(nogil=True)
def rasterise_window(vr, vc, vz, faces, wr0, wc0, interp, covered):
    """Interpolate every non-degenerate face over the samples of one window (its
    origin (wr0, wc0), its shape interp's), with the canonical rule above; vertex
    heights given (``vz``), so a mesh can be measured against a raster read window
    by window (heightmesh.lod). The whole grid is the window at (0, 0)."""
    h, w = interp.shape
    wr1 = wr0 + h - 1
    wc1 = wc0 + w - 1
    for t in range(faces.shape[0]):
        i0 = faces[t, 0]
        i1 = faces[t, 1]
        i2 = faces[t, 2]
        r0 = vr[i0]
        c0 = vc[i0]
        r1 = vr[i1]
        c1 = vc[i1]
        r2 = vr[i2]
        c2 = vc[i2]
        if max(r0, r1, r2) < wr0 or min(r0, r1, r2) > wr1:
            continue
        if max(c0, c1, c2) < wc0 or min(c0, c1, c2) > wc1:
            continue
        r0, c0, z0, r1, c1, z1, r2, c2, z2 = _sort3(r0, c0, vz[i0], r1, c1, vz[i1],
                                                    r2, c2, vz[i2])
        area, s = _setup(r0, c0, r1, c1, r2, c2)
        if area == 0:
            continue
        rmin = max(min(r0, r1, r2), wr0)
        rmax = min(max(r0, r1, r2), wr1)
        cmin0 = max(min(c0, c1, c2), wc0)
        cmax0 = min(max(c0, c1, c2), wc1)
        for r in range(rmin, rmax + 1):
            a0, b0, a1, b1, a2, b2, lo, hi = _row(r, s, r0, c0, r1, c1, r2, c2, cmin0,
                                                   cmax0)
            for c in range(lo, hi + 1):
                w0 = a0 * c + b0
                w1 = a1 * c + b1
                w2 = a2 * c + b2
                interp[r - wr0, c - wc0] = _interp(z0, z1, z2, r0, c0, r1, c1, r2, c2,
                                                   w0, w1, w2, area, r, c)
                covered[r - wr0, c - wc0] = True


# --------------------------------------------------------------------------
# numba kernel (float vertices, foreign meshes)
# --------------------------------------------------------------------------

@kernel
def _rasterise_float(cr, h, faces, rows, cols, tol, interp, covered):
    for t in range(faces.shape[0]):
        i0 = faces[t, 0]
        i1 = faces[t, 1]
        i2 = faces[t, 2]
        x0 = cr[i0, 0]
        y0 = cr[i0, 1]
        x1 = cr[i1, 0]
        y1 = cr[i1, 1]
        x2 = cr[i2, 0]
        y2 = cr[i2, 1]
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if not (abs(area) > 1e-12):  # also rejects NaN coordinates
            continue
        z0 = h[i0]
        z1 = h[i1]
        z2 = h[i2]
        ymin = min(y0, y1, y2) - tol
        ymax = max(y0, y1, y2) + tol
        xmin = min(x0, x1, x2) - tol
        xmax = max(x0, x1, x2) + tol
        rlo = max(int(np.ceil(ymin)), 0)
        rhi = min(int(np.floor(ymax)), rows - 1)
        clo = max(int(np.ceil(xmin)), 0)
        chi = min(int(np.floor(xmax)), cols - 1)
        inv = 1.0 / area
        for r in range(rlo, rhi + 1):
            for c in range(clo, chi + 1):
                # barycentrics of (x, y) = (c, r)
                b0 = ((x1 - c) * (y2 - r) - (y1 - r) * (x2 - c)) * inv
                b1 = ((x2 - c) * (y0 - r) - (y2 - r) * (x0 - c)) * inv
                b2 = 1.0 - b0 - b1
                if b0 >= -tol and b1 >= -tol and b2 >= -tol:
                    if not covered[r, c]:
                        interp[r, c] = b0 * z0 + b1 * z1 + b2 * z2
                        covered[r, c] = True


@kernel
def _summary_kernel(interp, covered, z, valid, all_valid):
    """One pass over the grid: error statistics and sample counts.

    Sums run per row, then over rows, to keep the rounding small on big grids.
    ``all_valid``: every sample is valid, so each is a corner of a valid cell when
    the grid has two rows and two columns (no look at the neighbours).
    """
    rows, cols = z.shape
    every_meshable = all_valid and rows >= 2 and cols >= 2
    n = 0
    best = -1.0
    br = -1
    bc = -1
    total = 0.0
    total2 = 0.0
    unmeshed = 0
    nodata = 0
    nan_interp = 0
    meshable = 0
    meshable_cov = 0
    for r in range(rows):
        rs = 0.0
        rs2 = 0.0
        for c in range(cols):
            cv = covered[r, c]
            if not valid[r, c]:
                if cv:
                    nodata += 1
                continue
            if not cv:
                unmeshed += 1
            # meshable: a corner of at least one valid cell
            ok = every_meshable
            if not ok:
                for dr in (-1, 0):
                    for dc in (-1, 0):
                        r0 = r + dr
                        c0 = c + dc
                        if r0 >= 0 and c0 >= 0 and r0 + 1 < rows and c0 + 1 < cols:
                            if (valid[r0, c0] and valid[r0 + 1, c0] and valid[r0, c0 + 1]
                                    and valid[r0 + 1, c0 + 1]):
                                ok = True
            if ok:
                meshable += 1
                if cv:
                    meshable_cov += 1
            if cv:
                v = interp[r, c]
                if not np.isfinite(v):
                    nan_interp += 1
                    continue
                e = abs(v - z[r, c])
                n += 1
                rs += e
                rs2 += e * e
                if e > best:
                    best = e
                    br = r
                    bc = c
        total += rs
        total2 += rs2
    return (n, best, br, bc, total, total2, unmeshed, nodata, nan_interp,
            meshable, meshable_cov)


# --------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------

@dataclass
class ErrorMap:
    """Per-sample interpolation of a mesh and its vertical error.

    interp : (rows, cols) float64, NaN where no triangle covers the sample.
    covered : (rows, cols) bool, True where some non-degenerate triangle covers it.
    z, valid : the field's heights and mask.
    """

    interp: np.ndarray
    covered: np.ndarray
    z: np.ndarray
    valid: np.ndarray

    @property
    def meshed(self) -> np.ndarray:
        """Valid samples covered by the mesh with a finite interpolated value."""
        return self.covered & self.valid & np.isfinite(self.interp)

    @property
    def error(self) -> np.ndarray:
        """|interp - z| at meshed samples, NaN elsewhere."""
        e = np.abs(self.interp - self.z)
        e[~self.meshed] = np.nan
        return e

    @property
    def meshable(self) -> np.ndarray:
        """Valid samples that are a corner of at least one valid cell."""
        v = self.valid
        cells = v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]
        m = np.zeros_like(v)
        m[:-1, :-1] |= cells
        m[1:, :-1] |= cells
        m[:-1, 1:] |= cells
        m[1:, 1:] |= cells
        return m

    def summary(self) -> dict[str, Any]:
        """JSON-safe statistics (see :func:`evaluate`)."""
        (n, best, br, bc, total, total2, unmeshed, nodata, nan_interp, n_meshable,
         meshable_cov) = _summary_kernel(
            np.ascontiguousarray(self.interp, dtype=np.float64),
            np.ascontiguousarray(self.covered, dtype=np.bool_),
            np.ascontiguousarray(self.z, dtype=np.float64),
            np.ascontiguousarray(self.valid, dtype=np.bool_), bool(np.all(self.valid)))
        out: dict[str, Any] = {}
        if n:
            out["max_error"] = float(best)
            out["rms_error"] = float(np.sqrt(total2 / n))
            out["mean_error"] = float(total / n)
            out["worst"] = {"row": int(br), "col": int(bc), "error": float(best)}
        else:
            out["max_error"] = 0.0
            out["rms_error"] = 0.0
            out["mean_error"] = 0.0
            out["worst"] = None
        out["meshed_samples"] = int(n)
        out["unmeshed_samples"] = int(unmeshed)
        out["nodata_covered"] = int(nodata)
        out["nan_interpolated"] = int(nan_interp)
        out["coverage"] = float(meshable_cov) / n_meshable if n_meshable else 1.0
        return out


def summarize(error_map: ErrorMap) -> dict[str, Any]:
    return error_map.summary()


def _field_arrays(field) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(field.z, dtype=np.float64)
    valid = np.asarray(field.valid, dtype=bool)
    if not np.all(valid == np.isfinite(z)):
        # keep the one rule every kernel relies on: NaN exactly at invalid samples
        z = z.copy()
        z[~valid] = np.nan
        valid = valid & np.isfinite(z)
    return np.ascontiguousarray(z), valid


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    # (no copy of arrays that are int64 already: the final mesh's are)
    verts = np.ascontiguousarray(np.asarray(mesh.vertices).reshape(-1, 2).astype(np.int64, copy=False))
    faces = np.ascontiguousarray(np.asarray(mesh.faces).reshape(-1, 3).astype(np.int64, copy=False))
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise ValueError("mesh faces index vertices out of range")
    return verts, faces


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------

PARALLEL_FACES = 16384  # meshes measured in two row bands at once (fewer: one pass)


def sample_errors(mesh, field) -> ErrorMap:
    """Rasterise every triangle of ``mesh`` over the grid and interpolate (a large
    mesh in two row bands at once when numba may use two threads or more)."""
    z, valid = _field_arrays(field)
    verts, faces = _mesh_arrays(mesh)
    interp = np.full(z.shape, np.nan, dtype=np.float64)
    covered = np.zeros(z.shape, dtype=np.bool_)
    if len(faces):
        vz = _vertex_heights(z, verts)
        vr = np.ascontiguousarray(verts[:, 0])
        vc = np.ascontiguousarray(verts[:, 1])
        if len(faces) >= PARALLEL_FACES and z.shape[0] >= 2 and numba.get_num_threads() >= 2:
            # two row bands, one on another thread: a sample's value does not depend
            # on the band it is worked out in (the rule above is the face's own)
            from .threads import thread_pool

            h = z.shape[0] // 2
            lower = thread_pool(1, "evaluation").submit(rasterise_window, vr, vc, vz, faces, h,
                                                        0, interp[h:], covered[h:])
            try:
                rasterise_window(vr, vc, vz, faces, 0, 0, interp[:h], covered[:h])
            finally:
                lower.result()
        else:
            rasterise_window(vr, vc, vz, faces, 0, 0, interp, covered)
    return ErrorMap(interp=interp, covered=covered, z=z, valid=valid)


def triangle_max_errors(mesh, field) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-triangle max error (m,) float64 and its worst sample (row, col) int64.

    Triangles covering no valid sample (or degenerate ones) get 0.0 at (-1, -1).
    ``max(err)`` equals ``evaluate(mesh, field)["max_error"]``.
    """
    z, _ = _field_arrays(field)
    verts, faces = _mesh_arrays(mesh)
    if not len(faces):
        return (np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    return _tri_max_errors(z, verts, faces)


def _vertices_on_samples(mesh, field) -> bool:
    v = np.asarray(mesh.vertices)
    if v.ndim != 2 or v.shape[1] != 2:
        return False
    if len(v) == 0:
        return True
    rows, cols = field.shape
    r, c = v[:, 0].astype(np.int64), v[:, 1].astype(np.int64)
    if (r.min() < 0 or c.min() < 0 or r.max() >= rows or c.max() >= cols):
        return False
    return bool(np.all(np.asarray(field.valid)[r, c]))


def evaluate(mesh, field) -> dict[str, Any]:
    """Summary of the exact vertical error of a GridMesh on ``field``.

    Keys: max_error, rms_error, mean_error, worst {row, col, error} (None when
    nothing is meshed), meshed_samples, unmeshed_samples, nodata_covered,
    nan_interpolated, coverage, vertices, triangles, vertices_on_samples,
    degenerate_triangles, downward_triangles, nonmanifold_edges,
    duplicate_vertices, unreferenced_vertices. All values are JSON-safe.
    """
    from .meshcheck import topology_counts

    out = sample_errors(mesh, field).summary()
    verts, faces = _mesh_arrays(mesh)
    uv = np.stack([verts[:, 1], -verts[:, 0]], axis=1) if len(verts) else np.zeros((0, 2), np.int64)
    out["vertices"] = int(len(verts))
    out["triangles"] = int(len(faces))
    out["vertices_on_samples"] = _vertices_on_samples(mesh, field)
    out.update(topology_counts(uv, faces))
    return out


def interpolate_mesh_at_samples(vertices_colrow_float, heights, faces, shape,
                                tol: float = 1e-9, return_covered: bool = False):
    """Interpolate a mesh with float vertices (col, row) at every grid sample.

    vertices_colrow_float : (n, 2) float, grid units (col, row) -- sample (r, c)
        sits at (c, r). heights : (n,). faces : (m, 3) int. shape : (rows, cols).
    Samples within ``tol`` (in barycentric units) of an edge count as covered;
    a sample covered by several triangles takes the first one's value.
    Returns interp (rows, cols) float64, NaN where uncovered (and ``covered``
    too when ``return_covered``).
    """
    rows, cols = int(shape[0]), int(shape[1])
    cr = np.ascontiguousarray(np.asarray(vertices_colrow_float, dtype=np.float64).reshape(-1, 2))
    h = np.ascontiguousarray(np.asarray(heights, dtype=np.float64).reshape(-1))
    f = np.ascontiguousarray(np.asarray(faces).reshape(-1, 3).astype(np.int64))
    if len(h) != len(cr):
        raise ValueError("heights and vertices differ in length")
    if len(f) and (f.min() < 0 or f.max() >= len(cr)):
        raise ValueError("mesh faces index vertices out of range")
    interp = np.full((rows, cols), np.nan, dtype=np.float64)
    covered = np.zeros((rows, cols), dtype=np.bool_)
    if len(f):
        _rasterise_float(cr, h, f, rows, cols, float(tol), interp, covered)
    if return_covered:
        return interp, covered
    return interp


def evaluate_foreign(vertices_colrow_float, heights, faces, field, *,
                     mirrored: bool = False, tol: float = 1e-9,
                     pos_tol: float = 1e-3, height_tol: float | None = None
                     ) -> dict[str, Any]:
    """Same summary keys as :func:`evaluate` for a mesh whose vertices are floats.

    vertices_colrow_float are (col, row) in grid units. ``mirrored``: the
    mesh's own frame is mirrored relative to (col, -row) (e.g. a south-up
    transform), so "upward" means clockwise in (col, -row).
    ``vertices_on_samples`` is True when every vertex lies within ``pos_tol``
    grid units of a valid sample and its height is within ``height_tol``
    (default 1e-6 of the largest |height|, at least 1e-6) of that sample's.
    """
    from .meshcheck import topology_counts

    z, valid = _field_arrays(field)
    cr = np.asarray(vertices_colrow_float, dtype=np.float64).reshape(-1, 2)
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    f = np.asarray(faces).reshape(-1, 3).astype(np.int64)
    interp, covered = interpolate_mesh_at_samples(cr, h, f, z.shape, tol=tol,
                                                  return_covered=True)
    out = ErrorMap(interp=interp, covered=covered, z=z, valid=valid).summary()
    out["vertices"] = int(len(cr))
    out["triangles"] = int(len(f))
    # vertices on samples
    on = True
    if len(cr):
        if not np.all(np.isfinite(cr)) or not np.all(np.isfinite(h)):
            on = False
        else:
            ri = np.rint(cr[:, 1])
            ci = np.rint(cr[:, 0])
            if (np.max(np.abs(ri - cr[:, 1])) > pos_tol or np.max(np.abs(ci - cr[:, 0])) > pos_tol
                    or ri.min() < 0 or ci.min() < 0
                    or ri.max() > z.shape[0] - 1 or ci.max() > z.shape[1] - 1):
                on = False
            else:
                ri = ri.astype(np.int64)
                ci = ci.astype(np.int64)
                if not np.all(valid[ri, ci]):
                    on = False
                else:
                    ht = height_tol
                    if ht is None:
                        ht = 1e-6 * max(1.0, float(np.max(np.abs(h))))
                    on = bool(np.max(np.abs(z[ri, ci] - h)) <= ht)
    out["vertices_on_samples"] = bool(on)
    uv = np.stack([cr[:, 0], -cr[:, 1]], axis=1) if len(cr) else np.zeros((0, 2))
    if mirrored:
        uv = uv * np.array([1.0, -1.0])
    out.update(topology_counts(uv, f))
    return out
