"""The mesh every stage edits: a half-edge triangulation of grid samples held
in plain numpy arrays, its elementary edits (numba), and the
:class:`HalfEdgeMesh` wrapper the passes are called with.

Vertices are integer samples, so every orientation test is exact and no edit
can make a flipped or degenerate triangle. The layout is in docs/method.md
("The mesh under edit").
"""
from __future__ import annotations

import numpy as np
from .jit import helper, kernel

from .evaluation import _edges, _row, _setup
from .geometry import exact_scan, min_angle, orient, scan, scan_delta

# a triangle's record TI[t]: its vertices (CCW in (col, -row)), the twins of its
# half-edges 4t, 4t+1, 4t+2 (-1 on the domain boundary), the flat index of its
# worst sample and the epoch it was made in. A dead triangle has TA = -1.
# (Half-edge 4t + k runs from vertex k of t to vertex k + 1 mod 3.)
TA, TB, TC, TADJ, TWORST, TSTAMP = 0, 1, 2, 3, 6, 7
TREC = 8
# a vertex's record VI[v]: its sample (row, col), an outgoing half-edge (-1 once
# removed) and its number of triangles
VR, VC, VHE, VDEG = 0, 1, 2, 3
VREC = 4
# counters
NV, NT, NFREE, NLIVE, NVLIVE, EPOCH, NHEAP, NREFUSED = 0, 1, 2, 3, 4, 5, 6, 7
NCOUNT = 8
MAXPOLY = 24  # the largest star a removal takes apart


# ----------------------------------------------------------------------------
# half-edge navigation


@helper(inline="always")
def nxt(e):
    return e - 2 if (e & 3) == 2 else e + 1


@helper(inline="always")
def prv(e):
    return e + 2 if (e & 3) == 0 else e - 1


@helper(inline="always")
def org(TI, e):
    """The vertex half-edge e starts from."""
    return TI[e >> 2, (e & 3)]


@helper(inline="always")
def twin(TI, e):
    return TI[e >> 2, TADJ + (e & 3)]


@helper(inline="always")
def set_twin(TI, e, f):
    TI[e >> 2, TADJ + (e & 3)] = f


@helper(inline="always")
def link(TI, e, f):
    if e >= 0:
        TI[e >> 2, TADJ + (e & 3)] = f
    if f >= 0:
        TI[f >> 2, TADJ + (f & 3)] = e


@helper(inline="always")
def alive(TI, t):
    return TI[t, TA] >= 0


# ----------------------------------------------------------------------------
# elementary edits (errors and queues are the caller's)


@helper
def add_vertex(VI, vid, cnt, ncols, r, c):
    v = cnt[NV]
    cnt[NV] = v + 1
    cnt[NVLIVE] += 1
    VI[v, VR] = r
    VI[v, VC] = c
    VI[v, VHE] = -1
    VI[v, VDEG] = 0
    vid[r * ncols + c] = v
    return v


@helper
def make_tri(TI, VI, free, cnt, a, b, c):
    nf = cnt[NFREE]
    if nf > 0:
        t = free[nf - 1]
        cnt[NFREE] = nf - 1
    else:
        t = cnt[NT]
        cnt[NT] = t + 1
    TI[t, TA] = a
    TI[t, TB] = b
    TI[t, TC] = c
    TI[t, TADJ] = -1
    TI[t, TADJ + 1] = -1
    TI[t, TADJ + 2] = -1
    TI[t, TWORST] = -1
    TI[t, TSTAMP] = cnt[EPOCH]
    cnt[NLIVE] += 1
    VI[a, VHE] = 4 * t
    VI[b, VHE] = 4 * t + 1
    VI[c, VHE] = 4 * t + 2
    VI[a, VDEG] += 1
    VI[b, VDEG] += 1
    VI[c, VDEG] += 1
    return t


@helper
def kill_tri(TI, VI, free, cnt, t):
    VI[TI[t, TA], VDEG] -= 1
    VI[TI[t, TB], VDEG] -= 1
    VI[TI[t, TC], VDEG] -= 1
    TI[t, TA] = -1
    free[cnt[NFREE]] = t
    cnt[NFREE] += 1
    cnt[NLIVE] -= 1


@helper
def quad(TI, e):
    """(a, b, c, d) of the quad across half-edge e = a->b: c opposite e in its
    triangle, d opposite the twin in the other."""
    f = twin(TI, e)
    return org(TI, e), org(TI, nxt(e)), org(TI, prv(e)), org(TI, prv(f))


@helper
def convex(TI, VI, e):
    """True when the two triangles across half-edge e form a strictly convex quad."""
    f = twin(TI, e)
    if f < 0:
        return False
    a, b, c, d = quad(TI, e)
    if orient(VI[c, VR], VI[c, VC], VI[a, VR], VI[a, VC], VI[d, VR], VI[d, VC]) <= 0:
        return False
    return orient(VI[d, VR], VI[d, VC], VI[b, VR], VI[b, VC], VI[c, VR], VI[c, VC]) > 0


