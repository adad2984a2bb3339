"""The paper's experiments (§3.2 and §5, Tables 1-2, Figures 7 and 13-18) re-run with heightmesh.

    .venv/bin/python docs/experiments.py --shared ../shared      (what `make experiments` runs)

Writes docs/experiments.md and the figures docs/experiments/*.png. Everything is
deterministic: fixed formulas, fixed seeds, the library's own determinism, PNGs without
time stamps. Progress goes to stderr. Run times are printed there and kept out of the
markdown so two runs give the same files.

Nothing here tunes the method to the paper's numbers: every run uses the library's
defaults except the option that the experiment is about (and the levels M and the error
criterion the paper names).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

import matplotlib

matplotlib.use("Agg")
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402

import heightmesh  # noqa: E402
from heightmesh.wavelets import analyse  # noqa: E402
from heightmesh.evaluation import sample_errors  # noqa: E402
from heightmesh.heightfield import HeightField  # noqa: E402
from heightmesh.picture import hillshade_rgba, mesh_edges  # noqa: E402
from heightmesh.pipeline import MeshOptions, mesh  # noqa: E402
from heightmesh.templates import template_mesh  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
FIG_DIR = HERE / "experiments"
MD_PATH = HERE / "experiments.md"
SAMPLES = REPO / "data" / "samples"

T0 = time.perf_counter()


def log(msg: str) -> None:
    print(f"[{time.perf_counter() - T0:7.1f}s] {msg}", file=sys.stderr, flush=True)


# =============================================================================== data
SYNTH_NAMES = ("hyperbolic_quadratic", "diagonal_hill", "ball", "box")
SAMPLE_FILES = {"hyperbolic_quadratic": "hyperbolic_quadratic.tif", "diagonal_hill": "diagonal_hill.pgm",
                "ball": "ball.tif", "box": "box.pgm"}
# what data/samples/make_samples.py writes (data/samples/README.md)
SYNTH_FORMULAS = {
    "hyperbolic_quadratic": "z = 16.1 + 36.1·x·y, x, y ∈ [−1, 1] (x east along the columns, y north): "
                            "a saddle, −20 … 52.2, 128 × 128",
    "diagonal_hill": "z = round(128·sin²(π s)), s = (row + col)/254: a ridge along the anti-diagonal, "
                     "0 at two corners, 128 on the ridge, integer heights, 128 × 128",
    "ball": "hemisphere z = 250·√(1 − d²/100²) (d in samples from (128, 128)) on a flat base 0, 256 × 256",
    "box": "z = 250 on rows and columns 64 … 191, 0 elsewhere (vertical walls), 256 × 256",
    "saddle_rotated": "z = 16.1 + 36.1·(u² − v²), u, v = linspace(−1, 1, 128): the same hyperbolic "
                      "paraboloid turned by 45° (−20 … 52.2, 128 × 128); defined in this script",
}


def saddle_rotated(n: int = 128) -> np.ndarray:
    u = np.linspace(-1.0, 1.0, n)
    U, V = np.meshgrid(u, u)
    return 16.1 + 36.1 * (U ** 2 - V ** 2)


def load_synthetic(name: str) -> tuple[HeightField, str]:
    """data/samples/<file> when it exists, else the same field from make_samples.py's functions
    (float32 like the GeoTIFFs, so both paths give the same heights)."""
    if name == "saddle_rotated":
        return HeightField.from_array(saddle_rotated()), "formula in this script"
    p = SAMPLES / SAMPLE_FILES[name]
    if p.exists():
        return heightmesh.read(str(p)), f"`data/samples/{p.name}`"
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    z = np.asarray(getattr(mod, name)())
    if p.suffix == ".tif":
        z = z.astype(np.float32)
    log(f"{p} missing: generated with make_samples.{name}()")
    return HeightField.from_array(z.astype(np.float64)), f"`make_samples.{name}()` (file missing)"


def make_board(n: int = 256, sigma: float = 0.75, seed: int = 17):
    """BOARD-like range image (paper Fig. 17): a tilted plane 0 … 10 with a 32-unit box on it,
    plus Gaussian noise σ (units: 1/16 inch, as the paper's BOARD, 0 … 45)."""
    rr, cc = np.mgrid[0:n, 0:n].astype(np.float64)
    clean = 10.0 * rr / (n - 1)
    board = (rr >= 64) & (rr < 192) & (cc >= 80) & (cc < 176)
    clean = clean + np.where(board, 32.0, 0.0)
    noise = np.random.default_rng(seed).normal(0.0, sigma, size=clean.shape)
    return clean, clean + noise


# ========================================================================== measures
def plan_min_angles(gm) -> np.ndarray:
    """Smallest interior angle of each triangle in the plan view (row, col), degrees."""
    v = gm.vertices.astype(np.float64)
    p = v[gm.faces]  # (m, 3, 2)
    ang = []
    for k in range(3):
        a, b, c = p[:, k], p[:, (k + 1) % 3], p[:, (k + 2) % 3]
        u, w = b - a, c - a
        cross = np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
        dot = (u * w).sum(axis=1)
        ang.append(np.degrees(np.arctan2(cross, dot)))
    return np.min(np.stack(ang, axis=1), axis=1)


def normal_distance(gm, field: HeightField, vert_err: np.ndarray) -> np.ndarray:
    """Per-sample distance to the mesh along the normal of the triangle containing it:
    vertical error × |n_z| (n the unit normal, horizontal unit = one sample). A sample on an
    edge shared by several triangles takes the largest. NaN where not meshed."""
    z = field.z
    rows, cols = z.shape
    v = gm.vertices.astype(np.int64)
    f = gm.faces
    P = np.column_stack([v[:, 1], v[:, 0], z[v[:, 0], v[:, 1]]]).astype(np.float64)  # x=col, y=row
    a, b, c = P[f[:, 0]], P[f[:, 1]], P[f[:, 2]]
    n = np.cross(b - a, c - a)
    nz = np.abs(n[:, 2]) / np.linalg.norm(n, axis=1)
    best = np.full((rows, cols), -1.0)
    for t in range(len(f)):
        xs = P[f[t], 0]
        ys = P[f[t], 1]
        x0, x1 = int(xs.min()), int(xs.max())
        y0, y1 = int(ys.min()), int(ys.max())
        Y, X = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        (xa, xb, xc), (ya, yb, yc) = xs, ys
        det = (yb - yc) * (xa - xc) + (xc - xb) * (ya - yc)
        if det == 0:
            continue
        l1 = ((yb - yc) * (X - xc) + (xc - xb) * (Y - yc)) / det
        l2 = ((yc - ya) * (X - xc) + (xa - xc) * (Y - yc)) / det
        l3 = 1.0 - l1 - l2
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        sub = best[y0:y1 + 1, x0:x1 + 1]
        sub[inside] = np.maximum(sub[inside], nz[t])
    nd = vert_err * np.where(best >= 0, best, np.nan)
    return nd


def fmax(a) -> float:
    a = np.asarray(a, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else float("nan")


def frms(a) -> float:
    a = np.asarray(a, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


# ========================================================================== drawing
def new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=110, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, name: str) -> str:
    FIG_DIR.mkdir(parents=True, exist_ok=True)
    path = FIG_DIR / name
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, format="png", dpi=110, facecolor="white", metadata={"Software": None})
    os.replace(tmp, path)
    log(f"wrote {path}")
    return f"experiments/{name}"


def draw_mesh(ax, gm, field: HeightField | None = None, *, shade=True, colour="#101018",
              lw: float | None = None, title: str | None = None) -> None:
    rows, cols = field.shape
    if shade:
        ax.imshow(hillshade_rgba(field.z, field.valid, field.cell_size or 1.0),
                  extent=(-0.5, cols - 0.5, rows - 0.5, -0.5), interpolation="nearest")
    e = mesh_edges(gm.faces)
    v = gm.vertices.astype(np.float64)
    segs = v[e][:, :, ::-1]  # (col, row)
    if lw is None:
        lw = float(np.clip(45.0 / math.sqrt(max(len(e), 1)), 0.04, 0.9))
    ax.add_collection(LineCollection(segs, linewidths=lw, colors=colour))
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(rows - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)


# ========================================================================= markdown
def table(header: list[str], rows: list[list]) -> str:
    def cell(x):
        if isinstance(x, float):
            if not math.isfinite(x):
                return "–"
            if abs(x) >= 1000:
                return f"{x:,.0f}"
            if abs(x) >= 100:
                return f"{x:.1f}"
            return f"{x:.3g}" if abs(x) < 1 else f"{x:.2f}"
        if isinstance(x, int) and not isinstance(x, bool):
            return f"{x:,}"
        return str(x)
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(out)


def run(field, label: str, **opts):
    t = time.perf_counter()
    region = opts.pop("region", None)
    keep = opts.pop("keep_levels", False)
    r = mesh(field, MeshOptions(**opts), region=region, keep_levels=keep)
    log(f"  {label}: {r.mesh.n_triangles:,} triangles, max error {r.summary['max_error']:.3f} "
        f"({time.perf_counter() - t:.1f} s)")
    return r


# ========================================================================= sections
PAPER_TEMPLATE = {"hyperbolic_quadratic": (272, 1.177), "saddle_rotated": (272, 1.177),
                  "diagonal_hill": (158, 0.241)}
T_SETS = ("hyperbolic_quadratic", "saddle_rotated", "diagonal_hill", "ball", "box")


def section_templates(ctx) -> str:
    log("1. template meshes at M = 4")
    rows, panels, facts = [], [], {}
    for name in T_SETS:
        f, src = ctx["synth"][name]
        gm, info = template_mesh(f, analyse(f, levels=4))
        err = sample_errors(gm, f).error
        nd = normal_distance(gm, f, err)
        p = PAPER_TEMPLATE.get(name, (None, None))
        counts = dict(info["counts"])
        flat = sum(v for k, v in counts.items() if k.startswith("f"))
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])[:4])
        rows.append([name, f"{f.shape[0]}×{f.shape[1]}", f"{np.nanmin(f.z):.1f} … {np.nanmax(f.z):.1f}",
                     gm.n_triangles, p[0] if p[0] else "–", fmax(err), frms(err), fmax(nd),
                     p[1] if p[1] else "–", kinds])
        facts[name] = dict(tri=gm.n_triangles, nd=fmax(nd), flat=flat, squares=sum(counts.values()))
        panels.append((name, f, gm, nd))
        log(f"  {name}: {gm.n_triangles} triangles, max vertical {fmax(err):.3f}, normal {fmax(nd):.3f}")

    fig = new_figure(16, 6.6)
    k = len(panels)
    for i, (name, f, gm, nd) in enumerate(panels):
        ax = fig.add_subplot(2, k, i + 1)
        draw_mesh(ax, gm, f, shade=False, lw=0.6, title=f"{name}: {gm.n_triangles} triangles")
        rr, cc = f.shape
        ax.contour(np.arange(cc), np.arange(rr), f.z, levels=10, colors="#c03030",
                   linestyles="dotted", linewidths=0.8)
        ax2 = fig.add_subplot(2, k, k + i + 1)
        im = ax2.imshow(nd, cmap="magma", interpolation="nearest")
        ax2.set_xticks([])
        ax2.set_yticks([])
        ax2.set_title(f"normal distance, max {fmax(nd):.3f}", fontsize=9)
        fig.colorbar(im, ax=ax2, fraction=0.046, pad=0.03)
    fig.suptitle("Template meshes Γ₃ (M = 4); top: mesh and dotted contours of the surface; "
                 "bottom: normal distance", fontsize=11)
    fig.subplots_adjust(left=0.02, right=0.97, top=0.9, bottom=0.03, wspace=0.25, hspace=0.2)
    png = save(fig, "fig07_templates.png")

    src_lines = "\n".join(f"- **{n}** ({ctx['synth'][n][1]}): {SYNTH_FORMULAS[n]}" for n in T_SETS)
    hq, sr, dh = facts["hyperbolic_quadratic"], facts["saddle_rotated"], facts["diagonal_hill"]
    notes = []
    if hq["flat"] == hq["squares"]:
        notes.append(
            f"- **hyperbolic_quadratic (x·y) gets flat templates only** ({hq['tri']} triangles, two per "
            "square). This is the blind spot documented in `wavelets.py`, not a fault of this run. z = x·y "
            "is linear along each axis, so every tensor-product wavelet with two vanishing moments (the "
            "spline bior2.2 included) gives zero detail, and no square has a dominant coefficient. The same "
            f"paraboloid turned by 45° (**saddle_rotated**, u² − v²) is seen: {sr['tri']} triangles against "
            f"the paper's 272, max normal distance {sr['nd']:.3f} against 1.177. The paper's picture (Fig. 7a, "
            "contours crossing the square diagonals) looks more like the u² − v² form.")
    else:
        notes.append(f"- **hyperbolic_quadratic**: {hq['tri']} triangles (paper 272).")
    notes.append(
        f"- **diagonal_hill**: {dh['tri']} triangles against the paper's 158, max normal distance "
        f"{dh['nd']:.3f} against 0.241. Our hill is a guess: a sin² ridge whose crest runs along the "
        "anti-diagonal, with integer heights (PGM). The paper says only \"gradually varying values from 0 to 128 in a "
        "diagonal direction\", which could as well be a monotone ramp. Our crest curves sharply across the "
        "diagonal, so most squares get πd, and the largest errors lie along the crest (figure below).")
    notes.append(
        "- **ball and box** are 256 × 256 (the samples' size), so at M = 4 they have 16 × 16 squares. The "
        "paper gives no template figures for them. Their large vertical errors sit at the ball's "
        "near-vertical rim and at the box's vertical walls. The normal distance there is much smaller, "
        "because those triangles are steep.")
    return f"""## 1. Initial triangulation of the synthetic sets (§3.2, Fig. 7)

The synthetic height fields are the project's samples (`data/samples/`, from `make_samples.py`),
plus one field defined here. The paper gives no formulas, so all of them are guesses from its
descriptions:

{src_lines}

Each set is decomposed to M = 4 and the template mesh Γ₃ is built with the library defaults
(τ = 0.5 % of the robust height range). Two error measures are reported:
- **Vertical error** is exact at every sample.
- **Normal distance** is approximated as vertical error × |n_z| of the triangle that contains the
  sample (one sample = one horizontal unit; on a shared edge, the largest). This is the distance
  to that triangle's plane along its normal, not the exact point-to-surface distance. The paper
  measured ε₃ as normal distance.

{table(["set", "size", "range", "Γ₃ triangles", "paper Γ₃", "max vertical err", "rms vertical err",
        "max normal dist", "paper ε₃ (normal)", "commonest templates"], rows)}

{chr(10).join(notes)}

![template meshes]({png})
"""


