"""Particle level set (Enright, Fedkiw, Ferziger & Mitchell 2002, "A hybrid particle level set method
for improved interface capturing", J. Comput. Phys. 183; semi-Lagrangian variant: Enright, Losasso &
Fedkiw 2005, Computers & Structures 83).

Massless marker particles on both sides of the water surface, within ``band`` cells of it, carry a sign
s_p (+1 on the air side, φ > 0; -1 in the water) and a radius r_p in [r_min, r_max]. They are
advected with the MAC velocity; a particle that has crossed the zero level set by more than its radius
has *escaped*, and its sphere
    φ_p(x) = s_p (r_p - |x - x_p|)                                   (Enright 2002, "error correction")
rebuilds φ on the 8 cell centres around it through
    φ+ = max(φ_p, φ+) over escaped positive particles,  φ- = min(φ_p, φ-) over escaped negative ones,
    φ  = φ+ if |φ+| <= |φ-| else φ-.
A substep is (Enright 2002, "time integration" and "error correction"; the solver does the first two):
advect φ, advect the particles, correct φ, redistance, correct again, adjust the radii, and every few
substeps reseed. The redistance rescales each surface cell by its own slope, or with ``slope_reach`` > 0 by
the mean slope of the surface cells within that many cells (the plain level set's rule,
redistancing.SLOPE_REACH): each cell's own slope thickens a feature a cell or two thick, a water sheet
(Enright's test) as well as an air slot (Zalesak's).

Randomness: every seeding event k draws from ``PCG64(SeedSequence([*key, k]))`` where ``key`` is two
64-bit integers fixed at construction (taken from the given Generator or seed integers). The state is
therefore only arrays and counters: ``to_arrays``/``from_arrays`` round-trips it bit for bit, and a
resumed run reseeds exactly as an uninterrupted one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from .levelset import redistance
from .sampling import _axis_weight, _sample_field_points, blend_corners, trilerp, upper_corner, velocity_at


@dataclass(frozen=True)
class PLSParams:
    """Particle level set settings; lengths in cells (multiples of dx)."""

    band: float = 3.0            # particles live within |φ| < band (Enright 2002: 3 dx)
    per_cell: int = 16           # particles per band cell (Enright 2002: 64 in 3D, 16 in 2D)
    r_min: float = 0.1           # radius bounds (Enright 2002: 0.1 dx and 0.5 dx)
    r_max: float = 0.5
    reseed_every: int = 20       # substeps between reseedings (0: never)
    attract_iterations: int = 15 # attraction to φ_goal at seeding (Enright 2002: up to 15)
    redistance_width: float = 0.0  # narrow band (cells) for the redistance inside correct(); 0: whole grid
    # an escaped particle still on the wrong side by more than this many radii after the correction is
    # deleted (0: kept), air particles (s_p = +1) and water particles (s_p = -1): see ParticleLevelSet.correct
    drop_air: float = 1.5
    drop_water: float = 2.5
    slope_reach: int = 0  # cells: the redistance's mean slope inside correct(); 0: each cell's own

    def __post_init__(self):
        if not (0.0 < self.r_min <= self.r_max < self.band):
            raise ValueError("PLS radii need 0 < r_min <= r_max < band")
        if self.per_cell < 1 or self.reseed_every < 0 or self.attract_iterations < 0:
            raise ValueError("PLS per_cell must be >= 1, reseed_every and attract_iterations >= 0")
        if self.slope_reach < 0:
            raise ValueError("PLS slope_reach must be >= 0")
        if self.drop_air < 0 or self.drop_water < 0:
            raise ValueError("PLS drop_air and drop_water must be >= 0")


# ---------------------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------------------


@kernel
def _clamp3(x, y, z, lo, hi):
    return (
        min(max(x, lo[0]), hi[0]),
        min(max(y, lo[1]), hi[1]),
        min(max(z, lo[2]), hi[2]),
    )


@kernel(parallel=True)
def _advect_particles(x, u, v, w, ox, oy, oz, inv_dx, dt, lo, hi, top_axis):
    """Third-order TVD Runge-Kutta (Shu & Osher 1988) through the MAC velocity, frozen over dt;
    positions stay inside the domain box [lo, hi]. One particle per iteration, in place. Returns how
    many end on the top face hi along ``top_axis`` (0 if it is -1).

    With x in Fortran order (each coordinate contiguous, as ParticleLevelSet keeps it) LLVM
    vectorises the loop with gathers, with the same bits. The top count is a select on the new
    coordinate, so that it does not stop that.
    """
    on_top = 0
    top = hi[top_axis] if top_axis >= 0 else np.inf
    for p in prange(x.shape[0]):
        x0, y0, z0 = x[p, 0], x[p, 1], x[p, 2]
        a, b, c = velocity_at(u, v, w, ox, oy, oz, inv_dx, x0, y0, z0)
        x1, y1, z1 = _clamp3(x0 + dt * a, y0 + dt * b, z0 + dt * c, lo, hi)
        a, b, c = velocity_at(u, v, w, ox, oy, oz, inv_dx, x1, y1, z1)
        x2, y2, z2 = _clamp3(
            0.75 * x0 + 0.25 * (x1 + dt * a),
            0.75 * y0 + 0.25 * (y1 + dt * b),
            0.75 * z0 + 0.25 * (z1 + dt * c),
            lo, hi,
        )  # fmt: skip
        a, b, c = velocity_at(u, v, w, ox, oy, oz, inv_dx, x2, y2, z2)
        x3, y3, z3 = _clamp3(
            x0 / 3.0 + 2.0 / 3.0 * (x2 + dt * a),
            y0 / 3.0 + 2.0 / 3.0 * (y2 + dt * b),
            z0 / 3.0 + 2.0 / 3.0 * (z2 + dt * c),
            lo, hi,
        )  # fmt: skip
        x[p, 0] = x3
        x[p, 1] = y3
        x[p, 2] = z3
        t = x3 if top_axis == 0 else (y3 if top_axis == 1 else z3)
        on_top += 1 if t >= top else 0
    return on_top


@kernel(parallel=True)
def _phi_and_escaped(phi, cx, cy, cz, inv_dx, x, sign, radius, phi_p, escaped):
    """φ at each particle (trilinear, (cx, cy, cz) the world position of cell centre (0, 0, 0)) and
    whether it has escaped: on the wrong side of φ by more than its radius (Enright 2002)."""
    for p in prange(x.shape[0]):
        f = trilerp(phi, (x[p, 0] - cx) * inv_dx, (x[p, 1] - cy) * inv_dx, (x[p, 2] - cz) * inv_dx)
        phi_p[p] = f
        # & rather than a short-circuit `and`, whose branch stops the loop vectorising
        escaped[p] = (sign[p] * f < 0.0) & (abs(f) > radius[p])


@kernel(parallel="auto")
def _deep_escaped(sign, phi_p, radius, drop_air, drop_water, flags):
    """flags[p]: particle p is on the wrong side of φ by more than drop_air (air, s_p = +1) or drop_water
    (water) times its radius; a factor 0 flags none of its sign. Returns how many are flagged."""
    n = 0
    for p in prange(sign.shape[0]):
        f = drop_air if sign[p] > 0 else drop_water
        deep = (f > 0.0) & (-sign[p] * phi_p[p] > f * radius[p])
        flags[p] = deep
        n += 1 if deep else 0
    return n


@kernel(parallel="auto")
def _fit_radii(sign, phi_p, r_min, r_max, radius):
    """r_p = clamp(s_p φ_p, r_min, r_max) where s_p φ_p >= 0 (the particle is on its own side)."""
    for p in prange(sign.shape[0]):
        sp = sign[p] * phi_p[p]
        if sp >= 0.0:
            radius[p] = min(max(sp, r_min), r_max)


@kernel
def _lower_corner(g, n):
    """The lower of the two cell centres around index-space coordinate ``g`` on an axis of n cells."""
    return min(max(int(np.floor(g)), 0), max(n - 2, 0))


@kernel
def _correct_from_escaped(phi, x, radius, sign, escaped, cx, cy, cz, dx, phi_plus, phi_minus, out):
    """Fold the spheres of the escaped particles into φ+ and φ- on their 8 surrounding cell centres,
    then merge the two there into ``out`` (a copy of φ, or φ itself: all of φ's reads come before the
    first write to out). φ+ and φ- are scratch: only those cells are written (first with φ) and read,
    so the two cost nothing elsewhere.

    Serial: max and min are order-independent, so the result is the same in any order; escaped
    particles are few. (cx, cy, cz) is the world position of cell centre (0, 0, 0).
    """
    nx, ny, nz = phi.shape
    inv_dx = 1.0 / dx
    for stage in range(3):
        for e in range(escaped.shape[0]):
            p = escaped[e]
            px, py, pz = x[p, 0], x[p, 1], x[p, 2]
            i0 = _lower_corner((px - cx) * inv_dx, nx)
            j0 = _lower_corner((py - cy) * inv_dx, ny)
            k0 = _lower_corner((pz - cz) * inv_dx, nz)
            s = sign[p]
            r = radius[p]
            for i in range(i0, min(i0 + 2, nx)):
                for j in range(j0, min(j0 + 2, ny)):
                    for k in range(k0, min(k0 + 2, nz)):
                        if stage == 0:
                            phi_plus[i, j, k] = phi_minus[i, j, k] = phi[i, j, k]
                        elif stage == 1:
                            ddx = cx + i * dx - px
                            ddy = cy + j * dx - py
                            ddz = cz + k * dx - pz
                            phi_p = s * (r - np.sqrt(ddx * ddx + ddy * ddy + ddz * ddz))  # the particle's sphere
                            if s > 0:
                                phi_plus[i, j, k] = max(phi_plus[i, j, k], phi_p)
                            else:
                                phi_minus[i, j, k] = min(phi_minus[i, j, k], phi_p)
                        else:
                            # φ = φ+ where |φ+| <= |φ-|, else φ- (the union of the two corrections)
                            a = phi_plus[i, j, k]
                            b = phi_minus[i, j, k]
                            out[i, j, k] = a if abs(a) <= abs(b) else b


@kernel
def _thin(x, ox, oy, oz, dx, nx, ny, nz, alive, per_cell, keep, counts):
    """Keep the first ``per_cell`` alive particles of every cell (in index order): keep[p] says whether
    particle p stays, counts[cell] how many stay there. Serial, one pass: the particles' order decides."""
    for p in range(x.shape[0]):
        keep[p] = False
        if not alive[p]:
            continue
        # its cell: floor((x - origin) / dx), clipped to the grid
        i = min(max(np.int64(np.floor((x[p, 0] - ox) / dx)), 0), nx - 1)
        j = min(max(np.int64(np.floor((x[p, 1] - oy) / dx)), 0), ny - 1)
        k = min(max(np.int64(np.floor((x[p, 2] - oz) / dx)), 0), nz - 1)
        c = (i * ny + j) * nz + k
        if counts[c] < per_cell:
            counts[c] += 1
            keep[p] = True


