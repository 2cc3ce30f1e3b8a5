"""A dissemination strategy's tick schedule as data: the phases of its gather in order,
the message categories a tick may wait for (in that order), and whether round 0 of the
consensus rides in the tick's State. No I/O."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from agents.params import RobotParams
from fleet.wire.keys import Category


class Phase(Enum):
    """One step of a tick's gather (the value says what it does)."""

    STATE = "the tick's State out (when round 0 does not ride in it)"
    LEADERS_IN = "the other leaders' ellipses of tick k-1"
    DISSEMINATION_OUT = "the leader's Dissemination of what it knows to its members"
    DISSEMINATION_IN = "the leader's Dissemination of this tick"
    CONSENSUS = "reference step and the consensus rounds"
    DISSEMINATED = "the other groups' ellipses read from the consensus estimates"
    NEIGHBOURS = "the neighbours' States of this tick"
    OWN_ELLIPSE = "the leader's own ellipse out"
    TRUST = "the trust decision on the data ages"
    ROBOTS_IN = "every other group's robots' AllPairsState of this tick"
    GROUPS = "the other groups as (aged, enlarged) ellipses"


# what a phase waits for (the phases not listed wait for nothing)
WAITS: dict[Phase, Category] = {
    Phase.LEADERS_IN: Category.ELLIPSE,
    Phase.DISSEMINATION_IN: Category.DISSEMINATION,
    Phase.CONSENSUS: Category.CONSENSUS,
    Phase.NEIGHBOURS: Category.STATE,
    Phase.ROBOTS_IN: Category.ALL_PAIRS,
}


@dataclass(frozen=True)
class Schedule:
    """phases: the gather's steps in order; waits: the categories a tick waits for, in
    order (from tick 1 on: tick 0 has no ellipses of tick -1); round0_in_state: round 0 of
    the consensus rides in the State, which then goes out from the control thread once
    that round's values are known, never from the pose callback."""

    phases: tuple[Phase, ...]
    waits: tuple[Category, ...]
    round0_in_state: bool


def rides(params: RobotParams) -> bool:
    """Whether round 0 can ride in the State: there are consensus rounds to neighbours and
    their values are known before any wait of the tick (measured: one Consensus per
    neighbour and tick less cuts a robot's CPU per tick; BENCHMARKS.md "Robot tick")."""
    return params.needs_consensus and bool(params.neigh_ids) and params.rounds >= 1


def make_schedule(params: RobotParams, phases: tuple[Phase, ...], may_ride: bool) -> Schedule:
    """The schedule of `phases` for `params`' robot: STATE left out when round 0 rides in
    the State (`may_ride` and `rides(params)`), waits derived from the phases (no
    neighbours: no State or Consensus waits; no consensus: no Consensus waits; no other
    group's robot: no AllPairsState wait)."""
    carried = may_ride and rides(params)
    kept = tuple(p for p in phases if not (carried and p is Phase.STATE))
    skip: set[Category] = set()
    if not params.neigh_ids:
        skip |= {Category.STATE, Category.CONSENSUS}
    if not params.needs_consensus:
        skip.add(Category.CONSENSUS)
    if not any(g.robots for g in params.others):
        skip.add(Category.ALL_PAIRS)
    waits = tuple(WAITS[p] for p in kept if p in WAITS and WAITS[p] not in skip)
    return Schedule(phases=kept, waits=waits, round0_in_state=carried)
