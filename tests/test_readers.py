"""Tests for heightmesh.readers: PGM parser, rasterio path, RGB decoders, memory checks."""
from __future__ import annotations

import json
import warnings
from fractions import Fraction

import numpy as np
import pytest
from affine import Affine
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import DATA_DIR, WS, pgm_bytes, write_tif

from heightmesh import readers as R
from heightmesh.errors import InputError, OptionError
from heightmesh.heightfield import HeightField

warnings.filterwarnings("ignore", message=".*no geotransform.*")
pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")


def expect_input_error(path, func=None, *args, contains=(), **kw):
    """Run R.read(path) (or func) and check the one-line, path-first InputError message."""
    func = func or R.read
    with pytest.raises(InputError) as ei:
        func(path, *args, **kw)
    msg = str(ei.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg and "\r" not in msg
    for c in contains:
        assert c in msg, msg
    return msg


def put(tmp_path, name, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ============================================================================ PGM

@pytest.mark.parametrize("fmt", ["P2", "P5"])
@pytest.mark.parametrize("maxval", [1, 255, 256, 65535])
def test_pgm_roundtrip_maxvals(tmp_path, fmt, maxval):
    rng = np.random.default_rng(maxval)
    arr = rng.integers(0, maxval + 1, size=(5, 7))
    arr[0, 0], arr[-1, -1] = 0, maxval
    p = put(tmp_path, f"a_{fmt}_{maxval}.pgm", pgm_bytes(arr, maxval, fmt))
    f = R.read(p)
    assert isinstance(f, HeightField)
    assert f.shape == (5, 7)
    assert f.z.dtype == np.float64
    np.testing.assert_array_equal(f.z, arr.astype(np.float64))
    assert f.valid.all()
    assert f.meta["maxval"] == maxval
    assert f.transform is None and f.crs is None and f.nodata is None
    assert f.dtype == ("uint8" if maxval < 256 else "uint16")
    assert f.warnings == []


def test_pgm_p5_16bit_is_big_endian(tmp_path):
    # 0x0102 big-endian = 258; little-endian would be 513
    data = b"P5 2 2 65535\n" + bytes([1, 2, 0, 1, 255, 255, 0x12, 0x34])
    f = R.read(put(tmp_path, "be.pgm", data))
    np.testing.assert_array_equal(f.z, [[258, 1], [65535, 0x1234]])


def test_pgm_maxval_255_one_byte_256_two_bytes(tmp_path):
    one = b"P5 2 2 255\n" + bytes([1, 2, 3, 4])
    np.testing.assert_array_equal(R.read(put(tmp_path, "a.pgm", one)).z, [[1, 2], [3, 4]])
    # the same 4 bytes with maxval 256 are only 2 samples: truncated
    two = b"P5 2 2 256\n" + bytes([1, 2, 3, 4])
    msg = expect_input_error(put(tmp_path, "b.pgm", two), contains=("expected 8 bytes", "found 4"))
    assert "2 bytes" in msg


def test_pgm_z_scale_and_cell_size(tmp_path):
    p = put(tmp_path, "a.pgm", pgm_bytes([[1, 2], [3, 4]], 255))
    f = R.read(p, z_scale=0.5, cell_size=30.0)
    np.testing.assert_array_equal(f.z, [[0.5, 1.0], [1.5, 2.0]])
    assert f.cell_size == 30.0


def test_pgm_comments_between_tokens(tmp_path):
    data = b"P2\n# a comment\n3 # width\n# more\n2\n#x\n9\n1 2 3\n4 5 6\n"
    f = R.read(put(tmp_path, "c.pgm", data))
    np.testing.assert_array_equal(f.z, [[1, 2, 3], [4, 5, 6]])
    assert f.meta["maxval"] == 9


def test_pgm_comment_inside_token_splits_it(tmp_path):
    # "24# c\n7" is 24 then 7: width 24? no: here width 2, then "2# c\n3" = height 2, maxval 3
    data = b"P5 2 2# c\n3\n" + bytes([0, 1, 2, 3])
    f = R.read(put(tmp_path, "c.pgm", data))
    assert f.shape == (2, 2) and f.meta["maxval"] == 3
    np.testing.assert_array_equal(f.z, [[0, 1], [2, 3]])
    samples, info = R.parse_pgm(b"P2 24# c\n7 255\n" + b" 1" * (24 * 7))
    assert samples.shape == (7, 24)
    assert (samples == 1).all()


def test_pgm_comment_after_maxval_needs_one_more_whitespace(tmp_path):
    # comment right before the raster: the comment's newline is not the delimiter
    data = b"P5 2 2 255# c\n\n" + bytes([0x0A, 0x20, 0x09, 7])
    f = R.read(put(tmp_path, "c.pgm", data))
    np.testing.assert_array_equal(f.z, [[0x0A, 0x20], [0x09, 7]])
    # lenient: a non-whitespace byte right after the comment starts the raster
    samples, _ = R.parse_pgm(b"P5 2 2 255# c\n" + bytes([65, 66, 67, 68]))
    np.testing.assert_array_equal(samples, [[65, 66], [67, 68]])


def test_pgm_comment_with_cr(tmp_path):
    data = b"P2 2 #c\r2 5\r1 2\r3 4"
    np.testing.assert_array_equal(R.read(put(tmp_path, "c.pgm", data)).z, [[1, 2], [3, 4]])


@pytest.mark.parametrize("ws", WS, ids=["space", "tab", "lf", "vt", "ff", "cr"])
@pytest.mark.parametrize("fmt", ["P2", "P5"])
def test_pgm_every_whitespace_kind(tmp_path, ws, fmt):
    arr = np.array([[1, 2, 3], [4, 5, 250]])
    data = pgm_bytes(arr, 255, fmt, seps=[ws, ws * 2, ws], raster_sep=ws)
    if fmt == "P2":
        data = (b"P2" + ws + b"3" + ws + b"2" + ws + b"255" + ws
                + ws.join(str(v).encode() for v in arr.ravel()) + ws)
    f = R.read(put(tmp_path, "w.pgm", data))
    np.testing.assert_array_equal(f.z, arr)


@pytest.mark.parametrize("first", [0x09, 0x0A, 0x20, 0x0B, 0x0C, 0x0D])
@pytest.mark.parametrize("maxval", [255, 65535])
def test_pgm_p5_raster_starting_with_whitespace_bytes(tmp_path, first, maxval):
    if maxval == 255:
        body = bytes([first, first, 0x20, 0x0A])
        expect = [[first, first], [0x20, 0x0A]]
    else:
        body = bytes([first, 0x0A, 0x20, 0x09, 0x0A, 0x0A, 0, first])
        expect = [[first * 256 + 0x0A, 0x20 * 256 + 0x09], [0x0A0A, first]]
    f = R.read(put(tmp_path, "ws.pgm", b"P5\n2\n2\n%d\n" % maxval + body))
    np.testing.assert_array_equal(f.z, expect)


def test_pgm_detected_by_magic_without_suffix(tmp_path):
    f = R.read(put(tmp_path, "height.dat", pgm_bytes([[1, 2], [3, 4]], 255, "P5")))
    assert f.meta["format"] == "P5"
    np.testing.assert_array_equal(f.z, [[1, 2], [3, 4]])


def test_pgm_extra_image_warns(tmp_path):
    one = pgm_bytes([[1, 2], [3, 4]], 255, "P5")
    f = R.read(put(tmp_path, "two.pgm", one + one))
    np.testing.assert_array_equal(f.z, [[1, 2], [3, 4]])
    assert len(f.warnings) == 1 and "after the first image" in f.warnings[0]
    assert str(tmp_path / "two.pgm") in f.warnings[0]
    # extra junk bytes
    f = R.read(put(tmp_path, "junk.pgm", one + b"garbage"))
    assert any("extra data" in w for w in f.warnings)
    # P2: extra values
    f = R.read(put(tmp_path, "p2.pgm", b"P2 2 2 9 1 2 3 4 5 6"))
    np.testing.assert_array_equal(f.z, [[1, 2], [3, 4]])
    assert any("2 extra values" in w for w in f.warnings)
    # a trailing newline is not extra data
    assert R.read(put(tmp_path, "nl.pgm", one + b"\n")).warnings == []


def test_pgm_p2_comment_inside_raster_is_skipped(tmp_path):
    f = R.read(put(tmp_path, "c.pgm", b"P2 2 2 9\n1 2 # row 0\n3# x\n4\n"))
    np.testing.assert_array_equal(f.z, [[1, 2], [3, 4]])


MALFORMED = {
    "bad_magic": (b"P9 2 2 255\n\0\0\0\0", "expected magic P2 or P5"),
    "ppm_magic": (b"P6 2 2 255\n" + b"\0" * 12, "unsupported netpbm format P6"),
    "not_pgm": (b"hello world", "expected magic P2 or P5"),
    "only_magic": (b"P5", "truncated PGM header"),
    "width0": (b"P5 0 2 255\n", "expected width and height >= 1, found 0×2"),
    "height0": (b"P2 2 0 255\n", "found 2×0"),
    "width_negative": (b"P5 -2 2 255\n\0\0\0\0", "expected the width"),
    "height_non_numeric": (b"P5 2 x 255\n\0\0\0\0", "expected the height"),
    "width_float": (b"P5 2.5 2 255\n\0\0\0\0", "found b'2.5'"),
    "maxval0": (b"P5 2 2 0\n\0\0\0\0", "expected maxval 1..65535, found 0"),
    "maxval65536": (b"P5 2 2 65536\n" + b"\0" * 8, "found 65536"),
    "maxval_negative": (b"P5 2 2 -1\n\0\0\0\0", "expected the maxval"),
    "maxval_non_numeric": (b"P2 2 2 abc\n1 2 3 4", "expected the maxval"),
    "huge_width": (b"P5 " + b"9" * 40 + b" 2 255\n", "too large"),
    "header_ends": (b"P5 2 2", "truncated PGM header"),
    "comment_eof": (b"P5 2 2 # no newline", "inside a comment"),
    "no_space_after_magic": (b"P52 2 255\n\0\0\0\0", "expected whitespace after P5"),
    "p5_short": (b"P5 3 2 255\n\1\2\3", "expected 6 bytes (3×2 samples × 1 byte), found 3"),
    "p5_short16": (b"P5 2 2 1000\n\0\1\0", "expected 8 bytes"),
    "p5_no_raster": (b"P5 2 2 255", "expected 4 bytes"),
    "p5_sample_over_maxval": (b"P5 2 2 100\n\1\2\145\4", "sample 101 at row 1, col 0 exceeds maxval 100"),
    "p5_16_over_maxval": (b"P5 2 2 300\n\0\1\1\x2d\0\0\0\0", "sample 301 at row 0, col 1 exceeds maxval 300"),
    "p2_short": (b"P2 3 2 255\n1 2 3 4", "expected 6 samples (3×2), found 4"),
    "p2_non_numeric": (b"P2 2 2 255\n1 2 x3 4", "found b'x3' as sample 2"),
    "p2_negative": (b"P2 2 2 255\n1 -2 3 4", "b'-2'"),
    "p2_float": (b"P2 2 2 255\n1 2.0 3 4", "b'2.0'"),
    "p2_over_maxval": (b"P2 2 2 255\n1 2 3 256", "sample 256 at row 1, col 1 exceeds maxval 255"),
    "p2_huge_sample": (b"P2 2 2 255\n1 2 3 " + b"7" * 5000, "exceeds maxval 255"),
    "empty": (b"", "empty file"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_pgm_malformed(tmp_path, case):
    data, needle = MALFORMED[case]
    p = put(tmp_path, f"{case}.pgm", data)
    expect_input_error(p, contains=(needle,))


def test_pgm_leading_zero_sample_ok():
    samples, _ = R.parse_pgm(b"P2 2 2 255\n1 2 3 " + b"0" * 5000 + b"9")
    np.testing.assert_array_equal(samples, [[1, 2], [3, 9]])


def test_pgm_too_small_to_mesh(tmp_path):
    expect_input_error(put(tmp_path, "row.pgm", pgm_bytes([[1, 2, 3, 4]], 255)),
                       contains=("too small to mesh: 1×4; need at least 2×2",))
    expect_input_error(put(tmp_path, "col.pgm", pgm_bytes([[1], [2], [3]], 255, "P2")),
                       contains=("too small to mesh: 3×1",))


def test_pgm_band_other_than_1(tmp_path):
    p = put(tmp_path, "a.pgm", pgm_bytes([[1, 2], [3, 4]], 255))
    assert R.read(p, band=1).shape == (2, 2)
    # a band the file does not have is a bad option value (exit 2), named in the message
    with pytest.raises(OptionError, match=r"--band 2 requested, but a PGM has 1 band"):
        R.read(p, band=2)


def test_pgm_memory_checked_from_header(tmp_path):
    # the header claims 10^10 samples; the file is tiny: the memory check comes first
    p = put(tmp_path, "big.pgm", b"P5 100000 100000 255\n\0\0\0\0")
    msg = expect_input_error(p, contains=("too large to mesh", "GiB"))
    assert "available" in msg or "limit" in msg
    # max_bytes: 4 samples × BYTES_PER_SAMPLE bytes needed
    need = 4 * R.BYTES_PER_SAMPLE
    p = put(tmp_path, "small.pgm", pgm_bytes([[1, 2], [3, 4]], 255))
    assert R.read(p, max_bytes=need).shape == (2, 2)
    msg = expect_input_error(p, max_bytes=need - 1, contains=("too large to mesh", "GiB", "limit"))


def test_memory_check_uses_available_memory(tmp_path, monkeypatch):
    p = put(tmp_path, "a.pgm", pgm_bytes(np.zeros((10, 10)), 255))
    monkeypatch.setattr(R, "memory_limits", lambda: [("available memory", 1000)])
    expect_input_error(p, contains=("need about", "available"))
    monkeypatch.setattr(R, "memory_limits", lambda: [("available memory", 10 ** 6)])
    assert R.read(p).shape == (10, 10)


def test_available_memory_is_positive():
    m = R.available_memory()
    assert m is None or m > 0


# ---------------------------------------------------------------- hypothesis PGM

def _sep(draw, min_pieces=1):
    pieces = draw(st.lists(
        st.one_of(st.sampled_from(WS),
                  st.builds(lambda t, e: b"#" + t + e,
                            st.binary(max_size=12).map(lambda b: b.replace(b"\n", b"").replace(b"\r", b"")),
                            st.sampled_from([b"\n", b"\r"]))),
        min_size=min_pieces, max_size=3))
    return b"".join(pieces)


@st.composite
def pgm_cases(draw):
    rows = draw(st.integers(1, 40))
    cols = draw(st.integers(1, 40))
    maxval = draw(st.one_of(st.sampled_from([1, 255, 256, 65535]), st.integers(1, 65535)))
    fmt = draw(st.sampled_from(["P2", "P5"]))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    arr = np.random.default_rng(seed).integers(0, maxval + 1, size=(rows, cols))
    head = fmt.encode()
    for v in (cols, rows, maxval):
        head += _sep(draw) + str(v).encode()
    if fmt == "P5":
        # comments may come before the single delimiter byte; each comment ends in CR/LF
        comments = draw(st.lists(st.builds(lambda t: b"#" + t + b"\n",
                                           st.sampled_from([b"", b" c", b"x y"])), max_size=2))
        head += b"".join(comments) + draw(st.sampled_from(WS))
        body = arr.astype(np.uint8 if maxval < 256 else ">u2").tobytes()
    else:
        # a small pool of random separators (whitespace runs and comments), picked per sample
        pool = [_sep(draw) for _ in range(draw(st.integers(1, 5)))]
        pick = np.random.default_rng(seed + 1).integers(0, len(pool), size=arr.size)
        body = b"".join(pool[k] + str(int(v)).encode() for k, v in zip(pick, arr.ravel()))
        body += draw(st.sampled_from([b"", b"\n"]))
    return arr, maxval, fmt, head + body


@pytest.mark.slow
@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(pgm_cases())
def test_pgm_roundtrip_hypothesis(case):
    arr, maxval, fmt, data = case
    samples, info = R.parse_pgm(data, "mem.pgm")
    np.testing.assert_array_equal(samples, arr)
    assert info["maxval"] == maxval and info["format"] == fmt
    assert info["warnings"] == []


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(pgm_cases())
def test_pgm_roundtrip_hypothesis_via_read(tmp_path_factory, case):
    arr, maxval, fmt, data = case
    p = tmp_path_factory.mktemp("rt") / "x.pgm"
    p.write_bytes(data)
    if arr.shape[0] < 2 or arr.shape[1] < 2:
        expect_input_error(p, contains=("too small to mesh",))
    else:
        f = R.read(p)
        np.testing.assert_array_equal(f.z, arr.astype(np.float64))
        assert f.meta["maxval"] == maxval


def _check_parse_only_input_error(data):
    try:
        samples, info = R.parse_pgm(data, "fuzz.pgm", max_bytes=10 ** 8)
    except InputError as e:
        assert str(e).startswith("fuzz.pgm: ")
        assert "\n" not in str(e)
        return
    # a success must be a consistent, in-range array
    assert samples.ndim == 2 and samples.size >= 1
    assert int(samples.max()) <= info["maxval"]


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.binary(max_size=200))
def test_pgm_fuzz_random_bytes(data):
    _check_parse_only_input_error(data)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.sampled_from([b"P2", b"P5"]), st.binary(max_size=120))
def test_pgm_fuzz_random_after_magic(magic, tail):
    _check_parse_only_input_error(magic + tail)


@pytest.mark.slow
@settings(max_examples=250, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(pgm_cases(), st.data())
def test_pgm_fuzz_mutated(case, data):
    raw = bytearray(case[3])
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "delete"]))
        i = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if op == "flip" and raw:
            raw[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del raw[i:]
        elif op == "insert":
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=6))
        elif op == "delete" and raw:
            del raw[i]
    _check_parse_only_input_error(bytes(raw))


