"""The per-message path of a fleet process (issue 24, part 3): Zenoh callbacks on Zenoh's
own thread (today's `Node` with `direct_callbacks`) against Zenoh's channel handlers
drained by the worker thread once per tick, measured as CPU per tick of a subscriber
process, paired and interleaved in one run.

Two OS processes per pass, each with its own Zenoh session on loopback (explicit tcp
endpoint, multicast scouting off: fleet.net.session): the publisher is a router (as the
orchestrator's session is), the subscriber a client of it (as a robot is). Per tick, at
`--hz` in real time, the publisher puts K messages on K keys with the fleet's QoS for
their kind (fleet.wire.keys.qos), then the tick's Pose of the subscriber's robot. The K
messages are what a robot hears in a tick: the first min(K, 3) are neighbour States (the
round-0 consensus carried, as robots send them), the others are other groups' leaders'
Ellipses (K = 4: a member of a group of 4 that also hears one ellipse; K = 32: a leader
at about 30x4 with every group's ellipse), built with the real models from a seeded
numpy Generator and encoded with the real encoding (fleet.wire.messages.encode).

The subscriber (variant):
  callback  one `zenoh.handlers.Callback(fn, indirect=False)` per key: fn does the work of
            `Node.subscribe` (size check, copy out, `screen` with the real model, traffic
            count in a `Counters`, `Mailbox.put`) on Zenoh's receive thread; the Pose's
            callback pushes a pose event; the worker thread waits for it
            (`Mailbox.wait_event`, as agents/robot.py does), then `wait_settled` for the
            tick's K entries (as agents/peers.py does), then reads them (`Mailbox.get`).
  fifo      one `zenoh.handlers.FifoChannel(--capacity)` per key: the worker blocks on the
            Pose channel's `recv()`, decodes the pose, then drains every other channel with
            `try_recv()` doing the same per-message work into the same Mailbox; a key whose
            message of the tick is not in yet (the Pose has a higher priority and may
            overtake) is waited for with `recv()` (counted as "late"); then the same reads.
  ring      the same with `zenoh.handlers.RingChannel(--capacity)`.

Measured in the subscriber over `--ticks` ticks after `--warmup` ticks: CPU time of the
process (time.process_time: every thread, Zenoh's included) and of its worker thread
(time.thread_time) per tick; at the end its OS threads (/proc/self/status) and PSS/USS
(/proc/self/smaps_rollup); the wall latency from the Pose's publication (the publisher's
time.perf_counter just before the put: CLOCK_MONOTONIC, one clock for both processes) to
the worker having read the tick's K messages, median over the ticks; and every message
counted on arrival: a pass that lost one (or read a tick without all of its K messages)
is flagged and left out of the medians and ratios.

Passes alternate by repetition (ABBA: callback, fifo, ring, then ring, fifo, callback),
each K apart; the table gives medians over the repetitions and the median (and range) of
each repetition's ratio variant / callback. The machine is shared: compare the ratios.

Usage: .venv/bin/python -m bench.bench_delivery [--keys 4,32] [--ticks 400] [--warmup 40]
       [--hz 20] [--reps 4] [--variants callback,fifo,ring] [--capacity 16]
       [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench._md import emit, machine
from fleet.net import ZenohEndpoints, free_loopback_port, open_session
from fleet.net.mailbox import Mailbox, Slot
from fleet.net.node import Counters, screen
from fleet.wire.checks import DEFAULT_MAX_BYTES
from fleet.wire.keys import Category, Keys, qos
from fleet.wire.messages import Ellipse, EllipseState, Header, Message, Pose, State, encode

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Per-message path: Zenoh callbacks vs channels (issue 24, part 3)"
VARIANTS = ("callback", "fifo", "ring")
NEIGHBOURS = 3  # the States of a group of 4; the other keys carry Ellipses
KEYS = Keys("bench")
POSE_KEY = KEYS.pose("g1", "r1")
WAIT_S = 10.0  # longest wait for one tick's pose or messages before a pass fails


@dataclass(frozen=True)
class Spec:
    """One subscribed key: its model, category, sender and mailbox slot."""

    key: str
    model: type[Message]
    category: Category
    peer: str
    slot: Slot[Message]


def specs(k: int) -> list[Spec]:
    """The K keys of a tick: min(K, 3) neighbour States, then other groups' Ellipses."""
    out = []
    for j in range(k):
        if j < NEIGHBOURS:
            rid = f"r{j + 2}"
            out.append(Spec(KEYS.state("g1", rid), State, Category.STATE, f"robot-{rid}",
                            Slot(State, "state", rid)))
        else:
            gid = f"g{j - NEIGHBOURS + 2}"
            out.append(Spec(KEYS.ellipse(gid), Ellipse, Category.ELLIPSE,
                            f"robot-{gid}-leader", Slot(Ellipse, "ellipse", gid)))
    return out


