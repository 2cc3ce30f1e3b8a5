"""The fleet's OS processes: planning their command lines, spawning, liveness by exit code,
and making sure none is left running at the end.

One child per robot plus the plant, the camera and (optionally) the recorder. Each runs in its
own process group with its output in `DIR/logs/<name>.log`. Robots, plant and camera are
forked from a pre-imported zygote (orchestration.zygote: start "fork", the default of `run`)
or exec'd as fresh interpreters (start "exec", and wherever fork is not possible); so is the
recorder (forked, its start-up no longer imports numpy, zenoh and pydantic again: about half
a second of CPU per run, BENCHMARKS.md "Recording overhead"); any other argv is exec'd.

At the end (`reap`) the fleet gets SIGTERM, then SIGKILL 3 s later; the recorder, last, is
first given the time it needs to finish run.mcap: it reports how far it has got in
`DIR/logs/recorder.progress.json` (recorder.progress) and is waited for as long as that
advances (bounded by a cap that grows with what is left to write), instead of a fixed time
after which a recorder that had fallen behind was killed with its file cut short.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal

from analysis.report_model import FailedProcess, ProcessEntry
from fleet.errors import ConfigError, OutputError
from fleet.scenario import Scenario
from orchestration.zygote import ForkedProc, ForkServer, forkable
from recorder.progress import PROGRESS_NAME, RecorderProgress, read_progress

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parent.parent
# How long after SIGTERM a process may take to exit before it is killed [s].
TERM_GRACE_S = 3.0
# The recorder is waited for while its progress advances: given up after this long without
# any [s] (a normal stop shows progress every 0.25 s, or a finalised file within ~1 s) ...
RECORDER_STALL_S = 5.0
# ... or at the latest after RECORDER_WAIT_BASE_S + RECORDER_WAIT_S_PER_ROBOT_S x robots x
# the simulated seconds it has not written yet [s]: measured, a recorder drains a second
# of a 16-robot run in well under 0.1 s once it has the CPU.
RECORDER_WAIT_BASE_S = 30.0
RECORDER_WAIT_S_PER_ROBOT_S = 0.05

# How the robot, plant and camera processes start: "fork" from a pre-imported zygote
# (orchestration.zygote; exec where that is not possible), "exec" a fresh interpreter each.
StartMethod = Literal["fork", "exec"]


@dataclass
class Child:
    """One OS process of the fleet. exit_code as subprocess gives it (negative = killed by
    that signal); why: the exit described for a person, with the last line of its log."""

    name: str
    role: str
    argv: list[str]
    log_path: Path
    # a Popen when exec'd; a ForkedProc (same methods) when forked by the zygote
    proc: subprocess.Popen[bytes] | ForkedProc | None = None
    log: IO[bytes] | None = None
    exit_code: int | None = None
    why: str | None = None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def failed(self) -> FailedProcess:
        """Its exit for report.json; `why` described now when the exit was recorded without
        it (a child that ended while the fleet was reaped)."""
        why = self.why
        if why is None and self.exit_code is not None:
            why = describe_exit(self.exit_code, self.log_path)
        return FailedProcess(name=self.name, exit_code=self.exit_code, why=why)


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
    if not tail and rc == OutputError.exit_code:  # its log is likely on the same full disk
        tail = " (an output could not be written: no space left or no write access)"
    return why + tail


class Children:
    """The fleet's processes by name, in launch order."""

    def __init__(self, logs: Path, start: StartMethod = "exec") -> None:
        self.logs = logs
        self._by_name: dict[str, Child] = {}
        self.start = start
        self._zygote: ForkServer | None = None
        # processes of the run started elsewhere (another host): name -> role
        self.external: dict[str, str] = {}
        self.progress_path = logs / PROGRESS_NAME
        self._duration_s = 0.0  # the scenario's simulated duration [s]
        self._robots = 0
        # how the recorder's stop went: "finished", "exited", "stalled", "cap", None = none
        self.recorder_stop: str | None = None

    def __iter__(self) -> Iterator[Child]:
        return iter(self._by_name.values())

    def __len__(self) -> int:
        return len(self._by_name)

    def names(self) -> set[str]:
        """Every process of the run: those launched here and the external ones."""
        return set(self._by_name) | set(self.external)

    def set_external(self, names: Sequence[str]) -> None:
        """Processes planned here that run elsewhere (another host, started by hand): they
        are not launched, only waited for (liveliness) and heard from (metrics).
        ConfigError for a name that is not a process of the run."""
        unknown = [n for n in names if n not in self._by_name]
        if unknown:
            raise ConfigError(f"--external {unknown[0]}: not a process of this run "
                              f"(processes: {', '.join(self._by_name)})")
        for n in names:
            self.external[n] = self._by_name.pop(n).role

    def plan(self, scenario: Scenario, common: Sequence[str],
             recorder_args: Sequence[str] | None,
             identities: Mapping[str, Path] | None = None) -> None:
        """Decide every child process and its command line. common: the options every
        process takes (run id, scenario, mode, endpoints); recorder_args: the recorder's own
        options, None for no recorder; identities: each process's identity file by name
        (orchestration.security), passed as `--identity PATH` (None: no authentication)."""
        self.logs.mkdir(parents=True, exist_ok=True)
        self.progress_path.unlink(missing_ok=True)  # a previous run's, in the same directory
        self._duration_s = scenario.duration_s
        self._robots = len(scenario.robot_ids())
        py = sys.executable

        def add(name: str, role: str, argv: list[str]) -> None:
            if identities is not None:  # a path: the child reads its password itself
                argv = [*argv, "--identity", str(identities[name])]
            self._by_name[name] = Child(name, role, argv, self.logs / f"{name}.log")

        if scenario.plant == "ros2":
            # ROS 2 robots: one bridge process is the plant and the camera (ros2_bridge)
            add("ros2_bridge", "plant", [py, "-m", "ros2_bridge", *common])
        else:
            add("plant", "plant", [py, "-m", "plant_sim", *common])
            add("camera", "camera", [py, "-m", "camera_sim", *common])
        if recorder_args is not None:
            add("recorder", "recorder", [py, "-m", "recorder", *common, *recorder_args,
                                         "--progress", str(self.progress_path)])
        for rid in scenario.robot_ids():
            role = "leader" if scenario.group_of(rid).leader == rid else "robot"
            add(f"robot-{rid}", role, [py, "-m", "agents", *common, "--id", rid])

    def start_zygote(self) -> None:
        """With start "fork": launch the fork server now, so that its imports overlap with
        whatever the orchestrator does before `launch` (where fork is not possible, every
        process is exec'd and a warning says so)."""
        if self.start != "fork" or self._zygote is not None:
            return
        self.logs.mkdir(parents=True, exist_ok=True)
        z = ForkServer(self.logs / "zygote.log", child_env(), PROJECT_ROOT)
        if z.start():
            self._zygote = z
        else:
            log.warning("fork start not available here (needs Linux and a child subreaper): "
                        "every process is exec'd")
            self.start = "exec"

    def close_zygote(self) -> None:
        """End the fork server (the processes it forked are not affected)."""
        if self._zygote is not None:
            self._zygote.close()
            self._zygote = None

    def threads_at_fork(self) -> list[int]:
        """OS threads the zygote had at each fork (1 every time, or it would not fork)."""
        return list(self._zygote.threads_at_fork) if self._zygote is not None else []

    def launch(self) -> None:
        self.start_zygote()
        env = child_env()
        for ch in self._by_name.values():
            self._spawn(ch, env)

    def respawn(self, ch: Child) -> None:
        """Start a dead child again, appending to its log."""
        if ch.log is not None:
            ch.log.close()
        self._spawn(ch, child_env())

    def _spawn(self, ch: Child, env: dict[str, str]) -> None:
        if self._zygote is not None and forkable(ch.argv):
            try:
                ch.proc = self._zygote.spawn(ch.argv, ch.log_path, env)
                ch.log, ch.exit_code, ch.why = None, None, None
                return
            except OSError as exc:  # the zygote gone or refusing: exec from now on
                log.warning("fork start of %s failed (%s): exec'ing it and the rest",
                            ch.name, exc)
                self.close_zygote()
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

    def pid_of(self, name: str) -> int | None:
        """The pid of process `name`'s latest incarnation launched here (None: not launched
        here, e.g. --external, or not yet)."""
        ch = self._by_name.get(name)
        return None if ch is None or ch.proc is None else ch.proc.pid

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
        """Terminate every child still running, kill those that do not go within
        TERM_GRACE_S, and record every exit code. The recorder goes last, once it has
        finished its file or stopped making progress (`wait_recorder`); SIGTERM also makes
        it finalise, so it is waited for again after that."""
        self.close_zygote()  # no more starts; the forked processes are our children already
        rec = self._by_name.get("recorder")
        self._terminate([c for c in self._by_name.values() if c is not rec])
        if rec is None:
            return
        self.recorder_stop = self.wait_recorder(rec)
        if rec.running() and rec.proc is not None:
            rec.proc.terminate()
            if self.recorder_stop not in ("finished", "exited"):
                self.recorder_stop = self.wait_recorder(rec, cap_s=RECORDER_STALL_S)
        self._terminate([rec])

    def _terminate(self, children: list[Child]) -> None:
        for c in children:
            if c.proc is not None and c.proc.poll() is None:
                c.proc.terminate()
        for c in children:
            if c.proc is None:
                continue
            try:
                c.proc.wait(timeout=TERM_GRACE_S)
            except subprocess.TimeoutExpired:
                log.info("%s did not exit within %.0f s of SIGTERM: killing it", c.name,
                         TERM_GRACE_S)
                c.proc.kill()
                try:
                    c.proc.wait(timeout=TERM_GRACE_S)
                except subprocess.TimeoutExpired:
                    # SIGKILL cannot be refused, but on a machine at load average 160 the
                    # reaping can take longer: say so and go on (the run's data is written)
                    log.warning("%s not reaped within %.0f s of SIGKILL", c.name, TERM_GRACE_S)
            if c.exit_code is None:
                c.exit_code = c.proc.returncode
            if c.log is not None:
                c.log.close()

    def wait_recorder(self, ch: Child, *, cap_s: float | None = None,
                      stall_s: float = RECORDER_STALL_S) -> str:
        """Wait while the recorder `ch` writes, as its progress file shows. Returns why the
        wait ended: "finished" (run.mcap finalised), "exited", "stalled" (no progress for
        `stall_s` [s]) or "cap" (`cap_s` [s] passed; default: RECORDER_WAIT_BASE_S plus
        RECORDER_WAIT_S_PER_ROBOT_S per robot and simulated second not yet written)."""
        t0 = time.monotonic()
        last: RecorderProgress | None = None
        t_last = t0
        while ch.running():
            now = time.monotonic()
            p = read_progress(self.progress_path)
            if p is not None and p.state == "finalised":
                return "finished"
            if p is not None and p.advanced_since(last):
                last, t_last = p, now
            if cap_s is None:
                left_s = max(0.0, self._duration_s - ((p.stamp_s or 0.0) if p else 0.0))
                cap_s = RECORDER_WAIT_BASE_S + RECORDER_WAIT_S_PER_ROBOT_S * max(
                    1, self._robots) * left_s
            if now - t_last > stall_s or now - t0 > cap_s:
                why = "stalled" if now - t_last > stall_s else "cap"
                log.warning("recorder: %s after %.1f s of waiting for it to finish its file "
                            "(last progress: %s); terminating it", why, now - t0, last)
                return why
            time.sleep(0.05)  # an OS process and a file: nothing to wait on but time
        p = read_progress(self.progress_path)
        return "finished" if p is not None and p.state == "finalised" else "exited"

    def output_failures(self) -> list[FailedProcess]:
        """The processes that exited because an output could not be written (exit 7)."""
        return [c.failed() for c in self._by_name.values()
                if c.exit_code == OutputError.exit_code]

    def exited_cleanly(self) -> set[str]:
        return {c.name for c in self._by_name.values() if c.exit_code == 0}

    def entries(self) -> list[ProcessEntry]:
        """report.json's processes."""
        return [ProcessEntry(name=c.name, role=c.role, pid=c.proc.pid if c.proc else None,
                             exit_code=c.exit_code) for c in self._by_name.values()] + [
            ProcessEntry(name=n, role=r, pid=None, exit_code=None)
            for n, r in self.external.items()]
