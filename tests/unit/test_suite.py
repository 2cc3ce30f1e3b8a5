"""The scenario suite's pieces that need no fleet: deadlock episodes and arrivals found on a
ground-truth trajectory, the per-run and per-row figures, the corner-swapping grid, the
suite's own option checks and the shipped suite folder."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.suite_report import (
    StallRule,
    aggregate,
    boundary_margin,
    group_motion,
    markdown,
    table,
)
from fleet.errors import ConfigError
from fleet.scenario import Scenario, load_scenario, scenario_from_data
from fleet.scenario.generate import generate_grid_scenario
from orchestration.suite import SuiteConfig, _check, parse_rules, what_it_tests

ROOT = Path(__file__).resolve().parents[2]
DT = 0.05  # camera period [s]: one Truth per image at 20 Hz


def _pair() -> Scenario:
    """One 2-robot group, look-ahead points (0, +-0.25), goal centre (2, 0)."""
    return scenario_from_data({
        "name": "pair", "duration_s": 60.0,
        "field": {"x": [-3.0, 3.0], "y": [-2.0, 2.0]},
        "groups": [{"id": "g", "edges": "complete", "goal": {"centre": [2.0, 0.0]},
                    "robots": [{"id": "a", "start": [-0.06, 0.25, 0.0]},
                               {"id": "b", "start": [-0.06, -0.25, 0.0]}]}],
    })


def _poses(centre_x: np.ndarray) -> np.ndarray:
    """(T, 2, 3) wheel-centre poses of the pair with its look-ahead centroid at centre_x."""
    t_n = len(centre_x)
    out = np.zeros((t_n, 2, 3))
    out[:, :, 0] = centre_x[:, None] - 0.06
    out[:, 0, 1], out[:, 1, 1] = 0.25, -0.25
    return out


def _drive(*legs: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Legs of (duration [s], speed [m/s]) from x = 0: t (T,), poses (T, 2, 3)."""
    xs = [0.0]
    for dur, v in legs:
        for _ in range(round(dur / DT)):
            xs.append(min(xs[-1] + v * DT, 2.0))
    x = np.array(xs)
    return np.arange(len(x)) * DT, _poses(x)


def test_a_stop_that_ends_is_one_resolved_episode() -> None:
    t, poses = _drive((5.0, 0.1), (8.0, 0.0), (20.0, 0.1))
    m = group_motion(_pair(), t, poses)["g"]
    assert len(m["deadlocks"]) == 1
    d = m["deadlocks"][0]
    assert d["ended"] == "resolved"
    assert d["start_s"] == pytest.approx(5.0, abs=0.2)
    assert d["end_s"] == pytest.approx(13.0, abs=0.2)
    assert d["centre"] == pytest.approx([0.5, 0.0], abs=0.01)
    # within the 0.05 m tolerance of x = 2 after 1.95 m of driving at 0.1 m/s, plus the stop
    assert m["arrival_s"] == pytest.approx(19.5 + 8.0, abs=0.1)


def test_a_stop_until_the_end_is_stuck_and_never_arrives() -> None:
    t, poses = _drive((5.0, 0.1), (30.0, 0.0))
    m = group_motion(_pair(), t, poses)["g"]
    assert [d["ended"] for d in m["deadlocks"]] == ["stuck at end"]
    assert m["arrival_s"] is None


def test_short_stops_slow_motion_and_waiting_at_the_goal_are_no_deadlock() -> None:
    # a 3 s pause (< 5 s), then 1 cm/s (above the 5 mm/s threshold), then rest at the goal
    t, poses = _drive((5.0, 0.1), (3.0, 0.0), (40.0, 0.01), (15.0, 0.1), (30.0, 0.0))
    m = group_motion(_pair(), t, poses)["g"]
    assert m["deadlocks"] == []
    assert m["arrival_s"] is not None


def test_jitter_without_progress_is_still() -> None:
    """Noise-sized back-and-forth motion (1 mm per sample) nets no displacement: still."""
    t, poses = _drive((5.0, 0.1), (10.0, 0.0))
    rng = np.random.default_rng(0)
    noisy = poses.copy()
    noisy[:, :, :2] += rng.normal(0.0, 0.001, size=noisy[:, :, :2].shape)
    assert len(group_motion(_pair(), t, noisy)["g"]["deadlocks"]) == 1


