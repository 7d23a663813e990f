"""Semi-Lagrangian and BFECC advection: kernels against NumPy references, and the physics they keep."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from bubblebatch.jit import set_threads
from bubblebatch.water.advect import TILE, Band, advect_scalar, advect_velocity, tile_shape, tiles_covering
from bubblebatch.water.levelset import sphere_sdf

from .test_sampling import reference_trilinear

ORIGIN = np.array([0.25, -0.5, 0.0])


def random_mac(rng, shape, scale=1.0):
    nx, ny, nz = shape
    return (
        scale * rng.standard_normal((nx + 1, ny, nz)),
        scale * rng.standard_normal((nx, ny + 1, nz)),
        scale * rng.standard_normal((nx, ny, nz + 1)),
    )


def ref_velocity(u, v, w, origin, dx, x):
    g = (x - origin) / dx
    return np.stack(
        [
            reference_trilinear(u, g - [0.0, 0.5, 0.5]),
            reference_trilinear(v, g - [0.5, 0.0, 0.5]),
            reference_trilinear(w, g - [0.5, 0.5, 0.0]),
        ],
        axis=1,
    )


def ref_sl(q, u, v, w, origin, dx, dt, offset):
    """Obvious SL step of q (samples at origin + (ijk + offset) dx) with the midpoint trace."""
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in q.shape], indexing="ij"), -1).reshape(-1, 3)
    x = origin + (ijk + offset) * dx
    xm = x - 0.5 * dt * ref_velocity(u, v, w, origin, dx, x)
    xb = x - dt * ref_velocity(u, v, w, origin, dx, xm)
    return reference_trilinear(q, (xb - origin) / dx - offset).reshape(q.shape)


def ref_bfecc(q, u, v, w, origin, dx, dt, offset):
    """Kim et al. 2005 with the min/max limiter, written out with the reference SL step."""
    q_hat = ref_sl(q, u, v, w, origin, dx, dt, offset)
    q_bar = ref_sl(q_hat, u, v, w, origin, dx, -dt, offset)
    q_tilde = q + 0.5 * (q - q_bar)
    out = ref_sl(q_tilde, u, v, w, origin, dx, dt, offset)
    sl = ref_sl(q, u, v, w, origin, dx, dt, offset)
    # the limiter's stencil: the 8 samples of q around each departure point
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in q.shape], indexing="ij"), -1).reshape(-1, 3)
    x = origin + (ijk + offset) * dx
    xm = x - 0.5 * dt * ref_velocity(u, v, w, origin, dx, x)
    g = (x - dt * ref_velocity(u, v, w, origin, dx, xm) - origin) / dx - offset
    n = np.array(q.shape)
    g = np.clip(g, 0, n - 1)
    i0 = np.minimum(np.floor(g).astype(int), np.maximum(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    corners = np.stack(
        [q[(i1 if a else i0)[:, 0], (i1 if b else i0)[:, 1], (i1 if c else i0)[:, 2]]
         for a in (0, 1) for b in (0, 1) for c in (0, 1)], axis=1,
    )  # fmt: skip
    flat = out.reshape(-1)
    bad = (flat < corners.min(axis=1)) | (flat > corners.max(axis=1))
    flat[bad] = sl.reshape(-1)[bad]
    return flat.reshape(q.shape)


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_scalar_advection_matches_numpy_reference(scheme):
    rng = np.random.default_rng(11)
    shape, dx, dt = (7, 6, 5), 0.1, 0.07
    u, v, w = random_mac(rng, shape)
    q = rng.standard_normal(shape)
    ref = (ref_sl if scheme == "sl" else ref_bfecc)(q, u, v, w, ORIGIN, dx, dt, np.array([0.5, 0.5, 0.5]))
    got = advect_scalar(q, u, v, w, ORIGIN, dx, dt, scheme)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_velocity_advection_matches_numpy_reference_per_component(scheme):
    rng = np.random.default_rng(12)
    shape, dx, dt = (5, 6, 4), 0.2, 0.09
    u, v, w = random_mac(rng, shape)
    ref = ref_sl if scheme == "sl" else ref_bfecc
    got = advect_velocity(u, v, w, ORIGIN, dx, dt, scheme)
    for comp, offset, out in zip((u, v, w), ([0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]), got):
        np.testing.assert_allclose(out, ref(comp, u, v, w, ORIGIN, dx, dt, np.array(offset)), rtol=0, atol=1e-12)


def test_sl_translates_a_sphere_by_exactly_one_cell_when_u_dt_is_dx():
    n, dx = 24, 1.0 / 32.0  # powers of two: every position is exact in binary
    phi = sphere_sdf((n, n, n), np.zeros(3), dx, (0.4, 0.37, 0.41), 0.2)
    u = np.zeros((n + 1, n, n))
    v = np.full((n, n + 1, n), -2.0)
    w = np.zeros((n, n, n + 1))
    out = advect_scalar(phi, u, v, w, np.zeros(3), dx, dx / 2.0, "sl")  # |v| dt = dx, towards -y
    np.testing.assert_array_equal(out[:, :-1, :], phi[:, 1:, :])
    # BFECC of a translation by whole cells is exact too (each of its SL steps is), away from the
    # walls where the backward step's clamping differs
    u = np.ones((n + 1, n, n))
    out = advect_scalar(phi, u, 0.0 * v, w, np.zeros(3), dx, dx, "bfecc")
    np.testing.assert_array_equal(out[2:-1], phi[1:-2])


def test_bfecc_creates_no_new_extrema_and_beats_sl_on_a_smooth_bump():
    n, dx = 32, 1.0 / 32
    x = (np.arange(n) + 0.5) * dx
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    bump = np.exp(-((X - 0.35) ** 2 + (Y - 0.5) ** 2 + (Z - 0.5) ** 2) / 0.01)
    step = (np.abs(X - 0.4) < 0.15).astype(float)  # a discontinuity, where BFECC alone would overshoot
    speed = 0.73
    u = np.full((n + 1, n, n), speed)
    v = np.zeros((n, n + 1, n))
    w = np.zeros((n, n, n + 1))
    dt, steps = 0.6 * dx / speed, 12
    q_sl, q_bf, s_bf = bump.copy(), bump.copy(), step.copy()
    for _ in range(steps):
        q_sl = advect_scalar(q_sl, u, v, w, np.zeros(3), dx, dt, "sl")
        q_bf = advect_scalar(q_bf, u, v, w, np.zeros(3), dx, dt, "bfecc")
        s_bf = advect_scalar(s_bf, u, v, w, np.zeros(3), dx, dt, "bfecc")
    assert s_bf.min() >= 0.0 and s_bf.max() <= 1.0
    assert q_bf.min() >= bump.min() and q_bf.max() <= bump.max()
    exact = np.exp(-((X - 0.35 - speed * dt * steps) ** 2 + (Y - 0.5) ** 2 + (Z - 0.5) ** 2) / 0.01)
    err_sl = np.abs(q_sl - exact).max()
    err_bf = np.abs(q_bf - exact).max()
    assert err_bf < 0.5 * err_sl, (err_bf, err_sl)


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_tile_restricted_advection_equals_whole_grid_on_active_tiles(scheme):
    rng = np.random.default_rng(13)
    shape, dx, dt = (20, 17, 12), 0.05, 0.04  # |u| dt < one tile
    u, v, w = random_mac(rng, shape, scale=0.5)
    q = rng.standard_normal(shape)
    mask = np.zeros(tile_shape(shape), dtype=bool)
    mask[1, 0, 1] = True
    mask[2, 2, 0] = True
    full = advect_scalar(q, u, v, w, ORIGIN, dx, dt, scheme)
    part = advect_scalar(q, u, v, w, ORIGIN, dx, dt, scheme, tiles=mask)
    cell_mask = np.repeat(np.repeat(np.repeat(mask, TILE, 0), TILE, 1), TILE, 2)[: shape[0], : shape[1], : shape[2]]
    np.testing.assert_array_equal(part[cell_mask], full[cell_mask])
    np.testing.assert_array_equal(part[~cell_mask], q[~cell_mask])
    # a face component: the last tile also owns the boundary faces
    fu, _, _ = advect_velocity(u, v, w, ORIGIN, dx, dt, scheme)
    pu, _, _ = advect_velocity(u, v, w, ORIGIN, dx, dt, scheme, tiles=mask)
    np.testing.assert_array_equal(pu[16:21, 16:17, 0:8], fu[16:21, 16:17, 0:8])
    np.testing.assert_array_equal(pu[0:8], u[0:8])


def test_tiles_covering_marks_tiles_with_any_true_cell():
    cells = np.zeros((17, 8, 9), dtype=bool)
    cells[16, 0, 8] = True
    got = tiles_covering(cells)
    assert got.shape == (3, 1, 2)
    assert got.sum() == 1 and got[2, 0, 1]


def test_uniform_flow_is_unchanged_by_self_advection():
    shape, dx = (9, 8, 10), 0.1
    u = np.full((shape[0] + 1, *shape[1:]), 0.3)
    v = np.full((shape[0], shape[1] + 1, shape[2]), -0.2)
    w = np.full((*shape[:2], shape[2] + 1), 0.7)
    for scheme in ("sl", "bfecc"):
        u2, v2, w2 = advect_velocity(u, v, w, ORIGIN, dx, 0.13, scheme)
        np.testing.assert_allclose(u2, u, atol=1e-14)
        np.testing.assert_allclose(v2, v, atol=1e-14)
        np.testing.assert_allclose(w2, w, atol=1e-14)


def test_advection_bits_do_not_depend_on_the_thread_count():
    rng = np.random.default_rng(14)
    shape = (24, 20, 18)
    u, v, w = random_mac(rng, shape)
    q = rng.standard_normal(shape)
    before = numba.get_num_threads()
    try:
        set_threads(1)
        one = advect_scalar(q, u, v, w, ORIGIN, 0.1, 0.05, "bfecc")
        set_threads(numba.config.NUMBA_NUM_THREADS)
        many = advect_scalar(q, u, v, w, ORIGIN, 0.1, 0.05, "bfecc")
    finally:
        set_threads(before)
    np.testing.assert_array_equal(one, many)


def test_unknown_scheme_and_bad_shapes_are_rejected():
    u, v, w = random_mac(np.random.default_rng(0), (3, 3, 3))
    with pytest.raises(ValueError):
        advect_scalar(np.zeros((3, 3, 3)), u, v, w, ORIGIN, 0.1, 0.1, "maccormack")
    with pytest.raises(ValueError):
        advect_scalar(np.zeros((3, 3, 4)), u, v, w, ORIGIN, 0.1, 0.1, "sl")
    with pytest.raises(ValueError):
        advect_scalar(np.zeros((3, 3, 3)), u, v, w, ORIGIN, 0.1, 0.1, "sl", tiles=np.ones((2, 1, 1), bool))


def faces_within(phi, axis, limit):
    """The faces of the component along ``axis`` with φ < limit on one of their two cells."""
    shape = list(phi.shape)
    shape[axis] += 1
    lo = np.full(shape, np.inf)
    hi = np.full(shape, np.inf)
    sl = [slice(None)] * 3
    sl[axis] = slice(1, None)
    lo[tuple(sl)] = phi
    sl[axis] = slice(0, -1)
    hi[tuple(sl)] = phi
    return np.minimum(lo, hi) < limit


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_band_limited_advection_equals_whole_grid_inside_the_band(scheme):
    """With φ a distance, the band's samples get the whole-grid result and the others keep their values:
    φ near its zero crossing, and the velocity on the water's faces and just beside them."""
    n, dx = 28, 1.0 / 28
    phi = sphere_sdf((n, n, n), np.zeros(3), dx, (0.45, 0.5, 0.52), 0.27)
    rng = np.random.default_rng(5)
    u, v, w = random_mac(rng, (n, n, n), scale=0.3)
    dt = 0.8 * dx / 3.0  # |u| dt well under a cell for these random velocities
    reach = 3.0 * 0.3 * dt + 2.0 * dx
    near = 3.0 * dx
    full = advect_scalar(phi, u, v, w, ORIGIN, dx, dt, scheme)
    part = advect_scalar(phi, u, v, w, ORIGIN, dx, dt, scheme, band=Band(phi, near, reach))
    inside = np.abs(phi) < near
    assert 0.05 < inside.mean() < 0.5
    np.testing.assert_array_equal(part[inside], full[inside])
    np.testing.assert_array_equal(part[~inside], phi[~inside])
    fu, fv, fw = advect_velocity(u, v, w, ORIGIN, dx, dt, scheme)
    pu, pv, pw = advect_velocity(u, v, w, ORIGIN, dx, dt, scheme, band=Band(phi, reach, reach))
    for axis, (f, p, q) in enumerate([(fu, pu, u), (fv, pv, v), (fw, pw, w)]):
        faces = faces_within(phi, axis, reach)
        np.testing.assert_array_equal(p[faces], f[faces])
        np.testing.assert_array_equal(p[~faces], q[~faces])


