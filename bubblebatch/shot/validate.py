"""Check a parsed shot against the schema; every problem is collected, none stops the others."""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

import numpy as np

from . import estimate
from .schema import REQUIRED, SECTION_BY_NAME, SECTIONS, Key, Section

# Estimated peak bytes per water-grid cell once the water solver runs: the state (velocities, φ,
# pressures, marker particles), the scratch it keeps and a substep's temporaries: bench_water_step's
# memory figure (the peak over a reseeding cycle) of a half-full 128³ tank, with a margin for what the
# figure does not see (allocator slack, the bubbles, export buffers). The surface's share falls with
# resolution, so smaller grids, where the guard does not bind, need more per cell;
# tests/water/test_solver.py checks the 128³ peak against it.
BYTES_PER_CELL = 190
# The same with water.surface = "flip": the particles that carry the water (8 a water cell, 62 B each:
# position, velocity, sort slot) on top of the grid's share; measured on a half-full 64³ tank, 167 B/cell
# at the substep's peak and 248 B/cell of particles.
BYTES_PER_CELL_FLIP = 430


def bytes_per_cell(cfg: dict) -> int:
    """The water grid's estimated peak bytes per cell for this shot's surface method."""
    return BYTES_PER_CELL_FLIP if cfg.get("water", {}).get("surface") == "flip" else BYTES_PER_CELL

# solver.cfl and solver.force_cfl when the shot gives none, by bubbles.pressure: the implicit pressure is
# stable at one particle diameter a substep with the force limit read from the explicit terms only; the
# paper's explicit eq. (3) rings up past these and needs a quarter of them.
STEP_DEFAULTS = {"implicit": {"cfl": 2.0, "force_cfl": 1.0}, "paper": {"cfl": 0.5, "force_cfl": 0.25}}


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(key: Key, value: Any) -> tuple[Any, str | None]:
    """Return (normalised value, problem or None)."""
    t = key.type
    if value is None:
        if key.optional:
            return None, None
        return None, "is required"
    if t == "float":
        if not _is_number(value):
            return value, "must be a number"
        value = float(value)
        if not math.isfinite(value):
            return value, "must be finite"
    elif t == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            return value, "must be an integer"
    elif t == "bool":
        if not isinstance(value, bool):
            return value, "must be true or false"
    elif t in ("str", "path"):
        if not isinstance(value, str):
            return value, "must be a string"
        if t == "path" and not value:
            return value, "must not be empty"
    elif t == "vec3":
        if not (isinstance(value, list) and len(value) == 3 and all(_is_number(c) for c in value)):
            return value, "must be three numbers [x, y, z]"
        value = [float(c) for c in value]
        if not all(math.isfinite(c) for c in value):
            return value, "must be finite"
    elif t == "vec3s":
        if not (isinstance(value, list) and all(isinstance(p, list) and len(p) == 3 and all(_is_number(c) for c in p)
                                                for p in value)):
            return value, "must be a list of [x, y, z] points"
        value = [[float(c) for c in p] for p in value]
    elif t == "vec4s":
        if not (isinstance(value, list) and all(isinstance(p, list) and len(p) == 4 and all(_is_number(c) for c in p)
                                                for p in value)):
            return value, "must be a list of [x, y, z, radius] entries"
        value = [[float(c) for c in p] for p in value]
        if any(p[3] <= 0 for p in value):
            return value, "each radius must be > 0"
    elif t == "paths":
        if not (isinstance(value, list) and all(isinstance(p, str) and p for p in value)):
            return value, "must be a list of file paths"
    elif t == "boxes":
        ok = isinstance(value, list) and all(
            isinstance(b, list) and len(b) == 2 and all(isinstance(c, list) and len(c) == 3 and
                                                        all(_is_number(x) for x in c) for c in b) for b in value)
        if not ok:
            return value, "must be a list of boxes [[xmin, ymin, zmin], [xmax, ymax, zmax]]"
        value = [[[float(x) for x in c] for c in b] for b in value]
        for b in value:
            if any(lo >= hi for lo, hi in zip(*b)):
                return value, "each box's minimum corner must be below its maximum corner"
    elif t in ("vec3_keys", "float_keys"):
        return _check_keys(t, value)
    elif t == "strs":
        if not (isinstance(value, list) and all(isinstance(s, str) for s in value)):
            return value, "must be a list of strings"
        if key.choices:
            bad = [s for s in value if s not in key.choices]
            if bad:
                return value, f"has unknown entries {bad}; choose from {', '.join(key.choices)}"
        return value, None
    if key.choices and value not in key.choices:
        return value, f"must be one of {', '.join(repr(c) for c in key.choices)}"
    if _is_number(value):
        if key.lo is not None and (value < key.lo or (key.lo_open and value == key.lo)):
            return value, f"must be {'>' if key.lo_open else '≥'} {key.lo:g}"
        if key.hi is not None and (value > key.hi or (key.hi_open and value == key.hi)):
            return value, f"must be {'<' if key.hi_open else '≤'} {key.hi:g}"
    return value, None


