"""Pressure solve of a free-surface tank: multigrid-preconditioned CG against Jacobi-PCG on the same system.

The tank is the unit box, y up, open top, filled to 0.55 with a surface wave of amplitude 0.12; the
right-hand side is one substep of gravity (dt = 0.01 s) on the water at rest plus a smooth swirl, so the
solve has both the hydrostatic (lowest-frequency) and a rotational part. Both solvers stop at
||r||∞ ≤ 1e-6 ||b||∞. For every resolution: iterations, final residual, median seconds of several
solves, and the MGPCG / Jacobi-PCG speed-up as the median of the per-repetition ratios (each pair run
back to back, so the ratio is measured under the same load). Both solvers keep their work vectors in one
``Scratch`` from solve to solve, as the water solver does from substep to substep. Goals: ≤ 15 iterations and ≥ 8× faster
than Jacobi-PCG at 128³; iterations at 256³ ≤ 1.3× those at 64³.

``--baseline FILE`` (a module with the ``project`` of another version of the pressure solve, e.g. a
copy of the committed bubblebatch/water/pressure.py whose imports name the committed poisson, multigrid
and pcg modules) also times that module on the same tank, each repetition back to back with this one:
the median ratios (this / baseline) of the solve and of the whole projection (assemble, right-hand
side, solve, velocity update), and whether both give the same bits.

``python -m bench.bench_pressure [--res 64 128 256] [--reps 5] [--baseline FILE]``; figures also to
bench/out/pressure.json.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bubblebatch.jit import set_threads
from bubblebatch.water import pressure as P
from bubblebatch.water.scratch import Scratch

OUT = Path(__file__).resolve().parent / "out" / "pressure.json"
TOLERANCE = 1e-6


def tank(n: int):
    """φ (m), dx and the MAC velocity after one substep of gravity plus a swirl, on n³ cells."""
    dx = 1.0 / n
    c = (np.arange(n) + 0.5) * dx
    f = np.arange(n + 1) * dx
    x, y, z = np.meshgrid(c, c, c, indexing="ij")
    phi = y - (0.55 + 0.12 * np.sin(2 * np.pi * x) * np.cos(np.pi * z))
    xu, yu, _ = np.meshgrid(f, c, c, indexing="ij")
    xv, yv, _ = np.meshgrid(c, f, c, indexing="ij")
    u = 0.2 * np.sin(np.pi * xu) * np.cos(np.pi * yu)
    v = -0.2 * np.cos(np.pi * xv) * np.sin(np.pi * yv) - 9.81 * 0.01 + 0.05 * np.sin(3 * np.pi * xv)
    w = np.zeros((n, n, n + 1))
    return phi, dx, u, v, w


def load_module(path: str):
    """A pressure module from a file, named by the file's stem (its kernels cache next to it, and Numba's
    cache finds them again under the same name)."""
    spec = importlib.util.spec_from_file_location(Path(path).stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def project_once(mod, n: int):
    """One whole projection (with gravity) of the tank by ``mod``: (seconds, solve seconds, u, v, w, x)."""
    phi, dx, u, v, w = tank(n)
    t0 = time.perf_counter()
    r = mod.project(u, v, w, phi, dx, 0.01, 998.2, gravity=9.81, tolerance=TOLERANCE)
    return time.perf_counter() - t0, r.info.seconds, (u, v, w, r.x)


def against(base, n: int, reps: int) -> dict:
    """Median ratios this module / ``base`` of the projection and its solve, each pair back to back."""
    project_once(P, n)
    project_once(base, n)
    proj, solv, same = [], [], True
    for _ in range(reps):
        tn, sn, outn = project_once(P, n)
        tb, sb, outb = project_once(base, n)
        proj.append(tn / tb)
        solv.append(sn / sb)
        same &= all(np.array_equal(a, b) for a, b in zip(outn, outb))
    return {"project_ratio": statistics.median(proj), "solve_ratio": statistics.median(solv),
            "project_ratio_all": proj, "bit_identical": same}


def run(n: int, reps: int, jacobi_reps: int) -> dict:
    phi, dx, u, v, w = tank(n)
    t0 = time.perf_counter()
    system = P.assemble(phi, dx)
    t_asm = time.perf_counter() - t0
    b = P.rhs(system, u, v, w)
    out = {"n": n, "unknowns": system.unknowns, "levels": len(system.levels), "assemble_s": t_asm}
    mg_t, jac_t, ratios = [], [], []
    mg = jac = None
    scratch = Scratch()
    for r in range(max(reps, jacobi_reps)):
        _, mg = P.solve(system, b, method="mgpcg", tolerance=TOLERANCE, max_iterations=200, scratch=scratch)
        mg_t.append(mg.seconds)
        if r < jacobi_reps:
            _, jac = P.solve(system, b, method="jacobi", tolerance=TOLERANCE, max_iterations=20000, scratch=scratch)
            jac_t.append(jac.seconds)
            ratios.append(jac.seconds / mg.seconds)
    out.update({
        "mgpcg_iterations": mg.iterations, "mgpcg_residual": mg.residual, "mgpcg_s": statistics.median(mg_t),
        "mgpcg_s_all": mg_t,
    })  # fmt: skip
    if jac is not None:
        out.update({
            "jacobi_iterations": jac.iterations, "jacobi_residual": jac.residual,
            "jacobi_s": statistics.median(jac_t), "speedup": statistics.median(ratios), "speedup_all": ratios,
        })  # fmt: skip
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--jacobi-reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--baseline", help="another pressure.py to time back to back against this one")
    args = ap.parse_args(argv)
    base = load_module(args.baseline) if args.baseline else None
    threads = set_threads(args.threads)
    # compile outside the timings
    phi, dx, u, v, w = tank(16)
    s = P.assemble(phi, dx)
    for m in P.METHODS:
        P.solve(s, P.rhs(s, u, v, w), method=m)
    rows = []
    print(f"pressure solve to {TOLERANCE:g} (max-norm, relative), {threads} threads")
    print(f"{'n':>5} {'unknowns':>10} {'MG it':>6} {'MG res':>9} {'MG s':>8} {'Jac it':>7} {'Jac res':>9} "
          f"{'Jac s':>8} {'speed-up':>9}")
    for n in args.res:
        big = n >= 256
        r = run(n, 1 if big else args.reps, 0 if big else args.jacobi_reps)
        rows.append(r)
        jac = (f"{r['jacobi_iterations']:>7} {r['jacobi_residual']:>9.2e} {r['jacobi_s']:>8.3f} {r['speedup']:>8.1f}x"
               if "jacobi_s" in r else f"{'-':>7} {'-':>9} {'-':>8} {'-':>9}")
        print(f"{n:>5} {r['unknowns']:>10} {r['mgpcg_iterations']:>6} {r['mgpcg_residual']:>9.2e} "
              f"{r['mgpcg_s']:>8.3f} {jac}", flush=True)
        if base is not None:
            r["baseline"] = against(base, n, max(1 if big else args.reps, 3))
            b = r["baseline"]
            print(f"{'':>5} against {args.baseline}: projection {b['project_ratio']:.3f}x, solve "
                  f"{b['solve_ratio']:.3f}x its time, {'same bits' if b['bit_identical'] else 'DIFFERENT BITS'}",
                  flush=True)
    by_n = {r["n"]: r for r in rows}
    summary = {"threads": threads, "tolerance": TOLERANCE, "runs": rows, "baseline": args.baseline}
    if 64 in by_n and 256 in by_n:
        summary["iterations_256_over_64"] = by_n[256]["mgpcg_iterations"] / by_n[64]["mgpcg_iterations"]
        print(f"iterations 256³ / 64³: {summary['iterations_256_over_64']:.2f}")
    if 128 in by_n:
        r = by_n[128]
        summary["goals_128"] = {"iterations_le_15": r["mgpcg_iterations"] <= 15,
                                "speedup_ge_8": r.get("speedup", math.nan) >= 8}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
