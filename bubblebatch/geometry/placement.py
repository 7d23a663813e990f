"""Animated placement of a shape: keyframed position, rotation and scale.

A track is a constant or keyframes [[frame, value], ...] (as the shot validator normalises them),
interpolated linearly in frames and held beyond the first and the last key. A target's placement is
x_world = position + scale R x_local, R = R_z R_y R_x (rotation in degrees about x, then y, then z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Track:
    frames: np.ndarray  # (k,) increasing key frames; empty for a constant
    values: np.ndarray  # (k, d) values at the keys, or (1, d) for a constant

    @classmethod
    def from_spec(cls, spec) -> "Track":
        """From a validated constant ([x, y, z] or a number) or keyframe list."""
        if isinstance(spec, list) and spec and isinstance(spec[0], list) and len(spec[0]) == 2 \
                and not isinstance(spec[0][0], list):
            frames = np.array([k[0] for k in spec], float)
            values = np.array([np.atleast_1d(k[1]) for k in spec], float)
            return cls(frames, values)
        return cls(np.zeros(0), np.atleast_1d(np.asarray(spec, float))[None, :])

    @property
    def constant(self) -> bool:
        return len(self.frames) == 0

    def at(self, frame: float) -> np.ndarray:
        """The value at a (fractional) frame."""
        if self.constant:
            return self.values[0]
        return np.array([np.interp(frame, self.frames, self.values[:, a]) for a in range(self.values.shape[1])])


def rotation_matrix(degrees) -> np.ndarray:
    """R = R_z R_y R_x for rotations (degrees) about x, then y, then z."""
    rx, ry, rz = (math.radians(float(a)) for a in degrees)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return r_z @ r_y @ r_x


@dataclass(frozen=True)
class Placement:
    """x_world = position + scale * rotation @ x_local."""

    position: np.ndarray
    rotation: np.ndarray
    scale: float

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world points in the target's own coordinates."""
        return (points - self.position) @ self.rotation / self.scale

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return points @ self.rotation.T * self.scale + self.position

    def vectors_to_world(self, vectors: np.ndarray) -> np.ndarray:
        """Directions (no scale): gradients and unit vectors."""
        return vectors @ self.rotation.T


@dataclass(frozen=True)
class Animation:
    position: Track
    rotation: Track
    scale: Track

    @classmethod
    def from_spec(cls, t: dict) -> "Animation":
        return cls(Track.from_spec(t["position"]), Track.from_spec(t["rotation"]), Track.from_spec(t["scale"]))

    def at(self, frame: float) -> Placement:
        return Placement(self.position.at(frame), rotation_matrix(self.rotation.at(frame)),
                         float(self.scale.at(frame)[0]))

    def scale_range(self) -> tuple[float, float]:
        s = self.scale.values[:, 0]
        return float(s.min()), float(s.max())


def placed_bounds(bounds, animation: Animation) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(frame, lo, hi) of a box ``bounds`` = (lo, hi) in local coordinates, placed at each keyframe of the
    animation (once, at frame 0, for a constant placement)."""
    frames = sorted({float(f) for tr in (animation.position, animation.rotation, animation.scale)
                     for f in tr.frames}) or [0.0]
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    corners = np.array([[(lo, hi)[(c >> a) & 1][a] for a in range(3)] for c in range(8)])
    out = []
    for f in frames:
        w = animation.at(f).to_world(corners)
        out.append((f, w.min(axis=0), w.max(axis=0)))
    return out
