"""Robot bodies (issue 20, part 3): the body distance against an oracle, the ground-truth
body monitor on hand-made truth with known answers, and the grown rows (controller.body_rows)
keeping the wheel centre clear whenever the look-ahead point satisfies them."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.params import RobotParams
from analysis.safety import SafetyMonitor
from fleet.errors import ScenarioError
from fleet.geometry import ellipse_h, ellipse_signed_distance, enlarge_ellipse, lookahead_point
from fleet.scenario import Scenario, scenario_from_data
from fleet.scenario.bodies import (
    body_growth,
    body_growths,
    disc_radii,
    disc_radius,
    pair_clearance_m,
)
from fleet.scenario.generate import generate_grid_scenario
from fleet.scenario.load import load_scenario

L, R = 0.06, 0.105  # the scenario defaults: robot.lookahead_m, robot.radius_m

# ----------------------------------------------------------------- the distance, vs an oracle


def _oracle(u: np.ndarray, v: np.ndarray, a: float, b: float) -> np.ndarray:
    """Distance of points (u, v) (ellipse frame) to 400 000 samples of the ellipse curve."""
    t = np.linspace(0.0, 2 * math.pi, 400_000, endpoint=False)
    cu, cv = a * np.cos(t), b * np.sin(t)
    out = np.empty(len(u))
    for k in range(len(u)):
        out[k] = np.sqrt(np.min((cu - u[k]) ** 2 + (cv - v[k]) ** 2))
    return out


@pytest.mark.parametrize(("a", "b"), [(0.6, 0.4), (1.5, 0.12), (0.3, 0.3), (2.0, 0.05)])
def test_ellipse_distance_matches_dense_sampling_of_the_curve(a: float, b: float) -> None:
    rng = np.random.default_rng(7)
    # inside (near the centre, where the closest point leaves the axis), near and far outside,
    # and exactly on both axes
    u = np.concatenate([rng.uniform(-1.5 * a, 1.5 * a, 60), [0.0, 0.1 * a, 0.0, 1.2 * a, 0.0]])
    v = np.concatenate([rng.uniform(-1.5 * b - 0.2, 1.5 * b + 0.2, 60),
                        [0.0, 0.0, 0.5 * b, 0.0, 2.0 * b]])
    theta = 0.7
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = c * u - s * v, s * u + c * v  # the same points in the world frame
    d = ellipse_signed_distance(dx, dy, a, b, theta)
    want = _oracle(u, v, a, b)
    # sampling step 2 pi a / 4e5 < 3.2e-5 m: the oracle is within step^2 / (8 rho) of exact
    np.testing.assert_allclose(np.abs(d), want, atol=2e-6)
    inside = ellipse_h(dx, dy, a, b, theta) < 0
    assert np.all((d < 0) == inside)


def test_ellipse_distance_of_a_point_on_the_curve_is_zero_and_of_the_centre_is_b() -> None:
    t = np.linspace(0, 2 * math.pi, 50)
    on = ellipse_signed_distance(0.9 * np.cos(t), 0.2 * np.sin(t), 0.9, 0.2, 0.0)
    np.testing.assert_allclose(on, 0.0, atol=1e-9)
    assert ellipse_signed_distance(np.array(0.0), np.array(0.0), 0.9, 0.2, 0.3) == \
        pytest.approx(-0.2)


# ----------------------------------------------------------------- the monitor, known answers


def _robot(rid: str, x: float, y: float, goal: tuple[float, float]) -> dict[str, Any]:
    return {"id": rid, "start": [x, y, 0.0], "goal": list(goal)}


def _data(ellipse: dict[str, float] | None = None, **controller: Any) -> dict[str, Any]:
    group = {"edges": "complete", "epsilon": 0.05,
             "ellipse": ellipse or {"a": 0.45, "b": 0.25}}
    return {
        "name": "bodies", "controller": controller,
        "obstacles": [{"shape": "ellipse", "centre": [0.0, -0.6], "a": 0.5, "b": 0.1,
                       "theta": math.pi / 2},
                      {"shape": "circle", "centre": [0.0, 0.9], "radius": 0.2}],
        "groups": [
            {**group, "id": "g1", "leader": "a1",
             "robots": [_robot("a1", -1.5, 0.25, (-1.0, 0.25)),
                        _robot("a2", -1.5, -0.25, (-1.0, -0.25))]},
            {**group, "id": "g2", "leader": "b1",
             "robots": [_robot("b1", 1.5, 0.25, (1.0, 0.25)),
                        _robot("b2", 1.5, -0.25, (1.0, -0.25))]},
        ],
    }


def _scenario(**controller: Any) -> Scenario:
    """Two groups of two, a wall (ellipse) at x = 0 and a post (circle) at (0, 0.9)."""
    return scenario_from_data(_data(**controller), "bodies")


@cache
def _a1() -> RobotParams:
    """Robot a1's static view of `_scenario()` (frozen; built once for the property tests)."""
    return RobotParams.from_scenario(_scenario(), "a1")


