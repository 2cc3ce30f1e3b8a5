"""What one robot process knows before its first tick: everything derived once from the
scenario and its robot id (graph neighbours, consensus weights, trust limits, obstacles,
the CBF family settings). Frozen: the control loop never changes it."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.cbf import CbfParams
from agents.circulation import CirculationRule, GroupShape
from agents.consensus import metropolis_weights
from agents.control import BandSlowdown, DeadlockRule
from agents.right_of_way import FreeTest, OpenRule, RouteGeometry, Yield, yields
from agents.route import GroupPlan, Route, RouteSpec, given_plan, map_grid, plan_group
from agents.trust import TrustLimits, default_max_age, enlarge_ellipse, point_speed_bound
from fleet.aoi import AreaGrid
from fleet.geometry import lookahead_point
from fleet.scenario import Group, Scenario
from fleet.scenario.aoi import AreaBudget, area_budget
from fleet.scenario.band import group_band_bound
from fleet.scenario.bodies import BodyGrowth, body_growths, disc_radii, field_margin_m
from planner import DistanceGrid, Footprint, StaticMap, states_valid
from planner.collide import obstacle_distance

FloatArray = NDArray[np.float64]
_log = logging.getLogger(__name__)
# how much farther apart [m] than two bodies' reach two groups' points stay in a passage
RIGHT_OF_WAY_GAP_M = 0.1

Circle = tuple[tuple[float, float], float]  # centre [m], radius [m]
EllipseSpec = tuple[tuple[float, float], float, float, float]  # centre, a, b [m], theta [rad]


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


def _band(sc: Scenario, group: Group, has_edges: bool, est: float) -> float:
    """The band rows' tightening [m] on each side: the sum of every truth-versus-estimate
    error (`fleet.scenario.band.group_band_bound`, controller.band_tightening = "bound") or
    twice the camera's (`Scenario.estimate_error_m`, "noise"); capped at epsilon / 2, with
    a warning naming the terms: the rest is left to the band's slow-down rule."""
    if not has_edges:
        return 0.0
    bound = group_band_bound(sc, group) if sc.controller.band_tightening == "bound" else None
    want = bound.total if bound is not None else 2.0 * est
    band = min(want, 0.5 * group.epsilon)
    if band < want:
        what = bound.terms() if bound is not None else f"2 x {1e3 * est:.3g} mm"
        _log.warning("group %s: band tightening capped at epsilon / 2 = %.4g m; the bound on "
                     "the truth-versus-estimate error is %s: the band may break on ground "
                     "truth by the difference", group.id, band, what)
    return band


def _filter(sc: Scenario, group: Group, has_edges: bool, est: float, body: BodyGrowth
            ) -> tuple[dict[str, float], tuple[float, float, float, float] | None, CbfParams]:
    """(power per family, field box or None, the filter's CbfParams) of a robot of
    `group`: the band tightened by `_band` [m] on each side, the field shrunk by the body's
    margin (`body.field_margin_m`, fleet.scenario.bodies) plus est [m], the band's floor
    (CbfParams.band_floor) at the bodies' contact distance with controller.body_rows."""
    g, f, ctl = sc.gains, sc.field, sc.controller
    all_pairs = ctl.inter_group == "all_pairs"
    inter = g.robot if all_pairs else g.group
    power = {"formation": g.formation.power, "obstacle": g.obstacle.power,
             "group": inter.power, "field": g.boundary.power}
    field = (f.x[0], f.x[1], f.y[0], f.y[1]) if f.boundary_cbf else None
    # with body rows, no relaxation takes two neighbours' points closer than their bodies
    # allow: a disc of radius_m around each wheel centre, lookahead_m behind its point, with
    # both estimates' error (ring_8: the band gave way to other groups' rows until a pair's
    # bodies overlapped by 9 cm, measured)
    floor = 2.0 * (sc.robot.radius_m + sc.robot.lookahead_m + est) if ctl.body_rows else None
    cbf = CbfParams(
        group.epsilon - _band(sc, group, has_edges, est),
        (g.formation.gamma, g.obstacle.gamma, inter.gamma, g.boundary.gamma),
        power, ctl.u_box, field, body.field_margin_m + est, ctl.negative_h_slope, floor,
    )
    return power, field, cbf


