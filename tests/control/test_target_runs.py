"""Targets in whole runs: resume bit for bit, the shot hash over mesh contents, old checkpoints, bad input."""

from __future__ import annotations

import textwrap

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.io import checkpoint
from tests.control.test_targets import box_mesh

SHOT = """
[shot]
name = "gather"
fps = 48
frame_start = 1
frame_end = 8
seed = 2
[domain]
min = [0.0, 0.0, 0.0]
max = [0.05, 0.08, 0.05]
[water]
fill_level = 0.075
[bubbles]
particle_radius = 0.0008
[[emitters]]
type = "box"
min = [0.015, 0.005, 0.015]
max = [0.035, 0.01, 0.035]
rate = 150.0
diameter_mm = 4.0
[[targets]]
mesh = "box.obj"
position = [0.025, 0.03, 0.025]
rotation = [[1, [0.0, 0.0, 0.0]], [8, [0.0, 30.0, 0.0]]]
ramp_in = 2
[output]
dir = "run"
particles = []
grids = []
checkpoint_every = 2
checkpoints_keep = 10
"""


def run(args, code=0):
    r = CliRunner().invoke(cli, ["-q", *args], catch_exceptions=False)
    assert r.exit_code == code, r.output
    return r


@pytest.fixture
def gather_shot(tmp_path):
    box_mesh(tmp_path, extents=(0.012, 0.01, 0.012))
    path = tmp_path / "gather.toml"
    path.write_text(textwrap.dedent(SHOT))
    return path


def final(run_dir):
    return checkpoint.read_checkpoint(checkpoint.list_checkpoints(run_dir / "checkpoints")[-1])


def test_a_run_with_a_target_resumes_bit_for_bit(gather_shot, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(["simulate", str(gather_shot), "--out", str(straight), "--frames", "1:7"])
    run(["simulate", str(gather_shot), "--out", str(split), "--frames", "1:4"])
    run(["resume", str(split), "--frames", ":7"])
    (a, _), (b, _) = final(straight), final(split)
    assert len(a.particles) > 50 and "targets" in a.stage_state
    assert checkpoint.state_digest(a) == checkpoint.state_digest(b)
    sa = (straight / "stats.jsonl").read_text().splitlines()
    sb = (split / "stats.jsonl").read_text().splitlines()
    import json

    ma = [json.loads(x)["targets"] for x in sa]
    mb = [json.loads(x)["targets"] for x in sb]
    assert ma == mb and ma[-1][0]["weight"] == 1.0


def test_an_edited_mesh_is_another_shot(gather_shot, tmp_path):
    from bubblebatch.shot.load import load_shot

    h0 = load_shot(gather_shot).hash
    box_mesh(tmp_path, extents=(0.012, 0.01, 0.013))
    assert load_shot(gather_shot).hash != h0


def test_a_checkpoint_of_an_older_schema_is_refused_with_its_version(gather_shot, tmp_path):
    out = tmp_path / "r"
    run(["simulate", str(gather_shot), "--out", str(out), "--frames", "1:3"])
    ck = checkpoint.list_checkpoints(out / "checkpoints")[-1]
    with h5py.File(ck, "r+") as f:
        f.attrs["schema_version"] = 1
        f.attrs["bubblebatch_version"] = "0.1.0"
    with pytest.raises(checkpoint.CheckpointError, match=r"schema 1 \(written by bubblebatch 0.1.0\) is older"):
        checkpoint.read_checkpoint(ck)


BAD = [
    ("mesh = \"open.obj\"", "targets[0].mesh: not a closed (watertight) mesh"),
    ("mesh = \"empty.obj\"", "targets[0].mesh:"),
    ("mesh = \"nan.obj\"", "targets[0].mesh:"),
    ("text = \"   \"", "targets[0].text: must hold at least one visible character"),
    ("text = \"A\"\nfont = \"nofont.ttf\"", "targets[0].font: font file not found"),
    ("mesh = \"box.obj\"\nscale = [[5, 1.0], [3, 2.0]]", "targets[0].scale: keyframes must be in strictly increasing"),
    ("mesh = \"box.obj\"\nposition = [0.5, 0.03, 0.025]", "targets[0].position: the placed target"),
]


@pytest.mark.parametrize("target, message", BAD, ids=[b[1].split(":")[1].strip()[:24] for b in BAD])
def test_bad_targets_exit_2_with_one_line_naming_file_and_key(tmp_path, target, message):
    import trimesh

    box_mesh(tmp_path, extents=(0.012, 0.01, 0.012))
    box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    trimesh.Trimesh(box.vertices, box.faces[:-2]).export(tmp_path / "open.obj")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    (tmp_path / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n")
    text = SHOT.split("[[targets]]")[0] + "[[targets]]\n" + target + "\n"
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(text))
    r = CliRunner().invoke(cli, ["validate", str(path)])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(path) in lines[0] and message in lines[0], r.output
    assert "Traceback" not in r.output


def test_simulate_warns_of_a_target_its_emitters_cannot_fill(tmp_path):
    box_mesh(tmp_path, extents=(0.012, 0.01, 0.012))
    path = tmp_path / "gather.toml"
    path.write_text(textwrap.dedent(SHOT).replace("rate = 150.0", "rate = 5.0").replace("frame_end = 8", "frame_end = 2"))
    r = CliRunner().invoke(cli, ["simulate", str(path)], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "targets[0]" in r.output and "it will not fill" in r.output, r.output
