"""Initial level sets, redistancing and the volume of water."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from bubblebatch.water.levelset import (
    box_sdf,
    cell_centres,
    initial_phi,
    mesh_sdf,
    redistance,
    sphere_sdf,
    water_volume,
)
from bubblebatch.water.advect import advect_scalar
from bubblebatch.water.grid import dilate_cells, mask_rows
from bubblebatch.water.redistancing import (KEEP_CURV, KEEP_CURV_MAX, SLOPE_REACH, _carry_rows, _interface_points,
                                            _patch_distance)
from bubblebatch.water.sampling import sample_cell

N = 40
DX = 1.0 / N
O = np.zeros(3)


def sign_change_cells(phi):
    """Cells with any of their 26 neighbours of the other sign (the ones redistancing keeps)."""
    neg = phi < 0
    pad = np.pad(neg, 1, mode="edge")
    out = np.zeros_like(neg)
    n = phi.shape
    for a in range(3):
        for b in range(3):
            for c in range(3):
                out |= pad[a : a + n[0], b : b + n[1], c : c + n[2]] != neg
    return out


def ref_slope2(phi, axis):
    """Squared slope along one axis (index units): mean square of the one-sided differences, or the
    larger square where they disagree by more than half the larger; one-sided at the walls."""
    p = np.moveaxis(phi, axis, 0)
    f = np.zeros_like(p)
    b = np.zeros_like(p)
    f[:-1] = p[1:] - p[:-1]
    b[1:] = p[1:] - p[:-1]
    r2 = np.where(np.abs(f - b) > 0.5 * np.maximum(np.abs(f), np.abs(b)), np.maximum(f * f, b * b), 0.5 * (f * f + b * b))
    r2[0] = f[0] ** 2
    r2[-1] = b[-1] ** 2
    return np.moveaxis(r2, 0, axis)


def ref_second_difference2(phi, axis):
    """Squared second difference along one axis (φ's units), 0 at the walls."""
    p = np.moveaxis(phi, axis, 0)
    out = np.zeros_like(p)
    out[1:-1] = (p[2:] - 2.0 * p[1:-1] + p[:-2]) ** 2
    return np.moveaxis(out, 0, axis)


def test_interface_kernel_matches_numpy_reference():
    rng = np.random.default_rng(21)
    h = 0.1
    phi = sphere_sdf((12, 11, 10), O, h, (0.6, 0.5, 0.5), 0.3) * (1.0 + 0.2 * rng.random((12, 11, 10)))
    d, d2 = np.empty_like(phi), np.empty_like(phi)
    cp, cp2 = np.empty((3,) + phi.shape), np.empty((3,) + phi.shape)  # one array per coordinate
    nrm, nrm2 = np.empty((4,) + phi.shape), np.empty((4,) + phi.shape)
    _interface_points(phi, h, 0.0, 0, d, cp, nrm, d2, cp2, nrm2)  # keep_tol 0: every surface cell is rescaled
    frozen = sign_change_cells(phi)
    np.testing.assert_array_equal(d < np.inf, frozen)
    # both buffers of the closest-point passes get the same surface
    np.testing.assert_array_equal(d2, d)
    np.testing.assert_array_equal(cp2[:, frozen], cp[:, frozen])
    np.testing.assert_array_equal(nrm2[:, frozen], nrm[:, frozen])
    slope = np.sqrt(sum(ref_slope2(phi, ax) for ax in range(3)))
    np.testing.assert_allclose(d[frozen], (np.abs(phi) / slope)[frozen], rtol=1e-12)
    g = np.stack(np.gradient(phi), axis=-1)  # the normal: central differences, one-sided at the walls
    n = g / np.linalg.norm(g, axis=-1, keepdims=True)
    np.testing.assert_allclose(nrm[:3, frozen].T, n[frozen], rtol=0, atol=1e-12)
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in phi.shape], indexing="ij"), -1)
    want_cp = ijk - (np.sign(phi) * np.abs(phi) / slope)[..., None] * n
    np.testing.assert_allclose(cp[:, frozen].T, want_cp[frozen], rtol=0, atol=1e-12)
    # cells whose |∇φ| is within the tolerance of 1, or of the stencil's own error at their curvature
    # (KEEP_CURV Σ (∂²φ/∂a²)², cells, 0 along an axis at a wall, at most KEEP_CURV_MAX), are kept as they
    # are, the others rescaled
    exact = sphere_sdf((12, 11, 10), O, h, (0.6, 0.5, 0.5), 0.3)
    _interface_points(exact, h, 0.05, 0, d, cp, nrm, d2, cp2, nrm2)
    slope = np.sqrt(sum(ref_slope2(exact, ax) for ax in range(3))) / h
    curv2 = sum(ref_second_difference2(exact, ax) for ax in range(3)) / h**2
    keep = np.abs(slope - 1.0) <= np.maximum(0.05, np.minimum(KEEP_CURV * curv2, KEEP_CURV_MAX))
    assert (keep & frozen & (np.abs(slope - 1.0) > 0.05)).sum() > 0  # the curvature's allowance is exercised
    assert (keep & frozen).sum() > 0.5 * frozen.sum()
    want = np.where(keep, np.abs(exact) / h, np.abs(exact) / (slope * h))
    np.testing.assert_allclose(d[frozen], want[frozen], rtol=1e-12)
    np.testing.assert_array_equal(d[keep & frozen], (np.abs(exact) / h)[keep & frozen])


