"""Semi-Lagrangian and BFECC advection of cell-centred scalars and MAC velocities.

Semi-Lagrangian (SL): each sample is traced back through the MAC velocity with the midpoint rule (RK2),
    x_mid = x - dt/2 u(x),    x_b = x - dt u(x_mid),
and takes the trilinear value of the old field at x_b. Unconditionally stable, first order, diffusive.

BFECC (Kim, Liu, Llamas & Rossignac 2005, "FlowFixer: using BFECC for fluid simulation", eqs. 1-3):
    q^ = A(q^n)                        forward SL step
    q_ = A^R(q^)                       backward SL step (velocity reversed, i.e. dt -> -dt)
    q~ = q^n + (q^n - q_) / 2          error compensation
    q^{n+1} = A(q~)                    forward SL step of the compensated field
with the limiter of Selle et al. 2008 (Unconditionally stable MacCormack, §4): where the result leaves
the min/max of the 2x2x2 samples of q^n that the SL step blends, the SL value is used instead, so the
scheme creates no new extrema.

Both schemes can be restricted to active tiles of TILE^3 cells (a boolean mask of shape
ceil((nx, ny, nz) / TILE)), so that the cost follows the water. Samples outside the active tiles keep
their old values. BFECC's intermediate fields are computed on the mask dilated by two and one tiles,
so the result on active tiles is the whole-grid result whenever |u| dt is at most TILE cells.

Within the tiles a ``Band`` of the signed distance φ narrows the work further to the samples the
substep needs: φ only near its zero crossing (redistancing rebuilds the rest), the velocity only in
the water and the air just beside it (the next extrapolation rebuilds the rest). The traces run in
the sample grid's index space; the first of the two velocity reads is at the sample itself, where
the trilinear weights are 0 or 1/2.

A MAC face component is tiled by the cells on its low side: u faces i = 8t .. 8t+7 belong to tile t
along x, and the last tile also owns the boundary faces i = nx.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange
from scipy import ndimage

from bubblebatch.jit import kernel

from . import scratch as work
from .grid import TILE, tile_shape, zero_rows
from .sampling import (
    CELL, U_FACE, V_FACE, W_FACE, trilerp, trilerp_minmax, velocity_at_index, velocity_at_sample,
)  # fmt: skip

SCHEMES = ("sl", "bfecc")
AIR_SCRATCH = "air_"  # the prefix of the scratch names of the open-top copies (_with_air_above)


# ---------------------------------------------------------------------------------------------------
# Serial per-sample kernels
# ---------------------------------------------------------------------------------------------------


@kernel(inline=True)
def backtrace_sample(u, v, w, kind, i, j, k, dt_dx):
    """Departure point, in the sample grid's own index space, of sample (i, j, k) of grid ``kind``.

    Midpoint rule (RK2): x_mid = x - dt/2 u(x), x_b = x - dt u(x_mid), with ``dt_dx`` = dt / dx. The
    first velocity is read at the sample itself (``velocity_at_sample``); the second is trilinear.
    """
    a, b, c = velocity_at_sample(u, v, w, kind, i, j, k)
    sx = 0.0 if kind == U_FACE else 0.5
    sy = 0.0 if kind == V_FACE else 0.5
    sz = 0.0 if kind == W_FACE else 0.5
    a, b, c = velocity_at_index(u, v, w, i + sx - 0.5 * dt_dx * a, j + sy - 0.5 * dt_dx * b,
                                k + sz - 0.5 * dt_dx * c)
    return i - dt_dx * a, j - dt_dx * b, k - dt_dx * c


@kernel(inline=True)
def needed(phi, kind, sel, limit, i, j, k):
    """Whether sample (i, j, k) of grid ``kind`` is inside the band ``sel`` selects (see ``Band``).

    sel 0: every sample; 1: a cell with |φ| < limit; 2: a face with φ < limit on one of its two cells.
    """
    if sel == 0:
        return True
    if sel == 1:
        return abs(phi[i, j, k]) < limit
    nx, ny, nz = phi.shape
    lo = np.inf
    hi = np.inf
    if kind == U_FACE:
        if i > 0:
            lo = phi[i - 1, j, k]
        if i < nx:
            hi = phi[i, j, k]
    elif kind == V_FACE:
        if j > 0:
            lo = phi[i, j - 1, k]
        if j < ny:
            hi = phi[i, j, k]
    else:
        if k > 0:
            lo = phi[i, j, k - 1]
        if k < nz:
            hi = phi[i, j, k]
    return min(lo, hi) < limit


@kernel(inline=True)
def _tile_of(m, nt):
    """The tile (along one axis) that owns sample m: the tile of its low-side cell, the last tile also
    owning the boundary face."""
    return min(m // TILE, nt - 1)


# One row of samples (i, j, k0..k1) of each pass. Inlined into a row kernel per sample grid with
# ``kind`` a constant, so that each copy's loop has no branch on it and vectorises.


@kernel(inline=True)
def _sl_row(q, u, v, w, kind, dt_dx, i, j, k0, k1, out):
    for k in range(k0, k1):
        a, b, c = backtrace_sample(u, v, w, kind, i, j, k, dt_dx)
        out[i, j, k] = trilerp(q, a, b, c)


@kernel(inline=True)
def _forward_row(q, u, v, w, kind, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz):
    for k in range(k0, k1):
        a, b, c = backtrace_sample(u, v, w, kind, i, j, k, dt_dx)
        gx[i, j, k] = a
        gy[i, j, k] = b
        gz[i, j, k] = c
        q_hat[i, j, k] = trilerp(q, a, b, c)


@kernel(inline=True)
def _compensate_row(q, q_hat, u, v, w, kind, dt_dx, i, j, k0, k1, q_tilde):
    for k in range(k0, k1):
        a, b, c = backtrace_sample(u, v, w, kind, i, j, k, -dt_dx)
        q_tilde[i, j, k] = q[i, j, k] + 0.5 * (q[i, j, k] - trilerp(q_hat, a, b, c))


# One compiled row function per pass and sample grid, each a serial kernel of its own: the prange
# drivers below then stay small, since Numba's parallel compilation is slow on large drivers.


@kernel
def _sl_row_cell(q, u, v, w, dt_dx, i, j, k0, k1, out):
    _sl_row(q, u, v, w, CELL, dt_dx, i, j, k0, k1, out)


@kernel
def _sl_row_u(q, u, v, w, dt_dx, i, j, k0, k1, out):
    _sl_row(q, u, v, w, U_FACE, dt_dx, i, j, k0, k1, out)


@kernel
def _sl_row_v(q, u, v, w, dt_dx, i, j, k0, k1, out):
    _sl_row(q, u, v, w, V_FACE, dt_dx, i, j, k0, k1, out)


@kernel
def _sl_row_w(q, u, v, w, dt_dx, i, j, k0, k1, out):
    _sl_row(q, u, v, w, W_FACE, dt_dx, i, j, k0, k1, out)


@kernel
def _forward_row_cell(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz):
    _forward_row(q, u, v, w, CELL, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)


@kernel
def _forward_row_u(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz):
    _forward_row(q, u, v, w, U_FACE, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)


@kernel
def _forward_row_v(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz):
    _forward_row(q, u, v, w, V_FACE, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)


@kernel
def _forward_row_w(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz):
    _forward_row(q, u, v, w, W_FACE, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)


@kernel
def _compensate_row_cell(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde):
    _compensate_row(q, q_hat, u, v, w, CELL, dt_dx, i, j, k0, k1, q_tilde)


@kernel
def _compensate_row_u(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde):
    _compensate_row(q, q_hat, u, v, w, U_FACE, dt_dx, i, j, k0, k1, q_tilde)


@kernel
def _compensate_row_v(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde):
    _compensate_row(q, q_hat, u, v, w, V_FACE, dt_dx, i, j, k0, k1, q_tilde)


@kernel
def _compensate_row_w(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde):
    _compensate_row(q, q_hat, u, v, w, W_FACE, dt_dx, i, j, k0, k1, q_tilde)


# ---------------------------------------------------------------------------------------------------
# prange drivers over rows (i, j, k0, k1) of samples: each row is written by one iteration alone, so
# the bits do not depend on the thread count. Samples in no row keep what the output array held.
# ---------------------------------------------------------------------------------------------------


@kernel(parallel=True)
def _sl_rows(q, u, v, w, kind, dt_dx, rows, out):
    """out = q at the departure points (the SL update; the trace is not stored)."""
    for r in prange(rows.shape[0]):
        i, j, k0, k1 = rows[r, 0], rows[r, 1], rows[r, 2], rows[r, 3]
        if kind == CELL:
            _sl_row_cell(q, u, v, w, dt_dx, i, j, k0, k1, out)
        elif kind == U_FACE:
            _sl_row_u(q, u, v, w, dt_dx, i, j, k0, k1, out)
        elif kind == V_FACE:
            _sl_row_v(q, u, v, w, dt_dx, i, j, k0, k1, out)
        else:
            _sl_row_w(q, u, v, w, dt_dx, i, j, k0, k1, out)


@kernel(parallel=True)
def _forward_rows(q, u, v, w, kind, dt_dx, rows, q_hat, gx, gy, gz):
    """BFECC's first step q^ = A(q^n), keeping the departure points for the last step."""
    for r in prange(rows.shape[0]):
        i, j, k0, k1 = rows[r, 0], rows[r, 1], rows[r, 2], rows[r, 3]
        if kind == CELL:
            _forward_row_cell(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)
        elif kind == U_FACE:
            _forward_row_u(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)
        elif kind == V_FACE:
            _forward_row_v(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)
        else:
            _forward_row_w(q, u, v, w, dt_dx, i, j, k0, k1, q_hat, gx, gy, gz)


