"""Wedge throughput on Dask against a plain loop, and the preview sheet's time:
``python -m bench.bench_wedge [--frames N] [--repeat N] [--skip-preview]``.

A 4-variant wedge (bubbles.cohesion 0.5, 0.8, 1.2, 1.5) of the demo shot's first ``--frames`` frames
(outputs as the demo writes them; about 15 s a variant on one thread: a variant of a real wedge runs
minutes, so a fixed start-up of a few seconds would swamp a 1-s variant), each configuration run as a
fresh process and timed from its start to its end (imports, kernel loading from Numba's cache and, for
Dask, the cluster's start-up included):

* ``loop x1``: one process running the four variants one after another through ``sim.session.start_run``
  with one Numba thread (what a script of ``simulate --threads 1`` calls does, without their start-ups);
* ``loop x2``: the same with two Numba threads;
* ``wedge 1w`` and ``wedge 2w``: ``bubblebatch wedge --workers 1`` / ``--workers 2`` (one thread each);
* ``2 loops``: two ``loop x1`` processes at once, variants 1, 3 and 2, 4: the 2-worker wedge's work
  without Dask, so its speed-up is what this machine gives two processes of this simulation.

Dask overhead is ``wedge 1w / loop x1 - 1``, and, less exposed to the machine's load, the difference of
their seconds outside the variants' own runs (start-up, cluster, scheduling) over the wedge's wall; the
speed-up is ``wedge 1w / wedge 2w``. Beside it, the machine's own ceiling measured in the same run: the
throughput of two copies of a pure-Python CPU loop against one (on shared cores it is below 2). The
preview time is that of ``bubblebatch preview`` drawing 12 frames of the demo (run here first, exports
off, unless ``--demo-run`` names a run of it). Medians of ``--repeat`` runs after one warm-up of each
(compiling or loading the kernels); results go to ``bench/out/wedge.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VALUES = ("0.5", "0.8", "1.2", "1.5")
ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "shots" / "demo.toml"
SPIN = "s = 0\nfor i in range(20_000_000):\n    s += i"
LOOP = """
import sys, time
from bubblebatch.jit import set_threads
from bubblebatch.shot.load import load_shot, toml_string
from bubblebatch.sim.session import start_run
shot_file, out, threads, frames = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
which = [int(x) for x in sys.argv[5].split(",")] if len(sys.argv) > 5 else None  # 1-based variants to run
set_threads(threads)
walls = []
for i, c in enumerate({values!r}, 1):
    if which is not None and i not in which:
        continue
    t = time.perf_counter()
    shot = load_shot(shot_file, [f"bubbles.cohesion={{c}}", f"shot.frame_end={{frames}}",
                                 f"output.dir={{toml_string(out + '/v%d' % i)}}"])
    start_run(shot, overwrite=True)
    walls.append(time.perf_counter() - t)
