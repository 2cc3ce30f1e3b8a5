"""Unit tests of agents.robot.Robot through fleet.testing.FakeRuntime (no Zenoh): what one
control tick publishes for given inputs — a normal tick, a stale neighbour (the trust
policy), a lost pose, a leader change after a member's liveliness goes away, consensus
dissemination rounds — and the process's refusal of an unknown --id."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from agents.cbf import safe_input
from agents.consensus import consensus_step
from agents.control import nominal_input, unicycle_from_point_velocity
from agents.ports import PoseMissed
from agents.process import cli, main
from agents.robot import Robot
from agents.tick import scale_to_limits
from fleet.errors import ConfigError
from fleet.geometry import lookahead_point
from fleet.net import ZenohEndpoints
from fleet.runtime import ProcessConfig
from fleet.scenario import Scenario, load_scenario
from fleet.testing import FakeRuntime
from fleet.wire.keys import Category
from fleet.wire.messages import (
    Command,
    Consensus,
    Dissemination,
    Ellipse,
    EllipseState,
    Pose,
    State,
    Telemetry,
)
from leader.role import LeaderRole

DT = 0.05  # 1 / control_hz of the three scenarios [s]


def _robot(name: str, rid: str) -> tuple[Robot, FakeRuntime, Scenario]:
    # the paper's algorithm: the ticks below are checked against safe_input written out
    # with the paper's rows (the project's additions have their own tests, test_liveness)
    sc = load_scenario(f"scenarios/{name}.toml", ["controller.profile=paper"])
    rt = FakeRuntime(ident=rid, lockstep_timeout_s=0.2)
    robot = Robot(rt, sc, rid)
    robot.declare()
    return robot, rt, sc


def _start(sc: Scenario, rid: str) -> tuple[float, float, float]:
    x, y, phi = sc.robot_by_id(rid).start
    return (x, y, phi)


def _point(sc: Scenario, rid: str) -> np.ndarray:
    return lookahead_point(_start(sc, rid), sc.robot.lookahead_m)


def _pose(sc: Scenario, rid: str, tick: int) -> Pose:
    x, y, phi = _start(sc, rid)
    return Pose(seq=tick, stamp=tick * DT, tick=tick, sender="camera", robot=rid,
                x=x, y=y, phi=phi)


def _state(sc: Scenario, rid: str, tick: int) -> State:
    p = _point(sc, rid)
    return State(seq=tick, stamp=tick * DT, tick=tick, sender=f"robot-{rid}", robot=rid,
                 point=(float(p[0]), float(p[1])))


def _send_states(rt: FakeRuntime, sc: Scenario, ids: list[str], tick: int,
                 lost: tuple[str, ...] = ()) -> None:
    """Neighbours' State of `tick` (those in `lost` dropped by a fault)."""
    for rid in ids:
        key = rt.keys.state(sc.group_of(rid).id, rid)
        if rid in lost:
            assert rt.node.drop(key, _state(sc, rid, tick)) == 1
        else:
            assert rt.node.deliver(key, _state(sc, rid, tick)) == 1


def _filter(sc: Scenario, rid: str, p: np.ndarray, u_nom: np.ndarray,
            neighbours: list[tuple[np.ndarray, float]], **kw: Any) -> Any:
    """safe_input with the scenario's settings, written out independently of the Robot."""
    g, gains, ctl = sc.group_of(rid), sc.gains, sc.controller
    f = sc.field
    return safe_input(
        p, u_nom, neighbours=neighbours, epsilon=g.epsilon,
        obstacles=[((o.centre[0], o.centre[1]), float(o.radius or 0.0))
                   for o in sc.obstacles if o.shape == "circle"],
        ellipses=kw.get("ellipses", []),
        gamma_formation=gains.formation.gamma, gamma_obstacle=gains.obstacle.gamma,
        gamma_group=gains.group.gamma,
        power={"formation": gains.formation.power, "obstacle": gains.obstacle.power,
               "group": gains.group.power, "field": gains.boundary.power},
        u_box=ctl.u_box, ellipse_rates=kw.get("rates", []), obstacle_ellipses=[],
        field=(f.x[0], f.x[1], f.y[0], f.y[1]), gamma_field=gains.boundary.gamma,
        field_margin=f.margin_m,
    )


