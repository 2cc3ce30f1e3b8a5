"""Scenario loading, validation, derivation and the `check` command."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ScenarioError
from fleet.geometry import choose_leader, is_rigid, lookahead_point, principal_angle, rigidity_rank
from fleet.scenario import (
    apply_overrides,
    ellipse_from_margin,
    load_scenario,
    scenario_from_data,
    scenario_from_json,
)
from fleet.scenario.generate import to_toml

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "scenarios"
S1, S2, SIX = SCEN / "paper_s1.toml", SCEN / "paper_s2.toml", SCEN / "six_robot.toml"


def _data(path: Path) -> dict[str, Any]:
    return tomllib.loads(path.read_text())


def _write(tmp_path: Path, data: dict[str, Any], name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(to_toml(data))
    return p


def _err(tmp_path: Path, data: dict[str, Any], name: str = "bad.toml") -> str:
    p = _write(tmp_path, data, name)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert msg.startswith(str(p)), msg  # names the file
    assert "\n" not in msg
    return msg


# ---------------------------------------------------------------------------- good files


def test_paper_s1_derived() -> None:
    s = load_scenario(S1)
    g = s.groups[0]
    assert len(g.edges) == 6
    assert sorted(g.distances or []) == pytest.approx([0.5, 0.5, 1.0, 1.0, 1.25**0.5, 1.25**0.5])
    # look-ahead points land exactly on the facts' offsets around (-1.8, -0.6)
    pts = {r.id: s.lookahead_point(r.start) for r in g.robots}
    assert pts["r1"] == pytest.approx((-1.3, -0.85))
    assert pts["r3"] == pytest.approx((-2.3, -0.35))
    goals = {r.id: r.goal for r in g.robots}
    assert goals["r1"] == pytest.approx((1.4 - 0.25, -0.2 - 0.5))
    assert goals["r2"] == pytest.approx((1.4 + 0.25, -0.2 - 0.5))
    assert goals["r3"] == pytest.approx((1.4 + 0.25, -0.2 + 0.5))
    assert goals["r4"] == pytest.approx((1.4 - 0.25, -0.2 + 0.5))
    assert g.leader is not None and g.degree(g.leader) == 3
    assert g.leader_adjacent_to_all()
    assert g.dissemination_path(s.controller) == "direct"
    assert g.ellipse.theta0 == pytest.approx(0.0)
    assert s.gains.formation.gamma == 1000.0 and s.gains.group.gamma == 0.1
    assert s.controller.kp == 0.8 and s.controller.speed_limit == 0.1
    assert s.robot.lookahead_m == 0.06
    assert [o.centre for o in s.obstacles] == [(-0.4, 0.6), (-0.5, -1.0)]
    assert all(o.radius == 0.3 for o in s.obstacles)
    assert s.robot_ids() == ["r1", "r2", "r3", "r4"]
    assert s.group_of("r3").id == "g1"
    assert s.robot_by_id("r2").id == "r2"
    assert {n for n, _ in g.neighbours("r1")} == {"r2", "r3", "r4"}


def test_theta_form_inverts_paper_angle() -> None:
    """theta = atan2(p_i - p_c) - theta_form gives back theta0 for every robot."""
    for path in (S1, S2, SIX):
        s = load_scenario(path)
        for g in s.groups:
            pts = np.array([s.lookahead_point(r.start) for r in g.robots])
            c = pts.mean(axis=0)
            for r, p in zip(g.robots, pts, strict=True):
                th = math.atan2(p[1] - c[1], p[0] - c[0]) - (r.theta_form or 0.0)
                d = math.atan2(math.sin(th - (g.ellipse.theta0 or 0.0)), math.cos(th))
                assert abs(math.sin(th - (g.ellipse.theta0 or 0.0))) < 1e-9, d
                assert math.cos(th - (g.ellipse.theta0 or 0.0)) > 0


def test_paper_s2() -> None:
    s = load_scenario(S2)
    assert [g.id for g in s.groups] == ["g1", "g2"]
    for g in s.groups:
        assert (g.ellipse.a, g.ellipse.b) == (0.6, 0.4)
        assert g.ellipse.theta0 == pytest.approx(math.pi / 2)
        assert g.distances == [0.5]
    c2 = np.mean([s.lookahead_point(r.start) for r in s.groups[1].robots], axis=0)
    assert c2 == pytest.approx((-1.02, -1.0))
    assert s.groups[0].robots[0].goal == pytest.approx((1.25, -1.0))
    assert s.groups[1].robots[0].goal == pytest.approx((0.75, 1.0))
    assert s.controller.group_avoidance == "moving"


def test_six_robot_consensus() -> None:
    s = load_scenario(SIX)
    ladder = s.group("ladder")
    assert len(ladder.robots) == 6 and len(ladder.edges) >= 9
    assert ladder.leader == "s2"
    assert not ladder.leader_adjacent_to_all()
    assert all(ladder.degree(r.id) < 5 for r in ladder.robots)
    assert ladder.dissemination_path(s.controller) == "consensus"
    assert s.group("tri").dissemination_path(s.controller) == "direct"


@pytest.mark.parametrize("path", [S1, S2, SIX])
def test_json_round_trip(path: Path) -> None:
    s = load_scenario(path)
    again = scenario_from_json(s.model_dump_json())
    assert again == s
    assert scenario_from_json(again.model_dump_json()) == s


# ---------------------------------------------------------------------------- overrides


def test_overrides() -> None:
    s = load_scenario(
        S2,
        [
            "controller.group_avoidance=paper",
            "seed=3",
            "noise.position_std_m=0.01",
            "groups.0.epsilon=0.04",
            "description=hello world",
            "robot.v_max=0.2",
        ],
    )
    assert s.controller.group_avoidance == "paper"
    assert s.seed == 3
    assert s.noise.position_std_m == 0.01
    assert s.groups[0].epsilon == 0.04 and s.groups[1].epsilon == 0.05
    assert s.description == "hello world"
    assert s.robot.v_max == 0.2


def test_override_field_not_in_file() -> None:
    s = load_scenario(S1, ["noise.latency_s=0.05", "controller.u_box=0.2"])
    assert s.noise.latency_s == 0.05 and s.controller.u_box == 0.2


def test_overrides_do_not_mutate_input() -> None:
    data = _data(S2)
    before = copy.deepcopy(data)
    out = apply_overrides(data, ["groups.0.epsilon=0.01", "seed=9"], "x")
    assert data == before and out["seed"] == 9


@pytest.mark.parametrize(
    ("override", "expect"),
    [
        ("controller.u_box=true", "controller.u_box = true: must be a number"),
        ("seed=true", "seed = true: must be an integer"),
        ("seed=2.5", "seed = 2.5: must be an integer"),
        ('groups.0.epsilon="0.1"', 'groups[0].epsilon = "0.1": must be a number'),
        ("field.boundary_cbf=1", "field.boundary_cbf = 1: must be true or false"),
        ("field.x=[1.0]", "field.x"),
    ],
)
def test_no_type_coercion(override: str, expect: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(S1, [override])
    assert expect in str(info.value)


def test_u_box_false_disables_box() -> None:
    assert load_scenario(S1, ["controller.u_box=false"]).controller.u_box is None


@pytest.mark.parametrize(
    ("override", "expect"),
    [
        ("controller.nope=1", ["controller.nope", "unknown"]),
        ("groups.5.epsilon=0.1", ["groups.5", "out of range"]),
        ("groups.x.epsilon=0.1", ["groups.x", "not a list index"]),
        ("seed.deeper=1", ["seed.deeper"]),
        ("noequals", ["PATH=VALUE"]),
    ],
)
def test_bad_override_path(override: str, expect: list[str]) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(S2, [override])
    for part in expect:
        assert part in str(info.value)


def test_bad_override_value() -> None:
    with pytest.raises(ScenarioError, match=r"groups\[0\]\.epsilon = -0\.1: must be > 0"):
        load_scenario(S1, ["groups.0.epsilon=-0.1"])
    with pytest.raises(ScenarioError, match=r"controller\.group_avoidance = \"sideways\""):
        load_scenario(S1, ["controller.group_avoidance=sideways"])


# ---------------------------------------------------------------------------- bad files

Mut = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mut:
    def mut(d: dict[str, Any]) -> None:
        node: Any = d
        parts = path.split(".")
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        last = parts[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value

    return mut


def _del(path: str) -> Mut:
    def mut(d: dict[str, Any]) -> None:
        node: Any = d
        parts = path.split(".")
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node[p]
        del node[parts[-1]]

    return mut


def _both(*muts: Mut) -> Mut:
    def mut(d: dict[str, Any]) -> None:
        for m in muts:
            m(d)

    return mut


CASES_S1: list[tuple[str, Mut, list[str]]] = [
    ("epsilon", _set("groups.0.epsilon", -0.1), ["groups[0].epsilon = -0.1", "must be > 0"]),
    ("gamma", _set("gains.formation", {"gamma": 0.0}), ["gains.formation.gamma = 0.0", "> 0"]),
    ("power", _set("gains.obstacle", {"power": -3.0}), ["gains.obstacle.power = -3.0", "> 0"]),
    ("plant_hz", _set("rates.plant_hz", 0.0), ["rates.plant_hz = 0.0", "> 0"]),
    (
        "plant multiple",
        _set("rates.camera_hz", 30.0),
        ["rates.plant_hz = 100.0", "rates.camera_hz = 30.0", "integer multiple"],
    ),
    (
        "camera multiple",
        _set("rates.control_hz", 15.0),
        ["rates.camera_hz = 20.0", "rates.control_hz = 15.0", "integer multiple"],
    ),
    ("field x", _set("field.x", [2.0, -2.0]), ["field.x = [2.0, -2.0]", "x[0] < x[1]"]),
    ("field y", _set("field.y", [1.0, 1.0]), ["field.y = [1.0, 1.0]", "y[0] < y[1]"]),
    ("lookahead", _set("robot.lookahead_m", 0.0), ["robot.lookahead_m = 0.0", "> 0"]),
    ("v_max", _set("robot.v_max", -1.0), ["robot.v_max = -1.0", "> 0"]),
    ("speed", _set("controller.speed_limit", 0.0), ["controller.speed_limit = 0.0", "> 0"]),
    ("kp", _set("controller.kp", 0.0), ["controller.kp = 0.0", "> 0"]),
    ("duration", _set("duration_s", 0.0), ["duration_s = 0.0", "> 0"]),
    ("tolerance", _set("goal_tolerance_m", -1.0), ["goal_tolerance_m = -1.0", "> 0"]),
    (
        "avoid radius",
        _set("controller.robot_avoid_radius_m", 0.0),
        ["controller.robot_avoid_radius_m = 0.0", "> 0"],
    ),
    (
        "dissemination rounds",
        _set("controller.dissemination_rounds", 0),
        ["controller.dissemination_rounds = 0", ">= 1"],
    ),
    (
        "consensus rounds",
        _set("controller.consensus_rounds", 0),
        ["controller.consensus_rounds = 0", ">= 1"],
    ),
    ("unknown key", _set("controller.gian", 1.0), ["controller.gian", "unknown field"]),
    ("unknown top", _set("colour", "red"), ["colour", "unknown field"]),
    ("literal", _set("controller.inter_group", "some"), ["controller.inter_group", "one of"]),
    ("bad id", _set("groups.0.robots.0.id", "r 1"), ['groups[0].robots[0].id = "r 1"', "match"]),
    ("bad group id", _set("groups.0.id", "g/1"), ['groups[0].id = "g/1"', "match"]),
    ("dup robot", _set("groups.0.robots.1.id", "r1"), ["groups[0].robots[1].id", "duplicate"]),
    (
        "edge unknown",
        _set("groups.0.edges", [["r1", "r9"], ["r2", "r3"]]),
        ["groups[0].edges[0]", "r9", "not a member"],
    ),
    (
        "self loop",
        _set("groups.0.edges", [["r1", "r1"]]),
        ['groups[0].edges[0] = ["r1", "r1"]', "self loop"],
    ),
    (
        "duplicate edge",
        _set(
            "groups.0.edges",
            [["r1", "r2"], ["r2", "r3"], ["r3", "r4"], ["r4", "r1"], ["r1", "r3"], ["r2", "r1"]],
        ),
        ['groups[0].edges[5] = ["r2", "r1"]', "duplicate edge"],
    ),
    (
        "not connected",
        _set("groups.0.edges", [["r1", "r2"], ["r3", "r4"]]),
        ["groups[0].edges", "not connected"],
    ),
    (
        "not rigid",
        _set("groups.0.edges", [["r1", "r2"], ["r2", "r3"], ["r3", "r4"], ["r4", "r1"]]),
        ["groups[0].edges", "not rigid", "rank 4", "2n-3 = 5"],
    ),
    (
        "distances length",
        _set("groups.0.distances", [0.5, 1.0]),
        ["groups[0].distances = [0.5, 1.0]", "number of edges (6)"],
    ),
    (
        "distance disagrees",
        _set("groups.0.distances", [0.5, 1.118, 1.0, 1.0, 1.118, 0.6]),
        ["groups[0].distances[5] = 0.6", "within epsilon"],
    ),
    ("distance sign", _set("groups.0.distances", [-0.5] * 6), ["groups[0].distances[0]", "> 0"]),
    ("leader member", _set("groups.0.leader", "x9"), ['groups[0].leader = "x9"', "not a member"]),
    (
        "ellipse b > a",
        _set("groups.0.ellipse", {"a": 1.0, "b": 2.0}),
        ["groups[0].ellipse.b = 2.0", "<= a"],
    ),
    (
        "ellipse only a",
        _set("groups.0.ellipse", {"a": 1.0}),
        ["groups[0].ellipse", "both a and b"],
    ),
    ("ellipse none", _set("groups.0.ellipse", {}), ["groups[0].ellipse", "a and b, or margin"]),
    (
        "ellipse margin",
        _set("groups.0.ellipse", {"margin": -0.1}),
        ["groups[0].ellipse.margin = -0.1", "> 0"],
    ),
    (
        "ellipse too small",
        _set("groups.0.ellipse", {"a": 0.5, "b": 0.2}),
        ["groups[0].ellipse", "does not enclose robot"],
    ),
    (
        "ellipse a and margin",
        _set("groups.0.ellipse", {"a": 2.0, "b": 1.0, "margin": 0.15}),
        ["groups[0].ellipse", "either a and b or margin"],
    ),
    ("theta0 given", _set("groups.0.ellipse.theta0", 1.0), ["groups[0].ellipse.theta0 = 1.0"]),
    ("no goal", _del("groups.0.goal"), ["groups[0].goal", "goal for every robot"]),
    (
        "goal and robot goal",
        _set("groups.0.robots.0.goal", [0.0, 0.0]),
        ["groups[0].robots[0].goal = [0.0, 0.0]", "not both"],
    ),
    (
        "goal outside field",
        _set("groups.0.goal", {"centre": [2.5, 0.0]}),
        ["groups[0].robots[0].goal", "outside the field"],
    ),
    (
        "goal in obstacle",
        _set("groups.0.goal", {"centre": [-0.9, 0.85]}),
        ["goal", "inside obstacles[0]"],
    ),
    (
        "start in obstacle",
        _set("obstacles.1.centre", [-1.3, -0.85]),
        ["groups[0].robots[0].start", "inside obstacles[1]"],
    ),
    (
        "start outside field",
        _set("groups.0.robots.3.start", [-2.9, -0.85, 0.0]),
        ["groups[0].robots[3].start = [-2.9, -0.85, 0.0]", "outside the field"],
    ),
    (
        "field margin",
        _set("field.margin_m", 0.4),
        ["groups[0].robots[2].start", "outside the field", "margin_m = 0.4"],
    ),
    (
        "circle radius",
        _del("obstacles.0.radius"),
        ["obstacles[0].radius", "needs radius"],
    ),
    (
        "obstacle radius sign",
        _set("obstacles.0.radius", -0.3),
        ["obstacles[0].radius = -0.3", "> 0"],
    ),
    (
        "ellipse obstacle b > a",
        _set("obstacles.0", {"shape": "ellipse", "centre": [0.0, 0.9], "a": 0.2, "b": 0.3}),
        ["obstacles[0].b = 0.3", "<= a"],
    ),
    (
        "ellipse obstacle no b",
        _set("obstacles.0", {"shape": "ellipse", "centre": [0.0, 0.9], "a": 0.2}),
        ["obstacles[0]", "needs a and b"],
    ),
    ("seed", _set("seed", -1), ["seed = -1", ">= 0"]),
]


@pytest.mark.parametrize(("label", "mut", "expect"), CASES_S1, ids=[c[0] for c in CASES_S1])
def test_bad_s1(tmp_path: Path, label: str, mut: Mut, expect: list[str]) -> None:
    data = _data(S1)
    mut(data)
    msg = _err(tmp_path, data)
    for part in expect:
        assert part in msg, (label, msg)


CASES_S2: list[tuple[str, Mut, list[str]]] = [
    ("dup group", _set("groups.1.id", "g1"), ['groups[1].id = "g1"', "duplicate group id"]),
    (
        "dup robot across groups",
        _set("groups.1.robots.0.id", "a1"),
        ['groups[1].robots[0].id = "a1"', "unique across"],
    ),
    (
        "distance disagrees",
        _set("groups.0.distances", [0.7]),
        ["groups[0].distances[0] = 0.7", "0.5", "epsilon"],
    ),
    (
        "start in other ellipse",
        _both(
            _set("groups.1.robots.0.start", [-1.08, 0.45, 0.0]),
            _set("groups.1.robots.1.start", [-1.08, -0.05, 0.0]),
        ),
        ["groups[0].robots[1].start", "inside group 'g2'", "start ellipse"],
    ),
    (
        "explicit goals not formation",
        _both(
            _del("groups.0.goal"),
            _set("groups.0.robots.0.goal", [1.0, -1.0]),
            _set("groups.0.robots.1.goal", [1.0, -0.2]),
        ),
        ["groups[0].robots[1].goal", "unreachable"],
    ),
    (
        "explicit goals partial",
        _both(_del("groups.0.goal"), _set("groups.0.robots.0.goal", [1.0, -1.0])),
        ["groups[0].goal", "missing for ['a2']"],
    ),
]


@pytest.mark.parametrize(("label", "mut", "expect"), CASES_S2, ids=[c[0] for c in CASES_S2])
def test_bad_s2(tmp_path: Path, label: str, mut: Mut, expect: list[str]) -> None:
    data = _data(S2)
    mut(data)
    msg = _err(tmp_path, data)
    for part in expect:
        assert part in msg, (label, msg)


def test_explicit_robot_goals(tmp_path: Path) -> None:
    data = _data(S2)
    del data["groups"][0]["goal"]
    data["groups"][0]["robots"][0]["goal"] = [1.25, -1.0]
    data["groups"][0]["robots"][1]["goal"] = [0.75, -1.0]
    s = load_scenario(_write(tmp_path, data, "ok.toml"))
    assert s.groups[0].robots[1].goal == (0.75, -1.0)


def test_direct_dissemination_needs_adjacent_leader(tmp_path: Path) -> None:
    data = _data(SIX)
    data["controller"]["dissemination"] = "direct"
    msg = _err(tmp_path, data)
    assert 'controller.dissemination = "direct"' in msg and "'ladder'" in msg


def _centre_robot_data() -> dict[str, Any]:
    """Triangle plus a robot at the centroid (complete graph): rigid."""
    data = _data(S1)
    h = math.sqrt(3) / 2
    pts = [(0.0, 0.0), (-0.5, -h / 3), (0.5, -h / 3), (0.0, 2 * h / 3)]
    for r, (x, y) in zip(data["groups"][0]["robots"], pts, strict=True):
        r["start"] = [x - 1.5 - 0.06, y, 0.0]
    data["obstacles"] = []
    return data


def test_leader_at_centroid(tmp_path: Path) -> None:
    data = _centre_robot_data()
    s = load_scenario(_write(tmp_path, data, "ok.toml"))
    assert s.groups[0].leader == "r2"  # r1 sits on the centroid and is skipped
    data["groups"][0]["leader"] = "r1"
    msg = _err(tmp_path, data)
    assert 'groups[0].leader = "r1"' in msg and "centroid" in msg


def test_toml_syntax_error(tmp_path: Path) -> None:
    p = tmp_path / "syntax.toml"
    p.write_text('name = "x"\nseed = = 3\n')
    with pytest.raises(ScenarioError, match=r"syntax\.toml: TOML syntax error: .*line 2"):
        load_scenario(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")


def test_bad_json() -> None:
    with pytest.raises(ScenarioError, match="not JSON"):
        scenario_from_json("{")


@pytest.mark.parametrize(
    ("override", "expect"),
    [
        ("groups.0.robots.1.start.0=nan", "groups[0].robots[1].start = [NaN, "),
        ("groups.0.robots.0.start.2=inf",
         "groups[0].robots[0].start = [-1.36, -0.85, Infinity]: must be finite"),
        ("robot.lookahead_m=inf", "robot.lookahead_m = inf: must be a finite number > 0 [m]"),
    ],
)
def test_non_finite_pose_or_lookahead_is_one_error(override: str, expect: str) -> None:
    # TOML spells inf and nan; no look-ahead point exists for them (a crash before)
    with pytest.raises(ScenarioError) as info:
        load_scenario(S1, [override])
    msg = str(info.value)
    assert msg.startswith(str(S1)) and expect in msg, msg


def test_lookahead_point_is_the_geometry_formula() -> None:
    s = load_scenario(S1)
    ell = s.robot.lookahead_m
    for pose in [(0.0, 0.0, 0.0), (1.0, 2.0, math.pi / 2), (-0.3, 0.7, -2.5)]:
        p = s.lookahead_point(pose)
        assert p == (pose[0] + ell * math.cos(pose[2]), pose[1] + ell * math.sin(pose[2]))
        assert p == tuple(lookahead_point(pose, ell))
    assert s.lookahead_point((1.0, 2.0, 0.0)) == (1.0 + ell, 2.0)


def test_scenario_from_data_does_not_mutate() -> None:
    data = _data(S1)
    before = copy.deepcopy(data)
    scenario_from_data(data)
    assert data == before


# ---------------------------------------------------------------------------- geometry


def test_rigidity_known_answers() -> None:
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]])
    assert is_rigid(tri, [(0, 1), (1, 2), (0, 2)])
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    cycle = [(0, 1), (1, 2), (2, 3), (3, 0)]
    assert rigidity_rank(square, cycle) == 4
    assert not is_rigid(square, cycle)
    assert is_rigid(square, [*cycle, (0, 2)])
    assert is_rigid(np.array([[0.0, 0.0]]), [])
    assert is_rigid(np.array([[0.0, 0.0], [1.0, 0.0]]), [(0, 1)])


def test_choose_leader_rule() -> None:
    ids = ["a", "b", "c", "d"]
    # star around c: c adjacent to all
    assert choose_leader(ids, [("c", "a"), ("c", "b"), ("c", "d"), ("a", "b")]) == "c"
    # complete: lowest id
    full = [(x, y) for i, x in enumerate(ids) for y in ids[i + 1 :]]
    assert choose_leader(ids, full) == "a"
    # path a-b-c-d: b and c have degree 2 and hop sum 4; tie broken by id
    assert choose_leader(ids, [("a", "b"), ("b", "c"), ("c", "d")]) == "b"
    # excluded robot skipped
    assert choose_leader(ids, full, excluded=["a"]) == "b"
    # 5 nodes: degree tie between x and y broken by hop sum
    ids5 = ["v", "w", "x", "y", "z"]
    edges = [("v", "w"), ("w", "x"), ("x", "y"), ("y", "z"), ("v", "x"), ("w", "y")]
    # degrees: v2 w3 x3 y3 z1; hop sums: w 1+1+1+2=5? (v1,x1,y1,z2)=5; x (v1,w1,y1,z2)=5;
    # y (x1,w1,z1,v2)=5 -> all tie -> lowest id "w"
    assert choose_leader(ids5, edges) == "w"
    edges2 = [*edges, ("x", "z")]  # x: degree 4 = n-1 -> adjacent to all
    assert choose_leader(ids5, edges2) == "x"


def test_principal_angle() -> None:
    assert principal_angle(np.array([[0.0, 0.0], [1.0, 1.0]])) == pytest.approx(math.pi / 4)
    assert principal_angle(np.array([[0.0, 1.0], [0.0, -1.0]])) == pytest.approx(math.pi / 2)
    assert principal_angle(np.array([[1.0, 0.0], [-1.0, 0.0]])) == pytest.approx(0.0)


def test_ellipse_from_margin_simple() -> None:
    a, b = ellipse_from_margin(np.array([[0.0, 0.0]]), 0.2)
    assert a == pytest.approx(0.2, rel=2e-3) and b == pytest.approx(0.2, rel=2e-3)
    # rectangle corners (+-0.5, +-0.25), r = 0.15
    uv = np.array([[0.5, 0.25], [0.5, -0.25], [-0.5, 0.25], [-0.5, -0.25]])
    a, b = ellipse_from_margin(uv, 0.15)
    assert a >= b
    # no worse than scaling the margin box (0.65 x 0.4) by sqrt(2), and not below the area
    # of the discs' own bounding box
    assert a * b <= 0.65 * 0.4 * 2 + 1e-9
    assert a * b * math.pi >= 4 * 0.65 * 0.4 * 0.78


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)), min_size=1, max_size=8),
    margin=st.floats(0.01, 0.5),
)
def test_ellipse_from_margin_encloses_discs(pts: list[tuple[float, float]], margin: float) -> None:
    uv = np.array(pts) - np.mean(pts, axis=0)
    a, b = ellipse_from_margin(uv, margin)
    assert a >= b > 0
    ang = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    u = uv[:, :1] + margin * np.cos(ang)
    v = uv[:, 1:] + margin * np.sin(ang)
    assert ((u / a) ** 2 + (v / b) ** 2 <= 1 + 1e-7).all()


# ---------------------------------------------------------------------------- check command


def _run_check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "check", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=False,
    )


@pytest.mark.parametrize("path", [S1, S2, SIX])
def test_check_ok(path: Path) -> None:
    res = _run_check(str(path))
    assert res.returncode == 0, res.stderr
    assert "rigidity rank" in res.stdout and "leader" in res.stdout


def test_check_bad(tmp_path: Path) -> None:
    data = _data(S1)
    data["groups"][0]["epsilon"] = -0.1
    p = _write(tmp_path, data, "paper_s1.toml")
    res = _run_check(str(p))
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "paper_s1.toml: groups[0].epsilon = -0.1: must be > 0" in lines[0]


def test_check_bad_override() -> None:
    res = _run_check(str(S1), "--set", "controller.nope=1")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "controller.nope" in res.stderr
