"""heightmesh.dwt: one level of pywt.dwt2 (periodization) and the coefficient
placement, made in numba; both must give PyWavelets' / numpy's numbers bit for bit,
or every mesh would move."""
from __future__ import annotations

import numpy as np
import pywt
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from heightmesh.dwt import dwt2_level, place
from heightmesh.wavelets import _neighbours, _resample

WAVELETS = ["bior2.2", "haar", "db4", "bior4.4", "sym3", "coif1", "rbio3.1"]
finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)


def same_bits(a, b):
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


@st.composite
def raster(draw):
    rows = draw(st.integers(1, 40)) * 2
    cols = draw(st.integers(1, 40)) * 2
    x = draw(arrays(np.float64, (rows, cols), elements=finite))
    scale = draw(st.sampled_from([1.0, 1e-3, 1e3, 0.0]))
    return x * scale if scale else np.round(x)


@settings(max_examples=150, deadline=None)
@given(raster(), st.sampled_from(WAVELETS))
def test_dwt2_level_is_pywt_bit_for_bit(x, name):
    w = pywt.Wavelet(name)
    want_a, want_d = pywt.dwt2(x, w, mode="periodization")
    got_a, got_d = dwt2_level(x, w)
    assert same_bits(got_a, want_a)  # signed zeros included
    for g, e in zip(got_d, want_d):
        assert same_bits(g, e)


def test_dwt2_level_on_a_padded_terrain():
    """A smooth surface with noise, the size of a padded bench raster's coarse levels."""
    rng = np.random.default_rng(7)
    r, c = np.mgrid[0:384, 0:256]
    x = np.sin(r / 17.0) * 300.0 + np.cos(c / 23.0) * 120.0 + rng.normal(0, 0.5, r.shape)
    for name in ("bior2.2", "haar"):
        w = pywt.Wavelet(name)
        a = x
        for _ in range(4):  # level by level, as the analysis runs
            want = pywt.dwt2(a, w, mode="periodization")
            got = dwt2_level(a, w)
            assert same_bits(got[0], want[0])
            assert all(same_bits(g, e) for g, e in zip(got[1], want[1]))
            a = got[0]


def test_odd_and_short_axes_fall_back_to_pywt():
    w = pywt.Wavelet("bior2.2")
    for shape in ((7, 10), (10, 7), (4, 12), (12, 4)):
        x = np.arange(np.prod(shape), dtype=np.float64).reshape(shape) ** 1.5
        want = pywt.dwt2(x, w, mode="periodization")
        got = dwt2_level(x, w)
        assert same_bits(got[0], want[0])


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.sampled_from([0.0, 0.5, -0.5, 1.0, 0.49]),
       st.sampled_from([0.0, 0.5, -1.0, 0.51]), st.integers(0, 3), st.integers(0, 3),
       st.data())
def test_place_is_the_two_resamples(n0, n1, t0, t1, s0, s1, data):
    band = data.draw(arrays(np.float64, (n0, n1),
                            elements=st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.5, -2.5, 3.0])))
    ny = data.draw(st.integers(1, n0 + 2))
    nx = data.draw(st.integers(1, n1 + 2))
    want = _resample(_resample(band, 0, t0, s0, ny), 1, t1, s1, nx)
    got = place(band, _neighbours(n0, t0, s0, ny), _neighbours(n1, t1, s1, nx))
    assert same_bits(got, want)  # ties (|a| = |b|) keep the first, as np.where does


def test_small_and_large_bands_place_alike():
    """``place`` runs small bands on one thread (``_place_serial``) and large ones in
    parallel (``_place``): the same choice either way, bit for bit, on both sides of
    the size where it switches."""
    from heightmesh.dwt import PARALLEL_PLACE, _place, _place_serial

    rng = np.random.default_rng(3)
    side = int(np.sqrt(PARALLEL_PLACE))
    for n in (side - 1, side, side + 1):
        band = np.round(rng.normal(0, 3, (n + 2, n + 3)) * 4) / 4  # ties in magnitude
        rows = _neighbours(n + 2, 0.49, 1, n)
        cols = _neighbours(n + 3, -0.5, 0, n)
        want = _resample(_resample(band, 0, 0.49, 1, n), 1, -0.5, 0, n)
        args = [np.ascontiguousarray(band)] + [a.astype(np.int64) for a in (*rows, *cols)]
        a = np.empty((n, n))
        b = np.empty((n, n))
        _place(*args, a)
        _place_serial(*args, b)
        assert same_bits(a, want) and same_bits(b, want)
        assert same_bits(place(band, rows, cols), want)


def test_large_and_small_levels_transform_alike():
    """A level of PARALLEL_DWT samples or more runs in parallel (``_dwt2``), a smaller
    one on one thread (``_dwt2_serial``): PyWavelets' numbers either way."""
    from heightmesh.dwt import PARALLEL_DWT

    rng = np.random.default_rng(11)
    side = int(np.sqrt(PARALLEL_DWT))
    for shape in ((side, side - 2), (side, side), (side + 2, side)):
        x = rng.normal(0, 50, shape).cumsum(axis=1)
        for name in ("bior2.2", "haar"):
            w = pywt.Wavelet(name)
            want_a, want_d = pywt.dwt2(x, w, mode="periodization")
            got_a, got_d = dwt2_level(x, w)
            assert same_bits(got_a, want_a)
            assert all(same_bits(g, e) for g, e in zip(got_d, want_d))
