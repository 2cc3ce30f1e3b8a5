"""Resolution of a validated scenario: the cross-field rules, and every derived field filled
in (edges, distances, leader, ellipse a/b/theta0, theta_form, robot goals; docs/SCENARIO.md).
Each step is one small function; the geometry comes from fleet.geometry (and the margin
ellipse from fleet.scenario.margin). Every broken rule is one ScenarioError built by a Fail.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.geometry import (
    choose_leader,
    ellipse_h,
    hop_distances,
    principal_angle,
    rigidity_rank,
    to_frame,
    wrap_angle,
)
from fleet.scenario.aoi import check_area
from fleet.scenario.fail import Fail
from fleet.scenario.fault_checks import check_faults
from fleet.scenario.margin import ellipse_from_margin
from fleet.scenario.placement import check_placement
from fleet.scenario.ros2 import check_ros2
from fleet.scenario.schema import (
    LEADER_CENTROID_MIN_M,
    Controller,
    EllipseSpec,
    Group,
    Obstacle,
    Robot,
    Scenario,
    Vec2,
)

FloatArray = NDArray[np.float64]

# Derived values given back (a resolved scenario re-validated) must match this closely.
_DERIVED_TOL = 1e-9
# Explicit robot goals given alongside a group goal must match the derived ones [m].
_GOAL_TOL_M = 1e-6


def resolve(scn: Scenario, source: str = "<scenario>") -> Scenario:
    """Check the cross-field rules and return a new Scenario with every derived value filled
    in (edges, distances, leader, ellipse a/b/theta0, theta_form, robot goals). Idempotent:
    resolving a resolved scenario returns an equal one. `scn` is not modified."""
    fail = Fail(source)
    _check_globals(scn, fail)
    for k, obs in enumerate(scn.obstacles):
        _check_obstacle(obs, f"obstacles[{k}]", fail)
    # Finite but huge inputs (1e308) can overflow a derivation: no warning on stderr, the
    # derived value is checked instead (_check_derived_finite) and the rules reject it.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        memo: dict[tuple[bytes, float], tuple[float, float]] = {}
        groups = [_resolve_group(scn, g, k, fail, memo) for k, g in enumerate(scn.groups)]
        for k, g in enumerate(groups):
            _check_derived_finite(g, f"groups[{k}]", fail)
        out = scn.model_copy(update={"groups": groups})
        check_placement(out, fail)
    check_area(out, fail)
    check_faults(out, fail)
    check_ros2(out, fail)
    return out


def _check_derived_finite(g: Group, gp: str, fail: Fail) -> None:
    """Every derived number of a resolved group is finite; else the error names the fields
    it is derived from (finite inputs too large for floating point)."""
    el = g.ellipse
    derived = [("distances", v) for v in g.distances or []] + [
        ("ellipse", v) for v in (el.a, el.b, el.theta0) if v is not None
    ] + [("robots", v) for r in g.robots for v in (*(r.goal or ()), r.theta_form or 0.0)]
    bad = [name for name, v in derived if not math.isfinite(v)]
    if bad:
        raise fail(f"{gp}", f"derived {bad[0]} values are not finite: the start poses, ellipse "
                   "or goal of this group are too large for floating point", show=False)


def _check_globals(scn: Scenario, fail: Fail) -> None:
    """Field, rates, data age, unique ids, the look-ahead distance."""
    for axis in ("x", "y"):
        lo, hi = getattr(scn.field, axis)
        if not lo < hi:
            raise fail(f"field.{axis}", f"must be [min, max] with {axis}[0] < {axis}[1]", [lo, hi])
        if 2 * scn.field.margin_m >= hi - lo:
            raise fail("field.margin_m", f"leaves no room inside field.{axis}", scn.field.margin_m)
    r = scn.rates
    for fast, slow in (("plant_hz", "camera_hz"), ("camera_hz", "control_hz")):
        fv, sv = getattr(r, fast), getattr(r, slow)
        ratio = fv / sv  # inf when huge over tiny: not a multiple (and round(inf) raises)
        if not math.isfinite(ratio) or ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            raise fail(
                f"rates.{fast}",
                f"must be an integer multiple of rates.{slow} = {sv!r} (got ratio {ratio:g})",
                fv,
            )
    age = scn.controller.max_data_age_s
    if age is not None and age < scn.noise.latency_s + 1.0 / r.control_hz - 1e-9:
        raise fail(
            "controller.max_data_age_s",
            f"must be >= noise.latency_s + 1 / rates.control_hz = "
            f"{scn.noise.latency_s + 1.0 / r.control_hz:g} s (the age ellipses have by design)",
            age,
        )
    seen_groups: set[str] = set()
    seen_robots: dict[str, str] = {}
    for k, g in enumerate(scn.groups):
        if g.id in seen_groups:
            raise fail(f"groups[{k}].id", "duplicate group id", g.id)
        seen_groups.add(g.id)
        for i, rob in enumerate(g.robots):
            if rob.id in seen_robots:
                raise fail(
                    f"groups[{k}].robots[{i}].id",
                    f"duplicate robot id (already in group {seen_robots[rob.id]!r}); "
                    "robot ids must be unique across the scenario",
                    rob.id,
                )
            seen_robots[rob.id] = g.id
    ell = scn.robot.lookahead_m
    if not math.isfinite(ell):  # the schema only asks > 0; TOML can spell inf
        raise fail("robot.lookahead_m", "must be a finite number > 0 [m]", ell)


def _check_obstacle(obs: Obstacle, path: str, fail: Fail) -> None:
    """A circle has a radius only, an ellipse a >= b only."""
    if obs.shape == "circle":
        if obs.radius is None:
            raise fail(f"{path}.radius", "a circle obstacle needs radius > 0 [m]")
        if obs.a is not None or obs.b is not None:
            raise fail(f"{path}", "a circle obstacle takes radius, not a/b")
    else:
        if obs.a is None or obs.b is None:
            raise fail(f"{path}", "an ellipse obstacle needs a and b (a >= b > 0) [m]")
        if obs.b > obs.a:
            raise fail(f"{path}.b", f"must be <= a = {obs.a!r} (a is the major semi-axis)", obs.b)
        if obs.radius is not None:
            raise fail(f"{path}.radius", "an ellipse obstacle takes a/b, not radius", obs.radius)


@dataclass(frozen=True)
class _Shape:
    """One group's start shape, as every resolution step reads it."""

    path: str  # "groups[k]", the prefix of every error about this group
    group: Group
    ids: list[str]  # member ids in file order
    index: dict[str, int]  # member id -> row of pts
    pts: FloatArray  # (n, 2) start look-ahead points [m], world frame
    edges: list[tuple[str, str]]  # "complete" expanded, file order
    fail: Fail
    # ellipse_from_margin's axes by (start shape's bytes, margin), for this resolve call
    # only: a generated fleet repeats a few shapes (32x4: 2.7 s of start-up before)
    axes_memo: dict[tuple[bytes, float], tuple[float, float]]


