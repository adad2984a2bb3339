"""The report picture (``--report-png``): hillshade + wireframe, error map, per-level chart.

One matplotlib figure drawn with the Agg canvas directly (no pyplot global state,
so it is safe in threads and worker processes and needs no display):

1. the hillshaded terrain (nodata blank) with the mesh wireframe on top, in pixel
   coordinates (x = col, y = row, north up);
2. the vertical error at every meshed sample, the worst sample marked and annotated;
3. the per-level chart (the paper's Figure 13): triangles (log bars) and max / rms
   error (second axis) against level, coarsest on the left;

and, when ``level_meshes`` is given, a strip of small panels with each level mesh
over the hillshade (the paper's Figure 14).

The PNG is deterministic (no timestamp or software tag in its metadata) and written
atomically: a temporary file in the target folder, then ``os.replace``.
"""
from __future__ import annotations

import io
import math
import os
from typing import Any, Sequence

import numpy as np

from .errors import OptionError

try:  # matplotlib is the optional `picture` extra: nothing but this module needs it
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.colors import LightSource, Normalize
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
except ImportError:
    _MISSING = ("--report-png needs matplotlib, which is not installed: "
                "pip install 'heightmesh[picture]'")
else:
    _MISSING = None


def missing_extra() -> str | None:
    """Why no picture can be drawn here (the `picture` extra is missing), or None."""
    return _MISSING

__all__ = ["render_report_png", "mesh_edges", "hillshade_rgba", "build_figure"]

# Beyond this many samples on the longer side, the raster panels are shown reduced
# (hillshade by stride, the error map by block maximum so no peak is lost).
DISPLAY_LIMIT = 2048

# Up to this many edges the wireframe is a LineCollection; beyond, one NaN-broken line.
LINECOLLECTION_MAX_EDGES = 200_000

STAGE_COLOURS = {
    "template": "#8c6bb1",
    "refine": "#4a90c2",
    "complete": "#e07b39",
    "cap": "#7f7f7f",
}
STAGE_RANK = {"template": 0, "refine": 1, "complete": 2, "cap": 3}

DPI = 100
FIG_WIDTH_IN = 16.0
MAIN_HEIGHT_IN = 9.0
MAIN_HEIGHT_WITH_STRIP_IN = 7.4  # the main row needs less air when a strip follows
STRIP_ROW_HEIGHT_IN = 3.6
STRIP_PER_ROW = 6


