"""`bubblebatch simulate SHOT`: run a shot into its run directory."""

from __future__ import annotations

import logging

import click

from ..errors import EXIT_STOPPED
from .options import apply_threads, parse_frames, set_option, threads_option, time_limit_option

log = logging.getLogger("bubblebatch")


@click.command("simulate")
@click.argument("shot_file", metavar="SHOT", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Run directory (default: the shot's output.dir).")
@click.option("--frames", default=None, metavar="START:END", help="Frame range, overriding the shot's.")
@click.option("--overwrite", is_flag=True, help="Replace a run already in the output folder.")
@threads_option
@time_limit_option
@set_option
@click.pass_context
def command(ctx, shot_file, out_dir, frames, overwrite, threads, time_limit, overrides):
    """Run SHOT (a TOML shot file) and write caches, exports and checkpoints."""
    from ..sim.run import StopRequested

    stop = StopRequested.after(time_limit)  # the limit counts from here: loading and compiling included
    from ..shot.load import load_shot, toml_string
    from ..sim.progress import Progress
    from ..sim.session import start_run

    lo, hi = parse_frames(frames)
    extra = list(overrides)
    if lo is not None:
        extra.append(f"shot.frame_start={lo}")
    if hi is not None:
        extra.append(f"shot.frame_end={hi}")
    if out_dir is not None:
        extra.append(f"output.dir={toml_string(out_dir)}")
    shot = load_shot(shot_file, extra)
    apply_threads(threads)
    result = start_run(shot, overwrite=overwrite, progress=Progress(enabled=ctx.obj["quiet"] == 0),
                       stop=stop)
    run_dir = shot.cfg["output"]["dir"]
    if result.state == "stopped":
        click.echo(f"stopped at frame {result.frame}; continue with: bubblebatch resume {run_dir}", err=True)
        ctx.exit(EXIT_STOPPED)
    click.echo(f"done: frames {shot.cfg['shot']['frame_start']}-{result.frame} in {run_dir}")
    from pathlib import Path

    for sub, what in (("vdb", "VDB level sets"), ("particles", "particle caches"), ("cache", "frame caches"),
                      ("checkpoints", "checkpoints")):
        if (Path(run_dir) / sub).is_dir():
            click.echo(f"  {what:<16} {Path(run_dir) / sub}")
    click.echo(f"  {'per-frame stats':<16} {Path(run_dir) / 'stats.jsonl'}")
    if shot.cfg["targets"] or shot.cfg["curves"]:
        import json

        from ..control.metrics import summary_lines

        stats = Path(run_dir) / "stats.jsonl"
        for line in summary_lines([json.loads(x) for x in stats.read_text().splitlines() if x.strip()]):
            click.echo(f"  {line}")
