"""Water volume of the dam break (shots/dam_break.toml's tank and column, water only), stage by stage.

Two tables:
1. where the volume goes: the change of the measured water volume (levelset.water_volume, % of V0)
   summed over every substep of the run, per stage of the surface's substep (advection of φ with the
   open top, the first escaped-particle correction, redistancing, the second correction), beside the
   water that left through the open top (the solver's outflow account) and the control's correction;
2. V/V0 against time for each configuration (surface method, advection, reseeding, lid, resolution,
   volume control), with its wall time; plotted to bench/out/volume.png, all figures in
   bench/out/volume.json.

``python -m bench.bench_volume [--dx 0.01 0.005] [--seconds 3] [--configs default closed ...]``.
Not a test: the 5 mm runs take minutes each on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from bubblebatch.water.levelset import water_volume
from bubblebatch.water.redistancing import SLOPE_REACH
from bubblebatch.water.solver import WaterSettings, WaterSolver

OUT = Path(__file__).resolve().parent / "out"
DOMAIN = ((0.0, 0.0, 0.0), (0.4, 0.5, 0.16))  # shots/dam_break.toml
COLUMN = ((0.0, 0.0, 0.0), (0.14, 0.22, 0.16))
STAGES = ("advect", "correct", "redistance", "correct_again", "surface")  # surface: FLIP's φ from its particles
# name: the settings that differ from the shot's (PLS + BFECC, open top, reseeding every 20 substeps)
CONFIGS = {
    "default": {},
    "closed": {"open_top": False},
    "no-control": {"volume_gain": 0.0},
    "closed-no-control": {"open_top": False, "volume_gain": 0.0},
    "sl-no-control": {"advection": "sl", "volume_gain": 0.0},
    "no-reseed-no-control": {"reseed_interval": 0, "volume_gain": 0.0},
    "levelset": {"surface": "levelset"},
    "levelset-no-control": {"surface": "levelset", "volume_gain": 0.0},
    # the particle level set as it was before deep-escaped particles were deleted (pls.PLSParams.drop_*)
    "keep-escaped-no-control": {"volume_gain": 0.0, "pls": {"drop_air": 0.0, "drop_water": 0.0}},
    # the air particles' deletion depth (default 1.5 radii) moved either way: how finely the surface's own
    # volume rests on it
    "air-1.25-no-control": {"volume_gain": 0.0, "pls": {"drop_air": 1.25}},
    "air-2-no-control": {"volume_gain": 0.0, "pls": {"drop_air": 2.0}},
    # the particle level set redistanced with the plain level set's mean slope (PLSParams.slope_reach)
    "mean-slope-no-control": {"volume_gain": 0.0, "pls": {"slope_reach": SLOPE_REACH}},
    "flip": {"surface": "flip"},
    "flip-closed": {"surface": "flip", "open_top": False},
    "flip-no-control": {"surface": "flip", "volume_gain": 0.0},
    "flip-closed-no-control": {"surface": "flip", "open_top": False, "volume_gain": 0.0},
}
DEFAULT_CONFIGS = ("default", "closed", "no-control", "closed-no-control", "keep-escaped-no-control",
                   "levelset", "levelset-no-control", "flip", "flip-closed", "flip-no-control", "flip-closed-no-control")


def settings_for(dx: float, overrides: dict) -> WaterSettings:
    fields = set(WaterSettings.__dataclass_fields__)
    kw = {k: v for k, v in overrides.items() if k in fields}
    return WaterSettings(domain_min=DOMAIN[0], domain_max=DOMAIN[1], dx=dx, seed=1, **kw)


def run(dx: float, name: str, seconds: float, stages: bool, sample_every: float = 0.125) -> dict:
    """The dam break for ``seconds``; V/V0 every ``sample_every`` s, and with ``stages`` the volume
    change per stage (m³, summed over the substeps)."""
    s = settings_for(dx, CONFIGS[name])
    ws = WaterSolver.from_shapes(s, boxes=[COLUMN])
    if "pls" in CONFIGS[name]:
        ws.pls.params = dataclasses.replace(ws.pls.params, **CONFIGS[name]["pls"])
    v0 = ws.water_volume()
    delta = {k: 0.0 for k in STAGES}
    last = [v0]

    def probe(stage, phi):
        v = water_volume(phi, dx)
        delta[stage] += v - last[0]
        last[0] = v

    if stages:
        ws.probe = probe
    t, times, ratios, steps = 0.0, [0.0], [1.0], 0
    rows = []
    start = time.perf_counter()
    next_sample = sample_every
    while t < seconds - 1e-12:
        dt = min(ws.max_dt(), seconds - t, next_sample - t)
        ws.step(dt)
        t += dt
        steps += 1
        if stages:
            last[0] = ws.water_volume()  # the control's source moves φ only in the next advection
        if t >= next_sample - 1e-12:
            st = ws.last_stats()
            times.append(t)
            ratios.append(st["water_volume"] / v0)
            rows.append({"t": t, "v": st["water_volume"] / v0, "surface": st["surface_volume"] / v0,
                         "outflow": st["volume_outflow"] / v0, "correction": st["volume_correction"] / v0,
                         "max_speed": st["max_speed"]})
            next_sample += sample_every
    seconds_wall = time.perf_counter() - start
    st = ws.last_stats()
    out = {"dx": dx, "config": name, "seconds": seconds, "steps": steps, "wall_s": seconds_wall,
           "times": times, "v_ratio": ratios, "samples": rows,
           "outflow": st["volume_outflow"] / v0, "correction": st["volume_correction"] / v0,
           "target_ratio": (v0 - st["volume_outflow"]) / v0}
    if stages:
        out["stages"] = {k: d / v0 for k, d in delta.items()}
    return out


def print_stages(results: list[dict]) -> None:
    print("\nvolume change per stage, summed over the run (% of V0); outflow: what left through the open top")
    head = f"{'dx mm':>6} {'config':>22} " + " ".join(f"{k:>13}" for k in STAGES)
    print(head + f" {'outflow':>9} {'control':>9} {'V/V0 end':>9}")
    for r in results:
        if "stages" not in r:
            continue
        cells = " ".join(f"{100 * r['stages'][k]:>+13.2f}" for k in STAGES)
        print(f"{1000 * r['dx']:>6.1f} {r['config']:>22} {cells} {-100 * r['outflow']:>+9.2f} "
              f"{100 * r['correction']:>+9.2f} {r['v_ratio'][-1]:>9.4f}")


def print_series(results: list[dict]) -> None:
    print("\nV/V0 against time (s); target: V0 less the outflow at the end; worst: max |V/target - 1| over the "
          "samples; wall time of the run")
    marks = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    print(f"{'dx mm':>6} {'config':>22} " + " ".join(f"{m:>6}" for m in marks)
          + f" {'min':>6} {'max':>6} {'target':>7} {'worst %':>8} {'wall s':>7} {'steps':>6}")
    for r in results:
        t = np.array(r["times"])
        v = np.array(r["v_ratio"])
        cells = []
        for m in marks:
            i = np.flatnonzero(np.abs(t - m) < 1e-6)
            cells.append(f"{v[i[0]]:>6.3f}" if len(i) else f"{'':>6}")
        worst = max(abs(x["v"] / (1.0 - x["outflow"]) - 1.0) for x in r["samples"])
        print(f"{1000 * r['dx']:>6.1f} {r['config']:>22} " + " ".join(cells)
              + f" {v.min():>6.3f} {v.max():>6.3f} {r['target_ratio']:>7.3f} {100 * worst:>8.2f} {r['wall_s']:>7.1f}"
              + f" {r['steps']:>6}")


def plot(results: list[dict], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot")
        return
    fig, ax = plt.subplots(figsize=(8, 5))
    for r in results:
        ax.plot(r["times"], r["v_ratio"], label=f"{1000 * r['dx']:g} mm {r['config']} ({r['wall_s']:.0f} s)")
    ax.axhspan(0.99, 1.01, color="0.9")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V / V0")
    ax.set_title("dam break: water volume")
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    print(f"wrote {path}")


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", type=float, nargs="+", default=[0.01, 0.005])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS), choices=list(CONFIGS))
    args = ap.parse_args(argv)
    results = []
    for dx in args.dx:
        for name in args.configs:
            results.append(run(dx, name, args.seconds, stages=name.endswith("no-control")))
            print_series(results[-1:])
    print_stages(results)
    print_series(results)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "volume.json").write_text(json.dumps({"test": "dam-break-volume", "results": results}, indent=2))
    print(f"wrote {OUT / 'volume.json'}")
    plot(results, OUT / "volume.png")
    return results


if __name__ == "__main__":
    main()
