"""The paper's two experiments and the six-robot consensus scenario, end to end: real
processes, real Zenoh sessions on loopback, safety measured on the plant's ground truth."""

from __future__ import annotations

import pytest

from tests.e2e.conftest import SCENARIOS, differences, strip_wall_clock

pytestmark = pytest.mark.e2e

S1 = str(SCENARIOS / "paper_s1.toml")
S2 = str(SCENARIOS / "paper_s2.toml")
SIX = str(SCENARIOS / "six_robot.toml")


@pytest.mark.parametrize("profile", ["paper", "project"])
def test_paper_s1_lockstep_reaches_goal_safely(run_fleet, profile: str) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", S1, "--mode", "lockstep", "--set", f"controller.profile={profile}")
    assert run.code == 0, run.stderr[-2000:]
    r = run.report
    assert r["goal"]["reached"] is True
    if profile == "paper":
        # scenario-facts: a faithful reproduction reaches the goal in roughly 45-60 s
        assert 35.0 <= r["goal"]["time_s"] <= 70.0
    else:
        # the project's circulation passes the obstacles sooner (README, "Scenario suite")
        assert r["goal"]["time_s"] <= 70.0
    eps = 0.05
    assert r["safety"]["formation_max_abs_error_m"] <= eps + 0.01
    assert r["safety"]["min_h_obstacle"] > 0.0
    assert r["safety"]["violations"] == []
    assert r["safety"]["min_h_group"] is None  # one group
    # every robot is its own OS process, as are plant, camera and recorder
    procs = r["processes"]
    robots = [p for p in procs if p["name"].startswith("robot-")]
    assert len(robots) == 4
    pids = [p["pid"] for p in procs]
    assert len(set(pids)) == len(pids) and all(isinstance(p, int) for p in pids)
    assert {p["name"] for p in procs} >= {"plant", "camera", "recorder"}
    assert all(p["exit_code"] == 0 for p in procs)
    assert r["qp"]["solves"] > 0 and r["qp"]["stopped"] == 0
    comm = r["communication"]
    assert comm["total"]["messages"] > 0
    # one group: no inter-group traffic at all
    assert "leader_ellipse" not in comm["by_category"]


@pytest.mark.parametrize("rule", ["moving", "paper"])
def test_paper_s2_both_rules(run_fleet, rule: str) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", S2, "--no-record", "--set", f"controller.group_avoidance={rule}")
    r = run.report
    assert r["group_avoidance"] == rule
    assert r["goal"]["reached"] is True, run.stderr[-2000:]
    # With the paper's gains (gamma_group = 0.1) both rules keep h_avf positive here.
    assert r["safety"]["min_h_group"] > 0.0
    assert r["safety"]["min_intergroup_distance_m"] > 0.3
    assert run.code == 0


def test_paper_s2_area_sharing_gives_the_report_of_all(run_fleet) -> None:  # type: ignore[no-untyped-def]
    """Issue 24: under controller.ellipse_sharing = "area" the leaders key their ellipses
    by cell and subscribe their 3 x 3 cells; paper_s2 fits one neighbourhood, so the
    lockstep run is the one of "all" (same trajectories, same traffic per category and
    edge), to the goal with no violation."""
    common = ("--no-record", "--no-figures")
    area = run_fleet("run", S2, *common, "--set", "controller.ellipse_sharing=area")
    everyone = run_fleet("run", S2, *common)
    assert area.code == 0, area.stderr[-2000:]
    r = area.report
    assert r["goal"]["reached"] is True and r["safety"]["violations"] == []
    assert r["rejected"]["total"] == 0  # (a leader does not hear its own cell)
    assert differences(strip_wall_clock(everyone.report), strip_wall_clock(r)) == []


def test_paper_rule_goes_negative_where_moving_rule_holds(run_fleet) -> None:  # type: ignore[no-untyped-def]
    """scenario-facts: treating the other ellipse as static can let h_avf go negative while
    both formations move; accounting for its motion keeps it positive. With a livelier group
    gain (gamma = 1) this run shows exactly that, on ground truth. The paper's algorithm
    (controller.profile = "paper"): the project's circulation steers the groups apart
    before either rule is tested."""
    common = ("--no-record", "--set", "gains.group.gamma=1.0", "--set",
              "controller.profile=paper")
    paper = run_fleet("run", S2, *common, "--set", "controller.group_avoidance=paper").report
    moving = run_fleet("run", S2, *common, "--set", "controller.group_avoidance=moving").report
    assert paper["safety"]["min_h_group"] < 0.0
    assert any(v["family"] == "group" for v in paper["safety"]["violations"])
    assert moving["safety"]["min_h_group"] > 0.0
    assert moving["safety"]["violations"] == []
    assert moving["goal"]["reached"] is True


def test_six_robot_consensus_dissemination(run_fleet) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", SIX, "--no-record")
    r = run.report
    assert run.code == 0, run.stderr[-2000:]
    assert r["goal"]["reached"] is True
    assert r["safety"]["violations"] == []
    assert r["safety"]["min_h_group"] > 0.0
    cats = r["communication"]["by_category"]
    # the ladder's leader is not adjacent to all: ellipses travel by consensus rounds
    assert cats["consensus"]["messages"] > 0
    assert cats["leader_ellipse"]["messages"] > 0


def test_lockstep_is_deterministic(run_fleet) -> None:  # type: ignore[no-untyped-def]
    args = ("run", S2, "--no-record", "--set", "duration_s=12", "--set", "seed=7")
    a = run_fleet(*args).report
    b = run_fleet(*args).report
    assert a["sim_time_s"] == pytest.approx(12.0)
    diffs = differences(strip_wall_clock(a), strip_wall_clock(b))
    assert not diffs, diffs