@helper
def flip(TI, VI, free, cnt, e):
    """Swap the diagonal of the quad across half-edge e (convex: see :func:`convex`).
    Returns the new diagonal's half-edge c->d; its twin is in the other new triangle."""
    f = twin(TI, e)
    a, b, c, d = quad(TI, e)
    e_bc = twin(TI, nxt(e))
    e_ca = twin(TI, prv(e))
    e_ad = twin(TI, nxt(f))
    e_db = twin(TI, prv(f))
    kill_tri(TI, VI, free, cnt, e >> 2)
    kill_tri(TI, VI, free, cnt, f >> 2)
    t1 = make_tri(TI, VI, free, cnt, c, a, d)
    t2 = make_tri(TI, VI, free, cnt, d, b, c)
    link(TI, 4 * t1, e_ca)
    link(TI, 4 * t1 + 1, e_ad)
    link(TI, 4 * t1 + 2, 4 * t2 + 2)
    link(TI, 4 * t2, e_db)
    link(TI, 4 * t2 + 1, e_bc)
    return 4 * t1 + 2


@helper
def split_triangle(TI, VI, free, cnt, t, p):
    """Vertex p strictly inside triangle t: 1 -> 3. Returns the new triangles."""
    a = TI[t, TA]
    b = TI[t, TB]
    c = TI[t, TC]
    e_ab = TI[t, TADJ]
    e_bc = TI[t, TADJ + 1]
    e_ca = TI[t, TADJ + 2]
    kill_tri(TI, VI, free, cnt, t)
    t0 = make_tri(TI, VI, free, cnt, a, b, p)
    t1 = make_tri(TI, VI, free, cnt, b, c, p)
    t2 = make_tri(TI, VI, free, cnt, c, a, p)
    link(TI, 4 * t0, e_ab)
    link(TI, 4 * t1, e_bc)
    link(TI, 4 * t2, e_ca)
    link(TI, 4 * t0 + 1, 4 * t1 + 2)
    link(TI, 4 * t1 + 1, 4 * t2 + 2)
    link(TI, 4 * t2 + 1, 4 * t0 + 2)
    return t0, t1, t2


@helper
def split_edge(TI, VI, free, cnt, e, p):
    """Vertex p on half-edge e (a->b): 2 -> 4, or 1 -> 2 on the boundary.
    Returns the four new triangles (-1 for the two missing on the boundary);
    the outer edges are half-edges 4t+2, 4t+1 of the first two, 4t+2, 4t+1 of
    the others."""
    f = twin(TI, e)
    a = org(TI, e)
    b = org(TI, nxt(e))
    c = org(TI, prv(e))
    e_bc = twin(TI, nxt(e))
    e_ca = twin(TI, prv(e))
    e_ad = -1
    e_db = -1
    d = -1
    if f >= 0:
        d = org(TI, prv(f))
        e_ad = twin(TI, nxt(f))
        e_db = twin(TI, prv(f))
    kill_tri(TI, VI, free, cnt, e >> 2)
    t0 = make_tri(TI, VI, free, cnt, a, p, c)
    t1 = make_tri(TI, VI, free, cnt, p, b, c)
    link(TI, 4 * t0 + 2, e_ca)
    link(TI, 4 * t1 + 1, e_bc)
    link(TI, 4 * t0 + 1, 4 * t1 + 2)
    t2 = -1
    t3 = -1
    if f >= 0:
        kill_tri(TI, VI, free, cnt, f >> 2)
        t2 = make_tri(TI, VI, free, cnt, b, p, d)
        t3 = make_tri(TI, VI, free, cnt, p, a, d)
        link(TI, 4 * t2 + 2, e_db)
        link(TI, 4 * t3 + 1, e_ad)
        link(TI, 4 * t2 + 1, 4 * t3 + 2)
        link(TI, 4 * t0, 4 * t3)
        link(TI, 4 * t1, 4 * t2)
    return t0, t1, t2, t3


@helper
def locate(TI, VI, t, r, c):
    """Where sample (r, c) lies in triangle t: (k, n) with n the number of edges
    it lies on (0 inside, 1 on edge 4t+k, 2 a vertex, -1 outside)."""
    a = TI[t, TA]
    b = TI[t, TB]
    cc = TI[t, TC]
    o0 = orient(VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], r, c)
    o1 = orient(VI[b, VR], VI[b, VC], VI[cc, VR], VI[cc, VC], r, c)
    o2 = orient(VI[cc, VR], VI[cc, VC], VI[a, VR], VI[a, VC], r, c)
    if o0 < 0 or o1 < 0 or o2 < 0:
        return 0, -1
    if o0 == 0:
        return 0, 1 + (o1 == 0) + (o2 == 0)
    if o1 == 0:
        return 1, 1 + (o2 == 0)
    if o2 == 0:
        return 2, 1
    return 0, 0


