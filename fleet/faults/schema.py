"""Fault specifications: their schema, the link sets (selectors) they act on and the compact
command-line syntax (docs/FAULTS.md). Nothing here knows a scenario: the checks of faults
against one live in fleet.scenario.fault_checks.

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
  executed by the runner, not by the transport filter (fleet.faults.filter).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Strict, Tag

from fleet.errors import ScenarioError
from fleet.wire.keys import Category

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


class ConfigModel(BaseModel):
    """The base of every model of a run's configuration (the faults here, every part of a
    scenario in fleet.scenario.schema): the one place of two rules. An unknown key is an
    error (no silent default for a typo), and every float field, wherever it sits (a scalar,
    an element of a pose, a list or an optional), must be a finite number: TOML and JSON spell
    inf and nan, and no quantity of a run (a time, a rate, a gain, a position) has a meaning
    for them (pydantic error type `finite_number`)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class _FaultBase(ConfigModel):
    model_config = ConfigDict(frozen=True)  # merged with ConfigModel's rules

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
