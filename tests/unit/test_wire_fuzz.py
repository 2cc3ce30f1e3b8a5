"""The validated boundary of fleet.net.node.screen (size, parse, context check) under
hypothesis: random bytes, truncated and mutated valid messages, NaN / inf / huge numbers,
wrong ids, future and past ticks, list lengths off the scenario, oversize payloads. No
exception escapes, every bad message is rejected with its reason and booked by its check.
Then the same path through a real Node on a loopback Zenoh session (rejects counted per
key and reason; a callback that raises is logged once and the node goes on), and the
trust policy's reading of a link that keeps delivering rejects (the robot holds).

What the checks cost per message: docs/COMMUNICATION.md, "Validation"."""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.robot import Robot
from fleet.net import Node, ZenohEndpoints, free_loopback_port, open_session
from fleet.net.node import screen
from fleet.scenario import Scenario, load_scenario
from fleet.testing import FakeRuntime
from fleet.wire.checks import (
    NO_CLAIM,
    RESYNC,
    Bounds,
    TickClock,
    WireCheck,
    all_pairs_check,
    command_check,
    consensus_check,
    control_check,
    dissemination_check,
    ellipse_check,
    metrics_check,
    pose_check,
    state_check,
    truth_check,
)
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import (
    AllPairsState,
    Command,
    Consensus,
    Control,
    Dissemination,
    Ellipse,
    EllipseState,
    Message,
    Pose,
    ProcessMetrics,
    State,
    Telemetry,
    TrafficCount,
    Truth,
    encode,
)

SC = load_scenario("scenarios/paper_s2.toml")
B = Bounds.from_scenario(SC)
G1, G2 = list(B.groups)
A1, A2 = B.groups[G1]
B1 = B.groups[G2][0]
NOW = 40  # the receiver's clock in these tests [ticks]
DT = B.dt
FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _clock() -> TickClock:
    c = TickClock(B.max_tick)
    c.set(NOW)
    return c


def _es(group: str = G2, **kw: Any) -> EllipseState:
    base: dict[str, Any] = dict(group=group, centre=(0.5, 0.2), a=0.4, b=0.2, theta=0.3,
                                centre_velocity=(0.01, 0.0), theta_rate=0.0,
                                stamp=NOW * DT)
    return EllipseState(**{**base, **kw})


def _hdr(sender: str, tick: int = NOW, seq: int = 7) -> dict[str, Any]:
    return dict(seq=seq, stamp=tick * DT, tick=tick, sender=sender)


# one valid message and a fresh check for every decoder of the fleet's processes
Case = tuple[type[Message], Callable[[], Message], Callable[[], WireCheck[Any]]]
CASES: dict[str, Case] = {
    "pose": (Pose, lambda: Pose(**_hdr("camera"), robot=A1, x=0.1, y=-0.2, phi=1.0),
             lambda: pose_check(B, _clock(), A1)),
    "state": (State, lambda: State(**_hdr(f"robot-{A2}"), robot=A2, point=(0.1, 0.2)),
              lambda: state_check(B, _clock(), A2)),
    "state_carrying": (State, lambda: State(
        **_hdr(f"robot-{A2}"), robot=A2, point=(0.1, 0.2), centroid=(0.1, 0.2),
        zeta={G2: [1.0, 0.5, 0.2, 0.3, 0.0, 0.0, 0.0, NOW * DT]}),
        lambda: state_check(B, _clock(), A2)),
    "consensus": (Consensus, lambda: Consensus(
        **_hdr(f"robot-{A2}"), robot=A2, round=0, centroid=(0.1, 0.2),
        zeta={G2: [1.0, 0.5, 0.2, 0.3, 0.0, 0.0, 0.0, NOW * DT]}),
        lambda: consensus_check(B, _clock(), A2)),
    "ellipse": (Ellipse, lambda: Ellipse(**_hdr(f"robot-{B1}"), ellipse=_es()),
                lambda: ellipse_check(B, _clock(), G2)),
    "dissemination": (Dissemination, lambda: Dissemination(
        **_hdr(f"robot-{A1}"), group=G1, ellipses=[_es()]),
        lambda: dissemination_check(B, _clock(), G1)),
    "all_pairs": (AllPairsState, lambda: AllPairsState(
        **_hdr(f"robot-{B1}"), robot=B1, group=G2, point=(0.3, 0.1)),
        lambda: all_pairs_check(B, _clock(), G2, B1)),
    "command": (Command, lambda: Command(**_hdr(f"robot-{A1}"), robot=A1, v=0.1, omega=-1.0),
                lambda: command_check(B, _clock(), A1)),
    "truth": (Truth, lambda: Truth(
        **_hdr("plant"), robots=list(B.robots), poses=[(0.1 * i, 0.2, 0.0) for i in range(4)],
        commands=[(0.1, 0.5)] * 4, substeps=[[(0.0, 0.0, 0.0)] * 4] * 4, plant_dt=0.01),
        lambda: truth_check(B, _clock())),
    "control": (Control, lambda: Control(**_hdr("orchestrator", -1), command="start"),
                control_check),
    "metrics": (ProcessMetrics, lambda: ProcessMetrics(
        **_hdr("robot-a1", -1), name="robot-a1", role="robot", pid=12,
        traffic=[TrafficCount(direction="sent", category="command", peer="plant",
                              messages=3, bytes=300)],
        samples={"qp_solve_us": [10.0, 12.5]}, counters={"ticks": 3}),
        lambda: metrics_check(B)),
}
KNOWN_REASONS = {"size", "json", "non_finite", "range", "schema", "sender", "robot_id",
                 "group_id", "position", "speed", "angle", "stamp", "axes", "length",
                 "tick_future", "tick_past", "seq"}


