"""heightmesh.writers: GLB / PLY / OBJ encoders, read back by trimesh, meshio and the
Khronos glTF-Validator, plus the atomic-write rules."""
import json
import os
import stat
import struct
from pathlib import Path

import meshio
import numpy as np
import pytest
import trimesh
from affine import Affine
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pyproj import CRS

from heightmesh import outputs, writers
from heightmesh.coords import mesh_positions, orient_faces, output_frame
from heightmesh.errors import OutputError
from heightmesh.heightfield import HeightField
from helpers import gltf_validator_missing, grid_faces, grid_vertices, run_gltf_validator
from heightmesh.writers import (
    encode_glb,
    encode_obj,
    encode_ply,
    vertex_normals,
    write_mesh,
)

ROOT = Path(__file__).resolve().parent.parent
UTM33 = CRS.from_epsg(32633).to_wkt()


# ---------------------------------------------------------------------------- helpers


def terrain(rows, cols):
    r, c = np.mgrid[0:rows, 0:cols]
    return 250.0 + 30.0 * np.sin(r / 7.0) * np.cos(c / 5.0) + 0.1 * r


def georef_mesh(rows=101, cols=101, transform=None, crs=UTM33):
    """Positions (E, N, U) and oriented faces of a full grid mesh of a synthetic raster."""
    if transform is None:  # 100 m pixels, the centre sample at E 500 000, N 5 000 000
        transform = Affine(100.0, 0.0, 500_000.0 - 100.0 * cols / 2, 0.0, -100.0,
                           5_000_000.0 + 100.0 * rows / 2)
    f = HeightField.from_array(terrain(rows, cols), transform=transform, crs=crs)
    fr = output_frame(f)
    v = grid_vertices(rows, cols)
    p = mesh_positions(fr, v, f.z)
    return p, orient_faces(grid_faces(rows, cols), fr), fr, v, transform


def small_mesh():
    p, faces, *_ = georef_mesh(4, 5)
    return p, faces


def parse_glb(data: bytes):
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A
    jbytes = data[20:20 + jlen]
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942
    bbytes = data[28 + jlen:28 + jlen + blen]
    assert 28 + jlen + blen == len(data)
    return length, jbytes, bbytes, json.loads(jbytes)


def accessor_array(gltf, binchunk, k):
    acc = gltf["accessors"][k]
    view = gltf["bufferViews"][acc["bufferView"]]
    dtype = {5123: "<u2", 5125: "<u4", 5126: "<f4"}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    arr = np.frombuffer(binchunk, dtype=dtype, count=acc["count"] * width, offset=start)
    return arr.reshape(-1, width) if width > 1 else arr


def glb_world_enu(data: bytes):
    """World (E, N, U) float64 from translation + float32 positions, axis swap undone."""
    _, _, binchunk, gltf = parse_glb(data)
    prim = gltf["meshes"][0]["primitives"][0]
    local = accessor_array(gltf, binchunk, prim["attributes"]["POSITION"]).astype(np.float64)
    t = np.array(gltf["nodes"][0]["translation"], dtype=np.float64)
    world_gl = local + t
    enu = np.column_stack([world_gl[:, 0], -world_gl[:, 2], world_gl[:, 1]])
    faces = accessor_array(gltf, binchunk, prim["indices"]).reshape(-1, 3).astype(np.int64)
    return enu, faces, gltf


def trimesh_glb_world(path):
    scene = trimesh.load(path, process=False)
    assert isinstance(scene, trimesh.Scene)
    geom = scene.to_geometry() if hasattr(scene, "to_geometry") else scene.dump(concatenate=True)
    return np.asarray(geom.vertices, dtype=np.float64), np.asarray(geom.faces, dtype=np.int64)


def no_temp_files(folder, expected):
    assert sorted(os.listdir(folder)) == sorted(expected)


