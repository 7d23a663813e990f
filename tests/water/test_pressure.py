"""The free-surface pressure projection: the ghost-fluid operator against a scipy.sparse matrix, the
multigrid pieces against plain NumPy, and the solvers against a direct solve."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from bubblebatch.jit import set_threads
from bubblebatch.water import multigrid as MG
from bubblebatch.water import pressure as P
from bubblebatch.water.grid import divergence


def wavy_tank(n, fill=0.55, amp=0.12, shape=None):
    """φ (m) of a unit-wide box of n cells per side filled to ``fill`` with a wavy surface; y up."""
    shape = shape or (n, n, n)
    dx = 1.0 / n
    x, y, z = np.meshgrid(*[(np.arange(m) + 0.5) * dx for m in shape], indexing="ij")
    return y - (fill + amp * np.sin(2 * np.pi * x) * np.cos(np.pi * z)), dx


def random_mac(shape, seed):
    rng = np.random.default_rng(seed)
    nx, ny, nz = shape
    return (rng.standard_normal((nx + 1, ny, nz)), rng.standard_normal((nx, ny + 1, nz)),
            rng.standard_normal((nx, ny, nz + 1)))


def reference_matrix(phi, dx, open_top=True, up=1, solid=None, theta_min=0.01):
    """The obvious assembly of eqs. (2)-(3): a CSR matrix over the water cells and their flat indices."""
    shape = phi.shape
    solid = np.zeros(shape, bool) if solid is None else solid
    water = (phi < 0) & ~solid
    idx = -np.ones(shape, int)
    cells = np.argwhere(water)
    idx[tuple(cells.T)] = np.arange(len(cells))
    rows, cols, vals = [], [], []
    for n, c in enumerate(cells):
        d = 0.0
        for ax in range(3):
            for s in (-1, 1):
                nb = c.copy()
                nb[ax] += s
                if not (0 <= nb[ax] < shape[ax]):
                    if open_top and ax == up and s == 1:
                        th = phi[tuple(c)] / (phi[tuple(c)] - (phi[tuple(c)] + dx))
                        d += 1.0 / min(max(th, theta_min), 1.0)
                    continue
                t = tuple(nb)
                if solid[t]:
                    continue
                if water[t]:
                    d += 1.0
                    rows.append(n)
                    cols.append(idx[t])
                    vals.append(-1.0)
                else:
                    th = phi[tuple(c)] / (phi[tuple(c)] - phi[t])
                    d += 1.0 / min(max(th, theta_min), 1.0)
        rows.append(n)
        cols.append(n)
        vals.append(d)
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(cells), len(cells))), cells


def test_ghost_fluid_operator_matches_a_scipy_sparse_matrix():
    phi, dx = wavy_tank(12, shape=(12, 10, 9))
    solid = np.zeros(phi.shape, bool)
    solid[3:5, 0:3, 2:4] = True  # a collider block on the floor
    system = P.assemble(phi, dx, solid=solid)
    A, cells = reference_matrix(phi, dx, solid=solid)
    assert system.unknowns == len(cells)
    x = np.random.default_rng(0).standard_normal(len(cells))
    xp = system.zeros()
    xp[tuple((cells + 1).T)] = x
    y = system.matvec(xp)
    np.testing.assert_allclose(y[tuple((cells + 1).T)], A @ x, rtol=1e-13, atol=1e-13)
    assert np.all(y[system.fine.diag <= 0] == 0.0)
    # the operator is symmetric positive definite
    assert abs(A - A.T).max() == 0.0
    assert spla.eigsh(A, k=1, which="SA", return_eigenvectors=False)[0] > 0


def test_closed_lid_and_z_up_operator_matches_scipy():
    phi, dx = wavy_tank(10, shape=(9, 8, 10))
    phi = np.ascontiguousarray(np.transpose(phi, (0, 2, 1)))  # the wave now varies along z... up is z
    system = P.assemble(phi, dx, open_top=False, up_axis=2, theta_min=0.1)
    A, cells = reference_matrix(phi, dx, open_top=False, up=2, theta_min=0.1)
    x = np.random.default_rng(1).standard_normal(len(cells))
    xp = system.zeros()
    xp[tuple((cells + 1).T)] = x
    np.testing.assert_allclose(system.matvec(xp)[tuple((cells + 1).T)], A @ x, rtol=1e-13, atol=1e-13)


def test_ghost_theta_is_the_clamped_zero_crossing():
    assert P.ghost_theta(-0.3, 0.7, 0.01) == pytest.approx(0.3)
    assert P.ghost_theta(-1e-9, 1.0, 0.05) == 0.05
    assert P.ghost_theta(-1.0, 0.0, 0.01) == 1.0
    assert P.ghost_theta(-1.0, np.nan, 0.01) == 0.01


def reference_coarse_labels(fine_labels):
    """McAdams et al. 2010: air if any child is air, else water if any child is, else solid."""
    n = np.array(fine_labels.shape)
    nc = -(-n // 2)
    out = np.full(tuple(nc), P.SOLID, np.int8)
    for I, J, K in np.ndindex(*nc):
        ch = fine_labels[2 * I:2 * I + 2, 2 * J:2 * J + 2, 2 * K:2 * K + 2]
        out[I, J, K] = P.AIR if (ch == P.AIR).any() else (P.WATER if (ch == P.WATER).any() else P.SOLID)
    return out


def test_coarse_levels_follow_the_dirichlet_first_rule_on_odd_sizes():
    phi, dx = wavy_tank(11, shape=(11, 9, 7))
    system = P.assemble(phi, dx)
    for fine, coarse in zip(system.levels[:-1], system.levels[1:]):
        want = reference_coarse_labels(fine.label[1:-2, 1:-2, 1:-2])
        np.testing.assert_array_equal(coarse.label[1:-2, 1:-2, 1:-2], want)
        # the rediscretised diagonal counts the non-solid neighbours of a water cell
        lab = coarse.label
        nonsolid = (lab != P.SOLID).astype(float)
        cnt = sum(np.roll(nonsolid, s, axis=a) for a in range(3) for s in (-1, 1))
        want_d = np.where(lab == P.WATER, cnt, 0.0)[1:-2, 1:-2, 1:-2]
        np.testing.assert_array_equal(coarse.diag[1:-2, 1:-2, 1:-2], want_d)


def prolongation_matrix(nf, nc):
    """1D trilinear prolongation: fine i gets 3/4 of its parent i//2 and 1/4 of the other neighbour."""
    Pm = np.zeros((nf, nc))
    for i in range(nf):
        a = i // 2
        b = a - 1 if i % 2 == 0 else a + 1
        Pm[i, a] += 0.75
        if 0 <= b < nc:
            Pm[i, b] += 0.25
    return Pm


