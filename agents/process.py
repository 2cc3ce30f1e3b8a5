"""One robot as an OS process: the control loop of DESIGN.md, moving messages only.

Inputs (Zenoh): its own camera pose; its graph neighbours' state and consensus messages; its
group's dissemination (direct path); if leader, the other leaders' ellipses; the control
topic. Outputs: its state and consensus messages (to neighbours), its command (to the
plant), telemetry (to the recorder), and as leader its ellipse and dissemination.
The maths is in `agents.cbf`, `agents.control` and `leader.role`.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from agents.cbf import QPWorkspace, safe_input
from agents.consensus import apply_reference_increment, consensus_step, metropolis_weights
from agents.control import (
    deadlock_nudge,
    nominal_input,
    unicycle_from_point_velocity,
    update_still_timer,
)
from agents.trust import (
    POSE,
    DataAges,
    TrustLimits,
    decide,
    default_max_age,
    ellipse_source,
    enlarge_ellipse,
    neighbour_source,
    point_speed_bound,
    rigid_without,
)
from fleet.errors import FleetError
from fleet.geometry import lookahead_point
from fleet.net import Publisher
from fleet.runtime import ProcessConfig, ProcessRuntime, build_parser, config_from_args
from fleet.scenario import Scenario
from fleet.wire.keys import Category
from fleet.wire.messages import (
    AllPairsState,
    Command,
    Consensus,
    Dissemination,
    Ellipse,
    EllipseState,
    Message,
    Pose,
    State,
    Telemetry,
)
from leader.election import dissemination_path_after, elect_leader
from leader.role import PACK_LEN, LeaderRole, pack, unpack

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseMissed:
    """The camera pose of control tick `tick` (image time `stamp` [s]) was dropped or
    delayed by a fault: the robot still acts on that tick, with the newest pose it holds."""

    tick: int
    stamp: float


def scale_to_limits(v: float, omega: float, v_max: float, omega_max: float) -> tuple[float, float]:
    """Scale (v [m/s], omega [rad/s]) by one factor so |v| <= v_max and |omega| <= omega_max.

    Scaling both keeps the look-ahead point's velocity direction, so the scaled input is
    c * u with c in [0, 1]: a convex combination of the safe u and the always-safe 0, hence
    still satisfies every CBF row (clipping each separately would not)."""
    c = 1.0
    if abs(v) > v_max:
        c = min(c, v_max / abs(v))
    if abs(omega) > omega_max:
        c = min(c, omega_max / abs(omega))
    return v * c, omega * c


@dataclass
class _Stats:
    solve_us: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    solves: int = 0
    relaxed: int = 0
    stopped: int = 0
    ticks: int = 0
    max_slack: float = 0.0
    nudges: int = 0
    held: int = 0


class Robot:
    """The control loop of one robot. Built once, then `run()` until stopped."""

    def __init__(self, rt: ProcessRuntime, scenario: Scenario, robot_id: str) -> None:
        self.rt = rt
        self.sc = scenario
        self.id = robot_id
        self.group = scenario.group_of(robot_id)
        self.me = scenario.robot_by_id(robot_id)
        self.lockstep = rt.config.mode == "lockstep"
        ctl = scenario.controller
        self.all_pairs = ctl.inter_group == "all_pairs"
        self.neigh = self.group.neighbours(robot_id)  # [(id, desired distance)]
        self.neigh_ids = [n for n, _ in self.neigh]
        self.weights = (
            metropolis_weights(
                self.group.degree(robot_id), [self.group.degree(n) for n in self.neigh_ids]
            )
            if self.neigh_ids
            else np.zeros(0)
        )
        self.is_leader = (not self.all_pairs) and self.group.leader == robot_id
        self.path = self.group.dissemination_path(ctl)
        self.others = [g for g in scenario.groups if g.id != self.group.id]
        self.n_k = len(self.group.robots)
        self.rounds = max(
            ctl.consensus_rounds,
            ctl.dissemination_rounds if (self.path == "consensus" and not self.all_pairs) else 1,
        )
        # The centroid only serves the ellipse: with no other group to avoid (or in the
        # all_pairs baseline) there is nothing to estimate, so no consensus traffic.
        self.needs_consensus = bool(self.others) and not self.all_pairs
        self.qp = QPWorkspace()
        self.leader: LeaderRole | None = self._leader_role() if self.is_leader else None
        self.goal = np.asarray(self.me.goal, dtype=float)
        self.dt = 1.0 / scenario.rates.control_hz
        self.stats = _Stats()
        self.dead: set[str] = set()
        # newest camera pose received (by image stamp); the start pose until the first one
        x0, y0, phi0 = self.me.start
        self.last_pose = Pose(seq=0, stamp=0.0, tick=-1, sender="scenario", robot=robot_id,
                              x=x0, y=y0, phi=phi0)
        self._pose_lock = threading.Lock()
        self._state_tick = -1  # newest tick whose State was published (under _pose_lock)
        self._state_closed = False  # set before the final metrics: nothing sent after them
        # the pose callback publishes State only while the control loop runs: a restarted
        # process gets poses before its Control(start), and a State then would tell the
        # neighbours it is back before it acts (they would stop holding too early)
        self._state_open = False
        self._dead_version = 0
        self._dead_lock = threading.Lock()
        # failures (docs/FAILURES.md): data ages and the trust policy; peers not waited for
        # until they answer again; the current leader of every group and since which tick
        hz, lat = scenario.rates.control_hz, scenario.noise.latency_s
        rm = scenario.robot
        self.limits = TrustLimits(
            max_age_s=ctl.max_data_age_s if ctl.max_data_age_s is not None
            else default_max_age(hz, lat),
            expected_ellipse_age_s=lat + 1.0 / hz,
            speed_bound_m_s=point_speed_bound(rm.v_max, rm.omega_max, rm.lookahead_m, ctl.u_box),
        )
        sources = [POSE, *(neighbour_source(n) for n in self.neigh_ids)]
        if not self.all_pairs:
            sources += [ellipse_source(g.id) for g in self.others]
        self.ages = DataAges(sources)
        ell = rm.lookahead_m
        self._shape = np.array([[r.start[0] + ell * math.cos(r.start[2]),
                                 r.start[1] + ell * math.sin(r.start[2])]
                                for r in self.group.robots])
        self._margins: dict[str, float] = {}
        self._booked: tuple[dict[str, float], bool] | None = None
        self.unresponsive: set[str] = set()
        self._watched: set[str] = set()
        self._seen_dead: set[str] = set()
        self.leaders: dict[str, str | None] = {g.id: g.leader for g in scenario.groups}
        self._leader_since: dict[str, int] = {}
        self.leader_changes: list[dict[str, object]] = []
        self._reset_consensus = False
        self._leading_subs = False
        self.still_s = 0.0
        # consensus state: centroid (2,) and one packed vector per other group
        self.x_c: FloatArray | None = None
        self.r_c_prev: FloatArray | None = None
        self.x_z: dict[str, FloatArray] = {}
        self.r_z_prev: dict[str, FloatArray] = {}
        self.known: dict[str, EllipseState] = {}
        self.pubs: dict[str, Publisher] = {}
        self._ap_prev: dict[Hashable, tuple[float, tuple[float, float]]] = {}
        self._last_speed = 1.0
        self._now_s = 0.0  # simulated time of the tick being processed [s]
        # Telemetry only feeds observers (the recorder): decided once, at start, from whether
        # any subscriber matches (declarations reach us before Control(start), so the same
        # configuration always gives the same traffic).
        self.telemetry_on = True
        self.obstacles = [
            ((o.centre[0], o.centre[1]), float(o.radius or 0.0))
            for o in scenario.obstacles
            if o.shape == "circle"
        ]
        self.obstacle_ellipses = [
            ((o.centre[0], o.centre[1]), float(o.a or 0), float(o.b or 0), o.theta)
            for o in scenario.obstacles
            if o.shape == "ellipse"
        ]
        f = scenario.field
        self.field = (f.x[0], f.x[1], f.y[0], f.y[1]) if f.boundary_cbf else None
        g = scenario.gains
        self.power = {
            "formation": g.formation.power,
            "obstacle": g.obstacle.power,
            "group": (g.robot if self.all_pairs else g.group).power,
            "field": g.boundary.power,
        }

    # -- set-up ---------------------------------------------------------------------------
    def declare(self) -> list[Publisher]:
        """Declare every publisher and subscriber; returns the publishers that must match a
        subscriber before the robot is ready."""
        node, keys, gid, rid = self.rt.node, self.rt.keys, self.group.id, self.id
        mb = self.rt.mailbox
        self.pubs["state"] = node.publisher(keys.state(gid, rid), Category.STATE, f"group:{gid}")
        self.pubs["cons"] = node.publisher(
            keys.consensus(gid, rid), Category.CONSENSUS, f"group:{gid}"
        )
        self.pubs["cmd"] = node.publisher(keys.command(gid, rid), Category.COMMAND, "plant")
        self.pubs["tel"] = node.publisher(keys.telemetry(gid, rid), Category.TELEMETRY, "recorder")
        must_match = [self.pubs["cmd"]]
        if self.neigh_ids:
            must_match.append(self.pubs["state"])
            if self.needs_consensus:
                must_match.append(self.pubs["cons"])

        def on_pose(msg: Pose) -> None:
            t_recv = time.perf_counter()
            with self._pose_lock:
                if msg.stamp >= self.last_pose.stamp:
                    self.last_pose = msg
            # The neighbours wait for our state of this tick: publish it right here, in the
            # Zenoh callback thread, instead of after waking the control thread (one
            # context switch less on the lockstep critical path).
            if self._state_open:
                self._publish_state(msg)
            mb.push_event((msg, t_recv))

        def on_pose_lost(msg: Pose) -> None:
            # A pose dropped (or delayed) by a fault: the tick still happens, with older data.
            mb.push_event((PoseMissed(msg.tick, msg.stamp), time.perf_counter()))

        node.subscribe(keys.pose(gid, rid), Pose, Category.POSE, "camera", on_pose,
                       on_drop=on_pose_lost)
        for nid in self.neigh_ids:
            self._sub_slot(keys.state(gid, nid), State, Category.STATE, nid, ("state", nid))
            if self.needs_consensus:
                self._sub_slot(
                    keys.consensus(gid, nid), Consensus, Category.CONSENSUS, nid, ("cons", nid)
                )
        if self.all_pairs:
            self.pubs["ap"] = node.publisher(
                keys.all_pairs(gid, rid), Category.ALL_PAIRS, "other-groups"
            )
            if self.others:
                must_match.append(self.pubs["ap"])
            for og in self.others:
                for r in og.robots:
                    self._sub_slot(
                        keys.all_pairs(og.id, r.id), AllPairsState, Category.ALL_PAIRS, r.id,
                        ("ap", r.id),
                    )
                    self._watch(f"robot-{r.id}")
        elif self.others:
            # Every member can become its group's leader (docs/FAILURES.md): the group-level
            # publishers exist from the start (idle unless leading), so that a new leader's
            # first ellipse reaches subscribers that already exist on the same key.
            self.pubs["ell"] = node.publisher(keys.ellipse(gid), Category.ELLIPSE, "leaders")
            if self.path == "direct" and self.n_k > 1:
                self.pubs["dis"] = node.publisher(
                    keys.dissemination(gid), Category.DISSEMINATION, f"group:{gid}"
                )
            if self.is_leader:
                must_match.append(self.pubs["ell"])
                if "dis" in self.pubs:
                    must_match.append(self.pubs["dis"])
                self._lead_subscriptions()
            elif self.path == "direct":
                self._sub_slot(
                    keys.dissemination(gid), Dissemination, Category.DISSEMINATION,
                    f"leader:{gid}", ("dis",),
                )
            for og in self.others:
                for r in og.robots:
                    self._watch(f"robot-{r.id}")
        for r in self.group.robots:
            if r.id != rid:
                self._watch(f"robot-{r.id}")
        return must_match

    def _publish_state(self, pose: Pose) -> None:
        """Publish State (and, in the all_pairs baseline, AllPairsState) for pose.tick once:
        from the pose callback, or from the control thread when the pose of the tick was
        lost (then `pose` is the newest one held, re-ticked). Older ticks are never sent."""
        with self._pose_lock:
            k = pose.tick
            if k <= self._state_tick or self._state_closed:
                return
            self._state_tick = k
            p = lookahead_point((pose.x, pose.y, pose.phi), self.sc.robot.lookahead_m)
            hdr: dict[str, Any] = {"stamp": pose.stamp, "tick": k, "sender": self.rt.name}
            st = self.pubs["state"]
            st.put(State(seq=st.next_seq(), robot=self.id, point=(p[0], p[1]), **hdr))
            if self.all_pairs:
                ap = self.pubs["ap"]
                ap.put(AllPairsState(seq=ap.next_seq(), robot=self.id, group=self.group.id,
                                     point=(p[0], p[1]), **hdr))

    def close_states(self) -> None:
        """No State from the pose callback after this (waits for one in flight), so the
        final metrics count every message this robot sends."""
        with self._pose_lock:
            self._state_closed = True

    def _leader_role(self) -> LeaderRole:
        g = self.group
        return LeaderRole(
            g.id, float(self.me.theta_form or 0.0), float(g.ellipse.a or 0),
            float(g.ellipse.b or 0), rate_window=self.sc.controller.ellipse_rate_window,
        )

    def _lead_subscriptions(self) -> None:
        """Subscribe to the other leaders' ellipses (once: kept after stepping down)."""
        if self._leading_subs:
            return
        self._leading_subs = True
        for og in self.others:
            self._sub_slot(
                self.rt.keys.ellipse(og.id), Ellipse, Category.ELLIPSE, f"leader:{og.id}",
                ("ell", og.id),
            )

    def _sub_slot(
        self, key: str, model: type[Message], cat: Category, peer: str, slot: Hashable
    ) -> None:
        mb = self.rt.mailbox

        def on_msg(msg: Message) -> None:
            mb.put(slot, msg, getattr(msg, "round", 0))

        def on_drop(msg: Message) -> None:
            mb.settle(slot, msg.tick, getattr(msg, "round", 0))

        self.rt.node.subscribe(key, model, cat, peer, on_msg, on_drop=on_drop)

    def _watch(self, process: str) -> None:
        """Follow a peer's liveliness so lockstep waits never block on a dead process."""

        if process in self._watched:
            return
        self._watched.add(process)
        members = set(self.group.member_ids())

        def on_live(sample: zenoh.Sample) -> None:
            rid = str(sample.key_expr).rsplit("/", 1)[-1].removeprefix("robot-")
            with self._dead_lock:
                if sample.kind == zenoh.SampleKind.DELETE:
                    self.dead.add(rid)
                elif rid in self.dead:
                    # A restarted peer: not waited for until it answers a recent tick; its
                    # group starts a fresh consensus (its old estimates died with it).
                    self.dead.discard(rid)
                    self.unresponsive.add(rid)
                    if rid in members:
                        self._reset_consensus = True
                self._dead_version += 1
            self.rt.mailbox.notify()

        sub = self.rt.node.session.liveliness().declare_subscriber(
            self.rt.keys.alive(process), on_live
        )
        self.rt.node._entities.append(sub)

    # -- waits ----------------------------------------------------------------------------
    def _wait(
        self, slots: dict[Hashable, str], tick: int, rnd: int, deadline: float, cat: Category
    ) -> list[Hashable]:
        """Wait until each slot's message for (tick, rnd) is settled, its peer is dead, the
        deadline passes or the run stops. Counts and returns what is missing.

        realtime: the deadline is half a control period of wall time for the whole tick,
        then the robot acts on whatever has arrived. (Not waiting at all was tried: this
        tick's neighbour states and ellipses are then one to three ticks old, the trust
        policy holds often, and paper_s2 lost group separation on ground truth.)"""
        while True:
            v0 = self._dead_version
            with self._dead_lock:
                for s, peer in slots.items():
                    if peer in self.unresponsive:
                        m = self.rt.mailbox.latest(s)
                        if m is not None and m.tick >= tick - 2:
                            self.unresponsive.discard(peer)  # answering again: rejoins
                skip = self.dead | self.unresponsive
            live = [s for s, peer in slots.items() if peer not in skip]
            missing = self.rt.mailbox.wait_settled(
                live, tick, rnd, timeout_s=max(0.0, deadline - time.monotonic()),
                abort=lambda v0=v0: self._dead_version != v0 or self.rt.stopping,  # type: ignore[misc]
            )
            if missing and self._dead_version != v0 and not self.rt.stopping:
                continue
            for s in missing:
                self.rt.node.count_missing(cat, slots[s])
            if missing and self.lockstep and not self.rt.stopping:
                print(
                    f"{self.rt.name}: tick {tick} round {rnd}: no {cat} from "
                    f"{[slots[s] for s in missing]} within the lockstep timeout: not "
                    "waiting for them until they answer again",
                    file=sys.stderr,
                )
                with self._dead_lock:
                    self.unresponsive.update(slots[s] for s in missing)
            # Delayed messages due by now must count whatever their arrival order: a message
            # of tick k-1 can reach us after this tick's pose (Zenoh priorities let poses
            # overtake), but always before the same peer's tick-k message that settled this
            # wait, so releasing here, not only at the start of the tick, is deterministic.
            self.rt.node.release_due(self._now_s)
            return missing

    def _tolerable(self, ages: dict[str, float]) -> set[str]:
        """Formation neighbours whose stale data does not make us hold: each is alive and
        answering (a link outage, not a dead or frozen robot), our own pose is fresh, and
        the group graph without our stale edges is still rigid, so the other edges keep the
        shape (docs/FAILURES.md). Empty set: hold on any stale neighbour."""
        lim = self.limits.max_age_s + 1e-9
        stale = [n for n in self.neigh_ids if ages.get(neighbour_source(n), 0.0) > lim]
        if not stale or ages.get(POSE, 0.0) > lim:
            return set()
        with self._dead_lock:
            if any(n in self.dead or n in self.unresponsive for n in stale):
                return set()
        g = self.group
        if rigid_without(g.member_ids(), g.edge_list(), self._shape,
                         [(self.id, n) for n in stale]):
            return set(stale)
        return set()

    def _settled(self, group: str, k: int) -> bool:
        """False for the first ticks after `group`'s leader changed: the new leader's
        messages are not waited for yet (its subscriptions may be younger than them)."""
        return k >= self._leader_since.get(group, -(10**9)) + 3

    def _supervise(self, k: int, now: float) -> None:
        """Re-elect leaders when the set of dead robots changed (docs/FAILURES.md)."""
        with self._dead_lock:
            dead = set(self.dead)
        if dead != self._seen_dead and not self.all_pairs:
            self._seen_dead = dead
            for g in self.sc.groups:
                new = elect_leader(g, dead, self.sc.robot.lookahead_m)
                if new != self.leaders[g.id]:
                    self.leader_changes.append({"group": g.id, "from": self.leaders[g.id],
                                                "to": new, "tick": k, "sim_time_s": now})
                    self.leaders[g.id] = new
                    self._leader_since[g.id] = k
            mine = self.leaders[self.group.id] == self.id
            if mine and self.leader is None and self.others:
                self.leader = self._leader_role()
                for e in self.known.values():
                    self.leader.receive(e, -1)
                self._lead_subscriptions()
            elif not mine:
                self.leader = None
            self.is_leader = mine
            own = self.leaders[self.group.id]
            if own is not None and self.path != "consensus":
                self.path = dissemination_path_after(self.group, own, dead, self.sc.controller)
        for g in self.others:
            if self.leaders.get(g.id) is None:
                # every robot of g is dead, hence braked by the plant: its last ellipse stays
                # valid (a margin of one control period of motion)
                self.ages.seen(ellipse_source(g.id),
                               now - self.limits.expected_ellipse_age_s - self.dt)

    def _deadline(self) -> float:
        if self.lockstep:
            return time.monotonic() + self.rt.config.lockstep_timeout_s
        # realtime: at most half a control period of wall time for all waits of a tick
        return time.monotonic() + 0.5 * self.dt / self.rt.config.rate_factor

    # -- one control tick -----------------------------------------------------------------
    def step(self, pose: Pose, t_recv: float) -> None:
        k, t = pose.tick, pose.stamp
        now = k * self.dt
        self.ages.seen(POSE, t)
        self._supervise(k, now)
        mb = self.rt.mailbox
        deadline = self._deadline()
        p = lookahead_point((pose.x, pose.y, pose.phi), self.sc.robot.lookahead_m)
        hdr: dict[str, Any] = {"stamp": t, "tick": k, "sender": self.rt.name}
        self._publish_state(pose)  # no-op when the pose callback already sent it

        # 2-3: inter-group knowledge (ellipses of tick k-1) and dissemination
        if self.leader is not None:
            if k >= 1 and self.others:
                slots: dict[Hashable, str] = {
                    ("ell", g.id): str(self.leaders[g.id]) for g in self.others
                    if self._settled(g.id, k) and self._settled(self.group.id, k)
                }
                self._wait(slots, k - 1, 0, deadline, Category.ELLIPSE)
                for g in self.others:
                    m = mb.latest_at_most(("ell", g.id), k - 1)
                    if m is not None:
                        self.leader.receive(m.ellipse, m.tick)
            self.known = dict(self.leader.known)
            for ke in self.known.values():
                self.ages.seen(ellipse_source(ke.group),
                               ke.stamp if ke.stamp is not None else 0.0)
            if "dis" in self.pubs and self.path == "direct":
                dp = self.pubs["dis"]
                dp.put(Dissemination(seq=dp.next_seq(), group=self.group.id,
                                     ellipses=list(self.known.values()), **hdr))
        elif self.path == "direct" and self.others and not self.all_pairs:
            gid = self.group.id
            if self._settled(gid, k):
                self._wait({("dis",): str(self.leaders[gid])}, k, 0, deadline,
                           Category.DISSEMINATION)
            m = mb.latest_at_most(("dis",), k)
            if m is not None:
                self.known = {es.group: es for es in m.ellipses}
                for es in m.ellipses:
                    self.ages.seen(ellipse_source(es.group),
                                   es.stamp if es.stamp is not None else m.stamp)

        centroid = self._consensus(k, p, hdr, deadline)
        if self.path == "consensus" and not self.is_leader and not self.all_pairs:
            self.known = {}
            for g in self.others:
                e = unpack(g.id, self.x_z[g.id], float(g.ellipse.a or 0), float(g.ellipse.b or 0))
                if e is not None:
                    self.known[g.id] = e
                    self.ages.seen(ellipse_source(g.id), e.stamp or 0.0)

        # 4: neighbours' points
        neighbours: list[tuple[FloatArray, float]] = []
        if self.neigh_ids:
            self._wait({("state", n): n for n in self.neigh_ids}, k, 0, deadline,
                       Category.STATE)
            for nid, dist in self.neigh:
                m = mb.latest_at_most(("state", nid), k)
                if m is not None:
                    neighbours.append((np.asarray(m.point), dist))
                    self.ages.seen(neighbour_source(nid), m.stamp)

        # 5: own ellipse for the other leaders
        if self.leader is not None and "ell" in self.pubs:
            own = self.leader.own_ellipse(t, p, centroid)
            ep = self.pubs["ell"]
            ep.put(Ellipse(seq=ep.next_seq(), ellipse=own, **hdr))

        # trust policy (agents/trust.py): hold on stale data, enlarge aged ellipses
        ages_now = self.ages.ages(now)
        # a link outage inside a rigid graph: keep the stale neighbour's last point as a
        # tether instead of holding (docs/FAILURES.md, measured on the paper_s1 outage)
        for nid in self._tolerable(ages_now):
            del ages_now[neighbour_source(nid)]
        decision = decide(ages_now, self.limits)
        # book the previous tick now that this one happens (DataAges.record)
        if self._booked is not None:
            self.ages.record(*self._booked, self.dt)
        self._booked = (ages_now, decision.hold)
        self._margins = dict(decision.ellipse_margin_m)
        ellipses, rates = self._inter_group(k, deadline)

        # 6: nominal input, safety filter, unicycle map, command
        ctl = self.sc.controller
        u_nom = nominal_input(p, self.goal, ctl.kp, ctl.speed_limit)
        if ctl.deadlock_resolution:
            u_nom2 = deadlock_nudge(
                u_nom, p, self.goal, speed=self._last_speed, still_s=self.still_s,
                speed_threshold=ctl.deadlock_speed_m_s, time_threshold=ctl.deadlock_time_s,
                goal_tolerance=self.sc.goal_tolerance_m, speed_limit=ctl.speed_limit,
            )
            if not np.array_equal(u_nom2, u_nom):
                self.stats.nudges += 1
            u_nom = u_nom2
        gains = self.sc.gains
        hold = decision.hold
        # Holding aims at u = 0 (feasible inside the safe set under the static rule, and it
        # keeps a stale edge rigid: trust.py) but still goes through the filter: when an
        # approaching ellipse (the `moving` rule) or a boundary makes standing still unsafe,
        # the robot takes the smallest safe input instead of waiting to be run into.
        res = safe_input(
            p, np.zeros(2) if hold else u_nom,
            neighbours=neighbours,
            epsilon=self.group.epsilon,
            obstacles=self.obstacles,
            ellipses=ellipses,
            gamma_formation=gains.formation.gamma,
            gamma_obstacle=gains.obstacle.gamma,
            gamma_group=(gains.robot if self.all_pairs else gains.group).gamma,
            power=self.power,
            u_box=ctl.u_box,
            ellipse_rates=rates if ctl.group_avoidance == "moving" else None,
            obstacle_ellipses=self.obstacle_ellipses,
            field=self.field,
            gamma_field=gains.boundary.gamma,
            field_margin=self.sc.field.margin_m,
            solver=self.qp,
        )
        u = np.asarray(res.u)
        v, w = unicycle_from_point_velocity(u, pose.phi, self.sc.robot.lookahead_m)
        v, w = scale_to_limits(v, w, self.sc.robot.v_max, self.sc.robot.omega_max)
        cp = self.pubs["cmd"]
        cp.put(Command(seq=cp.next_seq(), robot=self.id, v=v, omega=w, **hdr))
        self.stats.latency_ms.append((time.perf_counter() - t_recv) * 1e3)
        self._account(res)
        if hold:
            self.stats.held += 1
        else:
            # holding is not a deadlock: the still timer only runs while the QP decides
            self._last_speed = float(math.hypot(u[0], u[1]))
            self.still_s = update_still_timer(self.still_s, self._last_speed, self.dt,
                                              ctl.deadlock_speed_m_s)
        tp = self.pubs["tel"]
        if not self.telemetry_on:
            mb.forget_before(k - 2)
            return
        tp.put(Telemetry(
            seq=tp.next_seq(), robot=self.id, status=res.status,
            u=(float(u[0]), float(u[1])),
            u_nominal=(float(u_nom[0]), float(u_nom[1])),
            slack=float(res.slack),
            h={k2: [float(x) for x in v2] for k2, v2 in res.h.items()},
            solve_time_us=res.solve_time_s * 1e6, point=(p[0], p[1]),
            holding=hold, **hdr,
        ))
        mb.forget_before(k - 2)

    def _account(self, res: object) -> None:
        s = self.stats
        s.ticks += 1
        s.solves += 1
        s.solve_us.append(float(res.solve_time_s) * 1e6)  # type: ignore[attr-defined]
        status = res.status  # type: ignore[attr-defined]
        if status == "relaxed":
            s.relaxed += 1
            s.max_slack = max(s.max_slack, float(res.slack))  # type: ignore[attr-defined]
        elif status == "stopped":
            s.stopped += 1

    def _consensus(self, k: int, p: FloatArray, hdr: dict[str, object], deadline: float
                   ) -> FloatArray:
        """Dynamic average consensus of the centroid (and, on the consensus dissemination
        path, of the other groups' packed ellipses): reference step, then R rounds."""
        dissem = self.path == "consensus" and not self.all_pairs
        r_z: dict[str, FloatArray] = {}
        if dissem:
            for g in self.others:
                e = self.known.get(g.id) if self.is_leader else None
                r_z[g.id] = pack(e, float(self.n_k)) if e is not None else np.zeros(PACK_LEN)
        if self.x_c is None or self.r_c_prev is None or self._reset_consensus:
            # start, or a group member restarted: everybody starts afresh (x = reference),
            # which restores the sum invariant of dynamic average consensus
            self._reset_consensus = False
            self.x_c = p.copy()
            self.x_z = {gid: r.copy() for gid, r in r_z.items()}
        else:
            self.x_c = apply_reference_increment(self.x_c, p, self.r_c_prev)
            self.x_z = {
                gid: apply_reference_increment(self.x_z[gid], r, self.r_z_prev[gid])
                if gid in self.x_z and gid in self.r_z_prev else r.copy()
                for gid, r in r_z.items()
            }
        self.r_c_prev, self.r_z_prev = p.copy(), r_z
        if not self.neigh_ids or not self.needs_consensus:
            return self.x_c
        mb = self.rt.mailbox
        cp = self.pubs["cons"]
        for rnd in range(self.rounds):
            cp.put(Consensus(
                seq=cp.next_seq(), robot=self.id, round=rnd,
                centroid=(float(self.x_c[0]), float(self.x_c[1])),
                zeta={gid: [float(x) for x in v] for gid, v in self.x_z.items()},
                **hdr,  # type: ignore[arg-type]
            ))
            self._wait({("cons", n): n for n in self.neigh_ids}, k, rnd, deadline,
                       Category.CONSENSUS)
            xs_c: list[FloatArray] = []
            xs_z: dict[str, list[FloatArray]] = {gid: [] for gid in self.x_z}
            for nid in self.neigh_ids:
                m = mb.latest_at_most(("cons", nid), k, rnd)
                if m is None:  # nothing ever heard: treat as agreeing with us
                    xs_c.append(self.x_c)
                    for gid in xs_z:
                        xs_z[gid].append(self.x_z[gid])
                    continue
                xs_c.append(np.asarray(m.centroid))
                # A dead neighbour's frozen ellipse estimates would act as a stubborn agent
                # and pull everyone to a stale ellipse: count it as agreeing with us. (Its
                # frozen centroid is kept: it is where the braked robot's share still is.)
                gone = nid in self.dead
                for gid in xs_z:
                    xs_z[gid].append(self.x_z[gid] if gone
                                     else np.asarray(m.zeta.get(gid, self.x_z[gid])))
            self.x_c = consensus_step(self.x_c, xs_c, self.weights)
            self.x_z = {gid: consensus_step(self.x_z[gid], xs_z[gid], self.weights)
                        for gid in self.x_z}
        return self.x_c

    def _inter_group(self, k: int, deadline: float
                     ) -> tuple[list[tuple[tuple[float, float], float, float, float]],
                                list[tuple[tuple[float, float], float]]]:
        """The other groups as ellipses (leader scheme) or every other robot as a circle
        (all_pairs baseline), with their rates for the `moving` rule."""
        ellipses: list[tuple[tuple[float, float], float, float, float]] = []
        rates: list[tuple[tuple[float, float], float]] = []
        if self.all_pairs:
            slots: dict[Hashable, str] = {
                ("ap", r.id): r.id for g in self.others for r in g.robots
            }
            if slots:
                self._wait(slots, k, 0, deadline, Category.ALL_PAIRS)
            rad = self.sc.controller.robot_avoid_radius_m
            for slot in slots:
                m = self.rt.mailbox.latest_at_most(slot, k)
                if m is None:
                    continue
                ellipses.append(((m.point[0], m.point[1]), rad, rad, 0.0))
                rates.append(self._point_rate(slot, m))
            return ellipses, rates
        for e in self.known.values():
            # aged ellipses grown by speed bound x excess age (agents/trust.py)
            ellipses.append(enlarge_ellipse(e.centre, e.a, e.b, e.theta,
                                            self._margins.get(e.group, 0.0)))
            rates.append((e.centre_velocity, e.theta_rate))
        return ellipses, rates

    def _point_rate(self, slot: Hashable, m: AllPairsState) -> tuple[tuple[float, float], float]:
        """Velocity of another robot's point from its last two states (baseline `moving`)."""
        prev = self._ap_prev.get(slot)
        self._ap_prev[slot] = (m.stamp, m.point)
        if prev is None or m.stamp <= prev[0]:
            return ((0.0, 0.0), 0.0)
        dt = m.stamp - prev[0]
        return (((m.point[0] - prev[1][0]) / dt, (m.point[1] - prev[1][1]) / dt), 0.0)

    # -- main loop ------------------------------------------------------------------------
    def run(self) -> None:
        last_tick = -1
        mb = self.rt.mailbox
        self._state_open = True
        while not self.rt.stopping:
            events = mb.wait_event(0.5, abort=lambda: self.rt.stopping)
            poses = [e for e in events
                     if isinstance(e, tuple) and isinstance(e[0], Pose | PoseMissed)]
            fresh = [e for e in poses if e[0].tick > last_tick]
            if not fresh:
                continue
            # lockstep: the plant waits for us, so there is exactly one new tick; realtime:
            # act on the newest pose only, stale ones are worthless.
            # (after a freeze, SIGSTOP then SIGCONT, lockstep too: catch up on the newest)
            todo: Sequence[tuple[Pose | PoseMissed, float]] = fresh[-1:]
            for ev, t_recv in todo:
                if ev.tick <= last_tick or self.rt.stopping:
                    continue
                # delayed messages due by this tick's simulated time reach the mailbox first
                self._now_s = ev.tick * self.dt
                self.rt.node.release_due(self._now_s)
                if isinstance(ev, PoseMissed):
                    # no fresh pose for this tick: act on the newest one held (its stamp
                    # tells its age)
                    with self._pose_lock:
                        pose = self.last_pose.model_copy(update={"tick": ev.tick})
                else:
                    pose = ev
                self.step(pose, t_recv)
                last_tick = ev.tick

    def metrics(self) -> dict[str, object]:
        s = self.stats
        return {
            "samples": {"qp_solve_us": s.solve_us, "control_latency_ms": s.latency_ms},
            "counters": {
                "qp_solves": s.solves, "qp_relaxed": s.relaxed, "qp_stopped": s.stopped,
                "ticks": s.ticks, "deadlock_nudges": s.nudges, "hold_ticks": s.held,
            },
            "extra": {"max_slack": s.max_slack, "leader": self.is_leader,
                      "trust": {**self.ages.summary(), "max_age_limit_s": self.limits.max_age_s},
                      "leader_changes": self.leader_changes,
                      "group": self.group.id, "dissemination": self.path},
        }


