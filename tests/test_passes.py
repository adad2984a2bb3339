"""The half-edge mesh and each pass on it (split, swap, removal, completion, clean-up)."""

import copy
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from hypothesis import given, settings, strategies as st, HealthCheck

import heightmesh
from heightmesh import cleanup, geometry, halfedge, removal, split
from heightmesh.cleanup import clean_up
from heightmesh.completion import complete
from heightmesh.halfedge import HalfEdgeMesh
from heightmesh.removal import remove_flat_vertices
from heightmesh.split import split_round
from heightmesh.swap import lower_error_swaps, swap
from heightmesh.heightfield import HeightField
from heightmesh.gridmesh import GridMesh
from helpers import assert_mesh_ok, full_grid_mesh, two_triangles

SAMPLES = Path(__file__).resolve().parents[1] / "data" / "samples"


def refiner_for(z, mesh=None):
    field = HeightField.from_array(z)
    ref = HalfEdgeMesh(field.z)
    ref.load(mesh if mesh is not None else two_triangles(*z.shape))
    return field, ref


def fbm(rows, cols, seed=0, amp=50.0):
    rng = np.random.default_rng(seed)
    z = np.zeros((rows, cols))
    for k in range(1, 6):
        f = 2 ** k
        ph = rng.uniform(0, 2 * np.pi, 4)
        y, x = np.mgrid[0:rows, 0:cols] / max(rows, cols)
        z += amp / f * (np.sin(2 * np.pi * f * x + ph[0]) * np.cos(2 * np.pi * f * y + ph[1])
                        + np.sin(2 * np.pi * f * (x + y) + ph[2]))
    return z


def test_scan_matches_brute_force_interpolation():
    z = fbm(30, 40)
    field, ref = refiner_for(z)
    zf = ref.z
    for scan in (lambda *v: geometry.exact_scan(zf, zf, 40, *v),
                 lambda *v: geometry.scan(zf, zf, 40, ref.delta, *v, np.inf, np.inf)):
        err, worst = scan(0, 0, 29, 0, 29, 39)
        # brute force over the same triangle with barycentric weights
        best = 0.0
        for r in range(30):
            for c in range(40):
                # triangle (0,0) (29,0) (29,39): inside when c <= r*39/29
                if c * 29 <= r * 39:
                    w_c = c / 39.0
                    w_r = r / 29.0
                    zi = z[0, 0] + (z[29, 0] - z[0, 0]) * w_r + (z[29, 39] - z[29, 0]) * w_c
                    best = max(best, abs(zi - z[r, c]))
        assert err == pytest.approx(best, rel=1e-9, abs=1e-9)
        r, c = divmod(worst, 40)
        assert c * 29 <= r * 39


@pytest.mark.parametrize("bound", [0.5, 2.0, 8.0])
def test_completion_holds_bound_and_stays_valid(bound):
    z = fbm(65, 81, seed=3)
    field, ref = refiner_for(z)
    complete(ref, bound)
    gm = ref.export()
    assert_mesh_ok(gm, field, max_error=bound)
    assert ref.max_error() <= bound


def test_decimation_keeps_bound_and_domain():
    z = fbm(65, 65, seed=2)
    field, ref = refiner_for(z)
    complete(ref, 1.0)
    before = ref.triangles
    clean_up(ref, 1.0, alpha=0.7)
    gm = ref.export()
    assert ref.triangles < before  # it takes out what the bound does not need
    assert_mesh_ok(gm, field, max_error=1.0)


@njit
def _removal_costs(z, zs, ncols, delta, TI, VI, vs, bound, hbound):
    scratch = removal.new_scratch()
    out = np.empty(vs.shape[0])
    for i in range(vs.shape[0]):
        out[i] = cleanup._removal_cost(z, zs, ncols, delta, TI, VI, vs[i], scratch, bound, hbound)
    return out


