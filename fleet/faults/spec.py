"""Injected faults: their schema, the compact command-line syntax, the transport-layer filter
that applies them, and the pure measurements that go into report.json (docs/FAULTS.md).

Kinds (the `kind` field discriminates):

- `link_outage`: one link down from `at_s` for `duration_s` [s]: a formation-graph edge
  (`edge = [a, b]`: state and consensus between robots a and b), a leader pair
  (`leaders = [g1, g2]`: the leader ellipses between groups g1 and g2) or a leader-to-member
  link (`member = r`: the dissemination of r's group leader to r); `direction` both, forward
  (first to second as written) or backward.
- `random_loss`: each message on `links` is dropped with probability `p`, seeded.
- `delay`: messages on `links` are delivered `delay_s` [s of simulated time] late.
- `camera_dropout`: robot `robot` receives no camera pose for a while.
- `kill`, `freeze`: a robot process is SIGKILLed / SIGSTOPped (then SIGCONTed) at `at_s`;
  executed by the runner, not by this filter.

Faults act on the RECEIVER side of every subscription (fleet.net.Node), on simulated
time: a message is inside a fault's window when its `stamp` is. A drop decision is a pure
function of (seed, fault index, category, sender, receiver, seq, tick, round), so lockstep
runs with seeded faults are deterministic. Nothing here imports Zenoh.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Strict, Tag

from fleet.errors import ScenarioError
from fleet.wire.keys import Category

if TYPE_CHECKING:
    from fleet.scenario import Scenario
    from fleet.wire.messages import Message, ProcessMetrics

FloatArray = NDArray[np.float64]

_SFloat = Annotated[float, Strict()]
_SInt = Annotated[int, Strict()]
_Id = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]
_Pair = tuple[_Id, _Id]

FAULT_KINDS = ("link_outage", "random_loss", "delay", "camera_dropout", "kill", "freeze")
# Faults that the transport filter applies (kill/freeze act on OS processes).
LINK_KINDS = ("link_outage", "random_loss", "delay", "camera_dropout")

# Categories that travel over a modelled network link. Ground truth (physics), control,
# metrics and telemetry (instrumentation) are never faulted.
LINK_CATEGORIES: tuple[str, ...] = (
    Category.POSE.value,
    Category.STATE.value,
    Category.CONSENSUS.value,
    Category.ELLIPSE.value,
    Category.DISSEMINATION.value,
    Category.COMMAND.value,
    Category.ALL_PAIRS.value,
)
# Short names accepted in `category:NAME` selectors.
CATEGORY_ALIASES: dict[str, str] = {
    "pose": Category.POSE.value,
    "state": Category.STATE.value,
    "consensus": Category.CONSENSUS.value,
    "ellipse": Category.ELLIPSE.value,
    "dissemination": Category.DISSEMINATION.value,
    "command": Category.COMMAND.value,
    "allpairs": Category.ALL_PAIRS.value,
    **{c: c for c in LINK_CATEGORIES},
}
_EDGE_CATS = (Category.STATE.value, Category.CONSENSUS.value)
_GROUP_CATS = (Category.STATE.value, Category.CONSENSUS.value, Category.DISSEMINATION.value)


class _FaultBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    at_s: _SFloat = Field(default=0.0, ge=0)


class LinkOutage(_FaultBase):
    """One link down from at_s for duration_s [s]: give exactly one of edge, leaders, member."""

    kind: Literal["link_outage"] = "link_outage"
    duration_s: _SFloat = Field(gt=0)
    edge: _Pair | None = None
    leaders: _Pair | None = None
    member: _Id | None = None
    direction: Literal["both", "forward", "backward"] = "both"


class RandomLoss(_FaultBase):
    """Drop each message on `links` with probability p, from at_s for duration_s [s] (None:
    to the end). seed: None = the scenario's seed."""

    kind: Literal["random_loss"] = "random_loss"
    p: _SFloat = Field(ge=0, le=1)
    links: list[str] = Field(default=["all"], min_length=1)
    duration_s: _SFloat | None = Field(default=None, gt=0)
    seed: _SInt | None = Field(default=None, ge=0)


class Delay(_FaultBase):
    """Deliver messages on `links` delay_s [s of simulated time] late."""

    kind: Literal["delay"] = "delay"
    delay_s: _SFloat = Field(gt=0)
    links: list[str] = Field(default=["all"], min_length=1)
    duration_s: _SFloat | None = Field(default=None, gt=0)