def _truth(a1: tuple[float, float, float]) -> np.ndarray:
    """Wheel-centre poses (N, 3): a1 as given, the others at their starts."""
    return np.array([a1, [-1.5, -0.25, 0.0], [1.5, 0.25, 0.0], [1.5, -0.25, 0.0]])


def test_a_wheel_centre_2_cm_inside_a_wall_is_a_2_cm_obstacle_penetration() -> None:
    sc = _scenario()
    mon = SafetyMonitor(sc)
    # a1 faces away from the wall (x = -0.1 is the wall's face): look-ahead point outside
    t = np.arange(0.0, 3.0, 0.01)
    poses = np.repeat(_truth((-1.5, 0.25, 0.0))[None], len(t), axis=0)
    inside = (t >= 1.0) & (t < 1.5)
    poses[inside, 0] = (-0.08, -0.6, math.pi)  # wheel centre 0.02 m past the face
    mon.update_many(t[:150], poses[:150])  # fed in two batches, as the orchestrator does
    mon.update_many(t[150:], poses[150:])
    p = lookahead_point(poses[120, 0], L)
    assert sc.obstacles[0].h(p) > 0  # the point-only monitor sees nothing here
    summ = mon.summary()
    body = summ["bodies"]["body_obstacle"]
    assert body["worst_penetration_m"] == pytest.approx(0.02, abs=1e-9)
    assert body["who"] == "a1/obstacle0" and body["time_s"] == pytest.approx(1.0)
    eps = [e for e in summ["violations"] if e["family"] == "body_obstacle"]
    assert len(eps) == 1
    assert eps[0]["who"] == "a1/obstacle0"
    assert eps[0]["start_s"] == pytest.approx(1.0) and eps[0]["end_s"] == pytest.approx(1.49)
    assert eps[0]["worst"] == pytest.approx(-0.02, abs=1e-9)
    assert not [e for e in summ["violations"] if e["family"] == "obstacle"]


def test_circle_boundary_and_pairs_known_answers() -> None:
    sc = _scenario()
    mon = SafetyMonitor(sc)
    mon.update(0.0, _truth((0.0, 0.9 + 0.17, math.pi / 2)))  # 3 cm inside the post
    mon.update(0.1, _truth((-2.64 + 0.1, 0.25, 0.0)))  # 5 mm too close to the left edge
    mon.update(0.2, _truth((-1.5, -0.25 + 0.2, 0.0)))  # 1 cm into a2's body
    mon.update(0.3, _truth((1.5 - 0.19, 0.25, 0.0)))  # 2 cm into b1's body
    mon.update(0.4, _truth((-1.5, 0.25, 0.0)))  # all clear
    b = mon.summary()["bodies"]
    assert b["body_obstacle"]["worst_penetration_m"] == pytest.approx(0.03)
    assert (b["body_obstacle"]["who"], b["body_obstacle"]["time_s"]) == ("a1/obstacle1", 0.0)
    assert b["body_boundary"]["worst_penetration_m"] == pytest.approx(0.005)
    assert (b["body_boundary"]["who"], b["body_boundary"]["time_s"]) == ("a1", 0.1)
    assert b["body_intragroup"]["worst_penetration_m"] == pytest.approx(0.01)
    assert (b["body_intragroup"]["who"], b["body_intragroup"]["time_s"]) == ("a1-a2", 0.2)
    assert b["body_intergroup"]["worst_penetration_m"] == pytest.approx(0.02)
    assert (b["body_intergroup"]["who"], b["body_intergroup"]["time_s"]) == ("a1-b1", 0.3)
    fams = sorted(e["family"] for e in mon.summary()["violations"])
    assert fams.count("body_obstacle") == 1 and fams.count("body_boundary") == 1
    assert fams.count("body_intragroup") == 1 and fams.count("body_intergroup") == 1