# --------------------------------------------------------------------------- helpers
def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges (k, 2) of a triangle list, each as (low, high) index."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    lo = e.min(axis=1)
    hi = e.max(axis=1)
    n = int(hi.max()) + 1
    # sorted by (lo, hi): one 1-D sort, then drop repeats (np.unique is much slower here)
    key = np.sort(lo * n + hi)
    keep = np.ones(len(key), dtype=bool)
    keep[1:] = key[1:] != key[:-1]
    key = key[keep]
    return np.stack([key // n, key % n], axis=1)


def _fill_for_gradient(z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """A copy of z with invalid samples filled so gradients at valid samples are sane.

    Gradients use the ±1 neighbours only, so invalid samples next to valid ones get
    the mean of their valid 8-neighbours; the rest the mean of all valid samples.
    """
    out = np.array(z, dtype=np.float64, copy=True)
    if valid.all():
        return out
    if not valid.any():
        return np.zeros_like(out)
    zz = np.where(valid, out, 0.0)
    w = valid.astype(np.float64)
    pz = np.pad(zz, 1)
    pw = np.pad(w, 1)
    rows, cols = out.shape
    s = np.zeros_like(out)
    n = np.zeros_like(out)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            if dr == 1 and dc == 1:
                continue
            s += pz[dr:dr + rows, dc:dc + cols]
            n += pw[dr:dr + rows, dc:dc + cols]
    near = (~valid) & (n > 0)
    out[near] = s[near] / n[near]
    out[(~valid) & (n == 0)] = float(np.mean(z[valid]))
    return out


def hillshade_rgba(z: np.ndarray, valid: np.ndarray | None = None, cell_size: float = 1.0,
                   *, azdeg: float = 315.0, altdeg: float = 45.0) -> np.ndarray:
    """(rows, cols, 4) float RGBA: a colour relief shaded from the north-west.

    Nodata samples are fully transparent. The vertical exaggeration adapts when the
    slopes in height units per cell are far from 1 (a flat synthetic field, or a
    geographic raster whose cell size is in degrees), so the relief always reads.
    """
    z = np.asarray(z, dtype=np.float64)
    if valid is None:
        valid = np.isfinite(z)
    valid = np.asarray(valid, dtype=bool) & np.isfinite(z)
    rows, cols = z.shape
    rgba = np.zeros((rows, cols, 4), dtype=np.float64)
    if not valid.any():
        return rgba
    d = float(cell_size) if cell_size and math.isfinite(cell_size) and cell_size > 0 else 1.0
    zf = _fill_for_gradient(z, valid)
    if rows >= 2 and cols >= 2:
        gy, gx = np.gradient(zf, d, d)
        slope = np.hypot(gx, gy)[valid]
        p95 = float(np.percentile(slope, 95)) if slope.size else 0.0
    else:
        p95 = 0.0
    if p95 > 0 and not (0.2 <= p95 <= 5.0):
        vert_exag = 1.0 / p95
    else:
        vert_exag = 1.0
    lo = float(np.min(z[valid]))
    hi = float(np.max(z[valid]))
    if hi <= lo:
        hi = lo + 1.0
    cmap = colormaps["gist_earth"]
    # keep clear of the darkest blue and the white end of gist_earth
    colours = cmap(0.25 + 0.6 * (zf - lo) / (hi - lo))[..., :3]
    ls = LightSource(azdeg=azdeg, altdeg=altdeg)
    if rows >= 2 and cols >= 2:
        shaded = ls.shade_rgb(colours, zf, fraction=1.0, blend_mode="overlay",
                              vert_exag=vert_exag, dx=d, dy=d)
    else:
        shaded = colours
    rgba[..., :3] = np.clip(shaded, 0.0, 1.0)
    rgba[..., 3] = valid.astype(np.float64)
    return rgba


def _block_max(a: np.ndarray, k: int) -> np.ndarray:
    """Block maximum over k×k blocks, NaN where a block has no finite value."""
    if k <= 1:
        return a
    rows, cols = a.shape
    pr = (-rows) % k
    pc = (-cols) % k
    b = np.where(np.isfinite(a), a, -np.inf)
    b = np.pad(b, ((0, pr), (0, pc)), constant_values=-np.inf)
    b = b.reshape(b.shape[0] // k, k, b.shape[1] // k, k).max(axis=(1, 3))
    b[~np.isfinite(b)] = np.nan
    return b


def _display_factor(shape: tuple[int, int]) -> int:
    return max(1, int(math.ceil(max(shape) / DISPLAY_LIMIT)))


def _wire_style(n_edges: int, panel_px: float) -> tuple[float, float]:
    """Line width (points) and alpha for a wireframe of n_edges in a panel ~panel_px wide."""
    density = _wire_density(n_edges, panel_px)
    if n_edges > LINECOLLECTION_MAX_EDGES or density > 0.8:
        return 0.1, 0.35
    if density > 0.35:
        return 0.15, 0.45
    if density > 0.15:
        return 0.3, 0.6
    return 0.6, 0.85


def _wire_density(n_edges: int, panel_px: float) -> float:
    """Roughly, mesh lines per display pixel (a grid of n cells has ~3n edges)."""
    return math.sqrt(max(n_edges, 1) / 3.0) / max(panel_px, 1.0)


def _draw_wireframe(ax, mesh, panel_px: float, colour: str = "#101018") -> int:
    verts = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 2)
    edges = mesh_edges(mesh.faces)
    if len(edges) == 0:
        return 0
    # (x, y) = (col, row)
    pts = verts[:, ::-1]
    segs = pts[edges]
    lw, alpha = _wire_style(len(edges), panel_px)
    if len(edges) <= LINECOLLECTION_MAX_EDGES:
        lc = LineCollection(segs, linewidths=lw, colors=colour, alpha=alpha,
                            antialiaseds=True, capstyle="butt", joinstyle="miter", zorder=3)
        ax.add_collection(lc, autolim=False)
    else:
        # A LineCollection builds one Path object per segment (minutes for millions of
        # edges); one polyline with NaN breaks draws the same segments in one Agg pass.
        xy = np.full((len(segs), 3, 2), np.nan)
        xy[:, :2, :] = segs
        xy = xy.reshape(-1, 2)
        ax.add_line(Line2D(xy[:, 0], xy[:, 1], lw=lw, color=colour, alpha=alpha,
                           solid_capstyle="butt", antialiased=True, zorder=3))
    return int(len(edges))


def _raster_extent(shape: tuple[int, int], k: int) -> tuple[float, float, float, float]:
    rows_d, cols_d = shape
    return (-0.5, cols_d * k - 0.5, rows_d * k - 0.5, -0.5)


def _setup_pixel_axes(ax, rows: int, cols: int, *, ticks: bool = True) -> None:
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(rows - 0.5, -0.5)  # origin upper: north up
    ax.set_aspect("equal")
    ax.set_facecolor("white")
    if ticks:
        ax.set_xlabel("col")
        ax.set_ylabel("row")
        ax.tick_params(labelsize=8)
    else:
        ax.set_xticks([])
        ax.set_yticks([])


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(v):
        return "n/a"
    if v == 0:
        return "0"
    return f"{v:.4g}"


def _worst_from_error(error: np.ndarray) -> dict | None:
    fin = np.isfinite(error)
    if not fin.any():
        return None
    e = np.where(fin, error, -np.inf)
    idx = int(np.argmax(e))
    r, c = divmod(idx, error.shape[1])
    return {"row": r, "col": c, "error": float(error[r, c])}


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f


# --------------------------------------------------------------------------- panels
def _panel_terrain(ax, shade: np.ndarray, k: int, rows: int, cols: int, mesh, panel_px: float) -> None:
    ax.imshow(shade, origin="upper", extent=_raster_extent(shade.shape[:2], k),
              interpolation="nearest" if k == 1 and max(rows, cols) < 400 else "antialiased",
              zorder=1)
    n_edges = _draw_wireframe(ax, mesh, panel_px)
    _setup_pixel_axes(ax, rows, cols)
    note = ""
    if _wire_density(n_edges, panel_px) > 0.8:
        note = " (denser than the display: a tint)"
    ax.set_title(f"Terrain (hillshade) and mesh wireframe\n"
                 f"{mesh.n_triangles:,} triangles, {n_edges:,} edges{note}", fontsize=11)


def _panel_error(fig, ax, error: np.ndarray, k: int, rows: int, cols: int,
                 worst: dict | None, bound: float | None) -> None:
    shown = _block_max(error, k)
    fin = np.isfinite(error)
    emax = float(np.max(error[fin])) if fin.any() else float("nan")
    erms = float(np.sqrt(np.mean(error[fin] ** 2))) if fin.any() else float("nan")
    vmax = emax if emax > 0 else 1.0  # False for NaN too
    cmap = colormaps["magma_r"].with_extremes(bad=(1.0, 1.0, 1.0, 0.0))
    im = ax.imshow(np.ma.masked_invalid(shown), origin="upper", cmap=cmap,
                   norm=Normalize(vmin=0.0, vmax=vmax),
                   extent=_raster_extent(shown.shape, k), interpolation="nearest", zorder=1)
    _setup_pixel_axes(ax, rows, cols)
    ax.set_facecolor("#f2f2f2")  # unmeshed samples: light grey, distinct from zero error
    # an inset colour bar follows the image's aspect-adjusted box, whatever its shape
    cax = ax.inset_axes([1.04, 0.0, 0.05, 1.0])
    cb = fig.colorbar(im, cax=cax)
    cb.set_label("vertical error (height units)", fontsize=9)
    cb.ax.tick_params(labelsize=8)
    if bound is not None and math.isfinite(float(bound)) and float(bound) <= vmax:
        cb.ax.axhline(float(bound), color="#00a0ff", lw=2)
    exceeded = bound is not None and fin.any() and emax > float(bound)
    if fin.any():
        head = f"Vertical error: max {_fmt(emax)}, rms {_fmt(erms)}"
    else:
        head = "Vertical error: no meshed samples"
    if bound is not None:
        head += f"\nbound {_fmt(bound)}: {'EXCEEDED' if exceeded else 'held'}   (grey: not meshed)"
    else:
        head += "\n(grey: not meshed)"
    ax.set_title(head, fontsize=11, color="#b00000" if exceeded else "black")
    if worst is None:
        worst = _worst_from_error(error)
    if worst is not None and worst.get("row") is not None and worst.get("col") is not None:
        r, c = float(worst["row"]), float(worst["col"])
        val = worst.get("error", error[int(r), int(c)] if 0 <= r < rows and 0 <= c < cols else None)
        ax.plot([c], [r], marker="o", ms=16, mfc="none", mec="#00c8ff", mew=2.2, zorder=5,
                clip_on=False)
        ax.plot([c], [r], marker="+", ms=16, mec="#00c8ff", mew=1.6, zorder=5, clip_on=False)
        # the label a little towards the panel centre, kept inside the panel
        px = (c + 0.5) / max(cols, 1)
        py = 1.0 - (r + 0.5) / max(rows, 1)
        tx = min(0.72, max(0.28, px + (0.25 if px < 0.5 else -0.25)))
        ty = min(0.88, max(0.12, py + (0.2 if py < 0.5 else -0.2)))
        ax.annotate(f"worst {_fmt(val)}\n(row {int(r)}, col {int(c)})",
                    xy=(c, r), xytext=(tx, ty), textcoords="axes fraction",
                    ha="center", va="center", fontsize=9, zorder=6,
                    bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="#00a0d0", alpha=0.92),
                    arrowprops=dict(arrowstyle="->", color="#00a0d0", lw=1.4))


def _sorted_levels(levels: Sequence[dict]) -> list[dict]:
    items = [dict(l) for l in levels if isinstance(l, dict)]
    order = sorted(range(len(items)), key=lambda i: (
        -_num(items[i].get("level")) if math.isfinite(_num(items[i].get("level"))) else 0.0,
        STAGE_RANK.get(str(items[i].get("stage")), 1), i))
    return [items[i] for i in order]


def _panel_levels(ax, levels: Sequence[dict] | None, bound: float | None,
                  box_aspect: float | None = None) -> None:
    if box_aspect is not None:
        ax.set_box_aspect(box_aspect)
    ax.set_title("Per level: triangles and error (coarsest left)", fontsize=11)
    items = _sorted_levels(levels) if levels else []
    if not items:
        ax.set_xticks([])
        ax.set_yticks([])
        ax.text(0.5, 0.5, "no per-level data\n(levels not recorded for this run)",
                transform=ax.transAxes, ha="center", va="center", fontsize=11, color="#555555")
        return
    x = np.arange(len(items))
    tris = np.array([_num(l.get("triangles")) for l in items])
    maxe = np.array([_num(l.get("max_error")) for l in items])
    rmse = np.array([_num(l.get("rms_error")) for l in items])
    stages = [str(l.get("stage", "")) for l in items]
    colours = [STAGE_COLOURS.get(s, "#999999") for s in stages]
    tris_plot = np.where(np.isfinite(tris) & (tris > 0), tris, np.nan)
    ax.bar(x, np.nan_to_num(tris_plot, nan=0.0), width=0.65, color=colours,
           edgecolor="#333333", linewidth=0.6, zorder=2)
    good = tris_plot[np.isfinite(tris_plot)]
    if good.size:
        ax.set_yscale("log")
        ax.set_ylim(max(0.5, float(good.min()) / 3.0), float(good.max()) * 6.0)
        ax.set_ylabel("triangles (log scale)", fontsize=9)
    else:
        ax.set_ylim(0, 1)
        ax.set_ylabel("triangles (none)", fontsize=9)
    ax.grid(axis="y", which="major", color="#dddddd", lw=0.6, zorder=0)
    if len(items) <= 14:
        for xi, t in zip(x, tris_plot):
            if np.isfinite(t):
                ax.text(xi, t * 1.12, f"{int(t):,}", ha="center", va="bottom",
                        fontsize=7 if len(items) > 8 else 8, rotation=90 if len(items) > 8 else 0,
                        zorder=4)
    short = {"template": "tmpl", "refine": "ref", "complete": "compl", "cap": "cap"}
    labels = []
    for l, s in zip(items, stages):
        lv = l.get("level")
        lv_s = str(int(lv)) if math.isfinite(_num(lv)) else "?"
        labels.append(f"{lv_s}\n{short.get(s, s) if len(items) > 8 else s}")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_xlabel("level m (stage)", fontsize=9)
    ax.set_xlim(-0.6, len(items) - 0.4)

    ax2 = ax.twinx()
    if box_aspect is not None:
        ax2.set_box_aspect(box_aspect)
    ax2.plot(x, maxe, color="#c0392b", marker="o", lw=1.8, ms=5, label="max error", zorder=5)
    if np.isfinite(rmse).any():
        ax2.plot(x, rmse, color="#c0392b", marker=".", lw=1.2, ls="--", label="rms error", zorder=5)
    ax2.set_ylabel("vertical error (height units)", fontsize=9, color="#c0392b")
    ax2.tick_params(axis="y", labelcolor="#c0392b", labelsize=8)
    top = np.nanmax(np.concatenate([maxe, rmse, [float(bound)] if bound is not None else []])) \
        if np.isfinite(np.concatenate([maxe, rmse])).any() or bound is not None else 1.0
    if not math.isfinite(top) or top <= 0:
        top = 1.0
    ax2.set_ylim(0, top * 1.15)
    handles = [Patch(fc=STAGE_COLOURS[s], ec="#333333", label=f"triangles: {s}")
               for s in ("template", "refine", "complete", "cap") if s in stages]
    handles += [Line2D([], [], color="#c0392b", marker="o", lw=1.8, label="max error")]
    if np.isfinite(rmse).any():
        handles += [Line2D([], [], color="#c0392b", marker=".", ls="--", lw=1.2, label="rms error")]
    if bound is not None:
        ax2.axhline(float(bound), color="#00a0ff", lw=1.4, ls=":", zorder=4)
        handles += [Line2D([], [], color="#00a0ff", ls=":", lw=1.4, label=f"bound {_fmt(bound)}")]
    ax.tick_params(axis="y", labelsize=8)
    ax.legend(handles=handles, loc="upper center", fontsize=8, framealpha=0.9,
              ncol=3, bbox_to_anchor=(0.5, -0.13))


def _panel_strip_item(ax, shade: np.ndarray, k: int, rows: int, cols: int, label: str, mesh,
                      panel_px: float) -> None:
    ax.imshow(shade, origin="upper", extent=_raster_extent(shade.shape[:2], k),
              interpolation="antialiased", zorder=1)
    _draw_wireframe(ax, mesh, panel_px)
    _setup_pixel_axes(ax, rows, cols, ticks=False)
    ax.set_title(f"{label}\n{mesh.n_triangles:,} triangles", fontsize=9)


# --------------------------------------------------------------------------- figure
def build_figure(field, mesh, error, *, worst=None, levels=None, level_meshes=None,
                 title=None, bound=None) -> Figure:
    """The report figure (not yet saved), attached to its own Agg canvas."""
    z = np.asarray(field.z, dtype=np.float64)
    rows, cols = z.shape
    error = np.asarray(error, dtype=np.float64)
    if error.shape != (rows, cols):
        raise ValueError(f"error map shape {error.shape} differs from the field's {(rows, cols)}")
    valid = np.asarray(getattr(field, "valid", np.isfinite(z)), dtype=bool)
    strip = [(str(lbl), m) for lbl, m in (level_meshes or [])]
    strip_rows = int(math.ceil(len(strip) / STRIP_PER_ROW)) if strip else 0

    main_h = MAIN_HEIGHT_WITH_STRIP_IN if strip else MAIN_HEIGHT_IN
    height = main_h + STRIP_ROW_HEIGHT_IN * strip_rows
    fig = Figure(figsize=(FIG_WIDTH_IN, height), dpi=DPI, facecolor="white")
    FigureCanvasAgg(fig)

    k = _display_factor((rows, cols))
    cs = float(getattr(field, "cell_size", 1.0) or 1.0)
    shade = hillshade_rgba(z[::k, ::k], valid[::k, ::k], cs * k)

    # heading
    name = title or (os.path.basename(str(getattr(field, "path", "") or "")) or "height field")
    fin = np.isfinite(error)
    emax = float(np.max(error[fin])) if fin.any() else float("nan")
    stats = (f"{rows}×{cols} samples   ·   {mesh.n_vertices:,} vertices   ·   "
             f"{mesh.n_triangles:,} triangles   ·   max error {_fmt(emax)}")
    if bound is not None:
        stats += f" (bound {_fmt(bound)})"
    if k > 1:
        stats += f"   ·   rasters shown reduced {k}:1 (error map by block maximum)"

    main_frac = main_h / height
    top = 1.0 - 0.95 / height  # room for the two heading lines
    fig.text(0.5, 1.0 - 0.25 / height, name, ha="center", va="top", fontsize=15, weight="bold")
    fig.text(0.5, 1.0 - 0.6 / height, stats, ha="center", va="top", fontsize=10.5, color="#333333")

    main_bottom = 1.0 - main_frac + 1.25 / height
    gs = fig.add_gridspec(1, 3, left=0.045, right=0.97, top=top - 0.45 / height,
                          bottom=main_bottom, wspace=0.45, width_ratios=[1.0, 1.0, 1.05])
    ax_t = fig.add_subplot(gs[0, 0])
    ax_e = fig.add_subplot(gs[0, 1])
    ax_l = fig.add_subplot(gs[0, 2])
    panel_px = FIG_WIDTH_IN * DPI * 0.28
    _panel_terrain(ax_t, shade, k, rows, cols, mesh, panel_px)
    _panel_error(fig, ax_e, error, k, rows, cols, worst, bound)
    # the chart as tall as the raster panels beside it
    _panel_levels(ax_l, levels, bound, box_aspect=min(1.2, max(0.6, rows / max(cols, 1))))

    if strip:
        strip_top = 1.0 - main_frac - 0.75 / height
        ncols = min(len(strip), STRIP_PER_ROW)
        half = 0.47 * ncols / STRIP_PER_ROW  # centred, each panel as wide as in a full row
        sgs = fig.add_gridspec(strip_rows, ncols, left=0.5 - half, right=0.5 + half,
                               top=strip_top, bottom=0.2 / height, wspace=0.08, hspace=0.25)
        fig.text(0.5, 1.0 - main_frac - 0.05 / height, "Level meshes (coarsest to finest)",
                 ha="center", va="center", fontsize=12, weight="bold")
        small_px = FIG_WIDTH_IN * DPI / STRIP_PER_ROW * 0.9
        for i, (lbl, m) in enumerate(strip):
            ax = fig.add_subplot(sgs[i // ncols, i % ncols])
            _panel_strip_item(ax, shade, k, rows, cols, lbl, m, small_px)
    return fig


def render_report_png(path, field, mesh, error, *, worst=None, levels=None, level_meshes=None,
                      title=None, bound=None) -> None:
    """Draw the report picture and write it to ``path`` as PNG, atomically.

    path : str or os.PathLike
    field : HeightField;  mesh : GridMesh (vertices (row, col), faces)
    error : (rows, cols) float64 vertical error per sample, NaN where not meshed
    worst : {row, col, error} or None (then the largest finite error is marked)
    levels : the report's ``levels`` list, or None / [] (a note instead of the chart)
    level_meshes : optional [(label, GridMesh), ...] for the strip of level meshes
    title : the input name shown in the heading (default the field's file name)
    bound : the ``--max-error`` bound, shown on the error map and the chart

    OSError while writing becomes :class:`OutputError`; nothing partial is left.
    """
    from .writers import atomic_write_bytes

    atomic_write_bytes(path, render_png(field, mesh, error, worst=worst, levels=levels,
                                        level_meshes=level_meshes, title=title, bound=bound))


def render_png(field, mesh, error, **kw) -> bytes:
    """The report picture as PNG bytes (the arguments of :func:`render_report_png`)."""
    if _MISSING:
        raise OptionError(_MISSING)
    buf = io.BytesIO()
    build_figure(field, mesh, error, **kw).savefig(buf, format="png", dpi=DPI, facecolor="white",
                                                   metadata={"Software": None})
    return buf.getvalue()