def test_a_capped_band_cuts_bfeccs_outer_passes_to_the_reach_of_the_pass_before():
    """Where φ is capped (redistanced in a narrow band), every capped cell passes the band test of a
    pass whose limit is past the cap. Cut to the samples within reach of the pass before, the outer
    passes hold fewer samples, still every one within reach, and the band keeps the whole-grid result."""
    from bubblebatch.water.advect import U_FACE, pass_rows
    from scipy import ndimage

    n, dx = 28, 1.0 / 28
    cap = 4.0 * dx
    phi = np.clip(sphere_sdf((n, n, n), np.zeros(3), dx, (0.45, 0.5, 0.52), 0.27), -cap, cap)
    rng = np.random.default_rng(5)
    u, v, w = random_mac(rng, (n, n, n), scale=0.3)
    dt = 0.8 * dx / 3.0
    reach = 3.0 * 0.3 * dt + 2.0 * dx  # 2.24 dx: the last two passes' limits are past the cap
    r = 2
    masks = np.ones((3,) + tile_shape((n, n, n)), bool)
    limits = reach * np.arange(1, 4)
    plain = pass_rows(u.shape, masks, phi, U_FACE, 2, limits)
    cut = pass_rows(u.shape, masks, phi, U_FACE, 2, limits, reach_cells=r)

    def samples(rows):
        m = np.zeros(u.shape, bool)
        for i, j, k0, k1 in rows:
            m[i, j, k0:k1] = True
        return m

    plain, cut = [samples(x) for x in plain], [samples(x) for x in cut]
    np.testing.assert_array_equal(cut[0], plain[0])
    for p in (1, 2):
        within = ndimage.maximum_filter(cut[p - 1], size=2 * r + 1, mode="constant")
        assert not (within & plain[p] & ~cut[p]).any()  # nothing within reach is cut
        assert not (cut[p] & ~plain[p]).any() and not (cut[p - 1] & ~cut[p]).any()
    assert cut[2].sum() < 0.8 * plain[2].sum()
    fu, fv, fw = advect_velocity(u, v, w, ORIGIN, dx, dt, "bfecc")
    pu, pv, pw = advect_velocity(u, v, w, ORIGIN, dx, dt, "bfecc", band=Band(phi, reach, reach))
    for axis, (f, q) in enumerate([(fu, pu), (fv, pv), (fw, pw)]):
        faces = faces_within(phi, axis, reach)
        np.testing.assert_array_equal(q[faces], f[faces])


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_advecting_into_out_gives_the_same_bits_and_refuses_an_alias(scheme):
    rng = np.random.default_rng(8)
    shape = (12, 10, 9)
    u, v, w = random_mac(rng, shape, scale=0.5)
    phi = sphere_sdf(shape, np.zeros(3), 0.05, (0.3, 0.25, 0.2), 0.15)
    band = Band(phi, 0.15, 0.1)
    for kw in ({}, {"band": band}, {"air_above": 1}):
        buf = np.full(shape, np.nan)
        got = advect_scalar(phi, u, v, w, ORIGIN, 0.05, 0.03, scheme, out=buf, **kw)
        assert got is buf
        np.testing.assert_array_equal(got, advect_scalar(phi, u, v, w, ORIGIN, 0.05, 0.03, scheme, **kw))
    outs = [np.full(q.shape, np.nan) for q in (u, v, w)]
    got = advect_velocity(u, v, w, ORIGIN, 0.05, 0.03, scheme, band=band, out=outs)
    for g, o, f in zip(got, outs, advect_velocity(u, v, w, ORIGIN, 0.05, 0.03, scheme, band=band)):
        assert g is o
        np.testing.assert_array_equal(g, f)
    with pytest.raises(ValueError, match="share memory"):
        advect_scalar(phi, u, v, w, ORIGIN, 0.05, 0.03, scheme, out=phi)
    with pytest.raises(ValueError, match="share memory"):
        advect_velocity(u, v, w, ORIGIN, 0.05, 0.03, scheme, out=[None, v, None])
    with pytest.raises(ValueError, match="C-contiguous float64"):
        advect_scalar(phi, u, v, w, ORIGIN, 0.05, 0.03, scheme, out=np.empty((12, 10, 8)))


