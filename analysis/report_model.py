"""The shape of `report.json`: a tree of pydantic models whose `model_dump()` is the file.

Field order is the file's key order (docs/DESIGN.md and the end-to-end tests read these
names). Units are in the names: `_s` seconds (simulated unless the name says wall), `_m`
metres, `_us`/`_ms` micro/milliseconds, `_mib` MiB. Sections whose inner keys depend on the
run (per process, per category, per edge, per fault) are typed dictionaries; values that other
processes put in their metrics (plant extras, fault counters) stay as they arrived.
`Report.model_validate(json.loads(text))` reads a report.json back.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer

# A number another process measured and sent in its metrics: kept int or float as it came
# (a float field would turn an int 0 into 0.0 in the file).
Number = int | float


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_by_name=True, serialize_by_alias=True)


class Stats(_Section):
    """Summary of a sample set, rounded (None with no samples)."""

    median: float | None
    p99: float | None
    max: float | None
    n: int


class RoleMemory(_Section):
    """Memory of the processes of one role measured from outside [MiB]: the median and the
    largest over those processes (None without a sample)."""

    processes: int
    peak_vmhwm_median_mib: float | None
    peak_vmhwm_max_mib: float | None
    pss_median_mib: float | None
    pss_max_mib: float | None
    uss_median_mib: float | None
    uss_max_mib: float | None


class Memory(_Section):
    """Memory per process [MiB].

    max_rss_mib, robot_median_mib, robot_max_mib: each process's own VmHWM as it reported it
    in its final metrics, i.e. before its exit work (robot_*: over the robot processes).
    Measured from outside by the orchestrator (orchestration.memory), per process name:
    peak_vmhwm_mib the last VmHWM read while it ran (its peak RSS, exit work included but for
    the last sampling interval), pss_mib and uss_mib the largest PSS (shared pages divided
    among their users) and USS (private pages) seen; by_role summarises them per role
    ("robot" holds the leaders too; "orchestrator" is the router process itself);
    sample_period_s the main loop's VmHWM period [s wall]. Empty / None in a rebuilt report."""

    max_rss_mib: dict[str, float]
    robot_median_mib: float | None
    robot_max_mib: float | None
    peak_vmhwm_mib: dict[str, float] = Field(default_factory=dict)
    pss_mib: dict[str, float] = Field(default_factory=dict)
    uss_mib: dict[str, float] = Field(default_factory=dict)
    by_role: dict[str, RoleMemory] = Field(default_factory=dict)
    sample_period_s: float | None = None


class ProcessEntry(_Section):
    name: str
    role: str
    pid: int | None
    exit_code: int | None


class FailedProcess(_Section):
    name: str
    exit_code: int | None
    why: str | None


class Goal(_Section):
    """reached: every look-ahead point within tolerance of its goal; time_s [s]."""

    reached: bool
    time_s: float | None
    final_max_error_m: float | None


class Violation(_Section):
    """An episode of ground-truth h < 0: start/end [s] of its negative samples, worst h
    (a body family's h is its clearance [m], analysis.bodies)."""

    family: str
    who: str
    start_s: float
    end_s: float
    worst: float


class BodyFamily(_Section):
    """One body family on ground truth (analysis.bodies): counts = it is a violation family
    in this run (boundary only with field.boundary_cbf; a family without constraints does
    not count); min_clearance_m the smallest signed clearance [m] (< 0: a wheel centre
    inside an obstacle, closer than radius_m to the field edge, or two wheel centres closer
    than 2 radius_m; None without constraints), worst_penetration_m = max(0, -that) [m],
    time_s [s] and who (robot/obstacleK, robot or "ri-rj") of that smallest clearance."""

    counts: bool
    min_clearance_m: float | None
    worst_penetration_m: float
    time_s: float | None
    who: str | None


class Bodies(_Section):
    """Robot bodies (discs of robot.radius_m at the wheel centres) per family."""

    body_obstacle: BodyFamily
    body_boundary: BodyFamily
    body_intergroup: BodyFamily
    body_intragroup: BodyFamily


class Safety(_Section):
    """Ground-truth safety figures (None where the quantity does not exist). violations
    holds the look-ahead point families and the body families (worst = smallest clearance
    [m] for those); bodies is None in a report written before bodies were checked."""

    formation_max_abs_error_m: float | None
    min_h_formation: float | None
    min_h_obstacle: float | None
    min_h_group: float | None
    min_intergroup_distance_m: float | None
    violations: list[Violation]
    bodies: Bodies | None = None


class Qp(_Section):
    """The robots' QP counters summed, the largest slack and the solve times [us]."""

    solves: int
    relaxed: int
    stopped: int
    deadlock_nudges: int
    max_slack: float
    solve_time_us: Stats
    # family -> relaxed QPs in which its rows gave way / its largest slack (row units); last
    # so that reports of runs without them read alike
    relaxed_by_family: dict[str, int] = {}
    max_slack_by_family: dict[str, float] = {}


class Totals(_Section):
    """Publications (messages, bytes) and receptions (delivered_*) of the whole run."""

    messages: int
    bytes: int
    delivered_messages: int
    delivered_bytes: int


class Rates(_Section):
    """Per second of simulated time."""

    messages_per_s: float
    bytes_per_s: float
    delivered_per_s: float


class InterGroup(_Section):
    """Deliveries across or about other groups (analysis.report.inter_group_summary)."""

    scheme: str
    control_steps: int
    deliveries: dict[str, int]
    total_deliveries: int
    total_bytes: int
    per_control_step: float | None
    bytes_per_control_step: float | None
    expected_per_control_step: float
    matches_expected: bool