class CameraDropout(_FaultBase):
    """Robot `robot` gets no camera pose from at_s for duration_s [s]."""

    kind: Literal["camera_dropout"] = "camera_dropout"
    robot: _Id
    duration_s: _SFloat = Field(gt=0)


class Kill(_FaultBase):
    """SIGKILL robot `robot`'s process at at_s [s] (executed by the runner)."""

    kind: Literal["kill"] = "kill"
    robot: _Id


class Freeze(_FaultBase):
    """SIGSTOP robot `robot`'s process at at_s, SIGCONT after duration_s [s] (runner)."""

    kind: Literal["freeze"] = "freeze"
    robot: _Id
    duration_s: _SFloat = Field(gt=0)


def _kind_of(value: Any) -> str | None:
    kind = value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)
    return kind if isinstance(kind, str) else None


Fault = Annotated[
    Annotated[LinkOutage, Tag("link_outage")]
    | Annotated[RandomLoss, Tag("random_loss")]
    | Annotated[Delay, Tag("delay")]
    | Annotated[CameraDropout, Tag("camera_dropout")]
    | Annotated[Kill, Tag("kill")]
    | Annotated[Freeze, Tag("freeze")],
    Discriminator(_kind_of),
]
AnyFault = LinkOutage | RandomLoss | Delay | CameraDropout | Kill | Freeze


def end_time(f: AnyFault) -> float:
    """End of a fault's window [s] (inf when it lasts to the end of the run; a kill lasts)."""
    d = getattr(f, "duration_s", None)
    return math.inf if d is None else f.at_s + d


# ----------------------------------------------------------------------------- selectors


@dataclass(frozen=True)
class Selector:
    """A set of directed links. `what` is all | category | group | robot | edge | leaders |
    member | camera; a, b its arguments; direction for edge/leaders."""

    what: str
    a: str = ""
    b: str = ""
    direction: str = "both"

    def matches(self, category: str, sender: str, receiver: str, groups: Mapping[str, str]
                ) -> bool:
        """Whether a message of `category` from `sender` (the peer label of the receiver's
        subscription: a robot id, 'leader:<g>', 'camera', 'plant', ...) to the process
        `receiver` ('robot-<id>', 'plant', ...) is on one of these links."""
        if category not in LINK_CATEGORIES:
            return False
        dst = receiver.removeprefix("robot-") if receiver.startswith("robot-") else None
        w = self.what
        if w == "all":
            return True
        if w == "category":
            return category == self.a
        if w == "group":
            if category not in _GROUP_CATS or dst is None or groups.get(dst) != self.a:
                return False
            return sender == f"leader:{self.a}" or groups.get(sender) == self.a
        if w == "robot":
            return dst == self.a or sender == self.a
        if w == "camera":
            return category == Category.POSE.value and dst == self.a
        if w == "member":
            return (category == Category.DISSEMINATION.value and dst == self.a
                    and sender == f"leader:{groups.get(self.a)}")
        if w == "edge":
            if category not in _EDGE_CATS or dst is None:
                return False
            fwd = sender == self.a and dst == self.b
            bwd = sender == self.b and dst == self.a
        elif w == "leaders":
            if category != Category.ELLIPSE.value or dst is None:
                return False
            fwd = sender == f"leader:{self.a}" and groups.get(dst) == self.b
            bwd = sender == f"leader:{self.b}" and groups.get(dst) == self.a
        else:
            return False
        if self.direction == "forward":
            return fwd
        if self.direction == "backward":
            return bwd
        return fwd or bwd


def split_pair(text: str) -> tuple[str, str] | None:
    """'r1-r2' (exactly one '-') or 'r1~r2' -> ('r1', 'r2'); None when ambiguous/malformed."""
    sep = "~" if "~" in text else "-"
    parts = text.split(sep)
    if len(parts) != 2 or not parts[0] or not parts[1]:
        return None
    return parts[0], parts[1]


