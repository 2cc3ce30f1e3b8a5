"""Track a planned path: the reference pose (carrot) a formation steers to.

A path (K, 3) [x m, y m, theta rad] (world frame, theta unwrapped) is a polyline in the space
(x, y, r theta), r = radius_m [m] (a footprint point at r moves r dtheta when the formation
turns), so a turn on the spot has a length too. Arc length s [m] is measured in that space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ["Carrot", "arc_lengths", "carrot", "pose_at"]


@dataclass(frozen=True)
class Carrot:
    """pose: (3,) [x m, y m, theta rad] the reference on the path, lookahead_m ahead of the
    projection (theta on the path's unwrapped branch); progress: arc length [m] of the
    projection, never below the progress given; remaining_m: path length after progress [m];
    at_end: the reference is the path's last pose."""

    pose: FloatArray
    progress: float
    remaining_m: float
    at_end: bool


def _scaled(path: ArrayLike, radius_m: float) -> FloatArray:
    p = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] < 1 or not np.all(np.isfinite(p)):
        raise ValueError(f"path must be a finite (K >= 1, 3) array, got shape {p.shape}")
    return p * np.array([1.0, 1.0, radius_m])


def arc_lengths(path: ArrayLike, radius_m: float = 0.5) -> FloatArray:
    """(K,) [m] arc length at every state of path (K, 3), in (x, y, radius_m theta)."""
    q = _scaled(path, radius_m)
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))))


def pose_at(path: ArrayLike, s: float, radius_m: float = 0.5) -> FloatArray:
    """The pose (3,) [x m, y m, theta rad] at arc length s [m] (clamped to [0, length]),
    linear in x, y and theta between the states of path (K, 3)."""
    p = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    cum = arc_lengths(p, radius_m)
    if s >= cum[-1]:
        return p[-1].copy()
    if s <= 0.0:
        return p[0].copy()
    k = int(np.searchsorted(cum, s, side="right")) - 1
    seg = cum[k + 1] - cum[k]
    t = (s - cum[k]) / seg if seg > 0.0 else 1.0
    return np.asarray(p[k] + t * (p[k + 1] - p[k]))


def carrot(path: ArrayLike, centroid: ArrayLike, theta: float, progress: float,
           lookahead_m: float, *, radius_m: float = 0.5, window_m: float | None = None
           ) -> Carrot:
    """The reference pose for a formation at centroid (2,) [m] and rotation theta [rad].

    path: (K, 3) [x m, y m, theta rad], world frame, theta unwrapped (planner.se2.Plan.path).
    progress: the previous progress [m] (0 at the start); the formation is projected onto
        the path only at arc lengths in [progress, progress + window_m], so the progress never
        decreases and a path that folds back is not short-cut.
    lookahead_m: > 0 [m], how far along the path the reference leads the projection.
    radius_m: > 0 [m], weight of theta in the path metric (the footprint's radius).
    window_m: > 0 [m], the forward search window; default max(4 lookahead_m, 0.5 m).
    """
    for name, v in (("lookahead_m", lookahead_m), ("radius_m", radius_m)):
        if not (float(v) > 0.0 and math.isfinite(float(v))):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    window = max(4.0 * lookahead_m, 0.5) if window_m is None else float(window_m)
    if not (window > 0.0 and math.isfinite(window)):
        raise ValueError(f"window_m must be a finite number > 0, got {window_m!r}")
    p = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    cum = arc_lengths(p, radius_m)
    total = float(cum[-1])
    s0 = min(max(float(progress), 0.0), total)
    c = np.asarray(centroid, dtype=np.float64).reshape(2)
    s_new = _project(p, cum, c, float(theta), (s0, min(s0 + window, total)), radius_m)
    s_ref = s_new + float(lookahead_m)
    at_end = s_ref >= total
    pose = p[-1].copy() if at_end else pose_at(p, s_ref, radius_m)
    return Carrot(pose, s_new, total - s_new, bool(at_end))


def _project(p: FloatArray, cum: FloatArray, c: FloatArray, theta: float,
             span: tuple[float, float], radius_m: float) -> float:
    """The arc length in span = (lo, hi) [m] of the point of path p (K, 3) closest to
    (c, theta) in (x, y, radius_m theta); the first such point on ties; lo when K = 1."""
    lo, hi = span
    if len(p) < 2 or hi <= lo:
        return lo
    a, b = p[:-1], p[1:]
    seg = cum[1:] - cum[:-1]
    live = (cum[1:] >= lo) & (cum[:-1] <= hi) & (seg > 0.0)
    if not np.any(live):
        return lo
    a, b, s_a, seg = a[live], b[live], cum[:-1][live], seg[live]
    th = a[:, 2] + np.remainder(theta - a[:, 2] + math.pi, 2.0 * math.pi) - math.pi
    w = np.array([1.0, 1.0, radius_m])
    q = np.column_stack((np.broadcast_to(c, (len(a), 2)), th)) * w
    a_s, d = a * w, (b - a) * w
    t = np.einsum("ij,ij->i", q - a_s, d) / np.einsum("ij,ij->i", d, d)
    t_lo = np.clip((lo - s_a) / seg, 0.0, 1.0)
    t_hi = np.clip((hi - s_a) / seg, 0.0, 1.0)
    t = np.clip(t, t_lo, t_hi)
    dist = np.linalg.norm(a_s + t[:, None] * d - q, axis=1)
    k = int(np.argmin(dist))
    return float(max(lo, min(hi, s_a[k] + t[k] * seg[k])))