@helper
def set_error(z, zs, ncols, delta, TI, terr, VI, t, bound):
    """Scan triangle t and cache its error and worst sample."""
    a = TI[t, TA]
    b = TI[t, TB]
    c = TI[t, TC]
    err, w = scan(z, zs, ncols, delta, VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC],
                  VI[c, VR], VI[c, VC], bound, np.inf)
    terr[t] = err
    TI[t, TWORST] = w


@helper
def smallest_angle(TI, VI, t, sx, sy):
    """Triangle t's smallest angle (:func:`~heightmesh.geometry.min_angle`, in its
    vertices' order): one place, so a split round's angles and a swap pass's agree
    to the bit."""
    a = TI[t, TA]
    b = TI[t, TB]
    c = TI[t, TC]
    return min_angle(VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], VI[c, VR], VI[c, VC], sx, sy)


# ----------------------------------------------------------------------------
# the star of a vertex


@helper
def star(TI, VI, v, ring, tris):
    """The link of v in CCW order: (k, closed), k ring vertices in ``ring`` and
    the triangles in ``tris`` (k of them for a closed star, k - 1 for an open
    one). k = -1 when the star is too big or v is pinched (not one fan)."""
    e0 = VI[v, VHE]
    if e0 < 0 or TI[e0 >> 2, TA] < 0 or org(TI, e0) != v:
        return -1, False
    # counter-clockwise from e0: one turn for an interior vertex
    e = e0
    k = 0
    while True:
        if k >= MAXPOLY - 1:
            return -1, False
        ring[k] = org(TI, nxt(e))
        tris[k] = e >> 2
        k += 1
        f = twin(TI, prv(e))
        if f < 0:
            break
        e = f
        if e == e0:
            if k != VI[v, VDEG]:
                return -1, False
            return k, True
    # on the boundary: rotate clockwise to the other boundary half-edge, then collect
    e = e0
    closed = True
    guard = 0
    while True:
        f = twin(TI, e)
        if f < 0:
            closed = False
            break
        e = nxt(f)
        guard += 1
        if e == e0 or guard > 4 * MAXPOLY:
            break
    if guard > 4 * MAXPOLY:
        return -1, False
    start = e
    k = 0
    nt = 0
    while True:
        if k >= MAXPOLY - 1:
            return -1, False
        ring[k] = org(TI, nxt(e))
        tris[nt] = e >> 2
        k += 1
        nt += 1
        p = prv(e)
        f = twin(TI, p)
        if f < 0:
            ring[k] = org(TI, p)
            k += 1
            break
        e = f
        if e == start:
            break
    if nt != VI[v, VDEG]:
        return -1, False
    return k, closed


@helper
def removable_star(VI, v, ring, k, closed):
    """Whether v's star may be emptied without changing the domain: a boundary
    vertex only where the boundary runs straight through it; a closed ring that
    visits a vertex twice (an invalid state) never."""
    if not closed:
        a = ring[k - 1]
        b = ring[0]
        if orient(VI[a, VR], VI[a, VC], VI[v, VR], VI[v, VC], VI[b, VR], VI[b, VC]) != 0:
            return False
        return ((VI[a, VC] - VI[v, VC]) * (VI[b, VC] - VI[v, VC])
                + (VI[a, VR] - VI[v, VR]) * (VI[b, VR] - VI[v, VR])) < 0
    for i in range(k):
        for j in range(i + 1, k):
            if ring[i] == ring[j]:
                return False
    return True


@helper
def find_halfedge(TI, VI, a, b):
    """The half-edge a->b, or -1."""
    e0 = VI[a, VHE]
    if e0 < 0:
        return -1
    e = e0
    for _ in range(1 << 20):
        if org(TI, nxt(e)) == b:
            return e
        f = twin(TI, prv(e))
        if f < 0:
            break
        e = f
        if e == e0:
            return -1
    e = e0
    for _ in range(1 << 20):
        f = twin(TI, e)
        if f < 0:
            return -1
        e = nxt(f)
        if e == e0:
            return -1
        if org(TI, nxt(e)) == b:
            return e
    return -1


# ----------------------------------------------------------------------------
# a binary max-heap of triangles keyed by their error, keys kept beside the ids
# (the sifts then read one array, not the errors of scattered triangles); equal
# errors go lowest worst sample first, so ties do not follow the heap's history


@helper(inline="always")
def _above(hkey, htie, i, kx, tx):
    """Whether the entry at i goes before key kx with tie tx."""
    return hkey[i] > kx or (hkey[i] == kx and htie[i] < tx)


@helper
def heap_up(hkey, htie, heap, hpos, i):
    x = heap[i]
    kx = hkey[i]
    tx = htie[i]
    while i > 0:
        p = (i - 1) >> 1
        if _above(hkey, htie, p, kx, tx):
            break
        y = heap[p]
        heap[i] = y
        hkey[i] = hkey[p]
        htie[i] = htie[p]
        hpos[y] = i
        i = p
    heap[i] = x
    hkey[i] = kx
    htie[i] = tx
    hpos[x] = i


