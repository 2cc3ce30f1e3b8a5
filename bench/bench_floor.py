"""The floor under the runtime targets on this machine: a "null fleet" and a bare process.

Null fleet: the same processes and the same lockstep message pattern as a fleet of
`--robots` robots in groups of `--group` (default: one group) on complete graphs (paper_s1
for 4; a generated c x 4 grid with --group 4, as bench_scale runs it), over the same
embedded Zenoh router, but with no mathematics, no pydantic and no bookkeeping: raw bytes
only. Each robot also measures the CPU time of its tick loop (time.process_time).
Per tick: the plant publishes truth -> the camera publishes one pose per robot -> each robot
publishes its state, waits for every neighbour's state of the tick, publishes its command ->
the plant waits for every command, then publishes the next truth. Each robot measures
"own pose received -> command published", the report's control latency.

Bare process: resident memory of a process that imports numpy, zenoh, pydantic and piqp,
defines one pydantic model and opens one Zenoh client session (what every robot process
needs before any code of ours runs).

Usage: .venv/bin/python -m bench.bench_floor [--robots 4] [--ticks 2000] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from bench._md import emit, machine
from fleet.net import ZenohEndpoints, free_loopback_port, open_session
from fleet.wire.keys import Category, qos

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Floor (null fleet, bare process)"


def _session(ep: str) -> zenoh.Session:
    return open_session(ZenohEndpoints(mode="client", connect=(ep,)))


def _publisher(s: zenoh.Session, key: str, cat: Category) -> zenoh.Publisher:
    """A publisher with the fleet's own QoS for that message kind (fleet.wire.keys.qos)."""
    q = qos(cat)
    return s.declare_publisher(key, priority=q.priority,
                               congestion_control=q.congestion_control, express=q.express)


def _plant(ep: str, n: int, ticks: int) -> None:
    s = _session(ep)
    truth = _publisher(s, "null/truth", Category.TRUTH)
    got: dict[int, int] = {}
    cond = threading.Condition()

    def on_cmd(sample: zenoh.Sample) -> None:
        k = int(sample.payload.to_bytes()[:8])
        with cond:
            got[k] = got.get(k, 0) + 1
            if got[k] == n:
                cond.notify()

    subs = [s.declare_subscriber(f"null/r{i}/cmd", on_cmd) for i in range(n)]
    # start once the camera and every robot have declared their subscribers (their tokens);
    # 128 interpreters importing numpy and zenoh on 2 cores take about a minute
    deadline = time.monotonic() + 60.0 + 1.0 * n
    while len(list(s.liveliness().get("null/ready/*", timeout=1.0))) < n + 1:
        if time.monotonic() > deadline:
            raise SystemExit("null plant: the others never became ready")
        time.sleep(0.05)  # start-up only
    time.sleep(0.2)  # let the router finish propagating the declarations
    t0 = time.perf_counter()
    for k in range(ticks):
        truth.put(b"%08d" % k + b"x" * 1500)  # a Truth with substeps is about 1.5 kB
        with cond:
            if not cond.wait_for(lambda k=k: got.get(k, 0) == n, timeout=10.0):  # type: ignore[misc]
                raise SystemExit(f"null plant: tick {k} incomplete")
    wall = time.perf_counter() - t0
    print(json.dumps({"ticks": ticks, "wall_s": wall}), flush=True)
    del subs
    s.close()


def _camera(ep: str, n: int, ticks: int) -> None:
    s = _session(ep)
    pubs = [_publisher(s, f"null/r{i}/pose", Category.POSE) for i in range(n)]
    done = threading.Event()

    def on_truth(sample: zenoh.Sample) -> None:
        k = sample.payload.to_bytes()[:8]
        for p in pubs:
            p.put(k + b"y" * 110)
        if int(k) == ticks - 1:
            done.set()

    sub = s.declare_subscriber("null/truth", on_truth)
    token = s.liveliness().declare_token("null/ready/camera")
    done.wait(600)
    del token
    del sub
    s.close()


