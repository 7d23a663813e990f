"""Target-shape control, eqs. (4)-(6): direction, clamping, the density weighting, gathering, release."""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bubblebatch.shot.load import parse_shot_text
from tests.shots import CONTROL_TANK



def box_mesh(folder: Path, extents=(0.02, 0.012, 0.012), name="box.obj") -> Path:
    import trimesh

    path = folder / name
    trimesh.creation.box(extents=extents).export(path)
    return path


def l_mesh(folder: Path) -> Path:
    """An L in the x-y plane (two 6 mm thick arms, 24 mm long), 12 mm deep along z, origin at its corner."""
    import trimesh
    from shapely.geometry import Polygon

    poly = Polygon([(0, 0), (0.024, 0), (0.024, 0.006), (0.006, 0.006), (0.006, 0.024), (0, 0.024)])
    mesh = trimesh.creation.extrude_polygon(poly, 0.012, engine="earcut")
    path = folder / "l.obj"
    mesh.export(path)
    return path


def shot_with(tmp_path: Path, target: str):
    text = CONTROL_TANK.format(control=textwrap.dedent(target))
    return parse_shot_text(text, tmp_path / "shot.toml")


def build(shot, index=0):
    from bubblebatch.control.targets import Target

    cfg = shot.cfg
    return Target(cfg["targets"][index], cfg["shot"], index, cfg["shot"]["seed"])


def angle_deg(a, b):
    c = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def shell_points(boxes, place, lo: float, hi: float, n: int, seed: int = 0):
    """World points whose distance to a union of local boxes [(lo, hi), ...] lies in [lo, hi] (m), with
    their nearest surface points (outside a union of boxes: the clamp onto the nearest box)."""
    rng = np.random.default_rng(seed)
    blo = np.min([b[0] for b in boxes], axis=0)
    bhi = np.max([b[1] for b in boxes], axis=0)
    pts = rng.uniform(blo - hi / place.scale, bhi + hi / place.scale, (40 * n, 3))
    clamps = np.stack([np.clip(pts, b0, b1) for b0, b1 in boxes])          # (boxes, m, 3)
    dists = np.linalg.norm(clamps - pts[None], axis=2)
    best = dists.argmin(axis=0)
    dist = dists.min(axis=0) * place.scale
    closest = clamps[best, np.arange(len(pts))]
    keep = (dist >= lo) & (dist <= hi)
    return place.to_world(pts[keep][:n]), place.to_world(closest[keep][:n])


def box_target(tmp_path: Path, keys: str = ""):
    """The built target of a 20 x 12 x 12 mm box at (0.04, 0.05, 0.04), ramped in at once, with extra ``keys``."""
    return build(shot_with(tmp_path, f"""
        [[targets]]
        mesh = "{box_mesh(tmp_path)}"
        position = [0.04, 0.05, 0.04]
        ramp_in = 0
        {keys}
        """))


BOX = [(np.array([-0.01, -0.006, -0.006]), np.array([0.01, 0.006, 0.006]))]
L_BOXES = [(np.array([0.0, 0.0, 0.0]), np.array([0.024, 0.006, 0.012])),
           (np.array([0.0, 0.0, 0.0]), np.array([0.006, 0.024, 0.012]))]


@pytest.mark.parametrize("shape", ["box", "L"])
def test_outside_the_pull_points_at_the_nearest_surface_point(tmp_path, shape):
    mesh_path = box_mesh(tmp_path) if shape == "box" else l_mesh(tmp_path)
    boxes = BOX if shape == "box" else L_BOXES
    shot = shot_with(tmp_path, f"""
        [[targets]]
        mesh = "{mesh_path}"
        position = [0.03, 0.05, 0.035]
        rotation = [0.0, 0.0, 20.0]
        ramp_in = 0
        """)
    tg = build(shot)
    place = tg.animation.at(tg.frame_at(0.1))
    k = tg.spec["k_ctl"]
    # where alpha = 1 the pull is -n alone: nearest-point direction, magnitude exactly `strength`
    x, near = shell_points(boxes, place, 1.0 / k + 0.0005, 1.0 / k + 0.002, 200)
    acc = tg.acceleration(x, np.full(len(x), 1e-9), 0.1)
    assert len(x) > 50
    assert angle_deg(acc, near - x).max() < 2.0
    np.testing.assert_allclose(np.linalg.norm(acc, axis=1), tg.spec["strength"], rtol=1e-9)
    # nearer in, alpha < 1: without the attraction, the direction is still the nearest point's
    tg.spec["attraction"] = 0.0
    x, near = shell_points(boxes, place, 0.0015, 1.0 / k, 200, seed=1)
    acc = tg.acceleration(x, np.full(len(x), 1e-9), 0.1)
    assert angle_deg(acc, near - x).max() < 2.0