@kernel
def _slope(phi, axis, i, j, k, h):
    """∂φ/∂x_axis at cell (i, j, k), exactly as np.gradient(φ, h) has it: the central difference inside,
    one-sided at the first and last cells."""
    n = phi.shape[axis]
    m = i if axis == 0 else (j if axis == 1 else k)
    up, dn = min(m + 1, n - 1), max(m - 1, 0)
    if axis == 0:
        d = phi[up, j, k] - phi[dn, j, k]
    elif axis == 1:
        d = phi[i, up, k] - phi[i, dn, k]
    else:
        d = phi[i, j, up] - phi[i, j, dn]
    return d / (2.0 * h) if 0 < m < n - 1 else d / h


@kernel
def _slope_trilerp(phi, axis, h, gx, gy, gz):
    """trilerp(np.gradient(φ, h)[axis], gx, gy, gz), the same bits, without a gradient grid: the 8
    cells' slopes are taken where they are needed."""
    nx, ny, nz = phi.shape
    i, fx = _axis_weight(gx, nx)
    j, fy = _axis_weight(gy, ny)
    k, fz = _axis_weight(gz, nz)
    i1, j1, k1 = upper_corner(i, nx), upper_corner(j, ny), upper_corner(k, nz)
    return blend_corners(
        _slope(phi, axis, i, j, k, h), _slope(phi, axis, i1, j, k, h),
        _slope(phi, axis, i, j1, k, h), _slope(phi, axis, i1, j1, k, h),
        _slope(phi, axis, i, j, k1, h), _slope(phi, axis, i1, j, k1, h),
        _slope(phi, axis, i, j1, k1, h), _slope(phi, axis, i1, j1, k1, h), fx, fy, fz,
    )  # fmt: skip


