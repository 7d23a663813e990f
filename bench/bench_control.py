"""Target control benchmarks: the control term's cost per substep at paper scale, and shape error
against run time for shots/shape.toml.

    python -c "from bench.bench_control import main; main(['--frames', '12'])"   (make bench: to the end of the hold)

1. Cost: ~14k air particles (6 mm bubbles) gathered in a box target sized to their air, default
   spacing and kernel: the bubble step (prepare + step) with the targets term, and the term's share
   of it (median of 7 substeps).
2. Shape error: shots/shape.toml run for --frames frames (default: to its target's frame_end, the
   last frame at full strength) at three particle sizes (0.7, 0.5, 0.4 mm) and two values
   each of control_spacing and k_ctl (one changed at a time), wall time beside inside, coverage,
   Chamfer (mean, p95) and t90 at the last frame run.
Figures go to bench/out/control.json and bench/out/control.png.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bubblebatch.bubbles import emit
from bubblebatch.sim.plan import bubble_stage
from bubblebatch.model.particles import AirParticles
from bubblebatch.model.state import Clock, SimState
from bubblebatch.model.water_field import StillWater
from bubblebatch.shot.load import load_shot, parse_shot_text

OUT = Path(__file__).parent / "out"
ROOT = Path(__file__).parents[1]
SHAPE = ROOT / "shots" / "shape.toml"
TANK = """
[shot]
seed = 1
[domain]
min = [-0.1, 0.0, -0.1]
max = [0.1, 0.3, 0.1]
[water]
fill_level = 0.29
[[emitters]]
type = "point"
position = [0.0, 0.01, 0.0]
rate = 0
[[targets]]
mesh = "{mesh}"
position = [0.0, 0.1, 0.0]
ramp_in = 0
"""


def gathered_state(cfg: dict, n_target: int, box: np.ndarray) -> SimState:
    """6 mm bubbles at rest on a lattice filling ``box`` = (lo, hi), about n_target particles."""
    x, v, r, vol = emit.pack_bubble([0, 0, 0], 6e-3, [0, 0, 0], cfg["bubbles"]["particle_radius"],
                                    cfg["bubbles"]["min_particles"])
    nb = max(1, n_target // len(x))
    lo, hi = box
    side = np.maximum(1, np.round((hi - lo) / ((hi - lo).prod() / nb) ** (1 / 3)).astype(int))
    axes = [lo[a] + (np.arange(side[a]) + 0.5) * (hi[a] - lo[a]) / side[a] for a in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)[:nb]
    nb = len(centres)
    X = np.concatenate([x + c for c in centres])
    n = len(X)
    return SimState(Clock(0, 0.0), AirParticles({
        "x": X, "v": np.zeros((n, 3)), "radius": np.tile(r, nb), "volume": np.tile(vol, nb),
        "pid": np.arange(n), "bubble": np.repeat(np.arange(nb), len(x)), "birth": np.zeros(n)}),
        next_pid=n, next_bubble=nb)


def control_cost(n_target: int = 14_000, repeats: int = 7) -> dict:
    import trimesh

    with tempfile.TemporaryDirectory() as tmp:
        probe = parse_shot_text(TANK.format(mesh="none.obj").split("[[targets]]")[0], Path(tmp) / "p.toml").cfg
        x, _, _, vol = emit.pack_bubble([0, 0, 0], 6e-3, [0, 0, 0], probe["bubbles"]["particle_radius"],
                                        probe["bubbles"]["min_particles"])
        air = (n_target // len(x)) * vol.sum()       # the target holds the air: its volume is the air's
        side = air ** (1 / 3)
        ext = np.array([1.6 * side, side, side / 1.6])
        mesh = Path(tmp) / "box.obj"
        trimesh.creation.box(extents=ext).export(mesh)
        cfg = parse_shot_text(TANK.format(mesh=mesh), Path(tmp) / "bench.toml").cfg
        centre = np.array([0.0, 0.1, 0.0])
        state = gathered_state(cfg, n_target, (centre - ext / 2, centre + ext / 2))
        stage = bubble_stage(cfg, StillWater(1, 0.29, []))
        steps, shares, phases = [], [], []
        for k in range(repeats + 1):
            stage._frame.wall.clear()
            t0 = time.perf_counter()
            stage.prepare(state)
            stage.step(state, min(stage.max_dt(state), 1e-4))
            state.clock.substep += 1
            if k:
                total = time.perf_counter() - t0
                steps.append(total)
                shares.append(stage._frame.wall.get("targets", 0.0) / total)
                phases.append(dict(stage._frame.wall))
        ctrl = next(t for t in stage.terms if t.name == "targets").targets[0]
        return {"particles": len(state.particles), "control_particles": len(ctrl.ctrl_local),
                "step_ms": 1e3 * statistics.median(steps),
                "targets_ms": 1e3 * statistics.median(p.get("targets", 0.0) for p in phases),
                "targets_share": statistics.median(shares),
                "phases_ms": {k: round(1e3 * statistics.median(p.get(k, 0.0) for p in phases), 2) for k in phases[0]}}


def shape_run(overrides: list[str], frames: int | None) -> dict:
    """Run shots/shape.toml with overrides in a fresh process; wall time and last-frame metrics."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "bubblebatch", "-q", "simulate", str(SHAPE), "--out", tmp, "--overwrite"]
        if frames:
            cmd += ["--frames", f"1:{1 + frames}"]
        for o in overrides:
            cmd += ["--set", o]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)  # its summary: the table has it
        wall = time.perf_counter() - t0
        recs = [json.loads(ln) for ln in (Path(tmp) / "stats.jsonl").read_text().splitlines()]
    m = recs[-1]["targets"][0]
    return {"overrides": overrides, "wall_s": round(wall, 1), "particles": recs[-1]["particles"],
            **{k: m[k] for k in ("inside", "coverage", "chamfer_mean", "chamfer_p95", "t90")}}


