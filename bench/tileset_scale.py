#!/usr/bin/env python3
"""``make bench-tileset``: the cost of ``heightmesh tiles --tileset`` against ``heightmesh
tiles`` alone on the bench-scale raster, and the pyramid's triangles and bytes per level.

The raster is ``bench/scale.py``'s fBm (``bench/fbm.py``, heights 0–1000), here given
2 m pixels in UTM zone 33N (8.2 km wide at 4097²), so the tileset is placed on the Earth
through pyproj as a user's DEM would be. Each case is one whole command, measured by
``bench/scale.py``'s ``run`` (wall and CPU seconds of every process, client and worker
peak memory, the 1-minute load before and after). Results: ``bench/tileset_results.json``
and ``bench/tileset_results.md``.

    python bench/tileset_scale.py [--size 4097] [--bounds 5 1] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import fbm  # noqa: E402
from scale import HM, ONE, run  # noqa: E402


def utm_fbm(size: int, out: Path) -> Path:
    """fBm as a tiled float32 GeoTIFF, 2 m pixels in EPSG:32633, written once."""
    import numpy as np
    import rasterio
    from affine import Affine

    path = out / f"fbm{size}_utm.tif"
    if not path.exists():
        z = fbm.fbm(size, fbm.SEEDS.get(size, size)).astype(np.float32)
        tmp = path.with_suffix(".tmp.tif")
        with rasterio.open(tmp, "w", driver="GTiff", width=size, height=size, count=1,
                           dtype="float32", tiled=True, blockxsize=256, blockysize=256,
                           crs="EPSG:32633",
                           transform=Affine(2.0, 0, 496000.0, 0, -2.0, 5210000.0)) as ds:
            ds.write(z, 1)
        del z
        os.replace(tmp, path)
    return path


def case(raster, bound, tile, workers, out, tileset: bool) -> dict:
    tag = "tileset" if tileset else "tiles"
    d = out / f"{tag}_{Path(raster).stem}_{bound:g}m_{tile}_{workers}w"
    cmd = HM + ["tiles", str(raster), "--max-error", str(bound), "--tile-size", str(tile),
                "--workers", str(workers), "--out-dir", str(d), "-q"]
    if tileset:
        cmd.append("--tileset")
    rec = run(f"{tag} {Path(raster).stem} {bound:g} m, tile {tile}, {workers} worker(s)", cmd, ONE)
    rec.update(kind=tag, bound=bound, tile=tile, workers=workers)
    if rec["code"] == 0:
        man = json.loads((d / "manifest.json").read_text())
        rec.update(triangles=man["triangles"], max_error=man["max_error"],
                   tiles=len(man["tiles"]),
                   tile_bytes=sum((d / e["file"]).stat().st_size for e in man["tiles"]
                                  if e["file"]))
        if tileset:
            rec["levels"] = man["tileset"]["levels"]
            rec["tileset_json_bytes"] = (d / "tileset.json").stat().st_size
            rec["root_geometric_error"] = man["tileset"]["root_geometric_error"]
    return rec


def markdown(res) -> str:
    lines = ["# `tiles --tileset` against `tiles` alone (`bench/tileset_scale.py`)", "",
             f"Raster: {res['raster']} (fBm, 0–1000 m, 2 m pixels, UTM 33N). One run, "
             f"{res['seconds']} s; the machine has {res['cores']} cores and is shared, so the "
             "1-minute load is given beside every case.", "",
             "| case | wall s | CPU s | client MiB | worker MiB | load before → after |",
             "|---|---:|---:|---:|---:|---|"]
    for c in res["cases"]:
        lines.append(f"| {c['name']} | {c['wall_s']} | {c['cpu_s']} | {c['client_peak_mib']} | "
                     f"{c['worker_peak_mib']} | {c['load_before']} → {c['load_after']} |")
    lines += ["", "Ratios (tileset / tiles alone, same bound, same run):", ""]
    by = {(c["kind"], c["bound"]): c for c in res["cases"] if c["code"] == 0}
    for b in res["bounds"]:
        if ("tiles", b) in by and ("tileset", b) in by:
            t, s = by[("tiles", b)], by[("tileset", b)]
            lines.append(f"- {b:g} m: wall {s['wall_s'] / t['wall_s']:.2f}×, CPU "
                         f"{s['cpu_s'] / t['cpu_s']:.2f}×; the same leaves "
                         f"({t['triangles']:,} triangles in both: "
                         f"{'yes' if t['triangles'] == s['triangles'] else 'NO'})")
    for c in res["cases"]:
        if c.get("levels"):
            lines += ["", f"Per level, {c['bound']:g} m (tileset.json {c['tileset_json_bytes']:,} "
                          f"bytes; root geometricError {c['root_geometric_error']} m):", "",
                      "| level | tiles | bound m | surface triangles | skirt triangles | GLB bytes "
                      "| max measured error m |", "|---|---:|---:|---:|---:|---:|---:|"]
            for e in c["levels"]:
                lines.append(f"| {e['level']} | {e['tiles']} | {e['bound']:g} | "
                             f"{e['triangles']:,} | {e['skirt_triangles']:,} | {e['bytes']:,} | "
                             f"{e['max_error']} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=4097)
    ap.add_argument("--tile", type=int, default=1024)
    ap.add_argument("--bounds", type=float, nargs="*", default=[5.0, 1.0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "tileset"))
    ap.add_argument("--json", default=str(ROOT / "bench" / "tileset_results.json"))
    ap.add_argument("--md", default=str(ROOT / "bench" / "tileset_results.md"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    raster = utm_fbm(args.size, out)
    cases = []
    for b in args.bounds:
        cases.append(case(raster, b, args.tile, args.workers, out, tileset=False))
        cases.append(case(raster, b, args.tile, args.workers, out, tileset=True))
    res = {"raster": f"{args.size}², tile {args.tile}, {args.workers} workers",
           "cores": os.cpu_count(), "bounds": args.bounds, "cases": cases,
           "seconds": round(time.perf_counter() - t0, 1)}
    Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    Path(args.md).write_text(markdown(res))
    print(f"[tileset] wrote {args.json} and {args.md} in {res['seconds']} s")


if __name__ == "__main__":
    main()