def _live_free(ref):
    nv = int(ref.cnt[halfedge.NV])
    return np.flatnonzero((ref.VI[:nv, halfedge.VHE] >= 0) & (ref.fixed[:nv] == 0))


@pytest.mark.parametrize("seed, bound, kind", [(2, 1.0, "lower"), (5, 0.4, "lower"),
                                                (7, 2.0, "xi"), (11, 0.25, "xi")])
def test_after_a_swap_pass_only_vertices_that_gained_can_go(seed, bound, kind):
    # a removal pass leaves no removable vertex; a swap pass can make removable only
    # the ends of its new diagonals (docs/method.md, "Clean-up"): the others are
    # not costed, and the pass over the ones that gained makes the same mesh
    z = np.round(fbm(57, 71, seed=seed), 1)
    field, ref = refiner_for(z)
    complete(ref, bound)
    cleanup.decimate(ref, bound, 0, tiled=True)
    args = ref.mesh_args()
    live = _live_free(ref).astype(np.int64)
    costs = _removal_costs(args[0], args[1], args[2], args[3], args[4], args[6], live, bound,
                           ref.bound)
    assert not (costs <= bound).any()
    since = ref.new_epoch()
    gained = np.zeros(int(ref.cnt[halfedge.NV]), np.uint8)
    if kind == "lower":
        flips = lower_error_swaps(ref, 2, 0, gained)
    else:
        flips = swap(ref, 0.7, bound=bound, rounds=1, everywhere=True, gained=gained)
    assert flips > 0 and gained.sum() > 0
    touched = cleanup._candidates(ref.TI, ref.VI, ref.cnt, ref.fixed, since, cleanup.NONE)
    left_out = touched[gained[touched] == 0]
    assert len(left_out) > 0
    args = ref.mesh_args()
    costs = _removal_costs(args[0], args[1], args[2], args[3], args[4], args[6], left_out, bound,
                           ref.bound)
    assert not (costs <= bound).any()
    other = copy.deepcopy(ref)
    removed = cleanup.decimate(ref, bound, since, tiled=True, only=gained)
    assert removed == cleanup.decimate(other, bound, since, tiled=True)
    a, b = ref.export(), other.export()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert_mesh_ok(a, field, max_error=bound)


@pytest.mark.parametrize("bound", [1.0, 5.0, 20.0])
def test_clean_up_leaves_no_vertex_the_bound_does_not_need(bound):
    # every vertex left is costed on its last star and cannot go within the bound:
    # also one that a removal next to it made removable while it was not a
    # candidate and whose removal had to wait for the shifted tiles
    field = heightmesh.read(str(SAMPLES / "fbm_257.tif"))
    ref = HalfEdgeMesh(field.z)
    ref.load(two_triangles(*field.z.shape))
    complete(ref, bound)
    clean_up(ref, bound, alpha=0.7)
    args = ref.mesh_args()
    live = _live_free(ref).astype(np.int64)
    costs = _removal_costs(args[0], args[1], args[2], args[3], args[4], args[6], live, bound,
                           ref.bound)
    assert not (costs <= bound).any()
    assert_mesh_ok(ref.export(), field, max_error=bound)


def test_constant_raster_ends_as_two_triangles():
    z = np.full((17, 23), 5.0)
    field = HeightField.from_array(z)
    ref = HalfEdgeMesh(field.z, field.z.copy())
    ref.load(full_grid_mesh(field))
    removed = remove_flat_vertices(ref, 1e-6)
    assert removed > 0
    gm = ref.export()
    assert gm.n_triangles == 2
    assert_mesh_ok(gm, field, max_error=0.0)


def test_tilted_plane_decimates_to_two_triangles():
    y, x = np.mgrid[0:20, 0:30]
    z = 0.5 * x - 0.25 * y + 3
    field = HeightField.from_array(z)
    ref = HalfEdgeMesh(field.z, field.z.copy())
    ref.load(full_grid_mesh(field))
    complete(ref, 1e-9)
    clean_up(ref, 1e-9, alpha=0.0)
    gm = ref.export()
    assert gm.n_triangles == 2
    assert_mesh_ok(gm, field, max_error=1e-9)


