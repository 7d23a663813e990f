"""Small shots that tests (and bench/bench_wedge.py) write into tmp folders: generated, never committed."""

# A 4 x 6 x 4 cm tank with a sphere emitter of 3-5 mm bubbles: the smallest shot that exercises a whole run.
TINY_SHOT = """
[shot]
name = "tiny"
fps = 48
frame_start = 1
frame_end = 4
seed = 3

[domain]
min = [0.0, 0.0, 0.0]
max = [0.04, 0.06, 0.04]
voxel_size = 0.004

[water]
fill_level = 0.05

[bubbles]
particle_radius = 0.0006

[[emitters]]
type = "sphere"
position = [0.02, 0.01, 0.02]
radius = 0.006
rate = 60.0
size = "uniform"
diameter_min_mm = 3.0
diameter_max_mm = 5.0

[output]
dir = "run"
particles = []
grids = []
checkpoint_every = 2
checkpoints_keep = 10
"""

# An 8 x 12 x 8 cm tank with a point emitter that emits nothing by itself (tests place bubbles);
# {control} takes [[targets]] or [[curves]] tables.
CONTROL_TANK = """
[shot]
fps = 24
frame_start = 1
frame_end = 48
seed = 5
[domain]
min = [0.0, 0.0, 0.0]
max = [0.08, 0.12, 0.08]
[water]
fill_level = 0.115
[bubbles]
particle_radius = 0.0006
[[emitters]]
type = "point"
position = [0.04, 0.01, 0.04]
rate = 0
{control}
[output]
particles = []
grids = []
"""
