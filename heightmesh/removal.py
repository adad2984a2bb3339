"""Vertex removal by the normal autocorrelation eigenvalues (paper §4.2.2), and
the hole re-triangulation it shares with the clean-up.

A vertex goes where the two smaller eigenvalues of R(v) = (1/k) Σ n nᵀ over its
triangles are below δλ (the surface is flat around it); its hole is filled
constrained-Delaunay. :func:`remove_vertex` also fills the holes of the
bound-keeping clean-up (:mod:`heightmesh.cleanup`). docs/method.md §3.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .jit import helper, kernel

from .geometry import exact_error_at, incircle, max_cos, orient, scan, scan_until
from .halfedge import (
    MAXPOLY, NT, NV, NVLIVE, TA, TB, TC, TSTAMP, TWORST, VC, VHE, VR, convex, find_halfedge,
    flip, kill_tri, link, make_tri, quad, removable_star, set_error, star, twin,
)

INF = np.inf
# how a hole is filled
MIN_ERROR = 0  # smallest maximum error (what a removal costs)
DELAUNAY = 1  # largest smallest angle, then constrained Delaunay flips (the paper's removal)
REGULAR = 2  # largest smallest angle among triangles within the bound (the clean-up)


@njit
def new_scratch():
    """Work arrays of one hole filler, for holes of up to MAXPOLY sides:
    (ring, tris, cost, choice, terr_t, worst_t, out, dmap, work, pairs, pts, zr, side, known);
    pts, zr and side hold the ring's geometry (:func:`ring_geometry`, :func:`ring_sides`),
    known the scans a fill may take as done (:func:`new_known`)."""
    return (np.empty(MAXPOLY, np.int64), np.empty(MAXPOLY, np.int64),
            np.empty((MAXPOLY, MAXPOLY), np.float64), np.empty((MAXPOLY, MAXPOLY), np.int64),
            np.empty((MAXPOLY, MAXPOLY), np.float64), np.empty((MAXPOLY, MAXPOLY), np.int64),
            np.empty((MAXPOLY, 3), np.int64), np.empty((MAXPOLY, MAXPOLY), np.int64),
            np.empty((4, MAXPOLY), np.int64), np.empty((2, 2 * MAXPOLY), np.int64),
            np.empty((2, MAXPOLY), np.int64), np.empty(MAXPOLY, np.float64),
            np.empty((MAXPOLY, MAXPOLY), np.int64), new_known())


NHINT = 4  # samples that put a triangle out, tried first in the fill's later triangles
# scans one smallest-error fill can make: one per triangle of ring vertices,
# C(k, 3) <= C(MAXPOLY - 1, 3)
MAXSCANS = (MAXPOLY - 1) * (MAXPOLY - 2) * (MAXPOLY - 3) // 6


@njit
def new_known():
    """What a REGULAR fill may take from the smallest-error fill (the costing) of
    the same star instead of scanning: (err, worst) by triangle of ring positions
    (i, l, j), at (i * k + l) * k + j, err -1 where unknown; and the costing's
    record of its scans (index, err, worst; n[0] of them), those whose result a
    scan within the limit would return too (see :func:`triangulate_hole`); and
    the fill's hints (flat index, row, column of up to NHINT samples)."""
    n3 = MAXPOLY * MAXPOLY * MAXPOLY
    return (np.full(n3, -1.0), np.empty(n3, np.int64), np.empty(MAXSCANS, np.int32),
            np.empty(MAXSCANS, np.float64), np.empty(MAXSCANS, np.int64), np.zeros(1, np.int64),
            np.empty((3, NHINT), np.int64))


@helper
def ring_geometry(z, ncols, VI, ring, k, pts, zr):
    """The ring's samples (rows pts[0], columns pts[1]) and heights, read once for the
    many triangles of ring vertices a fill looks at."""
    for q in range(k):
        v = ring[q]
        r = VI[v, VR]
        c = VI[v, VC]
        pts[0, q] = r
        pts[1, q] = c
        zr[q] = z[r * ncols + c]


