"""Forces from the water on the air: buoyancy and the upper-surface drag of Kim et al. 2012, eqs. (7)-(8).

Eq. (7):  f_i = -k_drag r_i^2 |v+ - u+| (v+ - u+)
Eq. (8):  k_drag = eta * gamma * |p_i - p+|  if gamma > 0 else 0,   gamma = (p_i - p+) . (v_i - u+)
p+ and v+ are the bubble's centre and velocity, u+ the water velocity at p+. Only particles on the
bubble's leading (upper) surface feel drag, so the bubble flattens along its velocity.

A particle also counts as leading only on the bubble's leading half, (p_i - p+) . (v+ - u+) > 0. For a
bubble moving as one (v_i = v+) that is eq. (8)'s own condition; without it a particle behind the centre
that moves away from it (a trailing arm of a released target cloud) takes the bubble's drag, along
-(v+ - u+), which speeds it further away: a runaway to tens of m/s.

drag = "calibrated" keeps that distribution but sets the bubble's total drag from the Tomiyama et al.
(1998) correlation for a clean system, F = 1/2 rho_w C_D pi R^2 |dv| dv, so bubbles rise at measured speeds.
drag_distribution = "all_particles" spreads the same total over every particle by volume (Hong et al.
2008's omnidirectional drag), kept for comparison.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..jit import kernel


def tomiyama_cd(reynolds: np.ndarray, eotvos: np.ndarray) -> np.ndarray:
    """Drag coefficient of a single bubble in clean water (Tomiyama et al. 1998, eq. for pure systems)."""
    re = np.maximum(reynolds, 1e-12)
    viscous = np.minimum(16.0 / re * (1.0 + 0.15 * re ** 0.687), 48.0 / re)
    return np.maximum(viscous, 8.0 / 3.0 * eotvos / (eotvos + 4.0))


@kernel(parallel="auto")
def upper_surface_weights(x, v, radius, comp, centre, velocity, u_centre):
    """w_i = gamma_i |p_i - p+| r_i^2 for gamma_i > 0 on the leading half, else 0 (eq. 8 without eta)."""
    n = x.shape[0]
    w = np.zeros(n)
    for i in prange(n):
        c = comp[i]
        gamma = 0.0
        lead = 0.0
        dist2 = 0.0
        for a in range(3):
            d = x[i, a] - centre[c, a]
            gamma += d * (v[i, a] - u_centre[c, a])
            lead += d * (velocity[c, a] - u_centre[c, a])
            dist2 += d * d
        if gamma > 0.0 and lead > 0.0:
            w[i] = gamma * math.sqrt(dist2) * radius[i] * radius[i]
    return w


def drag_forces(x, v, radius, volume, comp, nc, centre, velocity, bubble_volume, u_centre, *,
                mode: str, distribution: str, eta: float, rho_water: float, rho_air: float,
                viscosity: float, surface_tension: float, gravity: float) -> np.ndarray:
    """Per-particle drag (n, 3) in N for bubbles with component index ``comp``."""
    n = len(x)
    if n == 0:
        return np.zeros((0, 3))
    dv = velocity - u_centre                        # v+ - u+ per bubble
    speed = np.linalg.norm(dv, axis=1)
    w = upper_surface_weights(x, v, radius, comp, centre, velocity, u_centre)
    w_sum = np.bincount(comp, weights=w, minlength=nc)
    if mode == "paper":
        total = eta * w_sum                          # sum_i eta gamma_i |p_i - p+| r_i^2
    else:
        diameter = 2.0 * np.cbrt(3.0 * bubble_volume / (4.0 * math.pi))
        re = rho_water * speed * diameter / max(viscosity, 1e-30)
        eo = (rho_water - rho_air) * gravity * diameter ** 2 / max(surface_tension, 1e-30)
        total = 0.5 * rho_water * tomiyama_cd(re, eo) * math.pi * (diameter / 2.0) ** 2
    # share of each particle in its bubble's total: eq. (8)'s weights, or volume for all_particles (and
    # for a bubble with no leading surface, e.g. a single particle or one at rest)
    vol_share = volume / bubble_volume[comp]
    if distribution == "upper_surface":
        share = np.where(w_sum[comp] > 0, w / np.where(w_sum > 0, w_sum, 1.0)[comp], vol_share)
    else:
        share = vol_share
    mag = (total * speed)[comp] * share             # |f_i| / |dv|
    return -mag[:, None] * dv[comp]


def buoyancy_forces(volume: np.ndarray, rho_water: float, rho_air: float, gravity: float, up: int) -> np.ndarray:
    """(rho_w - rho_a) V_i g along the up axis: the water's pressure gradient minus the air's weight."""
    f = np.zeros((len(volume), 3))
    f[:, up] = (rho_water - rho_air) * gravity * volume
    return f
