"""Vector kernels of the pressure solve's conjugate gradients, on a system's water rows (``poisson``).

Dot products and max norms are summed per row and the row sums reduced serially in order
(``serial_sum``), so the bits do not depend on the thread count.
"""

from __future__ import annotations

from numba import prange

from bubblebatch.jit import kernel


@kernel(parallel="auto")
def copy_rows(rows, src, dst):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        dst[i, j, k0:k1] = src[i, j, k0:k1]


@kernel(parallel="auto")
def dot_rows(rows, a, b, part):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        s = 0.0
        for k in range(k0, k1):
            s += a[i, j, k] * b[i, j, k]
        part[t] = s


@kernel(parallel="auto")
def absmax_rows(rows, a, part):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        m = 0.0
        for k in range(k0, k1):
            m = max(m, abs(a[i, j, k]))
        part[t] = m


@kernel
def serial_sum(part):
    """Σ part in index order: the fixed-order reduction that makes dot products thread-count independent."""
    s = 0.0
    for t in range(part.shape[0]):
        s += part[t]
    return s


@kernel(parallel="auto")
def update_p(rows, beta, z, p):
    # p = z + β p
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        zr, pr = z[i, j, k0:k1], p[i, j, k0:k1]
        for c in range(k1 - k0):
            pr[c] = zr[c] + beta * pr[c]


@kernel(parallel="auto")
def jacobi_dot(rows, diag, r, z, part):
    # z = D⁻¹ r, part[row] = Σ r·z
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        dr, rr, zr = diag[i, j, k0:k1], r[i, j, k0:k1], z[i, j, k0:k1]
        for c in range(k1 - k0):
            if dr[c] > 0.0:
                zr[c] = rr[c] / dr[c]
        s = 0.0
        for c in range(k1 - k0):
            if dr[c] > 0.0:
                s += rr[c] * zr[c]
        part[t] = s
