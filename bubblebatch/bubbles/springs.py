"""Per-bubble shape springs taken implicitly: a term that drives each bubble's affine shape toward a goal
with rates omega^2 and 2 zeta omega (the shape matching of bubblebatch.bubbles.shape) would, integrated
explicitly, need omega dt < 2 (sqrt(zeta^2 + 1) - zeta) (1.24 at zeta = 0.5).

Linearised backward Euler with the spring's Jacobian taken as -m omega^2 and -m 2 zeta omega on the
bubble's symmetric affine velocity modes (Q u: the inertia-weighted least-squares fit S d_i of u by a
symmetric 3 x 3 matrix S acting on the particles' offsets d_i from the bubble's centre, an M-orthogonal
projection):

    (M + (dt c + dt^2 k) M Q) dv = dt F - dt^2 k M Q v,       k = omega^2, c = 2 zeta omega,

so the rest of each bubble's motion (its translation, rotation and the particles' motion inside it)
takes the explicit update, and its affine stretch the damped one:
dv = dv_explicit - Q dv_explicit + (Q dv_explicit - dt^2 k Q v) / (1 + dt c + dt^2 k).
Only bubbles with omega dt > EXPLICIT_LIMIT are taken so (backward Euler damps the shape modes more than
the explicit step does); the others keep the explicit update.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from ..jit import kernel

# The symmetric 3 x 3 basis E_p: three diagonal entries, then the three off-diagonal pairs.
_BASIS = np.zeros((6, 3, 3))
for _p, (_a, _b) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
    _BASIS[_p, _a, _b] = _BASIS[_p, _b, _a] = 1.0
EXPLICIT_LIMIT = 1.0  # omega dt past which a bubble's spring is taken implicitly (explicit stability: 1.24)
MIN_GRAM = 1e-12  # a Cholesky pivot this small against the Gram matrix's largest diagonal entry (a bubble on a
# line or a plane) leaves the bubble without an implicit part


@kernel
def bubble_moment(u, offset, weight, comp, nc):
    """sum_i w_i u_i d_i^T per bubble, summed in particle order; (nc, 3, 3)."""
    out = np.zeros((nc, 3, 3))
    for i in range(u.shape[0]):
        c = comp[i]
        for a in range(3):
            wa = weight[i] * u[i, a]
            for b in range(3):
                out[c, a, b] += wa * offset[i, b]
    return out


@kernel
def apply_matrices(mat, comp, offset):
    """mat[comp_i] d_i for every particle; (n, 3)."""
    n = offset.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        m = mat[comp[i]]
        for a in range(3):
            out[i, a] = m[a, 0] * offset[i, 0] + m[a, 1] * offset[i, 1] + m[a, 2] * offset[i, 2]
    return out


@kernel
def inverse_grams(cov, basis, k, min_pivot):
    """Per bubble, the Gram matrix G_pq = tr(E_p E_q C) of the affine fit (C = sum_i m_i d_i d_i^T, E_p the
    symmetric basis) and its inverse by Cholesky; returns (G^-1 (nc, 6, 6), ok (nc,)), ok where k > 0 and
    every pivot^2 exceeds min_pivot times G's largest diagonal entry (zeros where not ok)."""
    nc = cov.shape[0]
    inv = np.zeros((nc, 6, 6))
    ok = np.zeros(nc, np.bool_)
    g = np.empty((6, 6))
    low = np.empty((6, 6))
    for c in range(nc):
        if k[c] <= 0.0:
            continue
        for p in range(6):
            for q in range(6):
                acc = 0.0
                for a in range(3):
                    for b in range(3):
                        eq_c = 0.0  # (E_q C)[b, a]
                        for t in range(3):
                            eq_c += basis[q, b, t] * cov[c, t, a]
                        acc += basis[p, a, b] * eq_c
                g[p, q] = acc
        top = 0.0
        for p in range(6):
            top = max(top, g[p, p])
        good = top > 0.0
        for j in range(6):  # G = L L^T
            if not good:
                break
            d = g[j, j]
            for t in range(j):
                d -= low[j, t] * low[j, t]
            if d <= min_pivot * top:
                good = False
                break
            low[j, j] = np.sqrt(d)
            for i in range(j + 1, 6):
                acc = g[i, j]
                for t in range(j):
                    acc -= low[i, t] * low[j, t]
                low[i, j] = acc / low[j, j]
        if not good:
            continue
        ok[c] = True
        for col in range(6):  # G^-1 e_col: forward then back substitution
            y = np.zeros(6)
            for i in range(6):
                acc = 1.0 if i == col else 0.0
                for t in range(i):
                    acc -= low[i, t] * y[t]
                y[i] = acc / low[i, i]
            for i in range(5, -1, -1):
                acc = y[i]
                for t in range(i + 1, 6):
                    acc -= low[t, i] * inv[c, t, col]
                inv[c, i, col] = acc / low[i, i]
    return inv, ok


