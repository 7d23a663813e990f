"""Run time against error of the water surface: seconds per substep beside volume and shape error.

Over resolution (32³–128³) × advection (sl, bfecc) × surface (levelset, pls): the median seconds per
substep beside the volume error |V/V0 − 1| and a shape error.

The test is Enright's 3D deformation (bench/bench_enright.py, whose field and sphere this reuses: radius
0.15 at (0.35, 0.35, 0.35) in the unit box) with a shorter period, T = 1 instead of 3:

    u = (2 sin²(πx) sin(2πy) sin(2πz), −sin(2πx) sin²(πy) sin(2πz), −sin(2πx) sin(2πy) sin²(πz)) cos(πt/T).

Why this test and this period: the flow reverses exactly, so at t = T the surface is back to the start
sphere and both the volume and the shape have a known answer (LeVeque's single vortex is a 2D test;
this is its standard 3D counterpart, and the rigid rotation of Zalesak's sphere does not thin the
surface). T = 3 costs too much for a table: PLS with BFECC alone took ~275 s at 100³
(bench/out/enright.json), and 20 runs up to 128³ would take well over an hour on two cores. The number
of substeps grows as T n, so T = 1 costs a third of that, and the sphere is still drawn far out (a point
moves up to 2T/π = 0.64 of the box before it turns back; V/V0 at T/2 is off by up to 28 % at 32³), so
the schemes separate clearly. The whole table took 6–8 minutes on two shared cores, plus a few minutes
of Numba compiling on a fresh cache (``--quick``, 32³–64³: about a minute).

What a substep is here: the surface part of a water substep, as the solver does it (solver.py, steps 2–3)
— advect φ (SL or BFECC) through the midpoint velocity over the tiles of its narrow band, then either
redistance (levelset) or advect the particles, correct φ, redistance, correct, and reseed every 20
substeps (pls) — with dt = cfl dx / max|u|, max|u| = 2, cfl = 2 as in bench_enright. (The solver's own
default, cfl 1 against the water speed plus a gravity-wave term, takes about twice as many substeps;
``--cfl 1`` runs that.) The velocity is prescribed, so no pressure solve; for the whole substep's
cost see bench_water_step.

Timing: the four configurations of one resolution run in lockstep, one substep each in turn, so they
share the machine's load (on a shared two-core machine it changes by the minute), and each resolution
up to 64³ runs three times (``--repeat R``: R times each), with the median reported. The errors do not
depend on the timing. "load" in the table is the 1-minute load average when the resolution finished,
the bench's own two threads included: on two cores, anything above ~2.5 means other work shared them,
and the seconds can then be inflated several times.

Reported per run: the median wall time of a substep (and their sum), V/V0 at t = T/2 and at t = T, the
volume error |V(T)/V0 − 1|, and two shape errors at t = T against the exact sphere: the misclassified
volume (cells whose centre is on the wrong side of the exact surface, in units of V0) and the mean
|φ − φ_exact| in cells over the cells within 2 cells of the exact surface. Volumes use
levelset.water_volume, as bench_enright does.

``python -m bench.bench_accuracy [--res 32 48 64 96 128] [--max-n N] [--quick] [--period 1] [--cfl 2]
[--threads 2] [--repeat R] [--plot-only]``. The table is printed and written to bench/out/accuracy.json;
the plot to bench/out/accuracy.png: x seconds per substep, y volume error, both log, one line per scheme
and surface across the resolutions, each point labelled with n, and beside it the same for the
misclassified volume. ``--plot-only`` redraws the PNG from the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from bench.bench_enright import BAND_CELLS, CENTRE, RADIUS, enright_mac, surface_substep
from bubblebatch.jit import set_threads
from bubblebatch.water.levelset import redistance, sphere_sdf, water_volume
from bubblebatch.water.pls import ParticleLevelSet, PLSParams

RES = (32, 48, 64, 96, 128)
QUICK_RES = (32, 48, 64)
SCHEMES = ("sl", "bfecc")
SURFACES = ("levelset", "pls")
PERIOD = 1.0
MAX_SPEED = 2.0  # max |u| of the deformation field
SMALL_N, SMALL_REPEAT = 64, 3  # resolutions up to SMALL_N are timed SMALL_REPEAT times by default
ERROR_FLOOR = 1e-6  # volume errors below this are drawn at it on the log plot
OUT_DIR = Path(__file__).resolve().parent / "out"
OUT_JSON = OUT_DIR / "accuracy.json"
OUT_PNG = OUT_DIR / "accuracy.png"


def shape_errors(phi: np.ndarray, exact: np.ndarray, h: float, v0: float) -> tuple[float, float]:
    """(misclassified volume / V0, mean |φ − φ_exact| / h within 2 h of the exact surface)."""
    wrong = np.count_nonzero((phi < 0.0) != (exact < 0.0)) * h**3 / v0
    near = np.abs(exact) < 2.0 * h
    l1 = float(np.mean(np.abs(phi[near] - exact[near]))) / h
    return float(wrong), l1


def substeps(n: int, scheme: str, surface: str, period: float = PERIOD, cfl: float = 2.0, per_cell: int = 16,
             seed: int = 2002):
    """One deformation period at n³, a generator that yields after each substep; its return value is
    the result: seconds per substep, volume and shape errors at t = period."""
    h = 1.0 / n
    origin = np.zeros(3)
    width = BAND_CELLS * h
    steps = 2 * math.ceil(period / 2 / (cfl * h / MAX_SPEED))  # even, so t = T/2 is a step
    dt = period / steps
    exact = sphere_sdf((n, n, n), origin, h, CENTRE, RADIUS)
    phi = redistance(exact, h, width=width)
    v0 = water_volume(phi, h)
    start = time.perf_counter()
    pls = None
    if surface == "pls":
        pls = ParticleLevelSet.seeded(phi, origin, h, seed, PLSParams(per_cell=per_cell, redistance_width=BAND_CELLS))
    seed_s = time.perf_counter() - start
    ue, ve, we = enright_mac(n)  # the field at t = 0; scaled by cos(πt/T) below
    substep_s = []
    particles = 0
    v_half = float("nan")
    for step in range(steps):
        t0 = time.perf_counter()
        tr = math.cos(math.pi * (step + 0.5) * dt / period)  # midpoint velocity: second order in time
        phi = surface_substep(phi, pls, (ue, ve, we), tr, origin, h, dt, scheme, width)
        if pls is not None:
            particles = max(particles, len(pls))
        substep_s.append(time.perf_counter() - t0)
        if step + 1 == steps // 2:
            v_half = water_volume(phi, h) / v0
        yield
    v_end = water_volume(phi, h) / v0
    wrong, l1 = shape_errors(phi, exact, h, v0)
    return {
        "n": n, "scheme": scheme, "surface": surface, "period": period, "cfl": cfl, "steps": steps,
        "s_per_substep": statistics.median(substep_s), "s_per_substep_mean": sum(substep_s) / steps,
        "s_per_substep_max": max(substep_s), "seconds": sum(substep_s) + seed_s, "seed_s": seed_s,
        "v_ratio_half": v_half, "v_ratio_end": v_end, "volume_error": abs(v_end - 1.0),
        "misclassified": wrong, "phi_l1_cells": l1, "max_particles": particles,
        "per_cell": per_cell if pls is not None else 0,
    }  # fmt: skip


def lockstep(runs: list) -> list[dict]:
    """Drive the ``substeps`` generators one substep each in turn, so that every configuration at a
    resolution runs under the same machine load (the load here changes by the minute); their results
    in order."""
    results: list = [None] * len(runs)
    live = list(enumerate(runs))
    while live:
        still = []
        for i, gen in live:
            try:
                next(gen)
                still.append((i, gen))
            except StopIteration as done:
                results[i] = done.value
        live = still
    return results


def run(n: int, scheme: str, surface: str, period: float = PERIOD, cfl: float = 2.0, per_cell: int = 16,
        seed: int = 2002) -> dict:
    """One configuration on its own (see ``substeps``)."""
    return lockstep([substeps(n, scheme, surface, period, cfl, per_cell, seed)])[0]


HEADER = (f"{'n':>4} {'scheme':>6} {'surface':>9} {'steps':>5} {'s/substep':>10} {'total s':>8} "
          f"{'V/V0 T/2':>9} {'V/V0 T':>8} {'|V/V0-1|':>9} {'misclass':>9} {'L1 phi':>7} {'particles':>9} {'load':>5}")


def row_line(r: dict) -> str:
    return (f"{r['n']:>4} {r['scheme']:>6} {r['surface']:>9} {r['steps']:>5} {r['s_per_substep']:>10.4f} "
            f"{r['seconds']:>8.1f} {r['v_ratio_half']:>9.4f} {r['v_ratio_end']:>8.4f} {r['volume_error']:>9.2e} "
            f"{r['misclassified']:>9.2e} {r['phi_l1_cells']:>7.3f} {r['max_particles']:>9} "
            f"{r.get('load_avg_1min', math.nan):>5.1f}")


def print_table(rows: list[dict]) -> None:
    print(HEADER)
    for key in [(sc, sf) for sf in SURFACES for sc in SCHEMES]:
        for r in sorted((r for r in rows if (r["scheme"], r["surface"]) == key), key=lambda r: r["n"]):
            print(row_line(r))


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {
        ("sl", "levelset"): ("tab:orange", "o", "--"),
        ("bfecc", "levelset"): ("tab:red", "s", "--"),
        ("sl", "pls"): ("tab:cyan", "^", "-"),
        ("bfecc", "pls"): ("tab:blue", "D", "-"),
    }
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), dpi=110)
    panels = (("volume_error", "volume error |V/V0 − 1| at t = T"),
              ("misclassified", "shape error at t = T: misclassified volume / V0"))
    for ax, (key, ylabel) in zip(axes, panels):
        for (scheme, surface), (colour, marker, line) in styles.items():
            rs = sorted((r for r in rows if (r["scheme"], r["surface"]) == (scheme, surface)), key=lambda r: r["n"])
            if not rs:
                continue
            x = [r["s_per_substep"] for r in rs]
            y = [max(r[key], ERROR_FLOOR) for r in rs]
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.plot(x, y, line, color=colour, marker=marker, markersize=7, label=f"{scheme.upper()} + {surface}")
            for r, xi, yi in zip(rs, x, y):
                ax.annotate(f"{r['n']}³", (xi, yi), textcoords="offset points", xytext=(6, 4), fontsize=8,
                            color=colour)
        for axis in (ax.xaxis, ax.yaxis):  # 1-2-5 ticks in plain numbers; the default minor labels collide
            axis.set_major_locator(FixedLocator([m * 10.0**e for e in range(-7, 3) for m in (1, 2, 5)]))
            axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
            axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("seconds per substep (median)")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _title(period, cfl, threads, load_start, load_end) -> str:
    return (f"Enright deformation, T = {period:g} (back to the start sphere), cfl {cfl:g}, {threads} threads, "
            f"load average {load_start[0]:.1f}–{load_end[0]:.1f}: run time against error")


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=list(RES), help="resolutions n (n³ cells)")
    ap.add_argument("--max-n", type=int, default=None, help="skip resolutions above this")
    ap.add_argument("--quick", action="store_true", help=f"only n in {QUICK_RES} (about a minute)")
    ap.add_argument("--period", type=float, default=PERIOD, help="deformation period T (Enright 2002: 3)")
    ap.add_argument("--cfl", type=float, default=2.0, help="dt = cfl dx / max|u|")
    ap.add_argument("--per-cell", type=int, default=16, help="PLS particles per band cell")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=None,
                    help=f"runs of each resolution, the median s/substep reported (default {SMALL_REPEAT} up to "
                         f"{SMALL_N}³, where a run takes seconds, 1 above)")
    ap.add_argument("--no-plot", action="store_true", help="skip the PNG (no matplotlib needed)")
    ap.add_argument("--plot-only", action="store_true", help="redraw the PNG from bench/out/accuracy.json")
    args = ap.parse_args(argv)
    if args.plot_only:
        saved = json.loads(OUT_JSON.read_text())
        plot(saved["rows"], OUT_PNG, _title(saved["period"], saved["cfl"], saved["threads"],
                                            saved["load_avg_start"], saved["load_avg_end"]))
        print_table(saved["rows"])
        print(f"wrote {OUT_PNG}")
        return saved["rows"]
    res = [n for n in args.res if not args.quick or n in QUICK_RES]
    if args.max_n is not None:
        res = [n for n in res if n <= args.max_n]
    threads = set_threads(args.threads)
    warm = time.perf_counter()
    for surface in SURFACES:  # compile every kernel before timing
        for scheme in SCHEMES:
            run(16, scheme, surface, args.period, args.cfl, args.per_cell)
    warm = time.perf_counter() - warm
    load = os.getloadavg()
    print(f"Enright deformation, T = {args.period:g}, cfl {args.cfl:g}, {threads} threads, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (warm-up and compile {warm:.0f} s)", flush=True)
    print(HEADER, flush=True)
    rows = []
    wall = time.perf_counter()
    configs = [(scheme, surface) for surface in SURFACES for scheme in SCHEMES]
    for n in res:
        reps = []
        for _ in range(args.repeat or (SMALL_REPEAT if n <= SMALL_N else 1)):
            reps.append(lockstep([substeps(n, sc, sf, args.period, args.cfl, args.per_cell) for sc, sf in configs]))
        load_n = os.getloadavg()[0]
        for c in range(len(configs)):
            r = dict(reps[0][c])
            times = [rep[c]["s_per_substep"] for rep in reps]
            r["s_per_substep"] = statistics.median(times)  # the errors are the same in every repeat
            r["s_per_substep_repeats"] = times
            r["load_avg_1min"] = load_n
            rows.append(r)
            print(row_line(r), flush=True)
    wall = time.perf_counter() - wall
    load_end = os.getloadavg()
    print(f"\n{len(rows)} runs in {wall:.0f} s; load average at the end "
          f"{load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}\n")
    print_table(rows)
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "test": "enright-3d-deformation", "period": args.period, "cfl": args.cfl, "threads": threads,
        "centre": CENTRE, "radius": RADIUS, "band_cells": BAND_CELLS, "wall_s": wall, "warmup_s": warm,
        "repeat": args.repeat, "load_avg_start": load, "load_avg_end": load_end,
    }  # fmt: skip
    OUT_JSON.write_text(json.dumps({**meta, "rows": rows}, indent=2))
    print(f"\nwrote {OUT_JSON}")
    if not args.no_plot:
        plot(rows, OUT_PNG, _title(args.period, args.cfl, threads, load, load_end))
        print(f"wrote {OUT_PNG}")
    return rows


if __name__ == "__main__":
    main()
