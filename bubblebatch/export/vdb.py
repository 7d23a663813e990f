"""Per-frame OpenVDB files: ``bubbles`` and ``surface`` level sets and the water velocity ``vel``.

Conventions every reader (Houdini, Blender, Arnold, RenderMan, Karma) gets:

* lengths in metres (file metadata ``units = "m"``), velocities in m/s, the up axis of the export;
* level sets are narrow bands (``half_width`` voxels, default 3) of grid class LEVEL_SET, background
  ``+half_width * voxel_size``, negative inside (the air for ``bubbles``, the water for ``surface``),
  inactive voxels carrying the right sign (``signedFloodFill``);
* voxel (i, j, k) of ``bubbles`` is centred at ``ijk * voxel_size``; the dense grids' voxel (0, 0, 0) at
  the centre of their first cell, by a translation in the transform. Transforms are axis-aligned: an
  up-axis change re-indexes the voxels (``axes``), it is never a rotation in the transform;
* ``vel`` is a Vec3SGrid with vector type CONTRAVARIANT_RELATIVE, which Houdini calls
  "Displacement/Velocity/Acceleration" and transforms as a velocity.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyopenvdb as vdb

import bubblebatch

from ..io.atomic import atomic_path
from .axes import convert_grid, convert_tiles, normalize_up
from .levelset import SparseLevelSet

HALF_WIDTH = 3.0
REQUIRED_METADATA = ("shot", "frame", "fps")


@dataclass(frozen=True)
class DenseGrid:
    """A dense cell-centred grid: cell (i, j, k) is centred at ``origin + (ijk + 0.5) * voxel_size``.

    ``values`` (nx, ny, nz) or (nx, ny, nz, 3); ``origin`` the world position of the minimum corner (m).
    """

    values: np.ndarray
    origin: tuple[float, float, float]
    voxel_size: float


def write_frame_vdb(path: str | os.PathLike, *, bubbles: SparseLevelSet | None = None,
                    surface: DenseGrid | tuple | None = None, vel: DenseGrid | tuple | None = None,
                    metadata: dict, src_up: str, dst_up: str) -> Path:
    """Write one frame's grids to ``path`` atomically (temporary file beside it, then ``os.replace``).

    Inputs are in the shot's coordinates (``src_up``); the file is in ``dst_up``'s. ``bubbles``: the
    particle level set, written as ``bubbles``. ``surface``: the water's signed distance (m, negative in
    water), written as ``surface``, narrow-banded to +-3 cells and closed at the grid's faces. ``vel``:
    the water velocity (m/s), written as ``vel``. ``surface`` and ``vel`` are ``DenseGrid`` or
    ``(values, origin, voxel_size)`` tuples. A grid that is given is written even if empty, so a sequence
    keeps the same grids. ``metadata`` must hold ``shot``, ``frame`` and ``fps``; ``units``, ``up_axis``
    and ``bubblebatch_version`` are added (passing them with other values is an error). Values must be
    str, bool, int, float or 3-tuples of numbers.
    """
    src_up, dst_up = normalize_up(src_up), normalize_up(dst_up)
    meta = _file_metadata(metadata, dst_up)
    grids = []
    if bubbles is not None:
        grids.append(level_set_grid(bubbles, src_up, dst_up))
    if surface is not None:
        grids.append(surface_grid(surface, src_up, dst_up))
    if vel is not None:
        grids.append(velocity_grid(vel, src_up, dst_up))
    creator = f"bubblebatch {bubblebatch.__version__}"
    for g in grids:
        g.creator = creator
    with atomic_path(path) as tmp:
        _write(tmp, grids, meta)
        stamp_content_uuid(tmp)
    return Path(path)


def _write(tmp: Path, grids: list, meta: dict) -> None:
    """``vdb.write``, with the refusals OpenVDB does not report as OSError: its errors become one (with
    the errno their text names), and since it cuts a file short on a full disk without any error, a disk
    left without a free block after the write counts as the write refused (ENOSPC)."""
    try:
        vdb.write(str(tmp), grids=grids, metadata=meta)
    except OSError:
        raise
    except Exception as err:  # noqa: BLE001 - pyopenvdb raises plain RuntimeError / IOError-like errors
        text = str(err)
        code = next((c for c in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES) if os.strerror(c) in text),
                    None)
        if code is None:
            raise
        raise OSError(code, f"{os.strerror(code)} (OpenVDB: {text})", str(tmp)) from None
    fs = os.statvfs(tmp.parent)
    if (fs.f_bfree if os.geteuid() == 0 else fs.f_bavail) == 0:
        raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (OpenVDB filled the disk)", str(tmp))


# OpenVDB's file header: magic (8 bytes), file version and library major/minor (4 each), has-grid-offsets
# (1), then the file's UUID as 36 ASCII characters.
_UUID_AT, _UUID_LEN = 21, 36
_UUID_TEXT = re.compile(rb"^[0-9A-Fa-f]{8}-[0-9A-Fa-f]{4}-[0-9A-Fa-f]{4}-[0-9A-Fa-f]{4}-[0-9A-Fa-f]{12}$")


def stamp_content_uuid(path: str | os.PathLike) -> str:
    """Replace the random UUID OpenVDB writes into a file's header by one derived from the rest of the
    file (SHA-256, as a name-based UUID): the same grids give the same bytes, whoever writes them."""
    h = hashlib.sha256()
    with open(path, "r+b") as f:
        head = f.read(_UUID_AT + _UUID_LEN)
        if len(head) < _UUID_AT + _UUID_LEN or not _UUID_TEXT.match(head[_UUID_AT:]):
            raise ValueError(f"{path}: no OpenVDB header UUID at byte {_UUID_AT}")
        h.update(head[:_UUID_AT])
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
        tag = str(uuid.uuid5(uuid.NAMESPACE_OID, h.hexdigest())).encode()
        f.seek(_UUID_AT)
        f.write(tag)
    return tag.decode()


def level_set_grid(ls: SparseLevelSet, src_up: str, dst_up: str, name: str = "bubbles") -> "vdb.FloatGrid":
    """The sparse level set as a LEVEL_SET FloatGrid in ``dst_up`` coordinates."""
    bg = ls.background
    grid = _new_level_set(name, bg, vdb.createLinearTransform(voxelSize=ls.voxel_size))
    origins, values = convert_tiles(ls.origins, ls.values, src_up, dst_up)
    values = _inactive_inside(values, bg)
    for t, o in enumerate(origins.tolist()):
        grid.copyFromArray(values[t], ijk=tuple(o), tolerance=0)
    _finish_level_set(grid)
    return grid


def surface_grid(surface: DenseGrid, src_up: str, dst_up: str, name: str = "surface",
                 half_width: float = HALF_WIDTH) -> "vdb.FloatGrid":
    """The water signed distance as a closed narrow-band LEVEL_SET FloatGrid in ``dst_up`` coordinates.

    The water is intersected with the grid's box (phi = max(phi, phi_box), CSG intersection), so water
    that touches a face of the grid ends there instead of running on through the empty tree outside.
    """
    values, origin, dx = _dense(surface, 3)
    values, origin = convert_grid(values, origin, dx, src_up, dst_up)
    bg = np.float32(half_width * dx)
    # one cell of padding around the box, so the faces where water touches it get an outside band
    phi = np.pad(values.astype(np.float32), 1, mode="edge")
    phi = np.maximum(phi, _box_distance(values.shape, dx))
    np.clip(phi, -bg, bg, out=phi)
    _keep_crossings_active(phi, bg)
    grid = _new_level_set(name, float(bg), _cell_transform(origin - dx, dx))
    grid.copyFromArray(_inactive_inside(phi, bg), ijk=(0, 0, 0), tolerance=0)
    _finish_level_set(grid)
    return grid


def velocity_grid(vel: DenseGrid, src_up: str, dst_up: str, name: str = "vel") -> "vdb.Vec3SGrid":
    """Water velocity (m/s) as a Vec3SGrid (CONTRAVARIANT_RELATIVE) in ``dst_up`` coordinates; zeros inactive."""
    values, origin, dx = _dense(vel, 4)
    values, origin = convert_grid(values, origin, dx, src_up, dst_up)
    grid = vdb.Vec3SGrid((0.0, 0.0, 0.0))
    grid.name = name
    grid.gridClass = vdb.GridClass.UNKNOWN
    grid.vectorType = vdb.VectorType.CONTRAVARIANT_RELATIVE
    grid.transform = _cell_transform(origin, dx)
    zero = (0.0, 0.0, 0.0)   # the vec3s binding needs vector-valued tolerances
    grid.copyFromArray(values.astype(np.float32), ijk=(0, 0, 0), tolerance=zero)
    grid.prune(zero)
    return grid


def describe_vdb(path: str | os.PathLike) -> list[str]:
    """One line per grid (name, value type, class, voxel size, active voxels, world bbox), then the metadata.

    Reads only headers and metadata (no voxels), so it is quick on large files.
    """
    path = str(path)
    lines = []
    for g in vdb.readAllGridMetadata(path):
        md = g.metadata
        count = int(md.get("file_voxel_count", 0))
        vs = g.transform.voxelSize()
        voxel = f"{vs[0]:g}" if vs[0] == vs[1] == vs[2] else "x".join(f"{v:g}" for v in vs)
        if count and "file_bbox_min" in md:
            lo, hi = _world_bounds(g.transform, md["file_bbox_min"], md["file_bbox_max"])
            lo, hi = np.round(lo, 9) + 0.0, np.round(hi, 9) + 0.0   # to the nanometre, and no -0
            box = "[" + ", ".join(f"{v:.6g}" for v in lo) + "] .. [" + ", ".join(f"{v:.6g}" for v in hi) + "]"
        else:
            box = "empty"
        extra = f", {g.vectorType}" if g.valueTypeName.startswith("vec") else ""
        lines.append(f"{g.name}: {g.valueTypeName} {g.gridClass}{extra}, voxel {voxel} m, "
                     f"{count:,} active voxels, bbox {box} m")
    for k, v in sorted(vdb.readMetadata(path).items()):
        lines.append(f"{k} = {v}")
    return lines


# ---------------------------------------------------------------------------------------------- helpers

def _file_metadata(metadata: dict, up: str) -> dict:
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise ValueError(f"VDB metadata needs {missing}")
    standard = {"units": "m", "up_axis": up, "bubblebatch_version": bubblebatch.__version__}
    out = {}
    for k, v in metadata.items():
        if not isinstance(k, str) or not k:
            raise ValueError(f"VDB metadata keys must be non-empty strings (got {k!r})")
        out[k] = _meta_value(k, v)
    for k, v in standard.items():
        if k in out and out[k] != v:
            raise ValueError(f"VDB metadata {k!r} is set by the writer to {v!r} (got {out[k]!r})")
        out[k] = v
    out["frame"] = int(out["frame"])
    out["fps"] = float(out["fps"])
    out["shot"] = str(out["shot"])
    return out


def _meta_value(key, v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    if isinstance(v, (tuple, list, np.ndarray)) and len(v) == 3 and all(
            isinstance(c, (int, float, np.integer, np.floating)) and not isinstance(c, bool) for c in v):
        return tuple(float(c) for c in v)
    raise ValueError(f"VDB metadata {key!r}: unsupported value {v!r} (str, bool, int, float or 3 numbers)")


def _dense(g, ndim: int):
    if not isinstance(g, DenseGrid):
        try:
            g = DenseGrid(*g)
        except TypeError:
            raise TypeError("a dense grid is a DenseGrid or a (values, origin, voxel_size) tuple") from None
    values = np.asarray(g.values)
    if values.ndim != ndim or (ndim == 4 and values.shape[3] != 3) or min(values.shape[:3], default=0) < 1:
        want = "(nx, ny, nz)" if ndim == 3 else "(nx, ny, nz, 3)"
        raise ValueError(f"grid values must be {want} with every n >= 1, got shape {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError("grid values must be finite")
    dx = float(g.voxel_size)
    if not (np.isfinite(dx) and dx > 0):
        raise ValueError(f"voxel_size must be a positive length (got {g.voxel_size})")
    origin = np.asarray(g.origin, dtype=np.float64).reshape(3)
    return values, origin, dx


def _new_level_set(name: str, bg: float, transform) -> "vdb.FloatGrid":
    grid = vdb.FloatGrid(bg)
    grid.name = name
    grid.gridClass = vdb.GridClass.LEVEL_SET
    grid.transform = transform
    return grid


def _finish_level_set(grid) -> None:
    # Prune first: a leaf left with no active voxel would be flood-filled from its own (+bg) first value.
    grid.prune()
    grid.signedFloodFill()
    grid.prune()


def _inactive_inside(v: np.ndarray, bg) -> np.ndarray:
    """Values with the clamped inside (-bg) turned to +bg, so copyFromArray leaves them inactive too.

    signedFloodFill then gives every inactive voxel and tile its sign from the band next to it, which is
    exact when every voxel beside a sign change is active (``_keep_crossings_active``).
    """
    out = np.array(v, dtype=np.float32)
    out[out <= -bg] = bg
    return out


def _keep_crossings_active(phi: np.ndarray, bg) -> None:
    """Pull voxels beside a sign change inside the band (|phi| < bg), in place."""
    neg = phi < 0
    near = np.zeros(phi.shape, dtype=bool)
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(None, -1)
        hi[axis] = slice(1, None)
        flip = neg[tuple(lo)] != neg[tuple(hi)]
        near[tuple(lo)] |= flip
        near[tuple(hi)] |= flip
    fix = near & (np.abs(phi) >= bg)
    inner = np.nextafter(np.float32(bg), np.float32(0))
    phi[fix] = np.where(neg[fix], -inner, inner)


def _box_distance(shape, dx: float) -> np.ndarray:
    """Signed distance (float32, negative inside) to the box of ``shape`` cells, on the 1-padded grid."""
    from ..geometry.shapes import box_distance_xyz

    x = []
    for axis, n in enumerate(shape[:3]):
        s = [1, 1, 1]
        s[axis] = n + 2
        x.append(((np.arange(n + 2) - 0.5) * dx).reshape(s))   # padded cell centres, box is [0, n dx]
    return box_distance_xyz(x, np.zeros(3), [n * dx for n in shape[:3]]).astype(np.float32)


def _cell_transform(origin: np.ndarray, dx: float):
    """Index (0, 0, 0) at the centre of the cell whose minimum corner is ``origin``."""
    c = origin + 0.5 * dx
    return vdb.createLinearTransform([[dx, 0.0, 0.0, 0.0], [0.0, dx, 0.0, 0.0], [0.0, 0.0, dx, 0.0],
                                      [float(c[0]), float(c[1]), float(c[2]), 1.0]])


def _world_bounds(transform, ijk_min, ijk_max):
    """World-space box of the voxels from ``ijk_min`` to ``ijk_max`` (their cells, not just centres)."""
    lo = np.asarray(ijk_min, float) - 0.5
    hi = np.asarray(ijk_max, float) + 0.5
    corners = np.array([transform.indexToWorld(tuple(np.where([i, j, k], hi, lo)))
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return corners.min(axis=0), corners.max(axis=0)
