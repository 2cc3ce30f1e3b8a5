"""The orchestrator as a user meets it: bad input, overrides, signals, dying processes,
realtime mode, start-up."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from fleet.net import free_loopback_port
from tests.e2e.conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.e2e

S1 = str(SCENARIOS / "paper_s1.toml")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[1].split()[0] != "Z"
    except OSError:
        return False


def test_bad_override_is_one_clear_error(run_fleet) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", S1, "--set", "groups.0.epsilon=-1")
    assert run.code == 2
    assert "Traceback" not in run.stderr
    assert "epsilon" in run.stderr and "-1" in run.stderr
    run = run_fleet("run", S1, "--set", "controller.no_such_field=1")
    assert run.code == 2 and "no_such_field" in run.stderr and "Traceback" not in run.stderr


def test_bad_recorder_arg_is_one_clear_error_before_launch(run_fleet) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", S1, "--recorder-arg=--intake=bogus")
    assert run.code == 2 and "Traceback" not in run.stderr
    assert "--intake" in run.stderr and "bogus" in run.stderr
    run = run_fleet("run", S1, "--no-record", "--recorder-arg=--scene-hz=5")
    assert run.code == 2 and "--no-record" in run.stderr and "Traceback" not in run.stderr


def test_missing_scenario_file(run_fleet) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", "/nonexistent/s.toml")
    assert run.code == 2 and "Traceback" not in run.stderr and "/nonexistent/s.toml" in run.stderr


def test_override_reaches_the_processes(run_fleet) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", S1, "--no-record", "--set", "duration_s=3", "--set", "seed=11")
    r = run.report
    assert r["seed"] == 11
    assert r["sim_time_s"] == pytest.approx(3.0)
    assert run.code == 4  # goal not reached in 3 s: its own exit code
    assert r["goal"]["reached"] is False


def test_realtime_mode_follows_the_wall_clock(run_fleet) -> None:  # type: ignore[no-untyped-def]
    run = run_fleet("run", S1, "--no-record", "--mode", "realtime", "--rate-factor", "2",
                    "--set", "duration_s=8")
    r = run.report
    assert r["mode"] == "realtime"
    assert r["sim_time_s"] == pytest.approx(8.0)
    # 8 s of simulated time at 2x take about 4 s; allow a loaded machine generous room
    run_s = r["wall_time_s"] - (r["startup_s"] or 0.0)
    assert 3.5 <= run_s <= 12.0
    # realtime robots act on whatever has arrived: on a loaded 2-core machine data can be a
    # few ticks old, so the band is checked with the noise margin used for faults (1 cm)
    assert r["safety"]["formation_max_abs_error_m"] <= 0.05 + 0.01
    assert r["safety"]["min_h_obstacle"] > 0.0
    assert r["qp"]["solves"] > 0


def _start(out: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), "run", S1, "--out", str(out),
         "--no-progress", "--listen", f"tcp/127.0.0.1:{port}", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_sim_time(port: int, stamp_s: float, out: Path, timeout_s: float = 60.0) -> None:
    """Block until the run's ground truth reaches `stamp_s` of simulated time: a Zenoh client
    of the run's router, under the run's observer identity (from its access files in
    `out`/zenoh), watches the run's truth key (an event, not a guess)."""
    from fleet.net import ZenohEndpoints, load_credentials, open_session
    from fleet.wire.keys import Keys
    from fleet.wire.messages import Truth, decode

    reached = threading.Event()

    def on_truth(sample: zenoh.Sample) -> None:
        if decode(Truth, sample.payload.to_bytes()).stamp >= stamp_s:
            reached.set()

    deadline = time.monotonic() + timeout_s
    access = out / "zenoh"
    session = None
    while session is None:
        try:  # the access files and the router come up with the run
            run_id = json.loads((access / "access.json").read_text())["run_id"]
            session = open_session(ZenohEndpoints(connect=(f"tcp/127.0.0.1:{port}",)),
                                   load_credentials(access / "observer.json5"))
        except Exception:
            if time.monotonic() > deadline:
                raise
            reached.wait(0.1)  # the router is not listening yet
    try:
        session.declare_subscriber(Keys(run_id).truth(), on_truth)
        assert reached.wait(max(0.0, deadline - time.monotonic())), "run did not progress"
    finally:
        session.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_and_keeps_the_data(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "run"
    port = free_loopback_port()
    p = _start(out, port, "--lockstep-timeout", "5")
    _wait_sim_time(port, 5.0, out)
    p.send_signal(sig)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr
    import json

    r = json.loads((out / "report.json").read_text())
    assert r["interrupted"] is True
    assert r["sim_time_s"] > 0.0
    assert len(r["metrics_from"]) >= 6  # the processes' counters made it into the report
    for proc in r["processes"]:
        assert not _pid_alive(proc["pid"]), proc
    # the recording was finalised too
    from recorder.mcap_io import read_recording

    rec = read_recording(out / "run.mcap")
    assert rec.finalised and rec.message_count > 0


def test_a_dying_process_is_named(tmp_path: Path) -> None:
    out = tmp_path / "run"
    port = free_loopback_port()
    p = _start(out, port, "--no-record", "--lockstep-timeout", "5")
    _wait_sim_time(port, 3.0, out)
    import json

    # find robot r3's pid from the process table: its command line names it
    pid = None
    deadline = time.monotonic() + 10
    while pid is None and time.monotonic() < deadline:
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"agents" in cmd and b"r3" in cmd and str(out).encode() in b" ".join(cmd):
                pid = int(d.name)
                break
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 5, stderr[-2000:]
    assert "robot-r3" in stderr and "SIGKILL" in stderr
    r = json.loads((out / "report.json").read_text())
    assert "robot-r3" in r["failure"]
    for proc in r["processes"]:
        assert not _pid_alive(proc["pid"]), proc


def _child_pid(out: Path, *words: bytes, timeout_s: float = 10.0) -> int:
    """The pid of the run's child whose command line holds `words` and the run's folder."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if all(w in cmd for w in words) and str(out).encode() in b" ".join(cmd):
                return int(d.name)
        time.sleep(0.1)  # the process table has no event to wait on
    raise AssertionError(f"no child with {words} in {out}")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_wall_clock_abort_has_its_own_code_and_keeps_the_figures(tmp_path: Path) -> None:
    """A run stopped by its wall-clock budget exits 8 (not 5) with the goal and safety
    figures of the ground truth so far; its recording is complete up to there, and a copy
    cut in the middle is reported incomplete by inspect and report (exit 9)."""
    import json

    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "run", S1, "--out", str(out),
         "--no-progress", "--no-figures", "--wall-budget", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 8, p.stderr[-2000:]
    assert "wall-clock budget of 2 s exceeded" in p.stderr and "Traceback" not in p.stderr
    r = json.loads((out / "report.json").read_text())
    assert r["exit"] == {"code": 8, "meaning": "wall-clock budget exceeded"}
    assert r["wall_budget_exceeded"] is True and r["wall_budget_s"] == 2.0
    assert "wall-clock budget" in r["failure"] and r["interrupted"] is False
    assert 0.0 < r["sim_time_s"] < 120.0
    assert r["goal"]["reached"] is False and r["goal"]["final_max_error_m"] > 0.0
    assert r["safety"]["min_h_obstacle"] is not None
    # memory from outside: every robot's VmHWM read until it exited, at least what it
    # reported itself before its exit work
    mem = r["memory"]
    robots = [n for n in mem["max_rss_mib"] if n.startswith("robot-")]
    assert len(robots) == 4
    for n in robots:
        assert mem["peak_vmhwm_mib"][n] >= mem["max_rss_mib"][n] - 0.2
        assert 0 < mem["uss_mib"][n] <= mem["pss_mib"][n] <= mem["peak_vmhwm_mib"][n]
    assert mem["by_role"]["robot"]["processes"] == 4
    rec = r["recording"]
    assert rec["complete"] is True and rec["finalised"] is True, rec
    assert rec["covered_to_s"] == pytest.approx(r["sim_time_s"], abs=0.05 + 1e-9)
    assert "recording complete" in p.stdout

    whole = _cli("inspect", str(out / "run.mcap"))
    assert whole.returncode == 0 and "complete:   yes" in whole.stdout
    cut = tmp_path / "cut.mcap"
    data = (out / "run.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    ins = _cli("inspect", str(cut))
    assert ins.returncode == 9, ins.stderr
    assert "complete:   INCOMPLETE" in ins.stdout and "incomplete" in ins.stderr
    rep = _cli("report", str(cut), "--out", str(tmp_path / "rebuilt"), "--no-figures")
    assert rep.returncode == 9, rep.stderr
    assert "recording INCOMPLETE" in rep.stderr and "Traceback" not in rep.stderr
    rebuilt = json.loads((tmp_path / "rebuilt" / "report.json").read_text())
    assert rebuilt["recording"]["complete"] is False
    assert rebuilt["recording"]["finalised"] is False
    assert rebuilt["recording"]["covered_to_s"] < r["sim_time_s"]


def test_a_recorder_killed_mid_run_gives_an_incomplete_recording(tmp_path: Path) -> None:
    """SIGKILL of the recorder: the run fails (5, the recorder died) and its report and
    console say that the recording is incomplete, with how far it goes."""
    import json

    out = tmp_path / "run"
    port = free_loopback_port()
    p = _start(out, port, "--no-figures", "--set", "duration_s=20", "--lockstep-timeout", "5")
    _wait_sim_time(port, 3.0, out)
    os.kill(_child_pid(out, b"recorder"), signal.SIGKILL)
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 5, stderr[-2000:]
    assert "recorder" in stderr and "SIGKILL" in stderr and "Traceback" not in stderr
    assert "recording INCOMPLETE" in stderr
    r = json.loads((out / "report.json").read_text())
    rec = r["recording"]
    assert rec["complete"] is False and rec["finalised"] is False, rec
    assert rec["problems"] and r["exit"]["code"] == 5
    for proc in r["processes"]:
        assert not _pid_alive(proc["pid"]), proc


def test_a_recording_cut_at_shutdown_changes_the_exit_code(tmp_path: Path) -> None:
    """The measured failure: a recorder that cannot finish at shutdown (here: stopped with
    SIGSTOP near the end, so that the stop sequence has to kill it) used to leave a run
    exiting 0/3/4 with no word. Now the run exits 9 and says why."""
    import json

    out = tmp_path / "run"
    port = free_loopback_port()
    p = _start(out, port, "--no-figures", "--set", "duration_s=8", "--lockstep-timeout", "5")
    _wait_sim_time(port, 6.0, out)
    rec_pid = _child_pid(out, b"recorder")
    os.kill(rec_pid, signal.SIGSTOP)
    try:
        _, stderr = p.communicate(timeout=180)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(rec_pid, signal.SIGCONT)
    r = json.loads((out / "report.json").read_text())
    assert r["goal"]["reached"] is False  # 8 s: exit 4 before the recording is judged
    assert p.returncode == 9, stderr[-2000:]
    assert r["exit"] == {"code": 9, "meaning": "recording incomplete"}
    assert r["recording"]["complete"] is False
    assert "recording INCOMPLETE" in stderr and "Traceback" not in stderr
