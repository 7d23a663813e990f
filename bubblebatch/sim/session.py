"""Starting and resuming runs: the glue between a shot, a run directory and the simulation loop."""

from __future__ import annotations

import logging
from pathlib import Path

from ..io import checkpoint, rundir
from ..io.cache import cache_path
from ..errors import UserError
from ..shot.load import parse_shot_text, toml_string
from .progress import Progress
from .run import RunResult, Simulation, initial_state

log = logging.getLogger("bubblebatch")


def start_run(shot, *, overwrite: bool, progress: Progress | None = None) -> RunResult:
    run_dir = Path(shot.cfg["output"]["dir"])
    rundir.prepare_run_dir(run_dir, overwrite)
    rundir.write_run_files(run_dir, shot)
    sim = Simulation(shot, run_dir, initial_state(shot.cfg), progress=progress)
    if shot.cfg["targets"]:
        from ..control.report import target_lines

        for w in target_lines(shot.cfg, sim.built_targets())[1]:
            log.warning("%s: %s", shot.path, w)
    stats = rundir.StatsLog(run_dir / "stats.jsonl")
    sim.writer.write(sim.state)  # the initial state is frame_start
    return sim.run(shot.cfg["shot"]["frame_end"], stats)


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
               progress: Progress | None = None) -> RunResult:
    run_dir = Path(run_dir)
    shot = load_run_shot(run_dir, frame_end)
    state, attrs, path = checkpoint.newest_good_checkpoint(run_dir / "checkpoints", log.warning)
    if attrs.get("shot_hash") != shot.hash and not force:
        raise UserError(f"{path}: checkpoint was written by a different shot than {run_dir / 'shot.toml'} "
                        f"(hash {str(attrs.get('shot_hash'))[:12]} vs {shot.hash[:12]}); pass --force to resume anyway")
    end = shot.cfg["shot"]["frame_end"]
    if state.clock.frame >= end and state.clock.frame_substeps == 0:
        log.info("%s: already at frame %d (frame_end %d); nothing to do", run_dir, state.clock.frame, end)
        return RunResult("done", state.clock.frame, path)
    rundir.check_writable(run_dir)
    checkpoint.remove_tmp_files(run_dir / "checkpoints")
    log.info("resuming %s from %s (frame %d, substep %d)", run_dir, path.name, state.clock.frame,
             state.clock.substep)
    sim = Simulation(shot, run_dir, state, progress=progress)
    sim.last_checkpoint = path
    stats = rundir.StatsLog(run_dir / "stats.jsonl", keep_up_to_frame=state.clock.frame)
    if not cache_path(run_dir, shot.name, state.clock.frame).exists() and state.clock.frame_substeps == 0:
        sim.writer.write(state)
    return sim.run(end, stats)
