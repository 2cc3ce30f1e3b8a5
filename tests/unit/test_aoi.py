"""Area of interest for the leaders' ellipses (issue 24; fleet/aoi.py, fleet/scenario/aoi.py,
docs/DESIGN.md "Ellipses by area of interest"): known answers, the slack of a far row on
the real row formula, and the coverage property (every sender within reach is in the
receiver's neighbourhood, whatever the hysteresis history, also over time with the
subscription lag and hold)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.aoi import (
    AreaGrid,
    AreaTracker,
    cell_of,
    cell_size_m,
    cells_of,
    closing_m,
    ellipse_needed,
    hold_ticks,
    neighbourhood,
    row_reach_m,
    sticky_cell,
)
from fleet.errors import ScenarioError
from fleet.geometry import ellipse_terms
from fleet.scenario import load_scenario
from fleet.scenario.aoi import area_budget, area_grid, data_age_bound_s
from fleet.wire.keys import Category, Keys, category_of

PAPER_S2 = "scenarios/paper_s2.toml"


# --- known answers ---------------------------------------------------------------------

def test_cell_of_half_open_squares_and_negative_cells() -> None:
    g = AreaGrid((0.0, 0.0), 2.0, 0.1)
    assert cell_of(g, (1.9, -0.1)) == (0, -1)
    assert cell_of(g, (2.0, 0.0)) == (1, 0)
    assert cell_of(g, (-4.0, 3.99)) == (-2, 1)
    off = AreaGrid((-2.64, -1.49), 2.0, 0.1)
    assert cell_of(off, (-2.64, -1.49)) == (0, 0)
    assert cells_of(g, [[1.9, -0.1], [2.0, 0.0]]).tolist() == [[0, -1], [1, 0]]


def test_sticky_cell_keeps_the_cell_within_the_hysteresis_width() -> None:
    g = AreaGrid((0.0, 0.0), 2.0, 0.1)
    assert sticky_cell(g, None, (2.05, 1.0)) == (1, 0)
    assert sticky_cell(g, (0, 0), (2.05, 1.0)) == (0, 0)  # 5 cm past the edge: kept
    assert sticky_cell(g, (0, 0), (2.1, 1.0)) == (0, 0)  # on the extended edge: kept
    assert sticky_cell(g, (0, 0), (2.11, 1.0)) == (1, 0)
    assert sticky_cell(g, (0, 0), (-0.2, -0.2)) == (-1, -1)


def test_neighbourhood_is_the_3_by_3_block() -> None:
    assert neighbourhood((5, -2)) == ((4, -3), (5, -3), (6, -3), (4, -2), (5, -2), (6, -2),
                                      (4, -1), (5, -1), (6, -1))


def test_hold_ticks_and_cell_size() -> None:
    assert hold_ticks(0.1, 0.05) == 4
    assert hold_ticks(0.0, 0.05) == 0
    assert hold_ticks(0.075, 0.05) == 3
    assert hold_ticks(0.11, 0.05) == 5
    assert cell_size_m(2.0, 0.25) == 2.5


def test_row_reach_known_answer() -> None:
    # power 1, no rates, a = b = 1, |u| <= 1: gamma (q - 1) = 2 sqrt(q) -> sqrt q = 1 + sqrt 2
    assert row_reach_m(1.0, 1.0, 1.0, 1.0, 1.0) == pytest.approx(1.0 + math.sqrt(2.0), 1e-9)
    # nothing moves: the row never binds outside the ellipse
    assert row_reach_m(0.6, 0.4, 0.1, 3.0, 0.0) == 0.6


@pytest.mark.parametrize("bad, match", [
    (dict(hysteresis_m=1.0), "hysteresis_m = 1.0 must be < cell_m / 2"),
    (dict(cell_m=0.0), "cell_m must be a finite number > 0"),
    (dict(cell_m=math.inf), "cell_m must be a finite number > 0"),
    (dict(hysteresis_m=-0.1), "hysteresis_m must be a finite number >= 0"),
])
def test_grid_refuses_bad_numbers(bad: dict[str, float], match: str) -> None:
    args = dict(cell_m=2.0, hysteresis_m=0.1) | bad
    with pytest.raises(ValueError, match=match):
        AreaGrid((0.0, 0.0), **args)


def test_row_reach_refuses_what_has_no_reach() -> None:
    with pytest.raises(ValueError, match="power must be a finite number >= 1"):
        row_reach_m(0.6, 0.4, 0.1, 0.5, 0.2)
    with pytest.raises(ValueError, match="never slack"):  # power 1 cannot beat the turn
        row_reach_m(1.0, 0.1, 0.1, 1.0, 0.2, 0.2, 10.0)
    with pytest.raises(ValueError, match="point x must be a finite number"):
        cell_of(AreaGrid((0.0, 0.0), 1.0, 0.0), (math.nan, 0.0))


# --- a far row is slack on the rows' own formula ---------------------------------------

@settings(max_examples=300, deadline=None)
@given(a=st.floats(0.2, 2.0), ratio=st.floats(0.2, 1.0), gamma=st.floats(0.01, 10.0),
       power=st.floats(1.0, 4.0), u=st.floats(0.0, 0.5), v=st.floats(0.0, 0.5),
       om=st.floats(0.0, 3.0), theta=st.floats(-3.2, 3.2), ang=st.floats(-3.2, 3.2),
       extra=st.floats(1.0, 3.0))
def test_row_beyond_its_reach_is_slack_for_every_input(
        a: float, ratio: float, gamma: float, power: float, u: float, v: float, om: float,
        theta: float, ang: float, extra: float) -> None:
    b = a * ratio
    try:
        reach = row_reach_m(a, b, gamma, power, u, v, om)
    except ValueError:
        return  # no finite reach (power 1 against a fast turn): nothing to check
    d = reach * extra
    px, py = d * math.cos(ang), d * math.sin(ang)
    h, gx, gy, eth = ellipse_terms(px, py, 0.0, 0.0, a, b, theta)
    # the row grad h . u >= -gamma h^p + grad h . v - dh/dtheta omega at its worst input,
    # worst centre velocity and worst turn rate
    worst = math.hypot(gx, gy) * (u + v) + abs(eth) * om
    assert gamma * max(h, 0.0) ** power >= worst * (1.0 - 1e-9) - 1e-12


# --- coverage: the sender's cell is in the receiver's neighbourhood --------------------

# the extreme hysteresis histories (the previous cell on either side) and anything between
_JITTER = st.one_of(st.just(-1.0), st.just(1.0), st.floats(-1.0, 1.0))


@settings(max_examples=2000, deadline=None)
@given(reach=st.floats(0.5, 5.0), wshare=st.floats(0.0, 0.45),
       ix=st.integers(-20, 20), ex=st.floats(-1.0, 1.0), ay=st.floats(-50.0, 50.0),
       dist=st.floats(0.0, 1.0), ang=st.one_of(st.just(0.0), st.just(math.pi),
                                               st.floats(-3.2, 3.2)),
       ja=st.tuples(_JITTER, _JITTER), jb=st.tuples(_JITTER, _JITTER))
def test_every_pair_within_reach_is_in_the_neighbourhood(
        reach: float, wshare: float, ix: int, ex: float, ay: float, dist: float,
        ang: float, ja: tuple[float, float], jb: tuple[float, float]) -> None:
    w = wshare * reach
    grid = AreaGrid((0.3, -0.7), cell_size_m(reach, w), w)
    # A within w of a cell edge on x (where hysteresis matters), anywhere on y
    pa = (0.3 + ix * grid.cell_m + ex * w, ay)
    pb = (pa[0] + dist * reach * math.cos(ang), ay + dist * reach * math.sin(ang))
    # the lemma is strict (a needed pair is strictly within R); pairs at R to within the
    # floating-point error of cell_of's floor are its boundary, not its claim (hypothesis
    # found dist = R exactly, w = 0: B on a cell edge, floored into the cell below)
    if math.dist(pa, pb) >= reach * (1.0 - 1e-9):
        return
    # any hysteresis history: the previous cell is any cell whose extended square holds
    # the point (a cell within w of it), or one far away (then the point's own cell)
    prev_a = cell_of(grid, (pa[0] + ja[0] * w, pa[1] + ja[1] * w))
    prev_b = cell_of(grid, (pb[0] + jb[0] * w, pb[1] + jb[1] * w))
    ca = sticky_cell(grid, prev_a, pa)
    cb = sticky_cell(grid, prev_b, pb)
    assert cb in neighbourhood(ca)


def _delivered(history: list[frozenset[tuple[int, int]]], cell: tuple[int, int], k: int,
               lag: int, lead: int) -> bool:
    """Worst case of the router: a declaration takes the whole latency, an undeclaration
    none, and the message is routed anywhere in [t_k, t_k + latency]: the cell must be
    declared at every tick from k - lag to k + lead."""
    return all(cell in history[j] for j in range(max(0, k - lag), min(len(history), k + lead + 1)))


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), use_reach=st.floats(0.3, 3.0),
       lam_ticks=st.floats(1.0, 4.0), speed=st.floats(0.05, 2.0))
def test_groups_driving_at_each_other_across_cell_edges_are_never_missed(
        seed: int, use_reach: float, lam_ticks: float, speed: float) -> None:
    """Two centres at full speed on random headings that turn now and then, each keyed by
    its own tracker; every ellipse B publishes that A would use within the data-age bound
    while within the use reach must reach A through the subscriptions in force."""
    rng = np.random.default_rng(seed)
    dt = 0.05
    lam = lam_ticks * dt
    closing = closing_m(speed, lam, dt)
    hold = hold_ticks(lam, dt)
    w = 0.5 * speed * hold * dt + 0.01
    grid = AreaGrid((0.0, 0.0), cell_size_m(use_reach + closing, w), w)
    lag, lead = math.ceil(lam / dt - 1e-9), math.floor(lam / dt + 1e-9)
    ticks = 300
    pos = rng.uniform(-2.0, 2.0, size=(2, 2)) * grid.cell_m
    heading = rng.uniform(-math.pi, math.pi, size=2)
    cen = np.zeros((ticks, 2, 2))
    for k in range(ticks):
        towards = math.atan2(*(pos[0] - pos[1])[::-1])
        if rng.random() < 0.1:  # turn: at the other one, or anywhere
            heading = np.array([towards + math.pi, towards]) + rng.normal(0, 0.5, 2)
        pos = pos + speed * dt * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        cen[k] = pos
    rx = AreaTracker(grid, hold)
    history = [rx.update((float(c[0]), float(c[1]))).cells for c in cen[:, 0]]
    cell_b: tuple[int, int] | None = None
    for k in range(ticks):
        cell_b = sticky_cell(grid, cell_b, (float(cen[k, 1, 0]), float(cen[k, 1, 1])))
        uses = range(k + 1, min(ticks, k + 1 + lead))
        needed = any(math.dist(cen[u, 0], cen[k, 1]) <= use_reach for u in uses)
        if needed and k + lead < ticks:
            assert _delivered(history, cell_b, k, lag, lead), (k, cell_b)


# --- the scenario's grid ---------------------------------------------------------------

def test_paper_s2_grid_terms() -> None:
    sc = load_scenario(PAPER_S2)
    bud = area_budget(sc)
    assert bud.latency_s == pytest.approx(0.1)  # 2 control periods at 20 Hz, no latency
    assert bud.hold == 4
    assert bud.closing_m == pytest.approx(bud.speed_m_s * 0.25)
    assert bud.reach_m == pytest.approx(
        bud.own_extent_m + max(bud.row_reach_m, bud.circulation_reach_m) + bud.closing_m)
    assert bud.cell_m == pytest.approx(bud.reach_m + 2 * bud.hysteresis_m)
    grid = area_grid(sc)
    assert grid.origin == (sc.field.x[0], sc.field.y[0])
    # the circulation's own cut (agents/group_nominal.py): range + the group's reach
    assert bud.circulation_reach_m > sc.controller.circulation_range_m


def test_margins_agree_with_the_robots_own() -> None:
    """fleet.scenario.aoi repeats agents/params.py's margins: they must agree."""
    from agents.params import RobotParams

    sc = load_scenario(PAPER_S2)
    bud = area_budget(sc)
    for rid in sc.robot_ids():
        prm = RobotParams.from_scenario(sc, rid)
        assert prm.limits.max_age_s == pytest.approx(data_age_bound_s(sc))
        assert prm.limits.speed_bound_m_s == pytest.approx(bud.speed_m_s)
        assert prm.dt == pytest.approx(bud.period_s)
    # the largest enlargement the rows apply is the one the reach was computed with
    from fleet.scenario.aoi import _row_margin

    worst = max(RobotParams.from_scenario(sc, r).ellipse_margin_m for r in sc.robot_ids())
    lim = RobotParams.from_scenario(sc, sc.robot_ids()[0]).limits
    trust = lim.speed_bound_m_s * max(0.0, lim.max_age_s - lim.expected_ellipse_age_s)
    assert _row_margin(sc, bud.speed_m_s, bud.latency_s) == pytest.approx(worst + trust)


