"""FLIP water (water/flip.py): the transfers against brute-force references, the surface built from the
particles, the particle density correction, and whole runs: water at rest, the dam break's volume
without the volume control, the bubbles' impulses, thread-count and resume bit-identity."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from bubblebatch.jit import set_threads
from bubblebatch.water import flip
from bubblebatch.water.levelset import initial_phi, sphere_sdf, water_volume
from bubblebatch.water.solver import WaterSettings, WaterSolver
from tests.water.frames import frame_stats


def _particles(shape=(6, 5, 4), dx=0.1, n=300, seed=0):
    rng = np.random.default_rng(seed)
    f = flip.FlipParticles(shape, np.zeros(3), dx, 1)
    f.positions = rng.random((n, 3)) * np.array(shape) * dx
    f.velocities = rng.normal(size=(n, 3))
    f._order = np.zeros(n, np.int64)
    return f


def _hat(g, f):
    return np.clip(1.0 - np.abs(g - f), 0.0, None)


def test_the_faces_take_the_hat_weighted_average_of_the_particles_velocities():
    f = _particles()
    f.surface(np.empty(f.shape), 0.0)  # bins the particles
    q = [np.empty((7, 5, 4)), np.empty((6, 6, 4)), np.empty((6, 5, 5))]
    f.to_grid(*q)
    g = f.positions / f.dx
    for axis, face in enumerate(q):
        idx = np.indices(face.shape).reshape(3, -1).T.astype(float)
        idx[:, [a for a in range(3) if a != axis]] += 0.5
        w = np.prod(_hat(g[None, :, :], idx[:, None, :]), axis=2)  # (faces, particles)
        ws = w.sum(axis=1)
        ref = np.where(ws > 0, (w * f.velocities[None, :, axis]).sum(axis=1) / np.where(ws > 0, ws, 1), 0.0)
        np.testing.assert_allclose(face.reshape(-1), ref, rtol=1e-12, atol=1e-12)


def test_the_blended_spheres_and_the_density_match_a_brute_force_sum():
    f = _particles(n=120, seed=3)
    raw = np.empty(f.shape)
    nx, ny, nz = f.shape
    f._bin()
    flip._blended_spheres(f.positions, f._starts, f._order, nx, ny, nz, 0.0, 0.0, 0.0, f.dx, flip.KERNEL_RADIUS,
                          flip.SURFACE_RADIUS * f.dx, 9.0, raw, f.density)
    c = (np.indices(f.shape).reshape(3, -1).T + 0.5) * f.dx
    d2 = ((c[:, None, :] - f.positions[None, :, :]) ** 2).sum(axis=2)
    k = np.clip(1.0 - d2 / (flip.KERNEL_RADIUS * f.dx) ** 2, 0.0, None) ** 3
    ks = k.sum(axis=1)
    xbar = (k @ f.positions) / np.where(ks > 0, ks, 1)[:, None]
    nearest = np.sqrt(d2.min(axis=1))
    reach = (flip.KERNEL_RADIUS + 1) * f.dx  # the nearest particle is looked for a cell beyond R
    union = np.where(nearest <= reach, nearest - flip.SURFACE_RADIUS * f.dx, 9.0)
    blend = np.linalg.norm(c - xbar, axis=1) - flip.SURFACE_RADIUS * f.dx
    ref = np.where(ks > 0, blend, np.minimum(union, 9.0))
    # beyond R the nearest particle is searched in the cells within two of the cell: a particle further
    # than 2 dx along an axis but within the reach diagonally is out of it, so compare where it is not
    near = ks > 0
    np.testing.assert_allclose(raw.reshape(-1)[near], ref[near], rtol=1e-12, atol=1e-12)
    assert (raw.reshape(-1)[~near] >= ref[~near] - 1e-12).all()
    hat = np.prod(_hat(f.positions[None, :, :] / f.dx, c[:, None, :] / f.dx), axis=2).sum(axis=1)
    np.testing.assert_allclose(f.density.reshape(-1), hat, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dx", [0.02, 0.01])
def test_the_seeded_particles_give_a_box_and_a_sphere_their_volume(dx):
    n = (int(0.4 / dx), int(0.5 / dx), int(0.16 / dx))
    box = initial_phi(n, np.zeros(3), dx, 1, boxes=[((0, 0, 0), (0.14, 0.22, 0.16))])
    sphere = sphere_sdf(n, np.zeros(3), dx, (0.2, 0.25, 0.08), 0.06)
    for phi, tol in ((box, 0.011), (sphere, 0.035)):
        f = flip.FlipParticles(n, np.zeros(3), dx, 1)
        f.seed_from(phi)
        assert water_volume(f.surface(np.empty(n), 6 * dx), dx) == pytest.approx(water_volume(phi, dx), rel=tol)
    f = flip.FlipParticles(n, np.zeros(3), dx, 1)
    f.seed_from(box)
    f._bin()
    assert (np.diff(f._starts)[(box < -dx).reshape(-1)] == flip.PER_CELL).all()  # one per octant


def test_the_transfers_keep_a_uniform_flow_and_pic_reads_the_grid():
    f = _particles(n=500, seed=5)
    f.velocities[:] = (0.3, -0.2, 0.1)
    f.surface(np.empty(f.shape), 0.0)
    q = [np.empty((7, 5, 4)), np.empty((6, 6, 4)), np.empty((6, 5, 5))]
    f.to_grid(*q)
    for a, face in enumerate(q):  # every face a particle reaches carries the flow
        assert np.allclose(face[face != 0.0], (0.3, -0.2, 0.1)[a])
    rng = np.random.default_rng(1)
    u, v, w = (rng.normal(size=s.shape) for s in q)
    zero = [np.zeros_like(s) for s in q]
    pic = flip.FlipParticles(f.shape, np.zeros(3), f.dx, 1, flip_ratio=0.0)
    pic.positions, pic.velocities = f.positions.copy(), f.velocities.copy()
    pic.from_grid(u, v, w, *zero)
    from bubblebatch.water.sampling import sample_mac
    np.testing.assert_allclose(pic.velocities, sample_mac(u, v, w, np.zeros(3), f.dx, f.positions), atol=1e-12)
    full = flip.FlipParticles(f.shape, np.zeros(3), f.dx, 1, flip_ratio=1.0)
    full.positions, full.velocities = f.positions.copy(), f.velocities.copy()
    full.from_grid(u, v, w, u, v, w)  # pure FLIP adds the change, whatever the grid holds
    np.testing.assert_allclose(full.velocities, f.velocities + sample_mac(u, v, w, np.zeros(3), f.dx, f.positions),
                               atol=1e-12)


def test_the_density_correction_contracts_spread_water_and_spreads_crowded_water():
    n, dx = (8, 8, 8), 0.1
    f = flip.FlipParticles(n, np.zeros(3), dx, 1)
    phi = np.full(n, -1.0)
    f.seed_from(phi)
    f.surface(np.empty(n), 0.0)
    rest = f.density_source(phi, 20.0)
    assert np.abs(rest).max() <= 0.1 * 20.0  # at rest density, walls included: only the seeding's scatter
    f.positions = np.concatenate([f.positions, f.positions[: len(f) // 8] + 1e-4])  # crowd the low cells
    f.velocities = np.zeros((len(f.positions), 3))
    f.surface(np.empty(n), 0.0)
    src = f.density_source(phi, 20.0)
    assert (src[0] > 0.2 * 20.0).all() and np.abs(src[-3:]).max() <= 0.1 * 20.0


def _tank(surface="flip", **kw):
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.16, 0.16, 0.08), dx=0.02, surface=surface, seed=2,
                      volume_gain=0.0, **kw)
    return WaterSolver.from_shapes(s, fill_level=0.09)


def test_water_at_rest_stays_at_rest_and_keeps_its_volume():
    """A tank 4.5 cells deep over 0.8 s: the surface the particles give is bumpy at a tenth of a cell, and
    the pressure's answer to those bumps stirs the water at about 2 cm/s (measured 1.2-3.1 cm/s; a plain
    level set's flat surface stays still); no particle drifts a third of a cell and the volume holds."""
    ws = _tank()
    v0 = ws.water_volume()
    x0 = ws.flip.positions.copy()
    for _ in range(200):
        ws.step(0.004)
    assert ws.last_stats()["max_speed"] < 0.04
    assert np.abs(ws.flip.positions - x0).max() < ws.settings.dx / 3
    assert ws.water_volume() == pytest.approx(v0, rel=0.01)


