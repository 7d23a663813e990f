"""The MAC grid: cell-centred scalars and staggered face velocities, its tiles, and the discrete operators.

Conventions (shared by all of ``bubblebatch.water``): cells (nx, ny, nz) of edge ``dx`` with cell (i, j, k)
centred at ``origin + (i + 0.5, j + 0.5, k + 0.5) dx``; u (nx+1, ny, nz) on the x = origin_x + i dx faces,
v (nx, ny+1, nz) and w (nx, ny, nz+1) likewise; float64, C order, [i, j, k] with i along x. φ is the
signed distance in metres, negative in water.

Tiles are TILE³ = 8³ cells; a tile is *active* when it holds water or touches (26-neighbourhood) a tile
that does. A face component is tiled by the cell on its low side, and the last tile along an axis also
owns the boundary faces (the convention of ``advect``). Everything the water substep computes —
advection, extrapolation, body forces, the pressure system — is limited to active tiles, so the cost
follows the water.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from ..geometry.shapes import TILE, grid_shape  # noqa: F401 (grid_shape re-exported: the domain's cell counts)


def tile_shape(cell_shape) -> tuple[int, int, int]:
    """Tiles along each axis of a grid of ``cell_shape`` cells: ceil(n / TILE)."""
    return tuple(-(-int(n) // TILE) for n in cell_shape)


@dataclass
class MACGrid:
    """Velocity state on the staggered grid; φ and the solvers live elsewhere."""

    shape: tuple[int, int, int]
    dx: float
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    w: np.ndarray

    @classmethod
    def zeros(cls, shape, dx: float, origin) -> MACGrid:
        nx, ny, nz = (int(s) for s in shape)
        return cls(
            (nx, ny, nz), float(dx), np.asarray(origin, np.float64).reshape(3).copy(),
            np.zeros((nx + 1, ny, nz)), np.zeros((nx, ny + 1, nz)), np.zeros((nx, ny, nz + 1)),
        )  # fmt: skip

    def faces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.u, self.v, self.w

    def cell_centers(self) -> np.ndarray:
        """(nx, ny, nz, 3) world positions of the cell centres (m)."""
        axes = [self.origin[a] + (np.arange(n) + 0.5) * self.dx for a, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def copy(self) -> MACGrid:
        return MACGrid(self.shape, self.dx, self.origin.copy(), self.u.copy(), self.v.copy(), self.w.copy())


# ---------------------------------------------------------------------------------------------------
# Discrete operators (whole grid; used by tests, stats and diagnostics)
# ---------------------------------------------------------------------------------------------------


@kernel(parallel=True)
def _divergence(u, v, w, inv_dx, out):
    # (∇·u)_ijk = (u_{i+1/2} - u_{i-1/2} + v_{j+1/2} - v_{j-1/2} + w_{k+1/2} - w_{k-1/2}) / dx
    nx, ny, nz = out.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = (
                    (u[i + 1, j, k] - u[i, j, k]) + (v[i, j + 1, k] - v[i, j, k]) + (w[i, j, k + 1] - w[i, j, k])
                ) * inv_dx


def divergence(u, v, w, dx: float) -> np.ndarray:
    """Cell-centred divergence (1/s) of the MAC velocity; (nx, ny, nz)."""
    out = np.empty(v.shape[:1] + u.shape[1:])
    _divergence(u, v, w, 1.0 / dx, out)
    return out


@kernel(parallel=True)
def _gradient(p, inv_dx, gu, gv, gw):
    # (∇p) on interior faces: (p_i - p_{i-1}) / dx; boundary faces get 0
    nx, ny, nz = p.shape
    for i in prange(nx + 1):
        for j in range(ny + 1):
            for k in range(nz + 1):
                if j < ny and k < nz:
                    gu[i, j, k] = (p[i, j, k] - p[i - 1, j, k]) * inv_dx if 0 < i < nx else 0.0
                if i < nx and k < nz:
                    gv[i, j, k] = (p[i, j, k] - p[i, j - 1, k]) * inv_dx if 0 < j < ny else 0.0
                if i < nx and j < ny:
                    gw[i, j, k] = (p[i, j, k] - p[i, j, k - 1]) * inv_dx if 0 < k < nz else 0.0


def gradient(p, dx: float):
    """Face gradient (units of p per m) of the cell field p: (gu, gv, gw) in MAC shapes, 0 on the box."""
    nx, ny, nz = p.shape
    gu, gv, gw = np.empty((nx + 1, ny, nz)), np.empty((nx, ny + 1, nz)), np.empty((nx, ny, nz + 1))
    _gradient(np.ascontiguousarray(p, np.float64), 1.0 / dx, gu, gv, gw)
    return gu, gv, gw


@kernel(parallel=True)
def _cell_velocity(u, v, w, out):
    nx, ny, nz = out.shape[:3]
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k, 0] = 0.5 * (u[i, j, k] + u[i + 1, j, k])
                out[i, j, k, 1] = 0.5 * (v[i, j, k] + v[i, j + 1, k])
                out[i, j, k, 2] = 0.5 * (w[i, j, k] + w[i, j, k + 1])


def cell_velocity(u, v, w) -> np.ndarray:
    """Cell-centred velocity (nx, ny, nz, 3) in m/s: the mean of each cell's two faces per axis."""
    out = np.empty(v.shape[:1] + u.shape[1:] + (3,))
    _cell_velocity(u, v, w, out)
    return out


