"""Bubble shape by meshless shape matching toward the Wellek ellipsoid (``bubbles.shape = "wellek"``).

A bubble of a few dozen SPH particles cannot hold the shape surface tension gives a real one: its
packing sets it (2-4 mm bubbles of ~32 particles come out flat, aspect ~0.65, whatever the drag). This
term pulls each bubble's particles toward an oblate ellipsoid of the measured aspect ratio, the way
``drag = "calibrated"`` takes the rise speed from a correlation.

Per bubble (component c, rest volume V, equivalent diameter d, centre p+, velocity v+, water velocity u+):

- Eötvös number Eo = (rho_w - rho_a) g d^2 / sigma; aspect (minor/major semi-axis) from Wellek, Agrawal
  and Skelland (1966): E = 1 / (1 + 0.163 Eo^0.757), fitted for Eo < 40 (WELLEK_EO_MAX). A bubble
  beyond it (d > 17 mm in water, or a cloud merged in a target) is left to the other terms.
- The deformation goes with the dynamic pressure: E_eff = 1 - (1 - E) min(1, |v+ - u+|^2 / u_T^2), with
  u_T^2 = (rho_w - rho_a) g d / (2 rho_w) + 2 sigma / (rho_w d), the speed at which Tomiyama's Eo-branch
  drag C_D = 8/3 Eo/(Eo + 4) balances buoyancy. A bubble at rest is held round.
- Target covariance (short axis n along v+ - u+, else the up axis), of the bubble's own determinant so
  that the term changes shape and not size: C* = det(C)^(1/3) (E^(4/3) n n^T + E^(-2/3) (I - n n^T)).
  For a filled ellipsoid the covariance along a semi-axis a is a^2/5, so C* has semi-axes in ratio E.
- The goal positions of shape matching (Müller et al. 2005, here with the affine goal of minimal
  displacement): g_i = p+ + T (x_i - p+), T = C^(-1/2) (C^(1/2) C* C^(1/2))^(1/2) C^(-1/2), the
  symmetric map that takes the covariance C to C* (the optimal-transport map between the two),
  computed as S (S C S)^(-1/2) S with S = C*^(1/2), whose eigenvectors are known.
- A damped spring toward the goals, f_i = m_i [omega^2 (g_i - x_i) - 2 zeta omega S (x_i - p+)], with
  m_i the particle's inertia (rho_a + C_m rho_w) V0_i, S the symmetric part of the bubble's best-fit
  velocity gradient (sum_i V_i (v_i - v+)(x_i - p+)^T) C^-1 / V, zeta = ``bubbles.shape_damping`` and
  omega = ``bubbles.shape_stiffness`` x Lamb's n = 2 frequency of a bubble, omega_2^2 = 12 sigma /
  (rho_w R^3) (Lamb 1932), so smaller bubbles are stiffer, as surface tension makes them.

Both parts are linear in x_i - p+ and p+ is the volume-weighted centre, so the forces of a bubble sum to
zero: the term shapes a bubble and does not move it. Explicit (symplectic Euler) integration of the
damped spring would be stable only for omega dt < 2 (sqrt(zeta^2 + 1) - zeta); the stage takes it
implicitly instead (``spring_rates``, bubblebatch.bubbles.springs).

Two serial passes over the particles, one that sums each bubble's second moments in particle order and
one that applies each bubble's 3 x 3 matrix to its particles; between them, per bubble, a compiled 3 x 3
Jacobi eigensolve. No threads, so the bits do not depend on their number.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from . import clusters
from .forces import ForceContext, ForceTerm

WELLEK_EO_MAX = 40.0     # upper end of the Eötvös range Wellek et al.'s fit covers
MIN_PARTICLES = 8        # fewer particles: a fragment, not a bubble with a shape
MIN_AXIS_RATIO = 1e-2    # smallest/largest covariance eigenvalue below which a bubble is degenerate
JACOBI_SWEEPS = 12       # a 3 x 3 Jacobi eigensolve converges to round-off in about 5


def wellek_aspect(eotvos: np.ndarray) -> np.ndarray:
    """Minor/major semi-axis ratio E = 1 / (1 + 0.163 Eo^0.757) (Wellek et al. 1966)."""
    return 1.0 / (1.0 + 0.163 * np.asarray(eotvos, float) ** 0.757)


def shaping_speed_sq(diameter, rho_water: float, rho_air: float, gravity: float, surface_tension: float):
    """u_T^2 = (rho_w - rho_a) g d / (2 rho_w) + 2 sigma / (rho_w d), m^2/s^2: the terminal speed squared
    at Tomiyama's Eo-branch drag, the speed at which a bubble has Wellek's shape."""
    d = np.maximum(np.asarray(diameter, float), 1e-30)
    return (rho_water - rho_air) * gravity * d / (2.0 * rho_water) + 2.0 * surface_tension / (rho_water * d)


def lamb_frequency(radius, rho_water: float, surface_tension: float):
    """Lamb's n = 2 shape-oscillation frequency of a gas bubble, omega_2 = sqrt(12 sigma / (rho_w R^3)), rad/s."""
    r = np.maximum(np.asarray(radius, float), 1e-30)
    return np.sqrt(12.0 * surface_tension / (rho_water * r ** 3))


