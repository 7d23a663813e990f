"""Stability: random parameter sets never produce NaN/Inf and keep speeds bounded; a 10 000 bubbles/s
emitter stays stable by substepping."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bubblebatch.bubbles.emit import new_emitter_states
from bubblebatch.sim.plan import bubble_stage
from bubblebatch.model.state import Clock, SimState
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import parse_shot_text

SHOT = """
[domain]
min = [0.0, 0.0, 0.0]
max = [0.03, 0.06, 0.03]
voxel_size = 0.005
[water]
fill_level = 0.05
[[emitters]]
type = "box"
min = [0.005, 0.005, 0.005]
max = [0.025, 0.015, 0.025]
"""


def run(overrides, seconds, seed=0):
    shot = parse_shot_text(SHOT, Path("/tmp/stab.toml"), overrides)
    cfg = shot.cfg
    state = SimState(Clock(0, 0.0), emitters=new_emitter_states(seed, 1))
    stage = bubble_stage(cfg, StillWater(1, 0.05, []))
    t, steps, v_max = 0.0, 0, 0.0
    while t < seconds:
        stage.prepare(state)
        dt = min(stage.max_dt(state), seconds - t, 1 / 100)
        assert dt > 1e-9, "substep collapsed"
        stage.step(state, dt)
        t += dt
        steps += 1
        state.clock.substep += 1
        state.clock.time = t
        p = state.particles
        assert np.isfinite(p.x).all() and np.isfinite(p.v).all()
        if len(p):
            v_max = max(v_max, float(np.abs(p.v).max()))
    return state, steps, v_max


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(rate=st.floats(10, 2000), diameter=st.floats(1.0, 8.0), k=st.floats(50, 2000),
       eps=st.sampled_from([0.0, 5.0, 50.0]), cohesion=st.floats(0.0, 2.0), viscosity=st.floats(0, 1000),
       drag=st.sampled_from(["calibrated", "paper"]), eta=st.floats(1e8, 1e10),
       where=st.sampled_from(["upper_surface", "all_particles"]))
def test_random_parameters_never_blow_up(rate, diameter, k, eps, cohesion, viscosity, drag, eta, where):
    state, steps, v_max = run([f"emitters[0].rate={rate}", f"emitters[0].diameter_mm={diameter}",
                               f"bubbles.pressure_k={k}", f"bubbles.vorticity={eps}",
                               f"bubbles.cohesion={cohesion}", f"bubbles.viscosity={viscosity}",
                               f'bubbles.drag="{drag}"', f"bubbles.drag_eta={eta}",
                               f'bubbles.drag_distribution="{where}"'], 0.03)
    assert v_max < 5.0, v_max  # bubbles rise at ~0.3 m/s; nothing may fly off


def test_an_emitter_at_ten_thousand_bubbles_a_second_is_stable_by_substepping():
    state, steps, v_max = run(["emitters[0].rate=10000", "emitters[0].diameter_mm=1.5"], 0.02)
    c = state.counters
    assert c.emitted_bubbles > 50  # room permitting; the rest stays owed, never lost
    assert c.emitted_particles == len(state.particles) + c.burst_particles
    assert steps > 4 and v_max < 5.0
