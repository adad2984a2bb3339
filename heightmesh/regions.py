"""``--region FILE``: the samples of selective triangulation, as a mask on the input's grid.

A GeoJSON file (RFC 7946, longitude/latitude) is projected to the raster's CRS and
rasterised on its grid; any other file is a mask raster on the same grid (nonzero = inside).

A GeoJSON region may hold at most :data:`MAX_REGION_BYTES` bytes and
:data:`MAX_REGION_VERTICES` polygon positions: a region is an outline, and a bigger one
costs seconds and gigabytes before any meshing (1M positions: 41 MB, 2.6 s, 0.7 GB).
"""
from __future__ import annotations

import json
import os
import warnings as _warnings
from pathlib import Path

import numpy as np

from .heightfield import HeightField
from .readers import (_err, _gdal_cause, _label, _looks_pgm, _one_line, _open_checks, _raster_read,
                      _read_pgm_file)

#: Caps on a GeoJSON region file (see the module docstring).
MAX_REGION_BYTES = 32 << 20
MAX_REGION_VERTICES = 1_000_000


def _positions(coords, depth: int = 0) -> int:
    """How many positions a GeoJSON coordinates array holds (without building it)."""
    if not isinstance(coords, list) or depth > 4:
        return 0
    if coords and not isinstance(coords[0], list):
        return 1
    return sum(_positions(c, depth + 1) for c in coords)


def _polygons(label: str, obj, out: list, depth: int = 0, seen=None) -> None:
    """Walk Features, FeatureCollections and GeometryCollections; shapely builds each
    Polygon and MultiPolygon (and says what is wrong with one it cannot build)."""
    import shapely
    from shapely.geometry import shape

    seen = [0] if seen is None else seen
    if depth > 32:
        raise _err(label, "bad GeoJSON: expected Polygon geometries, found collections nested "
                          "more than 32 deep")
    if not isinstance(obj, dict):
        found = {list: "a list", str: "a string", type(None): "null", bool: "a boolean"}.get(
            type(obj), "a number")
        raise _err(label, "bad GeoJSON: expected Polygon, MultiPolygon, Feature or "
                          f"FeatureCollection objects, found {found}")
    t = obj.get("type")
    if t in ("FeatureCollection", "GeometryCollection"):
        member = "features" if t == "FeatureCollection" else "geometries"
        items = obj.get(member)
        if not isinstance(items, list):
            raise _err(label, f"bad GeoJSON: a {t} needs a {member!r} list")
        for item in items:
            _polygons(label, item, out, depth + 1, seen)
    elif t == "Feature":
        if obj.get("geometry") is not None:
            _polygons(label, obj["geometry"], out, depth + 1, seen)
    elif t in ("Polygon", "MultiPolygon"):
        if not isinstance(obj.get("coordinates"), list):
            raise _err(label, f"bad GeoJSON: a {t} needs a 'coordinates' list")
        seen[0] += _positions(obj["coordinates"])
        if seen[0] > MAX_REGION_VERTICES:
            raise _err(label, f"GeoJSON region too detailed: more than {MAX_REGION_VERTICES:,} "
                              f"positions (the cap is {MAX_REGION_VERTICES:,} positions and "
                              f"{MAX_REGION_BYTES >> 20} MiB); simplify the outline")
        try:
            g = shape(obj)
        except (ValueError, TypeError, IndexError, OverflowError,
                shapely.errors.ShapelyError) as e:
            raise _err(label, f"bad GeoJSON {t}: expected linear rings of at least 4 [lon, lat] "
                              f"positions ({_one_line(str(e))})") from None
        xy = shapely.get_coordinates(g)
        if not np.isfinite(xy).all():
            raise _err(label, f"bad GeoJSON {t}: expected finite [lon, lat] positions, found "
                              "NaN or infinity")
        out.append(g)
    else:
        raise _err(label, f"bad GeoJSON: expected Polygon, MultiPolygon, Feature or "
                          f"FeatureCollection, found type {str(t)[:40]!r}")


