"""Plan a formation's centroid pose through a static map in SE(2), with OMPL.

The state is the pose (3,) [x m, y m, theta rad] of the formation's centroid and its rotation
from the start shape, world frame. A state is valid when every footprint point keeps its
clearance (planner.collide); a motion is valid when every state of its linear interpolation
(x, y, theta the short way) is, at steps that move no point more than `resolution_m`.

Determinism (every member of a group computes the same plan from the same data): the
straight line is tried first without OMPL; otherwise OMPL's process-wide seed generator is
reseeded with `seed` right before every object that owns a random generator (planner,
sampler, nearest-neighbour structure, simplifier) is built (one plan at a time per process),
so every call draws the same numbers whatever ran before; the planner stops on an iteration
count, not on wall time (time is only a safety net, reported as `timed_out`); the simplifier
runs bounded, random-but-seeded steps. Two fresh processes return bit-identical paths
(tests/unit).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from fleet.geometry import as_vector
from planner.collide import DistanceGrid, all_valid, interpolate_motion, states_valid
from planner.world import Footprint, StaticMap

FloatArray = NDArray[np.float64]

__all__ = ["Plan", "PlannerSettings", "densify", "path_length", "path_valid", "plan_formation"]

# The rotation weight of the SE(2) metric never drops below this [m] (a one-robot group).
_MIN_RADIUS_M = 1e-3


@dataclass(frozen=True)
class Plan:
    """A planned path and how it was found.

    path: (K, 3) [x m, y m, theta rad] centroid poses, world frame; path[0] = start,
        path[-1] = goal for "trivial" and "exact" (theta unwrapped: continuous, so path[-1, 2]
        is the goal's theta + 2 pi k), the state closest to the goal for "approximate", and
        only the start (K = 1) for "failed". Consecutive states are joined linearly (theta
        too), which is what was checked.
    status: "trivial" (the straight motion is free; OMPL not called), "exact" (found within
        max_iterations), "failed" (start or goal invalid, or max_iterations spent: the same
        answer on every machine) or "approximate" (max_time_s ran out first: timed_out,
        the result may differ between runs, treat it as a failure to be retried).
    escaped: the start itself was closer than clearance_m to an obstacle (a replan from
        where the safety filter stopped a group): path[1] is the nearest valid state of a
        fixed set around it (PlannerSettings.escape_m), and the step path[0] -> path[1] is
        the one motion not checked (it leaves the clearance band, the CBF-QP keeps it safe).
    solve_time_s: wall time of the whole call [s] (informative only; never decides).
    length_m: length of the centroid's path in the plane [m].
    rotation_rad: total rotation along the path, sum of |d theta| [rad].
    iterations: planner iterations used (0 for "trivial").
    timed_out: True when max_time_s, not the iteration budget, stopped the planner (then the
        result may differ from run to run; never for "trivial" or "exact").
    """

    path: FloatArray
    status: str
    solve_time_s: float
    length_m: float
    rotation_rad: float
    iterations: int
    timed_out: bool
    escaped: bool = False


def path_length(path: ArrayLike) -> tuple[float, float]:
    """(length in the plane [m], total |rotation| [rad]) of a path (K, 3)."""
    p = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    d = np.diff(p, axis=0)
    return float(np.sum(np.hypot(d[:, 0], d[:, 1]))), float(np.sum(np.abs(d[:, 2])))


def densify(path: ArrayLike, footprint: Footprint, step_m: float) -> FloatArray:
    """The path (K, 3) interpolated so that no footprint point moves more than step_m [m]
    between two consecutive states; the given states are kept. Returns (K', 3)."""
    p = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    r = footprint.radius_m()
    out = [p[:1]]
    for a, b in itertools.pairwise(p):
        seg = interpolate_motion(a, b, step_m, r)
        seg[:, 2] = a[2] + np.linspace(0.0, 1.0, len(seg)) * (b[2] - a[2])  # keep unwrapped
        out.append(seg[1:])
    return np.concatenate(out)


def path_valid(world: StaticMap, footprint: Footprint, path: ArrayLike, step_m: float
               ) -> bool:
    """True when every state of `densify(path, footprint, step_m)` is valid."""
    return bool(np.all(states_valid(world, footprint, densify(path, footprint, step_m))))


@dataclass(frozen=True)
class _Checker:
    """The validity tests OMPL calls back, over one map and footprint."""

    world: StaticMap
    footprint: Footprint
    step_m: float
    grid: DistanceGrid
    radius_m: float  # the footprint's radius [m]

    def state(self, s: Any) -> bool:
        q = np.array([[s.getX(), s.getY(), s.getYaw()]])
        return all_valid(self.world, self.footprint, q, self.grid)

    def motion(self, a: ArrayLike, b: ArrayLike) -> bool:
        qs = interpolate_motion(a, b, self.step_m, self.radius_m)
        return all_valid(self.world, self.footprint, qs, self.grid)


class _MotionValidator(ob.MotionValidator):
    """OMPL motion check: the whole interpolated motion tested in one vectorised call."""

    def __init__(self, si: Any, check: Callable[[ArrayLike, ArrayLike], bool]) -> None:
        super().__init__(si)
        self._check = check

    def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 (OMPL's name)
        return self._check((s1.getX(), s1.getY(), s1.getYaw()),
                           (s2.getX(), s2.getY(), s2.getYaw()))


def _resolution(world: StaticMap, footprint: Footprint, resolution_m: float) -> float:
    """Step [m] of a motion check: at most resolution_m, and at most the smallest obstacle
    half-width, so no obstacle fits between two checked discs (no thin wall is jumped)."""
    return min(resolution_m, world.smallest_feature_m(), max(footprint.clearance_m, 1e-3))


def _space(world: StaticMap, footprint: Footprint, step_m: float) -> Any:
    x0, x1, y0, y1 = world.field
    space = ob.SE2StateSpace()
    b = ob.RealVectorBounds(2)
    b.setLow(0, x0)
    b.setHigh(0, x1)
    b.setLow(1, y0)
    b.setHigh(1, y1)
    space.setBounds(b)
    # the metric |dp| + r |dtheta| bounds how far any footprint point moves
    space.setSubspaceWeight(1, max(footprint.radius_m(), _MIN_RADIUS_M))
    space.setLongestValidSegmentFraction(min(1.0, step_m / space.getMaximumExtent()))
    return space


def _state(space: Any, q: FloatArray) -> Any:
    s = space.allocState()
    s.setX(float(q[0]))
    s.setY(float(q[1]))
    yaw = math.remainder(float(q[2]), 2.0 * math.pi)
    # OMPL's SO(2) is [-pi, pi): a goal at exactly +pi is never reached by the tree (seen:
    # rotate_180 failed in 196 iterations, 179 degrees was found in 99)
    s.setYaw(-math.pi if yaw >= math.pi else yaw)
    return s


@dataclass(frozen=True)
class PlannerSettings:
    """How hard and how finely plan_formation searches.

    max_iterations: >= 1, RRTConnect iterations before it gives up; this, not wall time,
        ends a search, so the result is the same on any machine and load.
    range_m: > 0 [m], RRTConnect's longest tree edge in the metric |dp| + r |dtheta|
        (r = the footprint radius); 0.5 m halved the iterations of the gap test against
        OMPL's default (a fifth of the space's extent, ~1.9 m there).
    resolution_m: > 0 [m], largest step of any footprint point between two checked states
        of a motion (also capped by the smallest obstacle half-width and the clearance);
        between checks a point's clearance can shrink by at most c - sqrt(c^2 - (step/2)^2).
    grid_m: > 0 [m], spacing of the distance grid the checks read (collide.DistanceGrid):
        conservative, it may reject a state whose clearance is within grid_m sqrt(2) of
        clearance_m, never accept one that breaks it.
    simplify: shorten an exact path with OMPL's seeded PathSimplifier (reduceVertices,
        partialShortcutPath, reduceVertices).
    escape_m: >= 0 [m], how far from an invalid start the planner looks for a valid state to
        start from (Plan.escaped); 0: an invalid start fails.
    """

    max_iterations: int = 5000
    range_m: float = 0.5
    resolution_m: float = 0.01
    grid_m: float = 0.01
    simplify: bool = True
    escape_m: float = 0.3

    def __post_init__(self) -> None:
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ValueError(f"max_iterations must be an int >= 1, got {self.max_iterations!r}")
        for name in ("range_m", "resolution_m", "grid_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.escape_m, (int, float)) and 0.0 <= self.escape_m < math.inf):
            raise ValueError(f"escape_m must be a finite number >= 0, got {self.escape_m!r}")


def _solve(check: _Checker, ends: tuple[FloatArray, FloatArray], seed: int,
           cfg: PlannerSettings, max_time_s: float) -> tuple[FloatArray | None, str, int, bool]:
    """RRTConnect from start to goal, then seeded simplification. Returns (states (K, 3)
    with theta wrapped, or None; status; iterations; timed_out)."""
    ou.RNG.setSeed(seed)
    space = _space(check.world, check.footprint, check.step_m)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(check.state)
    mv = _MotionValidator(si, check.motion)
    si.setMotionValidator(mv)
    si.setup()
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(_state(space, ends[0]), _state(space, ends[1]))
    planner = og.RRTConnect(si)
    planner.setRange(cfg.range_m)
    planner.setProblemDefinition(pdef)
    planner.setup()
    count = [0]
    t_end = time.perf_counter() + max_time_s
    timed = [False]

    def stop() -> bool:
        count[0] += 1
        if time.perf_counter() > t_end:
            timed[0] = True
        return count[0] > cfg.max_iterations or timed[0]

    planner.solve(ob.PlannerTerminationCondition(stop))
    exact = pdef.hasExactSolution()
    # an exhausted iteration budget is a deterministic "failed"; only the time safety net
    # yields "approximate" (the path to the state closest to the goal)
    if not pdef.hasSolution() or not (exact or timed[0]):
        return None, "failed", count[0], timed[0]
    path = pdef.getSolutionPath()
    if exact and cfg.simplify:
        simp = og.PathSimplifier(si)
        simp.reduceVertices(path)
        simp.partialShortcutPath(path)
        simp.reduceVertices(path)
    states = np.array([[s.getX(), s.getY(), s.getYaw()] for s in path.getStates()])
    return states, ("exact" if exact else "approximate"), count[0], timed[0] and not exact


def _unwrap(states: FloatArray, theta0: float) -> FloatArray:
    """states (K, 3) with theta made continuous from theta0 [rad] (steps the short way)."""
    out = states.copy()
    out[0, 2] = theta0
    for k in range(1, len(out)):
        out[k, 2] = out[k - 1, 2] + math.remainder(states[k, 2] - out[k - 1, 2], 2.0 * math.pi)
    return out


def plan_formation(world: StaticMap, footprint: Footprint, start: ArrayLike, goal: ArrayLike,
                   *, seed: int, max_time_s: float = 1.0,
                   settings: PlannerSettings | None = None, grid: DistanceGrid | None = None
                   ) -> Plan:
    """Plan the formation's centroid pose from start to goal, each (3,) [x m, y m, theta rad]
    (theta: rotation from the footprint's start shape), world frame.

    seed: >= 1, the planner's random stream (same inputs and seed -> bit-identical plan).
    max_time_s: > 0, wall-time safety net [s]; reported as `timed_out`, never relied upon:
        set it well above the time max_iterations takes.
    settings: PlannerSettings (defaults when None).
    grid: a DistanceGrid of `world` with spacing settings.grid_m and cap_m >= clearance +
        2 grid_m, to reuse across plans on the same map; built (about 0.1 s) when None.
    Raises ValueError for malformed arguments; an unreachable or invalid goal, or a start
    with no valid state within escape_m, is status "failed", never an exception.
    """
    t0 = time.perf_counter()
    cfg = PlannerSettings() if settings is None else settings
    p, q = as_vector(start, 3, "start"), as_vector(goal, 3, "goal")
    if not (isinstance(seed, int) and seed >= 1):
        raise ValueError(f"seed must be an int >= 1, got {seed!r}")
    if not (float(max_time_s) > 0.0 and math.isfinite(float(max_time_s))):
        raise ValueError(f"max_time_s must be a finite number > 0, got {max_time_s!r}")
    if grid is None:
        grid = DistanceGrid.build(world, h=cfg.grid_m,
                                  cap_m=footprint.clearance_m + 2.0 * cfg.grid_m)
    check = _Checker(world, footprint, _resolution(world, footprint, cfg.resolution_m), grid,
                     footprint.radius_m())
    q = q.copy()
    q[2] = p[2] + math.remainder(q[2] - p[2], 2.0 * math.pi)
    if not states_valid(world, footprint, q[None, :], grid)[0]:
        return _plan(p[None, :], "failed", t0, (0, False, False))
    first = p
    if not states_valid(world, footprint, p[None, :], grid)[0]:
        found = _escape(check, p, cfg.escape_m)
        if found is None:
            return _plan(p[None, :], "failed", t0, (0, False, False))
        first = found
    escaped = first is not p
    if check.motion(first, q):
        path = np.stack((p, first, q)) if escaped else np.stack((p, q))
        return _plan(path, "trivial", t0, (0, False, escaped))
    # OMPL's seed generator is one per process: "reseed, build, solve, simplify" must not
    # interleave with another plan's, so plan_formation is not for concurrent threads (no
    # process of the fleet plans from two threads; a lock here would be module state).
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # reseeding logs an error after the first plan
    try:
        states, status, iters, timed = _solve(check, (first, q), seed, cfg, float(max_time_s))
    finally:
        ou.setLogLevel(level)
    if states is None:
        return _plan(p[None, :], status, t0, (iters, timed, escaped))
    path = _unwrap(states, float(first[2]))
    path[0] = first
    if status == "exact":
        path[-1, :2] = q[:2]  # OMPL's last state is the goal; its theta was unwrapped above
    if escaped:
        path = np.concatenate((p[None, :], path))
    return _plan(path, status, t0, (iters, timed, escaped))


def _escape(check: _Checker, p: FloatArray, escape_m: float) -> FloatArray | None:
    """The valid state nearest to an invalid start p (3,) in the metric |dp| + r |dtheta|,
    among a fixed set: rings every 0.02 m up to escape_m [m], 16 directions, rotations 0,
    +-0.1, +-0.2 rad (first one on ties). None when none is valid or escape_m is 0."""
    n = int(escape_m / 0.02 + 1e-9)
    if n < 1:
        return None
    r = 0.02 * np.arange(1, n + 1)
    ang = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    dth = np.array([0.0, 0.1, -0.1, 0.2, -0.2])
    rr, aa, tt = (g.ravel() for g in np.meshgrid(r, ang, dth, indexing="ij"))
    cand = np.column_stack((p[0] + rr * np.cos(aa), p[1] + rr * np.sin(aa), p[2] + tt))
    ok = states_valid(check.world, check.footprint, cand, check.grid)
    if not ok.any():
        return None
    cost = np.where(ok, rr + check.footprint.radius_m() * np.abs(tt), np.inf)
    return np.asarray(cand[int(np.argmin(cost))])


def _plan(path: FloatArray, status: str, t0: float, how: tuple[int, bool, bool]) -> Plan:
    """The Plan; how = (iterations, timed_out, escaped)."""
    length, rot = path_length(path)
    path.setflags(write=False)
    return Plan(path, status, time.perf_counter() - t0, length, rot, *how)
