"""Opening a Zenoh session: how a process reaches the network (endpoints), the Zenoh config
built from them, the usrpwd identity a session opens with (`Credentials`, read from an
identity file) and what a router admits and enforces (`RouterAccess`: fleet.net.acl,
docs/SECURITY.md), and a free loopback port for an embedded router.

Nothing here knows about messages or processes; `fleet.net.node` builds on the session.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from fleet.errors import ConfigError, TransportError
from fleet.options import check_endpoint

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


@dataclass(frozen=True)
class Credentials:
    """A Zenoh usrpwd identity: the user name (the process name: robot-r1, plant, ...) and
    its password. The password never appears in a repr, a log or a report."""

    user: str
    password: str = field(repr=False)


@dataclass(frozen=True)
class RouterAccess:
    """What a router checks: `dictionary_file` (usrpwd, one `user:password` a line) and the
    Zenoh `access_control` section (fleet.net.acl.access_control); `credentials`: the
    router's own identity towards other routers of the run (None: it connects to none)."""

    dictionary_file: str
    access_control: dict[str, Any]
    credentials: Credentials | None = None


def identity_config(cred: Credentials) -> dict[str, Any]:
    """The Zenoh config fragment of an identity file (JSON, which is JSON5)."""
    return {"transport": {"auth": {"usrpwd": {"user": cred.user,
                                              "password": cred.password}}}}


def load_credentials(path: str | Path) -> Credentials:
    """The identity of an identity file (`identity_config`, written by the orchestrator
    mode 0600 in the run directory); ConfigError naming the file and what is wrong."""
    try:
        data = json.loads(Path(path).read_text())
        auth = data["transport"]["auth"]["usrpwd"]
        user, password = auth["user"], auth["password"]
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--identity {path}: cannot read: {exc}") from exc
    except (ValueError, KeyError, TypeError):
        raise ConfigError(f"--identity {path}: not an identity file (JSON with "
                          "transport.auth.usrpwd.user and .password)") from None
    if not (isinstance(user, str) and user and isinstance(password, str) and password):
        raise ConfigError(f"--identity {path}: transport.auth.usrpwd.user and .password "
                          "must be non-empty strings")
    return Credentials(user, password)


def _insert_credentials(conf: zenoh.Config, cred: Credentials) -> None:
    conf.insert_json5("transport/auth/usrpwd/user", json.dumps(cred.user))
    conf.insert_json5("transport/auth/usrpwd/password", json.dumps(cred.password))


def zenoh_config(ep: ZenohEndpoints, credentials: Credentials | None = None,
                 access: RouterAccess | None = None) -> zenoh.Config:
    """A Zenoh config for `ep`: multicast scouting off (every link is explicit, start-up does
    not wait for scouting), and the given connect/listen endpoints; `credentials`: the
    usrpwd identity this session opens with; `access` (a router): the users it admits and
    the access policy it enforces."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(ep.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    # No shared memory: with it on (Zenoh's default), a put above 3 KiB goes through a
    # 16 MiB SHM pool of the sender, and a receiver of one starts two watchdog threads and
    # maps the segments. At 32x4 a leader's dissemination is 7.6 KiB (every group's
    # ellipse), so every robot paid for it: USS median 13.7 MiB with it, 9.7 without (a
    # leader 19 and 10; BENCHMARKS.md "Fleet size"). Without it such a message goes
    # through the TCP link like any other.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if ep.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(ep.connect)))
        # A client started by the orchestrator must not give up while the router comes up.
        conf.insert_json5("connect/timeout_ms", "10000")
    if ep.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(ep.listen)))
    elif ep.mode != "client":
        conf.insert_json5("listen/endpoints", "[]")
    if credentials is not None:
        _insert_credentials(conf, credentials)
    if access is not None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file",
                          json.dumps(access.dictionary_file))
        conf.insert_json5("access_control", json.dumps(access.access_control))
        if access.credentials is not None:
            _insert_credentials(conf, access.credentials)
    return conf


def open_session(ep: ZenohEndpoints, credentials: Credentials | None = None,
                 access: RouterAccess | None = None) -> zenoh.Session:
    """Open a Zenoh session (`zenoh_config`); raises TransportError naming the endpoints
    (and the identity, never its password) on failure: a router that refuses the identity
    closes the session at once, so a wrong or missing password fails here. An endpoint
    that is no PROTOCOL/HOST:PORT is a ConfigError naming it (fleet.options), before
    Zenoh's parser sees it."""
    for opt, values in (("--connect", ep.connect), ("--listen", ep.listen)):
        for v in values:
            check_endpoint(v, opt)
    try:
        return zenoh.open(zenoh_config(ep, credentials, access))
    except Exception as exc:  # zenoh raises ZError and others
        who = f" as {credentials.user!r}" if credentials is not None else ""
        raise TransportError(
            f"cannot open a Zenoh {ep.mode} session{who} (connect={list(ep.connect)}, "
            f"listen={list(ep.listen)}): {exc}"
        ) from exc


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for the embedded router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
