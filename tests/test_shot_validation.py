"""Shot files: every key declared once; all problems reported at once, each on one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from bubblebatch.shot import ShotError, load_shot
from bubblebatch.shot.load import parse_shot_text
from bubblebatch.shot.schema import SECTIONS

from .conftest import TINY_SHOT


def problems(text: str, overrides=None) -> list[str]:
    with pytest.raises(ShotError) as e:
        parse_shot_text(text, Path("/tmp/s/shot.toml"), overrides)
    return e.value.problems


def test_an_empty_shot_is_valid_and_takes_every_default():
    shot = parse_shot_text("", Path("/tmp/s/shot.toml"))
    for sec in SECTIONS:
        if not sec.array:
            assert set(shot.cfg[sec.name]) == set(sec.by_name)
    assert shot.cfg["bubbles"]["drag"] == "calibrated"
    assert shot.cfg["output"]["dir"] == "/tmp/s/runs/shot"


def test_unknown_key_gets_a_did_you_mean_hint():
    (p,) = problems("[bubbles]\npresure_k = 3\n")
    assert p == "/tmp/s/shot.toml: bubbles.presure_k: unknown key; did you mean 'pressure_k'? (got 3)"


def test_every_problem_is_reported_at_once_with_what_was_got():
    ps = problems('[shot]\nfps = "fast"\nseed = -1\n[solver]\ncfl = 0\n[bubbles]\ndrag = "stokes"\n')
    assert len(ps) == 4
    assert any("shot.fps: must be a number (got 'fast')" in p for p in ps)
    assert any("shot.seed: must be ≥ 0 (got -1)" in p for p in ps)
    assert any("solver.cfl: must be > 0 (got 0)" in p for p in ps)
    assert any("bubbles.drag: must be one of 'paper', 'calibrated' (got 'stokes')" in p for p in ps)


def test_toml_syntax_errors_name_the_line():
    (p,) = problems("[shot]\nfps = 24\nname = \n")
    assert p.startswith("/tmp/s/shot.toml: line 3")


def test_emitter_outside_the_domain_is_refused():
    ps = problems('[[emitters]]\nposition = [5.0, 0.1, 0.1]\n')
    assert ps == ["/tmp/s/shot.toml: emitters[0].position: emitter lies outside the domain [0.0, 0.0, 0.0].."
                  "[0.2, 0.3, 0.2] (got [5.0, 0.1, 0.1])"]


def test_a_domain_too_large_for_memory_is_refused_with_an_estimate():
    (p,) = problems("[domain]\nmax = [10.0, 10.0, 10.0]\nvoxel_size = 0.001\n")
    assert "domain.voxel_size: the grid would need about" in p and "domain.memory_limit_gb = 16" in p


def test_missing_mesh_file_is_named(tmp_path):
    ps = problems('[[targets]]\nmesh = "nowhere/dragon.obj"\n')
    assert ps == ["/tmp/s/shot.toml: targets[0].mesh: file not found (got /tmp/s/nowhere/dragon.obj)"]


def test_overrides_are_validated_like_the_file():
    shot = parse_shot_text(TINY_SHOT, Path("/tmp/s/shot.toml"), ["bubbles.pressure_k=40", "emitters[0].rate=2"])
    assert shot.cfg["bubbles"]["pressure_k"] == 40.0 and shot.cfg["emitters"][0]["rate"] == 2.0
    ps = problems(TINY_SHOT, ["bubbles.pressure_k=-1", "emitters[3].rate=1", "nosuch.key=1"])
    assert len(ps) == 3 and any("bubbles.pressure_k: must be ≥ 0 (got -1)" in p for p in ps)


def test_the_hash_ignores_formatting_but_not_physics():
    a = parse_shot_text(TINY_SHOT, Path("/tmp/s/a.toml"))
    b = parse_shot_text("# a comment\n" + TINY_SHOT, Path("/tmp/s/b.toml"))
    c = parse_shot_text(TINY_SHOT, Path("/tmp/s/a.toml"), ["bubbles.pressure_k=41"])
    assert a.hash == b.hash != c.hash


def test_missing_shot_file_is_one_line(tmp_path):
    with pytest.raises(ShotError) as e:
        load_shot(tmp_path / "nope.toml")
    assert str(e.value) == f"{tmp_path / 'nope.toml'}: shot file not found"


def test_readme_shot_reference_is_generated_from_the_schema():
    from bubblebatch.shot.reference import markdown

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert markdown() in readme, "README's shot reference is stale: run `make reference`"


def test_relations_are_checked_even_when_keys_are_wrong():
    """Both kinds of mistakes come back in one round: a bad value and a broken relation between keys."""
    ps = problems('[shot]\nframe_start = 10\nframe_end = 5\n[bubbles]\npressure_k = -1\n'
                  '[[emitters]]\nposition = [5.0, 0.1, 0.1]\nrate = "many"\n')
    assert len(ps) == 4, ps
    assert any("bubbles.pressure_k: must be ≥ 0 (got -1)" in p for p in ps)
    assert any("emitters[0].rate: must be a number (got 'many')" in p for p in ps)
    assert any("shot.frame_end: must be ≥ shot.frame_start = 10 (got 5)" in p for p in ps)
    assert any("emitters[0].position: emitter lies outside the domain" in p for p in ps)


def _every_section_doc() -> dict:
    """A document with every section and one table of each array, which breaks one relation
    (shot.frame_end < shot.frame_start) and nothing else."""
    return {"shot": {"frame_start": 10, "frame_end": 5},
            "domain": {"min": [0.0, 0.0, 0.0], "max": [0.2, 0.3, 0.2]},
            "water": {"fill_level": 0.2},
            "emitters": [{"type": "sphere", "position": [0.1, 0.1, 0.1], "radius": 0.01, "size": "uniform",
                          "frame_start": 10, "frame_end": 12}],
            "targets": [{"text": "hi", "frame_start": 11, "frame_end": 12}],
            "curves": [{"points": [[0.1, 0.0, 0.1], [0.1, 0.2, 0.1]], "frame_start": 10}],
            "output": {}, "solver": {}, "bubbles": {}}


@pytest.mark.parametrize("section, key", [(s.name, k.name) for s in SECTIONS for k in s.keys])
def test_a_wrong_value_in_any_key_is_reported_beside_the_relation_problems(section, key, tmp_path):
    """No value, however wrong, stops the relation checks or crashes them: every key in turn holds a
    table where a value belongs, and the broken relation elsewhere is still reported."""
    from bubblebatch.shot.validate import validate_document

    doc = _every_section_doc()
    table = doc[section][0] if isinstance(doc[section], list) else doc[section]
    table[key] = {"not": "a value"}
    _, ps = validate_document(doc, tmp_path)
    where = f"{section}[0].{key}" if isinstance(doc[section], list) else f"{section}.{key}"
    assert any(p.startswith(f"{where}: ") for p in ps), ps
    if (section, key) not in (("shot", "frame_start"), ("shot", "frame_end")):
        assert "shot.frame_end: must be ≥ shot.frame_start = 10 (got 5)" in ps, ps
    assert len(ps) == len(set(ps))


def test_an_array_entry_that_is_not_a_table_is_named(tmp_path):
    from bubblebatch.shot.validate import validate_document

    doc = _every_section_doc()
    doc["emitters"].append(3)
    _, ps = validate_document(doc, tmp_path)
    assert "emitters[1]: must be a table, written [[emitters]] (got 3)" in ps
    assert "shot.frame_end: must be ≥ shot.frame_start = 10 (got 5)" in ps


# -- shots too large to run ----------------------------------------------------------------------------------
BIG_TANK = "[domain]\nmin = [0.0, 0.0, 0.0]\nmax = [0.6, 0.6, 0.6]\nvoxel_size = 0.01\n" \
           "[bubbles]\nparticle_radius = 0.0007\n"


def test_an_emitter_of_huge_bubbles_is_refused_with_its_particle_count():
    """150 mm bubbles of 0.7 mm particles: the figure in the message is what packing one would make."""
    import re

    from bubblebatch.bubbles.emit import pack_bubble

    (p,) = problems(BIG_TANK + '[[emitters]]\nposition = [0.3, 0.3, 0.3]\nsize = "fixed"\ndiameter_mm = 150\n')
    assert "emitters[0].diameter_mm: a 150 mm bubble packs about" in p, p
    assert "above bubbles.max_particles_per_bubble = 20,000 (got 150)" in p, p
    figure = int(re.search(r"packs about ([\d,]+) particles", p).group(1).replace(",", ""))
    packed = len(pack_bubble([0, 0, 0], 0.150, [0, 0, 0], 0.0007, 27)[0])
    assert figure == packed


@pytest.mark.parametrize("diameter_mm, r_max", [(0.3, 0.0005), (4.0, 0.0005), (6.0, 0.0007), (20.0, 0.0005),
                                                (3.3, 0.0006), (150.0, 0.0007)])
def test_the_particles_per_bubble_estimate_follows_the_packing(diameter_mm, r_max):
    from bubblebatch.bubbles.emit import pack_bubble
    from bubblebatch.shot.estimate import particles_per_bubble

    packed = len(pack_bubble([0, 0, 0], diameter_mm * 1e-3, [0, 0, 0], r_max, 27)[0])
    assert particles_per_bubble(diameter_mm * 1e-3, r_max, 27) == packed


def test_an_emitter_making_more_particles_than_memory_allows_is_refused_with_the_figure():
    (p,) = problems(BIG_TANK + '[[emitters]]\nposition = [0.3, 0.3, 0.3]\nrate = 1e6\n')
    assert "emitters[0].rate: the emitters would make about" in p and "particles over frames 2-48" in p, p
    assert "above domain.memory_limit_gb = 16 (got 1e+06)" in p, p
    # the same emitter for one frame fits
    parse_shot_text(BIG_TANK + '[[emitters]]\nposition = [0.3, 0.3, 0.3]\nrate = 1e3\n', Path("/tmp/s/shot.toml"))


def test_a_bubble_larger_than_the_domain_and_a_mesh_emitter_outside_it_are_refused(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(0.02, 0.02, 0.02)).apply_translation([1.0, 0.1, 0.1]).export(tmp_path / "far.stl")
    shot = tmp_path / "shot.toml"
    shot.write_text('[domain]\nmax = [0.1, 0.3, 0.1]\n'
                    '[[emitters]]\nposition = [0.05, 0.1, 0.05]\nsize = "uniform"\ndiameter_max_mm = 150\n'
                    '[[emitters]]\ntype = "mesh"\nmesh = "far.stl"\n')
    with pytest.raises(ShotError) as e:
        load_shot(shot)
    ps = e.value.problems
    assert len(ps) == 2, ps
    assert any("emitters[0].diameter_max_mm: a 150 mm bubble is larger than the domain, whose smallest side is "
               "100 mm (got 150)" in p for p in ps), ps
    assert any("emitters[1].mesh: the mesh spans" in p and "outside the domain" in p for p in ps), ps


def test_an_emitter_window_on_the_initial_frame_only_is_a_warning(tmp_path):
    from click.testing import CliRunner

    from bubblebatch.cli.main import cli
    from bubblebatch.shot.estimate import shot_warnings

    text = TINY_SHOT.replace('rate = 60.0', 'rate = 60.0\nframe_start = 1\nframe_end = 1')
    (w,) = shot_warnings(parse_shot_text(text, Path("/tmp/s/shot.toml")).cfg)
    assert w.startswith("emitters[0].frame_end: the emitter's frames 1-1 cover no simulated time"), w
    assert "frame 1 is the initial state; frames 2-4 are simulated" in w
    shot = tmp_path / "shot.toml"
    shot.write_text(text)
    r = CliRunner().invoke(cli, ["validate", str(shot)])
    assert r.exit_code == 0 and f"warning: {shot}: emitters[0].frame_end" in r.output, r.output
    assert not shot_warnings(parse_shot_text(TINY_SHOT, Path("/tmp/s/shot.toml")).cfg)


def test_a_grid_solve_without_water_is_refused():
    """dynamics = "on", or two-way coupling, runs the grid water: it needs water to start from."""
    (p,) = problems('[water]\ndynamics = "on"\n')
    assert p.endswith("water.dynamics: the grid solve needs water: give water.fill_level, boxes, spheres or "
                      "meshes (got 'on')"), p
    (p,) = problems('[bubbles]\ntwo_way = true\n[[emitters]]\nposition = [0.1, 0.1, 0.1]\n')
    assert "bubbles.two_way: the grid water it couples the bubbles to needs water" in p, p
    parse_shot_text('[water]\ndynamics = "off"\n[bubbles]\ntwo_way = true\n', Path("/tmp/s/shot.toml"))
