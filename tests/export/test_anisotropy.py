"""Yu & Turk's anisotropic kernels: each kernel against a plain-NumPy reference, and the surfaces they give."""

from __future__ import annotations

import numpy as np
import pytest

from bubblebatch.bubbles.neighbours import find_neighbours
from bubblebatch.export import anisotropy as A
from bubblebatch.export import levelset as L
from bubblebatch.export.anisotropy import AnisotropicKernels, anisotropic_kernels
from bubblebatch.export.levelset import TILE, particle_level_set
from bubblebatch.jit import set_threads

R_P = 1.0e-3                          # half the packing spacing, m
S = 2 * R_P                           # packing spacing
DX = R_P / 1.5                        # the shot default voxel
R_V = R_P * (6 / np.pi) ** (1 / 3)    # radius of the sphere of one cell's volume S^3 (what export.frame passes)
ANISO = dict(method="anisotropic")


def rotation(seed):
    q = np.random.default_rng(seed).normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def packed_ellipsoid(a, c, seed=0, jitter=0.0):
    """Cell centres of a randomly rotated, shifted cubic lattice (spacing S) in the spheroid (a, a, c)."""
    rng = np.random.default_rng(seed)
    m = int(np.ceil(a / S)) + 2
    g = S * (np.arange(-m, m) + 0.5)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    p = p @ rotation(seed).T + rng.uniform(-0.5, 0.5, 3) * S
    p = p + rng.uniform(-jitter, jitter, p.shape) * S
    return p[(p[:, 0] ** 2 + p[:, 1] ** 2) / a**2 + p[:, 2] ** 2 / c**2 < 1]


def neighbour_lists(x, h):
    nb = find_neighbours(x, h)
    return nb.offsets, nb.indices


def small_cloud(seed=0, n=80):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 2.0 * S, (n, 3)) * np.array([1.0, 1.0, 0.4]) + 0.3 * S
    h = rng.uniform(0.8, 1.2, n) * 6 * R_V
    group = np.sort(rng.integers(0, 3, n)).astype(np.int64)
    return x, h, group


# ---------------------------------------------------------------------------------- NumPy references

def ref_moments(x, h, group):
    """Weighted mean, covariance and neighbour count of every particle, by brute force over all pairs."""
    d = x[None, :, :] - x[:, None, :]
    s = np.linalg.norm(d, axis=-1) / h[:, None]
    w = np.where((s < 1) & (group[None, :] == group[:, None]), 1 - s**3, 0.0)
    sw = w.sum(1)
    mean = (w @ x) / sw[:, None]
    e = x[None, :, :] - mean[:, None, :]
    cov = np.einsum("ij,ija,ijb->iab", w, e, e) / sw[:, None, None]
    return mean, cov, (w > 0).sum(1) - 1


def ref_kernel(c, count, h, floor, p: AnisotropicKernels):
    """G_i by the paper's recipe with NumPy's SVD."""
    u, sv, _ = np.linalg.svd(c)
    if count > p.n_eps and sv[0] > 0:
        st = np.maximum(p.k_s * np.maximum(sv, sv[0] / p.k_r) / (A.SIGMA_ISO * h * h), floor)
    else:
        u, st = np.eye(3), np.full(3, p.k_n)
    return (u / st) @ u.T / h


def ref_field(points, k: A.Kernels, group, iso, cap, no_support):
    """(iso^1/3 - f^1/3) / |grad f^1/3| per bubble, clamped to +-cap, minimum over bubbles; brute force."""
    out = np.full(len(points), no_support)
    for gid in np.unique(group):
        m = group == gid
        e = points[:, None, :] - k.centres[m][None, :, :]                     # x - c_j
        me = np.einsum("jab,pjb->pja", k.metric[m], e)
        q = np.einsum("pja,pja->pj", e, me)
        u = np.where(q < 1, 1 - q, 0.0)
        f = (k.weight[m] * u**3).sum(1)
        grad = -6 * np.einsum("j,pj,pja->pa", k.weight[m], u**2, me)
        with np.errstate(divide="ignore", invalid="ignore"):
            gn = np.linalg.norm(grad, axis=1) / (3 * np.cbrt(f) ** 2)
            num = np.cbrt(iso) - np.cbrt(f)
            v = np.where(np.abs(num) < cap * gn, num / gn, np.sign(num) * cap)
        out = np.where(f > 0, np.minimum(out, v), out)
    return out