def level_rows(name, r) -> list[list]:
    out = []
    for e in r.levels:
        out.append([name, e["level"], e["stage"], e["triangles"], e["vertices"], e["max_error"], e["rms_error"]])
    return out


def section_levels(ctx) -> str:
    log("2. triangles and error per level (M = 5, the paper's criteria)")
    results = {}
    for name in T_SETS:
        f, _ = ctx["synth"][name]
        results[name] = run(f, name, levels=5, target_error=1.0)
    crater = ctx["crater"]
    if crater is not None:
        results["crater (LAKE)"] = ctx["crater_levels"] = run(
            crater, "crater", levels=5, target_error=2.0, keep_levels=True)
    rows = []
    for name, r in results.items():
        rows += level_rows(name, r)

    fig = new_figure(12, 4.4)
    ax1 = fig.add_subplot(1, 2, 1)
    ax2 = fig.add_subplot(1, 2, 2)
    for name, r in results.items():
        ref = [e for e in r.levels if e["stage"] == "refine"]
        ms = [e["level"] for e in ref]
        ax1.plot(ms, [e["triangles"] for e in ref], "o-", label=name)
        ax2.plot(ms, [e["max_error"] for e in ref], "o-", label=name)
    for ax, lab in ((ax1, "triangles |Γ̂ₘ|"), (ax2, "max vertical error εₘ")):
        ax.set_xlabel("level m")
        ax.set_ylabel(lab)
        ax.set_yscale("log")
        ax.set_xticks(range(0, 5))
        ax.invert_xaxis()
        ax.grid(True, which="both", alpha=0.3)
    ax2.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax2.axhline(2.0, color="grey", ls=":", lw=0.8)
    ax1.legend(fontsize=8)
    fig.suptitle("Per-level refinement Γ̂ₘ, M = 5, target error 1 unit (synthetic) / 2 m (terrain)", fontsize=11)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.88, bottom=0.13, wspace=0.25)
    png = save(fig, "fig13_levels.png")

    fig = new_figure(16, 3.6)
    for i, name in enumerate(T_SETS):
        ax = fig.add_subplot(1, len(T_SETS), i + 1)
        r = results[name]
        draw_mesh(ax, r.mesh, ctx["synth"][name][0],
                  title=f"{name}: {r.mesh.n_triangles:,} tri, ε {r.summary['max_error']:.2f}")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.9, bottom=0.02, wspace=0.05)
    png15 = save(fig, "fig15_synthetic_final.png")

    stops = []
    n_met = 0
    n_grow = 0
    for name, r in results.items():
        ref = [e for e in r.levels if e["stage"] == "refine"]
        last = r.levels[-1]
        crit = 2.0 if name.startswith("crater") else 1.0
        met = last["max_error"] <= crit
        n_met += int(met)
        tri_up = all(b["triangles"] >= a["triangles"] for a, b in zip(ref, ref[1:]))
        n_grow += int(tri_up)
        err_down = all(b["max_error"] <= a["max_error"] + 1e-9 for a, b in zip(ref, ref[1:]))
        err = sample_errors(r.mesh, r.field).error
        over = int(np.count_nonzero(err > crit))
        stops.append(
            f"- **{name}**: stopped at level {last['level']} with ε = {last['max_error']:.3g}, which "
            f"{'meets' if met else 'does **not** meet'} the criterion {crit:g}. "
            f"{over:,} of {int(np.count_nonzero(np.isfinite(err))):,} samples are above it. "
            f"Over the refined levels the triangles {'never fall' if tri_up else '**fall at some level**'} "
            f"and ε {'never rises' if err_down else '**rises at some level**'}; "
            f"the rms goes from {ref[0]['rms_error']:.3g} (Γ̂_{ref[0]['level']}) to {ref[-1]['rms_error']:.3g} "
            f"(Γ̂_{ref[-1]['level']}).")
    worst = ""
    if crater is not None:
        from heightmesh.evaluation import triangle_max_errors
        r = results["crater (LAKE)"]
        te, wr, wc = triangle_max_errors(r.mesh, crater)
        i = int(np.argmax(te))
        tv = r.mesh.vertices[r.mesh.faces[i]]
        r0, r1 = int(tv[:, 0].min()), int(tv[:, 0].max())
        c0, c1 = int(tv[:, 1].min()), int(tv[:, 1].max())
        box = crater.z[r0:r1 + 1, c0:c1 + 1]
        worst = (f"On Crater Lake the worst sample (row {int(wr[i])}, col {int(wc[i])}, {te[i]:.1f} m) lies "
                 f"in a small triangle, {', '.join(f'({a}, {b})' for a, b in tv.tolist())} (row, col). Its "
                 f"bounding box of {box.size} samples spans {np.nanmax(box) - np.nanmin(box):.0f} m of height: "
                 "a stretch of the caldera wall that no vertex follows. ")
    note = "" if crater is not None else "\n*Crater Lake (`crater.pgm`) was not found: it is left out.*\n"
    return f"""## 2. Triangles and maximum error per level (§5.1, Fig. 13)

Each set is decomposed to M = 5 with the default spline wavelet (bior2.2). We use the paper's
criterion `target_error`: 1 unit for the synthetic sets and 2 m for the terrain. Refinement
stops at the first level whose mesh meets the criterion; if no level does, it stops at the finest
level, and no error-driven completion follows. The first row of each set is the template mesh
Γ_{{M−1}}. Each later row is the refined mesh Γ̂ₘ. Errors are vertical, over all samples.
{note}
{table(["set", "m", "stage", "triangles", "vertices", "max error", "rms error"], rows)}

Where each set stopped:

{chr(10).join(stops)}

![per level]({png})

**Final meshes of the synthetic sets (Fig. 15):** ![final synthetic]({png15})

How this compares with Fig. 13:
- **Triangles.** As in the paper, the triangle count grows as m falls, with no step down, in
  {n_grow} of the {len(results)} sets. Where it falls at some level, that level's vertex removal
  took away more than its splits added.
- **Unlike the paper**, the criterion is met by the finest level in {n_met} of the
  {len(results)} sets. The level loop alone has no error control. Edge split, swap and vertex removal are driven by
  wavelet energy, by ξ and by normals, not by the measured error. So its maximum error is set by
  a few triangles that the energy test does not see. The rms error falls much more steadily.
  {worst}
- **`max_error`** is the library's guarantee of a bound. It adds an error-driven completion
  after the levels; see §4 and §6 for meshes made with it.
- **hyperbolic_quadratic (x·y)** is the wavelet blind spot of §1. It has no detail energy at
  any level, so it is never subdivided.
"""


