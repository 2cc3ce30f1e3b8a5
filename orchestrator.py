"""formation-fleet's command line: check, run, compare, sweep, inspect, report, inject.

Argument parsing lives only in `cli`; each subcommand builds a config object and calls the
`main(config) -> int` of the module that implements it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from fleet.errors import EXIT_BAD_INPUT, FleetError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="orchestrator.py",
        description="Run formations of robots with a CBF safety certificate over Zenoh.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check", help="validate a scenario file and summarise it")
    c.add_argument("scenario")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")

    r = sub.add_parser("run", help="run a scenario with one OS process per robot")
    r.add_argument("scenario")
    r.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep: deterministic, as fast as possible; realtime: wall clock")
    r.add_argument("--rate-factor", type=float, default=1.0,
                   help="realtime only: simulated seconds per wall second")
    r.add_argument("--out", default=None, help="output folder (default runs/<name>-<time>)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario field, e.g. controller.group_avoidance=paper")
    r.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="use existing Zenoh router(s) instead of the embedded one")
    r.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="embedded router: also listen here (for processes on other hosts)")
    r.add_argument("--no-record", action="store_true", help="do not write run.mcap")
    r.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    r.add_argument("--lockstep-timeout", type=float, default=10.0,
                   help="seconds a lockstep wait may block before a peer counts as lost")
    r.add_argument("--run-id", default=None, help="key-expression chunk naming the run")

    return p


def _run_config(args: argparse.Namespace) -> object:
    from fleet.runner import RunConfig

    return RunConfig(
        scenario=args.scenario, overrides=tuple(args.overrides), mode=args.mode,
        rate_factor=args.rate_factor, out_dir=args.out, connect=tuple(args.connect),
        listen=tuple(args.listen), record=not args.no_record, progress=not args.no_progress,
        lockstep_timeout_s=args.lockstep_timeout, run_id=args.run_id,
    )


def cli(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "check":
            from fleet.check import CheckConfig
            from fleet.check import main as check_main

            return check_main(CheckConfig(scenario=args.scenario, overrides=args.overrides))
        if args.command == "run":
            from fleet.runner import main as run_main

            return run_main(_run_config(args))  # type: ignore[arg-type]
    except FleetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(cli())
