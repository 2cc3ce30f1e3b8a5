"""The steps a strategy's gather is made of, shared by the strategies: each moves the
messages of one phase (agents/dissemination/schedule.py) through the robot's ports and
leaves the maths to `ConsensusState`, `LeaderRole` and the trust policy."""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from typing import cast

import numpy as np

from agents.area import kept_groups
from agents.consensus_state import dissemination_references
from agents.dissemination.context import RobotIo, Tick
from agents.dissemination.schedule import Phase, Schedule
from agents.params import EllipseSpec
from agents.ports import DIS_SLOT, ap_slot
from agents.tick import Rate, TickInputs
from agents.trust import TrustDecision, ellipse_source, enlarge_ellipse, neighbour_source
from fleet.geometry import FloatArray
from fleet.net import Slot
from fleet.wire.keys import Category
from fleet.wire.messages import AllPairsState, Consensus, Dissemination, Ellipse, State
from leader.role import unpack

# With shared rows a robot holds while a neighbour's newest State is older than this many
# control ticks (a link down rather than a lost message).
OUTAGE_TICKS = 3

Inter = tuple[list[EllipseSpec], list[Rate]]  # the other groups (or robots) and their rates


@dataclass(frozen=True)
class Neighbours:
    """points: (point (2,) [m], desired distance [m]) of every neighbour heard from (its
    newest State up to the tick); velocities: their reported point velocities [m/s];
    fresh: every neighbour's State of this tick arrived; outage: some neighbour's newest
    State is more than OUTAGE_TICKS old (or none arrived)."""

    points: list[tuple[FloatArray, float]]
    velocities: list[tuple[float, float]]
    fresh: bool
    outage: bool


def send_state(io: RobotIo, t: Tick, schedule: Schedule) -> None:
    """Phase STATE: the tick's State, when round 0 does not ride in it (a no-op when the
    pose callback sent it already; it does not when the tick's pose was lost)."""
    if Phase.STATE in schedule.phases:
        io.outbox.send(t.pose)


def direct_in(io: RobotIo, t: Tick) -> None:
    """Phase DISSEMINATION_IN (member, direct path): the leader's Dissemination of tick k
    (what it held of the other groups); nothing arrived: the robot keeps what it knew."""
    gid, lead = io.params.group.id, io.lead
    if lead.settled(gid, t.k):
        io.wait({DIS_SLOT: str(lead.leaders[gid])}, t, Category.DISSEMINATION)
    m = io.ports.read(DIS_SLOT, t.k)
    if m is not None:
        io.know.ellipses = {es.group: es for es in m.ellipses}
        for es in m.ellipses:
            io.peers.ages.seen(ellipse_source(es.group),
                               es.stamp if es.stamp is not None else m.stamp)


def direct_out(io: RobotIo, t: Tick) -> None:
    """Phase DISSEMINATION_OUT (leader, direct path): what it knows, to its members (no
    publisher in a group of one)."""
    dp = io.ports.dis
    if dp is not None:
        dp.put(Dissemination(seq=dp.next_seq(), group=io.params.group.id,
                             ellipses=list(io.know.ellipses.values()), **t.hdr))


def references(io: RobotIo, leader: bool) -> dict[str, FloatArray]:
    """The consensus path's dissemination references (PACK_LEN,) by other group id."""
    prm = io.params
    return dissemination_references([g.id for g in prm.others], io.know.ellipses, leader,
                                    prm.n_k)


