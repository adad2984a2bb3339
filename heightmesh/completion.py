"""The error-driven completion behind ``--max-error`` (ours, not the paper's).

After the finest level, the worst sample of the worst triangle is inserted and
legalised Delaunay until every sample is within the bound, so the bound is a
guarantee. The loop is hmm's: new triangles wait in a list and only those that
survive the flips are scanned and queued (docs/method.md, "Completion").
"""
from __future__ import annotations

import numpy as np
from .jit import helper, kernel

from .geometry import incircle
from .halfedge import (
    NFREE, NHEAP, NREFUSED, NT, NV, TA, TWORST, VC, VR, add_vertex, convex, flip, heap_push,
    heap_remove, locate, org, prv, set_error, split_edge, split_triangle, twin, walk,
)

# what a completion run ends with
DONE, GROW = 0, 1
PENDING = -2  # hpos of a triangle made since the last flush
STACK = 4096  # edges waiting for the Delaunay test
PEND = 4 * STACK  # triangles waiting for the flush (what one insertion can queue)


@helper
def _drop(hkey, htie, heap, hpos, cnt, t):
    """Take triangle t out of the queue (or out of the pending list) before it dies."""
    if hpos[t] >= 0:
        heap_remove(hkey, htie, heap, hpos, cnt, t)
    hpos[t] = -1


@helper
def _pend(hpos, pend, npend, t):
    if hpos[t] != PENDING:
        hpos[t] = PENDING
        pend[npend] = t
        npend += 1
    return npend


@helper
def _legalize(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack, e0):
    """Lawson flips from half-edge e0 until every touched edge is locally Delaunay."""
    n = 1
    stack[0] = e0
    while n > 0:
        n -= 1
        e = stack[n]
        f = twin(TI, e)
        if f < 0 or TI[e >> 2, TA] < 0:
            continue
        a = org(TI, e)
        b = org(TI, e + 1 if (e & 3) != 2 else e - 2)
        c = org(TI, prv(e))
        d = org(TI, prv(f))
        if incircle(VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], VI[c, VR], VI[c, VC],
                    VI[d, VR], VI[d, VC]) <= 0.0:
            continue
        if not convex(TI, VI, e):
            continue
        _drop(hkey, htie, heap, hpos, cnt, e >> 2)
        _drop(hkey, htie, heap, hpos, cnt, f >> 2)
        g = flip(TI, VI, free, cnt, e)
        t1 = g >> 2
        t2 = twin(TI, g) >> 2
        npend = _pend(hpos, pend, npend, t1)
        npend = _pend(hpos, pend, npend, t2)
        if n + 2 <= stack.shape[0]:
            stack[n] = 4 * t1 + 1  # a->d
            stack[n + 1] = 4 * t2  # d->b
            n += 2
    return npend



@helper
def _settle_triangle_split(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack, t0,
                           t1, t2, legal):
    """The three triangles a split made pend their scan and, with ``legal``, have
    their outer edges (edge 0 of each) flipped to Delaunay; returns the pending count."""
    npend = _pend(hpos, pend, npend, t0)
    npend = _pend(hpos, pend, npend, t1)
    npend = _pend(hpos, pend, npend, t2)
    if legal:
        for g in (4 * t0, 4 * t1, 4 * t2):
            npend = _legalize(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack, g)
    return npend


@helper
def _settle_edge_split(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack, t0, t1,
                       t2, t3, legal):
    """:func:`_settle_triangle_split` for the two or four triangles an edge split made
    (t2 < 0 on a border edge); their outer edges are 2, 1, 2, 1."""
    npend = _pend(hpos, pend, npend, t0)
    npend = _pend(hpos, pend, npend, t1)
    if t2 >= 0:
        npend = _pend(hpos, pend, npend, t2)
        npend = _pend(hpos, pend, npend, t3)
    if legal:
        npend = _legalize(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack,
                          4 * t0 + 2)
        npend = _legalize(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack,
                          4 * t1 + 1)
        if t2 >= 0:
            npend = _legalize(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack,
                              4 * t2 + 2)
            npend = _legalize(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend, stack,
                              4 * t3 + 1)
    return npend

