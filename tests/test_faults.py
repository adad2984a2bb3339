"""Hostile and unlucky inputs, second round: exact numbers and codes, messages that name
the thing at fault, resources (issue 12, items 5 to 7)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from affine import Affine

import heightmesh.readers as R
from heightmesh.errors import InputError, shown
from helpers import assert_written_mesh_ok, run_cli, write_pgm, write_tif

UTM = Affine(30.0, 0.0, 500000.0, 0.0, -30.0, 5000000.0)


def smooth(rows=64, cols=64, amp=20.0):
    y, x = np.mgrid[0:rows, 0:cols]
    return (100 + amp * np.sin(x / 7.0) * np.cos(y / 9.0)).astype(np.float32)


def one_error_line(output: str) -> str:
    lines = [ln for ln in output.splitlines() if ln.startswith("heightmesh: error:")]
    assert len(lines) == 1, output
    return lines[0]


# ------------------------------------------------------------------ 5: exact numbers and codes

@pytest.mark.parametrize("west", [179.9, -180.1, 359.95])
def test_eval_holds_a_mesh_across_the_antimeridian(tmp_path, west):
    """The inverse frame answered longitudes in [-180, 180]: eval saw half the mesh."""
    dem = write_tif(tmp_path / "am.tif", smooth(), crs="EPSG:4326",
                    transform=Affine(0.003, 0.0, west, 0.0, -0.003, 10.0))
    out = tmp_path / "am.ply"
    rep = tmp_path / "am.json"
    run_cli("mesh", dem, "--max-error", "0.5", "-o", out, "--report", rep, code=0)
    assert json.loads(rep.read_text())["max_error"] <= 0.5
    r = run_cli("eval", dem, out, "--max-error", "0.5", "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert got["coverage"] == 1.0 and got["max_error"] <= 0.5 and got["evaluation"] == "exact"
    assert_written_mesh_ok(dem, out, max_error=0.5)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-0.1", "NaN"])
def test_regress_tolerance_must_be_a_finite_number_at_least_0(tmp_path, value):
    dem = write_pgm(tmp_path / "d.pgm", smooth(16, 16))
    r = run_cli("regress", dem, "--baseline", tmp_path / "b.json", "--tolerance", value,
                "--max-error", "1")
    assert r.exit_code == 2, r.output
    assert "--tolerance" in r.output or "tolerance" in r.output
    assert not (tmp_path / "b.json").exists()


@pytest.mark.parametrize("crs,transform,says", [
    ("EPSG:4326", UTM, "geographic"),  # the case: metres in a degrees CRS
    ("EPSG:4326", Affine(1.0, 0.0, 10.0, 0.0, -1.0, 120.0), "latitudes within"),
    ("EPSG:4326", Affine(0.01, 0.0, 900.0, 0.0, -0.01, 10.0), "longitudes within ±540"),
    ("EPSG:4978", UTM, "geocentric"),
    ("EPSG:32633", Affine(30.0, 0.0, 1e35, 0.0, -30.0, 5e6), "beyond"),
])
def test_a_crs_that_cannot_be_used_is_exit_3_naming_the_file(tmp_path, crs, transform, says):
    dem = write_tif(tmp_path / "bad.tif", smooth(16, 16), crs=crs, transform=transform)
    for argv in (["mesh", dem, "--max-error", "1", "-o", tmp_path / "m.ply"],
                 ["regress", dem, "--baseline", tmp_path / "b.json", "--update",
                  "--max-error", "1"]):
        r = run_cli(*argv)
        assert r.exit_code == 3, (argv[0], r.output)
        line = one_error_line(r.output)
        assert f"{dem}: " in line and says in line, line
        assert "internal error" not in line and "attribute" not in line
    mesh = write_tif(tmp_path / "other.tif", smooth(16, 16))
    good = tmp_path / "good.ply"
    run_cli("mesh", write_pgm(tmp_path / "g.pgm", smooth(16, 16)), "-o", good, code=0)
    r = run_cli("eval", dem, good)
    assert r.exit_code == 3 and says in one_error_line(r.output), r.output
    assert not (tmp_path / "m.ply").exists() and mesh.exists()


@pytest.mark.parametrize("args,code,says", [
    (["--max-error", "1e308"], 2, "--delta-d"),  # 16 × E overflowed into the report
    (["--max-error", "1.2e307"], 2, "max-error"),
    (["--z-scale", "1e300"], 2, "--z-scale"),
    (["--cell-size", "1e300"], 2, "cell-size"),
    (["--cell-size", "1e29"], 2, "cell-size"),
])
def test_no_option_value_makes_the_report_non_finite(tmp_path, args, code, says):
    dem = write_pgm(tmp_path / "d.pgm", smooth(24, 24))
    rep = tmp_path / "r.json"
    r = run_cli("mesh", dem, *args, "-o", tmp_path / "m.glb", "--report", rep)
    assert r.exit_code == code, r.output
    assert says in r.output and "internal error" not in r.output and "JSON" not in r.output
    assert not rep.exists()


@pytest.mark.parametrize("args", [["--max-error", "1e300", "--delta-d", "1"],
                                  ["--max-error", "1e306"], ["--cell-size", "1e20"],
                                  ["--z-scale", "1e25"], ["--target-error", "1e308"],
                                  ["--tau", "1e308", "--delta-d", "1e308"]])
def test_extreme_values_that_work_give_a_finite_report(tmp_path, args):
    dem = write_pgm(tmp_path / "d.pgm", smooth(24, 24))
    rep = tmp_path / "r.json"
    r = run_cli("mesh", dem, *args, "-o", tmp_path / "m.glb", "-o", tmp_path / "m.ply",
                "--report", rep)
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text(), parse_constant=lambda c: pytest.fail(c))
    assert np.isfinite(report["max_error"]) and np.isfinite(report["rms_error"])
    kw = {}
    if "--cell-size" in args:
        kw["cell_size"] = float(args[args.index("--cell-size") + 1])
    if "--z-scale" in args:
        kw["z_scale"] = float(args[args.index("--z-scale") + 1])
    bound = float(args[1]) if args[0] == "--max-error" else None
    assert_written_mesh_ok(dem, tmp_path / "m.ply", max_error=bound, **kw)
    assert_written_mesh_ok(dem, tmp_path / "m.glb", **kw)


@pytest.mark.parametrize("value", [1e300, -1e31, 3.0e38])
def test_heights_the_method_cannot_use_are_exit_3(tmp_path, value):
    z = smooth(16, 16).astype(np.float64)
    z[3, 4] = value
    dem = write_tif(tmp_path / "huge.tif", z, crs="EPSG:32633", transform=UTM)
    r = run_cli("mesh", dem, "--max-error", "1", "-o", tmp_path / "m.glb", "--report",
                tmp_path / "r.json")
    assert r.exit_code == 3, r.output
    assert "huge.tif: " in r.output and "beyond" in r.output and "row 3, col 4" in r.output


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "0", "-2", "1e400"])
@pytest.mark.parametrize("command", ["mesh", "eval", "info"])
def test_cell_size_must_be_finite_and_positive(tmp_path, command, value):
    dem = write_pgm(tmp_path / "d.pgm", smooth(16, 16))
    args = {"mesh": ["mesh", dem, "-o", tmp_path / "m.glb"],
            "eval": ["eval", dem, tmp_path / "m.glb"], "info": ["info", dem]}[command]
    r = run_cli(*args, "--cell-size", value)
    assert r.exit_code == 2, r.output
    assert "cell-size" in r.output and "internal error" not in r.output


# ------------------------------------------------------------------ 6: messages

def test_eval_of_vertices_only_names_the_file(tmp_path):
    dem = write_pgm(tmp_path / "d.pgm", smooth(8, 8))
    obj = tmp_path / "points.obj"
    obj.write_text("v 0 0 1\nv 1 0 1\nv 0 1 1\n")
    r = run_cli("eval", dem, obj)
    assert r.exit_code == 3
    line = one_error_line(r.output)
    assert line.startswith(f"heightmesh: error: {obj}: ") and "no faces" in line


@pytest.mark.parametrize("name", ["bad\nname.tif", "red\x1b[31m.tif", "bidi\u202ename.tif",
                                  "cr\rname.pgm"])
def test_names_are_escaped_in_messages(tmp_path, name):
    missing = tmp_path / name
    for argv in (["info", missing], ["mesh", missing, "-o", tmp_path / "m.glb"],
                 ["eval", missing, tmp_path / "m.glb"]):
        r = run_cli(*argv)
        assert r.exit_code == 3, r.output
        line = one_error_line(r.output)
        assert shown(str(missing)) in line
        assert not any(c in r.output for c in "\x1b\r\u202e"), repr(r.output)
        assert r.output.count("\n") == 1, repr(r.output)


def test_a_name_with_a_newline_meshes_and_its_summary_is_one_line(tmp_path):
    dem = write_pgm(tmp_path / "two\nlines.pgm", smooth(16, 16))
    out = tmp_path / "out\nput.ply"
    r = run_cli("mesh", dem, "--max-error", "1", "-o", out)
    assert r.exit_code == 0, r.output
    assert r.output.count("\n") == 1 and "two\\nlines.pgm" in r.output
    assert_written_mesh_ok(dem, out, max_error=1)


def test_shown_escapes_and_keeps():
    assert shown("plain/ütf-8 name.tif") == "plain/ütf-8 name.tif"
    assert shown("a\nb\tc\x1b[0m") == "a\\nb\\tc\\x1b[0m"
    assert shown(os.fsdecode(b"caf\xe9.tif")) == "caf\\xe9.tif"
    assert shown(b"raw\xff") == "raw\\xff"
    assert shown(Path("x\u2028y")) == "x\\u2028y"


@pytest.mark.parametrize("suffix", [".tif", ".png", ".pgm"])
def test_names_that_are_not_utf8_are_read(tmp_path, suffix):
    """GeoTIFF and PNG failed ('utf-8' codec can't encode ...); PGM worked."""
    raw = os.fsencode(tmp_path) + b"/dem\xe9" + suffix.encode()
    name = os.fsdecode(raw)
    z = np.round(smooth(20, 24)).astype(np.uint16)
    if suffix == ".tif":
        write_tif(tmp_path / "ok.tif", z, crs="EPSG:32633", transform=UTM)
        # a mask sidecar (GDAL looks for it under the raster's own name) still applies
        import rasterio

        with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=False):
            with rasterio.open(tmp_path / "ok.tif", "r+") as ds:
                m = np.full(z.shape, 255, np.uint8)
                m[0, 0] = 0
                ds.write_mask(m)
        os.rename(os.fsencode(tmp_path / "ok.tif.msk"), raw + b".msk")
        os.rename(os.fsencode(tmp_path / "ok.tif"), raw)
    elif suffix == ".png":
        from PIL import Image

        Image.fromarray(z).save(tmp_path / "ok.png")
        os.rename(os.fsencode(tmp_path / "ok.png"), raw)
    else:
        write_pgm(name, z)
    f = R.read(name)
    assert np.array_equal(f.z[f.valid], z[f.valid])
    if suffix == ".tif":
        assert not f.valid[0, 0] and f.valid_samples == z.size - 1 and f.crs
    out = tmp_path / "m.ply"
    r = run_cli("mesh", name, "--max-error", "1", "-o", out)
    assert r.exit_code == 0, r.output
    assert "dem\\xe9" in r.output
    assert_written_mesh_ok(name, out, max_error=1)
    r = run_cli("info", name + ".gone")
    assert r.exit_code == 3 and "dem\\xe9" in one_error_line(r.output)


