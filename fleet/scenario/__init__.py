"""Scenario files: the validated description of a run (groups, graphs, leaders, obstacles,
goals, rates, noise, faults), loading with `--set` overrides, and resolution of every
derived field. `fleet.scenario.generate` writes generated grid scenarios."""

from fleet.scenario.schema import (
    LEADER_CENTROID_MIN_M,
    Controller,
    Group,
    Scenario,
    apply_overrides,
    ellipse_from_margin,
    load_scenario,
    scenario_from_data,
    scenario_from_json,
    scenario_from_resolved_json,
)

__all__ = [
    "LEADER_CENTROID_MIN_M",
    "Controller",
    "Group",
    "Scenario",
    "apply_overrides",
    "ellipse_from_margin",
    "load_scenario",
    "scenario_from_data",
    "scenario_from_json",
    "scenario_from_resolved_json",
]
