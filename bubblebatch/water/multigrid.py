"""The multigrid V-cycle that preconditions the pressure solve: red-black Gauss-Seidel smoothing,
the boundary band's extra sweeps, restriction and prolongation.

The solver (McAdams, Sifakis & Teran 2010, "A parallel multigrid Poisson solver for fluids simulation
on large grids"): conjugate gradients preconditioned by one V-cycle. Coarse levels halve each axis;
a coarse cell is Dirichlet (air) if any child is, else interior (water) if any child is, else
Neumann (solid). Coarse operators are rediscretised (the 7-point stencil with air at distance 1).
Transfers are trilinear prolongation P and restriction R = Pᵀ/8 (the (1,3,3,1)/8 stencil per axis);
the coarse right-hand side is 4 R r, the ratio of the h² scalings of (2). Smoothing is red-black
Gauss-Seidel, `smoothing` sweeps red-then-black going down and black-then-red coming up, with
`boundary` extra sweeps on the water cells next to air or a wall (the boundary smoothing of McAdams
et al., which keeps the iteration count nearly flat as the grid grows), also mirrored; the bottom
solve is a mirrored sequence of sweeps. The V-cycle is thus a symmetric linear operator and a valid
PCG preconditioner. Iteration counts and timings: bench/bench_pressure.py.

Equation numbers are those of ``poisson``.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from . import scratch as work
from .cg_vectors import dot_rows
from .grid import zero_rows
from .poisson import PoissonSystem, nbsum, residual

NO_SUM = np.zeros(0)  # a ``part`` argument that asks for no per-row sums


# ---------------------------------------------------------------------------------------------------
# Smoother
# ---------------------------------------------------------------------------------------------------


@kernel(inline=True)
def _gs_row(diag, x, b, i, j, k0, k1, color):
    """Gauss-Seidel on the cells of colour ``color`` ((i+j+k)%2) in the run k0..k1-1 of row (i, j)."""
    for k in range(k0 + ((i + j + k0 + color) & 1), k1, 2):
        d = diag[i, j, k]
        if d > 0.0:
            x[i, j, k] = (b[i, j, k] + nbsum(x, i, j, k)) / d


@kernel(parallel="auto")
def _rbgs(rows, diag, x, b, color, part):
    # one colour of red-black Gauss-Seidel: x_c = (b_c + Σ nb x) / diag on cells with (i+j+k)%2 == color;
    # a colour reads only the other colour, so the sweep is race-free and order-independent. With a
    # ``part`` (not NO_SUM), also part[row] = Σ b·x: after the last red half-sweep of a V-cycle, the rᵀz
    # of PCG (black cells are final already, red ones once updated)
    dot = part.shape[0] > 0
    for t in prange(rows.shape[0]):
        i, j, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        _gs_row(diag, x, b, i, j, k0, k1, color)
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
def first_red_row(dr, br, xr, parity):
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
        first_red_row(diag[i, j, k0:k1], b[i, j, k0:k1], x[i, j, k0:k1], (i + j + k0) & 1)


@kernel
def _gs_serial(rows, diag, x, b, sweeps, reverse):
    # bottom solve: `sweeps` red-black pairs, red first (reverse=False) or black first (reverse=True)
    for s in range(sweeps):
        for h in range(2):
            color = (1 - h) if reverse else h
            for t in range(rows.shape[0]):
                _gs_row(diag, x, b, rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3], color)


# ---------------------------------------------------------------------------------------------------
# Transfers
# ---------------------------------------------------------------------------------------------------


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
    # their order (c, then b, then a, each from 0), so the bits are those of a cell-by-cell sum.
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
    # the buffer is then added on the water cells by a select. The same sums in the same order, so the
    # bits are those of a cell-by-cell sum.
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
# The V-cycle
# ---------------------------------------------------------------------------------------------------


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
        """Whether a caller may do the fine level's first red half-sweep (``pcg._update_xr`` with first_red)."""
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
            residual(lev.rows, lev.diag, xs[lvl], bs[lvl], self.r[lvl], parallel=lev.par)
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
            dot_rows(levels[0].rows, r, z, part, parallel=levels[0].par)