def _command_of(sc: Scenario, u: np.ndarray, phi: float) -> tuple[float, float]:
    v, w = unicycle_from_point_velocity(u, phi, sc.robot.lookahead_m)
    return scale_to_limits(v, w, sc.robot.v_max, sc.robot.omega_max)


def _s1_neighbours(sc: Scenario) -> list[tuple[np.ndarray, float]]:
    return [(_point(sc, n), d) for n, d in sc.group("g1").neighbours("r1")]


def test_normal_tick_publishes_state_then_command_with_the_filters_u() -> None:
    robot, rt, sc = _robot("paper_s1", "r1")
    _send_states(rt, sc, ["r2", "r3", "r4"], 0)
    robot.step(_pose(sc, "r1", 0), time.perf_counter())

    pub = rt.node.published
    assert [p.category for p in pub] == [Category.STATE, Category.COMMAND, Category.TELEMETRY]
    st, cmd, tel = (p.message for p in pub)
    assert isinstance(st, State) and isinstance(cmd, Command) and isinstance(tel, Telemetry)
    assert pub[0].key == rt.keys.state("g1", "r1") and pub[1].key == rt.keys.command("g1", "r1")
    assert st.tick == cmd.tick == tel.tick == 0
    p = _point(sc, "r1")
    assert st.point == (float(p[0]), float(p[1]))

    u_nom = nominal_input(p, np.asarray(sc.robot_by_id("r1").goal), sc.controller.kp,
                          sc.controller.speed_limit)
    res = _filter(sc, "r1", p, u_nom, _s1_neighbours(sc))
    assert tel.u == (float(res.u[0]), float(res.u[1]))
    assert tel.u_nominal == (float(u_nom[0]), float(u_nom[1]))
    assert tel.status == res.status and not tel.holding
    assert (cmd.v, cmd.omega) == _command_of(sc, np.asarray(res.u), 0.0)
    m = robot.metrics()
    assert m.counters["ticks"] == 1 and m.counters["hold_ticks"] == 0
    assert m.extra["leader"] is True and m.extra["leader_changes"] == []
    assert rt.node.missing == []


def test_stale_neighbour_is_tolerated_in_a_rigid_graph_then_two_make_it_hold() -> None:
    robot, rt, sc = _robot("paper_s1", "r1")
    for k in range(4):
        # r2's State is lost from tick 1 on: at tick 3 it is 0.15 s old (limit 0.1 s)
        _send_states(rt, sc, ["r2", "r3", "r4"], k, lost=("r2",) if k >= 1 else ())
        robot.step(_pose(sc, "r1", k), time.perf_counter())
    tel = rt.node.sent(Category.TELEMETRY)
    assert isinstance(tel[-1], Telemetry)
    # K4 without the edge r1-r2 is still rigid: r2's last point is kept as a tether
    assert not tel[-1].holding and len(tel[-1].h["formation_upper"]) == 3

    for k in range(4, 8):
        # now r3 is silent too: from tick 6 (r3 0.15 s old) r1 keeps one fresh edge, not
        # rigid -> hold
        _send_states(rt, sc, ["r2", "r3", "r4"], k, lost=("r2", "r3"))
        robot.step(_pose(sc, "r1", k), time.perf_counter())
    last = rt.node.sent(Category.TELEMETRY)[-1]
    cmd = rt.node.sent(Category.COMMAND)[-1]
    assert isinstance(last, Telemetry) and isinstance(cmd, Command)
    assert last.holding and last.tick == 7
    # holding asks the filter for u = 0 with the stale points still in the rows
    p = _point(sc, "r1")
    res = _filter(sc, "r1", p, np.zeros(2), _s1_neighbours(sc))
    assert last.u == (float(res.u[0]), float(res.u[1]))
    assert (cmd.v, cmd.omega) == _command_of(sc, np.asarray(res.u), 0.0)
    assert robot.metrics().counters["hold_ticks"] == 2  # ticks 6 and 7
    # a tolerated stale edge is not booked; a holding tick's ages are (tick 6's, once
    # tick 7 happens): r2 last heard at t = 0
    ages = robot.metrics().extra["trust"]["max_data_age_s"]
    assert ages["neighbour:r2"] == pytest.approx(6 * DT)
    assert robot.metrics().extra["trust"]["holding_s"] == pytest.approx(DT)


