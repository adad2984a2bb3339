"""The bound-keeping clean-up after the completion (ours, not the paper's).

Vertices whose hole can be re-filled within the bound are removed, cheapest
first; swaps that lower the error and swaps by ξ that keep the bound follow.
No step may break the bound. :func:`reduce_to` is the same removal without a
bound, for ``--max-triangles`` (docs/method.md, "Clean-up").
"""
from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.extending import intrinsic
from .jit import helper, kernel
from .threads import thread_pool

from .geometry import orient
from .halfedge import (
    MAXPOLY, NFREE, NLIVE, NT, NV, NVLIVE, VC, VHE, VR, heap_insert, heap_pop, org,
    prv, removable_star, star, twin,
)
from .removal import (
    MIN_ERROR, REGULAR, _touched, new_scratch, remove_vertex, ring_geometry, ring_sides,
    triangulate_hole,
)
from .swap import lower_error_swaps, swap

INF = np.inf
TILED = True


@helper(inline="always")
def _queue(hkey, htie, heap, pos, hc, v, c):
    """Queue vertex v at cost c: halfedge's max-heap keyed by -c with v as the tie,
    so the cheapest removal comes first and equal costs go lowest vertex first."""
    heap_insert(hkey, htie, heap, pos, hc[0], v, -c, v)
    hc[0] += 1


@helper(inline="always")
def _unqueue(hkey, htie, heap, pos, hc):
    """The queued vertex of smallest cost, taken off the queue."""
    v = heap_pop(hkey, htie, heap, pos, hc[0])
    hc[0] -= 1
    return v


@helper
def _probe_passes(zr, side, k, zv, limit):
    """Whether some triangle of ring vertices covers v's sample within ``limit``:
    every fill of the hole has a triangle over v, so without one v cannot go
    (the ring's geometry from :func:`~heightmesh.removal.ring_sides`)."""
    for i in range(k):
        za = zr[i]
        for l in range(i + 1, k):
            wc = side[i, l]
            if wc < 0:
                continue
            zb = zr[l]
            for j in range(l + 1, k):
                wa = side[l, j]
                if wa < 0:
                    continue
                wb = -side[i, j]
                if wb < 0:
                    continue
                area = wa + wb + wc
                if area <= 0:
                    continue
                zi = (wa * za + wb * zb + wc * zr[j]) / area
                if abs(zi - zv) <= limit:
                    return True
    return False


@helper
def _probe_error(z, zs, ncols, TI, VI, v, ring, tris, limit):
    """The smallest error at v's own sample over the triangles of ring vertices
    that cover it (every fill of v's hole has one over it): a lower bound of
    v's removal cost from its star alone, inf when v cannot go or the bound
    is above ``limit``."""
    k, closed = star(TI, VI, v, ring, tris)
    if k < 3 or not removable_star(VI, v, ring, k, closed):
        return INF
    pr = VI[v, VR]
    pc = VI[v, VC]
    zv = zs[pr * ncols + pc]
    if zv != zv:
        return 0.0
    best = INF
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
                if area > 0:
                    best = min(best, abs((wa * za + wb * zb + wc * z[rc * ncols + cc]) / area - zv))
    return best if best <= limit else INF


@helper
def _removal_cost(z, zs, ncols, delta, TI, VI, v, scratch, limit, hbound):
    """The smallest maximum error v's hole can be filled with (inf if above ``limit``);
    when it is filled, its scans are left in the scratch's known record."""
    ring, tris, cost, choice, terr_t, worst_t, out, dmap, work, pairs, pts, zr, side, known = (
        scratch)
    k, closed = star(TI, VI, v, ring, tris)
    if k < 3:
        return INF
    ring_geometry(z, ncols, VI, ring, k, pts, zr)
    pr = VI[v, VR]
    pc = VI[v, VC]
    # cheap test first: whatever triangle covers v after the removal, its
    # height there lies between the ring's lowest and highest vertex
    zv = zs[pr * ncols + pc]
    if zv == zv:
        zlo = INF
        zhi = -INF
        for q in range(k):
            zlo = min(zlo, zr[q])
            zhi = max(zhi, zr[q])
        if zv - zhi > limit or zlo - zv > limit:
            return INF
    if not removable_star(VI, v, ring, k, closed):
        return INF
    if zv == zv:
        ring_sides(pts, k, pr, pc, side)
        if not _probe_passes(zr, side, k, zv, limit + delta):
            return INF
    known[5][0] = 0
    return triangulate_hole(z, zs, ncols, delta, VI, ring, k, MIN_ERROR, 1.0, 1.0, cost, choice,
                            terr_t, worst_t, limit, hbound, known, pr, pc, zv, pts, zr, side,
                            True)