def _screen(name: str, payload: bytes, check: WireCheck[Any] | None = None) -> str:
    model, _, make_check = CASES[name]
    chk = check if check is not None else make_check()
    before = len(chk.rejected_at)
    msg, reason = screen(model, payload, chk)
    if msg is None:
        assert reason in KNOWN_REASONS
        # booked for the trust policy, unless the payload was no message at all
        assert len(chk.rejected_at) == before + (reason not in NO_CLAIM)
    else:
        assert reason == "" and isinstance(msg, model)
    return reason


def _json(name: str) -> dict[str, Any]:
    loaded: dict[str, Any] = json.loads(encode(CASES[name][1]()))
    return loaded


def _dump(d: dict[str, Any]) -> bytes:
    return json.dumps(d, allow_nan=True).encode()


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_valid_message_of_every_decoder_passes(name: str) -> None:
    assert _screen(name, encode(CASES[name][1]())) == ""


@pytest.mark.parametrize("name", sorted(CASES))
@FUZZ
@given(data=st.binary(max_size=600))
def test_random_bytes_are_rejected_never_raised(name: str, data: bytes) -> None:
    reason = _screen(name, data)
    assert reason != ""  # random bytes are never a valid message here


@pytest.mark.parametrize("name", sorted(CASES))
@FUZZ
@given(cut=st.integers(min_value=0, max_value=10**6))
def test_truncated_messages_are_rejected(name: str, cut: int) -> None:
    full = encode(CASES[name][1]())
    assert _screen(name, full[: cut % len(full)]) == "json"


def _paths(d: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[tuple[Any, ...], Any]]:
    """Every leaf (path, value) of a JSON value."""
    if isinstance(d, dict):
        return [p for k, v in d.items() for p in _paths(v, (*prefix, k))]
    if isinstance(d, list):
        return [p for i, v in enumerate(d) for p in _paths(v, (*prefix, i))]
    return [(prefix, d)]


def _set(d: Any, path: tuple[Any, ...], value: Any) -> None:
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


@pytest.mark.parametrize("name", sorted(CASES))
@FUZZ
@given(data=st.data(), bad=st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308,
                                             "x", None, [], {}, 10**30]))
def test_mutated_numbers_are_rejected_or_harmless(name: str, data: st.DataObject,
                                                  bad: Any) -> None:
    d = _json(name)
    numeric = [(p, v) for p, v in _paths(d) if isinstance(v, float | int)
               and not isinstance(v, bool)]
    path, _ = data.draw(st.sampled_from(numeric))
    _set(d, path, bad)
    reason = _screen(name, _dump(d))
    if isinstance(bad, float) and not math.isfinite(bad):
        assert reason == "non_finite", path
    elif name not in ("control", "metrics") and bad in (1e308, -1e308, 10**30) and path[0] in (
            "x", "y", "point", "centroid", "poses", "substeps", "v", "omega", "phi", "stamp"):
        assert reason != "", path  # out of the field, the limits or the run
    # elsewhere (a counter, a sample, a pid) a huge but finite number may be legitimate


