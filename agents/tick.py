"""One control tick's decision, pure (docs/DESIGN.md "Time and the control tick"): the
inputs a tick gathered (`TickInputs`), the bookkeeping carried across ticks (`Motion`), and
`plan_tick`: the nominal input (14) along the group's route, the group's circulation and
the deadlock nudge, the safety filter QP (12), map (13) and the unicycle limits, into a
`TickPlan`. agents/robot.py gathers the inputs and publishes the plan."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agents.cbf import CbfScene, QPWorkspace, build_rows
from agents.cbf.qp import CbfError, nominal, solve_from
from agents.control import (
    nominal_input,
    point_velocity_from_unicycle,
    unicycle_from_point_velocity,
    update_still_timer,
)
from agents.group_nominal import group_nominal
from agents.params import EllipseSpec, RobotParams
from agents.right_of_way import hold_at
from agents.route import reference
from fleet.errors import SolverError

FloatArray = NDArray[np.float64]
Rate = tuple[tuple[float, float], float]  # centre velocity [m/s], theta rate [rad/s]


def scale_to_limits(v: float, omega: float, v_max: float, omega_max: float) -> tuple[float, float]:
    """Scale (v [m/s], omega [rad/s]) by one factor so |v| <= v_max and |omega| <= omega_max.

    Scaling both keeps the look-ahead point's velocity direction, so the scaled input is
    c * u with c in [0, 1]: a convex combination of the safe u and the always-safe 0, hence
    still satisfies every CBF row (clipping each separately would not)."""
    c = 1.0
    if abs(v) > v_max:
        c = min(c, v_max / abs(v))
    if abs(omega) > omega_max:
        c = min(c, omega_max / abs(omega))
    return v * c, omega * c


class SolveResult(Protocol):
    """What the robot reads of `agents.cbf.safe_input`'s result."""

    @property
    def u(self) -> FloatArray: ...

    @property
    def status(self) -> str: ...

    @property
    def slack(self) -> float: ...

    @property
    def solve_time_s(self) -> float: ...

    @property
    def h(self) -> Mapping[str, FloatArray]: ...

    @property
    def slack_by_family(self) -> Mapping[str, float]: ...


@dataclass(frozen=True)
class TickInputs:
    """Everything a tick's command depends on. point: (2,) [m] own look-ahead point; phi:
    heading [rad] of the pose acted on; hold: the trust policy asks for u = 0; neighbours:
    (point (2,) [m], desired distance [m]); ellipses / rates: the other groups (or robots
    of the all_pairs baseline) and their rates for the `moving` rule; centroid: (2,) [m]
    the consensus estimate of the group's centroid; velocities: the neighbours' reported
    point velocities [m/s], aligned with neighbours; centres: the other groups' latest
    ellipse centres (2,) [m] by group id (right of way)."""

    point: FloatArray
    phi: float
    hold: bool
    neighbours: list[tuple[FloatArray, float]]
    ellipses: list[EllipseSpec]
    rates: list[Rate]
    centroid: FloatArray | None = None
    velocities: list[tuple[float, float]] | None = None
    # the other groups' ellipse centres [m] by group id, for the right of way
    centres: Mapping[str, tuple[float, float]] | None = None


@dataclass(frozen=True)
class Motion:
    """Deadlock bookkeeping carried across ticks: the last commanded point speed [m/s] and
    how long [s] it has been below the deadlock threshold."""

    speed: float = 1.0
    still_s: float = 0.0
    progress: float = 0.0  # arc length [m] reached along the group's route


@dataclass(frozen=True)
class TickPlan:
    """The tick's decision: the point (2,) [m] it acts from, u_nominal (2,) [m/s] after any
    nudge, the filter's result, the safe u (2,) [m/s] and the unicycle command (v [m/s],
    omega [rad/s])."""

    point: FloatArray
    u_nominal: FloatArray
    nudged: bool
    result: SolveResult
    u: FloatArray
    v: float
    omega: float
    hold: bool
    u_applied: tuple[float, float] = (0.0, 0.0)
    progress: float = 0.0


def plan_tick(params: RobotParams, inputs: TickInputs, motion: Motion,
              solver: QPWorkspace) -> TickPlan:
    """Nominal input (14) (+ the group's circulation, + deadlock nudge), safety filter QP
    (12), map (13) and one scale factor for the unicycle limits. Pure but for the solver's
    workspace."""
    sc = params.sc
    ctl = sc.controller
    p = inputs.point
    goal, progress = params.goal, motion.progress
    target = None
    if params.route is not None:
        # every neighbour heard from (the list is in RobotParams.neigh order only then)
        whole = len(inputs.neighbours) == len(params.neigh_ids)
        pts = np.array([p, *(q for q, _ in inputs.neighbours)]) if whole else None
        held = hold_at(params.yields, motion.progress, inputs.centres or {},
                       params.yield_routes) if params.yields else None
        ref = reference(params.route, pts, motion.progress, held)
        goal, progress, target = ref.point, ref.progress, ref.centroid
    u_nom = nominal_input(p, goal, ctl.kp, ctl.speed_limit)
    u_nom, _ = group_nominal(params, u_nom, inputs.point, inputs.centroid, inputs.ellipses,
                             target)
    nudged = False
    if params.deadlock is not None:
        u_nom2 = params.deadlock.nudge(u_nom, p, goal, speed=motion.speed,
                                       still_s=motion.still_s)
        nudged = not np.array_equal(u_nom2, u_nom)
        u_nom = u_nom2
    if params.band_slowdown is not None:  # slow or hold while the band is strained
        u_nom = params.band_slowdown.apply(u_nom, p, inputs.neighbours)
    # Holding aims at u = 0 (feasible inside the safe set under the static rule, and it
    # keeps a stale edge rigid: trust.py) but still goes through the filter: when an
    # approaching ellipse (the `moving` rule) or a boundary makes standing still unsafe,
    # the robot takes the smallest safe input instead of waiting to be run into.
    t0 = time.perf_counter()
    hx, hy = nominal(np.zeros(2) if inputs.hold else u_nom)
    scene = CbfScene(
        p, inputs.neighbours, params.obstacles, inputs.ellipses,
        inputs.rates if ctl.group_avoidance == "moving" else None, params.obstacle_ellipses,
        inputs.velocities if params.shared_rows else None,
    )
    try:
        res = solve_from(build_rows(params.cbf, scene), hx, hy, solver, t0)
    except CbfError as exc:
        # the maths raises its own error (it may not import the CLI's tree); here it becomes
        # the run's: exit 6, "the QP solver failed" (README)
        raise SolverError(f"robot {params.id}: the QP solver failed: {exc}") from exc
    u = np.asarray(res.u)
    ell = sc.robot.lookahead_m
    v, om = unicycle_from_point_velocity(u, inputs.phi, ell)
    v, om = scale_to_limits(v, om, sc.robot.v_max, sc.robot.omega_max)
    ua = point_velocity_from_unicycle(v, om, inputs.phi, ell)
    return TickPlan(point=p, u_nominal=u_nom, nudged=nudged, result=res, u=u, v=v, omega=om,
                    hold=inputs.hold, u_applied=(float(ua[0]), float(ua[1])),
                    progress=progress)


def next_motion(motion: Motion, plan: TickPlan, params: RobotParams) -> Motion:
    """Holding is not a deadlock: the still timer only runs while the QP decides."""
    if plan.hold:
        return motion
    speed = float(math.hypot(plan.u[0], plan.u[1]))
    return Motion(speed=speed, still_s=update_still_timer(
        motion.still_s, speed, params.dt, params.sc.controller.deadlock_speed_m_s),
        progress=plan.progress)
