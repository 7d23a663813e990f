"""The control's time window: when a target or a curve acts, with smooth ramps in and out."""

from __future__ import annotations

import math
from dataclasses import dataclass


def smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class Window:
    """The control's weight over time (s): 0 before ``t_on``, a smoothstep up over ``ramp_in``, 1 until
    ``t_off``, a smoothstep down over ``ramp_out``, and exactly 0 from ``t_off + ramp_out`` on."""

    t_on: float
    t_off: float
    ramp_in: float
    ramp_out: float

    def weight(self, t: float) -> float:
        if t < self.t_on or t >= self.t_off + self.ramp_out:
            return 0.0
        w = 1.0 if self.ramp_in <= 0 else smoothstep((t - self.t_on) / self.ramp_in)
        if t > self.t_off:
            w *= 1.0 - smoothstep((t - self.t_off) / self.ramp_out)
        return w

    @property
    def t_release(self) -> float:
        """From this time on the control is exactly zero."""
        return self.t_off + self.ramp_out


def window_for(spec: dict, shot: dict) -> Window:
    """A target's or curve's window from its frames: frame f is computed over the times
    ((f - 1 - frame_start) / fps, (f - frame_start) / fps], as an emitter's frames are. Without a
    frame_end the control holds to the end of the run, however far it is resumed."""
    fps, f0 = shot["fps"], shot["frame_start"]
    start = spec["frame_start"] if spec.get("frame_start") is not None else f0
    t_off = (spec["frame_end"] - f0) / fps if spec.get("frame_end") is not None else math.inf
    return Window(max(0.0, (start - 1 - f0) / fps), t_off, spec.get("ramp_in", 0.0) / fps,
                  spec.get("ramp_out", 0.0) / fps)
