"""Assemble `report.json` from what a run observed.

Safety figures come from the orchestrator's SafetyMonitor, fed with the plant's ground truth;
QP, latency and communication figures from the processes' final ProcessMetrics messages.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np

from fleet.messages import ProcessMetrics, Truth
from fleet.safety import SafetyMonitor, SafetySample
from fleet.scenario import Scenario


def _stats(samples: list[float], digits: int = 3) -> dict[str, float | None]:
    if not samples:
        return {"median": None, "p99": None, "max": None, "n": 0}  # type: ignore[dict-item]
    a = np.asarray(samples, dtype=float)
    return {
        "median": round(float(np.median(a)), digits),
        "p99": round(float(np.percentile(a, 99)), digits),
        "max": round(float(a.max()), digits),
        "n": int(a.size),
    }


def communication(metrics: dict[str, ProcessMetrics], sim_time_s: float) -> dict[str, Any]:
    """Totals, per category and per (receiver, sender) edge, from every process's counters.

    `messages`/`bytes` count publications (what was put on the network once); `delivered_*`
    count receptions (one publication reaching 3 neighbours counts 3); `dropped` what fault
    filters discarded on reception; `missing` deliveries a process waited for in vain."""
    cats: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    edges: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for name, m in metrics.items():
        for tc in m.traffic:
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
    return {
        "total": total,
        "by_category": {k: dict(v) for k, v in sorted(cats.items())},
        "by_edge": {k: dict(v) for k, v in sorted(edges.items())},
        "per_second": per_s,
    }


def build_report(
    *,
    scenario: Scenario,
    cfg: Any,
    run_id: str,
    monitor: SafetyMonitor,
    metrics: dict[str, ProcessMetrics],
    final: Truth | None,
    last_truth: Truth | None,
    last_sample: SafetySample | None,
    wall_time_s: float,
    startup_s: float | None,
    processes: list[dict[str, Any]],
    failure: str | None,
    failed: list[dict[str, Any]],
    interrupted: bool,
) -> dict[str, Any]:
    """The report.json dictionary (names fixed by the runtime issue; others add keys)."""
    sim_t = float(last_truth.stamp) if last_truth is not None else 0.0
    plant = metrics.get("plant")
    goal_extra = (plant.extra.get("goal") if plant is not None else None) or {}
    reached = bool(final.goal_reached) if final is not None else False
    robots = [m for m in metrics.values() if m.role == "robot"]
    solve_us = [x for m in robots for x in m.samples.get("qp_solve_us", [])]
    lat_ms = [x for m in robots for x in m.samples.get("control_latency_ms", [])]

    def csum(name: str) -> int:
        return sum(int(m.counters.get(name, 0)) for m in robots)

    safety = monitor.summary()
    return {
        "scenario": scenario.name,
        "run_id": run_id,
        "mode": cfg.mode,
        "rate_factor": cfg.rate_factor,
        "seed": scenario.seed,
        "group_avoidance": scenario.controller.group_avoidance,
        "inter_group": scenario.controller.inter_group,
        "sim_time_s": round(sim_t, 6),
        "wall_time_s": round(wall_time_s, 3),
        "startup_s": round(startup_s, 3) if startup_s is not None else None,
        "interrupted": interrupted,
        "failure": failure,
        "failed_processes": failed,
        "processes": processes,
        "goal": {
            "reached": reached,
            "time_s": goal_extra.get("time_s", round(sim_t, 6) if reached else None),
            "final_max_error_m": goal_extra.get(
                "final_max_error_m",
                float(np.max(last_sample.goal_error)) if last_sample is not None else None,
            ),
        },
        "safety": safety,
        "qp": {
            "solves": csum("qp_solves"),
            "relaxed": csum("qp_relaxed"),
            "stopped": csum("qp_stopped"),
            "deadlock_nudges": csum("deadlock_nudges"),
            "max_slack": max((float(m.extra.get("max_slack", 0.0)) for m in robots),
                             default=0.0),
            "solve_time_us": _stats(solve_us, 2),
        },
        "control_latency_ms": _stats(lat_ms, 4),
        "communication": communication(metrics, sim_t),
        "plant": {k: v for k, v in (plant.extra if plant is not None else {}).items()
                  if k != "goal"},
        "metrics_from": sorted(metrics),
    }