DEFERRED = 1  # a vertex's status: popped in a tile whose bounds its removal would cross


@helper
def _inside(VI, u, box):
    r = VI[u, VR]
    c = VI[u, VC]
    return box[0] <= r and r < box[1] and box[2] <= c and c < box[3]


@helper
def _local(TI, VI, v, ring, tris, k, closed, box):
    """Whether removing v reads and writes only inside ``box``: its ring and the
    far vertex of every triangle across its ring lie in it."""
    for q in range(k):
        if not _inside(VI, ring[q], box):
            return False
    nt = k if closed else k - 1
    for q in range(nt):
        t = tris[q]
        for kk in range(3):
            if TI[t, kk] != v and TI[t, (kk + 1) % 3] != v:
                f = twin(TI, 4 * t + kk)
                if f >= 0 and not _inside(VI, org(TI, prv(f)), box):
                    return False
    return True


MEMO_N = 12  # low bits of a memo: how many scans it holds (at most MAXSCANS < 2^12)


@njit
def _memo_pool(off, ncands):
    """The memos of one :func:`_greedy` call: ``off`` (by vertex: where its scans lie
    in the ring buffer and how many, -1 for none) and a buffer of about 32 scans
    per candidate (a power of two, at most 2^18)."""
    cap = 4096
    while cap < 32 * ncands and cap < (1 << 18):
        cap *= 2
    return (off, np.empty(cap, np.int32), np.empty(cap, np.float64), np.empty(cap, np.int64),
            np.zeros(1, np.int64))


@helper
def _remember(memos, v, known):
    """Keep the scans of v's costing (the scratch's known record) for its removal:
    in a ring buffer, so the oldest go first (their vertex is then scanned again)."""
    off, px, perr, pw, head = memos
    rx, rerr, rw, rn = known[2], known[3], known[4], known[5]
    n = rn[0]
    mask = px.shape[0] - 1
    h = head[0]
    for q in range(n):
        s = (h + q) & mask
        px[s] = rx[q]
        perr[s] = rerr[q]
        pw[s] = rw[q]
    off[v] = (h << MEMO_N) | n
    head[0] = h + n


@helper
def _recall(memos, v, known, load):
    """Put the scans kept for v in the known table (``load``), or take them out of
    it again; nothing when they were not kept or were overwritten since."""
    off, px, perr, pw, head = memos
    kerr, kw = known[0], known[1]
    m = off[v]
    if m < 0:
        return
    h = m >> MEMO_N
    n = m & ((1 << MEMO_N) - 1)
    mask = px.shape[0] - 1
    if h + px.shape[0] < head[0]:
        return
    for q in range(n):
        s = (h + q) & mask
        if load:
            kerr[px[s]] = perr[s]
            kw[px[s]] = pw[s]
        else:
            kerr[px[s]] = -1.0


