"""The paper's mesh operations on a :mod:`heightmesh.tin` state, compiled.

- :func:`split_pass` — edge split of candidate triangles (paper §4.1);
- :func:`swap_pass` — edge swap by xi = alpha*R_theta + (1-alpha)*R_eps (§4.2.1);
- :func:`removal_pass` — vertex removal by the eigenvalues of the normal
  autocorrelation matrix, hole re-triangulated constrained-Delaunay (§4.2.2);
- :func:`complete` — our error-driven completion: insert the worst sample of the
  worst triangle until the bound holds (the guarantee behind ``--max-error``);
- :func:`decimate` — bound-keeping vertex removal, cheapest first, each hole
  re-triangulated by dynamic programming: the most regular triangulation whose
  triangles all keep the bound.

Every operation keeps the mesh conforming; orientation tests are exact.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .tin import (
    NLIVE, NT, NV, NVLIVE, add_vertex, flip, hpush, hremove, insert_sample, kill_tri,
    link, make_tri, min_angle, nxt, orient, prv, quad_convex, quad_vertices, scan_triangle,
    scan_triangle_limit,
    split_edge, update_error, incircle, MAXPOLY,
)

INF = np.inf


# ----------------------------------------------------------------------------
# completion


@njit(cache=True)
def complete(s, bound, max_live, stack):
    """Insert worst samples until every triangle is within bound.

    Returns 0 when done, 1 when the triangle cap stopped it, 2 when the arrays
    need to grow (call again after growing).
    """
    cap_t = s.talive.shape[0]
    cap_v = s.vr.shape[0]
    while s.cnt[3] > 0:
        t = s.heap[0]
        if s.terr[t] <= bound:
            return 0
        if max_live > 0 and s.cnt[NLIVE] + 2 > max_live:
            return 1
        if s.cnt[NT] + 8 >= cap_t or s.cnt[NV] + 2 >= cap_v:
            return 2
        p = insert_sample(s, t, s.tworst[t], True, True, stack)
        if p < 0:
            # cannot happen for a valid state; drop the triangle from the queue
            hremove(s.terr, s.tworst, s.heap, s.hpos, s.cnt, 3, t)
    return 0


# ----------------------------------------------------------------------------
# swap by xi


@njit(cache=True)
def swap_pass(s, alpha, sx, sy, bound, rounds, use_heap, since):
    """Swap every interior edge whose xi exceeds 1; returns the number of swaps.

    R_theta = min angle after / before, R_eps = error before / after (the
    maximum error of the two triangles; 0/0 counts as 1). With ``bound`` >= 0 a
    swap may not push the pair's error above max(bound, error before). Only
    edges with a triangle made at epoch ``since`` or later are looked at: a
    quad nothing touched since the last pass failed the test then and still does.
    """
    total = 0
    for _ in range(rounds):
        nflip = 0
        nt = s.cnt[NT]
        for t in range(nt):
            if s.talive[t] == 0:
                continue
            for k in range(3):
                e = 3 * t + k
                if s.talive[e // 3] == 0:
                    break
                f = s.adj[e]
                if f < 0 or f < e:
                    continue
                u = f // 3
                if s.tstamp[t] < since and s.tstamp[u] < since:
                    continue
                if not quad_convex(s, e):
                    continue
                a, b, c, d = quad_vertices(s, e, f)
                vr = s.vr
                vc = s.vc
                th_b = min(
                    min_angle(vr[a], vc[a], vr[b], vc[b], vr[c], vc[c], sx, sy),
                    min_angle(vr[b], vc[b], vr[a], vc[a], vr[d], vc[d], sx, sy),
                )
                th_a = min(
                    min_angle(vr[c], vc[c], vr[a], vc[a], vr[d], vc[d], sx, sy),
                    min_angle(vr[d], vc[d], vr[b], vc[b], vr[c], vc[c], sx, sy),
                )
                eb = max(s.terr[t], s.terr[u])
                r_th = 10.0 if th_b <= 0.0 else min(th_a / th_b, 10.0)
                # the largest error after the swap that can still give xi > 1:
                # scans stop as soon as they pass it
                need = 1.0 + 1e-9 - alpha * r_th
                if alpha < 1.0:
                    q = need / (1.0 - alpha)  # R_eps must exceed q
                    if q >= 10.0:
                        continue
                    limit = np.inf if q <= 0.0 else eb / q
                else:
                    if need >= 0.0:
                        continue
                    limit = np.inf
                if bound >= 0.0:
                    limit = min(limit, max(bound, eb))
                e1, w1 = scan_triangle_limit(s.z, s.zs, s.ncols, vr[c], vc[c], vr[a], vc[a],
                                             vr[d], vc[d], limit)
                if e1 > limit:
                    continue
                e2, w2 = scan_triangle_limit(s.z, s.zs, s.ncols, vr[d], vc[d], vr[b], vc[b],
                                             vr[c], vc[c], limit)
                if e2 > limit:
                    continue
                ea = max(e1, e2)
                if ea == 0.0:
                    r_eps = 1.0 if eb == 0.0 else 10.0
                else:
                    r_eps = min(eb / ea, 10.0)
                xi = alpha * r_th + (1.0 - alpha) * r_eps
                if xi > 1.0 + 1e-9:
                    flip(s, e, use_heap)
                    nflip += 1
                    break
        total += nflip
        if nflip == 0:
            break
    return total


@njit(cache=True)
def flip_to_lower_error(s, rounds, use_heap, since):
    """Data-dependent swaps (alpha = 0) that strictly lower the pair's max error.

    Lowering the pair's maximum can never break a bound the pair already held.
    Only quads with a triangle made at epoch ``since`` or later are tried.
    """
    total = 0
    for _ in range(rounds):
        nflip = 0
        nt = s.cnt[NT]
        for t in range(nt):
            if s.talive[t] == 0:
                continue
            for k in range(3):
                e = 3 * t + k
                f = s.adj[e]
                if f < 0 or f < e:
                    continue
                u = f // 3
                if s.tstamp[t] < since and s.tstamp[u] < since:
                    continue
                if not quad_convex(s, e):
                    continue
                a, b, c, d = quad_vertices(s, e, f)
                vr = s.vr
                vc = s.vc
                eb = max(s.terr[t], s.terr[u])
                limit = eb * (1.0 - 1e-12)
                e1, w1 = scan_triangle_limit(s.z, s.zs, s.ncols, vr[c], vc[c], vr[a], vc[a],
                                             vr[d], vc[d], limit)
                if e1 >= limit:
                    continue
                e2, w2 = scan_triangle_limit(s.z, s.zs, s.ncols, vr[d], vc[d], vr[b], vc[b],
                                             vr[c], vc[c], limit)
                if max(e1, e2) < limit:
                    flip(s, e, use_heap)
                    nflip += 1
                    break
        total += nflip
        if nflip == 0:
            break
    return total


# ----------------------------------------------------------------------------
# the star of a vertex and hole re-triangulation


@njit(cache=True)
def star(s, v, ring, tris):
    """Collect the link of v in CCW order.

    Returns (k, closed): k ring vertices in ``ring`` (k triangles in ``tris``
    for a closed star, k-1 for an open one). k = -1 when the star is too big or
    the vertex is pinched (its triangles are not one fan).
    """
    e0 = s.vhe[v]
    if e0 < 0 or s.talive[e0 // 3] == 0 or s.tri[e0] != v:
        return -1, False
    # rotate clockwise to a boundary half-edge, if any
    e = e0
    closed = True
    guard = 0
    while True:
        f = s.adj[e]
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
        ring[k] = s.tri[nxt(e)]
        tris[nt] = e // 3
        k += 1
        nt += 1
        p = prv(e)
        f = s.adj[p]
        if f < 0:
            ring[k] = s.tri[p]
            k += 1
            break
        e = f
        if e == start:
            break
    if nt != s.vdeg[v]:
        return -1, False
    return k, closed


@njit(cache=True)
def _tri_ok(vr, vc, ring, k, i, j, l):
    """Triangle (ring[i], ring[j], ring[l]) strictly CCW and free of other ring vertices."""
    a = ring[i]
    b = ring[j]
    c = ring[l]
    if orient(vr[a], vc[a], vr[b], vc[b], vr[c], vc[c]) <= 0:
        return False
    for q in range(k):
        if q == i or q == j or q == l:
            continue
        w = ring[q]
        if w == a or w == b or w == c:
            continue
        if (orient(vr[a], vc[a], vr[b], vc[b], vr[w], vc[w]) >= 0
                and orient(vr[b], vc[b], vr[c], vc[c], vr[w], vc[w]) >= 0
                and orient(vr[c], vc[c], vr[a], vc[a], vr[w], vc[w]) >= 0):
            return False
    return True


@njit(cache=True)
def triangulate_hole(s, ring, k, mode, sx, sy, cost, choice, limit=np.inf):
    """Best triangulation of the polygon ring[0..k-1] (CCW) by dynamic programming.

    mode 0: minimise the maximum vertical error (the cost of a removal);
    mode 1: maximise the minimum angle (the criterion constrained Delaunay
    optimises; the result is then made locally Delaunay by flips);
    mode 2: maximise the minimum angle among triangles within ``limit``
    (bound-keeping removal: the most regular hole that keeps the bound).
    Returns the optimal max cost (inf if no valid triangulation). In modes 0
    and 2 a triangle above ``limit`` is never used (and its scan stops early).
    """
    vr = s.vr
    vc = s.vc
    for i in range(k):
        for j in range(k):
            cost[i, j] = INF
            choice[i, j] = -1
    for i in range(k - 1):
        cost[i, i + 1] = -INF
    for gap in range(2, k):
        for i in range(0, k - gap):
            j = i + gap
            best = INF
            bl = -1
            for l in range(i + 1, j):
                sub = max(cost[i, l], cost[l, j])
                if sub >= best:
                    continue
                if not _tri_ok(vr, vc, ring, k, i, l, j):
                    continue
                a = ring[i]
                b = ring[l]
                c = ring[j]
                if mode == 0:
                    tc, w = scan_triangle_limit(s.z, s.zs, s.ncols, vr[a], vc[a], vr[b], vc[b],
                                                vr[c], vc[c], limit)
                    if tc > limit:
                        continue
                elif mode == 2:
                    tc, w = scan_triangle_limit(s.z, s.zs, s.ncols, vr[a], vc[a], vr[b], vc[b],
                                                vr[c], vc[c], limit)
                    if tc > limit:
                        continue
                    tc = -min_angle(vr[a], vc[a], vr[b], vc[b], vr[c], vc[c], sx, sy)
                else:
                    tc = -min_angle(vr[a], vc[a], vr[b], vc[b], vr[c], vc[c], sx, sy)
                m = max(sub, tc)
                if m < best:
                    best = m
                    bl = l
            cost[i, j] = best
            choice[i, j] = bl
    return cost[0, k - 1]


@njit(cache=True)
def _emit(choice, i, j, out, n):
    # iterative traversal of the DP choice table
    stack_i = np.empty(64, np.int64)
    stack_j = np.empty(64, np.int64)
    sp = 0
    stack_i[sp] = i
    stack_j[sp] = j
    sp += 1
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


@njit(cache=True)
def removable_star(s, v, ring, k, closed):
    """Whether v's star (ring from :func:`star`) may be emptied without
    changing the domain: a boundary vertex only where the boundary runs
    straight through it, strictly between its two boundary neighbours; a
    closed ring that visits a vertex twice (an invalid state) never."""
    vr = s.vr
    vc = s.vc
    if not closed:
        a = ring[k - 1]
        b = ring[0]
        if orient(vr[a], vc[a], vr[v], vc[v], vr[b], vc[b]) != 0:
            return False
        return (vc[a] - vc[v]) * (vc[b] - vc[v]) + (vr[a] - vr[v]) * (vr[b] - vr[v]) < 0
    for i in range(k):
        for j in range(i + 1, k):
            if ring[i] == ring[j]:
                return False
    return True


@njit(cache=True)
def remove_vertex(s, v, bound, mode, sx, sy, use_heap, ring, tris, cost, choice, out, dmap):
    """Remove v and re-triangulate its hole; returns True when done.

    Interior vertices always qualify; a boundary vertex only where the boundary
    runs straight through it, so the domain never changes. With bound >= 0 the
    new triangles must all be within bound.
    """
    k, closed = star(s, v, ring, tris)
    if k < 3:
        return False
    vr = s.vr
    vc = s.vc
    ntri_old = k if closed else k - 1
    if not removable_star(s, v, ring, k, closed):
        return False
    best = triangulate_hole(s, ring, k, mode, sx, sy, cost, choice,
                            bound if (mode != 1 and bound >= 0.0) else np.inf)
    if best == INF:
        return False
    if mode == 0 and bound >= 0.0 and best > bound:
        return False
    n = _emit(choice, 0, k - 1, out, 0)
    if mode == 1 and bound >= 0.0:
        for q in range(n):
            a = ring[out[q, 0]]
            b = ring[out[q, 1]]
            c = ring[out[q, 2]]
            ev, w = scan_triangle(s.z, s.zs, s.ncols, vr[a], vc[a], vr[b], vc[b], vr[c], vc[c])
            if ev > bound:
                return False
    # outer twins of the ring edges ring[i] -> ring[i+1]
    outer = np.empty(MAXPOLY, np.int64)
    for q in range(ntri_old):
        t = tris[q]
        # the half-edge of t not touching v
        for kk in range(3):
            e = 3 * t + kk
            if s.tri[e] != v and s.tri[nxt(e)] != v:
                outer[q] = s.adj[e]
    for q in range(ntri_old):
        kill_tri(s, tris[q])
    s.vid[vr[v] * s.ncols + vc[v]] = -1
    s.vhe[v] = -1
    s.cnt[NVLIVE] -= 1
    for i in range(k):
        for j in range(k):
            dmap[i, j] = -1
    newt = np.empty(MAXPOLY, np.int64)
    for q in range(n):
        i = out[q, 0]
        l = out[q, 1]
        j = out[q, 2]
        t = make_tri(s, ring[i], ring[l], ring[j])
        newt[q] = t
        # edges i->l, l->j, j->i
        for kk in range(3):
            if kk == 0:
                p0, p1 = i, l
            elif kk == 1:
                p0, p1 = l, j
            else:
                p0, p1 = j, i
            e = 3 * t + kk
            if p1 == p0 + 1:
                link(s, e, outer[p0])
            elif p0 == k - 1 and p1 == 0:
                if closed:
                    link(s, e, outer[k - 1])
                else:
                    s.adj[e] = -1
            else:
                dmap[p0, p1] = e
                f = dmap[p1, p0]
                if f >= 0:
                    link(s, e, f)
    for q in range(n):
        update_error(s, newt[q], use_heap)
    if mode == 1 and bound < 0.0:
        _delaunay_hole(s, ring, k, dmap, use_heap)
    return True


@njit(cache=True)
def find_halfedge(s, a, b):
    """The half-edge a->b, or -1 (rotates around a in both directions)."""
    e0 = s.vhe[a]
    if e0 < 0:
        return -1
    e = e0
    for _ in range(4 * MAXPOLY):
        if s.tri[nxt(e)] == b:
            return e
        f = s.adj[prv(e)]
        if f < 0:
            break
        e = f
        if e == e0:
            return -1
    e = e0
    for _ in range(4 * MAXPOLY):
        f = s.adj[e]
        if f < 0:
            return -1
        e = nxt(f)
        if e == e0:
            return -1
        if s.tri[nxt(e)] == b:
            return e
    return -1


@njit(cache=True)
def _delaunay_hole(s, ring, k, dmap, use_heap):
    """Lawson flips on the hole's own diagonals until each is locally Delaunay.

    Flips stay inside the hole (its boundary edges are constraints), so the
    result is the constrained Delaunay triangulation of the hole. Diagonals are
    kept as vertex pairs because a flip renumbers half-edges.
    """
    da = np.empty(2 * MAXPOLY, np.int64)
    db = np.empty(2 * MAXPOLY, np.int64)
    nd = 0
    for i in range(k):
        for j in range(i + 1, k):
            if dmap[i, j] >= 0:
                da[nd] = ring[i]
                db[nd] = ring[j]
                nd += 1
    vr = s.vr
    vc = s.vc
    for _ in range(4 * k):
        changed = False
        for q in range(nd):
            e = find_halfedge(s, da[q], db[q])
            if e < 0:
                continue
            f = s.adj[e]
            if f < 0:
                continue
            a, b, c, d = quad_vertices(s, e, f)
            if incircle(vr[a], vc[a], vr[b], vc[b], vr[c], vc[c], vr[d], vc[d]) > 1e-9 and quad_convex(s, e):
                flip(s, e, use_heap)
                da[q] = c
                db[q] = d
                changed = True
        if not changed:
            break


# ----------------------------------------------------------------------------
# the paper's vertex removal


@njit(cache=True)
def _normal(s, t, sx, sy):
    a = s.tri[3 * t]
    b = s.tri[3 * t + 1]
    c = s.tri[3 * t + 2]
    vr = s.vr
    vc = s.vc
    z = s.z
    nc = s.ncols
    ax = vc[a] * sx
    ay = -vr[a] * sy
    az = z[vr[a] * nc + vc[a]]
    ux = vc[b] * sx - ax
    uy = -vr[b] * sy - ay
    uz = z[vr[b] * nc + vc[b]] - az
    wx = vc[c] * sx - ax
    wy = -vr[c] * sy - ay
    wz = z[vr[c] * nc + vc[c]] - az
    nx = uy * wz - uz * wy
    ny = uz * wx - ux * wz
    nz = ux * wy - uy * wx
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    if ln == 0.0:
        return 0.0, 0.0, 1.0
    return nx / ln, ny / ln, nz / ln


@njit(cache=True)
def sym3_eigvals(a00, a01, a02, a11, a12, a22):
    """Eigenvalues (ascending) of a symmetric 3x3 matrix, closed form."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-300:
        e = np.sort(np.array([a00, a11, a22]))
        return e[0], e[1], e[2]
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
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