def test_parse_pgm_rejects_non_bytes():
    with pytest.raises(InputError):
        R.parse_pgm("P2 2 2 255 1 2 3 4", "s")


# ============================================================================ files

def test_missing_file(tmp_path):
    expect_input_error(tmp_path / "nope.tif", contains=("no such file",))


def test_empty_file(tmp_path):
    expect_input_error(put(tmp_path, "e.tif", b""), contains=("empty file",))


def test_directory(tmp_path):
    d = tmp_path / "d.tif"
    d.mkdir()
    expect_input_error(d, contains=("is a directory",))


def test_non_raster(tmp_path):
    expect_input_error(put(tmp_path, "x.tif", b"this is not a raster\n" * 10),
                       contains=("not a raster format heightmesh reads", "text file"))


def test_path_given_as_string(tmp_path):
    p = str(put(tmp_path, "a.pgm", pgm_bytes([[1, 2], [3, 4]], 255)))
    assert R.read(p).path == p
    expect_input_error(p + ".missing", contains=("no such file",))


def test_bad_parameters_are_value_errors(tmp_path):
    p = put(tmp_path, "a.pgm", pgm_bytes([[1, 2], [3, 4]], 255))
    for kw in ({"band": 0}, {"encoding": "rgb"}, {"z_scale": float("nan")}, {"cell_size": 0}):
        with pytest.raises(ValueError):
            R.read(p, **kw)