def test_boundary_vertex_removed_only_on_straight_boundary():
    z = np.zeros((9, 9))
    field = HeightField.from_array(z)
    ref = HalfEdgeMesh(field.z, field.z.copy())
    ref.load(full_grid_mesh(field))
    remove_flat_vertices(ref, 1e-6)
    gm = ref.export()
    corners = {(0, 0), (0, 8), (8, 0), (8, 8)}
    assert {tuple(v) for v in gm.vertices} == corners
    assert_mesh_ok(gm, field, max_error=0.0)


def _quad_state(z, verts, faces):
    field = HeightField.from_array(z)
    ref = HalfEdgeMesh(field.z, field.z.copy())
    ref.load(GridMesh(np.array(verts), np.array(faces)))
    return field, ref


def test_swap_follows_xi_error_term():
    # a ridge along the anti-diagonal (0,4)-(4,0): the quad's diagonal (0,0)-(4,4)
    # cuts across it; alpha = 0 swaps to the ridge diagonal because the error drops.
    y, x = np.mgrid[0:5, 0:5]
    z = 10.0 - np.abs(x + y - 4) * 2.0
    verts = [[0, 0], [4, 0], [4, 4], [0, 4]]
    faces = [[0, 1, 2], [0, 2, 3]]
    field, ref = _quad_state(z, verts, faces)
    before = ref.max_error()
    assert swap(ref, 0.0, rounds=1) == 1
    gm = ref.export()
    edges = {tuple(sorted(e)) for f in gm.faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    vid = {tuple(v): i for i, v in enumerate(gm.vertices)}
    assert tuple(sorted((vid[(4, 0)], vid[(0, 4)]))) in edges
    assert ref.max_error() < before
    assert_mesh_ok(gm, field)


def test_swap_alpha_one_is_angle_driven():
    # a long thin quad: the short diagonal gives larger minimum angles
    z = np.zeros((3, 9))
    verts = [[1, 0], [2, 4], [1, 8], [0, 4]]
    faces = [[0, 1, 2], [0, 2, 3]]  # long diagonal (1,0)-(1,8)
    field, ref = _quad_state(z, verts, faces)
    # flat data: R_eps = 1, so only the angle ratio decides
    assert swap(ref, 1.0, rounds=1) == 1
    gm = ref.export()
    vid = {tuple(v): i for i, v in enumerate(gm.vertices)}
    edges = {tuple(sorted(e)) for f in gm.faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    assert tuple(sorted((vid[(2, 4)], vid[(0, 4)]))) in edges
    # and a second pass does not swap back (xi of the reverse swap is below 1)
    assert swap(ref, 1.0, rounds=1) == 0


def test_swap_keeps_bound():
    z = fbm(33, 33, seed=5)
    field, ref = refiner_for(z)
    complete(ref, 2.0)
    swap(ref, 0.5, bound=2.0, rounds=3)
    assert_mesh_ok(ref.export(), field, max_error=2.0)


def test_split_lands_on_a_sample_of_the_edge():
    z = np.zeros((9, 9))
    z[:, 6:] = 10.0  # a step: the split point follows the data, not the midpoint
    field, ref = refiner_for(z)
    TI, VI = ref.TI, ref.VI
    # the half-edge along the top row (0,8)->(0,0) lives in triangle (0,2,3)
    for e in (4 * t + k for t in range(2) for k in range(3)):
        a, b = halfedge.org(TI, e), halfedge.org(TI, halfedge.nxt(e))
        if {(VI[a, 0], VI[a, 1]), (VI[b, 0], VI[b, 1])} == {(0, 0), (0, 8)}:
            p = split.split_point(ref.z, ref.ncols, TI, VI, e)
            r, c = divmod(p, 9)
            assert r == 0 and 0 < c < 8
            assert c in (5, 6)  # where the step crosses the edge
            break
    else:
        pytest.fail("top edge not found")


def one_active_square():
    """A 33² fBm's two-triangle mesh with detail energy in square (j=1, i=0) only: the
    lower-left triangle (0,0)-(32,0)-(32,32) has its centre of mass there; the other
    triangle's centre lies in (j=0, i=1), which stays quiet."""
    z = fbm(33, 33, seed=7)
    field, ref = refiner_for(z)
    energy = np.zeros((2, 2))
    energy[1, 0] = 10.0
    return z, field, ref, energy, np.ones((2, 2), np.int8), np.ones(z.size, np.uint8)


def test_split_pass_splits_active_triangles_only():
    z, field, ref, energy, dominant, region = one_active_square()
    assert split_round(ref, energy, dominant, 16.0, 1.0, region) == 1
    gm = ref.export()
    assert gm.n_vertices == 5 and gm.n_triangles == 4
    assert_mesh_ok(gm, field)
    new = [tuple(v) for v in gm.vertices if tuple(v) not in {(0, 0), (32, 0), (32, 32), (0, 32)}]
    (r, c), = new
    # the new vertex is a sample on an edge of the active triangle
    assert c == 0 or r == 32 or r == c
    # with nothing active, nothing splits
    assert split_round(ref, np.zeros((2, 2)), dominant, 16.0, 1.0, region) == 0


def test_a_split_rounds_angles_are_the_swap_passes_own():
    # the level loop's swap pass takes the smallest angles of the triangles the split
    # round before it made from that round (worked out with their scans): each is
    # min_angle's value for that triangle, the list is the round's new triangles, and
    # the pass makes the same flips as when it works them out itself
    z = fbm(65, 65, seed=3)
    energy = np.full((65, 65), 1e9)  # every triangle active
    dominant = np.ones((65, 65), np.int8)
    region = np.ones(z.size, np.uint8)
    runs = []
    for known in (True, False):
        field, ref = refiner_for(z)
        flips = []
        for _ in range(6):
            epoch = ref.new_epoch()
            if known:
                n, made, angles = split_round(ref, energy, dominant, 1.0, 0.0, region,
                                              angles=True)
                live = np.flatnonzero((ref.TI[:ref.slots, halfedge.TA] >= 0)
                                      & (ref.TI[:ref.slots, halfedge.TSTAMP] >= epoch))
                assert n > 0 and sorted(made) == list(live)
                for t, a in zip(made, angles):
                    (r0, c0), (r1, c1), (r2, c2) = ref.VI[ref.TI[t, :3]][:, :2]
                    assert a == geometry.min_angle(r0, c0, r1, c1, r2, c2, ref.sx, ref.sy)
                flips.append(swap(ref, 0.7, rounds=1, known=(made, angles)))
            else:
                split_round(ref, energy, dominant, 1.0, 0.0, region)
                flips.append(swap(ref, 0.7, rounds=1))
        runs.append((ref, flips))
    (a, fa), (b, fb) = runs
    assert fa == fb and sum(fa) > 50
    nt = a.slots
    assert np.array_equal(a.TI[:nt], b.TI[:nt])
    assert np.array_equal(a.terr[:nt].view(np.int64), b.terr[:nt].view(np.int64))
    assert_mesh_ok(a.export(), field)


def test_split_pass_never_splits_an_edge_between_fixed_vertices():
    # the same active triangle as above, but with its three corners fixed (a tile's
    # border vertices): no edge between them may split, so the split goes inside
    z, field, ref, energy, dominant, region = one_active_square()
    corners = {(0, 0), (32, 0), (32, 32), (0, 32)}
    for r, c in corners:
        ref.fixed[ref.vid[r * 33 + c]] = 1
    assert split_round(ref, energy, dominant, 16.0, 1.0, region) == 1
    gm = ref.export()
    assert_mesh_ok(gm, field)
    new = [tuple(v) for v in gm.vertices if tuple(v) not in corners]
    (r, c), = new
    # strictly inside the lower-left triangle: not on any of its edges
    assert 0 < c < r < 32
    assert gm.n_triangles == 4  # 1 -> 3 beside the untouched upper-right triangle


def test_sym3_eigvals_match_numpy():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        m = a @ a.T
        ev = removal.sym3_eigvals(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2])
        assert np.allclose(ev, np.linalg.eigvalsh(m), atol=1e-9)


def test_centre_and_spread_rule_out_only_curved_stars():
    # the removal pass's shortcut: q - p >= delta_lambda (+ 1e-12) means the two
    # smaller eigenvalues sym3_eigvals gives are not both below delta_lambda, even
    # with delta_lambda just under q - p; stars of unit normals, flat to curved
    rng = np.random.default_rng(1)
    for i in range(3000):
        k = int(rng.integers(3, 12))
        n = rng.normal(size=(k, 3)) * (10.0 ** rng.uniform(-5, 0), 10.0 ** rng.uniform(-5, 0), 1)
        if i % 3 == 0:
            n[:, 1] = 0.0  # a ridge: one small eigenvalue exactly 0
        n /= np.linalg.norm(n, axis=1)[:, None]
        m = n.T @ n / k
        a = (m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2])
        q, p = removal._centre_spread(*a)
        if p < 0.0:
            continue
        l0, l1, _ = removal.sym3_eigvals(*a)
        for dl in (q - p - 1e-12, np.nextafter(q - p - 1e-12, -1.0), 0.5 * (q - p)):
            if q - p >= dl + 1e-12:
                assert not (l0 < dl and l1 < dl)


