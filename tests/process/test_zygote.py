"""The fork server (orchestration.zygote) with real processes: a fleet module forked from
it runs with one thread at fork, becomes this process's own child (exit codes by waitpid),
gets its own session, log, environment and argv; the zygote refuses to fork a process that
has a second thread."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from fleet.net import free_loopback_port
from fleet.scenario import load_scenario
from orchestration.children import PROJECT_ROOT, child_env
from orchestration.zygote import ForkServer, _fork, fork_supported, forkable

pytestmark = pytest.mark.skipif(not fork_supported(), reason="fork start needs Linux")


@pytest.fixture
def zygote(tmp_path: Path) -> Iterator[ForkServer]:
    z = ForkServer(tmp_path / "zygote.log", child_env(), PROJECT_ROOT)
    assert z.start()
    yield z
    z.close()


def _argv(*args: str) -> list[str]:
    return ["/unused/python", "-m", *args]


def test_forked_process_is_our_child_with_its_own_log_and_argv(
        zygote: ForkServer, tmp_path: Path) -> None:
    log = tmp_path / "robot.log"
    env = child_env()
    # a scenario file that does not exist: the robot's CLI says so in one line, exit 2
    proc = zygote.spawn(_argv("agents", "--run", "x", "--scenario-json",
                              str(tmp_path / "none.json"), "--id", "r1"), log, env)
    assert proc.wait(timeout=60.0) == 2  # waitpid works: the orchestrator is its parent
    assert proc.poll() == 2
    text = log.read_text()
    assert "agents: --scenario-json" in text and "cannot read" in text
    assert zygote.threads_at_fork == [1]


def test_forked_process_runs_in_its_own_session(zygote: ForkServer, tmp_path: Path) -> None:
    """camera_sim --help prints its usage and exits 0. A plant trying to reach a router that
    is not there (it retries for seconds) is meanwhile our child, leads its own session and
    process group and shows its own command line, as an exec'd child would; SIGKILL by
    kill() is its exit code."""
    log = tmp_path / "camera.log"
    proc = zygote.spawn(_argv("camera_sim", "--help"), log, child_env())
    assert proc.wait(timeout=60.0) == 0
    assert "usage:" in log.read_text()
    scen = tmp_path / "scenario.json"
    scen.write_text(load_scenario(str(PROJECT_ROOT / "scenarios" / "paper_s1.toml"))
                    .model_dump_json())
    argv = _argv("plant_sim", "--run", "x", "--scenario-json", str(scen), "--connect",
                 f"tcp/127.0.0.1:{free_loopback_port()}")
    proc2 = zygote.spawn(argv, tmp_path / "plant.log", child_env())
    fields = Path(f"/proc/{proc2.pid}/stat").read_text().rsplit(")", 1)[1].split()
    ppid, pgid, sid = int(fields[1]), int(fields[2]), int(fields[3])
    cmdline = Path(f"/proc/{proc2.pid}/cmdline").read_bytes().rstrip(b"\0").split(b"\0")
    proc2.kill()
    assert proc2.wait(timeout=30.0) == -signal.SIGKILL
    assert ppid == os.getpid()
    assert pgid == proc2.pid and sid == proc2.pid
    assert cmdline == [a.encode() for a in argv]
    assert zygote.threads_at_fork == [1, 1]


def test_zygote_refuses_to_fork_with_a_second_thread(tmp_path: Path) -> None:
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, args=(30.0,))
    t.start()
    try:
        reply = _fork({"argv": _argv("agents"), "log": str(tmp_path / "x.log"),
                       "cwd": str(tmp_path), "env": {}}, ())
    finally:
        stop.set()
        t.join(timeout=5.0)
    assert "pid" not in reply
    assert "forks only with one" in reply["error"]


def test_only_fleet_modules_are_forked() -> None:
    assert forkable(["py", "-m", "agents", "--id", "r1"])
    assert forkable(["py", "-m", "plant_sim"])
    assert forkable(["py", "-m", "recorder", "--out", "x"])  # its imports were 0.5 s of CPU
    assert not forkable(["py", "-c", "print(1)"])


def test_zygote_shows_a_short_title(zygote: ForkServer, tmp_path: Path) -> None:
    """ps shows the zygote by a short title naming its orchestrator, not the placeholder of
    CMDLINE_ROOM `#` characters its argument area is made with."""
    proc = zygote.spawn(_argv("camera_sim", "--help"), tmp_path / "c.log", child_env())
    assert proc.wait(timeout=60.0) == 0  # the zygote has answered: it set its title before
    assert zygote.pid is not None
    raw = Path(f"/proc/{zygote.pid}/cmdline").read_bytes()
    shown = raw.rstrip(b"\0").replace(b"\0", b" ").decode()
    assert shown == f"formation-fleet zygote: fork server of process {os.getpid()}"
    assert b"#" not in raw