def tick_messages(ss: list[Spec], tick: int, dt: float,
                  rng: np.random.Generator) -> list[Message]:
    """The K messages of `tick` (positions within a 40 m field, real models)."""
    out: list[Message] = []
    stamp = tick * dt
    for j, s in enumerate(ss):
        x = rng.uniform(-20.0, 20.0, size=8)
        hdr = Header(stamp=stamp, tick=tick, sender=s.peer)
        if s.model is State:
            out.append(State(seq=tick, robot=s.slot.source, point=(x[0], x[1]),
                             velocity=(x[2] / 40, x[3] / 40), centroid=(x[4], x[5]), **hdr))
        else:
            a = 1.0 + abs(x[2]) / 10
            out.append(Ellipse(seq=tick, ellipse=EllipseState(
                group=s.slot.source, centre=(x[0], x[1]), a=a, b=a * 0.6,
                theta=x[3] / 7, centre_velocity=(x[4] / 40, x[5] / 40),
                theta_rate=x[6] / 200, stamp=stamp - dt * (j % 2)), **hdr))
    return out


# -- the publisher ------------------------------------------------------------------------
def _publisher(ep: str, k: int, ticks: int, hz: float, seed: int) -> None:
    """Router session; waits for the subscriber's K + 1 subscriptions, then publishes
    `ticks` ticks; after stdin closes (the subscriber is done), prints the pose times."""
    s = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    ss = specs(k)

    def pub(key: str, cat: Category) -> zenoh.Publisher:
        q = qos(cat)
        return s.declare_publisher(key, priority=q.priority,
                                   congestion_control=q.congestion_control, express=q.express)

    pubs = [pub(x.key, x.category) for x in ss]
    pose_pub = pub(POSE_KEY, Category.POSE)
    deadline = time.monotonic() + 60.0
    for p in [*pubs, pose_pub]:
        status: Any = p.matching_status  # typed bool by the stubs: a MatchingStatus
        while not status.matching:
            if time.monotonic() > deadline:
                raise SystemExit("bench_delivery publisher: no subscriber within 60 s")
            time.sleep(0.01)  # start-up only
            status = p.matching_status
    time.sleep(0.3)
    rng = np.random.default_rng(seed)
    dt = 1.0 / hz
    t_pub: list[float] = []
    nbytes = 0
    t0 = time.perf_counter()
    for tick in range(ticks):
        payloads = [encode(m) for m in tick_messages(ss, tick, dt, rng)]
        x = rng.uniform(-20.0, 20.0, size=3)
        pose = encode(Pose(seq=tick, stamp=tick * dt, tick=tick, sender="camera", robot="r1",
                           x=x[0], y=x[1], phi=x[2] / 7))
        for p, b in zip(pubs, payloads, strict=True):
            p.put(b)
        t_pub.append(time.perf_counter())
        pose_pub.put(pose)
        nbytes = sum(map(len, payloads))
        time.sleep(max(0.0, t0 + (tick + 1) * dt - time.perf_counter()))
    sys.stdin.read()
    print(json.dumps({"t_pub": t_pub, "bytes_per_tick": nbytes,
                      "late_s": time.perf_counter() - t0 - ticks * dt}), flush=True)
    s.close()


