"""fleet.faults (spec syntax, the filter's decisions: pure, deterministic, windows,
directions; the delay line), fleet.scenario's validation of faults against a scenario, and
analysis.faults (the report's measurements)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.faults import (
    dropped_by_link,
    fault_windows,
    in_windows,
    split_margins,
)
from fleet.errors import ScenarioError
from fleet.faults import (
    DelayLine,
    FaultInjector,
    LinkOutage,
    RandomLoss,
    binomial_check,
    format_spec,
    injector_for,
    parse_selector,
    parse_spec,
    uniform_draw,
)
from fleet.scenario import load_scenario, validate_fault
from fleet.wire.messages import (
    Consensus,
    Ellipse,
    EllipseState,
    Pose,
    ProcessMetrics,
    State,
    TrafficCount,
)

SC = Path(__file__).resolve().parents[2] / "scenarios"
S1 = SC / "paper_s1.toml"
S2 = SC / "paper_s2.toml"
GROUPS = {"r1": "g1", "r2": "g1", "r3": "g1", "r4": "g1"}


def _state(sender: str, seq: int, stamp: float) -> State:
    return State(seq=seq, stamp=stamp, tick=round(stamp * 20), sender=f"robot-{sender}",
                 robot=sender, point=(0.0, 0.0))


# ------------------------------------------------------------------------------ spec syntax


def test_spec_round_trip_every_kind() -> None:
    specs = ["link_outage:edge=r1-r2,at=15,for=5,dir=forward", "random_loss:p=0.2,links=all",
             "delay:s=0.1,links=group:g1+category:command",
             "camera_dropout:robot=r3,at=12,for=2", "kill:robot=r2,at=15",
             "freeze:robot=r2,at=15,for=3", "random_loss:p=0.5,links=edge:r1-r3,seed=4"]
    sc = load_scenario(S1, faults=specs)
    assert [f.kind for f in sc.faults] == ["link_outage", "random_loss", "delay",
                                            "camera_dropout", "kill", "freeze", "random_loss"]
    assert sc.faults[0] == LinkOutage(edge=("r1", "r2"), at_s=15.0, duration_s=5.0,
                                      direction="forward")
    # the canonical spec parses back to the same fault
    again = load_scenario(S1, faults=[format_spec(f) for f in sc.faults])
    assert again.faults == sc.faults


def test_toml_faults_table(tmp_path: Path) -> None:
    text = S1.read_text() + (
        '\n[[faults]]\nkind = "link_outage"\nedge = ["r2", "r1"]\nat_s = 1.0\n'
        'duration_s = 2.0\n\n[[faults]]\nkind = "random_loss"\np = 0.1\n'
        'links = ["category:consensus"]\n'
    )
    f = tmp_path / "s.toml"
    f.write_text(text)
    sc = load_scenario(f)
    assert isinstance(sc.faults[1], RandomLoss) and sc.faults[1].links == ["category:consensus"]
    # CLI faults come after the file's, numbered on from them
    with pytest.raises(ScenarioError, match=r"faults\[2\]\.p = 2\.0: must be <= 1"):
        load_scenario(f, faults=["random_loss:p=2"])


@pytest.mark.parametrize(("spec", "message"), [
    ("random_loss:p=1.5", r"faults\[0\]\.p = 1\.5: must be <= 1"),
    ("random_loss:p=-0.1", r"faults\[0\]\.p = -0\.1: must be >= 0"),
    ("link_outage:edge=r1-r9,at=1,for=2", r"faults\[0\]\.edge .*unknown robot 'r9'"),
    ("link_outage:at=1,for=2", r"faults\[0\]: a link_outage needs exactly one of"),
    ("link_outage:edge=r1-r2,leaders=g1-g1,for=2", r"exactly one of edge, leaders, member"),
    ("link_outage:edge=r1-r2,at=-1,for=2", r"faults\[0\]\.at_s = -1\.0: must be >= 0"),
    ("link_outage:edge=r1-r2,for=2,dir=up", r"faults\[0\]\.direction = \"up\""),
    ("link_outage:edge=r1-r2,at=1", r"faults\[0\]\.duration_s: required"),
    ("link_outage:leaders=g1-g2,for=1", r"faults\[0\]\.leaders .*unknown group 'g2'"),
    ("link_outage:member=r2,for=1", r"faults\[0\]\.member .*no leader-to-member"),
    ("link_outage:member=r1,for=1", r"faults\[0\]\.member = \"r1\": is its group.s leader"),
    ("kill:robot=r9,at=1", r"faults\[0\]\.robot = \"r9\": unknown robot"),
    ("camera_dropout:robot=r1", r"faults\[0\]\.duration_s: required"),
    ("delay:s=0,links=all", r"faults\[0\]\.delay_s = 0\.0: must be > 0"),
    ("random_loss:p=0.2,links=group:gx", r"faults\[0\]\.links\[0\] = \"group:gx\": unknown group"),
    ("random_loss:p=0.2,links=edge:r1-r9", r"links\[0\] .*unknown robot 'r9'"),
    ("random_loss:p=0.2,links=category:nope", r"links\[0\] = \"category:nope\": unknown"),
    ("random_loss:p=0.2,links=wat", r"links\[0\] = \"wat\": must be all, category"),
    ("random_loss:p=0.2,colour=red", r"faults\[0\]\.colour = \"red\": unknown field"),
    ("explode:robot=r1", r"kind 'explode' must be one of"),
    ("kill:robot=r1,at=soon", r"at_s = 'soon': must be a number"),
    ("kill:robot", r"'robot' must be KEY=VALUE"),
    ("link_outage:edge=r1,for=1", r"edge = 'r1': must be A-B"),
])
def test_bad_faults_are_one_clear_error(spec: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario(S1, faults=[spec])


def test_edge_must_be_a_graph_edge_and_leaders_a_real_pair() -> None:
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.edge .*not an edge"):
        load_scenario(S2, faults=["link_outage:edge=a1-b1,for=1"])
    sc = load_scenario(S2, faults=["link_outage:leaders=g1-g2,for=1",
                                   "link_outage:member=a2,for=1"])
    assert len(sc.faults) == 2
    with pytest.raises(ScenarioError, match="a leader pair joins two different groups"):
        load_scenario(S2, faults=["link_outage:leaders=g1-g1,for=1"])


def test_unknown_kind_in_toml_names_the_kind(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(S1.read_text() + '\n[[faults]]\nkind = "meteor"\n')
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.kind = \"meteor\": must be one of"):
        load_scenario(f)


def test_validate_injected_fault() -> None:
    sc = load_scenario(S1)
    f = validate_fault(sc, {"spec": "random_loss:p=0.3,links=robot:r2"})
    assert isinstance(f, RandomLoss) and f.p == 0.3
    with pytest.raises(ScenarioError, match="unknown robot"):
        validate_fault(sc, {"spec": "kill:robot=zz"})
    with pytest.raises(ScenarioError, match="payload needs 'spec'"):
        validate_fault(sc, {})


# ------------------------------------------------------------------------------- selectors


def test_selectors_match_the_right_links() -> None:
    g = {"a1": "g1", "a2": "g1", "b1": "g2", "b2": "g2"}
    edge = parse_selector("edge:a1-a2")
    assert edge.matches("formation_state", "a1", "robot-a2", g)
    assert edge.matches("consensus", "a2", "robot-a1", g)
    assert not edge.matches("camera_pose", "camera", "robot-a1", g)
    assert not edge.matches("formation_state", "b1", "robot-a2", g)
    lead = parse_selector("leaders:g1-g2")
    assert lead.matches("leader_ellipse", "leader:g1", "robot-b1", g)
    assert lead.matches("leader_ellipse", "leader:g2", "robot-a1", g)
    grp = parse_selector("group:g2")
    assert grp.matches("formation_state", "b1", "robot-b2", g)
    assert grp.matches("leader_dissemination", "leader:g2", "robot-b2", g)
    assert not grp.matches("formation_state", "a1", "robot-a2", g)
    cat = parse_selector("category:command")
    assert cat.matches("command", "a1", "plant", g)
    assert not cat.matches("ground_truth", "plant", "camera", g)
    every = parse_selector("all")
    assert every.matches("camera_pose", "camera", "robot-b2", g)
    # instrumentation and physics are never faulted
    for c in ("ground_truth", "control", "telemetry", "metrics"):
        assert not every.matches(c, "plant", "camera", g)


def test_outage_directions() -> None:
    for direction, fwd, bwd in (("both", True, True), ("forward", True, False),
                                ("backward", False, True)):
        inj = FaultInjector([LinkOutage(edge=("r1", "r2"), at_s=1.0, duration_s=1.0,
                                        direction=direction)],  # type: ignore[arg-type]
                            receiver="robot-r2", groups=GROUPS, seed=0)
        assert (inj.admit("formation_state", "r1", "robot-r2", _state("r1", 0, 1.5))
                is None) == fwd
        inj_b = FaultInjector(inj._active[0].fault and [inj._active[0].fault],
                              receiver="robot-r1", groups=GROUPS, seed=0)
        assert (inj_b.admit("formation_state", "r2", "robot-r1", _state("r2", 0, 1.5))
                is None) == bwd


def test_outage_window_is_half_open_on_the_message_stamp() -> None:
    f = LinkOutage(edge=("r1", "r2"), at_s=1.0, duration_s=1.0)
    inj = FaultInjector([f], receiver="robot-r2", groups=GROUPS, seed=0)
    verdicts = [inj.admit("formation_state", "r1", "robot-r2", _state("r1", i, t))
                for i, t in enumerate((0.95, 1.0, 1.5, 1.95, 2.0))]
    assert verdicts == [0.0, None, None, None, 0.0]
    s = inj.stats()[0]
    assert (s["considered"], s["dropped"]) == (3, 3)


def test_camera_dropout_drops_only_that_robots_poses() -> None:
    sc = load_scenario(S1, faults=["camera_dropout:robot=r3,at=1,for=1"])
    pose = Pose(seq=3, stamp=1.2, tick=24, sender="camera", robot="r3", x=0, y=0, phi=0)
    assert injector_for(sc, "robot-r3").admit("camera_pose", "camera", "robot-r3", pose) is None
    assert injector_for(sc, "robot-r2").admit("camera_pose", "camera", "robot-r2", pose) == 0.0


def test_delay_adds_and_drop_wins() -> None:
    sc = load_scenario(S1, faults=["delay:s=0.1", "delay:s=0.05,links=edge:r1-r2",
                                   "link_outage:edge=r1-r3,at=0,for=9"])
    inj = injector_for(sc, "robot-r1")
    assert inj.admit("formation_state", "r2", "robot-r1", _state("r2", 0, 1.0)) == \
        pytest.approx(0.15)
    assert inj.admit("formation_state", "r3", "robot-r1", _state("r3", 0, 1.0)) is None
    assert inj.admit("ground_truth", "plant", "robot-r1", _state("r3", 0, 1.0)) == 0.0


# ---------------------------------------------------------------------- seeded random loss


def test_uniform_draw_is_a_pure_function() -> None:
    a = uniform_draw(1, 0, "consensus", "r1", "robot-r2", 5, 3, 1)
    assert a == uniform_draw(1, 0, "consensus", "r1", "robot-r2", 5, 3, 1)
    assert a != uniform_draw(2, 0, "consensus", "r1", "robot-r2", 5, 3, 1)
    assert a != uniform_draw(1, 0, "consensus", "r2", "robot-r1", 5, 3, 1)
    assert 0.0 <= a < 1.0


def test_random_loss_rate_and_order_independence() -> None:
    f = RandomLoss(p=0.2)
    msgs = [_state(s, i, 0.05 * i) for i in range(2000) for s in ("r1", "r3")]

    def verdicts(order: list[State]) -> dict[tuple[str, int], bool]:
        inj = FaultInjector([f], receiver="robot-r2", groups=GROUPS, seed=11)
        return {(m.robot, m.seq): inj.admit("formation_state", m.robot, "robot-r2", m) is None
                for m in order}

    a = verdicts(msgs)
    b = verdicts(list(reversed(msgs)))  # arrival order does not matter
    assert a == b
    rate = sum(a.values()) / len(a)
    assert binomial_check(0.2, len(a), sum(a.values()))["within_tolerance"]
    assert abs(rate - 0.2) < 0.03


def test_consensus_rounds_get_independent_draws() -> None:
    inj = FaultInjector([RandomLoss(p=0.5)], receiver="robot-r2", groups=GROUPS, seed=3)
    drops = [inj.admit("consensus", "r1", "robot-r2",
                       Consensus(seq=0, stamp=1.0, tick=20, sender="robot-r1", robot="r1",
                                 round=r, centroid=(0.0, 0.0))) is None for r in range(64)]
    assert 10 < sum(drops) < 54


@settings(max_examples=60, deadline=None)
@given(p=st.floats(0.0, 1.0), n=st.integers(1, 5000), seed=st.integers(0, 2**31))
def test_binomial_check_accepts_honest_draws(p: float, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.binomial(n, p))
    out = binomial_check(p, n, k)
    assert out["considered"] == n and out["dropped"] == k
    # 4 sigma + 1/n: an honest binomial sample fails with probability < 1e-4
    assert out["within_tolerance"] or abs(k / n - p) > 3.9 * math.sqrt(p * (1 - p) / n)


def test_runtime_fault_starts_no_earlier_than_now() -> None:
    inj = FaultInjector([], receiver="robot-r2", groups=GROUPS, seed=0)
    inj.admit("formation_state", "r1", "robot-r2", _state("r1", 0, 4.0))
    inj.add(LinkOutage(edge=("r1", "r2"), at_s=0.0, duration_s=10.0), start_s=inj.now_s)
    assert inj.admit("formation_state", "r1", "robot-r2", _state("r1", 1, 3.9)) == 0.0
    assert inj.admit("formation_state", "r1", "robot-r2", _state("r1", 2, 4.05)) is None


# ------------------------------------------------------------------------------ delay line


def test_delay_line_releases_in_order_when_the_clock_passes() -> None:
    line = DelayLine()
    got: list[int] = []
    line.hold(1.10, got.append, 1)
    line.hold(1.05, got.append, 2)
    line.hold(1.05, got.append, 3)
    assert line.due(1.0) == []
    for deliver, msg in line.due(1.05):
        deliver(msg)
    assert got == [2, 3] and len(line) == 1
    for deliver, msg in line.due(2.0):
        deliver(msg)
    assert got == [2, 3, 1] and len(line) == 0


# ---------------------------------------------------------------------------- measurement


def test_windows_and_margins_split() -> None:
    sc = load_scenario(S1, faults=["link_outage:edge=r1-r2,at=1,for=1", "kill:robot=r2,at=3",
                                   "random_loss:p=0.1,at=0.5"])
    w = fault_windows(sc.faults, sim_end_s=4.0)
    assert [(x["start_s"], x["end_s"]) for x in w] == [(1.0, 2.0), (3.0, 4.0), (0.5, 4.0)]
    t = np.arange(0.0, 5.0, 1.0)
    min_h = {"formation": np.array([5.0, 1.0, 2.0, 6.0, 7.0]),
             "group": np.full(5, np.nan)}
    err = np.array([[0.1], [0.3], [0.2], [0.05], [0.0]])
    out = split_margins(t, min_h, err, [w[0]])
    assert out["inside"]["samples"] == 2 and out["inside"]["min_h"]["formation"] == 1.0
    assert out["inside"]["formation_max_abs_error_m"] == pytest.approx(0.3)
    assert out["outside"]["min_h"] == {"formation": 5.0, "group": None}


def test_in_windows_is_closed_on_both_ends() -> None:
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    windows = [{"start_s": 0.5, "end_s": 1.0}, {"start_s": 2.5, "end_s": 2.5}]
    assert in_windows(t, windows).tolist() == [False, True, True, False, False, True, False]
    assert not in_windows(t, []).any()


def test_dropped_by_link_sums_every_process_counter() -> None:
    def metrics(name: str, traffic: list[TrafficCount]) -> ProcessMetrics:
        return ProcessMetrics(seq=0, stamp=0.0, tick=0, sender=name, name=name, role="robot",
                              pid=1, traffic=traffic)

    out = dropped_by_link({
        "robot-r2": metrics("robot-r2", [
            TrafficCount(direction="dropped", category="formation_state", peer="r1", messages=3),
            TrafficCount(direction="dropped", category="consensus", peer="r1", messages=2),
            TrafficCount(direction="received", category="formation_state", peer="r1",
                         messages=9),
            TrafficCount(direction="dropped", category="consensus", peer="r3", messages=0),
        ]),
        "robot-r1": metrics("robot-r1", [
            TrafficCount(direction="dropped", category="pose", peer="camera", messages=4),
        ]),
    })
    assert out == {"camera->robot-r1": {"pose": 4},
                   "r1->robot-r2": {"formation_state": 3, "consensus": 2}}


def test_injector_for_takes_any_scenario_shaped_object() -> None:
    # fleet.faults knows no Scenario class: anything with seed, faults, robot_ids, group_of
    @dataclass
    class _G:
        id: str

    @dataclass
    class _Scn:
        seed: int
        faults: list[LinkOutage]

        def robot_ids(self) -> list[str]:
            return list(GROUPS)

        def group_of(self, robot_id: str) -> _G:
            return _G(GROUPS[robot_id])

    scn = _Scn(7, [LinkOutage(edge=("r1", "r2"), at_s=1.0, duration_s=1.0)])
    inj = injector_for(scn, "robot-r2")
    assert inj.seed == 7 and inj.groups == GROUPS
    assert inj.admit("formation_state", "r1", "robot-r2", _state("r1", 0, 1.5)) is None
    assert inj.admit("formation_state", "r1", "robot-r2", _state("r1", 1, 2.0)) == 0.0


def test_messages_that_match_nothing_are_untouched() -> None:
    sc = load_scenario(S2, faults=["link_outage:leaders=g1-g2,at=0,for=5,dir=forward"])
    e = Ellipse(seq=0, stamp=1.0, tick=20, sender="robot-a1",
                ellipse=EllipseState(group="g1", centre=(0, 0), a=0.6, b=0.4, theta=0.0))
    assert injector_for(sc, "robot-b1").admit("leader_ellipse", "leader:g1", "robot-b1", e) \
        is None
    assert injector_for(sc, "robot-a1").admit("leader_ellipse", "leader:g2", "robot-a1", e) \
        == 0.0


def test_parse_spec_is_data_only() -> None:
    assert parse_spec("delay:s=0.1,links=all+category:pose") == {
        "kind": "delay", "delay_s": 0.1, "links": ["all", "category:pose"]}
