"""Starting and resuming runs: the glue between a shot, a run directory and the simulation loop."""

from __future__ import annotations

import logging
from pathlib import Path

from ..io import checkpoint, rundir
from ..io.cache import cache_path
from ..errors import RunFailed, UserError
from ..io.atomic import write_failure
from ..shot.estimate import shot_warnings
from ..shot.load import parse_shot_text, toml_string
from .progress import Progress
from .run import RunResult, Simulation, StopRequested, initial_state

log = logging.getLogger("bubblebatch")


def start_run(shot, *, overwrite: bool, progress: Progress | None = None,
              stop: StopRequested | None = None) -> RunResult:
    """Run ``shot`` from its first frame into its output.dir; ``stop`` may carry a wall-clock deadline."""
    run_dir = Path(shot.cfg["output"]["dir"])
    rundir.prepare_run_dir(run_dir, overwrite)
    try:
        rundir.write_run_files(run_dir, shot)
    except OSError as err:
        if write_failure(err) is None:
            raise
        raise RunFailed(f"{run_dir}: cannot write the run's files ({write_failure(err)})") from None
    for w in shot_warnings(shot.cfg):
        log.warning("%s: %s", shot.path, w)
    return _run_from_the_start(shot, run_dir, progress, stop)


def _run_from_the_start(shot, run_dir: Path, progress: Progress | None, stop: StopRequested | None) -> RunResult:
    """The shot from its first frame (the initial state is frame_start) into ``run_dir``."""
    sim = Simulation(shot, run_dir, initial_state(shot.cfg), progress=progress, stop=stop)
    if shot.cfg["targets"]:
        from ..control.report import target_lines

        for w in target_lines(shot.cfg, sim.built_targets())[1]:
            log.warning("%s: %s", shot.path, w)
    stats = rundir.StatsLog(run_dir / "stats.jsonl")
    return sim.run(shot.cfg["shot"]["frame_end"], stats, write_first=True)  # the initial state is frame_start


def load_run_shot(run_dir: Path, frame_end: int | None = None):
    """The shot of a run: its copied TOML, with the original overrides, paths resolved as originally."""
    info = rundir.read_run_json(run_dir)
    text_path = run_dir / "shot.toml"
    try:
        text = text_path.read_text(encoding="utf-8")
    except OSError as err:
        raise UserError(f"{text_path}: cannot read the run's shot ({err})") from None
    overrides = list(info.get("overrides", []))
    if frame_end is not None:
        overrides.append(f"shot.frame_end={frame_end}")
    source = Path(info.get("shot_source", text_path))
    # paths in the shot resolve against the original shot's folder; output.dir is this run folder
    overrides.append(f"output.dir={toml_string(str(run_dir.resolve()))}")
    base = source.parent if source.parent.is_dir() else run_dir
    shot = parse_shot_text(text, text_path, overrides, base_dir=base)
    shot.overrides = [o for o in shot.overrides if not o.startswith("output.dir=")]
    return shot


def resume_run(run_dir: Path, *, frame_end: int | None, force: bool,
               progress: Progress | None = None, stop: StopRequested | None = None) -> RunResult:
    """Continue a run from its newest good checkpoint; a run with none (killed before its first one)
    starts again from the shot's first frame, rewriting its frames as a straight run writes them."""
    run_dir = Path(run_dir)
    shot = load_run_shot(run_dir, frame_end)
    try:
        state, attrs, path = checkpoint.newest_good_checkpoint(run_dir / "checkpoints", log.warning)
    except checkpoint.CheckpointError as err:
        rundir.check_writable(run_dir)
        rundir.remove_tmp_files(run_dir)
        log.warning("%s; running %s again from frame %d", err, run_dir, shot.cfg["shot"]["frame_start"])
        return _run_from_the_start(shot, run_dir, progress, stop)
    if attrs.get("shot_hash") != shot.hash and not force:
        raise UserError(f"{path}: checkpoint was written by a different shot than {run_dir / 'shot.toml'} "
                        f"(hash {str(attrs.get('shot_hash'))[:12]} vs {shot.hash[:12]}); pass --force to resume anyway")
    end = shot.cfg["shot"]["frame_end"]
    if state.clock.frame >= end and state.clock.frame_substeps == 0:
        log.info("%s: already at frame %d (frame_end %d); nothing to do", run_dir, state.clock.frame, end)
        return RunResult("done", state.clock.frame, path)
    rundir.check_writable(run_dir)
    rundir.remove_tmp_files(run_dir)
    log.info("resuming %s from %s (frame %d, substep %d)", run_dir, path.name, state.clock.frame,
             state.clock.substep)
    good = _frame_before(run_dir, state) if state.clock.frame_substeps else None
    sim = Simulation(shot, run_dir, state, progress=progress, good=good, stop=stop)
    sim.last_checkpoint = path
    stats = rundir.StatsLog(run_dir / "stats.jsonl", keep_up_to_frame=state.clock.frame)
    first = not cache_path(run_dir, shot.name, state.clock.frame).exists() and state.clock.frame_substeps == 0
    return sim.run(end, stats, write_first=first)


def _frame_before(run_dir: Path, state):
    """The checkpoint of the whole frame a mid-frame checkpoint continues (the run stopped on a signal
    keeps it beside), so that a retry of that frame starts where the uninterrupted run's did."""
    for p in reversed(checkpoint.list_checkpoints(run_dir / "checkpoints")):
        try:
            s, _ = checkpoint.read_checkpoint(p)
        except checkpoint.CheckpointError:
            continue
        if s.clock.frame == state.clock.frame and s.clock.frame_substeps == 0:
            return s
    log.info("%s: no checkpoint of frame %d beside the mid-frame one; a retry of frame %d would start mid-frame",
             run_dir, state.clock.frame, state.clock.frame + 1)
    return None
