"""The pressure solve: A x = b of ``poisson`` by preconditioned conjugate gradients, with the multigrid
V-cycle (``multigrid``), Jacobi or no preconditioner.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from . import scratch as work
from .cg_vectors import absmax_rows, copy_rows, dot_rows, jacobi_dot, serial_sum, update_p
from .grid import zero_rows
from .multigrid import VCycle, first_red_row
from .poisson import PoissonSystem, matvec_dot, residual

METHODS = ("mgpcg", "jacobi", "cg")


@dataclass
class SolveInfo:
    iterations: int
    residual: float        # ||b - A x||∞ / ||b||∞ at exit
    converged: bool
    seconds: float
    method: str
    unknowns: int
    levels: int


@kernel(parallel="auto")
def _update_xr(rows, alpha, p, q, x, r, part, first_red, diag, z):
    # x += α p, r -= α q, part[row] = max |r|; with ``first_red`` also z = the first red half-sweep of
    # the next V-cycle from r (multigrid._first_red, fused: r is read once)
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        xr, pr, rr, qr = x[i, j, k0:k1], p[i, j, k0:k1], r[i, j, k0:k1], q[i, j, k0:k1]
        for c in range(k1 - k0):
            xr[c] += alpha * pr[c]
            rr[c] = rr[c] - alpha * qr[c]
        if first_red:
            first_red_row(diag[i, j, k0:k1], rr, z[i, j, k0:k1], (i + j + k0) & 1)
        m = 0.0
        for c in range(k1 - k0):  # apart: a max does not vectorise (in the same order, the same bits anyway)
            m = max(m, abs(rr[c]))
        part[t] = m


def solve(system: PoissonSystem, b: np.ndarray, *, method: str = "mgpcg", tolerance: float = 1e-6,
          max_iterations: int = 200, smoothing: int = 1, boundary: int = 4, bottom: int = 20,
          x0: np.ndarray | None = None, scratch: work.Scratch | None = None):
    """Solve A x = b (padded vectors) by PCG: ``method`` "mgpcg" (V-cycle), "jacobi" or "cg" (none).

    Stops when ||r||∞ ≤ tolerance·||b||∞ (the same test with or without a first guess). ``x0``: a first
    guess (padded, zero off the water, e.g. ``system.pad``); PCG then starts from r = b - A x0.
    ``scratch``: where the work vectors live (r, z, q, p and the V-cycle's), as zero-kept views that the
    solve zeroes again on its rows before it returns. Kept by the caller from solve to solve, their
    memory is mapped once instead of page-faulted in by every solve. Returns (x padded and new,
    SolveInfo).
    """
    if method not in METHODS:
        raise ValueError(f"unknown pressure method {method!r}; expected one of {METHODS}")
    t0 = time.perf_counter()
    used: list = []  # (level, vector) for the work vectors handed out so far
    try:
        return _pcg(system, b, method, tolerance, max_iterations, smoothing, boundary, bottom, x0, scratch, used, t0)
    finally:
        if scratch is not None:
            for lev, q in used:
                zero_rows(lev.rows, q, parallel=lev.par)


def _pcg(system, b, method, tolerance, max_iterations, smoothing, boundary, bottom, x0, scratch, used, t0):
    # solve's PCG; every work vector, the V-cycle's too, goes into ``used`` as it is made

    def vector(name):
        used.append((system.fine, system.zeros(scratch, name)))
        return used[-1][1]

    f = system.fine
    rows, diag, par = f.rows, f.diag, f.par
    nrows = rows.shape[0]
    part = np.zeros(max(nrows, 1))
    x = system.zeros()
    if nrows == 0:
        return x, SolveInfo(0, 0.0, True, time.perf_counter() - t0, method, 0, len(system.levels))
    r = vector(work.SHARED_ZEROS[0])  # shared with BFECC (scratch.SHARED_ZEROS)
    copy_rows(rows, b, r, parallel=par)  # vectors live on the water rows only: no whole-grid copies
    absmax_rows(rows, r, part, parallel=par)
    bnorm = float(part[:nrows].max())
    if bnorm == 0.0:
        return x, SolveInfo(0, 0.0, True, time.perf_counter() - t0, method, system.unknowns, len(system.levels))
    if x0 is not None:
        copy_rows(rows, x0, x, parallel=par)
        residual(rows, diag, x, b, r, parallel=par)
        absmax_rows(rows, r, part, parallel=par)
        res0 = float(part[:nrows].max()) / bnorm
        if res0 <= tolerance:
            return x, SolveInfo(0, res0, True, time.perf_counter() - t0, method, system.unknowns, len(system.levels))
    z = vector(work.SHARED_ZEROS[1])
    q = vector("pressure_q")
    pr = part[:nrows]
    precond = VCycle(system, smoothing, boundary, bottom, scratch) if method == "mgpcg" else None
    if precond is not None:
        used.extend(precond.work_vectors())
    # the update of x and r also does the next V-cycle's first red half-sweep into z (r is read once)
    first_red = precond is not None and precond.takes_first_red

    def apply_m(first_red_done):
        # z = M⁻¹ r; returns rᵀz
        if method == "mgpcg":
            precond(r, z, pr, first_red_done)  # the last half-sweep also sums rᵀz
        elif method == "jacobi":
            jacobi_dot(rows, diag, r, z, pr, parallel=par)
        else:
            copy_rows(rows, r, z, parallel=par)
            dot_rows(rows, r, z, pr, parallel=par)
        return serial_sum(pr)

    rz = apply_m(False)
    p = vector("pressure_p")
    copy_rows(rows, z, p, parallel=par)
    res = 1.0
    it = 0
    converged = False
    while it < max_iterations:
        matvec_dot(rows, diag, p, q, pr, parallel=par)
        pq = serial_sum(pr)
        if not pq > 0.0:
            break
        alpha = rz / pq
        _update_xr(rows, alpha, p, q, x, r, pr, first_red, diag, z, parallel=par)
        it += 1
        res = float(pr.max()) / bnorm
        if res <= tolerance:
            converged = True
            break
        rz_new = apply_m(first_red)
        beta = rz_new / rz
        rz = rz_new
        update_p(rows, beta, z, p, parallel=par)
    info = SolveInfo(it, res, converged, time.perf_counter() - t0, method, system.unknowns, len(system.levels))
    return x, info
