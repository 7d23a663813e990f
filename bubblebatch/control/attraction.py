"""Eq. (6), the attraction toward the control particles, evaluated as a field on the control lattice.

    f_a(p) = V_c sum_i beta_i (c_i - p)/|c_i - p| W(|c_i - p|, h),   beta_i = 1 / (1 + rho_i / RHO_FILLED)

W is the cubic spline with support h (``bubbles.kernels.cubic_w``, 1/m^3) and V_c the volume each
control particle stands for (its lattice cell), so f_a is dimensionless: 0 deep inside a uniform set
of control particles, 1/4 beta at its flat boundary. rho_i is the air volume fraction at c_i: the air
particles' rest volumes splatted trilinearly onto the lattice's nodes, divided by a node's volume, and
read back at c_i, so beta falls where air already is and filled regions stop pulling.

f_a is computed at the lattice nodes that hold air particles and read back trilinearly at the
particles, so its cost follows the nodes near the air, not (h / spacing)^3 per particle. All lengths
are in the target's own coordinates (world / scale); the world kernel reads the distance times scale.
Each output is written by one loop iteration alone, and the splat is serial: the results do not
depend on the thread count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from ..bubbles.kernels import cubic_w
from ..jit import kernel

RHO_FILLED = 0.25  # air volume fraction at which a control particle's pull is halved


@dataclass(frozen=True)
class Lattice:
    """Nodes origin + (i, j, k) ds, i < dims: covers the control particles and a kernel radius around them."""

    origin: np.ndarray
    ds: float
    dims: np.ndarray  # (3,) int64

    @classmethod
    def around(cls, points: np.ndarray, ds: float, reach: float) -> "Lattice":
        lo = points.min(axis=0) - reach - ds
        hi = points.max(axis=0) + reach + ds
        dims = np.ceil((hi - lo) / ds).astype(np.int64) + 1
        return cls(lo, float(ds), dims)


@kernel
def bin_points(points, origin, cell, dims):
    """Counting sort of points into cubic cells of edge ``cell`` (serial, stable): (start, order).
    Cells cover [origin, origin + dims cell); points outside are left out."""
    n = points.shape[0]
    nc = dims[0] * dims[1] * dims[2]
    key = np.full(n, -1, np.int64)
    start = np.zeros(nc + 1, np.int64)
    for s in range(n):
        i = int(math.floor((points[s, 0] - origin[0]) / cell))
        j = int(math.floor((points[s, 1] - origin[1]) / cell))
        k = int(math.floor((points[s, 2] - origin[2]) / cell))
        if 0 <= i < dims[0] and 0 <= j < dims[1] and 0 <= k < dims[2]:
            key[s] = (i * dims[1] + j) * dims[2] + k
            start[key[s] + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(start[nc], np.int64)
    for s in range(n):
        if key[s] >= 0:
            order[fill[key[s]]] = s
            fill[key[s]] += 1
    return start, order


@kernel(inline=True)
def _cell_of(points, s, origin, ds, dims):
    """Lattice cell (i, j, k) of point s and its fractions (fu, fv, fw) along the cell; ok is False when
    the cell's far corner lies outside the lattice."""
    u = (points[s, 0] - origin[0]) / ds
    v = (points[s, 1] - origin[1]) / ds
    w = (points[s, 2] - origin[2]) / ds
    i = int(math.floor(u))
    j = int(math.floor(v))
    k = int(math.floor(w))
    ok = not (i < 0 or j < 0 or k < 0 or i + 1 >= dims[0] or j + 1 >= dims[1] or k + 1 >= dims[2])
    return i, j, k, u - i, v - j, w - k, ok


@kernel(inline=True)
def _corner(c, fu, fv, fw):
    """Offsets (0 or 1 per axis) of corner c (0..7) of a cell and its trilinear weight."""
    di, dj, dk = c & 1, (c >> 1) & 1, (c >> 2) & 1
    return di, dj, dk, (fu if di else 1.0 - fu) * (fv if dj else 1.0 - fv) * (fw if dk else 1.0 - fw)


@kernel
def splat_fraction(points, volume, origin, ds, dims, node_volume, frac, touched):
    """Serial trilinear splat of rest volumes onto the nodes, as volume fractions (sum V w / node_volume);
    ``touched`` marks the nodes whose cells hold a particle (where f_a is needed)."""
    for s in range(points.shape[0]):
        i, j, k, fu, fv, fw, ok = _cell_of(points, s, origin, ds, dims)
        if not ok:
            continue
        for c in range(8):
            di, dj, dk, wt = _corner(c, fu, fv, fw)
            frac[i + di, j + dj, k + dk] += volume[s] * wt / node_volume
            touched[i + di, j + dj, k + dk] = True