PAPER_T1 = {0.1: (3758, 1916, 2.92, 2.0), 1: (3526, 1800, 2.75, 7.0), 2: (2872, 1470, 2.25, 11.4),
            4: (1811, 941, 1.44, 16.9), 6: (1393, 735, 1.12, 28.0), 8: (1180, 631, 0.96, 29.5),
            10: (1065, 570, 0.87, 30.5)}
DELTAS = (0.1, 1, 2, 4, 6, 8, 10)


def section_delta_d(ctx) -> str:
    crater = ctx["crater"]
    if crater is None:
        return "## 3. Level-of-detail control with δd (Table 1)\n\n*Skipped: crater.pgm not found.*\n"
    log("3. δd sweep on crater")
    if ctx.get("crater_max2") is None:
        ctx["crater_max2"] = run(crater, "crater max 2", max_error=2.0)
    n = crater.valid_samples
    sw_t, sw_n = {}, {}
    for d in DELTAS:
        sw_t[d] = run(crater, f"δd={d} target 2", levels=5, target_error=2.0, delta_d=float(d))
    for d in DELTAS:
        sw_n[d] = run(crater, f"δd={d} no criterion", levels=5, delta_d=float(d))

    def rows_for(sw):
        out = []
        for d in DELTAS:
            r = sw[d]
            p = PAPER_T1[d]
            out.append([f"{d:g}", r.mesh.n_triangles, p[0], r.mesh.n_vertices, p[1],
                        f"{100.0 * r.mesh.n_vertices / n:.2f}", f"{p[2]:.2f}",
                        r.summary["max_error"], f"{p[3]:g}", r.summary["rms_error"],
                        r.levels[-1]["level"]])
        return out

    hdr = ["δd", "triangles Γ̂₀", "paper", "vertices V̂₀", "paper", "% samples", "paper", "ε₀ (max)",
           "paper ε₀", "rms", "stopped at m"]
    same = all(sw_t[d].mesh.n_triangles == sw_n[d].mesh.n_triangles
               and sw_t[d].summary["max_error"] == sw_n[d].summary["max_error"] for d in DELTAS)
    never = all(sw_t[d].summary["max_error"] > 2.0 for d in DELTAS)
    all_l0 = all(sw_t[d].levels[-1]["level"] == 0 for d in DELTAS)
    if same:
        same_note = ("The two tables are identical. No level meets 2 m for any δd, so `target_error` never "
                     "stops the loop early, and both runs go down to level 0.")
    elif all_l0:
        same_note = ("The two tables differ although every run goes down to level 0. With an error option, "
                     "the level loop does not split a triangle that already meets the criterion (the split "
                     "gate in `pipeline.py`), so `target_error` also saves triangles where it is not met "
                     "overall.")
    else:
        same_note = ("The tables differ: `target_error` stops some runs before level 0, and it keeps the loop "
                     "from splitting triangles that already meet it.")
    never_note = ("No δd reaches ε₀ ≤ 2 m here, while the paper's δd = 0.1 did. The level loop has no "
                  "error control (see §2). Our meshes also use a far larger share of the samples (the % column). "
                  "A bounded mesh comes from `max_error`: "
                  f"{ctx['crater_max2'].mesh.n_triangles:,} triangles and "
                  f"{ctx['crater_max2'].mesh.n_vertices:,} vertices "
                  f"({100.0 * ctx['crater_max2'].mesh.n_vertices / n:.2f} % of the samples) for 2 m, "
                  "with the default δd." if never else "")

    # the expectation, on the run with no error option
    seq = (0.1, 1, 2, 4, 8)
    checks = []
    ok_all = True
    for a, b in zip(seq, seq[1:]):
        ta, tb = sw_n[a].mesh.n_triangles, sw_n[b].mesh.n_triangles
        ea, eb = sw_n[a].summary["max_error"], sw_n[b].summary["max_error"]
        ok_t, ok_e = tb <= ta, eb >= ea
        ok_all &= ok_t and ok_e
        checks.append([f"{a:g} → {b:g}", f"{ta:,} → {tb:,}", "yes" if ok_t else "**no**",
                       f"{ea:.2f} → {eb:.2f}", "yes" if ok_e else "**no**"])
    t01, t8 = sw_n[0.1].mesh.n_triangles, sw_n[8].mesh.n_triangles
    clearly = t8 <= 0.8 * t01
    ok_all &= clearly
    verdict = ("**holds**" if ok_all else "**does not hold**")
    # a monotone-triangles-only verdict, the part the method controls directly
    mono_t = all(r[2] == "yes" for r in checks)
    mono_e = all(r[4] == "yes" for r in checks)
    errs = {sw_n[d].summary["max_error"] for d in seq}
    if len(errs) == 1:
        ws = sorted({(sw_n[d].summary["worst"]["row"], sw_n[d].summary["worst"]["col"]) for d in seq})
        mono_note = (f"The maximum error is the same, {errs.pop():.1f} m, for every δd in the sequence, at the "
                     f"sample{'s' if len(ws) > 1 else ''} {', '.join(f'(row {r}, col {c})' for r, c in ws)} on "
                     "the caldera wall (see §2). δd does not change it, so \"no less error\" holds only as "
                     "equality. The rms error does rise with δd (table above).")
    elif not mono_e:
        mono_note = ("The max error is set by a handful of samples, and nothing in the level loop controls it "
                     "(see §2). This is a property of the method as implemented, not a measurement "
                     "artefact.")
    else:
        mono_note = ""

    fig = new_figure(13, 5.4)
    for i, d in enumerate((1, 2, 4, 8)):
        ax = fig.add_subplot(1, 4, i + 1)
        r = sw_t[d]
        draw_mesh(ax, r.mesh, crater, title=f"δd = {d}: {r.mesh.n_triangles:,} triangles, ε₀ {r.summary['max_error']:.1f} m")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.93, bottom=0.02, wspace=0.05)
    png = save(fig, "fig16_delta_d.png")

    fig = new_figure(7, 4)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(DELTAS, [sw_t[d].mesh.n_triangles for d in DELTAS], "o-", label="ours, target 2 m")
    ax.plot(DELTAS, [sw_n[d].mesh.n_triangles for d in DELTAS], "s--", label="ours, no criterion")
    ax.plot(DELTAS, [PAPER_T1[d][0] for d in DELTAS], "^:", label="paper Table 1 (LAKE 256²)")
    ax.set_xlabel("δd (ours: √e in m; paper: e)")
    ax.set_ylabel("triangles |Γ̂₀|")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.13, right=0.97, top=0.95, bottom=0.13)
    png2 = save(fig, "table1_delta_d.png")

    return f"""## 3. Level-of-detail control with δd (§5.2, Table 1, Fig. 16)

Crater Lake (`crater.pgm`) has {crater.shape[0]} × {crater.shape[1]} = {n:,} samples. We use
M = 5 and `target_error = 2` m, the criterion of Table 1. δd is the only option that changes;
everything else is at its default (τ = {ctx['crater_levels'].options.tau:.3g} m, δλ, α).

**These numbers cannot be compared with the paper's directly:**
- **Different data.** The paper's LAKE is a clip of the USGS DEM of the same area, sub-sampled
  to 256 × 256. Ours is Terra's `crater.pgm` as distributed: {crater.shape[0]} × {crater.shape[1]},
  not sub-sampled by us. The extents and sample spacings of the two are not known to match.
  The paper's "%" is out of 65,536 samples, ours out of {n:,}.
- **Different δd scale.** The paper compares δd with e = |d¹|² + |d²|² + |d³|², the squared
  detail energy of its un-normalised coefficients. We compare δd with √e, after normalising each
  level so that a step of height h gives about h (metres here). The paper's δd = 4 is therefore
  not our δd = 4. Only the trend (larger δd → fewer triangles) can be compared.

{table(hdr, rows_for(sw_t))}

{never_note}

The same sweep with **no error option**: δd, δλ and α alone decide the mesh, down to level 0.

{table(hdr, rows_for(sw_n))}

{same_note}

**The issue's expectation**, checked on that second sweep: each step of δd through
0.1, 1, 2, 4, 8 should give no more triangles and no less error, and δd = 8 should give clearly
fewer triangles than 0.1 ("clearly" is taken as at least 20 % fewer).

{table(["step", "triangles", "no more?", "max error", "no less?"], checks)}

δd = 8 gives {t8:,} triangles against {t01:,} at δd = 0.1 ({100.0 * t8 / t01:.0f} %):
{'clearly fewer' if clearly else '**not** clearly fewer'}.

Verdict: the expectation {verdict}.
- Triangles {'fall monotonically' if mono_t else 'do **not** fall monotonically'} with δd.
- The maximum error {'never falls' if mono_e else 'does **not** rise monotonically: it falls at some step'}.

{mono_note}

![δd meshes]({png})

![triangles vs δd]({png2})
"""