@helper
def ring_sides(pts, k, pr, pc, side):
    """side[x, y] (x < y) = orient(ring[x], ring[y], (pr, pc)): the edge functions of
    every triangle of ring vertices at the removed vertex's sample from k²/2 tests
    (orient is exactly antisymmetric: ring[y], ring[x] gives -side[x, y])."""
    for x in range(k):
        rx = pts[0, x]
        cx = pts[1, x]
        for y in range(x + 1, k):
            side[x, y] = orient(rx, cx, pts[0, y], pts[1, y], pr, pc)


@helper
def _tri_ok(pts, ring, k, i, j, l):
    """Triangle (ring[i], ring[j], ring[l]) strictly CCW and free of other ring vertices."""
    a = ring[i]
    b = ring[j]
    c = ring[l]
    ra, ca, rb, cb, rc, cc = pts[0, i], pts[1, i], pts[0, j], pts[1, j], pts[0, l], pts[1, l]
    if orient(ra, ca, rb, cb, rc, cc) <= 0:
        return False
    for q in range(k):
        if q == i or q == j or q == l:
            continue
        w = ring[q]
        if w == a or w == b or w == c:
            continue
        rw = pts[0, q]
        cw = pts[1, q]
        if (orient(ra, ca, rb, cb, rw, cw) >= 0 and orient(rb, cb, rc, cc, rw, cw) >= 0
                and orient(rc, cc, ra, ca, rw, cw) >= 0):
            return False
    return True


@helper(inline="always")
def _ascending(x, y, w):
    """Three numbers in ascending order."""
    if x > y:
        x, y = y, x
    if y > w:
        y, w = w, y
        if x > y:
            x, y = y, x
    return x, y, w


@helper
def probe_at(zr, side, i, l, j, pz):
    """The plane error at the removed vertex's sample (height pz) in triangle
    (ring[i], ring[l], ring[j]), i < l < j, from :func:`ring_sides`; -1 when the
    sample is outside it or the triangle is not CCW."""
    wa = side[l, j]
    wb = -side[i, j]
    wc = side[i, l]
    if wa < 0 or wb < 0 or wc < 0 or wa + wb + wc <= 0:
        return -1.0
    return abs((wa * zr[i] + wb * zr[l] + wc * zr[j]) / (wa + wb + wc) - pz)


