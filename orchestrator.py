"""formation-fleet's command line: check, run, compare, sweep, suite, inspect, report, inject,
access, router.

Argument parsing lives only in `cli`; each subcommand builds a config object and calls the
`main(config) -> int` of the module that implements it.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from fleet.errors import EXIT_BAD_INPUT, FleetError

_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _add_suite(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    su = sub.add_parser("suite", help="run every scenario of a folder x seed x group-"
                        "avoidance rule; write suite.json, suite.md and trajectory panels")
    su.add_argument("directory", nargs="?", default=None, metavar="DIR",
                    help="folder of scenario TOMLs (default scenarios/suite)")
    su.add_argument("--random", type=int, default=None, metavar="K",
                    help="instead of DIR: K seeded random scenarios, solvable by construction,"
                    " written to OUT/scenarios/ and run")
    su.add_argument("--seed", type=int, default=0, metavar="S",
                    help="seed of --random's scenarios (default 0)")
    su.add_argument("--seeds", type=int, default=1, metavar="N",
                    help="seeds 1..N per scenario and rule (camera noise; default 1)")
    su.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="PATH=VALUE", help="override a field in every run")
    su.add_argument("--rules", default="moving,paper",
                    help="comma-separated group-avoidance rules (default moving,paper)")
    su.add_argument("--out", default=None, help="output folder (default runs/suite-<time>)")
    su.add_argument("--jobs", type=int, default=1, metavar="J",
                    help="fleets run at once (default 1; more only with spare cores)")
    su.add_argument("--no-figures", action="store_true", help="no trajectory panels")
    su.add_argument("--resume", action="store_true",
                    help="keep the complete runs an interrupted suite left in --out")


def _add_run(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    r.add_argument("--insecure", action="store_true",
                   help="no identities, no access policy: any client of the router may "
                   "read and write everything (docs/SECURITY.md)")
    r.add_argument("--identities", default=None, metavar="DIR",
                   help="with --connect: the access files made for this run id by "
                   "`formation-fleet access` (the routers run its router_config.json5)")
    r.add_argument("--no-record", action="store_true", help="do not write run.mcap")
    r.add_argument("--recorder-arg", dest="recorder_args", action="append", default=[],
                   metavar="ARG", help="pass ARG on to the recorder process, e.g. "
                   "--recorder-arg=--scene-hz=5 (python -m recorder --help lists them)")
    r.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    r.add_argument("--lockstep-timeout", type=float, default=10.0,
                   help="seconds a lockstep wait may block before a peer counts as lost")
    r.add_argument("--run-id", default=None, help="key-expression chunk naming the run")
    r.add_argument("--restart", choices=["never", "always", "on-failure"], default="never",
                   help="restart a robot process that dies during the run (docs/FAILURES.md)")
    r.add_argument("--max-restarts", type=int, default=3, metavar="N",
                   help="at most N restarts per robot (default 3)")
    r.add_argument("--no-figures", action="store_true",
                   help="no PNG figures (report.md is still written)")
    r.add_argument("--wall-budget", type=float, default=None, metavar="SECONDS",
                   help="stop the run (exit 8) after this much wall-clock time from its "
                   "start (default: scaled with duration and fleet size, docs/CLI.md)")
    r.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None,
                   metavar="HOST:PORT", help="stream the run to Foxglove over its WebSocket "
                   "protocol (default 127.0.0.1:8765; docs/CLI.md 'Live view')")
    r.add_argument("--plant", choices=["sim", "ros2"], default=None,
                   help="what moves the robots (default: the scenario's `plant`): sim, or "
                   "ros2 robots through ros2_bridge, realtime only (docs/ROS2.md)")
    r.add_argument("--fault", dest="faults", action="append", default=[], metavar="SPEC",
                   help="add a fault (repeatable), e.g. link_outage:edge=r1-r2,at=15,for=5 "
                   "(docs/FAULTS.md)")
    r.add_argument("--external", action="append", default=[], metavar="NAME",
                   help="a fleet process started elsewhere (another host): not launched, "
                   "but waited for like the others, e.g. robot-r3 (repeatable)")
    r.add_argument("--start", choices=["fork", "exec"], default="fork",
                   help="fork robots, plant and camera from a pre-imported zygote (default; "
                   "exec where fork cannot work) or exec a fresh interpreter for each")


def _version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" when the tree
    is run without being installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("formation-fleet")
    except PackageNotFoundError:
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """--version: prints the version and exits; looked up only then (importlib.metadata
    costs about 0.3 s on a loaded machine, before `run`'s first line)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0,
                         help=help or "show program's version number and exit")

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        print(f"formation-fleet {_version()}")  # on stdout, as argparse's own action
        parser.exit()


