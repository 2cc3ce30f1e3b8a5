"""Opening a Zenoh session: how a process reaches the network (endpoints), the Zenoh config
built from them, and a free loopback port for an embedded router.

Nothing here knows about messages or processes; `fleet.net.node` builds on the session.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass
from typing import Literal

import zenoh

from fleet.errors import TransportError

ZenohMode = Literal["client", "peer", "router"]


@dataclass(frozen=True)
class ZenohEndpoints:
    """How a process reaches the Zenoh network.

    mode: "client" connects to routers in `connect`; "peer" also listens; "router" is what the
    orchestrator opens for an embedded run. Endpoints look like "tcp/127.0.0.1:7447".
    """

    mode: ZenohMode = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()

    def to_args(self) -> list[str]:
        """Command-line arguments that reproduce this value in a child process."""
        out = ["--zenoh-mode", self.mode]
        for e in self.connect:
            out += ["--connect", e]
        for e in self.listen:
            out += ["--listen", e]
        return out


def zenoh_config(ep: ZenohEndpoints) -> zenoh.Config:
    """A Zenoh config for `ep`: multicast scouting off (every link is explicit, start-up does
    not wait for scouting), and the given connect/listen endpoints."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(ep.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    if ep.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(ep.connect)))
        # A client started by the orchestrator must not give up while the router comes up.
        conf.insert_json5("connect/timeout_ms", "10000")
    if ep.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(ep.listen)))
    elif ep.mode != "client":
        conf.insert_json5("listen/endpoints", "[]")
    return conf


def open_session(ep: ZenohEndpoints) -> zenoh.Session:
    """Open a Zenoh session; raises TransportError naming the endpoints on failure."""
    try:
        return zenoh.open(zenoh_config(ep))
    except Exception as exc:  # zenoh raises ZError and others
        raise TransportError(
            f"cannot open a Zenoh {ep.mode} session (connect={list(ep.connect)}, "
            f"listen={list(ep.listen)}): {exc}"
        ) from exc


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for the embedded router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
