"""Redistancing the water level set φ: the signed distance with φ's zero crossing.

φ is cell-centred (see ``sampling``), a signed distance in metres, negative inside the water.

Redistancing keeps the cells at the surface and recomputes everything else from them:
  1. a cell with any of its 26 neighbours of the other sign (the corners of the cubes the zero level
     set crosses) gets the sub-cell distance of Russo & Smereka (2000, "A remark on computing distance
     functions", JCP 163), d = |φ| / |∇φ| with central differences (their one-sided maximum only where
     the central differences collapse at a kink), the closest point x - d ∇φ/|∇φ| and the normal
     there. Exact for a plane, invariant to rescaling φ, second order on curved surfaces. Where
     | |∇φ| - 1 | <= KEEP_TOL the cell is already a distance and keeps its value exactly, so that
     redistancing a redistanced field does not move the surface again (the gradient reads neighbours
     that were themselves recomputed). On a curved surface the stencil reads |∇φ| of an exact distance
     off 1 by up to about Σ_a (∂²φ/∂a²)² (cells), so the tolerance grows to KEEP_CURV times that, up
     to KEEP_CURV_MAX (the curvature KMAX that a patch resolves; beyond it a kink, whose cells are
     rescaled);
  2. out to NEAR_CELLS cells (or the narrow band), closest points are passed between neighbours
     (Tsai 2002, "Rapid and accurate computation of the distance function using grids", JCP 178),
     each standing for a small tangent-plane patch, by Jacobi passes (parallel, thread-count
     independent);
  3. beyond that (only without a narrow band), first-order fast sweeping (Zhao 2005, Math. Comp. 74;
     the update of ``geometry.eikonal``).
Chosen over PDE reinitialisation with the Russo-Smereka fix: no pseudo time step, the cost is a few
passes over the band whatever its width, and the surface cannot drift over pseudo-time iterations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange
from scipy.ndimage import uniform_filter

from bubblebatch.jit import kernel

from ..geometry.eikonal import godunov_update
from .grid import crossing_box, dilate_cells, mask_rows
from .scratch import check_out

NEAR_CELLS = 4  # closest points are carried this many cells (Chebyshev) out from the interface
KMAX = 0.25  # largest curvature (1/cells) a closest point's patch is given
# interface cells with | |∇φ| - 1 | <= max(KEEP_TOL, min(KEEP_CURV Σ_a (∂²φ/∂a²)², KEEP_CURV_MAX)) (∂²φ/∂a²
# in 1/cells) are already distances, kept as they are: the curvature term is the slope's own error on an
# exact distance, up to the largest curvature a patch resolves
KEEP_TOL = 0.05
KEEP_CURV = 1.0
KEEP_CURV_MAX = 2.0 * KMAX**2
DISC = 0.5  # radius (cells) of the tangent-plane patch that each closest point stands for
# the plain level set rescales an interface cell by the mean slope of the interface cells within this
# many cells (Chebyshev), not by its own: on a sheet one or two cells thick the cells either side of a
# crossing read different slopes, and rescaling each by its own moves the crossing into the air
SLOPE_REACH = 2


# ---------------------------------------------------------------------------------------------------
# Redistancing: frozen sub-cell interface, closest points near it, fast sweeping beyond
# ---------------------------------------------------------------------------------------------------


@kernel(inline=True)
def _diff(pm, p, pp, has_m, has_p):
    """Along one axis: the central difference (signed, for the normal), the squared slope (for |∇φ|),
    and the larger one-sided difference (signed, the normal's fallback). The squared slope is the mean
    square of the two one-sided differences where they agree (the central difference squared to
    O(dx² κ²)) and the larger one's square where they do not (a kink or a thin sheet between the
    samples, where the central difference collapses): Russo & Smereka's (2000, §2) one-sided maximum,
    their guard against inflating |φ| there, kept to where it is needed since it is biased by O(dx κ)
    on smooth surfaces."""
    f = pp - p if has_p else 0.0
    b = p - pm if has_m else 0.0
    if has_m and has_p:
        c = 0.5 * (f + b)
        if abs(f - b) > 0.5 * max(abs(f), abs(b)):
            r2 = max(f * f, b * b)  # a kink between the samples: the steeper side is the slope
        else:
            r2 = 0.5 * (f * f + b * b)
    elif has_p:
        c = f
        r2 = f * f
    elif has_m:
        c = b
        r2 = b * b
    else:
        c = 0.0
        r2 = 0.0
    m = f if abs(f) >= abs(b) else b
    return c, r2, m


@kernel(inline=True)
def _sphere_curvature(phi, i, j, k):
    """Half the mean-curvature sum div(∇φ/|∇φ|) at an interior cell, in 1/cells, clamped to
    [-KMAX, KMAX]: the curvature of the osculating sphere the closest point stands for."""
    fx = 0.5 * (phi[i + 1, j, k] - phi[i - 1, j, k])
    fy = 0.5 * (phi[i, j + 1, k] - phi[i, j - 1, k])
    fz = 0.5 * (phi[i, j, k + 1] - phi[i, j, k - 1])
    g2 = fx * fx + fy * fy + fz * fz
    if g2 == 0.0:
        return 0.0
    p2 = 2.0 * phi[i, j, k]
    fxx = phi[i + 1, j, k] - p2 + phi[i - 1, j, k]
    fyy = phi[i, j + 1, k] - p2 + phi[i, j - 1, k]
    fzz = phi[i, j, k + 1] - p2 + phi[i, j, k - 1]
    fxy = 0.25 * (phi[i + 1, j + 1, k] - phi[i + 1, j - 1, k] - phi[i - 1, j + 1, k] + phi[i - 1, j - 1, k])
    fxz = 0.25 * (phi[i + 1, j, k + 1] - phi[i + 1, j, k - 1] - phi[i - 1, j, k + 1] + phi[i - 1, j, k - 1])
    fyz = 0.25 * (phi[i, j + 1, k + 1] - phi[i, j + 1, k - 1] - phi[i, j - 1, k + 1] + phi[i, j - 1, k - 1])
    num = (
        fxx * (fy * fy + fz * fz) + fyy * (fx * fx + fz * fz) + fzz * (fx * fx + fy * fy)
        - 2.0 * (fx * fy * fxy + fx * fz * fxz + fy * fz * fyz)
    )  # fmt: skip
    kappa = 0.5 * num / (g2 * math.sqrt(g2))
    return min(max(kappa, -KMAX), KMAX)


def _beside_other_sign(phi: np.ndarray) -> np.ndarray:
    """Boolean: the cells of value p != 0 with any of their 26 neighbours of the other sign or 0, by two
    one-cell dilations of the sign masks (branch-free passes, rather than a 26-neighbour test per cell)."""
    return (dilate_cells(phi <= 0.0, 1) & (phi > 0.0)) | (dilate_cells(phi >= 0.0, 1) & (phi < 0.0))


def _interface_points(phi, h, tol, slope_reach, d, cp, nrm, d2, cp2, nrm2):
    """The interface cells' sub-cell distances and closest points into both buffers: see
    ``_surface_points``; with ``slope_reach`` > 0 each cell's slope and allowance are the means of the
    interface cells' within that many cells (``_surface_slopes``, ``_box_mean_of_positive``)."""
    beside = _beside_other_sign(phi)
    if slope_reach == 0:
        _surface_points(phi, beside, _NO_GRID, _NO_GRID, h, tol, d, cp, nrm, d2, cp2, nrm2)
        return
    g, allowance = np.empty(phi.shape), np.empty(phi.shape)
    _surface_slopes(phi, beside, h, tol, g, allowance)
    gbar = _box_mean_of_positive(g, slope_reach)
    abar = _box_mean_of_positive(allowance, slope_reach) if tol > 0.0 else gbar  # not read with tol 0
    _surface_points(phi, beside, gbar, abar, h, tol, d, cp, nrm, d2, cp2, nrm2)


