"""The bubble stage of a substep.

prepare (a pure function of the state and the time, so a resumed run takes the same substeps):
    neighbours and density (one pass) -> clusters and bubble ids -> the force context (bubblebatch.bubbles.forces)
    -> every planned force term: pressure eq. (3) + cohesion, drag eqs. (7)-(8), buoyancy, vorticity
    confinement, target and curve control -> accelerations
step(dt):
    apply the new bubble ids -> integrate (symplectic Euler; the terms' per-bubble springs implicitly where
    dt is past their explicit limit, bubblebatch.bubbles.springs; with bubbles.pressure = "implicit" the
    pressure and cohesion by linearised backward Euler too, bubblebatch.bubbles.implicit_pressure) ->
    viscosity -> walls and colliders -> the terms' own state -> burst bubbles whose centre left the water -> emit the
    bubbles owed over dt

Inertia: a bubble accelerates the water around it, so each particle's inertia is
(rho_air + C_m rho_water) V_i with the added-mass coefficient C_m (0.5 for a sphere); without it an air
bubble would accelerate at ~800 g and reach its terminal speed in microseconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..model.colliders import Colliders
from ..model.stage import StepControl
from ..model.state import SimState, next_substep
from ..model.water_field import WaterField
from . import clusters, collide, emit, neighbours, sph
from .forces import DragReaction, ForceContext, ForceTerm
from .kernels import SUPPORT_PER_RADIUS
from .springs import BubbleSprings


@dataclass
class _Prepared:
    n: int
    time: float
    accel: np.ndarray
    relabel: clusters.Relabel
    ctx: ForceContext | None
    reaction: DragReaction
    f_internal: np.ndarray | None = None  # implicit pressure: the eq. (3) + cohesion force, not in accel
    jacobian: object | None = None  # implicit pressure: that force's InternalJacobian
    springs: BubbleSprings | None = None  # the terms' per-bubble spring-dampers, taken implicitly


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

    def __init__(self, cfg: dict, water: WaterField, terms: list[ForceTerm], subcycle: bool = False,
                 colliders: Colliders | None = None):
        """``terms``: the force terms, in summation order (bubblebatch.sim.terms builds a shot's)."""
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
        self.terms = list(terms)
        if colliders is None:  # built here unless the stage plan built them once for every stage
            colliders = Colliders.from_shot(cfg)
        self.contact = None
        if colliders is not None:
            from .collide import ColliderContact  # compiled only for a shot with colliders

            self.contact = ColliderContact(colliders)
        self._prep: _Prepared | None = None
        self.control = StepControl()  # the run loop puts its substep guard here (bubblebatch.model.stage)
        self._frame = _FrameCounters()
        self.bubble_count = 0
        self._nbrs = neighbours.NeighbourList()  # candidates kept over substeps; rebuilt identically on resume
        # called once, before the first forces on air particles (the run compiles their kernels then)
        self.on_first_particles: Callable[[], None] | None = None
        self.pressure_step = None
        if self.b["pressure"] == "implicit":
            from .implicit_pressure import ImplicitPressureStep  # compiled only for a shot that uses it

            self.pressure_step = ImplicitPressureStep(cfg)

    # -- prepare: forces from the current state ---------------------------------------------------------
    def prepare(self, state: SimState, t: float | None = None) -> None:
        """Forces at time ``t`` (default: the clock's time; inside the water's subcycle, the sub-substep's)."""
        t = state.clock.time if t is None else t
        p = state.particles
        n = len(p)
        if n and self.on_first_particles is not None:
            hook, self.on_first_particles = self.on_first_particles, None
            hook()
        t0 = time.perf_counter()
        fc = self._frame
        support = SUPPORT_PER_RADIUS * p.radius
        mass = self.w["air_density"] * p.volume
        shot = self.cfg["shot"]
        emitting = any(em.active(state.clock.frame + 1, shot["frame_start"], shot["frame_end"]) for em in self.emitters)
        nbrs = self._nbrs.find(p.x, support, p.pid, mass=mass, churn=emitting)  # and the density
        rho = nbrs.density
        t0 = fc.clock("neighbours", t0)
        comp, nc = clusters.connected_components(p.x, support, nbrs.offsets, nbrs.indices, clusters.LINK_FRACTION) \
            if n else (np.zeros(0, np.int64), 0)
        rel = clusters.relabel(comp, nc, p.bubble, state.next_bubble)
        mom = clusters.moments(comp, nc, p.x, p.v, p.volume)
        t0 = fc.clock("clusters", t0)
        self.bubble_count = nc
        if n == 0:
            self._prep = _Prepared(0, t, np.zeros((0, 3)), rel, None, DragReaction())
            return
        inertia = (self.w["air_density"] + self.b["added_mass"] * self.w["density"]) * p.volume
        ctx = ForceContext(state=state, time=t, frame=state.clock.frame + 1, up=self.up, x=p.x, v=p.v,
                           radius=p.radius, volume=p.volume, mass=mass, inertia=inertia, support=support,
                           nbrs=nbrs, rho=rho, comp=comp, nc=nc, bubble=rel.bubble, bubble_ids=rel.comp_ids,
                           moments=mom, u_centre=self.water.velocity_at(mom.centre))
        implicit = self.pressure_step is not None
        force = np.zeros((n, 3))
        f_internal = jacobian = None
        for term in self.terms:  # forces summed in the plan's order, then divided by the inertia
            if term.kind == "force":
                f = term.evaluate(ctx)
                if implicit and term.name == "pressure":
                    f_internal, jacobian = f, term.jacobian  # integrated implicitly in step(); the rest explicitly
                else:
                    force += f
                t0 = fc.clock(term.name, t0)
        accel = force / inertia[:, None]
        for term in self.terms:
            if term.kind == "acceleration":
                accel += term.evaluate(ctx)
                t0 = fc.clock(term.name, t0)
        reaction = next((tm.reaction for tm in self.terms if tm.name == "drag"), DragReaction())
        self._prep = _Prepared(n, t, accel, rel, ctx, reaction, f_internal, jacobian, self._springs(ctx))

    def _springs(self, ctx: ForceContext) -> BubbleSprings | None:
        rates = [r for r in (term.spring_rates(ctx) for term in self.terms) if r is not None]
        if not rates:
            return None
        return BubbleSprings(ctx.comp, ctx.inertia, ctx.x - ctx.moments.centre[ctx.comp], sum(r[0] for r in rates),
                             sum(r[1] for r in rates))

    def _prepared(self, state: SimState, t: float | None = None) -> _Prepared:
        t = state.clock.time if t is None else t
        if self._prep is None or self._prep.n != len(state.particles) or self._prep.time != t:
            self.prepare(state, t)
        return self._prep

    def drag_reaction(self, state: SimState) -> tuple[np.ndarray, np.ndarray]:
        """Each bubble's centre and the total drag the water exerts on it (two-way coupling)."""
        r = self._prepared(state).reaction
        return r.centres, r.forces

    def max_dt(self, state: SimState) -> float:
        """The bubbles' own limit; inf when they subcycle inside the water's (larger) substep."""
        return math.inf if self.subcycle else self._dt_limit(state)

    def _dt_limit(self, state: SimState, t: float | None = None) -> float:
        """dt <= cfl r_min / |v|max and force_cfl sqrt(r_min / |a|max), with a the explicit accelerations (with
        the implicit pressure, those of every term but the pressure and cohesion)."""
        p = state.particles
        if len(p) == 0:
            return math.inf
        prep = self._prepared(state, t)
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
            t = state.clock.time + done
            limit = self.control.dt_scale * self._dt_limit(state, t)
            self.control.substep(self.name, limit, state)  # the run loop's guard: counts, floors, speeds
            h, last = next_substep(limit, dt - done)
            self._substep(state, h, t)
            done = dt if last else done + h

    def _substep(self, state: SimState, dt: float, t: float) -> None:
        fc = self._frame
        fc.substeps += 1
        p = state.particles
        if len(p):
            prep = self._prepared(state, t)
            t0 = time.perf_counter()
            rel = prep.relabel
            p.bubble[:] = rel.bubble
            state.next_bubble = rel.next_bubble
            fc.merges += rel.merges
            fc.splits += rel.splits
            springs = None if prep.springs is None else prep.springs.beyond_explicit(dt)
            if prep.f_internal is not None:
                p.v[:] += self.pressure_step.velocity_change(prep.ctx, prep.f_internal, prep.jacobian, prep.accel,
                                                                  dt, springs)
            elif springs is not None:
                p.v[:] += springs.velocity_change(dt * prep.accel, p.v, dt)
            else:
                p.v[:] += dt * prep.accel
            visc = self.b["viscosity"]
            if visc > 0:
                c = prep.ctx
                p.v[:] += sph.viscosity_exchange(p.x, p.v, c.mass, c.rho, c.support, c.nbrs.offsets, c.nbrs.indices,
                                                 min(1.0, visc * dt))
            p.x[:] += dt * p.v
            collide.walls(p.x, p.v, p.radius, self.lo, self.hi)  # solid domain walls
            if self.contact is not None:
                self.contact.push_out(p.x, p.v, p.radius)
            t0 = fc.clock("integrate", t0)
            for term in self.terms:
                term.advance(prep.ctx, state, dt)
            t0 = fc.clock("terms_state", t0)
            self._burst(state, rel)
            fc.clock("burst", t0)
        self._prep = None
        self._emit(state, dt, t)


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

    def frame_stats(self, state: SimState) -> dict:
        f = self._frame
        self._frame = _FrameCounters()
        out = {"bubbles": self.bubble_count, "bubble_substeps": f.substeps, "merges": f.merges, "splits": f.splits,
               "emitted_bubbles": f.emitted_bubbles, "burst_bubbles": f.burst_bubbles,
               "burst_particles": f.burst_particles, "neighbour_searches": self._nbrs.searches, "wall": f.wall}
        self._nbrs.searches = 0
        for term in self.terms:
            out.update(term.frame_stats(state))
        if self.pressure_step is not None:
            out.update(self.pressure_step.frame_stats())
        return out
