"""Scenario files: the validated description of a run (groups, graphs, leaders, obstacles,
goals, rates, noise, faults).

- `schema`: the pydantic models (Scenario and its parts; every float finite, the rule of
  their base fleet.faults.ConfigModel; `scenario_model` for fault kinds beyond the tree's);
- `load`: TOML file -> `--set` overrides -> `--fault` specs -> validation, one ScenarioError
  per bad input (`finite` words the finite-number rule); the JSON forms processes receive;
  run-time fault validation;
- `resolve`: the cross-field rules and every derived field, one small function per step
  (with `placement` (points and bodies), `fault_checks`, `margin` and `fail`, the error
  shape);
- `generate`: generated grid scenarios (TOML-shaped data and a TOML writer);
- `random_suite`: seeded random scenarios solvable by construction (`suite --random K`)."""

from fleet.scenario.fault_checks import check_faults
from fleet.scenario.load import (
    apply_overrides,
    load_scenario,
    scenario_from_data,
    scenario_from_json,
    scenario_from_resolved_json,
    validate_fault,
)
from fleet.scenario.margin import ellipse_from_margin
from fleet.scenario.resolve import resolve
from fleet.scenario.schema import (
    LEADER_CENTROID_MIN_M,
    Controller,
    Group,
    Robot,
    Scenario,
    scenario_model,
)

__all__ = [
    "LEADER_CENTROID_MIN_M",
    "Controller",
    "Group",
    "Robot",
    "Scenario",
    "apply_overrides",
    "check_faults",
    "ellipse_from_margin",
    "load_scenario",
    "resolve",
    "scenario_from_data",
    "scenario_from_json",
    "scenario_from_resolved_json",
    "scenario_model",
    "validate_fault",
]