def test_normal_eigenvalues_flat_and_ridge():
    ring = np.empty(halfedge.MAXPOLY, np.int64)
    tris = np.empty(halfedge.MAXPOLY, np.int64)
    for spike, flat in ((0.0, True), (3.0, False)):
        z = np.zeros((5, 5))
        z[2, 2] = spike  # a spike: normals vary in both directions
        field = HeightField.from_array(z)
        ref = HalfEdgeMesh(field.z)
        ref.load(full_grid_mesh(field))
        v = int(ref.vid[2 * 5 + 2])
        l0, l1 = removal.normal_eigvals(ref.z, ref.ncols, ref.TI, ref.VI, v, 1.0, 1.0, ring, tris)
        if flat:
            assert l0 == pytest.approx(0, abs=1e-12) and l1 == pytest.approx(0, abs=1e-12)
        else:
            assert l0 > 0.05 and l1 > 0.05


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rows=st.integers(2, 24), cols=st.integers(2, 24), seed=st.integers(0, 10_000),
       bound=st.sampled_from([0.0, 0.3, 1.0, 5.0]))
def test_random_fields_complete_and_clean_up_within_bound(rows, cols, seed, bound):
    rng = np.random.default_rng(seed)
    z = np.round(rng.normal(size=(rows, cols)).cumsum(axis=0).cumsum(axis=1), 2)
    field, ref = refiner_for(z)
    complete(ref, bound)
    clean_up(ref, bound, alpha=0.5)
    assert_mesh_ok(ref.export(), field, max_error=bound)


