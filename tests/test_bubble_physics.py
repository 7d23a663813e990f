"""Bubbles in still water: terminal velocity against the reference table, the paper's ellipsoidal shape
from upper-surface drag, merging of touching bubbles, and air accounting."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from bubblebatch.bubbles import clusters
from bubblebatch.bubbles.neighbours import find_neighbours
from bubblebatch.sim.plan import bubble_stage
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import parse_shot_text

from .conftest import advance, packed_bubbles

TANK = """
[domain]
min = [-0.05, 0.0, -0.05]
max = [0.05, 0.4, 0.05]
voxel_size = 0.01
[water]
fill_level = 0.39
"""
REFERENCE = Path(__file__).parent / "data" / "bubble_rise.csv"  # Fan & Tsuchiya (1990); source in its header


def bubbles_at(centres, diameters_mm, overrides=()):
    cfg = parse_shot_text(TANK, Path("/tmp/t.toml"), list(overrides)).cfg
    return packed_bubbles(cfg, centres, diameters_mm), bubble_stage(cfg, StillWater(1, 0.39, []))


def shape(state):
    p = state.particles
    nb = find_neighbours(p.x, 4 * p.radius)
    comp, nc = clusters.connected_components(p.x, 4 * p.radius, nb.offsets, nb.indices, clusters.LINK_FRACTION)
    m = clusters.moments(comp, nc, p.x, p.v, p.volume)
    big = int(np.argmax(m.volume))
    axes, vec = clusters.principal_axes(comp, nc, p.x, p.volume, m.centre)
    vel = m.velocity[big]
    angle = math.degrees(math.acos(min(1.0, abs(vec[big][:, 0] @ vel) / np.linalg.norm(vel))))
    return nc, m.volume[big] / p.volume.sum(), vel, axes[big][0] / axes[big][2], angle


def reference_band(d_mm):
    rows = [r for r in csv.reader(ln for ln in REFERENCE.read_text().splitlines() if not ln.startswith("#"))]
    head, rows = rows[0], rows[1:]
    row = next(r for r in rows if float(r[0]) == d_mm)
    u = sorted(float(row[head.index(c)]) for c in ("u_pure_m_s", "u_contaminated_m_s"))
    return 0.85 * u[0], 1.15 * u[1]


@pytest.mark.parametrize("d_mm", [3.0, 6.0, 12.0])
def test_a_calibrated_bubble_rises_at_the_measured_terminal_velocity(d_mm):
    state, stage = bubbles_at([[0, 0.02, 0]], [d_mm])
    advance(state, stage, 0.4)
    nc, share, vel, aspect, angle = shape(state)
    lo, hi = reference_band(d_mm)
    assert nc == 1
    assert lo <= vel[1] <= hi, (vel, lo, hi)
    assert abs(vel[0]) < 0.02 and abs(vel[2]) < 0.02


def test_upper_surface_drag_makes_an_ellipsoid_aligned_with_the_velocity_and_omni_drag_does_not():
    # the paper's model: the shape comes from the drag alone (bubbles.shape = "paper")
    state, stage = bubbles_at([[0, 0.02, 0]], [8.0], ['bubbles.shape="paper"'])
    advance(state, stage, 0.3)
    nc, share, vel, aspect, angle = shape(state)
    assert share > 0.95 and aspect <= 0.85 and angle <= 15.0, (nc, share, aspect, angle)
    state, stage = bubbles_at([[0, 0.02, 0]], [8.0], ['bubbles.shape="paper"',
                                                      "bubbles.drag_distribution=\"all_particles\""])
    advance(state, stage, 0.3)
    _, _, _, aspect_omni, _ = shape(state)
    assert aspect_omni > aspect + 0.2, (aspect, aspect_omni)


@pytest.mark.parametrize("pressure", ["implicit", "paper"])
def test_two_touching_bubbles_merge_into_one_cluster_with_one_id(pressure):
    # two 5 mm bubbles 4.8 mm apart: their nearest particles are 1.8 spacings apart, inside the cohesion's
    # reach (the support, 2 spacings) and outside the cluster link (1.5), so cohesion must pull them into one
    state, stage = bubbles_at([[0, 0.02, 0], [0.0048, 0.02, 0]], [5.0, 5.0],
                              ["water.gravity=0", f"bubbles.pressure={pressure}"])
    p = state.particles
    a = p.bubble == 0
    gap = np.sqrt(((p.x[a][:, None] - p.x[~a][None]) ** 2).sum(-1)).min() / (2 * p.radius[0])
    assert 1.5 < gap < 2.0, gap
    assert len(np.unique(state.particles.bubble)) == 2
    advance(state, stage, 0.05)
    assert len(np.unique(state.particles.bubble)) == 1
    assert state.particles.bubble[0] == 0  # equal shares: the smaller id survives
    assert stage.frame_stats(state)["merges"] == 1


def test_separate_bubbles_keep_their_ids():
    state, stage = bubbles_at([[0, 0.02, 0], [0.02, 0.02, 0]], [4.0, 4.0])
    advance(state, stage, 0.05)
    assert sorted(np.unique(state.particles.bubble)) == [0, 1]


def test_a_bubble_that_reaches_the_surface_bursts_and_is_accounted_for():
    state, stage = bubbles_at([[0, 0.372, 0]], [6.0])
    n = len(state.particles)
    state.counters.emitted_particles = n
    advance(state, stage, 0.15)
    assert len(state.particles) == 0
    assert state.counters.burst_particles == n and state.counters.burst_bubbles == 1


def test_a_plume_reaches_the_surface_bursts_and_every_particle_is_accounted_for(tmp_path):
    import json

    from click.testing import CliRunner

    from bubblebatch.cli.main import cli

    shot = tmp_path / "plume.toml"
    shot.write_text("""
[shot]
name = "plume"
fps = 24
frame_end = 12
[domain]
min = [0.0, 0.0, 0.0]
max = [0.04, 0.08, 0.04]
[water]
fill_level = 0.06
[[emitters]]
position = [0.02, 0.005, 0.02]
rate = 30.0
diameter_mm = 4.0
velocity = [0.0, 0.1, 0.0]
[output]
dir = "run"
grids = []
particles = []
""")
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot)])
    assert r.exit_code == 0, r.output
    stats = [json.loads(ln) for ln in (tmp_path / "run" / "stats.jsonl").read_text().splitlines()]
    last = stats[-1]
    assert last["burst_particles_total"] > 0 and sum(s["burst_bubbles"] for s in stats) >= 3
    assert last["burst_particles_total"] == sum(s["burst_particles"] for s in stats)
    for s in stats:
        assert s["emitted_particles"] == s["particles"] + s["burst_particles_total"]
