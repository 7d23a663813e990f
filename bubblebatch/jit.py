"""The one place where Numba options are set.

Every compiled kernel in the package is declared with :func:`kernel` so that caching (compile time
counts: kernels are cached on disk) and floating-point policy are uniform.

Numba notices a change to a cached kernel's own source file only, not to a helper it calls or inlines
from another module (a new trilinear weight in sampling.py would leave pls.py's kernels running the
old one). So the cache lives in a folder per state of the package's sources,
``$XDG_CACHE_HOME/bubblebatch/numba/<sha256 of the sources>`` (``~/.cache`` without it), unless
``NUMBA_CACHE_DIR`` is set. Spawned processes inherit the setting.
``fastmath`` stays off: results must be bit-reproducible from run to run and between a resumed and an
uninterrupted run. A test fails on ``njit``/``jit`` written anywhere else.
"""

from __future__ import annotations

import hashlib
import os
import types
from pathlib import Path

import numba


def source_stamp(root: Path | None = None) -> str:
    """The first 16 hex digits of a SHA-256 over a package's Python sources (names and contents);
    this package's by default."""
    root = Path(__file__).resolve().parent if root is None else Path(root)
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


# Threading layer: OpenMP first, then Numba's own workqueue: Debian's TBB (2021.8) made each parallel
# launch slower the more launches came before it, and leaked memory.
# Results do not depend on the layer: every kernel's output is the same whatever the thread count.
# Both settings go through the environment, so that Numba's reloads of its configuration keep them.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
if not os.environ.get("NUMBA_CACHE_DIR"):
    _base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bubblebatch" / "numba"
    os.environ["NUMBA_CACHE_DIR"] = str(_base / source_stamp())
numba.config.reload_config()


_OPTIONS = dict(cache=True, fastmath=False, nogil=True, error_model="numpy")

# Every dispatcher :func:`kernel` made, by "<module>:<qualified name>" (serial builds end in "_serial"):
# bubblebatch.warmup finds a recorded kernel here to compile it ahead of a run.
REGISTRY: dict[str, numba.core.registry.CPUDispatcher] = {}


def kernel_key(dispatcher) -> str:
    """The registry's name of a Numba dispatcher: "<module>:<qualified name>" of its Python function."""
    f = dispatcher.py_func
    return f"{f.__module__}:{f.__qualname__}"


def _registered(dispatcher):
    REGISTRY[kernel_key(dispatcher)] = dispatcher
    return dispatcher


# Below this many items (the length of a kernel's first argument) a parallel="auto" kernel runs its
# serial build: waking worker threads costs more than a small loop, and much more on a busy machine.
PARALLEL_MIN_ITEMS = 10_000


def _renamed(fn, suffix: str):
    """A copy of the function ``fn`` named ``<name><suffix>``.

    Numba's disk cache is keyed by a function's qualified name and source line, not by its compile
    options: two builds of one function object would load each other's machine code from the cache
    (a parallel build running the serial code, or crashing on it). Each build gets its own name.
    """
    copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = fn.__qualname__ + suffix
    copy.__doc__ = fn.__doc__
    return copy


def kernel(fn=None, *, parallel: bool | str = False, inline: bool = False):
    """Compile ``fn`` with the package's options.

    ``parallel=True`` for ``prange`` drivers; ``parallel="auto"`` compiles a serial build (``prange``
    becomes ``range``) and a threaded one, and a call picks the threaded one when its first argument
    has at least PARALLEL_MIN_ITEMS items, or as its ``parallel=`` keyword says (both give the same
    bits: each output row is computed by one iteration alone). ``inline=True`` inlines a serial helper
    into its callers in Numba's IR, so that a call with a constant argument compiles to code
    specialised for that constant (and loops over samples vectorise). Numba's IR inliner is less tried
    than its compiler: inlining pls._clamp3 silently changed the particle seeding, and
    extrapolate._face_cells fails to compile inlined, so only helpers whose callers are checked against
    a NumPy or brute-force reference are inlined. The IR inliner also reruns a callee's untyped pipeline
    and deep-copies its IR at every call site, nested sites included, so a helper that takes no constant
    to specialise on (the trilinear weights and blends of water/sampling.py) is a plain kernel: LLVM
    inlines it as well, for a third less cold compile of a water shot at the same run time.
    """

    def wrap(f):
        if inline:
            return _registered(numba.njit(inline="always", **_OPTIONS)(f))
        if parallel != "auto":
            return _registered(numba.njit(parallel=bool(parallel), **_OPTIONS)(f))
        serial = _registered(numba.njit(parallel=False, **_OPTIONS)(_renamed(f, "_serial")))
        threaded = _registered(numba.njit(parallel=True, **_OPTIONS)(f))

        def dispatch(*args, parallel=None):
            if parallel is None:
                parallel = len(args[0]) >= PARALLEL_MIN_ITEMS
            return (threaded if parallel else serial)(*args)

        dispatch.serial, dispatch.parallel = serial, threaded
        dispatch.__name__, dispatch.__qualname__, dispatch.__doc__ = f.__name__, f.__qualname__, f.__doc__
        return dispatch

    return wrap(fn) if fn is not None else wrap


def set_threads(n: int | None) -> int:
    """Set the number of Numba worker threads (None keeps the default); returns the count in use."""
    if n is not None:
        numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
    return numba.get_num_threads()