# -- the subscriber -----------------------------------------------------------------------
class Intake:
    """The per-message work of `Node.subscribe` (fleet/net/node.py) for one process: the
    size before the copy, the copy, `screen` with the real model, the traffic count, and
    the mailbox put; exceptions counted, never raised (Node's guard). Runs on Zenoh's
    thread (callback) or on the worker (channels)."""

    def __init__(self, ss: list[Spec], mb: Mailbox) -> None:
        self.ss = ss
        self.mb = mb
        self.counters = Counters()
        self.arrived = [0] * (len(ss) + 1)  # by key index; the last: poses
        self.bad = 0  # rejected or raised

    def deliver(self, i: int, sample: zenoh.Sample) -> None:
        try:
            s = self.ss[i]
            if len(sample.payload) > DEFAULT_MAX_BYTES:
                self.bad += 1
                return
            payload = sample.payload.to_bytes()
            msg, _reason = screen(s.model, payload, None)
            if msg is None:
                self.bad += 1
                return
            self.counters.add("received", s.category, s.peer, len(payload))
            self.arrived[i] += 1
            self.mb.put(s.slot, msg)
        except Exception:
            self.bad += 1

    def pose(self, sample: zenoh.Sample) -> Pose | None:
        try:
            payload = sample.payload.to_bytes()
            msg, _reason = screen(Pose, payload, None)
            if msg is None:
                self.bad += 1
                return None
            self.counters.add("received", Category.POSE, "camera", len(payload))
            self.arrived[-1] += 1
            return msg
        except Exception:
            self.bad += 1
            return None


def _proc_status() -> tuple[int, int, int]:
    """(OS threads, PSS KiB, USS KiB) of this process."""
    threads = 0
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Threads:"):
                threads = int(line.split()[1])
    vals: dict[str, int] = {}
    with open("/proc/self/smaps_rollup") as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 2 and parts[1].isdigit():
                vals[parts[0].rstrip(":")] = int(parts[1])
    return threads, vals["Pss"], vals["Private_Clean"] + vals["Private_Dirty"]


def _callback_path(s: zenoh.Session, intake: Intake) -> tuple[Callable[[], Pose],
                                                              Callable[[int], int], list[Any]]:
    """Today's path: next pose (from the mailbox's events) and the tick's gather."""
    mb = intake.mb
    slots = [x.slot for x in intake.ss]

    def on(i: int) -> Callable[[zenoh.Sample], None]:
        return lambda sample: intake.deliver(i, sample)

    def on_pose(sample: zenoh.Sample) -> None:
        msg = intake.pose(sample)
        if msg is not None:
            mb.push_event((msg, time.perf_counter()))

    subs = [s.declare_subscriber(x.key, zenoh.handlers.Callback(on(i), indirect=False))
            for i, x in enumerate(intake.ss)]
    subs.append(s.declare_subscriber(POSE_KEY,
                                     zenoh.handlers.Callback(on_pose, indirect=False)))
    pending: list[object] = []

    def next_pose() -> Pose:
        while not pending:
            pending.extend(mb.wait_event(WAIT_S))
            if not pending:
                raise SystemExit(f"bench_delivery subscriber: no pose within {WAIT_S} s")
        ev = pending.pop(0)
        if not (isinstance(ev, tuple) and isinstance(ev[0], Pose)):
            raise SystemExit(f"bench_delivery subscriber: unexpected event {ev!r}")
        return ev[0]

    def gather(tick: int) -> int:
        mb.wait_settled(slots, tick, timeout_s=WAIT_S)  # what is missing reads as None
        return 0

    return next_pose, gather, subs