def test_state_capacity_stays_within_what_a_triangulation_can_use():
    # vertices are distinct samples and a triangulation of n points has < 2n triangles:
    # however much a caller reserves, triangle capacity stops there
    z = np.zeros((30, 40))
    n = z.size
    hm = HalfEdgeMesh(z, cap_v=64, cap_t=128)
    hm.ensure(10 * n, 40 * n)
    assert len(hm.TI) <= 2 * n + 1024
    assert len(hm.VI) >= n and len(hm.TI) >= 2 * n  # still room for the full grid mesh
    # and a full-resolution mesh built through it is exact and complete
    import heightmesh

    rng = np.random.default_rng(3)
    f = HeightField.from_array(rng.normal(0, 5, (30, 40)).round(2))
    r = heightmesh.mesh(f, max_error=0.0)
    assert r.mesh.n_triangles == 2 * 29 * 39 and r.summary["max_error"] == 0.0
    assert_mesh_ok(r.mesh, f, max_error=0.0)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), pts=st.lists(st.tuples(st.integers(0, 30), st.integers(0, 40)),
                                                  min_size=3, max_size=3),
       scale=st.sampled_from([1e-3, 1.0, 1e3, 1e6]), quantised=st.booleans())
def test_fast_scan_is_exact_where_the_bound_is(seed, pts, scale, quantised):
    # the kernels' scan: within delta of the evaluator's error, on the same side of
    # the bound, and the evaluator's own answer at the bound (ties included)
    rng = np.random.default_rng(seed)
    z = rng.normal(0, scale, (31, 41))
    if quantised:
        z = np.round(z / scale * 4) * scale / 4  # many exact ties
    z = z.ravel()
    (r0, c0), (r1, c1), (r2, c2) = pts
    exact, w_exact = geometry.exact_scan(z, z, 41, r0, c0, r1, c1, r2, c2)
    delta = geometry.scan_delta(z)
    fast, w = geometry.scan(z, z, 41, delta, r0, c0, r1, c1, r2, c2, np.inf, np.inf)
    assert abs(fast - exact) <= delta
    if exact > 0:
        assert w >= 0
    for bound in (exact, np.nextafter(exact, 0.0), np.nextafter(exact, np.inf), 0.5 * exact):
        got, _ = geometry.scan(z, z, 41, delta, r0, c0, r1, c1, r2, c2, bound, np.inf)
        assert (got > bound) == (exact > bound)
    # a scan told to stop above the exact maximum never reports more
    got, _ = geometry.scan(z, z, 41, delta, r0, c0, r1, c1, r2, c2, exact, exact)
    assert got <= exact
    if exact > 0:  # and one told to stop below it says "above"
        got, _ = geometry.scan(z, z, 41, delta, r0, c0, r1, c1, r2, c2, 0.5 * exact, 0.5 * exact)
        assert got > 0.5 * exact


