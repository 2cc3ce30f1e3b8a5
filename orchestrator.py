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

    return p


def cli(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "check":
            from fleet.check import CheckConfig
            from fleet.check import main as check_main

            return check_main(CheckConfig(scenario=args.scenario, overrides=args.overrides))
    except FleetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(cli())
