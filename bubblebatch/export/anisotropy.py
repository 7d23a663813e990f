"""Anisotropic kernels for the bubbles' particle surface (Yu & Turk 2013, "Reconstructing surfaces of
particle-based fluids using anisotropic kernels", ACM TOG 32(1)).

Each particle i gets an ellipsoidal smoothing kernel, stretched along its neighbours' spread:

    w_ij  = 1 - (|x_i - x_j| / R_i)^3  for |x_i - x_j| < R_i, else 0          (Y&T's PCA weight)
    x_i^w = sum_j w_ij x_j / sum_j w_ij                                     (weighted mean)
    C_i   = sum_j w_ij (x_j - x_i^w)(x_j - x_i^w)^T / sum_j w_ij                (weighted covariance)
    C_i   = R diag(s_1, s_2, s_3) R^T,  s_1 >= s_2 >= s_3                       (SVD; C_i is symmetric)
    S~    = k_s diag(s_1, max(s_2, s_1 / k_r), max(s_3, s_1 / k_r)) / s_iso   if N_i > N_eps
          = k_n I                                                             otherwise
    G_i   = R S~^-1 R^T / R_i                                                 (the kernel's matrix)
    x_i~  = (1 - lambda) x_i + lambda x_i^w                                    (smoothing of centres)

The sums run over j = i too and, when the caller gives bubble ids, over particles of i's bubble only;
N_i counts the neighbours j != i. The surface is a level of the colour field

    f(x) = sum_j V_j W(x - x_j~, G_j),   W(d, G) = sigma det(G) P(|G d|),   P(s) = max(0, 1 - s^2)^3,

sigma = 315 / (64 pi), so that each kernel integrates to one and f is a volume fraction: about 1 inside
packed air, 0 outside; the surface is f = 1/2 (``ISO``). ``levelset`` evaluates f tile by tile.

Departures from the paper, each for bubbles a few particles thick (an 8 mm bubble is 8 particles
across, 4 through when flattened to aspect 0.5), where Y&T's scenes have tens:

* Scale-free parameters. Y&T's k_s (1400) is in inverse squared lengths of their scenes; here C_i is
  divided by s_iso = 3/20 R_i^2, its eigenvalue over a full uniform ball, so k_s is an interior
  kernel's radius in units of R_i, k_n a lone particle's. R_i defaults to 6 r_i (``KERNEL_SCALE``,
  about 3.7 spacings) and k_s to 0.7: the kernel is 0.7 of the neighbourhood, where Y&T take half (the
  neighbourhood is twice the SPH support). A neighbourhood this wide sees a thin bubble's faces from
  its middle too, so the kernels there flatten and do not spill air out through the faces.
* A floor on each semi-axis, ``min_axis`` particle spacings V_i^(1/3) (default 1.5). Y&T's ratio k_r
  alone lets a surface kernel get thinner than the spacing, and f then ripples between particle layers
  (narrower neighbourhoods, 3.5 r_i, opened holes inside).
* k_n = 0.25 (Y&T 0.5), so that a lone particle's f still reaches 1/2: with the default R_i it shows as
  a sphere of 0.905 r_i, about the most a unit-volume kernel of this shape can give. N_eps = 6 (Y&T 25
  in their wider neighbourhoods), so that only fragments of a few particles fall back to it.
* Smoothing off by default (``smoothing`` = lambda = 0; Y&T use about 0.9). It moves each surface
  particle towards its neighbourhood's mean, a third of R_i inwards at a flat face, so on bubbles this
  thin it takes a quarter to a half of the volume; it is there for shots that want smoothness more
  than size (it does cut the ripple).

Kernels are deterministic: each particle's row is summed alone, in the neighbour list's fixed order.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

KERNEL_SCALE = 6.0        # default neighbourhood radius R_i / r_i of the anisotropic kernels
SIGMA_ISO = 3.0 / 20.0    # eigenvalue of C_i over a full uniform ball of radius R_i, in units of R_i^2
SIGMA_P = 315.0 / (64.0 * np.pi)   # normalises P(s) = (1 - s^2)^3 over the unit ball
ISO = 0.5                 # the surface is the half-full level of the colour field f

# name -> (description, minimum, maximum): each parameter declares itself once.
PARAMETERS = {
    "k_r": ("largest ratio s_1 / s_k kept: how flat or thin a kernel may get", 1.0, 100.0),
    "k_s": ("radius of an interior particle's kernel, in units of the kernel radius R_i", 0.1, 4.0),
    "k_n": ("radius of the isotropic kernel of a particle with few neighbours, in units of R_i", 0.1, 4.0),
    "n_eps": ("a particle with at most this many neighbours gets the isotropic kernel", 0, 10_000),
    "min_axis": ("smallest semi-axis of a kernel, in particle spacings V_i^(1/3)", 0.0, 10.0),
    "smoothing": ("lambda of the Laplacian smoothing of kernel centres (0: centres stay put)", 0.0, 1.0),
}


@dataclass(frozen=True)
class AnisotropicKernels:
    """Settings of the anisotropic kernels; see ``PARAMETERS`` for each one's meaning and range."""

    k_r: float = 4.0
    k_s: float = 0.7
    k_n: float = 0.25
    n_eps: int = 6
    min_axis: float = 1.5
    smoothing: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            _, lo, hi = PARAMETERS[f.name]
            if f.name == "n_eps" and not isinstance(v, (int, np.integer)):
                raise ValueError(f"n_eps must be an integer (got {v!r})")
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{f.name} must be in [{lo}, {hi}] (got {v!r})")


