#!/usr/bin/env python3
"""heightmesh benchmark: heightmesh vs hmm (pydelatin) vs Martini (pymartini).

    python bench/run.py [--shared ../shared] [--quick] [--sizes 1025 2049 4097] [--runs 5]
                        [--budget SECONDS] [--rep-seconds S] [--no-cold]

Writes bench/results.md, bench/results.json and one plot per input, bench/<input>.png.
bench/README.md says what is measured and how. Nothing here asserts on time.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import glob
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OUT = HERE / "out"
sys.path.insert(0, str(HERE))

import fbm as fbm_mod  # noqa: E402

BOUND_FRACTIONS = (0.001, 0.005, 0.02)  # of the height range
SLIVER_DEG = 5.0
XCHECK_MAX_SAMPLES = 300_000  # matplotlib.tri cross-check on inputs up to this size
SWEEP_MAX_SAMPLES = 1_100_000  # hmm / Martini error sweeps (for the curves) up to this size
SWEEP_FRACTIONS = (0.0005, 0.001, 0.0015, 0.002, 0.003, 0.005, 0.007, 0.01, 0.015, 0.02,
                   0.03, 0.05)
SINGLE_RUN_ABOVE = 20.0  # s: heightmesh cases projected above this get one CLI run only
# (--single-above overrides it)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- helpers

def median(xs):
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return float(a) / float(b)


def geomean(xs):
    xs = [x for x in xs if x is not None and x > 0]
    return float(math.exp(sum(math.log(x) for x in xs) / len(xs))) if xs else None


def fmt(x, nd=3):
    if x is None:
        return "–"
    if isinstance(x, (int, np.integer)):
        return f"{int(x):,}"
    if x == 0:
        return "0"
    a = abs(x)
    if a >= 1000:
        return f"{x:,.0f}"
    if a >= 100:
        return f"{x:.1f}"
    return f"{x:.{nd}g}"


def fmt_x(x):
    return "–" if x is None else f"{x:.2f}×"


def timed_runs(fn, runs, rep_seconds):
    """Call fn() up to `runs` times: the first always, the rest while they fit in rep_seconds.

    Returns (list of seconds, last result)."""
    ts = []
    t0 = time.perf_counter()
    res = fn()
    ts.append(time.perf_counter() - t0)
    more = runs - 1
    if ts[0] > 0:
        more = min(more, int(rep_seconds // ts[0]))
    for _ in range(max(0, more)):
        t0 = time.perf_counter()
        res = fn()
        ts.append(time.perf_counter() - t0)
    return ts, res


# A child's ru_maxrss includes the RSS of the process it was forked from (Linux keeps the
# high-water mark across exec), so commands are started from a small launcher process:
# the launcher forks and execs the command and reports wall time and os.wait4's rusage.
LAUNCHER = r"""
import json, os, sys, time
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    try:
        os.execvp(sys.argv[2], sys.argv[2:])
    finally:
        os._exit(127)
_, status, ru = os.wait4(pid, 0)
wall = time.perf_counter() - t0
with open(sys.argv[1], "w") as fh:
    json.dump({"wall": wall, "maxrss_kb": ru.ru_maxrss,
               "rc": os.waitstatus_to_exitcode(status)}, fh)
"""


def child(cmd, env=None, cwd=None):
    """Run a command; wall seconds, peak RSS (bytes) of that child, exit code, stderr tail."""
    with tempfile.TemporaryFile() as err, tempfile.NamedTemporaryFile(suffix=".json") as st:
        p = subprocess.run([sys.executable, "-S", "-c", LAUNCHER, st.name] + list(cmd),
                           stdout=subprocess.DEVNULL, stderr=err, env=env, cwd=cwd)
        err.seek(0)
        tail = err.read().decode("utf-8", "replace").strip().splitlines()[-3:]
        try:
            d = json.loads(Path(st.name).read_text())
        except (OSError, ValueError):
            return None, None, p.returncode or 1, tail
    return d["wall"], int(d["maxrss_kb"]) * 1024, d["rc"], tail


def child_runs(cmd, runs, rep_seconds, env=None):
    walls, rss = [], []
    w, r, rc, tail = child(cmd, env=env)
    if rc != 0:
        return {"error": f"exit {rc}: {' | '.join(tail)}"}
    walls.append(w)
    rss.append(r)
    more = min(runs - 1, int(rep_seconds // max(w, 1e-9)))
    for _ in range(max(0, more)):
        w, r, rc, tail = child(cmd, env=env)
        if rc != 0:
            return {"error": f"exit {rc}: {' | '.join(tail)}"}
        walls.append(w)
        rss.append(r)
    return {"seconds": median(walls), "runs": len(walls), "all_seconds": walls,
            "peak_rss_bytes": max(rss)}


def read_ply(path):
    """(xyz (n,3) float64, faces (m,3) int64) from a binary little-endian PLY (double xyz,
    uchar-uint32 faces: the format heightmesh and bench/peer_cli.py write)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode("ascii").splitlines()
    nv = nf = 0
    props = []
    for line in head:
        t = line.split()
        if t[:2] == ["element", "vertex"]:
            nv = int(t[2])
        elif t[:2] == ["element", "face"]:
            nf = int(t[2])
        elif t and t[0] == "property" and t[1] != "list":
            props.append(t[1])
        elif t and t[0] == "format" and t[1] != "binary_little_endian":
            raise ValueError(f"{path}: not a binary little-endian PLY")
    if props[:3] != ["double"] * 3 or len(props) != 3:
        raise ValueError(f"{path}: expected double x y z only, got {props}")
    xyz = np.frombuffer(data, dtype="<f8", count=nv * 3, offset=end).reshape(nv, 3)
    rec = np.frombuffer(data, dtype=np.dtype([("n", "u1"), ("v", "<u4", (3,))]), count=nf,
                        offset=end + nv * 24)
    if nf and not np.all(rec["n"] == 3):
        raise ValueError(f"{path}: non-triangle faces")
    return xyz.astype(np.float64), rec["v"].astype(np.int64)


# --------------------------------------------------------------------------- meshes

def ccw_in_col_negrow(verts_rc, faces):
    """Faces reordered counter-clockwise in (col, -row), the GridMesh convention."""
    r = verts_rc[:, 0].astype(np.int64)
    c = verts_rc[:, 1].astype(np.int64)
    a, b, d = faces[:, 0], faces[:, 1], faces[:, 2]
    area = (c[b] - c[a]) * (r[a] - r[d]) - (r[a] - r[b]) * (c[d] - c[a])
    f = faces.copy()
    cw = area < 0
    f[cw] = f[cw][:, ::-1]
    return f


def to_gridmesh(rows_f, cols_f, faces, z, heights=None):
    """GridMesh from float (row, col) positions; checks they are samples (and heights)."""
    from heightmesh.gridmesh import GridMesh

    r = np.rint(rows_f).astype(np.int64)
    c = np.rint(cols_f).astype(np.int64)
    off = float(max(np.abs(r - rows_f).max(initial=0), np.abs(c - cols_f).max(initial=0)))
    dz = None
    if heights is not None and len(r):
        dz = float(np.nanmax(np.abs(z[r, c] - heights)))
    v = np.stack([r, c], axis=1)
    f = ccw_in_col_negrow(v, np.asarray(faces, dtype=np.int64).reshape(-1, 3))
    return GridMesh(v, f), {"max_offgrid": off, "max_height_mismatch": dz}


def pydelatin_to_gridmesh(tin, z):
    v = np.asarray(tin.vertices, dtype=np.float64)
    rows = z.shape[0]
    # pydelatin: x = col, y = rows - 1 - row (checked at start-up and by the heights here)
    return to_gridmesh(rows - 1 - v[:, 1], v[:, 0], tin.triangles, z, heights=v[:, 2])


