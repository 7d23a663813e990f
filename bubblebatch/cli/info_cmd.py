"""`bubblebatch info PATH`: summarise a run directory, a checkpoint, a frame cache or a VDB file."""

from __future__ import annotations

import json
from pathlib import Path

import click


def _run_lines(run: Path) -> list[str]:
    from ..io import checkpoint, rundir
    from ..io.cache import cached_frames

    info = rundir.read_run_json(run)
    status = rundir.read_status(run)
    frames = cached_frames(run, info.get("shot_name", ""))
    lines = [f"run {run}: shot '{info.get('shot_name')}' from {info.get('shot_source')}",
             f"  status: {status.get('state', 'unknown')}, frame {status.get('frame')} of "
             f"{status.get('frame_start')}-{status.get('frame_end')}, {status.get('particles')} particles, "
             f"updated {status.get('updated')}",
             f"  cached frames: {f'{frames[0]}-{frames[-1]} ({len(frames)})' if frames else 'none'}"]
    cks = checkpoint.list_checkpoints(run / "checkpoints")
    lines.append(f"  checkpoints: {', '.join(p.name for p in cks) if cks else 'none'}")
    stats = run / "stats.jsonl"
    if stats.exists():
        recs = [json.loads(ln) for ln in stats.read_text().splitlines() if ln.strip()]
        if recs:
            wall = sum(r.get("wall_frame", 0.0) for r in recs)
            lines.append(f"  stats: {len(recs)} frame(s), {sum(r['substeps'] for r in recs)} substeps, "
                         f"{wall:.1f} s wall, last frame {recs[-1]['particles']} particles, "
                         f"max speed {max(r['max_speed'] for r in recs):.3f} m/s")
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
