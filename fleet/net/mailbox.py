"""The mailbox a process's worker thread waits on: the latest message of every slot, the
messages of each (tick, round) for lockstep waits, and a queue of events.

Slots are typed: `Slot(Command, "cmd", "r2")` names where the commands of robot r2 are kept,
and `latest`, `get` and `latest_at_most` of a `Slot[M]` return an `M` (or None), so callers
get the message type without a cast. Any other hashable key still works, untyped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, field
from typing import Any, Generic, NamedTuple, TypeVar, overload

from fleet.wire.messages import Message

M = TypeVar("M", bound=Message)
K = TypeVar("K", bound=Hashable)

# (slot, tick, round) of one tick-specific entry
_Entry = tuple[Hashable, int, int]


class Slot(NamedTuple, Generic[M]):
    """A typed mailbox key: messages of `model` of one kind from one source, e.g.
    Slot(Command, "cmd", "r2"). A tuple, so it hashes and compares as cheaply as one."""

    model: type[M]
    kind: str
    source: str = ""


def round_of(msg: Message) -> int:
    """The consensus round of a message, 0 for kinds that have none. Read from the model's
    field values: `getattr(msg, "round", 0)` on a pydantic model without the field goes
    through pydantic's __getattr__, which builds and raises an AttributeError: measured
    here at 26 us a call (85 us at load 40) against under 1 us this way, and it ran three
    times per neighbour message and tick."""
    return int(msg.__dict__.get("round", 0))


def _order(msg: Message) -> tuple[int, int]:
    """(tick, round) of a message: the order in which a slot's messages supersede."""
    return msg.tick, round_of(msg)


@dataclass
class Mailbox:
    """Thread-safe store of the latest messages by slot (e.g. Slot(State, "state", "r2")),
    with the tick and round they belong to, plus tick-specific entries for lockstep waits.

    Zenoh callbacks `put`; the process's worker thread `wait`s. No polling: waiters sleep on
    a condition variable. A put wakes them only when it completes what a `wait_settled` is
    waiting for (not on every message: each needless wake-up is a context switch, costly on
    a 2-core machine running the whole fleet); events, `settle` of an awaited entry and
    `notify` (deaths, stop) always wake."""

    _cond: threading.Condition = field(default_factory=threading.Condition)
    _latest: dict[Hashable, Message] = field(default_factory=dict)
    # slot -> (tick, round) -> message: a read looks at one slot's few entries only (a
    # scan of every slot's entries ran 6 times per neighbour and tick)
    _by_slot: dict[Hashable, dict[tuple[int, int], Message]] = field(default_factory=dict)
    # slot -> the newest message `forget_before` dropped: what `latest_at_most` falls back
    # on once a slot's recent entries are gone (never a message newer than the bound)
    _floor: dict[Hashable, Message] = field(default_factory=dict)
    _settled: set[_Entry] = field(default_factory=set)
    _events: list[object] = field(default_factory=list)
    # what each current wait_settled still misses (one set per waiting thread)
    _awaited: list[set[_Entry]] = field(default_factory=list)

    def _settle_locked(self, key: _Entry) -> None:
        self._settled.add(key)
        for outstanding in self._awaited:
            if key in outstanding:
                outstanding.discard(key)
                if not outstanding:
                    self._cond.notify_all()

    def put(self, slot: Hashable, msg: Message, rnd: int = 0) -> None:
        """Store `msg` as the (tick, rnd) entry of `slot` and, unless the slot already holds
        a later (tick, round), as its latest message."""
        with self._cond:
            prev = self._latest.get(slot)
            if prev is None or _order(prev) <= _order(msg):
                self._latest[slot] = msg
            entries = self._by_slot.get(slot)
            if entries is None:
                entries = self._by_slot[slot] = {}
            entries[(msg.tick, rnd)] = msg
            self._settle_locked((slot, msg.tick, rnd))

    def settle(self, slot: Hashable, tick: int, rnd: int = 0) -> None:
        """Mark a (slot, tick, round) as settled without a message (dropped by a fault)."""
        with self._cond:
            self._settle_locked((slot, tick, rnd))

    def push_event(self, event: object) -> None:
        with self._cond:
            self._events.append(event)
            self._cond.notify_all()

    @overload
    def latest(self, slot: Slot[M]) -> M | None: ...
    @overload
    def latest(self, slot: Hashable) -> Any: ...
    def latest(self, slot: Hashable) -> Any:
        """The message of `slot` with the highest (tick, round) so far, or None."""
        with self._cond:
            return self._latest.get(slot)

    @overload
    def get(self, slot: Slot[M], tick: int, rnd: int = 0) -> M | None: ...
    @overload
    def get(self, slot: Hashable, tick: int, rnd: int = 0) -> Any: ...
    def get(self, slot: Hashable, tick: int, rnd: int = 0) -> Any:
        """The message of `slot` for exactly (tick, rnd), or None."""
        with self._cond:
            entries = self._by_slot.get(slot)
            return None if entries is None else entries.get((tick, rnd))

    @overload
    def latest_at_most(self, slot: Slot[M], tick: int, rnd: int = 10**9) -> M | None: ...
    @overload
    def latest_at_most(self, slot: Hashable, tick: int, rnd: int = 10**9) -> Any: ...
    def latest_at_most(self, slot: Hashable, tick: int, rnd: int = 10**9) -> Any:
        """The newest message of `slot` whose (tick, round) <= (tick, rnd), or None.

        Unlike `latest`, the answer cannot depend on how far a faster peer has already got
        (e.g. another leader's ellipse of tick k while we need k-1), so lockstep runs stay
        deterministic even when the exact (tick, round) message was lost."""
        with self._cond:
            entries = self._by_slot.get(slot)
            if entries:
                exact = entries.get((tick, rnd))
                if exact is not None:
                    return exact
                best: Message | None = None
                best_key = (-(10**9), -1)
                for key, msg in entries.items():
                    if best_key < key <= (tick, rnd):
                        best, best_key = msg, key
                if best is not None:
                    return best
            # Not the slot's latest message: a faster peer's next one may already be in,
            # and whether it is depends on timing (a leader read None instead of another
            # leader's older ellipse in some lockstep runs and not in others).
            m = self._floor.get(slot)
            if m is not None and _order(m) <= (tick, rnd):
                return m
            return None

    def wait_settled(
        self,
        slots: Iterable[K],
        tick: int,
        rnd: int = 0,
        *,
        timeout_s: float,
        abort: Callable[[], bool] | None = None,
    ) -> list[K]:
        """Block until every (slot, tick, rnd) is settled (arrived or dropped), `abort()` is
        true, or the timeout. Returns the slots still unsettled."""
        want = [(s, tick, rnd) for s in slots]
        deadline = time.monotonic() + timeout_s
        with self._cond:
            outstanding: set[_Entry] = {w for w in want if w not in self._settled}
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

    def wait_event(
        self, timeout_s: float, abort: Callable[[], bool] | None = None
    ) -> list[object]:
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
            for slot, entries in self._by_slot.items():
                old = [key for key in entries if key[0] < tick]
                if old:
                    newest = max(old)
                    floor = self._floor.get(slot)
                    if floor is None or _order(floor) < newest:
                        self._floor[slot] = entries[newest]
                    for key in old:
                        del entries[key]
            self._settled = {k for k in self._settled if k[1] >= tick}

    def notify(self) -> None:
        with self._cond:
            self._cond.notify_all()
