"""The bubbles' particle level set: kernels against plain-NumPy references, and the surface it gives."""

from __future__ import annotations

import numpy as np
import pytest

from bubblebatch.export import levelset as L
from bubblebatch.export.levelset import TILE, SparseLevelSet, particle_level_set
from bubblebatch.jit import set_threads

R_P = 1.0e-3          # particle radius (half the packing spacing), m
DX = R_P / 1.5        # the shot default: output.voxel_size = particle_radius / 1.5


def lattice_ball(radius: float, r: float = R_P, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Particles on a cubic lattice of spacing 2r, one per 2r cell, whose cells fill a ball of ``radius``.

    Cell centres sit at odd multiples of r, so the cells tile the ball's bounding box symmetrically.
    """
    m = int(np.ceil(radius / (2 * r))) + 1
    g = r * (2 * np.arange(-m, m) + 1)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return p[np.linalg.norm(p, axis=1) < radius] + np.asarray(centre)


def voxel_centres(ls: SparseLevelSet) -> np.ndarray:
    """(m*512, 3) integer index of every stored voxel, in the order of ``ls.values.reshape(-1)``."""
    a = np.stack(np.meshgrid(*[np.arange(TILE)] * 3, indexing="ij"), -1).reshape(1, -1, 3)
    return (ls.origins[:, None, :].astype(np.int64) + a).reshape(-1, 3)


# ---------------------------------------------------------------------------------- NumPy references

def ref_pairs(lo, span):
    keys, owner = [], []
    for p in range(len(lo)):
        for a in range(span[p, 0]):
            for b in range(span[p, 1]):
                for c in range(span[p, 2]):
                    keys.append(L._pack(np.array([[lo[p, 0] + a, lo[p, 1] + b, lo[p, 2] + c]]))[0])
                    owner.append(p)
    return np.array(keys, np.int64), np.array(owner, np.int64)


def ref_zb(points, x, r, h, no_support, group=None):
    """Zhu & Bridson phi at ``points`` (k, 3) by brute force, each group alone, then the minimum."""
    group = np.zeros(len(x), int) if group is None else group
    out = np.full(len(points), no_support, dtype=np.float64)
    for g in np.unique(group):
        m = group == g
        xs, rs, hs = x[m], r[m], h[m]
        d2 = ((points[:, None, :] - xs[None, :, :]) ** 2).sum(-1)
        w = np.where(d2 < hs[None, :] ** 2, (1 - d2 / hs[None, :] ** 2) ** 3, 0.0)
        sw = w.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            phi = np.linalg.norm(points - (w @ xs) / sw[:, None], axis=1) - (w @ rs) / sw
        out = np.where(sw > 0, np.minimum(out, phi), out)
    return out


def dense_from_tiles(tiles, arr, fill):
    """Embed (m, 8, 8, 8) tile data in a dense array over the tiles' box with a one-voxel margin."""
    lo = tiles.min(0) * TILE - 1
    hi = tiles.max(0) * TILE + TILE + 1
    out = np.full(tuple(hi - lo), fill, dtype=arr.dtype)
    present = np.zeros(out.shape, bool)
    for t, o in enumerate(tiles * TILE - lo):
        out[o[0]:o[0] + 8, o[1]:o[1] + 8, o[2]:o[2] + 8] = arr[t]
        present[o[0]:o[0] + 8, o[1]:o[1] + 8, o[2]:o[2] + 8] = True
    return out, present, lo


def back_to_tiles(tiles, dense, lo):
    o = tiles * TILE - lo
    return np.stack([dense[a:a + 8, b:b + 8, c:c + 8] for a, b, c in o])


def shifted(a, axis, step, fill):
    """a at index + step along axis (fill past the edge)."""
    out = np.full_like(a, fill)
    src = [slice(None)] * 3
    dst = [slice(None)] * 3
    if step > 0:
        src[axis], dst[axis] = slice(1, None), slice(None, -1)
    else:
        src[axis], dst[axis] = slice(None, -1), slice(1, None)
    out[tuple(dst)] = a[tuple(src)]
    return out


def ref_interface(phi, dx, bg):
    """|phi| / |grad phi| capped by the nearest axis crossing, beside sign changes (inf: unreached voxel)."""
    p = phi.astype(np.float64)
    neg = p < 0
    theta = np.full(p.shape, np.inf)
    g2 = np.zeros(p.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        for axis in range(3):
            lo, hi = shifted(p, axis, -1, np.inf), shifted(p, axis, 1, np.inf)
            for q in (lo, hi):
                th = dx * (p / (p - np.minimum(q, bg)))
                theta = np.where((q < 0) != neg, np.minimum(theta, th), theta)
            fl, fh, fp = np.isfinite(lo), np.isfinite(hi), np.isfinite(p)
            g = np.where(fl & fh, (hi - lo) / (2 * dx),
                         np.where(fl & fp, (p - lo) / dx, np.where(fh & fp, (hi - p) / dx, 0.0)))
            g2 += np.where(np.isfinite(g), g, 0.0) ** 2
        d = np.where(g2 > 0, np.minimum(theta, np.abs(p) / np.sqrt(g2)), theta)
    hit = theta < np.inf
    return np.where(hit, np.minimum(d, bg), bg).astype(np.float32), hit


def ref_redistance(dist, fixed, present, dx, bg):
    """Jacobi Godunov sweeps on a dense array; voxels of absent tiles stay at bg."""
    a = dist.astype(np.float32)
    while True:
        u = [np.minimum(shifted(a, ax, -1, bg), shifted(a, ax, 1, bg)).astype(np.float64) for ax in range(3)]
        s = np.sort(np.stack(u), axis=0)
        s0, s1, s2 = s
        v = s0 + dx
        two = 0.5 * (s0 + s1 + np.sqrt(np.maximum(0.0, 2 * dx * dx - (s0 - s1) ** 2)))
        ss = s0 + s1 + s2
        three = (ss + np.sqrt(np.maximum(0.0, ss * ss - 3 * (s0 * s0 + s1 * s1 + s2 * s2 - dx * dx)))) / 3
        v = np.where(v > s1, np.where(two > s2, three, two), v)
        new = np.minimum(a, np.minimum(v, bg)).astype(np.float32)
        new = np.where(fixed | ~present, a, new)
        if np.array_equal(new, a):
            return a
        a = new


def small_cluster(seed=0, n=60):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 2.5 * R_P, (n, 3)) + 0.37 * R_P
    r = rng.uniform(0.6, 1.2, n) * R_P
    return x, r


def tiles_for(x, r, dx, half_width=3.0, kernel_scale=3.5):
    """The builder's tile bookkeeping, by its own steps (inputs for the kernel comparisons)."""
    h = r * kernel_scale
    reach = np.maximum(h, r + (half_width + 1) * dx)
    lo = np.floor_divide(np.ceil((x - reach[:, None]) / dx).astype(np.int64), TILE)
    hi = np.floor_divide(np.floor((x + reach[:, None]) / dx).astype(np.int64), TILE)
    span = hi - lo + 1
    offsets = np.concatenate([[0], np.cumsum(span.prod(1))]).astype(np.int64)
    keys = np.empty(offsets[-1], np.int64)
    owner = np.empty(offsets[-1], np.int64)
    L._fill_pairs(lo, span, offsets, keys, owner)
    order = np.argsort(keys, kind="stable")
    tile_keys, first = np.unique(keys[order], return_index=True)
    starts = np.append(first, len(keys)).astype(np.int64)
    return lo, span, keys, owner, order, tile_keys, starts, h


# ------------------------------------------------------------------------------- kernels vs references

def test_fill_pairs_matches_reference():
    x, r = small_cluster(1, 25)
    lo, span, keys, owner, *_ = tiles_for(x, r, DX)
    rk, ro = ref_pairs(lo, span)
    np.testing.assert_array_equal(keys, rk)
    np.testing.assert_array_equal(owner, ro)


@pytest.mark.parametrize("grouped", [False, True])
def test_zb_kernel_matches_brute_force(grouped):
    x, r = small_cluster(2)
    group = np.zeros(len(x), np.int64)
    if grouped:
        # three bubbles, particles given bubble by bubble as particle_level_set orders them
        group = np.sort(np.random.default_rng(9).integers(0, 3, len(x)))
    *_, owner, order, tile_keys, starts, h = tiles_for(x, r, DX)
    tiles = L._unpack(tile_keys)
    phi = np.empty((len(tiles), 8, 8, 8), np.float32)
    L._zb_tiles(tiles, starts, np.ascontiguousarray(owner[order]), group, x, r, h, DX, 7.0, phi)
    pts = (tiles[:, None, :] * TILE + np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1)
           .reshape(1, -1, 3)).reshape(-1, 3) * DX
    ref = ref_zb(pts, x, r, h, 7.0, group).reshape(phi.shape)
    assert (ref == 7.0).any() and (ref < 0).any()          # the comparison covers both cases
    if grouped:
        assert not np.allclose(ref, ref_zb(pts, x, r, h, 7.0).reshape(phi.shape))
    np.testing.assert_allclose(phi, ref, rtol=1e-6, atol=1e-6 * R_P)


