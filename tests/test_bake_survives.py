"""A bake that survives: resume after a kill before any checkpoint, the substep guard, retries of a
diverged frame, refused writes (disk full, permission) and what --overwrite keeps."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.errors import EXIT_FAILED, EXIT_GUARD
from bubblebatch.io import checkpoint, manifest, rundir
from bubblebatch.io.cache import read_frame
from bubblebatch.model.particles import FIELDS

from .conftest import TINY_SHOT, write_shot


def invoke(*args):
    return CliRunner().invoke(cli, list(args))


def error_lines(r) -> list[str]:
    assert "Traceback" not in r.output, r.output
    return [ln for ln in r.output.splitlines() if ln.startswith("error:")]


def newest_checkpoint_state(run_dir: Path):
    return checkpoint.read_checkpoint(checkpoint.list_checkpoints(run_dir / "checkpoints")[-1])[0]


def status(run_dir: Path) -> dict:
    return json.loads((run_dir / "status.json").read_text())


def stats(run_dir: Path) -> list[dict]:
    return [json.loads(ln) for ln in (run_dir / "stats.jsonl").read_text().splitlines() if ln.strip()]


def assert_same_run(a: Path, b: Path, frames) -> None:
    sa, sb = newest_checkpoint_state(a), newest_checkpoint_state(b)
    assert checkpoint.state_digest(sa) == checkpoint.state_digest(sb)
    for f in frames:
        fa, fb = read_frame(a / f"cache/tiny.{f:04d}.h5"), read_frame(b / f"cache/tiny.{f:04d}.h5")
        assert all(np.array_equal(fa.particles.arrays[k], fb.particles.arrays[k]) for k in FIELDS), f


# -- resume after a kill before the first checkpoint -----------------------------------------------------------
def test_a_run_killed_before_its_first_checkpoint_resumes_from_the_start_bit_for_bit(tmp_path):
    shot = write_shot(tmp_path, TINY_SHOT.replace("frame_end = 4", "frame_end = 400")
                      .replace("checkpoint_every = 2", "checkpoint_every = 1000"))
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "bubblebatch", "-q", "simulate", str(shot), "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not (killed / "cache/tiny.0003.h5").exists():
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert (killed / "cache/tiny.0003.h5").exists(), "frame 3 was not written within 120 s"
    assert not checkpoint.list_checkpoints(killed / "checkpoints")

    r = invoke("info", str(killed))
    assert r.exit_code == 0, r.output
    assert "None" not in r.output and "checkpoints: none yet" in r.output, r.output
    assert "gone: killed" in r.output or "not recorded yet" in r.output, r.output

    r = invoke("-q", "resume", str(killed), "--frames", ":6")
    assert r.exit_code == 0, r.output
    straight = tmp_path / "straight"
    r = invoke("-q", "simulate", str(shot), "--out", str(straight), "--frames", "1:6")
    assert r.exit_code == 0, r.output
    assert_same_run(straight, killed, range(1, 7))
    assert [s["frame"] for s in stats(killed)] == [2, 3, 4, 5, 6]
    assert status(killed)["state"] == "done"
    assert not [p for p in killed.rglob(".*.tmp*")]


def test_info_on_a_folder_with_only_the_run_files_speaks_in_words(tiny_shot, tmp_path):
    from bubblebatch.shot.load import load_shot

    out = tmp_path / "fresh"
    out.mkdir()
    rundir.write_run_files(out, load_shot(tiny_shot))  # what a run killed while compiling leaves
    r = invoke("info", str(out))
    assert r.exit_code == 0, r.output
    assert "None" not in r.output, r.output
    assert "status: not recorded yet" in r.output and "cached frames: none" in r.output


# -- the substep guard --------------------------------------------------------------------------------------
# Bubbles of ~800 g: the force limit on dt collapses. (Their speed would trip solver.max_speed first; the
# bound is lifted so that the guard is what stops them.)
# the paper's explicit eq. (3) at 100 g without added mass: its stiffness collapses the stable step
COLLAPSING = ["--set", "water.gravity=100", "--set", "bubbles.added_mass=0", "--set", "solver.max_speed=1e6",
              "--set", "bubbles.pressure=paper"]


def test_the_collapsing_shot_stops_within_a_second_of_simulation(tiny_shot, tmp_path, substep_counter):
    # with the default bounds: its speed or its time step, whichever gives first
    r = invoke("simulate", str(tiny_shot), "--out", str(tmp_path / "col"), *COLLAPSING[:4])
    assert r.exit_code in (EXIT_FAILED, EXIT_GUARD), r.output
    (line,) = error_lines(r)
    assert "the bubbles stage" in line and ("solver.max_speed" in line or "solver.min_dt" in line), line
    assert substep_counter["n"] < 3 * 2000


@pytest.fixture
def substep_counter(monkeypatch):
    """Counts the bubble stage's substeps (its step, or each step of its subcycle)."""
    from bubblebatch.bubbles.stage import BubbleStage

    count = {"n": 0}
    original = BubbleStage._substep

    def counted(self, state, dt, t):
        count["n"] += 1
        return original(self, state, dt, t)

    monkeypatch.setattr(BubbleStage, "_substep", counted)
    return count