def test_a_weak_k_ctl_builds_a_bounded_grid_and_still_points_at_the_nearest_surface_point(tmp_path):
    # 1/k_ctl = 0.5 m would pad the 1 mm grid by half a metre: the pad stops at SDF_MAX_REACH_CELLS, and
    # points past the grid (up to 6 cm out, against its 3.8 cm pad) take the border cells' triangles
    from bubblebatch.control.targets import SDF_MARGIN_CELLS, SDF_MAX_REACH_CELLS

    tg = box_target(tmp_path, "k_ctl = 2.0\n        attraction = 0.0")
    dx = tg.field.dx
    pad = SDF_MAX_REACH_CELLS + SDF_MARGIN_CELLS + 2
    assert all(n <= round((e + 2 * pad * dx) / dx) + 1 for n, e in zip(tg.field.tri.shape, (0.02, 0.012, 0.012)))
    place = tg.animation.at(tg.frame_at(0.1))
    x, near = shell_points(BOX, place, 0.002, 0.06, 400)
    acc = tg.acceleration(x, np.full(len(x), 1e-9), 0.1)
    alpha = np.linalg.norm(acc, axis=1) / tg.spec["strength"]
    assert (np.linalg.norm(x - near, axis=1) > pad * dx).sum() > 50  # some lie past the grid
    assert angle_deg(acc, near - x).max() < 2.0
    np.testing.assert_allclose(alpha, 2.0 * np.linalg.norm(near - x, axis=1), rtol=0.02)  # alpha = k_ctl phi


def test_alpha_is_clamped_and_inside_only_the_attraction_acts(tmp_path):
    tg = box_target(tmp_path)
    s = tg.spec["strength"]
    far = np.array([[0.04, 0.11, 0.04], [0.002, 0.002, 0.002]])  # 5.4 cm and more away: k_ctl phi >> 1
    acc = tg.acceleration(far, np.full(2, 1e-9), 0.5)
    np.testing.assert_allclose(np.linalg.norm(acc, axis=1), s, rtol=1e-12)  # alpha clamped to 1
    inside = np.array([[0.04, 0.05, 0.04], [0.048, 0.054, 0.036], [0.032, 0.046, 0.043]])
    vol = np.full(3, 1e-9)
    acc = tg.acceleration(inside, vol, 0.5)
    place = tg.animation.at(tg.frame_at(0.5))
    fa, _ = tg.attract.attraction(place.to_local(inside), vol, place.scale)
    np.testing.assert_array_equal(acc, s * tg.spec["attraction"] * place.vectors_to_world(fa))
    assert np.abs(acc).max() > 0


def test_the_window_ramps_in_and_is_exactly_zero_after_release(tmp_path):
    shot = shot_with(tmp_path, f"""
        [[targets]]
        mesh = "{box_mesh(tmp_path)}"
        position = [0.04, 0.05, 0.04]
        frame_start = 3
        frame_end = 10
        ramp_in = 4
        ramp_out = 4
        """)
    w = build(shot).window
    fps = 24.0
    assert w.weight(1.0 / fps) == 0.0                 # before frame 3 is computed
    assert 0.0 < w.weight(3.0 / fps) < 1.0            # ramping in
    assert w.weight(7.0 / fps) == 1.0
    assert 0.0 < w.weight(11.0 / fps) < 1.0           # ramping out after frame 10
    assert w.weight(13.0 / fps) == 0.0 and w.weight(100.0) == 0.0
    ts = np.linspace(0, 1, 2001)
    ws = np.array([w.weight(t) for t in ts])
    assert np.abs(np.diff(ws)).max() < 0.01           # smooth: no jump anywhere


def cloud_state(cfg, centre, n_side=5, diameter_mm=4.0, gap=0.0045):
    """n_side^3 bubbles at rest on a lattice around ``centre``."""
    from tests.conftest import packed_bubbles

    g = (np.arange(n_side) - (n_side - 1) / 2) * gap
    centres = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.asarray(centre)
    return packed_bubbles(cfg, centres, [diameter_mm] * len(centres))


# 64 bubbles of 4 mm (2.1 cm^3 of air) beneath a 2.0 cm^3 box 2.2 cm above their centre
GATHER_BOX = (0.016, 0.0112, 0.0112)


def gather(tmp_path, seconds, weighted=True, target_extra="", n_side=4, position="[0.04, 0.06, 0.04]"):
    from bubblebatch.sim.plan import bubble_stage
    from bubblebatch.model.water_field import StillWater
    from tests.conftest import advance

    shot = shot_with(tmp_path, f"""
        [[targets]]
        mesh = "{box_mesh(tmp_path, extents=GATHER_BOX)}"
        position = {position}
        ramp_in = 0
        {target_extra}
        """)
    cfg = shot.cfg
    state = cloud_state(cfg, [0.04, 0.038, 0.04], n_side=n_side)
    stage = bubble_stage(cfg, StillWater(1, cfg["water"]["fill_level"], []))
    control = next(t for t in stage.terms if t.name == "targets")
    for tg in control.targets:
        tg.density_weighted = weighted
    advance(state, stage, seconds)
    return state, stage, control


