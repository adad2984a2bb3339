"""heightmesh.lod: the pyramid's layout, decimated coarse meshes, their error measured
window by window against every valid full-resolution sample, border edges."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from helpers import assert_mesh_ok, delaunay_mesh, full_grid_mesh
from heightmesh.evaluation import sample_errors
from heightmesh.gridmesh import GridMesh
from heightmesh.heightfield import HeightField
from heightmesh.lod import (ArrayReader, border_edges, decimated_field, default_levels,
                            level_bound, measure_errors, mesh_tile, pyramid, read_decimated)
from tileset_site import terrain


# --------------------------------------------------------------------------- layout

def test_pyramid_of_a_power_of_two_raster():
    levels = pyramid((513, 513), 128)
    assert [len(lv) for lv in levels] == [16, 4, 1]
    assert default_levels((513, 513), 128) == 3
    root = levels[2][0]
    assert root.window == (0, 0, 513, 513) and root.step == (4, 4)
    assert levels[1][3].window == (256, 256, 257, 257) and levels[1][3].step == (2, 2)
    assert levels[0][5].window == (128, 128, 129, 129) and levels[0][5].step == (1, 1)
    assert root.children() == [(1, 0, 0), (1, 0, 1), (1, 1, 0), (1, 1, 1)]
    assert levels[0][0].uri == "tileset/0/0/0.glb"


@given(rows=st.integers(2, 700), cols=st.integers(2, 700), n=st.integers(16, 200))
@settings(max_examples=60, deadline=None)
def test_pyramid_tiles_cover_the_raster_and_share_their_borders(rows, cols, n):
    levels = pyramid((rows, cols), n)
    assert len(levels[-1]) == 1 and levels[-1][0].window == (0, 0, rows, cols)
    for k, lv in enumerate(levels):
        covered = np.zeros((rows, cols), dtype=np.int64)
        for t in lv:
            r0, c0, nr, nc = t.window
            sr, sc = t.step
            assert 1 <= sr <= 2 ** k and 1 <= sc <= 2 ** k
            assert (nr - 1) % sr == 0 and (nc - 1) % sc == 0  # the steps reach the edge
            if nr - 1 == n * 2 ** k:
                assert sr == 2 ** k  # a full-size tile takes every 2^k-th row
            covered[r0:r0 + nr - 1, c0:c0 + nc - 1] += 1
        assert np.all(covered[:-1, :-1] == 1)  # every cell in exactly one tile
        # the step of an axis is the same along a tile row (column), so neighbours
        # sample their shared border alike
        for axis, attr in ((0, "ty"), (1, "tx")):
            steps: dict = {}
            for t in lv:
                steps.setdefault(getattr(t, attr), set()).add(t.step[axis])
            assert all(len(v) == 1 for v in steps.values())


def test_level_bound_doubles_per_level():
    assert [level_bound(0.5, k) for k in range(4)] == [0.5, 1.0, 2.0, 4.0]


# --------------------------------------------------------------------------- reading

@given(st.integers(1, 8), st.integers(3, 40), st.integers(0, 30), st.integers(0, 30))
@settings(max_examples=40, deadline=None)
def test_read_decimated_reads_block_by_block(step, block, r0, c0):
    z = np.arange(80 * 90, dtype=np.float64).reshape(80, 90)
    rows = ((79 - r0) // step) * step + 1
    cols = ((89 - c0) // step) * step + 1
    rd = ArrayReader(z)
    got = read_decimated(rd, (r0, c0, rows, cols), (step, step), block=block)
    np.testing.assert_array_equal(got, z[r0:r0 + rows:step, c0:c0 + cols:step])
    assert rd.largest <= block * block  # never more than one block of samples at once


@given(st.lists(st.integers(0, 79), min_size=1, max_size=30, unique=True),
       st.lists(st.integers(0, 89), min_size=1, max_size=30, unique=True), st.integers(1, 40))
@settings(max_examples=40, deadline=None)
def test_read_lattice_picks_any_rows_and_columns_block_by_block(rows, cols, block):
    from heightmesh.lod import read_lattice

    z = np.arange(80 * 90, dtype=np.float64).reshape(80, 90)
    rows, cols = sorted(rows), sorted(cols)
    rd = ArrayReader(z)
    np.testing.assert_array_equal(read_lattice(rd, rows, cols, block), z[np.ix_(rows, cols)])
    assert rd.largest <= block * block


def test_decimated_field_keeps_the_pixel_positions():
    from affine import Affine

    from heightmesh.coords import output_frame

    t = Affine(16.0, 0.0, 492000.0, 0.0, -16.0, 5210000.0)
    full = HeightField.from_array(np.zeros((65, 65)), transform=t, crs="EPSG:32633")
    dec = decimated_field(np.zeros((9, 17)), (32, 0, 33, 65), (4, 4), transform=t,
                          crs="EPSG:32633")
    fx, fy = output_frame(full).xy(np.array([32 + 4 * 3]), np.array([4 * 5]))
    dx, dy = output_frame(dec).xy(np.array([3]), np.array([5]))
    assert (fx[0], fy[0]) == (dx[0], dy[0])


# --------------------------------------------------------------------------- errors

def _brute_errors(gm, heights, z):
    """Every sample's interpolation from float barycentrics, a plain loop."""
    best, n, covered = 0.0, 0, np.zeros(z.shape, bool)
    v = gm.vertices.astype(float)
    for f in gm.faces:
        (r0, c0), (r1, c1), (r2, c2) = v[f]
        det = (c1 - c0) * (r2 - r0) - (c2 - c0) * (r1 - r0)
        for r in range(int(min(r0, r1, r2)), int(max(r0, r1, r2)) + 1):
            for c in range(int(min(c0, c1, c2)), int(max(c0, c1, c2)) + 1):
                w1 = ((c - c0) * (r2 - r0) - (c2 - c0) * (r - r0)) / det
                w2 = ((c1 - c0) * (r - r0) - (c - c0) * (r1 - r0)) / det
                w0 = 1 - w1 - w2
                if min(w0, w1, w2) < -1e-12 or covered[r, c] or not np.isfinite(z[r, c]):
                    continue
                covered[r, c] = True
                val = w0 * heights[f[0]] + w1 * heights[f[1]] + w2 * heights[f[2]]
                best = max(best, abs(val - z[r, c]))
                n += 1
    return best, n