def test_the_guard_stops_a_collapsing_time_step_within_max_substeps(tiny_shot, tmp_path, substep_counter):
    out = tmp_path / "col"
    r = invoke("simulate", str(tiny_shot), "--out", str(out), *COLLAPSING,
               "--set", "solver.min_dt=0", "--set", "solver.max_substeps=50", "--set", "solver.retries=0")
    assert r.exit_code == EXIT_GUARD, r.output
    (line,) = error_lines(r)
    assert "solver.max_substeps = 50 substeps" in line and "bubbles stage" in line, line
    done = stats(out)
    # the frame that collapsed took the 50 substeps the guard allows, and not one more
    assert substep_counter["n"] == sum(s["substeps"] for s in done) + 50
    st = status(out)
    assert st["state"] == "stopped" and "solver.max_substeps" in st["reason"]
    good = newest_checkpoint_state(out)  # the last good frame, checkpointed and verified
    assert good.clock.frame == st["frame"] == (done[-1]["frame"] if done else 1)
    assert good.clock.frame_substeps == 0


def test_the_guard_stops_when_dt_falls_below_min_dt(tiny_shot, tmp_path, substep_counter):
    out = tmp_path / "col"
    r = invoke("simulate", str(tiny_shot), "--out", str(out), *COLLAPSING)
    assert r.exit_code == EXIT_GUARD, r.output
    (line,) = error_lines(r)
    assert "below solver.min_dt = 1e-06 s" in line and "bubbles stage" in line, line
    # stopped on the floor, long before the frame's 2000 substeps ran out
    assert substep_counter["n"] - sum(s["substeps"] for s in stats(out)) < 200


def test_on_substep_limit_warn_keeps_going_and_says_so(tiny_shot, tmp_path):
    out = tmp_path / "warn"
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:3",
               "--set", "solver.max_substeps=3", "--set", 'solver.on_substep_limit="warn"')
    assert r.exit_code == 0, r.output
    assert "needs more than solver.max_substeps = 3" in r.output
    assert any(s["substep_limit_exceeded"] for s in stats(out)) and max(s["substeps"] for s in stats(out)) > 3


# -- recovery from divergence ----------------------------------------------------------------------------------
@pytest.fixture
def nan_in_frame(monkeypatch):
    """``nan_in_frame(frame, times)``: the bubbles' velocities turn NaN in ``frame``'s first ``times`` tries."""
    from bubblebatch.bubbles.stage import BubbleStage

    def arm(frame: int, times: int):
        left = {"n": times}
        original = BubbleStage.step

        def poisoned(self, state, dt):
            original(self, state, dt)
            if state.clock.frame + 1 == frame and left["n"] > 0 and len(state.particles):
                left["n"] -= 1
                state.particles.v[0, 0] = np.nan

        monkeypatch.setattr(BubbleStage, "step", poisoned)
        return left

    return arm


def test_a_nan_frame_is_redone_with_halved_cfl_and_the_run_finishes(tiny_shot, tmp_path, nan_in_frame):
    clean = tmp_path / "clean"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(clean), "--frames", "1:5").exit_code == 0
    nan_in_frame(3, 1)
    out = tmp_path / "retried"
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:5")
    assert r.exit_code == 0, r.output
    assert "frame 3: air particle positions or velocities became NaN/Inf (the bubbles stage)" in r.output
    rec = {s["frame"]: s for s in stats(out)}
    assert rec[3]["retries"] == 1 and rec[3]["dt_scale"] == 0.5 and "NaN" in rec[3]["retry_reasons"][0]
    assert all(rec[f]["retries"] == 0 for f in (2, 4, 5))
    base = {s["frame"]: s for s in stats(clean)}
    assert rec[3]["substeps"] > base[3]["substeps"]  # the redo took smaller steps
    assert rec[2] == {**base[2], "wall": rec[2]["wall"], "wall_frame": rec[2]["wall_frame"]}

    # Deterministic: the same retry in a run stopped before it and resumed gives the same bits.
    split = tmp_path / "split"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(split), "--frames", "1:2").exit_code == 0
    nan_in_frame(3, 1)
    assert invoke("-q", "resume", str(split), "--frames", ":5").exit_code == 0
    assert_same_run(out, split, range(1, 6))
    assert stats(split)[1]["retries"] == 1


