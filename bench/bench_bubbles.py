"""Bubble benchmarks: step time against particle count, and accuracy (terminal velocity, aspect ratio)
against diameter, for the paper's shape (bubbles.shape = "paper") and the Wellek shape matching beside
each other, and against particles per bubble, each beside its run time.

    python -m bench bubbles            (or: make bench)
Figures are also written to bench/out/bubbles.json.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bubblebatch.bubbles import clusters, emit
from bubblebatch.bubbles.neighbours import NeighbourList, find_neighbours
from bubblebatch.sim.plan import bubble_stage
from bubblebatch.model.particles import AirParticles
from bubblebatch.model.state import Clock, SimState
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import parse_shot_text

OUT = Path(__file__).parent / "out"
REFERENCE = Path(__file__).parents[1] / "tests" / "data" / "bubble_rise.csv"  # Fan & Tsuchiya (1990); source in its header
TANK = """
[domain]
min = [-0.3, 0.0, -0.3]
max = [0.3, 0.6, 0.3]
voxel_size = 0.02
[water]
fill_level = 0.59
"""


def plume_state(n_target: int, cfg: dict, d_mm: float = 6.0) -> SimState:
    """Bubbles of d_mm (6 mm: 136 particles, 4 mm: 32) on a jittered grid 9 mm apart, ~n_target particles."""
    x, v, r, vol = emit.pack_bubble([0, 0, 0], d_mm * 1e-3, [0, 0.2, 0], cfg["bubbles"]["particle_radius"],
                                    cfg["bubbles"]["min_particles"])
    per = len(x)
    nb = max(1, n_target // per)
    side = math.ceil(nb ** (1 / 3))
    rng = np.random.default_rng(0)
    centres = [np.array([i, j, k]) * 0.009 + [-0.1, 0.05, -0.1] + rng.uniform(-5e-4, 5e-4, 3)
               for i in range(side) for j in range(side) for k in range(side)][:nb]
    cat = lambda a: np.concatenate(a)  # noqa: E731
    X = cat([x + c for c in centres])
    n = len(X)
    return SimState(Clock(0, 0.0), AirParticles({
        "x": X, "v": np.tile(v, (nb, 1)), "radius": np.tile(r, nb), "volume": np.tile(vol, nb),
        "pid": np.arange(n), "bubble": np.repeat(np.arange(nb), per), "birth": np.zeros(n)}),
        next_pid=n, next_bubble=nb)


def step_timing(n_target: int, repeats: int = 7, d_mm: float = 6.0, dt_cap: float | None = 1e-4) -> dict:
    """Median step and phase times over ``repeats`` steps of min(the stage's own dt, ``dt_cap``) (None: the
    stage's own, as a run steps), and the neighbour search and kept lists' pass on the first state."""
    cfg = parse_shot_text(TANK, Path("/tmp/bench.toml")).cfg
    state = plume_state(n_target, cfg, d_mm)
    stage = bubble_stage(cfg, StillWater(1, 0.59, []))
    p = state.particles
    mass = cfg["water"]["air_density"] * p.volume
    kept = NeighbourList()
    find_neighbours(p.x, 4 * p.radius, mass=mass)  # warm (compile or cache load)
    kept.find(p.x, 4 * p.radius, p.pid, mass=mass)
    nb_times, kept_times = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        find_neighbours(p.x, 4 * p.radius, mass=mass)  # a search (and the density)
        nb_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        kept.find(p.x, 4 * p.radius, p.pid, mass=mass)  # the kept candidates' pass, as between searches
        kept_times.append(time.perf_counter() - t0)
    steps, phases = [], []
    for k in range(repeats + 1):
        stage._frame.wall.clear()
        t0 = time.perf_counter()
        stage.prepare(state)
        dt = stage.max_dt(state)
        stage.step(state, dt if dt_cap is None else min(dt, dt_cap))
        state.clock.substep += 1
        if k:  # the first step warms caches
            steps.append(time.perf_counter() - t0)
            phases.append(dict(stage._frame.wall))
    med = {name: statistics.median(ph.get(name, 0.0) for ph in phases) for name in phases[0]}
    cg = stage.pressure_step.frame_stats()["pressure_iterations_mean"] if stage.pressure_step is not None else 0.0
    return {"particles": len(p), "d_mm": d_mm, "dt_ms": 1e3 * dt, "cg_iterations": cg,
            "step_ms": 1e3 * statistics.median(steps),
            "neighbours_ms": 1e3 * statistics.median(nb_times),
            "neighbours_kept_ms": 1e3 * statistics.median(kept_times),
            "phases_ms": {k: round(1e3 * v, 3) for k, v in med.items()}}


def rise(d_mm: float, overrides=(), seconds: float = 0.5) -> dict:
    cfg = parse_shot_text(TANK, Path("/tmp/bench.toml"), list(overrides)).cfg
    x, v, r, vol = emit.pack_bubble([0, 0.02, 0], d_mm * 1e-3, [0, 0, 0], cfg["bubbles"]["particle_radius"],
                                    cfg["bubbles"]["min_particles"])
    n = len(x)
    state = SimState(Clock(0, 0.0), AirParticles({"x": x, "v": v, "radius": r, "volume": vol, "pid": np.arange(n),
                                                  "bubble": np.zeros(n, np.int64), "birth": np.zeros(n)}),
                     next_pid=n, next_bubble=1)
    stage = bubble_stage(cfg, StillWater(1, 0.59, []))
    t, steps, t0 = 0.0, 0, time.perf_counter()
    aspects, speeds = [], []
    while t < seconds - 1e-12:
        stage.prepare(state)
        dt = min(stage.max_dt(state), seconds - t, 1 / 240)
        stage.step(state, dt)
        t += dt
        steps += 1
        state.clock.substep += 1
        state.clock.time = t
        if t > 0.6 * seconds:  # average over the last 40 %
            p = state.particles
            nb = find_neighbours(p.x, 4 * p.radius)
            comp, nc = clusters.connected_components(p.x, 4 * p.radius, nb.offsets, nb.indices,
                                                     clusters.LINK_FRACTION)
            m = clusters.moments(comp, nc, p.x, p.v, p.volume)
            big = int(np.argmax(m.volume))
            axes, _ = clusters.principal_axes(comp, nc, p.x, p.volume, m.centre)
            aspects.append(axes[big][0] / axes[big][2])
            speeds.append(m.velocity[big][1])
    return {"d_mm": d_mm, "particles": n, "u_m_s": float(np.mean(speeds)), "aspect": float(np.mean(aspects)),
            "seconds": time.perf_counter() - t0, "substeps": steps}


def reference() -> dict:
    rows = list(csv.DictReader(ln for ln in REFERENCE.read_text().splitlines() if not ln.startswith("#")))
    return {float(r["diameter_mm"]): r for r in rows}


def main(argv=None):
    OUT.mkdir(exist_ok=True)
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    result = {"step": [], "diameter": [], "resolution": []}
    print("bubble step time on this machine (median of 7 steps of 0.1 ms, so the neighbour lists are kept: a run "
          "searches\nevery few substeps, ~4.6 at paper scale; phases in ms; 6 mm bubbles, and 4 mm as at paper scale)")
    for n, d in ([(10_000, 6.0), (16_000, 4.0)] if quick else [(10_000, 6.0), (32_000, 6.0), (100_000, 6.0),
                                                                 (16_000, 4.0)]):
        r = step_timing(n, d_mm=d)
        result["step"].append(r)
        print(f"  {r['particles']:7d} particles of {d:g} mm: step {r['step_ms']:8.2f} ms  neighbour search "
              f"{r['neighbours_ms']:7.2f} ms  kept lists {r['neighbours_kept_ms']:6.2f} ms  shape term "
              f"(bubbles.shape = \"wellek\") "
              f"{r['phases_ms'].get('shape', 0):.3f} ms\n      {r['phases_ms']}")
    # a run steps at the stage's own dt, where the implicit pressure's CG takes more iterations than at 0.1 ms:
    # the like-for-like figure beside a paper-scale run's substep (bench_paper_scale)
    r = step_timing(16_000, d_mm=4.0, dt_cap=None)
    result["step_own_dt"] = r
    print(f"  {r['particles']:7d} particles of 4 mm at the stage's own dt ({r['dt_ms']:.2f} ms, "
          f"{r['cg_iterations']:.1f} CG iterations): step {r['step_ms']:8.2f} ms\n      {r['phases_ms']}")
    ref = reference()
    print("\nterminal velocity and aspect ratio vs diameter (calibrated drag, upper surface), beside the reference:"
          "\nthe paper's shape (bubbles.shape = \"paper\") and the Wellek shape matching (\"wellek\", the default)")
    print("  d_mm  particles  u_pure  u_contam  Wellek | shape   u (m/s)  aspect   error  substeps  run s")
    for d in ([3.0] if quick else [2.0, 3.0, 4.0, 6.0, 8.0, 12.0]):
        row = {k: float(v) for k, v in ref.get(d, {}).items()}
        nan = float("nan")
        for mode in ("paper", "wellek"):
            r = rise(d, [f'bubbles.shape="{mode}"'])
            r["aspect_error"] = r["aspect"] - row.get("aspect_wellek", nan)
            row[mode] = r
            head = (f"  {d:4.1f}  {r['particles']:9d}  {row.get('u_pure_m_s', nan):6.4f}  "
                    f"{row.get('u_contaminated_m_s', nan):8.4f}  {row.get('aspect_wellek', nan):6.3f}"
                    if mode == "paper" else " " * 43)
            print(f"{head} | {mode:6s}  {r['u_m_s']:7.4f}  {r['aspect']:6.3f}  {r['aspect_error']:+6.3f}  "
                  f"{r['substeps']:8d}  {r['seconds']:5.1f}")
        result["diameter"].append(row)
    print("\n8 mm bubble: accuracy bought by resolution (particles per bubble)")
    print("  particle_radius_mm  particles   u (m/s)  aspect  Wellek   run s")
    for rp in ([0.5] if quick else [1.0, 0.7, 0.5, 0.35]):
        r = rise(8.0, [f"bubbles.particle_radius={rp * 1e-3}"])
        r["particle_radius_mm"] = rp
        result["resolution"].append(r)
        print(f"  {rp:18.2f}  {r['particles']:9d}  {r['u_m_s']:7.4f}  {r['aspect']:6.3f}  "
              f"{float(ref.get(8.0, {}).get('aspect_wellek', 'nan')):6.3f}  {r['seconds']:6.1f}")
    print("\nwhy small bubbles come out flat in the paper's model (bubbles.shape = \"paper\"): aspect against diameter,"
          "\n(a) the default (bubbles under min_particles"
          "\nget smaller particles), (b) ~33 particles in every bubble (particles scale with the bubble), (c) one"
          "\nparticle size for all (0.25 mm, so 2 mm has 33 and 6 mm 900 particles), (d) the default with the drag"
          "\non every particle alike (no force that deforms the bubble: what is left is the packing's own shape)")
    print("  d_mm  Wellek   (a) default       (b) 33 per bubble  (c) r = 0.25 mm    (d) drag on all")
    paper = ['bubbles.shape="paper"']  # the cause is in the paper's model: no shape term
    cases = {"a": paper, "b": paper + ["bubbles.min_particles=33", "bubbles.particle_radius=0.01"],
             "c": paper + ["bubbles.min_particles=1", "bubbles.particle_radius=0.00025"],
             "d": paper + ["bubbles.drag_distribution=all_particles"]}
    result["aspect_cause"] = []
    for d in ([3.0] if quick else [2.0, 3.0, 4.0, 6.0]):
        row = {"d_mm": d, "wellek": float(ref.get(d, {}).get("aspect_wellek", "nan"))}
        for key, ov in cases.items():
            r = rise(d, ov, seconds=0.4)
            row[key] = {"aspect": r["aspect"], "u_m_s": r["u_m_s"], "particles": r["particles"], "seconds": r["seconds"]}
        result["aspect_cause"].append(row)
        print(f"  {d:4.1f}  {row['wellek']:6.3f}" + "".join(
            f"   {row[k]['aspect']:5.3f} ({row[k]['particles']:4d} p)" for k in cases))
    (OUT / "bubbles.json").write_text(json.dumps(result, indent=2))
    print(f"\nwritten {OUT / 'bubbles.json'}")


if __name__ == "__main__":
    main()