def _geojson_region(path, label: str, data: bytes, field: HeightField) -> np.ndarray:
    from rasterio.features import rasterize

    shapes = _geojson_shapes(label, data, field.crs, field.transform, field.path)
    try:
        mask = rasterize(shapes, out_shape=field.shape, transform=field.transform, fill=0,
                         default_value=1, dtype="uint8", all_touched=False)
    except Exception as e:
        raise _err(label, f"cannot rasterize the region: {_gdal_cause(e)}")
    return mask.astype(bool)


def _geojson_shapes(label: str, data: bytes, crs, transform, input_name) -> list:
    """The GeoJSON's polygons in the input's CRS, as (geometry, 1) pairs to rasterise."""
    import pyproj
    import shapely

    try:
        obj = json.loads(data.decode("utf-8-sig"), parse_int=_number)
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise _err(label, f"not valid GeoJSON: {type(e).__name__}: {e}")
    if transform is None or not crs:
        raise _err(label, f"a GeoJSON region (longitude/latitude) needs an input with a CRS and "
                          f"a geotransform; {input_name or 'the input'} has "
                          f"{'no CRS' if transform is not None else 'no georeferencing'}"
                          " (use a mask raster on the input's grid instead)")
    src_crs = "OGC:CRS84"
    geographic = True
    legacy = obj.get("crs") if isinstance(obj, dict) else None
    if isinstance(legacy, dict) and isinstance(legacy.get("properties"), dict):
        name = legacy["properties"].get("name")
        if isinstance(name, str):  # pre-RFC-7946 "crs" member: honoured (lenient)
            try:
                c = pyproj.CRS.from_user_input(name)
            except Exception:
                raise _err(label, f"bad GeoJSON: unknown crs {name[:60]!r}")
            if not c.is_geographic:
                src_crs, geographic = c, False
    polys: list = []
    _polygons(label, obj, polys)
    if not polys:
        raise _err(label, "bad GeoJSON: no Polygon or MultiPolygon geometry found")
    xy = shapely.get_coordinates(polys)
    if not len(xy):
        raise _err(label, "bad GeoJSON: every polygon is empty")
    if geographic and ((np.abs(xy[:, 0]) > 180).any() or (np.abs(xy[:, 1]) > 90).any()):
        raise _err(label, f"bad GeoJSON: coordinates must be longitude/latitude in degrees "
                          f"(RFC 7946), found ({xy[0, 0]:g}, {xy[0, 1]:g}); projected coordinates "
                          "need a mask raster instead")
    try:
        tr = pyproj.Transformer.from_crs(src_crs, pyproj.CRS.from_wkt(crs), always_xy=True)
    except Exception as e:
        raise _err(label, f"cannot transform GeoJSON coordinates to the input's CRS: {e}")

    def project(pts):
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            x, y = tr.transform(pts[:, 0], pts[:, 1])
        return np.column_stack([x, y]).astype(np.float64)

    # edges are straight in lon/lat, not in the raster's CRS: densify before projecting
    extent = float(np.max(xy.max(axis=0) - xy.min(axis=0)))
    step = max(0.01 if geographic else extent / 256.0, extent / max(1.0, 2e5 / max(len(xy), 1)),
               1e-9)
    shapes = []
    for g in shapely.transform(shapely.segmentize(polys, step), project):
        if not np.isfinite(shapely.get_coordinates(g)).all():
            raise _err(label, "GeoJSON coordinates fall outside the input CRS's area")
        if not g.is_valid:
            g = shapely.make_valid(g)
        if not g.is_empty:
            shapes.append((g, 1))
    if not shapes:
        raise _err(label, "bad GeoJSON: every polygon is empty")
    return shapes


def _number(text: str):
    """A JSON integer; one too long for Python's int parsing (4300 digits) is a float
    (an infinite one, refused later as a coordinate) instead of a ValueError that
    suggests sys.set_int_max_str_digits()."""
    return int(text) if len(text) <= 20 else float(text)


