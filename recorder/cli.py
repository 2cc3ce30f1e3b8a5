"""The recorder's command line (`python -m recorder`) and the check of the options the
orchestrator passes on to it (`run --recorder-arg`)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from fleet.errors import ConfigError
from fleet.options import check_number, check_out_dir
from fleet.runtime import CliParser, add_process_arguments, config_from_args, run_parsed
from recorder.log_clock import LOG_TIMES
from recorder.process import _POLL_S, INTAKES, RecorderConfig, check_settings, main


def build_recorder_parser() -> CliParser:
    """The recorder's command line: the process options and its own; errors raise
    ConfigError."""
    p = CliParser(prog="recorder")
    add_process_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="directory of run.mcap")
    p.add_argument("--scene-hz", type=float, default=10.0, help="/scene rate [Hz sim time]")
    p.add_argument("--linger", type=float, default=1.0, help="max wait for late messages [s]")
    p.add_argument("--quiet", type=float, default=0.2, help="quiet period ending the wait [s]")
    p.add_argument("--sched", choices=["idle", "nice"], default="idle",
                   help="idle: Linux SCHED_IDLE (run only on spare CPU); nice: add --nice")
    p.add_argument("--nice", type=int, default=10,
                   help="niceness increment with --sched nice or without SCHED_IDLE (0 = none)")
    p.add_argument("--defer-views", action="store_true",
                   help="derive /scene and plots at finalisation (default: during the run)")
    p.add_argument("--intake", choices=list(INTAKES), default="fifo",
                   help="fifo: Zenoh FIFO channel drained in batches; callback: one Python "
                   "callback per message; discard: subscribe but drop everything (measures "
                   "the subscription's own cost; no message is recorded); logs: read the "
                   "publish logs of --logs DIR (the orchestrator's default)")
    p.add_argument("--logs", metavar="DIR", default=None,
                   help="with --intake logs: the directory of the fleet's publish logs")
    p.add_argument("--keep-logs", action="store_true",
                   help="with --intake logs: keep the publish logs once run.mcap is "
                   "finalised (default: deleted, the file holds their messages)")
    p.add_argument("--poll", type=float, default=_POLL_S, help="batch drain period [s]")
    p.add_argument("--flush", type=float, default=1.0,
                   help="longest a message waits before its chunk goes to the file [s]")
    p.add_argument("--progress", metavar="FILE", default=None,
                   help="keep FILE up to date with how far the writing has got (JSON)")
    p.add_argument("--log-time", choices=list(LOG_TIMES), default="sim",
                   help="the recording's log time: sim (simulated stamps, as the live view "
                   "shows them; default) or wall (receive time)")
    return p


# A niceness increment beyond the kernel's whole range (-20..19) is a mistake.
MAX_NICE = 39
# Set by the orchestrator for every process; `--recorder-arg` may not change them.
_OWNED_BY_ORCHESTRATOR = ("--run", "--scenario-json", "--out", "--mode", "--rate-factor",
                          "--lockstep-timeout", "--zenoh-mode", "--connect", "--listen",
                          "--progress", "--publish-log", "--logs")


def check_recorder_args(extra: Sequence[str]) -> None:
    """Validate arguments the orchestrator will pass on to the recorder (`run
    --recorder-arg`), before anything is launched; raises ConfigError naming the bad one."""
    parser = build_recorder_parser()
    # Every option the orchestrator owns starts as a marker compared by identity: one that
    # `extra` sets, even to its default value or through an abbreviation (`--ou`), shows.
    unset = object()
    owned = {opt: opt[2:].replace("-", "_") for opt in _OWNED_BY_ORCHESTRATOR}
    marks: dict[str, object] = {}
    required: list[str] = []
    for opt, dest in owned.items():
        if opt in ("--run", "--scenario-json", "--out"):
            marks[dest] = mark = f"<{dest}>"
            required += [opt, mark]
        else:
            marks[dest] = None if opt in ("--connect", "--listen") else unset
    parser.set_defaults(**{d: m for d, m in marks.items() if not isinstance(m, str)})
    try:
        args = parser.parse_args([*required, *extra])
    except ConfigError as exc:
        raise ConfigError(f"--recorder-arg {' '.join(extra)!r}: {exc}") from None
    for opt, dest in owned.items():
        if getattr(args, dest) is not marks[dest]:
            raise ConfigError(f"--recorder-arg {' '.join(extra)!r}: sets {opt}, which the "
                              "orchestrator sets itself (not one of the recorder's own "
                              "options)")
    check_settings(scene_hz=args.scene_hz, linger=args.linger, quiet=args.quiet,
                   poll=args.poll, flush=args.flush, prefix="--recorder-arg: ")


def config_from_recorder_args(args: argparse.Namespace) -> RecorderConfig:
    """The recorder's config; ConfigError naming the option for a bad value (its folders
    checked before anything opens: fleet.options)."""
    check_out_dir(args.out, "--out")
    if args.progress is not None:
        check_out_dir(str(Path(args.progress).absolute().parent), "--progress")
    check_number(args.nice, "--nice", low=-MAX_NICE, high=MAX_NICE)
    check_settings(scene_hz=args.scene_hz, linger=args.linger, quiet=args.quiet,
                   poll=args.poll, flush=args.flush)
    return RecorderConfig(
        process=config_from_args(args),
        out_dir=args.out,
        scene_hz=args.scene_hz,
        linger_s=args.linger,
        quiet_s=args.quiet,
        sched=args.sched,
        nice=args.nice,
        defer_views=args.defer_views,
        intake=args.intake,
        logs=args.logs,
        keep_logs=args.keep_logs,
        poll_s=args.poll,
        progress=args.progress,
        flush_s=args.flush,
        log_time=args.log_time,
    )


def cli(argv: Sequence[str] | None = None) -> int:
    """Parse arguments (the only place that does) and run `main`; a FleetError is one line
    on stderr and its exit code (see fleet.runtime.run_parsed)."""
    return run_parsed("recorder", build_recorder_parser(), config_from_recorder_args, main, argv)


def intake_of(extra: Sequence[str]) -> str | None:
    """The `--intake` that `extra` (checked `--recorder-arg`s) sets, None when it sets
    none: the orchestrator then records from publish logs where it can."""
    p = build_recorder_parser()
    p.set_defaults(intake=None)
    args = p.parse_args(["--run", "r", "--scenario-json", "s", "--out", "o", *extra])
    return args.intake


__all__ = ["build_recorder_parser", "check_recorder_args", "cli", "config_from_recorder_args",
           "intake_of"]
