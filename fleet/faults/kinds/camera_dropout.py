"""`camera_dropout`: robot `robot` receives no camera pose from at_s for duration_s [s]. It
acts at the robot's pose subscription, so the robot still learns that the tick happened
(docs/FAULTS.md, "How faults act")."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fleet.faults.base import LOSE, FaultSpec, Id, Probe, SFloat, Verdict
from fleet.faults.checks import FaultScene, check_robot
from fleet.faults.selectors import Selector


class CameraDropout(FaultSpec):
    """Robot `robot` gets no camera pose from at_s for duration_s [s]."""

    kind: Literal["camera_dropout"] = "camera_dropout"
    robot: Id
    duration_s: SFloat = Field(gt=0)

    def selectors(self) -> list[Selector]:
        return [Selector("camera", self.robot)]

    def verdict(self, probe: Probe) -> Verdict:
        return LOSE

    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def check(self, scene: FaultScene, path: str) -> None:
        check_robot(self.robot, f"{path}.robot", scene)


KIND = CameraDropout
