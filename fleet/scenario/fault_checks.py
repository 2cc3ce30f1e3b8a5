"""Cross-field rules of a scenario's faults: the robots, formation edges, leader pairs and
link sets they name exist in the scenario (docs/FAULTS.md). The fault schema itself lives in
fleet.faults, which knows nothing of scenarios."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from fleet.errors import ScenarioError
from fleet.faults import CameraDropout, Delay, Freeze, Kill, LinkOutage, RandomLoss, parse_selector
from fleet.scenario.schema import Scenario


def check_faults(scn: Scenario, fail: Callable[..., ScenarioError], first: int = 0) -> None:
    """Cross-field rules of `scn.faults` (robots, edges, leader pairs, link sets exist).
    `fail(path, rule, value)` builds the error; `first` offsets the reported indices."""
    robots = {rid: scn.group_of(rid).id for rid in scn.robot_ids()}
    groups = {g.id: g for g in scn.groups}
    for i, f in enumerate(scn.faults[first:], start=first):
        p = f"faults[{i}]"
        if isinstance(f, CameraDropout | Kill | Freeze) and f.robot not in robots:
            raise fail(f"{p}.robot", f"unknown robot (robots {sorted(robots)})", f.robot)
        if isinstance(f, LinkOutage):
            given = [n for n in ("edge", "leaders", "member") if getattr(f, n) is not None]
            if len(given) != 1:
                raise fail(p, "a link_outage needs exactly one of edge, leaders, member "
                           f"(got {given or 'none'})")
            if f.edge is not None:
                _check_edge(f.edge, f"{p}.edge", robots, groups, fail)
            if f.leaders is not None:
                _check_leaders(f.leaders, f"{p}.leaders", scn, fail)
            if f.member is not None:
                _check_member(f.member, f"{p}.member", scn, robots, fail)
        if isinstance(f, RandomLoss | Delay):
            for j, text in enumerate(f.links):
                lp = f"{p}.links[{j}]"
                try:
                    sel = parse_selector(text)
                except ValueError as exc:
                    raise fail(lp, str(exc), text) from None
                if sel.what == "group" and sel.a not in groups:
                    raise fail(lp, f"unknown group (groups {sorted(groups)})", text)
                if sel.what in ("robot", "camera") and sel.a not in robots:
                    raise fail(lp, f"unknown robot (robots {sorted(robots)})", text)
                if sel.what == "member":
                    _check_member(sel.a, lp, scn, robots, fail)
                if sel.what == "edge":
                    _check_edge((sel.a, sel.b), lp, robots, groups, fail)
                if sel.what == "leaders":
                    _check_leaders((sel.a, sel.b), lp, scn, fail)


def _check_edge(edge: tuple[str, str], path: str, robots: Mapping[str, str],
                groups: Mapping[str, Any], fail: Callable[..., ScenarioError]) -> None:
    a, b = edge
    for end in (a, b):
        if end not in robots:
            raise fail(path, f"unknown robot {end!r} (robots {sorted(robots)})", list(edge))
    g = groups[robots[a]]
    if robots[b] != robots[a] or not any({a, b} == {x, y} for x, y in g.edge_list()):
        raise fail(path, "not an edge of a formation graph (give two graph neighbours)",
                   list(edge))


def _check_leaders(pair: tuple[str, str], path: str, scn: Scenario,
                   fail: Callable[..., ScenarioError]) -> None:
    ids = [g.id for g in scn.groups]
    for gid in pair:
        if gid not in ids:
            raise fail(path, f"unknown group {gid!r} (groups {ids})", list(pair))
    if pair[0] == pair[1]:
        raise fail(path, "a leader pair joins two different groups", list(pair))
    if scn.controller.inter_group != "leaders":
        raise fail(path, "leader ellipses only exist with controller.inter_group = leaders",
                   list(pair))


def _check_member(rid: str, path: str, scn: Scenario, robots: Mapping[str, str],
                  fail: Callable[..., ScenarioError]) -> None:
    if rid not in robots:
        raise fail(path, f"unknown robot (robots {sorted(robots)})", rid)
    g = scn.group_of(rid)
    if g.leader == rid:
        raise fail(path, "is its group's leader (a leader-to-member link needs a member)", rid)
    if (g.dissemination_path(scn.controller) != "direct" or len(scn.groups) < 2
            or scn.controller.inter_group != "leaders"):
        raise fail(path, f"group {g.id!r} has no leader-to-member dissemination link (it "
                   "exists on the direct path with more than one group)", rid)
