"""Surviving robot failures (docs/FAILURES.md): the restart policy, the schedule of
kill/freeze faults, the orchestrator-side execution of both, and who leads each group.

Pure parts (no OS, no Zenoh): `RestartPolicy`, `process_actions`, `DeathLog`,
`survival_report`. Process handling: `ProcessFaultExecutor` (signals OS processes when ground
truth reaches a fault's time) and `Supervisor` (deaths seen through liveliness and exit
codes, restarts, leader changes; the leader rule is leader.election.elect_leader, the same
in every robot).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from analysis.report_model import Survival
from fleet.errors import ConfigError
from leader.election import elect_leader

if TYPE_CHECKING:
    from fleet.faults import FaultSpec
    from fleet.scenario import Scenario
    from fleet.wire.messages import ProcessMetrics
    from orchestration.children import Child, Children

log = logging.getLogger(__name__)

RestartMode = Literal["never", "always", "on-failure"]
RESTART_MODES: tuple[str, ...] = ("never", "always", "on-failure")


# ------------------------------------------------------------------------ restarts


@dataclass(frozen=True)
class RestartPolicy:
    """When the orchestrator restarts a robot process that died during the run.

    never: a death is a run failure (unless a kill fault caused it); always: any death of a
    robot before the run ends; on-failure: deaths by a signal or a non-zero exit code.
    max_restarts: per robot."""

    mode: RestartMode = "never"
    max_restarts: int = 3

    def __post_init__(self) -> None:
        if self.mode not in RESTART_MODES:
            raise ConfigError(f"--restart = {self.mode!r}: must be one of {list(RESTART_MODES)}")
        if self.max_restarts < 0:
            raise ConfigError(f"--max-restarts = {self.max_restarts}: must be >= 0")

    def should_restart(self, exit_code: int, restarts_so_far: int) -> bool:
        """exit_code as subprocess gives it (negative = killed by that signal)."""
        if self.mode == "never" or restarts_so_far >= self.max_restarts:
            return False
        return self.mode == "always" or exit_code != 0


# -------------------------------------------------------------- kill / freeze faults


@dataclass(frozen=True)
class ProcessAction:
    """Signal `robot`'s process with `action` when simulated time reaches at_s [s]."""

    at_s: float
    action: Literal["kill", "stop", "cont"]
    robot: str
    fault_index: int


def process_actions(faults: Sequence[FaultSpec]) -> list[ProcessAction]:
    """The signals the scenario's faults send to robot processes (each fault's `signals`:
    kill, freeze), as actions sorted by time (stable); the other kinds send none (they act
    in the transport layer)."""
    out = [ProcessAction(s.at_s, s.action, s.robot, i)
           for i, f in enumerate(faults) for s in f.signals()]
    return sorted(out, key=lambda a: a.at_s)