@helper
def heap_down(hkey, htie, heap, hpos, n, i):
    x = heap[i]
    kx = hkey[i]
    tx = htie[i]
    while True:
        l = 2 * i + 1
        if l >= n:
            break
        m = l
        if l + 1 < n and _above(hkey, htie, l + 1, hkey[l], htie[l]):
            m = l + 1
        if not _above(hkey, htie, m, kx, tx):
            break
        y = heap[m]
        heap[i] = y
        hkey[i] = hkey[m]
        htie[i] = htie[m]
        hpos[y] = i
        i = m
    heap[i] = x
    hkey[i] = kx
    htie[i] = tx
    hpos[x] = i


@helper
def heap_insert(hkey, htie, heap, hpos, n, t, key, tie):
    """Put t with (key, tie) into a heap of n entries (n + 1 after)."""
    heap[n] = t
    hkey[n] = key
    htie[n] = tie
    hpos[t] = n
    heap_up(hkey, htie, heap, hpos, n)


@helper
def heap_pop(hkey, htie, heap, hpos, n):
    """Take the top entry of a heap of n > 0 entries (n - 1 after); returns it."""
    top = heap[0]
    hpos[top] = -1
    n -= 1
    if n > 0:
        y = heap[n]
        heap[0] = y
        hkey[0] = hkey[n]
        htie[0] = htie[n]
        hpos[y] = 0
        heap_down(hkey, htie, heap, hpos, n, 0)
    return top


@helper
def heap_push(hkey, htie, heap, hpos, cnt, t, key, tie):
    n = cnt[NHEAP]
    cnt[NHEAP] = n + 1
    heap_insert(hkey, htie, heap, hpos, n, t, key, tie)


@helper
def heap_remove(hkey, htie, heap, hpos, cnt, t):
    i = hpos[t]
    hpos[t] = -1
    n = cnt[NHEAP] - 1
    cnt[NHEAP] = n
    if i == n:
        return
    y = heap[n]
    heap[i] = y
    hkey[i] = hkey[n]
    htie[i] = htie[n]
    hpos[y] = i
    if i > 0 and _above(hkey, htie, i, hkey[(i - 1) >> 1], htie[(i - 1) >> 1]):
        heap_up(hkey, htie, heap, hpos, i)
    else:
        heap_down(hkey, htie, heap, hpos, n, i)


# ----------------------------------------------------------------------------
# building from and exporting to plain arrays


