"""The free-surface Poisson system of the pressure projection: labels, coefficients, multigrid
hierarchy, the operator on water rows, and padded vectors.

The system (Bridson, *Fluid Simulation for Computer Graphics* 2nd ed., ch. 5; Enright, Nguyen, Gibou &
Fedkiw 2003). With the scaled pressure
x = p·dt/ρ (m²/s), the update of a face between cells L and R is

    u_f ← u*_f - (x_R - x_L) / dx,                                              (1)

and asking ∇·u = 0 in every water cell c gives the 7-point system

    Σ_nb c_nb (x_c - x_nb) = -dx (Σ_faces out-flux* - in-flux*) =: b_c,           (2)

with c_nb = 1 for a water neighbour, 0 for a solid one (∂p/∂n = 0: the face keeps the solid's zero
normal velocity), and for an air neighbour the ghost-fluid Dirichlet condition p = 0 at the
interpolated zero crossing of φ (Gibou, Fedkiw, Cheng & Kang 2002; Enright et al. 2003):

    θ = φ_c / (φ_c - φ_nb) ∈ (0, 1],  x_ghost = x_c (1 - 1/θ),  c_nb = 1/θ,      (3)

θ clamped below at ``theta_min``. An open top is air in the ghost layer above the box with
φ_ghost = φ_c + dx. The matrix is symmetric positive definite whenever every body of water touches air.

Every array of the solve is padded with one ghost cell per side plus one more on the high side (so the
restriction stencil of an odd-sized level stays inside); vectors are zero off the water cells. Kernels
visit *rows*: (i, j, k0, k1) spans of water cells in padded indices, so the cost follows the water; the
boundary band is a list of cells per colour instead (it is cut into short runs). Each kernel is written
once and compiled twice (``kernel(parallel="auto")``), and small levels run the serial build. Dot products are
summed per row and the row sums added serially in order, so the bits do not depend on the thread count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from . import scratch as work
from .grid import extent_rows, zero_rows

AIR, WATER, SOLID = 0, 1, 2


# ---------------------------------------------------------------------------------------------------
# Serial and threaded builds of one kernel
# ---------------------------------------------------------------------------------------------------

# Small levels run serially: a parallel launch costs a thread barrier, and on shared cores a barrier can
# cost a whole scheduler time slice. Every kernel of the solve (here and in multigrid, cg_vectors, pcg
# and pressure) writes only its own cells (or its own row's partial sum), so both builds give the same bits.
PARALLEL_CELLS = 4096             # row and band kernels over fewer cells than this run serially
PARALLEL_GRID = 8 * PARALLEL_CELLS  # grid kernels (labels, diagonals) over fewer padded cells than this


# ---------------------------------------------------------------------------------------------------
# Building the system
# ---------------------------------------------------------------------------------------------------


@kernel
def ghost_theta(phi_c, phi_nb, theta_min):
    """Eq. (3): the fraction of the way from a water centre to an air one where φ crosses zero."""
    th = phi_c / (phi_c - phi_nb)
    if not th >= theta_min:  # also catches NaN
        th = theta_min
    if th > 1.0:
        th = 1.0
    return th


@kernel
def _outside_label(i, j, k, n0, n1, n2, open_top, up):
    """Label of ghost cell (i, j, k) of an n0×n1×n2 box: the open top is air all along the ghost layer
    above the box, walls elsewhere."""
    top = (up == 0 and i >= n0) or (up == 1 and j >= n1) or (up == 2 and k >= n2)
    if up == 0:
        sides = 0 <= j < n1 and 0 <= k < n2
    elif up == 1:
        sides = 0 <= i < n0 and 0 <= k < n2
    else:
        sides = 0 <= i < n0 and 0 <= j < n1
    return AIR if (open_top and top and sides) else SOLID


@kernel(parallel="auto")
def _fine_labels(phi, solid, use_solid, open_top, up, label):
    """label (padded) of each cell: water where φ < 0, solid from the mask and the box walls."""
    nx, ny, nz = phi.shape
    px, py, pz = label.shape
    for ip in prange(px):
        for jp in range(py):
            for kp in range(pz):
                i, j, k = ip - 1, jp - 1, kp - 1
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                    if use_solid and solid[i, j, k]:
                        label[ip, jp, kp] = SOLID
                    elif phi[i, j, k] < 0.0:
                        label[ip, jp, kp] = WATER
                    else:
                        label[ip, jp, kp] = AIR
                else:
                    label[ip, jp, kp] = _outside_label(i, j, k, nx, ny, nz, open_top, up)


@kernel(parallel="auto")
def _coarsen_labels(fine, nf, open_top, up, coarse):
    """McAdams et al. 2010: Dirichlet if any child is, else interior if any child is, else Neumann."""
    px, py, pz = coarse.shape
    nc0, nc1, nc2 = px - 3, py - 3, pz - 3
    for Ip in prange(px):
        for Jp in range(py):
            for Kp in range(pz):
                I, J, K = Ip - 1, Jp - 1, Kp - 1
                if not (0 <= I < nc0 and 0 <= J < nc1 and 0 <= K < nc2):
                    coarse[Ip, Jp, Kp] = _outside_label(I, J, K, nc0, nc1, nc2, open_top, up)
                    continue
                air = False
                wet = False
                for a in range(2):
                    i = 2 * I + a
                    if i >= nf[0]:
                        continue
                    for b in range(2):
                        j = 2 * J + b
                        if j >= nf[1]:
                            continue
                        for c in range(2):
                            k = 2 * K + c
                            if k >= nf[2]:
                                continue
                            lab = fine[i + 1, j + 1, k + 1]
                            if lab == AIR:
                                air = True
                            elif lab == WATER:
                                wet = True
                coarse[Ip, Jp, Kp] = AIR if air else (WATER if wet else SOLID)


@kernel
def neighbour_phi(phi, label, ip, jp, kp, di, dj, dk, dx):
    """φ of the neighbour (ip+di, ...) of water cell (ip, jp, kp); in the open-top ghost, φ_c + dx."""
    nx, ny, nz = phi.shape
    i, j, k = ip + di - 1, jp + dj - 1, kp + dk - 1
    if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
        return phi[i, j, k]
    return phi[ip - 1, jp - 1, kp - 1] + dx


@kernel(parallel="auto")
def _diagonal(phi, label, dx, theta_min, ghost_fluid, diag, first, last, count):
    """Diagonal of (2) on the water cells of a zeroed ``diag``, and per (i, j) row the first and last k
    (padded) with diag > 0 and their count (first = -1 for none).

    ``ghost_fluid``: the fine level's coefficients (3) for an air neighbour; else (a coarse level,
    rediscretised) 1 for any non-solid neighbour.
    """
    px, py, pz = label.shape
    for ip in prange(1, px - 2):
        for jp in range(1, py - 2):
            f = -1
            l = -1
            n_wet = 0
            for kp in range(1, pz - 2):
                if label[ip, jp, kp] != WATER:
                    continue
                d = 0.0
                for n in range(6):
                    ax = n >> 1
                    s = 1 if (n & 1) else -1
                    di = s if ax == 0 else 0
                    dj = s if ax == 1 else 0
                    dk = s if ax == 2 else 0
                    lab = label[ip + di, jp + dj, kp + dk]
                    if lab == WATER or (lab == AIR and not ghost_fluid):
                        d += 1.0
                    elif lab == AIR:
                        phi_n = neighbour_phi(phi, label, ip, jp, kp, di, dj, dk, dx)
                        th = ghost_theta(phi[ip - 1, jp - 1, kp - 1], phi_n, theta_min)
                        d += 1.0 / th
                diag[ip, jp, kp] = d
                if d > 0.0:
                    if f < 0:
                        f = kp
                    l = kp
                    n_wet += 1
            first[ip, jp] = f
            last[ip, jp] = l
            count[ip, jp] = n_wet


@kernel(parallel="auto")
def _band_seed(label, diag, rows, air_only, out):
    """out = 1 on water cells with a non-water (or, with ``air_only``, an air) face neighbour."""
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            if diag[ip, jp, kp] > 0.0:
                near = False
                for n in range(6):
                    s = 1 if (n & 1) else -1
                    ax = n >> 1
                    lab = label[ip + (s if ax == 0 else 0), jp + (s if ax == 1 else 0), kp + (s if ax == 2 else 0)]
                    if lab == AIR or (lab == SOLID and not air_only):
                        near = True
                out[ip, jp, kp] = 1 if near else 0


@kernel(parallel="auto")
def _band_grow(diag, rows, src, out):
    """out = 1 on water cells that are in src or have a face neighbour in src."""
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            if diag[ip, jp, kp] > 0.0:
                near = (src[ip, jp, kp] or src[ip - 1, jp, kp] or src[ip + 1, jp, kp] or src[ip, jp - 1, kp]
                        or src[ip, jp + 1, kp] or src[ip, jp, kp - 1] or src[ip, jp, kp + 1])
                out[ip, jp, kp] = 1 if near else 0


@kernel(parallel="auto")
def _band_cells(rows, mask, offsets, red, black):
    """Flat padded indices of the cells of ``rows`` where mask is set, by colour (i + j + k) % 2, in row
    order: row t's start at offsets[t] in each list. With empty lists, only counts them into offsets."""
    py, pz = mask.shape[1], mask.shape[2]
    fill = red.shape[0] + black.shape[0] > 0
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        n0 = offsets[t, 0]
        n1 = offsets[t, 1]
        for kp in range(k0, k1):
            if mask[ip, jp, kp]:
                if (ip + jp + kp) & 1:
                    if fill:
                        black[n1] = (ip * py + jp) * pz + kp
                    n1 += 1
                else:
                    if fill:
                        red[n0] = (ip * py + jp) * pz + kp
                    n0 += 1
        if not fill:
            offsets[t, 0] = n0
            offsets[t, 1] = n1


