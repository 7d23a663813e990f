"""FLIP water: marker particles carry the water and its velocity (``water.surface = "flip"``).

The method of Zhu & Bridson 2005 ("Animating sand as a fluid", sections 3-4; FLIP from Brackbill &
Ruppel 1986), as Houdini's and Mantaflow's liquids use it. Each substep (solver.WaterSolver.step):

    1. advect     the particles through the grid velocity extended into the air (TVD RK3, pls.py);
    2. surface    φ from the particles: Zhu & Bridson's blended spheres,
                  φ(x) = |x - x̄(x)| - r,  x̄ = Σ k_p x_p / Σ k_p,  k_p = max(0, 1 - |x - x_p|²/R²)³,
                  then redistanced; a cell no particle reaches is air;
    3. to grid    u* on every face: the particles' velocities averaged with trilinear (hat) weights;
    4. project    gravity and the pressure projection take u* to u^{n+1} (pressure.py);
    5. to particles  v_p ← α (v_p + (u^{n+1} - u*)(x_p)) + (1 - α) u^{n+1}(x_p): FLIP's increment
                  blended with PIC's value by the ratio α (``flip_ratio``).

The water is the particles: no φ or velocity is advected on the grid, so nothing is lost to the grid's
numerical diffusion of a thin sheet; what φ measures changes only as the particles' spacing does.
FLIP particles drift apart in some places and crowd in others (the grid velocity is divergence-free
cell by cell, not along the particles' paths), which would change the volume the surface encloses; so
the projection also asks ∇·u = k (ρ/ρ0 - 1) of every cell a cell inside the water (ρ the particles a
cell, ρ0 that of water at rest; ``density_source``), which takes expanded water back together and
spreads crowded water (a particle density correction in the spirit of Kugelstadt et al. 2019, "Implicit
density projection for volume conserving liquids", here as a source of the one projection). No
particle is added or deleted but those that leave through an open top, so the water's volume is
N dx³ / PER_CELL throughout, and what leaves is booked particle by particle.

Every kernel computes each output (a face, a cell, a particle) in one loop iteration, in a fixed order
(particles binned by cell with a stable counting sort), so the bits do not depend on the thread count.
"""

from __future__ import annotations

import numpy as np
from numba import prange
from scipy.ndimage import uniform_filter

from bubblebatch.jit import kernel

from .pls import _key_from, advect_in_box
from .redistancing import redistance
from .sampling import sample_cell, velocity_at

PER_CELL = 8           # particles per water cell at seeding, one in each octant (stratified)
KERNEL_RADIUS = 1.0    # R, in cells: twice the particle spacing (Zhu & Bridson 2005)
SURFACE_RADIUS = 0.4   # r, in cells: the blended spheres' radius; a seeded box then measures its own volume (±1 %)
FLIP_RATIO = 0.95      # α: FLIP's share of the particle velocity update (1: pure FLIP, 0: PIC)
DENSITY_GAIN = 20.0    # 1/s: rate of the particle density correction (FlipParticles.density_source)


# ---------------------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------------------


@kernel
def _bin(x, ox, oy, oz, inv_dx, nx, ny, nz, starts, order):
    """Counting sort of the particles by cell (flat index (i ny + j) nz + k); stable, serial.
    ``starts`` (nx ny nz + 1,) receives each cell's first slot in ``order`` (n,)."""
    n = x.shape[0]
    cell = np.empty(n, np.int64)
    starts[:] = 0
    for p in range(n):
        i = min(max(int((x[p, 0] - ox) * inv_dx), 0), nx - 1)
        j = min(max(int((x[p, 1] - oy) * inv_dx), 0), ny - 1)
        k = min(max(int((x[p, 2] - oz) * inv_dx), 0), nz - 1)
        c = (i * ny + j) * nz + k
        cell[p] = c
        starts[c + 1] += 1
    for c in range(starts.shape[0] - 1):
        starts[c + 1] += starts[c]
    fill = starts[:-1].copy()
    for p in range(n):
        c = cell[p]
        order[fill[c]] = p
        fill[c] += 1


@kernel
def _hat_span(g, n):
    """The cells (first, last) of n whose span meets (g - 1, g + 1), g in cells from the origin."""
    return max(int(np.floor(g - 1.0)), 0), min(int(np.floor(g + 1.0)), n - 1)


