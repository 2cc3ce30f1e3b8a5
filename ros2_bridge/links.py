"""One robot's link to ROS 2 through zenoh-bridge-ros2dds: its command out (Twist or
TwistStamped CDR on the bridge's key), its newest measured pose in (PoseStamped or Odometry
CDR), the watchdog state and the counts the bridge reports.

Every method that touches a link's state holds the link's lock: commands arrive in one
Zenoh callback thread, poses in another, and the watchdog and the stop run in the main
thread; a zero command must never be overtaken by a late forwarded one (`halt`)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fleet.rmw_zenoh import encode_attachment
from fleet.scenario import Scenario
from fleet.scenario.ros2 import ODOMETRY, RobotRos2, robot_ros2
from fleet.wire.keys import Category, qos
from ros2_bridge.align import Pose2, compose, odom_offset
from ros2_bridge.cdr import CdrError, RosPose, decode_pose, encode_command


def clip(value: float, limit: float) -> float:
    """value limited to [-limit, limit]; 0 for a non-finite value (never moves a robot)."""
    if not math.isfinite(value):
        return 0.0
    return max(-limit, min(limit, value))


@dataclass
class LinkStats:
    """What went over one robot's link (counts)."""

    commands: int = 0  # forwarded fleet commands
    zeros: int = 0  # zero commands sent by the watchdog, the end of the run or the stop
    saturated: int = 0  # forwarded commands clipped to the robot's limits
    timeouts: int = 0  # transitions into "commands stale" (watchdog)
    poses: int = 0  # poses decoded
    bad_poses: int = 0  # payloads that were not the expected CDR
    bad_frames: int = 0  # poses rejected: header.frame_id not the expected pose_frame_id
    cmd_bytes: int = 0
    pose_bytes: int = 0