def test_out_of_memory_reading_a_region_names_the_region(tmp_path, monkeypatch):
    import heightmesh.regions as regions

    dem = write_tif(tmp_path / "dem.tif", smooth(16, 16), crs="EPSG:32633", transform=UTM)
    region = tmp_path / "area.geojson"
    region.write_text('{"type": "Polygon", "coordinates": []}')

    def no_memory(*a, **k):
        raise MemoryError

    monkeypatch.setattr(regions, "_geojson_region", no_memory)
    r = run_cli("mesh", dem, "--max-error", "1", "--region", region, "-o", tmp_path / "m.glb")
    assert r.exit_code == 3
    line = one_error_line(r.output)
    assert f"{region}: out of memory" in line and "()" not in line and "dem.tif" not in line


def test_out_of_memory_meshing_names_the_input_without_empty_parentheses(tmp_path,
                                                                        monkeypatch):
    import heightmesh.pipeline as pipeline

    dem = write_pgm(tmp_path / "d.pgm", smooth(16, 16))

    def no_memory(*a, **k):
        raise MemoryError

    monkeypatch.setattr(pipeline, "mesh", no_memory)
    r = run_cli("mesh", dem, "--max-error", "1", "-o", tmp_path / "m.glb")
    assert r.exit_code == 3
    line = one_error_line(r.output)
    assert f"{dem}: out of memory" in line and "()" not in line


