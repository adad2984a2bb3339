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

A tiled run never holds the raster: :func:`render_overview_png` draws the same panels
from an :class:`Overview` the tiles gathered (every k-th sample, the per-block maximum
error, per-block vertex counts, the edges when few enough to read, the tile borders).
"""
from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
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

__all__ = ["render_report_png", "render_png", "render_overview_png", "Overview", "mesh_edges",
           "hillshade_rgba", "build_figure", "overview_step", "wire_budget"]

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
    _draw_segments(ax, pts[edges], panel_px, colour)
    return int(len(edges))


def _draw_segments(ax, segs: np.ndarray, panel_px: float, colour: str = "#101018") -> None:
    """(k, 2, 2) segments of (x, y) points, styled for their number in the panel."""
    lw, alpha = _wire_style(len(segs), panel_px)
    if len(segs) <= LINECOLLECTION_MAX_EDGES:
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


def _error_figures(error: np.ndarray, worst: dict | None):
    """(max, rms, any meshed, worst with its error) of a full-resolution error map."""
    fin = np.isfinite(error)
    emax = float(np.max(error[fin])) if fin.any() else float("nan")
    erms = float(np.sqrt(np.mean(error[fin] ** 2))) if fin.any() else float("nan")
    if worst is None:
        worst = _worst_from_error(error)
    if worst is not None and worst.get("row") is not None and worst.get("col") is not None \
            and "error" not in worst:
        r, c = int(worst["row"]), int(worst["col"])
        rows, cols = error.shape
        worst = dict(worst, error=error[r, c] if 0 <= r < rows and 0 <= c < cols else None)
    return emax, erms, bool(fin.any()), worst


def _panel_error(fig, ax, shown: np.ndarray, k: int, rows: int, cols: int, emax: float,
                 erms: float, meshed: bool, worst: dict | None, bound: float | None,
                 inside_max: float | None = None) -> None:
    """The error map: ``shown`` is the per-block maximum over k × k samples;
    ``inside_max`` the largest error inside ``--region`` (the bound holds there only)."""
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
    judged = emax if inside_max is None else float(inside_max)
    exceeded = bound is not None and meshed and judged > float(bound)
    where = "" if inside_max is None else " inside the region"
    if meshed:
        head = f"Vertical error: max {_fmt(emax)}, rms {_fmt(erms)}"
    else:
        head = "Vertical error: no meshed samples"
    if bound is not None:
        head += (f"\nbound {_fmt(bound)}{where}: {'EXCEEDED' if exceeded else 'held'}   "
                 "(grey: not meshed)")
    else:
        head += "\n(grey: not meshed)"
    ax.set_title(head, fontsize=11, color="#b00000" if exceeded else "black")
    if worst is not None and worst.get("row") is not None and worst.get("col") is not None:
        r, c = float(worst["row"]), float(worst["col"])
        val = worst.get("error")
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
def _layout(strip_n: int):
    """(figure, main height, total height, rows of the strip) for a strip of strip_n panels."""
    strip_rows = int(math.ceil(strip_n / STRIP_PER_ROW)) if strip_n else 0
    main_h = MAIN_HEIGHT_WITH_STRIP_IN if strip_n else MAIN_HEIGHT_IN
    height = main_h + STRIP_ROW_HEIGHT_IN * strip_rows
    fig = Figure(figsize=(FIG_WIDTH_IN, height), dpi=DPI, facecolor="white")
    FigureCanvasAgg(fig)
    return fig, main_h, height, strip_rows


def _main_axes(fig, name: str, stats: str, main_h: float, height: float):
    main_frac = main_h / height
    top = 1.0 - 0.95 / height  # room for the two heading lines
    fig.text(0.5, 1.0 - 0.25 / height, name, ha="center", va="top", fontsize=15, weight="bold")
    fig.text(0.5, 1.0 - 0.6 / height, stats, ha="center", va="top", fontsize=10.5, color="#333333")

    main_bottom = 1.0 - main_frac + 1.25 / height
    gs = fig.add_gridspec(1, 3, left=0.045, right=0.97, top=top - 0.45 / height,
                          bottom=main_bottom, wspace=0.45, width_ratios=[1.0, 1.0, 1.05])
    return fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[0, 2])


def _stats_line(rows, cols, n_vertices, n_triangles, emax, bound, k, more="") -> str:
    stats = (f"{rows}×{cols} samples   ·   {n_vertices:,} vertices   ·   "
             f"{n_triangles:,} triangles   ·   max error {_fmt(emax)}")
    if bound is not None:
        stats += f" (bound {_fmt(bound)})"
    stats += more
    if k > 1:
        stats += f"   ·   rasters shown reduced {k}:1 (error map by block maximum)"
    return stats


def build_figure(field, mesh, error, *, worst=None, levels=None, level_meshes=None,
                 title=None, bound=None, inside_max=None) -> Figure:
    """The report figure (not yet saved), attached to its own Agg canvas."""
    z = np.asarray(field.z, dtype=np.float64)
    rows, cols = z.shape
    error = np.asarray(error, dtype=np.float64)
    if error.shape != (rows, cols):
        raise ValueError(f"error map shape {error.shape} differs from the field's {(rows, cols)}")
    valid = np.asarray(getattr(field, "valid", np.isfinite(z)), dtype=bool)
    strip = [(str(lbl), m) for lbl, m in (level_meshes or [])]
    fig, main_h, height, strip_rows = _layout(len(strip))

    k = _display_factor((rows, cols))
    cs = float(getattr(field, "cell_size", 1.0) or 1.0)
    shade = hillshade_rgba(z[::k, ::k], valid[::k, ::k], cs * k)

    name = title or (os.path.basename(str(getattr(field, "path", "") or "")) or "height field")
    emax, erms, meshed, worst = _error_figures(error, worst)
    stats = _stats_line(rows, cols, mesh.n_vertices, mesh.n_triangles, emax, bound, k)
    ax_t, ax_e, ax_l = _main_axes(fig, name, stats, main_h, height)
    panel_px = FIG_WIDTH_IN * DPI * 0.28
    _panel_terrain(ax_t, shade, k, rows, cols, mesh, panel_px)
    _panel_error(fig, ax_e, _block_max(error, k), k, rows, cols, emax, erms, meshed, worst, bound,
                 inside_max)
    # the chart as tall as the raster panels beside it
    _panel_levels(ax_l, levels, bound, box_aspect=min(1.2, max(0.6, rows / max(cols, 1))))

    if strip:
        main_frac = main_h / height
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


# --------------------------------------------------------------------------- overview
#: The longest side of a tiled run's overview, in samples. A raster panel is about 450
#: pixels wide (16 in at 100 dpi, a little over a quarter each), so 1024 samples are still
#: more than two a pixel; at 2048 the picture alone took 610 MiB more (measured, a 2048²
#: render) against 190 MiB at 1024, and a `tiles` client stays within 500 MB.
OVERVIEW_LIMIT = 1024

#: Edges up to which a wireframe reads as lines in a main panel: the untiled picture's
#: own limit beyond which its wireframe is "denser than the display: a tint" (0.8 lines
#: a pixel).
WIRE_TINT_DENSITY = 0.8
PANEL_PX = FIG_WIDTH_IN * DPI * 0.28
TILE_BORDER_COLOUR = "#e8308c"


def overview_step(shape) -> int:
    """k: the overview takes every k-th sample, at most :data:`OVERVIEW_LIMIT` a side."""
    return max(1, int(math.ceil(max(int(shape[0]), int(shape[1])) / OVERVIEW_LIMIT)))


def wire_budget() -> int:
    """The most edges drawn as a wireframe (density :data:`WIRE_TINT_DENSITY`)."""
    return int(3.0 * (WIRE_TINT_DENSITY * PANEL_PX) ** 2)


@dataclass
class Overview:
    """A raster and its mesh as a tiled run's picture sees them, never at full resolution.

    shape : the raster's (rows, cols);  step : k
    z, valid : (⌈rows/k⌉, ⌈cols/k⌉) the samples (i·k, j·k) (heights as the mesh carries them)
    error : the same shape, the largest |error| over the k × k samples of each block (NaN
        where none is meshed): the full-resolution map's block maximum, so no peak is lost
    vertices : vertices of the welded mesh in each block (each vertex once)
    edges : (n, 4) int64 rows of (row0, col0, row1, col1), every edge of the welded mesh
        once, or None when there are too many to read as lines (:func:`wire_budget`)
    border_rows, border_cols : the shared tile borders (sample lines)
    """

    shape: tuple
    step: int
    z: np.ndarray
    valid: np.ndarray
    error: np.ndarray
    vertices: np.ndarray
    edges: np.ndarray | None
    cell_size: float = 1.0
    tile_size: int = 0
    tile_grid: tuple = (1, 1)
    border_rows: tuple = ()
    border_cols: tuple = ()


def _density_tint(ov: Overview, colour: str = "#101018") -> np.ndarray:
    """RGBA: the wireframe's colour, its opacity the square root of the vertex density
    (vertices per sample of the block): the tint a too-dense wireframe leaves, whose
    ink per area goes as the edges' length per area, the square root of the density."""
    k = ov.step
    rows, cols = ov.shape
    nI, nJ = ov.vertices.shape
    hr = np.minimum(k, rows - np.arange(nI) * k)
    hc = np.minimum(k, cols - np.arange(nJ) * k)
    per = ov.vertices / np.maximum(1, np.outer(hr, hc))
    rgba = np.zeros((nI, nJ, 4))
    rgba[..., :3] = np.array([int(colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5)])
    rgba[..., 3] = 0.9 * np.sqrt(np.clip(per, 0.0, 1.0))
    return rgba