def test_lost_pose_acts_on_the_newest_pose_then_holds_when_it_is_too_old() -> None:
    robot, rt, sc = _robot("paper_s1", "r1")
    key = rt.keys.pose("g1", "r1")
    rt.node.deliver(key, _pose(sc, "r1", 0))
    for k in range(4):
        if k >= 1:  # the camera's poses of ticks 1-3 are lost; this one is never used
            moved = _pose(sc, "r1", k).model_copy(update={"x": 5.0})
            rt.node.drop(key, moved)
        events = rt.mailbox.wait_event(0.0)
        assert len(events) == 1
        event = events[0]
        assert isinstance(event, tuple)
        ev, t_recv = event
        assert isinstance(ev, Pose | PoseMissed) and ev.tick == k
        _send_states(rt, sc, ["r2", "r3", "r4"], k)
        robot.handle(ev, t_recv)
    states = rt.node.sent(Category.STATE)
    tels = rt.node.sent(Category.TELEMETRY)
    cmds = rt.node.sent(Category.COMMAND)
    assert [m.tick for m in states if isinstance(m, State)] == [0, 1, 2, 3]
    assert [m.tick for m in cmds if isinstance(m, Command)] == [0, 1, 2, 3]
    p = _point(sc, "r1")
    for st in states:
        assert isinstance(st, State)
        assert st.stamp == 0.0 and st.point == (float(p[0]), float(p[1]))
    # the pose is 0.1 s old at tick 2 (still trusted), 0.15 s at tick 3 (hold)
    assert [isinstance(t, Telemetry) and t.holding for t in tels] == [False, False, False, True]
    assert sorted(set(rt.node.released)) == [0.0, DT, 2 * DT, 3 * DT]


def _s2_member_tick0(robot: Robot, rt: FakeRuntime, sc: Scenario, g2: EllipseState) -> None:
    """a2's tick 0 with its leader a1 alive: a1's State, Consensus round 0 and the
    Dissemination of g2's ellipse."""
    _send_states(rt, sc, ["a1"], 0)
    c1 = _point(sc, "a1")
    rt.node.deliver(rt.keys.consensus("g1", "a1"), Consensus(
        seq=0, stamp=0.0, tick=0, sender="robot-a1", robot="a1", round=0,
        centroid=(float(c1[0]), float(c1[1]))))
    rt.node.deliver(rt.keys.dissemination("g1"), Dissemination(
        seq=0, stamp=0.0, tick=0, sender="robot-a1", group="g1", ellipses=[g2]))
    robot.step(_pose(sc, "a2", 0), time.perf_counter())