# released after frame 10 (which ends at 9/24 s = 0.375 s) with a ramp out to 0.458 s
RELEASE = "frame_end = 10\nramp_out = 2"


@pytest.fixture(scope="module")
def gathered(tmp_path_factory):
    """The cloud after 0.35 s beneath the box, with the density weighting of eq. (6) and with beta = 1."""
    return {weighted: gather(tmp_path_factory.mktemp("gather"), 0.35, weighted=weighted, target_extra=RELEASE)
            for weighted in (True, False)}


def test_a_cloud_released_beneath_a_box_fills_it(gathered):
    state, _, control = gathered[True]
    m = control.frame_stats(state)["targets"][0]
    assert m["inside"] >= 0.9, m
    assert m["coverage"] >= 0.85, m


def test_density_weighting_fills_the_box_more_evenly(gathered):
    (a, _, ca), (b, _, cb) = gathered[True], gathered[False]
    ua = ca.frame_stats(a)["targets"][0]["uniformity"]
    ub = cb.frame_stats(b)["targets"][0]["uniformity"]
    assert ua < ub, (ua, ub)


def test_after_release_the_control_is_zero_and_the_cloud_rises(gathered):
    import copy

    from bubblebatch.sim.plan import bubble_stage
    from tests.conftest import advance

    held_state, held_stage, _ = gathered[True]
    state = copy.deepcopy(held_state)
    stage = bubble_stage(held_stage.cfg, held_stage.water)
    control = next(t for t in stage.terms if t.name == "targets")
    vol = state.particles.volume
    held = np.average(state.particles.v[:, 1], weights=vol)
    advance(state, stage, 0.15)
    assert state.clock.time > control.targets[0].window.t_release
    stage.prepare(state)
    np.testing.assert_array_equal(control.evaluate(stage._prep.ctx), 0.0)
    advance(state, stage, 0.1)
    rising = np.average(state.particles.v[:, 1], weights=state.particles.volume)
    assert abs(held) < 0.05 and rising > held + 0.1, (held, rising)  # held near rest, then rising


def test_a_keyframed_target_carries_the_cloud(tmp_path):
    # gathered by 0.3 s, then carried 2 cm along x from frame 8 to frame 14 (0.29 s to 0.54 s)
    state, stage, control = gather(tmp_path, 0.65, position="[[1, [0.03, 0.06, 0.04]], [8, [0.03, 0.06, 0.04]], "
                                   "[14, [0.05, 0.06, 0.04]]]")
    x = np.average(state.particles.x[:, 0], weights=state.particles.volume)
    assert abs(x - 0.05) < 0.004, x
    assert control.frame_stats(state)["targets"][0]["inside"] > 0.8


def test_cgi_2012_is_watertight_with_one_body_per_glyph():
    from bubblebatch.geometry.text import default_font, glyph_polygons, text_mesh

    mesh = text_mesh("CGI 2012", default_font(), 0.03, 0.01)
    assert mesh.is_watertight and mesh.volume > 0
    bodies = sorted(mesh.split(only_watertight=True), key=lambda b: b.bounds[0][0])
    assert len(bodies) == 7  # C, G, I, 2, 0, 1, 2
    # the 0 keeps its hole: a solid of genus 1 (Euler number 0) over an outline with one hole; the rest genus 0
    assert [b.euler_number for b in bodies] == [2, 2, 2, 2, 0, 2, 2]
    outlines = sorted(glyph_polygons("CGI 2012", default_font(), 0.03).geoms, key=lambda g: g.bounds[0])
    assert [len(g.interiors) for g in outlines] == [0, 0, 0, 0, 1, 0, 0]
    assert abs(sum(b.volume for b in bodies) - 0.01 * sum(g.area for g in outlines)) < 1e-3 * mesh.volume


def test_a_shot_without_control_builds_and_compiles_none_of_it():
    import subprocess

    code = textwrap.dedent("""
        import sys
        from bubblebatch.shot.load import parse_shot_text
        from bubblebatch.sim.plan import build_stages, stage_plan
        from bubblebatch.sim.run import initial_state
        from pathlib import Path
        from tests.shots import TINY_SHOT
        shot = parse_shot_text(TINY_SHOT, Path("tiny.toml"))
        stages = build_stages(shot.cfg, stage_plan(shot.cfg), initial_state(shot.cfg))
        names = [t.name for t in stages[0].terms]
        assert names == ["pressure", "drag", "buoyancy", "shape"], names
        loaded = [m for m in sys.modules if m.startswith("bubblebatch.control")]
        assert not loaded, loaded
        print("ok")
    """)
    root = Path(__file__).parents[2]
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
