"""Zenoh transport for every fleet process: sessions, counting publishers and subscribers,
the fault-filter hook and a mailbox for the waits of a control tick.

Nothing here knows about robots or control; process loops use it to move messages.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, TypeVar

import zenoh
from pydantic import BaseModel

from fleet.errors import TransportError
from fleet.faults import DelayLine
from fleet.wire.keys import Category, Keys, qos
from fleet.wire.messages import Message, TrafficCount, decode, encode

M = TypeVar("M", bound=Message)

Direction = Literal["sent", "received", "dropped", "missing"]


@dataclass(frozen=True)
class ZenohEndpoints:
    """How a process reaches the Zenoh network.

    mode: "client" connects to routers in `connect`; "peer" also listens; "router" is what the
    orchestrator opens for an embedded run. Endpoints look like "tcp/127.0.0.1:7447".
    """

    mode: Literal["client", "peer", "router"] = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()

    def to_args(self) -> list[str]:
        """Command-line arguments that reproduce this value in a child process."""
        out = ["--zenoh-mode", self.mode]
        for e in self.connect:
            out += ["--connect", e]
        for e in self.listen:
            out += ["--listen", e]
        return out


def zenoh_config(ep: ZenohEndpoints) -> zenoh.Config:
    """A Zenoh config for `ep`: multicast scouting off (every link is explicit, start-up does
    not wait for scouting), and the given connect/listen endpoints."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(ep.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    if ep.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(ep.connect)))
        # A client started by the orchestrator must not give up while the router comes up.
        conf.insert_json5("connect/timeout_ms", "10000")
    if ep.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(ep.listen)))
    elif ep.mode != "client":
        conf.insert_json5("listen/endpoints", "[]")
    return conf


