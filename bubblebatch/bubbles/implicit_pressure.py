"""``bubbles.pressure = "implicit"``: the eq. (3) pressure and the cohesion by linearised backward Euler.

The paper's explicit step is stable only while dt stays under the period of a bubble's stiffest internal
mode: its particles ringing in the wells that the pressure P = k rho (acting through the kernel's
curvature) and the cohesion make. Here that internal force F is taken at the end of the substep,
linearised about its start (Baraff & Witkin 1998):

    (M - dt^2 J) dv = dt F(x) + dt^2 J (v + dt a_ext),     v' = v + dt a_ext + dv,

with M the particles' inertia (rho_air + C_m rho_water) V_i, a_ext the acceleration of every other
term, and J the pair stiffness of F at fixed particle volumes and pressures. (With P = k rho and
V = m / rho a pair's prefactor V_i V_j (P_i + P_j) = k m_i m_j (1/rho_i + 1/rho_j) falls as the density
rises, a softening, so the stiffness is the pairs'.) Each pair's block is clamped to its restoring part
(Choi & Ko 2002), so M - dt^2 J is symmetric positive definite and conjugate gradients (preconditioned by
M, started from the explicit update dt F / M) solve it; the shape springs of bubblebatch.bubbles.springs
join the operator where they are taken implicitly. As dt -> 0 the update is the paper's explicit one; at
large dt the stiff modes are damped instead of growing. Each pair's block acts on both of its particles alike, so the
internal impulse sums to zero and the bubbles keep their momentum.

Every kernel gathers over the particle's own CSR row, so the result does not depend on the thread count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from ..jit import kernel
from . import sph
from .kernels import cohesion_shape, cubic_dw
from .springs import BubbleSprings


@kernel(inline=True)
def cubic_ddw(r, H):
    """d^2W/dr^2 of the cubic spline (bubblebatch.bubbles.kernels.cubic_w)."""
    q = r / H
    if q >= 1.0:
        return 0.0
    s = 48.0 / (math.pi * H * H * H * H * H)
    if q <= 0.5:
        return s * (6.0 * q - 2.0)
    return s * 2.0 * (1.0 - q)


@kernel(inline=True)
def cohesion_slope(r, H):
    """dC/dr of bubblebatch.bubbles.kernels.cohesion_shape."""
    q = r / H
    if q >= 1.0:
        return 0.0
    t = (1.0 - q) * q
    d = 64.0 * 3.0 * t * t * (1.0 - 2.0 * q) / H
    if q <= 0.5:
        d *= 2.0
    return d


@kernel(parallel="auto")
def pair_coefficients(x, vol, pressure, support, offsets, indices, c_scale):
    """Per neighbour entry s = (i, j) of the CSR rows: the unit vector e = (x_i - x_j)/r (nnz, 3) and the
    pair's stiffness across and along e, [kt, kr - kt] (nnz, 2), N/m.

    A pair's force on i is phi(r) e with phi = -V_i V_j (P_i + P_j)(W'(r, H_i) + W'(r, H_j))/2
    - c_scale V_i V_j C(r, H_ij)/H_ij^4 (``sph.pressure_cohesion_force`` at fixed volumes and pressures).
    Its stiffness block d(phi e)/dx_i = phi' e e^T + (phi/r)(I - e e^T) is kept only where it restores:
    kr = min(phi', 0), kt = min(phi/r, 0) (Choi & Ko 2002), so J is negative semidefinite.
    """
    n = x.shape[0]
    e = np.empty((indices.shape[0], 3))
    coef = np.empty((indices.shape[0], 2))
    for i in prange(n):
        hi = support[i]
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if r <= 0.0:  # coincident particles: no direction, no stiffness
                e[s, 0] = e[s, 1] = e[s, 2] = 0.0
                coef[s, 0] = coef[s, 1] = 0.0
                continue
            hj = support[j]
            hij = 0.5 * (hi + hj)
            vv = vol[i] * vol[j]
            h4 = hij * hij * hij * hij
            pp = pressure[i] + pressure[j]
            phi = -vv * pp * 0.5 * (cubic_dw(r, hi) + cubic_dw(r, hj)) - c_scale * vv * cohesion_shape(r, hij) / h4
            dphi = -vv * pp * 0.5 * (cubic_ddw(r, hi) + cubic_ddw(r, hj)) - c_scale * vv * cohesion_slope(r, hij) / h4
            kr = min(dphi, 0.0)
            kt = min(phi / r, 0.0)
            e[s, 0] = d0 / r
            e[s, 1] = d1 / r
            e[s, 2] = d2 / r
            coef[s, 0] = kt
            coef[s, 1] = kr - kt
    return e, coef


@kernel(parallel="auto")
def jacobian_product(u, e, coef, offsets, indices):
    """(J u)_i = sum_j K_ij (u_i - u_j), N/s for u in m/s, K_ij = kr e e^T + kt (I - e e^T) from
    ``pair_coefficients``; (n, 3). Each pair's block enters both rows alike, so sum_i (J u)_i = 0."""
    n = u.shape[0]
    out = np.zeros((n, 3))
    for i in prange(n):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for s in range(offsets[i], offsets[i + 1]):
            j = indices[s]
            w0 = u[i, 0] - u[j, 0]
            w1 = u[i, 1] - u[j, 1]
            w2 = u[i, 2] - u[j, 2]
            e0, e1, e2 = e[s, 0], e[s, 1], e[s, 2]
            kt = coef[s, 0]
            c = coef[s, 1] * (e0 * w0 + e1 * w1 + e2 * w2)
            a0 += kt * w0 + c * e0
            a1 += kt * w1 + c * e1
            a2 += kt * w2 + c * e2
        out[i, 0] = a0
        out[i, 1] = a1
        out[i, 2] = a2
    return out


class InternalJacobian:
    """u -> J u (``jacobian_product``) at one substep's positions, pressures P = k rho and neighbour lists."""

    def __init__(self, x, vol, pressure, support, offsets, indices, c_scale: float):
        self.e, self.coef = pair_coefficients(x, vol, pressure, support, offsets, indices, c_scale)
        self.offsets, self.indices = offsets, indices

    def __call__(self, u: np.ndarray) -> np.ndarray:
        return jacobian_product(u, self.e, self.coef, self.offsets, self.indices)


@dataclass
class Solve:
    """What one implicit step did: CG iterations and the final residual relative to the explicit update's."""

    iterations: int
    residual: float


def velocity_change(jac, dv0: np.ndarray, inertia: np.ndarray, v: np.ndarray, dt: float, tolerance: float,
                    max_iterations: int, springs: BubbleSprings | None = None) -> tuple[np.ndarray, Solve]:
    """dv (n, 3) of (M + s M Q - dt^2 J) dv = dt F_total + dt^2 (J - k M Q) v, J = ``jac``.

    ``dv0`` solves the system without J (dt F_total / M, or with ``springs``, whose s = dt c + dt^2 k and
    Q are those of bubblebatch.bubbles.springs, their implicit update) and starts the conjugate gradients,
    preconditioned by M (1 + s); its residual is dt^2 J (v + dv0). Stops when the residual's norm falls
    under ``tolerance`` times the first one's, or after ``max_iterations``.
    """
    m = inertia[:, None]
    ms = None if springs is None else m * springs.factor(dt)[:, None]
    mass_op = m if ms is None else m + ms  # the preconditioner M (1 + s)

    def apply(u):  # (M + s M Q - dt^2 J) u
        out = m * u - dt * dt * jac(u)
        return out if ms is None else out + ms * springs.affine(u)

    dv = dv0
    r = dt * dt * jac(v + dv0)
    z = r / mass_op
    p = z.copy()
    rz = float(np.einsum("ij,ij->", r, z))
    norm0 = math.sqrt(max(rz, 1e-300))
    it = 0
    while True:
        residual = math.sqrt(max(rz, 0.0)) / norm0
        if residual <= tolerance or it >= max_iterations:
            break
        ap = apply(p)
        pap = float(np.einsum("ij,ij->", p, ap))
        if pap <= 0.0:  # the operator is positive definite; this is round-off
            break
        alpha = rz / pap
        dv = dv + alpha * p
        r = r - alpha * ap
        z = r / mass_op
        rz_new = float(np.einsum("ij,ij->", r, z))
        p = z + (rz_new / rz) * p
        rz = rz_new
        it += 1
    return dv, Solve(it, residual)


class ImplicitPressureStep:
    """The bubble stage's pressure step for ``bubbles.pressure = "implicit"``, run once dt is known."""

    def __init__(self, cfg: dict):
        b = cfg["bubbles"]
        self.k = b["pressure_k"]
        self.c_scale = sph.cohesion_scale(b["cohesion"], self.k, cfg["water"]["air_density"])
        self.tolerance = b["implicit_tolerance"]
        self.max_iterations = b["implicit_max_iterations"]
        self._reset()

    def _reset(self):
        self.solves = 0
        self.iterations = 0
        self.most_iterations = 0
        self.worst_residual = 0.0

    def velocity_change(self, ctx, f_internal: np.ndarray, a_external: np.ndarray, dt: float,
                        springs: BubbleSprings | None = None) -> np.ndarray:
        """v' - v over dt, with the internal force f_internal (N) and the other terms' a_external (m/s^2); (n, 3)."""
        jac = InternalJacobian(ctx.x, ctx.mass / ctx.rho, self.k * ctx.rho, ctx.support, ctx.nbrs.offsets,
                               ctx.nbrs.indices, self.c_scale)
        dv0 = dt * (a_external + f_internal / ctx.inertia[:, None])
        if springs is not None:
            dv0 = springs.velocity_change(dv0, ctx.v, dt)
        dv, how = velocity_change(jac, dv0, ctx.inertia, ctx.v, dt, self.tolerance, self.max_iterations, springs)
        self.solves += 1
        self.iterations += how.iterations
        self.most_iterations = max(self.most_iterations, how.iterations)
        self.worst_residual = max(self.worst_residual, how.residual)
        return dv

    def frame_stats(self) -> dict:
        """Mean and most CG iterations per substep this frame and the largest final residual; resets them."""
        out = {"pressure_iterations_mean": self.iterations / self.solves if self.solves else 0.0,
               "pressure_iterations_max": self.most_iterations, "pressure_residual_max": self.worst_residual}
        self._reset()
        return out
