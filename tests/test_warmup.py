"""Compiling ahead of a run (bubblebatch.warmup): the manifest names the package's kernels, a shot picks
the closest shipped shots' kernels, groups never split a kernel's argument types, and a group compiled
in another process is what a later process loads from Numba's cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bubblebatch import warmup
from bubblebatch.shot.load import load_shot
from bubblebatch.sim.plan import stage_plan

ROOT = Path(__file__).resolve().parents[1]
SHOTS = sorted((ROOT / "shots").glob("*.toml"))


def features(cfg):
    return warmup.shot_features(cfg, stage_plan(cfg))


def test_types_round_trip_through_json():
    import numba
    from numba.core import types

    for t in (types.float64, types.int64, types.boolean, types.float32, types.int32,
              types.float64[:, :, ::1], types.int64[:], types.Array(types.float32, 2, "A", readonly=True)):
        code = warmup.encode_type(t)
        assert warmup.decode_type(json.loads(json.dumps(code))) == t
    with pytest.raises(TypeError):
        warmup.encode_type(types.UniTuple(types.int64, 3))
    assert numba.typeof(True) == warmup.decode_type("bool")


def test_manifest_names_the_packages_kernels_and_the_shipped_shots():
    import numba

    m = warmup.load_manifest()
    assert m["numba"] == numba.__version__, "record again: scripts/record_kernels.py"
    assert m["kernels"], "record again: scripts/record_kernels.py"
    for e in m["kernels"]:
        d = warmup.dispatcher(e["kernel"])
        assert d is not None, f"{e['kernel']} is no longer a kernel: run scripts/record_kernels.py"
        assert len(tuple(warmup.decode_type(c) for c in e["signature"])) == d.py_func.__code__.co_argcount
    for shot in SHOTS:
        assert m["shots"][shot.stem] == features(load_shot(shot, []).cfg), \
            f"{shot.name} changed its features: run scripts/record_kernels.py"


def test_a_shot_takes_the_closest_shipped_shots_kernels():
    m = warmup.load_manifest()
    cfg = load_shot(ROOT / "shots" / "dam_break.toml", []).cfg
    picked = {(e["kernel"], json.dumps(e["signature"])) for e in warmup.needed(m, features(cfg))}
    own = {(e["kernel"], json.dumps(e["signature"])) for e in m["kernels"] if "dam_break" in e["shots"]}
    assert picked == own  # slosh's features are a strict subset of the dam break's: its serial builds stay out
    bubbles_only = warmup.needed(m, ["bubbles", "buoyancy", "drag", "pressure", "shape"])
    assert bubbles_only and not any(e["kernel"].startswith("bubblebatch.water.") for e in bubbles_only)
    assert warmup.needed(m, []) == []


def _entry(name, seconds, callees=(), sig=("float64",)):
    return dict(kernel=name, signature=list(sig), seconds=seconds, callees=[list(c) for c in callees])


def test_groups_keep_a_kernels_argument_types_together_and_balance_the_rest():
    h1, h2 = ("m:helper", ["float64"]), ("m:helper", ["int64"])
    entries = [_entry("m:a", 5.0, [h1]), _entry("m:b", 5.0, [h2]), _entry("m:c", 4.0, [h1]),
               _entry("m:d", 6.0), _entry("m:e", 4.0), _entry("m:f", 1.0, [("m:other", ["float64"])]),
               _entry("m:g", 1.0, [("m:other", ["float64"])])]
    parts = warmup.groups(entries, 2)
    where = {e["kernel"]: i for i, g in enumerate(parts) for e in g}
    assert where["m:a"] == where["m:b"] == where["m:c"]  # helper compiled with two argument types
    assert sorted(sum(e["seconds"] for e in g) for g in parts) == [12.0, 14.0]
    assert warmup.groups(entries, 2) == parts
    assert len(warmup.groups(entries, 8)) == 5  # one unit of three, four alone
    assert [len(g) for g in warmup.groups(entries, 1)] == [7]


CHILD = r"""
import json, sys
from bubblebatch import warmup
entries = json.loads(sys.argv[1])
if sys.argv[2] == "warm":
    print(json.dumps(warmup.warm(entries, 2, min_seconds=0.0)[0]))
else:
    out = []
    for e in entries:
        d = warmup.dispatcher(e["kernel"])
        cached = warmup.is_cached(e)
        d.compile(tuple(warmup.decode_type(c) for c in e["signature"]))
        out.append([cached, sum(d.stats.cache_hits.values()), sum(d.stats.cache_misses.values())])
    print(json.dumps(out))
