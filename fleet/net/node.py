"""A fleet process's view of the network: counting publishers and subscribers over one
Zenoh session, the fault-filter hook between a subscription and the process, and the
start-up wait for matching subscribers.

Nothing here knows about robots or control; process loops use it to move messages.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Literal, Protocol, TypeVar

import zenoh
from pydantic import BaseModel

from fleet.faults import DelayLine
from fleet.net.publog import PublishLog
from fleet.wire.checks import DEFAULT_MAX_BYTES
from fleet.wire.keys import Category, Keys, qos
from fleet.wire.messages import Message, TrafficCount, decode_or_reason, encode

M = TypeVar("M", bound=Message)
M_contra = TypeVar("M_contra", bound=Message, contravariant=True)
T = TypeVar("T")
log = logging.getLogger(__name__)

Direction = Literal["sent", "received", "dropped", "missing"]
# roles whose callbacks keep a Python thread per subscriber (Node's docstring says why)
_INDIRECT_ROLES = frozenset({"orchestrator", "recorder"})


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


class Check(Protocol[M_contra]):
    """The context check of one subscription (e.g. `fleet.wire.checks.WireCheck`): the
    payload limit of its key [bytes], and a call that returns None for a good message or
    the reason it is rejected. `rejected(reason)` books the parse and size rejects too."""

    max_bytes: int

    def __call__(self, msg: M_contra, /) -> str | None: ...

    def rejected(self, reason: str) -> None: ...


class Rejects:
    """Thread-safe count of rejected messages by (key, reason), and of callbacks that
    raised, by key (`errors`)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._data: dict[tuple[str, str], int] = {}

    def add(self, key: str, reason: str) -> bool:
        """Count one; True when it is the first of its (key, reason)."""
        with self._lock:
            n = self._data.get((key, reason), 0)
            self._data[(key, reason)] = n + 1
        return n == 0

    def snapshot(self) -> dict[str, dict[str, int]]:
        """key -> reason -> count (sorted)."""
        out: dict[str, dict[str, int]] = {}
        with self._lock:
            for (k, r), n in sorted(self._data.items()):
                out.setdefault(k, {})[r] = n
        return out

    def total(self) -> int:
        with self._lock:
            return sum(self._data.values())


