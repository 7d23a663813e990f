"""`bubblebatch`: the top-level group handles only what every command shares (verbosity, errors)."""

from __future__ import annotations

import logging
import sys
import traceback

import click

from .. import __version__
from ..errors import EXIT_ERROR, ReportedError


class _Group(click.Group):
    """Turns errors into one line and an exit code (``bubblebatch.errors``): a reported error (bad
    input, the substep guard, a failed run) its own code, unexpected 1 (traceback only with -v)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ReportedError as err:
            for line in str(err).splitlines():
                click.echo(f"error: {line}", err=True)
            ctx.exit(err.exit_code)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except Exception as err:  # noqa: BLE001 - the last line of defence
            if ctx.obj and ctx.obj.get("verbose", 0) > 0:
                traceback.print_exc()
            click.echo(f"error: unexpected {err.__class__.__name__}: {err}"
                       + ("" if ctx.obj and ctx.obj.get("verbose", 0) > 0 else " (run with -v for the traceback)"),
                       err=True)
            ctx.exit(EXIT_ERROR)


def _setup_logging(verbose: int, quiet: int) -> None:
    level = logging.INFO - 10 * verbose + 10 * quiet
    logger = logging.getLogger("bubblebatch")
    logger.handlers.clear()
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
    logger.addHandler(h)
    logger.setLevel(max(level, logging.DEBUG))
    logger.propagate = False


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="bubblebatch")
@click.option("-v", "--verbose", count=True, help="More output (-v: debug log and tracebacks).")
@click.option("-q", "--quiet", count=True, help="Less output (no progress bar, warnings only).")
@click.pass_context
def cli(ctx, verbose: int, quiet: int):
    """Simulate directable air bubbles in water and export them for rendering."""
    ctx.obj = {"verbose": verbose, "quiet": quiet}
    _setup_logging(verbose, quiet)


def _register():
    from . import export_cmd, info_cmd, preview_cmd, resume_cmd, simulate_cmd, validate_cmd, wedge_cmd

    for mod in (simulate_cmd, resume_cmd, wedge_cmd, export_cmd, preview_cmd, validate_cmd, info_cmd):
        cli.add_command(mod.command)


_register()


def main(argv=None):
    cli.main(args=argv, prog_name="bubblebatch")


if __name__ == "__main__":
    main()
