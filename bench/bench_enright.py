"""Enright's 3D deformation test (Enright, Fedkiw, Ferziger & Mitchell 2002, after LeVeque 1996):
a sphere of radius 0.15 at (0.35, 0.35, 0.35) in the unit box is stretched by

    u = 2 sin²(πx) sin(2πy) sin(2πz) cos(πt/T)
    v =  -sin(2πx) sin²(πy) sin(2πz) cos(πt/T)
    w =  -sin(2πx) sin(2πy) sin²(πz) cos(πt/T),     T = 3,

reaching its thinnest at t = T/2 and returning to the sphere at t = T. We report the volume ratio V/V0
at t = 1.5 and 3 and the wall time for each surface method (levelset, pls) and advection scheme
(sl, bfecc) at 64³ and 100³, for the particle level set without its deletion of deep-escaped particles
(pls-keep, BFECC) and with the plain level set's mean slope (pls-mean, BFECC), for FLIP's particles
(flip.py: advected by the field, φ built from them each step; their own volume is exact, so what
changes is what their surface encloses), and beside them OpenVDB's own level set advection of the same
test (``vdb_tool -enright``: HJ-WENO5 with TVD-RK2, a narrow-band level set tracker), measured with
the same volume estimate. Figures are printed as a table and written to bench/out/enright.json.

Not a test: it takes tens of minutes on two cores.
``python -m bench.bench_enright [--res 64 100] [--cfl 2] [--per-cell 16]``: dt = cfl dx / max|u| with
max|u| = 2; φ is advected with each step's midpoint velocity, the particles with TVD-RK3.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from bubblebatch.water.advect import advect_scalar, tiles_covering
from bubblebatch.water.levelset import redistance, sphere_sdf, water_volume
from bubblebatch.water.flip import FlipParticles
from bubblebatch.water.pls import ParticleLevelSet, PLSParams
from bubblebatch.water.redistancing import SLOPE_REACH

PERIOD = 3.0
CENTRE = (0.35, 0.35, 0.35)
RADIUS = 0.15
BAND_CELLS = 5.0  # narrow band of the redistanced φ, cells
OUT = Path(__file__).resolve().parent / "out" / "enright.json"
# beside the solver's default "pls": "pls-keep" without its deletion of deep-escaped particles
# (PLSParams.drop_air, drop_water = 0), i.e. Enright 2002's method; "pls-mean" redistanced with the plain
# level set's mean slope (PLSParams.slope_reach)
PLS_OPTIONS = {"pls": {}, "pls-keep": {"drop_air": 0.0, "drop_water": 0.0},
               "pls-mean": {"slope_reach": SLOPE_REACH}}


def enright_mac(n: int, t: float = 0.0):
    """MAC faces of the deformation field at time t on the unit box with n³ cells (the field at t is
    the field at 0 times cos(πt/T))."""
    h = 1.0 / n
    nodes = np.arange(n + 1) * h
    centres = (np.arange(n) + 0.5) * h
    tr = math.cos(math.pi * t / PERIOD)
    pi = math.pi

    def grid(ax):
        axes = [centres, centres, centres]
        axes[ax] = nodes
        return np.meshgrid(*axes, indexing="ij")

    x, y, z = grid(0)
    u = tr * 2.0 * np.sin(pi * x) ** 2 * np.sin(2 * pi * y) * np.sin(2 * pi * z)
    x, y, z = grid(1)
    v = -tr * np.sin(2 * pi * x) * np.sin(pi * y) ** 2 * np.sin(2 * pi * z)
    x, y, z = grid(2)
    w = -tr * np.sin(2 * pi * x) * np.sin(2 * pi * y) * np.sin(pi * z) ** 2
    return u, v, w


def surface_substep(phi, pls, field, time_scale, origin, h, dt, scheme, width):
    """One surface substep through Enright's field scaled by ``time_scale``: advect φ on the tiles of its
    band, then the particle level set (advect, correct, reseed) or redistancing. Returns the new φ."""
    u, v, w = (time_scale * q for q in field)
    tiles = tiles_covering(np.abs(phi) < width)
    phi = advect_scalar(phi, u, v, w, origin, h, dt, scheme, tiles=tiles)
    if pls is None:  # the plain level set, as the solver redistances it
        return redistance(phi, h, width=width, slope_reach=SLOPE_REACH)
    pls.advect(u, v, w, dt)
    phi = pls.correct(phi)
    pls.reseed(phi)
    return phi


def run_ours(n: int, surface: str, scheme: str, cfl: float, per_cell: int, seed: int = 2002) -> dict:
    h = 1.0 / n
    origin = np.zeros(3)
    width = BAND_CELLS * h
    steps = 2 * math.ceil(PERIOD / 2 / (cfl * h / 2.0))  # max |u| = 2; even, so t = T/2 is a step
    dt = PERIOD / steps
    phi = redistance(sphere_sdf((n, n, n), origin, h, CENTRE, RADIUS), h, width=width)
    v0 = water_volume(phi, h)
    pls = None
    start = time.perf_counter()
    if surface in PLS_OPTIONS:
        pls = ParticleLevelSet.seeded(phi, origin, h, seed, PLSParams(per_cell=per_cell, redistance_width=BAND_CELLS,
                                                                     **PLS_OPTIONS[surface]))
    ratios = {}
    particles = 0
    field = enright_mac(n)
    for step in range(steps):
        tr = math.cos(math.pi * (step + 0.5) * dt / PERIOD)  # midpoint velocity: second order in time
        phi = surface_substep(phi, pls, field, tr, origin, h, dt, scheme, width)
        if pls is not None:
            particles = max(particles, len(pls))
        if step + 1 in (steps // 2, steps):
            ratios[f"{(step + 1) * dt:.1f}"] = water_volume(phi, h) / v0
    return {
        "res": n, "surface": surface, "scheme": scheme, "steps": steps, "cfl": cfl,
        "v_ratio_t1.5": ratios["1.5"], "v_ratio_t3.0": ratios["3.0"],
        "seconds": time.perf_counter() - start, "max_particles": particles,
        "per_cell": per_cell if pls is not None else 0,
    }  # fmt: skip


def run_flip(n: int, cfl: float, seed: int = 2002) -> dict:
    """The test with FLIP's particles carried by the field (TVD-RK3, midpoint velocity) and φ rebuilt
    from them every step, as the solver does."""
    h = 1.0 / n
    width = BAND_CELLS * h
    steps = 2 * math.ceil(PERIOD / 2 / (cfl * h / 2.0))
    dt = PERIOD / steps
    phi = redistance(sphere_sdf((n, n, n), np.zeros(3), h, CENTRE, RADIUS), h, width=width)
    start = time.perf_counter()
    f = FlipParticles((n, n, n), np.zeros(3), h, seed)
    f.seed_from(phi)
    v0 = water_volume(f.surface(np.empty((n, n, n)), width), h)
    field = enright_mac(n)
    ratios = {}
    for step in range(steps):
        tr = math.cos(math.pi * (step + 0.5) * dt / PERIOD)
        f.advect(*(tr * q for q in field), dt)
        if step + 1 in (steps // 2, steps):
            ratios[f"{(step + 1) * dt:.1f}"] = water_volume(f.surface(np.empty((n, n, n)), width), h) / v0
    return {"res": n, "surface": "flip", "scheme": "rk3-particles", "steps": steps, "cfl": cfl,
            "v_ratio_t1.5": ratios["1.5"], "v_ratio_t3.0": ratios["3.0"],
            "seconds": time.perf_counter() - start, "max_particles": len(f), "per_cell": 8}


def vdb_tool_path() -> str | None:
    exe = shutil.which("vdb_tool") or ("/usr/bin/vdb_tool" if Path("/usr/bin/vdb_tool").exists() else None)
    if exe is None:
        return None
    try:
        r = subprocess.run([exe, "-help", "enright"], capture_output=True, text=True, timeout=60)
        helptext = r.stdout + r.stderr  # vdb_tool prints its help on stderr
    except (OSError, subprocess.TimeoutExpired):
        return None
    return exe if "-enright" in helptext else None


def _vdb_volume(path: Path, n: int) -> float:
    import pyopenvdb as vdb

    grid = vdb.read(str(path), vdb.readAllGridMetadata(str(path))[0].name)
    dense = np.empty((n + 8,) * 3, dtype=np.float32)
    grid.copyToArray(dense, ijk=(-4, -4, -4))  # voxel (i, j, k) at world i/n: the unit box plus a margin
    return water_volume(dense.astype(np.float64), 1.0 / n)


def run_vdb_tool(exe: str, n: int) -> dict:
    """OpenVDB's own advection of the same test, volume from the same estimate as ours."""
    h = 1.0 / n
    out = {"res": n, "surface": "vdb_tool", "scheme": "hjweno5-tvdrk2"}
    with tempfile.TemporaryDirectory() as tmp:
        sphere = (f"-sphere voxel={h!r} radius={RADIUS} center=({CENTRE[0]},{CENTRE[1]},{CENTRE[2]}) width=3").split()
        base = Path(tmp) / "t0.vdb"
        subprocess.run([exe, *sphere, "-write", str(base)], check=True, capture_output=True, timeout=600)
        v0 = _vdb_volume(base, n)
        total = 0.0
        for t in (1.5, 3.0):
            target = Path(tmp) / f"t{t}.vdb"
            start = time.perf_counter()
            subprocess.run(
                [exe, "-read", str(base), "-enright", f"dt={t}", "keep=false", "-write", str(target)],
                check=True, capture_output=True, timeout=3600,
            )
            elapsed = time.perf_counter() - start
            total = max(total, elapsed)  # the t = 3 run includes the first half
            out[f"v_ratio_t{t}"] = _vdb_volume(target, n) / v0
        out["seconds"] = total
    return out


