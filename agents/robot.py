"""The control loop of one robot (docs/DESIGN.md), moving messages through its ports.

A tick (`Robot.step`): gather the inputs (State out, the other groups' ellipses and the
dissemination, consensus rounds, neighbours' points, the trust decision), plan the tick with
`plan_tick` (agents/tick.py, pure: nominal input along the group's route, deadlock nudge,
safety filter, unicycle map, limits), then publish the command and telemetry. Collaborators:
`RobotPorts` and `PoseInbox` (publishers, subscriptions, State), `PeerWatch` (liveliness,
waits, data ages, trust), `ConsensusState`, `Leadership` (LeaderRole and re-election)."""

from __future__ import annotations

import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from agents.cbf import QPWorkspace
from agents.consensus_state import ConsensusState, dissemination_references
from agents.leadership import Leadership
from agents.params import EllipseSpec, RobotParams
from agents.peers import PeerWatch
from agents.ports import (
    DIS_SLOT,
    PoseEvent,
    PoseInbox,
    PoseMissed,
    PublisherPort,
    RobotPorts,
    RuntimePort,
    ap_slot,
    cons_slot,
    ell_slot,
    state_slot,
)
from agents.tick import (
    Motion,
    Rate,
    SolveResult,
    TickInputs,
    TickPlan,
    next_motion,
    plan_tick,
)
from agents.trust import POSE, ellipse_source, enlarge_ellipse, neighbour_source
from fleet.geometry import lookahead_point
from fleet.net import Slot
from fleet.scenario import Scenario
from fleet.wire.keys import Category
from fleet.wire.messages import (
    AllPairsState,
    Command,
    Consensus,
    Dissemination,
    Ellipse,
    EllipseState,
    Header,
    Pose,
    State,
    Telemetry,
)
from leader.role import unpack