def _mask_region(path, label: str, field: HeightField) -> np.ndarray:
    if _looks_pgm(path):
        arr, _ = _read_pgm_file(path, label, None)
        valid = np.ones(arr.shape, dtype=bool)
    else:
        res = _raster_read(path, label, band=None, encoding=None, max_bytes=None, for_mask=True)
        arr, valid = res["raw"], res["valid"]
    if tuple(arr.shape) != tuple(field.shape):
        raise _err(label, f"mask raster is {arr.shape[0]}×{arr.shape[1]}; expected the input's "
                          f"grid {field.shape[0]}×{field.shape[1]}")
    with np.errstate(invalid="ignore"):
        inside = (arr != 0) & valid
    if arr.dtype.kind == "f":
        inside &= ~np.isnan(arr)
    return inside


def read_region(path, field: HeightField) -> np.ndarray:
    """``--region FILE`` → (rows, cols) bool, True for samples inside the region.

    GeoJSON (RFC 7946: longitude/latitude WGS84; Polygon, MultiPolygon, Feature,
    FeatureCollection, GeometryCollection of those) is projected to the field's CRS with pyproj
    (edges densified, since they are straight in lon/lat) and rasterized on the field's grid: a
    sample is inside when its pixel centre is inside a polygon.  A GeoJSON region needs a field
    with a CRS and a transform; otherwise InputError (use a mask raster).  A legacy
    (pre-RFC 7946) ``crs`` member naming a projected CRS is honoured.  A file that does not
    start with ``{`` and is not ``.json``/``.geojson`` is a mask raster on the field's grid
    (same shape): nonzero valid samples are inside.  A region covering no sample is an
    InputError.
    """
    label = _label(path)
    try:
        mask = _read_region(path, label, field)
    except MemoryError as err:  # the region's fault, not the DEM's
        from .readers import out_of_memory

        raise out_of_memory(path, err) from None
    if not mask.any():
        raise _err(label, f"region covers no sample of {field.path or 'the input'} "
                          f"({field.shape[0]}×{field.shape[1]}); expected at least one inside")
    return mask


