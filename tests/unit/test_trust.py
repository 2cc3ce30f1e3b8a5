"""Unit tests of agents.trust: data-age bookkeeping and the trust/hold policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.trust import (
    POSE,
    DataAges,
    TrustLimits,
    decide,
    default_max_age,
    ellipse_source,
    enlarge_ellipse,
    neighbour_source,
    point_speed_bound,
)
from fleet.geometry import ellipse_h

LIM = TrustLimits(max_age_s=0.1, expected_ellipse_age_s=0.05, speed_bound_m_s=0.2)


def test_default_limit_and_speed_bound_known_answers() -> None:
    assert default_max_age(20.0, 0.0) == pytest.approx(0.1)
    assert default_max_age(10.0, 0.05) == pytest.approx(0.25)
    # TurtleBot3 limits with l = 0.06: hypot(0.22, 0.1704) = 0.27827; the box 0.15 caps it
    assert point_speed_bound(0.22, 2.84, 0.06, None) == pytest.approx(0.278274, abs=1e-6)
    assert point_speed_bound(0.22, 2.84, 0.06, 0.15) == pytest.approx(0.15 * math.sqrt(2))


def test_limits_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="max_age_s"):
        TrustLimits(max_age_s=-1.0, expected_ellipse_age_s=0.0, speed_bound_m_s=0.1)
    with pytest.raises(ValueError, match="speed_bound_m_s"):
        TrustLimits(max_age_s=0.1, expected_ellipse_age_s=0.0, speed_bound_m_s=math.nan)


def test_fresh_data_is_trusted_without_margin() -> None:
    d = decide({POSE: 0.0, neighbour_source("r2"): 0.0, ellipse_source("g2"): 0.05}, LIM)
    assert not d.hold and d.stale == ()
    assert d.ellipse_margin_m == {"g2": 0.0}


def test_limit_is_inclusive_and_stale_sources_are_named() -> None:
    assert not decide({neighbour_source("r2"): 0.1}, LIM).hold
    d = decide({POSE: 0.0, neighbour_source("r2"): 0.15, neighbour_source("r3"): 0.2}, LIM)
    assert d.hold and d.stale == ("neighbour:r2", "neighbour:r3")
    assert decide({POSE: 0.15}, LIM).stale == ("pose",)


def test_aged_ellipse_margin_is_speed_times_excess_age() -> None:
    d = decide({ellipse_source("g2"): 0.1}, LIM)
    assert not d.hold
    assert d.ellipse_margin_m["g2"] == pytest.approx(0.2 * 0.05)
    d = decide({ellipse_source("g2"): 0.3}, LIM)
    assert d.hold and d.stale == ("ellipse:g2",)


def test_data_ages_track_newest_longest_and_holding() -> None:
    ages = DataAges([POSE, neighbour_source("r2")])
    assert ages.ages(0.0) == {POSE: 0.0, "neighbour:r2": 0.0}  # start-up is not a fault
    ages.seen(POSE, 0.05)
    ages.seen(POSE, 0.02)  # older data never rolls the clock back
    ages.seen(neighbour_source("r2"), 0.05)
    assert ages.ages(0.05) == {POSE: 0.0, "neighbour:r2": 0.0}
    # r2 goes silent for 5 s
    for k in range(2, 102):
        now = 0.05 * k
        ages.seen(POSE, now)
        a = ages.ages(now)
        ages.record(a, decide(a, LIM).hold, 0.05)
    assert ages.max_age["neighbour:r2"] == pytest.approx(5.0)
    assert ages.max_age[POSE] == 0.0
    # holding from the tick its age first exceeds 0.1 s (age 0.15 at k = 4) through k = 101
    assert ages.holding_s == pytest.approx(0.05 * 98)
    assert ages.hold_episodes == 1
    # data returns: trusted again at once
    ages.seen(neighbour_source("r2"), 5.1)
    a = ages.ages(5.1)
    assert not decide(a, LIM).hold
    ages.record(a, False, 0.05)
    summary = ages.summary()
    assert summary["hold_episodes"] == 1
    assert summary["max_data_age_s"] == {"neighbour:r2": 5.0, "pose": 0.05}


def test_never_heard_source_becomes_stale() -> None:
    ages = DataAges([ellipse_source("g2")])
    assert not decide(ages.ages(0.1), LIM).hold
    assert decide(ages.ages(0.2), LIM).hold


def test_enlarge_rejects_negative_margin_and_keeps_centre() -> None:
    kappa = 1.0 / (2.0 * math.sqrt(0.24))  # (a + b) / (2 sqrt(a b)) for a = 0.6, b = 0.4
    c, a2, b2, th = enlarge_ellipse((1.0, 2.0), 0.6, 0.4, 0.3, 0.1)
    assert (c, th) == ((1.0, 2.0), 0.3)
    assert (a2, b2) == pytest.approx((0.6 + 0.1 * kappa, 0.4 + 0.1 * kappa))
    assert enlarge_ellipse((1.0, 2.0), 0.6, 0.4, 0.3, 0.0) == ((1.0, 2.0), 0.6, 0.4, 0.3)
    with pytest.raises(ValueError, match="margin_m"):
        enlarge_ellipse((0.0, 0.0), 0.6, 0.4, 0.0, -0.1)


@given(
    a=st.floats(0.1, 2.0), ratio=st.floats(0.1, 1.0), theta=st.floats(-3.2, 3.2),
    r=st.floats(0.0, 1.0), s=st.floats(0.0, 2 * math.pi), phi=st.floats(0.0, 2 * math.pi),
)
def test_enlarged_ellipse_contains_the_parallel_body(
    a: float, ratio: float, theta: float, r: float, s: float, phi: float
) -> None:
    """A point of the ellipse moved by at most r stays inside the ellipse grown by r: the
    soundness of enlarging an aged ellipse by speed bound x age."""
    b = a * ratio
    c, sn = math.cos(theta), math.sin(theta)
    # boundary point at parameter s, then a displacement of length r in direction phi
    u, v = a * math.cos(s), b * math.sin(s)
    x = c * u - sn * v + r * math.cos(phi)
    y = sn * u + c * v + r * math.sin(phi)
    centre, a2, b2, th2 = enlarge_ellipse((0.0, 0.0), a, b, theta, r)
    assert ellipse_h(x - centre[0], y - centre[1], a2, b2, th2) <= 1e-9


def test_inputs_not_mutated() -> None:
    ages_in = {POSE: 0.2, ellipse_source("g2"): 0.3}
    decide(ages_in, LIM)
    assert ages_in == {POSE: 0.2, ellipse_source("g2"): 0.3}
    booked = {POSE: 0.4}
    DataAges([POSE]).record(booked, True, 0.05)
    assert booked == {POSE: 0.4}
    # the caller's shape array reaches the rigidity test without a copy: read-only, any
    # write on the way raises, and it comes back equal
    from agents.trust import rigid_without

    ids = ["r1", "r2", "r3", "r4"]
    shape = np.array([[0.5, -0.25], [0.5, 0.25], [-0.5, 0.25], [-0.5, -0.25]])
    before = shape.copy()
    shape.setflags(write=False)
    k4 = [(a, b) for i, a in enumerate(ids) for b in ids[i + 1:]]
    assert rigid_without(ids, k4, shape, [("r1", "r2")])
    np.testing.assert_array_equal(shape, before)


def test_rigid_without_known_answers() -> None:
    from agents.trust import rigid_without

    ids = ["r1", "r2", "r3", "r4"]
    shape = [[0.5, -0.25], [0.5, 0.25], [-0.5, 0.25], [-0.5, -0.25]]  # paper_s1 rectangle
    k4 = [(a, b) for i, a in enumerate(ids) for b in ids[i + 1:]]
    assert rigid_without(ids, k4, shape, [])
    # K4 minus one edge (2n - 3 = 5 edges left) is still rigid: a link outage is tolerable
    assert rigid_without(ids, k4, shape, [("r2", "r1")])
    # a robot cut off from two neighbours is not
    assert not rigid_without(ids, k4, shape, [("r1", "r2"), ("r1", "r3")])
    # a two-robot group without its only edge is not rigid
    assert not rigid_without(["a", "b"], [("a", "b")], [[0, 0], [0, 0.5]], [("a", "b")])
