"""Exact clearance of a formation footprint: each controlled point is a disc of radius
`clearance_m` that must not touch a circle, an ellipse or the field edge.

Vectorised over many states at once (a whole motion is checked in one call). Exact
point-to-circle distances; point-to-ellipse distance by a fixed number of iterations of the
closest-point map (Chou's trig-free Newton-like iteration), converged to < 1e-9 m on the
sizes used here and checked against a dense oracle in tests/unit/test_planner.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.world import Footprint, StaticMap

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["DistanceGrid", "all_valid", "ellipse_distance", "footprint_points",
           "interpolate_motion",
           "obstacle_distance", "states_valid"]

# Fixed iteration count: the result must not depend on a convergence test (determinism).
_ELLIPSE_ITERATIONS = 8
# Distances are compared with this slack against the clearance [m], on the safe side.
_SLACK_M = 1e-9


def ellipse_distance(points: ArrayLike, ellipse: ArrayLike) -> FloatArray:
    """Distance [m] from points (..., 2) [m] world frame to the boundary of one ellipse
    (5,) [x m, y m, a m, b m, theta rad]; negative (minus the distance) inside."""
    p = np.asarray(points, dtype=np.float64)
    cx, cy, a, b, th = (float(v) for v in np.asarray(ellipse, dtype=np.float64))
    c, s = math.cos(th), math.sin(th)
    dx, dy = p[..., 0] - cx, p[..., 1] - cy
    u, v = c * dx + s * dy, -s * dx + c * dy
    px, py = np.abs(u), np.abs(v)
    tx = np.full_like(px, math.sqrt(0.5))
    ty = np.full_like(px, math.sqrt(0.5))
    k = a * a - b * b
    for _ in range(_ELLIPSE_ITERATIONS):
        ex, ey = (k / a) * (tx * tx * tx), (-k / b) * (ty * ty * ty)  # centre of curvature
        rx, ry = a * tx - ex, b * ty - ey
        qx, qy = px - ex, py - ey
        ratio = np.hypot(rx, ry) / np.maximum(np.hypot(qx, qy), 1e-300)
        tx = np.minimum(np.maximum((qx * ratio + ex) * (1.0 / a), 0.0), 1.0)
        ty = np.minimum(np.maximum((qy * ratio + ey) * (1.0 / b), 0.0), 1.0)
        norm = np.maximum(np.hypot(tx, ty), 1e-300)
        tx, ty = tx / norm, ty / norm
    d = np.hypot(px - a * tx, py - b * ty)
    inside = (px / a) ** 2 + (py / b) ** 2 < 1.0
    return np.where(inside, -d, d)


def footprint_points(footprint: Footprint, states: ArrayLike) -> FloatArray:
    """The controlled points (K, N, 2) [m] world frame of the formation at states (K, 3)
    [x m, y m, theta rad]: (x, y) + R(theta) offsets[i]."""
    q = np.asarray(states, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(q[:, 2])[:, None], np.sin(q[:, 2])[:, None]
    ox, oy = footprint.offsets[:, 0][None, :], footprint.offsets[:, 1][None, :]
    return np.stack((q[:, 0:1] + c * ox - s * oy, q[:, 1:2] + s * ox + c * oy), axis=-1)


def obstacle_distance(world: StaticMap, points: ArrayLike) -> FloatArray:
    """Signed distance (...) [m] from points (..., 2) [m] world frame to the nearest
    obstacle (negative inside one); inf when the map has none. 1-Lipschitz in the point."""
    pts = np.asarray(points, dtype=np.float64)
    d = np.full(pts.shape[:-1], math.inf)
    if world.circles.size:
        cc = world.circles
        dc = np.hypot(pts[..., 0, None] - cc[:, 0], pts[..., 1, None] - cc[:, 1]) - cc[:, 2]
        d = np.minimum(d, np.min(dc, axis=-1))
    for e in world.ellipses:
        d = np.minimum(d, ellipse_distance(pts, e))
    return d


def _lower_bound(world: StaticMap, pts: FloatArray) -> FloatArray:
    """A cheap lower bound (...) [m] of obstacle_distance at points (..., 2): exact for
    circles, the distance to each ellipse's bounding box (which holds the ellipse)."""
    d = np.full(pts.shape[:-1], math.inf)
    if world.circles.size:
        cc = world.circles
        dc = np.hypot(pts[..., 0, None] - cc[:, 0], pts[..., 1, None] - cc[:, 1]) - cc[:, 2]
        d = np.minimum(d, np.min(dc, axis=-1))
    for cx, cy, a, b, th in world.ellipses.tolist():
        c, s = math.cos(th), math.sin(th)
        dx, dy = pts[..., 0] - cx, pts[..., 1] - cy
        u, v = np.abs(c * dx + s * dy) - a, np.abs(-s * dx + c * dy) - b
        d = np.minimum(d, np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0)))
    return d


