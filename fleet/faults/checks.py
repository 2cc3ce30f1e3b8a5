"""What the checks of a fault read of a scenario (`FaultScene`, built by
fleet.scenario.fault_checks, so that fleet.faults knows no Scenario class) and the rules the
kinds share: a robot, a formation edge, a leader pair, a leader-to-member link and a `links`
list exist in the scenario. Each rule raises `scene.fail(path, rule, value)`."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from fleet.errors import ScenarioError
from fleet.faults.selectors import parse_selector


@dataclass(frozen=True)
class GroupFacts:
    """One group as the checks see it: its id, leader, formation-graph edges and whether its
    leader disseminates to its members directly (a leader-to-member link exists)."""

    id: str
    leader: str | None
    edges: tuple[tuple[str, str], ...]
    direct_dissemination: bool


@dataclass(frozen=True)
class FaultScene:
    """What a fault is checked against. robots: robot id -> group id; groups in scenario
    order; inter_group: the scenario's controller.inter_group; fail(path, rule, value=...)
    builds the ScenarioError that names the source, the field, the value and the rule."""

    robots: Mapping[str, str]
    groups: Sequence[GroupFacts]
    inter_group: str
    fail: Callable[..., ScenarioError]

    def group(self, gid: str) -> GroupFacts:
        return next(g for g in self.groups if g.id == gid)


def check_robot(rid: str, path: str, scene: FaultScene) -> None:
    if rid not in scene.robots:
        raise scene.fail(path, f"unknown robot (robots {sorted(scene.robots)})", rid)


def check_edge(edge: tuple[str, str], path: str, scene: FaultScene) -> None:
    """Two robots that are neighbours in their group's formation graph."""
    a, b = edge
    robots = scene.robots
    for end in (a, b):
        if end not in robots:
            raise scene.fail(path, f"unknown robot {end!r} (robots {sorted(robots)})",
                             list(edge))
    g = scene.group(robots[a])
    if robots[b] != robots[a] or not any({a, b} == {x, y} for x, y in g.edges):
        raise scene.fail(path, "not an edge of a formation graph (give two graph neighbours)",
                         list(edge))


def check_leaders(pair: tuple[str, str], path: str, scene: FaultScene) -> None:
    """Two different groups whose leaders exchange ellipses."""
    ids = [g.id for g in scene.groups]
    for gid in pair:
        if gid not in ids:
            raise scene.fail(path, f"unknown group {gid!r} (groups {ids})", list(pair))
    if pair[0] == pair[1]:
        raise scene.fail(path, "a leader pair joins two different groups", list(pair))
    if scene.inter_group != "leaders":
        raise scene.fail(path, "leader ellipses only exist with controller.inter_group = "
                         "leaders", list(pair))


def check_member(rid: str, path: str, scene: FaultScene) -> None:
    """A member (not the leader) of a group whose leader disseminates to it directly."""
    check_robot(rid, path, scene)
    g = scene.group(scene.robots[rid])
    if g.leader == rid:
        raise scene.fail(path, "is its group's leader (a leader-to-member link needs a member)",
                         rid)
    if not g.direct_dissemination or len(scene.groups) < 2 or scene.inter_group != "leaders":
        raise scene.fail(path, f"group {g.id!r} has no leader-to-member dissemination link (it "
                         "exists on the direct path with more than one group)", rid)


def check_links(links: Sequence[str], path: str, scene: FaultScene) -> None:
    """A `links` list: every entry parses (fleet.faults.selectors) and names what exists."""
    groups = [g.id for g in scene.groups]
    for j, text in enumerate(links):
        lp = f"{path}.links[{j}]"
        try:
            sel = parse_selector(text)
        except ValueError as exc:
            raise scene.fail(lp, str(exc), text) from None
        if sel.what == "group" and sel.a not in groups:
            raise scene.fail(lp, f"unknown group (groups {sorted(groups)})", text)
        if sel.what in ("robot", "camera") and sel.a not in scene.robots:
            raise scene.fail(lp, f"unknown robot (robots {sorted(scene.robots)})", text)
        if sel.what == "member":
            check_member(sel.a, lp, scene)
        if sel.what == "edge":
            check_edge((sel.a, sel.b), lp, scene)
        if sel.what == "leaders":
            check_leaders((sel.a, sel.b), lp, scene)