def test_fixed_vertices_stay_and_edges_between_them_stay_whole():
    # the tiled meshing fixes tile-border vertices: no pass may remove one, and no
    # pass may split an edge between two of them (the border is within the bound
    # here, so the completion never needs to)
    rows, cols = 49, 57
    y, x = np.mgrid[0:rows, 0:cols]
    z = fbm(rows, cols, seed=11) * (x * (cols - 1 - x) * y * (rows - 1 - y)) / (cols * rows) ** 2 * 64
    z[0, :] = z[-1, :] = z[:, 0] = z[:, -1] = 0.0
    field, ref = refiner_for(z)
    border = sorted({(r, c) for r in range(0, rows, 8) for c in (0, cols - 1)}
                    | {(r, c) for c in range(0, cols, 8) for r in (0, rows - 1)}
                    | {(0, 0), (0, cols - 1), (rows - 1, 0), (rows - 1, cols - 1)})
    inner = [(24, 20), (10, 40), (30, 30)]
    pts = border + inner
    vids = ref.insert_samples([r * cols + c for r, c in pts])
    assert (vids >= 0).all()
    ref.fixed[vids] = 1
    # free vertices inside, so the level split has edges it may split
    free = [(r, c) for r in range(4, rows - 4, 6) for c in range(4, cols - 4, 6)
            if (r, c) not in inner]
    assert (ref.insert_samples([r * cols + c for r, c in free]) >= 0).all()
    # every triangle active and the finest level's energy huge: splits everywhere
    energy = np.full((rows, cols), 1e9)
    dominant = np.ones((rows, cols), np.int8)
    region = np.ones(z.size, np.uint8)
    def border_vertices(gm):
        return {tuple(v) for v in gm.vertices if v[0] in (0, rows - 1) or v[1] in (0, cols - 1)}

    splits = 0
    for _ in range(4):
        splits += split_round(ref, energy, dominant, 1.0, 0.0, region)
        swap(ref, 0.7, rounds=1)
    assert splits > 100
    assert border_vertices(ref.export()) == set(border)  # (b) in the level split
    remove_flat_vertices(ref, 1.0)  # a threshold every vertex passes
    complete(ref, 0.5)
    clean_up(ref, 0.5, alpha=0.7)
    from heightmesh.cleanup import reduce_to

    reduce_to(ref, 2)
    gm = ref.export()
    have = {tuple(v) for v in gm.vertices}
    assert set(pts) <= have  # (a) every fixed vertex is still there
    # (b) no vertex appeared on the border between the fixed ones
    assert border_vertices(gm) == set(border)
    assert_mesh_ok(gm, field)
    # and without the cap the bound held throughout: the same run, capped at nothing
    field2, ref2 = refiner_for(z)
    v2 = ref2.insert_samples([r * cols + c for r, c in pts])
    ref2.fixed[v2] = 1
    complete(ref2, 0.5)
    clean_up(ref2, 0.5, alpha=0.7)
    gm2 = ref2.export()
    assert set(pts) <= {tuple(v) for v in gm2.vertices}
    assert_mesh_ok(gm2, field2, max_error=0.5)


