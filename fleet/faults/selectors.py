"""The link sets faults act on: the categories that travel over a modelled network link, the
`Selector` of a set of directed links and the `links` syntax (docs/FAULTS.md, "Kinds")."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from fleet.wire.keys import Category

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
