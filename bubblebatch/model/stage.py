"""What a stage of the substep is: an object that owns its buffers and advances the state.

A time step reads as a short list of stages (emit, bubble forces and integration, burst, water, ...).
The run loop asks every stage for its largest stable substep and then advances each in order.

Every stage is a :class:`Stage`. A stage may also provide any of the optional hooks, each declared
below as its own protocol, which the run loop tests with ``isinstance``: :class:`KeepsOwnArrays`,
:class:`GridSource`, :class:`ChecksFinite`, :class:`BoundsSpeed` and :class:`Subcycles`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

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


@runtime_checkable
class KeepsOwnArrays(Protocol):
    """A stage whose working arrays live outside ``SimState`` between substeps (the water solver)."""

    def sync_state(self, state: SimState) -> None:
        """Put the working arrays into ``state`` (the run loop calls it before every checkpoint)."""


@runtime_checkable
class GridSource(Protocol):
    """A stage with grids for the frame cache and the VDB export (the water)."""

    def frame_grids(self) -> tuple[dict, dict]:
        """(name -> array, metadata such as ``grid_origin`` and ``grid_dx``) of the frame just finished."""


@runtime_checkable
class ChecksFinite(Protocol):
    """A stage that can tell when its own arrays went bad."""

    def finite(self) -> bool:
        """False when the stage's own arrays hold NaN/Inf (the run stops, skipping its checkpoint)."""


@runtime_checkable
class BoundsSpeed(Protocol):
    """A stage whose own arrays move (the water): the run loop holds their speed to solver.max_speed."""

    def max_speed(self) -> float:
        """The largest speed in the stage's own arrays after its last step (m/s; NaN if they went bad)."""

    def bulk_speed(self, min_neighbours: int) -> float:
        """The largest speed away from spray: on the faces of water cells with at least ``min_neighbours``
        water cells among their 26 neighbours (m/s)."""


class StepControl:
    """The run loop's hold on the substeps a stage takes inside its own step (the bubbles' subcycle
    beside the grid water): a factor on their stability limit (below 1 on a retry of a diverged frame)
    and a check before each one (the substep guard). This default changes and checks nothing."""

    dt_scale: float = 1.0

    def substep(self, stage: str, limit: float, state: SimState) -> None:
        """Called before each inner substep with its stability limit (s, scaled); raises to stop the frame."""


@runtime_checkable
class Subcycles(Protocol):
    """A stage that may take several substeps of its own inside one substep of the run loop."""

    control: StepControl
