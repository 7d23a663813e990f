"""`export --workers N`: frames fanned out over a Dask LocalCluster give, byte for byte, the files a
serial export writes (OpenVDB's random header UUID is replaced by one derived from the content)."""

from __future__ import annotations

import shutil

from click.testing import CliRunner

from bubblebatch.cli.main import cli

from .conftest import TINY_SHOT, write_shot


def test_a_parallel_export_equals_a_serial_one(tmp_path):
    shot = write_shot(tmp_path, TINY_SHOT.replace('particles = []\ngrids = []',
                                                  'particles = ["usd", "ply"]\ngrids = ["bubbles"]'))
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot), "--out", str(serial), "--frames", "1:3"])
    assert r.exit_code == 0, r.output
    shutil.copytree(serial, parallel)
    for run in (serial, parallel):
        shutil.rmtree(run / "vdb")
        shutil.rmtree(run / "particles")
    r = CliRunner().invoke(cli, ["export", str(serial), "--workers", "1"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["export", str(parallel), "--workers", "2"])
    assert r.exit_code == 0 and "exported 3 frame(s) (9 files" in r.output, r.output
    files = sorted(p.relative_to(serial) for p in serial.rglob("*") if p.parent.name in ("vdb", "particles"))
    assert len(files) == 9
    for rel in files:
        assert (serial / rel).read_bytes() == (parallel / rel).read_bytes(), rel


def test_export_on_an_existing_cluster_through_its_scheduler_address(tmp_path):
    from distributed import LocalCluster

    shot = write_shot(tmp_path, TINY_SHOT.replace('particles = []\ngrids = []', 'particles = ["ply"]\ngrids = []'))
    run = tmp_path / "run"
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot), "--out", str(run), "--frames", "1:2"])
    assert r.exit_code == 0, r.output
    before = {p.name: p.read_bytes() for p in (run / "particles").iterdir()}
    shutil.rmtree(run / "particles")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=50) as cluster:
        r = CliRunner().invoke(cli, ["export", str(run), "--scheduler", cluster.scheduler_address])
    assert r.exit_code == 0 and "exported 2 frame(s)" in r.output, r.output
    assert {p.name: p.read_bytes() for p in (run / "particles").iterdir()} == before


def test_workers_and_scheduler_exclude_each_other(tmp_path):
    r = CliRunner().invoke(cli, ["export", str(tmp_path), "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"])
    assert r.exit_code == 2 and "not both" in r.output