def _dam(dx, seconds, **kw):
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.4, 0.5, 0.16), dx=dx, seed=1, surface="flip", **kw)
    ws = WaterSolver.from_shapes(s, boxes=[((0, 0, 0), (0.14, 0.22, 0.16))])
    frames = [st["water_volume"] / st["volume_target"] for st in frame_stats(ws, seconds)]
    return ws, np.array(frames)


def test_flip_books_every_particle_that_leaves_and_keeps_a_coarse_dam_break_within_7_percent():
    """2 cm cells, 3 s, no volume control: the particles that leave through the open top are the outflow
    booked, to the last one; the surface they give stays within 7 % of what is left (measured 6.4 %, in a
    splash at 1 s: the column is 7 cells wide; 2.3 % at 1 cm)."""
    ws, frames = _dam(0.02, 3.0, volume_gain=0.0)
    n0 = WaterSolver.from_shapes(ws.settings, boxes=[((0, 0, 0), (0.14, 0.22, 0.16))]).flip.positions.shape[0]
    left = n0 - len(ws.flip)
    assert left > 0
    assert ws.last_stats()["volume_outflow"] == pytest.approx(left * ws.settings.dx**3 / flip.PER_CELL, rel=1e-12)
    assert np.abs(frames - 1.0).max() <= 0.07


