"""Wavelet analysis: naming, placement, planes, calibration, orientation, de-noising."""
from __future__ import annotations

import math

import numpy as np
import pytest
import pywt
from hypothesis import given, settings, strategies as st

from heightmesh import wavelets as A
from heightmesh.heightfield import HeightField


def field(z, **kw):
    return HeightField.from_array(np.asarray(z, dtype=np.float64), **kw)


def grid(rows, cols):
    r, c = np.mgrid[0:rows, 0:cols]
    return r.astype(np.float64), c.astype(np.float64)


def vstep(rows, cols, c, h=1.0):
    """z = h for col >= c: the jump lies in cell (c-1, c)."""
    _, cc = grid(rows, cols)
    return (cc >= c) * h


def hstep(rows, cols, r, h=1.0):
    rr, _ = grid(rows, cols)
    return (rr >= r) * h


# -- defaults ----------------------------------------------------------------
def test_default_levels():
    assert A.default_levels((128, 128)) == 4  # the paper: 8x8 squares
    assert A.default_levels((129, 129)) == 4
    assert A.default_levels((256, 1000)) == 5
    assert A.default_levels((1000, 256)) == 5
    assert A.default_levels((15, 400)) == 1
    assert A.default_levels((3, 3)) == 1
    for n in (16, 17, 31, 64, 100, 511, 4097):
        M = A.default_levels((n, n))
        assert 8 <= n / 2 ** M < 16 or M == 1


def test_levels_bounds():
    f = field(np.zeros((100, 130)))
    assert A.max_levels(f.shape) == 6
    a = A.analyse(f, levels=6)
    assert a.grid_shape(6) == (2, 3)
    with pytest.raises(ValueError, match="too many"):
        A.analyse(f, levels=7)
    assert A.max_levels((1, 50)) == 1 and A.max_levels((3, 3)) == 1
    with pytest.raises(ValueError):
        A.analyse(f, levels=0)


def test_unknown_wavelet():
    with pytest.raises(ValueError, match="wavelet"):
        A.analyse(field(np.zeros((16, 16))), wavelet="nope")
    with pytest.raises(ValueError):
        A.analyse(field(np.zeros((16, 16))), wavelet="morl")  # continuous


# -- naming: d1 = cV (psi along x), d2 = cH ------------------------------------
def test_pywavelets_naming_of_bands():
    z = vstep(32, 32, 13)  # varies along columns (x) only
    _, (cH, cV, cD) = pywt.dwt2(z, "bior2.2", mode="periodization")
    core = (slice(4, 12), slice(4, 12))  # away from the wrap-around
    assert np.abs(cV[core]).max() > 0.1
    assert np.abs(cH[core]).max() < 1e-12 and np.abs(cD[core]).max() < 1e-12
    _, (cH, cV, cD) = pywt.dwt2(z.T, "bior2.2", mode="periodization")
    assert np.abs(cH[core]).max() > 0.1 and np.abs(cV[core]).max() < 1e-12


def test_d1_is_vertical_step_d2_horizontal():
    a = A.analyse(field(vstep(64, 64, 29, 5.0)), levels=3)
    b = A.analyse(field(hstep(64, 64, 29, 5.0)), levels=3)
    for m in (1, 2, 3):
        assert np.abs(a.d1[m]).max() > 1.0
        assert np.abs(a.d2[m]).max() < 1e-9 and np.abs(a.d3[m]).max() < 1e-9
        assert np.abs(b.d2[m]).max() > 1.0
        assert np.abs(b.d1[m]).max() < 1e-9 and np.abs(b.d3[m]).max() < 1e-9
        assert (a.dominant(m, 0.5)[a.energy(m) > 0.5] == 1).all()
        assert (b.dominant(m, 0.5)[b.energy(m) > 0.5] == 2).all()


