"""heightmesh.earth: ECEF placement, tile frames, the Earth's curvature, grid convergence,
heights above a geoid or the ellipsoid, float32 precision."""
from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from affine import Affine
from pyproj import CRS, Proj, Transformer

from heightmesh.coords import output_frame
from heightmesh.earth import (column_major, enu_axes, from_column_major, placement,
                              tile_frame, to_local)
from heightmesh.heightfield import HeightField

R_MEAN = 6_371_000.0


def _flat(size=513, pixel=16.0, e0=492000.0, n0=5210000.0, crs="EPSG:32633", h=0.0):
    t = Affine(pixel, 0.0, e0, 0.0, -pixel, n0)
    return HeightField.from_array(np.full((size, size), h), transform=t, crs=crs)


def test_enu_axes_are_the_ellipsoid_frame():
    to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    for lon, lat in ((15.0, 47.0), (-120.5, -33.2), (179.9, 80.0)):
        axes = enu_axes(lon, lat)
        np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-15)
        assert np.linalg.det(axes) == pytest.approx(1.0)
        p0 = np.array(to_ecef.transform(lon, lat, 0.0))
        up = np.array(to_ecef.transform(lon, lat, 1.0)) - p0
        north = np.array(to_ecef.transform(lon, lat + 1e-6, 0.0)) - p0
        np.testing.assert_allclose(up / np.linalg.norm(up), axes[:, 2], atol=1e-8)
        np.testing.assert_allclose(north / np.linalg.norm(north), axes[:, 1], atol=1e-6)


def test_column_major_round_trip():
    m = np.arange(16.0).reshape(4, 4)
    cm = column_major(m)
    assert cm[:4] == [0.0, 4.0, 8.0, 12.0]  # first column first
    np.testing.assert_array_equal(from_column_major(cm), m)


def test_an_8_km_raster_drops_below_the_flat_enu_plane():
    """4 km from the centre the ellipsoid lies d²/2R ≈ 1.26 m below the tangent plane;
    a flat ENU placement would be off by more than a 1 m bound."""
    f = _flat()
    pl = placement(output_frame(f), f.crs)
    e0, n0 = 492000.0 + 256.5 * 16.0, 5210000.0 - 256.5 * 16.0  # centre sample
    world = tile_frame(pl, e0, n0, 0.0)
    for de, dn in ((4096.0, 0.0), (-4096.0, 0.0), (0.0, 4096.0), (0.0, -4096.0)):
        p = to_local(world, pl.to_ecef([e0 + de], [n0 + dn], [0.0]))[0]
        d = math.hypot(p[0], p[1])
        drop = -p[2]
        assert drop > 1.0  # more than the bound: the placement must not be flat
        assert drop == pytest.approx(d * d / (2 * R_MEAN), abs=0.02)
    # the corner, 5.8 km away: 2.6 m
    p = to_local(world, pl.to_ecef([e0 + 4096.0], [n0 + 4096.0], [0.0]))[0]
    assert -p[2] == pytest.approx((p[0] ** 2 + p[1] ** 2) / (2 * R_MEAN), abs=0.03)


def test_utm_grid_north_turns_against_true_north():
    """Near the edge of a UTM zone the grid's north is rotated by the meridian
    convergence (2.6° at 18° E, 60° N in zone 33, central meridian 15° E): the tile
    frame follows true north, so grid north shows up turned by exactly that angle."""
    from pyproj import Transformer

    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True)
    e0, n0 = to_utm.transform(18.0, 60.0)
    f = _flat(e0=e0, n0=n0)
    pl = placement(output_frame(f), f.crs)
    world = tile_frame(pl, e0, n0, 0.0)
    a, b = to_local(world, pl.to_ecef([e0, e0], [n0, n0 + 1000.0], [0.0, 0.0]))
    measured = math.degrees(math.atan2(b[0] - a[0], b[1] - a[1]))  # east of true north
    expected = Proj("EPSG:32633").get_factors(18.0, 60.0).meridian_convergence
    assert abs(expected) > 2.5
    assert measured == pytest.approx(expected, abs=2e-3)  # grid north east of true north


