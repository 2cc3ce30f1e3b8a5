"""Routes and right of way (agents/route.py, agents/right_of_way.py): known answers on small
maps, and properties of the tracked reference."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.right_of_way import RouteGeometry, hold_at, yields
from agents.route import GroupPlan, Route, RouteSpec, plan_group, reference
from planner import Footprint, Plan, StaticMap, fit_rotation, states_valid

SQUARE = np.array([[0.15, 0.15], [-0.15, 0.15], [-0.15, -0.15], [0.15, -0.15]])
GAP = 0.45


def _corridor(open_field: bool = False) -> StaticMap:
    """An 8 m x 3 m field; unless open_field, a corridor |y| < 0.25 for |x| < 1.6 (two
    walls of posts sealed to the field's edge by ellipses)."""
    if open_field:
        return StaticMap(np.zeros((0, 3)), np.zeros((0, 5)), (-3.9, 3.9, -1.4, 1.4))
    posts = [(-1.6 + 0.2 * i, s * 0.6, 0.35) for s in (1, -1) for i in range(17)]
    seals = [(0.0, s * 1.2, 1.9, 0.6, 0.0) for s in (1, -1)]
    return StaticMap(np.array(posts), np.array(seals), (-3.9, 3.9, -1.4, 1.4))


def _plan(x0: float, x1: float, y: float = 0.0) -> GroupPlan:
    path = np.array([[x0, y, 0.0], [x1, y, 0.0]])
    return GroupPlan(Plan(path, "trivial", 0.0, abs(x1 - x0), 0.0, 0, False), SQUARE, 0.07)


def _yields(world: StaticMap, plans: dict[str, GroupPlan]):
    geoms = {g: RouteGeometry.sampled(p.plan.path, p.offsets) for g, p in plans.items()}
    free = {g: (lambda fp: (lambda s: states_valid(world, fp, s)))(Footprint(p.offsets, 0.07))
            for g, p in plans.items()}
    order = list(plans)
    return geoms, {g: yields(g, geoms, free, order, GAP) for g in order}


def test_head_on_in_a_corridor_one_group_waits_beside_its_route() -> None:
    world = _corridor()
    geoms, ylds = _yields(world, {"west": _plan(-3.0, 2.9), "east": _plan(3.0, -2.9)})
    # a tie (same distance to the passage): scenario order, west first
    assert ylds["west"] == ()
    (y,) = ylds["east"]
    assert y.other == "west"
    # east waits before the corridor (it starts at x = 3.0; the walls end at x = 1.95 and
    # the passage, where no group fits beside the other, a little beyond)
    wait_x = 3.0 - y.wait_s
    assert 1.95 < wait_x < 3.0
    # and holds until west has left the passage on east's side
    assert 1.95 < -3.0 + y.clear_s <= 2.9
    # the siding is free of the map and at least the gap from every point of west's route
    sx, sy, th = y.siding
    pts = SQUARE @ np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
    pts = pts + np.array([sx, sy])
    assert states_valid(world, Footprint(SQUARE, 0.07), np.array([y.siding]))[0]
    west = geoms["west"].points.reshape(-1, 2)
    assert np.min(np.hypot(*(pts[:, None, :] - west[None, :, :]).transpose(2, 0, 1))) >= GAP


def test_the_group_nearer_the_passage_goes_first() -> None:
    _, ylds = _yields(_corridor(), {"west": _plan(-3.0, 2.9), "east": _plan(2.5, -2.9)})
    assert ylds["east"] == ()
    assert [y.other for y in ylds["west"]] == ["east"]


def test_a_group_whose_goal_is_in_the_passage_goes_last() -> None:
    # west is nearer the corridor but parks in it: east, which must pass through it, goes
    # first (by arrival alone east would wait for ever behind west's parked formation)
    world = _corridor()
    by_arrival = {"west": _plan(-2.2, 2.9), "east": _plan(3.0, -2.9)}
    assert _yields(world, by_arrival)[1]["west"] == ()
    _, ylds = _yields(world, {"west": _plan(-2.2, 0.0), "east": _plan(3.0, -2.9)})
    assert ylds["east"] == ()
    (y,) = ylds["west"]
    assert y.other == "east"
    # west is released only once east has left the passage on west's side
    assert -2.9 <= 3.0 - y.clear_s < -1.6  # east's x there


def test_no_right_of_way_in_an_open_field_or_on_parallel_lanes() -> None:
    _, head_on = _yields(_corridor(open_field=True),
                         {"west": _plan(-3.0, 2.9), "east": _plan(3.0, -2.9)})
    assert head_on == {"west": (), "east": ()}  # room to pass beside each other
    _, lanes = _yields(_corridor(), {"a": _plan(-3.0, -2.2, 1.3), "b": _plan(3.0, 2.2, -1.3)})
    assert lanes == {"a": (), "b": ()}  # their routes never meet


def test_hold_releases_when_the_other_group_is_past_the_passage() -> None:
    geoms, ylds = _yields(_corridor(), {"west": _plan(-3.0, 2.9), "east": _plan(3.0, -2.9)})
    (y,) = ylds["east"]
    routes = {"west": geoms["west"]}
    assert hold_at(ylds["east"], 0.0, {}, routes) == y  # west not heard of yet: hold
    assert hold_at(ylds["east"], 0.0, {"west": (0.0, 0.0)}, routes) == y  # in the corridor
    past = (-3.0 + y.clear_s + 0.1, 0.0)
    assert hold_at(ylds["east"], 0.0, {"west": past}, routes) is None
    # a group already past its wait point is in the passage: it does not stop there
    assert hold_at(ylds["east"], y.wait_s + 0.01, {"west": (0.0, 0.0)}, routes) is None


def _points(c: tuple[float, float], th: float = 0.0) -> np.ndarray:
    """Robot 0's and its neighbours 1, 2, 3's points of the square at centroid c, rotated."""
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return SQUARE @ rot.T + np.asarray(c)


def _route(me: int = 0) -> Route:
    path = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, math.pi / 2]])
    gp = GroupPlan(Plan(path, "exact", 0.0, 4.0, math.pi / 2, 1, False), SQUARE, 0.07)
    goal = np.array([2.0 - SQUARE[me, 1], 2.0 + SQUARE[me, 0]])  # offset rotated by 90 deg
    return Route(gp, me, goal, 0.3, (1, 2, 3))


