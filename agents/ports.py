"""The robot's ports: what it needs from the process runtime (as protocols, so that
`fleet.testing.FakeRuntime` can stand in for Zenoh), its publishers and subscriptions, the
mailbox slots they fill. (The State goes out through `agents.dissemination.outbox`.)

Typed slots of the mailbox (`fleet.net.Slot`): `state_slot(id)` and `cons_slot(id)` per
neighbour, `ap_slot(id)` per robot of another group (all_pairs baseline), `ell_slot(g)` per
other group (leader), `DIS_SLOT` the own group's dissemination (direct path, members)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from agents.area_link import AreaLink
from agents.params import RobotParams
from fleet.net import Mailbox, Slot
from fleet.net.mailbox import round_of
from fleet.net.node import Check
from fleet.runtime import ProcessConfig
from fleet.wire.checks import (
    Bounds,
    TickClock,
    WireCheck,
    all_pairs_check,
    consensus_check,
    dissemination_check,
    ellipse_check,
    pose_check,
    state_check,
)
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import (
    AllPairsState,
    Consensus,
    Dissemination,
    Ellipse,
    Message,
    Pose,
    State,
)

M = TypeVar("M", bound=Message)


class PublisherPort(Protocol):
    """What the robot uses of `fleet.net.Publisher`."""

    @property
    def key(self) -> str: ...

    def next_seq(self) -> int: ...

    def put(self, msg: Message) -> int: ...

    def has_subscribers(self) -> bool: ...


class NodePort(Protocol):
    """What the robot uses of `fleet.net.Node`."""

    def publisher(self, key: str, category: Category, peer: str = "*",
                  remote_only: bool = False) -> PublisherPort: ...

    def subscribe(self, key: str, model: type[M], category: Category,
                  peer: str | Callable[[M], str], on_message: Callable[[M], None], *,
                  on_drop: Callable[[M], None] | None = None,
                  check: Check[M] | None = None) -> Any: ...

    def undeclare(self, entity: Any) -> None: ...

    def admit_part(self, category: Category, peer: str, msg: M,
                   on_message: Callable[[M], None], on_drop: Callable[[M], None]) -> None: ...

    def release_due(self, now_s: float) -> int: ...

    def count_missing(self, category: Category, peer: str, n: int = 1) -> None: ...

    def watch_liveliness(self, key: str, callback: Callable[[Any], None], *,
                         history: bool = False) -> None: ...


class RuntimePort(Protocol):
    """What the robot uses of `fleet.runtime.ProcessRuntime`."""

    @property
    def config(self) -> ProcessConfig: ...

    @property
    def name(self) -> str: ...

    @property
    def keys(self) -> Keys: ...

    @property
    def mailbox(self) -> Mailbox: ...

    @property
    def node(self) -> NodePort: ...

    @property
    def stopping(self) -> bool: ...


@dataclass(frozen=True)
class PoseMissed:
    """The camera pose of control tick `tick` (image time `stamp` [s]) was dropped or
    delayed by a fault: the robot still acts on that tick, with the newest pose it holds."""

    tick: int
    stamp: float


PoseEvent = tuple[Pose | PoseMissed, float]  # (event, perf_counter time of receipt [s])


class PoseSink(Protocol):
    """What receives the robot's own camera poses (`agents.dissemination.PoseInbox`)."""

    def on_pose(self, msg: Pose) -> None: ...

    def on_pose_lost(self, msg: Pose) -> None: ...

DIS_SLOT = Slot(Dissemination, "dis")


def state_slot(robot: str) -> Slot[State]:
    return Slot(State, "state", robot)


def cons_slot(robot: str) -> Slot[Consensus]:
    return Slot(Consensus, "cons", robot)


def ap_slot(robot: str) -> Slot[AllPairsState]:
    return Slot(AllPairsState, "ap", robot)


def ell_slot(group: str) -> Slot[Ellipse]:
    return Slot(Ellipse, "ell", group)


