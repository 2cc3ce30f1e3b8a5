"""The group's share of a robot's nominal input (issue 11, docs/DESIGN.md "Liveness"):
what blocks the group, seen from its consensus centroid with its shape, the slide along
static obstacles it touches (`project_out`) and the circulation (`circulation`). Pure
arithmetic on the robot's static parameters and the tick's data; agents/circulation.py
holds the rules. World frame, metres, seconds."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from agents.circulation import (
    Blocker,
    circle_blocker,
    circulation,
    ellipse_blocker,
    project_out,
    side_spin,
    strip_gate,
)
from agents.params import EllipseSpec, RobotParams

FloatArray = NDArray[np.float64]


def _raw(params: RobotParams, x: float, y: float) -> list[Blocker]:
    """The static obstacles (circles, then ellipses) seen from (x, y) [m], not grown."""
    out = [circle_blocker(x, y, o[0][0], o[0][1], o[1], 0.0) for o in params.obstacles]
    out += [ellipse_blocker(x, y, e[0][0], e[0][1], e[1], e[2], e[3], 0.0)
            for e in params.obstacle_ellipses]
    return out


def _reached(raw: list[Blocker], params: RobotParams, theta: float) -> list[Blocker]:
    """Objects seen from the centroid, their clearance reduced by how far the group,
    rotated by theta [rad], reaches towards each (its start shape's support, plus the
    body)."""
    shape = params.group_shape
    return [Blocker(b.clearance - shape.reach(theta, b.nx, b.ny), b.nx, b.ny) for b in raw]


def static_blockers(params: RobotParams, c: FloatArray, theta: float) -> list[Blocker]:
    """The static obstacles as they block the group at centroid c (2,) [m], rotated by
    theta [rad] (circles, then ellipses); circles gated by how much they lie across the
    group's straight way to the goal (`strip_gate`)."""
    cx, cy = float(c[0]), float(c[1])
    out = _reached(_raw(params, cx, cy), params, theta)
    gx, gy = params.goal_centroid[0] - cx, params.goal_centroid[1] - cy
    dist = math.hypot(gx, gy)
    if dist < 1e-9:
        return out
    e = (gx / dist, gy / dist)
    shape = params.group_shape
    # Circles are posts a group may fit between: gated by the strip. Ellipses (walls) keep
    # the normal's test: a group goes round a wall as a body (measured on ellipse_wall:
    # with the strip gate its centroid passed the wall's end and pulled the rear members
    # onto it).
    n = len(params.obstacles)
    px, py = -e[1], e[0]  # across the way
    gated = []
    for b, (centre, radius) in zip(out[:n], params.obstacles, strict=True):
        side = 1.0 if (centre[0] - cx) * px + (centre[1] - cy) * py >= 0.0 else -1.0
        reach = shape.reach(theta, -side * px, -side * py)
        gated.append(b._replace(gate=strip_gate(c, e, dist, centre, radius, reach),
                                spin=side_spin(c, e, centre)))
    return gated + out[n:]


def group_velocity(params: RobotParams, point: FloatArray, centroid: FloatArray,
                   theta: float, static: list[Blocker],
                   ellipses: Sequence[EllipseSpec], goal: FloatArray | None = None
                   ) -> tuple[float, float]:
    """The circulation w [m/s] (agents/circulation.py) added to the nominal input: the
    group's (from its centroid, about `static`, the `static_blockers`, and the other
    groups' ellipses as the filter sees them) plus, with `own_circulation`, the robot's own
    about the static obstacles from its point (a member hooked on an obstacle's end that
    the centroid has already passed). goal: (2,) [m] where the group heads (None: its goal
    centroid; a route's reference centroid, for which there is no own circulation: the
    route already goes round the static obstacles)."""
    rule = params.circulation
    if rule is None:
        return 0.0, 0.0
    cx, cy = float(centroid[0]), float(centroid[1])
    # A group whose ellipse lies farther than the circulation's range beyond the group's
    # reach adds nothing (its clearance >= its centre's distance - its major semi-axis -
    # our largest reach; 1 nm more, so that rounding cannot matter): left out before any
    # arithmetic, so w is the same to the bit and a robot of a large fleet does not work
    # through every far group each tick.
    far = rule.range_m + params.group_shape.max_reach() + 1e-9
    near = [e for e in ellipses
            if math.hypot(cx - e[0][0], cy - e[0][1]) - max(e[1], e[2]) < far]
    others = _reached([ellipse_blocker(cx, cy, e[0][0], e[0][1], e[1], e[2], e[3], 0.0)
                       for e in near], params, theta)
    heading = params.goal_centroid if goal is None else _toward(centroid, goal,
                                                                params.goal_centroid)
    wx, wy = circulation(rule, centroid, heading, static + others)
    own = params.own_circulation
    if goal is None and own is not None and (params.obstacles or params.obstacle_ellipses):
        ox, oy = circulation(own, point, params.goal,
                             _raw(params, float(point[0]), float(point[1])))
        wx, wy = wx + ox, wy + oy
    return wx, wy


def _toward(c: FloatArray, target: FloatArray, goal: FloatArray) -> FloatArray:
    """A point (2,) [m] in the direction of target from c (2,) [m], as far from c as the
    goal is: the circulation's "ahead" follows the route, its fade-out near the goal
    (`circulation`) still reads the distance to the goal."""
    dx, dy = float(target[0] - c[0]), float(target[1] - c[1])
    d = math.hypot(dx, dy)
    if d < 1e-9:
        return goal
    far = math.hypot(float(goal[0] - c[0]), float(goal[1] - c[1]))
    return np.array([float(c[0]) + dx / d * far, float(c[1]) + dy / d * far])


def group_nominal(params: RobotParams, u_nom: FloatArray, point: FloatArray,
                  centroid: FloatArray | None, ellipses: Sequence[EllipseSpec],
                  target: FloatArray | None = None) -> tuple[FloatArray, tuple[float, float]]:
    """(u_nom (2,) [m/s] with the group's share, w (2,) [m/s] the circulation added): the
    group's disc slides along the static obstacles it touches (every member projects along
    the same normals), then the circulation is added. point: (2,) [m] own point; centroid:
    (2,) [m] the consensus estimate (None: nothing changes); ellipses: the other groups;
    target: (2,) [m] the reference centroid of the group's route (None: no route). A group
    on a route circulates about the other groups only: its route goes round the static
    obstacles, and their vortices would push it off it."""
    if params.circulation is None or centroid is None:
        return u_nom, (0.0, 0.0)
    theta = params.group_shape.orientation(point, centroid)
    if target is not None:
        w = group_velocity(params, point, centroid, theta, [], ellipses, target)
        return np.array([float(u_nom[0]) + w[0], float(u_nom[1]) + w[1]]), w
    static = static_blockers(params, centroid, theta)  # once: the slide and the circulation
    ux, uy = project_out(params.circulation, (float(u_nom[0]), float(u_nom[1])), static)
    w = group_velocity(params, point, centroid, theta, static, ellipses)
    return np.array([ux + w[0], uy + w[1]]), w
