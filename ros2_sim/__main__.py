"""`python -m ros2_sim SCENARIO --listen tcp/127.0.0.1:7447 [--summary FILE]`: simulated
ROS 2 robots for `plant = "ros2"` (see ros2_sim.sim)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from fleet.errors import EXIT_BAD_INPUT, FleetError
from fleet.net import ZenohEndpoints, load_credentials
from fleet.options import check_number
from fleet.scenario import load_scenario
from ros2_sim.sim import SimConfig, main


def cli(argv: Sequence[str] | None = None) -> int:
    """Parse arguments (the only place that does) and run `main`."""
    p = argparse.ArgumentParser(prog="ros2_sim", description=__doc__)
    p.add_argument("scenario")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="PATH=VALUE", help="override a scenario field")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="be a Zenoh router listening here (as a zenoh-bridge-ros2dds is)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="be a client of this router instead")
    p.add_argument("--identity", default=None, metavar="FILE",
                   help="usrpwd identity file of a secured run (the run writes "
                   "OUT/zenoh/ros2_sim.json5); with --connect")
    p.add_argument("--step-hz", type=float, default=200.0, help="integration rate [Hz]")
    p.add_argument("--pose-hz", type=float, default=50.0, help="pose rate [Hz]")
    p.add_argument("--noise", type=float, default=0.0, metavar="STD_M",
                   help="position noise of the published poses [m]")
    p.add_argument("--store", default="ros2_humble",
                   help="rosbags type store (ros2_humble, ros2_jazzy, ...)")
    p.add_argument("--odom-at-zero", action="store_true",
                   help="odometry of every Odometry robot starts at (0, 0, 0) where it "
                   "stands, as a TurtleBot3's does (default: odometry = the world pose)")
    p.add_argument("--summary", default=None, metavar="FILE",
                   help="write a JSON account of the commands received at exit")
    args = p.parse_args(argv)
    try:
        # finite and physically plausible: the integration and pose rates [Hz], the
        # position noise [m] (a metre of noise is no camera)
        check_number(args.step_hz, "--step-hz", low=0.0, high=10_000.0, low_open=True)
        check_number(args.pose_hz, "--pose-hz", low=0.0, high=1_000.0, low_open=True)
        check_number(args.noise, "--noise", low=0.0, high=1.0)
        if bool(args.listen) == bool(args.connect):
            raise FleetError("give exactly one of --listen (router) or --connect (client)")
        if args.identity is not None and not args.connect:
            raise FleetError(f"--identity {args.identity}: only with --connect (a client "
                             "of the run's router)")
        cred = load_credentials(args.identity) if args.identity is not None else None
        ep = (ZenohEndpoints(mode="router", listen=tuple(args.listen)) if args.listen
              else ZenohEndpoints(mode="client", connect=tuple(args.connect)))
        scenario = load_scenario(args.scenario, tuple(args.overrides))
        return main(SimConfig(scenario=scenario, endpoints=ep, step_hz=args.step_hz,
                              pose_hz=args.pose_hz, position_std_m=args.noise,
                              summary_path=args.summary, store=args.store,
                              credentials=cred, odom_at_zero=args.odom_at_zero))
    except FleetError as exc:
        print(f"ros2_sim: {exc}", file=sys.stderr)
        return exc.exit_code if exc.exit_code else EXIT_BAD_INPUT
    except ValueError as exc:  # Stores(name) of an unknown store
        print(f"ros2_sim: --store = {args.store!r}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(cli())
