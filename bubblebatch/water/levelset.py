"""The water level set φ: its ghost layer above an open top, and the entry point of the level-set
operations, imported from here: ``redistance`` (``redistancing``), ``water_volume`` (``volume_measure``)
and ``initial_phi`` (``initial_water``).

φ is cell-centred (see ``sampling``), a signed distance in metres, negative inside the water.
"""

from __future__ import annotations

import numpy as np

from ..geometry.shapes import box_sdf, cell_centres, mesh_sdf, sphere_sdf  # noqa: F401 (re-exported)
from .initial_water import initial_phi  # noqa: F401 (re-exported)
from .redistancing import redistance  # noqa: F401 (re-exported)
from .volume_measure import water_volume  # noqa: F401 (re-exported)


def open_top_ghost(phi: np.ndarray, dx: float, up_axis: int = 1) -> np.ndarray:
    """The layer of φ just above an open top: air, max(φ_top + dx, dx / 2): the top cells' slope
    continued, but never water (at most the top face is the surface).

    Sampling clamps φ to the outermost cells, which is right at a wall (the level set meets it at a
    right angle) but makes an open top an inflow of whatever the top cells hold: a water film at the
    top falling back down traces its departure points above the box, reads its own value and stays
    water, a source that never empties. Used by ``advect.advect_scalar(..., air_above=axis)``.
    """
    top = np.take(phi, [phi.shape[up_axis] - 1], axis=up_axis)
    return np.maximum(top + float(dx), 0.5 * float(dx))
