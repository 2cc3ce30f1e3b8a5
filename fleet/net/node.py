"""A fleet process's view of the network: counting publishers and subscribers over one
Zenoh session, the fault-filter hook between a subscription and the process, and the
start-up wait for matching subscribers.

Nothing here knows about robots or control; process loops use it to move messages.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Literal, Protocol, TypeVar

import zenoh
from pydantic import BaseModel

from fleet.errors import TransportError
from fleet.faults import DelayLine
from fleet.wire.keys import Category, Keys, qos
from fleet.wire.messages import Message, TrafficCount, decode, encode

M = TypeVar("M", bound=Message)

Direction = Literal["sent", "received", "dropped", "missing"]


class Counters:
    """Thread-safe message/byte counters by (direction, category, peer)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._data: dict[tuple[Direction, str, str], list[int]] = {}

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
            TrafficCount(direction=d, category=c, peer=p, messages=v[0], bytes=v[1])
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
        status: Any = self._pub.matching_status
        return bool(status.matching)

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
    ) -> None:
        """Subscribe to exactly `key`; decoded messages pass the fault filter, then reach
        `on_message`. Dropped ones are counted and given to `on_drop` (so a lockstep wait can
        settle); delayed ones count as not yet arrived (`on_drop` now) and reach `on_message`
        once `release_due(now_s)` passes their stamp + delay (simulated time)."""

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
            if verdict > 0.0:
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

    def subscribe_channel(self, key: str, handler: Any) -> zenoh.Subscriber[Any]:
        """A plain subscriber whose samples queue in a Zenoh `handler` (e.g.
        zenoh.handlers.FifoChannel) instead of reaching a callback; undeclared by `close`."""
        sub = self.session.declare_subscriber(key, handler)
        self._entities.append(sub)
        return sub

    def watch_liveliness(
        self, key: str, callback: Callable[[zenoh.Sample], None], *, history: bool = False
    ) -> None:
        """Liveliness samples of the tokens matching `key` (PUT when one appears, DELETE when
        it goes); `history` also reports tokens declared before this call."""
        sub = self.session.liveliness().declare_subscriber(key, callback, history=history)
        self._entities.append(sub)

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