@pytest.mark.parametrize("name", sorted(set(CASES) - {"control", "metrics"}))
@FUZZ
@given(sender=st.text(max_size=12))
def test_wrong_sender_is_rejected(name: str, sender: str) -> None:
    d = _json(name)
    allowed = CASES[name][2]().senders  # a pose may also come from the ROS 2 bridge
    if sender == d["sender"] or (allowed is not None and sender in allowed):
        return
    d["sender"] = sender
    assert _screen(name, _dump(d)) == "sender"


@pytest.mark.parametrize("name", ["pose", "state", "consensus", "all_pairs", "command"])
def test_wrong_robot_id_is_rejected(name: str) -> None:
    d = _json(name)
    d["robot"] = "r99"
    assert _screen(name, _dump(d)) == "robot_id"


def test_wrong_group_ids_are_rejected() -> None:
    d = _json("ellipse")
    d["ellipse"]["group"] = G1  # group g2's key carrying g1's ellipse
    assert _screen("ellipse", _dump(d)) == "group_id"
    d = _json("dissemination")
    d["ellipses"].append(d["ellipses"][0])  # g2 twice
    assert _screen("dissemination", _dump(d)) in ("group_id", "length")
    d = _json("consensus")
    d["zeta"] = {"nope": [0.0] * 8}
    assert _screen("consensus", _dump(d)) == "group_id"


@pytest.mark.parametrize("a,b", [(-0.4, 0.2), (0.4, 0.0), (0.4, -1.0)])
def test_ellipse_axes_must_be_positive(a: float, b: float) -> None:
    for name in ("ellipse", "dissemination"):
        d = _json(name)
        es = d["ellipse"] if name == "ellipse" else d["ellipses"][0]
        es["a"], es["b"] = a, b
        assert _screen(name, _dump(d)) == "range"


@pytest.mark.parametrize("name", ["pose", "state", "consensus", "ellipse", "dissemination",
                                  "all_pairs", "command", "truth"])
@FUZZ
@given(offset=st.integers(min_value=-10**6, max_value=10**9))
def test_ticks_far_from_the_receivers_clock_are_rejected(name: str, offset: int) -> None:
    d = _json(name)
    tick = NOW + offset
    d["tick"] = tick
    d["stamp"] = max(0.0, min(tick, B.max_tick) * DT)  # a consistent stamp: the tick decides
    chk = CASES[name][2]()
    clock = chk.clock
    assert clock is not None
    reason = _screen(name, _dump(d), chk)
    # the time source (pose, truth) may be one tick ahead, a command none; a peer's message
    # up to Bounds.future_ticks ahead (the receiver reads it only once its own clock is
    # there; a resumed process gets its neighbours' ticks before its own clock moves on)
    peer = name in ("state", "consensus", "ellipse", "dissemination", "all_pairs")
    future = (max(B.future_ticks, B.past_ticks) if peer else 0 if name == "command" else 1)
    past = 0 if name in ("pose", "truth") else B.past_ticks
    if tick > min(B.max_tick, NOW + future) or tick > B.max_tick:
        assert reason == "tick_future"
    elif tick < NOW - past:
        assert reason == "tick_past"
    else:
        assert reason == ""
    if reason:
        assert clock.tick == NOW  # a rejected tick never moves the receiver's clock


def test_a_far_future_pose_does_not_move_the_clock_but_a_real_gap_resynchronises() -> None:
    chk = pose_check(B, _clock(), A1)
    clock = chk.clock
    assert clock is not None

    def pose(tick: int, seq: int) -> bytes:
        return encode(Pose(**_hdr("camera", tick, seq), robot=A1, x=0.0, y=0.0, phi=0.0))

    assert _screen("pose", pose(NOW + 500, 100), chk) == "tick_future"
    assert _screen("pose", pose(NOW + 1, 101), chk) == ""  # the real camera goes on
    assert clock.tick == NOW + 1
    # a process resumed after a freeze: the camera is 50 ticks on, consistently
    for j in range(RESYNC - 1):
        assert _screen("pose", pose(NOW + 50 + j, 200 + j), chk) == "tick_future"
    assert _screen("pose", pose(NOW + 50 + RESYNC - 1, 300), chk) == ""
    assert clock.tick == NOW + 50 + RESYNC - 1