def _start_points(scn: Scenario, g: Group, gp: str, fail: Fail) -> FloatArray:
    """(n, 2) look-ahead points [m], world frame, of the group's start poses."""
    pts = []
    for i, r in enumerate(g.robots):
        try:
            pts.append(scn.lookahead_point(r.start))
        except ValueError:
            raise fail(f"{gp}.robots[{i}].start", "must be finite [x m, y m, phi rad]",
                       list(r.start)) from None
    return np.array(pts, dtype=float)


def _check_edges(s: _Shape) -> None:
    """Edges join two different members, once each; the graph is connected."""
    gp, g, fail = s.path, s.group, s.fail
    seen: set[frozenset[str]] = set()
    for e, (a, b) in enumerate(s.edges):
        for end in (a, b):
            if end not in s.index:
                raise fail(
                    f"{gp}.edges[{e}]", f"robot {end!r} is not a member of group {g.id!r}", [a, b]
                )
        if a == b:
            raise fail(f"{gp}.edges[{e}]", "self loop (an edge joins two different robots)", [a, b])
        key = frozenset((a, b))
        if key in seen:
            raise fail(f"{gp}.edges[{e}]", "duplicate edge", [a, b])
        seen.add(key)
    n = len(s.ids)
    if n == 1 and s.edges:
        raise fail(f"{gp}.edges", "a single-robot group has no edges", [list(e) for e in s.edges])
    if n >= 2:
        hops = hop_distances(s.ids, s.edges, s.ids[0])
        if len(hops) < n:
            missing = [i for i in s.ids if i not in hops]
            raise fail(
                f"{gp}.edges",
                f"formation graph is not connected (cannot reach {missing})",
                show=False,
            )