def _random_tiles(seed):
    """A cluster of tiles (some absent) holding a smooth field with sign changes, for the stencil kernels."""
    rng = np.random.default_rng(seed)
    tiles = np.array([(i, j, k) for i in range(-1, 2) for j in range(0, 2) for k in range(-1, 1)
                      if rng.random() < 0.8], np.int64)
    tiles = L._unpack(np.unique(L._pack(tiles)))
    ijk = tiles[:, None, :] * TILE + np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(1, -1, 3)
    c = np.array([0.5, 7.3, -3.1])
    phi = (np.linalg.norm(ijk - c, axis=-1) - 6.2 + 0.8 * np.sin(ijk[..., 0] * 0.7)) * DX
    phi[phi > 4 * DX] = np.inf                  # voxels no particle reaches, as _zb_tiles marks them
    return tiles, phi.reshape(-1, 8, 8, 8).astype(np.float32)


def test_halo_matches_dense_embedding():
    tiles, phi = _random_tiles(3)
    nbr = L.tile_neighbours(L._pack(tiles))
    dense, present, lo = dense_from_tiles(tiles, phi, np.float32(-5.0))
    h = np.empty((10, 10, 10))
    for t in range(len(tiles)):
        L._halo(phi, nbr, t, -5.0, h)
        o = tiles[t] * TILE - lo
        ref = dense[o[0] - 1:o[0] + 9, o[1] - 1:o[1] + 9, o[2] - 1:o[2] + 9]
        inner = np.s_[1:9, 1:9, 1:9]
        np.testing.assert_array_equal(h[inner], ref[inner])
        for axis in range(3):
            for end in (0, 9):
                face = [slice(1, 9)] * 3
                face[axis] = end
                np.testing.assert_array_equal(h[tuple(face)], ref[tuple(face)])