def test_a_5000_digit_number_in_a_region(tmp_path):
    dem = write_tif(tmp_path / "dem.tif", smooth(16, 16), crs="EPSG:32633", transform=UTM)
    region = tmp_path / "r.geojson"
    big = "1" * 5000
    region.write_text('{"type": "Polygon", "coordinates": [[[' + big + ', 45], [15, 45], '
                      '[15, 46], [' + big + ', 45]]]}')
    r = run_cli("mesh", dem, "--max-error", "1", "--region", region, "-o", tmp_path / "m.glb")
    assert r.exit_code == 3, r.output
    line = one_error_line(r.output)
    assert f"{region}: " in line and "finite" in line
    assert "set_int_max_str_digits" not in r.output


# ------------------------------------------------------------------ 7: resources

def test_memory_limits_read_rlimits(monkeypatch):
    import resource

    real = resource.getrlimit

    def limited(which):
        if which == resource.RLIMIT_AS:
            return (8 << 30, resource.RLIM_INFINITY)
        return real(which)

    monkeypatch.setattr(resource, "getrlimit", limited)
    rooms = dict(R.memory_limits())
    what = [k for k in rooms if k.startswith("address-space limit")]
    assert what and rooms[what[0]] < 8 << 30  # less what the process already holds
    assert R.available_memory() <= rooms[what[0]]


