"""MAC grid operators, tiles, the CFL limit and velocity extrapolation against plain NumPy references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from bubblebatch.water import advect
from bubblebatch.water import grid as G
from bubblebatch.water.extrapolate import extrapolate_velocity, layers_for


def random_mac(shape, seed=0):
    rng = np.random.default_rng(seed)
    nx, ny, nz = shape
    return (rng.standard_normal((nx + 1, ny, nz)), rng.standard_normal((nx, ny + 1, nz)),
            rng.standard_normal((nx, ny, nz + 1)))


def test_divergence_matches_numpy_differences():
    u, v, w = random_mac((5, 7, 4))
    dx = 0.1
    want = (np.diff(u, axis=0) + np.diff(v, axis=1) + np.diff(w, axis=2)) / dx
    np.testing.assert_allclose(G.divergence(u, v, w, dx), want, rtol=1e-14, atol=1e-13)


def test_gradient_of_a_linear_field_is_exact_and_zero_on_the_box():
    dx = 0.05
    i, j, k = np.indices((6, 5, 7))
    p = 2.0 * i * dx - 3.0 * j * dx + 0.5 * k * dx
    gu, gv, gw = G.gradient(p, dx)
    np.testing.assert_allclose(gu[1:-1], 2.0, rtol=1e-12)
    np.testing.assert_allclose(gv[:, 1:-1], -3.0, rtol=1e-12)
    np.testing.assert_allclose(gw[:, :, 1:-1], 0.5, rtol=1e-12)
    assert not gu[[0, -1]].any() and not gv[:, [0, -1]].any() and not gw[:, :, [0, -1]].any()


def test_cell_velocity_is_the_mean_of_opposite_faces():
    u, v, w = random_mac((4, 3, 5), 1)
    c = G.cell_velocity(u, v, w)
    assert c.shape == (4, 3, 5, 3)
    np.testing.assert_allclose(c[..., 0], 0.5 * (u[1:] + u[:-1]))
    np.testing.assert_allclose(c[..., 1], 0.5 * (v[:, 1:] + v[:, :-1]))
    np.testing.assert_allclose(c[..., 2], 0.5 * (w[:, :, 1:] + w[:, :, :-1]))


def test_grid_shape_and_mac_container():
    assert G.grid_shape((0, 0, 0), (0.2, 0.3, 0.2), 0.005) == (40, 60, 40)
    with pytest.raises(ValueError):
        G.grid_shape((0, 0, 0), (0.0, 1, 1), 0.1)
    g = G.MACGrid.zeros((3, 4, 5), 0.1, (1.0, 2.0, 3.0))
    assert g.u.shape == (4, 4, 5) and g.v.shape == (3, 5, 5) and g.w.shape == (3, 4, 6)
    np.testing.assert_allclose(g.cell_centers()[2, 3, 4], [1.25, 2.35, 3.45])


def test_active_tiles_are_the_wet_tiles_and_their_26_neighbours():
    rng = np.random.default_rng(2)
    phi = np.ones((37, 20, 29))
    for c in rng.integers(0, phi.shape, size=(4, 3)):
        phi[tuple(c)] = -0.1
    assert G.tile_shape(phi.shape) == advect.tile_shape(phi.shape)
    wet = advect.tiles_covering(phi < 0)  # the advection engineer's independent implementation
    np.testing.assert_array_equal(G.water_tiles(phi), wet)
    want = ndimage.binary_dilation(wet, structure=np.ones((3, 3, 3), bool))
    np.testing.assert_array_equal(G.active_tiles(phi), want)


def reference_tile_samples(shape_samples, cell_shape, tiles):
    """Boolean mask of the samples owned by the listed tiles (the low-side cell, the last tile also
    owning the boundary faces)."""
    nt = G.tile_shape(cell_shape)
    mask = np.zeros(shape_samples, bool)
    for t in tiles:
        sl = []
        for a in range(3):
            lo = t[a] * G.TILE
            hi = shape_samples[a] if t[a] == nt[a] - 1 else min(lo + G.TILE, shape_samples[a])
            sl.append(slice(lo, hi))
        mask[tuple(sl)] = True
    return mask


def test_add_and_fill_touch_exactly_the_samples_of_the_listed_tiles():
    cells = (17, 9, 12)
    tiles = np.array([[0, 0, 0], [2, 1, 1], [1, 0, 1]], np.int64)
    for shape in [(18, 9, 12), (17, 10, 12), (17, 9, 13), cells]:
        q = np.zeros(shape)
        G.add_to_tiles(q, 2.5, tiles, cells)
        want = reference_tile_samples(shape, cells, tiles)
        np.testing.assert_array_equal(q, np.where(want, 2.5, 0.0))
        G.fill_tiles(q, -1.0, tiles[:1], cells)
        want1 = reference_tile_samples(shape, cells, tiles[:1])
        np.testing.assert_array_equal(q, np.where(want1, -1.0, np.where(want, 2.5, 0.0)))


def test_max_dt_follows_the_cfl_number_and_the_gravity_bound():
    dx, g = 0.01, 9.81
    assert G.cfl_dt(0.0, dx, 1.0, g) == pytest.approx(dx / math.sqrt(5 * dx * g))
    assert G.cfl_dt(2.0, dx, 0.5, g) == pytest.approx(0.5 * dx / (2.0 + math.sqrt(5 * dx * g)))
    assert G.cfl_dt(0.0, dx, 1.0, 0.0) == math.inf


def test_max_water_speed_reads_only_faces_touching_water():
    shape = (6, 5, 4)
    u, v, w = (np.zeros(s) for s in [(7, 5, 4), (6, 6, 4), (6, 5, 5)])
    phi = np.ones(shape)
    phi[2, 1, 1] = -1.0
    u[0, 0, 0] = 100.0  # far from the water
    v[2, 2, 1] = -3.0   # the top face of the water cell
    w[2, 1, 1] = 1.5
    assert G.max_water_speed(u, v, w, phi) == 3.0


def test_the_bulk_water_speed_leaves_out_spray_and_the_surface_layer():
    """A 6-cell cube of water with a one-cell jet rising from its top: the jet's faces and the top layer's
    count in the plain maximum only; a face inside the cube counts in both."""
    n = 12
    u, v, w = np.zeros((n + 1, n, n)), np.zeros((n, n + 1, n)), np.zeros((n, n, n + 1))
    phi = np.ones((n, n, n))
    phi[2:8, 0:6, 2:8] = -1.0      # the cube, resting on the floor
    phi[5, 6:10, 5] = -1.0         # the jet above it
    v[5, 8, 5] = 20.0              # inside the jet
    v[3, 6, 3] = 7.0               # the cube's top face, above its surface layer
    u[5, 3, 5] = -4.0              # deep inside the cube
    assert G.max_water_speed(u, v, w, phi) == 20.0
    assert G.max_water_speed(u, v, w, phi, 18) == 4.0
    assert G.max_water_speed(u, v, w, phi, 27) == 0.0  # no cell has more than 26 neighbours


# ---------------------------------------------------------------------------------------------------
# Extrapolation
# ---------------------------------------------------------------------------------------------------


def reference_extrapolation(q, axis, phi, layers, open_top=True, up=1):
    """Plain NumPy breadth-first averaging: the same layers, one face at a time."""
    q = q.copy()
    n = phi.shape
    code = np.zeros(q.shape, int)  # 0 unknown, -1 fixed, 1 + L known in layer L
    for f in np.ndindex(*q.shape):
        m = f[axis]
        has_lo, has_hi = m > 0, m < n[axis]
        wall = not (has_lo and has_hi) and not (open_top and axis == up and has_lo)
        if wall:
            code[f] = -1
            q[f] = 0.0
            continue
        lo = list(f)
        lo[axis] -= 1
        wet = (has_lo and phi[tuple(lo)] < 0) or (has_hi and phi[f] < 0)
        code[f] = 1 if wet else 0
    for layer in range(1, layers + 1):
        new = {}
        for f in zip(*np.nonzero(code == 0)):
            vals = []
            for a in range(3):
                for s in (-1, 1):
                    g = list(f)
                    g[a] += s
                    if 0 <= g[a] < q.shape[a] and 1 <= code[tuple(g)] <= layer:
                        vals.append(q[tuple(g)])
            if vals:
                new[f] = sum(vals) / len(vals)
        for f, val in new.items():
            q[f] = val
            code[f] = 1 + layer
    q[code == 0] = 0.0
    return q


def test_extrapolation_matches_a_numpy_breadth_first_reference():
    shape = (9, 10, 8)
    x, y, z = np.indices(shape)
    phi = np.sqrt((x - 4.0) ** 2 + (y - 3.0) ** 2 + (z - 4.0) ** 2) - 2.6
    u, v, w = random_mac(shape, 3)
    want = [reference_extrapolation(q, a, phi, 3) for a, q in enumerate((u, v, w))]
    extrapolate_velocity(u, v, w, phi, 3)
    for got, ref in zip((u, v, w), want):
        np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("open_top", [True, False])
def test_tiles_of_water_only_are_marked_without_reading_phi_as_the_reference_does(open_top):
    """Deep water and a full tank: the tiles whose cells are all water take _mark's index-only path
    (their faces are walls or touch water); the result is still the face-by-face reference's."""
    shape = (17, 20, 12)
    y = np.indices(shape)[1]
    for phi in (y - 13.3 + 0.4 * np.sin(np.indices(shape)[0]), np.full(shape, -1.0)):
        u, v, w = random_mac(shape, 5)
        want = [reference_extrapolation(q, a, phi, 4, open_top=open_top) for a, q in enumerate((u, v, w))]
        tiles = G.tile_list(G.active_tiles(phi))
        extrapolate_velocity(u, v, w, phi, 4, tiles=tiles, open_top=open_top, up_axis=1)
        for got, ref in zip((u, v, w), want):
            np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)


