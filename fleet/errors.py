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


class SolverError(FleetError):
    """The QP solver returned something that cannot be used (never raised for mere
    infeasibility: that is reported as status `relaxed` or `stopped`)."""

    exit_code = 6


class RecordingError(FleetError):
    """A recording cannot be read or written."""

    exit_code = 7


# Exit codes of `orchestrator.py run` (see README): distinct per outcome.
EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_SAFETY_VIOLATION = 3
EXIT_GOAL_NOT_REACHED = 4
EXIT_PROCESS_FAILED = 5
EXIT_INTERRUPTED = 130
