"""The group's route (issue 20): a formation path in SE(2) through the scenario's static map,
planned once from data every member shares to the bit (the scenario: obstacles, field, the
start shape and the goal pose), so every member holds the same route without a message,
and the reference each member tracks along it. Pure: numpy in, frozen results out. World
frame, metres, radians; a formation pose is (centroid x, centroid y, rotation of the start
shape about its centroid)."""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.right_of_way import Yield
from planner import (
    DistanceGrid,
    Footprint,
    Plan,
    PlannerSettings,
    StaticMap,
    fit_rotation,
    path_valid,
    plan_formation,
)
from planner.track import arc_lengths

FloatArray = NDArray[np.float64]
# the weight [m] of a rotation in the tracker's arc length (planner.track's default)
TRACK_RADIUS_M = 0.5


@dataclass(frozen=True)
class RouteSpec:
    """What a route is planned from. shape: (n_k, 2) start look-ahead points [m] of the
    group; goals: (n_k, 2) their goals [m]; clearances: [m] the clearance every point
    keeps from the static map, tried in order (the first that gives an exact plan wins);
    lookahead_m: how far [m] along the path the tracked reference runs ahead of the
    group; seed: the planner's seed (the scenario's)."""

    world: StaticMap
    shape: FloatArray
    goals: FloatArray
    clearances: tuple[float, ...]
    lookahead_m: float
    seed: int
    max_time_s: float = 30.0  # a safety net only: plans end on iterations (planner.se2)


@dataclass(frozen=True)
class GroupPlan:
    """A group's planned path. plan: the planner's result (path (K, 3) [x m, y m, theta
    rad]); offsets: (n_k, 2) [m] the start shape about its centroid; clearance_m: the
    clearance [m] the path keeps (the first of the spec's that gave a plan)."""

    plan: Plan
    offsets: FloatArray
    clearance_m: float


@dataclass(frozen=True)
class Route:
    """This robot's view of its group's route. group: the group's plan; me: this robot's
    index; goal: (2,) [m] its goal, tracked exactly once the reference reaches the end;
    lookahead_m [m]; neighbours: the indices of its graph neighbours (RobotParams.neigh
    order), whose points with its own tell the formation's rotation. The path's states
    and arc lengths are kept as plain floats too: `reference` runs every control tick on
    a handful of segments, where numpy's per-call cost is most of the work."""

    group: GroupPlan
    me: int
    goal: FloatArray
    lookahead_m: float
    neighbours: tuple[int, ...] = ()
    states: tuple[tuple[float, float, float], ...] = dataclasses.field(init=False)
    cum: tuple[float, ...] = dataclasses.field(init=False)  # the tracker's arc lengths [m]
    fit: tuple[tuple[float, float], ...] = dataclasses.field(init=False)
    fit_offset: tuple[float, float] = dataclasses.field(init=False)  # own start offset [m]
    # the mean start offset [m] of own and neighbours' points: where their fit puts the centroid
    fit_mean: tuple[float, float] = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        path = self.group.plan.path
        states = tuple((float(x), float(y), float(t)) for x, y, t in path)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "cum", tuple(float(v) for v in arc_lengths(path, TRACK_RADIUS_M)))
        idx = [self.me, *self.neighbours]
        src = self.group.offsets[idx]
        object.__setattr__(self, "fit", tuple((float(x), float(y))
                                              for x, y in src - src.mean(axis=0)))
        ox, oy = self.group.offsets[self.me]
        object.__setattr__(self, "fit_offset", (float(ox), float(oy)))
        n = len(idx)
        object.__setattr__(self, "fit_mean", (
            sum(float(self.group.offsets[i, 0]) for i in idx) / n,
            sum(float(self.group.offsets[i, 1]) for i in idx) / n))

    @property
    def plan(self) -> Plan:
        return self.group.plan

    @property
    def offsets(self) -> FloatArray:
        return self.group.offsets


@dataclass(frozen=True)
class Reference:
    """One tick's reference. point: (2,) [m] this robot's reference point; centroid: (2,)
    [m] the group's reference centroid; progress: [m] arc length reached along the path
    (never decreasing); at_end: the reference is the goal pose."""

    point: FloatArray
    centroid: FloatArray
    progress: float
    at_end: bool


def map_grid(world: StaticMap, clearances: tuple[float, ...]) -> DistanceGrid | None:
    """The distance grid every plan on `world` reads (its cap covers the largest
    clearance); None for a map without obstacles (nothing to look up)."""
    if not (world.circles.size or world.ellipses.size):
        return None
    cfg = PlannerSettings()
    return DistanceGrid.build(world, h=cfg.grid_m, cap_m=max(clearances) + 2.0 * cfg.grid_m)


