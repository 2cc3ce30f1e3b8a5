"""`orchestrator.py run`: launch a fleet, supervise it, stop it, write the report.

The orchestrator is the embedded Zenoh router (or a client of routers given with --connect),
starts one OS process per robot plus the plant, the camera and the recorder, waits for their
liveliness tokens, starts the run, watches ground truth (safety and progress), and at the end
gathers every process's metrics into `DIR/report.json`.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any, Literal

import numpy as np
import zenoh

from analysis.figures import Trajectory
from analysis.report import build_report
from analysis.report_md import write_outputs
from analysis.safety import SafetyMonitor, SafetySample
from fleet.errors import (
    EXIT_GOAL_NOT_REACHED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PROCESS_FAILED,
    EXIT_SAFETY_VIOLATION,
    ConfigError,
    FleetError,
    ProcessFailureError,
)
from fleet.faults import AnyFault, format_spec
from fleet.net import (
    Node,
    ZenohEndpoints,
    free_loopback_port,
    open_session,
)
from fleet.scenario import Scenario, load_scenario, validate_fault
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import Control, ProcessMetrics, TrafficCount, Truth, decode
from leader.election import elect_leader
from orchestration.supervision import (
    DeathLog,
    ProcessFaultExecutor,
    RestartMode,
    RestartPolicy,
    process_actions,
    survival_report,
)

Mode = Literal["lockstep", "realtime"]
PROJECT_ROOT = Path(__file__).resolve().parent.parent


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
    lockstep_timeout_s: float = 10.0
    startup_timeout_s: float = 30.0
    run_id: str | None = None
    extra_faults: tuple[str, ...] = ()
    figures: bool = True
    # what to do when a robot process dies during the run (docs/FAILURES.md)
    restart: RestartMode = "never"
    max_restarts: int = 3
    # passed on to the recorder process (`--recorder-arg`), checked before launch
    recorder_args: tuple[str, ...] = ()


@dataclass
class _Child:
    name: str
    role: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None
    exit_code: int | None = None
    why: str | None = None


@dataclass
class _State:
    """What the orchestrator's callbacks learn (Zenoh threads write, the main loop reads)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    alive: set[str] = field(default_factory=set)
    ever_alive: set[str] = field(default_factory=set)
    metrics: dict[str, ProcessMetrics] = field(default_factory=dict)
    final: Truth | None = None
    last_truth: Truth | None = None
    # truths not yet fed to the safety monitor (drained by the main loop in batches)
    pending_truth: list[Truth] = field(default_factory=list)
    first_truth_wall: float | None = None
    changed: threading.Event = field(default_factory=threading.Event)