@njit(cache=True)
def normal_eigvals(s, v, sx, sy, ring, tris):
    """The two smaller eigenvalues of R(v) = (1/k) sum n n^T over v's triangles."""
    k, closed = star(s, v, ring, tris)
    if k < 3:
        return INF, INF
    nt = k if closed else k - 1
    r00 = r01 = r02 = r11 = r12 = r22 = 0.0
    for q in range(nt):
        nx, ny, nz = _normal(s, tris[q], sx, sy)
        r00 += nx * nx
        r01 += nx * ny
        r02 += nx * nz
        r11 += ny * ny
        r12 += ny * nz
        r22 += nz * nz
    e0, e1, e2 = sym3_eigvals(r00 / nt, r01 / nt, r02 / nt, r11 / nt, r12 / nt, r22 / nt)
    return e0, e1


@njit(cache=True)
def removal_pass(s, delta_lambda, bound, sx, sy, use_heap, protect):
    """Remove every vertex whose two smaller normal eigenvalues are below delta_lambda."""
    ring = np.empty(MAXPOLY, np.int64)
    tris = np.empty(MAXPOLY, np.int64)
    cost = np.empty((MAXPOLY, MAXPOLY), np.float64)
    choice = np.empty((MAXPOLY, MAXPOLY), np.int64)
    out = np.empty((MAXPOLY, 3), np.int64)
    dmap = np.empty((MAXPOLY, MAXPOLY), np.int64)
    removed = 0
    nv = s.cnt[NV]
    for v in range(nv):
        if s.vhe[v] < 0 or protect[v]:
            continue
        l0, l1 = normal_eigvals(s, v, sx, sy, ring, tris)
        if l0 < delta_lambda and l1 < delta_lambda:
            if remove_vertex(s, v, bound, 1, sx, sy, use_heap, ring, tris, cost, choice, out, dmap):
                removed += 1
    return removed


