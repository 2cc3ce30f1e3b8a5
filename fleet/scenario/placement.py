"""Placement rules of a resolved scenario (docs/SCENARIO.md, "Placement"): where the robots
start and where their goals are, against the field, the obstacles, the other groups' start
ellipses and each other's bodies.

Points and bodies. The CBFs act on look-ahead points (eq. 13), so start and goal look-ahead
points are checked against the field and the obstacles. A robot's body is the disc of
`robot.radius_m` [m] around its wheel centre (`start[:2]`). An obstacle's size is the
paper's safety radius R_s, which already includes the robot's size (R_s = 0.3 m around a
0.2 m obstacle, with a 0.105 m robot), so the body is clear of the physical obstacle when the
wheel centre is outside the obstacle as written (h >= 0): that is the start body rule. Two
bodies overlap when their wheel centres are closer than 2 * radius_m. Goals are points only:
the heading a robot arrives with is not part of the scenario.

With `controller.body_rows` (fleet.scenario.bodies) the rows the look-ahead point must
satisfy are grown; start and goal points are checked against the grown rows (obstacles
grown by lookahead_m, the field shrunk to max(margin_m, radius_m + lookahead_m); starts
also against the other groups' start ellipses as grown), so that a scenario whose start
breaks a row, or whose goal no row-abiding point can reach, is an error naming it."""

from __future__ import annotations

from typing import Any

import numpy as np

from fleet.geometry import ellipse_h, enlarge_ellipse
from fleet.scenario.bodies import body_growths
from fleet.scenario.fail import Fail
from fleet.scenario.schema import Field2D, Group, Robot, Scenario

Box = tuple[float, float, float, float]  # x0, x1, y0, y1 [m]: the field less margin_m


def check_placement(scn: Scenario, fail: Fail) -> None:
    """Start and goal look-ahead points inside the field and outside every obstacle; start
    bodies clear of every obstacle; starts outside the other groups' start ellipses; no two
    start bodies overlapping. The first broken rule is the error, robot by robot in file
    order. A goal derived from its group's goal is reported against that goal."""
    ellipses = []
    for g in scn.groups:
        pts = np.array([scn.lookahead_point(r.start) for r in g.robots])
        c = pts.mean(axis=0)
        ellipses.append((g.id, float(c[0]), float(c[1]), g.ellipse))
    growths = body_growths(scn)
    for k, g in enumerate(scn.groups):
        grown = growths[g.id]
        box = _inner_box(scn.field, grown.field_margin_m)
        plain = _inner_box(scn.field, scn.field.margin_m)
        for i, rob in enumerate(g.robots):
            rp = f"groups[{k}].robots[{i}]"
            p = scn.lookahead_point(rob.start)
            where = ("start", f"{rp}.start", list(rob.start), "")
            # the rules as written first (their messages are the plainer), then the grown ones
            _check_point(scn, plain, p, where, fail, grown=False)
            _check_body_obstacles(scn, rob, rp, fail)
            _check_point(scn, box, p, where, fail)
            if rob.goal is not None:
                _check_point(scn, box, rob.goal, _goal_source(g, k, i, rob), fail)
            for gid, cx, cy, el in ellipses:
                if gid == g.id or el.a is None or el.b is None or el.theta0 is None:
                    continue
                _, ga, gb, _ = enlarge_ellipse((cx, cy), el.a, el.b, el.theta0,
                                               grown.ellipse_m)
                if ellipse_h(p[0] - cx, p[1] - cy, ga, gb, el.theta0) < 0:
                    more = (f" grown by {grown.ellipse_m:.4g} m (controller.body_rows: "
                            "bodies of different groups kept 2 robot.radius_m apart)"
                            if grown.ellipse_m > 0.0 else "")
                    raise fail(
                        f"{rp}.start",
                        f"start look-ahead point ({p[0]:.4g}, {p[1]:.4g}) is "
                        f"inside group {gid!r}'s start ellipse{more} (h_avf < 0)",
                        list(rob.start),
                    )
    _check_bodies_apart(scn, fail)


def _inner_box(f: Field2D, margin: float) -> Box:
    return (f.x[0] + margin, f.x[1] - margin, f.y[0] + margin, f.y[1] - margin)


