"""Sparse narrow-band level set of the bubbles, built from their SPH air particles.

The surface is Zhu & Bridson's (2005, "Animating sand as a fluid", §3.3) particle surface:

    phi(x) = |x - x_bar(x)| - r_bar(x),   x_bar = sum_i w_i x_i,   r_bar = sum_i w_i r_i,
    w_i = k(|x - x_i| / R_i) / sum_j k(|x - x_j| / R_j),   k(s) = max(0, 1 - s^2)^3,

negative inside the air. The kernel radius R_i defaults to 3.5 r_i, that is 1.75 particle spacings for
r_i half the packing spacing (``bubblebatch.model.particles``), a little under Zhu & Bridson's two, so
that a packed ball encloses the particles' own volume N (2r)^3 to 1 %. An isolated particle gives the
exact sphere of radius r_i.

phi is only a distance close to its zero set: deep inside it levels off at about -r_bar, and where no
particle is within reach it is undefined. So the zero set is kept and the band around it is redistanced
(the usual second step of particle surfacing): voxels next to a sign change get |phi| / |grad phi|,
capped by the distance to the nearest linearly interpolated crossing along an axis; the others solve the
Eikonal equation |grad phi| = 1 with Godunov's upwind scheme, in Jacobi sweeps until nothing changes.
Values are clamped to +-half_width voxels. Signs come from the particle surface. The Eikonal update is
first order: close to exact next to the surface, it overestimates the distance towards the band's edge.

Particles of different bubbles do not blend (``bubble_ids``): each bubble's surface comes from its own
particles and the level set is the union (minimum) of them. Averaged together, two bubbles one or two
radii apart get a spurious thin sheet of "air" between them, where x_bar falls midway.

Storage is sparse: only 8^3-voxel tiles that some particle's reach touches are computed (so 0.3 mm voxels
in a half-metre tank are fine), tiles aligned on multiples of 8 like OpenVDB leaf nodes. Voxel ijk is
centred at ``ijk * voxel_size`` (OpenVDB's index space). Tiles wholly inside the air, farther than the
band from the surface, are listed apart (``interior``) without values; tiles wholly outside are dropped.

``method="anisotropic"`` replaces the spheres with Yu & Turk's (2013) ellipsoidal kernels
(``anisotropy``): phi is then (c - f^(1/3)) / |grad f^(1/3)| of their colour field f, c^3 = 1/2, a
first-order distance near the surface (the cube root undoes the kernel's cube, which halves the error
of (1/2 - f) / |grad f| on a lone particle's sphere), and the rest (tiles, redistancing, union of
bubbles) is the same. Each particle claims the box of its kernel's support plus the band.

Zhu & Bridson stays the default: on bubbles as coarse as this simulation's (a few particles through)
it is the closer and smoother surface, and it builds faster (``bench/bench_export.py``).

Kernels are deterministic: each tile is owned by one thread, which adds its particles' contributions in
particle order; the Eikonal sweeps read only the previous sweep's values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from bubblebatch.bubbles.neighbours import find_neighbours
from bubblebatch.export.anisotropy import ISO, AnisotropicKernels, Kernels, anisotropic_kernels
from bubblebatch.export.anisotropy import KERNEL_SCALE as ANISOTROPIC_KERNEL_SCALE
from bubblebatch.geometry.eikonal import godunov_update
from bubblebatch.geometry.shapes import TILE
from bubblebatch.jit import kernel

_KEY_BITS = 21            # tile coordinates are packed into one int64 key, 21 bits each
_KEY_OFF = 1 << (_KEY_BITS - 1)
KERNEL_SCALE = 3.5        # default kernel radius R_i / r_i (see the module docstring)
MAX_PAIRS = 100_000_000   # (tile, particle) pairs allowed in one build (32 bytes each to sort)
METHODS = ("zhu_bridson", "anisotropic")


@dataclass(frozen=True)
class SparseLevelSet:
    """A narrow-band signed distance in 8^3 tiles; voxel ijk is centred at ``ijk * voxel_size`` (m).

    ``origins`` (m, 3) int32: index of each tile's voxel (0, 0, 0), multiples of 8, sorted.
    ``values`` (m, 8, 8, 8) float32, m, indexed [tile, i, j, k], negative inside, in [-bg, bg].
    ``interior`` (k, 3) int32: origins of tiles wholly inside with every voxel at -bg (not stored).
    Voxels in no tile are outside, at +bg. ``bg = half_width * voxel_size`` (as float32).
    """

    origins: np.ndarray
    values: np.ndarray
    interior: np.ndarray
    voxel_size: float
    half_width: float = 3.0

    @property
    def background(self) -> float:
        """The clamp and VDB background value, ``half_width * voxel_size`` rounded to float32 (m)."""
        return float(np.float32(self.half_width * self.voxel_size))

    def __len__(self) -> int:
        return len(self.origins)

    @classmethod
    def empty(cls, voxel_size: float, half_width: float = 3.0) -> "SparseLevelSet":
        return cls(np.empty((0, 3), np.int32), np.empty((0, TILE, TILE, TILE), np.float32),
                   np.empty((0, 3), np.int32), float(voxel_size), float(half_width))

    def sample(self, ijk: np.ndarray) -> np.ndarray:
        """Values (n,) float32 at integer voxel indices (n, 3): +bg outside every tile, -bg in interior."""
        ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        tiles = ijk // TILE
        keys = _pack(tiles)
        out = np.full(len(ijk), self.background, dtype=np.float32)
        if len(self.interior):
            ikeys = _pack(self.interior.astype(np.int64) // TILE)
            pos = np.minimum(np.searchsorted(ikeys, keys), len(ikeys) - 1)
            out[ikeys[pos] == keys] = -self.background
        if len(self.origins):
            tkeys = _pack(self.origins.astype(np.int64) // TILE)
            pos = np.minimum(np.searchsorted(tkeys, keys), len(tkeys) - 1)
            hit = tkeys[pos] == keys
            loc = ijk[hit] - tiles[hit] * TILE
            out[hit] = self.values[pos[hit], loc[:, 0], loc[:, 1], loc[:, 2]]
        return out

    def inside_volume(self) -> float:
        """Volume (m^3) of the voxels with a negative value, interior tiles included."""
        n = np.count_nonzero(self.values < 0) + len(self.interior) * TILE**3
        return float(n) * self.voxel_size**3


def particle_level_set(x: np.ndarray, r, voxel_size: float, half_width: float = 3.0, *,
                       bubble_ids=None, kernel_radius=None, method: str = "zhu_bridson",
                       anisotropy: AnisotropicKernels | None = None) -> SparseLevelSet:
    """Narrow-band level set of the air particles (Zhu & Bridson 2005 or Yu & Turk 2013, redistanced).

    ``x`` (n, 3) positions (m), ``r`` (n,) or scalar surface radius per particle (m), ``voxel_size`` (m),
    ``half_width`` in voxels (> 1). ``bubble_ids`` (n,) ints, optional: each bubble's surface is made
    from its own particles only and the level set is their union. ``kernel_radius`` (n,) or scalar R_i
    in m, more than r_i (default ``KERNEL_SCALE * r``, 6 r for the anisotropic kernels). Coordinates are
    the caller's (no axis conversion). Empty input gives an empty level set.

    ``method``: ``"zhu_bridson"`` (the default: blended spheres of radius r_i) or ``"anisotropic"``
    (Yu & Turk's ellipsoidal kernels, ``bubblebatch.export.anisotropy``; ``anisotropy`` holds their
    settings, default ``AnisotropicKernels()``). The anisotropic surface reads r_i as the radius of the
    sphere of particle i's volume, V_i = 4/3 pi r_i^3 (what ``export.frame`` passes), and R_i as the radius
    of the neighbourhood whose covariance shapes its kernel.
    """
    voxel_size = float(voxel_size)
    half_width = float(half_width)
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive length (got {voxel_size})")
    if not (np.isfinite(half_width) and half_width > 1):
        raise ValueError(f"half_width must be more than one voxel (got {half_width})")
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))} (got {method!r})")
    if anisotropy is not None and method != "anisotropic":
        raise ValueError("anisotropy settings apply to method='anisotropic' only")
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must be (n, 3), got shape {x.shape}")
    n = len(x)
    r = np.ascontiguousarray(np.broadcast_to(np.asarray(r, dtype=np.float64), (n,)))
    if not np.isfinite(x).all():
        raise ValueError("x has non-finite positions")
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise ValueError("r must be positive and finite")
    scale = KERNEL_SCALE if method == "zhu_bridson" else ANISOTROPIC_KERNEL_SCALE
    h = r * scale if kernel_radius is None else np.ascontiguousarray(
        np.broadcast_to(np.asarray(kernel_radius, dtype=np.float64), (n,)))
    if not (np.isfinite(h).all() and (h > r).all()):
        raise ValueError("kernel_radius must be finite and more than r")
    if bubble_ids is None:
        group = np.zeros(n, dtype=np.int64)
    else:
        group = np.asarray(bubble_ids)
        if group.shape != (n,) or (n and not np.issubdtype(group.dtype, np.integer)):
            raise ValueError(f"bubble_ids must be (n,) integers, got {group.dtype} {group.shape}")
        # bubble-major particle order, so that each tile meets its particles bubble by bubble
        perm = np.argsort(group, kind="stable")
        x, r, h, group = x[perm], r[perm], h[perm], np.ascontiguousarray(group[perm], dtype=np.int64)
    if n == 0:
        return SparseLevelSet.empty(voxel_size, half_width)

    bg = float(np.float32(half_width * voxel_size))
    if method == "zhu_bridson":
        # Each particle claims the tiles within its kernel reach and at least the band past its own sphere.
        centres = x
        reach = np.maximum(h, r + (half_width + 1.0) * voxel_size)[:, None]
    else:
        kern = _anisotropic_kernels(x, r, h, group, AnisotropicKernels() if anisotropy is None else anisotropy)
        # The zero set lies inside the kernels' supports: claim each support's box and the band past it.
        centres = kern.centres
        reach = kern.extent + (half_width + 1.0) * voxel_size
    lo = np.floor_divide(np.ceil((centres - reach) / voxel_size).astype(np.int64), TILE)
    hi = np.floor_divide(np.floor((centres + reach) / voxel_size).astype(np.int64), TILE)
    if lo.min() < -_KEY_OFF or hi.max() >= _KEY_OFF:
        raise ValueError("particles lie too far from the origin for this voxel size")
    span = hi - lo + 1
    counts = span.prod(axis=1)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    if offsets[-1] > MAX_PAIRS:
        raise ValueError(f"voxel_size {voxel_size:g} m is too fine for these particles "
                         f"({offsets[-1]:,} tile-particle pairs, limit {MAX_PAIRS:,})")
    keys = np.empty(offsets[-1], dtype=np.int64)
    owner = np.empty(offsets[-1], dtype=np.int64)
    _fill_pairs(lo, span, offsets, keys, owner)

    # Group pairs by tile; the stable sort keeps each tile's particles in input order (determinism).
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    owner = np.ascontiguousarray(owner[order])
    tile_keys, first = np.unique(keys, return_index=True)
    starts = np.append(first, len(keys)).astype(np.int64)
    tiles = _unpack(tile_keys)

    phi = np.empty((len(tiles), TILE, TILE, TILE), dtype=np.float32)
    if method == "zhu_bridson":
        _zb_tiles(tiles, starts, owner, group, x, r, h, voxel_size, np.inf, phi)
    else:
        _yt_tiles(tiles, starts, owner, group, kern.centres, kern.metric, kern.weight, kern.extent,
                  voxel_size, ISO, bg, np.inf, phi)

    nbr = tile_neighbours(tile_keys)
    dist = np.empty_like(phi)
    fixed = np.empty(phi.shape, dtype=np.bool_)
    _interface_distance(phi, nbr, voxel_size, bg, dist, fixed)
    dist = redistance(dist, fixed, nbr, voxel_size, bg)

    values = np.where(phi < 0, -dist, dist).astype(np.float32)
    in_band = (dist < np.float32(bg)).reshape(len(tiles), -1).any(axis=1)
    inside = ~in_band & (phi[:, 0, 0, 0] < 0)   # no band in the tile: one sign throughout
    origins = (tiles * TILE).astype(np.int32)
    return SparseLevelSet(np.ascontiguousarray(origins[in_band]), np.ascontiguousarray(values[in_band]),
                          np.ascontiguousarray(origins[inside]), voxel_size, half_width)


def _anisotropic_kernels(x, r, h, group, params: AnisotropicKernels) -> Kernels:
    """Yu & Turk kernels of particles of volume 4/3 pi r^3 over neighbourhoods of radius h, per bubble."""
    nb = find_neighbours(x, h)          # the simulation's hashed cell lists: pairs closer than max(h_i, h_j)
    return anisotropic_kernels(x, 4.0 / 3.0 * np.pi * r**3, h, group, nb.offsets, nb.indices, params)


def redistance(dist: np.ndarray, fixed: np.ndarray, nbr: np.ndarray, dx: float, bg: float,
               max_sweeps: int | None = None) -> np.ndarray:
    """Jacobi Godunov sweeps of the unsigned distance ``dist`` (m, 8, 8, 8) from the ``fixed`` voxels."""
    if max_sweeps is None:
        max_sweeps = 4 * int(np.ceil(bg / dx)) + 8
    a, b = dist.copy(), np.empty_like(dist)
    changed = np.zeros(len(dist), dtype=np.int64)
    active = np.ones(len(dist), dtype=np.bool_)
    for _ in range(max_sweeps):
        _eikonal_sweep(a, fixed, nbr, active, dx, bg, b, changed)
        a, b = b, a
        moved = changed > 0
        if not moved.any():
            break
        # next sweep: tiles that changed and their face neighbours; the rest would repeat themselves
        active = moved.copy()
        around = nbr[moved]
        active[around[around >= 0]] = True
    return a


def tile_neighbours(tile_keys: np.ndarray) -> np.ndarray:
    """(m, 6) index of each tile's face neighbour (-x, +x, -y, +y, -z, +z), -1 where absent."""
    tiles = _unpack(tile_keys)
    nbr = np.full((len(tiles), 6), -1, dtype=np.int64)
    if len(tiles) == 0:
        return nbr
    for axis in range(3):
        for side, step in enumerate((-1, 1)):
            t = tiles.copy()
            t[:, axis] += step
            k = _pack(t)
            pos = np.minimum(np.searchsorted(tile_keys, k), len(tile_keys) - 1)
            nbr[:, 2 * axis + side] = np.where(tile_keys[pos] == k, pos, -1)
    return nbr


