"""Compiling a shot's kernels ahead of its run, in parallel processes, when Numba's cache lacks them.

Numba compiles a kernel the first time it is called, one at a time, in the process that calls it: a
water shot's first frame on an empty cache spends over a minute compiling about seventy kernels on one
core. ``bubblebatch/kernels.json`` (written by ``scripts/record_kernels.py`` from cold runs of the
shipped shots) lists each kernel a shot calls from Python, with its argument types, the seconds its
compile took, the kernels compiled inside it and the shots that needed it. Before a run,
:func:`warm_for_shot` picks the entries the shot's plan needs and the cache does not hold, splits them
into groups of about equal compile time (longest first) and compiles each group in its own process
(``python -m bubblebatch.warmup GROUP.json``), which saves them to the cache the run then loads from.
The run's bits do not change: it loads the code it would have compiled.

Numba's cache names an entry's data file by its position in the kernel's index, so two processes that
save different argument types of one kernel at once can pair one's index with the other's code. A
kernel compiled inside several entries with different types therefore keeps all those entries in one
group. An entry missing from the manifest, or a group that fails, is compiled by the run as before.
A run of the water whose state starts without air particles leaves the bubbles' kernels (their stage,
the control terms and their exports: BUBBLE_KERNELS) out of that step, and compiles them the same way
when its first particles come (the bubble stage's ``on_first_particles``): a dam break's first frame
emits no bubble yet. A shot of bubbles alone compiles them all first, since nothing else runs.
``BUBBLEBATCH_WARMUP=off`` turns the step off.
"""

from __future__ import annotations

import functools
import importlib
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

MANIFEST = Path(__file__).with_name("kernels.json")
# Below this much recorded compile time left to do, the run compiles lazily: starting processes costs ~2 s.
MIN_SECONDS = 6.0
# At most this many compile processes, each given at least SECONDS_PER_PROCESS of recorded work: one
# that compiled half the dam break's kernels peaked at 0.58 GB of memory (LLVM and Numba per process).
MAX_PROCESSES = 8
SECONDS_PER_PROCESS = 5.0


# -- argument types, as JSON -----------------------------------------------------------------------------
def encode_type(t) -> list | str:
    """A Numba argument type as JSON: a scalar's NumPy name, or ["array", dtype, ndim, layout, readonly]."""
    from numba.core import types

    if isinstance(t, types.Array):
        return ["array", str(np.dtype(t.dtype.name)), t.ndim, t.layout, not t.mutable]
    if isinstance(t, (types.Float, types.Integer, types.Boolean)):
        return str(np.dtype(t.name if not isinstance(t, types.Boolean) else "bool"))
    raise TypeError(f"no JSON form for the Numba type {t}")


def decode_type(code):
    import numba
    from numba.core import types

    if isinstance(code, list):
        _, dtype, ndim, layout, readonly = code
        return types.Array(numba.from_dtype(np.dtype(dtype)), int(ndim), layout, readonly=bool(readonly))
    return numba.from_dtype(np.dtype(code))


# -- recording -------------------------------------------------------------------------------------------
@contextmanager
def recording():
    """Record the compiles in the block: yields a list that receives one dict per compile started from
    Python ({"kernel", "signature", "seconds", "callees": [[kernel, signature], ...]})."""
    from numba.core import event

    from .jit import kernel_key

    entries: list[dict] = []
    stack: list[dict] = []

    class Listener(event.Listener):
        def on_start(self, e):
            d = e.data["dispatcher"]
            try:
                sig = [encode_type(t) for t in e.data["args"]]
                key = kernel_key(d)
            except (TypeError, AttributeError):
                sig, key = None, None
            stack.append(dict(kernel=key, signature=sig, t0=time.perf_counter(), callees=[]))

        def on_end(self, e):
            rec = stack.pop()
            rec["seconds"] = round(time.perf_counter() - rec.pop("t0"), 3)
            if stack:
                stack[-1]["callees"] += [[rec["kernel"], rec["signature"]]] + rec["callees"]
            elif rec["kernel"] is not None and rec["kernel"].startswith("bubblebatch.") and rec["signature"]:
                rec["callees"] = [c for c in rec["callees"] if c[0] and c[0].startswith("bubblebatch.")]
                entries.append(rec)

    listener = Listener()
    event.register("numba:compile", listener)
    try:
        yield entries
    finally:
        event.unregister("numba:compile", listener)