def test_cgroup_limits_up_the_tree(tmp_path):
    # v2: a tight parent binds a child with no limit of its own
    root = tmp_path / "cg"
    child = root / "user.slice" / "job"
    child.mkdir(parents=True)
    (root / "user.slice" / "memory.max").write_text(str(3 << 30))
    (root / "user.slice" / "memory.current").write_text(str(1 << 30))
    (child / "memory.max").write_text("max")
    (child / "memory.current").write_text("5")
    proc = tmp_path / "cgroup"
    proc.write_text("0::/user.slice/job\n")
    rooms = R._cgroup_rooms(str(proc), str(root))
    assert [r for _, r in rooms] == [2 << 30]
    # v1: the memory controller's own hierarchy; "no limit" is a huge number
    v1 = tmp_path / "v1" / "memory" / "docker" / "abc"
    v1.mkdir(parents=True)
    (v1 / "memory.limit_in_bytes").write_text(str(512 << 20))
    (v1 / "memory.usage_in_bytes").write_text(str(12 << 20))
    (v1.parent / "memory.limit_in_bytes").write_text(str(2 ** 63 - 4096))
    proc.write_text("12:cpu,cpuacct:/docker/abc\n4:memory:/docker/abc\n")
    rooms = R._cgroup_rooms(str(proc), str(tmp_path / "v1"))
    assert [r for _, r in rooms] == [500 << 20]


