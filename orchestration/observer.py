"""What the orchestrator sees of a run: its own Zenoh session (the embedded router, or a
client of the routers given with --connect), the liveliness tokens, the processes' final
metrics, ground truth (fed to the safety monitor and the figures' hooks), faults injected at
run time, and the control messages it sends.

Zenoh callbacks only store what arrived (under `Seen.lock`) and wake the main loop
(`Seen.changed`); the main thread evaluates (`drain_truth`).
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from analysis.safety import SafetyMonitor, SafetySample
from fleet.errors import FleetError
from fleet.faults import AnyFault, format_spec
from fleet.net import Credentials, Node, ZenohEndpoints, free_loopback_port, open_session
from fleet.net.acl import INJECT
from fleet.net.publog import PublishLog
from fleet.scenario import Scenario, validate_fault
from fleet.wire.checks import Bounds, TickClock, control_check, metrics_check, truth_check
from fleet.wire.keys import ORCHESTRATOR, Category, Keys
from fleet.wire.messages import Control, ProcessMetrics, TrafficCount, Truth, encode
from orchestration.security import RunAccess

log = logging.getLogger(__name__)

# name, gone (DELETE), wall time [s], latest simulated time [s]
TokenHandler = Callable[[str, bool, float, float], None]


@dataclass
class Seen:
    """What the orchestrator's callbacks learn (Zenoh threads write, the main loop reads)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    alive: set[str] = field(default_factory=set)
    ever_alive: set[str] = field(default_factory=set)
    # Each process's first valid account after Control(stop) (its final one), else its first
    # valid one from before (a process that failed during the run): never "last wins", so
    # a stolen identity cannot replace the genuine account once it is in (issue 22). Later
    # ones are counted in `duplicates`, a wrong pid in `wrong_pid`.
    metrics: dict[str, ProcessMetrics] = field(default_factory=dict)
    early: dict[str, ProcessMetrics] = field(default_factory=dict)
    stop_sent: bool = False
    duplicates: dict[str, int] = field(default_factory=dict)
    wrong_pid: dict[str, int] = field(default_factory=dict)
    final: Truth | None = None
    last_truth: Truth | None = None
    # truths not yet fed to the safety monitor (drained by the main loop in batches)
    pending_truth: list[Truth] = field(default_factory=list)
    first_truth_wall: float | None = None  # [monotonic s]
    final_wall: float | None = None  # final Truth received [monotonic s]
    changed: threading.Event = field(default_factory=threading.Event)


class FaultClock:
    """Ground-truth stamps for the kill/freeze faults, off a session of their own: the main
    truth callback (safety monitor, figures) can lag the plant by a second of simulated time
    under load, which would put the kill that much late (measured: 1.3 s).

    A stamp that cannot be read or acted on is logged (the first one with its traceback)
    and counted in `failures`: a fault that never fires must not go unnoticed."""

    def __init__(self, on_stamp: Callable[[float], None]) -> None:
        self._on_stamp = on_stamp
        self._lock = threading.Lock()
        self.failures = 0
        self.first_error: str | None = None
        self._session: zenoh.Session | None = None

    def open(self, endpoints: ZenohEndpoints, keys: Keys,
             credentials: Credentials | None = None) -> None:
        """Subscribe to the run's ground truth on a new client session (as the
        orchestrator's identity `credentials` under a run's access policy)."""
        self._session = open_session(ZenohEndpoints(mode="client", connect=endpoints.connect),
                                     credentials)
        self._session.declare_subscriber(
            keys.truth(), lambda sample: self.handle(sample.payload.to_bytes()))

    def handle(self, payload: bytes) -> None:
        """One ground-truth message (JSON with a `stamp` [s]). Zenoh thread: never raises."""
        try:
            self._on_stamp(float(json.loads(payload)["stamp"]))
        except Exception as exc:  # log and count: the run goes on, the summary says so
            with self._lock:
                self.failures += 1
                first = self.first_error is None
                if first:
                    self.first_error = repr(exc)
            if first:
                log.exception("kill/freeze fault clock: ground truth not handled")
            else:
                log.debug("kill/freeze fault clock: ground truth not handled: %r", exc)

    def close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # closing at exit: nothing left to lose but the message
                log.debug("fault clock session did not close cleanly", exc_info=True)
            self._session = None


