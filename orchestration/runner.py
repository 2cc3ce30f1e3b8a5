"""`orchestrator.py run`: launch a fleet, supervise it, stop it, write the report.

The orchestrator is the embedded Zenoh router (or a client of routers given with --connect),
starts one OS process per robot plus the plant, the camera and the recorder, waits for their
liveliness tokens, starts the run, watches ground truth (safety and progress), and at the end
gathers every process's metrics into `DIR/report.json`.

`Run` wires the collaborators: `Children` (the OS processes, orchestration.children),
`Observer` (the orchestrator's Zenoh node and what it saw, orchestration.observer),
`Supervisor` (deaths, restarts, kill/freeze faults, leaders, orchestration.supervisor) and
`Progress` (the status line). Memory of the children is read from outside
(orchestration.memory) and the recording is checked after the run (analysis.recording).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Literal

from analysis.figures import Trajectory
from analysis.recording import check_recording, describe
from analysis.report import Observations, Outcome, RunInfo, WallTimes, build_report
from analysis.report_md import write_outputs
from analysis.report_model import FailedProcess, RecordingStatus, Report
from fleet.errors import (
    EXIT_INTERRUPTED,
    EXIT_PROCESS_FAILED,
    ConfigError,
    OutputError,
    ProcessFailureError,
)
from fleet.files import release, reserve, write_atomic
from fleet.net import ZenohEndpoints
from fleet.scenario import Scenario, load_scenario
from fleet.wire.keys import Keys
from orchestration.children import Children, StartMethod
from orchestration.cli_checks import check_run_config
from orchestration.console import start_line, summary
from orchestration.memory import MemorySampler
from orchestration.observer import Observer
from orchestration.outcome import (  # exit_status: also this module's API (tests, tools)
    exit_status,
    only_output_failures,
    output_errors,
    warn_fault_clock,
)
from orchestration.progress import Progress
from orchestration.ros2_side import robot_input_missing, ros2_side_hint
from orchestration.routes import with_routes
from orchestration.security import (
    RunAccess,
    load_access,
    silence_hint,
    startup_hint,
    write_access,
)
from orchestration.supervisor import RestartMode, RestartPolicy, Supervisor

if TYPE_CHECKING:  # foxglove-sdk is imported only by runs with --live
    from orchestration.live import LiveView

log = logging.getLogger(__name__)

Mode = Literal["lockstep", "realtime"]


@dataclass(frozen=True)
class RunConfig:
    """What `orchestrator.py run` was asked to do.

    connect/listen: Zenoh endpoints; with no connect the orchestrator is an embedded router on
    a free loopback port. out_dir: where report.json, logs and the recording go."""

    scenario: str
    overrides: tuple[str, ...] = ()
    mode: Mode = "lockstep"
    rate_factor: float = 1.0
    out_dir: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    record: bool = True
    progress: bool = True
    # the start line, the "fleet up" line and the summary on stdout (compare and sweep
    # print one line per run of their own instead)
    console: bool = True
    lockstep_timeout_s: float = 10.0
    # start-up fails when no further process has come up for this long [s], plus
    # STARTUP_S_PER_PROCESS per process still missing (128 robots take longer than any
    # fixed limit in all, but their tokens keep arriving)
    startup_timeout_s: float = 30.0
    run_id: str | None = None
    extra_faults: tuple[str, ...] = ()
    figures: bool = True
    # what to do when a robot process dies during the run (docs/FAILURES.md)
    restart: RestartMode = "never"
    max_restarts: int = 3
    # passed on to the recorder process (`--recorder-arg`), checked before launch
    recorder_args: tuple[str, ...] = ()
    # wall-clock budget from Control(start) [s]; None: wall_budget_s's formula (docs/CLI.md)
    wall_budget_s: float | None = None
    # `--plant`: overrides the scenario's `plant` ("sim" or "ros2", docs/ROS2.md)
    plant: Literal["sim", "ros2"] | None = None
    # no identities and no access policy (docs/SECURITY.md); by default the embedded
    # router admits only the run's identities and enforces the policy of the scenario
    insecure: bool = False
    # with connect: the access files made beforehand for this run id (`orchestrator.py
    # access`), which the routers were started with; None: no credentials
    identities: str | None = None
    # `--live HOST:PORT`: stream the run to Foxglove (orchestration.live); None: no server
    live: str | None = None
    # robots, plant and camera forked from a pre-imported zygote, or each exec'd
    # (orchestration.children.StartMethod; fork falls back to exec where it cannot work)
    start: StartMethod = "fork"
    # fleet processes started elsewhere (`--external`, e.g. robot-r3 on another host):
    # waited for and heard from, not launched
    external: tuple[str, ...] = ()


def default_out_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _chunk(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in text) or "run"


class Run:
    """A fleet from launch to report: its processes, what the orchestrator observed of
    them, and their supervision."""

    def __init__(self, cfg: RunConfig, scenario: Scenario, out: Path) -> None:
        self.cfg = cfg
        self.sc = scenario
        self.out = out
        self.run_id = cfg.run_id or f"{_chunk(scenario.name)}-{secrets.token_hex(3)}"
        self.keys = Keys(self.run_id)
        self.interrupted = threading.Event()
        self.children = Children(out / "logs", cfg.start)
        self.startup_failed: list[FailedProcess] = []  # processes dead in start-up
        self.observer = Observer(scenario, self.keys, self._on_token)
        self.supervisor = Supervisor(scenario, RestartPolicy(cfg.restart, cfg.max_restarts),
                                     self.children, self.observer.sim_now)
        self.memory = MemorySampler()
        self.t_launch = time.monotonic()
        self.t_start: float | None = None  # Control(start) sent [monotonic s]
        self.budget_s = (cfg.wall_budget_s if cfg.wall_budget_s is not None
                         else wall_budget_s(cfg.mode, cfg.rate_factor, scenario.duration_s,
                                            _fleet_processes(scenario, cfg.record)))
        self.budget_exceeded = False
        self.recording: RecordingStatus | None = None
        self.access: RunAccess | None = None  # identities and policy (set by `open`)
        self.live: LiveView | None = None

    def _on_token(self, name: str, gone: bool, wall: float, sim: float) -> None:
        self.supervisor.on_token(name, gone, wall, sim)

    def sample_memory(self, force: bool = False, force_hwm: bool = False) -> None:
        """Read the memory of the children running now, and the orchestrator's own, if due
        (orchestration.memory). Leaders count as role "robot"."""
        procs = [(ch.name, "robot" if ch.role in ("robot", "leader") else ch.role, ch.proc.pid)
                 for ch in self.children
                 if ch.proc is not None and ch.proc.returncode is None]
        self.memory.sample([*procs, ("orchestrator", "orchestrator", os.getpid())],
                           force=force, force_hwm=force_hwm)

    def open(self) -> ZenohEndpoints:
        """The run's identities and access policy (`access`), then the orchestrator's
        session; returns the endpoints the children connect to."""
        cfg = self.cfg
        if cfg.insecure:
            self.access = None
        elif cfg.connect:
            self.access = (load_access(cfg.identities, self.run_id)
                           if cfg.identities is not None else None)
        else:
            self.access = write_access(self.sc, self.keys, self.out, cfg.listen)
        endpoints = self.observer.open(cfg.connect, cfg.listen, self.access)
        pf = self.supervisor.proc_faults
        if pf.pending():
            self.observer.open_fault_clock(endpoints, pf.on_truth)
        return endpoints

    def publish_log_dir(self) -> Path | None:
        """Where the processes log what they publish for the recording (fleet.net.publog,
        recorder.logs_intake), or None when the recorder subscribes instead: no recording,
        a recorder intake chosen with --recorder-arg, or processes that may be on other
        hosts (--connect, --external), whose files the recorder could not read."""
        cfg = self.cfg
        if not cfg.record or cfg.connect or cfg.external:
            return None
        from recorder.cli import intake_of

        if intake_of(cfg.recorder_args) not in (None, "logs"):
            return None
        return self.out / "logs" / "publish"

    def start_payload(self) -> dict[str, str]:
        """What Control(start) tells every process besides starting: {"telemetry": "log"}
        when the robots' Telemetry goes only into their publish logs (recorded from the
        logs and no live view, the only other reader): it then never crosses the network."""
        if self.publish_log_dir() is not None and self.cfg.live is None:
            return {"telemetry": "log"}
        return {}

    def plan(self, endpoints: ZenohEndpoints) -> None:
        """Decide every child process and its command line."""
        scen_json = self.out / "scenario.resolved.json"
        write_atomic(scen_json, self.sc.model_dump_json(indent=1))
        cfg = self.cfg
        common = [
            "--run", self.run_id, "--scenario-json", str(scen_json), "--mode", cfg.mode,
            "--rate-factor", str(cfg.rate_factor),
            "--lockstep-timeout", str(cfg.lockstep_timeout_s),
            *endpoints.to_args(),
        ]
        plog = self.publish_log_dir()
        recorder = None
        if cfg.record:
            via = ["--intake", "logs", "--logs", str(plog)] if plog is not None else []
            recorder = ["--out", str(self.out), *via, *cfg.recorder_args]
        if plog is not None:  # every fleet process logs what it publishes, and so do we
            common += ["--publish-log", str(plog)]
            self.observer.log_publishes(plog)
        self.children.plan(self.sc, common, recorder,
                           self.access.identities if self.access is not None else None)
        self.children.set_external(cfg.external)
        # metrics are accepted from these processes only, each on its own key
        self.observer.expect({**{ch.name: _metrics_role(ch.name, ch.role)
                                 for ch in self.children},
                              **{n: _metrics_role(n, r)  # --external: started elsewhere
                                 for n, r in self.children.external.items()}},
                             pid_of=self.children.pid_of)

    def wait_up(self) -> None:
        """Block until every child's liveliness token is seen, or one dies, or none more
        has come up for startup_timeout_s (the wait grows with the fleet: 128 robots on two
        cores take longer than any fixed limit that still catches a hung process)."""
        want = self.children.names()
        left = len(want) + 1
        deadline = 0.0
        while True:
            missing = self.observer.missing(want)
            if not missing:
                return
            if len(missing) < left:  # progress: the stall clock starts again
                left = len(missing)
                deadline = time.monotonic() + self._startup_window_s(left)
            dead = self.children.newly_dead()
            if dead:
                self.startup_failed = [d.failed() for d in dead]
                raise ProcessFailureError(
                    "; ".join(f"{d.name} exited during start-up: {d.why}" for d in dead)
                )
            if self.interrupted.is_set():
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise ProcessFailureError(
                    f"processes not up ({len(missing)} of {len(want)}; none more came up in "
                    f"{self._startup_window_s(left):.0f} s): {sorted(missing)[:20]}"
                    f" (logs in {self.out / 'logs'})"
                )
            self.sample_memory()
            self.observer.wait(0.1)

    def _startup_window_s(self, missing: int) -> float:
        """How long start-up may go without a further process coming up [s]:
        startup_timeout_s plus STARTUP_S_PER_PROCESS for each process still missing (they
        share the cores: 131 exec'd interpreters importing at once give their first token
        only after about a minute)."""
        # ROS 2 robots: ros2_bridge comes up only once every robot's pose is in, and says
        # itself which are missing after ros2.pose_wait_s: wait for its word
        pose_wait = self.sc.ros2.pose_wait_s + 10.0 if self.sc.plant == "ros2" else 0.0
        return max(self.cfg.startup_timeout_s, pose_wait) + STARTUP_S_PER_PROCESS * missing

    def supervise(self, progress: Progress) -> tuple[str | None, list[FailedProcess]]:
        """Start the run and watch it until the final ground truth, an interrupt, a death
        the restart policy does not cover or the wall-clock budget. Returns the failure
        (None if none) and the processes behind it."""
        obs = self.observer
        t_up = self.t_start = time.monotonic()
        self.supervisor.begin()
        start = self.start_payload()
        obs.control("start", **start)
        failure: str | None = None
        failed: list[FailedProcess] = []
        while obs.final() is None and not self.interrupted.is_set():
            dead = self.supervisor.handle_deaths(self.children.newly_dead())
            for name in self.supervisor.rejoined():
                obs.control("start", rejoin=name, **start)
            if dead:
                failed = [d.failed() for d in dead]
                failure = "; ".join(f"{d.name} died: {d.why}" for d in dead)
                if not all(f.exit_code == OutputError.exit_code for f in failed):
                    print(f"\nerror: {failure}", file=sys.stderr)  # an output's: at the end
                break
            if time.monotonic() - t_up > self.budget_s:
                failure = self._budget_failure()
                print(f"\nerror: {failure}", file=sys.stderr)
                break
            self.sample_memory()
            obs.drain_truth()
            progress.show(obs.last_truth(), obs.last_sample)
            obs.wait(0.1)
        progress.show(obs.last_truth(), obs.last_sample, force=True)
        progress.done()
        return failure, failed

    def _budget_failure(self) -> str:
        self.budget_exceeded = True
        return (f"wall-clock budget of {self.budget_s:.0f} s exceeded at simulated "
                f"t = {self.observer.sim_now():.2f} s of {self.sc.duration_s:g} s; the run "
                "was stopped and its report holds the figures of the ground truth received "
                "so far (raise the budget with --wall-budget)")

    def stop(self, grace_s: float = 5.0) -> None:
        """Control(stop), collect metrics, then make sure no child is left running."""
        obs = self.observer
        self.supervisor.end()  # a stopped (frozen) process cannot hear stop
        try:
            obs.control("stop")
        except Exception:  # no session (it never opened): the children are reaped below
            log.debug("Control(stop) not sent", exc_info=True)
        # processes on other hosts: their metrics take two router hops, and their exit is
        # not seen here; the loop still ends as soon as every account is in
        deadline = time.monotonic() + grace_s + (EXTERNAL_GRACE_S if self.children.external
                                                 else 0.0)
        self.memory.shutting_down()
        acked: set[str] = set()
        while time.monotonic() < deadline:
            fresh = sorted(set(obs.metrics(final_only=True)) - acked)
            if fresh:
                try:
                    obs.ack(fresh)
                except Exception:  # the process then waits out its own ack time-out
                    log.debug("ack of %s not sent", fresh, exc_info=True)
                acked.update(fresh)
            if not self.children.any_running() and set(self.children.external) <= acked:
                break
            # the exit work (metrics, closing the session) raises a process's VmHWM: read it
            # until the process is gone, its last reading then stands
            self.sample_memory(force_hwm=True)
            time.sleep(0.02)  # supervision of OS processes: poll(), no event to wait on
        self.children.reap()
        # metrics published just before exit may still be in flight through the router
        want = self.children.exited_cleanly() | set(self.children.external)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            if want <= set(obs.metrics(final_only=True)):
                break
            obs.wait(0.05)

    def start_live(self) -> None:
        """With --live: the Foxglove WebSocket server, fed by the orchestrator's session
        (after `open`)."""
        if self.cfg.live is None:
            return
        from orchestration.live import LiveView, parse_live

        address = parse_live(self.cfg.live)
        self.live = LiveView(self.sc, self.keys, address)
        self.observer.on_truth_hooks.append(self.live.on_truth)
        self.observer.subscribe_raw(f"{self.keys.root}/g/*/r/*/telemetry",
                                    self.live.on_telemetry)
        print(f"live view: ws://{address.host}:{self.live.port} (Foxglove: Open connection, "
              "Foxglove WebSocket)", file=sys.stderr, flush=True)

    def check_recording(self) -> None:
        """Read the run's recording (after the recorder has exited) into `recording`."""
        if not self.cfg.record:
            return
        self.recording = check_recording(self.out / "run.mcap", self.observer.sim_now(),
                                         1.0 / self.sc.rates.camera_hz)

    def interrupt(self) -> None:
        self.interrupted.set()
        self.observer.wake()

    def report(self, wall_time_s: float, failure: str | None,
               failed: list[FailedProcess]) -> Report:
        obs = self.observer
        st = obs.state
        with st.lock:
            first, t_final = st.first_truth_wall, st.final_wall
            final, last = st.final, st.last_truth
        metrics = obs.metrics()
        seen = Observations(monitor=obs.monitor, metrics=metrics, final=final, last_truth=last,
                            last_sample=obs.last_sample, orchestrator_traffic=obs.own_traffic,
                            orchestrator_rejected=obs.rejected,
                            injected=list(obs.injected), outside_memory=self.memory.peaks(),
                            memory_period_s=self.memory.hwm_period_s, recording=self.recording)
        wall = WallTimes(
            wall_time_s=wall_time_s,
            startup_s=(first - self.t_launch) if first is not None else None,
            run_wall_s=(t_final - self.t_start)
            if t_final is not None and self.t_start is not None else None,
            budget_s=self.budget_s,
        )
        outcome = Outcome(processes=self.children.entries(), failure=failure, failed=failed,
                          interrupted=self.interrupted.is_set(),
                          survival=self.supervisor.survival(metrics),
                          budget_exceeded=self.budget_exceeded)
        report = build_report(self.sc, RunInfo(self.run_id, self.cfg.mode,
                                               self.cfg.rate_factor), seen, wall, outcome)
        report.exit = exit_status(report)
        return report


