"""Geometry every pass shares: exact predicates on integer grid samples, the
smallest angle of a triangle, and the scan that finds a triangle's largest
vertical error (numba).

The scan is fast and approximate where that cannot matter and exact where it
can: see docs/method.md, "Exact where it matters".
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic
from .jit import helper

from .evaluation import _edges, _interp, _row, _setup, _sort3

# The fast scan's error differs from the evaluator's by less than
# DELTA_PER_HEIGHT * (largest |height|); docs/method.md derives the bound.
DELTA_PER_HEIGHT = 2.0 ** -44
EXACT_BOX = 64  # samples in a triangle's bounding box below which the exact scan is used


def scan_delta(z: np.ndarray) -> float:
    """The margin within which the fast scan defers to the exact one, for heights ``z``."""
    finite = z[np.isfinite(z)]
    zmax = float(np.abs(finite).max()) if finite.size else 0.0
    return DELTA_PER_HEIGHT * zmax


@intrinsic
def prefetch(typingctx, arr, idx):
    """Ask for the cache line holding arr[idx] ahead of its use (llvm.prefetch)."""
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]],
                                       wraparound=False)
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3),
                          ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


@helper(inline="always")
def orient(ra, ca, rb, cb, rp, cp):
    """Twice the signed area of (a, b, p) in the frame (col, -row); > 0 is CCW."""
    return (cb - ca) * (ra - rp) - (ra - rb) * (cp - ca)


@helper(inline="always")
def incircle(ra, ca, rb, cb, rc, cc, rd, cd):
    """> 0 when d lies inside the circumcircle of CCW triangle (a, b, c)."""
    ax = float(ca - cd)
    ay = float(rd - ra)
    bx = float(cb - cd)
    by = float(rd - rb)
    cx = float(cc - cd)
    cy = float(rd - rc)
    a2 = ax * ax + ay * ay
    b2 = bx * bx + by * by
    c2 = cx * cx + cy * cy
    return ax * (by * c2 - b2 * cy) - ay * (bx * c2 - b2 * cx) + a2 * (bx * cy - by * cx)


@helper
def max_cos(ra, ca, rb, cb, rc, cc, sx, sy):
    """The cosine of a triangle's smallest angle (1 when degenerate): it orders
    triangles as :func:`min_angle` does (the arccos is decreasing), without the arccos."""
    ax = ca * sx
    ay = -ra * sy
    bx = cb * sx
    by = -rb * sy
    cx = cc * sx
    cy = -rc * sy
    la2 = (bx - cx) ** 2 + (by - cy) ** 2
    lb2 = (ax - cx) ** 2 + (ay - cy) ** 2
    lc2 = (ax - bx) ** 2 + (ay - by) ** 2
    la = np.sqrt(la2)
    lb = np.sqrt(lb2)
    lc = np.sqrt(lc2)
    if la == 0.0 or lb == 0.0 or lc == 0.0:
        return 1.0
    c0 = (lb * lb + lc * lc - la * la) / (2.0 * lb * lc)
    c1 = (la * la + lc * lc - lb * lb) / (2.0 * la * lc)
    c2 = (la * la + lb * lb - lc * lc) / (2.0 * la * lb)
    return min(1.0, max(-1.0, max(c0, max(c1, c2))))


@helper
def min_angle(ra, ca, rb, cb, rc, cc, sx, sy):
    """Smallest interior angle (radians) of a triangle, x scaled by sx, y by sy: the
    angle with the largest cosine (law of cosines), one arccos (0 when degenerate)."""
    return np.arccos(max_cos(ra, ca, rb, cb, rc, cc, sx, sy))


@helper(inline="always")
def _triangle(z, ncols, r0, c0, r1, c1, r2, c2):
    """What the exact scans start from: the vertices in the evaluator's (row, col)
    order with their heights, the twice-area and its sign, and the bounding box."""
    za = z[r0 * ncols + c0]
    zb = z[r1 * ncols + c1]
    zc = z[r2 * ncols + c2]
    r0, c0, za, r1, c1, zb, r2, c2, zc = _sort3(r0, c0, za, r1, c1, zb, r2, c2, zc)
    area, sg = _setup(r0, c0, r1, c1, r2, c2)
    return (r0, c0, za, r1, c1, zb, r2, c2, zc, area, sg, min(r0, min(r1, r2)),
            max(r0, max(r1, r2)), min(c0, min(c1, c2)), max(c0, max(c1, c2)))


@helper
def exact_scan_until(z, zs, ncols, r0, c0, r1, c1, r2, c2, stop):
    """The evaluator's own arithmetic over one triangle: (max error, flat index of
    the worst sample or -1), or as soon as one sample's error is above ``stop``, that
    error and its sample. Samples where ``zs`` is NaN do not count."""
    r0, c0, za, r1, c1, zb, r2, c2, zc, area, sg, rmin, rmax, cmin0, cmax0 = _triangle(
        z, ncols, r0, c0, r1, c1, r2, c2)
    if area == 0:
        return 0.0, -1
    best = 0.0
    worst = -1
    for r in range(rmin, rmax + 1):
        a0, b0, a1, b1, a2, b2, lo, hi = _row(r, sg, r0, c0, r1, c1, r2, c2, cmin0,
                                               cmax0)
        for k in range(r * ncols + lo, r * ncols + hi + 1):  # flat sample indices
            v = zs[k]
            if v != v:
                continue
            c = k - r * ncols
            e = abs(_interp(za, zb, zc, r0, c0, r1, c1, r2, c2, a0 * c + b0, a1 * c + b1,
                            a2 * c + b2, area, r, c) - v)
            if e > best:
                best = e
                worst = k
                if best > stop:
                    return best, worst
    return best, worst


@helper(inline="always")
def _float_span(a, b, lo, hi):
    """Narrow [lo, hi] to the integer c with a*c + b >= 0, dividing in floats: for
    a box's small integers the quotient's floor (or ceiling) is exact, since an
    integer n and a quotient b/a != n differ by at least 1/|a|, far above the
    rounding of b/a (|a n| < 2^52)."""
    if a > 0:
        m = np.int64(np.ceil(-np.float64(b) / np.float64(a)))
        if m > lo:
            lo = m
    elif a < 0:
        m = np.int64(np.floor(np.float64(b) / np.float64(-a)))
        if m < hi:
            hi = m
    elif b < 0:
        hi = lo - 1
    return lo, hi


@helper
def exact_box_until(z, zs, ncols, r0, c0, r1, c1, r2, c2, stop):
    """:func:`exact_scan_until` for a small triangle, to the bit: the same samples in
    the same order with the same arithmetic. Each row's span comes from three float
    divisions (exact here, see :func:`_float_span`) instead of the integer floor
    divisions :func:`exact_scan_until` makes, or of testing every sample of the
    bounding box, whose row ends mispredict (a small triangle's scan is mostly
    set-up). A triangle of twice-area 1 covers its vertices only, whose error is
    zero: it needs no scan."""
    r0, c0, za, r1, c1, zb, r2, c2, zc, area, sg, rmin, rmax, cmin, cmax = _triangle(
        z, ncols, r0, c0, r1, c1, r2, c2)
    if area <= 1:
        return 0.0, -1
    a0, b0, a1, b1, a2, b2 = _edges(rmin, sg, r0, c0, r1, c1, r2, c2)
    d0 = sg * (c2 - c1)
    d1 = sg * (c0 - c2)
    d2 = sg * (c1 - c0)
    best = 0.0
    worst = -1
    for r in range(rmin, rmax + 1):
        lo, hi = _float_span(a0, b0, cmin, cmax)
        lo, hi = _float_span(a1, b1, lo, hi)
        lo, hi = _float_span(a2, b2, lo, hi)
        w0 = a0 * lo + b0
        w1 = a1 * lo + b1
        w2 = a2 * lo + b2
        base = r * ncols
        for c in range(lo, hi + 1):
            v = zs[base + c]
            if v == v:
                e = abs(_interp(za, zb, zc, r0, c0, r1, c1, r2, c2, w0, w1, w2, area, r,
                                c) - v)
                if e > best:
                    best = e
                    worst = base + c
                    if best > stop:
                        return best, worst
            w0 += a0
            w1 += a1
            w2 += a2
        b0 -= d0
        b1 -= d1
        b2 -= d2
    return best, worst


@helper
def exact_scan(z, zs, ncols, r0, c0, r1, c1, r2, c2):
    """:func:`exact_scan_until` to the end: the largest error and its sample."""
    return exact_scan_until(z, zs, ncols, r0, c0, r1, c1, r2, c2, np.inf)


@helper
def _scan(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, bound, stop, exact_stop):
    """:func:`scan`, the exact scan of a small triangle stopping above ``exact_stop``."""
    ra = np.int64(ra)
    ca = np.int64(ca)
    rb = np.int64(rb)
    cb = np.int64(cb)
    rc = np.int64(rc)
    cc = np.int64(cc)
    if (max(ra, max(rb, rc)) - min(ra, min(rb, rc)) + 1) * (
            max(ca, max(cb, cc)) - min(ca, min(cb, cc)) + 1) <= EXACT_BOX:
        # a small triangle: the set-up dominates, and the evaluator's own
        # arithmetic costs no more (and breaks ties as the evaluator does)
        return exact_box_until(z, zs, ncols, ra, ca, rb, cb, rc, cc, exact_stop)
    za = z[ra * ncols + ca]
    zb = z[rb * ncols + cb]
    zc = z[rc * ncols + cc]
    r0, c0, z0, r1, c1, z1, r2, c2, z2 = _sort3(ra, ca, za, rb, cb, zb, rc, cc, zc)
    area, sg = _setup(r0, c0, r1, c1, r2, c2)
    if area == 0:
        return 0.0, -1
    inv = 1.0 / area
    g1 = (z1 - z0) * inv
    g2 = (z2 - z0) * inv
    a1 = sg * (r0 - r2)
    a2 = sg * (r1 - r0)
    stop_hi = stop + delta
    # the same three vertices sorted by row for the edge walk: t(op), m(iddle), b(ottom)
    rt, ct, rm, cm, rbt, cbt = r0, c0, r1, c1, r2, c2
    if rm < rt:
        rt, ct, rm, cm = rm, cm, rt, ct
    if rbt < rm:
        rm, cm, rbt, cbt = rbt, cbt, rm, cm
        if rm < rt:
            rt, ct, rm, cm = rm, cm, rt, ct
    # which side of the long edge t->b the middle vertex lies on
    cross = (cm - ct) * (rbt - rt) - (cbt - ct) * (rm - rt)
    long_left = cross > 0
    # long edge walker: x(r) = ct + (r - rt) * ldc / ldr, as q + rem / ldr
    ldr = rbt - rt
    ldc = cbt - ct
    lqd = ldc // ldr
    lrd = ldc - lqd * ldr
    lq = np.int64(0)
    lrem = np.int64(0)
    # chain walker: t->m first (unless t and m share a row), then m->b
    if rm > rt:
        hr0, hc0, hdr, hdc = rt, ct, rm - rt, cm - ct
    else:
        hr0, hc0, hdr, hdc = rm, cm, rbt - rm, cbt - cm
    hqd = hdc // hdr
    hrd = hdc - hqd * hdr
    hq = np.int64(0)
    hrem = np.int64(0)
    best = 0.0
    worst = -1
    # samples within tol of the largest error may tie with it in exact arithmetic:
    # then the evaluator's arithmetic picks the worst sample (the first, row by row)
    tol = 2.0 * delta
    thr = best - tol
    one = np.uint64(1)
    tie = False
    for r in range(rt, rbt + 1):
        if r == rm and rm > rt and rm < rbt:
            hr0, hc0, hdr, hdc = rm, cm, rbt - rm, cbt - cm
            hqd = hdc // hdr
            hrd = hdc - hqd * hdr
            hq = 0
            hrem = 0
        lf = ct + lq
        lc_ = lf + (1 if lrem > 0 else 0)
        hf = hc0 + hq
        hc_ = hf + (1 if hrem > 0 else 0)
        if long_left:
            lo = lc_
            hi = hf
        else:
            lo = hc_
            hi = lf
        if lo <= hi:
            # the rows two ahead, roughly where they will be read: a large triangle's
            # rows are far apart in memory and each is a few cache lines
            if r + 2 <= rbt:
                pbase = (r + 2) * ncols
                for q in range(max(0, lo - 8), hi + 9, 8):
                    prefetch(zs, np.uint64(pbase + q))
            w1 = a1 * lo + sg * (-(r0 - r2) * c2 - (c0 - c2) * (r - r2))
            w2 = a2 * lo + sg * (-(r1 - r0) * c0 - (c1 - c0) * (r - r0))
            base = r * ncols
            # the weights are exact integers, so float(w) is what a float accumulator
            # would hold; an unsigned index needs no negative-index check. A first,
            # branch-free (vectorised) pass only counts the samples above thr: most
            # rows have none, and leave best, worst and tie as they are
            k = np.uint64(base + lo)
            above = 0
            for j in range(hi - lo + 1):
                e = abs(z0 + float(w1 + j * a1) * g1 + float(w2 + j * a2) * g2
                        - zs[k + np.uint64(j)])
                if e > thr:
                    above += 1
            if above > 0:
                for c in range(lo, hi + 1):
                    e = abs(z0 + float(w1) * g1 + float(w2) * g2 - zs[k])
                    if e > thr:
                        if e > best:
                            tie = e <= best + tol
                            best = e
                            thr = best - tol
                            worst = base + c
                            if best > stop_hi:
                                return best, worst
                        else:
                            tie = True
                    w1 += a1
                    w2 += a2
                    k += one
        lq += lqd
        lrem += lrd
        if lrem >= ldr:
            lq += 1
            lrem -= ldr
        hq += hqd
        hrem += hrd
        if hrem >= hdr:
            hq += 1
            hrem -= hdr
    if (not tie and (best > delta or (g1 == 0.0 and g2 == 0.0))
            and (best > bound + delta or best <= bound - delta)):
        return best, worst
    # close to the bound, a possible tie, or no error on a sloping triangle
    # (both common on quantised data): the evaluator's arithmetic decides (on a
    # level triangle the plane is exact already)
    return exact_scan(z, zs, ncols, ra, ca, rb, cb, rc, cc)


@helper
def scan(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, bound, stop):
    """Largest vertical error over the samples a triangle covers (edges included).

    Returns (error, flat index of the worst sample or -1). The error is within
    ``delta`` of the evaluator's, and on the same side of ``bound`` as the
    evaluator's: a triangle close to the bound is scanned again exactly. The
    scan stops once the error is surely above ``stop`` (it then returns an
    error above ``stop``, not the maximum). Rows are walked edge by edge with
    integer steps; the height is the plane through the vertices, in the
    evaluator's vertex order.
    """
    return _scan(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, bound, stop, np.inf)


@helper
def scan_until(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, bound, stop):
    """:func:`scan`, with the small triangles' exact scan also stopping once an error
    is above ``stop`` (the fast scan of larger ones stops by itself). Below ``stop``
    the result is the scan's, to the bit."""
    return _scan(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, bound, stop, stop)