def martini_to_gridmesh(vertices, triangles, z):
    v = np.asarray(vertices).reshape(-1, 2).astype(np.float64)
    # pymartini given the (rows, cols) array: x = col, y = row (checked at start-up)
    return to_gridmesh(v[:, 1], v[:, 0], np.asarray(triangles).reshape(-1, 3), z)


def ply_to_gridmesh(path, z):
    xyz, f = read_ply(path)
    rows = z.shape[0]
    # no georeferencing: x = col * D, y = (rows - 1 - row) * D, D = 1
    return to_gridmesh(rows - 1 - xyz[:, 1], xyz[:, 0], f, z, heights=xyz[:, 2])


def check_conventions():
    """Vertex conventions of the peers, from a terrain with one off-centre spike."""
    from pydelatin import Delatin
    from pymartini import Martini

    out = {}
    zz = np.zeros((40, 65), np.float32)
    zz[10, 50] = 100.0
    d = Delatin(zz, width=65, height=40, max_error=1.0)
    top = np.asarray(d.vertices)[np.argmax(np.asarray(d.vertices)[:, 2])]
    out["pydelatin"] = {"spike_row_col": [10, 50], "vertex_xyz": top.tolist(),
                        "ok": bool(top[0] == 50 and top[1] == 40 - 1 - 10)}
    zm = np.zeros((65, 65), np.float32)
    zm[10, 50] = 100.0
    v, _ = Martini(65).create_tile(zm).get_mesh(1.0)
    pts = set(map(tuple, np.asarray(v).reshape(-1, 2).tolist()))
    out["pymartini"] = {"spike_row_col": [10, 50], "has_xy_50_10": (50, 10) in pts,
                        "has_xy_10_50": (10, 50) in pts,
                        "ok": bool((50, 10) in pts and (10, 50) not in pts)}
    if not (out["pydelatin"]["ok"] and out["pymartini"]["ok"]):
        raise SystemExit(f"peer vertex convention changed: {out}")
    return out


# --------------------------------------------------------------------------- measures

