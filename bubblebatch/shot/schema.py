"""Every shot key, declared once: type, unit, default, range and a one-line description.

The validator (``validate.py``), ``bubblebatch validate``'s messages and the README's shot reference
(``python -m bubblebatch.shot.reference``) are all generated from these declarations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

REQUIRED = object()  # sentinel default: the key must be given


@dataclass(frozen=True)
class Key:
    name: str
    type: str  # float | int | str | bool | vec3 | path | paths | strs | vec3s | vec4s | boxes | vec3_keys | float_keys
    default: Any
    unit: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # True: value must be > lo (else >= lo)
    hi_open: bool = False
    choices: tuple | None = None
    optional: bool = False  # True: None (absent) is a legal value

    def range_text(self) -> str:
        if self.choices:
            return " | ".join(f'"{c}"' for c in self.choices)
        if self.lo is None and self.hi is None:
            return ""
        lo = "" if self.lo is None else f"{self.lo:g} {'<' if self.lo_open else '≤'} "
        hi = "" if self.hi is None else f" {'<' if self.hi_open else '≤'} {self.hi:g}"
        return f"{lo}x{hi}"


@dataclass(frozen=True)
class Section:
    name: str
    doc: str
    keys: tuple[Key, ...]
    array: bool = False  # [[name]] array of tables
    by_name: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "by_name", {k.name: k for k in self.keys})


def _k(*args, **kw) -> Key:
    return Key(*args, **kw)


SECTIONS: tuple[Section, ...] = (
    Section("shot", "What the shot is and which frames it covers.", (
        _k("name", "str", "shot", "", "shot name, used in output file names ([A-Za-z0-9_-])"),
        _k("fps", "float", 24.0, "1/s", "frames per second", lo=0, lo_open=True, hi=1000),
        _k("frame_start", "int", 1, "frame", "first frame: the initial state, at time 0", lo=0, hi=1_000_000),
        _k("frame_end", "int", 48, "frame", "last frame simulated (inclusive)", lo=0, hi=1_000_000),
        _k("seed", "int", 0, "", "random seed: the same shot and seed give the same bits", lo=0, hi=2**63 - 1),
    )),
    Section("domain", "The simulation box, in metres.", (
        _k("min", "vec3", [0.0, 0.0, 0.0], "m", "minimum corner of the box"),
        _k("max", "vec3", [0.2, 0.3, 0.2], "m", "maximum corner of the box"),
        _k("voxel_size", "float", 0.005, "m", "edge of one water-grid cell", lo=1e-5, hi=1.0),
        _k("up_axis", "str", "y", "", "the axis pointing up (against gravity) in the shot's coordinates",
           choices=("y", "z")),
        _k("open_top", "bool", True, "", "the top of the box is open to the air (else a solid lid)"),
        _k("memory_limit_gb", "float", 16.0, "GiB", "refuse a shot whose estimated memory exceeds this",
           lo=0.01, hi=4096),
    )),
    Section("water", "The water: where it is at the start and what it is made of.", (
        _k("fill_level", "float", None, "m", "height of a flat free surface along the up axis (none: no fill)",
           optional=True),
        _k("boxes", "boxes", [], "m", "extra water boxes, each [[xmin, ymin, zmin], [xmax, ymax, zmax]]"),
        _k("spheres", "vec4s", [], "m", "extra water spheres, each [x, y, z, radius]"),
        _k("meshes", "paths", [], "", "extra water from closed meshes (OBJ, PLY, STL, ... read by trimesh)"),
        _k("colliders", "paths", [], "", "static obstacles from closed meshes: the water flows around them and "
           "the bubbles slide along them"),
        _k("dynamics", "str", "auto", "", "solve the water's motion: auto = only when the initial water is not at "
           "rest (boxes, spheres or meshes), on = always, off = still water", choices=("auto", "on", "off")),
        _k("advection", "str", "bfecc", "", "water advection: semi-Lagrangian or BFECC (Kim et al. 2005)",
           choices=("sl", "bfecc")),
        _k("surface", "str", "pls", "", "free surface: particle level set (Enright et al. 2002), plain level set, "
           "or flip: particles carry the water and its velocity (Zhu & Bridson 2005), φ built from them",
           choices=("pls", "levelset", "flip")),
        _k("reseed_interval", "int", 20, "substeps", "particle level set reseeding interval (0: never)",
           lo=0, hi=1_000_000),
        _k("flip_ratio", "float", 0.95, "", "surface = flip: FLIP's share of the particles' velocity update, "
           "the rest PIC's (1: pure FLIP, lively and noisy; 0: PIC, smooth and viscous)", lo=0, hi=1),
        _k("flip_density_gain", "float", 20.0, "1/s", "surface = flip: rate at which the projection takes "
           "crowded or spread-out particles back to their rest spacing (0: off)", lo=0, hi=1000),
        _k("volume_control", "float", 60.0, "1/s", "gain of the volume control (Kim et al. 2007): a divergence "
           "source in the pressure solve drives the water volume back to its start, less what left through an "
           "open top (0: off)", lo=0, hi=1000),
        _k("density", "float", 998.2, "kg/m^3", "water density", lo=1, hi=20000),
        _k("air_density", "float", 1.2, "kg/m^3", "air density inside bubbles", lo=1e-3, hi=100),
        _k("viscosity", "float", 1.002e-3, "Pa s", "water dynamic viscosity (drag correlations)", lo=0, hi=10),
        _k("surface_tension", "float", 0.0728, "N/m", "air-water surface tension (Eötvös number)", lo=0, hi=1),
        _k("gravity", "float", 9.81, "m/s^2", "gravitational acceleration, along minus the up axis", lo=0, hi=100),
    )),
    Section("solver", "Time stepping and solver tolerances.", (
        _k("cfl", "float", None, "", "CFL number: a particle moves at most this many particle radii a substep "
           "(default: 2, one diameter, with bubbles.pressure = \"implicit\"; 0.5 with \"paper\")",
           lo=0, lo_open=True, hi=5, optional=True),
        _k("max_substeps", "int", 2000, "", "substeps a frame may take: past it the substep guard stops the run "
           "(or warns, see on_substep_limit)", lo=1, hi=1_000_000),
        _k("min_dt", "float", 1e-6, "s", "floor of the stable substep: below it the substep guard stops the run "
           "(or warns); 0: no floor", lo=0, hi=1),
        _k("on_substep_limit", "str", "stop", "", "what the substep guard does when a frame passes max_substeps "
           "or dt falls below min_dt: stop the run (checkpointing the last good frame) or only warn in the log "
           "and stats", choices=("stop", "warn")),
        _k("max_speed", "float", 10.0, "m/s", "physical bound on a bubble's or the water's speed (a lone particle or "
           "a fragment of under 8 particles, and water cells with under 18 of 26 neighbours water, may reach 5 "
           "times it): a frame that passes it, or turns NaN/Inf, is "
           "redone with the CFL numbers halved", lo=0, lo_open=True, hi=1e6),
        _k("retries", "int", 2, "", "times a diverged frame is redone (each with the CFL numbers halved again) "
           "before the run stops as failed", lo=0, hi=20),
        _k("min_substeps", "int", 1, "", "substeps every frame takes at least", lo=1, hi=10_000),
        _k("water_cfl", "float", 1.0, "", "CFL number of the water grid: a water face moves at most this many "
           "cells a substep", lo=0, lo_open=True, hi=4),
        _k("force_cfl", "float", None, "", "substep limit from forces: dt ≤ force_cfl·sqrt(r/|a|max), a the bubbles' "
           "explicit accelerations (with bubbles.pressure = \"implicit\", those of every term but the pressure and "
           "cohesion; default 1 there, 0.25 with \"paper\")",
           lo=0, lo_open=True, hi=2, optional=True),
        _k("pressure_tolerance", "float", 1e-6, "", "relative residual at which the water pressure solve stops",
           lo=1e-14, hi=0.1),
        _k("pressure_max_iterations", "int", 200, "", "iteration cap of the water pressure solve", lo=1, hi=100_000),
    )),
    Section("bubbles", "Air bubbles as adaptive SPH particles (Kim et al. 2012 §3-4.2, Hong et al. 2008).", (
        _k("particle_radius", "float", 0.0005, "m", "radius of one air particle (half the packing spacing)",
           lo=1e-6, hi=0.1),
        _k("min_particles", "int", 27, "", "a bubble has at least this many particles (smaller ones get smaller "
           "particles: adaptive SPH)", lo=1, hi=100_000),
        _k("max_particles_per_bubble", "int", 20_000, "", "refuse a shot whose largest emitted bubble would pack "
           "more particles than this", lo=1, hi=100_000_000),
        _k("pressure_k", "float", 500.0, "m^2/s^2", "pressure stiffness k of P = k rho, eq. (3)", lo=0, hi=1e6),
        _k("pressure", "str", None, "", "time integration of the eq. (3) pressure: implicit (pressure and "
           "cohesion by linearised backward Euler, solved by conjugate gradients), stable at substeps many times "
           "the explicit limit, or the paper's explicit force (default: \"implicit\"; \"paper\" with "
           "bubbles.shape = \"paper\", the paper's whole model, whose bubbles of 2-6 mm the implicit step at its "
           "default substeps breaks up)", choices=("paper", "implicit"), optional=True),
        _k("implicit_tolerance", "float", 1e-2, "", "implicit pressure: the conjugate-gradient solve stops when its "
           "residual falls to this fraction of the explicit update's", lo=1e-12, hi=1),
        _k("implicit_max_iterations", "int", 50, "", "implicit pressure: conjugate-gradient iterations a substep may "
           "take", lo=1, hi=10_000),
        _k("cohesion", "float", 1.0, "", "cohesion strength between air particles, relative to the pressure "
           "force at rest", lo=0, hi=1e3),
        _k("viscosity", "float", 400.0, "1/s", "SPH viscosity: rate at which neighbouring air particles' velocities "
           "are smoothed toward each other", lo=0, hi=1e6),
        _k("vorticity", "float", 0.0, "1/s", "SPH vorticity confinement epsilon: acceleration epsilon H (N x omega) "
           "(Hong et al. 2008); 0 skips the stage", lo=0, hi=1e4),
        _k("drag", "str", "calibrated", "", "drag magnitude: the paper's eq. (7)-(8) with drag_eta, or set from the "
           "Tomiyama (1998) correlation so bubbles rise at the measured speed", choices=("paper", "calibrated")),
        _k("drag_distribution", "str", "upper_surface", "", "which particles feel the drag: the paper's upper "
           "surface (eq. 8) or every particle alike (Hong et al. 2008)", choices=("upper_surface", "all_particles")),
        _k("drag_eta", "float", 4.0e9, "kg/(m^5 s)", "eta of eq. (8), used when drag = \"paper\"", lo=0, hi=1e15),
        _k("shape", "str", "wellek", "", "bubble shape: \"paper\" = what the SPH packing and the drag give (bubbles "
           "under ~6 mm come out too flat); \"wellek\" = each bubble shape-matched (Müller et al. 2005) to the Wellek "
           "et al. (1966) ellipsoid, aspect 1/(1 + 0.163 Eo^0.757), short axis along its velocity through the water "
           "(bubbles up to Eo = 40, 17 mm in water)", choices=("paper", "wellek")),
        _k("shape_stiffness", "float", 4.0, "", "shape = \"wellek\": the shape spring's frequency as a multiple of "
           "Lamb's n = 2 oscillation frequency sqrt(12 sigma / (rho_w R^3)) of the bubble", lo=0, lo_open=True,
           hi=100),
        _k("shape_damping", "float", 0.5, "", "shape = \"wellek\": damping ratio of the shape spring (1: critical)",
           lo=0, hi=10),
        _k("added_mass", "float", 0.5, "", "added-mass coefficient: a bubble accelerates water of this fraction of "
           "its volume (0.5 for a sphere)", lo=0, hi=10),
        _k("burst", "bool", True, "", "remove a bubble when its centre reaches the water surface"),
        _k("two_way", "bool", False, "", "two-way coupling: the reaction to each bubble's drag goes into the water "
           "grid's momentum (plumes drive circulation); runs the water solver"),
    )),
    Section("emitters", "Where bubbles come from: one [[emitters]] table each.", (
        _k("name", "str", "", "", "label used in logs and stats (default: emitter<index>)"),
        _k("type", "str", "point", "", "emitter shape", choices=("point", "sphere", "box", "mesh")),
        _k("position", "vec3", None, "m", "point or sphere centre", optional=True),
        _k("radius", "float", 0.01, "m", "sphere emitter radius", lo=0, hi=100),
        _k("min", "vec3", None, "m", "box emitter minimum corner", optional=True),
        _k("max", "vec3", None, "m", "box emitter maximum corner", optional=True),
        _k("mesh", "path", None, "", "mesh emitter: bubbles are born on its surface", optional=True),
        _k("rate", "float", 10.0, "1/s", "bubbles per second", lo=0, hi=1e6),
        _k("size", "str", "fixed", "", "bubble size distribution", choices=("fixed", "uniform", "lognormal")),
        _k("diameter_mm", "float", 4.0, "mm", "fixed diameter, or the median for lognormal", lo=0.05, hi=200),
        _k("diameter_min_mm", "float", 2.0, "mm", "smallest diameter (uniform; lognormal clip)", lo=0.05, hi=200),
        _k("diameter_max_mm", "float", 6.0, "mm", "largest diameter (uniform; lognormal clip)", lo=0.05, hi=200),
        _k("sigma", "float", 0.25, "", "lognormal: standard deviation of ln(diameter)", lo=0, hi=5),
        _k("velocity", "vec3", [0.0, 0.0, 0.0], "m/s", "initial bubble velocity"),
        _k("frame_start", "int", None, "frame", "first frame the emitter runs (default: the shot's)", optional=True),
        _k("frame_end", "int", None, "frame", "last frame the emitter runs (default: the shot's)", optional=True),
    ), array=True),
    Section("targets", "Target shapes bubbles gather into (Kim et al. 2012 §4.1, eqs. 4-6): one [[targets]] table "
            "each. position, rotation and scale take a constant or keyframes [[frame, value], ...], linearly "
            "interpolated and held beyond the first and last key.", (
        _k("name", "str", "", "", "label used in logs and stats (default: target<index>)"),
        _k("mesh", "path", None, "", "closed mesh of the target shape (any format trimesh reads)", optional=True),
        _k("text", "str", None, "", "a word to spell instead of a mesh (glyphs extruded along z, baseline on x)",
           optional=True),
        _k("font", "path", None, "", "font file for text (default: DejaVu Sans Bold, shipped with matplotlib)",
           optional=True),
        _k("text_height", "float", 0.03, "m", "height of a capital letter of the text", lo=0, lo_open=True, hi=100),
        _k("text_depth", "float", 0.01, "m", "thickness of the extruded text", lo=0, lo_open=True, hi=100),
        _k("position", "vec3_keys", [0.0, 0.0, 0.0], "m", "where the target's origin is placed"),
        _k("rotation", "vec3_keys", [0.0, 0.0, 0.0], "deg", "rotation about x, then y, then z (degrees), about "
           "the target's origin"),
        _k("scale", "float_keys", 1.0, "", "uniform scale applied to the target (> 0)"),
        _k("frame_start", "int", None, "frame", "first frame the target pulls (default: the shot's)", optional=True),
        _k("frame_end", "int", None, "frame", "last frame the target pulls at full strength, then it ramps out and "
           "the bubbles are let go (default: the shot's)", optional=True),
        _k("ramp_in", "float", 6.0, "frames", "frames over which the pull rises smoothly from 0 after frame_start",
           lo=0, hi=1e6),
        _k("ramp_out", "float", 6.0, "frames", "frames over which the pull falls smoothly to 0 after frame_end",
           lo=0, hi=1e6),
        _k("strength", "float", 60.0, "N/kg", "acceleration scale of the whole control force f_ctl, eq. (4); "
           "buoyancy with added mass 0.5 is about 2 g = 19.6", lo=0, hi=1e6),
        _k("hold", "float", 1.0, "", "fraction of the air's buoyancy cancelled inside the shape (weighted 1 - alpha), "
           "so it fills evenly instead of piling up under the top; 0 = the paper's eq. (4) alone", lo=0, hi=10),
        _k("k_ctl", "float", 400.0, "1/m", "k_ctl of eq. (5): alpha = k_ctl phi outside the shape, clamped to [0, 1]",
           lo=0, hi=1e6),
        _k("attraction", "float", 4.0, "", "weight of the control-particle attraction f_a of eq. (6) within f_ctl",
           lo=0, hi=1e6),
        _k("kernel_radius", "float", 0.006, "m", "h of eq. (6): reach of one control particle", lo=0, lo_open=True,
           hi=10),
        _k("control_spacing", "float", 0.002, "m", "spacing of the control particles sampled inside the target "
           "(a jittered lattice from the shot's seed)", lo=0, lo_open=True, hi=10),
        _k("sdf_voxel_size", "float", None, "m", "cell edge of the target's signed distance grid (default: "
           "control_spacing / 2)", optional=True, lo=1e-6, hi=10),
    ), array=True),
    Section("curves", "Curves bubbles follow (Kim et al. 2012 §4.3, eq. 9): one [[curves]] table each. A bubble "
            "whose centre comes within radius of the curve is captured and follows its own parallel copy of the curve "
            "(the curve translated to where it was caught) until the curve's end, where it is let go.", (
        _k("name", "str", "", "", "label used in logs and stats (default: curve<index>)"),
        _k("points", "vec3s", REQUIRED, "m", "control points of the curve f(t), at least two, no two in a row the "
           "same; a C2 spline through them on centripetal knots, parameterised by arc length"),
        _k("closed", "bool", False, "", "the curve is a loop through its points back to the first (no end: bubbles "
           "stay on it until frame_end)"),
        _k("direction", "str", "along", "", "which way bubbles travel: along the point order, or against it "
           "(the sign of eq. 9 as printed, with t increasing along the points)", choices=("along", "against")),
        _k("mu", "float", 30.0, "N/kg", "mu of eq. (9): the acceleration along the curve (buoyancy with added mass 0.5 "
           "is about 2 g = 19.6; above it bubbles can be led downward)", lo=0, hi=1e6),
        _k("suction", "float", 100.0, "N/kg", "pull of a captured bubble back onto its own parallel curve at a "
           "distance of radius (a spring, linear in the distance, critically damped across the curve); a steady "
           "sideways acceleration a holds a bubble about a / suction x radius off its path", lo=0, hi=1e6),
        _k("radius", "float", 0.02, "m", "capture radius: a bubble whose centre comes within this distance of the "
           "curve is captured", lo=0, lo_open=True, hi=100),
        _k("frame_start", "int", None, "frame", "first frame the curve captures and pulls (default: the shot's)",
           optional=True),
        _k("frame_end", "int", None, "frame", "last frame the curve acts; then the bubbles it holds are let go "
           "(default: the shot's)", optional=True),
    ), array=True),
    Section("output", "What a run writes and where.", (
        _k("dir", "path", None, "", "run directory (default: runs/<shot.name> beside the shot file)", optional=True),
        _k("grids", "strs", ["bubbles", "surface", "vel"], "", "VDB grids per frame (surface and vel once water "
           "moves)", choices=("bubbles", "surface", "vel")),
        _k("particles", "strs", ["usd"], "", "particle cache formats per frame", choices=("usd", "ply")),
        _k("up_axis", "str", "y", "", "up axis of exported files (data and vectors are permuted)",
           choices=("y", "z")),
        _k("voxel_size", "float", None, "m", "voxel size of the bubbles level set (default: particle radius / 1.5)",
           optional=True, lo=1e-6, hi=1.0),
        _k("surface_method", "str", "zhu_bridson", "", "how the bubbles level set is built from particles: Zhu & "
           "Bridson 2005, or Yu & Turk 2013 anisotropic kernels (sharper flattened bubbles, ~1.8x the time)",
           choices=("zhu_bridson", "anisotropic")),
        _k("checkpoint_every", "int", 10, "frames", "write a checkpoint every N frames (and always at the end)",
           lo=1, hi=1_000_000),
        _k("checkpoints_keep", "int", 3, "", "how many checkpoints to keep", lo=1, hi=10_000),
        _k("compression", "str", "gzip", "", "compression of HDF5 caches and checkpoints",
           choices=("none", "gzip", "lzf")),
    )),
)

SECTION_BY_NAME = {s.name: s for s in SECTIONS}