# ---------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("fmt, ascii_ply", [("ply", False), ("ply", True), ("obj", False)])
def test_ply_obj_round_trip_exact(tmp_path, fmt, ascii_ply, with_normals):
    p, faces = small_mesh()
    p = p + np.array([1e-7, -3.3e-9, 0.123456789012345])  # digits a short format would lose
    normals = vertex_normals(p, faces) if with_normals else None
    out = tmp_path / f"m.{fmt}"
    assert write_mesh(out, p, faces, normals=normals, ascii_ply=ascii_ply, crs=UTM33) == fmt
    tm = trimesh.load(out, process=False)
    assert len(tm.vertices) == len(p) and len(tm.faces) == len(faces)
    np.testing.assert_array_equal(np.asarray(tm.vertices), p)
    np.testing.assert_array_equal(np.asarray(tm.faces), faces)
    mm = meshio.read(out)
    np.testing.assert_array_equal(mm.points, p)
    np.testing.assert_array_equal(mm.cells_dict["triangle"], faces)
    if with_normals:
        if fmt == "ply":
            got = np.column_stack([mm.point_data[k] for k in ("nx", "ny", "nz")])
            np.testing.assert_array_equal(got, normals.astype(np.float32))
        else:
            np.testing.assert_array_equal(mm.point_data["obj:vn"], normals)


def test_ply_header_and_comments(tmp_path):
    p, faces = small_mesh()
    data = encode_ply(p, faces, crs=UTM33, extras={"stage": "final"})
    header = data[:data.index(b"end_header\n")].decode("ascii").splitlines()
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0"
    assert "comment generator heightmesh" in header
    crs_lines = [h for h in header if h.startswith("comment crs")]
    # the form QGIS/MDAL read: "comment crs: <WKT>", with the colon
    assert len(crs_lines) == 1 and crs_lines[0].startswith("comment crs: ")
    assert CRS.from_wkt(crs_lines[0][len("comment crs: "):]).to_epsg() == 32633
    origin = [h for h in header if h.startswith("comment origin ")][0].split()[2:]
    np.testing.assert_array_equal([float(v) for v in origin], (p.min(0) + p.max(0)) / 2)
    assert "property double x" in header and "property list uchar uint32 vertex_indices" in header
    assert any(h.startswith("comment extras ") and '"stage":"final"' in h for h in header)
    # body size: 24 bytes per vertex, 13 per face
    body = data[data.index(b"end_header\n") + len(b"end_header\n"):]
    assert len(body) == 24 * len(p) + 13 * len(faces)
    ascii_data = encode_ply(p, faces, ascii=True)
    assert b"format ascii 1.0" in ascii_data and b"comment crs: none" in ascii_data


def test_obj_layout(tmp_path):
    p, faces = small_mesh()
    text = encode_obj(p, faces, normals=vertex_normals(p, faces), crs=UTM33).decode("ascii")
    lines = text.splitlines()
    assert lines[0].startswith("# ")
    assert any(line.startswith("# crs: ") and "32633" in line for line in lines)
    v = [line for line in lines if line.startswith("v ")]
    vn = [line for line in lines if line.startswith("vn ")]
    f = [line for line in lines if line.startswith("f ")]
    assert len(v) == len(p) == len(vn) and len(f) == len(faces)
    a, b, c = faces[0] + 1
    assert f[0] == f"f {a}//{a} {b}//{b} {c}//{c}"
    first = v[0].split()[1:]
    assert [float(s) for s in first] == p[0].tolist()
    # comments precede all geometry
    assert max(i for i, line in enumerate(lines) if line.startswith("#")) < lines.index(v[0])


def test_glb_trimesh_round_trip(tmp_path):
    p, faces, *_ = georef_mesh(21, 17)
    out = tmp_path / "m.glb"
    write_mesh(out, p, faces, crs=UTM33)
    verts_gl, got_faces = trimesh_glb_world(out)
    assert len(verts_gl) == len(p)
    np.testing.assert_array_equal(got_faces, faces)
    enu = np.column_stack([verts_gl[:, 0], -verts_gl[:, 2], verts_gl[:, 1]])
    assert np.abs(enu - p).max() <= 1e-3


# ---------------------------------------------------------------------------- coordinates

