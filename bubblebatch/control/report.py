"""What ``validate`` says of a shot's targets: volume, control particles, the air that can fill them.

The air an emitter delivers by a time T is rate x (emitting time before T) x the mean bubble volume
of its size distribution (fixed: pi d^3 / 6; uniform and clipped lognormal: the mean of d^3 by
quadrature). Bubbles that burst or rise past a target before it pulls are not subtracted: the figure
is an upper bound, and a target with less than half its volume on offer gets a warning.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry.placement import placed_bounds
from .window import window_for


def mean_bubble_volume(e: dict) -> float:
    """Mean volume (m^3) of one bubble of emitter ``e``."""
    if e["size"] == "fixed":
        return math.pi / 6.0 * (e["diameter_mm"] * 1e-3) ** 3
    lo, hi = e["diameter_min_mm"] * 1e-3, e["diameter_max_mm"] * 1e-3
    if e["size"] == "uniform":
        return math.pi / 6.0 * ((hi ** 4 - lo ** 4) / (4.0 * (hi - lo)) if hi > lo else lo ** 3)
    z = np.linspace(-8.0, 8.0, 4001)
    pdf = np.exp(-0.5 * z * z)
    d = np.clip(e["diameter_mm"] * 1e-3 * np.exp(e["sigma"] * z), lo, hi)
    return float(math.pi / 6.0 * (pdf * d ** 3).sum() / pdf.sum())


def air_delivered(cfg: dict, t_end: float) -> float:
    """Rest volume of air (m^3) the shot's emitters emit from the start to time ``t_end`` (s)."""
    shot = cfg["shot"]
    t_last = (shot["frame_end"] - shot["frame_start"]) / shot["fps"]
    total = 0.0
    for e in cfg["emitters"]:
        w = window_for(e, shot)
        on, off = w.t_on, min(w.t_off, t_last, t_end)
        total += e["rate"] * max(0.0, off - on) * mean_bubble_volume(e)
    return total


def target_lines(cfg: dict, targets: list | None = None) -> tuple[list[str], list[str]]:
    """(lines, warnings) describing every target of a validated shot: the ``targets`` a run has built
    (control.targets.Target, in the shot's order), or each built here once."""
    from .targets import Target

    lines, warnings = [], []
    up = "xyz".index(cfg["domain"]["up_axis"])
    fill = cfg["water"]["fill_level"]
    for i, spec in enumerate(cfg["targets"]):
        tg = targets[i] if targets is not None else Target(spec, cfg["shot"], i, cfg["shot"]["seed"])
        s0 = tg.animation.at(tg.frame_at(tg.window.t_on)).scale
        volume = float(tg.mesh.volume) * s0 ** 3
        before = air_delivered(cfg, tg.window.t_on)
        during = air_delivered(cfg, tg.window.t_off) - before
        lines.append(f"target {tg.name}: {volume * 1e6:.2f} cm^3, {len(tg.ctrl_local)} control particles; "
                     f"emitters deliver {before * 1e6:.2f} cm^3 of air before its window and "
                     f"{during * 1e6:.2f} cm^3 during it")
        where = f"targets[{i}]"
        if before + during < 0.5 * volume:
            warnings.append(f"{where}: the emitters deliver {(before + during) * 1e6:.2f} cm^3 of air by the end "
                            f"of the target's window, under half its {volume * 1e6:.2f} cm^3: it will not fill")
        if fill is not None:
            top = max(b[up] for _, _, b in placed_bounds(tg.mesh.bounds, tg.animation))
            if top > fill:
                warnings.append(f"{where}: the target reaches {top:g} m along {cfg['domain']['up_axis']}, above the "
                                f"water surface at {fill:g} m, where bubbles burst")
    return lines, warnings
