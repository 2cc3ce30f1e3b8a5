"""`orchestrator.py check SCENARIO [--set PATH=VALUE ...]`: validate a scenario, summarise it.

Invalid input raises ScenarioError (a FleetError); the CLI prints `error: <message>` on one
line and returns its exit code (2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fleet.geometry import rigidity_rank
from fleet.scenario import Scenario, load_scenario


@dataclass(frozen=True)
class CheckConfig:
    """scenario: path of the TOML file; overrides: `PATH=VALUE` strings (see SCENARIO.md)."""

    scenario: str
    overrides: list[str] = field(default_factory=list)


def summary(scn: Scenario) -> list[str]:
    """Human-readable summary lines of a resolved scenario (units in the text)."""
    r = scn.rates
    lines = [
        f"scenario {scn.name!r}: {len(scn.groups)} group(s), {len(scn.robot_ids())} robot(s), "
        f"{len(scn.obstacles)} obstacle(s), duration {scn.duration_s:g} s, seed {scn.seed}",
        f"  rates: plant {r.plant_hz:g} Hz, camera {r.camera_hz:g} Hz, control {r.control_hz:g} Hz;"
        f" field x [{scn.field.x[0]:g}, {scn.field.x[1]:g}] m, y [{scn.field.y[0]:g}, "
        f"{scn.field.y[1]:g}] m; group avoidance {scn.controller.group_avoidance!r}, "
        f"inter-group {scn.controller.inter_group!r}",
    ]
    for g in scn.groups:
        n = len(g.robots)
        edges = list(g.edges) if g.edges != "complete" else g.edge_list()
        pts = np.array([scn.lookahead_point(rb.start) for rb in g.robots])
        idx = {rb.id: i for i, rb in enumerate(g.robots)}
        rank = rigidity_rank(pts, [(idx[a], idx[b]) for a, b in edges])
        need = 2 * n - 3 if n >= 2 else 0
        el = g.ellipse
        theta0 = math.degrees(el.theta0 or 0.0)
        lines.append(
            f"  group {g.id!r}: {n} robot(s) {g.member_ids()}, {len(edges)} edge(s), "
            f"rigidity rank {rank} (2n-3 = {need}), epsilon {g.epsilon:g} m"
        )
        lines.append(
            f"    leader {g.leader!r} (degree {g.degree(g.leader or '')}), dissemination "
            f"{g.dissemination_path(scn.controller)}; ellipse a {el.a:.4g} m, b {el.b:.4g} m, "
            f"theta0 {theta0:.4g} deg"
        )
    for k, o in enumerate(scn.obstacles):
        size = f"radius {o.radius:g} m" if o.shape == "circle" else f"a {o.a:g} m, b {o.b:g} m"
        lines.append(f"  obstacle {k}: {o.shape} at ({o.centre[0]:g}, {o.centre[1]:g}) m, {size}")
    return lines


def main(config: CheckConfig) -> int:
    """Validate and print the summary; returns 0. Invalid scenarios raise ScenarioError."""
    scn = load_scenario(config.scenario, config.overrides)
    print("\n".join(summary(scn)))
    print("ok")
    return 0
