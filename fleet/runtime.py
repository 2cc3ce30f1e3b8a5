"""What every fleet process shares: its configuration, its command line (`run_cli`), logging,
signal handling, the control topic, liveliness and the final metrics message. Process
modules build on `ProcessRuntime`.

A process module looks like::

    def main(config: ProcessConfig) -> int:
        with ProcessRuntime(config, role="plant") as rt:
            ...declare publishers/subscribers on rt.node...
            rt.ready([publishers that must match])   # liveliness token
            rt.wait_start()
            while not rt.stopping: ...
            rt.publish_metrics(samples=..., counters=..., extra=...)
        return 0

    def cli(argv=None) -> int:   # the only place that parses arguments
        return run_cli("plant_sim", main, argv)
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import FrameType, TracebackType
from typing import Any, Literal, NoReturn, TypeVar

import zenoh

from fleet.errors import ConfigError, FleetError
from fleet.faults import FaultInjector, injector_for
from fleet.net import (
    Mailbox,
    Node,
    Publisher,
    ZenohEndpoints,
    load_credentials,
    open_session,
    wait_matching,
)
from fleet.net.acl import INJECT
from fleet.net.publog import PublishLog
from fleet.options import (
    MAX_RATE_FACTOR,
    MAX_TIMEOUT_S,
    check_endpoint,
    check_number,
    check_out_dir,
    check_run_id,
)
from fleet.scenario import Scenario, scenario_from_resolved_json, validate_fault
from fleet.scenario.load import check_nesting
from fleet.wire.checks import control_check
from fleet.wire.keys import ORCHESTRATOR, Category, Keys
from fleet.wire.messages import Control, ProcessMetrics

log = logging.getLogger(__name__)

Mode = Literal["lockstep", "realtime"]
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
# Zenoh's own log (to stdout, which the orchestrator sends to the same file as stderr) when
# RUST_LOG does not say otherwise: errors only, so that a normal run's log stays as it was.
ZENOH_LOG_DEFAULT = "error"
# A resolved scenario is read no further than this [bytes] (the routes and derived values of
# a 512-robot fleet are well under it; /dev/zero or a FIFO must not fill memory).
MAX_RESOLVED_BYTES = 16 << 20

C = TypeVar("C")


@dataclass(frozen=True)
class ProcessConfig:
    """Configuration of one fleet process.

    scenario_json: path of the resolved scenario (written by the orchestrator);
    ident: robot id for robot processes, None otherwise; lockstep_timeout_s: how long a
    lockstep wait may block before the process treats the peer as lost; identity: path of
    this process's own identity file (its usrpwd user and password, written mode 0600 in
    the run directory by the orchestrator: docs/SECURITY.md), None for a run without
    authentication (`run --insecure`). A path, not the secret: a forked or exec'd child
    reads it itself, and the password is never on a command line."""

    run: str
    scenario_json: str
    endpoints: ZenohEndpoints
    mode: Mode = "lockstep"
    rate_factor: float = 1.0
    ident: str | None = None
    lockstep_timeout_s: float = 10.0
    extra: dict[str, Any] = field(default_factory=dict)
    identity: str | None = None
    # directory of the publish logs the recording is made from (fleet.net.publog): every
    # message this process puts is appended to its own file there; None: no log
    publish_log: str | None = None

    def load_scenario(self) -> Scenario:
        """The resolved scenario; ConfigError if the file cannot be read or `ident` names no
        robot of it (ScenarioError if it is not a valid resolved scenario)."""
        where = f"--scenario-json {self.scenario_json}"
        try:
            with open(self.scenario_json, "rb") as f:  # no further than the bound
                text = f.read(MAX_RESOLVED_BYTES + 1).decode()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{where}: cannot read: {exc}") from exc
        if len(text) > MAX_RESOLVED_BYTES:
            raise ConfigError(f"{where}: larger than {MAX_RESOLVED_BYTES} bytes: not a "
                              "resolved scenario")
        check_nesting(text, where)  # json recurses once per level, as tomllib does
        scenario = scenario_from_resolved_json(text, source=self.scenario_json)
        ids = scenario.robot_ids()
        if self.ident is not None and self.ident not in ids:
            raise ConfigError(
                f"--id {self.ident}: no such robot in {self.scenario_json} (robots: "
                f"{', '.join(ids)})"
            )
        return scenario


class CliParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise ConfigError (one line, exit 2 through
    `run_cli`) instead of printing the usage and exiting."""

    def error(self, message: str) -> NoReturn:
        raise ConfigError(message)


