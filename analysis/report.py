"""Assemble `report.json` (analysis.report_model.Report) from what a run observed.

Safety figures come from the orchestrator's SafetyMonitor, fed with the plant's ground truth;
QP, latency and communication figures from the processes' final ProcessMetrics messages.
`build_report(scenario, run, seen, wall, outcome)` takes them grouped: who the run was
(RunInfo), what was observed (Observations), wall-clock durations (WallTimes) and how it
ended (Outcome).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis.faults import faults_report
from analysis.report_model import (
    Communication,
    FailedProcess,
    Faults,
    Goal,
    Memory,
    ProcessEntry,
    Qp,
    RecordingStatus,
    Rejected,
    Report,
    RoleMemory,
    Safety,
    Stats,
    Survival,
)
from analysis.safety import SafetyMonitor, SafetySample
from fleet.faults import AnyFault
from fleet.scenario import Scenario
from fleet.wire.keys import ROS2_BRIDGE, Category
from fleet.wire.messages import ProcessMetrics, TrafficCount, Truth


def _stats(samples: list[float], digits: int = 3) -> Stats:
    if not samples:
        return Stats(median=None, p99=None, max=None, n=0)
    a = np.asarray(samples, dtype=float)
    return Stats(
        median=round(float(np.median(a)), digits),
        p99=round(float(np.percentile(a, 99)), digits),
        max=round(float(a.max()), digits),
        n=int(a.size),
    )


@dataclass(frozen=True)
class OutsideMemory:
    """One process's memory as the orchestrator read it from /proc (orchestration.memory):
    role ("robot" for leaders too), peak VmHWM and the largest PSS and USS seen [KiB]."""

    role: str
    vmhwm_kib: int
    pss_kib: int | None
    uss_kib: int | None


def _mib(kib: float) -> float:
    return round(kib / 1024, 1)


def _median_max(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return round(float(np.median(values)), 1), max(values)


def _by_role(outside: Mapping[str, OutsideMemory]) -> dict[str, RoleMemory]:
    roles: dict[str, list[OutsideMemory]] = defaultdict(list)
    for m in outside.values():
        roles[m.role].append(m)
    out = {}
    for role, ms in sorted(roles.items()):
        hwm = _median_max([_mib(m.vmhwm_kib) for m in ms])
        pss = _median_max([_mib(m.pss_kib) for m in ms if m.pss_kib is not None])
        uss = _median_max([_mib(m.uss_kib) for m in ms if m.uss_kib is not None])
        out[role] = RoleMemory(processes=len(ms), peak_vmhwm_median_mib=hwm[0],
                               peak_vmhwm_max_mib=hwm[1], pss_median_mib=pss[0],
                               pss_max_mib=pss[1], uss_median_mib=uss[0], uss_max_mib=uss[1])
    return out


def _memory(metrics: dict[str, ProcessMetrics], outside: Mapping[str, OutsideMemory],
            period_s: float | None) -> Memory:
    """Peak resident memory [MiB] per process as each reported it, the robot processes'
    median and max of that, and the figures the orchestrator read from outside."""
    per = {n: _mib(m.counters["max_rss_kb"])
           for n, m in sorted(metrics.items()) if "max_rss_kb" in m.counters}
    robots = [v for n, v in per.items() if n.startswith("robot-")]
    names = sorted(outside)
    return Memory(
        max_rss_mib=per,
        robot_median_mib=round(float(np.median(robots)), 1) if robots else None,
        robot_max_mib=max(robots) if robots else None,
        peak_vmhwm_mib={n: _mib(outside[n].vmhwm_kib) for n in names},
        pss_mib={n: _mib(p) for n in names if (p := outside[n].pss_kib) is not None},
        uss_mib={n: _mib(u) for n in names if (u := outside[n].uss_kib) is not None},
        by_role=_by_role(outside),
        sample_period_s=period_s if outside else None,
    )


def communication(
    metrics: dict[str, ProcessMetrics],
    sim_time_s: float,
    *,
    scenario: Scenario | None = None,
    orchestrator_traffic: list[TrafficCount] | None = None,
) -> dict[str, Any]:
    """Totals, per category and per (receiver, sender) edge, from every process's counters.

    `messages`/`bytes` count publications (what was put on the network once); `delivered_*`
    count receptions (one publication reaching 3 neighbours counts 3); `dropped` what fault
    filters discarded on reception; `missing` deliveries a process waited for in vain.
    `orchestrator_traffic`: the orchestrator's own counters (its control messages, the truth
    it watches). With `scenario`, also `by_graph_edge`, `by_leader_pair` and `inter_group`
    (see `inter_group_summary`)."""
    cats: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    edges: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    sources = [(name, m.traffic) for name, m in metrics.items()]
    if orchestrator_traffic is not None:
        sources.append(("orchestrator", orchestrator_traffic))
    for name, traffic in sources:
        for tc in traffic:
            c = cats[tc.category]
            if tc.direction == "sent":
                c["messages"] += tc.messages
                c["bytes"] += tc.bytes
            elif tc.direction == "received":
                c["delivered_messages"] += tc.messages
                c["delivered_bytes"] += tc.bytes
                e = edges[f"{tc.peer}->{name}"]
                e[tc.category] += tc.messages
                e["bytes"] += tc.bytes
            else:
                c[tc.direction] += tc.messages
                if tc.direction in ("dropped", "missing"):
                    e = edges[f"{tc.peer}->{name}"]
                    e[f"{tc.direction}:{tc.category}"] += tc.messages
    total = {
        "messages": sum(c.get("messages", 0) for c in cats.values()),
        "bytes": sum(c.get("bytes", 0) for c in cats.values()),
        "delivered_messages": sum(c.get("delivered_messages", 0) for c in cats.values()),
        "delivered_bytes": sum(c.get("delivered_bytes", 0) for c in cats.values()),
    }
    per_s = {}
    if sim_time_s > 0:
        per_s = {
            cat: {
                "messages_per_s": round(c.get("messages", 0) / sim_time_s, 3),
                "bytes_per_s": round(c.get("bytes", 0) / sim_time_s, 1),
                "delivered_per_s": round(c.get("delivered_messages", 0) / sim_time_s, 3),
            }
            for cat, c in sorted(cats.items())
        }
    out: dict[str, Any] = {
        "total": total,
        "by_category": {k: dict(v) for k, v in sorted(cats.items())},
        "by_edge": {k: dict(v) for k, v in sorted(edges.items())},
        "per_second": per_s,
    }
    if scenario is not None:
        out["by_graph_edge"] = _by_graph_edge(scenario, out["by_edge"])
        out["by_leader_pair"] = _by_leader_pair(scenario, out["by_edge"])
        out["inter_group"] = inter_group_summary(scenario, metrics)
    return out


def _by_graph_edge(scenario: Scenario, by_edge: dict[str, dict[str, int]]) -> dict[str, Any]:
    """Each formation edge "<group>:<a>-<b>": deliveries both ways of state and consensus."""
    out: dict[str, Any] = {}
    for g in scenario.groups:
        for a, b in g.edge_list():
            e: dict[str, int] = defaultdict(int)
            for src, dst in ((a, b), (b, a)):
                for k, v in by_edge.get(f"{src}->robot-{dst}", {}).items():
                    if k in (Category.STATE, Category.CONSENSUS) or k.startswith(
                        ("dropped:", "missing:")
                    ):
                        e[k] += v
            out[f"{g.id}:{a}-{b}"] = dict(e)
    return out


def _by_leader_pair(scenario: Scenario, by_edge: dict[str, dict[str, int]]) -> dict[str, Any]:
    """Each ordered leader pair "<g>-><h>": ellipses of g's leader delivered to h's leader."""
    out: dict[str, Any] = {}
    if scenario.controller.inter_group != "leaders":
        return out
    for g in scenario.groups:
        for h in scenario.groups:
            if g.id == h.id:
                continue
            edge = by_edge.get(f"leader:{g.id}->robot-{h.leader}", {})
            out[f"{g.id}->{h.id}"] = {
                k: v for k, v in edge.items() if Category.ELLIPSE in k
            }
    return out


def expected_inter_group_per_step(scenario: Scenario) -> float:
    """Deliveries per control step that carry information across or about other groups,
    as the scheme's design predicts (fault-free, every robot alive).

    leaders: c(c-1) ellipses between leaders, plus per group with the direct path n_k - 1
    disseminations, plus per group on the consensus path every consensus delivery
    (2|E_k| per round, max(consensus_rounds, dissemination_rounds) rounds: each round
    carries zeta); all_pairs: sum over robots of N - n_k, i.e. N(N - n) for equal groups."""
    groups = scenario.groups
    c = len(groups)
    if c < 2:
        return 0.0
    ctl = scenario.controller
    if ctl.inter_group == "all_pairs":
        n_total = sum(len(g.robots) for g in groups)
        return float(sum(len(g.robots) * (n_total - len(g.robots)) for g in groups))
    total = c * (c - 1)
    for g in groups:
        n_k = len(g.robots)
        if g.dissemination_path(ctl) == "direct":
            total += n_k - 1
        else:
            rounds = max(ctl.consensus_rounds, ctl.dissemination_rounds)
            total += 2 * len(g.edge_list()) * rounds
    return float(total)


def inter_group_summary(scenario: Scenario, metrics: dict[str, ProcessMetrics]) -> dict[str, Any]:
    """Messages received across or about other groups, per control step.

    Counted at the receivers (deliveries): leaders scheme: leader_ellipse (leader <- other
    leaders), leader_dissemination (members <- own leader) and, for a group on the consensus
    dissemination path, every consensus delivery (each round carries the zeta estimates of
    the other groups, so the whole round counts, centroid included: an upper bound that
    favours the baseline); all_pairs: allpairs_state deliveries. control_steps: the most
    control ticks any robot executed. The run's last tick may be cut short by the stop, so
    a fault-free run has expected * (steps - 1) <= total <= expected * steps
    (`matches_expected`)."""
    scheme = scenario.controller.inter_group
    robots = {n: m for n, m in metrics.items() if m.role in ("robot", "leader")}
    steps = max((int(m.counters.get("ticks", 0)) for m in robots.values()), default=0)
    counted: dict[str, int] = defaultdict(int)
    nbytes = 0
    for m in robots.values():
        consensus_path = m.extra.get("dissemination") == "consensus"
        for tc in m.traffic:
            if tc.direction != "received":
                continue
            cat = tc.category
            inter = (
                cat == Category.ALL_PAIRS
                if scheme == "all_pairs"
                else cat in (Category.ELLIPSE, Category.DISSEMINATION)
                or (cat == Category.CONSENSUS and consensus_path and len(scenario.groups) > 1)
            )
            if inter:
                key = "consensus_zeta" if cat == Category.CONSENSUS else str(cat)
                counted[key] += tc.messages
                nbytes += tc.bytes
    total = sum(counted.values())
    expected = expected_inter_group_per_step(scenario)
    return {
        "scheme": scheme,
        "control_steps": steps,
        "deliveries": dict(sorted(counted.items())),
        "total_deliveries": total,
        "total_bytes": nbytes,
        "per_control_step": round(total / steps, 3) if steps else None,
        "bytes_per_control_step": round(nbytes / steps, 1) if steps else None,
        "expected_per_control_step": expected,
        "matches_expected": expected * (steps - 1) <= total <= expected * steps,
    }


@dataclass(frozen=True)
class RunInfo:
    """Who the run was: its id, the time mode ("lockstep", "realtime"; "unknown" when
    rebuilt) and the rate factor (None when unknown)."""

    run_id: str
    mode: str
    rate_factor: float | None


@dataclass(frozen=True)
class Observations:
    """What the orchestrator (or a recording) saw: the safety monitor fed with ground truth,
    the final and the latest truth, the monitor's latest sample, every process's final
    metrics, the orchestrator's own traffic, the faults injected at run time with the
    simulated time [s] each arrived, the processes' memory read from outside (by name, with
    the VmHWM sampling period [s]) and the recording's status (None: not recorded)."""

    monitor: SafetyMonitor
    metrics: Mapping[str, ProcessMetrics]
    final: Truth | None
    last_truth: Truth | None
    last_sample: SafetySample | None
    orchestrator_traffic: list[TrafficCount] | None = None
    # the orchestrator's own rejected messages: key -> reason -> count
    orchestrator_rejected: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    # records a report rebuilt from a recording skipped as junk: topic -> reason -> count
    # (under `rejected.by_process.report`)
    reader_rejected: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    injected: Sequence[tuple[AnyFault, float]] = ()
    outside_memory: Mapping[str, OutsideMemory] = field(default_factory=dict)
    memory_period_s: float | None = None
    recording: RecordingStatus | None = None


