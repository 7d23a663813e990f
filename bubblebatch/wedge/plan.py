"""A wedge's variants: the ``--vary`` lists crossed (or zipped), each validated like ``--set``.

Variant ``i`` (from 1, in the order of ``itertools.product``) runs in ``DIR/<shot>_w<i:03d>/`` with the
shot's ``--set`` overrides, then its own ``--vary`` values, then ``output.dir`` pointing there.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

from ..io import rundir
from ..shot.errors import ShotError, UserError
from ..shot.load import Shot, load_shot, toml_string


@dataclass(frozen=True)
class Vary:
    key: str                 # section.key or emitters[0].key, as --set takes it
    values: tuple[str, ...]  # each a TOML value as typed (a bare word is a string)


@dataclass
class Variant:
    index: int
    name: str
    dir: Path
    overrides: tuple[str, ...]   # this variant's --vary settings, "key=value"
    shot: Shot                   # validated, output.dir = dir


@dataclass
class WedgePlan:
    shot_file: Path
    out_dir: Path
    varies: list[Vary]
    zipped: bool
    sets: list[str]
    variants: list[Variant]


def split_values(text: str) -> list[str]:
    """Split ``V1,V2,...`` on the commas outside brackets and quotes, so ``[0,1,0],[1,0,0]`` is two values."""
    out, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_vary(item: str) -> Vary:
    key, eq, rest = item.partition("=")
    key = key.strip()
    values = split_values(rest) if eq else []
    if not key or not eq or not values or any(not v for v in values):
        raise UserError(f"--vary {item}: expected SECTION.KEY=V1,V2,... with no empty value")
    return Vary(key, tuple(values))


def combinations(varies: list[Vary], zipped: bool) -> list[tuple[str, ...]]:
    """The variants' values: the Cartesian product of the lists, or with ``zipped`` element by element."""
    keys = [v.key for v in varies]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise UserError(f"--vary {dup[0]}: given more than once")
    if zipped:
        lengths = {len(v.values) for v in varies}
        if len(lengths) > 1:
            raise UserError("--zip: every --vary needs the same number of values (got "
                            + ", ".join(f"{v.key}: {len(v.values)}" for v in varies) + ")")
        return list(zip(*(v.values for v in varies)))
    return list(itertools.product(*(v.values for v in varies)))


def default_out_dir(shot: Shot) -> Path:
    """``<the shot's output.dir>_wedge``."""
    run = Path(shot.cfg["output"]["dir"])
    return run.with_name(run.name + "_wedge")


def plan_wedge(shot_file, vary_items: list[str], *, zipped: bool = False, sets: list[str] | None = None,
               out_dir=None) -> WedgePlan:
    """Every variant of the wedge, validated; all problems of all variants in one ShotError."""
    sets = list(sets or [])
    if not vary_items:
        raise UserError("--vary: give at least one SECTION.KEY=V1,V2,...")
    varies = [parse_vary(v) for v in vary_items]
    combos = combinations(varies, zipped)
    base = load_shot(shot_file, sets)
    out = Path(out_dir) if out_dir is not None else default_out_dir(base)
    variants, problems = [], []
    for i, combo in enumerate(combos, 1):
        overrides = tuple(f"{v.key}={val}" for v, val in zip(varies, combo))
        name = f"{base.name}_w{i:03d}"
        d = (out / name).resolve()
        try:
            shot = load_shot(shot_file, sets + list(overrides) + [f"output.dir={toml_string(str(d))}"])
        except ShotError as err:
            problems += [p for p in err.problems if p not in problems]
            continue
        variants.append(Variant(i, name, d, overrides, shot))
    if problems:
        raise ShotError(problems)
    return WedgePlan(Path(shot_file), out, varies, zipped, sets, variants)


def check_folders(plan: WedgePlan, overwrite: bool) -> None:
    """Refuse (exit 2, nothing touched) a variant folder that holds a run of other settings, unless
    ``overwrite``; a run of the same settings is resumed or, when done, skipped."""
    problems = []
    for v in plan.variants:
        if v.dir.exists() and not v.dir.is_dir():
            problems.append(f"--out: {v.dir} exists and is not a folder")
        elif rundir.holds_run(v.dir) and not overwrite:
            held = rundir.read_run_json(v.dir).get("shot_hash")
            if held != v.shot.hash:
                problems.append(f"--out: {v.dir} holds a run of other settings (shot hash {str(held)[:12]} vs "
                                f"{v.shot.hash[:12]}); pass --overwrite to replace it, or --out DIR for another folder")
    if problems:
        raise UserError("\n".join(problems))
