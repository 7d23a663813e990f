"""`bubblebatch wedge`: variants on a 2-worker Dask LocalCluster equal serial `simulate --set` runs bit
for bit, a killed worker's variant resumes from its checkpoint to the same state, bad values stop the
whole wedge before anything runs, and a re-run skips what is finished."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.io import checkpoint

from .conftest import TINY_SHOT, write_shot

VARY = ["--vary", "bubbles.cohesion=0.5,1.5", "--vary", "bubbles.viscosity=200,400"]


def invoke(*args):
    return CliRunner().invoke(cli, list(args))


def final_digest(run_dir: Path) -> str:
    """The state SHA-256 of a run's last checkpoint (written at its last frame)."""
    last = checkpoint.list_checkpoints(Path(run_dir) / "checkpoints")[-1]
    with h5py.File(last, "r") as f:
        return f.attrs["state_sha256"]


def serial_digest(shot: Path, out: Path, overrides: list[str]) -> str:
    args = ["-q", "simulate", str(shot), "--out", str(out), "--threads", "1"]
    for o in overrides:
        args += ["--set", o]
    r = invoke(*args)
    assert r.exit_code == 0, r.output
    return final_digest(out)


@pytest.fixture(scope="module")
def wedge_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wedge")
    shot = write_shot(tmp)
    r = invoke("wedge", str(shot), *VARY, "--out", str(tmp / "w"), "--workers", "2")
    assert r.exit_code == 0, r.output
    return shot, tmp / "w", r.output


def test_a_2x2_wedge_on_two_workers_equals_serial_runs(wedge_run):
    shot, out, output = wedge_run
    doc = json.loads((out / "wedge.json").read_text())
    variants = doc["variants"]
    assert [v["overrides"] for v in variants] == [
        ["bubbles.cohesion=0.5", "bubbles.viscosity=200"], ["bubbles.cohesion=0.5", "bubbles.viscosity=400"],
        ["bubbles.cohesion=1.5", "bubbles.viscosity=200"], ["bubbles.cohesion=1.5", "bubbles.viscosity=400"]]
    assert "dashboard:" in output
    digests = []
    for v in variants:
        d = out / v["dir"]
        assert v["name"] == d.name and d.name.startswith("tiny_w00")
        assert v["state"] == "done" and v["frame"] == 4 and v["wall_s"] > 0
        run_json = json.loads((d / "run.json").read_text())
        assert set(v["overrides"]) <= set(run_json["overrides"])
        # final figures are the last stats record's
        last = json.loads((d / "stats.jsonl").read_text().splitlines()[-1])
        assert v["final"]["particles"] == last["particles"] and v["final"]["bubbles"] == last["bubbles"]
        assert v["final"]["burst_particles_total"] == last["burst_particles_total"]
        digest = final_digest(d)
        assert digest == serial_digest(shot, out.parent / f"serial_{d.name}", v["overrides"]), v["name"]
        digests.append(digest)
    assert len(set(digests)) == 4  # the settings do change the simulation


def test_rerunning_the_wedge_skips_finished_variants(wedge_run):
    shot, out, _ = wedge_run
    before = {p: p.stat().st_mtime_ns for p in out.rglob("checkpoints/*.h5")}
    r = invoke("wedge", str(shot), *VARY, "--out", str(out), "--workers", "2")
    assert r.exit_code == 0, r.output
    assert r.output.count("skipped: already finished") == 4
    assert {p: p.stat().st_mtime_ns for p in out.rglob("checkpoints/*.h5")} == before


def test_a_wedge_folder_previews_one_row_per_variant(wedge_run):
    from matplotlib.image import imread

    _, out, _ = wedge_run
    r = invoke("preview", str(out), "--frames", "2:4", "--out", str(out / "sheet.png"))
    assert r.exit_code == 0, r.output
    assert "4 row(s) x 3 frame(s)" in r.output
    img = imread(out / "sheet.png")
    assert img.shape[0] > img.shape[1]  # four rows of three portrait panels


def test_a_bad_vary_value_stops_the_wedge_before_any_task(tiny_shot, tmp_path, monkeypatch):
    from bubblebatch import fanout

    def no_cluster(*a, **k):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(fanout, "cluster_client", no_cluster)
    monkeypatch.setattr("bubblebatch.wedge.driver.cluster_client", no_cluster)
    out = tmp_path / "w"
    r = invoke("wedge", str(tiny_shot), "--vary", "bubbles.cohesion=0.5,-1", "--vary", "solver.cfl=0.5,abc",
               "--out", str(out))
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert any("tiny.toml: bubbles.cohesion: must be ≥ 0 (got -1)" in ln for ln in errors), r.output
    assert any("tiny.toml: solver.cfl: must be a number" in ln for ln in errors), r.output
    assert not out.exists()
    for args, needle in ((["--vary", "bubbles.cohesion"], "expected SECTION.KEY=V1,V2"),
                         (["--vary", "bubbles.cohesion=1,2", "--vary", "bubbles.viscosity=1", "--zip"],
                          "same number of values"),
                         (["--vary", "bubbles.cohesion=1", "--vary", "bubbles.cohesion=2"], "more than once")):
        r = invoke("wedge", str(tiny_shot), *args, "--out", str(out))
        assert r.exit_code == 2 and needle in r.output and "Traceback" not in r.output, r.output
        assert not out.exists()