@dataclass(frozen=True)
class DistanceGrid:
    """A lower bound of obstacle_distance at the nodes origin + (i, j) h over the field,
    exact wherever the distance is below cap_m.

    origin: (2,) [m] world frame; h: node spacing [m]; cap_m: [m]; values: (nx, ny) [m].
    Between nodes the true distance differs from the nearest node's by at most
    h / sqrt(2) (it is 1-Lipschitz), so `clear` with that band subtracted is conservative:
    it never accepts a point closer than the clearance, and may reject one whose clearance
    is within h sqrt(2) of it."""

    origin: FloatArray
    h: float
    cap_m: float
    values: FloatArray

    @classmethod
    def build(cls, world: StaticMap, h: float = 0.01, cap_m: float = 0.5) -> DistanceGrid:
        """The grid of `world` with spacing h [m] (set cap_m [m] above every clearance to be
        tested). Each obstacle is evaluated only in the square of nodes within cap_m of
        it (elsewhere its distance exceeds cap_m, the value every node starts from), an
        ellipse only where its bounding box is nearer than cap_m. Equal to
        min(obstacle_distance, cap_m) at every node (tests/unit/test_planner.py)."""
        x0, x1, y0, y1 = world.field
        xs = x0 + h * np.arange(math.ceil((x1 - x0) / h) + 1)
        ys = y0 + h * np.arange(math.ceil((y1 - y0) / h) + 1)
        vals = np.full((len(xs), len(ys)), float(cap_m))
        for cx, cy, r in world.circles.tolist():
            win = _window(xs, ys, (cx, cy), (r + cap_m, r + cap_m))
            if win is not None:
                d = np.hypot(xs[win[0], None] - cx, ys[None, win[1]] - cy) - r
                vals[win] = np.minimum(vals[win], d)
        for e in world.ellipses:
            cx, cy, a, b, th = e.tolist()
            # half-widths of the ellipse's axis-aligned bounding box, grown by cap_m
            reach = (math.hypot(a * math.cos(th), b * math.sin(th)) + cap_m,
                     math.hypot(a * math.sin(th), b * math.cos(th)) + cap_m)
            win = _window(xs, ys, (cx, cy), reach)
            if win is None:
                continue
            gx, gy = np.meshgrid(xs[win[0]], ys[win[1]], indexing="ij")
            nodes = np.stack((gx, gy), axis=-1)
            one = StaticMap(np.zeros((0, 3)), e[None, :], world.field)
            near = _lower_bound(one, nodes) < cap_m
            sub = vals[win]
            sub[near] = np.minimum(sub[near], ellipse_distance(nodes[near], e))
            vals[win] = sub
        return cls(np.array([x0, y0]), float(h), float(cap_m), vals)

    def all_clear(self, px: FloatArray, py: FloatArray, clearance_m: float) -> bool:
        """True when every point (px, py) [m] (same shapes, inside the field) surely keeps
        clearance_m [m] from every obstacle: `clear` without the clamping."""
        inv = 1.0 / self.h
        i = np.rint((px - self.origin[0]) * inv).astype(np.intp)
        j = np.rint((py - self.origin[1]) * inv).astype(np.intp)
        thr = clearance_m + self.h * math.sqrt(0.5) + _SLACK_M
        return bool(self.values[i, j].min() >= thr)

    def clear(self, points: FloatArray, clearance_m: float) -> BoolArray:
        """(...) True where a point of points (..., 2) [m] surely keeps clearance_m [m]
        from every obstacle (points outside the grid take the nearest edge node: the
        caller tests the field edge)."""
        if clearance_m + self.h > self.cap_m:
            raise ValueError(f"clearance_m = {clearance_m} needs a grid with cap_m >= "
                             f"{clearance_m + self.h} (built with {self.cap_m})")
        idx = np.rint((points - self.origin) * (1.0 / self.h)).astype(np.intp)
        i = np.clip(idx[..., 0], 0, self.values.shape[0] - 1)
        j = np.clip(idx[..., 1], 0, self.values.shape[1] - 1)
        return np.asarray(self.values[i, j] >= clearance_m + self.h * math.sqrt(0.5) + _SLACK_M)


