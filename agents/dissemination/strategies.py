"""The dissemination strategies: how one robot's tick moves the group's and the other
groups' information, one class per mode (docs/DESIGN.md "Dissemination").

- `LoneGroup`: no other group (and the leader scheme): State, the centroid consensus, the
  neighbours.
- `DirectLeader` / `DirectMember`: the leader is a graph neighbour of every member; it
  reads the other leaders' ellipses of tick k-1 and sends them in one Dissemination.
- `ConsensusLeader` / `ConsensusMember`: the other groups' packed ellipses spread by R
  rounds of dynamic average consensus, which the leader feeds.
- `AllPairs`: the baseline, every other group's robot avoided as a circle.

Each is frozen: its schedule is data (`Schedule`: phases, waits, whether round 0 of the
consensus rides in the State) and its `gather` is straight-line through the steps of
agents/dissemination/steps.py. `choose` picks the one for the robot's current role."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, TypeVar

from agents.dissemination import steps
from agents.dissemination.context import RobotIo, Tick
from agents.dissemination.intake import other_leaders
from agents.dissemination.schedule import Phase, Schedule, make_schedule
from agents.tick import TickInputs

P = Phase
S = TypeVar("S", bound="Strategy")


@dataclass(frozen=True)
class Strategy(ABC):
    """One dissemination mode for one robot: `gather(tick)` does steps 1-5 of a tick (all
    its message I/O and the trust decision) and returns the TickInputs."""

    io: RobotIo
    schedule: Schedule
    PHASES: ClassVar[tuple[Phase, ...]]
    MAY_RIDE: ClassVar[bool]  # round 0 may ride in the State (values known before waits)

    @classmethod
    def build(cls: type[S], io: RobotIo) -> S:
        return cls(io, make_schedule(io.params, cls.PHASES, cls.MAY_RIDE))

    @abstractmethod
    def gather(self, t: Tick) -> TickInputs: ...


@dataclass(frozen=True)
class LoneGroup(Strategy):
    PHASES = (P.STATE, P.CONSENSUS, P.NEIGHBOURS, P.TRUST)
    MAY_RIDE = True

    def gather(self, t: Tick) -> TickInputs:
        io, sch = self.io, self.schedule
        steps.send_state(io, t, sch)
        centroid = steps.consensus(io, t, {}, sch)
        nb = steps.neighbours(io, t)
        decision = steps.trust(io, t)
        return steps.inputs(io, t, decision, nb, centroid, ([], []))


@dataclass(frozen=True)
class DirectLeader(Strategy):
    PHASES = (P.STATE, P.LEADERS_IN, P.DISSEMINATION_OUT, P.CONSENSUS, P.NEIGHBOURS,
              P.OWN_ELLIPSE, P.TRUST, P.GROUPS)
    MAY_RIDE = True

    def gather(self, t: Tick) -> TickInputs:
        io, sch = self.io, self.schedule
        steps.send_state(io, t, sch)
        other_leaders(io, t)
        steps.direct_out(io, t)
        centroid = steps.consensus(io, t, {}, sch)
        nb = steps.neighbours(io, t)
        steps.own_ellipse(io, t, centroid)
        decision = steps.trust(io, t)
        return steps.inputs(io, t, decision, nb, centroid, steps.groups(io))


@dataclass(frozen=True)
class DirectMember(Strategy):
    PHASES = (P.STATE, P.DISSEMINATION_IN, P.CONSENSUS, P.NEIGHBOURS, P.TRUST, P.GROUPS)
    MAY_RIDE = True

    def gather(self, t: Tick) -> TickInputs:
        io, sch = self.io, self.schedule
        steps.send_state(io, t, sch)
        steps.direct_in(io, t)
        centroid = steps.consensus(io, t, {}, sch)
        nb = steps.neighbours(io, t)
        decision = steps.trust(io, t)
        return steps.inputs(io, t, decision, nb, centroid, steps.groups(io))


@dataclass(frozen=True)
class ConsensusLeader(Strategy):
    # round 0 carries the references of what the leader learns during the tick: it
    # cannot ride in a State that goes out before the tick's waits
    PHASES = (P.STATE, P.LEADERS_IN, P.CONSENSUS, P.NEIGHBOURS, P.OWN_ELLIPSE, P.TRUST,
              P.GROUPS)
    MAY_RIDE = False

    def gather(self, t: Tick) -> TickInputs:
        io, sch = self.io, self.schedule
        steps.send_state(io, t, sch)
        other_leaders(io, t)
        centroid = steps.consensus(io, t, steps.references(io, leader=True), sch)
        nb = steps.neighbours(io, t)
        steps.own_ellipse(io, t, centroid)
        decision = steps.trust(io, t)
        return steps.inputs(io, t, decision, nb, centroid, steps.groups(io))


@dataclass(frozen=True)
class ConsensusMember(Strategy):
    PHASES = (P.STATE, P.CONSENSUS, P.DISSEMINATED, P.NEIGHBOURS, P.TRUST, P.GROUPS)
    MAY_RIDE = False  # as its leader's: the group's rounds carry the same fields

    def gather(self, t: Tick) -> TickInputs:
        io, sch = self.io, self.schedule
        steps.send_state(io, t, sch)
        centroid = steps.consensus(io, t, steps.references(io, leader=False), sch)
        steps.disseminated(io, centroid, t.now)
        nb = steps.neighbours(io, t)
        decision = steps.trust(io, t)
        return steps.inputs(io, t, decision, nb, centroid, steps.groups(io))


@dataclass(frozen=True)
class AllPairs(Strategy):
    PHASES = (P.STATE, P.CONSENSUS, P.NEIGHBOURS, P.TRUST, P.ROBOTS_IN)
    MAY_RIDE = False  # no consensus rounds in the baseline (nothing to estimate)

    def gather(self, t: Tick) -> TickInputs:
        io, sch = self.io, self.schedule
        steps.send_state(io, t, sch)
        centroid = steps.consensus(io, t, {}, sch)
        nb = steps.neighbours(io, t)
        decision = steps.trust(io, t)
        return steps.inputs(io, t, decision, nb, centroid, steps.robots_in(io, t))


def kind(io: RobotIo) -> type[Strategy]:
    """The strategy for the robot's current role and its group's dissemination path."""
    prm, lead = io.params, io.lead
    if prm.all_pairs:
        return AllPairs
    if not prm.others:
        return LoneGroup
    direct = lead.path == "direct"
    if lead.role is not None:
        return DirectLeader if direct else ConsensusLeader
    return DirectMember if direct else ConsensusMember


def choose(io: RobotIo, current: Strategy | None = None) -> Strategy:
    """`current` if it still fits the robot's role and path, else a new strategy."""
    cls = kind(io)
    if current is not None and type(current) is cls:
        return current
    return cls.build(io)
