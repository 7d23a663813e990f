"""Clusters, drag and emitters: kernels against plain references, and the behaviour the run relies on."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components

from bubblebatch.bubbles import clusters, drag, emit, neighbours
from bubblebatch.model.state import EmitterState
from bubblebatch.shot.load import parse_shot_text


def random_blobs(seed=0):
    rng = np.random.default_rng(seed)
    pts = [emit.lattice_ball(rng.uniform(1.5e-3, 3e-3), 1e-3) + rng.uniform(0, 0.03, 3) for _ in range(12)]
    x = np.vstack(pts)
    return x, np.full(len(x), 0.5e-3)


def test_connected_components_match_scipy():
    x, r = random_blobs()
    support = 4 * r
    nb = neighbours.find_neighbours(x, support)
    comp, nc = clusters.connected_components(x, support, nb.offsets, nb.indices, clusters.LINK_FRACTION)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    link = d < clusters.LINK_FRACTION * 0.5 * (support[:, None] + support[None])
    i, j = np.nonzero(link)
    n_ref, lab = scipy_components(coo_matrix((np.ones(len(i)), (i, j)), shape=(len(x),) * 2), directed=False)
    assert nc == n_ref
    # same partition: a bijection between labels
    pairs = set(zip(comp.tolist(), lab.tolist()))
    assert len(pairs) == nc == len({a for a, _ in pairs}) == len({b for _, b in pairs})
    # numbered in order of first particle
    first = [int(np.flatnonzero(comp == c)[0]) for c in range(nc)]
    assert first == sorted(first)


def test_relabel_keeps_the_largest_overlap_id_and_gives_split_pieces_new_ids():
    # old bubble 7 splits into a big piece (4) and a small one (2); bubbles 3 and 5 merge (5 is larger)
    comp = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 2])
    old = np.array([7, 7, 7, 7, 7, 7, 3, 3, 5, 5, 5])
    rel = clusters.relabel(comp, 3, old, next_bubble=10)
    assert rel.comp_ids.tolist() == [7, 10, 5]
    assert rel.bubble.tolist() == [7, 7, 7, 7, 10, 10, 3 * 0 + 5, 5, 5, 5, 5]
    assert (rel.splits, rel.merges, rel.next_bubble) == (1, 1, 11)


def test_principal_axes_of_a_filled_ellipsoid():
    g = np.linspace(-1, 1, 41)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * [3e-3, 2e-3, 1e-3]
    p = p[((p / [3e-3, 2e-3, 1e-3]) ** 2).sum(1) <= 1]
    comp = np.zeros(len(p), np.int64)
    vol = np.ones(len(p))
    m = clusters.moments(comp, 1, p, np.zeros_like(p), vol)
    axes, vec = clusters.principal_axes(comp, 1, p, vol, m.centre)
    assert np.allclose(axes[0], [1e-3, 2e-3, 3e-3], rtol=0.03)
    assert abs(abs(vec[0][:, 0] @ [0, 0, 1]) - 1) < 1e-9


def test_upper_surface_weights_match_eq_8_on_the_leading_half():
    rng = np.random.default_rng(2)
    x = rng.normal(0, 1e-3, (50, 3))
    v = rng.normal(0, 0.1, (50, 3))
    r = rng.uniform(3e-4, 6e-4, 50)
    comp = (np.arange(50) % 3).astype(np.int64)
    centre = np.array([x[comp == c].mean(0) for c in range(3)])
    velocity = np.array([v[comp == c].mean(0) for c in range(3)])
    u = rng.normal(0, 0.05, (3, 3))
    w = drag.upper_surface_weights(x, v, r, comp, centre, velocity, u)
    d = x - centre[comp]
    gamma = (d * (v - u[comp])).sum(1)
    lead = (d * (velocity - u)[comp]).sum(1)
    ref = np.where((gamma > 0) & (lead > 0), gamma * np.linalg.norm(d, axis=1) * r ** 2, 0.0)
    assert np.allclose(w, ref, rtol=1e-13, atol=0)
    assert ((gamma > 0) & (lead <= 0)).any() and (w[lead <= 0] == 0).all()
    # a bubble moving as one: eq. (8) exactly
    same = drag.upper_surface_weights(x, velocity[comp], r, comp, centre, velocity, u)
    g1 = (d * (velocity - u)[comp]).sum(1)
    assert np.allclose(same, np.where(g1 > 0, g1 * np.linalg.norm(d, axis=1) * r ** 2, 0.0), rtol=1e-13, atol=0)


def test_a_trailing_particle_moving_away_feels_no_drag():
    """A bubble rising at 0.2 m/s whose lowest particle falls away from it: the drag must not push that
    particle further down (the runaway of a released target cloud)."""
    x = emit.lattice_ball(3e-3, 1e-3)
    n = len(x)
    vol = np.full(n, 4 / 3 * math.pi * 3e-3 ** 3 / n)
    v = np.tile([0.0, 0.2, 0.0], (n, 1))
    low = np.argmin(x[:, 1])
    v[low] = [0.0, -1.0, 0.0]
    comp = np.zeros(n, np.int64)
    m = clusters.moments(comp, 1, x, v, vol)
    f = drag.drag_forces(x, v, np.full(n, 5e-4), vol, comp, 1, m.centre, m.velocity, vol.sum()[None],
                         np.zeros((1, 3)), mode="calibrated", distribution="upper_surface", eta=0.0, rho_water=998.2,
                         rho_air=1.2, viscosity=1.002e-3, surface_tension=0.0728, gravity=9.81)
    assert (f[low] == 0).all() and f[:, 1].sum() < 0


def test_calibrated_drag_totals_the_tomiyama_force_and_acts_only_on_the_leading_surface():
    x = emit.lattice_ball(3e-3, 1e-3)
    n = len(x)
    vol = np.full(n, 4 / 3 * math.pi * 3e-3 ** 3 / n)
    v = np.tile([0.0, 0.24, 0.0], (n, 1))
    comp = np.zeros(n, np.int64)
    kw = dict(mode="calibrated", eta=0.0, rho_water=998.2, rho_air=1.2, viscosity=1.002e-3, surface_tension=0.0728,
              gravity=9.81)
    f = drag.drag_forces(x, v, np.full(n, 5e-4), vol, comp, 1, x.mean(0)[None], v[:1], vol.sum()[None],
                         np.zeros((1, 3)), distribution="upper_surface", **kw)
    D = 6e-3
    re = 998.2 * 0.24 * D / 1.002e-3
    eo = (998.2 - 1.2) * 9.81 * D ** 2 / 0.0728
    total = 0.5 * 998.2 * drag.tomiyama_cd(np.array(re), np.array(eo)) * math.pi * (D / 2) ** 2 * 0.24 ** 2
    assert np.isclose(-f[:, 1].sum(), total, rtol=1e-12)
    assert (f[x[:, 1] < 0] == 0).all() and (f[x[:, 1] > 0, 1] < 0).all()
    g = drag.drag_forces(x, v, np.full(n, 5e-4), vol, comp, 1, x.mean(0)[None], v[:1], vol.sum()[None],
                         np.zeros((1, 3)), distribution="all_particles", **kw)
    assert np.isclose(g[:, 1].sum(), f[:, 1].sum(), rtol=1e-12) and np.allclose(g[:, 1], g[0, 1])


def test_tomiyama_gives_the_reference_terminal_velocity_for_6mm():
    # buoyancy = drag at terminal speed: solve by fixed point
    D, u = 6e-3, 0.2
    for _ in range(50):
        re = 998.2 * u * D / 1.002e-3
        eo = (998.2 - 1.2) * 9.81 * D ** 2 / 0.0728
        cd = float(drag.tomiyama_cd(np.array(re), np.array(eo)))
        u = math.sqrt(4 / 3 * 9.81 * D * (998.2 - 1.2) / 998.2 / cd)
    assert 0.2356 * 0.97 < u < 0.2416 * 1.03


def test_rate_accumulator_is_exact_over_many_substeps():
    es = EmitterState()
    assert sum(emit.bubbles_due(es, 37.0, 1 / 960) for _ in range(960)) == 37
    es2 = EmitterState()
    assert sum(emit.bubbles_due(es2, 37.0, 1 / 3) for _ in range(3)) == 37


@pytest.mark.parametrize("steps_per_unit, unit_s", [(7, 1.0), (13, 1 / 24), (10, 3.0)],
                         ids=["dt=1/7s", "dt=1/312s", "dt=0.3s"])
def test_rate_accumulator_owes_exactly_floor_rate_times_t_after_every_substep(steps_per_unit, unit_s):
    """dt that does not divide the second: after k substeps of dt = unit_s / steps_per_unit, exactly
    floor(37 k dt) bubbles are due (in exact arithmetic), none dropped where 37 k dt is a whole number."""
    from fractions import Fraction

    es, total = EmitterState(), 0
    dt = Fraction(unit_s).limit_denominator(1000) / steps_per_unit
    for k in range(1, 40 * steps_per_unit + 1):
        total += emit.bubbles_due(es, 37.0, float(dt))
        assert total == math.floor(37 * k * dt), (k, total)


def test_packed_bubbles_hold_their_volume_and_at_least_min_particles():
    for d in (1.0, 3.0, 6.0, 12.0):
        x, v, r, vol = emit.pack_bubble([0, 0, 0], d * 1e-3, [0, 0, 0], 5e-4, 27)
        assert np.isclose(vol.sum(), math.pi / 6 * (d * 1e-3) ** 3, rtol=1e-12)
        assert len(x) >= 27 * 0.8 and np.abs(x).max() <= d * 1e-3 / 2 + 1e-12


def emitter(spec_toml: str, tmp_path=None):
    cfg = parse_shot_text(f"[[emitters]]\n{spec_toml}", Path(tmp_path or "/tmp") / "e.toml").cfg
    return emit.Emitter.from_spec(cfg["emitters"][0]), cfg


def test_sphere_box_and_mesh_emitters_place_bubbles_where_they_say(tmp_path):
    rng = np.random.default_rng(0)
    e, _ = emitter('type = "sphere"\nposition = [0.1, 0.1, 0.1]\nradius = 0.02')
    p = e.positions(rng, 500)
    assert (np.linalg.norm(p - 0.1, axis=1) <= 0.02).all()
    e, _ = emitter('type = "box"\nmin = [0.05, 0.05, 0.05]\nmax = [0.06, 0.08, 0.07]')
    p = e.positions(rng, 500)
    assert (p >= [0.05, 0.05, 0.05]).all() and (p <= [0.06, 0.08, 0.07]).all()
    import trimesh

    trimesh.creation.icosphere(subdivisions=3, radius=0.03).apply_translation([0.1, 0.1, 0.1]).export(
        tmp_path / "ball.obj")
    e, _ = emitter('type = "mesh"\nmesh = "ball.obj"', tmp_path)
    p = e.positions(rng, 500)
    assert np.allclose(np.linalg.norm(p - 0.1, axis=1), 0.03, atol=1e-3)


def test_size_distributions_and_frame_windows():
    rng = np.random.default_rng(1)
    e, _ = emitter('position = [0.1, 0.1, 0.1]\nsize = "lognormal"\ndiameter_mm = 4\nsigma = 0.3\n'
                   'diameter_min_mm = 2\ndiameter_max_mm = 8\nframe_start = 5\nframe_end = 9')
    d = e.diameters_m(rng, 4000) * 1e3
    assert d.min() >= 2 and d.max() <= 8 and abs(np.median(d) - 4) < 0.1
    assert [e.active(f, 1, 48) for f in (4, 5, 9, 10)] == [False, True, True, False]


def test_a_point_emitter_waits_for_room_instead_of_overlapping_air():
    e, cfg = emitter('position = [0.1, 0.1, 0.1]\ndiameter_mm = 4')
    es = emit.new_emitter_states(0, 1)[0]
    first = e.emit(es, 1, time=0.0, r_max=5e-4, min_particles=27, next_pid=0, next_bubble=0,
                   occupied=np.zeros((0, 3)), occupied_radius=np.zeros(0))
    assert len(first) > 0 and es.accumulator == 0
    second = e.emit(es, 1, time=0.0, r_max=5e-4, min_particles=27, next_pid=len(first), next_bubble=1,
                    occupied=first.x, occupied_radius=first.radius)
    assert len(second) == 0 and es.accumulator == 1  # still owed


def test_bubble_moments_are_volume_weighted_sums_in_particle_order():
    """The compiled sums equal NumPy's bincount (which sums in particle order) bit for bit; an empty
    component has zero volume and count and a zero centre."""
    rng = np.random.default_rng(3)
    n, nc = 5000, 90
    comp = rng.integers(0, nc - 1, n)  # component nc-1 stays empty
    x, v, vol = rng.random((n, 3)), rng.normal(size=(n, 3)), rng.random(n) * 1e-9
    m = clusters.moments(comp, nc, x, v, vol)
    ref_vol = np.bincount(comp, weights=vol, minlength=nc)
    safe = np.where(ref_vol > 0, ref_vol, 1.0)[:, None]
    for got, field in ((m.centre, x), (m.velocity, v)):
        ref = np.stack([np.bincount(comp, weights=vol * field[:, a], minlength=nc) for a in range(3)], 1) / safe
        assert np.array_equal(got, ref)
    assert np.array_equal(m.volume, ref_vol) and np.array_equal(m.count, np.bincount(comp, minlength=nc))
    assert m.volume[-1] == 0 and m.count[-1] == 0 and not m.centre[-1].any()