def test_restriction_is_half_the_transpose_of_trilinear_prolongation():
    phi, dx = wavy_tank(9, shape=(9, 8, 7), fill=0.7)
    system = P.assemble(phi, dx)
    f, c = system.levels[0], system.levels[1]
    rng = np.random.default_rng(2)
    nf, nc = f.shape, c.shape
    Px, Py, Pz = (prolongation_matrix(a, b) for a, b in zip(nf, nc))
    fine_w = f.diag[1:-2, 1:-2, 1:-2] > 0
    coarse_w = c.diag[1:-2, 1:-2, 1:-2] > 0
    r = np.where(fine_w, rng.standard_normal(nf), 0.0)
    xc = np.where(coarse_w, rng.standard_normal(nc), 0.0)
    # reference: P = Px ⊗ Py ⊗ Pz, masked to water on both sides
    want_p = np.einsum("ia,jb,kc,abc->ijk", Px, Py, Pz, xc) * fine_w
    want_r = 0.5 * np.einsum("ia,jb,kc,ijk->abc", Px, Py, Pz, r) * coarse_w
    xf = system.zeros()
    MG._prolong_add(f.rows, f.diag, np.pad(xc, ((1, 2),) * 3), xf)
    np.testing.assert_allclose(xf[1:-2, 1:-2, 1:-2], want_p, rtol=0, atol=1e-14)
    bc = np.zeros(c.label.shape)
    MG._restrict(c.rows, c.diag, np.pad(r, ((1, 2),) * 3), bc)
    np.testing.assert_allclose(bc[1:-2, 1:-2, 1:-2], want_r, rtol=0, atol=1e-14)


