"""Spline-wavelet analysis of a height field (paper §2.1, §3.1.3, §4.1).

``analyse(field)`` decomposes the heights with a biorthogonal spline wavelet to
level M and gives, for every level m = 1..M, the detail coefficients d¹, d², d³
of every *level-m square* -- the square of samples with opposite corners
(col, row) = (i·2^m, j·2^m) and ((i+1)·2^m, (j+1)·2^m), clipped to the raster
-- as arrays indexed ``[j, i]`` (rows of squares, columns of squares).

What is done, in order (all of it documented here because every later stage
relies on it):

1. **Re-centring.** The mean of the valid samples is subtracted, so adding a
   constant to the field changes nothing.
2. **Fill of invalid samples** (for the analysis only; they are never meshed):
   a push-pull fill. Valid samples are averaged into a 2×2 pyramid until every
   coarse sample has a value; going back down, each invalid sample takes its
   parent's value and a few Jacobi (discrete-Laplace) sweeps over the invalid
   samples smooth the patch. The result is a smooth membrane over every hole,
   in O(N), without NaN, whatever the size of the holes.
3. **Padding.** Each axis is extended by *point reflection about the
   half-sample point past the edge*: with c = x[N−1] + s/2 (s the least-squares
   slope of the last 4 samples), x[N−1+t] = 2c − x[N−t] (the same at the low
   end). That extension keeps a linear function linear, so a tilted plane stays
   a plane everywhere in the padded array and a wavelet with two vanishing
   moments gives exactly zero detail on it, boundary squares included; it keeps
   the slope continuous (no kink that would grow with the scale) and does not
   amplify noise. The centre is a half-sample point on purpose: a reflection
   about the edge *sample* (numpy's odd ``reflect``) makes the data
   antisymmetric about a point that, at one level, is the centre of the last
   square, whose d¹ (or d²) is then identically zero. The margin is
   ``k·2^M`` samples on the low side (k = ⌈(taps − 1)/2⌉ from the filter
   length: 2 for bior2.2, 1 for Haar) and at least as much on the high side, the total being a
   multiple of 2^M, so no row or column is dropped, odd and rectangular rasters
   included.
4. **Transform.** ``pywt.dwt2(..., mode='periodization')`` level by level. On
   the padded array the periodic wrap-around lies in the margin, farther from
   the raster than any filter reaches, so it never touches a coefficient we use.
5. **Placement (the shift correction).** With periodization the position of
   each coefficient is exact and is measured once per wavelet from impulse
   responses: for bior2.2 the level-m low-pass samples sit on the square
   *corners* (2^m·k) and the high-pass ones on the square *centres*
   (2^m·k + 2^(m−1)) -- the lifting layout of the linear spline. So along the
   axis where a band is high-pass its index *is* the square index (no shift),
   and along the axis where it is low-pass its two neighbours k = s and s+1 lie
   on the two sides of square s. We resample to the square centre by taking,
   of those two, the value with the larger magnitude (sign kept). For d¹ that
   means: x-position exact, y combined from the top and bottom sides; for d²
   the converse; d³ (high-pass both ways) sits exactly at the centre. For a
   wavelet whose low-pass also lands on centres (Haar) no resampling is done.
   The general rule (``_Layout``) handles any PyWavelets discrete wavelet.
6. **Naming.** For a row-major array (axis 0 = rows = y, axis 1 = cols = x)
   the paper's d¹ = ⟨f, ψ(x)φ(y)⟩ is PyWavelets' *vertical* detail cV (ψ along
   axis 1), d² = ⟨f, φ(x)ψ(y)⟩ is cH, d³ = cD. A vertical step (z depends on
   the column) therefore shows up in d¹ only.
7. **Normalisation (our departure, in the contract).** Each level's
   coefficients are divided by a calibration constant so that **a step of
   height h through a level-m square gives |d¹| ≈ h** (the mean over the 2^m
   positions of the step inside the square is exactly h), at every level and
   for any wavelet. For bior2.2 single positions give 0.25 h … 1.23 h: a step
   through the square's very centre looks like a ramp at that scale (the
   symmetric wavelet's step response changes sign there) and gives the lowest
   value; the next finer level sees it at full strength. The same factor is
   applied to d², d³. Hence √e, e = |d¹|² + |d²|² + |d³|², is in height units
   on any DEM, and δd and τ are heights ("a feature about δd high").

Known blind spot: a bilinear twist z = x·y has zero detail for any
tensor-product wavelet with two vanishing moments (it is linear along each
axis); u² − v² saddles, curvature and discontinuities are seen.

Two wavelets, two jobs:

* **Energy / dominance** (d¹, d², d³, ``energy``, ``dominant``): the default
  ``bior2.2`` (linear B-spline, two vanishing moments), so a tilted plane --
  which a triangle represents exactly -- has *no* detail; only curvature and
  discontinuities count.
* **Orientation** (``gradient``, ``theta``): the first-order spline ``bior1.1``
  (Haar), whose details are the paper's eq. (5) derivatives: they are
  calibrated to ∂z/∂col and ∂z/∂row in height units per sample (mean
  difference between the two halves of the square over the half width), and
  θ = atan(d¹/d²) (eq. 6) follows from them.
"""
from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np
import pywt

