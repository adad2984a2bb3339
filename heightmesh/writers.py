"""Mesh writers: GLB (glTF 2.0), PLY and OBJ, written atomically.

Inputs everywhere: ``positions`` (n, 3) float64 in (E, N, U) of the output frame, and
``faces`` (m, 3) integer, counter-clockwise seen from above (already oriented).

- GLB: +Y up, (E, N, U) → (E, U, −N); the bounding-box centre of the positions (float64)
  is subtracted and stored as the root node's ``translation``; positions float32.
- PLY: x y z as double (binary little-endian, or ASCII), faces ``uchar uint32``.
- OBJ: coordinates printed with ``repr`` (round-trips doubles), 1-based faces.

The encoders are pure (same input → same bytes); :func:`write_mesh` encodes first and
then writes through :func:`atomic_write_bytes`.
"""
from __future__ import annotations

import json
import os
import struct
from typing import Any

import numpy as np


__all__ = [
    "FORMATS",
    "format_for_path",
    "write_mesh",
    "encode_glb",
    "encode_gltf",
    "encode_glb_meshes",
    "encode_ply",
    "encode_obj",
    "encode_mesh",
    "vertex_normals",
    "atomic_write_bytes",
]

FORMATS = ("glb", "gltf", "obj", "ply")

_UNSIGNED_SHORT = 5123
_UNSIGNED_INT = 5125
_FLOAT = 5126
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_TRIANGLES = 4
_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A  # "JSON"
_CHUNK_BIN = 0x004E4942  # "BIN\0"


# --------------------------------------------------------------------------- checks

def _check_mesh(positions, faces, normals=None):
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions contain NaN or infinite values")
    f = np.asarray(faces)
    if f.size == 0:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise ValueError("faces must hold integer vertex indices")
    f = f.astype(np.int64, copy=False)
    if f.size and (f.min() < 0 or f.max() >= len(p)):
        raise ValueError(
            f"face indices must lie in [0, {len(p) - 1}], found {int(f.min())}..{int(f.max())}"
        )
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != p.shape:
            raise ValueError(f"normals must have shape {p.shape}, got {n.shape}")
        if not np.all(np.isfinite(n)):
            raise ValueError("normals contain NaN or infinite values")
    return p, f, n


def _bbox_origin(p: np.ndarray) -> np.ndarray:
    if len(p) == 0:
        return np.zeros(3, dtype=np.float64)
    # halves first: exact, and no overflow for coordinates near the float64 limit
    return p.min(axis=0) * 0.5 + p.max(axis=0) * 0.5


def _json_default(obj):
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _dumps(obj) -> str:
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False,
                          ensure_ascii=True, default=_json_default)
    except ValueError as exc:
        raise ValueError(f"mesh metadata is not valid JSON: {exc}") from None


def _one_line(text: str | None) -> str:
    """Text for a PLY/OBJ comment: one line, ASCII (other characters, such as the degree
    signs in a WKT's usage notes, become \\uXXXX escapes), "none" for None."""
    if text is None:
        return "none"
    s = " ".join(str(text).split())
    s = s.encode("ascii", "backslashreplace").decode("ascii")
    return s if s else "none"


def _meta(p, crs, extras) -> dict:
    """The CRS / origin / extras dict every format carries."""
    origin = _bbox_origin(p)
    meta: dict[str, Any] = {}
    if extras:
        meta.update(extras)
    meta["crs"] = crs if crs else None
    meta["origin"] = [float(v) + 0.0 for v in origin]
    return meta


# --------------------------------------------------------------------------- normals