def parse_selector(text: str) -> Selector:
    """One `links` entry: all | category:NAME | group:G | robot:R | camera:R | member:R |
    edge:A-B | leaders:G1-G2. ValueError with the rule on bad syntax."""
    if text == "all":
        return Selector("all")
    what, sep, arg = text.partition(":")
    if not sep or not arg:
        raise ValueError(
            "must be all, category:NAME, group:G, robot:R, camera:R, member:R, edge:A-B or "
            "leaders:G1-G2"
        )
    if what == "category":
        if arg not in CATEGORY_ALIASES:
            raise ValueError(f"unknown category (one of {sorted(set(CATEGORY_ALIASES))})")
        return Selector("category", CATEGORY_ALIASES[arg])
    if what in ("group", "robot", "camera", "member"):
        return Selector(what, arg)
    if what in ("edge", "leaders"):
        pair = split_pair(arg)
        if pair is None:
            raise ValueError(f"{what} needs two ids as A-B (or A~B when ids contain '-')")
        return Selector(what, pair[0], pair[1])
    raise ValueError(f"unknown link set {what!r}")


def outage_selector(f: LinkOutage) -> Selector:
    """The directed links a link outage takes down."""
    if f.edge is not None:
        return Selector("edge", f.edge[0], f.edge[1], f.direction)
    if f.leaders is not None:
        return Selector("leaders", f.leaders[0], f.leaders[1], f.direction)
    return Selector("member", f.member or "")


def selectors_of(f: AnyFault) -> list[Selector]:
    """The link sets a transport-level fault acts on ([] for kill/freeze)."""
    if isinstance(f, LinkOutage):
        return [outage_selector(f)]
    if isinstance(f, RandomLoss | Delay):
        return [parse_selector(s) for s in f.links]
    if isinstance(f, CameraDropout):
        return [Selector("camera", f.robot)]
    return []


# ------------------------------------------------------------------ validation vs scenario


def check_faults(scn: Scenario, fail: Callable[..., ScenarioError], first: int = 0) -> None:
    """Cross-field rules of `scn.faults` (robots, edges, leader pairs, link sets exist).
    `fail(path, rule, value)` builds the error; `first` offsets the reported indices."""
    robots = {rid: scn.group_of(rid).id for rid in scn.robot_ids()}
    groups = {g.id: g for g in scn.groups}
    for i, f in enumerate(scn.faults[first:], start=first):
        p = f"faults[{i}]"
        if isinstance(f, CameraDropout | Kill | Freeze) and f.robot not in robots:
            raise fail(f"{p}.robot", f"unknown robot (robots {sorted(robots)})", f.robot)
        if isinstance(f, LinkOutage):
            given = [n for n in ("edge", "leaders", "member") if getattr(f, n) is not None]
            if len(given) != 1:
                raise fail(p, "a link_outage needs exactly one of edge, leaders, member "
                           f"(got {given or 'none'})")
            if f.edge is not None:
                _check_edge(f.edge, f"{p}.edge", robots, groups, fail)
            if f.leaders is not None:
                _check_leaders(f.leaders, f"{p}.leaders", scn, fail)
            if f.member is not None:
                _check_member(f.member, f"{p}.member", scn, robots, fail)
        if isinstance(f, RandomLoss | Delay):
            for j, text in enumerate(f.links):
                lp = f"{p}.links[{j}]"
                try:
                    sel = parse_selector(text)
                except ValueError as exc:
                    raise fail(lp, str(exc), text) from None
                if sel.what == "group" and sel.a not in groups:
                    raise fail(lp, f"unknown group (groups {sorted(groups)})", text)
                if sel.what in ("robot", "camera") and sel.a not in robots:
                    raise fail(lp, f"unknown robot (robots {sorted(robots)})", text)
                if sel.what == "member":
                    _check_member(sel.a, lp, scn, robots, fail)
                if sel.what == "edge":
                    _check_edge((sel.a, sel.b), lp, robots, groups, fail)
                if sel.what == "leaders":
                    _check_leaders((sel.a, sel.b), lp, scn, fail)


def _check_edge(edge: tuple[str, str], path: str, robots: Mapping[str, str],
                groups: Mapping[str, Any], fail: Callable[..., ScenarioError]) -> None:
    a, b = edge
    for end in (a, b):
        if end not in robots:
            raise fail(path, f"unknown robot {end!r} (robots {sorted(robots)})", list(edge))
    g = groups[robots[a]]
    if robots[b] != robots[a] or not any({a, b} == {x, y} for x, y in g.edge_list()):
        raise fail(path, "not an edge of a formation graph (give two graph neighbours)",
                   list(edge))