# ============================================================================ GeoTIFF

DTYPES = ["int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
          "float32", "float64"]


@pytest.mark.parametrize("dtype", DTYPES)
def test_geotiff_dtypes(tmp_path, dtype, utm_transform):
    info = np.iinfo(dtype) if np.dtype(dtype).kind in "ui" else None
    rng = np.random.default_rng(1)
    if info is not None:
        lo, hi = max(int(info.min), -(2 ** 40)), min(int(info.max), 2 ** 40)
        arr = rng.integers(lo, hi, size=(6, 5), endpoint=True).astype(dtype)
        arr[0, 0], arr[0, 1] = info.min if info.min > -(2 ** 53) else 0, lo
        arr[1, 0] = info.max if info.max < 2 ** 53 else hi
    else:
        arr = (rng.normal(size=(6, 5)) * 1000).astype(dtype)
    p = write_tif(tmp_path / f"{dtype}.tif", arr, crs="EPSG:32633", transform=utm_transform)
    f = R.read(p)
    assert f.dtype == dtype
    np.testing.assert_array_equal(f.z, arr.astype(np.float64))
    assert f.valid.all()
    assert f.transform == utm_transform
    assert f.crs is not None and ("32633" in f.crs or "UTM zone 33N" in f.crs)
    assert f.band == 1 and f.nodata is None


