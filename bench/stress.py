"""`make stress`: random shots drawn from the whole schema, each run a few frames as its own process.

``python -m bench.stress [--shots N] [--seed S] [--timeout S] [--out DIR] [--keep]``

Each shot is drawn from its own seeded generator (``--seed`` and its index): water on and off, fill
levels, water boxes and spheres, colliders (a box mesh written beside the shots), every emitter type
and size distribution, target shapes (meshes and text) and curves, extreme but valid values of the
solver, bubble and output keys (but on_substep_limit, left at "stop"), and the shot's memory limit
drawn as a small farm job's (20 MiB to 256 MiB).
Each runs as ``bubblebatch -q simulate --threads 1 --time-limit T`` with T 10 s below the harness's
wall-time limit (``--timeout``, 60 s), as a farm job with a time limit runs it.

Outcome by exit code (bubblebatch/errors.py): 0 done, 4 stopped by the substep guard or 3 at its
``--time-limit`` (both checkpointed: "guarded"), 2 refused (at validation), 5 failed (divergence past
its retries); anything else, a traceback in its output, a shot the harness had to kill or a NaN/Inf in a file it wrote (the particle and water arrays of its HDF5
frame caches and checkpoints, positions, velocities and widths of its USD caches, every float of its
PLY caches) counts as a crash.
One line per shot, and last: ``stress: D done, G guarded, R refused, F failed, C crashes``, with the
slowest shot's wall time. A warm-up run of fixed shots first loads (or compiles) the kernels every
kind of shot uses, untimed. Never part of `make test`.
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bubblebatch.shot.validate import STEP_DEFAULTS

OUTCOMES = {0: "done", 4: "guarded", 3: "guarded", 2: "refused", 5: "failed"}  # 3: stopped at --time-limit


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(float(v))
    return str(v)


def shot_text(doc: dict) -> str:
    out = []
    for sec, body in doc.items():
        if isinstance(body, list):
            for t in body:
                out.append(f"[[{sec}]]")
                out += [f"{k} = {_toml(v)}" for k, v in t.items()]
        else:
            out.append(f"[{sec}]")
            out += [f"{k} = {_toml(v)}" for k, v in body.items()]
        out.append("")
    return "\n".join(out)


def _log_uniform(rng, lo, hi) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _r(x, digits=5) -> float:
    return float(round(x, digits))


def write_meshes(folder: Path) -> dict:
    """A unit box and a unit sphere (closed meshes), scaled and placed by each shot."""
    import trimesh

    box = folder / "box.stl"
    sphere = folder / "sphere.stl"
    trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(box)
    trimesh.creation.icosphere(subdivisions=2, radius=0.5).export(sphere)
    return {"box": box, "sphere": sphere}


def _placed_mesh(folder: Path, src: Path, name: str, centre, size) -> str:
    import trimesh

    m = trimesh.load(src, force="mesh")
    m.apply_scale(size)
    m.apply_translation(centre)
    path = folder / name
    m.export(path)
    return path.name


def random_shot(i: int, seed: int, folder: Path, meshes: dict) -> dict:
    """Shot ``i`` of the run seeded ``seed``: a TOML document as nested dicts."""
    rng = np.random.default_rng([seed, i])
    pick = lambda *xs: xs[int(rng.integers(len(xs)))]  # noqa: E731
    up = pick("y", "z")
    upi = "xyz".index(up)
    size = np.array([_log_uniform(rng, 0.03, 0.4) for _ in range(3)])
    lo = np.zeros(3)
    hi = size
    inside = lambda margin=0.1: lo + (margin + (1 - 2 * margin) * rng.random(3)) * size  # noqa: E731
    fs = int(rng.integers(0, 5))
    doc = {
        "shot": {"name": f"s{i:03d}", "fps": pick(12.0, 24.0, 48.0, 120.0, _r(_log_uniform(rng, 5, 1000), 2)),
                 "frame_start": fs, "frame_end": fs + int(rng.integers(2, 5)), "seed": int(rng.integers(0, 2**31))},
        "domain": {"min": lo.tolist(), "max": [_r(x) for x in hi], "up_axis": up,
                   "voxel_size": _r(_log_uniform(rng, max(size.max() / 160, 1e-4), size.min() / 3), 6),
                   "open_top": bool(rng.random() < 0.7),
                   "memory_limit_gb": _r(_log_uniform(rng, 0.02, 0.25), 4)},
        "water": {}, "solver": {}, "bubbles": {}, "emitters": [], "targets": [], "curves": [], "output": {},
    }
    w = doc["water"]
    if rng.random() < 0.8:
        w["fill_level"] = _r(lo[upi] + rng.uniform(0.2, 1.0) * size[upi])
    if rng.random() < 0.3:
        a = inside(0.05)
        b = a + rng.uniform(0.05, 0.5) * (hi - a)
        w["boxes"] = [[[_r(x) for x in a], [_r(x) for x in b]]]
    if rng.random() < 0.2:
        c = inside(0.3)
        w["spheres"] = [[*(_r(x) for x in c), _r(0.15 * size.min())]]
    if rng.random() < 0.2:
        w["colliders"] = [_placed_mesh(folder, meshes["box"], f"s{i:03d}_collider.stl", inside(0.3),
                                       0.25 * size)]
    w["dynamics"] = pick("auto", "auto", "on", "off")
    w["advection"] = pick("sl", "bfecc")
    w["surface"] = pick("pls", "levelset")
    w["reseed_interval"] = int(pick(0, 1, 20, 1000))
    w["volume_control"] = pick(0.0, 20.0, 1000.0)
    w["density"] = pick(998.2, _r(_log_uniform(rng, 50, 20000), 2))
    w["air_density"] = _r(min(pick(1.2, _log_uniform(rng, 1e-3, 100)), 0.5 * w["density"]), 4)
    w["viscosity"] = pick(1.002e-3, _r(_log_uniform(rng, 1e-6, 10), 8))
    w["surface_tension"] = pick(0.0728, _r(rng.uniform(0, 1), 4))
    w["gravity"] = pick(9.81, _r(rng.uniform(0, 100), 3))
    s = doc["solver"]
    pressure = pick("implicit", "paper")
    steps = STEP_DEFAULTS[pressure]  # the CFL numbers a shot gets by default with that pressure
    s["cfl"] = pick(steps["cfl"], _r(_log_uniform(rng, 0.01, 5), 4))
    s["water_cfl"] = pick(1.0, _r(_log_uniform(rng, 0.05, 4), 4))
    s["force_cfl"] = pick(steps["force_cfl"], _r(_log_uniform(rng, 0.01, 2), 4))
    s["min_substeps"] = int(pick(1, 1, int(rng.integers(1, 50))))
    s["max_substeps"] = int(pick(2000, int(rng.integers(1, 3000))))
    s["pressure_tolerance"] = pick(1e-6, _r(_log_uniform(rng, 1e-14, 0.1), 16))
    s["pressure_max_iterations"] = int(pick(200, int(rng.integers(1, 400))))
    # (on_substep_limit = "warn" turns the guard off by request: a collapsing shot then runs on, so the
    # stress, which is about what stops a shot, leaves it at "stop"; tests/test_bake_survives.py tries it)
    s["retries"] = int(pick(2, int(rng.integers(0, 4))))
    b = doc["bubbles"]
    b["particle_radius"] = _r(_log_uniform(rng, 1e-4, 5e-3), 7)
    b["min_particles"] = int(pick(27, int(rng.integers(1, 200))))
    b["pressure"] = pressure
    b["pressure_k"] = pick(500.0, _r(_log_uniform(rng, 1, 1e6), 2))
    b["cohesion"] = pick(1.0, _r(_log_uniform(rng, 1e-3, 1e3), 4), 0.0)
    b["viscosity"] = pick(400.0, _r(_log_uniform(rng, 1, 1e6), 2), 0.0)
    b["vorticity"] = pick(0.0, _r(_log_uniform(rng, 1e-2, 1e4), 3))
    b["drag"] = pick("paper", "calibrated")
    b["drag_distribution"] = pick("upper_surface", "all_particles")
    b["drag_eta"] = pick(4.0e9, _r(_log_uniform(rng, 1, 1e15), 0))
    b["added_mass"] = pick(0.5, _r(rng.uniform(0, 10), 3))
    b["burst"] = bool(rng.random() < 0.8)
    b["two_way"] = bool(rng.random() < 0.15)
    for k in range(int(rng.integers(0, 4))):
        kind = pick("point", "sphere", "box", "mesh")
        e = {"type": kind, "rate": _r(_log_uniform(rng, 0.5, 1e4), 3) if rng.random() < 0.95 else 0.0,
             "size": pick("fixed", "uniform", "lognormal"),
             "velocity": [_r(x) for x in rng.uniform(-2, 2, 3)] if rng.random() < 0.3 else [0.0, 0.0, 0.0]}
        d = _log_uniform(rng, 0.05, 200) if rng.random() < 0.25 else _log_uniform(rng, 0.5, 10)
        e["diameter_mm"] = _r(d, 3)
        e["diameter_min_mm"] = _r(max(0.05, d * rng.uniform(0.2, 1.0)), 3)
        e["diameter_max_mm"] = _r(min(200.0, d * rng.uniform(1.0, 3.0)), 3)
        e["sigma"] = _r(rng.uniform(0, 1.5), 3)
        c = inside(0.2)
        if kind in ("point", "sphere"):
            e["position"] = [_r(x) for x in c]
            if kind == "sphere":
                e["radius"] = _r(0.1 * size.min() * rng.random(), 5)
        elif kind == "box":
            e["min"] = [_r(x) for x in c - 0.05 * size]
            e["max"] = [_r(x) for x in c + 0.05 * size]
        else:
            e["mesh"] = _placed_mesh(folder, meshes["sphere"], f"s{i:03d}_emitter{k}.stl", c, 0.08 * size.min())
        if rng.random() < 0.3:
            e["frame_start"] = int(fs + rng.integers(0, 4))
            e["frame_end"] = int(e["frame_start"] + rng.integers(0, 3))
        doc["emitters"].append(e)
    if rng.random() < 0.25:
        t = {"position": [_r(x) for x in lo + 0.5 * size], "strength": pick(60.0, _r(_log_uniform(rng, 1, 1e4), 2)),
             "k_ctl": pick(400.0, _r(_log_uniform(rng, 1, 1e5), 2)),
             "attraction": pick(4.0, _r(_log_uniform(rng, 1e-2, 1e3), 3)),
             "kernel_radius": _r(0.1 * size.min(), 5), "control_spacing": _r(0.06 * size.min(), 5),
             "hold": _r(rng.uniform(0, 2), 3), "ramp_in": float(rng.integers(0, 4))}
        if rng.random() < 0.5:
            t["mesh"] = _placed_mesh(folder, meshes["sphere"], f"s{i:03d}_target.stl", [0, 0, 0], 0.3 * size.min())
        else:
            t["text"] = pick("A", "Hi")
            t["text_height"] = _r(0.3 * size.min(), 5)
            t["text_depth"] = _r(0.1 * size.min(), 5)
            t["position"] = [_r(x) for x in lo + np.array([0.2, 0.4, 0.5]) * size]
        doc["targets"].append(t)
    if rng.random() < 0.25:
        pts = [[_r(x) for x in inside(0.15)] for _ in range(int(rng.integers(2, 5)))]
        doc["curves"].append({"points": pts, "closed": bool(len(pts) >= 3 and rng.random() < 0.3),
                              "direction": pick("along", "against"), "mu": pick(30.0, _r(_log_uniform(rng, 1, 1e4), 2)),
                              "suction": pick(100.0, _r(_log_uniform(rng, 1, 1e4), 2)),
                              "radius": _r(_log_uniform(rng, 0.05, 0.5) * size.min(), 5)})
    o = doc["output"]
    o["dir"] = f"runs/s{i:03d}"
    o["grids"] = [g for g in ("bubbles", "surface", "vel") if rng.random() < 0.3]
    o["particles"] = [f for f in ("usd", "ply") if rng.random() < 0.4]
    o["up_axis"] = pick("y", "z")
    o["surface_method"] = pick("zhu_bridson", "zhu_bridson", "anisotropic")
    o["checkpoint_every"] = int(rng.integers(1, 4))
    o["checkpoints_keep"] = int(rng.integers(1, 4))
    o["compression"] = pick("gzip", "lzf", "none")
    for sec in ("targets", "curves", "emitters"):
        if not doc[sec]:
            del doc[sec]
    return doc


def warmup_shots(folder: Path, meshes: dict) -> list[dict]:
    """Fixed shots that between them use every kind of kernel: their compile (or cache load) is not timed."""
    base = lambda i: random_shot(i, 0, folder, meshes)  # noqa: E731
    shots = []
    for n, (adv, surf, two_way, collider, extra) in enumerate([
            ("bfecc", "pls", True, True, "targets"), ("sl", "levelset", False, False, "curves"),
            ("bfecc", "levelset", False, True, "none"), ("sl", "pls", True, False, "targets")]):
        d = {"shot": {"name": f"warm{n}", "fps": 48.0, "frame_start": 1, "frame_end": 3, "seed": n},
             "domain": {"min": [0.0, 0.0, 0.0], "max": [0.08, 0.1, 0.06], "voxel_size": 0.005},
             "water": {"fill_level": 0.08, "boxes": [[[0.0, 0.0, 0.0], [0.03, 0.09, 0.06]]], "advection": adv,
                       "surface": surf, "dynamics": "on"},
             "solver": {}, "bubbles": {"particle_radius": 0.0007, "two_way": two_way,
                                       "vorticity": 5.0 if n % 2 else 0.0,
                                       "drag": "paper" if n == 2 else "calibrated",
                                       "drag_distribution": "all_particles" if n == 3 else "upper_surface"},
             "emitters": [{"type": t, "rate": 60.0, "size": "uniform", "diameter_min_mm": 3.0,
                           "diameter_max_mm": 5.0,
                           **({"position": [0.04, 0.01, 0.03]} if t in ("point", "sphere") else {}),
                           **({"min": [0.02, 0.005, 0.02], "max": [0.06, 0.015, 0.04]} if t == "box" else {}),
                           **({"mesh": _placed_mesh(folder, meshes["sphere"], f"warm{n}_em.stl", [0.04, 0.015, 0.03],
                                                    0.008)} if t == "mesh" else {})}
                          for t in (("point", "box") if n % 2 else ("sphere", "mesh"))],
             "output": {"dir": f"runs/warm{n}", "grids": ["bubbles", "surface", "vel"], "particles": ["usd", "ply"],
                        "surface_method": "anisotropic" if n % 2 else "zhu_bridson"}}
        if collider:
            d["water"]["colliders"] = [_placed_mesh(folder, meshes["box"], f"warm{n}_col.stl", [0.06, 0.03, 0.03],
                                                    [0.02, 0.03, 0.03])]
        if extra == "targets":
            d["targets"] = [{"text": "A", "text_height": 0.03, "text_depth": 0.01, "position": [0.02, 0.04, 0.03]},
                            {"mesh": _placed_mesh(folder, meshes["sphere"], f"warm{n}_t.stl", [0, 0, 0], 0.02),
                             "position": [0.05, 0.06, 0.03]}]
        elif extra == "curves":
            d["curves"] = [{"points": [[0.04, 0.01, 0.03], [0.04, 0.05, 0.03], [0.06, 0.08, 0.03]]}]
        shots.append(d)
    del base
    return shots


def _nonfinite_h5(path: Path) -> bool:
    """Any NaN/Inf in the simulated data of a frame cache or checkpoint: particles, water grids and the
    water's arrays (the control terms' bookkeeping holds NaN for "not yet", such as a target's t90)."""
    import h5py

    bad = []

    def visit(_name, obj):
        simulated = _name.startswith(("particles/", "grids/", "stage_state/water/"))
        if simulated and isinstance(obj, h5py.Dataset) and obj.dtype.kind == "f" and obj.size:
            if not np.isfinite(obj[()]).all():
                bad.append(_name)

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return bool(bad)