@kernel(parallel=True)
def _attract(x, sign, goal, phi, h, cx, cy, cz, inv_dx, lo, hi, iterations, tol):
    """Move each new particle along the normal towards its goal level, x += λ (φ_goal - φ(x)) N(x),
    halving λ when the step would leave the domain (Enright 2002, "initialization of particles").
    N is the trilinear interpolant of the cells' central-difference gradient (``_slope_trilerp``)."""
    for p in prange(x.shape[0]):
        px, py, pz = x[p, 0], x[p, 1], x[p, 2]
        target = sign[p] * goal[p]
        for _ in range(iterations):
            a = (px - cx) * inv_dx
            b = (py - cy) * inv_dx
            c = (pz - cz) * inv_dx
            f = trilerp(phi, a, b, c)
            if abs(f - target) <= tol:
                break
            nxv = _slope_trilerp(phi, 0, h, a, b, c)
            nyv = _slope_trilerp(phi, 1, h, a, b, c)
            nzv = _slope_trilerp(phi, 2, h, a, b, c)
            norm = np.sqrt(nxv * nxv + nyv * nyv + nzv * nzv)
            if norm == 0.0:
                break
            step = (target - f) / norm
            lam = 1.0
            for _h in range(8):
                qx = px + lam * step * nxv
                qy = py + lam * step * nyv
                qz = pz + lam * step * nzv
                if lo[0] <= qx <= hi[0] and lo[1] <= qy <= hi[1] and lo[2] <= qz <= hi[2]:
                    break
                lam *= 0.5
            px, py, pz = _clamp3(qx, qy, qz, lo, hi)
        x[p, 0] = px
        x[p, 1] = py
        x[p, 2] = pz