def _circulation(sc: Scenario, shape: FloatArray) -> CirculationRule:
    """The group's circulation rule; its radius [m]: the start shape's largest distance
    from its centroid plus the robot body (shape: (n_k, 2) start look-ahead points [m])."""
    ctl = sc.controller
    radius = float(np.max(np.hypot(*(shape - shape.mean(axis=0)).T))) + sc.robot.radius_m
    return CirculationRule.checked(ctl.circulation_gain, ctl.speed_limit,
                                   ctl.circulation_range_m, radius)


def _own_circulation(sc: Scenario) -> CirculationRule | None:
    """A robot's own circulation about the static obstacles (None: off): half the group's
    range, faded within one body radius of its goal."""
    ctl = sc.controller
    if not ctl.own_circulation:
        return None
    return CirculationRule.checked(ctl.circulation_gain, ctl.speed_limit,
                                   0.5 * ctl.circulation_range_m, sc.robot.radius_m)


def _circles(sc: Scenario, grow: float) -> tuple[Circle, ...]:
    """The circle obstacles as the rows see them: grown by grow [m]."""
    return tuple(((o.centre[0], o.centre[1]), float(o.radius or 0.0) + grow)
                 for o in sc.obstacles if o.shape == "circle")


def _ellipses(sc: Scenario, grow: float) -> tuple[EllipseSpec, ...]:
    """The ellipse obstacles as the rows see them: enlarged to contain every point within
    grow [m] (`enlarge_ellipse`)."""
    return tuple(enlarge_ellipse((o.centre[0], o.centre[1]), float(o.a or 0), float(o.b or 0),
                                 o.theta, grow)
                 for o in sc.obstacles if o.shape == "ellipse")


def _route_spec(sc: Scenario, group: Group, est: float) -> RouteSpec:
    """What a group's route is planned from: the scenario's static map, its start shape
    and goals [m]. A look-ahead point l from obstacles as written keeps its wheel centre
    outside them (their size includes the robot's); est [m] more for the estimate error,
    then the planner's own clearance, halved and then dropped when no path keeps it."""
    ctl = sc.controller
    ell = sc.robot.lookahead_m
    base = ell + est
    extra = ctl.planner_clearance_m
    # the field as the rows keep the point in it: its edges less the rows' margin for the
    # point (with body rows: the body's radius + l), of which the clearance holds l + est
    world = StaticMap.from_scenario(sc)
    inset = max(0.0, field_margin_m(sc) - ell - sc.field.margin_m)
    x0, x1, y0, y1 = world.field
    world = StaticMap(world.circles, world.ellipses, (x0 + inset, x1 - inset, y0 + inset,
                                                      y1 - inset))
    return RouteSpec(
        world=world,
        shape=np.array([lookahead_point(r.start, ell) for r in group.robots]),
        goals=np.array([r.goal for r in group.robots], dtype=float),
        clearances=(base + extra, base + 0.5 * extra, base),
        lookahead_m=ctl.planner_lookahead_m, seed=sc.seed)


def route_spec(sc: Scenario, group: Group) -> RouteSpec:
    """What `group`'s route is planned from, for planning it outside a robot (the run's
    start: orchestration/routes.py)."""
    return _route_spec(sc, group, sc.estimate_error_m())


