"""φ_shape: a target's signed distance (m, negative inside) and nearest surface points, in the target's
own coordinates.

A grid covers the mesh's bounds plus a margin. Its cells keep the sign of φ (the mesh's level set,
``geometry.shapes.mesh_sdf`` with its Numba backend: a brute-force band, exact, and signed by parity
rays; OpenVDB's mesh-to-level-set is slower on target-sized meshes and less exact at edges; clipped
to its band) and the index of the triangle nearest their centres (``geometry.closest``). At a point p,
q is the nearest of the exact closest points on the triangles of the 2 x 2 x 2 cells around
p; then |φ(p)| = |p - q|, its sign is that of the trilinear φ, and the unit gradient is
n = sign (p - q)/|p - q|. So the pull -n points at the nearest surface point itself, also across
medial surfaces (where a gradient on a grid would blend two directions). Beyond the grid, the border
cells' triangles stand in, so the control pulls toward the target from anywhere in the domain.
Inside (trilinear φ < 0) every caller needs only the sign (α of eq. (5) is 0 there), so φ is the
trilinear level set's own and n = 0, and no closest point is sought.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from ..geometry.closest import closest_triangles, nearest_point
from ..jit import kernel

SIGN_BAND_CELLS = 3.0  # the level set that gives φ its sign is exact this far from the surface


@dataclass(frozen=True)
class ShapeField:
    phi: np.ndarray      # (nx, ny, nz) level set at the cell centres (m, local units), clipped to its band
    tri: np.ndarray      # (nx, ny, nz) int32 index of the triangle nearest each cell centre
    tris: np.ndarray     # (m, 3, 3) the mesh's triangles (local, m)
    origin: np.ndarray   # (3,) corner of the grid, m
    dx: float            # cell edge, m

    @classmethod
    def from_mesh(cls, mesh, dx: float, margin: float, backend: str = "numba") -> "ShapeField":
        from ..geometry.shapes import mesh_sdf

        lo, hi = np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float)
        pad = margin + 2.0 * dx
        origin = lo - pad
        shape = tuple(int(math.ceil((hi[a] - lo[a] + 2 * pad) / dx)) for a in range(3))
        cap = (SIGN_BAND_CELLS + 1.0) * dx
        phi = np.clip(mesh_sdf(mesh, shape, origin, dx, backend=backend, band_cells=SIGN_BAND_CELLS), -cap, cap)
        tris = np.ascontiguousarray(np.asarray(mesh.triangles, np.float64))
        tri = closest_triangles(tris, origin, dx, shape)
        return cls(np.ascontiguousarray(phi), tri, tris, origin, float(dx))

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """φ (n,) and the unit gradient (n, 3) at local points (n, 3): exact outside the shape; inside, the
        (negative) trilinear level set and n = 0."""
        n = len(points)
        phi, nrm = np.empty(n), np.empty((n, 3))
        if n:
            _sample(np.ascontiguousarray(points, np.float64), self.phi, self.tris, self.tri, self.origin, self.dx,
                    phi, nrm)
        return phi, nrm


@kernel(parallel="auto")
def _sample(p, phi, tris, tri, origin, dx, out_phi, out_n):
    """Per point: the trilinear level set v (+ beyond the grid); where v >= 0, |p - q| with q the nearest
    surface point and n = (p - q)/|p - q|; where v < 0, v itself and n = 0."""
    nx, ny, nz = phi.shape
    for s in prange(p.shape[0]):
        u0 = (p[s, 0] - origin[0]) / dx - 0.5
        u1 = (p[s, 1] - origin[1]) / dx - 0.5
        u2 = (p[s, 2] - origin[2]) / dx - 0.5
        v = 1.0
        if not (u0 < 0.0 or u1 < 0.0 or u2 < 0.0 or u0 > nx - 1.0 or u1 > ny - 1.0 or u2 > nz - 1.0):
            i = min(int(math.floor(u0)), nx - 2)
            j = min(int(math.floor(u1)), ny - 2)
            k = min(int(math.floor(u2)), nz - 2)
            f0, f1, f2 = u0 - i, u1 - j, u2 - k
            v = 0.0
            for c in range(8):
                di, dj, dk = c & 1, (c >> 1) & 1, (c >> 2) & 1
                w = (f0 if di else 1.0 - f0) * (f1 if dj else 1.0 - f1) * (f2 if dk else 1.0 - f2)
                v += w * phi[i + di, j + dj, k + dk]
        out_n[s, 0] = 0.0
        out_n[s, 1] = 0.0
        out_n[s, 2] = 0.0
        if v < 0.0:
            out_phi[s] = v
            continue
        qx, qy, qz = nearest_point(p[s, 0], p[s, 1], p[s, 2], tris, tri, origin, dx)
        d0 = p[s, 0] - qx
        d1 = p[s, 1] - qy
        d2 = p[s, 2] - qz
        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        out_phi[s] = r
        if r > 0.0:
            out_n[s, 0] = d0 / r
            out_n[s, 1] = d1 / r
            out_n[s, 2] = d2 / r