@helper
def exact_error_at(z, zs, ncols, ra, ca, rb, cb, rc, cc, r, c):
    """The evaluator's error at sample (r, c) under triangle (a, b, c), the same
    value bit for bit as :func:`exact_scan` finds there; -1 when the sample is
    outside the closed triangle, invalid (NaN in ``zs``) or the triangle is
    degenerate. A lower bound of the triangle's error from one sample, for tests
    that reject before they scan."""
    r = np.int64(r)
    c = np.int64(c)
    v = zs[r * ncols + c]
    if v != v:
        return -1.0
    r0, c0, z0, r1, c1, z1, r2, c2, z2 = _sort3(
        np.int64(ra), np.int64(ca), z[ra * ncols + ca], np.int64(rb), np.int64(cb),
        z[rb * ncols + cb], np.int64(rc), np.int64(cc), z[rc * ncols + cc])
    area, sg = _setup(r0, c0, r1, c1, r2, c2)
    if area == 0:
        return -1.0
    w0 = sg * ((r2 - r1) * (c - c1) - (c2 - c1) * (r - r1))
    w1 = sg * ((r0 - r2) * (c - c2) - (c0 - c2) * (r - r2))
    w2 = sg * ((r1 - r0) * (c - c0) - (c1 - c0) * (r - r0))
    if w0 < 0 or w1 < 0 or w2 < 0:
        return -1.0
    return abs(_interp(z0, z1, z2, r0, c0, r1, c1, r2, c2, w0, w1, w2, area, r, c) - v)
