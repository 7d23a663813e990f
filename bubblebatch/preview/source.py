"""The rows of a preview: one run folder, or every variant of a wedge folder (its wedge.json order)."""

from __future__ import annotations

from pathlib import Path

from ..io import rundir
from ..io.cache import cache_path, cached_frames
from ..errors import UserError
from .scene import scene_of
from .sheet import Row


def _run_row(run_dir: Path, label: str | None) -> Row:
    from ..sim.session import load_run_shot

    shot = load_run_shot(run_dir)
    frames = cached_frames(run_dir, shot.name)
    return Row(label, scene_of(shot.cfg), {f: cache_path(run_dir, shot.name, f) for f in frames})


def rows_of(path: Path) -> list[Row]:
    """A run folder gives one unlabelled row; a wedge folder one row per started variant, labelled
    with its name and overrides."""
    from ..wedge.manifest import read_manifest

    path = Path(path)
    if not path.is_dir():
        raise UserError(f"{path}: no such folder")
    if rundir.holds_run(path):
        return [_run_row(path, None)]
    doc = read_manifest(path)
    if not doc.get("variants"):
        raise UserError(f"{path}: neither a run folder (run.json) nor a wedge folder (wedge.json)")
    rows = []
    for e in doc["variants"]:
        d = path / e["dir"]
        label = f"{e['name']}  {' '.join(e.get('overrides', []))}"
        if rundir.holds_run(d):
            rows.append(_run_row(d, label))
    if not rows:
        raise UserError(f"{path}: no variant of the wedge has started yet")
    return rows


def all_frames(rows: list[Row]) -> list[int]:
    return sorted(set().union(*(r.caches for r in rows)))