# each surface cell rescaled by its own slope (the particle level set's rule) or by the mean of those around
# it (the plain level set's)
SLOPE_RULES = pytest.mark.parametrize("slope_reach", [0, SLOPE_REACH], ids=["own-slope", "mean-slope"])


@SLOPE_RULES
def test_redistancing_a_doubled_sphere_restores_unit_gradient_and_keeps_the_surface(slope_reach):
    exact = sphere_sdf((N, N, N), O, DX, (0.5, 0.52, 0.47), 0.27)
    out = redistance(2.0 * exact, DX, slope_reach=slope_reach)
    band = np.abs(exact) < 3 * DX
    frozen = sign_change_cells(exact)
    # the interface cells carry the surface: they move by a small fraction of a cell
    assert np.abs(out - exact)[frozen].max() < 0.02 * DX
    assert np.abs(out - exact)[band].max() < 0.1 * DX
    assert np.array_equal(out < 0, exact < 0)
    grad = np.linalg.norm(np.stack(np.gradient(out, DX)), axis=0)
    inner = np.abs(exact) < 2.5 * DX
    assert np.abs(grad[inner] - 1.0).mean() < 0.02
    assert np.abs(grad[inner] - 1.0).max() < 0.15
    # the far field is a first-order distance: within about a cell
    assert np.abs(out - exact).max() < 1.5 * DX


@SLOPE_RULES
@pytest.mark.parametrize("centre, radius", [((0.5, 0.52, 0.47), 0.16), ((0.43, 0.51, 0.55), 0.1)])
def test_redistancing_over_and_over_leaves_the_surface_where_it_is(centre, radius, slope_reach):
    # radius 6.4 and 4 cells: on the smaller the slope of an exact distance is up to 10 % off 1 at some
    # surface cells; rescaled, they moved the sphere 1.1 cells and grew it 0.8 % in 20 redistances
    exact = sphere_sdf((N, N, N), O, DX, centre, radius)
    once = redistance(exact, DX, width=5 * DX, slope_reach=slope_reach)
    again = once
    for _ in range(20):
        again = redistance(again, DX, width=5 * DX, slope_reach=slope_reach)
    surface = sign_change_cells(exact)
    np.testing.assert_array_equal(again[surface], once[surface])
    assert water_volume(again, DX) == pytest.approx(water_volume(once, DX), rel=1e-6)