def test_clear_bodies_report_their_clearance_and_no_violation() -> None:
    mon = SafetyMonitor(_scenario())
    mon.update(0.0, _truth((-1.5, 0.25, 0.0)))
    b = mon.summary()["bodies"]
    assert b["body_intragroup"]["min_clearance_m"] == pytest.approx(0.5 - 2 * R)
    assert all(f["worst_penetration_m"] == 0.0 for f in b.values())
    assert mon.summary()["violations"] == []


def test_leaving_the_field_counts_only_with_the_boundary_cbf() -> None:
    sc = _scenario()
    off = sc.model_copy(update={"field": sc.field.model_copy(update={"boundary_cbf": False})})
    mon = SafetyMonitor(off)
    mon.update(0.0, _truth((-2.6, 0.25, 0.0)))
    b = mon.summary()["bodies"]["body_boundary"]
    assert b["counts"] is False and b["worst_penetration_m"] == pytest.approx(R - 0.04)
    assert not [e for e in mon.summary()["violations"] if e["family"].startswith("body_")]


def test_update_many_equals_single_updates_for_bodies() -> None:
    sc = _scenario()
    rng = np.random.default_rng(3)
    t = np.arange(40) * 0.05
    poses = _truth((-1.5, 0.25, 0.0))[None].repeat(40, axis=0)
    poses[:, 0, :2] += rng.normal(0, 0.8, (40, 2))
    one, many = SafetyMonitor(sc), SafetyMonitor(sc)
    for k in range(40):
        one.update(float(t[k]), poses[k])
    many.update_many(t[:17], poses[:17])
    many.update_many(t[17:], poses[17:])
    assert one.summary() == many.summary()


# ----------------------------------------------------------------- the grown rows

_angle = st.floats(-math.pi, math.pi)
_coord = st.floats(-3.0, 3.0)


@settings(max_examples=400, deadline=None)
@given(_coord, _coord, _angle)
def test_a_point_outside_the_grown_obstacles_keeps_the_wheel_centre_outside(
        x: float, y: float, phi: float) -> None:
    params = _a1()
    w = np.array([x, y])
    p = lookahead_point((x, y, phi), L)
    for (c, rad), obs in zip(params.obstacles, [o for o in params.sc.obstacles
                                                if o.shape == "circle"], strict=True):
        if math.hypot(p[0] - c[0], p[1] - c[1]) >= rad:
            assert math.hypot(w[0] - c[0], w[1] - c[1]) >= (obs.radius or 0.0) - 1e-12
    for (c, a, b, th), obs in zip(params.obstacle_ellipses, [o for o in params.sc.obstacles
                                                             if o.shape == "ellipse"],
                                  strict=True):
        if ellipse_h(p[0] - c[0], p[1] - c[1], a, b, th) >= 0:
            d = ellipse_signed_distance(w[0] - c[0], w[1] - c[1], obs.a or 1, obs.b or 1,
                                        obs.theta)
            assert d >= -1e-12


