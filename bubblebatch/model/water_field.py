"""The water as the bubble stages see it: a velocity and a signed distance (negative in water) at points.

``StillWater`` is water at rest: the same water the grid solver (``bubblebatch.water``) would start
from, that is the union of the shot's flat fill level, boxes, spheres and meshes, less its colliders.
The solver provides the same two methods by trilinear sampling of its MAC grid.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from .colliders import Colliders


class WaterField(Protocol):
    def velocity_at(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) water velocity in m/s at (n, 3) points."""

    def phi_at(self, points: np.ndarray) -> np.ndarray:
        """(n,) signed distance to the water surface in m, negative inside the water."""


def sample_cells(phi: np.ndarray, origin, dx: float, points: np.ndarray) -> np.ndarray:
    """Trilinear samples (n,) of a cell-centred grid ``phi`` at (n, 3) points (m), clamped at its edges."""
    idx = (np.asarray(points, float) - np.asarray(origin, float)) / dx - 0.5
    from scipy.ndimage import map_coordinates

    return map_coordinates(phi, idx.T, order=1, mode="nearest")


def _finite_grid(phi, origin, dx) -> tuple[np.ndarray, np.ndarray, float]:
    """A grid with ±inf (a mesh's far field, which carries only a sign) as ±1 km, so that trilinear
    weights of zero stay zero."""
    phi = np.asarray(phi, float)
    if not np.isfinite(phi).all():
        phi = np.nan_to_num(phi, posinf=1e3, neginf=-1e3)
    return np.ascontiguousarray(phi), np.asarray(origin, float), float(dx)


class StillWater:
    """Water at rest, shaped as the shot's initial water.

    φ = max(min(fill level plane, boxes, spheres, meshes), -φ_colliders): the plane, boxes and spheres
    exact at any point (geometry.shapes), the meshes and colliders sampled trilinearly from their signed
    distances on the domain grid, which are exact within three cells of their surfaces and keep the
    right sign beyond (the bubbles read only the sign: a bubble whose centre is out of the water bursts).
    """

    def __init__(self, up_axis: int, fill_level: float | None, boxes=(), *, spheres=(), meshes=None,
                 colliders: "Colliders | None" = None):
        """``boxes`` [(lo, hi)], ``spheres`` [(x, y, z, radius)] in m; ``meshes`` (phi, origin, dx): the
        union of the water meshes' signed distances on a cell-centred grid, or a function that returns
        it, called on the first ``phi_at`` (a shot whose water moves never builds it); ``colliders`` cut
        the water."""
        self.up = up_axis
        self.fill_level = fill_level
        self.boxes = [(np.asarray(b[0], float), np.asarray(b[1], float)) for b in boxes]
        self.spheres = [(np.asarray(s[:3], float), float(s[3])) for s in spheres]
        self._meshes = meshes if meshes is None or callable(meshes) else _finite_grid(*meshes)
        self._colliders = None if colliders is None else _finite_grid(colliders.phi, colliders.origin, colliders.dx)

    @classmethod
    def from_shot(cls, cfg: dict, colliders: "Colliders | None" = None) -> "StillWater":
        """The shot's initial water at rest; ``colliders`` as built for the shot (``Colliders.from_shot``)."""
        w, d = cfg["water"], cfg["domain"]

        def meshes():
            from ..geometry.shapes import grid_shape, mesh_sdf

            shape = grid_shape(d["min"], d["max"], d["voxel_size"])
            origin = np.asarray(d["min"], np.float64)
            phi = mesh_sdf(w["meshes"][0], shape, origin, d["voxel_size"])
            for m in w["meshes"][1:]:
                phi = np.minimum(phi, mesh_sdf(m, shape, origin, d["voxel_size"]))
            return phi, origin, float(d["voxel_size"])

        return cls("xyz".index(d["up_axis"]), w["fill_level"], w["boxes"], spheres=w["spheres"],
                   meshes=meshes if w["meshes"] else None, colliders=colliders)

    def velocity_at(self, points: np.ndarray) -> np.ndarray:
        return np.zeros((len(points), 3))

    def phi_at(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, float).reshape(-1, 3)
        phi = np.full(len(points), np.inf)
        if self.fill_level is not None:
            phi = points[:, self.up] - self.fill_level
        if self.boxes:
            from ..geometry.shapes import box_distance

            for lo, hi in self.boxes:
                phi = np.minimum(phi, box_distance(points, lo, hi))
        for c, r in self.spheres:
            phi = np.minimum(phi, np.linalg.norm(points - c, axis=1) - r)
        if self._meshes is not None:
            if callable(self._meshes):
                self._meshes = _finite_grid(*self._meshes())
            phi = np.minimum(phi, sample_cells(*self._meshes, points))
        if self._colliders is not None:
            phi = np.maximum(phi, -sample_cells(*self._colliders, points))
        return phi