@dataclass(frozen=True)
class Kernels:
    """Per-particle anisotropic kernels: f(x) = sum_i weight_i P((x - c_i)^T M_i (x - c_i)).

    ``centres`` (n, 3) the smoothed centres x_i~ (m); ``metric`` (n, 3, 3) M_i = G_i^T G_i (1/m^2);
    ``weight`` (n,) V_i sigma det G_i; ``extent`` (n, 3) half-widths of each kernel's support along the
    axes (m); ``count`` (n,) neighbours N_i; ``g`` (n, 3, 3) the matrices G_i themselves (1/m).
    """

    centres: np.ndarray
    metric: np.ndarray
    weight: np.ndarray
    extent: np.ndarray
    count: np.ndarray
    g: np.ndarray


def anisotropic_kernels(x: np.ndarray, volume: np.ndarray, radius: np.ndarray, group: np.ndarray,
                        offsets: np.ndarray, indices: np.ndarray,
                        params: AnisotropicKernels = AnisotropicKernels()) -> Kernels:
    """Kernels of particles at ``x`` (n, 3) with volumes V_i (n,) and neighbourhood radii R_i (n,).

    ``offsets``/``indices`` is a CSR list holding at least every j != i of i's ``group`` within R_i (more
    is fine: rows are filtered here), as ``bubblebatch.bubbles.neighbours.find_neighbours`` gives.
    """
    n = len(x)
    mean = np.empty((n, 3))
    cov = np.empty((n, 3, 3))
    count = np.empty(n, dtype=np.int64)
    weighted_moments(x, radius, group, offsets, indices, mean, cov, count)
    g = np.empty((n, 3, 3))
    metric = np.empty((n, 3, 3))
    det = np.empty(n)
    extent = np.empty((n, 3))
    floor = params.min_axis * np.cbrt(volume) / radius     # semi-axis floor, in units of R_i
    kernel_matrices(cov, count, radius, floor, float(params.k_r), float(params.k_s), float(params.k_n),
                    int(params.n_eps), g, metric, det, extent)
    lam = float(params.smoothing)
    centres = x + lam * (mean - x) if lam > 0.0 else x.copy()   # Y&T's smoothing, (1 - l) x_i + l x_i^w
    return Kernels(centres, metric, volume * SIGMA_P * det, extent, count, g)


# ---------------------------------------------------------------------------------------------- kernels

@kernel(parallel="auto")
def weighted_moments(x, radius, group, offsets, indices, mean, cov, count):
    """x_i^w, C_i and N_i of each particle (Y&T's weighted PCA), j = i included, same group only.

    Sums are of offsets from x_i, so far-from-origin shots keep their precision; the covariance is taken
    about the mean in a second pass (no cancellation of large second moments).
    """
    for i in prange(x.shape[0]):
        ri = radius[i]
        gi = group[i]
        sw = 1.0                          # w_ii = 1 at offset 0
        m0 = 0.0
        m1 = 0.0
        m2 = 0.0
        k = 0
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            if group[j] != gi:
                continue
            d0 = x[j, 0] - x[i, 0]
            d1 = x[j, 1] - x[i, 1]
            d2 = x[j, 2] - x[i, 2]
            s = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / ri
            if s >= 1.0:
                continue
            w = 1.0 - s * s * s           # Y&T's w_ij = 1 - (|x_i - x_j| / R_i)^3
            sw += w
            m0 += w * d0
            m1 += w * d1
            m2 += w * d2
            k += 1
        m0 /= sw                          # x_i^w - x_i = sum_j w_ij (x_j - x_i) / sum_j w_ij
        m1 /= sw
        m2 /= sw
        # C_i = sum_j w_ij (x_j - x_i^w)(x_j - x_i^w)^T / sum_j w_ij; j = i first, at offset -m
        c00 = m0 * m0
        c01 = m0 * m1
        c02 = m0 * m2
        c11 = m1 * m1
        c12 = m1 * m2
        c22 = m2 * m2
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            if group[j] != gi:
                continue
            d0 = x[j, 0] - x[i, 0]
            d1 = x[j, 1] - x[i, 1]
            d2 = x[j, 2] - x[i, 2]
            s = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / ri
            if s >= 1.0:
                continue
            w = 1.0 - s * s * s
            e0 = d0 - m0
            e1 = d1 - m1
            e2 = d2 - m2
            c00 += w * e0 * e0
            c01 += w * e0 * e1
            c02 += w * e0 * e2
            c11 += w * e1 * e1
            c12 += w * e1 * e2
            c22 += w * e2 * e2
        mean[i, 0] = x[i, 0] + m0
        mean[i, 1] = x[i, 1] + m1
        mean[i, 2] = x[i, 2] + m2
        cov[i, 0, 0] = c00 / sw
        cov[i, 0, 1] = c01 / sw
        cov[i, 0, 2] = c02 / sw
        cov[i, 1, 0] = c01 / sw
        cov[i, 1, 1] = c11 / sw
        cov[i, 1, 2] = c12 / sw
        cov[i, 2, 0] = c02 / sw
        cov[i, 2, 1] = c12 / sw
        cov[i, 2, 2] = c22 / sw
        count[i] = k


