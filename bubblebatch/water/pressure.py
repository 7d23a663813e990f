"""Pressure projection: a free-surface Poisson problem solved by multigrid-preconditioned CG.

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

The solver (McAdams, Sifakis & Teran 2010, "A parallel multigrid Poisson solver for fluids simulation
on large grids"): conjugate gradients preconditioned by one V-cycle. Coarse levels halve each axis;
a coarse cell is Dirichlet (air) if any child is, else interior (water) if any child is, else
Neumann (solid). Coarse operators are rediscretised (the 7-point stencil with air at distance 1).
Transfers are trilinear prolongation P and restriction R = Pᵀ/8 (the (1,3,3,1)/8 stencil per axis);
the coarse right-hand side is 4 R r, the ratio of the h² scalings of (2). Smoothing is red-black
Gauss-Seidel, `smoothing` sweeps red-then-black going down and black-then-red coming up, with
`boundary` extra sweeps on the water cells next to air or a wall (the boundary smoothing of McAdams
et al.; a thin band, 6 % of the cells of a 128³ tank), also mirrored; the bottom solve is a
mirrored sequence of sweeps. The V-cycle is thus a symmetric linear operator and a valid PCG
preconditioner. Measured on a wavy half-full tank to 1e-6 (random right-hand side): 9 iterations at
32³, 64³ and 128³ with (smoothing, boundary) = (1, 4); without boundary smoothing, (2, 0), 11, 13, 19.
bench/bench_pressure.py (gravity + swirl): 11, 12, 13 iterations at 64³, 128³, 256³.

Every array of the solve is padded with one ghost cell per side plus one more on the high side (so the
restriction stencil of an odd-sized level stays inside); vectors are zero off the water cells. Kernels
visit *rows*: (i, j, k0, k1) spans of water cells in padded indices, so the cost follows the water; the
boundary band is a list of cells per colour instead (it is cut into short runs). Each kernel is written
once and compiled twice (``kernel(parallel="auto")``), and small levels run the serial build. Dot products are
summed per row and the row sums added serially in order, so the bits do not depend on the thread count.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from . import scratch as work
from .grid import extent_rows, zero_rows

AIR, WATER, SOLID = 0, 1, 2
METHODS = ("mgpcg", "jacobi", "cg")


# ---------------------------------------------------------------------------------------------------
# Serial and threaded builds of one kernel
# ---------------------------------------------------------------------------------------------------

# Small levels run serially: a parallel launch costs a thread barrier, and on shared cores a barrier can
# cost a whole scheduler time slice. Every kernel below writes only its own cells (or its own row's
# partial sum), so both builds give the same bits.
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
def _phi_nb(phi, label, ip, jp, kp, di, dj, dk, dx):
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
                        th = ghost_theta(phi[ip - 1, jp - 1, kp - 1], _phi_nb(phi, label, ip, jp, kp, di, dj, dk, dx),
                                         theta_min)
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
# Operator, smoother and transfers (McAdams et al. 2010)
# ---------------------------------------------------------------------------------------------------

NO_SUM = np.zeros(0)  # a ``part`` argument that asks for no per-row sums


@kernel
def _nbsum(x, i, j, k):
    return x[i - 1, j, k] + x[i + 1, j, k] + x[i, j - 1, k] + x[i, j + 1, k] + x[i, j, k - 1] + x[i, j, k + 1]


# The row kernels read and write 1D views of their rows that start at index 0 (padded rows have k0 >= 1,
# so the centre view may start one cell early): indexed as x[i, j, k - 1], an index the compiler cannot
# prove non-negative kept Numba's wrap-around select in every address, and the loops did not vectorise.
# The arithmetic, and its order, is unchanged; sums stay in loops of their own, in order. Measured on
# random rows, one process: the residual in 0.70 of the time at 128³ (0.82 at 64³), the matrix-vector
# product 0.84, p = z + βp 0.75. Not _rbgs: its in-place, every-other-cell loop was slower on views
# (3.6 against 3.1 ms a pair of half-sweeps at 128³).


@kernel
def _stencil_rows(x, diag, i, j, k0, k1):
    """Views of row (i, j), cells k0..k1-1, for the 7-point stencil: x from k0 - 1 to k1 (the centre row
    with its two ends), the four side rows of x, and diag."""
    return (x[i, j, k0 - 1:k1 + 1], x[i - 1, j, k0:k1], x[i + 1, j, k0:k1], x[i, j - 1, k0:k1], x[i, j + 1, k0:k1],
            diag[i, j, k0:k1])


@kernel
def _nbsum_rows(xc, xw, xe, xs, xn, q):
    """_nbsum on the views of _stencil_rows at cell q of the row, in the same order."""
    return xw[q] + xe[q] + xs[q] + xn[q] + xc[q] + xc[q + 2]


@kernel(parallel="auto")
def _matvec_dot(rows, diag, x, y, part):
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
def _residual(rows, diag, x, b, r):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        xc, xw, xe, xs, xn, dr = _stencil_rows(x, diag, i, j, k0, k1)
        br, rr = b[i, j, k0:k1], r[i, j, k0:k1]
        for q in range(k1 - k0):
            if dr[q] > 0.0:
                rr[q] = br[q] - (dr[q] * xc[q + 1] - _nbsum_rows(xc, xw, xe, xs, xn, q))


@kernel(parallel="auto")
def _rbgs(rows, diag, x, b, color, part):
    # one colour of red-black Gauss-Seidel: x_c = (b_c + Σ nb x) / diag on cells with (i+j+k)%2 == color;
    # a colour reads only the other colour, so the sweep is race-free and order-independent. With a
    # ``part`` (not NO_SUM), also part[row] = Σ b·x: after the last red half-sweep of a V-cycle, the rᵀz
    # of PCG (black cells are final already, red ones once updated)
    dot = part.shape[0] > 0
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        for k in range(k0 + ((i + j + k0 + color) & 1), k1, 2):
            d = diag[i, j, k]
            if d > 0.0:
                x[i, j, k] = (b[i, j, k] + _nbsum(x, i, j, k)) / d
        if dot:
            s = 0.0
            for k in range(k0, k1):
                s += b[i, j, k] * x[i, j, k]
            part[t] = s


@kernel(parallel="auto")
def _gs_band(red, black, diag, x, b, sweeps, black_first):
    # ``sweeps`` red-black pairs of _rbgs's half-sweep on the boundary band's lists of cells (flat padded
    # indices), whose rows are too short for the row loop to pay; black first with ``black_first``. One
    # call for all of them: a V-cycle does this on every level, twice.
    si, sj = x.shape[1] * x.shape[2], x.shape[2]
    xf, bf, df = x.reshape(x.size), b.reshape(b.size), diag.reshape(diag.size)
    for _ in range(sweeps):
        for h in range(2):
            cells = black if (h == 0) == black_first else red
            for t in prange(cells.shape[0]):
                c = cells[t]
                xf[c] = (bf[c] + (xf[c - si] + xf[c + si] + xf[c - sj] + xf[c + sj] + xf[c - 1] + xf[c + 1])) / df[c]


@kernel
def _first_red_row(dr, br, xr, parity):
    """The first red half-sweep on the views of one row, whose first cell has (i + j + k) % 2 = parity."""
    for q in range(dr.shape[0]):
        d = dr[q]
        xr[q] = br[q] / d if (d > 0.0 and ((parity + q) & 1) == 0) else 0.0


@kernel(parallel="auto")
def _first_red(rows, diag, x, b):
    # a red sweep from x = 0: red x_c = b_c / diag (its black neighbours are 0), black x_c = 0; this
    # replaces zeroing x and the first half-sweep of a V-cycle level
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        _first_red_row(diag[i, j, k0:k1], b[i, j, k0:k1], x[i, j, k0:k1], (i + j + k0) & 1)


@kernel
def _gs_serial(rows, diag, x, b, sweeps, reverse):
    # bottom solve: `sweeps` red-black pairs, red first (reverse=False) or black first (reverse=True)
    for s in range(sweeps):
        for h in range(2):
            color = (1 - h) if reverse else h
            for t in range(rows.shape[0]):
                i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
                for k in range(k0 + ((i + j + k0 + color) & 1), k1, 2):
                    d = diag[i, j, k]
                    if d > 0.0:
                        x[i, j, k] = (b[i, j, k] + _nbsum(x, i, j, k)) / d


@kernel
def _w4(a):
    # 1D restriction weights (1, 3, 3, 1)/4 of fine cells 2I-1 .. 2I+2 for coarse cell I
    return 0.25 if (a == 0 or a == 3) else 0.75


@kernel(parallel="auto")
def _restrict(crows, cdiag, r, bc):
    # bc = 4 R r = (Pᵀ r) / 2 on coarse water cells; fine padded index of offset a is 2 Ip - 2 + a.
    # Per coarse row, each (a, b) pair of fine rows is summed along K for the whole row in a loop of its
    # own, on a view of the fine row from 2 K0 - 2 (affine indices 2m .. 2m + 3: the loop vectorises),
    # into per-row sums; the result is written on the water cells by a select. Each cell's sums keep
    # their order (c, then b, then a, each from 0): same bits, 0.64 of the time at 128³, 0.75 on the
    # first coarse level.
    for t in prange(crows.shape[0]):
        I, J, K0, K1 = crows[t, 0], crows[t, 1], crows[t, 2], crows[t, 3]
        n = K1 - K0
        s = np.zeros(n)
        sa = np.empty(n)
        for a in range(4):
            i = 2 * I - 2 + a
            sa[:] = 0.0
            for b in range(4):
                rr = r[i, 2 * J - 2 + b, 2 * K0 - 2:]
                wb = _w4(b)
                for m in range(n):
                    sb = 0.0
                    sb += 0.25 * rr[2 * m]
                    sb += 0.75 * rr[2 * m + 1]
                    sb += 0.75 * rr[2 * m + 2]
                    sb += 0.25 * rr[2 * m + 3]
                    sa[m] += wb * sb
            wa = _w4(a)
            for m in range(n):
                s[m] += wa * sa[m]
        br, dr = bc[I, J, K0:K1], cdiag[I, J, K0:K1]
        for m in range(n):
            br[m] = 0.5 * s[m] if dr[m] > 0.0 else br[m]


@kernel
def _trilinear8(a, b, c, d, ka, kb):
    """The prolongation's weighted sum of coarse cells ka and kb (along K) of the coarse rows a, b (at
    the parent's I; Ja and Jb) and c, d (at I's other neighbour): weights 3/4 to the parent, 1/4 else."""
    return 0.75 * (
        0.75 * (0.75 * a[ka] + 0.25 * a[kb]) + 0.25 * (0.75 * b[ka] + 0.25 * b[kb])
    ) + 0.25 * (
        0.75 * (0.75 * c[ka] + 0.25 * c[kb]) + 0.25 * (0.75 * d[ka] + 0.25 * d[kb])
    )


@kernel(parallel="auto")
def _prolong_add(frows, fdiag, xc, x):
    # x += P xc on fine water cells: trilinear, weights 3/4 to the parent and 1/4 to its other neighbour.
    # Per row, the sums of the even and of the odd fine k go into a buffer in loops of their own: along
    # a parity the coarse indices are affine in the loop index (even k = 2m reads K = m + 1 and m, odd
    # k = 2m + 1 reads m + 1 and m + 2), so on views from the first coarse cell the loops vectorise;
    # the buffer is then added on the water cells by a select. The same sums in the same order: 0.57 of
    # the time at 128³, 0.52 on its first coarse level, same bits.
    for t in prange(frows.shape[0]):
        ip, jp, k0, k1 = frows[t, 0], frows[t, 1], frows[t, 2], frows[t, 3]
        i = ip - 1
        j = jp - 1
        Ia = i // 2 + 1
        Ib = Ia - 1 if (i & 1) == 0 else Ia + 1
        Ja = j // 2 + 1
        Jb = Ja - 1 if (j & 1) == 0 else Ja + 1
        n = k1 - k0
        buf = np.empty(n)
        for parity in range(2):
            q0 = 0 if ((k0 - 1) & 1) == parity else 1  # the first q whose fine k = k0 - 1 + q has this parity
            m0 = (k0 - 1 + q0) >> 1
            a, b, c, d = xc[Ia, Ja, m0:], xc[Ia, Jb, m0:], xc[Ib, Ja, m0:], xc[Ib, Jb, m0:]
            out = buf[q0:]
            if parity == 0:
                for m in range((n - q0 + 1) // 2):
                    out[2 * m] = _trilinear8(a, b, c, d, m + 1, m)
            else:
                for m in range((n - q0 + 1) // 2):
                    out[2 * m] = _trilinear8(a, b, c, d, m + 1, m + 2)
        xr, dr = x[ip, jp, k0:k1], fdiag[ip, jp, k0:k1]
        for q in range(n):
            xr[q] = xr[q] + buf[q] if dr[q] > 0.0 else xr[q]


# ---------------------------------------------------------------------------------------------------
# CG vector kernels (per-row partial sums, reduced serially)
# ---------------------------------------------------------------------------------------------------


@kernel(parallel="auto")
def _copy_rows(rows, src, dst):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        dst[i, j, k0:k1] = src[i, j, k0:k1]


@kernel(parallel="auto")
def _dot_rows(rows, a, b, part):
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        s = 0.0
        for k in range(k0, k1):
            s += a[i, j, k] * b[i, j, k]
        part[t] = s


@kernel(parallel="auto")
def _absmax_rows(rows, a, part):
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
def _update_xr(rows, alpha, p, q, x, r, part, first_red, diag, z):
    # x += α p, r -= α q, part[row] = max |r|; with ``first_red`` also z = the first red half-sweep of
    # the next V-cycle from r (_first_red, fused: r is read once)
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        xr, pr, rr, qr = x[i, j, k0:k1], p[i, j, k0:k1], r[i, j, k0:k1], q[i, j, k0:k1]
        for c in range(k1 - k0):
            xr[c] += alpha * pr[c]
            rr[c] = rr[c] - alpha * qr[c]
        if first_red:
            _first_red_row(diag[i, j, k0:k1], rr, z[i, j, k0:k1], (i + j + k0) & 1)
        m = 0.0
        for c in range(k1 - k0):  # apart: a max does not vectorise (in the same order, the same bits anyway)
            m = max(m, abs(rr[c]))
        part[t] = m


@kernel(parallel="auto")
def _update_p(rows, beta, z, p):
    # p = z + β p
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        zr, pr = z[i, j, k0:k1], p[i, j, k0:k1]
        for c in range(k1 - k0):
            pr[c] = zr[c] + beta * pr[c]


@kernel(parallel="auto")
def _jacobi_dot(rows, diag, r, z, part):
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


@kernel
def _nb_x(x, phi, label, lab, ip, jp, kp, di, dj, dk, dx, theta_min):
    """x of the neighbour (ip+di, ...) of water cell (ip, jp, kp) with label ``lab``: the ghost value
    x_c (1 - 1/θ) of eq. (3) when it is air (its own value otherwise; unused against a solid)."""
    if lab != AIR:
        return x[ip + di, jp + dj, kp + dk]
    th = ghost_theta(phi[ip - 1, jp - 1, kp - 1], _phi_nb(phi, label, ip, jp, kp, di, dj, dk, dx), theta_min)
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
# Orchestration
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
class SolveInfo:
    iterations: int
    residual: float        # ||b - A x||∞ / ||b||∞ at exit
    converged: bool
    seconds: float
    method: str
    unknowns: int
    levels: int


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
        _matvec_dot(self.fine.rows, self.fine.diag, xp, y, np.zeros(len(self.fine.rows)), parallel=self.fine.par)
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


class VCycle:
    """z = M⁻¹ r: one symmetric multigrid V-cycle (McAdams et al. 2010), a PCG preconditioner.

    Going down: ``smoothing`` red-black sweeps, then ``boundary`` red-black sweeps on the boundary band;
    coming up the same in the mirrored order (band first, black-red); bottom: ``bottom`` red-black then
    ``bottom`` black-red sweeps. The mirrored sequence makes M symmetric.

    Its work vectors (every level's residual but the bottom's; a coarse level's x and b) are new zero
    arrays, or with a ``scratch`` zero-kept views of it, whose zeros the caller puts back
    (``work_vectors``).
    """

    def __init__(self, system: PoissonSystem, smoothing: int = 1, boundary: int = 4, bottom: int = 20,
                 scratch: work.Scratch | None = None):
        self.levels = system.levels
        self.nu = max(1, int(smoothing))
        self.nb = int(boundary)
        self.bottom = int(bottom)

        def vec(lvl, name):
            return work.zeros(scratch, f"pressure_mg{lvl}_{name}", self.levels[lvl].label.shape)

        n = len(self.levels)
        self.r = [vec(lvl, "r") for lvl in range(n - 1)] + [None]
        self.x = [None] + [vec(lvl, "x") for lvl in range(1, n)]  # the fine level's x and b are z and r
        self.b = [None] + [vec(lvl, "b") for lvl in range(1, n)]

    def work_vectors(self) -> list:
        """(level, vector) for each work vector: every kernel writes a level's vectors on its rows only."""
        return [(lev, q) for lev, vs in zip(self.levels, zip(self.r, self.x, self.b)) for q in vs if q is not None]

    @property
    def takes_first_red(self) -> bool:
        """Whether a caller may do the fine level's first red half-sweep (``_update_xr`` with first_red)."""
        return len(self.levels) > 1

    def _band(self, lev, x, b, black_first):
        if len(lev.band[0]) + len(lev.band[1]):
            _gs_band(lev.band[0], lev.band[1], lev.diag, x, b, self.nb, black_first, parallel=lev.band_par)

    def _down(self, lev, x, b, first_red_done=False):
        # from x = 0: the first red half-sweep needs no zeroing and reads no neighbours
        if not first_red_done:
            _first_red(lev.rows, lev.diag, x, b, parallel=lev.par)
        _rbgs(lev.rows, lev.diag, x, b, 1, NO_SUM, parallel=lev.par)
        for _ in range(self.nu - 1):
            _rbgs(lev.rows, lev.diag, x, b, 0, NO_SUM, parallel=lev.par)
            _rbgs(lev.rows, lev.diag, x, b, 1, NO_SUM, parallel=lev.par)
        self._band(lev, x, b, False)

    def _up(self, lev, x, b, part=None):
        self._band(lev, x, b, True)
        for s in range(self.nu):
            _rbgs(lev.rows, lev.diag, x, b, 1, NO_SUM, parallel=lev.par)
            last = part is not None and s == self.nu - 1
            _rbgs(lev.rows, lev.diag, x, b, 0, part if last else NO_SUM, parallel=lev.par)

    def __call__(self, r: np.ndarray, z: np.ndarray, part: np.ndarray | None = None,
                 first_red_done: bool = False) -> None:
        """z = M⁻¹ r; with ``part``, also part[row] = Σ r·z over each fine row. ``first_red_done``: z holds
        the fine level's first red half-sweep already (see ``takes_first_red``)."""
        levels = self.levels
        n = len(levels)
        xs = [z] + self.x[1:]
        bs = [r] + self.b[1:]
        for lvl in range(n - 1):
            lev = levels[lvl]
            self._down(lev, xs[lvl], bs[lvl], first_red_done and lvl == 0)
            _residual(lev.rows, lev.diag, xs[lvl], bs[lvl], self.r[lvl], parallel=lev.par)
            nxt = levels[lvl + 1]
            _restrict(nxt.rows, nxt.diag, self.r[lvl], bs[lvl + 1], parallel=lev.par)
        bot = levels[-1]
        zero_rows(bot.rows, xs[-1], parallel=False)
        _gs_serial(bot.rows, bot.diag, xs[-1], bs[-1], self.bottom, False)
        _gs_serial(bot.rows, bot.diag, xs[-1], bs[-1], self.bottom, True)
        for lvl in range(n - 2, -1, -1):
            lev = levels[lvl]
            _prolong_add(lev.rows, lev.diag, xs[lvl + 1], xs[lvl], parallel=lev.par)
            self._up(lev, xs[lvl], bs[lvl], part if lvl == 0 else None)
        if n == 1 and part is not None:
            _dot_rows(levels[0].rows, r, z, part, parallel=levels[0].par)


def solve(system: PoissonSystem, b: np.ndarray, *, method: str = "mgpcg", tolerance: float = 1e-6,
          max_iterations: int = 200, smoothing: int = 1, boundary: int = 4, bottom: int = 20,
          x0: np.ndarray | None = None, scratch: work.Scratch | None = None):
    """Solve A x = b (padded vectors) by PCG: ``method`` "mgpcg" (V-cycle), "jacobi" or "cg" (none).

    Stops when ||r||∞ ≤ tolerance·||b||∞ (the same test with or without a first guess). ``x0``: a first
    guess (padded, zero off the water, e.g. ``system.pad``); PCG then starts from r = b - A x0.
    ``scratch``: where the work vectors live (r, z, q, p and the V-cycle's), as zero-kept views that the
    solve zeroes again on its rows before it returns. Kept by the caller from solve to solve, their
    memory is mapped once: new vectors cost a 128³ tank's solve 11-20 k page faults (1.3 µs each here),
    and a kept scratch solves in 0.95 of the time at 128³, 0.91 at 64³. Returns (x padded and new,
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
    _copy_rows(rows, b, r, parallel=par)  # vectors live on the water rows only: no whole-grid copies
    _absmax_rows(rows, r, part, parallel=par)
    bnorm = float(part[:nrows].max())
    if bnorm == 0.0:
        return x, SolveInfo(0, 0.0, True, time.perf_counter() - t0, method, system.unknowns, len(system.levels))
    if x0 is not None:
        _copy_rows(rows, x0, x, parallel=par)
        _residual(rows, diag, x, b, r, parallel=par)
        _absmax_rows(rows, r, part, parallel=par)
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
            _jacobi_dot(rows, diag, r, z, pr, parallel=par)
        else:
            _copy_rows(rows, r, z, parallel=par)
            _dot_rows(rows, r, z, pr, parallel=par)
        return serial_sum(pr)

    rz = apply_m(False)
    p = vector("pressure_p")
    _copy_rows(rows, z, p, parallel=par)
    res = 1.0
    it = 0
    converged = False
    while it < max_iterations:
        _matvec_dot(rows, diag, p, q, pr, parallel=par)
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
        _update_p(rows, beta, z, p, parallel=par)
    info = SolveInfo(it, res, converged, time.perf_counter() - t0, method, system.unknowns, len(system.levels))
    return x, info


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
            scratch: work.Scratch | None = None, divergence: float = 0.0) -> ProjectResult:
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
    control's source, volume.py); 0 leaves b as it is.
    """
    system = assemble(phi, dx, open_top=open_top, up_axis=up_axis, solid=solid, theta_min=theta_min)
    if gravity:
        add_body_force(system, (u, v, w)[up_axis], up_axis, -gravity * dt)
    b = rhs(system, u, v, w, system.zeros(scratch, "pressure_b"))
    if divergence:
        f = system.fine
        _add_to_water_cells(f.rows, f.label, b, float(divergence) * dx * dx, parallel=f.par)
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
