"""Leadership as one robot sees it: the current leader of every group (re-elected when
the set of dead robots changes, docs/FAILURES.md), this robot's `LeaderRole` while it
leads, and its own group's dissemination path."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypedDict

from agents.params import RobotParams
from fleet.wire.messages import EllipseState
from leader.election import dissemination_path_after, elect_leader
from leader.role import LeaderRole

# One re-election seen by a robot (metrics `extra.leader_changes`); functional syntax
# because "from" is a keyword.
LeaderChange = TypedDict(
    "LeaderChange",
    {"group": str, "from": str | None, "to": str | None, "tick": int, "sim_time_s": float},
)


def leader_role(params: RobotParams) -> LeaderRole:
    """The LeaderRole of `params`' robot for its group (paper III-C)."""
    g = params.group
    return LeaderRole(g.id, params.theta_form, float(g.ellipse.a or 0),
                      float(g.ellipse.b or 0), rate_window=params.sc.controller.ellipse_rate_window)


class Leadership:
    """leaders: group id -> current leader (None: every member dead); role: this robot's
    LeaderRole while it leads a group with another group to avoid; path: the own group's
    dissemination path ("direct" or "consensus")."""

    def __init__(self, params: RobotParams) -> None:
        self.params = params
        sc = params.sc
        self.is_leader = (not params.all_pairs) and params.group.leader == params.id
        self.path: str = params.group.dissemination_path(sc.controller)
        self.role: LeaderRole | None = leader_role(params) if self.is_leader else None
        self.leaders: dict[str, str | None] = {g.id: g.leader for g in sc.groups}
        self.changes: list[LeaderChange] = []
        self._since: dict[str, int] = {}
        self._seen_dead: set[str] = set()

    def settled(self, group: str, k: int) -> bool:
        """False for the first ticks after `group`'s leader changed: the new leader's
        messages are not waited for yet (its subscriptions may be younger than them)."""
        return k >= self._since.get(group, -(10**9)) + 3

    def update(self, dead: set[str], k: int, now: float,
               known: Iterable[EllipseState]) -> bool:
        """Re-elect leaders if `dead` changed since the last call (tick k, simulated time
        now [s]); a robot that takes over starts its LeaderRole with the ellipses it
        `known`s. Returns True when this robot has just become a leader (it must then
        subscribe to the other leaders' ellipses)."""
        prm = self.params
        if dead == self._seen_dead or prm.all_pairs:
            return False
        self._seen_dead = dead
        sc = prm.sc
        for g in sc.groups:
            new = elect_leader(g, dead, sc.robot.lookahead_m)
            if new != self.leaders[g.id]:
                self.changes.append({"group": g.id, "from": self.leaders[g.id], "to": new,
                                     "tick": k, "sim_time_s": now})
                self.leaders[g.id] = new
                self._since[g.id] = k
        gid = prm.group.id
        mine = self.leaders[gid] == prm.id
        became = False
        if mine and self.role is None and prm.others:
            self.role = leader_role(prm)
            for e in known:
                self.role.receive(e, -1)
            became = True
        elif not mine:
            self.role = None
        self.is_leader = mine
        own = self.leaders[gid]
        if own is not None and self.path != "consensus":
            self.path = dissemination_path_after(prm.group, own, dead, sc.controller)
        return became
