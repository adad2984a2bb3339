"""Placing output-frame positions on the Earth: ECEF (EPSG:4978) and local tile frames.

A map projection is flat and the Earth is not: 4 km from the centre of a tile its
surface has dropped d²/2R ≈ 1.3 m below the centre's tangent plane, and a UTM grid's
north turns against true north by up to a few degrees near the edge of its zone. So
every vertex goes through pyproj to ECEF, and a 3D Tiles tile stores its positions in
its own east-north-up frame (origin and axes in ECEF, as the tile's ``transform``),
small numbers that float32 holds to a fraction of a millimetre.

Heights: ECEF needs heights above the ellipsoid, DEMs usually hold heights above a
geoid. When the raster's CRS names a vertical CRS that pyproj can transform (its grid
installed), that transformation is used; otherwise heights are taken as ellipsoidal,
in the vertical CRS's unit converted to metres (metres when none is named), and
:attr:`Placement.warnings` says so. A raster without a CRS is placed in a local
frame: (E, N, height) as they are, with a warning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field

import numpy as np

__all__ = [
    "Placement",
    "placement",
    "enu_axes",
    "tile_frame",
    "to_local",
    "column_major",
    "from_column_major",
]

WGS84_ECEF = "EPSG:4978"
WGS84_3D = "EPSG:4979"


def enu_axes(lon_deg: float, lat_deg: float) -> np.ndarray:
    """(3, 3) float64: the east, north and up unit vectors (columns) in ECEF at a
    geodetic longitude/latitude (up is the ellipsoid normal)."""
    lon, lat = math.radians(lon_deg), math.radians(lat_deg)
    sl, cl = math.sin(lon), math.cos(lon)
    sp, cp = math.sin(lat), math.cos(lat)
    east = [-sl, cl, 0.0]
    north = [-sp * cl, -sp * sl, cp]
    up = [cp * cl, cp * sl, sp]
    return np.array([east, north, up], dtype=np.float64).T


def column_major(m) -> list[float]:
    """A 4×4 matrix as 3D Tiles' ``transform``: 16 numbers, column after column."""
    m = np.asarray(m, dtype=np.float64).reshape(4, 4)
    return [float(v) + 0.0 for v in m.T.reshape(-1)]


def from_column_major(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float64).reshape(4, 4).T.copy()


def to_local(world: np.ndarray, points) -> np.ndarray:
    """ECEF (or local-frame) points (n, 3) into the frame whose 4×4 ``world`` matrix
    maps it to ECEF (a rigid motion: the inverse is the transposed rotation)."""
    w = np.asarray(world, dtype=np.float64)
    r, o = w[:3, :3], w[:3, 3]
    return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - o) @ r


@dataclass
class Placement:
    """How one raster's output frame goes to ECEF. Picklable (only WKT strings are
    kept; pyproj transformers are made on first use in each process)."""

    horizontal_wkt: str | None  # the output frame's CRS; None: a local frame
    vertical_wkt: str | None = None  # the raster's vertical CRS, when it names one
    height_factor: float = 1.0  # metres per height unit
    datum: str = "ellipsoid"  # "ellipsoid", "vertical" (transformed) or "local"
    warnings: list[str] = dc_field(default_factory=list)

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_to_ecef", None)
        state.pop("_to_geodetic", None)
        return state

    @property
    def georeferenced(self) -> bool:
        return self.horizontal_wkt is not None

    def describe(self) -> dict:
        """JSON-safe facts for the tileset's ``asset.extras``."""
        return {"georeferenced": self.georeferenced, "heights": self.datum,
                "vertical_crs": _crs_name(self.vertical_wkt),
                "height_unit_metres": self.height_factor,
                "frame": "ECEF (EPSG:4978)" if self.georeferenced else "local",
                "warnings": list(self.warnings)}

    def _transformers(self):
        if getattr(self, "_to_ecef", None) is None:
            from pyproj import CRS, Transformer

            if self.datum == "vertical":
                src = _compound(self.horizontal_wkt, self.vertical_wkt)
                self._to_ecef = Transformer.from_crs(src, WGS84_ECEF, always_xy=True,
                                                     allow_ballpark=False, only_best=True)
            else:
                src = CRS.from_wkt(self.horizontal_wkt).to_3d()
                self._to_ecef = Transformer.from_crs(src, WGS84_ECEF, always_xy=True)
            self._to_geodetic = Transformer.from_crs(WGS84_ECEF, WGS84_3D, always_xy=True)
        return self._to_ecef, self._to_geodetic

    def to_ecef(self, e, n, h) -> np.ndarray:
        """(n, 3) float64 ECEF of output-frame positions (E, N) with heights ``h`` in
        height units; the local frame returns (E, N, h · height_factor) as they are."""
        e = np.asarray(e, dtype=np.float64).ravel()
        n = np.asarray(n, dtype=np.float64).ravel()
        h = np.asarray(h, dtype=np.float64).ravel()
        if not self.georeferenced:
            return np.column_stack([e, n, h * self.height_factor])
        to_ecef, _ = self._transformers()
        hh = h if self.datum == "vertical" else h * self.height_factor
        x, y, z = to_ecef.transform(e, n, hh)
        out = np.column_stack([x, y, z]).astype(np.float64)
        if not np.all(np.isfinite(out)):
            raise ValueError("some positions cannot be transformed to ECEF (EPSG:4978)")
        return out

    def geodetic(self, ecef) -> np.ndarray:
        """(n, 3) longitude, latitude (degrees) and ellipsoidal height of ECEF points."""
        p = np.asarray(ecef, dtype=np.float64).reshape(-1, 3)
        _, to_geo = self._transformers()
        lon, lat, h = to_geo.transform(p[:, 0], p[:, 1], p[:, 2])
        return np.column_stack([lon, lat, h])

    def frame_at(self, ecef_point) -> np.ndarray:
        """4×4 float64: the east-north-up frame at an ECEF point (axes along the
        ellipsoid there), as the matrix that maps that frame to ECEF. In a local
        frame: a translation."""
        o = np.asarray(ecef_point, dtype=np.float64).reshape(3)
        m = np.eye(4)
        if self.georeferenced:
            lon, lat, _ = self.geodetic(o[None])[0]
            m[:3, :3] = enu_axes(lon, lat)
        m[:3, 3] = o
        return m