def _check_keys(t: str, value: Any) -> tuple[Any, str | None]:
    """A constant (three numbers, or one) or keyframes [[frame, value], ...] with increasing frames."""
    vec = t == "vec3_keys"

    def one(v):
        if vec:
            ok = isinstance(v, list) and len(v) == 3 and all(_is_number(c) and math.isfinite(c) for c in v)
            return [float(c) for c in v] if ok else None
        return float(v) if _is_number(v) and math.isfinite(v) else None

    const = one(value)
    if const is not None:
        return const, None
    what = "[x, y, z]" if vec else "a number"
    if not (isinstance(value, list) and value and all(isinstance(k, list) and len(k) == 2 for k in value)):
        return value, f"must be {what} or keyframes [[frame, {what}], ...]"
    keys = []
    for frame, v in value:
        if not _is_number(frame) or not math.isfinite(frame) or one(v) is None:
            return value, f"each keyframe must be [frame, {what}] with finite numbers"
        keys.append([float(frame), one(v)])
    if any(b[0] <= a[0] for a, b in zip(keys, keys[1:])):
        return value, "keyframes must be in strictly increasing frame order"
    return keys, None


def _did_you_mean(name: str, options) -> str:
    close = difflib.get_close_matches(name, list(options), n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ""


def _validate_table(sec: Section, where: str, table: dict, problems: list[str], bad: set[str]) -> dict:
    """The table's values with defaults filled in; the ``where.key`` of each value that failed goes into ``bad``."""
    out = {}
    for name, value in table.items():
        if name not in sec.by_name:
            problems.append(f"{where}.{name}: unknown key{_did_you_mean(name, sec.by_name)} (got {_show(value)})")
    for key in sec.keys:
        if key.name in table:
            value, problem = _check_value(key, table[key.name])
            if problem:
                problems.append(f"{where}.{key.name}: {problem} (got {_show(table[key.name])})")
                bad.add(f"{where}.{key.name}")
            out[key.name] = value
        elif key.default is REQUIRED:
            problems.append(f"{where}.{key.name}: is required (got nothing)")
            bad.add(f"{where}.{key.name}")
            out[key.name] = None
        else:
            d = key.default
            out[key.name] = list(d) if isinstance(d, list) else d
    return out


def validate_document(doc: dict, shot_dir: Path) -> tuple[dict, list[str]]:
    """Fill defaults, check types and ranges and the relations between keys.

    Returns the resolved configuration (paths absolute) and the list of problems (without the file
    prefix, which the caller adds). Every problem is reported in one pass: a relation between keys is
    checked whenever the values it reads passed their own checks.
    """
    problems: list[str] = []
    bad: set[str] = set()
    cfg: dict[str, Any] = {}
    for name, value in doc.items():
        if name not in SECTION_BY_NAME:
            problems.append(f"{name}: unknown section{_did_you_mean(name, SECTION_BY_NAME)}")
    for sec in SECTIONS:
        raw = doc.get(sec.name, [] if sec.array else {})
        if sec.array:
            if not isinstance(raw, list):
                problems.append(f"{sec.name}: must be an array of tables, written [[{sec.name}]]")
                raw = []
            tables = []
            for i, t in enumerate(raw):
                where = f"{sec.name}[{i}]"
                if not isinstance(t, dict):
                    problems.append(f"{where}: must be a table, written [[{sec.name}]] (got {_show(t)})")
                    bad.add(where)  # its defaults stand in, and no relation reads them
                    t = {}
                tables.append(_validate_table(sec, where, t, [] if where in bad else problems, bad))
            cfg[sec.name] = tables
        else:
            if not isinstance(raw, dict):
                problems.append(f"{sec.name}: must be a table, written [{sec.name}]")
                raw = {}
            cfg[sec.name] = _validate_table(sec, sec.name, raw, problems, bad)
    _fill_step_defaults(cfg)
    _check_relations(cfg, shot_dir, problems, bad)
    return cfg, problems


def _fill_step_defaults(cfg: dict) -> None:
    """bubbles.pressure (implicit, or paper with the paper's bubble shape), then solver.cfl and
    solver.force_cfl from STEP_DEFAULTS, where the shot left them out."""
    b = cfg["bubbles"]
    if b["pressure"] is None:
        b["pressure"] = "paper" if b["shape"] == "paper" else "implicit"
    mode = b["pressure"]
    defaults = STEP_DEFAULTS[mode if mode in tuple(STEP_DEFAULTS) else "implicit"]  # a bad one is reported
    for key, value in defaults.items():
        if cfg["solver"][key] is None:
            cfg["solver"][key] = value


def _inside(p, lo, hi) -> bool:
    return all(a <= x <= b for x, a, b in zip(p, lo, hi))


def _resolve(shot_dir: Path, value: str) -> str:
    p = Path(value).expanduser()
    return str(p if p.is_absolute() else (shot_dir / p).resolve())


def _closed_mesh_problem(path: str) -> str | None:
    """Why ``path`` is not a closed triangle mesh, or None (trimesh is imported only for shots with meshes)."""
    from ..geometry.meshes import file_mesh_problem

    return file_mesh_problem(path)


def _check_target(where: str, t: dict, shot_dir: Path, lo, hi, problems: list[str]) -> None:
    """Shape, font, keyframes and placement of one [[targets]] table."""
    if (t["mesh"] is None) == (t["text"] is None):
        problems.append(f"{where}.mesh: give exactly one of mesh or text (got mesh={t['mesh']!r}, "
                        f"text={t['text']!r})")
        return
    for key in ("scale",):
        vals = t[key] if isinstance(t[key], list) else [[0, t[key]]]
        if any(v <= 0 for _, v in vals):
            problems.append(f"{where}.{key}: must be > 0 (got {_show(t[key])})")
            return
    mesh = None
    if t["mesh"] is not None:
        t["mesh"] = _resolve(shot_dir, t["mesh"])
        why = _closed_mesh_problem(t["mesh"])
        if why:
            problems.append(f"{where}.mesh: {why} (got {t['mesh']})")
            return
        from ..geometry.meshes import load_mesh

        mesh = load_mesh(t["mesh"])
    else:
        from ..geometry import text as gtext

        if not t["text"].strip():
            problems.append(f"{where}.text: must hold at least one visible character (got {t['text']!r})")
            return
        t["font"] = _resolve(shot_dir, t["font"]) if t["font"] is not None else gtext.default_font()
        why = gtext.validate_font(t["font"])
        if why:
            problems.append(f"{where}.font: {why} (got {t['font']})")
            return
        try:
            mesh = gtext.text_mesh(t["text"], t["font"], t["text_height"], t["text_depth"])
        except ValueError as err:
            problems.append(f"{where}.text: {err} (got {t['text']!r})")
            return
    from ..geometry.placement import Animation, placed_bounds

    for frame, a, b in placed_bounds(mesh.bounds, Animation.from_spec(t)):
        if not (_inside(a, lo, hi) and _inside(b, lo, hi)):
            at = "" if frame == 0.0 and not isinstance(t["position"][0], list) else f" at frame {frame:g}"
            problems.append(f"{where}.position: the placed target{at} spans {np.round(a, 4).tolist()}.."
                            f"{np.round(b, 4).tolist()}, outside the domain {lo}..{hi}")
            return


def _check_curve(where: str, c: dict, lo, hi, problems: list[str]) -> None:
    """Points of one [[curves]] table: two or more, finite, no two in a row the same, inside the domain."""
    pts = c["points"]
    if pts is None:
        return
    if len(pts) < 2:
        problems.append(f"{where}.points: needs at least two points (got {len(pts)})")
        return
    p = np.asarray(pts, float)
    if not np.isfinite(p).all():
        problems.append(f"{where}.points: must be finite (got {_show(pts)})")
        return
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]) if c["closed"] else p, axis=0), axis=1)
    if (seg <= 1e-9 * max(1.0, float(np.abs(p).max()))).any():
        k = int(np.argmax(seg <= 1e-9 * max(1.0, float(np.abs(p).max()))))
        problems.append(f"{where}.points: points {k} and {(k + 1) % len(p)} coincide (got {_show(pts[k])})")
    elif c["closed"] and len(p) < 3:
        problems.append(f"{where}.closed: a closed curve needs at least three points (got {len(p)})")
    out = [] if lo is None else [k for k, q in enumerate(pts) if not _inside(q, lo, hi)]
    if out:
        problems.append(f"{where}.points: point {out[0]} lies outside the domain {lo}..{hi} (got {_show(pts[out[0]])})")


