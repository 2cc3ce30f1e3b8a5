"""The fleet's OS processes: planning their command lines, spawning, liveness by exit code,
and making sure none is left running at the end.

One child per robot plus the plant, the camera and (optionally) the recorder. Each runs in its
own process group with its output in `DIR/logs/<name>.log`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from analysis.report_model import FailedProcess, ProcessEntry
from fleet.scenario import Scenario

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Child:
    """One OS process of the fleet. exit_code as subprocess gives it (negative = killed by
    that signal); why: the exit described for a person, with the last line of its log."""

    name: str
    role: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None
    exit_code: int | None = None
    why: str | None = None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def failed(self) -> FailedProcess:
        return FailedProcess(name=self.name, exit_code=self.exit_code, why=self.why)


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    # Children import the project's packages even when it is not pip-installed.
    env["PYTHONPATH"] = os.pathsep.join(
        [str(PROJECT_ROOT), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])]
    )
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def describe_exit(rc: int, log_path: Path) -> str:
    """'exit code N' or 'killed by SIGX', with the last line of the process's log."""
    if rc < 0:
        try:
            why = f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            why = f"killed by signal {-rc}"
    else:
        why = f"exit code {rc}"
    tail = ""
    with contextlib.suppress(OSError):  # no log to quote is no reason to lose the exit
        lines = log_path.read_text(errors="replace").strip().splitlines()
        if lines:
            tail = f"; last log line: {lines[-1][:300]}"
    return why + tail


class Children:
    """The fleet's processes by name, in launch order."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self._by_name: dict[str, Child] = {}

    def __iter__(self) -> Iterator[Child]:
        return iter(self._by_name.values())

    def __len__(self) -> int:
        return len(self._by_name)

    def names(self) -> set[str]:
        return set(self._by_name)

    def plan(self, scenario: Scenario, common: Sequence[str],
             recorder_args: Sequence[str] | None) -> None:
        """Decide every child process and its command line. common: the options every
        process takes (run id, scenario, mode, endpoints); recorder_args: the recorder's own
        options, None for no recorder."""
        self.logs.mkdir(parents=True, exist_ok=True)
        py = sys.executable

        def add(name: str, role: str, argv: list[str]) -> None:
            self._by_name[name] = Child(name, role, argv, self.logs / f"{name}.log")

        add("plant", "plant", [py, "-m", "plant_sim", *common])
        add("camera", "camera", [py, "-m", "camera_sim", *common])
        if recorder_args is not None:
            add("recorder", "recorder", [py, "-m", "recorder", *common, *recorder_args])
        for rid in scenario.robot_ids():
            role = "leader" if scenario.group_of(rid).leader == rid else "robot"
            add(f"robot-{rid}", role, [py, "-m", "agents", *common, "--id", rid])

    def launch(self) -> None:
        env = child_env()
        for ch in self._by_name.values():
            self._spawn(ch, env)

    def respawn(self, ch: Child) -> None:
        """Start a dead child again, appending to its log."""
        if ch.log is not None:
            ch.log.close()
        self._spawn(ch, child_env())

    def _spawn(self, ch: Child, env: dict[str, str]) -> None:
        ch.log = open(ch.log_path, "ab")  # noqa: SIM115 (kept open for the child's life)
        ch.proc = subprocess.Popen(
            ch.argv, stdout=ch.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env, cwd=str(PROJECT_ROOT),
            # own process group: a Ctrl-C reaches only the orchestrator, which then stops
            # the fleet in order (metrics first) and leaves nobody behind.
            start_new_session=True,
        )
        ch.exit_code, ch.why = None, None

    def robot_pid(self, robot: str) -> int | None:
        """The pid of robot `robot`'s process while it runs, else None."""
        ch = self._by_name.get(f"robot-{robot}")
        if ch is None or ch.proc is None or not ch.running():
            return None
        return ch.proc.pid

    def newly_dead(self) -> list[Child]:
        """Children that exited since the last call (their exit code and why are set)."""
        out = []
        for ch in self._by_name.values():
            if ch.proc is not None and ch.exit_code is None:
                rc = ch.proc.poll()
                if rc is not None:
                    ch.exit_code = rc
                    ch.why = describe_exit(rc, ch.log_path)
                    out.append(ch)
        return out

    def any_running(self) -> bool:
        return any(c.running() for c in self._by_name.values())

    def reap(self) -> None:
        """Terminate every child still running, kill those that do not go within 3 s, and
        record every exit code."""
        for c in self._by_name.values():
            if c.proc is not None and c.proc.poll() is None:
                c.proc.terminate()
        for c in self._by_name.values():
            if c.proc is None:
                continue
            try:
                c.proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                log.info("%s did not exit within 3 s of SIGTERM: killing it", c.name)
                c.proc.kill()
                c.proc.wait(timeout=3.0)
            if c.exit_code is None:
                c.exit_code = c.proc.returncode
            if c.log is not None:
                c.log.close()

    def exited_cleanly(self) -> set[str]:
        return {c.name for c in self._by_name.values() if c.exit_code == 0}

    def entries(self) -> list[ProcessEntry]:
        """report.json's processes."""
        return [ProcessEntry(name=c.name, role=c.role, pid=c.proc.pid if c.proc else None,
                             exit_code=c.exit_code) for c in self._by_name.values()]