_NO_GRID = np.zeros((0, 0, 0))


@kernel
def _slope_and_normal(phi, i, j, k):
    """At cell (i, j, k): the slope g = |∇φ| h (Russo & Smereka's differences, ``_diff``), the gradient
    (cx, cy, cz) of central differences (one-sided where they cancel at a perfect kink) and its length
    cn, and s2 = Σ_a (∂²φ/∂a²)² h^4 (0 along an axis at a wall); g = 0 where φ is flat around a corner
    crossing."""
    nx, ny, nz = phi.shape
    p = phi[i, j, k]
    hm = i > 0
    hp = i < nx - 1
    pm = phi[i - 1, j, k] if hm else p
    pp = phi[i + 1, j, k] if hp else p
    cx, rx, mx = _diff(pm, p, pp, hm, hp)
    s2 = (pp - 2.0 * p + pm) ** 2 if hm and hp else 0.0  # squared second differences, 0 at a wall
    hm = j > 0
    hp = j < ny - 1
    pm = phi[i, j - 1, k] if hm else p
    pp = phi[i, j + 1, k] if hp else p
    cy, ry, my = _diff(pm, p, pp, hm, hp)
    s2 += (pp - 2.0 * p + pm) ** 2 if hm and hp else 0.0
    hm = k > 0
    hp = k < nz - 1
    pm = phi[i, j, k - 1] if hm else p
    pp = phi[i, j, k + 1] if hp else p
    cz, rz, mz = _diff(pm, p, pp, hm, hp)
    s2 += (pp - 2.0 * p + pm) ** 2 if hm and hp else 0.0
    g = math.sqrt(rx + ry + rz)  # |∇φ| h
    if g == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, s2
    c2 = cx * cx + cy * cy + cz * cz
    if c2 < 1e-6 * g * g:
        cx, cy, cz = mx, my, mz  # a perfect kink: the normal from one-sided differences
        c2 = cx * cx + cy * cy + cz * cz
    return g, cx, cy, cz, math.sqrt(c2), s2


