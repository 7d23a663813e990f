"""Write bubblebatch/kernels.json: the kernels each shipped shot compiles, for bubblebatch.warmup.

Each shot in shots/ runs its first frames in a fresh process on an empty Numba cache (a temporary
folder), with bubblebatch.warmup.recording() noting every compile started from Python: the kernel, its
argument types, its seconds and the kernels compiled inside it. Entries are merged over the shots (the
shots that needed each, the longest seconds) and written with the shots' features and Numba's version.
Run it after changing a kernel's name or argument types (tests/test_warmup.py checks the manifest
still names the package's kernels):

    .venv/bin/python scripts/record_kernels.py [--frames 8] [SHOT ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys
from bubblebatch.shot.load import load_shot, toml_string
from bubblebatch.sim.plan import stage_plan
from bubblebatch.sim.session import start_run
from bubblebatch.warmup import recording, shot_features
shot_file, out, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
shot = load_shot(shot_file, [f"shot.frame_end={frames}", f"output.dir={toml_string(out)}"])
with recording() as entries:
    start_run(shot, overwrite=True)
json.dump({"features": shot_features(shot.cfg, stage_plan(shot.cfg)), "entries": entries}, sys.stdout)
"""


def record(shot: Path, frames: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="bubblebatch-record-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "numba"), BUBBLEBATCH_WARMUP="off")
        out = subprocess.run([sys.executable, "-c", CHILD, str(shot), str(Path(tmp) / "run"), str(frames)],
                             env=env, cwd=ROOT, check=True, stdout=subprocess.PIPE)
    return json.loads(out.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("shots", nargs="*", type=Path, help="shot files (default: every shots/*.toml)")
    ap.add_argument("--frames", type=int, default=8, help="frames to run from frame 1 (default 8)")
    args = ap.parse_args()
    import numba

    shots = args.shots or sorted((ROOT / "shots").glob("*.toml"))
    merged: dict[tuple, dict] = {}
    features = {}
    for shot in shots:
        rec = record(shot, args.frames)
        features[shot.stem] = rec["features"]
        print(f"{shot.stem}: {len(rec['entries'])} kernels, "
              f"{sum(e['seconds'] for e in rec['entries']):.1f} s of compile", file=sys.stderr)
        for e in rec["entries"]:
            key = (e["kernel"], json.dumps(e["signature"]))
            m = merged.setdefault(key, dict(kernel=e["kernel"], signature=e["signature"], seconds=0.0,
                                            callees=[], shots=[]))
            m["seconds"] = max(m["seconds"], e["seconds"])
            m["callees"] += [c for c in e["callees"] if c not in m["callees"]]
            m["shots"].append(shot.stem)
    manifest = {"numba": numba.__version__, "shots": features,
                "kernels": sorted(merged.values(), key=lambda e: (e["kernel"], json.dumps(e["signature"])))}
    path = ROOT / "bubblebatch" / "kernels.json"
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {path.relative_to(ROOT)}: {len(merged)} entries from {len(shots)} shots", file=sys.stderr)


if __name__ == "__main__":
    main()