def test_a_uniform_flow_extrapolates_exactly_and_stays_off_the_walls():
    shape = (16, 16, 16)
    phi = np.indices(shape)[1] - 7.5  # water below y = 7.5 cells
    u = np.full((17, 16, 16), 0.3)
    v = np.full((16, 17, 16), -0.2)
    w = np.full((16, 16, 17), 0.1)
    water_u = u.copy()
    # garbage in the air
    u[:, 9:] = 50.0
    v[:, 10:] = 50.0
    w[:, 9:] = 50.0
    tiles = G.tile_list(G.active_tiles(phi))
    extrapolate_velocity(u, v, w, phi, layers=4, tiles=tiles, open_top=True, up_axis=1)
    assert np.all(u[0] == 0) and np.all(u[-1] == 0) and np.all(w[:, :, [0, -1]] == 0) and np.all(v[:, 0] == 0)
    np.testing.assert_allclose(u[1:-1, :12], water_u[1:-1, :12])
    np.testing.assert_allclose(v[:, 1:13], -0.2)
    assert np.all(u[:, 12:] == 0)  # beyond four layers of the last water face row (y index 7)


def test_layers_cover_the_trace_of_each_scheme():
    assert layers_for(1.0, "sl") == 3
    assert layers_for(1.0, "bfecc") == 5


