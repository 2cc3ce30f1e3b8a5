"""The ROS 2 bridge as a real OS process on a loopback Zenoh router. The test plays the
orchestrator (Control start/stop, acks), the robots (a Command for every pose tick) and the
ROS 2 side: PoseStamped / Odometry CDR serialised by rosbags on the pose keys, and every
payload on the cmd_vel keys kept and decoded by rosbags."""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from fleet.net import ZenohEndpoints, free_loopback_port, open_session
from fleet.scenario import Scenario, scenario_from_data
from fleet.scenario.ros2 import ODOMETRY, TWIST_STAMPED, robot_ros2
from fleet.wire.keys import Keys
from fleet.wire.messages import Command, Control, Pose, ProcessMetrics, Truth, decode, encode

pytestmark = [pytest.mark.process, pytest.mark.timeout(90)]

ROOT = Path(__file__).resolve().parents[2]
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
START = {"a": (-1.0, 0.0, 0.3), "b": (-1.0, 0.6, -2.0), "c": (0.5, -0.5, 3.0)}
SILENT_B = "b"


def _goal(rid: str) -> list[float]:
    """The look-ahead point of the start, 1 m further in +x (the formation translates)."""
    x, y, phi = START[rid]
    return [x + 0.06 * math.cos(phi) + 1.0, y + 0.06 * math.sin(phi)]


def make_scenario() -> Scenario:
    return scenario_from_data({
        "name": "ros2_bridge_test", "plant": "ros2", "duration_s": 60.0,
        "rates": {"plant_hz": 100.0, "camera_hz": 20.0, "control_hz": 10.0},
        "robot": {"command_timeout_s": 0.5},
        "ros2": {"pose_wait_s": 30.0},
        "groups": [{"id": "g1", "robots": [
            {"id": "a", "start": list(START["a"]), "goal": _goal("a")},
            {"id": "b", "start": list(START["b"]), "goal": _goal("b"),
             "ros2": {"cmd_type": TWIST_STAMPED, "cmd_frame_id": "base_link",
                      "namespace": "tb3_b"}},
            {"id": "c", "start": list(START["c"]), "goal": _goal("c"),
             "ros2": {"namespace": "", "cmd_topic": "/tb3_c/cmd_vel",
                      "pose_topic": "/tb3_c/odom", "pose_type": ODOMETRY}},
        ]}]})


def pose_cdr(sc: Scenario, rid: str, x: float, y: float, phi: float) -> bytes:
    rr = robot_ros2(sc, rid)
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2),
                                      frame_id=rr.pose_frame_id)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(phi / 2),
                                                      w=math.cos(phi / 2)))
    if rr.pose_type == ODOMETRY:
        vec = T["geometry_msgs/msg/Vector3"]
        msg = T["nav_msgs/msg/Odometry"](
            header=header, child_frame_id="base_footprint",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0),
                                                   angular=vec(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36)))
        return bytes(TS.serialize_cdr(msg, ODOMETRY))
    msg = T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
    return bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