def test_contract_coordinates_glb_and_ply(tmp_path):
    """10 km raster at E 500 000, N 5 000 000: every vertex within 1 mm (C2.2)."""
    p, faces, fr, v, t = georef_mesh(101, 101)
    # positions are the pixel centres T·(col + 0.5, row + 0.5) and the sample heights
    centres = np.array([t @ (c + 0.5, r + 0.5) for r, c in v])
    np.testing.assert_array_equal(p[:, :2], centres)
    np.testing.assert_array_equal(p[:, 2], terrain(101, 101).ravel())
    assert abs(p[:, 0].mean() - 500_000.0) < 1e-6 and abs(p[:, 1].mean() - 5_000_000.0) < 1e-6
    assert p[:, 0].max() - p[:, 0].min() == 10_000.0

    glb = tmp_path / "dem.glb"
    ply = tmp_path / "dem.ply"
    write_mesh(glb, p, faces, crs=fr.output_crs)
    write_mesh(ply, p, faces, crs=fr.output_crs)

    enu, gfaces, gltf = glb_world_enu(glb.read_bytes())
    assert np.abs(enu - p).max() <= 1e-3
    np.testing.assert_array_equal(gfaces, faces)
    # the origin: bounding-box centre, in the node translation (glTF frame) and in extras (ENU)
    origin = (p.min(0) + p.max(0)) / 2
    extras = gltf["asset"]["extras"]
    assert extras["origin"] == origin.tolist()
    assert gltf["nodes"][0]["translation"] == [origin[0], origin[2], -origin[1]]
    assert CRS.from_wkt(extras["crs"]).to_epsg() == 32633
    # without the origin shift float32 would be ~0.5 m coarse at N 5 000 000
    assert np.spacing(np.float32(5_000_000.0)) >= 0.5

    mm = meshio.read(ply)
    np.testing.assert_array_equal(mm.points, p)
    tm = trimesh.load(ply, process=False)
    np.testing.assert_array_equal(np.asarray(tm.vertices), p)


@pytest.mark.parametrize(
    "transform",
    [
        Affine.translation(400_000.0, 6_000_000.0) @ Affine.rotation(33.0) @ Affine.scale(20.0, -20.0),
        Affine(20.0, 0.0, 400_000.0, 0.0, 20.0, 6_000_000.0),  # south-up
    ],
    ids=["rotated", "south-up"],
)
def test_normals_point_up_after_writer(tmp_path, transform):
    p, faces, fr, v, t = georef_mesh(15, 12, transform=transform)
    assert fr.mirrored is (transform.e > 0)
    centres = np.array([t @ (c + 0.5, r + 0.5) for r, c in v])
    np.testing.assert_allclose(p[:, :2], centres, rtol=0, atol=1e-8)
    for fmt in ("ply", "obj", "glb"):
        out = tmp_path / f"m.{fmt}"
        write_mesh(out, p, faces, normals=vertex_normals(p, faces))
        if fmt == "glb":
            verts, f = trimesh_glb_world(out)
            fn = trimesh.triangles.normals(verts[f])[0]
            assert np.all(fn[:, 1] > 0)  # +Y up in glTF
            # the highest vertex has the largest Y (C2.3)
            assert np.argmax(verts[:, 1]) == np.argmax(p[:, 2])
        else:
            tm = trimesh.load(out, process=False)
            assert np.all(tm.face_normals[:, 2] > 0)  # +Z up in ENU
    vn = vertex_normals(p, faces)
    assert np.all(vn[:, 2] > 0)


def test_glb_normals_are_axis_swapped():
    p, faces = small_mesh()
    n = vertex_normals(p, faces)
    _, _, binchunk, gltf = parse_glb(encode_glb(p, faces, normals=n))
    prim = gltf["meshes"][0]["primitives"][0]
    gn = accessor_array(gltf, binchunk, prim["attributes"]["NORMAL"]).astype(np.float64)
    np.testing.assert_allclose(gn, np.column_stack([n[:, 0], n[:, 2], -n[:, 1]]), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(gn, axis=1), 1.0, atol=1e-6)


# ---------------------------------------------------------------------------- GLB structure

