"""Every command through click's test runner: exit codes, one-line errors, nothing lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from bubblebatch import __version__
from bubblebatch.cli.main import cli

from .conftest import TINY_SHOT, write_shot


def invoke(*args):
    return CliRunner().invoke(cli, list(args))


def assert_one_line_error(r, code=2, *needles):
    assert r.exit_code == code, r.output
    assert "Traceback" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert lines, r.output
    for n in needles:
        assert any(n in ln for ln in lines), (n, r.output)


def test_version():
    r = invoke("--version")
    assert r.exit_code == 0 and __version__ in r.output


def test_validate_prints_the_stage_plan(tiny_shot):
    r = invoke("validate", str(tiny_shot))
    assert r.exit_code == 0, r.output
    assert "ok" in r.output and "run   bubbles" in r.output and "skip  water" in r.output
    assert "skip  targets    no [[targets]]" in r.output


def test_validate_reports_bad_input_on_one_line_each(tmp_path):
    shot = write_shot(tmp_path, TINY_SHOT.replace("rate = 60.0", "rate = -1\nratee = 2"))
    r = invoke("validate", str(shot))
    assert_one_line_error(r, 2, "emitters[0].rate: must be ≥ 0 (got -1)",
                          "emitters[0].ratee: unknown key; did you mean 'rate'?")


def test_malformed_toml_exits_2_naming_the_line(tmp_path):
    shot = write_shot(tmp_path, "[shot\nname = 1\n")
    assert_one_line_error(invoke("simulate", str(shot)), 2, "line 1")


def test_bad_set_override_exits_2(tiny_shot):
    assert_one_line_error(invoke("simulate", str(tiny_shot), "--set", "solver.cfl=abc"), 2, "solver.cfl: must be a number")


def test_simulate_writes_the_run_directory(tiny_shot, tmp_path):
    out = tmp_path / "out"
    r = invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:3")
    assert r.exit_code == 0, r.output
    for name in ("shot.toml", "run.json", "status.json", "stats.jsonl", "checkpoints", "cache"):
        assert (out / name).exists(), name
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "done" and status["frame"] == 3 and status["last_checkpoint"]
    stats = [json.loads(ln) for ln in (out / "stats.jsonl").read_text().splitlines()]
    assert [s["frame"] for s in stats] == [2, 3]
    for s in stats:
        assert {"substeps", "particles", "bubbles", "max_speed", "wall"} <= set(s)
        assert "bubbles.neighbours" in s["wall"]
    # air is accounted for: emitted = alive + burst
    last = stats[-1]
    assert last["emitted_particles"] == last["particles"] + last["burst_particles_total"]


def test_an_existing_run_is_not_overwritten_without_overwrite(tiny_shot, tmp_path):
    out = tmp_path / "out"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:2").exit_code == 0
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    r = invoke("simulate", str(tiny_shot), "--out", str(out), "--frames", "1:2")
    assert_one_line_error(r, 2, "already holds a run", "--overwrite")
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:2", "--overwrite").exit_code == 0


def test_an_unwritable_output_folder_exits_2(tiny_shot, tmp_path):
    # (a path below a plain file can be created by nobody, root included)
    blocker = tmp_path / "blocker"
    blocker.write_text("keep me")
    assert_one_line_error(invoke("simulate", str(tiny_shot), "--out", str(blocker / "run")), 2, "cannot write")
    assert blocker.read_text() == "keep me"


def test_an_output_path_that_is_a_file_exits_2(tiny_shot, tmp_path):
    f = tmp_path / "file"
    f.write_text("keep me")
    r = invoke("simulate", str(tiny_shot), "--out", str(f))
    assert r.exit_code == 2 and "Traceback" not in r.output and "is a file" in r.output
    assert f.read_text() == "keep me"


def test_resume_of_a_non_run_and_info_of_missing_things_exit_2(tmp_path):
    assert_one_line_error(invoke("resume", str(tmp_path)), 2, "not a bubblebatch run folder")
    assert_one_line_error(invoke("info", str(tmp_path / "nope")), 2, "no such file")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    assert_one_line_error(invoke("info", str(bad)), 2, "bad.h5")


def test_info_summarises_a_run_a_checkpoint_and_a_frame_cache(tiny_shot, tmp_path):
    out = tmp_path / "out"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:3").exit_code == 0
    r = invoke("info", str(out))
    assert r.exit_code == 0 and "status: done" in r.output and "cached frames: 1-3" in r.output
    ck = sorted((out / "checkpoints").glob("*.h5"))[-1]
    r = invoke("info", str(ck))
    assert r.exit_code == 0 and "verified" in r.output and "frame 3" in r.output
    r = invoke("info", str(out / "cache" / "tiny.0003.h5"))
    assert r.exit_code == 0 and "frame 3" in r.output


def test_resume_when_already_done_is_a_no_op(tiny_shot, tmp_path):
    """Nothing is simulated, written, rewritten or removed: every file keeps its bytes and its mtime."""
    out = tmp_path / "out"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(out), "--frames", "1:3").exit_code == 0

    def snapshot():
        return {p.relative_to(out): (p.stat().st_mtime_ns, p.read_bytes()) for p in out.rglob("*") if p.is_file()}

    before = snapshot()
    r = invoke("resume", str(out))
    assert r.exit_code == 0, r.output
    assert "nothing to do" in r.output and "done: frame 3" in r.output, r.output
    assert snapshot() == before


def test_sigterm_writes_a_checkpoint_and_exits_3_and_resume_finishes(tmp_path):
    shot = write_shot(tmp_path, TINY_SHOT.replace("frame_end = 4", "frame_end = 400"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "bubblebatch", "simulate", str(shot), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not list(out.glob("cache/*.0003.h5")):
        time.sleep(0.2)
    if proc.poll() is not None or not list(out.glob("cache/*.0003.h5")):
        proc.kill()
        output, _ = proc.communicate(timeout=60)
        pytest.fail(f"frame 3 was not written within 120 s of a running simulation (exit {proc.returncode}):\n{output}")
    proc.send_signal(signal.SIGTERM)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 3, output
    assert "Traceback" not in output
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "stopped" and status["last_checkpoint"]
    frame = status["frame"]
    assert 3 <= frame < 400  # stopped after the frame it waited for, long before the end
    assert (out / "checkpoints" / status["last_checkpoint"]).is_file()
    r = invoke("-q", "resume", str(out), "--frames", f":{frame + 1}")
    assert r.exit_code == 0, r.output
    assert json.loads((out / "status.json").read_text())["frame"] == frame + 1


def test_unexpected_errors_exit_1_with_a_traceback_only_with_v(tiny_shot, tmp_path, monkeypatch):
    from bubblebatch.sim import session

    def boom(*a, **k):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(session, "start_run", boom)
    r = invoke("simulate", str(tiny_shot), "--out", str(tmp_path / "o"))
    assert r.exit_code == 1 and "kaboom" in r.output and "Traceback" not in r.output
    r = invoke("-v", "simulate", str(tiny_shot), "--out", str(tmp_path / "o"))
    assert r.exit_code == 1 and "Traceback" in r.output


def test_every_exit_code_is_documented_in_the_readme():
    from bubblebatch import errors

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    codes = {v for k, v in vars(errors).items() if k.startswith("EXIT_")}
    assert codes == {0, 1, 2, 3, 4, 5}
    for code in codes:
        assert f"\n| {code} | " in readme, code