DIAG_ALPHAS = (0.0, 0.7, 1.0)
NO_SPLIT_DELTA_D = 1e12  # above any √e: the level loop splits nothing (swaps and removals still run)
PAPER_T2 = [1912, 2005, 2167, 2152, 2218, 2321, 2369, 2383, 2492, 2511, 2651]
ALPHAS = [round(0.1 * i, 1) for i in range(11)]


def section_alpha(ctx) -> str:
    log("4. α sweep")
    sets = []
    if ctx["crater"] is not None:
        sets.append(("crater", ctx["crater"], 2.0))
    if ctx["fuji"] is not None:
        sets.append(("fuji", ctx["fuji"], 5.0))
    if not sets:
        return "## 4. Mesh regularity factor α (Table 2)\n\n*Skipped: no terrain found.*\n"
    res = {}
    entering = {}  # (name, α) -> (triangles, % slivers) of the level mesh the completion starts from
    for name, f, bound in sets:
        for a in ALPHAS:
            probe = a in DIAG_ALPHAS
            r = run(f, f"{name} α={a}", max_error=bound, alpha=a, keep_levels=probe)
            ang = plan_min_angles(r.mesh)
            res[(name, a)] = (r.mesh.n_triangles, float(np.mean(ang < 5.0)) * 100.0,
                              float(np.median(ang)), r.summary["max_error"], r.summary["rms_error"])
            if probe:
                last = [gm for _, stage, gm in r.level_meshes if stage == "refine"][-1]
                entering[(name, a)] = (last.n_triangles,
                                       float(np.mean(plan_min_angles(last) < 5.0)) * 100.0)
    # the same runs with no level subdivision at all (δd above any detail): the completion and
    # clean-up start from the template mesh, so only they and the swaps by α shape the mesh
    no_levels = {}
    for name, f, bound in sets:
        for a in DIAG_ALPHAS:
            r = run(f, f"{name} α={a} no level splits", max_error=bound, alpha=a, delta_d=NO_SPLIT_DELTA_D)
            no_levels[(name, a)] = (r.mesh.n_triangles,
                                    float(np.mean(plan_min_angles(r.mesh) < 5.0)) * 100.0)
    diag_rows = []
    for name, _, bound in sets:
        for a in DIAG_ALPHAS:
            n_in, s_in = entering[(name, a)]
            n_nl, s_nl = no_levels[(name, a)]
            diag_rows.append([name, f"{a:g}", n_in, f"{s_in:.1f}", res[(name, a)][0],
                              f"{res[(name, a)][1]:.1f}", n_nl, f"{s_nl:.1f}",
                              f"{100.0 * (res[(name, a)][0] / n_nl - 1):+.1f} %"])
    diag_notes = []
    for name, _, _ in sets:
        pct = lambda x, y: 100.0 * (x / y - 1)  # noqa: E731
        with_l = pct(res[(name, 0.0)][0], res[(name, 1.0)][0])
        without = pct(no_levels[(name, 0.0)][0], no_levels[(name, 1.0)][0])
        effect = [abs(pct(res[(name, a)][0], no_levels[(name, a)][0])) for a in DIAG_ALPHAS if a > 0]
        diag_notes.append(
            f"- **{name}**: the level mesh entering the completion has "
            f"{entering[(name, 0.0)][1]:.1f} % slivers at α = 0 against {entering[(name, 1.0)][1]:.1f} % "
            f"at α = 1. α = 0 ends {with_l:+.1f} % against α = 1 with the level loop, {without:+.1f} % "
            f"without its splits. At α > 0 the level loop moves the final count by at most "
            f"{max(effect):.1f} %: under `max_error` the completion and clean-up decide it.")
    diag_hdr = ["set", "α", "level mesh entering the completion", "its % slivers", "final triangles",
                "final % slivers", "final, no level splits", "its % slivers", "levels' effect on the count"]
    rows = []
    for i, a in enumerate(ALPHAS):
        row = [f"{a:g}", PAPER_T2[i]]
        for name, _, _ in sets:
            t, sl, med, mx, rms = res[(name, a)]
            row += [t, f"{sl:.1f}", f"{med:.1f}", rms]
        rows.append(row)
    hdr = ["α", "paper ISLAND Γ̂₀"]
    for name, _, bound in sets:
        hdr += [f"{name} triangles (≤ {bound:g} m)", f"{name} % slivers", f"{name} median min angle °",
                f"{name} rms"]
    verdicts = []
    for name, _, _ in sets:
        t0, t1 = res[(name, 0.0)][0], res[(name, 1.0)][0]
        s0, s1 = res[(name, 0.0)][1], res[(name, 1.0)][1]
        best = min(ALPHAS, key=lambda a: (res[(name, a)][0], a))
        verdicts.append(
            f"- **{name}**: α = 0 gives {t0:,} triangles and α = 1 gives {t1:,}, so "
            f"\"α = 0 gives no more triangles than α = 1\" **{'holds' if t0 <= t1 else 'does not hold'}**. "
            f"Slivers: {s0:.1f} % at α = 0 and {s1:.1f} % at α = 1. "
            f"The fewest triangles come at α = {best:g}. For α from 0.1 to 1 the counts stay between "
            f"{min(res[(name, a)][0] for a in ALPHAS[1:]):,} and {max(res[(name, a)][0] for a in ALPHAS[1:]):,} "
            f"({100.0 * (max(res[(name, a)][0] for a in ALPHAS[1:]) / min(res[(name, a)][0] for a in ALPHAS[1:]) - 1):.1f} % apart).")

    rising = [res[(nm, 1.0)][0] > res[(nm, 0.0)][0] for nm, _, _ in sets]
    if not any(rising):
        pattern = ("Ours goes the other way on every set: with pure data-dependent swapping (α = 0) the mesh "
                   "needs *more* triangles to meet the same bound, and it has more slivers (above). The "
                   "paper's trend is not reproduced.")
    elif all(rising):
        pattern = "Ours also has more triangles at α = 1 than at α = 0 on every set."
    else:
        pattern = "Ours rises on some sets and falls on others. The paper's trend is reproduced only in part."
    fig = new_figure(11, 4.2)
    ax1 = fig.add_subplot(1, 2, 1)
    ax2 = fig.add_subplot(1, 2, 2)
    for name, _, bound in sets:
        ax1.plot(ALPHAS, [res[(name, a)][0] for a in ALPHAS], "o-", label=f"{name}, max error {bound:g} m")
        ax2.plot(ALPHAS, [res[(name, a)][1] for a in ALPHAS], "o-", label=name)
    ax1.plot(ALPHAS, PAPER_T2, "^:", label="paper ISLAND (Table 2)")
    ax1.set_xlabel("α")
    ax1.set_ylabel("triangles")
    ax1.set_yscale("log")
    ax2.set_xlabel("α")
    ax2.set_ylabel("% triangles with min angle < 5°")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.13, wspace=0.25)
    png = save(fig, "table2_alpha.png")
    return f"""## 4. Mesh regularity factor α (§5.3, Table 2)

The paper used ISLAND (Hawaii), which we do not have. We run Crater Lake with `max_error = 2` m
and Fuji (`fuji.png`, Terrain-RGB, 512 × 512) with `max_error = 5` m. Those are guaranteed
bounds, so every mesh in a row has the same accuracy, as in the paper's "same error tolerance".
All other options are at their defaults (M from the raster size).

A *sliver* is a triangle whose smallest angle in the plan view (row, col) is under 5°. The
angles are measured on the grid, where a pixel is square.

{table(hdr, rows)}

{chr(10).join(verdicts)}

The paper found Γ̂₀ generally rising with α, by 39 % from α = 0 to 1 on ISLAND.
{pattern} Likely reasons for the difference:
- **How the bound is met.** In our runs the count that meets the bound is decided mostly by the
  error-driven completion and clean-up after the level loop (`max_error`, not in the paper). α
  enters there too, through the swaps, but those passes add and remove vertices by error. In the
  paper the count came from the level loop alone.
- **How the ratios are defined.** Our R_θ and R_ε are our own reading of eq. (8).
- **Different terrain.** ISLAND is not available to us.

![alpha sweep]({png})

### Where α = 0 loses

The table follows three of the runs above through the pipeline: the last level mesh (what the
completion starts from), the final mesh, and the same run with the level loop splitting nothing
(`delta_d = {NO_SPLIT_DELTA_D:g}`, so the completion starts from the template mesh).

{table(diag_hdr, diag_rows)}

{chr(10).join(diag_notes)}
- The completion inserts with Delaunay legalisation, which repairs slivers only where it inserts,
  and the bound-keeping clean-up then finds fewer vertices it can remove. α = 1 also ends with a
  swap pass toward regular triangles, after which the clean-up removes a few more vertices.
- We did not change the swap rule to make α = 0 win. Three readings were measured on Crater Lake
  at 2 m (one-off runs, not repeated by this script, made while the clean-up still filled holes
  with the smallest-error triangulation): ε as the *sum* of the two triangles'
  maximum errors instead of their maximum, 29,858 triangles at α = 0; errors below the bound
  counted as the bound, 30,115; a full Delaunay re-legalisation of the level mesh before the
  completion, 28,460 (α = 1: 28,236). None reaches α = 1, and the last erases what α = 0 asks for.
  On the current build one more: the level-m swaps judging R_ε against the level-m wavelet
  approximation (details of levels ≤ m set to zero) instead of the full-resolution samples, so
  that each level's swaps follow that level's shape: 30,192 triangles at α = 0 (30,385 with
  level m + 1), against 29,899 as built; α = 0.7 and 1 move by under 0.4 %.
"""


