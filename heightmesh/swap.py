"""Edge swap by ξ = αR_θ + (1−α)R_ε (paper §4.2.1), and the error-lowering
swaps of the clean-up.

R_θ compares the smallest angle after and before the swap, R_ε the error
before and after; a swap is made where ξ > 1. Under a bound, a swap may not
raise the pair's error above the bound (docs/method.md §3).
"""
from __future__ import annotations

import numpy as np
from .jit import helper, kernel

from .geometry import exact_error_at, max_cos, orient, scan_until
from .halfedge import (
    EPOCH, NT, TA, TADJ, TSTAMP, TWORST, VC, VR, flip, nxt, org, prv, smallest_angle, twin,
)

XI_EPS = 1e-9  # xi must pass 1 by this much: a swap and its reverse never both pass
RATIO_CAP = 10.0  # neither ratio of xi may drown the other


@helper
def _scan2(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, rd, cd, hbound, stop):
    """Errors of the two triangles (c, a, d) and (d, b, c) a swap would make;
    the second is not scanned when the first is above ``stop``. Each scan stops
    once it is above ``stop`` (below it the errors are :func:`scan`'s, to the bit)."""
    e1, w1 = scan_until(z, zs, ncols, delta, rc, cc, ra, ca, rd, cd, hbound, stop)
    if e1 > stop:
        return e1, w1, e1, w1
    e2, w2 = scan_until(z, zs, ncols, delta, rd, cd, rb, cb, rc, cc, hbound, stop)
    return e1, w1, e2, w2


@helper
def _probe(z, zs, ncols, ra, ca, rb, cb, rc, cc, rd, cd, p):
    """The evaluator's error at flat sample ``p`` once the quad is swapped, under
    whichever of (c, a, d) and (d, b, c) holds it (-1 when neither does)."""
    if p < 0:
        return -1.0
    pr = p // ncols
    pc = p - pr * ncols
    if orient(rc, cc, rd, cd, pr, pc) <= 0:  # a's side of the new diagonal c-d
        return exact_error_at(z, zs, ncols, rc, cc, ra, ca, rd, cd, pr, pc)
    return exact_error_at(z, zs, ncols, rd, cd, rb, cb, rc, cc, pr, pc)


@helper
def _probe_pair(z, zs, ncols, TI, terr, t, u, ra, ca, rb, cb, rc, cc, rd, cd, hi):
    """A lower bound of the swapped pair's error: its exact error at the worst
    sample of t and of u (the worse triangle's first; the second is not looked
    at once the first is above ``hi``). Two samples instead of the pair's."""
    if terr[t] >= terr[u]:
        p, q = TI[t, TWORST], TI[u, TWORST]
    else:
        p, q = TI[u, TWORST], TI[t, TWORST]
    e = _probe(z, zs, ncols, ra, ca, rb, cb, rc, cc, rd, cd, p)
    if e > hi:
        return e
    return max(e, _probe(z, zs, ncols, ra, ca, rb, cb, rc, cc, rd, cd, q))


@helper
def _flip_scanned(TI, terr, VI, free, cnt, e, e1, w1, e2, w2):
    """Flip half-edge e whose new triangles were scanned already; returns them."""
    g = flip(TI, VI, free, cnt, e)
    t1 = g >> 2
    t2 = twin(TI, g) >> 2
    terr[t1] = e1
    TI[t1, TWORST] = w1
    terr[t2] = e2
    TI[t2, TWORST] = w2
    return t1, t2


@helper
def _angle(TI, VI, ang, t, sx, sy):
    """Triangle t's smallest angle, through the pass's cache."""
    if ang[t] < 0.0:
        ang[t] = smallest_angle(TI, VI, t, sx, sy)
    return ang[t]


@helper
def _mark(TI, sweep, t, rnd):
    """Triangle t and its neighbours are swept in round ``rnd`` (and before)."""
    sweep[t] = rnd
    for k in range(3):
        f = TI[t, TADJ + k]
        if f >= 0:
            sweep[f >> 2] = rnd


@helper
def _mark_stamped(TI, nt, since, sweep):
    """The triangles of the first round's sweep: those with an edge a triangle
    made at epoch ``since`` or later has (the rest are never looked at)."""
    for t in range(nt):
        if TI[t, TA] >= 0 and TI[t, TSTAMP] >= since:
            _mark(TI, sweep, t, 0)