def test_reference_leads_along_the_route_and_ends_on_the_goal() -> None:
    r = _route()
    ref = reference(r, _points((0.0, 0.0)), 0.0)
    # 0.3 m ahead on the first leg, the member's start offset on top
    np.testing.assert_allclose(ref.point, [0.3 + 0.15, 0.15], atol=1e-9)
    end = reference(r, _points((2.0, 1.99), math.pi / 2), 3.5)
    assert end.at_end
    np.testing.assert_allclose(end.point, r.goal)


def test_reference_holds_at_the_siding() -> None:
    from agents.right_of_way import Yield

    r = _route()
    hold = Yield("other", 0.5, 1.0, (0.6, -0.8, 0.0))
    ref = reference(r, _points((0.4, 0.0)), 0.35, hold)
    np.testing.assert_allclose(ref.point, [0.6 + 0.15, -0.8 + 0.15])
    assert ref.progress <= hold.wait_s
    # its projection from the siding must not count as having entered the passage
    ref2 = reference(r, _points((0.6, -0.8)), ref.progress, hold)
    assert ref2.progress <= hold.wait_s


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.5, 2.5), st.floats(-0.5, 2.5)), min_size=1, max_size=12))
def test_progress_never_decreases(centres: list[tuple[float, float]]) -> None:
    r = _route()
    progress = 0.0
    for c in centres:
        ref = reference(r, _points(c), progress)
        assert ref.progress >= progress - 1e-12
        progress = ref.progress


