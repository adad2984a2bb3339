"""The exact evaluator against an independent interpolator and known answers."""
from __future__ import annotations

import json

import matplotlib.tri as mtri
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from heightmesh.meshcheck import brute_force_max_error
from heightmesh.evaluation import (
    ErrorMap,
    evaluate,
    evaluate_foreign,
    interpolate_mesh_at_samples,
    sample_errors,
    tri_max_error_kernel,
    triangle_max_errors,
)
from heightmesh.heightfield import HeightField
from heightmesh.gridmesh import GridMesh
from helpers import delaunay_mesh, full_grid_mesh

SUMMARY_KEYS = {
    "max_error", "rms_error", "mean_error", "worst", "meshed_samples", "unmeshed_samples",
    "nodata_covered", "coverage", "vertices", "triangles", "vertices_on_samples",
    "degenerate_triangles", "downward_triangles", "nonmanifold_edges",
    "duplicate_vertices", "unreferenced_vertices",
}


def tolerance(z) -> float:
    """1e-9 of the height range, plus a few ulps of the largest height (a
    tiny range on a large offset cannot be resolved better than that)."""
    z = np.asarray(z, dtype=float)
    return 1e-9 * float(np.ptp(z)) + 64 * np.finfo(float).eps * float(np.max(np.abs(z)))


def mpl_interp(mesh: GridMesh, z: np.ndarray) -> np.ndarray:
    """matplotlib.tri.LinearTriInterpolator at every sample, NaN where outside."""
    v = mesh.vertices
    t = mtri.Triangulation(v[:, 1].astype(float), -v[:, 0].astype(float), mesh.faces)
    ip = mtri.LinearTriInterpolator(t, z[v[:, 0], v[:, 1]])
    R, C = np.mgrid[0:z.shape[0], 0:z.shape[1]]
    return np.ma.filled(ip(C.astype(float), -R.astype(float)), np.nan)


@st.composite
def random_meshes(draw):
    rows = draw(st.integers(2, 40))
    cols = draw(st.integers(2, 40))
    k = draw(st.integers(0, rows * cols))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    rc = np.stack([rng.integers(0, rows, k), rng.integers(0, cols, k)], axis=1)
    z = rng.normal(size=(rows, cols)) * draw(st.sampled_from([1.0, 1e-3, 1e4]))
    z += draw(st.sampled_from([0.0, 1000.0, -5e5]))
    return delaunay_mesh(rows, cols, rc), z


@settings(max_examples=60, deadline=None, derandomize=True)
@given(random_meshes())
def test_agrees_with_matplotlib_linear_interpolator(case):
    mesh, z = case
    field = HeightField.from_array(z)
    em = sample_errors(mesh, field)
    ref = mpl_interp(mesh, z)
    # corners are vertices, so the mesh covers the whole rectangle
    assert em.covered.all()
    assert np.isfinite(ref).all()
    scale = tolerance(z)
    assert np.max(np.abs(em.interp - ref)) <= scale
    # vertices carry their own heights exactly
    v = mesh.vertices
    assert np.array_equal(em.interp[v[:, 0], v[:, 1]], z[v[:, 0], v[:, 1]])
    # errors and the per-triangle maxima agree with each other and with brute force
    s = evaluate(mesh, field)
    err, ar, ac = triangle_max_errors(mesh, field)
    assert err.max() == s["max_error"]
    bf, _, _ = brute_force_max_error(mesh, field)
    assert abs(bf - s["max_error"]) <= scale
    assert s["coverage"] == 1.0 and s["unmeshed_samples"] == 0
    assert s["meshed_samples"] == z.size
    ref_err = np.abs(ref - z)
    assert abs(s["rms_error"] - np.sqrt(np.mean(ref_err ** 2))) <= scale
    assert abs(s["mean_error"] - np.mean(ref_err)) <= scale


@settings(max_examples=40, deadline=None, derandomize=True)
@given(random_meshes())
def test_shared_edges_get_one_value(case):
    """Rasterising the faces in any order gives bit-identical interpolation."""
    mesh, z = case
    field = HeightField.from_array(z)
    a = sample_errors(mesh, field).interp
    rev = GridMesh(mesh.vertices, mesh.faces[::-1].copy())
    rot = GridMesh(mesh.vertices, np.roll(mesh.faces, 1, axis=1))
    assert np.array_equal(a, sample_errors(rev, field).interp)
    assert np.array_equal(a, sample_errors(rot, field).interp)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(random_meshes(), st.floats(-100, 100), st.floats(-100, 100), st.floats(-1e4, 1e4))
