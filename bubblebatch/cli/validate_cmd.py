"""`bubblebatch validate SHOT`: check a shot and print its stage plan."""

from __future__ import annotations

import click

from .options import set_option


@click.command("validate")
@click.argument("shot_file", metavar="SHOT", type=click.Path(dir_okay=False))
@set_option
def command(shot_file, overrides):
    """Check SHOT (every problem at once) and show which stages it will run."""
    from ..shot.load import load_shot
    from ..sim.plan import stage_plan

    shot = load_shot(shot_file, list(overrides))
    s = shot.cfg["shot"]
    click.echo(f"{shot_file}: ok — shot '{s['name']}', frames {s['frame_start']}-{s['frame_end']} at {s['fps']:g} fps, "
               f"{len(shot.cfg['emitters'])} emitter(s), output {shot.cfg['output']['dir']}")
    click.echo("stage plan:")
    for e in stage_plan(shot.cfg):
        if e.kind == "stage":
            click.echo(f"  {'run ' if e.runs else 'skip'}  {e.stage:<10} {e.why}")
        else:  # the bubble stage's force terms
            click.echo(f"    {'term' if e.runs else 'skip'}  {e.stage:<10} {e.why}")
    from ..shot.estimate import shot_warnings

    for w in shot_warnings(shot.cfg):
        click.echo(f"warning: {shot_file}: {w}", err=True)
    if shot.cfg["targets"]:
        from ..control.report import target_lines

        lines, warnings = target_lines(shot.cfg)
        for line in lines:
            click.echo(line)
        for w in warnings:
            click.echo(f"warning: {shot_file}: {w}", err=True)