def _add_global_options(p: argparse.ArgumentParser, default: object) -> None:
    """The options every command takes, before or after its name. default: the value of
    an option not given (argparse.SUPPRESS in the subcommands, so that an option given
    before the subcommand is not reset by the subcommand's own default)."""
    p.add_argument("--log-level", choices=_LOG_LEVELS, default=default, type=str.upper,
                   help="the orchestrator's own diagnostics on stderr (default WARNING)")
    p.add_argument("--version", action=_VersionAction)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="formation-fleet",
        description="Run formations of robots with a CBF safety certificate over Zenoh "
        "(docs/CLI.md lists every command and option).",
    )
    _add_global_options(p, "WARNING")
    sub = p.add_subparsers(dest="command", required=True)
    _add_commands(sub)
    for command in sub.choices.values():
        _add_global_options(command, argparse.SUPPRESS)
    return p


def _add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    c = sub.add_parser("check", help="validate a scenario file and summarise it")
    c.add_argument("scenario")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")

    _add_run(sub)

    ro = sub.add_parser("router", help="run a standalone Zenoh router (one per host of a "
                        "fleet that spans hosts; docs/DEPLOY.md)")
    ro.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="where the router listens, e.g. tcp/0.0.0.0:7447 (repeatable)")
    ro.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help="another host's router, e.g. tcp/10.0.0.2:7447 (repeatable)")
    ro.add_argument("--config", default=None, metavar="FILE",
                    help="start from this Zenoh JSON5 configuration, e.g. a generated "
                    "router.json5 (mode forced to router)")

    ij = sub.add_parser("inject", help="apply a fault to a running fleet (docs/FAULTS.md)")
    ij.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    required=True, help="the run's router, e.g. tcp/127.0.0.1:7447")
    ij.add_argument("--run", required=True, help="the run id (run --run-id)")
    ij.add_argument("--scenario", default=None, help="validate SPEC against this scenario")
    ij.add_argument("--identity", default=None, metavar="FILE",
                    help="the run's inject identity, DIR/zenoh/inject.json5 (not needed "
                    "with run --insecure)")
    ij.add_argument("spec", metavar="SPEC", help="e.g. random_loss:p=0.2,links=all,for=10")

    ac = sub.add_parser("access", help="write a run's identities and access policy (for "
                        "routers started by hand; docs/SECURITY.md)")
    ac.add_argument("scenario")
    ac.add_argument("--run-id", required=True, help="the run id the policy is for")
    ac.add_argument("--out", required=True, help="folder (the files go to OUT/zenoh/)")
    ac.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="listen endpoints written into router_config.json5")
    ac.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="PATH=VALUE", help="override a scenario field (as for run)")
    ac.add_argument("--routers", type=int, default=1, metavar="N",
                    help="routers of the run (one config each; default 1)")

    cp = sub.add_parser("compare", help="run a scenario under both inter-group schemes "
                        "(leaders vs all_pairs) and compare communication and safety")
    cp.add_argument("scenario")
    cp.add_argument("--out", default=None, help="output folder (default runs/compare-...)")
    cp.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="PATH=VALUE", help="override a scenario field in both runs")
    cp.add_argument("--record", action="store_true", help="also write run.mcap per run")
    cp.add_argument("--no-figures", action="store_true", help="no PNG figures per run")

    sw = sub.add_parser("sweep", help="generated c x n scenarios under both schemes: "
                        "inter-group traffic vs fleet size")
    sw.add_argument("--sizes", default="2x2,4x4,8x4",
                    help="comma-separated CxN (groups x robots per group), e.g. 2x2,4x4,16x4")
    sw.add_argument("--duration", type=float, default=2.0,
                    help="simulated seconds per run (traffic per control step is what counts)")
    sw.add_argument("--out", default=None, help="output folder (default runs/sweep-<time>)")

    _add_suite(sub)

    ins = sub.add_parser("inspect", help="summarise a recording (run.mcap)")
    ins.add_argument("file")

    rp = sub.add_parser("report", help="rebuild the report numbers and figures from a "
                        "recording alone")
    rp.add_argument("file", help="a run.mcap")
    rp.add_argument("--out", required=True, help="output folder for report.json, figures")
    rp.add_argument("--no-figures", action="store_true", help="numbers only")

    rb = sub.add_parser("ros2-bag", help="a recording as a rosbag2 (MCAP, ros2 profile: "
                        "/tf, markers, every robot's commands as CDR; docs/ROS2.md)")
    rb.add_argument("file", help="a run.mcap")
    rb.add_argument("--out", required=True, help="the rosbag2 folder to create")


def _run_config(args: argparse.Namespace) -> object:
    from orchestration.runner import RunConfig

    return RunConfig(
        scenario=args.scenario, overrides=tuple(args.overrides), mode=args.mode,
        rate_factor=args.rate_factor, out_dir=args.out, connect=tuple(args.connect),
        listen=tuple(args.listen), record=not args.no_record, progress=not args.no_progress,
        lockstep_timeout_s=args.lockstep_timeout, run_id=args.run_id,
        restart=args.restart, max_restarts=args.max_restarts,
        figures=not args.no_figures, extra_faults=tuple(args.faults), plant=args.plant,
        live=args.live,
        recorder_args=tuple(args.recorder_args), wall_budget_s=args.wall_budget,
        insecure=args.insecure, identities=args.identities, start=args.start,
        external=tuple(args.external),
    )