@helper
def triangulate_hole(z, zs, ncols, delta, VI, ring, k, mode, sx, sy, cost, choice, terr_t,
                     worst_t, limit, hbound, known, pr, pc, pz, pts, zr, side, ready):
    """Best triangulation of the polygon ring[0..k-1] (CCW) by dynamic programming.

    ``mode`` is MIN_ERROR, DELAUNAY or REGULAR (see the constants). In MIN_ERROR
    and REGULAR a triangle above ``limit`` is never used (its scan stops early);
    the errors of the chosen triangles are left in ``terr_t``/``worst_t`` at
    [i, j] for the triangle on ring edge i-j (not in DELAUNAY). A sample
    (pr, pc) of height pz (the removed vertex's; pr < 0 for none) is tried
    first in every candidate triangle: its error there bounds the triangle's
    from below. Returns the optimal max cost (inf if no valid
    triangulation). ``ready``: pts, zr (and side, with a sample) hold the ring's
    geometry already (:func:`ring_geometry`, :func:`ring_sides`). ``known``
    (:func:`new_known`): the triangles in its table count as valid and scanned (what
    a scan to ``limit`` returns); a MIN_ERROR fill appends the scans
    whose result a scan to ``limit`` would return too to its record.
    """
    for i in range(k):
        for j in range(k):
            cost[i, j] = INF
            choice[i, j] = -1
    for i in range(k - 1):
        cost[i, i + 1] = -INF
    probe = pr >= 0 and pz == pz and mode != DELAUNAY
    if not ready:
        ring_geometry(z, ncols, VI, ring, k, pts, zr)
        if probe:
            ring_sides(pts, k, pr, pc, side)
    plimit = limit + delta
    kerr, kw, rx, rerr, rw, rn, hints = known
    nrec = rn[0]
    nhint = 0
    hnext = 0
    for gap in range(2, k):
        for i in range(0, k - gap):
            j = i + gap
            best = INF
            bl = -1
            be = 0.0
            bw = -1
            for l in range(i + 1, j):
                sub = max(cost[i, l], cost[l, j])
                if sub >= best:
                    continue
                # cheap tests first, the triangle's validity (O(k)) and its scan last
                ra = pts[0, i]
                ca = pts[1, i]
                rb = pts[0, l]
                cb = pts[1, l]
                rc = pts[0, j]
                cc = pts[1, j]
                tc = 0.0
                if mode != MIN_ERROR:
                    # the angle: a triangle that cannot beat the best fill so far
                    # is not looked at further
                    tc = max_cos(ra, ca, rb, cb, rc, cc, sx, sy)
                    if max(sub, tc) >= best:
                        continue
                if probe:
                    # the removed vertex's own sample: a triangle it rules out is
                    # not scanned, nor one it shows cannot beat the best so far
                    pe = probe_at(zr, side, i, l, j, pz)
                    if pe > plimit:
                        continue
                    if mode == MIN_ERROR and max(sub, pe - 2.0 * delta) >= best:
                        continue
                ev = 0.0
                w = -1
                x = (i * k + l) * k + j
                if kerr[x] >= 0.0:
                    # looked at already: valid, and scanned as a scan to the limit would
                    ev = kerr[x]
                    w = kw[x]
                else:
                    if not _tri_ok(pts, ring, k, i, l, j):
                        continue
                    if mode != DELAUNAY:
                        # the scan may stop once the triangle is surely out: above the
                        # limit, or (smallest error) above the best fill so far
                        stop = limit
                        if mode == MIN_ERROR and best < stop:
                            stop = best
                        # or not start: a sample that put an earlier triangle out may
                        # lie in this one too. The evaluator's error there, delta above
                        # stop, puts the scan's above stop too, and any error above
                        # stop leaves the fill as it is
                        ev = -1.0
                        for q in range(nhint):
                            hr = hints[1, q]
                            hcol = hints[2, q]
                            if (orient(ra, ca, rb, cb, hr, hcol) >= 0
                                    and orient(rb, cb, rc, cc, hr, hcol) >= 0
                                    and orient(rc, cc, ra, ca, hr, hcol) >= 0):
                                e = exact_error_at(z, zs, ncols, ra, ca, rb, cb, rc, cc, hr,
                                                   hcol)
                                if e > stop + delta:
                                    ev = e
                                    w = hints[0, q]
                                    break
                        if ev < 0.0:
                            ev, w = scan_until(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc,
                                               hbound, stop)
                            if ev > stop and w >= 0:
                                hints[0, hnext] = w
                                hints[1, hnext] = w // ncols
                                hints[2, hnext] = w - hints[1, hnext] * ncols
                                hnext = (hnext + 1) % NHINT
                                nhint = min(nhint + 1, NHINT)
                        if mode == MIN_ERROR and (ev <= stop or stop >= limit):
                            # what a scan stopping at the limit returns too: complete
                            # (it did not stop), or stopped at the limit itself
                            rx[nrec] = x
                            rerr[nrec] = ev
                            rw[nrec] = w
                            nrec += 1
                if ev > limit:
                    continue
                if mode == MIN_ERROR:
                    tc = ev
                m = max(sub, tc)
                if m < best:
                    best = m
                    bl = l
                    be = ev
                    bw = w
            cost[i, j] = best
            choice[i, j] = bl
            terr_t[i, j] = be
            worst_t[i, j] = bw
    if mode == MIN_ERROR:
        rn[0] = nrec
    return cost[0, k - 1]


@helper
def _emit(choice, k, out, work):
    """The triangles (i, l, j) of the DP's choice, as ring indices; returns their number."""
    stack_i = work[0]
    stack_j = work[1]
    n = 0
    sp = 1
    stack_i[0] = 0
    stack_j[0] = k - 1
    while sp > 0:
        sp -= 1
        a = stack_i[sp]
        b = stack_j[sp]
        if b - a < 2:
            continue
        l = choice[a, b]
        out[n, 0] = a
        out[n, 1] = l
        out[n, 2] = b
        n += 1
        stack_i[sp] = a
        stack_j[sp] = l
        sp += 1
        stack_i[sp] = l
        stack_j[sp] = b
        sp += 1
    return n