@given(rows=st.integers(3, 24), cols=st.integers(3, 24), seed=st.integers(0, 10_000),
       block=st.integers(2, 30), holes=st.booleans())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_measure_errors_matches_brute_force(rows, cols, seed, block, holes):
    rng = np.random.default_rng(seed)
    z = rng.normal(0.0, 10.0, (rows, cols))
    if holes:
        z[rng.random((rows, cols)) < 0.15] = np.nan
    rc = np.column_stack([rng.integers(0, rows, 12), rng.integers(0, cols, 12)])
    gm = delaunay_mesh(rows, cols, rc)
    heights = rng.normal(0.0, 10.0, gm.n_vertices)  # any heights: they are given, not read
    got = measure_errors(gm, heights, ArrayReader(z), (0, 0, rows, cols), block=block)
    want, n = _brute_errors(gm, heights, z)
    assert got.max_error == pytest.approx(want, abs=1e-9)
    assert got.counted == n
    assert got.uncovered == 0  # the mesh covers the whole rectangle


def test_measure_errors_equals_the_evaluator_at_full_resolution():
    z = terrain(97, lake=True)
    f = HeightField.from_array(z)
    gm = delaunay_mesh(97, 97, np.random.default_rng(3).integers(0, 97, (300, 2)))
    keep = ~np.isnan(z[gm.vertices[:, 0], gm.vertices[:, 1]])
    used = keep[gm.faces].all(axis=1)
    gm = GridMesh(gm.vertices, gm.faces[used])
    heights = np.nan_to_num(z[gm.vertices[:, 0], gm.vertices[:, 1]])
    got = measure_errors(gm, heights, ArrayReader(z), (0, 0, 97, 97), block=20)
    want = sample_errors(gm, f).summary()
    assert got.max_error == want["max_error"]  # the same canonical interpolation, bit for bit
    assert got.rms_error == pytest.approx(want["rms_error"], rel=1e-12)
    assert got.counted == want["meshed_samples"]


