"""The tileset in a real viewer: three.js + 3d-tiles-renderer (npm) in headless Chromium
(Debian's package, driven by playwright-core), served from a local HTTP server. The
tileset is made by the real command, ``heightmesh tiles site.tif --max-error 1
--tile-size 128 --tileset`` on a local Dask cluster of two workers.

Seen near and far: more tiles are loaded near than far, the terrain is where the raster
says (rays cast down at raster samples hit the surface within the tiles' geometric
errors; the expected points come from pyproj, not from heightmesh's placement), and
no background shows through the terrain but where the raster has nodata (the scene's
background is magenta: a magenta pixel with terrain above, below, left and right of it is
a hole, and the only hole is the raster's lake, seen where its shore projects).

``HEIGHTMESH_SHOTS_DIR=DIR`` keeps the screenshots (docs/tileset_near.png and
docs/tileset_far.png come from here).
"""
from __future__ import annotations

import functools
import http.server
import json
import os
import shutil
import subprocess
import threading
import urllib.parse
from pathlib import Path

import numpy as np
import pytest
from pyproj import CRS, Transformer

import tileset_site as S
from heightmesh.earth import column_major, from_column_major

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = os.environ.get("HEIGHTMESH_CHROMIUM", "/usr/bin/chromium")
WIDTH, HEIGHT = 800, 600


def _missing():
    if shutil.which("node") is None:
        return "node is not installed"
    for pkg in ("playwright-core", "three", "3d-tiles-renderer"):
        if not (ROOT / "node_modules" / pkg).is_dir():
            return f"node_modules/{pkg} missing (run make node)"
    if not os.path.exists(CHROMIUM):
        return f"{CHROMIUM} missing (apt-get install chromium; .ci/run installs it)"
    return None


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    reason = _missing()
    if reason:
        pytest.skip(reason)
    work = tmp_path_factory.mktemp("cli")
    f = S.write_site(work / "site.tif")
    site = work / "site"
    ts, _, _ = S.build_cli(site, work / "site.tif")
    root = tmp_path_factory.mktemp("www")
    (root / "node_modules").symlink_to(ROOT / "node_modules")
    (root / "viewer").symlink_to(ROOT / "tests" / "viewer")
    (root / "site").symlink_to(site)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                             functools.partial(Quiet, directory=str(root)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", ts, f
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


def _scene_points(ts, f, rows, cols):
    """Raster samples in the scene frame (the root tile's east-north-up frame), by pyproj."""
    world = from_column_major(ts["root"]["transform"])
    e, n = f.transform @ (np.asarray(cols) + 0.5, np.asarray(rows) + 0.5)
    to_ecef = Transformer.from_crs(CRS(S.UTM33N).to_3d(), "EPSG:4978", always_xy=True)
    x, y, z = to_ecef.transform(e, n, f.z[rows, cols])
    return (np.column_stack([x, y, z]) - world[:3, 3]) @ world[:3, :3]


def _lake_shore(ts, f):
    """Samples just outside the lake's rim (tileset_site.terrain), in the scene frame."""
    size = f.shape[0]
    a = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    rad = 0.035 * (size - 1) + 1.5
    rows = np.rint(0.25 * (size - 1) + rad * np.sin(a)).astype(int)
    cols = np.rint(0.62 * (size - 1) + rad * np.cos(a)).astype(int)
    assert np.all(f.valid[rows, cols])
    return _scene_points(ts, f, rows, cols)


def _shoot(base, ts, f, name, eye, target, probes, tmp_path):
    world = from_column_major(ts["root"]["transform"])
    cfg = {"tileset": "/site/tileset.json", "group": column_major(np.linalg.inv(world)),
           "eye": list(map(float, eye)), "target": list(map(float, target)),
           "width": WIDTH, "height": HEIGHT, "fov": 50, "errorTarget": 4,
           "probes": probes.tolist(), "marks": _lake_shore(ts, f).tolist()}
    url = f"{base}/viewer/index.html?cfg=" + urllib.parse.quote(json.dumps(cfg))
    png = tmp_path / f"tileset_{name}.png"
    proc = subprocess.run(["node", str(ROOT / "tests" / "viewer_shot.js"), url, str(png),
                           str(WIDTH), str(HEIGHT)], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "HEIGHTMESH_CHROMIUM": CHROMIUM})
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    keep = os.environ.get("HEIGHTMESH_SHOTS_DIR")
    if keep:
        shutil.copy(png, Path(keep) / png.name)
    return result, png


