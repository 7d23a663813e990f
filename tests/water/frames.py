"""Stepping a water solver frame by frame, as the run loop does (substeps of at most max_dt that end
on each frame's time)."""

from __future__ import annotations


def frame_stats(ws, seconds: float, fps: float = 24.0):
    """Step the WaterSolver ``ws`` through ``seconds`` of frames at ``fps``; yields each frame's
    ``last_stats()``."""
    t = 0.0
    for f in range(1, int(round(seconds * fps)) + 1):
        while t < f / fps - 1e-12:
            dt = min(ws.max_dt(), f / fps - t)
            ws.step(dt)
            t += dt
        yield ws.last_stats()