@kernel(parallel=True)
def _compensate_rows(q, q_hat, u, v, w, kind, dt_dx, rows, q_tilde):
    """BFECC's backward step and error compensation in one pass: q_ = A^R(q^), q~ = q^n + (q^n - q_)/2."""
    for r in prange(rows.shape[0]):
        i, j, k0, k1 = rows[r, 0], rows[r, 1], rows[r, 2], rows[r, 3]
        if kind == CELL:
            _compensate_row_cell(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde)
        elif kind == U_FACE:
            _compensate_row_u(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde)
        elif kind == V_FACE:
            _compensate_row_v(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde)
        else:
            _compensate_row_w(q, q_hat, u, v, w, dt_dx, i, j, k0, k1, q_tilde)


@kernel(parallel=True)
def _limited_rows(q, q_tilde, gx, gy, gz, rows, out):
    """Last BFECC step, A(q~), reverting to the SL value A(q^n) outside the stencil's min/max."""
    for r in prange(rows.shape[0]):
        i, j, k0, k1 = rows[r, 0], rows[r, 1], rows[r, 2], rows[r, 3]
        for k in range(k0, k1):
            a = gx[i, j, k]
            b = gy[i, j, k]
            c = gz[i, j, k]
            val = trilerp(q_tilde, a, b, c)
            lo, hi = trilerp_minmax(q, a, b, c)
            if val < lo or val > hi or val != val:
                val = trilerp(q, a, b, c)
            out[i, j, k] = val