def _robot(ep: str, n: int, ticks: int, me: int, group: int, rounds: int = 0) -> None:
    """Robot `me` of `n` in groups of `group` consecutive ids (complete graph in each);
    `rounds` exchanges more per tick after the states (a consensus round each: publish,
    wait for every neighbour's)."""
    s = _session(ep)
    first = me - me % group
    peers = [j for j in range(first, min(n, first + group)) if j != me]
    state = _publisher(s, f"null/r{me}/state", Category.STATE)
    cmd = _publisher(s, f"null/r{me}/cmd", Category.COMMAND)
    cond = threading.Condition()
    poses: list[tuple[int, float]] = []
    states: dict[int, int] = {}
    need = len(peers)

    def on_pose(sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        k = sample.payload.to_bytes()[:8]
        state.put(k + b"s" * 100)
        with cond:
            poses.append((int(k), t))
            cond.notify()

    def on_state(sample: zenoh.Sample) -> None:
        k = int(sample.payload.to_bytes()[:8])
        with cond:
            states[k] = states.get(k, 0) + 1
            if states[k] == need:
                cond.notify()

    cons = _publisher(s, f"null/r{me}/cons", Category.CONSENSUS)
    heard: dict[tuple[int, int], int] = {}

    def on_cons(sample: zenoh.Sample) -> None:
        k, r = int(sample.payload.to_bytes()[:8]), int(sample.payload.to_bytes()[8:12])
        with cond:
            heard[(k, r)] = heard.get((k, r), 0) + 1
            if heard[(k, r)] == need:
                cond.notify()

    subs = [s.declare_subscriber(f"null/r{me}/pose", on_pose)]
    subs += [s.declare_subscriber(f"null/r{j}/state", on_state) for j in peers]
    if rounds:
        subs += [s.declare_subscriber(f"null/r{j}/cons", on_cons) for j in peers]
    token = s.liveliness().declare_token(f"null/ready/r{me}")
    lat: list[float] = []
    cpu0 = time.process_time()
    for k in range(ticks):
        if k == 1:  # from the first tick on: what a tick costs, not the wait for the start
            cpu0 = time.process_time()
        with cond:
            # the first pose comes once every process is up (the plant's deadline)
            cond.wait_for(lambda k=k: bool(poses) and poses[0][0] == k  # type: ignore[misc]
                          and states.get(k, 0) == need,
                          timeout=30.0 if k else 90.0 + 1.0 * n)
            if not poses:
                raise SystemExit(f"null robot {me}: no pose for tick {k}")
            _, t_recv = poses.pop(0)
            states.pop(k, None)
        for r in range(rounds):
            cons.put(b"%08d%04d" % (k, r) + b"q" * 120)  # a Consensus is about 130 bytes
            with cond:
                if not cond.wait_for(lambda k=k, r=r: heard.get((k, r), 0) == need,  # type: ignore[misc]
                                     timeout=30.0):
                    raise SystemExit(f"null robot {me}: no round {r} of tick {k}")
                heard.pop((k, r), None)
        cmd.put(b"%08d" % k + b"c" * 100)
        lat.append((time.perf_counter() - t_recv) * 1e3)
    cpu_s = time.process_time() - cpu0
    print(json.dumps({"latency_ms": lat, "cpu_s": cpu_s, "cpu_ticks": max(1, ticks - 1)}),
          flush=True)
    del subs, token
    s.close()


def null_fleet(robots: int, ticks: int, group: int | None = None,
               rounds: int = 0) -> dict[str, float]:
    """Run the null fleet (groups of `group` robots, default one group; `rounds` consensus
    exchanges per tick after the states); returns ticks per second, the latency
    median/p99 [ms] and the median CPU per robot per tick [ms]."""
    group = group or robots
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    me = [sys.executable, "-m", "bench.bench_floor", "--role"]
    procs: list[subprocess.Popen[str]] = [
        subprocess.Popen([*me, "camera", ep, str(robots), str(ticks)], env=env, cwd=ROOT,
                         text=True)
    ]
    procs += [subprocess.Popen([*me, f"robot{i}:{group}:{rounds}", ep, str(robots), str(ticks)],
                               env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True)
              for i in range(robots)]
    plant = subprocess.Popen([*me, "plant", ep, str(robots), str(ticks)], env=env, cwd=ROOT,
                             stdout=subprocess.PIPE, text=True)
    out_p, _ = plant.communicate(timeout=900)
    lat: list[float] = []
    cpu_ms: list[float] = []
    for p in procs[1:]:
        out, _ = p.communicate(timeout=120)
        res = json.loads(out.strip().splitlines()[-1])
        lat += res["latency_ms"]
        cpu_ms.append(res["cpu_s"] * 1e3 / res["cpu_ticks"])
    procs[0].wait(timeout=60)
    router.close()
    pl = json.loads(out_p.strip().splitlines()[-1])
    return {
        "ticks_per_s": pl["ticks"] / pl["wall_s"],
        "latency_median_ms": float(np.median(lat)),
        "latency_p99_ms": float(np.percentile(lat, 99)),
        "cpu_ms_per_robot_tick": float(np.median(cpu_ms)),
    }


def bare_process_rss_mib() -> float:
    """VmRSS [MiB] of a child that imports the stack, defines one model, opens a session."""
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    code = (
        "import re, time, numpy, zenoh, pydantic, piqp\n"
        "from fleet.net import ZenohEndpoints, open_session\n"
        "class M(pydantic.BaseModel):\n    x: float\n"
        f"s = open_session(ZenohEndpoints(mode='client', connect=({ep!r},)))\n"
        "time.sleep(0.5)\n"
        "print(re.search(r'VmRSS:\\s+(\\d+)', open('/proc/self/status').read()).group(1))\n"
        "s.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120,
                         check=True).stdout
    router.close()
    return int(out.strip().splitlines()[-1]) / 1024


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=0,
                    help="consensus exchanges per tick after the states (a Consensus each)")
    ap.add_argument("--control-hz", type=float, default=20.0,
                    help="to express ticks/s as a real-time factor")
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    ap.add_argument("--role", nargs=4, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role:
        role, ep, n, ticks = a.role[0], a.role[1], int(a.role[2]), int(a.role[3])
        if role == "plant":
            _plant(ep, n, ticks)
        elif role == "camera":
            _camera(ep, n, ticks)
        else:
            me, group, rounds = ([*role.removeprefix("robot").split(":"), "", ""])[:3]
            _robot(ep, n, ticks, int(me), int(group or n), int(rounds or 0))
        return 0
    fleet = null_fleet(a.robots, a.ticks, rounds=a.rounds)
    rss = bare_process_rss_mib()
    factor = fleet["ticks_per_s"] / a.control_hz
    cmd = (f".venv/bin/python -m bench.bench_floor --robots {a.robots} --ticks {a.ticks} "
           + (f"--rounds {a.rounds} " if a.rounds else "") + "--write BENCHMARKS.md")
    rows = [
        (f"ticks per second (real-time factor at {a.control_hz:g} Hz)",
         f"{fleet['ticks_per_s']:.0f} ({factor:.1f}x)", ">= 10x"),
        ("control latency p50 (pose in -> command out)",
         f"{fleet['latency_median_ms']:.2f} ms", ""),
        ("control latency p99", f"{fleet['latency_p99_ms']:.2f} ms", "<= 2 ms"),
        ("CPU per robot per tick (the robot process, over its tick loop)",
         f"{fleet['cpu_ms_per_robot_tick']:.3f} ms", ""),
        ("RSS: numpy, zenoh, pydantic, piqp imported, one model, one client session",
         f"{rss:.1f} MiB ({rss * 1.048576:.1f} MB)", "<= 60 MB per robot"),
    ]
    table = "\n".join(f"| {a_} | {b_} | {c_} |" for a_, b_, c_ in rows)
    text = f"""Command: `{cmd}`

Machine: {machine()}. Shared and noisy: one run.

What the runtime targets are up against on this machine, measured without any code of ours
on the hot path (bench/bench_floor.py docstring): a null fleet with paper_s1's processes and
lockstep message pattern ({a.robots} robots, complete graph, {a.ticks} ticks, raw bytes, the
fleet's QoS per message kind, same embedded router), and one bare process.

| figure | null fleet / bare process | target for the real fleet |
|---|---:|---:|
{table}
"""
    emit(HEADING, text, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