@kernel
def _hat(x, p, ox, oy, oz, inv_dx, gx, gy, gz):
    """The trilinear hat weight of particle p at the grid point (gx, gy, gz) (in cells from the origin);
    0 where the particle is a cell or more away along an axis."""
    wx = 1.0 - abs((x[p, 0] - ox) * inv_dx - gx)
    wy = 1.0 - abs((x[p, 1] - oy) * inv_dx - gy)
    wz = 1.0 - abs((x[p, 2] - oz) * inv_dx - gz)
    if wx > 0.0 and wy > 0.0 and wz > 0.0:
        return wx * wy * wz
    return 0.0


@kernel(parallel=True)
def _to_faces(axis, x, vel, starts, order, nx, ny, nz, ox, oy, oz, inv_dx, q):
    """Faces normal to ``axis`` (q: (nx+1, ny, nz) for axis 0, ...): Σ w_p v_p,axis / Σ w_p over the
    particles within a cell of the face along each axis, w_p the trilinear hat weight (``_hat``); 0 where
    no particle reaches."""
    for i in prange(q.shape[0]):
        for j in range(q.shape[1]):
            for k in range(q.shape[2]):
                fx = i + (0.0 if axis == 0 else 0.5)
                fy = j + (0.0 if axis == 1 else 0.5)
                fz = k + (0.0 if axis == 2 else 0.5)
                i0, i1 = _hat_span(fx, nx)
                j0, j1 = _hat_span(fy, ny)
                k0, k1 = _hat_span(fz, nz)
                s = 0.0
                ws = 0.0
                for ci in range(i0, i1 + 1):
                    for cj in range(j0, j1 + 1):
                        c = (ci * ny + cj) * nz
                        for t in range(starts[c + k0], starts[c + k1 + 1]):
                            p = order[t]
                            wt = _hat(x, p, ox, oy, oz, inv_dx, fx, fy, fz)
                            if wt > 0.0:
                                s += wt * vel[p, axis]
                                ws += wt
                q[i, j, k] = s / ws if ws > 0.0 else 0.0


@kernel
def _nearest(x, starts, order, nx, ny, nz, cx, cy, cz, i, j, k, reach):
    """Distance (m) from (cx, cy, cz) in cell (i, j, k) to the nearest particle in the cells within
    ``reach`` of it; inf if there is none."""
    d2 = np.inf
    k0, k1 = max(k - reach, 0), min(k + reach, nz - 1)
    for ci in range(max(i - reach, 0), min(i + reach, nx - 1) + 1):
        for cj in range(max(j - reach, 0), min(j + reach, ny - 1) + 1):
            c = (ci * ny + cj) * nz
            for t in range(starts[c + k0], starts[c + k1 + 1]):
                p = order[t]
                ex = x[p, 0] - cx
                ey = x[p, 1] - cy
                ez = x[p, 2] - cz
                d2 = min(d2, ex * ex + ey * ey + ez * ez)
    return np.sqrt(d2)


@kernel(parallel=True)
def _blended_spheres(x, starts, order, nx, ny, nz, ox, oy, oz, dx, radius_cells, r, far, phi, density):
    """Zhu & Bridson's φ at the cell centres: |c - x̄| - r with x̄ the average of the particles within
    R = ``radius_cells`` dx weighted by max(0, 1 - d²/R²)³. Where none is within R, the union of the
    particles' spheres, d_min - r (equal to the blend at d = R, where one particle is left), with d_min
    looked for a cell further out; ``far`` beyond that. So the cells on either side of the surface hold
    values with a distance's slope, which redistancing keeps (see FlipParticles.surface). ``density``:
    Σ_p of the trilinear hat weight of each particle at the cell centre (particles per cell, a
    partition of unity: PER_CELL in water at rest)."""
    reach = max(int(np.ceil(radius_cells)), 1)
    big_r2 = (radius_cells * dx) ** 2
    inv_dx = 1.0 / dx
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                cx = ox + (i + 0.5) * dx
                cy = oy + (j + 0.5) * dx
                cz = oz + (k + 0.5) * dx
                ws = 0.0
                sx = 0.0
                sy = 0.0
                sz = 0.0
                hat = 0.0
                k0, k1 = max(k - reach, 0), min(k + reach, nz - 1)
                for ci in range(max(i - reach, 0), min(i + reach, nx - 1) + 1):
                    for cj in range(max(j - reach, 0), min(j + reach, ny - 1) + 1):
                        c = (ci * ny + cj) * nz
                        for t in range(starts[c + k0], starts[c + k1 + 1]):
                            p = order[t]
                            ex = x[p, 0] - cx
                            ey = x[p, 1] - cy
                            ez = x[p, 2] - cz
                            hx = 1.0 - abs(ex) * inv_dx
                            hy = 1.0 - abs(ey) * inv_dx
                            hz = 1.0 - abs(ez) * inv_dx
                            if hx > 0.0 and hy > 0.0 and hz > 0.0:
                                hat += hx * hy * hz
                            s = 1.0 - (ex * ex + ey * ey + ez * ez) / big_r2
                            if s > 0.0:
                                wt = s * s * s
                                ws += wt
                                sx += wt * x[p, 0]
                                sy += wt * x[p, 1]
                                sz += wt * x[p, 2]
                if ws > 0.0:
                    ex = cx - sx / ws
                    ey = cy - sy / ws
                    ez = cz - sz / ws
                    phi[i, j, k] = np.sqrt(ex * ex + ey * ey + ez * ez) - r
                else:
                    phi[i, j, k] = min(_nearest(x, starts, order, nx, ny, nz, cx, cy, cz, i, j, k, reach + 1) - r,
                                       far)
                density[i, j, k] = hat