@dataclass(frozen=True)
class WallTimes:
    """Wall-clock durations [s]: the whole run, launch to the first ground truth,
    Control(start) to the final ground truth, and the budget the run had from
    Control(start) (None when unknown)."""

    wall_time_s: float
    startup_s: float | None = None
    run_wall_s: float | None = None
    budget_s: float | None = None


@dataclass(frozen=True)
class Outcome:
    """How the run ended: its processes, the failure (if any) and the processes behind it,
    whether it was interrupted or ran out of its wall-clock budget, and the surviving side
    of failures (None when rebuilt)."""

    processes: list[ProcessEntry] = field(default_factory=list)
    failure: str | None = None
    failed: list[FailedProcess] = field(default_factory=list)
    interrupted: bool = False
    survival: Survival | None = None
    budget_exceeded: bool = False


def _round_or_none(x: float | None, digits: int) -> float | None:
    return round(x, digits) if x is not None else None


def plant_metrics(metrics: Mapping[str, ProcessMetrics]) -> ProcessMetrics | None:
    """The final metrics of the process that owned the run's clock and ground truth: the
    plant, or the ROS 2 bridge in its place (plant = "ros2"); None if none arrived."""
    return metrics.get("plant") or metrics.get(ROS2_BRIDGE)


def _goal(seen: Observations, sim_t: float) -> Goal:
    """The plant's goal figures, else the final truth's flag and the monitor's last error.

    A plant stopped before its end (a wall-clock abort, an interrupt) reports no final
    error: the error of the last ground truth received stands in for it."""
    plant = plant_metrics(seen.metrics)
    extra = (plant.extra.get("goal") if plant is not None else None) or {}
    reached = bool(seen.final.goal_reached) if seen.final is not None else False
    last = seen.last_sample
    final_err = extra.get("final_max_error_m")
    if final_err is None and last is not None and last.goal_error.size:
        final_err = float(np.max(last.goal_error))
    return Goal(
        reached=reached,
        time_s=extra.get("time_s", round(sim_t, 6) if reached else None),
        final_max_error_m=final_err,
    )


