"""`heightmesh eval`: measuring written and foreign meshes against a DEM."""
from __future__ import annotations

import functools
import json
import warnings

import numpy as np
import pytest

import helpers
from helpers import run_cli

# 16-bit binary PGMs of integer heights up to 1000
write_pgm = functools.partial(helpers.write_pgm, maxval=1000, fmt="P5")
write_tif = functools.partial(helpers.write_tif, dtype="float32")

warnings.filterwarnings("ignore", message=".*no geotransform.*")
pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")


# --------------------------------------------------------------------------- helpers

def terrain(rows=37, cols=45, seed=3):
    """Integer heights (exact in float32 too): smooth hills plus noise, range ~0..900."""
    rng = np.random.RandomState(seed)
    r, c = np.mgrid[0:rows, 0:cols].astype(float)
    z = (400 + 250 * np.sin(c / 6.0) * np.cos(r / 5.0) + 3.0 * c
         + rng.randint(0, 25, size=(rows, cols)))
    return np.rint(z).astype(np.int64)


def write_obj(path, positions, faces):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(positions, dtype=float).tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, dtype=int).tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


def eval_json(*args):
    res = run_cli("eval", *args, "--json", code=0)
    return json.loads(res.stdout)


def mpl_errors(cr, heights, faces, z):
    """Vertical error at every sample by matplotlib.tri (independent interpolation)."""
    import matplotlib.tri as mtri

    tri = mtri.Triangulation(cr[:, 0], cr[:, 1], triangles=np.asarray(faces))
    interp = mtri.LinearTriInterpolator(tri, np.asarray(heights, dtype=float))
    rows, cols = z.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    vals = interp(cc.astype(float), rr.astype(float))
    vals = np.ma.filled(vals.astype(float), np.nan)
    return np.abs(vals - z), np.isfinite(vals)


