"""Closed triangle meshes read by trimesh: loading, and why one cannot bound a volume."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def load_mesh(path: str):
    """The file as one trimesh.Trimesh (scenes are merged)."""
    import trimesh

    return trimesh.load(str(path), force="mesh")


def mesh_problem(mesh) -> str | None:
    """Why ``mesh`` cannot be a closed shape (water, collider, target), or None."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        return "holds no triangles"
    if not np.isfinite(mesh.vertices).all():
        return "has NaN or infinite vertex coordinates"
    if not mesh.is_watertight:
        return "not a closed (watertight) mesh, so it has no inside"
    if not mesh.volume > 0:
        return "encloses no volume (are its faces inside out?)"
    return None


def file_mesh_problem(path: str) -> str | None:
    """Why the file at ``path`` is not a closed triangle mesh, or None."""
    if not Path(path).is_file():
        return "file not found"
    try:
        mesh = load_mesh(path)
    except Exception as e:  # trimesh raises many types for unreadable files
        return f"cannot read it as a mesh ({type(e).__name__}: {e})"
    return mesh_problem(mesh)
