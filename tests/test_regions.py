"""Tests for heightmesh.regions.read_region (--region FILE)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from affine import Affine
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import pgm_bytes, write_tif

from heightmesh import regions as R
from heightmesh.readers import read
from heightmesh.errors import InputError
from heightmesh.heightfield import HeightField

pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")

T_UTM = Affine(100.0, 0.0, 500000.0, 0.0, -100.0, 5000000.0)


@pytest.fixture
def utm_field(tmp_path):
    arr = np.arange(400, dtype=np.float32).reshape(20, 20)
    return read(write_tif(tmp_path / "dem.tif", arr, crs="EPSG:32633", transform=T_UTM))


def to_lonlat(xy):
    import pyproj

    tr = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True)
    return [list(tr.transform(x, y)) for x, y in xy]


def rect_utm(col0, col1, row0, row1):
    """A UTM rectangle whose edges lie 20 m inside/outside pixel centres: it holds the centres
    of cols col0..col1 and rows row0..row1 and no other."""
    x0 = T_UTM.c + (col0 + 0.5) * 100 - 30
    x1 = T_UTM.c + (col1 + 0.5) * 100 + 30
    y0 = T_UTM.f - (row0 + 0.5) * 100 + 30
    y1 = T_UTM.f - (row1 + 0.5) * 100 - 30
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]


def expected_block(col0, col1, row0, row1, shape=(20, 20)):
    m = np.zeros(shape, dtype=bool)
    m[row0:row1 + 1, col0:col1 + 1] = True
    return m


def write_json(tmp_path, obj, name="region.geojson"):
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def polygon(col0, col1, row0, row1):
    return {"type": "Polygon", "coordinates": [to_lonlat(rect_utm(col0, col1, row0, row1))]}


def expect_input_error(path, field, contains=()):
    with pytest.raises(InputError) as ei:
        R.read_region(path, field)
    msg = str(ei.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg
    for c in contains:
        assert c in msg, msg
    return msg


def test_polygon_lonlat_rasterizes_to_expected_cells(tmp_path, utm_field):
    p = write_json(tmp_path, polygon(5, 9, 3, 7))
    m = R.read_region(p, utm_field)
    assert m.shape == (20, 20) and m.dtype == bool
    np.testing.assert_array_equal(m, expected_block(5, 9, 3, 7))


def test_feature_and_feature_collection(tmp_path, utm_field):
    feat = {"type": "Feature", "properties": {"name": "a"}, "geometry": polygon(0, 2, 0, 1)}
    np.testing.assert_array_equal(R.read_region(write_json(tmp_path, feat, "f.geojson"),
                                                utm_field), expected_block(0, 2, 0, 1))
    fc = {"type": "FeatureCollection", "features": [
        feat, {"type": "Feature", "properties": None, "geometry": polygon(10, 19, 15, 19)},
        {"type": "Feature", "properties": {}, "geometry": None}]}
    m = R.read_region(write_json(tmp_path, fc, "fc.json"), utm_field)
    np.testing.assert_array_equal(m, expected_block(0, 2, 0, 1) | expected_block(10, 19, 15, 19))


def test_multipolygon_with_hole(tmp_path, utm_field):
    outer = to_lonlat(rect_utm(2, 12, 2, 12))
    hole = to_lonlat(rect_utm(5, 7, 5, 7))[::-1]
    mp = {"type": "MultiPolygon", "coordinates": [[outer, hole],
                                                   polygon(15, 18, 15, 18)["coordinates"]]}
    m = R.read_region(write_json(tmp_path, mp), utm_field)
    exp = expected_block(2, 12, 2, 12) & ~expected_block(5, 7, 5, 7) | expected_block(15, 18, 15, 18)
    np.testing.assert_array_equal(m, exp)


def test_unclosed_ring_is_closed_leniently(tmp_path, utm_field):
    ring = to_lonlat(rect_utm(1, 3, 1, 3))[:-1]
    m = R.read_region(write_json(tmp_path, {"type": "Polygon", "coordinates": [ring]}), utm_field)
    np.testing.assert_array_equal(m, expected_block(1, 3, 1, 3))


def test_geographic_raster(tmp_path):
    t = Affine(0.01, 0.0, 14.0, 0.0, -0.01, 46.0)
    field = read(write_tif(tmp_path / "geo.tif", np.zeros((10, 10), np.float32),
                             crs="EPSG:4326", transform=t))
    # centres are at 14.005 + 0.01·col; select cols 2..4, rows 1..3
    ring = [[14.022, 45.988], [14.048, 45.988], [14.048, 45.962], [14.022, 45.962],
            [14.022, 45.988]]
    m = R.read_region(write_json(tmp_path, {"type": "Polygon", "coordinates": [ring]}), field)
    np.testing.assert_array_equal(m, expected_block(2, 4, 1, 3, (10, 10)))


def test_legacy_crs_member_projected_coordinates(tmp_path, utm_field):
    obj = {"type": "FeatureCollection",
           "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32633"}},
           "features": [{"type": "Feature", "properties": {},
                         "geometry": {"type": "Polygon",
                                      "coordinates": [[list(p) for p in rect_utm(4, 6, 8, 9)]]}}]}
    np.testing.assert_array_equal(R.read_region(write_json(tmp_path, obj), utm_field),
                                  expected_block(4, 6, 8, 9))


def test_geojson_needs_georeferenced_raster(tmp_path):
    pgm = tmp_path / "a.pgm"
    pgm.write_bytes(pgm_bytes(np.zeros((4, 4)), 255))
    field = read(pgm)
    p = write_json(tmp_path, {"type": "Polygon",
                              "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]})
    expect_input_error(p, field, contains=("needs an input with a CRS", "no georeferencing",
                                           "mask raster"))
    nocrs = read(write_tif(tmp_path / "nocrs.tif", np.zeros((4, 4), np.float32),
                             transform=T_UTM))
    expect_input_error(p, nocrs, contains=("no CRS",))


def test_region_outside_raster_is_error(tmp_path, utm_field):
    far = {"type": "Polygon", "coordinates": [[[10.0, 10.0], [10.1, 10.0], [10.1, 10.1],
                                               [10.0, 10.0]]]}
    expect_input_error(write_json(tmp_path, far), utm_field, contains=("covers no sample",))


BAD_GEOJSON = {
    "not_json": (b"{not json", "not valid GeoJSON"),
    "not_utf8": (b"{\xff\xfe}", "not valid GeoJSON"),
    "array": (b"[1, 2, 3]", "expected Polygon"),
    "point": (json.dumps({"type": "Point", "coordinates": [14, 45]}).encode(), "'Point'"),
    "no_type": (b'{"coordinates": []}', "expected Polygon"),
    "no_coords": (b'{"type": "Polygon"}', "'coordinates' list"),
    "string_coords": (json.dumps({"type": "Polygon", "coordinates": [[["a", "b"], [1, 2],
                                                                      [2, 2], ["a", "b"]]]}).encode(),
                      "[lon, lat] positions"),
    "short_ring": (json.dumps({"type": "Polygon", "coordinates": [[[1, 2], [2, 3]]]}).encode(),
                   "linear ring"),
    "projected": (json.dumps({"type": "Polygon", "coordinates": [[[500000, 5e6], [501000, 5e6],
                                                                  [501000, 5.001e6],
                                                                  [500000, 5e6]]]}).encode(),
                  "longitude/latitude"),
    "nan_coords": (b'{"type": "Polygon", "coordinates": [[[NaN, 1], [1, 1], [1, 2], [NaN, 1]]]}',
                   "[lon, lat] positions"),
    "empty_fc": (b'{"type": "FeatureCollection", "features": []}', "no Polygon"),
    "fc_no_list": (b'{"type": "FeatureCollection", "features": 3}', "'features' list"),
    "empty_polygon": (b'{"type": "Polygon", "coordinates": [[]]}', "empty"),
    # shapely reads true as 1: a ring with no area
    "bool_coords": (b'{"type": "Polygon", "coordinates": [[[true, 1], [1, 1], [1, 2], [true, 1]]]}',
                    "empty"),
    "bad_legacy_crs": (b'{"type": "Polygon", "crs": {"type": "name", "properties": '
                       b'{"name": "EPSG:nope"}}, "coordinates": []}', "unknown crs"),
    "deep": (b'{"type": "GeometryCollection", "geometries": [' * 40 + b']}' * 40,
             "expected"),
}


@pytest.mark.parametrize("case", sorted(BAD_GEOJSON))
def test_bad_geojson_is_input_error(tmp_path, utm_field, case):
    data, needle = BAD_GEOJSON[case]
    p = tmp_path / f"{case}.geojson"
    p.write_bytes(data)
    expect_input_error(p, utm_field, contains=(needle,))


def test_missing_and_empty_region_file(tmp_path, utm_field):
    expect_input_error(tmp_path / "none.geojson", utm_field, contains=("no such file",))
    (tmp_path / "e.geojson").write_bytes(b"")
    expect_input_error(tmp_path / "e.geojson", utm_field, contains=("empty file",))


@pytest.mark.slow
@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-400, 400), st.floats(allow_nan=False),
              st.sampled_from(["Polygon", "MultiPolygon", "Feature", "FeatureCollection",
                               "GeometryCollection", "Point"])),
    lambda children: st.one_of(
        st.lists(children, max_size=5),
        st.dictionaries(st.sampled_from(["type", "coordinates", "geometry", "features",
                                         "geometries", "crs", "properties"]), children,
                        max_size=4)),
    max_leaves=30))
def test_geojson_fuzz_only_input_error(tmp_path_factory, value):
    import pyproj

    field = HeightField.from_array(np.zeros((20, 20)), transform=T_UTM,
                                   crs=pyproj.CRS.from_epsg(32633).to_wkt())
    p = tmp_path_factory.mktemp("fz") / "r.geojson"
    p.write_text(json.dumps(value))
    try:
        m = R.read_region(p, field)
    except InputError as e:
        assert str(e).startswith(f"{p}: ")
        return
    assert m.shape == (20, 20) and m.dtype == bool and m.any()


# ----------------------------------------------------------------------------- mask rasters

def test_mask_raster_geotiff(tmp_path, utm_field):
    mask = np.zeros((20, 20), dtype=np.uint8)
    mask[2:5, 7:11] = 3
    mask[19, 19] = 255
    p = write_tif(tmp_path / "mask.tif", mask, crs="EPSG:32633", transform=T_UTM)
    m = R.read_region(p, utm_field)
    np.testing.assert_array_equal(m, mask != 0)


def test_mask_raster_nodata_is_outside(tmp_path, utm_field):
    mask = np.ones((20, 20), dtype=np.int16)
    mask[0, :] = -1
    mask[5, 5] = 0
    p = write_tif(tmp_path / "mask.tif", mask, nodata=-1)
    m = R.read_region(p, utm_field)
    assert not m[0].any() and not m[5, 5] and m.sum() == 20 * 19 - 1


def test_mask_raster_float_nan_outside(tmp_path, utm_field):
    mask = np.ones((20, 20), dtype=np.float32)
    mask[3, 4] = np.nan
    m = R.read_region(write_tif(tmp_path / "m.tif", mask), utm_field)
    assert not m[3, 4] and m.sum() == 399


def test_mask_raster_pgm_and_png(tmp_path):
    from PIL import Image

    field = HeightField.from_array(np.zeros((4, 5)))
    arr = np.zeros((4, 5), dtype=np.uint8)
    arr[1:3, 2:4] = 255
    (tmp_path / "m.pgm").write_bytes(pgm_bytes(arr, 255))
    np.testing.assert_array_equal(R.read_region(tmp_path / "m.pgm", field), arr != 0)
    Image.fromarray(arr).save(tmp_path / "m.png")
    np.testing.assert_array_equal(R.read_region(tmp_path / "m.png", field), arr != 0)


def test_mask_raster_wrong_shape(tmp_path, utm_field):
    p = write_tif(tmp_path / "small.tif", np.ones((10, 20), np.uint8))
    expect_input_error(p, utm_field, contains=("10×20", "20×20"))


def test_mask_raster_all_zero_is_error(tmp_path, utm_field):
    p = write_tif(tmp_path / "zero.tif", np.zeros((20, 20), np.uint8))
    expect_input_error(p, utm_field, contains=("covers no sample",))


def test_region_file_not_a_raster_nor_geojson(tmp_path, utm_field):
    p = tmp_path / "r.txt"
    p.write_text("hello")
    expect_input_error(p, utm_field, contains=("not a raster format",))
