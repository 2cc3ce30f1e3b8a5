"""Priority order of the safety filter's relaxation (issue 11, part 4): when QP (12) is
infeasible the band rows give way first and every collision row (obstacle, group, field)
stays hard; collision rows give way only when they cannot hold together."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.cbf import build_constraints, safe_input
from agents.cbf import qp as cbf_qp
from tests.unit.test_cbf import _exact_qp, _kw

BAND = ("formation_upper", "formation_lower")
COLLISION = ("obstacle", "group", "field")


def _collision_residual(r: Any) -> float:
    """min_i (G_i u - lower_i) over the collision rows of r (inf with none)."""
    G, lower, labels = r.rows
    res = [G[i] @ r.u - lower[i] for i, (fam, _) in enumerate(labels) if fam in COLLISION]
    return min(res, default=np.inf)


def _old_equal_weight(point: np.ndarray, u_hat: np.ndarray, kw: dict[str, Any]) -> np.ndarray:
    """The fallback before prioritisation: every CBF row slacked with one weight."""
    G, lower, labels = build_constraints(point, **kw)
    m = sum(1 for fam, _ in labels if fam != "box")
    g = (list(G[:m, 0]), list(G[:m, 1]), list(lower[:m]))
    s, st_ = cbf_qp._solve_relaxed(g, kw.get("u_box"), (u_hat[0], u_hat[1]), range(m))
    assert st_ == cbf_qp.piqp.PIQP_SOLVED
    return np.array(s.result.x[:2])


def _band_vs_obstacle() -> dict[str, Any]:
    # the formation upper row needs u_x >= ~16 m/s (far outside the band, box 0.15); the
    # obstacle (the point 1 mm inside it) needs u_x <= -3.8e-4
    return _kw(
        neighbours=[(np.array([1.2, 0.0]), 1.0)],
        obstacles=[(np.array([0.3, 0.0]), 0.31)],
        u_box=0.15,
    )


def test_band_gives_way_and_obstacle_row_holds() -> None:
    p, u_hat = np.zeros(2), np.array([0.0, 0.1])
    kw = _band_vs_obstacle()
    old = _old_equal_weight(p, u_hat, kw)
    G, lower, labels = build_constraints(p, **kw)
    ob = labels.index(("obstacle", 0))
    # the equal-weight solve pushed the robot further into the obstacle
    assert G[ob] @ old - lower[ob] < -1e-3
    r = safe_input(p, u_hat, **kw)
    assert r.status == "relaxed"
    assert G[ob] @ r.u - lower[ob] >= -1e-9  # the obstacle row holds
    assert set(r.slack_by_family) == {"formation_upper"}
    assert r.slack_by_family["formation_upper"] == r.slack > 0.0
    # with the obstacle row hard the band takes the least slack: u_x at the obstacle's bound
    assert r.u[0] == np.float64(lower[ob] / G[ob][0]) or abs(G[ob] @ r.u - lower[ob]) < 1e-12
    np.testing.assert_allclose(r.u[1], u_hat[1], atol=1e-9)  # no row involves u_y
    assert np.all(np.abs(r.u) <= 0.15)


def test_only_collision_rows_conflict_moves_out_not_stopped() -> None:
    # point 5 cm beyond the shrunk field edge x <= 0.9 (row: u_x <= -0.125) and 3.75e-2 m^2
    # inside an obstacle on the field side (row: u_x >= 0.075): the two cannot both hold;
    # the formation row (neighbour inside the band) can
    p = np.array([0.95, 0.0])
    kw = _kw(
        neighbours=[(np.array([0.95, 0.5]), 0.5)],
        obstacles=[(np.array([0.6, 0.0]), 0.4)],
        field=(-1.0, 1.0, -1.0, 1.0),
        field_margin=0.1,
        u_box=0.15,
    )
    u_hat = np.array([0.0, 0.1])
    G, lower, labels = build_constraints(p, **kw)
    coll = [i for i, (fam, _) in enumerate(labels) if fam in COLLISION]
    assert _exact_qp(G[coll], lower[coll], u_hat) is None  # collision rows alone infeasible
    r = safe_input(p, u_hat, **kw)
    assert r.status == "relaxed"
    assert {"obstacle", "field"} <= set(r.slack_by_family)
    assert not set(r.slack_by_family) & set(BAND)  # the band row never needed to give way
    assert np.linalg.norm(r.u) > 0.05  # it moves (along the free direction), not frozen
    # collision rows give way as little as they can: no more than under one weight
    old = _old_equal_weight(p, u_hat, kw)
    worst_old = max(lower[i] - G[i] @ old for i in coll)
    assert max(lower[i] - G[i] @ r.u for i in coll) <= worst_old + 1e-9


def test_all_slacked_solves_failing_still_stops(monkeypatch: Any) -> None:
    class _Fail:
        class result:  # noqa: N801 (mimics piqp's attribute)
            class info:  # noqa: N801
                iter = 1

            x = np.zeros(3)

    monkeypatch.setattr(cbf_qp, "_solve_relaxed", lambda *a, **k: (
        _Fail(), cbf_qp.piqp.PIQP_NUMERICS))
    r = safe_input(np.zeros(2), np.array([0.0, 0.1]), **_band_vs_obstacle())
    assert r.status == "stopped" and r.slack_by_family == {}
    np.testing.assert_array_equal(r.u, [0.0, 0.0])


_coord = st.floats(-1.0, 1.0)
_vec2 = st.tuples(_coord, _coord).map(np.array)


@st.composite
def _conflicts(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Scenes biased to infeasibility: h near or below 0 for obstacles, broken bands."""
    p = draw(_vec2)
    neighbours = []
    for _ in range(draw(st.integers(1, 3))):
        q = draw(_vec2)
        dist = float(np.linalg.norm(p - q))
        if dist < 0.2:
            continue
        neighbours.append((q, max(0.1, dist + draw(st.floats(-0.3, 0.3)))))
    obstacles = []
    for _ in range(draw(st.integers(0, 3))):
        c = draw(_vec2)
        dist = float(np.linalg.norm(p - c))
        if dist < 0.05:
            continue
        obstacles.append((c, dist * draw(st.floats(0.9, 1.05))))
    ellipses = []
    for _ in range(draw(st.integers(0, 1))):
        c = draw(_vec2)
        if np.linalg.norm(p - c) < 0.05:
            continue
        ellipses.append((c, draw(st.floats(0.3, 0.8)), draw(st.floats(0.1, 0.4)), draw(_coord)))
    rates = None
    if ellipses and draw(st.booleans()):
        rates = [(draw(_vec2) * 0.2, draw(st.floats(-0.5, 0.5)))]
    kw = _kw(
        neighbours=neighbours, obstacles=obstacles, ellipses=ellipses, ellipse_rates=rates,
        u_box=draw(st.one_of(st.none(), st.floats(0.05, 0.3))),
        field=draw(st.one_of(st.none(), st.just((-1.05, 1.05, -1.05, 1.05)))),
    )
    return p, draw(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)).map(np.array)), kw


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_conflicts())
def test_collision_rows_hold_whenever_they_can(
    prob: tuple[np.ndarray, np.ndarray, dict[str, Any]],
) -> None:
    p, u_hat, kw = prob
    G, lower, labels = build_constraints(p, **kw)
    hard = [i for i, (fam, _) in enumerate(labels) if fam in (*COLLISION, "box")]
    r = safe_input(p, u_hat, **kw)
    if _exact_qp(G[hard], lower[hard], u_hat) is not None:
        assert r.status in ("optimal", "relaxed")
        assert _collision_residual(r) >= -1e-9
        assert not set(r.slack_by_family) & set(COLLISION)
    if r.status == "relaxed":
        viol = {lab[0] for i, lab in enumerate(labels) if lower[i] - G[i] @ r.u > 1e-7}
        assert viol == set(r.slack_by_family)


