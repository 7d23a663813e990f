"""Signed distances (m, negative inside) of the shot's shapes, sampled at cell centres.

A grid of ``shape`` cells with corner ``origin`` and cell edge ``dx`` has cell (i, j, k) centred at
origin + (i + 1/2, j + 1/2, k + 1/2) dx. Shapes: axis-aligned boxes and spheres (exact), and closed
triangle meshes, converted with OpenVDB's mesh-to-level-set (``pyopenvdb.FloatGrid.
createLevelSetFromPolygons``) when available, else with a parity-voxelised brute-force narrow band in
Numba; both are exact within their band and carry the right sign (±band or ±inf) beyond it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..jit import kernel
from .closest import squared_distance_to_triangle

try:  # Debian's python3-openvdb; optional
    import pyopenvdb as _vdb
except ImportError:  # pragma: no cover - depends on the machine
    _vdb = None

MESH_BACKENDS = ("auto", "openvdb", "numba")
# Cells along each edge of the tiles that sparse grids are cut into: the water's active tiles
# (``water.grid``) and the tiles of the exported level sets (``export.levelset``), one OpenVDB leaf node.
TILE = 8


def grid_shape(domain_min, domain_max, dx: float) -> tuple[int, int, int]:
    """Cells along each axis of the box [domain_min, domain_max] at cell size dx (rounded, at least 1).

    The grid spans origin = domain_min to origin + shape·dx; a box that is not a whole number of cells
    is rounded to the nearest one.
    """
    ext = np.asarray(domain_max, float) - np.asarray(domain_min, float)
    if np.any(ext <= 0) or not dx > 0:
        raise ValueError(f"empty domain {domain_min}..{domain_max} or bad dx {dx}")
    return tuple(max(1, int(round(e / dx))) for e in ext)


def box_distance_xyz(x, lo, hi) -> np.ndarray:
    """Exact signed distance (m) to the axis-aligned box [lo, hi] at the points whose coordinates are
    the three arrays ``x`` (broadcast against each other: a grid's axes need not be expanded)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    q = [np.maximum(lo[a] - x[a], x[a] - hi[a]) for a in range(3)]
    outside = np.sqrt(sum(np.maximum(qa, 0.0) ** 2 for qa in q))
    inside = np.minimum(np.maximum(np.maximum(q[0], q[1]), q[2]), 0.0)
    return outside + inside


def box_distance(points: np.ndarray, lo, hi) -> np.ndarray:
    """Exact signed distance (m) from (n, 3) points to the axis-aligned box [lo, hi]."""
    points = np.asarray(points, dtype=np.float64)
    return box_distance_xyz([points[..., a] for a in range(3)], lo, hi)


def cell_centres(shape, origin, dx):
    """World coordinates (X, Y, Z) of the cell centres, each of ``shape``."""
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    axes = [o[a] + (np.arange(shape[a]) + 0.5) * dx for a in range(3)]
    return np.meshgrid(*axes, indexing="ij")


def sphere_sdf(shape, origin, dx, centre, radius) -> np.ndarray:
    x, y, z = cell_centres(shape, origin, dx)
    c = np.asarray(centre, dtype=np.float64)
    return np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) - float(radius)


def box_sdf(shape, origin, dx, lo, hi) -> np.ndarray:
    """Exact signed distance to the axis-aligned box [lo, hi]."""
    return box_distance_xyz(cell_centres(shape, origin, dx), lo, hi)