def _check_emitter_load(cfg: dict, ok, problems: list[str]) -> None:
    """Bubbles that fit the domain, mesh emitters inside it, and what the emitters will make: particles
    per bubble below bubbles.max_particles_per_bubble, and all of them (with the water grid) within
    domain.memory_limit_gb (estimates: bubblebatch.shot.estimate)."""
    dom, bub = cfg["domain"], cfg["bubbles"]
    lo, hi = dom["min"], dom["max"]
    side = min(b - a for a, b in zip(lo, hi))
    sizes_ok = ok("bubbles.particle_radius", "bubbles.min_particles", "bubbles.max_particles_per_bubble")
    total, biggest = 0, None
    for i, e in enumerate(cfg["emitters"]):
        where = f"emitters[{i}]"
        if not ok(where, f"{where}.size", f"{where}.diameter_mm", f"{where}.diameter_max_mm", f"{where}.rate",
                  f"{where}.frame_start", f"{where}.frame_end", "shot.fps"):
            continue
        if e["type"] == "mesh" and e["mesh"] and Path(e["mesh"]).is_file() and ok(f"{where}.mesh", f"{where}.type"):
            from ..geometry.meshes import file_mesh_problem, load_mesh

            if file_mesh_problem(e["mesh"]) is None:
                a, b = (np.asarray(v, float) for v in load_mesh(e["mesh"]).bounds)
                if not (_inside(a, lo, hi) and _inside(b, lo, hi)):
                    problems.append(f"{where}.mesh: the mesh spans {np.round(a, 4).tolist()}..{np.round(b, 4).tolist()}"
                                    f", outside the domain {lo}..{hi} (got {e['mesh']})")
        d_mm, key = estimate.largest_diameter_mm(e)
        if d_mm * 1e-3 > side:
            problems.append(f"{where}.{key}: a {d_mm:g} mm bubble is larger than the domain, whose smallest side "
                            f"is {side * 1e3:g} mm (got {d_mm:g})")
            continue
        if not sizes_ok:
            continue
        n = estimate.particles_per_bubble(d_mm * 1e-3, bub["particle_radius"], bub["min_particles"])
        if n > bub["max_particles_per_bubble"]:
            problems.append(f"{where}.{key}: a {d_mm:g} mm bubble packs about {n:,} particles of radius "
                            f"{bub['particle_radius'] * 1e3:g} mm, above bubbles.max_particles_per_bubble = "
                            f"{bub['max_particles_per_bubble']:,} (got {d_mm:g})")
            continue
        m = estimate.emitted_particles(cfg, e)
        total += m
        if m and (biggest is None or m > biggest[1]):
            biggest = (i, m)
    if biggest is None or not ok("domain.voxel_size", "domain.memory_limit_gb"):
        return
    cells = math.prod(max(1, math.ceil((b - a) / dom["voxel_size"])) for a, b in zip(lo, hi))
    grid_gb = cells * bytes_per_cell(cfg) / 2**30
    need_gb = grid_gb + total * estimate.BYTES_PER_PARTICLE / 2**30
    if need_gb > dom["memory_limit_gb"] and grid_gb <= dom["memory_limit_gb"]:
        i, _ = biggest
        e = cfg["emitters"][i]
        problems.append(f"emitters[{i}].rate: the emitters would make about {total:,} particles over frames "
                        f"{cfg['shot']['frame_start'] + 1}-{cfg['shot']['frame_end']}, about {need_gb:.3g} GiB with "
                        f"the water grid, above domain.memory_limit_gb = {dom['memory_limit_gb']:g} "
                        f"(got {e['rate']:g})")


