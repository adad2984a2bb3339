"""Edge split driven by detail energy: Γ̂_{m+1} → Γ_m (paper §4.1).

A triangle is a candidate where the detail energy of level m+1 under it exceeds
δd; it splits the common edge of its valid pair (the neighbour with the same
dominant coefficient), else its longest edge. docs/method.md §3 gives the
choices where the paper is vague (the split point, triangles with no sample
inside an edge).
"""
from __future__ import annotations

import numpy as np
from .jit import helper, kernel

from .halfedge import (
    NT, TA, TWORST, VC, VR, add_vertex, locate, nxt, org, set_error, smallest_angle,
    split_edge, split_triangle, twin,
)

NO_SPLIT, WORST_SAMPLE = -1, -2  # a triangle's choice, besides one of its half-edges


@helper
def _gcd(a, b):
    a = abs(a)
    b = abs(b)
    while b:
        a, b = b, a % b
    return a


@helper
def split_point(z, ncols, TI, VI, e):
    """The sample on half-edge e where a split goes, or -1 if it has none inside.

    Our reading of the paper's orientation-guided split: among the samples
    strictly inside the edge, the one whose height departs most from the
    straight edge (where a discontinuity crosses it); the midpoint sample when
    the edge is straight in the data.
    """
    a = org(TI, e)
    b = org(TI, nxt(e))
    ra = np.int64(VI[a, VR])
    ca = np.int64(VI[a, VC])
    dr = VI[b, VR] - ra
    dc = VI[b, VC] - ca
    g = _gcd(dr, dc)
    if g < 2:
        return -1
    sr = dr // g
    sc = dc // g
    za = z[ra * ncols + ca]
    zb = z[VI[b, VR] * ncols + VI[b, VC]]
    mid = g // 2
    best = -1.0
    bk = mid
    for kk in range(1, g):
        zz = z[(ra + kk * sr) * ncols + ca + kk * sc]
        if zz != zz:
            return -1
        dev = abs(zz - (za + (zb - za) * kk / g))
        # prefer the midpoint on ties so straight data splits in the middle
        if dev > best + 1e-12 or (abs(dev - best) <= 1e-12 and abs(kk - mid) < abs(bk - mid)):
            best = dev
            bk = kk
    return (ra + bk * sr) * ncols + ca + bk * sc


@kernel
def _split_pass(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, energy, dominant, scale,
                delta_d, region, err_gate, bound, fixed, chosen, sx, sy, made, angles, apply):
    """One round of the paper's edge split at one level; returns the number of splits.

    A triangle is active when sqrt(e) at the level-m square containing its
    centre of mass exceeds delta_d. It splits the common edge of its valid pair
    (a neighbour with the same dominant coefficient; the longest such edge),
    else its longest edge; the partner across the edge (a passive triangle)
    splits with it, which keeps the mesh conforming. An active triangle none
    of whose edges has a sample inside splits at its worst sample instead.
    With an error criterion (``err_gate`` >= 0) a triangle already within it
    is not active: the criterion is met there, whatever the detail energy.
    A triangle takes part in at most one split per round; an edge between two
    ``fixed`` vertices is never split. Called twice: first (``apply`` False)
    it writes each triangle's choice into ``chosen`` and returns (how many
    splits it chose, 0), so the caller can make room (one vertex and two
    triangles each); then it makes them and returns (how many it made, how many
    triangles they made), those listed first in ``made`` and scanned
    (:func:`_scan_made`).
    """
    nt = chosen.shape[0]
    if apply:
        nsplit, m = _apply(z, ncols, TI, VI, vid, free, cnt, chosen, made)
        _scan_made(z, zs, ncols, delta, TI, terr, VI, made, m, bound, sx, sy, angles)
        return nsplit, m
    ny, nx = energy.shape
    used = np.zeros(nt, np.uint8)
    act = np.zeros(nt, np.uint8)
    dom = np.zeros(nt, np.int8)
    for t in range(nt):
        if TI[t, TA] < 0:
            continue
        a = TI[t, 0]
        b = TI[t, 1]
        c = TI[t, 2]
        br = (VI[a, VR] + VI[b, VR] + VI[c, VR]) / 3.0
        bc = (VI[a, VC] + VI[b, VC] + VI[c, VC]) / 3.0
        j = min(ny - 1, max(0, int(np.floor(br / scale))))
        i = min(nx - 1, max(0, int(np.floor(bc / scale))))
        dom[t] = dominant[j, i]
        if energy[j, i] > delta_d and (err_gate < 0.0 or terr[t] > err_gate):
            rr = int(np.floor(br + 0.5))
            cc = int(np.floor(bc + 0.5))
            if region[rr * ncols + cc]:
                act[t] = 1
    nchosen = 0
    for t in range(nt):
        chosen[t] = NO_SPLIT
    for t in range(nt):
        if act[t] == 0 or used[t]:
            continue
        best_e = -1
        best_len = -1
        best_valid = False
        splittable = False
        for k in range(3):
            e = 4 * t + k
            f = twin(TI, e)
            a = TI[t, k]
            b = TI[t, (k + 1) % 3]
            dr = VI[a, VR] - VI[b, VR]
            dc = VI[a, VC] - VI[b, VC]
            if _gcd(dr, dc) < 2 or (fixed[a] and fixed[b]):
                continue  # no sample inside, or between two fixed vertices: stays whole
            splittable = True
            if f >= 0 and used[f >> 2]:
                continue
            ln = np.int64(dr) * dr + np.int64(dc) * dc
            valid = f >= 0 and dom[t] != 0 and f >> 2 < nt and dom[f >> 2] == dom[t]
            if (valid and not best_valid) or (valid == best_valid and ln > best_len):
                best_e = e
                best_len = ln
                best_valid = valid
        if best_e < 0:
            if not splittable and TI[t, TWORST] >= 0 and terr[t] > 0.0:
                # no edge has a sample inside (common on a grid): our choice is
                # to split the triangle at its worst sample instead (1 -> 3)
                used[t] = 1
                chosen[t] = WORST_SAMPLE
                nchosen += 1
            continue
        used[t] = 1
        f = twin(TI, best_e)
        if f >= 0:
            used[f >> 2] = 1
        chosen[t] = best_e
        nchosen += 1
    return nchosen, 0