def _panel_terrain_overview(ax, shade: np.ndarray, ov: Overview, triangles: int,
                            panel_px: float) -> None:
    k = ov.step
    rows, cols = ov.shape
    ax.imshow(shade, origin="upper", extent=_raster_extent(shade.shape[:2], k),
              interpolation="nearest" if k == 1 and max(rows, cols) < 400 else "antialiased",
              zorder=1)
    ny, nx = ov.tile_grid
    tiles = f"{ny}×{nx} tiles of {ov.tile_size}"
    if ov.edges is not None:
        segs = ov.edges.reshape(-1, 2, 2)[:, :, ::-1].astype(np.float64)  # (x, y) = (col, row)
        if len(segs):
            _draw_segments(ax, segs, panel_px)
        head = "Terrain (hillshade), mesh wireframe, tile borders"
        sub = f"{triangles:,} triangles, {len(segs):,} edges, {tiles}"
    else:
        ax.imshow(_density_tint(ov), origin="upper", extent=_raster_extent(ov.vertices.shape, k),
                  interpolation="antialiased", zorder=2)
        head = "Terrain (hillshade), vertex density, tile borders"
        sub = (f"{triangles:,} triangles, {tiles}\n(wireframe denser than the display; "
               "darker = more vertices)")
    segs = [((-0.5, r), (cols - 0.5, r)) for r in ov.border_rows]
    segs += [((c, -0.5), (c, rows - 0.5)) for c in ov.border_cols]
    if segs:
        ax.add_collection(LineCollection(segs, linewidths=0.8, colors=TILE_BORDER_COLOUR,
                                         alpha=0.9, zorder=4), autolim=False)
    _setup_pixel_axes(ax, rows, cols)
    ax.set_title(f"{head}\n{sub}", fontsize=11 if ov.edges is not None else 10)


