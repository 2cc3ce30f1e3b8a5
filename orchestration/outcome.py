"""How a run ends, after its report is built: the exit code and its meaning, the summary
printed on the terminal, and the warnings and errors about outputs that were lost (a full
disk) or faults that may not have fired."""

from __future__ import annotations

import sys

from analysis.report_model import ExitStatus, Report
from fleet.errors import (
    EXIT_GOAL_NOT_REACHED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PROCESS_FAILED,
    EXIT_RECORDING_INCOMPLETE,
    EXIT_ROBOT_INPUT_MISSING,
    EXIT_SAFETY_VIOLATION,
    EXIT_WALL_CLOCK_BUDGET,
    OutputError,
    SolverError,
)
from fleet.wire.messages import ProcessMetrics
from orchestration.observer import Observer


def output_errors(metrics: dict[str, ProcessMetrics], report: Report) -> list[str]:
    """Outputs that could not be written (a full disk, a read-only place), one line each:
    processes that failed with the output error's exit code (7; `why` holds the last line
    of their log) when no process failed otherwise, and publish logs that stopped early."""
    out = []
    if only_output_failures(report):
        for f in report.failed_processes:
            out.append(f"{f.name}: {f.why}")
    for name, m in sorted(metrics.items()):
        pl = m.extra.get("publish_log")
        if isinstance(pl, dict) and pl.get("error"):
            out.append(f"{name}: publish log {pl['error']} ({pl.get('lost', 0)} messages "
                       "not logged)")
    return out


def only_output_failures(report: Report) -> bool:
    """Some process failed, and every one that did failed to write an output (exit 7)."""
    failed = report.failed_processes
    return bool(failed) and all(f.exit_code == OutputError.exit_code for f in failed)


def warn_fault_clock(obs: Observer) -> None:
    clock = obs.fault_clock
    if clock is not None and clock.failures:
        print(f"warning: the kill/freeze fault clock failed on {clock.failures} ground-truth "
              f"message(s) (first: {clock.first_error}); kill/freeze faults may have fired "
              "late or not at all", file=sys.stderr)


def exit_status(report: Report) -> ExitStatus:
    """The exit code of a run and its meaning: the first that applies of interrupted (130),
    a process failed (5; 6 when every failed process is a robot whose QP solver failed;
    10 when the only failure is ros2_bridge's: no pose from the ROS 2 robots at start-up;
    7 when every one failed to write an output),
    wall-clock budget exceeded (8), recording incomplete (9), safety
    violation (3), goal not reached (4), ok (0)."""
    rec = report.recording
    if report.interrupted:
        return ExitStatus(code=EXIT_INTERRUPTED, meaning="interrupted")
    if report.failure and not report.wall_budget_exceeded:
        failed = report.failed_processes
        if failed and all(f.exit_code == SolverError.exit_code for f in failed):
            return ExitStatus(code=SolverError.exit_code, meaning="the QP solver failed")
        if failed and all(f.exit_code == EXIT_ROBOT_INPUT_MISSING for f in failed):
            return ExitStatus(code=EXIT_ROBOT_INPUT_MISSING,
                              meaning="robot input missing (no pose from the ROS 2 robots)")
        if only_output_failures(report):
            return ExitStatus(code=OutputError.exit_code, meaning="an output could not be "
                              "written (no space left or no write access)")
        return ExitStatus(code=EXIT_PROCESS_FAILED, meaning="a process failed")
    if report.wall_budget_exceeded:
        return ExitStatus(code=EXIT_WALL_CLOCK_BUDGET, meaning="wall-clock budget exceeded")
    if rec is not None and not rec.complete:
        return ExitStatus(code=EXIT_RECORDING_INCOMPLETE, meaning="recording incomplete")
    if report.safety.violations:
        return ExitStatus(code=EXIT_SAFETY_VIOLATION, meaning="safety violation")
    if not report.goal.reached:
        return ExitStatus(code=EXIT_GOAL_NOT_REACHED, meaning="goal not reached")
    return ExitStatus(code=EXIT_OK, meaning="goal reached, no safety violation")
