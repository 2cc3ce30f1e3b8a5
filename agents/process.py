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
from agents.robot import Robot
from agents.tick import scale_to_limits
from fleet.errors import ConfigError
from fleet.net import Publisher
from fleet.runtime import ProcessConfig, ProcessRuntime, run_cli

__all__ = ["PoseMissed", "Robot", "cli", "main", "scale_to_limits"]


def main(config: ProcessConfig) -> int:
    """Run one robot until Control(stop) or a signal; returns 0. Bad input raises a
    FleetError (ConfigError for a missing --id, or one that names no robot of the scenario:
    the message names it and the known ids), which `cli` prints as one line, exit 2."""
    if config.ident is None:
        raise ConfigError("--id is required")
    scenario = config.load_scenario()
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
    """Parse arguments (the only place that does) and run `main`."""
    return run_cli("agents", main, argv, with_ident=True)
