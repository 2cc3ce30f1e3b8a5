"""Exit codes that mean what they say (issue 12): the wall-clock budget and its formula, the
exit status of a report, recording completeness, and memory read from outside the process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from analysis.recording import check_recording, describe, recording_status
from analysis.report import Observations, Outcome, RunInfo, WallTimes, build_report
from analysis.report_model import RecordingStatus, Report
from analysis.safety import SafetyMonitor
from fleet.errors import (
    EXIT_GOAL_NOT_REACHED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PROCESS_FAILED,
    EXIT_RECORDING_INCOMPLETE,
    EXIT_SAFETY_VIOLATION,
    EXIT_WALL_CLOCK_BUDGET,
    FleetError,
    RecordingError,
    RecordingIncompleteError,
    WallClockBudgetError,
)
from fleet.scenario import Scenario, load_scenario
from fleet.wire.keys import Keys
from fleet.wire.messages import ProcessMetrics, Truth
from orchestration.memory import MemorySampler, parse_kib_fields
from orchestration.runner import exit_status, wall_budget_s
from recorder.mcap_io import RecordingWriter, read_recording

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def s1() -> Scenario:
    return load_scenario(ROOT / "scenarios" / "paper_s1.toml")


# ---------------------------------------------------------------------------- codes


def test_new_codes_are_distinct_and_keep_the_old_ones() -> None:
    assert (EXIT_OK, EXIT_SAFETY_VIOLATION, EXIT_GOAL_NOT_REACHED, EXIT_PROCESS_FAILED,
            EXIT_INTERRUPTED) == (0, 3, 4, 5, 130)
    assert WallClockBudgetError.exit_code == EXIT_WALL_CLOCK_BUDGET == 8
    assert RecordingIncompleteError.exit_code == EXIT_RECORDING_INCOMPLETE == 9
    assert issubclass(WallClockBudgetError, FleetError)
    assert issubclass(RecordingIncompleteError, RecordingError)
    assert RecordingError.exit_code == 7


@given(duration=st.floats(0.5, 1000.0), p=st.integers(3, 200))
def test_the_lockstep_budget_grows_with_duration_and_fleet_size(duration: float, p: int) -> None:
    b = wall_budget_s("lockstep", 1.0, duration, p)
    assert b == pytest.approx(60.0 + duration * max(2.0, 0.5 * p))
    assert wall_budget_s("lockstep", 1.0, duration, p + 1) >= b
    assert wall_budget_s("lockstep", 1.0, duration * 2, p) > b
    # never less than the former fixed budget (2x real time + 60 s)
    assert b >= 2.0 * duration + 60.0


def test_the_measured_16_robot_run_fits_its_new_budget() -> None:
    # 16 robots + plant + camera + recorder, 240 s: aborted at 238.95 s by 540 s before
    assert wall_budget_s("lockstep", 1.0, 240.0, 19) > 2 * 540.0
    rt = wall_budget_s("realtime", 2.0, 240.0, 19)
    assert rt == pytest.approx(240.0 / 2.0 * 1.5 + 30.0 + 0.5 * 19)


def _starts(s1: Scenario) -> list[tuple[float, float, float]]:
    return [tuple(r.start) for g in s1.groups for r in g.robots]  # type: ignore[misc]


def _truth(s1: Scenario, k: int, t: float) -> Truth:
    poses = _starts(s1)
    return Truth(seq=k, stamp=t, sender="plant", tick=k, robots=s1.robot_ids(), poses=poses,
                 commands=[(0.0, 0.0)] * len(poses), control_tick=True)


def _report(s1: Scenario, *, truth: bool = False, **outcome: Any) -> Report:
    monitor = SafetyMonitor(s1)
    sample = None
    last = None
    if truth:
        sample = monitor.update_many([1.0], [_starts(s1)])
        last = _truth(s1, 20, 1.0)
    plant = ProcessMetrics(seq=0, stamp=1.0, sender="plant", name="plant", role="plant",
                           pid=2, traffic=[], counters={},
                           extra={"goal": {"reached": False, "time_s": None,
                                           "final_max_error_m": None}})
    rec = outcome.pop("recording", None)
    seen = Observations(monitor=monitor, metrics={"plant": plant}, final=None,
                        last_truth=last, last_sample=sample, recording=rec)
    return build_report(s1, RunInfo("r-1", "lockstep", 1.0), seen,
                        WallTimes(wall_time_s=1.0, budget_s=2.0), Outcome(**outcome))


def _status(complete: bool) -> RecordingStatus:
    return RecordingStatus(file="run.mcap", complete=complete, finalised=complete,
                           covered_from_s=0.0, covered_to_s=1.0, run_sim_time_s=1.0,
                           messages=10, dropped=0, problems=[] if complete else ["cut"])


def test_exit_status_follows_the_documented_order(s1: Scenario) -> None:
    # goal not reached in every case below: 4 unless something earlier in the order applies
    assert exit_status(_report(s1)).code == EXIT_GOAL_NOT_REACHED
    assert exit_status(_report(s1, recording=_status(True))).code == EXIT_GOAL_NOT_REACHED
    assert exit_status(_report(s1, recording=_status(False))).code == EXIT_RECORDING_INCOMPLETE
    budget = _report(s1, failure="wall-clock budget", budget_exceeded=True,
                     recording=_status(False))
    assert exit_status(budget).code == EXIT_WALL_CLOCK_BUDGET
    assert exit_status(budget).meaning == "wall-clock budget exceeded"
    failed = _report(s1, failure="robot-r1 died", recording=_status(False))
    assert exit_status(failed).code == EXIT_PROCESS_FAILED
    stopped = _report(s1, interrupted=True, failure="x", budget_exceeded=True)
    assert exit_status(stopped).code == EXIT_INTERRUPTED


def test_a_stopped_plant_s_final_error_is_the_last_truth_s(s1: Scenario) -> None:
    """The plant reports final_max_error_m null when stopped early (the measured 16-robot
    abort): the error of the last ground truth received stands in."""
    r = _report(s1, truth=True, failure="wall-clock budget", budget_exceeded=True)
    expected = SafetyMonitor(s1).update_many([1.0], [_starts(s1)]).goal_error
    err = r.goal.final_max_error_m
    assert err is not None and err == pytest.approx(float(np.max(expected)))
    assert err > 0.5  # at the start poses, far from the goal
    assert r.wall_budget_exceeded is True and r.wall_budget_s == 2.0
    # no ground truth at all: nothing to stand in
    assert _report(s1).goal.final_max_error_m is None


# ---------------------------------------------------------------------------- recording


def _write(path: Path, s1: Scenario, ticks: int, *, finish: bool = True,
           dropped: int = 0) -> None:
    keys = Keys("r-1")
    w = RecordingWriter(path, run="r-1", scenario_json=s1.model_dump_json(),
                        chunk_size=2048, created_ns=1)
    for k in range(ticks + 1):
        w.write_model(keys.truth(), _truth(s1, k, k * 0.05),
                      log_ns=1_000_000_000 + k * 1_000_000)
    if finish:
        w.finish({"dropped": str(dropped)})
    else:
        w.close_unfinished()


def test_a_whole_recording_is_complete(tmp_path: Path, s1: Scenario) -> None:
    f = tmp_path / "run.mcap"
    _write(f, s1, ticks=100)  # 0 .. 5 s
    st_ = check_recording(f, 5.0, 0.05)
    assert st_.complete and st_.finalised and st_.problems == []
    assert st_.covered_from_s == 0.0 and st_.covered_to_s == pytest.approx(5.0)
    assert st_.messages == 101 and st_.dropped == 0
    assert describe(st_).startswith("recording complete")
    # one truth period short is within tolerance; more is not
    assert check_recording(f, 5.05, 0.05).complete
    short = check_recording(f, 5.2, 0.05)
    assert not short.complete and "up to 5.000 s of the run's 5.200 s" in short.problems[0]


def test_drops_and_a_missing_file_are_incomplete(tmp_path: Path, s1: Scenario) -> None:
    f = tmp_path / "run.mcap"
    _write(f, s1, ticks=10, dropped=3)
    st_ = check_recording(f, 0.5, 0.05)
    assert not st_.complete and st_.dropped == 3 and "dropped 3" in st_.problems[0]
    gone = check_recording(tmp_path / "none.mcap", 1.0, 0.05)
    assert not gone.complete and gone.messages == 0 and "cannot open" in gone.problems[0]
    with pytest.raises(ValueError, match="truth_period_s"):
        recording_status(read_recording(f), 1.0, 0.0)


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.8])
def test_a_recording_cut_short_is_incomplete_and_says_how_far_it_goes(
        tmp_path: Path, s1: Scenario, fraction: float) -> None:
    full = tmp_path / "run.mcap"
    _write(full, s1, ticks=400)  # 0 .. 20 s
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * fraction)])
    st_ = check_recording(cut, 20.0, 0.05)
    assert not st_.complete and not st_.finalised
    assert st_.covered_to_s is not None and st_.covered_to_s < 20.0
    assert any("covers simulated time up to" in p for p in st_.problems)
    assert "INCOMPLETE" in describe(st_)
    # an unfinished file (no summary at all) likewise
    raw = tmp_path / "raw.mcap"
    _write(raw, s1, ticks=40, finish=False)
    assert not check_recording(raw, 2.0, 0.05).complete


# ---------------------------------------------------------------------------- memory


def test_parse_kib_fields_reads_what_is_there() -> None:
    text = "Name:\tpython\nVmHWM:\t   79000 kB\nVmRSS:\t   62000 kB\nThreads:\t9\n"
    assert parse_kib_fields(text, ("VmHWM", "VmRSS", "VmSwap")) == {"VmHWM": 79000,
                                                                    "VmRSS": 62000}
    # a zombie's status has no Vm lines: nothing, not zeros
    assert parse_kib_fields("Name:\tx\nState:\tZ (zombie)\n", ("VmHWM",)) == {}


def test_sampler_rejects_bad_periods() -> None:
    with pytest.raises(ValueError, match="hwm_period_s = 0"):
        MemorySampler(hwm_period_s=0.0)
    with pytest.raises(ValueError, match="rollup_period_s = nan"):
        MemorySampler(rollup_period_s=float("nan"))


@pytest.mark.skipif(not Path("/proc/self/smaps_rollup").exists(), reason="Linux /proc")
def test_sampler_sees_a_child_s_peak_after_it_frees_it() -> None:
    """A child touches 64 MiB, frees it and waits: its VmHWM read from outside keeps the
    peak, while its RSS (and PSS/USS) fall back."""
    code = ("import sys\n"
            "b = bytearray(64 << 20)\n"
            "for i in range(0, len(b), 4096): b[i] = 1\n"
            "del b\n"
            "print('freed', flush=True)\n"
            "sys.stdin.read()\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "freed"
        now = [0.0]
        s = MemorySampler(hwm_period_s=0.5, rollup_period_s=2.0, clock=lambda: now[0])
        s.sample([("child", "robot", p.pid)])
        s.sample([("self", "orchestrator", os.getpid())])  # not due: nothing read
        assert "self" not in s.seen
        m = s.seen["child"]
        assert m.vmhwm_kib >= 64 * 1024 and m.samples == 1
        assert m.pss_kib is not None and m.uss_kib is not None
        assert m.uss_kib < 64 * 1024 <= m.vmhwm_kib  # freed: private pages went back
        assert 0 < m.uss_kib <= m.pss_kib
        peaks = s.peaks()
        assert peaks["child"].role == "robot" and peaks["child"].vmhwm_kib == m.vmhwm_kib
    finally:
        assert p.stdin is not None
        p.stdin.close()
        p.wait(timeout=10)
    # gone (reaped): a read changes nothing, the last sample stands
    before = s.seen["child"].vmhwm_kib
    s.sample([("child", "robot", p.pid)], force=True)
    assert s.seen["child"].vmhwm_kib == before and s.seen["child"].samples == 1
