"""`orchestrator.py inject`: apply a fault to a fleet that is already running (realtime).

Connects to the run's Zenoh router, checks that the run exists (the orchestrator's
liveliness token), validates the SPEC (fleet.faults.parse_spec; against the scenario too when
given), reads the run's simulated time off its ground truth, and publishes Control(fault)
with an absolute window (`at`/`for` count from that moment) on the control key. Every process
adds the fault to its filter from the latest simulated time it has seen; the orchestrator
records it for the report (docs/FAULTS.md).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass

import zenoh
from pydantic import TypeAdapter, ValidationError

from fleet.errors import ConfigError, ScenarioError, TransportError
from fleet.faults import Fault, format_spec, parse_spec
from fleet.net import Node, ZenohEndpoints, load_credentials, open_session, wait_matching
from fleet.net.acl import INJECT
from fleet.scenario import validate_fault
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import Control, Truth, decode

# How long to wait for the run's processes to be matched by the control publisher [s].
_MATCH_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class InjectConfig:
    """connect: router endpoints of the run (its `run --listen`); run: the run id; spec: the
    fault in the compact syntax; scenario: optional scenario file to validate against."""

    connect: tuple[str, ...]
    run: str
    spec: str
    scenario: str | None = None
    # the run's inject identity file (DIR/zenoh/inject.json5); None: a run --insecure
    identity: str | None = None


def _sim_time(session: zenoh.Session, keys: Keys, timeout_s: float = 3.0) -> float:
    """The run's current simulated time [s]: the stamp of the next ground-truth message."""
    got: list[float] = []
    ev = threading.Event()

    def on_truth(sample: zenoh.Sample) -> None:
        if not got:
            got.append(decode(Truth, sample.payload.to_bytes(), key=keys.truth()).stamp)
            ev.set()

    sub = session.declare_subscriber(keys.truth(), on_truth)
    try:
        if not ev.wait(timeout_s):
            raise TransportError(f"run {keys.run!r}: no ground truth within {timeout_s} s "
                                 "(is it running, in realtime mode?)")
    finally:
        sub.undeclare()
    return got[0]


def main(cfg: InjectConfig) -> int:
    """Publish the fault; 0 on success, FleetError (exit 2/5) on bad input or no run."""
    if not cfg.connect:
        raise ConfigError("inject: --connect ENDPOINT is required (the run's --listen)")
    data = parse_spec(cfg.spec)
    if cfg.scenario is not None:
        from fleet.scenario import load_scenario

        fault = validate_fault(load_scenario(cfg.scenario), {"spec": cfg.spec}, "--fault")
    else:
        try:
            fault = TypeAdapter(Fault).validate_python(data)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"][1:]) or "spec"
            raise ScenarioError(f"--fault {cfg.spec!r}: {where}: {err['msg']}") from None
    keys = Keys(cfg.run)
    cred = load_credentials(cfg.identity) if cfg.identity is not None else None
    try:
        session = open_session(ZenohEndpoints(mode="client", connect=cfg.connect), cred)
    except TransportError as exc:
        hint = ("" if cred is not None else "; a run without --insecure admits only its "
                "identities: give --identity RUN_DIR/zenoh/inject.json5")
        raise TransportError(f"{exc}{hint}") from None
    node = Node(INJECT, INJECT, session, keys)
    try:
        replies = list(session.liveliness().get(keys.alive("orchestrator"), timeout=3.0))
        if not any(r.ok is not None for r in replies):
            raise TransportError(f"no run {cfg.run!r} behind {list(cfg.connect)} "
                                 "(is `orchestrator.py run --run-id ... --listen ...` up?)")
        # `at`/`for` of an injected fault count from now: read the run's simulated time off
        # its ground truth and send an absolute window, so that every process applies the
        # same one (each process's own clock lags or leads by a tick).
        now = _sim_time(session, keys)
        fault = fault.model_copy(update={"at_s": now + fault.at_s})
        pub = node.publisher(keys.control(), Category.CONTROL, "all")
        wait_matching([pub], _MATCH_TIMEOUT_S)
        pub.put(Control(seq=pub.next_seq(), stamp=now, sender=INJECT, command="fault",
                        payload={"fault": fault.model_dump(mode="json")}))
        # BLOCK congestion control queues the put; give it a moment to leave the session.
        time.sleep(0.2)
    finally:
        node.close()
    print(f"injected into run {cfg.run}: {format_spec(fault)}", file=sys.stderr)
    return 0