@kernel
def second_moments(x, v, volume, comp, nc, centre, velocity):
    """Per bubble, summed in particle order: cov[c] = sum_i V_i d_i d_i^T and grad[c] = sum_i V_i u_i d_i^T,
    d_i = x_i - p+, u_i = v_i - v+ (not yet divided by the bubble's volume)."""
    cov = np.zeros((nc, 3, 3))
    grad = np.zeros((nc, 3, 3))
    d = np.empty(3)
    u = np.empty(3)
    for i in range(x.shape[0]):
        c = comp[i]
        for a in range(3):
            d[a] = x[i, a] - centre[c, a]
            u[a] = v[i, a] - velocity[c, a]
        for a in range(3):
            for b in range(3):
                cov[c, a, b] += volume[i] * d[a] * d[b]
                grad[c, a, b] += volume[i] * u[a] * d[b]
    return cov, grad


@kernel
def apply_bubble_matrices(x, inertia, comp, centre, k):
    """f_i = m_i K[c] (x_i - p+) for every particle i of bubble c, N (serial: a few flops a particle, less
    than waking the worker threads)."""
    n = x.shape[0]
    f = np.zeros((n, 3))
    for i in range(n):
        c = comp[i]
        d0 = x[i, 0] - centre[c, 0]
        d1 = x[i, 1] - centre[c, 1]
        d2 = x[i, 2] - centre[c, 2]
        for a in range(3):
            f[i, a] = inertia[i] * (k[c, a, 0] * d0 + k[c, a, 1] * d1 + k[c, a, 2] * d2)
    return f


@kernel
def _eigh3_into(a, m, v, lam):
    """Eigenvalues ``lam`` (unordered) and orthonormal eigenvectors ``v`` (columns) of the symmetric 3 x 3
    ``a`` by cyclic Jacobi rotations until the off-diagonal part is below round-off (at most
    JACOBI_SWEEPS sweeps); ``m`` is scratch."""
    for i in range(3):
        for j in range(3):
            m[i, j] = a[i, j]
            v[i, j] = 1.0 if i == j else 0.0
    for _ in range(JACOBI_SWEEPS):
        off = m[0, 1] * m[0, 1] + m[0, 2] * m[0, 2] + m[1, 2] * m[1, 2]
        diag = m[0, 0] * m[0, 0] + m[1, 1] * m[1, 1] + m[2, 2] * m[2, 2]
        if off <= 1e-32 * diag or off == 0.0:
            break
        for r in range(3):
            p = 0 if r < 2 else 1
            q = 1 if r == 0 else 2
            if m[p, q] == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * m[p, q])
            t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
            if theta < 0.0:
                t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):  # m J, then J^T (m J), then v J; J the rotation in the (p, q) plane
                mkp, mkq = m[k, p], m[k, q]
                m[k, p] = c * mkp - s * mkq
                m[k, q] = s * mkp + c * mkq
            for k in range(3):
                mpk, mqk = m[p, k], m[q, k]
                m[p, k] = c * mpk - s * mqk
                m[q, k] = s * mpk + c * mqk
            for k in range(3):
                vkp, vkq = v[k, p], v[k, q]
                v[k, p] = c * vkp - s * vkq
                v[k, q] = s * vkp + c * vkq
    for i in range(3):
        lam[i] = m[i, i]


