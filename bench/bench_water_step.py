"""The water substep at 64³: seconds per stage, the cost of a 25 % full tank against a full one, advection
throughput against a STREAM-style triad, and memory per cell.

* substep: a sloshing tank (0.2 m cube, 64³ cells, filled to half with a tilted surface) stepped at
  max_dt on ``--threads`` threads (default 2); median seconds of the total and of each stage
  (extrapolate, advect, surface, project) over ``--steps`` substeps after warm-up, for the default
  settings (particle level set, BFECC) and for the cheapest (level set, SL). Goal: ≤ 0.1 s. The mean
  of the total is printed too: it counts the PLS reseeding every 20 substeps, which the median skips.
* tiles: the same dt stepped alternately in a tank 25 % full and in a full one (filled to the brim),
  both at rest; the ratio is the median of the per-pair ratios (each pair back to back, so under the
  same load), with the default warm-started pressure solve and with a cold one, and cold with
  ``surface = "levelset"`` (no marker particles). Goal: ≤ 0.35.
* throughput: SL advection of a scalar on the whole 64³ grid, counted as 5 doubles a cell (q and the
  three velocity components read, q written), against a triad a = b + s c on 2²⁴ doubles (3 doubles an
  element), both on the same threads in the same run.
* memory: the peak of NumPy allocations (tracemalloc) within a substep plus the work arrays the solver
  keeps between substeps, over a reseeding cycle (21 substeps) of a full tank and of a half-full one,
  and the bytes of the state (``to_arrays``), per cell.

``python -m bench.bench_water_step [--n 64] [--steps 20] [--tiles-n 64 96]``; figures also to bench/out/water_step.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import tracemalloc
from pathlib import Path

import numpy as np
from numba import prange

from bubblebatch.jit import kernel, set_threads
from bubblebatch.water import advect
from bubblebatch.water.solver import WaterSettings, WaterSolver

OUT = Path(__file__).resolve().parent / "out" / "water_step.json"
BOX = 0.2


@kernel(parallel=True)
def _triad(a, b, c, s):
    for i in prange(a.shape[0]):
        a[i] = b[i] + s * c[i]


def settings(n: int, **kw) -> WaterSettings:
    return WaterSettings(domain_min=(0.0, 0.0, 0.0), domain_max=(BOX, BOX, BOX), dx=BOX / n, **kw)


def sloshing(s: WaterSettings, level: float, tilt: float = 0.2) -> np.ndarray:
    c = [s.origin[a] + (np.arange(m) + 0.5) * s.dx for a, m in enumerate(s.shape)]
    x, y, _ = np.meshgrid(*c, indexing="ij")
    return (y - level - tilt * (x - 0.5 * BOX)) / np.sqrt(1 + tilt * tilt)


def bench_substep(n: int, steps: int, warm: int, **kw) -> dict:
    s = settings(n, **kw)
    ws = WaterSolver(s, sloshing(s, 0.5 * BOX))
    for _ in range(warm):
        ws.step(ws.max_dt())
    per_stage: dict[str, list] = {}
    its = []
    for _ in range(steps):
        ws.step(ws.max_dt())
        st = ws.last_stats()
        its.append(st["pressure_iterations"])
        for k, t in st["seconds"].items():
            per_stage.setdefault(k, []).append(t)
    med = {k: statistics.median(v) for k, v in per_stage.items()}
    return {"settings": kw, "n": n, "median_s": med, "mean_total_s": statistics.mean(per_stage["total"]),
            "pressure_iterations": its,
            "active_fraction": st["active_fraction"], "pls_particles": st["pls_particles"]}


def bench_tiles(n: int, reps: int, **kw) -> dict:
    s = settings(n, **kw)
    quarter = WaterSolver.from_shapes(s, fill_level=0.25 * BOX)
    full = WaterSolver.from_shapes(s, fill_level=BOX)
    dt = min(quarter.max_dt(), full.max_dt())
    for ws in (quarter, full):
        ws.step(dt)
    ratios, tq, tf = [], [], []
    stage: dict[str, list] = {}
    for _ in range(reps):
        a = time.perf_counter()
        quarter.step(dt)
        b = time.perf_counter()
        full.step(dt)
        c = time.perf_counter()
        tq.append(b - a)
        tf.append(c - b)
        ratios.append((b - a) / (c - b))
        sq, sf = quarter.last_stats()["seconds"], full.last_stats()["seconds"]
        for k in sq:
            stage.setdefault(k, []).append(sq[k] / sf[k] if sf[k] > 0 else float("nan"))
    return {"quarter_s": statistics.median(tq), "full_s": statistics.median(tf), "ratio": statistics.median(ratios),
            "ratio_all": ratios, "stage_ratio": {k: statistics.median(v) for k, v in stage.items()},
            "active_fraction_quarter": quarter.last_stats()["active_fraction"]}


def bench_throughput(n: int, reps: int) -> dict:
    m = 1 << 24
    a, b, c = np.zeros(m), np.ones(m), np.full(m, 2.0)
    _triad(a, b, c, 0.5)
    tri = []
    for _ in range(reps):
        t = time.perf_counter()
        _triad(a, b, c, 0.5)
        tri.append(time.perf_counter() - t)
    triad_bw = 3 * 8 * m / statistics.median(tri)
    rng = np.random.default_rng(0)
    q = rng.standard_normal((n, n, n))
    u, v, w = (0.1 * rng.standard_normal(sh) for sh in [(n + 1, n, n), (n, n + 1, n), (n, n, n + 1)])
    h = BOX / n
    advect.advect_scalar(q, u, v, w, (0, 0, 0), h, 0.01, "sl")
    adv = []
    for _ in range(reps):
        t = time.perf_counter()
        advect.advect_scalar(q, u, v, w, (0, 0, 0), h, 0.01, "sl")
        adv.append(time.perf_counter() - t)
    adv_bw = 5 * 8 * n**3 / statistics.median(adv)
    return {"triad_GBs": triad_bw / 1e9, "advect_sl_GBs": adv_bw / 1e9, "fraction_of_triad": adv_bw / triad_bw,
            "advect_sl_s": statistics.median(adv), "advect_cells_per_s": n**3 / statistics.median(adv)}


def bench_memory(n: int, steps: int = 21) -> dict:
    """Peak bytes per cell over ``steps`` substeps (one PLS reseeding among them) of a full tank and of
    a half-full one (whose marker particles and reseeding a full tank hardly has): the peak of NumPy
    allocations (tracemalloc) within a substep plus the scratch the solver keeps between substeps."""
    cells = n**3
    out = {}
    for name, fill in (("full", 1.0), ("half", 0.5)):
        ws = WaterSolver.from_shapes(settings(n), fill_level=fill * BOX)
        ws.step(ws.max_dt())
        peaks = []
        for _ in range(steps):
            tracemalloc.start()
            ws.step(ws.max_dt())
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            peaks.append(peak)
        kept = ws.scratch_bytes  # allocated before tracing began, live through every substep
        out[name] = {"peak_bytes_per_cell": (max(peaks) + kept) / cells,
                     "median_bytes_per_cell": (statistics.median(peaks) + kept) / cells,
                     "scratch_bytes_per_cell": kept / cells,
                     "state_bytes_per_cell": sum(a.nbytes for a in ws.to_arrays().values()) / cells}
    worst = max(out.values(), key=lambda m: m["peak_bytes_per_cell"])
    out["step_peak_bytes_per_cell"] = worst["peak_bytes_per_cell"]
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)  # 20: the mean includes one reseeding
    ap.add_argument("--warm", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tiles-n", type=int, nargs="*", help="resolutions of the tank-ratio test (default: --n)")
    args = ap.parse_args(argv)
    threads = set_threads(args.threads)
    bench_substep(16, 2, 1)  # compile
    bench_substep(16, 2, 1, surface="levelset", advection="sl")
    out = {"threads": threads, "n": args.n}
    print(f"water substep at {args.n}³ on {threads} threads (median of {args.steps} substeps)")
    for kw in ({}, {"surface": "levelset", "advection": "sl"}):
        r = bench_substep(args.n, args.steps, args.warm, **kw)
        out.setdefault("substep", []).append(r)
        stages = "  ".join(f"{k} {v:.3f}" for k, v in r["median_s"].items() if k != "total")
        print(f"  {kw or 'default (pls, bfecc)'}: total {r['median_s']['total']:.3f} s (mean {r['mean_total_s']:.3f})  "
              f"[{stages}]  pressure its {min(r['pressure_iterations'])}-{max(r['pressure_iterations'])}", flush=True)
    # tanks at rest: with the warm start their hydrostatic pressure is nearly exact from the last
    # substep, which makes the full tank's projection almost free; cold, the solve does full work.
    # Cold with a plain level set too: the marker particles' work follows the surface's area, and the
    # full tank, its surface on the lid, has almost none
    for n in args.tiles_n or [args.n]:
        for kw in ({}, {"pressure_warm_start": False}, {"pressure_warm_start": False, "surface": "levelset"}):
            t = bench_tiles(n, args.steps, **kw)
            out.setdefault("tiles", []).append({"n": n, "settings": kw, **t})
            label = (" cold solve" if kw else "") + (", level set" if "surface" in kw else "")
            print(f"  {n}³{label}: 25 % full / full tank: {t['quarter_s']:.3f} s / "
                  f"{t['full_s']:.3f} s, ratio {t['ratio']:.2f} (active tiles {t['active_fraction_quarter']:.2f}); "
                  "per stage " + "  ".join(f"{k} {v:.2f}" for k, v in t["stage_ratio"].items() if k != "total"),
                  flush=True)
    b = bench_throughput(args.n, max(args.steps, 5))
    out["throughput"] = b
    print(f"  SL advection {b['advect_sl_GBs']:.2f} GB/s vs triad {b['triad_GBs']:.2f} GB/s: "
          f"{b['fraction_of_triad']:.2f} of triad ({b['advect_cells_per_s'] / 1e6:.1f} Mcells/s)", flush=True)
    m = bench_memory(args.n)
    out["memory"] = m
    for name in ("full", "half"):
        t = m[name]
        print(f"  memory, {name} tank: peak {t['peak_bytes_per_cell']:.0f} B/cell over a reseeding cycle "
              f"(median substep {t['median_bytes_per_cell']:.0f}; kept scratch {t['scratch_bytes_per_cell']:.0f}), "
              f"state {t['state_bytes_per_cell']:.0f} B/cell", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