@pytest.mark.parametrize(("carried", "reason"), [
    (dict(centroid=(99.0, 0.0)), "position"),
    (dict(centroid=(0.1, 0.2), zeta={G2: [1.0] * 7}), "length"),
    (dict(centroid=(0.1, 0.2), zeta={"nope": [1.0] * 8}), "group_id"),
    (dict(centroid=(0.1, 0.2), zeta={G2: [1e12] * 8}), "range"),
])
def test_the_consensus_a_state_carries_is_checked_as_a_consensus(
        carried: dict[str, Any], reason: str) -> None:
    st = State(**_hdr(f"robot-{A2}"), robot=A2, point=(0.1, 0.2), **carried)
    assert _screen("state_carrying", encode(st)) == reason
    ok = State(**_hdr(f"robot-{A2}"), robot=A2, point=(0.1, 0.2), centroid=(0.1, 0.2))
    c = ok.carried_consensus()
    assert c is not None and (c.round, c.robot, c.seq, c.tick) == (0, A2, 7, NOW)


def test_seq_must_increase_per_sender_but_a_restarted_publisher_is_accepted() -> None:
    chk = state_check(B, _clock(), A2)

    def state(tick: int, seq: int) -> bytes:
        return encode(State(**_hdr(f"robot-{A2}", tick, seq), robot=A2, point=(0.0, 0.0)))

    assert _screen("state", state(NOW, 10), chk) == ""
    assert _screen("state", state(NOW, 10), chk) == "seq"  # a duplicate
    assert _screen("state", state(NOW, 9), chk) == "seq"  # a replay
    assert _screen("state", state(NOW + 1, 0), chk) == ""  # restarted: seq 0, a later tick


def test_a_truth_listing_three_robots_of_four_is_rejected() -> None:
    d = _json("truth")
    for field in ("robots", "poses", "commands"):
        d3 = json.loads(json.dumps(d))
        d3[field] = d3[field][:3]
        assert _screen("truth", _dump(d3)) == "length"
    d["substeps"][1] = d["substeps"][1][:3]
    assert _screen("truth", _dump(d)) == "length"


@pytest.mark.parametrize("name", sorted(CASES))
def test_one_mib_payloads_are_rejected_by_size(name: str) -> None:
    d = _json(name)
    d["sender"] = "x" * (1 << 20)
    assert _screen(name, _dump(d)) == "size"


def test_telemetry_keeps_non_finite_diagnostics() -> None:
    # the recorder draws h = inf as no value; nothing acts on telemetry
    tel = Telemetry(**_hdr("robot-a1"), robot="a1", status="optimal", u=(0.0, 0.0),
                    u_nominal=(0.0, 0.0), slack=0.0, h={"x": [math.inf]},
                    solve_time_us=1.0, point=(0.0, 0.0))
    assert tel.h["x"] == [math.inf]


