"""Timings of the export writers: ``python bench/bench_export.py [--repeat N] [--threads N]``.

Bubbles of about 1000 particles (r = 0.45 mm, spacing 0.9 mm, so radius about 5.6 mm) scattered in a
0.5 m tank; level-set voxels r / 1.5 = 0.3 mm, the shot default. The level set is timed per surface
method (``zhu_bridson``, ``anisotropic``), with the radius ``export.frame`` passes: that of the sphere of
a particle's volume (2r)^3. Prints the median of ``--repeat`` runs after one warm-up run (which also
compiles or loads the kernels).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

R = 0.45e-3
TANK = 0.5


def scattered_bubbles(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    radius = (1000 * (2 * R) ** 3 * 3 / (4 * np.pi)) ** (1 / 3)
    g = R * (2 * np.arange(-int(radius / (2 * R)) - 1, int(radius / (2 * R)) + 1) + 1)
    ball = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    ball = ball[np.linalg.norm(ball, axis=1) < radius]
    k = max(1, round(n / len(ball)))
    return np.concatenate([ball + rng.uniform(0.05, TANK - 0.05, 3) for _ in range(k)])


def timed(fn, repeat: int) -> tuple[float, object]:
    out = fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> None:
    """Print the timings; ``argv`` are this script's options (none when run by ``python -m bench``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args([] if argv is None else argv)

    from bubblebatch.export import particle_level_set, write_frame_vdb, write_points_ply, write_points_usd
    from bubblebatch.export.levelset import METHODS
    from bubblebatch.jit import set_threads

    threads = set_threads(args.threads)
    print(f"threads {threads}, median of {args.repeat} runs")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in (10_000, 100_000):
            x = scattered_bubbles(n)
            rv = R * (6.0 / np.pi) ** (1.0 / 3.0)
            built = {}
            for method in METHODS:
                t, built[method] = timed(lambda: particle_level_set(x, rv, R / 1.5, method=method), args.repeat)
                ls = built[method]
                print(f"level set   {len(x):>7,} particles: {t * 1e3:8.1f} ms  {method:<12} "
                      f"({len(ls):,} band tiles, {len(ls.interior):,} interior)")
            ls = built["zhu_bridson"]
            meta = {"shot": "bench", "frame": 1, "fps": 24.0}
            t, _ = timed(lambda: write_frame_vdb(tmp / "f.vdb", bubbles=ls, metadata=meta, src_up="y",
                                                 dst_up="z"), args.repeat)
            print(f"vdb write   {len(x):>7,} particles: {t * 1e3:8.1f} ms  "
                  f"({(tmp / 'f.vdb').stat().st_size / 1e6:.1f} MB, Y-up to Z-up)")
            rng = np.random.default_rng(1)
            pts = dict(positions=x, velocities=rng.normal(size=x.shape), radii=np.full(len(x), R),
                       ids=np.arange(len(x)), bubble_ids=np.arange(len(x)) // 1000,
                       ages=rng.uniform(0, 2, len(x)), fps=24.0, frame=1, shot_name="bench",
                       src_up="y", dst_up="z")
            t, _ = timed(lambda: write_points_usd(tmp / "p.usdc", **pts), args.repeat)
            print(f"usd write   {len(x):>7,} particles: {t * 1e3:8.1f} ms")
            t, _ = timed(lambda: write_points_ply(tmp / "p.ply", **pts), args.repeat)
            print(f"ply write   {len(x):>7,} particles: {t * 1e3:8.1f} ms")


if __name__ == "__main__":
    main(sys.argv[1:])