def consensus(io: RobotIo, t: Tick, refs: dict[str, FloatArray], schedule: Schedule
              ) -> FloatArray:
    """Phase CONSENSUS: dynamic average consensus of the centroid (and of the packed
    ellipses `refs` on the consensus path): reference step, then R rounds, round 0 in the
    tick's State when the schedule says so. Returns the centroid estimate (2,) [m]."""
    prm, cons = io.params, io.cons
    x_c = cons.start_tick(t.point, refs, io.peers.take_reset())
    if not prm.neigh_ids or not prm.needs_consensus:
        return x_c
    cp, slots = io.ports.cons, io.cons_slots
    for rnd in range(prm.rounds):
        centroid, zeta = cons.message_fields()
        # the State goes out here, once, when it carries round 0 (closed: a Consensus)
        if not (rnd == 0 and schedule.round0_in_state
                and io.outbox.send(t.pose, centroid, zeta, t.point)):
            cp.put(Consensus(seq=cp.next_seq(), robot=prm.id, round=rnd,
                             centroid=centroid, zeta=zeta, **t.hdr))
        io.wait(slots, t, Category.CONSENSUS, rnd=rnd)
        heard = [(io.ports.read(cast("Slot[Consensus]", slot), t.k, rnd),
                  nid in io.peers.dead) for slot, nid in slots.items()]
        xs_c, xs_z = cons.neighbour_values(heard)
        x_c = cons.mix(xs_c, xs_z, prm.weights)
    return x_c


def disseminated(io: RobotIo, centroid: FloatArray | None = None, now_s: float = 0.0
                 ) -> None:
    """Phase DISSEMINATED (member, consensus path): the other groups' ellipses from the
    consensus estimates (those whose indicator says they are known). Under "area", only
    those that may matter (`agents.area.kept_groups` from the member's centroid estimate
    (2,) [m] at simulated time now_s [s], the reach grown by twice the largest own
    ellipse: the estimate and the leader's centre both lie in it): the estimate of an
    ellipse its leader forgot fades over ticks, and must not age into a hold meanwhile."""
    io.know.ellipses = {}
    for g in io.params.others:
        e = unpack(g.id, io.cons.x_z[g.id], float(g.ellipse.a or 0), float(g.ellipse.b or 0))
        if e is not None:
            io.know.ellipses[g.id] = e
    bud = io.params.area
    if bud is not None and centroid is not None:
        own = (float(centroid[0]), float(centroid[1]))
        keep = kept_groups(own, {g: (e.centre, e.stamp or 0.0)
                                 for g, e in io.know.ellipses.items()}, now_s,
                           io.params.dt, bud.use_reach_m + 2.0 * bud.own_extent_m,
                           bud.speed_m_s)
        io.know.ellipses = {g: e for g, e in io.know.ellipses.items() if g in keep}
    for g_id, e in io.know.ellipses.items():
        io.peers.ages.seen(ellipse_source(g_id), e.stamp or 0.0)


def neighbours(io: RobotIo, t: Tick) -> Neighbours:
    """Phase NEIGHBOURS: the neighbours' newest States up to tick k."""
    points: list[tuple[FloatArray, float]] = []
    vels: list[tuple[float, float]] = []
    fresh, outage = True, False
    prm, k = io.params, t.k
    if prm.neigh_ids:
        slots = io.state_slots
        io.wait(slots, t, Category.STATE)
        for (slot, nid), (_, dist) in zip(slots.items(), prm.neigh, strict=True):
            m = io.ports.read(cast("Slot[State]", slot), k)
            if m is not None:
                points.append((np.asarray(m.point), dist))
                # an older State (this tick's is missing) stands for a neighbour that
                # stands still: its old velocity, extrapolated tick after tick, moved
                # the row with a phantom neighbour (an edge down for 5 s broke the band
                # by 0.15 m on paper_s1, measured)
                vels.append(m.velocity if m.tick == k else (0.0, 0.0))
                io.peers.ages.seen(neighbour_source(nid), m.stamp)
            fresh = fresh and m is not None and m.tick == k
            outage = outage or m is None or m.tick < k - OUTAGE_TICKS
    return Neighbours(points, vels, fresh, outage)