def _is_geojson(path, label) -> bool:
    """Whether a region file is GeoJSON (by its suffix or its first byte), else a mask
    raster; the file's checks (exists, regular, readable) first."""
    _open_checks(path, label)
    with open(path, "rb") as f:
        head = f.read(64)
    return Path(path).suffix.lower() in (".json", ".geojson") or \
        head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{")


def _geojson_bytes(path, label) -> bytes:
    """A GeoJSON region's bytes, refused above the size cap (also if it grows while read)."""
    size = os.path.getsize(path)
    if size > MAX_REGION_BYTES:
        raise _err(label, f"GeoJSON region too large: {size:,} bytes (the cap is "
                          f"{MAX_REGION_BYTES >> 20} MiB and {MAX_REGION_VERTICES:,} positions); "
                          "simplify the outline")
    with open(path, "rb") as f:
        data = f.read(MAX_REGION_BYTES + 1)
    if len(data) > MAX_REGION_BYTES:  # it grew meanwhile
        raise _err(label, f"GeoJSON region too large: over {MAX_REGION_BYTES >> 20} MiB")
    return data


def _read_region(path, label: str, field: HeightField) -> np.ndarray:
    if not _is_geojson(path, label):
        return _mask_region(path, label, field)
    data = _geojson_bytes(path, label)
    return _geojson_region(path, label, data, field)


# --------------------------------------------------------------------------- tiled work

class TiledRegion:
    """``--region`` in tiled work: the inside test of any window of the input's grid.

    A sample's answer does not depend on the window that asks, so two tiles agree on
    every sample they share (their border) and the tiles' answers together are one mask
    of the whole grid, never held in one place. A GeoJSON region is kept as its
    polygons in the raster's pixel space (``~transform``: sample (r, c) has its pixel
    centre at (c + ½, r + ½), exact in floating point wherever the window starts), and a
    sample is inside when its centre is inside a polygon (shapely's ``contains_xy``; a
    centre exactly on an outline is outside; untiled, GDAL's rasterisation has the same
    rule up to such centres). A mask raster is read window by window (nonzero valid
    samples are inside). Small to send: the polygons or the mask's path.
    """

    def __init__(self, path: str, kind: str, shape, wkb: bytes | None = None):
        self.path, self.kind, self.shape, self.wkb = str(path), kind, tuple(shape), wkb
        self._geom = None

    def __getstate__(self):
        return {"path": self.path, "kind": self.kind, "shape": self.shape, "wkb": self.wkb}

    def __setstate__(self, state):
        self.__init__(state["path"], state["kind"], state["shape"], state["wkb"])

    def mask(self, window) -> np.ndarray:
        """(rows, cols) bool for ``window`` = (row0, col0, rows, cols) of the input's grid."""
        r0, c0, nr, nc = (int(v) for v in window)
        if self.kind == "mask":
            return _mask_window(self.path, _label(self.path), (r0, c0, nr, nc))
        import shapely

        if self._geom is None:
            self._geom = shapely.from_wkb(self.wkb)
            shapely.prepare(self._geom)
        out = np.zeros((nr, nc), dtype=bool)
        x0, y0, x1, y1 = shapely.bounds(self._geom)
        # only the rows and columns whose centres can fall inside the polygons' box
        a = max(0, int(np.floor(y0 - 0.5)) - r0)
        b = min(nr, int(np.ceil(y1 - 0.5)) - r0 + 1)
        c = max(0, int(np.floor(x0 - 0.5)) - c0)
        d = min(nc, int(np.ceil(x1 - 0.5)) - c0 + 1)
        if a >= b or c >= d:
            return out
        rr, cc = np.mgrid[r0 + a:r0 + b, c0 + c:c0 + d]
        out[a:b, c:d] = shapely.contains_xy(self._geom, cc + 0.5, rr + 0.5)
        return out


def tiled_region(path, header) -> TiledRegion:
    """``--region FILE`` for a raster described by its header (``readers.read_header``):
    the GeoJSON parsed and projected once here, or the mask raster's grid checked."""
    label = _label(path)
    if not _is_geojson(path, label):
        shape = _mask_shape(path, label)
        if tuple(shape) != tuple(header.shape):
            raise _err(label, f"mask raster is {shape[0]}×{shape[1]}; expected the input's "
                              f"grid {header.shape[0]}×{header.shape[1]}")
        return TiledRegion(path, "mask", header.shape)
    import shapely

    data = _geojson_bytes(path, label)
    shapes = _geojson_shapes(label, data, header.crs, header.transform, header.path)
    inv = ~header.transform

    def to_pixels(xy):
        x, y = xy[:, 0], xy[:, 1]
        return np.column_stack([inv.a * x + inv.b * y + inv.c, inv.d * x + inv.e * y + inv.f])

    geom = shapely.union_all([shapely.transform(g, to_pixels) for g, _ in shapes])
    return TiledRegion(path, "geojson", header.shape, shapely.to_wkb(geom))


def _mask_shape(path, label: str):
    if _looks_pgm(path):
        _, info = _read_pgm_file(path, label, None, header_only=True)
        return tuple(info["shape"])
    res = _raster_read(path, label, band=None, encoding=None, max_bytes=None, for_mask=True,
                       header_only=True)
    return tuple(res["shape"])


def _mask_window(path, label: str, window) -> np.ndarray:
    """The inside samples of one window of a mask raster (:func:`_mask_region`'s rule)."""
    if _looks_pgm(path):
        arr, _ = _read_pgm_file(path, label, None, window=window)
        valid = np.ones(arr.shape, dtype=bool)
    else:
        res = _raster_read(path, label, band=None, encoding=None, max_bytes=None,
                           for_mask=True, window=window)
        arr, valid = res["raw"], res["valid"]
    with np.errstate(invalid="ignore"):
        inside = (arr != 0) & valid
    if arr.dtype.kind == "f":
        inside &= ~np.isnan(arr)
    return np.ascontiguousarray(inside)
