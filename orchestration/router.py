"""`orchestrator.py router`: a standalone Zenoh router (the Python API in router mode; no
zenohd is needed), for fleets that span hosts (docs/DEPLOY.md).

One router per host, each listening on an address the others can reach and connected to
(at least) one other; every fleet process connects as a client to the router of its own
host (`run --connect`, `python -m agents ... --connect`). Routers relay between them, so a
process never needs a route to another host's processes. With `--config FILE` the router
starts from a Zenoh JSON5 configuration (e.g. a generated one with access control); the
command line's --listen/--connect are added to it, and the mode is always "router".
Runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import zenoh

from fleet.errors import ConfigError, TransportError
from fleet.net import ZenohEndpoints
from fleet.net.session import zenoh_config


@dataclass(frozen=True)
class RouterConfig:
    """listen/connect: Zenoh endpoints ("tcp/10.0.0.1:7447"); config_file: a Zenoh JSON5
    configuration to start from (None: the fleet's defaults, multicast scouting off)."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None


def router_config(cfg: RouterConfig) -> zenoh.Config:
    """The Zenoh config of the router `cfg` describes; ConfigError naming a bad file or a
    router with nowhere to listen."""
    if cfg.config_file is None:
        if not cfg.listen:
            raise ConfigError("router: --listen ENDPOINT is required (e.g. tcp/0.0.0.0:7447)"
                              " unless --config gives the endpoints")
        return zenoh_config(ZenohEndpoints(mode="router", connect=cfg.connect,
                                           listen=cfg.listen))
    path = Path(cfg.config_file)
    if not path.is_file():
        raise ConfigError(f"router: --config {cfg.config_file}: no such file")
    try:
        conf = zenoh.Config.from_file(str(path))
        conf.insert_json5("mode", json.dumps("router"))
        if cfg.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
        if cfg.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    except Exception as exc:  # zenoh raises ZError for a bad file or value
        raise ConfigError(f"router: --config {cfg.config_file}: {exc}") from exc
    return conf


def main(cfg: RouterConfig) -> int:
    """Run the router until SIGINT/SIGTERM; returns 0. One line on stdout once it is up
    ("router <zid> listening on [...], connecting to [...]")."""
    conf = router_config(cfg)
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # zenoh raises ZError and others
        raise TransportError(f"router: cannot open a Zenoh router (listen={list(cfg.listen)},"
                             f" connect={list(cfg.connect)}): {exc}") from exc
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"router {session.info.zid()} listening on {list(cfg.listen)}, connecting to "
              f"{list(cfg.connect)}", flush=True)
        while not stop.wait(0.5):  # signals wake the main thread between waits
            pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        session.close()
    print("router stopped", file=sys.stderr, flush=True)
    return 0
