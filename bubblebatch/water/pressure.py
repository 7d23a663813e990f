"""Pressure projection: the MAC velocity made divergence-free in the water, on a free-surface Poisson
problem solved by multigrid-preconditioned CG.

``project`` assembles the system (``poisson``, which states eqs. (1)-(3)), adds the body force, builds
the right-hand side b of eq. (2), solves A x = b (``pcg``, preconditioned by ``multigrid``) and updates
the faces of the water cells by eq. (1). This module is the entry point of the solve: ``assemble``,
``solve``, ``PoissonSystem``, ``SolveInfo`` and ``METHODS`` are imported from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from . import scratch as work
from .pcg import METHODS, SolveInfo, solve  # noqa: F401 (METHODS re-exported)
from .poisson import AIR, SOLID, WATER, PoissonSystem, assemble, ghost_theta, neighbour_phi


# ---------------------------------------------------------------------------------------------------
# Right-hand side and velocity update (eqs. 1-3)
# ---------------------------------------------------------------------------------------------------


@kernel(parallel="auto")
def _rhs(rows, label, u, v, w, dx, b):
    # b_c = -dx Σ (out - in) face velocity of eq. (2); faces against a solid count as 0
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        i, j = ip - 1, jp - 1
        for kp in range(k0, k1):
            if label[ip, jp, kp] != WATER:
                continue
            k = kp - 1
            f = 0.0
            f += u[i + 1, j, k] if label[ip + 1, jp, kp] != SOLID else 0.0
            f -= u[i, j, k] if label[ip - 1, jp, kp] != SOLID else 0.0
            f += v[i, j + 1, k] if label[ip, jp + 1, kp] != SOLID else 0.0
            f -= v[i, j, k] if label[ip, jp - 1, kp] != SOLID else 0.0
            f += w[i, j, k + 1] if label[ip, jp, kp + 1] != SOLID else 0.0
            f -= w[i, j, k] if label[ip, jp, kp - 1] != SOLID else 0.0
            b[ip, jp, kp] = -dx * f


@kernel(parallel="auto")
def _add_to_water_cells(rows, label, b, value):
    # b_c += value in every water cell (the source term of a divergence target, ``project``)
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            if label[ip, jp, kp] == WATER:
                b[ip, jp, kp] += value


@kernel(parallel="auto")
def _add_field_to_water_cells(rows, label, b, field, scale):
    # b_c += scale field_c in every water cell (a divergence target that varies from cell to cell)
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            if label[ip, jp, kp] == WATER:
                b[ip, jp, kp] += scale * field[ip - 1, jp - 1, kp - 1]


@kernel
def _nb_x(x, phi, label, lab, ip, jp, kp, di, dj, dk, dx, theta_min):
    """x of the neighbour (ip+di, ...) of water cell (ip, jp, kp) with label ``lab``: the ghost value
    x_c (1 - 1/θ) of eq. (3) when it is air (its own value otherwise; unused against a solid)."""
    if lab != AIR:
        return x[ip + di, jp + dj, kp + dk]
    th = ghost_theta(phi[ip - 1, jp - 1, kp - 1], neighbour_phi(phi, label, ip, jp, kp, di, dj, dk, dx), theta_min)
    return x[ip, jp, kp] * (1.0 - 1.0 / th)


@kernel
def _face(q, lab, x_low, x_high, dx):
    """Eq. (1) on a face given the x of its low and high cell: 0 against a solid (∂p/∂n = 0)."""
    return 0.0 if lab == SOLID else q - (x_high - x_low) / dx


@kernel(parallel="auto")
def _apply_pressure(rows, label, x, phi, dx, theta_min, u, v, w):
    # every water cell updates its low faces, and its high faces when the high neighbour is not water:
    # each face is written by exactly one cell (no races)
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        i, j = ip - 1, jp - 1
        for kp in range(k0, k1):
            if label[ip, jp, kp] != WATER:
                continue
            k = kp - 1
            xc = x[ip, jp, kp]
            lab = label[ip - 1, jp, kp]
            u[i, j, k] = _face(u[i, j, k], lab, _nb_x(x, phi, label, lab, ip, jp, kp, -1, 0, 0, dx, theta_min), xc, dx)
            lab = label[ip, jp - 1, kp]
            v[i, j, k] = _face(v[i, j, k], lab, _nb_x(x, phi, label, lab, ip, jp, kp, 0, -1, 0, dx, theta_min), xc, dx)
            lab = label[ip, jp, kp - 1]
            w[i, j, k] = _face(w[i, j, k], lab, _nb_x(x, phi, label, lab, ip, jp, kp, 0, 0, -1, dx, theta_min), xc, dx)
            lab = label[ip + 1, jp, kp]
            if lab != WATER:
                xn = _nb_x(x, phi, label, lab, ip, jp, kp, 1, 0, 0, dx, theta_min)
                u[i + 1, j, k] = _face(u[i + 1, j, k], lab, xc, xn, dx)
            lab = label[ip, jp + 1, kp]
            if lab != WATER:
                xn = _nb_x(x, phi, label, lab, ip, jp, kp, 0, 1, 0, dx, theta_min)
                v[i, j + 1, k] = _face(v[i, j + 1, k], lab, xc, xn, dx)
            lab = label[ip, jp, kp + 1]
            if lab != WATER:
                xn = _nb_x(x, phi, label, lab, ip, jp, kp, 0, 0, 1, dx, theta_min)
                w[i, j, k + 1] = _face(w[i, j, k + 1], lab, xc, xn, dx)


@kernel(parallel="auto")
def _add_to_water_faces(rows, label, q, axis, value):
    # q += value on every face of a water cell, each face once (low faces, and high faces whose
    # neighbour is not water)
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            if label[ip, jp, kp] != WATER:
                continue
            i, j, k = ip - 1, jp - 1, kp - 1
            q[i, j, k] += value
            hi = label[ip + 1, jp, kp] if axis == 0 else (label[ip, jp + 1, kp] if axis == 1 else label[ip, jp, kp + 1])
            if hi != WATER:
                q[i + (axis == 0), j + (axis == 1), k + (axis == 2)] += value


# ---------------------------------------------------------------------------------------------------
# Orchestration
# ---------------------------------------------------------------------------------------------------


def rhs(system: PoissonSystem, u, v, w, out: np.ndarray | None = None) -> np.ndarray:
    """b of eq. (2) as a padded vector (new, or written into the zero padded vector ``out``)."""
    b = system.zeros() if out is None else out
    f = system.fine
    _rhs(f.rows, f.label, u, v, w, system.dx, b, parallel=f.par)
    return b


def add_body_force(system: PoissonSystem, q: np.ndarray, axis: int, dv: float) -> None:
    """q += dv (m/s) on the faces of the water cells of component ``axis`` (the faces the projection sets)."""
    f = system.fine
    _add_to_water_faces(f.rows, f.label, q, int(axis), float(dv), parallel=f.par)


def apply_pressure(system: PoissonSystem, x: np.ndarray, u, v, w) -> None:
    """Eq. (1) in place on the faces of the water cells (solid faces set to 0)."""
    f = system.fine
    _apply_pressure(f.rows, f.label, x, system.phi, system.dx, system.theta_min, u, v, w, parallel=f.par)


@dataclass
class ProjectResult:
    info: SolveInfo
    system: PoissonSystem
    x: np.ndarray          # the padded solution p dt / ρ (m²/s)
    scale: float           # ρ / dt

    @property
    def pressure(self) -> np.ndarray:
        """(nx, ny, nz) pressure in Pa in the water, 0 elsewhere."""
        return self.system.unpad(self.x, self.scale)


def project(u, v, w, phi, dx: float, dt: float, density: float, *, open_top: bool = True, up_axis: int = 1,
            solid=None, theta_min: float = 0.01, tolerance: float = 1e-6, max_iterations: int = 200,
            method: str = "mgpcg", gravity: float = 0.0, guess: np.ndarray | None = None,
            guess_prev: np.ndarray | None = None, guess_ratio: float = 0.0,
            scratch: work.Scratch | None = None, divergence: float = 0.0, cell_divergence=None) -> ProjectResult:
    """Make the MAC velocity (u, v, w) (m/s, modified in place) divergence-free in the water φ < 0.

    p = 0 on the free surface (ghost fluid, eq. 3), zero normal velocity on the box walls (the top too
    unless ``open_top``) and on ``solid`` cells. ``gravity`` (m/s², along minus ``up_axis``) is added to
    the water faces first, so body force and pressure act together in the split step. Faces not
    touching water are left as they are. ``guess``: an (nx, ny, nz) pressure (Pa) to start the solve
    from, such as the last substep's (read on today's water cells only); with ``guess_prev``, the
    one before it, the guess is extrapolated linearly in time: guess + guess_ratio·(guess - guess_prev),
    guess_ratio = dt / the last substep's dt. ``scratch``: where the right-hand side, the first guess and
    the solve's work vectors live (see ``solve``); the result's x is new. ``divergence`` (1/s): ask
    ∇·u = divergence in every water cell instead of 0, b_c += divergence dx² in eq. (2) (the volume
    control's source, volume.py); 0 leaves b as it is. ``cell_divergence``: an (nx, ny, nz) array (1/s)
    asked on top of it, cell by cell (FLIP's particle density correction, flip.py).
    """
    system = assemble(phi, dx, open_top=open_top, up_axis=up_axis, solid=solid, theta_min=theta_min)
    if gravity:
        add_body_force(system, (u, v, w)[up_axis], up_axis, -gravity * dt)
    b = rhs(system, u, v, w, system.zeros(scratch, "pressure_b"))
    if divergence:
        f = system.fine
        _add_to_water_cells(f.rows, f.label, b, float(divergence) * dx * dx, parallel=f.par)
    if cell_divergence is not None:
        f = system.fine
        _add_field_to_water_cells(f.rows, f.label, b, np.ascontiguousarray(cell_divergence, np.float64),
                                  dx * dx, parallel=f.par)
    x0 = None
    try:
        if guess is not None:
            x0 = system.pad(guess, dt / density, guess_prev, guess_ratio, system.zeros(scratch, "pressure_x0"))
        x, info = solve(system, b, method=method, tolerance=tolerance, max_iterations=max_iterations, x0=x0,
                        scratch=scratch)
    finally:
        if scratch is not None:  # put back the zeros, as solve does for its own vectors
            system.clear(*(a for a in (b, x0) if a is not None))
    apply_pressure(system, x, u, v, w)
    return ProjectResult(info, system, x, density / dt)
