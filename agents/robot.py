"""The control loop of one robot (docs/DESIGN.md), moving messages through its ports.

A tick (`Robot.step`): supervise the role (re-election; the dissemination strategy that
fits it, agents/dissemination/), let the strategy gather the inputs (State out, the other
groups' knowledge, consensus rounds, neighbours' points, the trust decision), plan the tick
with `plan_tick` (agents/tick.py, pure: nominal input along the group's route, deadlock
nudge, safety filter, unicycle map, limits), then publish the command and telemetry.
Collaborators: `RobotPorts` (publishers, subscriptions), `StateOutbox` and `PoseInbox`
(the State once per tick, the pose callback), `PeerWatch` (liveliness, waits, data ages,
trust), `ConsensusState`, `Leadership` (LeaderRole and re-election)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from agents.cbf import QPWorkspace
from agents.consensus_state import ConsensusState
from agents.dissemination import PoseInbox, RobotIo, StateOutbox, Strategy, Tick, choose
from agents.leadership import Leadership
from agents.params import RobotParams
from agents.peers import PeerWatch
from agents.ports import PoseEvent, PoseMissed, PublisherPort, RobotPorts, RuntimePort
from agents.tick import Motion, SolveResult, TickInputs, TickPlan, next_motion, plan_tick
from agents.trust import POSE, ellipse_source
from fleet.geometry import lookahead_point
from fleet.scenario import Scenario
from fleet.wire.messages import Command, Header, Pose, Telemetry

__all__ = ["Motion", "Robot", "RobotMetrics", "Stats", "TickInputs", "plan_tick"]


@dataclass
class Stats:
    solve_us: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    solves: int = 0
    relaxed: int = 0
    stopped: int = 0
    ticks: int = 0
    max_slack: float = 0.0
    nudges: int = 0
    held: int = 0
    # family -> relaxed QPs in which its rows gave way, and its largest slack [row units]
    relaxed_by_family: dict[str, int] = field(default_factory=dict)
    max_slack_by_family: dict[str, float] = field(default_factory=dict)

    def account(self, res: SolveResult) -> None:
        self.ticks += 1
        self.solves += 1
        self.solve_us.append(float(res.solve_time_s) * 1e6)
        if res.status == "relaxed":
            self.relaxed += 1
            self.max_slack = max(self.max_slack, float(res.slack))
            for fam, v in res.slack_by_family.items():
                self.relaxed_by_family[fam] = self.relaxed_by_family.get(fam, 0) + 1
                self.max_slack_by_family[fam] = max(self.max_slack_by_family.get(fam, 0.0), v)
        elif res.status == "stopped":
            self.stopped += 1


@dataclass(frozen=True)
class RobotMetrics:
    """The robot's part of its ProcessMetrics (`ProcessRuntime.publish_metrics`)."""

    samples: dict[str, list[float]]
    counters: dict[str, int]
    extra: dict[str, Any]


