"""One direction of imports: the package's parts form layers, and a part imports only from its own
layer or the layers below it; no two parts import each other, directly or round a longer loop.

Every import in every module counts, including those inside functions (the lazy imports that keep a
stage's kernels out of runs that skip it). A new part of the package (a folder or a top-level module)
fails here until it is given a layer in ``LAYERS``.
"""

from __future__ import annotations

import ast
import graphlib
from collections import defaultdict
from pathlib import Path

import bubblebatch

PACKAGE = Path(bubblebatch.__file__).resolve().parent

# Bottom up. "bubblebatch" is the package's own __init__ (its version); "__main__" is `python -m bubblebatch`.
LAYERS: list[tuple[str, set[str]]] = [
    ("errors and exit codes", {"bubblebatch", "errors"}),
    ("compiled kernels' options", {"jit"}),
    ("compiling ahead: the shipped shots' recorded kernels", {"warmup"}),
    ("shapes: signed distances of spheres, boxes, meshes; the eikonal update", {"geometry"}),
    ("the model: state, particles, stage protocol, water field, colliders", {"model"}),
    ("shot files: schema, loading, validation", {"shot"}),
    ("files: atomic writes, caches, checkpoints, run folders", {"io"}),
    ("fan-out: tasks on a Dask cluster", {"fanout"}),
    ("physics: bubbles and water", {"bubbles", "water"}),
    ("control: target shapes and curves, force terms on the bubbles", {"control"}),
    ("exports: level sets, VDB, USD, PLY and their orchestration", {"export"}),
    ("the simulation: plan, run loop, sessions", {"sim"}),
    ("wedges: parameter sweeps of runs", {"wedge"}),
    ("previews: contact sheets of runs and wedges", {"preview"}),
    ("the command line", {"cli", "__main__"}),
]
LAYER_OF = {part: i for i, (_, parts) in enumerate(LAYERS) for part in parts}

# Imports that close a loop inside one layer, each with what would open it; none may be added lightly.
KNOWN_LOOPS: dict[tuple[str, str], str] = {}


def parts_of_package() -> dict[str, list[Path]]:
    """Each part (top-level module or subpackage, by name) and its Python files."""
    parts: dict[str, list[Path]] = defaultdict(list)
    for f in sorted(PACKAGE.rglob("*.py")):
        rel = f.relative_to(PACKAGE)
        if "__pycache__" in rel.parts:
            continue
        if len(rel.parts) == 1:
            parts["bubblebatch" if rel.name == "__init__.py" else rel.stem].append(f)
        else:
            parts[rel.parts[0]].append(f)
    return dict(parts)


def _part(dotted: str, known: set[str]) -> str | None:
    """The part a dotted module name inside the package belongs to (None outside the package)."""
    names = dotted.split(".")
    if names[0] != "bubblebatch":
        return None
    return names[1] if len(names) > 1 and names[1] in known else "bubblebatch"


def imports_of(path: Path, known: set[str]) -> list[tuple[int, str]]:
    """(line, part) for every import of the package's parts in ``path``."""
    rel = path.relative_to(PACKAGE)
    here = ["bubblebatch", *rel.parts[:-1]]  # the package the module sits in
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, _part(a.name, known)) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - node.level + 1]
                dotted = ".".join(base + ([node.module] if node.module else []))
            else:
                dotted = node.module
            if dotted == "bubblebatch":  # from bubblebatch import jit / from .. import __version__
                found += [(node.lineno, a.name if a.name in known else "bubblebatch") for a in node.names]
            else:
                found.append((node.lineno, _part(dotted, known)))
    return [(line, p) for line, p in found if p is not None]


def test_every_part_of_the_package_has_a_layer():
    missing = sorted(set(parts_of_package()) - set(LAYER_OF))
    assert not missing, (f"bubblebatch/{', bubblebatch/'.join(missing)} has no layer: add it to LAYERS in "
                         f"{Path(__file__).name} (bottom up; a part may import only its own layer and those below)")


def test_no_part_imports_from_a_layer_above_its_own():
    parts = parts_of_package()
    known = set(parts)
    wrong = []
    for part, files in parts.items():
        for f in files:
            for line, target in imports_of(f, known):
                if LAYER_OF.get(target, -1) > LAYER_OF.get(part, len(LAYERS)):
                    wrong.append(f"{f.relative_to(PACKAGE.parent)}:{line}: {part} ({LAYERS[LAYER_OF[part]][0]}) "
                                 f"imports {target} ({LAYERS[LAYER_OF[target]][0]}), a layer above it")
    assert not wrong, "\n".join(wrong)


def test_no_two_parts_import_each_other_round_a_loop():
    parts = parts_of_package()
    known = set(parts)
    graph = {p: {t for f in files for _, t in imports_of(f, known)
                 if t != p and (f.relative_to(PACKAGE).as_posix(), t) not in KNOWN_LOOPS}
             for p, files in parts.items()}
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as err:
        raise AssertionError(f"parts of the package import each other: {' -> '.join(err.args[1])}") from None


def test_the_walk_sees_relative_absolute_and_lazy_imports():
    """The checker itself: each kind of import statement is resolved to the part it names."""
    known = set(parts_of_package())
    lines = dict(imports_of(PACKAGE / "cli" / "main.py", known))
    assert "errors" in lines.values() and "bubblebatch" in lines.values()   # from ..errors / from .. import
    lazy = {t for _, t in imports_of(PACKAGE / "sim" / "plan.py", known)}
    assert {"water", "bubbles", "model"} <= lazy                             # imports inside functions
    assert "jit" in {t for _, t in imports_of(PACKAGE / "bubbles" / "collide.py", known)}  # from bubblebatch.jit


def test_every_known_loop_is_still_there():
    """An exception in KNOWN_LOOPS goes as soon as its import does."""
    known = set(parts_of_package())
    for (rel, target), why in KNOWN_LOOPS.items():
        path = PACKAGE / rel
        assert path.exists() and target in {t for _, t in imports_of(path, known)}, \
            f"{rel} no longer imports {target}: remove the entry from KNOWN_LOOPS"
