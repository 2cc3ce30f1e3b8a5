"""Every wire message of formation-fleet, as pydantic models (JSON on the wire).

Each message carries a header: `seq` (per-publisher sequence number, from 0), `stamp`
(simulated time [s] the content refers to), `tick` (control-tick index the content
belongs to; -1 when not tied to a tick) and `sender` (process name). Frames: all positions
are in the world frame [m], headings and angles [rad] counter-clockwise from +x.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypedDict, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from fleet.errors import TransportError

Vec2 = tuple[float, float]
NonNeg = Annotated[int, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]

# Checks that need nothing but the message itself live here, in the models, and run in
# pydantic's (compiled) parser at decode: every float of every message is finite
# (`allow_inf_nan=False`: NaN, inf and numbers that overflow to inf, such as 1e309, are a
# validation error) and an ellipse's semi-axes are > 0. Checks that need the scenario or
# the receiver's state (ranges, ids, list lengths, ticks, seq) are `fleet.wire.checks`.
_WIRE = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Header(TypedDict):
    """The header fields a process fills once per tick, for every message it publishes in
    it (all but the per-publisher `seq`): `Command(seq=pub.next_seq(), ..., **hdr)` with
    `hdr: Header` is type-checked field by field, unlike a dict[str, Any]."""

    stamp: float
    tick: int
    sender: str


class Message(BaseModel):
    """Common header. Subclasses add their payload."""

    model_config = _WIRE

    seq: NonNeg
    stamp: float
    tick: int = -1
    sender: str


class Truth(Message):
    """Ground truth published by the plant every plant step.

    robots: ids in scenario order; poses: (N, 3) [x m, y m, phi rad] of the wheel centres;
    commands: (N, 2) [v m/s, omega rad/s] applied during the step that ends at `stamp`;
    braked: ids whose commands timed out and were braked to zero. `control_tick` is true on
    steps where the robots are asked for a new command; `final` on the last step of a run.

    Truth is published once per camera image (and on the final step); `substeps` holds the
    poses (each (N, 3)) of the plant steps since the previous Truth, oldest first, at times
    stamp - (len(substeps) - j) * plant_dt, so ground truth keeps the plant's full resolution
    with one message per camera image instead of one per plant step.
    """

    robots: list[str]
    poses: list[tuple[float, float, float]]
    commands: list[Vec2]
    substeps: list[list[tuple[float, float, float]]] = []
    plant_dt: float = 0.0
    braked: list[str] = []
    control_tick: bool = False
    final: bool = False
    goal_reached: bool = False

    def samples(self) -> tuple[list[float], list[list[tuple[float, float, float]]]]:
        """Every plant step this message carries, oldest first: times (T,) [s] and poses
        (T, N, 3) (the substeps, then `poses` at `stamp`); T = len(substeps) + 1."""
        n_sub = len(self.substeps)
        times = [self.stamp - (n_sub - j) * self.plant_dt for j in range(n_sub)]
        return [*times, self.stamp], [*self.substeps, self.poses]


class Pose(Message):
    """Camera measurement of one robot's wheel-centre pose [x m, y m, phi rad] (noisy).
    `stamp` is the time the image was taken (earlier than publication if latency is set)."""

    robot: str
    x: float
    y: float
    phi: float


class State(Message):
    """A robot's estimate of its own look-ahead point p_i [m], sent to graph neighbours,
    and the point velocity u [m/s] (world frame) it applied at its previous tick (the
    "shared" formation rows read it; (0, 0) before its first tick)."""

    robot: str
    point: Vec2
    velocity: Vec2 = (0.0, 0.0)
    # Round 0 of the tick's consensus (Consensus' centroid and zeta), carried here instead
    # of in a Consensus of its own when the sender knows it as the State goes out: one
    # message per neighbour and tick less (agents/robot.py). None: not carried.
    centroid: Vec2 | None = None
    zeta: dict[str, list[float]] = {}

    def carried_consensus(self) -> Consensus | None:
        """The round-0 Consensus this State carries (same header and seq), or None."""
        if self.centroid is None:
            return None
        # every field was validated with this State: no second validation
        return Consensus.model_construct(
            seq=self.seq, stamp=self.stamp, tick=self.tick, sender=self.sender,
            robot=self.robot, round=0, centroid=self.centroid, zeta=self.zeta)


class EllipseState(BaseModel):
    """zeta of one group: centre [m], semi-axes a >= b > 0 [m], major-axis angle theta [rad]
    (unwrapped, continuous), and its estimated rates (world frame, m/s and rad/s)."""

    model_config = _WIRE

    group: str
    centre: Vec2
    a: Positive
    b: Positive
    theta: float
    centre_velocity: Vec2 = (0.0, 0.0)
    theta_rate: float = 0.0
    # simulated time [s] of the leader's pose this ellipse was computed from (its age is
    # what the trust policy of docs/FAILURES.md looks at); None when unknown
    stamp: float | None = None


class Consensus(Message):
    """One round of dynamic average consensus between graph neighbours.

    centroid: this robot's estimate of its formation's centroid [m];
    zeta: dissemination estimates, group id -> the 8-vector of `leader.role.pack`,
    n_k-scaled at the leader: [1, cx, cy, theta, vcx, vcy, theta_rate, stamp] (only in the
    consensus dissemination path; empty otherwise)."""

    robot: str
    round: NonNeg
    centroid: Vec2
    zeta: dict[str, list[float]] = {}


class Ellipse(Message):
    """A leader's own formation ellipse, on the group-level topic shared by leaders."""

    ellipse: EllipseState