def _starting_line(args: argparse.Namespace) -> str:
    """The first console line of `run`, from the command line alone: what is starting
    (the scenario's details follow once it is loaded)."""
    how = args.mode if args.mode == "lockstep" else f"{args.mode} x{args.rate_factor:g}"
    where = f", files in {args.out}" if args.out else ""
    return f"starting {args.scenario} ({how}{where}): loading the scenario and the fleet"


def _run(args: argparse.Namespace) -> int:
    """`run`: what is starting, printed before the runtime's imports (numpy, pydantic,
    zenoh, matplotlib: seconds on a loaded machine), then the run."""
    print(_starting_line(args), flush=True)
    from orchestration.runner import main as run_main

    return run_main(_run_config(args))  # type: ignore[arg-type]


def cli(argv: Sequence[str] | None = None) -> int:
    """The `formation-fleet` command: parse, run the subcommand, return its exit code."""
    try:
        return _dispatch(_parser().parse_args(argv))
    except BrokenPipeError:
        # the reader went away (`inspect FILE | head`): no traceback; stdout is redirected so
        # that the interpreter's final flush does not raise again (Python docs, SIGPIPE)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def _dispatch(args: argparse.Namespace) -> int:
    # diagnostics only (skipped faults, failures while shutting down); what a user reads
    # of a run is printed, unchanged by the level
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        from orchestration.cli_checks import check_args

        check_args(args)  # every value and path, before anything is launched or written
        if args.command == "check":
            from analysis.check import CheckConfig
            from analysis.check import main as check_main

            return check_main(CheckConfig(scenario=args.scenario, overrides=args.overrides))
        if args.command == "run":
            return _run(args)
        if args.command == "router":
            from orchestration.router import RouterConfig
            from orchestration.router import main as router_main

            return router_main(RouterConfig(listen=tuple(args.listen),
                                            connect=tuple(args.connect),
                                            config_file=args.config))
        if args.command == "inject":
            from orchestration.inject import InjectConfig
            from orchestration.inject import main as inject_main

            return inject_main(InjectConfig(connect=tuple(args.connect), run=args.run,
                                            spec=args.spec, scenario=args.scenario,
                                            identity=args.identity))
        if args.command == "access":
            from orchestration.security import AccessConfig
            from orchestration.security import main as access_main

            return access_main(AccessConfig(
                scenario=args.scenario, run_id=args.run_id, out_dir=args.out,
                listen=tuple(args.listen), overrides=tuple(args.overrides),
                routers=args.routers))
        if args.command == "compare":
            from orchestration.compare import CompareConfig
            from orchestration.compare import main as compare_main

            return compare_main(CompareConfig(
                scenario=args.scenario, overrides=tuple(args.overrides), out_dir=args.out,
                record=args.record, figures=not args.no_figures,
            ))
        if args.command == "sweep":
            from orchestration.sweep import SweepConfig, parse_sizes
            from orchestration.sweep import main as sweep_main

            return sweep_main(SweepConfig(sizes=parse_sizes(args.sizes),
                                          duration_s=args.duration, out_dir=args.out))
        if args.command == "suite":
            from orchestration.suite import SuiteConfig, parse_rules
            from orchestration.suite import main as suite_main

            return suite_main(SuiteConfig(
                directory=args.directory, seeds=args.seeds, overrides=tuple(args.overrides),
                rules=parse_rules(args.rules), out_dir=args.out, jobs=args.jobs,
                figures=not args.no_figures, resume=args.resume, random=args.random,
                random_seed=args.seed))
        if args.command in ("inspect", "report", "ros2-bag"):
            return _dispatch_recording(args)
    except FleetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    return EXIT_BAD_INPUT


def _dispatch_recording(args: argparse.Namespace) -> int:
    """The subcommands that read a recording (inspect, report, ros2-bag)."""
    if args.command == "inspect":
        from analysis.inspect import InspectConfig
        from analysis.inspect import main as inspect_main

        return inspect_main(InspectConfig(file=args.file))
    if args.command == "report":
        from analysis.rebuild import RebuildConfig
        from analysis.rebuild import main as rebuild_main

        return rebuild_main(RebuildConfig(file=args.file, out_dir=args.out,
                                          figures=not args.no_figures))
    if args.command == "ros2-bag":
        from analysis.ros2_bag import Ros2BagConfig
        from analysis.ros2_bag import main as bag_main

        return bag_main(Ros2BagConfig(recording=args.file, out_dir=args.out))
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(cli())
