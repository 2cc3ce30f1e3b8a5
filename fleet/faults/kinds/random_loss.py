"""`random_loss`: each message on `links` is lost with probability `p`, from at_s for
duration_s [s] (None: to the end). The draw is the message's own uniform number
(fleet.faults.base.uniform_draw) with the fault's seed (None: the scenario's), so lockstep
runs lose the same messages. The report checks the measured rate against p (binomial)."""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field

from fleet.faults.base import DELIVER, LOSE, FaultSpec, Probe, SFloat, SInt, Verdict
from fleet.faults.checks import FaultScene, check_links
from fleet.faults.selectors import Selector, parse_selector


class RandomLoss(FaultSpec):
    """Drop each message on `links` with probability p, from at_s for duration_s [s] (None:
    to the end). seed: None = the scenario's seed."""

    kind: Literal["random_loss"] = "random_loss"
    p: SFloat = Field(ge=0, le=1)
    links: list[str] = Field(default=["all"], min_length=1)
    duration_s: SFloat | None = Field(default=None, gt=0)
    seed: SInt | None = Field(default=None, ge=0)

    def selectors(self) -> list[Selector]:
        return [parse_selector(s) for s in self.links]

    def verdict(self, probe: Probe) -> Verdict:
        return LOSE if probe.uniform() < self.p else DELIVER

    def filter_seed(self, scenario_seed: int) -> int:
        return scenario_seed if self.seed is None else int(self.seed)

    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.at_s + self.duration_s

    def check(self, scene: FaultScene, path: str) -> None:
        check_links(self.links, path, scene)

    def report(self, considered: int, dropped: int, delayed: int) -> dict[str, Any]:
        return {"loss": binomial_check(self.p, considered, dropped)}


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


KIND = RandomLoss
