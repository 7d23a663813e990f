"""Static colliders (water.colliders): bubbles slide along them, water flows around them, and the shot
validator names a missing or open mesh."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from bubblebatch.sim.plan import bubble_stage
from bubblebatch.model.colliders import Colliders
from bubblebatch.model.particles import AirParticles
from bubblebatch.model.state import Clock, SimState
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.errors import ShotError
from bubblebatch.shot.load import parse_shot_text
from bubblebatch.water.grid import divergence
from bubblebatch.water.sampling import sample_cell

from .conftest import advance, packed_bubbles

TILT_DEG = 25.0


def tilted_plate(path: Path) -> Path:
    """A 8 x 1 x 8 cm plate centred at (0, 0.15, 0), its up-slope edge towards +x."""
    plate = trimesh.creation.box(extents=(0.08, 0.01, 0.08))
    plate.apply_transform(trimesh.transformations.rotation_matrix(math.radians(TILT_DEG), [0, 0, 1]))
    plate.apply_translation([0.0, 0.15, 0.0])
    plate.export(path)
    return path


def tank(tmp_path: Path, extra: str = "") -> str:
    mesh = tilted_plate(tmp_path / "plate.stl")
    return f"""
[domain]
min = [-0.08, 0.0, -0.06]
max = [0.08, 0.32, 0.06]
voxel_size = 0.005
[water]
fill_level = 0.31
colliders = ["{mesh}"]
{extra}
"""


@pytest.mark.parametrize("with_collider", [True, False])
def test_a_bubble_under_a_tilted_plate_slides_up_the_slope_and_never_enters_it(tmp_path, with_collider):
    text = tank(tmp_path)
    if not with_collider:
        text = text.replace("colliders =", "# colliders =")
    cfg = parse_shot_text(text, tmp_path / "t.toml", []).cfg
    stage = bubble_stage(cfg, StillWater(1, 0.31, []))
    state = packed_bubbles(cfg, [(0.0, 0.09, 0.0)], [6.0])
    plate = Colliders.from_shot(parse_shot_text(tank(tmp_path), tmp_path / "t.toml", []).cfg)
    deepest, track = np.inf, []
    for _ in range(40):  # 0.8 s, looked at every 0.02 s
        advance(state, stage, 0.02)
        p = state.particles
        deepest = min(deepest, float(sample_cell(plate.phi, plate.origin, plate.dx, p.x).min()))
        track.append(p.x.mean(axis=0))
    centre = track[-1]
    assert len(state.particles) > 0  # still under water
    if with_collider:
        # never inside, beyond a fraction of a particle radius
        assert deepest > -0.5 * float(state.particles.radius.max()), deepest
        # slid up the slope (+x) past the plate's edge, then on up
        edge_x = 0.04 * math.cos(math.radians(TILT_DEG))
        assert centre[0] > edge_x, centre
        assert centre[1] > 0.2, centre
    else:
        # without the collider it goes straight through
        assert deepest < -0.003
        assert abs(centre[0]) < 0.01


def test_the_validator_names_a_missing_or_open_collider_mesh(tmp_path):
    with pytest.raises(ShotError) as e:
        parse_shot_text(tank(tmp_path).replace("plate.stl", "nope.stl"), tmp_path / "t.toml", [])
    assert "water.colliders[0]: file not found" in str(e.value)
    open_box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    open_box.update_faces(np.arange(len(open_box.faces)) != 0)
    open_box.export(tmp_path / "open.stl")
    with pytest.raises(ShotError) as e:
        parse_shot_text(tank(tmp_path).replace("plate.stl", "open.stl"), tmp_path / "t.toml", [])
    assert "water.colliders[0]: not a closed (watertight) mesh" in str(e.value)


def test_water_flows_around_a_collider_and_never_into_it(tmp_path):
    """A dam break against a block on the floor: no water appears inside the block, the faces of its
    cells carry no flow, and the water stays divergence-free."""
    from bubblebatch.water.stage import WaterStage

    block = trimesh.creation.box(extents=(0.04, 0.05, 0.2))
    block.apply_translation([0.1, 0.025, 0.05])
    block.export(tmp_path / "block.stl")
    text = f"""
[domain]
min = [0.0, 0.0, 0.0]
max = [0.16, 0.12, 0.04]
voxel_size = 0.005
[water]
boxes = [[[0.0, 0.0, 0.0], [0.05, 0.1, 0.04]]]
colliders = ["{tmp_path / 'block.stl'}"]
"""
    cfg = parse_shot_text(text, tmp_path / "t.toml", []).cfg
    state = SimState(Clock(0, 0.0), AirParticles())
    stage = WaterStage(cfg, state)
    solid = stage.solver.solid
    assert solid is not None and solid.sum() > 0
    v0 = stage.solver.water_volume()
    for _ in range(60):
        stage.step(state, stage.max_dt(state))
    s = stage.solver
    assert (s.phi[solid] > 0).all()
    # zero normal velocity on every face of a solid cell
    for axis, q in enumerate((s.u, s.v, s.w)):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        assert np.abs(q[tuple(lo)][solid]).max() == 0.0
        assert np.abs(q[tuple(hi)][solid]).max() == 0.0
    water = (s.phi < 0) & ~solid
    div = divergence(s.u, s.v, s.w, s.settings.dx)[water] - s.last_stats()["volume_divergence"]  # the volume control's source
    assert np.abs(div).max() < 1e-3 * np.abs(s.u).max() / s.settings.dx
    assert np.abs(s.u).max() > 0.1  # it did move, and reached the block
    # 8 cells across, a grid this coarse drifts by a few per cent: after these 60 substeps, measured
    # 0.957 V0 with the block and 1.016 V0 without it (the cut cells at its faces lose water); held to 6 %
    assert abs(s.water_volume() / v0 - 1) < 0.06


def test_domain_walls_hold_particles_a_radius_inside_and_stop_them_going_out():
    """bubbles.collide.walls against its definition in numpy: clamp each coordinate into
    [lo + r, hi - r] and zero the velocity component that points out of the wall it crossed."""
    from bubblebatch.bubbles.collide import walls

    rng = np.random.default_rng(0)
    x = rng.uniform(-0.1, 1.1, (5000, 3))
    v = rng.normal(size=(5000, 3))
    r = rng.uniform(0.0, 0.05, 5000)
    lo, hi = np.zeros(3), np.array([1.0, 0.8, 0.04])  # z narrower than some particles' diameters
    low, high = lo + r[:, None], hi - r[:, None]
    below, above = x < low, x > high
    want_x = np.minimum(np.maximum(x, low), high)
    want_v = v.copy()
    want_v[below & (v < 0)] = 0.0
    want_v[above & (want_v > 0)] = 0.0
    walls(x, v, r, lo, hi)
    np.testing.assert_array_equal(x, want_x)
    np.testing.assert_array_equal(v, want_v)
    assert below.any() and above.any()