def own_ellipse(io: RobotIo, t: Tick, centroid: FloatArray) -> None:
    """Phase OWN_ELLIPSE (leader): its group's ellipse from its point and centroid."""
    role, ep, area = io.lead.role, io.ports.ell, io.ports.area
    if role is not None and area is not None:  # "area": keyed by its cell
        own = role.own_ellipse(t.pose.stamp, t.point, centroid)
        area.publish(Ellipse(seq=area.next_seq(), ellipse=own, **t.hdr))
    elif role is not None and ep is not None:
        own = role.own_ellipse(t.pose.stamp, t.point, centroid)
        ep.put(Ellipse(seq=ep.next_seq(), ellipse=own, **t.hdr))


def trust(io: RobotIo, t: Tick) -> TrustDecision:
    """Phase TRUST: hold on stale data, margins for aged ellipses (agents/trust.py).
    Under "area" the ellipse sources are the groups the robot knows this tick (the
    leader's kept ones, the Dissemination's, the consensus estimates kept by
    `disseminated`): a group outside the area is no source, so its silence is no loss."""
    if io.params.area is not None:
        return io.peers.trust(t.now, io.know.ellipses.keys())
    return io.peers.trust(t.now)


def groups(io: RobotIo) -> Inter:
    """Phase GROUPS: the other groups' known ellipses, aged ones grown by speed bound x
    excess age (agents/trust.py), with their rates for the `moving` rule."""
    ellipses: list[EllipseSpec] = []
    rates: list[Rate] = []
    for e in io.know.ellipses.values():
        ellipses.append(enlarge_ellipse(
            e.centre, e.a, e.b, e.theta,
            io.peers.margins.get(e.group, 0.0) + io.params.ellipse_margin_m))
        rates.append((e.centre_velocity, e.theta_rate))
    return ellipses, rates


def robots_in(io: RobotIo, t: Tick) -> Inter:
    """Phase ROBOTS_IN (all_pairs baseline): every other group's robot as a circle of the
    (grown) avoidance radius, with its point's velocity from its last two states."""
    aps = [ap_slot(r.id) for g in io.params.others for r in g.robots]
    slots: dict[Hashable, str] = {s: s.source for s in aps}
    if slots:
        io.wait(slots, t, Category.ALL_PAIRS)
    rad = io.params.robot_avoid_radius_m  # grown to keep bodies clear
    ellipses: list[EllipseSpec] = []
    rates: list[Rate] = []
    for slot in aps:
        m = io.ports.read(slot, t.k)
        if m is not None:
            ellipses.append(((m.point[0], m.point[1]), rad, rad, 0.0))
            rates.append(_point_rate(io, slot, m))
    return ellipses, rates


def _point_rate(io: RobotIo, slot: Hashable, m: AllPairsState) -> Rate:
    prev = io.know.ap_prev.get(slot)
    io.know.ap_prev[slot] = (m.stamp, m.point)
    if prev is None or m.stamp <= prev[0]:
        return ((0.0, 0.0), 0.0)
    dt = m.stamp - prev[0]
    return (((m.point[0] - prev[1][0]) / dt, (m.point[1] - prev[1][1]) / dt), 0.0)


def inputs(io: RobotIo, t: Tick, decision: TrustDecision, nb: Neighbours,
           centroid: FloatArray, inter: Inter) -> TickInputs:
    """The tick's TickInputs.

    A neighbour's State of this tick missing (a link down, loss): this tick runs the
    paper's rows and no circulation. The rest of the graph is rigid but flexes within the
    band; moving on with the others' velocities and the group's w used that flex (an edge
    down for 5 s broke paper_s1's band by 0.15 m, measured), the paper's still neighbours
    do not. A neighbour silent for longer (a link down): hold, so that the group waits for
    the link instead of moving on round a formation that is not held together."""
    ellipses, rates = inter
    return TickInputs(point=t.point, phi=t.pose.phi,
                      hold=decision.hold or (io.params.shared_rows and nb.outage),
                      neighbours=nb.points, ellipses=ellipses, rates=rates,
                      centroid=centroid if nb.fresh else None,
                      velocities=nb.velocities if nb.fresh else None,
                      centres={g: e.centre for g, e in io.know.ellipses.items()})