def _pack(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=np.int64) + _KEY_OFF
    return (t[:, 0] << (2 * _KEY_BITS)) | (t[:, 1] << _KEY_BITS) | t[:, 2]


def _unpack(k: np.ndarray) -> np.ndarray:
    mask = (1 << _KEY_BITS) - 1
    return np.stack([(k >> (2 * _KEY_BITS)) & mask, (k >> _KEY_BITS) & mask, k & mask], axis=1) - _KEY_OFF


# ---------------------------------------------------------------------------------------------- kernels

@kernel(parallel=True)
def _fill_pairs(lo, span, offsets, keys, owner):
    """Every (tile key, particle) pair: particle p owns slots offsets[p]:offsets[p+1]."""
    off = _KEY_OFF
    for p in prange(lo.shape[0]):
        q = offsets[p]
        for a in range(span[p, 0]):
            for b in range(span[p, 1]):
                for c in range(span[p, 2]):
                    keys[q] = (((lo[p, 0] + a + off) << (2 * _KEY_BITS)) | ((lo[p, 1] + b + off) << _KEY_BITS)
                                | (lo[p, 2] + c + off))
                    owner[q] = p
                    q += 1


@kernel
def _zb_weight(q):
    """Zhu & Bridson's kernel k(s) = max(0, 1 - s^2)^3, taking q = s^2 = |x - x_i|^2 / R_i^2."""
    if q >= 1.0:
        return 0.0
    t = 1.0 - q
    return t * t * t