@kernel(inline=True)
def _allowance(tol, s2, h):
    """How far |∇φ| may be from 1 and a cell still count as a distance: ``tol``, or what the stencil itself
    reads off an exact distance at this curvature (KEEP_CURV Σ (∂²φ/∂a²)², cells), up to the curvature
    KMAX that a patch resolves (beyond: a kink, not a curved distance)."""
    return max(tol, min(KEEP_CURV * s2 / (h * h), KEEP_CURV_MAX))


@kernel(parallel=True)
def _surface_slopes(phi, beside, h, tol, g, allowance):
    """At the interface cells (``beside``, φ != 0): the slope g = |∇φ| h and the ``_allowance`` (where
    ``tol`` > 0); both 0 elsewhere, and g = 0 where φ is flat around a corner crossing."""
    nx, ny, nz = phi.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                g[i, j, k] = 0.0
                allowance[i, j, k] = 0.0
                if phi[i, j, k] == 0.0 or not beside[i, j, k]:
                    continue
                slope, _, _, _, _, s2 = _slope_and_normal(phi, i, j, k)
                g[i, j, k] = slope
                if slope > 0.0 and tol > 0.0:
                    allowance[i, j, k] = _allowance(tol, s2, h)


def _box_mean_of_positive(g: np.ndarray, r: int) -> np.ndarray:
    """The mean of the positive values of ``g`` over the (2r + 1)³ cube around each cell (those inside the
    grid; 0 where it holds none): the cube means of the values and of their count (scipy's separable
    uniform filter, zeros outside), divided."""
    size = 2 * r + 1
    pos = g > 0.0
    total = uniform_filter(np.where(pos, g, 0.0), size, mode="constant")
    count = uniform_filter(pos.astype(np.float64), size, mode="constant")
    # a count's mean is a multiple of 1/size³ (the filter's running sums may leave round-off where it is 0)
    return np.divide(total, count, out=np.zeros_like(total), where=count > 0.5 / size**3)