@settings(max_examples=300, deadline=None)
@given(_coord, _coord, _angle)
def test_a_point_inside_the_shrunk_field_keeps_the_body_inside(
        x: float, y: float, phi: float) -> None:
    params = _a1()
    x0, x1, y0, y1 = params.cbf.field or (0, 0, 0, 0)
    mg = params.cbf.field_margin
    assert mg == pytest.approx(R + L)  # margin_m = 0, no noise
    p = lookahead_point((x, y, phi), L)
    if x0 + mg <= p[0] <= x1 - mg and y0 + mg <= p[1] <= y1 - mg:
        assert min(x - x0, x1 - x, y - y0, y1 - y) >= R - 1e-12


@settings(max_examples=300, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.5, 1.5), _angle, st.floats(0.0, 2 * math.pi))
def test_a_point_outside_the_grown_ellipse_keeps_the_bodies_of_that_group_clear(
        dx: float, dy: float, phi: float, phi_other: float) -> None:
    """a1 outside g2's ellipse enlarged by its ellipse_margin_m: its wheel centre is >= 2 r
    from every g2 wheel centre (g2 at its start shape, any headings)."""
    params = _a1()
    sc = params.sc
    g2 = sc.groups[1]
    pts = np.array([lookahead_point(r.start, L) for r in g2.robots])
    c = pts.mean(axis=0)
    _, a, b, _ = enlarge_ellipse((0.0, 0.0), g2.ellipse.a or 0, g2.ellipse.b or 0,
                                 g2.ellipse.theta0 or 0, params.ellipse_margin_m)
    w = c + np.array([dx, dy])
    p = lookahead_point((w[0], w[1], phi), L)
    if ellipse_h(p[0] - c[0], p[1] - c[1], a, b, g2.ellipse.theta0 or 0) < 0:
        return
    others = pts - L * np.array([math.cos(phi_other), math.sin(phi_other)])
    assert np.min(np.hypot(*(others - w).T)) >= 2 * R - 1e-9


def test_growths_known_answers_and_off_for_the_paper_profile() -> None:
    sc = _scenario()
    m = disc_radius(sc, sc.groups[1])
    assert m is not None and 0.0 < m < 0.4
    g = body_growth(sc, sc.groups[0])
    assert (g.obstacle_m, g.field_margin_m) == (L, pytest.approx(R + L))
    assert g.ellipse_m == pytest.approx(pair_clearance_m(sc) - m)
    assert g.robot_circle_m == pytest.approx(max(0.3, 2 * (R + L)))
    paper = _scenario(profile="paper")
    assert paper.controller.body_rows is False
    p = body_growth(paper, paper.groups[0])
    assert (p.obstacle_m, p.field_margin_m, p.ellipse_m, p.robot_circle_m) == (0, 0, 0, 0.3)
    params = RobotParams.from_scenario(paper, "a1")
    assert params.obstacles[0][1] == pytest.approx(0.2)  # as written: the paper's rows
    assert params.cbf.field_margin == 0.0


def test_ellipse_margin_gives_its_disc_radius() -> None:
    sc = scenario_from_data(_data(ellipse={"margin": 0.15}), "s")
    assert disc_radius(sc, sc.groups[0]) == pytest.approx(0.15, rel=2e-3)


# ----------------------------------------------------------------- placement with grown rows


def test_a_goal_next_to_an_obstacle_is_refused_when_the_body_rows_cannot_reach_it() -> None:
    data = _data()
    # 3 cm outside the post: fine for a point, inside the post grown by l = 0.06 m
    data["groups"][0]["robots"][0]["goal"] = [0.0, 0.67]
    data["groups"][0]["robots"][1]["goal"] = [0.0, 0.17]
    with pytest.raises(ScenarioError) as info:
        scenario_from_data(data, "s")
    msg = str(info.value)
    assert msg.startswith("s: groups[0].robots[0].goal = [0.0, 0.67"), msg
    assert "inside obstacles[1] grown by robot.lookahead_m = 0.06 m" in msg, msg
    assert "controller.body_rows" in msg
    data["controller"]["body_rows"] = False  # the paper's rows: the point may go there
    scenario_from_data(data, "s")


