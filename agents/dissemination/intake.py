"""The leader's inter-group intake (phase LEADERS_IN): the other leaders' ellipses of tick
k-1 into its `LeaderRole`, which becomes what the robot knows of the other groups. Both
leader strategies run it first in their tick; it is the one place that reads other groups'
Ellipse messages. Under controller.ellipse_sharing = "area" (`_area_leaders`) it waits only
for the groups whose ellipse surely reaches it, reads whatever else arrived and keeps only
what may matter (agents/area.py decides, agents/area_link.py moves)."""

from __future__ import annotations

from collections.abc import Hashable

from agents.area import expected_groups, kept_groups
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
    if io.ports.area is not None:
        _area_leaders(io, t)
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


def _area_leaders(io: RobotIo, t: Tick) -> None:
    """`other_leaders` under "area": wait for the ellipses of tick k-1 that surely come
    (`agents.area.expected_groups`), read those of every group heard so far, book where
    each was keyed, then keep what may still matter (`agents.area.kept_groups`): the
    rest leaves the role's knowledge, hence the rows, the Dissemination and the trust
    sources."""
    role, prm, lead, area = io.lead.role, io.params, io.lead, io.ports.area
    if role is None or area is None or prm.area is None:
        return
    k, bud, ell = t.k, prm.area, io.ell_slots
    if k >= 1:
        step = bud.speed_m_s * prm.dt
        wanted = expected_groups(area.grid, area.where, k - 1, step, area.in_force(),
                                 area.yields)
        gid = prm.group.id
        slots: dict[Hashable, str] = {
            ell[g]: str(lead.leaders[g]) for g in wanted
            if lead.leaders.get(g) is not None and lead.settled(g, k) and lead.settled(gid, k)
        }
        if slots:
            io.wait(slots, t, Category.ELLIPSE, tick=k - 1)
        for g in sorted(area.heard_groups()):
            m = io.ports.read(ell[g], k - 1)
            if m is not None and m.tick > role.known_tick.get(g, -1):
                area.note(g, m)
                role.receive(m.ellipse, m.tick)
    known = {g: (e.centre, e.stamp if e.stamp is not None else 0.0)
             for g, e in role.known.items()}
    keep = kept_groups(area.own_centre, known, t.now, prm.dt, bud.use_reach_m,
                       bud.speed_m_s, area.yields)
    for g in known:
        if g not in keep:
            role.forget(g)
    io.know.ellipses = dict(role.known)
    for ke in io.know.ellipses.values():
        io.peers.ages.seen(ellipse_source(ke.group), ke.stamp if ke.stamp is not None else 0.0)