@kernel(parallel=True)
def _zb_tiles(tiles, starts, owner, group, x, r, h, dx, no_support, phi):
    """Zhu & Bridson phi = |x - x_bar| - r_bar on each tile's voxels; ``no_support`` where no particle reaches.

    A tile's particles come bubble by bubble (``group``); each bubble's phi is made from its particles
    alone and the tile keeps the minimum, the union of the bubbles. Sums are of w_i (x_i - x) relative to
    the voxel, so far-from-origin shots keep their precision.
    """
    for t in prange(tiles.shape[0]):
        o0 = tiles[t, 0] * 8
        o1 = tiles[t, 1] * 8
        o2 = tiles[t, 2] * 8
        acc = np.empty((5, 8, 8, 8))          # sum w, sum w dx, sum w dy, sum w dz, sum w r
        for a in range(8):
            for b in range(8):
                for c in range(8):
                    phi[t, a, b, c] = no_support
        q = starts[t]
        end = starts[t + 1]
        while q < end:
            g = group[owner[q]]
            acc[:] = 0.0
            while q < end and group[owner[q]] == g:
                p = owner[q]
                q += 1
                hp = h[p]
                h2 = hp * hp
                a0 = max(0, int(np.ceil((x[p, 0] - hp) / dx)) - o0)
                a1 = min(7, int(np.floor((x[p, 0] + hp) / dx)) - o0)
                b0 = max(0, int(np.ceil((x[p, 1] - hp) / dx)) - o1)
                b1 = min(7, int(np.floor((x[p, 1] + hp) / dx)) - o1)
                c0 = max(0, int(np.ceil((x[p, 2] - hp) / dx)) - o2)
                c1 = min(7, int(np.floor((x[p, 2] + hp) / dx)) - o2)
                for a in range(a0, a1 + 1):
                    ex = x[p, 0] - (o0 + a) * dx
                    for b in range(b0, b1 + 1):
                        ey = x[p, 1] - (o1 + b) * dx
                        for c in range(c0, c1 + 1):
                            ez = x[p, 2] - (o2 + c) * dx
                            w = _zb_weight((ex * ex + ey * ey + ez * ez) / h2)
                            if w > 0.0:
                                acc[0, a, b, c] += w
                                acc[1, a, b, c] += w * ex
                                acc[2, a, b, c] += w * ey
                                acc[3, a, b, c] += w * ez
                                acc[4, a, b, c] += w * r[p]
            for a in range(8):
                for b in range(8):
                    for c in range(8):
                        sw = acc[0, a, b, c]
                        if sw > 0.0:
                            mx = acc[1, a, b, c] / sw
                            my = acc[2, a, b, c] / sw
                            mz = acc[3, a, b, c] / sw
                            v = np.sqrt(mx * mx + my * my + mz * mz) - acc[4, a, b, c] / sw
                            if v < phi[t, a, b, c]:
                                phi[t, a, b, c] = v


