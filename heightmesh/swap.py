"""Edge swap by ξ = αR_θ + (1−α)R_ε (paper §4.2.1), and the error-lowering
swaps of the clean-up.

R_θ compares the smallest angle after and before the swap, R_ε the error
before and after; a swap is made where ξ > 1. Under a bound, a swap may not
raise the pair's error above the bound (docs/method.md §3).
"""
from __future__ import annotations

import numpy as np
from .jit import helper, kernel

from .geometry import min_angle, scan
from .halfedge import EPOCH, NT, TA, TSTAMP, TWORST, VC, VR, convex, flip, quad, twin

XI_EPS = 1e-9  # xi must pass 1 by this much: a swap and its reverse never both pass
RATIO_CAP = 10.0  # neither ratio of xi may drown the other


@helper
def _scan2(z, zs, ncols, delta, VI, a, b, c, d, hbound, stop):
    """Errors of the two triangles (c, a, d) and (d, b, c) a swap would make;
    the second is not scanned when the first is surely above ``stop``."""
    e1, w1 = scan(z, zs, ncols, delta, VI[c, VR], VI[c, VC], VI[a, VR], VI[a, VC],
                  VI[d, VR], VI[d, VC], hbound, stop)
    if e1 > stop:
        return e1, w1, e1, w1
    e2, w2 = scan(z, zs, ncols, delta, VI[d, VR], VI[d, VC], VI[b, VR], VI[b, VC],
                  VI[c, VR], VI[c, VC], hbound, stop)
    return e1, w1, e2, w2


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
        a = TI[t, 0]
        b = TI[t, 1]
        c = TI[t, 2]
        ang[t] = min_angle(VI[a, VR], VI[a, VC], VI[b, VR], VI[b, VC], VI[c, VR], VI[c, VC], sx, sy)
    return ang[t]


@helper
def _lower_error_pass(z, zs, ncols, delta, TI, terr, VI, free, cnt, rounds, since, hbound):
    """Data-dependent swaps (alpha = 0) that strictly lower the pair's max error.

    Lowering the pair's maximum can never break a bound the pair already held.
    Only quads with a triangle made at epoch ``since`` or later are tried.
    """
    total = 0
    for _ in range(rounds):
        nflip = 0
        nt = cnt[NT]
        for t in range(nt):
            if TI[t, TA] < 0:
                continue
            for k in range(3):
                e = 4 * t + k
                f = twin(TI, e)
                if f < 0 or f < e:
                    continue
                u = f >> 2
                if TI[t, TSTAMP] < since and TI[u, TSTAMP] < since:
                    continue
                if not convex(TI, VI, e):
                    continue
                a, b, c, d = quad(TI, e)
                eb = max(terr[t], terr[u])
                limit = eb * (1.0 - 1e-12)
                e1, w1, e2, w2 = _scan2(z, zs, ncols, delta, VI, a, b, c, d, hbound, limit)
                if max(e1, e2) < limit:
                    _flip_scanned(TI, terr, VI, free, cnt, e, e1, w1, e2, w2)
                    nflip += 1
                    break
        total += nflip
        if nflip == 0:
            break
    return total


XI, LOWER = 0, 1  # what a swap pass swaps by


@kernel
def _swap_pass(z, zs, ncols, delta, TI, terr, VI, vid, free, cnt, alpha, sx, sy, bound, rounds,
               since, hbound, kind):
    """Swap every interior edge whose xi exceeds 1; returns the number of swaps.

    R_theta = min angle after / before, R_eps = error before / after (the
    maximum error of the two triangles; 0/0 counts as 1). With ``bound`` >= 0 a
    swap may not push the pair's error above max(bound, error before). Only
    edges with a triangle made at epoch ``since`` or later are looked at: a
    quad nothing touched since the last pass failed the test then and still does.
    """
    if kind == LOWER:
        return _lower_error_pass(z, zs, ncols, delta, TI, terr, VI, free, cnt, rounds, since,
                                 hbound)
    total = 0
    ang = np.full(cnt[NT], -1.0)  # each triangle's smallest angle, once known
    for _ in range(rounds):
        nflip = 0
        nt = cnt[NT]
        for t in range(nt):
            if TI[t, TA] < 0:
                continue
            for k in range(3):
                if TI[t, TA] < 0:
                    break
                e = 4 * t + k
                f = twin(TI, e)
                if f < 0 or f < e:
                    continue
                u = f >> 2
                if TI[t, TSTAMP] < since and TI[u, TSTAMP] < since:
                    continue
                if not convex(TI, VI, e):
                    continue
                a, b, c, d = quad(TI, e)
                th_b = min(_angle(TI, VI, ang, t, sx, sy), _angle(TI, VI, ang, u, sx, sy))
                an1 = min_angle(VI[c, VR], VI[c, VC], VI[a, VR], VI[a, VC], VI[d, VR], VI[d, VC],
                                sx, sy)
                an2 = min_angle(VI[d, VR], VI[d, VC], VI[b, VR], VI[b, VC], VI[c, VR], VI[c, VC],
                                sx, sy)
                th_a = min(an1, an2)
                eb = max(terr[t], terr[u])
                r_th = RATIO_CAP if th_b <= 0.0 else min(th_a / th_b, RATIO_CAP)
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
                e1, w1, e2, w2 = _scan2(z, zs, ncols, delta, VI, a, b, c, d, hbound, limit)
                if e1 > limit or e2 > limit:
                    continue
                ea = max(e1, e2)
                if ea == 0.0:
                    r_eps = 1.0 if eb == 0.0 else RATIO_CAP
                else:
                    r_eps = min(eb / ea, RATIO_CAP)
                xi = alpha * r_th + (1.0 - alpha) * r_eps
                if xi > 1.0 + XI_EPS:
                    t1, t2 = _flip_scanned(TI, terr, VI, free, cnt, e, e1, w1, e2, w2)
                    ang[t1] = an1
                    ang[t2] = an2
                    nflip += 1
                    break
        total += nflip
        if nflip == 0:
            break
    return total


def swap(hm, alpha: float, bound: float = -1.0, rounds: int = 3, everywhere=False) -> int:
    """Swap by ξ where the mesh changed since the last swap (or everywhere)."""
    since = 0 if everywhere else hm.swap_epoch
    hm.new_epoch()
    n = int(_swap_pass(*hm.mesh_args(), float(alpha), hm.sx, hm.sy, float(bound), int(rounds),
                       since, hm.bound, XI))
    hm.swap_epoch = int(hm.cnt[EPOCH])
    return n


def lower_error_swaps(hm, rounds: int, since: int) -> int:
    """Swaps that strictly lower a pair's error, where the mesh changed since ``since``."""
    return int(_swap_pass(*hm.mesh_args(), 0.0, hm.sx, hm.sy, -1.0, int(rounds), int(since),
                          hm.bound, LOWER))