def tile_frame(pl: Placement, e_centre: float, n_centre: float, h_centre: float) -> np.ndarray:
    """The frame of a tile centred at output-frame (E, N, h): ENU at that point."""
    return pl.frame_at(pl.to_ecef([e_centre], [n_centre], [h_centre])[0])


def _crs_name(wkt):
    if wkt is None:
        return None
    from pyproj import CRS

    try:
        return CRS.from_wkt(wkt).name
    except Exception:
        return None


def _compound(h_wkt: str, v_wkt: str):
    from pyproj import CRS
    from pyproj.crs import CompoundCRS

    h, v = CRS.from_wkt(h_wkt), CRS.from_wkt(v_wkt)
    return CompoundCRS(name=f"{h.name} + {v.name}", components=[h, v])


def _vertical_of(crs):
    """The vertical component of a CRS, or None (a 2-D or 3-D ellipsoidal CRS)."""
    if crs.is_compound:
        for sub in crs.sub_crs_list:
            if sub.is_vertical:
                return sub
    if crs.is_vertical:
        return crs
    return None


def placement(frame, source_crs=None) -> Placement:
    """The :class:`Placement` for a :class:`~heightmesh.coords.Frame` (the output
    frame) of a raster whose own CRS is ``source_crs`` (WKT, or None)."""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import ProjError

    if frame.output_crs is None:
        return Placement(None, datum="local", warnings=[
            "the raster has no CRS, so the tileset cannot be placed on the globe: it is in "
            "a local frame (x east, y north, z up, in the raster's units)"])
    try:
        out = CRS.from_user_input(frame.output_crs)
    except Exception:
        return Placement(None, datum="local", warnings=[
            "the raster's CRS cannot be read, so the tileset cannot be placed on the globe: "
            "it is in a local frame (x east, y north, z up, in the raster's units)"])
    if out.is_compound:
        out = out.sub_crs_list[0]
    horizontal = out.to_2d().to_wkt()
    src = None
    if source_crs:
        try:
            src = CRS.from_user_input(source_crs)
        except Exception:
            src = None
    vertical = _vertical_of(src) if src is not None else None
    if vertical is None:
        if src is not None and len(src.axis_info) == 3:
            return Placement(horizontal, datum="ellipsoid")  # a 3-D CRS: ellipsoidal heights
        return Placement(horizontal, datum="ellipsoid", warnings=[
            "the raster's CRS names no vertical datum: heights are taken as metres above the "
            "WGS84 ellipsoid (heights above a geoid would sit some tens of metres off)"])
    factor = float(vertical.axis_info[0].unit_conversion_factor) if vertical.axis_info else 1.0
    try:
        t = Transformer.from_crs(_compound(horizontal, vertical.to_wkt()), WGS84_ECEF,
                                 always_xy=True, allow_ballpark=False, only_best=True)
        probe = t.transform(*_probe_point(frame), 0.0)
        if not all(math.isfinite(v) for v in probe):
            raise ProjError("no result")
    except ProjError as exc:
        detail = " ".join(str(exc).split())
        grid = ""
        if "Grid" in detail and "not available" in detail:
            grid = " (" + detail[detail.index("Grid"):].split(" is not available")[0] + " is not installed)"
        unit = vertical.axis_info[0].unit_name if vertical.axis_info else "metre"
        return Placement(horizontal, vertical.to_wkt(), height_factor=factor, datum="ellipsoid",
                         warnings=[
            f"heights are in {vertical.name!r}, which pyproj cannot transform to the ellipsoid "
            f"here{grid}: they are taken as above the WGS84 ellipsoid"
            + (f" ({unit}, converted to metres)" if factor != 1.0 else "")
            + ", so the terrain may sit some tens of metres off"])
    return Placement(horizontal, vertical.to_wkt(), height_factor=factor, datum="vertical")


def _probe_point(frame):
    rows, cols = frame.shape
    x, y = frame.xy(np.array([rows // 2]), np.array([cols // 2]))
    return float(x[0]), float(y[0])