def test_a_frame_that_stays_nan_fails_after_its_retries_with_the_last_good_frame_checkpointed(
        tiny_shot, tmp_path, nan_in_frame):
    nan_in_frame(3, 100)
    out = tmp_path / "fails"
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:5",
               "--set", "output.checkpoint_every=100")
    assert r.exit_code == EXIT_FAILED, r.output
    (line,) = error_lines(r)
    assert "frame 3: air particle positions or velocities became NaN/Inf (the bubbles stage)" in line
    assert "after 2 retries" in line and "x0.25" in line and "stopped at frame 2" in line
    st = status(out)
    assert st["state"] == "failed" and st["frame"] == 2 and "NaN" in st["reason"]
    good = newest_checkpoint_state(out)
    assert good.clock.frame == 2 and good.clock.frame_substeps == 0
    assert np.isfinite(good.particles.v).all()


def test_cohesion_1000_trips_the_speed_bound_of_the_explicit_pressure(tiny_shot, tmp_path):
    from bubblebatch.sim.guard import fastest_bubble

    out = tmp_path / "fast"
    # the paper's explicit eq. (3) rings up under a cohesion 1000 times its pressure; the implicit one holds
    r = invoke("simulate", str(tiny_shot), "--out", str(tmp_path / "held"), "--set", "bubbles.cohesion=1000")
    assert r.exit_code == 0, r.output
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--set", "bubbles.cohesion=1000",
               "--set", "bubbles.pressure=paper")
    assert r.exit_code == EXIT_FAILED, r.output
    (line,) = error_lines(r)
    assert "solver.max_speed = 10 m/s (the bubbles stage), after 2 retries" in line, line
    assert [ln for ln in r.output.splitlines() if "redoing it from frame" in ln]
    for f in (out / "cache").glob("*.h5"):
        d = read_frame(f)
        assert np.isfinite(d.particles.v).all()
        assert fastest_bubble(d.particles, 8) <= 10.0
        assert (np.linalg.norm(d.particles.v, axis=1) <= 5 * 10.0).all()


# -- refused writes ----------------------------------------------------------------------------------------
@pytest.fixture
def refuse_writes(monkeypatch):
    """``refuse_writes(code, match, after=0)``: the atomic writer's commit of the ``after + 1``-th file
    whose name holds ``match`` fails with errno ``code``, and every one after it."""
    from bubblebatch.io import atomic

    def arm(code: int, match: str, after: int = 0):
        seen = {"n": 0}
        original = atomic._commit

        def commit(tmp, path, durable):
            if match in Path(path).name:
                seen["n"] += 1
                if seen["n"] > after:
                    raise OSError(code, os.strerror(code), str(tmp))
            return original(tmp, path, durable)

        monkeypatch.setattr(atomic, "_commit", commit)
        return lambda: monkeypatch.setattr(atomic, "_commit", original)

    return arm


def test_a_full_disk_stops_the_run_with_one_line_and_keeps_the_previous_checkpoint(
        tiny_shot, tmp_path, refuse_writes):
    out = tmp_path / "full"
    release = refuse_writes(errno.ENOSPC, "ckpt.", after=1)  # the first checkpoint (frame 2) goes through
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:6")
    assert r.exit_code == EXIT_FAILED, r.output
    (line,) = error_lines(r)
    assert "no space left on device" in line and "checkpoints/ckpt.000004" in line, line
    st = status(out)
    assert st["state"] == "failed" and "no space left on device" in st["reason"]
    (ck,) = checkpoint.list_checkpoints(out / "checkpoints")
    state, _ = checkpoint.read_checkpoint(ck)  # readable and verified
    assert state.clock.frame == 2 and st["last_checkpoint"] == ck.name
    assert not list(out.rglob(".*.tmp*"))
    release()
    r = invoke("-q", "resume", str(out))
    assert r.exit_code == 0, r.output
    straight = tmp_path / "straight"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(straight), "--frames", "1:6").exit_code == 0
    assert_same_run(straight, out, range(1, 7))


