"""The mesh checker: every fault kind is found, clean meshes pass."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from heightmesh.meshcheck import (
    FAULT_KINDS,
    brute_force_max_error,
    check_arrays,
    check_mesh,
    topology_counts,
)
from heightmesh.evaluation import evaluate
from heightmesh.heightfield import HeightField
from heightmesh.gridmesh import GridMesh
from helpers import assert_mesh_ok, delaunay_mesh, full_grid_mesh, two_triangles


def kinds(faults):
    out = set()
    for f in faults:
        k = f.split(":", 1)[0]
        assert k in FAULT_KINDS, f
        out.add(k)
    return out


def holey_field(seed=3, rows=18, cols=22):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(rows, cols)).cumsum(axis=0).cumsum(axis=1)
    z[3:6, 4:7] = np.nan
    z[10, 15] = np.nan
    z[14:, :3] = np.nan
    z[16, 0] = 1.0  # a lonely valid sample in the nodata corner
    return HeightField.from_array(z)


def flat_field(rows=6, cols=7, value=0.0):
    return HeightField.from_array(np.full((rows, cols), value))


# ---------------------------------------------------------------- clean meshes

@pytest.mark.parametrize("diag", ["main", "anti"])
def test_full_grid_mesh_with_holes_is_clean(diag):
    field = holey_field()
    mesh = full_grid_mesh(field, diagonal=diag)
    assert len(mesh.faces) == 2 * int(field.valid_cells().sum())
    assert check_mesh(mesh, field) == []
    assert check_mesh(mesh, field, max_error=0.0) == []
    assert_mesh_ok(mesh, field, max_error=0.0)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(2, 30), st.integers(2, 30), st.integers(0, 2**32 - 1))
def test_delaunay_meshes_are_clean_and_bound_is_tight(rows, cols, seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(0, rows * cols))
    mesh = delaunay_mesh(rows, cols, np.stack([rng.integers(0, rows, k),
                                               rng.integers(0, cols, k)], axis=1))
    field = HeightField.from_array(rng.normal(size=(rows, cols)) * 10)
    e = evaluate(mesh, field)["max_error"]
    bf, br, bc = brute_force_max_error(mesh, field)
    assert abs(bf - e) <= 1e-9 * max(e, 1.0)
    assert check_mesh(mesh, field, max_error=e) == []
    if e > 1e-6:
        faults = check_mesh(mesh, field, max_error=e * 0.999)
        assert kinds(faults) == {"max error exceeded"}
        assert f"({br}, {bc})" in faults[0]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(3, 25), st.integers(3, 25), st.integers(0, 2**32 - 1),
       st.sampled_from(["flip", "drop", "duplicate", "move"]))
def test_random_corruption_is_found(rows, cols, seed, how):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(0, rows * cols))
    mesh = delaunay_mesh(rows, cols, np.stack([rng.integers(0, rows, k),
                                               rng.integers(0, cols, k)], axis=1))
    field = HeightField.from_array(rng.normal(size=(rows, cols)))
    f = mesh.faces.copy()
    v = mesh.vertices.copy()
    t = int(rng.integers(0, len(f)))
    if how == "flip":
        f[t] = f[t, ::-1]
    elif how == "drop":
        f = np.delete(f, t, axis=0)
    elif how == "duplicate":
        f = np.vstack([f, np.roll(f[t], 1)])
    else:  # move the (0, 0) corner inwards: area changes, or it lands on a vertex
        i = int(np.flatnonzero((v[:, 0] == 0) & (v[:, 1] == 0))[0])
        v[i] = [1, 1]
    assert check_mesh(GridMesh(v, f), field)


# ---------------------------------------------------------------- fault kinds

def test_bad_vertex_array():
    field = flat_field()
    m = two_triangles(6, 7)
    assert kinds(check_mesh(GridMesh(m.vertices + 0.5, m.faces), field)) == {"bad vertex array"}
    assert kinds(check_mesh(GridMesh(np.zeros((4, 3), np.int64), m.faces), field)) == {"bad vertex array"}
    # float vertices holding integers are accepted
    assert check_mesh(GridMesh(m.vertices.astype(float), m.faces), field) == []


def test_bad_face_array():
    field = flat_field()
    m = two_triangles(6, 7)
    assert kinds(check_mesh(GridMesh(m.vertices, m.faces[:, :2]), field)) == {"bad face array"}


def test_vertices_off_the_grid():
    field = flat_field()
    m = two_triangles(6, 7)
    v = m.vertices.copy()
    v[2] = [6, 6]  # row 6 does not exist
    faults = check_mesh(GridMesh(v, m.faces), field)
    assert "vertices off the grid" in kinds(faults)
    assert "vertices 2" in faults[0] and "(6, 6)" in faults[0]


def test_vertices_on_invalid_samples():
    z = np.zeros((6, 7))
    z[5, 6] = np.nan
    field = HeightField.from_array(z)
    faults = check_mesh(two_triangles(6, 7), field)
    assert "vertices on invalid samples" in kinds(faults)
    assert "(5, 6)" in next(f for f in faults if f.startswith("vertices on invalid"))


def test_non_finite_vertex_heights():
    z = np.zeros((6, 7))
    z[0, 0] = np.inf
    # a field whose mask claims the sample is valid (bypassing from_array)
    field = HeightField(z=z, valid=np.ones_like(z, bool))
    assert "non-finite vertex heights" in kinds(check_mesh(two_triangles(6, 7), field))


def test_face_indices_out_of_range():
    field = flat_field()
    m = two_triangles(6, 7)
    f = m.faces.copy()
    f[1, 2] = 4
    faults = check_mesh(GridMesh(m.vertices, f), field)
    assert kinds(faults) == {"face indices out of range"}
    assert "faces 1" in faults[0]
    f[1, 2] = -1
    assert kinds(check_mesh(GridMesh(m.vertices, f), field)) == {"face indices out of range"}


def test_degenerate_triangles():
    field = flat_field()
    m = full_grid_mesh(field)
    # a repeated index
    f = np.vstack([m.faces, [[0, 0, 1]]])
    faults = check_mesh(GridMesh(m.vertices, f), field)
    assert "degenerate triangles" in kinds(faults)
    assert f"faces {len(f) - 1}" in next(x for x in faults if x.startswith("degenerate"))
    # three distinct collinear vertices: zero area
    f = np.vstack([m.faces, [[0, 1, 2]]])  # (0,0), (0,1), (0,2)
    assert "degenerate triangles" in kinds(check_mesh(GridMesh(m.vertices, f), field))


def test_downward_triangles():
    field = flat_field()
    m = full_grid_mesh(field)
    f = m.faces.copy()
    f[3] = f[3, ::-1]
    faults = check_mesh(GridMesh(m.vertices, f), field)
    assert "downward triangles" in kinds(faults)
    assert "faces 3" in next(x for x in faults if x.startswith("downward"))
    # all flipped: every face downward, and the signed area is negative
    allf = check_mesh(GridMesh(m.vertices, m.faces[:, ::-1].copy()), field)
    assert {"downward triangles", "area mismatch"} <= kinds(allf)


def test_duplicate_triangles():
    field = flat_field()
    m = full_grid_mesh(field)
    f = np.vstack([m.faces, np.roll(m.faces[5], 2)])
    faults = check_mesh(GridMesh(m.vertices, f), field)
    assert "duplicate triangles" in kinds(faults)
    msg = next(x for x in faults if x.startswith("duplicate triangles"))
    assert "5" in msg and str(len(f) - 1) in msg


def test_duplicate_vertices():
    field = flat_field()
    m = full_grid_mesh(field)
    v = np.vstack([m.vertices, m.vertices[7:8]])
    f = m.faces.copy()
    f[f == 7] = len(v) - 1  # some faces use the copy, the rest the original
    f[: len(f) // 2][f[: len(f) // 2] == len(v) - 1] = 7
    faults = check_mesh(GridMesh(v, f), field)
    assert "duplicate vertices" in kinds(faults)
    assert "7" in next(x for x in faults if x.startswith("duplicate vertices"))


def test_unreferenced_vertices():
    field = flat_field()
    m = full_grid_mesh(field)
    v = np.vstack([m.vertices, [[2, 3]]])  # also a duplicate position
    faults = check_mesh(GridMesh(v, m.faces), field)
    assert {"unreferenced vertices", "duplicate vertices"} <= kinds(faults)
    v = np.vstack([two_triangles(6, 7).vertices, [[2, 3]]])  # not a duplicate
    faults = check_mesh(GridMesh(v, two_triangles(6, 7).faces), field)
    assert kinds(faults) == {"unreferenced vertices"}
    assert "vertices 4" in faults[0]


def test_non_manifold_edges():
    # a fan of three triangles on one edge, on a field where all are upward
    field = flat_field(5, 5)
    v = np.array([[0, 0], [4, 0], [4, 4], [0, 4], [2, 2]], dtype=np.int64)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 2]])  # edge 0-2 in three faces
    faults = check_mesh(GridMesh(v, f), field)
    assert "non-manifold edges" in kinds(faults)
    assert "0-2" in next(x for x in faults if x.startswith("non-manifold"))


def test_edges_traversed_twice_in_the_same_direction():
    # cell 0 triangulated twice (both diagonals), cell 1 left empty: the area is
    # right, but edges repeat direction and the cells are not covered once
    field = flat_field(2, 3)
    v = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.int64)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 3], [1, 2, 3]])
    faults = check_mesh(GridMesh(v, f), field)
    k = kinds(faults)
    assert "edges traversed twice in the same direction" in k
    assert "valid cells not covered once" in k
    assert "area mismatch" not in k
    msg = next(x for x in faults if x.startswith("valid cells"))
    assert "(0, 1)" in msg and "(0, 0)" in msg  # the gap and the double cover


def test_area_mismatch():
    field = holey_field()
    m = full_grid_mesh(field)
    # one triangle missing: its partner still claims the cell centre on the
    # diagonal, so the exact area is what tells
    faults = check_mesh(GridMesh(m.vertices, m.faces[1:]), field)
    assert "area mismatch" in kinds(faults)
    # both triangles of a cell missing: the centre count tells too
    n = len(m.faces) // 2
    faults = check_mesh(GridMesh(m.vertices, np.delete(m.faces, [0, n], axis=0)), field)
    assert {"area mismatch", "valid cells not covered once"} <= kinds(faults)
    assert "uncovered" in next(x for x in faults if x.startswith("valid cells"))


def test_triangle_over_a_nodata_hole():
    z = np.zeros((10, 10))
    z[4, 4] = np.nan  # not a vertex; inside the big triangles
    field = HeightField.from_array(z)
    faults = check_mesh(two_triangles(10, 10), field)
    k = kinds(faults)
    assert "triangles cover invalid cells" in k and "area mismatch" in k
    msg = next(x for x in faults if x.startswith("triangles cover"))
    assert "(3, 3)" in msg  # one of the four invalid cells around (4, 4)


def test_triangle_clipping_an_invalid_cell_away_from_its_centre():
    """The exact overlap test, where a cell-centre test would miss it."""
    # grid 2 x 3, sample (1, 2) invalid: cell (0, 0) valid, cell (0, 1) invalid.
    z = np.zeros((2, 3))
    z[1, 2] = np.nan
    field = HeightField.from_array(z)
    # triangle (0,0), (1,0), (0,2): its edge (1,0)-(0,2) crosses cell (0, 1) and
    # misses its centre (0.5, 1.5); plus (1,0), (1,1), (0,2) to make the area odd
    v = np.array([[0, 0], [1, 0], [0, 2], [1, 1]], dtype=np.int64)
    f = np.array([[0, 1, 2]])
    mesh = GridMesh(v[:3], f)
    assert (mesh.signed_area2() > 0).all()
    faults = check_mesh(mesh, field)
    assert "triangles cover invalid cells" in kinds(faults)
    assert "(0, 1)" in next(x for x in faults if x.startswith("triangles cover"))
    # the same area as the one valid cell, so only the overlap test can tell
    assert mesh.signed_area2().sum() == 2 * int(field.valid_cells().sum())
    assert "area mismatch" not in kinds(faults)


def test_max_error_exceeded():
    R, C = np.mgrid[0:9, 0:9]
    field = HeightField.from_array((R * C).astype(float))
    mesh = two_triangles(9, 9)
    faults = check_mesh(mesh, field, max_error=15.9)
    assert kinds(faults) == {"max error exceeded"}
    assert "16" in faults[0] and "(4, 4)" in faults[0]
    assert check_mesh(mesh, field, max_error=16.0) == []


def test_assert_mesh_ok_message():
    field = flat_field()
    m = full_grid_mesh(field)
    f = m.faces.copy()
    f[0] = f[0, ::-1]
    with pytest.raises(AssertionError) as info:
        assert_mesh_ok(GridMesh(m.vertices, f), field)
    text = str(info.value)
    assert "downward triangles" in text and "6x7 field" in text


# ---------------------------------------------------------------- world arrays

def world(mesh, field, d=30.0):
    rows = field.shape[0]
    v = mesh.vertices
    return np.column_stack([v[:, 1] * d, (rows - 1 - v[:, 0]) * d, field.z[v[:, 0], v[:, 1]]])


def test_check_arrays_clean_and_faults():
    field = holey_field()
    mesh = full_grid_mesh(field)
    p = world(mesh, field)
    f = mesh.faces
    assert check_arrays(p, f) == []
    assert check_arrays(p, f, cell_area=900.0) == []
    assert check_arrays(p, f, normals=np.tile([0.0, 0.0, 1.0], (len(p), 1))) == []

    q = p.copy()
    q[3, 2] = np.nan
    assert kinds(check_arrays(q, f)) == {"non-finite positions"}
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    n[1, 0] = np.inf
    assert kinds(check_arrays(p, f, normals=n)) == {"non-finite positions"}

    g = f.copy()
    g[2] = g[2, ::-1]
    assert "downward triangles" in kinds(check_arrays(p, g))
    assert kinds(check_arrays(p, np.vstack([f, [[0, 0, 1]]]))) >= {"degenerate triangles"}
    q = np.vstack([p, p[:1] + [1e6, 0, 0], p[:1] + [2e6, 0, 0]])
    col = check_arrays(q, np.vstack([f, [[0, len(p), len(p) + 1]]]))
    assert "degenerate triangles" in kinds(col)  # collinear in XY
    assert "duplicate triangles" in kinds(check_arrays(p, np.vstack([f, f[:1]])))
    assert "duplicate vertices" in kinds(check_arrays(np.vstack([p, p[:1]]),
                                                      np.vstack([f, [[len(p), 1, 2]]])))
    assert kinds(check_arrays(np.vstack([p, [[1e5, 1e5, 0]]]), f)) == {"unreferenced vertices"}
    assert kinds(check_arrays(p, np.vstack([f, [[0, 1, 10**6]]]))) == {"face indices out of range"}
    # an extra triangle on an existing edge: non-manifold (and direction repeated)
    a, b, c = f[0]
    extra = np.vstack([p, [[p[a, 0] - 5, p[a, 1] + 5, 0]]])
    k = kinds(check_arrays(extra, np.vstack([f, [[a, b, len(p)]]])))
    assert "non-manifold edges" in k or "edges traversed twice in the same direction" in k
    assert kinds(check_arrays(np.zeros((3, 2)), f[:1])) == {"bad vertex array"}


def test_topology_counts_float_and_int():
    field = flat_field()
    m = full_grid_mesh(field)
    uv = np.stack([m.vertices[:, 1], -m.vertices[:, 0]], axis=1)
    clean = topology_counts(uv, m.faces)
    assert clean == dict(degenerate_triangles=0, downward_triangles=0, nonmanifold_edges=0,
                         duplicate_vertices=0, unreferenced_vertices=0)
    assert topology_counts(uv.astype(float), m.faces) == clean
    flipped = topology_counts(uv, m.faces[:, ::-1])
    assert flipped["downward_triangles"] == len(m.faces)


def test_island_sample_full_mesh_is_clean():
    """The georeferenced sample with a lake and an islet: full-resolution mesh."""
    import os
    import warnings

    rasterio = pytest.importorskip("rasterio")
    path = os.path.join(os.path.dirname(__file__), "..", "data", "samples", "island_utm.tif")
    if not os.path.exists(path):
        pytest.skip("samples not generated")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with rasterio.open(path) as src:
            a = src.read(1, masked=True)
    field = HeightField.from_array(np.ma.filled(a.astype(float), np.nan))
    assert field.valid_samples < field.z.size  # has nodata
    mesh = full_grid_mesh(field)
    assert_mesh_ok(mesh, field, max_error=0.0)
    s = evaluate(mesh, field)
    assert s["coverage"] == 1.0 and s["nodata_covered"] == 0 and s["max_error"] == 0.0


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(2, 25), st.integers(2, 25), st.integers(0, 2**32 - 1),
       st.sampled_from([2, 5, 17]))
def test_small_batches_and_row_bands_give_the_same_answers(rows, cols, seed, limit):
    """Cutting big boxes into overlapping row bands changes nothing."""
    import heightmesh.meshcheck as chk

    rng = np.random.default_rng(seed)
    k = int(rng.integers(0, rows * cols // 3 + 1))
    mesh = delaunay_mesh(rows, cols, np.stack([rng.integers(0, rows, k),
                                               rng.integers(0, cols, k)], axis=1))
    z = rng.normal(size=(rows, cols))
    z[rng.random((rows, cols)) < 0.05] = np.nan  # some nodata under the triangles
    field = HeightField.from_array(z)
    ref = (check_mesh(mesh, field, max_error=0.5), brute_force_max_error(mesh, field))
    old = chk._LIMIT
    try:
        chk._LIMIT = limit
        got = (check_mesh(mesh, field, max_error=0.5), brute_force_max_error(mesh, field))
    finally:
        chk._LIMIT = old
    assert got == ref
