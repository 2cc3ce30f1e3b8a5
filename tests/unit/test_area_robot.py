"""The robots' side of area-of-interest ellipse sharing (issue 24 item 1; agents/area.py,
agents/area_link.py): known answers of the waits and of what a leader keeps, the leader's
declarations on a FakeNode as its centre crosses cells, and the coverage property driven
over trajectories: leaders crossing cell edges at full speed towards each other, each
deciding its waits and what it keeps by the robot's own functions against a router that
lags declarations a tick and applies undeclarations at once, never miss the ellipse of a
group within reach of a row, and never wait for one that cannot come."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.area import (
    Whereabouts,
    expected_groups,
    heard,
    kept_groups,
    possible_cells,
    start_whereabouts,
)
from agents.area_link import AreaLink
from agents.params import RobotParams
from agents.ports import ell_slot
from agents.right_of_way import Yield
from agents.robot import Robot
from agents.trust import DataAges
from fleet.aoi import (
    AreaGrid,
    AreaTracker,
    cell_of,
    cell_size_m,
    closing_m,
    hold_ticks,
    neighbourhood,
)
from fleet.geometry import lookahead_point
from fleet.scenario import Scenario, load_scenario
from fleet.testing import FakeRuntime
from fleet.wire.checks import AreaEllipseCheck, Bounds, TickClock
from fleet.wire.keys import Category
from fleet.wire.messages import Consensus, Ellipse, EllipseState, Pose, State

AREA = ["controller.ellipse_sharing=area"]
DT = 0.05


# --- agents/area.py: known answers ----------------------------------------------------

def test_possible_cells_grow_with_the_ticks_and_keep_the_heard_cell() -> None:
    g = AreaGrid((0.0, 0.0), 2.0, 0.1)
    w = heard((0, 0), (1.0, 1.0), 10)
    assert possible_cells(g, w, 10, 0.01) == {(0, 0)}
    # 1 m from the edges: after 100 ticks of 0.01 m the centre may be on x = 2 or y = 2
    # (cells 1: half-open squares), not yet below 0
    assert possible_cells(g, w, 110, 0.01) == {(0, 0), (1, 0), (0, 1), (1, 1)}
    assert possible_cells(g, w, 111, 0.01) == {(ix, iy) for ix in (-1, 0, 1)
                                               for iy in (-1, 0, 1)}
    # a sticky cell the box has left is still possible (the centre kept it)
    far = heard((3, 3), (1.0, 1.0), 0)
    assert (3, 3) in (possible_cells(g, far, 0, 0.0) or set())
    assert possible_cells(g, w, 10_000, 0.01) is None  # anywhere
    with pytest.raises(ValueError, match="before"):
        possible_cells(g, w, 9, 0.01)
    with pytest.raises(ValueError, match="step_m"):
        possible_cells(g, w, 11, -1.0)


def test_start_whereabouts_is_the_box_of_the_start_points() -> None:
    w = start_whereabouts([(0.0, 0.0), (1.0, -1.0)], 0.01)
    assert w == Whereabouts(0, None, (-0.01, 1.01, -1.01, 0.01))
    with pytest.raises(ValueError, match="at least one"):
        start_whereabouts([], 0.0)
    with pytest.raises(ValueError, match="slack_m"):
        start_whereabouts([(0.0, 0.0)], math.nan)
    with pytest.raises(ValueError, match="min must be <= max"):
        Whereabouts(0, None, (1.0, 0.0, 0.0, 1.0))


def test_expected_groups_are_those_surely_delivered() -> None:
    g = AreaGrid((0.0, 0.0), 2.0, 0.1)
    where = {"near": heard((1, 1), (3.0, 3.0), 4), "edge": heard((2, 1), (5.99, 3.0), 4),
             "yield": heard((9, 9), (19.0, 19.0), 4)}
    in_force = frozenset(neighbourhood((1, 1)))
    assert expected_groups(g, where, 5, 0.01, in_force) == ("near",)  # edge may be in (3, 1)
    assert expected_groups(g, where, 5, 0.01, in_force, always=["yield"]) == ("near", "yield")
    assert expected_groups(g, where, 5, 0.01, frozenset()) == ()


def test_kept_groups_by_reach_and_age() -> None:
    known = {"a": ((1.0, 0.0), 0.0), "b": ((5.0, 0.0), 0.0), "c": ((50.0, 0.0), 0.0)}
    # reach 2 m, s = 0.2 m/s, now 5 s: a ellipse 5.05 s old may have come 1.01 m closer
    assert kept_groups((0.0, 0.0), known, 5.0, 0.05, 2.0, 0.2) == {"a"}
    assert kept_groups((0.0, 0.0), known, 15.0, 0.05, 2.0, 0.2) == {"a", "b"}
    assert kept_groups((0.0, 0.0), known, 5.0, 0.05, 2.0, 0.2, always=["c"]) == {"a", "c"}
    assert kept_groups(None, known, 5.0, 0.05, 2.0, 0.2) == {"a", "b", "c"}
    with pytest.raises(ValueError, match="use_reach_m"):
        kept_groups((0.0, 0.0), known, 5.0, 0.05, -1.0, 0.2)


# --- the leader on a FakeNode ---------------------------------------------------------

def _ellipse(group: str, sender: str, tick: int, centre: tuple[float, float]) -> Ellipse:
    return Ellipse(seq=tick, stamp=tick * DT, tick=tick, sender=sender,
                   ellipse=EllipseState(group=group, centre=centre, a=0.6, b=0.4,
                                        theta=0.0, stamp=tick * DT))


def test_area_link_redeclares_as_the_centre_crosses_cells() -> None:
    sc = load_scenario("scenarios/paper_s2.toml", AREA)
    prm = RobotParams.from_scenario(sc, "a1")
    assert prm.area is not None and prm.area_grid is not None
    rt = FakeRuntime(ident="a1")
    bounds = Bounds.from_scenario(sc, prm.limits.max_age_s)
    link = AreaLink(rt.node, rt.keys, rt.mailbox, prm, bounds, TickClock(bounds.max_tick))
    grid, hold = prm.area_grid, prm.area.hold
    start = (-1.0, 1.0)
    link.start(start)
    c0 = cell_of(grid, start)
    cell_keys = {rt.keys.ellipse_cell_any(*c) for c in neighbourhood(c0)}
    assert cell_keys <= set(rt.node.subscriptions)
    assert rt.keys.ellipse("g2") not in rt.node.subscriptions
    # drive the centre east across one cell edge, past the hysteresis
    x_edge = grid.origin[0] + (c0[0] + 1) * grid.cell_m
    xs = np.linspace(start[0], x_edge + 2 * grid.hysteresis_m + 0.01, 12)
    for k, x in enumerate(xs):
        link.publish(_ellipse("g1", "robot-a1", k, (float(x), 1.0)))
    c1 = (c0[0] + 1, c0[1])
    assert rt.node.published[-1].key == rt.keys.ellipse_cell(*c1, "g1")
    # make-before-break: the old column is still held for `hold` ticks, then dropped
    old_col = {rt.keys.ellipse_cell_any(c0[0] - 1, c0[1] + dy) for dy in (-1, 0, 1)}
    assert old_col <= set(rt.node.subscriptions)
    for k in range(12, 12 + hold + 1):
        link.publish(_ellipse("g1", "robot-a1", k, (float(xs[-1]), 1.0)))
    assert not old_col & set(rt.node.subscriptions)
    assert {rt.keys.ellipse_cell_any(*c) for c in neighbourhood(c1)} <= set(
        rt.node.subscriptions)
    assert len([k for k in rt.node.subscriptions if "/ellipse/cell/" in k]) == 9
    # one publisher at a time, seq increasing across cells
    assert len([p for p in rt.node.publishers if "/ellipse/cell/" in p.key]) == 1
    seqs = [m.seq for m in rt.node.sent(Category.ELLIPSE)]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # another group's ellipse on a cell lands in its group's slot, the cell is booked
    msg = _ellipse("g2", "robot-b1", 3, (0.5, 0.5))
    c2 = cell_of(grid, (0.5, 0.5))
    assert rt.node.deliver(rt.keys.ellipse_cell_any(*c2), msg) == 1
    assert rt.mailbox.latest_at_most(ell_slot("g2"), 3) == msg
    assert link.cell_of_message("g2", 3) == c2 and "g2" in link.heard_groups()


def test_area_check_rejects_own_and_unknown_groups() -> None:
    sc = load_scenario("scenarios/paper_s2.toml", AREA)
    b = Bounds.from_scenario(sc, 0.1)
    chk = AreaEllipseCheck(b, TickClock(b.max_tick), "g1")
    assert chk(_ellipse("g2", "robot-b1", 0, (0.0, 0.0))) is None
    assert chk(_ellipse("g2", "robot-a1", 1, (0.0, 0.0))) == "sender"
    assert chk(_ellipse("g1", "robot-a1", 2, (0.0, 0.0))) == "group_id"


def _pose(sc: Scenario, rid: str, tick: int) -> Pose:
    x, y, phi = sc.robot_by_id(rid).start
    return Pose(seq=tick, stamp=tick * DT, tick=tick, sender="camera", robot=rid,
                x=x, y=y, phi=phi)


def test_leader_robot_keys_by_cell_keeps_what_may_matter_forgets_the_rest() -> None:
    """paper_s2's leader a1 under "area": its own ellipse on its cell; g2's, near, from a
    cell subscription, waited for (it surely comes) and kept; g2 far beyond reach: its
    ellipses forgotten: no rows, no trust source (nothing to age into a hold), no
    Dissemination to the members."""
    sc = load_scenario("scenarios/paper_s2.toml", AREA)
    rt = FakeRuntime(ident="a1", lockstep_timeout_s=0.2)
    robot = Robot(rt, sc, "a1")
    robot.declare()
    assert robot.is_leader and robot.ports.area is not None and robot.ports.ell is None
    grid, bud = robot.params.area_grid, robot.params.area
    assert grid is not None and bud is not None
    p2 = lookahead_point(sc.robot_by_id("a2").start, sc.robot.lookahead_m)
    xy2 = (float(p2[0]), float(p2[1]))

    def neighbour(k: int) -> None:
        rt.node.deliver(rt.keys.state("g1", "a2"), State(
            seq=k, stamp=k * DT, tick=k, sender="robot-a2", robot="a2", point=xy2))
        for rnd in range(robot.params.rounds):
            rt.node.deliver(rt.keys.consensus("g1", "a2"), Consensus(
                seq=k * 100 + rnd, stamp=k * DT, tick=k, sender="robot-a2", robot="a2",
                round=rnd, centroid=xy2))

    def tick(k: int, g2: tuple[float, float] | None) -> None:
        neighbour(k)
        robot.step(_pose(sc, "a1", k), time.perf_counter())
        if g2 is not None:
            assert rt.node.deliver(rt.keys.ellipse_cell_any(*cell_of(grid, g2)),
                                   _ellipse("g2", "robot-b1", k, g2)) == 1

    near, far = (0.0, 0.5), (0.8, -1.3)  # 1.1 m and 2.9 m from a1's centre (-1, 1)
    assert bud.use_reach_m < 2.5
    for k in range(3):
        tick(k, near)
    assert rt.node.missing == []
    area = robot.ports.area
    step = bud.speed_m_s * DT
    assert expected_groups(grid, area.where, 2, step, area.in_force()) == ("g2",)
    assert set(robot.io.know.ellipses) == {"g2"} and "g2" in robot.peers.margins
    own = [p for p in rt.node.published if p.category == Category.ELLIPSE]
    assert len(own) == 3 and all(p.key == rt.keys.ellipse_cell(*cell_of(grid, (-1.0, 1.0)),
                                                               "g1") for p in own)
    tick(3, far)
    tick(4, far)  # reads g2's far ellipse of tick 3: beyond reach, forgotten
    assert robot.io.know.ellipses == {}
    for k in range(5, 20):  # still in a1's cells, still waited for, never kept
        tick(k, far)
        assert robot.io.know.ellipses == {}
    assert "g2" not in robot.peers.margins
    assert not [s for s in robot.peers.ages.ages(20 * DT) if s.startswith("ellipse:")]
    assert robot.metrics().counters["hold_ticks"] == 0
    assert rt.node.missing == []


# --- the coverage property over trajectories ------------------------------------------

@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), use_reach=st.floats(0.3, 3.0),
       lam_ticks=st.floats(1.0, 4.0), speed=st.floats(0.05, 0.5),
       n_groups=st.integers(2, 4))
def test_leaders_at_full_speed_across_cell_edges_never_miss_a_row(
        seed: int, use_reach: float, lam_ticks: float, speed: float, n_groups: int) -> None:
    """Leaders at full speed towards each other (turning now and then), each with its own
    AreaTracker; every tick, each leader waits for `expected_groups` and reads what the
    router delivered, books it (`heard`) and keeps `kept_groups`. The router is the worst
    case of lockstep causality: a cell declared at tick n is in force for ellipses of
    tick n + 1 on, an undeclared one at once. Checked on every tick u and pair (A, B):
    every expected ellipse was delivered (no wait can time out), and when B's ellipse of
    tick u - 1 is within R_use of A's centre at u, A holds exactly that ellipse."""
    rng = np.random.default_rng(seed)
    lam = lam_ticks * DT
    closing = closing_m(speed, lam, DT)
    hold = hold_ticks(lam, DT)
    w = 0.5 * speed * hold * DT + 0.01
    grid = AreaGrid((0.0, 0.0), cell_size_m(use_reach + closing, w), w)
    ticks = 200
    pos = rng.uniform(-1.5, 1.5, size=(n_groups, 2)) * grid.cell_m
    heading = rng.uniform(-math.pi, math.pi, size=n_groups)
    cen = np.zeros((ticks, n_groups, 2))
    mid = pos.mean(axis=0)
    for k in range(ticks):
        if rng.random() < 0.1:  # turn: at the others' middle, or anywhere
            to_mid = np.arctan2(mid[1] - pos[:, 1], mid[0] - pos[:, 0])
            heading = to_mid + rng.normal(0.0, 0.5, n_groups)
        pos = pos + speed * DT * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        cen[k] = pos
    ids = [f"g{i}" for i in range(n_groups)]
    trackers = [AreaTracker(grid, hold) for _ in ids]
    # before the run: each tracker at its start centre, declared (in force from tick 0)
    cells_after = [[tr.update((float(cen[0, i, 0]), float(cen[0, i, 1]))).cells]
                   for i, tr in enumerate(trackers)]
    where = [{ids[j]: start_whereabouts([(float(cen[0, j, 0]), float(cen[0, j, 1]))], 0.0)
              for j in range(n_groups) if j != i} for i in range(n_groups)]
    known: list[dict[str, tuple[tuple[float, float], float, int]]] = [{} for _ in ids]
    pub_cell: list[list[tuple[int, int]]] = [[] for _ in ids]
    step = speed * DT
    for k in range(ticks):
        now = k * DT
        for i in range(n_groups):
            if k >= 1:
                hist = cells_after[i]
                # AreaLink.in_force at tick k: the cells after the updates of k-2 and k-1
                in_force = hist[-1] & hist[-2] if len(hist) >= 2 else hist[-1]
                exp = expected_groups(grid, where[i], k - 1, step, in_force)
                for j in range(n_groups):
                    if j == i:
                        continue
                    delivered = pub_cell[j][k - 1] in in_force
                    if ids[j] in exp:
                        assert delivered, (k, i, j)
                    if delivered:
                        c = (float(cen[k - 1, j, 0]), float(cen[k - 1, j, 1]))
                        where[i][ids[j]] = heard(pub_cell[j][k - 1], c, k - 1)
                        known[i][ids[j]] = (c, (k - 1) * DT, k - 1)
                own = (float(cen[k - 1, i, 0]), float(cen[k - 1, i, 1]))
                keep = kept_groups(own, {g: (c, s) for g, (c, s, _) in known[i].items()},
                                   now, DT, use_reach, speed)
                known[i] = {g: v for g, v in known[i].items() if g in keep}
                for j in range(n_groups):
                    if j != i and math.dist(cen[k, i], cen[k - 1, j]) < use_reach:
                        assert known[i].get(ids[j], (None, None, None))[2] == k - 1, (k, i, j)
            # the tick's own ellipse: keyed on the tracker's cell, declarations with it
            up = trackers[i].update((float(cen[k, i, 0]), float(cen[k, i, 1])))
            pub_cell[i].append(up.cell)
            cells_after[i].append(up.cells)


