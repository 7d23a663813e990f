"""Closest points on the curves' polylines (bubblebatch.control.curves), compiled: the search the curve term
runs for every captured or nearby bubble each substep, over all curves in one call."""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel


@kernel
def closest_on_curves(q, curve, first, count, base, nseg, closed, x, s, tangent, out_s, out_pt, out_tan):
    """For each point q[m] (m, 3), the closest point on ``count[m]`` segments of curve ``curve[m]`` from its
    segment ``first[m]``. Curve k's vertices are x[base[k] : base[k] + nseg[k] + 1] (its segment j joins
    its vertices j and j + 1), at arc lengths s (from its own start) with unit tangents ``tangent``;
    segment indices wrap when closed[k], else are clipped to the curve. Gives the arc length out_s[m] (m),
    the point out_pt[m] and the unit tangent out_tan[m], interpolated linearly between the vertices'
    tangents. Ties go to the first segment searched (deterministic)."""
    for m in range(q.shape[0]):
        k = curve[m]
        n = nseg[k]
        best = np.inf
        jb = 0
        tb = 0.0
        for o in range(count[m]):
            j = first[m] + o
            if closed[k]:
                j = j % n
            elif j < 0:
                j = 0
            elif j > n - 1:
                j = n - 1
            j += base[k]
            ab0 = x[j + 1, 0] - x[j, 0]
            ab1 = x[j + 1, 1] - x[j, 1]
            ab2 = x[j + 1, 2] - x[j, 2]
            aq0 = q[m, 0] - x[j, 0]
            aq1 = q[m, 1] - x[j, 1]
            aq2 = q[m, 2] - x[j, 2]
            t = (aq0 * ab0 + aq1 * ab1 + aq2 * ab2) / (ab0 * ab0 + ab1 * ab1 + ab2 * ab2)
            t = min(max(t, 0.0), 1.0)
            d0 = aq0 - t * ab0
            d1 = aq1 - t * ab1
            d2 = aq2 - t * ab2
            dd = d0 * d0 + d1 * d1 + d2 * d2
            if dd < best:
                best = dd
                jb = j
                tb = t
        out_s[m] = s[jb] + tb * (s[jb + 1] - s[jb])
        nrm = 0.0
        for a in range(3):
            out_pt[m, a] = x[jb, a] + tb * (x[jb + 1, a] - x[jb, a])
            out_tan[m, a] = (1.0 - tb) * tangent[jb, a] + tb * tangent[jb + 1, a]
            nrm += out_tan[m, a] * out_tan[m, a]
        nrm = math.sqrt(nrm)
        for a in range(3):
            out_tan[m, a] /= nrm