def all_valid(world: StaticMap, footprint: Footprint, states: ArrayLike, grid: DistanceGrid
              ) -> bool:
    """bool(np.all(states_valid(world, footprint, states, grid))) for states (K, 3), the
    same arithmetic with fewer array passes and an early exit at the field edge: what the
    planner runs for every motion it checks."""
    q = np.asarray(states, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(q[:, 2])[:, None], np.sin(q[:, 2])[:, None]
    ox, oy = footprint.offsets[:, 0][None, :], footprint.offsets[:, 1][None, :]
    px = q[:, 0:1] + c * ox - s * oy
    py = q[:, 1:2] + s * ox + c * oy
    clear = footprint.clearance_m + _SLACK_M
    x0, x1, y0, y1 = world.field
    if (px.min() < x0 + clear or px.max() > x1 - clear or py.min() < y0 + clear
            or py.max() > y1 - clear):
        return False
    if not (world.circles.size or world.ellipses.size):
        return True
    return grid.all_clear(px, py, footprint.clearance_m)


def _window(xs: FloatArray, ys: FloatArray, centre: tuple[float, float],
            reach: tuple[float, float]) -> tuple[slice, slice] | None:
    """The index slices of the nodes xs (nx,), ys (ny,) [m] within reach = (rx, ry) [m] of
    centre in x and in y; None when there are none."""
    i0, i1 = np.searchsorted(xs, (centre[0] - reach[0], centre[0] + reach[0]), side="left")
    j0, j1 = np.searchsorted(ys, (centre[1] - reach[1], centre[1] + reach[1]), side="left")
    i1, j1 = i1 + 1, j1 + 1  # searchsorted gives the first node past the edge
    if i0 >= len(xs) or j0 >= len(ys) or i1 <= 0 or j1 <= 0:
        return None
    return slice(int(i0), int(min(i1, len(xs)))), slice(int(j0), int(min(j1, len(ys))))


def states_valid(world: StaticMap, footprint: Footprint, states: ArrayLike,
                 grid: DistanceGrid | None = None) -> BoolArray:
    """(K,) True where every point of the footprint at states (K, 3) [x m, y m, theta rad]
    keeps clearance_m [m] from every obstacle and from the field edge: exact without
    `grid`; with a grid (built for `world`) fast and conservative (DistanceGrid.clear)."""
    pts = footprint_points(footprint, states)  # (K, N, 2)
    clear = footprint.clearance_m + _SLACK_M
    x0, x1, y0, y1 = world.field
    x, y = pts[..., 0], pts[..., 1]
    ok = (x >= x0 + clear) & (x <= x1 - clear) & (y >= y0 + clear) & (y <= y1 - clear)
    if world.circles.size or world.ellipses.size:
        if grid is None:
            ok &= obstacle_distance(world, pts) >= clear
        else:
            ok &= grid.clear(pts, footprint.clearance_m)
    return np.asarray(np.all(ok, axis=-1))


def interpolate_motion(a: ArrayLike, b: ArrayLike, step_m: float, radius_m: float
                       ) -> FloatArray:
    """States (K, 3) [x m, y m, theta rad] from a to b, both included, linear in x, y and
    in theta the short way round (as OMPL's SE(2) interpolates), so that no footprint point
    (at most radius_m [m] from the centroid) moves more than step_m [m] between two."""
    p, q = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    dth = math.remainder(float(q[2] - p[2]), 2.0 * math.pi)
    sweep = math.hypot(float(q[0] - p[0]), float(q[1] - p[1])) + radius_m * abs(dth)
    n = max(1, math.ceil(sweep / step_m))
    t = (np.arange(n + 1, dtype=np.float64) / n)[:, None]
    d = np.array([q[0] - p[0], q[1] - p[1], dth])
    return p[None, :] + t * d[None, :]
