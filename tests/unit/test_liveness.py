"""Issue 11's controller pieces with known answers: the group circulation, the recovery of
h < 0, the shared formation rows, the estimate-error tightening and the paper profile."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.cbf import CbfParams, CbfScene, build_rows
from agents.circulation import (
    Blocker,
    CirculationRule,
    circle_blocker,
    circulation,
    ellipse_blocker,
)
from fleet.scenario.schema import Controller

RULE = CirculationRule.checked(gain=1.0, speed_limit=0.1, range_m=0.5, radius_m=0.5)


def test_circle_blocker_clearance_and_normal() -> None:
    b = circle_blocker(0.0, 0.0, 2.0, 0.0, 0.5, 0.5)
    assert b.clearance == pytest.approx(1.0)
    assert (b.nx, b.ny) == pytest.approx((-1.0, 0.0))


def test_ellipse_blocker_matches_a_circle_when_a_equals_b() -> None:
    e = ellipse_blocker(0.0, 0.0, 2.0, 0.0, 0.5, 0.5, 0.3, 0.5)
    c = circle_blocker(0.0, 0.0, 2.0, 0.0, 0.5, 0.5)
    assert e.clearance == pytest.approx(c.clearance)
    assert (e.nx, e.ny) == pytest.approx((c.nx, c.ny))


def test_ellipse_blocker_normal_is_the_ellipse_normal() -> None:
    # a wall along y (a = 1 on the vertical axis): from a point beside its tip the normal
    # is the gradient of q, not the ray to the centre
    e = ellipse_blocker(0.5, 0.8, 0.0, 0.0, 1.0, 0.1, math.pi / 2, 0.0)
    q_grad = np.array([0.5 / 0.1**2, 0.8 / 1.0**2])
    assert (e.nx, e.ny) == pytest.approx(tuple(q_grad / np.linalg.norm(q_grad)))


def test_head_on_groups_both_turn_to_their_own_left() -> None:
    # west group at (-0.5, 0) heading to (+3, 0); east group at (0.5, 0) heading to (-3, 0);
    # each sees the other as a 0.5 m disc grown by its own 0.5 m radius: clearance 0
    west = circulation(RULE, (-0.5, 0.0), (3.0, 0.0),
                       [circle_blocker(-0.5, 0.0, 0.5, 0.0, 0.5, 0.5)])
    east = circulation(RULE, (0.5, 0.0), (-3.0, 0.0),
                       [circle_blocker(0.5, 0.0, -0.5, 0.0, 0.5, 0.5)])
    assert west[1] > 0.0 and east[1] < 0.0  # west goes up (its left), east down (its left)
    assert west[0] == pytest.approx(0.0) and east[0] == pytest.approx(0.0)
    # full strength at contact
    assert math.hypot(*west) == pytest.approx(0.1)


def test_nothing_behind_or_far_counts() -> None:
    behind = circle_blocker(0.0, 0.0, -1.0, 0.0, 0.3, 0.2)
    far = circle_blocker(0.0, 0.0, 5.0, 0.0, 0.3, 0.2)
    assert circulation(RULE, (0.0, 0.0), (3.0, 0.0), [behind, far]) == (0.0, 0.0)


def test_circulation_vanishes_at_the_goal() -> None:
    b = [Blocker(0.0, -1.0, 0.0)]
    assert circulation(RULE, (0.0, 0.0), (0.0, 0.0), b) == (0.0, 0.0)
    near = circulation(RULE, (0.0, 0.0), (0.25, 0.0), b)
    assert math.hypot(*near) == pytest.approx(0.05)  # fade = 0.25 / radius 0.5


@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(-math.pi, math.pi)), max_size=6),
       st.floats(-3, 3), st.floats(-3, 3))
def test_circulation_is_bounded(objs: list[tuple[float, float]], gx: float, gy: float) -> None:
    blockers = [Blocker(s, math.cos(a), math.sin(a)) for s, a in objs]
    w = circulation(RULE, (0.0, 0.0), (gx, gy), blockers)
    assert math.hypot(*w) <= RULE.gain * RULE.speed_limit + 1e-12


def test_rule_rejects_bad_numbers() -> None:
    with pytest.raises(ValueError, match="range_m must be a finite number > 0, got 0"):
        CirculationRule.checked(1.0, 0.1, 0.0, 0.5)


def test_negative_h_recovers_linearly() -> None:
    # a point inside a circle obstacle by 1 cm: h = 0.49^2 - 0.5^2 < 0
    flat = CbfParams(0.05, (1000.0, 1000.0, 0.1), 3)
    fast = CbfParams(0.05, (1000.0, 1000.0, 0.1), 3, neg_slope=1.0)
    scene = CbfScene((0.49, 0.0), obstacles=[((0.0, 0.0), 0.5)])
    h = 0.49**2 - 0.25
    assert build_rows(flat, scene).lower[0] == pytest.approx(-1000.0 * h**3)
    assert build_rows(fast, scene).lower[0] == pytest.approx(-h)  # -slope * h > -gamma h^3
    # h >= 0: unchanged
    out = CbfScene((0.6, 0.0), obstacles=[((0.0, 0.0), 0.5)])
    assert build_rows(fast, out).lower == build_rows(flat, out).lower


def test_shared_rows_follow_the_neighbour() -> None:
    # a neighbour 1 m away on +x, moving away at 0.1 m/s: the upper row (stay within
    # d + eps) must let us follow: its bound moves by grad_i h . v_j = -2 dx * vx
    prm = CbfParams(0.05, (1000.0, 1000.0, 0.1), 3)
    static = build_rows(prm, CbfScene((0.0, 0.0), neighbours=[((1.0, 0.0), 1.0)]))
    shared = build_rows(prm, CbfScene((0.0, 0.0), neighbours=[((1.0, 0.0), 1.0)],
                                      neighbour_velocities=[(0.1, 0.0)]))
    # grad upper = -2 (p - p_j) = (2, 0); grad lower = (-2, 0)
    assert shared.lower[0] == pytest.approx(static.lower[0] + 0.2)
    assert shared.lower[1] == pytest.approx(static.lower[1] - 0.2)


def test_shared_rows_need_one_velocity_per_neighbour() -> None:
    prm = CbfParams(0.05, (1000.0, 1000.0, 0.1), 3)
    with pytest.raises(ValueError, match="neighbour_velocities has 0 entries"):
        build_rows(prm, CbfScene((0.0, 0.0), neighbours=[((1.0, 0.0), 1.0)],
                                 neighbour_velocities=[]))


def test_paper_profile_fills_only_what_the_file_leaves_open() -> None:
    paper = Controller(profile="paper")
    assert not paper.circulation and not paper.deadlock_resolution
    assert paper.estimate_sigmas == 0.0 and paper.negative_h_slope is None
    assert paper.formation_rows == "static"
    assert Controller(profile="paper", circulation=True).circulation
    project = Controller()
    assert project.circulation and project.estimate_sigmas == 3.0


def test_project_out_removes_the_component_into_a_touching_obstacle() -> None:
    from agents.circulation import project_out

    touching = [Blocker(0.0, -1.0, 0.0)]  # normal -x: the obstacle is on +x, in contact
    assert project_out(RULE, (0.1, 0.05), touching) == pytest.approx((0.0, 0.05))
    # half-way into the range (0.5 m): half of it; moving away: unchanged
    assert project_out(RULE, (0.1, 0.0), [Blocker(0.25, -1.0, 0.0)]) == pytest.approx(
        (0.05, 0.0))
    assert project_out(RULE, (-0.1, 0.0), touching) == (-0.1, 0.0)
    # a post beside the way (strip gate 0) takes nothing, one half across it half
    assert project_out(RULE, (0.1, 0.0), [Blocker(0.0, -1.0, 0.0, 0.0)]) == (0.1, 0.0)
    assert project_out(RULE, (0.1, 0.0), [Blocker(0.0, -1.0, 0.0, 0.5)]) == pytest.approx(
        (0.05, 0.0))


def test_strip_gate_opens_for_a_gap_the_group_fits_through() -> None:
    from agents.circulation import strip_gate

    e = (1.0, 0.0)
    # a post of radius 0.3 centred 0.8 m off the way, group half-width 0.3: 0.2 m to spare
    assert strip_gate((0.0, 0.0), e, 5.0, (2.0, 0.8), 0.3, 0.3) == 0.0
    # a post on the way blocks fully; one behind or past the goal not at all
    assert strip_gate((0.0, 0.0), e, 5.0, (2.0, 0.1), 0.3, 0.3) == 1.0
    assert strip_gate((0.0, 0.0), e, 5.0, (-1.0, 0.0), 0.3, 0.3) == 0.0
    assert strip_gate((0.0, 0.0), e, 1.0, (2.0, 0.0), 0.3, 0.3) == 0.0
    # 5 cm of overlap: half (the ramp is 0.1 m)
    assert strip_gate((0.0, 0.0), e, 5.0, (2.0, 0.55), 0.3, 0.3) == pytest.approx(0.5)


def test_group_reach_is_the_rotated_support_plus_the_body() -> None:
    from agents.circulation import GroupShape

    # a 1.0 x 0.4 m rectangle along x; this robot is the corner (+0.5, +0.2)
    shape = GroupShape(((0.5, 0.2), (0.5, -0.2), (-0.5, -0.2), (-0.5, 0.2)), 0, 0.1)
    # an object on +x (normal -x): the group reaches 0.5 m towards it, plus the body
    assert shape.reach(0.0, -1.0, 0.0) == pytest.approx(0.6)
    assert shape.reach(0.0, 0.0, -1.0) == pytest.approx(0.3)  # object on +y: half-width
    assert shape.reach(math.pi / 2, -1.0, 0.0) == pytest.approx(0.3)  # turned by 90 deg
    # the robot sees the rotation from its own offset
    assert shape.orientation((-0.2, 0.5), (0.0, 0.0)) == pytest.approx(math.pi / 2)