def _band(label, diag, rows, width, air_only, parallel) -> tuple[np.ndarray, np.ndarray]:
    """The (red, black) flat indices of the water cells within ``width`` face steps of a non-water cell
    (McAdams et al. 2010's boundary band; none for width 0)."""
    none = np.zeros(0, np.int64)
    if width <= 0 or not len(rows):
        return none, none
    band = np.zeros(label.shape, np.uint8)
    _band_seed(label, diag, rows, bool(air_only), band, parallel=parallel)
    for _ in range(width - 1):
        grown = np.zeros(label.shape, np.uint8)
        _band_grow(diag, rows, band, grown, parallel=parallel)
        band = grown
    counts = np.zeros((len(rows), 2), np.int64)
    _band_cells(rows, band, counts, none, none, parallel=parallel)
    offsets = np.zeros_like(counts)
    np.cumsum(counts[:-1], axis=0, out=offsets[1:])
    red, black = np.empty(int(counts[:, 0].sum()), np.int64), np.empty(int(counts[:, 1].sum()), np.int64)
    _band_cells(rows, band, offsets, red, black, parallel=parallel)
    return red, black


# ---------------------------------------------------------------------------------------------------
# The operator on rows: y = A x and r = b - A x
# ---------------------------------------------------------------------------------------------------

