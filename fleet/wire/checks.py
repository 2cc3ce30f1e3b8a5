"""Checks of a received message that need context: the scenario (field, speed limits,
robots and groups, run length) and the receiver's own state (its clock, the last seq of
each sender). The checks that need only the message (finite numbers, ellipse axes > 0) are
in the models (`fleet.wire.messages`) and run in the parser.

A process builds one `WireCheck` per subscription and passes it to `Node.subscribe`; the
node calls it once per decoded message (in that subscription's callback thread) and drops
and counts the message under the returned reason. Nothing here raises on bad input: a bad
message is a reason string, a good one is None. The hot path is a handful of comparisons
per message (measured in docs/COMMUNICATION.md, "Validation").

Reasons: "size" (payload over the key's limit), "json" / "non_finite" / "range" / "schema"
(at parse, `decode_or_reason`), "sender", "robot_id", "group_id" (wrong ids), "position",
"speed", "angle", "stamp", "axes", "length" (list lengths against the scenario),
"tick_future", "tick_past" (against the receiver's clock), "seq" (not increasing), "role"
(a metrics message of another role than its process's).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from fleet.wire.keys import ROS2_BRIDGE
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
    Truth,
)

M = TypeVar("M", bound=Message)
Values = Callable[[Any], "str | None"]

# Default payload limit of a key [bytes]: every per-tick message of a run is well under
# 1 KiB (a Consensus with many groups' zeta a few KiB); larger keys set their own.
DEFAULT_MAX_BYTES = 64 * 1024
# How far positions may lie outside the field: this many field extents on every side
# (robots outside the field are wrong, not impossible: a plant may let one drift)
FIELD_MULTIPLE = 10.0
# Unwrapped angles [rad] beyond this are not a heading but an overflow in waiting.
ANGLE_MAX = 1e6
# Rates estimated by finite differences are noisy: speeds may exceed the robot's bound by
# this factor before a message is rejected.
RATE_SLACK = 10.0
# Future ticks of the receiver's time source arriving this many times in a row, each at
# most one period after the previous, are taken as the clock having moved on (a process
# resumed after SIGSTOP skips the ticks it slept through): one forged far-future tick is
# rejected, a real gap resynchronises within RESYNC messages.
RESYNC = 3
# How far ahead of the receiver's own clock [s of simulated time] a peer's message may be,
# beyond the longest freeze fault of the scenario (a resumed process receives its
# neighbours' messages of the ticks it slept through before its own clock has moved on):
# anything later is a forgery or a broken clock, never data a receiver will need.
PEER_FUTURE_S = 5.0
# Reject reasons of payloads that are no message of the key's model (WireCheck.rejected).
NO_CLAIM = frozenset({"size", "json", "schema"})


@dataclass(frozen=True)
class Bounds:
    """What a received value may be, from the scenario. Box [m] (x0, x1, y0, y1): the field
    grown by FIELD_MULTIPLE extents each side; v_max [m/s], omega_max [rad/s]: the robot's
    limits; point_speed [m/s]: the look-ahead point's bound; robots: ids in scenario order;
    groups: group id -> member ids; dt: control period [s]; max_tick: the last control
    tick of the run (with one spare); past_ticks: how old [ticks] a peer's message may be
    (the trust policy's age limit: older data would only make the robot hold);
    max_substeps: plant steps carried by one Truth; future_ticks: how far ahead of the
    receiver's clock [ticks] a peer's message may be (PEER_FUTURE_S beyond the longest
    freeze fault)."""

    box: tuple[float, float, float, float]
    v_max: float
    omega_max: float
    point_speed: float
    robots: tuple[str, ...]
    groups: dict[str, tuple[str, ...]]
    dt: float
    max_tick: int
    past_ticks: int
    max_substeps: int
    future_ticks: int = 0

    @classmethod
    def from_scenario(cls, sc: Any, max_age_s: float | None = None) -> Bounds:
        """Bounds of a resolved `fleet.scenario.Scenario` (typed Any: fleet.scenario
        imports the wire layer, not the other way round); `max_age_s` [s] is the trust
        policy's age limit (default: one second)."""
        fx, fy = sc.field.x, sc.field.y
        wx, wy = (fx[1] - fx[0]) * FIELD_MULTIPLE, (fy[1] - fy[0]) * FIELD_MULTIPLE
        rm, rates = sc.robot, sc.rates
        dt = 1.0 / rates.control_hz
        age = 1.0 if max_age_s is None else max_age_s
        frozen = max((float(f.duration_s) for f in sc.faults
                      if getattr(f, "kind", None) == "freeze"), default=0.0)
        return cls(
            box=(fx[0] - wx, fx[1] + wx, fy[0] - wy, fy[1] + wy),
            v_max=rm.v_max, omega_max=rm.omega_max,
            point_speed=math.hypot(rm.v_max, rm.lookahead_m * rm.omega_max),
            robots=tuple(sc.robot_ids()),
            groups={g.id: tuple(r.id for r in g.robots) for g in sc.groups},
            dt=dt,
            max_tick=math.ceil(sc.duration_s / dt) + 1,
            past_ticks=max(2, math.ceil(age / dt) + 1),
            max_substeps=max(1, round(rates.plant_hz / rates.camera_hz)),
            future_ticks=math.ceil((frozen + PEER_FUTURE_S) / dt),
        )

    @property
    def max_stamp(self) -> float:
        """The latest simulated time [s] a message may refer to."""
        return (self.max_tick + 1) * self.dt

    def xy(self, x: float, y: float) -> bool:
        b = self.box
        return b[0] <= x <= b[1] and b[2] <= y <= b[3]

    def members(self, group: str) -> frozenset[str]:
        return frozenset(f"robot-{r}" for r in self.groups.get(group, ()))


class TickClock:
    """The receiver's own clock [control ticks]: set by its time source (the plant's loop,
    or the ticks of the pose / ground truth it accepts), read by the checks of everything
    else. None until the first tick. Written by one thread, read by others (an int)."""

    def __init__(self, max_tick: int) -> None:
        self.max_tick = max_tick
        self.tick: int | None = None
        self._ahead: list[int] = []  # consecutive future ticks of the source (resync)

    def set(self, tick: int) -> None:
        self.tick = tick

    def source(self, tick: int) -> str | None:
        """Check a tick of the time source itself: not before the clock, at most one
        period after it (RESYNC consistent future ticks in a row move the clock on)."""
        if tick < 0 or tick > self.max_tick:
            return "tick_future" if tick > 0 else "tick_past"
        now = self.tick
        if now is None or now <= tick <= now + 1:
            self._ahead.clear()
            self.tick = tick
            return None
        if tick < now:
            return "tick_past"
        ahead = self._ahead
        if ahead and not ahead[-1] <= tick <= ahead[-1] + 1:
            ahead.clear()
        ahead.append(tick)
        if len(ahead) >= RESYNC:
            ahead.clear()
            self.tick = tick
            return None
        return "tick_future"

    def window(self, tick: int, past: int, future: int = 1) -> str | None:
        """Check a peer's tick: within [clock - past, clock + future] (any tick of the run
        before the clock has started)."""
        if tick < 0:
            return "tick_past"
        if tick > self.max_tick:
            return "tick_future"
        now = self.tick
        if now is None:
            return None
        if tick > now + future:
            return "tick_future"
        if tick < now - past:
            return "tick_past"
        return None


class WireCheck(Generic[M]):
    """The context check of one subscription (a `fleet.net.node.Check`): ids, values, tick,
    then seq (last, so a message rejected for another reason does not move it on).

    senders: the process names allowed to publish here (None: any); robot: the id the
    message's `robot` field must carry; values: the model's range check; tick: the tick
    rule (None: not tied to a tick); seq: enforce increasing seq per sender (a publisher
    that restarted begins again at 0, but at a later tick: accepted). `rejected_at` keeps
    the receiver's clock at the latest rejects (the trust policy reads it)."""

    def __init__(self, *, senders: Iterable[str] | None = None, robot: str | None = None,
                 values: Values | None = None, tick: Callable[[int], str | None] | None = None,
                 seq: bool = True, max_bytes: int = DEFAULT_MAX_BYTES,
                 clock: TickClock | None = None) -> None:
        self.senders = None if senders is None else frozenset(senders)
        self.robot = robot
        self.values = values
        self.tick = tick
        self.seq = seq
        self.max_bytes = max_bytes
        self.clock = clock
        self._last: dict[str, tuple[int, int]] = {}  # sender -> (seq, tick)
        self._lock = threading.Lock()
        self.rejected_at: deque[int] = deque(maxlen=8)

    def __call__(self, msg: M) -> str | None:
        reason = self._reason(msg)
        if reason is not None:
            self.rejected(reason)
        return reason

    def rejected(self, reason: str) -> None:
        """Book a reject of this subscription for the trust policy (also those of the parse
        checks). Payloads that are no message of the key's model at all (NO_CLAIM: too big,
        not JSON, wrong shape) are not booked: they say nothing of the sender's state and
        anyone holding its identity can send them, so they must not make its neighbours
        hold (issue 22); a message that parses and claims implausible values is booked."""
        if reason in NO_CLAIM:
            return
        clock = self.clock
        with self._lock:
            self.rejected_at.append(-1 if clock is None or clock.tick is None else clock.tick)

    def recent_rejects(self, now_tick: int, window: int) -> int:
        """How many of the latest rejects happened within `window` ticks before now."""
        with self._lock:
            return sum(1 for t in self.rejected_at if t >= now_tick - window)

    def _reason(self, msg: M) -> str | None:
        if self.senders is not None and msg.sender not in self.senders:
            return "sender"
        if self.robot is not None and getattr(msg, "robot", self.robot) != self.robot:
            return "robot_id"
        if self.values is not None:
            r = self.values(msg)
            if r is not None:
                return r
        if self.tick is not None:
            r = self.tick(msg.tick)
            if r is not None:
                return r
        if self.seq:
            prev = self._last.get(msg.sender)
            if prev is not None and msg.seq <= prev[0] and msg.tick <= prev[1]:
                return "seq"
            # Only a message of the receiver's present or past (its clock's tick or before)
            # moves the sender's (seq, tick) on: one accepted message from the future (a
            # stolen identity's seq 10^9 at a tick still to come) would otherwise make every
            # genuine message up to that tick a "seq" reject (issue 22: a lockstep fleet
            # froze). A far-future one is refused by the tick window already; a forgery of
            # the present tick costs the genuine message of that one tick at most.
            clock = self.clock
            now = None if clock is None else clock.tick
            if clock is None or (now is not None and msg.tick <= now):
                self._last[msg.sender] = (msg.seq, msg.tick)
        return None


# -- value checks of each model (pure functions of bounds and message) ---------------------
def _stamp(b: Bounds, stamp: float, tick: int | None = None) -> str | None:
    """A stamp [s] within the run and, for a message of control tick `tick`, not after
    that tick's period (a pose's image, and everything computed from it, is older)."""
    top = b.max_stamp if tick is None or tick < 0 else (tick + 1) * b.dt + 1e-9
    return None if -1e-9 <= stamp <= top else "stamp"


def pose_values(b: Bounds, m: Pose) -> str | None:
    if not b.xy(m.x, m.y):
        return "position"
    if abs(m.phi) > ANGLE_MAX:
        return "angle"
    return _stamp(b, m.stamp, m.tick)


def point_values(b: Bounds, m: State | AllPairsState) -> str | None:
    if not b.xy(*m.point):
        return "position"
    if isinstance(m, State) and math.hypot(*m.velocity) > RATE_SLACK * b.point_speed:
        return "speed"
    return _stamp(b, m.stamp, m.tick)


def ellipse_values(b: Bounds, e: EllipseState) -> str | None:
    if e.group not in b.groups:
        return "group_id"
    if not b.xy(*e.centre):
        return "position"
    x0, x1, y0, y1 = b.box
    if e.a > max(x1 - x0, y1 - y0):
        return "axes"
    if abs(e.theta) > ANGLE_MAX or abs(e.theta_rate) > ANGLE_MAX:
        return "angle"
    if math.hypot(*e.centre_velocity) > RATE_SLACK * b.point_speed:
        return "speed"
    if e.stamp is not None and _stamp(b, e.stamp) is not None:
        return "stamp"
    return None


def zeta_bound(b: Bounds) -> float:
    """Largest magnitude of a packed, n_k-scaled ellipse estimate (`leader.role.pack`): the
    box or the run's length, times the largest group."""
    return (max(map(abs, b.box)) + b.max_stamp) * max(len(g) for g in b.groups.values())


def consensus_values(b: Bounds, m: Consensus | State, big: float) -> str | None:
    """A Consensus' values, or those of the round-0 consensus a State carries."""
    if m.centroid is None or not b.xy(*m.centroid):
        return "position"
    for gid, z in m.zeta.items():
        if gid not in b.groups:
            return "group_id"
        if len(z) != 8:
            return "length"
        if max(map(abs, z)) > big:
            return "range"
    return _stamp(b, m.stamp, m.tick)


def command_values(b: Bounds, m: Command) -> str | None:
    # The plant saturates a command to the robot's limits (plant_sim.dynamics.saturate: a
    # robot of another make may ask for more); only one beyond RATE_SLACK x the limits is
    # not a command but a broken or forged message.
    if abs(m.v) > RATE_SLACK * b.v_max or abs(m.omega) > RATE_SLACK * b.omega_max:
        return "speed"
    return _stamp(b, m.stamp, m.tick)


def _rows_ok(b: Bounds, rows: Sequence[tuple[float, float, float]], n: int) -> str | None:
    if len(rows) != n:
        return "length"
    xy = b.xy
    for x, y, phi in rows:
        if not xy(x, y):
            return "position"
        if abs(phi) > ANGLE_MAX:
            return "angle"
    return None


def truth_values(b: Bounds, m: Truth) -> str | None:
    n = len(b.robots)
    if tuple(m.robots) != b.robots or len(m.commands) != n:
        return "length" if len(m.robots) != n or len(m.commands) != n else "robot_id"
    if len(m.substeps) > b.max_substeps or not 0.0 <= m.plant_dt <= 1.0:
        return "length"
    for rows in (m.poses, *m.substeps):
        r = _rows_ok(b, rows, n)
        if r is not None:
            return r
    lim_v, lim_w = b.v_max * (1 + 1e-6), b.omega_max * (1 + 1e-6)
    if any(abs(v) > lim_v or abs(w) > lim_w for v, w in m.commands):
        return "speed"
    if not set(m.braked) <= set(b.robots):
        return "robot_id"
    return _stamp(b, m.stamp, m.tick)


# -- one check per subscription of the fleet's processes -----------------------------------
def pose_check(b: Bounds, clock: TickClock, robot: str) -> WireCheck[Pose]:
    """A robot's own camera pose: the robot's time source."""
    return WireCheck(senders=("camera", ROS2_BRIDGE), robot=robot, clock=clock,
                     values=lambda m: pose_values(b, m), tick=clock.source)


def _peer_tick(b: Bounds, clock: TickClock) -> Callable[[int], str | None]:
    # A peer's message may be for any later tick of the run: the receiver reads its inbox
    # bounded by its own tick (`Mailbox.latest_at_most`, `get`), so a future message enters
    # no computation before the receiver's clock reaches it, while rejecting it loses data
    # that a lagging receiver needs. Seen: a robot resumed after SIGSTOP receives its
    # neighbours' states of the ticks it slept through before its own backlog of poses has
    # moved its clock on; with a one-tick window they were rejected and it waited for them
    # until the lockstep timeout (longer than the rest of a short run).
    # Bounded all the same (Bounds.future_ticks): past it, a tick is no lag but a forgery.
    return lambda t: clock.window(t, b.past_ticks, future=max(b.future_ticks, b.past_ticks))


def state_check(b: Bounds, clock: TickClock, robot: str) -> WireCheck[State]:
    """A neighbour's State, and the round-0 consensus it may carry (the ranges of a
    Consensus: `consensus_check`)."""
    big = zeta_bound(b)

    def values(m: State) -> str | None:
        return point_values(b, m) or (None if m.centroid is None
                                       else consensus_values(b, m, big))

    return WireCheck(senders=(f"robot-{robot}",), robot=robot, clock=clock,
                     values=values, tick=_peer_tick(b, clock))


def all_pairs_check(b: Bounds, clock: TickClock, group: str,
                    robot: str) -> WireCheck[AllPairsState]:
    def values(m: AllPairsState) -> str | None:
        return "group_id" if m.group != group else point_values(b, m)

    return WireCheck(senders=(f"robot-{robot}",), robot=robot, clock=clock, values=values,
                     tick=_peer_tick(b, clock))


def consensus_check(b: Bounds, clock: TickClock, robot: str) -> WireCheck[Consensus]:
    big = zeta_bound(b)
    return WireCheck(senders=(f"robot-{robot}",), robot=robot, clock=clock,
                     values=lambda m: consensus_values(b, m, big), tick=_peer_tick(b, clock))


def ellipse_check(b: Bounds, clock: TickClock, group: str) -> WireCheck[Ellipse]:
    """Group `group`'s ellipse, from whichever of its members leads it."""
    def values(m: Ellipse) -> str | None:
        if m.ellipse.group != group:
            return "group_id"
        return ellipse_values(b, m.ellipse) or _stamp(b, m.stamp, m.tick)

    return WireCheck(senders=b.members(group), clock=clock, values=values,
                     tick=_peer_tick(b, clock))


class AreaEllipseCheck:
    """The check of a leader's area-of-interest cell subscriptions
    (`Keys.ellipse_cell_any`): any other group's ellipse, judged by that group's own
    `ellipse_check` (one per group, shared by every cell subscription, so that a sender's
    seq stays increasing as it moves from cell to cell); its own group's or an unknown
    group's is rejected as "group_id"."""

    max_bytes = DEFAULT_MAX_BYTES

    def __init__(self, b: Bounds, clock: TickClock, own_group: str) -> None:
        self._checks = {g: ellipse_check(b, clock, g) for g in b.groups if g != own_group}
        self._lock = threading.Lock()
        self.rejected_at: deque[int] = deque(maxlen=8)
        self._clock = clock

    def __call__(self, msg: Ellipse) -> str | None:
        check = self._checks.get(msg.ellipse.group)
        if check is None:
            self.rejected("group_id")
            return "group_id"
        return check(msg)

    def rejected(self, reason: str) -> None:
        """A reject not booked by a group's own check (parse, size, unknown group)."""
        if reason in NO_CLAIM:
            return
        with self._lock:
            tick = self._clock.tick
            self.rejected_at.append(-1 if tick is None else tick)


def dissemination_check(b: Bounds, clock: TickClock, group: str) -> WireCheck[Dissemination]:
    """The own group's leader's list of the other groups' ellipses."""
    def values(m: Dissemination) -> str | None:
        if m.group != group:
            return "group_id"
        ids = [e.group for e in m.ellipses]
        if len(ids) >= len(b.groups) or len(set(ids)) != len(ids) or group in ids:
            return "length" if len(ids) >= len(b.groups) else "group_id"
        for e in m.ellipses:
            r = ellipse_values(b, e)
            if r is not None:
                return r
        return _stamp(b, m.stamp, m.tick)

    return WireCheck(senders=b.members(group), clock=clock, values=values,
                     tick=_peer_tick(b, clock))


def command_check(b: Bounds, clock: TickClock, robot: str) -> WireCheck[Command]:
    """A robot's command at the plant, whose clock is its own loop's tick: a command may
    be as old as the command timeout allows (`past` ticks), never for a future tick."""
    def tick(t: int) -> str | None:
        return clock.window(t, b.past_ticks, future=0)

    return WireCheck(senders=(f"robot-{robot}",), robot=robot, clock=clock,
                     values=lambda m: command_values(b, m), tick=tick)


def truth_max_bytes(b: Bounds) -> int:
    """Payload limit of a Truth [bytes]: generous for its poses and substeps."""
    return DEFAULT_MAX_BYTES + 256 * len(b.robots) * (b.max_substeps + 2)


def truth_check(b: Bounds, clock: TickClock) -> WireCheck[Truth]:
    """Ground truth (camera, orchestrator): the receiver's time source."""
    return WireCheck(senders=("plant", ROS2_BRIDGE), clock=clock,
                     values=lambda m: truth_values(b, m),
                     tick=clock.source, max_bytes=truth_max_bytes(b))


def control_check(senders: Iterable[str] | None = None) -> WireCheck[Control]:
    """Control and ack messages: from `senders` (the orchestrator, and `orchestrator.py
    inject` on the control key; None: any), no seq rule (inject is a new process each
    time). The router's policy lets only those identities write these keys; this check
    stops the same forgery where there is no policy (`run --insecure`)."""
    return WireCheck(senders=senders, seq=False)


def metrics_check(b: Bounds, name: str | None = None,
                  role: str | None = None) -> WireCheck[ProcessMetrics]:
    """A process's final account (one per process, re-sent by a restarted one: no seq
    rule): its name is its sender, and is `name` (the process whose key it came on) with
    role `role` when given; samples are one or two per control tick."""
    def values(m: ProcessMetrics) -> str | None:
        if m.name != m.sender or (name is not None and m.name != name):
            return "sender"
        return "role" if role is not None and m.role != role else None

    return WireCheck(senders=None if name is None else (name,), values=values, seq=False,
                     max_bytes=DEFAULT_MAX_BYTES + 64 * 4 * b.max_tick)
