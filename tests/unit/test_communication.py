"""analysis.report.communication / inter_group_summary: known answers on synthetic counters."""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis.report import communication, expected_inter_group_per_step, inter_group_summary
from fleet.scenario import Scenario, load_scenario, scenario_from_data
from fleet.scenario.generate import generate_grid_scenario
from fleet.wire.messages import ProcessMetrics, TrafficCount

ROOT = Path(__file__).resolve().parents[2]


def _s2(*overrides: str) -> Scenario:
    return load_scenario(str(ROOT / "scenarios" / "paper_s2.toml"), list(overrides))


def _pm(name: str, traffic: list[TrafficCount], ticks: int = 10,
        path: str = "direct") -> ProcessMetrics:
    return ProcessMetrics(seq=0, stamp=0.0, sender=name, name=name, role="robot", pid=1,
                          traffic=traffic, counters={"ticks": ticks},
                          extra={"dissemination": path})


def _tc(direction: str, cat: str, peer: str, n: int, nbytes: int) -> TrafficCount:
    return TrafficCount(direction=direction, category=cat, peer=peer, messages=n,  # type: ignore[arg-type]
                        bytes=nbytes)


def test_leaders_inter_group_counts_ellipses_and_dissemination_only() -> None:
    sc = _s2()
    metrics = {
        "robot-a1": _pm("robot-a1", [
            _tc("received", "leader_ellipse", "leader:g2", 10, 1000),
            _tc("received", "formation_state", "a2", 10, 500),
            _tc("received", "consensus", "a2", 10, 700),
            _tc("sent", "leader_ellipse", "leaders", 10, 1000),
        ]),
        "robot-a2": _pm("robot-a2", [
            _tc("received", "leader_dissemination", "leader:g1", 10, 900),
            _tc("missing", "formation_state", "a1", 1, 0),
        ]),
    }
    ig = inter_group_summary(sc, metrics)
    assert ig["deliveries"] == {"leader_dissemination": 10, "leader_ellipse": 10}
    assert ig["total_bytes"] == 1900
    assert ig["control_steps"] == 10
    assert ig["per_control_step"] == 2.0
    # paper_s2: c = 2 groups of n = 2, direct path: c(c-1) + c(n-1) = 2 + 2
    assert ig["expected_per_control_step"] == 4.0

    comm = communication(metrics, 0.5, scenario=sc)
    assert comm["total"]["messages"] == 10
    assert comm["by_category"]["leader_ellipse"]["delivered_messages"] == 10
    assert comm["per_second"]["leader_ellipse"]["messages_per_s"] == 20.0
    assert comm["by_leader_pair"]["g2->g1"] == {"leader_ellipse": 10}
    assert comm["by_leader_pair"]["g1->g2"] == {}
    assert comm["by_graph_edge"]["g1:a1-a2"] == {
        "formation_state": 10, "consensus": 10, "missing:formation_state": 1,
    }


def test_all_pairs_counts_allpairs_deliveries() -> None:
    sc = _s2("controller.inter_group=all_pairs")
    metrics = {
        f"robot-{r}": _pm(f"robot-{r}", [
            _tc("received", "allpairs_state", p, 20, 2000) for p in peers
        ], ticks=20)
        for r, peers in (("a1", ("b1", "b2")), ("b1", ("a1", "a2")))
    }
    ig = inter_group_summary(sc, metrics)
    assert ig["deliveries"] == {"allpairs_state": 80}
    assert ig["per_control_step"] == 4.0
    assert ig["expected_per_control_step"] == 8.0  # N(N - n) = 4 * 2
    assert communication(metrics, 1.0, scenario=sc)["by_leader_pair"] == {}


def test_consensus_path_counts_every_consensus_delivery() -> None:
    sc = _s2("controller.dissemination=consensus", "controller.dissemination_rounds=3")
    metrics = {"robot-a2": _pm("robot-a2", [_tc("received", "consensus", "a1", 30, 3000)],
                               path="consensus")}
    ig = inter_group_summary(sc, metrics)
    assert ig["deliveries"] == {"consensus_zeta": 30}
    # 2 leader pairs + per group 2|E| * rounds = 2 * 1 * 3
    assert ig["expected_per_control_step"] == 2 + 2 * 6


@pytest.mark.parametrize(("c", "n"), [(2, 2), (4, 4), (8, 4), (16, 4)])
def test_expected_growth_formulas(c: int, n: int) -> None:
    data = generate_grid_scenario(c, n)
    sc = scenario_from_data(data)
    assert expected_inter_group_per_step(sc) == c * (c - 1) + c * (n - 1)
    data["controller"]["inter_group"] = "all_pairs"
    sc_ap = scenario_from_data(data)
    big_n = c * n
    assert expected_inter_group_per_step(sc_ap) == big_n * (big_n - n)


def test_orchestrator_traffic_is_included() -> None:
    own = [_tc("sent", "control", "all", 2, 150)]
    comm = communication({}, 1.0, orchestrator_traffic=own)
    assert comm["by_category"]["control"] == {"messages": 2, "bytes": 150}
    assert "inter_group" not in comm
