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
each particle's 3x3 diagonal block, started from the explicit update dt F / M) solve it; the shape springs
of bubblebatch.bubbles.springs join the operator where they are taken implicitly. The clamped part stays
explicit: without those springs, bubbles of 2-6 mm break up at 2 ms substeps (a known limit in the tests). As dt -> 0 the update is the paper's explicit one; at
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
from .sph import pair_terms
from .springs import BubbleSprings


@kernel(parallel="auto")
def pair_forces_and_stiffness(x, mass, rho, support, offsets, indices, k, c_scale):
    """In one pass over the CSR rows: the eq. (3) + cohesion force (n, 3), N, as
    ``sph.pressure_cohesion_force`` computes it, and per neighbour entry s = (i, j) the unit vector
    e = (x_i - x_j)/r (nnz, 3) and the pair's stiffness across and along e, [kt, kr - kt] (nnz, 2), N/m.

    A pair's force on i is phi(r) e with phi = -V_i V_j (P_i + P_j)(W'(r, H_i) + W'(r, H_j))/2
    - c_scale V_i V_j C(r, H_ij)/H_ij^4, P = k rho, V = m / rho. Its stiffness block at fixed volumes and
    pressures, d(phi e)/dx_i = phi' e e^T + (phi/r)(I - e e^T), is kept only where it restores:
    kr = min(phi', 0), kt = min(phi/r, 0) (Choi & Ko 2002), so J is negative semidefinite.
    """
    n = x.shape[0]
    f = np.zeros((n, 3))
    e = np.empty((indices.shape[0], 3))
    coef = np.empty((indices.shape[0], 2))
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
            if r <= 0.0:  # coincident particles: no force, no direction, no stiffness
                e[s, 0] = e[s, 1] = e[s, 2] = 0.0
                coef[s, 0] = coef[s, 1] = 0.0
                continue
            # phi / r and dphi/dr in sph.pressure_cohesion_force's own arithmetic (the same bits of force)
            inv_r = 1.0 / r
            a, dphi = pair_terms(r, inv_r, vi * vol[j], pi + k * rho[j], hi, support[j], inv_h[i], inv_h[j], c_scale)
            f0 += a * d0
            f1 += a * d1
            f2 += a * d2
            kr = min(dphi, 0.0)
            kt = min(a, 0.0)
            e[s, 0] = d0 * inv_r
            e[s, 1] = d1 * inv_r
            e[s, 2] = d2 * inv_r
            coef[s, 0] = kt
            coef[s, 1] = kr - kt
        f[i, 0] = f0
        f[i, 1] = f1
        f[i, 2] = f2
    return f, e, coef


@kernel(parallel="auto")
def jacobian_product(u, m, scale, e, coef, offsets, indices):
    """m_i u_i + scale (J u)_i (n, 3), with (J u)_i = sum_j K_ij (u_i - u_j), N/s for u in m/s,
    K_ij = kr e e^T + kt (I - e e^T) from ``pair_forces_and_stiffness``; m (n,) kg, or empty for J u alone.
    Each pair's block enters both rows alike, so sum_i (J u)_i = 0."""
    n = u.shape[0]
    shifted = m.shape[0] == n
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
        if shifted:
            out[i, 0] = m[i] * u[i, 0] + scale * a0
            out[i, 1] = m[i] * u[i, 1] + scale * a1
            out[i, 2] = m[i] * u[i, 2] + scale * a2
        else:
            out[i, 0] = a0
            out[i, 1] = a1
            out[i, 2] = a2
    return out


@kernel(parallel="auto")
def block_preconditioner(e, coef, offsets, mass_op, dt2):
    """The inverse of each particle's 3x3 diagonal block of the operator, (mass_op_i I - dt2 D_i)^-1 (n, 3, 3),
    1/kg, with D_i = sum_j K_ij the diagonal block of J (``jacobian_product``: (J u)_i = D_i u_i - sum_j K_ij u_j).
    D_i is negative semidefinite, so each block is symmetric positive definite."""
    n = mass_op.shape[0]
    out = np.empty((n, 3, 3))
    for i in prange(n):
        d00 = d01 = d02 = d11 = d12 = d22 = 0.0
        for s in range(offsets[i], offsets[i + 1]):
            e0, e1, e2 = e[s, 0], e[s, 1], e[s, 2]
            kt = coef[s, 0]
            c = coef[s, 1]
            d00 += kt + c * e0 * e0
            d11 += kt + c * e1 * e1
            d22 += kt + c * e2 * e2
            d01 += c * e0 * e1
            d02 += c * e0 * e2
            d12 += c * e1 * e2
        m = mass_op[i]
        a00, a11, a22 = m - dt2 * d00, m - dt2 * d11, m - dt2 * d22
        a01, a02, a12 = -dt2 * d01, -dt2 * d02, -dt2 * d12
        c00 = a11 * a22 - a12 * a12  # cofactors of the symmetric block
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        inv = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
        out[i, 0, 0] = c00 * inv
        out[i, 1, 1] = c11 * inv
        out[i, 2, 2] = c22 * inv
        out[i, 0, 1] = out[i, 1, 0] = c01 * inv
        out[i, 0, 2] = out[i, 2, 0] = c02 * inv
        out[i, 1, 2] = out[i, 2, 1] = c12 * inv
    return out