@kernel
def _build(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, verts, faces, bound):
    """Load a conforming triangulation (faces CCW), link its twins, scan its triangles."""
    n = verts.shape[0]
    for i in range(n):
        add_vertex(VI, vid, cnt, ncols, verts[i, 0], verts[i, 1])
    m = faces.shape[0]
    for i in range(m):
        make_tri(TI, VI, free, cnt, faces[i, 0], faces[i, 1], faces[i, 2])
    ne = 3 * m
    # half-edge 4t + k is number 3t + k in these tables
    key = np.empty(ne, np.int64)
    for i in range(ne):
        e = 4 * (i // 3) + i % 3
        key[i] = np.int64(org(TI, e)) * n + org(TI, nxt(e))
    order = np.argsort(key)
    sk = key[order]
    for i in range(ne):
        e = 4 * (i // 3) + i % 3
        k2 = np.int64(org(TI, nxt(e))) * n + org(TI, e)
        lo = 0
        hi = ne
        while lo < hi:
            mid = (lo + hi) >> 1
            if sk[mid] < k2:
                lo = mid + 1
            else:
                hi = mid
        if lo < ne and sk[lo] == k2:
            j = order[lo]
            set_twin(TI, e, 4 * (j // 3) + j % 3)
    bad = 0
    for i in range(ne):
        e = 4 * (i // 3) + i % 3
        f = twin(TI, e)
        if f >= 0 and twin(TI, f) != e:
            bad += 1
    for t in range(m):
        set_error(z, zs, ncols, delta, TI, terr, VI, t, bound)
    return bad


@helper
def walk(TI, VI, cnt, t, r, c):
    """A live triangle holding sample (r, c), walking from triangle t (any
    live one), or -1 when the sample is outside the mesh."""
    if t < 0 or t >= cnt[NT] or TI[t, TA] < 0:
        t = 0
        while t < cnt[NT] and TI[t, TA] < 0:
            t += 1
    for _ in range(4 * cnt[NT] + 16):
        if t >= cnt[NT]:
            break
        if locate(TI, VI, t, r, c)[1] >= 0:
            return t
        moved = False
        for kk in range(3):
            a = TI[t, kk]
            b = TI[t, (kk + 1) % 3]
            if orient(VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], r, c) < 0:
                f = twin(TI, 4 * t + kk)
                if f >= 0:
                    t = f >> 2
                    moved = True
                break
        if not moved:
            break
    # left the domain (holes, a concave border): look everywhere
    for u in range(cnt[NT]):
        if TI[u, TA] >= 0 and locate(TI, VI, u, r, c)[1] >= 0:
            return u
    return -1


@helper
def _less_rc(VI, a, b):
    return VI[a, VR] < VI[b, VR] or (VI[a, VR] == VI[b, VR] and VI[a, VC] < VI[b, VC])


@helper
def _tri_sse(z, ncols, TI, VI, t):
    """(samples, sum of squared errors) of the samples triangle t counts in the
    report's figures: inside it, or on an edge it owns (the edge run from its
    (row, col)-smaller end, or a boundary edge); vertices count elsewhere. The
    errors are the plane's (within delta of the evaluator's)."""
    n = 0
    ss = 0.0
    best = 0.0
    # vertex ids in the evaluator's (row, col) order, with which edges t owns
    x0 = TI[t, 0]
    x1 = TI[t, 1]
    x2 = TI[t, 2]
    own01 = _less_rc(VI, x0, x1) or TI[t, TADJ] < 0
    own12 = _less_rc(VI, x1, x2) or TI[t, TADJ + 1] < 0
    own20 = _less_rc(VI, x2, x0) or TI[t, TADJ + 2] < 0
    # sort (vertex, ownership of the edge opposite it) by (row, col)
    o0, o1, o2 = own12, own20, own01  # edge opposite x0 is x1-x2, etc.
    if _less_rc(VI, x1, x0):
        x0, x1, o0, o1 = x1, x0, o1, o0
    if _less_rc(VI, x2, x1):
        x1, x2, o1, o2 = x2, x1, o2, o1
        if _less_rc(VI, x1, x0):
            x0, x1, o0, o1 = x1, x0, o1, o0
    r0 = np.int64(VI[x0, VR])
    c0 = np.int64(VI[x0, VC])
    r1 = np.int64(VI[x1, VR])
    c1 = np.int64(VI[x1, VC])
    r2 = np.int64(VI[x2, VR])
    c2 = np.int64(VI[x2, VC])
    z0 = z[r0 * ncols + c0]
    z1 = z[r1 * ncols + c1]
    z2 = z[r2 * ncols + c2]
    area, sg = _setup(r0, c0, r1, c1, r2, c2)
    if area == 0:
        return 0, 0.0
    rmin = min(r0, min(r1, r2))
    rmax = max(r0, max(r1, r2))
    cmin0 = min(c0, min(c1, c2))
    cmax0 = max(c0, max(c1, c2))
    g1 = (z1 - z0) / area
    g2 = (z2 - z0) / area
    if (rmax - rmin + 1) * (cmax0 - cmin0 + 1) <= 64:
        a0, b0, a1, b1, a2, b2 = _edges(rmin, sg, r0, c0, r1, c1, r2, c2)
        for r in range(rmin, rmax + 1):
            w0 = a0 * cmin0 + b0
            w1 = a1 * cmin0 + b1
            w2 = a2 * cmin0 + b2
            base = r * ncols
            for c in range(cmin0, cmax0 + 1):
                if w0 >= 0 and w1 >= 0 and w2 >= 0:
                    nz = (w0 == 0) + (w1 == 0) + (w2 == 0)
                    if nz == 0 or (nz == 1 and not ((w0 == 0 and not o0)
                                                    or (w1 == 0 and not o1)
                                                    or (w2 == 0 and not o2))):
                        v = z[base + c]
                        if v == v:
                            e = abs(z0 + w1 * g1 + w2 * g2 - v)
                            n += 1
                            ss += e * e
                            if e > best:
                                best = e
                w0 += a0
                w1 += a1
                w2 += a2
            b0 -= sg * (c2 - c1)
            b1 -= sg * (c0 - c2)
            b2 -= sg * (c1 - c0)
        return n, ss
    for r in range(rmin, rmax + 1):
        a0, b0, a1, b1, a2, b2, lo, hi = _row(r, sg, r0, c0, r1, c1, r2, c2, cmin0,
                                               cmax0)
        base = r * ncols
        for c in range(lo, hi + 1):
            v = z[base + c]
            if v != v:
                continue
            w0 = a0 * c + b0
            w1 = a1 * c + b1
            w2 = a2 * c + b2
            nz = (w0 == 0) + (w1 == 0) + (w2 == 0)
            if nz >= 2:
                continue  # a vertex: counted below
            if nz == 1:
                if (w0 == 0 and not o0) or (w1 == 0 and not o1) or (w2 == 0 and not o2):
                    continue
            e = abs(z0 + w1 * g1 + w2 * g2 - v)
            n += 1
            ss += e * e
            if e > best:
                best = e
    return n, ss


@helper
def _level_sse(z, ncols, TI, VI, cnt, key, sse, scnt, emax):
    """(samples, sum of squared errors) of the live mesh, each sample counted once,
    from per-triangle sums kept in ``sse``/``scnt`` for the vertices in ``key``:
    a triangle made since the last call is scanned, the others are read back (and
    its exact largest error in ``emax``, once known, stays valid: -1 = not known)."""
    n = np.int64(0)
    ss = 0.0
    for t in range(cnt[NT]):
        a = TI[t, 0]
        if a < 0:
            continue
        if key[t, 0] != a or key[t, 1] != TI[t, 1] or key[t, 2] != TI[t, 2]:
            m, q = _tri_sse(z, ncols, TI, VI, t)
            key[t, 0] = a
            key[t, 1] = TI[t, 1]
            key[t, 2] = TI[t, 2]
            scnt[t] = m
            sse[t] = q
            emax[t] = -1.0
        n += scnt[t]
        ss += sse[t]
    for v in range(cnt[NV]):
        if VI[v, VHE] >= 0:
            n += 1
    return n, ss


@helper
def _exact_error(z, ncols, TI, VI, t):
    a = TI[t, 0]
    b = TI[t, 1]
    c = TI[t, 2]
    return exact_scan(z, z, ncols, VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], VI[c, VR],
                      VI[c, VC])[0]


@kernel(nogil=True)
def _level_stats(z, ncols, TI, VI, cnt, key, sse, scnt, emax, terr, near, every):
    """(samples, sum of squares, largest error) of the live mesh: :func:`_level_sse`,
    then the evaluator's scan of the triangles that can hold the largest error: every
    one (``every``), or those whose cached error is within ``near`` of the largest
    cached one (each is within delta of the evaluator's). A triangle unchanged since
    the last call keeps its exact error (``emax``): on a flat raster every triangle
    is near the largest, and was scanned again at every level."""
    n, ss = _level_sse(z, ncols, TI, VI, cnt, key, sse, scnt, emax)
    best = 0.0
    if n == 0:
        return n, ss, best
    top = -np.inf
    for t in range(cnt[NT]):
        if TI[t, TA] >= 0 and terr[t] > top:
            top = terr[t]
    for t in range(cnt[NT]):
        if TI[t, TA] >= 0 and (every or terr[t] >= top - near):
            e = emax[t]
            if e < 0.0:
                e = _exact_error(z, ncols, TI, VI, t)
                emax[t] = e
            if e > best:
                best = e
    return n, ss, best


@kernel
def _export(TI, VI, vid, cnt):
    """The live mesh in canonical form (:meth:`GridMesh.canonical
    <heightmesh.gridmesh.GridMesh.canonical>`): vertices in (row, col) order, each
    face rotated to start at its lowest index, faces sorted. Linear time: samples
    are visited in order, faces bucketed by their first vertex."""
    nv = 0
    remap = np.full(cnt[NV], -1, np.int64)
    for p in range(vid.shape[0]):
        v = vid[p]
        if v >= 0 and VI[v, VHE] >= 0:
            remap[v] = nv
            nv += 1
    verts = np.empty((nv, 2), np.int64)
    for v in range(cnt[NV]):
        i = remap[v]
        if i >= 0:
            verts[i, 0] = VI[v, VR]
            verts[i, 1] = VI[v, VC]
    m = 0
    first = np.zeros(nv + 1, np.int64)
    for t in range(cnt[NT]):
        if TI[t, TA] >= 0:
            m += 1
            first[min(remap[TI[t, 0]], min(remap[TI[t, 1]], remap[TI[t, 2]])) + 1] += 1
    for i in range(nv):
        first[i + 1] += first[i]
    faces = np.empty((m, 3), np.int64)
    fill = first[:nv].copy()
    for t in range(cnt[NT]):
        if TI[t, TA] < 0:
            continue
        a = remap[TI[t, 0]]
        b = remap[TI[t, 1]]
        c = remap[TI[t, 2]]
        if b < a and b < c:
            a, b, c = b, c, a
        elif c < a and c < b:
            a, b, c = c, a, b
        j = fill[a]
        fill[a] = j + 1
        # insertion sort within the vertex's bucket, by (second, third)
        while j > first[a] and (faces[j - 1, 1] > b or (faces[j - 1, 1] == b and faces[j - 1, 2] > c)):
            faces[j, 0] = faces[j - 1, 0]
            faces[j, 1] = faces[j - 1, 1]
            faces[j, 2] = faces[j - 1, 2]
            j -= 1
        faces[j, 0] = a
        faces[j, 1] = b
        faces[j, 2] = c
    return verts, faces


@kernel
def _rescan(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, bound):
    for t in range(cnt[NT]):
        if TI[t, TA] >= 0:
            set_error(z, zs, ncols, delta, TI, terr, VI, t, bound)


class FiguresSnapshot:
    """A mesh's arrays as :meth:`HalfEdgeMesh.error_stats` reads them (the triangle
    and vertex rows in use, the counters, the cached errors), and the mesh's room
    for triangles (``cap``: what the sums kept between calls are sized by, so that
    they grow with the mesh's arrays, not at every call)."""

    def __init__(self, z, ncols, delta, TI, VI, cnt, terr, region, cap):
        self.z, self.ncols, self.delta = z, ncols, delta
        self.TI, self.VI, self.cnt, self.terr = TI, VI, cnt, terr
        self.region = region  # the cached errors count part of the samples only
        self.cap = cap

    def figures(self, memo: dict | None = None) -> dict:
        """:meth:`HalfEdgeMesh.error_stats`'s figures; ``memo`` as there (on one
        thread at a time: the calls that share it run in order)."""
        if self.region:
            # with a region the cached errors count part of the samples: scan it all
            memo = {}
        cap = self.cap
        if memo is None:
            memo = {}
        if memo.get("cap", 0) < cap:
            key = np.full((cap, 3), -1, np.int32)
            sse = np.zeros(cap)
            scnt = np.zeros(cap, np.int32)
            emax = np.full(cap, -1.0)
            if memo:
                old = memo["cap"]
                key[:old] = memo["key"]
                sse[:old] = memo["sse"]
                scnt[:old] = memo["scnt"]
                emax[:old] = memo["emax"]
            memo.update(cap=cap, key=key, sse=sse, scnt=scnt, emax=emax)
        # each cached triangle error is within delta of the evaluator's, so only
        # triangles near the largest can hold the largest (with a region the cached
        # errors count part of the samples: all of them are scanned)
        n, ss, best = _level_stats(self.z, self.ncols, self.TI, self.VI, self.cnt, memo["key"],
                                   memo["sse"], memo["scnt"], memo["emax"], self.terr,
                                   2.0 * self.delta, self.region)
        return {"vertices": int(self.cnt[NVLIVE]), "triangles": int(self.cnt[NLIVE]),
                "max_error": float(best) if n else 0.0,
                "rms_error": float(np.sqrt(ss / n)) if n else 0.0}


class HalfEdgeMesh:
    """One mesh under edit: the arrays the kernels share, and what the passes need.

    ``fixed`` marks vertices no pass may remove and no split may separate (an
    edge whose two ends are fixed is never split; indexed by vertex): the tiled
    meshing fixes tile-border vertices with it. ``bound`` is the error the
    cached triangle errors are exact against (the run's --max-error, else the
    --target-error, else none). Arrays grow through :meth:`ensure`.
    """

    def __init__(self, z: np.ndarray, zs: np.ndarray | None = None, sx: float = 1.0,
                 sy: float = 1.0, bound: float | None = None, cap_v: int = 1024,
                 cap_t: int = 2048):
        rows, cols = z.shape
        if rows * cols >= 2 ** 31:
            raise ValueError(f"a {rows}x{cols} raster is too big for one mesh (2^31 samples); "
                             "mesh it in tiles")
        self.z = np.ascontiguousarray(z, dtype=np.float64).ravel()
        self.zs = self.z if zs is None else np.ascontiguousarray(zs, dtype=np.float64).ravel()
        self.ncols = int(cols)
        self.nrows = int(rows)
        self.delta = scan_delta(self.z)
        self.bound = np.inf if bound is None else float(bound)
        self.sx = float(sx)
        self.sy = float(sy)
        self.VI = np.full((max(16, cap_v), VREC), -1, np.int32)
        self.TI = np.full((max(16, cap_t), TREC), -1, np.int32)
        self.terr = np.zeros(len(self.TI), np.float64)
        self.free = np.zeros(len(self.TI), np.int32)
        self.vid = np.full(rows * cols, -1, np.int32)
        self.fixed = np.zeros(len(self.VI), np.uint8)
        self.cnt = np.zeros(NCOUNT, np.int64)
        self.swap_epoch = 0
        self.removal_epoch = 0

    # -- arrays as the kernels take them
    def mesh_args(self):
        return (self.z, self.zs, self.ncols, self.delta, self.TI, self.terr, self.VI, self.vid,
                self.free, self.cnt)

    def load(self, mesh) -> None:
        """Load a conforming :class:`~heightmesh.gridmesh.GridMesh` (the template mesh)."""
        self.ensure(len(mesh.vertices) + 16, len(mesh.faces) + 16)
        bad = _build(*self.mesh_args(), np.ascontiguousarray(mesh.vertices, dtype=np.int32),
                     np.ascontiguousarray(mesh.faces, dtype=np.int32), self.bound)
        if bad:
            raise RuntimeError(f"template mesh is not conforming: {bad} mismatched half-edges")

    def insert_samples(self, flats, legalize: bool = False) -> np.ndarray:
        """Insert samples (flat indices row * cols + col) as vertices and return
        their vertex ids (-1 for samples outside the mesh); existing vertices are
        returned as they are. With ``legalize`` each insertion is followed by
        Delaunay flips around it, as in the completion."""
        from .completion import insert_samples

        return insert_samples(self, flats, legalize)

    def remove_vertices(self, ids) -> np.ndarray:
        """Remove vertices as the paper's removal pass does (hole filled by the most
        regular triangulation, made constrained Delaunay); returns, per vertex,
        whether it went (a corner or a bend of the domain's boundary cannot)."""
        from .removal import remove_listed

        return remove_listed(self, ids)

    def export(self):
        """The live mesh as a :class:`~heightmesh.gridmesh.GridMesh`, in canonical form
        (vertices in (row, col) order, faces rotated and sorted: what
        :meth:`~heightmesh.gridmesh.GridMesh.canonical` gives)."""
        from .gridmesh import GridMesh

        verts, faces = _export(self.TI, self.VI, self.vid, self.cnt)
        return GridMesh(verts, faces)

    @property
    def triangles(self) -> int:
        return int(self.cnt[NLIVE])

    @property
    def vertices(self) -> int:
        return int(self.cnt[NVLIVE])

    @property
    def slots(self) -> int:
        """Triangle slots in use, live or free (what a pass over the triangles walks)."""
        return int(self.cnt[NT])

    def live(self) -> np.ndarray:
        """Indices of the live triangles."""
        nt = int(self.cnt[NT])
        return np.flatnonzero(self.TI[:nt, TA] >= 0)

    def error_stats(self, memo: dict | None = None) -> dict:
        """The live mesh's max and RMS error over the valid samples it covers (``z``
        as given, regardless of ``zs``), vertices and triangles, without exporting
        it: the figures of each level in the report. ``memo`` (a dict kept between
        calls) holds each triangle's sum of squares, so a call scans only the
        triangles made since the last (the levels' reports cost that, not a pass
        over the whole mesh each). The maximum is the evaluator's, exactly."""
        return self.figures_snapshot(copy=False).figures(memo)

    def figures_snapshot(self, copy: bool = True) -> "FiguresSnapshot":
        """What :meth:`error_stats` reads, copied (``copy``) so that the figures can
        be worked out on another thread while this mesh is edited on."""
        nt = int(self.cnt[NT])
        nv = int(self.cnt[NV])
        take = np.copy if copy else (lambda a: a)
        return FiguresSnapshot(self.z, self.ncols, self.delta, take(self.TI[:nt]),
                               take(self.VI[:nv]), self.cnt.copy(), take(self.terr[:nt]),
                               self.zs is not self.z, len(self.TI))

    def max_error(self) -> float:
        """The largest cached triangle error (exact against ``bound``: see the class)."""
        nt = int(self.cnt[NT])
        live = self.TI[:nt, TA] >= 0
        return float(self.terr[:nt][live].max()) if live.any() else 0.0

    def ensure(self, more_v: int, more_t: int) -> None:
        """Room for ``more_v`` more vertices and ``more_t`` more triangles.

        Capacity grows by half again, never past what a triangulation of the
        samples can use (n vertices, under 2n triangles).
        """
        n = self.vid.shape[0]
        cap_v, cap_t = len(self.VI), len(self.TI)
        need_v = int(self.cnt[NV]) + int(more_v)
        need_t = int(self.cnt[NT]) + max(0, int(more_t) - int(self.cnt[NFREE]))
        if need_v > cap_v:
            # (removed vertices' slots are not reused, so no cap here)
            new_v = max(need_v, cap_v + cap_v // 2)
            self.VI = _extend(self.VI, new_v)
            self.fixed = _extend(self.fixed, new_v)
        new_t = cap_t
        if need_t > cap_t:
            new_t = max(need_t, cap_t + cap_t // 2)
            # a reservation for the worst case may ask for more than can ever live
            new_t = max(cap_t, min(new_t, max(2 * n + 1024, int(self.cnt[NT]) + 64)))
        if new_t > cap_t:
            self.TI = _extend(self.TI, new_t)
            self.terr = _extend(self.terr, new_t)
            self.free = _extend(self.free, new_t)

    def drop_errors(self) -> None:
        """Free the per-slot triangle errors and the free list (12 bytes a slot) when
        only the topology is needed any more: before the export of the final mesh."""
        self.terr = np.zeros(0)
        self.free = np.zeros(0, np.int32)

    def rescan(self, bound: float) -> None:
        """Make the cached errors exact against a new ``bound``."""
        self.bound = float(bound)
        _rescan(*self.mesh_args(), self.bound)

    def new_epoch(self) -> int:
        """Stamp what is made from now on; returns the new epoch."""
        self.cnt[EPOCH] += 1
        return int(self.cnt[EPOCH])


def _extend(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` with room for ``n`` rows. The new rows are zero and untouched (a
    large zeroed block takes no memory until written): every pass reads only
    the first cnt[NT] triangles and cnt[NV] vertices, which make_tri and
    add_vertex write in full, and a new vertex is not fixed."""
    out = np.zeros((n,) + a.shape[1:], a.dtype)
    out[: len(a)] = a
    return out