def test_the_formation_pose_is_read_from_own_and_neighbours_points() -> None:
    from agents.route import formation_pose

    x, y, th = formation_pose(_route(), _points((1.0, -0.5), 0.4))
    assert math.isclose(x, 1.0, abs_tol=1e-12) and math.isclose(y, -0.5, abs_tol=1e-12)
    assert math.isclose(th, 0.4, abs_tol=1e-12)
    # without neighbours the reference stays where progress left it
    r = _route()
    assert reference(r, None, 1.0).progress == 1.0


def test_rotation_is_the_rigid_fit_of_own_and_neighbours_points() -> None:
    th = 0.7
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    pts = SQUARE @ rot.T + np.array([1.0, 2.0])
    assert math.isclose(fit_rotation(SQUARE - SQUARE.mean(0), pts - pts.mean(0)), th)


def test_a_group_with_no_way_keeps_the_straight_line() -> None:
    # the goal lies in a closed box: no plan at any clearance
    box = [(1.0 + 0.3 * math.cos(a), 0.3 * math.sin(a), 0.1)
           for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)]
    world = StaticMap(np.array(box), np.zeros((0, 5)), (-2.0, 2.0, -2.0, 2.0))
    spec = RouteSpec(world, SQUARE + np.array([-1.0, 0.0]), SQUARE * 0.0 + np.array([1.0, 0.0]),
                     (0.1, 0.07), 0.3, seed=1)
    from agents.route import map_grid

    assert plan_group(spec, map_grid(world, spec.clearances)) is None


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-3, 3)),
                min_size=2, max_size=6),
       st.floats(-2.5, 2.5), st.floats(-2.5, 2.5), st.floats(-4, 4), st.floats(0, 6))
def test_the_float_carrot_is_the_planners(states, cx, cy, theta, progress) -> None:
    from agents.route import carrot_of
    from planner import carrot

    path = np.array(states)
    gp = GroupPlan(Plan(path, "exact", 0.0, 1.0, 0.0, 1, False), SQUARE, 0.07)
    r = Route(gp, 0, np.zeros(2), 0.3, (1, 2, 3))
    pose, s, at_end = carrot_of(r, cx, cy, theta, progress)
    ref = carrot(path, (cx, cy), theta, progress, 0.3)
    assert at_end == ref.at_end
    assert math.isclose(s, ref.progress, abs_tol=1e-9)
    np.testing.assert_allclose(pose, ref.pose, atol=1e-9)


def test_a_route_of_one_pose_is_refused_with_the_field_named(tmp_path) -> None:
    from fleet.errors import ScenarioError
    from fleet.scenario import load_scenario

    f = tmp_path / "r.toml"
    f.write_text('name = "r"\n[[groups]]\nid = "g"\nroute = [[0.0, 0.0, 0.0]]\n'
                 'goal = { centre = [1.0, 0.0] }\n[[groups.robots]]\nid = "a"\n'
                 'start = [0.0, 0.0, 0.0]\n')
    try:
        load_scenario(f)
    except ScenarioError as e:
        assert "groups[0].route" in str(e) and "at least 2 poses" in str(e)
    else:
        raise AssertionError("a one-pose route was accepted")


def _open_field(posts: list[tuple[float, float, float]]) -> StaticMap:
    """An 8 m x 6 m field with the given posts (x, y, r) [m]."""
    return StaticMap(np.array(posts).reshape(-1, 3), np.zeros((0, 5)), (-4.0, 4.0, -3.0, 3.0))