def add_process_arguments(p: argparse.ArgumentParser, *, with_ident: bool = False) -> None:
    """The options every fleet process takes (`config_from_args` reads them)."""
    p.add_argument("--run", required=True, help="run id (one key chunk)")
    p.add_argument("--scenario-json", required=True, help="resolved scenario JSON file")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--rate-factor", type=float, default=1.0)
    p.add_argument("--lockstep-timeout", type=float, default=10.0)
    p.add_argument("--zenoh-mode", choices=["client", "peer", "router"], default="client")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--identity", default=None, metavar="FILE",
                   help="this process's identity file (Zenoh usrpwd user and password)")
    p.add_argument("--log-level", choices=LOG_LEVELS, default="WARNING", type=str.upper,
                   help="threshold of this process's log (stderr) [default WARNING]; "
                   "Zenoh's own log follows RUST_LOG")
    p.add_argument("--publish-log", default=None, metavar="DIR",
                   help="append every message this process publishes to its own file in "
                   "DIR (fleet.net.publog; the recorder reads them)")
    if with_ident:
        p.add_argument("--id", required=True, dest="ident")


def config_from_args(args: argparse.Namespace) -> ProcessConfig:
    """The ProcessConfig of parsed process options; ConfigError for a value out of range."""
    check_run_id(args.run, "--run")
    for opt in ("connect", "listen"):
        for ep in getattr(args, opt):
            check_endpoint(ep, f"--{opt}")
    check_number(args.rate_factor, "--rate-factor", low=0.0, high=MAX_RATE_FACTOR,
                 low_open=True)
    check_number(args.lockstep_timeout, "--lockstep-timeout", low=0.0, high=MAX_TIMEOUT_S,
                 low_open=True)
    if getattr(args, "publish_log", None) is not None:
        check_out_dir(args.publish_log, "--publish-log")
    return ProcessConfig(
        run=args.run,
        scenario_json=args.scenario_json,
        endpoints=ZenohEndpoints(
            mode=args.zenoh_mode, connect=tuple(args.connect), listen=tuple(args.listen)
        ),
        mode=args.mode,
        rate_factor=args.rate_factor,
        ident=getattr(args, "ident", None),
        lockstep_timeout_s=args.lockstep_timeout,
        identity=getattr(args, "identity", None),
        publish_log=getattr(args, "publish_log", None),
    )


def setup_logging(level: str) -> None:
    """This process's `logging` to stderr at `level` (one of LOG_LEVELS), and Zenoh's log
    from RUST_LOG (else ZENOH_LOG_DEFAULT). The orchestrator sends a child's stderr and
    stdout to its log file in the run directory."""
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    zenoh.init_log_from_env_or(ZENOH_LOG_DEFAULT)


def _one_line(text: str) -> str:
    """A message as one line (a validation error can span several)."""
    return "; ".join(line.strip() for line in text.splitlines() if line.strip()) or "error"


def run_parsed(
    prog: str,
    parser: argparse.ArgumentParser,
    to_config: Callable[[argparse.Namespace], C],
    main: Callable[[C], int],
    argv: Sequence[str] | None = None,
) -> int:
    """`run_cli` for a process with its own options: parse `argv` with `parser` (a
    CliParser with `add_process_arguments`), set up logging, build the config with
    `to_config` and run `main`. Returns main's exit code; a FleetError anywhere (a bad
    argument, an unreadable scenario, a Zenoh session that cannot open) is one line
    `<prog>: <message>` on stderr and its exit code (2 for bad input), never a traceback."""
    try:
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help: argparse printed it
            return exc.code if isinstance(exc.code, int) else 0
        setup_logging(args.log_level)
        return main(to_config(args))
    except FleetError as exc:
        # a log on a full disk cannot take the line: the exit code still says what failed
        with contextlib.suppress(OSError):
            print(f"{prog}: {_one_line(str(exc))}", file=sys.stderr, flush=True)
        return exc.exit_code


