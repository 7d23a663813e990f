"""Options and value parsers shared by several commands."""

from __future__ import annotations

import click

set_option = click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                          help="Override a shot key (validated like the file); repeatable.")
threads_option = click.option("--threads", type=click.IntRange(1, 1024), default=None,
                              help="Worker threads for the compiled kernels (default: all cores).")
time_limit_option = click.option(
    "--time-limit", "time_limit", type=click.FloatRange(min=0, min_open=True), default=None, metavar="SECONDS",
    help="Stop after this much wall time, at a substep, with a checkpoint (exit 3); `resume` continues it "
         "to the same bits. For a farm's job limit.")

workers_option = click.option("--workers", type=click.IntRange(1, 4096), default=None,
                              help="Local Dask worker processes of one thread each (default: all cores).")
scheduler_option = click.option("--scheduler", default=None, metavar="ADDRESS",
                                help="Run on an existing Dask cluster (tcp://host:8786) instead of local workers.")


def fanout_workers(workers: int | None, scheduler: str | None) -> int:
    """Local worker count: --workers, else the machine's cores; with --scheduler, the cluster decides."""
    import os

    if scheduler is not None and workers is not None:
        raise click.BadParameter("give --workers or --scheduler, not both", param_hint="--workers")
    return workers if workers is not None else (os.cpu_count() or 1)


def parse_frames(value: str | None, param_hint: str = "--frames") -> tuple[int | None, int | None]:
    """'A:B', 'A:' or ':B' -> (A or None, B or None)."""
    if value is None:
        return None, None
    parts = value.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise click.BadParameter(f"expected START:END, START: or :END (got {value!r})", param_hint=param_hint)
    if lo is not None and hi is not None and hi < lo:
        raise click.BadParameter(f"END must be ≥ START (got {value!r})", param_hint=param_hint)
    return lo, hi


def apply_threads(n: int | None) -> None:
    if n is not None:
        from ..jit import set_threads

        set_threads(n)