@settings(max_examples=30, deadline=None)
@given(stop=st.floats(0.5, 20.0), start=st.floats(1.0, 10.0))
def test_an_episode_is_reported_iff_the_stop_lasts_min_duration(stop: float,
                                                                start: float) -> None:
    t, poses = _drive((start, 0.1), (stop, 0.0), (30.0, 0.1))
    before = poses.copy()
    eps = group_motion(_pair(), t, poses)["g"]["deadlocks"]
    assert np.array_equal(poses, before)  # the caller's array is not touched
    if stop >= 5.0 + 0.2:
        assert len(eps) == 1 and eps[0]["ended"] == "resolved"
        assert eps[0]["duration_s"] == pytest.approx(stop, abs=0.25)
    elif stop < 5.0 - 0.2:
        assert eps == []


def test_empty_trajectory_has_no_episodes() -> None:
    m = group_motion(_pair(), np.zeros(0), np.zeros((0, 0, 3)))
    assert m == {"g": {"arrival_s": None, "deadlocks": []}}
    assert boundary_margin(_pair(), np.zeros((0, 0, 3))) is None


def test_boundary_margin_is_the_closest_look_ahead_point_to_an_edge() -> None:
    _t, poses = _drive((10.0, 0.1))
    # look-ahead x ends at 1.0; y = +-0.25 of a 2 m half-height: 1.75 m to the top/bottom
    assert boundary_margin(_pair(), poses) == pytest.approx(1.75)


@pytest.mark.parametrize(("field", "value"), [("speed_m_s", 0.0), ("window_s", -1.0),
                                              ("min_duration_s", float("nan"))])
def test_stall_rule_rejects_bad_settings_naming_them(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"StallRule.{field} = "):
        StallRule(**{field: value})


def _entry(success: bool, **kw: Any) -> dict[str, Any]:
    e: dict[str, Any] = {
        "success": success, "goal_reached": success, "time_to_goal_s": 50.0 if success else None,
        "min_h": {"formation": 0.01, "obstacle": 0.2, "group": 0.3, "boundary": 0.5},
        "violations": {"formation": 0, "obstacle": 0, "group": 0, "boundary": 0},
        "band_error_m": -0.01, "qp": {"relaxed": 2, "stopped": 1}, "deadlocks": [],
    }
    e.update(kw)
    return e


def test_aggregate_takes_the_worst_and_counts_episodes_by_ending() -> None:
    runs = [
        _entry(True),
        _entry(False, min_h={"formation": -0.02, "obstacle": 0.1, "group": None,
                             "boundary": 0.4}, band_error_m=0.013,
               violations={"formation": 2, "obstacle": 0, "group": 0, "boundary": 0},
               deadlocks=[{"ended": "resolved"}, {"ended": "stuck at end"}]),
        {"error": "no report.json (exit code 5)"},
    ]
    row = aggregate(runs)
    assert row["runs"] == 3 and row["successes"] == 1 and row["goal_reached"] == 1
    assert row["time_to_goal_s"] == 50.0
    assert row["min_h"] == {"formation": -0.02, "obstacle": 0.1, "group": 0.3, "boundary": 0.4}
    assert row["band_error_m"] == 0.013 and row["band_broken_runs"] == 1
    assert row["violations"]["formation"] == 2
    assert (row["relaxed"], row["stopped"]) == (4, 2)
    assert (row["deadlocks"], row["deadlocks_resolved"], row["deadlocks_stuck"]) == (2, 1, 1)
    assert row["errors"] == ["no report.json (exit code 5)"]


def test_markdown_names_every_scenario_and_the_verdict() -> None:
    row = {"scenario": "s", "rule": "moving", **aggregate([_entry(True)])}
    md = markdown({"directory": "d", "seeds": [1], "rules": ["moving"], "overrides": [],
                   "wall_time_s": 60.0, "rows": [row], "runs": [],
                   "scenarios": [{"name": "s", "groups": 1, "robots": 2, "obstacles": 0,
                                  "duration_s": 60.0, "tests": "what s tests"}]}, [])
    assert "1 of 1 runs succeed" in md and "what s tests" in md and "| s | moving | 1/1 |" in md