@SLOPE_RULES
def test_a_tilted_plane_is_redistanced_to_a_thousandth_of_a_cell(slope_reach):
    n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    x = np.stack(cell_centres((16, 14, 12), O, 0.1), axis=-1)
    exact = x @ n - 0.61
    out = redistance(3.0 * exact, 0.1, width=0.35, slope_reach=slope_reach)
    # where the closest point of the plane lies among the cell centres (the grid cannot see the plane
    # beyond its last cells, so near the walls the distance is to the part of it inside)
    foot = x - exact[..., None] * n
    seen = np.all((foot >= 0.05) & (foot <= np.array([1.55, 1.35, 1.15])), axis=-1)
    band = (np.abs(exact) < 0.3) & seen
    assert band.sum() > 500
    np.testing.assert_allclose(out[band], exact[band], rtol=0, atol=1e-3 * 0.1)
    frozen = sign_change_cells(exact)
    np.testing.assert_allclose(out[frozen], exact[frozen], rtol=0, atol=1e-12)  # the surface itself: exact
    assert np.abs(out).max() <= 0.35 + 1e-15


def test_narrow_band_equals_whole_grid_inside_the_band():
    phi = 1.7 * np.minimum(
        sphere_sdf((N, N, N), O, DX, (0.3, 0.3, 0.3), 0.15), box_sdf((N, N, N), O, DX, (0.5, 0.4, 0.3), (0.8, 0.9, 0.7))
    )
    full = redistance(phi, DX)
    band = redistance(phi, DX, width=4 * DX)
    np.testing.assert_allclose(band, np.clip(full, -4 * DX, 4 * DX), rtol=0, atol=1e-12)


@pytest.mark.parametrize("width", [None, 4 * DX])
def test_redistancing_into_out_or_in_place_gives_the_same_bits(width):
    phi = 1.7 * sphere_sdf((N, N, N), O, DX, (0.3, 0.3, 0.3), 0.15)
    want = redistance(phi, DX, width=width)
    buf = np.full_like(phi, np.nan)
    assert redistance(phi, DX, width=width, out=buf) is buf
    np.testing.assert_array_equal(buf, want)
    same = phi.copy()
    assert redistance(same, DX, width=width, out=same) is same
    np.testing.assert_array_equal(same, want)
    flat = np.empty(phi.size + 1)
    shifted = flat[:-1].reshape(phi.shape), flat[1:].reshape(phi.shape)  # one cell apart in memory
    shifted[0][...] = phi
    with pytest.raises(ValueError, match="share no memory"):
        redistance(shifted[0], DX, width=width, out=shifted[1])
    with pytest.raises(ValueError, match="C-contiguous float64"):
        redistance(phi, DX, width=width, out=np.empty(phi.shape, np.float32))


def test_no_interface_gives_the_capped_sign():
    phi = np.full((5, 6, 7), -0.3)
    np.testing.assert_array_equal(redistance(phi, 0.1, width=0.25), np.full(phi.shape, -0.25))


def test_subcell_volume_matches_a_numpy_reference_and_the_sphere():
    n, dx = 14, 1.0 / 14
    phi = sphere_sdf((n, n, n), O, dx, (0.48, 0.5, 0.55), 0.31)
    s = 3
    sub = (np.arange(n * s) + 0.5) / s * dx
    pts = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
    ref = (sample_cell(phi, O, dx, pts) < 0).sum() * (dx / s) ** 3
    assert water_volume(phi, dx, samples=s) == pytest.approx(ref, rel=1e-12)
    exact = 4.0 / 3.0 * np.pi * 0.27**3
    phi = sphere_sdf((N, N, N), O, DX, (0.5, 0.5, 0.5), 0.27)
    assert water_volume(phi, DX) == pytest.approx(exact, rel=0.01)
    assert water_volume(phi, DX, method="heaviside") == pytest.approx(exact, rel=0.01)


def test_initial_phi_is_the_union_of_fill_level_boxes_and_spheres():
    sh = (20, 24, 16)
    dx = 0.05
    phi = initial_phi(sh, O, dx, up_axis=1, fill_level=0.3, boxes=[((0.2, 0.5, 0.2), (0.5, 0.9, 0.6))],
                      spheres=[((0.8, 0.9, 0.4), 0.15)])  # fmt: skip
    x, y, z = cell_centres(sh, O, dx)
    inside = (y < 0.3) | ((x > 0.2) & (x < 0.5) & (y > 0.5) & (y < 0.9) & (z > 0.2) & (z < 0.6))
    inside |= (x - 0.8) ** 2 + (y - 0.9) ** 2 + (z - 0.4) ** 2 < 0.15**2
    np.testing.assert_array_equal(phi < 0, inside)
    # a single flat fill is exact
    flat = initial_phi(sh, O, dx, up_axis=2, fill_level=0.42)
    np.testing.assert_allclose(flat, z - 0.42, atol=1e-15)
    with pytest.raises(ValueError):
        initial_phi(sh, O, dx, up_axis=1)


