"""Unit tests of leader.role: the leader's own ellipse (unwrapped theta, rates), what it keeps
of the other leaders' ellipses, the packed dissemination vector, and what a leading Robot
publishes with it (through fleet.testing.FakeRuntime, paper_s2)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from agents.consensus import consensus_step
from agents.robot import Robot
from fleet.geometry import lookahead_point
from fleet.scenario import Scenario, load_scenario
from fleet.testing import FakeRuntime
from fleet.wire.keys import Category
from fleet.wire.messages import (
    Consensus,
    Dissemination,
    Ellipse,
    EllipseState,
    Header,
    Pose,
    State,
)
from leader.role import PACK_LEN, LeaderRole, pack, unpack

DT = 0.05


def test_own_ellipse_known_answers_and_rates() -> None:
    role = LeaderRole("g", theta_form=0.0, a=0.6, b=0.4, rate_window=5)
    e0 = role.own_ellipse(0.0, np.array([1.0, 0.0]), np.array([0.0, 0.0]))
    assert e0 == EllipseState(group="g", centre=(0.0, 0.0), a=0.6, b=0.4, theta=0.0,
                              centre_velocity=(0.0, 0.0), theta_rate=0.0, stamp=0.0)
    # the group moved 0.01 m along x in 0.1 s: the centre velocity is 0.1 m/s
    e1 = role.own_ellipse(0.1, np.array([1.01, 0.0]), np.array([0.01, 0.0]))
    assert e1.centre == (0.01, 0.0) and e1.theta == 0.0 and e1.stamp == 0.1
    assert e1.centre_velocity == pytest.approx((0.1, 0.0)) and e1.theta_rate == 0.0
    # the same time again (a repeated tick): the rates are not re-estimated
    e1b = role.own_ellipse(0.1, np.array([1.01, 0.0]), np.array([0.05, 0.0]))
    assert e1b.centre_velocity == e1.centre_velocity


def test_own_ellipse_keeps_theta_continuous_across_pi() -> None:
    role = LeaderRole("g", theta_form=0.0, a=0.6, b=0.4)
    c = np.zeros(2)
    before = role.own_ellipse(0.0, np.array([math.cos(math.pi - 0.1),
                                             math.sin(math.pi - 0.1)]), c)
    after = role.own_ellipse(0.1, np.array([math.cos(-math.pi + 0.1),
                                            math.sin(-math.pi + 0.1)]), c)
    assert before.theta == pytest.approx(math.pi - 0.1)
    assert after.theta == pytest.approx(math.pi + 0.1)  # not -pi + 0.1
    assert after.theta_rate == pytest.approx(2.0)  # 0.2 rad in 0.1 s


def test_receive_keeps_the_newest_of_other_groups_only() -> None:
    role = LeaderRole("g1", 0.0, 0.6, 0.4)
    e5 = EllipseState(group="g2", centre=(1.0, 0.0), a=0.6, b=0.4, theta=0.0)
    e3 = e5.model_copy(update={"centre": (0.0, 0.0)})
    role.receive(e5, 5)
    role.receive(e3, 3)  # older: ignored
    role.receive(EllipseState(group="g1", centre=(9.0, 9.0), a=0.6, b=0.4, theta=0.0), 9)
    assert role.known == {"g2": e5} and role.known_tick == {"g2": 5}


def test_pack_is_an_8_vector_and_unpack_inverts_it() -> None:
    e = EllipseState(group="g2", centre=(1.0, -2.0), a=0.6, b=0.4, theta=0.3,
                     centre_velocity=(0.1, 0.2), theta_rate=-0.5, stamp=4.25)
    v = pack(e, 2.0)  # a power of two: exact round trip
    assert PACK_LEN == 8 and v.shape == (PACK_LEN,)
    np.testing.assert_array_equal(v, 2.0 * np.array([1.0, 1.0, -2.0, 0.3, 0.1, 0.2, -0.5,
                                                     4.25]))
    assert unpack("g2", v, 0.6, 0.4) == e
    assert unpack("g2", 0.2 * v, 0.6, 0.4) is None  # indicator 0.4 < 0.5: not known
    assert pack(e.model_copy(update={"stamp": None}), 1.0)[7] == 0.0


# -- through the robot ------------------------------------------------------------------


def _point(sc: Scenario, rid: str) -> np.ndarray:
    return lookahead_point(sc.robot_by_id(rid).start, sc.robot.lookahead_m)


def _member_messages(rt: FakeRuntime, sc: Scenario, tick: int, carried: bool = False) -> None:
    """a2's State and Consensus (round 0, its estimate = its point) of `tick`: two
    messages, or (carried) one State carrying the round-0 consensus."""
    c = _point(sc, "a2")
    hdr = Header(stamp=tick * DT, tick=tick, sender="robot-a2")
    xy = (float(c[0]), float(c[1]))
    rt.node.deliver(rt.keys.state("g1", "a2"), State(
        seq=tick, robot="a2", point=xy, centroid=xy if carried else None, **hdr))
    if not carried:
        rt.node.deliver(rt.keys.consensus("g1", "a2"), Consensus(
            seq=tick, robot="a2", round=0, centroid=xy, **hdr))


def _pose(sc: Scenario, tick: int) -> Pose:
    x, y, phi = sc.robot_by_id("a1").start
    return Pose(seq=tick, stamp=tick * DT, tick=tick, sender="camera", robot="a1", x=x, y=y,
                phi=phi)


@pytest.mark.parametrize("carried", [False, True])
def test_leading_robot_publishes_its_ellipse_and_the_dissemination(carried: bool) -> None:
    sc = load_scenario("scenarios/paper_s2.toml")
    rt = FakeRuntime(ident="a1")
    robot = Robot(rt, sc, "a1")
    robot.declare()
    assert robot.is_leader and rt.keys.ellipse("g2") in rt.node.subscriptions
    g1 = sc.group("g1")
    role = LeaderRole("g1", float(sc.robot_by_id("a1").theta_form or 0.0),
                      float(g1.ellipse.a or 0), float(g1.ellipse.b or 0),
                      rate_window=sc.controller.ellipse_rate_window)
    p1, c2 = _point(sc, "a1"), _point(sc, "a2")
    w = np.array([0.5])  # Metropolis weight of the one-edge graph

    _member_messages(rt, sc, 0, carried)
    robot.step(_pose(sc, 0), time.perf_counter())
    # the State carries round 0 of the consensus, after the dissemination
    assert [p.category for p in rt.node.published] == [
        Category.DISSEMINATION, Category.STATE, Category.ELLIPSE,
        Category.COMMAND, Category.TELEMETRY]
    dis0 = rt.node.sent(Category.DISSEMINATION)[0]
    assert isinstance(dis0, Dissemination) and dis0.ellipses == []  # nothing known at tick 0
    ell0 = rt.node.sent(Category.ELLIPSE)[0]
    x_c = consensus_step(p1, [c2], w)
    assert isinstance(ell0, Ellipse) and ell0.ellipse == role.own_ellipse(0.0, p1, x_c)
    assert rt.node.published[2].key == rt.keys.ellipse("g1")

    # tick 1: the other leader's ellipse of tick 0 is read and passed on to the group
    g2 = EllipseState(group="g2", centre=(-1.02, -1.0), a=0.6, b=0.4, theta=1.5708,
                      stamp=0.0)
    rt.node.deliver(rt.keys.ellipse("g2"), Ellipse(seq=0, stamp=0.0, tick=0,
                                                   sender="robot-b1", ellipse=g2))
    _member_messages(rt, sc, 1, carried)
    rt.node.clear()
    robot.step(_pose(sc, 1), time.perf_counter())
    dis1 = rt.node.sent(Category.DISSEMINATION)[0]
    assert isinstance(dis1, Dissemination) and dis1.ellipses == [g2] and dis1.tick == 1
    ell1 = rt.node.sent(Category.ELLIPSE)[0]
    x_c = consensus_step(x_c, [c2], w)  # the reference did not move: no increment
    assert isinstance(ell1, Ellipse) and ell1.ellipse == role.own_ellipse(DT, p1, x_c)
    assert robot.metrics().extra["leader"] is True
    assert rt.node.missing == []