@kernel(parallel=True)
def _surface_points(phi, beside, gbar, abar, h, tol, d, cp, nrm, d2, cp2, nrm2):
    """Cells with any of their 26 neighbours of the other sign or 0 (``beside``) get d = |φ| / |∇φ| (in
    cells; the sub-cell fix of Russo & Smereka 2000), or d = |φ| unchanged where |∇φ| is within ``tol``
    of 1 or within the curvature's ``_allowance`` (none if ``tol`` is 0): already a distance, which
    redistancing again must not move. With the slopes averaged around each cell (``gbar``, and the
    allowances ``abar``; empty for the cell's own) the rule is continuous instead:
        d = |φ| / (1 + e),   e = sign(x) min(|x|, 2 max(|x| - a, 0)),   x = ḡ / h - 1,
    kept within the allowance a, rescaled to the mean slope beyond twice it (e = x where ``tol`` is 0),
    so that the cells on both sides of a crossing scale alike and it stays where it was. Such a cell also gets
    the closest point cp = x - d n (index space; cp[e] its coordinate e) and the unit normal
    n = ∇φ / |∇φ| (nrm[:3]; nrm[3] the curvature of its patch); all other cells get d = +inf (and cp,
    nrm are left as they were: nothing reads them where d is inf). Written to both (d, cp, nrm) and
    (d2, cp2, nrm2), the two buffers of the closest-point passes."""
    nx, ny, nz = phi.shape
    mean = gbar.shape[0] == nx
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                p = phi[i, j, k]
                d[i, j, k] = np.inf
                d2[i, j, k] = np.inf
                if p == 0.0:
                    d[i, j, k] = 0.0
                    d2[i, j, k] = 0.0
                    cp[0, i, j, k] = cp2[0, i, j, k] = i
                    cp[1, i, j, k] = cp2[1, i, j, k] = j
                    cp[2, i, j, k] = cp2[2, i, j, k] = k
                    for e in range(4):
                        nrm[e, i, j, k] = nrm2[e, i, j, k] = 0.0
                    continue
                if not beside[i, j, k]:
                    continue
                g, cx, cy, cz, cn, s2 = _slope_and_normal(phi, i, j, k)
                if g == 0.0:
                    continue  # flat around a corner crossing: left to the propagation
                if mean:
                    x = gbar[i, j, k] / h - 1.0
                    a = abar[i, j, k] if tol > 0.0 else -1.0
                    e = x if a < 0.0 else math.copysign(min(abs(x), 2.0 * max(abs(x) - a, 0.0)), x)
                    dist = abs(p) / h / (1.0 + e)
                else:
                    keep = tol > 0.0 and abs(g - h) <= _allowance(tol, s2, h) * h
                    dist = abs(p) / h if keep else abs(p) / g
                sd = dist if p > 0.0 else -dist
                kap = 0.0
                if 0 < i < nx - 1 and 0 < j < ny - 1 and 0 < k < nz - 1:
                    kap = _sphere_curvature(phi, i, j, k)
                d[i, j, k] = d2[i, j, k] = dist
                cp[0, i, j, k] = cp2[0, i, j, k] = i - sd * cx / cn
                cp[1, i, j, k] = cp2[1, i, j, k] = j - sd * cy / cn
                cp[2, i, j, k] = cp2[2, i, j, k] = k - sd * cz / cn
                nrm[0, i, j, k] = nrm2[0, i, j, k] = cx / cn
                nrm[1, i, j, k] = nrm2[1, i, j, k] = cy / cn
                nrm[2, i, j, k] = nrm2[2, i, j, k] = cz / cn
                nrm[3, i, j, k] = nrm2[3, i, j, k] = kap


