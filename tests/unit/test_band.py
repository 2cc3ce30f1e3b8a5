"""The band's tightening (fleet.scenario.band) and slow-down rule (agents.control), issue 20
part 4: each term on hand-computable cases, the unicycle point's deviation against a fine
numerical integration of the plant's own unicycle step, and the rule's known answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.control import BandSlowdown
from agents.params import RobotParams
from fleet.geometry import lookahead_point
from fleet.scenario import scenario_from_data
from fleet.scenario.band import (
    class_k_overshoot,
    group_band_bound,
    sampling_curvature,
    unicycle_deviation_bound,
    unicycle_point_deviation,
)
from plant_sim.dynamics import step_unicycle

L, V_MAX, W_MAX, DT = 0.06, 0.22, 2.84, 0.05


def _numeric_deviation(v: float, omega: float, t: float, steps: int = 2000) -> float:
    """|p(t) - p0 - p_dot(0) t| by the plant's exact arc step in `steps` substeps."""
    pose = np.array([[0.3, -0.2, 0.7]])
    p0 = lookahead_point(pose[0], L)
    pd0 = np.array([v * math.cos(0.7) - L * omega * math.sin(0.7),
                    v * math.sin(0.7) + L * omega * math.cos(0.7)])
    worst = 0.0
    for k in range(1, steps + 1):
        pose = step_unicycle(pose, np.array([[v, omega]]), t / steps)
        p = lookahead_point(pose[0], L)
        worst = max(worst, float(np.linalg.norm(p - p0 - pd0 * (k * t / steps))))
    return worst


def test_unicycle_deviation_straight_line_is_zero() -> None:
    assert unicycle_point_deviation(0.2, 0.0, L, DT) == 0.0
    assert _numeric_deviation(0.2, 0.0, DT, 50) == pytest.approx(0.0, abs=1e-12)


def test_unicycle_deviation_quarter_turn_in_place() -> None:
    # v = 0, omega t = pi / 2: the point moves on a circle of radius l a quarter turn;
    # p(t) - p0 = l (-1, 1) (from heading 0), p_dot(0) t = l omega t (0, 1) = l pi/2 (0, 1)
    t = DT
    omega = (math.pi / 2) / t
    want = L * math.hypot(-1.0, 1.0 - math.pi / 2)
    assert unicycle_point_deviation(0.0, omega, L, t) == pytest.approx(want, rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-V_MAX, V_MAX), st.floats(-W_MAX, W_MAX))
def test_unicycle_deviation_matches_integration_and_stays_under_the_bound(
        v: float, omega: float) -> None:
    exact = unicycle_point_deviation(v, omega, L, DT)
    numeric = _numeric_deviation(v, omega, DT, 200)
    # the deviation grows monotonically over one period at these turn rates, so the largest
    # over the substeps is the one at t = dt
    # abs: the closed form cancels for tiny turns (hypothesis: v = 0.125, omega = 1.19e-7
    # gives 0.0 against 1.9e-11 m integrated), far below anything the band bound uses
    assert numeric == pytest.approx(exact, rel=1e-6, abs=1e-10)
    s = math.hypot(v, L * omega)
    assert exact <= unicycle_deviation_bound(s, W_MAX, DT) + 1e-15


def test_unicycle_bound_known_value() -> None:
    # s omega_max dt^2 / 2 = 0.2 * 2.84 * 0.0025 / 2
    assert unicycle_deviation_bound(0.2, 2.84, 0.05) == pytest.approx(7.1e-4)


def test_sampling_curvature_known_value_and_exact_case() -> None:
    # relative speed 0.4 m/s across an edge of 0.5 m for 0.05 s
    assert sampling_curvature(0.4, 0.05, 0.5) == pytest.approx(0.4**2 * 0.05**2 / 1.0)
    # the bound holds for the exact rise of |r + w t| with w perpendicular to r
    exact = math.hypot(0.5, 0.4 * 0.05) - 0.5
    assert exact <= sampling_curvature(0.4, 0.05, 0.5)


def test_class_k_overshoot_known_answers() -> None:
    # paper gains: 1000 h^3 dt <= h for h <= 1 / sqrt(1000 x 0.05) = 0.141: nothing overshoots
    assert class_k_overshoot(1000.0, 3.0, 0.05, 0.1, 10.0) == 0.0
    # linear beta: gamma h dt - h = (100 x 0.05 - 1) h, largest at h_max (rate no limit)
    assert class_k_overshoot(100.0, 1.0, 0.05, 0.2, 1e9) == pytest.approx(4.0 * 0.2)
    # capped by the motion: min(100 h, 2) dt - h is largest at the switch h = 0.02
    assert class_k_overshoot(100.0, 1.0, 0.05, 0.2, 2.0) == pytest.approx(2.0 * 0.05 - 0.02)


def _scenario(**over: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "band", "noise": {"position_std_m": 0.002, "heading_std_rad": 0.005},
        "groups": [{"id": "g", "epsilon": 0.05, "goal": {"centre": [1.0, 1.0]}, "robots": [
            {"id": "a", "start": [0.0, 0.0, 0.0]}, {"id": "b", "start": [0.5, 0.0, 0.0]}]}],
    }
    for k, v in over.items():
        data[k] = {**data.get(k, {}), **v}
    return data