def default_out_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    # Children import the project's packages even when it is not pip-installed.
    env["PYTHONPATH"] = os.pathsep.join(
        [str(PROJECT_ROOT), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])]
    )
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class Fleet:
    """A running fleet: children, the orchestrator's own Zenoh node and what it observed."""

    def __init__(self, cfg: RunConfig, scenario: Scenario, out: Path) -> None:
        self.cfg = cfg
        self.sc = scenario
        self.out = out
        self.run_id = cfg.run_id or f"{_chunk(scenario.name)}-{secrets.token_hex(3)}"
        self.keys = Keys(self.run_id)
        self.state = _State()
        self.children: dict[str, _Child] = {}
        self.monitor = SafetyMonitor(scenario)
        self.node: Node | None = None
        self.endpoints: ZenohEndpoints
        self._interrupted = threading.Event()
        self.t_launch = time.monotonic()
        self.t_first_tick: float | None = None
        self.t_start: float | None = None  # Control(start) sent [monotonic s]
        self.t_final: float | None = None  # final Truth received [monotonic s]
        self.on_truth_hooks: list[Callable[[Truth], None]] = []
        self.last_sample: SafetySample | None = None
        # faults injected at run time (orchestrator.py inject) and the sim time they arrived
        self.injected: list[tuple[AnyFault, float]] = []
        self.own_traffic: list[TrafficCount] | None = None
        # failures (docs/FAILURES.md): kill/freeze faults executed from ground truth,
        # deaths seen through liveliness, restarts, leader changes
        self.restart = RestartPolicy(cfg.restart, cfg.max_restarts)
        self.deaths = DeathLog()
        self.restarts: dict[str, int] = {}
        self.rejoining: dict[str, float] = {}  # name -> wall time of its restart
        self.put_wall: dict[str, float] = {}  # name -> wall time of its latest token PUT
        self.running = False
        self.dead_robots: set[str] = set()
        self.leaders: dict[str, str | None] = {g.id: g.leader for g in scenario.groups}
        self.leader_changes: list[dict[str, Any]] = []
        self.proc_faults = ProcessFaultExecutor(
            process_actions(scenario.faults), self._robot_pid, self.deaths, time.monotonic,
            os.kill,
        )
        self._fault_session: zenoh.Session | None = None

    # -- Zenoh --------------------------------------------------------------------------
    def open(self) -> None:
        if self.cfg.connect:
            own = ZenohEndpoints(mode="client", connect=self.cfg.connect)
            self.endpoints = ZenohEndpoints(mode="client", connect=self.cfg.connect)
        else:
            port = free_loopback_port()
            ep = f"tcp/127.0.0.1:{port}"
            own = ZenohEndpoints(mode="router", listen=(ep, *self.cfg.listen))
            self.endpoints = ZenohEndpoints(mode="client", connect=(ep,))
        session = open_session(own)
        self.node = Node("orchestrator", "orchestrator", session, self.keys)
        st = self.state

        def on_alive(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            gone = sample.kind == zenoh.SampleKind.DELETE
            with st.lock:
                if gone:
                    st.alive.discard(name)
                else:
                    st.alive.add(name)
                    st.ever_alive.add(name)
                    self.put_wall[name] = time.monotonic()
                sim = st.last_truth.stamp if st.last_truth is not None else 0.0
            sim = max(sim, self.proc_faults.now_s)  # the faults' clock does not lag
            if self.running and name.startswith("robot-"):
                self._robot_liveliness(name, gone, sim)
            st.changed.set()

        self._live_sub = session.liveliness().declare_subscriber(
            self.keys.alive_all(), on_alive, history=True
        )

        def on_metrics(sample: zenoh.Sample) -> None:
            m = decode(ProcessMetrics, sample.payload.to_bytes(), key=str(sample.key_expr))
            with st.lock:
                st.metrics[m.name] = m
            st.changed.set()

        self.node.subscribe_raw(f"{self.keys.root}/metrics/*", on_metrics)
        self.node.subscribe(self.keys.truth(), Truth, Category.TRUTH, "plant", self._on_truth)
        self.ctl_pub = self.node.publisher(self.keys.control(), Category.CONTROL, "all")
        self.ack_pub = self.node.publisher(self.keys.ack(), Category.SHUTDOWN, "all")
        self.node.subscribe(self.keys.control(), Control, Category.CONTROL, "inject",
                            self._on_control)
        self.node.declare_alive()
        if self.proc_faults.pending():
            self._open_fault_clock()

    def _open_fault_clock(self) -> None:
        """Kill/freeze faults run off their own session's truth subscriber: the main truth
        callback (safety monitor, figures) can lag the plant by a second of simulated time
        under load, which would put the kill that much late (measured: 1.3 s)."""
        ep = self.endpoints
        self._fault_session = open_session(ZenohEndpoints(mode="client", connect=ep.connect))
        pf = self.proc_faults

        def on_truth(sample: zenoh.Sample) -> None:
            with contextlib.suppress(Exception):
                pf.on_truth(float(json.loads(sample.payload.to_bytes())["stamp"]))

        self._fault_session.declare_subscriber(self.keys.truth(), on_truth)

    def _on_truth(self, msg: Truth) -> None:
        st = self.state
        with st.lock:
            st.pending_truth.append(msg)
            st.last_truth = msg
            if st.first_truth_wall is None:
                st.first_truth_wall = time.monotonic()
            if msg.final:
                st.final = msg
                self.t_final = time.monotonic()
        if msg.final:
            st.changed.set()

    def drain_truth(self) -> None:
        """Feed the truths received since the last call to the safety monitor (one vectorised
        batch) and to the hooks, in arrival order. Main thread only: evaluating in the Zenoh
        callback, once per message, cost the router process CPU at the very moments the
        camera and the robots needed it (lockstep runs 5-10 % slower)."""
        with self.state.lock:
            batch, self.state.pending_truth = self.state.pending_truth, []
        if not batch:
            return
        ts: list[float] = []
        poses: list[list[tuple[float, float, float]]] = []
        for m in batch:
            t_m, p_m = m.samples()
            ts += t_m
            poses += p_m
        self.last_sample = self.monitor.update_many(ts, poses)
        for m in batch:
            for hook in self.on_truth_hooks:
                hook(m)

    def _on_control(self, msg: Control) -> None:
        """Record a fault injected at run time, from the latest simulated time (report)."""
        if msg.command != "fault":
            return
        try:
            fault = validate_fault(self.sc, msg.payload)
        except FleetError as exc:
            print(f"\ninjected fault rejected: {exc}", file=sys.stderr)
            return
        with self.state.lock:
            now = self.state.last_truth.stamp if self.state.last_truth is not None else 0.0
            self.injected.append((fault, float(now)))
        print(f"\ninjected at t={now:.2f} s: {format_spec(fault)}", file=sys.stderr)

    # -- failures ---------------------------------------------------------------------------
    def _robot_pid(self, robot: str) -> int | None:
        ch = self.children.get(f"robot-{robot}")
        if ch is None or ch.proc is None or ch.proc.poll() is not None:
            return None
        return ch.proc.pid

    def _robot_liveliness(self, name: str, gone: bool, sim: float) -> None:
        """A robot's token vanished (detection, with its latency) or came back; the leader
        of every group follows the same rule as the robots (orchestration.supervision)."""
        rid = name.removeprefix("robot-")
        if gone:
            self.deaths.token_gone(name, time.monotonic(), sim)
            self.dead_robots.add(rid)
        else:
            self.dead_robots.discard(rid)
        if self.sc.controller.inter_group != "leaders":
            return
        for g in self.sc.groups:
            new = elect_leader(g, self.dead_robots, self.sc.robot.lookahead_m)
            if new != self.leaders[g.id]:
                self.leader_changes.append({"group": g.id, "from": self.leaders[g.id],
                                            "to": new, "sim_time_s": round(sim, 6)})
                self.leaders[g.id] = new

    def handle_deaths(self, dead: list[_Child]) -> list[_Child]:
        """Restart dead robots as the policy says; a robot killed by a kill fault and not
        restarted stays dead (the run goes on). Returns the deaths that fail the run."""
        fatal = []
        with self.state.lock:
            sim = self.state.last_truth.stamp if self.state.last_truth is not None else 0.0
        sim = max(sim, self.proc_faults.now_s)
        for ch in dead:
            if ch.name.startswith("robot-"):
                n = self.restarts.get(ch.name, 0)
                if self.restart.should_restart(ch.exit_code or 0, n):
                    print(f"\n{ch.name} died ({ch.why}) at t={sim:.2f} s: restarting "
                          f"({n + 1}/{self.restart.max_restarts})", file=sys.stderr)
                    if ch.log is not None:
                        ch.log.close()
                    self.restarts[ch.name] = n + 1
                    self.deaths.restarted(ch.name, sim, ch.exit_code, ch.why)
                    self.rejoining[ch.name] = time.monotonic()
                    self._spawn(ch, _child_env())
                    continue
                if ch.name in self.deaths.killed:
                    print(f"\n{ch.name} killed by a fault at t={sim:.2f} s (not restarted: "
                          f"--restart {self.restart.mode})", file=sys.stderr)
                    continue
            fatal.append(ch)
        return fatal

    def start_rejoined(self) -> None:
        """Control(start) for restarted robots whose new token is up (the others ignore a
        second start)."""
        with self.state.lock:
            up = [n for n, t in self.rejoining.items() if self.put_wall.get(n, -1.0) > t]
        for name in up:
            del self.rejoining[name]
            self.control("start", rejoin=name)

    def control(self, command: Literal["start", "stop", "fault", "ack"], **payload: Any) -> None:
        msg = Control(seq=self.ctl_pub.next_seq(), stamp=0.0, sender="orchestrator",
                      command=command, payload=payload)
        self.ctl_pub.put(msg)

    # -- children -------------------------------------------------------------------------
    def plan(self) -> None:
        """Decide every child process and its command line."""
        scen_json = self.out / "scenario.resolved.json"
        scen_json.write_text(self.sc.model_dump_json(indent=1))
        common = [
            "--run", self.run_id, "--scenario-json", str(scen_json), "--mode", self.cfg.mode,
            "--rate-factor", str(self.cfg.rate_factor),
            "--lockstep-timeout", str(self.cfg.lockstep_timeout_s),
            *self.endpoints.to_args(),
        ]
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        py = sys.executable

        def add(name: str, role: str, argv: list[str]) -> None:
            self.children[name] = _Child(name, role, argv, logs / f"{name}.log")

        add("plant", "plant", [py, "-m", "plant_sim", *common])
        add("camera", "camera", [py, "-m", "camera_sim", *common])
        if self.cfg.record:
            add("recorder", "recorder", [py, "-m", "recorder", *common, "--out", str(self.out),
                                         *self.cfg.recorder_args])
        for rid in self.sc.robot_ids():
            role = "leader" if self.sc.group_of(rid).leader == rid else "robot"
            add(f"robot-{rid}", role, [py, "-m", "agents", *common, "--id", rid])

    def launch(self) -> None:
        env = _child_env()
        for ch in self.children.values():
            self._spawn(ch, env)

    def _spawn(self, ch: _Child, env: dict[str, str]) -> None:
        ch.log = open(ch.log_path, "ab")  # noqa: SIM115 (kept open for the child's life)
        ch.proc = subprocess.Popen(
            ch.argv, stdout=ch.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env, cwd=str(PROJECT_ROOT),
            # own process group: a Ctrl-C reaches only the orchestrator, which then stops
            # the fleet in order (metrics first) and leaves nobody behind.
            start_new_session=True,
        )
        ch.exit_code, ch.why = None, None

    def dead_children(self) -> list[_Child]:
        out = []
        for ch in self.children.values():
            if ch.proc is not None and ch.exit_code is None:
                rc = ch.proc.poll()
                if rc is not None:
                    ch.exit_code = rc
                    ch.why = _describe_exit(rc, ch.log_path)
                    out.append(ch)
        return out

    def wait_up(self) -> None:
        """Block until every child's liveliness token is seen (or one dies / timeout)."""
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        want = set(self.children)
        while True:
            with self.state.lock:
                missing = want - self.state.alive
            if not missing:
                return
            dead = self.dead_children()
            if dead:
                raise ProcessFailureError(
                    "; ".join(f"{d.name} exited during start-up: {d.why}" for d in dead)
                )
            if self._interrupted.is_set():
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise ProcessFailureError(
                    f"processes not up after {self.cfg.startup_timeout_s} s: {sorted(missing)}"
                    f" (logs in {self.out / 'logs'})"
                )
            self.state.changed.wait(0.1)
            self.state.changed.clear()

    def stop(self, grace_s: float = 5.0) -> None:
        """Control(stop), collect metrics, then make sure no child is left running."""
        self.running = False
        self.proc_faults.release_all()  # a stopped (frozen) process cannot hear stop
        with contextlib.suppress(Exception):
            self.control("stop")
        deadline = time.monotonic() + grace_s
        acked: set[str] = set()
        while time.monotonic() < deadline:
            with self.state.lock:
                fresh = sorted(set(self.state.metrics) - acked)
            if fresh:
                # processes wait for this before closing their sessions (fleet/runtime.py)
                with contextlib.suppress(Exception):
                    self.ack_pub.put(Control(
                        seq=self.ack_pub.next_seq(), stamp=0.0, sender="orchestrator",
                        command="ack", payload={"names": fresh}))
                acked.update(fresh)
            running = [c for c in self.children.values()
                       if c.proc is not None and c.proc.poll() is None]
            if not running:
                break
            time.sleep(0.02)  # supervision of OS processes: poll(), no event to wait on
        for c in self.children.values():
            if c.proc is not None and c.proc.poll() is None:
                c.proc.terminate()
        for c in self.children.values():
            if c.proc is None:
                continue
            try:
                c.proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait(timeout=3.0)
            if c.exit_code is None:
                c.exit_code = c.proc.returncode
            if c.log is not None:
                c.log.close()
        # metrics published just before exit may still be in flight through the router
        want = {c.name for c in self.children.values() if c.exit_code == 0}
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            with self.state.lock:
                if want <= set(self.state.metrics):
                    break
            self.state.changed.wait(0.05)
            self.state.changed.clear()

    def close(self) -> None:
        if self._fault_session is not None:
            with contextlib.suppress(Exception):
                self._fault_session.close()
            self._fault_session = None
        if self.node is not None:
            self.own_traffic = self.node.traffic()
            with contextlib.suppress(Exception):
                self._live_sub.undeclare()
            self.node.close()
            self.node = None

    def interrupt(self) -> None:
        self._interrupted.set()
        self.state.changed.set()


def _chunk(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in text) or "run"


def _describe_exit(rc: int, log: Path) -> str:
    if rc < 0:
        try:
            why = f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            why = f"killed by signal {-rc}"
    else:
        why = f"exit code {rc}"
    tail = ""
    with contextlib.suppress(OSError):
        lines = log.read_text(errors="replace").strip().splitlines()
        if lines:
            tail = f"; last log line: {lines[-1][:300]}"
    return why + tail


class _Progress:
    """One status line on stderr: simulated time, goal error, safety margin."""

    def __init__(self, fleet: Fleet, enabled: bool) -> None:
        self.fleet = fleet
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self._last = -1.0

    def show(self, force: bool = False) -> None:
        if not self.enabled:
            return
        st = self.fleet.state
        with st.lock:
            tr = st.last_truth
        smp = self.fleet.last_sample
        if tr is None or smp is None:
            return
        t, dur = tr.stamp, self.fleet.sc.duration_s
        step = 0.0 if self.tty else dur / 10
        if not force and t - self._last < max(step, 0.2):
            return
        self._last = t
        err = float(np.max(smp.goal_error)) if smp.goal_error.size else 0.0
        margin = min((v for v in smp.min_h.values() if v is not None), default=float("nan"))
        frac = min(1.0, t / dur)
        bar = "#" * int(frac * 30)
        line = (f"[{bar:<30}] t={t:6.1f}/{dur:.0f}s  goal err={err:6.3f} m  "
                f"min h={margin:+.4f}")
        if self.tty:
            sys.stderr.write("\r" + line)
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")


def main(cfg: RunConfig) -> int:
    """Run a scenario; returns the exit code documented in README (0 ok, 2 bad input,
    3 safety violation, 4 goal not reached, 5 a process failed, 130 interrupted)."""
    if cfg.rate_factor <= 0:
        raise ConfigError(f"--rate-factor = {cfg.rate_factor}: must be > 0")
    scenario = load_scenario(cfg.scenario, cfg.overrides, cfg.extra_faults)
    if cfg.recorder_args:
        if not cfg.record:
            raise ConfigError("--recorder-arg given with --no-record: there is no recorder")
        from recorder.process import check_recorder_args

        check_recorder_args(cfg.recorder_args)
    out = Path(cfg.out_dir) if cfg.out_dir else default_out_dir(scenario)
    out.mkdir(parents=True, exist_ok=True)
    fleet = Fleet(cfg, scenario, out)
    progress = _Progress(fleet, cfg.progress)
    trajectory = Trajectory()
    if cfg.figures:
        fleet.on_truth_hooks.append(trajectory.add)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        fleet.interrupt()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    failure: str | None = None
    failed: list[dict[str, Any]] = []
    t0 = time.monotonic()
    try:
        fleet.open()
        if cfg.listen:
            # what another terminal needs for `orchestrator.py inject` (docs/FAULTS.md)
            print(f"run id {fleet.run_id}; router listening on {', '.join(cfg.listen)}",
                  file=sys.stderr, flush=True)
        fleet.plan()
        fleet.launch()
        try:
            fleet.wait_up()
        except ProcessFailureError as exc:
            failure = str(exc)
        if failure is None and not fleet._interrupted.is_set():
            t_up = time.monotonic()
            fleet.t_start = t_up
            fleet.running = True
            fleet.control("start")
            wall_budget = _wall_budget(cfg, scenario)
            while True:
                with fleet.state.lock:
                    final = fleet.state.final
                if final is not None or fleet._interrupted.is_set():
                    break
                dead = fleet.handle_deaths(fleet.dead_children())
                fleet.start_rejoined()
                if dead:
                    failed = [{"name": d.name, "exit_code": d.exit_code, "why": d.why}
                              for d in dead]
                    failure = "; ".join(f"{d.name} died: {d.why}" for d in dead)
                    print(f"\nerror: {failure}", file=sys.stderr)
                    break
                if time.monotonic() - t_up > wall_budget:
                    failure = f"wall-clock budget of {wall_budget:.0f} s exceeded"
                    print(f"\nerror: {failure}", file=sys.stderr)
                    break
                fleet.drain_truth()
                progress.show()
                fleet.state.changed.wait(0.1)
                fleet.state.changed.clear()
            progress.show(force=True)
            progress.done()
    finally:
        # 64 robots on 2 cores need more than 5 s to publish metrics and close their
        # sessions; cutting them off loses their metrics (and the traffic they counted).
        fleet.stop(grace_s=max(5.0, 0.25 * len(fleet.children)))
        fleet.close()
        fleet.drain_truth()
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    with fleet.state.lock:
        first = fleet.state.first_truth_wall
    report = build_report(
        scenario=scenario, cfg=cfg, run_id=fleet.run_id, monitor=fleet.monitor,
        metrics=dict(fleet.state.metrics), final=fleet.state.final,
        last_truth=fleet.state.last_truth, last_sample=fleet.last_sample, wall_time_s=wall,
        startup_s=(first - fleet.t_launch) if first is not None else None,
        run_wall_s=(fleet.t_final - fleet.t_start)
        if fleet.t_final is not None and fleet.t_start is not None else None,
        processes=[{"name": c.name, "role": c.role,
                    "pid": c.proc.pid if c.proc else None, "exit_code": c.exit_code}
                   for c in fleet.children.values()],
        failure=failure, failed=failed, interrupted=fleet._interrupted.is_set(),
        orchestrator_traffic=fleet.own_traffic,
        injected=list(fleet.injected),
        survival=survival_report(scenario, dict(fleet.state.metrics), fleet.deaths.summary(),
                                 fleet.leader_changes, fleet.restart.mode),
    )
    (out / "report.json").write_text(json.dumps(report, indent=2))
    # after report.json: a figure that fails to draw is a warning, never a lost report
    write_outputs(out, scenario, report, fleet.monitor.time_series() if cfg.figures else None,
                  trajectory.arrays(), figures=cfg.figures)
    code = _exit_code(report)
    _print_summary(report, out, code)
    return code


def _wall_budget(cfg: RunConfig, sc: Scenario) -> float:
    if cfg.mode == "realtime":
        return sc.duration_s / cfg.rate_factor * 1.5 + 30.0
    # lockstep runs as fast as the processes allow; on a loaded 2-core box allow 2x real time
    return sc.duration_s * 2.0 + 60.0


def _exit_code(report: dict[str, Any]) -> int:
    if report.get("interrupted"):
        return EXIT_INTERRUPTED
    if report.get("failure"):
        return EXIT_PROCESS_FAILED
    if report["safety"]["violations"]:
        return EXIT_SAFETY_VIOLATION
    if not report["goal"]["reached"]:
        return EXIT_GOAL_NOT_REACHED
    return EXIT_OK


def _print_summary(r: dict[str, Any], out: Path, code: int) -> None:
    g, s, q = r["goal"], r["safety"], r["qp"]
    print(f"run {r['run_id']} ({r['scenario']}, {r['mode']}): sim {r['sim_time_s']:.2f} s in "
          f"{r['wall_time_s']:.2f} s wall")
    print(f"  goal reached: {g['reached']} at {g['time_s']} s, final max error "
          f"{g['final_max_error_m']} m")
    print(f"  formation max |d - a|: {s['formation_max_abs_error_m']} m; min h formation "
          f"{s['min_h_formation']}, obstacle {s['min_h_obstacle']}, group {s['min_h_group']}; "
          f"violations: {len(s['violations'])}")
    print(f"  QP: {q['solves']} solves, {q['relaxed']} relaxed, {q['stopped']} stopped, "
          f"median {q['solve_time_us']['median']} us")
    c = r["communication"]["total"]
    print(f"  communication: {c['messages']} messages, {c['bytes']} bytes")
    print(f"  report: {out / 'report.json'} (exit code {code})")