@helper
def remove_vertex(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, v, bound, mode, sx, sy,
                  hbound, scratch, k, closed):
    """Remove v and re-triangulate its hole; returns True when done.

    Interior vertices always qualify; a boundary vertex only where the boundary
    runs straight through it, so the domain never changes. With bound >= 0 the
    new triangles must all be within bound. ``k``, ``closed``: v's star as
    :func:`~heightmesh.halfedge.star` left it in the scratch ring and triangles,
    or k < 0 to walk it here.
    """
    ring, tris, cost, choice, terr_t, worst_t, out, dmap, work, pairs, pts, zr, side, known = (
        scratch)
    if k < 0:
        k, closed = star(TI, VI, v, ring, tris)
    if k < 3:
        return False
    ntri_old = k if closed else k - 1
    if not removable_star(VI, v, ring, k, closed):
        return False
    limit = bound if (mode != DELAUNAY and bound >= 0.0) else INF
    known[5][0] = 0
    pr = VI[v, VR]
    pc = VI[v, VC]
    best = triangulate_hole(z, zs, ncols, delta, VI, ring, k, mode, sx, sy, cost, choice,
                            terr_t, worst_t, limit, hbound, known, pr, pc, zs[pr * ncols + pc],
                            pts, zr, side, False)
    if best == INF:
        return False
    if mode == MIN_ERROR and bound >= 0.0 and best > bound:
        return False
    n = _emit(choice, k, out, work)
    if mode == DELAUNAY and bound >= 0.0:
        for q in range(n):
            a = ring[out[q, 0]]
            b = ring[out[q, 1]]
            c = ring[out[q, 2]]
            ev, w = scan(z, zs, ncols, delta, VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC],
                         VI[c, VR], VI[c, VC], hbound, bound)
            if ev > bound:
                return False
            terr_t[out[q, 0], out[q, 2]] = ev
            worst_t[out[q, 0], out[q, 2]] = w
    # outer twins of the ring edges ring[i] -> ring[i+1]
    outer = work[2]
    for q in range(ntri_old):
        t = tris[q]
        for kk in range(3):
            e = 4 * t + kk
            if TI[t, kk] != v and TI[t, (kk + 1) % 3] != v:
                outer[q] = twin(TI, e)
    for q in range(ntri_old):
        kill_tri(TI, VI, free, cnt, tris[q])
    vid[VI[v, VR] * ncols + VI[v, VC]] = -1
    VI[v, VHE] = -1
    cnt[NVLIVE] -= 1
    for i in range(k):
        for j in range(k):
            dmap[i, j] = -1
    newt = tris  # the killed slots are free again; the new triangles' ids go here
    for q in range(n):
        i = out[q, 0]
        l = out[q, 1]
        j = out[q, 2]
        t = make_tri(TI, VI, free, cnt, ring[i], ring[l], ring[j])
        newt[q] = t
        terr[t] = terr_t[i, j]
        TI[t, TWORST] = worst_t[i, j]
        for kk in range(3):
            if kk == 0:
                p0, p1 = i, l
            elif kk == 1:
                p0, p1 = l, j
            else:
                p0, p1 = j, i
            e = 4 * t + kk
            if p1 == p0 + 1:
                link(TI, e, outer[p0])
            elif p0 == k - 1 and p1 == 0:
                if closed:
                    link(TI, e, outer[k - 1])
                else:
                    TI[t, 3 + kk] = -1
            else:
                dmap[p0, p1] = e
                f = dmap[p1, p0]
                if f >= 0:
                    link(TI, e, f)
    if mode == DELAUNAY:
        if bound < 0.0:
            _delaunay_hole(TI, VI, free, cnt, ring, k, dmap, pairs)
            for q in range(n):
                set_error(z, zs, ncols, delta, TI, terr, VI, newt[q], hbound)
    return True


@helper
def _delaunay_hole(TI, VI, free, cnt, ring, k, dmap, pairs):
    """Lawson flips on the hole's own diagonals until each is locally Delaunay.

    Flips stay inside the hole (its boundary edges are constraints), so the
    result is the constrained Delaunay triangulation of the hole. Diagonals are
    kept as vertex pairs because a flip renumbers half-edges; a flip reuses the
    two slots it frees, so the hole keeps its triangle ids.
    """
    da = pairs[0]
    db = pairs[1]
    nd = 0
    for i in range(k):
        for j in range(i + 1, k):
            if dmap[i, j] >= 0:
                da[nd] = ring[i]
                db[nd] = ring[j]
                nd += 1
    for _ in range(4 * k):
        changed = False
        for q in range(nd):
            e = find_halfedge(TI, VI, da[q], db[q])
            if e < 0:
                continue
            f = twin(TI, e)
            if f < 0:
                continue
            a, b, c, d = quad(TI, e)
            if incircle(VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], VI[c, VR], VI[c, VC],
                        VI[d, VR], VI[d, VC]) > 1e-9 and convex(TI, VI, e):
                flip(TI, VI, free, cnt, e)
                da[q] = c
                db[q] = d
                changed = True
        if not changed:
            break


