"""Per-level cost of a 3D Tiles pyramid, built in one process (docs/tileset.md, "Cost").

    .venv/bin/python docs/tileset_bench.py [--size 2049] [--tile 512] [--max-error 1]

An fBm raster from bench/fbm.py (heights 0-1000, georeferenced in UTM 33N at 1 m pixels)
goes through heightmesh.tileset.build_pyramid; the table gives, per level, the tiles,
surface and skirt triangles, GLB bytes, the measured errors and the seconds the tiles took
(meshing, measuring and encoding; the leaves are what `heightmesh tiles` makes alone).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "bench"))


def main():
    from affine import Affine
    from fbm import fbm

    from heightmesh.heightfield import HeightField
    from heightmesh.tileset import build_pyramid

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=2049)
    ap.add_argument("--tile", type=int, default=512)
    ap.add_argument("--max-error", type=float, default=1.0)
    args = ap.parse_args()
    z = fbm(args.size, seed=args.size)
    f = HeightField.from_array(z, transform=Affine(1.0, 0, 500000.0, 0, -1.0, 5200000.0),
                               crs="EPSG:32633")
    load0 = open("/proc/loadavg").read().split()[0]
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        ts, recs, _ = build_pyramid(f, out, max_error=args.max_error, tile_size=args.tile)
        wall = time.perf_counter() - t
    load1 = open("/proc/loadavg").read().split()[0]
    print(f"fBm {args.size}², tile {args.tile}, --max-error {args.max_error:g}: "
          f"{wall:.1f} s wall in one process (load {load0} before, {load1} after)\n")
    print("| level | tiles | bound | triangles | skirt triangles | GLB bytes | measured error "
          "(min-max) | declared at the level's top | seconds |")
    print("|---|---|---|---|---|---|---|---|---|")
    levels = sorted({r["key"][0] for r in recs})
    for k in levels:
        rs = [r for r in recs if r["key"][0] == k]
        errs = [r["error"] for r in rs]
        print(f"| {k} | {len(rs)} | {rs[0]['bound']:g} | {sum(r['triangles'] for r in rs):,} | "
              f"{sum(r['skirt_triangles'] for r in rs):,} | {sum(r['bytes'] for r in rs):,} | "
              f"{min(errs):.2f}-{max(errs):.2f} | "
              f"{max(errs):.2f} | {sum(r['seconds'] for r in rs):.1f} |")


if __name__ == "__main__":
    main()
