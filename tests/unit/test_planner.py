"""planner/ (issue 20): SE(2) formation planning with known answers, determinism across
processes, the exact clearance against an oracle, and the carrot along a path."""

from __future__ import annotations

import math
import multiprocessing
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import (
    DistanceGrid,
    Footprint,
    PlannerSettings,
    StaticMap,
    carrot,
    densify,
    formation_pose,
    plan_formation,
    reference_point,
    reference_points,
    states_valid,
)
from planner.collide import (
    all_valid,
    ellipse_distance,
    footprint_points,
    interpolate_motion,
    obstacle_distance,
)
from planner.track import arc_lengths, pose_at
from tests.unit import planner_maps as maps

STEP_M = 0.005  # densify step for the checks [m]: finer than the planner's own 0.01


def _dense_valid(world: StaticMap, fp: Footprint, path: np.ndarray) -> np.ndarray:
    """(K,) exact validity of every state of the densely interpolated path."""
    return states_valid(world, fp, densify(path, fp, STEP_M))


# --- clearance ------------------------------------------------------------------------


def test_ellipse_distance_matches_a_dense_boundary_oracle() -> None:
    rng = np.random.default_rng(0)
    e = np.array([0.3, -0.2, 1.4, 0.1, 0.7])
    pts = rng.uniform(-2.0, 2.0, (400, 2))
    t = np.linspace(0.0, 2.0 * np.pi, 400_001)
    cx, cy, a, b, th = e
    bx = cx + a * np.cos(t) * np.cos(th) - b * np.sin(t) * np.sin(th)
    by = cy + a * np.cos(t) * np.sin(th) + b * np.sin(t) * np.cos(th)
    oracle = np.array([np.min(np.hypot(bx - x, by - y)) for x, y in pts])
    d = ellipse_distance(pts, e)
    assert np.max(np.abs(np.abs(d) - oracle)) < 1e-7
    inside = ((np.cos(th) * (pts[:, 0] - cx) + np.sin(th) * (pts[:, 1] - cy)) / a) ** 2 + (
        (-np.sin(th) * (pts[:, 0] - cx) + np.cos(th) * (pts[:, 1] - cy)) / b) ** 2 < 1
    assert np.array_equal(d < 0, inside)


def test_grid_check_is_conservative_and_close_to_exact() -> None:
    w, fp, _, _ = maps.gap_wall()
    grid = DistanceGrid.build(w, h=0.01, cap_m=fp.clearance_m + 0.02)
    rng = np.random.default_rng(1)
    q = np.column_stack((rng.uniform(-2, 2, 20000), rng.uniform(-1, 1, 20000),
                         rng.uniform(-np.pi, np.pi, 20000)))
    exact = states_valid(w, fp, q)
    fast = states_valid(w, fp, q, grid)
    assert not np.any(fast & ~exact)  # never accepts an invalid state
    assert np.mean(fast == exact) > 0.97
    # a state rejected only by the grid has a clearance within h sqrt(2) of the limit
    only = footprint_points(fp, q[exact & ~fast])
    assert len(only) > 0
    worst = obstacle_distance(w, only).min(axis=1)
    assert np.all(worst < fp.clearance_m + 0.01 * math.sqrt(2) + 1e-9)


@pytest.mark.parametrize("make", [maps.gap_wall, maps.u_pocket])
def test_grid_values_are_the_exact_distance_capped(make: Callable[[], maps.Problem]) -> None:
    w, _, _, _ = make()
    grid = DistanceGrid.build(w, h=0.02, cap_m=0.25)
    nx, ny = grid.values.shape
    gx, gy = np.meshgrid(w.field[0] + 0.02 * np.arange(nx), w.field[2] + 0.02 * np.arange(ny),
                         indexing="ij")
    exact = np.minimum(obstacle_distance(w, np.stack((gx, gy), axis=-1)), 0.25)
    assert np.max(np.abs(grid.values - exact)) < 1e-12


def test_fast_motion_check_agrees_with_the_state_check() -> None:
    w, fp, _, _ = maps.gap_wall()
    grid = DistanceGrid.build(w, h=0.01, cap_m=fp.clearance_m + 0.02)
    rng = np.random.default_rng(2)
    seen = set()
    for _ in range(300):
        a = (rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(-4, 4))
        b = np.array(a) + rng.uniform(-0.5, 0.5, 3)
        qs = interpolate_motion(a, b, 0.01, fp.radius_m())
        want = bool(np.all(states_valid(w, fp, qs, grid)))
        assert all_valid(w, fp, qs, grid) == want
        seen.add(want)
    assert seen == {True, False}