@kernel(parallel="auto")
def sample_nodes(points, grid, origin, ds, out):
    """Trilinear read of a node grid (nx, ny, nz, d) at points; 0 outside the lattice."""
    dims = grid.shape
    for s in prange(points.shape[0]):
        i, j, k, fu, fv, fw, ok = _cell_of(points, s, origin, ds, dims)
        for d in range(dims[3]):
            out[s, d] = 0.0
        if not ok:
            continue
        for c in range(8):
            di, dj, dk, wt = _corner(c, fu, fv, fw)
            for d in range(dims[3]):
                out[s, d] += wt * grid[i + di, j + dj, k + dk, d]


@kernel(parallel="auto")
def attraction_at_nodes(nodes, origin, ds, ctrl, beta, start, order, cdims, cell, h_local, scale, vc, out):
    """f_a (eq. 6) at the nodes (k, 3) int64: V_c sum_i beta_i W(|c_i - x| scale, h) (c_i - x)/|c_i - x|,
    control particles found through their cells of edge ``cell`` >= h_local (cells share the lattice origin)."""
    h = h_local * scale
    reach = int(math.ceil(h_local / cell))
    for s in prange(nodes.shape[0]):
        x0 = origin[0] + nodes[s, 0] * ds
        x1 = origin[1] + nodes[s, 1] * ds
        x2 = origin[2] + nodes[s, 2] * ds
        ci = int(math.floor((x0 - origin[0]) / cell))
        cj = int(math.floor((x1 - origin[1]) / cell))
        ck = int(math.floor((x2 - origin[2]) / cell))
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for i in range(max(ci - reach, 0), min(ci + reach + 1, cdims[0])):
            for j in range(max(cj - reach, 0), min(cj + reach + 1, cdims[1])):
                for k in range(max(ck - reach, 0), min(ck + reach + 1, cdims[2])):
                    c = (i * cdims[1] + j) * cdims[2] + k
                    for q in range(start[c], start[c + 1]):
                        m = order[q]
                        d0 = ctrl[m, 0] - x0
                        d1 = ctrl[m, 1] - x1
                        d2 = ctrl[m, 2] - x2
                        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                        if r <= 0.0 or r >= h_local:
                            continue
                        g = beta[m] * cubic_w(r * scale, h) / r
                        a0 += g * d0
                        a1 += g * d1
                        a2 += g * d2
        out[s, 0] = vc * a0
        out[s, 1] = vc * a1
        out[s, 2] = vc * a2


class AttractionField:
    """The control particles of one target (local coordinates) and the lattice f_a is evaluated on."""

    def __init__(self, ctrl: np.ndarray, spacing_local: float, h_world: float, scale_min: float):
        self.ctrl = np.ascontiguousarray(ctrl, np.float64)
        self.spacing = float(spacing_local)
        self.h_world = float(h_world)
        reach = h_world / scale_min  # the widest the kernel gets in local units
        self.lattice = Lattice.around(self.ctrl, self.spacing, reach)
        self.cell = max(0.5 * reach, self.spacing)  # a kernel radius spans two cells: 5^3 cells searched
        lat = self.lattice
        self.cdims = np.ceil(lat.dims * lat.ds / self.cell).astype(np.int64) + 1
        self.start, self.order = bin_points(self.ctrl, lat.origin, self.cell, self.cdims)

    def fraction(self, air_local: np.ndarray, volume: np.ndarray, scale: float):
        """The air volume fraction on the lattice nodes, and the nodes that hold air."""
        lat = self.lattice
        frac = np.zeros(tuple(lat.dims))
        touched = np.zeros(tuple(lat.dims), np.bool_)
        if len(air_local):
            splat_fraction(air_local, volume, lat.origin, lat.ds, lat.dims, (lat.ds * scale) ** 3, frac, touched)
        return frac, touched

    def density_at_control(self, frac: np.ndarray) -> np.ndarray:
        """rho_i: the air volume fraction at each control particle."""
        out = np.empty((len(self.ctrl), 1))
        sample_nodes(self.ctrl, frac[..., None], self.lattice.origin, self.lattice.ds, out)
        return out[:, 0]

    def attraction(self, air_local: np.ndarray, volume: np.ndarray, scale: float, weighted: bool = True):
        """(f_a at each air particle (n, 3) in local axes, rho_i at the control particles)."""
        lat = self.lattice
        frac, touched = self.fraction(air_local, volume, scale)
        rho = self.density_at_control(frac)
        beta = 1.0 / (1.0 + rho / RHO_FILLED) if weighted else np.ones(len(rho))
        nodes = np.argwhere(touched).astype(np.int64)
        field = np.zeros((*lat.dims, 3))
        if len(nodes):
            vals = np.empty((len(nodes), 3))
            # threaded whatever the node count: each node sums ~(2 h / cell)^3 cells of control particles
            attraction_at_nodes(nodes, lat.origin, lat.ds, self.ctrl, beta, self.start, self.order, self.cdims,
                                self.cell, self.h_world / scale, scale, (self.spacing * scale) ** 3, vals,
                                parallel=True)
            field[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = vals
        fa = np.empty((len(air_local), 3))
        if len(air_local):
            sample_nodes(air_local, field, lat.origin, lat.ds, fa)
        return fa, rho
