"""Bubble particles against static colliders (model.colliders): a particle closer to a collider than
its radius is moved out along the distance gradient until it touches, and the part of its velocity
into the collider is removed, so bubbles slide along the surface (no friction). The domain's walls
(``walls``) hold particles a radius inside the box the same way.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from ..model.colliders import Colliders
from ..water.sampling import trilerp


@kernel
def walls(x, v, radius, lo, hi):
    """Particles a radius inside the box lo..hi (m): a coordinate past a wall is set on it, and the
    velocity into that wall (m/s) is removed."""
    for p in range(x.shape[0]):
        for a in range(3):
            low = lo[a] + radius[p]
            high = hi[a] - radius[p]
            below = x[p, a] < low
            above = x[p, a] > high
            if below or above:
                x[p, a] = min(max(x[p, a], low), high)
            if below and v[p, a] < 0.0:
                v[p, a] = 0.0
            if above and v[p, a] > 0.0:
                v[p, a] = 0.0


@kernel(parallel=True)
def _push_out(x, v, radius, phi, gx, gy, gz, ox, oy, oz, inv_dx, moved):
    """Each particle on its own (bits independent of the thread count)."""
    for p in prange(x.shape[0]):
        a = (x[p, 0] - ox) * inv_dx - 0.5
        b = (x[p, 1] - oy) * inv_dx - 0.5
        c = (x[p, 2] - oz) * inv_dx - 0.5
        d = trilerp(phi, a, b, c)
        r = radius[p]
        moved[p] = False
        if d >= r:
            continue
        nx = trilerp(gx, a, b, c)
        ny = trilerp(gy, a, b, c)
        nz = trilerp(gz, a, b, c)
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if norm < 1e-9:
            continue  # deep inside, beyond the exact band: no direction to leave by
        nx /= norm
        ny /= norm
        nz /= norm
        push = r - d
        x[p, 0] += push * nx
        x[p, 1] += push * ny
        x[p, 2] += push * nz
        vn = v[p, 0] * nx + v[p, 1] * ny + v[p, 2] * nz
        if vn < 0.0:
            v[p, 0] -= vn * nx
            v[p, 1] -= vn * ny
            v[p, 2] -= vn * nz
        moved[p] = True


class ColliderContact:
    """The colliders' distance and its gradient, ready for ``push_out`` every substep."""

    def __init__(self, colliders: Colliders):
        self.c = colliders
        self.grad = [np.ascontiguousarray(g) for g in np.gradient(colliders.phi, colliders.dx)]

    def push_out(self, x: np.ndarray, v: np.ndarray, radius: np.ndarray) -> int:
        """In place: particles (x, v (n, 3), radius (n,)) out of the colliders; returns how many moved."""
        if len(x) == 0:
            return 0
        moved = np.zeros(len(x), np.bool_)
        o = self.c.origin
        _push_out(x, v, radius, self.c.phi, *self.grad, o[0], o[1], o[2], 1.0 / self.c.dx, moved)
        return int(moved.sum())
