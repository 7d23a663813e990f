"""The water stage of a substep: the grid solver (solver.py) inside the run loop.

The stage keeps the solver's arrays as the state's ``water`` entry whenever the run loop is about to
write a checkpoint or a frame (``sync_state``), so a resume starts from exactly what was running.
"""

from __future__ import annotations

import time

import numpy as np

from ..model.colliders import Colliders
from ..model.state import SimState
from .levelset import initial_phi
from .solver import WaterSettings, WaterSolver


def water_settings(cfg: dict) -> WaterSettings:
    d, w, s = cfg["domain"], cfg["water"], cfg["solver"]
    return WaterSettings(
        domain_min=tuple(d["min"]), domain_max=tuple(d["max"]), dx=d["voxel_size"],
        up_axis="xyz".index(d["up_axis"]), open_top=d["open_top"], gravity=w["gravity"], density=w["density"],
        cfl=s["water_cfl"], pressure_tolerance=s["pressure_tolerance"],
        pressure_max_iterations=s["pressure_max_iterations"], advection=w["advection"], surface=w["surface"],
        reseed_interval=w["reseed_interval"], flip_ratio=w["flip_ratio"], flip_density_gain=w["flip_density_gain"],
        volume_gain=w["volume_control"], seed=cfg["shot"]["seed"])


class WaterStage:
    name = "water"

    def __init__(self, cfg: dict, state: SimState, colliders: Colliders | None = None):
        self.settings = water_settings(cfg)
        w = cfg["water"]
        if state.water:
            self.solver = WaterSolver.from_arrays(self.settings, state.water)
        else:
            st = self.settings
            phi = initial_phi(st.shape, st.origin, st.dx, st.up_axis, fill_level=w["fill_level"],
                              boxes=[tuple(map(tuple, b)) for b in w["boxes"]],
                              spheres=[(tuple(s[:3]), s[3]) for s in w["spheres"]], meshes=list(w["meshes"]))
            if colliders is None:
                colliders = Colliders.from_shot(cfg)
            solid = None
            if colliders is not None:
                phi, solid = colliders.cut_water(phi), colliders.solid_cells()
            self.solver = WaterSolver(st, phi, solid=solid)
            self.sync_state(state)
        self._wall = 0.0
        self._iterations: list[int] = []
        self.coupling_source = None  # the bubble stage, when bubbles.two_way: its drag reaction forces the water

    # the bubbles read the water through these (bubblebatch.model.water_field.WaterField)
    def velocity_at(self, points: np.ndarray) -> np.ndarray:
        return self.solver.velocity_at(points)

    def phi_at(self, points: np.ndarray) -> np.ndarray:
        return self.solver.phi_at(points)

    def prepare(self, state: SimState) -> None:
        pass

    def max_dt(self, state: SimState) -> float:
        return self.solver.max_dt()

    def step(self, state: SimState, dt: float) -> None:
        t0 = time.perf_counter()
        if self.coupling_source is not None:
            centres, forces = self.coupling_source.drag_reaction(state)
            self.solver.add_impulses(centres, -forces * dt)
        self.solver.step(dt)
        self._wall += time.perf_counter() - t0
        self._iterations.append(int(self.solver.last_stats(volume=False)["pressure_iterations"]))

    def max_speed(self) -> float:
        """The largest water face speed after the last step (m/s), as its CFL limit saw it."""
        return float(self.solver.last_stats(volume=False)["max_speed"])

    def bulk_speed(self, min_neighbours: int) -> float:
        """The largest face speed of water cells with at least ``min_neighbours`` water neighbours (m/s)."""
        return self.solver.bulk_speed(min_neighbours)

    def finite(self) -> bool:
        s = self.solver
        return bool(np.isfinite(s.phi).all() and all(np.isfinite(a).all() for a in (s.u, s.v, s.w)))

    def sync_state(self, state: SimState) -> None:
        state.water = self.solver.to_arrays()

    def frame_grids(self) -> tuple[dict, dict]:
        """Cell-centred grids for the frame cache and export, with their placement."""
        s = self.settings
        return ({"phi": np.array(self.solver.phi), "cell_velocity": self.solver.cell_velocity()},
                {"grid_origin": list(s.domain_min), "grid_dx": s.dx})

    def frame_stats(self, state: SimState) -> dict:
        st = self.solver.last_stats()
        its = self._iterations
        out = {"water": {"pressure_iterations_max": max(its) if its else 0,
                         "pressure_iterations_mean": float(np.mean(its)) if its else 0.0,
                         "pressure_residual": st["pressure_residual"], "active_tiles": st["active_tiles"],
                         "water_volume": st["water_volume"], "surface_volume": st["surface_volume"],
                         "volume_correction": st["volume_correction"], "volume_outflow": st["volume_outflow"],
                         "volume_target": st["volume_target"], "max_speed": st["max_speed"],
                         "pls_particles": st["pls_particles"]},
               "wall": {"solve": self._wall}}
        self._wall, self._iterations = 0.0, []
        return out
