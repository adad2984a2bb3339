"""Only the raster drivers we mean: GTiff (COG too), PNG, WEBP, SRTMHGT, AAIGrid, our PGM.

Descriptions of other data (WMS, WMTS, VRT, tile indexes, KML super-overlays, STAC,
connection strings) are refused before GDAL opens them, under any file name: no
request, no cache in the user's home.
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from affine import Affine

from heightmesh.drivers import choose_driver, describe_format
from heightmesh.errors import InputError
from heightmesh.readers import read
from helpers import assert_written_mesh_ok, run_cli, write_pgm, write_tif

UTM = Affine(30.0, 0.0, 500000.0, 0.0, -30.0, 5000000.0)


def heights(rows=24, cols=32):
    y, x = np.mgrid[0:rows, 0:cols]
    return (100 + 20 * np.sin(x / 4.0) * np.cos(y / 5.0) + x).astype(np.float64)


def mesh_and_check(tmp_path, src, *extra):
    out = tmp_path / "out.ply"
    run_cli("mesh", src, "--max-error", "0.5", "-o", out, *extra, code=0)
    read_kw = {}
    if "--encoding" in extra:
        read_kw["encoding"] = extra[extra.index("--encoding") + 1]
    if "--cell-size" in extra:
        read_kw["cell_size"] = float(extra[extra.index("--cell-size") + 1])
    assert_written_mesh_ok(src, out, max_error=0.5, **read_kw)


# ------------------------------------------------------------------ each allowed driver

def test_gtiff_and_cog(tmp_path):
    z = heights().astype("float32")
    tif = write_tif(tmp_path / "dem.tif", z, crs="EPSG:32633", transform=UTM)
    f = read(tif)
    assert f.meta["driver"] == "GTiff" and np.array_equal(f.z, z)
    import rasterio

    cog = write_tif(tmp_path / "dem_cog.tif", z, crs="EPSG:32633", transform=UTM, driver="COG")
    with rasterio.open(cog) as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
    assert read(cog).meta["driver"] == "GTiff" and np.array_equal(read(cog).z, z)
    mesh_and_check(tmp_path, cog)


def test_png_gray16(tmp_path):
    from PIL import Image

    z = np.round(heights() * 10).astype(np.uint16)
    Image.fromarray(z).save(tmp_path / "dem.png")
    f = read(tmp_path / "dem.png")
    assert f.meta["driver"] == "PNG" and np.array_equal(f.z, z)
    mesh_and_check(tmp_path, tmp_path / "dem.png", "--cell-size", "5")


def test_webp_terrain_rgb(tmp_path):
    import rasterio

    h = heights()
    v = np.round((h + 10000) * 10).astype(np.int64)
    rgb = np.stack([v >> 16, (v >> 8) & 255, v & 255]).astype(np.uint8)
    path = tmp_path / "tile.webp"
    with rasterio.open(path, "w", driver="WEBP", width=h.shape[1], height=h.shape[0], count=3,
                       dtype="uint8", LOSSLESS=True) as ds:
        ds.write(rgb)
    f = read(path, encoding="terrain-rgb")
    assert f.meta["driver"] == "WEBP"
    np.testing.assert_allclose(f.z, np.round(h * 10) / 10, atol=1e-9)
    mesh_and_check(tmp_path, path, "--encoding", "terrain-rgb", "--cell-size", "10")


def test_srtm_hgt_written_by_hand(tmp_path):
    # SRTM3: 1201 x 1201 big-endian int16, named after its south-west corner
    rows = cols = 1201
    z = ((np.arange(rows)[:, None] * 3 + np.arange(cols)[None, :]) % 2000).astype(">i2")
    z[5, 7] = -32768  # SRTM's void
    path = tmp_path / "N35E138.hgt"
    z.tofile(path)
    f = read(path)
    assert f.meta["driver"] == "SRTMHGT" and f.shape == (rows, cols)
    assert not f.valid[5, 7] and f.z[0, 0] == 0 and f.z[2, 3] == 9
    assert "4326" in f.crs or "WGS 84" in f.crs
    # pixel centres on whole arc-seconds: the corner sample sits at 36°N, 138°E
    assert abs(f.transform.c + f.transform.a / 2 - 138.0) < 1e-9
    assert abs(f.transform.f + f.transform.e / 2 - 36.0) < 1e-9
    r = run_cli("info", path, "--json", code=0)
    assert '"valid_samples": 1442400' in r.output


def test_aaigrid_written_by_hand(tmp_path):
    z = np.round(heights(12, 16), 2)
    z[3, 4] = -9999
    lines = ["ncols 16", "nrows 12", "xllcorner 500000", "yllcorner 4000000", "cellsize 30",
             "NODATA_value -9999"] + [" ".join(f"{v:g}" for v in row) for row in z]
    path = tmp_path / "dem.asc"
    path.write_text("\n".join(lines) + "\n")
    f = read(path)
    assert f.meta["driver"] == "AAIGrid" and not f.valid[3, 4]
    np.testing.assert_allclose(f.z[f.valid], z[z != -9999])
    assert f.transform.a == 30.0 and f.transform.f == 4000000 + 12 * 30
    mesh_and_check(tmp_path, path)


def test_pgm_keeps_its_own_reader(tmp_path):
    p = write_pgm(tmp_path / "d.pgm", heights())
    assert read(p).meta["format"] == "P2"


# ------------------------------------------------------------------ everything else

def _listener():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    srv.setblocking(False)
    return srv, srv.getsockname()[1]


def _wms(port):
    return f"""<GDAL_WMS>
  <Service name="TMS"><ServerUrl>http://127.0.0.1:{port}/${{z}}/${{x}}/${{y}}.png</ServerUrl></Service>
  <DataWindow><UpperLeftX>-20037508.34</UpperLeftX><UpperLeftY>20037508.34</UpperLeftY>
    <LowerRightX>20037508.34</LowerRightX><LowerRightY>-20037508.34</LowerRightY>
    <TileLevel>1</TileLevel><TileCountX>1</TileCountX><TileCountY>1</TileCountY>
    <YOrigin>top</YOrigin></DataWindow>
  <Projection>EPSG:3857</Projection><BlockSizeX>256</BlockSizeX><BlockSizeY>256</BlockSizeY>
  <BandsCount>1</BandsCount><Cache/>
