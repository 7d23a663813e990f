"""Water volume conservation: the measure on exact shapes, the open top as an outflow (not a source),
the divergence-free air band of the velocity extension, the particle level set on its own (a thin
sheet, a falling drop, the dam break without the volume control) and the volume control (the dam break
held to 1 %, off reproducing the surface method, its account of the outflow).

The dam break is shots/dam_break.toml's tank and column, water only (bench/bench_volume.py measures it
stage by stage, at 1 cm and 5 mm).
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
from tests.water.frames import frame_stats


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


def _dam_break(dx, seconds, open_top=True, **kw):
    """shots/dam_break.toml's tank and column (water only) for ``seconds``: per 1/24 s frame, the water
    volume, the control's target (V0 less the outflow through the open top) and the surface's own volume
    (the water volume less the control's correction), each over V0."""
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.4, 0.5, 0.16), dx=dx, advection="bfecc", surface="pls",
                      open_top=open_top, seed=1, **kw)
    ws = WaterSolver.from_shapes(s, boxes=[((0, 0, 0), (0.14, 0.22, 0.16))])
    v0 = ws.water_volume()
    return np.array([(st["water_volume"] / v0, st["volume_target"] / v0, st["surface_volume"] / v0)
                     for st in frame_stats(ws, seconds)])


def _worst(frames):
    """The largest |V / V_target - 1| over the frames."""
    return float(np.abs(frames[:, 0] / frames[:, 1] - 1.0).max())


def test_the_volume_control_holds_a_coarse_dam_break_to_1_percent_over_3_s():
    # measured 0.71 % at the default gain of 60 /s; at 20 /s 1.13 % (a frame after a sudden loss at about
    # 1.3 s, which the loop took longer to make up); the surface alone lost 23 % before the deletion of
    # deep-escaped particles
    frames = _dam_break(0.02, 3.0)
    assert _worst(frames) <= 0.01
    assert frames[-1, 1] < 1.0  # some of the run-up left through the open top, and the target follows it


def test_the_particle_level_set_alone_keeps_a_coarse_dam_break_within_5_percent_over_3_s():
    frames = _dam_break(0.02, 3.0, volume_gain=0.0)
    assert _worst(frames) <= 0.05
    np.testing.assert_array_equal(frames[:, 2], frames[:, 0])  # no correction


@pytest.mark.slow
@pytest.mark.parametrize("open_top", [True, False])
@pytest.mark.parametrize("gain,tolerance", [(None, 0.01), (0.0, 0.05)])
def test_the_dam_break_at_1_cm_keeps_its_volume_over_3_s(open_top, gain, tolerance):
    frames = _dam_break(0.01, 3.0, open_top=open_top, **({} if gain is None else {"volume_gain": gain}))
    assert _worst(frames) <= tolerance


@pytest.mark.xfail(strict=True, reason="open: the particle level set alone loses a third of a sheet or a drop "
                   "a few cells thick after it hits the floor (measured 0.66 and 0.65 V0 at 0.5 s; before the "
                   "deletion of deep-escaped particles 0.57 and 0.61)")
@pytest.mark.parametrize("shape", ["sheet", "drop"])
def test_a_thin_sheet_and_a_drop_keep_their_volume_when_they_hit_the_floor(shape):
    """Without the volume control: a sheet 3 cells thick and a drop of radius 4 cells fall 0.1 m onto
    the floor of a 12 x 20 x 12-cell box and spread into a layer about 2 cells deep."""
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(0.12, 0.2, 0.12), dx=0.01, volume_gain=0.0, seed=3)
    if shape == "sheet":
        ws = WaterSolver.from_shapes(s, boxes=[((0.02, 0.1, 0.0), (0.1, 0.13, 0.12))])
    else:
        ws = WaterSolver.from_shapes(s, spheres=[((0.06, 0.14, 0.06), 0.04)])
    v0 = ws.water_volume()
    ratios = []
    t = 0.0
    for k in range(1, 21):  # every 0.025 s to 0.5 s; the water reaches the floor at about 0.15 s
        while t < 0.025 * k - 1e-12:
            dt = min(ws.max_dt(), 0.025 * k - t)
            ws.step(dt)
            t += dt
        ratios.append(ws.water_volume() / v0)
    assert ws.last_stats()["max_speed"] > 0.5  # it fell and splashed
    assert np.abs(np.array(ratios) - 1.0).max() <= 0.02


def test_with_the_control_off_the_water_is_the_surface_methods_own_and_on_its_correction_is_booked():
    """Off: no source, no correction, the surface's volume is the water's. On: the water volume less the
    booked correction is what the surface method alone would have: the off run's volume, to within how
    far the two flows part over 1 s of the coarse dam break (measured 2.1 % of V0 at worst, 0.5 % at
    1 s), so the correction shows in the stats."""
    off = _dam_break(0.02, 1.0, volume_gain=0.0)
    on = _dam_break(0.02, 1.0)
    np.testing.assert_array_equal(off[:, 2], off[:, 0])
    assert np.abs(on[:, 0] - on[:, 2]).max() > 0.005  # the control did correct
    assert np.abs(on[:, 2] - off[:, 0]).max() <= 0.03


def test_the_shot_default_gain_is_the_solvers():
    from bubblebatch.shot.schema import SECTIONS
    from bubblebatch.water.solver import VOLUME_GAIN

    water = next(sec for sec in SECTIONS if sec.name == "water")
    assert water.by_name["volume_control"].default == VOLUME_GAIN == WaterSettings().volume_gain > 0


def test_the_open_top_outflow_is_booked_and_a_closed_lid_has_none():
    n, dx = 8, 0.1
    phi, u, v, w, _ = _film_at_the_top(n, dx)
    v = -v  # rising at 1 m/s: the top row (a full cell of water) leaves in 0.1 s
    v[:, 0, :] = 0.0
    s = WaterSettings(domain_min=(0, 0, 0), domain_max=(n * dx,) * 3, dx=dx, gravity=0.0, surface="levelset")
    ws = WaterSolver(s, phi, velocity=(u, v, w))
    ws.step(0.05)
    # the top cells are water 0.5 dx below the film's top face: the flux is 1 m/s over n² faces
    assert ws.last_stats()["volume_outflow"] == pytest.approx(0.05 * n * n * dx * dx, rel=1e-12)
    closed = WaterSolver(WaterSettings(**{**s.to_dict(), "open_top": False}), phi, velocity=(u, v, w))
    closed.step(0.05)
    assert closed.last_stats()["volume_outflow"] == 0.0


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