def _qp(robots: list[ProcessMetrics]) -> Qp:
    def csum(name: str) -> int:
        return sum(int(m.counters.get(name, 0)) for m in robots)

    # the families whose rows gave way in some relaxed QP (counters qp_relaxed_<family>)
    pre = "qp_relaxed_"
    fams = sorted({k[len(pre):] for m in robots for k in m.counters if k.startswith(pre)})

    return Qp(
        solves=csum("qp_solves"),
        relaxed=csum("qp_relaxed"),
        stopped=csum("qp_stopped"),
        deadlock_nudges=csum("deadlock_nudges"),
        max_slack=max((float(m.extra.get("max_slack", 0.0)) for m in robots), default=0.0),
        solve_time_us=_stats([x for m in robots for x in m.samples.get("qp_solve_us", [])], 2),
        relaxed_by_family={fam: csum(f"qp_relaxed_{fam}") for fam in fams},
        max_slack_by_family={fam: max(float((m.extra.get("max_slack_by_family") or {}).get(
            fam, 0.0)) for m in robots) for fam in fams},
    )


def _faults(scenario: Scenario, seen: Observations, sim_t: float,
            survival: Survival | None) -> Faults:
    """Scheduled faults, then those injected at run time (from the time they arrived)."""
    n = len(scenario.faults)
    section = faults_report(
        [*scenario.faults, *(f for f, _ in seen.injected)], dict(seen.metrics),
        seen.monitor.time_series(), seen.monitor.edge_a, sim_t,
        starts={n + j: t for j, (_, t) in enumerate(seen.injected)},
    )
    return Faults(**section, survival=survival)