def test_red_black_sweep_matches_a_numpy_gauss_seidel():
    phi, dx = wavy_tank(8)
    system = P.assemble(phi, dx)
    f = system.fine
    rng = np.random.default_rng(3)
    wet = f.diag > 0
    b = np.where(wet, rng.standard_normal(wet.shape), 0.0)
    x = np.where(wet, rng.standard_normal(wet.shape), 0.0)
    want = x.copy()
    ii, jj, kk = np.indices(wet.shape)
    for color in (0, 1):
        m = wet & ((ii + jj + kk) % 2 == color)
        nb = sum(np.roll(want, s, axis=a) for a in range(3) for s in (-1, 1))
        want[m] = (b[m] + nb[m]) / f.diag[m]
        MG._rbgs(f.rows, f.diag, x, b, color, MG.NO_SUM)
    np.testing.assert_allclose(x, want, rtol=1e-14, atol=1e-14)


def test_vcycle_is_a_symmetric_positive_definite_preconditioner():
    phi, dx = wavy_tank(16)
    system = P.assemble(phi, dx)
    vc = MG.VCycle(system)
    rng = np.random.default_rng(4)
    wet = system.fine.diag > 0
    r1, r2 = (np.where(wet, rng.standard_normal(wet.shape), 0.0) for _ in range(2))
    z1, z2 = system.zeros(), system.zeros()
    vc(r1, z1)
    vc(r2, z2)
    a, b = np.vdot(z1, r2), np.vdot(r1, z2)
    assert abs(a - b) <= 1e-12 * abs(a)
    assert np.vdot(z1, r1) > 0 and np.vdot(z2, r2) > 0


@pytest.mark.parametrize("method", P.METHODS)
def test_each_solver_agrees_with_a_direct_sparse_solve(method):
    phi, dx = wavy_tank(14)
    system = P.assemble(phi, dx)
    b = P.rhs(system, *random_mac(phi.shape, 5), )
    x, info = P.solve(system, b, method=method, tolerance=1e-10, max_iterations=2000)
    assert info.converged and info.residual <= 1e-10
    A, cells = reference_matrix(phi, dx)
    want = spla.spsolve(A.tocsc(), b[tuple((cells + 1).T)])
    got = x[tuple((cells + 1).T)]
    assert np.abs(got - want).max() <= 1e-8 * np.abs(want).max()


def test_mgpcg_iterations_barely_grow_from_32_to_64_cells_and_match_plain_cg():
    its = {}
    for n in (32, 64):
        phi, dx = wavy_tank(n)
        system = P.assemble(phi, dx)
        b = P.rhs(system, *random_mac(phi.shape, 6))
        x, info = P.solve(system, b, method="mgpcg", tolerance=1e-6)
        assert info.converged
        its[n] = info.iterations
        if n == 32:
            x_cg, info_cg = P.solve(system, b, method="cg", tolerance=1e-10, max_iterations=5000)
            assert info_cg.converged
            # the error of a 1e-6 residual solve, measured as a residual of the reference
            r = system.matvec(x - x_cg)
            assert np.abs(r).max() <= 1.1e-6 * np.abs(b).max()
            assert info.iterations < info_cg.iterations / 10
    assert its[64] <= 1.3 * its[32], its
    assert its[64] <= 15, its


def test_projection_leaves_no_divergence_in_the_water():
    phi, dx = wavy_tank(24, shape=(24, 20, 16))
    u, v, w = random_mac(phi.shape, 7)
    water = phi < 0
    before = np.abs(divergence(u, v, w, dx)[water]).max()
    res = P.project(u, v, w, phi, dx, dt=0.01, density=1000.0, tolerance=1e-6)
    assert res.info.converged
    after = np.abs(divergence(u, v, w, dx)[water]).max()
    assert after <= 1e-6 * before
    # walls: zero normal velocity on the faces of water cells
    assert np.all(u[0][water[0]] == 0) and np.all(u[-1][water[-1]] == 0)
    assert np.all(v[:, 0][water[:, 0]] == 0)
    assert np.all(w[:, :, 0][water[:, :, 0]] == 0) and np.all(w[:, :, -1][water[:, :, -1]] == 0)