# --------------------------------------------------------------------------- coarse tiles

@pytest.mark.parametrize("k", [1, 2])
def test_a_coarse_tile_is_meshed_on_real_samples_and_measured_on_all(k):
    z = terrain(257, lake=True)
    field = HeightField.from_array(z)
    lv = pyramid(z.shape, 64)[k]
    spec = lv[min(1, len(lv) - 1)]  # a tile with the lake in it
    rd = ArrayReader(z)
    bound = level_bound(1.0, k)
    gm, heights = mesh_tile(rd, spec, bound, block=64)
    r0, c0, rows, cols = spec.window
    sr, sc = spec.step
    assert sr == sc == 2 ** k
    # every vertex is a sample of the decimated grid, with its own height
    assert np.all((gm.vertices[:, 0] - r0) % sr == 0) and np.all((gm.vertices[:, 1] - c0) % sc == 0)
    np.testing.assert_array_equal(heights, z[gm.vertices[:, 0], gm.vertices[:, 1]])
    # on the decimated grid it is a valid mesh within the level's bound
    dz = z[r0:r0 + rows:sr, c0:c0 + cols:sc]
    dec = GridMesh(np.column_stack([(gm.vertices[:, 0] - r0) // sr,
                                    (gm.vertices[:, 1] - c0) // sc]), gm.faces)
    assert_mesh_ok(dec, HeightField.from_array(dz), max_error=bound)
    # against full resolution: window by window equals one evaluation of the whole raster
    errs = measure_errors(gm, heights, rd, spec.window, block=50)
    assert rd.largest <= 64 * 64
    whole = sample_errors(gm, field)
    assert errs.max_error == whole.summary()["max_error"]
    assert errs.max_error > bound  # samples between the decimated ones add to the error
    # nodata: only valid samples count, and the lake's shore is not covered at this step
    inside = np.zeros(z.shape, bool)
    inside[r0:r0 + rows, c0:c0 + cols] = True
    valid_in = np.isfinite(z) & inside
    assert errs.counted == int(np.count_nonzero(whole.covered & valid_in))
    assert errs.counted + errs.uncovered == int(np.count_nonzero(valid_in))
    assert errs.uncovered > 0


def test_an_all_nodata_tile_has_no_mesh():
    z = np.full((65, 65), np.nan)
    spec = pyramid(z.shape, 32)[1][0]
    gm, heights = mesh_tile(ArrayReader(z), spec, 2.0)
    assert gm.n_triangles == 0
    assert measure_errors(gm, heights, ArrayReader(z), spec.window).counted == 0


def test_border_edges_are_the_window_perimeter():
    f = HeightField.from_array(np.zeros((6, 9)))
    gm = full_grid_mesh(f)
    shifted = GridMesh(gm.vertices + [10, 20], gm.faces)
    e = border_edges(shifted, (10, 20, 6, 9))
    assert len(e) == 2 * (5 + 8)
    # interior on the left of each edge: the face using a -> b exists in that direction
    directed = {tuple(x) for f3 in gm.faces for x in ((f3[0], f3[1]), (f3[1], f3[2]), (f3[2], f3[0]))}
    assert all((a, b) in directed for a, b in e)
    # a hole's boundary is not a tile edge
    z = np.zeros((7, 7))
    z[3, 3] = np.nan
    hf = HeightField.from_array(z)
    assert len(border_edges(full_grid_mesh(hf), (0, 0, 7, 7))) == 2 * (6 + 6)
