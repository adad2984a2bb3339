#!/usr/bin/env python3
"""The peer's whole command: read a height raster, run pydelatin (hmm), write a PLY.

    python bench/peer_cli.py IN --max-error E -o out.ply [--encoding terrain-rgb]

It does what ``heightmesh mesh IN --max-error E -o out.ply`` does for a raster without
georeferencing, with the same output format: binary little-endian PLY, ``double x y z``,
faces ``list uchar uint32``, x = col, y = rows - 1 - row, z = height, triangles
counter-clockwise seen from above. Inputs: PGM (P2/P5, parsed here with numpy), PNG
(Pillow; ``--encoding terrain-rgb`` decodes Mapbox Terrain-RGB) and TIFF (Pillow for
single-band float/int TIFFs, rasterio as a fallback). It prints one summary line on stderr.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def _read_pgm(path: str) -> np.ndarray:
    data = open(path, "rb").read()
    magic = data[:2]
    if magic not in (b"P2", b"P5"):
        raise SystemExit(f"{path}: not a PGM (P2/P5)")
    # header tokens: magic, width, height, maxval (comments start with '#')
    toks: list[bytes] = []
    i = 2
    n = len(data)
    while len(toks) < 3:
        while i < n and data[i] in b" \t\r\n\x0b\x0c":
            i += 1
        if data[i:i + 1] == b"#":
            while i < n and data[i] not in b"\r\n":
                i += 1
            continue
        j = i
        while j < n and data[j] not in b" \t\r\n\x0b\x0c#":
            j += 1
        toks.append(data[i:j])
        i = j
    w, h, maxval = (int(t) for t in toks)
    if magic == b"P5":
        i += 1  # exactly one whitespace byte before the raster
        dt = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        z = np.frombuffer(data, dtype=dt, count=w * h, offset=i)
    else:
        z = np.array(data[i:].split()[: w * h], dtype=np.int64)
    return z.reshape(h, w).astype(np.float32)


def _read_png(path: str, encoding: str | None) -> np.ndarray:
    from PIL import Image

    im = Image.open(path)
    if encoding == "terrain-rgb":
        rgb = np.asarray(im.convert("RGB"), dtype=np.float64)
        z = -10000.0 + (rgb[..., 0] * 65536.0 + rgb[..., 1] * 256.0 + rgb[..., 2]) * 0.1
        return z.astype(np.float32)
    return np.asarray(im, dtype=np.float32)


def _read_tif(path: str) -> np.ndarray:
    try:
        from PIL import Image

        with Image.open(path) as im:
            z = np.asarray(im, dtype=np.float32)
        if z.ndim == 2:
            return z
    except Exception:  # noqa: BLE001 - fall back to GDAL for anything Pillow cannot read
        pass
    import rasterio

    with rasterio.open(path) as src:
        return src.read(1).astype(np.float32)


def read(path: str, encoding: str | None = None) -> np.ndarray:
    ext = os.path.splitext(path)[1].lower()
    with open(path, "rb") as fh:
        head = fh.read(2)
    if ext in (".pgm", ".pnm") or head in (b"P2", b"P5"):
        return _read_pgm(path)
    if ext == ".png":
        return _read_png(path, encoding)
    return _read_tif(path)


def encode_ply(xyz: np.ndarray, faces: np.ndarray) -> bytes:
    head = (
        "ply\nformat binary_little_endian 1.0\ncomment generator bench/peer_cli.py (pydelatin)\n"
        f"element vertex {len(xyz)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar uint32 vertex_indices\nend_header\n"
    ).encode("ascii")
    rec = np.empty(len(faces), dtype=np.dtype([("n", "u1"), ("v", "<u4", (3,))]))
    rec["n"] = 3
    rec["v"] = faces
    return head + np.ascontiguousarray(xyz, dtype="<f8").tobytes() + rec.tobytes()


def write_atomic(path: str, data: bytes) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="pydelatin as a command: raster -> PLY")
    ap.add_argument("input")
    ap.add_argument("--max-error", type=float, required=True)
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--encoding", choices=["terrain-rgb"], default=None)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    z = read(a.input, a.encoding)
    t1 = time.perf_counter()
    from pydelatin import Delatin

    rows, cols = z.shape
    tin = Delatin(np.ascontiguousarray(z, dtype=np.float32), width=cols, height=rows,
                  max_error=a.max_error)
    v = np.asarray(tin.vertices, dtype=np.float64)  # (x = col, y = rows - 1 - row, z)
    f = np.asarray(tin.triangles, dtype=np.int64).reshape(-1, 3)
    t2 = time.perf_counter()
    # counter-clockwise seen from above in (x, y)
    x, y = v[:, 0], v[:, 1]
    a_, b_, c_ = f[:, 0], f[:, 1], f[:, 2]
    area = (x[b_] - x[a_]) * (y[c_] - y[a_]) - (y[b_] - y[a_]) * (x[c_] - x[a_])
    cw = area < 0
    f[cw] = f[cw][:, ::-1]
    write_atomic(a.output, encode_ply(v, f.astype(np.uint32)))
    t3 = time.perf_counter()
    print(f"{a.input}: {len(f):,} triangles, {len(v):,} vertices, max error "
          f"{float(tin.error):.6g} in {t3 - t0:.3f} s (read {t1 - t0:.3f}, mesh {t2 - t1:.3f}, "
          f"write {t3 - t2:.3f}) -> {a.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