def test_ellipse_sharing_setting_is_validated() -> None:
    assert load_scenario(PAPER_S2).controller.ellipse_sharing == "all"
    assert load_scenario(PAPER_S2, ["controller.profile=paper"]).controller.ellipse_sharing \
        == "all"
    assert load_scenario(PAPER_S2, ["controller.ellipse_sharing=area"]) \
        .controller.ellipse_sharing == "area"
    with pytest.raises(ScenarioError, match=r"controller\.ellipse_sharing"):
        load_scenario(PAPER_S2, ["controller.ellipse_sharing=near"])
    with pytest.raises(ScenarioError, match=r"controller.ellipse_sharing = \"area\": "
                                            r"\"area\" needs controller.u_box"):
        load_scenario(PAPER_S2, ["controller.ellipse_sharing=area", "controller.u_box=false"])
    with pytest.raises(ScenarioError, match="all_pairs"):
        load_scenario(PAPER_S2, ["controller.ellipse_sharing=area",
                                 "controller.inter_group=all_pairs"])
    with pytest.raises(ScenarioError, match=r"gains.group.power >= 1"):
        load_scenario(PAPER_S2, ["controller.ellipse_sharing=area", "gains.group.power=0.5"])


# --- keys ------------------------------------------------------------------------------

def test_cell_keys_match_as_zenoh_matches_them() -> None:
    keys = Keys("run1")
    put = keys.ellipse_cell(-1, 2, "g1")
    assert put == "fleet/run1/ellipse/cell/-1/2/g1"
    assert category_of(keys, put) == Category.ELLIPSE
    assert zenoh.KeyExpr(keys.ellipse_cell_any(-1, 2)).intersects(zenoh.KeyExpr(put))
    assert not zenoh.KeyExpr(keys.ellipse_cell_any(1, 2)).intersects(zenoh.KeyExpr(put))
    assert zenoh.KeyExpr(keys.ellipse_cells_of("g1")).includes(zenoh.KeyExpr(put))
    assert not zenoh.KeyExpr(keys.ellipse_cells_of("g2")).intersects(zenoh.KeyExpr(put))
    assert zenoh.KeyExpr(keys.ellipse_cells()).includes(zenoh.KeyExpr(keys.ellipse_cell_any(3, 4)))