def _poses(spec: RouteSpec) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(offsets (n_k, 2) [m] of the start shape about its centroid, start pose (3,), goal
    pose (3,)) of the group in `spec`."""
    c0 = spec.shape.mean(axis=0)
    g0 = spec.goals.mean(axis=0)
    offsets = spec.shape - c0
    theta = fit_rotation(offsets, spec.goals - g0)
    return offsets, np.array([c0[0], c0[1], 0.0]), np.array([g0[0], g0[1], theta])


def _straight(start: FloatArray, goal: FloatArray, status: str = "trivial") -> Plan:
    path = np.stack((start, goal))
    return Plan(path, status, 0.0, float(np.hypot(*(goal - start)[:2])),
                abs(float(goal[2] - start[2])), 0, False)


def given_plan(spec: RouteSpec, path: FloatArray, clearance_m: float) -> GroupPlan:
    """A group's plan from a path (K, 3) [x m, y m, theta rad] planned elsewhere (the run's
    resolved scenario: the same `plan_group` answer, computed once) or written by hand."""
    offsets, _, _ = _poses(spec)
    p = np.array(path, dtype=np.float64).reshape(-1, 3)
    seg = np.hypot(*np.diff(p[:, :2], axis=0).T)
    plan = Plan(p, "given", 0.0, float(seg.sum()),
                float(np.abs(np.diff(p[:, 2])).sum()), 0, False)
    return GroupPlan(plan, offsets, clearance_m)


def plan_group(spec: RouteSpec, grid: DistanceGrid | None) -> GroupPlan | None:
    """The group's path from its start shape's pose to its goal pose, or None when no
    clearance of the spec gives an exact (or trivial) plan: its robots then keep the
    straight-line nominal input (14). grid: `map_grid` of spec.world (None: no obstacles).
    The straight motion is tried at every clearance first (cheap, exact): a passage that
    only the smallest clearance fits is still the way, and the planner is not asked to
    prove that no wider way exists."""
    offsets, start, goal = _poses(spec)
    if grid is None:  # no obstacles: the field is convex, the straight motion is the plan
        return GroupPlan(_straight(start, goal), offsets, spec.clearances[0])
    cfg = PlannerSettings()
    step = min(cfg.resolution_m, spec.world.smallest_feature_m())
    for clearance in spec.clearances:
        if path_valid(spec.world, Footprint(offsets, clearance), np.stack((start, goal)), step):
            return GroupPlan(_straight(start, goal), offsets, clearance)
    for clearance in spec.clearances:
        plan = plan_formation(spec.world, Footprint(offsets, clearance), start, goal,
                              seed=spec.seed + 1, max_time_s=spec.max_time_s,
                              settings=cfg, grid=grid)
        if plan.status in ("trivial", "exact"):
            return GroupPlan(plan, offsets, clearance)
    return None


def rotation(route: Route, points: FloatArray) -> float | None:
    """The formation's rotation [rad] from its start shape, as this robot sees it: the
    rigid fit (2-D Kabsch, planner's `fit_rotation`) of its own and its neighbours' points
    (m + 1, 2) [m] (own first, then RobotParams.neigh order) to their start offsets; None
    with no neighbour."""
    return _rotation(route, _floats(points))


def _rotation(route: Route, pts: list[tuple[float, float]] | list[list[float]]) -> float | None:
    """`rotation` of points already in plain floats."""
    n = len(pts)
    if n < 2 or n != len(route.fit):
        return None
    mx = sum(p[0] for p in pts) / n
    my = sum(p[1] for p in pts) / n
    cross = dot = 0.0
    for (ox, oy), p in zip(route.fit, pts, strict=True):
        gx, gy = p[0] - mx, p[1] - my
        cross += ox * gy - oy * gx
        dot += ox * gx + oy * gy
    if abs(cross) < 1e-12 and abs(dot) < 1e-12:
        return None
    return math.atan2(cross, dot)


def _floats(points: FloatArray) -> list[tuple[float, float]] | list[list[float]]:
    """Points (m, 2) [m] as plain floats (one conversion; per-element numpy reads cost
    more than the fit's arithmetic)."""
    if isinstance(points, np.ndarray):
        out: list[list[float]] = points.tolist()
        return out
    return [(float(p[0]), float(p[1])) for p in points]


def _pose_at(route: Route, s: float) -> tuple[float, float, float]:
    """The pose at the tracker's arc length s [m] (planner.track.pose_at, in floats)."""
    st, cum = route.states, route.cum
    if s >= cum[-1]:
        return st[-1]
    if s <= 0.0:
        return st[0]
    k = bisect.bisect_right(cum, s) - 1
    seg = cum[k + 1] - cum[k]
    t = (s - cum[k]) / seg if seg > 0.0 else 1.0
    a, b = st[k], st[k + 1]
    return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2]))