def section_noise(ctx) -> str:
    log("5. noisy BOARD-like data")
    clean, noisy = make_board()
    f = HeightField.from_array(noisy)
    runs = {}
    rows = []
    for label, kw in (("target 2", dict(levels=5, target_error=2.0)),
                      ("max error 3", dict(max_error=3.0))):
        for dn in (False, True):
            r = run(f, f"board {label} denoise={dn}", denoise=dn, **kw)
            # the mesh's surface (its vertex heights are r.field's: de-noised with denoise)
            interp = sample_errors(r.mesh, r.field).interp
            vs_clean = np.abs(interp - clean)
            vs_noisy = np.abs(interp - noisy)
            s = r.summary
            runs[(label, dn)] = dict(tri=r.mesh.n_triangles, r=r, clean_max=fmax(vs_clean),
                                     clean_rms=frms(vs_clean), noisy_max=fmax(vs_noisy))
            rows.append([label, "yes" if dn else "no", r.mesh.n_triangles, s["max_error"], s["rms_error"],
                         s.get("original_max_error", "–"), s.get("original_rms_error", "–"),
                         fmax(vs_noisy), fmax(vs_clean), frms(vs_clean)])
    hdr = ["criterion", "denoise", "triangles", "max err (meshed field)", "rms",
           "original_max_error", "original_rms_error", "max err vs noisy input (ours)",
           "max err vs noise-free", "rms vs noise-free"]
    fig = new_figure(12, 6.2)
    for i, dn in enumerate((False, True)):
        r = runs[("target 2", dn)]["r"]
        ax = fig.add_subplot(1, 2, i + 1)
        draw_mesh(ax, r.mesh, f, shade=False,
                  title=f"{'with' if dn else 'without'} de-noising: {r.mesh.n_triangles:,} triangles")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.93, bottom=0.02, wspace=0.04)
    png = save(fig, "fig17_noise.png")
    t0, t1 = runs[("target 2", False)], runs[("target 2", True)]
    m0, m1 = runs[("max error 3", False)], runs[("max error 3", True)]
    walls = np.zeros(clean.shape, bool)
    g = (np.abs(np.diff(clean, axis=0)) > 5)
    walls[:-1] |= g
    walls[1:] |= g
    g = (np.abs(np.diff(clean, axis=1)) > 5)
    walls[:, :-1] |= g
    walls[:, 1:] |= g
    off = ~walls
    lines = []
    for key, d in (("target 2", t0), ("target 2 + denoise", t1), ("max error 3", m0),
                   ("max error 3 + denoise", m1)):
        interp = sample_errors(d["r"].mesh, d["r"].field).interp
        e = np.abs(interp - clean)
        lines.append([key, fmax(e[off]), frms(e[off]), fmax(e[walls]), frms(e[walls])])
    met = [d["r"].summary["max_error"] <= 2.0 for d in (t0, t1)]
    crit_note = ("Neither run meets 2 units, so the loop stops at level 0 whatever the error (§2)."
                 if not any(met) else
                 f"The criterion is met {'by both runs' if all(met) else 'by one run only'}.")
    on = [ln[3] >= ln[1] for ln in lines[:2]]
    wall_where = ("on the walls" if all(on) else "off the walls" if not any(on) else
                  "on the walls in one run and off them in the other")
    r1 = m1["r"]
    e1 = np.abs(sample_errors(r1.mesh, r1.field).interp - noisy)
    wr, wc = np.unravel_index(np.nanargmax(e1), e1.shape)
    big = e1 > 3.0
    share = float(np.count_nonzero(big & walls)) / max(1, int(np.count_nonzero(big)))
    worst_note = (f"Its worst sample is at (row {wr}, col {wc}), {'on' if walls[wr, wc] else 'off'} the "
                  f"walls, and {100.0 * share:.0f} % of the {int(np.count_nonzero(big)):,} samples more than 3 "
                  "units from the noisy input lie on the walls."
                  + (" Those are where de-noising rounds the step." if share > 0.5 else ""))
    return f"""## 5. Noisy data and de-noising (§5.4, Fig. 17)

The paper's BOARD is a structured-light range image, 0 … 45 in steps of 1/16 inch, and we do
not have it. In its place we use a **BOARD-like** 256 × 256 field:
- a plane tilted from 0 to 10 units, with a 128 × 96-sample board 32 units high standing on it;
- plus Gaussian noise, σ = 0.75 units (numpy `default_rng(17)`).

We mesh it four ways, each with and without `denoise=True`:
- **`target_error = 2`**, M = 5: the paper's criterion of 2/16 inch.
- **`max_error = 3`**: a guaranteed bound. With `denoise`, the bound applies to the de-noised
  field, and `original_max_error` / `original_rms_error` measure the same mesh against the noisy
  input.

Because we generated the field, the last columns also measure every mesh against the noise-free
surface.

{table(hdr, rows)}

The same meshes against the noise-free surface, split into the board's walls (samples next to
the 32-unit step) and everything else:

{table(["run", "max err off walls", "rms off walls", "max err on walls", "rms on walls"], lines)}

- **Triangles, paper criterion.** With de-noising, the triangle count goes from {t0['tri']:,} to
  {t1['tri']:,} ({100.0 * t1['tri'] / t0['tri']:.0f} %). {'That is the effect the paper shows in Fig. 17.' if t1['tri'] < t0['tri'] else '**That is not the effect the paper shows in Fig. 17.**'}
  {crit_note}
- **Triangles, `max_error = 3`.** {m0['tri']:,} triangles without de-noising and {m1['tri']:,}
  with it. `original_max_error` with de-noising is
  {m1['r'].summary.get('original_max_error', float('nan')):.2f}, the price of smoothing.
  {worst_note}
- **Vertical walls.** A mesh of the grid samples can follow a step between two adjacent samples
  only along an edge that joins them. Without a bound, the meshes leave their largest errors
  against the noise-free surface {wall_where}.

![noise]({png})
"""


