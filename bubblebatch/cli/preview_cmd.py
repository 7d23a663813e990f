"""`bubblebatch preview RUN_DIR`: a contact sheet PNG of a run's (or a wedge's) cached frames."""

from __future__ import annotations

import re
from pathlib import Path

import click


def _size(value: str | None):
    if value is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", value)
    if not m or not (16 <= int(m.group(1)) <= 20000 and 16 <= int(m.group(2)) <= 20000):
        raise click.BadParameter(f"expected WIDTHxHEIGHT in pixels, 16 to 20000 each (got {value!r})",
                                 param_hint="--size")
    return int(m.group(1)), int(m.group(2))


@click.command("preview")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--frames", default=None, metavar="A:B:STEP",
              help="Frames to draw (default: up to 12 cached frames spread over the run).")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), default=None,
              help="PNG to write (default: RUN_DIR/preview.png).")
@click.option("--view", "views", default="front", show_default=True, metavar="front,side,top",
              help="Orthographic views, comma-separated.")
@click.option("--color", "colour_by", type=click.Choice(["bubble", "speed"]), default="bubble", show_default=True,
              help="Colour particles by bubble id or by speed.")
@click.option("--size", default=None, metavar="WxH", help="Image size in pixels (default: from the panels).")
@click.option("--overwrite", is_flag=True, help="Replace an existing PNG.")
def command(run_dir, frames, out_file, views, colour_by, size, overwrite):
    """Draw RUN_DIR's frame caches (or a wedge folder's variants, one row each) into a PNG; no simulation."""
    import time

    from ..preview.scene import choose_frames, parse_views
    from ..preview.sheet import render_sheet, save_png
    from ..preview.source import all_frames, rows_of
    from ..errors import UserError

    t0 = time.perf_counter()
    wh = _size(size)
    names = parse_views(views)
    rows = rows_of(Path(run_dir))
    have = all_frames(rows)
    if not have:
        raise UserError(f"{run_dir}: no cached frames to draw")
    chosen = choose_frames(have, frames)
    out = Path(out_file) if out_file else Path(run_dir) / "preview.png"
    if out.suffix.lower() != ".png":
        raise UserError(f"--out: the preview is a PNG; name it .png (got {out})")
    if out.exists() and not overwrite:
        raise UserError(f"--out: {out} exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise UserError(f"--out: folder {out.parent} does not exist")
    sheet = render_sheet(rows, chosen, names, size=wh, colour_by=colour_by)
    if out_file is None:
        from ..io import manifest

        manifest.record(Path(run_dir), [out])  # the run folder's own preview.png
    save_png(sheet, out)
    click.echo(f"preview: {out} ({sheet.width}x{sheet.height}, {len(rows)} row(s) x {len(chosen)} frame(s), "
               f"{time.perf_counter() - t0:.2f} s)")