def test_a_write_refused_by_permissions_stops_the_run_as_failed(tiny_shot, tmp_path, refuse_writes):
    out = tmp_path / "denied"
    refuse_writes(errno.EACCES, "tiny.0003.h5")
    r = invoke("simulate", str(tiny_shot), "--out", str(out))
    assert r.exit_code == EXIT_FAILED, r.output
    (line,) = error_lines(r)
    assert "cannot write cache/tiny.0003.h5 (permission denied)" in line, line
    assert status(out)["state"] == "failed" and not (out / "cache/tiny.0003.h5").exists()


def test_a_real_full_filesystem_stops_the_run_with_one_line(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True,
                              text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as err:
        pytest.skip(f"cannot mount a 3 MB tmpfs to fill ({err})")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a 3 MB tmpfs to fill: {(done.stderr or done.stdout).strip()}")
    try:
        shot = write_shot(tmp_path, TINY_SHOT.replace("frame_end = 4", "frame_end = 60")
                          .replace("particles = []", 'particles = ["usd"]'))
        free = os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize
        (mnt / "ballast").write_bytes(b"\0" * max(0, free - 400_000))  # leave about 400 kB
        out = mnt / "run"
        proc = subprocess.run([sys.executable, "-m", "bubblebatch", "-q", "simulate", str(shot), "--out", str(out)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == EXIT_FAILED, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr and "Error in" not in proc.stderr, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len([ln for ln in lines if ln.startswith("error:")]) == 1, proc.stderr
        assert "no space left on device" in proc.stderr, proc.stderr
        st = status(out)
        assert st["state"] == "failed" and "no space left on device" in st["reason"]
        cks = checkpoint.list_checkpoints(out / "checkpoints")
        assert cks, "the run checkpointed nothing before the disk filled"
        checkpoint.read_checkpoint(cks[-1])
        assert not list(out.rglob(".*.tmp*"))
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30)


# -- --overwrite keeps what the tool did not write ------------------------------------------------------------
def test_overwrite_removes_only_the_runs_own_files_and_names_the_rest(tiny_shot, tmp_path):
    out = tmp_path / "show"
    r = invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:4",
               "--set", 'output.particles=["ply"]')
    assert r.exit_code == 0, r.output
    (out / "notes.txt").write_text("mine")
    for rel in ("vdb/mine.vdb", "particles/mine.ply", "cache/tiny.notes.h5", "checkpoints/keep.h5"):
        (out / rel).parent.mkdir(exist_ok=True)
        (out / rel).write_bytes(b"user data")
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:2", "--overwrite")
    assert r.exit_code == 0, r.output
    assert "kept 5 file(s)" in r.output and "vdb/mine.vdb" in r.output and "notes.txt" in r.output
    assert (out / "notes.txt").read_text() == "mine"
    for rel in ("vdb/mine.vdb", "particles/mine.ply", "cache/tiny.notes.h5", "checkpoints/keep.h5"):
        assert (out / rel).read_bytes() == b"user data", rel
    # the first run's frames 3 and 4 went with it; the second run wrote 1 and 2 only
    assert sorted(p.name for p in (out / "cache").glob("tiny.0*.h5")) == ["tiny.0001.h5", "tiny.0002.h5"]
    assert not (out / "particles/tiny.0004.ply").exists()
    assert [s["frame"] for s in stats(out)] == [2]


def test_a_folder_of_other_work_takes_a_run_without_overwrite_and_keeps_it(tiny_shot, tmp_path):
    out = tmp_path / "shared"
    (out / "vdb").mkdir(parents=True)
    (out / "vdb/mine.vdb").write_bytes(b"user data")
    (out / "status.json").write_text("{}")  # named like ours, but no run wrote it
    r = invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:2")
    assert r.exit_code == 0, r.output
    assert (out / "vdb/mine.vdb").read_bytes() == b"user data"
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:2")
    assert r.exit_code == 2 and "already holds a run" in r.output


def test_the_manifest_judges_by_listing_and_naming(tmp_path):
    run = tmp_path / "r"
    (run / "cache").mkdir(parents=True)
    manifest.start(run, "shot")
    manifest.record(run, [run / "cache/shot.0001.h5", run / "cache/other.0001.h5", run / "notes.txt"])
    for rel in ("cache/shot.0001.h5", "cache/shot.0002.h5", "cache/other.0001.h5", "notes.txt",
                "cache/.shot.0001.tmp123-0a1b2c3d.h5"):
        (run / rel).write_bytes(b"")
    ours, others = manifest.owned(run, None)
    # listed and named: ours; named but not listed, or listed but not named: not ours
    assert sorted(ours) == ["cache/.shot.0001.tmp123-0a1b2c3d.h5", "cache/shot.0001.h5", "manifest.txt"]
    assert sorted(others) == ["cache/other.0001.h5", "cache/shot.0002.h5", "notes.txt"]


def test_a_retry_beside_the_grid_water_restores_its_arrays_and_resumes_bit_for_bit(tmp_path, nan_in_frame):
    """The water keeps its own arrays (KeepsOwnArrays): a redo starts from the last good frame's copy of
    them, and a run stopped before the redo and resumed reaches the same bits, water included."""
    from .test_resume_bitwise import WATER_SHOT

    shot = write_shot(tmp_path, WATER_SHOT, "wet.toml")
    nan_in_frame(3, 1)
    straight = tmp_path / "a"
    assert invoke("-q", "simulate", str(shot), "--out", str(straight), "--frames", "1:4").exit_code == 0
    split = tmp_path / "b"
    assert invoke("-q", "simulate", str(shot), "--out", str(split), "--frames", "1:2").exit_code == 0
    nan_in_frame(3, 1)
    assert invoke("-q", "resume", str(split), "--frames", ":4").exit_code == 0
    for run in (straight, split):
        assert [s["retries"] for s in stats(run)][-3:] == [0, 1, 0]
    a, b = newest_checkpoint_state(straight), newest_checkpoint_state(split)
    assert a.water and all(np.array_equal(a.water[k], b.water[k]) for k in a.water)
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)


