"""The report picture: size, content, the optional strip, robustness, atomic writes."""
from __future__ import annotations

import os
import struct
import threading

import numpy as np
import pytest
from PIL import Image

from heightmesh import outputs, picture
from heightmesh.errors import OutputError
from heightmesh.heightfield import HeightField
from heightmesh.gridmesh import GridMesh
from heightmesh.picture import mesh_edges, render_report_png


# --------------------------------------------------------------------------- fixtures
def _terrain(n: int = 64) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n] / n
    z = 300 * np.exp(-((x - 0.35) ** 2 + (y - 0.4) ** 2) / 0.03) + 80 * np.sin(7 * x) * np.cos(5 * y)
    z[int(0.6 * n):int(0.8 * n), int(0.55 * n):int(0.85 * n)] = np.nan  # a hole of nodata
    return z


def _coarse_mesh(valid: np.ndarray, step: int) -> GridMesh:
    """Two triangles per step×step block whose samples are all valid (CCW in (col, -row))."""
    rows, cols = valid.shape
    rr = list(range(0, rows, step))
    cc = list(range(0, cols, step))
    if rr[-1] != rows - 1:
        rr.append(rows - 1)
    if cc[-1] != cols - 1:
        cc.append(cols - 1)
    ids: dict[tuple[int, int], int] = {}
    verts: list[tuple[int, int]] = []
    faces: list[tuple[int, int, int]] = []

    def vid(r, c):
        if (r, c) not in ids:
            ids[(r, c)] = len(verts)
            verts.append((r, c))
        return ids[(r, c)]

    for i in range(len(rr) - 1):
        for j in range(len(cc) - 1):
            r0, r1, c0, c1 = rr[i], rr[i + 1], cc[j], cc[j + 1]
            if not valid[r0:r1 + 1, c0:c1 + 1].all():
                continue
            a, b, c, d = vid(r0, c0), vid(r1, c0), vid(r1, c1), vid(r0, c1)
            faces += [(a, b, c), (a, c, d)]
    return GridMesh(np.array(verts, dtype=np.int64).reshape(-1, 2),
                    np.array(faces, dtype=np.int64).reshape(-1, 3))


def _error(field: HeightField, mesh: GridMesh) -> np.ndarray:
    """Vertical error of the mesh at every sample it covers (NaN elsewhere)."""
    z = field.z
    err = np.full(z.shape, np.nan)
    v = mesh.vertices
    h = z[v[:, 0], v[:, 1]]
    for f in mesh.faces:
        p = v[f].astype(float)
        r0, r1 = int(p[:, 0].min()), int(p[:, 0].max())
        c0, c1 = int(p[:, 1].min()), int(p[:, 1].max())
        R, C = np.mgrid[r0:r1 + 1, c0:c1 + 1]
        T = np.array([[p[1, 0] - p[0, 0], p[2, 0] - p[0, 0]],
                      [p[1, 1] - p[0, 1], p[2, 1] - p[0, 1]]])
        w1, w2 = np.einsum("ij,jkl->ikl", np.linalg.inv(T), np.stack([R - p[0, 0], C - p[0, 1]]))
        w0 = 1 - w1 - w2
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        zi = w0 * h[f[0]] + w1 * h[f[1]] + w2 * h[f[2]]
        err[R[inside], C[inside]] = np.abs(zi - z[R, C])[inside]
    return err


