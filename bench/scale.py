#!/usr/bin/env python3
"""``make bench-scale``: tiled meshing of large fBm rasters on this machine.

For each case it runs one whole command (``heightmesh tiles``, ``heightmesh mesh
--tile-size``, untiled ``heightmesh mesh``, or the peer hmm through ``bench/peer_cli.py``)
as a child process and measures: wall seconds, CPU seconds of the command and every
process it started (``getrusage(RUSAGE_CHILDREN)``), the peak resident memory of the
client (the command's own process) and of each worker (its child processes, polled
every 0.1 s with psutil), the triangles and max error it reports, and the 1-minute load
before and after. Results go to ``bench/scale_results.json`` and ``bench/scale_results.md``.

The rasters are float32 GeoTIFFs without georeferencing written by ``bench/fbm.py``; the
meshing commands read them window by window (the client never reads one whole).

    python bench/scale.py [--sizes 4097 8193] [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
from rasterio.errors import NotGeoreferencedWarning  # noqa: F401 (rasterio is there)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import fbm  # noqa: E402

HM = [sys.executable, "-m", "heightmesh"]
PEER = [sys.executable, str(ROOT / "bench" / "peer_cli.py")]


def load() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


class Watch(threading.Thread):
    """Peak RSS of a process (the client) and of each of its descendants (the workers)."""

    def __init__(self, pid: int):
        super().__init__(daemon=True)
        self.pid = pid
        self.client = 0
        self.workers: dict[int, int] = {}
        self.done = False

    def run(self):
        try:
            root = psutil.Process(self.pid)
        except psutil.NoSuchProcess:
            return
        while not self.done:
            try:
                self.client = max(self.client, root.memory_info().rss)
                for c in root.children(recursive=True):
                    try:
                        rss = c.memory_info().rss
                    except psutil.Error:
                        continue
                    self.workers[c.pid] = max(self.workers.get(c.pid, 0), rss)
            except psutil.Error:
                pass
            time.sleep(0.1)


def run(name, cmd, env=None):
    """One whole command, measured."""
    l0 = load()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, **(env or {})})
    w = Watch(p.pid)
    w.start()
    out, err = p.communicate()
    wall = time.perf_counter() - t0
    w.done = True
    w.join()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    big = sorted(w.workers.values(), reverse=True)
    # the worker processes are the big children (a resource tracker is a few MB)
    workers = [b for b in big if b > 150 * 2 ** 20]
    rec = {"name": name, "cmd": " ".join(str(c) for c in cmd), "code": p.returncode,
           "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
           "client_peak_mib": round(w.client / 2 ** 20, 1),
           "worker_peak_mib": round(max(workers) / 2 ** 20, 1) if workers else None,
           "workers_seen": len(workers), "load_before": l0, "load_after": load(),
           "stderr_tail": err.strip().splitlines()[-3:]}
    print(f"[scale] {name}: {rec['wall_s']} s wall, {rec['cpu_s']} s CPU, client "
          f"{rec['client_peak_mib']} MiB, worker {rec['worker_peak_mib']} MiB, load "
          f"{l0} -> {rec['load_after']}, exit {p.returncode}", flush=True)
    if p.returncode != 0:
        print(err, file=sys.stderr)
    return rec


def tiled_fbm(size: int, out: Path) -> Path:
    """The fBm of ``bench/fbm.py`` as a tiled GeoTIFF (256² blocks, as DEMs this size come:
    a window read touches only its blocks), written once."""
    import numpy as np
    import rasterio

    path = out / f"fbm{size}_tiled.tif"
    if not path.exists():
        z = fbm.fbm(size, fbm.SEEDS.get(size, size)).astype(np.float32)
        tmp = path.with_suffix(".tmp.tif")
        with rasterio.open(tmp, "w", driver="GTiff", width=size, height=size, count=1,
                           dtype="float32", tiled=True, blockxsize=256, blockysize=256) as ds:
            ds.write(z, 1)
        del z
        os.replace(tmp, path)
    return path


def tiles_case(raster, bound, size, workers, out, env=None):
    d = out / f"t_{Path(raster).stem}_{bound:g}m_{size}_{workers}w"
    rec = run(f"tiles {Path(raster).stem} {bound:g} m, tile {size}, {workers} worker(s)",
              HM + ["tiles", str(raster), "--max-error", str(bound), "--tile-size", str(size),
                    "--workers", str(workers), "--out-dir", str(d), "-q"], env)
    if rec["code"] == 0:
        man = json.loads((d / "manifest.json").read_text())
        rec.update(triangles=man["triangles"], max_error=man["max_error"],
                   tiles=len(man["tiles"]),
                   tile_seconds_median=sorted(e["seconds"] for e in man["tiles"])[
                       len(man["tiles"]) // 2],
                   bytes_written=sum(f.stat().st_size for f in d.rglob("*.glb")))
    return rec


def mesh_case(raster, bound, out, size=None, workers=None, env=None):
    tag = f"tile {size}, {workers} worker(s)" if size else "untiled"
    o = out / f"m_{Path(raster).stem}_{bound:g}m_{size or 'whole'}.glb"
    rep = o.with_suffix(".json")
    cmd = HM + ["mesh", str(raster), "--max-error", str(bound), "-o", str(o), "--report",
                str(rep), "-q"]
    if size:
        cmd += ["--tile-size", str(size), "--workers", str(workers)]
    rec = run(f"mesh {Path(raster).stem} {bound:g} m, {tag}", cmd, env)
    if rec["code"] == 0:
        r = json.loads(rep.read_text())
        rec.update(triangles=r["triangles"], max_error=r["max_error"])
    return rec


def hmm_case(raster, bound, out):
    o = out / f"hmm_{Path(raster).stem}_{bound:g}m.ply"
    rec = run(f"hmm {Path(raster).stem} {bound:g} m", PEER + [str(raster), "--max-error",
                                                              str(bound), "-o", str(o)])
    if rec["code"] == 0:
        with open(o, "rb") as fh:
            head = fh.read(4096).decode("ascii", "replace")
        for line in head.splitlines():
            if line.startswith("element face"):
                rec["triangles"] = int(line.split()[2])
    return rec


ONE = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[4097, 8193])
    ap.add_argument("--quick", action="store_true", help="a 513² smoke run (tiles of 128)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "scale"))
    ap.add_argument("--json", default=str(ROOT / "bench" / "scale_results.json"))
    ap.add_argument("--md", default=str(ROOT / "bench" / "scale_results.md"))
    ap.add_argument("--from-json", action="store_true",
                    help="only rewrite the markdown from the JSON of an earlier run")
    args = ap.parse_args(argv)
    if args.from_json:
        res = json.loads(Path(args.json).read_text())
        res["targets"] = targets(res["cases"])
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
        Path(args.md).write_text(markdown(res))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    cases = []
    if args.quick:
        r = tiled_fbm(513, out)
        cases += [tiles_case(r, 5.0, 128, 1, out, ONE), tiles_case(r, 5.0, 128, 2, out, ONE),
                  mesh_case(r, 5.0, out), mesh_case(r, 5.0, out, 128, 2, ONE)]
        small, large = r, None
        tile = 128
    else:
        small = tiled_fbm(min(args.sizes), out)
        large = tiled_fbm(max(args.sizes), out) if max(args.sizes) > min(args.sizes) else None
        tile = 1024
        for bound in (5.0, 1.0):
            cases.append(tiles_case(small, bound, tile, 1, out, ONE))
            cases.append(tiles_case(small, bound, tile, 2, out, ONE))
            cases.append(mesh_case(small, bound, out))
            cases.append(hmm_case(small, bound, out))
        cases.append(mesh_case(small, 5.0, out, tile, 2, ONE))
        # per-worker memory is set by the tile: the same tile on a raster four times larger
        cases.append(tiles_case(small, 5.0, 2048, 2, out, ONE))
        if large is not None:
            cases.append(tiles_case(large, 5.0, 2048, 2, out, ONE))
    res = {"machine": {"cores": os.cpu_count(), "memory_gib": round(
        psutil.virtual_memory().total / 2 ** 30, 1)},
        "seconds": round(time.perf_counter() - t_start, 1), "cases": cases,
        "rasters": [str(p) for p in (small, large) if p is not None]}
    res["targets"] = targets(cases)
    Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    Path(args.md).write_text(markdown(res))
    print(f"[scale] wrote {args.json} and {args.md} in {res['seconds']} s")


def targets(cases) -> list[dict]:
    """The issue's targets, each met, missed (by how much) or not judged."""
    out = []

    def find(*words):
        return [c for c in cases if all(w in c["name"] for w in words) and c["code"] == 0]

    t2048 = find("tiles", "tile 2048")
    if t2048:
        peak = max(c["worker_peak_mib"] for c in t2048)
        out.append({"target": "per-worker peak at tile 2048 <= 1.5 GB",
                    "value": f"{peak / 1024:.2f} GiB ("
                             + ", ".join(f"{c['name'].split()[1]}: {c['worker_peak_mib']:.0f} MiB"
                                         for c in t2048) + ")",
                    "verdict": "met" if peak * 2 ** 20 <= 1.5e9 else "missed"})
    tl = find("tiles")
    if tl:
        peak = max(c["client_peak_mib"] for c in tl)
        out.append({"target": "client <= 500 MB for tiles", "value": f"{peak:.0f} MiB",
                    "verdict": "met" if peak * 2 ** 20 <= 500e6 else "missed"})
    for bound in ("5 m", "1 m"):
        one = find("tiles", bound, "tile 1024", "1 worker")
        two = find("tiles", bound, "tile 1024", "2 worker")
        if one and two:
            a, b = one[0], two[0]
            quiet = max(a["load_before"], a["load_after"], b["load_before"], b["load_after"])
            ratio = a["wall_s"] / b["wall_s"]
            out.append({"target": f"2 workers >= 1.7x faster than 1 ({bound})",
                        "value": f"{ratio:.2f}x wall; CPU {a['cpu_s']:.0f} s (1 worker) vs "
                                 f"{b['cpu_s']:.0f} s (2); load up to {quiet}",
                        "verdict": ("not judged (load >= 0.3)" if quiet >= 0.3 else
                                    "met" if ratio >= 1.7 else f"missed by {1.7 - ratio:.2f}x")})
        un = find("mesh", bound, "untiled")
        if one and un and "triangles" in un[0]:
            r = one[0]["triangles"] / un[0]["triangles"]
            out.append({"target": f"tiled triangles <= 1.03x untiled at tile 1024 ({bound})",
                        "value": f"{one[0]['triangles']:,} / {un[0]['triangles']:,} = {r:.4f}",
                        "verdict": "met" if r <= 1.03 else f"missed by {r - 1.03:.4f}"})
    return out


def markdown(res) -> str:
    lines = ["# Tiled meshing at scale (`make bench-scale`)", "",
             f"{res['machine']['cores']} cores, {res['machine']['memory_gib']} GiB; the whole "
             f"bench took {res['seconds']} s. Every row is one whole command; CPU seconds "
             "count every process it started; load is the 1-minute load before → after.", "",
             "| case | exit | wall s | CPU s | client MiB | worker MiB | triangles | max error "
             "| load |", "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    def num(v, f="{:,}"):
        return "-" if v is None else f.format(v)

    for c in res["cases"]:
        lines.append(f"| {c['name']} | {c['code']} | {c['wall_s']} | {c['cpu_s']} | "
                     f"{c['client_peak_mib']} | {num(c['worker_peak_mib'], '{}')} | "
                     f"{num(c.get('triangles'))} | {num(c.get('max_error'), '{:.6g}')} | "
                     f"{c['load_before']} → {c['load_after']} |")
    lines += ["", "| target | measured | verdict |", "|---|---|---|"]
    for t in res.get("targets", []):
        lines.append(f"| {t['target']} | {t['value']} | {t['verdict']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