@helper
def _queue(TI, terr, cnt, hkey, htie, heap, hpos, bound):
    """The completion's queue: every live triangle above the bound."""
    cnt[NHEAP] = 0
    for t in range(cnt[NT]):
        hpos[t] = -1
        if TI[t, TA] >= 0 and terr[t] > bound:
            heap_push(hkey, htie, heap, hpos, cnt, t, terr[t], TI[t, TWORST])


@kernel
def _complete(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, hkey, htie, heap, hpos, fixed, bound,
              fresh):
    """Insert worst samples until every triangle is within ``bound``: DONE, or
    GROW when the arrays need room (call again after growing them)."""
    if fresh:
        _queue(TI, terr, cnt, hkey, htie, heap, hpos, bound)
    cap_t = TI.shape[0]
    cap_v = VI.shape[0]
    cap_h = heap.shape[0]
    pend = np.empty(PEND, np.int32)
    stack = np.empty(STACK, np.int32)
    while cnt[NHEAP] > 0:
        t = heap[0]
        if hkey[0] <= bound:
            return DONE
        if (cap_t - cnt[NT] + cnt[NFREE] < 8 or cnt[NV] + 2 >= cap_v
                or cnt[NHEAP] + PEND + 8 > cap_h):
            return GROW
        p = TI[t, TWORST]
        r = p // ncols
        c = p - r * ncols
        k, on = locate(TI, VI, t, r, c)
        if on < 0 or on > 1 or vid[p] >= 0:
            heap_remove(hkey, htie, heap, hpos, cnt, t)  # cannot happen in a valid state
            continue
        e = 4 * t + k
        if (on == 1 and twin(TI, e) < 0 and fixed[org(TI, e)]
                and fixed[org(TI, e + 1 if k != 2 else e - 2)]):
            # a border edge between two fixed vertices stays whole; a border
            # within the bound never asks for it (docs/method.md, "Fixed vertices")
            heap_remove(hkey, htie, heap, hpos, cnt, t)
            cnt[NREFUSED] += 1
            continue
        v = add_vertex(VI, vid, cnt, ncols, r, c)
        npend = 0
        if on == 0:
            _drop(hkey, htie, heap, hpos, cnt, t)
            t0, t1, t2 = split_triangle(TI, VI, free, cnt, t, v)
            npend = _settle_triangle_split(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend,
                                           stack, t0, t1, t2, True)
        else:
            f = twin(TI, e)
            _drop(hkey, htie, heap, hpos, cnt, t)
            if f >= 0:
                _drop(hkey, htie, heap, hpos, cnt, f >> 2)
            t0, t1, t2, t3 = split_edge(TI, VI, free, cnt, e, v)
            npend = _settle_edge_split(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend,
                                       stack, t0, t1, t2, t3, True)
        # flush: scan the survivors, queue those above the bound
        for i in range(npend):
            u = pend[i]
            if hpos[u] != PENDING:
                continue
            hpos[u] = -1
            if TI[u, TA] < 0:
                continue
            set_error(z, zs, ncols, delta, TI, terr, VI, u, bound)
            if terr[u] > bound:
                heap_push(hkey, htie, heap, hpos, cnt, u, terr[u], TI[u, TWORST])
    return DONE


