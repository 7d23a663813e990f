"""Bubbles as connected clusters of air particles, with ids that survive from step to step.

Two particles are linked when closer than LINK_FRACTION of their mean support (1.5 packing spacings):
a bubble is a connected component of that graph (union-find). Each component keeps the old bubble id
that most of its particles carried (the largest-overlap successor; ties go to the smaller id); the other
pieces of a split get fresh ids. Merges and splits are counted for the stats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..jit import kernel

LINK_FRACTION = 0.75


@kernel(inline=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@kernel
def connected_components(x, support, offsets, indices, link_fraction):
    """Component index per particle, numbered 0.. in order of each component's first particle."""
    n = x.shape[0]
    parent = np.arange(n)
    for i in range(n):
        a = -1  # i's root, found at its first link and kept while this row's unions leave it a root
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            if j <= i:
                continue
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            h = link_fraction * 0.5 * (support[i] + support[j])
            if d0 * d0 + d1 * d1 + d2 * d2 < h * h:
                if a < 0:
                    a = _find(parent, i)
                b = _find(parent, j)
                if a != b:
                    if a < b:
                        parent[b] = a
                    else:
                        parent[a] = b
                        a = b
    label = np.full(n, -1, np.int64)
    comp = np.empty(n, np.int64)
    nc = 0
    for i in range(n):
        r = _find(parent, i)
        if label[r] < 0:
            label[r] = nc
            nc += 1
        comp[i] = label[r]
    return comp, nc


@dataclass
class Relabel:
    bubble: np.ndarray     # (n,) new bubble id per particle
    comp: np.ndarray       # (n,) component index 0..nc-1 per particle
    comp_ids: np.ndarray   # (nc,) bubble id of each component
    next_bubble: int
    merges: int
    splits: int


def relabel(comp: np.ndarray, nc: int, old: np.ndarray, next_bubble: int) -> Relabel:
    """Give each component the old id most of its particles had; split-off pieces get fresh ids."""
    n = len(comp)
    if n == 0:
        return Relabel(old.copy(), comp, np.zeros(0, np.int64), next_bubble, 0, 0)
    # count (component, old id) pairs
    order = np.lexsort((old, comp))
    c_sorted, o_sorted = comp[order], old[order]
    edge = np.ones(n, bool)
    edge[1:] = (c_sorted[1:] != c_sorted[:-1]) | (o_sorted[1:] != o_sorted[:-1])
    starts = np.flatnonzero(edge)
    pair_c, pair_o = c_sorted[starts], o_sorted[starts]
    pair_n = np.diff(np.append(starts, n))
    # each component's best old id: most particles, then smallest id
    best = np.lexsort((pair_o, -pair_n, pair_c))
    first = np.ones(len(best), bool)
    first[1:] = pair_c[best][1:] != pair_c[best][:-1]
    cand_c, cand_o, cand_n = pair_c[best][first], pair_o[best][first], pair_n[best][first]
    # an old id claimed by several components (a split) stays with the largest; ties: lower component
    claim = np.lexsort((cand_c, -cand_n, cand_o))
    keep = np.ones(nc, bool)
    dup = np.zeros(len(claim), bool)
    dup[1:] = cand_o[claim][1:] == cand_o[claim][:-1]
    keep[cand_c[claim][dup]] = False
    comp_ids = np.empty(nc, np.int64)
    comp_ids[cand_c] = cand_o
    fresh = np.flatnonzero(~keep)
    comp_ids[fresh] = next_bubble + np.arange(len(fresh))
    # merges: old ids present in a component that kept another id
    merges = len(np.setdiff1d(pair_o, comp_ids))
    return Relabel(comp_ids[comp], comp, comp_ids, next_bubble + len(fresh), merges, len(fresh))


@dataclass
class BubbleMoments:
    volume: np.ndarray   # (nc,) rest volume of each bubble, m^3
    centre: np.ndarray   # (nc, 3) volume-weighted centre p+, m
    velocity: np.ndarray  # (nc, 3) volume-weighted velocity v+, m/s
    count: np.ndarray    # (nc,) particles per bubble


@kernel
def _moment_sums(comp, nc, x, v, volume):
    """Per component: sum V, sum V x, sum V v and the particle count, summed in particle order."""
    vol = np.zeros(nc)
    vx = np.zeros((nc, 3))
    vv = np.zeros((nc, 3))
    count = np.zeros(nc, np.int64)
    for i in range(comp.shape[0]):
        c = comp[i]
        w = volume[i]
        vol[c] += w
        count[c] += 1
        for a in range(3):
            vx[c, a] += w * x[i, a]
            vv[c, a] += w * v[i, a]
    return vol, vx, vv, count


def moments(comp: np.ndarray, nc: int, x: np.ndarray, v: np.ndarray, volume: np.ndarray) -> BubbleMoments:
    """Per-bubble volume, centre and velocity (sums in particle order: deterministic, the bits of
    np.bincount's)."""
    vol, vx, vv, count = _moment_sums(np.ascontiguousarray(comp, dtype=np.int64), int(nc),
                                      np.ascontiguousarray(x, dtype=np.float64),
                                      np.ascontiguousarray(v, dtype=np.float64),
                                      np.ascontiguousarray(volume, dtype=np.float64))
    safe = np.where(vol > 0, vol, 1.0)[:, None]
    return BubbleMoments(vol, vx / safe, vv / safe, count)


def principal_axes(comp: np.ndarray, nc: int, x: np.ndarray, volume: np.ndarray, centre: np.ndarray):
    """Per-bubble semi-axis lengths (ascending) and axes (columns) from the volume-weighted covariance.

    For a uniformly filled ellipsoid the covariance along a semi-axis a is a^2/5, so a = sqrt(5 lambda).
    """
    d = x - centre[comp]
    vol = np.bincount(comp, weights=volume, minlength=nc)
    cov = np.zeros((nc, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(comp, weights=volume * d[:, a] * d[:, b], minlength=nc)
    cov /= np.where(vol > 0, vol, 1.0)[:, None, None]
    lam, vec = np.linalg.eigh(cov)
    return np.sqrt(5.0 * np.maximum(lam, 0.0)), vec