def sliver_share(gm, deg=SLIVER_DEG):
    """Share of triangles whose smallest angle (grid plane, unit cells) is under `deg`."""
    if gm.n_triangles == 0:
        return 0.0, None
    p = np.stack([gm.vertices[:, 1], gm.vertices[:, 0]], axis=1).astype(np.float64)
    f = gm.faces
    a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    la = np.hypot(*(b - c).T)
    lb = np.hypot(*(c - a).T)
    lc = np.hypot(*(a - b).T)
    area2 = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                   - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    # smallest angle is opposite the shortest side: sin = area2 / (product of the other two)
    ls = np.sort(np.stack([la, lb, lc], axis=1), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(area2 / (ls[:, 1] * ls[:, 2]), 0, 1)
    ang = np.degrees(np.arcsin(s))
    return float(np.mean(ang < deg)), float(np.min(ang))


def xcheck_matplotlib(gm, field):
    """Independent interpolation with matplotlib.tri at every sample: max and RMS error."""
    from matplotlib.tri import LinearTriInterpolator, Triangulation

    z = field.z
    rows, cols = z.shape
    tri = Triangulation(gm.vertices[:, 1].astype(float), gm.vertices[:, 0].astype(float),
                        triangles=gm.faces)
    h = z[gm.vertices[:, 0], gm.vertices[:, 1]]
    it = LinearTriInterpolator(tri, h)
    rr, cc = np.mgrid[0:rows, 0:cols]
    val = it(cc.ravel().astype(float), rr.ravel().astype(float))
    mask = np.ma.getmaskarray(val)
    v = np.ma.getdata(val).astype(np.float64)
    zz = z.ravel()
    ok = ~mask & np.isfinite(zz)
    e = np.abs(v[ok] - zz[ok])
    return {"max_error": float(e.max()) if e.size else 0.0,
            "rms_error": float(np.sqrt(np.mean(e * e))) if e.size else 0.0,
            "uncovered": int(np.count_nonzero(mask & np.isfinite(zz)))}


def bound_tolerance(bound, zmax_abs):
    """Rounding slack for 'breaks its bound': the peers mesh float32 heights, so an excess
    within a few float32 ulps of the largest |height| is rounding, not a broken bound."""
    return bound * 1e-9 + 4.0 * float(np.spacing(np.float32(zmax_abs)))


def breaks(err, bound, field=None, zmax_abs=None):
    if zmax_abs is None:
        zmax_abs = float(np.nanmax(np.abs(field.z)))
    return bool(err > bound + bound_tolerance(bound, zmax_abs))


def measure(gm, field, bound, do_xcheck):
    from heightmesh.evaluation import evaluate

    ev = evaluate(gm, field)
    share, amin = sliver_share(gm)
    m = {"triangles": ev["triangles"], "vertices": ev["vertices"],
         "max_error": ev["max_error"], "rms_error": ev["rms_error"],
         "coverage": ev["coverage"], "downward_triangles": ev.get("downward_triangles"),
         "degenerate_triangles": ev.get("degenerate_triangles"),
         "vertices_on_samples": ev.get("vertices_on_samples"),
         "sliver_share": share, "min_angle_deg": amin,
         "breaks_bound": breaks(ev["max_error"], bound, field)}
    if do_xcheck:
        try:
            xc = xcheck_matplotlib(gm, field)
            xc["max_error_diff"] = abs(xc["max_error"] - ev["max_error"])
            xc["rms_error_diff"] = abs(xc["rms_error"] - ev["rms_error"])
            m["xcheck"] = xc
        except Exception as exc:  # noqa: BLE001 - reported, not fatal
            m["xcheck"] = {"error": f"{type(exc).__name__}: {exc}"}
    return m


def interp_triangles(curve, err):
    """Triangles of a (measured max error, triangles) curve at `err`, log-log interpolated.

    Returns (triangles, how) with how in {"interpolated", "extrapolated"} or (None, reason)."""
    pts = sorted({(float(e), int(t)) for e, t in curve if e > 0 and t > 0})
    if len(pts) < 2 or err is None or err <= 0:
        return None, "too few points"
    # keep the lower envelope: fewest triangles reaching each error
    env = []
    for e, t in pts:
        if env and e == env[-1][0]:
            continue
        if env and t >= env[-1][1]:
            continue  # a point with larger error and no fewer triangles is dominated
        env.append((e, t))
    if len(env) < 2:
        return None, "curve not monotone"
    le = np.log([e for e, _ in env])
    lt = np.log([t for _, t in env])
    x = math.log(err)
    how = "interpolated" if le[0] <= x <= le[-1] else "extrapolated"
    if x < le[0]:
        i = 0
    elif x > le[-1]:
        i = len(le) - 2
    else:
        i = int(np.searchsorted(le, x) - 1)
        i = min(max(i, 0), len(le) - 2)
    s = (lt[i + 1] - lt[i]) / (le[i + 1] - le[i])
    return float(math.exp(lt[i] + s * (x - le[i]))), how


# --------------------------------------------------------------------------- inputs

def is_pow2p1(n):
    return n >= 3 and ((n - 1) & (n - 2)) == 0


def load_inputs(args):
    import heightmesh
    from heightmesh.heightfield import HeightField

    notes = []
    inputs = []
    shared = Path(args.shared) / "data"
    crater = shared / "crater.pgm"
    if crater.exists():
        f = heightmesh.read(str(crater))
        inputs.append({"name": "crater", "kind": "dem", "path": str(crater), "encoding": None,
                       "field": f, "note": ""})
    else:
        notes.append(f"crater skipped: {crater} not found")
    fuji = shared / "fuji.png"
    if fuji.exists():
        f = heightmesh.read(str(fuji), encoding="terrain-rgb")
        z = np.pad(f.z, ((0, 1), (0, 1)), mode="edge")  # Martini's backfill to 513²
        inputs.append({"name": "fuji", "kind": "dem", "path": str(fuji),
                       "encoding": "terrain-rgb", "field": HeightField.from_array(z),
                       "note": "in-process on the 513² backfill; commands read fuji.png (512²)"})
    else:
        notes.append(f"fuji skipped: {fuji} not found")
    samples = sorted(glob.glob(str(ROOT / "data" / "samples" / "*.pgm"))
                     + glob.glob(str(ROOT / "data" / "samples" / "*.tif")))
    if not samples:
        notes.append("no samples in data/samples/ (*.pgm, *.tif)")
    for p in samples:
        try:
            f = heightmesh.read(p)
        except Exception as exc:  # noqa: BLE001
            notes.append(f"sample {p} skipped: {exc}")
            continue
        if f.valid_samples < 16 or not np.isfinite(np.nanmax(f.z) - np.nanmin(f.z)) \
                or np.nanmax(f.z) == np.nanmin(f.z):
            notes.append(f"sample {p} skipped: flat or too small")
            continue
        name = Path(p).stem
        if any(i["name"] == name for i in inputs) or sum(
                Path(q).stem == name for q in samples) > 1:
            name = Path(p).name.replace(".", "_")
        note = ""
        if f.valid_samples < f.z.size:
            note = (f"{f.z.size - f.valid_samples:,} invalid samples; the peers have no nodata, "
                    "so they get the lowest valid height there (errors count valid samples only)")
        inputs.append({"name": name, "kind": "sample", "path": p, "encoding": None,
                       "field": f, "note": note})
    for s in args.sizes:
        t0 = time.perf_counter()
        p = fbm_mod.cached(s, OUT)
        f = heightmesh.read(str(p))
        inputs.append({"name": f"fbm{s}", "kind": "fbm", "path": str(p), "encoding": None,
                       "field": f, "note": f"fBm H={fbm_mod.DEFAULT_HURST}, seed "
                       f"{fbm_mod.SEEDS.get(s, s)}",
                       "load_seconds": time.perf_counter() - t0})
    return inputs, notes


def bounds_for(field):
    rng = float(np.nanmax(field.z) - np.nanmin(field.z))
    return rng, [float(f"{fr * rng:.6g}") for fr in BOUND_FRACTIONS]


# --------------------------------------------------------------------------- first-run costs

FIRST_RUN_SCRIPT = r"""
import json, sys, time
t0 = time.perf_counter()
which = sys.argv[1]
path, bound = sys.argv[2], float(sys.argv[3])
out = {}
if which == "heightmesh":
    import heightmesh
    from heightmesh.pipeline import mesh, MeshOptions
    import heightmesh.evaluation, heightmesh.halfedge  # what a run imports anyway
    out["import_s"] = time.perf_counter() - t0
    f = heightmesh.read(path)
    for k in ("first_s", "second_s"):
        t = time.perf_counter(); mesh(f, MeshOptions(max_error=bound)); out[k] = time.perf_counter() - t
else:
    import numpy as np
    from pydelatin import Delatin
    sys.path.insert(0, sys.argv[4])
    import peer_cli
    out["import_s"] = time.perf_counter() - t0
    z = peer_cli.read(path).astype(np.float32)
    for k in ("first_s", "second_s"):
        t = time.perf_counter(); Delatin(z, width=z.shape[1], height=z.shape[0], max_error=bound)
        out[k] = time.perf_counter() - t
print(json.dumps(out))
"""


def first_run_costs(path, bound, cold):
    py = sys.executable
    res = {"input": path, "bound": bound}

    def go(which, env=None):
        p = subprocess.run([py, "-c", FIRST_RUN_SCRIPT, which, path, str(bound), str(HERE)],
                           capture_output=True, text=True, env=env)
        if p.returncode != 0:
            return {"error": p.stderr.strip().splitlines()[-1:] or [f"exit {p.returncode}"]}
        return json.loads(p.stdout.strip().splitlines()[-1])

    res["pydelatin"] = go("pydelatin")
    res["heightmesh_warm_cache"] = go("heightmesh")
    if cold:
        tmp = tempfile.mkdtemp(prefix="hm-numba-cold-")
        try:
            env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
            res["heightmesh_cold_cache"] = go("heightmesh", env)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    w, _, rc, _ = child([str(Path(py).parent / "heightmesh"), "--version"])
    res["heightmesh_version_cmd_s"] = w if rc == 0 else None
    res["tiny"] = tiny_command(runs=7)
    return res


def tiny_pgm(path, n=33, seed=0):
    """A small smooth raster (8-bit PGM, read by heightmesh's own reader)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n] / n
    z = 100 + 60 * np.sin(3 * x + rng.uniform()) * np.cos(2 * y) + rng.normal(0, 2, (n, n))
    z = np.clip(np.round(z), 0, 255).astype(np.uint8)
    with open(path, "wb") as fh:
        fh.write(f"P5\n{n} {n}\n255\n".encode())
        fh.write(z.tobytes())
    return path


def tiny_command(runs=7):
    """The whole command on a tiny raster against the import floor (`python -c "import
    numpy, numba"`), run alternately in this run: medians of ``runs``."""
    py = sys.executable
    src = tiny_pgm(OUT / "tiny.pgm")
    cmd = [str(Path(py).parent / "heightmesh"), "mesh", str(src), "--max-error", "5", "-o",
           str(OUT / "tiny.ply"), "-q"]
    floor_cmd = [py, "-c", "import numpy, numba"]
    child(cmd)  # any compiling happens before the clock
    tc, tf = [], []
    for _ in range(runs):
        w, _, rc, tail = child(cmd)
        if rc != 0:
            return {"error": f"exit {rc}: {' | '.join(tail)}"}
        tc.append(w)
        w, _, rc, _ = child(floor_cmd)
        tf.append(w)
    return {"raster": "33 x 33 PGM", "command_s": median(tc), "import_floor_s": median(tf),
            "all_command_s": tc, "all_floor_s": tf}


# --------------------------------------------------------------------------- the cases

class Budget:
    """Projected heightmesh seconds per sample, and what is left of the budget."""

    def __init__(self, seconds):
        self.total = float(seconds)
        self.t0 = time.perf_counter()
        self.rate = {}  # bound index -> seconds per sample (worst seen)

    def left(self):
        return self.total - (time.perf_counter() - self.t0)

    def note(self, bi, seconds, samples):
        r = seconds / samples
        self.rate[bi] = max(self.rate.get(bi, 0.0), r)

    def project(self, bi, samples):
        r = self.rate.get(bi) or (max(self.rate.values()) if self.rate else None)
        return None if r is None else r * samples


def peer_heights(field):
    """float32 heights for the peers (no nodata concept: invalid samples get the minimum)."""
    z = field.z
    if not np.all(field.valid):
        z = np.where(field.valid, z, np.nanmin(z))
    return np.ascontiguousarray(z, dtype=np.float32)


def run_hmm(inp, bound, args, do_x, tmpdir):
    from pydelatin import Delatin

    field = inp["field"]
    z32 = peer_heights(field)
    rows, cols = z32.shape
    ts, tin = timed_runs(lambda: Delatin(z32, width=cols, height=rows, max_error=bound),
                         args.runs, args.rep_seconds)
    gm, conv = pydelatin_to_gridmesh(tin, field.z)
    r = {"inproc_seconds": median(ts), "inproc_runs": len(ts), "inproc_all": ts,
         "own_error": float(tin.error), "conversion": conv}
    del tin
    r.update(measure(gm, field, bound, do_x))
    out = os.path.join(tmpdir, "peer.ply")
    cmd = [sys.executable, str(HERE / "peer_cli.py"), inp["path"], "--max-error", repr(bound),
           "-o", out] + (["--encoding", inp["encoding"]] if inp["encoding"] else [])
    r["command"] = child_runs(cmd, args.runs, args.rep_seconds)
    if os.path.exists(out):
        os.remove(out)
    return r


def run_martini(inp, bound, args, do_x, martini_cache):
    from pymartini import Martini

    field = inp["field"]
    n = field.shape[0]
    if n not in martini_cache:
        z32 = peer_heights(field)
        t0 = time.perf_counter()
        m = Martini(n)
        t_init = time.perf_counter() - t0
        t0 = time.perf_counter()
        tile = m.create_tile(z32)
        t_tile = time.perf_counter() - t0
        martini_cache.clear()
        martini_cache[n] = (m, tile, t_init, t_tile, z32)
    m, tile, t_init, t_tile, z32 = martini_cache[n]
    ts, (v, t) = timed_runs(lambda: tile.get_mesh(bound), args.runs, args.rep_seconds)
    # a fresh tile and mesh per call is what a one-shot user pays
    ts_full, _ = timed_runs(lambda: m.create_tile(z32).get_mesh(bound), args.runs,
                            args.rep_seconds)
    gm, conv = martini_to_gridmesh(v, t, field.z)
    r = {"inproc_seconds": median(ts_full), "inproc_runs": len(ts_full), "inproc_all": ts_full,
         "get_mesh_seconds": median(ts), "init_seconds": t_init, "create_tile_seconds": t_tile,
         "conversion": conv}
    r.update(measure(gm, field, bound, do_x))
    return r


class LevelReportClock:
    """Seconds spent in the per-level report figures (pipeline._LevelLog) during a run."""

    def __init__(self):
        from heightmesh import pipeline

        self.seconds = 0.0
        self._orig = pipeline._LevelLog.__call__
        clock = self

        def timed(log, *a, **k):
            t0 = time.perf_counter()
            try:
                return clock._orig(log, *a, **k)
            finally:
                clock.seconds += time.perf_counter() - t0

        pipeline._LevelLog.__call__ = timed


MAIN_INPUTS = ("crater", "fuji")  # plus every fBm: the cases the speed targets name


def main_case(inp):
    return inp["name"] in MAIN_INPUTS or inp["kind"] == "fbm"


def run_heightmesh(inp, bi, bound, args, do_x, tmpdir, budget):
    import numba
    from heightmesh.pipeline import DEFAULT_EFFORT, EFFORTS, MeshOptions, mesh

    field = inp["field"]
    samples = field.valid_samples
    proj = budget.project(bi, samples)
    r = {"projected_seconds": proj, "threads": numba.get_num_threads()}
    # the 4097² and other huge cases: 1 m bound (the scale target) first; others only if cheap
    if proj is not None and proj > budget.left():
        r["skipped"] = (f"projected {proj:.0f} s from the slowest seconds-per-sample seen so "
                        f"far; {max(budget.left(), 0):.0f} s of the heightmesh budget left")
        return r
    if inp.get("only_bound") is not None and bi != inp["only_bound"] and (
            proj is None or proj > args.single_above):
        r["skipped"] = "big input: only the 1 m bound (the scale target) is run"
        return r
    out = os.path.join(tmpdir, "hm.ply")
    rep = os.path.join(tmpdir, "hm.json")
    cmd = [str(Path(sys.executable).parent / "heightmesh"), "mesh", inp["path"],
           "--max-error", repr(bound), "-o", out, "-q"]
    if inp["encoding"]:
        cmd += ["--encoding", inp["encoding"]]
    plain = field.transform is None  # PLY x, y are then col, rows - 1 - row
    single = proj is not None and proj > args.single_above and plain
    if not single:
        opts = MeshOptions(max_error=bound)
        clock = LevelReportClock()
        ts, res = timed_runs(lambda: mesh(field, opts), args.runs, args.rep_seconds)
        budget.note(bi, min(ts), samples)
        gm = res.mesh
        r.update({"inproc_seconds": median(ts), "inproc_runs": len(ts), "inproc_all": ts,
                  "level_report_share": clock.seconds / sum(ts) if sum(ts) else None,
                  "mode": "in-process runs + command runs",
                  "stages": {l["stage"] + str(l["level"]): l["seconds"] for l in res.levels}})
        del res
        r.update(measure(gm, field, bound, do_x))
        if main_case(inp):
            # one thread (hmm is single-threaded), and the effort curve
            n_all = numba.get_num_threads()
            numba.set_num_threads(1)
            try:
                t1, _ = timed_runs(lambda: mesh(field, opts), max(1, args.runs // 2),
                                   args.rep_seconds / 2)
            finally:
                numba.set_num_threads(n_all)
            r["inproc_seconds_1thread"] = median(t1)
            curve = {}
            for eff in EFFORTS:
                if eff == DEFAULT_EFFORT:
                    curve[eff] = {"triangles": gm.n_triangles, "seconds": r["inproc_seconds"],
                                  "sliver_share": r["sliver_share"],
                                  "max_error": r["max_error"]}
                    continue
                te, re_ = timed_runs(lambda: mesh(field, MeshOptions(max_error=bound,
                                                                     effort=eff)),
                                     max(1, args.runs // 2), args.rep_seconds / 2)
                share, _ = sliver_share(re_.mesh)
                curve[eff] = {"triangles": re_.mesh.n_triangles, "seconds": median(te),
                              "sliver_share": share, "max_error": re_.summary["max_error"],
                              "breaks_bound": breaks(re_.summary["max_error"], bound, field)}
                del re_
            r["effort_curve"] = curve
        r["command"] = child_runs(cmd, args.runs, args.rep_seconds)
        if os.path.exists(out) and inp["encoding"] is None and plain:
            cli_gm, _ = ply_to_gridmesh(out, field.z)
            r["command_triangles"] = cli_gm.n_triangles
    else:
        # one command run with --report: wall time, peak RSS, the tool's own in-process
        # seconds and the mesh (read back from the PLY) from the same run
        w, rss, rc, tail = child(cmd + ["--report", rep])
        if rc != 0:
            r["error"] = f"exit {rc}: {' | '.join(tail)}"
            return r
        with open(rep) as fh:
            report = json.load(fh)
        sec = report["seconds"]
        t_in = float(sec.get("analyse", 0.0)) + float(sec.get("mesh", 0.0))
        budget.note(bi, t_in, samples)
        r.update({"inproc_seconds": t_in, "inproc_runs": 1, "inproc_all": [t_in],
                  "mode": "one command run (in-process seconds = report analyse + mesh)",
                  "report_seconds": sec,
                  "stages": {l["stage"] + str(l["level"]): l["seconds"]
                             for l in report.get("levels", [])},
                  "command": {"seconds": w, "runs": 1, "all_seconds": [w],
                              "peak_rss_bytes": rss}})
        gm, conv = ply_to_gridmesh(out, field.z)
        r["conversion"] = conv
        r.update(measure(gm, field, bound, do_x))
    for p in (out, rep):
        if os.path.exists(p):
            os.remove(p)
    return r


def sweep(inp, martini_cache):
    """hmm and Martini (measured max error, triangles) over many bounds, for the curves."""
    from heightmesh.evaluation import evaluate
    from pydelatin import Delatin

    field = inp["field"]
    rng = float(np.nanmax(field.z) - np.nanmin(field.z))
    z32 = peer_heights(field)
    rows, cols = z32.shape
    out = {"hmm": [], "martini": []}
    for fr in SWEEP_FRACTIONS:
        e = float(f"{fr * rng:.6g}")
        tin = Delatin(z32, width=cols, height=rows, max_error=e)
        gm, _ = pydelatin_to_gridmesh(tin, field.z)
        ev = evaluate(gm, field)
        out["hmm"].append({"bound": e, "max_error": ev["max_error"],
                           "triangles": ev["triangles"]})
    if rows == cols and is_pow2p1(rows):
        from pymartini import Martini

        if rows in martini_cache:
            tile = martini_cache[rows][1]
        else:
            tile = Martini(rows).create_tile(z32)
        for fr in SWEEP_FRACTIONS:
            e = float(f"{fr * rng:.6g}")
            v, t = tile.get_mesh(e)
            gm, _ = martini_to_gridmesh(v, t, field.z)
            ev = evaluate(gm, field)
            out["martini"].append({"bound": e, "max_error": ev["max_error"],
                                   "triangles": ev["triangles"]})
    return out


# --------------------------------------------------------------------------- plots

def plot(inp_name, cases, curves, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    styles = {"hmm": ("tab:blue", "o", "hmm (pydelatin)"), "martini": ("tab:orange", "s",
                                                                       "Martini (pymartini)")}
    for tool in ("hmm", "martini"):
        pts = [(p["max_error"], p["triangles"]) for p in curves.get(tool, [])]
        if not pts:
            pts = [(c[tool]["max_error"], c[tool]["triangles"]) for c in cases
                   if c.get(tool) and "triangles" in c[tool]]
        if pts:
            pts.sort()
            col, mk, lab = styles[tool]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker=mk, ms=4, color=col,
                    label=lab, lw=1)
    hm = [(c["heightmesh"]["max_error"], c["heightmesh"]["triangles"]) for c in cases
          if "triangles" in c.get("heightmesh", {})]
    if hm:
        hm.sort()
        ax.plot([p[0] for p in hm], [p[1] for p in hm], marker="D", ms=6, color="tab:green",
                label="heightmesh", lw=1.5)
    for c in cases:
        ax.axvline(c["bound"], color="0.85", lw=0.8, zorder=0)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("maximum vertical error, measured at every sample")
    ax.set_ylabel("triangles")
    ax.set_title(f"{inp_name}: triangles against measured maximum error")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = str(path) + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- report

def load_reference():
    p = HERE / "reference.json"
    return json.loads(p.read_text())["cases"] if p.exists() else {}


def allowed_time(hmm_s, factor):
    """The in-process target: factor x hmm, or hmm + 0.1 s, whichever is larger."""
    return max(factor * hmm_s, hmm_s + 0.1)


def verdicts(results):
    cases = results["cases"]
    ref = load_reference()
    v = []

    def by(name):
        return [c for c in cases if c["input"] == name]

    def key(c):
        return f"{c['input']}@{c['bound']:g}"

    # 1. triangles against the build before the speed work, default effort
    ups = []
    for c in cases:
        hm = c["heightmesh"]
        r0 = ref.get(key(c))
        if r0 and "triangles" in hm:
            ups.append((hm["triangles"] / r0["triangles"] - 1.0, key(c)))
    if ups:
        worst = max(ups)
        over = [f"{k} {100 * d:+.2f} %" for d, k in sorted(ups, reverse=True) if d > 0.005]
        v.append(("Triangles at the default effort: no case more than 0.5 % above the build "
                  "before the speed work (bench/reference.json)",
                  "MET" if not over else "NOT MET",
                  f"worst {worst[1]} {100 * worst[0]:+.2f} %, median "
                  f"{100 * float(np.median([d for d, _ in ups])):+.2f} % over {len(ups)} cases"
                  + (f"; above: {', '.join(over)}" if over else "")))
    # 2. triangles at equal measured max error against hmm (crater, fuji)
    eq = [c["ratios"].get("triangles_equal_error") for c in cases if c["kind"] == "dem"]
    eq = [x for x in eq if x is not None]
    if eq:
        v.append(("Triangles at equal measured max error against hmm, crater + fuji",
                  "MET" if max(eq) <= 1.0 else "NOT MET",
                  f"geometric mean {geomean(eq):.2f}×, worst {max(eq):.2f}× over {len(eq)} cases"))
    # 3. slivers
    sl = [c["heightmesh"].get("sliver_share") for c in cases if c["kind"] == "dem"
          and "sliver_share" in c["heightmesh"]]
    if sl:
        m = float(np.mean(sl))
        v.append(("Slivers (smallest angle < 5°) on the real DEMs not above 1.85 % (the build "
                  "before)", "MET" if m <= 0.0185 else "NOT MET",
                  f"{100 * m:.2f} % (mean over {len(sl)} cases; hmm "
                  f"{100 * float(np.mean([c['hmm'].get('sliver_share', 0) for c in cases if c['kind'] == 'dem'])):.2f} %)"))
    # 4. in-process time, default effort, all cores
    main = [c for c in cases if c["input"] in ("crater", "fuji", "fbm2049")]
    rows = []
    for c in main:
        hs = c["hmm"].get("inproc_seconds")
        ms = c["heightmesh"].get("inproc_seconds")
        if hs is None or ms is None:
            rows.append((key(c), None, None, None))
            continue
        rows.append((key(c), ms / hs, ms / allowed_time(hs, 3.0), ms / allowed_time(hs, 5.0)))
    got = [r for r in rows if r[1] is not None]
    if got:
        worst = max(got, key=lambda r: r[2])
        v.append(("In-process time, default effort, all cores: ≤ 3× hmm (or ≤ hmm + 0.1 s) on "
                  "every crater, fuji and fBm 2049² case",
                  "MET" if worst[2] <= 1.0 else "NOT MET",
                  "; ".join(f"{k} {x:.1f}×" for k, x, _, _ in got)
                  + (f"; worst {worst[0]}: {worst[2]:.2f}× the allowance" if worst[2] > 1 else "")
                  + ("; not run: " + ", ".join(k for k, x, _, _ in rows if x is None)
                     if len(got) < len(rows) else "")))
        w5 = max(got, key=lambda r: r[3])
        v.append(("… resolve threshold: no such case above 5× hmm (or hmm + 0.1 s)",
                  "MET" if w5[3] <= 1.0 else "NOT MET",
                  f"worst {w5[0]} at {w5[3]:.2f}× the 5× allowance"))
        st = [r for r in got if r[1] <= 1.5]
        v.append(("… stretch: ≤ 1.5× hmm", "MET" if len(st) == len(got) else "NOT MET",
                  f"{len(st)} of {len(got)} cases"))
    # 5. fastest effort
    fast = []
    for c in cases:
        cur = c["heightmesh"].get("effort_curve")
        if not cur or c["input"] not in ("crater", "fuji", "fbm2049", "fbm1025"):
            continue
        e0 = cur.get(0) or cur.get("0")
        hs = c["hmm"].get("inproc_seconds")
        if e0 and hs:
            fast.append((key(c), e0["seconds"] / hs, e0["triangles"] / c["hmm"]["triangles"],
                         e0["seconds"] / allowed_time(hs, 1.5)))
    if fast:
        ok = all(r[3] <= 1.0 and r[2] < 1.0 for r in fast)
        v.append(("Fastest effort (0): ≤ 1.5× hmm in process (or hmm + 0.1 s) with fewer "
                  "triangles than hmm", "MET" if ok else "NOT MET",
                  "; ".join(f"{k} {t:.2f}× time, {n:.2f}× triangles" for k, t, n, _ in fast)))
    # 6. whole command on crater and fuji
    fr = results.get("first_run") or {}
    tiny = fr.get("tiny") or {}
    rows = []
    for c in cases:
        if c["input"] not in ("crater", "fuji"):
            continue
        hc = (c["heightmesh"].get("command") or {}).get("seconds")
        pc = (c["hmm"].get("command") or {}).get("seconds")
        if hc is None or pc is None:
            continue
        allow = max(2.0 * pc, (tiny.get("command_s") or 0.0) + c["heightmesh"]["inproc_seconds"])
        rows.append((key(c), hc / pc, hc / allow))
    if rows:
        worst = max(rows, key=lambda r: r[2])
        v.append(("Whole command on crater and fuji: ≤ 2× the peer script, or ≤ the tiny "
                  "raster's command time + the in-process time",
                  "MET" if worst[2] <= 1.0 else "NOT MET",
                  "; ".join(f"{k} {x:.1f}×" for k, x, _ in rows)
                  + (f"; worst {worst[0]} at {worst[2]:.2f}× its allowance" if worst[2] > 1 else "")))
    # 7. tiny raster
    if tiny.get("command_s") is not None:
        d = tiny["command_s"] - tiny["import_floor_s"]
        v.append(("Tiny raster (33 × 33 PGM): the command within 0.25 s of the import floor "
                  "(python -c \"import numpy, numba\", same run)",
                  "MET" if d <= 0.25 else "NOT MET",
                  f"{tiny['command_s']:.2f} s against {tiny['import_floor_s']:.2f} s: {d:+.2f} s"))
    # 8. 4097²
    big = [c for c in by("fbm4097") if abs(c["bound"] - 1.0) < 1e-9]
    if big and (big[0]["heightmesh"].get("command") or {}).get("seconds"):
        hc = big[0]["heightmesh"]["command"]
        pc = big[0]["hmm"].get("command") or {}
        t = hc["seconds"] / pc["seconds"] if pc.get("seconds") else None
        m = hc["peak_rss_bytes"] / pc["peak_rss_bytes"] if pc.get("peak_rss_bytes") else None
        bps = hc["peak_rss_bytes"] / big[0]["samples"]
        ok = t is not None and t <= 2 and m is not None and m <= 1.3 and bps <= 100
        v.append(("4097² fBm at 1 m, whole command: ≤ 2× hmm's time, ≤ 1.3× its peak memory, "
                  "≤ 100 bytes per sample", "MET" if ok else "NOT MET",
                  f"{hc['seconds']:.1f} s vs {pc.get('seconds', float('nan')):.1f} s "
                  f"({t:.2f}×), peak {hc['peak_rss_bytes'] / 2 ** 30:.2f} GiB vs "
                  f"{pc.get('peak_rss_bytes', 0) / 2 ** 30:.2f} GiB ({m:.2f}×), {bps:.0f} B/sample"))
        v.append(("… resolve threshold: the 4097² command not above 5× hmm's",
                  "MET" if t is not None and t <= 5 else "NOT MET", f"{t:.2f}×"))
    else:
        v.append(("4097² fBm at 1 m, whole command", "NOT MEASURED",
                  "4097² not in this run (--sizes)" if not big else
                  big[0]["heightmesh"].get("skipped") or big[0]["heightmesh"].get("error", "")))
    # 9. cold compile
    cold = fr.get("heightmesh_cold_cache") or {}
    warm = fr.get("heightmesh_warm_cache") or {}
    if "first_s" in cold and "first_s" in warm:
        cs = cold["first_s"] - warm["first_s"]
        v.append(("First run after an install (cold cache): ≤ 15 s of compiling",
                  "MET" if cs <= 15 else "NOT MET",
                  f"{cs:.1f} s (first mesh {cold['first_s']:.1f} s cold, {warm['first_s']:.2f} s "
                  "warm)"))
    # 10. scaling
    a = [c for c in by("fbm1025") if abs(c["bound"] - 1.0) < 1e-9]
    if a and big and "inproc_seconds" in a[0]["heightmesh"] and \
            "inproc_seconds" in big[0]["heightmesh"] and "triangles" in big[0]["heightmesh"]:
        pa = a[0]["heightmesh"]["inproc_seconds"] / a[0]["heightmesh"]["triangles"]
        pb = big[0]["heightmesh"]["inproc_seconds"] / big[0]["heightmesh"]["triangles"]
        v.append(("Scaling: time per output triangle at 4097² within 1.2× of 1025² (1 m)",
                  "MET" if pb <= 1.2 * pa else "NOT MET",
                  f"{1e6 * pb:.2f} µs vs {1e6 * pa:.2f} µs per triangle ({pb / pa:.2f}×)"))
    # 11. per-level reports
    shares = [(c["heightmesh"]["level_report_share"], key(c)) for c in cases
              if c["heightmesh"].get("level_report_share") is not None]
    if shares:
        w = max(shares)
        v.append(("Per-level reports ≤ 2 % of a run", "MET" if w[0] <= 0.02 else "NOT MET",
                  f"worst {w[1]} {100 * w[0]:.1f} %, median "
                  f"{100 * float(np.median([x for x, _ in shares])):.1f} %"))
    return v


def write_md(results, path):
    L = []
    m = results["meta"]
    L.append("# heightmesh benchmark results\n")
    L.append(f"Generated by `bench/run.py` ({' '.join(m['argv'])}) on {m['date']}; "
             f"{m['machine']}; total {m['wall_seconds']:.0f} s. "
             f"Load average at start {m['loadavg_start']}, at end {m['loadavg_end']} "
             "(other work shares this machine: times are indicative).\n")
    L.append("Versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()) + ".\n")
    L.append("Every mesh is measured by `heightmesh.evaluate` at every sample (vertical error, "
             "linear interpolation in the grid triangle); on inputs up to "
             f"{XCHECK_MAX_SAMPLES:,} samples also by matplotlib.tri (column *x-check*: largest "
             "difference in max error between the two, over the three tools). Bounds are 0.1 %, "
             "0.5 % and 2 % of the height range. `×` columns are ratios to hmm (pydelatin) "
             "measured in the same run; *eq-err ×* compares triangles at equal *measured* max "
             "error (hmm's triangles interpolated log-log on its error sweep at heightmesh's "
             "measured error). ⚠ = the tool's measured max error is above its own bound. "
             "Times are medians of n runs (n in brackets when fewer than asked: cases whose "
             "runs are long get fewer, see bench/README.md).\n")
    L.append("## Verdicts against the targets\n")
    L.append("| target | verdict | measured |")
    L.append("|---|---|---|")
    for t, s, d in results["verdicts"]:
        L.append(f"| {t} | **{s}** | {d} |")
    L.append("")
    L.append("## One row per case\n")
    L.append("| input | bound | triangles hm / hmm / Martini | hm ×hmm | hm eq-err ×hmm | "
             "Martini ×hmm | max err hm / hmm / Martini | RMS hm / hmm / Martini | "
             "slivers hm / hmm | in-process s hm / hmm / Martini | ×hmm | "
             "command s hm / peer | ×peer | peak RSS MB hm / peer | x-check |")
    L.append("|" + "---|" * 15)
    for c in results["cases"]:
        hm, hp, mt = c["heightmesh"], c["hmm"], c.get("martini") or {}

        def tri(d):
            return fmt(d.get("triangles")) if "triangles" in d else "–"

        def err(d, k):
            if k not in d:
                return "–"
            s = fmt(d[k], 4)
            return s + (" ⚠" if k == "max_error" and d.get("breaks_bound") else "")

        def t(d):
            if d.get("inproc_seconds") is None:
                return "–"
            n = d.get("inproc_runs")
            return fmt(d["inproc_seconds"]) + (f" [{n}]" if n and n < results["meta"]["runs"]
                                               else "")

        def cmd(d):
            cm = d.get("command") or {}
            if cm.get("seconds") is None:
                return "–"
            n = cm.get("runs")
            return fmt(cm["seconds"]) + (f" [{n}]" if n and n < results["meta"]["runs"] else "")

        def rss(d):
            cm = d.get("command") or {}
            return fmt(cm["peak_rss_bytes"] / 2 ** 20) if cm.get("peak_rss_bytes") else "–"

        def sl(d):
            return f"{100 * d['sliver_share']:.2f} %" if "sliver_share" in d else "–"

        xs = [d.get("xcheck", {}).get("max_error_diff") for d in (hm, hp, mt)]
        xs = [x for x in xs if x is not None]
        xerr = [d.get("xcheck", {}).get("error") for d in (hm, hp, mt) if d.get("xcheck", {}).get("error")]
        xc = f"{max(xs):.1e}" if xs else ("error" if xerr else "–")
        r = c["ratios"]
        name = c["input"] + (" †" if hm.get("skipped") else "")
        L.append(
            f"| {name} | {c['bound']:g} | {tri(hm)} / {tri(hp)} / {tri(mt)} | "
            f"{fmt_x(r.get('triangles'))} | {fmt_x(r.get('triangles_equal_error'))} | "
            f"{fmt_x(r.get('martini_triangles'))} | "
            f"{err(hm, 'max_error')} / {err(hp, 'max_error')} / {err(mt, 'max_error')} | "
            f"{err(hm, 'rms_error')} / {err(hp, 'rms_error')} / {err(mt, 'rms_error')} | "
            f"{sl(hm)} / {sl(hp)} | {t(hm)} / {t(hp)} / {t(mt)} | "
            f"{fmt_x(r.get('inproc_time'))} | {cmd(hm)} / {cmd(hp)} | "
            f"{fmt_x(r.get('command_time'))} | {rss(hm)} / {rss(hp)} | {xc} |")
    L.append("")
    sk = [c for c in results["cases"] if c["heightmesh"].get("skipped")]
    if sk:
        L.append("† heightmesh not run on this case:\n")
        for c in sk:
            L.append(f"- {c['input']} @ {c['bound']:g}: {c['heightmesh']['skipped']}")
        L.append("")
    L.append("## First-run costs (fresh processes)\n")
    fr = results.get("first_run") or {}
    if fr:
        L.append(f"Input {Path(fr['input']).name}, bound {fr['bound']:g}. *import* = the "
                 "imports a run needs; *first*/*second* = the first and second mesh in the same "
                 "process. The kernels are normally loaded from the per-user cache (*warm*); "
                 "*cold* points NUMBA_CACHE_DIR at an empty directory, so every kernel compiles "
                 "(the compile time is the cold first run less the warm one).\n")
        L.append("| tool | import s | first run s | second run s |")
        L.append("|---|---|---|---|")
        for k, lab in (("pydelatin", "hmm (pydelatin)"), ("heightmesh_warm_cache",
                                                          "heightmesh, warm numba cache"),
                       ("heightmesh_cold_cache", "heightmesh, cold numba cache")):
            d = fr.get(k)
            if not d:
                continue
            if "error" in d:
                L.append(f"| {lab} | error: {d['error']} | | |")
            else:
                L.append(f"| {lab} | {d['import_s']:.2f} | {d['first_s']:.2f} | "
                         f"{d['second_s']:.2f} |")
        if fr.get("heightmesh_version_cmd_s") is not None:
            L.append(f"\n`heightmesh --version` as a command: {fr['heightmesh_version_cmd_s']:.2f} s.")
        tiny = fr.get("tiny") or {}
        if tiny.get("command_s") is not None:
            L.append(f"\nTiny raster ({tiny['raster']}, `--max-error 5`, PLY out) as a command: "
                     f"{tiny['command_s']:.2f} s (median of {len(tiny['all_command_s'])}), "
                     f"against `python -c \"import numpy, numba\"` {tiny['import_floor_s']:.2f} s "
                     "in the same run, alternating.")
        L.append("")
    curves = [(c, c["heightmesh"]["effort_curve"]) for c in results["cases"]
              if c["heightmesh"].get("effort_curve")]
    if curves:
        L.append("## Effort: triangles against time (in process, all cores)\n")
        L.append("`--effort 2` is the default. *× hmm* compares with pydelatin in the same run.\n")
        L.append("| input | bound | effort | triangles | × hmm | seconds | × hmm | slivers |")
        L.append("|---|---|---|---|---|---|---|---|")
        for c, cur in curves:
            hp = c["hmm"]
            for eff in sorted(cur, key=int):
                d = cur[eff]
                L.append(f"| {c['input']} | {c['bound']:g} | {eff} | {fmt(d['triangles'])} | "
                         f"{fmt_x(ratio(d['triangles'], hp.get('triangles')))} | "
                         f"{fmt(d['seconds'])} | {fmt_x(ratio(d['seconds'], hp.get('inproc_seconds')))} | "
                         f"{100 * d['sliver_share']:.2f} % |")
        L.append("")
        L.append("## One thread and all cores (in process, default effort)\n")
        L.append("hmm is single-threaded. *threads* = the all-core count this run had.\n")
        L.append("| input | bound | hmm s | heightmesh 1 thread s | × hmm | all cores s | × hmm | "
                 "threads | per-level reports |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for c, _ in curves:
            hm, hp = c["heightmesh"], c["hmm"]
            share = hm.get("level_report_share")
            L.append(f"| {c['input']} | {c['bound']:g} | {fmt(hp.get('inproc_seconds'))} | "
                     f"{fmt(hm.get('inproc_seconds_1thread'))} | "
                     f"{fmt_x(ratio(hm.get('inproc_seconds_1thread'), hp.get('inproc_seconds')))} | "
                     f"{fmt(hm.get('inproc_seconds'))} | "
                     f"{fmt_x(ratio(hm.get('inproc_seconds'), hp.get('inproc_seconds')))} | "
                     f"{hm.get('threads', '–')} | "
                     f"{'–' if share is None else f'{100 * share:.1f} %'} |")
        L.append("")
    L.append("## Notes\n")
    for n in results["notes"]:
        L.append(f"- {n}")
    L.append("")
    L.append("Plots (triangles against measured max error, per input): "
             + ", ".join(f"`bench/{p}`" for p in results["plots"]) + ".\n")
    tmp = str(path) + ".tmp"
    Path(tmp).write_text("\n".join(L), encoding="utf-8")
    os.replace(tmp, path)


def _json_safe(o):
    if isinstance(o, dict):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, np.bool_):
        return bool(o)
    return o


# --------------------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description="heightmesh benchmark")
    ap.add_argument("--shared", default=str(ROOT.parent / "shared"),
                    help="directory holding data/crater.pgm and data/fuji.png")
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: one 257² fBm, 1 run, no cold-cache measurement")
    ap.add_argument("--sizes", type=int, nargs="*", default=None,
                    help="fBm sizes (default 1025 2049 4097; --quick: 257)")
    ap.add_argument("--runs", type=int, default=None, help="runs per timing (default 5)")
    ap.add_argument("--budget", type=float, default=1000.0,
                    help="wall seconds for the cases; a heightmesh run projected past what "
                         "is left is skipped (and said so)")
    ap.add_argument("--rep-seconds", type=float, default=30.0,
                    help="repeat runs while they fit in this many seconds (per tool, mode, case)")
    ap.add_argument("--single-above", type=float, default=SINGLE_RUN_ABOVE,
                    help="heightmesh cases projected above this many seconds get one command "
                         "run (with --report) instead of separate in-process and command runs")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold numba cache run")
    ap.add_argument("--from-json", action="store_true",
                    help="only re-render results.md (and the verdicts) from results.json")
    args = ap.parse_args(argv)
    if args.from_json:
        return rerender(HERE / "results.json")
    if args.sizes is None:
        args.sizes = [257] if args.quick else [1025, 2049, 4097]
    if args.runs is None:
        args.runs = 1 if args.quick else 5
    for s in args.sizes:
        if not is_pow2p1(s):
            ap.error(f"fBm size {s} is not 2^k + 1")
    warnings.simplefilter("ignore")
    os.environ.setdefault("MPLBACKEND", "Agg")
    t_start = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    tmpdir = tempfile.mkdtemp(prefix="run-", dir=OUT)

    import importlib.metadata as md

    versions = {}
    for pkg in ("heightmesh", "pydelatin", "pymartini", "numpy", "numba", "matplotlib"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = "missing"
    conventions = check_conventions()
    inputs, notes = load_inputs(args)
    log(f"inputs: {', '.join(i['name'] for i in inputs)}")

    # warm the numba cache (a source edit elsewhere invalidates it) with a tiny command run
    warm_in = fbm_mod.cached(65, OUT)
    w, _, rc, tail = child([str(Path(sys.executable).parent / "heightmesh"), "mesh",
                            str(warm_in), "--max-error", "5", "-o",
                            os.path.join(tmpdir, "warm.ply"), "-q"])
    log(f"warm-up command: {w:.1f} s (exit {rc})")
    if rc != 0:
        notes.append(f"warm-up heightmesh command failed: {' | '.join(tail)}")

    first = None
    crater = next((i for i in inputs if i["name"] == "crater"), inputs[0] if inputs else None)
    if crater is not None:
        log("first-run costs …")
        _, bs = bounds_for(crater["field"])
        first = first_run_costs(crater["path"] if crater["encoding"] is None
                                else str(fbm_mod.cached(257, OUT)), bs[-1],
                                cold=not (args.quick or args.no_cold))

    budget = Budget(args.budget)
    cases = []
    curves = {}
    plots = []
    martini_cache = {}
    for inp in inputs:
        field = inp["field"]
        rows, cols = field.shape
        samples = field.valid_samples
        rng, bounds = bounds_for(field)
        do_x = samples <= XCHECK_MAX_SAMPLES
        if samples > 8_000_000:
            # the 4097² case: the 1 m (0.1 %) bound first, the others only if projected cheap
            inp["only_bound"] = 0
        square = rows == cols and is_pow2p1(rows)
        in_cases = []
        for bi, bound in enumerate(bounds):
            if inp.get("only_bound") is not None and bi != inp["only_bound"]:
                proj = budget.project(bi, samples)
                if proj is None or proj > min(args.single_above, budget.left()):
                    # huge input: the 1 m bound only (each peer case costs minutes here too)
                    notes.append(f"{inp['name']} @ {bound:g} not run: only the 1 m bound "
                                 "runs on inputs over 8 M samples unless heightmesh is "
                                 "projected cheap")
                    continue
            log(f"{inp['name']} @ {bound:g}: hmm …")
            c = {"input": inp["name"], "kind": inp["kind"], "shape": [rows, cols],
                 "samples": samples, "height_range": rng, "bound": bound,
                 "bound_fraction": BOUND_FRACTIONS[bi],
                 "max_abs_height": float(np.nanmax(np.abs(field.z)))}
            a = args
            if inp["kind"] == "sample":  # small synthetic samples: fewer repeats
                a = argparse.Namespace(**dict(vars(args), rep_seconds=args.rep_seconds / 3))
            c["hmm"] = run_hmm(inp, bound, a, do_x, tmpdir)
            if square:
                log("  martini …")
                c["martini"] = run_martini(inp, bound, a, do_x, martini_cache)
            else:
                c["martini"] = None
            log(f"  heightmesh (projected {budget.project(bi, samples) or 0:.0f} s, "
                f"{budget.left():.0f} s budget left) …")
            try:
                c["heightmesh"] = run_heightmesh(inp, bi, bound, a, do_x, tmpdir, budget)
            except Exception as exc:  # noqa: BLE001 - report it, keep the others
                c["heightmesh"] = {"error": f"{type(exc).__name__}: {exc}"}
            hm = c["heightmesh"]
            log(f"  hm {hm.get('triangles')} tris {hm.get('inproc_seconds')} s | hmm "
                f"{c['hmm']['triangles']} tris {c['hmm']['inproc_seconds']:.3f} s")
            in_cases.append(c)
        if samples <= SWEEP_MAX_SAMPLES:
            log(f"{inp['name']}: error sweep …")
            curves[inp["name"]] = sweep(inp, martini_cache)
        else:
            curves[inp["name"]] = {"hmm": [], "martini": []}
        for c in in_cases:
            hm, hp, mt = c["heightmesh"], c["hmm"], c["martini"] or {}
            r = {"triangles": ratio(hm.get("triangles"), hp.get("triangles")),
                 "martini_triangles": ratio(mt.get("triangles"), hp.get("triangles")),
                 "inproc_time": ratio(hm.get("inproc_seconds"), hp.get("inproc_seconds")),
                 "martini_inproc_time": ratio(mt.get("inproc_seconds"),
                                              hp.get("inproc_seconds")),
                 "command_time": ratio((hm.get("command") or {}).get("seconds"),
                                       (hp.get("command") or {}).get("seconds")),
                 "peak_rss": ratio((hm.get("command") or {}).get("peak_rss_bytes"),
                                   (hp.get("command") or {}).get("peak_rss_bytes"))}
            curve = [(p["max_error"], p["triangles"]) for p in curves[inp["name"]]["hmm"]]
            curve += [(x["hmm"]["max_error"], x["hmm"]["triangles"]) for x in in_cases]
            if "max_error" in hm:
                t_eq, how = interp_triangles(curve, hm["max_error"])
                r["hmm_triangles_at_hm_error"] = t_eq
                r["equal_error_how"] = how
                r["triangles_equal_error"] = ratio(hm["triangles"], t_eq)
            c["ratios"] = r
        cases.extend(in_cases)
        png = f"{inp['name']}.png"
        try:
            plot(inp["name"], in_cases, curves[inp["name"]], HERE / png)
            plots.append(png)
        except Exception as exc:  # noqa: BLE001
            notes.append(f"plot for {inp['name']} failed: {exc}")
        del inp["field"]
        martini_cache.clear()

    notes += [i["note"] and f"{i['name']}: {i['note']}" for i in inputs if i["note"]]
    notes.append("Peer vertex conventions checked on a one-spike terrain: pydelatin gives "
                 "(x = col, y = rows − 1 − row, z); pymartini, given the (rows, cols) float32 "
                 "array, gives (x = col, y = row) — no transposition in this version.")
    notes.append("Martini timing = create_tile + get_mesh per call (what a one-shot user pays); "
                 "Martini(n) set-up and get_mesh alone are in results.json. Martini runs only "
                 "on (2^k + 1)² inputs.")
    notes.append("Whole command: `heightmesh mesh IN --max-error E -o out.ply -q` against "
                 "`python bench/peer_cli.py IN --max-error E -o out.ply` (same file, same PLY "
                 "format); peak RSS is each child's own ru_maxrss (os.wait4).")
    notes.append(f"Slivers: triangles whose smallest angle in the grid plane (unit cells) is "
                 f"under {SLIVER_DEG:g}°.")
    wall = time.perf_counter() - t_start
    results = {
        "meta": {"argv": ["bench/run.py"] + (argv if argv is not None else sys.argv[1:]),
                 "date": _dt.datetime.now().isoformat(timespec="seconds"),
                 "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python "
                            f"{platform.python_version()}",
                 "versions": versions, "runs": args.runs, "rep_seconds": args.rep_seconds,
                 "budget_seconds": args.budget, "sizes": args.sizes,
                 "bound_fractions": list(BOUND_FRACTIONS), "wall_seconds": wall,
                 "loadavg_start": None, "loadavg_end": " ".join(
                     f"{x:.2f}" for x in os.getloadavg())},
        "conventions": conventions, "first_run": first, "cases": cases, "curves": curves,
        "plots": plots, "notes": [n for n in notes if n],
    }
    results["meta"]["loadavg_start"] = LOAD_START
    results["verdicts"] = verdicts(results)
    tmp = HERE / "results.json.tmp"
    tmp.write_text(json.dumps(_json_safe(results), indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, HERE / "results.json")
    write_md(results, HERE / "results.md")
    shutil.rmtree(tmpdir, ignore_errors=True)
    log(f"done in {wall:.0f} s: bench/results.md, bench/results.json, "
        + ", ".join(f"bench/{p}" for p in plots))
    for t, s, d in results["verdicts"]:
        log(f"  [{s}] {t}: {d}")
    return 0


def rerender(path):
    """Rebuild the verdicts and results.md from a results.json (bound flags recomputed)."""
    results = json.loads(Path(path).read_text(encoding="utf-8"))
    for c in results["cases"]:
        zmax = c.get("max_abs_height")
        if zmax is None:
            continue
        for tool in ("heightmesh", "hmm", "martini"):
            d = c.get(tool) or {}
            if "max_error" in d:
                d["breaks_bound"] = breaks(d["max_error"], c["bound"], zmax_abs=zmax)
    results["verdicts"] = verdicts(results)
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(_json_safe(results), indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)
    write_md(results, HERE / "results.md")
    for t, s, d in results["verdicts"]:
        log(f"  [{s}] {t}: {d}")
    return 0


LOAD_START = " ".join(f"{x:.2f}" for x in os.getloadavg())

if __name__ == "__main__":
    sys.exit(main())