@helper(inline="always")
def _untouched(made, t, u, last):
    """True when neither t nor u was made after step ``last`` of this pass (the
    step at which the previous round looked at t): the quad's test gave no swap
    then and, its triangles the same, gives none now."""
    return last >= 0 and made[t] < last and made[u] < last


XI, LOWER = 0, 1  # what a swap pass swaps by


@kernel
def _swap_pass(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, alpha, sx, sy, bound, rounds,
               since, hbound, kind, gained, known_t, known_ang):
    """Swap every interior edge whose test passes; returns the number of swaps.

    XI: xi = alpha R_theta + (1 - alpha) R_eps > 1, R_theta = min angle after /
    before, R_eps = error before / after (the maximum error of the two
    triangles; 0/0 counts as 1). With ``bound`` >= 0 a swap may not push the
    pair's error above max(bound, error before). LOWER: data-dependent swaps
    (alpha = 0) that strictly lower the pair's max error, which can never break
    a bound the pair already held.

    Only edges with a triangle made at epoch ``since`` or later are looked at: a
    quad nothing touched since the last pass failed the test then and still
    does; for the same reason a later round looks only at quads with a
    triangle made since the previous round looked at them. Edges are visited
    in triangle order, each from its lower half-edge, a flip ending the visit
    of its triangle. ``gained`` (by vertex; empty for none) gets a 1 at both ends
    of every new diagonal: the vertices whose ring a flip added a vertex to.
    ``known_t``, ``known_ang``: triangles whose smallest angles are known already
    (a split round's, worked out with its scans), and those angles.
    """
    nt = cnt[NT]  # a flip takes the two slots the free list just got back: nt stays
    # the step (round * (nt + 1) + triangle swept) at which this pass made each
    # triangle, -1 before it
    made = np.full(nt, -1, np.int64)
    # the last round in which each triangle is swept (-1: never); a superset of
    # the triangles with an edge the test may be made on
    sweep = np.full(nt, -1, np.int32)
    _mark_stamped(TI, nt, since, sweep)
    ang = np.full(nt if kind == XI else 0, -1.0)  # each triangle's smallest angle, once known
    if kind == XI:
        for i in range(known_t.shape[0]):
            ang[known_t[i]] = known_ang[i]
    total = 0
    for rnd in range(rounds):
        nflip = 0
        for t in range(nt):
            if sweep[t] < rnd or TI[t, TA] < 0:
                continue
            step = rnd * (nt + 1) + t
            for k in range(3):
                e = 4 * t + k
                f = twin(TI, e)
                if f < e:  # the boundary (-1), or looked at from the twin's triangle
                    continue
                u = f >> 2
                if TI[t, TSTAMP] < since and TI[u, TSTAMP] < since:
                    continue
                if _untouched(made, t, u, step - (nt + 1)):
                    continue
                a = org(TI, e)
                b = org(TI, nxt(e))
                c = org(TI, prv(e))
                d = org(TI, prv(f))
                ra, ca, rb, cb = VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC]
                rc, cc, rd, cd = VI[c, VR], VI[c, VC], VI[d, VR], VI[d, VC]
                # a strictly convex quad, or no swap
                if orient(rc, cc, ra, ca, rd, cd) <= 0 or orient(rd, cd, rb, cb, rc, cc) <= 0:
                    continue
                eb = max(terr[t], terr[u])
                # a probe error above limit + margin means the scans would find
                # an error above limit: no swap (2 delta: the fast scan's margin)
                cos1 = cos2 = 0.0
                th_a = r_th = 0.0
                if kind == LOWER:
                    if not eb > 0.0:  # no error to lower
                        continue
                    limit = eb * (1.0 - 1e-12)
                    hi = limit + 2.0 * delta
                    if _probe_pair(z, zs, ncols, TI, terr, t, u, ra, ca, rb, cb, rc,
                                   cc, rd, cd, hi) > hi:
                        continue
                else:
                    lprobe = -1.0  # the probes' error, once known
                    if bound >= 0.0:
                        # the limit is at most max(bound, eb), whatever the angles
                        hi = max(bound, eb) + 2.0 * delta
                        lprobe = _probe_pair(z, zs, ncols, TI, terr, t, u, ra, ca, rb,
                                             cb, rc, cc, rd, cd, hi)
                        if lprobe > hi:
                            continue
                    th_b = min(_angle(TI, VI, ang, t, sx, sy), _angle(TI, VI, ang, u, sx, sy))
                    cos1 = max_cos(rc, cc, ra, ca, rd, cd, sx, sy)
                    cos2 = max_cos(rd, cd, rb, cb, rc, cc, sx, sy)
                    th_a = np.arccos(max(cos1, cos2))  # the smaller of the two angles
                    r_th = RATIO_CAP if th_b <= 0.0 else min(th_a / th_b, RATIO_CAP)
                    # with no error before, R_eps is 0 or 1: xi's test with R_eps = 1
                    # (flat ground: the angles alone decide, before any probe or scan)
                    if eb == 0.0 and not alpha * r_th + (1.0 - alpha) > 1.0 + XI_EPS:
                        continue
                    # the largest error after the swap that can still give xi > 1:
                    # scans stop as soon as they pass it
                    need = 1.0 + XI_EPS - alpha * r_th
                    if alpha < 1.0:
                        q = need / (1.0 - alpha)  # R_eps must exceed q
                        if q >= RATIO_CAP:
                            continue
                        limit = np.inf if q <= 0.0 else eb / q
                    else:
                        if need >= 0.0:
                            continue
                        limit = np.inf
                    if bound >= 0.0:
                        limit = min(limit, max(bound, eb))
                    if limit < np.inf:
                        hi = limit + 2.0 * delta
                        if lprobe < 0.0:
                            lprobe = _probe_pair(z, zs, ncols, TI, terr, t, u, ra, ca,
                                                 rb, cb, rc, cc, rd, cd, hi)
                        if lprobe > hi:
                            continue
                e1, w1, e2, w2 = _scan2(z, zs, ncols, delta, ra, ca, rb, cb, rc, cc, rd, cd,
                                        hbound, limit)
                if kind == LOWER:
                    if not max(e1, e2) < limit:
                        continue
                else:
                    if e1 > limit or e2 > limit:
                        continue
                    ea = max(e1, e2)
                    if ea == 0.0:
                        r_eps = 1.0 if eb == 0.0 else RATIO_CAP
                    else:
                        r_eps = min(eb / ea, RATIO_CAP)
                    if not alpha * r_th + (1.0 - alpha) * r_eps > 1.0 + XI_EPS:
                        continue
                t1, t2 = _flip_scanned(TI, terr, VI, free, cnt, e, e1, w1, e2, w2)
                if gained.shape[0] > 0:
                    gained[c] = 1
                    gained[d] = 1
                if kind == XI:
                    # min_angle's values; th_a is already that of the larger cosine
                    ang[t1] = th_a if cos1 >= cos2 else np.arccos(cos1)
                    ang[t2] = th_a if cos2 >= cos1 else np.arccos(cos2)
                made[t1] = step
                made[t2] = step
                _mark(TI, sweep, t1, rnd + 1)
                _mark(TI, sweep, t2, rnd + 1)
                nflip += 1
                break
        total += nflip
        if nflip == 0:
            break
    return total


