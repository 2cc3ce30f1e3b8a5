"""`link_outage`: one link down from at_s for duration_s [s]: a formation-graph edge
(`edge = [a, b]`: state and consensus between robots a and b), a leader pair
(`leaders = [g1, g2]`: the leader ellipses between groups g1 and g2) or a leader-to-member
link (`member = r`: the dissemination of r's group leader to r); `direction` both, forward
(first to second as written) or backward. Every message on the link is lost."""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar, Literal

from pydantic import Field

from fleet.faults.base import LOSE, FaultSpec, Id, Pair, Probe, SFloat, Verdict
from fleet.faults.checks import FaultScene, check_edge, check_leaders, check_member
from fleet.faults.selectors import Selector


class LinkOutage(FaultSpec):
    """One link down from at_s for duration_s [s]: give exactly one of edge, leaders, member."""

    kind: Literal["link_outage"] = "link_outage"
    duration_s: SFloat = Field(gt=0)
    edge: Pair | None = None
    leaders: Pair | None = None
    member: Id | None = None
    direction: Literal["both", "forward", "backward"] = "both"

    spec_aliases: ClassVar[Mapping[str, str]] = {"dir": "direction"}

    def selectors(self) -> list[Selector]:
        return [outage_selector(self)]

    def verdict(self, probe: Probe) -> Verdict:
        return LOSE

    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def check(self, scene: FaultScene, path: str) -> None:
        given = [n for n in ("edge", "leaders", "member") if getattr(self, n) is not None]
        if len(given) != 1:
            raise scene.fail(path, "a link_outage needs exactly one of edge, leaders, member "
                             f"(got {given or 'none'})")
        if self.edge is not None:
            check_edge(self.edge, f"{path}.edge", scene)
        if self.leaders is not None:
            check_leaders(self.leaders, f"{path}.leaders", scene)
        if self.member is not None:
            check_member(self.member, f"{path}.member", scene)


def outage_selector(f: LinkOutage) -> Selector:
    """The directed links a link outage takes down."""
    if f.edge is not None:
        return Selector("edge", f.edge[0], f.edge[1], f.direction)
    if f.leaders is not None:
        return Selector("leaders", f.leaders[0], f.leaders[1], f.direction)
    return Selector("member", f.member or "")


KIND = LinkOutage