@kernel
def eigh3(a):
    """Eigenvalues (unordered) and orthonormal eigenvectors (columns) of a symmetric 3 x 3 matrix."""
    v = np.empty((3, 3))
    lam = np.empty(3)
    _eigh3_into(a, np.empty((3, 3)), v, lam)
    return lam, v


@kernel
def _mm_into(a, b, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@kernel
def _matching_map_into(cov, det, normal, aspect, t, w):
    """t = S (S C S)^(-1/2) S, S = C*^(1/2) = det^(1/6) (E^(2/3) n n^T + E^(-1/3) (I - n n^T)); ``w`` (6, 3, 3)
    scratch."""
    root_g = math.sqrt(np.cbrt(det))
    s_n = root_g * aspect ** (2.0 / 3.0)
    s_t = root_g * aspect ** (-1.0 / 3.0)
    s, tmp, mid, vec = w[0], w[1], w[2], w[3]
    for a in range(3):
        for b in range(3):
            s[a, b] = (s_n - s_t) * normal[a] * normal[b] + (s_t if a == b else 0.0)
    _mm_into(s, cov, tmp)
    _mm_into(tmp, s, mid)
    for a in range(3):
        for b in range(a + 1, 3):
            mid[a, b] = mid[b, a] = 0.5 * (mid[a, b] + mid[b, a])
    mu = np.empty(3)
    _eigh3_into(mid, w[4], vec, mu)
    inv_half = w[5]
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for j in range(3):
                acc += vec[a, j] * vec[b, j] / math.sqrt(mu[j])
            inv_half[a, b] = acc
    _mm_into(s, inv_half, tmp)
    _mm_into(tmp, s, t)
    for a in range(3):
        for b in range(a + 1, 3):
            t[a, b] = t[b, a] = 0.5 * (t[a, b] + t[b, a])


@kernel
def matching_map(cov, normal, aspect):
    """The symmetric T with T C T = C*, C* the target covariance of the same determinant with semi-axes in
    ratio ``aspect``, the short one along ``normal`` (module docstring)."""
    t = np.empty((3, 3))
    _matching_map_into(cov, np.linalg.det(cov), normal, aspect, t, np.empty((6, 3, 3)))
    return t


@kernel
def bubble_matrices(cov, grad, normal, aspect, omega, damping, use):
    """(nc, 3, 3) K = omega^2 (T - I) - 2 zeta omega S of each bubble used, from its covariance C and velocity
    moment B (both divided by its volume): S the symmetric part of L = B C^-1; zero for a bubble not used
    or too flat to have a shape (smallest covariance eigenvalue under MIN_AXIS_RATIO of the largest)."""
    nc = cov.shape[0]
    k = np.zeros((nc, 3, 3))
    w = np.empty((6, 3, 3))
    vec, t, cinv = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    lam = np.empty(3)
    for c in range(nc):
        if not use[c]:
            continue
        _eigh3_into(cov[c], w[0], vec, lam)
        if not min(lam[0], lam[1], lam[2]) > MIN_AXIS_RATIO * max(lam[0], lam[1], lam[2]):
            continue
        _matching_map_into(cov[c], lam[0] * lam[1] * lam[2], normal[c], aspect[c], t, w)
        for a in range(3):
            for b in range(3):
                cinv[a, b] = vec[a, 0] * vec[b, 0] / lam[0] + vec[a, 1] * vec[b, 1] / lam[1] \
                    + vec[a, 2] * vec[b, 2] / lam[2]
        _mm_into(grad[c], cinv, w[1])   # best-fit velocity gradient L = B C^-1
        om = omega[c]
        for a in range(3):
            for b in range(3):
                k[c, a, b] = om * om * (t[a, b] - (1.0 if a == b else 0.0)) - damping * om * (w[1][a, b] + w[1][b, a])
    return k


def bubble_targets(moments: clusters.BubbleMoments, u_centre, *, up: int, rho_water: float, rho_air: float,
                   gravity: float, surface_tension: float, stiffness: float):
    """Per bubble: the short-axis direction n, the target aspect E_eff, the spring's omega (rad/s) and
    whether the term shapes it (at least MIN_PARTICLES particles, Eo ≤ WELLEK_EO_MAX, sigma > 0)."""
    vol = moments.volume
    diameter = 2.0 * np.cbrt(3.0 * vol / (4.0 * math.pi))
    eo = (rho_water - rho_air) * gravity * diameter ** 2 / max(surface_tension, 1e-30)
    rel = moments.velocity - u_centre
    speed2 = np.einsum("ij,ij->i", rel, rel)
    fade = np.minimum(1.0, speed2 / shaping_speed_sq(diameter, rho_water, rho_air, gravity, surface_tension))
    aspect = 1.0 - (1.0 - wellek_aspect(eo)) * fade
    speed = np.sqrt(speed2)
    normal = np.where(speed[:, None] > 0, rel / np.where(speed > 0, speed, 1.0)[:, None], np.eye(3)[up])
    omega = stiffness * lamb_frequency(0.5 * diameter, rho_water, surface_tension)
    use = (moments.count >= MIN_PARTICLES) & (eo <= WELLEK_EO_MAX) & (surface_tension > 0)
    return normal, aspect, omega, use


def shape_forces(x, v, volume, inertia, comp, nc, moments: clusters.BubbleMoments, u_centre, *, damping: float,
                 **options) -> np.ndarray:
    """(n, 3) shape-matching forces in N (see the module docstring); ``options`` as for bubble_targets."""
    if len(x) == 0 or nc == 0:
        return np.zeros((len(x), 3))
    cov, grad = second_moments(x, v, volume, comp, nc, moments.centre, moments.velocity)
    safe = np.where(moments.volume > 0, moments.volume, 1.0)[:, None, None]
    normal, aspect, omega, use = bubble_targets(moments, u_centre, **options)
    k = bubble_matrices(cov / safe, grad / safe, normal, aspect, omega, damping, use)
    return apply_bubble_matrices(x, inertia, comp, moments.centre, k)


class ShapeMatching(ForceTerm):
    """Shape matching of each bubble toward the Wellek ellipsoid along its velocity (module docstring)."""

    name = "shape"

    def __init__(self, cfg: dict):
        b, w = cfg["bubbles"], cfg["water"]
        self.options = dict(rho_water=w["density"], rho_air=w["air_density"], gravity=w["gravity"],
                            surface_tension=w["surface_tension"], stiffness=b["shape_stiffness"],
                            damping=b["shape_damping"])

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        return shape_forces(ctx.x, ctx.v, ctx.volume, ctx.inertia, ctx.comp, ctx.nc, ctx.moments, ctx.u_centre,
                            up=ctx.up, **self.options)

    def spring_rates(self, ctx: ForceContext) -> tuple[np.ndarray, np.ndarray]:
        """omega^2 and 2 zeta omega of each shaped bubble (0 for the others)."""
        opts = {k: v for k, v in self.options.items() if k != "damping"}
        _, _, omega, use = bubble_targets(ctx.moments, ctx.u_centre, up=ctx.up, **opts)
        omega = np.where(use, omega, 0.0)
        return omega * omega, 2.0 * self.options["damping"] * omega