class Robot:
    """The control loop of one robot. Built once, `declare()`d, then `run()` until stopped
    (or driven tick by tick with `step`, as the unit tests do through fleet.testing).
    `strategy`: the dissemination strategy in force, one immutable object replaced whole
    when the role or the path changes (`_supervise`)."""

    def __init__(self, rt: RuntimePort, scenario: Scenario, robot_id: str) -> None:
        self.rt = rt
        self.sc = scenario
        self.id = robot_id
        self.params = RobotParams.from_scenario(scenario, robot_id)
        self.group = self.params.group
        self.lockstep = rt.config.mode == "lockstep"
        self.dt = self.params.dt
        self.ports = RobotPorts(rt, self.params)
        self.outbox = StateOutbox(rt, self.params, self.ports)
        self.poses = PoseInbox(rt, self.params, self.outbox)
        self.peers = PeerWatch(rt, self.params, self.ports.neighbour_checks)
        self.lead = Leadership(self.params)
        self.io = RobotIo.build(self.params, self.ports, self.peers, ConsensusState(),
                                self.lead, self.outbox)
        self.strategy: Strategy = choose(self.io)
        self.qp = QPWorkspace()
        self.stats = Stats()
        self.motion = Motion()
        # Telemetry only feeds observers (the recorder): decided once, at start, from whether
        # any subscriber matches (declarations reach us before Control(start), so the same
        # configuration always gives the same traffic).
        self.telemetry_on = True

    # -- set-up ---------------------------------------------------------------------------
    def declare(self) -> list[PublisherPort]:
        """Declare every publisher and subscriber; returns the publishers that must match a
        subscriber before the robot is ready."""
        return self.ports.declare(self.lead.path, self.lead.is_leader, self.poses,
                                  self.peers.watch)

    def close_states(self) -> None:
        """No State from the pose callback after this (waits for one in flight), so the
        final metrics count every message this robot sends."""
        self.outbox.close()

    @property
    def is_leader(self) -> bool:
        return self.lead.is_leader

    # -- one control tick -----------------------------------------------------------------
    def _supervise(self, k: int, now: float) -> None:
        """Re-elect leaders when the set of dead robots changed (docs/FAILURES.md), then
        swap in the dissemination strategy that fits the robot's role and path."""
        known = self.io.know.ellipses
        if self.lead.update(self.peers.dead_now(), k, now, known.values()):
            self.ports.lead_subscriptions()
        for g in self.params.others:
            if self.lead.leaders.get(g.id) is None:
                # every robot of g is dead, hence braked by the plant: its last ellipse stays
                # valid (a margin of one control period of motion)
                self.peers.ages.seen(ellipse_source(g.id),
                                     now - self.peers.limits.expected_ellipse_age_s - self.dt)
        new = choose(self.io, self.strategy)
        if new is not self.strategy:
            self.strategy = new  # one reference: the pose callback sees old or new, whole
            self.outbox.follow(new.schedule)

    def _deadline(self) -> float:
        if self.lockstep:
            return time.monotonic() + self.rt.config.lockstep_timeout_s
        # realtime: at most half a control period of wall time for all waits of a tick
        return time.monotonic() + 0.5 * self.dt / self.rt.config.rate_factor

    def begin(self, pose: Pose) -> Tick:
        """Start tick pose.tick: supervise the role, book the pose's age, fix the waits'
        deadline and the look-ahead point (2,) [m]."""
        k = pose.tick
        now = k * self.dt
        self._supervise(k, now)
        self.peers.ages.seen(POSE, pose.stamp)  # (every source's order is fixed at start)
        deadline = self._deadline()
        p = lookahead_point((pose.x, pose.y, pose.phi), self.sc.robot.lookahead_m)
        hdr = Header(stamp=pose.stamp, tick=k, sender=self.rt.name)
        return Tick(k=k, now=now, pose=pose, point=p, hdr=hdr, deadline=deadline)

    def step(self, pose: Pose, t_recv: float) -> None:
        """One control tick for `pose` (received at perf_counter time t_recv [s]): gather
        the inputs, plan, publish the command (and telemetry)."""
        tick = self.begin(pose)
        inputs = self.strategy.gather(tick)
        plan = plan_tick(self.params, inputs, self.motion, self.qp)
        self.publish(plan, tick.hdr, t_recv)

    def publish(self, plan: TickPlan, hdr: Header, t_recv: float) -> None:
        """Command, bookkeeping and telemetry of a planned tick."""
        self.outbox.velocity = plan.u_applied
        cp = self.ports.cmd
        cp.put(Command(seq=cp.next_seq(), robot=self.id, v=plan.v, omega=plan.omega, **hdr))
        self.stats.latency_ms.append((time.perf_counter() - t_recv) * 1e3)
        if plan.nudged:
            self.stats.nudges += 1
        res = plan.result
        self.stats.account(res)
        if plan.hold:
            self.stats.held += 1
        self.motion = next_motion(self.motion, plan, self.params)
        k = hdr["tick"]
        if self.telemetry_on:
            # imported here: this block is the recorder's (issue 15), the rest of the robot
            # does not depend on it; a cached module, about half a microsecond per tick
            from agents import telemetry

            u, u_nom = plan.u, plan.u_nominal
            tp = self.ports.tel
            # into the publish log only when the orchestrator says nothing else reads it
            telemetry.send(self.rt, tp, Telemetry(
                seq=tp.next_seq(), robot=self.id, status=res.status,
                u=(float(u[0]), float(u[1])),
                u_nominal=(float(u_nom[0]), float(u_nom[1])),
                slack=float(res.slack),
                h={k2: [float(x) for x in v2] for k2, v2 in res.h.items()},
                solve_time_us=res.solve_time_s * 1e6,
                point=(plan.point[0], plan.point[1]), holding=plan.hold, **hdr,
            ))
        self.rt.mailbox.forget_before(k - 2)

    # -- main loop ------------------------------------------------------------------------
    def run(self) -> None:
        last_tick = -1
        mb = self.rt.mailbox
        self.outbox.open(self.strategy.schedule)
        while not self.rt.stopping:
            events = mb.wait_event(0.5, abort=lambda: self.rt.stopping)
            poses: list[PoseEvent] = [
                e for e in events if isinstance(e, tuple) and isinstance(e[0], Pose | PoseMissed)
            ]
            fresh = [e for e in poses if e[0].tick > last_tick]
            if not fresh:
                continue
            # lockstep: the plant waits for us, so there is exactly one new tick; realtime:
            # act on the newest pose only, stale ones are worthless.
            # (after a freeze, SIGSTOP then SIGCONT, lockstep too: catch up on the newest)
            todo: Sequence[PoseEvent] = fresh[-1:]
            for ev, t_recv in todo:
                if ev.tick <= last_tick or self.rt.stopping:
                    continue
                self.handle(ev, t_recv)
                last_tick = ev.tick

    def handle(self, ev: Pose | PoseMissed, t_recv: float) -> None:
        """Act on one pose event of the loop: tick ev.tick, with the pose, or with the
        newest pose held when the tick's pose was lost (its stamp tells its age)."""
        # delayed messages due by this tick's simulated time reach the mailbox first
        self.rt.node.release_due(ev.tick * self.dt)
        pose = self.poses.newest_as(ev.tick) if isinstance(ev, PoseMissed) else ev
        self.step(pose, t_recv)

    def metrics(self) -> RobotMetrics:
        s = self.stats
        return RobotMetrics(
            samples={"qp_solve_us": s.solve_us, "control_latency_ms": s.latency_ms},
            counters={
                "qp_solves": s.solves, "qp_relaxed": s.relaxed, "qp_stopped": s.stopped,
                "ticks": s.ticks, "deadlock_nudges": s.nudges, "hold_ticks": s.held,
                **{f"qp_relaxed_{fam}": n for fam, n in s.relaxed_by_family.items()},
            },
            extra={"max_slack": s.max_slack, "max_slack_by_family": s.max_slack_by_family,
                   "leader": self.lead.is_leader,
                   "trust": {**self.peers.ages.summary(),
                             "max_age_limit_s": self.peers.limits.max_age_s},
                   "leader_changes": self.lead.changes,
                   "group": self.group.id, "dissemination": self.lead.path},
        )
