"""What a preview draws, in the shot's coordinates (m): views, frame choice, water, targets and curves.

Everything here reads the run folder (frame caches, the run's shot); nothing is simulated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import UserError

VIEWS = ("front", "side", "top")
# view -> (horizontal axis, vertical axis, flip horizontal, flip vertical), per up axis; depth is the third
# axis. Front looks along -z (y up) or +y (z up); side looks along -x; top looks down the up axis.
_AXES = {"y": {"front": (0, 1, False, False), "side": (2, 1, True, False), "top": (0, 2, False, True)},
         "z": {"front": (0, 2, False, False), "side": (1, 2, False, False), "top": (0, 1, False, False)}}


@dataclass(frozen=True)
class View:
    name: str
    h: int          # world axis drawn left to right
    v: int          # world axis drawn bottom to top
    depth: int      # world axis along the line of sight
    flip_h: bool
    flip_v: bool
    toward: int     # +1: the eye is on the + side of the depth axis (nearer = larger coordinate), -1 the - side


def view(name: str, up_axis: str) -> View:
    h, v, fh, fv = _AXES[up_axis][name]
    return View(name, h, v, 3 - h - v, fh, fv, -1 if (up_axis, name) == ("z", "front") else 1)


def parse_views(text: str | None) -> list[str]:
    names = [s.strip() for s in (text or "front").split(",") if s.strip()]
    bad = [n for n in names if n not in VIEWS]
    if bad or not names:
        raise UserError(f"--view: unknown view(s) {', '.join(bad) or '(none)'}; choose from {', '.join(VIEWS)}")
    return names


def parse_frame_spec(text: str | None) -> tuple[int | None, int | None, int | None]:
    """'A:B:STEP' (each part optional, 'A:B' too) -> (A, B, STEP)."""
    if text is None:
        return None, None, None
    parts = text.split(":")
    try:
        if not 1 <= len(parts) <= 3:
            raise ValueError
        nums = [int(p) if p.strip() else None for p in parts] + [None] * (3 - len(parts))
        if len(parts) == 1:
            nums[1] = nums[0]
    except ValueError:
        raise UserError(f"--frames: expected A:B:STEP, A:B or one frame (got {text!r})") from None
    a, b, step = nums
    if step is not None and step < 1:
        raise UserError(f"--frames: STEP must be ≥ 1 (got {text!r})")
    if a is not None and b is not None and b < a:
        raise UserError(f"--frames: B must be ≥ A (got {text!r})")
    return a, b, step


def choose_frames(have: list[int], spec: str | None, default_count: int = 12) -> list[int]:
    """Frames to draw: those of ``A:B:STEP`` (all must be cached), or up to ``default_count`` cached frames
    spread evenly from the first to the last."""
    if not have:
        return []
    a, b, step = parse_frame_spec(spec)
    if spec is None:
        if len(have) <= default_count:
            return list(have)
        idx = np.unique(np.round(np.linspace(0, len(have) - 1, default_count)).astype(int))
        return [have[i] for i in idx]
    lo = have[0] if a is None else a
    hi = have[-1] if b is None else b
    wanted = list(range(lo, hi + 1, step or 1))
    missing = [f for f in wanted if f not in set(have)]
    if missing:
        shown = ", ".join(map(str, missing[:5])) + (" ..." if len(missing) > 5 else "")
        raise UserError(f"--frames: frame(s) {shown} not cached (cached: {have[0]}-{have[-1]})")
    return wanted


@dataclass
class Scene:
    """The static parts of a run's pictures."""

    domain_min: np.ndarray
    domain_max: np.ndarray
    up_axis: str
    fill_level: float | None
    # (triangles (n, 3, 3) in the target's own coordinates, its table, frame_start or None, frame_end or None)
    targets: list[tuple[np.ndarray, dict, int | None, int | None]] = field(default_factory=list)
    # (polyline points (n, 3), frame_start, frame_end)
    curves: list[tuple[np.ndarray, int | None, int | None]] = field(default_factory=list)


def mesh_triangles(mesh_path: str) -> np.ndarray:
    """A mesh file's triangles (n, 3, 3), in its own coordinates."""
    import trimesh

    return np.asarray(trimesh.load(mesh_path, force="mesh").triangles, float)


def placed(tris: np.ndarray, target: dict, frame: int) -> np.ndarray:
    """A target's triangles in the world at ``frame``: position + scale R x, keyframes evaluated."""
    from ..geometry.placement import Animation

    return Animation.from_spec(target).at(frame).to_world(tris.reshape(-1, 3)).reshape(tris.shape)


def scene_of(cfg: dict) -> Scene:
    """The scene of a resolved shot configuration: its box, water level, targets (meshes and text) and curves."""
    dom = cfg["domain"]
    sc = Scene(np.asarray(dom["min"], float), np.asarray(dom["max"], float), dom["up_axis"],
               cfg["water"]["fill_level"])
    for t in cfg.get("targets", []):
        if t.get("mesh"):
            try:
                tris = mesh_triangles(t["mesh"])
            except (OSError, ValueError) as err:
                raise UserError(f"{t['mesh']}: cannot read the target mesh ({err})") from None
            sc.targets.append((tris, t, t.get("frame_start"), t.get("frame_end")))
        elif t.get("text"):
            from ..geometry.text import text_mesh

            tris = np.asarray(text_mesh(t["text"], t.get("font"), t["text_height"], t["text_depth"]).triangles, float)
            sc.targets.append((tris, t, t.get("frame_start"), t.get("frame_end")))
    for c in cfg.get("curves", []):
        if c.get("points"):
            pts = np.asarray(c["points"], float)
            if c.get("closed"):
                pts = np.concatenate([pts, pts[:1]])  # a loop back to the first point
            sc.curves.append((pts, c.get("frame_start"), c.get("frame_end")))
    return sc


def active(frame: int, start: int | None, end: int | None) -> bool:
    return (start is None or frame >= start) and (end is None or frame <= end)


def water_section(grids: dict, meta: dict, v: View):
    """The moving water's section through the domain's middle across the line of sight: a boolean
    (h, v) mask of cells with φ < 0 and its extent [h0, h1, v0, v1] (m), or None without a water grid."""
    phi = grids.get("phi")
    if phi is None or np.ndim(phi) != 3:
        return None
    phi = np.asarray(phi)
    origin, dx = np.asarray(meta["grid_origin"], float), float(meta["grid_dx"])
    k = phi.shape[v.depth] // 2
    sl = np.take(phi, k, axis=v.depth)
    # np.take drops the depth axis; the remaining two keep their order
    rest = [a for a in range(3) if a != v.depth]
    mask = sl < 0
    if rest.index(v.h) == 1:
        mask = mask.T
    ext = [origin[v.h], origin[v.h] + dx * phi.shape[v.h], origin[v.v], origin[v.v] + dx * phi.shape[v.v]]
    return mask, ext

