"""The substep guard and the checks that find a diverged frame; the run loop (run.py) calls both.

Guard: a frame whose substeps (the loop's, or a stage's own inner ones) pass solver.max_substeps, or
whose stability limit falls below solver.min_dt, stops the run (GuardStopped, naming the stage whose
limit was the smallest), or with solver.on_substep_limit = "warn" is only reported, once a frame.

Divergence: a bubble (the volume-weighted velocity of the particles sharing its id) or the water faster
than solver.max_speed, a lone particle or a fragment of fewer than SPRAY_PARTICLES particles, or the
water's spray and surface layer (faces touching only water cells with fewer than SPRAY_NEIGHBOURS water
cells among their 26 neighbours) faster than SPRAY_FACTOR times it, or NaN/Inf anywhere, raises
FrameDiverged (single SPH particles flung out where a bubble bursts or merges, and a film thinner than a
cell thrown up a corner by a wave, pass the bound for a few substeps without the run diverging). The loop then
restores the last good frame and redoes it with the stages' stability limits scaled by ``dt_scale``
= 1/2 per retry (which halves every CFL number alike).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..bubbles import clusters
from ..errors import GuardStopped
from ..model.stage import BoundsSpeed, ChecksFinite, StepControl
from ..model.state import SimState

log = logging.getLogger("bubblebatch")


class FrameDiverged(Exception):
    """A frame went bad: ``what`` it was, in words, and the stage it was found in."""

    def __init__(self, frame: int, stage: str, what: str):
        super().__init__(f"frame {frame}: {what} (the {stage} stage)")
        self.frame, self.stage, self.what = frame, stage, what


SPRAY_PARTICLES = 8   # a bubble of fewer particles is a fragment, held to the spray bound
SPRAY_NEIGHBOURS = 18  # fewer water cells among its 26 neighbours: spray or the surface layer (a flat one has 17)
SPRAY_FACTOR = 5.0    # the spray bound: this many times solver.max_speed


def fastest_bubble(p, min_count: int) -> float:
    """The largest speed (m/s) of a bubble's volume-weighted velocity (its particles grouped by bubble id,
    ``clusters.moments``), over the bubbles of at least ``min_count`` particles (0 if none)."""
    ids, inv = np.unique(p.bubble, return_inverse=True)
    m = clusters.moments(inv, len(ids), p.x, p.v, p.volume)
    big = m.count >= min_count
    return float(np.sqrt(np.einsum("ij,ij->i", m.velocity, m.velocity))[big].max()) if big.any() else 0.0


class SubstepGuard(StepControl):
    """Counts a frame's substeps, floors its stability limit and bounds its speeds (solver section)."""

    def __init__(self, solver: dict, min_particles: int = 1):
        """``min_particles``: bubbles.min_particles; fragments smaller than it (and than SPRAY_PARTICLES)
        are held to the spray bound only."""
        self.max_substeps = solver["max_substeps"]
        self.min_dt = solver["min_dt"]
        self.stops = solver["on_substep_limit"] == "stop"
        self.max_speed = solver["max_speed"]
        self.spray_particles = min(SPRAY_PARTICLES, min_particles)
        self.start_frame(0, 1.0)

    def start_frame(self, frame: int, dt_scale: float) -> None:
        self.frame, self.dt_scale = frame, dt_scale
        self.inner: dict[str, int] = {}
        self.exceeded: str | None = None  # what passed a limit this frame ("warn" mode goes on)

    # -- the substep guard ---------------------------------------------------------------------------
    def loop_substep(self, count: int, limit: float, stage: str) -> None:
        """Before the loop's ``count``-th substep of the frame, whose (scaled) limit ``stage`` set."""
        self._limits(count, limit, stage, "")

    def substep(self, stage: str, limit: float, state: SimState) -> None:
        """Before a stage's own inner substep: counted per stage, and the particles' speed checked."""
        n = self.inner[stage] = self.inner.get(stage, 0) + 1
        self.check_particles(state)
        self._limits(n, limit, stage, f" of the {stage} stage's own")

    def _limits(self, count: int, limit: float, stage: str, whose: str) -> None:
        """A retry's smaller substeps (``dt_scale`` < 1) are its own doing: its budget of substeps grows by
        1 / dt_scale, and the floor is held against the stability limit itself."""
        what = None
        budget = self.max_substeps / self.dt_scale
        if count > budget:
            more = "" if self.dt_scale == 1.0 else f" (x{1 / self.dt_scale:g} on this retry)"
            what = (f"frame {self.frame} needs more than solver.max_substeps = {self.max_substeps}{more}{whose} "
                    f"substeps: the {stage} stage's stability limit is down to dt = {limit:.3g} s")
        elif math.isfinite(limit) and limit / self.dt_scale < self.min_dt:
            what = (f"frame {self.frame}: the {stage} stage's stability limit fell to dt = "
                    f"{limit / self.dt_scale:.3g} s, below solver.min_dt = {self.min_dt:g} s")
        if what is None:
            return
        if self.stops:
            raise GuardStopped(what)
        if self.exceeded is None:
            log.warning("%s (solver.on_substep_limit = \"warn\": going on)", what)
            self.exceeded = what

    # -- divergence ------------------------------------------------------------------------------------
    def check_particles(self, state: SimState) -> None:
        p = state.particles
        if not len(p):
            return
        s2 = float(np.einsum("ij,ij->i", p.v, p.v).max())
        if not math.isfinite(s2) or not np.isfinite(p.x).all():
            raise FrameDiverged(self.frame, "bubbles", "air particle positions or velocities became NaN/Inf")
        if s2 > (SPRAY_FACTOR * self.max_speed) ** 2:
            raise FrameDiverged(self.frame, "bubbles", f"an air particle moves at {math.sqrt(s2):.3g} m/s, above "
                                                      f"{SPRAY_FACTOR:g} x solver.max_speed = {self.max_speed:g} m/s")
        if s2 > self.max_speed ** 2:  # only then can a bubble be that fast
            speed = fastest_bubble(p, self.spray_particles)
            if speed > self.max_speed:
                raise FrameDiverged(self.frame, "bubbles", f"a bubble moves at {speed:.3g} m/s, above "
                                                          f"solver.max_speed = {self.max_speed:g} m/s")

    def check_substep(self, state: SimState, stages) -> None:
        """After each substep of the loop: the particles, and the speed of every stage that bounds one."""
        self.check_particles(state)
        for s in stages:
            if isinstance(s, BoundsSpeed):
                v = s.max_speed()
                if not math.isfinite(v):
                    raise FrameDiverged(self.frame, s.name, f"the {s.name} velocities became NaN/Inf")
                if v > SPRAY_FACTOR * self.max_speed:
                    raise FrameDiverged(self.frame, s.name, f"the {s.name} moves at {v:.3g} m/s, above "
                                                            f"{SPRAY_FACTOR:g} x solver.max_speed = {self.max_speed:g} m/s")
                if v > self.max_speed:  # only then can the water away from its spray be that fast
                    bulk = s.bulk_speed(SPRAY_NEIGHBOURS)
                    if bulk > self.max_speed:
                        raise FrameDiverged(self.frame, s.name, f"the {s.name} moves at {bulk:.3g} m/s, above "
                                                                f"solver.max_speed = {self.max_speed:g} m/s")

    def check_frame(self, state: SimState, stages) -> None:
        """At the end of the frame: every stage's own arrays are finite, besides the substep checks."""
        self.check_substep(state, stages)
        for s in stages:
            if isinstance(s, ChecksFinite) and not s.finite():
                raise FrameDiverged(self.frame, s.name, f"the {s.name} state became NaN/Inf")