def screen(model: type[M], payload: bytes, check: Check[M] | None) -> tuple[M | None, str]:
    """The one check of a received payload: its size, the model's rules (parse) and the
    context `check`. (message, "") or (None, reason); never raises. A reject is booked
    with `check` (`WireCheck.rejected`: the trust policy reads it)."""
    limit = check.max_bytes if check is not None else DEFAULT_MAX_BYTES
    if len(payload) > limit:
        reason = "size"
    else:
        msg, reason = decode_or_reason(model, payload)
        if msg is not None:
            if check is None:
                return msg, ""
            r = check(msg)  # books its own rejects
            return (msg, "") if r is None else (None, r)
    if check is not None:
        check.rejected(reason)
    return None, reason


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

    def __init__(self, node: Node, key: str, category: Category, peer: str,
                 remote_only: bool = False) -> None:
        q = qos(category)
        self._pub = node.session.declare_publisher(
            key,
            priority=q.priority,
            congestion_control=q.congestion_control,
            express=q.express,
            allowed_destination=zenoh.Locality.REMOTE if remote_only else None,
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
        plog = self._node.publish_log
        if plog is not None:  # the recording's copy (fleet.net.publog)
            plog.append(self.key, payload, msg.stamp if isinstance(msg, Message) else None)
        return len(payload)

    def record(self, msg: BaseModel) -> int:
        """Only into the process's publish log (fleet.net.publog), for the recording: not
        put on the network, not counted as sent (for messages only the recorder reads, e.g.
        a robot's Telemetry). Without a publish log it is `put`. Returns its size [bytes]."""
        plog = self._node.publish_log
        if plog is None:
            return self.put(msg)
        payload = encode(msg)
        plog.append(self.key, payload, msg.stamp if isinstance(msg, Message) else None)
        return len(payload)

    def has_subscribers(self) -> bool:
        # the stubs type matching_status as bool; at run time it is a MatchingStatus
        status: Any = self._pub.matching_status
        return bool(status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


class Node:
    """One process's view of the fleet network: its session, counters, fault filter and the
    publishers/subscribers it declared. Callbacks run in Zenoh threads and must be short.

    Where callbacks run (`direct_callbacks`): True (every fleet process) runs them on the
    Zenoh thread that received the sample (`zenoh.handlers.Callback(fn, indirect=False)`);
    False keeps zenoh-python's default, one Python thread per subscriber fed by a queue.
    Why direct: a robot declares one subscriber per key it follows, and it follows the
    liveliness of every robot of the other groups (any of them may come to lead), so with
    a thread each a member of a 32x4 fleet had 139 Python threads and a leader 169 (27 at
    4x4); direct, a robot has 7 OS threads at any fleet size and its private memory at
    32x4 fell from 16.9 to 13.7 MiB (USS median; BENCHMARKS.md "Fleet size").
    What it asks of a callback: it must not wait for another message (nothing else is
    received on that link while it runs); it may publish (a put only queues for Zenoh's tx
    thread, which does not need the rx thread). The orchestrator's node stays indirect
    (its default, by role): its session is the run's router, and a callback that waited
    there for the GIL would hold up the routing of every fleet message on that link. The
    recorder's stays indirect too: its callback intake waits (bounded) for room in its
    write queue, and it is one process, whose few threads cost nothing at scale.
    """

    def __init__(
        self,
        name: str,
        role: str,
        session: zenoh.Session,
        keys: Keys,
        *,
        fault_filter: FaultFilter | None = None,
        direct_callbacks: bool | None = None,
    ) -> None:
        self.name = name
        self.role = role
        self.session = session
        self.keys = keys
        self.counters = Counters()
        self.rejects = Rejects()
        self.fault_filter: FaultFilter = fault_filter or _AdmitAll()
        # messages a delay fault holds back until this process's clock reaches them
        self.delays = DelayLine()
        self._entities: list[Any] = []
        self._token: Any = None
        # every put is also appended here when the run is recorded from publish logs
        self.publish_log: PublishLog | None = None
        self.direct_callbacks = (role not in _INDIRECT_ROLES if direct_callbacks is None
                                 else direct_callbacks)

    def _handler(self, fn: Callable[[T], None]) -> Any:
        """`fn` as the handler of a declaration: run on Zenoh's receiving thread when
        `direct_callbacks` (class docstring), else on a Python thread of its own."""
        if self.direct_callbacks:
            return zenoh.handlers.Callback(fn, indirect=False)
        return fn

    def publisher(self, key: str, category: Category, peer: str = "*",
                  remote_only: bool = False) -> Publisher:
        """A publisher on `key`; `remote_only`: its puts reach no subscriber of this
        session (a key the process also subscribes to, e.g. a leader's own cell)."""
        pub = Publisher(self, key, category, peer, remote_only)
        self._entities.append(pub)
        return pub

    def subscribe(
        self,
        key: str,
        model: type[M],
        category: Category,
        peer: str | Callable[[M], str],
        on_message: Callable[[M], None],
        *,
        on_drop: Callable[[M], None] | None = None,
        check: Check[M] | None = None,
        count: bool = True,
    ) -> Any:
        """Subscribe to `key`; a message is checked once, at decode: its size (the check's
        `max_bytes`, DEFAULT_MAX_BYTES without one), the model's own rules (finite numbers,
        axes > 0: `decode_or_reason`) and the context `check`. A message that fails is
        dropped and counted under its key and reason (`rejected()`), never raises. Good
        ones pass the fault filter, then reach `on_message`; dropped ones are counted and
        given to `on_drop` (so a lockstep wait can settle); delayed ones count as not yet
        arrived (`on_drop` now) and reach `on_message` once `release_due(now_s)` passes
        their stamp + delay (simulated time). `count=False`: no traffic counts (rejects
        are still counted), for keys outside the run's communication account.
        `peer` may be a function of the message (a key many senders put on, e.g. an
        area-of-interest cell: the fault filter and the counters see each message's own
        sender). Returns the subscriber, for `undeclare`."""
        limit = check.max_bytes if check is not None else DEFAULT_MAX_BYTES

        def _cb(sample: zenoh.Sample) -> None:
            where = str(sample.key_expr)
            # the size first, before the payload is copied out of Zenoh's buffer
            if len(sample.payload) > limit:
                self._reject(where, "size", check)
                return
            payload = sample.payload.to_bytes()
            msg, reason = screen(model, payload, check)
            if msg is None:
                self._reject(where, reason, None)
                return
            self._admit(category, peer(msg) if callable(peer) else peer, msg, on_message,
                        on_drop, len(payload) if count else None, received=count)

        sub = self.session.declare_subscriber(key, self._handler(self._guarded(key, _cb)))
        self._entities.append(sub)
        return sub

    def undeclare(self, entity: Any) -> None:
        """Undeclare one publisher or subscriber this node declared (a re-declaration as
        an area of interest moves); unknown ones are ignored."""
        for i, ent in enumerate(self._entities):
            if ent is entity:
                del self._entities[i]
                ent.undeclare()
                return

    def _reject(self, key: str, reason: str, check: Check[Any] | None) -> None:
        """Count a rejected message (and book it with `check`, when `screen` has not); the
        first of each (key, reason) is logged."""
        if check is not None:
            check.rejected(reason)
        if self.rejects.add(key, reason):
            log.warning("%s: rejected a message on %s (%s); further ones are counted",
                        self.name, key, reason)

    def _guarded(self, key: str, fn: Callable[[T], None]) -> Callable[[T], None]:
        """`fn` run through the node's one guard: every subscriber callback of the node
        (decoding, checks, the process's handler, delayed deliveries) goes through here.
        An exception is a bug in a handler, not a reason to stop the process: it is
        counted under (key, "callback_error"), logged with its traceback the first time
        for its key (debug after), and the process goes on."""

        def run(arg: T) -> None:
            try:
                fn(arg)
            except Exception:
                if self.rejects.add(key, "callback_error"):
                    log.exception("%s: callback on %s raised; further errors are counted",
                                  self.name, key)
                else:
                    log.debug("%s: callback on %s raised", self.name, key, exc_info=True)

        return run

    def rejected(self) -> dict[str, dict[str, int]]:
        """Rejected messages and failed callbacks: key -> reason -> count."""
        return self.rejects.snapshot()

    def release_due(self, now_s: float) -> int:
        """Deliver every delayed message whose release time [s of simulated time] is at or
        before now_s (the caller's clock), in release order. Returns how many."""
        due = self.delays.due(now_s)
        for deliver, msg in due:
            self._guarded("delayed", deliver)(msg)
        return len(due)

    def subscribe_raw(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """A plain subscriber (recorder, traffic check): no decoding, no counting; the
        callback runs through the node's guard."""
        self._entities.append(
            self.session.declare_subscriber(key, self._handler(self._guarded(key, callback))))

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
        sub = self.session.liveliness().declare_subscriber(
            key, self._handler(self._guarded(key, callback)), history=history)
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

    def admit_part(self, category: Category, peer: str, msg: M,
                   on_message: Callable[[M], None], on_drop: Callable[[M], None]) -> None:
        """The fault filter's own verdict on a part of a received message that belongs to
        another category (the round-0 Consensus a State carries), judged as if it had come
        on its own: dropped -> `on_drop`; delayed -> `on_drop` now and `on_message` at
        release (`release_due`); else `on_message`. Not counted as received
        traffic (the message that carried it was); a dropped part is counted as dropped
        (0 bytes), so the drop counters agree with the fault filter's own."""
        self._admit(category, peer, msg, on_message, on_drop, 0, received=False)

    def _admit(self, category: Category, peer: str, msg: M, on_message: Callable[[M], None],
               on_drop: Callable[[M], None] | None, size: int | None, *,
               received: bool) -> None:
        """A decoded message through the fault filter: dropped -> counted, `on_drop`;
        delayed -> held for `release_due`, `on_drop` now; else `on_message`. size: the
        bytes counted as dropped (and, with `received`, as received); None: not counted."""
        verdict = self.fault_filter.admit(category, peer, self.name, msg)
        if verdict is None:
            if size is not None:
                self.counters.add("dropped", category, peer, size)
            if on_drop is not None:
                on_drop(msg)
            return
        if size is not None and received:
            self.counters.add("received", category, peer, size)
        if verdict > 0.0:
            # Hold before settling: once settled, a lockstep wait may return and its
            # thread call release_due for the next tick before this callback thread
            # runs on; a message held only then was released a tick late, in some
            # runs and not others (seeded delay faults were not deterministic).
            self.delays.hold(msg.stamp + verdict, on_message, msg)
            if on_drop is not None:
                on_drop(msg)
        else:
            on_message(msg)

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