def test_static_collider_faces_get_zero_normal_velocity():
    phi, dx = wavy_tank(16)
    solid = np.zeros(phi.shape, bool)
    solid[6:9, 2:6, 5:10] = True
    u, v, w = random_mac(phi.shape, 8)
    res = P.project(u, v, w, phi, dx, 0.01, 1000.0, solid=solid)
    water = (phi < 0) & ~solid
    assert res.info.converged
    # faces between the collider and water
    assert np.all(u[6, 2:6, 5:10][water[5, 2:6, 5:10]] == 0) and np.all(u[9, 2:6, 5:10][water[9, 2:6, 5:10]] == 0)
    assert np.all(v[6:9, 6, 5:10][water[6:9, 6, 5:10]] == 0)
    div = divergence(u, v, w, dx)[water]
    assert np.abs(div).max() < 1e-5 * np.sqrt(3) * 2 / dx


def test_a_divergence_source_gives_that_divergence_in_every_water_cell():
    """The volume control's source: ∇·u = c in the water cells instead of 0 (next to a solid too)."""
    phi, dx = wavy_tank(16)
    solid = np.zeros(phi.shape, bool)
    solid[6:9, 2:6, 5:10] = True
    u, v, w = random_mac(phi.shape, 8)
    c = 0.3
    res = P.project(u, v, w, phi, dx, 0.01, 1000.0, solid=solid, tolerance=1e-10, divergence=c)
    assert res.info.converged
    div = divergence(u, v, w, dx)[(phi < 0) & ~solid]
    assert np.abs(div - c).max() < 1e-8 * np.sqrt(3) * 2 / dx


def test_hydrostatic_pressure_is_exact_and_the_water_stays_at_rest():
    # a flat surface between cell centres: the ghost-fluid Dirichlet condition is second order, and a
    # linear pressure is reproduced exactly (Gibou et al. 2002)
    n, dx, g, rho, dt = 16, 0.01, 9.81, 998.2, 0.005
    level = 0.0937
    y = (np.arange(n) + 0.5) * dx
    phi = np.broadcast_to((y - level)[None, :, None], (n, n, n)).copy()
    u, v, w = np.zeros((n + 1, n, n)), np.zeros((n, n + 1, n)), np.zeros((n, n, n + 1))
    res = P.project(u, v, w, phi, dx, dt, rho, gravity=g, tolerance=1e-12, max_iterations=100)
    water = phi < 0
    want = rho * g * (level - np.broadcast_to(y[None, :, None], phi.shape))
    np.testing.assert_allclose(res.pressure[water], want[water], rtol=1e-9)
    assert max(np.abs(q).max() for q in (u, w)) < 1e-12
    assert np.abs(v[:, 1:10]).max() < 1e-10  # faces of the water cells


def test_solutions_do_not_depend_on_the_thread_count():
    phi, dx = wavy_tank(20)
    system = P.assemble(phi, dx)
    b = P.rhs(system, *random_mac(phi.shape, 9))
    before = set_threads(None)
    try:
        set_threads(1)
        x1, i1 = P.solve(system, b)
        set_threads(2)
        x2, i2 = P.solve(system, b)
    finally:
        set_threads(before)
    assert i1.iterations == i2.iterations
    assert np.array_equal(x1, x2)


def test_no_water_and_zero_rhs_return_at_once():
    phi = np.ones((8, 8, 8))
    system = P.assemble(phi, 0.1)
    x, info = P.solve(system, system.zeros())
    assert info.iterations == 0 and info.converged and not x.any()
    phi, dx = wavy_tank(8)
    system = P.assemble(phi, dx)
    x, info = P.solve(system, system.zeros())
    assert info.iterations == 0 and info.converged
    with pytest.raises(ValueError):
        P.solve(system, system.zeros(), method="sor")