def _resolve_distances(s: _Shape) -> list[float]:
    """Desired distances [m], aligned with the edges: the start shape's (between look-ahead
    points), or the given ones once checked against it."""
    gp, g, fail, edges = s.path, s.group, s.fail, s.edges
    # Rounded to 1e-12 m so that e.g. 0.9999999999999998 reads 1.0 (far below any tolerance).
    start_d = [
        round(float(np.linalg.norm(s.pts[s.index[a]] - s.pts[s.index[b]])), 12) for a, b in edges
    ]
    if g.distances is None:
        for e, d in enumerate(start_d):
            if d <= g.epsilon:
                raise fail(
                    f"{gp}.edges[{e}]",
                    f"start distance {d:.6g} m must be > epsilon = "
                    f"{g.epsilon!r} (robots too close)",
                    list(edges[e]),
                )
        return start_d
    distances = list(g.distances)
    if len(distances) != len(edges):
        raise fail(
            f"{gp}.distances",
            f"has {len(distances)} entries; must equal the number of edges ({len(edges)})",
            distances,
        )
    for e, (want, have) in enumerate(zip(distances, start_d, strict=True)):
        if want <= g.epsilon:
            raise fail(f"{gp}.distances[{e}]", f"must be > epsilon = {g.epsilon!r}", want)
        if abs(want - have) > g.epsilon:
            a, b = edges[e]
            raise fail(
                f"{gp}.distances[{e}]",
                f"start distance {a}-{b} between look-ahead "
                f"points is {have:.6g} m; must agree within epsilon = {g.epsilon!r}",
                want,
            )
    return distances


def _check_rigid(s: _Shape) -> None:
    """The formation graph is infinitesimally rigid at the start shape (rank 2n - 3)."""
    n = len(s.ids)
    if n < 2:
        return
    rank = rigidity_rank(s.pts, [(s.index[a], s.index[b]) for a, b in s.edges])
    if rank != 2 * n - 3:
        raise s.fail(
            f"{s.path}.edges",
            f"formation graph is not rigid at the start shape: rigidity "
            f"matrix rank {rank} < 2n-3 = {2 * n - 3} (add edges)",
            show=False,
        )


def _resolve_leader(s: _Shape, off_centre: Mapping[str, float], controller: Controller
                    ) -> str:
    """The given leader once checked, else fleet.geometry.choose_leader's; far enough from
    the centroid [m] (off_centre: member -> distance) to define the ellipse angle."""
    gp, g, fail, ids, n = s.path, s.group, s.fail, s.ids, len(s.ids)
    if g.leader is not None:
        if g.leader not in s.index:
            raise fail(f"{gp}.leader", f"not a member of group {g.id!r} (members {ids})", g.leader)
        leader = g.leader
    else:
        too_close = [rid for rid in ids if off_centre[rid] < LEADER_CENTROID_MIN_M]
        leader = choose_leader(ids, s.edges, too_close)
    if n >= 2 and off_centre[leader] < LEADER_CENTROID_MIN_M:
        raise fail(
            f"{gp}.leader",
            f"is {off_centre[leader]:.3g} m from the formation centroid; "
            f"must be >= {LEADER_CENTROID_MIN_M} m to define the ellipse angle",
            leader,
        )
    if (
        controller.dissemination == "direct"
        and len([1 for a, b in s.edges if leader in (a, b)]) != n - 1
    ):
        raise fail(
            "controller.dissemination",
            f"direct needs the leader {leader!r} of group "
            f"{g.id!r} adjacent to every member (use auto or consensus)",
            "direct",
        )
    return leader


