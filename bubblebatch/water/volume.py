"""Volume control: a divergence source in the projection that drives the water volume back to its target.

After Kim, Liu, Llamas, Jiao & Rossignac (2007), "Simulation of bubbles in foam with the volume control
method" (SIGGRAPH): the projection asks ∇·u = c in every water cell instead of 0, with c (1/s) from a
PI controller on the relative volume error e = (V - V_target) / V_target,

    c = -(k e + k²/4 ∫ e dt),

k the gain (1/s; the integral gain k²/4 makes the loop de/dt = -c critically damped). V is the
measured volume of the surface after the substep's surface stage (levelset.water_volume), and the
target is the initial volume less what has left through an open top: V_target = V0 - Σ q_top dt, q_top
the upward flux of water through the top face (``top_outflow``). The source acts on φ in the next
substep's advection, so the volume it adds, c·N dx³·dt for N water cells, is booked one substep later:
V - ``correction`` is the volume the surface method alone would have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_STEP = 0.05  # |c| dt at most: the source changes the volume by at most 5 % in one substep
STATE_KEYS = ("initial", "outflow", "integral", "correction", "pending")


def top_outflow(q_up: np.ndarray, phi: np.ndarray, axis: int, dx: float, dt: float) -> float:
    """m³ of water leaving through the top face along ``axis`` in ``dt`` s: Σ max(q, 0) f dx² dt over the
    top faces, q (m/s) the face velocity, f = clamp(1/2 - φ/dx, 0, 1) the water fraction of the cell
    below the face."""
    q = np.take(q_up, q_up.shape[axis] - 1, axis=axis)
    f = np.clip(0.5 - np.take(phi, phi.shape[axis] - 1, axis=axis) / dx, 0.0, 1.0)
    return float(np.sum(np.maximum(q, 0.0) * f)) * dx * dx * dt


@dataclass
class VolumeControl:
    """The controller's state; volumes in m³, ``integral`` in s. ``gain`` 0: off (no source, no volume
    measured), the outflow is still accounted."""

    gain: float
    initial: float           # V0
    outflow: float = 0.0     # left through the open top so far
    integral: float = 0.0    # ∫ e dt
    correction: float = 0.0  # put in by the sources already acted upon
    pending: float = 0.0     # put in by the last substep's source, acting in the next advection

    @property
    def target(self) -> float:
        return self.initial - self.outflow

    def divergence(self, volume: float, dt: float) -> float:
        """The source c (1/s) of this substep's projection, given the volume of its new surface; books
        the last substep's source, which this volume includes, as done."""
        self.correction += self.pending
        self.pending = 0.0
        target = self.target
        if self.gain == 0.0 or not target > 0.0:
            return 0.0
        e = (volume - target) / target
        self.integral += e * dt
        k = self.gain
        c = -(k * e + 0.25 * k * k * self.integral)
        return float(np.clip(c, -MAX_STEP / dt, MAX_STEP / dt))

    def applied(self, c: float, water_cells_volume: float, dt: float) -> None:
        """The source c went into a projection over ``water_cells_volume`` m³ of water cells."""
        self.pending = c * water_cells_volume * dt

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array(float(getattr(self, k))) for k in STATE_KEYS}

    @classmethod
    def from_arrays(cls, gain: float, d: dict) -> VolumeControl:
        return cls(gain, **{k: float(d[k]) for k in STATE_KEYS})
