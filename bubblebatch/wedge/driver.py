"""Running a wedge: finished variants skipped, the others submitted as Dask tasks (one per variant),
a progress line per variant as its status.json changes, wedge.json rewritten as each one ends."""

from __future__ import annotations

import contextlib
import logging
import os
import uuid

from ..fanout import cluster_client, dashboard_line
from ..io import rundir
from ..sim.progress import _hms
from .manifest import read_manifest, variant_entry, write_manifest
from .plan import Variant, WedgePlan
from .task import VariantJob, run_variant

log = logging.getLogger("bubblebatch")


def is_done(v: Variant) -> bool:
    """The folder holds this variant's run, finished at its frame_end."""
    if not rundir.holds_run(v.dir) or rundir.read_run_json(v.dir).get("shot_hash") != v.shot.hash:
        return False
    st = rundir.read_status(v.dir)
    return st.get("state") == "done" and st.get("frame") == v.shot.cfg["shot"]["frame_end"]


def progress_line(v: Variant, state: str | None = None) -> str:
    st = rundir.read_status(v.dir)
    state = state or st.get("state") or "queued"
    frame = st.get("frame")
    end = v.shot.cfg["shot"]["frame_end"]
    eta = st.get("eta_s") if state == "running" else None
    return (f"{v.name}  {state:<8} frame {frame if frame is not None else '-'}/{end}  ETA {_hms(eta)}  "
            f"{' '.join(v.overrides)}")


def run_wedge(plan: WedgePlan, *, workers: int = 1, scheduler: str | None = None, threads: int = 1,
              client=None, poll_s: float = 1.0) -> list[dict]:
    """Run every unfinished variant to its end; returns wedge.json's entries (also written there)."""
    previous = {e.get("name"): e for e in read_manifest(plan.out_dir).get("variants", [])}
    entries = {v.name: variant_entry(v, previous=previous.get(v.name)) for v in plan.variants}
    todo = [v for v in plan.variants if not is_done(v)]
    for v in plan.variants:
        if v not in todo:
            entries[v.name]["state"] = "done"
            log.info("%s  done (skipped: already finished)", v.name)
        else:
            entries[v.name]["state"] = "queued"
    write_manifest(plan, [entries[v.name] for v in plan.variants])
    if not todo:
        return [entries[v.name] for v in plan.variants]

    from distributed import wait

    own = client is None
    if own and scheduler is None:  # workers on this machine: compile once, in parallel, before they start
        from ..sim.plan import stage_plan
        from ..warmup import warm_for_variants

        warm_for_variants([v.shot.cfg for v in todo], [stage_plan(v.shot.cfg) for v in todo], os.cpu_count() or 1)
    ctx = cluster_client(min(workers, len(todo)) if scheduler is None else None, scheduler) if own \
        else contextlib.nullcontext(client)
    with ctx as c:
        log.info("%s", dashboard_line(c))
        token = uuid.uuid4().hex[:8]
        futures = {c.submit(run_variant, VariantJob(v.shot, threads), key=f"wedge-{v.name}-{token}", pure=False): v
                   for v in todo}
        shown: dict[str, str] = {}
        pending = set(futures)
        while pending:
            for f in [f for f in pending if f.done()]:
                pending.discard(f)
                v = futures[f]
                try:
                    result = f.result()
                except Exception as err:  # noqa: BLE001 - a task Dask gave up on (its worker lost too often)
                    result = {"state": "failed", "error": f"{err.__class__.__name__}: {err}".splitlines()[0]}
                entries[v.name] = variant_entry(v, result, previous.get(v.name))
                line = progress_line(v, entries[v.name]["state"])
                if result.get("wall_s") is not None:
                    line += f"  wall {result['wall_s']:.1f} s"
                if result.get("resumed_from") is not None:
                    line += f"  (resumed from frame {result['resumed_from']})"
                if result.get("error"):
                    line += f"  ({result['error']})"
                log.info("%s", line)
                write_manifest(plan, [entries[x.name] for x in plan.variants])
            for f in pending:
                v = futures[f]
                line = progress_line(v)
                if shown.get(v.name) != line and rundir.read_status(v.dir).get("state") != "done":
                    shown[v.name] = line
                    log.info("%s", line)
            if pending:  # on as soon as a variant ends; else every poll_s, for the progress lines
                with contextlib.suppress(TimeoutError):
                    wait(list(pending), timeout=poll_s, return_when="FIRST_COMPLETED")
    return [entries[v.name] for v in plan.variants]