def test_vary_values_split_outside_brackets_and_zip_pairs_them(tiny_shot, tmp_path):
    from bubblebatch.wedge.plan import plan_wedge, split_values

    assert split_values('[0.0, 0.05, 0.0],[0.0,0.1,0.0]') == ["[0.0, 0.05, 0.0]", "[0.0,0.1,0.0]"]
    assert split_values('"a,b",c') == ['"a,b"', "c"]
    plan = plan_wedge(tiny_shot, ["bubbles.cohesion=0.5,1.5", "emitters[0].rate=30,90"], zipped=True,
                      out_dir=tmp_path / "w")
    assert [v.overrides for v in plan.variants] == [("bubbles.cohesion=0.5", "emitters[0].rate=30"),
                                                     ("bubbles.cohesion=1.5", "emitters[0].rate=90")]
    assert plan.variants[1].shot.cfg["emitters"][0]["rate"] == 90
    assert Path(plan.variants[1].shot.cfg["output"]["dir"]) == (tmp_path / "w" / "tiny_w002").resolve()


def test_a_variant_folder_of_other_settings_is_kept_without_overwrite(tiny_shot, tmp_path):
    out = tmp_path / "w"
    assert invoke("-q", "simulate", str(tiny_shot), "--out", str(out / "tiny_w001"), "--frames", "1:2").exit_code == 0
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    r = invoke("wedge", str(tiny_shot), "--vary", "bubbles.cohesion=0.5", "--out", str(out))
    assert r.exit_code == 2 and "holds a run of other settings" in r.output and "--overwrite" in r.output, r.output
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before


def test_final_figures_copy_control_metrics_through(tmp_path):
    from bubblebatch.wedge.manifest import final_figures

    recs = [{"frame": 2, "particles": 10, "bubbles": 1, "burst_bubbles": 1, "wall_frame": 0.5},
            {"frame": 3, "particles": 12, "bubbles": 2, "burst_bubbles": 2, "wall_frame": 0.25,
             "targets": [{"name": "logo", "inside_fraction": 0.8}], "curves": [{"name": "c", "mean_distance": 0.01}]}]
    (tmp_path / "stats.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    fig = final_figures(tmp_path)
    assert fig["particles"] == 12 and fig["bubbles"] == 2 and fig["burst_bubbles_total"] == 3
    assert fig["frames_wall_s"] == 0.75
    assert fig["targets"] == recs[1]["targets"] and fig["curves"] == recs[1]["curves"]


def test_a_killed_worker_resumes_its_variant_from_the_checkpoint(tmp_path):
    """SIGKILL the worker running a variant after its first checkpoint and before its end: Dask retries
    the task, which resumes the folder, and the end state equals an uninterrupted serial run's."""
    from distributed import Client, LocalCluster

    from bubblebatch.wedge.driver import run_wedge
    from bubblebatch.wedge.plan import plan_wedge

    shot = write_shot(tmp_path, TINY_SHOT.replace("frame_end = 4", "frame_end = 16"))
    plan = plan_wedge(shot, ["bubbles.cohesion=1.5,0.5"], zipped=True, out_dir=tmp_path / "w")
    target = plan.variants[0]
    done: dict = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=50) as cluster, Client(cluster) as client:
        th = threading.Thread(target=lambda: done.update(entries=run_wedge(plan, client=client, poll_s=0.1)))
        th.start()
        worker = None
        deadline = time.time() + 240
        while time.time() < deadline and not checkpoint.list_checkpoints(target.dir / "checkpoints"):
            if worker is None:
                worker = next((w for w, keys in client.processing().items()
                               if any(str(k).startswith(f"wedge-{target.name}-") for k in keys)), None)
            time.sleep(0.02)
        assert worker is not None, "the variant's task was never seen on a worker"
        pid = client.run(os.getpid, workers=[worker])[worker]
        status = json.loads((target.dir / "status.json").read_text())
        ckpts = checkpoint.list_checkpoints(target.dir / "checkpoints")
        assert ckpts, "no checkpoint before the kill"
        assert status["state"] == "running" and status["frame"] < 16, status
        os.kill(pid, signal.SIGKILL)
        th.join(timeout=300)
        assert not th.is_alive()
    entry = done["entries"][0]
    assert entry["state"] == "done" and entry["frame"] == 16, entry
    # the retry resumed from a checkpoint at or after the one seen before the kill, before the end
    first_frame = int(ckpts[0].name.split(".")[1])
    assert entry["resumed_from"] is not None and first_frame <= entry["resumed_from"] < 16, entry
    assert final_digest(target.dir) == serial_digest(shot, tmp_path / "serial", list(target.overrides))
    assert done["entries"][1]["state"] == "done"


def test_local_workers_run_without_the_profiler_and_malloc_trimming(monkeypatch):
    """The local cluster's workers keep freed buffers (no MALLOC_TRIM_THRESHOLD_) and sample no stacks."""
    from bubblebatch.fanout import cluster_client

    # a Nanny writes its spawn variables into this process's environment: another test's cluster may have
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)

    def settings():
        import dask

        return os.environ.get("MALLOC_TRIM_THRESHOLD_"), dask.config.get("distributed.worker.profile.enabled")

    with cluster_client(workers=1) as client:
        (found,) = client.run(settings).values()
    assert found == (None, False)


def test_local_workers_are_forked_only_while_no_numba_thread_pool_runs_here():
    """A fresh driver forks its workers (no re-import of Dask and the package); once a parallel kernel has
    started Numba's thread pool, whose GNU OpenMP form does not survive a fork, they are spawned."""
    code = (
        "import numba, numpy as np\n"
        "from bubblebatch.fanout import worker_start_method\n"
        "before = worker_start_method()\n"
        "@numba.njit(parallel=True)\n"
        "def total(a):\n"
        "    s = 0.0\n"
        "    for i in numba.prange(a.size):\n"
        "        s += a[i]\n"
        "    return s\n"
        "total(np.ones(8))\n"
        "print(before, worker_start_method())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == (["fork", "spawn"] if sys.platform == "linux" else ["spawn", "spawn"])