print(sum(walls))
"""


def _timed(cmd: list[str]) -> float:
    return _run(cmd)[0]


def _run(cmd: list) -> tuple[float, str]:
    """Wall seconds of a command (or of a list of commands run at once), and its standard output."""
    if cmd and isinstance(cmd[0], list):
        t = time.perf_counter()
        procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT) for c in cmd]
        outs = [p.communicate() for p in procs]
        if any(p.returncode for p in procs):
            raise RuntimeError(f"{cmd} failed:\n" + "\n".join(o + e for o, e in outs))
        return time.perf_counter() - t, "".join(o for o, _ in outs)
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}")
    return time.perf_counter() - t, r.stdout


def _in_variants(name: str, out: Path, stdout: str) -> float:
    """Seconds spent running the variants themselves (in their tasks, or in the loop's start_run calls)."""
    if name.startswith("loop"):
        return float(stdout.strip().splitlines()[-1])
    return sum(v["wall_s"] for v in json.loads((out / "wedge.json").read_text())["variants"])


def main(argv: list[str] | None = None) -> None:
    """Print the timings; ``argv`` are this script's options (none when run by ``python -m bench``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24, help="frame_end of each variant (frame 1 is the start)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-preview", action="store_true")
    ap.add_argument("--demo-run", type=Path, default=None, help="an existing run of shots/demo.toml to preview")
    args = ap.parse_args([] if argv is None else argv)

    py = sys.executable
    bb = [py, "-m", "bubblebatch", "-q"]
    results: dict = {"frames": args.frames, "variants": len(VALUES), "repeat": args.repeat}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        loop = LOOP.format(values=VALUES)
        vary = ["--vary", "bubbles.cohesion=" + ",".join(VALUES), "--set", f"shot.frame_end={args.frames}"]
        frames = str(args.frames)
        configs = {
            "loop x1": lambda out: [py, "-c", loop, str(DEMO), str(out), "1", frames],
            "loop x2": lambda out: [py, "-c", loop, str(DEMO), str(out), "2", frames],
            "wedge 1w": lambda out: bb + ["wedge", str(DEMO), *vary, "--out", str(out), "--workers", "1"],
            "wedge 2w": lambda out: bb + ["wedge", str(DEMO), *vary, "--out", str(out), "--workers", "2"],
            # the same work as "wedge 2w" without Dask: two plain processes, variants 1, 3 and 2, 4
            "2 loops": lambda out: [[py, "-c", loop, str(DEMO), str(out), "1", frames, "1,3"],
                                    [py, "-c", loop, str(DEMO), str(out), "1", frames, "2,4"]],
        }
        _timed(configs["wedge 2w"](tmp / "warm"))  # compile or load the kernels once
        times: dict[str, list[float]] = {k: [] for k in configs}
        outside: dict[str, list[float]] = {k: [] for k in configs}
        load, ceiling = [], []
        for rep in range(args.repeat):
            for name, cmd in configs.items():  # interleaved, so machine load drifts hit every configuration
                out_dir = tmp / f"{name.replace(' ', '_')}_{rep}"
                load.append(os.getloadavg()[0])
                wall, stdout = _run(cmd(out_dir))
                times[name].append(wall)
                if name not in ("wedge 2w", "2 loops"):  # overlapping variants: their sum is not in the wall
                    outside[name].append(wall - _in_variants(name, out_dir, stdout))
            ceiling.append(_two_process_ceiling(py))
        med = {k: statistics.median(v) for k, v in times.items()}
        med_out = {k: statistics.median(v) for k, v in outside.items() if v}
        results["seconds"] = {k: [round(t, 3) for t in v] for k, v in times.items()}
        results["median_s"] = {k: round(v, 3) for k, v in med.items()}
        results["outside_variants_median_s"] = {k: round(v, 3) for k, v in med_out.items()}
        results["load_average_1min"] = [round(x, 2) for x in load]
        results["dask_overhead"] = round(med["wedge 1w"] / med["loop x1"] - 1.0, 4)
        # the part of it that is the Dask path's own: start-up and scheduling outside the variants' runs
        results["dask_overhead_outside_variants"] = round((med_out["wedge 1w"] - med_out["loop x1"]) / med["wedge 1w"], 4)
        results["speedup_2_workers"] = round(med["wedge 1w"] / med["wedge 2w"], 3)
        results["loop_2_threads_speedup"] = round(med["loop x1"] / med["loop x2"], 3)
        results["two_plain_processes_speedup"] = round(med["loop x1"] / med["2 loops"], 3)
        results["machine_two_process_ceiling"] = [round(c, 3) for c in ceiling]
        results["machine_two_process_ceiling_median"] = round(statistics.median(ceiling), 3)
        print(f"4-variant wedge of the demo, {args.frames - 1} frames each, median of {args.repeat} (wall s, fresh processes):")
        for k, v in med.items():
            print(f"  {k:<9} {v:7.2f} s   ({', '.join(f'{t:.2f}' for t in times[k])})")
        print("  outside the variants' own runs (start-up, cluster, scheduling), median s: "
              + ", ".join(f"{k} {v:.2f}" for k, v in med_out.items()))
        print(f"  Dask overhead (wedge 1w / loop x1 - 1): {100 * results['dask_overhead']:+.1f} %   (goal <= 5 %); "
              f"of it outside the variants: {100 * results['dask_overhead_outside_variants']:+.1f} % of the wedge's wall")
        print(f"  machine load (1-min average) during the runs: {min(load):.1f} to {max(load):.1f} on "
              f"{os.cpu_count()} cores")
        print(f"  2 workers vs 1: {results['speedup_2_workers']:.2f}x   (goal >= 1.8x on 2 free cores); "
              f"the machine's ceiling in the same run (2 CPU loops vs 1): "
              f"{results['machine_two_process_ceiling_median']:.2f}x ({', '.join(f'{c:.2f}' for c in ceiling)})")
        print(f"  two plain processes (2 loops) vs loop x1: {results['two_plain_processes_speedup']:.2f}x "
              f"(the same work as the 2-worker wedge, without Dask)")
        print(f"  loop at 2 threads vs 1: {results['loop_2_threads_speedup']:.2f}x")

        if not args.skip_preview:
            demo = args.demo_run
            if demo is None:
                demo = tmp / "demo"
                t = _timed(bb + ["simulate", str(ROOT / "shots" / "demo.toml"), "--out", str(demo),
                                 "--set", "output.particles=[]", "--set", "output.grids=[]"])
                print(f"  (demo run for the preview: {t:.1f} s)")
            pt = []
            for rep in range(max(args.repeat, 3)):
                png = tmp / f"preview{rep}.png"
                pt.append(_timed(bb + ["preview", str(demo), "--out", str(png)]))
            inner = []
            for rep in range(max(args.repeat, 3)):
                t = time.perf_counter()
                _preview_in_process(demo, tmp / f"inner{rep}.png")
                inner.append(time.perf_counter() - t)
            results["preview_12_frames_s"] = round(statistics.median(pt), 3)
            results["preview_12_frames_in_process_s"] = round(statistics.median(inner), 3)
            print(f"  preview of 12 demo frames: {statistics.median(pt):.2f} s as a command "
                  f"(process start and imports included), {statistics.median(inner):.2f} s drawing and writing "
                  f"(goal <= 2 s)")
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "wedge.json").write_text(json.dumps(results, indent=2) + "\n")


def _two_process_ceiling(py: str) -> float:
    """Throughput of two concurrent processes of a pure-Python loop over one alone (2.0 on two free
    cores): what any two processes can get from this machine at the moment."""
    one = _timed([py, "-c", SPIN])
    t = time.perf_counter()
    procs = [subprocess.Popen([py, "-c", SPIN], stdout=subprocess.DEVNULL) for _ in range(2)]
    for p in procs:
        p.wait()
    return 2.0 * one / (time.perf_counter() - t)


def _preview_in_process(run: Path, png: Path) -> None:
    from bubblebatch.preview.scene import choose_frames
    from bubblebatch.preview.sheet import render_sheet, save_png
    from bubblebatch.preview.source import all_frames, rows_of

    rows = rows_of(run)
    save_png(render_sheet(rows, choose_frames(all_frames(rows), None), ["front"]), png)


if __name__ == "__main__":
    main(sys.argv[1:])