def vertex_normals(positions, faces) -> np.ndarray:
    """(n, 3) float64 unit vertex normals, area-weighted (the sum of each incident face's
    unnormalised cross product). A vertex in no face (or only in zero-area faces) gets
    (0, 0, 1), straight up."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    acc = np.zeros_like(p)
    if len(f):
        a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
        u, w = b - a, c - a
        fn = np.empty_like(u)  # u × w, |fn| = 2 · area
        fn[:, 0] = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
        fn[:, 1] = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
        fn[:, 2] = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
        idx = f.reshape(-1)
        for axis in range(3):
            w = np.repeat(fn[:, axis], 3)
            acc[:, axis] = np.bincount(idx, weights=w, minlength=len(p))
    length = np.linalg.norm(acc, axis=1)
    out = np.empty_like(p)
    ok = length > 0
    out[ok] = acc[ok] / length[ok, None]
    out[~ok] = (0.0, 0.0, 1.0)
    return out


# --------------------------------------------------------------------------- GLB

def _pad4(data: bytes, fill: bytes) -> bytes:
    rem = (-len(data)) % 4
    return data + fill * rem


def _glb_container(gltf: dict, bin_chunk: bytes) -> bytes:
    """The GLB framing: 12-byte header, JSON chunk (space-padded), BIN chunk."""
    json_chunk = _pad4(_dumps(gltf).encode("ascii"), b" ")
    total = 12 + 8 + len(json_chunk) + 8 + len(bin_chunk)
    return b"".join([
        struct.pack("<III", _GLB_MAGIC, 2, total),
        struct.pack("<II", len(json_chunk), _CHUNK_JSON), json_chunk,
        struct.pack("<II", len(bin_chunk), _CHUNK_BIN), bin_chunk,
    ])


def encode_glb(positions, faces, *, normals=None, crs=None, generator="heightmesh",
               extras=None) -> bytes:
    """A binary glTF 2.0 file: one buffer, one mesh, one node (translated to the origin)."""
    return _glb_container(*_gltf_document(positions, faces, normals, crs, generator, extras))


def encode_gltf(positions, faces, *, normals=None, crs=None, generator="heightmesh",
                extras=None) -> bytes:
    """The same glTF 2.0 document as :func:`encode_glb`, as JSON text with the buffer
    embedded as a base64 data URI: one self-contained file (one Make target, one
    atomic write) that text tools and viewers read, at 4/3 the size of the GLB."""
    import base64

    gltf, bin_chunk = _gltf_document(positions, faces, normals, crs, generator, extras)
    gltf["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                 + base64.b64encode(bin_chunk).decode("ascii"))
    return (_dumps(gltf) + "\n").encode("ascii")


def encode_glb_meshes(meshes, *, crs=None, generator="heightmesh", extras=None,
                      material=None) -> bytes:
    """A GLB holding several named meshes (each ``(name, positions, faces)`` or
    ``(name, positions, faces, normals)``, positions in (E, N, U)), one node per mesh.

    They share one origin, the bounding-box centre of all their positions, so a
    consumer can tell them apart (a 3D Tiles surface and its ``skirt``) and still
    place them together. ``material``: an optional glTF material every mesh uses.
    """
    checked = []
    for item in meshes:
        name, positions, faces = item[0], item[1], item[2]
        p, f, n = _check_mesh(positions, faces, item[3] if len(item) > 3 else None)
        if len(f) == 0:
            raise ValueError(f"a glTF mesh needs at least one triangle (mesh {name!r} is empty)")
        checked.append((str(name), p, f, n))
    if not checked:
        raise ValueError("a glTF file needs at least one mesh")
    allp = np.concatenate([c[1] for c in checked])
    meta = _meta(allp, crs, extras)
    origin = _bbox_origin(allp)
    views, accessors, blobs, gl_meshes, nodes = [], [], [], [], []
    for name, p, f, n in checked:
        prim = _add_primitive(views, accessors, blobs, p - origin, f, n)
        if material is not None:
            prim["material"] = 0
        gl_meshes.append({"name": name, "primitives": [prim]})
        nodes.append({"mesh": len(gl_meshes) - 1, "translation": _gl_translation(origin)})
    bin_chunk = b"".join(blobs)
    gltf = {
        "asset": {"version": "2.0", "generator": str(generator), "extras": meta},
        "scene": 0,
        "scenes": [{"nodes": list(range(len(nodes)))}],
        "nodes": nodes,
        "meshes": gl_meshes,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(bin_chunk)}],
    }
    if material is not None:
        gltf["materials"] = [material]
    return _glb_container(gltf, bin_chunk)


def _gl_translation(origin) -> list[float]:
    """The origin (E, N, U) as a glTF node translation (E, U, −N), no negative zeros."""
    return [float(origin[0]) + 0.0, float(origin[2]) + 0.0, float(-origin[1]) + 0.0]


def _add_primitive(views, accessors, blobs, local, f, n) -> dict:
    """Append one triangle primitive's positions (``local``: (E, N, U) less the
    origin, float64), optional normals and indices to the buffer being built;
    returns the primitive. Every blob appended is a multiple of 4 bytes long."""
    nv = len(local)
    if nv > 0xFFFFFFFE:
        raise ValueError(f"too many vertices for glTF indices: {nv}")
    offset = sum(len(b) for b in blobs)
    gl = np.empty_like(local)  # (E, N, U) -> (E, U, -N)
    gl[:, 0] = local[:, 0]
    gl[:, 1] = local[:, 2]
    gl[:, 2] = -local[:, 1]
    with np.errstate(over="ignore"):
        pos32 = (gl.astype(np.float32) + np.float32(0.0)).astype("<f4")  # no negative zeros
    if not np.all(np.isfinite(pos32)):
        raise ValueError("positions do not fit in float32 after removing the origin")

    # indices: the smallest type that never holds its own maximum (primitive restart)
    if nv <= 0xFFFF:
        idx = np.ascontiguousarray(f.reshape(-1).astype("<u2"))
        idx_type = _UNSIGNED_SHORT
    else:
        idx = np.ascontiguousarray(f.reshape(-1).astype("<u4"))
        idx_type = _UNSIGNED_INT

    blob = pos32.tobytes()  # 12·n: already a multiple of 4
    views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(blob),
                  "target": _ARRAY_BUFFER})
    accessors.append({
        "bufferView": len(views) - 1,
        "byteOffset": 0,
        "componentType": _FLOAT,
        "count": nv,
        "type": "VEC3",
        "min": [float(v) for v in pos32.min(axis=0)],
        "max": [float(v) for v in pos32.max(axis=0)],
    })
    attributes = {"POSITION": len(accessors) - 1}
    blobs.append(blob)
    offset += len(blob)

    if n is not None:
        ngl = np.empty_like(n)
        ngl[:, 0] = n[:, 0]
        ngl[:, 1] = n[:, 2]
        ngl[:, 2] = -n[:, 1]
        length = np.linalg.norm(ngl, axis=1)
        if np.any(length == 0):
            raise ValueError("normals must be non-zero")
        nrm32 = ((ngl / length[:, None]).astype(np.float32) + np.float32(0.0)).astype("<f4")
        blob = nrm32.tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(blob),
                      "target": _ARRAY_BUFFER})
        accessors.append({"bufferView": len(views) - 1, "byteOffset": 0, "componentType": _FLOAT,
                          "count": nv, "type": "VEC3"})
        attributes["NORMAL"] = len(accessors) - 1
        blobs.append(blob)
        offset += len(blob)

    blob = idx.tobytes()
    views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(blob),
                  "target": _ELEMENT_ARRAY_BUFFER})
    accessors.append({"bufferView": len(views) - 1, "byteOffset": 0, "componentType": idx_type,
                      "count": int(idx.size), "type": "SCALAR"})
    blobs.append(_pad4(blob, b"\x00"))
    return {"attributes": attributes, "indices": len(accessors) - 1, "mode": _TRIANGLES}


def _gltf_document(positions, faces, normals, crs, generator, extras):
    """(glTF JSON dict, binary buffer) shared by the .glb and .gltf encoders."""
    p, f, n = _check_mesh(positions, faces, normals)
    if len(f) == 0:
        raise ValueError("a glTF mesh needs at least one triangle (the mesh is empty)")
    meta = _meta(p, crs, extras)
    origin = _bbox_origin(p)
    views, accessors, blobs = [], [], []
    prim = _add_primitive(views, accessors, blobs, p - origin, f, n)
    bin_chunk = b"".join(blobs)
    gltf = {
        "asset": {"version": "2.0", "generator": str(generator), "extras": meta},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": _gl_translation(origin)}],
        "meshes": [{"primitives": [prim]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(bin_chunk)}],
    }
    return gltf, bin_chunk


# --------------------------------------------------------------------------- PLY

def _comment_lines(p, crs, generator, extras) -> list[str]:
    origin = _bbox_origin(p)
    lines = [
        f"generator {_one_line(generator)}",
        f"crs: {_one_line(crs)}",  # the form QGIS and MDAL read (with the colon)
        "origin " + " ".join(repr(float(v) + 0.0) for v in origin),
        "coordinates absolute (origin is the bounding-box centre, not subtracted)",
    ]
    if extras:
        lines.append("extras " + _dumps(extras))
    return lines


def _rows_text(template: str, arr: np.ndarray) -> str:
    """Each row of a 2-D array through a %-template ("v %r %r %r\\n": %r writes a float
    with repr, which round-trips a double; %d an integer). One C-level formatting pass,
    so a million rows stay fast."""
    arr = np.asarray(arr)
    if arr.size == 0:
        return ""
    return (template * arr.shape[0]) % tuple(arr.ravel().tolist())


def encode_ply(positions, faces, *, normals=None, ascii=False, crs=None,
               generator="heightmesh", extras=None) -> bytes:
    """A PLY file: double x y z, optional float nx ny nz, ``list uchar uint32`` faces."""
    p, f, n = _check_mesh(positions, faces, normals)
    if len(p) and len(p) - 1 > 0xFFFFFFFF:
        raise ValueError("too many vertices for uint32 PLY indices")
    head = ["ply", "format ascii 1.0" if ascii else "format binary_little_endian 1.0"]
    head += ["comment " + c for c in _comment_lines(p, crs, generator, extras)]
    head += [f"element vertex {len(p)}", "property double x", "property double y",
             "property double z"]
    if n is not None:
        head += ["property float nx", "property float ny", "property float nz"]
    head += [f"element face {len(f)}", "property list uchar uint32 vertex_indices",
             "end_header"]
    header = ("\n".join(head) + "\n").encode("ascii")

    if ascii:
        if n is not None:
            n32 = n.astype(np.float32).astype(np.float64)
            rows = np.concatenate([p, n32], axis=1)
        else:
            rows = p
        vfmt = " ".join(["%r"] * rows.shape[1]) + "\n"
        body = _rows_text(vfmt, rows + 0.0) + _rows_text("3 %d %d %d\n", f)
        return header + body.encode("ascii")

    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if n is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    vert = np.empty(len(p), dtype=fields)
    vert["x"], vert["y"], vert["z"] = p[:, 0], p[:, 1], p[:, 2]
    if n is not None:
        vert["nx"], vert["ny"], vert["nz"] = n[:, 0], n[:, 1], n[:, 2]
    face = np.empty(len(f), dtype=[("n", "u1"), ("v", "<u4", (3,))])
    face["n"] = 3
    face["v"] = f
    # one copy into the file's bytes (concatenating the parts made two more of them)
    return b"".join((header, vert.view(np.uint8), face.view(np.uint8)))


# --------------------------------------------------------------------------- OBJ

def encode_obj(positions, faces, *, normals=None, crs=None, generator="heightmesh",
               extras=None) -> bytes:
    """A Wavefront OBJ: ``v`` lines (repr doubles), ``vn`` lines, 1-based ``f`` lines."""
    p, f, n = _check_mesh(positions, faces, normals)
    parts = ["".join("# " + c + "\n" for c in _comment_lines(p, crs, generator, extras))]
    parts.append(_rows_text("v %r %r %r\n", p + 0.0))
    g = f + 1
    if n is not None:
        parts.append(_rows_text("vn %r %r %r\n", n + 0.0))
        parts.append(_rows_text("f %d//%d %d//%d %d//%d\n", np.repeat(g, 2, axis=1)))
    else:
        parts.append(_rows_text("f %d %d %d\n", g))
    return "".join(parts).encode("ascii")


# --------------------------------------------------------------------------- writing

def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`heightmesh.outputs.write_file`): a
    temporary file in the same folder, fsync'd, given the umask's default mode and moved
    over ``path``. On any failure (KeyboardInterrupt included) the temporary is removed
    and ``path`` is left as it was; OSErrors become :class:`OutputError`."""
    from .outputs import write_file

    write_file(path, data)


