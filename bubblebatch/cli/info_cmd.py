"""`bubblebatch info PATH`: summarise a run directory, a checkpoint, a frame cache or a VDB file."""

from __future__ import annotations

from pathlib import Path

import click


def _status_line(status: dict, frames: list[int]) -> str:
    """The run's state in words, from what status.json holds (a partial or missing one included)."""
    import os
    import socket

    state = status.get("state")
    if not state:
        seen = f"; frames {frames[0]}-{frames[-1]} are cached" if frames else ""
        return f"  status: not recorded yet (the run was starting, or was killed before its first frame){seen}"
    where = []
    if status.get("frame") is not None:
        span = (f" of {status['frame_start']}-{status['frame_end']}"
                if status.get("frame_start") is not None and status.get("frame_end") is not None else "")
        where.append(f"frame {status['frame']}{span}")
    if status.get("particles") is not None:
        where.append(f"{status['particles']} particles")
    if status.get("updated"):
        where.append(f"updated {status['updated']}")
    line = f"  status: {state}" + (", " + ", ".join(where) if where else "")
    if state == "running" and status.get("host") == socket.gethostname() and status.get("pid"):
        try:
            os.kill(int(status["pid"]), 0)
        except ProcessLookupError:
            line += f" (but its process {status['pid']} is gone: killed; `resume` continues it)"
        except (PermissionError, ValueError):
            pass
    if status.get("reason"):
        line += f"\n  reason: {status['reason']}"
    return line


def _run_lines(run: Path) -> list[str]:
    from ..io import checkpoint, rundir
    from ..io.cache import cached_frames

    info = rundir.read_run_json(run)
    status = rundir.read_status(run)
    frames = cached_frames(run, info.get("shot_name", ""))
    lines = [f"run {run}: shot '{info.get('shot_name')}' from {info.get('shot_source')}",
             _status_line(status, frames),
             f"  cached frames: {f'{frames[0]}-{frames[-1]} ({len(frames)})' if frames else 'none'}"]
    cks = checkpoint.list_checkpoints(run / "checkpoints")
    lines.append(f"  checkpoints: {', '.join(p.name for p in cks)}" if cks else
                 "  checkpoints: none yet (`resume` runs the shot again from its first frame)")
    recs = rundir.read_stats(run / "stats.jsonl")
    if recs:
        wall = sum(r.get("wall_frame", 0.0) for r in recs)
        retried = [r["frame"] for r in recs if r.get("retries")]
        lines.append(f"  stats: {len(recs)} frame(s), {sum(r.get('substeps', 0) for r in recs)} substeps, "
                     f"{wall:.1f} s wall, last frame {recs[-1].get('particles')} particles, "
                     f"max speed {max(r.get('max_speed', 0.0) for r in recs):.3f} m/s"
                     + (f", frame(s) {', '.join(map(str, retried))} redone after diverging" if retried else ""))
        if any("targets" in r or "curves" in r for r in recs):
            from ..control.metrics import summary_lines

            lines += [f"  {ln}" for ln in summary_lines(recs)]
    for sub in ("vdb", "particles"):
        d = run / sub
        if d.is_dir():
            lines.append(f"  {sub}/: {sum(1 for _ in d.iterdir())} file(s)")
    return lines


def _h5_lines(path: Path) -> list[str]:
    import h5py

    from ..io import cache, checkpoint

    with h5py.File(path, "r") as f:
        fmt = f.attrs.get("format")
    if fmt == checkpoint.FORMAT:
        state, attrs = checkpoint.read_checkpoint(path)
        c = state.clock
        return [f"checkpoint {path}: verified (sha256 {attrs['state_sha256'][:12]})",
                f"  bubblebatch {attrs['bubblebatch_version']}, schema {attrs['schema_version']}, "
                f"shot hash {attrs['shot_hash'][:12]}",
                f"  frame {c.frame}, time {c.time:.6g} s, substep {c.substep}, dt {c.dt:.3g} s",
                f"  particles {len(state.particles)}, next id {state.next_pid}, bubbles emitted "
                f"{state.counters.emitted_bubbles}, burst {state.counters.burst_bubbles}"]
    if fmt == cache.FORMAT:
        d = cache.read_frame(path)
        return [f"frame cache {path}: frame {d.frame}, time {d.time:.6g} s, {len(d.particles)} particles, "
                f"{len(set(d.particles.bubble.tolist()))} bubbles, grids {sorted(d.grids) or 'none'}"]
    from ..errors import UserError

    raise UserError(f"{path}: HDF5 file is not a bubblebatch checkpoint or frame cache")


@click.command("info")
@click.argument("path", type=click.Path(exists=False))
def command(path):
    """Summarise PATH: a run directory, a checkpoint (.h5), a frame cache (.h5) or a VDB file."""
    from ..errors import UserError

    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file or folder")
    if p.is_dir():
        lines = _run_lines(p)
    elif p.suffix == ".vdb":
        from ..export.vdb import describe_vdb

        try:
            lines = describe_vdb(p)
        except Exception as err:  # pyopenvdb raises plain RuntimeError/ValueError on bad files
            raise UserError(f"{p}: not a readable VDB file ({err})") from None
    elif p.suffix == ".h5":
        try:
            lines = _h5_lines(p)
        except OSError as err:
            raise UserError(f"{p}: not a readable HDF5 file ({err})") from None
    else:
        raise UserError(f"{p}: unknown kind of file (expected a run folder, .h5 or .vdb)")
    for line in lines:
        click.echo(line)