@helper
def _greedy(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, bound, fixed, sx, sy, max_live,
            hole_mode, hbound, cands, hkey, htie, pos, heap, hc, dirty, status, box, scratch,
            memos, quick):
    """Greedy bound-keeping vertex removal over the candidates ``cands``: the
    vertex whose hole can be filled with the smallest maximum error goes first;
    its neighbours are costed again when their turn comes. With a ``box``
    (rows box[0]:box[1], cols box[2]:box[3]; an empty box for none), a vertex
    whose removal would reach outside it is left for later (status DEFERRED).
    ``max_live`` > 0 stops once at most that many triangles are left. ``quick``
    orders the candidates by a lower bound of their cost instead (no hole is
    filled to cost it), tries each once and costs no neighbour again. A queued
    vertex's costing scans are kept (``memos``): a vertex popped with the star it
    was costed with is filled REGULAR from them, scanning only what they lack."""
    ring = scratch[0]
    tris = scratch[1]
    nbr = scratch[8][3]
    known = scratch[13]
    off = memos[0]
    keep = hole_mode == REGULAR and not quick
    boxed = box[0] < box[1]  # (a shifted tile grid has boxes from negative rows)
    hc[0] = 0
    for i in range(cands.shape[0]):
        v = cands[i]
        if quick:
            c = _probe_error(z, zs, ncols, TI, VI, v, ring, tris, bound + delta)
            c = min(c, bound)
        else:
            c = _removal_cost(z, zs, ncols, delta, TI, VI, v, scratch, bound, hbound)
        if c <= bound and c < INF:
            _queue(hkey, htie, heap, pos, hc, v, c)
            if keep:
                _remember(memos, v, known)
    removed = 0
    while hc[0] > 0:
        if max_live > 0 and cnt[NLIVE] <= max_live:
            break
        v = _unqueue(hkey, htie, heap, pos, hc)
        if dirty[v]:
            # its star changed since it was costed: cost it again, queue it again
            dirty[v] = 0
            off[v] = -1
            c = _removal_cost(z, zs, ncols, delta, TI, VI, v, scratch, bound, hbound)
            if c <= bound and c < INF:
                _queue(hkey, htie, heap, pos, hc, v, c)
                if keep:
                    _remember(memos, v, known)
            continue
        k, closed = star(TI, VI, v, ring, tris)
        if k < 3:
            continue
        if boxed and not _local(TI, VI, v, ring, tris, k, closed, box):
            status[v] = DEFERRED
            continue
        for q in range(k):
            nbr[q] = ring[q]
        _recall(memos, v, known, True)
        done = remove_vertex(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, v, bound,
                             hole_mode, sx, sy, hbound, scratch, k, closed)
        _recall(memos, v, known, False)
        off[v] = -1
        if done:
            removed += 1
            status[v] = 0
            if quick:
                continue
            for q in range(k):
                w = nbr[q]
                if fixed[w] or VI[w, VHE] < 0:
                    continue
                if pos[w] >= 0:
                    dirty[w] = 1
                else:
                    # not queued (it was too costly): its new star may allow it
                    c = _removal_cost(z, zs, ncols, delta, TI, VI, w, scratch, bound, hbound)
                    if c <= bound and c < INF:
                        _queue(hkey, htie, heap, pos, hc, w, c)
                        if keep:
                            _remember(memos, w, known)
    return removed


@kernel(nogil=True)
def _tiles(z, zs, ncols, delta, TI, terr, VI, vid, cnt, bound, fixed, sx, sy, max_live,
           hole_mode, hbound, cands, tstart, vstart, tiles, boxes, status, hkey, htie, pos,
           dirty, heap, gfree, counts, off, quick, taken):
    """The tiles of :func:`_phase` this thread takes, the next one not yet
    taken each time until none is left; each with its own work arrays and
    counters. Runs without the GIL, on as many threads as the phase starts."""
    it = _take(taken)
    while it < tiles.shape[0]:
        ti = tiles[it]
        a = tstart[ti]
        b = tstart[ti + 1]
        if b > a:
            h0 = vstart[ti]
            h1 = vstart[ti + 1]
            scratch = new_scratch()
            memos = _memo_pool(off, b - a)
            f0 = 2 * h0 + 2 * MAXPOLY * ti
            lfree = gfree[f0:f0 + 2 * (h1 - h0) + 2 * MAXPOLY]
            lcnt = cnt.copy()  # the tile's own counters (its free list starts empty)
            lcnt[NFREE] = 0
            hc = np.zeros(1, np.int64)
            counts[it, 3] = _greedy(z, zs, ncols, delta, TI, terr, VI, vid, lfree, lcnt, bound,
                                    fixed, sx, sy, max_live, hole_mode, hbound, cands[a:b],
                                    hkey[h0:h1], htie[h0:h1], pos, heap[h0:h1], hc, dirty,
                                    status, boxes[ti], scratch, memos, quick)
            counts[it, 0] = lcnt[NLIVE] - cnt[NLIVE]
            counts[it, 1] = lcnt[NVLIVE] - cnt[NVLIVE]
            counts[it, 2] = lcnt[NFREE]
        it = _take(taken)