# ---------------------------------------------------------------------------------------------------
# Rows of a pass: the runs along k of the samples in the tile mask and the band
# ---------------------------------------------------------------------------------------------------


@kernel(inline=True)
def _level(tile_masks, nt, phi, kind, sel, limits, i, j, k):
    """The first pass (0, 1, 2, ...) whose tile mask and band hold sample (i, j, k); len(limits) if none.
    Each pass's tiles and band contain the previous one's."""
    ti, tj, tk = _tile_of(i, nt[0]), _tile_of(j, nt[1]), _tile_of(k, nt[2])
    for p in range(limits.shape[0]):
        if tile_masks[p, ti, tj, tk] and needed(phi, kind, sel, limits[p], i, j, k):
            return p
    return limits.shape[0]


@kernel(parallel=True)
def _count_runs(shape, tile_masks, nt, phi, kind, sel, limits, levels, counts):
    """levels[i, j, k]: the first pass that holds sample (i, j, k) (``_level``), left unwritten in the
    tiles outside the widest pass; counts[p, i]: the runs along k of pass p's samples in slab i."""
    npass = limits.shape[0]
    for i in prange(shape[0]):
        ti = _tile_of(i, nt[0])
        for j in range(shape[1]):
            tj = _tile_of(j, nt[1])
            prev = npass
            for tk in range(nt[2]):
                ka = tk * TILE
                kb = shape[2] if tk == nt[2] - 1 else ka + TILE  # the last tile owns the boundary face
                if not tile_masks[npass - 1, ti, tj, tk]:
                    prev = npass  # outside the widest pass's tiles (which hold every other pass's)
                    continue
                for k in range(ka, kb):
                    lev = _level(tile_masks, nt, phi, kind, sel, limits, i, j, k)
                    levels[i, j, k] = lev
                    for p in range(lev, prev):
                        counts[p, i] += 1  # a run of pass p starts here
                    prev = lev


