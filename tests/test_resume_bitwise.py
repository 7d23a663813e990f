"""A resumed run equals an uninterrupted one, bit for bit (Oceananigans-style zero-tolerance check)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.io import checkpoint
from bubblebatch.model.particles import FIELDS


def run(args):
    r = CliRunner().invoke(cli, ["-q", *args], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return r


def final_state(run_dir):
    state, _ = checkpoint.read_checkpoint(checkpoint.list_checkpoints(run_dir / "checkpoints")[-1])
    return state


def assert_same_frame_caches(a_dir, b_dir, frames):
    """The particle arrays of the frame caches of two runs of the tiny shot are equal, bit for bit."""
    from bubblebatch.io.cache import read_frame

    for f in frames:
        fa, fb = read_frame(a_dir / f"cache/tiny.{f:04d}.h5"), read_frame(b_dir / f"cache/tiny.{f:04d}.h5")
        assert all(np.array_equal(fa.particles.arrays[k], fb.particles.arrays[k]) for k in FIELDS), f


def test_n_frames_straight_equal_half_checkpoint_resume_half(tiny_shot, tmp_path):
    n = 6
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(["simulate", str(tiny_shot), "--out", str(straight), "--frames", f"1:{1 + n}"])
    run(["simulate", str(tiny_shot), "--out", str(split), "--frames", f"1:{1 + n // 2}"])
    run(["resume", str(split), "--frames", f":{1 + n}"])
    a, b = final_state(straight), final_state(split)
    assert len(a.particles) > 20, "the test needs bubbles in flight"
    for k in FIELDS:
        assert np.array_equal(a.particles.arrays[k], b.particles.arrays[k]), k
    assert a.clock == b.clock and a.emitters == b.emitters and a.counters == b.counters
    assert (a.next_pid, a.next_bubble) == (b.next_pid, b.next_bubble)
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)
    assert_same_frame_caches(straight, split, range(1, 2 + n))  # the frame caches agree too


def test_same_shot_and_seed_give_the_same_bits_and_another_seed_does_not(tiny_shot, tmp_path):
    run(["simulate", str(tiny_shot), "--out", str(tmp_path / "a"), "--frames", "1:3"])
    run(["simulate", str(tiny_shot), "--out", str(tmp_path / "b"), "--frames", "1:3"])
    run(["simulate", str(tiny_shot), "--out", str(tmp_path / "c"), "--frames", "1:3", "--set", "shot.seed=4"])
    da, db, dc = (checkpoint.state_digest(final_state(tmp_path / x)) for x in "abc")
    assert da == db != dc


def test_a_corrupt_newest_checkpoint_is_reported_and_the_previous_good_one_used(tiny_shot, tmp_path):
    out = tmp_path / "r"
    run(["simulate", str(tiny_shot), "--out", str(out), "--frames", "1:5"])
    cks = checkpoint.list_checkpoints(out / "checkpoints")
    assert len(cks) >= 2
    data = cks[-1].read_bytes()
    cks[-1].write_bytes(data[: len(data) // 2])  # truncated
    r = CliRunner().invoke(cli, ["resume", str(out), "--frames", ":6"])
    assert r.exit_code == 0, r.output
    assert "unreadable or truncated checkpoint" in r.output and "skipped" in r.output


def test_resume_refuses_a_checkpoint_from_another_shot_unless_forced(tiny_shot, tmp_path):
    out = tmp_path / "r"
    run(["simulate", str(tiny_shot), "--out", str(out), "--frames", "1:3"])
    shot_copy = out / "shot.toml"
    shot_copy.write_text(shot_copy.read_text().replace("rate = 60.0", "rate = 30.0"))
    r = CliRunner().invoke(cli, ["resume", str(out), "--frames", ":5"])
    assert r.exit_code == 2 and "different shot" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(cli, ["-q", "resume", str(out), "--frames", ":5", "--force"])
    assert r.exit_code == 0, r.output


def test_a_bit_flip_in_a_checkpoint_is_caught_by_its_checksum(tiny_shot, tmp_path):
    import h5py

    out = tmp_path / "r"
    run(["simulate", str(tiny_shot), "--out", str(out), "--frames", "1:3"])
    ck = checkpoint.list_checkpoints(out / "checkpoints")[-1]
    copy = tmp_path / "copy.h5"
    shutil.copy(ck, copy)
    with h5py.File(copy, "r+") as f:
        f["particles/x"][0, 0] += 1e-9
    import pytest

    with pytest.raises(checkpoint.CheckpointError, match="checksum"):
        checkpoint.read_checkpoint(copy)


WATER_SHOT = """
[shot]
name = "wet"
fps = 48
frame_start = 1
frame_end = 5
seed = 5
[domain]
min = [0.0, 0.0, 0.0]
max = [0.16, 0.12, 0.08]
voxel_size = 0.01
[water]
boxes = [[[0.0, 0.0, 0.0], [0.06, 0.09, 0.08]]]
[[emitters]]
type = "box"
min = [0.01, 0.01, 0.02]
max = [0.05, 0.03, 0.06]
rate = 40.0
diameter_mm = 5.0
[output]
dir = "run"
particles = []
grids = []
checkpoint_every = 2
"""


@pytest.mark.parametrize("collider,surface", [(False, "pls"), (True, "pls"), (True, "flip")])
def test_resume_is_bit_identical_with_the_water_solver_and_bubbles_riding_it(tmp_path, collider, surface):
    from .conftest import write_shot

    text = WATER_SHOT.replace("[water]\n", f'[water]\nsurface = "{surface}"\n', 1)
    if collider:  # a block in the flow's way: solid to the water, and the bubbles slide along it
        import trimesh

        block = trimesh.creation.box(extents=(0.03, 0.06, 0.08))
        block.apply_translation([0.11, 0.03, 0.04])
        block.export(tmp_path / "block.stl")
        text = text.replace("[[emitters]]", 'colliders = ["block.stl"]\n[[emitters]]', 1)
    shot = write_shot(tmp_path, text, "wet.toml")
    run(["simulate", str(shot), "--out", str(tmp_path / "a"), "--frames", "1:5"])
    run(["simulate", str(shot), "--out", str(tmp_path / "b"), "--frames", "1:3"])
    run(["resume", str(tmp_path / "b"), "--frames", ":5"])
    a, b = final_state(tmp_path / "a"), final_state(tmp_path / "b")
    assert a.water and set(a.water) == set(b.water)
    assert ("solid" in a.water) == collider
    assert ("flip_positions" in a.water) == (surface == "flip")
    assert a.water["volume_integral"] != 0.0  # the volume control acted, and its state is in the checkpoint
    for k in a.water:
        assert np.array_equal(a.water[k], b.water[k]), k
    for k in FIELDS:
        assert np.array_equal(a.particles.arrays[k], b.particles.arrays[k]), k
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)


@pytest.mark.parametrize("overrides", [[], ["water.dynamics=on", "bubbles.two_way=true"]],
                         ids=["bubbles", "bubbles+water"])
def test_a_run_stopped_by_a_signal_mid_frame_resumes_to_the_same_bits(tiny_shot, tmp_path, monkeypatch, overrides):
    import signal

    from bubblebatch.sim import progress, run as run_module

    sets = [a for o in overrides for a in ("--set", o)]
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(["simulate", str(tiny_shot), "--out", str(straight), "--frames", "1:4", *sets])

    stops = []

    class Recorded(run_module.StopRequested):
        def __init__(self, *args):
            super().__init__(*args)
            stops.append(self)

    def substep(self, frame, substeps, particles):  # SIGTERM as the second substep of frame 3 ends
        if frame == 3 and substeps == 2 and stops[-1].signal is None:
            stops[-1].signal = signal.SIGTERM

    monkeypatch.setattr(run_module, "StopRequested", Recorded)
    monkeypatch.setattr(progress.Progress, "substep", substep)
    r = CliRunner().invoke(cli, ["-q", "simulate", str(tiny_shot), "--out", str(split), "--frames", "1:4", *sets])
    assert r.exit_code == 3, r.output
    mid = final_state(split)
    assert mid.clock.frame == 2 and mid.clock.frame_substeps == 2  # the checkpoint is inside frame 3
    monkeypatch.undo()
    run(["resume", str(split), "--frames", ":4"])
    a, b = final_state(straight), final_state(split)
    assert len(a.particles) > 20, "the test needs bubbles in flight"
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)
    assert_same_frame_caches(straight, split, range(1, 5))


def test_a_run_stopped_at_its_time_limit_exits_3_and_resumes_to_the_same_bits(tiny_shot, tmp_path):
    import json

    straight, split = tmp_path / "straight", tmp_path / "split"
    run(["simulate", str(tiny_shot), "--out", str(straight), "--frames", "1:4"])
    # a limit already past when the loop starts: the run stops at its first substep, checkpointed
    r = CliRunner().invoke(cli, ["-q", "simulate", str(tiny_shot), "--out", str(split), "--frames", "1:4",
                                 "--time-limit", "1e-9"])
    assert r.exit_code == 3, r.output
    status = json.loads((split / "status.json").read_text())
    assert status["state"] == "stopped" and "--time-limit" in status["reason"], status
    assert final_state(split).clock.frame == 1
    run(["resume", str(split), "--time-limit", "3600"])
    a, b = final_state(straight), final_state(split)
    assert a.clock.frame == b.clock.frame == 4
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)
    assert_same_frame_caches(straight, split, range(1, 5))
