"""The bubble forces as named terms over one shared context.

Each substep the bubble stage builds a :class:`ForceContext` once (neighbours, SPH density, bubble
clusters and their moments, the water velocity at the bubble centres, the time), and every term the
stage plan chose evaluates on it. A term returns either forces in N (``kind = "force"``, divided by the
particles' inertia with the others) or accelerations in m/s² = N/kg (``kind = "acceleration"``, the
control terms, whose strengths are accelerations). The sum of the forces is taken in the plan's order
before the division, so the result does not depend on how the terms are grouped.

The built-in terms: eq. (3) pressure with cohesion, the upper-surface drag of eqs. (7)-(8), buoyancy
and SPH vorticity confinement (Hong et al. 2008). The control terms live in ``bubblebatch.control``.
A term that keeps state across substeps stores it in ``state.stage_state[term.name]`` (name -> arrays,
checkpointed and digested with the rest), updated only in :meth:`ForceTerm.advance`, so that
evaluating a term is a pure function of the state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.state import SimState
from . import clusters, drag, sph
from .neighbours import Neighbours


@dataclass
class ForceContext:
    """What every term of one substep reads; built once per ``BubbleStage.prepare``."""

    state: SimState
    time: float                 # s since shot.frame_start: the start of this (sub)substep
    frame: int                  # the frame being computed (state.clock.frame + 1)
    up: int                     # index of the up axis
    x: np.ndarray               # (n, 3) positions, m
    v: np.ndarray               # (n, 3) velocities, m/s
    radius: np.ndarray          # (n,) particle radius r_i, m
    volume: np.ndarray          # (n,) rest volume V0_i, m^3
    mass: np.ndarray            # (n,) rho_air V0_i, kg
    inertia: np.ndarray         # (n,) (rho_air + C_m rho_water) V0_i, kg
    support: np.ndarray         # (n,) kernel support H_i = 4 r_i, m
    nbrs: Neighbours            # symmetric CSR neighbour lists within max(H_i, H_j)
    rho: np.ndarray             # (n,) SPH density, kg/m^3
    comp: np.ndarray            # (n,) bubble (component) index 0..nc-1
    nc: int                     # number of bubbles
    bubble: np.ndarray          # (n,) bubble id after this substep's relabelling
    bubble_ids: np.ndarray      # (nc,) bubble id of each component
    moments: clusters.BubbleMoments  # per-bubble volume, centre p+, velocity v+
    u_centre: np.ndarray        # (nc, 3) water velocity at each bubble centre u+, m/s

    @property
    def n(self) -> int:
        return len(self.x)


class ForceTerm:
    """One named force on the air particles (see the module docstring for the contract)."""

    name: str = ""
    kind: str = "force"  # "force" (N) or "acceleration" (m/s^2)

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        """(n, 3) forces or accelerations on every particle; must not change the state."""
        raise NotImplementedError

    def spring_rates(self, ctx: ForceContext) -> tuple[np.ndarray, np.ndarray] | None:
        """Per bubble (nc,): omega^2 (1/s^2) and 2 zeta omega (1/s) of the spring-damper this term puts on each
        particle's offset from its bubble's centre, for the integrator to take implicitly
        (bubblebatch.bubbles.springs); None for a term without one."""
        return None

    def advance(self, ctx: ForceContext, state: SimState, dt: float) -> None:
        """Update the term's own state after the particles moved by ``dt`` (most terms keep none)."""

    def frame_stats(self, state: SimState) -> dict:
        """Numbers for this frame's ``stats.jsonl`` line (merged into the record)."""
        return {}


class PressureCohesion(ForceTerm):
    """Eq. (3), f_ij = -V_i V_j (P_i + P_j)(grad W(x_ij, r_i) + grad W(x_ij, r_j))/2, P = k rho, plus the
    pairwise cohesion pull (``sph.pressure_cohesion_force``). With ``bubbles.pressure = "implicit"`` the same
    pass also gives the force's Jacobian, kept as ``jacobian`` for the stage's implicit step
    (bubblebatch.bubbles.implicit_pressure)."""

    name = "pressure"

    def __init__(self, cfg: dict):
        self.k = cfg["bubbles"]["pressure_k"]
        self.cohesion = cfg["bubbles"]["cohesion"]
        self.rho_rest = cfg["water"]["air_density"]
        self.implicit = cfg["bubbles"]["pressure"] == "implicit"
        self.c_scale = sph.cohesion_scale(self.cohesion, self.k, self.rho_rest)
        self.jacobian = None

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        if self.implicit:
            from .implicit_pressure import InternalJacobian  # compiled only for a shot that uses it

            f, self.jacobian = InternalJacobian.with_force(
                ctx.x, ctx.mass, ctx.rho, ctx.support, ctx.nbrs.offsets, ctx.nbrs.indices, self.k, self.c_scale)
            return f
        return sph.pressure_cohesion_force(ctx.x, ctx.mass, ctx.rho, ctx.support, ctx.nbrs.offsets,
                                           ctx.nbrs.indices, self.k, self.cohesion, self.rho_rest)


@dataclass
class DragReaction:
    """Each bubble's centre (nc, 3) and the total drag the water exerts on it (nc, 3), N."""

    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    forces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


class Drag(ForceTerm):
    """Eqs. (7)-(8): drag on each bubble's upper (leading) surface, or on all its particles alike; its
    reaction on the water is kept for two-way coupling."""

    name = "drag"

    def __init__(self, cfg: dict):
        b, w = cfg["bubbles"], cfg["water"]
        self.options = dict(mode=b["drag"], distribution=b["drag_distribution"], eta=b["drag_eta"],
                            rho_water=w["density"], rho_air=w["air_density"], viscosity=w["viscosity"],
                            surface_tension=w["surface_tension"], gravity=w["gravity"])
        self.reaction = DragReaction()

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        m = ctx.moments
        f = drag.drag_forces(ctx.x, ctx.v, ctx.radius, ctx.volume, ctx.comp, ctx.nc, m.centre, m.velocity,
                             m.volume, ctx.u_centre, **self.options)
        self.reaction = DragReaction(m.centre, np.stack([np.bincount(ctx.comp, weights=f[:, a], minlength=ctx.nc)
                                                          for a in range(3)], 1))
        return f


class Buoyancy(ForceTerm):
    """(rho_w - rho_a) V_i g along the up axis."""

    name = "buoyancy"

    def __init__(self, cfg: dict):
        w = cfg["water"]
        self.args = (w["density"], w["air_density"], w["gravity"])

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        return drag.buoyancy_forces(ctx.volume, *self.args, ctx.up)


class VorticityConfinement(ForceTerm):
    """SPH vorticity confinement (Hong et al. 2008): a = epsilon H_i (N_i x omega_i)."""

    name = "vorticity"
    kind = "acceleration"

    def __init__(self, cfg: dict):
        self.epsilon = cfg["bubbles"]["vorticity"]

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        o, ix = ctx.nbrs.offsets, ctx.nbrs.indices
        omega = sph.vorticity(ctx.x, ctx.v, ctx.mass, ctx.rho, ctx.support, o, ix)
        return sph.vorticity_confinement(ctx.x, omega, ctx.mass, ctx.rho, ctx.support, o, ix, self.epsilon)