@kernel(inline=True)
def _close_runs(rows, r, start, i, j, k, p0, p1):
    """Close the open runs of passes p0..p1-1 at k (exclusive end), appending them to ``rows``."""
    for p in range(p0, p1):
        rows[p, r[p], 0] = i
        rows[p, r[p], 1] = j
        rows[p, r[p], 2] = start[p]
        rows[p, r[p], 3] = k
        r[p] += 1


@kernel(parallel=True)
def _fill_runs(levels, npass, tile_masks, nt, offsets, rows):
    """rows[p][offsets[p, i]...]: the runs (i, j, k0, k1) of pass p in slab i, in C order. Tiles outside
    the widest pass hold no sample of any pass (``_count_runs``) and are not read."""
    nx, ny, nz = levels.shape
    for i in prange(nx):
        ti = _tile_of(i, nt[0])
        r = offsets[:, i].copy()
        start = np.empty(npass, np.int64)
        for j in range(ny):
            tj = _tile_of(j, nt[1])
            prev = npass
            for tk in range(nt[2]):
                ka = tk * TILE
                kb = nz if tk == nt[2] - 1 else ka + TILE
                if not tile_masks[npass - 1, ti, tj, tk]:
                    _close_runs(rows, r, start, i, j, ka, prev, npass)
                    prev = npass
                    continue
                for k in range(ka, kb):
                    lev = levels[i, j, k]
                    for p in range(lev, prev):
                        start[p] = k  # runs of passes lev..prev-1 open
                    _close_runs(rows, r, start, i, j, k, prev, lev)  # runs of passes prev..lev-1 close
                    prev = lev
            _close_runs(rows, r, start, i, j, nz, prev, npass)


@kernel
def _row_extents(rows, lo, hi):
    """lo[i, j], hi[i, j]: the first and last k of the rows (i, j, k0, k1) in column (i, j); lo and hi
    come in as (nz, -1), the extent of no row."""
    for r in range(rows.shape[0]):
        i, j = rows[r, 0], rows[r, 1]
        lo[i, j] = min(lo[i, j], rows[r, 2])
        hi[i, j] = max(hi[i, j], rows[r, 3] - 1)


@kernel(parallel=True)
def _spread_along(lo, hi, r, axis, lo2, hi2):
    """lo2, hi2: the min of lo and the max of hi over the columns within r along ``axis`` (0 or 1)."""
    nx, ny = lo.shape
    for i in prange(nx):
        for j in range(ny):
            a, b = lo[i, j], hi[i, j]
            m, n = (i, nx) if axis == 0 else (j, ny)
            for t in range(max(m - r, 0), min(m + r + 1, n)):
                a = min(a, lo[t, j] if axis == 0 else lo[i, t])
                b = max(b, hi[t, j] if axis == 0 else hi[i, t])
            lo2[i, j], hi2[i, j] = a, b


def _spread_extents(lo, hi, r, lo2, hi2):
    """lo, hi: the min of lo and the max of hi over the columns within r (Chebyshev) in (i, j), one
    axis at a time through lo2 and hi2."""
    _spread_along(lo, hi, r, np.int64(1), lo2, hi2)
    _spread_along(lo2, hi2, r, np.int64(0), lo, hi)


@kernel
def _clip_rows(rows, lo, hi, r, out):
    """out[:n]: each row (i, j, k0, k1) cut to [lo - r, hi + r] of its column, in order, empty ones
    dropped; returns n."""
    n = 0
    for q in range(rows.shape[0]):
        i, j = rows[q, 0], rows[q, 1]
        k0 = max(rows[q, 2], lo[i, j] - r)
        k1 = min(rows[q, 3], hi[i, j] + r + 1)
        if k0 < k1:
            out[n, 0], out[n, 1], out[n, 2], out[n, 3] = i, j, k0, k1
            n += 1
    return n


