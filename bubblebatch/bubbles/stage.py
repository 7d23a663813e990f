"""The bubble stage of a substep.

prepare (a pure function of the state, so a resumed run takes the same substeps):
    neighbours -> density -> pressure eq. (3) + cohesion -> clusters and bubble ids ->
    buoyancy + drag eqs. (7)-(8) -> accelerations
step(dt):
    apply the new bubble ids -> integrate (symplectic Euler) -> viscosity -> walls and colliders ->
    burst bubbles whose centre left the water -> emit the bubbles owed over dt

Inertia: a bubble accelerates the water around it, so each particle's inertia is
(rho_air + C_m rho_water) V_i with the added-mass coefficient C_m (0.5 for a sphere); without it an air
bubble would accelerate at ~800 g and reach its terminal speed in microseconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..model.colliders import Colliders
from ..model.particles import AirParticles
from ..model.state import SimState
from ..model.water_field import WaterField
from . import clusters, drag, emit, neighbours, sph
from .kernels import SUPPORT_PER_RADIUS


@dataclass
class _Prepared:
    n: int
    accel: np.ndarray
    relabel: clusters.Relabel
    rho: np.ndarray
    mass: np.ndarray
    support: np.ndarray
    nbrs: neighbours.Neighbours
    reaction: tuple  # (bubble centres (nc, 3), total drag on each bubble (nc, 3) in N)


@dataclass
class _FrameCounters:
    merges: int = 0
    splits: int = 0
    burst_bubbles: int = 0
    burst_particles: int = 0
    emitted_bubbles: int = 0
    substeps: int = 0
    wall: dict = field(default_factory=dict)

    def clock(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.wall[name] = self.wall.get(name, 0.0) + (t1 - t0)
        return t1


class BubbleStage:
    name = "bubbles"

    def __init__(self, cfg: dict, water: WaterField, subcycle: bool = False, colliders: Colliders | None = None):
        self.cfg = cfg
        self.b = cfg["bubbles"]
        self.w = cfg["water"]
        self.solver = cfg["solver"]
        self.water = water
        self.subcycle = subcycle  # True beside a grid water stage: substep inside its substeps
        self.up = "xyz".index(cfg["domain"]["up_axis"])
        self.lo = np.asarray(cfg["domain"]["min"], float)
        self.hi = np.asarray(cfg["domain"]["max"], float)
        self.emitters = [emit.Emitter.from_spec(e) for e in cfg["emitters"]]
        if colliders is None:  # built here unless the stage plan built them once for every stage
            colliders = Colliders.from_shot(cfg)
        self.contact = None
        if colliders is not None:
            from .collide import ColliderContact  # compiled only for a shot with colliders

            self.contact = ColliderContact(colliders)
        self._prep: _Prepared | None = None
        self._frame = _FrameCounters()
        self.bubble_count = 0

    # -- prepare: forces from the current state ---------------------------------------------------------
    def prepare(self, state: SimState) -> None:
        p = state.particles
        n = len(p)
        t0 = time.perf_counter()
        fc = self._frame
        support = SUPPORT_PER_RADIUS * p.radius
        nbrs = neighbours.find_neighbours(p.x, support)
        t0 = fc.clock("neighbours", t0)
        mass = self.w["air_density"] * p.volume
        rho = sph.density(p.x, mass, support, nbrs.offsets, nbrs.indices) if n else np.zeros(0)
        t0 = fc.clock("density", t0)
        if n:
            force = sph.pressure_cohesion_force(p.x, mass, rho, support, nbrs.offsets, nbrs.indices,
                                                self.b["pressure_k"], self.b["cohesion"], self.w["air_density"])
        else:
            force = np.zeros((0, 3))
        t0 = fc.clock("sph_forces", t0)
        comp, nc = clusters.connected_components(p.x, support, nbrs.offsets, nbrs.indices, clusters.LINK_FRACTION) \
            if n else (np.zeros(0, np.int64), 0)
        rel = clusters.relabel(comp, nc, p.bubble, state.next_bubble)
        mom = clusters.moments(comp, nc, p.x, p.v, p.volume)
        t0 = fc.clock("clusters", t0)
        reaction = (np.zeros((0, 3)), np.zeros((0, 3)))
        if n:
            u_centre = self.water.velocity_at(mom.centre)
            f_drag = drag.drag_forces(
                p.x, p.v, p.radius, p.volume, comp, nc, mom.centre, mom.velocity, mom.volume, u_centre,
                mode=self.b["drag"], distribution=self.b["drag_distribution"], eta=self.b["drag_eta"],
                rho_water=self.w["density"], rho_air=self.w["air_density"], viscosity=self.w["viscosity"],
                surface_tension=self.w["surface_tension"], gravity=self.w["gravity"])
            force += f_drag
            reaction = (mom.centre, np.stack([np.bincount(comp, weights=f_drag[:, a], minlength=nc)
                                              for a in range(3)], 1))
            force += drag.buoyancy_forces(p.volume, self.w["density"], self.w["air_density"], self.w["gravity"],
                                          self.up)
        inertia = (self.w["air_density"] + self.b["added_mass"] * self.w["density"]) * p.volume
        accel = force / inertia[:, None] if n else np.zeros((0, 3))
        t0 = fc.clock("drag", t0)
        if n and self.b["vorticity"] > 0:
            omega = sph.vorticity(p.x, p.v, mass, rho, support, nbrs.offsets, nbrs.indices)
            accel += sph.vorticity_confinement(p.x, omega, mass, rho, support, nbrs.offsets, nbrs.indices,
                                               self.b["vorticity"])
            fc.clock("vorticity", t0)
        self._prep = _Prepared(n, accel, rel, rho, mass, support, nbrs, reaction)
        self.bubble_count = nc

    def _prepared(self, state: SimState) -> _Prepared:
        if self._prep is None or self._prep.n != len(state.particles):
            self.prepare(state)
        return self._prep

    def drag_reaction(self, state: SimState) -> tuple[np.ndarray, np.ndarray]:
        """Each bubble's centre and the total drag the water exerts on it (two-way coupling)."""
        return self._prepared(state).reaction

    def max_dt(self, state: SimState) -> float:
        """The bubbles' own limit; inf when they subcycle inside the water's (larger) substep."""
        return math.inf if self.subcycle else self._dt_limit(state)

    def _dt_limit(self, state: SimState) -> float:
        p = state.particles
        if len(p) == 0:
            return math.inf
        prep = self._prepared(state)
        r_min = float(p.radius.min())
        v_max = float(np.sqrt(np.einsum("ij,ij->i", p.v, p.v).max()))
        a_max = float(np.sqrt(np.einsum("ij,ij->i", prep.accel, prep.accel).max()))
        dt = math.inf
        if v_max > 0:
            dt = self.solver["cfl"] * r_min / v_max
        if a_max > 0:
            dt = min(dt, self.solver["force_cfl"] * math.sqrt(r_min / a_max))
        return dt

    # -- step ----------------------------------------------------------------------------------------------
    def step(self, state: SimState, dt: float) -> None:
        if not self.subcycle:
            self._substep(state, dt, state.clock.time)
            return
        # Subcycle inside the water's substep: the water velocity is held for its duration.
        done = 0.0
        while done < dt:
            remaining = dt - done
            h = min(self._dt_limit(state), remaining)
            last = h >= remaining * (1.0 - 1e-9)
            if not last and h > 0.5 * remaining:
                h = 0.5 * remaining
            if last:
                h = remaining
            self._substep(state, h, state.clock.time + done)
            done = dt if last else done + h

    def _substep(self, state: SimState, dt: float, t: float) -> None:
        fc = self._frame
        fc.substeps += 1
        p = state.particles
        if len(p):
            prep = self._prepared(state)
            t0 = time.perf_counter()
            rel = prep.relabel
            p.bubble[:] = rel.bubble
            state.next_bubble = rel.next_bubble
            fc.merges += rel.merges
            fc.splits += rel.splits
            p.v[:] += dt * prep.accel
            visc = self.b["viscosity"]
            if visc > 0:
                p.v[:] += sph.viscosity_exchange(p.x, p.v, prep.mass, prep.rho, prep.support,
                                                 prep.nbrs.offsets, prep.nbrs.indices, min(1.0, visc * dt))
            p.x[:] += dt * p.v
            self._walls(p)
            if self.contact is not None:
                self.contact.push_out(p.x, p.v, p.radius)
            t0 = fc.clock("integrate", t0)
            self._burst(state, rel)
            fc.clock("burst", t0)
        self._prep = None
        self._emit(state, dt, t)

    def _walls(self, p: AirParticles) -> None:
        """Solid domain walls: particles stay a radius inside, and lose the velocity into the wall."""
        lo = self.lo[None, :] + p.radius[:, None]
        hi = self.hi[None, :] - p.radius[:, None]
        below, above = p.x < lo, p.x > hi
        if below.any() or above.any():
            p.x[:] = np.minimum(np.maximum(p.x, lo), hi)
            p.v[below & (p.v < 0)] = 0.0
            p.v[above & (p.v > 0)] = 0.0

    def _burst(self, state: SimState, rel: clusters.Relabel) -> None:
        if not self.b["burst"]:
            return
        p = state.particles
        nc = len(rel.comp_ids)
        mom = clusters.moments(rel.comp, nc, p.x, p.v, p.volume)
        gone = self.water.phi_at(mom.centre) >= 0.0
        if gone.any():
            dead = gone[rel.comp]
            c = state.counters
            c.burst_bubbles += int(gone.sum())
            c.burst_particles += int(dead.sum())
            c.burst_volume += float(p.volume[dead].sum())
            self._frame.burst_bubbles += int(gone.sum())
            self._frame.burst_particles += int(dead.sum())
            p.keep(~dead)
            self.bubble_count = nc - int(gone.sum())

    def _emit(self, state: SimState, dt: float, t: float) -> None:
        frame = state.clock.frame + 1
        shot = self.cfg["shot"]
        t0 = time.perf_counter()
        for em, es in zip(self.emitters, state.emitters):
            if not em.active(frame, shot["frame_start"], shot["frame_end"]):
                continue
            n = emit.bubbles_due(es, em.spec["rate"], dt)
            if n == 0:
                continue
            p = state.particles
            new = em.emit(es, n, time=t + dt, r_max=self.b["particle_radius"],
                          min_particles=self.b["min_particles"], next_pid=state.next_pid,
                          next_bubble=state.next_bubble, occupied=p.x, occupied_radius=p.radius)
            n = len(np.unique(new.bubble)) if len(new) else 0
            state.next_pid += len(new)
            state.next_bubble += n
            c = state.counters
            c.emitted_bubbles += n
            c.emitted_particles += len(new)
            c.emitted_volume += float(new.volume.sum())
            self._frame.emitted_bubbles += n
            state.particles.append(new)
            self.bubble_count += n
        self._frame.clock("emit", t0)

    def frame_stats(self) -> dict:
        f = self._frame
        self._frame = _FrameCounters()
        return {"bubbles": self.bubble_count, "bubble_substeps": f.substeps, "merges": f.merges, "splits": f.splits,
                "emitted_bubbles": f.emitted_bubbles, "burst_bubbles": f.burst_bubbles,
                "burst_particles": f.burst_particles, "wall": f.wall}