@pytest.mark.slow
@pytest.mark.parametrize("open_top", [True, False])
def test_flip_alone_keeps_a_dam_break_at_1_cm_within_5_percent_over_3_s(open_top):
    ws, frames = _dam(0.01, 3.0, volume_gain=0.0, open_top=open_top)
    assert np.abs(frames - 1.0).max() <= 0.05


def test_the_bubbles_impulses_reach_the_particles_with_their_momentum():
    ws = _tank()
    m = ws.settings.density * ws.settings.dx**3 / flip.PER_CELL  # kg a particle
    p0 = ws.flip.velocities.sum(axis=0) * m
    impulse = np.array([[0.0, 2e-4, 1e-4]])
    ws.add_impulses(np.array([[0.08, 0.05, 0.04]]), impulse)
    dp = ws.flip.velocities.sum(axis=0) * m - p0
    np.testing.assert_allclose(dp, impulse[0], rtol=1e-9, atol=1e-15)
    assert np.abs(ws.v).max() > 0.0  # and the grid the bubbles read has it too


def test_flip_runs_are_the_same_bits_at_any_thread_count_and_after_a_resume():
    def run(threads, resume_at=None):
        set_threads(threads)
        try:
            s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.2, 0.2, 0.1), dx=0.02, surface="flip", seed=4)
            ws = WaterSolver.from_shapes(s, boxes=[((0, 0, 0), (0.08, 0.12, 0.1))])
            for i in range(30):
                if i == resume_at:
                    ws = WaterSolver.from_arrays(s, ws.to_arrays())
                ws.step(0.004)
            return ws.to_arrays()
        finally:
            set_threads(numba.config.NUMBA_NUM_THREADS)

    a, b, c = run(1), run(numba.config.NUMBA_NUM_THREADS), run(numba.config.NUMBA_NUM_THREADS, resume_at=13)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        np.testing.assert_array_equal(a[key], c[key], err_msg=key)
    assert len(a["flip_positions"]) > 0 and np.abs(a["flip_velocities"]).max() > 0.1


def test_no_particle_ends_inside_a_collider():
    """A column of water breaks onto a block standing on the floor: the particles flow round it."""
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.3, 0.2, 0.1), dx=0.02, surface="flip", seed=5)
    solid = np.zeros(s.shape, np.bool_)
    solid[8:11, 0:3, :] = True  # a block 6 cm wide and tall, 16 cm from the column's wall
    ws = WaterSolver.from_shapes(s, boxes=[((0, 0, 0), (0.1, 0.16, 0.1))], solid=solid)
    for _ in range(60):
        ws.step(ws.max_dt())
    ijk = (ws.flip.positions / s.dx).astype(np.int64)
    assert not solid[ijk[:, 0], ijk[:, 1], ijk[:, 2]].any()
    assert (ws.flip.positions[:, 0] > 0.22).any()  # and some got past it


@pytest.mark.xfail(strict=True, reason="open: FLIP's surface reads a sheet 19 % and a drop 11 % high as they spread "
                   "into a layer about 2 cells deep (films and splashes thinner than a cell; the particles "
                   "themselves are all there)")
@pytest.mark.parametrize("shape", ["sheet", "drop"])
def test_a_thin_sheet_and_a_drop_keep_their_volume_with_flip(shape):
    """tests/water/test_volume.py's sheet and drop (1 cm cells, control off) with FLIP: within 2 %."""
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.12, 0.2, 0.12), dx=0.01, volume_gain=0.0, seed=3,
                      surface="flip")
    if shape == "sheet":
        ws = WaterSolver.from_shapes(s, boxes=[((0.02, 0.1, 0.0), (0.1, 0.13, 0.12))])
    else:
        ws = WaterSolver.from_shapes(s, spheres=[((0.06, 0.14, 0.06), 0.04)])
    ratios, t = [], 0.0
    for k in range(1, 21):
        while t < 0.025 * k - 1e-12:
            dt = min(ws.max_dt(), 0.025 * k - t)
            ws.step(dt)
            t += dt
        st = ws.last_stats()
        ratios.append(st["water_volume"] / st["volume_target"])
    assert np.abs(np.array(ratios) - 1.0).max() <= 0.02
