"""The mesh as heightmesh hands it around: a triangulation of grid samples.

Every vertex is a grid sample, so a vertex is stored as its integer (row, col)
and its height is read from the field. Faces are counter-clockwise in the
grid's own "north-up" frame (u, v) = (col, -row); writers flip the winding
when the output frame mirrors that (a south-up transform), so normals point up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class GridMesh:
    """vertices : (n, 2) int64 (row, col); faces : (m, 3) int64, CCW in (col, -row)."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    @property
    def n_triangles(self) -> int:
        return int(len(self.faces))

    def signed_area2(self) -> np.ndarray:
        """Twice the signed area of each face in (col, -row); > 0 is CCW."""
        r = self.vertices[:, 0].astype(np.int64)
        c = self.vertices[:, 1].astype(np.int64)
        a, b, d = self.faces[:, 0], self.faces[:, 1], self.faces[:, 2]
        # u = c, v = -r
        return (c[b] - c[a]) * (r[a] - r[d]) - (r[a] - r[b]) * (c[d] - c[a])

    def heights(self, z: np.ndarray) -> np.ndarray:
        return z[self.vertices[:, 0], self.vertices[:, 1]]

    def canonical(self) -> "GridMesh":
        """Vertices sorted by (row, col), faces rotated to start at their lowest
        index and sorted, so equal meshes are equal arrays (byte-identical output)."""
        order = np.lexsort((self.vertices[:, 1], self.vertices[:, 0]))
        remap = np.empty(len(order), dtype=np.int64)
        remap[order] = np.arange(len(order))
        verts = self.vertices[order]
        f = remap[self.faces]
        if len(f):
            k = np.argmin(f, axis=1)
            idx = (k[:, None] + np.arange(3)[None, :]) % 3
            f = np.take_along_axis(f, idx, axis=1)
            f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
        return GridMesh(verts.astype(np.int64), f.astype(np.int64))