def _project(route: Route, cx: float, cy: float, theta: float, lo: float, hi: float) -> float:
    """The tracker's arc length in [lo, hi] of the point of the path closest to (c, theta)
    in (x, y, r theta) (planner.track's projection, in floats; the first on ties)."""
    st, cum, r = route.states, route.cum, TRACK_RADIUS_M
    if len(st) < 2 or hi <= lo:
        return lo
    best, best_s = math.inf, lo
    for k in range(len(st) - 1):
        seg = cum[k + 1] - cum[k]
        if cum[k + 1] < lo or cum[k] > hi or seg <= 0.0:
            continue
        a, b = st[k], st[k + 1]
        th = a[2] + math.remainder(theta - a[2], 2.0 * math.pi)
        dx, dy, dt = b[0] - a[0], b[1] - a[1], r * (b[2] - a[2])
        qx, qy, qt = cx - a[0], cy - a[1], r * (th - a[2])
        t = (qx * dx + qy * dy + qt * dt) / (dx * dx + dy * dy + dt * dt)
        t_lo = min(1.0, max(0.0, (lo - cum[k]) / seg))
        t_hi = min(1.0, max(0.0, (hi - cum[k]) / seg))
        t = min(t_hi, max(t_lo, t))
        d = math.sqrt((t * dx - qx) ** 2 + (t * dy - qy) ** 2 + (t * dt - qt) ** 2)
        if d < best:
            best, best_s = d, cum[k] + t * seg
    return max(lo, min(hi, best_s))


def carrot_of(route: Route, cx: float, cy: float, theta: float, progress: float
              ) -> tuple[tuple[float, float, float], float, bool]:
    """planner.track.carrot on the route, in floats: (the reference pose, the new
    progress [m], whether the reference is the path's end)."""
    total = route.cum[-1]
    lead = route.lookahead_m
    s0 = min(max(progress, 0.0), total)
    s = _project(route, cx, cy, theta, s0, min(s0 + max(4.0 * lead, 0.5), total))
    if s + lead >= total:
        return route.states[-1], s, True
    return _pose_at(route, s + lead), s, False


def formation_pose(route: Route, points: FloatArray) -> tuple[float, float, float] | None:
    """The formation's pose (centroid x [m], y [m], rotation [rad]) from this robot's own
    and its neighbours' points (m + 1, 2) [m] (own first, then RobotParams.neigh order):
    the rigid fit of their start offsets (`rotation`), the centroid where that fit puts
    it. Local data of this tick only: unlike the consensus estimate, it neither lags nor
    drifts when messages are lost (paper_s1 under 20 % loss on every link stalled on the
    consensus centroid, measured). None with no neighbour; a group of one robot gives its
    point and rotation nan (the route's)."""
    n = len(points)
    if n == 1 and len(route.fit) == 1:  # a group of one: its point, the route's rotation
        ox, oy = route.fit_offset
        return (float(points[0][0]) - ox, float(points[0][1]) - oy, math.nan)
    pts = _floats(points)
    th = _rotation(route, pts)
    if th is None:
        return None
    mx = sum(q[0] for q in pts) / n
    my = sum(q[1] for q in pts) / n
    ox, oy = route.fit_mean
    co, si = math.cos(th), math.sin(th)
    return (mx - (co * ox - si * oy), my - (si * ox + co * oy), th)


def reference(route: Route, points: FloatArray | None, progress: float,
              hold: Yield | None = None) -> Reference:
    """The reference of this tick from the own and neighbours' points (m + 1, 2) [m] of
    this tick (`formation_pose`; None, or a neighbour missing: the reference stays where
    progress left it), the progress [m] of the previous tick, and hold: the right of way
    that holds the group this tick (agents/right_of_way.py; None: none): the reference
    then stops at its wait point, and once the group has come that far (within the
    reference's lead) the robot waits at the siding."""
    here = None if points is None else formation_pose(route, points)
    cx, cy, th = _pose_at(route, progress) if here is None else here
    if math.isnan(th):
        th = _pose_at(route, progress)[2]
    pose, progress, at_end = carrot_of(route, cx, cy, th, progress)
    if at_end and hold is None:
        return Reference(route.goal, np.array(pose[:2]), progress, True)
    if hold is not None:
        # a group held short of a passage has not entered it, wherever its centroid's
        # projection (from the siding) falls: progress stays at the wait point at most
        progress = min(progress, hold.wait_s)
        if progress + route.lookahead_m > hold.wait_s:
            pose = hold.siding
    x, y, th = pose
    co, si = math.cos(th), math.sin(th)
    ox, oy = route.fit_offset
    return Reference(np.array([x + co * ox - si * oy, y + si * ox + co * oy]),
                     np.array([x, y]), progress, False)
