"""The access policy generated from a scenario (fleet.net.acl): it allows what the
processes really declare (their publishers, subscriptions and liveliness watches, taken from
the real process classes on a fake node) and nothing of what the design forbids; Zenoh
accepts the generated config; metrics and control are accepted only from who may send them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from agents.robot import Robot
from camera_sim.process import Camera
from fleet.net import RouterAccess, ZenohEndpoints, zenoh_config
from fleet.net.acl import Grants, access_control, grants, robot_process
from fleet.scenario import Scenario, load_scenario
from fleet.testing import FakeNode, FakeRuntime
from fleet.wire.checks import Bounds, control_check, metrics_check
from fleet.wire.keys import Keys
from fleet.wire.messages import Control, ProcessMetrics
from plant_sim.process import Plant

ROOT = Path(__file__).resolve().parents[2]
# every shipped scenario, and the all_pairs baseline of the two-group one
CASES = [(p.stem, ()) for p in sorted((ROOT / "scenarios").glob("*.toml"))] + [
    ("paper_s2", ("controller.inter_group=all_pairs",)),
    ("paper_s2", ("controller.ellipse_sharing=area",)),
    ("six_robot", ("controller.ellipse_sharing=area",))]


def _covered(key: str, allowed: tuple[str, ...]) -> bool:
    """True if a rule on one of `allowed` applies to `key` (Zenoh: the rule's key
    expression must include the message's)."""
    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(a).includes(k) for a in allowed)


def _declared(node: FakeNode) -> tuple[list[str], list[str], list[str]]:
    return ([p.key for p in node.publishers], list(node.subscriptions),
            [w for w, _ in node.watches])


def _assert_allowed(node: FakeNode, g: Grants) -> None:
    pubs, subs, watches = _declared(node)
    assert pubs and subs
    for key in pubs:
        assert _covered(key, g.put), f"{node.name} publishes {key}: not in its grants"
    for key in subs:
        assert _covered(key, g.sub), f"{node.name} subscribes {key}: not in its grants"
    for key in watches:
        assert _covered(key, g.watch), f"{node.name} watches {key}: not in its grants"


def _scenario(name: str, overrides: tuple[str, ...]) -> Scenario:
    return load_scenario(ROOT / "scenarios" / f"{name}.toml", overrides)


@pytest.mark.parametrize(("name", "overrides"), CASES)
def test_policy_allows_every_declaration_of_the_processes(
        name: str, overrides: tuple[str, ...]) -> None:
    sc = _scenario(name, overrides)
    if getattr(sc, "plant", "sim") != "sim":
        pytest.skip("ROS 2 plant: the bridge's grants are checked separately")
    g = grants(sc, Keys("test"))
    for rid in sc.robot_ids():
        rt = FakeRuntime(ident=rid)
        robot = Robot(rt, sc, rid)
        robot.declare()
        if sc.controller.inter_group != "all_pairs":
            robot.ports.lead_subscriptions()  # any member may be elected leader
        area = robot.ports.area
        if area is not None and not area.started:
            area.start((0.0, 0.0))  # an elected leader's cells and cell publisher
        _assert_allowed(rt.node, g[robot_process(rid)])
    for cls, role in ((Plant, "plant"), (Camera, "camera")):
        rt = FakeRuntime(role=role)
        cls(rt, sc).declare()  # type: ignore[arg-type]
        _assert_allowed(rt.node, g[role])


def test_robots_read_only_their_graph_neighbours() -> None:
    sc = _scenario("six_robot", ())
    k = Keys("test")
    g = grants(sc, k)
    for grp in sc.groups:
        for r in grp.robots:
            mine = g[robot_process(r.id)]
            neigh = {n for n, _ in grp.neighbours(r.id)}
            for other in sc.robot_ids():
                og = sc.group_of(other).id
                assert (k.state(og, other) in mine.sub) == (other in neigh)
                assert (k.command(og, other) in mine.put) == (other == r.id)
            assert k.pose(grp.id, r.id) in mine.sub
            assert not any(k.pose(grp.id, o) in mine.put for o in sc.robot_ids())
            assert k.truth() not in mine.put and k.control() not in mine.put
            # its group's ellipse (any member may lead), no other group's
            assert k.ellipse(grp.id) in mine.put
            assert all(k.ellipse(o.id) not in mine.put for o in sc.groups if o.id != grp.id)
    assert not any(k.everything() in gr.sub for n, gr in g.items()
                   if n not in ("recorder", "observer", "router"))
    only_orch = [n for n, gr in g.items() if _covered(k.ack(), gr.put)]
    assert sorted(only_orch) == ["orchestrator", "router"]