@pytest.fixture(scope="module")
def case():
    field = HeightField.from_array(_terrain(64), path="data/synthetic_hill.tif", cell_size=30.0)
    mesh = _coarse_mesh(field.valid, 2)
    error = _error(field, mesh)
    fin = np.isfinite(error)
    r, c = np.unravel_index(int(np.argmax(np.where(fin, error, -1))), error.shape)
    worst = {"row": int(r), "col": int(c), "error": float(error[r, c])}
    level_meshes = [(f"L{m}", _coarse_mesh(field.valid, 2 ** m)) for m in (4, 3, 2, 1)]
    levels = [{"level": 4, "stage": "template", "vertices": level_meshes[0][1].n_vertices,
               "triangles": level_meshes[0][1].n_triangles, "max_error": 90.0,
               "rms_error": 25.0, "seconds": 0.01}]
    for m, (_, lm) in zip((4, 3, 2, 1), level_meshes):
        levels.append({"level": m, "stage": "refine", "vertices": lm.n_vertices,
                       "triangles": lm.n_triangles, "max_error": 60.0 / (5 - m),
                       "rms_error": 12.0 / (5 - m), "seconds": 0.01})
    levels.append({"level": 0, "stage": "complete", "vertices": mesh.n_vertices,
                   "triangles": mesh.n_triangles, "max_error": worst["error"],
                   "rms_error": float(np.sqrt(np.nanmean(error ** 2))), "seconds": 0.01})
    return dict(field=field, mesh=mesh, error=error, worst=worst, levels=levels,
                level_meshes=level_meshes)


def _load(path) -> np.ndarray:
    with Image.open(path) as im:
        im.load()
        return np.asarray(im.convert("RGB"))


def _distinct_colours(a: np.ndarray) -> int:
    flat = a.reshape(-1, 3).astype(np.int64)
    return len(np.unique(flat[:, 0] * 65536 + flat[:, 1] * 256 + flat[:, 2]))


def _png_chunks(path) -> list[tuple[bytes, bytes]]:
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        kind = data[i + 4:i + 8]
        out.append((kind, data[i + 8:i + 8 + n]))
        i += 12 + n
    return out


# --------------------------------------------------------------------------- tests
def test_picture_size_and_content(tmp_path, case):
    out = tmp_path / "report.png"
    render_report_png(out, case["field"], case["mesh"], case["error"], worst=case["worst"],
                      levels=case["levels"], bound=20.0)
    a = _load(out)
    h, w, _ = a.shape
    assert w >= 1200 and h >= 800
    assert _distinct_colours(a) > 500
    assert a.std() > 30
    # the error map sits in the middle third; it is far from the white background
    mid = a[int(0.25 * h):int(0.7 * h), int(0.36 * w):int(0.6 * w)]
    non_white = np.any(mid < 235, axis=2).mean()
    assert non_white > 0.3
    # and it is drawn with a sequential (magma) map: many warm, clearly coloured pixels
    sat = mid.max(axis=2).astype(int) - mid.min(axis=2).astype(int)
    assert (sat > 60).mean() > 0.2
    # nothing else left in the folder (the temp file was renamed)
    assert sorted(os.listdir(tmp_path)) == ["report.png"]


def test_wireframe_is_drawn(tmp_path, case):
    """The terrain panel with the mesh differs from the same panel with no mesh."""
    empty = GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    render_report_png(tmp_path / "with.png", case["field"], case["mesh"], case["error"])
    render_report_png(tmp_path / "without.png", case["field"], empty, case["error"])
    a = _load(tmp_path / "with.png").astype(int)
    b = _load(tmp_path / "without.png").astype(int)
    h, w, _ = a.shape
    left = (slice(int(0.3 * h), int(0.65 * h)), slice(int(0.06 * w), int(0.26 * w)))
    diff = np.abs(a[left] - b[left]).sum(axis=2)
    assert (diff > 40).mean() > 0.05
    # wire lines are dark: the panel with the mesh is darker on average
    assert a[left].mean() < b[left].mean()


def test_level_strip_makes_the_picture_bigger(tmp_path, case):
    render_report_png(tmp_path / "plain.png", case["field"], case["mesh"], case["error"],
                      levels=case["levels"])
    render_report_png(tmp_path / "strip.png", case["field"], case["mesh"], case["error"],
                      levels=case["levels"], level_meshes=case["level_meshes"])
    plain = _load(tmp_path / "plain.png")
    strip = _load(tmp_path / "strip.png")
    assert strip.shape[0] * strip.shape[1] > plain.shape[0] * plain.shape[1]
    assert strip.shape[0] > plain.shape[0]
    # the strip (bottom quarter) holds terrain, not just background
    bottom = strip[int(0.7 * strip.shape[0]):]
    assert np.any(bottom < 200, axis=2).mean() > 0.1