# ---------------------------------------------------------------------------------------------------
# Tiles
# ---------------------------------------------------------------------------------------------------


@kernel(inline=True)
def tile_range(t, nt, m):
    """Samples [lo, hi) of tile t (of nt) along an axis with m samples; the last tile takes the rest."""
    lo = t * 8
    hi = m if t == nt - 1 else min(lo + 8, m)
    return lo, hi


@kernel(parallel=True)
def _tiles_with_water(phi, wet):
    tx, ty, tz = wet.shape
    nx, ny, nz = phi.shape
    for a in prange(tx):
        for b in range(ty):
            for c in range(tz):
                found = False
                for i in range(a * 8, min(a * 8 + 8, nx)):
                    for j in range(b * 8, min(b * 8 + 8, ny)):
                        for k in range(c * 8, min(c * 8 + 8, nz)):
                            if phi[i, j, k] < 0.0:
                                found = True
                                break
                        if found:
                            break
                    if found:
                        break
                wet[a, b, c] = found


@kernel(parallel=True)
def _dilate26(src, out):
    tx, ty, tz = src.shape
    for a in prange(tx):
        for b in range(ty):
            for c in range(tz):
                hit = False
                for da in range(max(a - 1, 0), min(a + 2, tx)):
                    for db in range(max(b - 1, 0), min(b + 2, ty)):
                        for dc in range(max(c - 1, 0), min(c + 2, tz)):
                            if src[da, db, dc]:
                                hit = True
                out[a, b, c] = hit


FAR = 1 << 40  # farther than any index: "no True cell seen yet" in _reach_along


@kernel(parallel=True)
def _reach_along(src, r, axis, out):
    """out = the cells within ``r`` cells along ``axis`` of a True cell of ``src`` (one axis of a cube
    dilation). Each line keeps the index of the last True cell behind it and of the next ahead; the
    loops run along k innermost, so every access is contiguous."""
    n0, n1, n2 = src.shape
    if axis == 2:
        for i in prange(n0):
            for j in range(n1):
                last = -FAR
                for k in range(n2):
                    if src[i, j, k]:
                        last = k
                    out[i, j, k] = k - last <= r
                nxt = FAR
                for k in range(n2 - 1, -1, -1):
                    if src[i, j, k]:
                        nxt = k
                    if nxt - k <= r:
                        out[i, j, k] = True
    else:
        outer = n0 if axis == 1 else n1
        m = n1 if axis == 1 else n0
        for sp in prange(outer):
            s = np.int64(sp)  # a prange index may be unsigned
            mark = np.empty(n2, np.int64)
            for half in range(2):
                forward = half == 0
                mark[:] = -FAR if forward else FAR
                for step in range(m):
                    a = np.int64(step if forward else m - 1 - step)
                    i = s if axis == 1 else a
                    j = a if axis == 1 else s
                    for k in range(n2):
                        if src[i, j, k]:
                            mark[k] = a
                        if forward:
                            out[i, j, k] = a - mark[k] <= r
                        elif mark[k] - a <= r:
                            out[i, j, k] = True


