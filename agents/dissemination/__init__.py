"""How a robot's tick moves information (docs/DESIGN.md "Dissemination"): one strategy
object per mode, chosen where the robot supervises its role, the State outbox and the pose
callback."""

from agents.dissemination.context import Knowledge, RobotIo, Tick
from agents.dissemination.outbox import PoseInbox, StateOutbox
from agents.dissemination.schedule import Phase, Schedule
from agents.dissemination.strategies import (
    AllPairs,
    ConsensusLeader,
    ConsensusMember,
    DirectLeader,
    DirectMember,
    LoneGroup,
    Strategy,
    choose,
)

__all__ = ["AllPairs", "ConsensusLeader", "ConsensusMember", "DirectLeader", "DirectMember",
           "Knowledge", "LoneGroup", "Phase", "PoseInbox", "RobotIo", "Schedule",
           "StateOutbox", "Strategy", "Tick", "choose"]
