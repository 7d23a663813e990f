"""The initial water: the signed distance of a union of shapes.

The initial water is a union (min) of the signed distances of bubblebatch.geometry.shapes: the
half-space below a fill level, axis-aligned boxes, spheres and closed triangle meshes. A union of
several shapes (whose min is not a distance inside overlaps) or a mesh (whose OpenVDB distance is
narrow-band) is redistanced once away from the surface; within MESH_EXACT_CELLS of it the shapes' own
distances are kept.
"""

from __future__ import annotations

import numpy as np

from ..geometry.shapes import box_sdf, cell_centres, mesh_sdf, sphere_sdf
from .redistancing import redistance

MESH_EXACT_CELLS = 2.5  # initial_phi keeps the shapes' own distances within this many cells (< band 3)


def initial_phi(
    shape, origin, dx: float, up_axis: int, fill_level: float | None = None,
    boxes=(), spheres=(), meshes=(), mesh_backend: str = "auto",
) -> np.ndarray:  # fmt: skip
    """Signed distance (m, negative in water) of the union of the initial water shapes, (nx, ny, nz).

    ``fill_level`` (m, along ``up_axis``): water below it. ``boxes``: (lo, hi) corner pairs (m).
    ``spheres``: (centre, radius) pairs (m). ``meshes``: closed triangle meshes (paths or trimesh
    objects). Raises ValueError if there is no water shape at all.
    """
    shape = tuple(int(n) for n in shape)
    parts: list[np.ndarray] = []
    if fill_level is not None:
        parts.append(cell_centres(shape, origin, dx)[int(up_axis)] - float(fill_level))
    parts += [box_sdf(shape, origin, dx, lo, hi) for lo, hi in boxes]
    parts += [sphere_sdf(shape, origin, dx, c, r) for c, r in spheres]
    parts += [mesh_sdf(m, shape, origin, dx, backend=mesh_backend) for m in meshes]
    if not parts:
        raise ValueError("no water: give a fill level, boxes, spheres or meshes")
    phi = parts[0]
    for p in parts[1:]:
        phi = np.minimum(phi, p)
    if len(parts) > 1 or len(meshes) > 0:
        # the union's values near the surface are the shapes' own distances (exact, also at a box's
        # edges and corners, which redistancing would round); farther out, and inside overlaps beyond
        # that, redistanced
        near = np.abs(phi) < MESH_EXACT_CELLS * float(dx)
        far = redistance(phi, dx)  # +-inf where no surface crosses the grid: the shapes' values stay
        phi = np.where(near | ~np.isfinite(far), phi, far)
    return np.ascontiguousarray(phi)