def build_overview_figure(ov: Overview, *, max_error, rms_error, worst, triangles: int,
                          levels=None, title=None, bound=None, inside_max=None) -> Figure:
    """The report figure of a tiled run from its :class:`Overview`: the same three panels
    (no level strip: the level meshes are per tile); the heading's and the error map's
    max and rms error are the run's exact figures (``max_error``, ``rms_error``, ``worst``
    {row, col, error} in samples of the raster)."""
    rows, cols = ov.shape
    k = ov.step
    fig, main_h, height, _ = _layout(0)
    shade = hillshade_rgba(ov.z, ov.valid, float(ov.cell_size or 1.0) * k)
    meshed = max_error is not None and bool(np.isfinite(ov.error).any())
    emax = float(max_error) if meshed else float("nan")
    erms = float(rms_error) if meshed else float("nan")
    stats = _stats_line(rows, cols, int(ov.vertices.sum()), int(triangles), emax, bound, k,
                        more=f"   ·   {ov.tile_grid[0]}×{ov.tile_grid[1]} tiles")
    ax_t, ax_e, ax_l = _main_axes(fig, title or "height field", stats, main_h, height)
    _panel_terrain_overview(ax_t, shade, ov, int(triangles), PANEL_PX)
    _panel_error(fig, ax_e, ov.error, k, rows, cols, emax, erms, meshed,
                 worst if meshed else None, bound, inside_max)
    _panel_levels(ax_l, levels, bound, box_aspect=min(1.2, max(0.6, rows / max(cols, 1))))
    return fig


def render_overview_png(ov: Overview, **kw) -> bytes:
    """The tiled run's picture as PNG bytes (the arguments of :func:`build_overview_figure`)."""
    if _MISSING:
        raise OptionError(_MISSING)
    return _png(build_overview_figure(ov, **kw))


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, facecolor="white", metadata={"Software": None})
    return buf.getvalue()


def render_report_png(path, field, mesh, error, *, worst=None, levels=None, level_meshes=None,
                      title=None, bound=None, inside_max=None) -> None:
    """Draw the report picture and write it to ``path`` as PNG, atomically.

    path : str or os.PathLike
    field : HeightField;  mesh : GridMesh (vertices (row, col), faces)
    error : (rows, cols) float64 vertical error per sample, NaN where not meshed
    worst : {row, col, error} or None (then the largest finite error is marked)
    levels : the report's ``levels`` list, or None / [] (a note instead of the chart)
    level_meshes : optional [(label, GridMesh), ...] for the strip of level meshes
    title : the input name shown in the heading (default the field's file name)
    bound : the ``--max-error`` bound, shown on the error map and the chart
    inside_max : with ``--region``, the largest error inside it (where the bound holds)

    OSError while writing becomes :class:`OutputError`; nothing partial is left.
    """
    from .writers import atomic_write_bytes

    atomic_write_bytes(path, render_png(field, mesh, error, worst=worst, levels=levels,
                                        level_meshes=level_meshes, title=title, bound=bound,
                                        inside_max=inside_max))


def render_png(field, mesh, error, **kw) -> bytes:
    """The report picture as PNG bytes (the arguments of :func:`render_report_png`)."""
    if _MISSING:
        raise OptionError(_MISSING)
    return _png(build_figure(field, mesh, error, **kw))