class Observer:
    """The orchestrator's Zenoh node and what it observed of the run."""

    def __init__(self, scenario: Scenario, keys: Keys, on_token: TokenHandler) -> None:
        self.sc = scenario
        self.keys = keys
        self.state = Seen()
        self.monitor = SafetyMonitor(scenario)
        self.on_truth_hooks: list[Callable[[Truth], None]] = []
        self.last_sample: SafetySample | None = None
        # faults injected at run time (orchestrator.py inject) and the sim time they arrived
        self.injected: list[tuple[AnyFault, float]] = []
        self.own_traffic: list[TrafficCount] | None = None
        # the orchestrator's own rejected messages (key -> reason -> n), set by close()
        self.rejected: dict[str, dict[str, int]] = {}
        self.fault_clock: FaultClock | None = None
        self._on_token = on_token
        self._node: Node | None = None
        self._live_sub: Any = None
        self.access: RunAccess | None = None
        self._pid_of: Callable[[str], int | None] = lambda _name: None

    # -- Zenoh --------------------------------------------------------------------------
    def open(self, connect: tuple[str, ...], listen: tuple[str, ...],
             access: RunAccess | None = None) -> ZenohEndpoints:
        """Open the orchestrator's session and subscriptions; returns the endpoints the
        children connect to. `access`: the run's identities and policy (None: no
        authentication, `run --insecure`): the embedded router enforces it; with
        `connect` the orchestrator is a client under its own identity."""
        self.access = access
        cred = access.credentials(ORCHESTRATOR) if access is not None else None
        if connect:
            own = ZenohEndpoints(mode="client", connect=connect)
            endpoints = ZenohEndpoints(mode="client", connect=connect)
            session = open_session(own, cred)
        else:
            ep = f"tcp/127.0.0.1:{free_loopback_port()}"
            own = ZenohEndpoints(mode="router", listen=(ep, *listen))
            endpoints = ZenohEndpoints(mode="client", connect=(ep,))
            session = open_session(own, access=access.router if access is not None else None)
        node = self._node = Node("orchestrator", "orchestrator", session, self.keys)
        self._live_sub = session.liveliness().declare_subscriber(
            self.keys.alive_all(), self._on_alive, history=True
        )
        # every message is checked at decode (fleet.wire.checks): a Truth must list the
        # scenario's robots, in the field, at the orchestrator's clock (the last truth
        # accepted); metrics are subscribed per process by `expect`.
        b = Bounds.from_scenario(self.sc)
        node.subscribe(self.keys.truth(), Truth, Category.TRUTH, "plant", self._on_truth,
                       check=truth_check(b, TickClock(b.max_tick)))
        self._ctl_pub = node.publisher(self.keys.control(), Category.CONTROL, "all")
        self._ack_pub = node.publisher(self.keys.ack(), Category.SHUTDOWN, "all")
        node.subscribe(self.keys.control(), Control, Category.CONTROL, "inject",
                       self._on_control, check=control_check((ORCHESTRATOR, INJECT)))
        node.declare_alive()
        return endpoints

    def log_publishes(self, directory: Path) -> None:
        """Log what this node publishes (Control, acks) for the recording, and the faults
        injected at run time that it receives (fleet.net.publog): the recorder reads the
        logs instead of subscribing (recorder.logs_intake). After `open`."""
        if self._node is None:
            raise RuntimeError("Observer.log_publishes before open")
        self._node.publish_log = PublishLog(directory, ORCHESTRATOR)

    def expect(self, processes: dict[str, str | None],
               pid_of: Callable[[str], int | None] | None = None) -> None:
        """Accept the final metrics of these processes (name -> role, None: any role),
        each only on its own key and naming itself (fleet.wire.checks.metrics_check):
        one process cannot pass its account off as another's. Metrics are not counted as
        traffic (they are the account itself). `pid_of(name)`: the pid of a process this
        orchestrator launched (None: not known, e.g. --external); an account naming
        another pid is refused. Call once, before the children start."""
        node = self._node
        if node is None:
            raise RuntimeError("Observer.expect before open")
        if pid_of is not None:
            self._pid_of = pid_of
        b = Bounds.from_scenario(self.sc)
        for name, role in processes.items():
            node.subscribe(self.keys.metrics(name), ProcessMetrics, Category.METRICS, name,
                           self._on_metrics, check=metrics_check(b, name, role), count=False)

    def subscribe_raw(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """One more plain subscription on the orchestrator's session, after `open` (the
        live view's telemetry); undeclared by `close`."""
        if self._node is None:
            raise RuntimeError("Observer.subscribe_raw before open")
        self._node.subscribe_raw(key, callback)

    def open_fault_clock(self, endpoints: ZenohEndpoints,
                         on_stamp: Callable[[float], None]) -> None:
        self.fault_clock = FaultClock(on_stamp)
        access = self.access
        self.fault_clock.open(endpoints, self.keys,
                              access.credentials(ORCHESTRATOR) if access is not None else None)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        st = self.state
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        gone = sample.kind == zenoh.SampleKind.DELETE
        with st.lock:
            if gone:
                st.alive.discard(name)
            else:
                st.alive.add(name)
                st.ever_alive.add(name)
            wall = time.monotonic()
            sim = st.last_truth.stamp if st.last_truth is not None else 0.0
        self._on_token(name, gone, wall, sim)
        st.changed.set()

    def _on_metrics(self, m: ProcessMetrics) -> None:
        st = self.state
        pid = self._pid_of(m.name)
        with st.lock:
            if pid is not None and m.pid != pid:
                st.wrong_pid[m.name] = st.wrong_pid.get(m.name, 0) + 1
                return
            kept = st.metrics if st.stop_sent else st.early
            if m.name in kept:
                st.duplicates[m.name] = st.duplicates.get(m.name, 0) + 1
                return
            kept[m.name] = m
        st.changed.set()

    def _on_truth(self, msg: Truth) -> None:
        st = self.state
        with st.lock:
            st.pending_truth.append(msg)
            st.last_truth = msg
            if st.first_truth_wall is None:
                st.first_truth_wall = time.monotonic()
            if msg.final:
                st.final = msg
                st.final_wall = time.monotonic()
        if msg.final:
            st.changed.set()

    def _on_control(self, msg: Control) -> None:
        """Record a fault injected at run time, from the latest simulated time (report)."""
        if msg.command != "fault":
            return
        plog = self._node.publish_log if self._node is not None else None
        if plog is not None and msg.sender != ORCHESTRATOR:
            # `orchestrator.py inject` is no fleet process: its fault is recorded where it
            # is received
            plog.append(self.keys.control(), encode(msg), msg.stamp)
        try:
            fault = validate_fault(self.sc, msg.payload)
        except FleetError as exc:
            print(f"\ninjected fault rejected: {exc}", file=sys.stderr)
            return
        with self.state.lock:
            now = self.state.last_truth.stamp if self.state.last_truth is not None else 0.0
            self.injected.append((fault, float(now)))
        print(f"\ninjected at t={now:.2f} s: {format_spec(fault)}", file=sys.stderr)

    # -- main thread ----------------------------------------------------------------------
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

    def sim_now(self) -> float:
        """The latest ground-truth stamp received [s] (0 before the first)."""
        with self.state.lock:
            return self.state.last_truth.stamp if self.state.last_truth is not None else 0.0

    def last_truth(self) -> Truth | None:
        with self.state.lock:
            return self.state.last_truth

    def final(self) -> Truth | None:
        with self.state.lock:
            return self.state.final

    def missing(self, want: set[str]) -> set[str]:
        """The names in `want` whose liveliness token is not up."""
        with self.state.lock:
            return want - self.state.alive

    def metrics(self, final_only: bool = False) -> dict[str, ProcessMetrics]:
        """A copy of the metrics received so far, by process name: each process's final
        account (the first after Control(stop)), else (unless `final_only`) its first
        account from before the stop."""
        with self.state.lock:
            if final_only:
                return dict(self.state.metrics)
            return {**self.state.early, **self.state.metrics}

    def wait(self, timeout_s: float) -> None:
        """Block until a callback reports something or timeout_s [s] passes."""
        self.state.changed.wait(timeout_s)
        self.state.changed.clear()

    def wake(self) -> None:
        self.state.changed.set()

    def control(self, command: Literal["start", "stop", "fault", "ack"], **payload: Any) -> None:
        if command == "stop":
            with self.state.lock:  # before the put: every answer to it is a final account
                self.state.stop_sent = True
        msg = Control(seq=self._ctl_pub.next_seq(), stamp=0.0, sender="orchestrator",
                      command=command, payload=payload)
        self._ctl_pub.put(msg)

    def ack(self, names: list[str]) -> None:
        """Tell processes their metrics arrived (they wait for this before closing their
        sessions: fleet/runtime.py)."""
        self._ack_pub.put(Control(seq=self._ack_pub.next_seq(), stamp=0.0,
                                  sender="orchestrator", command="ack",
                                  payload={"names": names}))

    def close(self) -> None:
        if self.fault_clock is not None:
            self.fault_clock.close()  # kept: its failure count goes into the summary
        if self._node is not None:
            self.own_traffic = self._node.traffic()
            self.rejected = self._node.rejected()
            with self.state.lock:
                for reason, counts in (("duplicate", self.state.duplicates),
                                       ("pid", self.state.wrong_pid)):
                    for name, n in counts.items():
                        by = self.rejected.setdefault(self.keys.metrics(name), {})
                        by[reason] = by.get(reason, 0) + n
            try:
                self._live_sub.undeclare()
            except Exception:  # closing at exit: nothing left to lose but the message
                log.debug("liveliness subscriber did not undeclare cleanly", exc_info=True)
            self._node.close()
            if self._node.publish_log is not None:
                self._node.publish_log.close()
            self._node = None