def _open_yields(world: StaticMap, paths: dict[str, list[tuple[float, float]]]):
    from agents.right_of_way import OpenRule
    from planner.collide import obstacle_distance

    plans = {g: GroupPlan(Plan(np.array([[x, y, 0.0] for x, y in p]), "trivial", 0.0, 0.0,
                               0.0, 0, False), SQUARE, 0.07) for g, p in paths.items()}
    geoms = {g: RouteGeometry.sampled(p.plan.path, p.offsets) for g, p in plans.items()}
    free = {g: (lambda fp: (lambda s: states_valid(world, fp, s)))(Footprint(p.offsets, 0.07))
            for g, p in plans.items()}
    rule = OpenRule(0.0, 0.5, 0.0, lambda pts: obstacle_distance(world, pts))
    order = list(plans)
    return geoms, {g: yields(g, geoms, free, order, GAP, rule) for g in order}


D = 2.5 / math.sqrt(2.0)  # a diagonal leg of 2.5 m
POST = [(0.0, 0.62, 0.1)]  # within the circulation's range of the crossing at (0, 0)


def test_an_open_crossing_at_once_beside_a_post_one_group_waits_clear_of_the_other() -> None:
    # a goes east along y = 0, b north-west at 135 degrees to it: both reach the crossing
    # at s = 2.5 m, beside a post (its vortex can defeat the groups' circulation)
    world = _open_field(POST)
    geoms, ylds = _open_yields(world, {"a": [(-2.5, 0.0), (2.5, 0.0)],
                                       "b": [(D, -D), (-D, D)]})
    # exactly one group yields (here a: b's footprint enters the meeting first)
    waiting = [g for g in ylds if ylds[g]]
    assert len(waiting) == 1
    me = waiting[0]
    other = "b" if me == "a" else "a"
    (y,) = ylds[me]
    assert y.other == other
    # it waits short of the crossing and is released only once the other is past the
    # crossing by its footprint
    assert 0.0 < y.wait_s < 2.5
    assert 2.5 + 0.21 < y.clear_s <= 5.0
    # its siding is free of the map and keeps the gap from every point of the other's
    # whole route
    sx, sy, th = y.siding
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    pts = SQUARE @ rot.T + np.array([sx, sy])
    assert states_valid(world, Footprint(SQUARE, 0.07), np.array([y.siding]))[0]
    o_pts = geoms[other].points.reshape(-1, 2)
    assert np.min(np.hypot(*(pts[:, None, :] - o_pts[None, :, :]).transpose(2, 0, 1))) >= GAP


def test_no_open_right_of_way_at_different_times_merging_or_with_no_obstacle_near() -> None:
    a = [(-2.5, 0.0), (2.5, 0.0)]
    # b comes round a corner first: it reaches the crossing at s = 5.5 m, a at 2.5 m
    _, late = _open_yields(_open_field(POST), {"a": a, "b": [(3.0 + D, -D), (D, -D), (-D, D)]})
    assert late == {"a": (), "b": ()}
    # at once, but heading the same general way (45 degrees): they merge, one trails
    _, merge = _open_yields(_open_field(POST), {"a": a, "b": [(-D, -D), (D, D)]})
    assert merge == {"a": (), "b": ()}
    # at once and against each other, but the only post is far from the crossing: left to
    # the circulation
    _, far = _open_yields(_open_field([(3.0, 2.5, 0.1)]), {"a": a, "b": [(D, -D), (-D, D)]})
    assert far == {"a": (), "b": ()}


def test_open_right_of_way_only_with_the_circulation_and_an_obstacle() -> None:
    from pathlib import Path

    from agents.params import _open_rule
    from fleet.scenario import load_scenario

    suite = Path(__file__).resolve().parents[2] / "scenarios" / "suite"

    def rule(name: str, *sets: str):
        sc = load_scenario(suite / f"{name}.toml", list(sets))
        return _open_rule(sc, StaticMap.from_scenario(sc))

    assert rule("ring_4") is None  # no obstacle: the circulation's case
    got = rule("gap_swap")
    assert got is not None and (got.slack_m, got.range_m, got.cos_max) == (0.0, 0.5, 0.0)
    assert rule("gap_swap", "controller.circulation=false") is None