# -- a real Node on a loopback Zenoh session ----------------------------------------------
def _wait_for(pred: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    ev = threading.Event()
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        ev.wait(0.01)
    return True


def test_node_counts_rejects_per_key_and_survives_a_raising_callback(
        caplog: pytest.LogCaptureFixture) -> None:
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    session = open_session(ZenohEndpoints(mode="peer", listen=(ep,)))
    keys = Keys("fuzz")
    node = Node("robot-a1", "robot", session, keys)
    got: list[Pose] = []
    done = threading.Event()

    def on_pose(msg: Pose) -> None:
        got.append(msg)
        if msg.x < 0:
            raise RuntimeError("a bug in the handler")
        if msg.seq == 99:
            done.set()

    key = keys.pose(G1, A1)
    try:
        node.subscribe(key, Pose, Category.POSE, "camera", on_pose,
                       check=pose_check(B, _clock(), A1))
        pub = session.declare_publisher(key)
        caplog.set_level(logging.DEBUG, logger="fleet.net.node")
        time.sleep(0.2)  # let the local subscriber's declaration settle (start-up only)
        good = _json("pose")
        pub.put(b"\x00garbage")
        pub.put(_dump({**good, "x": math.nan}))
        pub.put(_dump({**good, "tick": 10**6}))
        pub.put(b"{" + b" " * (1 << 20) + b"}")
        for j in range(3):
            pub.put(_dump({**good, "seq": 10 + j, "x": -0.1}))  # each one raises
        pub.put(_dump({**good, "seq": 99}))
        assert done.wait(10.0)
        assert _wait_for(lambda: node.rejects.total() >= 7)
    finally:
        node.close()
    rej = node.rejected()[key]
    assert rej == {"json": 1, "non_finite": 1, "tick_future": 1, "size": 1,
                   "callback_error": 3}
    assert [m.seq for m in got] == [10, 11, 12, 99]
    tracebacks = [r for r in caplog.records if r.exc_info and r.levelno >= logging.ERROR]
    assert len(tracebacks) == 1  # once per key, with its traceback; then counted
    assert node.traffic()[0].messages == 4  # only admitted messages count as received


class _DelayAll:
    """A fault filter that delays every message by 0.05 s of simulated time."""

    def admit(self, category: str, sender: str, receiver: str, msg: object) -> float | None:
        return 0.05


def test_a_delayed_message_is_held_before_its_wait_is_settled() -> None:
    """The lockstep wait settles on a delayed message's arrival; the message must already
    be in the delay line then, or the waiting thread can release the next tick's due
    messages without it (a race that made seeded delay faults non-deterministic)."""
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    session = open_session(ZenohEndpoints(mode="peer", listen=(ep,)))
    keys = Keys("fuzz")
    node = Node("robot-a1", "robot", session, keys, fault_filter=_DelayAll())
    held_at_settle: list[int] = []
    settled = threading.Event()
    delivered: list[Pose] = []

    def on_drop(msg: Pose) -> None:
        held_at_settle.append(len(node.delays))
        settled.set()

    key = keys.pose(G1, A1)
    try:
        node.subscribe(key, Pose, Category.POSE, "camera", delivered.append,
                       on_drop=on_drop, check=pose_check(B, _clock(), A1))
        pub = session.declare_publisher(key)
        time.sleep(0.2)  # let the local subscriber's declaration settle (start-up only)
        good = _json("pose")
        pub.put(_dump(good))
        assert settled.wait(10.0)
        assert held_at_settle == [1]
        assert delivered == []  # not before its release time
        assert node.release_due(float(good["stamp"]) + 0.05) == 1
        assert [m.seq for m in delivered] == [good["seq"]]
    finally:
        node.close()


# -- the trust policy: a link that keeps delivering rejects is stale ----------------------
def _fleet_robot() -> tuple[Robot, FakeRuntime, Scenario]:
    sc = load_scenario("scenarios/paper_s1.toml")
    rt = FakeRuntime(ident="r1", lockstep_timeout_s=0.2)
    robot = Robot(rt, sc, "r1")
    robot.declare()
    return robot, rt, sc


def _checked(rt: FakeRuntime, key: str, payload: bytes) -> bool:
    """What a real Node does with a payload on `key`: screen, then deliver."""
    sub = rt.node.subscriptions[key][0]
    msg, _ = screen(sub.model, payload, sub.check)
    if msg is not None:
        sub.on_message(msg)
    return msg is not None


@pytest.mark.parametrize("bad_ticks,holds", [((2, 3), False), ((1, 2, 3), True)])
def test_a_neighbour_whose_link_keeps_delivering_rejects_makes_the_robot_hold(
        bad_ticks: tuple[int, ...], holds: bool) -> None:
    robot, rt, sc = _fleet_robot()
    dt = 1.0 / sc.rates.control_hz
    for k in range(4):
        for rid in ("r2", "r3", "r4"):
            x, y, phi = sc.robot_by_id(rid).start
            p = (x + 0.06 * math.cos(phi), y + 0.06 * math.sin(phi))
            st_ = State(seq=k, stamp=k * dt, tick=k, sender=f"robot-{rid}", robot=rid,
                        point=p)
            assert _checked(rt, rt.keys.state("g1", rid), encode(st_))
            if rid == "r2" and k in bad_ticks:  # a forged NaN State beside the real one
                bad = _dump({**json.loads(encode(st_)), "seq": 1000 + k, "point": [math.nan, 0]})
                assert not _checked(rt, rt.keys.state("g1", rid), bad)
        x, y, phi = sc.robot_by_id("r1").start
        pose = Pose(seq=k, stamp=k * dt, tick=k, sender="camera", robot="r1", x=x, y=y,
                    phi=phi)
        assert _checked(rt, rt.keys.pose("g1", "r1"), encode(pose))
        robot.step(pose, time.perf_counter())
    last = rt.node.sent(Category.TELEMETRY)[-1]
    assert isinstance(last, Telemetry) and last.tick == 3
    assert last.holding is holds
    assert (robot.peers.rejecting == {"r2"}) is holds