def main(config: ProcessConfig) -> int:
    """Run one robot until Control(stop) or a signal. Returns 0, or 2 on bad input."""
    if config.ident is None:
        print("robot: --id is required", file=sys.stderr)
        return 2
    try:
        scenario = config.load_scenario()
        scenario.robot_by_id(config.ident)
    except FleetError as exc:
        print(f"robot-{config.ident}: {exc}", file=sys.stderr)
        return exc.exit_code
    with ProcessRuntime(config, role="robot") as rt:
        rt.install_faults(scenario)
        robot = Robot(rt, scenario, config.ident)
        must_match = robot.declare()
        unmatched = rt.ready(must_match, timeout_s=10.0)
        if unmatched:
            print(f"{rt.name}: no subscriber yet for {[p.key for p in unmatched]}",
                  file=sys.stderr)
        rt.wait_start()
        robot.telemetry_on = robot.pubs["tel"].has_subscribers()
        try:
            robot.run()
        finally:
            robot.close_states()
            m = robot.metrics()
            rt.publish_metrics(samples=m["samples"], counters=m["counters"],  # type: ignore[arg-type]
                               extra=m["extra"])  # type: ignore[arg-type]
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    args = build_parser("agents", with_ident=True).parse_args(argv)
    return main(config_from_args(args))
