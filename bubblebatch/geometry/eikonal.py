"""The Godunov upwind update of the eikonal equation |∇d| = 1 on a uniform grid (Zhao 2005, "A fast
sweeping method for Eikonal equations", Math. Comp. 74; Bridson 2015, §4.3), the step that both the
water's fast sweeping (``water.redistancing``) and the bubbles' exported level sets
(``export.levelset``) repeat from point to point."""

from __future__ import annotations

import math

from ..jit import kernel


@kernel(inline=True)
def godunov_update(a, b, c, h):
    """The distance at a grid point of spacing ``h`` from the smaller neighbour value along each axis,
    ``a``, ``b``, ``c`` (any order; inf for an axis with no neighbour): the largest root d of
    Σ max(d - a_i, 0)² = h², using only the axes whose neighbour lies below d."""
    if a > b:
        a, b = b, a
    if b > c:
        b, c = c, b
    if a > b:
        a, b = b, a
    x = a + h
    if x > b:
        x = 0.5 * (a + b + math.sqrt(2.0 * h * h - (a - b) * (a - b)))
        if x > c:
            s = a + b + c
            x = (s + math.sqrt(s * s - 3.0 * (a * a + b * b + c * c - h * h))) / 3.0
    return x