@kernel
def precondition_dot(blocks, r, z):
    """z_i = B_i r_i for the 3x3 blocks B (n, 3, 3) into ``z`` (n, 3); returns sum_i r_i . z_i."""
    s = 0.0
    for i in range(r.shape[0]):
        r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
        z0 = blocks[i, 0, 0] * r0 + blocks[i, 0, 1] * r1 + blocks[i, 0, 2] * r2
        z1 = blocks[i, 1, 0] * r0 + blocks[i, 1, 1] * r1 + blocks[i, 1, 2] * r2
        z2 = blocks[i, 2, 0] * r0 + blocks[i, 2, 1] * r1 + blocks[i, 2, 2] * r2
        z[i, 0], z[i, 1], z[i, 2] = z0, z1, z2
        s += r0 * z0 + r1 * z1 + r2 * z2
    return s


@kernel
def dot_rows(a, b):
    """sum_i a_i . b_i of two (n, 3) arrays, in row order."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return s


@kernel
def cg_update(dv, r, p, ap, alpha):
    """One conjugate-gradient update in place: dv += alpha p, r -= alpha A p (all (n, 3))."""
    for i in range(dv.shape[0]):
        for k in range(3):
            dv[i, k] += alpha * p[i, k]
            r[i, k] -= alpha * ap[i, k]


@kernel
def cg_direction(p, z, beta):
    """The next search direction in place: p = z + beta p."""
    for i in range(p.shape[0]):
        for k in range(3):
            p[i, k] = z[i, k] + beta * p[i, k]


_NO_MASS = np.zeros(0)


class InternalJacobian:
    """u -> J u (``jacobian_product``) of one substep's pair stiffness (``pair_forces_and_stiffness``)."""

    def __init__(self, e: np.ndarray, coef: np.ndarray, offsets: np.ndarray, indices: np.ndarray):
        self.e, self.coef = e, coef
        self.offsets, self.indices = offsets, indices

    @classmethod
    def with_force(cls, x, mass, rho, support, offsets, indices, k: float, c_scale: float):
        """The eq. (3) + cohesion force (n, 3), N, and its Jacobian, from one pass over the neighbours."""
        f, e, coef = pair_forces_and_stiffness(x, mass, rho, support, offsets, indices, k, c_scale)
        return f, cls(e, coef, offsets, indices)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        return jacobian_product(u, _NO_MASS, 1.0, self.e, self.coef, self.offsets, self.indices)

    def shifted(self, u: np.ndarray, m: np.ndarray, scale: float) -> np.ndarray:
        """m u + scale J u (n, 3) in one pass, m (n,) kg."""
        return jacobian_product(u, m, scale, self.e, self.coef, self.offsets, self.indices)

    def preconditioner(self, mass_op: np.ndarray, dt: float) -> np.ndarray:
        """``block_preconditioner``: the inverse diagonal blocks of M' - dt^2 J, M' = ``mass_op`` (n,); (n, 3, 3)."""
        return block_preconditioner(self.e, self.coef, self.offsets, np.ascontiguousarray(mass_op), dt * dt)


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
    preconditioned by the inverse of each particle's 3x3 diagonal block, M (1 + s) - dt^2 D_i
    (block Jacobi; ``jac.preconditioner``); its residual is dt^2 J (v + dv0). Stops when the residual's
    norm falls under ``tolerance`` times the first one's, or after ``max_iterations``.
    """
    m = inertia[:, None]
    ms = None if springs is None else m * springs.factor(dt)[:, None]
    mass_op = m if ms is None else m + ms  # M (1 + s)
    blocks = jac.preconditioner(mass_op[:, 0], dt)
    inertia = np.ascontiguousarray(inertia, dtype=np.float64)

    def apply(u):  # (M + s M Q - dt^2 J) u
        out = jac.shifted(u, inertia, -(dt * dt))
        return out if ms is None else out + ms * springs.affine(u)

    dv = np.array(dv0, dtype=np.float64, order="C")
    r = dt * dt * jac(v + dv0)
    z = np.empty_like(r)
    rz = precondition_dot(blocks, r, z)
    p = z.copy()
    norm0 = math.sqrt(max(rz, 1e-300))
    it = 0
    while True:
        residual = math.sqrt(max(rz, 0.0)) / norm0
        if residual <= tolerance or it >= max_iterations:
            break
        ap = apply(p)
        pap = dot_rows(p, ap)
        if pap <= 0.0:  # the operator is positive definite; this is round-off
            break
        alpha = rz / pap
        cg_update(dv, r, p, ap, alpha)
        rz_new = precondition_dot(blocks, r, z)
        cg_direction(p, z, rz_new / rz)
        rz = rz_new
        it += 1
    return dv, Solve(it, residual)


class ImplicitPressureStep:
    """The bubble stage's pressure step for ``bubbles.pressure = "implicit"``, run once dt is known."""

    def __init__(self, cfg: dict):
        b = cfg["bubbles"]
        self.tolerance = b["implicit_tolerance"]
        self.max_iterations = b["implicit_max_iterations"]
        self._reset()

    def _reset(self):
        self.solves = 0
        self.iterations = 0
        self.most_iterations = 0
        self.worst_residual = 0.0

    def velocity_change(self, ctx, f_internal: np.ndarray, jac: InternalJacobian, a_external: np.ndarray,
                        dt: float, springs: BubbleSprings | None = None) -> np.ndarray:
        """v' - v over dt, with the internal force f_internal (N) and its Jacobian ``jac`` (the pressure term's,
        bubblebatch.bubbles.forces.PressureCohesion) and the other terms' a_external (m/s^2); (n, 3)."""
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