FloatArray = NDArray[np.float64]
# With shared rows a robot holds while a neighbour's newest State is older than this many
# control ticks (a link down rather than a lost message).
OUTAGE_TICKS = 3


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
    (or driven tick by tick with `step`, as the unit tests do through fleet.testing)."""

    def __init__(self, rt: RuntimePort, scenario: Scenario, robot_id: str) -> None:
        self.rt = rt
        self.sc = scenario
        self.id = robot_id
        self.params = RobotParams.from_scenario(scenario, robot_id)
        self.group = self.params.group
        self.lockstep = rt.config.mode == "lockstep"
        self.dt = self.params.dt
        self.ports = RobotPorts(rt, self.params)
        self.poses = PoseInbox(rt, self.params, self.ports)
        self.peers = PeerWatch(rt, self.params, self.ports.neighbour_checks)
        self.lead = Leadership(self.params)
        self.cons = ConsensusState()
        self.qp = QPWorkspace()
        self.stats = Stats()
        self.motion = Motion()
        self.known: dict[str, EllipseState] = {}
        self.poses.carry_consensus = self._carries_consensus()
        # the mailbox slots of the neighbours' States and Consensus, in prm.neigh order
        self._state_slots: dict[Hashable, str] = {state_slot(n): n for n in self.params.neigh_ids}
        self._cons_slots: dict[Hashable, str] = {cons_slot(n): n for n in self.params.neigh_ids}
        self._ell_slots = {g.id: ell_slot(g.id) for g in self.params.others}
        self._ap_prev: dict[Hashable, tuple[float, tuple[float, float]]] = {}
        self._now_s = 0.0  # simulated time of the tick being processed [s]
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
        self.poses.close()

    @property
    def is_leader(self) -> bool:
        return self.lead.is_leader

    # -- helpers of a tick ----------------------------------------------------------------
    def _wait(self, slots: dict[Hashable, str], tick: int, rnd: int, deadline: float,
              cat: Category) -> list[Hashable]:
        return self.peers.wait(slots, tick, rnd, deadline, cat, self._now_s)

    def _deadline(self) -> float:
        if self.lockstep:
            return time.monotonic() + self.rt.config.lockstep_timeout_s
        # realtime: at most half a control period of wall time for all waits of a tick
        return time.monotonic() + 0.5 * self.dt / self.rt.config.rate_factor

    def _supervise(self, k: int, now: float) -> None:
        """Re-elect leaders when the set of dead robots changed (docs/FAILURES.md)."""
        if self.lead.update(self.peers.dead_now(), k, now, self.known.values()):
            self.ports.lead_subscriptions()
        for g in self.params.others:
            if self.lead.leaders.get(g.id) is None:
                # every robot of g is dead, hence braked by the plant: its last ellipse stays
                # valid (a margin of one control period of motion)
                self.peers.ages.seen(ellipse_source(g.id),
                                     now - self.peers.limits.expected_ellipse_age_s - self.dt)

    def _leader_knowledge(self, k: int, hdr: Header, deadline: float) -> None:
        """Leader: the other leaders' ellipses of tick k-1, then the direct dissemination."""
        role, prm, lead = self.lead.role, self.params, self.lead
        if role is None:
            return
        if k >= 1 and prm.others:
            ell = self._ell_slots
            slots: dict[Hashable, str] = {
                ell[g.id]: str(lead.leaders[g.id]) for g in prm.others
                if lead.settled(g.id, k) and lead.settled(prm.group.id, k)
            }
            self._wait(slots, k - 1, 0, deadline, Category.ELLIPSE)
            for g in prm.others:
                m = self.ports.read(ell[g.id], k - 1)
                if m is not None:
                    role.receive(m.ellipse, m.tick)
        self.known = dict(role.known)
        for ke in self.known.values():
            self.peers.ages.seen(ellipse_source(ke.group),
                                 ke.stamp if ke.stamp is not None else 0.0)
        dp = self.ports.dis
        if dp is not None and lead.path == "direct":
            dp.put(Dissemination(seq=dp.next_seq(), group=prm.group.id,
                                 ellipses=list(self.known.values()), **hdr))

    def _member_knowledge(self, k: int, deadline: float) -> None:
        """Member on the direct path: the leader's dissemination of this tick."""
        gid = self.group.id
        if self.lead.settled(gid, k):
            self._wait({DIS_SLOT: str(self.lead.leaders[gid])}, k, 0, deadline,
                       Category.DISSEMINATION)
        m = self.ports.read(DIS_SLOT, k)
        if m is not None:
            self.known = {es.group: es for es in m.ellipses}
            for es in m.ellipses:
                self.peers.ages.seen(ellipse_source(es.group),
                                     es.stamp if es.stamp is not None else m.stamp)

    def _carries_consensus(self) -> bool:
        """Whether this tick's State carries its round-0 consensus: whenever that round's
        values are known before any wait of the tick, i.e. unless they include the
        dissemination references of the consensus path, which the leader learns during
        the tick (measured: one Consensus per neighbour and tick less cuts a robot's CPU
        per tick; BENCHMARKS.md "Robot tick")."""
        prm = self.params
        return (prm.needs_consensus and bool(prm.neigh_ids) and prm.rounds >= 1
                and not (self.lead.path == "consensus" and bool(prm.others)))

    def _consensus(self, k: int, p: FloatArray, hdr: Header, deadline: float,
                   pose: Pose | None = None) -> FloatArray:
        """Dynamic average consensus of the centroid (and, on the consensus dissemination
        path, of the other groups' packed ellipses): reference step, then R rounds. With
        `pose`, round 0 goes out in the tick's State for that pose (unless it went
        already)."""
        prm = self.params
        r_z: dict[str, FloatArray] = {}
        if self.lead.path == "consensus" and not prm.all_pairs:
            r_z = dissemination_references([g.id for g in prm.others], self.known,
                                           self.lead.is_leader, prm.n_k)
        x_c = self.cons.start_tick(p, r_z, self.peers.take_reset())
        if not prm.neigh_ids or not prm.needs_consensus:
            return x_c
        cp = self.ports.cons
        slots = self._cons_slots
        for rnd in range(prm.rounds):
            centroid, zeta = self.cons.message_fields()
            if not (rnd == 0 and pose is not None
                    and self.poses.publish_state(pose, centroid, zeta, p)):
                cp.put(Consensus(seq=cp.next_seq(), robot=self.id, round=rnd,
                                 centroid=centroid, zeta=zeta, **hdr))
            self._wait(slots, k, rnd, deadline, Category.CONSENSUS)
            heard = [(self.ports.read(cast("Slot[Consensus]", slot), k, rnd),
                      nid in self.peers.dead) for slot, nid in slots.items()]
            xs_c, xs_z = self.cons.neighbour_values(heard)
            x_c = self.cons.mix(xs_c, xs_z, prm.weights)
        return x_c

    def _disseminated(self) -> None:
        """Member on the consensus path: the other groups' ellipses from the estimates."""
        self.known = {}
        for g in self.params.others:
            e = unpack(g.id, self.cons.x_z[g.id], float(g.ellipse.a or 0),
                       float(g.ellipse.b or 0))
            if e is not None:
                self.known[g.id] = e
                self.peers.ages.seen(ellipse_source(g.id), e.stamp or 0.0)

    def _neighbour_points(self, k: int, deadline: float) -> tuple[
            list[tuple[FloatArray, float]], list[tuple[float, float]], bool, bool]:
        """(point (2,) [m], desired distance [m]) and reported velocity (2,) [m/s] of every
        neighbour heard from (its newest State up to tick k); fresh: every neighbour's
        State of tick k arrived; outage: some neighbour's newest State is more than
        OUTAGE_TICKS old (or none arrived)."""
        neighbours: list[tuple[FloatArray, float]] = []
        vels: list[tuple[float, float]] = []
        fresh, outage = True, False
        prm = self.params
        if prm.neigh_ids:
            slots = self._state_slots
            self._wait(slots, k, 0, deadline, Category.STATE)
            for (slot, nid), (_, dist) in zip(slots.items(), prm.neigh, strict=True):
                m = self.ports.read(cast("Slot[State]", slot), k)
                if m is not None:
                    neighbours.append((np.asarray(m.point), dist))
                    # an older State (this tick's is missing) stands for a neighbour that
                    # stands still: its old velocity, extrapolated tick after tick, moved
                    # the row with a phantom neighbour (an edge down for 5 s broke the band
                    # by 0.15 m on paper_s1, measured)
                    vels.append(m.velocity if m.tick == k else (0.0, 0.0))
                    self.peers.ages.seen(neighbour_source(nid), m.stamp)
                fresh = fresh and m is not None and m.tick == k
                outage = outage or m is None or m.tick < k - OUTAGE_TICKS
        return neighbours, vels, fresh, outage

    def _inter_group(self, k: int, deadline: float) -> tuple[list[EllipseSpec], list[Rate]]:
        """The other groups as ellipses (leader scheme) or every other robot as a circle
        (all_pairs baseline), with their rates for the `moving` rule."""
        ellipses: list[EllipseSpec] = []
        rates: list[Rate] = []
        if self.params.all_pairs:
            aps = [ap_slot(r.id) for g in self.params.others for r in g.robots]
            slots: dict[Hashable, str] = {s: s.source for s in aps}
            if slots:
                self._wait(slots, k, 0, deadline, Category.ALL_PAIRS)
            rad = self.params.robot_avoid_radius_m  # grown to keep bodies clear
            for slot in aps:
                m = self.ports.read(slot, k)
                if m is None:
                    continue
                ellipses.append(((m.point[0], m.point[1]), rad, rad, 0.0))
                rates.append(self._point_rate(slot, m))
            return ellipses, rates
        for e in self.known.values():
            # aged ellipses grown by speed bound x excess age (agents/trust.py)
            ellipses.append(enlarge_ellipse(
                e.centre, e.a, e.b, e.theta,
                self.peers.margins.get(e.group, 0.0) + self.params.ellipse_margin_m))
            rates.append((e.centre_velocity, e.theta_rate))
        return ellipses, rates

    def _point_rate(self, slot: Hashable, m: AllPairsState) -> Rate:
        """Velocity of another robot's point from its last two states (baseline `moving`)."""
        prev = self._ap_prev.get(slot)
        self._ap_prev[slot] = (m.stamp, m.point)
        if prev is None or m.stamp <= prev[0]:
            return ((0.0, 0.0), 0.0)
        dt = m.stamp - prev[0]
        return (((m.point[0] - prev[1][0]) / dt, (m.point[1] - prev[1][1]) / dt), 0.0)

    # -- one control tick -----------------------------------------------------------------
    def gather(self, pose: Pose) -> TickInputs:
        """Steps 1-5 of a tick: State out, inter-group knowledge (ellipses of tick k-1,
        dissemination), consensus, neighbours' points, the leader's own ellipse, trust."""
        k, t = pose.tick, pose.stamp
        now = k * self.dt
        self.peers.ages.seen(POSE, t)
        self._supervise(k, now)
        deadline = self._deadline()
        p = lookahead_point((pose.x, pose.y, pose.phi), self.sc.robot.lookahead_m)
        hdr = Header(stamp=t, tick=k, sender=self.rt.name)
        prm, lead = self.params, self.lead
        carry = self._carries_consensus()
        if not carry:
            self.poses.publish_state(pose)  # no-op when the pose callback already sent it
        if lead.role is not None:
            self._leader_knowledge(k, hdr, deadline)
        elif lead.path == "direct" and prm.others and not prm.all_pairs:
            self._member_knowledge(k, deadline)
        centroid = self._consensus(k, p, hdr, deadline, pose if carry else None)
        # for the next tick: the dissemination path changes only in _supervise, above
        self.poses.carry_consensus = carry
        if lead.path == "consensus" and not lead.is_leader and not prm.all_pairs:
            self._disseminated()
        neighbours, vels, fresh, outage = self._neighbour_points(k, deadline)
        ep = self.ports.ell
        if lead.role is not None and ep is not None:
            own = lead.role.own_ellipse(t, p, centroid)
            ep.put(Ellipse(seq=ep.next_seq(), ellipse=own, **hdr))
        # trust policy (agents/trust.py): hold on stale data, enlarge aged ellipses
        decision = self.peers.trust(now)
        ellipses, rates = self._inter_group(k, deadline)
        # A neighbour's State of this tick missing (a link down, loss): this tick runs the
        # paper's rows and no circulation. The rest of the graph is rigid but flexes within
        # the band; moving on with the others' velocities and the group's w used that flex
        # (an edge down for 5 s broke paper_s1's band by 0.15 m, measured), the paper's
        # still neighbours do not.
        # A neighbour silent for longer (a link down): hold, so that the group waits for
        # the link instead of moving on round a formation that is not held together.
        return TickInputs(point=p, phi=pose.phi,
                          hold=decision.hold or (prm.shared_rows and outage),
                          neighbours=neighbours,
                          ellipses=ellipses, rates=rates,
                          centroid=centroid if fresh else None,
                          velocities=vels if fresh else None,
                          centres={g: e.centre for g, e in self.known.items()})

    def step(self, pose: Pose, t_recv: float) -> None:
        """One control tick for `pose` (received at perf_counter time t_recv [s]): gather
        the inputs, plan, publish the command (and telemetry)."""
        inputs = self.gather(pose)
        plan = plan_tick(self.params, inputs, self.motion, self.qp)
        self.publish(plan, Header(stamp=pose.stamp, tick=pose.tick, sender=self.rt.name),
                     t_recv)

    def publish(self, plan: TickPlan, hdr: Header, t_recv: float) -> None:
        """Command, bookkeeping and telemetry of a planned tick."""
        self.poses.velocity = plan.u_applied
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
        self.poses.state_open = True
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
        self._now_s = ev.tick * self.dt
        self.rt.node.release_due(self._now_s)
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
