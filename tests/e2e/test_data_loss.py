"""No run loses its data silently (issue 12), with `orchestrator.py run` as a user runs it:
a SIGKILLed orchestrator leaves no process behind and a finalised run.mcap; a SIGKILLed
recorder leaves a partial file (run.mcap.part) that both our reader and mcap's stream
reader read up to its last chunk, and a report that says the recording is incomplete; two
lockstep 4x4 runs at once on this machine both end with finalised recordings."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml
from recorder.mcap_io import read_recording
from recorder.progress import PROGRESS_NAME, read_progress
from tests.e2e.conftest import ROOT, SCENARIOS, Run

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]

GONE_WITHIN_S = 2.0


def _pids_of_run(out: Path) -> list[int]:
    """Live (non-zombie) processes whose command line names the run's resolved scenario:
    every child of that run."""
    needle = str(out / "scenario.resolved.json").encode()
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                if needle not in f.read():
                    continue
            with open(f"/proc/{entry}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    continue
        except OSError:
            continue
        pids.append(int(entry))
    return pids


def _popen_run(out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run", *args, "--out", str(out),
         "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_recording(out: Path, stamp_s: float, timeout_s: float = 180.0) -> int:
    """Wait until the recorder reports having written messages up to `stamp_s` [s of
    simulated time]; returns its pid."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        p = read_progress(out / "logs" / PROGRESS_NAME)
        if p is not None and p.stamp_s is not None and p.stamp_s >= stamp_s:
            return p.pid
        time.sleep(0.05)
    pytest.fail(f"the recorder of {out} never reached t = {stamp_s} s")


def _stream_messages(data: bytes) -> int:
    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            n += isinstance(rec, McapMessage)
    except Exception:  # where the file was cut
        pass
    return n


def test_orchestrator_sigkill_leaves_no_process_and_a_finalised_recording(
    tmp_path: Path,
) -> None:
    out = tmp_path / "orphaned"
    orch = _popen_run(out, str(SCENARIOS / "paper_s1.toml"))
    try:
        _wait_recording(out, 2.0)
        children = _pids_of_run(out)
        assert len(children) >= 7  # 4 robots, plant, camera, recorder
        t_kill = time.monotonic()
        orch.send_signal(signal.SIGKILL)
        orch.communicate(timeout=30)
        left = children
        while left and time.monotonic() - t_kill < GONE_WITHIN_S + 10:
            left = [p for p in _pids_of_run(out) if p in children]
            time.sleep(0.02)
        took = time.monotonic() - t_kill
    finally:
        for pid in _pids_of_run(out):
            os.kill(pid, signal.SIGKILL)
    assert not left and took <= GONE_WITHIN_S, f"{len(left)} left, last gone after {took:.2f} s"
    rec = read_recording(out / "run.mcap")
    assert rec.finalised and rec.metadata["recording"]["ended_by"] == "orchestrator gone"
    assert rec.sim_end_s is not None and rec.sim_end_s >= 2.0


def test_recorder_sigkill_gives_a_readable_partial_file_and_an_incomplete_report(
    tmp_path: Path,
) -> None:
    out = tmp_path / "cut"
    orch = _popen_run(out, str(SCENARIOS / "paper_s1.toml"), "--set", "duration_s=60")
    pid = _wait_recording(out, 2.0)
    # the recorder's progress over the last 1.5 s before the kill [(monotonic s, state)]
    seen = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        p = read_progress(out / "logs" / PROGRESS_NAME)
        if p is not None:
            seen.append((time.monotonic(), p))
        time.sleep(0.02)
    t_kill = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    stdout, stderr = orch.communicate(timeout=600)
    run = Run(orch.returncode, stdout, stderr, out)
    # only a finalised recording is named run.mcap: the killed one is run.mcap.part
    assert not (out / "run.mcap").exists()
    data = (out / "run.mcap.part").read_bytes()
    rec = read_recording(out / "run.mcap")  # the name still finds it, marked
    assert not rec.finalised and "not finalised" in rec.note and "run.mcap.part" in rec.note
    # up to the last chunk: what was written more than flush_s (1 s) + one progress period
    # (0.25 s) before the kill is in the file
    before = [p for t, p in seen if t <= t_kill - 1.3]
    assert before, "no progress seen 1.3 s before the kill"
    assert rec.message_count >= before[-1].written > 100
    assert before[-1].stamp_s is not None and rec.sim_end_s is not None
    assert rec.sim_end_s >= before[-1].stamp_s
    assert _stream_messages(data) == rec.message_count
    report = run.report
    assert report["recording"]["complete"] is False, report["recording"]
    assert run.code != 0 and "incomplete" in run.stderr.lower(), (run.code, run.stderr)


def test_two_lockstep_4x4_runs_at_once_both_end_with_finalised_recordings(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "grid_4x4.toml"
    write_scenario_toml(generate_grid_scenario(4, 4), str(scenario))
    outs = [tmp_path / "a", tmp_path / "b"]
    procs = [_popen_run(o, str(scenario), "--set", "duration_s=5") for o in outs]
    runs = []
    for o, p in zip(outs, procs, strict=True):
        stdout, stderr = p.communicate(timeout=800)
        runs.append(Run(p.returncode, stdout, stderr, o))
    for r in runs:
        rec = read_recording(r.out / "run.mcap")
        assert rec.finalised, (r.out, rec.note, r.stderr[-2000:])
        assert rec.metadata["recording"]["ended_by"] == "stop"
        assert rec.sim_end_s == pytest.approx(5.0)
        assert r.report["recording"]["complete"] is True
        assert r.code in (0, 4), (r.code, r.stderr[-2000:])  # goal not reached in 5 s
