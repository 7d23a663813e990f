"""`bubblebatch resume RUN_DIR`: continue a run from its newest good checkpoint."""

from __future__ import annotations

import click

from ..errors import EXIT_STOPPED
from .options import apply_threads, parse_frames, threads_option, time_limit_option


@click.command("resume")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--frames", default=None, metavar=":END", help="Run to END instead of the shot's frame_end.")
@click.option("--force", is_flag=True, help="Resume even if the checkpoint came from a different shot.")
@threads_option
@time_limit_option
@click.pass_context
def command(ctx, run_dir, frames, force, threads, time_limit):
    """Continue RUN_DIR from its newest good checkpoint (bit-identical to an uninterrupted run)."""
    from ..sim.run import StopRequested

    stop = StopRequested.after(time_limit)  # the limit counts from here: loading and compiling included
    from pathlib import Path

    from ..sim.progress import Progress
    from ..sim.session import resume_run

    lo, hi = parse_frames(frames)
    if lo is not None:
        raise click.BadParameter("resume continues from its checkpoint; give only :END", param_hint="--frames")
    apply_threads(threads)
    result = resume_run(Path(run_dir), frame_end=hi, force=force, progress=Progress(enabled=ctx.obj["quiet"] == 0),
                        stop=stop)
    if result.state == "stopped":
        click.echo(f"stopped at frame {result.frame}; continue with: bubblebatch resume {run_dir}", err=True)
        ctx.exit(EXIT_STOPPED)
    click.echo(f"done: frame {result.frame} in {run_dir}")
