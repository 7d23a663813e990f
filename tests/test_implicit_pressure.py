"""The implicit pressure (bubbles.pressure = "implicit", bubblebatch.bubbles.implicit_pressure): its pair
stiffness against finite differences of eq. (3) + cohesion, its limits (the explicit update as dt -> 0,
momentum kept, thread-count independence), and what it is for: a bubble that the paper's explicit
step tears apart at a 2 ms substep stays whole and at rest, and rising bubbles keep their speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bubblebatch.bubbles import implicit_pressure as ip
from bubblebatch.bubbles import neighbours, sph
from bubblebatch.bubbles.emit import lattice_ball, new_emitter_states
from bubblebatch.model.state import Clock, SimState
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import parse_shot_text
from bubblebatch.sim.plan import bubble_stage

K, COHESION, RHO_AIR = 500.0, 1.0, 1.2
R = 5e-4  # particle radius, m
H = 4 * R


def _cloud(jitter=0.15, seed=0):
    """A 4 mm lattice bubble of 0.5 mm particles, jittered; positions, mass, support, CSR rows, density."""
    x = lattice_ball(2e-3, 2 * R)
    x = x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * 2 * R
    n = len(x)
    mass = np.full(n, RHO_AIR * (2 * R) ** 3)
    support = np.full(n, H)
    nb = neighbours.find_neighbours(x, support, mass=mass)
    return x, mass, support, nb.offsets, nb.indices, nb.density


def _internal_force(x, mass, rho, support, offsets, indices):
    return sph.pressure_cohesion_force(x, mass, rho, support, offsets, indices, K, COHESION, RHO_AIR)


def test_pair_stiffness_is_the_restoring_part_of_the_finite_difference_derivative():
    mass = np.full(2, RHO_AIR * (2 * R) ** 3)
    rho = np.full(2, 1.3 * RHO_AIR)  # held fixed: J is the stiffness at fixed volumes and pressures
    support = np.full(2, H)
    offsets, indices = np.array([0, 1, 2]), np.array([1, 0])
    c_scale = sph.cohesion_scale(COHESION, K, RHO_AIR)
    seen_clamped = seen_free = 0
    for r in np.linspace(0.3 * H, 0.95 * H, 27):
        def phi(d):  # the pair force on particle 0 along e = (x0 - x1)/|x0 - x1|
            x = np.array([[d, 0.0, 0.0], [0.0, 0.0, 0.0]])
            return _internal_force(x, mass, rho, support, offsets, indices)[0, 0]

        step = 1e-7 * H
        dphi = (phi(r + step) - phi(r - step)) / (2 * step)
        x = np.array([[r, 0.0, 0.0], [0.0, 0.0, 0.0]])
        f, e, coef = ip.pair_forces_and_stiffness(x, mass, rho, support, offsets, indices, K, c_scale)
        assert np.array_equal(f, _internal_force(x, mass, rho, support, offsets, indices))  # the same pass's force
        kt, kr = coef[0, 0], coef[0, 0] + coef[0, 1]
        scale = abs(dphi) + abs(phi(r) / r)
        assert np.allclose(e[0], [1.0, 0.0, 0.0]) and np.allclose(e[1], [-1.0, 0.0, 0.0])
        assert abs(kr - min(dphi, 0.0)) <= 1e-5 * scale
        assert abs(kt - min(phi(r) / r, 0.0)) <= 1e-9 * scale
        assert np.array_equal(coef[0], coef[1])  # one block for both particles of the pair
        seen_clamped += (dphi > 0) or (phi(r) > 0)
        seen_free += (dphi < 0) and (phi(r) < 0)
    assert seen_clamped and seen_free  # the sweep crosses both regimes


def test_jacobian_is_symmetric_negative_semidefinite_and_sums_to_zero():
    x, mass, support, o, ix, rho = _cloud()
    _, jac = ip.InternalJacobian.with_force(x, mass, rho, support, o, ix, K, sph.cohesion_scale(COHESION, K, RHO_AIR))
    rng = np.random.default_rng(1)
    u, w = rng.normal(size=x.shape), rng.normal(size=x.shape)
    ju, jw = jac(u), jac(w)
    scale = np.abs(ju).sum()
    assert abs(np.sum(w * ju) - np.sum(u * jw)) <= 1e-12 * scale * np.abs(w).max()
    assert np.sum(u * ju) < 0
    assert np.abs(ju.sum(0)).max() <= 1e-12 * scale


def test_the_preconditioner_inverts_each_particles_diagonal_block():
    x, mass, support, o, ix, rho = _cloud()
    _, jac = ip.InternalJacobian.with_force(x, mass, rho, support, o, ix, K, sph.cohesion_scale(COHESION, K, RHO_AIR))
    m, dt = np.full(len(x), 5e-7), 2e-3
    blocks = jac.preconditioner(m, dt)
    for i in (0, len(x) // 2, len(x) - 1):
        d = np.empty((3, 3))
        for a in range(3):  # column a of D_i: (J u)_i for u = the unit vector a at particle i alone
            u = np.zeros_like(x)
            u[i, a] = 1.0
            d[:, a] = jac(u)[i]
        block = m[i] * np.eye(3) - dt * dt * d
        assert np.allclose(blocks[i] @ block, np.eye(3), atol=1e-10)
        assert np.all(np.linalg.eigvalsh(block) > 0)


def test_small_step_gives_the_explicit_update_and_momentum_is_kept():
    x, mass, support, o, ix, rho = _cloud()
    f0 = _internal_force(x, mass, rho, support, o, ix)
    inertia = (RHO_AIR + 0.5 * 998.2) * mass / RHO_AIR
    v = np.random.default_rng(2).normal(scale=0.01, size=x.shape)
    _, jac = ip.InternalJacobian.with_force(x, mass, rho, support, o, ix, K, sph.cohesion_scale(COHESION, K, RHO_AIR))
    rel = []
    for dt in (1e-6, 1e-5):  # dv - dt F / M = O(dt^2): relative to the update, O(dt)
        explicit = dt * f0 / inertia[:, None]
        dv, how = ip.velocity_change(jac, explicit, inertia, v, dt, 1e-10, 200)
        rel.append(np.abs(dv - explicit).max() / np.abs(explicit).max())
    assert rel[0] < 1e-4 and 8 < rel[1] / rel[0] < 12, rel
    dt = 3e-3  # past the explicit limit
    dv, how = ip.velocity_change(jac, dt * f0 / inertia[:, None], inertia, v, dt, 1e-10, 200)
    assert how.residual <= 1e-10
    impulse = inertia[:, None] * dv
    assert np.abs(impulse.sum(0)).max() <= 1e-9 * np.abs(impulse).sum()


def test_same_bits_serial_and_threaded():
    x, mass, support, o, ix, rho = _cloud()
    c = sph.cohesion_scale(COHESION, K, RHO_AIR)
    f1, e1, c1 = ip.pair_forces_and_stiffness(x, mass, rho, support, o, ix, K, c, parallel=False)
    f2, e2, c2 = ip.pair_forces_and_stiffness(x, mass, rho, support, o, ix, K, c, parallel=True)
    u = np.random.default_rng(3).normal(size=x.shape)
    assert np.array_equal(f1, f2) and np.array_equal(e1, e2) and np.array_equal(c1, c2)
    assert np.array_equal(f1, _internal_force(x, mass, rho, support, o, ix))
    m = np.linspace(1.0, 2.0, len(x)) * 1e-6
    p1 = ip.block_preconditioner(e1, c1, o, m, 1e-6, parallel=False)
    assert np.array_equal(p1, ip.block_preconditioner(e1, c1, o, m, 1e-6, parallel=True))
    ju = ip.jacobian_product(u, ip._NO_MASS, 1.0, e1, c1, o, ix, parallel=False)
    assert np.array_equal(ju, ip.jacobian_product(u, ip._NO_MASS, 1.0, e1, c1, o, ix, parallel=True))
    for parallel in (False, True):  # the operator's product M u - dt^2 J u in one pass: numpy's bits
        assert np.array_equal(ip.jacobian_product(u, m, -1e-6, e1, c1, o, ix, parallel=parallel),
                              m[:, None] * u - 1e-6 * ju)


SHOT = """
[domain]
min = [0.0, 0.0, 0.0]
max = [0.03, 0.12, 0.03]
voxel_size = 0.005
[water]
fill_level = 0.115
[[emitters]]
type = "point"
position = [0.015, 0.01, 0.015]
rate = 1000.0
diameter_mm = 4.0
"""


def _run(overrides, dt, seconds, average_from=None):
    """One 4 mm bubble at fixed substeps of dt (the emitter stops once it is out); also its mean rise speed
    from ``average_from`` seconds on."""
    shot = parse_shot_text(SHOT, Path("implicit.toml"), overrides)
    state = SimState(Clock(0, 0.0), emitters=new_emitter_states(0, 1))
    stage = bubble_stage(shot.cfg, StillWater(1, 0.115, []))
    t, steps, rise = 0.0, 0, []
    while t < seconds - 1e-12:
        stage.prepare(state)
        stage.step(state, dt)
        if stage.bubble_count:
            stage.emitters = []
        t += dt
        steps += 1
        state.clock.substep, state.clock.time = steps, t
        if not np.isfinite(state.particles.v).all():
            break
        if average_from is not None and t >= average_from:
            rise.append(float(state.particles.v[:, 1].mean()))
    return state, stage, (float(np.mean(rise)) if rise else None)


@pytest.mark.parametrize("mode", ["paper", "implicit"])
def test_a_resting_bubble_at_a_2ms_substep(mode):
    state, stage, _ = _run(["water.gravity=0", f"bubbles.pressure={mode}", 'bubbles.shape="paper"'], 2e-3, 0.2)
    p = state.particles
    internal = np.sqrt(((p.v - p.v.mean(0)) ** 2).sum(1)).max() if np.isfinite(p.v).all() else np.inf
    if mode == "paper":  # past the explicit limit: the bubble rings up and sheds particles
        assert internal > 0.05 or len(p) < 32 or stage.bubble_count > 1
    else:
        assert len(p) == 32 and stage.bubble_count == 1
        assert internal < 0.01  # m/s


@pytest.mark.xfail(strict=True, reason="known limit: it breaks into ~15 pieces within 10 ms (whole at 1 ms, or with "
                   "cohesion 0.5); likely cause: backward Euler softens the restoring stiffness it takes "
                   "(k / (1 + dt^2 k / m)) while the pairs' destabilising part (cohesion past its peak) stays explicit. "
                   "The Wellek shape's implicit springs hold such bubbles; the paper's shape defaults to the paper's "
                   "pressure")
def test_a_resting_3mm_bubble_of_the_papers_shape_stays_whole_at_a_2ms_substep():
    shot = parse_shot_text(SHOT.replace('diameter_mm = 4.0', 'diameter_mm = 3.0'), Path("implicit.toml"),
                           ["water.gravity=0", "bubbles.pressure=implicit", 'bubbles.shape="paper"',
                            "bubbles.implicit_tolerance=1e-4"])
    state = SimState(Clock(0, 0.0), emitters=new_emitter_states(0, 1))
    stage = bubble_stage(shot.cfg, StillWater(1, 0.115, []))
    for k in range(50):
        stage.prepare(state)
        stage.step(state, 2e-3)
        if stage.bubble_count:
            stage.emitters = []
        state.clock.substep, state.clock.time = k + 1, (k + 1) * 2e-3
    assert stage.bubble_count == 1


def test_rise_speed_at_a_large_substep_matches_the_paper_step():
    """With the paper's drag (eqs. 7-8) the speed depends on the bubble's shape and its upper surface."""
    speeds = {}
    for mode, dt in [("paper", 2.5e-4), ("implicit", 1e-3)]:
        _, _, speeds[mode] = _run([f"bubbles.pressure={mode}", "bubbles.drag=paper", 'bubbles.shape="paper"'], dt,
                                  0.3, average_from=0.15)
    assert speeds["paper"] > 0.25  # risen to about its terminal speed
    assert abs(speeds["implicit"] / speeds["paper"] - 1) < 0.03, speeds