@pytest.mark.parametrize(("c", "n"), [(4, 3), (4, 4), (9, 2), (6, 3)])
def test_corner_swap_sends_each_group_through_the_grid_centre(c: int, n: int) -> None:
    data = generate_grid_scenario(c, n, seed=2, swap="corners")
    before = copy.deepcopy(data)
    s = scenario_from_data(data)
    assert data == before
    for g in s.groups:
        start = np.mean([s.lookahead_point(r.start) for r in g.robots], axis=0)
        goal = np.mean([r.goal for r in g.robots if r.goal is not None], axis=0)
        mirrored = np.linalg.norm(goal + start) < 0.1  # mirrored through the centre (0, 0)
        in_place = np.linalg.norm(goal - start) < 0.1 and g.goal is not None \
            and g.goal.rotation_deg == 180.0
        assert mirrored or in_place


def test_corner_swap_rejects_an_unknown_mode() -> None:
    with pytest.raises(ValueError, match="swap = 'diagonal'"):
        generate_grid_scenario(4, 3, swap="diagonal")  # type: ignore[arg-type]


def test_rules_and_suite_options_are_checked() -> None:
    assert parse_rules("moving, paper") == ("moving", "paper")
    with pytest.raises(ConfigError, match="--rules = 'moving,static'"):
        parse_rules("moving,static")
    with pytest.raises(ConfigError, match="--seeds = 0"):
        _check(SuiteConfig(seeds=0))
    with pytest.raises(ConfigError, match="--jobs = 0"):
        _check(SuiteConfig(jobs=0))
    with pytest.raises(ConfigError, match="--set seed=3: seed is set by the suite"):
        _check(SuiteConfig(overrides=("seed=3",)))


SUITE = sorted((ROOT / "scenarios" / "suite").glob("*.toml"))


def test_the_suite_has_at_least_20_scenarios() -> None:
    assert len(SUITE) >= 20


@pytest.mark.parametrize("path", SUITE, ids=lambda p: p.stem)
def test_suite_scenario_validates_and_says_what_it_tests(path: Path) -> None:
    s = load_scenario(str(path))
    assert len(what_it_tests(str(path))) > 60
    assert s.duration_s >= 120.0
    # bodies (radius 0.105 m around the wheel centres) apart at the start
    w = np.array([r.start[:2] for g in s.groups for r in g.robots])
    d = np.linalg.norm(w[:, None] - w[None], axis=2) + np.eye(len(w)) * 1e9
    assert d.min() > 2 * s.robot.radius_m
    # time for every group's trip twice at the speed limit (the straight line: a lower
    # bound of any path's length)
    for g in s.groups:
        a = np.array([r.start[:2] for r in g.robots]).mean(axis=0)
        b = np.array([r.goal for r in g.robots]).mean(axis=0)
        assert s.duration_s >= 2.0 * float(np.linalg.norm(b - a)) / s.controller.speed_limit


def test_formation_folds_finds_a_reflected_triangle() -> None:
    from analysis.suite_report import formation_folds
    from fleet.scenario import Scenario

    sc = Scenario.model_validate({
        "name": "tri", "duration_s": 10.0,
        "groups": [{"id": "g", "robots": [
            {"id": "a", "start": [0.0, 0.0, 0.0]}, {"id": "b", "start": [1.0, 0.0, 0.0]},
            {"id": "c", "start": [0.5, 0.8, 0.0]}], "edges": "complete",
            "goal": {"centre": [0.5, 0.3]}}]})
    from fleet.scenario.resolve import resolve
    sc = resolve(sc)
    t = np.array([0.0, 1.0, 2.0])
    start = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.8, 0.0]])
    mirror = start * np.array([1.0, -1.0, 1.0])  # c below the a-b line: reflected
    poses = np.stack([start, start, mirror])
    folds = formation_folds(sc, t, poses)
    assert folds == [{"group": "g", "triangle": ["a", "b", "c"], "start_s": 2.0,
                      "end_s": 2.0}]
    assert formation_folds(sc, t, np.stack([start, start, start])) == []


def test_resume_keeps_only_complete_runs(tmp_path: Path) -> None:
    import json as _json

    from orchestration.suite import Job, finished

    job = Job("s", "s.toml", "moving", 1, tmp_path)
    assert finished(job) is None  # nothing there
    (tmp_path / "report.json").write_text(_json.dumps(
        {"exit": {"code": 3, "meaning": "safety violation"}, "recording": {"complete": True}}))
    assert finished(job) is None  # no recording
    (tmp_path / "run.mcap").write_bytes(b"x")
    assert finished(job) == 3
    (tmp_path / "report.json").write_text(_json.dumps(
        {"exit": {"code": 0}, "recording": {"complete": False}}))
    assert finished(job) is None  # an incomplete recording is run again