def test_geotiff_big_endian_source_array(tmp_path):
    arr = np.array([[1, -2, 300], [-30000, 258, 513]], dtype=">i2")
    p = write_tif(tmp_path / "be.tif", arr)
    f = R.read(p)
    np.testing.assert_array_equal(f.z, arr.astype(np.float64))
    assert f.dtype == "int16"


def test_geotiff_nodata_value(tmp_path):
    arr = np.arange(12, dtype=np.int16).reshape(3, 4)
    arr[1, 2] = -9999
    f = R.read(write_tif(tmp_path / "nd.tif", arr, nodata=-9999))
    assert f.nodata == -9999.0
    assert not f.valid[1, 2] and np.isnan(f.z[1, 2])
    assert f.valid_samples == 11
    assert f.z[0, 1] == 1.0


def test_geotiff_nan_nodata_and_undeclared_nan(tmp_path):
    arr = np.arange(16, dtype=np.float32).reshape(4, 4)
    arr[0, 0] = np.nan
    f = R.read(write_tif(tmp_path / "nan.tif", arr, nodata=float("nan")))
    assert np.isnan(f.nodata)
    assert f.valid_samples == 15 and not f.valid[0, 0]
    g = R.read(write_tif(tmp_path / "undeclared.tif", arr))
    assert g.nodata is None
    np.testing.assert_array_equal(g.valid, f.valid)
    s = R.raster_summary(f)
    assert s["nodata"] is None
    json.dumps(s, allow_nan=False)