def test_tile_neighbours_match_lookup():
    tiles, _ = _random_tiles(4)
    nbr = L.tile_neighbours(L._pack(tiles))
    index = {tuple(t): i for i, t in enumerate(tiles)}
    for i, t in enumerate(tiles):
        for f in range(6):
            d = np.zeros(3, np.int64)
            d[f // 2] = 1 if f % 2 else -1
            assert nbr[i, f] == index.get(tuple(t + d), -1)


def test_interface_distance_matches_reference():
    tiles, phi = _random_tiles(5)
    nbr = L.tile_neighbours(L._pack(tiles))
    bg = float(np.float32(3 * DX))
    dist = np.empty_like(phi)
    fixed = np.empty(phi.shape, bool)
    L._interface_distance(phi, nbr, DX, bg, dist, fixed)
    dense, present, lo = dense_from_tiles(tiles, phi, np.float32(np.inf))
    rd, rf = ref_interface(dense, DX, bg)
    assert fixed.any() and not fixed.all()
    np.testing.assert_array_equal(fixed, back_to_tiles(tiles, rf, lo))
    np.testing.assert_allclose(dist, back_to_tiles(tiles, rd, lo), rtol=1e-6, atol=1e-9)


def test_redistance_matches_reference():
    tiles, phi = _random_tiles(6)
    nbr = L.tile_neighbours(L._pack(tiles))
    bg = float(np.float32(3 * DX))
    dist = np.empty_like(phi)
    fixed = np.empty(phi.shape, bool)
    L._interface_distance(phi, nbr, DX, bg, dist, fixed)
    got = L.redistance(dist, fixed, nbr, DX, bg)
    dd, present, lo = dense_from_tiles(tiles, dist, np.float32(bg))
    df, _, _ = dense_from_tiles(tiles, fixed, False)
    ref = back_to_tiles(tiles, ref_redistance(dd, df, present, DX, bg), lo)
    assert (got < bg).sum() > 2 * fixed.sum()               # sweeps did reach past the crossings
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)


