"""How much the look-ahead point's collision rows are grown so that they keep the robot's BODY
clear (`controller.body_rows`, docs/DESIGN.md "Liveness and ground-truth safety"). Pure.

A body is the disc of r = `robot.radius_m` around the wheel centre w; the rows act on the
look-ahead point p = w + l (cos phi, sin phi), l = `robot.lookahead_m`, so |p - w| = l
exactly, whatever the heading. Hence (exact containment; conservative by at most l):
- obstacles (their size is R_s, robot size included: the body is clear when w is outside):
  p outside the obstacle grown by l (a circle R + l, an ellipse enlarged to contain every
  point within l, `enlarge_ellipse`) => w outside the obstacle;
- field: p at least r + l inside the field edges => w at least r inside (the body inside);
  `field.margin_m` already keeps p that far in, so the margin is max(margin_m, r + l);
- bodies of two robots: |p_i - p_j| >= 2 (r + l) => |w_i - w_j| >= 2 r. Another group's
  ellipse contains a disc of radius m_g (`disc_radius`) around each of its start look-ahead
  points, so growing it by max(0, 2 (r + l) - m_g) keeps the own point that far from the
  other group's points (as long as the group keeps its start shape: the band lets each point
  drift, see DESIGN); the all_pairs baseline's circles get radius >= 2 (r + l).
With body_rows off (the paper profile) every growth is 0 and the margin is margin_m.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fleet.geometry import ellipse_signed_distance, lookahead_point
from fleet.scenario.schema import Group, Scenario


@dataclass(frozen=True)
class BodyGrowth:
    """obstacle_m: every obstacle grown by this for the look-ahead point [m];
    field_margin_m: the look-ahead point's distance to the field edges [m] (before the
    estimate-error tightening); ellipse_m: every other group's ellipse enlarged by this on
    top of the trust margins [m]; robot_circle_m: the all_pairs baseline's radius per
    other-group robot [m]."""

    obstacle_m: float
    field_margin_m: float
    ellipse_m: float
    robot_circle_m: float


def pair_clearance_m(sc: Scenario) -> float:
    """2 (radius_m + lookahead_m) [m]: look-ahead points this far apart keep the two bodies
    (wheel centres 2 radius_m apart) clear."""
    return 2.0 * (sc.robot.radius_m + sc.robot.lookahead_m)


def disc_radius(sc: Scenario, group: Group) -> float | None:
    """The radius [m] of the largest disc around EVERY start look-ahead point of `group` that
    its ellipse (a, b, theta0 about the start centroid) contains; None when the ellipse is not
    resolved. For `ellipse = { margin = m }` it is m (to the 64-gon's 0.12 %)."""
    shape = _disc_shape(sc, group)
    return None if shape is None else _radius_of(shape)


# (offsets dx, dy of the start look-ahead points from their centroid as bytes, a, b, theta0):
# all that a group's disc radius depends on
_Shape = tuple[bytes, bytes, float, float, float]


def _disc_shape(sc: Scenario, group: Group) -> _Shape | None:
    el = group.ellipse
    if el.a is None or el.b is None or el.theta0 is None:
        return None
    pts = np.array([lookahead_point(r.start, sc.robot.lookahead_m) for r in group.robots])
    d = pts - pts.mean(axis=0)
    return (np.ascontiguousarray(d[:, 0]).tobytes(), np.ascontiguousarray(d[:, 1]).tobytes(),
            float(el.a), float(el.b), float(el.theta0))


def _radius_of(shape: _Shape) -> float | None:
    dx, dy, a, b, theta0 = shape
    with np.errstate(all="ignore"):  # absurd but finite shapes: no radius, no growth
        d = ellipse_signed_distance(np.frombuffer(dx), np.frombuffer(dy), a, b, theta0)
    m = float(np.min(-d))
    return m if np.isfinite(m) else None


def disc_radii(sc: Scenario) -> dict[str, float | None]:
    """`disc_radius` of every group of `sc`, by group id. Groups of one shape (the same
    ellipse and the same offsets of their start look-ahead points from their centroid, bit
    for bit: the inputs of the distance) share one computation, so the result is the same
    to the bit: 14 distances instead of 32 for the generated 32x4 grid, where each is 80
    bisection steps (1-4 ms here) and every robot computed all of them at its start."""
    memo: dict[_Shape, float | None] = {}
    out: dict[str, float | None] = {}
    for g in sc.groups:
        shape = _disc_shape(sc, g)
        if shape is None:
            out[g.id] = None
            continue
        if shape not in memo:
            memo[shape] = _radius_of(shape)
        out[g.id] = memo[shape]
    return out


def field_margin_m(sc: Scenario) -> float:
    """`BodyGrowth.field_margin_m` (the same for every group) without the other groups'
    disc radii: max(field.margin_m, radius_m + lookahead_m) with body_rows, else
    field.margin_m. A route's map needs only this (agents/params.py `_route_spec`, once per
    group and robot: through body_growth it cost every robot of a 32x4 fleet 1056 ellipse
    distances, about 3 s of CPU at start-up, before issue 24)."""
    if not sc.controller.body_rows:
        return sc.field.margin_m
    return max(sc.field.margin_m, sc.robot.radius_m + sc.robot.lookahead_m)


def body_growth(sc: Scenario, group: Group) -> BodyGrowth:
    """The growths for a robot of `group` (module docstring); all 0 with body_rows off."""
    return body_growths(sc, (group,))[group.id]


def body_growths(sc: Scenario, groups: Sequence[Group] | None = None,
                 radii: Mapping[str, float | None] | None = None) -> dict[str, BodyGrowth]:
    """`body_growth` of each of `groups` (None: every group of `sc`), by group id, with
    every group's disc radius computed once: O(c) ellipse distances for the whole
    scenario, not O(c) per group (check_placement at 64x4 computed 4096 before issue 24).
    `radii`: `disc_radii(sc)` when the caller has it already (a robot's parameters use it
    twice), else computed here."""
    ctl, f = sc.controller, sc.field
    todo = list(sc.groups if groups is None else groups)
    if not ctl.body_rows:
        off = BodyGrowth(0.0, f.margin_m, 0.0, ctl.robot_avoid_radius_m)
        return {g.id: off for g in todo}
    need = pair_clearance_m(sc)
    known = disc_radii(sc) if radii is None else radii
    out: dict[str, BodyGrowth] = {}
    for group in todo:
        grow = 0.0
        for gid, m in known.items():
            if m is not None and gid != group.id:
                grow = max(grow, need - m)
        out[group.id] = BodyGrowth(sc.robot.lookahead_m, field_margin_m(sc), grow,
                                   max(ctl.robot_avoid_radius_m, need))
    return out
