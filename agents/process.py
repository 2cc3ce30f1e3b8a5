"""One robot as an OS process (`python -m agents --id ROBOT ...`): the shell around
`agents.robot.Robot`, which runs the control loop of DESIGN.md.

Inputs (Zenoh): its own camera pose; its graph neighbours' state and consensus messages; its
group's dissemination (direct path); if leader, the other leaders' ellipses; the control
topic. Outputs: its state and consensus messages (to neighbours), its command (to the
plant), telemetry (to the recorder), and as leader its ellipse and dissemination.
The maths is in `agents.cbf`, `agents.control`, `agents.consensus` and `leader.role`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import cast

from agents.ports import PoseMissed
from agents.robot import Robot, scale_to_limits
from fleet.errors import FleetError
from fleet.net import Publisher
from fleet.runtime import ProcessConfig, ProcessRuntime, build_parser, config_from_args

__all__ = ["PoseMissed", "Robot", "cli", "main", "scale_to_limits"]


def main(config: ProcessConfig) -> int:
    """Run one robot until Control(stop) or a signal. Returns 0, or 2 on bad input (one
    line on stderr: a missing or unknown --id, an unreadable scenario)."""
    if config.ident is None:
        print("robot: --id is required", file=sys.stderr)
        return 2
    try:
        scenario = config.load_scenario()
    except FleetError as exc:
        print(f"robot-{config.ident}: {exc}", file=sys.stderr)
        return exc.exit_code
    known = scenario.robot_ids()
    if config.ident not in known:
        print(f"robot: --id {config.ident!r} is not a robot of scenario {scenario.name!r} "
              f"(known ids: {', '.join(known)})", file=sys.stderr)
        return 2
    with ProcessRuntime(config, role="robot") as rt:
        rt.install_faults(scenario)
        robot = Robot(rt, scenario, config.ident)
        # a ProcessRuntime's node makes fleet.net Publishers
        must_match = cast("list[Publisher]", robot.declare())
        unmatched = rt.ready(must_match, timeout_s=10.0)
        if unmatched:
            print(f"{rt.name}: no subscriber yet for {[p.key for p in unmatched]}",
                  file=sys.stderr)
        rt.wait_start()
        robot.telemetry_on = robot.ports.tel.has_subscribers()
        try:
            robot.run()
        finally:
            robot.close_states()
            m = robot.metrics()
            rt.publish_metrics(samples=m.samples, counters=m.counters, extra=m.extra)
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """The command line: parse the arguments, then `main`."""
    args = build_parser("agents", with_ident=True).parse_args(argv)
    return main(config_from_args(args))
