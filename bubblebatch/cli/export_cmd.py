"""`bubblebatch export RUN_DIR`: rebuild VDB and particle exports from a run's frame caches."""

from __future__ import annotations

from pathlib import Path

import click

from .options import fanout_workers, parse_frames, scheduler_option, threads_option, workers_option


@click.command("export")
@click.argument("run_dir", type=click.Path(file_okay=False, exists=False))
@click.option("--frames", default=None, metavar="A:B", help="Frames to export (default: every cached frame).")
@click.option("--format", "formats", default=None, metavar="vdb,usd,ply",
              help="Comma-separated formats (default: the shot's output settings).")
@click.option("--voxel-size", type=click.FloatRange(min=1e-6, min_open=False), default=None,
              help="Voxel size of the bubbles level set, in metres.")
@click.option("--up", type=click.Choice(["y", "z"]), default=None, help="Up axis of the exported files.")
@workers_option
@scheduler_option
@threads_option
def command(run_dir, frames, formats, voxel_size, up, workers, scheduler, threads):
    """Write exports for RUN_DIR's cached frames, one Dask task per frame (in this process with --workers 1).

    --threads sets each frame's Numba threads (default: all cores with one worker, else one).
    """
    from ..fanout import map_tasks
    from ..io.cache import cache_path, cached_frames
    from ..errors import UserError
    from ..export.frame import FORMATS, ExportJob, export_cached_frame, formats_for
    from ..sim.session import load_run_shot

    n_workers = fanout_workers(workers, scheduler)
    run = Path(run_dir)
    shot = load_run_shot(run)
    out = shot.cfg["output"]
    if formats is None:
        chosen = formats_for(out)
    else:
        chosen = [f.strip() for f in formats.split(",") if f.strip()]
        bad = [f for f in chosen if f not in FORMATS]
        if bad:
            raise UserError(f"--format: unknown format(s) {', '.join(bad)}; choose from {', '.join(FORMATS)}")
    lo, hi = parse_frames(frames)
    have = cached_frames(run, shot.name)
    todo = [f for f in have if (lo is None or f >= lo) and (hi is None or f <= hi)]
    if not todo:
        raise UserError(f"{run}: no cached frames in {frames or 'the run'} (cached: "
                        f"{f'{have[0]}-{have[-1]}' if have else 'none'})")
    local_serial = scheduler is None and min(n_workers, len(todo)) <= 1
    task_threads = threads if threads is not None else (None if local_serial else 1)
    jobs = [ExportJob(str(cache_path(run, shot.name, f).resolve()), str(run.resolve()), tuple(chosen),
                      tuple(out["grids"] or ["bubbles"]), voxel_size or out["voxel_size"], up or out["up_axis"],
                      out["surface_method"], task_threads) for f in todo]
    from ..export.frame import export_paths
    from ..io import manifest

    manifest.record(run, [export_paths(run, shot.name, f)[k] for f in todo for k in chosen])
    results = map_tasks(export_cached_frame, jobs, workers=min(n_workers, len(jobs)), scheduler=scheduler)
    n = sum(len(r) for r in results)
    click.echo(f"exported {len(todo)} frame(s) ({n} files: {', '.join(chosen)}) into {run}")