@pytest.mark.parametrize("backend", ["openvdb", "numba"])
def test_mesh_level_set_of_an_icosphere_matches_the_sphere(backend):
    if backend == "openvdb":
        pytest.importorskip("pyopenvdb")
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    mesh.apply_translation((0.5, 0.45, 0.5))
    phi = mesh_sdf(mesh, (N, N, N), O, DX, backend=backend)
    exact = sphere_sdf((N, N, N), O, DX, (0.5, 0.45, 0.5), 0.3)
    band = np.abs(exact) < 2.5 * DX
    # the icosphere's facets lie up to ~0.3 % of the radius inside the sphere; OpenVDB stores float32
    assert np.abs(phi - exact)[band].max() < 0.15 * DX
    assert np.array_equal(phi < 0, exact < 0)


def test_initial_phi_from_a_mesh_file_is_redistanced_everywhere(tmp_path):
    mesh = trimesh.creation.box(extents=(0.3, 0.4, 0.2))
    mesh.apply_translation((0.5, 0.5, 0.3))
    path = tmp_path / "tank.stl"
    mesh.export(path)
    phi = initial_phi((N, N, N), O, DX, up_axis=2, meshes=[path])
    exact = box_sdf((N, N, N), O, DX, (0.35, 0.3, 0.2), (0.65, 0.7, 0.4))
    np.testing.assert_array_equal(phi < 0, exact < 0)
    assert np.abs(phi - exact)[np.abs(exact) < 2 * DX].max() < 0.1 * DX
    assert np.isfinite(phi).all() and np.abs(phi - exact).max() < 1.5 * DX  # first order far out


def test_open_meshes_are_rejected():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    mesh.update_faces(np.arange(len(mesh.faces)) > 0)
    with pytest.raises(ValueError):
        mesh_sdf(mesh, (8, 8, 8), O, 0.1)


def reference_carry(free, d0, cp0, n0, moved0):
    """One closest-point pass, cell by cell: a free cell beside a moved cell takes the nearest patch of
    its moved neighbours (26 and itself, in C order; only a strictly nearer one replaces the cell's)."""
    d1, cp1, n1 = d0.copy(), cp0.copy(), n0.copy()
    moved1 = np.zeros(d0.shape, bool)
    for i, j, k in np.argwhere(free):
        best, src, offered = d0[i, j, k], (i, j, k), False
        for a in range(max(i - 1, 0), min(i + 2, d0.shape[0])):
            for b in range(max(j - 1, 0), min(j + 2, d0.shape[1])):
                for c in range(max(k - 1, 0), min(k + 2, d0.shape[2])):
                    if not moved0[a, b, c]:
                        continue
                    offered = True
                    if d0[a, b, c] == np.inf:
                        continue
                    r = _patch_distance(i, j, k, *cp0[:, a, b, c], *n0[:, a, b, c])
                    if r < best:
                        best, src = r, (a, b, c)
        if offered:
            d1[i, j, k] = best
            cp1[(slice(None),) + (i, j, k)] = cp0[(slice(None),) + src]
            n1[(slice(None),) + (i, j, k)] = n0[(slice(None),) + src]
            moved1[i, j, k] = src != (i, j, k)
    return d1, cp1, n1, moved1


