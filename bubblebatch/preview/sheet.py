"""The contact sheet: rows of orthographic panels (frame x view), drawn with matplotlib's Agg backend.

Air particles are discs of their radius (at least about a pixel across), coloured by bubble id or speed
and drawn far to near; water is a filled section (the mid-depth slice of φ < 0 where the water moves,
the flat fill level where it is still); the domain box, mesh targets (projected triangles) and curves
(the polyline through their points) are drawn where the shot has them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.cache import read_frame
from .scene import Scene, View, active, placed, view, water_section

PANEL_PX = 200          # default panel width, pixels
MARGIN_PX = 6
TITLE_PX = 16           # one title line
FOOTER_PX = 16
BACKGROUND = "#ffffff"
WATER = "#d7e8f5"
DOMAIN = "#8a8a8a"
TARGET = "#f0c75e"        # a target while it pulls
TARGET_IDLE = "#f7e6b5"   # outside its frame window
CURVE = "#d1495b"


@dataclass
class Row:
    label: str | None           # the variant's name and overrides (a wedge), or None (a single run)
    scene: Scene
    caches: dict[int, Path]     # cached frame -> cache file


@dataclass
class Panel:
    row: int
    frame: int
    view: View
    ax: object
    particles: int = 0


@dataclass
class Sheet:
    fig: object
    width: int
    height: int
    panels: list[Panel] = field(default_factory=list)

    def pixels(self, panel: Panel, points: np.ndarray) -> np.ndarray:
        """(column, row) image pixels of world points (m) in ``panel``, row 0 at the top."""
        pts = np.asarray(points, float).reshape(-1, 3)
        disp = panel.ax.transData.transform(np.stack([pts[:, panel.view.h], pts[:, panel.view.v]], 1))
        return np.stack([disp[:, 0], self.height - disp[:, 1]], 1)


def _layout(n_rows: int, per_row: int, aspect: float, title_lines: int, size):
    """Panel boxes in pixels (x0, y0 from the bottom, w, h of the drawing area) and the figure size."""
    title = TITLE_PX * title_lines
    if size is None:
        pw, ph = PANEL_PX, PANEL_PX * aspect
        width = per_row * (pw + 2 * MARGIN_PX)
        height = n_rows * (ph + title + 2 * MARGIN_PX) + FOOTER_PX
        width, height = int(round(width)), int(round(height))
    else:
        width, height = size
    cell_w = width / per_row
    cell_h = (height - FOOTER_PX) / n_rows
    pw, ph = cell_w - 2 * MARGIN_PX, cell_h - title - 2 * MARGIN_PX
    if pw <= 4 or ph <= 4:
        from ..errors import UserError

        raise UserError(f"--size: {width}x{height} is too small for {n_rows} x {per_row} panels")
    boxes = {}
    for r in range(n_rows):
        for c in range(per_row):
            x0 = c * cell_w + MARGIN_PX
            y0 = height - (r + 1) * cell_h + MARGIN_PX
            boxes[r, c] = (x0, y0, pw, ph)
    return boxes, width, height


def _colours(p, by: str, vmax: float):
    from matplotlib import colormaps

    if by == "speed":
        speed = np.linalg.norm(p.v, axis=1) if len(p) else np.zeros(0)
        return colormaps["viridis"](np.clip(speed / max(vmax, 1e-12), 0.0, 1.0))
    return colormaps["tab10"](p.bubble % 10)


def _draw_panel(ax, sc: Scene, v: View, data, frame: int, colour_by: str, vmax: float, px_w: float) -> None:
    from matplotlib.collections import EllipseCollection, PolyCollection
    from matplotlib.patches import Rectangle

    lo, hi = sc.domain_min, sc.domain_max
    span_h, span_v = hi[v.h] - lo[v.h], hi[v.v] - lo[v.v]
    pad = 0.02 * max(span_h, span_v)
    ax.set_facecolor(BACKGROUND)
    xl, yl = (lo[v.h] - pad, hi[v.h] + pad), (lo[v.v] - pad, hi[v.v] + pad)
    ax.set_xlim(*(xl[::-1] if v.flip_h else xl))
    ax.set_ylim(*(yl[::-1] if v.flip_v else yl))
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)
    section = water_section(data.grids, data.meta, v) if data is not None else None
    if section is not None:
        mask, ext = section
        rgba = np.zeros((*mask.T.shape, 4))
        rgba[mask.T] = (0.843, 0.91, 0.96, 1.0)
        ax.imshow(rgba, origin="lower", extent=ext, interpolation="nearest", zorder=1,
                  aspect="auto")
        ax.set_xlim(*(xl[::-1] if v.flip_h else xl))
        ax.set_ylim(*(yl[::-1] if v.flip_v else yl))
    elif sc.fill_level is not None:
        up = "xyz".index(sc.up_axis)
        if v.v == up:
            ax.add_patch(Rectangle((lo[v.h], lo[v.v]), span_h, sc.fill_level - lo[v.v], color=WATER, lw=0, zorder=1))
        elif v.depth == up:
            ax.add_patch(Rectangle((lo[v.h], lo[v.v]), span_h, span_v, color=WATER, lw=0, zorder=1))
    ax.add_patch(Rectangle((lo[v.h], lo[v.v]), span_h, span_v, fill=False, ec=DOMAIN, lw=0.8, zorder=5))
    for local, spec, f0, f1 in sc.targets:
        on = active(frame, f0, f1)
        tris = placed(local, spec, frame)
        # opaque and not antialiased: the projected triangles overlap and share edges, and must not add up
        ax.add_collection(PolyCollection(tris[:, :, [v.h, v.v]], facecolors=TARGET if on else TARGET_IDLE,
                                         edgecolors="none", antialiased=False, zorder=2))
    for pts, f0, f1 in sc.curves:
        on = active(frame, f0, f1)
        ax.plot(pts[:, v.h], pts[:, v.v], "-o", color=CURVE, lw=1.0, ms=2.0, alpha=1.0 if on else 0.35, zorder=3)
    if data is None or not len(data.particles):
        return
    p = data.particles
    order = np.argsort(v.toward * p.x[:, v.depth], kind="stable")  # far first, near on top
    xy = np.stack([p.x[order, v.h], p.x[order, v.v]], 1)
    d = 2.0 * np.maximum(p.radius[order], 0.6 * (span_h + 2 * pad) / max(px_w, 1.0))
    ax.add_collection(EllipseCollection(d, d, np.zeros(len(d)), units="xy", offsets=xy,
                                        offset_transform=ax.transData, facecolors=_colours(p, colour_by, vmax)[order],
                                        edgecolors="none", linewidths=0, zorder=4))


def render_sheet(rows: list[Row], frames: list[int], views: list[str], *, size=None, colour_by: str = "bubble",
                 per_row: int | None = None) -> Sheet:
    """Draw the sheet: one row per Row for a wedge (frames x views across), else the frames x views
    panels wrapped ``per_row`` to a row (default: 6 panels, whole frames)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    wedge = any(r.label for r in rows)
    vs = [view(n, rows[0].scene.up_axis) for n in views]
    cells = []  # (row index, col, frame, view)
    if wedge:
        per = len(frames) * len(vs)
        for ri in range(len(rows)):
            cells += [(ri, fi * len(vs) + vi, f, v) for fi, f in enumerate(frames) for vi, v in enumerate(vs)]
        n_rows = len(rows)
    else:
        flat = [(f, v) for f in frames for v in vs]
        per = per_row or min(len(flat), max(1, 6 // len(vs)) * len(vs))
        cells = [(i // per, i % per, f, v) for i, (f, v) in enumerate(flat)]
        n_rows = math.ceil(len(flat) / per)
    sc0 = rows[0].scene
    span = sc0.domain_max - sc0.domain_min
    aspect = max(span[v.v] / span[v.h] for v in vs)
    boxes, width, height = _layout(n_rows, per, aspect, 2 if wedge else 1, size)

    data = {}
    for ri, row in enumerate(rows):
        for f in frames:
            if f in row.caches:
                data[ri, f] = read_frame(row.caches[f])
    vmax = max([float(np.linalg.norm(d.particles.v, axis=1).max()) for d in data.values() if len(d.particles)],
               default=0.0)

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
    FigureCanvasAgg(fig)
    sheet = Sheet(fig, width, height)
    for ri, col, f, v in cells:
        x0, y0, w, h = boxes[ri if not wedge else ri, col]
        ax = fig.add_axes([x0 / width, y0 / height, w / width, h / height])
        d = data.get((ri if wedge else 0, f))
        _draw_panel(ax, rows[ri if wedge else 0].scene, v, d, f, colour_by, vmax, min(w, h / aspect))
        if d is None:
            title = f"frame {f}: not cached"
        else:
            title = f"frame {f}  {d.time:.2f} s  {len(d.particles)} particles"
        if len(vs) > 1:
            title += f"  {v.name}"
        if wedge:
            title = ((rows[ri].label or "") if col == 0 else "") + "\n" + title
        ax.set_title(title, fontsize=7, loc="left", pad=2)
        sheet.panels.append(Panel(ri, f, v, ax, 0 if d is None else len(d.particles)))
    foot = "colour: bubble id" if colour_by == "bubble" else f"colour: speed 0 to {vmax:.2f} m/s (viridis)"
    fig.text(MARGIN_PX / width, 3 / height, foot, fontsize=7, color="#555555")
    fig.canvas.draw()
    return sheet


def save_png(sheet: Sheet, path: Path) -> None:
    """Write the drawn sheet as a PNG of exactly ``width`` x ``height`` pixels, atomically."""
    from matplotlib.image import imsave

    from ..io.atomic import atomic_path

    rgba = np.asarray(sheet.fig.canvas.buffer_rgba())
    with atomic_path(Path(path), durable=False) as tmp:
        imsave(tmp, rgba[:, :, :3], format="png")
