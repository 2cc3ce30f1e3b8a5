"""The ROS 2 bridge process (`plant = "ros2"`): it takes the place of the plant and the
camera when the robots are ROS 2 robots reached through zenoh-bridge-ros2dds (README in
this folder, docs/ROS2.md).

- Commands: every robot's `Command` is clipped to v_max / omega_max and sent at once as
  Twist or TwistStamped CDR on the robot's ROS 2 key.
- Poses: every robot's PoseStamped or Odometry CDR is decoded (heading from the quaternion)
  and the newest one is published as the fleet's `Pose` on every camera frame, with the
  frame's control tick and, as stamp, the time it refers to (its data age is tick time -
  stamp); the same poses go out as `Truth`, so the orchestrator's safety figures are
  those of the measured poses (there is no other ground truth on real robots).
- Time: the run's clock is the wall clock from Control(start) (realtime, rate factor 1):
  frame k at k / camera_hz; a frame the process is late for goes out at once.
- Safety: zero velocity before the start, when a robot's commands are older than the
  watchdog, at the end of the run, on Control(stop), SIGINT and SIGTERM, and when the
  process fails. At start-up it waits until every robot's pose has arrived.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
import zenoh

from fleet.errors import ConfigError, ProcessFailureError, RobotInputMissingError
from fleet.geometry import lookahead_points
from fleet.net import Publisher
from fleet.runtime import ProcessConfig, ProcessRuntime, run_cli
from fleet.scenario import Scenario
from fleet.wire.checks import Bounds, TickClock, command_check
from fleet.wire.keys import ROS2_BRIDGE, Category
from fleet.wire.messages import Command, Pose, Truth
from ros2_bridge.links import RobotLink, links_of
from ros2_bridge.rmw import attachment_problem, declare_graph
from ros2_bridge.viz import Viz

log = logging.getLogger(__name__)

# What the report says its safety figures were computed from.
GROUND_TRUTH = "measured poses (ROS 2 pose topics through ros2_bridge), not a simulator"
# Traffic categories of the ROS 2 side (counted apart from the fleet's own messages).
ROS2_CMD = "ros2_cmd_vel"
ROS2_POSE = "ros2_pose"


@dataclass
class Clock:
    """The bridge's frame schedule: camera_hz frames [Hz], `every` frames per control tick."""

    camera_hz: float
    every: int

    def tick_of(self, frame: int) -> int:
        return frame // self.every


def missing_input_message(missing: list[RobotLink], timeout_s: float) -> str:
    """One line: which robots sent no pose, on which keys and as which type, and what was
    heard of the robots' side (subscribers to the command keys, payloads that were not
    the expected CDR)."""
    names = ", ".join(f"{ln.rid} ({ln.cfg.pose_type.rsplit('/', 1)[-1]} on {ln.pose_key!r})"
                      for ln in missing)
    heard = [ln.rid for ln in missing if ln.subscribed()]
    bad = {ln.rid: ln.stats.bad_poses + ln.stats.bad_frames for ln in missing
           if ln.stats.bad_poses + ln.stats.bad_frames}
    if bad:
        seen = ("payloads arrived but were rejected as not the expected CDR or frame_id "
                "(rejected: " + ", ".join(f"{r} {n}" for r, n in bad.items())
                + "): check pose_type and pose_frame_id")
    elif heard:
        seen = (f"the robots' side is connected (something subscribes to the command keys "
                f"of {', '.join(heard)}) but publishes no pose on these keys: check "
                "pose_topic, pose_namespace and the bridge's allow list")
    else:
        seen = ("nothing of the robots' side is connected (nobody subscribes to their "
                "command keys either): start zenoh-bridge-ros2dds (or ros2_sim) with the "
                "run's identity and bridge config (docs/ROS2.md, section 3)")
    return (f"robot input missing: no pose within ros2.pose_wait_s = {timeout_s:g} s from "
            f"{len(missing)} robot(s): {names}; {seen}")


def check_mode(config: ProcessConfig) -> None:
    """ConfigError unless realtime at rate factor 1 (real robots follow the wall clock)."""
    if config.mode != "realtime":
        raise ConfigError(f"ros2_bridge: mode = {config.mode!r}: plant = \"ros2\" runs in "
                          "realtime mode only (real robots cannot wait for a lockstep tick)")
    if config.rate_factor != 1.0:
        raise ConfigError(f"ros2_bridge: rate factor = {config.rate_factor}: plant = \"ros2\" "
                          "needs rate factor 1 (real robots move in wall-clock time)")