def print_table(rows: list[dict]) -> None:
    print(f"{'res':>5} {'surface':>9} {'scheme':>14} {'V/V0 t=1.5':>11} {'V/V0 t=3':>9} {'time s':>8} {'particles':>10}")
    for r in rows:
        print(
            f"{r['res']:>5} {r['surface']:>9} {r['scheme']:>14} {r['v_ratio_t1.5']:>11.4f} "
            f"{r['v_ratio_t3.0']:>9.4f} {r['seconds']:>8.1f} {r.get('max_particles', 0):>10}"
        )


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[64, 100])
    ap.add_argument("--cfl", type=float, default=2.0, help="dt = cfl dx / max|u| (SL and BFECC are unconditionally stable)")
    ap.add_argument("--per-cell", type=int, default=16, help="PLS particles per band cell")
    ap.add_argument("--no-vdb", action="store_true", help="skip vdb_tool")
    args = ap.parse_args(argv)
    rows = []
    exe = None if args.no_vdb else vdb_tool_path()
    for n in args.res:
        for surface in ("levelset", "pls"):
            for scheme in ("sl", "bfecc"):
                rows.append(run_ours(n, surface, scheme, args.cfl, args.per_cell))
                print_table(rows[-1:])
        for variant in ("pls-keep", "pls-mean"):
            rows.append(run_ours(n, variant, "bfecc", args.cfl, args.per_cell))
            print_table(rows[-1:])
        rows.append(run_flip(n, args.cfl))
        print_table(rows[-1:])
        if exe is not None:
            try:
                rows.append(run_vdb_tool(exe, n))
                print_table(rows[-1:])
            except (subprocess.SubprocessError, OSError, RuntimeError) as err:
                print(f"vdb_tool failed at {n}^3: {err}")
    if exe is None and not args.no_vdb:
        print("vdb_tool with -enright not found: no OpenVDB figure")
    print()
    print_table(rows)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"test": "enright-3d-deformation", "period": PERIOD, "rows": rows}, indent=2))
    print(f"\nwrote {OUT}")
    return rows


if __name__ == "__main__":
    main()