from .heightfield import HeightField

DEFAULT_WAVELET = "bior2.2"
THETA_WAVELET = "bior1.1"
DEFAULT_DENOISE_WAVELET = "sym4"
MODE = "periodization"
#: δd and τ defaults, as fractions of the robust height range (see ``suggest``)
DELTA_D_FRACTION = 0.02
TAU_FRACTION = 0.005


# --------------------------------------------------------------------------
# defaults
# --------------------------------------------------------------------------
def default_levels(shape) -> int:
    """M = max(1, floor(log2(min(rows, cols) / 8))): the level-M grid has 8 to 15
    squares along the shorter side (128×128 → M = 4, an 8×8 grid, as the paper)."""
    n = int(min(shape[0], shape[1]))
    return max(1, (n // 8).bit_length() - 1) if n >= 8 else 1


def max_levels(shape) -> int:
    """Largest accepted M: one full level-M square fits along the shorter side
    (2^M <= min(rows, cols) − 1), at least 1. Beyond it the level-M filters see
    mostly padding and the padded array (about (n + 4)·2^M a side) explodes."""
    n = int(min(shape[0], shape[1])) - 1
    return max(1, n.bit_length() - 1) if n >= 1 else 1


def _valid_heights(field: HeightField) -> np.ndarray:
    """The valid heights, flat (a view when every sample is valid)."""
    return field.z.ravel() if field.valid.all() else field.z[field.valid]


def height_range(field: HeightField) -> float:
    """Robust height range of the valid samples: 99.5th − 0.5th percentile,
    falling back to max − min when that is 0 (0.0 for a constant field)."""
    return _robust_range(_valid_heights(field))


def _robust_range(z: np.ndarray) -> float:
    if z.size == 0:
        return 0.0
    lo, hi = np.percentile(z, [0.5, 99.5])
    r = float(hi - lo)
    if r <= 0:
        r = float(z.max() - z.min())
    return r


def _floor_threshold(field: HeightField) -> float:
    """Smallest meaningful threshold: float noise of the heights."""
    return _floor_of(_valid_heights(field))


def _floor_of(z: np.ndarray) -> float:
    # the largest |z| without an array of them
    scale = max(abs(float(z.max())), abs(float(z.min()))) if z.size else 0.0
    return 1e-9 * (1.0 + scale)


def default_tau(field: HeightField) -> float:
    """τ = 0.5 % of the robust height range (never below float noise).

    A square gets a non-flat template when its dominant normalised coefficient
    -- "the height of the step or bump it sees" -- exceeds this. With it the
    paper's two synthetic sets give template meshes close to the paper's
    (see docs/templates.md)."""
    return max(TAU_FRACTION * height_range(field), _floor_threshold(field))


def default_delta_d(field: HeightField) -> float:
    """δd = 2 % of the robust height range (never below float noise): the middle ground
    a first run should show (docs/method.md, Defaults). With ``--max-error`` the
    pipeline uses 16 × the bound instead."""
    return max(DELTA_D_FRACTION * height_range(field), _floor_threshold(field))


def suggest(field: HeightField) -> dict:
    """Defaults for ``heightmesh info``: {"levels", "delta_d", "tau"}.

    levels: :func:`default_levels`; delta_d 2 %, tau 0.5 % of the robust height
    range (99.5th − 0.5th percentile of the valid heights), both in height units
    on the same scale as √e. A range fraction scales with ``--z-scale`` and with
    the relief, and ignores a few spikes."""
    # the valid heights gathered once for the range and the floor (each default alone
    # would gather them twice)
    z = _valid_heights(field)
    span, floor = _robust_range(z), _floor_of(z)
    return {
        "levels": int(default_levels(field.shape)),
        "delta_d": float(max(DELTA_D_FRACTION * span, floor)),
        "tau": float(max(TAU_FRACTION * span, floor)),
    }


def _wavelet(name) -> pywt.Wavelet:
    name = name or DEFAULT_WAVELET
    if isinstance(name, pywt.Wavelet):
        return name
    if name not in pywt.wavelist(kind="discrete"):
        raise ValueError(
            f"unknown wavelet {name!r}: expected a PyWavelets discrete wavelet "
            f"such as bior2.2, bior4.4, bior1.1, db2, sym4")
    return pywt.Wavelet(name)


# --------------------------------------------------------------------------
# fill and pad
# --------------------------------------------------------------------------
def fill_invalid(z: np.ndarray, valid: np.ndarray, sweeps: int = 4) -> np.ndarray:
    """Push-pull fill: invalid samples get a smooth value from the valid ones.

    Valid samples are returned unchanged. All-invalid input gives zeros."""
    z = np.asarray(z, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if valid.all():
        return z.copy()
    if not valid.any():
        return np.zeros_like(z)
    return _push_pull(np.where(valid, z, 0.0), valid, sweeps)


def _push_pull(z, valid, sweeps):
    r, c = z.shape
    if valid.all():
        return z
    if r == 1 and c == 1:  # cannot happen with any valid, kept for safety
        return z
    # push: 2×2 block means of the valid samples
    R, C = r + (r & 1), c + (c & 1)
    zs = np.zeros((R, C))
    ws = np.zeros((R, C))
    zs[:r, :c] = np.where(valid, z, 0.0)
    ws[:r, :c] = valid
    if r == 1:
        zs, ws = zs[:1], ws[:1]
        s = zs[:, 0::2] + zs[:, 1::2]
        w = ws[:, 0::2] + ws[:, 1::2]
    elif c == 1:
        zs, ws = zs[:, :1], ws[:, :1]
        s = zs[0::2] + zs[1::2]
        w = ws[0::2] + ws[1::2]
    else:
        s = zs[0::2, 0::2] + zs[1::2, 0::2] + zs[0::2, 1::2] + zs[1::2, 1::2]
        w = ws[0::2, 0::2] + ws[1::2, 0::2] + ws[0::2, 1::2] + ws[1::2, 1::2]
    cv = w > 0
    coarse = _push_pull(np.where(cv, s / np.maximum(w, 1), 0.0), cv, sweeps)
    # pull: parent value, then Jacobi sweeps on the invalid samples only
    up = coarse
    if r > 1:
        up = np.repeat(up, 2, axis=0)[:r]
    if c > 1:
        up = np.repeat(up, 2, axis=1)[:, :c]
    out = np.where(valid, z, up)
    holes = ~valid
    for _ in range(sweeps):
        p = np.pad(out, 1, mode="edge")
        avg = 0.25 * (p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:])
        out = np.where(holes, avg, out)
    return out


def _margin_squares(w: pywt.Wavelet) -> int:
    """Margin, in level-M squares, that keeps the periodic wrap out of reach."""
    # the level-m low-pass reaches (n-1)/2·(2^m − 1) samples from its centre, n
    # the number of taps; the placement looks one square side further out
    taps = np.flatnonzero(np.abs(np.asarray(w.dec_lo)) > 0)
    n = int(taps[-1] - taps[0] + 1) if taps.size else len(w.dec_lo)
    return max(1, math.ceil((n - 1) / 2))


def _n_squares(n_samples: int, m: int) -> int:
    """Squares of side 2^m covering the cells of an axis of n samples."""
    return max(1, -(-(int(n_samples) - 1) // (1 << m)))


def _edge_slope(x: np.ndarray, K: int) -> np.ndarray:
    """Least-squares slope of the last K samples along axis 1 (per row)."""
    K = min(K, x.shape[1])
    if K < 2:
        return np.zeros(x.shape[0])
    t = np.arange(K, dtype=np.float64) - (K - 1) / 2.0
    return (x[:, -K:] @ t) / float(t @ t)


def _extend_high(x: np.ndarray, width: int, K: int = 4) -> np.ndarray:
    """Append ``width`` samples along axis 1 by point reflection about the
    half-sample point just past the end, (N − 1/2, x[N−1] + s/2), s the
    least-squares slope of the last K samples: x[N−1+t] = 2c − x[N−t]. A linear
    signal stays linear; repeated when width exceeds the length."""
    while width > 0:
        w = min(width, x.shape[1])
        c = x[:, -1] + 0.5 * _edge_slope(x, K)
        x = np.concatenate([x, 2.0 * c[:, None] - x[:, ::-1][:, :w]], axis=1)
        width -= w
    return x


def _extend(x: np.ndarray, axis: int, before: int, after: int) -> np.ndarray:
    y = np.moveaxis(x, axis, 1) if x.ndim == 2 else x
    y = _extend_high(y, after)
    y = _extend_high(y[:, ::-1], before)[:, ::-1]
    return np.ascontiguousarray(np.moveaxis(y, 1, axis))


def _extend_into(x: np.ndarray, axis: int, before: int, after: int, K: int = 4) -> np.ndarray:
    """:func:`_extend` written into one array allocated once (``_extend`` makes three
    of the padded size on the way): the same numbers. Each edge slope is computed
    on an operand laid out as ``_extend``'s (a view of the input first, then
    contiguous or reversed runs), so numpy takes the same product routine."""
    n = x.shape[axis]
    shape = list(x.shape)
    shape[axis] = before + n + after
    out = np.empty(shape)
    y = np.moveaxis(x, axis, 1)
    o = np.moveaxis(out, axis, 1)
    o[:, before:before + n] = y
    lo, hi = before, before + n  # o[:, lo:hi] holds the array extended so far
    width = after
    while width > 0:
        length = hi - lo
        w = min(width, length)
        k = min(K, length)
        src = y if hi == before + n else np.ascontiguousarray(o[:, hi - k:hi])
        c = o[:, hi - 1] + 0.5 * _edge_slope(src, K)
        o[:, hi:hi + w] = 2.0 * c[:, None] - o[:, hi - w:hi][:, ::-1]
        hi += w
        width -= w
    width = before
    while width > 0:
        length = hi - lo
        w = min(width, length)
        k = min(K, length)
        if lo < before:  # a run this loop made: contiguous in _extend's reversed frame
            src = np.ascontiguousarray(o[:, lo:lo + k][:, ::-1])
        elif after > 0:  # the first run reversed: a reversed contiguous array
            src = np.ascontiguousarray(o[:, lo:lo + k])[:, ::-1]
        else:  # the input itself, reversed
            src = y[:, ::-1]
        c = o[:, lo] + 0.5 * _edge_slope(src, K)
        o[:, lo - w:lo] = (2.0 * c[:, None] - o[:, lo:lo + w])[:, ::-1]
        lo -= w
        width -= w
    return out


def _pad(z: np.ndarray, M: int, k: int):
    """Pad each axis to (n_squares + 2k)·2^M samples, P = k·2^M before the raster
    and the rest after, by half-sample point reflection (:func:`_extend_high`).
    Returns (padded, P)."""
    S = 1 << M
    P = k * S
    x = np.asarray(z, dtype=np.float64)
    for ax in (1, 0):
        n = x.shape[ax]
        L = (_n_squares(n, M) + 2 * k) * S
        after = L - P - n
        # _extend_into gives _extend's numbers when each side takes one reflection (a
        # repeated one computes its slope on a differently laid out run): the rasters
        # whose padding costs memory
        if P <= n + after and after <= n:
            x = _extend_into(x, ax, P, after)
        else:
            x = _extend(x, ax, P, after)
    return x, P


# --------------------------------------------------------------------------
# coefficient placement
# --------------------------------------------------------------------------
@lru_cache(maxsize=64)
def _centres(name: str) -> tuple[float, float]:
    """(c_a, c_d): centre of the low- and high-pass coefficient k, in input
    samples relative to 2k, measured from impulse responses (periodization)."""
    w = pywt.Wavelet(name)
    L = max(64, 8 * len(w.dec_lo))
    eye = np.eye(L)
    a, d = pywt.dwt(eye, w, mode=MODE, axis=1)  # row n: response to e_n
    k0 = L // 4
    n = np.arange(L, dtype=np.float64)

    def centre(col):
        wts = col ** 2
        return float((n * wts).sum() / wts.sum()) - 2 * k0

    return centre(a[:, k0]), centre(d[:, k0])


class _Layout:
    """Where coefficient k of level m lies, per band type, in square units."""

    def __init__(self, name: str, M: int):
        ca, cd = _centres(name)
        self.t_lo, self.t_hi = {}, {}
        A = 0.0  # position of low-pass coefficient 0 of level m-1, in samples
        for m in range(1, M + 1):
            h = 2.0 ** (m - 1)
            A_m = A + h * ca
            D_m = A + h * cd
            self.t_lo[m] = (A_m - h) / 2.0 ** m
            self.t_hi[m] = (D_m - h) / 2.0 ** m
            A = A_m


def _neighbours(n: int, t: float, start: int, count: int):
    """For squares start..start+count-1 along an axis of n coefficients, where
    coefficient k sits at square k + t: the two coefficients to choose from (the
    same one twice where t is near an integer: an index shift)."""
    s = np.arange(start, start + count)
    if abs(t - round(t)) < 0.25:
        k = np.clip(s - int(round(t)), 0, n - 1)
        return k, k
    k1 = np.clip(np.floor(s - t).astype(np.int64), 0, n - 1)
    return k1, np.clip(k1 + 1, 0, n - 1)


def _resample(arr: np.ndarray, axis: int, t: float, start: int, count: int) -> np.ndarray:
    """Values for squares start..start+count-1 along ``axis``; coefficient k sits
    at square k + t. Near-integer t: index shift; otherwise the two neighbours
    are combined, keeping the one with the larger magnitude."""
    k1, k2 = _neighbours(arr.shape[axis], t, start, count)
    a = np.take(arr, k1, axis=axis)
    if k2 is k1:
        return a
    b = np.take(arr, k2, axis=axis)
    return np.where(np.abs(b) > np.abs(a), b, a)


# a padded array this small keeps to PyWavelets' own dwt2 (the same numbers): the
# kernel's load, about 0.07 s once a process, is then most of a small command's
# analysis; from here up the loaded kernel wins (crater's 211k samples: 16 ms
# against PyWavelets' 21 ms in process)
DWT_KERNEL_SAMPLES = 1 << 16


def _dwt2_owned(held: list, w: pywt.Wavelet):
    """pywt.dwt2 of ``held[0]``, dropping the input as soon as it is used (``held`` is
    emptied, so the caller's reference goes too). A large array goes to
    :mod:`heightmesh.dwt`: the same numbers, and no half-way array of its size."""
    x = held.pop()
    if x.size < DWT_KERNEL_SAMPLES:
        return pywt.dwt2(x, w, mode=MODE)
    from .dwt import dwt2_level

    return dwt2_level(x, w)


def _decompose(held: list, w: pywt.Wavelet, M: int, P: int, shape, layout: _Layout):
    """Level-by-level dwt2 of the padded array ``held[0]`` (taken out of the list, so
    it is freed after the first level); per level (d1, d2, d3) raw, placed on the
    level-m squares of the original raster."""
    rows, cols = shape
    out = {}
    for m in range(1, M + 1):
        a, (cH, cV, cD) = _dwt2_owned(held, w)
        held.append(a)
        del a
        q = P >> m
        ny, nx = _n_squares(rows, m), _n_squares(cols, m)
        tl, th = layout.t_lo[m], layout.t_hi[m]

        def place(band, t0, t1):
            from .dwt import place

            return place(band, _neighbours(band.shape[0], t0, q, ny),
                         _neighbours(band.shape[1], t1, q, nx))

        d1 = place(cV, tl, th)  # ψ along x (axis 1), φ along y
        d2 = place(cH, th, tl)  # φ along x, ψ along y
        d3 = place(cD, th, th)
        del cH, cV, cD
        out[m] = (d1, d2, d3)
    held.clear()
    return out


# --------------------------------------------------------------------------
# calibration (1-D, the same placement code)
# --------------------------------------------------------------------------
def _lo_gain(w: pywt.Wavelet) -> float:
    return float(np.sum(w.dec_lo))


@lru_cache(maxsize=256)
def _step_norm(name: str, m: int) -> float:
    """Mean |level-m detail| of the square a unit step crosses, over the 2^m
    step positions inside the square, times the low-pass gain of the other axis
    (a 2-D vertical step = 1-D step ⊗ constant)."""
    w = pywt.Wavelet(name)
    S = 1 << m
    k = _margin_squares(w)
    nsq = 2 * k + 3
    L = nsq * S
    s0 = k + 1  # the square under test
    cells = s0 * S + np.arange(S)  # the step lies in cell (c, c+1)
    X = (np.arange(L)[None, :] > cells[:, None]).astype(np.float64)
    layout = _Layout(name, m)
    a = X
    for _ in range(m):
        a, d = pywt.dwt(a, w, mode=MODE, axis=1)
    v = _resample(d, 1, layout.t_hi[m], s0, 1)[:, 0]
    return float(np.mean(np.abs(v))) * _lo_gain(w) ** m


@lru_cache(maxsize=256)
def _ramp_norm(name: str, m: int) -> float:
    """Signed level-m detail of a unit ramp (z = col) at an interior square,
    times the other axis' low-pass gain: turns Haar details into slopes."""
    w = pywt.Wavelet(name)
    S = 1 << m
    k = _margin_squares(w)
    nsq = 2 * k + 3
    x = np.arange(nsq * S, dtype=np.float64) - (k + 1) * S
    layout = _Layout(name, m)
    a = x
    for _ in range(m):
        a, d = pywt.dwt(a, w, mode=MODE)
    v = _resample(d, 0, layout.t_hi[m], k + 1, 1)[0]
    return float(v) * _lo_gain(w) ** m


# --------------------------------------------------------------------------
# the analysis object
# --------------------------------------------------------------------------
@dataclasses.dataclass
class Analysis:
    """Result of :func:`analyse`. Level arrays are indexed ``[j, i]`` (square row,
    square column) on the level-m grid of ``grid_shape(m)`` squares.

    d1, d2, d3 : dict m -> (ny_m, nx_m) float64
        Normalised detail coefficients of the energy wavelet, in height units
        (a step of height h through a square gives |d¹| ≈ h). d¹ responds to
        variation along x (columns), d² along y (rows), d³ diagonal.
    gx, gy : dict m -> (ny_m, nx_m) float64
        Orientation wavelet (Haar) details as slopes: ∂z/∂col and ∂z/∂row,
        height units per sample (row grows downward).
    """

    levels: int
    wavelet: str
    theta_wavelet: str
    shape: tuple
    padding: int
    d1: dict
    d2: dict
    d3: dict
    gx: dict
    gy: dict
    mean: float = 0.0

    def square(self, m: int) -> int:
        return 1 << int(m)

    def grid_shape(self, m: int) -> tuple[int, int]:
        """(ny_m, nx_m) = (ceil((rows−1)/2^m), ceil((cols−1)/2^m)), at least 1:
        squares of 2^m cells covering every cell of the raster."""
        return (_n_squares(self.shape[0], m), _n_squares(self.shape[1], m))

    def _check(self, m):
        if m not in self.d1:
            raise ValueError(f"level {m} outside 1..{self.levels}")

    def detail(self, m: int) -> np.ndarray:
        """(3, ny, nx): d¹, d², d³ at level m."""
        self._check(m)
        return np.stack([self.d1[m], self.d2[m], self.d3[m]])

    def energy(self, m: int) -> np.ndarray:
        """√e, e = |d¹|² + |d²|² + |d³|² (paper eq. 7), in height units."""
        self._check(m)
        return np.sqrt(self.d1[m] ** 2 + self.d2[m] ** 2 + self.d3[m] ** 2)

    def gradient(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """(∂z/∂col, ∂z/∂row) per level-m square (paper eq. 5, Haar details)."""
        self._check(m)
        return self.gx[m], self.gy[m]

    def theta(self, m: int) -> np.ndarray:
        """θ = atan(d¹/d²) (eq. 6) with d¹ = ∂z/∂col, d² = ∂z/∂row, folded into
        (−π/2, π/2]. θ = 0: z varies along rows only (horizontal contours);
        |θ| = π/2: along columns only (vertical contours); θ > 0 (the slopes have
        the same sign): contours run "/" on a north-up map, θ < 0: "\\"."""
        gx, gy = self.gradient(m)
        th = np.arctan2(gx, gy)
        th = np.where(th > np.pi / 2, th - np.pi, th)
        th = np.where(th <= -np.pi / 2, th + np.pi, th)
        return th

    def dominant(self, m: int, tau: float = 0.0) -> np.ndarray:
        """int8 (ny, nx): k in {1, 2, 3} of the largest |d^k| when it exceeds τ,
        else 0 (no dominant coefficient: a flat square)."""
        self._check(m)
        # argmax over (|d¹|, |d²|, |d³|), the first of equal ones, without stacking
        # them: a NaN makes the square's largest NaN, which is not above τ (0)
        a1, a2, a3 = np.abs(self.d1[m]), np.abs(self.d2[m]), np.abs(self.d3[m])
        k = np.where(a2 > a1, np.int8(2), np.int8(1))
        top = np.maximum(a1, a2)
        k = np.where(a3 > top, np.int8(3), k)
        np.maximum(top, a3, out=top)
        return np.where(top > tau, k, np.int8(0))

    def at(self, m: int, rows_f, cols_f) -> tuple[np.ndarray, np.ndarray]:
        """Coefficient indices (j, i) = (floor(row/2^m), floor(col/2^m)), clipped
        to the level-m grid, for float sample positions (e.g. triangle centroids)."""
        ny, nx = self.grid_shape(m)
        S = float(1 << m)
        j = np.floor(np.asarray(rows_f, dtype=np.float64) / S).astype(np.int64)
        i = np.floor(np.asarray(cols_f, dtype=np.float64) / S).astype(np.int64)
        return np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1)


def _prepared(field: HeightField):
    z = np.asarray(field.z, dtype=np.float64)
    valid = np.asarray(field.valid, dtype=bool) & np.isfinite(z)
    if valid.all():  # the same numbers without the masked copies
        mean = float(z.ravel().mean())
        return z - mean, valid, mean
    mean = float(z[valid].mean()) if valid.any() else 0.0
    x = fill_invalid(np.where(valid, z - mean, 0.0), valid)
    return x, valid, mean


def analyse(field: HeightField, levels: int | None = None, wavelet: str | None = None) -> Analysis:
    """Wavelet analysis of ``field`` to level ``levels`` (default
    :func:`default_levels`) with ``wavelet`` (default :data:`DEFAULT_WAVELET`).
    See the module docstring for centring, fill, padding, placement and
    normalisation."""
    w = _wavelet(wavelet)
    rows, cols = field.shape
    if rows < 1 or cols < 1:
        raise ValueError(f"empty raster of shape {field.shape}")
    M = default_levels(field.shape) if levels is None else int(levels)
    if M < 1:
        raise ValueError(f"levels must be >= 1, got {levels}")
    top = max_levels(field.shape)
    if M > top:
        raise ValueError(f"levels {M} is too many for a {rows}x{cols} raster: at most {top} "
                         f"(one level-{top} square already covers it)")
    x, _valid, mean = _prepared(field)

    out = {}
    for wl in (w, pywt.Wavelet(THETA_WAVELET)):
        k = _margin_squares(wl)
        xp, P = _pad(x, M, k)
        held = [xp]
        del xp
        out[wl.name] = (_decompose(held, wl, M, P, (rows, cols), _Layout(wl.name, M)), P)
    del x

    raw, P = out[w.name]
    d1, d2, d3 = {}, {}, {}
    for m in range(1, M + 1):
        n = _step_norm(w.name, m)
        a, b, c = raw[m]
        d1[m], d2[m], d3[m] = a / n, b / n, c / n
    hraw, _ = out[THETA_WAVELET]
    gx, gy = {}, {}
    for m in range(1, M + 1):
        n = _ramp_norm(THETA_WAVELET, m)
        gx[m] = hraw[m][0] / n
        gy[m] = hraw[m][1] / n
    return Analysis(levels=M, wavelet=w.name, theta_wavelet=THETA_WAVELET,
                    shape=(rows, cols), padding=P, d1=d1, d2=d2, d3=d3, gx=gx, gy=gy,
                    mean=mean)


# --------------------------------------------------------------------------
# de-noising
# --------------------------------------------------------------------------
def _equivalent_norms(w: pywt.Wavelet, L: int):
    """||h_l||, ||g_l|| of the level-l equivalent analysis filters, l = 1..L."""
    lo = np.asarray(w.dec_lo, dtype=np.float64)
    hi = np.asarray(w.dec_hi, dtype=np.float64)
    h = np.array([1.0])
    out = []
    for l in range(1, L + 1):
        step = 1 << (l - 1)
        up_lo = np.zeros((len(lo) - 1) * step + 1)
        up_lo[::step] = lo
        up_hi = np.zeros((len(hi) - 1) * step + 1)
        up_hi[::step] = hi
        g = np.convolve(h, up_hi)
        h = np.convolve(h, up_lo)
        out.append((float(np.linalg.norm(h)), float(np.linalg.norm(g))))
    return out


def denoise(field: HeightField, wavelet: str | None = None, levels: int | None = None) -> HeightField:
    """Wavelet de-noising (VisuShrink, the universal threshold of Donoho & Johnstone).

    Rule: the centred, filled, odd-reflection-padded field is decomposed with
    ``wavelet`` (default :data:`DEFAULT_DENOISE_WAVELET`, the orthogonal
    ``sym4``) to ``levels`` (default :func:`default_levels`), periodization
    mode. The noise σ is MAD(finest diagonal details over the raster)/0.6745;
    every detail coefficient is soft-thresholded at λ = σ·√(2·ln N), N the
    number of valid samples (for a non-orthogonal wavelet λ is scaled per band
    by the norm of its equivalent analysis filter, so it stays σ√(2 ln N) in
    noise units). The reconstruction is cropped back to the original shape and
    the mean added back; invalid samples stay invalid (NaN). ``meta['denoise']``
    records wavelet, levels, sigma and threshold.
    """
    w = _wavelet(wavelet or DEFAULT_DENOISE_WAVELET)
    rows, cols = field.shape
    L = default_levels(field.shape) if levels is None else int(levels)
    x, valid, mean = _prepared(field)
    nvalid = int(valid.sum())
    if nvalid < 4 or min(rows, cols) < 2:
        return dataclasses.replace(field, z=field.z.copy(), valid=field.valid.copy(),
                                   meta={**field.meta, "denoise": {"wavelet": w.name, "levels": L,
                                                                   "sigma": 0.0, "threshold": 0.0}})
    k = _margin_squares(w)
    xp, P = _pad(x, L, k)
    coeffs = pywt.wavedec2(xp, w, mode=MODE, level=L)
    norms = _equivalent_norms(w, L)
    # finest diagonal details over the raster only
    cD1 = coeffs[-1][2]
    r0, c0 = P // 2, P // 2
    core = cD1[r0:r0 + max(1, (rows + 1) // 2), c0:c0 + max(1, (cols + 1) // 2)]
    g1 = norms[0][1]
    sigma = float(np.median(np.abs(core))) / 0.6745 / (g1 * g1)
    lam = sigma * math.sqrt(2.0 * math.log(nvalid))
    new = [coeffs[0]]
    for idx, bands in enumerate(coeffs[1:]):
        lvl = L - idx  # coeffs[1] is level L
        hn, gn = norms[lvl - 1]
        gains = (gn * hn, hn * gn, gn * gn)  # cH, cV, cD
        new.append(tuple(pywt.threshold(b, lam * g, mode="soft") for b, g in zip(bands, gains)))
    rec = pywt.waverec2(new, w, mode=MODE)[P:P + rows, P:P + cols] + mean
    z = np.where(field.valid, rec, np.nan)
    meta = {**field.meta, "denoise": {"wavelet": w.name, "levels": L, "sigma": sigma,
                                      "threshold": lam}}
    return dataclasses.replace(field, z=z, valid=field.valid.copy(), meta=meta)