def test_leader_change_when_the_leaders_liveliness_goes_away() -> None:
    robot, rt, sc = _robot("paper_s2", "a2")
    assert not robot.is_leader
    g2 = EllipseState(group="g2", centre=(-1.02, -1.0), a=0.6, b=0.4, theta=1.5708,
                      stamp=0.0)
    _s2_member_tick0(robot, rt, sc, g2)
    # round 0 of the consensus goes out in the State (no Consensus of its own)
    assert [p.category for p in rt.node.published] == [
        Category.STATE, Category.COMMAND, Category.TELEMETRY]
    st0 = rt.node.sent(Category.STATE)[0]
    p2 = _point(sc, "a2")
    assert isinstance(st0, State) and st0.centroid == (float(p2[0]), float(p2[1]))
    carried = st0.carried_consensus()
    assert carried is not None and carried.round == 0 and carried.robot == "a2"
    assert rt.keys.ellipse("g2") not in rt.node.subscriptions
    tel0 = rt.node.sent(Category.TELEMETRY)[0]
    assert isinstance(tel0, Telemetry) and len(tel0.h["group"]) == 1  # g2's ellipse

    assert rt.node.set_alive("robot-a1", False) == 1
    rt.node.clear()
    robot.step(_pose(sc, "a2", 1), time.perf_counter())

    assert robot.is_leader
    assert robot.metrics().extra["leader_changes"] == [
        {"group": "g1", "from": "a1", "to": "a2", "tick": 1, "sim_time_s": DT}]
    # the new leader follows the other leaders' ellipses and sends its own, and the
    # dissemination of what it knows (g2's ellipse, from the member days)
    assert rt.keys.ellipse("g2") in rt.node.subscriptions
    cats = [p.category for p in rt.node.published]
    # the State (carrying round 0) waits for what the leader learns first
    assert cats == [Category.DISSEMINATION, Category.STATE, Category.ELLIPSE,
                    Category.COMMAND, Category.TELEMETRY]
    dis = rt.node.sent(Category.DISSEMINATION)[0]
    assert isinstance(dis, Dissemination) and dis.ellipses == [g2]
    ell = rt.node.sent(Category.ELLIPSE)[0]
    assert isinstance(ell, Ellipse) and ell.tick == 1
    assert rt.node.published[2].key == rt.keys.ellipse("g1")
    # its ellipse: LeaderRole on its point and its centroid estimate, which mixed a1's
    # last (tick 0) estimate in each tick's round
    p2, c1 = _point(sc, "a2"), _point(sc, "a1")
    w = np.array([0.5])  # Metropolis weight of a one-edge graph
    x_c = consensus_step(consensus_step(p2, [c1], w), [c1], w)
    g1 = sc.group("g1")
    role = LeaderRole("g1", float(sc.robot_by_id("a2").theta_form or 0.0),
                      float(g1.ellipse.a or 0), float(g1.ellipse.b or 0),
                      rate_window=sc.controller.ellipse_rate_window)
    assert ell.ellipse == role.own_ellipse(DT, p2, x_c)
    # a1 is dead, so nobody waits for it: nothing is counted missing
    assert rt.node.missing == []


def test_consensus_dissemination_rounds_on_six_robot() -> None:
    robot, rt, sc = _robot("six_robot", "s1")
    ladder = sc.group("ladder")
    neigh = [n for n, _ in ladder.neighbours("s1")]
    _send_states(rt, sc, neigh, 0)
    rounds = sc.controller.dissemination_rounds
    for nid in neigh:
        c = _point(sc, nid)
        for rnd in range(rounds):
            rt.node.deliver(rt.keys.consensus("ladder", nid), Consensus(
                seq=rnd, stamp=0.0, tick=0, sender=f"robot-{nid}", robot=nid, round=rnd,
                centroid=(float(c[0]), float(c[1])), zeta={"tri": [0.0] * 8}))
    robot.step(_pose(sc, "s1", 0), time.perf_counter())
    cats = [p.category for p in rt.node.published]
    assert cats == [Category.STATE, *[Category.CONSENSUS] * rounds, Category.COMMAND,
                    Category.TELEMETRY]
    cons = rt.node.sent(Category.CONSENSUS)
    assert [m.round for m in cons if isinstance(m, Consensus)] == list(range(rounds))
    # a member's dissemination reference is zero: nothing known about "tri" yet
    first = cons[0]
    assert isinstance(first, Consensus) and first.zeta == {"tri": [0.0] * 8}
    p = _point(sc, "s1")
    assert first.centroid == (float(p[0]), float(p[1]))
    assert rt.node.missing == []


def test_unknown_id_is_one_line_and_exit_2(tmp_path: Any, capsys: Any) -> None:
    sc = load_scenario("scenarios/paper_s1.toml")
    path = tmp_path / "scenario.json"
    path.write_text(sc.model_dump_json())
    cfg = ProcessConfig(run="t", scenario_json=str(path), endpoints=ZenohEndpoints(),
                        ident="nope")
    with pytest.raises(ConfigError, match=r"nope.*r1, r2, r3, r4"):
        main(cfg)
    with pytest.raises(ConfigError, match="--id"):
        main(ProcessConfig(run="t", scenario_json=str(path), endpoints=ZenohEndpoints()))
    assert cli(["--run", "t", "--scenario-json", str(path), "--id", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("agents: ") and "nope" in err[0]
    assert "r1, r2, r3, r4" in err[0]