def _metrics_role(name: str, role: str) -> str | None:
    """The role a child's metrics must carry (its ProcessRuntime role): a leader's is
    "robot"; None for a process named otherwise than its role (ros2_bridge)."""
    if role in ("robot", "leader") and name.startswith("robot-"):
        return "robot"
    return role if role == name else None


def _load(cfg: RunConfig) -> Scenario:
    """The scenario, with the options checked before anything is launched."""
    check_run_config(cfg)  # the command line's rules (orchestration.cli_checks), also
    # for compare, sweep and suite, which build a RunConfig themselves
    if cfg.identities is not None and (cfg.insecure or not cfg.connect):
        raise ConfigError(f"--identities {cfg.identities}: only with --connect (routers "
                          "started with its router_config.json5) and without --insecure; the "
                          "embedded router makes a run's identities itself")
    plant = (f"plant={cfg.plant}",) if cfg.plant is not None else ()
    scenario = load_scenario(cfg.scenario, (*cfg.overrides, *plant), cfg.extra_faults)
    if cfg.live is not None:
        from orchestration.live import parse_live

        parse_live(cfg.live)  # a bad address fails before anything is launched
    if scenario.plant == "ros2":
        # real robots follow the wall clock: no lockstep barrier, no faster time
        if cfg.mode != "realtime":
            raise ConfigError(f"plant = \"ros2\" with --mode {cfg.mode}: ROS 2 robots run in "
                              "realtime mode only (use --mode realtime)")
        if cfg.rate_factor != 1.0:
            raise ConfigError(f"plant = \"ros2\" with --rate-factor {cfg.rate_factor}: ROS 2 "
                              "robots need rate factor 1 (they move in wall-clock time)")
    if cfg.recorder_args:
        if not cfg.record:
            raise ConfigError("--recorder-arg given with --no-record: there is no recorder")
        from recorder.cli import check_recorder_args

        check_recorder_args(cfg.recorder_args)
    return with_routes(scenario)