def test_serial_and_threaded_builds_give_the_same_bits():
    phi, dx = wavy_tank(20)
    system = P.assemble(phi, dx)
    b = P.rhs(system, *random_mac(phi.shape, 10))
    xs = []
    for par in (False, True):
        for lev in system.levels:
            lev.par = lev.band_par = par
        xs.append(P.solve(system, b)[0])
    assert np.array_equal(xs[0], xs[1])
    # each build caches under its own name: Numba's disk cache does not key on the compile options
    assert MG._rbgs.serial.py_func.__qualname__ != MG._rbgs.parallel.py_func.__qualname__
    assert MG._rbgs.serial.targetoptions.get("parallel") is not True
    assert MG._rbgs.parallel.targetoptions.get("parallel") is True


def test_a_first_guess_keeps_the_stopping_test_and_saves_iterations():
    phi, dx = wavy_tank(32)
    system = P.assemble(phi, dx)
    b = P.rhs(system, *random_mac(phi.shape, 8))
    water = system.fine.diag > 0.0
    x_ref, _ = P.solve(system, b, tolerance=1e-12, max_iterations=500)
    # the answer itself needs no iteration
    x, info = P.solve(system, b, tolerance=1e-6, x0=x_ref)
    assert info.converged and info.iterations == 0
    np.testing.assert_array_equal(x, x_ref)
    # a guess 1 % off (as the last substep's pressure is) meets the same test in fewer iterations
    rng = np.random.default_rng(9)
    guess = x_ref * (1.0 + 0.01 * rng.standard_normal(x_ref.shape))
    _, cold = P.solve(system, b, tolerance=1e-6)
    x, warm = P.solve(system, b, tolerance=1e-6, x0=guess)
    assert warm.converged and cold.converged
    assert warm.iterations < cold.iterations
    r = (b - system.matvec(x))[water]
    assert np.abs(r).max() <= 1e-6 * np.abs(b).max()


def test_a_kept_scratch_gives_the_same_bits_and_is_left_all_zero():
    # one scratch through projections of different water (a high tank, then a low one, whose rows miss
    # cells the first wrote) and every method, with BFECC advections between them: the same bits as
    # new vectors, and zeros left behind
    from bubblebatch.water.advect import advect_scalar
    from bubblebatch.water.scratch import SHARED_ZEROS, Scratch

    scratch = Scratch()
    rng = np.random.default_rng(11)
    for fill, amp, method in ((0.7, 0.1, "mgpcg"), (0.3, 0.15, "mgpcg"), (0.5, 0.05, "jacobi"), (0.4, 0.1, "cg")):
        phi, dx = wavy_tank(18, fill=fill, amp=amp)
        guess = rng.standard_normal(phi.shape)
        outs = []
        for sc in (None, scratch):
            u, v, w = random_mac(phi.shape, 12)
            res = P.project(u, v, w, phi, dx, 0.01, 1000.0, gravity=9.81, guess=guess, method=method,
                            tolerance=1e-9, max_iterations=2000, scratch=sc)
            outs.append((u, v, w, res.x, res.info.iterations))
        assert outs[0][4] == outs[1][4] > 0
        assert all(np.array_equal(a, b) for a, b in zip(outs[0][:4], outs[1][:4]))
        names = set(scratch._flat)
        assert {"pressure_b", "pressure_x0", *SHARED_ZEROS, "pressure_q", "pressure_p"} <= names
        zero_kept = [n for n in names if not n.startswith("bfecc_trace_")]  # BFECC's traces: empty views
        assert all(not scratch._flat[n].any() for n in zero_kept)
        # BFECC shares two of the buffers (scratch.SHARED_ZEROS) between the projections
        got = advect_scalar(phi, u, v, w, (0.0, 0.0, 0.0), dx, 0.01, "bfecc", scratch=scratch)
        np.testing.assert_array_equal(got, advect_scalar(phi, u, v, w, (0.0, 0.0, 0.0), dx, 0.01, "bfecc"))
        assert all(not scratch._flat[n].any() for n in zero_kept)
    assert any(n.startswith("pressure_mg") for n in names)