def test_completion_refuses_to_split_a_fixed_border_edge():
    # a border that is not within the bound: the completion says so instead of
    # splitting an edge between two fixed vertices (or leaving the bound broken)
    z = fbm(33, 33, seed=4)
    field, ref = refiner_for(z)
    ref.fixed[:4] = 1  # the four corners: the border edges run between them
    with pytest.raises(RuntimeError, match="fixed border"):
        complete(ref, 0.01)


@settings(max_examples=2000, deadline=None)
@given(a=st.integers(-128, 128), b=st.integers(-(1 << 40), 1 << 40),
       lo=st.integers(-(1 << 20), 1 << 20), width=st.integers(0, 256))
def test_a_row_span_from_float_divisions_is_the_integer_one(a, b, lo, width):
    # the small triangles' scan narrows each row by float divisions: for the edge
    # functions of a box (|a| up to its size, b up to a column times it, and far
    # beyond) the result is the integer floor divisions' to the column
    from heightmesh.evaluation import _span

    hi = lo + width
    assert geometry._float_span(a, b, lo, hi) == _span(a, b, lo, hi)
    # near the integers where a rounded quotient would go wrong
    for bb in (b - b % a - 1, b - b % a, b - b % a + 1) if a else ():
        assert geometry._float_span(a, bb, lo, hi) == _span(a, bb, lo, hi)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), r0=st.integers(0, 12), c0=st.integers(0, 12),
       d=st.lists(st.integers(-8, 8), min_size=4, max_size=4), quantised=st.booleans(),
       holes=st.booleans(), stop=st.sampled_from([np.inf, 0.0, 0.3, -1.0]))
def test_box_scan_is_the_exact_scan_to_the_bit(seed, r0, c0, d, quantised, holes, stop):
    # the small triangles' exact scan takes each row's span from float divisions
    # instead of integer ones: the same error bits and the same worst sample (ties and
    # NaN included)
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 1.0, (21, 21))
    if quantised:
        z = np.round(z * 2) / 2  # many exact ties
    zs = z.copy()
    if holes:
        zs[rng.random(z.shape) < 0.2] = np.nan
    z, zs = z.ravel(), zs.ravel()
    r1, c1, r2, c2 = r0 + d[0], c0 + d[1], r0 + d[2], c0 + d[3]
    r1, c1, r2, c2 = (min(max(v, 0), 20) for v in (r1, c1, r2, c2))
    want = geometry.exact_scan_until(z, zs, 21, r0, c0, r1, c1, r2, c2, stop)
    got = geometry.exact_box_until(z, zs, 21, r0, c0, r1, c1, r2, c2, stop)
    assert got[1] == want[1]
    assert np.float64(got[0]).tobytes() == np.float64(want[0]).tobytes()