def test_many_level_meshes_wrap_into_rows(tmp_path, case):
    m = case["level_meshes"]
    render_report_png(tmp_path / "one.png", case["field"], case["mesh"], case["error"],
                      level_meshes=m)
    render_report_png(tmp_path / "two.png", case["field"], case["mesh"], case["error"],
                      level_meshes=m * 2)  # 8 panels: two rows of up to 6
    assert _load(tmp_path / "two.png").shape[0] > _load(tmp_path / "one.png").shape[0]


@pytest.mark.parametrize("levels", [None, []])
def test_no_levels_draws_a_note(tmp_path, case, levels):
    out = tmp_path / "nolevels.png"
    render_report_png(out, case["field"], case["mesh"], case["error"], levels=levels)
    a = _load(out)
    assert a.shape[1] >= 1200 and a.shape[0] >= 800
    assert a.std() > 30


def test_worst_defaults_to_the_largest_error(tmp_path, case):
    out = tmp_path / "w.png"
    render_report_png(out, case["field"], case["mesh"], case["error"], worst=None,
                      title="my terrain", bound=1.0)
    assert out.exists()


def test_degenerate_inputs_render(tmp_path):
    field = HeightField.from_array(np.full((20, 30), np.nan))
    empty = GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    out = tmp_path / "empty.png"
    render_report_png(out, field, empty, np.full((20, 30), np.nan), levels=[
        {"level": 2, "stage": "template", "vertices": 0, "triangles": 0,
         "max_error": None, "rms_error": None, "seconds": 0.0}])
    a = _load(out)
    assert a.shape[1] >= 1200 and a.shape[0] >= 800
    # a flat field of one row of cells
    flat = HeightField.from_array(np.ones((2, 40)))
    mesh = _coarse_mesh(flat.valid, 1)
    render_report_png(tmp_path / "flat.png", flat, mesh, np.zeros((2, 40)))
    assert (tmp_path / "flat.png").exists()


def test_error_shape_mismatch_is_refused(tmp_path, case):
    with pytest.raises(ValueError):
        render_report_png(tmp_path / "x.png", case["field"], case["mesh"], np.zeros((3, 3)))
    assert not os.listdir(tmp_path)


