"""Curve paths (Kim et al. 2012 §4.3, eq. 9), the ``curves`` force term.

A [[curves]] table's points define a smooth curve f(s): a C2 cubic spline (scipy ``CubicSpline``,
natural ends, or periodic when ``closed``) through the points on centripetal knots (knot spacing
sqrt(chord), which keeps the spline from looping between close points), resampled at uniform arc
length s in [0, L] (:class:`CurvePath`).

A bubble whose centre comes within ``radius`` of f is captured: its translation v_n from the closest
point of f to its centre is stored, and it then follows its own parallel curve L_n = f + v_n. With
g(s) = f(s) - v_n (the paper's notation), eq. (9) is

    f_curve = -mu g'(s)/|g'(s)| = -mu T(s*),

T the unit tangent of f at the bubble's closest point s* on L_n (a translate has the same tangents).
Eq. (9)'s literal sign drives bubbles toward decreasing s, i.e. against the point order:
``direction = "against"`` is the paper's sign, ``"along"`` (the default) the same force with f
parameterised the other way. A captured bubble is also pulled back to L_n by ``suction`` S (N/kg at
a distance of ``radius`` R), a spring critically damped in the velocity across the curve:

    a_suction = (S/R) d_perp - 2 sqrt(S/R) (v - (v.T) T),

d_perp the part across T of the vector from the bubble's centre to its closest point on L_n, v the
bubble's velocity. Both act on every particle of the bubble alike (N/kg), so it keeps its shape.

State, in ``state.stage_state["curves"]``, sorted by bubble id: the captured bubbles' ids, curve
index, offset v_n, arc-length position s* and distance from L_n; the (bubble id, curve) pairs let go
(an open curve's end, or the curve's window ending), never captured by that curve again; per curve,
the bubbles ever captured and those that reached the end. A bubble is held by one curve at a time
(the lowest-numbered curve that captures it); after an open curve lets it go, another may capture it.
Ids that no longer exist (burst, or merged into a bubble that kept another id) are dropped; a merged
bubble goes on with the id the relabelling gave it, and that id's offset.

Candidates for capture come from a k-d tree of the path's vertices; the closest-point search on the
polylines is compiled (``curve_kernels``), one call over every curve.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from ..bubbles import clusters
from ..bubbles.forces import ForceContext, ForceTerm
from ..model.state import SimState
from .window import Window, window_for

SAMPLES_PER_RADIUS = 16   # polyline vertices per capture radius of arc length: chord error radius^2 / (2048 rho)
MAX_SAMPLES = 200_000
WINDOW_RADII = 2.0        # a captured bubble's closest point is searched within +-2 radius of arc length
FINE_PER_SPAN = 256       # spline evaluations per point-to-point span when measuring arc length

_CAPTURED = ("bubble", "curve", "offset", "s", "distance")
_EMPTY = {"bubble": np.zeros(0, np.int64), "curve": np.zeros(0, np.int64), "offset": np.zeros((0, 3)),
          "s": np.zeros(0), "distance": np.zeros(0), "released_bubble": np.zeros(0, np.int64),
          "released_curve": np.zeros(0, np.int64)}


class CurvePath:
    """A smooth curve through control points, as a polyline at uniform arc length with unit tangents.

    ``x`` (k+1, 3) vertices at arc lengths ``s`` (k+1,), m; ``tangent`` (k+1, 3) the spline's unit
    tangent at each vertex, in the point order. A closed path's last vertex is its first.
    """

    def __init__(self, points, closed: bool, spacing: float):
        p = np.asarray(points, float)
        self.closed = bool(closed)
        if self.closed:
            p = np.vstack([p, p[:1]])
        knots = np.concatenate([[0.0], np.cumsum(np.sqrt(np.linalg.norm(np.diff(p, axis=0), axis=1)))])
        spline = CubicSpline(knots, p, bc_type="periodic" if self.closed else "natural")
        u = np.linspace(0.0, knots[-1], FINE_PER_SPAN * (len(p) - 1) + 1)
        s_fine = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(spline(u), axis=0), axis=1))])
        k = int(min(MAX_SAMPLES, max(8, math.ceil(s_fine[-1] / spacing))))
        u_k = np.interp(np.linspace(0.0, s_fine[-1], k + 1), s_fine, u)
        u_k[0], u_k[-1] = 0.0, knots[-1]
        self.x = spline(u_k)
        if self.closed:
            self.x[-1] = self.x[0]
        d = spline(u_k, 1)
        norm = np.linalg.norm(d, axis=1)
        chord = np.gradient(self.x, axis=0)  # where the spline's derivative vanishes (a cusp), the chord's
        d = np.where(norm[:, None] > 1e-12, d, chord)
        self.tangent = d / np.linalg.norm(d, axis=1)[:, None]
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.x, axis=0), axis=1))])
        self.length = float(self.s[-1])
        self.segments = k
        self._tree = cKDTree(self.x[:-1] if self.closed else self.x)
        self._alone = _Stack([self])

    def at(self, s: np.ndarray) -> np.ndarray:
        """f(s): the point at arc length s (m) on the polyline; a closed path wraps."""
        s = np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)
        return np.stack([np.interp(s, self.s, self.x[:, a]) for a in range(3)], -1)

    def closest(self, q: np.ndarray, vertex: np.ndarray | None = None):
        """(s, point, unit tangent) of the closest point of the whole path to each q, searched on the segments
        next to its nearest vertex (``vertex``, from :meth:`near`, or found here)."""
        if vertex is None:
            vertex = self._tree.query(q)[1]
        return _closest(q, np.zeros(len(q), np.int64), np.asarray(vertex, np.int64) - 2, np.full(len(q), 4),
                        self._alone)

    def near(self, q: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """The q that lie within ``reach`` + spacing of a vertex (all those within ``reach`` of the path, and a
        few more) as indices into q, and the nearest vertex of each."""
        d, v = self._tree.query(q, distance_upper_bound=reach + self.length / self.segments)
        hit = np.flatnonzero(np.isfinite(d))
        return hit, v[hit]


class _Stack:
    """Several paths' polylines end to end, for one compiled search over all of them."""

    def __init__(self, paths: list[CurvePath]):
        counts = [p.segments for p in paths]
        self.base = np.concatenate([[0], np.cumsum(np.array(counts) + 1)[:-1]]).astype(np.int64)
        self.nseg = np.array(counts, np.int64)
        self.closed = np.array([p.closed for p in paths], np.bool_)
        self.x = np.ascontiguousarray(np.concatenate([p.x for p in paths]))
        self.s = np.concatenate([p.s for p in paths])
        self.tangent = np.ascontiguousarray(np.concatenate([p.tangent for p in paths]))
        self.spacing = np.array([p.length / p.segments for p in paths])