def main(cfg: RunConfig) -> int:
    """Run a scenario; returns the exit code documented in docs/CLI.md (0 ok, 2 bad input,
    3 safety violation, 4 goal not reached, 5 a process failed, 8 wall-clock budget
    exceeded, 9 recording incomplete, 130 interrupted)."""
    scenario = _load(cfg)
    out = Path(cfg.out_dir) if cfg.out_dir else default_out_dir(scenario)
    out.mkdir(parents=True, exist_ok=True)
    # room for report.json however full the logs and the recording make the disk
    held = reserve(out / ".report.reserve", min(64 + 16 * len(scenario.robot_ids()), 16384) << 10)
    run = Run(cfg, scenario, out)
    say = _Say(cfg.console)
    say(start_line(run.run_id, scenario, cfg.mode, _fleet_processes(scenario, cfg.record),
                   out, cfg.rate_factor))
    progress = Progress(scenario, cfg.progress)
    trajectory = Trajectory()
    if cfg.figures:
        run.observer.on_truth_hooks.append(trajectory.add)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        run.interrupt()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    failure: str | None = None
    failed: list[FailedProcess] = []
    t0 = time.monotonic()
    try:
        run.children.start_zygote()  # its imports overlap with opening the session
        endpoints = run.open()
        run.start_live()
        if cfg.listen:
            # what another terminal needs for `orchestrator.py inject` (docs/FAULTS.md)
            print(f"run id {run.run_id}; router listening on {', '.join(cfg.listen)}"
                  + ros2_side_hint(scenario, run.access), file=sys.stderr, flush=True)
        run.plan(endpoints)
        run.children.launch()
        try:
            run.wait_up()
            say(f"fleet up in {time.monotonic() - t0:.1f} s; running (wall-clock budget "
                f"{run.budget_s:.0f} s)")
        except ProcessFailureError as exc:
            missing = robot_input_missing(run.startup_failed, run.children)
            failure = missing or str(exc) + startup_hint(run.access, str(exc))
            failed = run.startup_failed
            if missing:  # the ROS 2 robots' side is not there: say so on the console
                print(f"error: {missing}", file=sys.stderr, flush=True)
        if failure is None and not run.interrupted.is_set():
            failure, failed = run.supervise(progress)
            say(f"run over at simulated {run.observer.sim_now():.1f} s; stopping the fleet, "
                "then writing the report and figures")
    finally:
        # 64 robots on 2 cores need more than 5 s to publish metrics and close their
        # sessions; cutting them off loses their metrics (and the traffic they counted).
        run.stop(grace_s=max(5.0, 0.25 * len(run.children)))
        run.observer.close()
        run.observer.drain_truth()
        if run.live is not None:
            run.live.close()
        for s, h in old.items():
            signal.signal(s, h)
        release(held)  # the fleet has stopped: nothing but the report writes from here
    return _finish(run, time.monotonic() - t0, failure, failed, trajectory, say)


