"""The dissemination strategies (agents/dissemination/) through fleet.testing.FakeRuntime:
for each mode, known messages in and the messages out, the State sent exactly once per
tick (from the pose callback or the control thread), the schedule's waits as the tick
really waits, and a role swap mid-run (a member becomes its group's leader)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agents.dissemination import (
    AllPairs,
    ConsensusLeader,
    ConsensusMember,
    DirectLeader,
    DirectMember,
    LoneGroup,
    Phase,
)
from agents.robot import Robot
from fleet.geometry import lookahead_point
from fleet.scenario import Scenario, load_scenario
from fleet.testing import FakeRuntime
from fleet.wire.keys import Category
from fleet.wire.messages import (
    AllPairsState,
    Consensus,
    Dissemination,
    Ellipse,
    EllipseState,
    Pose,
    State,
    Telemetry,
)
from leader.role import pack

DT = 0.05  # 1 / control_hz of the scenarios [s]
G2 = EllipseState(group="g2", centre=(-1.0, -1.0), a=0.6, b=0.4, theta=1.5, stamp=0.0)


def _robot(name: str, rid: str, *sets: str, realtime: bool = False
           ) -> tuple[Robot, FakeRuntime, Scenario]:
    sc = load_scenario(f"scenarios/{name}.toml", list(sets))
    rt = FakeRuntime(ident=rid, lockstep_timeout_s=0.2,
                     mode="realtime" if realtime else "lockstep")
    robot = Robot(rt, sc, rid)
    robot.declare()
    return robot, rt, sc


def _point(sc: Scenario, rid: str) -> tuple[float, float]:
    p = lookahead_point(sc.robot_by_id(rid).start, sc.robot.lookahead_m)
    return (float(p[0]), float(p[1]))


def _pose(sc: Scenario, rid: str, k: int) -> Pose:
    x, y, phi = sc.robot_by_id(rid).start
    return Pose(seq=k, stamp=k * DT, tick=k, sender="camera", robot=rid, x=x, y=y, phi=phi)


def _state(sc: Scenario, rid: str, k: int, *, carry: bool = False) -> State:
    """rid's State of tick k (carrying its round-0 consensus, its own point as centroid)."""
    p = _point(sc, rid)
    return State(seq=k, stamp=k * DT, tick=k, sender=f"robot-{rid}", robot=rid, point=p,
                 centroid=p if carry else None)


def _states(rt: FakeRuntime, sc: Scenario, ids: list[str], k: int, *, carry: bool) -> None:
    for rid in ids:
        key = rt.keys.state(sc.group_of(rid).id, rid)
        assert rt.node.deliver(key, _state(sc, rid, k, carry=carry)) == 1


def _consensus(rt: FakeRuntime, sc: Scenario, rid: str, k: int, rounds: int,
               zeta: dict[str, list[float]]) -> None:
    p = _point(sc, rid)
    for rnd in range(rounds):
        rt.node.deliver(rt.keys.consensus(sc.group_of(rid).id, rid), Consensus(
            seq=rnd, stamp=k * DT, tick=k, sender=f"robot-{rid}", robot=rid, round=rnd,
            centroid=p, zeta=zeta))


def _tick(robot: Robot, rt: FakeRuntime, sc: Scenario, k: int) -> list[Category]:
    """Tick k with the pose delivered through the pose callback first (as in a run: the
    outbox is open); returns the categories published, in order."""
    rt.node.clear()
    pose = _pose(sc, robot.id, k)
    assert rt.node.deliver(rt.keys.pose(sc.group_of(robot.id).id, robot.id), pose) == 1
    robot.step(pose, time.perf_counter())
    return [p.category for p in rt.node.published]


def _one_state_per_tick(rt: FakeRuntime, k: int) -> State:
    states = [m for m in rt.node.sent(Category.STATE) if isinstance(m, State)]
    assert [s.tick for s in states] == [k]
    return states[0]


