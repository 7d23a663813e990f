"""Neighbour search: hashed cell lists built by a counting sort, queried into CSR neighbour lists.

Cells have the edge of the largest support radius, so every neighbour of a particle lies in its own or
one of the 26 adjacent cells. Cell coordinates are hashed into a table of ~2n buckets (memory O(n),
whatever the domain's size); a candidate counts only if its own cell is the queried cell, so hash
collisions never duplicate a neighbour. Each particle writes only its own CSR row (no scatter races),
and the row order is fixed by the cell loop and the stable sort: the lists are the same whatever the
thread count. A pair (i, j) is a neighbour pair when |x_i - x_j| < max(H_i, H_j), so lists are symmetric.
Given the particles' masses, the same pass sums the SPH density rho_i = sum_j m_j W(x_ij, H_i) over the
row (bubblebatch.bubbles.sph.density, the same terms in the same order: the same bits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from ..jit import kernel
from .kernels import cubic_w


@dataclass
class Neighbours:
    offsets: np.ndarray  # (n+1,) int64: row i is indices[offsets[i]:offsets[i+1]]
    indices: np.ndarray  # (nnz,) int64, j != i
    density: np.ndarray | None = None  # (n,) SPH density, kg/m^3, when the search was given masses

    def row(self, i: int) -> np.ndarray:
        return self.indices[self.offsets[i]:self.offsets[i + 1]]


@kernel(inline=True)
def _bucket_of(cx, cy, cz, mask):
    h = (cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791)
    return h & mask


@kernel
def _build_table(x, inv_cell, mask):
    """Cell coordinates, and a stable counting sort of particles by bucket."""
    n = x.shape[0]
    cells = np.empty((n, 3), np.int64)
    bucket = np.empty(n, np.int64)
    nb = mask + 1
    start = np.zeros(nb + 1, np.int64)
    for i in range(n):
        for a in range(3):
            cells[i, a] = np.int64(np.floor(x[i, a] * inv_cell))
        b = _bucket_of(cells[i, 0], cells[i, 1], cells[i, 2], mask)
        bucket[i] = b
        start[b + 1] += 1
    for b in range(nb):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):  # serial: stable, so bucket contents are in particle order
        b = bucket[i]
        order[fill[b]] = i
        fill[b] += 1
    return cells, order, start


@kernel(parallel="auto")
def _query(xs, hs, cs, order, start, mask, buffer, counts, mass, rho):
    """Fill row i of ``buffer`` (capacity buffer.shape[1]) with i's neighbours; counts[i] is their number,
    which may exceed the capacity (the caller then retries with a larger buffer).
    xs, hs, cs: positions, supports and cells in bucket order, so a bucket is read contiguously.
    With ``mass`` of length n, rho[i] = m_i W(0, H_i) + sum over the row of m_j W(r_ij, H_i).
    A cell at a time: the candidates in the 27 cells around it (cells in z, y, x order, each bucket's
    particles in bucket order) are gathered once and tested for each of the cell's particles, so every
    particle's row has a fixed order. Parallel over buckets (a hash collision puts several cells in one;
    they are taken in turn); each particle writes only its own row.
    """
    n = xs.shape[0]
    cap = buffer.shape[1]
    with_density = mass.shape[0] == n
    nb = start.shape[0] - 1
    for b in prange(nb):
        for lead in range(start[b], start[b + 1]):
            cx0, cy0, cz0 = cs[lead, 0], cs[lead, 1], cs[lead, 2]
            first = True  # is ``lead`` the first of its cell in this bucket?
            for s in range(start[b], lead):
                if cs[s, 0] == cx0 and cs[s, 1] == cy0 and cs[s, 2] == cz0:
                    first = False
                    break
            if not first:
                continue
            total = 0
            for dz in range(-1, 2):
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        bb = _bucket_of(cx0 + dx, cy0 + dy, cz0 + dz, mask)
                        total += start[bb + 1] - start[bb]
            cand = np.empty(total, np.int64)
            m = 0
            for dz in range(-1, 2):
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        cx, cy, cz = cx0 + dx, cy0 + dy, cz0 + dz
                        bb = _bucket_of(cx, cy, cz, mask)
                        for s in range(start[bb], start[bb + 1]):
                            if cs[s, 0] == cx and cs[s, 1] == cy and cs[s, 2] == cz:
                                cand[m] = s
                                m += 1
            for t in range(lead, start[b + 1]):
                if cs[t, 0] != cx0 or cs[t, 1] != cy0 or cs[t, 2] != cz0:
                    continue
                i = order[t]
                k = 0
                xi0, xi1, xi2 = xs[t, 0], xs[t, 1], xs[t, 2]
                hi = hs[t]
                acc = mass[i] * cubic_w(0.0, hi) if with_density else 0.0
                for c in range(m):
                    s = cand[c]
                    d0 = xs[s, 0] - xi0
                    d1 = xs[s, 1] - xi1
                    d2 = xs[s, 2] - xi2
                    h = max(hi, hs[s])
                    if d0 * d0 + d1 * d1 + d2 * d2 < h * h:
                        j = order[s]
                        if j == i:
                            continue
                        if k < cap:
                            buffer[i, k] = j
                        k += 1
                        if with_density:
                            acc += mass[j] * cubic_w(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), hi)
                counts[i] = k
                if with_density:
                    rho[i] = acc


@kernel(parallel="auto")
def _compact(buffer, counts, offsets, indices):
    n = buffer.shape[0]
    for i in prange(n):
        o = offsets[i]
        for k in range(counts[i]):
            indices[o + k] = buffer[i, k]


DEFAULT_CAPACITY = 64


def capacity_for(nbrs: Neighbours) -> int:
    """A row capacity for the next search of particles that have moved little since ``nbrs``: the longest
    row with a quarter to spare, so that the search rarely needs its retry (the lists do not depend on it)."""
    longest = int(np.diff(nbrs.offsets).max()) if len(nbrs.offsets) > 1 else 0
    return max(DEFAULT_CAPACITY, longest + longest // 4 + 1)


def find_neighbours(x: np.ndarray, support: np.ndarray, capacity: int = DEFAULT_CAPACITY,
                    mass: np.ndarray | None = None) -> Neighbours:
    """All pairs closer than max(H_i, H_j), as symmetric CSR lists (one search pass into fixed-capacity
    rows, then a compaction; a row that overflows makes one retry with room for the largest), and the
    SPH density when ``mass`` (kg) is given."""
    n = len(x)
    if n == 0:
        return Neighbours(np.zeros(1, np.int64), np.zeros(0, np.int64), None if mass is None else np.zeros(0))
    cell = float(support.max())
    table = 1 << max(4, int(2 * n - 1).bit_length())
    cells, order, start = _build_table(x, 1.0 / cell, table - 1)
    xs, hs, cs = x[order], support[order], cells[order]
    counts = np.empty(n, np.int64)
    buffer = np.empty((n, capacity), np.int64)
    m = np.zeros(0) if mass is None else np.ascontiguousarray(mass, float)
    rho = np.empty(len(m))
    _query(xs, hs, cs, order, start, table - 1, buffer, counts, m, rho)
    if counts.max() > capacity:
        buffer = np.empty((n, int(counts.max())), np.int64)
        _query(xs, hs, cs, order, start, table - 1, buffer, counts, m, rho)
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    indices = np.empty(offsets[-1], np.int64)
    _compact(buffer, counts, offsets, indices)
    return Neighbours(offsets, indices, None if mass is None else rho)
