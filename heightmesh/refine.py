"""The paper's level loop (its Figure 1): Γ̂_{M−1} → Γ̂_{M−2} → … → Γ̂_0.

At each level m the mesh is subdivided with the detail energy of level m+1
(split rounds, each followed by a swap pass, as the paper does), then refined
by vertex removal and one more swap pass. ``--target-error`` stops at the first
level that meets it. See ``docs/method.md`` §3.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .removal import remove_flat_vertices
from .split import split_round
from .swap import swap


def refine_levels(hm, analysis, opts, *, delta_d: float, tau: float, region_flat: np.ndarray,
                  record: Callable[[int, str, float], None]) -> None:
    """Run the level loop on ``hm`` (a :class:`~heightmesh.halfedge.HalfEdgeMesh`).

    ``opts`` is the run's :class:`~heightmesh.pipeline.MeshOptions`; ``delta_d`` and
    ``tau`` are its resolved values. ``record(level, "refine", t_start)`` is called
    after each level.
    """
    M = int(analysis.levels)
    # a triangle already within the error criterion needs no split
    err_gate = (opts.target_error if opts.target_error is not None
                else opts.max_error if opts.max_error is not None else -1.0)
    for m in range(M - 1, -1, -1):
        t_level = time.perf_counter()
        if m < M - 1:
            lvl = m + 1  # Γ̂_{m+1} → Γ_m is driven by d_{m+1}
            energy = np.ascontiguousarray(analysis.energy(lvl), dtype=np.float64)
            dominant = np.ascontiguousarray(analysis.dominant(lvl, tau), dtype=np.int8)
            for _ in range(opts.rounds):
                # the new triangles' smallest angles come with their scans
                n, made, angles = split_round(hm, energy, dominant, float(2 ** lvl), delta_d,
                                              region_flat, err_gate, angles=True)
                swap(hm, opts.alpha, rounds=1, known=(made, angles))
                del made, angles  # 48 bytes a split: not kept through the next round's
                if n == 0:
                    break
        else:
            swap(hm, opts.alpha, rounds=opts.rounds)
        remove_flat_vertices(hm, opts.delta_lambda)
        swap(hm, opts.alpha, rounds=1)
        record(m, "refine", t_level)
        # the criterion is judged where it applies: inside the region, if one is given
        # (the mesh's triangle errors count only those samples)
        if opts.target_error is not None and hm.max_error() <= opts.target_error:
            break