def test_band_bound_terms_by_hand() -> None:
    sc = scenario_from_data(_scenario(noise={"latency_s": 0.1}))
    b = group_band_bound(sc, sc.groups[0])
    s = 0.15 * math.sqrt(2.0)  # the box bounds the point speed below hypot(0.22, 0.06 x 2.84)
    assert b.noise == pytest.approx(2 * 3 * (0.002 + 0.06 * 0.005))
    assert b.latency == pytest.approx(2 * 0.1 * s)
    assert b.period == pytest.approx(2 * s * 0.05)  # shared rows (the default)
    assert b.unicycle == pytest.approx(s * 2.84 * 0.05**2)
    assert b.sampling == pytest.approx((2 * s) ** 2 * 0.05**2 / (2 * 0.45))
    assert b.total == pytest.approx(b.noise + b.latency + b.period + b.unicycle + b.sampling)
    static = scenario_from_data(_scenario(controller={"formation_rows": "static"}))
    assert group_band_bound(static, static.groups[0]).period == pytest.approx(s * 0.05)


def test_a_noiseless_camera_is_tightened_no_less_than_its_noise_free_terms() -> None:
    eps = {}
    for std in (0.0, 0.0001, 0.002, 0.01):
        sc = scenario_from_data(_scenario(noise={"position_std_m": std}))
        eps[std] = RobotParams.from_scenario(sc, "a").cbf.epsilon
    tight = {k: 0.05 - v for k, v in eps.items()}
    assert tight[0.0] > 0.02  # not just the noise: one period of motion at least
    assert tight[0.0] <= tight[0.0001] <= tight[0.002] <= tight[0.01] == pytest.approx(0.025)


def test_noise_mode_and_paper_profile_keep_the_old_tightening() -> None:
    sc = scenario_from_data(_scenario(controller={"band_tightening": "noise"}))
    assert RobotParams.from_scenario(sc, "a").cbf.epsilon == pytest.approx(
        0.05 - 2 * sc.estimate_error_m())
    paper = scenario_from_data(_scenario(controller={"profile": "paper"}))
    prm = RobotParams.from_scenario(paper, "a")
    assert prm.cbf.epsilon == 0.05 and prm.band_slowdown is None


def test_capped_tightening_warns_with_the_terms(caplog: pytest.LogCaptureFixture) -> None:
    sc = scenario_from_data(_scenario())
    with caplog.at_level("WARNING"):
        RobotParams.from_scenario(sc, "a")
    assert "capped at epsilon / 2" in caplog.text and "period 21.2" in caplog.text


def test_band_slowdown_known_answers() -> None:
    rule = BandSlowdown(0.02, free=0.5)
    p = np.zeros(2)
    # edge of 0.5 m at 0.505: uses 0.25 of the band: full speed
    assert rule.used(p, [(np.array([0.505, 0.0]), 0.5)]) == pytest.approx(0.25)
    assert rule.scale(0.25) == 1.0
    # three quarters used: halfway from 1 to the floor 0.25
    assert rule.scale(0.75) == pytest.approx(0.625)
    assert rule.scale(1.0) == pytest.approx(0.25)
    # broken (on the estimate): hold
    assert rule.scale(1.01) == 0.0
    assert BandSlowdown(0.02).scale(0.85) == 1.0  # the default: full speed up to 0.9
    # the worst edge counts; the nominal input scales and is not mutated
    nb = [(np.array([0.5, 0.0]), 0.5), (np.array([0.0, 0.315]), 0.3)]
    u = np.array([0.1, 0.0])
    out = rule.apply(u, p, nb)
    assert out == pytest.approx(u * rule.scale(0.75)) and u[0] == 0.1
    assert rule.apply(u, p, []) == pytest.approx(u)


@pytest.mark.parametrize(("kw", "name"), [({"epsilon": 0.0}, "epsilon"),
                                          ({"epsilon": 0.02, "free": 1.0}, "free"),
                                          ({"epsilon": 0.02, "floor": 0.0}, "floor")])
def test_band_slowdown_rejects_bad_settings(kw: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        BandSlowdown(**kw)


def _plan(sc_data: dict[str, Any], neighbour_x: float) -> Any:
    from agents.cbf import QPWorkspace
    from agents.robot import Motion, TickInputs, plan_tick

    prm = RobotParams.from_scenario(scenario_from_data(sc_data), "a")
    p = lookahead_point(prm.start, prm.lookahead_m)
    nb = [(np.array([p[0] + neighbour_x, p[1]]), 0.5)]
    inputs = TickInputs(point=p, phi=0.0, hold=False, neighbours=nb, ellipses=[], rates=[])
    return prm, plan_tick(prm, inputs, Motion(), QPWorkspace())


def test_plan_tick_slows_the_nominal_input_on_a_strained_band() -> None:
    data = _scenario(controller={"circulation": False, "deadlock_resolution": False})
    prm, calm = _plan(data, 0.5)  # the edge at its desired length: full nominal speed
    assert prm.band_slowdown is not None
    eps = prm.cbf.epsilon
    # 95 % of the band used: halfway from free = 0.9 to the edge, scale (1 + 0.25) / 2
    _, strained = _plan(data, 0.5 + 0.95 * eps)
    _, broken = _plan(data, 0.5 + 1.2 * eps)  # beyond the tightened band: hold
    n0 = np.linalg.norm(calm.u_nominal)
    assert n0 > 0.05
    assert np.linalg.norm(strained.u_nominal) == pytest.approx(0.625 * n0, rel=1e-9)
    assert np.linalg.norm(broken.u_nominal) == 0.0
    off = _scenario(controller={"circulation": False, "deadlock_resolution": False,
                                "band_slowdown": False})
    _, free = _plan(off, 0.5 + 1.2 * eps)
    assert np.linalg.norm(free.u_nominal) == pytest.approx(n0)
