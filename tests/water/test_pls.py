"""Particle level set (Enright et al. 2002): kernels against NumPy references, determinism,
checkpoints, and Zalesak's slotted sphere, where it must beat the plain level set."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from bubblebatch.jit import set_threads
from bubblebatch.water.advect import advect_scalar
from bubblebatch.water.levelset import box_sdf, redistance, sphere_sdf, water_volume
from bubblebatch.water.pls import ParticleLevelSet, PLSParams
from bubblebatch.water.sampling import sample_cell, sample_mac

O = np.array([0.1, -0.2, 0.0])


def sphere_phi(n=24):
    dx = 1.0 / n
    return sphere_sdf((n, n, n), O, dx, O + (0.5, 0.45, 0.55), 0.25), dx


def test_seeding_is_deterministic_two_sided_and_within_the_band():
    phi, dx = sphere_phi()
    a = ParticleLevelSet.seeded(phi, O, dx, np.random.default_rng(5), PLSParams(per_cell=8))
    b = ParticleLevelSet.seeded(phi, O, dx, np.random.default_rng(5), PLSParams(per_cell=8))
    c = ParticleLevelSet.seeded(phi, O, dx, np.random.default_rng(6), PLSParams(per_cell=8))
    for k, v in a.to_arrays().items():
        np.testing.assert_array_equal(v, b.to_arrays()[k])
    assert not np.array_equal(a.positions, c.positions)
    phi_p = sample_cell(phi, O, dx, a.positions)
    s = a.signs * phi_p
    assert np.all(s >= 0.1 * dx - 1e-12) and np.all(s <= 3.0 * dx + 1e-12)  # goal levels [r_min, band]
    assert np.all(a.radii >= 0.1 * dx) and np.all(a.radii <= 0.5 * dx)
    np.testing.assert_allclose(a.radii, np.clip(s, 0.1 * dx, 0.5 * dx))
    assert 0.3 < np.mean(a.signs > 0) < 0.8  # the band's outer shell is the larger
    band_cells = int((np.abs(phi) < 3 * dx).sum())
    assert 0.7 * 8 * band_cells < len(a) <= 8 * band_cells
    # explicit seed integers work the same way
    d = ParticleLevelSet.seeded(phi, O, dx, [1, 2], PLSParams(per_cell=2))
    e = ParticleLevelSet.seeded(phi, O, dx, [1, 2], PLSParams(per_cell=2))
    np.testing.assert_array_equal(d.positions, e.positions)


def ref_rk3(x, u, v, w, dx, dt, lo, hi):
    vel = lambda p: sample_mac(u, v, w, O, dx, p)  # noqa: E731
    clamp = lambda p: np.clip(p, lo, hi)  # noqa: E731
    x1 = clamp(x + dt * vel(x))
    x2 = clamp(0.75 * x + 0.25 * (x1 + dt * vel(x1)))
    return clamp(x / 3.0 + 2.0 / 3.0 * (x2 + dt * vel(x2)))


def test_particle_advection_matches_a_numpy_rk3_reference():
    phi, dx = sphere_phi(16)
    pls = ParticleLevelSet.seeded(phi, O, dx, 3, PLSParams(per_cell=4))
    rng = np.random.default_rng(7)
    n = 16
    u = rng.standard_normal((n + 1, n, n))
    v = rng.standard_normal((n, n + 1, n))
    w = rng.standard_normal((n, n, n + 1))
    want = ref_rk3(pls.positions.copy(), u, v, w, dx, 0.03, O, O + n * dx)
    pls.advect(u, v, w, 0.03)
    np.testing.assert_allclose(pls.positions, want, rtol=0, atol=1e-13)


def test_an_escaped_particle_rebuilds_phi_with_its_sphere():
    n, dx = 10, 0.1
    x = (np.arange(n) + 0.5) * dx
    phi = np.broadcast_to(x[None, None, :] - 0.52, (n, n, n)).copy()  # water below z = 0.52 (from O=0)
    pls = ParticleLevelSet((n, n, n), np.zeros(3), dx, 0)
    # a water (negative) particle well up in the air, and an air particle that has not escaped
    pls.positions = np.array([[0.41, 0.47, 0.66], [0.3, 0.3, 0.58]])
    pls.radii = np.array([0.05, 0.02])
    pls.signs = np.array([-1, 1], dtype=np.int8)
    assert list(pls.escaped(phi)) == [0]
    got = pls.correct_once(phi)
    want = phi.copy()
    p = pls.positions[0]
    for i in (3, 4):
        for j in (4, 5):
            for k in (6, 7):
                c = (np.array([i, j, k]) + 0.5) * dx
                phi_p = -(pls.radii[0] - np.linalg.norm(c - p))  # s_p (r_p - |x - x_p|)
                minus = min(phi[i, j, k], phi_p)
                want[i, j, k] = phi[i, j, k] if abs(phi[i, j, k]) <= abs(minus) else minus
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    assert (np.abs(got - phi) > 1e-3).sum() >= 1


@pytest.mark.parametrize("drop", [True, False])
def test_particles_the_correction_leaves_deep_on_the_wrong_side_are_deleted(drop):
    """An air particle 0.11 m (11 radii) inside the water goes; a water particle 0.02 m (2 radii, under
    drop_water = 2.5) up in the air and an air particle on its own side stay; with drop_air = drop_water
    = 0 all three stay. Their spheres miss every cell centre, so the correction does not move them
    back to their own side."""
    n, dx = 10, 0.1
    x = (np.arange(n) + 0.5) * dx
    phi = np.broadcast_to(x[None, None, :] - 0.52, (n, n, n)).copy()  # water below z = 0.52
    params = PLSParams() if drop else PLSParams(drop_air=0.0, drop_water=0.0)
    pls = ParticleLevelSet((n, n, n), np.zeros(3), dx, 0, params)
    start = [[0.41, 0.47, 0.41], [0.41, 0.47, 0.54], [0.3, 0.3, 0.7]]
    pls.positions = np.array(start)
    pls.radii = np.array([0.01, 0.01, 0.05])
    pls.signs = np.array([1, -1, 1], dtype=np.int8)
    assert list(pls.escaped(phi)) == [0, 1]
    pls.correct(phi.copy())
    want = start[1:] if drop else start
    np.testing.assert_array_equal(pls.positions, np.array(want))
    assert list(pls.signs) == ([-1, 1] if drop else [1, -1, 1])


def run_pls(pls, phi, u, v, w, dx, dt, steps):
    for _ in range(steps):
        phi = advect_scalar(phi, u, v, w, pls.origin, dx, dt, "bfecc")
        pls.advect(u, v, w, dt)
        phi = pls.correct(phi)
        pls.reseed(phi)
    return phi


def swirl(n):
    dx = 1.0 / n
    c = (np.arange(n) + 0.5) * dx
    f = np.arange(n + 1) * dx
    X, Y, Z = np.meshgrid(f, c, c, indexing="ij")
    u = np.sin(np.pi * X) ** 2 * np.sin(2 * np.pi * Y)
    X, Y, Z = np.meshgrid(c, f, c, indexing="ij")
    v = -np.sin(2 * np.pi * X) * np.sin(np.pi * Y) ** 2
    w = 0.3 * np.ones((n, n, n + 1))
    return u, v, w


def test_checkpoint_round_trip_is_bit_identical_and_resumes_identically():
    n = 20
    dx = 1.0 / n
    phi = sphere_sdf((n, n, n), O, dx, O + 0.5, 0.22)
    u, v, w = swirl(n)
    params = PLSParams(per_cell=4, reseed_every=3)
    straight = ParticleLevelSet.seeded(phi, O, dx, 11, params)
    phi_s = run_pls(straight, phi, u, v, w, dx, 0.02, 8)
    resumed = ParticleLevelSet.seeded(phi, O, dx, 11, params)
    phi_r = run_pls(resumed, phi, u, v, w, dx, 0.02, 4)
    state = resumed.to_arrays()
    back = ParticleLevelSet.from_arrays({k: v.copy() for k, v in state.items()})
    for k, a in back.to_arrays().items():
        assert a.dtype == state[k].dtype
        np.testing.assert_array_equal(a, state[k])
    phi_r = run_pls(back, phi_r, u, v, w, dx, 0.02, 4)
    np.testing.assert_array_equal(phi_r, phi_s)
    for k, a in straight.to_arrays().items():
        np.testing.assert_array_equal(back.to_arrays()[k], a)
    with pytest.raises(ValueError):
        ParticleLevelSet.from_arrays({k: a for k, a in state.items() if k != "radii"})


def test_the_redistance_inside_correct_takes_the_slope_rule_of_its_params():
    """With no particle escaped, correct() is the redistance alone: each cell's own slope by default, the
    mean slope of the cells within PLSParams.slope_reach when set (a φ whose slope varies: they differ)."""
    phi, dx = sphere_phi()
    x = np.arange(phi.shape[0])[:, None, None] / phi.shape[0]
    stretched = phi * (1.0 + 0.8 * x)  # the same zero set, so every particle stays on its own side
    out = {}
    for reach in (0, 2):
        pls = ParticleLevelSet.seeded(phi, O, dx, 3, PLSParams(per_cell=4, redistance_width=5, slope_reach=reach))
        got = pls.correct(stretched.copy())
        assert pls.last_escaped == 0
        np.testing.assert_array_equal(got, redistance(stretched, dx, width=5 * dx, slope_reach=reach))
        out[reach] = got
    assert not np.array_equal(out[0], out[2])


def test_a_checkpoint_written_before_slope_reach_loads_with_each_cells_own_slope():
    phi, dx = sphere_phi()
    state = ParticleLevelSet.seeded(phi, O, dx, 3, PLSParams(per_cell=4, slope_reach=2)).to_arrays()
    assert ParticleLevelSet.from_arrays(state).params.slope_reach == 2
    older = dict(state, params=state["params"][:-1])  # the params as they were written before the key
    assert ParticleLevelSet.from_arrays(older).params == PLSParams(per_cell=4)
    with pytest.raises(ValueError):
        ParticleLevelSet.from_arrays(dict(state, params=state["params"][:-2]))


def test_correcting_in_place_gives_the_same_bits_and_leaves_phi_alone_without_it():
    n = 20
    dx = 1.0 / n
    phi = sphere_sdf((n, n, n), O, dx, O + 0.5, 0.22)
    u, v, w = swirl(n)
    params = PLSParams(per_cell=4, reseed_every=0, redistance_width=5)
    a, b = (ParticleLevelSet.seeded(phi, O, dx, 11, params) for _ in range(2))
    escaped = 0
    for _ in range(6):
        phi = advect_scalar(phi, u, v, w, O, dx, 0.04, "sl")
        a.advect(u, v, w, 0.04)
        b.advect(u, v, w, 0.04)
        before = phi.copy()
        escaped += len(a.escaped(phi))
        kept = a.correct(phi)
        np.testing.assert_array_equal(phi, before)  # the default leaves its input as it was
        owned = phi.copy()
        got = b.correct(owned, overwrite=True)
        np.testing.assert_array_equal(got, kept)
        np.testing.assert_array_equal(a.radii, b.radii)
        phi = kept
    assert escaped > 0  # the corrections had work to do


def test_positions_stay_fortran_ordered_and_checkpoint_in_c_order():
    # the particle kernels vectorise over contiguous coordinates (RK3 1.8x faster than in C order)
    phi, dx = sphere_phi(16)
    pls = ParticleLevelSet.seeded(phi, O, dx, 3, PLSParams(per_cell=4, reseed_every=1))
    assert pls.positions.flags.f_contiguous
    u, v, w = swirl(16)
    pls.advect(u, v, w, 0.05, outflow_axis=1)
    pls.reseed(phi)
    assert pls.positions.flags.f_contiguous and len(pls) > 2
    pls.positions = np.ascontiguousarray(pls.positions)  # whatever is assigned
    assert pls.positions.flags.f_contiguous
    state = pls.to_arrays()["positions"]
    assert state.flags.c_contiguous and state.shape == (len(pls), 3)
    np.testing.assert_array_equal(state, pls.positions)
    assert ParticleLevelSet.from_arrays(pls.to_arrays()).positions.flags.f_contiguous


def test_the_seeding_normal_is_the_trilinear_numpy_gradient_and_rows_keep_their_order():
    """_attract's normal (_slope_trilerp, slopes taken where needed) is trilerp of np.gradient(φ, h)
    to the bit, inside, at the one-sided first and last cells and clamped outside; the position
    helpers are x[keep] and the concatenation, in Fortran order."""
    from bubblebatch.water.pls import _kept_then, _slope_trilerp
    from bubblebatch.water.sampling import trilerp

    rng = np.random.default_rng(4)
    h = 0.07
    phi = rng.standard_normal((7, 5, 6)).cumsum(axis=0)
    grad = np.gradient(phi, h)
    pts = rng.uniform(-1.5, 7.5, size=(400, 3))
    pts[:50] = np.round(pts[:50])  # on cell centres, the ends included
    for axis in range(3):
        got = [_slope_trilerp(phi, axis, h, *p) for p in pts]
        want = [trilerp(grad[axis], *p) for p in pts]
        np.testing.assert_array_equal(got, want)
    x = np.asfortranarray(rng.random((50, 3)))
    keep = rng.random(50) < 0.6
    kept = _kept_then(x, keep)
    assert kept.flags.f_contiguous
    np.testing.assert_array_equal(kept, x[keep])
    both = _kept_then(x, keep, x[:7])
    assert both.flags.f_contiguous
    np.testing.assert_array_equal(both, np.concatenate([x[keep], x[:7]]))
    r = rng.random(50)
    np.testing.assert_array_equal(_kept_then(r, keep, r[:3]), np.concatenate([r[keep], r[:3]]))


def test_pls_bits_do_not_depend_on_the_thread_count():
    n = 16
    dx = 1.0 / n
    phi = sphere_sdf((n, n, n), O, dx, O + 0.5, 0.22)
    u, v, w = swirl(n)
    before = numba.get_num_threads()
    out = []
    try:
        for threads in (1, numba.config.NUMBA_NUM_THREADS):
            set_threads(threads)
            pls = ParticleLevelSet.seeded(phi, O, dx, 4, PLSParams(per_cell=4, reseed_every=2))
            out.append((run_pls(pls, phi, u, v, w, dx, 0.03, 4), pls.positions.copy()))
    finally:
        set_threads(before)
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])


def test_reseeding_refills_the_band_and_drops_strays():
    phi, dx = sphere_phi(20)
    pls = ParticleLevelSet.seeded(phi, O, dx, 9, PLSParams(per_cell=6, reseed_every=5))
    assert not pls.reseed(phi)  # not due yet
    n0 = len(pls)
    pls.positions = pls.positions[: n0 // 2].copy()
    pls.radii = pls.radii[: n0 // 2].copy()
    pls.signs = pls.signs[: n0 // 2].copy()
    pls.positions[0] = O + 0.02  # far from the surface
    assert pls.reseed(phi, force=True)
    occupied = int((np.abs(phi) < 4 * dx).sum())  # band 3 dx, and strays up to r_max beyond
    assert 0.8 * n0 < len(pls) <= 6 * occupied
    assert np.abs(sample_cell(phi, O, dx, pls.positions)).max() <= 3.5 * dx + 1e-12


def zalesak(n):
    """Zalesak's slotted sphere of Enright et al. 2002 (radius 15, slot 5 x 12.5 in a 100³ box),
    scaled to the unit box, and a rigid rotation about the z axis through (0.5, 0.5): one turn a second."""
    dx = 1.0 / n
    o = np.zeros(3)
    sh = (n, n, n)
    sphere = sphere_sdf(sh, o, dx, (0.5, 0.75, 0.5), 0.15)
    slot = box_sdf(sh, o, dx, (0.475, 0.55, -1.0), (0.525, 0.725, 2.0))
    phi0 = redistance(np.maximum(sphere, -slot), dx, width=5 * dx)
    c = (np.arange(n) + 0.5) * dx
    f = np.arange(n + 1) * dx
    _, Y, _ = np.meshgrid(f, c, c, indexing="ij")
    u = -2.0 * np.pi * (Y - 0.5)
    X, _, _ = np.meshgrid(c, f, c, indexing="ij")
    v = 2.0 * np.pi * (X - 0.5)
    w = np.zeros((n, n, n + 1))
    return phi0, u, v, w, dx


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_zalesak_sphere_after_one_turn_pls_beats_the_level_set(scheme, record_property):
    n, steps = 40, 60
    phi0, u, v, w, dx = zalesak(n)
    dt = 1.0 / steps
    v0 = water_volume(phi0, dx)
    ls = phi0.copy()
    for _ in range(steps):
        ls = redistance(advect_scalar(ls, u, v, w, np.zeros(3), dx, dt, scheme), dx, width=5 * dx)
    pls = ParticleLevelSet.seeded(phi0, np.zeros(3), dx, 2002, PLSParams(per_cell=8, redistance_width=5))
    pl = phi0.copy()
    for _ in range(steps):
        pl = advect_scalar(pl, u, v, w, np.zeros(3), dx, dt, scheme)
        pls.advect(u, v, w, dt)
        pl = pls.correct(pl)
        pls.reseed(pl)
    result = {}
    for name, phi in (("levelset", ls), ("pls", pl)):
        result[name] = (round(water_volume(phi, dx) / v0, 4), int(((phi < 0) != (phi0 < 0)).sum()))
        record_property(f"{scheme}_{name}_volume_ratio", result[name][0])
        record_property(f"{scheme}_{name}_misclassified_cells", result[name][1])
    print(f"\nZalesak {n}^3 {scheme}, one turn in {steps} steps, (V/V0, misclassified of {(phi0 < 0).sum()}):", result)
    (v_ls, m_ls), (v_pls, m_pls) = result["levelset"], result["pls"]
    # the shape: fewer cells on the wrong side (the slot stays open, its corners sharp)
    assert m_pls < 0.8 * m_ls
    if scheme == "bfecc":
        assert m_pls < 0.2 * (phi0 < 0).sum()
        assert abs(1.0 - v_pls) < 0.05
    else:
        # where the level set alone loses much of the water, the particles keep most of it; measured 0.715
        # against 0.433 since water particles left 2.5 radii into the air are deleted (PLSParams.drop_water),
        # 0.502 of the level set's loss, where it was under half before
        assert m_pls < 0.4 * (phi0 < 0).sum()
        assert abs(1.0 - v_pls) < 0.55 * abs(1.0 - v_ls)