@helper
def _apply(z, ncols, TI, VI, vid, free, cnt, chosen, made):
    """The splits :func:`_split_pass` chose: (how many were made, how many
    triangles they made). The new triangles go into ``made`` unscanned: a triangle
    a split makes is not touched again in the pass (each split replaces its own
    pair), so its error does not depend on when it is scanned."""
    nsplit = 0
    n = 0
    for t in range(chosen.shape[0]):
        e = chosen[t]
        if e == NO_SPLIT:
            continue
        if e == WORST_SAMPLE:
            p = TI[t, TWORST]
            r = p // ncols
            c = p - r * ncols
            k, on = locate(TI, VI, t, r, c)
            if on != 0 or vid[p] >= 0:
                continue
            v = add_vertex(VI, vid, cnt, ncols, r, c)
            t0, t1, t2 = split_triangle(TI, VI, free, cnt, t, v)
            made[n] = t0
            made[n + 1] = t1
            made[n + 2] = t2
            n += 3
            nsplit += 1
            continue
        p = split_point(z, ncols, TI, VI, e)
        if p < 0:
            continue
        r = p // ncols
        v = add_vertex(VI, vid, cnt, ncols, r, p - r * ncols)
        t0, t1, t2, t3 = split_edge(TI, VI, free, cnt, e, v)
        made[n] = t0
        made[n + 1] = t1
        n += 2
        if t2 >= 0:
            made[n] = t2
            made[n + 1] = t3
            n += 2
        nsplit += 1
    return nsplit, n


@helper
def _scan_made(z, zs, ncols, delta, TI, terr, VI, made, m, bound, sx, sy, angles):
    """Scan the first ``m`` triangles of ``made`` and cache their errors; with
    ``angles`` (not empty), their smallest angles too, for the swap pass that
    follows (:func:`~heightmesh.swap.swap`'s ``known``). Taken together after the
    splits: the angles then added about 2 ms to crater 0.945 m's split rounds,
    against 5 ms worked out one split at a time (and saved 3 ms of its swaps)."""
    for i in range(m):
        t = made[i]
        set_error(z, zs, ncols, delta, TI, terr, VI, t, bound)
        if angles.shape[0] > 0:
            angles[i] = smallest_angle(TI, VI, t, sx, sy)


def split_round(hm, energy, dominant, scale, delta_d, region_flat, err_gate=-1.0,
                angles=False):
    """One split pass over ``hm`` (a :class:`~heightmesh.halfedge.HalfEdgeMesh`);
    returns the number of splits, or with ``angles`` (splits, the triangles made,
    their smallest angles) for a swap pass made right after
    (:func:`~heightmesh.swap.swap`'s ``known``: the pass then need not work them out)."""
    chosen = np.empty(int(hm.cnt[NT]), np.int32)
    args = (energy, dominant, float(scale), float(delta_d), region_flat, float(err_gate),
            hm.bound, hm.fixed, chosen, hm.sx, hm.sy)
    made = np.empty(0, np.int32)
    ang = np.empty(0)
    n = int(_split_pass(*hm.mesh_args(), *args, made, ang, False)[0])
    if n == 0:
        return (0, made, ang) if angles else 0
    # each split adds one vertex and at most two triangles
    hm.ensure(n + 16, 2 * n + 16)
    made = np.empty(4 * n, np.int32)
    ang = np.empty(4 * n if angles else 0)
    n, m = (int(x) for x in _split_pass(*hm.mesh_args(), *args, made, ang, True))
    if not angles:
        return n
    return n, made[:m], ang[:m]