class Bridge:
    """State and loop of the bridge (one instance per process; used by `main`)."""

    def __init__(self, rt: ProcessRuntime, scenario: Scenario) -> None:
        self.rt = rt
        self.sc = scenario
        self.links = links_of(scenario)
        self.ids = [ln.rid for ln in self.links]
        rates = scenario.rates
        every = rates.camera_hz / rates.control_hz
        if abs(every - round(every)) > 1e-9 or round(every) < 1:
            raise ConfigError(f"rates.camera_hz {rates.camera_hz} is not an integer multiple "
                              f"of rates.control_hz {rates.control_hz}")
        self.clock = Clock(rates.camera_hz, round(every))
        self.watchdog_s = scenario.ros2.watchdog_s or scenario.robot.command_timeout_s
        self.bounds = Bounds.from_scenario(scenario, self.watchdog_s)
        self.ticks = TickClock(self.bounds.max_tick)
        self.ticks.set(0)
        goals = [scenario.robot_by_id(rid).goal for rid in self.ids]
        if any(g is None for g in goals):
            raise ConfigError("ros2_bridge: a robot has no goal in the resolved scenario")
        self.goals = [g for g in goals if g is not None]
        self.pose_pubs: list[Publisher] = []
        self.truth_pub: Publisher | None = None
        self.t0: float | None = None  # monotonic time of frame 0
        self.frames = 0
        self.last_frame = -1  # the newest frame published
        self.late = 0  # frames sent more than a frame period after their time
        self.final_frame: int | None = None
        self.goal_time_s: float | None = None
        self.final_error_m: float | None = None
        self.startup_wait_s = 0.0
        self.graph: list[Any] = []  # rmw_zenoh liveliness tokens (ros2_bridge.rmw)
        self.viz = Viz(scenario, self.ids, rates.camera_hz)  # tf and markers for ROS tools

    # -- wiring ----------------------------------------------------------------------------
    def declare(self) -> None:
        node, keys = self.rt.node, self.rt.keys
        for ln in self.links:
            ln.open(node.session)
            ln.record = partial(self._log_cdr, keys.ros2_cmd(ln.rid))
            node.subscribe_raw(ln.pose_key, partial(self._on_ros_pose, ln))
            node.subscribe(keys.command(ln.gid, ln.rid), Command, Category.COMMAND, ln.rid,
                           partial(self._on_command, ln),
                           check=command_check(self.bounds, self.ticks, ln.rid))
            self.pose_pubs.append(node.publisher(keys.pose(ln.gid, ln.rid), Category.POSE,
                                                 ln.rid))
        self.truth_pub = node.publisher(keys.truth(), Category.TRUTH, "*")
        if self.sc.ros2.transport == "rmw_zenoh":  # the bridge as a ROS node of the graph
            self.graph = declare_graph(node.session, self.sc.ros2.domain_id, self.links)
        self.viz.open(node.session, first_eid=1 + 2 * len(self.links))

    def _log_cdr(self, key: str, payload: bytes) -> None:
        """A command's CDR bytes as sent, into this process's publish log under `key` at the
        run's time [s] (the recorder writes them on the robot's ROS 2 topic:
        recorder.ros2_cmd); nothing without a publish log (a recorder that subscribes)."""
        log = self.rt.node.publish_log
        if log is not None:
            log.append(key, payload, 0.0 if self.t0 is None else time.monotonic() - self.t0)

    def _on_command(self, ln: RobotLink, msg: Command) -> None:
        if self.t0 is None:
            return  # before the start the robots stand still
        n = ln.forward(msg.v, msg.omega)
        if n:
            self.rt.node.counters.add("sent", ROS2_CMD, ln.rid, n)

    def _on_ros_pose(self, ln: RobotLink, sample: zenoh.Sample) -> None:
        node = self.rt.node
        if ln.cfg.transport == "rmw_zenoh":
            why = attachment_problem(sample)
            if why is not None:
                with ln.lock:
                    ln.stats.bad_poses += 1
                if node.rejects.add(ln.pose_key, "attachment"):
                    log.warning("robot %s: pose on %s rejected: %s", ln.rid, ln.pose_key, why)
                return
        bad = ln.on_pose_payload(sample.payload.to_bytes())
        if bad is None:
            node.counters.add("received", ROS2_POSE, ln.rid, len(sample.payload))
        elif node.rejects.add(ln.pose_key, bad[0]):
            log.warning("robot %s: pose on %s rejected: %s", ln.rid, ln.pose_key, bad[1])

    # -- start-up --------------------------------------------------------------------------
    def wait_poses(self, timeout_s: float) -> None:
        """Block until every robot's first pose has arrived; RobotInputMissingError (exit
        10) naming the robots still silent after `timeout_s` [s], the keys and types
        expected, and whether anything of the robots' side is there (stop: returns early)."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        while not self.rt.stopping:
            missing = [ln for ln in self.links if ln.newest()[0] is None]
            if not missing:
                self.startup_wait_s = time.monotonic() - t0
                return
            if time.monotonic() > deadline:
                raise RobotInputMissingError(missing_input_message(missing, timeout_s))
            self.rt.wait_stop(0.05)  # poses arrive in Zenoh threads: a bounded poll

    def halt_all(self) -> None:
        """Zero velocity to every robot; nothing is forwarded after it."""
        for ln in self.links:
            self.rt.node.counters.add("sent", ROS2_CMD, ln.rid, ln.halt())

    # -- main loop -------------------------------------------------------------------------
    def run(self) -> None:
        """Frames on the wall clock until the end of the run (goal or duration) or a stop."""
        period = 1.0 / self.clock.camera_hz
        t0 = self.t0 = time.monotonic()
        frame = 0
        last_tick = -1
        end_frame = max(1, round(self.sc.duration_s * self.clock.camera_hz))
        while not self.rt.stopping:
            tick = self.clock.tick_of(frame)
            self.ticks.set(tick)
            now_s = frame * period
            stale = self._watchdog(time.monotonic(), t0)
            final, reached = self._end_check(frame, tick != last_tick, end_frame)
            self._publish(frame, tick, tick != last_tick, stale, (final, reached))
            last_tick = tick
            self.frames += 1
            self.last_frame = frame
            if final:
                self.final_frame = frame
                self.goal_time_s = now_s if reached else None
                self.halt_all()
                return
            # Pacing, not a test wait: to the next frame's deadline. A frame the process is
            # late for goes out at once (as the plant does): ticks stay consecutive, which
            # every receiver's clock requires, and the clock catches up with the wall.
            frame += 1
            delay = t0 + frame * period - time.monotonic()
            if delay < -period:
                self.late += 1
            if delay > 0 and self.rt.wait_stop(delay):
                break

    def _watchdog(self, now: float, t0: float) -> list[str]:
        """Zero to every robot whose commands are stale; their ids (braked)."""
        stale = []
        for ln in self.links:
            n = ln.watchdog(now, t0, self.watchdog_s)
            if n is not None:
                stale.append(ln.rid)
                if n:
                    self.rt.node.counters.add("sent", ROS2_CMD, ln.rid, n)
        return stale

    def _measured(self) -> list[tuple[float, float, float]]:
        out = []
        for ln in self.links:
            pose, _ = ln.newest()
            if pose is None:  # wait_poses saw one: cannot happen after the start
                raise ProcessFailureError(f"ros2_bridge: robot {ln.rid} has no pose")
            out.append((pose.x, pose.y, pose.phi))
        return out

    def _end_check(self, frame: int, control: bool, end_frame: int) -> tuple[bool, bool]:
        """(final, goal reached) at `frame`: every look-ahead point within the goal
        tolerance on a control tick, or the scenario's duration."""
        p = lookahead_points(np.array(self._measured()), self.sc.robot.lookahead_m)
        err = max(math.hypot(float(p[i][0]) - g[0], float(p[i][1]) - g[1])
                  for i, g in enumerate(self.goals))
        self.final_error_m = err
        if control and frame > 0 and err <= self.sc.goal_tolerance_m:
            return True, True
        return frame >= end_frame, False

    def _stamp_of(self, ln: RobotLink, frame_s: float) -> float:
        """The run time [s] the newest pose of `ln` refers to, at most the frame's time."""
        pose, wall = ln.newest()
        t0 = self.t0 or wall
        if self.sc.ros2.stamp == "header" and pose is not None and pose.stamp_ns > 0:
            age = max(0.0, time.time() - pose.stamp_ns * 1e-9)
            at = frame_s - age
        else:
            at = wall - t0
        # a pose received before the start counts as taken at the start (a robot keeps
        # the newest pose by stamp and starts from stamp 0)
        return min(max(at, 0.0), frame_s)

    def _publish(self, frame: int, tick: int, control: bool, braked: list[str],
                 end: tuple[bool, bool]) -> None:
        frame_s = frame / self.clock.camera_hz
        sender = ROS2_BRIDGE
        poses = self._measured()
        self.viz.frame(frame, poses)
        if not end[0]:  # nobody acts on the last frame (as with the camera)
            for ln, pub, (x, y, phi) in zip(self.links, self.pose_pubs, poses, strict=True):
                pub.put(Pose(seq=pub.next_seq(), stamp=self._stamp_of(ln, frame_s), tick=tick,
                             sender=sender, robot=ln.rid, x=x, y=y, phi=phi))
        tp = self.truth_pub
        if tp is None:
            return
        tp.put(Truth(
            seq=tp.next_seq(), stamp=frame_s, tick=tick, sender=sender, robots=self.ids,
            poses=poses, commands=[ln.sent for ln in self.links],
            plant_dt=1.0 / self.clock.camera_hz, braked=braked, control_tick=control,
            final=end[0], goal_reached=end[1]))

    def metrics(self) -> None:
        per = {ln.rid: {**vars(ln.stats), "cmd_key": ln.cmd_key, "pose_key": ln.pose_key,
                        "cmd_type": ln.cfg.cmd_type, "pose_type": ln.cfg.pose_type,
                        "pose_frame_id": ln.cfg.pose_frame_id,
                        "odom_offset": ln.odom_offset}
               for ln in self.links}
        sim_s = max(0, self.last_frame) / self.clock.camera_hz
        self.rt.publish_metrics(
            counters={
                "frames": self.frames, "frames_late": self.late,
                "commands_forwarded": sum(ln.stats.commands for ln in self.links),
                "zero_commands": sum(ln.stats.zeros for ln in self.links),
                "command_timeouts": sum(ln.stats.timeouts for ln in self.links),
                "bad_poses": sum(ln.stats.bad_poses for ln in self.links),
                "bad_frames": sum(ln.stats.bad_frames for ln in self.links),
            },
            extra={
                "kind": "ros2", "ground_truth": GROUND_TRUTH, "sim_time_s": sim_s,
                "mode": self.rt.config.mode,
                "startup_pose_wait_s": round(self.startup_wait_s, 3),
                "watchdog_s": self.watchdog_s, "robots": per,
                "ros_view": {"tf_key": self.viz.tf_key, "markers_key": self.viz.markers_key,
                             "tf_sent": self.viz.sent["tf2_msgs/msg/TFMessage"],
                             "markers_sent": self.viz.sent[
                                 "visualization_msgs/msg/MarkerArray"]},
                "command_timeouts": {ln.rid: ln.stats.timeouts for ln in self.links},
                "goal": {"reached": self.goal_time_s is not None, "time_s": self.goal_time_s,
                         "final_max_error_m": self.final_error_m},
            },
            stamp=sim_s,
        )


def main(config: ProcessConfig) -> int:
    """Run the bridge until the run ends and Control(stop) (or a signal) arrives; zero
    velocity to every robot on the way out, whatever the way."""
    check_mode(config)
    scenario = config.load_scenario()
    with ProcessRuntime(config, role="plant", name=ROS2_BRIDGE) as rt:
        rt.install_faults(scenario)
        bridge = Bridge(rt, scenario)
        bridge.declare()
        try:
            bridge.halt_all()  # a robot left moving by an earlier run stops now ...
            for ln in bridge.links:
                ln.resume()  # ... and is driven again from the start
            bridge.wait_poses(scenario.ros2.pose_wait_s)
            rt.ready(bridge.pose_pubs)
            rt.wait_start()
            if not rt.stopping:
                bridge.run()
            while not rt.stopping:
                rt.wait_stop(3600.0)
        finally:
            bridge.halt_all()
            bridge.metrics()
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """Parse arguments (the only place that does) and run `main`."""
    return run_cli("ros2_bridge", main, argv)
