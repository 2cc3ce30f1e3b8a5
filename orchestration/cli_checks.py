"""One validation of every command-line value and path of `orchestrator.py`, before anything
is launched or written (issue 22, case 5): each bad value is a `ConfigError` (exit 2) whose
message names the argument, the value and the rule, never a traceback later in a child.

`check_args(args)` takes the parsed namespace of any subcommand and checks what it has:
run ids (one rule for `run`, `access` and `inject`: a key-expression-safe chunk), output
folders (`--out` of every subcommand: not a file, not under a file, writable), Zenoh
endpoints, and the numbers (finite, in range, the bound named).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from typing import Any

from fleet.options import (
    MAX_JOBS,
    MAX_RATE_FACTOR,
    MAX_RESTARTS,
    MAX_ROUTERS,
    MAX_SEEDS,
    MAX_SWEEP_DURATION_S,
    MAX_TIMEOUT_S,
    RUN_ID,
    RUN_ID_RULE,
    check_endpoint,
    check_number,
    check_out_dir,
    check_run_id,
)


def _endpoints(values: Iterable[str], option: str) -> None:
    for v in values:
        check_endpoint(v, option)


def check_args(args: argparse.Namespace) -> None:
    """Every value of the parsed command line `args` that the subcommand has."""
    a = vars(args)
    cmd = a.get("command")
    if cmd in ("run", "access") and a.get("run_id") is not None:
        check_run_id(a["run_id"])
    if cmd == "inject":
        check_run_id(a["run"], "--run")
    for opt in ("listen", "connect"):
        _endpoints(a.get(opt) or (), f"--{opt}")
    if a.get("out") is not None:
        check_out_dir(a["out"])
    check_number(a.get("lockstep_timeout"), "--lockstep-timeout", low=0.0,
                 high=MAX_TIMEOUT_S, low_open=True)
    check_number(a.get("rate_factor"), "--rate-factor", low=0.0, high=MAX_RATE_FACTOR,
                 low_open=True)
    check_number(a.get("wall_budget"), "--wall-budget", low=0.0, high=MAX_TIMEOUT_S,
                 low_open=True)
    check_number(a.get("max_restarts"), "--max-restarts", low=0, high=MAX_RESTARTS)
    check_number(a.get("seeds"), "--seeds", low=1, high=MAX_SEEDS)
    check_number(a.get("jobs"), "--jobs", low=1, high=MAX_JOBS)
    check_number(a.get("routers"), "--routers", low=1, high=MAX_ROUTERS)
    if cmd == "sweep":
        check_number(a.get("duration"), "--duration", low=0.0, high=MAX_SWEEP_DURATION_S,
                     low_open=True)


def check_run_config(cfg: Any) -> None:
    """The same rules for a `orchestration.runner.RunConfig` built in code (compare, sweep,
    suite) as for `run`'s command line (typed Any: the runner imports this module)."""
    check_args(argparse.Namespace(
        command="run", run_id=cfg.run_id, listen=cfg.listen, connect=cfg.connect,
        out=cfg.out_dir, lockstep_timeout=cfg.lockstep_timeout_s,
        rate_factor=cfg.rate_factor, wall_budget=cfg.wall_budget_s,
        max_restarts=cfg.max_restarts))


__all__ = ["MAX_JOBS", "MAX_RATE_FACTOR", "MAX_RESTARTS", "MAX_ROUTERS", "MAX_SEEDS",
           "MAX_SWEEP_DURATION_S", "MAX_TIMEOUT_S", "RUN_ID", "RUN_ID_RULE", "check_args",
           "check_endpoint", "check_number", "check_out_dir", "check_run_config",
           "check_run_id"]
