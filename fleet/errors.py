"""The one exception tree of formation-fleet.

Every error a user can cause is a `FleetError`; the CLI prints its message (never a
traceback) and exits with the code attached to its class.
"""

from __future__ import annotations


class FleetError(Exception):
    """Base of every formation-fleet error. `exit_code` is what the CLI returns."""

    exit_code = 2


class ScenarioError(FleetError):
    """A scenario file (or a --set override) is invalid. The message names the file, the
    field, the value and the rule that was broken."""

    exit_code = 2


class ConfigError(FleetError):
    """A command-line or process configuration value is invalid."""

    exit_code = 2


class TransportError(FleetError):
    """Zenoh could not be opened, or a message could not be decoded."""

    exit_code = 5


class ProcessFailureError(FleetError):
    """A fleet process died or did not come up in time."""

    exit_code = 5


class RobotInputMissingError(ProcessFailureError):
    """ROS 2 robots (plant = "ros2") sent no pose within `ros2.pose_wait_s` at start-up:
    the fleet is fine, the robots' side is not there (not started, not admitted by the
    router, or publishing elsewhere). Its own exit code, so that a script can tell it
    from a fleet process that failed."""

    exit_code = 10


class SolverError(FleetError):
    """The QP solver returned something that cannot be used (never raised for mere
    infeasibility: that is reported as status `relaxed` or `stopped`)."""

    exit_code = 6


class RecordingError(FleetError):
    """A recording cannot be read or written."""

    exit_code = 7


class OutputError(RecordingError):
    """An output of a run (report.json, report.md, a publish log, a figure) cannot be
    written: no space left, a read-only place. Exit 7, as for a recording; what could be
    written is kept (each file is written whole or not at all: `fleet.files`)."""

    exit_code = 7


class WallClockBudgetError(FleetError):
    """A run was stopped because it took longer in wall-clock time than its budget (which
    scales with the simulated duration and the number of processes: README, "Exit codes").
    Its report holds the figures of the ground truth received up to the abort."""

    exit_code = 8


class RecordingIncompleteError(RecordingError):
    """A recording could be read but does not hold the whole run: not finalised (no
    summary/footer, e.g. a killed recorder), messages dropped by the recorder, or a covered
    span of simulated time that stops short of the run's end."""

    exit_code = 9


# Exit codes of `orchestrator.py run` (see README): distinct per outcome; 6 and 7 are the
# solver's and the recording's errors above. `inspect` and `report` also exit 9 on a
# recording that is readable but incomplete.
EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_SAFETY_VIOLATION = 3
EXIT_GOAL_NOT_REACHED = 4
EXIT_PROCESS_FAILED = 5
EXIT_WALL_CLOCK_BUDGET = WallClockBudgetError.exit_code
EXIT_RECORDING_INCOMPLETE = RecordingIncompleteError.exit_code
EXIT_ROBOT_INPUT_MISSING = RobotInputMissingError.exit_code
EXIT_INTERRUPTED = 130
