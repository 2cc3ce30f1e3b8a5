"""Peer watch of one robot: who is dead (liveliness) or unresponsive (timed out), the
lockstep / realtime waits of a tick, and the data ages with the trust policy of
`agents/trust.py` (docs/FAILURES.md)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Hashable, Iterable
from typing import Any

import zenoh

from agents.params import RobotParams
from agents.ports import RuntimePort
from agents.trust import (
    POSE,
    DataAges,
    TrustDecision,
    decide,
    ellipse_source,
    neighbour_source,
    rigid_without,
)
from fleet.wire.checks import WireCheck
from fleet.wire.keys import Category

# A neighbour's link that delivered this many rejected messages within the last
# REJECT_WINDOW_S of simulated time is stale for the trust policy, whatever good messages
# it also delivers: the robot holds as for a lost neighbour (docs/FAILURES.md). One bad
# message now and then is only dropped.
REJECTS_STALE = 3
REJECT_WINDOW_S = 2.0
# every robot's liveliness token (`fleet.net.acl.robot_process` names them robot-<id>)
ROBOT_TOKENS = "robot-$*"


def liveliness_robot(sample: Any) -> tuple[str, bool]:
    """(robot id, alive) of a liveliness sample on `.../alive/robot-<id>`."""
    rid = str(sample.key_expr).rsplit("/", 1)[-1].removeprefix("robot-")
    return rid, sample.kind != zenoh.SampleKind.DELETE


class PeerWatch:
    """Liveliness and responsiveness of the peers, and the ages of the robot's data.

    `dead`: robots whose liveliness token is gone; `unresponsive`: robots that missed a
    lockstep timeout or restarted, not waited for until they answer a recent tick again.
    Both change in Zenoh threads (under a lock); `version` counts the changes so that a
    wait can restart when one happens."""

    def __init__(self, rt: RuntimePort, params: RobotParams,
                 links: dict[str, list[WireCheck[Any]]] | None = None) -> None:
        self.rt = rt
        self.params = params
        # neighbour id -> the checks of its links (filled when the ports are declared)
        self.links = links if links is not None else {}
        self.lockstep = rt.config.mode == "lockstep"
        self.dead: set[str] = set()
        self.unresponsive: set[str] = set()
        self.version = 0
        self.reset_consensus = False  # a group member restarted: consensus starts afresh
        self._lock = threading.Lock()
        self._watched: set[str] = set()
        self._members = set(params.group.member_ids())
        self.limits = params.limits
        sources = [POSE, *(neighbour_source(n) for n in params.neigh_ids)]
        if not params.all_pairs and params.area is None:
            # (under "area" the ellipse sources change tick by tick: `trust(now, ellipses)`)
            sources += [ellipse_source(g.id) for g in params.others]
        self.ages = DataAges(sources)
        self.margins: dict[str, float] = {}
        self.rejecting: set[str] = set()  # neighbours stale for their rejects (this tick)
        self._booked: tuple[dict[str, float], bool] | None = None

    # -- liveliness -----------------------------------------------------------------------
    def watch(self, process: str) -> None:
        """Follow a peer's liveliness so lockstep waits never block on a dead process.

        One liveliness subscriber for every robot (`.../alive/robot-$*`, declared on the
        first call) whose callback keeps the watched ones: one declaration per robot
        instead of one per watched peer (15 872 at 32x4 before issue 24)."""
        first = not self._watched
        self._watched.add(process)
        if not first:
            return

        def on_live(sample: Any) -> None:
            if str(sample.key_expr).rsplit("/", 1)[-1] in self._watched:
                self.liveliness(*liveliness_robot(sample))

        self.rt.node.watch_liveliness(self.rt.keys.alive(ROBOT_TOKENS), on_live)

    def liveliness(self, rid: str, alive: bool) -> None:
        """Robot `rid`'s liveliness token appeared (alive) or went away."""
        with self._lock:
            if not alive:
                self.dead.add(rid)
            elif rid in self.dead:
                # A restarted peer: not waited for until it answers a recent tick; its
                # group starts a fresh consensus (its old estimates died with it).
                self.dead.discard(rid)
                self.unresponsive.add(rid)
                if rid in self._members:
                    self.reset_consensus = True
            self.version += 1
        self.rt.mailbox.notify()

    def dead_now(self) -> set[str]:
        with self._lock:
            return set(self.dead)

    def take_reset(self) -> bool:
        """Whether a group member restarted since the last call."""
        reset, self.reset_consensus = self.reset_consensus, False
        return reset

    # -- waits ----------------------------------------------------------------------------
    def wait(self, slots: dict[Hashable, str], tick: int, rnd: int, deadline: float,
             cat: Category, now_s: float) -> list[Hashable]:
        """Wait until each slot's message for (tick, rnd) is settled, its peer (the slot's
        value) is dead, the deadline (monotonic [s]) passes or the run stops. Counts and
        returns what is missing; then releases delayed messages due by `now_s` [s].

        realtime: the deadline is half a control period of wall time for the whole tick,
        then the robot acts on whatever has arrived. (Not waiting at all was tried: this
        tick's neighbour states and ellipses are then one to three ticks old, the trust
        policy holds often, and paper_s2 lost group separation on ground truth.)"""
        rt = self.rt
        while True:
            v0 = self.version

            def abort(v0: int = v0) -> bool:
                return self.version != v0 or rt.stopping

            live = self._live_slots(slots, tick)
            missing = rt.mailbox.wait_settled(
                live, tick, rnd, timeout_s=max(0.0, deadline - time.monotonic()), abort=abort,
            )
            if missing and self.version != v0 and not rt.stopping:
                continue
            for s in missing:
                rt.node.count_missing(cat, slots[s])
            if missing and self.lockstep and not rt.stopping:
                print(
                    f"{rt.name}: tick {tick} round {rnd}: no {cat} from "
                    f"{[slots[s] for s in missing]} within the lockstep timeout: not "
                    "waiting for them until they answer again",
                    file=sys.stderr,
                )
                with self._lock:
                    self.unresponsive.update(slots[s] for s in missing)
            # Delayed messages due by now must count whatever their arrival order: a message
            # of tick k-1 can reach us after this tick's pose (Zenoh priorities let poses
            # overtake), but always before the same peer's tick-k message that settled this
            # wait, so releasing here, not only at the start of the tick, is deterministic.
            rt.node.release_due(now_s)
            return missing

    def _live_slots(self, slots: dict[Hashable, str], tick: int) -> list[Hashable]:
        """The slots worth waiting for: peers neither dead nor unresponsive (an
        unresponsive peer whose newest message is at most two ticks old rejoins)."""
        with self._lock:
            for s, peer in slots.items():
                if peer in self.unresponsive:
                    m = self.rt.mailbox.latest(s)
                    if m is not None and m.tick >= tick - 2:
                        self.unresponsive.discard(peer)  # answering again: rejoins
            skip = self.dead | self.unresponsive
        return [s for s, peer in slots.items() if peer not in skip]

    # -- trust ----------------------------------------------------------------------------
    def tolerable(self, ages: dict[str, float]) -> set[str]:
        """Formation neighbours whose stale data does not make us hold: each is alive and
        answering (a link outage, not a dead or frozen robot), our own pose is fresh, and
        the group graph without our stale edges is still rigid, so the other edges keep the
        shape (docs/FAILURES.md). Empty set: hold on any stale neighbour."""
        prm = self.params
        lim = self.limits.max_age_s + 1e-9
        stale = [n for n in prm.neigh_ids if ages.get(neighbour_source(n), 0.0) > lim]
        if not stale or ages.get(POSE, 0.0) > lim:
            return set()
        if any(n in self.rejecting for n in stale):
            return set()
        with self._lock:
            if any(n in self.dead or n in self.unresponsive for n in stale):
                return set()
        g = prm.group
        if rigid_without(g.member_ids(), g.edge_list(), prm.shape,
                         [(prm.id, n) for n in stale]):
            return set(stale)
        return set()

    def _rejecting(self, now: float) -> set[str]:
        """Neighbours whose links keep delivering rejected messages (REJECTS_STALE within
        REJECT_WINDOW_S before simulated time `now` [s])."""
        dt = self.params.dt
        tick, window = round(now / dt), round(REJECT_WINDOW_S / dt)
        return {n for n, checks in self.links.items()
                if sum(c.recent_rejects(tick, window) for c in checks) >= REJECTS_STALE}

    def trust(self, now: float, ellipses: Iterable[str] | None = None) -> TrustDecision:
        """The trust decision of the tick at simulated time `now` [s]; books the previous
        tick (DataAges.record) now that this one happens, and keeps the ellipse margins.
        `ellipses`: the groups whose ellipse is a source this tick, beyond the fixed
        sources (controller.ellipse_sharing = "area"; None: the fixed sources only)."""
        extra = () if ellipses is None else [ellipse_source(g) for g in ellipses]
        ages_now = self.ages.ages(now, extra)
        self.rejecting = self._rejecting(now)
        for nid in self.rejecting:
            src = neighbour_source(nid)
            ages_now[src] = max(ages_now.get(src, 0.0), self.limits.max_age_s + self.params.dt)
        # a link outage inside a rigid graph: keep the stale neighbour's last point as a
        # tether instead of holding (docs/FAILURES.md, measured on the paper_s1 outage)
        for nid in self.tolerable(ages_now):
            del ages_now[neighbour_source(nid)]
        decision = decide(ages_now, self.limits)
        if self._booked is not None:
            self.ages.record(*self._booked, self.params.dt)
        self._booked = (ages_now, decision.hold)
        self.margins = dict(decision.ellipse_margin_m)
        return decision