@kernel(parallel=True)
def _from_grid(x, vel, u, v, w, du, dv, dw, ox, oy, oz, inv_dx, alpha):
    """v_p ← α (v_p + Δu(x_p)) + (1 - α) u(x_p), trilinear from the MAC faces (Zhu & Bridson 2005, 4)."""
    for p in prange(x.shape[0]):
        a, b, c = velocity_at(u, v, w, ox, oy, oz, inv_dx, x[p, 0], x[p, 1], x[p, 2])
        da, db, dc = velocity_at(du, dv, dw, ox, oy, oz, inv_dx, x[p, 0], x[p, 1], x[p, 2])
        vel[p, 0] = alpha * (vel[p, 0] + da) + (1.0 - alpha) * a
        vel[p, 1] = alpha * (vel[p, 1] + db) + (1.0 - alpha) * b
        vel[p, 2] = alpha * (vel[p, 2] + dc) + (1.0 - alpha) * c


@kernel
def _spread_impulses(points, dv, x, vel, starts, order, nx, ny, nz, ox, oy, oz, inv_dx):
    """Give each point's velocity change dv (m/s times the particle count it is shared by) to the
    particles within a cell of it along each axis, in proportion to their trilinear hat weight:
    v_p += dv w_p / Σ w, so the particles' momentum grows by exactly the impulse. Serial, in point
    order. Returns how many points found no particle."""
    missed = 0
    for q in range(points.shape[0]):
        gx = (points[q, 0] - ox) * inv_dx
        gy = (points[q, 1] - oy) * inv_dx
        gz = (points[q, 2] - oz) * inv_dx
        i0, i1 = _hat_span(gx, nx)
        j0, j1 = _hat_span(gy, ny)
        k0, k1 = _hat_span(gz, nz)
        total = 0.0
        for sweep in range(2):  # the weights' sum, then the shares
            for ci in range(i0, i1 + 1):
                for cj in range(j0, j1 + 1):
                    c = (ci * ny + cj) * nz
                    for t in range(starts[c + k0], starts[c + k1 + 1]):
                        p = order[t]
                        wt = _hat(x, p, ox, oy, oz, inv_dx, gx, gy, gz)
                        if wt > 0.0:
                            if sweep == 0:
                                total += wt
                            else:
                                share = wt / total
                                vel[p, 0] += dv[q, 0] * share
                                vel[p, 1] += dv[q, 1] * share
                                vel[p, 2] += dv[q, 2] * share
            if sweep == 0 and total == 0.0:
                missed += 1
                break
    return missed


@kernel(parallel=True)
def _add_from_grid(x, vel, du, dv, dw, ox, oy, oz, inv_dx):
    """v_p ← v_p + u(x_p), trilinear from the MAC faces."""
    for p in prange(x.shape[0]):
        da, db, dc = velocity_at(du, dv, dw, ox, oy, oz, inv_dx, x[p, 0], x[p, 1], x[p, 2])
        vel[p, 0] += da
        vel[p, 1] += db
        vel[p, 2] += dc


# ---------------------------------------------------------------------------------------------------
# The particles
# ---------------------------------------------------------------------------------------------------


