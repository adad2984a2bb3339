"""heightmesh.coords: the contract's "Coordinates" rules for sample positions."""
import json
import math

import numpy as np
import pytest
from affine import Affine
from pyproj import CRS, Transformer

from heightmesh.coords import (
    Frame,
    mesh_positions,
    orient_faces,
    output_frame,
    parse_crs,
    utm_epsg,
)
from heightmesh.heightfield import HeightField
from heightmesh.gridmesh import GridMesh
from helpers import grid_faces, grid_vertices


def wkt(code):
    return CRS.from_epsg(code).to_wkt()


def field(rows, cols, transform=None, crs=None, cell_size=1.0, z=None):
    if z is None:
        r, c = np.mgrid[0:rows, 0:cols]
        z = 100.0 + 0.5 * r + 0.25 * c
    return HeightField.from_array(z, transform=transform, crs=crs, cell_size=cell_size)


def grid_mesh(rows, cols):
    """All samples, two triangles per cell, CCW in (col, -row) as GridMesh promises."""
    m = GridMesh(grid_vertices(rows, cols), grid_faces(rows, cols))
    assert np.all(m.signed_area2() > 0)
    return m


def all_indices(rows, cols):
    r, c = np.mgrid[0:rows, 0:cols]
    return r.ravel(), c.ravel()


def signed_xy_area2(p, f):
    a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


# ---------------------------------------------------------------------------- no georef

@pytest.mark.parametrize("d", [1.0, 2.5, 30.0])
def test_no_georeferencing_uses_cell_size(d):
    f = field(7, 5, cell_size=d)
    fr = output_frame(f)
    rr, cc = all_indices(7, 5)
    x, y = fr.xy(rr, cc)
    assert x.dtype == np.float64 and y.dtype == np.float64
    np.testing.assert_array_equal(x, cc * d)
    np.testing.assert_array_equal(y, (7 - 1 - rr) * d)
    assert fr.output_crs is None
    assert fr.mirrored is False
    # the bottom-left sample is the origin, the top row is the highest y
    assert x[(rr == 6) & (cc == 0)][0] == 0.0 and y[(rr == 6) & (cc == 0)][0] == 0.0
    assert y[rr == 0].min() == (7 - 1) * d


def test_no_georeferencing_rejects_crs_and_bad_cell_size():
    with pytest.raises(ValueError, match="georeferenced"):
        output_frame(field(3, 3), crs="EPSG:32633")
    with pytest.raises(ValueError, match="cell-size"):
        output_frame(field(3, 3, cell_size=0.0))


# ---------------------------------------------------------------------------- affine

def test_projected_raster_pixel_centres():
    t = Affine(100.0, 0.0, 494_950.0, 0.0, -100.0, 5_005_050.0)
    f = field(101, 101, transform=t, crs=wkt(32633))
    fr = output_frame(f)
    rr, cc = all_indices(101, 101)
    x, y = fr.xy(rr, cc)
    ex = np.array([(t @ (c + 0.5, r + 0.5))[0] for r, c in zip(rr, cc)])
    ey = np.array([(t @ (c + 0.5, r + 0.5))[1] for r, c in zip(rr, cc)])
    np.testing.assert_array_equal(x, ex)
    np.testing.assert_array_equal(y, ey)
    # the centre sample of a 10 km raster is at E 500 000, N 5 000 000
    xc, yc = fr.xy(50, 50)
    assert float(xc) == 500_000.0 and float(yc) == 5_000_000.0
    assert CRS.from_wkt(fr.output_crs).to_epsg() == 32633
    assert fr.mirrored is False
    assert fr.method == "affine"