@pytest.mark.parametrize("internal", [True, False], ids=["internal", "msk_sidecar"])
def test_geotiff_mask(tmp_path, internal):
    import rasterio

    arr = np.arange(20, dtype=np.float32).reshape(4, 5)
    mask = np.full((4, 5), 255, dtype=np.uint8)
    mask[2, 3] = 0
    mask[0, 0] = 0
    p = tmp_path / "m.tif"
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=internal):
        with rasterio.open(p, "w", driver="GTiff", height=4, width=5, count=1,
                           dtype="float32") as ds:
            ds.write(arr, 1)
            ds.write_mask(mask)
    assert (tmp_path / "m.tif.msk").exists() != internal
    f = R.read(p)
    np.testing.assert_array_equal(f.valid, mask != 0)
    assert np.isnan(f.z[2, 3]) and f.z[2, 2] == 12.0


def test_geotiff_mask_and_nodata_both_exclude(tmp_path):
    import rasterio

    arr = np.arange(20, dtype=np.int16).reshape(4, 5)
    arr[3, 4] = -1
    mask = np.full((4, 5), 255, dtype=np.uint8)
    mask[0, 0] = 0
    p = tmp_path / "mn.tif"
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True):
        with rasterio.open(p, "w", driver="GTiff", height=4, width=5, count=1,
                           dtype="int16", nodata=-1) as ds:
            ds.write(arr, 1)
            ds.write_mask(mask)
    f = R.read(p)
    assert not f.valid[0, 0] and not f.valid[3, 4]
    assert f.valid_samples == 18


@pytest.mark.parametrize("value", [np.inf, -np.inf])
def test_geotiff_inf_is_error(tmp_path, value):
    arr = np.ones((3, 3), dtype=np.float64)
    arr[1, 2] = value
    expect_input_error(write_tif(tmp_path / "inf.tif", arr),
                       contains=("±Inf", "row 1, col 2"))


def test_geotiff_inf_as_nodata_is_masked(tmp_path):
    arr = np.ones((3, 3), dtype=np.float32)
    arr[0, 0] = -np.inf
    f = R.read(write_tif(tmp_path / "infnd.tif", arr, nodata=-np.inf))
    assert f.valid_samples == 8


@pytest.mark.parametrize("dtype", ["complex64", "complex128"])
def test_geotiff_complex_is_error(tmp_path, dtype):
    expect_input_error(write_tif(tmp_path / "c.tif", np.ones((3, 3), dtype=dtype)),
                       contains=(f"unsupported dtype {dtype}",))


def test_geotiff_multiband_warning_and_band(tmp_path):
    arr = np.stack([np.full((3, 3), k, dtype=np.int16) for k in (10, 20, 30)])
    arr[:, 0, 0] = [1, 2, 3]
    p = write_tif(tmp_path / "mb.tif", arr)
    f = R.read(p)
    assert f.band == 1 and f.z[1, 1] == 10 and f.z[0, 0] == 1
    assert any("has 3 bands; using band 1 (choose with --band)" in w for w in f.warnings)
    g = R.read(p, band=2)
    assert g.band == 2 and g.z[1, 1] == 20 and g.z[0, 0] == 2
    assert not any("bands" in w for w in g.warnings)
    with pytest.raises(OptionError, match=r"mb\.tif: --band 4 requested, but the raster has 3 bands"):
        R.read(p, band=4)


def test_geotiff_rgb_uint8_without_encoding_warns_not_error(tmp_path):
    # a 3-band uint8 GeoTIFF is a multi-band GeoTIFF: warns and uses band 1
    arr = np.stack([np.full((3, 3), k, dtype=np.uint8) for k in (1, 134, 160)])
    p = write_tif(tmp_path / "rgb.tif", arr, photometric="RGB")
    f = R.read(p)
    assert f.z[0, 0] == 1 and any("3 bands" in w for w in f.warnings)
    g = R.read(p, encoding="terrain-rgb")
    np.testing.assert_array_equal(g.z, np.zeros((3, 3)))


def test_geotiff_transform_without_crs(tmp_path):
    t = Affine(2.0, 0.0, 100.0, 0.0, -2.0, 50.0)
    f = R.read(write_tif(tmp_path / "t.tif", np.zeros((3, 3), np.float32), transform=t))
    assert f.transform == t and f.crs is None
    s = R.raster_summary(f)
    assert s["transform"] == [2.0, 0.0, 100.0, 0.0, -2.0, 50.0] and s["crs"] is None


def test_geotiff_rotated_transform_kept(tmp_path):
    t = Affine(1.0, 0.5, 100.0, 0.5, -1.0, 50.0)
    f = R.read(write_tif(tmp_path / "rot.tif", np.zeros((3, 3), np.float32), transform=t,
                         crs="EPSG:32633"))
    assert f.transform == t