def _check_leaders(pair: tuple[str, str], path: str, scn: Scenario,
                   fail: Callable[..., ScenarioError]) -> None:
    ids = [g.id for g in scn.groups]
    for gid in pair:
        if gid not in ids:
            raise fail(path, f"unknown group {gid!r} (groups {ids})", list(pair))
    if pair[0] == pair[1]:
        raise fail(path, "a leader pair joins two different groups", list(pair))
    if scn.controller.inter_group != "leaders":
        raise fail(path, "leader ellipses only exist with controller.inter_group = leaders",
                   list(pair))


def _check_member(rid: str, path: str, scn: Scenario, robots: Mapping[str, str],
                  fail: Callable[..., ScenarioError]) -> None:
    if rid not in robots:
        raise fail(path, f"unknown robot (robots {sorted(robots)})", rid)
    g = scn.group_of(rid)
    if g.leader == rid:
        raise fail(path, "is its group's leader (a leader-to-member link needs a member)", rid)
    if (g.dissemination_path(scn.controller) != "direct" or len(scn.groups) < 2
            or scn.controller.inter_group != "leaders"):
        raise fail(path, f"group {g.id!r} has no leader-to-member dissemination link (it "
                   "exists on the direct path with more than one group)", rid)


# ------------------------------------------------------------------ compact command syntax

_KEY_ALIASES = {"at": "at_s", "for": "duration_s", "dir": "direction", "s": "delay_s",
                "duration": "duration_s", "delay": "delay_s"}
_PAIR_KEYS = ("edge", "leaders")


def parse_spec(text: str) -> dict[str, Any]:
    """A compact fault SPEC -> the same table a `[[faults]]` entry holds (not yet validated).

    `KIND:KEY=VALUE,KEY=VALUE...`, e.g. `link_outage:edge=r1-r2,at=15,for=5,dir=both`,
    `random_loss:p=0.2,links=all`, `delay:s=0.1,links=group:g1+category:command`,
    `camera_dropout:robot=r3,at=12,for=2`, `kill:robot=r2,at=15`,
    `freeze:robot=r2,at=15,for=3`. Aliases: at=at_s, for=duration_s, dir=direction,
    s=delay_s; links are joined with '+'; pairs are A-B (A~B when ids contain '-')."""
    spec = text.strip()
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    if kind not in FAULT_KINDS:
        raise ScenarioError(f"--fault {text!r}: kind {kind!r} must be one of {list(FAULT_KINDS)}")
    out: dict[str, Any] = {"kind": kind}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not eq or not key or not raw:
            raise ScenarioError(f"--fault {text!r}: {item!r} must be KEY=VALUE")
        key = _KEY_ALIASES.get(key, key)
        if key in out:
            raise ScenarioError(f"--fault {text!r}: {key} given twice")
        value: Any
        if key in _PAIR_KEYS:
            pair = split_pair(raw)
            if pair is None:
                raise ScenarioError(
                    f"--fault {text!r}: {key} = {raw!r}: must be A-B (A~B when ids contain '-')"
                )
            value = list(pair)
        elif key == "links":
            value = [s for s in raw.split("+") if s]
        elif key == "seed":
            try:
                value = int(raw)
            except ValueError:
                raise ScenarioError(f"--fault {text!r}: seed = {raw!r}: must be an integer"
                                    ) from None
        elif key in ("at_s", "duration_s", "delay_s", "p"):
            try:
                value = float(raw)
            except ValueError:
                raise ScenarioError(f"--fault {text!r}: {key} = {raw!r}: must be a number"
                                    ) from None
        else:
            value = raw
        out[key] = value
    return out


def format_spec(f: AnyFault) -> str:
    """The compact SPEC of a fault (inverse of parse_spec up to aliases and defaults)."""
    parts: list[str] = []
    for key, value in f.model_dump(exclude_defaults=True).items():
        if key == "kind" or value is None:
            continue
        if isinstance(value, list | tuple):
            value = ("+" if key == "links" else "-").join(str(v) for v in value)
        parts.append(f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}")
    return f"{f.kind}:" + ",".join(parts)


# ------------------------------------------------------------------------ the filter (pure)