def _within_reach(passes: list[np.ndarray], shape, r: int) -> list[np.ndarray]:
    """The rows of each pass p >= 1 cut to the samples within r along every axis of a sample of pass
    p - 1 (itself cut first): per column, the k interval of pass p - 1's rows in the columns within
    r in (i, j), grown by r. A bounding interval, so the cut keeps every such sample (and perhaps a
    few more); each pass still holds the one before."""
    out = [passes[0]]
    lo, hi = np.empty((2, shape[0], shape[1]), np.int64)
    lo2, hi2 = np.empty_like(lo), np.empty_like(hi)
    for rows in passes[1:]:
        lo.fill(shape[2])
        hi.fill(-1)
        _row_extents(out[-1], lo, hi)
        _spread_extents(lo, hi, np.int64(r), lo2, hi2)
        cut = np.empty_like(rows)
        out.append(cut[: _clip_rows(rows, lo, hi, np.int64(r), cut)])
    return out


def pass_rows(shape, tile_masks, phi, kind: int, sel: int, limits, reach_cells: int = -1) -> list[np.ndarray]:
    """For each pass p: (n_p, 4) int64 rows (i, j, k0, k1), in C order, of the samples of a grid of
    ``shape`` and ``kind`` in the tiles of ``tile_masks[p]`` and the band ``needed(..., limits[p])``.
    Each pass must contain the previous one (growing masks and limits).

    With ``reach_cells`` r >= 0 the rows of each pass p >= 1 are cut to the samples within r of pass
    p - 1 along every axis (``_within_reach``): those that pass p - 1's traces and stencils can read,
    when none reaches further than r. This matters where φ is capped (redistanced in a narrow band):
    once a pass's limit is past the cap, every capped cell of its tiles passes the band's test."""
    shape = np.array(shape, np.int64)
    masks = np.ascontiguousarray(tile_masks, np.bool_)
    nt = np.array(masks.shape[1:], np.int64)
    limits = np.ascontiguousarray(limits, np.float64)
    npass = len(limits)
    counts = np.zeros((npass, shape[0]), np.int64)
    levels = np.empty(tuple(shape), np.int8)
    _count_runs(shape, masks, nt, phi, kind, sel, limits, levels, counts)
    offsets = np.zeros_like(counts)
    np.cumsum(counts[:, :-1], axis=1, out=offsets[:, 1:])
    rows = np.empty((npass, int(counts.sum(axis=1).max(initial=0)), 4), np.int64)
    _fill_runs(levels, np.int64(npass), masks, nt, offsets, rows)
    passes = [rows[p, : counts[p].sum()] for p in range(npass)]
    return _within_reach(passes, shape, int(reach_cells)) if reach_cells >= 0 and npass > 1 else passes


# ---------------------------------------------------------------------------------------------------
# Orchestration
# ---------------------------------------------------------------------------------------------------


def tiles_covering(cell_mask: np.ndarray) -> np.ndarray:
    """Boolean tile mask: the tiles that contain at least one True cell of ``cell_mask`` (nx, ny, nz)."""
    cell_mask = np.asarray(cell_mask, dtype=bool)
    nt = tile_shape(cell_mask.shape)
    padded = np.zeros(tuple(n * TILE for n in nt), dtype=bool)
    padded[tuple(slice(0, s) for s in cell_mask.shape)] = cell_mask
    return padded.reshape(nt[0], TILE, nt[1], TILE, nt[2], TILE).any(axis=(1, 3, 5))


def _dilated(mask: np.ndarray, nt, dilate: int) -> np.ndarray:
    """The tile mask grown by ``dilate`` rings of its 26 neighbours."""
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != tuple(nt):
        raise ValueError(f"tile mask has shape {mask.shape}, expected {tuple(nt)}")
    if dilate:
        mask = ndimage.binary_dilation(mask, structure=np.ones((3, 3, 3), bool), iterations=dilate)
    return mask