_UNDER_RLIMIT = textwrap.dedent("""
    import resource, sys
    from heightmesh.cli import main
    import heightmesh.readers as R
    size = R._status_bytes("VmSize:")
    room = int(sys.argv[1])
    resource.setrlimit(resource.RLIMIT_AS, (size + room, resource.RLIM_INFINITY))
    sys.argv = ["heightmesh", *sys.argv[2:]]
    main()
""")


@pytest.mark.slow
def test_a_png_bomb_under_ulimit_v_is_refused_before_decoding(tmp_path):
    """A 9000² PNG (tens of KB) passed the check under an address-space limit, then ran
    out of memory after decoding; the limit is now part of the check."""
    from PIL import Image

    png = tmp_path / "bomb.png"
    Image.fromarray(np.zeros((9000, 9000), np.uint8)).save(png, optimize=True)
    assert png.stat().st_size < 200_000
    p = subprocess.run([sys.executable, "-c", _UNDER_RLIMIT, str(1 << 30), "mesh", str(png),
                        "-o", str(tmp_path / "m.glb")], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 3, p.stderr
    line = one_error_line(p.stderr)
    assert "bomb.png: too large to mesh" in line and "address-space limit" in line


def test_region_files_are_capped_in_bytes(tmp_path):
    import heightmesh.regions as regions

    dem = write_tif(tmp_path / "dem.tif", smooth(16, 16), crs="EPSG:32633", transform=UTM)
    region = tmp_path / "huge.geojson"
    with open(region, "wb") as fh:
        fh.write(b'{"type": "Polygon", "coordinates": []' + b" " * regions.MAX_REGION_BYTES
                 + b"}")
    r = run_cli("mesh", dem, "--max-error", "1", "--region", region, "-o", tmp_path / "m.glb")
    assert r.exit_code == 3
    line = one_error_line(r.output)
    assert "huge.geojson: GeoJSON region too large" in line
    assert "32 MiB" in line and "1,000,000 positions" in line


def test_region_files_are_capped_in_vertices(tmp_path):
    import pyproj

    dem = write_tif(tmp_path / "dem.tif", smooth(16, 16), crs="EPSG:32633", transform=UTM)
    lon, lat = pyproj.Transformer.from_crs(32633, 4326, always_xy=True).transform(500240,
                                                                                  4999760)
    n = 1_000_001
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.round(np.column_stack([lon + 0.001 * np.cos(t), lat + 0.001 * np.sin(t)]), 7)
    text = ",".join(f"[{x},{y}]" for x, y in ring[::1].tolist())
    region = tmp_path / "dense.geojson"
    region.write_text('{"type": "Polygon", "coordinates": [[' + text + f",[{ring[0, 0]},"
                      f"{ring[0, 1]}]]]}}")
    r = run_cli("mesh", dem, "--max-error", "1", "--region", region, "-o", tmp_path / "m.glb")
    assert r.exit_code == 3, r.output
    line = one_error_line(r.output)
    assert "dense.geojson: GeoJSON region too detailed" in line and "1,000,000" in line
    # the same outline, simplified, is a region
    few = ring[:: 1000].tolist()
    region.write_text(json.dumps({"type": "Polygon", "coordinates": [few + [few[0]]]}))
    r = run_cli("mesh", dem, "--max-error", "1", "--region", region, "-o", tmp_path / "m.ply",
                "--report", tmp_path / "r.json")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "r.json").read_text())["inside"]["max_error"] <= 1
    assert_written_mesh_ok(dem, tmp_path / "m.ply")


def test_read_error_messages_always_name_a_file(tmp_path):
    with pytest.raises(InputError) as info:
        R.read(tmp_path / "nothing.tif")
    assert str(info.value).startswith(f"{tmp_path / 'nothing.tif'}: ")