# -- what a shot needs -----------------------------------------------------------------------------------
def shot_features(cfg: dict, plan) -> list[str]:
    """The parts of a shot that choose kernels: the stages and force terms its plan (a list of
    sim.plan.PlanEntry) runs, and, where the water is solved, its surface and advection methods;
    colliders and water meshes wherever present."""
    feats = {e.stage for e in plan if e.runs}
    w = cfg["water"]
    if "water" in feats:
        feats |= {f"surface={w['surface']}", f"advection={w['advection']}"}
    for key in ("colliders", "meshes"):
        if w[key]:
            feats.add(key)
    return sorted(feats)


@functools.lru_cache(maxsize=4)
def load_manifest(path: Path = MANIFEST) -> dict:
    """The recorded kernels; none when the file is missing or was recorded with another Numba."""
    import numba

    if not path.is_file():
        return {"numba": None, "shots": {}, "kernels": []}
    m = json.loads(path.read_text())
    if m.get("numba") != numba.__version__:
        return {"numba": m.get("numba"), "shots": m.get("shots", {}), "kernels": []}
    return m


def needed(manifest: dict, features) -> list[dict]:
    """The entries recorded for the closest shipped shots: those whose features are all among
    ``features`` and not a strict subset of another such shot's (a small tank's serial builds are not
    what a dam break with bubbles calls)."""
    have = set(features)
    fits = {name: set(f) for name, f in manifest["shots"].items() if set(f) <= have}
    closest = {n for n, f in fits.items() if not any(f < g for g in fits.values())}
    return [e for e in manifest["kernels"] if closest & set(e["shots"])]


def dispatcher(key: str):
    """The dispatcher registered as ``key`` ("<module>:<qualified name>"), importing its module; None if
    the package has no such kernel."""
    from .jit import REGISTRY

    if key not in REGISTRY:
        try:
            importlib.import_module(key.split(":")[0])
        except ImportError:
            return None
    return REGISTRY.get(key)


def is_cached(entry: dict) -> bool:
    """Whether Numba's disk cache holds the entry's kernel for its argument types (reads the index only;
    Numba's private cache API, so any surprise reads as not cached)."""
    d = dispatcher(entry["kernel"])
    if d is None:
        return True  # nothing to compile
    try:
        sig = tuple(decode_type(c) for c in entry["signature"])
        key = d._cache._index_key(sig, d.targetctx.codegen())
        return key in d._cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - a private API: compiling again is always safe
        return False


