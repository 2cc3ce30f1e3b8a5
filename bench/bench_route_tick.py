"""What following a route costs a robot per control tick (issue 20: planning stays off the
per-tick path): `Robot.step` in one process (bench_robot_step's FakeRuntime feed), with
controller.planner = "se2" against "off" on the same scenario, paired in ABBA order in one
run. The route's share of a tick is the reference (the carrot along the path, the
rotation fit) and the right-of-way check; the plan itself is made before the first tick.

Usage: .venv/bin/python -m bench.bench_route_tick [--pairs 4] [--ticks 300]
       [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from bench._md import emit, machine
from bench.bench_robot_step import step_times_us
from fleet.scenario import Scenario
from fleet.scenario.generate import generate_grid_scenario
from fleet.scenario.load import load_scenario, scenario_from_data

HEADING = "Route following per control tick (bench_route_tick)"
ROOT = Path(__file__).resolve().parents[1]


def _with_planner(sc: Scenario, planner: str) -> Scenario:
    ctl = sc.controller.model_copy(update={"planner": planner})
    return sc.model_copy(update={"controller": ctl})


def _cases() -> list[tuple[str, Scenario, str]]:
    grid = scenario_from_data(generate_grid_scenario(4, 4), "grid_4x4")
    s1 = load_scenario(ROOT / "scenarios" / "paper_s1.toml")
    pocket = load_scenario(ROOT / "scenarios" / "suite" / "u_pocket_inside.toml")
    out = [("grid 4x4, member", grid, grid.groups[0].robots[1].id),
           ("grid 4x4, leader", grid, grid.groups[0].robots[0].id),
           ("paper_s1, r2", s1, "r2"),
           ("u_pocket_inside, member", pocket, pocket.groups[0].robots[1].id)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=4, help="ABBA pairs per case")
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    a = ap.parse_args(argv)
    started = machine()
    rows = []
    for name, sc, rid in _cases():
        on_sc, off_sc = _with_planner(sc, "se2"), _with_planner(sc, "off")
        on, off, ratios = [], [], []
        for i in range(a.pairs):
            order = [(on_sc, on), (off_sc, off)] if i % 2 == 0 else [(off_sc, off), (on_sc, on)]
            meds = {}
            for s, sink in order:
                m = statistics.median(step_times_us(s, rid, a.ticks))
                sink.append(m)
                meds[id(sink)] = m
            ratios.append(meds[id(on)] / meds[id(off)])
        rows.append(f"| {name} | {statistics.median(on):.0f} | {statistics.median(off):.0f} | "
                    f"{statistics.median(ratios):.3f} ({min(ratios):.3f}-{max(ratios):.3f}) |")
        print(rows[-1], flush=True)
    cmd = f".venv/bin/python -m bench.bench_route_tick --pairs {a.pairs} --ticks {a.ticks}"
    text = f"""Command: `{cmd}`; {started}.

`Robot.step` CPU per tick (time.process_time, median over {a.ticks} ticks less the first
20, then the median over {a.pairs} ABBA pairs), the robot standing at its start pose fed
what the fleet sends it (bench_robot_step); "route" is controller.planner = "se2", "straight"
the same scenario with "off"; the ratio is the median of the per-pair ratios (range).

| case | route [us] | straight [us] | route / straight |
|---|---:|---:|---:|
""" + "\n".join(rows) + "\n"
    emit(HEADING, text, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
