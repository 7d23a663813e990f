"""Writes the meshes the example shots use (shots/meshes/), so they can be rebuilt and checked.

``python scripts/make_shot_meshes.py``:
- ramp.obj, a 16 x 1.2 x 12 cm plate tilted 20 degrees about z, for shots/obstacle.toml;
- star.obj, a five-armed star 8 cm across and 8 mm thick whose arms taper to 3 mm tips (thin parts),
  for shots/shape.toml and shots/morph.toml;
- heart.obj, a heart 3.5 cm across and 8 mm thick, for shots/demo.toml and shots/morph.toml.
Each is a closed, watertight mesh centred on its origin in x and z, extruded along z.
"""

from __future__ import annotations

import math
from pathlib import Path

import trimesh

OUT = Path(__file__).resolve().parents[1] / "shots" / "meshes"


def ramp() -> trimesh.Trimesh:
    plate = trimesh.creation.box(extents=(0.16, 0.012, 0.12))
    plate.apply_transform(trimesh.transformations.rotation_matrix(math.radians(20.0), [0, 0, 1]))
    plate.apply_translation([0.0, 0.16, 0.0])
    return plate


def _extruded(outline, depth: float) -> trimesh.Trimesh:
    from shapely.geometry import Polygon

    mesh = trimesh.creation.extrude_polygon(Polygon(outline), depth, engine="earcut")
    mesh.apply_translation([0.0, 0.0, -0.5 * depth])
    return mesh


def star(arms: int = 5, outer: float = 0.04, inner: float = 0.015, tip: float = 0.0015,
         depth: float = 0.008) -> trimesh.Trimesh:
    """A star whose arms end in flat tips 2 * tip wide (m)."""
    pts = []
    for k in range(arms):
        a = math.pi / 2 + 2 * math.pi * k / arms
        b = a + math.pi / arms
        ta = tip / outer  # half-angle of the flat tip
        pts += [(outer * math.cos(a - ta), outer * math.sin(a - ta)), (outer * math.cos(a + ta), outer * math.sin(a + ta)),
                (inner * math.cos(b), inner * math.sin(b))]
    return _extruded(pts, depth)


def heart(width: float = 0.035, depth: float = 0.008, n: int = 120) -> trimesh.Trimesh:
    """The classic parametric heart, x = 16 sin^3 t, y = 13 cos t - 5 cos 2t - 2 cos 3t - cos 4t, scaled."""
    t = [2 * math.pi * i / n for i in range(n)]
    s = width / 34.0
    pts = [(s * 16 * math.sin(u) ** 3, s * (13 * math.cos(u) - 5 * math.cos(2 * u) - 2 * math.cos(3 * u)
                                           - math.cos(4 * u))) for u in t]
    return _extruded(pts, depth)


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("ramp", ramp()), ("star", star()), ("heart", heart())):
        assert mesh.is_watertight, name
        mesh.export(OUT / f"{name}.obj")
        print(f"wrote {OUT / (name + '.obj')} ({mesh.volume * 1e6:.1f} cm^3)")
