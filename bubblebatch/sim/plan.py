"""The stage plan: which stages and bubble force terms a shot needs, which it skips and why.

A stage or term the shot does not need is neither built nor imported, so its kernels are never compiled.
"""

from __future__ import annotations

from dataclasses import dataclass

from .terms import build_terms, term_plan
from ..model.colliders import Colliders
from ..model.water_field import StillWater, WaterField


@dataclass(frozen=True)
class PlanEntry:
    stage: str
    runs: bool
    why: str
    kind: str = "stage"  # "stage", or "term": a force term of the bubble stage (bubblebatch.sim.terms)


def stage_plan(cfg: dict) -> list[PlanEntry]:
    b, w = cfg["bubbles"], cfg["water"]
    emitting = [e for e in cfg["emitters"] if e["rate"] > 0]
    plan = []
    if emitting:
        plan.append(PlanEntry("bubbles", True, f"{len(emitting)} emitter(s): emit, integrate, burst"
                                              + (", slide along the colliders" if w["colliders"] else "")))
    else:
        plan.append(PlanEntry("bubbles", False, "no emitter with a rate above 0"))
    surface = []
    if w["fill_level"] is not None:
        surface.append(f"fill level {w['fill_level']:g} m")
    for key in ("boxes", "spheres", "meshes"):
        if w[key]:
            surface.append(f"{len(w[key])} {key if len(w[key]) != 1 else {'boxes': 'box'}.get(key, key[:-1])}")
    if w["colliders"]:
        surface.append(f"{len(w['colliders'])} collider{'s' if len(w['colliders']) != 1 else ''}")
    moving = bool(w["boxes"] or w["spheres"] or w["meshes"]) or (b["two_way"] and bool(emitting))
    if b["two_way"] and emitting and w["dynamics"] != "off":
        surface.append("two-way coupled to the bubbles")
    if w["dynamics"] == "on" or (w["dynamics"] == "auto" and moving):
        plan.append(PlanEntry("water", True, f"grid solve ({', '.join(surface) or 'no water'}): {w['advection']} "
                                             f"advection, {w['surface']} surface, MGPCG pressure"))
    else:
        why = "water.dynamics = off" if w["dynamics"] == "off" else "nothing moves it"
        plan.append(PlanEntry("water", False, "water at rest (" + (", ".join(surface) or "no water") +
                              f"): {why}, so no grid solve"))
    for name, runs, why in term_plan(cfg):
        plan.append(PlanEntry(name, runs and bool(emitting), why if emitting or not runs else "no bubbles",
                              kind="term"))
    return plan


def planned_terms(plan: list[PlanEntry]) -> list[str]:
    return [e.stage for e in plan if e.kind == "term" and e.runs]


def bubble_stage(cfg: dict, water: WaterField, **kw):
    """A bubble stage on its own (tests, benches) with the force terms the shot's plan runs."""
    from ..bubbles.stage import BubbleStage

    names = [name for name, runs, _ in term_plan(cfg) if runs]
    return BubbleStage(cfg, water, build_terms(cfg, names), **kw)


def water_field(cfg: dict, colliders: Colliders | None = None) -> WaterField:
    return StillWater.from_shot(cfg, colliders)


def build_stages(cfg: dict, plan: list[PlanEntry], state) -> list:
    """The planned stages, water first (the bubbles read its velocity and surface)."""
    stages = []
    runs = {e.stage for e in plan if e.runs and e.kind == "stage"}
    colliders = Colliders.from_shot(cfg)  # once, for all stages
    water: WaterField = water_field(cfg, colliders)
    if "water" in runs:
        from ..water.stage import WaterStage  # imported only when planned: no compile otherwise

        water = WaterStage(cfg, state, colliders)
        stages.append(water)
    if "bubbles" in runs:
        from ..bubbles.stage import BubbleStage

        bubbles = BubbleStage(cfg, water, build_terms(cfg, planned_terms(plan)), subcycle="water" in runs,
                              colliders=colliders)
        stages.append(bubbles)
        if "water" in runs and cfg["bubbles"]["two_way"]:
            water.coupling_source = bubbles
    return stages
