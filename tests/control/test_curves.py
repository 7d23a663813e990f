"""Curve paths, eq. (9): the path, capture, following a parallel curve, release, pruning, resume, bad input."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from bubblebatch.shot.load import parse_shot_text
from tests.shots import CONTROL_TANK, TINY_SHOT



def curve_table(points, **keys) -> str:
    extra = "\n".join(f"{k} = {v!r}".replace("'", '"').replace("True", "true").replace("False", "false")
                      for k, v in keys.items())
    return f"[[curves]]\npoints = {np.asarray(points).tolist()}\n{extra}\n"


def shot_with(tmp_path: Path, *tables: str):
    return parse_shot_text(CONTROL_TANK.format(control="\n".join(tables)), tmp_path / "shot.toml")


def helix(radius=0.015, pitch=0.03, turns=2, y0=0.02, per_turn=8):
    th = np.linspace(0.0, 2 * math.pi * turns, per_turn * turns + 1)
    return np.stack([0.04 + radius * np.cos(th), y0 + pitch * th / (2 * math.pi), 0.04 + radius * np.sin(th)], 1)


def stage_for(shot, centres, diameters_mm):
    from bubblebatch.sim.plan import bubble_stage
    from bubblebatch.model.water_field import StillWater
    from tests.conftest import packed_bubbles

    cfg = shot.cfg
    state = packed_bubbles(cfg, centres, diameters_mm)
    stage = bubble_stage(cfg, StillWater(1, cfg["water"]["fill_level"], []))
    term = next((t for t in stage.terms if t.name == "curves"), None)
    return state, stage, term


def substeps(state, stage, seconds: float):
    """Run the bubble stage (substeps of at most 1/240 s), yielding after every substep."""
    t, start = 0.0, state.clock.time
    while t < seconds - 1e-12:
        stage.prepare(state)
        dt = min(stage.max_dt(state), seconds - t, 1 / 240)
        stage.step(state, dt)
        t += dt
        state.clock.substep += 1
        state.clock.time = start + t
        yield t


def centre_of(state, bubble_id):
    p = state.particles
    m = p.bubble == bubble_id
    return np.average(p.x[m], axis=0, weights=p.volume[m]) if m.any() else None


def test_the_path_is_arc_length_parameterised_through_its_points(tmp_path):
    from bubblebatch.control.curves import CurvePath

    r = 0.02
    th = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    ring = np.stack([0.04 + r * np.cos(th), np.full(12, 0.05), 0.04 + r * np.sin(th)], 1)
    path = CurvePath(ring, closed=True, spacing=0.0005)
    # a periodic spline through 12 points of a circle: its length and every vertex within 0.1 % of the circle's
    assert path.length == pytest.approx(2 * math.pi * r, rel=1e-3)
    rho = np.hypot(path.x[:, 0] - 0.04, path.x[:, 2] - 0.04)
    np.testing.assert_allclose(rho, r, rtol=1e-3)
    np.testing.assert_allclose(np.diff(path.s), path.length / path.segments, rtol=1e-3)  # uniform arc length
    np.testing.assert_allclose(np.linalg.norm(path.tangent, axis=1), 1.0, rtol=1e-12)
    # the curve passes through its control points, and the tangent there is the circle's (along the point order)
    s, pt, tan = path.closest(ring)
    assert np.abs(pt - ring).max() < 1e-6
    along = np.stack([-np.sin(th), np.zeros(12), np.cos(th)], 1)
    assert np.einsum("ij,ij->i", tan, along).min() > 0.9999
    np.testing.assert_allclose(path.at(s), pt, atol=1e-12)
    # closed: arc length wraps, so a point just past the seam is found at the start
    assert path.at(np.array([path.length + 0.001]))[0] == pytest.approx(path.at(np.array([0.001]))[0])
    open_path = CurvePath(ring[:4], closed=False, spacing=0.0005)
    assert open_path.at(np.array([-1.0, 1.0])) == pytest.approx(np.stack([ring[0], ring[3]]), abs=1e-12)


@pytest.mark.parametrize("direction,sign", [("along", 1.0), ("against", -1.0)])
def test_on_its_path_a_bubble_feels_mu_along_the_tangent_and_eq9_sign_is_against(tmp_path, direction, sign):
    shot = shot_with(tmp_path, curve_table([[0.04, 0.02, 0.04], [0.04, 0.06, 0.04]], radius=0.01,
                                           direction=direction))
    state, stage, term = stage_for(shot, [[0.043, 0.04, 0.04]], [4.0])
    list(substeps(state, stage, 1e-9))  # one tiny substep: captured at its offset, nothing has moved yet
    kept = state.stage_state["curves"]
    assert kept["bubble"].tolist() == [0] and kept["offset"][0] == pytest.approx([0.003, 0.0, 0.0], abs=2e-4)
    stage.prepare(state)
    acc = term.evaluate(stage._prep.ctx)
    # at rest on its own L_n: only eq. (9), mu along the line (up for "along", down, the paper's sign, for "against")
    np.testing.assert_allclose(acc, np.broadcast_to([0.0, sign * term.curves[0].mu, 0.0], acc.shape), atol=1e-4)
    # it travels that way to that end of the line (downward against buoyancy: mu = 30 > 2 g), where it is let go
    for _ in substeps(state, stage, 0.5):
        if len(state.stage_state["curves"]["bubble"]) == 0:
            break
    assert state.stage_state["curves"]["reached_end"].tolist() == [1]
    end = 0.06 if sign > 0 else 0.02
    assert abs(centre_of(state, 0)[1] - end) < 0.003


def test_a_bubble_captured_by_a_helix_stays_on_its_own_parallel_curve_to_the_end(tmp_path):
    radius = 0.01
    pts = helix()
    shot = shot_with(tmp_path, curve_table(pts, radius=radius))
    start = pts[0] + np.array([0.0, 0.0, 0.004])  # 0.4 radius off the curve
    state, stage, term = stage_for(shot, [start], [4.0])
    cv = term.curves[0]
    worst, ended_at = 0.0, None
    for t in substeps(state, stage, 1.5):
        kept = state.stage_state["curves"]
        if len(kept["bubble"]):
            c = centre_of(state, 0)
            s = kept["s"][0]
            # distance from L_n = f + v_n, measured independently of the term: the nearest of dense samples of L_n
            near = cv.path.at(np.linspace(s - 0.01, s + 0.01, 2001)) + kept["offset"][0]
            worst = max(worst, float(np.linalg.norm(near - c, axis=1).min()))
        elif ended_at is None:
            ended_at = t
        if ended_at is not None and t > ended_at + 0.05:
            break
    kept = state.stage_state["curves"]
    assert ended_at is not None, "the bubble never reached the helix's end"
    assert kept["captured_total"].tolist() == [1] and kept["reached_end"].tolist() == [1]
    assert worst <= 0.3 * radius, worst / radius
    # let go at the end, and not captured again although it is still within radius of the curve's end
    assert len(kept["bubble"]) == 0 and kept["released_bubble"].tolist() == [0]
    stats = term.frame_stats(state)["curves"][0]
    assert stats["captured"] == 0 and stats["reached_end"] == 1.0 and stats["ever_captured"] == 1
    c = centre_of(state, 0)
    assert np.linalg.norm(c - pts[-1]) < radius + 0.05 * 0.5  # it rose from the end (0.05 s at < 0.5 m/s)


def test_two_bubbles_at_different_offsets_keep_them(tmp_path):
    # an S-bend rising in the plane z = 0.04; one bubble caught 5 mm behind the plane, one 7 mm off in front and aside
    pts = [[0.025, 0.015, 0.04], [0.03, 0.04, 0.04], [0.05, 0.06, 0.04], [0.055, 0.09, 0.04]]
    shot = shot_with(tmp_path, curve_table(pts, radius=0.012))
    state, stage, term = stage_for(shot, np.asarray(pts[0]) + [[0.0, 0.0, -0.005], [0.004, 0.0, 0.006]], [4.0, 4.0])
    cv = term.curves[0]
    worst_size, worst_gap, captured_steps = 0.0, 0.0, 0
    for _ in substeps(state, stage, 1.0):
        kept = state.stage_state["curves"]
        if len(kept["bubble"]) < 2:
            break
        captured_steps += 1
        v = kept["offset"]
        # each bubble's offset now: from the point of f at its own arc-length position to its centre
        now = np.stack([centre_of(state, b) for b in kept["bubble"]]) - cv.path.at(kept["s"])
        worst_size = max(worst_size, float(np.abs(np.linalg.norm(now, axis=1) / np.linalg.norm(v, axis=1) - 1).max()))
        gap, gap0 = now[1] - now[0], v[1] - v[0]  # parallel paths: the bubbles stay apart as they were caught
        worst_gap = max(worst_gap, float(np.linalg.norm(gap - gap0) / np.linalg.norm(gap0)))
    kept = state.stage_state["curves"]
    assert kept["captured_total"].tolist() == [2] and kept["reached_end"].tolist() == [2], "both travel the whole path"
    assert captured_steps > 100
    assert worst_size <= 0.25 and worst_gap <= 0.25, (worst_size, worst_gap)


def test_a_bubble_outside_the_radius_feels_nothing(tmp_path):
    line = curve_table([[0.03, 0.02, 0.04], [0.03, 0.09, 0.04]], radius=0.008)
    shot = shot_with(tmp_path, line)
    inside, outside = [0.034, 0.03, 0.04], [0.05, 0.03, 0.04]  # 4 mm and 20 mm from the line
    state, stage, term = stage_for(shot, [inside, outside], [4.0, 4.0])
    for _ in substeps(state, stage, 0.05):
        stage.prepare(state)
        ctx = stage._prep.ctx
        acc = term.evaluate(ctx)
        far = ctx.bubble == 1
        assert np.abs(acc[~far]).max() > 0.0
        assert np.all(acc[far] == 0.0)
    assert state.stage_state["curves"]["bubble"].tolist() == [0]
    # alone, the far bubble moves bit for bit as it does in the same shot without the curve
    alone, stage_a, _ = stage_for(shot, [outside], [4.0])
    plain, stage_p, none = stage_for(shot_with(tmp_path), [outside], [4.0])
    assert none is None
    list(substeps(alone, stage_a, 0.05))
    list(substeps(plain, stage_p, 0.05))
    assert len(alone.stage_state["curves"]["bubble"]) == 0
    assert np.array_equal(alone.particles.x, plain.particles.x) and np.array_equal(alone.particles.v, plain.particles.v)


def test_a_captured_bubble_that_bursts_is_dropped_from_the_state(tmp_path):
    shot = shot_with(tmp_path, curve_table([[0.04, 0.09, 0.04], [0.04, 0.119, 0.04]], radius=0.008))
    # bubble 0 rides the line up through the surface; bubble 1, far from it, keeps the stage stepping
    state, stage, term = stage_for(shot, [[0.04, 0.095, 0.04], [0.015, 0.02, 0.015]], [4.0, 4.0])
    list(substeps(state, stage, 1e-9))
    assert state.stage_state["curves"]["bubble"].tolist() == [0]
    for _ in substeps(state, stage, 0.3):
        if not (state.particles.bubble == 0).any():
            break
    assert not (state.particles.bubble == 0).any(), "bubble 0 should have reached the surface and burst"
    stats = term.frame_stats(state)["curves"][0]
    assert stats["captured"] == 0 and stats["ever_captured"] == 1 and stats["reached_end"] == 0.0
    list(substeps(state, stage, 1e-9))
    kept = state.stage_state["curves"]
    assert len(kept["bubble"]) == len(kept["offset"]) == len(kept["s"]) == 0
    assert kept["captured_total"].tolist() == [1] and kept["reached_end"].tolist() == [0]


def test_a_captured_bubble_that_swallows_a_free_one_goes_on_with_its_id_and_offset(tmp_path):
    shot = shot_with(tmp_path, curve_table([[0.04, 0.02, 0.04], [0.04, 0.11, 0.04]], radius=0.008))
    # a 6 mm bubble caught 6 mm off the line, pushed up by mu, runs into a free 3 mm one 8.5 mm off the line
    state, stage, term = stage_for(shot, [[0.046, 0.03, 0.04], [0.0485, 0.0362, 0.04]], [6.0, 3.0])
    list(substeps(state, stage, 1e-9))
    kept = state.stage_state["curves"]
    assert kept["bubble"].tolist() == [0]
    offset0 = kept["offset"][0].copy()
    for _ in substeps(state, stage, 0.1):
        if np.unique(state.particles.bubble).tolist() == [0]:
            break
    assert np.unique(state.particles.bubble).tolist() == [0], "the bubbles should have merged, keeping id 0"
    kept = state.stage_state["curves"]
    assert kept["bubble"].tolist() == [0] and kept["captured_total"].tolist() == [1]
    assert np.array_equal(kept["offset"][0], offset0)
    assert kept["distance"][0] < 0.3 * 0.008


def test_the_window_captures_only_while_it_lasts_and_lets_go_at_frame_end(tmp_path):
    line = [[0.04, 0.02, 0.04], [0.04, 0.1, 0.04]]
    shot = shot_with(tmp_path, curve_table(line, radius=0.008, frame_start=3, frame_end=4))
    # frame f is computed over ((f - 2)/24, (f - 1)/24] s: the curve acts from 1/24 s, lets go after frame 4 (3/24 s)
    state, stage, term = stage_for(shot, [[0.04, 0.025, 0.04]], [4.0])
    for t in substeps(state, stage, 0.16):
        kept = state.stage_state["curves"]
        if min(abs(t - 1 / 24), abs(t - 3 / 24)) > 1e-9:  # clear of the boundaries' rounding
            assert (len(kept["bubble"]) == 1) == (1 / 24 < t < 3 / 24), t
    kept = state.stage_state["curves"]
    assert kept["captured_total"].tolist() == [1] and kept["reached_end"].tolist() == [0]
    assert kept["released_bubble"].tolist() == [0]
    stage.prepare(state)
    assert np.all(term.evaluate(stage._prep.ctx) == 0.0)


def test_a_closed_curve_never_lets_go_and_carries_the_bubble_round(tmp_path):
    th = np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ring = np.stack([0.04 + 0.02 * np.cos(th), 0.05 + 0.01 * np.sin(th), np.full(8, 0.04)], 1)  # upright loop
    shot = shot_with(tmp_path, curve_table(ring, radius=0.008, closed=True))
    state, stage, term = stage_for(shot, [ring[0]], [4.0])
    travelled, last = 0.0, None
    for _ in substeps(state, stage, 0.8):
        s = state.stage_state["curves"]["s"]
        assert len(s) == 1, "a closed curve has no end to let go at"
        if last is not None:
            ds = (s[0] - last + 0.5 * term.curves[0].path.length) % term.curves[0].path.length
            travelled += ds - 0.5 * term.curves[0].path.length
        last = s[0]
    assert travelled > term.curves[0].path.length  # more than once round, downhill stretch included
    assert term.frame_stats(state)["curves"][0]["distance_max"] < 0.3


# the tiny shot's tank with a smaller, denser emitter and one curve ({points})
CLI_SHOT = (TINY_SHOT.replace('name = "tiny"', 'name = "curly"').replace("frame_end = 4", "frame_end = 8")
            .replace("\nradius = 0.006", "\nradius = 0.004").replace("rate = 60.0", "rate = 80.0")
            .replace("diameter_max_mm = 5.0", "diameter_max_mm = 4.0")
            + "[[curves]]\npoints = {points}\nradius = 0.008\n")


def test_resume_is_bit_identical_with_captured_bubbles(tmp_path):
    from bubblebatch.io import checkpoint
    from bubblebatch.model.particles import FIELDS
    from tests.conftest import write_shot
    from tests.test_resume_bitwise import final_state, run

    shot = write_shot(tmp_path, CLI_SHOT.format(points=[[0.02, 0.012, 0.02], [0.028, 0.025, 0.02],
                                                        [0.02, 0.038, 0.026]]), "curly.toml")
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(["simulate", str(shot), "--out", str(straight), "--frames", "1:8"])
    run(["simulate", str(shot), "--out", str(split), "--frames", "1:5"])
    mid = final_state(split)
    assert len(mid.stage_state["curves"]["bubble"]) > 0, "the test needs captured bubbles in the checkpoint"
    run(["resume", str(split), "--frames", ":8"])
    a, b = final_state(straight), final_state(split)
    assert len(a.stage_state["curves"]["bubble"]) > 0
    assert set(a.stage_state["curves"]) == set(b.stage_state["curves"])
    for k, arr in a.stage_state["curves"].items():
        assert arr.dtype == b.stage_state["curves"][k].dtype and np.array_equal(arr, b.stage_state["curves"][k]), k
    for k in FIELDS:
        assert np.array_equal(a.particles.arrays[k], b.particles.arrays[k]), k
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)
    import json

    recs = [json.loads(ln) for ln in (split / "stats.jsonl").read_text().splitlines()]
    assert recs[-1]["curves"][0]["name"] == "curve0" and recs[-1]["curves"][0]["ever_captured"] > 0


@pytest.mark.parametrize("points,message", [
    ("[[0.02, 0.01, 0.02]]", "curves[0].points: needs at least two points (got 1)"),
    ("[[0.02, 0.01, 0.02], [0.02, 0.03, 0.02], [0.02, 0.03, 0.02]]", "curves[0].points: points 1 and 2 coincide"),
    ("[[0.02, 0.01, 0.02], [0.02, 0.09, 0.02]]", "curves[0].points: point 1 lies outside the domain"),
])
def test_bad_curve_points_exit_2_with_one_line_naming_file_and_key(tmp_path, points, message):
    from bubblebatch.cli.main import cli

    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(CLI_SHOT.format(points=points)))
    r = CliRunner().invoke(cli, ["validate", str(path)])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    assert lines[0].startswith(f"error: {path}: {message}"), lines[0]


def test_validate_lists_the_curve_term(tmp_path):
    from bubblebatch.cli.main import cli

    path = tmp_path / "ok.toml"
    path.write_text(CLI_SHOT.format(points=[[0.02, 0.012, 0.02], [0.028, 0.025, 0.02]]))
    r = CliRunner().invoke(cli, ["validate", str(path)])
    assert r.exit_code == 0 and "term  curves" in r.output, r.output