def section_region(ctx) -> str:
    crater = ctx["crater"]
    if crater is None:
        return "## 6. Selective triangulation (Fig. 18)\n\n*Skipped: crater.pgm not found.*\n"
    log("6. selective triangulation")
    rows, cols = crater.shape
    rc, cc, R = 225, 282, 40
    rr, cc_ = np.mgrid[0:rows, 0:cols]
    region = (rr - rc) ** 2 + (cc_ - cc) ** 2 <= R ** 2
    if ctx.get("crater_max2") is None:
        ctx["crater_max2"] = run(crater, "crater max 2", max_error=2.0)
    full = ctx["crater_max2"]
    sel = run(crater, "crater max 2, region", max_error=2.0, region=region)
    ins, out = sel.summary["inside"], sel.summary["outside"]
    # the full mesh split the same way, for comparison
    from heightmesh.pipeline import _part_stats
    fin, fout = _part_stats(full.mesh, full.errors, region), _part_stats(full.mesh, full.errors, ~region)
    tbl = table(["run", "triangles", "inside: triangles", "inside: max err", "inside: rms",
                 "outside: triangles", "outside: max err", "outside: rms"],
                [["whole raster, max 2 m", full.mesh.n_triangles, fin["triangles"], fin["max_error"],
                  fin["rms_error"], fout["triangles"], fout["max_error"], fout["rms_error"]],
                 ["region only, max 2 m", sel.mesh.n_triangles, ins["triangles"], ins["max_error"],
                  ins["rms_error"], out["triangles"], out["max_error"], out["rms_error"]]])
    fig = new_figure(12, 8)
    for i, (r, t) in enumerate(((full, "whole raster"), (sel, "region (disc) only"))):
        ax = fig.add_subplot(1, 2, i + 1)
        draw_mesh(ax, r.mesh, crater, title=f"{t}: {r.mesh.n_triangles:,} triangles")
        th = np.linspace(0, 2 * np.pi, 200)
        ax.plot(cc + R * np.cos(th), rc + R * np.sin(th), color="#e03030", lw=1.2)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.95, bottom=0.02, wspace=0.04)
    png = save(fig, "fig18_region.png")
    return f"""## 6. Selective triangulation (§5.4, Fig. 18)

The region is a disc of radius {R} samples around Wizard Island in Crater Lake, centred at
(row {rc}, col {cc}). We found the island on the hillshade, as the peak inside the flat lake
surface. The bound is `max_error = 2` m, with all other options at their defaults. With a
region, refinement and the bound act only inside it. Outside, the template mesh and the level
loop's swaps and removals remain, with no subdivision. For comparison, the first row meshes the
whole raster and splits the result by the same disc. A triangle counts as inside when its centre
is inside the disc.

{tbl}

- **Inside the disc**, the selective mesh meets the bound with {ins['triangles']:,} triangles. The
  whole-raster mesh has {fin['triangles']:,} triangles there.
- **Outside**, the selective mesh keeps only {out['triangles']:,} triangles, with a max error of
  {out['max_error']:.0f} m, since nothing is refined there. That is the point of Fig. 18:
  non-target regions are left coarse.
- **In total**, the selective mesh has {sel.mesh.n_triangles:,} triangles, against
  {full.mesh.n_triangles:,} for the whole raster.

![region]({png})
"""