def format_for_path(path, fmt=None) -> str:
    """The output format: ``fmt`` if given, else from the file suffix."""
    if fmt is None:
        suffix = os.path.splitext(os.fspath(path))[1].lower().lstrip(".")
        fmt = suffix
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FORMATS:
        shown = fmt or "(no suffix)"
        raise ValueError(f"{os.fspath(path)}: unknown mesh format {shown!r}; "
                         f"supported: {', '.join(FORMATS)}")
    return fmt


# the format table: name (also the file suffix) -> encoder
ENCODERS = {"glb": encode_glb, "gltf": encode_gltf, "obj": encode_obj, "ply": encode_ply}
assert tuple(sorted(ENCODERS)) == FORMATS


def encode_mesh(fmt, positions, faces, *, normals=None, ascii_ply=False, crs=None,
                generator="heightmesh", extras=None) -> bytes:
    if fmt not in ENCODERS:
        raise ValueError(f"unknown mesh format {fmt!r}; supported: {', '.join(FORMATS)}")
    more = {"ascii": ascii_ply} if fmt == "ply" else {}
    return ENCODERS[fmt](positions, faces, normals=normals, crs=crs, generator=generator,
                         extras=extras, **more)


def write_mesh(path, positions, faces, *, fmt=None, normals=None, ascii_ply=False, crs=None,
               generator="heightmesh", extras=None) -> str:
    """Encode and write one mesh atomically; returns the format written.

    ``path`` "-" writes to stdout (then ``fmt`` is required). Raises ValueError for a bad
    mesh or format, :class:`OutputError` when the file cannot be written."""
    to_stdout = os.fspath(path) == "-"
    if to_stdout and fmt is None:
        raise ValueError("writing a mesh to stdout needs an explicit format; "
                         f"supported: {', '.join(FORMATS)}")
    fmt = format_for_path(path, fmt)
    data = encode_mesh(fmt, positions, faces, normals=normals, ascii_ply=ascii_ply, crs=crs,
                       generator=generator, extras=extras)
    if to_stdout:
        from .outputs import write_stdout

        write_stdout(data)
        return fmt
    atomic_write_bytes(path, data)
    return fmt