@kernel
def nbsum(x, i, j, k):
    return x[i - 1, j, k] + x[i + 1, j, k] + x[i, j - 1, k] + x[i, j + 1, k] + x[i, j, k - 1] + x[i, j, k + 1]


# The row kernels read and write 1D views of their rows that start at index 0 (padded rows have k0 >= 1,
# so the centre view may start one cell early), so that the loops vectorise: indexed as x[i, j, k - 1],
# an index the compiler cannot prove non-negative keeps Numba's wrap-around select in every address.
# Sums stay in loops of their own, in order. (multigrid._rbgs, an in-place every-other-cell loop,
# indexes the grid directly.)


@kernel
def _stencil_rows(x, diag, i, j, k0, k1):
    """Views of row (i, j), cells k0..k1-1, for the 7-point stencil: x from k0 - 1 to k1 (the centre row
    with its two ends), the four side rows of x, and diag."""
    return (x[i, j, k0 - 1:k1 + 1], x[i - 1, j, k0:k1], x[i + 1, j, k0:k1], x[i, j - 1, k0:k1], x[i, j + 1, k0:k1],
            diag[i, j, k0:k1])


@kernel
def _nbsum_rows(xc, xw, xe, xs, xn, q):
    """nbsum on the views of _stencil_rows at cell q of the row, in the same order."""
    return xw[q] + xe[q] + xs[q] + xn[q] + xc[q] + xc[q + 2]