def test_a_yielded_to_group_is_followed_wherever_it_is_and_always_kept() -> None:
    sc = load_scenario("scenarios/paper_s2.toml", AREA)
    prm = dataclasses.replace(RobotParams.from_scenario(sc, "a1"),
                              yields=(Yield("g2", 1.0, 2.0, (0.0, 0.0, 0.0)),))
    rt = FakeRuntime(ident="a1")
    bounds = Bounds.from_scenario(sc, prm.limits.max_age_s)
    link = AreaLink(rt.node, rt.keys, rt.mailbox, prm, bounds, TickClock(bounds.max_tick))
    link.start((-1.0, 1.0))
    assert rt.keys.ellipse_cells_of("g2") in rt.node.subscriptions
    grid = prm.area_grid
    assert grid is not None
    msg = _ellipse("g2", "robot-b1", 0, (0.5, 0.5))
    # on its cell too (the same put matches both): the cell subscription leaves it be
    assert rt.node.deliver(rt.keys.ellipse_cell_any(*cell_of(grid, (0.5, 0.5))), msg) == 1
    assert rt.mailbox.latest(ell_slot("g2")) is None
    assert rt.node.deliver(rt.keys.ellipse_cells_of("g2"), msg) == 1
    assert rt.mailbox.latest(ell_slot("g2")) == msg
    link.note("g2", msg)
    far = {"g2": heard((40, 40), (100.0, 100.0), 0)}
    assert expected_groups(grid, far, 1, 0.01, link.in_force(), link.yields) == ("g2",)
    assert kept_groups((0.0, 0.0), {"g2": ((100.0, 100.0), 0.0)}, 0.05, DT, 1.0, 0.2,
                       link.yields) == {"g2"}


