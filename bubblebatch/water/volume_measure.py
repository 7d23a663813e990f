"""The volume of water (m³) a cell-centred level set φ holds (negative inside the water)."""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from .sampling import trilerp

VOLUME_METHODS = ("subcell", "heaviside")


@kernel(parallel=True)
def _heaviside_rows(phi, eps, rows):
    nx, ny, nz = phi.shape
    for i in prange(nx):
        s = 0.0
        for j in range(ny):
            for k in range(nz):
                p = phi[i, j, k]
                if p <= -eps:
                    s += 1.0
                elif p < eps:
                    # 1 - H_ε(φ), the smeared Heaviside of Sussman, Smereka & Osher 1994 (eq. 2.7)
                    s += 0.5 - 0.5 * p / eps - math.sin(math.pi * p / eps) / (2.0 * math.pi)
        rows[i] = s


@kernel(parallel=True)
def _subcell_rows(phi, samples, rows):
    """Per x-slab, the water fraction (in cells) of {trilinear φ < 0}: a cell whose 26 neighbours all
    share its sign is whole; a cell next to a sign change is sampled at samples³ sub-cell centres."""
    nx, ny, nz = phi.shape
    inv = 1.0 / samples
    for i in prange(nx):
        s = 0.0
        for j in range(ny):
            for k in range(nz):
                neg = phi[i, j, k] < 0.0
                mixed = False
                for a in range(max(i - 1, 0), min(i + 2, nx)):
                    for b in range(max(j - 1, 0), min(j + 2, ny)):
                        for c in range(max(k - 1, 0), min(k + 2, nz)):
                            if (phi[a, b, c] < 0.0) != neg:
                                mixed = True
                if not mixed:
                    s += 1.0 if neg else 0.0
                    continue
                count = 0
                for a in range(samples):
                    gx = i - 0.5 + (a + 0.5) * inv
                    for b in range(samples):
                        gy = j - 0.5 + (b + 0.5) * inv
                        for c in range(samples):
                            if trilerp(phi, gx, gy, k - 0.5 + (c + 0.5) * inv) < 0.0:
                                count += 1
                s += count * inv * inv * inv
        rows[i] = s


def water_volume(phi: np.ndarray, dx: float, method: str = "subcell", samples: int = 6, eps_cells: float = 1.5) -> float:
    """Volume of water (m³) of the cell-centred level set ``phi``.

    "subcell" (default): the volume where the trilinear interpolant of φ is negative, sampled at
    ``samples``³ points in the cells next to a sign change. It reads a sheet thinner than a cell as
    thin, where the smeared Heaviside reads any sheet as at least ~0.45 dx thick (0.3 ε), which
    inflates V/V0 of a stretched surface. "heaviside": Σ (1 - H_ε(φ)) dx³ with ε = ``eps_cells`` dx,
    second order for a resolved signed distance. Sums are per slab, then serial: thread-independent.
    """
    if method not in VOLUME_METHODS:
        raise ValueError(f"unknown volume method {method!r}; expected one of {VOLUME_METHODS}")
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    rows = np.empty(phi.shape[0])
    if method == "heaviside":
        _heaviside_rows(phi, eps_cells * float(dx), rows)
    else:
        _subcell_rows(phi, int(samples), rows)
    return float(np.sum(rows)) * float(dx) ** 3
