"""Bubble shape (bubbles.shape = "wellek"): small bubbles rise with the Wellek et al. (1966) aspect ratio,
the shape-matching forces of a bubble sum to zero and pull it toward its target ellipsoid, and the term
is neither built nor imported under bubbles.shape = "paper"."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bubblebatch.bubbles import clusters, drag, emit, shape
from bubblebatch.shot import ShotError
from bubblebatch.shot.load import parse_shot_text

from .conftest import advance
from .test_bubble_physics import REFERENCE, TANK, bubbles_at, reference_band
from .test_bubble_physics import shape as measured_shape


def wellek_column() -> dict[float, tuple[float, float]]:
    rows = list(csv.DictReader(ln for ln in REFERENCE.read_text().splitlines() if not ln.startswith("#")))
    return {float(r["diameter_mm"]): (float(r["eotvos"]), float(r["aspect_wellek"])) for r in rows}


def test_wellek_aspect_reproduces_the_reference_column():
    table = wellek_column()
    eo = np.array([e for e, _ in table.values()])
    np.testing.assert_allclose(shape.wellek_aspect(eo), [a for _, a in table.values()], atol=1e-3)


def test_the_shaping_speed_is_where_tomiyama_drag_balances_buoyancy():
    # 3 mm in water: the Eo branch of Tomiyama's C_D holds, so drag at u_T equals buoyancy
    d, rho_w, rho_a, g, sigma = 3e-3, 998.2, 1.2, 9.81, 0.0728
    u = math.sqrt(shape.shaping_speed_sq(d, rho_w, rho_a, g, sigma))
    eo = (rho_w - rho_a) * g * d * d / sigma
    cd = drag.tomiyama_cd(np.array([rho_w * u * d / 1.002e-3]), np.array([eo]))[0]
    assert cd == pytest.approx(8.0 / 3.0 * eo / (eo + 4.0))
    dragged = 0.5 * rho_w * cd * math.pi * (d / 2) ** 2 * u * u
    assert dragged == pytest.approx((rho_w - rho_a) * g * math.pi * d ** 3 / 6.0, rel=1e-12)


def test_the_jacobi_eigensolve_matches_lapack():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.normal(size=(3, 3))
        a = a @ a.T
        lam, vec = shape.eigh3(a)
        np.testing.assert_allclose(vec.T @ vec, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(vec @ np.diag(lam) @ vec.T, a, atol=1e-13 * np.abs(a).max())
        np.testing.assert_allclose(np.sort(lam), np.linalg.eigvalsh(a), rtol=1e-12, atol=1e-14 * np.abs(a).max())
    lam, vec = shape.eigh3(2.5e-6 * np.eye(3))  # a round bubble: already diagonal
    assert np.array_equal(lam, [2.5e-6] * 3) and np.array_equal(vec, np.eye(3))


def test_the_matching_map_takes_the_covariance_to_the_target_of_the_same_volume():
    rng = np.random.default_rng(1)
    for aspect in (0.9, 0.8, 0.6, 0.4, 1.0):
        a = rng.normal(size=(3, 3))
        cov = 1e-6 * (a @ a.T + 0.1 * np.eye(3))
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        t = shape.matching_map(cov, n, aspect)
        np.testing.assert_allclose(t, t.T, atol=1e-14)
        assert np.all(np.linalg.eigvalsh(t) > 0)
        target = t @ cov @ t
        g = np.cbrt(np.linalg.det(cov))
        expected = g * (aspect ** (4 / 3) * np.outer(n, n) + aspect ** (-2 / 3) * (np.eye(3) - np.outer(n, n)))
        np.testing.assert_allclose(target, expected, rtol=1e-9, atol=1e-12 * g)
        lam, vec = np.linalg.eigh(target)                          # semi-axes in ratio E, short one along n
        assert math.sqrt(lam[0] / lam[2]) == pytest.approx(aspect, rel=1e-9)
        np.testing.assert_allclose(np.linalg.det(target), np.linalg.det(cov), rtol=1e-9)


def squashed_bubbles(cfg, squash=(0.7, 1.0), seed=0):
    """Two 3 mm bubbles, the first squashed along y, both with jittered velocities, and their moments."""
    b = cfg["bubbles"]
    rng = np.random.default_rng(seed)
    xs, vols = [], []
    for k, s in enumerate(squash):
        x, _, _, vol = emit.pack_bubble([0.01 * k, 0.02, 0], 3e-3, [0, 0, 0], b["particle_radius"], b["min_particles"])
        x = (x - x.mean(0)) * [1 / math.sqrt(s), s, 1 / math.sqrt(s)] + x.mean(0)
        xs.append(x)
        vols.append(vol)
    x, vol = np.concatenate(xs), np.concatenate(vols)
    comp = np.repeat(np.arange(len(squash)), [len(v) for v in vols])
    v = 0.01 * rng.normal(size=x.shape)
    v[:, 1] += 0.25
    return x, v, vol, comp, clusters.moments(comp, len(squash), x, v, vol)


def forces_of(cfg, x, v, vol, comp, mom, u_centre=None):
    w, b = cfg["water"], cfg["bubbles"]
    inertia = (w["air_density"] + b["added_mass"] * w["density"]) * vol
    u_centre = np.zeros((len(mom.volume), 3)) if u_centre is None else u_centre
    return shape.shape_forces(x, v, vol, inertia, comp, len(mom.volume), mom, u_centre, up=1,
                              rho_water=w["density"], rho_air=w["air_density"], gravity=w["gravity"],
                              surface_tension=w["surface_tension"], stiffness=b["shape_stiffness"],
                              damping=b["shape_damping"])


def test_the_forces_of_each_bubble_sum_to_zero_and_pull_it_toward_the_target():
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml")).cfg
    x, v, vol, comp, mom = squashed_bubbles(cfg)
    f = forces_of(cfg, x, v, vol, comp, mom)
    d = x - mom.centre[comp]
    for c in range(2):
        fc = f[comp == c]
        scale = np.abs(fc).sum()
        assert scale > 0
        np.testing.assert_allclose(fc.sum(0), 0.0, atol=1e-12 * scale)        # no net force on the bubble
    # the first bubble (aspect 0.59) is flatter than Wellek's 0.84 for 3 mm: pushed out along its velocity
    # and in across it; the second (round) is pressed flat along y
    first, second = comp == 0, comp == 1
    assert (f[first, 1] * d[first, 1]).sum() > 0 and (f[first, 0] * d[first, 0]).sum() < 0
    assert (f[second, 1] * d[second, 1]).sum() < 0 and (f[second, 0] * d[second, 0]).sum() > 0


def test_a_bubble_at_rest_in_the_water_is_pulled_round():
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml")).cfg
    x, v, vol, comp, mom = squashed_bubbles(cfg, squash=(1.3,))   # a prolate bubble, moving with the water
    f = forces_of(cfg, x, v, vol, comp, mom, u_centre=mom.velocity.copy())
    d = x - mom.centre[comp]
    assert (f[:, 1] * d[:, 1]).sum() < 0 and (f[:, 2] * d[:, 2]).sum() > 0


def test_fragments_and_bubbles_beyond_wellek_range_feel_nothing():
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml"), ["water.surface_tension=0.004"]).cfg  # Eo(3 mm) = 22
    x, v, vol, comp, mom = squashed_bubbles(cfg, squash=(0.7,))
    assert np.abs(forces_of(cfg, x, v, vol, comp, mom)).max() > 0
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml"), ["water.surface_tension=0.002"]).cfg  # Eo(3 mm) = 44
    assert np.abs(forces_of(cfg, x, v, vol, comp, mom)).max() == 0.0
    keep = np.arange(shape.MIN_PARTICLES - 1)
    few = clusters.moments(comp[keep], 1, x[keep], v[keep], vol[keep])
    assert np.abs(forces_of(cfg, x[keep], v[keep], vol[keep], comp[keep], few)).max() == 0.0


@pytest.mark.parametrize("d_mm", [2.0, 3.0, 4.0])
def test_a_small_bubble_rises_with_the_wellek_aspect_along_its_velocity(d_mm):
    state, stage = bubbles_at([[0, 0.02, 0]], [d_mm])
    assert "shape" in [t.name for t in stage.terms]
    advance(state, stage, 0.3)
    nc, share, vel, aspect, angle = measured_shape(state)
    wellek = wellek_column()[d_mm][1]
    assert nc == 1 and abs(aspect - wellek) <= 0.08 and angle <= 15.0, (aspect, wellek, angle)
    lo, hi = reference_band(d_mm)
    assert lo <= vel[1] <= hi, (vel, lo, hi)
    # the paper's model packs the same bubble flat: the shape is the term's doing
    state, stage = bubbles_at([[0, 0.02, 0]], [d_mm], ['bubbles.shape="paper"'])
    advance(state, stage, 0.3)
    assert measured_shape(state)[3] < wellek - 0.1


def test_the_same_bubbles_take_the_same_bits():
    runs = []
    for _ in range(2):
        state, stage = bubbles_at([[0, 0.02, 0], [0.006, 0.022, 0]], [3.0, 2.5])
        advance(state, stage, 0.03)
        runs.append(state.particles.x.copy())
    assert np.array_equal(runs[0], runs[1])


def test_bad_shape_keys_are_refused_on_one_line_each():
    with pytest.raises(ShotError) as e:
        parse_shot_text('[bubbles]\nshape = "round"\nshape_stiffness = 0\n', Path("/tmp/s/shot.toml"))
    assert sorted(e.value.problems) == [
        "/tmp/s/shot.toml: bubbles.shape: must be one of 'paper', 'wellek' (got 'round')",
        "/tmp/s/shot.toml: bubbles.shape_stiffness: must be > 0 (got 0)"]


@pytest.mark.parametrize("mode, built", [("paper", False), ("wellek", True)])
def test_the_shape_term_is_built_and_imported_only_when_the_shot_asks_for_it(mode, built):
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from bubblebatch.shot.load import parse_shot_text
        from bubblebatch.sim.plan import build_stages, stage_plan
        from bubblebatch.sim.run import initial_state
        from tests.conftest import TINY_SHOT
        shot = parse_shot_text(TINY_SHOT, Path("tiny.toml"), ['bubbles.shape="{mode}"'])
        stages = build_stages(shot.cfg, stage_plan(shot.cfg), initial_state(shot.cfg))
        print("shape" in [t.name for t in stages[0].terms], "bubblebatch.bubbles.shape" in sys.modules)
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parents[1], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(built), str(built)]


def test_the_force_gather_applies_each_bubble_matrix_to_its_particles():
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml")).cfg
    x, v, vol, comp, mom = squashed_bubbles(cfg)
    k = np.random.default_rng(2).normal(size=(2, 3, 3))
    inertia = 500.0 * vol
    f = shape.apply_bubble_matrices(x, inertia, comp, mom.centre, k)
    np.testing.assert_allclose(f, inertia[:, None] * np.einsum("nij,nj->ni", k[comp], x - mom.centre[comp]),
                               rtol=1e-12, atol=1e-20)


def test_the_moment_sums_match_numpy():
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml")).cfg
    x, v, vol, comp, mom = squashed_bubbles(cfg)
    cov, grad = shape.second_moments(x, v, vol, comp, 2, mom.centre, mom.velocity)
    d, u = x - mom.centre[comp], v - mom.velocity[comp]
    for c in range(2):
        m = comp == c
        np.testing.assert_allclose(cov[c], np.einsum("n,ni,nj->ij", vol[m], d[m], d[m]), rtol=1e-12)
        np.testing.assert_allclose(grad[c], np.einsum("n,ni,nj->ij", vol[m], u[m], d[m]), rtol=1e-12, atol=1e-22)
