"""`bubblebatch export RUN_DIR`: rebuild VDB and particle exports from a run's frame caches."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import click

from .options import parse_frames, threads_option


def _export_one(args):
    cache_file, run_dir, formats, grids, voxel_size, up, method = args
    from ..io.cache import read_frame
    from ..export.frame import export_frame

    return [str(p) for p in export_frame(read_frame(Path(cache_file)), Path(run_dir), formats, grids=grids,
                                         voxel_size=voxel_size, out_up=up, surface_method=method)]


@click.command("export")
@click.argument("run_dir", type=click.Path(file_okay=False, exists=False))
@click.option("--frames", default=None, metavar="A:B", help="Frames to export (default: every cached frame).")
@click.option("--format", "formats", default=None, metavar="vdb,usd,ply",
              help="Comma-separated formats (default: the shot's output settings).")
@click.option("--voxel-size", type=click.FloatRange(min=1e-6, min_open=False), default=None,
              help="Voxel size of the bubbles level set, in metres.")
@click.option("--up", type=click.Choice(["y", "z"]), default=None, help="Up axis of the exported files.")
@threads_option
def command(run_dir, frames, formats, voxel_size, up, threads):
    """Write exports for RUN_DIR's cached frames, frames in parallel."""
    from ..errors import UserError
    from ..io.cache import cache_path, cached_frames
    from ..export.frame import FORMATS, formats_for
    from ..sim.session import load_run_shot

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
    grids = out["grids"] or ["bubbles"]
    jobs = [(str(cache_path(run, shot.name, f)), str(run), chosen, grids, voxel_size or out["voxel_size"],
             up or out["up_axis"], out["surface_method"]) for f in todo]
    workers = min(len(jobs), threads or os.cpu_count() or 1)
    if workers <= 1:
        results = [_export_one(j) for j in jobs]
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_export_one, jobs))
    n = sum(len(r) for r in results)
    click.echo(f"exported {len(todo)} frame(s) ({n} files: {', '.join(chosen)}) into {run}")