def test_reference_point_is_centroid_plus_rotated_offset() -> None:
    fp = maps.line5()
    assert reference_point(fp, (1.0, 2.0, math.pi / 2), 4) == pytest.approx((1.0, 2.8))
    assert reference_point(fp, (1.0, 2.0, 0.0), 0) == pytest.approx((0.2, 2.0))
    assert np.allclose(reference_points(fp, (1.0, 2.0, math.pi / 2))[0], (1.0, 1.2))
    with pytest.raises(ValueError, match="index must be in"):
        reference_point(fp, (0.0, 0.0, 0.0), 5)
    # the pose back from the points: centroid and rotation (least squares)
    pose = np.array([0.3, -1.0, 2.5])
    assert formation_pose(fp, reference_points(fp, pose)) == pytest.approx(pose)
    with pytest.raises(ValueError, match="points must be finite with shape"):
        formation_pose(fp, np.zeros((4, 2)))


def test_bad_inputs_name_the_argument() -> None:
    w, fp, s, g = maps.u_pocket()
    with pytest.raises(ValueError, match="seed"):
        plan_formation(w, fp, s, g, seed=0)
    with pytest.raises(ValueError, match="goal"):
        plan_formation(w, fp, s, (1.0, 2.0), seed=1)
    with pytest.raises(ValueError, match="max_iterations"):
        PlannerSettings(max_iterations=0)
    with pytest.raises(ValueError, match="clearance_m"):
        Footprint(np.zeros((1, 2)), -1.0)
    with pytest.raises(ValueError, match="field"):
        StaticMap(np.zeros((0, 3)), np.zeros((0, 5)), (1.0, 0.0, 0.0, 1.0))


# --- planning with known answers ---------------------------------------------------------


def test_trivial_when_the_straight_motion_is_free() -> None:
    w = StaticMap(np.array([[0.0, 1.5, 0.2]]), np.zeros((0, 5)), (-3.0, 3.0, -2.0, 2.0))
    fp = maps.line5()
    plan = plan_formation(w, fp, (-1.0, 0.0, 0.0), (1.0, 0.0, 7.0), seed=1)
    assert plan.status == "trivial" and plan.iterations == 0
    assert plan.path.shape == (2, 3)
    # theta the short way round: 7 rad is 7 - 2 pi
    assert plan.path[-1, 2] == pytest.approx(7.0 - 2 * math.pi)
    assert plan.length_m == pytest.approx(2.0)