# ----------------------------------------------------------------------------
# bound-keeping decimation


@njit(cache=True)
def _removal_cost(s, v, ring, tris, cost, choice, limit):
    k, closed = star(s, v, ring, tris)
    if k < 3:
        return INF
    vr = s.vr
    vc = s.vc
    # cheap test first: whatever triangle covers v after the removal, its
    # height there lies between the ring's lowest and highest vertex
    zv = s.zs[vr[v] * s.ncols + vc[v]]
    if zv == zv:
        zlo = INF
        zhi = -INF
        for q in range(k):
            zq = s.z[vr[ring[q]] * s.ncols + vc[ring[q]]]
            zlo = min(zlo, zq)
            zhi = max(zhi, zq)
        if zv - zhi > limit or zlo - zv > limit:
            return INF
    if not removable_star(s, v, ring, k, closed):
        return INF
    return triangulate_hole(s, ring, k, 0, 1.0, 1.0, cost, choice, limit)


@njit(cache=True)
def decimate(s, bound, protect, use_heap, since, sx=1.0, sy=1.0, max_live=0, hole_mode=2):
    """Greedy bound-keeping vertex removal: the vertex whose hole can be filled
    with the smallest maximum error goes first; its neighbours are re-costed.

    The hole itself gets the most regular triangulation among those within the
    bound (largest smallest angle), not the one of smallest error: measured at
    alpha 0.7 on Crater Lake, Fuji and fBm at ten bounds, fewer slivers in every
    case and fewer triangles in nine (docs/method.md).

    Only vertices of triangles made at epoch ``since`` or later are candidates
    at the start (0: all): elsewhere nothing changed since the last pass.

    ``max_live`` > 0 stops once at most that many triangles are left
    (``--max-triangles``: then ``bound`` is inf and ``hole_mode`` 0, so each
    removal is the one that raises the error least).
    """
    nv = s.cnt[NV]
    ring = np.empty(MAXPOLY, np.int64)
    tris = np.empty(MAXPOLY, np.int64)
    cost = np.empty((MAXPOLY, MAXPOLY), np.float64)
    choice = np.empty((MAXPOLY, MAXPOLY), np.int64)
    out = np.empty((MAXPOLY, 3), np.int64)
    dmap = np.empty((MAXPOLY, MAXPOLY), np.int64)
    key = np.full(nv, -INF)  # max-heap on -cost
    tie = np.arange(nv).astype(np.int64)
    heap = np.zeros(nv, np.int32)
    pos = np.full(nv, -1, np.int32)
    hc = np.zeros(1, np.int64)
    touched = np.zeros(nv, np.uint8)
    for t in range(s.cnt[NT]):
        if s.talive[t] and s.tstamp[t] >= since:
            touched[s.tri[3 * t]] = 1
            touched[s.tri[3 * t + 1]] = 1
            touched[s.tri[3 * t + 2]] = 1
    for v in range(nv):
        if s.vhe[v] < 0 or protect[v] or touched[v] == 0:
            continue
        c = _removal_cost(s, v, ring, tris, cost, choice, bound)
        if c <= bound and c < INF:
            key[v] = -c
            hpush(key, tie, heap, pos, hc, 0, v)
    removed = 0
    nbr = np.empty(MAXPOLY, np.int64)
    dirty = np.zeros(nv, np.uint8)
    while hc[0] > 0:
        if max_live > 0 and s.cnt[NLIVE] <= max_live:
            break
        v = heap[0]
        hremove(key, tie, heap, pos, hc, 0, v)
        if dirty[v]:
            # its star changed since it was costed: cost it again, queue it again
            dirty[v] = 0
            c = _removal_cost(s, v, ring, tris, cost, choice, bound)
            if c <= bound and c < INF:
                key[v] = -c
                hpush(key, tie, heap, pos, hc, 0, v)
            continue
        k, closed = star(s, v, ring, tris)
        if k < 3:
            continue
        for q in range(k):
            nbr[q] = ring[q]
        if remove_vertex(s, v, bound, hole_mode, sx, sy, use_heap, ring, tris, cost, choice, out, dmap):
            removed += 1
            for q in range(k):
                w = nbr[q]
                if protect[w] or s.vhe[w] < 0:
                    continue
                if pos[w] >= 0:
                    dirty[w] = 1
                else:
                    # not queued (it was too costly): its new star may allow it
                    c = _removal_cost(s, w, ring, tris, cost, choice, bound)
                    if c <= bound and c < INF:
                        key[w] = -c
                        hpush(key, tie, heap, pos, hc, 0, w)
    return removed


