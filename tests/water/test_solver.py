"""The water substep as a whole: a tank at rest stays at rest, sloshing stays bounded, the CFL limit,
the bit-identical resume and the accessors the bubble and export code use."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from bubblebatch.water import sampling
from bubblebatch.water.grid import divergence
from bubblebatch.water.solver import WaterSettings, WaterSolver


def tank_settings(n, **kw):
    """A 0.2 m cube of n³ cells, y up."""
    base = dict(domain_min=(0.0, 0.0, 0.0), domain_max=(0.2, 0.2, 0.2), dx=0.2 / n)
    base.update(kw)
    return WaterSettings(**base)


def sloshing_phi(s, level=0.1, tilt=0.25):
    """A tilted surface at rest: y = level + tilt (x - 0.1)."""
    c = [s.origin[a] + (np.arange(m) + 0.5) * s.dx for a, m in enumerate(s.shape)]
    x, y, _ = np.meshgrid(*c, indexing="ij")
    return (y - level - tilt * (x - 0.1)) / math.sqrt(1 + tilt**2)


def energies(ws):
    """Kinetic and potential energy (J) of the water; potential relative to y = 0."""
    s = ws.settings
    frac = np.clip(0.5 - ws.phi / s.dx, 0.0, 1.0)  # water fraction of each cell
    y = s.origin[1] + (np.arange(s.shape[1]) + 0.5) * s.dx
    vol = s.dx**3
    cu = ws.cell_velocity()
    ke = 0.5 * s.density * vol * np.sum(frac * np.sum(cu**2, axis=-1))
    pe = s.density * s.gravity * vol * np.sum(frac * y[None, :, None])
    return ke, pe, frac.sum() * vol


def run_for(ws, seconds):
    t = 0.0
    while t < seconds - 1e-12:
        dt = min(ws.max_dt(), seconds - t)
        ws.step(dt)
        t += dt
    return t


@pytest.mark.parametrize("surface,scheme", [("levelset", "sl")])
def test_a_tank_at_rest_stays_at_rest_for_two_seconds(surface, scheme):
    s = tank_settings(32, surface=surface, advection=scheme, cfl=2.0)
    ws = WaterSolver.from_shapes(s, fill_level=0.1)
    v0 = ws.water_volume()
    run_for(ws, 2.0)
    assert max(np.abs(q).max() for q in (ws.u, ws.v, ws.w)) <= 1e-4
    assert ws.last_stats()["max_speed"] <= 1e-4
    assert abs(ws.water_volume() - v0) <= 1e-3 * v0


@pytest.mark.slow
def test_a_tank_at_rest_stays_at_rest_with_the_particle_level_set_and_bfecc():
    s = tank_settings(32)
    ws = WaterSolver.from_shapes(s, fill_level=0.1)
    v0 = ws.water_volume()
    run_for(ws, 2.0)
    assert max(np.abs(q).max() for q in (ws.u, ws.v, ws.w)) <= 1e-4
    assert abs(ws.water_volume() - v0) <= 1e-3 * v0


def test_projection_in_the_step_leaves_the_water_divergence_free():
    s = tank_settings(20, surface="levelset", pressure_tolerance=1e-8)
    rng = np.random.default_rng(0)
    n = s.shape[0]
    vel = (rng.standard_normal((n + 1, n, n)) * 0.05, rng.standard_normal((n, n + 1, n)) * 0.05,
           rng.standard_normal((n, n, n + 1)) * 0.05)
    ws = WaterSolver(s, sloshing_phi(s), velocity=vel)
    ws.step(0.5 * ws.max_dt())
    water = ws.phi < 0
    div = divergence(ws.u, ws.v, ws.w, s.dx)[water] - ws.last_stats()["volume_divergence"]  # the volume control's source
    assert np.abs(div).max() <= 1e-8 * 0.05 * 2 * np.sqrt(3) / s.dx * 10
    st = ws.last_stats()
    assert st["pressure_converged"] and st["pressure_residual"] <= 1e-8


def test_max_dt_honours_the_cfl_number_and_stepping_with_it_stays_finite():
    s = tank_settings(16, surface="levelset", cfl=1.0)
    n = 16
    u = np.zeros((n + 1, n, n))
    u[4:12, 2:6, 4:12] = 0.8  # a jet inside the water
    ws = WaterSolver(s, sloshing_phi(s, level=0.12, tilt=0.0), velocity=(u, np.zeros((n, n + 1, n)),
                                                                         np.zeros((n, n, n + 1))))
    want = s.cfl * s.dx / (0.8 + math.sqrt(5 * s.dx * s.gravity))
    assert ws.max_dt() == pytest.approx(want)
    for _ in range(30):
        dt = ws.max_dt()
        speed = ws.last_stats()["max_speed"] if ws.steps else 0.8
        assert dt * speed <= s.cfl * s.dx * (1 + 1e-12)
        ws.step(dt)
        assert all(np.isfinite(q).all() for q in (ws.u, ws.v, ws.w, ws.phi))
    # a dt far above the limit is the caller's to split: the limit stays well below it
    assert ws.max_dt() < 0.1


def slosh(steps, volume_tolerance=0.06, **kw):
    """A tilted surface released at rest: the kinetic energy never exceeds the potential energy the
    tilt holds above the flat rest state (the scheme only dissipates), and nothing goes non-finite."""
    s = tank_settings(16, **kw)
    ws = WaterSolver(s, sloshing_phi(s))
    ke0, pe0, vol0 = energies(ws)
    pe_rest = energies(WaterSolver(s, sloshing_phi(s, level=0.1, tilt=0.0)))[1]
    available = pe0 - pe_rest
    assert ke0 == 0 and available > 0
    kes = []
    for _ in range(steps):
        ws.step(ws.max_dt())
        ke, pe, vol = energies(ws)
        kes.append(ke)
        assert math.isfinite(ke) and all(np.isfinite(q).all() for q in (ws.u, ws.v, ws.w, ws.phi))
        # the claim itself, no gain allowed: measured at most 0.86 available (plain level set and SL, 80
        # and 1000 substeps) and 0.87 (PLS and BFECC, 1000 substeps)
        assert ke <= available
    assert max(kes) > 0.2 * available  # it did slosh
    # at 16³ (a wave of 2.5 cells) over 1000 substeps, measured: +4.3 % with a plain level set and SL,
    # +0.4 % with PLS and BFECC (-6 % and -17 % before the air next to the water was made
    # divergence-free, extrapolate.divergence_free_band)
    assert abs(vol - vol0) <= volume_tolerance * vol0


def test_sloshing_for_80_substeps_stays_bounded():
    slosh(80, surface="levelset", advection="sl")


@pytest.mark.slow
def test_sloshing_for_1000_substeps_stays_finite_and_below_the_initial_potential_energy():
    slosh(1000, surface="levelset", advection="sl")


def test_a_closed_slosh_keeps_its_volume_to_half_a_percent_over_1000_substeps():
    """The default water (PLS, BFECC, the volume control) under a lid."""
    slosh(1000, volume_tolerance=0.005, open_top=False)


def _state_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert np.array_equal(a[k], b[k]), k


def test_to_arrays_and_from_arrays_continue_bit_for_bit():
    s = tank_settings(16, reseed_interval=3, redistance_interval=2, seed=7)
    straight = WaterSolver(s, sloshing_phi(s))
    for _ in range(8):
        straight.step(straight.max_dt())
    first = WaterSolver(s, sloshing_phi(s))
    for _ in range(4):
        first.step(first.max_dt())
    buf = io.BytesIO()
    np.savez(buf, **first.to_arrays())  # through a file, as a checkpoint would
    buf.seek(0)
    with np.load(buf) as z:
        resumed = WaterSolver.from_arrays(s, {k: z[k] for k in z.files})
    del first
    for _ in range(4):
        resumed.step(resumed.max_dt())
    assert resumed.steps == straight.steps == 8
    assert straight.to_arrays()["volume_integral"] != 0.0  # the volume control's state is in it
    _state_equal(straight.to_arrays(), resumed.to_arrays())
    assert resumed.max_dt() == straight.max_dt()


@pytest.mark.parametrize("surface", ["pls", "levelset"])
def test_the_replaced_state_is_written_over_only_when_nobody_holds_it(surface, monkeypatch):
    """The substep writes its new u, v, w and φ into the arrays the substep before replaced
    (scratch.Recycled): the same bits as new arrays, and an array a caller kept (or a view of it)
    never comes back as a new state. (The velocity a caller keeps is still extended into the air in
    place at the start of the next substep, as it always was.)"""
    from bubblebatch.water import scratch

    taken = []
    take = scratch.Recycled.take
    def counted(self, name, shape):
        a = take(self, name, shape)
        taken.append(a is not None)  # not `a`: a reference here would keep it from coming back
        return a

    monkeypatch.setattr(scratch.Recycled, "take", counted)
    s = tank_settings(16, surface=surface, seed=3)
    free, held = WaterSolver(s, sloshing_phi(s)), WaterSolver(s, sloshing_phi(s))
    kept = [held.u, held.v, held.w]  # every state array of `held`, so that none comes back to it
    phis = [(held.phi, held.phi.copy())]  # φ as views
    for step in range(6):
        for ws in (free, held):
            ws.step(ws.max_dt())
        assert not any(a is b for a in (held.u, held.v, held.w) for b in kept)
        kept += [held.u, held.v, held.w]
        phis.append((held.phi, held.phi.copy()))
    _state_equal(free.to_arrays(), held.to_arrays())
    for view, copy in phis:
        np.testing.assert_array_equal(view, copy)
    assert taken.count(True) == 4 * 5  # free: every substep but the first
    assert taken.count(False) == 4 * 6 + 4  # held: never; free: its first substep


def test_from_arrays_rejects_a_state_of_another_grid():
    s = tank_settings(8, surface="levelset")
    d = WaterSolver.from_shapes(s, fill_level=0.1).to_arrays()
    with pytest.raises(ValueError):
        WaterSolver.from_arrays(tank_settings(10, surface="levelset"), d)
    with pytest.raises(ValueError):
        WaterSolver.from_arrays(tank_settings(8), d)  # pls settings, no particles in the state


def test_accessors_sample_the_grid_fields():
    s = tank_settings(12, surface="levelset")
    rng = np.random.default_rng(1)
    n = 12
    vel = tuple(rng.standard_normal(shape) for shape in [(n + 1, n, n), (n, n + 1, n), (n, n, n + 1)])
    ws = WaterSolver(s, sloshing_phi(s), velocity=vel)
    pts = rng.uniform(0.0, 0.2, size=(50, 3))
    np.testing.assert_array_equal(ws.velocity_at(pts), sampling.sample_mac(*vel, s.origin, s.dx, pts))
    np.testing.assert_array_equal(ws.phi_at(pts), sampling.sample_cell(ws.phi, s.origin, s.dx, pts))
    assert ws.velocity_at(pts).shape == (50, 3) and ws.phi_at(pts).shape == (50,)
    assert ws.cell_velocity().shape == (n, n, n, 3)
    with pytest.raises(ValueError):
        ws.phi[0, 0, 0] = 1.0  # read-only view


def test_stats_report_the_pressure_solve_tiles_and_volume():
    s = tank_settings(32, surface="levelset")
    quarter = WaterSolver.from_shapes(s, fill_level=0.05)
    full = WaterSolver.from_shapes(s, fill_level=0.2 - 1e-9)
    for ws in (quarter, full):
        ws.step(ws.max_dt())
    q, f = quarter.last_stats(), full.last_stats()
    for st in (q, f):
        assert st["pressure_converged"] and 0 < st["pressure_iterations"] <= 15
        assert set(st["seconds"]) >= {"extrapolate", "advect", "surface", "project", "total"}
    assert f["active_fraction"] == 1.0
    assert q["active_fraction"] == pytest.approx(0.5)  # tile 0 wet, tile 1 next to it, of 4 along y
    assert q["water_volume"] == pytest.approx(0.2 * 0.2 * 0.05, rel=1e-3)


def test_faces_of_tiles_that_leave_the_active_set_are_cleared():
    s = tank_settings(32, surface="levelset")
    ws = WaterSolver.from_shapes(s, fill_level=0.05)
    ws.step(ws.max_dt())
    ws.grid.u[:, 30, :] = 9.0  # stale air velocity in an inactive tile...
    assert ws.cell_velocity()[:, 30].max() > 0
    ws._active[:, 3, :] = True  # ...that the solver believes was active
    ws.step(ws.max_dt())
    assert not ws.u[:, 24:].any()


def test_settings_are_validated():
    with pytest.raises(ValueError):
        tank_settings(8, advection="maccormack")
    with pytest.raises(ValueError):
        tank_settings(8, surface="vof")
    with pytest.raises(ValueError):
        tank_settings(8, cfl=10.0)
    with pytest.raises(ValueError):
        tank_settings(8, up_axis=3)
    s = tank_settings(8)
    assert WaterSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError):
        WaterSolver(s, np.zeros((4, 4, 4)))


def test_each_pressure_solve_starts_from_the_last_substeps_pressure():
    s = tank_settings(24, surface="levelset", advection="sl")
    warm = WaterSolver(s, sloshing_phi(s))
    cold = WaterSolver(WaterSettings.from_dict({**s.to_dict(), "pressure_warm_start": False}), sloshing_phi(s))
    its_warm, its_cold = [], []
    for _ in range(8):
        dt = cold.max_dt()
        for ws, its in ((warm, its_warm), (cold, its_cold)):
            ws.step(dt)
            assert ws.last_stats()["pressure_converged"]
            its.append(ws.last_stats()["pressure_iterations"])
    assert sum(its_warm[1:]) < sum(its_cold[1:])  # the first solve has no guess: the same
    assert its_warm[0] == its_cold[0]
    # the same flow, to the solver's tolerance
    scale = max(np.abs(cold.v).max(), 1e-12)
    assert np.abs(warm.v - cold.v).max() <= 1e-4 * scale
    assert "pressure" in warm.to_arrays() and "pressure" not in cold.to_arrays()
    assert "pressure_prev" in warm.to_arrays() and "pressure_prev" not in cold.to_arrays()


def test_the_pressure_guess_extrapolated_in_time_saves_iterations_and_keeps_the_flow(monkeypatch):
    import bubblebatch.water.solver as solver

    s = tank_settings(24, surface="levelset", advection="sl")
    runs = {}
    default = solver.MAX_GUESS_RATIO
    for ratio in (default, 0.0):  # ratio 0: the last substep's pressure alone
        monkeypatch.setattr(solver, "MAX_GUESS_RATIO", ratio)
        ws = WaterSolver(s, sloshing_phi(s))
        its = []
        for k in range(16):
            dt = 0.8 * ws.max_dt() if k % 5 else 0.1 * ws.max_dt()  # short substeps, as at a frame's end
            ws.step(dt)
            assert ws.last_stats()["pressure_converged"]
            its.append(ws.last_stats()["pressure_iterations"])
        runs[ratio] = (its, ws)
    (ext, a), (last, b) = runs[default], runs[0.0]
    assert ext[:2] == last[:2]  # no second pressure to extrapolate from yet
    assert sum(ext[2:]) < sum(last[2:])
    scale = max(np.abs(b.v).max(), 1e-12)
    assert np.abs(a.v - b.v).max() <= 1e-4 * scale


@pytest.mark.parametrize("gain", [0.0, 20.0])
def test_the_water_stage_measures_the_volume_once_a_frame_not_every_substep(tmp_path, monkeypatch, gain):
    """Without the volume control, once a frame; with it, once a substep (the control's reading), which
    the frame's stats reuse."""
    from bubblebatch.water import levelset
    from bubblebatch.water.stage import WaterStage
    from bubblebatch.model.particles import AirParticles
    from bubblebatch.model.state import Clock, SimState
    from bubblebatch.shot.load import parse_shot_text

    text = """
[domain]
min = [0.0, 0.0, 0.0]
max = [0.08, 0.08, 0.08]
voxel_size = 0.005
[water]
fill_level = 0.04
volume_control = %r
""" % gain
    cfg = parse_shot_text(text, tmp_path / "t.toml", []).cfg
    state = SimState(Clock(0, 0.0), AirParticles())
    stage = WaterStage(cfg, state)
    calls = []
    real = levelset.water_volume
    monkeypatch.setattr(levelset, "water_volume", lambda *a, **k: calls.append(1) or real(*a, **k))
    for _ in range(3):
        stage.step(state, stage.max_dt(state))
    assert len(calls) == (3 if gain else 0)
    stats = stage.frame_stats(state)["water"]
    assert len(calls) == (3 if gain else 1) and stats["water_volume"] > 0 and stats["pressure_iterations_max"] >= 0


@pytest.mark.slow
def test_the_shot_memory_estimate_covers_a_reseeding_cycle_at_128_cubed():
    """The shot validator refuses a grid by BYTES_PER_CELL: it must not be below what the solver takes.
    A half-full 128³ tank with the particle level set (the worst of bench_water_step's tanks at the
    sizes where the guard binds), over 21 substeps with one reseeding among them: the peak of NumPy's
    allocations within a substep plus the scratch kept between substeps. Measured: 179.5 B/cell, against
    the estimate's 190."""
    import tracemalloc

    from bubblebatch.shot.validate import BYTES_PER_CELL

    n = 128
    s = tank_settings(n)
    ws = WaterSolver.from_shapes(s, fill_level=0.1)
    for _ in range(21):  # a whole cycle first: tracemalloc would also count compiling the reseed's kernels
        ws.step(ws.max_dt())
    peak, reseeded = 0, False
    for _ in range(21):
        tracemalloc.start()
        ws.step(ws.max_dt())
        peak = max(peak, tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        reseeded |= ws.pls.substeps == 0
    assert reseeded
    assert (peak + ws.scratch_bytes) / n**3 <= BYTES_PER_CELL


@pytest.mark.slow
def test_the_shot_memory_estimate_covers_flip_at_128_cubed():
    """As above with water.surface = "flip": the substep's peak, the scratch and the particles' arrays of a
    half-full 128³ tank stay within BYTES_PER_CELL_FLIP (measured at 64³: 167 + 248 B/cell)."""
    import tracemalloc

    from bubblebatch.shot.validate import BYTES_PER_CELL_FLIP

    n = 128
    ws = WaterSolver.from_shapes(tank_settings(n, surface="flip"), fill_level=0.1)
    ws.step(ws.max_dt())
    peak = 0
    for _ in range(5):
        tracemalloc.start()
        ws.step(ws.max_dt())
        peak = max(peak, tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    f = ws.flip
    held = sum(a.nbytes for a in (f.positions, f.velocities, f._order, f._starts, f.density))
    assert (peak + ws.scratch_bytes + held) / n**3 <= BYTES_PER_CELL_FLIP