def test_tracker_declares_before_it_drops_and_holds_old_cells() -> None:
    g = AreaGrid((0.0, 0.0), 2.0, 0.1)
    tr = AreaTracker(g, hold=2)
    first = tr.update((1.0, 1.0))
    assert first.cell == (0, 0) and first.unsubscribe == ()
    assert set(first.subscribe) == set(neighbourhood((0, 0))) == first.cells
    moved = tr.update((2.5, 1.0))  # into (1, 0): its new column comes at once
    assert moved.cell == (1, 0)
    assert set(moved.subscribe) == {(2, -1), (2, 0), (2, 1)} and moved.unsubscribe == ()
    assert tr.update((2.5, 1.0)).unsubscribe == ()  # held: 1 tick
    gone = tr.update((2.5, 1.0))  # the old column goes after 2 ticks of hold
    assert set(gone.unsubscribe) == {(-1, -1), (-1, 0), (-1, 1)}
    assert gone.cells == frozenset(neighbourhood((1, 0)))
    with pytest.raises(ValueError, match="hold must be an integer >= 0"):
        AreaTracker(g, hold=-1)


def test_ellipse_needed_while_it_may_be_within_reach() -> None:
    assert ellipse_needed((0.0, 0.0), (2.0, 0.0), 0.0, 2.1, 0.2)
    assert not ellipse_needed((0.0, 0.0), (2.2, 0.0), 0.0, 2.1, 0.2)
    assert ellipse_needed((0.0, 0.0), (2.2, 0.0), 1.0, 2.1, 0.2)  # may have come 0.2 m
    assert not ellipse_needed((0.0, 0.0), (2.31, 0.0), 1.0, 2.1, 0.2)
    with pytest.raises(ValueError, match="age_s must be a finite number >= 0"):
        ellipse_needed((0.0, 0.0), (1.0, 0.0), -1.0, 2.1, 0.2)
    bud = area_budget(load_scenario(PAPER_S2))
    assert bud.use_reach_m == pytest.approx(
        bud.own_extent_m + max(bud.row_reach_m, bud.circulation_reach_m))
