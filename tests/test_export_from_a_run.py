"""Exports of a real run: VDB read back with pyopenvdb and vdb_print, USD with pxr, and `export`
rebuilding them from the frame caches."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pyopenvdb as vdb
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.io.cache import read_frame

from .conftest import TINY_SHOT, write_shot


@pytest.fixture(scope="module")
def exported_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp")
    shot = write_shot(tmp, TINY_SHOT.replace('particles = []\ngrids = []', 'particles = ["usd", "ply"]\ngrids = ["bubbles"]'))
    out = tmp / "out"
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot), "--out", str(out), "--frames", "1:3"])
    assert r.exit_code == 0, r.output
    return out


def test_vdb_has_a_bubbles_level_set_where_the_particles_are(exported_run):
    path = exported_run / "vdb" / "tiny.0003.vdb"
    grids, meta = vdb.readAll(str(path))
    (g,) = grids
    assert g.name == "bubbles" and g.gridClass == vdb.GridClass.LEVEL_SET
    assert meta["units"] == "m" and meta["frame"] == 3 and meta["shot"] == "tiny"
    data = read_frame(exported_run / "cache" / "tiny.0003.h5")
    assert len(data.particles) > 0
    # inside the air at a bubble's centre: negative
    centre = data.particles.x[data.particles.bubble == data.particles.bubble[0]].mean(0)
    ijk = g.transform.worldToIndexCellCentered(tuple(centre))
    assert g.getConstAccessor().getValue(ijk) < 0
    assert subprocess.run([shutil.which("vdb_print") or "vdb_print", "-l", str(path)],
                          capture_output=True).returncode == 0


def test_usd_points_carry_the_particles(exported_run):
    from pxr import Usd, UsdGeom

    data = read_frame(exported_run / "cache" / "tiny.0003.h5")
    stage = Usd.Stage.Open(str(exported_run / "particles" / "tiny.0003.usdc"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Y"
    pts = [p for p in stage.Traverse() if p.IsA(UsdGeom.Points)]
    assert len(pts) == 1
    points = UsdGeom.Points(pts[0])
    assert np.allclose(np.array(points.GetPointsAttr().Get()), data.particles.x, atol=1e-6)
    assert np.array_equal(np.array(points.GetIdsAttr().Get()), data.particles.pid)


def test_export_rebuilds_outputs_from_the_caches(exported_run):
    target = exported_run / "vdb" / "tiny.0002.vdb"
    target.unlink()
    r = CliRunner().invoke(cli, ["export", str(exported_run), "--frames", "2:3", "--format", "vdb,usd",
                                 "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert target.exists() and "exported 2 frame(s)" in r.output
    r = CliRunner().invoke(cli, ["export", str(exported_run), "--format", "obj"])
    assert r.exit_code == 2 and "unknown format" in r.output