def test_a_goal_too_close_to_the_field_edge_names_the_body_margin() -> None:
    data = _data()
    data["groups"][0]["robots"][0]["goal"] = [-2.64 + 0.12, 0.25]
    data["groups"][0]["robots"][1]["goal"] = [-2.64 + 0.12, -0.25]
    with pytest.raises(ScenarioError, match=r"groups\[0\]\.robots\[0\]\.goal = .*outside the "
                       r"field .*robot\.radius_m \+ robot\.lookahead_m = 0\.165 m"):
        scenario_from_data(data, "s")
    data["groups"][0]["robots"][0]["goal"] = [-2.64 + 0.17, 0.25]
    data["groups"][0]["robots"][1]["goal"] = [-2.64 + 0.17, -0.25]
    scenario_from_data(data, "s")


def test_grown_ellipse_refuses_a_start_inside_it() -> None:
    data = _data()
    # a one-robot group 0.3 m left of g2's start centroid (1.56, 0): outside g2's ellipse as
    # written (b = 0.25 across), inside it grown to keep the bodies 2 r apart
    data["groups"].append({"id": "g3", "ellipse": {"a": 0.05, "b": 0.05},
                           "robots": [_robot("c1", 1.56 - 0.3 - L, 0.0, (1.0, 1.0))]})
    with pytest.raises(ScenarioError, match=r"groups\[2\]\.robots\[0\]\.start = .*inside group "
                       r"'g2''s start ellipse grown by"):
        scenario_from_data(data, "s")
    data["controller"]["body_rows"] = False
    scenario_from_data(data, "s")


@pytest.mark.parametrize("overrides", [(), ("controller.profile=paper",)])
def test_growths_at_once_equal_the_rule_group_by_group(overrides: tuple[str, ...]) -> None:
    """body_growths (each disc radius once) and field_margin_m (no disc radius at all,
    issue 24) give exactly the module's rule, computed here group by group."""
    from pathlib import Path

    from fleet.scenario import load_scenario
    from fleet.scenario.bodies import (
        body_growth,
        body_growths,
        disc_radius,
        field_margin_m,
        pair_clearance_m,
    )

    root = Path(__file__).resolve().parents[2]
    for name in ("paper_s2.toml", "suite/sizes_2_to_8.toml", "suite/ring_8.toml"):
        sc = load_scenario(root / "scenarios" / name, overrides)
        at_once = body_growths(sc)
        on = sc.controller.body_rows
        margin = (max(sc.field.margin_m, sc.robot.radius_m + sc.robot.lookahead_m) if on
                  else sc.field.margin_m)
        assert field_margin_m(sc) == margin
        for g in sc.groups:
            radii = [disc_radius(sc, o) for o in sc.groups if o.id != g.id]
            grow = max([0.0, *(pair_clearance_m(sc) - m for m in radii if m is not None)]) \
                if on else 0.0
            assert at_once[g.id] == body_growth(sc, g)
            assert at_once[g.id].ellipse_m == grow
            assert at_once[g.id].field_margin_m == margin


def test_disc_radii_equal_each_groups_own_to_the_bit() -> None:
    """disc_radii shares one distance among groups of one shape: the same floats as
    disc_radius of each group, for a grid (shapes repeat) and a mixed scenario."""
    for sc in (scenario_from_data(generate_grid_scenario(8, 4), "grid"),
               load_scenario(Path(__file__).parents[2] / "scenarios" / "suite"
                             / "mixed_sizes.toml")):
        radii = disc_radii(sc)
        assert list(radii) == [g.id for g in sc.groups]
        for g in sc.groups:
            assert radii[g.id] == disc_radius(sc, g)
        assert all(m is not None and m > 0.0 for m in radii.values())
        assert body_growths(sc, radii=radii) == body_growths(sc)