@pytest.mark.parametrize("with_normals", [False, True])
def test_glb_structure(tmp_path, with_normals):
    p, faces, *_ = georef_mesh(13, 9)
    out = tmp_path / "m.glb"
    write_mesh(out, p, faces, normals=vertex_normals(p, faces) if with_normals else None,
               crs=UTM33, generator="heightmesh 0.1.0", extras={"levels": 3})
    data = out.read_bytes()
    length, jbytes, binchunk, gltf = parse_glb(data)
    assert length == len(data) == os.path.getsize(out) and len(data) % 4 == 0
    assert len(jbytes) % 4 == 0 and len(binchunk) % 4 == 0
    text = json.dumps(gltf, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
    assert jbytes[:len(text)] == text and set(jbytes[len(text):]) <= {0x20}  # space padding
    assert len(jbytes) - len(text) < 4
    end = max(v["byteOffset"] + v["byteLength"] for v in gltf["bufferViews"])
    assert set(binchunk[end:]) <= {0} and len(binchunk) - end < 4  # zero padding
    assert gltf["asset"]["version"] == "2.0" and gltf["asset"]["generator"] == "heightmesh 0.1.0"
    assert gltf["asset"]["extras"]["levels"] == 3
    assert gltf["buffers"] == [{"byteLength": len(binchunk)}]
    assert len(gltf["meshes"]) == 1 and len(gltf["nodes"]) == 1
    for view in gltf["bufferViews"]:
        assert view["byteOffset"] % 4 == 0
        assert view["byteOffset"] + view["byteLength"] <= len(binchunk)
    prim = gltf["meshes"][0]["primitives"][0]
    assert ("NORMAL" in prim["attributes"]) is with_normals
    pos_acc = gltf["accessors"][prim["attributes"]["POSITION"]]
    pos = accessor_array(gltf, binchunk, prim["attributes"]["POSITION"])
    assert pos.dtype == np.dtype("<f4") and np.all(np.isfinite(pos))
    # min/max exactly the float32 data's (C2.5)
    assert pos_acc["min"] == [float(x) for x in pos.min(axis=0)]
    assert pos_acc["max"] == [float(x) for x in pos.max(axis=0)]
    assert np.array_equal(np.float32(pos_acc["min"]), pos.min(axis=0))
    # local positions are centred on the bounding box
    assert np.allclose(pos.min(axis=0), -pos.max(axis=0), atol=1e-3)
    idx = accessor_array(gltf, binchunk, prim["indices"])
    assert gltf["accessors"][prim["indices"]]["componentType"] == 5123
    assert idx.size == faces.size and idx.max() < len(p)
    # JSON keys sorted, valid strict JSON
    assert json.loads(jbytes.decode("ascii")) == gltf
    assert jbytes.rstrip(b" ").decode("ascii") == json.dumps(
        gltf, sort_keys=True, separators=(",", ":"), allow_nan=False)


@pytest.mark.parametrize("nv, ctype", [(65_535, 5123), (65_536, 5125)])
def test_glb_index_type_switch(nv, ctype):
    rows, cols = {65_535: (255, 257), 65_536: (256, 256)}[nv]
    p, faces, *_ = georef_mesh(rows, cols)
    assert len(p) == nv
    data = encode_glb(p, faces)
    _, _, binchunk, gltf = parse_glb(data)
    prim = gltf["meshes"][0]["primitives"][0]
    assert gltf["accessors"][prim["indices"]]["componentType"] == ctype
    idx = accessor_array(gltf, binchunk, prim["indices"])
    np.testing.assert_array_equal(idx.reshape(-1, 3), faces)
    restart = {5123: 0xFFFF, 5125: 0xFFFFFFFF}[ctype]
    assert not np.any(idx == restart)
    assert idx.max() == nv - 1


def test_glb_rejects_nan_and_empty():
    p, faces = small_mesh()
    bad = p.copy()
    bad[3, 2] = np.nan
    for enc in (encode_glb, encode_ply, encode_obj):
        with pytest.raises(ValueError, match="NaN"):
            enc(bad, faces)
    inf = p.copy()
    inf[0, 0] = np.inf
    with pytest.raises(ValueError):
        encode_glb(inf, faces)
    with pytest.raises(ValueError, match="empty"):
        encode_glb(p, np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="indices"):
        encode_glb(p, faces + len(p))
    with pytest.raises(ValueError):
        encode_glb(p, faces, extras={"x": float("nan")})


# ---------------------------------------------------------------------------- validator

needs_validator = pytest.mark.skipif(gltf_validator_missing() is not None,
                                     reason=str(gltf_validator_missing()))


def run_validator(path):
    return run_gltf_validator(path)[1]


@needs_validator
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("nv", [65_535, 65_536])
def test_gltf_validator_clean(tmp_path, nv, with_normals):
    rows, cols = {65_535: (255, 257), 65_536: (256, 256)}[nv]
    p, faces, *_ = georef_mesh(rows, cols)
    out = tmp_path / "m.glb"
    write_mesh(out, p, faces, normals=vertex_normals(p, faces) if with_normals else None,
               crs=UTM33, generator="heightmesh test")
    report = run_validator(out)
    issues = report["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
    assert report["info"]["totalVertexCount"] == nv
    assert report["info"]["totalTriangleCount"] == len(faces)
    _, _, _, gltf = parse_glb(out.read_bytes())
    prim = gltf["meshes"][0]["primitives"][0]
    assert gltf["accessors"][prim["indices"]]["componentType"] == (5123 if nv <= 65_535 else 5125)


@needs_validator
@pytest.mark.parametrize("with_normals", [False, True])
def test_gltf_text_file_is_valid_and_the_same_document(tmp_path, with_normals):
    """.gltf: the GLB's document as JSON, the buffer a base64 data URI (one file)."""
    p, faces, *_ = georef_mesh(40, 57)
    nrm = vertex_normals(p, faces) if with_normals else None
    glb, gltf_path = tmp_path / "m.glb", tmp_path / "m.gltf"
    assert write_mesh(glb, p, faces, normals=nrm, crs=UTM33) == "glb"
    assert write_mesh(gltf_path, p, faces, normals=nrm, crs=UTM33) == "gltf"
    report = run_validator(gltf_path)
    issues = report["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
    assert report["info"]["totalTriangleCount"] == len(faces)
    doc = json.loads(gltf_path.read_text(encoding="ascii"))
    _, _, bin_chunk, from_glb = parse_glb(glb.read_bytes())
    uri = doc["buffers"][0].pop("uri")
    assert uri.startswith("data:application/octet-stream;base64,")
    import base64

    assert base64.b64decode(uri.split(",", 1)[1]) == bin_chunk
    assert doc == from_glb
    # trimesh reads it to the same world positions as the GLB
    a, fa = trimesh_glb_world(glb)
    b, fb = trimesh_glb_world(gltf_path)
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(a, b)


@needs_validator
def test_gltf_validator_flags_degenerate_as_error(tmp_path):
    """The script keeps degenerate triangles an error, so the check has teeth."""
    p, faces = small_mesh()
    bad = faces.copy()
    bad[0] = [bad[0][0], bad[0][0], bad[0][1]]
    out = tmp_path / "bad.glb"
    write_mesh(out, p, bad)
    report = run_validator(out)
    codes = {m["code"] for m in report["issues"]["messages"]}
    assert report["issues"]["numErrors"] >= 1
    assert "ACCESSOR_INDEX_TRIANGLE_DEGENERATE" in codes


@needs_validator
@pytest.mark.parametrize("transform", [
    Affine(0.001, 0.0, 10.475, 0.0, -0.001, 45.525),
    Affine(0.001, 0.0, 10.475, 0.0, 0.001, 45.475),
], ids=["north-up", "south-up"])
def test_gltf_validator_geographic(tmp_path, transform):
    f = HeightField.from_array(terrain(31, 29), transform=transform,
                               crs=CRS.from_epsg(4326).to_wkt())
    fr = output_frame(f)
    p = mesh_positions(fr, grid_vertices(31, 29), f.z)
    faces = orient_faces(grid_faces(31, 29), fr)
    out = tmp_path / "geo.glb"
    write_mesh(out, p, faces, normals=vertex_normals(p, faces), crs=fr.output_crs)
    issues = run_validator(out)["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
    verts, gf = trimesh_glb_world(out)
    assert np.all(trimesh.triangles.normals(verts[gf])[0][:, 1] > 0)


# ---------------------------------------------------------------------------- normals

def test_vertex_normals_plane_and_weighting():
    # a tilted plane z = 0.5 x + 0.25 y: every normal is the plane's
    r, c = np.mgrid[0:5, 0:6]
    x, y = c.ravel() * 2.0, (4 - r.ravel()) * 3.0
    p = np.column_stack([x, y, 0.5 * x + 0.25 * y])
    faces = grid_faces(5, 6)
    n = vertex_normals(p, faces)
    want = np.array([-0.5, -0.25, 1.0]) / np.linalg.norm([-0.5, -0.25, 1.0])
    np.testing.assert_allclose(n, np.tile(want, (len(p), 1)), atol=1e-12)
    # area weighting: a big flat face and a small steep one share vertex 0
    p2 = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [-1, 0, 0], [0, -1, 1.0]], dtype=float)
    f2 = np.array([[0, 1, 2], [0, 3, 4]])
    n2 = vertex_normals(p2, f2)
    c1 = np.cross(p2[1] - p2[0], p2[2] - p2[0])
    c2 = np.cross(p2[3] - p2[0], p2[4] - p2[0])
    np.testing.assert_allclose(n2[0], (c1 + c2) / np.linalg.norm(c1 + c2), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-12)


def test_vertex_normals_isolated_vertex_points_up():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5.0]])
    n = vertex_normals(p, np.array([[0, 1, 2]]))
    np.testing.assert_array_equal(n[3], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(n[0], [0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------- formats

def test_format_from_suffix_and_unknown(tmp_path):
    p, faces = small_mesh()
    assert write_mesh(tmp_path / "A.GLB", p, faces) == "glb"
    assert (tmp_path / "A.GLB").read_bytes()[:4] == b"glTF"
    assert write_mesh(tmp_path / "noext", p, faces, fmt="ply") == "ply"
    assert (tmp_path / "noext").read_bytes()[:4] == b"ply\n"
    with pytest.raises(ValueError) as info:
        write_mesh(tmp_path / "m.stl", p, faces)
    msg = str(info.value)
    assert "glb" in msg and "obj" in msg and "ply" in msg
    assert not (tmp_path / "m.stl").exists()
    with pytest.raises(ValueError, match="supported"):
        write_mesh(tmp_path / "m.glb", p, faces, fmt="fbx")


def test_write_to_stdout(capsysbinary):
    p, faces = small_mesh()
    write_mesh("-", p, faces, fmt="obj")
    assert capsysbinary.readouterr().out == encode_obj(p, faces)
    with pytest.raises(ValueError, match="format"):
        write_mesh("-", p, faces)


# ---------------------------------------------------------------------------- determinism

def test_deterministic_bytes(tmp_path):
    p, faces = small_mesh()
    n = vertex_normals(p, faces)
    for enc, kw in ((encode_glb, {}), (encode_ply, {}), (encode_ply, {"ascii": True}),
                    (encode_obj, {})):
        a = enc(p, faces, normals=n, crs=UTM33, extras={"b": 1, "a": [1.5, None]}, **kw)
        b = enc(p.copy(), faces.copy(), normals=n.copy(), crs=UTM33,
                extras={"a": [1.5, None], "b": 1}, **kw)
        assert a == b
    for name in ("x.glb", "x.ply", "x.obj"):
        write_mesh(tmp_path / ("1" + name), p, faces, crs=UTM33)
        write_mesh(tmp_path / ("2" + name), p, faces, crs=UTM33)
        assert (tmp_path / ("1" + name)).read_bytes() == (tmp_path / ("2" + name)).read_bytes()


# ---------------------------------------------------------------------------- atomic writes

OLD = b"old contents that must survive\n"


@pytest.mark.parametrize("exc", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_failed_write_leaves_old_file(tmp_path, monkeypatch, exc):
    p, faces, *_ = georef_mesh(60, 60)
    target = tmp_path / "m.ply"
    target.write_bytes(OLD)
    calls = []

    def flaky(fd, view):
        calls.append(len(view))
        if len(calls) > 1:
            raise exc
        return os.write(fd, view[: len(view) // 2])  # a short write, then the failure

    monkeypatch.setattr(outputs, "_CHUNK", 4096)
    monkeypatch.setattr(outputs, "_write_chunk", flaky)
    expected = OutputError if isinstance(exc, OSError) else KeyboardInterrupt
    with pytest.raises(expected) as info:
        write_mesh(target, p, faces)
    assert len(calls) == 2  # it failed midway, after writing something
    assert target.read_bytes() == OLD
    no_temp_files(tmp_path, ["m.ply"])
    if expected is OutputError:
        assert str(info.value).startswith(f"{target}: ")
        assert "\n" not in str(info.value)


@pytest.mark.parametrize("where", ["fsync", "replace"])
def test_failure_before_rename_leaves_old_file(tmp_path, monkeypatch, where):
    p, faces = small_mesh()
    target = tmp_path / "m.glb"
    target.write_bytes(OLD)

    def boom(*a, **k):
        raise KeyboardInterrupt if where == "replace" else OSError(5, "Input/output error")

    monkeypatch.setattr(writers.os, where, boom)
    with pytest.raises((OutputError, KeyboardInterrupt)):
        write_mesh(target, p, faces)
    monkeypatch.undo()
    assert target.read_bytes() == OLD
    no_temp_files(tmp_path, ["m.glb"])


def test_success_replaces_file_and_leaves_no_temp(tmp_path):
    p, faces = small_mesh()
    target = tmp_path / "m.obj"
    target.write_bytes(OLD)
    write_mesh(target, p, faces)
    assert target.read_bytes() == encode_obj(p, faces)
    no_temp_files(tmp_path, ["m.obj"])


def test_missing_folder_is_output_error(tmp_path):
    p, faces = small_mesh()
    target = tmp_path / "nope" / "m.glb"
    with pytest.raises(OutputError) as info:
        write_mesh(target, p, faces)
    assert str(info.value).startswith(f"{target}: ")
    assert info.value.exit_code == 4
    assert not (tmp_path / "nope").exists()


def test_target_is_directory_is_output_error(tmp_path):
    p, faces = small_mesh()
    (tmp_path / "d.glb").mkdir()
    with pytest.raises(OutputError, match="directory"):
        write_mesh(tmp_path / "d.glb", p, faces)
    no_temp_files(tmp_path, ["d.glb"])


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0,
                    reason="root can write into a read-only folder")
def test_unwritable_folder_is_output_error(tmp_path):
    p, faces = small_mesh()
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(OutputError) as info:
            write_mesh(folder / "m.glb", p, faces)
        assert str(info.value).startswith(f"{folder / 'm.glb'}: ")
        assert os.listdir(folder) == []
    finally:
        folder.chmod(0o755)


def test_unwritable_folder_simulated(tmp_path, monkeypatch):
    """mkstemp failing (as in a read-only folder, even for root) → OutputError."""
    p, faces = small_mesh()

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", denied)
    with pytest.raises(OutputError, match="Permission denied"):
        write_mesh(tmp_path / "m.glb", p, faces)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077, 0o002])
def test_mode_follows_umask(tmp_path, umask):
    p, faces = small_mesh()
    target = tmp_path / "m.ply"
    target.write_bytes(OLD)
    target.chmod(0o600)
    old = os.umask(umask)
    try:
        write_mesh(target, p, faces)
        write_mesh(tmp_path / "new.glb", p, faces)
    finally:
        os.umask(old)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    assert stat.S_IMODE((tmp_path / "new.glb").stat().st_mode) == 0o666 & ~umask


# ---------------------------------------------------------------------------- hypothesis

@st.composite
def meshes(draw):
    n = draw(st.integers(min_value=3, max_value=25))
    pos = draw(arrays(np.float64, (n, 3),
                      elements=st.floats(allow_nan=False, allow_infinity=False, width=64)))
    m = draw(st.integers(min_value=1, max_value=30))
    extra = draw(arrays(np.int64, (m, 3), elements=st.integers(min_value=0, max_value=n - 1)))
    # every vertex in some face (trimesh's OBJ reader drops unreferenced vertices)
    cover = np.array([[i % n, (i + 1) % n, (i + 2) % n] for i in range(0, n, 3)], dtype=np.int64)
    return pos, np.concatenate([cover, extra])


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mesh=meshes(), ascii_ply=st.booleans())
def test_hypothesis_ply_obj_round_trip(tmp_path, mesh, ascii_ply):
    pos, faces = mesh
    for fmt in ("ply", "obj"):
        out = tmp_path / f"h.{fmt}"
        write_mesh(out, pos, faces, ascii_ply=ascii_ply)
        mm = meshio.read(out)
        np.testing.assert_array_equal(mm.points, pos)
        np.testing.assert_array_equal(mm.cells_dict["triangle"], faces)
        tm = trimesh.load(out, process=False)
        np.testing.assert_array_equal(np.asarray(tm.vertices), pos)
        np.testing.assert_array_equal(np.asarray(tm.faces), faces)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(mesh=meshes())
def test_hypothesis_glb_round_trip(mesh):
    pos, faces = mesh
    # keep coordinates in a realistic range so float32 local positions can hold them
    pos = np.clip(pos, -1e7, 1e7)
    data = encode_glb(pos, faces)
    enu, gfaces, gltf = glb_world_enu(data)
    np.testing.assert_array_equal(gfaces, faces)
    extent = np.ptp(pos, axis=0).max()
    # float32 rounding of the centred positions, then float64 re-addition of the origin
    assert np.abs(enu - pos).max() <= max(extent, 1.0) * 2 ** -23 + np.abs(pos).max() * 2 ** -52 * 4
    prim = gltf["meshes"][0]["primitives"][0]
    acc = gltf["accessors"][prim["attributes"]["POSITION"]]
    local = accessor_array(gltf, parse_glb(data)[2], prim["attributes"]["POSITION"])
    assert acc["min"] == [float(v) for v in local.min(axis=0)]
    assert acc["max"] == [float(v) for v in local.max(axis=0)]