class FlipParticles:
    """The water as particles: positions (n, 3) m and velocities (n, 3) m/s, with a counter-based
    random stream (``key``, ``events``) for seeding, so a checkpoint continues bit for bit."""

    STATE_KEYS = ("positions", "velocities", "key", "events")

    def __init__(self, shape, origin, dx: float, seed, flip_ratio: float = FLIP_RATIO):
        self.shape = tuple(int(n) for n in shape)
        self.origin = np.asarray(origin, np.float64).reshape(3).copy()
        self.dx = float(dx)
        self.flip_ratio = float(flip_ratio)
        self.key = _key_from(seed)
        self.events = 0
        self.positions = np.zeros((0, 3))
        self.velocities = np.zeros((0, 3))
        self._starts = np.zeros(int(np.prod(self.shape)) + 1, np.int64)
        self.density = np.zeros(self.shape)  # particles per cell (trilinear), from the last ``surface``
        self._rest = None
        self._order = np.zeros(0, np.int64)
        self._binned = False  # _starts and _order hold the binning of today's positions

    def __len__(self) -> int:
        return len(self.positions)

    def _rng(self) -> np.random.Generator:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(k) for k in self.key] + [self.events])))
        self.events += 1
        return rng

    def _place(self, cells: np.ndarray, u, v, w):
        """PER_CELL new particles in each flat cell of ``cells``, one at a random place in each octant;
        their velocity the grid's there (zero without a grid)."""
        total = len(cells) * PER_CELL
        if total == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        rng = self._rng()
        ijk = np.stack(np.unravel_index(np.repeat(cells, PER_CELL), self.shape), axis=1).astype(np.float64)
        octant = np.tile(np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], np.float64),
                         (len(cells), 1))
        x = np.ascontiguousarray(self.origin + (ijk + 0.5 * (octant + rng.random((total, 3)))) * self.dx)
        vel = np.zeros((total, 3))
        if u is not None:
            _add_from_grid(x, vel, u, v, w, self.origin[0], self.origin[1], self.origin[2], 1.0 / self.dx)
        return x, vel

    def seed_from(self, phi: np.ndarray, u=None, v=None, w=None) -> None:
        """PER_CELL particles (one per octant) in every cell that φ < 0 reaches, kept where φ (trilinear)
        is negative, at the grid's velocity."""
        phi = np.ascontiguousarray(phi, np.float64)
        cells = np.flatnonzero(phi.reshape(-1) < 0.5 * np.sqrt(3.0) * self.dx)
        x, vel = self._place(cells, u, v, w)
        inside = sample_cell(phi, self.origin, self.dx, x) < 0.0
        self.positions, self.velocities = x[inside], vel[inside]
        self._binned = False

    def _bin(self) -> None:
        if len(self._order) != len(self):
            self._order = np.zeros(len(self), np.int64)
        nx, ny, nz = self.shape
        _bin(self.positions, self.origin[0], self.origin[1], self.origin[2], 1.0 / self.dx, nx, ny, nz,
             self._starts, self._order)
        self._binned = True

    # -- the substep ---------------------------------------------------------------------------------

    def advect(self, u, v, w, dt: float, outflow_axis: int | None = None, solid: np.ndarray | None = None) -> float:
        """Move the particles through the MAC velocity over dt (TVD RK3, held in the box); with
        ``outflow_axis``, those that reach the top of the box along it leave; a particle that would end
        in a ``solid`` cell (a collider's) stays where it was. Returns the water that left (m³: dx³ /
        PER_CELL a particle)."""
        if len(self) == 0:
            return 0.0
        before = self.positions.copy() if solid is not None else None
        top = advect_in_box(self.positions, u, v, w, self.origin, self.shape, self.dx, dt, outflow_axis)
        self._binned = False
        if before is not None:
            ijk = np.clip(((self.positions - self.origin) / self.dx).astype(np.int64), 0, np.array(self.shape) - 1)
            stuck = solid[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
            self.positions[stuck] = before[stuck]
        gone = 0
        if top is not None:
            keep = self.positions[:, outflow_axis] < top
            gone = len(self) - int(keep.sum())
            self.positions, self.velocities = self.positions[keep], self.velocities[keep]
        return gone * self.dx**3 / PER_CELL

    def surface(self, out: np.ndarray, band: float) -> np.ndarray:
        """φ (m, negative in water) into ``out``: the blended spheres, redistanced within ``band`` m
        (the whole grid for 0)."""
        self._bin()
        nx, ny, nz = self.shape
        h = self.dx
        far = max(band, 3.0 * h)
        _blended_spheres(self.positions, self._starts, self._order, nx, ny, nz, self.origin[0], self.origin[1],
                         self.origin[2], h, KERNEL_RADIUS, SURFACE_RADIUS * h, far, out, self.density)
        return redistance(out, h, width=band or None, keep_tol=np.inf, out=out)

    def rest_density(self) -> np.ndarray:
        """ρ0: the particles per cell (trilinear) of water at rest, PER_CELL, less the hat's part beyond the
        box in the cells against its faces (1/8 of it a face: no particle lies past a wall)."""
        f = [np.ones(n) for n in self.shape]
        for a in f:
            if len(a) > 1:
                a[[0, -1]] = 0.875
        return PER_CELL * f[0][:, None, None] * f[1][None, :, None] * f[2][None, None, :]

    def density_source(self, phi: np.ndarray, gain: float) -> np.ndarray:
        """∇·u (1/s) asked of each water cell at least a cell deep (φ < -dx) to take the particles back to
        their rest density: gain (ρ/ρ0 - 1), ρ the particles per cell from the last ``surface`` call, the
        relative error averaged over the cells of that depth among the 3³ around (eight particles a cell
        scatter ρ/ρ0 by 8 % at seeding, 20 % once mixed; the average of 27, by 1.5 % and 7 %; the partly
        filled cells at the surface are left out of it, or the water under them would read as spread out
        and contract) and clipped to ±0.5. Expanded water
        contracts, crowded water spreads."""
        if self._rest is None:
            self._rest = self.rest_density()
        deep = (np.asarray(phi) < -self.dx).astype(np.float64)
        near = uniform_filter(deep, 3, mode="nearest")
        rel = uniform_filter((self.density / self._rest - 1.0) * deep, 3, mode="nearest") / np.maximum(near, 1e-12)
        return np.where(deep > 0.0, gain * np.clip(rel, -0.5, 0.5), 0.0)

    def to_grid(self, u, v, w) -> None:
        """u*, v*, w* (m/s) on the faces from the particles binned by the last ``surface`` call."""
        nx, ny, nz = self.shape
        o = self.origin
        for axis, q in enumerate((u, v, w)):
            _to_faces(axis, self.positions, self.velocities, self._starts, self._order, nx, ny, nz, o[0], o[1], o[2],
                      1.0 / self.dx, q)

    def from_grid(self, u, v, w, du, dv, dw) -> None:
        """FLIP/PIC update from the projected velocity u and its change du over the projection."""
        o = self.origin
        _from_grid(self.positions, self.velocities, u, v, w, du, dv, dw, o[0], o[1], o[2], 1.0 / self.dx,
                   self.flip_ratio)

    def add_impulses(self, points: np.ndarray, impulses: np.ndarray, density: float) -> int:
        """Share momentum impulses (n, 3) N s at world points (n, 3) among the particles around each
        (``_spread_impulses``: the particles' momentum, at dx³ density / PER_CELL kg a particle, grows by
        exactly the impulse). Returns how many points had no water particle within a cell."""
        if len(points) == 0 or len(self) == 0:
            return len(points)
        if not self._binned:
            self._bin()
        m = density * self.dx**3 / PER_CELL
        nx, ny, nz = self.shape
        o = self.origin
        return int(_spread_impulses(np.ascontiguousarray(points, np.float64),
                                    np.ascontiguousarray(impulses, np.float64) / m, self.positions, self.velocities,
                                    self._starts, self._order, nx, ny, nz, o[0], o[1], o[2], 1.0 / self.dx))

    # -- checkpoints ---------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"positions": self.positions.copy(), "velocities": self.velocities.copy(), "key": self.key.copy(),
                "events": np.array(self.events, np.int64)}

    @classmethod
    def from_arrays(cls, d: dict, shape, origin, dx: float, flip_ratio: float) -> "FlipParticles":
        missing = [k for k in cls.STATE_KEYS if k not in d]
        if missing:
            raise ValueError(f"FLIP state lacks {missing}")
        f = cls(shape, origin, dx, 0, flip_ratio)
        f.positions = np.ascontiguousarray(d["positions"], np.float64).reshape(-1, 3).copy()
        f.velocities = np.ascontiguousarray(d["velocities"], np.float64).reshape(-1, 3).copy()
        f.key = np.asarray(d["key"], np.uint64).copy()
        f.events = int(d["events"])
        return f
