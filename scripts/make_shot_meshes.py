"""Writes the meshes the example shots use (shots/meshes/), so they can be rebuilt and checked.

``python scripts/make_shot_meshes.py``: ramp.obj, a 16 x 1.2 x 12 cm plate tilted 20 degrees about z,
for shots/obstacle.toml.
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


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    ramp().export(OUT / "ramp.obj")
    print(f"wrote {OUT / 'ramp.obj'}")
