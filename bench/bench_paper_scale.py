"""A shot at the paper's scale in still water: ~16k air particles in ~500 bubbles of 4 mm, 24 fps.

Measures frames per second of wall time, substeps per frame, where a substep's time goes, and what the
time step costs in accuracy: the rise speed and aspect ratio (minor/major semi-axis) of the whole bubbles,
beside the same figures for other time-step settings, all in one run.

    python -m bench paper_scale            (or: make bench)
    python -c "from bench.bench_paper_scale import main; main(['--frames', '12'])"
Figures are also written to bench/out/paper_scale.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from bubblebatch.bubbles import clusters
from bubblebatch.bubbles.neighbours import find_neighbours
from bubblebatch.io import rundir
from bubblebatch.shot.load import parse_shot_text
from bubblebatch.sim.run import Simulation, initial_state

OUT = Path(__file__).parent / "out"

# A 20 x 60 x 20 cm tank; a box emitter 12 x 1 x 12 cm on the floor releases 500 bubbles of 4 mm over the
# first 6 frames (33 particles each at the default 0.5 mm particles), which rise ~0.25 m in a second.
PAPER_SCALE = """
[shot]
name = "paper_scale"
fps = 24
frame_start = 1
frame_end = {frame_end}
seed = 11

[domain]
min = [0.0, 0.0, 0.0]
max = [0.2, 0.6, 0.2]
voxel_size = 0.01
up_axis = "y"

[water]
fill_level = 0.58

[[emitters]]
type = "box"
min = [0.04, 0.01, 0.04]
max = [0.16, 0.02, 0.16]
rate = 2000.0
size = "fixed"
diameter_mm = 4.0
frame_end = 7

[output]
dir = "run"
particles = []
grids = []
checkpoint_every = 1000
"""

# Time-step settings compared with the default (the implicit pressure at cfl 2, force_cfl 1), as overrides
# of the solver and bubble keys: the paper's explicit eq. (3) at its own defaults (cfl 0.5, force_cfl 0.25)
# and at larger steps, the paper's bubble shape (no shape term, and by default the paper's pressure with it)
# beside the default Wellek shape matching.
VARIANTS = {
    "default": [],
    "shape_paper": ['bubbles.shape="paper"'],
    "implicit+cfl_1": ["solver.cfl=1.0"],
    "implicit+cfl_0.5+force_0.25": ["solver.cfl=0.5", "solver.force_cfl=0.25"],
    "paper": ["bubbles.pressure=paper"],
    "paper+cfl_1+force_1": ["bubbles.pressure=paper", "solver.cfl=1.0", "solver.force_cfl=1.0"],
}


def bubble_figures(state, cfg: dict, d_mm: float = 4.0) -> dict:
    """Mean rise speed (m/s) and aspect ratio of the bubbles holding at least 90 % of a d_mm bubble's air,
    and the air's mean SPH density over its rest density (1 = the air keeps its volume)."""
    p = state.particles
    support = 4 * p.radius
    nb = find_neighbours(p.x, support, mass=cfg["water"]["air_density"] * p.volume)  # and the density
    rho = nb.density
    comp, nc = clusters.connected_components(p.x, support, nb.offsets, nb.indices, clusters.LINK_FRACTION)
    m = clusters.moments(comp, nc, p.x, p.v, p.volume)
    axes, _ = clusters.principal_axes(comp, nc, p.x, p.volume, m.centre)
    whole = m.volume >= 0.9 * np.pi / 6 * (d_mm * 1e-3) ** 3
    interior = np.diff(nb.offsets) >= np.median(np.diff(nb.offsets))  # the surface layer reads low
    return {"bubbles": int(nc), "whole_bubbles": int(whole.sum()),
            "density_ratio": float(np.mean(rho[interior]) / cfg["water"]["air_density"]),
            "rise_m_s": float(np.mean(m.velocity[whole, 1])) if whole.any() else float("nan"),
            "aspect": float(np.mean(axes[whole, 0] / axes[whole, 2])) if whole.any() else float("nan")}


def run_variant(overrides: list[str], frames: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "paper_scale.toml"
        shot = parse_shot_text(PAPER_SCALE.format(frame_end=1 + frames), path, list(overrides))
        sim = Simulation(shot, Path(tmp) / "run", initial_state(shot.cfg))
        (Path(tmp) / "run").mkdir()
        stats = rundir.StatsLog(Path(tmp) / "run" / "stats.jsonl")
        t0 = time.perf_counter()
        sim.run(shot.cfg["shot"]["frame_end"], stats)
        wall = time.perf_counter() - t0
        records = [json.loads(ln) for ln in stats.path.read_text().splitlines() if ln.strip()]
        figures = bubble_figures(sim.state, shot.cfg)
    late = records[len(records) // 2:]  # after the emitter stopped and the first frames' compile
    phases: dict[str, float] = {}
    for r in late:
        for k, v in r["wall"].items():
            if k.startswith("bubbles."):
                phases[k[8:]] = phases.get(k[8:], 0.0) + v
    sub = sum(r["bubble_substeps"] for r in late)
    return {"overrides": overrides, "frames": frames, "wall_s": wall,
            "particles": records[-1]["particles"], **figures,
            "frame_s": statistics.median(r["wall_frame"] for r in late),
            "substeps_per_frame": statistics.median(r["bubble_substeps"] for r in late),
            "dt_min_ms": 1e3 * min(r["dt_min"] for r in late),
            "pressure_iterations": statistics.median(r.get("pressure_iterations_mean", 0.0) for r in late),
            "substep_ms": {k: round(1e3 * v / max(sub, 1), 3) for k, v in sorted(phases.items())}}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bench_paper_scale")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args(argv if argv is not None else [])
    OUT.mkdir(exist_ok=True)
    print(f"paper-scale still water: {args.frames} frames at 24 fps (medians over the second half)")
    print(f"  {'variant':30s} particles  bubbles  frame s  frames/s  substeps/frame  dt_min ms  rise m/s  aspect"
          "  rho/rho0")
    rows = []
    for name in args.variants.split(","):
        r = run_variant(VARIANTS[name], args.frames)
        r["variant"] = name
        rows.append(r)
        print(f"  {name:30s} {r['particles']:9d}  {r['whole_bubbles']:7d}  {r['frame_s']:7.3f}  {1 / r['frame_s']:8.2f}"
              f"  {r['substeps_per_frame']:14.0f}  {r['dt_min_ms']:9.3f}  {r['rise_m_s']:8.4f}  {r['aspect']:6.3f}  {r['density_ratio']:8.3f}")
        print(f"  {'':30s} per substep, ms: {r['substep_ms']}; implicit pressure iterations "
              f"{r['pressure_iterations']:.1f}")
    (OUT / "paper_scale.json").write_text(json.dumps(rows, indent=2))
    print(f"written {OUT / 'paper_scale.json'}")


if __name__ == "__main__":
    main()