def test_same_bits_whatever_the_thread_count():
    x, r = small_cluster(7, 300)
    before = set_threads(None)
    try:
        set_threads(1)
        a = particle_level_set(x, r, DX)
        set_threads(2)
        b = particle_level_set(x, r, DX)
    finally:
        set_threads(before)
    np.testing.assert_array_equal(a.origins, b.origins)
    assert a.values.tobytes() == b.values.tobytes()


# ---------------------------------------------------------------------------------- the surface it gives

@pytest.fixture(scope="module")
def ball():
    radius = 10 * R_P
    x = lattice_ball(radius)
    return radius, x, particle_level_set(x, R_P, DX)


def test_packed_ball_is_a_sphere_of_its_radius(ball):
    radius, x, ls = ball
    ijk = voxel_centres(ls)
    v = ls.values.reshape(-1)
    exact = np.linalg.norm(ijk * DX, axis=1) - radius
    band = np.abs(v) < ls.background
    err = (v[band] - exact[band]) / DX
    assert band.sum() > 5000
    assert abs(err.mean()) < 0.5 and np.abs(err).max() < 1.5      # in voxels


def test_packed_ball_encloses_its_volume(ball):
    radius, x, ls = ball
    assert len(ls.interior) > 0                       # the deep inside is tiles without values
    # an axis-aligned lattice ball: its particles' own volume, (2r)^3 each, to 3 % (measured -2.2 %)
    assert ls.inside_volume() == pytest.approx(len(x) * (2 * R_P) ** 3, rel=0.03)


def rotated_lattice_ball(n: int, seed: int) -> np.ndarray:
    """About n particles of spacing 2 R_P on a randomly rotated cubic lattice, within a ball at the origin."""
    q = np.random.default_rng(seed).normal(size=4)
    w, a, b, c = q / np.linalg.norm(q)
    rot = np.array([[1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)],
                    [2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)],
                    [2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)]])
    g = R_P * (2 * np.arange(-12, 12) + 1)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) @ rot.T
    return p[np.linalg.norm(p, axis=1) < (n * (2 * R_P) ** 3 * 3 / (4 * np.pi)) ** (1 / 3)]


