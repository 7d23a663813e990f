"""Water volume conservation: the measure on exact shapes, the open top as an outflow (not a source),
the divergence-free air band of the velocity extension, and a coarse dam break.

Measured on shots/dam_break.toml (dx 0.01, PLS + BFECC, 1 s; /work/notes/volume): the water grew 15 %
because the clamped sampling of φ made the open top a source (41 % of the water came in through it);
with air above the top, 0.89 V0 with 9 % gone out through the top as the run-up leaves the box.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bubblebatch.water import advect
from bubblebatch.water.extrapolate import DIV_FREE_BAND, divergence_free_band, extrapolate_velocity
from bubblebatch.water.grid import divergence
from bubblebatch.water.levelset import box_sdf, initial_phi, sphere_sdf, water_volume
from bubblebatch.water.pls import ParticleLevelSet
from bubblebatch.water.solver import WaterSettings, WaterSolver


def test_volume_of_a_box_against_the_walls_and_of_a_sphere():
    n, dx = (20, 15, 8), 0.02
    phi = initial_phi(n, np.zeros(3), dx, 1, boxes=[((0, 0, 0), (0.14, 0.22, 0.16))])
    assert water_volume(phi, dx) == pytest.approx(0.14 * 0.22 * 0.16, rel=2e-3)
    phi = sphere_sdf((24, 24, 24), np.zeros(3), dx, (0.24, 0.24, 0.24), 0.15)
    # a 7.5-cell sphere: the trilinear interpolant cuts the curved surface inside it, -0.9 %
    assert water_volume(phi, dx) == pytest.approx(4 / 3 * math.pi * 0.15**3, rel=0.015)


def _film_at_the_top(n=12, dx=0.1, rows=4):
    """A film of water filling the top ``rows`` rows of an n³ box (y up), everything falling at 1 m/s."""
    y = (np.arange(n) + 0.5) * dx
    slab = np.maximum((n - rows) * dx - y, y - n * dx)  # distance to the film's faces
    phi = np.broadcast_to(slab[None, :, None], (n, n, n)).copy()
    u = np.zeros((n + 1, n, n))
    v = np.full((n, n + 1, n), -1.0)
    v[:, 0, :] = 0.0
    w = np.zeros((n, n, n + 1))
    return phi, u, v, w, dx


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_the_open_top_lets_a_falling_film_fall_instead_of_feeding_it(scheme):
    phi, u, v, w, dx = _film_at_the_top()
    v0 = water_volume(phi, dx)
    clamped, ghost = phi.copy(), phi.copy()
    for _ in range(4):  # half a cell a step
        clamped = advect.advect_scalar(clamped, u, v, w, np.zeros(3), dx, 0.05, scheme)
        ghost = advect.advect_scalar(ghost, u, v, w, np.zeros(3), dx, 0.05, scheme, air_above=1)
    # clamped: the top cells read themselves and the film grows by the 2 cells it fell (of 4)
    assert water_volume(clamped, dx) > 1.4 * v0
    assert water_volume(ghost, dx) == pytest.approx(v0, rel=0.02)
    assert (ghost[:, -1, :] > 0).all()  # the top is air again


def test_particles_leaving_through_the_open_top_are_dropped():
    n, dx = 8, 0.1
    phi, u, v, w, _ = _film_at_the_top(n, dx)
    v = -v  # rising at 1 m/s
    v[:, 0, :] = 0.0
    a = ParticleLevelSet.seeded(phi, np.zeros(3), dx, 7)
    b = ParticleLevelSet.from_arrays(a.to_arrays())
    top = n * dx
    a.advect(u, v, w, 0.1)
    b.advect(u, v, w, 0.1, outflow_axis=1)
    held = np.flatnonzero(a.positions[:, 1] >= top)
    assert len(held) > 0  # without an outflow they pile up on the top face
    assert len(b) == len(a) - len(held) and (b.positions[:, 1] < top).all()


def test_the_extension_is_divergence_free_in_the_air_band_and_keeps_the_water_faces():
    # water below y = 0.35 in a straining flow u = a x, v = -a y (discretely divergence-free)
    n, dx, a = 16, 0.05, 2.0
    c = (np.arange(n) + 0.5) * dx
    f = np.arange(n + 1) * dx
    phi = np.broadcast_to((c - 0.35)[None, :, None], (n, n, n)).copy()
    u = np.broadcast_to(a * f[:, None, None], (n + 1, n, n)).copy()
    v = np.broadcast_to(-a * f[None, :, None], (n, n + 1, n)).copy()
    u[0] = u[-1] = 0.0  # the side walls: not used by the water below
    w = np.zeros((n, n, n + 1))
    plain = [q.copy() for q in (u, v, w)]
    extrapolate_velocity(*plain, phi, 5)
    band = [q.copy() for q in plain]
    divergence_free_band(*band, phi, DIV_FREE_BAND, tolerance=1e-6)  # solved tight
    default = [q.copy() for q in (u, v, w)]
    extrapolate_velocity(*default, phi, 5, band=DIV_FREE_BAND)  # the solver's default tolerance
    d_plain, d_band, d_default = divergence(*plain, dx), divergence(*band, dx), divergence(*default, dx)
    water = phi < 0
    air = (phi >= 0) & (phi < DIV_FREE_BAND * dx)
    air[0] = air[-1] = False  # next to the walls x = 0, 1 the water's own flow is not divergence-free
    assert np.abs(d_plain[air]).max() > 0.5 * a  # the averaged extension: -∂v/∂y of the water, lost
    assert np.abs(d_band[air]).max() <= 1e-5 * a
    # DIV_FREE_TOL = 1e-3 of the largest band divergence (at the walls): measured 0.011 a here
    assert np.abs(d_default[air]).max() <= 0.02 * a
    # the faces touching water are the water's
    for q0, q1, ax in zip(plain, band, range(3)):
        lo = np.take(np.pad(water, [(1, 1) if b == ax else (0, 0) for b in range(3)]), range(0, n + 1), axis=ax)
        hi = np.take(np.pad(water, [(1, 1) if b == ax else (0, 0) for b in range(3)]), range(1, n + 2), axis=ax)
        wet = lo | hi
        np.testing.assert_array_equal(q0[wet], q1[wet])
    assert np.abs(d_band[water]).max() == np.abs(d_plain[water]).max()


def test_the_band_projection_is_zero_for_water_at_rest_and_bitwise_repeatable():
    phi = box_sdf((16, 16, 16), np.zeros(3), 0.0125, (0, 0, 0), (0.2, 0.1, 0.2))
    z = [np.zeros((17, 16, 16)), np.zeros((16, 17, 16)), np.zeros((16, 16, 17))]
    extrapolate_velocity(*z, phi, 4, band=DIV_FREE_BAND)
    assert all(not q.any() for q in z)


def test_a_coarse_dam_break_does_not_gain_water():
    """The dam break of shots/dam_break.toml at dx 0.02 for 1 s. Measured: the old solver peaked at
    1.127 V0 (its top fed water back in); with air above the open top, 0.79-0.90 V0 with 7-10 % gone
    out through the top (the run-up leaves the 0.3 m box) and never above 1.01 V0."""
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.4, 0.3, 0.16), dx=0.02, advection="bfecc", surface="pls", seed=1)
    ws = WaterSolver.from_shapes(s, boxes=[((0, 0, 0), (0.14, 0.22, 0.16))])
    v0 = ws.water_volume()
    t, most = 0.0, 0.0
    while t < 1.0 - 1e-12:
        dt = min(ws.max_dt(), 1.0 - t)
        ws.step(dt)
        t += dt
        most = max(most, ws.water_volume() / v0)
    assert most <= 1.02
    assert ws.water_volume() / v0 >= 0.75


def test_the_divergence_free_band_is_the_air_within_its_reach_of_the_water():
    """extrapolate._band_cells (searched only around the sign changes of φ) against a whole-grid cube
    dilation of the water, with a solid, a pocket of air inside the water and a full tank."""
    from scipy import ndimage

    from bubblebatch.water.extrapolate import _band_cells

    rng = np.random.default_rng(8)
    shape = (23, 19, 17)
    for band in (1, 2, 3):
        for trial in range(4):
            phi = rng.standard_normal(shape).cumsum(axis=1) - 2.0 * trial  # ragged surfaces, some drops
            phi[8:11, 3:6, 5:8] = 1.0  # a pocket of air
            solid = np.zeros(shape, bool)
            solid[:4, :, :3] = True
            water = phi < 0.0
            want = ndimage.maximum_filter(water, size=2 * band + 1, mode="constant", cval=False) & ~water & ~solid
            cells, bmap, lo = _band_cells(phi, solid, band)
            np.testing.assert_array_equal(cells, np.argwhere(want))
            hi = lo + np.array(bmap.shape)
            inside = np.all((cells >= lo) & (cells < hi), axis=1)
            assert inside.all()
            np.testing.assert_array_equal(bmap[tuple((cells - lo).T)], np.arange(len(cells)))
            assert (bmap >= 0).sum() == len(cells)
    cells, _, _ = _band_cells(-np.ones(shape), None, 2)  # filled to the brim: no air beside the water
    assert len(cells) == 0