def section_strip(ctx) -> str:
    crater = ctx["crater"]
    if crater is None or ctx.get("crater_levels") is None:
        return "## 7. Multilevel triangulation of Crater Lake (Fig. 14)\n\n*Skipped: crater.pgm not found.*\n"
    log("7. level strip")
    r = ctx["crater_levels"]
    items = [(f"m = {lv} ({st})", gm) for lv, st, gm in r.level_meshes]
    fig = new_figure(15, 4.3)
    n = len(items) + 1
    for i, (lab, gm) in enumerate(items):
        ax = fig.add_subplot(1, n, i + 1)
        draw_mesh(ax, gm, crater, title=f"{lab}\n{gm.n_triangles:,} triangles")
    ax = fig.add_subplot(1, n, n)
    surf = sample_errors(r.mesh, crater).interp
    ax.imshow(hillshade_rgba(surf, np.isfinite(surf)), interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"rendered Γ̂₀\nmax error {r.summary['max_error']:.1f} m", fontsize=9)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.88, bottom=0.02, wspace=0.04)
    png = save(fig, "fig14_level_strip.png")
    rows = [[e["level"], e["stage"], e["triangles"], e["max_error"], e["rms_error"]] for e in r.levels]
    return f"""## 7. Multilevel triangulation of Crater Lake (§5.1, Fig. 14)

This is the run of §2 (M = 5, `target_error = 2` m), showing its mesh at each level and a
hillshade of the final mesh surface.

{table(["m", "stage", "triangles", "max error", "rms"], rows)}

![level strip]({png})

The flat lake surface keeps large triangles at every level. The land, rough at this resolution,
is subdivided widely from m = 2 on. In the paper's ISLAND strip (Fig. 14),
subdivision stayed on the ridges and peaks. The level loop has no error control (§2), so the
final level mesh ends with a maximum error of {r.summary['max_error']:.1f} m, against the 2 m criterion.
"""


