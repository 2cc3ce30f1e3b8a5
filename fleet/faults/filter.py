"""The transport fault filter every receiving process runs (fleet.net.Node calls it), and the
delay line that holds back delayed messages (docs/FAULTS.md).

Faults act on the RECEIVER side of every subscription, on simulated time: a message is inside
a fault's window when its `stamp` is. A drop decision is a pure function of (seed, fault
index, category, sender, receiver, seq, tick, round), so lockstep runs with seeded faults are
deterministic. Nothing here imports Zenoh.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from fleet.faults.base import FaultSpec, Probe
from fleet.faults.schema import format_spec
from fleet.faults.selectors import Selector

if TYPE_CHECKING:
    from fleet.wire.messages import Message


class _GroupLike(Protocol):
    @property
    def id(self) -> str: ...


class ScenarioLike(Protocol):
    """What `injector_for` reads of a resolved scenario (fleet.scenario.Scenario is one)."""

    @property
    def seed(self) -> int: ...

    @property
    def faults(self) -> Sequence[FaultSpec]: ...

    def robot_ids(self) -> list[str]: ...

    def group_of(self, robot_id: str) -> _GroupLike: ...


# How far back (simulated seconds) each fault keeps per-stamp counts.
_RECENT_S = 1.0


@dataclass
class _Active:
    index: int
    fault: FaultSpec
    selectors: list[Selector]
    start_s: float
    end_s: float
    seed: int
    considered: int = 0
    dropped: int = 0
    delayed: int = 0
    # counts of the most recent stamps: the run's last tick races with Control(stop) (some
    # processes see it, some not), so the report leaves messages stamped at the end out
    recent: dict[float, list[int]] = field(default_factory=dict)

    def count(self, t: float, dropped: bool, delayed: bool) -> None:
        self.considered += 1
        self.dropped += int(dropped)
        self.delayed += int(delayed)
        slot = self.recent.setdefault(round(t, 6), [0, 0, 0])
        slot[0] += 1
        slot[1] += int(dropped)
        slot[2] += int(delayed)
        if len(self.recent) > 64:
            newest = max(self.recent)
            for k in [k for k in self.recent if k < newest - _RECENT_S]:
                del self.recent[k]


class FaultInjector:
    """The transport fault filter of one process (implements fleet.net.FaultFilter).

    receiver: this process's name ('robot-r1', 'plant', ...); groups: robot id -> group id;
    seed: the scenario seed (a random_loss fault may override it). Thread-safe: Zenoh
    callbacks of several subscriptions call `admit` concurrently."""

    def __init__(self, faults: Iterable[FaultSpec], *, receiver: str,
                 groups: Mapping[str, str], seed: int) -> None:
        self.receiver = receiver
        self.groups = dict(groups)
        self.seed = seed
        self._lock = threading.Lock()
        self._active: list[_Active] = []
        self.now_s = 0.0  # latest simulated time seen in a message stamp [s]
        for f in faults:
            self.add(f)  # index = position in the scenario's faults (kill/freeze inert here)

    def add(self, fault: FaultSpec, start_s: float | None = None) -> int:
        """Apply `fault` (from start_s if given, e.g. the current time of a runtime
        injection; never before the fault's own at_s). Returns its index."""
        with self._lock:
            idx = len(self._active)
            start = fault.at_s if start_s is None else max(fault.at_s, start_s)
            self._active.append(_Active(idx, fault, fault.selectors(), start, fault.end_s(),
                                        fault.filter_seed(self.seed)))
            return idx

    def admit(self, category: str, sender: str, receiver: str, msg: Message) -> float | None:
        """None = drop, 0.0 = deliver now, > 0 = deliver that many simulated seconds late."""
        t = float(msg.stamp)
        delay = 0.0
        drop = False
        with self._lock:
            if t > self.now_s:
                self.now_s = t
            # Every active fault decides on its own (no early exit), so each one's counts
            # measure exactly its links and window even where faults overlap.
            for a in self._active:
                if not (a.start_s <= t < a.end_s) or not a.selectors:
                    continue
                if not any(s.matches(category, sender, receiver, self.groups)
                           for s in a.selectors):
                    continue
                v = a.fault.verdict(Probe(category, sender, receiver, msg.seq, msg.tick,
                                          int(getattr(msg, "round", 0)), a.index, a.seed))
                a.count(t, v.lost, v.delay_s > 0)
                delay += v.delay_s
                drop = drop or v.lost
        return None if drop else delay

    def stats(self) -> list[dict[str, Any]]:
        """Per fault: index, kind, spec, start_s, considered, dropped, delayed (this process),
        and `recent`: [stamp, considered, dropped, delayed] of the last second of stamps."""
        with self._lock:
            return [
                {"index": a.index, "kind": a.fault.kind, "spec": format_spec(a.fault),
                 "start_s": a.start_s, "considered": a.considered, "dropped": a.dropped,
                 "delayed": a.delayed,
                 "recent": [[k, *v] for k, v in sorted(a.recent.items())]}
                for a in self._active
            ]


def injector_for(scn: ScenarioLike, receiver: str) -> FaultInjector:
    """The fault filter of process `receiver` for the scenario's transport-level faults."""
    groups = {rid: scn.group_of(rid).id for rid in scn.robot_ids()}
    return FaultInjector(scn.faults, receiver=receiver, groups=groups, seed=scn.seed)


class DelayLine:
    """Messages held back by a `delay` fault until the receiver's clock reaches their release
    time [s of simulated time]. Thread-safe; `due` hands them back oldest release first (ties
    in arrival order, which is deterministic per link)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._held: list[tuple[float, int, Callable[[Any], None], Any]] = []
        self._n = 0

    def hold(self, release_s: float, deliver: Callable[[Any], None], msg: Any) -> None:
        with self._lock:
            self._held.append((release_s, self._n, deliver, msg))
            self._n += 1

    def due(self, now_s: float) -> list[tuple[Callable[[Any], None], Any]]:
        """Remove and return (deliver, msg) of everything released at or before now_s."""
        with self._lock:
            if not self._held:  # the usual case, three times per robot and tick
                return []
            out = sorted((h for h in self._held if h[0] <= now_s + 1e-9),
                         key=lambda h: (h[0], h[1]))
            if out:
                self._held = [h for h in self._held if h[0] > now_s + 1e-9]
        return [(h[2], h[3]) for h in out]

    def __len__(self) -> int:
        with self._lock:
            return len(self._held)