class Dissemination(Message):
    """Leader -> own group (direct path): the other groups' ellipses it knows."""

    group: str
    ellipses: list[EllipseState]


class Command(Message):
    """A robot's unicycle command [v m/s, omega rad/s] for control tick `tick`."""

    robot: str
    v: float
    omega: float


class AllPairsState(Message):
    """Baseline scheme only: a robot's point for every robot of every other group."""

    robot: str
    group: str
    point: Vec2


class Telemetry(Message):
    """Per-control-step diagnostics of one robot's safety filter (for recording/figures).

    u, u_nominal: [m/s] in the world frame; h: family -> values (believed, not ground truth);
    slack: max slack of a relaxed solve (0 otherwise). Diagnostics only (the recorder
    draws them, no process acts on them): the one model whose floats may be non-finite
    (an h of inf is drawn as no value)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=True)

    robot: str
    status: str
    u: Vec2
    u_nominal: Vec2
    slack: float
    h: dict[str, list[float]]
    solve_time_us: float
    point: Vec2
    holding: bool = False


class Control(Message):
    """Orchestrator -> everyone: start, stop, apply a fault (payload holds its spec), or ack:
    payload {"names": [...]} lists the processes whose final metrics it has received (a
    process waits for that before closing its session, so its account is never lost)."""

    command: Literal["start", "stop", "fault", "ack"]
    payload: dict[str, Any] = {}


class TrafficCount(BaseModel):
    """Messages and bytes a process moved in one direction, category and peer."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    direction: Literal["sent", "received", "dropped", "missing"]
    category: str
    peer: str
    messages: NonNeg = 0
    bytes: NonNeg = 0


# -- the typed part of ProcessMetrics.extra --------------------------------------------
# Every key of `extra` that some reader (orchestrator, report, `report run.mcap`) looks at
# has a type here; a message whose known key has another type is a schema error at decode,
# so no reader ever meets a string where it adds numbers (issue 22, case 1). Keys nobody
# reads stay free JSON (the plant's extras go into report.json as they came).
_EXTRA = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)
NonNegFloat = Annotated[float, Field(ge=0)]


class TrustExtra(BaseModel):
    """A robot's trust summary (agents.trust): longest age [s] per data source, time [s]
    and episodes holding, the age limit [s]."""

    model_config = _EXTRA

    max_data_age_s: dict[str, NonNegFloat] = {}
    holding_s: NonNegFloat = 0.0
    hold_episodes: NonNeg = 0
    max_age_limit_s: NonNegFloat | None = None


class LeaderChangeExtra(BaseModel):
    """One re-election (agents.leadership.LeaderChange; "from" is a keyword)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True,
                              populate_by_name=True, serialize_by_alias=True)

    group: str
    from_: str | None = Field(default=None, alias="from")
    to: str | None = None
    tick: int | None = None
    sim_time_s: float | None = None


class FaultStatExtra(BaseModel):
    """One active fault's counts in one process (fleet.faults.FaultInjector.stats)."""

    model_config = _EXTRA

    index: NonNeg
    kind: str
    spec: str
    start_s: float | None = None
    considered: NonNeg = 0
    dropped: NonNeg = 0
    delayed: NonNeg = 0
    recent: list[Annotated[list[float], Field(min_length=4, max_length=4)]] = []