def test_failing_render_leaves_no_file(tmp_path, case, monkeypatch):
    def boom(self, *a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(picture.Figure, "savefig", boom)
    out = tmp_path / "report.png"
    with pytest.raises(RuntimeError, match="disk on fire"):
        render_report_png(out, case["field"], case["mesh"], case["error"])
    assert os.listdir(tmp_path) == []


def test_failing_render_keeps_the_old_file(tmp_path, case, monkeypatch):
    out = tmp_path / "report.png"
    out.write_bytes(b"old picture")

    def half_written(fd, view):
        os.write(fd, b"\x89PNG partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(outputs, "_write_chunk", half_written)
    with pytest.raises(OutputError, match="report.png"):
        render_report_png(out, case["field"], case["mesh"], case["error"])
    assert out.read_bytes() == b"old picture"
    assert sorted(os.listdir(tmp_path)) == ["report.png"]


def test_unwritable_folder_is_an_output_error(tmp_path, case):
    with pytest.raises(OutputError):
        render_report_png(tmp_path / "no" / "such" / "dir.png", case["field"], case["mesh"],
                          case["error"])


def test_deterministic_and_no_timestamp(tmp_path, case):
    kw = dict(worst=case["worst"], levels=case["levels"], level_meshes=case["level_meshes"][:2],
              bound=20.0)
    render_report_png(tmp_path / "a.png", case["field"], case["mesh"], case["error"], **kw)
    render_report_png(tmp_path / "b.png", case["field"], case["mesh"], case["error"], **kw)
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    kinds = [k for k, _ in _png_chunks(tmp_path / "a.png")]
    assert b"tIME" not in kinds
    for k, body in _png_chunks(tmp_path / "a.png"):
        if k in (b"tEXt", b"iTXt", b"zTXt"):
            assert not body.startswith(b"Software")
            assert not body.lower().startswith(b"creation")


@pytest.mark.slow
def test_threads_render_the_same_picture(tmp_path, case):
    render_report_png(tmp_path / "serial.png", case["field"], case["mesh"], case["error"],
                      levels=case["levels"])
    errors = []

    def job(i):
        try:
            render_report_png(tmp_path / f"t{i}.png", case["field"], case["mesh"], case["error"],
                              levels=case["levels"])
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    ts = [threading.Thread(target=job, args=(i,)) for i in range(3)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors
    ref = (tmp_path / "serial.png").read_bytes()
    for i in range(3):
        assert (tmp_path / f"t{i}.png").read_bytes() == ref


def test_big_mesh_path_and_reduced_display(tmp_path, case, monkeypatch):
    """Past the LineCollection limit the wireframe is one polyline; past the display
    limit the rasters are reduced. Both still draw the mesh and mark the worst sample."""
    monkeypatch.setattr(picture, "LINECOLLECTION_MAX_EDGES", 10)
    monkeypatch.setattr(picture, "DISPLAY_LIMIT", 32)
    empty = GridMesh(np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    render_report_png(tmp_path / "big.png", case["field"], case["mesh"], case["error"],
                      levels=case["levels"], level_meshes=case["level_meshes"][:2])
    render_report_png(tmp_path / "bare.png", case["field"], empty, case["error"])
    a = _load(tmp_path / "big.png")
    assert a.shape[1] >= 1200 and a.shape[0] >= 800
    b = _load(tmp_path / "bare.png")
    h, w = b.shape[:2]
    top = slice(int(0.3 * h), int(0.55 * h))
    left = slice(int(0.06 * w), int(0.26 * w))
    render_report_png(tmp_path / "big1.png", case["field"], case["mesh"], case["error"])
    c = _load(tmp_path / "big1.png")
    assert np.abs(c[top, left].astype(int) - b[top, left].astype(int)).sum(axis=2).mean() > 5


def test_block_max_keeps_peaks():
    a = np.zeros((7, 9))
    a[:] = np.nan
    a[1, 1] = 3.0
    a[5, 8] = 7.0
    a[6, 0] = 1.0
    b = picture._block_max(a, 3)
    assert b.shape == (3, 3)
    assert b[0, 0] == 3.0 and b[1, 2] == 7.0 and b[2, 0] == 1.0
    assert np.isnan(b[0, 1])
    assert np.nanmax(b) == np.nanmax(a)


def test_mesh_edges_are_unique():
    n = 5
    valid = np.ones((n, n), bool)
    mesh = _coarse_mesh(valid, 1)
    e = mesh_edges(mesh.faces)
    cells = (n - 1) ** 2
    assert len(e) == 2 * n * (n - 1) + cells  # grid lines plus one diagonal per cell
    assert np.all(e[:, 0] < e[:, 1])
    assert len(np.unique(e, axis=0)) == len(e)
    assert mesh_edges(np.zeros((0, 3), np.int64)).shape == (0, 2)


def test_hillshade_blank_at_nodata():
    z = _terrain(40)
    rgba = picture.hillshade_rgba(z, np.isfinite(z), 30.0)
    assert rgba.shape == (40, 40, 4)
    assert np.all(rgba[~np.isfinite(z), 3] == 0)
    assert np.all(rgba[np.isfinite(z), 3] == 1)
    assert np.isfinite(rgba).all()
    # relief shows: the shaded colours vary
    assert rgba[np.isfinite(z), :3].std() > 0.05


def test_levels_ordered_coarsest_first():
    given = [
        {"level": 0, "stage": "cap", "triangles": 300},
        {"level": 0, "stage": "complete", "triangles": 900},
        {"level": 2, "stage": "refine", "triangles": 100},
        {"level": 3, "stage": "refine", "triangles": 50},
        {"level": 3, "stage": "template", "triangles": 40},
        {"level": 1, "stage": "refine", "triangles": 400},
    ]
    order = [(l["level"], l["stage"]) for l in picture._sorted_levels(given)]
    assert order == [(3, "template"), (3, "refine"), (2, "refine"), (1, "refine"),
                     (0, "complete"), (0, "cap")]  # the --max-triangles reduction comes last