class Harness:
    def __init__(self, session: zenoh.Session, endpoint: str, tmp: Path) -> None:
        self.s, self.endpoint, self.tmp = session, endpoint, tmp
        self.sc = make_scenario()
        self.run = f"b{os.getpid()}x{free_loopback_port()}"
        self.keys = Keys(self.run)
        self.json = tmp / "scenario.json"
        self.json.write_text(self.sc.model_dump_json())
        self.cond = threading.Condition()
        self.cmd_log: dict[str, list[bytes]] = {r: [] for r in START}
        self.poses: list[Pose] = []
        self.truths: list[Truth] = []
        self.alive: set[str] = set()
        self.metrics: dict[str, ProcessMetrics] = {}
        self.silent: set[str] = set()
        self.v_ask = 0.5  # above v_max = 0.22: the bridge clips it
        self.proc: subprocess.Popen[bytes] | None = None
        self.pose_pubs: dict[str, Any] = {}
        self.cmd_pubs: dict[str, Any] = {}
        ents: list[Any] = []
        for g in self.sc.groups:
            for r in g.robots:
                ck, pk = robot_ros2(self.sc, r.id).cmd_key, robot_ros2(self.sc, r.id).pose_key
                self.pose_pubs[r.id] = session.declare_publisher(pk)
                ents.append(session.declare_subscriber(
                    ck, lambda smp, rid=r.id: self._on_ros_cmd(rid, smp)))
                self.cmd_pubs[r.id] = session.declare_publisher(self.keys.command(g.id, r.id))
                ents.append(session.declare_subscriber(self.keys.pose(g.id, r.id), self._on_pose))
        self.ctl = session.declare_publisher(self.keys.control())
        self.ack = session.declare_publisher(self.keys.ack())
        ents += [
            session.liveliness().declare_subscriber(self.keys.alive_all(), self._on_alive,
                                                    history=True),
            session.declare_subscriber(self.keys.truth(), self._on_truth),
            session.declare_subscriber(f"{self.keys.root}/metrics/*", self._on_metrics),
        ]
        self._ents = ents

    def _on_ros_cmd(self, rid: str, sample: zenoh.Sample) -> None:
        with self.cond:
            self.cmd_log[rid].append(sample.payload.to_bytes())
            self.cond.notify_all()

    def _on_pose(self, sample: zenoh.Sample) -> None:
        p = decode(Pose, sample.payload.to_bytes())
        with self.cond:
            self.poses.append(p)
            self.cond.notify_all()
        if p.robot not in self.silent:  # a robot answers every tick
            self.cmd_pubs[p.robot].put(encode(Command(
                seq=len(self.poses), stamp=p.stamp, tick=p.tick, sender=f"robot-{p.robot}",
                robot=p.robot, v=self.v_ask, omega=-9.0)))

    def _on_truth(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.truths.append(decode(Truth, sample.payload.to_bytes()))
            self.cond.notify_all()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.cond:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(name)
            self.cond.notify_all()

    def _on_metrics(self, sample: zenoh.Sample) -> None:
        m = decode(ProcessMetrics, sample.payload.to_bytes())
        with self.cond:
            self.metrics[m.name] = m
            self.cond.notify_all()
        self.ack.put(encode(Control(seq=0, stamp=0.0, sender="orchestrator", command="ack",
                                    payload={"names": [m.name]})))

    def publish_poses(self, rids: list[str]) -> None:
        for rid in rids:
            self.pose_pubs[rid].put(pose_cdr(self.sc, rid, *START[rid]))

    def spawn(self, mode: str = "realtime") -> subprocess.Popen[bytes]:
        log = open(self.tmp / "bridge.stderr", "wb")  # noqa: SIM115 - closed by the process end
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ros2_bridge", "--run", self.run, "--scenario-json",
             str(self.json), "--connect", self.endpoint, "--mode", mode],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log)
        return self.proc

    def wait_for(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout_s)

    def control(self, command: Literal["start", "stop"]) -> None:
        self.ctl.put(encode(Control(seq=0, stamp=0.0, sender="orchestrator", command=command)))

    def twist(self, rid: str, payload: bytes) -> tuple[float, float, Any]:
        """(v, omega, message) of a cmd_vel payload, decoded by rosbags."""
        kind = robot_ros2(self.sc, rid).cmd_type
        msg: Any = TS.deserialize_cdr(payload, kind)
        tw = msg.twist if kind == TWIST_STAMPED else msg
        return float(tw.linear.x), float(tw.angular.z), msg

    def n_cmds(self, rid: str) -> int:
        with self.cond:
            return len(self.cmd_log[rid])

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for e in self._ents:
            e.undeclare()


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    session = open_session(ZenohEndpoints(mode="router", listen=(endpoint,)))
    h = Harness(session, endpoint, tmp_path)
    try:
        yield h
    finally:
        h.close()
        session.close()


def _feed_poses(h: Harness, rids: list[str], stop: threading.Event) -> threading.Thread:
    """The mocap side: every robot's pose at 50 Hz until `stop`."""
    def loop() -> None:
        while not stop.wait(0.02):
            h.publish_poses(rids)
    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def _is_zero(h: Harness, rid: str, payload: bytes) -> bool:
    v, w, _ = h.twist(rid, payload)
    return v == 0.0 and w == 0.0