# -- placement: the square containing the step gets the largest coefficient ------
@pytest.mark.parametrize("m", [1, 2, 3, 4])
@pytest.mark.parametrize("shape", [(70, 133), (129, 97)])
def test_step_localisation(m, shape):
    rows, cols = shape
    S = 2 ** m
    for c in sorted({S + 1, 2 * S, 2 * S + S // 2, 3 * S - 1, 3 * S + 1, cols - 2}):
        a = A.analyse(field(vstep(rows, cols, c, 3.0)), levels=m)
        d = np.abs(a.d1[m])
        want = (c - 1) // S  # the square holding cell (c-1, c)
        assert d.shape == a.grid_shape(m)
        col_max = d.max(axis=0)
        assert np.argmax(col_max) == want, (m, c, col_max.round(3))
        assert np.allclose(d, d[:1], atol=1e-9)  # same in every square row
        far = np.abs(np.arange(d.shape[1]) - want) >= 2
        assert col_max[far].max(initial=0) < 1e-9  # nothing far away (2 vanishing moments)
    for r in sorted({S + 1, 2 * S, 2 * S + S // 2, 3 * S + 1, rows - 2}):
        a = A.analyse(field(hstep(rows, cols, r, 3.0)), levels=m)
        d = np.abs(a.d2[m])
        want = (r - 1) // S
        assert np.argmax(d.max(axis=1)) == want
        far = np.abs(np.arange(d.shape[0]) - want) >= 2
        assert d.max(axis=1)[far].max(initial=0) < 1e-9


def test_grid_shapes_cover_raster():
    for rows, cols in [(1, 1), (1, 9), (2, 2), (17, 33), (65, 40), (128, 129)]:
        L = min(3, A.max_levels((rows, cols)))
        a = A.analyse(field(np.random.default_rng(0).random((rows, cols))), levels=L)
        for m in range(1, L + 1):
            ny, nx = a.grid_shape(m)
            assert ny == max(1, math.ceil((rows - 1) / 2 ** m))
            assert nx == max(1, math.ceil((cols - 1) / 2 ** m))
            for arr in (a.d1[m], a.d2[m], a.d3[m], a.energy(m), a.theta(m), a.gx[m]):
                assert arr.shape == (ny, nx)
                assert np.isfinite(arr).all()


# -- planes ------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(128, 128), (101, 77), (33, 200), (9, 9)])
def test_tilted_plane_has_no_detail(shape):
    rr, cc = grid(*shape)
    z = 3.7 * cc - 2.2 * rr + 100.0
    a = A.analyse(field(z))
    scale = 6.0 * max(shape)
    for m in range(1, a.levels + 1):
        assert a.energy(m).max() < 1e-10 * scale, m  # boundary squares included
        gx, gy = a.gradient(m)
        assert np.allclose(gx, 3.7) and np.allclose(gy, -2.2)
        assert np.allclose(a.theta(m), math.atan(3.7 / -2.2))
        assert (a.dominant(m, 1e-6) == 0).all()


def test_first_order_spline_sees_the_plane():
    """bior1.1 behaves as a derivative (eq. 5): a plane is not 'flat' for it."""
    rr, cc = grid(64, 64)
    a = A.analyse(field(2.0 * cc), wavelet="bior1.1", levels=3)
    assert a.energy(2).min() > 0.5


def test_constant_offset_changes_nothing():
    rng = np.random.default_rng(1)
    z = rng.normal(size=(50, 70)).cumsum(1)
    a, b = A.analyse(field(z)), A.analyse(field(z + 1234.5))
    for m in range(1, a.levels + 1):
        assert np.allclose(a.detail(m), b.detail(m), atol=1e-9)
        assert np.allclose(a.theta(m), b.theta(m), atol=1e-9)


# -- calibration: a step of height h gives sqrt(e) ~ h at every level ---------
@pytest.mark.parametrize("wavelet", ["bior2.2", "bior4.4", "bior1.1"])
def test_step_calibration_across_levels(wavelet):
    h = 7.0
    for m in range(1, 6):
        S = 2 ** m
        cols = 6 * S + 1
        vals = []
        for c in range(2 * S + 1, 3 * S + 1):  # every position inside square 2
            a = A.analyse(field(vstep(3 * S + 1, cols, c, h)), levels=m, wavelet=wavelet)
            vals.append(a.energy(m)[:, 2].mean())
        vals = np.array(vals)
        assert abs(vals.mean() - h) < 1e-6 * h, (m, vals.mean())
        # the spread over positions: a step through the very centre of the square
        # looks like a ramp at that scale (symmetric wavelet), the lowest value;
        # Haar blocks miss the square's last cell entirely
        lo, hi = {"bior2.2": (0.2, 1.3), "bior4.4": (0.1, 1.4), "bior1.1": (0.0, 2.01)}[wavelet]
        assert vals.min() >= lo * h and vals.max() < hi * h, (m, vals.round(2))


def test_calibration_is_linear_in_height():
    a = A.analyse(field(vstep(64, 64, 21, 1.0)), levels=3)
    b = A.analyse(field(vstep(64, 64, 21, 250.0)), levels=3)
    for m in (1, 2, 3):
        assert np.allclose(250.0 * a.energy(m), b.energy(m))


# -- orientation ---------------------------------------------------------------
def test_theta_signs():
    rr, cc = grid(64, 64)
    th = A.analyse(field(cc + rr), levels=3).theta(3)  # contours "/"
    assert np.allclose(th, math.pi / 4)
    th = A.analyse(field(cc - rr), levels=3).theta(3)  # contours "\"
    assert np.allclose(th, -math.pi / 4)
    th = A.analyse(field(vstep(64, 64, 30)), levels=3).theta(3)
    gx, gy = A.analyse(field(vstep(64, 64, 30)), levels=3).gradient(3)
    assert np.allclose(np.abs(th[np.abs(gx) > 0]), math.pi / 2)


def test_at_lookup():
    a = A.analyse(field(np.zeros((70, 50))), levels=3)
    j, i = a.at(3, [0.0, 7.99, 8.0, 69.0, 1e9, -5.0], [0.0, 15.5, 16.0, 49.0, 1e9, -1.0])
    ny, nx = a.grid_shape(3)
    assert j.tolist() == [0, 0, 1, min(8, ny - 1), ny - 1, 0]
    assert i.tolist() == [0, 1, 2, min(6, nx - 1), nx - 1, 0]


def test_dominant_threshold():
    rng = np.random.default_rng(2)
    a = A.analyse(field(rng.normal(size=(64, 64))), levels=3)
    assert (a.dominant(2, 1e9) == 0).all()
    D = np.abs(a.detail(2))
    assert (a.dominant(2, -1.0) == np.argmax(D, 0) + 1).all()
    assert a.dominant(2, 0.1).dtype == np.int8


# -- nodata ------------------------------------------------------------------
def test_nodata_is_filled_for_analysis_only():
    rr, cc = grid(60, 80)
    z = 0.5 * cc + 0.2 * rr
    z[10:30, 20:45] = np.nan
    z[:, -3:] = np.nan
    f = field(z)
    filled = A.fill_invalid(f.z, f.valid)
    assert np.array_equal(filled[f.valid], f.z[f.valid])
    assert np.isfinite(filled).all()
    lo, hi = np.nanmin(z), np.nanmax(z)
    assert filled.min() >= lo - 1e-9 and filled.max() <= hi + 1e-9
    a = A.analyse(f)
    for m in range(1, a.levels + 1):
        assert np.isfinite(a.energy(m)).all()
    # all-invalid input does not crash
    A.analyse(field(np.full((20, 20), np.nan)))


# -- de-noising -----------------------------------------------------------------
def test_denoise_reduces_noise():
    rng = np.random.default_rng(3)
    rr, cc = grid(130, 117)
    clean = 40 * np.sin(cc / 17.0) + 25 * np.cos(rr / 23.0) + 0.05 * rr * cc / 10
    clean[(rr > 60) & (cc > 50)] += 30.0  # a cliff the de-noiser should keep
    noisy = clean + rng.normal(0, 2.0, clean.shape)
    noisy[5:9, 100:110] = np.nan
    f = field(noisy)
    g = A.denoise(f)
    ok = f.valid
    rms_before = np.sqrt(np.mean((noisy[ok] - clean[ok]) ** 2))
    rms_after = np.sqrt(np.mean((g.z[ok] - clean[ok]) ** 2))
    assert rms_after < 0.7 * rms_before, (rms_before, rms_after)
    assert np.array_equal(g.valid, f.valid) and np.isnan(g.z[~ok]).all()
    assert g.shape == f.shape
    assert 1.5 < g.meta["denoise"]["sigma"] < 2.5


def test_denoise_keeps_a_smooth_field():
    rr, cc = grid(101, 64)
    z = 100 + 30 * np.sin(cc / 25.0) * np.cos(rr / 31.0) + 0.3 * cc
    for w in (None, "bior2.2"):
        g = A.denoise(field(z), wavelet=w)
        assert np.abs(g.z - z).max() < 0.01, w  # 0.01 % of the relief


# -- suggest -----------------------------------------------------------------------
def test_suggest():
    rr, cc = grid(128, 128)
    z = 0.3 * cc + 5 * np.sin(rr / 9.0)
    s = A.suggest(field(z))
    assert set(s) == {"levels", "delta_d", "tau"}
    assert s["levels"] == 4 and s["delta_d"] > 0 and s["tau"] > 0
    s10 = A.suggest(field(10 * z))
    assert math.isclose(s10["delta_d"], 10 * s["delta_d"], rel_tol=1e-9)
    assert A.suggest(field(np.full((8, 8), 3.0)))["tau"] > 0


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 10_000), rows=st.integers(1, 9), cols=st.integers(1, 9),
       tau=st.sampled_from([0.0, 0.5, 1.0]), specials=st.booleans())
def test_dominant_is_the_first_largest_coefficient(seed, rows, cols, tau, specials):
    # dominant() without stacking the three details: k of the first largest |d^k| (as
    # numpy's argmax over the stack), 0 unless that is above tau, and 0 on any NaN
    rng = np.random.default_rng(seed)
    d = [np.round(rng.normal(size=(rows, cols)) * 2) / 2 for _ in range(3)]  # many ties
    if specials:
        for x in d:
            u = rng.random(x.shape)
            x[u < 0.1] = np.nan
            x[(u >= 0.1) & (u < 0.2)] = -0.0
            x[(u >= 0.2) & (u < 0.25)] = -np.inf
    a = A.analyse(field(np.zeros((8, 8))), levels=1)
    a.d1[1], a.d2[1], a.d3[1] = d
    stacked = np.abs(np.stack(d))
    want = np.where(stacked.max(axis=0) > tau, np.argmax(stacked, axis=0) + 1, 0)
    got = a.dominant(1, tau)
    assert got.dtype == np.int8 and got.shape == (rows, cols)
    assert np.array_equal(got, want)
