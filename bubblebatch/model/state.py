"""Everything a simulation needs to continue, and nothing derivable: this is what checkpoints hold."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any

from .particles import AirParticles


@dataclass
class Clock:
    frame: int          # the last completed frame (outputs for it are written)
    time: float         # seconds since shot.frame_start
    substep: int = 0    # substeps taken since the start of the run
    dt: float = 0.0     # the last substep's size (s)
    frame_substeps: int = 0  # substeps taken so far inside the frame being computed


@dataclass
class EmitterState:
    accumulator: float = 0.0          # fractional bubbles owed (deterministic rate accumulator)
    rng_state: dict | None = None     # numpy PCG64 bit-generator state
    emitted_bubbles: int = 0


@dataclass
class Counters:
    """Air bookkeeping: emitted = alive + burst, for particles and their rest volume (stats check this)."""

    emitted_particles: int = 0
    emitted_bubbles: int = 0
    burst_particles: int = 0
    burst_bubbles: int = 0
    emitted_volume: float = 0.0
    burst_volume: float = 0.0


@dataclass
class SimState:
    clock: Clock
    particles: AirParticles = field(default_factory=AirParticles)
    next_pid: int = 0
    next_bubble: int = 0
    emitters: list[EmitterState] = field(default_factory=list)
    counters: Counters = field(default_factory=Counters)
    # What stages and force terms keep across substeps: owner -> {array name -> array}, checkpointed and
    # digested as is. The grid water is "water" (empty for still water); a control term keeps its
    # bookkeeping under its own name.
    stage_state: dict[str, dict[str, Any]] = field(default_factory=dict)

    def copy(self, share: frozenset[str] | set[str] = frozenset()) -> "SimState":
        """A deep copy (the run loop's last good frame); the ``stage_state`` owners in ``share`` are shared
        with this state, not copied (arrays nobody writes in place)."""
        kept = {k: (v if k in share else copy.deepcopy(v)) for k, v in self.stage_state.items()}
        return SimState(clock=dataclasses.replace(self.clock), particles=self.particles.copy(),
                        next_pid=self.next_pid, next_bubble=self.next_bubble,
                        emitters=[copy.deepcopy(e) for e in self.emitters],
                        counters=dataclasses.replace(self.counters), stage_state=kept)

    @property
    def water(self) -> dict[str, Any]:
        """The grid water's arrays (bubblebatch.water), an empty dict for still water."""
        return self.stage_state.get("water", {})

    @water.setter
    def water(self, arrays: dict[str, Any]) -> None:
        self.stage_state["water"] = arrays


def next_substep(limit: float, remaining: float) -> tuple[float, bool]:
    """The next substep toward a boundary ``remaining`` seconds away under a stability ``limit`` (s).

    The whole rest when the limit allows it; half the rest when the limit is above that half (two even
    steps instead of one big and one sliver); else the limit. Returns (dt, lands on the boundary).
    """
    if limit >= remaining * (1.0 - 1e-9):
        return remaining, True
    if limit > 0.5 * remaining:
        return 0.5 * remaining, False
    return limit, False