def _grown_h(scn: Scenario, s: int, q: Any, grown: bool) -> float:
    """h of obstacles[s] for point q [m] (< 0 inside), grown by the body rows' growth when
    `grown` and controller.body_rows."""
    obs = scn.obstacles[s]
    g = scn.robot.lookahead_m if grown and scn.controller.body_rows else 0.0
    if g == 0.0:
        return obs.h(q)
    dx, dy = q[0] - obs.centre[0], q[1] - obs.centre[1]
    if obs.shape == "circle":
        r = (obs.radius or 0.0) + g
        return dx * dx + dy * dy - r * r
    _, a, b, _ = enlarge_ellipse((0.0, 0.0), obs.a or 1.0, obs.b or 1.0, obs.theta, g)
    return float(ellipse_h(dx, dy, a, b, obs.theta))


def _goal_source(g: Group, k: int, i: int, rob: Robot) -> tuple[str, str, Any, str]:
    """(what, path, value, note) of robot i's goal: its own `goal` when the file gives it,
    else `groups[k].goal` (the goal it is derived from), with a note naming the derived
    field."""
    rp = f"groups[{k}].robots[{i}]"
    if g.goal is None:
        return "goal", f"{rp}.goal", list(rob.goal or ()), ""
    return "goal", f"groups[{k}].goal", g.goal, f" of robot {rob.id!r} ({rp}.goal, derived)"


def _check_point(scn: Scenario, box: Box, q: Any, where: tuple[str, str, Any, str],
                 fail: Fail, grown: bool = True) -> None:
    """A look-ahead point q (x, y) [m] inside the box and outside every obstacle (grown by
    the body rows when `grown`); `where` = (what the point is, the field path to report, its
    value, a note after the point)."""
    what, path, value, note = where
    x0, x1, y0, y1 = box
    body = grown and scn.controller.body_rows
    if not (x0 <= q[0] <= x1 and y0 <= q[1] <= y1):
        why = (f"the larger of field.margin_m = {scn.field.margin_m!r} and, for "
               f"controller.body_rows, robot.radius_m + robot.lookahead_m = "
               f"{scn.robot.radius_m + scn.robot.lookahead_m:.4g} m (the body inside)"
               if body else f"field.margin_m = {scn.field.margin_m!r}")
        raise fail(
            path,
            f"{what} look-ahead point ({q[0]:.4g}, {q[1]:.4g}){note} is outside the field "
            f"x [{x0:.4g}, {x1:.4g}], y [{y0:.4g}, {y1:.4g}] ({why} included)",
            value,
        )
    for s in range(len(scn.obstacles)):
        if _grown_h(scn, s, q, grown) < 0:
            how = (f" grown by robot.lookahead_m = {scn.robot.lookahead_m:g} m "
                   "(controller.body_rows: the wheel centre must stay outside it)"
                   if body else "")
            raise fail(
                path,
                f"{what} look-ahead point ({q[0]:.4g}, {q[1]:.4g}){note} is inside "
                f"obstacles[{s}]{how} (h < 0)",
                value,
            )


def _check_body_obstacles(scn: Scenario, rob: Robot, rp: str, fail: Fail) -> None:
    """The start body clear of every obstacle: its wheel centre outside the obstacle's
    safety region (which includes the robot's size; module docstring)."""
    w = rob.start[:2]
    for s, obs in enumerate(scn.obstacles):
        if obs.h(w) < 0:
            raise fail(
                f"{rp}.start",
                f"robot body (wheel centre ({w[0]:.4g}, {w[1]:.4g})) overlaps obstacles[{s}]: "
                "an obstacle's size is its safety radius, robot size included, so the wheel "
                "centre must be outside it too (h < 0)",
                list(rob.start),
            )


def _check_bodies_apart(scn: Scenario, fail: Fail) -> None:
    """No two start bodies overlap: wheel centres at least 2 * robot.radius_m [m] apart (the
    first overlapping pair in file order is reported against the later robot)."""
    where = [(f"groups[{k}].robots[{i}]", r) for k, g in enumerate(scn.groups)
             for i, r in enumerate(g.robots)]
    w = np.array([r.start[:2] for _, r in where], dtype=float).reshape(-1, 2)
    limit = 2.0 * scn.robot.radius_m
    for j in range(1, len(where)):
        gaps = np.hypot(w[:j, 0] - w[j, 0], w[:j, 1] - w[j, 1])
        close = np.flatnonzero(gaps < limit)
        if close.size:
            i = int(close[0])
            (pj, rj), (pi, ri) = where[j], where[i]
            raise fail(
                f"{pj}.start",
                f"robot body overlaps robot {ri.id!r}'s ({pi}.start): wheel centres "
                f"{gaps[i]:.4g} m apart < 2 * robot.radius_m = {limit:g} m",
                list(rj.start),
            )
