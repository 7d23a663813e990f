"""Extrapolation of the water velocity into the air, so that advection near the surface reads water.

After the projection only the faces touching water are meaningful. Each face component is extended
layer by layer (the breadth-first averaging of Bridson, *Fluid Simulation for Computer Graphics* 2nd
ed.): a face not yet known takes the mean of its known face neighbours (the six
faces of the same component around it), and becomes known for the next layer. A layer reads only the
faces known before it, so each layer is a race-free Jacobi pass whose bits do not depend on the thread
count. Faces further than ``layers`` from the water are set to zero; faces on the box walls (and the
faces of solid cells) keep the solid's zero normal velocity and never act as a source.

Only faces of the listed active tiles are visited (a face component is tiled by its low-side cell, the
last tile also owning the boundary faces; see ``grid``).

The averaged extension is not divergence-free: above a surface it continues the tangential components
but not their normal derivative, so an air cell next to the water has a divergence of about
-∂u_n/∂n of the water below it. φ is advected by the trilinear interpolant of the faces, which mixes
those air faces into the water cells' interpolant, and the water then compresses or expands as it
moves. With ``band`` > 0 the extension is then projected in a thin band of air (``DIV_FREE_BAND``
cells, Chebyshev, around the water): a Poisson problem in the band cells with the faces touching
water, the walls and the solids fixed (Neumann) and p = 0 in the air beyond the band and above an open
top (Dirichlet), solved by Jacobi-preconditioned CG. Every band cell is then divergence-free (to
``DIV_FREE_TOL`` of the largest divergence) and the water faces keep their projected values. The
volume this keeps: tests/water/test_solver.py (slosh) and bench/bench_volume.py.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from scipy import ndimage

from bubblebatch.jit import kernel

from .grid import crossing_box, dilate_cells, tile_range, tile_shape

# codes of a face during extrapolation: FIXED is a solid face, UNKNOWN not yet reached, and a face
# reached in layer L has code KNOWN + L (the water faces are layer 0)
FIXED, UNKNOWN, KNOWN = -1, 0, 1

DIV_FREE_BAND = 2  # air cells within this many cells (Chebyshev) of the water get a divergence-free extension
# CG stops at max |div| <= tol * the largest band divergence before it: tighter tolerances keep no more
# of the volume, and cost more iterations.
DIV_FREE_TOL = 1e-3
DIV_FREE_MAX_ITERATIONS = 100
# a band face's neighbour code in the band solve: a fixed face (wall, solid, water), or p = 0 beyond it
_NB_FIXED, _NB_DIRICHLET = -2, -1


@kernel
def _face_cells(i, j, k, axis, n):
    """The two cells (low, high) beside face (i, j, k) of the component along ``axis``; -1 off the grid."""
    lo = (i - 1, j, k) if axis == 0 else ((i, j - 1, k) if axis == 1 else (i, j, k - 1))
    m = i if axis == 0 else (j if axis == 1 else k)
    has_lo = m > 0
    has_hi = m < n[axis]
    return lo, has_lo, has_hi


@kernel
def _box_wall(m, n, top_wall):
    """Whether the face of index m along its own axis (of n cells) lies on the box: the first, or the
    last unless that is the open top (air above, not a wall). The same rule as _mark's per-face one,
    which has the face's cells at hand and reads it from them."""
    return m == 0 or (m == n and top_wall)


@kernel(parallel=True)
def _water_only(phi, nt, tiles, out):
    """out[t]: whether every cell of tile t is water (for _mark, once for the three components)."""
    for t in prange(tiles.shape[0]):
        i0, i1 = tile_range(tiles[t, 0], nt[0], phi.shape[0])
        j0, j1 = tile_range(tiles[t, 1], nt[1], phi.shape[1])
        k0, k1 = tile_range(tiles[t, 2], nt[2], phi.shape[2])
        all_water = True
        for i in range(i0, i1):
            for j in range(j0, j1):
                for k in range(k0, k1):
                    all_water &= phi[i, j, k] < 0.0
        out[t] = all_water