def test_a_kept_scratch_changes_no_bit_and_hands_out_no_result():
    """The solver keeps its advection temporaries from substep to substep (scratch.Scratch): calls of
    several shapes, schemes, tiles, bands and an open top through one scratch give the bits of calls
    without one, and no result is a view of the scratch (the next call leaves it alone)."""
    from bubblebatch.water.scratch import SHARED_ZEROS, Scratch

    rng = np.random.default_rng(21)
    sc = Scratch()
    kept = []
    for shape in [(20, 17, 12), (9, 11, 10), (20, 17, 12)]:
        u, v, w = random_mac(rng, shape, scale=0.5)
        phi = sphere_sdf(shape, np.zeros(3), 0.05, (0.5, 0.4, 0.3), 0.25)
        mask = np.zeros(tile_shape(shape), dtype=bool)
        mask[0, 0, 0] = mask[-1, -1, -1] = True
        for scheme in ("sl", "bfecc"):
            for kw in ({}, {"tiles": mask}, {"band": Band(phi, 0.15, 0.1)}, {"air_above": 1, "band": Band(phi, 0.15, 0.1)},
                       {"air_above": 0}, {"air_above": 2, "tiles": mask}):
                want = advect_scalar(phi, u, v, w, ORIGIN, 0.05, 0.03, scheme, **kw)
                got = advect_scalar(phi, u, v, w, ORIGIN, 0.05, 0.03, scheme, scratch=sc, **kw)
                np.testing.assert_array_equal(got, want)
                kept.append((got, want))
                if "air_above" in kw:
                    continue
                want = advect_velocity(u, v, w, ORIGIN, 0.05, 0.03, scheme, **kw)
                got = advect_velocity(u, v, w, ORIGIN, 0.05, 0.03, scheme, scratch=sc, **kw)
                for g, f in zip(got, want):
                    np.testing.assert_array_equal(g, f)
                    kept.append((g, f))
    assert sc.nbytes > 0
    for got, want in kept:
        np.testing.assert_array_equal(got, want)
    for name in SHARED_ZEROS:  # BFECC's intermediates: their zeros put back
        assert not sc._flat[name].any()