</GDAL_WMS>
"""


def _descriptions(port, tmp_path):
    real = write_tif(tmp_path / "real.tif", heights().astype("float32"))
    url = f"http://127.0.0.1:{port}"
    return {
        "wms": (_wms(port), "WMS"),
        "wmts": (f'<GDAL_WMTS><GetCapabilitiesUrl>{url}/wmts?</GetCapabilitiesUrl>'
                 '<Layer>x</Layer></GDAL_WMTS>', "WMTS"),
        "wms_capabilities": ('<?xml version="1.0"?>\n<!-- a comment -->\n'
                             f'<WMS_Capabilities version="1.3.0"><Service><OnlineResource '
                             f'href="{url}/"/></Service></WMS_Capabilities>', "WMS"),
        "tms": (f'<TileMap version="1.0.0" tilemapservice="{url}/tms/"></TileMap>', "TMS"),
        "wcs": (f"<WCS_GDAL><ServiceURL>{url}/wcs?</ServiceURL><CoverageName>x"
                "</CoverageName></WCS_GDAL>", "WCS"),
        "vrt": (f'<VRTDataset rasterXSize="32" rasterYSize="24"><VRTRasterBand dataType='
                f'"Float32" band="1"><SimpleSource><SourceFilename relativeToVRT="0">{real}'
                '</SourceFilename></SimpleSource></VRTRasterBand></VRTDataset>', "VRT"),
        "vrt_url": (f'<VRTDataset rasterXSize="1" rasterYSize="1"><VRTRasterBand dataType='
                    f'"Byte" band="1"><SimpleSource><SourceFilename>/vsicurl/{url}/x.tif'
                    '</SourceFilename></SimpleSource></VRTRasterBand></VRTDataset>', "VRT"),
        "tile_index": ("<GDALTileIndexDataset><IndexDataset>idx.gpkg</IndexDataset>"
                       "</GDALTileIndexDataset>", "tile index"),
        "kml": ('<?xml version="1.0" encoding="UTF-8"?><kml><Document><NetworkLink><Link>'
                f"<href>{url}/a.kml</href></Link></NetworkLink></Document></kml>", "KML"),
        "stac": ('{"type": "FeatureCollection", "stac_version": "1.0.0", "features": [], '
                 f'"links": [{{"href": "{url}/"}}]}}', "STAC"),
        "connection": (f"WMS:{url}/wms?SERVICE=WMS", "connection string"),
        "netcdf": (b"CDF\x01" + b"\x00" * 64, "netCDF"),
        "jpeg": (b"\xff\xd8\xff\xe0\x00\x10JFIF\x00" + b"\x00" * 64, "JPEG"),
    }


@pytest.mark.parametrize("kind", ["wms", "wmts", "wms_capabilities", "tms", "wcs", "vrt",
                                  "vrt_url", "tile_index", "kml", "stac", "connection",
                                  "netcdf", "jpeg"])
def test_other_formats_are_refused_before_opening(tmp_path, kind):
    srv, port = _listener()
    try:
        content, says = _descriptions(port, tmp_path)[kind]
        path = tmp_path / "dem.tif"
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        with pytest.raises(InputError) as info:
            read(path)
        msg = str(info.value)
        assert msg.startswith(f"{path}: not a raster format heightmesh reads: found ")
        assert says in msg and "GeoTIFF" in msg and "\n" not in msg
        with pytest.raises(BlockingIOError):
            srv.accept()  # nothing knocked
    finally:
        srv.close()


def test_a_wms_description_makes_no_request_and_no_cache(tmp_path):
    """The issue's case: ``heightmesh info wms.tif`` asked the server and cached under ~."""
    srv, port = _listener()
    home = tmp_path / "home"
    home.mkdir()
    wms = tmp_path / "wms.tif"
    wms.write_text(_wms(port))
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("GDAL_", "CPL_", "XDG_CACHE"))}
    env["HOME"] = str(home)
    knocks = 0
    try:
        for argv in (["info", wms], ["mesh", wms, "--max-error", "1", "-o", tmp_path / "m.glb"],
                     ["eval", wms, tmp_path / "m.glb"]):
            p = subprocess.Popen([sys.executable, "-m", "heightmesh", *map(str, argv)],
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True)
            deadline = time.monotonic() + 300
            while p.poll() is None and time.monotonic() < deadline:
                try:
                    conn, _ = srv.accept()
                    knocks += 1
                    conn.close()
                except BlockingIOError:
                    time.sleep(0.02)
            _out, err = p.communicate(timeout=60)
            assert p.returncode == 3, err
            assert f"{wms}: not a raster format heightmesh reads" in err and "WMS" in err
            assert len(err.strip().splitlines()) == 1
    finally:
        srv.close()
    assert knocks == 0
    assert list(home.rglob("*")) == []  # no gdalwmscache, nothing
    assert not (tmp_path / "m.glb").exists()