class PlacedMesh:
    """A grid mesh placed in the output frame, ready to be written in any format.

    Built once per mesh (:meth:`of`), so several outputs of one run share the
    placement (a projection, for a geographic raster) and the normals.
    """

    def __init__(self, positions, faces, crs=None, extras=None):
        self.positions = positions
        self.faces = faces
        self.crs = crs
        self.extras = extras
        self._normals = None

    @classmethod
    def of(cls, z, gm, frame, extras=None) -> "PlacedMesh":
        """``gm`` (a GridMesh) with heights from the 2-D array ``z``, in ``frame``."""
        from .coords import mesh_positions, orient_faces

        return cls(mesh_positions(frame, gm.vertices, z), orient_faces(gm.faces, frame),
                   crs=frame.output_crs, extras=extras)

    @property
    def normals(self) -> np.ndarray:
        if self._normals is None:
            self._normals = vertex_normals(self.positions, self.faces)
        return self._normals

    def encode(self, path, *, fmt=None, normals=False, ascii_ply=False) -> bytes:
        """The file's bytes, in the format of ``fmt`` or of ``path``'s suffix."""
        from . import __version__

        return encode_mesh(format_for_path(path, fmt), self.positions, self.faces,
                           normals=self.normals if normals else None, ascii_ply=ascii_ply,
                           crs=self.crs, generator=f"heightmesh {__version__}",
                           extras=self.extras)

    def write(self, path, *, fmt=None, normals=False, ascii_ply=False) -> str:
        from . import __version__

        return write_mesh(path, self.positions, self.faces, fmt=fmt,
                          normals=self.normals if normals else None, ascii_ply=ascii_ply,
                          crs=self.crs, generator=f"heightmesh {__version__}", extras=self.extras)