def _resolve_ellipse(s: _Shape, uv: FloatArray, theta0: float) -> EllipseSpec:
    """Semi-axes a >= b [m] (given, or from the margin) and theta0 [rad] (the start shape's
    principal axis). uv (n, 2): the start points in the ellipse frame [m]."""
    gp, fail, el = s.path, s.fail, s.group.ellipse
    if el.theta0 is not None and abs(wrap_angle(el.theta0 - theta0)) > _DERIVED_TOL:
        raise fail(
            f"{gp}.ellipse.theta0",
            f"is derived from the start shape (PCA: {theta0!r}); omit it",
            el.theta0,
        )
    if (el.a is None) != (el.b is None):
        raise fail(f"{gp}.ellipse", "give both a and b, or margin", show=False)
    ax: float
    bx: float
    if el.a is not None and el.b is not None:
        ax, bx = el.a, el.b
        from_margin = _margin_axes(s, uv, el.margin) if el.margin is not None else None
        _check_axes(s, uv, (ax, bx), from_margin)
    elif el.margin is not None:
        ax, bx = _margin_axes(s, uv, el.margin)
    else:
        raise fail(f"{gp}.ellipse", "give a and b, or margin", show=False)
    return el.model_copy(update={"a": float(ax), "b": float(bx), "theta0": float(theta0)})


def _margin_axes(s: _Shape, uv: FloatArray, margin: float) -> tuple[float, float]:
    """ellipse_from_margin's semi-axes [m], or the error naming the margin when floating
    point cannot hold them (a finite but huge margin overflows the search)."""
    # the same shape, bit for bit, gets the same axes: a pure function of its inputs, so
    # every resolved value is the one computed without the memo
    key = (np.ascontiguousarray(uv).tobytes(), float(margin))
    memo = s.axes_memo.get(key)
    if memo is not None:
        return memo
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            ax, bx = ellipse_from_margin(uv, margin)
        except ValueError:
            ax = bx = math.inf
    if not (math.isfinite(ax) and math.isfinite(bx)):
        raise s.fail(f"{s.path}.ellipse.margin", "too large: the enclosing ellipse's axes "
                     "overflow floating point", margin)
    s.axes_memo[key] = (ax, bx)
    return ax, bx


def _check_axes(s: _Shape, uv: FloatArray, axes: tuple[float, float],
                from_margin: tuple[float, float] | None) -> None:
    """Given semi-axes (a, b) [m]: a >= b, agree with the margin if one is given too, a
    circle for a single robot, and enclose every start point uv (n, 2) [m]."""
    gp, fail, ax, bx = s.path, s.fail, axes[0], axes[1]
    if bx > ax:
        raise fail(
            f"{gp}.ellipse.b",
            f"must be <= a = {ax!r} (a is the major semi-axis, along "
            "the start shape's principal axis)",
            bx,
        )
    if from_margin is not None:
        a_m, b_m = from_margin
        if abs(ax - a_m) > _DERIVED_TOL or abs(bx - b_m) > _DERIVED_TOL:
            raise fail(
                f"{gp}.ellipse",
                f"give either a and b or margin, not both (margin "
                f"{s.group.ellipse.margin!r} gives a = {a_m:.6g}, b = {b_m:.6g})",
                show=False,
            )
    if len(s.ids) == 1 and ax != bx:
        raise fail(
            f"{gp}.ellipse.b", f"a single robot has no orientation: must equal a = {ax!r}", bx
        )
    # uv is already in the ellipse frame: h of eq. (7) with theta = 0
    outside = np.flatnonzero(ellipse_h(uv[:, 0], uv[:, 1], ax, bx, 0.0) > 1e-12)
    if outside.size:
        i = int(outside[0])
        u, v = uv[i]
        raise fail(
            f"{gp}.ellipse",
            f"a = {ax!r}, b = {bx!r} does not enclose robot "
            f"{s.ids[i]!r} of the start shape (centroid-frame point "
            f"({u:.4g}, {v:.4g}))",
            show=False,
        )


