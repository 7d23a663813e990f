"""One wedge variant as one task: the whole shot in its run folder, started or resumed.

A retry (Dask reruns the task when its worker is lost) finds the folder's checkpoints and resumes from
the newest good one, so nothing before it is simulated twice and the end state is that of an
uninterrupted run.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from ..shot.load import Shot

log = logging.getLogger("bubblebatch")


@dataclass(frozen=True)
class VariantJob:
    shot: Shot           # the variant's validated shot; output.dir is its run folder
    threads: int = 1     # Numba threads in the task


def run_variant(job: VariantJob) -> dict:
    """Run the variant to its frame_end; returns state, frame, wall_s, resumed_from and error (or None).

    Bad input, a diverged simulation, the substep guard and a refused write come back as
    ``state = "failed"`` with the message (exceptions
    do not cross processes with their messages intact); a lost worker is Dask's to retry.
    """
    from pathlib import Path

    from ..io import checkpoint
    from ..jit import set_threads
    from ..errors import ReportedError
    from ..sim.session import resume_run, start_run

    t0 = time.perf_counter()
    set_threads(job.threads)
    run_dir = Path(job.shot.cfg["output"]["dir"])
    resumed_from = None
    try:
        ckpts = checkpoint.list_checkpoints(run_dir / "checkpoints")
        result = None
        if ckpts:
            try:
                state, _, _ = checkpoint.newest_good_checkpoint(run_dir / "checkpoints", log.warning)
                resumed_from = state.clock.frame
                del state
                result = resume_run(run_dir, frame_end=job.shot.cfg["shot"]["frame_end"], force=False)
            except checkpoint.CheckpointError as err:
                log.warning("%s; starting %s again", err, run_dir)
                resumed_from = None
        if result is None:
            result = start_run(job.shot, overwrite=True)
    except ReportedError as err:
        return {"state": "failed", "frame": None, "wall_s": round(time.perf_counter() - t0, 3),
                "resumed_from": resumed_from, "error": str(err).splitlines()[0]}
    return {"state": result.state, "frame": result.frame, "wall_s": round(time.perf_counter() - t0, 3),
            "resumed_from": resumed_from, "error": None}
