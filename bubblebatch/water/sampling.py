"""Trilinear sampling of cell-centred and MAC face fields at arbitrary world points.

Grid conventions (shared by all of ``bubblebatch.water``): a cell-centred field ``q`` of shape
(nx, ny, nz) has sample (i, j, k) at ``origin + (i + 0.5, j + 0.5, k + 0.5) * dx``; the MAC face
components are u (nx+1, ny, nz) at ``x = origin_x + i*dx`` (y, z at cell centres), v (nx, ny+1, nz) and
w (nx, ny, nz+1) likewise. A point outside the samples is clamped to the outermost samples (constant
extrapolation), which is what the solid box walls want for φ and the tangential velocity.

Three tiers, as elsewhere in the package: ``trilerp`` (serial, per point; a plain kernel that LLVM
inlines into the advection and particle loops, see ``jit.kernel`` on why not Numba's IR inliner),
``_sample_*_points`` (``prange`` drivers, one output row per point, so the bits do
not depend on the thread count) and the public wrappers, which validate and convert their input.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

# Offset (in cells) of the first cell centre from ``origin``: half a cell in on every axis.
CELL_OFFSET = (0.5, 0.5, 0.5)
# the four sample grids (cell centres and the three MAC face components) by number, for kernels
# (``velocity_at_sample``, advect)
CELL, U_FACE, V_FACE, W_FACE = 0, 1, 2, 3


@kernel
def _axis_weight(g, n):
    """Lower sample index and upper weight along one axis for the index-space coordinate ``g``.

    ``g`` is clamped to [0, n-1]; the lower index is kept <= n-2 so that the upper one exists (for n=1
    both are 0 and the weight is 0). Written without data-dependent branches, so that loops over
    samples vectorise.
    """
    g = min(max(g, 0.0), n - 1.0)
    i = min(int(g), max(n - 2, 0))
    return i, g - i


@kernel
def blend_corners(q000, q100, q010, q110, q001, q101, q011, q111, fx, fy, fz):
    """Trilinear blend of the 8 corner values q_abc (a, b, c: 0 lower, 1 upper along x, y, z) with upper
    weights (fx, fy, fz): along x first, then y, then z."""
    c00 = q000 * (1.0 - fx) + q100 * fx
    c10 = q010 * (1.0 - fx) + q110 * fx
    c01 = q001 * (1.0 - fx) + q101 * fx
    c11 = q011 * (1.0 - fx) + q111 * fx
    c0 = c00 * (1.0 - fy) + c10 * fy
    c1 = c01 * (1.0 - fy) + c11 * fy
    return c0 * (1.0 - fz) + c1 * fz


@kernel
def upper_corner(i, n):
    """The upper sample index beside lower index ``i`` from ``_axis_weight`` on an axis of n samples:
    min(i + 1, n - 1) for such an i, as an offset that does not depend on i (cheaper in loops)."""
    return i + (1 if n > 1 else 0)


@kernel
def _blend(q, i, fx, j, fy, k, fz):
    """Trilinear blend of the 2x2x2 samples of q from (i, j, k) with upper weights (fx, fy, fz), for
    lower indices from ``_axis_weight`` (so i <= nx - 2, or i = 0 on an axis of one sample)."""
    nx, ny, nz = q.shape
    i1, j1, k1 = upper_corner(i, nx), upper_corner(j, ny), upper_corner(k, nz)
    return blend_corners(q[i, j, k], q[i1, j, k], q[i, j1, k], q[i1, j1, k],
                         q[i, j, k1], q[i1, j, k1], q[i, j1, k1], q[i1, j1, k1], fx, fy, fz)


@kernel
def trilerp(q, gx, gy, gz):
    """Trilinear interpolation of ``q`` at index-space coordinates (gx, gy, gz) (sample (i,j,k) at i,j,k)."""
    nx, ny, nz = q.shape
    i, fx = _axis_weight(gx, nx)
    j, fy = _axis_weight(gy, ny)
    k, fz = _axis_weight(gz, nz)
    return _blend(q, i, fx, j, fy, k, fz)


@kernel
def trilerp_minmax(q, gx, gy, gz):
    """Minimum and maximum of the 2x2x2 samples ``trilerp`` would blend at (gx, gy, gz).

    The BFECC limiter (Kim et al. 2005; Selle et al. 2008) clamps to this range.
    """
    nx, ny, nz = q.shape
    i, _ = _axis_weight(gx, nx)
    j, _ = _axis_weight(gy, ny)
    k, _ = _axis_weight(gz, nz)
    i1, j1, k1 = upper_corner(i, nx), upper_corner(j, ny), upper_corner(k, nz)
    lo = q[i, j, k]
    hi = lo
    for a in (i, i1):
        for b in (j, j1):
            for c in (k, k1):
                s = q[a, b, c]
                lo = min(lo, s)
                hi = max(hi, s)
    return lo, hi


@kernel
def velocity_at_index(u, v, w, gx, gy, gz):
    """MAC velocity (m/s) at the point with grid-node coordinates (gx, gy, gz) = (x - origin) / dx.

    Along each axis the node-aligned and the centre-aligned weights are computed once and shared by
    the three components.
    """
    nx, ny, nz = v.shape[0], u.shape[1], u.shape[2]
    ixn, fxn = _axis_weight(gx, nx + 1)
    ixc, fxc = _axis_weight(gx - 0.5, nx)
    iyn, fyn = _axis_weight(gy, ny + 1)
    iyc, fyc = _axis_weight(gy - 0.5, ny)
    izn, fzn = _axis_weight(gz, nz + 1)
    izc, fzc = _axis_weight(gz - 0.5, nz)
    return (
        _blend(u, ixn, fxn, iyc, fyc, izc, fzc),
        _blend(v, ixc, fxc, iyn, fyn, izc, fzc),
        _blend(w, ixc, fxc, iyc, fyc, izn, fzn),
    )


@kernel(inline=True)
def velocity_at(u, v, w, ox, oy, oz, inv_dx, x, y, z):
    """MAC velocity (m/s) at the world point (x, y, z): each component from its own staggered samples."""
    return velocity_at_index(u, v, w, (x - ox) * inv_dx, (y - oy) * inv_dx, (z - oz) * inv_dx)


@kernel(inline=True)
def velocity_at_sample(u, v, w, kind, i, j, k):
    """MAC velocity (m/s) exactly at sample (i, j, k) of a grid of ``kind`` (CELL, U_FACE, V_FACE, W_FACE).

    The trilinear weights there are 0 or 1/2, so this is the mean of the 1, 2 or 4 nearest samples of
    each component (clamped at the box like ``trilerp``): what ``velocity_at`` gives, at a quarter of
    the loads.
    """
    nx, ny, nz = v.shape[0], u.shape[1], u.shape[2]
    i, j, k = np.int64(i), np.int64(j), np.int64(k)  # a prange index may be unsigned
    # the cells on either side of the sample along each axis (the same cell twice at a cell centre)
    ia, ib = i, i
    ja, jb = j, j
    ka, kb = k, k
    if kind == U_FACE:
        ia = i - 1 if i > 0 else i
        ib = i if i < nx else nx - 1
    elif kind == V_FACE:
        ja = j - 1 if j > 0 else j
        jb = j if j < ny else ny - 1
    elif kind == W_FACE:
        ka = k - 1 if k > 0 else k
        kb = k if k < nz else nz - 1
    if kind == U_FACE:
        a = u[i, j, k]
    else:
        a = 0.5 * (u[ia, ja, ka] + u[ia + 1, ja, ka]) if kind == CELL else 0.25 * (
            (u[ia, ja, ka] + u[ia + 1, ja, ka]) + (u[ib, jb, kb] + u[ib + 1, jb, kb]))
    if kind == V_FACE:
        b = v[i, j, k]
    else:
        b = 0.5 * (v[ia, ja, ka] + v[ia, ja + 1, ka]) if kind == CELL else 0.25 * (
            (v[ia, ja, ka] + v[ia, ja + 1, ka]) + (v[ib, jb, kb] + v[ib, jb + 1, kb]))
    if kind == W_FACE:
        c = w[i, j, k]
    else:
        c = 0.5 * (w[ia, ja, ka] + w[ia, ja, ka + 1]) if kind == CELL else 0.25 * (
            (w[ia, ja, ka] + w[ia, ja, ka + 1]) + (w[ib, jb, kb] + w[ib, jb, kb + 1]))
    return a, b, c


@kernel(parallel=True)
def _sample_field_points(q, ox, oy, oz, inv_dx, points, out):
    """out[p] = q at world point p, with (ox, oy, oz) the world position of sample (0, 0, 0)."""
    for p in prange(points.shape[0]):
        out[p] = trilerp(
            q,
            (points[p, 0] - ox) * inv_dx,
            (points[p, 1] - oy) * inv_dx,
            (points[p, 2] - oz) * inv_dx,
        )


@kernel(parallel=True)
def _sample_mac_points(u, v, w, ox, oy, oz, inv_dx, points, out):
    for p in prange(points.shape[0]):
        a, b, c = velocity_at(u, v, w, ox, oy, oz, inv_dx, points[p, 0], points[p, 1], points[p, 2])
        out[p, 0] = a
        out[p, 1] = b
        out[p, 2] = c


def _points(points) -> np.ndarray:
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {np.shape(points)}")
    return p


def _field(q, name: str) -> np.ndarray:
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.ndim != 3 or min(q.shape) < 1:
        raise ValueError(f"{name} must be a non-empty 3D array, got shape {q.shape}")
    return q


def sample_cell(q: np.ndarray, origin, dx: float, points) -> np.ndarray:
    """Trilinear sample of the cell-centred field ``q`` (nx, ny, nz) at world ``points`` (n, 3), in m.

    Returns an (n,) float64 array. Points outside the cell centres are clamped to the boundary samples.
    """
    q = _field(q, "q")
    p = _points(points)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    out = np.empty(len(p))
    h = float(dx)
    _sample_field_points(
        q, o[0] + CELL_OFFSET[0] * h, o[1] + CELL_OFFSET[1] * h, o[2] + CELL_OFFSET[2] * h, 1.0 / h, p, out
    )
    return out


def sample_mac(u: np.ndarray, v: np.ndarray, w: np.ndarray, origin, dx: float, points) -> np.ndarray:
    """Velocity (m/s) of the MAC field (u, v, w) at world ``points`` (n, 3); returns (n, 3) float64.

    u is (nx+1, ny, nz), v (nx, ny+1, nz), w (nx, ny, nz+1); each component is interpolated
    trilinearly from its own faces and clamped at the domain boundary.
    """
    u, v, w = _field(u, "u"), _field(v, "v"), _field(w, "w")
    nx, ny, nz = u.shape[0] - 1, u.shape[1], u.shape[2]
    if v.shape != (nx, ny + 1, nz) or w.shape != (nx, ny, nz + 1):
        raise ValueError(f"MAC shapes do not agree: u {u.shape}, v {v.shape}, w {w.shape}")
    p = _points(points)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    out = np.empty((len(p), 3))
    _sample_mac_points(u, v, w, o[0], o[1], o[2], 1.0 / float(dx), p, out)
    return out