def _nonfinite_ply(path: Path) -> bool:
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii", "replace").splitlines()
    fmt = next(ln.split()[1] for ln in header if ln.startswith("format"))
    n = next(int(ln.split()[2]) for ln in header if ln.startswith("element vertex"))
    types = {"float": "f4", "double": "f8", "int": "i4", "uint": "u4", "int64": "i8", "uchar": "u1",
             "float32": "f4", "float64": "f8", "int32": "i4", "uint32": "u4", "short": "i2", "ushort": "u2"}
    props = [ln.split() for ln in header if ln.startswith("property")]
    order = "<" if "little" in fmt else ">"
    dt = np.dtype([(p[2], order + types[p[1]]) for p in props])
    arr = np.frombuffer(data, dt, count=n, offset=end) if fmt != "ascii" else None
    if arr is None:
        return False
    return any(not np.isfinite(arr[name]).all() for name in arr.dtype.names if arr.dtype[name].kind == "f")


def _nonfinite_usd(path: Path) -> bool:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    pts = UsdGeom.Points.Get(stage, "/BubbleBatch/bubbles")
    for attr in (pts.GetPointsAttr(), pts.GetVelocitiesAttr(), pts.GetWidthsAttr()):
        v = attr.Get()
        if v is not None and len(v) and not np.isfinite(np.asarray(v)).all():
            return True
    return False


