"""What a run writes as each frame finishes: the frame cache, then the shot's exports."""

from __future__ import annotations

from pathlib import Path

from ..io.cache import FrameData, cache_path, write_frame
from ..export.frame import export_frame, export_paths, formats_for
from ..io import manifest
from ..model.stage import GridSource
from ..model.state import SimState


def frame_meta(cfg: dict) -> dict:
    return {"shot": cfg["shot"]["name"], "fps": cfg["shot"]["fps"], "up_axis": cfg["domain"]["up_axis"],
            "domain_min": cfg["domain"]["min"], "domain_max": cfg["domain"]["max"],
            "particle_radius": cfg["bubbles"]["particle_radius"]}


class FrameWriter:
    def __init__(self, shot, run_dir: Path, stages=()):
        self.cfg = shot.cfg
        self.run_dir = Path(run_dir)
        self.meta = frame_meta(self.cfg)
        self.formats = formats_for(self.cfg["output"])
        self.grid_sources = [s for s in stages if isinstance(s, GridSource)]

    def write(self, state: SimState) -> None:
        out = self.cfg["output"]
        grids, meta = {}, dict(self.meta)
        for s in self.grid_sources:
            g, m = s.frame_grids()
            grids.update(g)
            meta.update(m)
        data = FrameData(state.clock.frame, state.clock.time, state.particles.copy(), grids, meta)
        paths = export_paths(self.run_dir, self.meta["shot"], data.frame)
        manifest.record(self.run_dir, [cache_path(self.run_dir, self.meta["shot"], data.frame)]
                        + [paths[f] for f in self.formats])
        write_frame(cache_path(self.run_dir, self.meta["shot"], data.frame), data, out["compression"])
        if self.formats:
            export_frame(data, self.run_dir, self.formats, grids=out["grids"], voxel_size=out["voxel_size"],
                         out_up=out["up_axis"], surface_method=out["surface_method"])