def test_bridge_waits_for_poses_forwards_clipped_commands_and_zeroes_stale_and_stop(
        harness: Harness) -> None:
    h = harness
    stop_feed = threading.Event()
    feeder = _feed_poses(h, ["a", "c"], stop_feed)
    h.spawn()
    try:
        # at start-up: one zero command to every robot (one left moving by an earlier run)
        assert h.wait_for(lambda: all(h.cmd_log[r] for r in START), 20.0), h.cmd_log
        assert all(_is_zero(h, r, h.cmd_log[r][0]) for r in START)
        # no token while b's pose has not arrived
        assert not h.wait_for(lambda: "ros2_bridge" in h.alive, 2.0)
        stop_feed.set()
        feeder.join()
        stop_feed.clear()
        feeder = _feed_poses(h, ["a", "b", "c"], stop_feed)
        assert h.wait_for(lambda: "ros2_bridge" in h.alive, 20.0)
        h.silent = {SILENT_B}  # b never commands: the watchdog keeps it at zero
        n_before = {r: h.n_cmds(r) for r in START}
        h.control("start")
        assert h.wait_for(lambda: len(h.truths) >= 30, 20.0)
        with h.cond:
            poses = list(h.poses)
            truths = list(h.truths)
            logs = {r: list(h.cmd_log[r][n_before[r]:]) for r in START}
        # poses: heading from the quaternion, consecutive ticks, stamps within the tick
        for p in poses[:9]:
            assert (p.x, p.y) == pytest.approx(START[p.robot][:2])
            assert p.phi == pytest.approx(START[p.robot][2], abs=1e-9)
            assert p.sender == "ros2_bridge"
            assert 0.0 <= p.stamp <= (p.tick + 1) * 0.1 + 1e-9
        ticks = [t.tick for t in truths]
        assert all(b - a in (0, 1) for a, b in itertools.pairwise(ticks))
        assert truths[5].robots == ["a", "b", "c"] and "b" in truths[-1].braked
        # commands clipped to v_max = 0.22, omega_max = 2.84, in each robot's type
        for rid in ("a", "c"):
            fwd = [h.twist(rid, b) for b in logs[rid]]
            assert any((v, w) == (0.22, -2.84) for v, w, _ in fwd), fwd[:5]
        assert len(logs["a"][-1]) == 52
        # b: TwistStamped, frame base_link, only zeros (stale from the start)
        zs = [h.twist("b", b) for b in logs["b"]]
        assert len(zs) >= 10 and all((v, w) == (0.0, 0.0) for v, w, _ in zs)
        assert zs[-1][2].header.frame_id == "base_link"
        # a goes silent: zero within the watchdog (0.5 s) plus a few frames
        h.silent = {SILENT_B, "a"}
        na = h.n_cmds("a")
        assert h.wait_for(lambda: h.n_cmds("a") > na and all(
            _is_zero(h, "a", b) for b in h.cmd_log["a"][-3:]) and len(h.cmd_log["a"]) > na + 3,
            5.0)
        # stop: zeros to everyone, nothing else after them
        h.control("stop")
        assert h.proc is not None and h.proc.wait(15) == 0
        assert h.wait_for(lambda: "ros2_bridge" in h.metrics, 5.0)
        with h.cond:
            for rid in START:
                assert _is_zero(h, rid, h.cmd_log[rid][-1]), rid
        m = h.metrics["ros2_bridge"]
        assert m.extra["kind"] == "ros2" and "measured poses" in m.extra["ground_truth"]
        assert m.extra["robots"]["c"]["cmd_key"] == "tb3_c/cmd_vel"
        assert m.extra["robots"]["a"]["saturated"] > 0
        assert m.extra["command_timeouts"]["b"] == 1 and m.extra["command_timeouts"]["a"] >= 1
    finally:
        stop_feed.set()
        feeder.join()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_sends_zero_commands(harness: Harness, sig: signal.Signals) -> None:
    h = harness
    stop_feed = threading.Event()
    feeder = _feed_poses(h, list(START), stop_feed)
    try:
        h.spawn()
        assert h.wait_for(lambda: "ros2_bridge" in h.alive, 20.0)
        h.control("start")
        # the robots drive: forwarded non-zero commands on every key
        assert h.wait_for(lambda: all(h.cmd_log[r] and not _is_zero(h, r, h.cmd_log[r][-1])
                                      for r in START), 20.0)
        assert h.proc is not None
        h.proc.send_signal(sig)
        assert h.proc.wait(15) == 0
        with h.cond:
            for rid in START:
                assert _is_zero(h, rid, h.cmd_log[rid][-1]), rid
    finally:
        stop_feed.set()
        feeder.join()