def test_lone_group_carries_round_0_in_the_state_sent_once_by_the_control_thread() -> None:
    robot, rt, sc = _robot("paper_s1", "r1")
    assert type(robot.strategy) is LoneGroup
    sch = robot.strategy.schedule
    assert sch.round0_in_state and Phase.STATE not in sch.phases
    assert sch.waits == (Category.CONSENSUS, Category.STATE)
    robot.outbox.open(sch)
    for k in range(3):
        _states(rt, sc, ["r2", "r3", "r4"], k, carry=True)
        cats = _tick(robot, rt, sc, k)
        # nothing from the pose callback: the State rides with round 0, no Consensus
        assert cats == [Category.STATE, Category.COMMAND, Category.TELEMETRY]
        st = _one_state_per_tick(rt, k)
        carried = st.carried_consensus()
        assert carried is not None and carried.round == 0
    assert rt.node.missing == []


def test_lone_group_of_the_paper_sends_the_state_from_the_pose_callback() -> None:
    robot, rt, sc = _robot("paper_s1", "r1", "controller.profile=paper")
    sch = robot.strategy.schedule
    assert type(robot.strategy) is LoneGroup and not sch.round0_in_state
    robot.outbox.open(sch)
    rt.node.deliver(rt.keys.pose("g1", "r1"), _pose(sc, "r1", 0))
    # the callback sent it, before any tick ran
    assert [p.category for p in rt.node.published] == [Category.STATE]
    _states(rt, sc, ["r2", "r3", "r4"], 0, carry=False)
    robot.step(_pose(sc, "r1", 0), time.perf_counter())
    st = _one_state_per_tick(rt, 0)
    assert st.centroid is None and st.point == _point(sc, "r1")
    # a lost pose: the control thread sends the tick's State, once
    rt.node.clear()
    _states(rt, sc, ["r2", "r3", "r4"], 1, carry=False)
    robot.handle(robot.poses.newest_as(1), time.perf_counter())
    assert _one_state_per_tick(rt, 1).stamp == 0.0


def test_direct_leader_reads_tick_k_minus_1_ellipses_and_disseminates_them() -> None:
    robot, rt, sc = _robot("paper_s2", "a1")
    assert type(robot.strategy) is DirectLeader and robot.strategy.schedule.round0_in_state
    robot.outbox.open(robot.strategy.schedule)
    _states(rt, sc, ["a2"], 0, carry=True)
    assert _tick(robot, rt, sc, 0) == [Category.DISSEMINATION, Category.STATE,
                                       Category.ELLIPSE, Category.COMMAND, Category.TELEMETRY]
    dis0 = rt.node.sent(Category.DISSEMINATION)[0]
    assert isinstance(dis0, Dissemination) and dis0.ellipses == []  # nothing known at 0
    # g2's leader's ellipse of tick 0 arrives; tick 1 reads it and passes it on
    rt.node.deliver(rt.keys.ellipse("g2"), Ellipse(seq=0, stamp=0.0, tick=0,
                                                   sender="robot-b1", ellipse=G2))
    _states(rt, sc, ["a2"], 1, carry=True)
    _tick(robot, rt, sc, 1)
    dis1 = rt.node.sent(Category.DISSEMINATION)[0]
    assert isinstance(dis1, Dissemination) and dis1.ellipses == [G2] and dis1.tick == 1
    _one_state_per_tick(rt, 1)
    tel = rt.node.sent(Category.TELEMETRY)[0]
    assert isinstance(tel, Telemetry) and len(tel.h["group"]) == 1  # g2's ellipse row
    assert rt.node.missing == []


