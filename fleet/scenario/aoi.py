"""The area-of-interest grid of a scenario (issue 24, `controller.ellipse_sharing =
"area"`): the cell side, hysteresis width and subscription hold derived from the scenario
alone, so that every process of a run computes the same grid (fleet.aoi has the cell
maths; docs/DESIGN.md, "Ellipses by area of interest", the proof and its assumptions).

The reach R [m] between two groups' ellipse centres beyond which neither group's rows or
circulation can use the other's ellipse, plus what a receiver moves while its
subscription lags (`AreaBudget` names every term):

    R = own_extent + max(row_reach, circulation_reach) + closing
    own_extent        the largest semi-major axis of any group's own ellipse: every point
                      of a group lies in its ellipse (the paper's premise)
    row_reach         per sender, `fleet.aoi.row_reach_m` of its ellipse as the receivers'
                      rows see it (enlarged by the rows' margin and the largest trust
                      enlargement), for the QP's box speed and the `moving` rule's rates
    circulation_reach a' + circulation_range_m + the group's largest reach
                      (agents/group_nominal.py leaves farther ellipses out, exactly)
    closing           s (2 lambda + dt): how far a receiver's centre moves between the
                      tick whose neighbourhood is surely in force and the last tick that
                      uses the ellipse (lambda: the data-age bound, dt: the control period)

The rows' margins repeat agents/params.py's formulas (fleet may not import agents);
tests/unit/test_aoi.py checks they agree with RobotParams on real scenarios.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fleet.aoi import AreaGrid, cell_size_m, closing_m, hold_ticks, row_reach_m
from fleet.geometry import enlarge_ellipse, lookahead_point, point_speed_bound
from fleet.scenario.bodies import body_growths
from fleet.scenario.fail import Fail
from fleet.scenario.schema import LEADER_CENTROID_MIN_M, Group, Scenario

__all__ = ["AreaBudget", "area_budget", "area_grid", "check_area", "data_age_bound_s"]


@dataclass(frozen=True)
class AreaBudget:
    """Every term of the grid [m, s, ticks] (module docstring): the cell side is
    reach_m + 2 hysteresis_m; hold: ticks a cell stays subscribed after it stopped being
    wanted; speed_m_s: the point speed bound s; latency_s: lambda; period_s: dt."""

    own_extent_m: float
    row_reach_m: float
    circulation_reach_m: float
    closing_m: float
    reach_m: float
    hysteresis_m: float
    cell_m: float
    hold: int
    speed_m_s: float
    latency_s: float
    period_s: float

    @property
    def use_reach_m(self) -> float:
        """R_use [m]: own extent + max(row, circulation reach), the reach without the
        closing term: a pair of centres farther apart uses nothing of each other."""
        return self.reach_m - self.closing_m

    def terms(self) -> str:
        """One line naming each term, for errors and logs."""
        return (f"cell {self.cell_m:.4g} m = reach {self.reach_m:.4g} (own ellipse "
                f"{self.own_extent_m:.4g} + max(row {self.row_reach_m:.4g}, circulation "
                f"{self.circulation_reach_m:.4g}) + closing {self.closing_m:.4g}) + 2 x "
                f"hysteresis {self.hysteresis_m:.4g}; hold {self.hold} ticks")


def data_age_bound_s(sc: Scenario) -> float:
    """lambda [s]: controller.max_data_age_s, or its default (camera latency + 2 control
    periods, agents.trust.default_max_age): older data is not trusted, the robot holds."""
    age = sc.controller.max_data_age_s
    return age if age is not None else sc.noise.latency_s + 2.0 / sc.rates.control_hz


def _speed(sc: Scenario) -> float:
    rm = sc.robot
    return point_speed_bound(rm.v_max, rm.omega_max, rm.lookahead_m, sc.controller.u_box)


def _start_offsets(sc: Scenario, g: Group) -> np.ndarray:
    """(n, 2) [m] start look-ahead points of `g` less their centroid."""
    pts = np.array([lookahead_point(r.start, sc.robot.lookahead_m) for r in g.robots])
    return pts - pts.mean(axis=0)


def _axes(g: Group) -> tuple[float, float]:
    a, b = g.ellipse.a, g.ellipse.b
    if a is None or b is None:
        raise ValueError(f"group {g.id}: ellipse not resolved (load the scenario first)")
    return float(a), float(b)


def _theta_rate(sc: Scenario, g: Group, speed: float) -> float:
    """Bound [rad/s] on g's ellipse angle rate: theta follows the leader's point about the
    centroid estimate, both moving at <= speed, at least r apart (the smallest start
    distance of any member, a possible leader, less the band): 2 speed / r. A lone robot's
    angle is fixed."""
    if len(g.robots) < 2:
        return 0.0
    r = float(np.min(np.hypot(*_start_offsets(sc, g).T))) - g.epsilon
    return 2.0 * speed / max(r, LEADER_CENTROID_MIN_M)


def _row_margin(sc: Scenario, speed: float, latency: float,
                radii: Mapping[str, float | None] | None = None) -> float:
    """The largest enlargement [m] of another group's ellipse in any robot's rows:
    RobotParams.ellipse_margin_m (estimate error, one period, the body) plus the trust
    policy's largest (speed x the age beyond the designed one, up to lambda)."""
    est = sc.estimate_error_m()
    hz = sc.rates.control_hz
    body = max(b.ellipse_m for b in body_growths(sc, radii=radii).values())
    static = est + (speed / hz if est > 0.0 else 0.0) + body
    expected = sc.noise.latency_s + 1.0 / hz
    return static + speed * max(0.0, latency - expected)


