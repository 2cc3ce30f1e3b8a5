"""The leader's inter-group intake (phase LEADERS_IN): the other leaders' ellipses of tick
k-1 into its `LeaderRole`, which becomes what the robot knows of the other groups. Both
leader strategies run it first in their tick; it is the one place that reads other groups'
Ellipse messages (a richer intake, such as area-of-interest ellipses, replaces this)."""

from __future__ import annotations

from collections.abc import Hashable

from agents.dissemination.context import RobotIo, Tick
from agents.trust import ellipse_source
from fleet.wire.keys import Category


def other_leaders(io: RobotIo, t: Tick) -> None:
    """Wait for and read every other leader's Ellipse of tick k-1 (from tick 1 on; not
    while either leader is new: its subscriptions may be younger than the messages), keep
    the newest of each in the role, and book their stamps as the ellipses' ages."""
    role, prm, lead = io.lead.role, io.params, io.lead
    if role is None:
        return
    k = t.k
    if k >= 1 and prm.others:
        ell = io.ell_slots
        slots: dict[Hashable, str] = {
            ell[g.id]: str(lead.leaders[g.id]) for g in prm.others
            if lead.settled(g.id, k) and lead.settled(prm.group.id, k)
        }
        io.wait(slots, t, Category.ELLIPSE, tick=k - 1)
        for g in prm.others:
            m = io.ports.read(ell[g.id], k - 1)
            if m is not None:
                role.receive(m.ellipse, m.tick)
    io.know.ellipses = dict(role.known)
    for ke in io.know.ellipses.values():
        io.peers.ages.seen(ellipse_source(ke.group), ke.stamp if ke.stamp is not None else 0.0)

