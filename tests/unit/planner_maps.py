"""Small maps with known answers for the planner's tests and benchmark (tests/unit,
bench/bench_planner.py). Each returns (StaticMap, Footprint, start (3,), goal (3,))."""

from __future__ import annotations

import numpy as np

from planner import Footprint, StaticMap

Problem = tuple[StaticMap, Footprint, np.ndarray, np.ndarray]


def _posts(a: tuple[float, float], b: tuple[float, float], r: float, step: float
           ) -> list[tuple[float, float, float]]:
    """Circles of radius r [m] every `step` [m] from a to b (a wall when step < 2 r)."""
    n = int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / step))
    return [(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n, r) for k in range(n + 1)]


def line5() -> Footprint:
    """A line of 5 points along x, 0.4 m apart, clearance 0.17 m."""
    return Footprint(np.array([[-0.8 + 0.4 * i, 0.0] for i in range(5)]), 0.17)


def gap_wall() -> Problem:
    """A wall along the x axis (y = 0) with a 0.5 m gap between two posts at x = +-0.35
    (r 0.1), the rest thin ellipses; the line of 5 starts broadside below it, its goal
    broadside above: only a turn by +-90 degrees fits the gap."""
    circles = [(-0.35, 0.0, 0.1), (0.35, 0.0, 0.1)]
    ellipses = [(-1.7, 0.0, 1.4, 0.1, 0.0), (1.7, 0.0, 1.4, 0.1, 0.0)]
    w = StaticMap(np.array(circles), np.array(ellipses), (-3.0, 3.0, -2.5, 2.5))
    return w, line5(), np.array([0.0, -1.2, 0.0]), np.array([0.0, 1.2, 0.0])


U_OPEN_X = -0.6  # the pocket's open end [m]


def u_pocket() -> Problem:
    """A U of posts (r 0.08, 0.15 m apart: a solid wall) open towards -x at x = -0.6,
    closed at x = 0.6; a triangle starts inside facing the closed end, its goal is behind
    it at x = 1.4: the way is out of the pocket and round."""
    posts = (_posts((-0.6, 0.6), (0.6, 0.6), 0.08, 0.15)
             + _posts((0.6, 0.6), (0.6, -0.6), 0.08, 0.15)
             + _posts((0.6, -0.6), (-0.6, -0.6), 0.08, 0.15))
    w = StaticMap(np.array(posts), np.zeros((0, 5)), (-2.5, 2.5, -2.0, 2.0))
    tri = np.array([[0.15, 0.0], [-0.075, 0.13], [-0.075, -0.13]])
    return w, Footprint(tri, 0.12), np.array([0.1, 0.0, 0.0]), np.array([1.4, 0.0, 0.0])


CORRIDOR = (-1.0, 1.0, 0.35)  # x from, x to, inner half-width [m]


def corridor() -> Problem:
    """A corridor along x (|x| <= 1, inner half-width 0.35 m) that is the only way from the
    upper left to the lower right (posts close the field on both sides of it); a pair 0.6 m
    apart with clearance 0.17 m is one formation wide in it."""
    posts = (_posts((-1.0, 0.45), (1.0, 0.45), 0.1, 0.1)
             + _posts((-1.0, -0.45), (1.0, -0.45), 0.1, 0.1)
             + _posts((0.0, 0.45), (0.0, 2.0), 0.1, 0.1)
             + _posts((0.0, -0.45), (0.0, -2.0), 0.1, 0.1))
    w = StaticMap(np.array(posts), np.zeros((0, 5)), (-2.5, 2.5, -2.0, 2.0))
    pair = Footprint(np.array([[-0.3, 0.0], [0.3, 0.0]]), 0.17)
    return w, pair, np.array([-1.8, 1.2, 0.0]), np.array([1.8, -1.2, 0.0])


def enclosed_goal() -> Problem:
    """The goal lies inside a closed ring of posts: no path exists."""
    ring = [(1.2 + 0.6 * np.cos(a), 0.6 * np.sin(a), 0.1)
            for a in np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)]
    w = StaticMap(np.array(ring), np.zeros((0, 5)), (-2.5, 2.5, -2.0, 2.0))
    tri = np.array([[0.1, 0.0], [-0.05, 0.087], [-0.05, -0.087]])
    return w, Footprint(tri, 0.1), np.array([-1.5, 0.0, 0.0]), np.array([1.2, 0.0, 0.0])


MAPS = {"gap_wall": gap_wall, "u_pocket": u_pocket, "corridor": corridor}
