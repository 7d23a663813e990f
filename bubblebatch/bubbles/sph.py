"""Adaptive SPH on the air particles: density, pressure force (eq. 3), cohesion, viscosity.

Every kernel gathers over the particle's own CSR row and writes only its own output, so results do not
depend on the thread count. Pair terms are antisymmetric in (i, j): the pressure and cohesion forces
conserve momentum to round-off, and the viscosity exchange conserves it too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..jit import kernel
from .kernels import CUBIC_DW, cohesion_and_slope, cubic_dw, cubic_slopes, cubic_w


@kernel(parallel="auto")
def density(x, mass, support, offsets, indices):
    """rho_i = sum_j m_j W(x_ij, H_i), with each particle's own support H_i (self term included)."""
    n = x.shape[0]
    rho = np.empty(n)
    for i in prange(n):
        hi = support[i]
        acc = mass[i] * cubic_w(0.0, hi)
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            acc += mass[j] * cubic_w(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), hi)
        rho[i] = acc
    return rho


@kernel(inline=True)
def cohesion_scale(cohesion, k, rho_rest):
    """cohesion * 2 k rho_rest * 12/pi, the cohesion force scale of ``pressure_cohesion_force``, N m^4/m^6."""
    return cohesion * 2.0 * k * rho_rest * 12.0 / math.pi


@kernel(inline=True)
def pair_terms(r, inv_r, vv, pp, hi, hj, inv_hi, inv_hj, c_scale):
    """One pair of eq. (3) + cohesion at distance r > 0: (phi / r, dphi/dr), with the pair's force on i
    phi(r) (x_i - x_j)/r, phi = -V_i V_j (P_i + P_j)(W'(r, H_i) + W'(r, H_j))/2 - c_scale V_i V_j C(r, H_ij)/H_ij^4
    (vv = V_i V_j, pp = P_i + P_j, inv_r = 1/r and inv_h = 1/H given, H_ij the mean support; N/m and N/m).
    Divisions are hoisted: q = r / H as r (1/H), one evaluation where H_i = H_j."""
    qi = r * inv_hi
    dwi, ddwi = cubic_slopes(qi)
    s4 = inv_hi * inv_hi * inv_hi * inv_hi
    dw = CUBIC_DW * s4 * dwi
    ddw = CUBIC_DW * s4 * inv_hi * ddwi
    inv_hij = inv_hi
    if hj != hi:
        s4j = inv_hj * inv_hj * inv_hj * inv_hj
        dwj, ddwj = cubic_slopes(r * inv_hj)
        dw = 0.5 * (dw + CUBIC_DW * s4j * dwj)
        ddw = 0.5 * (ddw + CUBIC_DW * s4j * inv_hj * ddwj)
        inv_hij = 2.0 / (hi + hj)
    c, dc = cohesion_and_slope(r * inv_hij)
    h4inv = inv_hij * inv_hij * inv_hij * inv_hij
    cs = c_scale * vv * h4inv
    return (-vv * pp * dw - cs * c) * inv_r, -vv * pp * ddw - cs * dc * inv_hij


@kernel(parallel="auto")
def pressure_cohesion_force(x, mass, rho, support, offsets, indices, k, cohesion, rho_rest):
    """Eq. (3) of Kim et al. 2012 plus a pairwise cohesion pull; returns (n, 3) forces in N.

    f_ij = -V_i V_j (P_i + P_j) (grad W(x_ij, H_i) + grad W(x_ij, H_j)) / 2,  P_i = k rho_i, V_i = m_i / rho_i
    cohesion: f_ij = cohesion * 2 k rho_rest (12/pi) V_i V_j / H_ij^4 * C(r_ij, H_ij) * (x_j - x_i) / r_ij,
    with C the Akinci (2013) spline (bubblebatch.bubbles.kernels.cohesion_and_slope) and H_ij the mean support.
    The cohesion scale matches the pressure term of a pair at rest spacing, so `cohesion` is dimensionless.
    """
    n = x.shape[0]
    f = np.zeros((n, 3))
    # 12/pi = |dW/dr| H^4 at r = H/2 (one packing spacing): cohesion = 1 balances the pressure pull of a
    # pair at rest spacing, so a packed bubble is near equilibrium.
    c_scale = cohesion_scale(cohesion, k, rho_rest)
    vol = mass / rho  # V_i = m_i / rho_i, once a particle
    inv_h = 1.0 / support
    for i in prange(n):
        vi = vol[i]
        pi = k * rho[i]
        hi = support[i]
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if r <= 0.0:
                continue
            a, _ = pair_terms(r, 1.0 / r, vi * vol[j], pi + k * rho[j], hi, support[j], inv_h[i], inv_h[j], c_scale)
            f0 += a * d0
            f1 += a * d1
            f2 += a * d2
        f[i, 0] = f0
        f[i, 1] = f1
        f[i, 2] = f2
    return f