@kernel(parallel=True)
def _mark(q, axis, phi, solid, use_solid, open_top, up, nt, tiles, water_only, code, open_tile):
    """code = KNOWN on faces touching water, FIXED on wall and solid faces (value set to 0), else UNKNOWN;
    open_tile[t]: whether tile t has an UNKNOWN face (a tile of water and walls has none, and the
    layers skip it).

    A tile all of whose cells are water (``water_only``; without solids) has no UNKNOWN face: each of
    its faces has a cell of the tile on one side, so it is a wall or touches water. Its faces are
    marked from their index alone, which reads no φ."""
    n = phi.shape
    top_wall = not (open_top and axis == up)  # the face past the last cell along the axis is a wall
    for t in prange(tiles.shape[0]):
        unknown = False
        i0, i1 = tile_range(tiles[t, 0], nt[0], q.shape[0])
        j0, j1 = tile_range(tiles[t, 1], nt[1], q.shape[1])
        k0, k1 = tile_range(tiles[t, 2], nt[2], q.shape[2])
        if not use_solid and water_only[t]:
            for i in range(i0, i1):
                for j in range(j0, j1):
                    if axis != 2 and _box_wall(i if axis == 0 else j, n[axis], top_wall):
                        code[i, j, k0:k1] = FIXED
                        q[i, j, k0:k1] = 0.0
                        continue
                    code[i, j, k0:k1] = KNOWN
                    if axis == 2:  # the walls at either end of the row
                        for k in (k0, k1 - 1):
                            if _box_wall(k, n[2], top_wall):
                                code[i, j, k] = FIXED
                                q[i, j, k] = 0.0
            open_tile[t] = False
            continue
        for i in range(i0, i1):
            for j in range(j0, j1):
                for k in range(k0, k1):
                    lo, has_lo, has_hi = _face_cells(i, j, k, axis, n)
                    wall = not (has_lo and has_hi)
                    if wall and open_top and axis == up and has_lo:
                        wall = False  # the open top face: air above, not a wall
                    if not wall and use_solid:
                        if (has_lo and solid[lo[0], lo[1], lo[2]]) or (has_hi and solid[i, j, k]):
                            wall = True
                    if wall:
                        code[i, j, k] = FIXED
                        q[i, j, k] = 0.0
                        continue
                    wet = (has_lo and phi[lo[0], lo[1], lo[2]] < 0.0) or (has_hi and phi[i, j, k] < 0.0)
                    code[i, j, k] = KNOWN if wet else UNKNOWN
                    unknown = unknown or not wet
        open_tile[t] = unknown


@kernel
def _known_before(c, layer):
    return KNOWN <= c <= KNOWN + layer - 1


@kernel(parallel=True)
def _layer(q, code, layer, nt, tiles, open_tile):
    """Layer ``layer`` >= 1: unknown faces with known neighbours take their mean (race-free: it reads
    only faces known before this layer and writes only faces unknown before it). Tiles without an
    unknown face (``open_tile`` False) have nothing to do and are not visited; a tile whose last
    unknown face becomes known is marked so."""
    sx, sy, sz = q.shape
    for t in prange(tiles.shape[0]):
        if not open_tile[t]:
            continue
        unknown = False
        i0, i1 = tile_range(tiles[t, 0], nt[0], sx)
        j0, j1 = tile_range(tiles[t, 1], nt[1], sy)
        k0, k1 = tile_range(tiles[t, 2], nt[2], sz)
        for i in range(i0, i1):
            for j in range(j0, j1):
                for k in range(k0, k1):
                    if code[i, j, k] != UNKNOWN:
                        continue
                    s = 0.0
                    m = 0
                    if i > 0 and _known_before(code[i - 1, j, k], layer):
                        s += q[i - 1, j, k]
                        m += 1
                    if i < sx - 1 and _known_before(code[i + 1, j, k], layer):
                        s += q[i + 1, j, k]
                        m += 1
                    if j > 0 and _known_before(code[i, j - 1, k], layer):
                        s += q[i, j - 1, k]
                        m += 1
                    if j < sy - 1 and _known_before(code[i, j + 1, k], layer):
                        s += q[i, j + 1, k]
                        m += 1
                    if k > 0 and _known_before(code[i, j, k - 1], layer):
                        s += q[i, j, k - 1]
                        m += 1
                    if k < sz - 1 and _known_before(code[i, j, k + 1], layer):
                        s += q[i, j, k + 1]
                        m += 1
                    if m > 0:
                        q[i, j, k] = s / m
                        code[i, j, k] = KNOWN + layer
                    else:
                        unknown = True
        open_tile[t] = unknown


@kernel(parallel=True)
def _clear_unreached(q, code, nt, tiles, open_tile):
    for t in prange(tiles.shape[0]):
        if not open_tile[t]:
            continue
        i0, i1 = tile_range(tiles[t, 0], nt[0], q.shape[0])
        j0, j1 = tile_range(tiles[t, 1], nt[1], q.shape[1])
        k0, k1 = tile_range(tiles[t, 2], nt[2], q.shape[2])
        for i in range(i0, i1):
            for j in range(j0, j1):
                for k in range(k0, k1):
                    if code[i, j, k] == UNKNOWN:
                        q[i, j, k] = 0.0


