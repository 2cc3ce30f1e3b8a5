"""A fake process runtime for unit tests of process classes, without Zenoh (as dora's
MockNode): `FakeRuntime` has the attributes a process uses of `fleet.runtime.ProcessRuntime`
(config, name, keys, a real `Mailbox`, node, stopping, ready, wait_start, publish_metrics),
and `FakeNode` those of `fleet.net.Node` (publisher, subscribe, release_due, count_missing,
watch_liveliness, declare_alive).

A test drives it from both ends::

    rt = FakeRuntime(ident="r1")
    robot = Robot(rt, scenario, "r1"); robot.declare()
    rt.node.deliver(rt.keys.state("g1", "r2"), State(...))   # into the subscriptions
    rt.node.set_alive("robot-r2", False)                      # a peer's token goes away
    robot.step(pose, t_recv)
    rt.node.sent(Category.COMMAND)                            # what was published

Nothing is encoded or sent; `put` returns the size the encoded message would have.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import zenoh
from pydantic import BaseModel

from fleet.net import Mailbox, ZenohEndpoints
from fleet.runtime import ProcessConfig
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import Message, TrafficCount, encode


@dataclass(frozen=True)
class Published:
    """One message a process published: its key, category, peer and the message."""

    key: str
    category: Category
    peer: str
    message: BaseModel


@dataclass(frozen=True)
class Subscription:
    """One `FakeNode.subscribe` call."""

    key: str
    model: type[Message]
    category: Category
    peer: str | Callable[[Any], str]
    on_message: Callable[[Any], None]
    on_drop: Callable[[Any], None] | None
    # the context check a real Node would run at decode (kept, not applied by `deliver`)
    check: Any = None


@dataclass(frozen=True)
class FakeSample:
    """The part of a `zenoh.Sample` that liveliness callbacks read."""

    key_expr: str
    kind: zenoh.SampleKind


class FakePublisher:
    """A publisher that records into its node. `subscribers` is what `has_subscribers`
    answers (True: as if the recorder and every peer were there)."""

    def __init__(self, node: FakeNode, key: str, category: Category, peer: str) -> None:
        self._node = node
        self.key = key
        self.category = category
        self.peer = peer
        self.subscribers = True
        self._seq = 0

    def next_seq(self) -> int:
        s = self._seq
        self._seq += 1
        return s

    def put(self, msg: BaseModel) -> int:
        self._node.published.append(Published(self.key, self.category, self.peer, msg))
        return len(encode(msg))

    def has_subscribers(self) -> bool:
        return self.subscribers

    def undeclare(self) -> None:
        pass


class FakeNode:
    """A node whose traffic stays in memory: `published` in publication order,
    `subscriptions` by key, `watches` the liveliness watches (key, callback), `missing` the
    (category, peer) of every expected delivery that never came, `released` the clock
    values passed to `release_due`."""

    def __init__(self, name: str, role: str, keys: Keys) -> None:
        self.name = name
        self.role = role
        self.keys = keys
        self.published: list[Published] = []
        self.subscriptions: dict[str, list[Subscription]] = {}
        self.missing: list[tuple[Category, str]] = []
        self.released: list[float] = []
        self.publishers: list[FakePublisher] = []
        self.watches: list[tuple[str, Callable[[Any], None]]] = []
        self.alive = False
        self.closed = False

    # -- the Node interface ---------------------------------------------------------------
    def publisher(self, key: str, category: Category, peer: str = "*",
                  remote_only: bool = False) -> FakePublisher:
        pub = FakePublisher(self, key, category, peer)
        self.publishers.append(pub)
        return pub

    def subscribe(
        self,
        key: str,
        model: type[Any],
        category: Category,
        peer: str | Callable[[Any], str],
        on_message: Callable[[Any], None],
        *,
        on_drop: Callable[[Any], None] | None = None,
        check: Any = None,
    ) -> Subscription:
        sub = Subscription(key, model, category, peer, on_message, on_drop, check)
        self.subscriptions.setdefault(key, []).append(sub)
        return sub

    def undeclare(self, entity: Any) -> None:
        """Remove a subscription (or publisher) this node made; unknown ones are ignored."""
        if isinstance(entity, Subscription):
            subs = [s for s in self.subscriptions.get(entity.key, []) if s is not entity]
            if subs:
                self.subscriptions[entity.key] = subs
            else:
                self.subscriptions.pop(entity.key, None)
        elif entity in self.publishers:
            self.publishers.remove(entity)

    def admit_part(self, category: Category, peer: str, msg: Any,
                   on_message: Callable[[Any], None], on_drop: Callable[[Any], None]) -> None:
        on_message(msg)  # no fault filter here

    def release_due(self, now_s: float) -> int:
        self.released.append(now_s)
        return 0

    def count_missing(self, category: Category, peer: str, n: int = 1) -> None:
        self.missing.extend([(category, peer)] * n)

    def watch_liveliness(self, key: str, callback: Callable[[Any], None], *,
                         history: bool = False) -> None:
        self.watches.append((key, callback))

    def declare_alive(self) -> None:
        self.alive = True

    def traffic(self) -> list[TrafficCount]:
        return []

    def close(self) -> None:
        self.closed = True

    # -- the test's side ------------------------------------------------------------------
    def deliver(self, key: str, msg: Message) -> int:
        """Hand `msg` to every subscription of exactly `key` (as an admitted message);
        returns how many there were. TypeError if `msg` is not the subscribed model."""
        subs = self.subscriptions.get(key, [])
        for s in subs:
            if not isinstance(msg, s.model):
                raise TypeError(f"{key} is subscribed as {s.model.__name__}, "
                                f"got {type(msg).__name__}")
            s.on_message(msg)
        return len(subs)

    def drop(self, key: str, msg: Message) -> int:
        """As if a fault dropped `msg` on `key`: the subscriptions' on_drop hooks."""
        subs = self.subscriptions.get(key, [])
        for s in subs:
            if s.on_drop is not None:
                s.on_drop(msg)
        return len(subs)

    def set_alive(self, process: str, alive: bool) -> int:
        """Process `process`'s liveliness token appears (alive) or goes away; returns how
        many liveliness subscriptions saw it."""
        key = self.keys.alive(process)
        kind = zenoh.SampleKind.PUT if alive else zenoh.SampleKind.DELETE
        # matched as Zenoh matches: a watch may be a wildcard (agents.peers: alive/robot-$*)
        subs = [h for k, h in self.watches if zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key))]
        for h in subs:
            h(FakeSample(key, kind))
        return len(subs)

    def sent(self, category: Category | None = None, key: str | None = None
             ) -> list[BaseModel]:
        """The messages published, in order, optionally only of one category / key."""
        return [p.message for p in self.published
                if (category is None or p.category == category)
                and (key is None or p.key == key)]

    def clear(self) -> None:
        """Forget what was published so far (e.g. between two ticks of a test)."""
        self.published.clear()