def test_geotiff_no_georeferencing(tmp_path):
    f = R.read(write_tif(tmp_path / "ng.tif", np.zeros((3, 3), np.float32)), cell_size=5)
    assert f.transform is None and f.crs is None and f.cell_size == 5.0
    assert R.raster_summary(f)["transform"] is None


def test_geotiff_too_small_and_no_valid_cell(tmp_path):
    expect_input_error(write_tif(tmp_path / "1x5.tif", np.zeros((1, 5), np.float32)),
                       contains=("too small to mesh: 1×5; need at least 2×2",))
    checker = np.indices((4, 4)).sum(axis=0) % 2 == 0
    arr = np.where(checker, 1.0, np.nan).astype(np.float32)
    expect_input_error(write_tif(tmp_path / "checker.tif", arr),
                       contains=("no valid cell", "8 valid samples of 16"))
    expect_input_error(write_tif(tmp_path / "allnd.tif", np.full((3, 3), -1, np.int16),
                                 nodata=-1), contains=("no valid cell",))


def test_geotiff_z_scale(tmp_path):
    arr = np.array([[1, 2], [3, -4]], dtype=np.int16)
    f = R.read(write_tif(tmp_path / "z.tif", arr), z_scale=2.5)
    np.testing.assert_array_equal(f.z, arr * 2.5)
    big = np.full((2, 2), 1e308, dtype=np.float64)
    expect_input_error(write_tif(tmp_path / "big.tif", big), z_scale=10.0,
                       contains=("beyond",))


def test_geotiff_memory_checked_before_pixels(tmp_path, monkeypatch):
    import rasterio.io

    p = write_tif(tmp_path / "m.tif", np.zeros((20, 20), np.float32))

    def boom(*a, **k):
        raise AssertionError("pixels read before the memory check")

    monkeypatch.setattr(rasterio.io.DatasetReader, "read", boom)
    msg = expect_input_error(p, max_bytes=1000, contains=("too large to mesh", "GiB"))
    assert "400 samples" in msg


def test_truncated_tiled_geotiff_every_offset_is_input_error(tmp_path, utm_transform):
    rng = np.random.default_rng(3)
    arr = rng.integers(-1000, 1000, size=(64, 64)).astype(np.int16)
    good = write_tif(tmp_path / "good.tif", arr, crs="EPSG:32633", transform=utm_transform,
                     tiled=True)
    np.testing.assert_array_equal(R.read(good).z, arr)
    data = good.read_bytes()
    offsets = sorted({1, 4, 8, 16, 100, 300, 1000, len(data) // 3, len(data) // 2,
                      len(data) - 2000, len(data) - 100, len(data) - 1})
    causes = 0
    for cut in offsets:
        p = put(tmp_path, f"cut{cut}.tif", data[:cut])
        msg = expect_input_error(p)
        if "IReadBlock" in msg or "TIFF" in msg:
            causes += 1
    assert causes >= len(offsets) // 2  # the GDAL cause is in the line


def test_mutated_geotiff_bytes_only_input_error(tmp_path, utm_transform):
    rng = np.random.default_rng(5)
    arr = rng.normal(size=(40, 40)).astype(np.float32)
    good = write_tif(tmp_path / "g.tif", arr, crs="EPSG:32633", transform=utm_transform,
                     tiled=True, compress="deflate", nodata=-9999)
    data = good.read_bytes()
    outcomes = {"ok": 0, "error": 0}
    for i in range(150):
        d = bytearray(data)
        for _ in range(int(rng.integers(1, 6))):
            d[int(rng.integers(0, len(d)))] = int(rng.integers(0, 256))
        p = put(tmp_path, f"m{i}.tif", bytes(d))
        try:
            f = R.read(p)
        except InputError as e:
            assert str(e).startswith(f"{p}: ") and "\n" not in str(e)
            outcomes["error"] += 1
        else:
            assert f.z.ndim == 2 and f.valid.shape == f.z.shape
            assert np.isfinite(f.z[f.valid]).all() and np.isnan(f.z[~f.valid]).all()
            outcomes["ok"] += 1
    assert outcomes["error"] > 0


def test_corrupt_tile_bytes_is_input_error(tmp_path):
    arr = np.arange(64 * 64, dtype=np.float32).reshape(64, 64)
    good = write_tif(tmp_path / "good.tif", arr, tiled=True, compress="deflate")
    data = bytearray(good.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 200] = b"\xff" * 200
    p = put(tmp_path, "corrupt.tif", bytes(data))
    expect_input_error(p, contains=("cannot read band 1",))


def test_vrt_is_refused(tmp_path):
    src = write_tif(tmp_path / "s.tif", np.zeros((3, 3), np.float32))
    vrt = (f'<VRTDataset rasterXSize="3" rasterYSize="3"><VRTRasterBand dataType="Float32" '
           f'band="1"><SimpleSource><SourceFilename>{src}</SourceFilename><SourceBand>1'
           f'</SourceBand></SimpleSource></VRTRasterBand></VRTDataset>')
    p = put(tmp_path, "pose.tif", vrt.encode())
    expect_input_error(p, contains=("VRT",))


# ============================================================================ PNG