@kernel(parallel=True)
def _next_to_along(src, axis, out):
    """out = src or its neighbour either side along ``axis`` (one axis of a one-cell cube dilation):
    the loops have no branch on the data, so they vectorise."""
    n0, n1, n2 = src.shape
    for i in prange(n0):
        for j in range(n1):
            for k in range(n2):
                hit = src[i, j, k]
                if axis == 0:
                    hit = hit | (i > 0 and src[i - 1, j, k]) | (i < n0 - 1 and src[i + 1, j, k])
                elif axis == 1:
                    hit = hit | (j > 0 and src[i, j - 1, k]) | (j < n1 - 1 and src[i, j + 1, k])
                else:
                    hit = hit | (k > 0 and src[i, j, k - 1]) | (k < n2 - 1 and src[i, j, k + 1])
                out[i, j, k] = hit


def dilate_cells(mask: np.ndarray, r: int) -> np.ndarray:
    """The cells within ``r`` cells (Chebyshev) of a True cell of the boolean ``mask``: a cube dilation,
    as scipy.ndimage.maximum_filter(mask, size=2r+1, mode="constant") gives, on the kernel threads."""
    a = np.ascontiguousarray(mask, np.bool_)
    if a.ndim != 3:
        raise ValueError(f"mask must be 3D, got shape {a.shape}")
    r = int(r)
    if r <= 0 or a.size == 0:
        return a.copy()
    b, c = np.empty_like(a), np.empty_like(a)
    if r == 1:  # the closest-point passes' lists: a cheaper kernel than the general reach
        _next_to_along(a, 2, b)
        _next_to_along(b, 1, c)
        _next_to_along(c, 0, b)
        return b
    _reach_along(a, r, 2, b)
    _reach_along(b, r, 1, c)
    _reach_along(c, r, 0, b)
    return b


@kernel(parallel=True)
def _row_extents(mask, first, last):
    """Per row (i, j): the first and last k of a True cell of ``mask`` (-1, -1 if none)."""
    n0, n1, n2 = mask.shape
    for i in prange(n0):
        for j in range(n1):
            f, l = -1, -1
            for k in range(n2):
                if mask[i, j, k]:
                    l = k
                    if f < 0:
                        f = k
            first[i, j] = f
            last[i, j] = l


