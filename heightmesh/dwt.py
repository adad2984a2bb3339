"""One level of the 2-D periodized wavelet transform, with PyWavelets' arithmetic.

``pywt.dwt2`` of a large padded raster is most of the analysis' time: its pass
down the columns (axis 0) walks the array with a stride, and the two axis passes
keep a half-way array of the raster's size. :func:`dwt2_level` makes both passes
per output row, in parallel over rows, and gives the same coefficients bit for
bit: every coefficient is the sum, started from 0 and taken in PyWavelets' own
order (``downsampling_convolution_periodization``), of the same products. The
column pass skips zero taps, which is exact: a sum started at +0 never becomes
−0, so adding a product ±0 leaves it unchanged. The layouts it does not cover (an odd
length, an axis shorter than the filter) go to ``pywt.dwt2``.
"""
from __future__ import annotations

import numpy as np
import pywt
from numba import prange

from .jit import helper, kernel


@helper
def _tap(i, t, n):
    """The (filter index, input index) of the t-th product of output sample i
    (PyWavelets' order: ascending filter index, except past the high end, where
    the wrapped samples come first, from input 0 up)."""
    if i < n:
        k = i - t
        return t, k + n if k < 0 else k
    wrapped = i - n + 1
    if t < wrapped:
        return i - n - t, t
    return t, i - t


@helper
def _row_pass(row, n, lo, hi, a, d):
    """The low- and high-pass halves of one row (length n) into ``a`` and ``d``."""
    F = lo.size
    h = F // 2
    for p in range(n // 2):
        i = h + 2 * p
        sl = 0.0
        sh = 0.0
        for t in range(F):
            j, k = _tap(i, t, n)
            v = row[k]
            sl += lo[j] * v
            sh += hi[j] * v
        a[p] = sl
        d[p] = sh


@helper
def _output_row(x, lo, hi, cA, cH, cV, cD, o, rl, rh):
    """Output row ``o`` of all four bands: the column pass into ``rl``/``rh`` (zeroed
    here), then each one's row pass."""
    n0, n1 = x.shape
    F = lo.size
    h = F // 2
    for c in range(n1):
        rl[c] = 0.0
        rh[c] = 0.0
    i = h + 2 * o
    for t in range(F):
        j, r = _tap(i, t, n0)
        fl = lo[j]
        fh = hi[j]
        if fl != 0.0:
            for c in range(n1):
                rl[c] += fl * x[r, c]
        if fh != 0.0:
            for c in range(n1):
                rh[c] += fh * x[r, c]
    _row_pass(rl, n1, lo, hi, cA[o], cV[o])
    _row_pass(rh, n1, lo, hi, cH[o], cD[o])


@kernel(parallel=True)
def _dwt2(x, lo, hi, cA, cH, cV, cD):
    n0, n1 = x.shape
    for o in prange(n0 // 2):
        _output_row(x, lo, hi, cA, cH, cV, cD, o, np.empty(n1), np.empty(n1))


@kernel
def _dwt2_serial(x, lo, hi, cA, cH, cV, cD):
    n0, n1 = x.shape
    rl = np.empty(n1)
    rh = np.empty(n1)
    for o in range(n0 // 2):
        _output_row(x, lo, hi, cA, cH, cV, cD, o, rl, rh)


# below this many samples a level runs on one thread: a parallel loop costs a few µs to
# start when its threads are awake, but a median of 2 ms when another process keeps a
# core busy, and one level of a 2^20-sample array takes a few ms on one thread
PARALLEL_DWT = 1 << 20


def dwt2_level(x: np.ndarray, w: pywt.Wavelet):
    """``pywt.dwt2(x, w, mode='periodization')``: (cA, (cH, cV, cD)), the same numbers."""
    lo = np.asarray(w.dec_lo, dtype=np.float64)
    hi = np.asarray(w.dec_hi, dtype=np.float64)
    n0, n1 = x.shape
    F = lo.size
    if n0 % 2 or n1 % 2 or n0 < F or n1 < F or x.dtype != np.float64:
        return pywt.dwt2(x, w, mode="periodization")
    x = np.ascontiguousarray(x)
    cA, cH, cV, cD = (np.empty((n0 // 2, n1 // 2)) for _ in range(4))
    (_dwt2 if x.size >= PARALLEL_DWT else _dwt2_serial)(x, lo, hi, cA, cH, cV, cD)
    return cA, (cH, cV, cD)


@helper
def _place_row(band, r1, r2, c1, c2, out, j):
    """Square row ``j`` of :func:`place`."""
    a = band[r1[j]]
    b = band[r2[j]]
    for i in range(c1.size):
        p = c1[i]
        q = c2[i]
        # down the column first, then along the row, as two np.where passes would
        u = b[p] if abs(b[p]) > abs(a[p]) else a[p]
        v = b[q] if abs(b[q]) > abs(a[q]) else a[q]
        out[j, i] = v if abs(v) > abs(u) else u


@kernel(parallel=True)
def _place(band, r1, r2, c1, c2, out):
    for j in prange(r1.size):
        _place_row(band, r1, r2, c1, c2, out, j)


@kernel
def _place_serial(band, r1, r2, c1, c2, out):
    for j in range(r1.size):
        _place_row(band, r1, r2, c1, c2, out, j)


# below this many squares a band is placed on one thread: starting the parallel
# loop costs ~70 us a call, the whole placement of a 256 x 256 band about as much
PARALLEL_PLACE = 1 << 16


def place(band: np.ndarray, rows, cols) -> np.ndarray:
    """``band`` resampled to the squares: of the two coefficients ``rows`` gives per
    square row (and then ``cols`` per square column), the one with the larger
    magnitude, the first on a tie; a pure choice, so no number changes."""
    (r1, r2), (c1, c2) = rows, cols
    out = np.empty((r1.size, c1.size))
    run = _place if out.size >= PARALLEL_PLACE else _place_serial
    run(np.ascontiguousarray(band), r1.astype(np.int64), r2.astype(np.int64),
        c1.astype(np.int64), c2.astype(np.int64), out)
    return out
