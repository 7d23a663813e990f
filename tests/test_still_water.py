"""Still water (water.dynamics = "off") is the water the grid solver would start from: fill level,
boxes, spheres and meshes, less the colliders."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from bubblebatch.geometry.shapes import cell_centres, grid_shape
from bubblebatch.model.colliders import Colliders
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import parse_shot_text

from .conftest import write_shot

SHOT = """
[domain]
min = [0.0, 0.0, 0.0]
max = [0.12, 0.12, 0.12]
voxel_size = 0.004
[water]
{water}
dynamics = "off"
"""


def shapes(tmp_path):
    """A water sphere, a water mesh (an icosphere) and a collider block that cuts the fill."""
    trimesh.creation.icosphere(subdivisions=3, radius=0.02).apply_translation([0.08, 0.08, 0.06]).export(
        tmp_path / "blob.stl")
    trimesh.creation.box(extents=(0.03, 0.03, 0.03)).apply_translation([0.03, 0.02, 0.06]).export(
        tmp_path / "rock.stl")
    return (f'fill_level = 0.03\nspheres = [[0.04, 0.08, 0.06, 0.018]]\nboxes = [[[0.09, 0.0, 0.0], '
            f'[0.12, 0.05, 0.12]]]\nmeshes = ["{tmp_path / "blob.stl"}"]\ncolliders = ["{tmp_path / "rock.stl"}"]')


def test_still_water_is_the_grid_solvers_initial_water(tmp_path):
    from bubblebatch.water.levelset import initial_phi

    cfg = parse_shot_text(SHOT.format(water=shapes(tmp_path)), tmp_path / "s.toml").cfg
    w, d = cfg["water"], cfg["domain"]
    colliders = Colliders.from_shot(cfg)
    still = StillWater.from_shot(cfg, colliders)
    shape = grid_shape(d["min"], d["max"], d["voxel_size"])
    dx = d["voxel_size"]
    solver = colliders.cut_water(initial_phi(shape, np.asarray(d["min"]), dx, 1, fill_level=w["fill_level"],
                                             boxes=[tuple(map(tuple, b)) for b in w["boxes"]],
                                             spheres=[(tuple(s[:3]), s[3]) for s in w["spheres"]],
                                             meshes=list(w["meshes"])))
    centres = np.stack(cell_centres(shape, d["min"], dx), -1).reshape(-1, 3)
    phi = still.phi_at(centres).reshape(shape)
    # the same water, cell by cell (each shape and the collider cut are there), and the same distance
    # within two cells of the surface
    assert ((phi < 0) == (solver < 0)).all()
    near = np.abs(solver) < 2 * dx
    assert near.sum() > 1000
    np.testing.assert_allclose(phi[near], solver[near], atol=1e-9)
    # between the cells: the exact flat fill level and sphere, and none of the collider's inside
    assert still.phi_at(np.array([[0.06, 0.029, 0.11], [0.06, 0.031, 0.11]])).tolist() == pytest.approx(
        [-0.001, 0.001], abs=1e-12)
    assert still.phi_at(np.array([[0.04, 0.097, 0.06], [0.04, 0.099, 0.06]])).tolist() == pytest.approx(
        [-0.001, 0.001], abs=1e-12)
    assert still.phi_at(np.array([[0.03, 0.02, 0.06]]))[0] > 0           # inside the rock: no water
    assert still.phi_at(np.array([[0.08, 0.08, 0.06]]))[0] < -0.01       # inside the water mesh


def test_bubbles_in_a_still_water_sphere_live_and_validate_says_so(tmp_path):
    """No fill level, only a water sphere: the bubbles born in it live until they reach its surface."""
    from click.testing import CliRunner

    from bubblebatch.cli.main import cli

    shot = write_shot(tmp_path, """
[shot]
name = "ball"
fps = 24
frame_end = 3
[domain]
min = [0.0, 0.0, 0.0]
max = [0.06, 0.06, 0.06]
voxel_size = 0.004
[water]
spheres = [[0.03, 0.03, 0.03, 0.025]]
dynamics = "off"
[[emitters]]
position = [0.03, 0.015, 0.03]
rate = 48.0
diameter_mm = 3.0
[output]
dir = "run"
grids = []
particles = []
""")
    r = CliRunner().invoke(cli, ["validate", str(shot)])
    assert r.exit_code == 0 and "water at rest (1 sphere)" in r.output, r.output
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot)])
    assert r.exit_code == 0, r.output
    stats = [json.loads(ln) for ln in (tmp_path / "run" / "stats.jsonl").read_text().splitlines()]
    assert stats[-1]["particles"] > 0 and stats[-1]["burst_particles_total"] == 0, stats[-1]
