"""What a stage of the substep is: an object that owns its buffers and advances the state.

A time step reads as a short list of stages (emit, bubble forces and integration, burst, water, ...).
The run loop asks every stage for its largest stable substep and then advances each in order.
"""

from __future__ import annotations

from typing import Protocol

from .state import SimState


class Stage(Protocol):
    name: str

    def prepare(self, state: SimState) -> None:
        """Compute what this substep needs from the current state (a pure function of the state)."""

    def max_dt(self, state: SimState) -> float:
        """Largest stable substep this stage allows now (``math.inf`` if it sets no limit)."""

    def step(self, state: SimState, dt: float) -> None:
        """Advance ``state`` by ``dt`` seconds (the clock itself is advanced by the run loop)."""

    def frame_stats(self, state: SimState) -> dict:
        """Numbers for this frame's ``stats.jsonl`` line; the stage resets its counters afterwards."""


# Optional hooks a stage may also provide (the run loop looks for them):
#   sync_state(state)  put working arrays the stage keeps to itself into ``state`` (before a checkpoint)
#   frame_grids()      (grids, placement) for the frame cache and the VDB export (the water)
#   finite() -> bool   False when the stage's own arrays hold NaN/Inf (the run stops, skipping its checkpoint)