def test_transform_without_crs_is_used_as_is():
    t = Affine(2.0, 0.0, 10.0, 0.0, -3.0, 50.0)
    fr = output_frame(field(4, 6, transform=t))
    x, y = fr.xy(np.array([0, 3]), np.array([0, 5]))
    np.testing.assert_array_equal(x, [10.0 + 2.0 * 0.5, 10.0 + 2.0 * 5.5])
    np.testing.assert_array_equal(y, [50.0 - 3.0 * 0.5, 50.0 - 3.0 * 3.5])
    assert fr.output_crs is None
    with pytest.raises(ValueError, match="CRS"):
        output_frame(field(4, 6, transform=t), crs="EPSG:32633")


@pytest.mark.parametrize("angle", [30.0, -75.0, 90.0, 180.0])
def test_rotated_transform_follows_T(angle):
    t = Affine.translation(300_000.0, 4_000_000.0) @ Affine.rotation(angle) @ Affine.scale(5.0, -5.0)
    f = field(9, 11, transform=t, crs=wkt(32633))
    fr = output_frame(f)
    rr, cc = all_indices(9, 11)
    x, y = fr.xy(rr, cc)
    exp = np.array([t @ (c + 0.5, r + 0.5) for r, c in zip(rr, cc)])
    np.testing.assert_allclose(x, exp[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(y, exp[:, 1], rtol=0, atol=1e-9)
    assert fr.mirrored is False  # a rotation of a north-up grid keeps orientation
    m = grid_mesh(9, 11)
    p = mesh_positions(fr, m.vertices, f.z)
    assert np.all(signed_xy_area2(p, orient_faces(m.faces, fr)) > 0)


@pytest.mark.parametrize(
    "t, mirrored",
    [
        (Affine(10.0, 0.0, 0.0, 0.0, -10.0, 1000.0), False),  # north-up
        (Affine(10.0, 0.0, 0.0, 0.0, 10.0, 0.0), True),  # south-up
        (Affine(-10.0, 0.0, 1000.0, 0.0, -10.0, 1000.0), True),  # east-west flip
        (Affine(-10.0, 0.0, 1000.0, 0.0, 10.0, 0.0), False),  # 180° rotation
        (Affine.rotation(20.0) @ Affine(10.0, 0.0, 0.0, 0.0, 10.0, 0.0), True),  # rotated south-up
    ],
)
def test_mirrored_and_orientation(t, mirrored):
    f = field(6, 8, transform=t, crs=wkt(32633))
    fr = output_frame(f)
    assert fr.mirrored is mirrored
    m = grid_mesh(6, 8)
    p = mesh_positions(fr, m.vertices, f.z)
    raw = signed_xy_area2(p, m.faces)
    assert np.all(raw < 0) if mirrored else np.all(raw > 0)
    oriented = orient_faces(m.faces, fr)
    assert np.all(signed_xy_area2(p, oriented) > 0)
    # orient_faces reverses winding without changing the first vertex or the vertex set
    np.testing.assert_array_equal(oriented[:, 0], m.faces[:, 0])
    np.testing.assert_array_equal(np.sort(oriented, axis=1), np.sort(m.faces, axis=1))


def test_south_up_positions_follow_T():
    t = Affine(10.0, 0.0, 1000.0, 0.0, 10.0, 2000.0)
    fr = output_frame(field(5, 5, transform=t, crs=wkt(32633)))
    x, y = fr.xy(np.array([0, 4]), np.array([0, 0]))
    np.testing.assert_array_equal(x, [1005.0, 1005.0])
    np.testing.assert_array_equal(y, [2005.0, 2045.0])  # row grows northward


def test_singular_transform_rejected():
    with pytest.raises(ValueError, match="singular"):
        output_frame(field(3, 3, transform=Affine(1.0, 2.0, 0.0, 2.0, 4.0, 0.0)))


# ---------------------------------------------------------------------------- projection

GEO_T = Affine(0.001, 0.0, 10.475, 0.0, -0.001, 45.525)  # 51 × 51 around lon 10.5, lat 45.5


def test_geographic_raster_meshed_in_utm_metres():
    f = field(51, 51, transform=GEO_T, crs=wkt(4326))
    fr = output_frame(f)
    assert CRS.from_wkt(fr.output_crs).to_epsg() == 32632
    assert fr.output_epsg == 32632
    assert fr.method == "projection" and fr.source_geographic
    assert fr.mirrored is False
    rr, cc = all_indices(51, 51)
    x, y = fr.xy(rr, cc)
    lon = 10.475 + 0.001 * (cc + 0.5)
    lat = 45.525 - 0.001 * (rr + 0.5)
    ex, ey = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True).transform(lon, lat)
    np.testing.assert_allclose(x, ex, rtol=0, atol=1e-6)
    np.testing.assert_allclose(y, ey, rtol=0, atol=1e-6)
    # metres, not degrees: ~78 m per 0.001° of longitude and ~111 m per 0.001° of latitude
    X, Y = x.reshape(51, 51), y.reshape(51, 51)
    dx = np.diff(X, axis=1)
    dy = np.diff(Y, axis=0)
    # WGS84 parallel radius at 45.5°: N(φ)·cos φ, times the UTM scale near the meridian
    phi = math.radians(45.5)
    e2 = 0.00669437999014
    expected_dx = 0.001 * math.pi / 180 * 6_378_137.0 / math.sqrt(1 - e2 * math.sin(phi) ** 2) * math.cos(phi)
    assert 75.0 < dx.min() and dx.max() < 82.0
    assert abs(dx.mean() - expected_dx) < 0.1
    assert -112.0 < dy.min() and dy.max() < -110.5  # row grows southward
    assert 400_000 < X.mean() < 700_000 and 5_000_000 < Y.mean() < 5_100_000


def test_geographic_crs_override():
    f = field(21, 21, transform=GEO_T, crs=wkt(4326))
    for spec in ("EPSG:32633", "32633", "epsg:32633", wkt(32633), 32633):
        fr = output_frame(f, crs=spec)
        assert fr.output_epsg == 32633
        x, y = fr.xy(np.array([0, 20]), np.array([0, 20]))
        ex, ey = Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True).transform(
            [10.4755, 10.4955], [45.5245, 45.5045])
        np.testing.assert_allclose(x, ex, atol=1e-6)
        np.testing.assert_allclose(y, ey, atol=1e-6)
    # zone 33 is west of its central meridian here, but still ~78 m per 0.001°
    x, _ = output_frame(f, crs="EPSG:32633").xy(np.zeros(21, int), np.arange(21))
    assert 75.0 < np.diff(x).min() and np.diff(x).max() < 82.0