@kernel(parallel=True)
def _yt_tiles(tiles, starts, owner, group, c, metric, weight, extent, dx, iso, cap, no_support, phi):
    """Yu & Turk's colour field f = sum_j V_j W(x - c_j, G_j) on each tile, as phi = (iso^(1/3) - f^(1/3))
    / |grad f^(1/3)|, negative where f > iso.

    W(d, G) = sigma det(G) P(d^T G^T G d) with P(q) = (1 - q)^3 (``_zb_weight``), so ``weight`` is
    V_j sigma det G_j and ``metric`` G_j^T G_j. Dividing by the analytic gradient makes phi a first-order
    distance near the surface, the length the redistancing expects; it is clamped to +-``cap``.
    ``no_support`` where no kernel reaches. Bubbles are taken one at a time and the tile keeps the
    minimum, as in ``_zb_tiles``; sums are of offsets c_j - x from the voxel.
    """
    for t in prange(tiles.shape[0]):
        o0 = tiles[t, 0] * 8
        o1 = tiles[t, 1] * 8
        o2 = tiles[t, 2] * 8
        acc = np.empty((4, 8, 8, 8))          # f, df/dx, df/dy, df/dz
        for a in range(8):
            for b in range(8):
                for cc in range(8):
                    phi[t, a, b, cc] = no_support
        q = starts[t]
        end = starts[t + 1]
        while q < end:
            g = group[owner[q]]
            acc[:] = 0.0
            while q < end and group[owner[q]] == g:
                p = owner[q]
                q += 1
                m00 = metric[p, 0, 0]
                m01 = metric[p, 0, 1]
                m02 = metric[p, 0, 2]
                m11 = metric[p, 1, 1]
                m12 = metric[p, 1, 2]
                m22 = metric[p, 2, 2]
                wp = weight[p]
                a0 = max(0, int(np.ceil((c[p, 0] - extent[p, 0]) / dx)) - o0)
                a1 = min(7, int(np.floor((c[p, 0] + extent[p, 0]) / dx)) - o0)
                b0 = max(0, int(np.ceil((c[p, 1] - extent[p, 1]) / dx)) - o1)
                b1 = min(7, int(np.floor((c[p, 1] + extent[p, 1]) / dx)) - o1)
                c0 = max(0, int(np.ceil((c[p, 2] - extent[p, 2]) / dx)) - o2)
                c1 = min(7, int(np.floor((c[p, 2] + extent[p, 2]) / dx)) - o2)
                for a in range(a0, a1 + 1):
                    ex = c[p, 0] - (o0 + a) * dx
                    for b in range(b0, b1 + 1):
                        ey = c[p, 1] - (o1 + b) * dx
                        for cc in range(c0, c1 + 1):
                            ez = c[p, 2] - (o2 + cc) * dx
                            # M e, and q = e^T M e = |G e|^2
                            gx = m00 * ex + m01 * ey + m02 * ez
                            gy = m01 * ex + m11 * ey + m12 * ez
                            gz = m02 * ex + m12 * ey + m22 * ez
                            w = _zb_weight(ex * gx + ey * gy + ez * gz)
                            if w > 0.0:
                                u = 1.0 - (ex * gx + ey * gy + ez * gz)
                                s = 6.0 * wp * u * u           # grad of wp (1 - q)^3 is 6 wp (1-q)^2 M e
                                acc[0, a, b, cc] += wp * w
                                acc[1, a, b, cc] += s * gx
                                acc[2, a, b, cc] += s * gy
                                acc[3, a, b, cc] += s * gz
            for a in range(8):
                for b in range(8):
                    for cc in range(8):
                        f = acc[0, a, b, cc]
                        if f > 0.0:
                            # phi of f^(1/3), which is nearer linear in distance (each term is (1 - q)^3)
                            f3 = np.cbrt(f)
                            gn = np.sqrt(acc[1, a, b, cc] ** 2 + acc[2, a, b, cc] ** 2 + acc[3, a, b, cc] ** 2)
                            gn = gn / (3.0 * f3 * f3)
                            num = np.cbrt(iso) - f3
                            if abs(num) < cap * gn:
                                v = num / gn
                            else:
                                v = cap if num > 0.0 else -cap
                            if v < phi[t, a, b, cc]:
                                phi[t, a, b, cc] = v


