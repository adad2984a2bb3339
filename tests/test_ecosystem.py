"""What users' other tools read: the PLY CRS comment (QGIS/MDAL), slippy-map tiles
(``--tile Z/X/Y``), and what ``info`` and the report say about an encoded PNG."""
from __future__ import annotations

import json
import os
import subprocess
import textwrap

import numpy as np
import pytest
from affine import Affine

from heightmesh.measure import declared_crs
from helpers import assert_written_mesh_ok, run_cli, write_tif

FUJI_TILE = "12/3626/1617"  # the z12 tile holding Mount Fuji's summit (138.73°E, 35.36°N)
HALF = 20037508.342789244  # π · 6378137: half the Web Mercator world


def terrain_rgb_png(path, rows=64, cols=64, encoding="terrain-rgb"):
    from PIL import Image

    y, x = np.mgrid[0:rows, 0:cols]
    h = 2500 + 800 * np.exp(-((x - cols / 2) ** 2 + (y - rows / 2) ** 2) / (0.1 * rows * cols))
    h = np.round(h * 10) / 10
    if encoding == "terrain-rgb":
        v = np.round((h + 10000) * 10).astype(np.int64)
        rgb = np.stack([v >> 16, (v >> 8) & 255, v & 255], axis=-1)
    else:  # Terrarium steps are 1/256 m
        h = np.round(h * 256) / 256
        v = h + 32768
        rgb = np.stack([np.floor(v / 256), np.floor(v) % 256, np.round((v % 1) * 256)], axis=-1)
    Image.fromarray(rgb.astype(np.uint8), "RGB").save(path)
    return path, h


# ------------------------------------------------------------------ --tile

@pytest.mark.parametrize("encoding", ["terrain-rgb", "terrarium"])
def test_a_tile_is_meshed_in_metres_in_the_utm_zone_of_its_centre(tmp_path, encoding):
    from pyproj import Transformer

    png, h = terrain_rgb_png(tmp_path / "fuji.png", encoding=encoding)
    ply, rep = tmp_path / "fuji.ply", tmp_path / "fuji.json"
    r = run_cli("mesh", png, "--encoding", encoding, "--tile", FUJI_TILE, "--max-error", "1",
                "-o", ply, "--report", rep)
    assert r.exit_code == 0, r.output
    assert "--tile" not in r.output  # no warning: the tile georeferences it
    report = json.loads(rep.read_text())
    assert report["input"]["tile"] == FUJI_TILE and report["input"]["encoding"] == encoding
    assert report["input"]["dtype"] == "float64" and report["max_error"] <= 1
    assert "32654" in report["output_crs"] or "zone 54N" in report["output_crs"]
    assert report["parameters"]["tile"] == FUJI_TILE
    assert_written_mesh_ok(png, ply, max_error=1, encoding=encoding, tile=FUJI_TILE)
    # every vertex where the XYZ scheme puts its pixel centre, computed here on its own
    import trimesh

    v = np.asarray(trimesh.load(ply, process=False).vertices)
    z, x, y = map(int, FUJI_TILE.split("/"))
    size = 2 * HALF / 2 ** z
    west, north = -HALF + x * size, HALF - y * size
    rows, cols = h.shape
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    to_utm = Transformer.from_crs(3857, 32654, always_xy=True)
    ex, ey = to_utm.transform(west + cc * size / cols, north - rr * size / rows)
    d = np.hypot(ex.ravel()[:, None] - v[None, :, 0], ey.ravel()[:, None] - v[None, :, 1])
    nearest = d.argmin(axis=0)
    assert d[nearest, np.arange(len(v))].max() < 1e-6
    np.testing.assert_allclose(v[:, 2], h.ravel()[nearest], atol=1e-9)
    # Web Mercator's 9784 m tile is about 7980 m on the ground at 35.4°N: the distance of
    # the outer pixel centres of the top row, 63/64 of that (not 63 units, nor 9784 m)
    top = v[np.isin(nearest, [0, cols - 1])]
    assert len(top) == 2
    assert 7800 < np.hypot(*(top[1, :2] - top[0, :2])) < 7900