def test_robot_stats_and_report_count_relaxations_per_family() -> None:
    from agents.robot import Stats
    from analysis.report import _qp
    from fleet.wire.messages import ProcessMetrics

    stats = Stats()
    r = safe_input(np.zeros(2), np.array([0.0, 0.1]), **_band_vs_obstacle())
    stats.account(r)
    stats.account(r)
    assert stats.relaxed == 2 and stats.relaxed_by_family == {"formation_upper": 2}
    assert stats.max_slack_by_family == {"formation_upper": r.slack}
    pm = ProcessMetrics(
        seq=0, stamp=0.0, sender="robot-a1", name="robot-a1", role="robot", pid=1, traffic=[],
        counters={"qp_solves": 2, "qp_relaxed": 2, "qp_relaxed_formation_upper": 2},
        extra={"max_slack": r.slack, "max_slack_by_family": {"formation_upper": r.slack}},
    )
    q = _qp([pm]).model_dump()
    assert list(q)[-2:] == ["relaxed_by_family", "max_slack_by_family"]
    assert q["relaxed_by_family"] == {"formation_upper": 2}
    assert q["max_slack_by_family"] == {"formation_upper": r.slack}


def _pair_pushed(floor: float | None, push_r: float) -> Any:
    """A robot at the origin, its neighbour 0.37 m away on +x (desired 0.4 m, band 0.025 m:
    the lower band row is already broken), an obstacle at (-0.2, 0) of radius push_r that
    the robot is inside of, so that the obstacle's row pushes it towards the neighbour."""
    from agents.cbf import CbfParams, CbfScene, build_rows
    from agents.cbf.qp import solve

    params = CbfParams(0.025, (1000.0, 1000.0, 1000.0, 1000.0), 3, 0.15, None, 0.0, 1.0, floor)
    scene = CbfScene(np.zeros(2), [(np.array([0.37, 0.0]), 0.4)],
                     [(np.array([-0.2, 0.0]), push_r)])
    return solve(build_rows(params, scene), np.zeros(2))