@kernel
def _halo(arr, nbr, t, missing, out):
    """Tile t of ``arr`` in out[1:9, 1:9, 1:9] with its six face neighbours' layers around it (10^3)."""
    tt = np.int64(t)
    for a in range(8):
        for b in range(8):
            for c in range(8):
                out[a + 1, b + 1, c + 1] = arr[tt, a, b, c]
    for side in range(6):
        axis = side // 2
        n = nbr[tt, side]
        src = 7 if side % 2 == 0 else 0       # the neighbour's layer that touches this tile
        dst = 0 if side % 2 == 0 else 9
        for u in range(8):
            for v in range(8):
                val = missing
                if axis == 0:
                    if n >= 0:
                        val = arr[n, src, u, v]
                    out[dst, u + 1, v + 1] = val
                elif axis == 1:
                    if n >= 0:
                        val = arr[n, u, src, v]
                    out[u + 1, dst, v + 1] = val
                else:
                    if n >= 0:
                        val = arr[n, u, v, src]
                    out[u + 1, v + 1, dst] = val


@kernel(parallel=True)
def _interface_distance(phi, nbr, dx, bg, dist, fixed):
    """Distance at the voxels beside a sign change of phi; ``bg`` elsewhere.

    d = |phi| / |grad phi| (central differences, one-sided beside a voxel no particle reaches), capped by
    theta, the distance to the nearest crossing along an axis (theta = dx phi_i / (phi_i - phi_j), where
    phi linear between i and j is zero), which the distance to the surface cannot exceed. Exact for a
    plane and for a lone particle's sphere up to the difference error. ``inf`` in phi (and in absent
    tiles) marks voxels no particle reaches: outside, taken as ``bg`` for crossings.
    """
    for t in prange(phi.shape[0]):
        h = np.empty((10, 10, 10))
        _halo(phi, nbr, t, np.inf, h)
        for a in range(1, 9):
            for b in range(1, 9):
                for c in range(1, 9):
                    p = h[a, b, c]
                    neg = p < 0.0
                    theta = np.inf
                    g2 = 0.0
                    for axis in range(3):
                        if axis == 0:
                            lo, hi = h[a - 1, b, c], h[a + 1, b, c]
                        elif axis == 1:
                            lo, hi = h[a, b - 1, c], h[a, b + 1, c]
                        else:
                            lo, hi = h[a, b, c - 1], h[a, b, c + 1]
                        for q in (lo, hi):
                            if (q < 0.0) != neg:
                                qq = min(q, bg)
                                theta = min(theta, dx * (p / (p - qq)))
                        if np.isfinite(lo) and np.isfinite(hi):
                            g = (hi - lo) / (2.0 * dx)
                        elif np.isfinite(lo) and np.isfinite(p):
                            g = (p - lo) / dx
                        elif np.isfinite(hi) and np.isfinite(p):
                            g = (hi - p) / dx
                        else:
                            g = 0.0
                        g2 += g * g
                    hit = theta < np.inf
                    fixed[t, a - 1, b - 1, c - 1] = hit
                    if not hit:
                        dist[t, a - 1, b - 1, c - 1] = bg
                    else:
                        d = theta
                        if g2 > 0.0:
                            d = min(d, abs(p) / np.sqrt(g2))
                        dist[t, a - 1, b - 1, c - 1] = min(d, bg)