# ---------------------------------------------------------------------------------------------------
# The particle set
# ---------------------------------------------------------------------------------------------------


def _kept_then(a: np.ndarray, keep: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """a[keep] followed by b, in one new array laid out like the particle set keeps it (an (n, 3) one in
    Fortran order): the kept rows are compressed straight into it, a coordinate (a contiguous column) at
    a time, in their order. Without an intermediate a[keep] of the whole rows, and without NumPy's row
    gather over a Fortran array, which is strided and returns C order for the positions setter to copy
    again."""
    m = int(np.count_nonzero(keep))
    tail = 0 if b is None else len(b)
    out = np.empty((m + tail,) + a.shape[1:], a.dtype, order="F")
    if a.ndim == 1:
        out[:m] = a[keep]
    else:
        for e in range(a.shape[1]):
            out[:m, e] = a[:, e][keep]  # a column at a time (np.compress(..., out=) is slower)
    if tail:
        out[m:] = b
    return out


def _key_from(seed) -> np.ndarray:
    if isinstance(seed, np.random.Generator):
        return seed.integers(0, 2**63, size=2, dtype=np.uint64)
    ints = np.atleast_1d(np.asarray(seed, dtype=np.uint64))
    # spread any number of seed integers into two words deterministically
    return np.random.SeedSequence([int(i) for i in ints]).generate_state(2, dtype=np.uint64)


def advect_in_box(x, u, v, w, origin, shape, dx: float, dt: float, outflow_axis: int | None) -> float | None:
    """Move the particle positions ``x`` (n, 3), m, in place through the MAC velocity (m/s) over ``dt``
    (``_advect_particles``), inside the grid's box (``origin``, ``shape`` cells of ``dx``). Returns None,
    or, when some reached the top of the box along ``outflow_axis``, that top's coordinate (m): the
    particles at it leave."""
    lo = np.asarray(origin, dtype=np.float64).copy()
    hi = lo + np.array(shape) * dx
    top = -1 if outflow_axis is None else int(outflow_axis)
    on_top = _advect_particles(
        x, np.ascontiguousarray(u, dtype=np.float64), np.ascontiguousarray(v, dtype=np.float64),
        np.ascontiguousarray(w, dtype=np.float64), lo[0], lo[1], lo[2], 1.0 / dx, float(dt), lo, hi,
        np.int64(top),
    )  # fmt: skip
    return float(hi[top]) if on_top else None


class ParticleLevelSet:
    """Marker particles of the water surface: positions (n, 3) m, radii (n,) m, signs (n,) int8.

    The positions are kept in Fortran order (each coordinate contiguous), whatever is assigned: the
    particle kernels then vectorise (see ``_advect_particles``). Checkpoints hold them in C order.

    Construct with ``ParticleLevelSet(shape, origin, dx, seed, params)`` and seed with ``seed_from(phi)``
    (or ``ParticleLevelSet.seeded``); each substep call ``advect``, ``correct`` and ``reseed``.
    """

    STATE_KEYS = ("positions", "radii", "signs", "key", "events", "substeps", "shape", "origin", "dx", "params")

    def __init__(self, shape, origin, dx: float, seed, params: PLSParams | None = None):
        self.shape = tuple(int(n) for n in shape)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3).copy()
        self.dx = float(dx)
        self.params = params or PLSParams()
        self.key = _key_from(seed)
        self.events = 0      # seeding events so far (the random stream index)
        self.substeps = 0    # substeps since the last reseeding
        self._positions = np.zeros((0, 3), order="F")
        self.radii = np.zeros(0)
        self.signs = np.zeros(0, dtype=np.int8)
        self.last_escaped = 0

    @classmethod
    def seeded(cls, phi, origin, dx, seed, params: PLSParams | None = None) -> "ParticleLevelSet":
        pls = cls(np.shape(phi), origin, dx, seed, params)
        pls.seed_from(phi)
        return pls

    def __len__(self) -> int:
        return len(self.radii)

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) world positions (m), Fortran-ordered."""
        return self._positions

    @positions.setter
    def positions(self, x) -> None:
        self._positions = np.asfortranarray(np.asarray(x, dtype=np.float64))

    # -- geometry helpers --------------------------------------------------------------------------

    @property
    def _lo(self) -> np.ndarray:
        return self.origin.copy()

    @property
    def _hi(self) -> np.ndarray:
        return self.origin + np.array(self.shape) * self.dx

    @property
    def _centre0(self) -> np.ndarray:
        return self.origin + 0.5 * self.dx

    def _check_phi(self, phi) -> np.ndarray:
        phi = np.ascontiguousarray(phi, dtype=np.float64)
        if phi.shape != self.shape:
            raise ValueError(f"phi has shape {phi.shape}, the particle level set {self.shape}")
        return phi

    def phi_at(self, phi: np.ndarray, points: np.ndarray) -> np.ndarray:
        c = self._centre0
        out = np.empty(len(points))
        points = np.asarray(points, dtype=np.float64)
        if not (points.flags.f_contiguous or points.flags.c_contiguous):
            points = np.ascontiguousarray(points)
        _sample_field_points(phi, c[0], c[1], c[2], 1.0 / self.dx, points, out)
        return out

    # -- seeding -----------------------------------------------------------------------------------

    def _new_particles(self, phi: np.ndarray, cells: np.ndarray, counts: np.ndarray):
        """``counts[c]`` new particles in each flat cell index ``cells[c]``, attracted to random goal
        levels in [r_min, band] dx on the side of φ where each is first placed."""
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(k) for k in self.key] + [self.events])))
        self.events += 1
        total = int(counts.sum())
        if total == 0:
            return np.zeros((0, 3), order="F"), np.zeros(0), np.zeros(0, dtype=np.int8)
        h = self.dx
        ijk = np.stack(np.unravel_index(np.repeat(cells, counts), self.shape), axis=1)
        x = np.asfortranarray(self.origin + (ijk + rng.random((total, 3))) * h)
        b_min, b_max = self.params.r_min * h, self.params.band * h
        goal = b_min + (b_max - b_min) * rng.random(total)
        sign = np.where(self.phi_at(phi, x) > 0.0, 1, -1).astype(np.int8)
        c = self._centre0
        _attract(
            x, sign, goal, phi, h, c[0], c[1], c[2], 1.0 / h, self._lo, self._hi,
            int(self.params.attract_iterations), 0.01 * h,
        )  # fmt: skip
        sp = sign * self.phi_at(phi, x)
        keep = (sp >= b_min) & (sp <= b_max)
        x, sign, sp = _kept_then(x, keep), sign[keep], sp[keep]
        radius = np.clip(sp, self.params.r_min * h, self.params.r_max * h)
        return x, radius, sign

    def _band_cells(self, phi: np.ndarray) -> np.ndarray:
        """Flat indices of the cells with |φ| < band (two boolean masks, not a grid of |φ|)."""
        b = self.params.band * self.dx
        flat = phi.reshape(-1)
        return np.flatnonzero((flat < b) & (flat > -b))

    def seed_from(self, phi: np.ndarray) -> None:
        """Replace all particles with ``per_cell`` new ones in every cell within the band."""
        phi = self._check_phi(phi)
        cells = self._band_cells(phi)
        self.positions, self.radii, self.signs = self._new_particles(
            phi, cells, np.full(len(cells), self.params.per_cell, dtype=np.int64)
        )
        self.substeps = 0

    # -- the substep -------------------------------------------------------------------------------

    def advect(self, u, v, w, dt: float, outflow_axis: int | None = None) -> None:
        """Move the particles through the MAC velocity (m/s) over ``dt`` seconds (TVD RK3).

        Positions stay inside the box; with ``outflow_axis`` (the up axis of an open top) the particles
        that reach the top of the box along it leave the set instead of being held on the top face,
        where a water particle would read as escaped and put water back into the top cells.
        """
        if len(self) == 0:
            return
        top = advect_in_box(self.positions, u, v, w, self.origin, self.shape, self.dx, dt, outflow_axis)
        if top is not None:
            keep = self.positions[:, outflow_axis] < top
            self.positions = _kept_then(self.positions, keep)
            self.radii = self.radii[keep]
            self.signs = self.signs[keep]
        self.substeps += 1

    def escaped(self, phi: np.ndarray) -> np.ndarray:
        """Indices of the particles on the wrong side of φ by more than their radius."""
        phi = self._check_phi(phi)
        n = len(self)
        phi_p = np.empty(n)
        flags = np.empty(n, np.bool_)
        c = self._centre0
        _phi_and_escaped(phi, c[0], c[1], c[2], 1.0 / self.dx, self.positions, self.signs, self.radii, phi_p, flags)
        self._phi_p = phi_p  # φ at the particles, for adjust_radii when no correction follows
        return np.flatnonzero(flags)

    def _fold_in(self, phi: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Correct ``phi`` in place by the spheres of the escaped particles ``idx``; returns it."""
        self.last_escaped = len(idx)
        if len(idx):
            c = self._centre0
            _correct_from_escaped(
                phi, self.positions, self.radii, self.signs, idx.astype(np.int64), c[0], c[1], c[2], self.dx,
                np.empty(phi.shape), np.empty(phi.shape), phi,
            )  # fmt: skip
        return phi

    def correct_once(self, phi: np.ndarray) -> np.ndarray:
        """One error correction of φ by the escaped particles' spheres; returns a new φ."""
        phi = self._check_phi(phi)
        return self._fold_in(phi.copy(), self.escaped(phi))

    def adjust_radii(self, phi: np.ndarray, phi_p: np.ndarray | None = None) -> None:
        """r_p = clamp(s_p φ(x_p), r_min, r_max) for the particles that have not escaped (Enright 2002).
        ``phi_p``: φ at the particles, if the caller has it."""
        h = self.dx
        if phi_p is None:
            phi_p = self.phi_at(self._check_phi(phi), self.positions)
        radii = self.radii.copy()  # a new array: a caller may hold the old one
        _fit_radii(self.signs, np.ascontiguousarray(phi_p, np.float64), self.params.r_min * h,
                   self.params.r_max * h, radii)
        self.radii = radii

    def correct(self, phi: np.ndarray, reinitialize: bool = True, overwrite: bool = False, probe=None) -> np.ndarray:
        """Correct φ after its advection: correct, redistance, correct again, adjust the radii.

        With ``reinitialize=False`` only the first correction is done (the caller redistances).
        Returns the new φ; the solver should not redistance it again. ``overwrite=True`` lets the
        corrections and the redistance write into ``phi`` (a float64 C-contiguous φ that the caller no
        longer needs, such as the one advection just returned), which saves copying the grid; the bits
        are the same. ``probe(stage, phi)``, if given, is called after each of the three steps
        ("correct", "redistance", "correct_again") with the φ it left (bench_volume reads it).
        """
        phi = self._check_phi(phi)
        idx = self.escaped(phi)
        phi = self._fold_in(phi if overwrite else phi.copy(), idx)
        if probe is not None:
            probe("correct", phi)
        if not reinitialize:
            if len(idx):
                self._drop_deep(self.phi_at(phi, self.positions))
            return phi
        width = self.params.redistance_width * self.dx or None
        phi = redistance(phi, self.dx, width=width, out=phi,  # in place: phi is ours or the caller's to overwrite
                         slope_reach=int(self.params.slope_reach))
        if probe is not None:
            probe("redistance", phi)
        phi = self._fold_in(phi, self.escaped(phi))
        if probe is not None:
            probe("correct_again", phi)
        # no particle escaped the second time: φ is unchanged, and so is φ at the particles
        phi_p = self._phi_p if self.last_escaped == 0 else self.phi_at(phi, self.positions)
        self.adjust_radii(phi, phi_p)
        self._drop_deep(phi_p)
        return phi

    def _drop_deep(self, phi_p: np.ndarray) -> None:
        """Delete the particles that the correction left escaped by more than ``drop_air`` (air) or
        ``drop_water`` (water) radii (``phi_p``: φ at the particles after it).

        They have put into φ what the grid can hold, and their spheres, too small to move φ at their own
        centre, would be folded in again every substep while redistancing takes some of it back: a
        ratchet. Air particles trapped in water where two surfaces merge carve it away (the dam break's
        volume: tests/water/test_volume.py, bench/bench_volume.py). The deletion of deep-escaped
        particles is PhysBAM's (radius fraction 1.5); water particles in the air stand for spray the grid
        cannot hold, so they go only deeper (2.5 radii, the depth that keeps the dam break's volume
        best)."""
        p = self.params
        if not (p.drop_air or p.drop_water) or len(self) == 0:
            return
        flags = np.empty(len(self), np.bool_)
        if _deep_escaped(self.signs, np.ascontiguousarray(phi_p, np.float64), self.radii, float(p.drop_air),
                         float(p.drop_water), flags):
            keep = ~flags
            self.positions = _kept_then(self.positions, keep)
            self.radii = self.radii[keep]
            self.signs = self.signs[keep]

    def reseed(self, phi: np.ndarray, force: bool = False) -> bool:
        """Every ``reseed_every`` substeps (or when forced): drop particles that have left the band,
        thin over-full cells and fill under-full band cells. Returns whether it reseeded."""
        every = self.params.reseed_every
        if not force and (every == 0 or self.substeps < every):
            return False
        phi = self._check_phi(phi)
        h = self.dx
        band = self.params.band * h
        phi_p = self.phi_at(phi, self.positions)
        # particles beyond the band on either side help no more (escaped ones within it are kept)
        alive = np.abs(phi_p) <= band + self.params.r_max * h
        # thin over-full cells: the first per_cell alive particles of each cell stay
        keep = np.empty(len(self), np.bool_)
        counts = np.zeros(int(np.prod(self.shape)), np.int32)  # at most per_cell each
        o = self.origin
        _thin(self.positions, o[0], o[1], o[2], h, *self.shape, alive, int(self.params.per_cell), keep, counts)
        del phi_p, alive
        band_cells = self._band_cells(phi)
        missing = np.maximum(self.params.per_cell - counts[band_cells], 0)
        del counts
        sel = missing > 0
        x, r, s = self._new_particles(phi, band_cells[sel], missing[sel])
        # the kept particles, then the new ones: each array built once, beside the old one only
        self.positions = _kept_then(self.positions, keep, x)
        self.radii = _kept_then(self.radii, keep, r)
        self.signs = _kept_then(self.signs, keep, s)
        self.substeps = 0
        return True

    # -- checkpoints -------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The whole state as arrays (copies), for checkpoints."""
        p = self.params
        return {
            "positions": np.array(self.positions, order="C"),
            "radii": self.radii.copy(),
            "signs": self.signs.copy(),
            "key": self.key.copy(),
            "events": np.array(self.events, dtype=np.int64),
            "substeps": np.array(self.substeps, dtype=np.int64),
            "shape": np.array(self.shape, dtype=np.int64),
            "origin": self.origin.copy(),
            "dx": np.array(self.dx),
            "params": np.array([float(getattr(p, f)) for f in asdict(p)]),
        }

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> "ParticleLevelSet":
        missing = set(cls.STATE_KEYS) - set(d)
        if missing:
            raise ValueError(f"particle level set state missing {sorted(missing)}")
        fields = list(asdict(PLSParams()))
        values = np.asarray(d["params"], dtype=np.float64)
        if len(values) == len(fields) - 1:  # written before slope_reach: each cell's own slope
            values = np.append(values, 0.0)
        if len(values) != len(fields):
            raise ValueError(f"particle level set params have {len(values)} entries, expected {len(fields)}")
        kw = {f: (int(v) if isinstance(getattr(PLSParams(), f), int) else float(v)) for f, v in zip(fields, values)}
        pls = cls(tuple(np.asarray(d["shape"])), np.asarray(d["origin"]), float(d["dx"]), 0, PLSParams(**kw))
        pls.key = np.asarray(d["key"], dtype=np.uint64).copy()
        pls.events = int(d["events"])
        pls.substeps = int(d["substeps"])
        pls.positions = np.array(d["positions"], dtype=np.float64, order="F")
        pls.radii = np.ascontiguousarray(d["radii"], dtype=np.float64).copy()
        pls.signs = np.ascontiguousarray(d["signs"], dtype=np.int8).copy()
        n = len(pls.radii)
        if pls.positions.shape != (n, 3) or pls.signs.shape != (n,):
            raise ValueError("particle level set arrays disagree in length")
        return pls