def nonfinite_files(run_dir: Path) -> list[str]:
    bad = []
    for p in sorted(run_dir.rglob("*")):
        if not p.is_file() or p.name.startswith("."):
            continue
        check = {".h5": _nonfinite_h5, ".ply": _nonfinite_ply, ".usdc": _nonfinite_usd}.get(p.suffix)
        try:
            if check is not None and check(p):
                bad.append(str(p.relative_to(run_dir)))
        except Exception as err:  # noqa: BLE001 - an unreadable output is as bad as a NaN in it
            bad.append(f"{p.relative_to(run_dir)} (unreadable: {err.__class__.__name__})")
    return bad


TIME_LIMIT_MARGIN_S = 10.0  # --time-limit this far below the harness's kill: process start, checkpoint, exit


def run_shot(path: Path, timeout: float) -> tuple[int | None, float, str]:
    t0 = time.perf_counter()
    try:
        # the run's own wall-clock guard stops it (checkpointed, exit 3) before the harness would kill it
        limit = ["--time-limit", f"{max(timeout - TIME_LIMIT_MARGIN_S, 1.0):g}"]
        p = subprocess.run([sys.executable, "-m", "bubblebatch", "-q", "simulate", str(path), "--threads", "1", *limit],
                           capture_output=True, text=True, timeout=timeout, cwd=path.parent)
        return p.returncode, time.perf_counter() - t0, p.stdout + p.stderr
    except subprocess.TimeoutExpired as err:
        out = (err.stdout or b"") + (err.stderr or b"")
        return None, time.perf_counter() - t0, out.decode("utf-8", "replace") if isinstance(out, bytes) else out


