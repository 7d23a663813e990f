"""`make bench`: run every benchmark module (bench/bench_*.py) or those named: python -m bench NAME...

Benchmarks print run time beside error; they are never part of `make test`.
"""

import importlib
import pkgutil
import sys
from pathlib import Path

names = sys.argv[1:] or sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)])
                               if m.name.startswith("bench_"))
for name in names:
    mod = importlib.import_module(f"bench.{name if name.startswith('bench_') else 'bench_' + name}")
    print(f"== {mod.__name__}", flush=True)
    mod.main([])  # each bench's own defaults: sys.argv here holds the bench names, not its options