def test_the_speed_bound_is_on_bubbles_and_a_lone_flung_particle_passes_below_five_times_it():
    from bubblebatch.model.particles import AirParticles
    from bubblebatch.model.state import Clock, SimState
    from bubblebatch.sim.guard import FrameDiverged, SubstepGuard, fastest_bubble

    n = 28  # a bubble of 27 particles at 3 m/s, one particle of its own (id 1) flung out
    v = np.zeros((n, 3))
    v[:27, 1] = 3.0
    bubble = np.zeros(n, np.int64)
    bubble[27] = 1
    p = AirParticles({"x": np.random.default_rng(0).random((n, 3)), "v": v, "radius": np.full(n, 5e-4),
                      "volume": np.full(n, 1e-9), "pid": np.arange(n), "bubble": bubble, "birth": np.zeros(n)})
    state = SimState(Clock(1, 0.0), p, next_pid=n, next_bubble=2)
    guard = SubstepGuard({"max_substeps": 10, "min_dt": 0.0, "on_substep_limit": "stop", "max_speed": 10.0}, 27)
    p.v[27] = [0.0, 40.0, 0.0]                       # spray: under 5 x 10 m/s
    guard.check_particles(state)
    p.v[27] = [0.0, 51.0, 0.0]                       # past the spray bound
    with pytest.raises(FrameDiverged, match="an air particle moves at 51 m/s"):
        guard.check_particles(state)
    p.v[27] = 0.0
    p.v[:27, 1] = np.linspace(8.0, 16.0, 27)         # the bubble's own mean: 12 m/s
    assert fastest_bubble(p, 8) == pytest.approx(12.0)
    with pytest.raises(FrameDiverged, match="a bubble moves at 12 m/s"):
        guard.check_particles(state)


def test_the_water_speed_bound_is_on_the_water_below_its_surface_layer_and_spray_passes_below_five_times_it():
    from bubblebatch.model.state import Clock, SimState
    from bubblebatch.sim.guard import SPRAY_NEIGHBOURS, FrameDiverged, SubstepGuard

    class Water:  # a stage that bounds its speed (model.stage.BoundsSpeed): its fastest face, its bulk's
        name = "water"

        def __init__(self, fastest, bulk):
            self.fastest, self.bulk = fastest, bulk

        def max_speed(self):
            return self.fastest

        def bulk_speed(self, min_neighbours):
            assert min_neighbours == SPRAY_NEIGHBOURS
            return self.bulk

    state = SimState(Clock(1, 0.0))
    guard = SubstepGuard({"max_substeps": 10, "min_dt": 0.0, "on_substep_limit": "stop", "max_speed": 10.0}, 27)
    guard.check_substep(state, [Water(28.0, 4.0)])  # a corner jet at 28 m/s over water at 4 m/s
    with pytest.raises(FrameDiverged, match="the water moves at 12 m/s"):
        guard.check_substep(state, [Water(28.0, 12.0)])
    with pytest.raises(FrameDiverged, match="the water moves at 51 m/s, above 5 x"):
        guard.check_substep(state, [Water(51.0, 4.0)])
    with pytest.raises(FrameDiverged, match="NaN"):
        guard.check_substep(state, [Water(float("nan"), 4.0)])