@helper
def _normal(z, ncols, TI, VI, t, sx, sy):
    a = TI[t, 0]
    b = TI[t, 1]
    c = TI[t, 2]
    ax = VI[a, VC] * sx
    ay = -VI[a, VR] * sy
    az = z[VI[a, VR] * ncols + VI[a, VC]]
    ux = VI[b, VC] * sx - ax
    uy = -VI[b, VR] * sy - ay
    uz = z[VI[b, VR] * ncols + VI[b, VC]] - az
    wx = VI[c, VC] * sx - ax
    wy = -VI[c, VR] * sy - ay
    wz = z[VI[c, VR] * ncols + VI[c, VC]] - az
    nx = uy * wz - uz * wy
    ny = uz * wx - ux * wz
    nz = ux * wy - uy * wx
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    if ln == 0.0:
        return 0.0, 0.0, 1.0
    return nx / ln, ny / ln, nz / ln


@helper
def _centre_spread(a00, a01, a02, a11, a12, a22):
    """sym3_eigvals' mean eigenvalue q and spread p (the eigenvalues are
    q + 2p cos(.)); p = -1 for a diagonal matrix."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-300:
        return q, -1.0
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    return q, np.sqrt(p2 / 6.0)


@helper
def sym3_eigvals(a00, a01, a02, a11, a12, a22):
    """Eigenvalues (ascending) of a symmetric 3x3 matrix, closed form."""
    q, p = _centre_spread(a00, a01, a02, a11, a12, a22)
    if p < 0.0:
        return _ascending(a00, a11, a22)
    b00 = (a00 - q) / p
    b11 = (a11 - q) / p
    b22 = (a22 - q) / p
    b01 = a01 / p
    b02 = a02 / p
    b12 = a12 / p
    detb = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    r = min(1.0, max(-1.0, detb / 2.0))
    phi = np.arccos(r) / 3.0
    e1 = q + 2.0 * p * np.cos(phi)
    e3 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    e2 = 3.0 * q - e1 - e3
    return e3, e2, e1


@helper
def _star_moments(z, ncols, TI, VI, tris, nt, sx, sy, nrm, has_nrm):
    """R(v)'s entries (00, 01, 02, 11, 12, 22) over the star's nt triangles. Each
    triangle's normal is computed once, into ``nrm`` (``has_nrm`` says which are
    there): a triangle is in the stars of its three vertices."""
    r00 = r01 = r02 = r11 = r12 = r22 = 0.0
    for q in range(nt):
        t = tris[q]
        if not has_nrm[t]:
            nrm[t, 0], nrm[t, 1], nrm[t, 2] = _normal(z, ncols, TI, VI, t, sx, sy)
            has_nrm[t] = 1
        nx = nrm[t, 0]
        ny = nrm[t, 1]
        nz = nrm[t, 2]
        r00 += nx * nx
        r01 += nx * ny
        r02 += nx * nz
        r11 += ny * ny
        r12 += ny * nz
        r22 += nz * nz
    return r00 / nt, r01 / nt, r02 / nt, r11 / nt, r12 / nt, r22 / nt


@helper
def _flat_star(z, ncols, TI, VI, tris, nt, sx, sy, nrm, has_nrm, delta_lambda):
    """Both smaller eigenvalues of R(v) below delta_lambda, as :func:`normal_eigvals`
    gives them. Most stars are told apart without the eigenvalues: sym3_eigvals'
    largest is at most q + 2p (to rounding), the other two sum to 3q less it, so
    with q - p >= delta_lambda (+ a margin far above the rounding of numbers
    below 1) they cannot both be below delta_lambda."""
    a00, a01, a02, a11, a12, a22 = _star_moments(z, ncols, TI, VI, tris, nt, sx, sy, nrm,
                                                 has_nrm)
    q, p = _centre_spread(a00, a01, a02, a11, a12, a22)
    if p >= 0.0 and q - p >= delta_lambda + 1e-12:
        return False
    l0, l1, l2 = sym3_eigvals(a00, a01, a02, a11, a12, a22)
    return l0 < delta_lambda and l1 < delta_lambda


@njit
def normal_eigvals(z, ncols, TI, VI, v, sx, sy, ring, tris):
    """The two smaller eigenvalues of R(v) = (1/k) sum n n^T over v's triangles."""
    k, closed = star(TI, VI, v, ring, tris)
    if k < 3:
        return INF, INF
    nrm = np.empty((TI.shape[0], 3))
    has_nrm = np.zeros(TI.shape[0], np.uint8)
    a = _star_moments(z, ncols, TI, VI, tris, k if closed else k - 1, sx, sy, nrm, has_nrm)
    e0, e1, e2 = sym3_eigvals(a[0], a[1], a[2], a[3], a[4], a[5])
    return e0, e1


