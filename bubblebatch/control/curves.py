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
Ids that no longer exist (burst, or merged into a bubble that kept another id) are dropped.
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

SAMPLES_PER_RADIUS = 16   # polyline vertices per capture radius of arc length: chord error ~ radius^2 / (512 rho)
MAX_SAMPLES = 200_000
WINDOW_RADII = 2.0        # a captured bubble's closest point is searched within +-2 radius of arc length
FINE_PER_SPAN = 256       # spline evaluations per point-to-point span when measuring arc length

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

    def at(self, s: np.ndarray) -> np.ndarray:
        """f(s): the point at arc length s (m) on the polyline; a closed path wraps."""
        s = np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)
        return np.stack([np.interp(s, self.s, self.x[:, a]) for a in range(3)], -1)

    def _segment_index(self, s: np.ndarray) -> np.ndarray:
        if self.closed:
            s = np.mod(s, self.length)
        return np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.segments - 1)

    def _project(self, q: np.ndarray, centre: np.ndarray, half: int):
        """Closest points to q (m, 3) on the segments centre-half .. centre+half-1 (wrapping if closed)."""
        j = centre[:, None] + np.arange(-half, half)[None, :]
        j = np.mod(j, self.segments) if self.closed else np.clip(j, 0, self.segments - 1)
        a, b = self.x[j], self.x[j + 1]
        ab = b - a
        t = np.einsum("mwi,mwi->mw", q[:, None, :] - a, ab) / np.einsum("mwi,mwi->mw", ab, ab)
        t = np.clip(t, 0.0, 1.0)
        pts = a + t[..., None] * ab
        d2 = np.einsum("mwi,mwi->mw", q[:, None, :] - pts, q[:, None, :] - pts)
        best = np.argmin(d2, axis=1)  # first minimum: deterministic
        r = np.arange(len(q))
        jb, tb = j[r, best], t[r, best]
        s = self.s[jb] + tb * (self.s[jb + 1] - self.s[jb])
        tan = (1.0 - tb)[:, None] * self.tangent[jb] + tb[:, None] * self.tangent[jb + 1]
        tan /= np.linalg.norm(tan, axis=1)[:, None]
        return s, pts[r, best], tan

    def closest_near(self, q: np.ndarray, s_near: np.ndarray, reach: float):
        """(s, point, unit tangent) of the closest point of the path to each q within ``reach`` (m) of arc
        length around ``s_near``: a captured bubble's own stretch, so it never jumps to another branch."""
        half = max(2, int(math.ceil(reach / (self.length / self.segments))))
        if not self.closed:
            half = min(half, self.segments)
        return self._project(q, self._segment_index(s_near), half)

    def closest(self, q: np.ndarray):
        """(s, point, unit tangent) of the closest point of the whole path to each q."""
        _, v = self._tree.query(q)
        return self._project(q, np.asarray(v, np.int64), 2)

    def within(self, q: np.ndarray, reach: float) -> np.ndarray:
        """Which q lie within ``reach`` of some vertex (a superset of those within reach - spacing of the path)."""
        d, _ = self._tree.query(q, distance_upper_bound=reach + self.length / self.segments)
        return np.isfinite(d)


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

    def follow(self, centre, offset, s_near):
        """Closest point on each bubble's own L_n: (s, unit tangent, vector centre -> L_n across the tangent)."""
        s, pt, tan = self.path.closest_near(centre - offset, s_near, WINDOW_RADII * self.radius)
        d = pt + offset - centre
        d -= np.einsum("mi,mi->m", d, tan)[:, None] * tan
        return s, tan, d

    def acceleration(self, centre, velocity, offset, s_near, weight: float) -> np.ndarray:
        """(m, 3) eq. (9) plus suction for captured bubbles (N/kg)."""
        _, tan, d = self.follow(centre, offset, s_near)
        v_perp = velocity - np.einsum("mi,mi->m", velocity, tan)[:, None] * tan
        a = (self.sign * self.mu) * tan + self.stiffness * d - self.damping * v_perp
        return weight * a

    def at_end(self, s: np.ndarray) -> np.ndarray:
        """Which arc-length positions have reached the end the bubbles travel to (never, when closed)."""
        if self.path.closed:
            return np.zeros(len(s), bool)
        return s >= self.path.length - self.end_margin if self.sign > 0 else s <= self.end_margin