def _channel_path(s: zenoh.Session, intake: Intake, variant: str,
                  capacity: int) -> tuple[Callable[[], Pose], Callable[[int], int], list[Any]]:
    """A channel per key, drained by the worker once per tick (when the pose arrives)."""
    mb = intake.mb

    def handler() -> Any:
        if variant == "fifo":
            return zenoh.handlers.FifoChannel(capacity)
        return zenoh.handlers.RingChannel(capacity)

    subs = [s.declare_subscriber(x.key, handler()) for x in intake.ss]
    pose_sub = s.declare_subscriber(POSE_KEY, handler())

    def next_pose() -> Pose:
        while True:
            msg = intake.pose(pose_sub.recv())
            if msg is not None:
                return msg

    def gather(tick: int) -> int:
        """Drain every channel; wait (`recv`) on a key whose tick's message is not in.
        Returns how many keys had to be waited for."""
        for i, sub in enumerate(subs):
            sample = sub.try_recv()
            while sample is not None:
                intake.deliver(i, sample)
                sample = sub.try_recv()
        late = 0
        for i, (sub, x) in enumerate(zip(subs, intake.ss, strict=True)):
            if mb.get(x.slot, tick) is not None:
                continue
            late += 1
            while (m := mb.latest(x.slot)) is None or m.tick < tick:
                intake.deliver(i, sub.recv())
        return late

    return next_pose, gather, [*subs, pose_sub]


def _subscriber(ep: str, variant: str, k: int, ticks: int, warmup: int,
                capacity: int) -> None:
    """Client session; runs `ticks` ticks of `variant`; prints its figures as JSON."""
    s = open_session(ZenohEndpoints(mode="client", connect=(ep,)))
    mb = Mailbox()
    intake = Intake(specs(k), mb)
    if variant == "callback":
        next_pose, gather, subs = _callback_path(s, intake)
    else:
        next_pose, gather, subs = _channel_path(s, intake, variant, capacity)
    slots = [x.slot for x in intake.ss]
    t_read: list[float] = []
    short = late = 0
    cpu0 = thr0 = 0.0
    for tick in range(ticks):
        if tick == warmup:
            cpu0, thr0 = time.process_time(), time.thread_time()
        pose = next_pose()
        if pose.tick != tick:
            raise SystemExit(f"bench_delivery subscriber: pose of tick {pose.tick}, "
                             f"expected {tick}")
        late += gather(tick)
        got = [mb.get(sl, tick) for sl in slots]
        t = time.perf_counter()
        short += sum(g is None for g in got)
        if tick >= warmup:
            t_read.append(t)
        mb.forget_before(tick - 2)
    cpu, thr = time.process_time() - cpu0, time.thread_time() - thr0
    threads, pss, uss = _proc_status()
    print(json.dumps({"cpu_s": cpu, "worker_s": thr, "t_read": t_read,
                      "arrived": intake.arrived, "bad": intake.bad, "short": short,
                      "late": late, "threads": threads, "pss_kib": pss, "uss_kib": uss}),
          flush=True)
    del subs
    s.close()