# ------------------------------------------------------------------------------- kernels vs references

def test_weighted_moments_match_brute_force():
    x, h, group = small_cloud(1)
    off, idx = neighbour_lists(x, h)
    mean, cov, count = np.empty((len(x), 3)), np.empty((len(x), 3, 3)), np.empty(len(x), np.int64)
    A.weighted_moments(x, h, group, off, idx, mean, cov, count)
    rm, rc, rn = ref_moments(x, h, group)
    assert rn.min() <= 6 < rn.max()                     # both sides of n_eps in the comparison
    np.testing.assert_array_equal(count, rn)
    np.testing.assert_allclose(mean, rm, rtol=0, atol=1e-12 * S)
    np.testing.assert_allclose(cov, rc, rtol=0, atol=1e-10 * S**2)


def test_other_bubbles_are_left_out_of_the_covariance():
    x, h, group = small_cloud(2)
    off, idx = neighbour_lists(x, h)
    both = anisotropic_kernels(x, np.full(len(x), S**3), h, group, off, idx)
    m = group == 1
    alone = anisotropic_kernels(x[m], np.full(m.sum(), S**3), h[m], group[m], *neighbour_lists(x[m], h[m]))
    mixed = anisotropic_kernels(x, np.full(len(x), S**3), h, np.zeros_like(group), off, idx)
    np.testing.assert_allclose(both.g[m], alone.g, rtol=1e-12)
    assert not np.allclose(both.g[m], mixed.g[m])


def _spd_cases():
    rng = np.random.default_rng(3)
    cases = [np.zeros((3, 3)), np.eye(3) * 2e-7, np.diag([3.0, 1.0, 1.0]), np.diag([1.0, 1.0, 3.0]),
             np.diag([1e-7, 4e-8, 4e-8]), np.diag([5.0, 0.0, 0.0])]
    for k in range(200):
        m = rng.normal(size=(3, 3))
        cases.append(m @ m.T * 10.0 ** rng.uniform(-9, 0))
        r = rotation(k)
        cases.append(r @ np.diag(rng.choice([1.0, 1.0, 0.25, 1e-3], 3)) @ r.T)   # repeated eigenvalues
    return cases


def test_sym_eig3_matches_numpy():
    w, v = np.empty(3), np.empty((3, 3))
    for a in _spd_cases():
        A.sym_eig3(a, w, v)
        ref = np.linalg.eigvalsh(a)[::-1]
        scale = max(np.abs(a).max(), 1e-300)
        np.testing.assert_allclose(w, ref, rtol=0, atol=1e-14 * scale)
        assert (np.diff(w) <= 0).all()
        np.testing.assert_allclose(v.T @ v, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(v @ np.diag(w) @ v.T, a, rtol=0, atol=1e-14 * scale)


def test_kernel_matrices_match_the_svd_recipe():
    rng = np.random.default_rng(4)
    p = AnisotropicKernels(k_r=3.0, k_s=0.8, k_n=0.3, n_eps=5, min_axis=0.9)
    cov = np.array(_spd_cases()[:120]) * 1e-6
    n = len(cov)
    count = rng.integers(0, 12, n)
    h = rng.uniform(3e-3, 5e-3, n)
    floor = rng.uniform(0.0, 0.4, n)
    g, metric, det, ext = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n), np.empty((n, 3))
    A.kernel_matrices(cov, count, h, floor, p.k_r, p.k_s, p.k_n, p.n_eps, g, metric, det, ext)
    for i in range(n):
        ref = ref_kernel(cov[i], count[i], h[i], floor[i], p)
        np.testing.assert_allclose(g[i], ref, rtol=1e-9, atol=1e-9 / h[i])
        np.testing.assert_allclose(metric[i], ref.T @ ref, rtol=1e-9, atol=1e-9 / h[i] ** 2)
        assert det[i] == pytest.approx(np.linalg.det(ref), rel=1e-9)
        # the support |G d| < 1 reaches x_a = e_a^T G^-1 u, at most sqrt((G^-1 G^-T)_aa)
        inv = np.linalg.inv(ref)
        np.testing.assert_allclose(ext[i], np.sqrt(np.diag(inv @ inv.T)), rtol=1e-9)