def test_direct_member_takes_the_other_groups_from_the_dissemination() -> None:
    robot, rt, sc = _robot("paper_s2", "a2")
    assert type(robot.strategy) is DirectMember
    robot.outbox.open(robot.strategy.schedule)
    _states(rt, sc, ["a1"], 0, carry=True)
    rt.node.deliver(rt.keys.dissemination("g1"), Dissemination(
        seq=0, stamp=0.0, tick=0, sender="robot-a1", group="g1", ellipses=[G2]))
    assert _tick(robot, rt, sc, 0) == [Category.STATE, Category.COMMAND, Category.TELEMETRY]
    _one_state_per_tick(rt, 0)
    assert robot.io.know.ellipses == {"g2": G2}
    # no Dissemination at tick 1 (lost): what it knew stays
    _states(rt, sc, ["a1"], 1, carry=True)
    rt.node.drop(rt.keys.dissemination("g1"), Dissemination(
        seq=1, stamp=DT, tick=1, sender="robot-a1", group="g1", ellipses=[]))
    _tick(robot, rt, sc, 1)
    assert robot.io.know.ellipses == {"g2": G2}
    assert rt.node.missing == []


def test_consensus_leader_feeds_its_packed_knowledge_into_the_rounds() -> None:
    robot, rt, sc = _robot("paper_s2", "a1", "controller.dissemination=consensus")
    assert type(robot.strategy) is ConsensusLeader
    sch = robot.strategy.schedule
    assert not sch.round0_in_state and sch.phases[0] is Phase.STATE
    robot.outbox.open(sch)
    rounds = robot.params.rounds
    zero = {"g2": [0.0] * 8}
    for k in range(2):
        _states(rt, sc, ["a2"], k, carry=False)
        _consensus(rt, sc, "a2", k, rounds, zero)
        if k == 1:
            rt.node.deliver(rt.keys.ellipse("g2"), Ellipse(seq=0, stamp=0.0, tick=0,
                                                           sender="robot-b1", ellipse=G2))
        cats = _tick(robot, rt, sc, k)
        # the State from the pose callback, then every round as a Consensus of its own
        assert cats == [Category.STATE, *[Category.CONSENSUS] * rounds, Category.ELLIPSE,
                        Category.COMMAND, Category.TELEMETRY]
        _one_state_per_tick(rt, k)
    first = rt.node.sent(Category.CONSENSUS)[0]
    assert isinstance(first, Consensus) and first.round == 0
    # tick 1: the reference n_k * pack(g2) entered the estimate (reference increment)
    assert first.zeta["g2"] == pytest.approx(list(pack(G2, 2.0)))
    assert rt.node.missing == []


def test_consensus_member_reads_the_other_groups_from_its_estimates() -> None:
    robot, rt, sc = _robot("paper_s2", "a2", "controller.dissemination=consensus")
    assert type(robot.strategy) is ConsensusMember
    robot.outbox.open(robot.strategy.schedule)
    rounds = robot.params.rounds
    _states(rt, sc, ["a1"], 0, carry=False)
    # the leader's estimate holds n_k * pack(g2): one round mixes it in
    _consensus(rt, sc, "a1", 0, rounds, {"g2": [float(x) for x in pack(G2, 2.0)]})
    cats = _tick(robot, rt, sc, 0)
    assert cats == [Category.STATE, *[Category.CONSENSUS] * rounds, Category.COMMAND,
                    Category.TELEMETRY]
    _one_state_per_tick(rt, 0)
    known = robot.io.know.ellipses["g2"]
    assert known.centre == pytest.approx(G2.centre) and known.theta == pytest.approx(G2.theta)
    assert rt.node.missing == []


def test_all_pairs_sends_state_and_all_pairs_state_once_and_avoids_robots() -> None:
    robot, rt, sc = _robot("paper_s2", "a1", "controller.inter_group=all_pairs")
    assert type(robot.strategy) is AllPairs
    robot.outbox.open(robot.strategy.schedule)
    for k in range(2):
        _states(rt, sc, ["a2"], k, carry=False)
        for rid in ("b1", "b2"):
            x, y = _point(sc, rid)
            rt.node.deliver(rt.keys.all_pairs("g2", rid), AllPairsState(
                seq=k, stamp=k * DT, tick=k, sender=f"robot-{rid}", robot=rid, group="g2",
                point=(x + 0.01 * k, y)))
        cats = _tick(robot, rt, sc, k)
        assert cats == [Category.STATE, Category.ALL_PAIRS, Category.COMMAND,
                        Category.TELEMETRY]
        _one_state_per_tick(rt, k)
        ap = rt.node.sent(Category.ALL_PAIRS)
        assert [m.tick for m in ap if isinstance(m, AllPairsState)] == [k]
    # both other robots are rows (moving at 0.2 m/s by their last two states)
    tel = rt.node.sent(Category.TELEMETRY)[0]
    assert isinstance(tel, Telemetry) and len(tel.h["group"]) == 2
    assert rt.node.missing == []


