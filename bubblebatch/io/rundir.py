"""The run directory: a copy of the shot, run.json, status.json, stats.jsonl, manifest.txt,
checkpoints/, cache/, the exports (vdb/, particles/) and the default preview.png. With --overwrite only
the files the manifest lists as a run's own are removed (bubblebatch.io.manifest)."""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from pathlib import Path

from ..errors import UserError
from . import manifest
from .atomic import write_text_atomic

log = logging.getLogger("bubblebatch")


def holds_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` is a run folder (it has the run.json a run writes first)."""
    return (Path(run_dir) / "run.json").exists()


def _run_shot_name(run_dir: Path) -> str | None:
    try:
        return json.loads((run_dir / "run.json").read_text()).get("shot_name")
    except (OSError, ValueError):
        return None


def prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    """Create the run folder, refusing (exit 2, nothing touched) to replace a run without --overwrite.

    With --overwrite, only the files a run of this tool wrote go (the manifest's); everything else in
    the folder stays and is named in one line of the log.
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"output.dir: {run_dir} exists and is not a folder")
    ours: list[str] = []
    if run_dir.is_dir() and (holds_run(run_dir) or (run_dir / manifest.NAME).exists()):
        ours, _ = manifest.owned(run_dir, _run_shot_name(run_dir))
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
    if ours:
        others = manifest.remove_owned(run_dir, _run_shot_name(run_dir))
        if others:
            log.warning("output.dir: kept %d file(s) in %s that this tool did not write: %s", len(others), run_dir,
                        ", ".join(others[:10]) + (f" and {len(others) - 10} more" if len(others) > 10 else ""))


def remove_tmp_files(run_dir: Path) -> None:
    """Remove the temporaries a killed run's atomic writes left in the run folder's own subfolders."""
    for d in manifest.OWN_DIRS + ("",):
        folder = Path(run_dir) / d
        if folder.is_dir():
            for p in folder.glob(".*.tmp*"):
                if manifest.final_name(p.name) != p.name:
                    p.unlink(missing_ok=True)


def check_writable(run_dir: Path) -> None:
    try:
        probe = run_dir / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UserError(f"{run_dir}: cannot write to the run folder ({err.strerror or err})") from None


def write_run_files(run_dir: Path, shot) -> None:
    manifest.start(run_dir, shot.name)
    manifest.record(run_dir, [run_dir / n for n in ("shot.toml", "run.json", "status.json", "stats.jsonl")])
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


def write_status(run_dir: Path, *, last_word: bool = False, **fields) -> bool:
    """Rewrite status.json (atomically), adding the time and the process (host, pid) that writes it.

    ``last_word``: the status that ends a run (failed, stopped): if the atomic write is refused (a full
    disk has no room for the temporary) the file is rewritten in place, and a refusal of that too is
    logged rather than raised. Returns whether the status was written.
    """
    fields["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    fields["host"], fields["pid"] = socket.gethostname(), os.getpid()
    text = json.dumps(fields, indent=2) + "\n"
    path = run_dir / "status.json"
    try:
        write_text_atomic(path, text)
        return True
    except OSError:
        if not last_word:
            raise
    try:  # in place: truncating first frees the old file's blocks for the new text
        with open(path, "r+" if path.exists() else "w", encoding="utf-8") as f:
            f.truncate(0)
            f.write(text)
        return True
    except OSError as err:
        log.error("%s: could not record the run's end (%s)", path, err.strerror or err)
        return False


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
            kept = [r for r in read_stats(path) if r.get("frame", 0) <= keep_up_to_frame]
            write_text_atomic(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))
        elif keep_up_to_frame is None:
            path.write_text("")

    def append(self, record: dict) -> None:
        try:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(json.dumps(record, sort_keys=True) + "\n")
        except OSError as err:
            err.final_path = self.path
            raise


def read_stats(path: Path) -> list[dict]:
    """The records of a stats.jsonl; a line a full disk or a kill cut short is left out."""
    out = []
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return out
    for ln in text.splitlines():
        try:
            r = json.loads(ln)
        except ValueError:
            continue
        if isinstance(r, dict):
            out.append(r)
    return out
