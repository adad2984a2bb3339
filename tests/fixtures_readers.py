"""Helpers and fixtures for the reader tests (imported by test_readers.py / test_region.py)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

try:  # the package may not be installed in the venv yet: fall back to the repo checkout
    import heightmesh  # noqa: F401
except ImportError:  # pragma: no cover
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DATA_DIR = Path(__file__).resolve().parents[2] / "shared" / "data"

WS = [b" ", b"\t", b"\n", b"\x0b", b"\x0c", b"\r"]


def pgm_bytes(arr, maxval, fmt="P5", seps=None, raster_sep=b"\n"):
    """Encode ``arr`` (rows, cols) as a PGM. ``seps``: three header separators (after magic,
    width, height); ``raster_sep``: the single delimiter after maxval (P5) / any (P2)."""
    arr = np.asarray(arr)
    rows, cols = arr.shape
    seps = seps or [b" ", b" ", b" "]
    head = (fmt.encode() + seps[0] + str(cols).encode() + seps[1] + str(rows).encode()
            + seps[2] + str(maxval).encode() + raster_sep)
    if fmt == "P5":
        body = arr.astype(np.uint8 if maxval < 256 else ">u2").tobytes()
    else:
        body = b"\n".join(b" ".join(str(int(v)).encode() for v in row) for row in arr) + b"\n"
    return head + body


def write_tif(path, arr, *, crs=None, transform=None, nodata=None, tiled=False, count=None,
              **kw):
    import rasterio

    arr = np.asarray(arr)
    if arr.ndim == 2:
        arr = arr[None]
    profile = dict(driver="GTiff", height=arr.shape[1], width=arr.shape[2],
                   count=count or arr.shape[0], dtype=arr.dtype.name)
    if crs is not None:
        profile["crs"] = crs
    if transform is not None:
        profile["transform"] = transform
    if nodata is not None:
        profile["nodata"] = nodata
    if tiled:
        profile.update(tiled=True, blockxsize=16, blockysize=16)
    profile.update(kw)
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(arr)
    return path


@pytest.fixture
def utm_transform():
    from affine import Affine

    return Affine(30.0, 0.0, 500000.0, 0.0, -30.0, 5000000.0)
