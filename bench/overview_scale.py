#!/usr/bin/env python3
"""What ``--report-png`` costs a tiled run: ``heightmesh tiles`` on fBm 4097² (the
bench-scale raster) at 5 m in tiles of 1024 on 2 workers, without and with the picture,
measured as ``bench/scale.py`` measures (wall and CPU seconds, the client's and each
worker's peak resident memory, the 1-minute load before and after).

    python bench/overview_scale.py [--size 4097] [--bound 5] [--tile 1024]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import scale  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=4097)
    ap.add_argument("--bound", type=float, default=5.0)
    ap.add_argument("--tile", type=int, default=1024)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "scale"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    raster = scale.tiled_fbm(args.size, out)
    base = scale.HM + ["tiles", str(raster), "--max-error", str(args.bound), "--tile-size",
                       str(args.tile), "--workers", str(args.workers), "-q"]
    recs = []
    for picture in (False, True):
        d = out / f"overview_{'png' if picture else 'plain'}"
        more = ["--report-png", str(out / "overview.png")] if picture else []
        recs.append(scale.run(f"tiles {args.size}², {args.bound:g} m, tile {args.tile}, "
                              f"{args.workers} workers{', --report-png' if picture else ''}",
                              base + ["--out-dir", str(d)] + more, scale.ONE))
    print(json.dumps(recs, indent=2))


if __name__ == "__main__":
    main()
