"""`bubblebatch wedge SHOT --vary K=V1,V2 ...`: a parameter sweep, one run folder per variant, on Dask."""

from __future__ import annotations

import click

from ..errors import EXIT_FAILED

from .options import fanout_workers, scheduler_option, set_option, workers_option


@click.command("wedge")
@click.argument("shot_file", metavar="SHOT", type=click.Path(dir_okay=False))
@click.option("--vary", "varies", multiple=True, metavar="SECTION.KEY=V1,V2,...",
              help="A key and its values; repeatable. Variants are every combination (or, with --zip, the "
                   "lists element by element).")
@click.option("--zip", "zipped", is_flag=True, help="Pair the --vary lists element by element.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Wedge folder (default: the shot's output.dir with _wedge appended); variants in <shot>_w###/.")
@click.option("--overwrite", is_flag=True, help="Replace variant folders that hold runs of other settings.")
@click.option("--threads", type=click.IntRange(1, 1024), default=1, show_default=True,
              help="Numba threads of each variant's task.")
@workers_option
@scheduler_option
@set_option
@click.pass_context
def command(ctx, shot_file, varies, zipped, out_dir, overwrite, threads, workers, scheduler, overrides):
    """Run SHOT once per variant of the --vary settings, fanned out over Dask workers.

    Every variant is validated before anything runs. Running the same wedge again skips finished
    variants and resumes unfinished ones from their checkpoints.
    """
    from ..io import rundir
    from ..wedge.driver import run_wedge
    from ..wedge.plan import check_folders, plan_wedge

    n_workers = fanout_workers(workers, scheduler)
    plan = plan_wedge(shot_file, list(varies), zipped=zipped, sets=list(overrides), out_dir=out_dir)
    check_folders(plan, overwrite)
    if overwrite:
        for v in plan.variants:
            if rundir.holds_run(v.dir) and rundir.read_run_json(v.dir).get("shot_hash") != v.shot.hash:
                rundir.prepare_run_dir(v.dir, overwrite=True)
    click.echo(f"wedge of {len(plan.variants)} variant(s) into {plan.out_dir}", err=True)
    entries = run_wedge(plan, workers=n_workers, scheduler=scheduler, threads=threads)
    failed = [e for e in entries if e["state"] != "done"]
    for e in entries:
        fin = e["final"]
        click.echo(f"{e['name']}  {e['state']:<7} {' '.join(e['overrides'])}  particles {fin.get('particles', '-')}  "
                   f"bubbles {fin.get('bubbles', '-')}  burst {fin.get('burst_particles_total', '-')}  "
                   f"wall {e['wall_s'] if e['wall_s'] is not None else '-'} s")
    click.echo(f"wedge.json: {plan.out_dir / 'wedge.json'}")
    if failed:
        click.echo(f"error: {len(failed)} variant(s) not finished: {', '.join(e['name'] for e in failed)}", err=True)
        ctx.exit(EXIT_FAILED)
