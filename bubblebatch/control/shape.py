"""A target's shape in its own coordinates: a closed mesh read by trimesh, or a word's extruded glyphs."""

from __future__ import annotations


def target_mesh(spec: dict):
    """The closed trimesh of a validated [[targets]] table, in the target's local coordinates (m)."""
    if spec.get("text") is not None:
        from ..geometry.text import text_mesh

        return text_mesh(spec["text"], spec.get("font"), spec["text_height"], spec["text_depth"])
    from ..geometry.meshes import load_mesh

    return load_mesh(spec["mesh"])