def _closest(q, curve, first, count, stack: _Stack):
    from .curve_kernels import closest_on_curves

    m = len(q)
    s, pt, tan = np.empty(m), np.empty((m, 3)), np.empty((m, 3))
    closest_on_curves(np.ascontiguousarray(q, dtype=float), np.asarray(curve, np.int64), np.asarray(first, np.int64),
                      np.asarray(count, np.int64), stack.base, stack.nseg, stack.closed, stack.x, stack.s,
                      stack.tangent, s, pt, tan)
    return s, pt, tan


class Curve:
    """One [[curves]] table, built: its path, window, sign and strengths."""

    def __init__(self, spec: dict, shot: dict, index: int):
        self.spec = spec
        self.name = spec["name"] or f"curve{index}"
        self.radius = float(spec["radius"])
        self.mu = float(spec["mu"])
        self.sign = 1.0 if spec["direction"] == "along" else -1.0  # -1: eq. (9)'s sign, toward decreasing s
        self.stiffness = float(spec["suction"]) / self.radius       # 1/s^2
        self.damping = 2.0 * math.sqrt(self.stiffness)               # 1/s: critical
        self.path = CurvePath(spec["points"], spec["closed"], self.radius / SAMPLES_PER_RADIUS)
        self.window: Window = window_for(spec, shot)
        self.end_margin = 0.5 * self.path.length / self.path.segments