def test_geographic_south_up_is_mirrored_and_southern_zone():
    t = Affine(0.001, 0.0, 151.2, 0.0, 0.001, -33.9)  # south-up, Sydney
    f = field(11, 13, transform=t, crs=wkt(4326))
    fr = output_frame(f)
    assert fr.output_epsg == 32756
    assert fr.mirrored is True
    m = grid_mesh(11, 13)
    p = mesh_positions(fr, m.vertices, f.z)
    assert np.all(signed_xy_area2(p, orient_faces(m.faces, fr)) > 0)


def test_projected_raster_reprojected_to_crs():
    t = Affine(100.0, 0.0, 495_000.0, 0.0, -100.0, 5_005_000.0)
    f = field(11, 11, transform=t, crs=wkt(32633))
    fr = output_frame(f, crs="EPSG:32632")
    assert fr.method == "projection" and fr.output_epsg == 32632
    rr, cc = all_indices(11, 11)
    x, y = fr.xy(rr, cc)
    ex, ey = Transformer.from_crs("EPSG:32633", "EPSG:32632", always_xy=True).transform(
        495_000.0 + 100.0 * (cc + 0.5), 5_005_000.0 - 100.0 * (rr + 0.5))
    np.testing.assert_allclose(x, ex, atol=1e-6)
    np.testing.assert_allclose(y, ey, atol=1e-6)
    # asking for the raster's own CRS changes nothing
    same = output_frame(f, crs="EPSG:32633")
    assert same.method == "affine"
    np.testing.assert_array_equal(same.xy(rr, cc)[0], output_frame(f).xy(rr, cc)[0])