@kernel(parallel=True)
def _band_setup(cells, bmap, lo, phi, solid, use_solid, open_top, up, nbr, diag):
    """For each band cell and each of its 6 faces (-x, +x, -y, +y, -z, +z): the band index of the cell
    across it, _NB_DIRICHLET (air outside the band, or above an open top) or _NB_FIXED (a wall, a solid
    or a water cell: the face keeps its value); ``diag`` counts the faces that are not fixed. ``bmap``
    is the band index map of a box with low corner ``lo`` that holds the band (-1 elsewhere)."""
    nx, ny, nz = phi.shape
    mx, my, mz = bmap.shape
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        d = 0.0
        for e in range(6):
            axis = e // 2
            step = 1 if e % 2 == 1 else -1
            a = i + step if axis == 0 else i
            b = j + step if axis == 1 else j
            q = k + step if axis == 2 else k
            n = nx if axis == 0 else (ny if axis == 1 else nz)
            m = a if axis == 0 else (b if axis == 1 else q)
            code = _NB_FIXED
            if m < 0 or m >= n:
                if open_top and axis == up and step == 1:
                    code = _NB_DIRICHLET
            elif not (use_solid and solid[a, b, q]) and not phi[a, b, q] < 0.0:
                ba, bb, bq = a - lo[0], b - lo[1], q - lo[2]
                t = bmap[ba, bb, bq] if 0 <= ba < mx and 0 <= bb < my and 0 <= bq < mz else -1
                code = t if t >= 0 else _NB_DIRICHLET
            nbr[c, e] = code
            if code != _NB_FIXED:
                d += 1.0
        diag[c] = d


@kernel(parallel=True)
def _band_divergence(cells, u, v, w, out):
    """out = -(∇·u) dx of each band cell (the right-hand side of the band's Poisson problem)."""
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        out[c] = -(u[i + 1, j, k] - u[i, j, k] + v[i, j + 1, k] - v[i, j, k] + w[i, j, k + 1] - w[i, j, k])


@kernel
def _band_pcg(nbr, diag, inv, b, stop, max_iterations, x):
    """Jacobi-preconditioned CG for A x = b until ||r||∞ <= stop; x starts at 0.
    Serial (the band is a few thousand cells), so its sums do not depend on the thread count. Returns
    the iterations."""
    n = b.shape[0]
    r = b.copy()
    z = r * inv
    p = z.copy()
    ap = np.empty(n)
    rz = 0.0
    for c in range(n):
        rz += r[c] * z[c]
    it = 0
    while it < max_iterations and np.abs(r).max() > stop:
        pap = 0.0
        for c in range(n):
            # (A p)_c: Σ over the free faces of (p_c - p_nb), p = 0 beyond the band
            s = diag[c] * p[c]
            for e in range(6):
                t = nbr[c, e]
                if t >= 0:
                    s -= p[t]
            ap[c] = s
            pap += p[c] * s
        if not pap > 0.0:
            break
        alpha = rz / pap
        rz_new = 0.0
        for c in range(n):
            x[c] += alpha * p[c]
            r[c] -= alpha * ap[c]
            z[c] = r[c] * inv[c]
            rz_new += r[c] * z[c]
        beta = rz_new / rz
        for c in range(n):
            p[c] = z[c] + beta * p[c]
        rz = rz_new
        it += 1
    return it


@kernel(parallel=True)
def _band_correct(cells, nbr, x, u, v, w):
    """Subtract the gradient of the band's x from its free faces. A face between two band cells is
    written by its low cell, a face to the Dirichlet air by its band cell: each face by one cell."""
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        xc = x[c]
        for e in range(6):
            t = nbr[c, e]
            if t == _NB_FIXED or (e % 2 == 0 and t >= 0):
                continue
            xn = x[t] if t >= 0 else 0.0
            if e % 2 == 1:  # the high face: u_f -= x_nb - x_c
                g = xn - xc
                if e == 1:
                    u[i + 1, j, k] -= g
                elif e == 3:
                    v[i, j + 1, k] -= g
                else:
                    w[i, j, k + 1] -= g
            else:  # the low face, to the Dirichlet air: u_f -= x_c - 0
                if e == 0:
                    u[i, j, k] -= xc
                elif e == 2:
                    v[i, j, k] -= xc
                else:
                    w[i, j, k] -= xc


def _band_cells(phi, solid, band: int):
    """(n, 3) indices (C order) of the air cells within ``band`` cells (Chebyshev) of a water cell, the
    map of their band index (-1 elsewhere) over the box that holds them, and that box's low corner.

    The box is the bounding box of the sign changes of φ grown by the band: each such air cell has a
    water cell within the band that borders air (the first on a lattice path to any water cell
    within it), so the dilation of the water inside the box finds them all. A full tank has no box,
    and no whole-grid pass is made for it."""
    box = crossing_box(phi, band)
    if box is None:
        return np.zeros((0, 3), np.int64), np.full((1, 1, 1), -1, np.int64), np.zeros(3, np.int64)
    water = phi[box] < 0.0
    sel = dilate_cells(water, band) & ~water
    if solid is not None:
        sel &= ~solid[box]
    local = np.argwhere(sel)
    bmap = np.full(sel.shape, -1, np.int64)
    bmap[tuple(local.T)] = np.arange(len(local))
    lo = np.array([sl.start for sl in box], np.int64)
    return np.ascontiguousarray(local + lo, np.int64), bmap, lo