def _routes(sc: Scenario, group: Group, robot_id: str, neigh_ids: tuple[str, ...], est: float
            ) -> tuple[Route | None, tuple[Yield, ...], dict[str, RouteGeometry]]:
    """This robot's route, whom its group gives way to and the routes of those groups
    (agents/route.py, agents/right_of_way.py). Every robot plans every group's route
    from the scenario alone, so the whole fleet agrees on routes and right of way
    without a message."""
    if sc.controller.planner != "se2" or sc.controller.inter_group == "all_pairs":
        return None, (), {}
    specs = {g.id: _route_spec(sc, g, est) for g in sc.groups}
    mine = specs[group.id]
    grid = None
    if any(g.route is None for g in sc.groups):  # not planned for this run: plan here
        grid = map_grid(mine.world, mine.clearances)
    plans = {g.id: _group_plan(g, specs[g.id], grid) for g in sc.groups}
    own = plans[group.id]
    if own is None:
        return None, (), {}
    order = [r.id for r in group.robots]
    goal = np.asarray(sc.robot_by_id(robot_id).goal, dtype=float)
    route = Route(own, order.index(robot_id), goal, mine.lookahead_m,
                  tuple(order.index(n) for n in neigh_ids))
    geoms = {gid: RouteGeometry.sampled(gp.plan.path, gp.offsets)
             for gid, gp in plans.items() if gp is not None}
    free = {gid: _free_test(mine.world, gp, grid) for gid, gp in plans.items() if gp is not None}
    gap = 2.0 * (sc.robot.radius_m + sc.robot.lookahead_m + est) + RIGHT_OF_WAY_GAP_M
    ylds = yields(group.id, geoms, free, [g.id for g in sc.groups], gap,
                  _open_rule(sc, mine.world))
    return route, ylds, {y.other: geoms[y.other] for y in ylds}


def _open_rule(sc: Scenario, world: StaticMap) -> OpenRule | None:
    """When groups meeting in the open take turns (agents/right_of_way.py `OpenRule`;
    None: only in narrow passages, as without the circulation, whose failure near an
    obstacle this mends, or without obstacles). The window: one combined footprint of
    arc length (both reaches and the gap), no slack; the obstacles' range: the
    circulation's, within which an obstacle's vortex acts on the group; only groups
    heading against each other (more than 90 degrees apart): of the random scenarios of
    seed 1, those merging at 5-88 degrees reached their goals without a yield and
    10-45 s later with one (measured, BENCHMARKS.md)."""
    ctl = sc.controller
    if not ctl.circulation or not sc.obstacles:
        return None
    return OpenRule(0.0, ctl.circulation_range_m, 0.0,
                    lambda pts: obstacle_distance(world, pts))


def _group_plan(group: Group, spec: RouteSpec, grid: DistanceGrid | None) -> GroupPlan | None:
    """The group's plan: the scenario's route when it has one ([]: none found), else
    planned now from the scenario (the same answer: orchestration/routes.py)."""
    if group.route is None:
        return plan_group(spec, grid)
    if not group.route:
        return None
    clearance = group.route_clearance_m if group.route_clearance_m is not None \
        else spec.clearances[-1]
    return given_plan(spec, np.asarray(group.route, dtype=float), clearance)


def _free_test(world: StaticMap, gp: GroupPlan, grid: DistanceGrid | None) -> FreeTest:
    """Which states (K, 3) of the group's footprint (with its route's clearance) are free."""
    fp = Footprint(gp.offsets, gp.clearance_m)
    return lambda states: states_valid(world, fp, states, grid)


def _radii(sc: Scenario) -> Mapping[str, float | None] | None:
    """Every group's disc radius, once (fleet.scenario.bodies.disc_radii): the robot's own
    body growth and the area budget both need them. None with body_rows off."""
    return disc_radii(sc) if sc.controller.body_rows else None


def _area(sc: Scenario, radii: Mapping[str, float | None] | None
          ) -> tuple[AreaBudget | None, AreaGrid | None]:
    """The area-of-interest budget and grid under controller.ellipse_sharing = "area"
    (= fleet.scenario.aoi.area_grid, without computing the budget twice), else None.
    `radii`: the groups' disc radii (fleet.scenario.bodies.disc_radii), or None."""
    if sc.controller.ellipse_sharing != "area":
        return None, None
    bud = area_budget(sc, radii)
    return bud, AreaGrid((sc.field.x[0], sc.field.y[0]), bud.cell_m, bud.hysteresis_m)