@pytest.mark.parametrize("bad", ["EPSG:99999999", "not a crs", "", "PROJCS[broken"])
def test_bad_crs_is_value_error(bad):
    f = field(5, 5, transform=GEO_T, crs=wkt(4326))
    with pytest.raises(ValueError) as info:
        output_frame(f, crs=bad)
    msg = str(info.value)
    assert "\n" not in msg and "CRS" in msg


def test_geographic_target_refused():
    f = field(5, 5, transform=GEO_T, crs=wkt(4326))
    with pytest.raises(ValueError, match="projected"):
        output_frame(f, crs="EPSG:4326")


def test_parse_crs_forms():
    assert parse_crs("32633").to_epsg() == 32633
    assert parse_crs(32633).to_epsg() == 32633
    assert parse_crs(" EPSG:4326 ").to_epsg() == 4326
    assert parse_crs(wkt(3857)).to_epsg() == 3857


@pytest.mark.parametrize(
    "lon, lat, code",
    [(10.5, 45.5, 32632), (0.0, 0.0, 32631), (-0.1, 10.0, 32630), (151.2, -33.9, 32756),
     (-180.0, 5.0, 32601), (180.0, 5.0, 32601), (179.99, -5.0, 32760), (-74.0, 40.7, 32618)],
)
def test_utm_zone(lon, lat, code):
    assert utm_epsg(lon, lat) == code


def test_describe_is_json_safe():
    frames = [
        output_frame(field(3, 3)),
        output_frame(field(3, 3, transform=Affine(1, 0, 0, 0, -1, 3))),
        output_frame(field(5, 5, transform=GEO_T, crs=wkt(4326))),
    ]
    for fr in frames:
        d = fr.describe()
        text = json.dumps(d, sort_keys=True, allow_nan=False)
        assert json.loads(text) == d
        assert d["mirrored"] is fr.mirrored
        assert d["output_crs"] == fr.output_crs
    assert frames[2].describe()["output_epsg"] == 32632
    assert isinstance(frames[0], Frame)


def test_mesh_positions_reads_heights():
    t = Affine(10.0, 0.0, 0.0, 0.0, -10.0, 100.0)
    f = field(4, 5, transform=t, crs=wkt(32633))
    m = grid_mesh(4, 5)
    p = mesh_positions(output_frame(f), m.vertices, f.z)
    assert p.shape == (20, 3) and p.dtype == np.float64
    np.testing.assert_array_equal(p[:, 2], f.z[m.vertices[:, 0], m.vertices[:, 1]])
    np.testing.assert_array_equal(p[:, 0], 10.0 * (m.vertices[:, 1] + 0.5))
    np.testing.assert_array_equal(p[:, 1], 100.0 - 10.0 * (m.vertices[:, 0] + 0.5))


@pytest.mark.parametrize("kind", ["grid", "rotated", "south-up", "geographic"])
def test_grid_inverts_xy(kind):
    """Frame.grid maps output positions back to (col, row): what `eval` relies on."""
    if kind == "grid":
        fld = field(7, 9, cell_size=2.5)
    elif kind == "rotated":
        fld = field(7, 9, transform=Affine.translation(500000, 5000000) * Affine.rotation(30)
                    * Affine.scale(10, -10), crs=wkt(32633))
    elif kind == "south-up":
        fld = field(7, 9, transform=Affine(10, 0, 500000, 0, 10, 5000000), crs=wkt(32633))
    else:
        fld = field(7, 9, transform=Affine(0.001, 0, 10.5, 0, -0.001, 45.5), crs=wkt(4326))
    frame = output_frame(fld)
    r, c = all_indices(7, 9)
    x, y = frame.xy(r, c)
    col, row = frame.grid(x, y)
    assert np.allclose(col, c, atol=1e-6) and np.allclose(row, r, atol=1e-6)