def test_cube_dilation_matches_scipy_maximum_filter():
    """grid.dilate_cells (the near band of redistancing, the extension's air band) is scipy's cube
    dilation, also on axes shorter than the reach and on empty and full masks."""
    rng = np.random.default_rng(3)
    for shape in [(5, 6, 7), (1, 1, 9), (17, 3, 1), (30, 31, 29)]:
        for p in (0.0, 0.002, 0.05, 1.0):
            m = rng.random(shape) < p
            for r in (1, 2, 6):
                want = ndimage.maximum_filter(m, size=2 * r + 1, mode="constant", cval=False)
                np.testing.assert_array_equal(G.dilate_cells(m, r), want)


def reference_crossing_box(phi, margin):
    """The bounding box of the cells on either side of a face whose two cells differ in φ < 0, grown by
    ``margin`` and clipped to the grid; None without such a face."""
    neg = phi < 0.0
    ends = np.zeros(phi.shape, bool)
    for ax in range(3):
        change = np.diff(neg, axis=ax) != 0
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        ends[tuple(lo)] |= change
        ends[tuple(hi)] |= change
    if not ends.any():
        return None
    idx = np.argwhere(ends)
    first, last = idx.min(axis=0), idx.max(axis=0)
    return tuple(slice(max(int(first[e]) - margin, 0), min(int(last[e]) + margin + 1, phi.shape[e])) for e in range(3))


def test_crossing_box_is_the_box_of_the_sign_changes():
    """grid.crossing_box (where redistancing and the extension's band work) against NumPy, on random
    fields with one-cell water, zeros (which count as air), thin axes and no change at all."""
    rng = np.random.default_rng(4)
    for t in range(200):
        shape = tuple(int(n) for n in rng.integers(1, 11, 3))
        phi = rng.standard_normal(shape) + rng.uniform(-3.0, 3.0)
        if t % 5 == 0:
            phi[...] = 1.0
            phi[tuple(int(rng.integers(0, n)) for n in shape)] = -1.0
        if t % 7 == 0:
            phi = np.where(phi > 0.0, 0.0, phi)
        margin = int(rng.integers(0, 3))
        assert G.crossing_box(phi, margin) == reference_crossing_box(phi, margin), (shape, t)
    assert G.crossing_box(np.ones((4, 5, 6)), 2) is None
    assert G.crossing_box(-np.ones((4, 5, 6)), 2) is None


def test_mask_rows_span_each_rows_true_cells():
    rng = np.random.default_rng(5)
    for shape, p in [((6, 7, 9), 0.1), ((3, 1, 20), 0.02), ((4, 4, 4), 0.0), ((5, 3, 2), 1.0)]:
        m = rng.random(shape) < p
        rows = G.mask_rows(m)
        want = [(i, j, np.flatnonzero(m[i, j])[0], np.flatnonzero(m[i, j])[-1] + 1)
                for i in range(shape[0]) for j in range(shape[1]) if m[i, j].any()]
        assert rows.dtype == np.int64 and rows.shape == (len(want), 4)
        assert [tuple(r) for r in rows] == want