def divergence_free_band(u, v, w, phi, band: int = DIV_FREE_BAND, *, solid=None, open_top: bool = True, up_axis: int = 1,
                         tolerance: float = DIV_FREE_TOL, max_iterations: int = DIV_FREE_MAX_ITERATIONS) -> int:
    """In place: remove the divergence of the air cells within ``band`` cells of the water by a pressure
    projection confined to them (faces touching water, walls and ``solid`` fixed; p = 0 beyond the
    band and above an open top). Returns the CG iterations. Serial sums of elementwise products, so
    the bits do not depend on the thread count."""
    phi = np.ascontiguousarray(phi, np.float64)
    cells, bmap, lo = _band_cells(phi, solid, int(band))
    n = len(cells)
    if n == 0:
        return 0
    use_solid = solid is not None
    sol = np.ascontiguousarray(solid, np.bool_) if use_solid else np.zeros((1, 1, 1), np.bool_)
    nbr = np.empty((n, 6), np.int64)
    diag = np.empty(n)
    _band_setup(cells, bmap, lo, phi, sol, use_solid, bool(open_top), int(up_axis), nbr, diag)
    # a face-connected piece of the band with no Dirichlet face (air enclosed by water, walls and
    # solids) has a singular problem whose right-hand side is not in its range (the pocket's volume
    # changes): it keeps the averaged extension
    dirichlet = (nbr == _NB_DIRICHLET).any(axis=1)
    if not dirichlet.all():
        lab, _ = ndimage.label(bmap >= 0)  # within the band's box: the same pieces
        comp = lab[tuple((cells - lo).T)]
        open_comp = np.zeros(comp.max() + 1, bool)
        open_comp[comp[dirichlet]] = True
        closed = ~open_comp[comp]
        nbr[closed] = _NB_FIXED
        diag[closed] = 0.0
    b = np.empty(n)
    _band_divergence(cells, u, v, w, b)
    free = diag > 0.0
    b[~free] = 0.0  # a cell with every face fixed: nothing to correct
    inv = np.where(free, 1.0 / np.where(free, diag, 1.0), 0.0)
    stop = float(tolerance) * float(np.abs(b).max())
    x = np.zeros(n)
    if stop == 0.0:
        return 0
    it = _band_pcg(nbr, diag, inv, b, stop, int(max_iterations), x)
    _band_correct(cells, nbr, x, u, v, w)
    return it


def layers_for(cfl: float, scheme: str) -> int:
    """Layers an advection step needs: its trace reaches cfl cells (BFECC traces three times), plus two."""
    return int(math.ceil(cfl * (3.0 if scheme == "bfecc" else 1.0))) + 2


def extrapolate_velocity(u, v, w, phi, layers: int, tiles: np.ndarray | None = None, *, solid=None,
                         open_top: bool = True, up_axis: int = 1, band: int = 0) -> None:
    """In place: extend the MAC velocity from the faces touching water (φ < 0) ``layers`` faces out,
    then make it divergence-free in the air within ``band`` cells of the water (0: no projection;
    the water solver uses ``DIV_FREE_BAND``, see the module notes).

    ``tiles`` is the (n, 3) list of active tiles to visit (None: all). Wall faces (all six box sides,
    less the top if ``open_top``) and faces of ``solid`` cells are set to 0.
    """
    phi = np.ascontiguousarray(phi, np.float64)
    shape = phi.shape
    nt = np.array(tile_shape(shape), np.int64)
    if tiles is None:
        tiles = np.ascontiguousarray(np.argwhere(np.ones(tuple(nt), bool)), np.int64)
    use_solid = solid is not None
    sol = np.ascontiguousarray(solid, np.bool_) if use_solid else np.zeros((1, 1, 1), np.bool_)
    water_only = np.zeros(len(tiles), np.bool_)
    if not use_solid:
        _water_only(phi, nt, tiles, water_only)
    for axis, q in enumerate((u, v, w)):
        code = np.zeros(q.shape, np.int8)  # UNKNOWN; untouched pages outside the tiles stay unmapped
        open_tile = np.empty(len(tiles), np.bool_)
        _mark(q, axis, phi, sol, use_solid, bool(open_top), int(up_axis), nt, tiles, water_only, code, open_tile)
        for layer in range(1, int(layers) + 1):
            _layer(q, code, layer, nt, tiles, open_tile)
        _clear_unreached(q, code, nt, tiles, open_tile)
    if band > 0:
        divergence_free_band(u, v, w, phi, min(int(band), int(layers)), solid=solid, open_top=open_top, up_axis=up_axis)