def test_an_encoded_png_without_tile_or_cell_size_warns(tmp_path):
    png, _ = terrain_rgb_png(tmp_path / "t.png", 32, 32)
    r = run_cli("mesh", png, "--encoding", "terrain-rgb", "--max-error", "1", "-o",
                tmp_path / "a.ply")
    assert r.exit_code == 0
    assert "warning" in r.output and "--tile Z/X/Y" in r.output
    r = run_cli("mesh", png, "--encoding", "terrain-rgb", "--max-error", "1", "--cell-size",
                "30", "-o", tmp_path / "b.ply")
    assert r.exit_code == 0 and "--tile" not in r.output
    assert_written_mesh_ok(png, tmp_path / "b.ply", max_error=1, encoding="terrain-rgb",
                           cell_size=30.0)
    r = run_cli("info", png, "--encoding", "terrain-rgb")
    assert "--tile Z/X/Y" in r.output


def test_info_and_the_report_say_the_encoding_and_the_height_type(tmp_path):
    png, h = terrain_rgb_png(tmp_path / "t.png", 32, 32)
    r = run_cli("info", png, "--encoding", "terrain-rgb", "--tile", FUJI_TILE, "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert got["dtype"] == "float64" and got["encoding"] == "terrain-rgb"
    assert got["tile"] == FUJI_TILE and ("3857" in got["crs"] or "Pseudo" in got["crs"])
    assert got["max"] == pytest.approx(h.max())
    r = run_cli("info", png, "--encoding", "terrarium", "--cell-size", "10")
    assert "float64 heights decoded from terrarium" in r.output
    tif = write_tif(tmp_path / "d.tif", h.astype("float32"))
    assert json.loads(run_cli("info", tif, "--json").stdout)["encoding"] is None


@pytest.mark.parametrize("value,says", [("12/5000/1", "below 4096"), ("12/1", "Z/X/Y"),
                                        ("31/0/0", "0..30"), ("a/b/c", "Z/X/Y"),
                                        ("-1/0/0", "Z/X/Y"), ("", "Z/X/Y")])
def test_bad_tile_addresses_are_usage_errors(tmp_path, value, says):
    png, _ = terrain_rgb_png(tmp_path / "t.png", 16, 16)
    r = run_cli("mesh", png, "--encoding", "terrain-rgb", "--tile", value, "-o",
                tmp_path / "m.glb")
    assert r.exit_code == 2, r.output
    assert says in r.output


def test_tile_with_georeferencing_or_cell_size_is_a_usage_error(tmp_path):
    tif = write_tif(tmp_path / "d.tif", np.ones((8, 8), np.float32), crs="EPSG:32633",
                    transform=Affine(30, 0, 500000, 0, -30, 5000000))
    r = run_cli("mesh", tif, "--tile", FUJI_TILE, "-o", tmp_path / "m.glb")
    assert r.exit_code == 2 and "georeferencing" in r.output
    png, _ = terrain_rgb_png(tmp_path / "t.png", 16, 16)
    r = run_cli("mesh", png, "--encoding", "terrain-rgb", "--tile", FUJI_TILE, "--cell-size",
                "5", "-o", tmp_path / "m.glb")
    assert r.exit_code == 2 and "--cell-size and --tile" in r.output
    assert not (tmp_path / "m.glb").exists()


def test_eval_measures_a_tile_in_the_same_frame(tmp_path):
    png, _ = terrain_rgb_png(tmp_path / "t.png", 32, 32)
    glb = tmp_path / "t.glb"
    run_cli("mesh", png, "--encoding", "terrain-rgb", "--tile", FUJI_TILE, "--max-error",
            "0.5", "-o", glb, code=0)
    r = run_cli("eval", png, glb, "--encoding", "terrain-rgb", "--tile", FUJI_TILE,
                "--max-error", "0.5", "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert got["coverage"] == 1.0 and got["evaluation"] == "exact" and got["warnings"] == []


# ------------------------------------------------------------------ the PLY CRS comment

def _utm_dem(tmp_path):
    y, x = np.mgrid[0:24, 0:32]
    return write_tif(tmp_path / "dem.tif", (100 + 10 * np.sin(x / 4.0) + y).astype("float32"),
                     crs="EPSG:32633", transform=Affine(30, 0, 500000, 0, -30, 5000000))


def test_ply_says_crs_with_a_colon_and_the_old_form_is_still_read(tmp_path):
    dem = _utm_dem(tmp_path)
    ply = tmp_path / "m.ply"
    run_cli("mesh", dem, "--max-error", "1", "-o", ply, code=0)
    header = ply.read_bytes().split(b"end_header")[0].decode("ascii").splitlines()
    crs_lines = [h for h in header if h.startswith("comment crs")]
    assert len(crs_lines) == 1 and crs_lines[0].startswith("comment crs: ")
    from pyproj import CRS

    assert CRS.from_wkt(crs_lines[0][len("comment crs: "):]).to_epsg() == 32633
    assert CRS.from_wkt(declared_crs(ply, "ply")).to_epsg() == 32633
    old = tmp_path / "old.ply"
    old.write_bytes(ply.read_bytes().replace(b"comment crs: ", b"comment crs ", 1))
    assert CRS.from_wkt(declared_crs(old, "ply")).to_epsg() == 32633
    r = run_cli("eval", dem, old, "--max-error", "1", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["warnings"] == []
    assert json.loads(r.stdout)["mesh_crs"] == declared_crs(ply, "ply")


def test_eval_warns_when_the_mesh_names_another_crs(tmp_path):
    dem = _utm_dem(tmp_path)
    ply = tmp_path / "m.ply"
    run_cli("mesh", dem, "--max-error", "1", "-o", ply, code=0)
    from pyproj import CRS

    other = CRS.from_epsg(32634).to_wkt()
    data = ply.read_bytes()
    head, body = data.split(b"end_header\n", 1)
    lines = [(b"comment crs: " + other.encode()) if ln.startswith(b"comment crs") else ln
             for ln in head.split(b"\n")]
    ply.write_bytes(b"\n".join(lines) + b"end_header\n" + body)
    r = run_cli("eval", dem, ply, "--json")
    assert r.exit_code == 0
    assert any("says its CRS is" in w for w in json.loads(r.stdout)["warnings"])


_QGIS_OPEN = textwrap.dedent("""
    import os, sys
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from qgis.core import QgsApplication, QgsMeshLayer
    app = QgsApplication([], False)
    app.initQgis()
    for path in sys.argv[1:]:
        layer = QgsMeshLayer(path, "m", "mdal")
        print(layer.isValid(), layer.crs().authid() or "-",
              layer.dataProvider().vertexCount() if layer.isValid() else -1,
              layer.dataProvider().faceCount() if layer.isValid() else -1)
""")


def _system_python_with_qgis():
    """Debian's python3 with python3-qgis (QGIS reads PLY through MDAL), or None."""
    for exe in ("/usr/bin/python3",):
        if os.path.exists(exe):
            p = subprocess.run([exe, "-c", "import qgis.core"], capture_output=True, timeout=120)
            if p.returncode == 0:
                return exe
    return None


def test_qgis_reads_our_ply_crs_through_mdal(tmp_path):
    exe = _system_python_with_qgis()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("CI must run this test: .ci/run installs Debian's python3-qgis")
        pytest.skip("QGIS's Python bindings (Debian python3-qgis) are not installed")
    dem = _utm_dem(tmp_path)
    ply, ascii_ply = tmp_path / "m.ply", tmp_path / "a.ply"
    run_cli("mesh", dem, "--max-error", "1", "-o", ply, code=0)
    run_cli("mesh", dem, "--max-error", "1", "-o", ascii_ply, "--ascii", code=0)
    old = tmp_path / "old.ply"
    old.write_bytes(ply.read_bytes().replace(b"comment crs: ", b"comment crs ", 1))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env["QT_QPA_PLATFORM"] = "offscreen"
    env["HOME"] = env["XDG_RUNTIME_DIR"] = str(tmp_path)  # QGIS's profile stays in tmp_path
    p = subprocess.run([exe, "-c", _QGIS_OPEN, str(ply), str(ascii_ply), str(old)],
                       capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rows = [ln.split() for ln in p.stdout.splitlines() if ln.startswith(("True", "False"))]
    import trimesh

    mesh = trimesh.load(ply, process=False)
    for valid, authid, nv, nf in rows[:2]:
        assert valid == "True" and authid == "EPSG:32633"
        assert int(nv) == len(mesh.vertices) and int(nf) == len(mesh.faces)
    assert rows[2][1] == "-"  # the old form: QGIS sees no CRS, as the issue said
