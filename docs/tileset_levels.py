"""What a coarse 3D Tiles level costs, meshed three ways (docs/tileset.md, "Coarse levels").

    .venv/bin/python docs/tileset_levels.py [--shared ../shared]

For coarse tiles (level k covers 2^k x 2^k leaves) of a few terrains it prints a markdown
table:

- decimated (the pyramid's way): heightmesh on every 2^k-th sample at E x 2^k, its error
  measured at every full-resolution sample;
- full resolution at the same measured error: heightmesh on the whole region at that
  error (what the triangles would be if memory allowed meshing the region whole);
- the paper's levels: the refined level meshes Γ̂_m of the full-resolution region meshed
  at E x 2^k (``keep_levels``), each measured at every sample.

Nothing here is timed in a test; the seconds are wall-clock on the machine that ran it.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE.parent / "bench"))

from heightmesh.evaluation import sample_errors  # noqa: E402
from heightmesh.heightfield import HeightField  # noqa: E402
from heightmesh.lod import ArrayReader, level_bound, measure_errors, mesh_tile, pyramid  # noqa: E402
from heightmesh.pipeline import mesh  # noqa: E402


def terrains(shared):
    import tileset_site
    from fbm import fbm

    yield "tileset_site 513² (massifs, 16 m)", tileset_site.terrain(513, lake=False)
    yield "fBm 513², H 0.8, 0-300", fbm(513, seed=5, lo=0.0, hi=300.0)
    crater = Path(shared) / "data" / "crater.pgm"
    if crater.exists():
        from heightmesh.readers import read

        z = read(str(crater)).z
        n = 1 + 256 * ((min(z.shape) - 1) // 256)
        yield f"crater.pgm, {n}² corner", z[:n, :n]


def row(name, z, k, e):
    rd = ArrayReader(z)
    spec = pyramid(z.shape, (z.shape[0] - 1) // 2 ** k)[k][0]
    r0, c0, rows, cols = spec.window
    bound = level_bound(e, k)
    t = time.perf_counter()
    gm, h = mesh_tile(rd, spec, bound)
    t_dec = time.perf_counter() - t
    measured = measure_errors(gm, h, rd, spec.window).max_error
    region = HeightField.from_array(z[r0:r0 + rows, c0:c0 + cols])
    t = time.perf_counter()
    full = mesh(region, max_error=measured)
    t_full = time.perf_counter() - t
    levels = mesh(region, max_error=bound, keep_levels=True)
    paper = []
    for level, stage, lm in levels.level_meshes:
        if stage == "refine":
            paper.append((level, lm.n_triangles, sample_errors(lm, region).summary()["max_error"]))
    print(f"| {name} | {k} | {rows}² step {spec.step[0]} | {bound:g} | {gm.n_triangles:,} | "
          f"{measured:.2f} | {t_dec:.1f} | {full.mesh.n_triangles:,} | {t_full:.1f} | "
          + "; ".join(f"Γ̂{lv}: {n:,} tri, {err:.1f}" for lv, n, err in paper) + " |")
    sys.stdout.flush()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default=os.path.join(HERE.parent, "..", "shared"))
    ap.add_argument("--max-error", type=float, default=1.0)
    args = ap.parse_args()
    print("| terrain | k | region | bound E·2^k | decimated: triangles | measured error | s | "
          "full resolution at that error: triangles | s | paper's levels Γ̂_m of the full "
          "region at E·2^k: triangles, measured error |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, z in terrains(args.shared):
        for k in (1, 2):
            row(name, np.asarray(z, dtype=np.float64), k, args.max_error)
    print(f"\nload: {open('/proc/loadavg').read().split()[0]}")


if __name__ == "__main__":
    main()