def test_body_penetration_is_the_worst_over_seeds_and_names_the_verdict() -> None:
    clear = {"body_obstacle": 0.0, "body_boundary": 0.0, "body_intergroup": 0.0,
             "body_intragroup": 0.0}
    runs = [
        _entry(True, body_penetration_m=clear),
        _entry(False, body_penetration_m={**clear, "body_obstacle": 0.025},
               violations={"formation": 0, "obstacle": 0, "group": 0, "boundary": 0,
                           "body_obstacle": 1}),
    ]
    row = {"scenario": "wall", "rule": "moving", **aggregate(runs)}
    assert row["body_penetration_m"]["body_obstacle"] == 0.025
    assert row["violations"]["body_obstacle"] == 1
    line = next(x for x in table({"rows": [row]}) if x.startswith("| wall "))
    assert "| 0.025 / 0.000 / 0.000 / 0.000 |" in line
    assert line.endswith("| body obstacle violated, no goal |")  # (the second seed: no goal)


def test_moving_again_without_getting_closer_is_no_progress() -> None:
    """Two groups jostling in a corridor: the pair stops at x = 0.5, then rocks 0.2 m back
    and forth for 80 s (it moves, so the episode ends) but never gets closer to x = 2."""
    legs: list[tuple[float, float]] = [(5.0, 0.1), (8.0, 0.0)]
    legs += [(2.0, -0.1), (2.0, 0.1)] * 20
    t, poses = _drive(*legs)
    d = group_motion(_pair(), t, poses)["g"]["deadlocks"][0]
    assert d["ended"] == "no progress"
    assert d["progress_m"] == pytest.approx(0.0, abs=0.01)


def test_backing_out_then_driving_on_within_the_window_is_resolved() -> None:
    """Backing 0.5 m out (farther from the goal) and then driving on: the centroid comes
    0.25 m closer than where it stopped within 60 s, so the stall was resolved."""
    t, poses = _drive((5.0, 0.1), (8.0, 0.0), (5.0, -0.1), (20.0, 0.0), (15.0, 0.1))
    eps = group_motion(_pair(), t, poses)["g"]["deadlocks"]
    assert eps[0]["ended"] == "resolved" and eps[0]["progress_m"] >= 0.25
    # the same, but the group waits 60 s before driving on: the first stop made no progress
    # within the window (the second one, the long wait, is then resolved by the drive)
    t, poses = _drive((5.0, 0.1), (8.0, 0.0), (5.0, -0.1), (60.0, 0.0), (25.0, 0.1))
    eps = group_motion(_pair(), t, poses)["g"]["deadlocks"]
    assert [e["ended"] for e in eps] == ["no progress", "resolved"]


def test_a_stall_next_to_the_goal_resolves_by_arriving() -> None:
    """Stopped 0.15 m short of the goal (a 0.25 m gain is impossible): arriving counts."""
    t, poses = _drive((18.5, 0.1), (8.0, 0.0), (10.0, 0.1))
    eps = group_motion(_pair(), t, poses)["g"]["deadlocks"]
    assert [e["ended"] for e in eps] == ["resolved"]


def test_failure_kinds_name_what_went_wrong() -> None:
    from analysis.suite_report import failure_kinds

    ok = _entry(True)
    assert failure_kinds(ok) == []
    stalled = _entry(False, goal_reached=False,
                     deadlocks=[{"ended": "resolved"}, {"ended": "no progress"}])
    assert failure_kinds(stalled) == ["stall"]
    slow = _entry(False, goal_reached=False, deadlocks=[{"ended": "resolved"}])
    assert failure_kinds(slow) == ["timeout"]
    broken = _entry(False, goal_reached=True, time_to_goal_s=60.0, band_error_m=0.004,
                    violations={"formation": 0, "obstacle": 1, "group": 2, "boundary": 0})
    assert failure_kinds(broken) == ["band", "obstacle", "group"]
    row = aggregate([ok, stalled, slow, broken])
    assert row["failure_kinds"] == {"stall": 1, "band": 1, "obstacle": 1, "boundary": 0,
                                    "group": 1, "timeout": 1, "process": 0}
    assert row["deadlocks_no_progress"] == 1 and row["deadlocks_stuck"] == 0
