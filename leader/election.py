"""Leader re-election after robot failures (docs/FAILURES.md): who leads a group when some
members are gone, and which dissemination path the group then uses. Pure and deterministic:
every robot that sees the same dead set elects the same leader.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import numpy as np

from fleet.geometry import choose_leader, lookahead_points
from fleet.scenario import LEADER_CENTROID_MIN_M, Controller, Group

__all__ = ["dissemination_path_after", "elect_leader"]


def elect_leader(group: Group, dead: Iterable[str], lookahead_m: float) -> str | None:
    """The leader of `group` when the robots in `dead` are gone, or None if none is left.

    Rule: the scenario's leader while it is alive (an explicit `leader` is kept); otherwise
    the automatic rule of docs/SCENARIO.md (`choose_leader`: adjacent to every other member,
    else highest degree, then smallest hop sum, then lowest id) applied to the live members
    and the edges among them, skipping members whose start look-ahead point is closer than
    LEADER_CENTROID_MIN_M to the start centroid (they cannot define the ellipse angle).
    Deterministic: every robot that sees the same dead set elects the same leader."""
    gone = set(dead)
    ids = [r.id for r in group.robots]
    live = [i for i in ids if i not in gone]
    if not live:
        return None
    if group.leader is not None and group.leader in live:
        return group.leader
    edges = [(a, b) for a, b in group.edge_list() if a in live and b in live]
    pts = lookahead_points([r.start for r in group.robots], lookahead_m)
    centroid = pts.mean(axis=0)
    too_close = [
        r.id for k, r in enumerate(group.robots)
        if len(ids) >= 2 and float(np.linalg.norm(pts[k] - centroid)) < LEADER_CENTROID_MIN_M
    ]
    if all(i in too_close for i in live):
        too_close = []
    return choose_leader(live, edges, too_close)


def dissemination_path_after(
    group: Group, leader: str, dead: Iterable[str], controller: Controller
) -> Literal["direct", "consensus"]:
    """Dissemination path of `group` under `leader` with `dead` robots gone: `consensus`
    if the scenario says so; otherwise direct when the leader is a graph neighbour of every
    live member, else consensus (the direct path could not reach some member)."""
    if controller.dissemination == "consensus":
        return "consensus"
    gone = set(dead)
    live = {r.id for r in group.robots} - gone - {leader}
    adj = {b if a == leader else a for a, b in group.edge_list() if leader in (a, b)}
    return "direct" if live <= adj else "consensus"