def test_a_relaxed_band_never_takes_neighbours_closer_than_the_floor() -> None:
    # the obstacle's row: 0.4 u_x >= -(0.04 - r^2) (linear recovery, h < 0); the floor's
    # row at ||p - p_j|| = 0.37: -0.74 u_x >= -1000 (0.37^2 - 0.33^2)^3
    limit = 1000.0 * (0.37**2 - 0.33**2) ** 3 / 0.74  # u_x towards the neighbour [m/s]
    mild = _pair_pushed(0.33, 0.215)
    assert limit > (0.215**2 - 0.04) / 0.4  # this push fits above the floor
    assert mild.status == "relaxed"
    assert mild.u[0] == pytest.approx((0.215**2 - 0.04) / 0.4, rel=1e-6)
    assert mild.u[0] == pytest.approx(_pair_pushed(None, 0.215).u[0], abs=1e-9)
    push = (0.25**2 - 0.04) / 0.4
    assert push > limit  # this one does not
    free = _pair_pushed(None, 0.25)
    assert free.u[0] == pytest.approx(push, rel=1e-6)  # the paper's band gives way entirely
    hard = _pair_pushed(0.33, 0.25)
    assert hard.status == "relaxed"
    assert hard.u[0] == pytest.approx(limit, rel=1e-4)  # the obstacle's row gives way
    assert hard.u[0] <= limit + 1e-9


def test_a_band_that_cannot_be_placed_once_collision_gave_way_is_relaxed_not_stopped() -> None:
    # hypothesis's find (test_cbf's enumerator test): the point sits inside an obstacle
    # whose row needs more than the box; once the collision rows take their least slack
    # they leave only the box's corner, where piqp stalled on the band's slacks (max
    # iterations) and the filter answered "stopped", u = 0
    kw = _kw(
        neighbours=[(np.array([0.0, 0.0]), 0.8125), (np.array([1.0, 0.0]), 1.241595508005519),
                    (np.array([0.0, 0.0]), 0.8125)],
        obstacles=[(np.array([0.0, 0.0]), 0.5), (np.array([0.125, -0.5]), 0.5)],
        gamma_formation=1000.0, gamma_obstacle=1000.0, gamma_group=0.1, u_box=0.25,
    )
    p = np.array([0.0, -0.8125])
    r = safe_input(p, np.zeros(2), **kw)
    assert r.status == "relaxed" and r.slack > 0.0
    assert np.all(np.abs(r.u) <= 0.25)
    # the obstacle row inside which the point sits gets as close as the box allows:
    # -0.25 u_x - 0.625 u_y is largest at the corner (-0.25, -0.25)
    np.testing.assert_allclose(r.u, [-0.25, -0.25], atol=1e-6)
