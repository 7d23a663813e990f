"""Target-shape control (Kim et al. 2012 §4.1), the ``targets`` force term.

    f_ctl = strength w(t) [ -alpha n + (1 - alpha) attraction f_a ],   eq. (4)
    alpha = clamp(k_ctl phi_p, 0, 1) for phi_p > 0, else 0,          eq. (5)

with phi_p = phi_shape at the air particle (m), n = grad phi_shape / |grad phi_shape| (the SDF's gradient,
``sdf.ShapeField``) and f_a the attraction toward the control particles, eq. (6) (``attraction``).
The paper leaves alpha unbounded; beyond 1 the attraction's weight (1 - alpha) would turn negative
and push away, so alpha is clamped to [0, 1]. Beyond the paper, ``hold`` cancels that fraction of
each particle's buoyancy where the shape holds it, weighted (1 - alpha) w(t): with buoyancy alone
inside, air piles up under the shape's top and leaves its bottom empty, so the attraction's density
weighting cannot spread it; ``hold = 0`` is eq. (4) alone. w(t) is the target's window (``keyframes.Window``):
exactly 0 before its start and after its release, when the term adds nothing. The result is an
acceleration (N/kg) on every air particle, so bubbles deform and merge into the shape.

The shape, its SDF and its control particles are built once, in the target's own coordinates; an
animated position, rotation and scale moves them as a rigid transform with uniform scale.
"""

from __future__ import annotations

import math

import numpy as np

from ..bubbles.forces import ForceContext, ForceTerm
from ..model.state import SimState
from . import metrics
from .attraction import AttractionField
from ..geometry.placement import Animation
from .window import Window, window_for
from .sdf import ShapeField
from .shape import target_mesh

# the SDF grid reaches this far past the mesh (m, world): alpha saturates at 1/k_ctl, the attraction at h
SDF_MARGIN_CELLS = 4
# ... but at most this many cells (a k_ctl of a few 1/m would ask for a grid of tens of millions of cells):
# a point past the grid takes its nearest point from the triangles of the border cells nearest it, whose
# distance is then within (margin + cell) / distance of the true one (bubblebatch.geometry.closest)
SDF_MAX_REACH_CELLS = 32


class Target:
    """One [[targets]] table, built: mesh, SDF, control particles, animation and window."""

    def __init__(self, spec: dict, shot: dict, index: int, seed: int):
        self.spec = spec
        self.name = spec["name"] or f"target{index}"
        self.animation = Animation.from_spec(spec)
        self.window: Window = window_for(spec, shot)
        self.fps, self.frame0 = shot["fps"], shot["frame_start"]
        s_min, s_max = self.animation.scale_range()
        self.mesh = target_mesh(spec)
        spacing_local = spec["control_spacing"] / s_max  # world spacing <= control_spacing at every scale
        dx = (spec["sdf_voxel_size"] or 0.5 * spec["control_spacing"]) / s_max
        reach = max(1.0 / spec["k_ctl"] if spec["k_ctl"] > 0 else 0.0, spec["kernel_radius"]) / s_min
        reach = min(reach, SDF_MAX_REACH_CELLS * dx)
        self.field = ShapeField.from_mesh(self.mesh, dx, reach + SDF_MARGIN_CELLS * dx)
        self.ctrl_local = control_particles(self.field, spacing_local, seed, index)
        self.attract = AttractionField(self.ctrl_local, spacing_local, spec["kernel_radius"], s_min)
        self.density_weighted = True  # beta_i of eq. (6) from the air density at c_i (else beta_i = 1)
        self.surface_local = metrics.surface_samples(self.mesh, spec["control_spacing"] / s_max, seed, index)

    def frame_at(self, t: float) -> float:
        """The shot's (fractional) frame number at time t (s since frame_start)."""
        return self.frame0 + t * self.fps

    def acceleration(self, x: np.ndarray, volume: np.ndarray, t: float, lift: np.ndarray | None = None) -> np.ndarray:
        """f_ctl (n, 3), m/s^2, at world positions x (the window's weight included), plus the hold:
        ``hold`` (1 - alpha) times minus ``lift``, each particle's buoyancy acceleration (n, 3), if given."""
        w = self.window.weight(t)
        out = np.zeros_like(x)
        if w == 0.0 or len(x) == 0:
            return out
        place = self.animation.at(self.frame_at(t))
        local = place.to_local(x)
        phi_l, n_l = self.field.sample(local)
        phi = phi_l * place.scale
        alpha = np.clip(self.spec["k_ctl"] * phi, 0.0, 1.0)  # eq. (5), clamped
        fa_l, _ = self.attract.attraction(local, volume, place.scale, self.density_weighted)
        local_f = -alpha[:, None] * n_l + ((1.0 - alpha) * self.spec["attraction"])[:, None] * fa_l  # eq. (4)
        out = (self.spec["strength"] * w) * place.vectors_to_world(local_f)
        if lift is not None and self.spec["hold"] > 0:
            out -= (w * self.spec["hold"] * (1.0 - alpha))[:, None] * lift
        return out


def control_particles(field: ShapeField, spacing: float, seed: int, index: int) -> np.ndarray:
    """Control particles c_i inside the shape: a lattice of ``spacing`` over its grid, each point jittered
    by up to a quarter spacing per axis (PCG64 from (seed, index)), kept where phi_shape < 0."""
    lo = field.origin
    hi = field.origin + np.array(field.phi.shape) * field.dx
    axes = [np.arange(lo[a] + 0.5 * spacing, hi[a], spacing) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x7A, index])))
    pts = pts + rng.uniform(-0.25, 0.25, pts.shape) * spacing
    phi, _ = field.sample(pts)
    return np.ascontiguousarray(pts[phi < 0.0])


class TargetControl(ForceTerm):
    """Every [[targets]] table of the shot as one term; targets whose windows overlap add up (a morph)."""

    name = "targets"
    kind = "acceleration"

    def __init__(self, cfg: dict):
        self.cfg = cfg
        seed = cfg["shot"]["seed"]
        self.targets = [Target(t, cfg["shot"], i, seed) for i, t in enumerate(cfg["targets"])]
        self.particle_radius = cfg["bubbles"]["particle_radius"]
        w = cfg["water"]
        self.buoyancy = (w["density"] - w["air_density"]) * w["gravity"]  # N/m^3: buoyancy per air volume

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        acc = np.zeros((ctx.n, 3))
        lift = np.zeros((ctx.n, 3))
        lift[:, ctx.up] = self.buoyancy * ctx.volume / ctx.inertia
        for tg in self.targets:
            if tg.window.weight(ctx.time) > 0.0:
                acc += tg.acceleration(ctx.x, ctx.volume, ctx.time, lift)
        return acc

    def frame_stats(self, state: SimState) -> dict:
        """Per target: its weight and the shape metrics (``metrics.target_metrics``); t90 is kept in the state."""
        kept = state.stage_state.setdefault(self.name, {})
        t90 = kept.get("t90", np.full(len(self.targets), np.nan))
        p, t = state.particles, state.clock.time
        out = []
        for i, tg in enumerate(self.targets):
            m = metrics.target_metrics(tg, p.x, p.volume, t, self.particle_radius)
            w = tg.window.weight(t)
            if w > 0 and math.isnan(t90[i]) and m["inside"] is not None and m["inside"] >= 0.9:
                t90[i] = t - tg.window.t_on
            m["t90"] = None if math.isnan(t90[i]) else round(float(t90[i]), 6)
            out.append({"name": tg.name, "weight": round(w, 6), **m})
        kept["t90"] = t90
        return {"targets": out}