@pytest.mark.parametrize("scheme", ["sl", "bfecc"])
def test_an_open_top_out_of_the_traces_reach_adds_no_air_and_changes_no_bit(scheme, monkeypatch):
    """With no tile within three of the top (the traces reach at most cfl + 1 = 5 cells), advecting
    φ without the air layer above the top gives the bits of advecting with it; near the top the air
    is added, and there it matters."""
    from bubblebatch.water import advect

    rng = np.random.default_rng(5)
    shape, dx = (16, 48, 16), 0.05
    u, v, w = random_mac(rng, shape, scale=0.1)
    v -= 1.0  # falling: the traces start above their samples
    dt = 4.0 * dx / max(np.abs(c).max() for c in (u, v, w))  # cfl 4, the largest a water shot allows
    y = (np.arange(shape[1]) + 0.5) * dx
    phi = np.broadcast_to((y - 2.2)[None, :, None], shape).copy()  # air in the top 4 cells
    grown = []
    real = advect._with_air_above
    monkeypatch.setattr(advect, "_with_air_above", lambda *a, **k: grown.append(1) or real(*a, **k))
    top = np.zeros(tile_shape(shape), dtype=bool)
    top[:, -1, :] = True
    with_air = advect_scalar(phi, u, v, w, ORIGIN, dx, dt, scheme, tiles=top, air_above=1)
    assert len(grown) == 1
    assert np.abs(with_air - advect_scalar(phi, u, v, w, ORIGIN, dx, dt, scheme, tiles=top)).max() > 0.5 * dx
    low = np.zeros(tile_shape(shape), dtype=bool)
    low[:, :2, :] = True  # tiles 0-1 of 6: dilated by three, still below the top one
    got = advect_scalar(phi, u, v, w, ORIGIN, dx, dt, scheme, tiles=low, air_above=1)
    assert len(grown) == 1
    monkeypatch.setattr(advect, "_reaches_top", lambda *a: True)
    want = advect_scalar(phi, u, v, w, ORIGIN, dx, dt, scheme, tiles=low, air_above=1)
    assert len(grown) == 2
    np.testing.assert_array_equal(got, want)
    monkeypatch.undo()
    assert advect._reaches_top(np.roll(low, 1, axis=1), shape, 1)  # tiles 1-2: three from the top