def test_png_gray_8_and_16_bit(tmp_path):
    from PIL import Image

    a8 = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    Image.fromarray(a8).save(tmp_path / "g8.png")
    f = R.read(tmp_path / "g8.png", encoding="terrain-rgb")  # not RGB: encoding ignored
    np.testing.assert_array_equal(f.z, a8)
    assert f.dtype == "uint8" and f.transform is None and f.crs is None
    assert f.warnings == []
    a16 = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000 + 7).astype(np.uint16)
    Image.fromarray(a16).save(tmp_path / "g16.png")
    g = R.read(tmp_path / "g16.png")
    np.testing.assert_array_equal(g.z, a16)
    assert g.dtype == "uint16"


def test_png_gray_alpha_masks_without_warning(tmp_path):
    from PIL import Image

    la = np.zeros((3, 4, 2), dtype=np.uint8)
    la[:, :, 0] = 50
    la[:, :, 1] = 255
    la[0, 0, 1] = 0
    Image.fromarray(la, "LA").save(tmp_path / "la.png")
    f = R.read(tmp_path / "la.png")
    assert f.warnings == []
    assert not f.valid[0, 0] and f.valid_samples == 11


@pytest.mark.parametrize("mode", ["RGB", "RGBA"])
def test_png_rgb_without_encoding_names_option(tmp_path, mode):
    from PIL import Image

    img = np.zeros((3, 3, len(mode)), dtype=np.uint8)
    img[..., -1] = 255
    Image.fromarray(img, mode).save(tmp_path / "rgb.png")
    expect_input_error(tmp_path / "rgb.png", contains=(
        "an RGB(A) image needs --encoding terrain-rgb or --encoding terrarium",))
    # an explicit band reads that channel as plain heights
    f = R.read(tmp_path / "rgb.png", band=len(mode))
    assert (f.z == 255).all() and f.band == len(mode)


def _tr_expected(r, g, b):
    return float(Fraction(r * 65536 + g * 256 + b, 10) - 10000)


def _tt_expected(r, g, b):
    return float(Fraction(r * 256 + g) + Fraction(b, 256) - 32768)


KNOWN = [(1, 134, 160), (0, 0, 0), (255, 255, 255), (1, 134, 161), (1, 135, 0), (128, 0, 0),
         (0, 255, 255), (128, 0, 128)]


def test_decode_terrain_rgb_known_pixels():
    rgb = np.array([KNOWN], dtype=np.uint8)
    h = R.decode_terrain_rgb(rgb)
    assert h.shape == (1, len(KNOWN)) and h.dtype == np.float64
    assert h[0, 0] == 0.0
    assert h[0, 1] == -10000.0
    assert h[0, 2] == 1667721.5
    assert h[0, 3] == 0.1
    for k, (r, g, b) in enumerate(KNOWN):
        assert h[0, k] == _tr_expected(r, g, b)


def test_decode_terrarium_known_pixels():
    h = R.decode_terrarium(np.array([KNOWN], dtype=np.uint8))
    assert h[0, 0] == 256 + 134 + 160 / 256 - 32768 == -32377.375
    assert h[0, 1] == -32768.0
    assert h[0, 5] == 0.0
    assert h[0, 7] == 0.5
    for k, (r, g, b) in enumerate(KNOWN):
        assert h[0, k] == _tt_expected(r, g, b)


def test_decoders_alpha_zero_is_nan():
    rgba = np.zeros((2, 2, 4), dtype=np.uint8)
    rgba[..., :3] = (1, 134, 160)
    rgba[..., 3] = 255
    rgba[1, 0, 3] = 0
    for dec in (R.decode_terrain_rgb, R.decode_terrarium):
        h = dec(rgba)
        assert np.isnan(h[1, 0]) and np.isfinite(h).sum() == 3


def test_decoders_accept_other_int_and_integral_float_dtypes():
    rgb = np.array([[[1, 134, 160]]])
    for arr in (rgb.astype(np.int64), rgb.astype(np.uint16), rgb.astype(np.float32)):
        assert R.decode_terrain_rgb(arr)[0, 0] == 0.0


@pytest.mark.parametrize("bad", [
    np.zeros((3, 3), np.uint8), np.zeros((3, 3, 2), np.uint8), np.zeros((3, 3, 3, 1), np.uint8),
    np.zeros((3, 3, 5), np.uint8), np.full((2, 2, 3), 256, np.int32),
    np.full((2, 2, 3), -1, np.int16), np.full((2, 2, 3), 0.5), np.full((2, 2, 3), np.nan),
    np.zeros((2, 2, 3), dtype=np.complex64), np.array([[["a", "b", "c"]]]),
    [[[1, 2, 3], [1, 2]]], "rgb", None,
])
def test_decoders_bad_input_is_input_error(bad):
    for dec in (R.decode_terrain_rgb, R.decode_terrarium):
        with pytest.raises(InputError) as ei:
            dec(bad, "tile.png")
        assert str(ei.value).startswith("tile.png: ")