# ----------------------------------------------------------------------------
# the paper's edge split driven by detail energy


@njit(cache=True)
def _gcd(a, b):
    a = abs(a)
    b = abs(b)
    while b:
        a, b = b, a % b
    return a


@njit(cache=True)
def split_point(s, e):
    """The sample on half-edge e where a split goes, or -1 if it has none inside.

    Our reading of the paper's orientation-guided split: among the samples
    strictly inside the edge, the one whose height departs most from the
    straight edge (where a discontinuity crosses it); the midpoint sample when
    the edge is straight in the data.
    """
    a = s.tri[e]
    b = s.tri[nxt(e)]
    ra = s.vr[a]
    ca = s.vc[a]
    dr = s.vr[b] - ra
    dc = s.vc[b] - ca
    g = _gcd(dr, dc)
    if g < 2:
        return -1
    sr = dr // g
    sc = dc // g
    za = s.z[ra * s.ncols + ca]
    zb = s.z[s.vr[b] * s.ncols + s.vc[b]]
    mid = g // 2
    best = -1.0
    bk = mid
    for kk in range(1, g):
        zz = s.z[(ra + kk * sr) * s.ncols + ca + kk * sc]
        if zz != zz:
            return -1
        dev = abs(zz - (za + (zb - za) * kk / g))
        # prefer the midpoint on ties so straight data splits in the middle
        if dev > best + 1e-12 or (abs(dev - best) <= 1e-12 and abs(kk - mid) < abs(bk - mid)):
            best = dev
            bk = kk
    return (ra + bk * sr) * s.ncols + ca + bk * sc