def test_a_region_file_goes_through_the_same_gate(tmp_path):
    srv, port = _listener()
    try:
        dem = write_tif(tmp_path / "dem.tif", heights().astype("float32"), crs="EPSG:32633",
                        transform=UTM)
        region = tmp_path / "mask.tif"
        region.write_text(_wms(port))
        r = run_cli("mesh", dem, "--max-error", "1", "--region", region, "-o",
                    tmp_path / "m.glb")
        assert r.exit_code == 3 and "mask.tif: not a raster format" in r.output
        with pytest.raises(BlockingIOError):
            srv.accept()
    finally:
        srv.close()


def test_the_sniff_picks_one_driver_or_none(tmp_path):
    assert choose_driver("x.tif", b"II*\x00rest") == "GTiff"
    assert choose_driver("x.bin", b"MM\x00+rest") == "GTiff"  # BigTIFF
    assert choose_driver("x.tif", b"\x89PNG\r\n\x1a\nrest") == "PNG"
    assert choose_driver("x", b"RIFF\x00\x00\x00\x00WEBPVP8L") == "WEBP"
    assert choose_driver("S12W077.HGT", b"\x00\x01" * 8) == "SRTMHGT"
    assert choose_driver("a.txt", b"  NCOLS 4\nnrows 3\n") == "AAIGrid"
    assert choose_driver("N00E000.hgt", b"<VRTDataset>") is None
    assert choose_driver("a.tif", b"north: 10\nsouth: 0\n") is None  # GRASS ASCII: not allowed
    assert describe_format(b"") == "an empty file"
    assert "root element <Foo>" in describe_format(b"<?xml version='1.0'?><Foo/>")
    assert "first bytes" in describe_format(bytes(range(200, 216)))