def test_yt_tiles_match_brute_force_field():
    x, h, group = small_cloud(5, 60)
    r = np.full(len(x), R_V)
    k = L._anisotropic_kernels(x, r, h, group, AnisotropicKernels())
    pad = 4 * DX
    lo = np.floor_divide(np.ceil((k.centres - k.extent - pad) / DX).astype(np.int64), TILE)
    hi = np.floor_divide(np.floor((k.centres + k.extent + pad) / DX).astype(np.int64), TILE)
    span = hi - lo + 1
    offsets = np.concatenate([[0], np.cumsum(span.prod(1))]).astype(np.int64)
    keys, owner = np.empty(offsets[-1], np.int64), np.empty(offsets[-1], np.int64)
    L._fill_pairs(lo, span, offsets, keys, owner)
    order = np.argsort(keys, kind="stable")
    tile_keys, first = np.unique(keys[order], return_index=True)
    starts = np.append(first, len(keys)).astype(np.int64)
    tiles = L._unpack(tile_keys)
    phi = np.empty((len(tiles), 8, 8, 8), np.float32)
    cap = 3 * DX
    L._yt_tiles(tiles, starts, np.ascontiguousarray(owner[order]), group, k.centres, k.metric, k.weight,
                k.extent, DX, A.ISO, cap, 7.0, phi)
    pts = (tiles[:, None, :] * TILE + np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1)
           .reshape(1, -1, 3)).reshape(-1, 3) * DX
    ref = ref_field(pts, k, group, A.ISO, cap, 7.0).reshape(phi.shape)
    assert (ref == 7.0).any() and (ref < 0).any() and (np.abs(ref) == cap).any()
    np.testing.assert_allclose(phi, ref, rtol=1e-5, atol=1e-6 * DX)


def test_smoothing_moves_centres_towards_the_weighted_mean():
    x, h, group = small_cloud(6)
    off, idx = neighbour_lists(x, h)
    mean, _, _ = ref_moments(x, h, group)
    k = anisotropic_kernels(x, np.full(len(x), S**3), h, group, off, idx, AnisotropicKernels(smoothing=0.9))
    np.testing.assert_allclose(k.centres, 0.1 * x + 0.9 * mean, rtol=0, atol=1e-12 * S)
    still = anisotropic_kernels(x, np.full(len(x), S**3), h, group, off, idx)
    assert np.array_equal(still.centres, x)


@pytest.mark.parametrize("fn", ["weighted_moments", "kernel_matrices"])
def test_serial_and_threaded_builds_give_the_same_bits(fn):
    x, h, group = small_cloud(7, 300)
    off, idx = neighbour_lists(x, h)
    n = len(x)
    mean, cov, count = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n, np.int64)
    A.weighted_moments(x, h, group, off, idx, mean, cov, count)
    if fn == "weighted_moments":
        def run(build):
            out = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n, np.int64)
            build(x, h, group, off, idx, *out)
            return out
    else:
        def run(build):
            out = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty(n), np.empty((n, 3))
            build(cov, count, h, np.full(n, 0.2), 4.0, 0.7, 0.25, 6, *out)
            return out
    kern = getattr(A, fn)
    before = set_threads(None)
    try:
        set_threads(1)
        one = run(kern.parallel)
        set_threads(2)
        two = run(kern.parallel)
    finally:
        set_threads(before)
    serial = run(kern.serial)
    for a, b, c in zip(one, two, serial):
        assert a.tobytes() == b.tobytes() == c.tobytes()


def test_level_set_has_the_same_bits_whatever_the_thread_count():
    x = packed_ellipsoid(4 * S, 2 * S, seed=8, jitter=0.2)
    ids = (x[:, 0] > 0).astype(np.int64)
    before = set_threads(None)
    try:
        set_threads(1)
        a = particle_level_set(x, R_V, DX, bubble_ids=ids, **ANISO)
        set_threads(2)
        b = particle_level_set(x, R_V, DX, bubble_ids=ids, **ANISO)
    finally:
        set_threads(before)
    np.testing.assert_array_equal(a.origins, b.origins)
    np.testing.assert_array_equal(a.interior, b.interior)
    assert a.values.tobytes() == b.values.tobytes()


# ------------------------------------------------------------------------------- the kernels' shapes

