"""shots/cgi2012.toml, coarse: every glyph of "CGI 2012" receives air (slow: a whole gathering)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from bubblebatch.cli.main import cli

SHOT = Path(__file__).parents[2] / "shots" / "cgi2012.toml"


@pytest.mark.slow
def test_every_glyph_of_cgi_2012_receives_air(tmp_path):
    import shapely
    from scipy.spatial import cKDTree

    from bubblebatch.control.targets import Target
    from bubblebatch.geometry.text import glyph_polygons
    from bubblebatch.io.cache import read_frame
    from bubblebatch.shot.load import load_shot

    frames = "1:40"  # gathered, before the release at frame 50
    sets = ["bubbles.particle_radius=0.0008", "emitters[0].diameter_mm=6.0"]
    args = ["-q", "simulate", str(SHOT), "--out", str(tmp_path / "run"), "--frames", frames]
    for s in sets:
        args += ["--set", s]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    shot = load_shot(SHOT, sets)
    spec = shot.cfg["targets"][0]
    tg = Target(spec, shot.cfg["shot"], 0, shot.cfg["shot"]["seed"])
    data = read_frame(tmp_path / "run" / "cache" / "cgi2012.0040.h5")
    place = tg.animation.at(40)
    ctrl = place.to_world(tg.ctrl_local)
    near, _ = cKDTree(data.particles.x).query(ctrl, distance_upper_bound=spec["control_spacing"])
    covered = np.isfinite(near)
    glyphs = list(glyph_polygons(spec["text"], spec["font"], spec["text_height"]).geoms)
    assert len(glyphs) == 7
    per_glyph = []
    for g in sorted(glyphs, key=lambda g: g.bounds[0]):
        mine = shapely.contains_xy(g, tg.ctrl_local[:, 0], tg.ctrl_local[:, 1])
        per_glyph.append(float(covered[mine].mean()))
    assert min(per_glyph) >= 0.7, per_glyph