def test_plane_is_interpolated_exactly(case, a, b, d):
    mesh, _ = case
    rows, cols = mesh.vertices.max(axis=0) + 1
    R, C = np.mgrid[0:rows, 0:cols]
    z = a * R + b * C + d
    s = evaluate(mesh, HeightField.from_array(z))
    scale = max(abs(a) * rows + abs(b) * cols + abs(d), 1.0)
    assert s["max_error"] <= 1e-12 * scale


@pytest.mark.parametrize("n", [2, 7, 8, 30])
@pytest.mark.parametrize("diag", ["main", "anti"])
def test_two_triangles_on_a_bilinear_patch(n, diag):
    """z = r c on an (n+1)^2 grid, one cell of size n split in two triangles."""
    R, C = np.mgrid[0:n + 1, 0:n + 1]
    z = (R * C).astype(float)
    v = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.int64)
    if diag == "main":  # diagonal (0,0)-(n,n); interp = n*c below, n*r above
        f = np.array([[0, 1, 2], [0, 2, 3]])
        expect = np.where(R >= C, C * (n - R), R * (n - C)).astype(float)
    else:  # diagonal (n,0)-(0,n)
        f = np.array([[0, 1, 3], [1, 2, 3]])
        expect = np.where(R + C <= n, R * C, (n - R) * (n - C)).astype(float)
    mesh = GridMesh(v, f)
    assert (mesh.signed_area2() > 0).all()
    field = HeightField.from_array(z)
    em = sample_errors(mesh, field)
    assert np.allclose(em.error, expect, rtol=0, atol=1e-12 * n * n)
    s = evaluate(mesh, field)
    assert s["max_error"] == pytest.approx(expect.max(), abs=1e-12)
    assert s["max_error"] == pytest.approx((n // 2) * (n - n // 2))  # n^2/4 for even n
    assert s["rms_error"] == pytest.approx(np.sqrt(np.mean(expect ** 2)))
    assert s["mean_error"] == pytest.approx(np.mean(expect))
    # worst: lowest row, then col, among the maxima
    rr, cc = np.nonzero(expect == expect.max())
    k = np.lexsort((cc, rr))[0]
    assert (s["worst"]["row"], s["worst"]["col"]) == (rr[k], cc[k])
    err, ar, ac = triangle_max_errors(mesh, field)
    assert err.max() == pytest.approx(expect.max())


def field_with_holes():
    rng = np.random.default_rng(7)
    z = rng.normal(size=(20, 24)).cumsum(axis=1)
    z[4:7, 5:9] = np.nan          # a hole
    z[12, 0:24] = np.nan          # a full row of nodata splits the field
    z[15:20, 18:24] = np.nan      # a corner
    z[17, 21] = 3.0               # an isolated valid sample: corner of no valid cell
    z[0, 23] = np.nan             # a nodata corner leaves sample (1, 23)... still meshable
    return HeightField.from_array(z)


def test_coverage_and_unmeshed_with_nodata_holes():
    field = field_with_holes()
    mesh = full_grid_mesh(field)
    s = evaluate(mesh, field)
    assert s["max_error"] == 0.0
    assert s["coverage"] == 1.0
    assert s["nodata_covered"] == 0
    # the valid samples not meshed are those that are a corner of no valid cell
    vc = field.valid_cells()
    corner = np.zeros(field.shape, bool)
    corner[:-1, :-1] |= vc
    corner[1:, :-1] |= vc
    corner[:-1, 1:] |= vc
    corner[1:, 1:] |= vc
    lonely = field.valid & ~corner
    assert lonely[17, 21]
    assert s["unmeshed_samples"] == int(lonely.sum()) > 0
    assert s["meshed_samples"] == int(corner.sum()) == len(mesh.vertices)

    # drop the triangles of one region: coverage falls by exactly the samples lost
    keep = mesh.vertices[mesh.faces].max(axis=1)[:, 0] <= 8  # faces entirely in rows <= 8
    part = GridMesh(mesh.vertices, mesh.faces[keep])
    sp = evaluate(part, field)
    cov = sample_errors(part, field).covered
    assert cov[:9].any() and not cov[10:].any()
    assert sp["coverage"] == pytest.approx((cov & corner).sum() / corner.sum())
    assert sp["unmeshed_samples"] == int((field.valid & ~cov).sum())
    assert sp["unreferenced_vertices"] > 0


def test_triangle_over_a_hole_counts_nodata_covered():
    z = np.arange(100, dtype=float).reshape(10, 10)
    z[4, 4] = np.nan
    z[5, 6] = np.nan
    field = HeightField.from_array(z)
    v = np.array([[0, 0], [9, 0], [9, 9], [0, 9]], dtype=np.int64)
    mesh = GridMesh(v, np.array([[0, 1, 2], [0, 2, 3]]))
    s = evaluate(mesh, field)
    assert s["nodata_covered"] == 2  # (4,4) on the diagonal edge, (5,6) inside
    assert s["meshed_samples"] == 98
    assert s["max_error"] <= 1e-12  # z is a plane where valid
    # the isolated invalid samples make every cell around them invalid
    assert s["coverage"] == 1.0


def test_worst_sample_tie_breaking_is_deterministic():
    z = np.zeros((9, 9))
    for r, c in [(6, 2), (2, 6), (2, 3), (6, 6), (4, 1)]:
        z[r, c] = 5.0
    field = HeightField.from_array(z)
    v = np.array([[0, 0], [8, 0], [8, 8], [0, 8]], dtype=np.int64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    wants = []
    for faces in (f, f[::-1], np.roll(f, 1, axis=1), np.roll(f[::-1], 2, axis=1)):
        mesh = GridMesh(v, faces.copy())
        s = evaluate(mesh, field)
        wants.append((s["worst"]["row"], s["worst"]["col"], s["worst"]["error"]))
        err, ar, ac = triangle_max_errors(mesh, field)
        # per triangle: lowest row, then col, among its maxima
        for t in range(2):
            tri = faces[t]
            pts = {(2, 6), (2, 3), (6, 6), (6, 2), (4, 1)}
            inside = sorted(p for p in pts if _covers(v[tri], p))
            assert (ar[t], ac[t]) == inside[0]
            assert err[t] == 5.0
    assert wants == [(2, 3, 5.0)] * 4


def _covers(tv, p):
    (r0, c0), (r1, c1), (r2, c2) = tv
    w = [(r2 - r1) * (p[1] - c1) - (c2 - c1) * (p[0] - r1),
         (r0 - r2) * (p[1] - c2) - (c0 - c2) * (p[0] - r2),
         (r1 - r0) * (p[1] - c0) - (c1 - c0) * (p[0] - r0)]
    return all(x >= 0 for x in w) or all(x <= 0 for x in w)


def test_kernel_direct_call_and_degenerate():
    z = np.zeros((5, 5))
    z[2, 1] = 2.0
    z[3, 3] = np.nan
    e, r, c = tri_max_error_kernel(z, 0, 0, 4, 0, 4, 4)
    assert (e, r, c) == (2.0, 2, 1)
    # the same triangle in either orientation
    assert tri_max_error_kernel(z, 0, 0, 4, 4, 4, 0) == (2.0, 2, 1)
    # zero-area triangle: nothing
    assert tri_max_error_kernel(z, 0, 0, 2, 2, 4, 4) == (0.0, -1, -1)
    # a vertex on an invalid sample: values that depend on it are NaN and skipped;
    # the opposite edge (row 4, z = 0) still counts
    assert tri_max_error_kernel(z, 3, 3, 4, 0, 4, 4) == (0.0, 4, 0)
    # off the grid entirely
    assert tri_max_error_kernel(z, 10, 10, 12, 10, 10, 12) == (0.0, -1, -1)


def test_summary_is_json_safe_and_complete():
    field = field_with_holes()
    mesh = full_grid_mesh(field, diagonal="anti")
    s = evaluate(mesh, field)
    assert SUMMARY_KEYS <= set(s)
    text = json.dumps(s, allow_nan=False)
    assert json.loads(text) == s
    for k in ("vertices", "triangles", "meshed_samples", "unmeshed_samples", "nodata_covered",
              "degenerate_triangles", "downward_triangles", "nonmanifold_edges",
              "duplicate_vertices", "unreferenced_vertices"):
        assert type(s[k]) is int
    assert s["vertices_on_samples"] is True
    empty = evaluate(GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)), field)
    json.dumps(empty, allow_nan=False)
    assert empty["meshed_samples"] == 0 and empty["coverage"] == 0.0 and empty["worst"] is None


def test_error_map_fields():
    field = field_with_holes()
    mesh = full_grid_mesh(field)
    em = sample_errors(mesh, field)
    assert isinstance(em, ErrorMap)
    assert em.interp.shape == field.shape and em.covered.dtype == bool
    assert np.isnan(em.interp[~em.covered]).all()
    assert np.isnan(em.error[~field.valid]).all()
    assert np.array_equal(em.interp[em.covered], field.z[em.covered])  # full resolution


@settings(max_examples=30, deadline=None, derandomize=True)
@given(random_meshes())
def test_foreign_evaluator_matches_on_integer_meshes(case):
    mesh, z = case
    field = HeightField.from_array(z)
    v = mesh.vertices
    cr = np.stack([v[:, 1], v[:, 0]], axis=1).astype(float)
    h = z[v[:, 0], v[:, 1]]
    a = evaluate(mesh, field)
    b = evaluate_foreign(cr, h, mesh.faces, field)
    scale = tolerance(z)
    assert set(a) == set(b)
    for k in a:
        if k in ("max_error", "rms_error", "mean_error"):
            assert abs(a[k] - b[k]) <= scale
        elif k == "worst":
            assert abs(a[k]["error"] - b[k]["error"]) <= scale
        else:
            assert a[k] == b[k], k


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(3, 30), st.integers(3, 30), st.integers(0, 2**32 - 1))
def test_foreign_float_vertices_against_matplotlib(rows, cols, seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, rows * cols))
    # vertices anywhere in the plane, plus corners slightly outside the grid
    cr = np.column_stack([rng.uniform(0, cols - 1, k), rng.uniform(0, rows - 1, k)])
    cr = np.vstack([cr, [[-0.3, -0.2], [cols - 0.6, -0.4], [-0.1, rows - 0.7],
                         [cols - 0.5, rows - 0.5]]])
    tri = mtri.Triangulation(cr[:, 0], cr[:, 1])
    f = tri.triangles
    h = rng.normal(size=len(cr)) * 50
    interp = interpolate_mesh_at_samples(cr, h, f, (rows, cols))
    ip = mtri.LinearTriInterpolator(mtri.Triangulation(cr[:, 0], cr[:, 1], f), h)
    R, C = np.mgrid[0:rows, 0:cols]
    ref = np.ma.filled(ip(C.astype(float), R.astype(float)), np.nan)
    both = np.isfinite(ref) & np.isfinite(interp)
    assert np.array_equal(np.isfinite(ref), np.isfinite(interp))
    assert np.max(np.abs(interp[both] - ref[both]), initial=0) <= 1e-9 * np.ptp(h)
    field = HeightField.from_array(rng.normal(size=(rows, cols)))
    s = evaluate_foreign(cr, h, f, field)
    assert s["vertices_on_samples"] is False
    assert s["meshed_samples"] == int(np.isfinite(interp).sum())