def test_line_of_five_turns_to_pass_the_gap_lengthwise() -> None:
    w, fp, s, g = maps.gap_wall()
    plan = plan_formation(w, fp, s, g, seed=1, max_time_s=60.0)
    assert plan.status == "exact" and not plan.timed_out
    assert np.array_equal(plan.path[0], s)
    assert np.allclose(plan.path[-1, :2], g[:2])
    assert math.remainder(plan.path[-1, 2] - g[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    dense = densify(plan.path, fp, STEP_M)
    assert np.all(states_valid(w, fp, dense))
    assert np.all(np.abs(np.diff(dense[:, 2])) < 0.1)  # unwrapped: no 2 pi jumps
    at_gap = dense[np.argmin(np.abs(dense[:, 1]))]  # the centroid crosses the wall line
    # the line's axis is across the wall (+-90 degrees from its start along the wall)
    off = abs(math.remainder(at_gap[2] - math.pi / 2, math.pi))
    assert off < math.radians(25.0), math.degrees(at_gap[2])
    assert abs(at_gap[0]) < 0.1


def test_u_pocket_is_left_by_its_open_end_and_rounded() -> None:
    w, fp, s, g = maps.u_pocket()
    plan = plan_formation(w, fp, s, g, seed=1, max_time_s=60.0)
    assert plan.status == "exact"
    assert np.all(_dense_valid(w, fp, plan.path))
    dense = densify(plan.path, fp, STEP_M)
    assert dense[:, 0].min() < maps.U_OPEN_X  # it left the pocket through the open end
    assert np.max(np.abs(dense[:, 1])) > 0.6 + 0.08  # and went round an arm
    assert plan.length_m > 2 * (0.1 - maps.U_OPEN_X)


def test_goal_turned_by_exactly_pi_is_reached() -> None:
    # OMPL's SO(2) is [-pi, pi): a goal yaw of +pi was never connected (a regression)
    w, fp, s, g = maps.u_pocket()
    plan = plan_formation(w, fp, s, (g[0], g[1], math.pi), seed=1, max_time_s=60.0)
    assert plan.status == "exact"
    assert math.remainder(plan.path[-1, 2] - math.pi, 2 * math.pi) == pytest.approx(0.0)
    assert np.all(_dense_valid(w, fp, plan.path))


def test_corridor_path_stays_inside_the_corridor() -> None:
    w, fp, s, g = maps.corridor()
    plan = plan_formation(w, fp, s, g, seed=2, max_time_s=60.0)
    assert plan.status == "exact"
    dense = densify(plan.path, fp, STEP_M)
    assert np.all(states_valid(w, fp, dense))
    x0, x1, half = maps.CORRIDOR
    pts = footprint_points(fp, dense).reshape(-1, 2)
    inside = (pts[:, 0] > x0 + 0.1) & (pts[:, 0] < x1 - 0.1)  # clear of the posts' round ends
    assert inside.any()
    # every point that is between the walls keeps its clearance from both
    assert np.all(np.abs(pts[inside, 1]) <= half - fp.clearance_m + 1e-9)
    # one formation wide: the pair is lengthwise while its centroid is in the corridor
    mid = np.abs(dense[:, 0]) < 0.5
    assert mid.any() and np.all(np.abs(np.sin(dense[mid, 2])) < 0.35)


def test_unreachable_goal_fails_without_an_exception() -> None:
    w, fp, s, g = maps.enclosed_goal()
    plan = plan_formation(w, fp, s, g, seed=1, max_time_s=120.0,
                          settings=PlannerSettings(max_iterations=800))
    assert plan.status == "failed" and not plan.timed_out
    assert plan.iterations > 800  # the iteration budget, not the clock, ended it
    assert plan.path.shape == (1, 3)


def test_the_time_safety_net_is_reported_as_timed_out() -> None:
    w, fp, s, g = maps.enclosed_goal()
    plan = plan_formation(w, fp, s, g, seed=1, max_time_s=0.05,
                          settings=PlannerSettings(max_iterations=10**9))
    assert plan.timed_out and plan.status in ("approximate", "failed")
    assert np.array_equal(plan.path[0], s)
    if plan.status == "approximate":
        assert np.all(_dense_valid(w, fp, plan.path))


def test_start_inside_the_clearance_escapes_to_the_nearest_valid_state() -> None:
    # a replan from where the safety filter stopped the group: 5 cm closer to the closed
    # end's posts than the clearance allows
    w, fp, _, g = maps.u_pocket()
    start = np.array([0.6 - 0.08 - 0.15 - 0.12 + 0.05, 0.0, 0.0])
    assert not states_valid(w, fp, start[None, :])[0]
    plan = plan_formation(w, fp, start, g, seed=1, max_time_s=60.0)
    assert plan.status == "exact" and plan.escaped
    assert np.array_equal(plan.path[0], start)
    assert states_valid(w, fp, plan.path[1:2])[0]
    assert 0.0 < np.hypot(*(plan.path[1, :2] - start[:2])) <= 0.3
    assert np.all(_dense_valid(w, fp, plan.path[1:]))
    none = plan_formation(w, fp, start, g, seed=1, settings=PlannerSettings(escape_m=0.0))
    assert none.status == "failed" and not none.escaped


def test_goal_inside_an_obstacle_fails_at_once() -> None:
    w, fp, s, _ = maps.u_pocket()
    plan = plan_formation(w, fp, s, (0.6, 0.0, 0.0), seed=1)
    assert plan.status == "failed" and plan.iterations == 0


_CHILD = """
import sys
sys.path.insert(0, {root!r})
from tests.unit import planner_maps as maps
from planner import plan_formation
if {warm}:
    w, fp, s, g = maps.gap_wall()
    plan_formation(w, fp, s, g, seed=9, max_time_s=60.0)
w, fp, s, g = maps.u_pocket()
p = plan_formation(w, fp, s, g, seed=3, max_time_s=60.0)
print(p.status, p.iterations, p.path.tobytes().hex())
"""


def test_same_inputs_in_fresh_processes_give_bit_identical_paths() -> None:
    root = str(Path(__file__).resolve().parents[2])
    outs = [subprocess.run([sys.executable, "-c", _CHILD.format(root=root, warm=warm)],
                           capture_output=True, text=True, timeout=240, check=True
                           ).stdout.split()
            for warm in (False, False, True)]
    assert outs[0][0] == "exact"
    # two fresh processes, and one that planned something else first: the same bits
    assert outs[0] == outs[1] == outs[2]


def _u_pocket_bytes() -> bytes:
    w, fp, s, g = maps.u_pocket()
    return plan_formation(w, fp, s, g, seed=3, max_time_s=60.0).path.tobytes()


def _child_plan(out: Any) -> None:
    out.put(_u_pocket_bytes())


def test_a_forked_process_plans_the_same_bits_as_its_parent() -> None:
    # robots are forked from a zygote that has imported the planner (and maybe planned)
    mine = _u_pocket_bytes()
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    child = ctx.Process(target=_child_plan, args=(out,))
    child.start()
    theirs = out.get(timeout=240)
    child.join(timeout=60)
    assert child.exitcode == 0
    assert theirs == mine


# --- the carrot ----------------------------------------------------------------------------

L_PATH = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 0.0, math.pi / 2],
                   [2.0, 1.0, math.pi / 2]])


