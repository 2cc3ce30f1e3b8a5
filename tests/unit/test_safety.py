"""Ground-truth safety metrics with hand-made poses and known answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.safety import FAMILIES, SafetyMonitor
from fleet.errors import ConfigError
from fleet.scenario import Scenario, scenario_from_data

L = 0.06


def _robot(rid: str, px: float, py: float, goal: tuple[float, float]) -> dict[str, Any]:
    return {"id": rid, "start": [px - L, py, 0.0], "goal": list(goal)}


def _two_groups(obstacles: list[dict[str, Any]] | None = None) -> Scenario:
    group = {"edges": "complete", "epsilon": 0.05, "ellipse": {"a": 0.6, "b": 0.4}}
    return scenario_from_data(
        {
            "name": "t",
            "robot": {"lookahead_m": L},
            "obstacles": obstacles or [],
            "groups": [
                {
                    **group,
                    "id": "g1",
                    "leader": "a1",
                    "robots": [
                        _robot("a1", 0.0, 0.25, (0.0, 1.0)),
                        _robot("a2", 0.0, -0.25, (0.0, 0.5)),
                    ],
                },
                {
                    **group,
                    "id": "g2",
                    "leader": "b1",
                    "robots": [
                        _robot("b1", 2.0, 0.25, (2.0, 0.25)),
                        _robot("b2", 2.0, -0.25, (2.0, -0.25)),
                    ],
                },
            ],
        }
    )


def _poses(points: list[tuple[float, float]], phi: float = 0.0) -> np.ndarray:
    """Wheel-centre poses whose look-ahead points are `points` (all headings phi)."""
    p = np.array(points, dtype=float)
    return np.column_stack(
        [p[:, 0] - L * math.cos(phi), p[:, 1] - L * math.sin(phi), np.full(len(p), phi)]
    )


START = [(0.0, 0.25), (0.0, -0.25), (2.0, 0.25), (2.0, -0.25)]


def test_start_shape_known_answers() -> None:
    sc = _two_groups()
    mon = SafetyMonitor(sc)
    s = mon.update(0.0, _poses(START, phi=0.7))  # heading must not matter: look-ahead points
    np.testing.assert_allclose(s.points, START, atol=1e-12)
    np.testing.assert_allclose(s.edge_distance, [0.5, 0.5])
    np.testing.assert_allclose(s.edge_error, [0.0, 0.0], atol=1e-12)
    # h_fmu = 0.55^2 - 0.25 = 0.0525, h_fml = 0.25 - 0.45^2 = 0.0475
    np.testing.assert_allclose(s.h_formation, [0.0475, 0.0475])
    # a1 vs g2: offset (-2, 0.25) from g2's centre, g2's major axis vertical (along robots):
    # (0.25 / 0.6)^2 + (2 / 0.4)^2 - 1
    assert s.h_group[0, 1] == pytest.approx((0.25 / 0.6) ** 2 + 25.0 - 1.0)
    assert math.isnan(s.h_group[0, 0])
    assert s.min_intergroup_distance == pytest.approx(2.0)
    # Default field x [-2.64, 2.64], y [-1.49, 1.49]: b1 is 0.64 m from the right edge.
    np.testing.assert_allclose(s.boundary_margin, [1.24, 1.24, 0.64, 0.64])
    np.testing.assert_allclose(s.goal_error, [0.75, 0.75, 0.0, 0.0], atol=1e-12)
    summ = mon.summary()
    assert set(summ) == {
        "formation_max_abs_error_m",
        "min_h_formation",
        "min_h_obstacle",
        "min_h_group",
        "min_intergroup_distance_m",
        "violations",
        "bodies",
    }
    assert summ["min_h_obstacle"] is None
    assert summ["min_h_formation"] == pytest.approx(0.0475)
    assert summ["violations"] == []


def test_group_ellipse_rotates_with_the_leader() -> None:
    mon = SafetyMonitor(_two_groups())
    # g2 rotated by +90 deg about its centroid (2, 0): major axis now horizontal.
    pts = [(1.3, 0.0), (1.3, -0.5), (1.75, 0.0), (2.25, 0.0)]
    s = mon.evaluate(0.0, _poses(pts))
    assert s.h_group[0, 1] == pytest.approx((0.7 / 0.6) ** 2 - 1.0)
    assert s.h_group[1, 1] == pytest.approx((0.7 / 0.6) ** 2 + (0.5 / 0.4) ** 2 - 1.0)
    assert s.min_intergroup_distance == pytest.approx(0.45)
    assert mon.samples == 0  # evaluate does not record


def test_formation_violation_episodes_are_merged() -> None:
    mon = SafetyMonitor(_two_groups())
    stretch = [0.5, 0.6, 0.62, 0.5, 0.61, 0.5]
    for k, d in enumerate(stretch):
        pts = [(0.0, 0.25), (0.0, 0.25 - d), (2.0, 0.25), (2.0, -0.25)]
        mon.update(0.1 * k, _poses(pts))
    summ = mon.summary()
    assert summ["formation_max_abs_error_m"] == pytest.approx(0.12)
    assert summ["min_h_formation"] == pytest.approx(0.55**2 - 0.62**2)
    v = summ["violations"]
    assert [(e["family"], e["who"]) for e in v] == [("formation", "a1-a2")] * 2
    assert v[0]["start_s"] == pytest.approx(0.1) and v[0]["end_s"] == pytest.approx(0.2)
    assert v[0]["worst"] == pytest.approx(0.55**2 - 0.62**2)
    assert v[1]["start_s"] == pytest.approx(0.4) and v[1]["end_s"] == pytest.approx(0.4)


def test_obstacle_group_and_boundary_violations() -> None:
    sc = _two_groups(
        obstacles=[
            {"shape": "circle", "centre": [1.0, 1.0], "radius": 0.3},
            {"shape": "ellipse", "centre": [-1.5, -1.0], "a": 0.4, "b": 0.2, "theta": 0.0},
        ]
    )
    mon = SafetyMonitor(sc)
    mon.update(0.0, _poses(START))
    # a1 inside the circle (h = 0.1^2 - 0.09), a2 inside the ellipse at (-1.3, -1.0)
    # (h = (0.2/0.4)^2 - 1), g2 out of the field on the right (x = 2.7).
    pts = [(1.1, 1.0), (-1.3, -1.0), (2.7, 0.25), (2.7, -0.25)]
    s = mon.update(0.1, _poses(pts))
    assert s.h_obstacle[0, 0] == pytest.approx(0.01 - 0.09)
    assert s.h_obstacle[1, 1] == pytest.approx(0.25 - 1.0)
    assert s.boundary_margin[2] == pytest.approx(2.64 - 2.7)
    mon.update(0.2, _poses(START))
    fams = {(e["family"], e["who"]) for e in mon.summary()["violations"]}
    assert ("obstacle", "a1/obstacle0") in fams
    assert ("obstacle", "a2/obstacle1") in fams
    assert ("boundary", "b1") in fams and ("boundary", "b2") in fams
    # The group pair is far apart: no group violation. Now bring g2 next to g1.
    pts = [(0.0, 0.25), (0.0, -0.25), (0.3, 0.25), (0.3, -0.25)]
    s = mon.update(0.3, _poses(pts))
    # a1's offset from g2's centre (0.3, 0) is (-0.3, 0.25); major axis vertical.
    assert s.h_group[0, 1] == pytest.approx((0.25 / 0.6) ** 2 + (0.3 / 0.4) ** 2 - 1.0)
    summ = mon.summary()
    assert summ["min_h_group"] == pytest.approx((0.25 / 0.6) ** 2 + (0.3 / 0.4) ** 2 - 1.0)
    assert summ["min_intergroup_distance_m"] == pytest.approx(0.3)
    group_eps = [e for e in summ["violations"] if e["family"] == "group"]
    assert {e["who"] for e in group_eps} == {"a1/g2", "a2/g2", "b1/g1", "b2/g1"}
    assert all(e["start_s"] == e["end_s"] == pytest.approx(0.3) for e in group_eps)


def test_time_series_shapes_and_growth() -> None:
    mon = SafetyMonitor(_two_groups())
    base = _poses(START)
    for k in range(2500):  # beyond the initial chunk: storage must grow
        mon.update(k * 0.01, base)
    ts = mon.time_series()
    assert ts["t"].shape == (2500,)
    assert ts["t"][-1] == pytest.approx(24.99)
    assert ts["edge_distance"].shape == (2500, 2)
    assert ts["edge_names"] == ["a1-a2", "b1-b2"]
    assert set(ts["min_h"]) == set(FAMILIES)
    assert np.isnan(ts["min_h"]["obstacle"]).all()
    assert ts["robot_h"]["group"].shape == (2500, 4)
    np.testing.assert_allclose(ts["robot_h"]["formation"][0], [0.0475] * 4)
    ts["t"][0] = 99.0  # a copy: the monitor is not affected
    assert mon.time_series()["t"][0] == 0.0


def test_single_group_has_no_group_metrics_and_input_is_not_mutated() -> None:
    sc = scenario_from_data(
        {
            "name": "one",
            "groups": [
                {
                    "id": "g",
                    "robots": [_robot("r1", 0, 0, (1, 0)), _robot("r2", 0.5, 0, (1.5, 0))],
                }
            ],
        }
    )
    mon = SafetyMonitor(sc)
    poses = _poses([(0.0, 0.0), (0.5, 0.0)])
    keep = poses.copy()
    s = mon.update(0.0, poses)
    np.testing.assert_array_equal(poses, keep)
    assert s.min_intergroup_distance is None
    summ = mon.summary()
    assert summ["min_h_group"] is None and summ["min_intergroup_distance_m"] is None
    with pytest.raises(ConfigError):
        mon.update(0.1, np.zeros((3, 3)))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    sizes=st.lists(st.integers(1, 7), min_size=1, max_size=4),
    spread=st.floats(0.05, 1.5),
)
def test_batched_updates_record_exactly_what_single_updates_do(
    seed: int, sizes: list[int], spread: float
) -> None:
    """update_many over batches == update per sample: summary, episodes, every series.
    Random poses around the start shape cross formation, group, obstacle and boundary
    limits, so episodes open and close inside and across batches."""
    sc = _two_groups([{"shape": "circle", "centre": [1.0, 0.0], "radius": 0.3},
                      {"shape": "ellipse", "centre": [1.0, 1.0], "a": 0.4, "b": 0.2,
                       "theta": 0.3}])
    rng = np.random.default_rng(seed)
    total = sum(sizes)
    poses = np.repeat(_poses(START)[None], total, axis=0)
    poses[:, :, :2] += rng.normal(0.0, spread, (total, 4, 2))
    poses[:, :, 2] = rng.uniform(-math.pi, math.pi, (total, 4))
    ts = np.arange(total) * 0.01
    one, many = SafetyMonitor(sc), SafetyMonitor(sc)
    for k in range(total):
        last_one = one.update(float(ts[k]), poses[k])
    i = 0
    for n in sizes:
        last_many = many.update_many(ts[i : i + n], poses[i : i + n])
        i += n
    assert one.summary() == many.summary()
    for a, b in [(last_one.h_group, last_many.h_group), (last_one.points, last_many.points)]:
        np.testing.assert_array_equal(a, b)
    assert last_one.min_h == last_many.min_h
    s1, s2 = one.time_series(), many.time_series()
    assert s1.keys() == s2.keys()
    for key in ("t", "edge_distance", "goal_error", "min_intergroup_distance"):
        np.testing.assert_array_equal(s1[key], s2[key])
    for fam in FAMILIES:
        np.testing.assert_array_equal(s1["min_h"][fam], s2["min_h"][fam])
        np.testing.assert_array_equal(s1["robot_h"][fam], s2["robot_h"][fam])


def test_update_many_names_the_expected_shape() -> None:
    mon = SafetyMonitor(_two_groups())
    with pytest.raises(ConfigError, match=r"\(2, 4, 3\) for 2 times"):
        mon.update_many([0.0, 0.1], np.zeros((3, 4, 3)))
    with pytest.raises(ConfigError, match="at least one"):
        mon.update_many([], np.zeros((0, 4, 3)))
