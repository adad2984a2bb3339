"""The full mesh checker (reliability notes, section 5: M1-M9).

:func:`check_mesh` checks a :class:`~heightmesh.gridmesh.GridMesh` against its
height field in the raster's own grid, with exact integer arithmetic for
everything topological and geometric. The optional error bound is recomputed
by brute force with plain numpy barycentrics, independently of
``heightmesh.evaluate`` (this module never imports it).

:func:`check_arrays` checks a written mesh in world coordinates.

Both return a list of fault strings; an empty list means the mesh is fine.
Each string starts with a stable kind (``"downward triangles: ..."``) and
names the first few offending indices.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

__all__ = ["check_mesh", "check_arrays", "topology_counts", "brute_force_max_error",
           "FAULT_KINDS"]

FAULT_KINDS = (
    "bad vertex array",
    "bad face array",
    "vertices off the grid",
    "vertices on invalid samples",
    "non-finite vertex heights",
    "non-finite positions",
    "face indices out of range",
    "degenerate triangles",
    "downward triangles",
    "duplicate triangles",
    "duplicate vertices",
    "unreferenced vertices",
    "non-manifold edges",
    "edges traversed twice in the same direction",
    "area mismatch",
    "triangles cover invalid cells",
    "valid cells not covered once",
    "max error exceeded",
)

_SHOW = 5  # how many offending indices a fault string names
_LIMIT = 1 << 20  # sample points per vectorised batch


def _first(idx, n=_SHOW) -> str:
    idx = np.asarray(idx).ravel()
    s = ", ".join(str(int(i)) for i in idx[:n])
    if len(idx) > n:
        s += ", ..."
    return s


def _index_faults(faces: np.ndarray, n: int, faults: list[str]) -> bool:
    """Add the fault of faces indexing vertices outside 0..n-1; True when there is one."""
    bad_idx = np.flatnonzero(np.any((faces < 0) | (faces >= n), axis=1)) if len(faces) else []
    if len(bad_idx):
        faults.append(f"face indices out of range: {len(bad_idx)} faces index vertices "
                      f"outside 0..{n - 1} (faces {_first(bad_idx)})")
    return bool(len(bad_idx))


def _cells(rows, cols, n=_SHOW) -> str:
    s = ", ".join(f"({int(r)}, {int(c)})" for r, c in zip(rows[:n], cols[:n]))
    if len(rows) > n:
        s += ", ..."
    return s


# --------------------------------------------------------------------------
# topology shared by both checkers (and by evaluate's counts)
# --------------------------------------------------------------------------

def _edge_faults(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges used by > 2 faces, directed edges used twice.

    Returns (bad_undirected_keys, bad_directed_keys, faces_touching_bad).
    Keys are a * n + b.
    """
    m = len(faces)
    if m == 0:
        e = np.zeros(0, np.int64)
        return e, e, e
    f = faces.astype(np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    fid = np.tile(np.arange(m, dtype=np.int64), 3)
    nn = np.int64(max(n, 1))
    directed = a * nn + b
    undirected = np.minimum(a, b) * nn + np.maximum(a, b)
    du, dc = np.unique(directed, return_counts=True)
    uu, uc = np.unique(undirected, return_counts=True)
    bad_d = du[dc > 1]
    bad_u = uu[uc > 2]
    touching = np.unique(fid[np.isin(directed, bad_d) | np.isin(undirected, bad_u)])
    return bad_u, bad_d, touching


def _signed_area2(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p0, p1, p2 = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    return ((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
            - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]))


def topology_counts(uv, faces, eps_area2: float = 2e-9) -> dict[str, int]:
    """Counts for ``eval --json``: degenerate_triangles, downward_triangles,
    nonmanifold_edges, duplicate_vertices, unreferenced_vertices.

    uv : (n, 2) positions in a frame where counter-clockwise is upward, e.g.
    (col, -row). Integer uv is judged exactly (zero area = degenerate); float
    uv is degenerate when |2 * area| <= ``eps_area2`` (grid units: a cell is 1).
    Faces indexing out of range count as degenerate.
    """
    uv = np.asarray(uv)
    f = np.asarray(faces).reshape(-1, 3).astype(np.int64)
    n = len(uv)
    out = dict(degenerate_triangles=0, downward_triangles=0, nonmanifold_edges=0,
               duplicate_vertices=0, unreferenced_vertices=0)
    inrange = np.all((f >= 0) & (f < n), axis=1) if len(f) else np.zeros(0, bool)
    fv = f[inrange]
    repeated = (fv[:, 0] == fv[:, 1]) | (fv[:, 1] == fv[:, 2]) | (fv[:, 0] == fv[:, 2])
    if len(fv):
        a2 = _signed_area2(uv, fv)
        if np.issubdtype(uv.dtype, np.integer):
            flat = a2 == 0
        else:
            flat = ~(np.abs(a2) > eps_area2)
        degen = repeated | flat
        out["degenerate_triangles"] = int(np.count_nonzero(degen) + np.count_nonzero(~inrange))
        out["downward_triangles"] = int(np.count_nonzero(~degen & (a2 < 0)))
        bad_u, bad_d, _ = _edge_faults(fv, n)
        # one edge is non-manifold if over-used or traversed twice one way
        und_of_d = np.minimum(bad_d // max(n, 1), bad_d % max(n, 1)) * max(n, 1) + \
            np.maximum(bad_d // max(n, 1), bad_d % max(n, 1))
        out["nonmanifold_edges"] = int(len(np.union1d(bad_u, und_of_d)))
    else:
        out["degenerate_triangles"] = int(np.count_nonzero(~inrange))
    if n:
        out["duplicate_vertices"] = int(n - _row_groups(uv)[1])
        used = np.zeros(n, bool)
        used[fv.ravel()] = True
        out["unreferenced_vertices"] = int(np.count_nonzero(~used))
    return out


def _row_groups(a: np.ndarray) -> tuple[np.ndarray, int]:
    """For the rows of a 2-D array: a bool mask of rows equal to some other row,
    and the number of distinct rows (faster than np.unique(axis=0))."""
    n = len(a)
    if n == 0:
        return np.zeros(0, bool), 0
    order = np.lexsort(a.T[::-1])
    s = a[order]
    same = np.all(s[1:] == s[:-1], axis=1)
    rep = np.zeros(n, bool)
    rep[1:] |= same
    rep[:-1] |= same
    mask = np.zeros(n, bool)
    mask[order] = rep
    return mask, int(n - np.count_nonzero(same))


def _common_faults(verts_key: np.ndarray, faces: np.ndarray, n: int) -> list[str]:
    """Duplicate vertices/faces, unreferenced vertices, non-manifold edges."""
    faults = []
    if n:
        mask, distinct = _row_groups(verts_key)
        dup = np.flatnonzero(mask)
        if len(dup):
            faults.append(f"duplicate vertices: {int(n - distinct)} vertices repeat the "
                          f"position of another (vertices {_first(dup)})")
        used = np.zeros(n, bool)
        used[faces.ravel()] = True
        unref = np.flatnonzero(~used)
        if len(unref):
            faults.append(f"unreferenced vertices: {len(unref)} vertices are in no "
                          f"triangle (vertices {_first(unref)})")
    if len(faces):
        mask, _ = _row_groups(np.sort(faces, axis=1))
        dupf = np.flatnonzero(mask)
        if len(dupf):
            faults.append(f"duplicate triangles: {len(dupf)} triangles share their three "
                          f"vertices with another (faces {_first(dupf)})")
        bad_u, bad_d, _ = _edge_faults(faces, n)
        nn = max(n, 1)
        if len(bad_u):
            pairs = ", ".join(f"{int(k // nn)}-{int(k % nn)}" for k in bad_u[:_SHOW])
            faults.append(f"non-manifold edges: {len(bad_u)} edges are used by more than "
                          f"two triangles (vertex pairs {pairs}{', ...' if len(bad_u) > _SHOW else ''})")
        if len(bad_d):
            pairs = ", ".join(f"{int(k // nn)}->{int(k % nn)}" for k in bad_d[:_SHOW])
            faults.append(f"edges traversed twice in the same direction: {len(bad_d)} edges "
                          f"(vertex pairs {pairs}{', ...' if len(bad_d) > _SHOW else ''}); "
                          f"neighbouring triangles disagree in orientation or overlap")
    return faults


# --------------------------------------------------------------------------
# vectorised bounding-box batches
# --------------------------------------------------------------------------

def _boxes(rmin: np.ndarray, cmin: np.ndarray, hh: np.ndarray, ww: np.ndarray,
           limit: int | None = None) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Yield (tri_idx (k,), R (k, H, 1), C (k, 1, W)) sample grids over bounding boxes.

    Triangles with equal box shape are batched together. A box bigger than
    ``limit`` samples is cut into row bands that overlap by one row, so every
    cell (pair of adjacent rows) appears in some band.
    """
    if not len(rmin):
        return
    if limit is None:
        limit = _LIMIT
    key = hh.astype(np.int64) * (int(ww.max()) + 1) + ww
    order = np.argsort(key, kind="stable")
    ks = key[order]
    cut = np.flatnonzero(np.diff(ks)) + 1
    for s, e in zip(np.r_[0, cut], np.r_[cut, len(ks)]):
        idx = order[s:e]
        H = int(hh[idx[0]]) + 1
        W = int(ww[idx[0]]) + 1
        if H * W <= limit:
            per = max(1, limit // (H * W))
            dr = np.arange(H)[None, :, None]
            dc = np.arange(W)[None, None, :]
            for j in range(0, len(idx), per):
                sub = idx[j:j + per]
                yield sub, rmin[sub][:, None, None] + dr, cmin[sub][:, None, None] + dc
        else:
            band = max(2, limit // W)
            dc = np.arange(W)[None, None, :]
            for t in idx:
                start = 0
                while True:
                    hb = min(band, H - start)
                    R = (rmin[t] + start + np.arange(hb))[None, :, None]
                    yield np.array([t]), R, cmin[t] + dc
                    if start + hb >= H:
                        break
                    start += hb - 1


def _oriented(verts: np.ndarray, faces: np.ndarray):
    """Per-face integer vertex coords (row, col) and orientation sign in (row, col)."""
    r = verts[:, 0].astype(np.int64)
    c = verts[:, 1].astype(np.int64)
    R0, C0 = r[faces[:, 0]], c[faces[:, 0]]
    R1, C1 = r[faces[:, 1]], c[faces[:, 1]]
    R2, C2 = r[faces[:, 2]], c[faces[:, 2]]
    A = (R1 - R0) * (C2 - C0) - (C1 - C0) * (R2 - R0)
    return (R0, C0, R1, C1, R2, C2), A


def _edge_w(tri, sub, s, R, C):
    """Integer edge functions (k, H, W) for batch ``sub``, >= 0 inside."""
    R0, C0, R1, C1, R2, C2 = (x[sub][:, None, None] for x in tri)
    ss = s[sub][:, None, None]
    w0 = ss * ((R2 - R1) * (C - C1) - (C2 - C1) * (R - R1))
    w1 = ss * ((R0 - R2) * (C - C2) - (C0 - C2) * (R - R2))
    w2 = ss * ((R1 - R0) * (C - C0) - (C1 - C0) * (R - R0))
    return w0, w1, w2


def brute_force_max_error(mesh, field, samples=None) -> tuple[float, int, int]:
    """Max |interp - z| over valid covered samples, plain numpy barycentrics.

    ``samples`` (bool (rows, cols)), optional: count only these samples (the
    region a bound holds in); vertex heights still come from every valid sample.

    Returns (max_error, row, col); (0.0, -1, -1) when nothing is covered.
    Vertices must be in range and faces non-degenerate-or-skipped.
    """
    verts = np.asarray(mesh.vertices).astype(np.int64)
    faces = np.asarray(mesh.faces).astype(np.int64).reshape(-1, 3)
    z = np.asarray(field.z, dtype=np.float64)
    valid = np.asarray(field.valid, dtype=bool)
    rows, cols = z.shape
    tri, A = _oriented(verts, faces)
    keep = np.flatnonzero(A != 0)
    best, br, bc = 0.0, -1, -1
    if not len(keep):
        return best, br, bc
    s = np.sign(A)
    absA = np.abs(A).astype(np.float64)
    zv = np.where(valid[verts[:, 0], verts[:, 1]], z[verts[:, 0], verts[:, 1]], np.nan)
    Z0, Z1, Z2 = zv[faces[:, 0]], zv[faces[:, 1]], zv[faces[:, 2]]
    R0, C0, R1, C1, R2, C2 = tri
    rmin = np.minimum(np.minimum(R0, R1), R2)[keep]
    rmax = np.maximum(np.maximum(R0, R1), R2)[keep]
    cmin = np.minimum(np.minimum(C0, C1), C2)[keep]
    cmax = np.maximum(np.maximum(C0, C1), C2)[keep]
    zz = np.where(valid if samples is None else valid & np.asarray(samples, dtype=bool), z, np.nan)
    for sub_k, R, C in _boxes(rmin, cmin, rmax - rmin, cmax - cmin):
        sub = keep[sub_k]
        w0, w1, w2 = _edge_w(tri, sub, s, R, C)
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        # plain barycentric interpolation
        b0 = w0 / absA[sub][:, None, None]
        b1 = w1 / absA[sub][:, None, None]
        b2 = w2 / absA[sub][:, None, None]
        interp = (b0 * Z0[sub][:, None, None] + b1 * Z1[sub][:, None, None]
                  + b2 * Z2[sub][:, None, None])
        Rb = np.broadcast_to(R, interp.shape)
        Cb = np.broadcast_to(C, interp.shape)
        zs = zz[np.clip(Rb, 0, rows - 1), np.clip(Cb, 0, cols - 1)]
        err = np.abs(interp - zs)
        ok = inside & np.isfinite(err)
        if not ok.any():
            continue
        err = np.where(ok, err, -1.0)
        # lowest (row, col) among the maxima, for a deterministic location
        mx = float(err.max())
        if mx > best or br < 0:
            hit = err == mx
            rr, cc = Rb[hit], Cb[hit]
            k = np.lexsort((cc, rr))[0]
            best, br, bc = mx, int(rr[k]), int(cc[k])
        elif mx == best:
            hit = err == mx
            rr, cc = Rb[hit], Cb[hit]
            k = np.lexsort((cc, rr))[0]
            if (int(rr[k]), int(cc[k])) < (br, bc):
                br, bc = int(rr[k]), int(cc[k])
    return best, br, bc


def _cell_faults(verts, faces, A, valid_cells) -> list[str]:
    """Triangles overlapping invalid cells; valid cells not covered exactly once.

    Overlap is exact: a cell's open square meets a triangle's open interior iff
    for every triangle edge some cell corner is strictly inside that edge's
    half-plane (separating axes; the square's own axes are the bounding box).
    Cover counts use cell centres (doubled coordinates: 4 w(centre) is the
    sum of the corner values) with a top-left rule on edges, so a centre on an
    edge shared by two triangles is counted once.
    """
    faults = []
    nr, nc = valid_cells.shape
    count = np.zeros(nr * nc, dtype=np.int64)
    bad_tris: list[np.ndarray] = []
    bad_cells: list[np.ndarray] = []
    tri, _ = _oriented(verts, faces)
    keep = np.flatnonzero(A > 0)  # only upward, non-degenerate ones (others are faults)
    if len(keep) and nr > 0 and nc > 0:
        s = np.sign(A)
        R0, C0, R1, C1, R2, C2 = tri
        rmin = np.minimum(np.minimum(R0, R1), R2)[keep]
        rmax = np.maximum(np.maximum(R0, R1), R2)[keep]
        cmin = np.minimum(np.minimum(C0, C1), C2)[keep]
        cmax = np.maximum(np.maximum(C0, C1), C2)[keep]
        # top-left rule per edge: the edge direction d (interior on its w >= 0
        # side) is included when d_r > 0, or d_r == 0 and d_c > 0
        def incl(dr, dc):
            return (dr > 0) | ((dr == 0) & (dc > 0))
        # w0 = s * E(v1, v2, p): direction s * (v2 - v1), etc.
        t0 = incl(s * (R2 - R1), s * (C2 - C1))
        t1 = incl(s * (R0 - R2), s * (C0 - C2))
        t2 = incl(s * (R1 - R0), s * (C1 - C0))
        for sub_k, R, C in _boxes(rmin, cmin, rmax - rmin, cmax - cmin):
            sub = keep[sub_k]
            ws = _edge_w(tri, sub, s, R, C)
            over = None
            cover = None
            for w, tl in zip(ws, (t0, t1, t2)):
                a, b, c_, d = w[:, :-1, :-1], w[:, 1:, :-1], w[:, :-1, 1:], w[:, 1:, 1:]
                mx = np.maximum(np.maximum(a, b), np.maximum(c_, d))
                o = mx > 0
                four = a + b + c_ + d  # 4 * w at the cell centre
                cv = (four > 0) | ((four == 0) & tl[sub][:, None, None])
                over = o if over is None else over & o
                cover = cv if cover is None else cover & cv
            Rc = np.broadcast_to(R[:, :-1, :], over.shape)
            Cc = np.broadcast_to(C[:, :, :-1], over.shape)
            inb = (Rc >= 0) & (Rc < nr) & (Cc >= 0) & (Cc < nc)
            flat = np.where(inb, Rc * nc + Cc, 0)
            vc = valid_cells.ravel()[flat] & inb
            bad = over & ~vc
            if bad.any():
                k_idx, _, _ = np.nonzero(bad)
                bad_tris.append(sub[np.unique(k_idx)])
                bad_cells.append(flat[bad & inb])
                if (bad & ~inb).any():
                    bad_cells.append(np.array([-1]))
            cv_ok = cover & inb
            if cv_ok.any():
                u, k = np.unique(flat[cv_ok], return_counts=True)
                count[u] += k
    if bad_tris:
        bt = np.unique(np.concatenate(bad_tris))
        bc = np.unique(np.concatenate(bad_cells))
        bc_in = bc[bc >= 0]
        where = _cells(bc_in // nc, bc_in % nc) if len(bc_in) else "outside the grid"
        faults.append(f"triangles cover invalid cells: {len(bt)} triangles cover part of a "
                      f"cell that is not valid (faces {_first(bt)}; cells (row, col) {where})")
    vc = valid_cells.ravel()
    gap = np.flatnonzero(vc & (count == 0))
    multi = np.flatnonzero(vc & (count > 1))
    if len(gap) or len(multi):
        parts = []
        if len(gap):
            parts.append(f"{len(gap)} valid cells uncovered at their centre (cells (row, col) "
                         f"{_cells(gap // nc, gap % nc)})")
        if len(multi):
            parts.append(f"{len(multi)} valid cells covered more than once at their centre "
                         f"(cells (row, col) {_cells(multi // nc, multi % nc)})")
        faults.append("valid cells not covered once: " + "; ".join(parts))
    return faults


# --------------------------------------------------------------------------
# the grid-mesh checker
# --------------------------------------------------------------------------

def check_mesh(mesh, field, max_error: float | None = None, bound_mask=None) -> list[str]:
    """Every fault of ``mesh`` as a triangulation of ``field``'s valid cells.

    Checks: vertices integer, in range and on valid samples with finite
    heights; faces in range; no degenerate (repeated index, zero area),
    downward (clockwise in (col, -row)) or duplicate triangles; no duplicate
    or unreferenced vertices; every edge used by at most two triangles and no
    edge traversed twice in the same direction; total signed area equal to
    the valid-cell area (exact integers); no triangle overlapping an invalid
    cell and every valid cell covered once at its centre; with ``max_error``,
    the brute-force max error within max_error (+1e-9 relative slack), over
    the samples of ``bound_mask`` when given (``--region``: the bound holds
    inside), else over every valid sample.
    """
    faults: list[str] = []
    z = np.asarray(field.z, dtype=np.float64)
    valid = np.asarray(field.valid, dtype=bool)
    rows, cols = z.shape
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    if v.ndim != 2 or v.shape[1] != 2 or not (np.issubdtype(v.dtype, np.integer)
                                             or (np.issubdtype(v.dtype, np.floating)
                                                 and np.all(np.isfinite(v))
                                                 and np.all(v == np.round(v)))):
        return [f"bad vertex array: expected (n, 2) integer (row, col), got shape "
                f"{v.shape} dtype {v.dtype}"]
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        if not (f.size == 0):
            return [f"bad face array: expected (m, 3) integer, got shape {f.shape} dtype {f.dtype}"]
        f = f.reshape(0, 3).astype(np.int64)
    verts = v.astype(np.int64)
    faces = f.astype(np.int64)
    n = len(verts)

    # vertices
    off = np.flatnonzero((verts[:, 0] < 0) | (verts[:, 0] >= rows)
                         | (verts[:, 1] < 0) | (verts[:, 1] >= cols)) if n else np.zeros(0, int)
    vertices_ok = True
    if len(off):
        vertices_ok = False
        faults.append(f"vertices off the grid: {len(off)} vertices are not samples of the "
                      f"{rows}x{cols} grid (vertices {_first(off)}: (row, col) "
                      f"{_cells(verts[off, 0], verts[off, 1])})")
    inr = np.setdiff1d(np.arange(n), off)
    if len(inr):
        rr, cc = verts[inr, 0], verts[inr, 1]
        inv = inr[~valid[rr, cc]]
        if len(inv):
            vertices_ok = False
            faults.append(f"vertices on invalid samples: {len(inv)} vertices (vertices "
                          f"{_first(inv)}: (row, col) {_cells(verts[inv, 0], verts[inv, 1])})")
        nf = inr[~np.isfinite(z[rr, cc])]
        if len(nf):
            vertices_ok = False
            faults.append(f"non-finite vertex heights: {len(nf)} vertices have NaN/Inf height "
                          f"(vertices {_first(nf)})")

    # faces
    if _index_faults(faces, n, faults):
        return faults
    tri, A = _oriented(verts, faces) if len(faces) else (None, np.zeros(0, np.int64))
    if len(faces):
        rep = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
        degen = np.flatnonzero(rep | (A == 0))
        if len(degen):
            faults.append(f"degenerate triangles: {len(degen)} triangles have a repeated "
                          f"vertex or zero area (faces {_first(degen)})")
        # (row, col) -> (col, -row) is a rotation, so A equals GridMesh.signed_area2
        down = np.flatnonzero(A < 0)
        if len(down):
            faults.append(f"downward triangles: {len(down)} triangles are clockwise in "
                          f"(col, -row), normals pointing down (faces {_first(down)})")
    faults += _common_faults(verts, faces, n)

    # area, exact
    vcells = (valid[:-1, :-1] & valid[1:, :-1] & valid[:-1, 1:] & valid[1:, 1:]) \
        if rows > 1 and cols > 1 else np.zeros((max(rows - 1, 0), max(cols - 1, 0)), bool)
    total = int(A.sum()) if len(A) else 0  # signed area2 in (col, -row)
    want = 2 * int(np.count_nonzero(vcells))
    if total != want:
        faults.append(f"area mismatch: the triangles' signed area is {total / 2:g} cells, "
                      f"the valid cells are {want // 2}")

    if vertices_ok and len(faces):
        faults += _cell_faults(verts, faces, A, vcells)
        if max_error is not None:
            me, wr, wc = brute_force_max_error(mesh, field, bound_mask)
            if me > float(max_error) + bound_slack(field, max_error):
                faults.append(f"max error exceeded: {me:.9g} at (row, col) ({wr}, {wc}) "
                              f"> bound {float(max_error):.9g}")
    return faults


def bound_slack(field, bound: float) -> float:
    """Float rounding allowed above a --max-error bound, the same as ``--check`` allows
    (:func:`check_mesh`): 1e-9 relative to the bound or the height range, plus a
    few ulps of the heights."""
    zv = np.asarray(field.z)[np.asarray(field.valid, dtype=bool)]
    zr = float(zv.max() - zv.min()) if zv.size else 0.0
    zmax = float(np.max(np.abs(zv))) if zv.size else 0.0
    return 1e-9 * max(abs(float(bound)), zr) + 64 * np.finfo(float).eps * zmax


# --------------------------------------------------------------------------
# world-coordinate checker
# --------------------------------------------------------------------------

def check_arrays(positions, faces, normals=None, cell_area: float | None = None) -> list[str]:
    """Faults of a written mesh in world coordinates (X east, Y north, Z up).

    positions (n, 3) float, faces (m, 3) int, optional normals (n, 3).
    Checks: NaN/Inf positions/normals; faces in range; degenerate triangles
    (repeated index, or XY area <= 1e-9 * cell_area, or, without cell_area,
    |cross| <= 1e-12 * |e1| * |e2|); downward triangles (z-normal <= 0 with
    non-zero area); duplicate triangles and vertices; unreferenced vertices;
    edges used by more than two triangles or twice in the same direction.
    """
    p = np.asarray(positions)
    f = np.asarray(faces)
    if p.ndim != 2 or p.shape[1] != 3 or not np.issubdtype(p.dtype, np.number):
        return [f"bad vertex array: expected (n, 3) float positions, got shape {p.shape}"]
    if f.size == 0:
        f = np.zeros((0, 3), np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        return [f"bad face array: expected (m, 3) integer, got shape {f.shape} dtype {f.dtype}"]
    p = p.astype(np.float64)
    f = f.astype(np.int64)
    n = len(p)
    faults = []
    nonfin = np.flatnonzero(~np.all(np.isfinite(p), axis=1))
    if len(nonfin):
        faults.append(f"non-finite positions: {len(nonfin)} vertices have NaN/Inf "
                      f"coordinates (vertices {_first(nonfin)})")
    if normals is not None:
        nm = np.asarray(normals, dtype=np.float64)
        badn = np.flatnonzero(~np.all(np.isfinite(nm.reshape(len(nm), -1)), axis=1))
        if len(badn):
            faults.append(f"non-finite positions: {len(badn)} normals have NaN/Inf "
                          f"components (vertices {_first(badn)})")
    if _index_faults(f, n, faults):
        return faults
    if len(f):
        p0, p1, p2 = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
        e1 = p1[:, :2] - p0[:, :2]
        e2 = p2[:, :2] - p0[:, :2]
        cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
        if cell_area is not None:
            flat = ~(np.abs(cross) > 2e-9 * float(cell_area))
        else:
            scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
            flat = ~(np.abs(cross) > 1e-12 * scale) | (scale == 0)
        degen = rep | flat
        d = np.flatnonzero(degen)
        if len(d):
            faults.append(f"degenerate triangles: {len(d)} triangles have a repeated vertex "
                          f"or zero XY area (faces {_first(d)})")
        down = np.flatnonzero(~degen & (cross < 0))
        if len(down):
            faults.append(f"downward triangles: {len(down)} triangles have a downward "
                          f"normal (faces {_first(down)})")
    faults += _common_faults(p, f, n)
    return faults