NONE_GAINED = np.zeros(0, np.uint8)
NONE_KNOWN = (np.zeros(0, np.int32), np.zeros(0))


def swap(hm, alpha: float, bound: float = -1.0, rounds: int = 3, everywhere=False,
         gained=NONE_GAINED, known=NONE_KNOWN) -> int:
    """Swap by ξ where the mesh changed since the last swap (or everywhere); see
    :func:`_swap_pass` for ``gained``. ``known``: (triangles, their smallest angles),
    from :func:`~heightmesh.split.split_round` with nothing changed since."""
    since = 0 if everywhere else hm.swap_epoch
    hm.new_epoch()
    n = int(_swap_pass(*hm.mesh_args(), float(alpha), hm.sx, hm.sy, float(bound), int(rounds),
                       since, hm.bound, XI, gained, *known))
    hm.swap_epoch = int(hm.cnt[EPOCH])
    return n


def lower_error_swaps(hm, rounds: int, since: int, gained=NONE_GAINED) -> int:
    """Swaps that strictly lower a pair's error, where the mesh changed since ``since``."""
    return int(_swap_pass(*hm.mesh_args(), 0.0, hm.sx, hm.sy, -1.0, int(rounds), int(since),
                          hm.bound, LOWER, gained, *NONE_KNOWN))