class _Say:
    """Print a console line on stdout (flushed: it is read while the run goes on), or
    nothing when the caller prints its own."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, text: str) -> None:
        if self.enabled:
            print(text, flush=True)

def _finish(run: Run, wall_s: float, failure: str | None, failed: list[FailedProcess],
            trajectory: Trajectory, say: _Say) -> int:
    """After the fleet has stopped: the report (report.json first, then report.md and the
    figures), the summary, and the exit code (7 when an output could not be written)."""
    cfg, scenario, out = run.cfg, run.sc, run.out
    if failure is None and (late := run.children.output_failures()):
        # an output lost while the fleet stopped (the recorder finalising on a full disk)
        failed, failure = late, "; ".join(f"{f.name} died: {f.why}" for f in late)
    run.check_recording()
    report = run.report(wall_s, failure, failed)
    data = report.model_dump()
    lost = output_errors(run.observer.metrics(), report)
    try:
        write_atomic(out / "report.json", json.dumps(data, indent=2))
    except OutputError as exc:
        lost.insert(0, str(exc))
    # after report.json: a figure that fails to draw is a warning, never a lost report
    write_outputs(out, scenario, data, run.observer.monitor.time_series() if cfg.figures
                  else None, trajectory.arrays(), figures=cfg.figures)
    warn_fault_clock(run.observer)
    code = report.exit.code if report.exit is not None else exit_status(report).code
    for line in summary(report, scenario, out, cfg.figures):
        say(line)
    if report.recording is not None and not report.recording.complete:
        print(f"warning: {describe(report.recording)}", file=sys.stderr)
    hint = silence_hint(data, run.access)
    if hint is not None:
        print(f"warning: {hint}", file=sys.stderr)
    if not lost:
        return code
    # no space (or no write access) for the run's outputs: what could be written is kept;
    # exit 7 unless the run was interrupted or a process failed for another reason
    print(f"error: {lost[0]}" + (f" (and {len(lost) - 1} more)" if len(lost) > 1 else ""),
          file=sys.stderr)
    if code == EXIT_INTERRUPTED or (code == EXIT_PROCESS_FAILED
                                    and not only_output_failures(report)):
        return code
    return OutputError.exit_code


# wall-clock seconds of start-up allowed per process still to come up (an exec'd 32x4 fleet,
# 131 processes, was measured to take 73 s to start on this 2-core machine: 0.56 s each)
STARTUP_S_PER_PROCESS = 0.5
# extra wall-clock seconds the stop waits for the metrics of `--external` processes
EXTERNAL_GRACE_S = 15.0

# wall-clock seconds allowed per simulated second and per fleet process in lockstep: every
# process does its share of each control tick on the same cores (a 16-robot fleet, 20
# processes, measured at 0.44x real time on a busy 2-core host: 0.11 s per process)
LOCKSTEP_S_PER_PROCESS = 0.5


def _fleet_processes(scenario: Scenario, record: bool) -> int:
    """The fleet's OS processes: one per robot, the plant and the camera (or the ROS 2
    bridge in their place) and the recorder."""
    plant = 1 if scenario.plant == "ros2" else 2
    return len(scenario.robot_ids()) + plant + int(record)


def wall_budget_s(mode: Mode, rate_factor: float, duration_s: float, processes: int) -> float:
    """How long a run may take from Control(start) to its end [s of wall-clock time].

    duration_s: the scenario's simulated duration [s]; processes: the fleet's OS processes
    (robots + plant + camera (+ recorder)). lockstep: 60 + duration_s * max(2, 0.5 *
    processes), as fast as the processes allow, so the time grows with the fleet; realtime:
    1.5 * duration_s / rate_factor + 30 + 0.5 * processes (the plant follows the wall clock;
    the per-process term covers starting and stopping them)."""
    if mode == "realtime":
        return duration_s / rate_factor * 1.5 + 30.0 + 0.5 * processes
    return 60.0 + duration_s * max(2.0, LOCKSTEP_S_PER_PROCESS * processes)