@kernel(inline=True)
def _patch_distance(i, j, k, qx, qy, qz, nx_, ny_, nz_, kap):
    """Distance from (i, j, k) to the surface patch at the closest point q: the cap of the osculating
    sphere of curvature ``kap`` through q with normal n (a plane for kap = 0) that lies within DISC
    cells of q tangentially; beyond the cap the tangential excess is added in quadrature, and a point
    past the sphere's centre gets its distance to q. Exact for spheres and planes; a bare closest
    point would be off by t²/(2d), a tangent plane by t²κ/2, biased towards the water on convex
    surfaces."""
    ex = i - qx
    ey = j - qy
    ez = k - qz
    nu = ex * nx_ + ey * ny_ + ez * nz_
    r2 = ex * ex + ey * ey + ez * ez
    t2 = max(r2 - nu * nu, 0.0)
    a = 1.0 + kap * nu  # > 0: on q's side of the sphere's centre
    rad = math.sqrt(kap * kap * t2 + a * a)
    # signed distance to the sphere |y - (q - n/kap)| = 1/kap, in a form that is smooth at kap = 0
    s = (kap * r2 + 2.0 * nu) / (rad + 1.0)
    tau = math.sqrt(t2) / rad  # tangential offset from q of the nearest point on the sphere
    on_cap = abs(s) if tau <= DISC else math.sqrt(s * s + (tau - DISC) ** 2)
    # selects, not returns: every branch is computed, so the callers' loops over k vectorise
    return math.sqrt(r2) if a <= 0.0 else on_cap


@kernel(parallel=True)
def _carry_rows(rows, free, d0, cp0, n0, moved0, d1, cp1, n1, moved1):
    """One Jacobi pass over the ``free`` cells of ``rows`` (i, j, k0, k1): each takes the nearest surface
    patch offered by its 26 neighbours (closest-point propagation, Tsai 2002). Reads (d0, cp0, n0),
    writes (d1, cp1, n1) at its own cell only, so the bits do not depend on the thread count.

    ``moved0`` marks the cells whose patch changed in the previous pass (the interface cells, before
    the first). A cell already holds the nearest of the patches its neighbours held before the
    previous pass, so only the neighbours that moved can offer a nearer one: the others are not
    taken (the result is the same, ties included, since only a strictly nearer patch replaces the
    cell's own). A cell with no moved neighbour keeps its value, which both buffers already hold (it
    did not move either), so nothing is written. ``moved1`` gets this pass's marks at the cells
    written; the caller clears it elsewhere.

    A row is measured one neighbour offset at a time, along k, in the order a cell would visit its
    neighbours (so the same patch wins, and the bits are those of a cell-by-cell pass), and
    branch-free, so the loops over k vectorise; a neighbour row with no moved cell is skipped whole.
    """
    nx, ny, nz = d0.shape
    for row in prange(rows.shape[0]):
        i, j, k0, k1 = rows[row, 0], rows[row, 1], rows[row, 2], rows[row, 3]
        m = k1 - k0
        best = np.empty(m)
        src = np.empty(m, np.int64)  # the winning neighbour, (da + 1) 9 + (db + 1) 3 + (dc + 1); 13: its own
        offered = np.zeros(m, np.bool_)  # a neighbour moved
        for q in range(m):
            best[q] = d0[i, j, k0 + q]
            src[q] = 13
        for a in range(max(i - 1, 0), min(i + 2, nx)):
            for b in range(max(j - 1, 0), min(j + 2, ny)):
                moved = False
                for c in range(max(k0 - 1, 0), min(k1 + 1, nz)):
                    moved |= moved0[a, b, c]
                if not moved:
                    continue
                for dc in range(-1, 2):
                    code = (a - i + 1) * 9 + (b - j + 1) * 3 + dc + 1
                    lo, hi = max(k0, -dc), min(k1, nz - dc)  # the cells k whose neighbour k + dc is inside
                    if hi <= lo:
                        continue
                    # views from index 0: indexed as cp0[0, a, b, k + dc] and best[k - k0], the loop kept
                    # a wrap-around select (for negative indices) in every address and did not vectorise
                    c0, c1, q0, q1 = lo + dc, hi + dc, lo - k0, hi - k0
                    qx, qy, qz = cp0[0, a, b, c0:c1], cp0[1, a, b, c0:c1], cp0[2, a, b, c0:c1]
                    ux, uy, uz, kap = n0[0, a, b, c0:c1], n0[1, a, b, c0:c1], n0[2, a, b, c0:c1], n0[3, a, b, c0:c1]
                    mv, dn = moved0[a, b, c0:c1], d0[a, b, c0:c1]
                    bq, sq, oq = best[q0:q1], src[q0:q1], offered[q0:q1]
                    for t in range(hi - lo):
                        r = _patch_distance(i, j, lo + t, qx[t], qy[t], qz[t], ux[t], uy[t], uz[t], kap[t])
                        oq[t] |= mv[t]
                        take = mv[t] & (dn[t] != np.inf) & (r < bq[t])
                        bq[t] = r if take else bq[t]
                        sq[t] = code if take else sq[t]
        for q in range(m):
            k = k0 + q
            if not (free[i, j, k] and offered[q]):
                continue
            s = src[q]
            a, b, c = i + s // 9 - 1, j + (s // 3) % 3 - 1, k + s % 3 - 1
            d1[i, j, k] = best[q]
            for e in range(3):
                cp1[e, i, j, k] = cp0[e, a, b, c]
            for e in range(4):
                n1[e, i, j, k] = n0[e, a, b, c]
            moved1[i, j, k] = s != 13