def groups(entries: list[dict], n: int) -> list[list[dict]]:
    """``entries`` in at most ``n`` groups of about equal recorded seconds (longest first to the lightest
    group); entries that compile one kernel with different argument types stay together."""
    parent = list(range(len(entries)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    sigs: dict[str, set] = {}
    users: dict[str, list[int]] = {}
    for i, e in enumerate(entries):
        for k, s in [[e["kernel"], e["signature"]]] + e["callees"]:
            sigs.setdefault(k, set()).add(json.dumps(s))
            users.setdefault(k, []).append(i)
    for k, ii in users.items():
        if len(sigs[k]) > 1:
            for i in ii[1:]:
                parent[find(i)] = find(ii[0])
    units: dict[int, list[dict]] = {}
    for i, e in enumerate(entries):
        units.setdefault(find(i), []).append(e)
    ordered = sorted(units.values(), key=lambda u: (-sum(e["seconds"] for e in u), u[0]["kernel"]))
    out: list[list[dict]] = [[] for _ in range(max(1, n))]
    load = [0.0] * len(out)
    for u in ordered:
        j = min(range(len(out)), key=lambda k: (load[k], k))
        out[j] += u
        load[j] += sum(e["seconds"] for e in u)
    return [g for g in out if g]


def compile_entries(entries: list[dict]) -> int:
    """Compile each entry's kernel for its argument types in this process (saved to the cache); returns
    how many compiled."""
    done = 0
    for e in entries:
        d = dispatcher(e["kernel"])
        if d is None:
            continue
        d.compile(tuple(decode_type(c) for c in e["signature"]))
        done += 1
    return done


def enabled() -> bool:
    """False when ``BUBBLEBATCH_WARMUP`` is off, 0, no or false."""
    return os.environ.get("BUBBLEBATCH_WARMUP", "on").lower() not in ("off", "0", "no", "false")


def warm_for_variants(cfgs: list[dict], plans: list, workers: int) -> tuple[int, float]:
    """:func:`warm` for several shots at once (a wedge's variants), each entry once."""
    manifest = load_manifest()
    entries: dict[tuple, dict] = {}
    for cfg, plan in zip(cfgs, plans):
        for e in needed(manifest, shot_features(cfg, plan)):
            entries.setdefault((e["kernel"], json.dumps(e["signature"])), e)
    return warm(list(entries.values()), workers)


def warm(entries: list[dict], workers: int, min_seconds: float = MIN_SECONDS) -> tuple[int, float]:
    """Compile the uncached ``entries`` in up to ``workers`` processes (at most MAX_PROCESSES, each with
    SECONDS_PER_PROCESS of recorded work or more), unless their recorded compile time is under
    ``min_seconds``; returns (entries compiled, seconds)."""
    if workers < 2 or not enabled():
        return 0, 0.0
    todo = [e for e in entries if not is_cached(e)]
    seconds = sum(e["seconds"] for e in todo)
    if seconds < min_seconds:
        return 0, 0.0
    t0 = time.perf_counter()
    parts = groups(todo, min(workers, MAX_PROCESSES, max(1, int(seconds / SECONDS_PER_PROCESS))))
    log.info("compiling %d kernels in %d processes before they are called (Numba's cache lacks them)",
             len(todo), len(parts))
    with tempfile.TemporaryDirectory(prefix="bubblebatch-warmup-") as tmp:
        procs = []
        for i, g in enumerate(parts):
            f = Path(tmp) / f"group{i}.json"
            f.write_text(json.dumps(g))
            procs.append(subprocess.Popen([sys.executable, "-m", "bubblebatch.warmup", str(f)],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        for p in procs:
            _, err = p.communicate()
            if p.returncode != 0:
                tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no message"]
                log.warning("a kernel compile process failed (%s); the run compiles those kernels itself",
                            tail[0])
    return len(todo), time.perf_counter() - t0


# The modules whose kernels only air particles call (a run without them calls at most a few small ones)
BUBBLE_KERNELS = ("bubblebatch.bubbles.", "bubblebatch.control.", "bubblebatch.export.")


def is_bubble_kernel(entry: dict) -> bool:
    return entry["kernel"].startswith(BUBBLE_KERNELS)


def warm_for_shot(cfg: dict, plan, workers: int | None = None, bubbles: bool | None = None) -> tuple[int, float]:
    """Compile ahead what ``cfg``'s ``plan`` needs and the cache lacks, in as many processes as Numba has
    threads (none with one thread, or with ``BUBBLEBATCH_WARMUP=off``); ``bubbles`` False leaves the
    bubbles' kernels out, True takes only them (None: all)."""
    if not enabled():
        return 0, 0.0
    if workers is None:
        import numba

        workers = numba.get_num_threads()
    entries = needed(load_manifest(), shot_features(cfg, plan))
    if bubbles is not None:
        entries = [e for e in entries if is_bubble_kernel(e) == bubbles]
    return warm(entries, workers)


if __name__ == "__main__":
    compile_entries(json.loads(Path(sys.argv[1]).read_text()))
