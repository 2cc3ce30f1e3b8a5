"""A robot's own Python work per control tick against fleet size, in one process without
Zenoh: `Robot.step` driven through fleet.testing.FakeRuntime on generated c x 4 grids.

Each tick, the robot gets what the fleet would send it, built beforehand: its neighbours'
States (carrying their round-0 consensus), and, for a member, its leader's Dissemination of
the other c - 1 groups' ellipses; for the leader, the other leaders' Ellipses of the previous
tick. The robots stand at their start poses (the message pattern and the rows are the
fleet's; the motion does not matter for the cost). CPU time (time.process_time) of each
`step` is taken; the first ticks are left out. Printed: median and p90 per tick [us] for a
member (g0r1) and the leader (g0r0) of group g0, and the ratio to the smallest size.
This is the part of a robot's CPU per tick that is ours (decoding is left out: messages
are delivered as objects); bench_scale measures whole processes.

`--near K`: only the K nearest other groups' ellipses reach the robot (the pattern of
area sharing, which delivers about 4 in a grid; the robot's rows are the same code), so a
growth with c at fixed K is work that does not come from the ellipses.

Usage: .venv/bin/python -m bench.bench_robot_step [--sizes 4,8,16,32] [--ticks 300]
       [--near K] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import statistics
import time

from agents.robot import Robot
from bench._md import emit, machine
from fleet.geometry import lookahead_point
from fleet.scenario import Scenario
from fleet.scenario.generate import generate_grid_scenario
from fleet.scenario.load import scenario_from_data
from fleet.testing import FakeRuntime
from fleet.wire.messages import Dissemination, Ellipse, EllipseState, Pose, State

HEADING = "Robot step against fleet size (bench_robot_step)"


def _centre(sc: Scenario, gid: str) -> tuple[float, float]:
    """A group's start centroid [m, world frame]."""
    g = sc.group(gid)
    xs = [r.start[0] for r in g.robots]
    ys = [r.start[1] for r in g.robots]
    return sum(xs) / len(xs), sum(ys) / len(ys)


def _sent(sc: Scenario, me: str, near: int | None) -> set[str]:
    """The groups whose ellipses reach group `me`: all, or the `near` nearest others (what
    area sharing delivers, about 4 of them in a grid) and `me`'s own."""
    others = [g.id for g in sc.groups if g.id != me]
    if near is not None:
        mx, my = _centre(sc, me)
        others = sorted(others, key=lambda h: (_centre(sc, h)[0] - mx) ** 2
                        + (_centre(sc, h)[1] - my) ** 2)[:near]
    return {me, *others}


def _ellipses(sc: Scenario, tick: int, skip: str, keep: set[str]) -> list[EllipseState]:
    """The ellipses of the groups in `keep` but `skip`'s, centred on their start centroids,
    stamped at tick."""
    out = []
    for g in sc.groups:
        if g.id == skip or g.id not in keep:
            continue
        out.append(EllipseState(group=g.id, centre=_centre(sc, g.id),
                                a=float(g.ellipse.a or 0.6), b=float(g.ellipse.b or 0.4),
                                theta=0.0, stamp=tick / sc.rates.control_hz))
    return out


def _feed(rt: FakeRuntime, sc: Scenario, rid: str, leader: str, tick: int,
          keep: set[str]) -> None:
    """What robot `rid` receives for `tick` before its pose; ellipses of `keep` only."""
    g = sc.group_of(rid)
    dt = 1.0 / sc.rates.control_hz
    for nid, _ in g.neighbours(rid):
        r = sc.robot_by_id(nid)
        p = lookahead_point(r.start, sc.robot.lookahead_m)
        xy = (float(p[0]), float(p[1]))
        rt.node.deliver(rt.keys.state(g.id, nid), State(
            seq=tick, stamp=tick * dt, tick=tick, sender=f"robot-{nid}", robot=nid,
            point=xy, centroid=xy))
    if rid == leader:
        if tick >= 1:
            for e in _ellipses(sc, tick - 1, g.id, keep):
                og = sc.group(e.group)
                rt.node.deliver(rt.keys.ellipse(og.id), Ellipse(
                    seq=tick, stamp=(tick - 1) * dt, tick=tick - 1,
                    sender=f"robot-{og.robots[0].id}", ellipse=e))
    else:
        rt.node.deliver(rt.keys.dissemination(g.id), Dissemination(
            seq=tick, stamp=tick * dt, tick=tick, sender=f"robot-{leader}", group=g.id,
            ellipses=_ellipses(sc, max(0, tick - 1), g.id, keep)))


def step_times_us(sc: Scenario, rid: str, ticks: int, warm: int = 20,
                  near: int | None = None) -> list[float]:
    """CPU time [us] of Robot.step for ticks warm..ticks-1; `near`: only the ellipses of
    that many nearest other groups reach the robot (None: every group's)."""
    leader = sc.group_of(rid).robots[0].id
    keep = _sent(sc, sc.group_of(rid).id, near)
    rt = FakeRuntime(ident=rid, lockstep_timeout_s=0.5)
    robot = Robot(rt, sc, rid)
    robot.declare()
    robot.telemetry_on = False  # as in a run without recorder
    x, y, phi = sc.robot_by_id(rid).start
    out: list[float] = []
    for k in range(ticks):
        _feed(rt, sc, rid, leader, k, keep)
        pose = Pose(seq=k, stamp=k / sc.rates.control_hz, tick=k, sender="camera", robot=rid,
                    x=x, y=y, phi=phi)
        c0 = time.process_time()
        robot.step(pose, time.perf_counter())
        c1 = time.process_time()
        rt.node.clear()
        if k >= warm:
            out.append((c1 - c0) * 1e6)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="4,8,16,32", help="numbers of groups of 4")
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--near", type=int, default=None,
                    help="only the ellipses of this many nearest other groups (area "
                    "sharing's pattern); default: every group's")
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    a = ap.parse_args(argv)
    started = machine()
    rows = []
    base: dict[str, float] = {}
    for c in [int(x) for x in a.sizes.split(",")]:
        sc = scenario_from_data(generate_grid_scenario(c, 4), f"grid_{c}x4")
        g0 = sc.groups[0]
        for role, rid in (("member", g0.robots[1].id), ("leader", g0.robots[0].id)):
            t = step_times_us(sc, rid, a.ticks, near=a.near)
            med = statistics.median(t)
            p90 = statistics.quantiles(t, n=10)[-1]
            base.setdefault(role, med)
            rows.append(f"| {c}x4 | {role} ({rid}) | {med:.0f} | {p90:.0f} | "
                        f"{med / base[role]:.2f} |")
            print(rows[-1], flush=True)
    cmd = f".venv/bin/python -m bench.bench_robot_step --sizes {a.sizes} --ticks {a.ticks}"
    if a.near is not None:
        cmd += f" --near {a.near}"
    text = f"""Command: `{cmd}`; {started}.

`Robot.step` in one process through fleet.testing.FakeRuntime (no Zenoh, messages handed
over as objects), generated grids of c groups of 4, {a.ticks} ticks, the first 20 left out;
CPU time per tick (bench/bench_robot_step.py docstring).

| fleet | robot | median [us] | p90 [us] | median / smallest fleet |
|---|---|---:|---:|---:|
{chr(10).join(rows)}
"""
    emit(HEADING, text, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