def test_closest_point_pass_matches_a_cell_by_cell_reference():
    """redistancing._carry_rows (one offset at a time along each row, vectorised) takes, bit for bit, the
    patch a cell-by-cell pass over the 27 neighbours takes, ties and unreached cells included."""
    rng = np.random.default_rng(7)
    shape = (7, 6, 9)
    for trial in range(4):
        d0 = rng.uniform(0.0, 4.0, shape)
        d0[rng.random(shape) < 0.3] = np.inf
        d0[rng.random(shape) < 0.1] = 1.5  # ties
        cp0 = np.stack(np.indices(shape)).astype(float) + rng.uniform(-1.5, 1.5, (3,) + shape)
        nrm = rng.standard_normal((3,) + shape)
        n0 = np.concatenate([nrm / np.linalg.norm(nrm, axis=0), rng.uniform(-0.25, 0.25, (1,) + shape)])
        moved0 = rng.random(shape) < (0.15 if trial < 2 else 0.6)
        free = rng.random(shape) < 0.8
        # exact ties: cells holding a moved neighbour's patch at exactly its distance keep their own
        for i, j, k in np.argwhere(rng.random(shape) < 0.2):
            a, b, c = (min(max(v + int(rng.integers(-1, 2)), 0), n - 1) for v, n in zip((i, j, k), shape))
            if (a, b, c) != (i, j, k) and moved0[a, b, c] and d0[a, b, c] < np.inf:
                cp0[:, i, j, k], n0[:, i, j, k] = cp0[:, a, b, c], n0[:, a, b, c]
                d0[i, j, k] = _patch_distance(i, j, k, *cp0[:, a, b, c], *n0[:, a, b, c])
        want = reference_carry(free, d0, cp0, n0, moved0)
        got = [d0.copy(), cp0.copy(), n0.copy(), np.zeros(shape, np.bool_)]
        rows = mask_rows(dilate_cells(moved0, 1) & free)
        _carry_rows(rows, free, d0, cp0, n0, moved0, *got)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


def test_initial_phi_of_a_union_with_no_surface_inside_the_grid_stays_finite():
    """Water above every cell centre (the fill's surface in the top half-cell) and a sphere inside it:
    redistancing finds no surface to measure from, and the shapes' own distances stand."""
    from bubblebatch.water.levelset import initial_phi

    dx = 0.01
    phi = initial_phi((3, 15, 10), (0.0, 0.0, 0.0), dx, 1, fill_level=0.148,
                      spheres=[((0.015, 0.07, 0.05), 0.006)])
    assert np.isfinite(phi).all() and (phi < 0).all()
    assert phi.max() == pytest.approx(0.145 - 0.148)


@pytest.mark.parametrize("slope_reach", [
    pytest.param(0, marks=pytest.mark.xfail(strict=True, reason=(
        "open: the particle level set's rule, each surface cell rescaled by its own slope, moves the crossings "
        "of a sheet one or two cells thick into the air (+33 % here; +46 % of V0 over Enright's test at 64³). "
        "The plain level set's mean slope gives +0.2 %; on the particle level set (PLSParams.slope_reach) it "
        "takes Enright's test at 100³ from 1.040 to 0.981 V0 but at 64³ from 1.001 to 0.845, and Zalesak's "
        "slot (tests/water/test_pls.py) from 97 to 109 misclassified cells"))),
    SLOPE_REACH])
def test_redistancing_a_stretched_sheet_does_not_move_its_surface(slope_reach):
    """Enright's deformation field (bench/bench_enright.py) stretches a sphere of radius 0.15 into a
    sheet one or two cells thick at 32³; over the first half period (BFECC, then redistancing, each
    step) the redistancings together should change the volume by under 1 % (measured with the plain
    level set's mean slope, SLOPE_REACH: +0.2 %; with each cell's own, slope_reach 0: +33 %)."""
    from bench.bench_enright import CENTRE, PERIOD, RADIUS, enright_mac

    n, steps = 32, 96
    h, dt = 1.0 / n, PERIOD / steps
    u, v, w = enright_mac(n)
    phi = redistance(sphere_sdf((n, n, n), O, h, CENTRE, RADIUS), h, width=5 * h)
    moved = 0.0
    for step in range(steps // 2):
        tr = np.cos(np.pi * (step + 0.5) * dt / PERIOD)  # the field's time factor at the midpoint
        phi = advect_scalar(phi, tr * u, tr * v, tr * w, O, h, dt, "bfecc")
        before = water_volume(phi, h)
        phi = redistance(phi, h, width=5 * h, slope_reach=slope_reach)
        moved += water_volume(phi, h) / before - 1.0
    assert abs(moved) < 0.01