def hold_frames() -> int:
    """Frames of shots/shape.toml from its first to its target's frame_end (the last frame held)."""
    cfg = load_shot(SHAPE).cfg
    return cfg["targets"][0]["frame_end"] - cfg["shot"]["frame_start"]


def main(argv=None):
    argv = list(argv if argv is not None else sys.argv[1:])
    quick = "--quick" in argv
    frames = int(argv[argv.index("--frames") + 1]) if "--frames" in argv else (12 if quick else hold_frames())
    OUT.mkdir(exist_ok=True)
    result = {}
    print("control cost per substep, ~14k air particles in a box target sized to their air (median of 7)")
    c = control_cost(4_000 if quick else 14_000)
    result["cost"] = c
    print(f"  {c['particles']} particles, {c['control_particles']} control particles: bubble step {c['step_ms']:.1f} ms,"
          f" targets {c['targets_ms']:.1f} ms = {100 * c['targets_share']:.0f} % of it")
    # particle size: 4 mm bubbles hold at least min_particles, so the coarse variant lowers it too
    variants = [[], ["bubbles.particle_radius=0.0007", "bubbles.min_particles=8"], ["bubbles.particle_radius=0.0004"]] \
        + [[f"targets[0].control_spacing={s}"] for s in (0.0015, 0.003)] \
        + [[f"targets[0].k_ctl={k}"] for k in (20.0, 150.0)]
    if quick:
        variants = variants[:1]
    print(f"\nshots/shape.toml, frames 1-{1 + frames}: wall time beside the shape error at the last of them")
    print("  variant                               wall s  particles  inside  coverage  chamfer mm (p95)   t90 s")
    result["shape"] = []
    for v in variants:
        r = shape_run(v, frames)
        result["shape"].append(r)
        t90 = "-" if r["t90"] is None else f"{r['t90']:.2f}"
        print(f"  {(', '.join(v) or 'the shot as it is'):36s} {r['wall_s']:7.1f}  {r['particles']:9d}  "
              f"{r['inside']:6.3f}  {r['coverage']:8.3f}  {1e3 * r['chamfer_mean']:6.2f} ({1e3 * r['chamfer_p95']:5.2f})"
              f"  {t90:>6s}", flush=True)
    (OUT / "control.json").write_text(json.dumps(result, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
        for r in result["shape"]:
            label = ", ".join(r["overrides"]) or "shot"
            ax[0].scatter(r["wall_s"], r["chamfer_mean"] * 1e3, label=label)
            ax[1].scatter(r["wall_s"], r["coverage"], label=label)
        ax[0].set(xlabel="wall time (s)", ylabel="Chamfer mean (mm)")
        ax[1].set(xlabel="wall time (s)", ylabel="coverage")
        ax[1].legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(OUT / "control.png", dpi=120)
    except ImportError:
        pass
    print(f"\nwritten {OUT / 'control.json'}")


if __name__ == "__main__":
    main()