@pytest.mark.parametrize(("name", "rid", "sets"), [
    ("paper_s2", "a1", ()), ("paper_s2", "a2", ()),
    ("paper_s2", "a1", ("controller.dissemination=consensus",)),
    ("paper_s2", "a1", ("controller.inter_group=all_pairs",)),
])
def test_the_schedules_waits_are_what_a_silent_tick_waits_for(
        name: str, rid: str, sets: tuple[str, ...]) -> None:
    # realtime: a wait that times out does not make its peer unresponsive (lockstep
    # would stop waiting for it, and so hide its later waits of the tick)
    robot, rt, sc = _robot(name, rid, *sets, realtime=True)
    peer = "a2" if rid == "a1" else "a1"
    _states(rt, sc, [peer], 0, carry=robot.strategy.schedule.round0_in_state)
    robot.step(_pose(sc, rid, 0), time.perf_counter())
    rt.node.missing.clear()
    robot.step(_pose(sc, rid, 1), time.perf_counter())  # nothing arrives for tick 1
    waited = list(dict.fromkeys(cat for cat, _ in rt.node.missing))
    assert tuple(waited) == robot.strategy.schedule.waits


def test_role_swap_mid_run_replaces_the_strategy_and_keeps_one_state_per_tick() -> None:
    robot, rt, sc = _robot("paper_s2", "a2")
    member = robot.strategy
    assert type(member) is DirectMember
    robot.outbox.open(member.schedule)
    _states(rt, sc, ["a1"], 0, carry=True)
    rt.node.deliver(rt.keys.dissemination("g1"), Dissemination(
        seq=0, stamp=0.0, tick=0, sender="robot-a1", group="g1", ellipses=[G2]))
    _tick(robot, rt, sc, 0)
    assert rt.node.set_alive("robot-a1", False) == 1
    cats = _tick(robot, rt, sc, 1)
    leader = robot.strategy
    assert type(leader) is DirectLeader and robot.outbox.pose_schedule is leader.schedule
    assert cats == [Category.DISSEMINATION, Category.STATE, Category.ELLIPSE,
                    Category.COMMAND, Category.TELEMETRY]
    _one_state_per_tick(rt, 1)
    dis = rt.node.sent(Category.DISSEMINATION)[0]
    assert isinstance(dis, Dissemination) and dis.ellipses == [G2]  # from member days
    _tick(robot, rt, sc, 2)
    assert robot.strategy is leader  # nothing changed: the same object
    _one_state_per_tick(rt, 2)


def test_consensus_path_role_swap_on_six_robot() -> None:
    robot, rt, sc = _robot("six_robot", "s5")
    assert type(robot.strategy) is ConsensusMember
    assert rt.node.set_alive("robot-s2", False) == 1
    neigh = [n for n in robot.params.neigh_ids if n != "s2"]
    _states(rt, sc, neigh, 0, carry=False)
    for nid in neigh:
        _consensus(rt, sc, nid, 0, robot.params.rounds, {"tri": [0.0] * 8})
    robot.step(_pose(sc, "s5", 0), time.perf_counter())
    assert robot.is_leader and type(robot.strategy) is ConsensusLeader
    _one_state_per_tick(rt, 0)
    ell = rt.node.sent(Category.ELLIPSE)
    assert len(ell) == 1 and isinstance(ell[0], Ellipse) and ell[0].ellipse.group == "ladder"
    assert np.isfinite(ell[0].ellipse.theta)
