"""Where a robot's State leaves: `StateOutbox` sends it exactly once per tick (from the
pose callback, or from the control thread when round 0 of the consensus rides in it or
the tick's pose was lost), and `PoseInbox`, the pose callback, which decides by one
immutable field whether it sends the State itself."""

from __future__ import annotations

import threading
import time

from agents.dissemination.schedule import Schedule
from agents.params import RobotParams
from agents.ports import PoseMissed, RobotPorts, RuntimePort
from fleet.geometry import FloatArray, lookahead_point
from fleet.wire.messages import AllPairsState, Header, Pose, State


class StateOutbox:
    """The State (and, in the all_pairs baseline, AllPairsState) of each tick, sent once.

    `pose_schedule` is the one field the pose callback reads: None while the control loop
    does not run (a restarted process gets poses before its Control(start), and a State
    then would tell the neighbours it is back before it acts), else the schedule of the
    strategy in force, replaced whole when the strategy changes."""

    def __init__(self, rt: RuntimePort, params: RobotParams, ports: RobotPorts) -> None:
        self.rt = rt
        self.params = params
        self.ports = ports
        self._lock = threading.Lock()
        self._sent_tick = -1  # newest tick whose State went out (under _lock)
        self._closed = False  # set before the final metrics: nothing sent after them
        self.pose_schedule: Schedule | None = None
        # the point velocity [m/s] applied at the last tick, for the next State (set by the
        # control thread before it sends the tick's command; a tuple: replaced atomically)
        self.velocity: tuple[float, float] = (0.0, 0.0)

    def open(self, schedule: Schedule) -> None:
        """The control loop runs: the pose callback follows `schedule` from now on."""
        self.pose_schedule = schedule

    def follow(self, schedule: Schedule) -> None:
        """The strategy changed: the pose callback follows `schedule` (if open)."""
        if self.pose_schedule is not None:
            self.pose_schedule = schedule

    def send(self, pose: Pose, centroid: tuple[float, float] | None = None,
             zeta: dict[str, list[float]] | None = None,
             point: FloatArray | None = None) -> bool:
        """Send the State for pose.tick unless it went already (older ticks never go; when
        the tick's pose was lost, `pose` is the newest one held, re-ticked). With
        `centroid` and `zeta` it carries the tick's round-0 consensus; `point`: the pose's
        look-ahead point (2,) [m], when the caller has it. Returns whether this call sent
        it."""
        with self._lock:
            k = pose.tick
            if k <= self._sent_tick or self._closed:
                return False
            self._sent_tick = k
            prm = self.params
            p = (lookahead_point((pose.x, pose.y, pose.phi), prm.lookahead_m)
                 if point is None else point)
            hdr = Header(stamp=pose.stamp, tick=k, sender=self.rt.name)
            st = self.ports.state
            st.put(State(seq=st.next_seq(), robot=prm.id, point=(p[0], p[1]),
                         velocity=self.velocity, centroid=centroid, zeta=zeta or {}, **hdr))
            ap = self.ports.ap
            if prm.all_pairs and ap is not None:
                ap.put(AllPairsState(seq=ap.next_seq(), robot=prm.id, group=prm.group.id,
                                     point=(p[0], p[1]), **hdr))
            return True

    def close(self) -> None:
        """Nothing sent after this (waits for a State in flight), so the final metrics
        count every message this robot sends."""
        with self._lock:
            self._closed = True


class PoseInbox:
    """The robot's own camera poses: the newest one (by image stamp; the start pose until
    the first arrives) and the pose events of the control loop; sends the tick's State
    when the pose arrives unless round 0 of the consensus rides in it."""

    def __init__(self, rt: RuntimePort, params: RobotParams, outbox: StateOutbox) -> None:
        self.rt = rt
        self.outbox = outbox
        x0, y0, phi0 = params.start
        self.last_pose = Pose(seq=0, stamp=0.0, tick=-1, sender="scenario", robot=params.id,
                              x=x0, y=y0, phi=phi0)
        self._lock = threading.Lock()

    def on_pose(self, msg: Pose) -> None:
        t_recv = time.perf_counter()
        with self._lock:
            if msg.stamp >= self.last_pose.stamp:
                self.last_pose = msg
        # The neighbours wait for our state of this tick: publish it right here, in the
        # Zenoh callback thread, instead of after waking the control thread (one context
        # switch less on the lockstep critical path).
        schedule = self.outbox.pose_schedule
        if schedule is not None and not schedule.round0_in_state:
            self.outbox.send(msg)
        self.rt.mailbox.push_event((msg, t_recv))

    def on_pose_lost(self, msg: Pose) -> None:
        # A pose dropped (or delayed) by a fault: the tick still happens, with older data.
        self.rt.mailbox.push_event((PoseMissed(msg.tick, msg.stamp), time.perf_counter()))

    def newest_as(self, tick: int) -> Pose:
        """The newest pose held, re-ticked to `tick` (its stamp tells its age)."""
        with self._lock:
            return self.last_pose.model_copy(update={"tick": tick})
