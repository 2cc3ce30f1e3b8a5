"""Every group's route, planned once for a run (issue 20): the answer each member would
compute itself from the scenario (agents/params.py plans it when a scenario has none), put
into the resolved scenario so that a fleet of many robots does not plan the same paths
once per robot. Deterministic: the planner is seeded and bounded by iterations, never by
wall time."""

from __future__ import annotations

import logging
import time

from agents.params import route_spec
from agents.route import map_grid, plan_group
from fleet.scenario import Scenario

_log = logging.getLogger(__name__)


def with_routes(scenario: Scenario) -> Scenario:
    """The scenario with every group's `route` and `route_clearance_m` filled in (groups
    that already have a route keep it); unchanged when controller.planner is "off" or the
    inter-group scheme is the all_pairs baseline (which runs without routes)."""
    ctl = scenario.controller
    if ctl.planner != "se2" or ctl.inter_group == "all_pairs":
        return scenario
    todo = [g for g in scenario.groups if g.route is None]
    if not todo:
        return scenario
    t0 = time.perf_counter()
    specs = {g.id: route_spec(scenario, g) for g in todo}
    first = next(iter(specs.values()))
    grid = map_grid(first.world, first.clearances)
    groups = []
    for g in scenario.groups:
        if g.route is not None:
            groups.append(g)
            continue
        gp = plan_group(specs[g.id], grid)
        if gp is None:
            _log.warning("group %s: no route found through the static map; it takes the "
                         "straight line", g.id)
            groups.append(g.model_copy(update={"route": [], "route_clearance_m": None}))
            continue
        path = [(float(x), float(y), float(t)) for x, y, t in gp.plan.path]
        groups.append(g.model_copy(update={"route": path, "route_clearance_m": gp.clearance_m}))
    _log.info("routes of %d groups planned in %.2f s", len(todo), time.perf_counter() - t0)
    return scenario.model_copy(update={"groups": groups})