class CurveControl(ForceTerm):
    """Every [[curves]] table of the shot as one term (see the module docstring)."""

    name = "curves"
    kind = "acceleration"

    def __init__(self, cfg: dict):
        self.curves = [Curve(c, cfg["shot"], i) for i, c in enumerate(cfg["curves"])]
        cs = self.curves
        self.stack = _Stack([c.path for c in cs])
        self.push = np.array([c.sign * c.mu for c in cs])         # signed mu of eq. (9), N/kg
        self.stiffness = np.array([c.stiffness for c in cs])
        self.damping = np.array([c.damping for c in cs])
        self.half = np.array([max(2, math.ceil(WINDOW_RADII * c.radius / sp)) for c, sp in zip(cs, self.stack.spacing)],
                             np.int64)                            # segments searched either side of a bubble's s
        length = np.array([c.path.length for c in cs])
        margin = np.array([c.end_margin for c in cs])
        # where each curve lets go: at arc length >= end_at (along) or <= end_at (against); never when closed
        sign = np.array([c.sign for c in cs])
        self.end_at = np.where(sign > 0, length - margin, margin)
        self.end_sign = np.where(self.stack.closed, 0.0, sign)

    def _kept(self, state: SimState) -> dict:
        kept = state.stage_state.get(self.name)
        if not kept:
            kept = {k: v.copy() for k, v in _EMPTY.items()}
            kept["captured_total"] = np.zeros(len(self.curves), np.int64)
            kept["reached_end"] = np.zeros(len(self.curves), np.int64)
        return kept

    def _follow(self, centre, offset, s_near, curve):
        """Each bubble's closest point on its own L_n, searched within WINDOW_RADII radii of arc length of its
        last one so it never jumps to another branch: (s, unit tangent, vector centre -> L_n across the tangent)."""
        half = self.half[curve]
        first = np.floor(s_near / self.stack.spacing[curve]).astype(np.int64) - half
        s, pt, tan = _closest(centre - offset, curve, first, 2 * half, self.stack)
        d = pt + offset - centre
        d -= np.einsum("mi,mi->m", d, tan)[:, None] * tan
        return s, tan, d

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        """Eq. (9) plus suction, (n, 3) N/kg: the same on every particle of a captured bubble, else exactly 0."""
        kept = ctx.state.stage_state.get(self.name)
        if not kept or not len(kept["bubble"]):
            return np.zeros((ctx.n, 3))
        weight = np.array([c.window.weight(ctx.time) for c in self.curves])
        comp_of = _Finder(ctx.bubble_ids)(kept["bubble"])  # (m,) component of each captured id, -1 if gone
        sel = np.flatnonzero((comp_of >= 0) & (weight[kept["curve"]] > 0.0))
        if not len(sel):
            return np.zeros((ctx.n, 3))
        c, k = comp_of[sel], kept["curve"][sel]
        _, tan, d = self._follow(ctx.moments.centre[c], kept["offset"][sel], kept["s"][sel], k)
        v = ctx.moments.velocity[c]
        v_perp = v - np.einsum("mi,mi->m", v, tan)[:, None] * tan
        a = self.push[k][:, None] * tan + self.stiffness[k][:, None] * d - self.damping[k][:, None] * v_perp
        per_bubble = np.zeros((ctx.nc, 3))
        per_bubble[c] = weight[k][:, None] * a
        return per_bubble[ctx.comp]

    def advance(self, ctx: ForceContext, state: SimState, dt: float) -> None:
        """After the particles moved: drop bubbles that are gone, follow the captured ones along their curve,
        let go those at the end (or when the curve's window is over), and capture the bubbles that came within
        a curve's radius."""
        kept = self._kept(state)
        t = ctx.time + dt
        weight = np.array([c.window.weight(t) for c in self.curves])
        over = np.array([w == 0.0 and t >= c.window.t_release for w, c in zip(weight, self.curves)])
        p = state.particles
        centre = clusters.moments(ctx.comp, ctx.nc, p.x, p.v, p.volume).centre
        find = _Finder(ctx.bubble_ids)
        comp_of = find(kept["bubble"])
        alive = comp_of >= 0
        cap = {k: kept[k][alive] for k in _CAPTURED}
        comp_of = comp_of[alive]
        alive_r = find(kept["released_bubble"]) >= 0
        rb, rc = kept["released_bubble"][alive_r], kept["released_curve"][alive_r]
        total, reached = kept["captured_total"].copy(), kept["reached_end"].copy()
        keep = ~over[cap["curve"]]
        if keep.any():
            sel = np.flatnonzero(keep)
            k = cap["curve"][sel]
            s, _, d = self._follow(centre[comp_of[sel]], cap["offset"][sel], cap["s"][sel], k)
            cap["s"][sel] = s
            cap["distance"][sel] = np.sqrt(np.einsum("mi,mi->m", d, d))
            done = self.end_sign[k] * (s - self.end_at[k]) >= 0.0
            done &= self.end_sign[k] != 0.0
            reached += np.bincount(k[done], minlength=len(self.curves))
            keep[sel[done]] = False
        if not keep.all():
            rb, rc = np.concatenate([rb, cap["bubble"][~keep]]), np.concatenate([rc, cap["curve"][~keep]])
            cap = {k: v[keep] for k, v in cap.items()}
            comp_of = comp_of[keep]
        # capture: bubbles held by no curve, within a curve's radius, not let go by that curve before
        held = np.zeros(ctx.nc, bool)
        held[comp_of] = True
        new = [cap]
        for k, cv in enumerate(self.curves):
            if weight[k] == 0.0 or held.all():
                continue
            free = ~held
            let_go = find(rb[rc == k])
            free[let_go[let_go >= 0]] = False
            cand = np.flatnonzero(free)
            if not len(cand):
                continue
            hit, vertex = cv.path.near(centre[cand], cv.radius)
            cand = cand[hit]
            if not len(cand):
                continue
            s, pt, _ = cv.path.closest(centre[cand], vertex)
            off = centre[cand] - pt
            hit = np.einsum("mi,mi->m", off, off) <= cv.radius ** 2
            cand = cand[hit]
            held[cand] = True
            total[k] += len(cand)
            new.append({"bubble": ctx.bubble_ids[cand], "curve": np.full(len(cand), k, np.int64), "offset": off[hit],
                        "s": s[hit], "distance": np.zeros(len(cand))})
        if len(new) > 1:
            cap = {k: np.concatenate([n[k] for n in new]) for k in _CAPTURED}
        order = np.argsort(cap["bubble"], kind="stable")
        out = {k: v[order] for k, v in cap.items()}
        r_order = np.lexsort((rc, rb))
        out["released_bubble"], out["released_curve"] = rb[r_order], rc[r_order]
        out["captured_total"], out["reached_end"] = total, reached
        state.stage_state[self.name] = out

    def frame_stats(self, state: SimState) -> dict:
        """Per curve: bubbles held now, their distance from their own L_n (mean, max; fraction of radius) and
        the fraction of the bubbles ever captured that reached the end."""
        kept = self._kept(state)
        alive = np.isin(kept["bubble"], state.particles.bubble)
        out = []
        for k, cv in enumerate(self.curves):
            sel = alive & (kept["curve"] == k)
            dist = kept["distance"][sel] / cv.radius
            total = int(kept["captured_total"][k])
            out.append({"name": cv.name, "captured": int(sel.sum()),
                        "distance_mean": round(float(dist.mean()), 6) if len(dist) else None,
                        "distance_max": round(float(dist.max()), 6) if len(dist) else None,
                        "ever_captured": total,
                        "reached_end": round(int(kept["reached_end"][k]) / total, 6) if total else None})
        return {"curves": out}


class _Finder:
    """Index of bubble ids in ``ids`` (unique): find(wanted) gives each one's position, or -1 where it is absent."""

    def __init__(self, ids: np.ndarray):
        self.ids = ids
        self.order = np.argsort(ids, kind="stable")
        self.sorted = ids[self.order]

    def __call__(self, wanted: np.ndarray) -> np.ndarray:
        if not len(wanted) or not len(self.ids):
            return np.full(len(wanted), -1, np.int64)
        pos = np.clip(np.searchsorted(self.sorted, wanted), 0, len(self.ids) - 1)
        return np.where(self.sorted[pos] == wanted, self.order[pos], -1)