@kernel
def sym_eig3(a, w, v):
    """Eigen-decomposition a = v diag(w) v^T of the symmetric 3x3 ``a``, w descending (cyclic Jacobi).

    For the symmetric positive semi-definite C_i this is its SVD. Plain arithmetic, so the same bits on
    every thread; converges in a handful of sweeps.
    """
    b = np.empty((3, 3))
    for p in range(3):
        for q in range(3):
            b[p, q] = a[p, q]
            v[p, q] = 1.0 if p == q else 0.0
    for sweep in range(32):
        off = b[0, 1] * b[0, 1] + b[0, 2] * b[0, 2] + b[1, 2] * b[1, 2]
        diag = b[0, 0] * b[0, 0] + b[1, 1] * b[1, 1] + b[2, 2] * b[2, 2]
        if off == 0.0 or off <= 1e-34 * diag:
            break
        for pair in range(3):
            p = 0 if pair < 2 else 1
            q = 1 if pair == 0 else 2
            apq = b[p, q]
            if apq == 0.0:
                continue
            theta = (b[q, q] - b[p, p]) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta             # theta^2 would overflow; t -> 1 / (2 theta)
            else:
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            b[p, p] -= t * apq
            b[q, q] += t * apq
            b[p, q] = 0.0
            b[q, p] = 0.0
            r = 3 - p - q                   # the third index
            brp = b[r, p]
            brq = b[r, q]
            b[r, p] = c * brp - s * brq
            b[p, r] = b[r, p]
            b[r, q] = s * brp + c * brq
            b[q, r] = b[r, q]
            for k in range(3):
                vkp = v[k, p]
                vkq = v[k, q]
                v[k, p] = c * vkp - s * vkq
                v[k, q] = s * vkp + c * vkq
    for k in range(3):
        w[k] = b[k, k]
    # sort descending (three elements: insertion sort), columns of v with them
    for i in range(1, 3):
        j = i
        while j > 0 and w[j] > w[j - 1]:
            tmp = w[j]
            w[j] = w[j - 1]
            w[j - 1] = tmp
            for k in range(3):
                tmp = v[k, j]
                v[k, j] = v[k, j - 1]
                v[k, j - 1] = tmp
            j -= 1


@kernel(parallel="auto")
def kernel_matrices(cov, count, radius, floor, k_r, k_s, k_n, n_eps, g, metric, det, extent):
    """G_i from C_i (Y&T: SVD, clamp s_k >= s_1 / k_r, scale by k_s; k_n I with few neighbours).

    Also M_i = G_i^T G_i, det G_i and the support's half-widths along the axes: the support
    |G_i d| < 1 is the ellipsoid of semi-axes R_i S~_k along the eigenvectors.
    """
    for i in prange(cov.shape[0]):
        w = np.empty(3)
        v = np.empty((3, 3))
        sv = np.empty(3)
        sym_eig3(cov[i], w, v)             # C_i = R diag(s_k) R^T
        h = radius[i]
        if count[i] > n_eps and w[0] > 0.0:
            # S~ = k_s diag(s_1, max(s_k, s_1 / k_r)) / s_iso, and no semi-axis R_i S~_k under the floor
            ref = SIGMA_ISO * h * h
            for k in range(3):
                sv[k] = max(k_s * max(w[k], w[0] / k_r) / ref, floor[i])
        else:                              # too few neighbours: S~ = k_n I
            for k in range(3):
                sv[k] = k_n
            for a in range(3):              # isotropic: any basis will do, take the axes
                for b in range(3):
                    v[a, b] = 1.0 if a == b else 0.0
        # G_i = R S~^-1 R^T / R_i; M_i = G_i^T G_i = R S~^-2 R^T / R_i^2
        for a in range(3):
            e = 0.0
            for b in range(3):
                ga = 0.0
                ma = 0.0
                for k in range(3):
                    ga += v[a, k] * v[b, k] / sv[k]
                    ma += v[a, k] * v[b, k] / (sv[k] * sv[k])
                g[i, a, b] = ga / h
                metric[i, a, b] = ma / (h * h)
            for k in range(3):
                e += (v[a, k] * sv[k]) ** 2
            extent[i, a] = h * np.sqrt(e)
        det[i] = 1.0 / (h * h * h * sv[0] * sv[1] * sv[2])