@kernel(parallel="auto")
def matvec_dot(rows, diag, x, y, part):
    # y = A x, eq. (2): diag·x_c - Σ water neighbours (x is zero off water), and part[row] = Σ x·y (the
    # pᵀAp of CG)
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        xc, xw, xe, xs, xn, dr = _stencil_rows(x, diag, i, j, k0, k1)
        yr = y[i, j, k0:k1]
        for q in range(k1 - k0):
            if dr[q] > 0.0:
                yr[q] = dr[q] * xc[q + 1] - _nbsum_rows(xc, xw, xe, xs, xn, q)
        s = 0.0
        for q in range(k1 - k0):  # in order, apart from the loop above: a sum does not vectorise
            if dr[q] > 0.0:
                s += xc[q + 1] * yr[q]
        part[t] = s


@kernel(parallel="auto")
def residual(rows, diag, x, b, r):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        xc, xw, xe, xs, xn, dr = _stencil_rows(x, diag, i, j, k0, k1)
        br, rr = b[i, j, k0:k1], r[i, j, k0:k1]
        for q in range(k1 - k0):
            if dr[q] > 0.0:
                rr[q] = br[q] - (dr[q] * xc[q + 1] - _nbsum_rows(xc, xw, xe, xs, xn, q))


# ---------------------------------------------------------------------------------------------------
# Padded vectors
# ---------------------------------------------------------------------------------------------------


@kernel(parallel="auto")
def _unpad(rows, xp, scale, out):
    # out = scale·xp on the rows (cell indices), the rest of out as it is
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            out[ip - 1, jp - 1, kp - 1] = xp[ip, jp, kp] * scale


@kernel(parallel="auto")
def _pad(rows, diag, q, q_prev, ratio, scale, out):
    # out = scale·(q + ratio·(q - q_prev)) on the water cells of the rows (padded indices), 0 on the
    # rows' other cells; ratio 0 gives scale·q exactly
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for kp in range(k0, k1):
            if diag[ip, jp, kp] > 0.0:
                a = q[ip - 1, jp - 1, kp - 1]
                out[ip, jp, kp] = (a + ratio * (a - q_prev[ip - 1, jp - 1, kp - 1])) * scale
            else:
                out[ip, jp, kp] = 0.0


# ---------------------------------------------------------------------------------------------------
# Assembly
# ---------------------------------------------------------------------------------------------------


def _padded(shape) -> tuple[int, int, int]:
    return tuple(int(n) + 3 for n in shape)


@dataclass
class Level:
    """One multigrid level: labels, operator diagonal, water rows, boundary band and work vectors."""

    shape: tuple[int, int, int]
    label: np.ndarray
    diag: np.ndarray
    rows: np.ndarray
    band: tuple[np.ndarray, np.ndarray]  # flat padded indices of the band's red and black cells
    unknowns: int = 0       # cells with diag > 0
    par: bool = True        # the level's rows are worth a parallel launch
    band_par: bool = True


