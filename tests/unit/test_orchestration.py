"""The orchestrator's collaborators without processes or Zenoh: the kill/freeze fault clock's
error path, the supervisor's restart and leader bookkeeping, and report.json as a model."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pytest

from analysis.report import Observations, Outcome, RunInfo, WallTimes, build_report
from analysis.report_model import Report
from analysis.safety import SafetyMonitor
from fleet.scenario import Scenario, load_scenario
from fleet.wire.messages import ProcessMetrics
from orchestration.children import Child
from orchestration.observer import FaultClock
from orchestration.supervisor import RestartPolicy, Supervisor

ROOT = Path(__file__).resolve().parents[2]

REPORT_KEYS = [
    "scenario", "run_id", "mode", "rate_factor", "seed", "group_avoidance", "inter_group",
    "sim_time_s", "wall_time_s", "startup_s", "run_wall_s", "realtime_factor", "memory",
    "interrupted", "failure", "failed_processes", "processes", "goal", "safety", "qp",
    "control_latency_ms", "communication", "plant", "metrics_from", "faults",
    # issue 12: the wall-clock budget, the recording's completeness and the exit code
    "wall_budget_s", "wall_budget_exceeded", "recording", "exit",
    "rejected",  # issue 12: messages dropped at decode, by process, key and reason
]


def _s2() -> Scenario:
    return load_scenario(str(ROOT / "scenarios" / "paper_s2.toml"))


# ------------------------------------------------------------------------ fault clock


def test_fault_clock_passes_stamps_on() -> None:
    got: list[float] = []
    clock = FaultClock(got.append)
    clock.handle(json.dumps({"stamp": 1.25, "poses": []}).encode())
    assert got == [1.25]
    assert clock.failures == 0 and clock.first_error is None


def test_fault_clock_counts_and_logs_what_it_cannot_handle(
    caplog: pytest.LogCaptureFixture,
) -> None:
    def boom(stamp: float) -> None:
        raise RuntimeError(f"no signal at {stamp}")

    clock = FaultClock(boom)
    with caplog.at_level(logging.DEBUG, logger="orchestration.observer"):
        clock.handle(b"not json")
        clock.handle(json.dumps({"no_stamp": 1}).encode())
        clock.handle(json.dumps({"stamp": 2.0}).encode())
    assert clock.failures == 3
    assert clock.first_error is not None and "JSONDecodeError" in clock.first_error
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].exc_info is not None  # the first, with traceback
    assert any("no signal at 2.0" in r.getMessage() for r in caplog.records)


# ------------------------------------------------------------------------- supervisor


class _FakeChildren:
    """What Supervisor needs of orchestration.children.Children."""

    def __init__(self) -> None:
        self.respawned: list[str] = []

    def robot_pid(self, robot: str) -> int | None:
        return None

    def respawn(self, ch: Child) -> None:
        self.respawned.append(ch.name)


def _dead(name: str, rc: int) -> Child:
    ch = Child(name, "robot", [], Path("/nonexistent.log"))
    ch.exit_code, ch.why = rc, f"exit code {rc}"
    return ch


def _supervisor(mode: str, sim: float = 3.0) -> tuple[Supervisor, _FakeChildren]:
    kids = _FakeChildren()
    sup = Supervisor(_s2(), RestartPolicy(mode, 1), kids, lambda: sim)  # type: ignore[arg-type]
    return sup, kids


def test_supervisor_restarts_as_the_policy_says_and_then_fails_the_run() -> None:
    sup, kids = _supervisor("on-failure")
    assert sup.handle_deaths([_dead("robot-a2", -9)]) == []
    assert kids.respawned == ["robot-a2"] and sup.restarts == {"robot-a2": 1}
    # max_restarts = 1: the second death is fatal; a non-robot death always is
    again, plant = _dead("robot-a2", -9), _dead("plant", 1)
    assert sup.handle_deaths([again, plant]) == [again, plant]
    survival = sup.survival({})
    assert [(r.process, r.sim_time_s, r.exit_code) for r in survival.restarts] == [
        ("robot-a2", 3.0, -9)]


def test_supervisor_reports_a_rejoined_robot_once_its_new_token_is_up() -> None:
    sup, _ = _supervisor("always")
    sup.begin()
    sup.handle_deaths([_dead("robot-b2", 0)])
    assert sup.rejoined() == []  # its token has not come back yet
    sup.on_token("robot-b2", False, float("inf"), 3.5)
    assert sup.rejoined() == ["robot-b2"]
    assert sup.rejoined() == []


def test_supervisor_follows_the_leader_rule_and_reports_it() -> None:
    sc = _s2()
    sup, _ = _supervisor("never")
    leader = sc.groups[0].leader
    sup.on_token(f"robot-{leader}", True, 1.0, 2.0)  # before the run: not a death
    assert sup.leader_changes == []
    sup.begin()
    sup.on_token(f"robot-{leader}", True, 1.0, 2.0)
    assert sup.leaders[sc.groups[0].id] != leader
    survival = sup.survival({})
    dumped = survival.model_dump()
    assert dumped["leader_changes"] == [{"group": sc.groups[0].id, "from": leader,
                                         "to": sup.leaders[sc.groups[0].id],
                                         "sim_time_s": 2.0}]
    assert [d.process for d in survival.detections] == [f"robot-{leader}"]
    assert survival.detections[0].latency_s is None  # nobody here signalled it


# ------------------------------------------------------------------------ report model


def _report(**outcome: Any) -> Report:
    sc = _s2()
    pm = ProcessMetrics(seq=0, stamp=0.0, sender="robot-a1", name="robot-a1", role="robot",
                        pid=1, traffic=[], counters={"qp_solves": 4, "max_rss_kb": 2048},
                        samples={"qp_solve_us": [10.0, 30.0]})
    seen = Observations(monitor=SafetyMonitor(sc), metrics={"robot-a1": pm}, final=None,
                        last_truth=None, last_sample=None)
    return build_report(sc, RunInfo("r-1", "lockstep", 1.0), seen,
                        WallTimes(wall_time_s=1.23456), Outcome(**outcome))


def test_report_dump_has_the_file_s_keys_in_order_and_reads_back() -> None:
    r = _report()
    data = r.model_dump()
    assert list(data) == REPORT_KEYS
    assert "survival" not in data["faults"]  # absent, not null, when there is none
    assert data["wall_time_s"] == 1.235 and data["startup_s"] is None
    assert data["qp"]["solves"] == 4 and data["qp"]["solve_time_us"]["median"] == 20.0
    assert data["memory"]["max_rss_mib"] == {"robot-a1": 2.0}
    text = json.dumps(data, indent=2)
    assert json.dumps(Report.model_validate(json.loads(text)).model_dump(), indent=2) == text


def test_report_keeps_survival_last_in_faults() -> None:
    sup, _ = _supervisor("never")
    r = _report(survival=sup.survival({}))
    faults = r.model_dump()["faults"]
    assert list(faults)[-1] == "survival"
    assert faults["survival"]["restart_policy"] == "never"
