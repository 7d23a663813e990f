"""The run directory: a copy of the shot, run.json, status.json, stats.jsonl, checkpoints/, cache/,
the exports (vdb/, particles/) and the default preview.png. Only these names are ever written or, with
--overwrite, removed."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from ..errors import UserError
from .atomic import write_text_atomic

OWN_FILES = ("run.json", "shot.toml", "status.json", "stats.jsonl", "preview.png")
OWN_DIRS = ("checkpoints", "cache", "vdb", "particles")


def holds_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` is a run folder (it has the run.json a run writes first)."""
    return (Path(run_dir) / "run.json").exists()


def prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    """Create the run folder, refusing (exit 2, nothing touched) to replace a run without --overwrite."""
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"output.dir: {run_dir} exists and is not a folder")
    ours = [n for n in OWN_FILES + OWN_DIRS if (run_dir / n).exists()]
    if ours and not overwrite:
        raise UserError(f"output.dir: {run_dir} already holds a run ({', '.join(ours[:3])}...); "
                        f"pass --overwrite to replace it, or --out DIR for another folder")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UserError(f"output.dir: cannot write to {run_dir} ({err.strerror or err})") from None
    for n in ours:
        p = run_dir / n
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def check_writable(run_dir: Path) -> None:
    try:
        probe = run_dir / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UserError(f"{run_dir}: cannot write to the run folder ({err.strerror or err})") from None


def write_run_files(run_dir: Path, shot) -> None:
    write_text_atomic(run_dir / "shot.toml", shot.text)
    write_text_atomic(run_dir / "run.json", json.dumps({
        "shot_source": str(Path(shot.path).resolve()), "overrides": shot.overrides, "shot_hash": shot.hash,
        "shot_name": shot.name, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, indent=2) + "\n")


def read_run_json(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "run.json").read_text())
    except FileNotFoundError:
        raise UserError(f"{run_dir}: not a bubblebatch run folder (no run.json)") from None
    except (OSError, json.JSONDecodeError) as err:
        raise UserError(f"{run_dir}/run.json: unreadable ({err})") from None


def write_status(run_dir: Path, **fields) -> None:
    fields["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    write_text_atomic(run_dir / "status.json", json.dumps(fields, indent=2) + "\n")


def read_status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


class StatsLog:
    """stats.jsonl: one JSON line per finished frame. On resume, lines past the checkpoint are dropped."""

    def __init__(self, path: Path, keep_up_to_frame: int | None = None):
        self.path = path
        if keep_up_to_frame is not None and path.exists():
            kept = [ln for ln in path.read_text().splitlines()
                    if ln.strip() and json.loads(ln).get("frame", 0) <= keep_up_to_frame]
            write_text_atomic(path, "".join(ln + "\n" for ln in kept))
        elif keep_up_to_frame is None:
            path.write_text("")

    def append(self, record: dict) -> None:
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")