def test_a_member_elected_leader_declares_its_cells_with_its_first_ellipse() -> None:
    sc = load_scenario("scenarios/paper_s2.toml", AREA)
    rt = FakeRuntime(ident="a2", lockstep_timeout_s=0.2)
    robot = Robot(rt, sc, "a2")
    robot.declare()
    assert not robot.is_leader
    assert not [k for k in rt.node.subscriptions if "/ellipse/" in k]
    p1 = lookahead_point(sc.robot_by_id("a1").start, sc.robot.lookahead_m)
    rt.node.deliver(rt.keys.state("g1", "a1"), State(
        seq=0, stamp=0.0, tick=0, sender="robot-a1", robot="a1",
        point=(float(p1[0]), float(p1[1]))))
    assert rt.node.set_alive("robot-a1", False) == 1
    robot.step(_pose(sc, "a2", 0), time.perf_counter())
    assert robot.is_leader
    area = robot.ports.area
    assert area is not None and area.started and len(area.cells) == 9
    assert area.in_force() == frozenset()  # just declared: nothing surely in force yet
    own = [p.key for p in rt.node.published if p.category == Category.ELLIPSE]
    assert len(own) == 1 and own[0].startswith(f"{rt.keys.root}/ellipse/cell/")
    assert {rt.keys.ellipse_cell_any(*c) for c in area.cells} <= set(rt.node.subscriptions)


def test_data_ages_of_the_tick_only_sources() -> None:
    """Under "area" an ellipse is a trust source only on the ticks it is asked for."""
    ages = DataAges(["pose"])
    ages.seen("pose", 0.9)
    ages.seen("ellipse:g2", 0.8)
    assert ages.ages(1.0) == pytest.approx({"pose": 0.1})
    assert ages.ages(1.0, ["ellipse:g2", "ellipse:g3"]) == pytest.approx(
        {"pose": 0.1, "ellipse:g2": 0.2, "ellipse:g3": 1.0})  # g3 never seen: since t = 0
