"""The consensus state of one robot across ticks (paper ref. [14], `agents/consensus.py`):
its estimate of the group centroid and, on the consensus dissemination path, of every
other group's packed ellipse (`leader.role.pack`). No I/O: the robot moves the messages."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from agents.consensus import apply_reference_increment, consensus_step
from fleet.wire.messages import Consensus, EllipseState
from leader.role import PACK_LEN, pack

FloatArray = NDArray[np.float64]


def dissemination_references(others: Sequence[str], known: Mapping[str, EllipseState],
                             is_leader: bool, n_k: int) -> dict[str, FloatArray]:
    """References r (PACK_LEN,) of the dissemination consensus, one per other group id:
    n_k * pack(ellipse) at the leader for the ellipses it knows, zeros elsewhere (their
    average over the n_k members is then the packed ellipse)."""
    r_z: dict[str, FloatArray] = {}
    for gid in others:
        e = known.get(gid) if is_leader else None
        r_z[gid] = pack(e, float(n_k)) if e is not None else np.zeros(PACK_LEN)
    return r_z


class ConsensusState:
    """x_c: (2,) centroid estimate [m], world frame (None before the first tick); x_z: group
    id -> (PACK_LEN,) dissemination estimate; r_c_prev / r_z_prev: the references of the
    previous tick (dynamic average consensus applies their increments)."""

    def __init__(self) -> None:
        self.x_c: FloatArray | None = None
        self.r_c_prev: FloatArray | None = None
        self.x_z: dict[str, FloatArray] = {}
        self.r_z_prev: dict[str, FloatArray] = {}

    def start_tick(self, p: FloatArray, r_z: dict[str, FloatArray], reset: bool) -> FloatArray:
        """Reference step of a tick: p (2,) [m] the robot's point (centroid reference),
        r_z the dissemination references. `reset` (a group member restarted) starts afresh.
        Returns the centroid estimate x_c (2,)."""
        if self.x_c is None or self.r_c_prev is None or reset:
            # start, or a group member restarted: everybody starts afresh (x = reference),
            # which restores the sum invariant of dynamic average consensus
            self.x_c = p.copy()
            self.x_z = {gid: r.copy() for gid, r in r_z.items()}
        else:
            self.x_c = apply_reference_increment(self.x_c, p, self.r_c_prev)
            self.x_z = {
                gid: apply_reference_increment(self.x_z[gid], r, self.r_z_prev[gid])
                if gid in self.x_z and gid in self.r_z_prev else r.copy()
                for gid, r in r_z.items()
            }
        self.r_c_prev, self.r_z_prev = p.copy(), r_z
        return self.x_c

    def centroid(self) -> FloatArray:
        if self.x_c is None:
            raise RuntimeError("ConsensusState.centroid before the first start_tick")
        return self.x_c

    def message_fields(self) -> tuple[tuple[float, float], dict[str, list[float]]]:
        """(centroid, zeta) of this robot's Consensus message of the current round."""
        x_c = self.centroid()
        return ((float(x_c[0]), float(x_c[1])),
                {gid: [float(x) for x in v] for gid, v in self.x_z.items()})

    def neighbour_values(self, heard: Sequence[tuple[Consensus | None, bool]]
                         ) -> tuple[list[FloatArray], dict[str, list[FloatArray]]]:
        """The neighbours' values of one round from (message of the round or None, the
        neighbour is dead) per neighbour, in weight order."""
        x_c = self.centroid()
        xs_c: list[FloatArray] = []
        xs_z: dict[str, list[FloatArray]] = {gid: [] for gid in self.x_z}
        for m, gone in heard:
            if m is None:  # nothing ever heard: treat as agreeing with us
                xs_c.append(x_c)
                for gid in xs_z:
                    xs_z[gid].append(self.x_z[gid])
                continue
            xs_c.append(np.asarray(m.centroid))
            # A dead neighbour's frozen ellipse estimates would act as a stubborn agent and
            # pull everyone to a stale ellipse: count it as agreeing with us. (Its frozen
            # centroid is kept: it is where the braked robot's share still is.)
            for gid in xs_z:
                xs_z[gid].append(self.x_z[gid] if gone
                                 else np.asarray(m.zeta.get(gid, self.x_z[gid])))
        return xs_c, xs_z

    def mix(self, xs_c: Sequence[FloatArray], xs_z: Mapping[str, Sequence[FloatArray]],
            weights: FloatArray) -> FloatArray:
        """One consensus round with the neighbours' values; returns the new x_c (2,)."""
        self.x_c = consensus_step(self.centroid(), xs_c, weights)
        self.x_z = {gid: consensus_step(self.x_z[gid], xs_z[gid], weights)
                    for gid in self.x_z}
        return self.x_c
