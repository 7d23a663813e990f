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
