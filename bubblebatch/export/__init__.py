"""Export writers: what one frame of a run leaves for Houdini, Blender, Arnold, RenderMan and Karma.

Everything is in metres, seconds and m/s; every writer takes the shot's up axis (``src_up``) and the
export's (``dst_up``), ``"y"`` or ``"z"``, and converts positions, vectors and grids (``axes``). Every
file is written atomically: a temporary file beside the target, then ``os.replace``.

Public API (imported lazily, so ``import bubblebatch.export`` does not load OpenVDB or USD):

* ``particle_level_set(x, r, voxel_size, half_width=3.0, *, bubble_ids=None) -> SparseLevelSet``:
  Zhu & Bridson (2005) narrow-band signed distance of the bubbles from their particles, in 8^3 tiles
  (``levelset``). Pass ``bubble_ids`` so that neighbouring bubbles are not blended together.
* ``write_frame_vdb(path, *, bubbles, surface, vel, metadata, src_up, dst_up)`` with ``DenseGrid`` for
  the water's signed distance and velocity; ``describe_vdb(path) -> list[str]`` (``vdb``).
* ``write_points_usd(path, *, positions, velocities, radii, ids, bubble_ids, ages, fps, frame,
  shot_name, src_up, dst_up)``: a ``UsdGeom.Points`` cache, one ``.usdc`` per frame (``usd``).
* ``write_points_ply(path, ...)`` with the same arguments: binary PLY point cache (``ply``).
* ``convert_points``, ``convert_vectors``, ``convert_grid``: up-axis conversion (``axes``).
* ``export_frame(data, run_dir, formats, *, grids, voxel_size, out_up, surface_method)``: one frame's
  cache into the shot's formats, for `simulate` as each frame finishes and for `export` (``frame``).

``point_attributes`` below is the writers' shared helper; files are replaced atomically with
``bubblebatch.io.atomic.atomic_path``.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "particle_level_set": "levelset", "SparseLevelSet": "levelset",
    "write_frame_vdb": "vdb", "describe_vdb": "vdb", "DenseGrid": "vdb",
    "write_points_usd": "usd",
    "write_points_ply": "ply",
    "convert_points": "axes", "convert_vectors": "axes", "convert_grid": "axes",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


def point_attributes(*, positions, velocities, radii, ids, bubble_ids, ages, src_up, dst_up) -> dict:
    """Check and convert the per-point arrays shared by the USD and PLY writers.

    Returns float32 ``positions``/``velocities`` (n, 3) in ``dst_up`` coordinates, float32 ``radii``,
    ``widths`` (= 2 radii) and ``ages``, int64 ``ids`` and int32 ``bubble_ids``.
    """
    import numpy as np

    from .axes import convert_points, convert_vectors

    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must be (n, 3), got shape {p.shape}")
    n = len(p)
    out = {"positions": p, "velocities": np.asarray(velocities, dtype=np.float64),
           "radii": np.asarray(radii, dtype=np.float64), "ages": np.asarray(ages, dtype=np.float64),
           "ids": np.asarray(ids), "bubble_ids": np.asarray(bubble_ids)}
    shapes = {"velocities": (n, 3), "radii": (n,), "ages": (n,), "ids": (n,), "bubble_ids": (n,)}
    for k, shape in shapes.items():
        if out[k].shape != shape:
            raise ValueError(f"{k} must have shape {shape} like positions, got {out[k].shape}")
    for k in ("positions", "velocities", "radii", "ages"):
        if not np.isfinite(out[k]).all():
            raise ValueError(f"{k} has non-finite values")
    if (out["radii"] < 0).any():
        raise ValueError("radii must be non-negative")
    for k, bits in (("ids", 64), ("bubble_ids", 32)):
        a = out[k]
        if n and not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"{k} must be integers, got {a.dtype}")
        info = np.iinfo(f"int{bits}")
        if n and (a.min() < info.min or a.max() > info.max):
            raise ValueError(f"{k} do not fit in int{bits}")
        out[k] = a.astype(f"int{bits}")
    out["positions"] = convert_points(p, src_up, dst_up).astype(np.float32)
    out["velocities"] = convert_vectors(out["velocities"], src_up, dst_up).astype(np.float32)
    out["widths"] = (2.0 * out["radii"]).astype(np.float32)
    out["radii"] = out["radii"].astype(np.float32)
    out["ages"] = out["ages"].astype(np.float32)
    return out