@kernel
def _mesh_band_and_parity(tris, shape, band, dist, crossings):
    """Serial (min and += are order-independent): unsigned distance (index units) within ``band`` of
    each triangle, and for every x-row (j, k) the number of surface crossings before each cell."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    for t in range(tris.shape[0]):
        a = tris[t, 0]
        b = tris[t, 1]
        c = tris[t, 2]
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        n = (nx, ny, nz)
        for ax in range(3):
            lo[ax] = max(0, int(math.floor(min(a[ax], min(b[ax], c[ax])) - band)))
            hi[ax] = min(n[ax] - 1, int(math.ceil(max(a[ax], max(b[ax], c[ax])) + band)))
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                for k in range(lo[2], hi[2] + 1):
                    s = math.sqrt(squared_distance_to_triangle(float(i), float(j), float(k), tris[t]))
                    if s < dist[i, j, k]:
                        dist[i, j, k] = s
        # parity rays along +x through (j + δ, k + δ'); the offsets avoid hitting edges and vertices
        # that sit exactly on cell-centre lines
        jlo = max(0, int(math.floor(min(a[1], min(b[1], c[1])))))
        jhi = min(ny - 1, int(math.ceil(max(a[1], max(b[1], c[1])))))
        klo = max(0, int(math.floor(min(a[2], min(b[2], c[2])))))
        khi = min(nz - 1, int(math.ceil(max(a[2], max(b[2], c[2])))))
        for j in range(jlo, jhi + 1):
            y = j + 1.2345e-7
            for k in range(klo, khi + 1):
                z = k + 2.7183e-7
                # barycentric coordinates of (y, z) in the projected triangle
                det = (b[1] - a[1]) * (c[2] - a[2]) - (c[1] - a[1]) * (b[2] - a[2])
                if det == 0.0:
                    continue
                l1 = ((y - a[1]) * (c[2] - a[2]) - (c[1] - a[1]) * (z - a[2])) / det
                l2 = ((b[1] - a[1]) * (z - a[2]) - (y - a[1]) * (b[2] - a[2])) / det
                l0 = 1.0 - l1 - l2
                if l0 < 0.0 or l1 < 0.0 or l2 < 0.0:
                    continue
                xc = l0 * a[0] + l1 * b[0] + l2 * c[0]
                first = int(math.floor(xc)) + 1  # cells i > xc lie past this crossing
                if first < 0:
                    first = 0
                if first < nx:
                    crossings[first, j, k] += 1


def _load_mesh(mesh):
    import trimesh

    if isinstance(mesh, (str, Path)):
        mesh = trimesh.load(str(mesh), force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"not a triangle mesh: {mesh!r}")
    if not mesh.is_watertight:
        raise ValueError("water meshes must be closed (watertight) triangle meshes")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def mesh_sdf(mesh, shape, origin, dx, backend: str = "auto", band_cells: float = 3.0) -> np.ndarray:
    """Signed distance (m, negative inside) to a closed triangle mesh, exact within ``band_cells``.

    ``mesh`` is a path trimesh can load or a ``trimesh.Trimesh``. Beyond the band the values are ±band
    (OpenVDB's background) or ±inf (Numba backend) with the right sign; ``initial_phi`` redistances them.
    """
    if backend not in MESH_BACKENDS:
        raise ValueError(f"unknown mesh backend {backend!r}; expected one of {MESH_BACKENDS}")
    verts, faces = _load_mesh(mesh)
    h = float(dx)
    # index space of the cell centres: cell (i, j, k) <-> point (i, j, k) (OpenVDB voxel centres)
    idx = (verts - np.asarray(origin, dtype=np.float64).reshape(3)) / h - 0.5
    if backend == "openvdb" or (backend == "auto" and _vdb is not None):
        if _vdb is None or not hasattr(_vdb.FloatGrid, "createLevelSetFromPolygons"):
            raise RuntimeError("pyopenvdb with createLevelSetFromPolygons is not available")
        grid = _vdb.FloatGrid.createLevelSetFromPolygons(
            idx * h, triangles=faces.astype(np.int32), transform=_vdb.createLinearTransform(voxelSize=h),
            halfWidth=float(band_cells),
        )  # fmt: skip
        dense = np.empty(tuple(shape), dtype=np.float32)
        grid.copyToArray(dense, ijk=(0, 0, 0))
        return dense.astype(np.float64)
    tris = np.ascontiguousarray(idx[faces])
    dist = np.full(tuple(shape), np.inf)
    crossings = np.zeros(tuple(shape), dtype=np.int64)
    _mesh_band_and_parity(tris, np.array(shape, np.int64), float(band_cells), dist, crossings)
    inside = (np.cumsum(crossings, axis=0) & 1).astype(bool)
    return np.where(inside, -dist, dist) * h