def test_foreign_vertices_on_samples_and_mirrored():
    field = field_with_holes()
    mesh = full_grid_mesh(field)
    v = mesh.vertices
    cr = np.stack([v[:, 1], v[:, 0]], axis=1).astype(np.float32).astype(float)
    h = field.z[v[:, 0], v[:, 1]].astype(np.float32).astype(float)
    s = evaluate_foreign(cr, h, mesh.faces, field)
    assert s["vertices_on_samples"] is True
    assert s["downward_triangles"] == 0
    m = evaluate_foreign(cr, h, mesh.faces, field, mirrored=True)
    assert m["downward_triangles"] == len(mesh.faces)
    bad = h.copy()
    bad[3] += 1.0
    assert evaluate_foreign(cr, bad, mesh.faces, field)["vertices_on_samples"] is False


def test_topology_counts_in_summary():
    field = HeightField.from_array(np.zeros((4, 4)))
    mesh = full_grid_mesh(field)
    v = np.vstack([mesh.vertices, [[0, 0], [3, 3]]])  # a duplicate and... another duplicate
    f = np.vstack([mesh.faces, mesh.faces[:1], mesh.faces[1:2, ::-1], [[0, 1, 1]]])
    s = evaluate(GridMesh(v, f), field)
    assert s["duplicate_vertices"] == 2
    assert s["unreferenced_vertices"] == 2
    assert s["degenerate_triangles"] == 1
    assert s["downward_triangles"] == 1
    assert s["nonmanifold_edges"] >= 3
