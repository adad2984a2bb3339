"""The bound-keeping clean-up after the completion (ours, not the paper's).

Vertices whose hole can be re-filled within the bound are removed, cheapest
first; swaps that lower the error and swaps by ξ that keep the bound follow.
No step may break the bound. :func:`reduce_to` is the same removal without a
bound, for ``--max-triangles`` (docs/method.md, "Clean-up").
"""
from __future__ import annotations

import numpy as np
from .jit import helper, kernel

from .geometry import orient
from .halfedge import NLIVE, NT, NV, TA, TSTAMP, VC, VHE, VR, removable_star, star
from .removal import MIN_ERROR, REGULAR, new_cache, new_scratch, remove_vertex, triangulate_hole
from .swap import lower_error_swaps, swap

INF = np.inf
CACHE_BITS = 16


@helper(inline="always")
def _vless(key, a, b):
    return key[a] < key[b] or (key[a] == key[b] and a < b)


@helper
def _vpush(key, heap, pos, hc, v):
    i = hc[0]
    hc[0] = i + 1
    while i > 0:
        p = (i - 1) >> 1
        y = heap[p]
        if not _vless(key, v, y):
            break
        heap[i] = y
        pos[y] = i
        i = p
    heap[i] = v
    pos[v] = i


@helper
def _vpop(key, heap, pos, hc):
    top = heap[0]
    pos[top] = -1
    n = hc[0] - 1
    hc[0] = n
    if n == 0:
        return top
    x = heap[n]
    i = 0
    while True:
        l = 2 * i + 1
        if l >= n:
            break
        m = l
        if l + 1 < n and _vless(key, heap[l + 1], heap[l]):
            m = l + 1
        y = heap[m]
        if not _vless(key, y, x):
            break
        heap[i] = y
        pos[y] = i
        i = m
    heap[i] = x
    pos[x] = i
    return top


@helper
def _probe_passes(z, ncols, VI, ring, k, v, zv, limit):
    """Whether some triangle of ring vertices covers v's sample within ``limit``:
    every fill of the hole has a triangle over v, so without one v cannot go."""
    pr = VI[v, VR]
    pc = VI[v, VC]
    for i in range(k):
        a = ring[i]
        ra = VI[a, VR]
        ca = VI[a, VC]
        za = z[ra * ncols + ca]
        for l in range(i + 1, k):
            b = ring[l]
            rb = VI[b, VR]
            cb = VI[b, VC]
            wc = orient(ra, ca, rb, cb, pr, pc)
            if wc < 0:
                continue
            zb = z[rb * ncols + cb]
            for j in range(l + 1, k):
                c = ring[j]
                rc = VI[c, VR]
                cc = VI[c, VC]
                wa = orient(rb, cb, rc, cc, pr, pc)
                if wa < 0:
                    continue
                wb = orient(rc, cc, ra, ca, pr, pc)
                if wb < 0:
                    continue
                area = wa + wb + wc
                if area <= 0:
                    continue
                zi = (wa * za + wb * zb + wc * z[rc * ncols + cc]) / area
                if abs(zi - zv) <= limit:
                    return True
    return False


@helper
def _removal_cost(z, zs, ncols, delta, TI, VI, v, scratch, limit, hbound, cache):
    """The smallest maximum error v's hole can be filled with (inf if above ``limit``)."""
    ring, tris, cost, choice, terr_t, worst_t, out, dmap, work, pairs = scratch
    k, closed = star(TI, VI, v, ring, tris)
    if k < 3:
        return INF
    # cheap test first: whatever triangle covers v after the removal, its
    # height there lies between the ring's lowest and highest vertex
    zv = zs[VI[v, VR] * ncols + VI[v, VC]]
    if zv == zv:
        zlo = INF
        zhi = -INF
        for q in range(k):
            zq = z[VI[ring[q], VR] * ncols + VI[ring[q], VC]]
            zlo = min(zlo, zq)
            zhi = max(zhi, zq)
        if zv - zhi > limit or zlo - zv > limit:
            return INF
    if not removable_star(VI, v, ring, k, closed):
        return INF
    if zv == zv and not _probe_passes(z, ncols, VI, ring, k, v, zv, limit + delta):
        return INF
    pr = VI[v, VR]
    pc = VI[v, VC]
    return triangulate_hole(z, zs, ncols, delta, VI, ring, k, MIN_ERROR, 1.0, 1.0, cost, choice,
                            terr_t, worst_t, limit, hbound, cache, pr, pc, zv)


