"""Per-bubble spring-dampers taken implicitly (bubblebatch.bubbles.springs): the closed-form update solves
its linear system, keeps each bubble's momentum, tends to the explicit update as dt -> 0, and lets the
Wellek shape matching of a 2 mm bubble (omega dt = 3.7 at 1 ms, past the explicit limit of 1.24) hold
its shape instead of ringing up (with the implicit pressure, as 1 ms is past eq. (3)'s explicit limit too)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bubblebatch.bubbles.emit import new_emitter_states
from bubblebatch.bubbles.springs import BubbleSprings
from bubblebatch.model.state import Clock, SimState
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import parse_shot_text
from bubblebatch.sim.plan import bubble_stage

from .test_implicit_pressure import SHOT as IMPLICIT_SHOT


def _springs(seed=0, n=60, nc=3):
    rng = np.random.default_rng(seed)
    comp = np.sort(rng.integers(0, nc, n))
    inertia = rng.uniform(1e-8, 3e-8, n)
    x = rng.normal(scale=1e-3, size=(n, 3)) * [1.0, 0.7, 1.2]
    w = np.bincount(comp, weights=inertia, minlength=nc)
    centre = np.stack([np.bincount(comp, weights=inertia * x[:, a], minlength=nc) for a in range(3)], 1) / w[:, None]
    return BubbleSprings(comp, inertia, x - centre[comp], rng.uniform(1e5, 1e7, nc), rng.uniform(1e2, 4e3, nc)), rng


def test_affine_part_is_an_inertia_orthogonal_projection_onto_symmetric_stretches():
    s, rng = _springs()
    u, w = rng.normal(size=(60, 3)), rng.normal(size=(60, 3))
    m = s.inertia[:, None]
    qu = s.affine(u)
    assert np.allclose(s.affine(qu), qu, rtol=1e-10, atol=1e-12)  # a projection
    assert np.isclose(np.sum(m * w * qu), np.sum(m * s.affine(w) * u), rtol=1e-10)  # M-symmetric
    sym = np.array([[1.0, 0.3, 0.0], [0.3, -0.5, 0.2], [0.0, 0.2, 0.1]])
    stretch = s.offset @ sym  # S d_i with S symmetric: kept whole
    assert np.allclose(s.affine(stretch), stretch, rtol=1e-10, atol=1e-14)
    shift = np.tile([1.0, -2.0, 0.5], (60, 1))  # a translation has no affine part
    assert np.abs(s.affine(shift)).max() < 1e-9


def test_update_solves_the_system_and_keeps_each_bubbles_momentum():
    s, rng = _springs()
    dv_e, v, dt = rng.normal(size=(60, 3)), rng.normal(size=(60, 3)), 2e-3
    dv = s.velocity_change(dv_e, v, dt)
    m = s.inertia[:, None]
    lhs = m * dv + m * s.factor(dt)[:, None] * s.affine(dv)  # (M + s M Q) dv
    rhs = m * dv_e - m * (dt * dt * s.k)[s.comp][:, None] * s.affine(v)
    assert np.allclose(lhs, rhs, rtol=1e-10, atol=1e-10 * np.abs(rhs).max())
    for c in range(3):
        sel = s.comp == c
        assert np.allclose((m[sel] * dv[sel]).sum(0), (m[sel] * dv_e[sel]).sum(0), rtol=1e-10, atol=1e-20)


def test_small_step_gives_the_explicit_update():
    """dv - dv_explicit = O(dt^2) (from s and dt^2 k P v): relative to the update, O(dt)."""
    s, rng = _springs(1)
    v = 0.01 * rng.normal(size=(60, 3))   # m/s
    accel = 100.0 * rng.normal(size=(60, 3))  # m/s^2
    rel = []
    for dt in (1e-7, 1e-6):
        dv_e = dt * accel
        rel.append(np.abs(s.velocity_change(dv_e, v, dt) - dv_e).max() / np.abs(dv_e).max())
    assert rel[0] < 2e-3 and 8 < rel[1] / rel[0] < 12, rel


SHOT = IMPLICIT_SHOT.replace("diameter_mm = 4.0", "diameter_mm = 2.0")  # one 2 mm bubble in still water


def test_a_2mm_bubble_holds_the_wellek_shape_at_a_1ms_substep():
    from bubblebatch.bubbles import clusters
    from bubblebatch.bubbles.shape import wellek_aspect

    shot = parse_shot_text(SHOT, Path("springs.toml"), ["bubbles.pressure=implicit"])  # 1 ms: past eq. (3)'s limit too
    cfg = shot.cfg
    state = SimState(Clock(0, 0.0), emitters=new_emitter_states(0, 1))
    stage = bubble_stage(cfg, StillWater(1, 0.115, []))
    aspects, dt = [], 1e-3
    for step in range(300):
        stage.prepare(state)
        stage.step(state, dt)
        if stage.bubble_count:
            stage.emitters = []
        state.clock.substep, state.clock.time = step + 1, (step + 1) * dt
        p = state.particles
        if step >= 200:
            comp = np.zeros(len(p), np.int64)
            m = clusters.moments(comp, 1, p.x, p.v, p.volume)
            axes, _ = clusters.principal_axes(comp, 1, p.x, p.volume, m.centre)
            aspects.append(axes[0, 0] / axes[0, 2])
    assert np.isfinite(state.particles.v).all() and stage.bubble_count == 1
    w = cfg["water"]
    eo = (w["density"] - w["air_density"]) * w["gravity"] * 2e-3 ** 2 / w["surface_tension"]
    assert abs(np.mean(aspects) - float(wellek_aspect(eo))) < 0.08


def test_only_bubbles_past_the_explicit_limit_are_taken_implicitly():
    from bubblebatch.bubbles.springs import EXPLICIT_LIMIT

    s, rng = _springs()
    omega = np.sqrt(s.k)
    dt = EXPLICIT_LIMIT / np.median(omega)  # between the softest and the stiffest bubble's limit
    part = s.beyond_explicit(dt)
    assert np.array_equal(part.k > 0, omega * dt > EXPLICIT_LIMIT) and 0 < (part.k > 0).sum() < 3
    assert s.beyond_explicit(0.5 * EXPLICIT_LIMIT / omega.max()) is None
    dv_e, v = rng.normal(size=(60, 3)), rng.normal(size=(60, 3))
    soft = np.isin(s.comp, np.flatnonzero(part.k == 0))
    assert np.array_equal(part.velocity_change(dv_e, v, dt)[soft], dv_e[soft])  # left explicit