@pytest.fixture(scope="module")
def dem(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    z = terrain()
    return write_pgm(d / "hills.pgm", z), z


# --------------------------------------------------------------------------- own meshes

CASES = ["pgm", "pgm-cell", "utm", "south-up", "geographic"]


def _dem_for(case, tmp_path):
    from affine import Affine

    z = terrain(31, 38, seed=7)
    extra = []
    if case == "pgm":
        p = write_pgm(tmp_path / "a.pgm", z)
    elif case == "pgm-cell":
        p = write_pgm(tmp_path / "a.pgm", z)
        extra = ["--cell-size", "2.5"]
    elif case == "utm":
        p = write_tif(tmp_path / "a.tif", z, crs="EPSG:32633",
                      transform=Affine(30.0, 0.0, 500000.0, 0.0, -30.0, 5200000.0))
    elif case == "south-up":
        p = write_tif(tmp_path / "a.tif", z, crs="EPSG:32633",
                      transform=Affine(30.0, 0.0, 500000.0, 0.0, 30.0, 5100000.0))
    else:
        p = write_tif(tmp_path / "a.tif", z, crs="EPSG:4326",
                      transform=Affine(0.0003, 0.0, 14.5, 0.0, -0.0003, 46.2))
    return p, extra


@pytest.mark.parametrize("case", CASES)
def test_eval_matches_mesh_report(tmp_path, case):
    p, extra = _dem_for(case, tmp_path)
    outs = [tmp_path / f"m.{f}" for f in ("glb", "ply", "obj")]
    rep = tmp_path / "r.json"
    args = ["mesh", p, "--max-error", "8", "--report", rep, "-q", *extra]
    for o in outs:
        args += ["-o", o]
    run_cli(*args, code=0)
    report = json.loads(rep.read_text())
    for o in outs:
        got = eval_json(p, o, *extra)
        assert got["vertices_on_samples"] is True, (o, got)
        assert got["evaluation"] == "exact"
        assert got["max_error"] == pytest.approx(report["max_error"], rel=0, abs=1e-9)
        assert got["rms_error"] == pytest.approx(report["rms_error"], rel=0, abs=1e-9)
        assert got["mean_error"] == pytest.approx(report["mean_error"], rel=0, abs=1e-9)
        assert got["triangles"] == report["triangles"]
        assert got["vertices"] == report["vertices"]
        assert got["worst"]["row"] == report["worst"]["row"]
        assert got["worst"]["col"] == report["worst"]["col"]
        assert got["coverage"] == 1.0
        assert got["meshed_samples"] == report["meshed_samples"]
        for k in ("nodata_covered", "degenerate_triangles", "downward_triangles",
                  "nonmanifold_edges", "duplicate_vertices", "unreferenced_vertices"):
            assert got[k] == 0, (o, k, got[k])
        assert got["max_error"] <= 8.0 + 1e-9


def test_eval_human_summary(dem, tmp_path):
    p, _ = dem
    out = tmp_path / "m.ply"
    run_cli("mesh", p, "--max-error", "5", "-o", out, "-q", code=0)
    res = run_cli("eval", p, out, code=0)
    assert "exact evaluation" in res.stdout
    assert "max error" in res.stdout and "coverage 100%" in res.stdout


def test_eval_nodata_raster(tmp_path):
    """Holes: coverage is judged against the meshable samples; no nodata is covered."""
    from affine import Affine

    z = terrain(30, 34, seed=11).astype(float)
    z[10:16, 12:20] = -9999.0
    p = write_tif(tmp_path / "holes.tif", z, crs="EPSG:32633", nodata=-9999.0,
                  transform=Affine(10.0, 0.0, 400000.0, 0.0, -10.0, 5000000.0))
    rep = tmp_path / "r.json"
    out = tmp_path / "m.glb"
    run_cli("mesh", p, "--max-error", "6", "-o", out, "--report", rep, "-q", code=0)
    report = json.loads(rep.read_text())
    got = eval_json(p, out)
    assert got["vertices_on_samples"] is True
    assert got["nodata_covered"] == 0
    assert got["coverage"] == 1.0
    assert got["max_error"] == report["max_error"]
    assert got["rms_error"] == report["rms_error"]


# --------------------------------------------------------------------------- foreign meshes

def test_eval_pydelatin_mesh(dem, tmp_path):
    pydelatin = pytest.importorskip("pydelatin")
    p, z = dem
    rows, cols = z.shape
    bound = 12.0
    d = pydelatin.Delatin(z.astype(np.float32), height=rows, width=cols, max_error=bound)
    v = np.asarray(d.vertices, dtype=np.float64)
    faces = np.asarray(d.triangles, dtype=np.int64)
    # pydelatin's convention (checked here, not assumed): x = col, y = rows - 1 - row
    x, y = v[:, 0].astype(int), v[:, 1].astype(int)
    assert np.array_equal(v[:, 2], z[rows - 1 - y, x].astype(float))
    obj = write_obj(tmp_path / "delatin.obj", v, faces)

    got = eval_json(p, obj, "--pixel-coords")
    assert got["vertices_on_samples"] is True
    assert got["triangles"] == len(faces)
    assert got["coverage"] == 1.0
    assert got["degenerate_triangles"] == 0 and got["downward_triangles"] == 0

    cr = np.column_stack([v[:, 0], (rows - 1) - v[:, 1]])
    err, ok = mpl_errors(cr, v[:, 2], faces, z.astype(float))
    assert ok.all(), "matplotlib found every sample inside the pydelatin mesh"
    zr = float(z.max() - z.min())
    assert got["max_error"] == pytest.approx(float(err.max()), rel=0, abs=1e-9 * zr)
    assert got["rms_error"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=0,
                                             abs=1e-9 * zr)
    assert got["max_error"] <= bound + 1e-6
    assert got["max_error"] == pytest.approx(float(d.error), abs=1e-4)
    # the worst sample is one where the independent error is largest
    w = got["worst"]
    assert err[w["row"], w["col"]] == pytest.approx(err.max(), abs=1e-9 * zr)


def _offgrid_mesh(rows, cols, seed=5):
    """A mesh whose vertices are off the samples, covering every sample strictly inside.

    A jittered lattice over [-0.5, cols - 0.5] × [-0.5, rows - 0.5] in (col, row), each
    lattice cell split in two; heights are a smooth function of the position."""
    rng = np.random.RandomState(seed)
    nx, ny = 9, 8
    gx = np.linspace(-0.5, cols - 0.5, nx)
    gy = np.linspace(-0.5, rows - 0.5, ny)
    C, R = np.meshgrid(gx, gy)
    jitter = rng.uniform(-0.3, 0.3, size=(2, ny, nx))
    jitter[:, :, [0, -1]] = 0.0
    jitter[:, [0, -1], :] = 0.0
    C = C + jitter[0] * (gx[1] - gx[0])
    R = R + jitter[1] * (gy[1] - gy[0])
    cr = np.column_stack([C.ravel(), R.ravel()])
    h = 400 + 250 * np.sin(cr[:, 0] / 6.0) * np.cos(cr[:, 1] / 5.0) + 3.0 * cr[:, 0]
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    # CCW in (col, -row): a (top-left) -> c (below) -> d (below right)
    faces = np.concatenate([np.column_stack([a, c, d]), np.column_stack([a, d, b])])
    return cr, h, faces


def test_eval_offgrid_mesh_matches_matplotlib(dem, tmp_path):
    p, z = dem
    rows, cols = z.shape
    cr, h, faces = _offgrid_mesh(rows, cols)
    # world coordinates of a PGM with cell size 1: x = col, y = rows - 1 - row
    pos = np.column_stack([cr[:, 0], (rows - 1) - cr[:, 1], h])
    obj = write_obj(tmp_path / "off.obj", pos, faces)
    got = eval_json(p, obj)
    assert got["vertices_on_samples"] is False
    assert got["evaluation"] == "interpolated"
    assert got["coverage"] == 1.0
    assert got["downward_triangles"] == 0 and got["degenerate_triangles"] == 0
    err, ok = mpl_errors(cr, h, faces, z.astype(float))
    assert ok.all()
    zr = float(z.max() - z.min())
    assert got["max_error"] == pytest.approx(float(err.max()), rel=0, abs=1e-9 * zr)
    assert got["rms_error"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=0,
                                             abs=1e-9 * zr)
    assert got["mean_error"] == pytest.approx(float(np.mean(err)), rel=0, abs=1e-9 * zr)

    # the same mesh in a (double) PLY with cell size 2: the world → grid inverse scales back
    from heightmesh.writers import write_mesh

    pos2 = np.column_stack([cr[:, 0] * 2.0, ((rows - 1) - cr[:, 1]) * 2.0, h])
    ply = tmp_path / "off2.ply"
    write_mesh(ply, pos2, faces)
    got2 = eval_json(p, ply, "--cell-size", "2")
    assert got2["max_error"] == pytest.approx(got["max_error"], rel=0, abs=1e-9 * zr)
    assert got2["rms_error"] == pytest.approx(got["rms_error"], rel=0, abs=1e-9 * zr)


def test_eval_heights_off_counts_as_foreign(dem, tmp_path):
    """Vertices on samples but heights not the DEM's: interpolated with the mesh's heights."""
    p, z = dem
    out = tmp_path / "m.obj"
    run_cli("mesh", p, "--max-error", "5", "-o", out, "-q", code=0)
    lines = out.read_text().splitlines()
    shifted = []
    for ln in lines:
        if ln.startswith("v "):
            _, x, y, h = ln.split()
            ln = f"v {x} {y} {float(h) + 0.5!r}"
        shifted.append(ln)
    out2 = tmp_path / "shifted.obj"
    out2.write_text("\n".join(shifted) + "\n")
    a = eval_json(p, out)
    b = eval_json(p, out2)
    assert a["vertices_on_samples"] is True
    assert b["vertices_on_samples"] is False
    assert b["max_error"] <= a["max_error"] + 0.5 + 1e-9
    assert b["max_error"] >= 0.5 - 1e-9  # a vertex itself is now 0.5 off


def test_eval_counts_faults(dem, tmp_path):
    """Downward, degenerate and unreferenced elements are counted, not hidden."""
    p, z = dem
    rows, cols = z.shape
    # two triangles of the first cell, one of them wound clockwise; an extra unused vertex;
    # a degenerate triangle (repeated vertex)
    pts = [(0, 0), (1, 0), (0, 1), (1, 1), (5, 5)]  # (col, row)
    pos = [(c, rows - 1 - r, float(z[r, c])) for c, r in pts]
    faces = [(0, 2, 3), (0, 1, 3), (0, 0, 1)]
    obj = write_obj(tmp_path / "bad.obj", pos, faces)
    got = eval_json(p, obj)
    assert got["vertices_on_samples"] is True
    assert got["unreferenced_vertices"] == 1
    assert got["degenerate_triangles"] == 1
    assert got["downward_triangles"] == 1
    assert 0 < got["coverage"] < 0.01


# --------------------------------------------------------------------------- gate, errors, picture

def test_eval_gate(dem, tmp_path):
    p, _ = dem
    out = tmp_path / "m.glb"
    run_cli("mesh", p, "--max-error", "6", "-o", out, "-q", code=0)
    got = eval_json(p, out)
    e = got["max_error"]
    assert e > 0
    held = run_cli("eval", p, out, "--max-error", repr(e), code=0)
    assert "max error" in held.stdout
    broken = run_cli("eval", p, out, "--max-error", repr(e * 0.5), code=1)
    w = got["worst"]
    assert f"row {w['row']}, col {w['col']}" in broken.stderr
    assert "exceeds --max-error" in broken.stderr
    js = run_cli("eval", p, out, "--max-error", repr(e * 0.5), "--json", code=1)
    assert json.loads(js.stdout)["bound_held"] is False


def test_eval_unreadable_mesh(dem, tmp_path):
    p, _ = dem
    for name, data in [("junk.ply", b"hello world"), ("junk.glb", b"glTF\x02\x00"),
                       ("junk.obj", b"this is not an obj\n")]:
        m = tmp_path / name
        m.write_bytes(data)
        res = run_cli("eval", p, m, code=3)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and str(m) in lines[0], res.stderr
    res = run_cli("eval", p, tmp_path / "missing.obj", code=3)
    assert "missing.obj" in res.stderr
    res = run_cli("eval", p, tmp_path / "mesh.stl", code=3)
    assert "mesh.stl" in res.stderr


def test_eval_unreadable_dem(dem, tmp_path):
    p, _ = dem
    out = tmp_path / "m.obj"
    run_cli("mesh", p, "--max-error", "8", "-o", out, "-q", code=0)
    bad = tmp_path / "bad.pgm"
    bad.write_bytes(b"P5 nonsense")
    res = run_cli("eval", bad, out, code=3)
    assert "bad.pgm" in res.stderr


def test_eval_report_png(dem, tmp_path):
    from PIL import Image

    p, z = dem
    out = tmp_path / "m.ply"
    run_cli("mesh", p, "--max-error", "6", "-o", out, "-q", code=0)
    png = tmp_path / "eval.png"
    run_cli("eval", p, out, "--report-png", png, "--max-error", "6", code=0)
    with Image.open(png) as im:
        im.verify()
    with Image.open(png) as im:
        assert im.format == "PNG"
        assert im.size[0] >= 1200 and im.size[1] >= 800
    # a foreign mesh draws too
    rows, cols = z.shape
    cr, h, faces = _offgrid_mesh(rows, cols)
    obj = write_obj(tmp_path / "off.obj", np.column_stack([cr[:, 0], rows - 1 - cr[:, 1], h]),
                    faces)
    png2 = tmp_path / "off.png"
    run_cli("eval", p, obj, "--report-png", png2, code=0)
    with Image.open(png2) as im:
        assert im.size[0] >= 1200 and im.size[1] >= 800


def test_eval_gate_allows_float_rounding_only(dem, tmp_path):
    """The gate allows what --check allows (1e-9 relative), nothing more."""
    p, _ = dem
    out = tmp_path / "m.ply"
    run_cli("mesh", p, "--max-error", "6", "-o", out, "-q", code=0)
    e = eval_json(p, out)["max_error"]
    run_cli("eval", p, out, "--max-error", repr(e * (1 - 1e-13)), code=0)
    run_cli("eval", p, out, "--max-error", repr(e * (1 - 1e-6)), code=1)
    run_cli("eval", p, out, "--max-error", "-1", code=2)


def test_eval_crs_like_mesh(tmp_path):
    """A geographic raster meshed in a chosen UTM zone is read back with the same --crs."""
    from affine import Affine

    z = terrain(25, 30, seed=9)
    p = write_tif(tmp_path / "geo.tif", z, crs="EPSG:4326",
                  transform=Affine(0.0004, 0.0, 12.1, 0.0, -0.0004, 47.3))
    out = tmp_path / "m.ply"
    rep = tmp_path / "r.json"
    run_cli("mesh", p, "--max-error", "5", "--crs", "EPSG:32632", "-o", out, "--report", rep, "-q",
        code=0)
    report = json.loads(rep.read_text())
    got = eval_json(p, out, "--crs", "EPSG:32632")
    assert got["vertices_on_samples"] is True
    assert got["max_error"] == report["max_error"]
    assert got["rms_error"] == report["rms_error"]
    assert got["worst"]["x"] == pytest.approx(report["worst"]["x"], abs=1e-6)
    assert got["worst"]["y"] == pytest.approx(report["worst"]["y"], abs=1e-6)
    # the default frame (the centre's zone, EPSG:32633) puts the vertices elsewhere
    other = eval_json(p, out)
    assert other["vertices_on_samples"] is False


def test_eval_gate_fails_a_mesh_that_does_not_cover_the_dem(dem, tmp_path):
    # one cell of the DEM meshed exactly: zero error where it is, nothing elsewhere
    p, z = dem
    rows, _ = z.shape
    pts = [(0, 0), (1, 0), (0, 1), (1, 1)]  # (col, row)
    pos = [(c, rows - 1 - r, float(z[r, c])) for c, r in pts]
    obj = write_obj(tmp_path / "corner.obj", pos, [(0, 2, 3), (0, 3, 1)])
    got = eval_json(p, obj)
    assert got["max_error"] == 0.0 and got["coverage"] < 0.01
    assert any("covers" in w for w in got["warnings"])
    res = run_cli("eval", p, obj, "--max-error", "1000", code=1)
    assert "cannot hold at every sample" in res.stderr
    quiet = run_cli("eval", p, obj, "--max-error", "1000", "-q", code=1)
    assert "covers" in quiet.stderr  # the failure is said even with --quiet


def test_eval_json_bound_held_is_false_when_samples_are_uncovered(dem, tmp_path):
    p, z = dem
    rows, _ = z.shape
    pts = [(0, 0), (1, 0), (0, 1), (1, 1)]
    pos = [(c, rows - 1 - r, float(z[r, c])) for c, r in pts]
    obj = write_obj(tmp_path / "corner.obj", pos, [(0, 2, 3), (0, 3, 1)])
    res = run_cli("eval", p, obj, "--max-error", "1000", "--json", code=1)
    assert json.loads(res.stdout)["bound_held"] is False
