"""SPH kernels and neighbour search: each Numba kernel against a plain NumPy reference, plus the
kernel properties (partition of unity, zero gradient sum, W >= 0) and the pair forces' antisymmetry
and momentum conservation."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from scipy.spatial import cKDTree

from bubblebatch.bubbles import kernels, neighbours, sph
from bubblebatch.bubbles.emit import lattice_ball


def w_ref(r, H):
    q = np.asarray(r, float) / H
    s = 8.0 / (math.pi * H ** 3)
    return np.where(q <= 0.5, s * (6 * (q ** 3 - q ** 2) + 1), np.where(q < 1, s * 2 * (1 - q) ** 3, 0.0))


def dw_ref(r, H, eps=1e-7):
    return (w_ref(r + eps, H) - w_ref(r - eps, H)) / (2 * eps)


def block(spacing=1e-3, m=6, jitter=0.0, seed=0):
    g = np.arange(m) * spacing
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    if jitter:
        x = x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * spacing
    return x


def brute_pairs(x, support):
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    h = np.maximum(support[:, None], support[None])
    adj = (d < h) & ~np.eye(len(x), dtype=bool)
    return [set(np.flatnonzero(row)) for row in adj]


def test_cubic_kernel_matches_reference_and_is_nonnegative():
    H = 2e-3
    r = np.linspace(0, 1.2 * H, 97)
    w = np.array([kernels.cubic_w(ri, H) for ri in r])
    assert np.allclose(w, w_ref(r, H), rtol=1e-13, atol=0)
    assert (w >= 0).all()
    dw = np.array([kernels.cubic_dw(ri, H) for ri in r[1:-1]])
    assert np.allclose(dw, dw_ref(r[1:-1], H), rtol=1e-5, atol=1e-3 * abs(dw).max())
    # normalised: the integral of W over its support is 1
    rr = np.linspace(0, H, 20001)
    assert abs(np.trapz(4 * np.pi * rr ** 2 * w_ref(rr, H), rr) - 1) < 1e-6


def test_partition_of_unity_and_zero_gradient_sum_inside_a_uniform_block():
    s = 1e-3
    x = block(s, 9)
    H = 2 * s
    centre = x[np.argmin(np.linalg.norm(x - x.mean(0), axis=1))]
    d = x - centre
    r = np.linalg.norm(d, axis=1)
    vol = s ** 3
    assert abs((vol * w_ref(r, H)).sum() - 1) < 0.02
    grad = np.array([kernels.cubic_dw(ri, H) / ri * di if ri > 0 else np.zeros(3) for ri, di in zip(r, d)])
    assert np.abs(vol * grad.sum(0)).max() < 1e-9 / s


@pytest.mark.parametrize("cohesion", [0.0, 1.3], ids=["pressure", "pressure+cohesion"])
def test_pair_force_is_antisymmetric_between_particles_of_different_radii(cohesion):
    """The symmetrised gradient (grad W(x_ij, H_i) + grad W(x_ij, H_j)) / 2 of eq. (3), through the force
    kernel itself: for a lone pair of particles with different supports and densities, f_ij = -f_ji."""
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(40):
        radius = rng.uniform(0.3e-3, 0.8e-3, 2)
        support = 4 * radius
        x = np.array([[0.0, 0.0, 0.0], rng.normal(size=3)])
        x[1] *= rng.uniform(0.05, 0.99) * support.max() / np.linalg.norm(x[1])
        mass = 1.2 * (2 * radius) ** 3
        nb = neighbours.find_neighbours(x, support)
        rho = sph.density(x, mass, support, nb.offsets, nb.indices)
        f = sph.pressure_cohesion_force(x, mass, rho, support, nb.offsets, nb.indices, 500.0, cohesion, 1.2)
        r = np.linalg.norm(x[1])
        if r >= support.min():  # only one of the two kernels reaches: the case an unsymmetrised one gets wrong
            checked += 1
        assert np.abs(f[0]).max() > 0
        np.testing.assert_allclose(f[0], -f[1], rtol=1e-13, atol=0)
        # along the line of centres, as a central pair force must be
        assert np.linalg.norm(np.cross(f[0], x[1])) <= 1e-12 * np.linalg.norm(f[0]) * r
    assert checked >= 5


@pytest.mark.parametrize("adaptive", [False, True])
def test_neighbour_lists_equal_brute_force(adaptive):
    x = block(1e-3, 7, jitter=0.3, seed=2)
    support = np.full(len(x), 2e-3)
    if adaptive:
        support[::3] = 3.1e-3
    nb = neighbours.find_neighbours(x, support)
    ref = brute_pairs(x, support)
    for i in range(len(x)):
        row = nb.row(i)
        assert np.all(np.diff(row) > 0), "a row is sorted by j, without duplicates"
        assert set(row.tolist()) == ref[i]


def test_neighbour_rows_that_overflow_their_capacity_are_retried():
    x = block(1e-3, 6, jitter=0.2, seed=3)
    support = np.full(len(x), 2e-3)
    nb = neighbours.find_neighbours(x, support, capacity=4)
    ref = brute_pairs(x, support)
    assert all(set(nb.row(i).tolist()) == ref[i] for i in range(len(x)))
    assert max(len(r) for r in ref) > 4


def test_neighbour_search_handles_far_apart_particles_with_small_memory():
    x = np.array([[0.0, 0.0, 0.0], [1e-3, 0, 0], [100.0, 50.0, -30.0], [100.0, 50.0015, -30.0]])
    nb = neighbours.find_neighbours(x, np.full(4, 2e-3))
    assert [set(nb.row(i).tolist()) for i in range(4)] == [{1}, {0}, {3}, {2}]


def _moving_cloud(steps, seed):
    """Positions of a jittered block that drifts (4 mm a step, far past any skin) while its particles
    wander 0.02-0.1 mm a step about the drift, then loses a particle and changes a support."""
    rng = np.random.default_rng(seed)
    x = block(1e-3, 7, jitter=0.3, seed=seed)
    support = np.where(rng.random(len(x)) < 0.2, 2.6e-3, 2e-3)
    pid = np.arange(len(x))
    for k in range(steps):
        x = x + np.array([0.0, 4e-3, 0.0]) + rng.normal(scale=rng.uniform(2e-5, 1e-4), size=x.shape)
        if k == steps // 2:  # a particle leaves
            x, support, pid = x[1:], support[1:], pid[1:]
        if k == 3 * steps // 4:
            support = support.copy()
            support[5] = 2.2e-3
        yield x, support, pid


@pytest.mark.parametrize("skin", [0.0, 0.3, 1.0])
def test_kept_neighbour_lists_are_a_fresh_search_bit_for_bit(skin):
    """NeighbourList gives find_neighbours' rows and density at every step, whenever it last searched,
    and searches again when particles leave or change support; with a skin it searches less."""
    lists = neighbours.NeighbourList(skin)
    steps = 0
    for x, support, pid in _moving_cloud(40, seed=5):
        mass = 1e-9 * support / 2e-3
        kept = lists.find(x, support, pid, mass=mass)
        fresh = neighbours.find_neighbours(x, support, mass=mass)
        np.testing.assert_array_equal(kept.offsets, fresh.offsets)
        np.testing.assert_array_equal(kept.indices, fresh.indices)
        np.testing.assert_array_equal(kept.density, fresh.density)
        steps += 1
    if skin == 0.0:
        assert lists.searches == steps
    else:  # measured: 0.3 -> 15 searches, 1.0 -> 3 (the first, the departure and the support change)
        assert 3 <= lists.searches <= 0.4 * steps


def test_a_search_while_particles_are_added_keeps_nothing_and_sums_the_density_over_its_own_rows():
    """NeighbourList.find(churn=True): the same pairs as find_neighbours, rows in the cells' order, the
    density of exactly those rows (sph.density's bits), and no list kept for the next call."""
    x = block(1e-3, 7, jitter=0.3, seed=8)
    support = np.full(len(x), 2e-3)
    support[::4] = 2.7e-3
    mass = np.linspace(1e-9, 2e-9, len(x))
    lists = neighbours.NeighbourList()
    nb = lists.find(x, support, np.arange(len(x)), mass=mass, churn=True)
    ref = neighbours.find_neighbours(x, support, mass=mass)
    np.testing.assert_array_equal(nb.offsets, ref.offsets)
    assert all(set(nb.row(i).tolist()) == set(ref.row(i).tolist()) for i in range(len(x)))
    assert any(not np.array_equal(nb.row(i), ref.row(i)) for i in range(len(x)))  # not sorted
    np.testing.assert_array_equal(nb.density, sph.density(x, mass, support, nb.offsets, nb.indices))
    np.testing.assert_allclose(nb.density, ref.density, rtol=1e-14)
    lists.find(x, support, np.arange(len(x)), mass=mass)
    assert lists.searches == 2


def test_kept_neighbour_lists_search_again_before_a_pair_could_be_missed():
    """Two particles approaching each other head on, each by a fifth of the skin a step: the kept rows
    never miss the pair that comes within reach (the displacement bound, not the drift, decides)."""
    support = np.full(2, 2e-3)
    lists = neighbours.NeighbourList(0.3)
    pid = np.arange(2)
    searches = []
    for k in range(30):
        gap = 4e-3 - k * 0.2 * 0.3 * 2e-3
        x = np.array([[0.0, 0.0, 0.0], [gap, 0.0, 0.0]])
        nb = lists.find(x, support, pid)
        assert (len(nb.row(0)) == 1) == (gap < 2e-3)
        searches.append(lists.searches)
    assert 1 < searches[-1] < 30


def reference_density(x, mass, support):
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    return (mass[None, :] * w_ref(d, support[:, None])).sum(1)


def reference_pressure_cohesion(x, mass, rho, support, k, cohesion, rho_rest):
    n = len(x)
    f = np.zeros((n, 3))
    V = mass / rho
    P = k * rho
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            d = x[i] - x[j]
            r = np.linalg.norm(d)
            if r >= max(support[i], support[j]):
                continue
            grad = 0.5 * (dw_ref(r, support[i]) + dw_ref(r, support[j])) * d / r  # (∇W_i + ∇W_j)/2
            f[i] += -V[i] * V[j] * (P[i] + P[j]) * grad                           # eq. (3)
            h = 0.5 * (support[i] + support[j])
            q = r / h
            c = 64 * ((1 - q) * q) ** 3 * (2 if q <= 0.5 else 1) - (1 if q <= 0.5 else 0) if q < 1 else 0.0
            f[i] += cohesion * 2 * k * rho_rest * 12 / math.pi * V[i] * V[j] * c / h ** 4 * (-d / r)
    return f


def adaptive_cluster():
    big = lattice_ball(3e-3, 1e-3) + [0, 0, 0]
    small = lattice_ball(1.6e-3, 0.7e-3) + [4.2e-3, 0, 0]
    x = np.vstack([big, small]) + np.random.default_rng(4).normal(0, 5e-5, (len(big) + len(small), 3))
    radius = np.concatenate([np.full(len(big), 0.5e-3), np.full(len(small), 0.35e-3)])
    mass = 1.2 * (2 * radius) ** 3
    return x, radius, mass


def test_density_and_pressure_cohesion_match_numpy_reference_and_conserve_momentum():
    x, radius, mass = adaptive_cluster()
    support = 4 * radius
    nb = neighbours.find_neighbours(x, support)
    rho = sph.density(x, mass, support, nb.offsets, nb.indices)
    assert np.allclose(rho, reference_density(x, mass, support), rtol=1e-12)
    f = sph.pressure_cohesion_force(x, mass, rho, support, nb.offsets, nb.indices, 500.0, 1.3, 1.2)
    ref = reference_pressure_cohesion(x, mass, rho, support, 500.0, 1.3, 1.2)
    assert np.allclose(f, ref, rtol=1e-5, atol=1e-6 * np.abs(ref).max())
    # momentum: the pair forces cancel to round-off
    assert np.abs(f.sum(0)).max() <= 1e-12 * np.abs(f).sum()


def test_viscosity_exchange_conserves_momentum_and_damps_relative_motion():
    x, radius, mass = adaptive_cluster()
    support = 4 * radius
    nb = neighbours.find_neighbours(x, support)
    rho = sph.density(x, mass, support, nb.offsets, nb.indices)
    v = np.random.default_rng(5).normal(0, 0.1, x.shape)
    dv = sph.viscosity_exchange(x, v, mass, rho, support, nb.offsets, nb.indices, 0.2)
    assert np.abs((mass[:, None] * dv).sum(0)).max() <= 1e-12 * np.abs(mass[:, None] * v).sum()
    v2 = v + dv
    mean = (mass[:, None] * v).sum(0) / mass.sum()
    assert ((v2 - mean) ** 2 * mass[:, None]).sum() < ((v - mean) ** 2 * mass[:, None]).sum()


@pytest.mark.parametrize("threshold", [0, 10**9], ids=["parallel-builds", "serial-builds"])
def test_results_do_not_depend_on_the_thread_count(threshold, monkeypatch):
    import bubblebatch.jit

    monkeypatch.setattr(bubblebatch.jit, "PARALLEL_MIN_ITEMS", threshold)
    x, radius, mass = adaptive_cluster()
    support = 4 * radius
    out = []
    before = numba.get_num_threads()
    try:
        for t in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(t)
            nb = neighbours.find_neighbours(x, support)
            rho = sph.density(x, mass, support, nb.offsets, nb.indices)
            f = sph.pressure_cohesion_force(x, mass, rho, support, nb.offsets, nb.indices, 500.0, 1.0, 1.2)
            out.append((nb.indices.tobytes(), rho.tobytes(), f.tobytes()))
    finally:
        numba.set_num_threads(before)
    assert all(o == out[0] for o in out)


def test_kdtree_agrees_on_pair_count_for_a_large_random_set():
    rng = np.random.default_rng(7)
    x = rng.uniform(0, 0.02, (4000, 3))
    support = np.full(len(x), 1.5e-3)
    nb = neighbours.find_neighbours(x, support)
    assert len(nb.indices) == 2 * len(cKDTree(x).query_pairs(1.5e-3 * (1 - 1e-12)))


def test_vorticity_of_a_rigid_rotation_is_twice_the_angular_velocity_inside_a_block():
    s = 1e-3
    x = block(s, 9)
    x -= x.mean(0)
    support = np.full(len(x), 2 * s)
    mass = np.full(len(x), 1.2 * s ** 3)
    Omega = np.array([0.3, -1.0, 2.0])
    v = np.cross(Omega, x)
    nb = neighbours.find_neighbours(x, support)
    rho = sph.density(x, mass, support, nb.offsets, nb.indices)
    w = sph.vorticity(x, v, mass, rho, support, nb.offsets, nb.indices)
    interior = np.abs(x).max(1) < 2.1 * s
    assert np.allclose(w[interior], 2 * Omega, rtol=0, atol=0.03 * np.linalg.norm(2 * Omega))


def test_vorticity_kernels_match_numpy_reference():
    x, radius, mass = adaptive_cluster()
    support = 4 * radius
    nb = neighbours.find_neighbours(x, support)
    rho = sph.density(x, mass, support, nb.offsets, nb.indices)
    v = np.random.default_rng(9).normal(0, 0.05, x.shape)
    w = sph.vorticity(x, v, mass, rho, support, nb.offsets, nb.indices)
    acc = sph.vorticity_confinement(x, w, mass, rho, support, nb.offsets, nb.indices, 2.0)
    d = x[:, None] - x[None]
    r = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = 0.5 * (dw_ref(np.maximum(r, 1e-12), support[:, None]) + dw_ref(np.maximum(r, 1e-12), support[None])) / r
    h = np.maximum(support[:, None], support[None])
    g = np.where((r > 0) & (r < h), g, 0.0)[..., None] * d * (mass / rho)[None, :, None]
    w_ref = np.cross(g, v[None] - v[:, None]).sum(1)
    assert np.allclose(w, w_ref, rtol=1e-5, atol=1e-6 * np.abs(w_ref).max())
    mag = np.linalg.norm(w, axis=1)
    eta = (g * (mag[None] - mag[:, None])[..., None]).sum(1)
    N = eta / np.linalg.norm(eta, axis=1, keepdims=True)
    acc_ref = 2.0 * support[:, None] * np.cross(N, w)
    assert np.allclose(acc, acc_ref, rtol=1e-4, atol=1e-6 * np.abs(acc_ref).max())


@pytest.mark.parametrize("parallel", [False, True])
def test_the_neighbour_pass_density_has_the_density_kernels_bits(parallel):
    rng = np.random.default_rng(4)
    x = block(spacing=1e-3, m=9, jitter=0.3)
    support = np.where(rng.random(len(x)) < 0.3, 2e-3, 3.2e-3)  # mixed radii: H_i differs along a row
    mass = rng.uniform(0.5e-9, 2e-9, len(x))
    nb = neighbours.find_neighbours(x, support, capacity=8, mass=mass)  # rows overflow: the retry too
    assert np.diff(nb.offsets).max() > 8
    ref = sph.density(x, mass, support, nb.offsets, nb.indices, parallel=parallel)
    np.testing.assert_array_equal(nb.density, ref)
    plain = neighbours.find_neighbours(x, support, capacity=8)
    assert plain.density is None
    np.testing.assert_array_equal(plain.indices, nb.indices)
