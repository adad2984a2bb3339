"""Property tests of the whole pipeline: random height fields in, a correct mesh out.

Every example goes through ``heightmesh.pipeline.mesh`` and then through the
full checker (``helpers.assert_mesh_ok``): topology, coverage of exactly the
valid cells, orientation, no degenerate or duplicate faces and, with a bound,
a brute-force maximum error. Settings are derandomized so CI sees the same
examples every run; raise ``max_examples`` locally for a longer search.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from heightmesh.meshcheck import brute_force_max_error
from heightmesh.heightfield import HeightField
from heightmesh.pipeline import MeshOptions, mesh
from helpers import assert_mesh_ok

FAST = settings(derandomize=True, deadline=None, max_examples=80,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
FEWER = settings(FAST, max_examples=40)
# informational xfail tests: no shrinking, the first counterexample is enough
NO_SHRINK = settings(FAST, max_examples=25, phases=[Phase.explicit, Phase.generate])

DTYPES = ["uint8", "int16", "uint16", "float32", "float64"]
KINDS = ["constant", "plane", "walk", "walk2d", "noise", "steps", "smooth", "spikes"]
MASKS = ["none", "none", "holes", "border", "checker", "blob"]
ERRORS = ["zero", "small", "medium", "large"]


# ---------------------------------------------------------------- generators

def _raw(kind: str, rows: int, cols: int, rng: np.random.Generator) -> np.ndarray:
    r, c = np.mgrid[0:rows, 0:cols].astype(np.float64)
    if kind == "constant":
        return np.full((rows, cols), rng.uniform(-50, 50))
    if kind == "plane":
        a, b = rng.uniform(-3, 3, size=2)
        return a * r + b * c + rng.uniform(-10, 10)
    if kind == "walk":
        return np.cumsum(rng.normal(size=(rows, cols)), axis=1)
    if kind == "walk2d":
        return rng.normal(size=(rows, cols)).cumsum(axis=0).cumsum(axis=1) / 4
    if kind == "noise":
        return rng.uniform(-20, 20, size=(rows, cols))
    if kind == "steps":
        k = int(rng.integers(1, 5))
        cuts_c = np.sort(rng.integers(0, cols, size=k))
        cuts_r = np.sort(rng.integers(0, rows, size=k))
        return (np.searchsorted(cuts_c, c, side="right") * rng.uniform(1, 30)
                + np.searchsorted(cuts_r, r, side="right") * rng.uniform(-20, 20))
    if kind == "smooth":
        fx, fy = rng.uniform(0.05, 0.6, size=2)
        return 20 * np.sin(fx * c + rng.uniform(0, 6)) * np.cos(fy * r) + 0.05 * r * c
    if kind == "spikes":
        z = np.zeros((rows, cols))
        n = max(1, rows * cols // 50)
        z[rng.integers(0, rows, n), rng.integers(0, cols, n)] = rng.uniform(-40, 80, n)
        return z
    raise AssertionError(kind)


def _cast(z: np.ndarray, dtype: str, rng: np.random.Generator) -> np.ndarray:
    """The values a raster of `dtype` would hold, as float64."""
    if dtype in ("uint8", "int16", "uint16"):
        info = np.iinfo(dtype)
        lo, hi = float(z.min()), float(z.max())
        span = hi - lo
        # integer rasters: map onto a random slice of the type's range
        room = float(info.max) - float(info.min)
        scale = 1.0 if span == 0 else min(room / span, float(rng.choice([1, 2, 10, 100])))
        zz = np.round((z - lo) * scale)
        base = rng.uniform(info.min, info.max - zz.max()) if zz.max() < room else info.min
        zz = np.clip(np.round(zz + base), info.min, info.max)
        return zz.astype(dtype).astype(np.float64)
    if dtype == "float32":
        return (z * rng.choice([1.0, 0.01, 37.5])
                + rng.choice([0.0, 1000.0, -250.0])).astype(np.float32).astype(np.float64)
    return z * rng.choice([1.0, 1e-3, 123.456]) + rng.choice([0.0, 8848.86, -412.0])


def _mask(kind: str, rows: int, cols: int, rng: np.random.Generator) -> np.ndarray | None:
    if kind == "none":
        return None
    if kind == "holes":
        return rng.random((rows, cols)) > rng.uniform(0.02, 0.3)
    if kind == "border":
        w = int(rng.integers(1, 3))
        v = np.zeros((rows, cols), bool)
        v[w:rows - w, w:cols - w] = True
        return v
    if kind == "checker":
        b = int(rng.integers(2, 6))
        r, c = np.mgrid[0:rows, 0:cols]
        return ((r // b + c // b) % 2 == 0) | (rng.random((rows, cols)) < 0.1)
    if kind == "blob":
        r, c = np.mgrid[0:rows, 0:cols]
        r0, c0 = rng.uniform(0, rows), rng.uniform(0, cols)
        rad = rng.uniform(0.3, 0.8) * max(rows, cols)
        return (r - r0) ** 2 + (c - c0) ** 2 < rad ** 2
    raise AssertionError(kind)


@st.composite
def fields(draw, min_side=2, max_side=64, masks=True, quantize=False):
    rows = draw(st.integers(min_side, max_side))
    cols = draw(st.integers(min_side, max_side))
    kind = draw(st.sampled_from(KINDS))
    dtype = draw(st.sampled_from(DTYPES))
    mask_kind = draw(st.sampled_from(MASKS if masks else ["none"]))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    z = _cast(_raw(kind, rows, cols, rng), dtype, rng)
    if quantize:
        # multiples of 2**-8, well inside 2**24: z + 2**k stays exact for k <= 20
        z = np.round(z * 256.0) / 256.0
    valid = _mask(mask_kind, rows, cols, rng)
    f = HeightField.from_array(z, valid=valid, dtype=dtype)
    assume(f.valid_cells().any())
    return f


def _bound(field: HeightField, which: str) -> float:
    v = field.z[field.valid]
    span = float(v.max() - v.min())
    if which == "zero":
        return 0.0
    frac = {"small": 0.01, "medium": 0.1, "large": 0.5}[which]
    return frac * span if span > 0 else {"small": 0.01, "medium": 0.5, "large": 5.0}[which]


def _slack(field: HeightField) -> float:
    """Rounding room between errors measured on differently-shifted heights."""
    v = field.z[field.valid]
    return 1e-9 * float(v.max() - v.min()) + 64 * np.finfo(float).eps * float(np.abs(v).max())


def _levels_no_time(levels):
    return [{k: v for k, v in lv.items() if k != "seconds"} for lv in levels]


def _same_mesh(a, b):
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)


# ---------------------------------------------------------------- the bound

@pytest.mark.slow
@FAST
@given(fields(), st.sampled_from(ERRORS))
def test_max_error_bound_holds(field, which):
    E = _bound(field, which)
    result = mesh(field, MeshOptions(max_error=E))
    assert_mesh_ok(result.mesh, field, max_error=E)
    assert result.summary["max_error"] <= E
    assert not result.capped


def test_zero_max_error_regression():
    """Found by test_max_error_bound_holds: with bound 0 the bound-keeping guard of the
    xi swaps was off (``bound > 0.0`` in swap.swap_pass), so clean-up broke the bound."""
    z = np.array([[206., 204, 203], [207, 205, 204], [207, 206, 205], [208, 207, 205],
                  [209, 208, 206]])
    field = HeightField.from_array(z)
    result = mesh(field, MeshOptions(max_error=0.0))
    # measured: 0.3333 at (row 3, col 1); with max_error=0.1 the same vertices give 0
    assert result.summary["max_error"] == 0.0
    assert_mesh_ok(result.mesh, field, max_error=0.0)


@FEWER
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=2, max_side=12),
                  elements=st.floats(-1000, 1000, allow_nan=False, width=32)),
       st.sampled_from([0.0, 0.5, 3.0]))
def test_max_error_bound_arbitrary_values(z, E):
    """Small arrays straight from hypothesis (shrinks well when it fails)."""
    field = HeightField.from_array(z)
    result = mesh(field, MeshOptions(max_error=E))
    assert_mesh_ok(result.mesh, field, max_error=E)
    assert result.summary["max_error"] <= E


@FEWER
@given(fields())
def test_no_error_option_reports_the_true_error(field):
    result = mesh(field, MeshOptions())
    assert_mesh_ok(result.mesh, field)
    bf, _, _ = brute_force_max_error(result.mesh, field)
    assert result.summary["max_error"] == pytest.approx(bf, rel=0, abs=_slack(field)), \
        (result.summary["max_error"], bf)


# ---------------------------------------------------------------- invariance

@FEWER
@given(fields(quantize=True), st.sampled_from(["none", "zero"] + ERRORS), st.integers(0, 20))
def test_adding_a_power_of_two_changes_nothing(field, which, k):
    c = float(2 ** k)
    z2 = field.z + c
    v = field.valid
    assert np.array_equal(z2[v] - c, field.z[v]), "test setup: the shift must be exact"
    shifted = HeightField.from_array(z2, valid=v, dtype=field.dtype)
    E = None if which == "none" else _bound(field, which)
    a = mesh(field, MeshOptions(max_error=E))
    b = mesh(shifted, MeshOptions(max_error=E))
    _same_mesh(a, b)
    for key in ("max_error", "rms_error", "mean_error", "worst", "meshed_samples",
                "unmeshed_samples"):
        assert a.summary[key] == b.summary[key], key
    assert _levels_no_time(a.levels) == _levels_no_time(b.levels)


# informational (the reliability notes' M10); the measured figures are in docs/method.md,
# "Invariances"
SCALE_XFAIL_REASON = ("informational (M10): scaling heights and bound can move faces, through "
                      "the delta-lambda removal (docs/method.md, Invariances)")
SCALE_NO_REMOVAL_XFAIL_REASON = ("informational (M10): with --delta-lambda 0 a swap tie can still "
                                 "move an edge (docs/method.md, Invariances)")


def _scaled_pair(field, which, k, **kw):
    s = float(2.0 ** k)
    scaled = HeightField.from_array(field.z * s, valid=field.valid, dtype=field.dtype)
    E = _bound(field, which)
    a = mesh(field, MeshOptions(max_error=E, **kw))
    b = mesh(scaled, MeshOptions(max_error=E * s, **kw))
    assert_mesh_ok(b.mesh, scaled, max_error=E * s)
    return a, b


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=SCALE_XFAIL_REASON)
@NO_SHRINK
@given(fields(quantize=True, masks=False), st.sampled_from(["small", "medium"]),
       st.sampled_from([-2, -1, 1, 3]))
def test_scaling_heights_and_bound_keeps_faces(field, which, k):
    a, b = _scaled_pair(field, which, k)
    _same_mesh(a, b)


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=SCALE_NO_REMOVAL_XFAIL_REASON)
@NO_SHRINK
@given(fields(quantize=True), st.sampled_from(["small", "medium"]),
       st.sampled_from([-2, -1, 1, 3]))
def test_scaling_heights_and_bound_keeps_faces_without_vertex_removal(field, which, k):
    """With delta-lambda 0 every decision should be scale-free: errors against bounds,
    wavelet energies against delta-d and tau (defaults scale with the heights), plan angles."""
    a, b = _scaled_pair(field, which, k, delta_lambda=0.0)
    _same_mesh(a, b)


# ---------------------------------------------------------------- special shapes

def _constant(value, dtype):
    if dtype.startswith("float"):
        return float(np.asarray(value).astype(dtype))
    return float(np.clip(round(value), np.iinfo(dtype).min, np.iinfo(dtype).max))


@FEWER
@given(st.integers(2, 64), st.integers(2, 64), st.sampled_from(DTYPES),
       st.floats(-5000, 5000, allow_nan=False), st.sampled_from([None, 0.0, 1.0]))
def test_constant_raster_is_two_triangles(rows, cols, dtype, value, E):
    value = _constant(value, dtype)
    field = HeightField.from_array(np.full((rows, cols), value), dtype=dtype)
    result = mesh(field, MeshOptions(max_error=E))
    assert_mesh_ok(result.mesh, field, max_error=0.0)
    assert result.mesh.n_triangles == 2
    assert result.mesh.n_vertices == 4
    assert result.summary["max_error"] == 0.0


@pytest.mark.parametrize("E", [None, 0.0])
def test_constant_raster_regression(E):
    """Found by test_constant_raster_is_two_triangles: the interior interpolation
    (w0 z0 + w1 z1 + w2 z2) / A was not exact on a constant triangle, so 0.001 reported
    2.2e-19 and --max-error 0 inserted a vertex (4 triangles)."""
    field = HeightField.from_array(np.full((4, 6), 0.001))
    result = mesh(field, MeshOptions(max_error=E))
    assert result.summary["max_error"] == 0.0
    assert result.mesh.n_triangles == 2


@FEWER
@given(st.integers(2, 64), st.integers(2, 64),
       st.floats(-4, 4, allow_nan=False), st.floats(-4, 4, allow_nan=False),
       st.floats(-1000, 1000, allow_nan=False))
def test_tilted_plane_is_two_triangles(rows, cols, a, b, c0):
    r, c = np.mgrid[0:rows, 0:cols].astype(np.float64)
    field = HeightField.from_array(a * r + b * c + c0)
    result = mesh(field, MeshOptions(max_error=1e-9))
    assert_mesh_ok(result.mesh, field, max_error=1e-9)
    assert result.mesh.n_triangles == 2
    assert result.summary["max_error"] <= 1e-9


@FEWER
@given(st.integers(2, 64), st.integers(2, 64),
       st.integers(-4, 4), st.integers(-4, 4), st.integers(-1000, 1000))
def test_tilted_plane_without_options_is_two_triangles(rows, cols, a, b, c0):
    """Integer slopes: the plane is exact in floats, so no detail anywhere."""
    r, c = np.mgrid[0:rows, 0:cols].astype(np.float64)
    field = HeightField.from_array(a * r + b * c + c0)
    result = mesh(field, MeshOptions())
    assert_mesh_ok(result.mesh, field, max_error=0.0)
    assert result.mesh.n_triangles == 2


@FEWER
@given(hnp.arrays(np.float64, (2, 2), elements=st.floats(-1e4, 1e4, allow_nan=False)),
       st.sampled_from([None, 0.0, 1.0]))
def test_two_by_two(z, E):
    field = HeightField.from_array(z)
    result = mesh(field, MeshOptions(max_error=E))
    # every sample is a vertex: the error is 0 whatever the diagonal
    assert_mesh_ok(result.mesh, field, max_error=0.0)
    assert result.mesh.n_triangles == 2 and result.mesh.n_vertices == 4
    assert result.summary["max_error"] == 0.0


@FAST
@given(st.integers(2, 64), st.booleans(), st.sampled_from(KINDS), st.sampled_from(ERRORS),
       st.integers(0, 2 ** 32 - 1), st.booleans())
def test_thin_rasters(n, transpose, kind, which, seed, holes):
    rng = np.random.default_rng(seed)
    z = _raw(kind, 2, n, rng)
    valid = (rng.random(z.shape) > 0.15) if holes else None
    if transpose:
        z = z.T
        valid = None if valid is None else valid.T
    field = HeightField.from_array(z, valid=valid)
    assume(field.valid_cells().any())
    E = _bound(field, which)
    result = mesh(field, MeshOptions(max_error=E))
    assert_mesh_ok(result.mesh, field, max_error=E)
    assert result.summary["max_error"] <= E
    if valid is None:
        # a thin raster is one strip: at most 2 triangles per cell
        assert result.mesh.n_triangles <= 2 * (n - 1)


def _islands(size_a, size_b, anti, pad):
    """Two square islands of samples sharing exactly one sample (one mesh vertex)."""
    rows = pad + size_a + size_b - 1 + pad
    cols = rows
    v = np.zeros((rows, cols), bool)
    t = pad + size_a - 1  # the shared sample index
    v[pad:t + 1, pad:t + 1] = True
    v[t:t + size_b, t:t + size_b] = True
    if anti:
        v = v[:, ::-1]
        shared = (t, cols - 1 - t)
    else:
        shared = (t, t)
    return v, shared


@FEWER
@given(st.integers(2, 12), st.integers(2, 12), st.booleans(), st.integers(0, 2),
       st.sampled_from(KINDS), st.sampled_from(["none"] + ERRORS), st.integers(0, 2 ** 32 - 1))
def test_islands_touching_at_one_vertex(size_a, size_b, anti, pad, kind, which, seed):
    valid, shared = _islands(size_a, size_b, anti, pad)
    rng = np.random.default_rng(seed)
    field = HeightField.from_array(_raw(kind, *valid.shape, rng), valid=valid)
    vc = field.valid_cells()
    assert np.count_nonzero(vc) == (size_a - 1) ** 2 + (size_b - 1) ** 2
    E = None if which == "none" else _bound(field, which)
    result = mesh(field, MeshOptions(max_error=E))
    assert_mesh_ok(result.mesh, field, max_error=E)
    if E is not None:
        assert result.summary["max_error"] <= E
    # the shared sample is a corner of both islands, so it must be a vertex,
    # and used by triangles of both islands
    vx = result.mesh.vertices
    hit = np.flatnonzero((vx[:, 0] == shared[0]) & (vx[:, 1] == shared[1]))
    assert len(hit) == 1
    touching = result.mesh.faces[np.any(result.mesh.faces == hit[0], axis=1)]
    rows_of = vx[touching][:, :, 0]
    assert (rows_of < shared[0]).any() and (rows_of > shared[0]).any()


# ---------------------------------------------------------------- determinism

@settings(FAST, max_examples=25)
@given(fields(), st.sampled_from(["none", "zero"] + ERRORS))
def test_same_field_twice_gives_identical_arrays(field, which):
    E = None if which == "none" else _bound(field, which)
    a = mesh(field, MeshOptions(max_error=E))
    b = mesh(HeightField.from_array(field.z.copy(), valid=field.valid.copy()),
             MeshOptions(max_error=E))
    _same_mesh(a, b)
    assert a.mesh.vertices.dtype == b.mesh.vertices.dtype
    assert a.mesh.faces.dtype == b.mesh.faces.dtype
    assert {k: v for k, v in a.summary.items()} == {k: v for k, v in b.summary.items()}
    assert _levels_no_time(a.levels) == _levels_no_time(b.levels)