@dataclass(frozen=True)
class RobotParams:
    """Static view of robot `id` in scenario `sc`.

    neigh: (neighbour id, desired distance [m]) per formation edge, scenario order;
    weights: (len(neigh),) Metropolis consensus weights; others: the other groups;
    rounds: consensus rounds per tick (fixed at start, also when the dissemination path
    changes later); needs_consensus: the centroid serves an ellipse (another group exists
    and the leader scheme runs); goal: (2,) [m]; dt: control period [s]; shape: (n_k, 2)
    start look-ahead points [m] of the group (the desired shape for rigidity tests);
    obstacles / obstacle_ellipses: circles and ellipses as `safe_input` takes them;
    field: (x0, x1, y0, y1) [m] when the boundary CBF is on; power: exponent per family.
    est_err_m: the bound on the own point's estimate error [m]
    (`Scenario.estimate_error_m`): obstacles above are grown by it, other groups'
    ellipses by `ellipse_margin_m`; the band rows are tightened by `_band`; with
    `controller.body_rows` obstacles, field, ellipses and the all_pairs circles
    (`robot_avoid_radius_m` [m]) are grown further so that they keep the robot's body clear
    (fleet.scenario.bodies);
    cbf: the filter's parameters, built once; circulation: the group's circulation rule
    (None: off), goal_centroid (2,) [m]: the mean of the group's goals; shared_rows:
    formation rows with the neighbours' reported velocities; band_slowdown: the nominal
    input's slow-down on the band's worst edge (None: off, or no edge); route: the group's
    planned formation path and this robot's place in it (agents/route.py; None: the
    straight-line nominal input of the paper); yields: the groups this robot's group gives
    way to, and where (agents/right_of_way.py), yield_routes: those groups' sampled
    routes; area, area_grid: the area-of-interest budget and grid of the run
    (fleet.scenario.aoi; None unless controller.ellipse_sharing = "area")."""

    sc: Scenario
    id: str
    group: Group
    all_pairs: bool
    neigh: tuple[tuple[str, float], ...]
    neigh_ids: tuple[str, ...]
    weights: FloatArray
    others: tuple[Group, ...]
    n_k: int
    rounds: int
    needs_consensus: bool
    goal: FloatArray
    start: tuple[float, float, float]
    theta_form: float
    dt: float
    limits: TrustLimits
    shape: FloatArray
    obstacles: tuple[Circle, ...]
    obstacle_ellipses: tuple[EllipseSpec, ...]
    field: tuple[float, float, float, float] | None
    power: dict[str, float]
    deadlock: DeadlockRule | None  # the nudge's settings, validated once (None: off)
    est_err_m: float
    ellipse_margin_m: float
    robot_avoid_radius_m: float
    cbf: CbfParams
    circulation: CirculationRule | None
    own_circulation: CirculationRule | None
    group_shape: GroupShape
    goal_centroid: FloatArray
    shared_rows: bool
    band_slowdown: BandSlowdown | None
    route: Route | None = None
    yields: tuple[Yield, ...] = ()
    yield_routes: Mapping[str, RouteGeometry] = dataclasses.field(default_factory=dict)
    area: AreaBudget | None = None
    area_grid: AreaGrid | None = None

    @property
    def lookahead_m(self) -> float:
        return self.sc.robot.lookahead_m

    @classmethod
    def from_scenario(cls, scenario: Scenario, robot_id: str) -> RobotParams:
        """KeyError when robot_id is not a robot of the scenario (checked by `main`)."""
        group = scenario.group_of(robot_id)
        me = scenario.robot_by_id(robot_id)
        ctl = scenario.controller
        all_pairs = ctl.inter_group == "all_pairs"
        neigh = tuple(group.neighbours(robot_id))
        neigh_ids = tuple(n for n, _ in neigh)
        weights = (
            metropolis_weights(group.degree(robot_id), [group.degree(n) for n in neigh_ids])
            if neigh_ids
            else np.zeros(0)
        )
        path = group.dissemination_path(ctl)
        others = tuple(g for g in scenario.groups if g.id != group.id)
        hz, lat = scenario.rates.control_hz, scenario.noise.latency_s
        rm = scenario.robot
        ell = rm.lookahead_m
        x0, y0, phi0 = me.start
        est = scenario.estimate_error_m()
        shape = np.array([lookahead_point(r.start, ell) for r in group.robots])
        goals = np.array([r.goal for r in group.robots], dtype=float)
        radii = _radii(scenario)
        body = body_growths(scenario, (group,), radii)[group.id]
        power, field, cbf = _filter(scenario, group, bool(neigh), est, body)
        circ = _circulation(scenario, shape) if ctl.circulation and not all_pairs else None
        speed = point_speed_bound(rm.v_max, rm.omega_max, ell, ctl.u_box)
        route, ylds, yield_routes = _routes(scenario, group, robot_id, neigh_ids, est)
        area, grid = _area(scenario, radii) if others and not all_pairs else (None, None)
        return cls(
            sc=scenario, id=robot_id, group=group, all_pairs=all_pairs, neigh=neigh,
            neigh_ids=neigh_ids, weights=_frozen(weights), others=others,
            n_k=len(group.robots),
            rounds=max(ctl.consensus_rounds,
                       ctl.dissemination_rounds if (path == "consensus" and not all_pairs)
                       else 1),
            # The centroid only serves the ellipse: with no other group to avoid (or in the
            # all_pairs baseline) there is nothing to estimate, so no consensus traffic.
            # (the circulation of a lone group needs it too)
            needs_consensus=(bool(others) or circ is not None or route is not None)
            and not all_pairs,
            goal=_frozen(np.asarray(me.goal, dtype=float)),
            start=(x0, y0, phi0),
            theta_form=float(me.theta_form or 0.0),
            dt=1.0 / scenario.rates.control_hz,
            limits=TrustLimits(
                max_age_s=ctl.max_data_age_s if ctl.max_data_age_s is not None
                else default_max_age(hz, lat),
                expected_ellipse_age_s=lat + 1.0 / hz,
                speed_bound_m_s=point_speed_bound(rm.v_max, rm.omega_max, ell, ctl.u_box),
            ),
            shape=_frozen(shape),
            obstacles=_circles(scenario, est + body.obstacle_m),
            obstacle_ellipses=_ellipses(scenario, est + body.obstacle_m),
            field=field,
            power=power,
            deadlock=DeadlockRule(ctl.deadlock_speed_m_s, ctl.deadlock_time_s,
                                  scenario.goal_tolerance_m, ctl.speed_limit)
            if ctl.deadlock_resolution else None,
            est_err_m=est,
            # the leader's ellipse is one control period old and its centroid is estimated
            # from noisy points: grown by the point error and one period of motion
            # (+ the body growth: the points of two groups 2 (r + l) apart)
            ellipse_margin_m=est + (speed / hz if est > 0.0 else 0.0) + body.ellipse_m,
            robot_avoid_radius_m=body.robot_circle_m,
            cbf=cbf,
            circulation=circ,
            own_circulation=_own_circulation(scenario) if circ is not None else None,
            group_shape=GroupShape(
                tuple((float(x), float(y)) for x, y in shape - shape.mean(axis=0)),
                [r.id for r in group.robots].index(robot_id), rm.radius_m),
            goal_centroid=_frozen(goals.mean(axis=0)),
            shared_rows=ctl.formation_rows == "shared",
            band_slowdown=BandSlowdown(cbf.epsilon) if ctl.band_slowdown and neigh else None,
            route=route,
            yields=ylds,
            yield_routes=yield_routes,
            area=area,
            area_grid=grid,
        )
