"""A ROS-shaped simulated fleet for tests and demonstrations: what zenoh-bridge-ros2dds
would carry from a set of TurtleBot3s and a motion-capture system, without ROS.

For every robot of a scenario it subscribes to the robot's command key (Twist or
TwistStamped CDR, as `plant = "ros2"` configures it), decodes with `rosbags` (an encoder
independent of ros2_bridge.cdr), integrates a unicycle from the robot's start pose on the
wall clock, and publishes the pose on the robot's pose key as PoseStamped or Odometry CDR,
serialised by `rosbags`, at `pose_hz` from the moment it starts (a motion-capture system
streams whether anybody listens or not).

It also checks what it receives: every command payload must equal `rosbags`' own
serialisation of the decoded message (byte for byte), and it counts zero commands, so a
test can tell that the bridge stopped the robots. `summary_path` gets a JSON account at
exit (SIGINT / SIGTERM end it cleanly).
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from fleet.net import Credentials, ZenohEndpoints, open_session
from fleet.scenario import Scenario
from fleet.scenario.ros2 import ODOMETRY, TWIST_STAMPED, RobotRos2, robot_ros2
from ros2_sim.rmw import SimGraph

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimConfig:
    """scenario: a loaded scenario; endpoints: where the sim's Zenoh session goes (a router
    listening for the fleet, or a client of one); step_hz: integration rate [Hz]; pose_hz:
    pose publication rate [Hz]; position_std_m: Gaussian noise of published positions [m]
    (0: none; seeded with scenario.seed); summary_path: JSON account written at exit;
    store: the rosbags type store (ROS 2 distribution) of the messages; credentials: the
    usrpwd identity of a secured run (its ros2_sim.json5); odom_at_zero: an Odometry robot's
    odometry starts at (0, 0, 0) where it stands, as a TurtleBot3's does (its pose relative
    to its start pose), instead of being the world pose."""

    scenario: Scenario
    endpoints: ZenohEndpoints
    step_hz: float = 200.0
    pose_hz: float = 50.0
    position_std_m: float = 0.0
    summary_path: str | None = None
    store: str = "ros2_humble"
    credentials: Credentials | None = None
    odom_at_zero: bool = False


@dataclass
class SimRobot:
    """One simulated robot: its keys, state [x m, y m, phi rad] and what it received."""

    rid: str
    cfg: RobotRos2
    cmd_key: str
    pose_key: str
    state: list[float]
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cmd: tuple[float, float] = (0.0, 0.0)
    received: int = 0
    mismatched: int = 0  # payloads whose bytes differ from rosbags' own serialisation
    zeros: int = 0
    last_payload_hex: str = ""
    # the latest commands (t [s since start], v, omega)
    log: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=50))
    pub: Any = None


def relative_to(origin: tuple[float, float, float],
                pose: tuple[float, float, float]) -> tuple[float, float, float]:
    """`pose` (world) in the frame of `origin` (world): inverse(origin) * pose, both
    (x m, y m, phi rad). Written out here rather than shared with ros2_bridge.align: the
    simulated robots are an independent account of what the bridge must undo."""
    ox, oy, op = origin
    dx, dy = pose[0] - ox, pose[1] - oy
    c, s = math.cos(op), math.sin(op)
    p = pose[2] - op
    return c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(p), math.cos(p))


class RosSim:
    """The simulated robots and their Zenoh session."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.ts = get_typestore(Stores(cfg.store))
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.robots: list[SimRobot] = []
        for g in cfg.scenario.groups:
            for r in g.robots:
                rr = robot_ros2(cfg.scenario, r.id)
                self.robots.append(SimRobot(r.id, rr, rr.cmd_key, rr.pose_key,
                                            list(r.start),
                                            start=(r.start[0], r.start[1], r.start[2])))
        self.rng = np.random.default_rng(cfg.scenario.seed)
        self.session: Any = None
        self.graph: SimGraph | None = None  # rmw_zenoh: the ROS graph side (ros2_sim.rmw)
        self._keep: list[Any] = []
        self.t0 = time.monotonic()

    def open(self) -> None:
        self.session = open_session(self.cfg.endpoints, self.cfg.credentials)
        ros2 = self.cfg.scenario.ros2
        if ros2.transport == "rmw_zenoh":
            self.graph = SimGraph(str(self.session.info.zid()), ros2.domain_id,
                                  [(rb.rid, rb.cfg) for rb in self.robots])
            self._keep = self.graph.declare(self.session)
        for rb in self.robots:
            rb.pub = self.session.declare_publisher(rb.pose_key)
            self.session.declare_subscriber(rb.cmd_key, lambda s, rb=rb: self._on_cmd(rb, s))

    def _on_cmd(self, rb: SimRobot, sample: Any) -> None:
        if self.graph is not None:
            self.graph.check_command(rb.rid, sample)
        payload = sample.payload.to_bytes()
        try:
            msg: Any = self.ts.deserialize_cdr(payload, rb.cfg.cmd_type)
            again = bytes(self.ts.serialize_cdr(msg, rb.cfg.cmd_type))
        except Exception as exc:  # rosbags raises several types for bad bytes: count it
            log.warning("robot %s: undecodable command (%r)", rb.rid, exc)
            with self.lock:
                rb.mismatched += 1
            return
        twist = msg.twist if rb.cfg.cmd_type == TWIST_STAMPED else msg
        v, w = float(twist.linear.x), float(twist.angular.z)
        with self.lock:
            rb.received += 1
            rb.mismatched += int(again != payload)
            rb.zeros += int(v == 0.0 and w == 0.0)
            rb.cmd = (v, w)
            rb.last_payload_hex = payload.hex()
            rb.log.append((time.monotonic() - self.t0, v, w))

    def _pose_msg(self, rb: SimRobot, x: float, y: float, phi: float) -> bytes:
        T = self.ts.types
        now = time.time_ns()
        stamp = T["builtin_interfaces/msg/Time"](sec=now // 10**9, nanosec=now % 10**9)
        odom = rb.cfg.pose_type == ODOMETRY
        if odom and self.cfg.odom_at_zero:  # the pose in the frame of the start pose
            x, y, phi = relative_to(rb.start, (x, y, phi))
        frame = rb.cfg.pose_frame_id or ("odom" if odom else "world")
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(phi / 2), w=math.cos(phi / 2)))
        if odom:
            vec = T["geometry_msgs/msg/Vector3"]
            twist = T["geometry_msgs/msg/Twist"](linear=vec(x=rb.cmd[0], y=0.0, z=0.0),
                                                 angular=vec(x=0.0, y=0.0, z=rb.cmd[1]))
            msg = T["nav_msgs/msg/Odometry"](
                header=header, child_frame_id="base_footprint",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose, covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=twist, covariance=np.zeros(36)))
        else:
            msg = T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
        return bytes(self.ts.serialize_cdr(msg, rb.cfg.pose_type))

    def step(self, dt: float) -> None:
        """Integrate every robot over dt [s] with its latest command (exact unicycle arc)."""
        with self.lock:
            for rb in self.robots:
                x, y, phi = rb.state
                v, w = rb.cmd
                if abs(w) < 1e-9:
                    x += v * dt * math.cos(phi)
                    y += v * dt * math.sin(phi)
                else:
                    x += v / w * (math.sin(phi + w * dt) - math.sin(phi))
                    y -= v / w * (math.cos(phi + w * dt) - math.cos(phi))
                phi = math.atan2(math.sin(phi + w * dt), math.cos(phi + w * dt))
                rb.state = [x, y, phi]

    def publish(self) -> None:
        std = self.cfg.position_std_m
        with self.lock:
            snap = [(rb, rb.state[0], rb.state[1], rb.state[2]) for rb in self.robots]
        for rb, x, y, phi in snap:
            if std > 0:
                x, y = x + float(self.rng.normal(0, std)), y + float(self.rng.normal(0, std))
            if self.graph is None:
                rb.pub.put(self._pose_msg(rb, x, y, phi))
            else:
                rb.pub.put(self._pose_msg(rb, x, y, phi),
                           attachment=self.graph.attachment(rb.rid))

    def run(self) -> None:
        """Integrate and publish on the wall clock until `stop` is set."""
        step_s, every = 1.0 / self.cfg.step_hz, max(1, round(self.cfg.step_hz / self.cfg.pose_hz))
        t0 = last = time.monotonic()
        k = 0
        while not self.stop.is_set():
            now = time.monotonic()
            self.step(now - last)
            last = now
            if k % every == 0:
                self.publish()
            k += 1
            # pacing on the wall clock (the simulated robots live in real time)
            self.stop.wait(max(0.0, t0 + k * step_s - time.monotonic()))

    def summary(self) -> dict[str, Any]:
        with self.lock:
            return {rb.rid: {"cmd_key": rb.cmd_key, "pose_key": rb.pose_key,
                             "cmd_type": rb.cfg.cmd_type, "pose_type": rb.cfg.pose_type,
                             "received": rb.received, "mismatched": rb.mismatched,
                             "zeros": rb.zeros, "last_cmd": list(rb.cmd),
                             "last_payload_hex": rb.last_payload_hex,
                             "final_state": rb.state,
                             "last_commands": list(rb.log),
                             **(self.graph.summary(rb.rid) if self.graph is not None else {})}
                    for rb in self.robots}

    def close(self) -> None:
        if self.cfg.summary_path:
            Path(self.cfg.summary_path).write_text(json.dumps(self.summary(), indent=1))
        if self.session is not None:
            self.session.close()


def main(cfg: SimConfig) -> int:
    """Run the simulated robots until SIGINT or SIGTERM; 0."""
    sim = RosSim(cfg)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        sim.stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        sim.open()
        print("ros2_sim: publishing poses", flush=True)  # a test waits for this line
        sim.run()
    finally:
        sim.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