@pytest.mark.parametrize("n", [280, 500])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_packed_balls_enclose_their_particles_volume_to_one_percent(n, seed):
    """The default kernel radius (3.5 r) makes the surface enclose N (2r)^3 (the module docstring's
    claim): measured -0.5 to +0.9 % over these six balls; 1.5 % leaves 0.6 % for the voxel count's
    dependence on the lattice's rotation. 3 r gains 3-4 % and 4 r loses 5-7 %."""
    x = rotated_lattice_ball(n, seed)
    ls = particle_level_set(x, R_P, DX)
    assert ls.inside_volume() == pytest.approx(len(x) * (2 * R_P) ** 3, rel=0.015)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_packed_ball_is_smooth(seed):
    """The kernel's job: a 280-particle ball's zero set is a sphere to 0.28 voxel rms, read off the
    voxels within half a voxel of it (measured 0.250-0.252; 3 r gives 0.31, 2.5 r 0.39)."""
    ls = particle_level_set(rotated_lattice_ball(280, seed), R_P, DX)
    v = ls.values.reshape(-1)
    near = np.abs(v) < 0.5 * DX
    radius = np.linalg.norm(voxel_centres(ls)[near] * DX, axis=1) - v[near]
    assert near.sum() > 1000
    assert radius.std() < 0.28 * DX


def test_signs_inside_and_outside(ball):
    radius, x, ls = ball
    g = np.arange(-int(1.6 * radius / DX), int(1.6 * radius / DX) + 1, 3)
    ijk = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    d = np.linalg.norm(ijk * DX, axis=1)
    v = ls.sample(ijk)
    assert (v[d < radius - 2 * DX] < 0).all()
    assert (v[d > radius + 2 * DX] > 0).all()
    assert v[np.argmin(d)] == -ls.background                     # the centre is in an interior tile
    assert ls.sample(np.array([[10_000, 0, 0]]))[0] == ls.background


def test_band_is_a_distance(ball):
    radius, x, ls = ball
    grid = ls.sample(voxel_centres(ls)).reshape(-1, 8, 8, 8)
    # central differences inside tiles, where all six values are in the band
    g = [(np.roll(grid, -1, a) - np.roll(grid, 1, a))[:, 1:-1, 1:-1, 1:-1] / (2 * DX) for a in (1, 2, 3)]
    norm = np.sqrt(sum(c**2 for c in g))
    inner = np.abs(grid[:, 1:-1, 1:-1, 1:-1]) < ls.background - 2 * DX
    assert inner.sum() > 1000
    assert np.median(np.abs(norm[inner] - 1)) < 0.05
    assert np.quantile(np.abs(norm[inner] - 1), 0.95) < 0.2