def area_budget(sc: Scenario, radii: Mapping[str, float | None] | None = None) -> AreaBudget:
    """The grid's terms for a resolved scenario (module docstring). ValueError when a row
    is never slack (class-K power < 1, no QP box) so that no finite reach exists.
    `radii`: the groups' `fleet.scenario.bodies.disc_radii`, when the caller has them."""
    ctl = sc.controller
    if ctl.u_box is None:
        raise ValueError("controller.u_box = false: the QP's input is unbounded, so no "
                         "distance makes a row slack")
    speed = _speed(sc)
    lam = data_age_bound_s(sc)
    dt = 1.0 / sc.rates.control_hz
    margin = _row_margin(sc, speed, lam, radii)
    inter = sc.gains.group
    moving = ctl.group_avoidance == "moving"
    own = max(max(_axes(g)) for g in sc.groups)
    rows, seen = 0.0, 0.0
    for g in sc.groups:
        a, b = _axes(g)
        _, a2, b2, _ = enlarge_ellipse((0.0, 0.0), a, b, 0.0, margin)
        rows = max(rows, row_reach_m(a2, b2, inter.gamma, inter.power,
                                     math.sqrt(2.0) * ctl.u_box,
                                     speed if moving else 0.0,
                                     _theta_rate(sc, g, speed) if moving else 0.0))
        seen = max(seen, a2, b2)
    circ = 0.0
    if ctl.circulation and ctl.inter_group != "all_pairs":
        reach = max(float(np.max(np.hypot(*_start_offsets(sc, g).T))) for g in sc.groups)
        circ = seen + ctl.circulation_range_m + reach + sc.robot.radius_m
    closing = closing_m(speed, lam, dt)
    reach_m = own + max(rows, circ) + closing
    hold = hold_ticks(lam, dt)
    # a centre must travel 2 w to switch back: at most one switch per hold window, beyond
    # the jitter of its estimate
    w = 0.5 * speed * hold * dt + sc.estimate_error_m()
    return AreaBudget(own, rows, circ, closing, reach_m, w, cell_size_m(reach_m, w), hold,
                      speed, lam, dt)


def area_grid(sc: Scenario) -> AreaGrid:
    """The run's grid: origin at the field's lower-left corner, the budget's side and
    hysteresis (ValueError as `area_budget`)."""
    bud = area_budget(sc)
    return AreaGrid((sc.field.x[0], sc.field.y[0]), bud.cell_m, bud.hysteresis_m)


def check_area(sc: Scenario, fail: Fail) -> None:
    """With controller.ellipse_sharing = "area", the grid must exist: a ScenarioError
    naming the field and the reason otherwise (called by fleet.scenario.resolve)."""
    if sc.controller.ellipse_sharing != "area":
        return
    if sc.controller.inter_group == "all_pairs":
        raise fail("controller.ellipse_sharing", "\"area\" shares the leaders' ellipses; "
                   "controller.inter_group = \"all_pairs\" has none (use \"all\")", "area")
    if sc.controller.u_box is None:
        raise fail("controller.ellipse_sharing", "\"area\" needs controller.u_box (the "
                   "QP's box bounds how far a CBF row reaches)", "area")
    if sc.gains.group.power < 1.0:
        raise fail("controller.ellipse_sharing", f"\"area\" needs gains.group.power >= 1 "
                   f"(got {sc.gains.group.power!r}): below 1 a far row's reach has no "
                   "bound this project proves", "area")
    try:
        area_budget(sc)
    except ValueError as exc:
        raise fail("controller.ellipse_sharing", f"\"area\": {exc}", "area") from None