def test_lockstep_is_refused_with_a_clear_error(harness: Harness) -> None:
    p = harness.spawn(mode="lockstep")
    assert p.wait(30) == 2
    err = (harness.tmp / "bridge.stderr").read_text()
    assert "realtime mode only" in err and "Traceback" not in err


def test_missing_poses_exit_10_naming_robots_keys_and_what_was_heard(
        harness: Harness) -> None:
    """a and c send poses, b does not: after pose_wait_s the bridge exits 10 (robot input
    missing) naming b, its key and type, and that its side is connected (the test's
    session subscribes to every cmd_vel key, as a zenoh-bridge-ros2dds would)."""
    h = harness
    sc = h.sc.model_copy(update={"ros2": h.sc.ros2.model_copy(update={"pose_wait_s": 2.0})})
    h.json.write_text(sc.model_dump_json())
    stop_feed = threading.Event()
    feeder = _feed_poses(h, ["a", "c"], stop_feed)
    try:
        p = h.spawn()
        assert p.wait(40) == 10
    finally:
        stop_feed.set()
        feeder.join()
    err = (h.tmp / "bridge.stderr").read_text()
    assert "robot input missing" in err and "Traceback" not in err
    assert "1 robot(s): b (PoseStamped on 'tb3_b/pose')" in err, err
    assert "subscribes to the command keys of b" in err, err
    # the robots were stopped on the way out
    with h.cond:
        assert all(h.cmd_log[r] and _is_zero(h, r, h.cmd_log[r][-1]) for r in START)


def test_tf_and_markers_appear_on_the_transport(harness: Harness) -> None:
    """The fleet in ROS tools: /tf (world -> every robot at its measured pose) at 10 Hz
    and /formation_fleet/markers (edges, ellipse) at 1 Hz, on zenoh-bridge-ros2dds keys,
    decoded by rosbags."""
    h = harness
    got: dict[str, list[bytes]] = {"tf": [], "formation_fleet/markers": []}

    def keep(key: str, smp: zenoh.Sample) -> None:
        with h.cond:
            got[key].append(smp.payload.to_bytes())
            h.cond.notify_all()

    subs = [h.s.declare_subscriber(k, lambda smp, k=k: keep(k, smp)) for k in got]
    stop_feed = threading.Event()
    feeder = _feed_poses(h, list(START), stop_feed)
    try:
        h.spawn()
        assert h.wait_for(lambda: "ros2_bridge" in h.alive, 20.0)
        h.control("start")
        assert h.wait_for(lambda: len(got["tf"]) >= 5 and got["formation_fleet/markers"],
                          20.0), {k: len(v) for k, v in got.items()}
        h.control("stop")
        assert h.proc is not None and h.proc.wait(15) == 0
    finally:
        stop_feed.set()
        feeder.join()
        for s in subs:
            s.undeclare()
    with h.cond:
        tf = TS.deserialize_cdr(got["tf"][-1], "tf2_msgs/msg/TFMessage")
        markers = TS.deserialize_cdr(got["formation_fleet/markers"][0],
                                     "visualization_msgs/msg/MarkerArray")
    frames = {t.child_frame_id: t for t in tf.transforms}
    assert set(frames) == set(START)
    for rid, t in frames.items():
        assert t.header.frame_id == "world"
        tr = t.transform.translation
        assert (tr.x, tr.y) == pytest.approx(START[rid][:2])
        q = t.transform.rotation
        assert math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z) == pytest.approx(START[rid][2])
    kinds = {(m.ns, m.type) for m in markers.markers}
    assert ("formation", 5) in kinds and ("ellipse", 4) in kinds
    edges = next(m for m in markers.markers if m.ns == "formation")
    assert len(edges.points) == 2 * 3  # the complete graph of three robots, as point pairs
    ellipse = next(m for m in markers.markers if m.ns == "ellipse")
    assert len(ellipse.points) == 49 and ellipse.header.frame_id == "world"
