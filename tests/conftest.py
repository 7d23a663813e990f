"""Shared fixtures: small shots written into tmp folders (fixtures are generated, never committed)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from .shots import TINY_SHOT


def write_shot(folder: Path, text: str = TINY_SHOT, name: str = "tiny.toml") -> Path:
    path = Path(folder) / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture
def tiny_shot(tmp_path) -> Path:
    return write_shot(tmp_path)


def packed_bubbles(cfg: dict, centres, diameters_mm) -> "SimState":
    """A state holding one packed bubble (emit.pack_bubble, at rest) per centre, with ids 0, 1, ..."""
    from bubblebatch.bubbles import emit
    from bubblebatch.model.particles import AirParticles
    from bubblebatch.model.state import Clock, SimState

    parts = []
    for i, (c, d) in enumerate(zip(centres, diameters_mm)):
        x, v, r, vol = emit.pack_bubble(c, d * 1e-3, [0, 0, 0], cfg["bubbles"]["particle_radius"],
                                        cfg["bubbles"]["min_particles"])
        parts.append((x, v, r, vol, np.full(len(x), i)))
    cat = lambda k: np.concatenate([p[k] for p in parts])  # noqa: E731
    n = len(cat(0))
    return SimState(Clock(0, 0.0), AirParticles({"x": cat(0), "v": cat(1), "radius": cat(2), "volume": cat(3),
                                                 "pid": np.arange(n), "bubble": cat(4), "birth": np.zeros(n)}),
                    next_pid=n, next_bubble=len(parts))


def advance(state, stage, seconds: float) -> None:
    """Run a bubble stage on its own for ``seconds`` (substeps of at most 1/240 s), the clock going on."""
    t = 0.0
    start = state.clock.time
    while t < seconds - 1e-12:
        stage.prepare(state)
        dt = min(stage.max_dt(state), seconds - t, 1 / 240)
        stage.step(state, dt)
        t += dt
        state.clock.substep += 1
        state.clock.time = start + t