class Communication(_Section):
    """analysis.report.communication with the scenario: counts by category, by
    "<sender>-><receiver>" edge, by formation edge and by leader pair."""

    total: Totals
    by_category: dict[str, dict[str, int]]
    by_edge: dict[str, dict[str, int]]
    per_second: dict[str, Rates]
    by_graph_edge: dict[str, dict[str, int]]
    by_leader_pair: dict[str, dict[str, int]]
    inter_group: InterGroup


class SurvivalRobot(_Section):
    """One robot's view of failures, from its final metrics: the longest age [s] per data
    source, the time [s] and episodes it held, the leader changes it saw."""

    max_data_age_s: dict[str, Number]
    holding_s: Number
    hold_episodes: int
    leader_changes_seen: list[Any]


class ProcessActionRecord(_Section):
    """A kill/stop/cont signal the orchestrator sent, at simulated time sim_time_s [s]."""

    process: str
    action: str
    sim_time_s: float
    fault_index: int | None


class Detection(_Section):
    """A robot's liveliness token vanished; latency from the orchestrator's own kill, wall
    and simulated [s] (None when nobody here killed it)."""

    process: str
    sim_time_s: float
    latency_s: float | None
    latency_sim_s: float | None


class RestartRecord(_Section):
    process: str
    sim_time_s: float
    exit_code: int | None
    why: str | None


class LeaderChange(_Section):
    group: str
    from_: str | None = Field(alias="from")
    to: str | None
    sim_time_s: float


class Survival(_Section):
    """The surviving side of the faults section (docs/FAILURES.md)."""

    restart_policy: str
    max_data_age_limit_s: float | None
    longest_data_age_s: dict[str, float]
    holding_s_total: float
    robots: dict[str, SurvivalRobot]
    process_actions: list[ProcessActionRecord]
    detections: list[Detection]
    max_detection_latency_s: float | None
    restarts: list[RestartRecord]
    leader_changes: list[LeaderChange]


class Faults(_Section):
    """Scheduled and injected faults (analysis.faults.faults_report: windows, per-fault
    counts, drops per link, margins inside/outside the windows) and, from a live run, the
    surviving side. `survival` is left out of the file when absent (a rebuilt report)."""

    count: int
    windows: list[dict[str, Any]]
    per_fault: list[dict[str, Any]]
    dropped_by_link: dict[str, Any]
    margins: dict[str, Any]
    survival: Survival | None = None

    @model_serializer(mode="wrap")
    def _drop_absent_survival(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        if out.get("survival") is None:
            out.pop("survival", None)
        return out


class RecordingStatus(_Section):
    """What the run's recording holds (analysis.recording): `complete` when it is finalised,
    the recorder dropped nothing and its covered span of simulated time [s] (the stamps of
    the fleet messages in it) reaches the run's end `run_sim_time_s` within one ground-truth
    period; `problems` says why not. messages: the messages it holds; dropped: what the
    recorder could not queue (None when unknown, as in a file cut short)."""

    file: str
    complete: bool
    finalised: bool
    covered_from_s: float | None
    covered_to_s: float | None
    run_sim_time_s: float | None
    messages: int
    dropped: int | None
    problems: list[str]


class ExitStatus(_Section):
    """The exit code of `orchestrator.py run` and what it means (README, "Exit codes")."""

    code: int
    meaning: str


class Rejected(_Section):
    """Received messages dropped at decode (fleet.wire.checks) and subscriber callbacks that
    raised ("callback_error"), over every process: total, by reason, and by process -> key
    -> reason (docs/COMMUNICATION.md, "Validation")."""

    total: int
    by_reason: dict[str, int]
    by_process: dict[str, dict[str, dict[str, int]]]


class Report(_Section):
    """report.json of a run. Wall-clock fields (wall_time_s, startup_s, run_wall_s,
    realtime_factor, memory, processes) differ between two runs of the same scenario; the
    rest of a lockstep run does not."""

    model_config = ConfigDict(extra="ignore")

    scenario: str
    run_id: str
    mode: str
    rate_factor: float | None
    seed: int
    group_avoidance: str
    inter_group: str
    sim_time_s: float
    wall_time_s: float
    startup_s: float | None
    # Control(start) to the final ground truth [wall s]: the speed of the simulation itself
    run_wall_s: float | None
    realtime_factor: float | None
    memory: Memory
    interrupted: bool
    failure: str | None
    failed_processes: list[FailedProcess]
    processes: list[ProcessEntry]
    goal: Goal
    safety: Safety
    qp: Qp
    control_latency_ms: Stats
    communication: Communication
    # the plant's own figures (steps, lockstep waits, command time-outs, braked robots)
    plant: dict[str, Any]
    metrics_from: list[str]
    faults: Faults
    # the wall-clock budget [s] of the run (None when rebuilt) and whether it ran out
    wall_budget_s: float | None = None
    wall_budget_exceeded: bool = False
    # None: nothing recorded (--no-record)
    recording: RecordingStatus | None = None
    # None in a rebuilt report (the rebuild's own exit code is its command's)
    exit: ExitStatus | None = None
    rejected: Rejected | None = None


class RebuiltReport(Report):
    """A report rebuilt from a recording (analysis.rebuild): the file it came from and
    whether the recording was closed properly."""

    rebuilt_from: str
    recording_finalised: bool
