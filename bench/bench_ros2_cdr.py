"""The ROS 2 bridge's hot path, hand-written CDR (ros2_bridge.cdr) against rosbags: one
command encoded per robot and control tick (Twist, TwistStamped) and one pose decoded per
received pose (PoseStamped, Odometry). ABBA rounds in one process, CPU time per call;
medians and the paired ratio rosbags / hand-written of each round.

Usage:  .venv/bin/python -m bench.bench_ros2_cdr [--calls 20000] [--rounds 8]
        [--write BENCHMARKS.md]   (replaces the section "ROS 2 CDR (hand-written vs rosbags)")
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from bench._md import machine, replace_section
from fleet.scenario.ros2 import ODOMETRY, POSE_STAMPED, TWIST, TWIST_STAMPED
from ros2_bridge.cdr import decode_pose, encode_command

SECTION = "ROS 2 CDR (hand-written vs rosbags)"
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types


def _rosbags_encode(kind: str) -> Callable[[], bytes]:
    vec = T["geometry_msgs/msg/Vector3"]

    def enc() -> bytes:
        tw = T["geometry_msgs/msg/Twist"](linear=vec(x=0.1, y=0.0, z=0.0),
                                          angular=vec(x=0.0, y=0.0, z=0.3))
        if kind == TWIST:
            return bytes(TS.serialize_cdr(tw, TWIST))
        now = time.time_ns()
        hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=now // 10**9, nanosec=now % 10**9), frame_id="base_footprint")
        return bytes(TS.serialize_cdr(T[TWIST_STAMPED](header=hdr, twist=tw), TWIST_STAMPED))
    return enc


def _pose_payload(kind: str) -> bytes:
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2),
                                   frame_id="odom")
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.1, w=0.99))
    if kind == POSE_STAMPED:
        return bytes(TS.serialize_cdr(T[POSE_STAMPED](header=hdr, pose=pose), POSE_STAMPED))
    vec = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    msg = T[ODOMETRY](header=hdr, child_frame_id="base_footprint",
                      pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                     covariance=np.zeros(36)),
                      twist=T["geometry_msgs/msg/TwistWithCovariance"](
                          twist=T["geometry_msgs/msg/Twist"](linear=vec, angular=vec),
                          covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, ODOMETRY))


def _rosbags_decode(kind: str, data: bytes) -> Callable[[], Any]:
    def dec() -> tuple[float, float]:
        m: Any = TS.deserialize_cdr(data, kind)
        p = m.pose if kind == POSE_STAMPED else m.pose.pose
        return float(p.position.x), float(p.orientation.z)
    return dec


def cases() -> dict[str, tuple[Callable[[], Any], Callable[[], Any]]]:
    """name -> (hand-written, rosbags), each one call of the hot path."""
    out: dict[str, tuple[Callable[[], Any], Callable[[], Any]]] = {}
    for kind in (TWIST, TWIST_STAMPED):
        out[f"encode {kind.rsplit('/', 1)[-1]}"] = (
            lambda k=kind: encode_command(k, 0.1, 0.3, time.time_ns(), "base_footprint"),
            _rosbags_encode(kind))
    for kind in (POSE_STAMPED, ODOMETRY):
        data = _pose_payload(kind)
        out[f"decode {kind.rsplit('/', 1)[-1]}"] = (
            lambda k=kind, d=data: decode_pose(k, d), _rosbags_decode(kind, data))
    return out


def _cpu_us(fn: Callable[[], Any], calls: int) -> float:
    t0 = time.process_time()
    for _ in range(calls):
        fn()
    return (time.process_time() - t0) / calls * 1e6


def run(calls: int, rounds: int) -> dict[str, dict[str, list[float]]]:
    res: dict[str, dict[str, list[float]]] = {}
    for name, (ours, theirs) in cases().items():
        r = res.setdefault(name, {"ours": [], "rosbags": []})
        for k in range(rounds):
            order = [("ours", ours), ("rosbags", theirs)]
            if k % 2:
                order.reverse()  # ABBA
            for arm, fn in order:
                r[arm].append(_cpu_us(fn, calls))
    return res


def table(res: dict[str, dict[str, list[float]]]) -> str:
    lines = ["| call | hand-written [us] | rosbags [us] | paired ratio rosbags / hand-written "
             "(median, range) |", "|---|---:|---:|---:|"]
    for name, r in res.items():
        ratios = [b / a for a, b in zip(r["ours"], r["rosbags"], strict=True)]
        lines.append(f"| {name} | {statistics.median(r['ours']):.2f} | "
                     f"{statistics.median(r['rosbags']):.2f} | "
                     f"{statistics.median(ratios):.1f}x ({min(ratios):.1f}-{max(ratios):.1f}x) |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--write", default=None, metavar="FILE")
    args = ap.parse_args()
    head = machine()
    res = run(args.calls, args.rounds)
    end = " ".join(f"{x:.2f}" for x in os.getloadavg())
    body = (f"Command: `.venv/bin/python -m bench.bench_ros2_cdr --calls {args.calls} "
            f"--rounds {args.rounds}`; {head}; load average at the end (1, 5, 15 min) {end}.\n\n"
            f"CPU time per call (time.process_time over {args.calls} calls), {args.rounds} "
            "rounds ABBA in one process; the bridge encodes one command per robot and "
            "control tick and decodes every pose that arrives (50 Hz per robot from a "
            "mocap, 30 Hz from a TurtleBot3's /odom).\n\n" + table(res) + "\n\n"
            "What this says, and why the hand-written codec stays: encoding, once per "
            "robot and control tick, is several times faster hand-written (the table's "
            "encode rows). Decoding is not a speed argument: a PoseStamped decodes about as "
            "fast with rosbags, an Odometry somewhat slower, microseconds either way at "
            "tens of poses per second per robot. The decoder stays hand-written for what it "
            "says about bad input (the byte a payload is truncated at, a foreign "
            "encapsulation, a string length that does not fit: the reason a rejected pose "
            "is logged with), and every byte of both directions is checked against rosbags "
            "(tests/unit/test_ros2_cdr.py: Twist, TwistStamped with every frame_id padding, "
            "PoseStamped and Odometry in both byte orders). Everything off the hot path uses "
            "rosbags: tf and markers (ros2_bridge/viz.py), the rosbag2 export "
            "(analysis/ros2_bag.py), the simulated robots (ros2_sim).")
    print(body)
    if args.write:
        replace_section(Path(args.write), SECTION, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