class GoalExtra(BaseModel):
    """The plant's (or bridge's) goal figures."""

    model_config = _EXTRA

    reached: bool = False
    time_s: NonNegFloat | None = None
    final_max_error_m: NonNegFloat | None = None


class PublishLogExtra(BaseModel):
    """Why a process's publish log stopped early (fleet.net.publog), and what it lost."""

    model_config = _EXTRA

    error: str
    lost: NonNeg = 0


class MetricsExtra(BaseModel):
    """The keys of `ProcessMetrics.extra` that are read, each with its type (all optional:
    each role fills its own). Other keys are allowed, as free JSON."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False, strict=True)

    # every process (fleet.runtime): rejected messages key -> reason -> n, fault counts
    rejected: dict[str, dict[str, NonNeg]] = {}
    faults: list[FaultStatExtra] = []
    publish_log: PublishLogExtra | None = None
    # robots
    max_slack: NonNegFloat = 0.0
    max_slack_by_family: dict[str, NonNegFloat] = {}
    leader: bool = False
    trust: TrustExtra | None = None
    leader_changes: list[LeaderChangeExtra] = []
    group: str = ""
    dissemination: str = ""
    # plant / ROS 2 bridge
    goal: GoalExtra | None = None
    sim_time_s: NonNegFloat | None = None
    mode: str = ""


def _typed_extra(v: Any) -> dict[str, Any]:
    """`extra` checked against MetricsExtra; returned as the dict it is read as (the keys
    that were sent, nested models as plain JSON)."""
    return MetricsExtra.model_validate(v).model_dump(exclude_unset=True, by_alias=True)


class ProcessMetrics(Message):
    """A process's final account, published once on its metrics key when it stops.

    traffic: counts by direction/category/peer; samples: named lists of raw samples
    (e.g. 'qp_solve_us', 'control_latency_ms'); counters: named integers (e.g. 'qp_relaxed');
    extra: role-specific JSON, every key that is read typed by `MetricsExtra`."""

    name: str
    role: str
    pid: int
    traffic: list[TrafficCount]
    samples: dict[str, list[float]] = {}
    counters: dict[str, int] = {}
    extra: Annotated[dict[str, Any], AfterValidator(_typed_extra)] = {}


M = TypeVar("M", bound=BaseModel)


def encode(msg: BaseModel) -> bytes:
    """Serialise a message to its wire bytes (UTF-8 JSON)."""
    return msg.model_dump_json().encode()


def decode(model: type[M], payload: bytes, *, key: str = "?") -> M:
    """Parse wire bytes into `model`; raises TransportError naming the key on bad input."""
    try:
        return model.model_validate_json(payload)
    except ValidationError as exc:
        raise TransportError(f"bad {model.__name__} message on {key}: {exc}") from exc


def decode_or_reason(model: type[M], payload: bytes) -> tuple[M | None, str]:
    """Parse wire bytes into `model`, never raising: (message, "") or (None, reason) with
    reason "json" (not JSON), "non_finite" (NaN or inf in a number), "range" (e.g. an
    ellipse axis <= 0) or "schema" (anything else: missing or unknown field, wrong type).
    The reason is worked out only on failure, so the good path costs one parse."""
    try:
        return model.model_validate_json(payload), ""
    except ValidationError as exc:
        return None, _reason(exc)


def _reason(exc: ValidationError) -> str:
    types = {e["type"] for e in exc.errors(include_url=False, include_context=False,
                                            include_input=False)}
    if "json_invalid" in types or "json_type" in types:
        return "json"
    if "finite_number" in types:
        return "non_finite"
    if types & {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}:
        return "range"
    return "schema"


ALL_MESSAGES: tuple[type[Message], ...] = (
    Truth,
    Pose,
    State,
    Consensus,
    Ellipse,
    Dissemination,
    Command,
    AllPairsState,
    Telemetry,
    Control,
    ProcessMetrics,
)
