"""Unit tests of agents.control: kinematics (13), nominal controller (14), ellipse state,
rate estimation, dynamic average consensus and the deadlock nudge."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.consensus import apply_reference_increment, consensus_step, metropolis_weights
from agents.control import (
    DeadlockRule,
    deadlock_nudge,
    nominal_input,
    point_velocity_from_unicycle,
    unicycle_from_point_velocity,
    update_still_timer,
)
from fleet.geometry import lookahead_point, unwrap_angle, wrap_angle
from leader.ellipse import EllipseRateEstimator, ellipse_state

finite = st.floats(-10, 10, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)


def test_lookahead_point_known_answer() -> None:
    pose = np.array([1.0, 2.0, math.pi / 2])
    np.testing.assert_allclose(lookahead_point(pose, 0.06), [1.0, 2.06], atol=1e-15)
    np.testing.assert_array_equal(pose, [1.0, 2.0, math.pi / 2])  # not mutated
    with pytest.raises(ValueError, match="pose"):
        lookahead_point(np.zeros(2), 0.06)


def test_nominal_input_unsaturated_and_saturated() -> None:
    u = nominal_input(np.zeros(2), np.array([0.05, 0.0]), 0.8, 0.1)
    np.testing.assert_allclose(u, [0.04, 0.0])
    u = nominal_input(np.zeros(2), np.array([3.0, 4.0]), 0.8, 0.1)
    assert np.linalg.norm(u) == pytest.approx(0.1)
    np.testing.assert_allclose(u / np.linalg.norm(u), [0.6, 0.8])


@given(p=st.tuples(finite, finite), g=st.tuples(finite, finite), kp=st.floats(0.01, 5))
def test_nominal_input_never_exceeds_limit(
    p: tuple[float, float], g: tuple[float, float], kp: float
) -> None:
    u = nominal_input(np.array(p), np.array(g), kp, 0.1)
    assert np.linalg.norm(u) <= 0.1 * (1 + 1e-12)
    raw = kp * (np.array(g) - np.array(p))
    if np.linalg.norm(raw) > 1e-9:  # direction kept
        assert raw[0] * u[1] - raw[1] * u[0] == pytest.approx(0.0, abs=1e-12)
        assert float(raw @ u) >= 0.0


@given(u=st.tuples(st.floats(-1, 1), st.floats(-1, 1)), phi=angle, l=st.floats(0.01, 0.5))
def test_map_13_round_trip_point_to_unicycle(
    u: tuple[float, float],
    phi: float,
    l: float,  # noqa: E741
) -> None:
    v, w = unicycle_from_point_velocity(np.array(u), phi, l)
    np.testing.assert_allclose(point_velocity_from_unicycle(v, w, phi, l), u, atol=1e-12)


@given(v=st.floats(-1, 1), w=st.floats(-5, 5), phi=angle, l=st.floats(0.01, 0.5))
def test_map_13_round_trip_unicycle_to_point(v: float, w: float, phi: float, l: float) -> None:  # noqa: E741
    u = point_velocity_from_unicycle(v, w, phi, l)
    v2, w2 = unicycle_from_point_velocity(u, phi, l)
    assert v2 == pytest.approx(v, abs=1e-12)
    assert w2 == pytest.approx(w, abs=1e-10)


def test_map_13_known_answer() -> None:
    # heading +y, point velocity +x: pure turning right, omega = -u_x / l
    v, w = unicycle_from_point_velocity(np.array([0.06, 0.0]), math.pi / 2, 0.06)
    assert v == pytest.approx(0.0, abs=1e-15)
    assert w == pytest.approx(-1.0)


def test_ellipse_state_known_answer() -> None:
    c, a, b, th = ellipse_state(np.array([0.0, 0.25]), np.zeros(2), math.pi / 2, 0.6, 0.4)
    np.testing.assert_array_equal(c, [0.0, 0.0])
    assert (a, b) == (0.6, 0.4)
    assert th == pytest.approx(0.0)
    # the formation rotated by -90 degrees: the leader at (0.25, 0)
    _, _, _, th = ellipse_state(np.array([0.25, 0.0]), np.zeros(2), math.pi / 2, 0.6, 0.4)
    assert th == pytest.approx(-math.pi / 2)


@given(prev=angle, new=angle)
def test_unwrap_angle_is_equivalent_and_close(prev: float, new: float) -> None:
    u = unwrap_angle(prev, new)
    assert abs(u - prev) <= math.pi + 1e-12
    assert math.cos(u) == pytest.approx(math.cos(new), abs=1e-9)
    assert math.sin(u) == pytest.approx(math.sin(new), abs=1e-9)
    assert -math.pi < wrap_angle(new) <= math.pi


def test_rate_estimator_zero_until_two_samples_then_exact_for_linear_motion() -> None:
    est = EllipseRateEstimator(window=5)
    v, w = est.update(0.0, np.array([1.0, 2.0]), 3.1)
    np.testing.assert_array_equal(v, [0.0, 0.0])
    assert w == 0.0
    for k in range(1, 8):
        t = 0.05 * k
        # theta crosses +pi and wraps: the estimator must unwrap it
        v, w = est.update(t, np.array([1.0 + 0.1 * t, 2.0 - 0.2 * t]), wrap_angle(3.1 + 0.5 * t))
    np.testing.assert_allclose(v, [0.1, -0.2], atol=1e-9)
    assert w == pytest.approx(0.5, abs=1e-9)
    assert len(est) == 5
    with pytest.raises(ValueError, match="increase"):
        est.update(0.1, np.zeros(2), 0.0)
    est.reset()
    assert est.rates()[1] == 0.0


def test_metropolis_weights() -> None:
    w = metropolis_weights(2, [1, 3])
    np.testing.assert_allclose(w, [1 / 3, 1 / 4])
    with pytest.raises(ValueError):
        metropolis_weights(3, [1, 2])


def _run_consensus(edges: list[tuple[int, int]], refs: np.ndarray, rounds: int) -> np.ndarray:
    n = refs.shape[0]
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for i, j in edges:
        nbrs[i].append(j)
        nbrs[j].append(i)
    deg = [len(x) for x in nbrs]
    x = refs.copy()  # x_i(0) = r_i(0)
    for _ in range(rounds):
        x = np.array(
            [
                consensus_step(
                    x[i],
                    [x[j] for j in nbrs[i]],
                    metropolis_weights(deg[i], [deg[j] for j in nbrs[i]]),
                )
                for i in range(n)
            ]
        )
    return x


def test_consensus_converges_to_average_on_path_graph() -> None:
    refs = np.array([[0.0, 1.0], [2.0, -1.0], [4.0, 3.0], [-2.0, 5.0], [1.0, 1.0]])
    x = _run_consensus([(0, 1), (1, 2), (2, 3), (3, 4)], refs, 300)
    np.testing.assert_allclose(x, np.tile(refs.mean(axis=0), (5, 1)), atol=1e-8)
    # a few rounds are not enough: the test can fail
    x3 = _run_consensus([(0, 1), (1, 2), (2, 3), (3, 4)], refs, 3)
    assert np.max(np.abs(x3 - refs.mean(axis=0))) > 1e-3


def test_dissemination_reference_converges_to_zeta() -> None:
    zeta = np.array([0.3, -1.2, 0.6, 0.4, 0.7])
    n = 6
    refs = np.zeros((n, 5))
    refs[0] = n * zeta  # the leader's reference; 0 elsewhere
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)]
    x = _run_consensus(edges, refs, 200)
    np.testing.assert_allclose(x, np.tile(zeta, (n, 1)), atol=1e-8)


def test_dynamic_consensus_tracks_changing_references() -> None:
    # complete graph of 3 with weights 1/3: reference increment at each tick, then rounds;
    # the sum of estimates stays equal to the sum of references
    rng = np.random.default_rng(1)
    r_old = rng.normal(size=(3, 2))
    x = r_old.copy()
    for _ in range(20):
        r_new = r_old + 0.01 * rng.normal(size=(3, 2))
        x = np.array([apply_reference_increment(x[i], r_new[i], r_old[i]) for i in range(3)])
        for _ in range(5):
            x = np.array(
                [
                    consensus_step(x[i], [x[j] for j in range(3) if j != i], [1 / 3, 1 / 3])
                    for i in range(3)
                ]
            )
        np.testing.assert_allclose(x.sum(axis=0), r_new.sum(axis=0), atol=1e-12)
        r_old = r_new
    np.testing.assert_allclose(x, np.tile(r_old.mean(axis=0), (3, 1)), atol=1e-3)


def test_consensus_step_does_not_mutate() -> None:
    x = np.array([1.0, 2.0])
    nb = [np.array([3.0, 2.0])]
    out = consensus_step(x, nb, [0.5])
    np.testing.assert_array_equal(out, [2.0, 2.0])
    np.testing.assert_array_equal(x, [1.0, 2.0])


def _nudge(speed: float, still: float, goal: tuple[float, float] = (1.0, 0.0)) -> np.ndarray:
    return deadlock_nudge(
        np.zeros(2),
        np.zeros(2),
        np.array(goal),
        speed=speed,
        still_s=still,
        speed_threshold=0.01,
        time_threshold=2.0,
        goal_tolerance=0.05,
        speed_limit=0.1,
    )


def test_deadlock_nudge_turns_right_only_when_stuck() -> None:
    np.testing.assert_array_equal(_nudge(0.005, 1.0), [0.0, 0.0])  # not long enough
    np.testing.assert_array_equal(_nudge(0.05, 3.0), [0.0, 0.0])  # moving
    np.testing.assert_array_equal(_nudge(0.0, 3.0, goal=(0.01, 0.0)), [0.0, 0.0])  # at goal
    u = _nudge(0.0, 3.0)
    np.testing.assert_allclose(u, [0.0, -0.05])  # goal +x: right is -y
    u = deadlock_nudge(
        np.array([0.1, 0.0]),
        np.zeros(2),
        np.array([0.0, 1.0]),
        speed=0.0,
        still_s=3.0,
        speed_threshold=0.01,
        time_threshold=2.0,
        goal_tolerance=0.05,
        speed_limit=0.1,
    )
    assert np.linalg.norm(u) == pytest.approx(0.1)  # re-saturated


def test_update_still_timer() -> None:
    assert update_still_timer(1.0, 0.001, 0.05, 0.01) == pytest.approx(1.05)
    assert update_still_timer(1.0, 0.05, 0.05, 0.01) == 0.0


def test_deadlock_rule_is_the_keyword_form() -> None:
    rule = DeadlockRule(speed_threshold=0.01, time_threshold=2.0, goal_tolerance=0.05,
                        speed_limit=0.1)
    for u0, goal, speed, still in (
        (np.zeros(2), (1.0, 0.0), 0.0, 3.0),
        (np.array([0.1, 0.0]), (0.0, 1.0), 0.0, 3.0),
        (np.array([0.03, -0.02]), (0.4, -0.7), 0.005, 2.5),
        (np.array([0.03, -0.02]), (0.4, -0.7), 0.05, 2.5),
    ):
        a = rule.nudge(u0, np.zeros(2), np.array(goal), speed=speed, still_s=still)
        b = _nudge_kw(u0, goal, speed, still)
        assert a.tobytes() == b.tobytes()  # bit for bit


def _nudge_kw(u0: np.ndarray, goal: tuple[float, float], speed: float, still: float
              ) -> np.ndarray:
    return deadlock_nudge(u0, np.zeros(2), np.array(goal), speed=speed, still_s=still,
                          speed_threshold=0.01, time_threshold=2.0, goal_tolerance=0.05,
                          speed_limit=0.1)


def test_deadlock_rule_does_not_mutate_and_copies() -> None:
    rule = DeadlockRule(0.01, 2.0, 0.05, 0.1)
    u0 = np.array([0.02, 0.0])
    out = rule.nudge(u0, np.zeros(2), np.array([1.0, 0.0]), speed=0.05, still_s=0.0)
    np.testing.assert_array_equal(out, u0)
    out[0] = 9.0
    assert u0[0] == 0.02


@pytest.mark.parametrize(
    ("field", "value"),
    [("speed_threshold", -0.1), ("time_threshold", math.nan), ("goal_tolerance", math.inf),
     ("speed_limit", 0.0), ("gain", math.nan)],
)
def test_deadlock_rule_validation_names_field_and_value(field: str, value: float) -> None:
    kw = {"speed_threshold": 0.01, "time_threshold": 2.0, "goal_tolerance": 0.05,
          "speed_limit": 0.1, "gain": 0.5, field: value}
    with pytest.raises(ValueError, match=field) as err:
        DeadlockRule(**kw)
    assert repr(value) in str(err.value)
