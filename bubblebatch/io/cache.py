"""Per-frame caches: the particles (and water grids) of each finished frame, from which `export`
rebuilds every output format. ``cache/<shot>.<frame:04d>.h5``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..model.particles import FIELDS, AirParticles
from .atomic import h5_file_atomic

FORMAT = "bubblebatch-frame"


def cache_path(run_dir: Path, shot_name: str, frame: int) -> Path:
    return Path(run_dir) / "cache" / f"{shot_name}.{frame:04d}.h5"


@dataclass
class FrameData:
    frame: int
    time: float
    particles: AirParticles
    grids: dict          # name -> array (water phi, cell velocity), with grid_origin / grid_dx in meta
    meta: dict           # fps, up_axis, shot name, domain, particle radius, ...


def write_frame(path: Path, data: FrameData, compression: str | None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    comp = None if compression in (None, "none") else compression
    with h5_file_atomic(path, durable=False) as f:
        f.attrs["format"] = FORMAT
        f.attrs["frame"] = data.frame
        f.attrs["time"] = data.time
        f.attrs["meta"] = json.dumps(data.meta)
        g = f.create_group("particles")
        for k in FIELDS:
            a = data.particles.arrays[k]
            g.create_dataset(k, data=a, compression=comp if a.size else None)
        gg = f.create_group("grids")
        for k, a in data.grids.items():
            a = np.asarray(a)
            gg.create_dataset(k, data=a, compression=comp if a.ndim and a.size else None)


def read_frame(path: Path) -> FrameData:
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a bubblebatch frame cache")
        particles = AirParticles({k: f["particles"][k][()] for k in FIELDS})
        grids = {k: f["grids"][k][()] for k in f["grids"]}
        return FrameData(int(f.attrs["frame"]), float(f.attrs["time"]), particles, grids,
                         json.loads(f.attrs["meta"]))


def cached_frames(run_dir: Path, shot_name: str) -> list[int]:
    d = Path(run_dir) / "cache"
    if not d.is_dir():
        return []
    out = []
    for p in d.glob(f"{shot_name}.*.h5"):
        tail = p.name[len(shot_name) + 1:-3]
        if tail.isdigit():
            out.append(int(tail))
    return sorted(out)