def test_interior_of_a_cubic_lattice_gets_isotropic_kernels_of_radius_k_s_R():
    """A cubic lattice's second moments are isotropic in any orientation: G = I / (k_s R) up to rounding."""
    g = S * (np.arange(-8, 8) + 0.5)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) @ rotation(9).T
    h = np.full(len(x), 6 * R_V)
    k = anisotropic_kernels(x, np.full(len(x), S**3), h, np.zeros(len(x), np.int64), *neighbour_lists(x, h))
    deep = np.abs(x @ rotation(9)).max(1) < 8 * S - h[0]         # a full neighbourhood inside the block
    assert deep.sum() >= 8
    sv = np.linalg.svd(k.g[deep], compute_uv=False)
    assert (sv[:, 0] / sv[:, 2]).max() < 1 + 1e-9
    # s_iso = 3/20 R^2 is the continuum's eigenvalue; the lattice's is within 5 %
    assert 1 / (sv * h[0]).mean() == pytest.approx(AnisotropicKernels().k_s, rel=0.05)
    assert (k.count[deep] > 150).all()


def test_faces_of_a_slab_get_kernels_flattened_along_the_normal():
    g = S * (np.arange(-6, 6) + 0.5)
    gz = S * (np.arange(-2, 2) + 0.5)                        # four layers
    x = np.stack(np.meshgrid(g, g, gz, indexing="ij"), -1).reshape(-1, 3)
    rot = rotation(10)
    x = x @ rot.T
    h = np.full(len(x), 6 * R_V)
    k = anisotropic_kernels(x, np.full(len(x), S**3), h, np.zeros(len(x), np.int64), *neighbour_lists(x, h))
    middle = np.abs((x @ rot)[:, :2]).max(1) < 2 * S
    normal = rot[:, 2]
    for i in np.flatnonzero(middle):
        u, sv, _ = np.linalg.svd(k.g[i])
        axes = 1 / sv                                        # semi-axes, longest last
        assert axes[0] < 0.75 * axes[2]
        assert abs(u[:, 0] @ normal) > 0.99                   # the shortest is along the normal
        assert axes[0] >= AnisotropicKernels().min_axis * S * (1 - 1e-9)


def test_particles_with_few_neighbours_get_the_isotropic_kernel():
    x = np.array([[0.0, 0, 0], [1.0 * S, 0, 0], [0, 1.2 * S, 0], [30 * S, 0, 0]])
    h = np.full(len(x), 6 * R_V)
    p = AnisotropicKernels(n_eps=1, min_axis=0.0)       # no floor: the three-particle cluster shows its shape
    k = anisotropic_kernels(x, np.full(len(x), S**3), h, np.zeros(4, np.int64), *neighbour_lists(x, h), p)
    np.testing.assert_array_equal(k.count, [2, 2, 2, 0])
    np.testing.assert_allclose(k.g[3], np.eye(3) / (p.k_n * h[3]), rtol=1e-14)
    assert not np.allclose(k.g[0], np.eye(3) * k.g[0, 0, 0])          # two neighbours > n_eps: shaped


# ---------------------------------------------------------------------------------- the surface it gives

def crossing(ls, direction):
    """Distance (m) from the origin to the outermost zero crossing of the level set along ``direction``."""
    k = np.arange(0, 80)
    v = ls.sample(k[:, None] * np.asarray(direction)[None, :])
    i = np.flatnonzero((v[:-1] < 0) & (v[1:] >= 0))[-1]
    return (k[i] + v[i] / (v[i] - v[i + 1])) * DX


@pytest.mark.parametrize("seed", [0, 1])
def test_an_oblate_ellipsoid_keeps_its_axes_and_its_volume(seed):
    """An 8 mm bubble at aspect 0.5: semi-axes 5, 5 and 2.5 spacings (15, 15 and 7.5 voxels)."""
    a, c = 5 * S, 2.5 * S
    x = packed_ellipsoid(a, c, seed)
    ls = particle_level_set(x, R_V, DX, **ANISO)
    exact = np.array([a, a, a, a, c, c])
    axes = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    ext = np.array([crossing(ls, d) for d in axes])
    assert np.abs(ext - exact).max() < 1.5 * DX, (ext - exact) / DX
    assert ext[4:].mean() / ext[:4].mean() == pytest.approx(0.5, abs=0.04)
    # measured -3.2 % (seed 0) and -0.8 % (seed 1); 5 % leaves room for the lattice's rotation
    assert ls.inside_volume() == pytest.approx(4 / 3 * np.pi * a * a * c, rel=0.05)


