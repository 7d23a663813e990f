"""Closest points on a triangle mesh, through a grid of closest triangles.

Each cell of a grid keeps the index of the triangle nearest its centre: exact (brute force) within
``band`` cells of every triangle, then carried outward by fast sweeping (Zhao 2005), each cell trying
its 26 neighbours' triangles in 8 sweep orders until nothing changes (closest-feature propagation, as
Tsai 2002 carries closest points). A point's closest point is then the nearest of the exact closest
points on the triangles of the cells around it, so it is exact wherever one of those cells' triangles
is the point's own, on either side of a medial surface alike.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel


@kernel(inline=True)
def closest_point_on_triangle(px, py, pz, t):
    """The point of triangle t = (3, 3) vertices nearest (px, py, pz) (Ericson, Real-Time Collision
    Detection, §5.1.5)."""
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - t[1, 0], py - t[1, 1], pz - t[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return t[1, 0], t[1, 1], t[1, 2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - t[2, 0], py - t[2, 1], pz - t[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return t[2, 0], t[2, 1], t[2, 2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (t[1, 0] + w * (t[2, 0] - t[1, 0]), t[1, 1] + w * (t[2, 1] - t[1, 1]),
                t[1, 2] + w * (t[2, 2] - t[1, 2]))
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@kernel(inline=True)
def squared_distance_to_triangle(px, py, pz, t):
    """|p - q|^2, q the point of triangle t = (3, 3) vertices nearest p."""
    qx, qy, qz = closest_point_on_triangle(px, py, pz, t)
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2


@kernel
def _seed_band(tris, origin, dx, band, dist2, tri):
    """Exact nearest triangle for every cell within ``band`` cells of a triangle's bounding box."""
    for t in range(tris.shape[0]):
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        for a in range(3):
            mn = min(tris[t, 0, a], min(tris[t, 1, a], tris[t, 2, a]))
            mx = max(tris[t, 0, a], max(tris[t, 1, a], tris[t, 2, a]))
            lo[a] = max(0, int(math.floor((mn - origin[a]) / dx - 0.5 - band)))
            hi[a] = min(dist2.shape[a] - 1, int(math.ceil((mx - origin[a]) / dx - 0.5 + band)))
        for i in range(lo[0], hi[0] + 1):
            x = origin[0] + (i + 0.5) * dx
            for j in range(lo[1], hi[1] + 1):
                y = origin[1] + (j + 0.5) * dx
                for k in range(lo[2], hi[2] + 1):
                    z = origin[2] + (k + 0.5) * dx
                    d = squared_distance_to_triangle(x, y, z, tris[t])
                    if d < dist2[i, j, k]:
                        dist2[i, j, k] = d
                        tri[i, j, k] = t


@kernel
def _sweep(tris, origin, dx, dist2, tri, sx, sy, sz):
    """One Gauss-Seidel pass in the order given by the signs (sx, sy, sz); returns the cells changed."""
    nx, ny, nz = dist2.shape
    changed = 0
    for ii in range(nx):
        i = ii if sx > 0 else nx - 1 - ii
        x = origin[0] + (i + 0.5) * dx
        for jj in range(ny):
            j = jj if sy > 0 else ny - 1 - jj
            y = origin[1] + (j + 0.5) * dx
            for kk in range(nz):
                k = kk if sz > 0 else nz - 1 - kk
                z = origin[2] + (k + 0.5) * dx
                best = dist2[i, j, k]
                bt = tri[i, j, k]
                for di in range(-1, 2):
                    a = i + di
                    if a < 0 or a >= nx:
                        continue
                    for dj in range(-1, 2):
                        b = j + dj
                        if b < 0 or b >= ny:
                            continue
                        for dk in range(-1, 2):
                            c = k + dk
                            if c < 0 or c >= nz:
                                continue
                            t = tri[a, b, c]
                            if t < 0 or t == bt:
                                continue
                            d = squared_distance_to_triangle(x, y, z, tris[t])
                            if d < best:
                                best = d
                                bt = t
                if bt != tri[i, j, k]:
                    tri[i, j, k] = bt
                    dist2[i, j, k] = best
                    changed += 1
    return changed


def closest_triangles(tris: np.ndarray, origin: np.ndarray, dx: float, shape, band: float = 2.0,
                      max_rounds: int = 8) -> np.ndarray:
    """(nx, ny, nz) int32: the index of the triangle of ``tris`` (m, 3, 3) nearest each cell centre."""
    dist2 = np.full(tuple(shape), np.inf)
    tri = np.full(tuple(shape), -1, np.int32)
    tris = np.ascontiguousarray(tris, np.float64)
    origin = np.asarray(origin, np.float64)
    _seed_band(tris, origin, float(dx), float(band), dist2, tri)
    for _ in range(max_rounds):
        changed = 0
        for sx in (1, -1):
            for sy in (1, -1):
                for sz in (1, -1):
                    changed += _sweep(tris, origin, float(dx), dist2, tri, sx, sy, sz)
        if changed == 0:
            break
    return tri


@kernel
def nearest_point(px, py, pz, tris, tri, origin, dx):
    """Closest mesh point to (px, py, pz): the nearest of the closest points on the triangles of the
    2 x 2 x 2 cells around it (clamped to the grid, so a point beyond it reads its border cells)."""
    nx, ny, nz = tri.shape
    i0 = min(max(int(math.floor((px - origin[0]) / dx - 0.5)), 0), max(nx - 2, 0))
    j0 = min(max(int(math.floor((py - origin[1]) / dx - 0.5)), 0), max(ny - 2, 0))
    k0 = min(max(int(math.floor((pz - origin[2]) / dx - 0.5)), 0), max(nz - 2, 0))
    best = np.inf
    bx, by, bz = px, py, pz
    for c in range(8):
        i = min(i0 + (c & 1), nx - 1)
        j = min(j0 + ((c >> 1) & 1), ny - 1)
        k = min(k0 + ((c >> 2) & 1), nz - 1)
        t = tri[i, j, k]
        if t < 0:
            continue
        qx, qy, qz = closest_point_on_triangle(px, py, pz, tris[t])
        d = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
        if d < best:
            best = d
            bx, by, bz = qx, qy, qz
    return bx, by, bz