def extent_rows(first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(n, 4) int64 rows (i, j, k0, k1) from per-(i, j) extents [first, last] (first < 0: no row), C order."""
    ij = np.argwhere(first >= 0)
    rows = np.empty((len(ij), 4), np.int64)
    rows[:, :2] = ij
    rows[:, 2] = first[ij[:, 0], ij[:, 1]]
    rows[:, 3] = last[ij[:, 0], ij[:, 1]] + 1
    return rows


def mask_rows(mask: np.ndarray) -> np.ndarray:
    """(n, 4) rows (i, j, k0, k1) spanning the True cells of the 3D boolean ``mask``, one per row (i, j)
    that has any; the span may hold False cells between them."""
    first = np.empty(mask.shape[:2], np.int64)
    last = np.empty(mask.shape[:2], np.int64)
    _row_extents(mask, first, last)
    return extent_rows(first, last)


@kernel(parallel=True)
def _crossing_slabs(phi, lo, hi):
    """Per x-slab i: the smallest and largest (i, j, k) of the cells on either side of a sign change of
    φ (< 0 against >= 0) to a face neighbour in that slab or the next; lo[i, 0] = -1 if there is none.
    The k loop has no branch on the data (a neighbour past the grid is read as the cell itself, which
    never changes sign), so it vectorises."""
    nx, ny, nz = phi.shape
    for i in prange(nx):
        a0, a1, b0, b1, c0, c1 = nx, -1, ny, -1, nz, -1
        ip = min(i + 1, nx - 1)
        for j in range(ny):
            jp = min(j + 1, ny - 1)
            row_x = False  # a change to the +x neighbour in this row
            row_y = False
            row = False
            for k in range(nz):
                n = phi[i, j, k] < 0.0
                cx = (phi[ip, j, k] < 0.0) != n
                cy = (phi[i, jp, k] < 0.0) != n
                cz = (phi[i, j, min(k + 1, nz - 1)] < 0.0) != n
                hit = cx | cy | cz
                # a change between (i, j, k) and its +ax neighbour: both ends count
                c0 = min(c0, k if hit else nz)
                c1 = max(c1, (k + 1 if cz else k) if hit else -1)
                row_x |= cx
                row_y |= cy
                row |= hit
            if row:
                a0 = min(a0, i)
                a1 = max(a1, i + 1 if row_x else i)
                b0 = min(b0, j)
                b1 = max(b1, j + 1 if row_y else j)
        lo[i, 0], lo[i, 1], lo[i, 2] = (a0, b0, c0) if a1 >= 0 else (-1, -1, -1)
        hi[i, 0], hi[i, 1], hi[i, 2] = a1, b1, c1


def crossing_box(phi: np.ndarray, margin: int):
    """Slices of the bounding box of the sign changes of φ grown by ``margin`` cells (None if none)."""
    nx = phi.shape[0]
    lo = np.empty((nx, 3), np.int64)
    hi = np.empty((nx, 3), np.int64)
    _crossing_slabs(phi, lo, hi)
    some = lo[:, 0] >= 0
    if not some.any():
        return None
    first, last = lo[some].min(axis=0), hi[some].max(axis=0)
    return tuple(slice(max(int(first[e]) - margin, 0), min(int(last[e]) + margin + 1, phi.shape[e])) for e in range(3))


def water_tiles(phi: np.ndarray) -> np.ndarray:
    """Boolean (tx, ty, tz): the tiles holding at least one water cell (φ < 0)."""
    wet = np.empty(tile_shape(phi.shape), dtype=np.bool_)
    _tiles_with_water(np.ascontiguousarray(phi, np.float64), wet)
    return wet


def dilate_tiles(mask: np.ndarray) -> np.ndarray:
    """The tiles of ``mask`` and their 26 neighbours."""
    out = np.empty_like(mask, dtype=np.bool_)
    _dilate26(np.ascontiguousarray(mask, np.bool_), out)
    return out


def active_tiles(phi: np.ndarray) -> np.ndarray:
    """Boolean (tx, ty, tz): tiles holding water or next to one that does."""
    return dilate_tiles(water_tiles(phi))


def tile_list(mask: np.ndarray) -> np.ndarray:
    """(n, 3) int64 tile indices of the True tiles, in C order (the order kernels visit them)."""
    return np.ascontiguousarray(np.argwhere(mask), dtype=np.int64)


@kernel(parallel="auto")
def zero_rows(rows, q):
    """q = 0 on the rows (i, j, k0, k1): samples (i, j, k0) ... (i, j, k1 - 1)."""
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        # a slice, not q[i, j, k] for k in k0..k1-1, whose wrap-around select keeps the loop scalar
        q[i, j, k0:k1] = 0.0


@kernel(parallel=True)
def _add_to_tiles(q, value, nt, tiles):
    # q += value on the samples of the listed tiles (a face array is tiled by its low-side cell)
    for t in prange(tiles.shape[0]):
        i0, i1 = tile_range(tiles[t, 0], nt[0], q.shape[0])
        j0, j1 = tile_range(tiles[t, 1], nt[1], q.shape[1])
        k0, k1 = tile_range(tiles[t, 2], nt[2], q.shape[2])
        for i in range(i0, i1):
            for j in range(j0, j1):
                for k in range(k0, k1):
                    q[i, j, k] += value


@kernel(parallel=True)
def _fill_tiles(q, value, nt, tiles):
    for t in prange(tiles.shape[0]):
        i0, i1 = tile_range(tiles[t, 0], nt[0], q.shape[0])
        j0, j1 = tile_range(tiles[t, 1], nt[1], q.shape[1])
        k0, k1 = tile_range(tiles[t, 2], nt[2], q.shape[2])
        for i in range(i0, i1):
            for j in range(j0, j1):
                for k in range(k0, k1):
                    q[i, j, k] = value


def add_to_tiles(q: np.ndarray, value: float, tiles: np.ndarray, cell_shape) -> None:
    """In place: q += value on the samples (cells or faces) of the (n, 3) tile list."""
    _add_to_tiles(q, float(value), np.array(tile_shape(cell_shape), np.int64), tiles)


def fill_tiles(q: np.ndarray, value: float, tiles: np.ndarray, cell_shape) -> None:
    """In place: q = value on the samples (cells or faces) of the (n, 3) tile list."""
    _fill_tiles(q, float(value), np.array(tile_shape(cell_shape), np.int64), tiles)


# ---------------------------------------------------------------------------------------------------
# Time-step limit
# ---------------------------------------------------------------------------------------------------


@kernel(parallel=True)
def _water_face_speed(u, v, w, wet, out):
    # max |face velocity| over the faces with a ``wet`` cell on at least one side, per i-slab
    nx, ny, nz = wet.shape
    for i in prange(nx + 1):
        m = 0.0
        for j in range(ny + 1):
            for k in range(nz + 1):
                if j < ny and k < nz:
                    if (i < nx and wet[i, j, k]) or (i > 0 and wet[i - 1, j, k]):
                        m = max(m, abs(u[i, j, k]))
                if i < nx and k < nz:
                    if (j < ny and wet[i, j, k]) or (j > 0 and wet[i, j - 1, k]):
                        m = max(m, abs(v[i, j, k]))
                if i < nx and j < ny:
                    if (k < nz and wet[i, j, k]) or (k > 0 and wet[i, j, k - 1]):
                        m = max(m, abs(w[i, j, k]))
        out[i] = m


@kernel(parallel=True)
def _bulk_water(phi, min_neighbours, out):
    # water cells (phi < 0) with at least min_neighbours water cells among their 26 neighbours
    nx, ny, nz = phi.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = False
                if not phi[i, j, k] < 0.0:
                    continue
                count = -1  # the cell itself
                for a in range(max(i - 1, 0), min(i + 2, nx)):
                    for b in range(max(j - 1, 0), min(j + 2, ny)):
                        for c in range(max(k - 1, 0), min(k + 2, nz)):
                            if phi[a, b, c] < 0.0:
                                count += 1
                out[i, j, k] = count >= min_neighbours


def max_water_speed(u, v, w, phi, min_neighbours: int = 0) -> float:
    """Largest |face velocity| (m/s) on faces touching water (max is exact, so thread-count independent);
    with ``min_neighbours`` > 0, touching water cells that have at least that many water cells among their
    26 neighbours, so that the faces of drops, filaments and one-cell sheets are left out."""
    phi = np.ascontiguousarray(phi, np.float64)
    if min_neighbours > 0:
        wet = np.empty(phi.shape, np.bool_)
        _bulk_water(phi, int(min_neighbours), wet)
    else:
        wet = phi < 0.0
    out = np.zeros(phi.shape[0] + 1)
    _water_face_speed(u, v, w, wet, out)
    return float(out.max()) if out.size else 0.0


def cfl_dt(max_speed: float, dx: float, cfl: float, gravity: float) -> float:
    """dt = cfl·dx / (max|u| + sqrt(5 dx g)).

    The gravity term (Bridson, *Fluid Simulation for Computer Graphics*, 2nd ed.) bounds the
    speed gravity adds within the step, so a fluid at rest still gets a finite dt.
    """
    speed = abs(max_speed) + math.sqrt(5.0 * dx * abs(gravity))
    return math.inf if speed == 0.0 else cfl * dx / speed
