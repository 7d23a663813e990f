"""What a shot's emitters will make, estimated before anything runs: particles per bubble, particles
in all, their memory, and the frames each emitter covers. Validation refuses shots past the bounds;
``shot_warnings`` names what is legal but does nothing (an emitter window outside the simulated frames).
"""

from __future__ import annotations

import math

import numpy as np

# Peak bytes per air particle while the bubble stage runs: the state (88 B: x, v, radius, volume, pid,
# bubble, birth), the last good frame kept for a retry and the frame written (88 B each), the neighbour
# lists (about 33 neighbours within 4 r on the 2 r lattice: 280 B of int64 indices and offsets), the
# force context and its per-term forces (about 20 (n, 3) and (n,) float64 arrays: 400 B), and the
# exported level set (about 60 voxels per particle near the surface at voxel r / 1.5: 500 B), rounded up.
BYTES_PER_PARTICLE = 2048


def particle_radius_for(radius: float, r_max: float, min_particles: int) -> float:
    """The adaptive particle radius of a bubble of radius ``radius`` (bubblebatch.bubbles.emit's rule)."""
    return min(r_max, radius * (math.pi / (6.0 * min_particles)) ** (1.0 / 3.0))


def particles_per_bubble(diameter_m: float, r_max: float, min_particles: int) -> int:
    """How many particles a bubble of ``diameter_m`` packs: the points of the half-offset cubic lattice of
    spacing 2 r inside its sphere (bubblebatch.bubbles.emit.lattice_ball), counted column by column;
    past 4000 columns a side, its volume over the lattice cell (2 r)³."""
    R = 0.5 * diameter_m
    s = 2.0 * particle_radius_for(R, r_max, min_particles)
    m = int(math.ceil(R / s)) + 1
    if m > 2000:
        return round(math.pi / 6.0 * (2.0 * R / s) ** 3)
    g = (np.arange(-m, m, dtype=np.float64) + 0.5) * s
    left = R * R * (1 + 1e-12) - (g[:, None] ** 2 + g[None, :] ** 2)  # room along z in each column
    left = left[left >= 0]
    # along z the points (k + 0.5) s with ((k + 0.5) s)^2 <= left: both signs, floor(sqrt(left) / s + 0.5) each
    k = np.floor(np.sqrt(left) / s + 0.5)
    k -= (k > 0) & (((k - 0.5) * s) ** 2 > left)  # the last point can fall outside by rounding
    n = int(2 * k.sum())
    return max(n, 1)


def largest_diameter_mm(e: dict) -> tuple[float, str]:
    """(the largest diameter an emitter draws (mm), the key that sets it)."""
    if e["size"] == "fixed":
        return e["diameter_mm"], "diameter_mm"
    return e["diameter_max_mm"], "diameter_max_mm"  # uniform's top, and lognormal's clip


def emitter_frames(shot: dict, e: dict) -> tuple[int, int]:
    """The first and last simulated frame an emitter runs in (first > last: none). Frame
    shot.frame_start is the initial state; frames frame_start + 1 .. frame_end are simulated."""
    lo = e["frame_start"] if e["frame_start"] is not None else shot["frame_start"]
    hi = e["frame_end"] if e["frame_end"] is not None else shot["frame_end"]
    return max(lo, shot["frame_start"] + 1), min(hi, shot["frame_end"])


def emitted_particles(cfg: dict, e: dict) -> int:
    """An upper estimate of the particles an emitter makes over the shot: rate x its time x the
    particles of its largest bubble (none burst)."""
    a, b = emitter_frames(cfg["shot"], e)
    if b < a or e["rate"] <= 0:
        return 0
    seconds = (b - a + 1) / cfg["shot"]["fps"]
    bub = cfg["bubbles"]
    n = particles_per_bubble(largest_diameter_mm(e)[0] * 1e-3, bub["particle_radius"], bub["min_particles"])
    return math.ceil(e["rate"] * seconds) * n


def shot_warnings(cfg: dict) -> list[str]:
    """Legal settings that will do nothing, one line each (``section.key: what``)."""
    out = []
    s = cfg["shot"]
    for i, e in enumerate(cfg["emitters"]):
        a, b = emitter_frames(s, e)
        if e["rate"] > 0 and b < a:
            lo = e["frame_start"] if e["frame_start"] is not None else s["frame_start"]
            hi = e["frame_end"] if e["frame_end"] is not None else s["frame_end"]
            key = "frame_end" if hi <= s["frame_start"] else "frame_start"
            out.append(f"emitters[{i}].{key}: the emitter's frames {lo}-{hi} cover no simulated time, so it "
                       f"emits nothing (frame {s['frame_start']} is the initial state; frames "
                       f"{s['frame_start'] + 1}-{s['frame_end']} are simulated)")
    return out
