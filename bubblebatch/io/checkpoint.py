"""HDF5 checkpoints: everything needed to continue a run, written atomically and verified on read.

Layout: root attributes (format, schema version, bubblebatch version, the shot's TOML verbatim, its
overrides and hash, a SHA-256 of the state, the clock, counters and emitters as JSON);
/particles/<field> datasets; /stage_state/<owner>/<name> datasets, one group per owner of
``SimState.stage_state`` (the grid water, a control term), written, digested and read by one path.
Only the current schema is read: an older checkpoint is refused with the version that wrote it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..model.particles import FIELDS, AirParticles
from ..model.state import Clock, Counters, EmitterState, SimState
from ..errors import UserError
from .atomic import h5_file_atomic

FORMAT = "bubblebatch-checkpoint"
SCHEMA_VERSION = 2  # 2: generic stage state (/stage_state), shot hash over mesh contents
_NAME = re.compile(r"^ckpt\.(\d{6})\.(\d{9})\.h5$")


class CheckpointError(UserError):
    pass


def checkpoint_name(state: SimState) -> str:
    return f"ckpt.{state.clock.frame:06d}.{state.clock.substep:09d}.h5"


def state_digest(state: SimState) -> str:
    """SHA-256 over every piece of state, in a fixed order: equal digests mean bit-equal states."""
    h = hashlib.sha256()
    h.update(json.dumps(_scalars(state), sort_keys=True).encode())
    for k in FIELDS:
        h.update(k.encode())
        h.update(np.ascontiguousarray(state.particles.arrays[k]).tobytes())
    for owner in sorted(state.stage_state):
        arrays = state.stage_state[owner]
        if not arrays:
            continue  # an owner with nothing kept is the same state as no owner
        h.update(b"\0" + owner.encode() + b"\0")
        for k in sorted(arrays):
            a = np.ascontiguousarray(arrays[k])
            h.update(k.encode() + b"\0" + str(a.dtype).encode() + str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def _scalars(state: SimState) -> dict:
    return {"clock": dataclasses.asdict(state.clock), "counters": dataclasses.asdict(state.counters),
            "emitters": [dataclasses.asdict(e) for e in state.emitters],
            "next_pid": state.next_pid, "next_bubble": state.next_bubble}


def write_checkpoint(directory: Path, state: SimState, shot, compression: str | None) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / checkpoint_name(state)
    comp = None if compression in (None, "none") else compression
    with h5_file_atomic(path) as f:
        f.attrs["format"] = FORMAT
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["bubblebatch_version"] = __version__
        f.attrs["shot_toml"] = shot.text
        f.attrs["shot_overrides"] = json.dumps(shot.overrides)
        f.attrs["shot_hash"] = shot.hash
        f.attrs["scalars"] = json.dumps(_scalars(state))
        g = f.create_group("particles")
        for k in FIELDS:
            a = state.particles.arrays[k]
            g.create_dataset(k, data=a, compression=comp if a.size else None)
        sg = f.create_group("stage_state")
        for owner in sorted(state.stage_state):
            if not state.stage_state[owner]:
                continue
            og = sg.create_group(owner)
            for k, a in sorted(state.stage_state[owner].items()):
                a = np.asarray(a)
                og.create_dataset(k, data=a, compression=comp if a.ndim and a.size else None)
        f.attrs["state_sha256"] = state_digest(state)
    return path


def read_checkpoint(path: Path) -> tuple[SimState, dict]:
    """Load and verify a checkpoint; returns the state and the root attributes. Raises CheckpointError."""
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            if attrs.get("format") != FORMAT:
                raise CheckpointError(f"{path}: not a bubblebatch checkpoint (format {attrs.get('format')!r})")
            version = int(attrs.get("schema_version", -1))
            if version != SCHEMA_VERSION:
                raise CheckpointError(
                    f"{path}: checkpoint schema {version} (written by bubblebatch "
                    f"{attrs.get('bubblebatch_version', '?')}) is {'newer' if version > SCHEMA_VERSION else 'older'} "
                    f"than this bubblebatch {__version__} reads (schema {SCHEMA_VERSION}); rerun the shot with it")
            sc = json.loads(attrs["scalars"])
            particles = AirParticles({k: f["particles"][k][()] for k in FIELDS})
            stage_state = {owner: {k: g[k][()] for k in g} for owner, g in f["stage_state"].items()}
    except CheckpointError:
        raise
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}: unreadable or truncated checkpoint ({err.__class__.__name__}: {err})") from None
    state = SimState(clock=Clock(**sc["clock"]), particles=particles, next_pid=sc["next_pid"],
                     next_bubble=sc["next_bubble"], emitters=[EmitterState(**e) for e in sc["emitters"]],
                     counters=Counters(**sc["counters"]), stage_state=stage_state)
    if state_digest(state) != attrs.get("state_sha256"):
        raise CheckpointError(f"{path}: corrupt checkpoint (state checksum does not match)")
    return state, attrs


def list_checkpoints(directory: Path) -> list[Path]:
    """Checkpoints in a run, oldest first."""
    if not directory.is_dir():
        return []
    found = [(m.group(1), m.group(2), p) for p in directory.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, _, p in sorted(found)]


def prune_checkpoints(directory: Path, keep: int) -> None:
    for p in list_checkpoints(directory)[:-keep]:
        p.unlink(missing_ok=True)


def newest_good_checkpoint(directory: Path, warn) -> tuple[SimState, dict, Path]:
    """The newest checkpoint that reads and verifies; bad ones are reported through ``warn`` and skipped."""
    candidates = list_checkpoints(directory)
    for p in reversed(candidates):
        try:
            state, attrs = read_checkpoint(p)
            return state, attrs, p
        except CheckpointError as err:
            warn(f"{err}; skipped")
    raise CheckpointError(f"{directory}: no usable checkpoint" + ("" if candidates else " (none written)"))

