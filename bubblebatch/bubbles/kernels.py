"""SPH smoothing kernels with support radius H (the kernel vanishes for r >= H).

The cubic spline (Monaghan 1992) in the support-radius form used by SPlisHSPlasH:
    W(r, H) = 8/(pi H^3) * { 6(q^3 - q^2) + 1   0 <= q <= 1/2
                            { 2 (1 - q)^3        1/2 < q <= 1,     q = r/H.
Each air particle i has support H_i = SUPPORT_PER_RADIUS * r_i (adaptive SPH, Adams et al. 2007).
"""

from __future__ import annotations

import math

from ..jit import kernel

SUPPORT_PER_RADIUS = 4.0  # H_i = 4 r_i = twice the packing spacing 2 r_i


@kernel(inline=True)
def cubic_w(r, H):
    q = r / H
    if q >= 1.0:
        return 0.0
    s = 8.0 / (math.pi * H * H * H)
    if q <= 0.5:
        return s * (6.0 * (q * q * q - q * q) + 1.0)
    t = 1.0 - q
    return s * 2.0 * t * t * t


@kernel(inline=True)
def cubic_dw(r, H):
    """dW/dr (<= 0); the gradient is cubic_dw(r, H) * (x_i - x_j) / r."""
    q = r / H
    if q >= 1.0 or r <= 0.0:
        return 0.0
    s = 48.0 / (math.pi * H * H * H * H)
    if q <= 0.5:
        return s * q * (3.0 * q - 2.0)
    t = 1.0 - q
    return -s * t * t


CUBIC_DW = 48.0 / math.pi  # the cubic spline's W' is CUBIC_DW / H^4 times a polynomial in q = r / H


@kernel(inline=True)
def cubic_slopes(q):
    """W' H^4 / CUBIC_DW and W'' H^5 / CUBIC_DW of the cubic spline at q = r / H (``cubic_dw`` with the
    division by H left to the caller, and its derivative)."""
    if q >= 1.0:
        return 0.0, 0.0
    if q <= 0.5:
        return q * (3.0 * q - 2.0), 6.0 * q - 2.0
    t = 1.0 - q
    return -t * t, 2.0 * t


@kernel(inline=True)
def cohesion_and_slope(q):
    """Akinci et al. (2013) cohesion spline C, normalised to a peak of 1 at r = H/2, and dC/dq, at q = r / H.

    Positive (attractive) for roughly r > 0.27 H, negative (repulsive) closer in, zero beyond H:
    it pulls a bubble's particles together without letting them clump.
    """
    if q >= 1.0:
        return 0.0, 0.0
    t = (1.0 - q) * q
    c = t * t * t
    d = 64.0 * 3.0 * t * t * (1.0 - 2.0 * q)
    if q <= 0.5:
        c = 2.0 * c - 1.0 / 64.0
        d *= 2.0
    return 64.0 * c, d