@dataclass
class RecordedMetrics:
    samples: dict[str, list[float]] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


class FakeRuntime:
    """A `ProcessRuntime` stand-in: a real `Mailbox`, a `FakeNode`, no session, no
    signals. `request_stop()` sets `stopping`; `metrics` collects `publish_metrics` calls."""

    def __init__(
        self,
        config: ProcessConfig | None = None,
        *,
        role: str = "robot",
        ident: str | None = None,
        mode: Literal["lockstep", "realtime"] = "lockstep",
        lockstep_timeout_s: float = 0.2,
    ) -> None:
        self.config = config or ProcessConfig(
            run="test", scenario_json="", endpoints=ZenohEndpoints(), mode=mode,
            ident=ident, lockstep_timeout_s=lockstep_timeout_s,
        )
        self.role = role
        cid = self.config.ident
        self.name = role if cid is None else f"{role}-{cid}"
        self.keys = Keys(self.config.run)
        self.mailbox = Mailbox()
        self.node = FakeNode(self.name, role, self.keys)
        self.start_payload: dict[str, Any] = {}
        self.metrics: list[RecordedMetrics] = []
        self._stopping = False

    def __enter__(self) -> FakeRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.node.close()

    @property
    def stopping(self) -> bool:
        return self._stopping

    def request_stop(self) -> None:
        self._stopping = True
        self.mailbox.notify()

    def install_faults(self, scenario: object) -> None:
        """No faults in the fake: a test delivers or drops messages itself."""

    def ready(self, publishers: Sequence[FakePublisher] = (), timeout_s: float = 5.0
              ) -> list[FakePublisher]:
        self.node.declare_alive()
        return [p for p in publishers if not p.has_subscribers()]

    def wait_start(self, timeout_s: float | None = None) -> bool:
        return True

    def wait_stop(self, timeout_s: float) -> bool:
        return self._stopping

    def publish_metrics(
        self,
        *,
        samples: dict[str, list[float]] | None = None,
        counters: dict[str, int] | None = None,
        extra: dict[str, Any] | None = None,
        stamp: float = 0.0,
        ack_timeout_s: float = 2.0,
    ) -> None:
        self.metrics.append(RecordedMetrics(dict(samples or {}), dict(counters or {}),
                                            dict(extra or {})))