def test_zenoh_accepts_the_generated_router_config(tmp_path: Path) -> None:
    sc = _scenario("paper_s2", ())
    policy = access_control(grants(sc, Keys("test")))
    ids = [r["id"] for r in policy["rules"]]
    assert len(ids) == len(set(ids))
    assert all(r["key_exprs"] for r in policy["rules"])
    assert {i for p in policy["policies"] for i in p["rules"]} == set(ids)
    (tmp_path / "d").write_text("plant:x\n")
    conf = zenoh_config(ZenohEndpoints(mode="router"),
                        access=RouterAccess(str(tmp_path / "d"), policy))
    back = json.loads(conf.get_json("access_control"))
    assert back["default_permission"] == "deny" and back["enabled"] is True
    assert len(back["rules"]) == len(ids)


def _metrics(name: str, sender: str, role: str = "robot") -> ProcessMetrics:
    return ProcessMetrics(seq=0, stamp=0.0, sender=sender, name=name, role=role, pid=1,
                          traffic=[], samples={}, counters={})


def test_metrics_are_accepted_only_from_the_process_they_name() -> None:
    b = Bounds.from_scenario(_scenario("paper_s2", ()))
    check = metrics_check(b, "robot-a1", "robot")
    assert check(_metrics("robot-a1", "robot-a1")) is None
    assert check(_metrics("robot-a2", "robot-a2")) == "sender"  # on a1's key
    assert check(_metrics("robot-a1", "robot-a2")) == "sender"
    assert check(_metrics("robot-a1", "robot-a1", role="plant")) == "role"


def test_control_only_from_its_senders() -> None:
    check = control_check(("orchestrator", "inject"))
    ok = Control(seq=0, stamp=0.0, sender="inject", command="fault", payload={})
    forged = Control(seq=0, stamp=0.0, sender="robot-a2", command="stop", payload={})
    assert check(ok) is None
    assert check(forged) == "sender"


def test_silent_losses_of_a_secured_lockstep_run_are_pointed_out(tmp_path: Path) -> None:
    from orchestration.security import silence_hint, startup_hint, write_access

    sc = _scenario("paper_s2", ())
    access = write_access(sc, Keys("test"), tmp_path)
    clean = {"mode": "lockstep", "faults": {"per_fault": []}, "plant": {
        "command_timeouts": {"a1": 0}}, "communication": {"by_category": {
            "formation_state": {"messages": 10}}}}
    lost = {**clean, "communication": {"by_category": {
        "formation_state": {"messages": 10, "missing": 3}}}}
    assert silence_hint(clean, access) is None
    assert silence_hint(lost, None) is None  # --insecure: nothing to blame on a policy
    assert silence_hint({**lost, "mode": "realtime"}, access) is None
    hint = silence_hint(lost, access)
    assert hint is not None and "3 expected message(s)" in hint and "access_control" in hint
    timed_out = {**clean, "plant": {"command_timeouts": {"a1": 2}}}
    assert silence_hint(timed_out, access) is not None
    assert startup_hint(access, "processes not up (1 of 7 ...)").startswith("; under")
    assert startup_hint(access, "robot-a1 exited during start-up: exit code 1") == ""
    assert startup_hint(None, "processes not up (1 of 7 ...)") == ""


@pytest.mark.parametrize("name, overrides", [
    *CASES, ("paper_s2", ("controller.ellipse_sharing=area",))])
def test_covering_subscriptions_equal_the_exhaustive_intersection(
        name: str, overrides: tuple[str, ...]) -> None:
    """The shortcut of fleet.net.acl (only wildcards can cover another key) finds exactly
    what intersecting every subscription with every put finds."""
    from fleet.net.acl import _covering_subscriptions

    g = grants(_scenario(name, overrides), Keys("test"))
    subs = [s for x in g.values() for s in x.sub]
    for who, x in g.items():
        own = set(x.put)
        want = [s for s in dict.fromkeys(subs) if s not in own and any(
            zenoh.KeyExpr(s).intersects(zenoh.KeyExpr(p)) for p in own)]
        assert _covering_subscriptions(x.put, subs) == want, who


def test_policy_grows_linearly_with_the_fleet() -> None:
    """Per-group wildcard grants (issue 24): a robot's grants do not grow with the number
    of other groups or robots, so the policy's size is O(N), not O(N^2)."""
    from fleet.scenario.generate import generate_grid_scenario
    from fleet.scenario.load import scenario_from_data

    def robot_entries(c: int) -> int:
        g = grants(scenario_from_data(generate_grid_scenario(c, 4), f"grid {c}x4"),
                   Keys("test"))
        return max(len(x.sub) + len(x.watch) for n, x in g.items() if n.startswith("robot-"))

    assert robot_entries(4) == robot_entries(16)
