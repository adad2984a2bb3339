"""The level loop of the paper (its Figure 1) and our error-driven completion.

``Refiner`` owns one :mod:`heightmesh.tin` state and runs, in order:

1. load the template mesh Γ_{M-1} (:mod:`heightmesh.templates`);
2. for m = M-1 … 0: subdivide Γ̂_{m+1} into Γ_m with the detail energy of
   d_{m+1} (three rounds of split and swap, as the paper does), then refine
   into Γ̂_m by vertex removal (normal eigenvalues below δλ, holes filled
   constrained-Delaunay) and a last swap pass;
3. ``--target-error``: stop at the first level that meets it;
4. ``--max-error``: complete — insert the worst sample of the worst triangle
   until every sample is within the bound — then take out what is redundant
   (bound-keeping vertex removal, error-lowering swaps, swaps by ξ that keep
   the bound). From the first completion on no operation may break the bound.
"""
from __future__ import annotations

import numpy as np

from . import ops, tin
from .gridmesh import GridMesh


class Refiner:
    def __init__(self, z: np.ndarray, zs: np.ndarray, sx: float = 1.0, sy: float = 1.0):
        self.z = z
        rows, cols = z.shape
        n = rows * cols
        # room for the usual case up front; the state grows when a kernel asks
        self.state = tin.new_state(z, max(1024, n // 4), max(2048, n // 2), zs=zs)
        self.stack = np.zeros(1 << 16, np.int32)
        self.sx = float(sx)
        self.sy = float(sy)
        self.use_heap = False
        self.swap_epoch = 0


    # -- loading and export -------------------------------------------------
    def load(self, mesh: GridMesh) -> None:
        s = self.state
        need_v = len(mesh.vertices) + 16
        need_t = len(mesh.faces) + 16
        s = tin.grow(s, need_v, need_t)
        bad = tin.build(s, mesh.vertices.astype(np.int32), mesh.faces.astype(np.int64))
        if bad:
            raise RuntimeError(f"template mesh is not conforming: {bad} mismatched half-edges")
        tin.compute_all_errors(s, False)
        self.state = s

    def export(self) -> GridMesh:
        v, f = tin.export(self.state)
        return GridMesh(v, f)

    @property
    def triangles(self) -> int:
        return int(self.state.cnt[tin.NLIVE])

    def max_error(self) -> float:
        s = self.state
        nt = int(s.cnt[tin.NT])
        alive = s.talive[:nt].astype(bool)
        return float(s.terr[:nt][alive].max()) if alive.any() else 0.0

    def _ensure(self, more_v: int, more_t: int) -> None:
        self.state = tin.grow(self.state, more_v, more_t)

    # -- the paper's per-level stages --------------------------------------
    def split_round(self, energy, dominant, scale, delta_d, region_flat, err_gate=-1.0) -> int:
        """One split pass; grows the arrays when a pass runs out of room."""
        total = 0
        while True:
            nt = self.triangles
            # a pass adds at most two triangles per triangle (a 1 -> 3 split) and one vertex
            self._ensure(nt + 16, 2 * nt + 16)
            n = ops.split_pass(self.state, energy, dominant, float(scale), float(delta_d),
                               region_flat, float(err_gate), self.use_heap, self.stack)
            if n >= 0:
                return total + n
            total += -1 - n  # ran out of room part way; the rest goes next call

    def swap(self, alpha: float, bound: float = -1.0, rounds: int = 3, everywhere=False) -> int:
        """Swap by xi where the mesh changed since the last swap (or everywhere)."""
        s = self.state
        since = 0 if everywhere else self.swap_epoch
        s.cnt[tin.EPOCH] += 1
        n = int(ops.swap_pass(s, float(alpha), self.sx, self.sy, float(bound), rounds,
                              self.use_heap, since))
        self.swap_epoch = int(s.cnt[tin.EPOCH])
        return n

    def remove_flat_vertices(self, delta_lambda: float, bound: float = -1.0) -> int:
        protect = np.zeros(len(self.state.vr), np.uint8)
        return int(ops.removal_pass(self.state, float(delta_lambda), float(bound),
                                    self.sx, self.sy, self.use_heap, protect))

    # -- completion and clean-up under the bound ----------------------------
    def complete(self, bound: float, max_triangles: int | None = None) -> bool:
        """Insert worst samples until the bound holds; False if the cap stopped it.

        Each insertion is legalised Delaunay. (The pipeline runs it uncapped:
        the clean-up after it removes a third or more of what it inserts, so a
        cap here would stop far short of what fits; see :meth:`reduce_to`.)
        """
        s = self.state
        if not self.use_heap:
            # (re)build the queue over all live triangles
            s.hpos[:] = -1
            s.cnt[tin.NHEAP] = 0
            tin.compute_all_errors(s, True)
            self.use_heap = True
        cap = int(max_triangles) if max_triangles else 0
        while True:
            rc = ops.complete(self.state, float(bound), cap, self.stack)
            if rc == 2:
                self._ensure(len(self.state.vr), len(self.state.talive))
                continue
            return rc == 0

    def reduce_to(self, max_triangles: int) -> int:
        """Remove vertices, the one whose removal raises the error least first,
        until at most ``max_triangles`` are left (or nothing more can go without
        changing the domain); returns the triangles left."""
        protect = np.zeros(len(self.state.vr), np.uint8)
        ops.decimate(self.state, np.inf, protect, self.use_heap, 0, self.sx, self.sy,
                     int(max_triangles), 0)
        return self.triangles

    def clean_up(self, bound: float, alpha: float, rounds: int = 2) -> None:
        """Take out what the bound does not need; never breaks the bound."""
        protect = np.zeros(len(self.state.vr), np.uint8)
        s = self.state
        since = 0
        for _ in range(rounds + 1):
            s.cnt[tin.EPOCH] += 1
            changed = int(s.cnt[tin.EPOCH])  # what this decimation makes
            ops.decimate(s, float(bound), protect, self.use_heap, since, self.sx, self.sy)
            s.cnt[tin.EPOCH] += 1
            since = int(s.cnt[tin.EPOCH])  # what the flips make is looked at next
            # flips only where the last pass changed the mesh (elsewhere they
            # were tried already, or this is the first pass: try everywhere)
            if ops.flip_to_lower_error(s, 2, self.use_heap, changed if _ else 0) == 0:
                break
        ops.decimate(s, float(bound), protect, self.use_heap, since, self.sx, self.sy)
        s.cnt[tin.EPOCH] += 1
        since = int(s.cnt[tin.EPOCH])
        self.swap(alpha, bound=float(bound), rounds=1, everywhere=True)
        ops.decimate(s, float(bound), protect, self.use_heap, since, self.sx, self.sy)