@kernel
def _sweep(d, fixed, cap):
    """One round of the 8 Gauss-Seidel sweep orders of the fast sweeping method (Zhao 2005) on the
    cells not ``fixed``; returns the largest decrease of d (cells)."""
    nx, ny, nz = d.shape
    change = 0.0
    for sweep in range(8):
        si = 1 if sweep & 1 == 0 else -1
        sj = 1 if sweep & 2 == 0 else -1
        sk = 1 if sweep & 4 == 0 else -1
        for ii in range(nx):
            i = ii if si > 0 else nx - 1 - ii
            for jj in range(ny):
                j = jj if sj > 0 else ny - 1 - jj
                for kk in range(nz):
                    k = kk if sk > 0 else nz - 1 - kk
                    if fixed[i, j, k]:
                        continue
                    a = min(d[i - 1, j, k] if i > 0 else np.inf, d[i + 1, j, k] if i < nx - 1 else np.inf)
                    b = min(d[i, j - 1, k] if j > 0 else np.inf, d[i, j + 1, k] if j < ny - 1 else np.inf)
                    c = min(d[i, j, k - 1] if k > 0 else np.inf, d[i, j, k + 1] if k < nz - 1 else np.inf)
                    m = min(a, min(b, c))
                    old = d[i, j, k]
                    if m >= cap or m + 0.57 >= old:
                        continue  # the update is at least min + 1/√3: it cannot lower d
                    x = godunov_update(a, b, c, 1.0)  # in cells
                    if x < old:
                        change = max(change, min(old, cap) - x)
                        d[i, j, k] = x
    return change


@kernel(parallel=True)
def _apply_sign(phi, d, cap, h, out):
    """out = sign(φ) min(d, cap) h (``out`` may be a view of a larger array)."""
    nx, ny, nz = phi.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                v = min(d[i, j, k], cap) * h
                out[i, j, k] = -v if phi[i, j, k] < 0.0 else v


@kernel(parallel=True)
def _signed_value(phi, value, out):
    """out = -value where φ < 0, else value (the capped band's far field)."""
    nx, ny, nz = phi.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = -value if phi[i, j, k] < 0.0 else value