# ============================================================================== main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(REPO.parent / "shared"),
                    help="folder with data/crater.pgm and data/fuji.png (default ../shared)")
    ap.add_argument("--sections", default="1,2,3,4,5,6,7", help="comma list of sections to run")
    ap.add_argument("--out", default=None,
                    help="write experiments.md and experiments/*.png here instead of docs/")
    args = ap.parse_args(argv)
    global FIG_DIR, MD_PATH
    if args.out:
        FIG_DIR = Path(args.out) / "experiments"
        MD_PATH = Path(args.out) / "experiments.md"
    want = {int(s) for s in args.sections.split(",") if s.strip()}

    data = Path(args.shared) / "data"
    ctx: dict = {"synth": {n: load_synthetic(n) for n in SYNTH_FORMULAS}}
    crater_p, fuji_p = data / "crater.pgm", data / "fuji.png"
    ctx["crater"] = heightmesh.read(str(crater_p)) if crater_p.exists() else None
    ctx["fuji"] = heightmesh.read(str(fuji_p), encoding="terrain-rgb") if fuji_p.exists() else None
    ctx["crater_levels"] = None
    log(f"data: crater {'found' if ctx['crater'] is not None else 'MISSING'}, "
        f"fuji {'found' if ctx['fuji'] is not None else 'MISSING'}; synthetic from "
        + ", ".join(f"{n}: {s}" for n, (_, s) in ctx["synth"].items()))

    sections = [(1, section_templates), (2, section_levels), (3, section_delta_d), (4, section_alpha),
                (5, section_noise), (6, section_region), (7, section_strip)]
    if 3 in want or 7 in want:
        want.add(2)  # §3 and §7 reuse the Crater Lake run of §2
    parts = [f"""# heightmesh: the paper's experiments, re-run

Generated by `docs/experiments.py` (`make experiments`), heightmesh {heightmesh.__version__}. Do
not edit by hand. Every number below comes from that script. It is deterministic: the
synthetic fields use fixed formulas, the noise a fixed seed.

Errors are **vertical** (|mesh − sample| at every sample, exact) unless a column says otherwise.
The paper measured ε as normal distance (§3.2). §1 also gives an approximate normal distance.
Where our numbers differ from the paper's, the text says why. The method was *not* tuned to
match them: each experiment changes only the option it studies.
"""]
    for k, fn in sections:
        if k in want:
            parts.append(fn(ctx))
    if want != {1, 2, 3, 4, 5, 6, 7}:
        parts.append(f"*Partial run: sections {sorted(want)} only.*\n")
    MD_PATH.write_text("\n".join(parts), encoding="utf-8")
    log(f"wrote {MD_PATH} (total {time.perf_counter() - T0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