def uniform_draw(seed: int, index: int, category: str, sender: str, receiver: str,
                 seq: int, tick: int, rnd: int) -> float:
    """A uniform number in [0, 1) that depends only on its arguments (BLAKE2b), so a drop
    decision never depends on arrival order or on any other link."""
    key = f"{seed}|{index}|{category}|{sender}|{receiver}|{seq}|{tick}|{rnd}".encode()
    digest = hashlib.blake2b(key, digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


# How far back (simulated seconds) each fault keeps per-stamp counts.
_RECENT_S = 1.0


@dataclass
class _Active:
    index: int
    fault: AnyFault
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

    def __init__(self, faults: Iterable[AnyFault], *, receiver: str,
                 groups: Mapping[str, str], seed: int) -> None:
        self.receiver = receiver
        self.groups = dict(groups)
        self.seed = seed
        self._lock = threading.Lock()
        self._active: list[_Active] = []
        self.now_s = 0.0  # latest simulated time seen in a message stamp [s]
        for f in faults:
            self.add(f)  # index = position in the scenario's faults (kill/freeze inert here)

    def add(self, fault: AnyFault, start_s: float | None = None) -> int:
        """Apply `fault` (from start_s if given, e.g. the current time of a runtime
        injection; never before the fault's own at_s). Returns its index."""
        with self._lock:
            idx = len(self._active)
            start = fault.at_s if start_s is None else max(fault.at_s, start_s)
            seed = getattr(fault, "seed", None)
            self._active.append(_Active(
                idx, fault, selectors_of(fault), start, end_time(fault),
                self.seed if seed is None else int(seed),
            ))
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
                f = a.fault
                lost = late = False
                if isinstance(f, LinkOutage | CameraDropout):
                    lost = True
                elif isinstance(f, RandomLoss):
                    u = uniform_draw(a.seed, a.index, category, sender, receiver, msg.seq,
                                     msg.tick, int(getattr(msg, "round", 0)))
                    lost = u < f.p
                elif isinstance(f, Delay):
                    late = True
                    delay += f.delay_s
                a.count(t, lost, late)
                drop = drop or lost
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


def injector_for(scn: Scenario, receiver: str) -> FaultInjector:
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
            out = sorted((h for h in self._held if h[0] <= now_s + 1e-9),
                         key=lambda h: (h[0], h[1]))
            if out:
                self._held = [h for h in self._held if h[0] > now_s + 1e-9]
        return [(h[2], h[3]) for h in out]

    def __len__(self) -> int:
        with self._lock:
            return len(self._held)


# ----------------------------------------------------------------- measurement (pure)


def fault_windows(faults: Sequence[AnyFault], sim_end_s: float,
                  starts: Mapping[int, float] | None = None) -> list[dict[str, Any]]:
    """Every fault's window {index, kind, spec, start_s, end_s} [s], clipped to the run
    (end_s = sim_end_s for open-ended faults and kills). `starts` overrides start times
    (runtime injections start when they were received)."""
    out = []
    for i, f in enumerate(faults):
        start = f.at_s if starts is None or i not in starts else max(f.at_s, starts[i])
        end = min(end_time(f), sim_end_s) if not isinstance(f, Kill) else sim_end_s
        out.append({"index": i, "kind": f.kind, "spec": format_spec(f),
                    "start_s": round(start, 9), "end_s": round(max(start, end), 9)})
    return out


def in_windows(t: FloatArray, windows: Sequence[Mapping[str, Any]]) -> NDArray[np.bool_]:
    """Mask (T,) of the times t (T,) [s] inside any window [start_s, end_s]."""
    mask = np.zeros(np.shape(t), dtype=bool)
    for w in windows:
        mask |= (t >= w["start_s"]) & (t <= w["end_s"])
    return mask


def split_margins(t: FloatArray, min_h: Mapping[str, FloatArray], edge_error: FloatArray,
                  windows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Safety margins inside and outside the fault windows, from the SafetyMonitor's series:
    t (T,) [s], min_h family -> (T,) (NaN where absent), edge_error (T, E) = |d - a| [m].
    Returns {"inside"|"outside": {samples, duration_s, min_h: {family: min or None},
    formation_max_abs_error_m}}."""
    mask = in_windows(t, windows)
    out: dict[str, dict[str, Any]] = {}
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    for name, m in (("inside", mask), ("outside", ~mask)):
        fam = {}
        for k, v in min_h.items():
            vals = np.asarray(v)[m]
            vals = vals[np.isfinite(vals)]
            fam[k] = float(vals.min()) if vals.size else None
        err = np.asarray(edge_error)[m]
        err = err[np.isfinite(err)] if err.size else err
        out[name] = {
            "samples": int(m.sum()),
            "duration_s": round(float(m.sum()) * dt, 6),
            "min_h": fam,
            "formation_max_abs_error_m": float(err.max()) if err.size else None,
        }
    return out


def binomial_check(p: float, considered: int, dropped: int, z: float = 4.0) -> dict[str, Any]:
    """Configured vs measured drop rate: tolerance z * sqrt(p (1 - p) / n) + 1 / n."""
    if considered == 0:
        return {"configured_p": p, "considered": 0, "dropped": dropped, "measured_p": None,
                "tolerance": None, "within_tolerance": None}
    measured = dropped / considered
    tol = z * math.sqrt(p * (1.0 - p) / considered) + 1.0 / considered
    return {"configured_p": p, "considered": considered, "dropped": dropped,
            "measured_p": round(measured, 6), "tolerance": round(tol, 6),
            "within_tolerance": abs(measured - p) <= tol}


def dropped_by_link(metrics: Mapping[str, ProcessMetrics]) -> dict[str, dict[str, int]]:
    """'sender->receiver' -> {category: dropped messages}, from every process's counters."""
    out: dict[str, dict[str, int]] = {}
    for name, m in sorted(metrics.items()):
        for tc in m.traffic:
            if tc.direction == "dropped" and tc.messages:
                slot = out.setdefault(f"{tc.peer}->{name}", {})
                slot[tc.category] = slot.get(tc.category, 0) + tc.messages
    return out


def faults_report(faults: Sequence[AnyFault], metrics: Mapping[str, ProcessMetrics],
                  series: Mapping[str, Any], edge_a: FloatArray, sim_end_s: float,
                  starts: Mapping[int, float] | None = None) -> dict[str, Any]:
    """report.json's `faults` section: windows, drops per link, per-fault counts (summed over
    processes) with the binomial check of random losses, margins inside/outside windows.
    series: SafetyMonitor.time_series(); edge_a (E,) desired distances [m]."""
    windows = fault_windows(faults, sim_end_s, starts)
    totals: dict[int, dict[str, int]] = {}
    names = ("considered", "dropped", "delayed")
    for m in metrics.values():
        for s in m.extra.get("faults", []) or []:
            tot = totals.setdefault(int(s["index"]), dict.fromkeys(names, 0))
            for k in names:
                tot[k] += int(s.get(k, 0))
            # messages stamped at the run's end race with the stop: left out (deterministic)
            for stamp, *counts in s.get("recent", []):
                if stamp >= sim_end_s - 1e-6:
                    for k, c in zip(names, counts, strict=True):
                        tot[k] -= int(c)
    per_fault = []
    for i, f in enumerate(faults):
        tot = totals.get(i, {"considered": 0, "dropped": 0, "delayed": 0})
        entry: dict[str, Any] = {"index": i, "kind": f.kind, "spec": format_spec(f), **tot}
        if isinstance(f, RandomLoss):
            entry["loss"] = binomial_check(f.p, tot["considered"], tot["dropped"])
        per_fault.append(entry)
    t = np.asarray(series.get("t", np.zeros(0)), dtype=float)
    ed = np.asarray(series.get("edge_distance", np.zeros((len(t), 0))), dtype=float)
    err = np.abs(ed - np.asarray(edge_a, dtype=float)[None, :]) if ed.size else ed
    margins = split_margins(t, series.get("min_h", {}), err, windows) if len(t) else {}
    return {
        "count": len(faults),
        "windows": windows,
        "per_fault": per_fault,
        "dropped_by_link": dropped_by_link(metrics),
        "margins": margins,
    }


def validate_fault(scn: Scenario, payload: Mapping[str, Any], source: str = "injected fault"
                   ) -> AnyFault:
    """A fault injected at run time: payload {"spec": SPEC} or {"fault": {table}}, validated
    with exactly the rules of a `[[faults]]` entry of `scn`. ScenarioError when invalid."""
    if isinstance(payload.get("spec"), str):
        data = parse_spec(payload["spec"])
    elif isinstance(payload.get("fault"), dict):
        data = dict(payload["fault"])
    else:
        raise ScenarioError(f"{source}: payload needs 'spec' (a string) or 'fault' (a table)")
    from fleet.scenario import scenario_from_data  # scenario imports this module

    whole = scn.model_dump(mode="json")
    whole["faults"] = [*whole.get("faults", []), data]
    checked = scenario_from_data(whole, source)
    return checked.faults[-1]