@kernel(parallel=True)
def _eikonal_sweep(src, fixed, nbr, active, dx, bg, dst, changed):
    """One Jacobi sweep of Godunov's upwind update for |grad d| = 1 (``geometry.eikonal``).

    Only ``active`` tiles are computed; the others must already hold the same values in ``src`` and
    ``dst`` (true for a tile that changed neither itself nor beside a changed tile in the last sweep).
    """
    for t in prange(src.shape[0]):
        changed[t] = 0
        if not active[t]:
            continue
        h = np.empty((10, 10, 10))
        _halo(src, nbr, t, bg, h)
        n = 0
        for a in range(1, 9):
            for b in range(1, 9):
                for c in range(1, 9):
                    old = h[a, b, c]
                    if fixed[t, a - 1, b - 1, c - 1]:
                        dst[t, a - 1, b - 1, c - 1] = old
                        continue
                    u = godunov_update(min(h[a - 1, b, c], h[a + 1, b, c]), min(h[a, b - 1, c], h[a, b + 1, c]),
                                       min(h[a, b, c - 1], h[a, b, c + 1]), dx)
                    dst[t, a - 1, b - 1, c - 1] = min(old, min(u, bg))
                    if dst[t, a - 1, b - 1, c - 1] != old:
                        n += 1
        changed[t] = n
