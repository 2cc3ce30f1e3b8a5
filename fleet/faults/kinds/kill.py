"""`kill`: robot `robot`'s process is SIGKILLed at at_s [s]; executed by the runner
(orchestration.supervisor), inert in the transport filter. Its window lasts to the end of
the run."""

from __future__ import annotations

from typing import Literal

from fleet.faults.base import FaultSpec, Id, ProcessSignal
from fleet.faults.checks import FaultScene, check_robot


class Kill(FaultSpec):
    """SIGKILL robot `robot`'s process at at_s [s] (executed by the runner)."""

    kind: Literal["kill"] = "kill"
    robot: Id

    def check(self, scene: FaultScene, path: str) -> None:
        check_robot(self.robot, f"{path}.robot", scene)

    def signals(self) -> list[ProcessSignal]:
        return [ProcessSignal(float(self.at_s), "kill", str(self.robot))]


KIND = Kill