def test_float32_in_the_tile_frame_keeps_millimetres():
    """Positions relative to the tile frame fit float32 to well under a millimetre;
    the same positions as float32 ECEF would be off by decimetres."""
    f = _flat()
    pl = placement(output_frame(f), f.crs)
    rng = np.random.default_rng(1)
    e = 492000.0 + rng.uniform(0, 8192, 2000)
    n = 5210000.0 - rng.uniform(0, 8192, 2000)
    h = rng.uniform(0, 3000, 2000)
    ecef = pl.to_ecef(e, n, h)
    world = tile_frame(pl, e.mean(), n.mean(), h.mean())
    local32 = to_local(world, ecef).astype(np.float32).astype(np.float64)
    back = local32 @ world[:3, :3].T + world[:3, 3]
    assert np.abs(back - ecef).max() < 1e-3
    assert np.abs(ecef.astype(np.float32).astype(np.float64) - ecef).max() > 0.05


def test_heights_above_a_geoid_without_its_grid_warn_and_are_taken_as_ellipsoidal():
    f = _flat(crs=CRS("EPSG:32633+5773").to_wkt(), h=100.0)  # UTM 33N + EGM96 height
    pl = placement(output_frame(f), f.crs)
    if pl.datum == "vertical":  # PROJ has the EGM96 grid here: the geoid is applied
        assert not pl.warnings
        return
    assert pl.datum == "ellipsoid" and pl.georeferenced
    (w,) = pl.warnings
    assert "EGM96 height" in w and "ellipsoid" in w
    assert pl.describe()["vertical_crs"] == "EGM96 height"
    direct = Transformer.from_crs(CRS("EPSG:32633").to_3d(), "EPSG:4978", always_xy=True)
    np.testing.assert_allclose(pl.to_ecef([500000.0], [5200000.0], [100.0])[0],
                               direct.transform(500000.0, 5200000.0, 100.0), atol=1e-6)


def test_heights_in_feet_are_converted_to_metres():
    f = _flat(crs=CRS("EPSG:32633+6360").to_wkt())  # NAVD88 height in US survey feet
    pl = placement(output_frame(f), f.crs)
    assert pl.height_factor == pytest.approx(1200.0 / 3937.0)
    if pl.datum == "ellipsoid":
        assert "converted to metres" in pl.warnings[0]
        direct = Transformer.from_crs(CRS("EPSG:32633").to_3d(), "EPSG:4978", always_xy=True)
        np.testing.assert_allclose(pl.to_ecef([500000.0], [5200000.0], [1000.0])[0],
                                   direct.transform(500000.0, 5200000.0, 1000.0 * 1200 / 3937),
                                   atol=1e-6)


def test_no_vertical_datum_warns_a_3d_crs_does_not():
    f = _flat()
    assert "no vertical datum" in placement(output_frame(f), f.crs).warnings[0]
    f3 = _flat(crs=CRS("EPSG:32633").to_3d().to_wkt())
    assert placement(output_frame(f3), f3.crs).warnings == []


def test_a_geographic_raster_is_placed_from_its_utm_frame():
    t = Affine(0.0002, 0.0, 15.0, 0.0, -0.0002, 47.0)
    f = HeightField.from_array(np.zeros((50, 50)), transform=t, crs="EPSG:4326")
    frame = output_frame(f)
    pl = placement(frame, f.crs)
    x, y = frame.xy(np.array([10]), np.array([20]))
    got = pl.geodetic(pl.to_ecef(x, y, [0.0]))[0]
    assert got[0] == pytest.approx(15.0 + 20.5 * 0.0002, abs=1e-9)
    assert got[1] == pytest.approx(47.0 - 10.5 * 0.0002, abs=1e-9)


def test_an_ungeoreferenced_raster_gets_a_local_frame():
    f = HeightField.from_array(np.zeros((10, 10)), cell_size=2.0)
    pl = placement(output_frame(f), None)
    assert not pl.georeferenced and pl.datum == "local"
    assert "cannot be placed on the globe" in pl.warnings[0]
    np.testing.assert_array_equal(pl.to_ecef([1.0], [2.0], [3.0]), [[1.0, 2.0, 3.0]])
    m = pl.frame_at([5.0, 6.0, 7.0])
    np.testing.assert_array_equal(m[:3, :3], np.eye(3))
    np.testing.assert_array_equal(m[:3, 3], [5.0, 6.0, 7.0])


def test_placement_pickles_for_dask_workers():
    f = _flat()
    pl = placement(output_frame(f), f.crs)
    before = pl.to_ecef([500000.0], [5200000.0], [10.0])  # transformers made and cached
    again = pickle.loads(pickle.dumps(pl))
    np.testing.assert_array_equal(again.to_ecef([500000.0], [5200000.0], [10.0]), before)
