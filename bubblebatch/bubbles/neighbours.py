"""Neighbour search: hashed cell lists built by a counting sort, queried into CSR neighbour lists.

Cells have the edge of the largest search radius, so every candidate of a particle lies in its own or
one of the 26 adjacent cells. Cell coordinates are hashed into a table of ~2n buckets (memory O(n),
whatever the domain's size); a candidate counts only if its own cell is the queried cell, so hash
collisions never duplicate a neighbour. Each particle writes only its own CSR row (no scatter races),
and each row is sorted by j: the lists depend only on the positions and supports, not on the thread
count, the hash or when the search was made. A pair (i, j) is a neighbour pair when
|x_i - x_j| < max(H_i, H_j), so lists are symmetric. Given the particles' masses, the pass that keeps a
row sums the SPH density rho_i = sum_j m_j W(x_ij, H_i) over it (bubblebatch.bubbles.sph.density, the
same terms in the same order: the same bits). ``NeighbourList`` keeps candidates within a skin over
several substeps (Verlet 1967) and gives the same lists.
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
def _query(xs, hs, cs, order, start, mask, reach, sort, buffer, counts, x, mass, rho):
    """Fill row i of ``buffer`` (capacity buffer.shape[1]) with the j != i closer than max(H_i, H_j) + reach,
    sorted by j (insertion as found: rows hold a few dozen entries), so that a row's order depends only on
    which pairs it holds; counts[i] is their number, which may exceed the capacity (the caller then
    retries with a larger buffer). Without ``sort`` rows keep the order the cells are visited in (27
    cells in z, y, x order, each bucket's particles in particle order). With ``mass`` of length n (and
    ``reach`` 0), rho[i] = m_i W(0, H_i) + the sum over the finished row, in its order, of m_j W(r_ij, H_i),
    from the positions ``x`` in particle order (``_within``'s terms: the same bits for the same row).
    xs, hs, cs: positions, supports and cells in bucket order, so a bucket is read contiguously.
    A cell at a time: the candidates in the 27 cells around it are gathered once and tested for each of the
    cell's particles. Parallel over buckets (a hash collision puts several cells in one; they are taken in
    turn); each particle writes only its own row.
    """
    cap = buffer.shape[1]
    nb = start.shape[0] - 1
    with_density = mass.shape[0] == xs.shape[0]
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
                for c in range(m):
                    s = cand[c]
                    d0 = xs[s, 0] - xi0
                    d1 = xs[s, 1] - xi1
                    d2 = xs[s, 2] - xi2
                    h = max(hi, hs[s]) + reach
                    if d0 * d0 + d1 * d1 + d2 * d2 < h * h:
                        j = order[s]
                        if j == i:
                            continue
                        if k < cap:  # insertion into the row, sorted by j
                            u = k
                            while sort and u > 0 and buffer[i, u - 1] > j:
                                buffer[i, u] = buffer[i, u - 1]
                                u -= 1
                            buffer[i, u] = j
                        k += 1
                counts[i] = k
                if with_density and k <= cap:
                    acc = mass[i] * cubic_w(0.0, hi)
                    for u in range(k):
                        j = buffer[i, u]
                        d0 = x[j, 0] - x[i, 0]
                        d1 = x[j, 1] - x[i, 1]
                        d2 = x[j, 2] - x[i, 2]
                        acc += mass[j] * cubic_w(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), hi)
                    rho[i] = acc


@kernel(parallel="auto")
def _within(x, support, cand_offsets, cand_indices, mass, kept, counts, rho):
    """Of each candidate row, the j with |x_i - x_j| < max(H_i, H_j), in the row's order, into
    kept[cand_offsets[i]:]; counts[i] is their number. With ``mass`` of length n, rho[i] = m_i W(0, H_i) +
    the sum over the kept row of m_j W(r_ij, H_i) (bubblebatch.bubbles.sph.density: the same terms in the
    same order, the same bits)."""
    n = x.shape[0]
    with_density = mass.shape[0] == n
    for i in prange(n):
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        hi = support[i]
        o = cand_offsets[i]
        k = 0
        acc = mass[i] * cubic_w(0.0, hi) if with_density else 0.0
        for s in range(o, cand_offsets[i + 1]):
            j = cand_indices[s]
            d0 = x[j, 0] - xi0
            d1 = x[j, 1] - xi1
            d2 = x[j, 2] - xi2
            h = max(hi, support[j])
            r2 = d0 * d0 + d1 * d1 + d2 * d2
            if r2 < h * h:
                kept[o + k] = j
                k += 1
                if with_density:
                    acc += mass[j] * cubic_w(math.sqrt(r2), hi)
        counts[i] = k
        if with_density:
            rho[i] = acc


@kernel(parallel="auto")
def _compact(counts, starts, src, offsets, indices):
    """Row i, the counts[i] entries of ``src`` from starts[i] on, into indices[offsets[i]:offsets[i + 1]]
    (``counts`` first: a parallel="auto" kernel takes its threads by its first argument's length, the rows)."""
    n = counts.shape[0]
    for i in prange(n):
        o = offsets[i]
        c = starts[i]
        for k in range(counts[i]):
            indices[o + k] = src[c + k]


@kernel
def _drift(x, x0):
    """max_i |(x_i - x0_i) - c| with c the mean displacement, m: no two particles have come closer to each
    other by more than twice it."""
    n = x.shape[0]
    c0 = c1 = c2 = 0.0
    for i in range(n):
        c0 += x[i, 0] - x0[i, 0]
        c1 += x[i, 1] - x0[i, 1]
        c2 += x[i, 2] - x0[i, 2]
    c0 /= n
    c1 /= n
    c2 /= n
    worst = 0.0
    for i in range(n):
        d0 = x[i, 0] - x0[i, 0] - c0
        d1 = x[i, 1] - x0[i, 1] - c1
        d2 = x[i, 2] - x0[i, 2] - c2
        worst = max(worst, d0 * d0 + d1 * d1 + d2 * d2)
    return math.sqrt(worst)


DEFAULT_CAPACITY = 64
SKIN_FRACTION = 0.3  # NeighbourList's skin over the largest support: ~4-5 substeps a search at paper scale


def _candidates(x: np.ndarray, support: np.ndarray, reach: float, capacity: int, sort: bool = True,
                mass: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """CSR rows (offsets, indices) of the j != i closer than max(H_i, H_j) + reach, each sorted by j unless
    ``sort`` is False (one search pass into fixed-capacity rows; a row that overflows makes one retry with
    room for the largest), and with ``mass`` (reach 0) the density over them."""
    n = len(x)
    cell = float(support.max()) + reach
    table = 1 << max(4, int(2 * n - 1).bit_length())
    cells, order, start = _build_table(x, 1.0 / cell, table - 1)
    xs, hs, cs = x[order], support[order], cells[order]
    counts = np.empty(n, np.int64)
    buffer = np.empty((n, capacity), np.int64)
    m = np.zeros(0) if mass is None else np.ascontiguousarray(mass, float)
    rho = np.empty(len(m))
    _query(xs, hs, cs, order, start, table - 1, reach, sort, buffer, counts, x, m, rho)
    if counts.max() > capacity:
        buffer = np.empty((n, int(counts.max())), np.int64)
        _query(xs, hs, cs, order, start, table - 1, reach, sort, buffer, counts, x, m, rho)
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    indices = np.empty(offsets[-1], np.int64)
    _compact(counts, np.arange(n, dtype=np.int64) * buffer.shape[1], buffer.reshape(-1), offsets, indices)
    return offsets, indices, None if mass is None else rho


def _rows_within(x: np.ndarray, support: np.ndarray, cand_offsets: np.ndarray, cand_indices: np.ndarray,
                 mass: np.ndarray | None) -> Neighbours:
    n = len(x)
    kept = np.empty(len(cand_indices), np.int64)
    counts = np.empty(n, np.int64)
    m = np.zeros(0) if mass is None else np.ascontiguousarray(mass, float)
    rho = np.empty(len(m))
    _within(x, support, cand_offsets, cand_indices, m, kept, counts, rho)
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    indices = np.empty(offsets[-1], np.int64)
    _compact(counts, cand_offsets, kept, offsets, indices)
    return Neighbours(offsets, indices, None if mass is None else rho)


def capacity_for(offsets: np.ndarray) -> int:
    """A row capacity for the next search of particles that have moved little since the rows ``offsets``:
    the longest row with a quarter to spare, so that the search rarely needs its retry (the lists do not
    depend on it)."""
    longest = int(np.diff(offsets).max()) if len(offsets) > 1 else 0
    return max(DEFAULT_CAPACITY, longest + longest // 4 + 1)


def find_neighbours(x: np.ndarray, support: np.ndarray, capacity: int = DEFAULT_CAPACITY,
                    mass: np.ndarray | None = None) -> Neighbours:
    """All pairs closer than max(H_i, H_j), as symmetric CSR lists with each row sorted by j, and the SPH
    density when ``mass`` (kg) is given."""
    if len(x) == 0:
        return Neighbours(np.zeros(1, np.int64), np.zeros(0, np.int64), None if mass is None else np.zeros(0))
    return Neighbours(*_candidates(x, support, 0.0, capacity, True, mass))


class NeighbourList:
    """Neighbour lists kept over substeps (a Verlet list, Verlet 1967): candidate rows within
    max(H_i, H_j) + skin, skin = ``skin_fraction`` H_max, searched anew only when the particles are others
    (ids or supports changed) or two of them may have come closer by more than the skin (twice the largest
    displacement about the mean one, ``_drift``). Each substep keeps the candidates within max(H_i, H_j):
    rows sorted by j, so the lists, the density and every sum over a row are those of a fresh
    ``find_neighbours``, bit for bit, whenever the candidates were searched (nothing to checkpoint)."""

    def __init__(self, skin_fraction: float = SKIN_FRACTION):
        self.skin_fraction = skin_fraction
        self.searches = 0  # candidate searches since the owner last reset it
        self._capacity = DEFAULT_CAPACITY
        self._x0 = self._pid = self._support = self._cand = None
        self._skin = 0.0

    def _current(self, x: np.ndarray, support: np.ndarray, pid: np.ndarray) -> bool:
        if self._cand is None or not (np.array_equal(pid, self._pid) and np.array_equal(support, self._support)):
            return False
        return 2.0 * _drift(x, self._x0) <= 0.999 * self._skin  # margin for the rounding of the tests

    def find(self, x: np.ndarray, support: np.ndarray, pid: np.ndarray, mass: np.ndarray | None = None,
             churn: bool = False) -> Neighbours:
        """``find_neighbours(x, support, mass=mass)``, from the kept candidates when they still hold every pair.
        With ``churn`` (particles are being added, so a list would not be kept) one search without a skin
        and with rows in the cells' order, nothing kept: the caller must set it from what the state and
        shot alone decide (the substep's frame), so that a resumed run makes the same choice."""
        if len(x) == 0:
            return find_neighbours(x, support, mass=mass)
        if churn:
            self._cand = self._x0 = self._pid = None
            self.searches += 1
            return Neighbours(*_candidates(x, support, 0.0, self._capacity, False, mass))
        if not self._current(x, support, pid):
            self._skin = self.skin_fraction * float(support.max())
            self._cand = _candidates(x, support, self._skin, self._capacity)[:2]
            self._capacity = capacity_for(self._cand[0])
            self._x0, self._pid, self._support = x.copy(), pid.copy(), support.copy()
            self.searches += 1
        return _rows_within(x, support, self._cand[0], self._cand[1], mass)
