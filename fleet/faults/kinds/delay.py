"""`delay`: every message on `links` is delivered delay_s [s of simulated time] late, from
at_s for duration_s [s] (None: to the end). The receiver holds it in its DelayLine
(fleet.faults.filter); delays of overlapping faults add."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar, Literal

from pydantic import Field

from fleet.faults.base import FaultSpec, Probe, SFloat, Verdict
from fleet.faults.checks import FaultScene, check_links
from fleet.faults.selectors import Selector, parse_selector


class Delay(FaultSpec):
    """Deliver messages on `links` delay_s [s of simulated time] late."""

    kind: Literal["delay"] = "delay"
    delay_s: SFloat = Field(gt=0)
    links: list[str] = Field(default=["all"], min_length=1)
    duration_s: SFloat | None = Field(default=None, gt=0)

    spec_aliases: ClassVar[Mapping[str, str]] = {"s": "delay_s", "delay": "delay_s"}

    def selectors(self) -> list[Selector]:
        return [parse_selector(s) for s in self.links]

    def verdict(self, probe: Probe) -> Verdict:
        return Verdict(delay_s=self.delay_s)

    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.at_s + self.duration_s

    def check(self, scene: FaultScene, path: str) -> None:
        check_links(self.links, path, scene)


KIND = Delay
