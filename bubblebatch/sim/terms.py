"""The registry of bubble force terms: which ones a shot needs, why, and how each is built.

The stage plan asks :func:`term_plan` which terms run; :func:`build_terms` imports and builds only
those, so a term a shot does not use is neither imported nor compiled. The order here is the order in
which the forces are summed. The registry sits above both the bubbles and their control, whose terms it
builds and hands to the bubble stage.
"""

from __future__ import annotations

from ..bubbles.forces import ForceTerm

TERM_ORDER = ("pressure", "drag", "buoyancy", "shape", "vorticity", "targets", "curves")


def _why(cfg: dict) -> dict[str, tuple[bool, str]]:
    b, w = cfg["bubbles"], cfg["water"]
    targets, curves = cfg["targets"], cfg["curves"]
    shaped = b["shape"] == "wellek" and w["surface_tension"] > 0
    return {
        "pressure": (True, f"SPH pressure eq. (3), k = {b['pressure_k']:g} m^2/s^2, cohesion {b['cohesion']:g}, "
                     + ("explicit" if b["pressure"] == "paper" else "implicit (linearised backward Euler)")),
        "drag": (True, f"{b['drag']} drag eqs. (7)-(8) on the {b['drag_distribution'].replace('_', ' ')}"),
        "buoyancy": (w["gravity"] > 0, f"buoyancy, g = {w['gravity']:g} m/s^2" if w["gravity"] > 0
                     else "water.gravity = 0"),
        "shape": (shaped, f"shape matching toward the Wellek ellipsoid, {b['shape_stiffness']:g} x Lamb's "
                  f"frequency, damping ratio {b['shape_damping']:g}" if shaped else
                  "bubbles.shape = paper" if b["shape"] == "paper" else "water.surface_tension = 0"),
        "vorticity": (b["vorticity"] > 0, f"SPH vorticity confinement, epsilon = {b['vorticity']:g} 1/s"
                      if b["vorticity"] > 0 else "bubbles.vorticity = 0"),
        "targets": (bool(targets), f"{len(targets)} target shape(s): -alpha grad phi + (1 - alpha) f_a, "
                    "eqs. (4)-(6)" if targets else "no [[targets]]"),
        "curves": (bool(curves), f"{len(curves)} curve(s): f_curve = -mu g'/|g'| on parallel paths, eq. (9)"
                   if curves else "no [[curves]]"),
    }


def term_plan(cfg: dict) -> list[tuple[str, bool, str]]:
    """(name, runs, why) for every term, in summation order."""
    why = _why(cfg)
    return [(name, *why[name]) for name in TERM_ORDER]


def build_terms(cfg: dict, names: list[str]) -> list[ForceTerm]:
    """The named terms, built in summation order; control terms are imported only when named."""
    out: list[ForceTerm] = []
    for name in TERM_ORDER:
        if name not in names:
            continue
        if name == "pressure":
            from ..bubbles.forces import PressureCohesion as cls
        elif name == "drag":
            from ..bubbles.forces import Drag as cls
        elif name == "buoyancy":
            from ..bubbles.forces import Buoyancy as cls
        elif name == "shape":
            from ..bubbles.shape import ShapeMatching as cls
        elif name == "vorticity":
            from ..bubbles.forces import VorticityConfinement as cls
        elif name == "targets":
            from ..control.targets import TargetControl as cls
        else:
            from ..control.curves import CurveControl as cls
        out.append(cls(cfg))
    return out