def test_carrot_known_answers_on_an_l_shaped_path() -> None:
    r = 0.5  # the turn on the spot is 0.5 * pi / 2 = 0.785 m long
    cum = arc_lengths(L_PATH, r)
    assert cum == pytest.approx([0.0, 2.0, 2.0 + r * math.pi / 2, 3.0 + r * math.pi / 2])
    c = carrot(L_PATH, (0.5, 0.1), 0.0, 0.0, 0.3, radius_m=r)
    assert c.progress == pytest.approx(0.5)
    assert c.pose == pytest.approx([0.8, 0.0, 0.0])
    assert c.remaining_m == pytest.approx(cum[-1] - 0.5)
    # the projection lies on the turn: half of it done, so the carrot is 0.3 m further
    c = carrot(L_PATH, (2.0, 0.0), math.pi / 4, 1.9, 0.3, radius_m=r)
    assert c.progress == pytest.approx(2.0 + r * math.pi / 4)
    assert c.pose == pytest.approx([2.0, 0.0, math.pi / 4 + 0.3 / r])
    c = carrot(L_PATH, (2.05, 0.5), math.pi / 2, c.progress, 0.3, radius_m=r)
    assert c.pose == pytest.approx([2.0, 0.8, math.pi / 2])
    c = carrot(L_PATH, (2.0, 0.9), math.pi / 2, c.progress, 0.3, radius_m=r)
    assert c.at_end and np.array_equal(c.pose, L_PATH[-1])


def test_carrot_does_not_short_cut_a_path_that_folds_back() -> None:
    fold = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 0.4, 0.0], [0.0, 0.4, 0.0]])
    # the formation is near the start; the return leg is as close, but far along the path
    c = carrot(fold, (0.2, 0.3), 0.0, 0.0, 0.2)
    assert c.progress == pytest.approx(0.2)
    assert c.pose == pytest.approx([0.4, 0.0, 0.0])


def test_carrot_reaches_the_goal_pose_when_followed() -> None:
    progress, pose = 0.0, L_PATH[0].copy()
    for _ in range(200):
        c = carrot(L_PATH, pose[:2], float(pose[2]), progress, 0.2)
        assert c.progress >= progress
        progress = c.progress
        pose = pose + 0.5 * (c.pose - pose)  # a follower that lags its reference
    assert np.allclose(pose, L_PATH[-1], atol=1e-6) and c.at_end


# --- properties -------------------------------------------------------------------------

_SLOW = settings(max_examples=8, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


@_SLOW
@given(seed=st.integers(1, 10_000), gx=st.floats(-1.8, 1.8), gy=st.floats(1.0, 1.5),
       gth=st.floats(-math.pi, math.pi))
def test_every_interpolated_state_of_an_exact_path_is_valid(seed: int, gx: float, gy: float,
                                                            gth: float) -> None:
    w, _, _, _ = maps.u_pocket()
    fp = Footprint(np.array([[0.12, 0.0], [-0.12, 0.0]]), 0.1)
    plan = plan_formation(w, fp, (0.0, 0.0, 0.0), (gx, gy, gth), seed=seed, max_time_s=60.0,
                          settings=PlannerSettings(max_iterations=1500))
    if plan.status in ("exact", "trivial"):
        assert np.all(_dense_valid(w, fp, plan.path))
        assert np.allclose(plan.path[-1, :2], (gx, gy))


@settings(max_examples=60, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-4, 4)),
                    min_size=2, max_size=6),
       walk=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-4, 4)),
                     min_size=1, max_size=15),
       look=st.floats(0.01, 1.0))
def test_carrot_progress_is_monotone_and_bounded(pts: list[tuple[float, float, float]],
                                                 walk: list[tuple[float, float, float]],
                                                 look: float) -> None:
    path = np.array(pts)
    total = arc_lengths(path)[-1]
    progress = 0.0
    for x, y, th in walk:
        c = carrot(path, (x, y), th, progress, look)
        assert progress <= c.progress <= total
        assert c.remaining_m == pytest.approx(total - c.progress)
        assert np.allclose(c.pose, pose_at(path, min(c.progress + look, total)))
        progress = c.progress


def test_obstacle_distance_is_inf_without_obstacles() -> None:
    w = StaticMap(np.zeros((0, 3)), np.zeros((0, 5)), (-1.0, 1.0, -1.0, 1.0))
    assert np.isinf(obstacle_distance(w, np.zeros((3, 2)))).all()