def _check_relations(cfg: dict, shot_dir: Path, problems: list[str], bad: set[str]) -> None:
    """The checks between keys; each runs only when the values it reads passed their own checks (``bad``
    holds the ``section.key`` of those that did not, or a whole ``section[i]``)."""
    import re

    def ok(*keys: str) -> bool:
        return not any(k in bad or k.split(".")[0] in bad for k in keys)

    def table_ok(where: str) -> bool:
        return where not in bad and not any(k.startswith(where + ".") for k in bad)

    shot, dom = cfg["shot"], cfg["domain"]
    if ok("shot.name") and not re.fullmatch(r"[A-Za-z0-9_-]+", shot["name"]):
        problems.append(f"shot.name: may hold only letters, digits, '_' and '-' (got {_show(shot['name'])})")
    frames_ok = ok("shot.frame_start", "shot.frame_end")
    if frames_ok and shot["frame_end"] < shot["frame_start"]:
        problems.append(f"shot.frame_end: must be ≥ shot.frame_start = {shot['frame_start']} "
                        f"(got {shot['frame_end']})")
    lo, hi = dom["min"], dom["max"]
    box_ok = ok("domain.min", "domain.max")
    if box_ok and any(a >= b for a, b in zip(lo, hi)):
        problems.append(f"domain.max: must be above domain.min in every axis (got {hi} vs {lo})")
        box_ok = False
    if box_ok and ok("domain.voxel_size", "domain.memory_limit_gb"):
        cells = math.prod(max(1, math.ceil((b - a) / dom["voxel_size"])) for a, b in zip(lo, hi))
        need_gb = cells * bytes_per_cell(cfg) / 2**30
        if need_gb > dom["memory_limit_gb"]:
            problems.append(f"domain.voxel_size: the grid would need about {need_gb:.1f} GiB ({cells:,} cells), "
                            f"above domain.memory_limit_gb = {dom['memory_limit_gb']:g} (got {dom['voxel_size']:g})")
    w = cfg["water"]
    if box_ok and ok("domain.up_axis", "water.fill_level") and w["fill_level"] is not None:
        up = "xyz".index(dom["up_axis"])
        if not lo[up] <= w["fill_level"] <= hi[up]:
            problems.append(f"water.fill_level: must lie inside the domain along {dom['up_axis']}, "
                            f"{lo[up]:g}..{hi[up]:g} (got {w['fill_level']:g})")
    if ok("water.air_density", "water.density") and w["air_density"] >= w["density"]:
        problems.append(f"water.air_density: must be below water.density = {w['density']:g} "
                        f"(got {w['air_density']:g})")
    shapes = ("fill_level", "boxes", "spheres", "meshes")
    if ok(*(f"water.{k}" for k in shapes), "water.dynamics", "bubbles.two_way", "emitters") and not (
            w["fill_level"] is not None or w["boxes"] or w["spheres"] or w["meshes"]):
        emitting = any(isinstance(e.get("rate"), float) and e["rate"] > 0 for e in cfg["emitters"])
        if w["dynamics"] == "on":
            problems.append("water.dynamics: the grid solve needs water: give water.fill_level, boxes, spheres "
                            "or meshes (got 'on')")
        elif w["dynamics"] == "auto" and cfg["bubbles"]["two_way"] and emitting:
            problems.append("bubbles.two_way: the grid water it couples the bubbles to needs water: give "
                            "water.fill_level, boxes, spheres or meshes, or water.dynamics = \"off\" (got true)")
    for key in ("meshes", "colliders"):
        if not ok(f"water.{key}"):
            continue
        for i, m in enumerate(w[key]):
            w[key][i] = _resolve(shot_dir, m)
            why = _closed_mesh_problem(w[key][i])
            if why:
                problems.append(f"water.{key}[{i}]: {why} (got {w[key][i]})")
    if box_ok and ok("water.boxes"):
        for i, b in enumerate(w["boxes"]):
            if not (_inside(b[0], lo, hi) and _inside(b[1], lo, hi)):
                problems.append(f"water.boxes[{i}]: must lie inside the domain {lo}..{hi} (got {b})")

    def frame_window(where: str, t: dict):
        keys = [k for k in ("frame_start", "frame_end") if t[k] is not None and ok(f"{where}.{k}")]
        for k in keys:
            if frames_ok and not shot["frame_start"] <= t[k] <= shot["frame_end"] + 1_000_000:
                problems.append(f"{where}.{k}: must be ≥ shot.frame_start = {shot['frame_start']} (got {t[k]})")
        if len(keys) == 2 and t["frame_end"] < t["frame_start"]:
            problems.append(f"{where}.frame_end: must be ≥ {where}.frame_start (got {t['frame_end']})")

    def mesh_file(where: str, t: dict):
        if t["mesh"] is not None and ok(f"{where}.mesh"):
            t["mesh"] = _resolve(shot_dir, t["mesh"])
            if not Path(t["mesh"]).is_file():
                problems.append(f"{where}.mesh: file not found (got {t['mesh']})")

    for i, e in enumerate(cfg["emitters"]):
        where = f"emitters[{i}]"
        if not ok(where):
            continue
        if not e["name"] and ok(f"{where}.name"):
            e["name"] = f"emitter{i}"
        frame_window(where, e)
        kind = e["type"] if ok(f"{where}.type") else None
        if kind in ("point", "sphere") and ok(f"{where}.position"):
            if e["position"] is None:
                problems.append(f"{where}.position: is required for a {kind} emitter (got nothing)")
            elif box_ok and not _inside(e["position"], lo, hi):
                problems.append(f"{where}.position: emitter lies outside the domain {lo}..{hi} (got {e['position']})")
            elif box_ok and kind == "sphere" and ok(f"{where}.radius") and not (
                    _inside([c - e["radius"] for c in e["position"]], lo, hi)
                    and _inside([c + e["radius"] for c in e["position"]], lo, hi)):
                problems.append(f"{where}.radius: sphere emitter reaches outside the domain (got {e['radius']:g})")
        elif kind == "box" and ok(f"{where}.min", f"{where}.max"):
            if e["min"] is None or e["max"] is None:
                problems.append(f"{where}.min: a box emitter needs min and max (got {e['min']}, {e['max']})")
            elif any(a >= b for a, b in zip(e["min"], e["max"])):
                problems.append(f"{where}.max: must be above {where}.min in every axis (got {e['max']})")
            elif box_ok and not (_inside(e["min"], lo, hi) and _inside(e["max"], lo, hi)):
                problems.append(f"{where}.min: box emitter lies outside the domain {lo}..{hi} "
                                f"(got {e['min']}..{e['max']})")
        elif kind == "mesh" and ok(f"{where}.mesh") and e["mesh"] is None:
            problems.append(f"{where}.mesh: is required for a mesh emitter (got nothing)")
        mesh_file(where, e)
        if (ok(f"{where}.size", f"{where}.diameter_min_mm", f"{where}.diameter_max_mm") and e["size"] != "fixed"
                and e["diameter_max_mm"] < e["diameter_min_mm"]):
            problems.append(f"{where}.diameter_max_mm: must be ≥ diameter_min_mm = {e['diameter_min_mm']:g} "
                            f"(got {e['diameter_max_mm']:g})")
    if box_ok and frames_ok:
        _check_emitter_load(cfg, ok, problems)
    for i, t in enumerate(cfg["targets"]):
        where = f"targets[{i}]"
        if not ok(where):
            continue
        if not t["name"] and ok(f"{where}.name"):
            t["name"] = f"target{i}"
        frame_window(where, t)
        if box_ok and table_ok(where):  # the shape, font and placement checks read most of its keys
            _check_target(where, t, shot_dir, lo, hi, problems)
    for i, c in enumerate(cfg["curves"]):
        where = f"curves[{i}]"
        if not ok(where):
            continue
        if not c["name"] and ok(f"{where}.name"):
            c["name"] = f"curve{i}"
        frame_window(where, c)
        if table_ok(where):
            _check_curve(where, c, lo if box_ok else None, hi, problems)
    out = cfg["output"]
    if ok("output.dir", "shot.name"):
        out["dir"] = _resolve(shot_dir, out["dir"] if out["dir"] is not None else f"runs/{shot['name']}")
    if out["voxel_size"] is None and ok("bubbles.particle_radius"):
        out["voxel_size"] = cfg["bubbles"]["particle_radius"] / 1.5
