"""Every Foxglove message the recorder produces validates against the vendored schemas."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import pytest

from fleet.scenario import Scenario, load_scenario
from fleet.wire.messages import Telemetry, Truth
from recorder import foxglove

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _validator(schema_bytes: bytes) -> jsonschema.protocols.Validator:
    schema = json.loads(schema_bytes)
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def _truth(scn: Scenario, stamp: float = 1.25, *, final: bool = False) -> Truth:
    """Every robot at its start pose, shifted a little so that edges have errors."""
    robots = scn.robot_ids()
    poses = []
    for k, rid in enumerate(robots):
        x, y, phi = scn.robot_by_id(rid).start
        poses.append((x + 0.01 * k, y - 0.02 * k, phi + 0.1 * k))
    return Truth(
        seq=7,
        stamp=stamp,
        tick=25,
        sender="plant",
        robots=robots,
        poses=poses,
        commands=[(0.05, 0.1)] * len(robots),
        braked=robots[:1],
        control_tick=True,
        final=final,
    )


@pytest.fixture(params=["paper_s1.toml", "paper_s2.toml", "six_robot.toml"])
def scenario(request: pytest.FixtureRequest) -> Scenario:
    return load_scenario(SCENARIOS / request.param)


def test_vendored_scene_schema_is_foxglove_scene_update() -> None:
    schema = json.loads(foxglove.scene_schema_bytes())
    assert schema["title"] == foxglove.SCENE_SCHEMA_NAME
    assert schema["required"] == ["deletions", "entities"]
    entity = schema["properties"]["entities"]["items"]
    assert entity["title"] == "foxglove.SceneEntity"
    assert set(entity["required"]) >= {"timestamp", "frame_id", "id", "lifetime", "models"}


def test_scene_update_validates(scenario: Scenario) -> None:
    builder = foxglove.SceneBuilder(scenario)
    msg = builder.scene_update(_truth(scenario), stamp_ns=1_700_000_000_123_456_789)
    _validator(foxglove.scene_schema_bytes()).validate(msg)
    ids = {e["id"] for e in msg["entities"]}
    for rid in scenario.robot_ids():
        assert f"robot/{rid}" in ids
    for g in scenario.groups:
        assert f"ellipse/{g.id}" in ids
        assert f"goal/{g.id}" in ids
        if g.edge_list():
            assert f"edges/{g.id}" in ids
    for k in range(len(scenario.obstacles)):
        assert f"obstacle/{k}" in ids
    assert all(e["frame_id"] == "world" for e in msg["entities"])
    # JSON-serialisable without NaN (Foxglove's JSON decoder rejects NaN).
    json.dumps(msg, allow_nan=False)


def test_scene_update_does_not_mutate_inputs(scenario: Scenario) -> None:
    truth = _truth(scenario)
    before_truth, before_scn = truth.model_dump(), scenario.model_dump()
    foxglove.SceneBuilder(scenario).scene_update(truth, 0)
    assert truth.model_dump() == before_truth
    assert scenario.model_dump() == before_scn


def test_group_ellipse_at_start_matches_scenario(scenario: Scenario) -> None:
    """At the start shape the ellipse angle from truth equals the scenario's theta0 (mod pi:
    an ellipse is symmetric)."""
    builder = foxglove.SceneBuilder(scenario)
    robots = scenario.robot_ids()
    truth = Truth(
        seq=0,
        stamp=0.0,
        sender="plant",
        robots=robots,
        poses=[scenario.robot_by_id(r).start for r in robots],
        commands=[(0.0, 0.0)] * len(robots),
    )
    pts = builder.lookahead_points(truth)
    for gi, g in enumerate(scenario.groups):
        ell = builder.group_ellipse(gi, pts)
        assert ell is not None
        cx, cy, a, b, theta = ell
        members = [pts[r.id] for r in g.robots]
        assert cx == pytest.approx(sum(p[0] for p in members) / len(members))
        assert cy == pytest.approx(sum(p[1] for p in members) / len(members))
        assert (a, b) == (g.ellipse.a, g.ellipse.b)
        assert g.ellipse.theta0 is not None
        d = (theta - g.ellipse.theta0) % math.pi
        assert min(d, math.pi - d) < 1e-6


def test_edge_plot_validates_and_is_exact(scenario: Scenario) -> None:
    builder = foxglove.SceneBuilder(scenario)
    truth = _truth(scenario)
    msg = builder.edge_plot(truth)
    _validator(foxglove.edges_schema_bytes()).validate(msg)
    pts = builder.lookahead_points(truth)
    n_edges = sum(len(g.edge_list()) for g in scenario.groups)
    assert len(msg["edges"]) == n_edges
    for e in msg["edges"]:
        assert e["distance"] == pytest.approx(math.dist(pts[e["a"]], pts[e["b"]]))
        assert e["error"] == pytest.approx(e["distance"] - e["desired"])
    assert msg["max_abs_error"] == pytest.approx(max(abs(e["error"]) for e in msg["edges"]))


def test_h_plot_validates() -> None:
    tel = Telemetry(
        seq=3,
        stamp=2.5,
        tick=50,
        sender="robot-r1",
        robot="r1",
        status="optimal",
        u=(0.03, -0.04),
        u_nominal=(0.05, 0.0),
        slack=0.0,
        h={"formation": [0.2, 0.1], "obstacle": [1.5], "group": [], "odd-name": [math.inf, 3.0]},
        solve_time_us=120.0,
        point=(0.1, 0.2),
    )
    msg = foxglove.h_plot(tel)
    _validator(foxglove.h_schema_bytes()).validate(msg)
    assert msg["formation_min"] == 0.1
    assert msg["obstacle_min"] == 1.5
    assert "group_min" not in msg  # no values this step
    assert msg["odd_name_min"] == 3.0
    assert msg["u_norm"] == pytest.approx(0.05)
    json.dumps(msg, allow_nan=False)


def test_ellipse_outline_points_lie_on_the_ellipse() -> None:
    from fleet.geometry import ellipse_h

    for x, y in foxglove.ellipse_outline(0.3, -0.2, 0.6, 0.4, 0.7, n=16):
        assert abs(ellipse_h(x - 0.3, y + 0.2, 0.6, 0.4, 0.7)) < 1e-12


def test_lookahead_points_are_eq_13_and_a_bad_pose_is_drawn_nowhere() -> None:
    scn = load_scenario(SCENARIOS / "paper_s1.toml")
    builder = foxglove.SceneBuilder(scn)
    ell = scn.robot.lookahead_m
    truth = _truth(scn)
    pts = builder.lookahead_points(truth)
    for rid, (x, y, phi) in zip(truth.robots, truth.poses, strict=True):
        assert pts[rid] == (x + ell * math.cos(phi), y + ell * math.sin(phi))
    bad = truth.model_copy(update={"poses": [(math.nan, 0.0, 0.0), *truth.poses[1:]]})
    pts = builder.lookahead_points(bad)
    assert all(math.isnan(v) for v in pts[truth.robots[0]])
    assert pts[truth.robots[1]] == builder.lookahead_points(truth)[truth.robots[1]]
    json.dumps(builder.scene_update(bad, 0))  # still a scene