@kernel
def _removal_pass(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, delta_lambda, bound, sx, sy,
                  fixed, hbound, since):
    """Remove every vertex whose two smaller normal eigenvalues are below delta_lambda.

    A vertex none of whose triangles was made at epoch ``since`` or later kept
    its star since the last pass, which did not remove it: it is not looked at.
    """
    scratch = new_scratch()
    ring = scratch[0]
    tris = scratch[1]
    removed = 0
    nv = cnt[NV]
    new = np.zeros(nv, np.uint8)
    _touched(TI, cnt[NT], since, new)
    nrm = np.empty((TI.shape[0], 3))  # the triangles' normals, once known
    has_nrm = np.zeros(TI.shape[0], np.uint8)
    for v in range(nv):
        if not new[v] or VI[v, VHE] < 0 or fixed[v]:
            continue
        k, closed = star(TI, VI, v, ring, tris)
        if k < 3:
            continue
        nt = k if closed else k - 1
        if not _flat_star(z, ncols, TI, VI, tris, nt, sx, sy, nrm, has_nrm, delta_lambda):
            continue
        for q in range(nt):  # a removal makes its triangles in these slots
            has_nrm[tris[q]] = 0
        if remove_vertex(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, v, bound,
                         DELAUNAY, sx, sy, hbound, scratch, k, closed):
            removed += 1
            for q in range(k):  # the hole's new triangles
                new[ring[q]] = 1
    return removed


@helper
def _touched(TI, nt, since, new):
    """new[v] = 1 where a live triangle made at epoch ``since`` or later has v: one
    pass over the triangles instead of a walk round every vertex's star (a star
    walk finds all of a vertex's triangles, or gives k < 3)."""
    for t in range(nt):
        if TI[t, TA] >= 0 and TI[t, TSTAMP] >= since:
            new[TI[t, TA]] = 1
            new[TI[t, TB]] = 1
            new[TI[t, TC]] = 1


def remove_flat_vertices(hm, delta_lambda: float, bound: float = -1.0) -> int:
    """The paper's removal pass over ``hm``; fixed vertices stay. Vertices whose
    star is the same as at the last pass are not looked at again."""
    since = hm.removal_epoch
    hm.removal_epoch = hm.new_epoch()
    return int(_removal_pass(*hm.mesh_args(), float(delta_lambda), float(bound), hm.sx, hm.sy,
                             hm.fixed, hm.bound, since))


@kernel
def _remove_listed(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, ids, sx, sy, hbound):
    scratch = new_scratch()
    ok = np.zeros(ids.shape[0], np.uint8)
    for i in range(ids.shape[0]):
        v = ids[i]
        if v >= 0 and VI[v, VHE] >= 0:
            ok[i] = remove_vertex(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, v, -1.0,
                                  DELAUNAY, sx, sy, hbound, scratch, -1, False)
    return ok


def remove_listed(hm, ids) -> np.ndarray:
    """:meth:`HalfEdgeMesh.remove_vertices <heightmesh.halfedge.HalfEdgeMesh.remove_vertices>`."""
    ids = np.ascontiguousarray(ids, dtype=np.int64).ravel()
    return _remove_listed(*hm.mesh_args(), ids, hm.sx, hm.sy, hm.bound).astype(bool)