def _holes(png):
    """(mask of magenta pixels enclosed by terrain in their row and column, terrain share)."""
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB")).astype(int)
    bg = (im[:, :, 0] > 200) & (im[:, :, 1] < 60) & (im[:, :, 2] > 200)
    t = ~bg

    def seen(m, axis):
        return np.maximum.accumulate(m, axis=axis)

    enclosed = (bg & seen(t, 0) & np.flip(seen(np.flip(t, 0), 0), 0)
                & seen(t, 1) & np.flip(seen(np.flip(t, 1), 1), 1))
    return enclosed, float(t.mean())


def _errors_by_key(ts):
    return {tuple(t["extras"][k] for k in ("level", "ty", "tx")): t["geometricError"]
            for t, _, _ in S.walk(ts["root"])}


def _check(result, ts, png, lake_open):
    assert not result["timedOut"] and result["loadProgress"] == 1
    assert result["errors"] == [] and not [m for m in result["logs"] if "pageerror" in m]
    assert result["meshNames"] == ["skirt", "surface"]  # the viewer sees both meshes by name
    g = _errors_by_key(ts)
    worst = max(g[tuple(k)] for k in result["visible"])
    for p in result["probes"]:
        assert p["z"] is not None and p["mesh"] == "surface"
        assert abs(p["z"] - p["expected"]) <= worst + 0.01, (p, worst)
    from matplotlib.path import Path as Polygon

    holes, share = _holes(png)
    marks = np.asarray(result["marks"])
    shore = Polygon(marks)
    ys, xs = np.nonzero(holes)
    px = np.column_stack([xs, ys]).astype(float)
    near_shore = np.hypot(*(px[:, None, :] - marks[None, :, :]).transpose(2, 0, 1)).min(axis=1) <= 6
    in_lake = shore.contains_points(px) | near_shore  # 6 px of slack around the shore
    assert np.all(in_lake), (f"{np.count_nonzero(~in_lake)} background pixels outside the lake",
                             px[~in_lake][:10].tolist(), marks[:4].tolist())
    yy, xx = np.mgrid[0:holes.shape[0], 0:holes.shape[1]]
    inside = Polygon(np.asarray(result["marks"])).contains_points(
        np.column_stack([xx.ravel(), yy.ravel()])).reshape(holes.shape)
    if lake_open:  # seen from above: the lake is a hole where the raster has it
        assert inside.sum() > 50 and holes[inside].mean() > 0.5
    return share


def test_near_and_far_views(served, tmp_path):
    base, ts, f = served
    rng = np.random.default_rng(5)
    # probes inside leaves near the camera (south-west) and across the raster, off tile borders
    rows = np.concatenate([rng.integers(300, 500, 6), rng.integers(10, 500, 6)])
    cols = np.concatenate([rng.integers(10, 250, 6), rng.integers(10, 500, 6)])
    keep = (rows % 128 > 3) & (rows % 128 < 125) & (cols % 128 > 3) & (cols % 128 < 125)
    keep &= np.isfinite(f.z[rows, cols])
    probes = _scene_points(ts, f, rows[keep], cols[keep])

    far, far_png = _shoot(base, ts, f, "far", [600.0, -7000.0, 9000.0], [0.0, 0.0, -300.0],
                          probes, tmp_path)
    eye = _scene_points(ts, f, np.array([470]), np.array([60]))[0] + [0.0, 0.0, 450.0]
    look = _scene_points(ts, f, np.array([250]), np.array([260]))[0]
    near, near_png = _shoot(base, ts, f, "near", eye, look, probes[:6], tmp_path)

    far_share = _check(far, ts, far_png, lake_open=True)
    near_share = _check(near, ts, near_png, lake_open=False)
    assert len(near["visible"]) > len(far["visible"])
    assert min(k[0] for k in near["visible"]) == 0  # leaves near the camera
    assert max(k[0] for k in near["visible"]) > 0  # coarser tiles further off
    assert far["visible"] == [[2, 0, 0]]  # from afar, the root alone
    assert far_share > 0.15 and near_share > 0.5
