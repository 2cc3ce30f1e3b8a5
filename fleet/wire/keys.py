"""Every Zenoh key expression of a run, and the QoS each message kind travels with.

Layout (``<run>`` is the run id, ``<g>`` a group id, ``<r>`` a robot id)::

    fleet/<run>/plant/truth              ground truth, all robots, every plant step
    fleet/<run>/g/<g>/r/<r>/pose         camera pose of robot r            (camera -> r)
    fleet/<run>/g/<g>/r/<r>/state        r's look-ahead point             (r -> graph neighbours)
    fleet/<run>/g/<g>/r/<r>/consensus    r's consensus estimates          (r -> graph neighbours)
    fleet/<run>/g/<g>/r/<r>/cmd          r's (v, omega) command           (r -> plant)
    fleet/<run>/g/<g>/r/<r>/telemetry    r's per-step QP diagnostics      (r -> recorder)
    fleet/<run>/g/<g>/dissem             leader -> own group, direct dissemination
    fleet/<run>/leaders/<g>/ellipse      leader of g -> other leaders (group-level topic)
    fleet/<run>/ellipse/cell/<ix>/<iy>/<g>
                                         the same, by area of interest (issue 24): the leader of
                                         g puts into the cell of its centre (fleet.aoi), a
                                         leader subscribes to .../cell/<ix>/<iy>/* of the 3 x 3
                                         cells around its own
    fleet/<run>/allpairs/<g>/r/<r>       r's point for robots of other groups (baseline only)
    fleet/<run>/ctl                      orchestrator -> everyone (start, stop, faults)
    fleet/<run>/metrics/<process>        each process's final counters    (process -> orchestrator)
    fleet/<run>/ack                      orchestrator: final counters received (-> processes)
    fleet/<run>/alive/<process>          liveliness token of each process
    fleet/<run>/ros2/cmd/<r>             the CDR ros2_bridge sent robot r: in its publish log
                                         only, for the recording (never put on Zenoh)

A robot subscribes to its own pose, to the state/consensus keys of its graph neighbours
only, to its group's dissemination key, and (if leader) to the ellipse key of each other
leader by exact name: no robot subscribes to a data wildcard covering robots outside its
neighbourhood. Its liveliness watch is one wildcard, ``fleet/<run>/alive/robot-$*``
(agents/peers.py), filtered to the robots it follows. Only the recorder and the
independent traffic check use ``fleet/<run>/**``.

The router enforces this (docs/SECURITY.md): `fleet.net.acl` grants each process exactly
these keys, so a new key, or a new use of one, needs its grant there too (tests/unit/
test_acl.py fails otherwise; under the policy a put on an ungranted key is dropped silently).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import zenoh


class Category(StrEnum):
    """What a message is for; every counter is kept per category."""

    POSE = "camera_pose"
    STATE = "formation_state"
    CONSENSUS = "consensus"
    ELLIPSE = "leader_ellipse"
    DISSEMINATION = "leader_dissemination"
    COMMAND = "command"
    TRUTH = "ground_truth"
    CONTROL = "control"
    TELEMETRY = "telemetry"
    ALL_PAIRS = "allpairs_state"
    METRICS = "metrics"
    # the orchestrator's acknowledgements of final metrics: after the run, timing-dependent
    # (how many arrive before each process exits), so kept out of the run's control traffic
    SHUTDOWN = "shutdown"


@dataclass(frozen=True)
class QoS:
    priority: zenoh.Priority
    congestion_control: zenoh.CongestionControl
    express: bool


# Why these choices:
# - Everything a controller or the plant acts on (pose, state, consensus, ellipse,
#   dissemination, command, control) is BLOCK: Zenoh's default for put is DROP, which under
#   congestion would silently lose a message that a lockstep barrier waits for (a deadlock)
#   or that a real-time controller needs. Losses must only come from injected faults, which
#   are counted.
# - Commands and camera poses are on the control loop's critical path: REAL_TIME priority and
#   express (no batching), so latency stays at one hop.
# - Neighbour state and consensus rounds gate the next QP: INTERACTIVE_HIGH, express.
# - Ground truth is BLOCK too because the safety report is computed from it on the other side;
#   it is DATA priority so that it never delays a command.
# - Telemetry is diagnostics for the recorder: DATA_LOW, batched, but still BLOCK so that the
#   recording is complete.
_QOS: dict[Category, QoS] = {
    Category.POSE: QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, True),
    Category.COMMAND: QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, True),
    Category.STATE: QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK, True),
    Category.CONSENSUS: QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK, True),
    Category.ELLIPSE: QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK, True),
    Category.DISSEMINATION: QoS(
        zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK, True
    ),
    Category.ALL_PAIRS: QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK, True),
    Category.CONTROL: QoS(zenoh.Priority.INTERACTIVE_LOW, zenoh.CongestionControl.BLOCK, True),
    Category.TRUTH: QoS(zenoh.Priority.DATA, zenoh.CongestionControl.BLOCK, True),
    # express: the final account is published just before the session closes, and a batched
    # message could still sit in the send queue then
    Category.METRICS: QoS(zenoh.Priority.DATA, zenoh.CongestionControl.BLOCK, True),
    Category.SHUTDOWN: QoS(zenoh.Priority.INTERACTIVE_LOW, zenoh.CongestionControl.BLOCK, True),
    Category.TELEMETRY: QoS(zenoh.Priority.DATA_LOW, zenoh.CongestionControl.BLOCK, False),
}


def qos(category: Category) -> QoS:
    """The QoS a message of `category` is published with."""
    return _QOS[category]


# The orchestrator's process name (its metrics sender and liveliness token).
ORCHESTRATOR = "orchestrator"
# The process that replaces the plant and the camera when the robots are ROS 2 robots
# (scenario plant = "ros2", ros2_bridge): it publishes the ground truth and the poses.
ROS2_BRIDGE = "ros2_bridge"


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run. `run` must be a single key chunk (no '/', '*', '$')."""

    run: str

    @property
    def root(self) -> str:
        return f"fleet/{self.run}"

    def everything(self) -> str:
        return f"{self.root}/**"

    def truth(self) -> str:
        return f"{self.root}/plant/truth"

    def ros2_cmd(self, robot: str) -> str:
        """Where ros2_bridge logs the CDR command it sent robot `robot` (its publish log:
        the recorder writes it on the robot's ROS 2 command topic; never put on Zenoh)."""
        return f"{self.root}/ros2/cmd/{robot}"

    def _robot(self, group: str, robot: str) -> str:
        return f"{self.root}/g/{group}/r/{robot}"

    def pose(self, group: str, robot: str) -> str:
        return f"{self._robot(group, robot)}/pose"

    def state(self, group: str, robot: str) -> str:
        return f"{self._robot(group, robot)}/state"

    def consensus(self, group: str, robot: str) -> str:
        return f"{self._robot(group, robot)}/consensus"

    def command(self, group: str, robot: str) -> str:
        return f"{self._robot(group, robot)}/cmd"

    def telemetry(self, group: str, robot: str) -> str:
        return f"{self._robot(group, robot)}/telemetry"

    def dissemination(self, group: str) -> str:
        return f"{self.root}/g/{group}/dissem"

    def ellipse(self, group: str) -> str:
        return f"{self.root}/leaders/{group}/ellipse"

    def ellipse_cell(self, ix: int, iy: int, group: str) -> str:
        """Where the leader of `group` puts its ellipse while its centre keys on cell
        (ix, iy) (`fleet.aoi.sticky_cell`; controller.ellipse_sharing = "area")."""
        return f"{self.root}/ellipse/cell/{int(ix)}/{int(iy)}/{group}"

    def ellipse_cell_any(self, ix: int, iy: int) -> str:
        """Every group's ellipse in cell (ix, iy): one subscription of a leader's 3 x 3
        neighbourhood (`fleet.aoi.neighbourhood`)."""
        return f"{self.root}/ellipse/cell/{int(ix)}/{int(iy)}/*"

    def ellipse_cells_of(self, group: str) -> str:
        """`group`'s ellipse in any cell: the put grant of its members (fleet.net.acl), and
        what a group that must follow `group` wherever it is subscribes to (right of way)."""
        return f"{self.root}/ellipse/cell/*/*/{group}"

    def ellipse_cells(self) -> str:
        """Every group's ellipse in every cell: the subscribe grant of a leader."""
        return f"{self.root}/ellipse/cell/*/*/*"

    def all_pairs(self, group: str, robot: str) -> str:
        return f"{self.root}/allpairs/{group}/r/{robot}"

    def control(self) -> str:
        return f"{self.root}/ctl"

    def ack(self) -> str:
        return f"{self.root}/ack"

    def metrics(self, process: str) -> str:
        return f"{self.root}/metrics/{process}"

    def alive(self, process: str) -> str:
        return f"{self.root}/alive/{process}"

    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    def orchestrator_alive(self) -> str:
        """The orchestrator's liveliness token: every process stops when it goes."""
        return self.alive(ORCHESTRATOR)


def category_of(keys: Keys, key: str) -> Category | None:
    """Classify a concrete key of this run (used by the independent traffic check and the
    recorder). Returns None for keys outside the run."""
    prefix = keys.root + "/"
    if not key.startswith(prefix):
        return None
    parts = key[len(prefix) :].split("/")
    head = parts[0]
    if head == "plant":
        return Category.TRUTH
    if head == "ctl":
        return Category.CONTROL
    if head == "metrics":
        return Category.METRICS
    if head == "ack":
        return Category.SHUTDOWN
    if head == "leaders" or (head == "ellipse" and len(parts) == 5 and parts[1] == "cell"):
        return Category.ELLIPSE
    if head == "allpairs":
        return Category.ALL_PAIRS
    if head == "g":
        if len(parts) == 3 and parts[2] == "dissem":
            return Category.DISSEMINATION
        if len(parts) == 5:
            return {
                "pose": Category.POSE,
                "state": Category.STATE,
                "consensus": Category.CONSENSUS,
                "cmd": Category.COMMAND,
                "telemetry": Category.TELEMETRY,
            }.get(parts[4])
    return None