@intrinsic
def _take(typingctx, counter):
    """counter[0] before adding 1 to it, atomically: each value goes to one thread."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None
    sig = types.int64(counter)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        i64 = ir.IntType(64)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [ir.Constant(i64, 0)],
                                       wraparound=False)
        return builder.atomic_rmw("add", ptr, ir.Constant(i64, 1), "monotonic")

    return sig, codegen


TILE = 192  # samples a side of the tiles the clean-up runs in (fixed: results do not
# depend on how many threads run them)
WHOLE = -1  # a phase's shift for one tile without bounds: the whole mesh at once
# a phase with fewer candidates (or one tile) runs on the calling thread: a parallel
# loop costs a few us to start when its threads are awake, but a median of 2 ms when
# another process keeps a core busy and a thread must wait for it; this many
# candidates take about 5 ms on one thread
PARALLEL_CANDIDATES = 1024


@njit
def _candidates(TI, VI, cnt, fixed, since, only):
    """Live, non-fixed vertices of triangles made at epoch ``since`` or later (and
    marked in ``only``, unless it is empty), ascending."""
    nv = cnt[NV]
    mark = np.zeros(nv, np.uint8)
    _touched(TI, cnt[NT], since, mark)
    n = 0
    for v in range(nv):
        if mark[v] and VI[v, VHE] >= 0 and not fixed[v] and (only.shape[0] == 0 or only[v]):
            mark[v] = 1
            n += 1
        else:
            mark[v] = 0
    out = np.empty(n, np.int64)
    n = 0
    for v in range(nv):
        if mark[v]:
            out[n] = v
            n += 1
    return out


@helper(inline="always")
def _tile_of(VI, v, shift, ntc):
    """The tile vertex v lies in, on the grid shifted by ``shift`` with ``ntc`` columns."""
    return ((VI[v, VR] + shift) // TILE) * ntc + (VI[v, VC] + shift) // TILE


@njit
def _tiling(VI, cnt, cands, shift, nrows, ncols):
    """The tiles of a phase: the candidates by tile (cs, tile i's at cs[tstart[i]:
    tstart[i+1]], in their order), vstart (vstart[i+1] - vstart[i] live vertices in
    tile i: what its queue and its freed slots are sized by), each tile's box
    (rows box[0]:box[1], cols box[2]:box[3]) and the tiles with candidates, the
    most first (ties by number; only the timing depends on this order). The
    grid is shifted up and left by ``shift``; WHOLE: one tile without a box."""
    nc = cands.shape[0]
    nv = cnt[NV]
    if shift < 0:
        live = 0
        for v in range(nv):
            if VI[v, VHE] >= 0:
                live += 1
        tstart = np.zeros(2, np.int64)
        tstart[1] = nc
        vstart = np.zeros(2, np.int64)
        vstart[1] = live
        boxes = np.zeros((1, 4), np.int64)
        boxes[0, 1] = -1
        boxes[0, 3] = -1
        return cands, tstart, vstart, boxes, np.zeros(1, np.int64)
    ntr = (nrows + shift) // TILE + 1
    ntc = (ncols + shift) // TILE + 1
    ntl = ntr * ntc
    work = np.zeros(ntl, np.int64)
    tid = np.empty(nc, np.int64)
    for i in range(nc):
        t = _tile_of(VI, cands[i], shift, ntc)
        tid[i] = t
        work[t] += 1
    tstart = np.zeros(ntl + 1, np.int64)
    for t in range(ntl):
        tstart[t + 1] = tstart[t] + work[t]
    fill = tstart[:ntl].copy()
    cs = np.empty(nc, np.int64)
    for i in range(nc):  # a counting sort keeps each tile's candidates in order
        cs[fill[tid[i]]] = cands[i]
        fill[tid[i]] += 1
    vcount = np.zeros(ntl, np.int64)
    for v in range(nv):
        if VI[v, VHE] >= 0:
            vcount[_tile_of(VI, v, shift, ntc)] += 1
    vstart = np.zeros(ntl + 1, np.int64)
    for t in range(ntl):
        vstart[t + 1] = vstart[t] + vcount[t]
    boxes = np.empty((ntl, 4), np.int64)
    for t in range(ntl):
        ti = t // ntc
        tj = t - ti * ntc
        boxes[t, 0] = ti * TILE - shift
        boxes[t, 1] = (ti + 1) * TILE - shift
        boxes[t, 2] = tj * TILE - shift
        boxes[t, 3] = (tj + 1) * TILE - shift
    nt = 0
    for t in range(ntl):
        if work[t] > 0:
            nt += 1
    tiles = np.empty(nt, np.int64)
    nt = 0
    for t in range(ntl):
        if work[t] > 0:
            tiles[nt] = t
            nt += 1
    order = np.argsort(-work[tiles], kind="mergesort")
    return cs, tstart, vstart, boxes, tiles[order]


@kernel
def _phase_setup(TI, VI, cnt, fixed, since, only, given, shift, nrows, ncols):
    """A phase's candidates (:func:`_candidates` when ``since`` >= 0, else ``given``),
    its tiles (:func:`_tiling`) and the work arrays its tiles share."""
    cands = _candidates(TI, VI, cnt, fixed, since, only) if since >= 0 else given
    cands, tstart, vstart, boxes, tiles = _tiling(VI, cnt, cands, shift, nrows, ncols)
    nv = cnt[NV]
    status = np.zeros(nv, np.uint8)
    pos = np.full(nv, -1, np.int32)
    dirty = np.zeros(nv, np.uint8)
    off = np.full(nv, -1, np.int64)
    nall = vstart[vstart.shape[0] - 1]
    heap = np.zeros(nall + 1, np.int32)
    hkey = np.zeros(nall + 1)
    htie = np.zeros(nall + 1, np.int32)
    counts = np.zeros((tiles.shape[0], 4), np.int64)
    gfree = np.empty(2 * nall + 2 * MAXPOLY * (vstart.shape[0] + 1), np.int32)
    return (cands, tstart, vstart, boxes, tiles, status, hkey, htie, pos, dirty, heap, gfree,
            counts, off)


@kernel
def _phase_merge(VI, free, cnt, tiles, vstart, counts, gfree, status):
    """The tiles' counters and freed slots merged in tile order; returns the
    vertices removed and the deferred ones (live, ascending)."""
    removed = 0
    for it in range(tiles.shape[0]):
        ti = tiles[it]
        cnt[NLIVE] += counts[it, 0]
        cnt[NVLIVE] += counts[it, 1]
        removed += counts[it, 3]
        f0 = 2 * vstart[ti] + 2 * MAXPOLY * ti
        for i in range(counts[it, 2]):
            free[cnt[NFREE]] = gfree[f0 + i]
            cnt[NFREE] += 1
    nd = 0
    for v in range(status.shape[0]):
        if status[v] == DEFERRED and VI[v, VHE] >= 0:
            nd += 1
    deferred = np.empty(nd, np.int64)
    nd = 0
    for v in range(status.shape[0]):
        if status[v] == DEFERRED and VI[v, VHE] >= 0:
            deferred[nd] = v
            nd += 1
    return removed, deferred


NONE = np.zeros(0, np.uint8)
NO_VERTICES = np.zeros(0, np.int64)


def _phase(hm, bound, since, only, given, shift, max_live=0, hole_mode=REGULAR, quick=False):
    """:func:`_greedy` in each tile (their vertices never meet, so the order they
    run in cannot change the result); a removal reaching out of its tile is
    deferred. The candidates are :func:`_candidates` (``since`` >= 0), else
    ``given``; the tiles are :func:`_tiling`'s for ``shift``. Triangle slots are
    recycled within a tile; the freed ones and the counters are merged in tile
    order afterwards. ``max_live`` (one tile only: --max-triangles) stops once at
    most that many triangles are left. As many threads as numba may use run the
    tiles, each taking the next one left; a phase of one tile or fewer than
    PARALLEL_CANDIDATES candidates runs on the calling thread alone. Returns the
    vertices removed and the deferred ones (live, ascending).

    The threads are Python's, each running the tiles' kernel without the GIL: a
    numba parallel loop here compiled the whole removal twice more (its loop body
    and the kernel around it), 7 s of a cold compile (bench/speed-log.md, 13)."""
    (cands, tstart, vstart, boxes, tiles, status, hkey, htie, pos, dirty, heap, gfree, counts,
     off) = _phase_setup(hm.TI, hm.VI, hm.cnt, hm.fixed, int(since), only, given, int(shift),
                         int(hm.nrows), hm.ncols)
    nt = tiles.shape[0]
    taken = np.zeros(1, np.int64)
    args = (hm.z, hm.zs, hm.ncols, hm.delta, hm.TI, hm.terr, hm.VI, hm.vid, hm.cnt, float(bound),
            hm.fixed, hm.sx, hm.sy, int(max_live), int(hole_mode), hm.bound, cands, tstart,
            vstart, tiles, boxes, status, hkey, htie, pos, dirty, heap, gfree, counts, off,
            bool(quick), taken)
    # other threads only when there is enough to share: otherwise none to wake (and
    # none that must first get a core back when the machine is busy)
    others = []
    if nt >= 2 and cands.shape[0] >= PARALLEL_CANDIDATES:
        helpers = min(max(1, numba.get_num_threads()), nt) - 1
        if helpers:
            pool = thread_pool(helpers, "tiles")
            others = [pool.submit(_tiles, *args) for _ in range(helpers)]
    try:
        _tiles(*args)
    finally:
        for f in others:
            f.result()
    removed, deferred = _phase_merge(hm.VI, hm.free, hm.cnt, tiles, vstart, counts, gfree,
                                     status)
    return int(removed), deferred


def decimate(hm, bound: float, since: int = 0, max_live: int = 0, hole_mode: int = REGULAR,
             tiled: bool = False, quick: bool = False, only=None) -> int:
    """Bound-keeping vertex removal over the vertices touched since epoch ``since``
    (and marked in ``only``, by vertex, when given): in tiles (in parallel; see
    :func:`_phase`), or over the whole mesh at once. A removal that waited in
    the tiles (its hole reached out of its tile) is tried in tiles shifted by half
    a tile, and the few still waiting then over the whole mesh at once."""
    only = NONE if only is None else only
    if not tiled or max_live:
        return _phase(hm, bound, since, only, NO_VERTICES, WHOLE, max_live, hole_mode, quick)[0]
    removed, waiting = _phase(hm, bound, since, only, NO_VERTICES, 0, 0, hole_mode, quick)
    for shift in (TILE // 2, WHOLE):
        if not len(waiting):
            break
        n, waiting = _phase(hm, bound, -1, NONE, waiting, shift, 0, hole_mode, quick)
        removed += n
    return removed


def clean_up(hm, bound: float, alpha: float, rounds: int = 2, effort: int = 2) -> None:
    """Take out of ``hm`` what the bound does not need; never breaks the bound.

    ``effort`` 2: removal passes alternating with error-lowering swaps until
    they stop paying, a pass of bound-keeping swaps by ξ, a last removal pass;
    1: one removal pass; 0: each vertex tried once, in the order of a lower
    bound of its cost, and no neighbour costed again (docs/method.md, "Effort").
    """
    if effort <= 0:
        decimate(hm, bound, 0, tiled=TILED, quick=True)
        return
    if effort == 1:
        decimate(hm, bound, 0, tiled=TILED)
        return
    # After a removal pass no vertex can go (each was costed on its last star).
    # A flip then takes a vertex out of the rings of its old diagonal's ends and
    # adds one to the rings of its new one's (``gained``): only those can become
    # removable, so the next pass looks at them alone. Why the others cannot: if
    # a flip takes b out of a's ring (a-b flipped to c-d), every fill of a's new
    # hole with the flip's triangle (d, b, c) is a fill of its old one; that
    # triangle is within the bound, so a fill of the new hole within the bound
    # would have been one of the old (docs/method.md, "Clean-up").
    nv = int(hm.cnt[NV])
    since = 0
    only = None
    for first in [True] + [False] * rounds:
        changed = hm.new_epoch()  # what this decimation makes
        decimate(hm, bound, since, tiled=TILED, only=only)
        since = hm.new_epoch()  # what the flips make is looked at next
        only = np.zeros(nv, np.uint8)
        # flips only where the last pass changed the mesh (elsewhere they
        # were tried already, or this is the first pass: try everywhere)
        if lower_error_swaps(hm, 2, 0 if first else changed, only) == 0:
            break
    decimate(hm, bound, since, tiled=TILED, only=only)
    since = hm.new_epoch()
    only = np.zeros(nv, np.uint8)
    swap(hm, alpha, bound=float(bound), rounds=1, everywhere=True, gained=only)
    decimate(hm, bound, since, tiled=TILED, only=only)


def reduce_to(hm, max_triangles: int) -> int:
    """Remove vertices, the one whose removal raises the error least first, until
    at most ``max_triangles`` are left (or nothing more can go without changing
    the domain); returns the triangles left."""
    decimate(hm, np.inf, 0, int(max_triangles), MIN_ERROR)
    return hm.triangles