@njit(cache=True)
def split_pass(s, energy, dominant, scale, delta_d, region, err_gate, use_heap, stack):
    """One round of the paper's edge split at one level.

    A triangle is active when sqrt(e) at the level-m square containing its
    centre of mass exceeds delta_d. It splits the common edge of its valid pair
    (a neighbour with the same dominant coefficient; the longest such edge),
    else its longest edge; the partner across the edge (a passive triangle)
    splits with it, which keeps the mesh conforming. An active triangle none
    of whose edges has a sample inside splits at its worst sample instead.
    With an error criterion (``err_gate`` >= 0) a triangle already within it
    is not active: the criterion is met there, whatever the detail energy.
    A triangle takes part in at most one split per round. Returns the number
    of splits.
    """
    ny, nx = energy.shape
    nt = s.cnt[NT]
    used = np.zeros(s.talive.shape[0], np.uint8)
    act = np.zeros(nt, np.uint8)
    dom = np.zeros(nt, np.int8)
    nc = s.ncols
    for t in range(nt):
        if s.talive[t] == 0:
            continue
        a = s.tri[3 * t]
        b = s.tri[3 * t + 1]
        c = s.tri[3 * t + 2]
        br = (s.vr[a] + s.vr[b] + s.vr[c]) / 3.0
        bc = (s.vc[a] + s.vc[b] + s.vc[c]) / 3.0
        j = min(ny - 1, max(0, int(np.floor(br / scale))))
        i = min(nx - 1, max(0, int(np.floor(bc / scale))))
        dom[t] = dominant[j, i]
        if energy[j, i] > delta_d and (err_gate < 0.0 or s.terr[t] > err_gate):
            rr = int(np.floor(br + 0.5))
            cc = int(np.floor(bc + 0.5))
            if region[rr * nc + cc]:
                act[t] = 1
    # choose edges
    chosen = np.full(nt, -1, np.int64)
    for t in range(nt):
        if act[t] == 0 or used[t]:
            continue
        best_e = -1
        best_len = -1.0
        best_valid = False
        splittable = False
        for k in range(3):
            e = 3 * t + k
            f = s.adj[e]
            a = s.tri[e]
            b = s.tri[nxt(e)]
            ln = float((s.vr[a] - s.vr[b]) ** 2 + (s.vc[a] - s.vc[b]) ** 2)
            if _gcd(s.vr[b] - s.vr[a], s.vc[b] - s.vc[a]) < 2:
                continue
            splittable = True
            if f >= 0 and used[f // 3]:
                continue
            valid = f >= 0 and dom[t] != 0 and f // 3 < nt and dom[f // 3] == dom[t]
            if (valid and not best_valid) or (valid == best_valid and ln > best_len):
                best_e = e
                best_len = ln
                best_valid = valid
        if best_e < 0:
            if not splittable and s.tworst[t] >= 0 and s.terr[t] > 0.0:
                # no edge has a sample inside (common on a grid): our choice is
                # to split the triangle at its worst sample instead (1 -> 3)
                used[t] = 1
                chosen[t] = -2
            continue
        used[t] = 1
        f = s.adj[best_e]
        if f >= 0:
            used[f // 3] = 1
        chosen[t] = best_e
    nsplit = 0
    cap_t = s.talive.shape[0]
    cap_v = s.vr.shape[0]
    for t in range(nt):
        e = chosen[t]
        if e == -1:
            continue
        if s.cnt[NT] + 4 >= cap_t or s.cnt[NV] + 1 >= cap_v:
            return -1 - nsplit
        if e == -2:
            if insert_sample(s, t, s.tworst[t], use_heap, False, stack) >= 0:
                nsplit += 1
            continue
        p = split_point(s, e)
        if p < 0:
            continue
        r = p // nc
        c = p - r * nc
        v = add_vertex(s, r, c)
        split_edge(s, e, v, use_heap, False, stack)
        nsplit += 1
    return nsplit
