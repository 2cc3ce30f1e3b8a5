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


def _reached(raw: list[Blocker], params: RobotParams, point: FloatArray,
             c: FloatArray) -> list[Blocker]:
    """Objects seen from the centroid c (2,) [m], their clearance reduced by how far the
    group reaches towards each (its rotated start shape's support, plus the body)."""
    shape = params.group_shape
    theta = shape.orientation(point, c)
    return [Blocker(b.clearance - shape.reach(theta, b.nx, b.ny), b.nx, b.ny) for b in raw]


def static_blockers(params: RobotParams, point: FloatArray, c: FloatArray) -> list[Blocker]:
    """The static obstacles as they block the group at centroid c (2,) [m] (circles, then
    ellipses); circles gated by how much they lie across the group's straight way to the
    goal (`strip_gate`)."""
    cx, cy = float(c[0]), float(c[1])
    raw = [circle_blocker(cx, cy, o[0][0], o[0][1], o[1], 0.0) for o in params.obstacles]
    raw += [ellipse_blocker(cx, cy, e[0][0], e[0][1], e[1], e[2], e[3], 0.0)
            for e in params.obstacle_ellipses]
    out = _reached(raw, params, point, c)
    gx, gy = params.goal_centroid[0] - cx, params.goal_centroid[1] - cy
    dist = math.hypot(gx, gy)
    if dist < 1e-9:
        return out
    e = (gx / dist, gy / dist)
    shape = params.group_shape
    theta = shape.orientation(point, c)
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


def blockers(params: RobotParams, point: FloatArray, c: FloatArray,
             ellipses: Sequence[EllipseSpec]) -> list[Blocker]:
    """What may block the group at centroid c (2,) [m]: the static obstacles and the other
    groups' ellipses (as the filter sees them)."""
    cx, cy = float(c[0]), float(c[1])
    raw = [ellipse_blocker(cx, cy, e[0][0], e[0][1], e[1], e[2], e[3], 0.0)
           for e in ellipses]
    return static_blockers(params, point, c) + _reached(raw, params, point, c)


def own_blockers(params: RobotParams, p: FloatArray) -> list[Blocker]:
    """The static obstacles seen from the robot's own point p (2,) [m], not grown."""
    px, py = float(p[0]), float(p[1])
    out = [circle_blocker(px, py, o[0][0], o[0][1], o[1], 0.0) for o in params.obstacles]
    out += [ellipse_blocker(px, py, e[0][0], e[0][1], e[1], e[2], e[3], 0.0)
            for e in params.obstacle_ellipses]
    return out


def group_velocity(params: RobotParams, point: FloatArray, centroid: FloatArray | None,
                   ellipses: Sequence[EllipseSpec]) -> tuple[float, float]:
    """The circulation w [m/s] (agents/circulation.py) added to the nominal input: the
    group's (from its centroid, every object grown by the group radius) plus, with
    `own_circulation`, the robot's own about the static obstacles (a member hooked on an
    obstacle's end that the centroid has already passed); (0, 0) when it is off."""
    rule = params.circulation
    if rule is None or centroid is None:
        return 0.0, 0.0
    wx, wy = circulation(rule, centroid, params.goal_centroid,
                         blockers(params, point, centroid, ellipses))
    own = params.own_circulation
    if own is not None and (params.obstacles or params.obstacle_ellipses):
        ox, oy = circulation(own, point, params.goal, own_blockers(params, point))
        wx, wy = wx + ox, wy + oy
    return wx, wy


def group_nominal(params: RobotParams, u_nom: FloatArray, point: FloatArray,
                  centroid: FloatArray | None, ellipses: Sequence[EllipseSpec]
                  ) -> tuple[FloatArray, tuple[float, float]]:
    """(u_nom (2,) [m/s] with the group's share, w (2,) [m/s] the circulation added): the
    group's disc slides along the static obstacles it touches (every member projects along
    the same normals), then the circulation is added. point: (2,) [m] own point; centroid:
    (2,) [m] the consensus estimate (None: nothing changes); ellipses: the other groups."""
    if params.circulation is None or centroid is None:
        return u_nom, (0.0, 0.0)
    ux, uy = project_out(params.circulation, (float(u_nom[0]), float(u_nom[1])),
                         static_blockers(params, point, centroid))
    w = group_velocity(params, point, centroid, ellipses)
    return np.array([ux + w[0], uy + w[1]]), w
