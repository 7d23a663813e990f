"""Fan-out over Dask distributed: the one way `wedge` and `export` spread tasks over processes.

Locally a ``LocalCluster`` of single-threaded worker processes; with a scheduler address, an existing
cluster (a farm's, started by dask-jobqueue on SLURM/PBS or by dask-kubernetes). Workers must see the
same run folders and meshes and run the same bubblebatch version. Dask retries a task whose worker is
lost (``distributed.scheduler.allowed-failures`` times, 3 by default).
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Callable, Iterable, Iterator

from .errors import UserError

log = logging.getLogger("bubblebatch")


@contextlib.contextmanager
def cluster_client(workers: int | None = None, scheduler: str | None = None) -> Iterator["distributed.Client"]:
    """A Dask client: on the cluster at ``scheduler``, or on a new LocalCluster of ``workers`` processes
    of one thread each, closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError) as err:
            raise UserError(f"--scheduler: cannot reach a Dask scheduler at {scheduler} ({err})") from None
        try:
            yield client
        finally:
            client.close()
        return
    # dashboard on any free port: several clusters (and users) may share the machine
    with dask.config.set(local_worker_config()), \
            LocalCluster(n_workers=max(1, int(workers or 1)), threads_per_worker=1, processes=True,
                         dashboard_address=":0", silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def local_worker_config() -> dict:
    """Dask settings for the local workers, whose tasks are long numeric runs (bench/bench_wedge.py):

    * no statistical profiler: it samples every thread's stack each 10 ms, taking the GIL from the task;
    * no ``MALLOC_TRIM_THRESHOLD_`` (Dask's nanny sets 64 KiB): with it glibc hands every freed NumPy
      buffer back to the OS, and a variant's substep arrays fault in anew each time (about 18x the minor
      page faults of a plain process);
    * workers forked rather than spawned where that is safe (``worker_start_method``): a spawned worker
      imports Python, Dask and the caller's main module anew.
    """
    import dask

    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    return {"distributed.worker.profile.enabled": False, "distributed.nanny.pre-spawn-environ": environ,
            "distributed.worker.multiprocessing-method": worker_start_method()}


def worker_start_method() -> str:
    """``"fork"`` on Linux while this process has not started Numba's thread pool (a GNU OpenMP pool does
    not survive a fork), else ``"spawn"``, Dask's default."""
    if sys.platform != "linux":
        return "spawn"
    if "numba" in sys.modules:
        import numba

        try:
            numba.threading_layer()
        except ValueError:  # no parallel kernel has run here: no pool to inherit
            return "fork"
        return "spawn"
    return "fork"


def dashboard_line(client) -> str:
    """Where the cluster's dashboard is served, or why it is not."""
    services = client.scheduler_info().get("services", {})
    if "dashboard" in services:
        return f"dashboard: {client.dashboard_link}"
    return "dashboard: not served (the scheduler needs bokeh installed for it)"


def map_tasks(fn: Callable, items: Iterable, *, workers: int = 1, scheduler: str | None = None,
              on_result: Callable | None = None) -> list:
    """``[fn(item) for item in items]``, in order: in this process for one local worker, else as Dask
    tasks (``on_result(index, result)`` as each finishes). A task's exception is raised here."""
    items = list(items)
    if scheduler is None and workers <= 1:
        out = []
        for i, item in enumerate(items):
            out.append(fn(item))
            if on_result:
                on_result(i, out[-1])
        return out
    from distributed import as_completed

    with cluster_client(min(workers, len(items)) if scheduler is None else None, scheduler) as client:
        log.info("%s", dashboard_line(client))
        futures = client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for f in as_completed(futures):
            if on_result:
                on_result(index[f.key], f.result())
        return [f.result() for f in futures]