@kernel
def _decimate(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, bound, fixed, since, sx, sy,
              max_live, hole_mode, hbound, cache_bits):
    """Greedy bound-keeping vertex removal: the vertex whose hole can be filled
    with the smallest maximum error goes first; its neighbours are costed again
    when their turn comes. The hole gets ``hole_mode``'s fill (docs/method.md).

    Only vertices of triangles made at epoch ``since`` or later are candidates
    at the start (0: all): elsewhere nothing changed since the last pass.
    ``max_live`` > 0 stops once at most that many triangles are left.
    """
    nv = cnt[NV]
    scratch = new_scratch()
    cache = new_cache(cache_bits)
    ring = scratch[0]
    tris = scratch[1]
    key = np.full(nv, INF)
    heap = np.zeros(nv, np.int32)
    pos = np.full(nv, -1, np.int32)
    hc = np.zeros(1, np.int64)
    touched = np.zeros(nv, np.uint8)
    for t in range(cnt[NT]):
        if TI[t, TA] >= 0 and TI[t, TSTAMP] >= since:
            touched[TI[t, 0]] = 1
            touched[TI[t, 1]] = 1
            touched[TI[t, 2]] = 1
    for v in range(nv):
        if VI[v, VHE] < 0 or fixed[v] or touched[v] == 0:
            continue
        c = _removal_cost(z, zs, ncols, delta, TI, VI, v, scratch, bound, hbound, cache)
        if c <= bound and c < INF:
            key[v] = c
            _vpush(key, heap, pos, hc, v)
    removed = 0
    nbr = np.empty(ring.shape[0], np.int64)
    dirty = np.zeros(nv, np.uint8)
    while hc[0] > 0:
        if max_live > 0 and cnt[NLIVE] <= max_live:
            break
        v = _vpop(key, heap, pos, hc)
        if dirty[v]:
            # its star changed since it was costed: cost it again, queue it again
            dirty[v] = 0
            c = _removal_cost(z, zs, ncols, delta, TI, VI, v, scratch, bound, hbound, cache)
            if c <= bound and c < INF:
                key[v] = c
                _vpush(key, heap, pos, hc, v)
            continue
        k, closed = star(TI, VI, v, ring, tris)
        if k < 3:
            continue
        for q in range(k):
            nbr[q] = ring[q]
        if remove_vertex(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, v, bound, hole_mode,
                         sx, sy, hbound, scratch, cache):
            removed += 1
            for q in range(k):
                w = nbr[q]
                if fixed[w] or VI[w, VHE] < 0:
                    continue
                if pos[w] >= 0:
                    dirty[w] = 1
                else:
                    # not queued (it was too costly): its new star may allow it
                    c = _removal_cost(z, zs, ncols, delta, TI, VI, w, scratch, bound, hbound, cache)
                    if c <= bound and c < INF:
                        key[w] = c
                        _vpush(key, heap, pos, hc, w)
    return removed


def decimate(hm, bound: float, since: int = 0, max_live: int = 0, hole_mode: int = REGULAR) -> int:
    return int(_decimate(*hm.mesh_args(), float(bound), hm.fixed, int(since), hm.sx, hm.sy,
                         int(max_live), int(hole_mode), hm.bound, CACHE_BITS))


def clean_up(hm, bound: float, alpha: float, rounds: int = 2) -> None:
    """Take out of ``hm`` what the bound does not need; never breaks the bound."""
    since = 0
    for first in [True] + [False] * rounds:
        changed = hm.new_epoch()  # what this decimation makes
        decimate(hm, bound, since)
        since = hm.new_epoch()  # what the flips make is looked at next
        # flips only where the last pass changed the mesh (elsewhere they
        # were tried already, or this is the first pass: try everywhere)
        if lower_error_swaps(hm, 2, 0 if first else changed) == 0:
            break
    decimate(hm, bound, since)
    since = hm.new_epoch()
    swap(hm, alpha, bound=float(bound), rounds=1, everywhere=True)
    decimate(hm, bound, since)


def reduce_to(hm, max_triangles: int) -> int:
    """Remove vertices, the one whose removal raises the error least first, until
    at most ``max_triangles`` are left (or nothing more can go without changing
    the domain); returns the triangles left."""
    decimate(hm, np.inf, 0, int(max_triangles), MIN_ERROR)
    return hm.triangles