def open_session(ep: ZenohEndpoints) -> zenoh.Session:
    """Open a Zenoh session; raises TransportError naming the endpoints on failure."""
    try:
        return zenoh.open(zenoh_config(ep))
    except Exception as exc:  # zenoh raises ZError and others
        raise TransportError(
            f"cannot open a Zenoh {ep.mode} session (connect={list(ep.connect)}, "
            f"listen={list(ep.listen)}): {exc}"
        ) from exc


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for the embedded router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Counters:
    """Thread-safe message/byte counters by (direction, category, peer)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._data: dict[tuple[str, str, str], list[int]] = {}

    def add(self, direction: Direction, category: str, peer: str, nbytes: int) -> None:
        key = (direction, category, peer)
        with self._lock:
            slot = self._data.get(key)
            if slot is None:
                self._data[key] = [1, nbytes]
            else:
                slot[0] += 1
                slot[1] += nbytes

    def snapshot(self) -> list[TrafficCount]:
        with self._lock:
            items = sorted(self._data.items())
        return [
            TrafficCount(direction=d, category=c, peer=p, messages=v[0], bytes=v[1])  # type: ignore[arg-type]
            for (d, c, p), v in items
        ]


class FaultFilter(Protocol):
    """Decides, in the transport layer, whether a received message reaches the process.

    `admit` returns None to drop the message, 0.0 to deliver it now, or a positive delay [s of
    simulated time] after which it is delivered (see fleet.faults)."""

    def admit(self, category: Category, sender: str, receiver: str, msg: Message) -> float | None:
        ...


class _AdmitAll:
    def admit(self, category: Category, sender: str, receiver: str, msg: Message) -> float | None:
        return 0.0


class Publisher:
    """Publishes messages of one category on one key and counts them (peer = destination)."""

    def __init__(self, node: Node, key: str, category: Category, peer: str) -> None:
        q = qos(category)
        self._pub = node.session.declare_publisher(
            key,
            priority=q.priority,
            congestion_control=q.congestion_control,
            express=q.express,
        )
        self._node = node
        self.key = key
        self.category = category
        self.peer = peer
        self._seq = 0

    def next_seq(self) -> int:
        s = self._seq
        self._seq += 1
        return s

    def put(self, msg: BaseModel) -> int:
        """Encode and publish; returns the payload size in bytes."""
        payload = encode(msg)
        self._pub.put(payload)
        self._node.counters.add("sent", self.category, self.peer, len(payload))
        return len(payload)

    def has_subscribers(self) -> bool:
        # the stubs type matching_status as bool; at run time it is a MatchingStatus
        return bool(self._pub.matching_status.matching)  # type: ignore[attr-defined]

    def undeclare(self) -> None:
        self._pub.undeclare()


class Node:
    """One process's view of the fleet network: its session, counters, fault filter and the
    publishers/subscribers it declared. Callbacks run in Zenoh threads and must be short."""

    def __init__(
        self,
        name: str,
        role: str,
        session: zenoh.Session,
        keys: Keys,
        *,
        fault_filter: FaultFilter | None = None,
    ) -> None:
        self.name = name
        self.role = role
        self.session = session
        self.keys = keys
        self.counters = Counters()
        self.fault_filter: FaultFilter = fault_filter or _AdmitAll()
        # messages a delay fault holds back until this process's clock reaches them
        self.delays = DelayLine()
        self._entities: list[Any] = []
        self._token: Any = None

    def publisher(self, key: str, category: Category, peer: str = "*") -> Publisher:
        pub = Publisher(self, key, category, peer)
        self._entities.append(pub)
        return pub

    def subscribe(
        self,
        key: str,
        model: type[M],
        category: Category,
        peer: str,
        on_message: Callable[[M], None],
        *,
        on_drop: Callable[[M], None] | None = None,
        on_delay: Callable[[M, float], None] | None = None,
    ) -> None:
        """Subscribe to exactly `key`; decoded messages pass the fault filter, then reach
        `on_message`. Dropped ones are counted and given to `on_drop` (so a lockstep wait can
        settle); delayed ones to `on_delay(msg, delay_s)` when given, else they count as not
        yet arrived (`on_drop` now) and reach `on_message` once `release_due(now_s)` passes
        their stamp + delay (simulated time)."""

        def _cb(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            try:
                msg = decode(model, payload, key=str(sample.key_expr))
            except TransportError:
                self.counters.add("dropped", f"{category}:malformed", peer, len(payload))
                return
            verdict = self.fault_filter.admit(category, peer, self.name, msg)
            if verdict is None:
                self.counters.add("dropped", category, peer, len(payload))
                if on_drop is not None:
                    on_drop(msg)
                return
            self.counters.add("received", category, peer, len(payload))
            if verdict > 0.0 and on_delay is not None:
                on_delay(msg, verdict)
            elif verdict > 0.0:
                if on_drop is not None:
                    on_drop(msg)
                self.delays.hold(msg.stamp + verdict, on_message, msg)
            else:
                on_message(msg)

        sub = self.session.declare_subscriber(key, _cb)
        self._entities.append(sub)

    def release_due(self, now_s: float) -> int:
        """Deliver every delayed message whose release time [s of simulated time] is at or
        before now_s (the caller's clock), in release order. Returns how many."""
        due = self.delays.due(now_s)
        for deliver, msg in due:
            deliver(msg)
        return len(due)

    def subscribe_raw(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """A plain subscriber (recorder, traffic check): no decoding, no counting."""
        self._entities.append(self.session.declare_subscriber(key, callback))

    def declare_alive(self) -> None:
        """Declare this process's liveliness token: its subscribers exist from now on."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))

    def count_missing(self, category: Category, peer: str, n: int = 1) -> None:
        """A delivery this process expected (for a tick) but never got."""
        for _ in range(n):
            self.counters.add("missing", category, peer, 0)

    def traffic(self) -> list[TrafficCount]:
        return self.counters.snapshot()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        # Undeclaring after the session closed raises; there is nothing to lose then.
        for ent in reversed(self._entities):
            with contextlib.suppress(Exception):
                ent.undeclare()
        self._entities.clear()
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
            self._token = None
        if not self.session.is_closed():
            self.session.close()


def wait_matching(pubs: Iterable[Publisher], timeout_s: float) -> list[Publisher]:
    """Wait until every publisher has at least one matching subscriber, or the timeout.

    Returns the publishers still unmatched. Used at start-up so that the first message of a
    run is not published before the router knows who wants it. Polls the matching status at
    2 ms intervals (start-up only, never in the control loop)."""
    deadline = time.monotonic() + timeout_s
    pending = list(pubs)
    while pending and time.monotonic() < deadline:
        pending = [p for p in pending if not p.has_subscribers()]
        if pending:
            time.sleep(0.002)
    return pending


@dataclass
class Mailbox:
    """Thread-safe store of the latest messages by slot (e.g. ("state", "r2")), with the tick
    and round they belong to, plus tick-specific entries for lockstep waits.

    Zenoh callbacks `put`; the process's worker thread `wait`s. No polling: waiters sleep on
    a condition variable. A put wakes them only when it completes what a `wait_settled` is
    waiting for (not on every message: each needless wake-up is a context switch, costly on
    a 2-core machine running the whole fleet); events, `settle` of an awaited entry and
    `notify` (deaths, stop) always wake."""

    _cond: threading.Condition = field(default_factory=threading.Condition)
    _latest: dict[Hashable, Any] = field(default_factory=dict)
    _by_tick: dict[tuple[Hashable, int, int], Any] = field(default_factory=dict)
    _settled: set[tuple[Hashable, int, int]] = field(default_factory=set)
    _events: list[Any] = field(default_factory=list)
    # what each current wait_settled still misses (one set per waiting thread)
    _awaited: list[set[tuple[Hashable, int, int]]] = field(default_factory=list)

    def _settle_locked(self, key: tuple[Hashable, int, int]) -> None:
        self._settled.add(key)
        for outstanding in self._awaited:
            if key in outstanding:
                outstanding.discard(key)
                if not outstanding:
                    self._cond.notify_all()

    def put(self, slot: Hashable, msg: Message, rnd: int = 0) -> None:
        with self._cond:
            prev = self._latest.get(slot)
            if prev is None or (prev.tick, getattr(prev, "round", 0)) <= (
                msg.tick,
                getattr(msg, "round", 0),
            ):
                self._latest[slot] = msg
            self._by_tick[(slot, msg.tick, rnd)] = msg
            self._settle_locked((slot, msg.tick, rnd))

    def settle(self, slot: Hashable, tick: int, rnd: int = 0) -> None:
        """Mark a (slot, tick, round) as settled without a message (dropped by a fault)."""
        with self._cond:
            self._settle_locked((slot, tick, rnd))

    def push_event(self, event: Any) -> None:
        with self._cond:
            self._events.append(event)
            self._cond.notify_all()

    def pop_events(self) -> list[Any]:
        with self._cond:
            ev, self._events = self._events, []
            return ev

    def latest(self, slot: Hashable) -> Any:
        with self._cond:
            return self._latest.get(slot)

    def get(self, slot: Hashable, tick: int, rnd: int = 0) -> Any:
        with self._cond:
            return self._by_tick.get((slot, tick, rnd))

    def latest_at_most(self, slot: Hashable, tick: int, rnd: int = 10**9) -> Any:
        """The newest message of `slot` whose (tick, round) <= (tick, rnd), or None.

        Unlike `latest`, the answer cannot depend on how far a faster peer has already got
        (e.g. another leader's ellipse of tick k while we need k-1), so lockstep runs stay
        deterministic even when the exact (tick, round) message was lost."""
        with self._cond:
            best: Any = None
            best_key = (-(10**9), -1)
            for (s, t, r), msg in self._by_tick.items():
                if s == slot and (t, r) <= (tick, rnd) and (t, r) > best_key:
                    best, best_key = msg, (t, r)
            if best is not None:
                return best
            m = self._latest.get(slot)
            if m is not None and (m.tick, getattr(m, "round", 0)) <= (tick, rnd):
                return m
            return None

    def wait_settled(
        self,
        slots: Iterable[Hashable],
        tick: int,
        rnd: int = 0,
        *,
        timeout_s: float,
        abort: Callable[[], bool] | None = None,
    ) -> list[Hashable]:
        """Block until every (slot, tick, rnd) is settled (arrived or dropped), `abort()` is
        true, or the timeout. Returns the slots still unsettled."""
        want = [(s, tick, rnd) for s in slots]
        deadline = time.monotonic() + timeout_s
        with self._cond:
            outstanding = {w for w in want if w not in self._settled}
            self._awaited.append(outstanding)
            try:
                while True:
                    missing = [w for w in want if w not in self._settled]
                    if not missing or (abort is not None and abort()):
                        return [w[0] for w in missing]
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return [w[0] for w in missing]
                    self._cond.wait(remaining)
            finally:
                # by identity: another waiter's set may be equal (e.g. both empty)
                self._awaited = [o for o in self._awaited if o is not outstanding]

    def wait_event(self, timeout_s: float, abort: Callable[[], bool] | None = None) -> list[Any]:
        """Block until at least one event is queued, `abort()` is true (checked on every
        notify, e.g. a stop) or the timeout; pop and return the events."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._events:
                if abort is not None and abort():
                    return []
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return []
                self._cond.wait(remaining)
            ev, self._events = self._events, []
            return ev

    def forget_before(self, tick: int) -> None:
        """Drop tick-specific entries older than `tick` (bounded memory over long runs)."""
        with self._cond:
            for k in [k for k in self._by_tick if k[1] < tick]:
                del self._by_tick[k]
            self._settled = {k for k in self._settled if k[1] >= tick}

    def notify(self) -> None:
        with self._cond:
            self._cond.notify_all()


def process_name(role: str, ident: str | None = None) -> str:
    """Canonical process name, used in keys and reports: 'plant', 'camera', 'robot-r1'."""
    return role if ident is None else f"{role}-{ident}"


def pid() -> int:
    return os.getpid()
