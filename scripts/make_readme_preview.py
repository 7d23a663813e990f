"""Regenerate docs/demo_preview.png, the README's picture of the demo: ``python scripts/make_readme_preview.py``.

Runs shots/demo.toml into a temporary folder with its exports off (the frame caches are all a preview
reads), then draws frames 6 to 46 every 8 from the front with ``bubblebatch preview``. ``--run DIR``
draws an existing run of the demo instead of simulating it again.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "demo_preview.png"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=None, help="an existing run of shots/demo.toml")
    args = ap.parse_args()
    bb = [sys.executable, "-m", "bubblebatch", "-q"]
    with tempfile.TemporaryDirectory() as tmp:
        run = args.run
        if run is None:
            run = Path(tmp) / "demo"
            subprocess.run(bb + ["simulate", str(ROOT / "shots" / "demo.toml"), "--out", str(run),
                                 "--set", "output.particles=[]", "--set", "output.grids=[]"], check=True)
        OUT.parent.mkdir(exist_ok=True)
        subprocess.run(bb + ["preview", str(run), "--frames", "6:46:8", "--view", "front", "--size", "960x300",
                             "--out", str(OUT), "--overwrite"], check=True)
    print(f"{OUT.relative_to(ROOT)}: {OUT.stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
