"""Turn one frame's cache into the shot's exports: VDB grids and particle caches (USD, PLY).

Used by `simulate` as each frame finishes and by `export`, which rebuilds frames from their caches as
tasks of the fan-out (`bubblebatch.fanout`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..io.cache import FrameData, read_frame

FORMATS = ("vdb", "usd", "ply")


def export_paths(run_dir: Path, shot_name: str, frame: int) -> dict[str, Path]:
    run_dir = Path(run_dir)
    return {"vdb": run_dir / "vdb" / f"{shot_name}.{frame:04d}.vdb",
            "usd": run_dir / "particles" / f"{shot_name}.{frame:04d}.usdc",
            "ply": run_dir / "particles" / f"{shot_name}.{frame:04d}.ply"}


def formats_for(cfg_output: dict) -> list[str]:
    return (["vdb"] if cfg_output["grids"] else []) + list(cfg_output["particles"])


def surface_radius(volume: np.ndarray) -> np.ndarray:
    """Radius of the sphere with a particle's rest volume: the blobs of a packed bubble then add up to it."""
    return np.cbrt(3.0 * volume / (4.0 * math.pi))


def export_frame(data: FrameData, run_dir: Path, formats, *, grids, voxel_size: float, out_up: str,
                 surface_method: str = "zhu_bridson") -> list[Path]:
    """Write the requested formats for one frame; returns the paths written."""
    from ..export import levelset, ply, usd, vdb  # the writers' imports cost only runs that export

    meta = data.meta
    paths = export_paths(run_dir, meta["shot"], data.frame)
    p = data.particles
    written = []
    if "vdb" in formats:
        bubbles = None
        if "bubbles" in grids:
            bubbles = levelset.particle_level_set(p.x, surface_radius(p.volume), voxel_size,
                                                    bubble_ids=p.bubble, method=surface_method)
        g = data.grids
        surface = (g["phi"], np.asarray(meta["grid_origin"]), meta["grid_dx"]) if "surface" in grids and "phi" in g \
            else None
        vel = (g["cell_velocity"], np.asarray(meta["grid_origin"]), meta["grid_dx"]) \
            if "vel" in grids and "cell_velocity" in g else None
        paths["vdb"].parent.mkdir(parents=True, exist_ok=True)
        vdb.write_frame_vdb(paths["vdb"], bubbles=bubbles, surface=surface, vel=vel,
                            metadata={"shot": meta["shot"], "frame": data.frame, "fps": meta["fps"],
                                      "time": data.time, "bubblebatch_version": __version__},
                            src_up=meta["up_axis"], dst_up=out_up)
        written.append(paths["vdb"])
    attrs = dict(positions=p.x, velocities=p.v, radii=surface_radius(p.volume), ids=p.pid, bubble_ids=p.bubble,
                 ages=data.time - p.birth, fps=meta["fps"], frame=data.frame, shot_name=meta["shot"],
                 src_up=meta["up_axis"], dst_up=out_up)
    if "usd" in formats:
        paths["usd"].parent.mkdir(parents=True, exist_ok=True)
        usd.write_points_usd(paths["usd"], **attrs)
        written.append(paths["usd"])
    if "ply" in formats:
        paths["ply"].parent.mkdir(parents=True, exist_ok=True)
        ply.write_points_ply(paths["ply"], **attrs)
        written.append(paths["ply"])
    return written


@dataclass(frozen=True)
class ExportJob:
    """One frame of `export`: its cache file, the run folder, what to write and with how many Numba
    threads (None: the process default)."""

    cache_file: str
    run_dir: str
    formats: tuple[str, ...]
    grids: tuple[str, ...]
    voxel_size: float
    up: str
    surface_method: str
    threads: int | None = None


def export_cached_frame(job: ExportJob) -> list[str]:
    """Write one frame's exports from its cache (a fan-out task); returns the paths written."""
    if job.threads is not None:
        from ..jit import set_threads

        set_threads(job.threads)
    return [str(p) for p in export_frame(read_frame(Path(job.cache_file)), Path(job.run_dir), job.formats,
                                         grids=job.grids, voxel_size=job.voxel_size, out_up=job.up,
                                         surface_method=job.surface_method)]