def test_smoothing_shrinks_a_coarse_bubble():
    """Y&T's lambda = 0.9 pulls the surface particles in: a fifth or more of a 5 x 5 x 2.5 bubble's volume."""
    a, c = 5 * S, 2.5 * S
    x = packed_ellipsoid(a, c, 2)
    plain = particle_level_set(x, R_V, DX, **ANISO).inside_volume()
    smoothed = AnisotropicKernels(smoothing=0.9)
    smooth = particle_level_set(x, R_V, DX, anisotropy=smoothed, **ANISO).inside_volume()
    assert smooth < 0.8 * plain


def test_lone_particle_is_a_sphere_of_nine_tenths_its_radius():
    """The module docstring's claim, read off the output: the voxels within half a voxel of the zero set
    put it at 0.905 r from the particle, on average to 0.005 r (measured 0.901 r: read off the voxels it
    comes out 0.004 r low), each within 0.12 voxel (measured 0.1)."""
    c = np.array([[0.3e-3, -0.2e-3, 0.1e-3]])
    r = 2 * R_P
    ls = particle_level_set(c, r, DX, **ANISO)
    a = np.stack(np.meshgrid(*[np.arange(TILE)] * 3, indexing="ij"), -1).reshape(1, -1, 3)
    ijk = (ls.origins[:, None, :].astype(np.int64) + a).reshape(-1, 3)
    v = ls.values.reshape(-1)
    near = np.abs(v) < 0.5 * DX
    radius = np.linalg.norm(ijk[near] * DX - c, axis=1) - v[near]
    assert near.sum() > 50
    assert radius.mean() == pytest.approx(0.905 * r, abs=0.005 * r)
    assert np.abs(radius - 0.905 * r).max() < 0.12 * DX


def test_separate_bubbles_stay_separate():
    """Two packed balls one spacing apart: apart by id, their union has no air in the gap."""
    b = 4 * S
    ball = packed_ellipsoid(b, b, 3)
    ball = ball[np.linalg.norm(ball, axis=1) < b - 0.5 * S]
    off = np.array([b + 0.5 * S, 0, 0])
    x = np.concatenate([ball - off, ball + off])
    ids = np.repeat([3, 7], len(ball))
    gap = np.array([[0, 0, 0], [0, 1, 0], [0, -1, 1]])
    apart = particle_level_set(x, R_V, DX, bubble_ids=ids, **ANISO)
    assert (apart.sample(gap) > 0).all()
    assert (apart.sample(np.rint(np.array([-off, off]) / DX).astype(np.int64)) < 0).all()


def test_far_from_the_origin_keeps_precision():
    x = packed_ellipsoid(3 * S, 2 * S, 4)
    here = particle_level_set(x, R_V, DX, **ANISO)
    shift = np.array([8192, -4096, 2048]) * TILE * DX
    there = particle_level_set(x + shift, R_V, DX, **ANISO)
    np.testing.assert_array_equal(there.origins - here.origins, np.broadcast_to(
        np.rint(shift / DX).astype(np.int32), here.origins.shape))
    np.testing.assert_allclose(there.values, here.values, atol=1e-4 * DX)


def test_zhu_bridson_stays_the_default():
    x = packed_ellipsoid(3 * S, 2 * S, 5)
    default = particle_level_set(x, R_V, DX)
    zb = particle_level_set(x, R_V, DX, method="zhu_bridson")
    aniso = particle_level_set(x, R_V, DX, **ANISO)
    assert default.values.tobytes() == zb.values.tobytes()
    assert default.values.shape != aniso.values.shape or not np.array_equal(default.values, aniso.values)


def test_empty_input_gives_empty_level_set():
    ls = particle_level_set(np.empty((0, 3)), np.empty(0), DX, **ANISO)
    assert len(ls) == 0 and ls.inside_volume() == 0.0


@pytest.mark.parametrize("kw, match", [
    (dict(method="marching"), "method"),
    (dict(anisotropy=AnisotropicKernels()), "anisotropy"),
])
def test_bad_method_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        particle_level_set(np.zeros((1, 3)), R_V, DX, **kw)


@pytest.mark.parametrize("kw", [dict(k_r=0.5), dict(k_s=0.0), dict(k_n=np.nan), dict(n_eps=2.5),
                                dict(smoothing=1.5), dict(min_axis=-1.0)])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        AnisotropicKernels(**kw)
