"""Every shot in shots/ validates and runs for a frame (exports included); in the slow run, to its end."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.shot import load_shot

SHOTS = sorted((Path(__file__).parents[1] / "shots").glob("*.toml"))


@pytest.mark.parametrize("shot", SHOTS, ids=[s.stem for s in SHOTS])
def test_shot_runs_a_frame(shot, tmp_path):
    r = CliRunner().invoke(cli, ["validate", str(shot)])
    assert r.exit_code == 0, r.output
    start = load_shot(shot).cfg["shot"]["frame_start"]
    out = tmp_path / shot.stem
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot), "--out", str(out), "--frames", f"{start}:{start + 1}"])
    assert r.exit_code == 0, r.output
    assert len(list((out / "cache").glob("*.h5"))) == 2


@pytest.mark.slow
@pytest.mark.parametrize("shot", SHOTS, ids=[s.stem for s in SHOTS])
def test_shot_runs_to_its_last_frame(shot, tmp_path):
    """The whole shot, as `make demo` runs the demo (all of them: about 8 min on 2 cores)."""
    out = tmp_path / shot.stem
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot), "--out", str(out)])
    assert r.exit_code == 0, r.output
    shot_cfg = load_shot(shot).cfg["shot"]
    assert len(list((out / "cache").glob("*.h5"))) == shot_cfg["frame_end"] - shot_cfg["frame_start"] + 1