class CurveControl(ForceTerm):
    """Every [[curves]] table of the shot as one term (see the module docstring)."""

    name = "curves"
    kind = "acceleration"

    def __init__(self, cfg: dict):
        self.curves = [Curve(c, cfg["shot"], i) for i, c in enumerate(cfg["curves"])]

    def _kept(self, state: SimState) -> dict:
        kept = state.stage_state.get(self.name)
        if not kept:
            kept = {k: v.copy() for k, v in _EMPTY.items()}
            kept["captured_total"] = np.zeros(len(self.curves), np.int64)
            kept["reached_end"] = np.zeros(len(self.curves), np.int64)
        return kept

    def evaluate(self, ctx: ForceContext) -> np.ndarray:
        acc = np.zeros((ctx.n, 3))
        kept = ctx.state.stage_state.get(self.name)
        if not kept or not len(kept["bubble"]):
            return acc
        comp_of = _lookup(kept["bubble"], ctx.bubble_ids)  # (m,) component of each captured id, -1 if gone
        per_bubble = np.zeros((ctx.nc, 3))
        for k, cv in enumerate(self.curves):
            w = cv.window.weight(ctx.time)
            sel = np.flatnonzero((kept["curve"] == k) & (comp_of >= 0))
            if w == 0.0 or not len(sel):
                continue
            c = comp_of[sel]
            per_bubble[c] += cv.acceleration(ctx.moments.centre[c], ctx.moments.velocity[c], kept["offset"][sel],
                                             kept["s"][sel], w)
        return per_bubble[ctx.comp]

    def advance(self, ctx: ForceContext, state: SimState, dt: float) -> None:
        """After the particles moved: drop bubbles that are gone, follow the captured ones along their curve,
        let go those at the end, and capture the bubbles that came within a curve's radius."""
        kept = self._kept(state)
        t = ctx.time + dt
        p = state.particles
        mom = clusters.moments(ctx.comp, ctx.nc, p.x, p.v, p.volume)
        ids = ctx.bubble_ids
        alive = _lookup(kept["bubble"], ids) >= 0
        captured = {k: kept[k][alive] for k in ("bubble", "curve", "offset", "s", "distance")}
        alive_r = _lookup(kept["released_bubble"], ids) >= 0
        rel_b, rel_c = [kept["released_bubble"][alive_r]], [kept["released_curve"][alive_r]]
        total, reached = kept["captured_total"].copy(), kept["reached_end"].copy()
        comp_of = _lookup(captured["bubble"], ids)
        keep = np.ones(len(captured["bubble"]), bool)
        for k, cv in enumerate(self.curves):
            sel = np.flatnonzero(captured["curve"] == k)
            if not len(sel):
                continue
            if cv.window.weight(t) == 0.0 and t >= cv.window.t_release:  # the curve's window is over
                keep[sel] = False
                continue
            c = comp_of[sel]
            s, _, d = cv.follow(mom.centre[c], captured["offset"][sel], captured["s"][sel])
            captured["s"][sel] = s
            captured["distance"][sel] = np.linalg.norm(d, axis=1)
            done = cv.at_end(s)
            reached[k] += int(done.sum())
            keep[sel[done]] = False
        rel_b.append(captured["bubble"][~keep])
        rel_c.append(captured["curve"][~keep])
        captured = {k: v[keep] for k, v in captured.items()}
        # capture: bubbles held by no curve, within a curve's radius, not let go by that curve before
        new = {k: [captured[k]] for k in captured}
        held = np.zeros(ctx.nc, bool)
        held[_lookup(captured["bubble"], ids)] = True  # every id kept is alive
        rb, rc = np.concatenate(rel_b), np.concatenate(rel_c)
        for k, cv in enumerate(self.curves):
            if cv.window.weight(t) == 0.0:
                continue
            free = ~held
            free[np.isin(ids, rb[rc == k])] = False
            cand = np.flatnonzero(free)
            if not len(cand):
                continue
            cand = cand[cv.path.within(mom.centre[cand], cv.radius)]
            if not len(cand):
                continue
            s, pt, _ = cv.path.closest(mom.centre[cand])
            off = mom.centre[cand] - pt
            hit = np.einsum("mi,mi->m", off, off) <= cv.radius ** 2
            cand, s, off = cand[hit], s[hit], off[hit]
            held[cand] = True
            total[k] += len(cand)
            new["bubble"].append(ids[cand])
            new["curve"].append(np.full(len(cand), k, np.int64))
            new["offset"].append(off)
            new["s"].append(s)
            new["distance"].append(np.zeros(len(cand)))
        captured = {k: np.concatenate(v) for k, v in new.items()}
        order = np.argsort(captured["bubble"], kind="stable")
        out = {k: v[order] for k, v in captured.items()}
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


def _lookup(wanted: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """For each of ``wanted``, its index in ``ids`` (unique ids), or -1 where it is not there."""
    if not len(wanted) or not len(ids):
        return np.full(len(wanted), -1, np.int64)
    order = np.argsort(ids, kind="stable")
    pos = np.clip(np.searchsorted(ids[order], wanted), 0, len(ids) - 1)
    found = ids[order][pos] == wanted
    return np.where(found, order[pos], -1)
