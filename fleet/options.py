"""The rules of command-line values shared by every entry point (`orchestrator.py` through
orchestration.cli_checks, and each fleet process's own command line through
fleet.runtime): run ids, Zenoh endpoints, output folders and bounded numbers (issue 22,
case 5). Each bad value is a `ConfigError` (exit 2) naming the option, the value and the
rule."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

from fleet.errors import ConfigError

# A run id is one chunk of the run's key expressions (`fleet/<run>/...`): letters, digits,
# '_', '-', '.', starting with a letter or digit; no '/', '*', '$', '?', '#' or spaces.
RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
RUN_ID_RULE = "one key chunk: 1-64 of A-Z a-z 0-9 _ - . (starting with a letter or digit)"
# Zenoh locators this project can use: PROTOCOL/HOST:PORT (IPv6 hosts in brackets).
_ENDPOINT = re.compile(
    r"^(tcp|udp|tls|quic|ws)/(\[[0-9A-Fa-f:.%a-z]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")
# Upper bounds of the timing options [s]: past a day nothing is a timeout any more.
MAX_TIMEOUT_S = 86400.0
MAX_RATE_FACTOR = 1e4
MAX_RESTARTS = 1000
MAX_SEEDS = 1000
MAX_JOBS = 64
MAX_ROUTERS = 64
MAX_SWEEP_DURATION_S = 86400.0


def check_run_id(value: str, option: str = "--run-id") -> str:
    """The run id rule (RUN_ID); returns the value."""
    if not isinstance(value, str) or not RUN_ID.match(value):
        raise ConfigError(f"{option} {value!r}: must be {RUN_ID_RULE}")
    return value


def check_endpoint(value: str, option: str) -> str:
    """A Zenoh endpoint PROTOCOL/HOST:PORT with a port 0-65535 (tcp, udp, tls, quic, ws)."""
    m = _ENDPOINT.match(value)
    if m is None or int(m.group(3)) > 65535:
        raise ConfigError(f"{option} {value!r}: must be PROTOCOL/HOST:PORT, e.g. "
                          "tcp/127.0.0.1:7447 (protocol tcp, udp, tls, quic or ws; port "
                          "0-65535)")
    return value


def check_out_dir(value: str, option: str = "--out") -> Path:
    """An output folder: an existing folder, or a path whose nearest existing ancestor is
    a folder this process may write into (no file in the way, not read-only)."""
    p = Path(value)
    if not str(value).strip():
        raise ConfigError(f"{option} {value!r}: must name a folder")
    if p.exists():
        if not p.is_dir():
            raise ConfigError(f"{option} {value}: is an existing file, not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ConfigError(f"{option} {value}: folder is not writable")
        return p
    anc = p.absolute().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{option} {value}: {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {value}: {anc} is not writable (read-only or no "
                          "permission)")
    return p


def check_number(value: float | None, option: str, *, low: float, high: float,
                 low_open: bool = False) -> None:
    """A finite number within [low, high] ((low, high] with `low_open`); None: not given."""
    if value is None:
        return
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        lo = f"> {low:g}" if low_open else f">= {low:g}"
        raise ConfigError(f"{option} {value}: must be finite, {lo} and <= {high:g}")
