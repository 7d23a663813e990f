"""A shot's first frame from an empty Numba cache, with and without compiling ahead (bubblebatch.warmup):
``python -m bench.bench_coldstart [--repeat N] [SHOT ...]``.

Each run is ``bubblebatch simulate SHOT --frames 1:2`` as a fresh process on an empty cache folder
(``NUMBA_CACHE_DIR``), timed from its start to its end: ``serial`` with ``BUBBLEBATCH_WARMUP=off`` (each
kernel compiled when first called), ``ahead`` with the default (the shot's recorded kernels compiled in
as many processes as cores first, the bubbles' once the first bubbles come), then ``warm``: the same
command again on the cache ``ahead`` filled.
Goals (issue 18): cold ≤ 60 s, warm ≤ 3 s. Medians of ``--repeat`` runs (default 1: a cold run costs a
minute or more); results go to ``bench/out/coldstart.json``.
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

ROOT = Path(__file__).resolve().parent.parent
SHOTS = ("dam_break", "slosh", "demo")


def first_frame(shot: str, cache: Path, warmup: str) -> float:
    """Seconds of ``simulate SHOT --frames 1:2`` in a fresh process on the cache folder ``cache``."""
    with tempfile.TemporaryDirectory(prefix="bench-coldstart-") as out:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), BUBBLEBATCH_WARMUP=warmup)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "bubblebatch", "-q", "simulate", str(ROOT / "shots" / f"{shot}.toml"),
                        "--frames", "1:2", "--out", str(Path(out) / "run")], env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        return time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("shots", nargs="*", default=list(SHOTS))
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    results = {}
    print(f"{'shot':<10} {'serial s':>9} {'ahead s':>8} {'ratio':>6} {'warm s':>7}   (cores: {os.cpu_count()})")
    for shot in args.shots:
        runs = {"serial": [], "ahead": [], "warm": []}
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory(prefix="bench-numba-") as tmp:
                runs["serial"].append(first_frame(shot, Path(tmp) / "serial", "off"))
                runs["ahead"].append(first_frame(shot, Path(tmp) / "ahead", "on"))
                runs["warm"].append(first_frame(shot, Path(tmp) / "ahead", "on"))
        med = {k: statistics.median(v) for k, v in runs.items()}
        results[shot] = {"runs": runs, "median": med}
        print(f"{shot:<10} {med['serial']:9.1f} {med['ahead']:8.1f} {med['serial'] / med['ahead']:6.2f} "
              f"{med['warm']:7.2f}", flush=True)
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "coldstart.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
