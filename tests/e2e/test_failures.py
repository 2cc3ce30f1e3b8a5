"""End-to-end tests of surviving robot failures (docs/FAILURES.md), on ground truth.

Each test runs `orchestrator.py run` as a user would, with a kill or freeze fault early in a
short lockstep run, and checks the report (computed from the plant's ground truth and the
processes' own accounts) and the recording."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from recorder.mcap_io import read_recording
from tests.e2e.conftest import SCENARIOS, beyond_noise, run_orchestrator

pytestmark = pytest.mark.e2e

# exit codes that still mean "the run completed": ok, a violation (checked against the
# noise margin below), goal not reached within the short duration
_COMPLETED = (0, 3, 4)


def _survival(report: dict) -> dict:
    return report["faults"]["survival"]


def _ticks(rec, robot: str, kind: str) -> list[int]:  # type: ignore[no-untyped-def]
    topic = next(t for t in rec.channels if t.endswith(f"/r/{robot}/{kind}"))
    return [int(m["tick"]) for _, m in rec.iter_json(topic)]


def test_killed_robot_is_detected_neighbours_hold_it_restarts(tmp_path: Path) -> None:
    run = run_orchestrator(
        tmp_path, "run", str(SCENARIOS / "paper_s1.toml"), "--set", "duration_s=40",
        "--fault", "kill:robot=r2,at=5", "--restart", "always", "--no-figures",
    )
    r = run.report
    assert run.code in _COMPLETED, run.stderr  # completes (goal maybe not within 40 s)
    assert r["failure"] is None
    assert r["sim_time_s"] == pytest.approx(40.0) or r["goal"]["reached"]
    s = _survival(r)
    # detected through liveliness within 0.5 s of the SIGKILL
    [det] = s["detections"]
    assert det["process"] == "robot-r2"
    assert det["latency_s"] is not None and det["latency_s"] <= 0.5
    assert [x["process"] for x in s["restarts"]] == ["robot-r2"]
    # its neighbours held (stale data), then resumed once it was back
    for rid in ("r1", "r3", "r4"):
        rob = s["robots"][rid]
        assert rob["max_data_age_s"]["neighbour:r2"] > s["max_data_age_limit_s"]
        assert 0.0 < rob["holding_s"] < 40.0 - 5.0
        assert rob["hold_episodes"] == 1
    # safely: no formation-band or obstacle violation beyond noise, on ground truth
    assert not beyond_noise(r, "paper_s1.toml"), r["safety"]["violations"]
    # the recording is complete and readable: finalised, to the end, r2 answering again
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.finalised
    assert rec.sim_end_s == pytest.approx(r["sim_time_s"])
    ticks = _ticks(rec, "r2", "cmd")
    gap = max(b - a for a, b in itertools.pairwise(ticks))
    # gone for detection (<= 0.5 s) plus the restart: a forked restart takes a few ticks
    assert gap > 5 and ticks[-1] >= round(r["sim_time_s"] * 20) - 2
    # the others held while r2 was gone, and moved again afterwards
    held = [m["tick"] for _, m in rec.iter_json(
        next(t for t in rec.channels if t.endswith("/r/r1/telemetry"))) if m["holding"]]
    assert min(held) >= 100 and max(held) < ticks[-1]


def test_killed_leader_partner_takes_over_no_collision(tmp_path: Path) -> None:
    run = run_orchestrator(
        tmp_path, "run", str(SCENARIOS / "paper_s2.toml"), "--set", "duration_s=25",
        "--fault", "kill:robot=a1,at=5", "--no-figures", "--no-record",
    )
    r = run.report
    assert run.code in _COMPLETED, run.stderr
    assert r["failure"] is None and r["sim_time_s"] == pytest.approx(25.0)
    s = _survival(r)
    assert s["restarts"] == [] and s["detections"][0]["latency_s"] <= 0.5
    # documented rule: the surviving member a2 leads g1 (orchestrator and robots agree)
    assert [(c["group"], c["from"], c["to"]) for c in s["leader_changes"]] == [
        ("g1", "a1", "a2")
    ]
    assert [(c["group"], c["to"]) for c in s["robots"]["a2"]["leader_changes_seen"]] == [
        ("g1", "a2")
    ]
    # a2 holds (its formation neighbour is gone); g2 keeps hearing g1's ellipse from a2, so
    # it goes on: g1's ellipse never gets old at g2's leader
    assert s["robots"]["a2"]["holding_s"] > 15.0
    assert s["robots"]["b1"]["max_data_age_s"]["ellipse:g1"] <= s["max_data_age_limit_s"]
    assert s["robots"]["b1"]["holding_s"] < 1.0
    # no collision between groups, no violation beyond noise, on ground truth
    assert not beyond_noise(r, "paper_s2.toml"), r["safety"]["violations"]
    assert r["safety"]["min_h_group"] > 0.0
    assert r["safety"]["min_intergroup_distance_m"] > 2 * 0.105


def test_frozen_robot_group_holds_then_resumes(tmp_path: Path) -> None:
    run = run_orchestrator(
        tmp_path, "run", str(SCENARIOS / "paper_s1.toml"), "--set", "duration_s=20",
        "--fault", "freeze:robot=r3,at=5,for=3", "--lockstep-timeout", "2", "--no-figures",
    )
    r = run.report
    assert run.code in _COMPLETED, run.stderr
    assert r["failure"] is None and r["sim_time_s"] == pytest.approx(20.0)
    s = _survival(r)
    assert [a["action"] for a in s["process_actions"]] == ["stop", "cont"]
    assert s["detections"] == [] and s["restarts"] == []  # frozen is not dead
    for rid in ("r1", "r2", "r4"):
        rob = s["robots"][rid]
        assert rob["holding_s"] > 0.0 and rob["hold_episodes"] >= 1
    assert not beyond_noise(r, "paper_s1.toml"), r["safety"]["violations"]
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.finalised
    # r3 answers again after SIGCONT, and its neighbours move again (not holding at the end)
    assert _ticks(rec, "r3", "cmd")[-1] >= 20 * 20 - 2
    tel = next(t for t in rec.channels if t.endswith("/r/r1/telemetry"))
    last = [m for _, m in rec.iter_json(tel)][-20:]
    assert not any(m["holding"] for m in last)