@dataclass
class DeathLog:
    """What the orchestrator learns about deaths and restarts (wall times from
    time.monotonic(), simulated times from ground truth). Thread-safe."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    # process name -> (wall time, sim time) of a kill/stop it sent and not yet seen
    signalled: dict[str, tuple[float, float]] = field(default_factory=dict)
    detections: list[dict[str, Any]] = field(default_factory=list)
    restarts: list[dict[str, Any]] = field(default_factory=list)
    actions: list[dict[str, Any]] = field(default_factory=list)
    killed: set[str] = field(default_factory=set)

    def sent(self, name: str, action: str, wall: float, sim: float, fault: int | None) -> None:
        with self.lock:
            if action == "kill":
                self.signalled[name] = (wall, sim)
                self.killed.add(name)
            self.actions.append({"process": name, "action": action, "sim_time_s": sim,
                                 "fault_index": fault})

    def token_gone(self, name: str, wall: float, sim: float) -> None:
        """A liveliness DELETE of `name` arrived: a detection, with its latency when the
        orchestrator itself signalled the process."""
        with self.lock:
            sig = self.signalled.pop(name, None)
            self.detections.append({
                "process": name,
                "sim_time_s": round(sim, 6),
                "latency_s": round(wall - sig[0], 6) if sig is not None else None,
                "latency_sim_s": round(sim - sig[1], 6) if sig is not None else None,
            })

    def restarted(self, name: str, sim: float, exit_code: int | None, why: str | None) -> None:
        with self.lock:
            self.restarts.append({"process": name, "sim_time_s": round(sim, 6),
                                  "exit_code": exit_code, "why": why})

    def summary(self) -> dict[str, Any]:
        with self.lock:
            lat = [d["latency_s"] for d in self.detections if d["latency_s"] is not None]
            return {
                "process_actions": list(self.actions),
                "detections": list(self.detections),
                "max_detection_latency_s": max(lat) if lat else None,
                "restarts": list(self.restarts),
            }


def survival_report(
    scenario: Scenario,
    metrics: Mapping[str, ProcessMetrics],
    deaths: Mapping[str, Any],
    leader_changes: Sequence[Mapping[str, Any]],
    restart_mode: str,
) -> Survival:
    """The surviving side of report.json's `faults` (docs/FAILURES.md): per robot the
    longest age [s] of each data source it saw and the time [s] it spent holding (from the
    robots' final metrics; a restarted robot reports its last incarnation only), the
    orchestrator's detections (liveliness DELETE, latency from its own SIGKILL), restarts and
    leader changes."""
    robots: dict[str, Any] = {}
    for name, m in sorted(metrics.items()):
        tr = m.extra.get("trust")
        if not name.startswith("robot-") or not isinstance(tr, dict):
            continue
        robots[name.removeprefix("robot-")] = {
            "max_data_age_s": tr.get("max_data_age_s", {}),
            "holding_s": tr.get("holding_s", 0.0),
            "hold_episodes": tr.get("hold_episodes", 0),
            "leader_changes_seen": m.extra.get("leader_changes", []),
        }
    longest: dict[str, float] = {}
    for r in robots.values():
        for src, a in r["max_data_age_s"].items():
            kind = src.split(":", 1)[0]
            longest[kind] = max(longest.get(kind, 0.0), float(a))
    # extra is typed at decode (fleet.wire.messages.MetricsExtra): a limit is a number or None
    limits = [float(lim) for m in metrics.values() if isinstance(m.extra.get("trust"), dict)
              and (lim := m.extra["trust"].get("max_age_limit_s")) is not None]
    return Survival.model_validate({
        "restart_policy": restart_mode,
        "max_data_age_limit_s": max(limits) if limits else None,
        "longest_data_age_s": {k: round(v, 6) for k, v in sorted(longest.items())},
        "holding_s_total": round(sum(float(r["holding_s"]) for r in robots.values()), 6),
        "robots": robots,
        **dict(deaths),
        "leader_changes": list(leader_changes),
    })


SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}


class ProcessFaultExecutor:
    """Executes kill/freeze actions at simulated time from the truth stream.

    `pid_of(robot)` gives the robot process's current pid (None if not running);
    `on_truth(stamp)` is called with each truth stamp [s] (from a Zenoh thread) and sends
    every action that is due. A frozen process is always continued by `release_all` at the
    end, so nobody is left stopped."""

    def __init__(self, actions: Sequence[ProcessAction], pid_of: Callable[[str], int | None],
                 log: DeathLog, clock: Callable[[], float],
                 send: Callable[[int, int], None]) -> None:
        self._todo = list(actions)
        self._pid_of = pid_of
        self._log = log
        self._clock = clock
        self._send = send
        self._lock = threading.Lock()
        self.stopped: set[str] = set()
        self.now_s = 0.0  # latest truth stamp seen [s]

    def pending(self) -> bool:
        """True while some action is still to come."""
        with self._lock:
            return bool(self._todo)

    def on_truth(self, stamp: float) -> None:
        with self._lock:
            self.now_s = max(self.now_s, stamp)
            due = [a for a in self._todo if a.at_s <= stamp + 1e-9]
            if not due:
                return
            self._todo = [a for a in self._todo if a.at_s > stamp + 1e-9]
            for a in due:
                self._do(a, stamp)

    def _do(self, a: ProcessAction, stamp: float) -> None:
        name = f"robot-{a.robot}"
        pid = self._pid_of(a.robot)
        if pid is None:
            log.info("fault %d: %s of %s at t=%.3f s skipped: the process is not running",
                     a.fault_index, a.action, name, stamp)
            return
        self._log.sent(name, a.action, self._clock(), stamp, a.fault_index)
        try:
            self._send(pid, SIGNALS[a.action])
        except ProcessLookupError:
            log.info("fault %d: %s of %s: the process had already exited", a.fault_index,
                     a.action, name)
            return
        if a.action == "stop":
            self.stopped.add(a.robot)
        elif a.action == "cont":
            self.stopped.discard(a.robot)

    def release_all(self) -> None:
        """SIGCONT every process still stopped (end of run)."""
        with self._lock:
            for rid in list(self.stopped):
                pid = self._pid_of(rid)
                if pid is not None:
                    with contextlib.suppress(ProcessLookupError):
                        self._send(pid, signal.SIGCONT)
            self.stopped.clear()


class Supervisor:
    """Deaths and restarts of robot processes during the run, and who leads each group.

    Liveliness events arrive from a Zenoh thread (`on_token`), exits from the main loop
    (`handle_deaths`). `sim_now()` gives the latest simulated time [s] the orchestrator's
    ground-truth subscriber has seen; the kill/freeze clock may be ahead of it."""

    def __init__(self, scenario: Scenario, policy: RestartPolicy, children: Children,
                 sim_now: Callable[[], float]) -> None:
        self._sc = scenario
        self.policy = policy
        self._children = children
        self._sim_seen = sim_now
        self._lock = threading.Lock()
        self.deaths = DeathLog()
        self.proc_faults = ProcessFaultExecutor(
            process_actions(scenario.faults), children.robot_pid, self.deaths, time.monotonic,
            os.kill,
        )
        self.restarts: dict[str, int] = {}
        self._rejoining: dict[str, float] = {}  # name -> wall time of its restart
        self._put_wall: dict[str, float] = {}  # name -> wall time of its latest token PUT
        self._running = False
        self._dead_robots: set[str] = set()
        self.leaders: dict[str, str | None] = {g.id: g.leader for g in scenario.groups}
        self.leader_changes: list[dict[str, Any]] = []

    def begin(self) -> None:
        """The run started: robot deaths count from now."""
        self._running = True

    def end(self) -> None:
        """The run is stopping: continue every frozen process (it could not hear stop)."""
        self._running = False
        self.proc_faults.release_all()

    def sim_now(self) -> float:
        """Latest simulated time [s] seen by either truth subscriber (the faults' clock does
        not lag)."""
        return max(self._sim_seen(), self.proc_faults.now_s)

    def on_token(self, name: str, gone: bool, wall: float, sim: float) -> None:
        """A liveliness token PUT (gone False) or DELETE at wall time `wall` [s] and
        simulated time `sim` [s]. Zenoh thread."""
        with self._lock:
            if not gone:
                self._put_wall[name] = wall
        sim = max(sim, self.proc_faults.now_s)
        if self._running and name.startswith("robot-"):
            self._robot_liveliness(name, gone, sim)

    def _robot_liveliness(self, name: str, gone: bool, sim: float) -> None:
        """A robot's token vanished (detection, with its latency) or came back; the leader
        of every group follows the same rule as the robots (leader.election)."""
        rid = name.removeprefix("robot-")
        with self._lock:
            if gone:
                self.deaths.token_gone(name, time.monotonic(), sim)
                self._dead_robots.add(rid)
            else:
                self._dead_robots.discard(rid)
            if self._sc.controller.inter_group != "leaders":
                return
            for g in self._sc.groups:
                new = elect_leader(g, self._dead_robots, self._sc.robot.lookahead_m)
                if new != self.leaders[g.id]:
                    self.leader_changes.append({"group": g.id, "from": self.leaders[g.id],
                                                "to": new, "sim_time_s": round(sim, 6)})
                    self.leaders[g.id] = new

    def handle_deaths(self, dead: list[Child]) -> list[Child]:
        """Restart dead robots as the policy says; a robot killed by a kill fault and not
        restarted stays dead (the run goes on). Returns the deaths that fail the run."""
        fatal = []
        sim = self.sim_now()
        for ch in dead:
            if ch.name.startswith("robot-"):
                n = self.restarts.get(ch.name, 0)
                if self.policy.should_restart(ch.exit_code or 0, n):
                    print(f"\n{ch.name} died ({ch.why}) at t={sim:.2f} s: restarting "
                          f"({n + 1}/{self.policy.max_restarts})", file=sys.stderr)
                    self.restarts[ch.name] = n + 1
                    self.deaths.restarted(ch.name, sim, ch.exit_code, ch.why)
                    with self._lock:
                        self._rejoining[ch.name] = time.monotonic()
                    self._children.respawn(ch)
                    continue
                if ch.name in self.deaths.killed:
                    print(f"\n{ch.name} killed by a fault at t={sim:.2f} s (not restarted: "
                          f"--restart {self.policy.mode})", file=sys.stderr)
                    continue
            fatal.append(ch)
        return fatal

    def rejoined(self) -> list[str]:
        """Restarted robots whose new token is up, each returned once (they need their own
        Control(start); the others ignore a second start)."""
        with self._lock:
            up = [n for n, t in self._rejoining.items() if self._put_wall.get(n, -1.0) > t]
            for name in up:
                del self._rejoining[name]
        return up

    def survival(self, metrics: Mapping[str, ProcessMetrics]) -> Survival:
        """report.json's faults.survival."""
        return survival_report(self._sc, metrics, self.deaths.summary(), self.leader_changes,
                               self.policy.mode)
