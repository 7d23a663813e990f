"""Static colliders: closed meshes that the water flows around and the bubbles slide along.

The shot's ``water.colliders`` become one signed distance φ_s on the cell centres of the domain grid
(m, negative inside; the union of the meshes, each from OpenVDB's mesh-to-level-set through
``geometry.shapes.mesh_sdf``, exact within three cells of the surface). The water solver takes the
cells with φ_s < 0 as solid (zero normal velocity on their faces, Neumann pressure), and the initial
water is cut by them. Bubble particles that come within their radius of a collider are put back on
its surface and lose the velocity into it (``bubbles.collide``), so they slide along it.

The field is rebuilt from the meshes whenever a run starts or resumes: it is static, so it is not in
the checkpoint (the water solver keeps its own solid mask there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Colliders:
    phi: np.ndarray        # (nx, ny, nz) signed distance (m, negative inside), cell centres
    origin: np.ndarray     # world position of the grid's corner (m)
    dx: float              # cell edge (m)

    @classmethod
    def from_shot(cls, cfg: dict) -> Colliders | None:
        """The shot's colliders on its domain grid, or None when it has none."""
        paths = cfg["water"].get("colliders", [])
        if not paths:
            return None
        from ..geometry.shapes import grid_shape, mesh_sdf

        d = cfg["domain"]
        shape = grid_shape(d["min"], d["max"], d["voxel_size"])
        origin = np.asarray(d["min"], np.float64)
        phi = mesh_sdf(paths[0], shape, origin, d["voxel_size"])
        for p in paths[1:]:
            phi = np.minimum(phi, mesh_sdf(p, shape, origin, d["voxel_size"]))
        return cls(np.ascontiguousarray(phi), origin, float(d["voxel_size"]))

    def solid_cells(self) -> np.ndarray:
        """(nx, ny, nz) bool: the cells whose centres lie inside a collider."""
        return self.phi < 0.0

    def cut_water(self, phi_water: np.ndarray) -> np.ndarray:
        """The water's signed distance with the colliders taken out of it (CSG difference)."""
        return np.ascontiguousarray(np.maximum(phi_water, -self.phi))