@dataclass
class PoissonSystem:
    """The assembled system (2)-(3) on one φ, with its multigrid hierarchy (built on first use)."""

    shape: tuple[int, int, int]
    dx: float
    theta_min: float
    open_top: bool
    up_axis: int
    phi: np.ndarray
    levels: list[Level]

    @property
    def fine(self) -> Level:
        return self.levels[0]

    @property
    def unknowns(self) -> int:
        return self.fine.unknowns

    def zeros(self, scratch: work.Scratch | None = None, name: str = "") -> np.ndarray:
        """A zero padded vector: new, or with a ``scratch`` its zero-kept view ``name`` (whose zeros the
        caller puts back with ``clear``)."""
        return work.zeros(scratch, name, _padded(self.shape))

    def clear(self, *vectors: np.ndarray) -> None:
        """Zero padded vectors written on the fine level's rows only (as every vector of the solve is)."""
        f = self.fine
        for q in vectors:
            zero_rows(f.rows, q, parallel=f.par)

    def pad(self, q: np.ndarray, scale: float = 1.0, q_prev: np.ndarray | None = None, ratio: float = 0.0,
            out: np.ndarray | None = None) -> np.ndarray:
        """A cell field (nx, ny, nz), times ``scale``, as a padded vector, zero off the water cells
        (written on the water's rows only: the cost follows the water). With ``q_prev``, the field
        extrapolated linearly, q + ratio·(q - q_prev). ``out``: a zero padded vector to write it into."""
        q = np.ascontiguousarray(q, np.float64)
        prev = q if q_prev is None else np.ascontiguousarray(q_prev, np.float64)
        for a in (q, prev):
            if a.shape != self.shape:
                raise ValueError(f"field has shape {a.shape}, the system {self.shape}")
        out = self.zeros() if out is None else out
        f = self.fine
        _pad(f.rows, f.diag, q, prev, float(ratio) if q_prev is not None else 0.0, float(scale), out, parallel=f.par)
        return out

    def unpad(self, xp: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """The padded vector ``xp``, times ``scale``, as a cell field: zero off the water's rows."""
        out = np.zeros(self.shape)
        _unpad(self.fine.rows, xp, float(scale), out, parallel=self.fine.par)
        return out

    def matvec(self, xp: np.ndarray) -> np.ndarray:
        y = self.zeros()
        matvec_dot(self.fine.rows, self.fine.diag, xp, y, np.zeros(len(self.fine.rows)), parallel=self.fine.par)
        return y


def _cells(rows: np.ndarray) -> int:
    return int((rows[:, 3] - rows[:, 2]).sum()) if len(rows) else 0


def _level(label, phi, dx, theta_min, ghost_fluid, band_width, band_air_only) -> Level:
    """A level's diagonal, rows and band from its labels (``ghost_fluid``: the fine level, from φ)."""
    grid_par = label.size >= PARALLEL_GRID
    diag = np.zeros(label.shape)
    first = np.empty(label.shape[:2], np.int64)
    first[:] = -1
    last, count = first.copy(), np.zeros(label.shape[:2], np.int64)
    _diagonal(phi, label, dx, theta_min, ghost_fluid, diag, first, last, count, parallel=grid_par)
    rows = extent_rows(first, last)  # padded indices
    par = _cells(rows) >= PARALLEL_CELLS
    band = _band(label, diag, rows, band_width, band_air_only, par)
    shape = tuple(n - 3 for n in label.shape)
    band_par = len(band[0]) + len(band[1]) >= PARALLEL_CELLS
    return Level(shape, label, diag, rows, band, int(count.sum()), par, band_par)


def assemble(phi, dx: float, *, open_top: bool = True, up_axis: int = 1, solid=None,
             theta_min: float = 0.01, coarsest: int = 4, band_width: int = 1, band_air_only: bool = False) -> PoissonSystem:
    """Assemble (2)-(3) for the water φ < 0 and build the multigrid hierarchy down to ``coarsest`` cells.

    ``solid`` is an optional boolean (nx, ny, nz) mask of static collider cells (Neumann, like the walls).
    """
    phi = np.ascontiguousarray(phi, np.float64)
    shape = phi.shape
    use_solid = solid is not None
    sol = np.ascontiguousarray(solid, np.bool_) if use_solid else np.zeros((1, 1, 1), np.bool_)
    if use_solid and sol.shape != shape:
        raise ValueError(f"solid mask has shape {sol.shape}, φ has {shape}")
    label = np.empty(_padded(shape), np.int8)
    _fine_labels(phi, sol, use_solid, bool(open_top), int(up_axis), label, parallel=label.size >= PARALLEL_GRID)
    band = (band_width, band_air_only)
    levels = [_level(label, phi, float(dx), float(theta_min), True, *band)]
    no_phi = np.zeros((1, 1, 1))
    while max(levels[-1].shape) > coarsest:
        fs = levels[-1].shape
        clabel = np.empty(_padded(tuple(-(-n // 2) for n in fs)), np.int8)
        _coarsen_labels(levels[-1].label, np.array(fs, np.int64), bool(open_top), int(up_axis), clabel,
                        parallel=clabel.size >= PARALLEL_GRID)
        levels.append(_level(clabel, no_phi, 1.0, 1.0, False, *band))
    return PoissonSystem(shape, float(dx), float(theta_min), bool(open_top), int(up_axis), phi, levels)
