"""φ_shape: a target's signed distance (m, negative inside) on a grid in the target's own coordinates.

The grid covers the mesh's bounds plus a margin. Within ``margin + 2`` cells of the surface φ is the
mesh's exact distance (``geometry.shapes.mesh_sdf``: OpenVDB's mesh-to-level-set, or the Numba band
where OpenVDB is missing); the rest of the grid (deep inside, or the far corners of the box) takes the
nearest band cell's value plus the distance to it (an upper bound, exact along a normal). The unit
gradient n = ∇φ/|∇φ| is kept at the cell centres (central differences) and sampled trilinearly.
Beyond the grid, a point p takes φ(q) + |p - q| and n = (p - q)/|p - q| at q, the nearest point of the
grid's box, so the control pulls toward the target from anywhere in the domain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from ..jit import kernel


@dataclass(frozen=True)
class ShapeField:
    phi: np.ndarray      # (nx, ny, nz) signed distance at the cell centres, m (local units)
    normal: np.ndarray   # (nx, ny, nz, 3) unit gradient at the cell centres
    origin: np.ndarray   # (3,) corner of the grid, m
    dx: float            # cell edge, m

    @classmethod
    def from_mesh(cls, mesh, dx: float, margin: float, backend: str = "auto") -> "ShapeField":
        from scipy import ndimage

        from ..geometry.shapes import mesh_sdf

        lo, hi = np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float)
        pad = margin + 2.0 * dx
        origin = lo - pad
        shape = tuple(int(math.ceil((hi[a] - lo[a] + 2 * pad) / dx)) for a in range(3))
        band = margin / dx + 2.0
        phi = mesh_sdf(mesh, shape, origin, dx, backend=backend, band_cells=band)
        known = np.isfinite(phi) & (np.abs(phi) < band * dx * (1 - 1e-6))
        if not known.all():
            inside = phi < 0
            dist, idx = ndimage.distance_transform_edt(~known, return_indices=True)
            near = phi[tuple(idx)]
            far = np.where(inside, near - dist * dx, near + dist * dx)
            phi = np.where(known, phi, far)
        g = np.stack(np.gradient(phi, dx), axis=-1)
        norm = np.sqrt((g * g).sum(-1, keepdims=True))
        normal = np.where(norm > 1e-12, g / np.where(norm > 1e-12, norm, 1.0), 0.0)
        return cls(np.ascontiguousarray(phi), np.ascontiguousarray(normal), origin, float(dx))

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """φ (n,) and the unit normal (n, 3) at local points (n, 3)."""
        n = len(points)
        phi, nrm = np.empty(n), np.empty((n, 3))
        if n:
            _sample(np.ascontiguousarray(points, np.float64), self.phi, self.normal, self.origin, self.dx, phi, nrm)
        return phi, nrm


@kernel(parallel="auto")
def _sample(p, phi, normal, origin, dx, out_phi, out_n):
    """Trilinear φ and normal at cell-centred samples; beyond the box, φ(q) + |p - q| toward q."""
    nx, ny, nz = phi.shape
    for s in prange(p.shape[0]):
        f = np.empty(3)
        i0 = np.empty(3, np.int64)
        q = np.empty(3)
        out2 = 0.0
        shp = (nx, ny, nz)
        for a in range(3):
            u = (p[s, a] - origin[a]) / dx - 0.5  # index coordinate of the cell centres
            hi = shp[a] - 1.0
            uc = min(max(u, 0.0), hi)
            q[a] = origin[a] + (uc + 0.5) * dx
            d = p[s, a] - q[a]
            out2 += d * d
            i = min(int(math.floor(uc)), shp[a] - 2) if shp[a] > 1 else 0
            i0[a] = i
            f[a] = uc - i if shp[a] > 1 else 0.0
        v = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for c in range(8):
            di, dj, dk = c & 1, (c >> 1) & 1, (c >> 2) & 1
            w = (f[0] if di else 1.0 - f[0]) * (f[1] if dj else 1.0 - f[1]) * (f[2] if dk else 1.0 - f[2])
            if w == 0.0:
                continue
            ii = min(i0[0] + di, nx - 1)
            jj = min(i0[1] + dj, ny - 1)
            kk = min(i0[2] + dk, nz - 1)
            v += w * phi[ii, jj, kk]
            g0 += w * normal[ii, jj, kk, 0]
            g1 += w * normal[ii, jj, kk, 1]
            g2 += w * normal[ii, jj, kk, 2]
        if out2 > 0.0:
            r = math.sqrt(out2)
            out_phi[s] = v + r
            out_n[s, 0] = (p[s, 0] - q[0]) / r
            out_n[s, 1] = (p[s, 1] - q[1]) / r
            out_n[s, 2] = (p[s, 2] - q[2]) / r
        else:
            out_phi[s] = v
            gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            if gn > 1e-12:
                g0, g1, g2 = g0 / gn, g1 / gn, g2 / gn
            out_n[s, 0] = g0
            out_n[s, 1] = g1
            out_n[s, 2] = g2