# -- the passes ---------------------------------------------------------------------------
def one_pass(variant: str, k: int, ticks: int, warmup: int, hz: float, capacity: int,
             seed: int = 1) -> dict[str, Any]:
    """One publisher and one subscriber process; the subscriber's figures per tick."""
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    total = warmup + ticks
    me = [sys.executable, "-m", "bench.bench_delivery", "--endpoint", ep, "--keys", str(k),
          "--ticks", str(ticks), "--warmup", str(warmup), "--hz", str(hz),
          "--capacity", str(capacity), "--seed", str(seed)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    pub = subprocess.Popen([*me, "--role", "pub"], cwd=ROOT, env=env, text=True,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    sub = subprocess.Popen([*me, "--role", "sub", "--variants", variant], cwd=ROOT, env=env,
                           text=True, stdout=subprocess.PIPE)
    try:
        out_s, _ = sub.communicate(timeout=120 + 3 * total / hz)
        out_p, _ = pub.communicate(input="", timeout=60)
    finally:
        for p in (sub, pub):
            if p.poll() is None:
                p.kill()
                p.wait()
    if sub.returncode != 0 or pub.returncode != 0:
        raise SystemExit(f"{variant} K={k}: subscriber exit {sub.returncode}, publisher "
                         f"exit {pub.returncode}")
    rs = json.loads(out_s.strip().splitlines()[-1])
    rp = json.loads(out_p.strip().splitlines()[-1])
    lat = [(r - p) * 1e3 for r, p in zip(rs["t_read"], rp["t_pub"][warmup:], strict=True)]
    arrived = int(sum(rs["arrived"]))
    expected = (k + 1) * total
    return {
        "variant": variant, "k": k,
        "cpu_us": rs["cpu_s"] * 1e6 / ticks, "worker_us": rs["worker_s"] * 1e6 / ticks,
        "latency_ms": statistics.median(lat), "threads": rs["threads"],
        "pss_mib": rs["pss_kib"] / 1024, "uss_mib": rs["uss_kib"] / 1024,
        "arrived": arrived, "expected": expected, "late": rs["late"],
        "complete": arrived == expected and rs["short"] == 0 and rs["bad"] == 0,
        "bytes_per_tick": rp["bytes_per_tick"], "publisher_late_s": rp["late_s"],
    }


def run(keys: list[int], variants: list[str], reps: int, ticks: int, warmup: int, hz: float,
        capacity: int) -> dict[int, dict[str, list[dict[str, Any]]]]:
    """Every pass: K -> variant -> one result per repetition (ABBA order)."""
    res: dict[int, dict[str, list[dict[str, Any]]]] = {k: {v: [] for v in variants}
                                                        for k in keys}
    for rep in range(reps):
        for k in keys:
            order = variants if rep % 2 == 0 else variants[::-1]
            for v in order:
                r = one_pass(v, k, ticks, warmup, hz, capacity, seed=1 + rep)
                res[k][v].append(r)
                print(f"rep {rep + 1}/{reps} K={k} {v}: {r['cpu_us']:.0f} us/tick "
                      f"(worker {r['worker_us']:.0f}), latency {r['latency_ms']:.2f} ms, "
                      f"{r['threads']} threads, USS {r['uss_mib']:.1f} MiB, "
                      f"{r['arrived']}/{r['expected']} msgs, late {r['late']}, load "
                      f"{os.getloadavg()[0]:.1f}", file=sys.stderr, flush=True)
    return res


def _med(rows: list[dict[str, Any]], f: str) -> float:
    return float(statistics.median(r[f] for r in rows)) if rows else float("nan")


def table(res: dict[int, dict[str, list[dict[str, Any]]]]) -> str:
    lines = ["| K (msgs/tick) | variant | CPU per tick [us] | of it worker thread [us] | "
             "variant / callback (median, range) | latency pose to read, median [ms] | "
             "OS threads | USS / PSS [MiB] | delivered | late keys |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k, by in res.items():
        base = by.get("callback", [])
        for v, rows in by.items():
            ok = [r for r in rows if r["complete"]]
            if v == "callback" or not base:
                ratio = "1"
            else:
                rs = [r["cpu_us"] / b["cpu_us"] for r, b in zip(rows, base, strict=True)
                      if r["complete"] and b["complete"]]
                ratio = (f"{statistics.median(rs):.3f} ({min(rs):.3f}-{max(rs):.3f})"
                         if rs else "-")
            arrived = sum(r["arrived"] for r in rows)
            expected = sum(r["expected"] for r in rows)
            lost = "" if len(ok) == len(rows) else f", {len(rows) - len(ok)} passes incomplete"
            late = "-" if v == "callback" else str(sum(r["late"] for r in rows))
            lines.append(
                f"| {k} ({rows[0]['bytes_per_tick']} B) | {v} | {_med(ok, 'cpu_us'):.0f} | "
                f"{_med(ok, 'worker_us'):.0f} | {ratio} | {_med(ok, 'latency_ms'):.2f} | "
                f"{_med(rows, 'threads'):.0f} | {_med(rows, 'uss_mib'):.1f} / "
                f"{_med(rows, 'pss_mib'):.1f} | {arrived}/{expected}{lost} | {late} |")
    return "\n".join(lines)


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="bench_delivery", description=__doc__.split("\n\n")[0])
    ap.add_argument("--keys", default="4,32", help="K values, comma-separated")
    ap.add_argument("--ticks", type=int, default=400, help="measured ticks per pass")
    ap.add_argument("--warmup", type=int, default=40, help="ticks before the measurement")
    ap.add_argument("--hz", type=float, default=20.0, help="ticks per second (real time)")
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--capacity", type=int, default=16, help="of each channel")
    ap.add_argument("--seed", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--write", default=None, metavar="BENCHMARKS.md")
    ap.add_argument("--role", choices=("pub", "sub"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    try:
        a.keys = [int(x) for x in str(a.keys).split(",")]
    except ValueError:
        ap.error(f"--keys {a.keys!r}: comma-separated integers")
    a.variants = [v for v in str(a.variants).split(",") if v]
    for v in a.variants:
        if v not in VARIANTS:
            ap.error(f"--variants: {v!r} is none of {', '.join(VARIANTS)}")
    if not a.variants or (len(a.variants) > 1 and a.variants[0] != "callback"):
        ap.error("--variants: callback first (the ratios are to it)")
    for name in ("ticks", "reps", "capacity"):
        if getattr(a, name) < 1:
            ap.error(f"--{name} = {getattr(a, name)}: must be >= 1")
    if a.warmup < 0 or a.hz <= 0 or any(k < 1 for k in a.keys):
        ap.error("--warmup >= 0, --hz > 0 and every K >= 1")
    if a.role is not None and (a.endpoint is None or len(a.keys) != 1):
        ap.error("--role needs --endpoint and one K")
    return a


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    if a.role == "pub":
        _publisher(a.endpoint, a.keys[0], a.warmup + a.ticks, a.hz, a.seed)
        return 0
    if a.role == "sub":
        _subscriber(a.endpoint, a.variants[0], a.keys[0], a.warmup + a.ticks, a.warmup,
                    a.capacity)
        return 0
    head = machine()
    res = run(a.keys, a.variants, a.reps, a.ticks, a.warmup, a.hz, a.capacity)
    end = " ".join(f"{x:.2f}" for x in os.getloadavg())
    cmd = (f".venv/bin/python -m bench.bench_delivery --keys {','.join(map(str, a.keys))} "
           f"--ticks {a.ticks} --warmup {a.warmup} --hz {a.hz:g} --reps {a.reps} "
           f"--variants {','.join(a.variants)} --capacity {a.capacity}")
    body = f"""Command: `{cmd}`; {head}; load average at the end (1, 5, 15 min) {end}.

A publisher process (router session) puts, per tick at {a.hz:g} Hz in real time, K messages
on K keys (min(K, 3) neighbour States, the rest other groups' Ellipses; B: their bytes per
tick) and then the tick's Pose; a subscriber process (client session, loopback tcp) takes
them by Zenoh callbacks on Zenoh's thread into a Mailbox (callback: today's path) or by a
channel per key ({a.capacity} deep) that its worker thread drains once per tick when the
Pose arrives (fifo, ring); bench/bench_delivery.py docstring. Per pass {a.ticks} ticks
measured after {a.warmup}; {a.reps} repetitions per variant alternated ABBA; medians.
CPU per tick: the subscriber process (every thread, Zenoh's included; time.process_time);
worker thread: time.thread_time of the thread that waits and reads. Latency: the Pose's
put to the worker having read the tick's K messages. Threads and USS/PSS: the subscriber
at the end. Delivered: messages counted on arrival / published (Poses included). Late
keys: keys whose message of the tick was not in when the Pose was (waited for by recv).

{table(res)}
"""
    emit(HEADING, body, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
