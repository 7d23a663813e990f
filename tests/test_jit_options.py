"""Numba options are set in one place (bubblebatch/jit.py): a kernel declared elsewhere fails here."""

from pathlib import Path
import re


def test_no_numba_decorators_outside_the_jit_module():
    pkg = Path(__file__).parents[1] / "bubblebatch"
    bad = []
    for f in pkg.rglob("*.py"):
        if f.name == "jit.py" and f.parent == pkg:
            continue
        for n, line in enumerate(f.read_text().splitlines(), 1):
            if re.search(r"@(numba\.)?(njit|jit|vectorize|guvectorize|stencil)\b", line) or "numba.njit(" in line:
                bad.append(f"{f.relative_to(pkg.parent)}:{n}: {line.strip()}")
    assert not bad, "declare kernels with bubblebatch.jit.kernel:\n" + "\n".join(bad)


def test_the_serial_and_threaded_builds_of_an_auto_kernel_have_their_own_cache_entries():
    """Numba keys its disk cache by qualified name and line, not by options: two builds of one function
    would load each other's code. Every parallel="auto" kernel's serial build is a renamed copy."""
    import importlib
    import pkgutil

    import bubblebatch

    seen = 0
    for info in pkgutil.walk_packages(bubblebatch.__path__, "bubblebatch."):
        if info.name.startswith("bubblebatch.cli") or info.name.endswith("__main__"):
            continue
        mod = importlib.import_module(info.name)
        for obj in vars(mod).values():
            if callable(obj) and hasattr(obj, "serial") and hasattr(obj, "parallel"):
                seen += 1
                assert obj.serial.py_func.__qualname__ != obj.parallel.py_func.__qualname__, obj
                assert obj.serial.targetoptions.get("parallel") is not True
                assert obj.parallel.targetoptions.get("parallel") is True
    assert seen >= 10


def test_compiled_kernels_are_cached_per_state_of_the_sources(tmp_path):
    """Numba invalidates a cached kernel when its own file changes, not when a helper it inlines from
    another module does; the cache folder is named after a hash of all the sources instead."""
    import os
    import shutil

    import numba

    from bubblebatch import jit

    pkg = Path(__file__).parents[1] / "bubblebatch"
    copy = tmp_path / "bubblebatch"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = jit.source_stamp(copy)
    assert before == jit.source_stamp(pkg)
    helper = copy / "water" / "sampling.py"
    helper.write_text(helper.read_text() + "\n# a change in a helper module\n")
    assert jit.source_stamp(copy) != before
    if "bubblebatch/numba" in os.environ["NUMBA_CACHE_DIR"]:  # not set by the user
        assert numba.config.CACHE_DIR.endswith(jit.source_stamp())