def _check_mac(u, v, w):
    u = np.ascontiguousarray(u, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    w = np.ascontiguousarray(w, dtype=np.float64)
    nx, ny, nz = u.shape[0] - 1, u.shape[1], u.shape[2]
    if u.ndim != 3 or v.shape != (nx, ny + 1, nz) or w.shape != (nx, ny, nz + 1):
        raise ValueError(f"MAC shapes do not agree: u {u.shape}, v {v.shape}, w {w.shape}")
    return u, v, w, (nx, ny, nz)


@dataclass(frozen=True)
class Band:
    """The samples an advection call must get right, as a band of the signed distance φ (m).

    For a cell-centred scalar: the cells with |φ| < ``near``; for the MAC velocity: the faces with
    φ < ``near`` on one of their two cells (the water and the air within ``near`` of it). ``reach`` (m)
    bounds how far one trace and its trilinear stencil reach (|u|max dt + 2 dx): BFECC's intermediate
    fields are computed out to ``near + reach`` and ``near + 2 reach``, and within floor(reach / dx)
    samples of the pass they serve (``pass_rows``), so that inside the band the result is the
    whole-grid result whenever φ is a distance (or underestimates it). Samples outside keep their old
    values.
    """

    phi: np.ndarray
    near: float
    reach: float


class _Advector:
    """One advection call's geometry: the velocity, and the rows of samples of each pass."""

    def __init__(self, u, v, w, dx, dt, cell_shape, tiles, band, scratch=None):
        self.u, self.v, self.w = u, v, w
        self.scratch = scratch
        self.dx = float(dx)
        self.dt_dx = float(dt) / float(dx)
        self.nt = np.array(tile_shape(cell_shape), dtype=np.int64)
        self.tiles = None if tiles is None else _dilated(tiles, self.nt, 0)
        self.band = band
        if band is None:
            self.phi = np.zeros((1, 1, 1))
        else:
            self.phi = np.ascontiguousarray(band.phi, dtype=np.float64)
            if self.phi.shape != tuple(cell_shape):
                raise ValueError(f"band φ has shape {self.phi.shape}, the MAC grid has {tuple(cell_shape)} cells")

    def _rows(self, shape, kind, passes: int) -> list[np.ndarray]:
        """Rows of each pass p < ``passes``, whose samples reach p traces beyond the result's."""
        masks = np.empty((passes,) + tuple(self.nt), np.bool_)
        for p in range(passes):
            masks[p] = True if self.tiles is None else _dilated(self.tiles, self.nt, p)
        if self.band is None:
            return pass_rows(shape, masks, self.phi, kind, 0, np.zeros(passes))
        limits = self.band.near + np.arange(passes) * self.band.reach
        # a trace and its stencil reach at most band.reach: floor(reach / dx) samples along an axis
        reach_cells = int(self.band.reach / self.dx + 1e-9) if self.band.reach > 0.0 else -1
        return pass_rows(shape, masks, self.phi, kind, 1 if kind == CELL else 2, limits, reach_cells)

    def advect(self, q, kind, scheme, out_scratch: str | None = None, out=None):
        """The advected ``q``: a new array, the scratch view named ``out_scratch``, or ``out``."""
        u, v, w = self.u, self.v, self.w
        sc = self.scratch
        if out is None:
            out = work.copy(sc, out_scratch, q)
        else:
            work.copy_into(out, q)
        if scheme == "sl":
            (final,) = self._rows(q.shape, kind, 1)
            _sl_rows(q, u, v, w, kind, self.dt_dx, final, out)
            return out
        # BFECC (Kim et al. 2005, eqs. 1-3) with the extrema limiter.
        # q^ is read only within `wide` (the traces and stencils from `mid`), q~ only within `mid`. Outside
        # they are zero: scratch views kept zero between calls, each pass putting back the zeros it
        # overwrote, which costs the rows rather than the grid (a whole-grid copy of q each, before)
        final, mid, wide = self._rows(q.shape, kind, 3)
        q_hat = work.zeros(sc, work.SHARED_ZEROS[0], q.shape)
        g = [work.empty(sc, "bfecc_trace_" + a, q.shape) for a in "xyz"]
        _forward_rows(q, u, v, w, kind, self.dt_dx, wide, q_hat, *g)  # q^ = A(q^n)
        q_tilde = work.zeros(sc, work.SHARED_ZEROS[1], q.shape)
        _compensate_rows(q, q_hat, u, v, w, kind, self.dt_dx, mid, q_tilde)  # q~ = q^n + (q^n - q_)/2
        _limited_rows(q, q_tilde, *g, final, out)  # q^{n+1} = A(q~)
        zero_rows(wide, q_hat)
        zero_rows(mid, q_tilde)
        return out


def _check_scheme(scheme: str) -> str:
    if scheme not in SCHEMES:
        raise ValueError(f"unknown advection scheme {scheme!r}; expected one of {SCHEMES}")
    return scheme


@kernel(parallel=True)
def _stack_layer(a, extra, axis, out):
    """out = a with the one-layer array ``extra`` appended along ``axis`` (np.concatenate, threaded).
    Element loops rather than slice copies, which Numba compiles more slowly."""
    n0, n1, n2 = a.shape
    for i in prange(out.shape[0]):
        for j in range(out.shape[1]):
            for k in range(out.shape[2]):
                if axis == 0:
                    out[i, j, k] = a[i, j, k] if i < n0 else extra[0, j, k]
                elif axis == 1:
                    out[i, j, k] = a[i, j, k] if j < n1 else extra[i, 0, k]
                else:
                    out[i, j, k] = a[i, j, k] if k < n2 else extra[i, j, 0]


def _with_air_above(q, u, v, w, dx, tiles, band, axis: int, scratch=None):
    """The arrays of a scalar advection grown by one layer of cells above the top along ``axis``: φ's
    air ghost there (levelset.open_top_ghost), the velocity continued from the top cells and faces,
    the tile mask and the band's φ likewise (in ``scratch`` views, if given)."""
    from .levelset import open_top_ghost

    def grow(name, a, extra):
        shape = list(a.shape)
        shape[axis] += 1
        out = work.empty(scratch, name, shape)
        _stack_layer(a, np.ascontiguousarray(extra), axis, out)
        return out

    def top(a):
        return np.take(a, [a.shape[axis] - 1], axis=axis)

    q2 = grow(AIR_SCRATCH + "q", q, open_top_ghost(q, dx, axis))
    u2, v2, w2 = (grow(AIR_SCRATCH + name, c, top(c)) for name, c in zip("uvw", (u, v, w)))
    if tiles is not None:
        mask = np.zeros(tile_shape(q2.shape), bool)
        mask[tuple(slice(0, m) for m in np.shape(tiles))] = tiles
        tiles = mask
    if band is not None:
        grown = q2 if band.phi is q else grow(AIR_SCRATCH + "band", band.phi, open_top_ghost(band.phi, dx, axis))
        band = Band(grown, band.near, band.reach)
    return q2, u2, v2, w2, tiles, band


def _reaches_top(tiles, cells, axis: int) -> bool:
    """Whether an advection on the tile mask ``tiles`` (None: all) can read above the top along ``axis``.

    The passes compute samples in the tiles dilated by at most two (``_Advector._rows``), and a trace
    with its stencil reaches at most cfl + 1 <= 5 cells from its sample (WaterSettings.cfl <= 4), so
    with no tile of the mask dilated by three in the top layer of tiles, no read comes within a tile
    of the top: the air above it is never read, and advecting without it gives the same bits."""
    if tiles is None:
        return True
    nt = tile_shape(cells)
    wide = _dilated(tiles, nt, 3)
    return bool(np.take(wide, [nt[axis] - 1], axis=axis).any())


def _check_out(out, shape, *inputs):
    """``out``, if given: a C-contiguous float64 array of ``shape`` that shares no memory with the inputs."""
    if out is None:
        return None
    work.check_out(out, shape)
    if any(np.may_share_memory(out, a) for a in inputs):
        raise ValueError("out must not share memory with the fields that advection reads")
    return out


def advect_scalar(q, u, v, w, origin, dx: float, dt: float, scheme: str = "sl", tiles=None,
                  band: Band | None = None, air_above: int | None = None,
                  scratch: work.Scratch | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """Advect the cell-centred scalar ``q`` (nx, ny, nz) over ``dt`` seconds through the MAC velocity.

    ``scheme`` is "sl" (semi-Lagrangian, RK2 trace) or "bfecc" (with the min/max limiter). ``tiles`` is
    an optional boolean mask of shape ``tile_shape(q.shape)``; cells outside it keep their values, as do
    cells outside the optional ``band`` (cells with |band.phi| < band.near are advected). Returns a new
    array. The grid is uniform, so ``origin`` only names where it is; the traces run in index space.

    ``air_above`` (an axis) makes the top of the box along it open to air for a level set ``q``:
    departure points above the top cells read one layer of air (levelset.open_top_ghost) instead of the
    top cells themselves. Sampling clamps to the outermost samples, which is right at a wall but turns
    an open top into an inflow: water falling away from the top traces back above the box, reads its
    own value and stays water.
    Where no trace can come near the top (``_reaches_top``: no tile within three of it) the air is
    not added, which saves copying the four fields a layer taller.

    ``scratch`` (scratch.Scratch): where the temporaries live, kept from call to call by a caller
    that advects every substep (the open top's grown copies are released before returning); the
    result is the same with or without one.

    ``out``: the array to write the result into instead of a new one (a C-contiguous float64 array
    of q's shape, sharing no memory with q, the velocity or the band; its contents do not matter). A
    caller that replaces its field every substep can hand back the one it replaced before, whose
    pages are mapped already: a new grid-sized array costs its page faults.
    """
    _check_scheme(scheme)
    u, v, w, cells = _check_mac(u, v, w)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.shape != cells:
        raise ValueError(f"scalar has shape {q.shape}, the MAC grid has {cells} cells")
    out = _check_out(out, cells, q, u, v, w, *(() if band is None else (band.phi,)))
    if air_above is None or not _reaches_top(tiles, cells, int(air_above)):
        return _Advector(u, v, w, dx, dt, cells, tiles, band, scratch).advect(q, CELL, scheme, out=out)
    a = int(air_above)
    q2, u2, v2, w2, tiles2, band2 = _with_air_above(q, u, v, w, float(dx), tiles, band, a, scratch)
    grown = _Advector(u2, v2, w2, dx, dt, q2.shape, tiles2, band2, scratch).advect(q2, CELL, scheme, AIR_SCRATCH + "out")
    keep = [slice(None)] * 3
    keep[a] = slice(0, q.shape[a])
    if out is None:
        result = grown[tuple(keep)].copy()  # C order, and never a view of the scratch
    else:
        np.copyto(out, grown[tuple(keep)])
        result = out
    if scratch is not None:
        # the grown copies serve this call alone: kept, they would add 41 B/cell to a substep's peak
        # (the projection's) for a few page faults saved
        scratch.release(AIR_SCRATCH)
    return result


def advect_velocity(u, v, w, origin, dx: float, dt: float, scheme: str = "sl", tiles=None,
                    band: Band | None = None, scratch: work.Scratch | None = None, out=(None, None, None)):
    """Self-advect the MAC velocity (u, v, w) over ``dt``: every face component is traced back through
    the old velocity and sampled from its own old component. Returns new arrays (u2, v2, w2).

    ``tiles`` as for ``advect_scalar``; with a ``band`` only the faces with band.phi < band.near on a
    side are advected (the water and the air within band.near of it), the others keep their values.
    ``scratch`` as for ``advect_scalar``; ``out`` three arrays (or Nones) to write the components into
    instead of new ones, as ``advect_scalar``'s ``out``."""
    _check_scheme(scheme)
    u, v, w, cells = _check_mac(u, v, w)
    reads = (u, v, w) + (() if band is None else (band.phi,))
    outs = [_check_out(o, q.shape, *reads) for o, q in zip(out, (u, v, w))]
    given = [o for o in outs if o is not None]
    if any(np.may_share_memory(a, b) for n, a in enumerate(given) for b in given[n + 1 :]):
        raise ValueError("the three out arrays must not share memory")
    adv = _Advector(u, v, w, dx, dt, cells, tiles, band, scratch)
    return tuple(adv.advect(q, kind, scheme, out=o) for q, kind, o in zip((u, v, w), (U_FACE, V_FACE, W_FACE), outs))