def _rejected(seen: Observations) -> Rejected:
    """Rejected messages of every process (`extra["rejected"]` of its metrics) and of the
    orchestrator."""
    per: dict[str, dict[str, dict[str, int]]] = {}
    sources = [(n, m.extra.get("rejected") or {}) for n, m in seen.metrics.items()]
    for name, by_key in [*sources, ("orchestrator", seen.orchestrator_rejected),
                         ("report", seen.reader_rejected)]:
        if by_key:
            per[name] = {k: {r: int(n) for r, n in v.items()} for k, v in by_key.items()}
    reasons: dict[str, int] = defaultdict(int)
    for by_key in per.values():
        for by_reason in by_key.values():
            for r, n in by_reason.items():
                reasons[r] += n
    return Rejected(total=sum(reasons.values()), by_reason=dict(sorted(reasons.items())),
                    by_process=dict(sorted(per.items())))


def build_report(scenario: Scenario, run: RunInfo, seen: Observations, wall: WallTimes,
                 outcome: Outcome) -> Report:
    """report.json of a run (its model_dump() is the file)."""
    sim_t = float(seen.last_truth.stamp) if seen.last_truth is not None else 0.0
    metrics = dict(seen.metrics)
    plant = plant_metrics(metrics)
    robots = [m for m in metrics.values() if m.role == "robot"]
    lat_ms = [x for m in robots for x in m.samples.get("control_latency_ms", [])]
    return Report(
        scenario=scenario.name,
        run_id=run.run_id,
        mode=run.mode,
        rate_factor=run.rate_factor,
        seed=scenario.seed,
        group_avoidance=scenario.controller.group_avoidance,
        inter_group=scenario.controller.inter_group,
        sim_time_s=round(sim_t, 6),
        wall_time_s=round(wall.wall_time_s, 3),
        startup_s=_round_or_none(wall.startup_s, 3),
        run_wall_s=_round_or_none(wall.run_wall_s, 3),
        realtime_factor=round(sim_t / wall.run_wall_s, 2) if wall.run_wall_s else None,
        memory=_memory(metrics, seen.outside_memory, seen.memory_period_s),
        interrupted=outcome.interrupted,
        failure=outcome.failure,
        failed_processes=list(outcome.failed),
        processes=list(outcome.processes),
        goal=_goal(seen, sim_t),
        safety=Safety.model_validate(seen.monitor.summary()),
        qp=_qp(robots),
        control_latency_ms=_stats(lat_ms, 4),
        communication=Communication.model_validate(communication(
            metrics, sim_t, scenario=scenario, orchestrator_traffic=seen.orchestrator_traffic
        )),
        plant={k: v for k, v in (plant.extra if plant is not None else {}).items()
               if k not in ("goal", "faults", "rejected")},
        metrics_from=sorted(metrics),
        faults=_faults(scenario, seen, sim_t, outcome.survival),
        wall_budget_s=_round_or_none(wall.budget_s, 1),
        wall_budget_exceeded=outcome.budget_exceeded,
        recording=seen.recording,
        rejected=_rejected(seen),
    )