@pytest.mark.slow
@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.one_of(
    st.lists(st.lists(st.lists(st.integers(-300, 300), min_size=0, max_size=5),
                      max_size=4), max_size=4),
    st.lists(st.floats(allow_nan=True), max_size=10),
    st.integers(), st.text(max_size=5), st.none(),
))
def test_decoders_fuzz(value):
    for dec in (R.decode_terrain_rgb, R.decode_terrarium):
        try:
            h = dec(value, "fuzz")
        except InputError as e:
            assert str(e).startswith("fuzz: ")
            continue
        a = np.asarray(value)
        assert h.shape == a.shape[:2]
        assert ((a >= 0) & (a <= 255)).all()


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.integers(1, 6), st.integers(1, 6), st.integers(0, 2 ** 32 - 1))
def test_decoders_match_formula(rows, cols, seed):
    rgb = np.random.default_rng(seed).integers(0, 256, size=(rows, cols, 3))
    h1 = R.decode_terrain_rgb(rgb.astype(np.uint8))
    h2 = R.decode_terrarium(rgb.astype(np.uint8))
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    np.testing.assert_allclose(h1, -10000 + (r * 65536 + g * 256 + b) * 0.1, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(h2, r * 256 + g + b / 256 - 32768)


@pytest.mark.parametrize("encoding", ["terrain-rgb", "terrarium"])
def test_png_rgba_read_with_encoding(tmp_path, encoding):
    from PIL import Image

    rgba = np.zeros((3, 4, 4), dtype=np.uint8)
    rgba[..., 0], rgba[..., 1], rgba[..., 2], rgba[..., 3] = 1, 134, 160, 255
    rgba[2, 3] = (128, 0, 128, 255)
    rgba[0, 1, 3] = 0
    Image.fromarray(rgba, "RGBA").save(tmp_path / "t.png")
    f = R.read(tmp_path / "t.png", encoding=encoding, z_scale=2.0, cell_size=2.0)
    exp = _tr_expected if encoding == "terrain-rgb" else _tt_expected
    assert f.z[0, 0] == 2 * exp(1, 134, 160)
    assert f.z[2, 3] == 2 * exp(128, 0, 128)
    assert not f.valid[0, 1] and np.isnan(f.z[0, 1]) and f.valid_samples == 11
    assert f.meta["encoding"] == encoding
    assert f.warnings == [] and f.transform is None


# ============================================================================ summary

def test_raster_summary_json_safe(tmp_path, utm_transform):
    arr = np.array([[1, 2, 3], [4, 5, 6], [7, 8, -9999]], dtype=np.int16)
    f = R.read(write_tif(tmp_path / "s.tif", arr, crs="EPSG:32633", transform=utm_transform,
                         nodata=-9999))
    s = R.raster_summary(f)
    assert set(s) == {"shape", "dtype", "crs", "transform", "nodata", "min", "max",
                      "valid_samples", "encoding", "tile"}
    assert s["shape"] == [3, 3] and s["dtype"] == "int16"
    assert s["transform"] == [30.0, 0.0, 500000.0, 0.0, -30.0, 5000000.0]
    assert s["nodata"] == -9999.0 and s["min"] == 1.0 and s["max"] == 8.0
    assert s["valid_samples"] == 8 and ("32633" in s["crs"] or "UTM" in s["crs"])
    json.dumps(s, allow_nan=False)
    empty = HeightField.from_array(np.full((2, 2), np.nan))
    se = R.raster_summary(empty)
    assert se["min"] is None and se["max"] is None and se["valid_samples"] == 0
    json.dumps(se, allow_nan=False)


# ============================================================================ shared data

def test_shared_fuji_terrain_rgb():
    p = DATA_DIR / "fuji.png"
    if not p.exists():
        pytest.skip(f"{p} absent")
    f = R.read(p, encoding="terrain-rgb")
    assert f.shape == (512, 512)
    zmin, zmax = np.nanmin(f.z), np.nanmax(f.z)
    assert 0 <= zmin < zmax <= 3800
    assert zmax > 3500  # the summit (3776 m) is in the tile
    with pytest.raises(InputError, match="--encoding"):
        R.read(p)


def test_shared_crater_pgm():
    p = DATA_DIR / "crater.pgm"
    if not p.exists():
        pytest.skip(f"{p} absent")
    f = R.read(p)
    assert f.shape == (459, 336)
    assert f.meta["maxval"] == 2478 and np.max(f.z) == 2478
    assert f.valid.all() and f.transform is None


def test_cell_size_on_a_georeferenced_raster_warns(tmp_path):
    from affine import Affine

    arr = np.arange(12, dtype=np.float32).reshape(3, 4)
    p = write_tif(tmp_path / "geo.tif", arr, transform=Affine(10, 0, 500000, 0, -10, 5000000),
                  crs="EPSG:32633")
    f = R.read(p, cell_size=30.0)
    assert any("--cell-size 30 ignored" in w for w in f.warnings)
    assert not any("cell-size" in w for w in R.read(p).warnings)
    g = put(tmp_path, "plain.pgm", pgm_bytes([[1, 2], [3, 4]], 255))
    assert not any("cell-size" in w for w in R.read(g, cell_size=30.0).warnings)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 65535), min_size=1, max_size=60), st.data())
def test_p2_samples_any_spacing_and_leading_zeros(values, data):
    """The array-based P2 parser reads what int() reads, whatever whitespace runs
    separate the samples and however many leading zeros they carry."""
    seps = data.draw(st.lists(st.text(alphabet=" \t\n\x0b\x0c\r", min_size=1, max_size=3),
                              min_size=len(values), max_size=len(values)))
    zeros = data.draw(st.lists(st.integers(0, 3), min_size=len(values), max_size=len(values)))
    body = b"".join(s.encode() + b"0" * z + str(v).encode()
                    for s, z, v in zip(seps, zeros, values))
    samples, info = R.parse_pgm(b"P2 %d 1 65535\n" % len(values) + body + b"\n")
    assert samples.shape == (1, len(values))
    np.testing.assert_array_equal(samples[0], np.array(values))
    assert info["warnings"] == []
