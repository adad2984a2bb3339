"""Where a grid sample goes in the output frame.

The contract's "Coordinates" rules, in one place:

- A georeferenced sample sits at its pixel centre: (x, y) = T·(col + 0.5, row + 0.5),
  T the raster's pixel-corner affine transform (rotated or not). A transform without a
  CRS is used as it is (``output_crs`` None).
- A raster with no transform: x = col·D, y = (rows − 1 − row)·D, D = ``field.cell_size``.
- A geographic CRS (degrees) is projected to metres: to ``crs`` when given, else to the
  WGS84 UTM zone of the raster's centre (EPSG:326zz north, 327zz south).
- A projected raster with ``crs`` given is reprojected to it.

A frame that cannot be built raises :class:`FrameError` (a ValueError): a geographic
CRS whose transform puts samples beyond ±90° latitude, a geocentric CRS, coordinates
beyond :data:`COORD_LIMIT`; ``option`` says whether an option (``--cell-size``) or the
raster itself is at fault.

``Frame.mirrored`` is True when the map (col, −row) → (x, y) reverses orientation (a
south-up transform, say); writers then need each face's winding reversed so that
triangles stay counter-clockwise seen from above (see :func:`orient_faces`).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "COORD_LIMIT",
    "FrameError",
    "Frame",
    "output_frame",
    "frame_for",
    "parse_crs",
    "utm_epsg",
    "orient_faces",
    "mesh_positions",
]


#: Largest |coordinate| a frame may give: squares and sums of such numbers stay finite in
#: float64, and a mesh's extent fits glTF's float32 positions (max 3.4e38).
COORD_LIMIT = 1e30


class FrameError(ValueError):
    """The raster cannot be placed in an output frame; ``option`` True when an option
    value (not the raster's georeferencing) is the cause."""

    def __init__(self, message: str, *, option: bool = False):
        super().__init__(message)
        self.option = option


# --------------------------------------------------------------------------- CRS helpers

def parse_crs(crs: Any):
    """A :class:`pyproj.CRS` from an EPSG code ("EPSG:32633", "32633", 32633), WKT,
    or anything pyproj accepts. Raises ValueError with a one-line message otherwise."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    if isinstance(crs, CRS):
        return crs
    if isinstance(crs, bool):
        raise ValueError(f"invalid CRS {crs!r}: expected an EPSG code or WKT")
    if isinstance(crs, int):
        text = f"EPSG:{crs}"
    elif isinstance(crs, str):
        text = crs.strip()
        if not text:
            raise ValueError("invalid CRS '': expected an EPSG code (e.g. EPSG:32633) or WKT")
        if text.isdigit():
            text = f"EPSG:{text}"
    else:
        text = crs  # e.g. a rasterio CRS: pyproj reads anything with to_wkt()
    try:
        return CRS.from_user_input(text)
    except (CRSError, TypeError, ValueError) as exc:
        shown = crs if not isinstance(crs, str) or len(crs) <= 60 else crs[:57] + "..."
        detail = " ".join(str(exc).split())
        raise ValueError(
            f"invalid CRS {shown!r}: expected an EPSG code (e.g. EPSG:32633) or WKT ({detail})"
        ) from None


def _horizontal(crs):
    """The 2-D horizontal part of a CRS (compound → its first component; 3-D → 2-D)."""
    if crs.is_compound and crs.sub_crs_list:
        crs = crs.sub_crs_list[0]
    try:
        crs = crs.to_2d()
    except Exception:  # older pyproj, or a CRS without a 2-D form: use it as is
        pass
    return crs


def utm_epsg(lon: float, lat: float) -> int:
    """EPSG code of the WGS84 UTM zone holding (lon, lat): 326zz north, 327zz south."""
    if not (math.isfinite(lon) and math.isfinite(lat)):
        raise ValueError(f"cannot choose a UTM zone for lon={lon}, lat={lat}")
    lon = ((lon + 180.0) % 360.0) - 180.0
    zone = int(math.floor((lon + 180.0) / 6.0)) + 1
    zone = min(max(zone, 1), 60)
    return (32600 if lat >= 0 else 32700) + zone


def _epsg_of(crs) -> int | None:
    try:
        code = crs.to_epsg()
    except Exception:
        return None
    return int(code) if code is not None else None


def _affine_coeffs(transform) -> tuple[float, float, float, float, float, float]:
    """(a, b, c, d, e, f) of an affine.Affine (x = a·col + b·row + c, y = d·col + e·row + f),
    or of a sequence given in that order."""
    if all(hasattr(transform, k) for k in "abcdef"):
        vals = [transform.a, transform.b, transform.c, transform.d, transform.e, transform.f]
    else:
        seq = list(transform)
        if len(seq) not in (6, 9):
            raise ValueError(f"expected an affine transform, got {transform!r}")
        vals = seq[:6]
    vals = tuple(float(v) for v in vals)
    if not all(math.isfinite(v) for v in vals):
        raise FrameError(f"the raster's transform is not finite: {vals}")
    a, b, _, d, e, _ = vals
    det = a * e - b * d
    if det == 0.0 or not math.isfinite(det):
        raise FrameError(f"the raster's transform is singular: {vals}")
    return vals  # type: ignore[return-value]


# --------------------------------------------------------------------------- the frame

class Frame:
    """Maps integer sample indices to (x, y) in the output frame.

    Attributes
    ----------
    output_crs : str or None
        WKT of the output CRS (None when the raster has no CRS).
    mirrored : bool
        True when (col, −row) → (x, y) reverses orientation.
    method : str
        "grid" (no transform), "affine" (T used as it is) or "projection".
    """

    def __init__(self, *, shape, method, cell_size=1.0, coeffs=None, transformer=None,
                 output_crs=None, source_crs=None, source_geographic=False, epsg=None,
                 lon_period=360.0):
        self.shape = (int(shape[0]), int(shape[1]))
        self.method = method
        self.cell_size = float(cell_size)
        self._coeffs = coeffs
        self._transformer = transformer
        self.output_crs = output_crs
        self.source_crs = source_crs
        self.source_geographic = bool(source_geographic)
        self.output_epsg = epsg
        # a geographic source: the inverse frame brings longitudes back near this one
        self._lon_centre = None
        self._lon_period = 360.0
        if source_geographic and coeffs is not None:
            a, b, c, _d, _e, _f = coeffs
            self._lon_centre = a * self.shape[1] / 2.0 + b * self.shape[0] / 2.0 + c
            self._lon_period = float(lon_period)
        self.mirrored = bool(self._orientation_reversed())

    # -- mapping ----------------------------------------------------------------------
    def _xy_float(self, rows, cols):
        rows = np.asarray(rows, dtype=np.float64)
        cols = np.asarray(cols, dtype=np.float64)
        rows, cols = np.broadcast_arrays(rows, cols)
        if self.method == "grid":
            d = self.cell_size
            x = cols * d
            y = (self.shape[0] - 1 - rows) * d
            return np.array(x, dtype=np.float64), np.array(y, dtype=np.float64)
        a, b, c, d, e, f = self._coeffs
        pc = cols + 0.5
        pr = rows + 0.5
        x = a * pc + b * pr + c
        y = d * pc + e * pr + f
        if self.method == "projection":
            shp = x.shape
            x, y = self._transformer.transform(x.ravel(), y.ravel())
            x = np.asarray(x, dtype=np.float64).reshape(shp)
            y = np.asarray(y, dtype=np.float64).reshape(shp)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                target = f"EPSG:{self.output_epsg}" if self.output_epsg else "the output CRS"
                raise FrameError(f"some samples cannot be projected to {target}")
        return np.array(x, dtype=np.float64), np.array(y, dtype=np.float64)

    def xy(self, rows, cols):
        """(x, y) float64 arrays for sample indices ``rows``, ``cols`` (broadcast)."""
        return self._xy_float(rows, cols)

    def grid(self, x, y):
        """The inverse of :meth:`xy`: fractional (col, row) of output-frame positions."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if self.method == "grid":
            d = self.cell_size
            return x / d, (self.shape[0] - 1) - y / d
        if self.method == "projection":
            from pyproj.enums import TransformDirection

            sx, sy = self._transformer.transform(x, y, direction=TransformDirection.INVERSE)
            x = np.asarray(sx, dtype=np.float64)
            y = np.asarray(sy, dtype=np.float64)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                raise ValueError("some vertices cannot be projected back to the raster's CRS")
            if self._lon_centre is not None:
                # PROJ answers in [-180, 180]: a raster across the antimeridian (179.9 to
                # 180.1, say) has its longitudes beyond, so bring each back within half a
                # turn of the raster's centre
                p, c0 = self._lon_period, self._lon_centre
                x = c0 + np.mod(x - c0 + p / 2.0, p) - p / 2.0
        a, b, c, d, e, f = self._coeffs
        det = a * e - b * d
        dx, dy = x - c, y - f
        return (e * dx - b * dy) / det - 0.5, (a * dy - d * dx) / det - 0.5

    def _orientation_reversed(self) -> bool:
        if self.method == "grid":
            return self.cell_size < 0
        a, b, _, d, e, _ = self._coeffs
        if self.method == "affine":
            # x = a·u − b·v, y = d·u − e·v for (u, v) = (col, −row): det = −(ae − bd)
            return (a * e - b * d) > 0
        # projection: sign of the Jacobian of (col, −row) → (x, y) at the centre sample
        r0 = (self.shape[0] - 1) / 2.0
        c0 = (self.shape[1] - 1) / 2.0
        h = 0.5
        xs, ys = self._xy_float(np.array([r0, r0, r0 - h, r0 + h]),
                                np.array([c0 - h, c0 + h, c0, c0]))
        dx_dc = (xs[1] - xs[0]) / (2 * h)
        dy_dc = (ys[1] - ys[0]) / (2 * h)
        dx_dr = (xs[3] - xs[2]) / (2 * h)
        dy_dr = (ys[3] - ys[2]) / (2 * h)
        det_colrow = dx_dc * dy_dr - dx_dr * dy_dc
        if not math.isfinite(det_colrow) or det_colrow == 0.0:
            raise FrameError("the projection to the output CRS is degenerate at the raster's "
                             "centre")
        return det_colrow > 0  # det in (col, −row) is −det in (col, row)

    # -- report -----------------------------------------------------------------------
    def describe(self) -> dict:
        """A JSON-safe summary for the report."""
        name = None
        if self.output_crs is not None:
            try:
                name = parse_crs(self.output_crs).name
            except ValueError:
                name = None
        return {
            "method": self.method,
            "output_crs": self.output_crs,
            "output_crs_name": name,
            "output_epsg": self.output_epsg,
            "source_geographic": self.source_geographic,
            "mirrored": bool(self.mirrored),
            "cell_size": self.cell_size if self.method == "grid" else None,
            "transform": list(self._coeffs) if self._coeffs is not None else None,
        }

    def __repr__(self) -> str:
        return (f"Frame(method={self.method!r}, shape={self.shape}, "
                f"epsg={self.output_epsg}, mirrored={self.mirrored})")


def output_frame(field, crs=None) -> Frame:
    """The output frame of ``field`` (a :class:`~heightmesh.heightfield.HeightField`).

    ``crs``: the requested output CRS (EPSG code or WKT), or None for the default (the
    raster's own CRS, or for a geographic CRS the UTM zone of the raster's centre).
    Raises ValueError for a bad ``crs``, a ``crs`` the raster cannot be reprojected to
    (no CRS of its own), or a geographic/geocentric target; :class:`FrameError` when the
    raster's own georeferencing (or ``--cell-size``) cannot place it. A field whose
    ``meta`` has a ``tile`` (``--tile Z/X/Y``, EPSG:3857) goes to the UTM zone of its
    centre by default, as a geographic raster does.
    """
    shape = field.shape
    target = parse_crs(crs) if crs is not None else None
    if target is not None:
        th = _horizontal(target)
        if not th.is_projected:
            kind = "geographic" if th.is_geographic else "not projected"
            raise ValueError(
                f"--crs must be a projected CRS in metres; {th.name!r} is {kind}"
            )

    transform = getattr(field, "transform", None)
    src_text = getattr(field, "crs", None)

    if transform is None:
        if target is not None:
            raise ValueError("--crs needs a georeferenced raster (this one has no transform)")
        d = float(field.cell_size)
        if not math.isfinite(d) or d <= 0:
            raise FrameError(f"--cell-size must be a finite number > 0, got {field.cell_size!r}",
                             option=True)
        reach = (max(shape) - 1) * d
        if reach > COORD_LIMIT:
            raise FrameError(f"--cell-size {d:g} puts samples {reach:.3g} away, beyond "
                             f"{COORD_LIMIT:g}", option=True)
        return Frame(shape=shape, method="grid", cell_size=d)

    coeffs = _affine_coeffs(transform)
    corners = _corners(coeffs, shape)
    if np.max(np.abs(corners)) > COORD_LIMIT:
        raise FrameError(f"the raster's transform puts samples at {np.max(np.abs(corners)):.3g}, "
                         f"beyond {COORD_LIMIT:g}")

    if src_text is None or (isinstance(src_text, str) and not src_text.strip()):
        if target is not None:
            raise ValueError("--crs needs a raster with a CRS to reproject from (this one has none)")
        return Frame(shape=shape, method="affine", coeffs=coeffs)

    try:
        src = parse_crs(src_text)
    except ValueError:
        if target is not None:
            raise ValueError("the raster's CRS cannot be read, so it cannot be reprojected to --crs")
        # An unreadable CRS on a raster we do not reproject: keep it as it is.
        return Frame(shape=shape, method="affine", coeffs=coeffs,
                     output_crs=str(src_text), source_crs=str(src_text))

    src_h = _horizontal(src)
    geographic = bool(src_h.is_geographic)
    if getattr(src_h, "is_geocentric", False):
        raise FrameError(f"the raster's CRS {src_h.name!r} is geocentric (X, Y, Z from the "
                         "Earth's centre); expected a projected or geographic CRS")
    lon_period = 360.0
    if geographic:
        lon_period = _lon_period(src_h)
        lons, lats = corners[:, 0], corners[:, 1]
        quarter, reach = lon_period / 4.0, 1.5 * lon_period  # 0..360 grids go past 360
        if np.max(np.abs(lats)) > quarter or np.max(np.abs(lons)) > reach:
            far = lats[np.argmax(np.abs(lats))] if np.max(np.abs(lats)) > quarter else \
                lons[np.argmax(np.abs(lons))]
            raise FrameError(
                f"the raster's CRS {src_h.name!r} is geographic (longitude, latitude), but its "
                f"transform puts samples at {far:.6g}; expected latitudes within ±{quarter:g} "
                f"and longitudes within ±{reach:g}: the CRS does not fit the transform")
    tiled = bool(getattr(field, "meta", {}).get("tile"))

    if target is None and not geographic and not tiled:
        return Frame(shape=shape, method="affine", coeffs=coeffs, output_crs=src.to_wkt(),
                     source_crs=src.to_wkt(), epsg=_epsg_of(src))

    from pyproj import Transformer

    if target is None:
        # the UTM zone of the raster's centre (the centre of its extent, in WGS84 lon/lat);
        # a Web Mercator tile (--tile) too, as Mercator stretches distances by 1/cos(lat)
        a, b, c, d, e, f = coeffs
        cx = a * shape[1] / 2.0 + b * shape[0] / 2.0 + c
        cy = d * shape[1] / 2.0 + e * shape[0] / 2.0 + f
        to_ll = Transformer.from_crs(src_h, parse_crs("EPSG:4326"), always_xy=True)
        lon, lat = to_ll.transform(cx, cy)
        target = parse_crs(f"EPSG:{utm_epsg(float(lon), float(lat))}")
        th = target
    elif not geographic:
        same = False
        try:
            same = src_h.equals(th, ignore_axis_order=True)
        except Exception:
            same = False
        if not same:
            es, et = _epsg_of(src_h), _epsg_of(th)
            same = es is not None and es == et
        if same:
            return Frame(shape=shape, method="affine", coeffs=coeffs, output_crs=target.to_wkt(),
                         source_crs=src.to_wkt(), epsg=_epsg_of(target))

    transformer = Transformer.from_crs(src_h, th, always_xy=True)
    return Frame(shape=shape, method="projection", coeffs=coeffs, transformer=transformer,
                 output_crs=target.to_wkt(), source_crs=src.to_wkt(),
                 source_geographic=geographic, epsg=_epsg_of(target), lon_period=lon_period)


def _corners(coeffs, shape) -> np.ndarray:
    """(4, 2) source coordinates of the corner samples' pixel centres."""
    a, b, c, d, e, f = coeffs
    rows, cols = shape
    pc = np.array([0.5, cols - 0.5, 0.5, cols - 0.5])
    pr = np.array([0.5, 0.5, rows - 0.5, rows - 0.5])
    with np.errstate(over="ignore", invalid="ignore"):
        pts = np.column_stack([a * pc + b * pr + c, d * pc + e * pr + f])
    if not np.all(np.isfinite(pts)):
        raise FrameError("the raster's transform puts samples at infinite coordinates")
    return pts


def _lon_period(crs) -> float:
    """A full turn in the units of a geographic CRS's longitude axis (360 for degrees)."""
    try:
        factor = float(crs.axis_info[0].unit_conversion_factor)  # radians per unit
        if factor > 0 and math.isfinite(factor):
            return 2.0 * math.pi / factor
    except (IndexError, AttributeError, TypeError, ValueError):
        pass
    return 360.0


def frame_for(label, field, crs=None) -> Frame:
    """:func:`output_frame`, its failures as the CLI reports them: InputError (exit 3)
    when the raster's own CRS and transform cannot be used, OptionError (exit 2) when
    ``crs`` or ``--cell-size`` cannot; ``label`` names the raster."""
    from .errors import InputError, OptionError, shown

    try:
        own = output_frame(field)
    except FrameError as err:
        raise (OptionError if err.option else InputError)(f"{shown(label)}: {err}") from err
    except ValueError as err:
        raise InputError(f"{shown(label)}: {err}") from err
    if crs is None:
        return own
    try:
        return output_frame(field, crs=crs)
    except ValueError as err:
        raise OptionError(f"{shown(label)}: {err}") from err


# --------------------------------------------------------------------------- helpers

def orient_faces(faces, frame_or_mirrored) -> np.ndarray:
    """Faces CCW in (col, −row) → faces CCW seen from above in the output frame:
    reversed winding (a, c, b) when the frame is mirrored, else a copy."""
    mirrored = getattr(frame_or_mirrored, "mirrored", frame_or_mirrored)
    f = np.asarray(faces).reshape(-1, 3)
    if mirrored:
        return f[:, [0, 2, 1]].astype(np.int64, copy=False)  # the indexing copies
    return np.array(f, dtype=np.int64, copy=True)


def mesh_positions(frame: Frame, vertices, z) -> np.ndarray:
    """(n, 3) float64 (E, N, U): the output-frame position of each (row, col) vertex,
    its height read from the 2-D height array ``z``."""
    v = np.asarray(vertices, dtype=np.int64).reshape(-1, 2)
    x, y = frame.xy(v[:, 0], v[:, 1])
    h = np.asarray(z, dtype=np.float64)[v[:, 0], v[:, 1]]
    return np.column_stack([x, y, h]).astype(np.float64, copy=False)


def tile_georeferencing(tile, rows: int, cols: int):
    """(affine transform, EPSG:3857 WKT) of the Web Mercator XYZ tile ``(z, x, y)`` held
    by a rows × cols raster: pixel corners on the tile's edges, row 0 at its north edge.

    The XYZ scheme splits the square EPSG:3857 world, ±(π · 6378137) m on each axis
    (taken from pyproj: the projection of longitude 180°), into 2^z × 2^z tiles counted
    from the north-west corner."""
    from affine import Affine
    from pyproj import CRS, Transformer

    z, x, y = (int(v) for v in tile)
    merc = CRS.from_epsg(3857)
    half = abs(Transformer.from_crs(CRS.from_epsg(4326), merc, always_xy=True)
               .transform(180.0, 0.0)[0])
    size = 2.0 * half / (1 << z)
    west, north = -half + x * size, half - y * size
    transform = Affine(size / cols, 0.0, west, 0.0, -size / rows, north)
    return transform, merc.to_wkt()