@dataclass
class RobotLink:
    """Robot `rid` of group `gid`: ROS 2 keys and types, the newest pose and the command
    state. Times are monotonic wall-clock seconds."""

    rid: str
    gid: str
    cmd_key: str
    pose_key: str
    cfg: RobotRos2
    v_max: float
    omega_max: float
    start: Pose2 = (0.0, 0.0, 0.0)  # the scenario's start pose [x m, y m, phi rad], world
    lock: threading.Lock = field(default_factory=threading.Lock)
    publisher: Any = None  # zenoh.Publisher on cmd_key, set by `open`
    pose: RosPose | None = None
    pose_wall: float = 0.0
    last_cmd_wall: float | None = None
    sent: tuple[float, float] = (0.0, 0.0)  # the last (v m/s, omega rad/s) sent
    stale: bool = False
    # rmw_zenoh: the command publisher's GID and the next sequence number (attachments)
    source_gid: bytes | None = None
    seq: int = 1
    # T_world_odom (odom_align = "start"), from the first odometry pose; None before it
    odom_offset: Pose2 | None = None
    halted: bool = False
    stats: LinkStats = field(default_factory=LinkStats)
    # called with every command's CDR bytes as sent (ros2_bridge logs them for run.mcap)
    record: Callable[[bytes], None] | None = None

    def open(self, session: Any) -> None:
        """Declare the command publisher (the fleet's command QoS: BLOCK, real-time)."""
        q = qos(Category.COMMAND)
        self.publisher = session.declare_publisher(
            self.cmd_key, priority=q.priority, congestion_control=q.congestion_control,
            express=q.express)

    def _put(self, v: float, omega: float) -> int:
        """Encode and send (v, omega); called with the lock held. Returns the bytes sent."""
        payload = encode_command(self.cfg.cmd_type, v, omega, time.time_ns(),
                                 self.cfg.cmd_frame_id)
        if self.publisher is not None:
            if self.source_gid is None:
                self.publisher.put(payload)
            else:  # rmw_zenoh: every sample carries seq, timestamp and GID
                att = encode_attachment(self.seq, time.time_ns(), self.source_gid)
                self.seq += 1
                self.publisher.put(payload, attachment=att)
        self.sent = (v, omega)
        self.stats.cmd_bytes += len(payload)
        if self.record is not None:
            self.record(payload)
        return len(payload)

    def forward(self, v: float, omega: float) -> int:
        """Send a fleet command, clipped to the limits; nothing once halted. Returns the
        bytes sent (0: none)."""
        with self.lock:
            if self.halted:
                return 0
            cv, cw = clip(v, self.v_max), clip(omega, self.omega_max)
            if (cv, cw) != (v, omega):
                self.stats.saturated += 1
            n = self._put(cv, cw)
            self.stats.commands += 1
            self.last_cmd_wall = time.monotonic()
            self.stale = False
            return n

    def halt(self) -> int:
        """Send a zero command and forward nothing after it (end of the run, stop).
        Returns the bytes sent."""
        with self.lock:
            self.halted = True
            self.stats.zeros += 1
            return self._put(0.0, 0.0)

    def resume(self) -> None:
        """Forward commands again (after the zero a bridge sends as it comes up)."""
        with self.lock:
            self.halted = False

    def watchdog(self, now: float, since: float, timeout_s: float) -> int | None:
        """At monotonic time `now`: if the last command (or, before any, `since`) is at
        least `timeout_s` old, send zero (again on every call: a lost zero must not leave
        the robot moving). Returns None when fresh, else the bytes sent (stale)."""
        with self.lock:
            last = self.last_cmd_wall if self.last_cmd_wall is not None else since
            if now - last < timeout_s:
                return None
            if not self.stale:
                self.stats.timeouts += 1
                self.stale = True
            if self.halted:
                return 0
            self.stats.zeros += 1
            return self._put(0.0, 0.0)

    def on_pose_payload(self, payload: bytes) -> tuple[str, str] | None:
        """Decode a pose payload, check its frame, bring odometry into the world frame and
        keep it as the newest; (kind, reason) on bad input: kind "cdr" (not the expected
        message) or "frame_id" (not the expected header.frame_id)."""
        try:
            pose = decode_pose(self.cfg.pose_type, payload)
        except CdrError as exc:
            with self.lock:
                self.stats.bad_poses += 1
            return "cdr", str(exc)
        want = self.cfg.pose_frame_id
        if want and pose.frame_id != want:
            with self.lock:
                self.stats.bad_frames += 1
            return "frame_id", (f"header.frame_id {pose.frame_id!r}, expected {want!r} "
                                "(pose_frame_id; \"\" to accept any)")
        with self.lock:
            if self.cfg.pose_type == ODOMETRY and self.cfg.odom_align == "start":
                raw = (pose.x, pose.y, pose.phi)
                if self.odom_offset is None:
                    self.odom_offset = odom_offset(self.start, raw)
                x, y, phi = compose(self.odom_offset, raw)
                pose = RosPose(x, y, phi, pose.stamp_ns, pose.frame_id)
            self.pose = pose
            self.pose_wall = time.monotonic()
            self.stats.poses += 1
            self.stats.pose_bytes += len(payload)
        return None

    def subscribed(self) -> bool:
        """Whether anybody (a zenoh-bridge-ros2dds with a ROS subscriber on the robot's
        cmd_vel, a simulated robot) subscribes to the command key: the sign that the
        robot's side reached the fleet's router and was admitted by it."""
        pub = self.publisher
        if pub is None:
            return False
        try:
            return bool(pub.matching_status.matching)
        except Exception:  # zenoh raises ZError: no answer is no evidence of a subscriber
            return False

    def newest(self) -> tuple[RosPose | None, float]:
        with self.lock:
            return self.pose, self.pose_wall


def links_of(scenario: Scenario) -> list[RobotLink]:
    """Every robot's link, in scenario order."""
    out = []
    rm = scenario.robot
    for g in scenario.groups:
        for r in g.robots:
            cfg = robot_ros2(scenario, r.id)
            out.append(RobotLink(r.id, g.id, cfg.cmd_key, cfg.pose_key, cfg,
                                 rm.v_max, rm.omega_max,
                                 start=(r.start[0], r.start[1], r.start[2])))
    return out
