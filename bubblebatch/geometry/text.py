"""Text shapes: a word's glyph outlines, holes kept, extruded into one closed mesh.

matplotlib's TextPath gives the outlines (curves flattened to polygons); shapely joins them by the
even-odd rule (the inside of an "O" is a hole, the dot of an "i" a body of its own); trimesh extrudes
each polygon with mapbox-earcut triangulating its caps. The mesh's local frame: baseline along +x from
x = 0, capitals up +y from y = 0 to ``height``, extruded along z from -depth/2 to depth/2.
"""

from __future__ import annotations

import functools
from pathlib import Path


def default_font() -> str:
    """DejaVu Sans Bold, which ships with matplotlib."""
    import matplotlib

    return str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans-Bold.ttf")


def glyph_polygons(text: str, font: str, height: float):
    """The text's outline as a shapely (Multi)Polygon in metres, capitals ``height`` tall."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextPath
    from shapely.geometry import Polygon

    prop = FontProperties(fname=font)
    cap = TextPath((0, 0), "H", size=1.0, prop=prop).get_extents().height  # cap height at size 1
    path = TextPath((0, 0), text, size=height / cap, prop=prop)
    shape = Polygon()
    for ring in path.to_polygons(closed_only=True):
        if len(ring) >= 4:
            shape = shape.symmetric_difference(Polygon(ring).buffer(0))  # even-odd: holes stay holes
    return shape


def text_mesh(text: str, font: str | None, height: float, depth: float):
    """A closed trimesh of ``text``: one watertight body per connected glyph part (a copy of the one built
    for these arguments, which validation and the run both ask for)."""
    return _built_text_mesh(text, font or default_font(), float(height), float(depth)).copy()


@functools.lru_cache(maxsize=16)
def _built_text_mesh(text: str, font: str, height: float, depth: float):
    import trimesh

    shape = glyph_polygons(text, font, height)
    parts = [shape] if shape.geom_type == "Polygon" else list(shape.geoms)
    parts = [p for p in parts if p.area > 0]
    if not parts:
        raise ValueError(f"text {text!r} has no outline to extrude")
    bodies = [trimesh.creation.extrude_polygon(p, depth, engine="earcut") for p in parts]
    mesh = trimesh.util.concatenate(bodies)
    mesh.apply_translation([0.0, 0.0, -0.5 * depth])
    return mesh


def validate_font(font: str) -> str | None:
    """Why ``font`` cannot be used for text targets, or None."""
    if not Path(font).is_file():
        return "font file not found"
    try:
        from matplotlib.font_manager import FontProperties
        from matplotlib.textpath import TextPath

        TextPath((0, 0), "H", size=1.0, prop=FontProperties(fname=font))
    except Exception as e:  # matplotlib/freetype raise several types for unreadable fonts
        return f"cannot read it as a font ({type(e).__name__}: {e})"
    return None

