"""Cross-field rules of a scenario's faults: each fault checks itself (its kind's `check`,
fleet.faults.kinds) against a FaultScene, what the checks read of this scenario: its robots,
groups, formation edges, leaders and dissemination links (docs/FAULTS.md). The fault schema
itself lives in fleet.faults, which knows nothing of scenarios."""

from __future__ import annotations

from collections.abc import Callable

from fleet.errors import ScenarioError
from fleet.faults import FaultScene, GroupFacts
from fleet.scenario.schema import Scenario


def fault_scene(scn: Scenario, fail: Callable[..., ScenarioError]) -> FaultScene:
    """What the faults of `scn` are checked against; fail(path, rule, value) builds errors."""
    return FaultScene(
        robots={rid: scn.group_of(rid).id for rid in scn.robot_ids()},
        groups=tuple(
            GroupFacts(g.id, g.leader, tuple(g.edge_list()),
                       g.dissemination_path(scn.controller) == "direct")
            for g in scn.groups
        ),
        inter_group=scn.controller.inter_group,
        fail=fail,
    )


def check_faults(scn: Scenario, fail: Callable[..., ScenarioError], first: int = 0) -> None:
    """Cross-field rules of `scn.faults` (robots, edges, leader pairs, link sets exist).
    `fail(path, rule, value)` builds the error; `first` offsets the reported indices."""
    if len(scn.faults) <= first:
        return
    scene = fault_scene(scn, fail)
    for i, f in enumerate(scn.faults[first:], start=first):
        f.check(scene, f"faults[{i}]")