def _resolve_goals(s: _Shape, centroid: FloatArray, distances: Sequence[float]) -> list[Vec2]:
    """Every member's goal look-ahead point [m], world frame: the start shape moved to the
    group goal (centre, rotation about the centroid (2,) [m]), or the explicit goals once
    checked to keep every desired distance (within epsilon)."""
    gp, g, fail = s.path, s.group, s.fail
    explicit = [r.goal for r in g.robots]
    if g.goal is not None:
        rot = math.radians(g.goal.rotation_deg)
        c, sn = math.cos(rot), math.sin(rot)
        gc = g.goal.centre
        goals: list[Vec2] = []
        for p in s.pts:
            dx, dy = p - centroid
            goals.append((float(gc[0] + c * dx - sn * dy), float(gc[1] + sn * dx + c * dy)))
        for i, eg in enumerate(explicit):
            if eg is not None and math.dist(eg, goals[i]) > _GOAL_TOL_M:
                raise fail(
                    f"{gp}.robots[{i}].goal",
                    f"give either {gp}.goal or every robot's "
                    f"goal, not both (group goal gives {list(goals[i])})",
                    list(eg),
                )
        return goals
    missing = [s.ids[i] for i, eg in enumerate(explicit) if eg is None]
    if missing:
        raise fail(
            f"{gp}.goal",
            f"give {gp}.goal (centre, rotation_deg) or a goal for every "
            f"robot (missing for {missing})",
            show=False,
        )
    goals = [(float(eg[0]), float(eg[1])) for eg in explicit if eg is not None]
    for e, (ra, rb) in enumerate(s.edges):
        d = math.dist(goals[s.index[ra]], goals[s.index[rb]])
        if abs(d - distances[e]) > g.epsilon:
            raise fail(
                f"{gp}.robots[{s.index[rb]}].goal",
                f"goal distance {ra}-{rb} is {d:.6g} "
                f"m but the formation keeps {distances[e]:.6g} +/- {g.epsilon!r} m "
                "(unreachable)",
                list(goals[s.index[rb]]),
            )
    return goals


def _resolve_robots(s: _Shape, uv: FloatArray, off_centre: Mapping[str, float],
                    goals: Sequence[Vec2]) -> list[Robot]:
    """The members with their goal and theta_form [rad] (angle of the start point in the
    ellipse frame uv (n, 2) [m]; 0 for a robot at the centroid) filled in."""
    robots = []
    for i, rob in enumerate(s.group.robots):
        u, v = uv[i]
        tf = (
            wrap_angle(math.atan2(float(v), float(u)))
            if off_centre[rob.id] >= LEADER_CENTROID_MIN_M
            else 0.0
        )
        if rob.theta_form is not None and abs(wrap_angle(rob.theta_form - tf)) > _DERIVED_TOL:
            raise s.fail(
                f"{s.path}.robots[{i}].theta_form",
                f"is derived from the start shape ({tf!r}); omit it",
                rob.theta_form,
            )
        robots.append(rob.model_copy(update={"goal": goals[i], "theta_form": float(tf)}))
    return robots


def _resolve_group(scn: Scenario, g: Group, k: int, fail: Fail,
                   axes_memo: dict[tuple[bytes, float], tuple[float, float]]) -> Group:
    """The group with edges, distances, leader, ellipse, goals and theta_form derived and
    every rule checked (in this order: the first broken rule is the error)."""
    gp = f"groups[{k}]"
    ids = g.member_ids()
    s = _Shape(gp, g, ids, {rid: i for i, rid in enumerate(ids)},
               _start_points(scn, g, gp, fail), g.edge_list(), fail, axes_memo)
    _check_edges(s)
    distances = _resolve_distances(s)
    _check_rigid(s)
    centroid = s.pts.mean(axis=0)
    off_centre = {rid: float(np.linalg.norm(s.pts[s.index[rid]] - centroid)) for rid in ids}
    leader = _resolve_leader(s, off_centre, scn.controller)
    theta0 = principal_angle(s.pts)
    uv = to_frame(s.pts, centroid, theta0)
    ellipse = _resolve_ellipse(s, uv, theta0)
    goals = _resolve_goals(s, centroid, distances)
    return g.model_copy(
        update={
            "robots": _resolve_robots(s, uv, off_centre, goals),
            "edges": [(a, b) for a, b in s.edges],
            "distances": [float(d) for d in distances],
            "leader": leader,
            "ellipse": ellipse,
        }
    )
