"""`bubblebatch preview`: a PNG of the requested size, with particles drawn where the frame cache says
they are, water and empty air elsewhere, and mesh targets and curves where the shot puts them."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli
from bubblebatch.io.cache import read_frame

from .conftest import write_shot

WATER_RGB = (215, 232, 245)   # sheet.WATER
WHITE = (255, 255, 255)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("preview")
    shot = write_shot(tmp)
    out = tmp / "run"
    r = CliRunner().invoke(cli, ["-q", "simulate", str(shot), "--out", str(out), "--frames", "1:3"])
    assert r.exit_code == 0, r.output
    return out


def _rgb(img, col, row):
    return tuple(int(c) for c in img[int(round(row)), int(round(col)), :3])


def test_the_png_has_the_requested_size(run, tmp_path):
    from matplotlib.image import imread

    png = tmp_path / "p.png"
    r = CliRunner().invoke(cli, ["preview", str(run), "--frames", "1:3:2", "--view", "front,top",
                                 "--size", "640x360", "--out", str(png)])
    assert r.exit_code == 0, r.output
    assert imread(png).shape[:2] == (360, 640)
    assert "1 row(s) x 2 frame(s)" in r.output
    # an existing picture is kept without --overwrite
    before = png.read_bytes()
    r = CliRunner().invoke(cli, ["preview", str(run), "--out", str(png)])
    assert r.exit_code == 2 and "--overwrite" in r.output and png.read_bytes() == before


def test_particles_are_drawn_where_the_cache_has_them(run):
    from bubblebatch.preview.sheet import render_sheet
    from bubblebatch.preview.source import rows_of

    sheet = render_sheet(rows_of(run), [3], ["front", "side"], size=(600, 420))
    img = np.asarray(sheet.fig.canvas.buffer_rgba())
    assert img.shape[:2] == (420, 600)
    x = read_frame(run / "cache" / "tiny.0003.h5").particles.x
    assert len(x) > 0
    fill = 0.05  # the tiny shot's water.fill_level (m), y up
    for panel in sheet.panels:
        px = sheet.pixels(panel, x)
        for c, r in px:  # every particle's centre is painted, neither water nor empty air
            assert _rgb(img, c, r) not in (WATER_RGB, WHITE), (panel.view.name, c, r)
        # points of the domain far (> 8 px) from every particle show the water below the fill level and
        # white air above it
        g = np.linspace(0.002, 0.038, 12)
        hs, vs = np.meshgrid(g, np.linspace(0.002, 0.058, 15))
        probe = np.zeros((hs.size, 3))
        probe[:, panel.view.h], probe[:, panel.view.v] = hs.ravel(), vs.ravel()
        pp = sheet.pixels(panel, probe)
        far = np.min(np.linalg.norm(pp[:, None, :] - px[None, :, :], axis=2), axis=1) > 8
        assert far.sum() > 50
        for (c, r), y in zip(pp[far], probe[far, 1]):
            if abs(y - fill) > 0.002:
                assert _rgb(img, c, r) == (WATER_RGB if y < fill else WHITE), (panel.view.name, y)


def test_mesh_targets_and_curves_are_drawn_where_the_shot_puts_them(run, tmp_path):
    import trimesh

    from bubblebatch.preview.scene import placed, scene_of
    from bubblebatch.preview.sheet import CURVE, TARGET, render_sheet
    from bubblebatch.preview.source import rows_of
    from bubblebatch.sim.session import load_run_shot
    from matplotlib.colors import to_rgb

    mesh = tmp_path / "cube.obj"
    trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(mesh)  # unit cube about the origin
    cfg = load_run_shot(run).cfg
    cfg["targets"] = [{"mesh": str(mesh), "position": [0.03, 0.04, 0.02], "rotation": [0.0, 0.0, 0.0],
                       "scale": 0.008, "frame_start": None, "frame_end": None}]
    cfg["curves"] = [{"points": [[0.004, 0.004, 0.02], [0.004, 0.056, 0.02]], "frame_start": None,
                      "frame_end": None}]
    scene = scene_of(cfg)
    (local, spec, _, _), = scene.targets
    tris = placed(local, spec, 1)
    assert np.allclose(tris.reshape(-1, 3).min(0), [0.026, 0.036, 0.016])
    assert np.allclose(tris.reshape(-1, 3).max(0), [0.034, 0.044, 0.024])
    rows = rows_of(run)
    rows[0].scene = scene
    sheet = render_sheet(rows, [1], ["front"], size=(300, 420))  # frame 1: no particles yet
    img = np.asarray(sheet.fig.canvas.buffer_rgba())[:, :, :3].astype(float)
    (panel,) = sheet.panels
    c, r = sheet.pixels(panel, [[0.03, 0.04, 0.02]])[0]
    assert np.abs(img[int(r), int(c)] - np.array(to_rgb(TARGET)) * 255).max() < 1
    c, r = sheet.pixels(panel, [[0.004, 0.03, 0.02]])[0]
    assert np.abs(img[int(round(r)), int(round(c))] - np.array(to_rgb(CURVE)) * 255).max() < 3
    # the cube's outside, a few pixels off its edge, is plain water
    c, r = sheet.pixels(panel, [[0.03 + 0.004, 0.02, 0.02]])[0]
    assert tuple(img[int(r), int(c) + 6].astype(int)) == WATER_RGB


def test_bad_preview_arguments_exit_2(run, tmp_path):
    for args, needle in ((["--frames", "1:9"], "not cached"), (["--view", "back"], "unknown view"),
                         (["--frames", "x"], "--frames"), (["--out", str(tmp_path / "a.jpg")], ".png")):
        r = CliRunner().invoke(cli, ["preview", str(run), *args])
        assert r.exit_code == 2 and needle in r.output and "Traceback" not in r.output, (args, r.output)
    r = CliRunner().invoke(cli, ["preview", str(tmp_path)])
    assert r.exit_code == 2 and "neither a run folder" in r.output
