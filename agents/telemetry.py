"""How a robot's per-tick Telemetry leaves it (the recorder's cost, BENCHMARKS.md "Recording
overhead").

Telemetry exists for observers only: the recorder, and the live view (`run --live`). When
the run is recorded from the processes' publish logs (fleet.net.publog) and nothing else
reads Telemetry, the orchestrator says so in Control(start) (payload {"telemetry": "log"},
orchestration.runner.Run.start_payload): the robot then appends it to its publish log only
(`fleet.net.Publisher.record`), and it never crosses the network: no put, no routing by the
router, no receipt. Otherwise it is put as any message.
"""

from __future__ import annotations

from typing import Any

from fleet.wire.messages import Telemetry


def by_log(rt: Any) -> bool:
    """Whether Control(start) of the run asked for Telemetry in the publish log only."""
    payload = getattr(rt, "start_payload", None)
    return isinstance(payload, dict) and payload.get("telemetry") == "log"


def send(rt: Any, port: Any, msg: Telemetry) -> None:
    """Publish one Telemetry on `port` (a fleet.net.Publisher or a stand-in): into the
    publish log only when `by_log(rt)` and the port can (`record`), else `put`."""
    record = getattr(port, "record", None) if by_log(rt) else None
    if record is not None:
        record(msg)
    else:
        port.put(msg)
