"""The water substep: an Eulerian free-surface Navier-Stokes solver on the MAC grid (inviscid).

One substep of ``WaterSolver.step(dt)`` reads like the method (Enright, Marschner & Fedkiw 2002,
"Animation and rendering of complex water surfaces"; Bridson 2015):

    1. extrapolate     the (divergence-free) water velocity into the air, a few faces out, and
                       project it divergence-free in the air next to the water (extrapolate.py)
    2. advect          u and φ through that velocity, SL or BFECC (advect.py); above an open top
                       φ reads air
    3. surface         the particle level set: advect the particles (those leaving by an open top
                       are dropped), correct φ, reseed (pls.py); or
                       plain level set; φ is redistanced every ``redistance_interval`` substeps,
                       each surface cell rescaled by the mean slope around it (redistancing.py)
    4. body force      u ← u - g dt ê_up on the faces of the new water cells
    5. project         ∇·u = c in the water, p = 0 on the surface (ghost fluid), u·n = 0 on the walls
                       (pressure.py); c is the volume control's source (volume.py: a PI controller
                       on the water volume against V0 less what left through an open top; 0 with
                       ``volume_gain = 0``); the solve starts from the last substep's pressure, which
                       is mostly hydrostatic and changes little, so it needs fewer iterations for
                       the same stopping test

With ``surface = "flip"`` the particles carry the water and its velocity instead (flip.py, Zhu &
Bridson 2005): 1. extrapolate, 2.-3. advect the particles and build φ from them, u* from their
velocities, 4.-5. as above, then the particles take the projection's change of velocity.

Gravity comes after advection, beside the projection (the operator splitting of Stam 1999 and Bridson 2015):
added before advection, its unprojected increment would carry φ down by g dt² every substep, and a
tank at rest would lose water.

Everything is limited to the active tiles (grid.py): tiles holding water or next to one that does.
Faces of tiles that leave the active set are reset to zero, so the air velocity stays clean.

The run loop owns substepping: ``max_dt()`` is the CFL limit cfl·dx / (max|u| + sqrt(5 g dx)).
``to_arrays()`` holds every piece of state (velocity, φ, the particles with their random-stream
counters, the step counter, the active set and the volume control's account), so ``from_arrays``
continues bit for bit.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

from . import advect, flip, forcing, levelset, pls, pressure, redistancing, sampling
from .volume import VolumeControl, top_outflow
from .scratch import Recycled, Scratch
from .extrapolate import DIV_FREE_BAND, extrapolate_velocity, layers_for
from .grid import (
    MACGrid, active_tiles, cell_velocity, cfl_dt, fill_tiles, grid_shape, max_water_speed,
    tile_list, tile_shape,
)  # fmt: skip

SURFACES = ("pls", "levelset", "flip")
VOLUME_GAIN = 60.0  # 1/s: the volume control's default gain k (volume.VolumeControl)
MAX_GUESS_RATIO = 2.0  # the pressure guess looks at most two of the last substep's lengths ahead


@dataclass(frozen=True)
class WaterSettings:
    """What the water solver needs from a shot. Lengths in m, times in s."""

    domain_min: tuple[float, float, float] = (0.0, 0.0, 0.0)
    domain_max: tuple[float, float, float] = (0.2, 0.3, 0.2)
    dx: float = 0.005                    # cell edge (m)
    up_axis: int = 1                     # 1: y up, 2: z up (0 allowed); gravity along minus this axis
    open_top: bool = True                # the top of the box is open to the air (p = 0 above it)
    gravity: float = 9.81                # m/s²
    density: float = 998.2               # kg/m³; only scales the reported pressure (Pa)
    cfl: float = 1.0                     # a face moves at most this many cells a substep (≤ 4)
    pressure_tolerance: float = 1e-6     # ||r||∞ ≤ tol·||b||∞ stops the solve
    pressure_max_iterations: int = 200
    pressure_method: str = "mgpcg"       # "mgpcg", "jacobi" or "cg"
    pressure_warm_start: bool = True     # start each solve from the last substep's pressure
    theta_min: float = 0.01              # ghost-fluid clamp θ ≥ theta_min (Gibou 2002)
    advection: str = "bfecc"             # "sl" or "bfecc"
    surface: str = "pls"                 # "pls" (particle level set), "levelset" or "flip" (flip.py)
    flip_ratio: float = flip.FLIP_RATIO  # FLIP's share of the particle velocity update (surface "flip")
    flip_density_gain: float = flip.DENSITY_GAIN  # 1/s: FLIP's particle density correction (0: off)
    reseed_interval: int = 20            # PLS reseeding every this many substeps (0: never)
    pls_per_cell: int = 16               # PLS particles per band cell
    redistance_interval: int = 1         # redistance φ every this many substeps (0: never)
    redistance_band: float = 6.0         # cells of |φ| kept exact by redistancing (0: the whole grid)
    seed: int = 0                        # PLS random stream
    volume_gain: float = VOLUME_GAIN     # volume control's gain (1/s; 0: off), see VolumeControl

    def __post_init__(self):
        for name in ("domain_min", "domain_max"):
            object.__setattr__(self, name, tuple(float(c) for c in getattr(self, name)))
        if len(self.domain_min) != 3 or len(self.domain_max) != 3:
            raise ValueError("domain corners need three coordinates")
        if self.up_axis not in (0, 1, 2):
            raise ValueError(f"up_axis must be 0, 1 or 2, got {self.up_axis}")
        if not 0.0 < self.cfl <= 4.0:
            raise ValueError(f"cfl must be in (0, 4] (the tiles' margin), got {self.cfl}")
        if self.pressure_method not in pressure.METHODS:
            raise ValueError(f"pressure_method must be one of {pressure.METHODS}")
        if self.advection not in advect.SCHEMES:
            raise ValueError(f"advection must be one of {advect.SCHEMES}")
        if self.surface not in SURFACES:
            raise ValueError(f"surface must be one of {SURFACES}")
        if not (0.0 < self.theta_min <= 1.0) or not self.dx > 0 or self.density <= 0 or self.gravity < 0:
            raise ValueError("need 0 < theta_min <= 1, dx > 0, density > 0, gravity >= 0")
        if self.pressure_max_iterations < 1 or not self.pressure_tolerance > 0:
            raise ValueError("need pressure_max_iterations >= 1 and pressure_tolerance > 0")
        if not 0.0 <= self.flip_ratio <= 1.0:
            raise ValueError(f"flip_ratio must be in [0, 1], got {self.flip_ratio}")
        if not (self.flip_density_gain >= 0.0 and math.isfinite(self.flip_density_gain)):
            raise ValueError(f"flip_density_gain must be finite and >= 0, got {self.flip_density_gain}")
        if not (self.volume_gain >= 0.0 and math.isfinite(self.volume_gain)):
            raise ValueError(f"volume_gain must be finite and >= 0, got {self.volume_gain}")
        if min(self.reseed_interval, self.redistance_interval, self.pls_per_cell - 1, self.redistance_band) < 0:
            raise ValueError("intervals and the band must be >= 0, pls_per_cell >= 1")
        grid_shape(self.domain_min, self.domain_max, self.dx)  # raises on an empty box

    @property
    def shape(self) -> tuple[int, int, int]:
        return grid_shape(self.domain_min, self.domain_max, self.dx)

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.domain_min, np.float64)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> WaterSettings:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


@kernel(parallel=True)
def _max_speed_rows(rows, label, u, v, w, out):
    # max |u| over the faces of the water cells (the CFL speed), per row
    for t in prange(rows.shape[0]):
        ip, jp, k0, k1 = rows[t, 0], rows[t, 1], rows[t, 2], rows[t, 3]
        i, j = ip - 1, jp - 1
        m = 0.0
        for kp in range(k0, k1):
            if label[ip, jp, kp] != 1:
                continue
            k = kp - 1
            m = max(m, abs(u[i, j, k]), abs(u[i + 1, j, k]), abs(v[i, j, k]), abs(v[i, j + 1, k]))
            m = max(m, abs(w[i, j, k]), abs(w[i, j, k + 1]))
        out[t] = m


@dataclass
class _Stats:
    step: int = 0
    pressure_iterations: int = 0
    pressure_residual: float = 0.0
    pressure_converged: bool = True
    pressure_unknowns: int = 0
    active_tiles: int = 0
    active_fraction: float = 0.0
    max_speed: float = 0.0
    pls_particles: int = 0
    pls_escaped: int = 0
    volume_target: float = 0.0
    volume_outflow: float = 0.0
    volume_correction: float = 0.0
    volume_divergence: float = 0.0
    seconds: dict = field(default_factory=dict)


class WaterSolver:
    """The grid water: MAC velocity, φ, particle level set; ``step(dt)`` advances them one substep.

    ``phi`` (nx, ny, nz) is the initial signed distance (m, negative in water), ``velocity`` an optional
    initial (u, v, w), ``solid`` an optional boolean (nx, ny, nz) mask of static collider cells.
    """

    def __init__(self, settings: WaterSettings, phi: np.ndarray, *, velocity=None, solid=None,
                 _pls: pls.ParticleLevelSet | None = None, _flip: flip.FlipParticles | None = None,
                 _steps: int = 0, _active=None, _pressure=None,
                 _pressure_prev=None, _pressure_dt: float = 0.0, _control: dict | None = None):
        self.settings = s = settings
        shape = s.shape
        phi = np.ascontiguousarray(phi, np.float64)
        if phi.shape != shape:
            raise ValueError(f"φ has shape {phi.shape}, the domain has {shape} cells of {s.dx} m")
        self.grid = MACGrid.zeros(shape, s.dx, s.origin)
        if velocity is not None:
            for dst, src in zip(self.grid.faces(), velocity):
                if np.shape(src) != dst.shape:
                    raise ValueError(f"velocity component has shape {np.shape(src)}, expected {dst.shape}")
                dst[...] = src
        self._phi = phi.copy()
        self.solid = None if solid is None else np.ascontiguousarray(solid, np.bool_).copy()
        if self.solid is not None and self.solid.shape != shape:
            raise ValueError(f"solid mask has shape {self.solid.shape}, expected {shape}")
        self.steps = int(_steps)
        self._active = (np.zeros(tile_shape(shape), np.bool_) if _active is None
                        else np.ascontiguousarray(_active, np.bool_).copy())
        self.pls = None
        if s.surface == "pls":
            self.pls = _pls if _pls is not None else pls.ParticleLevelSet.seeded(self._phi, s.origin, s.dx, s.seed,
                                                                               self._pls_params())
        self.flip = _flip
        if s.surface == "flip" and _flip is None:  # the water's particles, and φ as they give it
            self.flip = flip.FlipParticles(shape, s.origin, s.dx, s.seed, s.flip_ratio)
            self.flip.seed_from(self._phi, *self.grid.faces())
            self._phi = self.flip.surface(self._phi, s.redistance_band * s.dx)
        self._stats = _Stats(step=self.steps)
        self._max_speed = max_water_speed(*self.grid.faces(), self._phi)
        self._layers = layers_for(s.cfl, s.advection)
        self._water_volume = None
        # probe(stage, phi): called with φ after each stage of the surface's substep (bench_volume)
        self.probe = None
        # BFECC's five temporaries, shared by the four fields and kept from substep to substep: 41 B/cell
        # more at the substep's peak (the projection), for no OS page faults in them; likewise the
        # projection's work vectors (pressure.solve), which the solve leaves all zero; two zero-kept
        # buffers serve both BFECC and the solve (scratch.SHARED_ZEROS)
        self._scratch = Scratch()
        # the u, v, w and φ that the last substep replaced, for the next to write into (scratch.Recycled):
        # 32 B/cell kept between substeps, none more at the peak, where the old and the new state live
        # side by side as before
        self._recycled = Recycled()
        # the pressure (Pa) of the last two substeps and the last one's dt: the next solve's first
        # guess, extrapolated linearly in time (closer than the last pressure alone: fewer iterations)
        self._pressure, self._pressure_prev = (
            None if a is None else np.ascontiguousarray(a, np.float64).copy() for a in (_pressure, _pressure_prev))
        for a in (self._pressure, self._pressure_prev):
            if a is not None and a.shape != shape:
                raise ValueError(f"pressure has shape {a.shape}, expected {shape}")
        self._pressure_dt = float(_pressure_dt)
        # the volume control (volume.py): its target is the volume of the initial φ
        self._control = (VolumeControl(float(s.volume_gain), levelset.water_volume(self._phi, s.dx)) if _control is None
                         else VolumeControl.from_arrays(float(s.volume_gain), _control))
        self._stats.volume_target = self._control.target

    @classmethod
    def from_shapes(cls, settings: WaterSettings, fill_level=None, boxes=(), spheres=(), meshes=(), **kw) -> WaterSolver:
        """Initial φ from the shot's water shapes (levelset.initial_phi), water at rest."""
        phi = levelset.initial_phi(settings.shape, settings.origin, settings.dx, settings.up_axis,
                                   fill_level=fill_level, boxes=boxes, spheres=spheres, meshes=meshes)
        return cls(settings, phi, **kw)

    def _pls_params(self) -> pls.PLSParams:
        s = self.settings
        return pls.PLSParams(per_cell=int(s.pls_per_cell), reseed_every=int(s.reseed_interval),
                             redistance_width=float(s.redistance_band))

    # -- what the bubbles and the exporters read ----------------------------------------------------

    @property
    def phi(self) -> np.ndarray:
        """(nx, ny, nz) signed distance (m, negative in water); a read-only view."""
        view = self._phi.view()
        view.flags.writeable = False
        return view

    @property
    def u(self) -> np.ndarray:
        return self.grid.u

    @property
    def v(self) -> np.ndarray:
        return self.grid.v

    @property
    def w(self) -> np.ndarray:
        return self.grid.w

    def velocity_at(self, points) -> np.ndarray:
        """(n, 3) water velocity (m/s) at world points (n, 3), trilinear from the MAC faces."""
        return sampling.sample_mac(self.grid.u, self.grid.v, self.grid.w, self.grid.origin, self.grid.dx, points)

    def particle_count(self) -> int:
        """The surface method's particles: the particle level set's markers, or FLIP's water particles."""
        particles = self.pls if self.pls is not None else self.flip
        return len(particles) if particles is not None else 0

    def add_impulses(self, points, impulses) -> None:
        """Add momentum impulses (n, 3) N s at world points (n, 3) to the water (forcing.add_impulses): to
        the face velocities, and with FLIP also to the particles that carry them (the next substep's
        velocity comes from the particles)."""
        g = self.grid
        forcing.add_impulses(g.u, g.v, g.w, g.origin, g.dx, self.settings.density, points, impulses)
        if self.flip is not None:
            self.flip.add_impulses(points, impulses, self.settings.density)

    def phi_at(self, points) -> np.ndarray:
        """(n,) signed distance (m, negative in water) at world points (n, 3), trilinear."""
        return sampling.sample_cell(self._phi, self.grid.origin, self.grid.dx, points)

    def cell_velocity(self) -> np.ndarray:
        """(nx, ny, nz, 3) float64 cell-centred velocity (m/s), for VDB export."""
        return cell_velocity(self.grid.u, self.grid.v, self.grid.w)

    @property
    def scratch_bytes(self) -> int:
        """Bytes of the work arrays kept from substep to substep (not state: a checkpoint lacks them)."""
        return self._scratch.nbytes + self._recycled.nbytes

    def water_volume(self) -> float:
        """m³ of water (smeared Heaviside of φ, levelset.water_volume)."""
        if self._water_volume is None:
            self._water_volume = levelset.water_volume(self._phi, self.settings.dx)
        return self._water_volume

    # -- the substep ---------------------------------------------------------------------------------

    def max_dt(self) -> float:
        """Largest stable substep (s): cfl·dx / (max|u| over water faces + sqrt(5 g dx))."""
        s = self.settings
        return cfl_dt(self._max_speed, s.dx, s.cfl, s.gravity)

    def bulk_speed(self, min_neighbours: int) -> float:
        """Largest face speed (m/s) of the water cells with at least ``min_neighbours`` water cells among
        their 26 neighbours (``grid.max_water_speed``): the water's speed with its spray left out."""
        return max_water_speed(*self.grid.faces(), self._phi, min_neighbours)

    def _update_active(self) -> np.ndarray:
        """The active tiles of the current φ; faces of tiles that left the set are reset to zero."""
        shape = self.settings.shape
        active = active_tiles(self._phi)
        gone = self._active & ~active
        if gone.any():
            lst = tile_list(gone)
            for q in self.grid.faces():
                fill_tiles(q, 0.0, lst, shape)
        self._active = active
        return active

    def _advection_bands(self, dt: float):
        """The samples advection must get right this substep (advect.Band), or (None, None) for all of the
        active tiles.

        Only when φ is redistanced every substep, so that φ^n is a distance capped at the redistance band:
        - velocity: the faces with φ^n < D + 2 dx on a side, D = max|u| dt the farthest a trace goes. The
          water of φ^{n+1} lies within D of today's; faces further out are rebuilt by the next
          extrapolation.
        - φ: the cells below the cap (|φ^n| < band). A capped cell is at least a band from the surface,
          so it keeps its sign over the substep, and redistancing rebuilds its value; it is skipped
          whenever the surface and the particles' reach (PLS band + 1.5 dx) stay inside the cap.
        """
        s = self.settings
        if s.redistance_interval != 1:
            return None, None
        h = s.dx
        reach = self._max_speed * dt + 2.0 * h
        band_u = advect.Band(self._phi, reach, reach)
        cap = s.redistance_band * h
        needs = (self.pls.params.band if self.pls is not None else 0.0) * h + 1.5 * h
        band_phi = None
        if cap > 0.0 and cap - self._max_speed * dt >= needs:
            band_phi = advect.Band(self._phi, cap, 0.0)
        return band_u, band_phi

    def _pressure_guess(self, dt: float):
        """The first guess of this substep's solve: (p^n, p^{n-1}, ratio) for p^n + ratio (p^n - p^{n-1}),
        ratio = dt / dt^n (at most MAX_GUESS_RATIO: a long substep after a short one, such as the last
        of a frame, would otherwise magnify the solver's error in the difference), or p^n alone."""
        if not self.settings.pressure_warm_start or self._pressure is None:
            return None, None, 0.0
        if self._pressure_prev is None or not self._pressure_dt > 0.0:
            return self._pressure, None, 0.0
        return self._pressure, self._pressure_prev, min(dt / self._pressure_dt, MAX_GUESS_RATIO)

    def step(self, dt: float) -> None:
        """Advance the water by ``dt`` seconds (the caller keeps dt ≤ max_dt())."""
        s = self.settings
        dt = float(dt)
        if not dt > 0.0 or not math.isfinite(dt):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        shape, o, h = s.shape, self.grid.origin, s.dx
        clock = {}
        t0 = time.perf_counter()

        active = self._update_active()
        tiles = tile_list(active)
        u, v, w = self.grid.faces()
        # 1. velocity into the air, so the traces of step 2 that start near the surface read water
        extrapolate_velocity(u, v, w, self._phi, self._layers, tiles, solid=self.solid, open_top=s.open_top,
                             up_axis=s.up_axis, band=DIV_FREE_BAND)
        control = self._control
        if s.open_top and self.flip is None:  # the water that leaves through the top in this substep's advection
            control.outflow += top_outflow((u, v, w)[s.up_axis], self._phi, s.up_axis, h, dt)
        t1 = time.perf_counter()
        clock["extrapolate"] = t1 - t0
        spare = self._recycled
        out_uvw = [spare.take(name, q.shape) for name, q in zip("uvw", (u, v, w))]
        probe = self.probe
        escaped = 0
        if self.flip is not None:
            # 2.-3. FLIP: the particles move, φ and u* come from them
            control.outflow += self.flip.advect(u, v, w, dt, outflow_axis=s.up_axis if s.open_top else None,
                                                solid=self.solid)
            t2 = time.perf_counter()
            clock["advect"] = t2 - t1
            phi = spare.take("phi", shape)
            phi = self.flip.surface(np.empty(shape) if phi is None else phi, s.redistance_band * h)
            un, vn, wn = (np.empty(q.shape) if a is None else a for a, q in zip(out_uvw, (u, v, w)))
            self.flip.to_grid(un, vn, wn)
            star = [un.copy(), vn.copy(), wn.copy()]
            if probe is not None:
                probe("surface", phi)
        else:
            # 2. advection of the velocity and φ through the extrapolated velocity
            band_u, band_phi = self._advection_bands(dt)
            un, vn, wn = advect.advect_velocity(u, v, w, o, h, dt, s.advection, tiles=active, band=band_u,
                                                scratch=self._scratch, out=out_uvw)
            phi = advect.advect_scalar(self._phi, u, v, w, o, h, dt, s.advection, tiles=active, band=band_phi,
                                       air_above=s.up_axis if s.open_top else None, scratch=self._scratch,
                                       out=spare.take("phi", shape))
            if probe is not None:
                probe("advect", phi)
            t2 = time.perf_counter()
            clock["advect"] = t2 - t1
        # 3. the surface: particle correction and periodic redistancing
        redist = s.redistance_interval > 0 and (self.steps + 1) % s.redistance_interval == 0
        if self.pls is not None:
            self.pls.advect(u, v, w, dt, outflow_axis=s.up_axis if s.open_top else None)
            phi = self.pls.correct(phi, reinitialize=redist, overwrite=True, probe=probe)  # φ: advection's new array
            escaped = self.pls.last_escaped
            self.pls.reseed(phi)
        elif redist and self.flip is None:
            # the plain level set: each surface cell rescaled by the mean slope around it (redistancing.SLOPE_REACH)
            phi = levelset.redistance(phi, h, width=s.redistance_band * h or None, out=phi,
                                      slope_reach=redistancing.SLOPE_REACH)  # advection's new array
            if probe is not None:
                probe("redistance", phi)
        t3 = time.perf_counter()
        clock["surface"] = t3 - t2
        # 4.-5. gravity on the new water's faces, and the projection, with the volume control's source
        volume = levelset.water_volume(phi, h) if control.gain > 0.0 else None
        source = control.divergence(volume, dt) if volume is not None else 0.0
        guess, prev, ratio = self._pressure_guess(dt)
        result = pressure.project(
            un, vn, wn, phi, h, dt, s.density, open_top=s.open_top, up_axis=s.up_axis, solid=self.solid,
            theta_min=s.theta_min, tolerance=s.pressure_tolerance, max_iterations=s.pressure_max_iterations,
            method=s.pressure_method, gravity=s.gravity, guess=guess, guess_prev=prev, guess_ratio=ratio,
            scratch=self._scratch, divergence=source,
            cell_divergence=self.flip.density_source(phi, s.flip_density_gain)
            if self.flip is not None and s.flip_density_gain > 0.0 else None,
        )  # fmt: skip
        control.applied(source, result.info.unknowns * h**3, dt)
        if self.flip is not None:  # 5. the particles take the projection's change of velocity
            for d, q in zip(star, (un, vn, wn)):
                np.subtract(q, d, out=d)
            self.flip.from_grid(un, vn, wn, *star)
        for name, old in zip(("u", "v", "w", "phi"), (u, v, w, self._phi)):
            spare.keep(name, old)
        self.grid.u, self.grid.v, self.grid.w = un, vn, wn
        if s.pressure_warm_start:
            self._pressure_prev, self._pressure, self._pressure_dt = self._pressure, result.pressure, dt
        self._phi = np.ascontiguousarray(phi)
        self.steps += 1
        self._water_volume = volume  # φ is the surface stage's: the volume measured for the control
        fine = result.system.fine
        part = np.zeros(max(len(fine.rows), 1))
        if len(fine.rows):
            _max_speed_rows(fine.rows, fine.label, un, vn, wn, part)
        self._max_speed = float(part.max())
        t4 = time.perf_counter()
        clock["project"] = t4 - t3
        clock["total"] = t4 - t0
        info = result.info
        self._stats = _Stats(
            step=self.steps, pressure_iterations=info.iterations, pressure_residual=info.residual,
            pressure_converged=info.converged, pressure_unknowns=info.unknowns,
            active_tiles=int(active.sum()), active_fraction=float(active.mean()), max_speed=self._max_speed,
            pls_particles=self.particle_count(),
            pls_escaped=int(escaped),
            volume_target=control.target, volume_outflow=control.outflow, volume_correction=control.correction,
            volume_divergence=source, seconds=clock,
        )  # fmt: skip

    def last_stats(self, volume: bool = True) -> dict:
        """Numbers of the last substep: pressure iterations and residual, active tiles, water volume (m³),
        max speed (m/s), PLS particles, the volume control's account (m³: its target, the outflow through
        the open top, the correction its sources have put in, and ``surface_volume``, the water volume less
        that correction: what the surface method alone would have; its source, 1/s), and seconds per
        stage. ``volume=False`` leaves the volumes out: they cost a pass over φ, which a caller reading
        the solve's numbers every substep need not pay."""
        d = asdict(self._stats)
        if volume:
            d["water_volume"] = self.water_volume()
            d["surface_volume"] = d["water_volume"] - self._control.correction
        return d

    # -- checkpoints ---------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every piece of state, as arrays (copies): resuming from it continues bit for bit."""
        d = {
            "u": self.grid.u.copy(), "v": self.grid.v.copy(), "w": self.grid.w.copy(), "phi": self._phi.copy(),
            "steps": np.array(self.steps, np.int64), "active": self._active.copy(),
            "shape": np.array(self.settings.shape, np.int64), "dx": np.array(self.settings.dx),
            "max_speed": np.array(self._max_speed),
        }  # fmt: skip
        if self.solid is not None:
            d["solid"] = self.solid.copy()
        if self._pressure is not None:
            d["pressure"] = self._pressure.copy()
        if self._pressure_prev is not None:
            d["pressure_prev"] = self._pressure_prev.copy()
            d["pressure_dt"] = np.array(self._pressure_dt)
        if self.pls is not None:
            d.update({"pls_" + k: a for k, a in self.pls.to_arrays().items()})
        if self.flip is not None:
            d.update({"flip_" + k: a for k, a in self.flip.to_arrays().items()})
        d.update({"volume_" + k: a for k, a in self._control.to_arrays().items()})
        return d

    @classmethod
    def from_arrays(cls, settings: WaterSettings, d: dict) -> WaterSolver:
        """The solver as it was when ``to_arrays`` was called (with the same settings)."""
        for key in ("u", "v", "w", "phi", "steps", "active"):
            if key not in d:
                raise ValueError(f"water state lacks {key!r}")
        if tuple(np.asarray(d.get("shape", settings.shape))) != settings.shape:
            raise ValueError(f"water state is for a {tuple(d['shape'])} grid, the settings give {settings.shape}")
        p = None
        if settings.surface == "pls":
            sub = {k[4:]: a for k, a in d.items() if k.startswith("pls_")}
            if not sub:
                raise ValueError("water state lacks the particle level set")
            p = pls.ParticleLevelSet.from_arrays(sub)
        f = None
        if settings.surface == "flip":
            f = flip.FlipParticles.from_arrays({k[5:]: a for k, a in d.items() if k.startswith("flip_")},
                                               settings.shape, settings.origin, settings.dx, settings.flip_ratio)
        control = {k[7:]: a for k, a in d.items() if k.startswith("volume_")}
        out = cls(settings, d["phi"], velocity=(d["u"], d["v"], d["w"]), solid=d.get("solid"), _pls=p, _flip=f,
                  _steps=int(d["steps"]), _active=d["active"], _pressure=d.get("pressure"),
                  _pressure_prev=d.get("pressure_prev"), _pressure_dt=float(d.get("pressure_dt", 0.0)),
                  _control=control or None)
        if "max_speed" in d:
            out._max_speed = float(d["max_speed"])  # the CFL speed exactly as the step left it
        return out