def test_band_is_clamped_and_tiles_aligned(ball):
    radius, x, ls = ball
    assert ls.values.dtype == np.float32 and ls.origins.dtype == np.int32
    assert ls.values.shape == (len(ls.origins), 8, 8, 8)
    assert (np.abs(ls.values) <= ls.background).all()
    assert (np.abs(ls.values) < ls.background).reshape(len(ls), -1).any(1).all()   # band tiles only
    assert (ls.origins % TILE == 0).all() and (ls.interior % TILE == 0).all()
    keys = L._pack(ls.origins // TILE)
    assert (np.diff(keys) > 0).all()                           # sorted, unique
    assert ls.background == np.float32(3 * DX)


def test_lone_particle_is_its_sphere():
    c = np.array([[0.3e-3, -0.2e-3, 0.1e-3]])
    ls = particle_level_set(c, 2 * R_P, DX)
    ijk = voxel_centres(ls)
    v = ls.values.reshape(-1)
    exact = np.linalg.norm(ijk * DX - c, axis=1) - 2 * R_P
    band = np.abs(v) < ls.background
    # a tenth of a voxel next to the surface, half a voxel across the band (first-order Eikonal)
    near = band & (np.abs(exact) < 0.5 * DX)
    assert np.abs(v[near] - exact[near]).max() < 0.1 * DX
    assert np.abs(v[band] - exact[band]).max() < 0.5 * DX


def test_separate_bubbles_stay_separate():
    a, b = np.array([0.0, 0.0, 0.0]), np.array([0.02, 0.0, 0.0])
    x = np.concatenate([lattice_ball(3 * R_P, centre=a), lattice_ball(3 * R_P, centre=b)])
    ls = particle_level_set(x, R_P, DX)
    mid = np.rint(np.array([[0.01, 0.0, 0.0], a, b]) / DX).astype(np.int64)
    v = ls.sample(mid)
    assert v[0] == ls.background and v[1] < 0 and v[2] < 0


def zero_set_radius(ls, centre=(0.0, 0.0, 0.0)):
    """Mean distance from ``centre`` of the surface, read off the voxels within half a voxel of it."""
    v = ls.values.reshape(-1)
    near = np.abs(v) < 0.5 * ls.voxel_size
    return float(np.mean(np.linalg.norm(voxel_centres(ls)[near] * ls.voxel_size - centre, axis=1) - v[near]))


def test_bubbles_two_radii_apart_are_not_bridged():
    """Averaged together, two bubbles with a gap of 2 r get a sheet of air in the gap; apart, they do not."""
    c = 5 * R_P + R_P                                       # surfaces at x = -r and x = +r
    x = np.concatenate([lattice_ball(5 * R_P, centre=(-c, 0, 0)), lattice_ball(5 * R_P, centre=(c, 0, 0))])
    ids = np.repeat([4, 9], len(x) // 2)
    gap = np.array([[0, 0, 0], [0, 1, 0], [0, 0, -1]])       # voxels in the middle of the gap
    assert (particle_level_set(x, R_P, DX).sample(gap) < 0).any()
    apart = particle_level_set(x, R_P, DX, bubble_ids=ids)
    assert (apart.sample(gap) > 0).all()
    # away from the gap, beyond the other bubble's reach, the union is the bubble built alone
    one = particle_level_set(x[ids == 4], R_P, DX)
    ijk = voxel_centres(one)
    left = ijk[:, 0] * DX < -2.2 * R_P
    assert left.sum() > 5000
    np.testing.assert_array_equal(apart.sample(ijk[left]), one.sample(ijk[left]))


def test_radius_moves_the_surface():
    x = lattice_ball(6 * R_P)
    h = 3.5 * R_P
    small = zero_set_radius(particle_level_set(x, R_P, DX, kernel_radius=h))
    big = zero_set_radius(particle_level_set(x, 1.5 * R_P, DX, kernel_radius=h))
    assert big - small == pytest.approx(0.5 * R_P, abs=0.2 * R_P)


def test_far_from_the_origin_keeps_precision():
    x = lattice_ball(5 * R_P)
    here = particle_level_set(x, R_P, DX)
    shift = np.array([8192, -4096, 2048]) * TILE * DX           # a whole number of tiles away
    there = particle_level_set(x + shift, R_P, DX)
    np.testing.assert_array_equal(there.origins - here.origins, np.broadcast_to(
        np.rint(shift / DX).astype(np.int32), here.origins.shape))
    np.testing.assert_allclose(there.values, here.values, atol=1e-4 * DX)


def test_empty_input_gives_empty_level_set():
    ls = particle_level_set(np.empty((0, 3)), np.empty(0), DX)
    assert len(ls) == 0 and ls.values.shape == (0, 8, 8, 8) and ls.interior.shape == (0, 3)
    assert ls.inside_volume() == 0.0
    assert ls.sample(np.zeros((1, 3), np.int64))[0] == ls.background


@pytest.mark.parametrize("kw, match", [
    (dict(x=np.zeros((2, 2))), "x must be"),
    (dict(x=np.full((1, 3), np.nan)), "non-finite"),
    (dict(r=-1.0), "positive"),
    (dict(voxel_size=0.0), "voxel_size"),
    (dict(half_width=1.0), "half_width"),
    (dict(kernel_radius=R_P), "kernel_radius"),
    (dict(bubble_ids=np.zeros(2, int)), "bubble_ids"),
    (dict(bubble_ids=np.zeros(1)), "bubble_ids"),
])
def test_bad_input_is_refused(kw, match):
    args = dict(x=np.zeros((1, 3)), r=R_P, voxel_size=DX)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        particle_level_set(**args)


def test_too_fine_a_voxel_is_refused():
    with pytest.raises(ValueError, match="too fine"):
        particle_level_set(np.zeros((1, 3)), 1.0, 1e-4)