"""


def test_kernels_compiled_ahead_in_other_processes_load_from_the_cache(tmp_path):
    m = warmup.load_manifest()
    cheap = sorted((e for e in m["kernels"] if e["kernel"].startswith("bubblebatch.water.cg_vectors:")),
                   key=lambda e: e["seconds"])[:4]
    assert len(cheap) == 4
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    def child(mode):
        out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(cheap), mode], env=env, check=True,
                             stdout=subprocess.PIPE, cwd=ROOT)
        return json.loads(out.stdout.decode().strip().splitlines()[-1])

    before = child("check")  # a first process compiles them itself: misses, then cached
    assert all(c == [False, 0, 1] for c in before)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba2")
    assert child("warm") == 4  # a compile process started by this one compiles them ...
    assert all(c == [True, 1, 0] for c in child("check"))  # ... and a later process only loads them


def test_compile_processes_are_capped_by_cores_memory_and_work(monkeypatch):
    started = []

    class Proc:
        returncode = 0

        def __init__(self, cmd, **kw):
            started.append(json.loads(Path(cmd[-1]).read_text()))

        def communicate(self):
            return b"", b""

    monkeypatch.setattr(warmup.subprocess, "Popen", Proc)
    monkeypatch.setattr(warmup, "is_cached", lambda e: False)
    entries = [_entry(f"m:k{i}", 2.0) for i in range(40)]  # 80 s of recorded compile
    assert warmup.warm(entries, 64)[0] == 40 and len(started) == warmup.MAX_PROCESSES
    started.clear()
    assert warmup.warm(entries[:6], 64)[0] == 6 and len(started) == 2  # 12 s: two processes of >= 5 s
    started.clear()
    assert warmup.warm(entries[:2], 64) == (0, 0.0) and not started  # 4 s: the run compiles them itself
    assert warmup.warm(entries, 1) == (0, 0.0) and not started


def test_a_wedge_compiles_each_kernel_of_its_variants_once(monkeypatch):
    seen = {}
    monkeypatch.setattr(warmup, "warm", lambda entries, workers: seen.setdefault("entries", entries) and (0, 0.0))
    demo = [load_shot(ROOT / "shots" / "demo.toml", [f"bubbles.cohesion={c}"]).cfg for c in (0.5, 1.5)]
    dam = load_shot(ROOT / "shots" / "dam_break.toml", []).cfg
    cfgs = demo + [dam]
    warmup.warm_for_variants(cfgs, [stage_plan(c) for c in cfgs], 2)
    keys = [(e["kernel"], json.dumps(e["signature"])) for e in seen["entries"]]
    m = warmup.load_manifest()
    want = {(e["kernel"], json.dumps(e["signature"])) for c in (demo[0], dam) for e in warmup.needed(m, features(c))}
    assert len(keys) == len(set(keys)) and set(keys) == want


def test_without_bubbles_yet_the_bubbles_kernels_are_left_out_and_taken_alone_later(monkeypatch):
    seen = []
    monkeypatch.setenv("BUBBLEBATCH_WARMUP", "on")
    monkeypatch.setattr(warmup, "warm", lambda entries, workers: seen.append(entries) or (0, 0.0))
    cfg = load_shot(ROOT / "shots" / "dam_break.toml", []).cfg
    plan = stage_plan(cfg)
    for bubbles in (False, True, None):
        warmup.warm_for_shot(cfg, plan, 2, bubbles=bubbles)
    water, bubbles, every = ({(e["kernel"], json.dumps(e["signature"])) for e in s} for s in seen)
    assert water and bubbles and water | bubbles == every and not water & bubbles
    assert all(warmup.is_bubble_kernel(e) for e in seen[1]) and not any(warmup.is_bubble_kernel(e) for e in seen[0])
    assert any(k.startswith("bubblebatch.water.") for k, _ in water)


def test_the_bubble_stage_calls_its_first_particles_hook_once_before_their_first_forces():
    from bubblebatch.model.particles import AirParticles
    from bubblebatch.model.state import Clock, SimState
    from bubblebatch.model.water_field import StillWater
    from bubblebatch.shot.load import parse_shot_text
    from bubblebatch.sim.plan import bubble_stage

    from .conftest import packed_bubbles

    cfg = parse_shot_text("[domain]\nmin = [-0.1, 0.0, -0.1]\nmax = [0.1, 0.2, 0.1]\nvoxel_size = 0.01\n",
                          Path("/tmp/t.toml")).cfg
    stage = bubble_stage(cfg, StillWater(1, 0.19, []))
    calls = []
    stage.on_first_particles = lambda: calls.append(len(state.particles))
    state = SimState(Clock(0, 0.0), AirParticles())
    stage.prepare(state)
    assert calls == []
    state = packed_bubbles(cfg, [[0.0, 0.1, 0.0]], [4.0])
    stage.prepare(state)
    stage.prepare(state)
    assert calls == [len(state.particles)] and stage.on_first_particles is None


def test_a_water_run_without_air_particles_yet_warms_the_bubbles_as_they_come(tiny_shot, tmp_path, monkeypatch):
    from bubblebatch.sim.session import start_run

    from .conftest import write_shot
    from .test_resume_bitwise import WATER_SHOT

    seen = []
    monkeypatch.setenv("BUBBLEBATCH_WARMUP", "on")
    monkeypatch.setattr(warmup, "warm", lambda entries, workers: seen.append(entries) or (0, 0.0))
    wet = write_shot(tmp_path, WATER_SHOT, "wet.toml")
    start_run(load_shot(wet, ["shot.frame_end=3", f"output.dir=\"{tmp_path / 'wet'}\""]), overwrite=False)
    assert len(seen) == 2  # the water's ahead, then the bubbles' when the emitter's first came
    assert seen[0] and not any(warmup.is_bubble_kernel(e) for e in seen[0])
    assert seen[1] and all(warmup.is_bubble_kernel(e) for e in seen[1])
    seen.clear()  # bubbles alone: all of them first, since nothing else runs
    start_run(load_shot(tiny_shot, ["shot.frame_end=3", f"output.dir=\"{tmp_path / 'dry'}\""]), overwrite=False)
    assert len(seen) == 1 and any(warmup.is_bubble_kernel(e) for e in seen[0])
