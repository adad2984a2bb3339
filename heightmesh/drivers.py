"""The raster formats heightmesh opens, and nothing else.

GDAL knows formats that are descriptions of other data: a WMS or WMTS service
(opening one makes HTTP requests and fills a cache in the user's home), a VRT,
a tile index, a KML super-overlay, a STAC catalogue. Any of them can hide under
a ``.tif`` name. So the format is told from the file's first bytes (and, for
SRTM HGT, its name, as GDAL itself does) against the short list below, and the
file is opened with ``rasterio.open(path, driver=NAME)``: GDAL then tries that
one driver only, and refuses a file it does not fit. A file of any other kind is
refused before GDAL sees it, with a line saying what it looks like.

Adding a driver: a row in :data:`ALLOWED`, a test with a real file, a line in
the README ("Inputs").
"""
from __future__ import annotations

import os
import re

__all__ = ["ALLOWED", "ALLOWED_TEXT", "choose_driver", "describe_format"]

#: GDAL driver → what users call it. PGM has its own reader (heightmesh.readers).
ALLOWED = {
    "GTiff": "GeoTIFF (COG included)",
    "PNG": "PNG",
    "WEBP": "WebP",
    "SRTMHGT": "SRTM HGT (.hgt)",
    "AAIGrid": "Arc/Info ASCII grid (.asc)",
}
ALLOWED_TEXT = ", ".join(list(ALLOWED.values()) + ["PGM"])

_TIFF = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")  # classic and BigTIFF
_PNG = b"\x89PNG\r\n\x1a\n"
# the words an Arc/Info ASCII grid header starts with (GDAL's AAIGrid driver reads these)
_AAIGRID_KEYS = (b"ncols", b"nrows", b"xllcorner", b"yllcorner", b"xllcenter", b"yllcenter",
                 b"cellsize", b"dx", b"dy", b"nodata_value")

# GDAL's descriptions of other data, by the root element of their XML
_XML_KINDS = {
    "gdal_wms": "a GDAL WMS/TMS service description (opening it makes HTTP requests)",
    "gdal_wmts": "a GDAL WMTS service description (opening it makes HTTP requests)",
    "wms_capabilities": "a WMS capabilities document (a web service)",
    "wmt_ms_capabilities": "a WMS capabilities document (a web service)",
    "capabilities": "a WMTS capabilities document (a web service)",
    "tilemap": "a TMS tile map description (a web service)",
    "wcs_gdal": "a GDAL WCS service description (a web service)",
    "vrtdataset": "a GDAL VRT (it reads the files or URLs it names)",
    "gdaltileindexdataset": "a GDAL tile index (it reads the files it names)",
    "kml": "a KML document (a super-overlay reads the images it names)",
    "ecrgtocfile": "an ECRG table of contents (it reads the files it names)",
}
# binary containers GDAL (or others) read, by their first bytes
_MAGIC = [
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"\x00\x00\x00\x0cjP  \r\n\x87\n", "a JPEG 2000 image"),
    (b"\xffO\xffQ", "a JPEG 2000 codestream"),
    (b"GIF87a", "a GIF image"), (b"GIF89a", "a GIF image"),
    (b"BM", "a BMP image"),
    (b"CDF\x01", "a netCDF file"), (b"CDF\x02", "a netCDF file"),
    (b"\x89HDF\r\n\x1a\n", "an HDF5 (or netCDF-4) file"),
    (b"\x0e\x03\x13\x01", "an HDF4 file"),
    (b"SQLite format 3\x00", "an SQLite database (GeoPackage, MBTiles, ...)"),
    (b"PK\x03\x04", "a ZIP archive"),
    (b"\x1f\x8b", "a gzip archive"),
    (b"%PDF", "a PDF document"),
    (b"NITF", "a NITF image"),
    (b"EHFA_HEADER_TAG", "an ERDAS Imagine (.img) file"),
    (b"GRIB", "a GRIB file"),
]


def _head(path, n: int = 4096) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def _text_start(head: bytes) -> bytes:
    s = head
    for bom in (b"\xef\xbb\xbf",):
        if s.startswith(bom):
            s = s[len(bom):]
    return s.lstrip(b" \t\r\n\x0b\x0c")


def _xml_root(text: bytes) -> str | None:
    """The root element's name of an XML document (after the prolog), or None."""
    s = text
    while True:
        s = s.lstrip(b" \t\r\n")
        for opening, closing in ((b"<?", b"?>"), (b"<!--", b"-->"), (b"<!", b">")):
            if s.startswith(opening):
                end = s.find(closing)
                if end < 0:
                    return None
                s = s[end + len(closing):]
                break
        else:
            break
    m = re.match(rb"<([A-Za-z_][\w.:-]*)", s)
    if not m:
        return None
    return m.group(1).decode("ascii", "replace").split(":")[-1]


def describe_format(head: bytes) -> str:
    """What a file that is none of :data:`ALLOWED` looks like, for the message."""
    if not head:
        return "an empty file"
    for magic, what in _MAGIC:
        if head.startswith(magic):
            return what
    text = _text_start(head)
    if text.startswith(b"<"):
        root = _xml_root(text)
        if root is None:
            return "an XML or HTML document"
        kind = _XML_KINDS.get(root.lower())
        return kind or f"an XML document (root element <{root}>)"
    if text.startswith((b"{", b"[")):
        if b'"stac_version"' in head or b"STAC" in head:
            return "a STAC document (JSON: it names other files or URLs)"
        return "a JSON document"
    lowered = text[:16].lower()
    for prefix in (b"wms:", b"wmts:", b"wcs:", b"derived:", b"vrt://", b"http:", b"https:",
                   b"ftp:", b"/vsi"):
        if lowered.startswith(prefix):
            return "a GDAL connection string (it names a service or other files)"
    if all(32 <= b < 127 or b in b"\t\r\n" for b in head[:512]):
        first = text.split(b"\n", 1)[0][:40].decode("ascii", "replace").strip()
        return f"a text file starting {first!r}"
    return f"an unrecognised format (first bytes {head[:8].hex(' ')})"


def choose_driver(path, head: bytes | None = None) -> str | None:
    """The one allowed GDAL driver for this file, or None (a format not allowed)."""
    if head is None:
        head = _head(path)
    if head.startswith(_TIFF):
        return "GTiff"
    if head.startswith(_PNG):
        return "PNG"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "WEBP"
    name = os.path.basename(os.fsdecode(path)).lower()
    if name.endswith(".hgt") and not head.lstrip().startswith((b"<", b"{")):
        return "SRTMHGT"  # GDAL knows it by its name (N35E138.hgt) and size
    text = _text_start(head).lower()
    if any(text.startswith(k) and text[len(k):len(k) + 1] in (b" ", b"\t")
           for k in _AAIGRID_KEYS):
        return "AAIGrid"
    return None
