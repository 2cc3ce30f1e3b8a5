"""`freeze`: robot `robot`'s process is SIGSTOPped at at_s and SIGCONTed after duration_s
[s]; executed by the runner (orchestration.supervisor), inert in the transport filter."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fleet.faults.base import FaultSpec, Id, ProcessSignal, SFloat
from fleet.faults.checks import FaultScene, check_robot


class Freeze(FaultSpec):
    """SIGSTOP robot `robot`'s process at at_s, SIGCONT after duration_s [s] (runner)."""

    kind: Literal["freeze"] = "freeze"
    robot: Id
    duration_s: SFloat = Field(gt=0)

    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def check(self, scene: FaultScene, path: str) -> None:
        check_robot(self.robot, f"{path}.robot", scene)

    def signals(self) -> list[ProcessSignal]:
        at = float(self.at_s)
        return [ProcessSignal(at, "stop", str(self.robot)),
                ProcessSignal(at + float(self.duration_s), "cont", str(self.robot))]


KIND = Freeze
