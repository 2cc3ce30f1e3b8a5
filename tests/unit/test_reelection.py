"""Unit tests of leader.election and orchestration.supervisor: leader re-election, the
dissemination path after a death, the restart policy and the kill/freeze schedule."""

from __future__ import annotations

import pytest

from fleet.errors import ConfigError
from fleet.faults import Freeze, Kill
from fleet.scenario import Controller, Group, load_scenario
from leader.election import dissemination_path_after, elect_leader
from orchestration.supervisor import DeathLog, ProcessFaultExecutor, RestartPolicy, process_actions


def _group(edges: list[tuple[str, str]] | str, ids: list[str], leader: str | None = None) -> Group:
    robots = [{"id": r, "start": [float(i), float(i * i % 3), 0.0]} for i, r in enumerate(ids)]
    return Group.model_validate({"id": "g", "robots": robots, "edges": edges, "leader": leader})


def test_paper_s2_leader_dies_partner_takes_over_then_returns() -> None:
    sc = load_scenario("scenarios/paper_s2.toml")
    g1 = sc.group("g1")
    assert elect_leader(g1, set(), 0.06) == g1.leader
    other = next(r for r in g1.member_ids() if r != g1.leader)
    assert elect_leader(g1, {g1.leader}, 0.06) == other
    assert elect_leader(g1, {g1.leader, other}, 0.06) is None  # nobody left
    # the scenario's leader takes over again when it is back
    assert elect_leader(g1, {other}, 0.06) == g1.leader


def test_rule_on_survivors_prefers_adjacent_to_all_then_degree() -> None:
    # path a - b - c - d plus chord b - d: after a's death, b and d are adjacent to all of
    # the live {b, c, d}; lowest id wins
    g = _group([("a", "b"), ("b", "c"), ("c", "d"), ("b", "d")], ["a", "b", "c", "d"], "a")
    assert elect_leader(g, {"a"}, 0.06) == "b"
    assert elect_leader(g, {"a", "b"}, 0.06) == "c"
    # explicit leader is kept while alive
    assert elect_leader(g, {"c"}, 0.06) == "a"
    # 5-path: degree 2 members c and b/d... the middle one minimises the hop sum
    g5 = _group([("a", "b"), ("b", "c"), ("c", "d"), ("d", "e")], list("abcde"), "a")
    assert elect_leader(g5, {"a"}, 0.06) == "c"


def test_dissemination_switches_to_consensus_when_not_adjacent() -> None:
    ctl = Controller()
    g = _group([("a", "b"), ("a", "c"), ("b", "c"), ("c", "d"), ("a", "d")], list("abcd"), "a")
    assert dissemination_path_after(g, "a", set(), ctl) == "direct"
    # a dies: c is adjacent to b and d -> still direct
    assert dissemination_path_after(g, "c", {"a"}, ctl) == "direct"
    # b as leader is not adjacent to d
    assert dissemination_path_after(g, "b", {"a"}, ctl) == "consensus"
    assert dissemination_path_after(g, "a", set(), Controller(dissemination="consensus")) == (
        "consensus"
    )


def test_restart_policy() -> None:
    never = RestartPolicy("never")
    assert not never.should_restart(-9, 0)
    always = RestartPolicy("always", max_restarts=2)
    assert always.should_restart(0, 0) and always.should_restart(-9, 1)
    assert not always.should_restart(-9, 2)
    onf = RestartPolicy("on-failure")
    assert onf.should_restart(-9, 0) and onf.should_restart(1, 0)
    assert not onf.should_restart(0, 0)
    with pytest.raises(ConfigError, match="--restart"):
        RestartPolicy("sometimes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="--max-restarts = -1"):
        RestartPolicy("always", max_restarts=-1)


def test_process_actions_schedule_and_executor() -> None:
    faults = [Freeze(robot="r2", at_s=3.0, duration_s=2.0), Kill(robot="r1", at_s=4.0)]
    acts = process_actions(faults)
    assert [(a.at_s, a.action, a.robot) for a in acts] == [
        (3.0, "stop", "r2"), (4.0, "kill", "r1"), (5.0, "cont", "r2"),
    ]
    sent: list[tuple[int, int]] = []
    log = DeathLog()
    clock = iter([10.0, 11.0, 12.0, 20.0])
    ex = ProcessFaultExecutor(acts, {"r1": 101, "r2": 102}.get, log, lambda: next(clock),
                              lambda pid, sig: sent.append((pid, sig)))
    ex.on_truth(2.99)
    assert sent == []
    ex.on_truth(4.0)
    assert [p for p, _ in sent] == [102, 101] and ex.stopped == {"r2"}
    log.token_gone("robot-r1", 10.25 + 1.0, 4.05)  # DELETE seen 0.25 s after the kill
    ex.on_truth(5.0)
    assert [p for p, _ in sent] == [102, 101, 102] and ex.stopped == set()
    s = log.summary()
    assert s["max_detection_latency_s"] == pytest.approx(0.25)
    assert [a["action"] for a in s["process_actions"]] == ["stop", "kill", "cont"]