def _redistance_block(phi: np.ndarray, h: float, cap: float, max_rounds: int, tol: float, slope_reach: int,
                      out: np.ndarray) -> None:
    """Redistance ``phi`` (a C-contiguous block) into ``out`` (its shape; may be a view)."""
    d, d2 = np.empty_like(phi), np.empty_like(phi)
    # one array per coordinate ((3,) + shape, not shape + (3,)), so that the passes' loops over k read
    # each coordinate of consecutive cells from consecutive addresses and vectorise
    cp, cp2 = np.empty((3,) + phi.shape), np.empty((3,) + phi.shape)
    nrm, nrm2 = np.empty((4,) + phi.shape), np.empty((4,) + phi.shape)  # unit normal and sphere curvature (1/cells)
    _interface_points(phi, h, tol, slope_reach, d, cp, nrm, d2, cp2, nrm2)
    frozen = d < np.inf
    # closest points over the band (or out to NEAR_CELLS without one), by Jacobi passes over the
    # cells that can get one
    reach = NEAR_CELLS if cap == np.inf else max(int(np.ceil(cap - 1e-9)), 1)  # 6 dx / dx may round above 6
    # the cells within `reach` (Chebyshev) of an interface cell: a cube dilation, one axis at a time
    near = dilate_cells(frozen, reach)
    free = near & ~frozen
    buf = (d2, cp2, nrm2, np.zeros(phi.shape, np.bool_))
    # before the first pass the interface cells offer their points; the passes reuse (and clear) the
    # mask, which nothing reads once `free` is known, so it needs no copy
    state = (d, cp, nrm, frozen)
    # reach passes give every cell of `near` a value; without a band its outer layers are the
    # boundary of the sweeping below, so two more passes let them find their best closest point
    for _ in range(reach if cap < np.inf else reach + 2):
        # a pass visits only the rows of the cells beside one that moved in the last (no other cell can
        # change); its marks start cleared, and it sets those of the cells it writes
        rows = mask_rows(dilate_cells(state[3], 1) & free)
        buf[3][...] = False
        _carry_rows(rows, free, *state, *buf)
        state, buf = buf, state
    d = state[0]
    if cap > reach + 0.5:
        # beyond: first-order fast sweeping from the near band (accuracy matters less out there). Not
        # needed with a band (reach = ceil(cap)): the surface lies in cubes whose corners are all
        # interface cells, so a cell more than `reach` cells (Chebyshev) from every interface cell is
        # more than reach + 1/2 > cap from the surface, and is capped anyway
        fixed = near & (d < np.inf)
        for _ in range(max_rounds):
            if _sweep(d, fixed, cap) <= 1e-12:
                break
    _apply_sign(phi, d, cap, h, out)


def redistance(
    phi: np.ndarray, dx: float, width: float | None = None, max_rounds: int = 6, keep_tol: float = KEEP_TOL,
    out: np.ndarray | None = None, slope_reach: int = 0,
) -> np.ndarray:
    """Signed distance (m) with the zero crossing of ``phi`` (nx, ny, nz).

    ``width`` (m), if given, is a narrow band: |φ| is capped at ``width``, and only the bounding box of
    the surface grown by the band is computed. Without it the whole grid is filled; ``max_rounds``
    bounds the rounds of fast sweeping beyond NEAR_CELLS (it stops earlier once converged). Interface
    cells where |∇φ| is within ``keep_tol`` of 1, or within the curvature's allowance (KEEP_CURV), keep
    their values (``keep_tol`` 0 rescales them all). ``slope_reach`` > 0 rescales each interface cell by
    the mean slope of the interface cells within that many cells (``_surface_points``; SLOPE_REACH for
    the plain level set), not its own. A grid without a zero crossing is returned as
    ±``width`` (±inf without a width) with φ's sign.

    ``out``: the C-contiguous float64 array of φ's shape to write the result into instead of a new
    one; it may be ``phi`` itself (redistancing in place), which spares a caller that no longer needs
    the old φ a new grid. The bits are the same.
    """
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    if phi.ndim != 3:
        raise ValueError(f"phi must be 3D, got shape {phi.shape}")
    h = float(dx)
    cap = np.inf if width is None else float(width) / h
    if out is None:
        out = np.empty_like(phi)
    else:
        check_out(out, phi.shape)
    in_place = out is phi
    if not in_place and np.may_share_memory(out, phi):
        raise ValueError("out must be phi itself or share no memory with it")
    if cap == np.inf:
        _redistance_block(phi.copy() if in_place else phi, h, cap, max_rounds, float(keep_tol), int(slope_reach), out)
        return out
    box = crossing_box(phi, int(np.ceil(cap)) + 2)
    block = None
    if box is not None:
        block = phi[box]
        # the block is read after out's far field is written: a copy when that would overwrite it
        block = block.copy() if in_place else np.ascontiguousarray(block)
    _signed_value(phi, cap * h, out)  # elementwise, so in place too
    if block is not None:
        _redistance_block(block, h, cap, max_rounds, float(keep_tol), int(slope_reach), out[box])
    return out
