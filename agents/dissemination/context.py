"""What a dissemination strategy works with: `Tick` (one control tick), `Knowledge` (what
the robot knows of the other groups, kept across ticks and strategy swaps) and `RobotIo`
(the robot's collaborators that move and judge messages)."""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field

from agents.consensus_state import ConsensusState
from agents.dissemination.outbox import StateOutbox
from agents.leadership import Leadership
from agents.params import RobotParams
from agents.peers import PeerWatch
from agents.ports import RobotPorts, cons_slot, ell_slot, state_slot
from fleet.geometry import FloatArray
from fleet.net import Slot
from fleet.wire.keys import Category
from fleet.wire.messages import Ellipse, EllipseState, Header, Pose


@dataclass(frozen=True)
class Tick:
    """One control tick: k; now = k * dt [s] simulated time; pose acted on (the newest held,
    re-ticked, when the tick's pose was lost); point (2,) [m] its look-ahead point, world
    frame; hdr the header of everything the tick sends; deadline (monotonic [s]) of all
    its waits."""

    k: int
    now: float
    pose: Pose
    point: FloatArray
    hdr: Header
    deadline: float


@dataclass
class Knowledge:
    """ellipses: group id -> the newest ellipse of each other group this robot knows (the
    leader's intake, the Dissemination or the consensus estimates); ap_prev: robot slot ->
    (stamp [s], point (x, y) [m]) of every other robot's last AllPairsState (all_pairs)."""

    ellipses: dict[str, EllipseState] = field(default_factory=dict)
    ap_prev: dict[Hashable, tuple[float, tuple[float, float]]] = field(default_factory=dict)


@dataclass(frozen=True)
class RobotIo:
    """The robot's collaborators as a strategy uses them, and the mailbox slots of its
    neighbours' States and Consensus (in params.neigh order) and of the other leaders'
    ellipses (by group id)."""

    params: RobotParams
    ports: RobotPorts
    peers: PeerWatch
    cons: ConsensusState
    lead: Leadership
    outbox: StateOutbox
    know: Knowledge
    state_slots: dict[Hashable, str]
    cons_slots: dict[Hashable, str]
    ell_slots: dict[str, Slot[Ellipse]]

    @classmethod
    def build(cls, params: RobotParams, ports: RobotPorts, peers: PeerWatch,
              cons: ConsensusState, lead: Leadership, outbox: StateOutbox) -> RobotIo:
        return cls(params, ports, peers, cons, lead, outbox, Knowledge(),
                   state_slots={state_slot(n): n for n in params.neigh_ids},
                   cons_slots={cons_slot(n): n for n in params.neigh_ids},
                   ell_slots={g.id: ell_slot(g.id) for g in params.others})

    def wait(self, slots: dict[Hashable, str], t: Tick, cat: Category, *,
             tick: int | None = None, rnd: int = 0) -> list[Hashable]:
        """Wait for the slots' messages of (tick, default t.k; rnd) until t.deadline
        (`PeerWatch.wait`); returns the slots still missing."""
        return self.peers.wait(slots, t.k if tick is None else tick, rnd, t.deadline, cat,
                               t.now)