def summary(doc: dict) -> str:
    w, e = doc["water"], doc.get("emitters", [])
    bits = [f"water={w['dynamics']}{'+box' if w.get('boxes') else ''}{'+col' if w.get('colliders') else ''}",
            f"emit={len(e)}" + (f"(d<={max(x['diameter_max_mm'] for x in e):g}mm)" if e else ""),
            f"r={doc['bubbles']['particle_radius'] * 1e3:g}mm", f"dx={doc['domain']['voxel_size'] * 1e3:g}mm"]
    if doc.get("targets"):
        bits.append("target")
    if doc.get("curves"):
        bits.append("curve")
    return " ".join(bits)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shots", type=int, default=200)
    ap.add_argument("--seed", type=int, default=19)
    ap.add_argument("--timeout", type=float, default=60.0, help="wall-time limit of one shot (s)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the shots and their runs (default: a temp)")
    ap.add_argument("--keep", action="store_true", help="keep the folder afterwards")
    ap.add_argument("--no-warmup", action="store_true")
    args = ap.parse_args(argv)
    folder = args.out or Path(tempfile.mkdtemp(prefix="bubblebatch-stress-"))
    folder.mkdir(parents=True, exist_ok=True)
    meshes = write_meshes(folder)
    if not args.no_warmup:
        t0 = time.perf_counter()
        for d in warmup_shots(folder, meshes):
            path = folder / f"{d['shot']['name']}.toml"
            path.write_text(shot_text(d))
            code, wall, out = run_shot(path, 3600)
            state = OUTCOMES.get(code, "crash")
            print(f"warm-up {d['shot']['name']}: {state} in {wall:.1f} s", flush=True)
            if state != "done":
                print("  " + "\n  ".join(out.strip().splitlines()[-5:]), flush=True)
        print(f"warm-up: {time.perf_counter() - t0:.0f} s (kernels compiled or loaded; not counted)", flush=True)
    counts = dict.fromkeys(("done", "guarded", "refused", "failed", "crash"), 0)
    slowest = (0.0, None)
    for i in range(args.shots):
        doc = random_shot(i, args.seed, folder, meshes)
        path = folder / f"s{i:03d}.toml"
        path.write_text(shot_text(doc))
        code, wall, out = run_shot(path, args.timeout)
        state = OUTCOMES.get(code, "crash")
        why = ""
        if code == 3:
            why = "stopped at its --time-limit, checkpointed"
        if code is None:
            state, why = "crash", f"past {args.timeout:g} s"
        elif "Traceback" in out:
            state, why = "crash", "traceback"
        bad = nonfinite_files(folder / doc["output"]["dir"]) if (folder / doc["output"]["dir"]).is_dir() else []
        if bad:
            state, why = "crash", f"NaN/Inf or unreadable in {', '.join(bad[:3])}"
        if state == "crash" and not why:
            why = f"exit {code}"
        counts[state] += 1
        if wall > slowest[0]:
            slowest = (wall, i)
        err = next((ln for ln in out.splitlines() if ln.startswith("error:")), "")
        print(f"s{i:03d} {state:<8} {wall:6.1f} s  {summary(doc)}"
              + (f"  [{why}]" if why else "") + (f"  {err[:160]}" if err and state != "done" else ""), flush=True)
        if state == "crash":
            print("  " + "\n  ".join(out.strip().splitlines()[-8:]), flush=True)
        shutil.rmtree(folder / doc["output"]["dir"], ignore_errors=True)
    if not args.keep and args.out is None:
        shutil.rmtree(folder, ignore_errors=True)
    print(f"slowest shot: s{slowest[1]:03d}, {slowest[0]:.1f} s wall" if slowest[1] is not None else "no shots")
    print(f"stress: {counts['done']} done, {counts['guarded']} guarded, {counts['refused']} refused, "
          f"{counts['failed']} failed, {counts['crash']} crashes")
    return 0 if counts["crash"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