@kernel
def _insert(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, flats, bound, legal):
    """Insert samples ``flats`` one by one (located by walking), each legalised
    Delaunay when ``legal``; the caller made room. Returns their vertex ids."""
    out = np.full(flats.shape[0], -1, np.int64)
    heap = np.zeros(1, np.int32)
    hkey = np.zeros(1, np.float64)
    htie = np.zeros(1, np.int32)
    hpos = np.full(TI.shape[0], -1, np.int32)
    pend = np.empty(PEND, np.int32)
    stack = np.empty(STACK, np.int32)
    t = -1
    for i in range(flats.shape[0]):
        p = flats[i]
        if vid[p] >= 0:
            out[i] = vid[p]
            continue
        r = p // ncols
        c = p - r * ncols
        t = walk(TI, VI, cnt, t, r, c)
        if t < 0:
            continue
        k, on = locate(TI, VI, t, r, c)
        v = add_vertex(VI, vid, cnt, ncols, r, c)
        npend = 0
        if on == 0:
            t0, t1, t2 = split_triangle(TI, VI, free, cnt, t, v)
            npend = _settle_triangle_split(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend,
                                           stack, t0, t1, t2, legal)
        else:
            t0, t1, t2, t3 = split_edge(TI, VI, free, cnt, 4 * t + k, v)
            npend = _settle_edge_split(TI, VI, free, cnt, hkey, htie, heap, hpos, pend, npend,
                                       stack, t0, t1, t2, t3, legal)
        for q in range(npend):
            u = pend[q]
            if hpos[u] != PENDING:
                continue
            hpos[u] = -1
            if TI[u, TA] >= 0:
                set_error(z, zs, ncols, delta, TI, terr, VI, u, bound)
                t = u
        out[i] = v
    return out


def insert_samples(hm, flats, legalize: bool = False) -> np.ndarray:
    """:meth:`HalfEdgeMesh.insert_samples <heightmesh.halfedge.HalfEdgeMesh.insert_samples>`."""
    flats = np.ascontiguousarray(flats, dtype=np.int64).ravel()
    hm.ensure(len(flats) + 16, 2 * len(flats) + 16)
    return _insert(*hm.mesh_args(), flats, hm.bound, bool(legalize))


def complete(hm, bound: float) -> None:
    """Insert worst samples into ``hm`` until every sample is within ``bound``.

    The cached errors are made exact against ``bound`` first if they are not;
    the queue lives only as long as this call. Raises RuntimeError if the bound
    could only be met by splitting a border edge between two fixed vertices.
    """
    bound = float(bound)
    if bound != hm.bound:
        hm.rescan(bound)
    # the queue holds triangles above the bound only: it has its own room
    nh = hm.triangles + PEND + 64
    heap = np.zeros(nh, np.int32)
    hkey = np.zeros(nh, np.float64)
    htie = np.zeros(nh, np.int32)
    hpos = np.full(len(hm.TI), -1, np.int32)
    hm.cnt[NREFUSED] = 0
    fresh = True
    while True:
        rc = _complete(*hm.mesh_args(), hkey, htie, heap, hpos, hm.fixed, bound, fresh)
        fresh = False
        if rc != GROW:
            break
        # both arrays by half at once: growing only the full one had the other fill a
        # few insertions later (fuji 3.74 m: 7 calls, every other one about 1 ms)
        hm.ensure(max(64, int(hm.cnt[NV]) // 2), max(64, hm.triangles // 2))
        if len(hpos) < len(hm.TI):
            hpos = _grown(hpos, len(hm.TI), -1)
        if int(hm.cnt[NHEAP]) + PEND + 8 > len(heap):
            nh = len(heap) + len(heap) // 2 + PEND
            heap = _grown(heap, nh, 0)
            hkey = _grown(hkey, nh, 0.0)
            htie = _grown(htie, nh, 0)
    _refused(hm, bound)


def _grown(a, n, fill):
    out = np.zeros(n, a.dtype) if fill == 0 else np.full(n, fill, a.dtype)
    out[: len(a)] = a
    return out


def _refused(hm, bound):
    n = int(hm.cnt[NREFUSED])
    if n:
        raise RuntimeError(f"the bound {bound:g} needs {n} split(s) of border edges between "
                           "fixed vertices: the fixed border is not within the bound")
