"""``wedge.json``: every variant with its overrides, state, wall time and final figures.

Final figures come from the variant's last ``stats.jsonl`` record and ``status.json``; list-valued
control metrics in the record (``targets``, ``curves``) are copied through as they are.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..io import rundir
from ..io.atomic import write_text_atomic
from .plan import Variant, WedgePlan

MANIFEST = "wedge.json"
FIGURES = ("frame", "time", "particles", "bubbles", "emitted_particles", "burst_particles_total", "max_speed")
CONTROL_KEYS = ("targets", "curves")


def read_stats(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / "stats.jsonl"
    if not path.exists():
        return []
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def final_figures(run_dir: Path) -> dict:
    """The run's figures at its last finished frame (empty before its first)."""
    recs = read_stats(run_dir)
    if not recs:
        return {}
    last = recs[-1]
    out = {k: last[k] for k in FIGURES if k in last}
    # burst bubbles are counted per frame; the total is their sum over the frames run
    out["burst_bubbles_total"] = sum(r.get("burst_bubbles", 0) for r in recs)
    out["frames_wall_s"] = round(sum(r.get("wall_frame", 0.0) for r in recs), 3)
    for k in CONTROL_KEYS:
        if k in last:
            out[k] = last[k]
    return out


def variant_entry(v: Variant, result: dict | None = None, previous: dict | None = None) -> dict:
    """A variant's line in wedge.json, from its folder, the task's result and the last wedge.json's line."""
    status = rundir.read_status(v.dir)
    previous = previous or {}
    result = result or {}
    entry = {"name": v.name, "dir": v.dir.name, "overrides": list(v.overrides),
             "state": result.get("state") or status.get("state") or "pending",
             "frame": status.get("frame"), "frame_end": v.shot.cfg["shot"]["frame_end"],
             "wall_s": result.get("wall_s", previous.get("wall_s")),
             "resumed_from": result.get("resumed_from", previous.get("resumed_from")),
             "error": result.get("error", previous.get("error") if status.get("state") == "failed" else None),
             "final": final_figures(v.dir)}
    return entry


def read_manifest(out_dir: Path) -> dict:
    try:
        return json.loads((Path(out_dir) / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def write_manifest(plan: WedgePlan, entries: list[dict]) -> Path:
    path = plan.out_dir / MANIFEST
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"shot": str(plan.shot_file.resolve()), "shot_name": plan.variants[0].shot.name if plan.variants else None,
           "vary": {v.key: list(v.values) for v in plan.varies}, "zip": plan.zipped, "set": plan.sets,
           "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "variants": entries}
    write_text_atomic(path, json.dumps(doc, indent=2) + "\n")
    return path