class RobotPorts:
    """Publishers and subscriptions of one robot. Publishers that exist only in some
    configurations are None otherwise: `ap` (all_pairs baseline), `ell` (leader scheme with
    another group: every member has it, idle unless leading), `dis` (direct path, n_k > 1)."""

    def __init__(self, rt: RuntimePort, params: RobotParams) -> None:
        self.rt = rt
        self.params = params
        node, keys, gid, rid = rt.node, rt.keys, params.group.id, params.id
        self.state = node.publisher(keys.state(gid, rid), Category.STATE, f"group:{gid}")
        self.cons = node.publisher(keys.consensus(gid, rid), Category.CONSENSUS, f"group:{gid}")
        self.cmd = node.publisher(keys.command(gid, rid), Category.COMMAND, "plant")
        self.tel = node.publisher(keys.telemetry(gid, rid), Category.TELEMETRY, "recorder")
        self.ap: PublisherPort | None = None
        self.ell: PublisherPort | None = None
        self.dis: PublisherPort | None = None
        # controller.ellipse_sharing = "area": the leader's cell publisher and subscriptions
        # (agents/area_link.py) instead of `ell` and one subscription per other group
        self.area: AreaLink | None = None
        self._leading_subs = False
        # every received message is checked against these at decode (fleet.wire.checks):
        # the clock is the tick of the newest accepted camera pose
        self.bounds = Bounds.from_scenario(params.sc, params.limits.max_age_s)
        self.clock = TickClock(self.bounds.max_tick)
        # the checks of each graph neighbour's links (trust: a link that keeps delivering
        # rejects is stale)
        self.neighbour_checks: dict[str, list[WireCheck[Any]]] = {}

    def declare(self, path: str, is_leader: bool, poses: PoseSink,
                watch: Callable[[str], None]) -> list[PublisherPort]:
        """Declare the remaining publishers and every subscriber; `watch(process)` follows a
        peer's liveliness. Returns the publishers that must match before the robot is
        ready."""
        prm, keys, node = self.params, self.rt.keys, self.rt.node
        gid, rid = prm.group.id, prm.id
        must_match = [self.cmd]
        if prm.neigh_ids:
            must_match.append(self.state)
            if prm.needs_consensus:
                must_match.append(self.cons)
        b, clock = self.bounds, self.clock
        node.subscribe(keys.pose(gid, rid), Pose, Category.POSE, "camera", poses.on_pose,
                       on_drop=poses.on_pose_lost, check=pose_check(b, clock, rid))
        for nid in prm.neigh_ids:
            checks = self.neighbour_checks.setdefault(nid, [state_check(b, clock, nid)])
            self._sub_state(keys.state(gid, nid), nid, checks[0])
            if prm.needs_consensus:
                checks.append(consensus_check(b, clock, nid))
                self.sub_slot(keys.consensus(gid, nid), cons_slot(nid), Category.CONSENSUS,
                              nid, checks[-1])
        if prm.all_pairs:
            self.ap = node.publisher(keys.all_pairs(gid, rid), Category.ALL_PAIRS,
                                     "other-groups")
            if prm.others:
                must_match.append(self.ap)
            for og in prm.others:
                for r in og.robots:
                    self.sub_slot(keys.all_pairs(og.id, r.id), ap_slot(r.id),
                                  Category.ALL_PAIRS, r.id,
                                  all_pairs_check(self.bounds, self.clock, og.id, r.id))
                    watch(f"robot-{r.id}")
        elif prm.others:
            must_match += self._declare_group_level(path, is_leader, watch)
        for r in prm.group.robots:
            if r.id != rid:
                watch(f"robot-{r.id}")
        return must_match

    def _declare_group_level(self, path: str, is_leader: bool,
                             watch: Callable[[str], None]) -> list[PublisherPort]:
        # Every member can become its group's leader (docs/FAILURES.md): the group-level
        # publishers exist from the start (idle unless leading), so that a new leader's
        # first ellipse reaches subscribers that already exist on the same key.
        prm, keys, node = self.params, self.rt.keys, self.rt.node
        gid = prm.group.id
        must_match: list[PublisherPort] = []
        if prm.area is not None:
            self.area = AreaLink(node, keys, self.rt.mailbox, prm, self.bounds, self.clock)
        else:
            self.ell = node.publisher(keys.ellipse(gid), Category.ELLIPSE, "leaders")
        if path == "direct" and prm.n_k > 1:
            self.dis = node.publisher(keys.dissemination(gid), Category.DISSEMINATION,
                                      f"group:{gid}")
        if is_leader:
            if self.ell is not None:  # (a cell's subscribers come and go: not waited for)
                must_match.append(self.ell)
            if self.dis is not None:
                must_match.append(self.dis)
            self.lead_subscriptions(at_start=True)
        elif path == "direct":
            self.sub_slot(keys.dissemination(gid), DIS_SLOT, Category.DISSEMINATION,
                          f"leader:{gid}", dissemination_check(self.bounds, self.clock, gid))
        for og in prm.others:
            for r in og.robots:
                watch(f"robot-{r.id}")
        return must_match

    def lead_subscriptions(self, at_start: bool = False) -> None:
        """Subscribe to the other leaders' ellipses (once: kept after stepping down). Under
        "area", the cells around the group's start centroid when the robot leads from the
        start (declared before the run, so in force for its first tick); a leader elected
        later declares its cells with its first ellipse (`AreaLink.publish`)."""
        if self._leading_subs:
            return
        self._leading_subs = True
        if self.area is not None:
            if at_start:
                shape = self.params.shape
                self.area.start((float(shape[:, 0].mean()), float(shape[:, 1].mean())))
            return
        for og in self.params.others:
            self.sub_slot(self.rt.keys.ellipse(og.id), ell_slot(og.id), Category.ELLIPSE,
                          f"leader:{og.id}", ellipse_check(self.bounds, self.clock, og.id))

    def sub_slot(self, key: str, slot: Slot[M], cat: Category, peer: str,
                 check: WireCheck[M]) -> None:
        """Subscribe `key` (messages of slot.model, checked by `check`) into mailbox
        `slot`; a message dropped by a fault settles its (tick, round) so that a lockstep
        wait does not block on it (a rejected one settles nothing: it never arrived)."""
        mb = self.rt.mailbox

        def on_msg(msg: Message) -> None:
            mb.put(slot, msg, round_of(msg))

        def on_drop(msg: Message) -> None:
            mb.settle(slot, msg.tick, round_of(msg))

        self.rt.node.subscribe(key, slot.model, cat, peer, on_msg, on_drop=on_drop,
                               check=check)

    def _sub_state(self, key: str, nid: str, check: WireCheck[State]) -> None:
        """Neighbour nid's States into its state slot, and the round-0 Consensus a State
        may carry into its consensus slot, as if it had come on its own: the fault filter
        judges it by itself, for the consensus category, when the State arrives (a fault
        on states only leaves it be; one on the edge drops both)."""
        mb, node = self.rt.mailbox, self.rt.node
        s_slot, c_slot = state_slot(nid), cons_slot(nid)
        judged: set[int] = set()  # ticks whose State was held back, its part judged
        lock = threading.Lock()  # on_drop runs in Zenoh's thread, a release in ours

        def put_cons(m: Consensus) -> None:
            mb.put(c_slot, m, 0)

        def settle_cons(m: Consensus) -> None:
            mb.settle(c_slot, m.tick, 0)

        def on_msg(msg: State) -> None:
            carried = msg.carried_consensus()
            if carried is not None:
                with lock:
                    released = msg.tick in judged  # a delayed State: its part went
                    judged.discard(msg.tick)
                if not released:
                    node.admit_part(Category.CONSENSUS, nid, carried, put_cons, settle_cons)
            mb.put(s_slot, msg)

        def on_drop(msg: State) -> None:
            # the State was dropped, or delayed (then on_msg follows at its release)
            carried = msg.carried_consensus()
            if carried is not None:
                with lock:
                    judged.difference_update([t for t in judged if t < msg.tick - 100])
                    judged.add(msg.tick)
                node.admit_part(Category.CONSENSUS, nid, carried, put_cons, settle_cons)
            mb.settle(s_slot, msg.tick)

        node.subscribe(key, State, Category.STATE, nid, on_msg, on_drop=on_drop, check=check)

    def read(self, slot: Slot[M], tick: int, rnd: int = 10**9) -> M | None:
        """The newest message of `slot` with (tick, round) <= (tick, rnd), or None."""
        return self.rt.mailbox.latest_at_most(slot, tick, rnd)