@kernel(parallel="auto")
def viscosity_exchange(x, v, mass, rho, support, offsets, indices, strength):
    """Velocity smoothing (XSPH-like, Monaghan 1989) written as a symmetric momentum exchange.

    dv_i = strength * sum_j 2 m_j / (m_i + m_j) * V_ij W_ij (v_j - v_i), with V_ij and W_ij symmetric, so
    sum_i m_i dv_i = 0 exactly in exact arithmetic. Returns the velocity change (n, 3).
    """
    n = x.shape[0]
    dv = np.zeros((n, 3))
    vol = mass / rho  # V_i = m_i / rho_i, once a particle
    for i in prange(n):
        hi = support[i]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            hj = support[j]
            w = cubic_w(r, hi) if hj == hi else 0.5 * (cubic_w(r, hi) + cubic_w(r, hj))  # exact where equal
            c = strength * 2.0 * mass[j] / (mass[i] + mass[j]) * (0.5 * (vol[i] + vol[j])) * w
            a0 += c * (v[j, 0] - v[i, 0])
            a1 += c * (v[j, 1] - v[i, 1])
            a2 += c * (v[j, 2] - v[i, 2])
        dv[i, 0] = a0
        dv[i, 1] = a1
        dv[i, 2] = a2
    return dv


@kernel(parallel="auto")
def vorticity(x, v, mass, rho, support, offsets, indices):
    """SPH vorticity omega_i = sum_j V_j grad_i W_ij x (v_j - v_i), the difference form of curl v (Monaghan 1992),
    as used for vorticity confinement by Hong et al. 2008."""
    n = x.shape[0]
    w = np.zeros((n, 3))
    for i in prange(n):
        hi = support[i]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if r <= 0.0:
                continue
            g = 0.5 * (cubic_dw(r, hi) + cubic_dw(r, support[j])) / r * mass[j] / rho[j]
            g0, g1, g2 = g * d0, g * d1, g * d2
            u0 = v[j, 0] - v[i, 0]
            u1 = v[j, 1] - v[i, 1]
            u2 = v[j, 2] - v[i, 2]
            a0 += g1 * u2 - g2 * u1  # grad_i W x (v_j - v_i)
            a1 += g2 * u0 - g0 * u2
            a2 += g0 * u1 - g1 * u0
        w[i, 0] = a0
        w[i, 1] = a1
        w[i, 2] = a2
    return w


@kernel(parallel="auto")
def vorticity_confinement(x, omega, mass, rho, support, offsets, indices, epsilon):
    """Acceleration epsilon H_i (N_i x omega_i), N_i = eta_i / |eta_i|, eta_i = grad |omega| at i (SPH
    difference form), so small eddies inside and around a bubble are kept alive (Hong et al. 2008)."""
    n = x.shape[0]
    acc = np.zeros((n, 3))
    for i in prange(n):
        hi = support[i]
        wi = math.sqrt(omega[i, 0] ** 2 + omega[i, 1] ** 2 + omega[i, 2] ** 2)
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if r <= 0.0:
                continue
            wj = math.sqrt(omega[j, 0] ** 2 + omega[j, 1] ** 2 + omega[j, 2] ** 2)
            g = 0.5 * (cubic_dw(r, hi) + cubic_dw(r, support[j])) / r * mass[j] / rho[j] * (wj - wi)
            e0 += g * d0
            e1 += g * d1
            e2 += g * d2
        norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if norm > 1e-30:
            n0, n1, n2 = e0 / norm, e1 / norm, e2 / norm
            c = epsilon * hi
            acc[i, 0] = c * (n1 * omega[i, 2] - n2 * omega[i, 1])
            acc[i, 1] = c * (n2 * omega[i, 0] - n0 * omega[i, 2])
            acc[i, 2] = c * (n0 * omega[i, 1] - n1 * omega[i, 0])
    return acc
