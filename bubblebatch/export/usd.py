"""Per-frame USD point caches: one ``.usdc`` per frame holding the air particles as ``UsdGeom.Points``.

Layout: default prim ``/BubbleBatch`` (an Xform), points at ``/BubbleBatch/bubbles``. Values are authored
at the default time, not as time samples, so a numbered sequence of files loads as an animation (Houdini's
and Blender's file-per-frame readers, Karma and RenderMan via a value clip or sublayer per frame), and the
stage's start and end time code are the frame. Stage metadata: metersPerUnit = 1, upAxis, and
timeCodesPerSecond = framesPerSecond = fps; the shot, frame and bubblebatch version are in the layer's
customLayerData.

Attributes (all per point, ``vertex`` interpolation):
``points`` point3f (m), ``velocities`` vector3f (m/s, USD's velocities are per second, not per time
code), ``widths`` float (m, diameters), ``ids`` int64 (particle id, stable over the run),
``primvars:bubble_id`` int, ``primvars:radius`` float (m), ``primvars:age`` float (s).
"""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

import bubblebatch

from ..io.atomic import atomic_path
from . import point_attributes
from .axes import normalize_up

ROOT = "/BubbleBatch"
POINTS = f"{ROOT}/bubbles"


def write_points_usd(path: str | os.PathLike, *, positions, velocities, radii, ids, bubble_ids, ages,
                     fps: float, frame: int, shot_name: str, src_up: str, dst_up: str) -> Path:
    """Write one frame's particles to ``path`` (must end in ``.usdc``), atomically.

    ``positions`` (n, 3) m and ``velocities`` (n, 3) m/s in ``src_up`` coordinates (converted to
    ``dst_up``), ``radii`` (n,) m, ``ids`` (n,) int64, ``bubble_ids`` (n,) int32-ranged, ``ages`` (n,) s.
    n = 0 gives a valid file with an empty Points prim.
    """
    path = Path(path)
    if path.suffix != ".usdc":
        raise ValueError(f"USD point caches are .usdc files (got {path.name})")
    dst_up = normalize_up(dst_up)
    fps = float(fps)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive (got {fps})")
    a = point_attributes(positions=positions, velocities=velocities, radii=radii, ids=ids,
                         bubble_ids=bubble_ids, ages=ages, src_up=src_up, dst_up=dst_up)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if dst_up == "y" else UsdGeom.Tokens.z)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(float(frame))
    stage.SetEndTimeCode(float(frame))
    root = UsdGeom.Xform.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = {
        "shot": str(shot_name), "frame": int(frame), "fps": fps, "units": "m",
        "bubblebatch_version": bubblebatch.__version__,
    }

    pts = UsdGeom.Points.Define(stage, POINTS)
    points = Vt.Vec3fArray.FromNumpy(a["positions"])
    widths = Vt.FloatArray.FromNumpy(a["widths"])
    pts.CreatePointsAttr(points)
    pts.CreateVelocitiesAttr(Vt.Vec3fArray.FromNumpy(a["velocities"]))
    pts.CreateWidthsAttr(widths)
    pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    pts.CreateIdsAttr(Vt.Int64Array.FromNumpy(a["ids"]))
    # An empty set gets USD's own empty box (FLT_MAX, -FLT_MAX), what ComputeExtent returns for it.
    pts.CreateExtentAttr(UsdGeom.Points.ComputeExtent(points, widths))
    primvars = UsdGeom.PrimvarsAPI(pts)
    for name, type_name, array in (("bubble_id", Sdf.ValueTypeNames.IntArray, Vt.IntArray),
                                   ("radius", Sdf.ValueTypeNames.FloatArray, Vt.FloatArray),
                                   ("age", Sdf.ValueTypeNames.FloatArray, Vt.FloatArray)):
        key = {"bubble_id": "bubble_ids", "radius": "radii", "age": "ages"}[name]
        primvars.CreatePrimvar(name, type_name, UsdGeom.Tokens.vertex).Set(array.FromNumpy(a[key]))

    with atomic_path(path) as tmp:
        _export_layer(stage.GetRootLayer(), tmp)
    return path


def _export_layer(layer, tmp: Path) -> None:
    """``layer.Export(tmp)``, its C++ diagnostics on stderr folded into one OSError when it fails.

    USD reports a refused write (a full disk) as a Tf.ErrorException and as error lines of its own on
    stderr; both become one message, with the errno its text names (ENOSPC, EACCES, EROFS) when it
    names one, so that the run stops with one line. On success the lines go to stderr as before.
    """
    import sys
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    failure = None
    with tempfile.TemporaryFile() as buf:
        os.dup2(buf.fileno(), 2)
        try:
            ok = layer.Export(str(tmp))
        except Exception as err:  # noqa: BLE001 - pxr.Tf.ErrorException, whatever USD raises
            ok, failure = False, str(err)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        buf.seek(0)
        noise = buf.read().decode("utf-8", "replace")
    if ok:
        if noise:
            sys.stderr.write(noise)
        return
    text = " ".join(((failure or "") + " " + noise).split())
    code = next((c for c in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES) if os.strerror(c) in text), None)
    why = os.strerror(code) if code is not None else "USD could not write the file"
    detail = re.findall(r"'([^']*(?:writ|open)[^']*)'", text)
    raise OSError(code or errno.EIO, f"{why} (USD: {detail[-1] if detail else text[:200] or 'Export failed'})",
                  str(tmp))