def run_cli(
    prog: str,
    main: Callable[[ProcessConfig], int],
    argv: Sequence[str] | None = None,
    *,
    with_ident: bool = False,
) -> int:
    """The command line of a fleet process: the common options (plus `--id` with
    `with_ident`), then `main(config)`; see `run_parsed` for the error handling."""
    parser = CliParser(prog=prog)
    add_process_arguments(parser, with_ident=with_ident)
    return run_parsed(prog, parser, config_from_args, main, argv)


class ProcessRuntime:
    """Session, node, mailbox, signals and control topic of one process (context manager).

    `stopping` becomes true on Control(stop), SIGINT, SIGTERM or when the orchestrator's
    liveliness token goes (it was killed, or its router went away: an orphan must not run
    on, and its stop still writes its metrics and, for the recorder, a finalised file);
    `mailbox` is notified then, so a worker blocked in a wait returns promptly."""

    def __init__(self, config: ProcessConfig, role: str, name: str | None = None) -> None:
        self.config = config
        self.role = role
        self.name = name or (role if config.ident is None else f"{role}-{config.ident}")
        self.keys = Keys(config.run)
        self.mailbox = Mailbox()
        self._stop = threading.Event()
        self._start = threading.Event()
        self._acked = threading.Event()  # the orchestrator has our final metrics
        self._orphaned = threading.Event()  # the orchestrator's token went
        self.start_payload: dict[str, Any] = {}
        self.control_messages: list[Control] = []
        self.faults: FaultInjector | None = None
        self._fault_scenario: Scenario | None = None
        self.node: Node
        self._metrics_pub: Publisher | None = None
        self._old_handlers: dict[int, Any] = {}

    # -- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> ProcessRuntime:
        ident = self.config.identity
        cred = load_credentials(ident) if ident is not None else None
        if cred is not None and cred.user != self.name:
            # the router's policy is per identity: under another's, every put would be
            # dropped in silence
            raise ConfigError(f"--identity {ident}: the identity of {cred.user!r}, not of "
                              f"this process ({self.name!r})")
        session = open_session(self.config.endpoints, cred)
        self.node = Node(self.name, self.role, session, self.keys)
        if self.config.publish_log is not None:
            self.node.publish_log = PublishLog(self.config.publish_log, self.name)
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        # control from the orchestrator or `orchestrator.py inject`, acks from the
        # orchestrator only (the router's policy allows no one else to write them either)
        self.node.subscribe(
            self.keys.control(), Control, Category.CONTROL, "orchestrator", self._on_control,
            check=control_check((ORCHESTRATOR, INJECT)),
        )
        self.node.subscribe(
            self.keys.ack(), Control, Category.SHUTDOWN, "orchestrator", self._on_control,
            check=control_check((ORCHESTRATOR,)),
        )
        self._metrics_pub = self.node.publisher(
            self.keys.metrics(self.name), Category.METRICS, "orchestrator"
        )
        # history: a token that went before this subscription is simply never seen (the
        # orchestrator starts every child after declaring its own)
        self.node.watch_liveliness(
            self.keys.orchestrator_alive(), self._on_orchestrator, history=True
        )
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self.node.close()
        if self.node.publish_log is not None:
            self.node.publish_log.close()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._stop.set()
        self._start.set()
        self.mailbox.notify()

    def _on_orchestrator(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        if not self._orphaned.is_set():
            log.warning("%s: the orchestrator's liveliness token went: stopping", self.name)
        self._orphaned.set()
        self._acked.set()  # nobody is left to acknowledge the final metrics
        self._stop.set()
        self._start.set()
        self.mailbox.notify()

    @property
    def orphaned(self) -> bool:
        """True once the orchestrator's liveliness token has gone."""
        return self._orphaned.is_set()

    def _on_control(self, msg: Control) -> None:
        if msg.command == "start":
            self.start_payload = dict(msg.payload)
            self._start.set()
        elif msg.command == "stop":
            self._stop.set()
            self._start.set()
        elif msg.command == "ack":
            if self.name in msg.payload.get("names", ()):
                self._acked.set()
        else:
            if msg.command == "fault":
                self._inject(msg)
            self.control_messages.append(msg)
            self.mailbox.push_event(msg)
        self.mailbox.notify()

    def install_faults(self, scenario: Scenario) -> FaultInjector:
        """Filter every subscription of this process through the scenario's faults (see
        fleet.faults); Control(fault) messages add faults at run time from then on."""
        inj = injector_for(scenario, self.name)
        self._fault_scenario = scenario
        self.faults = inj
        self.node.fault_filter = inj
        return inj

    def _inject(self, msg: Control) -> None:
        """A fault injected at run time (orchestrator.py inject): validated against the
        scenario, applied from the latest simulated time this process has seen."""
        if self.faults is None or self._fault_scenario is None:
            return
        try:
            fault = validate_fault(self._fault_scenario, msg.payload)
        except FleetError as exc:
            log.warning("%s: injected fault rejected: %s", self.name, exc)
            return
        self.faults.add(fault, start_s=self.faults.now_s)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def request_stop(self) -> None:
        self._stop.set()
        self.mailbox.notify()

    def ready(
        self, publishers: Sequence[Publisher] = (), timeout_s: float = 5.0
    ) -> list[Publisher]:
        """Wait (bounded) until `publishers` match their subscribers, then declare liveliness.
        Returns the publishers that never matched (the caller decides if that matters)."""
        # in slices: a stop (the orchestrator gone during start-up) ends the wait
        deadline = time.monotonic() + timeout_s
        unmatched = list(publishers)
        while unmatched and not self.stopping and (left := deadline - time.monotonic()) > 0:
            unmatched = wait_matching(unmatched, min(0.1, left))
        if unmatched and self.config.identity is not None and not self.stopping:
            # a router under the run's policy tells a publisher of no subscriber it does not
            # allow, and drops its puts in silence: say so where the symptom shows
            log.warning("%s: no subscriber matched %s within %.0f s; under the run's access "
                        "policy (docs/SECURITY.md) a key it does not allow never matches",
                        self.name, [p.key for p in unmatched], timeout_s)
        self.node.declare_alive()
        return unmatched

    def wait_start(self, timeout_s: float | None = None) -> bool:
        """Block until Control(start) (or stop). Returns False on timeout."""
        return self._start.wait(timeout_s)

    def wait_stop(self, timeout_s: float) -> bool:
        return self._stop.wait(timeout_s)

    def publish_metrics(
        self,
        *,
        samples: dict[str, list[float]] | None = None,
        counters: dict[str, int] | None = None,
        extra: dict[str, Any] | None = None,
        stamp: float = 0.0,
        ack_timeout_s: float = 2.0,
    ) -> None:
        """Publish this process's final account on its metrics key and wait (at most
        ack_timeout_s) for the orchestrator to acknowledge it."""
        if self._metrics_pub is None:
            return
        msg = ProcessMetrics(
            seq=self._metrics_pub.next_seq(),
            stamp=stamp,
            sender=self.name,
            name=self.name,
            role=self.role,
            pid=os.getpid(),
            traffic=self.node.traffic(),
            samples=samples or {},
            counters={**(counters or {}), "max_rss_kb": _max_rss_kb()},
            extra={**(extra or {}),
                   **({"faults": self.faults.stats()} if self.faults is not None else {}),
                   # messages dropped at decode and failed callbacks: key -> reason -> n
                   "rejected": self.node.rejected(),
                   **self._publish_log_error()},
        )
        self._metrics_pub.put(msg)
        # Closing the session right after the put could lose the message in flight; the
        # orchestrator acknowledges what it received (bounded wait: it may be gone).
        self._acked.wait(ack_timeout_s)


    def _publish_log_error(self) -> dict[str, Any]:
        """{"publish_log": {"error", "lost"}} when the publish log stopped (a full disk)."""
        plog = self.node.publish_log
        if plog is None or not plog.error:
            return {}
        return {"publish_log": {"error": plog.error, "lost": plog.lost}}


def _max_rss_kb() -> int:
    """Peak resident memory of this process [KiB]: VmHWM of /proc/self/status.

    Not getrusage's ru_maxrss: Linux carries that across fork+exec, so every child would
    report the orchestrator's peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