class BubbleSprings:
    """The summed spring rates of one substep, k = omega^2 (1/s^2) and c = 2 zeta omega (1/s) per bubble
    (nc,), and the affine projection Q of the bubbles' particles."""

    def __init__(self, comp: np.ndarray, inertia: np.ndarray, offset: np.ndarray, k: np.ndarray, c: np.ndarray):
        self.comp, self.inertia, self.offset = comp, inertia, offset
        self.nc = len(k)
        self.k, self.c = k, c

    @cached_property
    def _fit(self) -> tuple[np.ndarray, np.ndarray]:
        """Per bubble, the inverse Gram matrix of the affine fit (nc, 6, 6) and whether the bubble is taken
        implicitly (k > 0 and its offsets span 3-D); built on first use, so only for a substep that needs it."""
        cov = self._moment(self.offset)  # sum_i m_i d_i d_i^T per bubble
        return inverse_grams(cov, _BASIS, np.ascontiguousarray(self.k, dtype=float), MIN_GRAM)

    def _moment(self, u: np.ndarray) -> np.ndarray:
        """sum_i m_i u_i d_i^T per bubble; (nc, 3, 3)."""
        return bubble_moment(u, self.offset, self.inertia, self.comp, self.nc)

    def affine(self, u: np.ndarray) -> np.ndarray:
        """Q u: the symmetric affine part S d_i of u, bubble by bubble; (n, 3)."""
        b = np.einsum("pab,nab->np", _BASIS, self._moment(u))  # tr(E_p B^T), B = sum m u d^T
        s = np.einsum("pab,np->nab", _BASIS, np.einsum("npq,nq->np", self._fit[0], b))
        return apply_matrices(s, self.comp, self.offset)

    def beyond_explicit(self, dt: float) -> BubbleSprings | None:
        """These springs kept only for the bubbles whose explicit step would be past EXPLICIT_LIMIT (omega dt),
        the others left to the explicit update; None when no bubble is."""
        stiff = np.sqrt(self.k) * dt > EXPLICIT_LIMIT
        if not stiff.any():
            return None
        return BubbleSprings(self.comp, self.inertia, self.offset, np.where(stiff, self.k, 0.0),
                             np.where(stiff, self.c, 0.0))

    def factor(self, dt: float) -> np.ndarray:
        """dt c + dt^2 k per particle; (n,)."""
        return ((dt * self.c + dt * dt * self.k) * self._fit[1])[self.comp]

    def velocity_change(self, dv_explicit: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """dv of the system in the module docstring, given dv_explicit = dt F / M; (n, 3)."""
        s = self.factor(dt)[:, None]
        k = (dt * dt * self.k * self._fit[1])[self.comp][:, None]
        return dv_explicit - (s * self.affine(dv_explicit) + k * self.affine(v)) / (1.0 + s)  # exact where s = 0
